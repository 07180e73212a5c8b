"""Trustworthy outputs: atomic files, manifests, refused folders, truncated files, exit codes."""

from __future__ import annotations

import json
import os
import stat

import numpy as np
import pytest

from lbmpc.cli import main
from lbmpc.outputs import (
    IncompleteOutputError,
    OutputFolder,
    atomic_open,
    atomic_write,
    check_file,
    check_output_dir,
    read_manifest,
)
from lbmpc.simulation.closed_loop import SignalNames, Trajectory
from lbmpc.simulation.health import FlightHealth, HealthLimits, flight_health


def _trajectory(n: int = 5) -> Trajectory:
    t = np.arange(n) * 0.1
    return Trajectory(
        t=t, x_true=np.column_stack([t, -t]), y=t[:, None] + 0.01, x_hat=np.column_stack([t, -t]),
        u=np.ones((n, 1)), setpoint=np.zeros((n, 1)),
        info={"status": np.array(["optimal"] * n), "beta": np.arange(2 * n, dtype=float).reshape(n, 2),
              "x_hat": np.column_stack([t, -t])},
        meta={"plant_status": "ok", "steps_requested": n, "x_final": [0.5, -0.5],
              "signals": SignalNames(("p", "v"), ("p",), ("f",), ("p_ref",), {"p": "m"}).to_dict()})


# ----------------------------------------------------------------------------- atomic files


def test_atomic_open_leaves_the_old_file_when_interrupted(tmp_path):
    path = atomic_write(tmp_path / "a.txt", "old\n")
    with pytest.raises(KeyboardInterrupt), atomic_open(path) as fh:
        fh.write("half of the new")
        raise KeyboardInterrupt
    assert path.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]  # no temporary file left


def test_a_failing_figure_save_leaves_no_file(tmp_path):
    from lbmpc.quadrotor.plotting import new_figure, save_figure

    fig = new_figure()
    with pytest.raises(ValueError):
        save_figure(fig, tmp_path / "f.png", ("no-such-format",))
    assert list(tmp_path.iterdir()) == []


# ----------------------------------------------------------------------------- manifest


def test_the_manifest_records_files_provenance_and_status(tmp_path):
    with OutputFolder.create(tmp_path / "run", command="lbmpc x", options={"seed": 3},
                             config={"a": 1}) as out:
        out.write_text("a.csv", "t\n0\n1\n")
        (out.path / "sub").mkdir()
        atomic_write(out.path / "sub" / "b.json", "{}\n")
        assert read_manifest(out.path).status == "running"
    man = read_manifest(tmp_path / "run")
    assert man.status == "complete"
    assert man.data["command"] == "lbmpc x" and man.data["options"] == {"seed": 3}
    assert man.data["config"] == {"a": 1}
    prov = man.data["provenance"]
    assert set(prov) >= {"lbmpc_version", "git_commit", "date", "python"}
    assert man.files["a.csv"]["rows"] == 2 and "sub/b.json" in man.files
    check_file(tmp_path / "run" / "sub" / "b.json")


@pytest.mark.parametrize(("error", "status"), [(KeyboardInterrupt, "interrupted"),
                                               (RuntimeError, "failed")])
def test_an_interrupted_or_failed_run_is_marked(tmp_path, error, status):
    with pytest.raises(error), OutputFolder.create(tmp_path / "run") as out:
        out.write_text("a.txt", "x")
        raise error("stop")
    man = read_manifest(tmp_path / "run")
    assert man.status == status
    with pytest.raises(IncompleteOutputError, match=status):
        check_file(tmp_path / "run" / "a.txt")


def test_check_file_refuses_a_changed_or_unlisted_file(tmp_path):
    with OutputFolder.create(tmp_path / "run") as out:
        out.write_text("a.txt", "hello")
    (tmp_path / "run" / "a.txt").write_text("hel")
    with pytest.raises(IncompleteOutputError, match="truncated or changed"):
        check_file(tmp_path / "run" / "a.txt")
    (tmp_path / "run" / "b.txt").write_text("stray")
    with pytest.raises(IncompleteOutputError, match="not listed"):
        check_file(tmp_path / "run" / "b.txt")
    with pytest.raises(IncompleteOutputError, match=r"no manifest\.json"):
        check_file(tmp_path / "c.txt")


def test_an_output_folder_with_results_is_refused_then_cleared_with_overwrite(tmp_path):
    with OutputFolder.create(tmp_path / "run") as out:
        out.write_text("old.txt", "old")
        (out.path / "close").mkdir()
        atomic_write(out.path / "close" / "stale.json", "{}")
    with pytest.raises(FileExistsError, match="--overwrite"):
        OutputFolder.create(tmp_path / "run")
    with OutputFolder.create(tmp_path / "run", overwrite=True) as out:
        out.write_text("new.txt", "new")
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["manifest.json", "new.txt"]


def test_overwrite_does_not_clear_a_folder_lbmpc_did_not_write(tmp_path):
    (tmp_path / "mine.txt").write_text("precious")
    with pytest.raises(FileExistsError, match="not an lbmpc results folder"):
        check_output_dir(tmp_path, overwrite=True)
    assert (tmp_path / "mine.txt").read_text() == "precious"


def test_bad_output_folders_are_named(tmp_path):
    (tmp_path / "f").write_text("x")
    with pytest.raises(NotADirectoryError, match=r"--out .*is a file"):
        check_output_dir(tmp_path / "f")
    with pytest.raises(NotADirectoryError, match="is a file, not a folder"):
        check_output_dir(tmp_path / "f" / "sub")
    if os.geteuid() != 0:  # root may write anywhere
        ro = tmp_path / "ro"
        ro.mkdir()
        ro.chmod(stat.S_IRUSR | stat.S_IXUSR)
        with pytest.raises(PermissionError, match="not writable"):
            check_output_dir(ro / "out")


# ----------------------------------------------------------------------------- trajectories


@pytest.mark.parametrize("suffix", ["csv", "npz"])
def test_trajectory_files_have_one_named_column_per_quantity(tmp_path, suffix):
    traj = _trajectory()
    path = getattr(traj, f"save_{suffix}")(tmp_path / f"run.{suffix}")
    names = [c.name for c in traj.columns()]
    assert names == ["t", "p", "v", "p_hat", "v_hat", "p_meas", "f", "p_ref", "status", "beta_1",
                     "beta_2"]  # info x_hat is the estimate block: not written twice
    back = getattr(Trajectory, f"load_{suffix}")(path)
    np.testing.assert_array_equal(back.x_true, traj.x_true)
    np.testing.assert_array_equal(back.info["beta"], traj.info["beta"])
    assert list(back.info["status"]) == ["optimal"] * 5
    assert back.meta["signals"]["units"] == {"p": "m"}
    assert back.x_final.tolist() == [0.5, -0.5]


def test_a_truncated_csv_is_refused(tmp_path):
    path = _trajectory(20).save_csv(tmp_path / "run.csv")
    lines = path.read_text().splitlines(keepends=True)
    path.write_text("".join(lines[:12]))  # cut at a row boundary
    with pytest.raises(IncompleteOutputError, match="11 rows, 20 were written"):
        Trajectory.load_csv(path)
    path.write_text("".join(lines[:12]) + lines[12][:7])  # cut inside a row
    with pytest.raises(IncompleteOutputError, match="truncated"):
        Trajectory.load_csv(path)
    assert len(Trajectory.load_csv(path, check=False)) == 12


def test_a_trajectory_in_a_run_folder_is_checked_against_the_manifest(tmp_path):
    with OutputFolder.create(tmp_path / "run") as out:
        _trajectory().save_npz(out.path / "run.npz")
    Trajectory.load_npz(tmp_path / "run" / "run.npz")
    man = json.loads((tmp_path / "run" / "manifest.json").read_text())
    man["status"] = "interrupted"
    (tmp_path / "run" / "manifest.json").write_text(json.dumps(man))
    with pytest.raises(IncompleteOutputError, match="interrupted"):
        Trajectory.load_npz(tmp_path / "run" / "run.npz")


# ----------------------------------------------------------------------------- flight health


def test_flight_health_counts_the_final_state_and_fallbacks_by_reason():
    traj = _trajectory(4)
    traj.info["status"] = np.array(["optimal", "fallback_feedback", "fallback_shifted", "optimal"])
    traj.info["estimate_status"] = np.array(["ok", "rejected", "reinitialised", "ok"])
    traj.info["n_rejected_channels"] = np.array([0.0, 2.0, 1.0, 0.0])
    traj.meta.update(plant_status="ground_contact", steps_requested=10, x_final=[0.0, -3.0])
    h = flight_health(traj, [-1.0, -1.0], [1.0, 1.0], controller="c")
    assert (h.samples_outside_x, h.worst_state, h.max_excess) == (1, "v", 2.0)
    assert h.fallback_steps == {"fallback_feedback": 1, "fallback_shifted": 1}
    assert (h.rejected_steps, h.rejected_channels, h.reinitialisations) == (2, 3, 1)
    problems = h.problems()
    assert problems[0] == "c: the flight ended in ground contact after 4 of 10 steps"
    assert "1 samples of the true state outside X" in problems[1]
    assert "50.0 % of the steps in fallback" in problems[2]
    assert h.problems(HealthLimits(max_fallback_share=1.0, allow_unsafe=True)) == []
    assert FlightHealth.from_dict(h.to_dict()) == h


def test_health_limits_are_checked():
    with pytest.raises(ValueError, match="max_fallback_share"):
        HealthLimits(max_fallback_share=1.5)


# ----------------------------------------------------------------------------- commands

_TOML_CRASH = "[truth]\nthrust_ratio = 0.5\n"


def test_a_flight_that_ends_on_the_ground_exits_1_with_a_reason(tmp_path, capsys):
    """Regression: `lbmpc hover` with thrust_ratio = 0.5 printed an RMS table and exited 0."""
    cfg = tmp_path / "weak.toml"
    cfg.write_text(_TOML_CRASH)
    out = tmp_path / "out"
    code = main(["hover", "--config", str(cfg), "--duration", "3", "--warmup", "1", "--out",
                 str(out), "--no-progress"])
    captured = capsys.readouterr()
    assert code == 1
    assert "plant ground_contact" in captured.out  # every flight's status is printed
    assert "estimator rejected" in captured.out and "fallback" in captured.out
    # The one line of the problem (numba's notices of a cold or stale cache aside).
    err = [line for line in captured.err.strip().splitlines() if "numba" not in line.lower()]
    assert len(err) == 1 and "ended in ground contact" in err[0], captured.err
    man = read_manifest(out)
    assert man.status == "complete" and man.data["problems"]
    metrics = json.loads((out / "metrics.json").read_text())
    # The final state (on the ground, at the landing gear's height) is in the metrics.
    assert metrics["metrics"]["lbmpc"]["min_height_m"] == pytest.approx(0.13)
    assert metrics["health"]["lbmpc"]["plant_status"] == "ground_contact"
    # --allow-unsafe relaxes it (still reported).
    code = main(["hover", "--config", str(cfg), "--duration", "3", "--warmup", "1", "--out",
                 str(out), "--overwrite", "--allow-unsafe", "--max-fallback-share", "1",
                 "--no-progress"])
    assert code == 0
    assert "plant ground_contact" in capsys.readouterr().out


def test_a_controller_that_never_solves_exits_1(tmp_path, capsys):
    """Regression: --tightening tube spent every step in fallback_feedback and exited 0."""
    code = main(["hover", "--tightening", "tube", "--duration", "1", "--warmup", "0.5",
                 "--out", str(tmp_path / "o"), "--no-progress"])
    captured = capsys.readouterr()
    assert code == 1
    assert "in fallback" in captured.err and "fallback_feedback" in captured.err
    code = main(["hover", "--tightening", "tube", "--duration", "1", "--warmup", "0.5",
                 "--out", str(tmp_path / "o2"), "--no-progress", "--max-fallback-share", "1"])
    assert code == 0


def test_an_existing_results_folder_is_refused_before_flying(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["simulate", "--duration", "0.5", "--out", str(out), "--no-progress"]) == 0
    first = read_manifest(out).data["provenance"]["date"]
    assert main(["simulate", "--duration", "0.5", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "already holds results" in err and "--overwrite" in err
    assert read_manifest(out).data["provenance"]["date"] == first  # untouched
    assert main(["simulate", "--duration", "0.5", "--out", str(out), "--overwrite",
                 "--no-progress"]) == 0
    files = sorted(read_manifest(out).files)
    assert files == ["metrics.json", "trajectory.png", "trajectory_lqr.csv",
                     "trajectory_lqr.meta.json", "trajectory_lqr.npz"]
    traj = Trajectory.load_csv(out / "trajectory_lqr.csv")
    assert [c.name for c in traj.columns()][:3] == ["t", "x1", "x1_dot"]
    assert "u3" in [c.name for c in traj.columns()]


@pytest.mark.parametrize("command", [["simulate"], ["demo", "--repeats", "1"], ["hover"]])
def test_out_that_is_a_file_is_refused_before_flying(command, tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    assert main([*command, "--out", str(tmp_path / "f" / "sub"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "is a file, not a folder" in err and "Traceback" not in err


def test_ctrl_c_during_a_flight_exits_130_and_marks_the_folder(tmp_path, monkeypatch, capsys):
    from lbmpc.quadrotor import scenarios

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(scenarios, "run_closed_loop", interrupted)
    out = tmp_path / "out"
    assert main(["hover", "--duration", "1", "--warmup", "0.5", "--out", str(out),
                 "--no-progress"]) == 130
    assert capsys.readouterr().err.strip().splitlines() == ["lbmpc hover: interrupted"]
    assert read_manifest(out).status == "interrupted"


def test_report_refuses_a_missing_config_dir(tmp_path, capsys):
    """Regression: `report --config-dir /nonexistent` silently used the defaults."""
    assert main(["report", "--quick", "--config-dir", str(tmp_path / "none"), "--out",
                 str(tmp_path / "r"), "--no-progress"]) == 2
    assert "--config-dir" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("command", [["hover"], ["step"], ["simulate"], ["demo"]])
def test_zero_step_runs_are_clear_errors_before_anything_is_written(command, tmp_path, capsys):
    out = tmp_path / "out"
    assert main([*command, "--duration", "0.01", "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--duration must be at least one control period" in err and "Traceback" not in err
    assert not out.exists()


def test_a_folder_of_a_run_that_wrote_nothing_is_not_refused(tmp_path):
    """Regression: an interrupted run with no file but its manifest blocked the next one."""
    with pytest.raises(KeyboardInterrupt), OutputFolder.create(tmp_path / "run"):
        raise KeyboardInterrupt
    assert read_manifest(tmp_path / "run").status == "interrupted"
    with OutputFolder.create(tmp_path / "run") as out:  # no --overwrite needed
        out.write_text("a.txt", "x")
    with pytest.raises(FileExistsError, match="already holds results"):
        OutputFolder.create(tmp_path / "run")


def test_atomic_outputs_get_the_permissions_of_a_plain_open(tmp_path) -> None:
    """Regression (review): atomic writes went through tempfile.mkstemp, whose 0o600 the
    output kept (unreadable to the group and others whatever the umask)."""
    import os
    import stat

    from lbmpc.outputs import atomic_write

    old = os.umask(0o022)
    try:
        out = atomic_write(tmp_path / "a.txt", "x")
        plain = tmp_path / "b.txt"
        plain.write_text("x")
    finally:
        os.umask(old)
    assert stat.S_IMODE(out.stat().st_mode) == stat.S_IMODE(plain.stat().st_mode) == 0o644
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt", "b.txt"]

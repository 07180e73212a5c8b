"""The command line: demo and simulate write what they promise; the scenario commands fly
``--seeds N`` on the campaign executor."""

import argparse
import dataclasses
import json

import numpy as np
import pytest

from lbmpc.campaign import executor
from lbmpc.cli import build_parser, ground_effect, hover, main, mislearning, step
from lbmpc.simulation.closed_loop import Trajectory


def test_help_lists_subcommands(capsys):
    parser = build_parser()
    text = parser.format_help()
    assert "demo" in text and "simulate" in text


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 2


def test_demo_writes_trajectory_metrics_and_figure(tmp_path, capsys):
    code = main(["demo", "--controllers", "lqr", "--repeats", "1", "--out", str(tmp_path),
                 "--no-progress"])
    assert code == 0
    out = capsys.readouterr().out
    assert "overshoot" in out and "lqr" in out
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    steps = metrics["metrics"]["lqr"]["steps"]
    assert len(steps) == 2
    assert metrics["metrics"]["lqr"]["plant_status"] == "ok"
    assert (tmp_path / "step_response.png").stat().st_size > 10_000
    traj = Trajectory.load_csv(tmp_path / "trajectory_lqr.csv")
    assert len(traj) == round((3.0 + 7.0) / 0.025)
    assert np.all(traj.x_true[:, 8] > 0.5)


def test_simulate_hover(tmp_path, capsys):
    code = main(["simulate", "--duration", "2", "--out", str(tmp_path), "--no-progress",
                 "--setpoint", "0.5", "0", "1.2"])
    assert code == 0
    traj = Trajectory.load_npz(tmp_path / "trajectory_lqr.npz")  # the same name in every command
    assert len(traj) == 80
    np.testing.assert_allclose(traj.setpoint[0], [0.5, 0.0, 1.2])


def test_bad_option_value_is_a_clean_error(tmp_path, capsys):
    code = main(["simulate", "--duration", "-1", "--out", str(tmp_path), "--no-progress"])
    assert code == 2
    assert "--duration must be at least one control period" in capsys.readouterr().err


# ----------------------------------------------------------------------------- --seeds N

_SCENARIO_KEYS = {step: ("step", "step_close"), mislearning: ("mislearning",),
                  ground_effect: ("ground_effect",), hover: ("hover",)}


def test_hover_seeds_match_the_serial_summaries(tmp_path, capsys):
    from lbmpc.cli._common import controller_options, scenario_summary
    from lbmpc.quadrotor.config import ExperimentConfig
    from lbmpc.quadrotor.scenarios import run_hover_scenario

    code = main(["hover", "--duration", "2", "--warmup", "0.5", "--seeds", "2", "--workers", "0",
                 "--out", str(tmp_path), "--no-progress"])
    assert code == 0
    assert "reproduced on (of 2 seeds)" in capsys.readouterr().out
    saved = json.loads((tmp_path / "seeds.json").read_text())
    assert saved["seeds"] == [0, 1]
    cfg = ExperimentConfig()
    sc = hover.scenario_from_args(argparse.Namespace(seed=0, duration=2.0, warmup=0.5), cfg)
    opts = controller_options(argparse.Namespace(), cfg)
    serial = [scenario_summary("hover", run_hover_scenario, dataclasses.replace(sc, seed=s), opts, cfg)
              for s in (0, 1)]
    assert saved["summaries"] == json.loads(json.dumps(serial))


def _fake(monkeypatch, module, fail_at=None, error=ValueError):
    keys = _SCENARIO_KEYS[module]

    def execute(sc, opts, cfg, out, *, formats=("png",), progress=None, **kw):
        return {}, [f"flew seed {sc.seed}"]

    def summarise(sc, opts, cfg):
        if sc.seed == fail_at:
            raise error(f"boom at seed {sc.seed}")
        return {k: {"seed": sc.seed} for k in keys}

    monkeypatch.setattr(module, "execute", execute)
    monkeypatch.setattr(module, "seed_summary", summarise)


@pytest.mark.parametrize("module", list(_SCENARIO_KEYS), ids=lambda m: m.__name__.rsplit(".")[-1])
def test_scenario_seeds_go_through_the_executor(module, tmp_path, monkeypatch, capsys,
                                               batches_in_process):
    _fake(monkeypatch, module)
    seen = batches_in_process
    command = module.__name__.rsplit(".")[-1].replace("_", "-")
    code = main([command, "--seed", "4", "--seeds", "3", "--workers", "2", "--scheduler",
                 "tcp://127.0.0.1:8786", "--out", str(tmp_path), "--no-progress"])
    assert code == 0
    ((settings, n_batches),) = seen
    assert (settings.workers, settings.scheduler, settings.progress, n_batches) == (
        2, "tcp://127.0.0.1:8786", False, 3)
    saved = json.loads((tmp_path / "seeds.json").read_text())
    assert saved["seeds"] == [4, 5, 6]
    assert saved["summaries"] == [{k: {"seed": s} for k in _SCENARIO_KEYS[module]} for s in (4, 5, 6)]


def test_one_seed_starts_no_executor(tmp_path, monkeypatch, capsys):
    _fake(monkeypatch, hover)

    def refuse(*args, **kwargs):
        raise AssertionError("run_batches called with --seeds 1")

    monkeypatch.setattr(executor, "run_batches", refuse)
    assert main(["hover", "--out", str(tmp_path), "--no-progress"]) == 0
    assert not (tmp_path / "seeds.json").exists()


def test_a_failed_seed_is_an_error(tmp_path, monkeypatch, capsys):
    _fake(monkeypatch, step, fail_at=2)
    code = main(["step", "--seeds", "3", "--workers", "0", "--out", str(tmp_path), "--no-progress"])
    assert code == 1
    captured = capsys.readouterr()
    assert "lbmpc step: error: 1 of 3 seed runs failed" in captured.err
    assert "step seed 2: ValueError: boom at seed 2" in captured.err
    assert "seeds.json not written" in captured.err
    assert not (tmp_path / "seeds.json").exists()


def test_ctrl_c_during_the_seeds_exits_130(tmp_path, monkeypatch, capsys):
    _fake(monkeypatch, mislearning, fail_at=1, error=KeyboardInterrupt)
    code = main(["mislearning", "--seeds", "2", "--workers", "0", "--out", str(tmp_path),
                 "--no-progress"])
    assert code == 130
    assert capsys.readouterr().err.strip().splitlines() == ["lbmpc mislearning: interrupted"]
    assert not (tmp_path / "seeds.json").exists()


def test_ctrl_c_while_the_commands_load_exits_130_with_one_line(monkeypatch, capsys):
    """Regression: Ctrl-C in the first second (building the parser imports the commands)
    printed a traceback and died by the signal."""
    import lbmpc.cli as cli

    def interrupted() -> argparse.ArgumentParser:
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "build_parser", interrupted)
    assert cli.main(["step", "--no-progress"]) == 130
    assert capsys.readouterr().err.strip().splitlines() == ["lbmpc: interrupted"]


def test_safety_flags_reach_the_controllers(tmp_path) -> None:
    """--preset and the on/off safety flags are controller options like the others."""
    from lbmpc.cli._common import add_scenario_options, controller_options
    from lbmpc.quadrotor.config import load_experiment_config

    p = argparse.ArgumentParser()
    add_scenario_options(p, out=str(tmp_path), duration=10.0)
    args = p.parse_args(["--preset", "safe", "--no-tilt-limit", "--robust-estimator"])
    opts = controller_options(args, load_experiment_config(None), ("lbmpc", "linear", "lqr"))
    assert opts["lbmpc"]["preset"] == "safe" and opts["lbmpc"]["tilt_limit"] is False
    assert opts["linear"]["robust_estimator"] is True
    assert opts["lqr"] == {"robust_estimator": True}  # the only one the LQR takes
    args = p.parse_args([])
    assert "tilt_limit" not in controller_options(args, load_experiment_config(None))["lbmpc"]


@pytest.mark.parametrize("value", ["0", "-2", "x"])
def test_seeds_must_be_a_positive_integer(value, capsys) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["hover", "--seeds", value])
    assert exc.value.code == 2
    assert "--seeds" in capsys.readouterr().err


@pytest.mark.parametrize("command", [["simulate"], ["step"]])
def test_a_run_shorter_than_one_period_is_a_clear_error(command, tmp_path, capsys):
    """Regression: `lbmpc simulate --duration 0.01` ended in an IndexError traceback."""
    assert main([*command, "--duration", "0.01", "--out", str(tmp_path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "at least one control period" in err or "duration" in err
    assert "Traceback" not in err

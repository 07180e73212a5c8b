"""Campaigns (lbmpc.campaign): spec, draws, flights, the engine on Dask, resume, replay, CLI."""

from __future__ import annotations

import dataclasses
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from lbmpc.campaign.draws import make_draw
from lbmpc.campaign.engine import (
    fly_batch,
    replay,
    replay_mismatch,
    resume_campaign,
    run_campaign,
    trajectory_path,
)
from lbmpc.campaign.executor import ExecutorSettings
from lbmpc.campaign.flight import DRAW_COLUMNS as DRAW_COLUMNS_FOR_TEST
from lbmpc.campaign.flight import RESULT_COLUMNS, TIMING_COLUMNS, fly
from lbmpc.campaign.report import summarise, wilson_interval, write_report
from lbmpc.campaign.spec import CampaignSpec, load_spec
from lbmpc.campaign.store import CampaignStore
from lbmpc.quadrotor import make_controller
from lbmpc.quadrotor.config import ConfigError

SMALL = CampaignSpec(seed=3, draws=4, duration=2.0, batch_size=2)
IN_PROCESS = ExecutorSettings(workers=0, progress=False)


def _det(rows):
    """The deterministic columns of result rows, keyed by (draw, controller)."""
    return {(r["draw_id"], r["controller"]): {k: v for k, v in r.items()
                                              if k not in TIMING_COLUMNS} for r in rows}


# ----------------------------------------------------------------------------- spec


def test_spec_defaults_and_json_round_trip_give_the_same_draws() -> None:
    spec = CampaignSpec(seed=1, draws=30)
    back = CampaignSpec.from_json(spec.to_json())
    assert back.digest == spec.digest
    # Regression: the stored spec is JSON with sorted keys; the pattern weights were read
    # back in that order and the draws changed (a replay did not match its flight).
    for i in range(30):
        assert make_draw(back, i).to_dict() == make_draw(spec, i).to_dict()


CONFIGS = Path(__file__).resolve().parent.parent / "configs"


@pytest.mark.parametrize("name", ["campaign-safety.toml", "campaign-quick.toml",
                                  "campaign-paper.toml"])
def test_shipped_campaign_configs_load_and_say_what_they_claim(name) -> None:
    spec = load_spec(CONFIGS / name)
    assert [c.label for c in spec.controllers] == ["lbmpc", "linear"]
    if name == "campaign-safety.toml":
        # Every value spelled out equals the default (the file says so).
        assert dataclasses.replace(spec, source="") == dataclasses.replace(
            CampaignSpec(), controllers=spec.controllers)
        assert spec.draws == 1000 and spec.duration == 20.0
    if name == "campaign-paper.toml":
        # The "before" picture: the first draws of the acceptance campaign, exactly.
        acceptance = load_spec(CONFIGS / "campaign-safety.toml")
        assert spec.draws == 200
        for i in (0, 17, 199):
            assert make_draw(spec, i).to_row() == make_draw(acceptance, i).to_row()


def test_toml_errors_name_the_key(tmp_path: Path) -> None:
    cases = {
        "[campaign]\ndraws = 0\n": r"\[campaign\] draws: must lie in \[1",
        "[campaign]\nspeed = 1\n": r"\[campaign\]: unknown key\(s\) speed",
        "[truth]\nmass = {uniform = [1.2, 0.8]}\n": r"\[truth\] mass: uniform needs low <= high",
        "[truth]\nmass = {gauss = [1, 0.1]}\n": r"\[truth\] mass: a distribution is one of",
        "[faults.dropout]\nprobability = 1.5\n": r"\[faults.dropout\] probability: must lie in",
        "[faults.gremlin]\nprobability = 0.1\n": r"\[faults\]: unknown key\(s\) gremlin",
        "[campaign]\ncontrollers = [\"pid\"]\n": r"unknown controller kind 'pid'",
        "[campaign]\ncontrollers = []\n": r"controllers: expected a non-empty list",
        "[controllers.lbmpc]\nhorizont = 10\n": r"\[controllers.lbmpc\]: unknown option\(s\) horizont",
        "[controllers.lbmpc]\nhorizon = \"ten\"\n": r"horizon: expected an integer",
        "[controllers.other]\nkind = \"lbmpc\"\n": r"table\(s\) other are not in \[campaign\]",
        "[setpoints]\npatterns = {spiral = 1.0}\n": r"unknown pattern\(s\) spiral",
        "[faults.outlier]\nsize = {uniform = [-1.0, 2.0]}\n": r"values must lie in \[0.0",
    }
    for text, pattern in cases.items():
        f = tmp_path / "c.toml"
        f.write_text(text)
        with pytest.raises(ConfigError, match=pattern):
            load_spec(f)
    with pytest.raises(FileNotFoundError, match="not found"):
        load_spec(tmp_path / "missing.toml")


def test_labels_kinds_and_options(tmp_path: Path) -> None:
    f = tmp_path / "c.toml"
    f.write_text('[campaign]\ncontrollers = ["lbmpc", "paper"]\n'
                 '[controllers.paper]\nkind = "linear"\npreset = "paper"\n')
    spec = load_spec(f)
    assert spec.labels == ("lbmpc", "paper")
    assert spec.controller("paper").kind == "linear"
    assert spec.controller("paper").options == {"preset": "paper"}
    with pytest.raises(KeyError, match="no controller 'x'"):
        spec.controller("x")


# ----------------------------------------------------------------------------- draws


def test_draws_are_deterministic_and_independent_streams() -> None:
    spec = CampaignSpec(seed=7, draws=50)
    a = make_draw(spec, 17).to_dict()
    assert make_draw(spec, 17).to_dict() == a
    assert make_draw(dataclasses.replace(spec, draws=18), 17).to_dict() == a
    assert make_draw(spec, 18).to_dict() != a
    # Changing the faults does not change the vehicle, the wind or the set points.
    none = dataclasses.replace(spec, faults=())
    b = make_draw(none, 17).to_dict()
    assert b["faults"] == [] and {k: v for k, v in b.items() if k != "faults"} == {
        k: v for k, v in a.items() if k != "faults"}
    with pytest.raises(ValueError, match="draw_id must be in"):
        make_draw(spec, 50)


def test_draws_cover_the_patterns_faults_and_truth_ranges() -> None:
    spec = CampaignSpec(seed=0, draws=300)
    draws = [make_draw(spec, i) for i in range(300)]
    assert {d.pattern for d in draws} == {"random", "diagonal", "descent", "step"}
    kinds = {f.kind for d in draws for f in d.faults}
    assert kinds == {"dropout", "outlier", "frozen", "thrust_loss", "mass_change", "delay"}
    ratios = np.array([d.truth.thrust_ratio for d in draws]) / (0.91 * 1.03)
    assert 0.9 <= ratios.min() < 0.92 and 1.08 < ratios.max() <= 1.1
    for d in draws:
        pts = d.schedule.values
        assert np.all(np.abs(pts[:, 0]) <= 2.0 - 0.25 + 1e-12)
        assert np.all(pts[:, 2] >= 0.15) and np.all(pts[:, 2] <= 2.75 + 1e-12)
        assert d.hover_ratio > 0.5


# ----------------------------------------------------------------------------- flights


def test_a_reset_controller_flies_exactly_as_a_new_one() -> None:
    """Workers reuse one controller per label: its history must not change a flight."""
    spec = CampaignSpec(seed=1, draws=40, duration=3.0)
    target = make_draw(spec, 39)
    for kind in ("lbmpc", "linear"):
        fresh = fly(target, make_controller(kind), kind, keep_arrays=True)
        used = make_controller(kind)
        for d in (5, 11, 37):
            fly(make_draw(spec, d), used, kind)
        again = fly(target, used, kind, keep_arrays=True)
        assert fresh.arrays is not None and again.arrays is not None
        np.testing.assert_array_equal(fresh.arrays["u"], again.arrays["u"])
        assert replay_mismatch(again.row, fresh.row) == []


class _Raising:
    """A controller that fails at its 10th step."""

    def __init__(self) -> None:
        self.i = 0
        self.last = None

    def reset(self, y0) -> None:
        self.i = 0

    def step(self, y, sp):
        self.i += 1
        if self.i == 10:
            raise RuntimeError("boom")
        return np.array([0.0, 0.0, 13.6])


class _OutOfBounds(_Raising):
    def step(self, y, sp):
        self.i += 1
        return np.array([0.0, 0.0, 25.0 if self.i == 3 else (np.nan if self.i == 4 else 13.6)])


def test_flight_records_exceptions_and_bad_commands_without_raising() -> None:
    draw = make_draw(SMALL, 0)
    row = fly(draw, _Raising(), "x").row
    assert row["exception"] == "RuntimeError: boom" and row["steps_run"] == 9
    assert not row["completed"]
    row = fly(draw, _OutOfBounds(), "x").row
    assert row["n_inputs_outside_u"] == 1 and row["n_nonfinite_commands"] == 1
    assert row["exception"] == ""


class _WrongShape(_Raising):
    """A controller whose 5th command has the wrong shape (two entries, all finite)."""

    def step(self, y, sp):
        self.i += 1
        return np.array([0.0, 13.6]) if self.i == 5 else np.array([0.0, 0.0, 13.6])


class _RaisingPlant:
    """A plant wrapper that raises at its 7th step (e.g. a third-party plant)."""

    def __init__(self, plant) -> None:
        self.plant, self.dt, self.i = plant, plant.dt, 0

    def reset(self, x0):
        return self.plant.reset(x0)

    def step(self, u):
        self.i += 1
        if self.i == 7:
            raise FloatingPointError("plant overflow")
        return self.plant.step(u)

    def __getattr__(self, name):
        return getattr(self.plant, name)


def test_a_wrong_shape_command_or_a_raising_plant_ends_the_flight_as_an_exception(
        monkeypatch) -> None:
    """Regression: a finite command of shape (2,) crashed fly with a broadcast error."""
    import lbmpc.campaign.flight as flight_module

    draw = make_draw(SMALL, 0)
    row = fly(draw, _WrongShape(), "x").row
    assert row["exception"] == "ValueError: the controller's command has shape (2,), expected (3,)"
    assert row["steps_run"] == 4 and not row["completed"]
    for bad, why in (("abc", "ValueError: could not convert string to float"),
                     ([1.0, [2.0], 3.0], "ValueError: setting an array element")):
        ctrl = _WrongShape()
        ctrl.step = lambda y, sp, bad=bad: bad  # type: ignore[method-assign]
        row = fly(draw, ctrl, "x").row
        assert row["exception"].startswith(why) and row["steps_run"] == 0, row["exception"]

    class _BadLast(_Raising):
        @property
        def last(self):
            raise AttributeError("no info")

        @last.setter
        def last(self, value):
            pass

    row = fly(draw, _BadLast(), "x").row
    assert row["exception"] == "AttributeError: no info" and row["steps_run"] == 0
    make = flight_module.make_plant
    monkeypatch.setattr(flight_module, "make_plant", lambda d: _RaisingPlant(make(d)))
    row = fly(draw, make_controller("linear"), "x").row
    assert row["exception"] == "FloatingPointError: plant overflow" and row["steps_run"] == 6


def test_ground_contact_and_excursion_are_measured() -> None:
    """A controller that cuts the thrust: the vehicle falls through the floor of X."""

    class Cut(_Raising):
        def step(self, y, sp):
            return np.array([0.0, 0.0, 0.0])

    row = fly(make_draw(SMALL, 1), Cut(), "cut").row
    assert row["ground_contact"] and row["plant_status"] == "ground_contact"
    # Touchdown clamps the height at the floor of X (0.13 m); the fall was faster than
    # X's 5 m/s on the way down: samples outside X, none beyond its positions.
    assert row["min_height_m"] == pytest.approx(0.13)
    assert row["n_outside_x"] >= 1 and row["max_excursion_m"] == 0.0


# ----------------------------------------------------------------------------- engine


def test_engine_in_process_and_on_a_two_worker_cluster_agree(tmp_path: Path) -> None:
    a = run_campaign(SMALL, tmp_path / "a", settings=IN_PROCESS)
    b = run_campaign(SMALL, tmp_path / "b", settings=ExecutorSettings(workers=2, progress=False))
    assert a.complete and b.complete and a.n_done == 8 and b.execution.workers == 2
    with CampaignStore.open(tmp_path / "a") as sa, CampaignStore.open(tmp_path / "b") as sb:
        assert _det(sa.result_rows()) == _det(sb.result_rows())
        assert sa.draw_rows() == sb.draw_rows()
        assert {c.name for c in sa.columns("results")} >= {c.name for c in RESULT_COLUMNS}


def test_existing_folder_is_refused_and_resume_checks_the_spec(tmp_path: Path) -> None:
    out = tmp_path / "c"
    run_campaign(SMALL, out, settings=IN_PROCESS)
    with pytest.raises(FileExistsError, match="already holds this campaign"):
        run_campaign(SMALL, out, settings=IN_PROCESS)
    other = dataclasses.replace(SMALL, seed=4)
    with pytest.raises(FileExistsError, match="holds another campaign"):
        run_campaign(other, out, settings=IN_PROCESS)
    with pytest.raises(ValueError, match="differs from the one of"):
        resume_campaign(out, spec=other, settings=IN_PROCESS)
    again = resume_campaign(out, settings=IN_PROCESS)
    assert again.n_done_before == again.n_done == 8  # nothing flown twice
    run_campaign(other, out, settings=IN_PROCESS, overwrite=True)
    with CampaignStore.open(out) as s:
        assert s.spec_hash == other.digest


def test_killed_campaign_resumes_without_repeating(tmp_path: Path) -> None:
    """SIGKILL mid-run loses at most the batches in flight; resume finishes the rest and the
    result equals an uninterrupted campaign."""
    spec_file = tmp_path / "kill.toml"
    # Enough draws that the kill lands mid-run even on a loaded machine (12 finished
    # between two polls once, under a load of 5 on 2 cores; with the step as one compiled
    # call all 40 of an earlier version finished before the first poll saw 3).
    spec_file.write_text("[campaign]\nseed = 5\ndraws = 200\nduration = 2.0\nbatch_size = 1\n"
                         'controllers = ["linear"]\n')
    out = tmp_path / "k"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    argv = ["campaign", "run", str(spec_file), "--out", str(out), "--workers", "0",
            "--no-progress"]
    proc = subprocess.Popen(
        [sys.executable, "-c", f"from lbmpc.cli import main; raise SystemExit(main({argv!r}))"],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    deadline = time.monotonic() + 120
    n = 0
    while time.monotonic() < deadline:
        time.sleep(0.05)
        if (out / "campaign.sqlite").exists():
            try:
                with CampaignStore.open(out) as s:
                    n = len(s.done())
            except Exception:
                n = 0
            if n >= 3:
                break
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert 3 <= n < 200, f"the campaign should have been killed mid-run ({n} done)"
    run = resume_campaign(out, settings=IN_PROCESS)
    assert run.complete and run.n_done_before >= n
    whole = run_campaign(load_spec(spec_file), tmp_path / "whole", settings=IN_PROCESS)
    assert whole.complete
    with CampaignStore.open(out) as s, CampaignStore.open(tmp_path / "whole") as w:
        assert len(s.result_rows()) == 200
        assert _det(s.result_rows()) == _det(w.result_rows())


def test_replay_is_bit_identical_and_trajectories_are_saved(tmp_path: Path) -> None:
    spec = dataclasses.replace(SMALL, save_trajectories=True)
    out = tmp_path / "r"
    run_campaign(spec, out, settings=IN_PROCESS)
    for d in range(spec.draws):
        for lab in spec.labels:
            assert trajectory_path(out, d, lab).is_file()
    _draw, rec, stored = replay(out, 2, "lbmpc")
    assert stored is not None and replay_mismatch(rec.row, stored) == []
    with np.load(trajectory_path(out, 2, "lbmpc")) as z:
        np.testing.assert_array_equal(z["u"], rec.arrays["u"])  # type: ignore[index]
    with pytest.raises(KeyError, match="no controller 'pid'"):
        replay(out, 0, "pid")


def test_fly_batch_is_the_worker_task() -> None:
    cache: dict = {}
    out = fly_batch((SMALL, None), [(0, ("linear",)), (1, ("lbmpc", "linear"))], cache)
    assert [len(p["results"]) for p in out] == [1, 2]
    assert ("controller", "linear") in cache and ("controller", "lbmpc") in cache
    assert out[1]["draw"]["draw_id"] == 1


# ----------------------------------------------------------------------------- report and CLI


def test_wilson_interval() -> None:
    lo, hi = wilson_interval(0, 1000)
    assert lo == 0.0 and 0.003 < hi < 0.0045
    lo, hi = wilson_interval(50, 100)
    assert lo == pytest.approx(0.4038, abs=1e-3) and hi == pytest.approx(0.5962, abs=1e-3)
    assert wilson_interval(0, 0) == (0.0, 1.0)


def test_report_and_cli(tmp_path: Path) -> None:
    from lbmpc.cli import main

    cfg = tmp_path / "q.toml"
    cfg.write_text("[campaign]\nseed = 2\ndraws = 3\nduration = 2.0\n")
    out = tmp_path / "q"
    assert main(["campaign", "run", str(cfg), "--out", str(out), "--workers", "0",
                 "--no-progress"]) in (0, 1)
    for name in ("report.md", "report.html", "summary.json", "outcomes.png"):
        assert (out / name).is_file(), name
    text = (out / "report.md").read_text()
    assert "## Safety criteria" in text and "lbmpc campaign replay" in text
    s = summarise(out)
    assert s.complete and s.n_flights_done == 6
    assert {r["class"] for r in s.table} >= {"all", "none"}
    write_report(s, tmp_path / "elsewhere")
    assert (tmp_path / "elsewhere" / "report.html").is_file()
    # Regression: the HTML template (report.html.j2) was not autoescaped.
    odd = dataclasses.replace(s, folder=tmp_path / "<b>odd</b>")
    page = (write_report(odd, tmp_path / "escaped") and tmp_path / "escaped" / "report.html")
    assert "&lt;b&gt;odd&lt;/b&gt;" in page.read_text() and "<b>odd</b>" not in page.read_text()
    assert main(["campaign", "run", str(cfg), "--out", str(out), "--workers", "0"]) == 2
    assert main(["campaign", "replay", str(out), "1", "--controller", "linear"]) == 0
    assert (out / "replay" / "draw_000001_linear" / "trajectory.csv").is_file()
    assert main(["campaign", "replay", str(out), "1", "--controller", "nope"]) == 2
    assert main(["campaign", "resume", str(tmp_path / "nothing")]) == 2
    bad = tmp_path / "bad.toml"
    bad.write_text("[campaign]\ndraws = -1\n")
    assert main(["campaign", "run", str(bad), "--out", str(tmp_path / "b")]) == 2


def test_unreachable_scheduler_is_a_clear_error_within_seconds(tmp_path: Path) -> None:
    import socket

    from lbmpc.cli import main

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    cfg = tmp_path / "s.toml"
    cfg.write_text("[campaign]\ndraws = 1\nduration = 1.0\n")
    t0 = time.monotonic()
    code = main(["campaign", "run", str(cfg), "--out", str(tmp_path / "s"), "--scheduler",
                 f"tcp://127.0.0.1:{port}", "--no-progress"])
    # The command first builds the controllers (a bad option is an error before anything
    # runs; ~1-2 s), then gives up on the scheduler after 10 s.
    assert code == 2 and time.monotonic() - t0 < 20
    # Nothing was flown: no store is left behind, the same command can run again; the
    # folder this run created is gone too (regression: an empty folder was left), a
    # folder that was there before stays.
    assert not (tmp_path / "s").exists()
    (tmp_path / "mine").mkdir()
    assert main(["campaign", "run", str(cfg), "--out", str(tmp_path / "mine"), "--scheduler",
                 f"tcp://127.0.0.1:{port}", "--no-progress"]) == 2
    assert (tmp_path / "mine").is_dir() and not any((tmp_path / "mine").iterdir())


FAILING = """[campaign]
draws = 1
duration = 8.0
controllers = ["linear"]
[controllers.linear]
kind = "linear"
preset = "paper"
[setpoints]
patterns = {diagonal = 1.0}
[faults]
window = [2.0, 6.0]
[faults.outlier]
probability = 1.0
size = 1.0
[faults.frozen]
probability = 1.0
duration = 0.5
"""


def test_run_and_report_exit_1_when_a_safety_criterion_fails(tmp_path: Path, capsys) -> None:
    """Regression: `campaign run` exited 0 on a campaign whose criteria failed (the paper's
    formulation under a 1 m outlier and a frozen sensor touches the ground)."""
    from lbmpc.cli import main

    cfg = tmp_path / "f.toml"
    cfg.write_text(FAILING)
    out = tmp_path / "f"
    assert main(["campaign", "run", str(cfg), "--out", str(out), "--workers", "0",
                 "--no-progress"]) == 1
    captured = capsys.readouterr()
    assert "FAIL" in captured.out and "a safety criterion failed" in captured.err
    assert main(["campaign", "report", str(out)]) == 1


def test_a_bad_controller_option_is_refused_before_anything_runs(tmp_path: Path, capsys) -> None:
    from lbmpc.cli import main

    for bad in ('preset = "bogus"', "horizon = -3"):
        cfg = tmp_path / "c.toml"
        cfg.write_text(f'[campaign]\ndraws = 1\nduration = 1.0\n[controllers.lbmpc]\n'
                       f'kind = "lbmpc"\n{bad}\n')
        out = tmp_path / "c"
        assert main(["campaign", "run", str(cfg), "--out", str(out), "--workers", "0",
                     "--no-progress"]) == 2
        err = capsys.readouterr().err
        assert "controllers.lbmpc" in err and "Traceback" not in err
        assert not (out / "campaign.sqlite").exists()


def test_an_out_that_is_a_file_and_an_empty_store_are_clear(tmp_path: Path, capsys) -> None:
    from lbmpc.cli import main

    cfg = tmp_path / "q.toml"
    cfg.write_text("[campaign]\ndraws = 1\nduration = 1.0\n")
    (tmp_path / "file").write_text("not a folder")
    assert main(["campaign", "run", str(cfg), "--out", str(tmp_path / "file"), "--workers",
                 "0", "--no-progress"]) == 2
    assert "is a file" in capsys.readouterr().err
    # A store with no flight yet (Ctrl-C before the first batch): a report, not a crash,
    # and not a verdict.
    spec = load_spec(cfg)
    CampaignStore.create(tmp_path / "e", spec_json=spec.to_json(), spec_hash=spec.digest,
                         meta={}, draw_columns=DRAW_COLUMNS_FOR_TEST,
                         result_columns=RESULT_COLUMNS).close()
    assert main(["campaign", "report", str(tmp_path / "e")]) == 1
    assert "incomplete: 0 of 2 flights" in capsys.readouterr().out
    assert (tmp_path / "e" / "report.md").is_file()


@pytest.mark.parametrize(("field", "value"), [("duration", float("nan")), ("duration", -1.0),
                                              ("batch_size", 0), ("draws", "x"),
                                              ("draws", 2.5), ("controllers", ("lbmpc",))])
def test_a_spec_built_in_python_is_checked_like_a_toml_file(field, value) -> None:
    with pytest.raises(ConfigError, match=field):
        CampaignSpec(**{field: value})


def test_a_campaign_prints_no_controller_warnings(tmp_path: Path) -> None:
    """Regression: the workers printed raw LBMPCFallbackWarning / SetpointProjectionWarning
    lines (the store counts fallbacks; the CLI silences them only in its own process)."""
    import warnings

    from lbmpc.mpc.controller import LBMPCWarning

    spec = load_spec(Path(__file__).resolve().parents[1] / "configs" / "campaign-quick.toml")
    spec = dataclasses.replace(spec, draws=8, duration=8.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        run_campaign(spec, tmp_path / "w", settings=IN_PROCESS)
    assert [w for w in caught if issubclass(w.category, LBMPCWarning)] == []
    with CampaignStore.open(tmp_path / "w") as s:  # the fallbacks are counted, not lost
        assert len(s.result_rows()) == 16

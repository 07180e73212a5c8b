"""Regression tests of four leftovers: ``--overwrite`` with a set-up error keeps the old
results; ``campaign run --overwrite`` never leaves the old campaign's report beside the new
store; a failed ``report --from-results`` keeps the earlier results loadable; copies of
the gym environment and of the rotorpy plant are independent."""

from __future__ import annotations

import copy
import importlib.util
import json
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from lbmpc.cli import main
from lbmpc.outputs import (
    ASIDE_PREFIX,
    MANIFEST_NAME,
    IncompleteOutputError,
    OutputFolder,
    check_file,
    read_manifest,
)


def _snapshot(root: Path) -> dict[str, bytes | None]:
    """Every path under ``root`` with its bytes (None for a folder)."""
    return {p.relative_to(root).as_posix(): (p.read_bytes() if p.is_file() else None)
            for p in sorted(root.rglob("*"))}


def _earlier_result(folder: Path, command: str = "lbmpc hover") -> dict[str, bytes | None]:
    """A complete earlier run in ``folder`` (as a command leaves it); its snapshot."""
    with OutputFolder.create(folder, command=command) as out:
        out.write_json("metrics.json", {"summary": {"earlier": True}})
        out.write_text("trajectory_lbmpc.csv", "t,x1\n0,1\n", rows=1)
        out.write_text("close/metrics.json", "{}\n")
    assert read_manifest(folder).status == "complete"
    return _snapshot(folder)


def _errors(err: str) -> list[str]:
    """stderr's lines, without numba's compile notices (a cold cache prints them)."""
    return [ln for ln in err.strip().splitlines() if ln and not ln.startswith("lbmpc: compil")]


# ------------------------------------------- 1. --overwrite with a set-up error keeps the old


EXACT = '[controller]\nterminal_set = "exact"\n'
ROTORPY = importlib.util.find_spec("rotorpy") is not None

#: (command line before --out, exit code, the error line's start; None: no error line).
SET_UP_ERRORS = [
    pytest.param(["hover", "--duration", "1", "--warmup", "0.5", "--terminal-set", "exact"], 2,
                 "lbmpc hover: error: --terminal-set exact: the exact terminal set Ω is empty",
                 id="hover"),
    pytest.param(["step", "--quick", "--terminal-set", "exact"], 2,
                 "lbmpc step: error: --terminal-set exact", id="step"),
    pytest.param(["mislearning", "--terminal-set", "exact"], 2,
                 "lbmpc mislearning: error: --terminal-set", id="mislearning"),
    pytest.param(["ground-effect", "--terminal-set", "exact"], 2,
                 "lbmpc ground-effect: error: --terminal-set", id="ground-effect"),
    pytest.param(["demo", "--duration", "3", "--config", "{cfg}"], 2,
                 "lbmpc demo: error: --terminal-set", id="demo"),
    # The last scenario's controller cannot be built: it was built after the first
    # scenarios' results were written.
    pytest.param(["report", "--quick", "--config-dir", "{cfg_dir}"], 2,
                 "lbmpc report: error: --terminal-set", id="report"),
    pytest.param(["check-model", "--quick", "--set", "bogus=1"], 2,
                 "lbmpc check-model: error: --set: QuadrotorTruth has no field 'bogus'",
                 id="check-model"),
    pytest.param(["sets", "--save", "--max-seconds", "-5"], 2,
                 "lbmpc sets: error: --max-seconds must be finite and > 0", id="sets-option"),
    pytest.param(["sets", "--save", "--plot", "--max-seconds", "0.0001"], 1, None,
                 id="sets-no-alpha-certified"),
    pytest.param(["simulate", "--setpoint", "0", "0", "9"], 2,
                 "lbmpc simulate: error: --setpoint", id="simulate"),
    pytest.param(["campaign", "run", "{campaign_cfg}", "--workers", "0"], 2,
                 "lbmpc campaign: error: {campaign_cfg}: controllers.linear: TerminalSetError",
                 id="campaign-run"),
    pytest.param(["study", "learning", "--quick", "--plants", "rotorpy", "--workers", "0"], 2,
                 "lbmpc study: error: --plants rotorpy needs rotorpy", id="study",
                 marks=pytest.mark.skipif(ROTORPY, reason="rotorpy is installed: --plants "
                                          "rotorpy is no set-up error")),
]


@pytest.mark.parametrize(("command", "code", "error"), SET_UP_ERRORS)
def test_overwrite_with_a_set_up_error_leaves_the_old_folder_as_it_was(
        command, code, error, tmp_path, capsys) -> None:
    """Regression: ``--overwrite`` cleared the folder, then the set-up failed (an empty
    exact Ω, an option only the computation checked, a truth field that does not exist):
    an empty folder, the old results lost. Now nothing is removed before the set-up has
    succeeded and the run has written a result: the folder is the same, byte for byte."""
    (tmp_path / "cfg").mkdir()
    (tmp_path / "cfg" / "hover.toml").write_text(EXACT)
    (tmp_path / "exact.toml").write_text(EXACT)
    (tmp_path / "campaign.toml").write_text(
        '[campaign]\ndraws = 1\nduration = 1.0\ncontrollers = ["linear"]\n'
        '[controllers.linear]\nterminal_set = "exact"\n')
    fill = {"{cfg}": str(tmp_path / "exact.toml"), "{cfg_dir}": str(tmp_path / "cfg"),
            "{campaign_cfg}": str(tmp_path / "campaign.toml")}
    argv = [fill.get(a, a) for a in command]
    out = tmp_path / "out"
    before = _earlier_result(out)
    capsys.readouterr()
    assert main([*argv, "--out", str(out), "--overwrite", "--no-progress"]) == code
    assert _snapshot(out) == before
    if error is not None:
        err = _errors(capsys.readouterr().err)
        assert len(err) == 1 and err[0].startswith(error.replace(
            "{campaign_cfg}", fill["{campaign_cfg}"])), err


def test_ctrl_c_before_the_first_result_keeps_the_old_folder(tmp_path, monkeypatch,
                                                             capsys) -> None:
    """While the run flies, the old results are set aside (the folder holds the new
    manifest only); Ctrl-C before anything is written puts them back as they were."""
    from lbmpc.quadrotor import scenarios

    out = tmp_path / "out"
    before = _earlier_result(out)
    seen = []

    def stop(*args, **kwargs):
        names = sorted(p.name for p in out.iterdir())
        seen.append((names, read_manifest(out).status))
        raise KeyboardInterrupt

    monkeypatch.setattr(scenarios, "run_closed_loop", stop)
    assert main(["hover", "--duration", "1", "--warmup", "0.5", "--out", str(out),
                 "--overwrite", "--no-progress"]) == 130
    ((names, status),) = seen
    assert names[0].startswith(ASIDE_PREFIX) and names[1:] == [MANIFEST_NAME]
    assert status == "running"
    assert _snapshot(out) == before


def test_overwrite_replaces_the_old_results_once_the_run_ends(tmp_path) -> None:
    out = tmp_path / "out"
    _earlier_result(out)
    with OutputFolder.create(out, overwrite=True) as folder:
        assert folder.replacing
        folder.write_text("new.txt", "new")
    assert sorted(p.name for p in out.iterdir()) == [MANIFEST_NAME, "new.txt"]
    assert sorted(read_manifest(out).files) == ["new.txt"]
    # A run that fails after writing: the old results are gone, the folder says failed.
    _earlier_result(tmp_path / "b")
    with pytest.raises(RuntimeError), OutputFolder.create(tmp_path / "b", overwrite=True) as f:
        f.write_text("half.txt", "x")
        raise RuntimeError("later")
    assert sorted(p.name for p in (tmp_path / "b").iterdir()) == ["half.txt", MANIFEST_NAME]
    assert read_manifest(tmp_path / "b").status == "failed"
    # A set-up error or Ctrl-C before the first file: the old results, as they were.
    for exc in (RuntimeError, KeyboardInterrupt):
        before = _earlier_result(tmp_path / exc.__name__)
        with pytest.raises(exc), OutputFolder.create(tmp_path / exc.__name__, overwrite=True):
            raise exc("the controller cannot be built")
        assert _snapshot(tmp_path / exc.__name__) == before


def test_the_controllers_are_built_once_before_the_folder_is_touched(tmp_path, monkeypatch,
                                                                     capsys) -> None:
    """A scenario command builds what it will fly first (the flights take those
    controllers: nothing is built twice, an exact Ω takes 1.5 min)."""
    from lbmpc import quadrotor as quad

    real = quad.make_controller
    out = tmp_path / "results" / "hover"
    calls = []

    def counted(kind, **options):
        calls.append((kind, (tmp_path / "results").exists()))
        return real(kind, **options)

    monkeypatch.setattr(quad, "make_controller", counted)
    assert main(["hover", "--duration", "1", "--warmup", "0.5", "--out", str(out),
                 "--no-progress"]) == 0
    assert calls == [("lbmpc", False), ("linear", False)]


def test_a_controller_built_ahead_flies_as_one_built_at_the_time() -> None:
    from lbmpc.quadrotor.scenarios import (
        HoverScenario,
        MislearningScenario,
        built_ahead,
        run_hover_scenario,
        run_mislearning_scenario,
        scenario_controllers,
    )

    for run, sc in ((run_hover_scenario, HoverScenario(duration=1.0, warmup=0.5, seed=3)),
                    (run_mislearning_scenario, MislearningScenario(duration=14.0, learn_on=3.0,
                                                                   final_window=3.0))):
        plain = run(sc)
        with built_ahead(scenario_controllers(sc)):
            ahead = run(sc)
        for label, traj in plain.trajectories.items():
            np.testing.assert_array_equal(traj.x_true, ahead.trajectories[label].x_true)
            np.testing.assert_array_equal(traj.u, ahead.trajectories[label].u)


# ---------------------------------- 2. campaign run --overwrite: no stale report, a manifest


#: What ``campaign run`` and ``campaign report`` write beside the store (the issue's names).
OLD_REPORT = ("report.md", "report.html", "summary.json", "outcomes.png", "final_error.png",
              "min_height.png", "excursion.png")
A_SPEC = '[campaign]\nseed = 1\ndraws = 2\nduration = 2.0\ncontrollers = ["linear"]\nbatch_size = 1\n'
B_SPEC = '[campaign]\nseed = 2\ndraws = 4\nduration = 2.0\ncontrollers = ["linear"]\nbatch_size = 1\n'


def _campaign(tmp_path: Path) -> tuple[Path, Path, Path]:
    """A complete campaign A in ``tmp_path/c`` (its report written); the specs A and B."""
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text(A_SPEC)
    b.write_text(B_SPEC)
    out = tmp_path / "c"
    assert main(["campaign", "run", str(a), "--out", str(out), "--workers", "0",
                 "--no-progress"]) == 0
    assert (out / "report.md").is_file()
    return out, a, b


def _stop_flight(monkeypatch, at: int, exc: type[BaseException]) -> None:
    """The ``at``-th flight (1-based) raises ``exc``."""
    from lbmpc.campaign import engine

    real, n = engine.fly, [0]

    def fly(*args, **kwargs):
        n[0] += 1
        if n[0] == at:
            raise exc("stop")
        return real(*args, **kwargs)

    monkeypatch.setattr(engine, "fly", fly)


def _store(out: Path) -> tuple[int, int]:
    """(seed of the stored spec, flights stored)."""
    from lbmpc.campaign.engine import open_campaign

    store, spec = open_campaign(out)
    with store:
        return spec.seed, len(store.done())


@pytest.mark.parametrize(("exc", "code", "status", "stored"), [
    (KeyboardInterrupt, 130, "interrupted", 2), (RuntimeError, 1, "incomplete", 3)],
    ids=["ctrl-c", "failed-batch"])
def test_campaign_overwrite_that_stops_leaves_no_report_of_the_old_campaign(
        exc, code, status, stored, tmp_path, monkeypatch, capsys) -> None:
    """Regression: the old campaign's report.md, report.html and summary.json stayed
    beside the new, partial store (they described another campaign)."""
    out, _a, b = _campaign(tmp_path)
    _stop_flight(monkeypatch, 3, exc)
    assert main(["campaign", "run", str(b), "--out", str(out), "--overwrite", "--workers",
                 "0", "--no-progress"]) == code
    names = sorted(p.name for p in out.iterdir())
    assert not set(OLD_REPORT) & set(names), names  # nothing of the old campaign
    assert names == ["campaign.sqlite", MANIFEST_NAME]
    man = read_manifest(out)
    assert man.status == status and man.data["reason"]
    assert sorted(man.files) == ["campaign.sqlite"]
    assert _store(out) == (2, stored)  # the new campaign's, none of the old


def test_campaign_that_fails_after_a_flight_says_failed(tmp_path, monkeypatch, capsys) -> None:
    from lbmpc.campaign.store import CampaignStore

    out, _a, b = _campaign(tmp_path)
    real, n = CampaignStore.write, [0]

    def write(self, draws, results):
        n[0] += 1
        if n[0] == 2:
            raise OSError(28, "No space left on device")
        return real(self, draws, results)

    monkeypatch.setattr(CampaignStore, "write", write)
    assert main(["campaign", "run", str(b), "--out", str(out), "--overwrite", "--workers",
                 "0", "--no-progress"]) == 1
    assert sorted(p.name for p in out.iterdir()) == ["campaign.sqlite", MANIFEST_NAME]
    man = read_manifest(out)
    assert man.status == "failed" and "No space left" in man.data["reason"]


def test_campaign_overwrite_stopped_before_any_flight_keeps_the_old_campaign(
        tmp_path, monkeypatch, capsys) -> None:
    out, _a, b = _campaign(tmp_path)
    before = _snapshot(out)
    _stop_flight(monkeypatch, 1, KeyboardInterrupt)
    assert main(["campaign", "run", str(b), "--out", str(out), "--overwrite", "--workers",
                 "0", "--no-progress"]) == 130
    assert _snapshot(out) == before
    assert "holds the campaign it held before" in capsys.readouterr().err


def test_resume_removes_the_report_of_fewer_flights_and_keeps_the_manifest_true(
        tmp_path, monkeypatch, capsys) -> None:
    b = tmp_path / "b.toml"
    b.write_text(B_SPEC)
    out = tmp_path / "c"
    _stop_flight(monkeypatch, 2, KeyboardInterrupt)
    assert main(["campaign", "run", str(b), "--out", str(out), "--workers", "0",
                 "--no-progress"]) == 130
    assert read_manifest(out).status == "interrupted"
    # A report of the unfinished campaign: recorded, the status kept.
    assert main(["campaign", "report", str(out)]) == 1
    man = read_manifest(out)
    assert man.status == "interrupted" and set(OLD_REPORT) <= set(man.files)
    # A resume that stores one more flight, then stops: that report described 1 flight.
    monkeypatch.undo()
    _stop_flight(monkeypatch, 2, KeyboardInterrupt)
    assert main(["campaign", "resume", str(out), "--workers", "0", "--no-progress"]) == 130
    assert not any((out / name).exists() for name in OLD_REPORT)
    assert read_manifest(out).status == "interrupted" and _store(out) == (2, 2)
    monkeypatch.undo()
    assert main(["campaign", "resume", str(out), "--workers", "0", "--no-progress"]) == 0
    man = read_manifest(out)
    assert man.status == "complete" and [u["status"] for u in man.data["updates"]] == [
        "interrupted", "interrupted", "complete"]
    check_file(out / "report.md")
    assert json.loads((out / "summary.json").read_text())["n_flights_done"] == 4


def test_run_campaign_overwrite_removes_the_old_report_trajectories_and_replays(
        tmp_path, monkeypatch) -> None:
    """The library's ``run_campaign(..., overwrite=True)`` (no manifest): the old report,
    trajectories and replays go before the new store is made."""
    from lbmpc.campaign.engine import run_campaign
    from lbmpc.campaign.executor import ExecutorSettings
    from lbmpc.campaign.report import summarise, write_report
    from lbmpc.campaign.spec import load_spec

    out, a, b = tmp_path / "c", tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text(A_SPEC)
    b.write_text(B_SPEC)
    here = ExecutorSettings(workers=0, progress=False)
    run_campaign(load_spec(a), out, settings=here)
    write_report(summarise(out))
    assert sorted(p.name for p in out.iterdir()) == sorted(["campaign.sqlite", *OLD_REPORT])
    for sub in ("trajectories/draw_000000_linear.npz", "replay/draw_000000_linear/x.csv"):
        (out / sub).parent.mkdir(parents=True, exist_ok=True)
        (out / sub).write_text("old")
    _stop_flight(monkeypatch, 3, KeyboardInterrupt)
    with pytest.raises(KeyboardInterrupt):
        run_campaign(load_spec(b), out, settings=here, overwrite=True)
    assert sorted(p.name for p in out.iterdir()) == ["campaign.sqlite"]


def test_write_report_writes_the_report_files(tmp_path) -> None:
    from lbmpc.campaign.engine import run_campaign
    from lbmpc.campaign.executor import ExecutorSettings
    from lbmpc.campaign.report import REPORT_FILES, summarise, write_report
    from lbmpc.campaign.spec import load_spec

    (tmp_path / "a.toml").write_text(A_SPEC)
    run_campaign(load_spec(tmp_path / "a.toml"), tmp_path / "c",
                 settings=ExecutorSettings(workers=0, progress=False))
    written = write_report(summarise(tmp_path / "c"), tmp_path / "r")
    assert sorted(p.name for p in written) == sorted(REPORT_FILES) == sorted(OLD_REPORT)


def test_campaign_run_overwrite_takes_a_campaign_without_a_manifest(tmp_path, capsys) -> None:
    """A campaign made by the library (or an earlier lbmpc) has no manifest: its store
    marks it as lbmpc's, so --overwrite may replace it."""
    from lbmpc.campaign.engine import run_campaign
    from lbmpc.campaign.executor import ExecutorSettings
    from lbmpc.campaign.spec import load_spec

    out, a, b = tmp_path / "c", tmp_path / "a.toml", tmp_path / "b.toml"
    a.write_text(A_SPEC)
    b.write_text(B_SPEC)
    run_campaign(load_spec(a), out, settings=ExecutorSettings(workers=0, progress=False))
    assert main(["campaign", "run", str(b), "--out", str(out), "--workers", "0",
                 "--no-progress"]) == 2
    assert "holds another campaign" in capsys.readouterr().err
    assert main(["campaign", "run", str(b), "--out", str(out), "--overwrite", "--workers", "0",
                 "--no-progress"]) == 0
    assert read_manifest(out).status == "complete" and _store(out) == (2, 4)


# ----------------------------- 3. a failed report --from-results keeps the earlier results


HOVER = {"lbmpc": {"rms_error_m": {"x1": 0.01, "x2": 0.01, "x3": 0.02}},
         "linear": {"rms_error_m": {"x1": 0.01, "x2": 0.01, "x3": 0.09}}}


def _report_folder(root: Path) -> Path:
    """A folder as ``lbmpc report`` leaves it: one manifest vouching for every scenario's
    files, then the report rendered from them (``--from-results``)."""
    with OutputFolder.create(root, command="lbmpc report") as out:
        out.write_json("hover/metrics.json", {"summary": HOVER})
    assert main(["report", "--out", str(root), "--from-results"]) == 0
    return root


def test_report_from_results_reads_a_report_folder(tmp_path, capsys) -> None:
    """Regression: ``--from-results`` marked the folder "running" before reading it, so
    its own files were refused ("its folder is running") and the folder was left
    "failed": a folder written by ``lbmpc report`` could never be rendered again."""
    root = _report_folder(tmp_path / "report")
    man = read_manifest(root)
    assert man.status == "complete" and {"report.md", "claims.json"} <= set(man.files)
    assert man.data["updates"][-1]["status"] == "complete"
    check_file(root / "hover" / "metrics.json")
    check_file(root / "report.md")


def test_a_failed_re_rendering_keeps_the_earlier_results_loadable(tmp_path, capsys) -> None:
    """Regression: a failing ``--from-results`` left the folder "failed": its earlier,
    complete files could no longer be loaded (not even by the next --from-results)."""
    root = _report_folder(tmp_path / "report")
    before = _snapshot(root)
    (tmp_path / "study").mkdir()
    (tmp_path / "study" / "study.json").write_text("{}")  # no manifest vouches for it
    capsys.readouterr()
    assert main(["report", "--out", str(root), "--from-results", "--study",
                 str(tmp_path / "study")]) == 2
    err = _errors(capsys.readouterr().err)
    assert len(err) == 1 and err[0].startswith("lbmpc report: error: ")
    after = _snapshot(root)
    assert {k: v for k, v in after.items() if k != MANIFEST_NAME} == {
        k: v for k, v in before.items() if k != MANIFEST_NAME}
    man = read_manifest(root)
    assert man.status == "complete"
    last = man.data["updates"][-1]
    assert last["status"] == "failed" and "IncompleteOutputError" in last["reason"]
    assert last["changed_files"] == []
    for name in ("hover/metrics.json", "report.md", "report.html", "claims.json"):
        check_file(root / name)
    assert main(["report", "--out", str(root), "--from-results"]) == 0


def test_a_report_that_cannot_be_rendered_leaves_the_old_one(tmp_path, monkeypatch,
                                                             capsys) -> None:
    import lbmpc.cli.report as report_cli

    root = _report_folder(tmp_path / "report")
    before = _snapshot(root)

    def broken(*args, **kwargs):
        raise ValueError("the template is broken")

    monkeypatch.setattr(report_cli, "render_html", broken)
    assert main(["report", "--out", str(root), "--from-results"]) == 2
    after = _snapshot(root)
    for name in ("claims.json", "report.md", "report.html"):
        assert after[name] == before[name], name  # rendered before anything is written
        check_file(root / name)


def test_a_report_whose_writing_fails_halfway_names_the_replaced_file(tmp_path, monkeypatch,
                                                                      capsys) -> None:
    """A disk that fills up after claims.json: the manifest keeps the earlier files and
    says which one the failed update replaced; that one is refused, the others load."""
    import lbmpc.cli.report as report_cli

    root = _report_folder(tmp_path / "report")

    def full(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(report_cli, "atomic_write", full)  # report.md and report.html
    claims = json.loads((root / "claims.json").read_text())
    claims[0]["reproduced"] = "changed"

    real_write_json = report_cli.write_json

    def write_changed(path, data):
        return real_write_json(path, claims if path.name == "claims.json" else data)

    monkeypatch.setattr(report_cli, "write_json", write_changed)
    assert main(["report", "--out", str(root), "--from-results"]) == 1
    man = read_manifest(root)
    assert man.status == "complete" and man.data["updates"][-1]["status"] == "failed"
    assert "claims.json" in man.data["updates"][-1]["changed_files"]
    with pytest.raises(IncompleteOutputError, match="changed after the run"):
        check_file(root / "claims.json")
    check_file(root / "hover" / "metrics.json")
    check_file(root / "report.md")


def test_a_failed_update_of_a_folder_without_a_manifest_leaves_none(tmp_path) -> None:
    (tmp_path / "a.txt").write_text("mine")
    with pytest.raises(ValueError), OutputFolder.reopen(tmp_path):
        raise ValueError("nothing to report")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.txt"]
    with pytest.raises(ValueError), OutputFolder.reopen(tmp_path) as folder:
        folder.write_text("b.txt", "half")
        raise ValueError("later")
    assert read_manifest(tmp_path).status == "failed"  # files no run vouches for: says so


# ------------------------------------------- 4. copies of the gym env and the rotorpy plant

COPIES = [copy.copy, copy.deepcopy]


@pytest.mark.parametrize("how", COPIES, ids=["copy", "deepcopy"])
def test_a_copied_gym_environment_is_independent(how) -> None:
    """Regression: ``copy.copy(env)`` shared the simulator and gymnasium's generator:
    stepping the copy moved the original."""
    pytest.importorskip("gymnasium")
    from lbmpc.quadrotor.gym_env import QuadrotorEnv

    env = QuadrotorEnv(max_seconds=1.0)
    env.reset(seed=2)
    env.action_space.seed(5)
    push = env.hover_action() + np.array([0.05, -0.02, 0.5])
    for _ in range(3):
        env.step(push)
    twin = how(env)
    assert twin.simulator is not env.simulator and twin.np_random is not env.np_random
    state, time, rng = env.simulator.state, env.simulator.time, env.np_random.bit_generator.state
    obs_twin = [twin.step(push)[0] for _ in range(5)]
    twin.reset(seed=9)
    sample_twin = [twin.action_space.sample() for _ in range(3)]
    np.testing.assert_array_equal(env.simulator.state, state)
    assert env.simulator.time == time and env.np_random.bit_generator.state == rng
    obs_env = [env.step(push)[0] for _ in range(5)]
    np.testing.assert_array_equal(np.array(obs_env), np.array(obs_twin))  # the same noise
    np.testing.assert_array_equal(np.array([env.action_space.sample() for _ in range(3)]),
                                  np.array(sample_twin))


class _StubMultirotor:
    """What :class:`~lbmpc.quadrotor.rotorpy_plant.RotorpyPlant` uses of rotorpy's
    ``Multirotor``, with its data flow: ``step`` returns a new state dict whose arrays are
    views into one vector (rotorpy's ``_unpack_state``); the attitude follows the command."""

    def __init__(self, params, *, control_abstraction, aero, enable_ground, integrator_kwargs):
        assert control_abstraction == "cmd_ctatt"
        self.mass = float(params["mass"])
        self.g = 9.81
        self.num_rotors = 4
        self.k_eta = float(params["k_eta"])
        self.drag = 0.3

    def step(self, state, control, t_step):
        from scipy.spatial.transform import Rotation

        q = np.asarray(control["cmd_q"], dtype=float)
        force = control["cmd_thrust"] * Rotation.from_quat(q).apply([0.0, 0.0, 1.0])
        acc = force / self.mass - np.array([0.0, 0.0, self.g]) + self.drag * (
            np.asarray(state["wind"]) - np.asarray(state["v"]))
        s = np.concatenate([state["x"] + t_step * np.asarray(state["v"]),
                            state["v"] + t_step * acc, q, np.zeros(3), state["wind"],
                            state["rotor_speeds"]])
        return {"x": s[0:3], "v": s[3:6], "q": s[6:10], "w": s[10:13], "wind": s[13:16],
                "rotor_speeds": s[16:]}


class _GustyWind:
    """A rotorpy wind profile (``update(t, position)``) that changes with time."""

    def update(self, t, position):
        return np.array([0.5 * t, 0.0, 0.0])


def _rotorpy_plant_module(monkeypatch):
    """:mod:`lbmpc.quadrotor.rotorpy_plant` loaded against a stub of rotorpy (rotorpy is an
    optional extra), under a private name: the real module and rotorpy stay unloaded."""
    import lbmpc.quadrotor

    params = types.ModuleType("rotorpy.vehicles.hummingbird_params")
    params.quad_params = {"mass": 0.5, "k_eta": 5.57e-06, "motor_noise_std": 0.0}  # type: ignore[attr-defined]
    multirotor = types.ModuleType("rotorpy.vehicles.multirotor")
    multirotor.Multirotor = _StubMultirotor  # type: ignore[attr-defined]
    for name, module in (("rotorpy", types.ModuleType("rotorpy")),
                         ("rotorpy.vehicles", types.ModuleType("rotorpy.vehicles")),
                         ("rotorpy.vehicles.hummingbird_params", params),
                         ("rotorpy.vehicles.multirotor", multirotor)):
        monkeypatch.setitem(sys.modules, name, module)
    path = Path(lbmpc.quadrotor.__file__).parent / "rotorpy_plant.py"
    spec = importlib.util.spec_from_file_location("_rotorpy_plant_on_a_stub", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _check_independent_copies(plant_class, how, **options) -> None:
    plant = plant_class(substeps=2, seed=3, wind=_GustyWind(), **options)
    plant.reset()
    u = [0.05, -0.03, 14.5]
    for _ in range(3):
        plant.step(u)
    twin = how(plant)
    assert twin.vehicle is not plant.vehicle
    before = (plant.state, plant.time, plant.n_steps, plant.last_output,
              {k: v.copy() for k, v in plant.rotorpy_state.items()})
    ys_twin = [twin.step(u) for _ in range(4)]
    twin.vehicle.mass = 2.0  # the copy's vehicle is its own
    after = (plant.state, plant.time, plant.n_steps, plant.last_output, plant.rotorpy_state)
    for a, b in zip(before[:4], after[:4], strict=True):
        np.testing.assert_array_equal(a, b)
    for key, value in before[4].items():  # the wind the copy's step wrote: its own dict
        np.testing.assert_array_equal(after[4][key], value, err_msg=key)
    assert plant.vehicle.mass != 2.0
    ys_plant = [plant.step(u) for _ in range(4)]
    np.testing.assert_array_equal(np.array(ys_plant), np.array(ys_twin))  # the same noise


@pytest.mark.parametrize("how", COPIES, ids=["copy", "deepcopy"])
def test_a_copied_rotorpy_plant_is_independent_on_a_stub_of_rotorpy(how, monkeypatch) -> None:
    """Regression: ``copy.copy(plant)`` shared the rotorpy vehicle, the rotorpy state dict
    (which ``step`` writes the wind into) and the noise generator."""
    module = _rotorpy_plant_module(monkeypatch)
    _check_independent_copies(module.RotorpyPlant, how)


@pytest.mark.parametrize("how", COPIES, ids=["copy", "deepcopy"])
def test_a_copied_rotorpy_plant_is_independent(how) -> None:
    pytest.importorskip("rotorpy", reason="rotorpy (extra 'rotorpy') is not installed: the "
                        "stub test above covers the copy")
    from lbmpc.quadrotor.rotorpy_plant import RotorpyPlant

    _check_independent_copies(RotorpyPlant, how)


def test_osqp_refuses_a_linear_system_solver_its_algebra_does_not_have() -> None:
    """Regression: ``solver_type="indirect"`` passed the settings check and OSQP's setup
    failed on it later (C errors on stderr, ``OSQPException 2``) with the builtin algebra,
    which has the direct solver only."""
    import osqp

    from lbmpc.quadrotor.controllers import make_quadrotor_controller
    from lbmpc.solvers import SOLVERS

    if str(osqp.default_algebra()) != "builtin":
        pytest.skip("the check is for OSQP's builtin algebra")
    assert SOLVERS["osqp"].check_settings({"solver_type": "direct"}) == {"solver_type": "direct"}
    with pytest.raises(ValueError, match="solver_settings: QP solver 'osqp': setting "
                                         "'solver_type' must be one of 'direct', got 'indirect'"
                                         r" \(OSQP's algebra 'builtin' has the direct"):
        make_quadrotor_controller("lbmpc", solver="osqp",
                                  solver_settings={"solver_type": "indirect"})

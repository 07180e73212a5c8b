"""``lbmpc report --seeds N``: the seeds run on the campaign executor, with the same results."""

import argparse
import dataclasses
import json

import pytest

from lbmpc.campaign import executor
from lbmpc.campaign.executor import ExecutorSettings
from lbmpc.cli import main
from lbmpc.cli import report as report_cli
from lbmpc.cli._common import HEALTH_PREFIX, SweepJob, sweep_seeds

#: Shorter still than ``--quick``, to keep the cluster test short.
_SHORT = {"mislearning": {"duration": 8.0, "learn_on": 2.0, "final_window": 2.0},
          "hover": {"duration": 3.0, "warmup": 1.0}}


def _quick_jobs(names):
    args = argparse.Namespace(seed=0, quick=True, config_dir=None)
    return [dataclasses.replace(j, scenario=dataclasses.replace(j.scenario, **_SHORT[j.name]))
            for j in report_cli.scenario_jobs(args) if j.name in names]


def test_two_worker_cluster_gives_the_in_process_summaries():
    jobs = _quick_jobs(("mislearning", "hover"))
    here = sweep_seeds(jobs, [0, 1], ExecutorSettings(workers=0, progress=False))
    there = sweep_seeds(jobs, [0, 1], ExecutorSettings(workers=2, progress=False))
    # The scenarios' summaries in job order (each followed by its flights' health).
    assert [[k for k in s if not k.startswith(HEALTH_PREFIX)] for s in here] == [
        ["mislearning", "hover"]] * 2
    # Bit for bit (NaN included), in seed order.
    assert json.dumps(there) == json.dumps(here)
    assert here[0] != here[1]


# ----------------------------------------------------------------------------- the command, faked

_KEYS = {"step": ("step", "step_close"), "mislearning": ("mislearning",),
         "ground-effect": ("ground_effect",), "hover": ("hover",)}


def _hover_summary(seed):
    rms = 0.5 if seed == 2 else 0.001 * (seed + 1)  # seed 2 misses the 2 cm claim
    return {"lbmpc": {"rms_error_m": {"x1": rms, "x2": rms, "x3": rms}}}


def _fake_scenarios(monkeypatch, fail_at=None, error=ValueError):
    """Cheap execute and seed_summary for every scenario of the report."""

    def execute(sc, opts, cfg, out, *, formats=("png",), progress=None):
        return {}, [f"flew seed {sc.seed}"]

    def summarise_for(name):
        def summarise(sc, opts, cfg):
            if name == "hover" and sc.seed == fail_at:
                raise error(f"boom at seed {sc.seed}")
            return {k: (_hover_summary(sc.seed) if k == "hover" else {}) for k in _KEYS[name]}
        return summarise

    for name, (module, _folder, _keys) in report_cli.SCENARIO_DIRS.items():
        monkeypatch.setattr(module, "execute", execute)
        monkeypatch.setattr(module, "seed_summary", summarise_for(name))


def test_report_seeds_go_through_the_executor_with_the_cli_settings(tmp_path, monkeypatch, capsys,
                                                                    batches_in_process):
    _fake_scenarios(monkeypatch)
    seen = batches_in_process
    code = main(["report", "--out", str(tmp_path), "--seeds", "3", "--seed", "0", "--workers", "3",
                 "--scheduler", "tcp://127.0.0.1:8786", "--no-progress"])
    assert code == 0
    ((settings, n_batches),) = seen
    assert (settings.workers, settings.scheduler, settings.progress) == (3, "tcp://127.0.0.1:8786",
                                                                         False)
    assert n_batches == 4 * 3  # one task per (scenario, seed)
    saved = json.loads((tmp_path / "report_seeds.json").read_text())
    assert saved["seeds"] == [0, 1, 2]
    assert [list(s) for s in saved["summaries"]] == [
        ["step", "step_close", "mislearning", "ground_effect", "hover"]] * 3
    assert [s["hover"] for s in saved["summaries"]] == [_hover_summary(k) for k in range(3)]
    (row,) = saved["claims"]
    assert (row["key"], row["reproduced"], row["evaluated"]) == ("hover.rms", 2, 3)
    assert "Across 3 seeds" in (tmp_path / "report.md").read_text()


def test_report_with_one_seed_starts_no_executor(tmp_path, monkeypatch, capsys):
    _fake_scenarios(monkeypatch)

    def refuse(*args, **kwargs):
        raise AssertionError("run_batches called with --seeds 1")

    monkeypatch.setattr(executor, "run_batches", refuse)
    assert main(["report", "--out", str(tmp_path), "--no-progress"]) == 0
    assert not (tmp_path / "report_seeds.json").exists()
    assert (tmp_path / "report.md").is_file()


def test_a_failed_seed_fails_the_report(tmp_path, monkeypatch, capsys):
    _fake_scenarios(monkeypatch, fail_at=1)
    code = main(["report", "--out", str(tmp_path), "--seeds", "3", "--workers", "0",
                 "--no-progress"])
    assert code == 1
    err = capsys.readouterr().err
    assert "1 of 12 seed runs failed" in err
    assert "hover seed 1: ValueError: boom at seed 1" in err
    assert "Traceback" not in err
    for name in ("report_seeds.json", "claims.json", "report.md"):
        assert not (tmp_path / name).exists()


def test_ctrl_c_in_the_sweep_exits_130_with_one_line(tmp_path, monkeypatch, capsys):
    _fake_scenarios(monkeypatch, fail_at=1, error=KeyboardInterrupt)
    code = main(["report", "--out", str(tmp_path), "--seeds", "2", "--workers", "0",
                 "--no-progress"])
    assert code == 130
    assert capsys.readouterr().err.strip().splitlines() == ["lbmpc report: interrupted"]
    assert not (tmp_path / "report_seeds.json").exists()


@pytest.mark.parametrize(("option", "message"), [
    (["--workers", "-1"], "--workers must be >= 0"),
    (["--scheduler", "localhost:8786"], "scheduler must be an address"),
])
def test_bad_executor_options_are_clean_errors(tmp_path, option, message, capsys):
    assert main(["report", "--out", str(tmp_path), "--seeds", "2", *option]) == 2
    assert message in capsys.readouterr().err


@dataclasses.dataclass(frozen=True)
class _Seeded:
    seed: int = 0


def test_sweep_seeds_merges_jobs_in_order_for_repeated_seeds():
    jobs = [SweepJob("a", _tagged_a, _Seeded(), {}, None), SweepJob("b", _tagged_b, _Seeded(), {}, None)]
    got = sweep_seeds(jobs, [5, 3, 5])
    assert got == [{"a": 5, "b": -5}, {"a": 3, "b": -3}, {"a": 5, "b": -5}]
    assert [list(g) for g in got] == [["a", "b"]] * 3


def _tagged_a(sc, opts, cfg):
    return {"a": sc.seed}


def _tagged_b(sc, opts, cfg):
    return {"b": -sc.seed}

"""Leftovers of a new-user review of the command line, one regression test (or more) each:

1. the manifest records the values a command ran with (``used``), not only the flags as
   given (``options``, where None means "not given": the TOML file's, the scenario's or
   the default value applied);
2. ``check-model`` takes ``--no-progress`` like every other command (one helper);
3. an unknown argument to a subcommand is reported with the subcommand's usage;
4. the state the trajectory files call ``theta1_dot`` has that name in ``check-model``'s
   and ``sets``' output and in the docs (it was ``w1`` and ``θ̇1`` there).

(``lbmpc.dlqr(sys, Q, R)`` is tested in tests/test_model.py.)
"""

from __future__ import annotations

import argparse
import json
import re
from pathlib import Path

import pytest

from lbmpc.cli import build_parser, hover, main, mislearning, step
from lbmpc.outputs import read_manifest
from lbmpc.quadrotor.scenarios import StepScenario

ROOT = Path(__file__).resolve().parents[1]


def _exit_code(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)


def _fake_execute(monkeypatch, module) -> None:
    """The scenario command's flight replaced by nothing: the manifest is written before it."""

    def execute(sc, opts, cfg, out, *, formats=("png",), progress=None, **kw):
        return {}, [f"flew seed {sc.seed}"]

    monkeypatch.setattr(module, "execute", execute)


def _manifest(folder: Path) -> dict:
    man = read_manifest(folder)
    assert man is not None
    return man.data


# ----------------------------------------------------------------------------- 1. manifest


HOVER_TOML = """
[scenario]
seed = 7
duration = 2.0
warmup = 0.5
height = 1.2

[controller]
horizon = 10

[truth]
thrust_ratio = 0.95
"""


def test_manifest_records_the_values_a_toml_config_supplied(tmp_path, monkeypatch, capsys):
    _fake_execute(monkeypatch, hover)
    cfg = tmp_path / "hover.toml"
    cfg.write_text(HOVER_TOML)
    out = tmp_path / "out"
    assert main(["hover", "--config", str(cfg), "--out", str(out), "--no-progress"]) == 0
    man = _manifest(out)
    # As given: the flags were not given, so the parsed options say None ...
    assert man["options"]["seed"] is None and man["options"]["duration"] is None
    assert man["options"]["horizon"] is None
    # ... and "used" says what ran: the file's values, the defaults for the rest.
    used = man["used"]
    assert used["config_file"] == str(cfg)
    sc = used["scenario"]
    assert sc["type"] == "HoverScenario"
    assert (sc["seed"], sc["duration"], sc["warmup"], sc["height"]) == (7, 2.0, 0.5, 1.2)
    assert set(used["controllers"]) == {"lbmpc", "linear"}
    for kind, learning in (("lbmpc", True), ("linear", False)):
        opts = used["controllers"][kind]
        assert opts["horizon"] == 10 and opts["preset"] == "paper"  # the paper's experiment
        assert opts["learning"] is learning
        assert opts["braking_limits"] is False and opts["tilt_limit"] is False  # of the preset
        assert None not in (opts["robust_estimator"], opts["offset_free"], opts["recovery"])
    assert used["truth"]["thrust_ratio"] == 0.95 and used["truth_is_default"] is False


def test_a_flag_overrides_the_toml_value_in_used(tmp_path, monkeypatch, capsys):
    _fake_execute(monkeypatch, hover)
    cfg = tmp_path / "hover.toml"
    cfg.write_text(HOVER_TOML)
    out = tmp_path / "out"
    assert main(["hover", "--config", str(cfg), "--seed", "3", "--horizon", "12",
                 "--preset", "safe", "--out", str(out), "--no-progress"]) == 0
    man = _manifest(out)
    assert man["options"]["seed"] == 3
    used = man["used"]
    assert used["scenario"]["seed"] == 3 and used["scenario"]["warmup"] == 0.5
    lb = used["controllers"]["lbmpc"]
    assert lb["horizon"] == 12 and lb["preset"] == "safe" and lb["braking_limits"] is True


def test_manifest_records_scenario_defaults_without_a_config(tmp_path, monkeypatch, capsys):
    _fake_execute(monkeypatch, step)
    out = tmp_path / "out"
    assert main(["step", "--out", str(out), "--no-progress"]) == 0
    used = _manifest(out)["used"]
    default = StepScenario()
    assert used["config_file"] is None and used["truth_is_default"] is True
    # duration None ("the schedule's length") is recorded as the length flown.
    assert used["scenario"]["duration"] == pytest.approx(default.run_length())
    assert used["scenario"]["repeats"] == default.repeats and used["scenario"]["seed"] == 0
    assert used["controllers"]["lbmpc"]["horizon"] == 15


def test_manifest_records_the_mislearning_upsilon_scale_lbmpc_flies(tmp_path, monkeypatch,
                                                                   capsys):
    _fake_execute(monkeypatch, mislearning)
    out = tmp_path / "out"
    assert main(["mislearning", "--upsilon-scale", "250", "--out", str(out),
                 "--no-progress"]) == 0
    used = _manifest(out)["used"]
    assert used["scenario"]["upsilon_scale"] == 250.0
    assert used["controllers"]["lbmpc"]["upsilon_scale"] == 250.0
    assert used["controllers"]["linear"]["upsilon_scale"] == 1.0


def test_manifest_of_a_seed_sweep_lists_the_seeds(tmp_path, monkeypatch, capsys,
                                                  batches_in_process):
    _fake_execute(monkeypatch, hover)
    monkeypatch.setattr(hover, "seed_summary", lambda sc, opts, cfg: {"hover": {}})
    out = tmp_path / "out"
    assert main(["hover", "--seed", "4", "--seeds", "3", "--workers", "0", "--out", str(out),
                 "--no-progress"]) == 0
    assert _manifest(out)["used"]["seeds"] == [4, 5, 6]


def test_manifest_of_simulate_records_its_defaults(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["simulate", "--duration", "0.5", "--out", str(out), "--no-progress"]) == 0
    man = _manifest(out)
    assert man["options"]["setpoint"] is None
    used = man["used"]
    assert used["scenario"]["setpoint"] == [0.0, 0.0, 1.0] and used["scenario"]["duration"] == 0.5
    assert used["controllers"] == {"lqr": {"multiplier": 8.0, "robust_estimator": True}}


def test_manifest_of_demo_records_the_controllers_flown(tmp_path, monkeypatch, capsys):
    from lbmpc.cli import demo

    def nothing(*args, **kwargs):
        raise KeyboardInterrupt  # stop after the manifest is started; it says "interrupted"

    monkeypatch.setattr(demo, "fly_scenario", nothing)
    out = tmp_path / "out"
    assert main(["demo", "--controllers", "lqr", "offset_free", "--repeats", "2", "--out",
                 str(out), "--no-progress"]) == 130
    assert _manifest(out)["status"] == "interrupted"
    used = _manifest(out)["used"]
    assert set(used["controllers"]) == {"lqr", "offset_free"}
    assert used["controllers"]["offset_free"]["learning"] is False
    assert used["scenario"]["repeats"] == 2 and used["scenario"]["close_hold"] == 0.0


def test_manifest_of_check_model_records_the_samples_drawn(tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["check-model", "--quick", "--box", "safe", "--no-figure", "--out", str(out),
                 "--no-progress"])
    assert code in (0, 1)
    man = _manifest(out)
    assert man["options"]["samples"] == 200_000  # the flag's default; --quick draws fewer
    used = man["used"]
    assert used["n_samples"] == 3000 and used["seed"] == 0
    assert used["truth"]["base"] == "default"
    assert used["box"]["state_upper"][2] == pytest.approx(0.5236, abs=1e-4)  # 30°: the safe box


def test_manifest_of_report_records_each_scenario(tmp_path, monkeypatch, capsys):
    from lbmpc.cli import report

    monkeypatch.setattr(report, "_run", lambda *args, **kw: 0)
    out = tmp_path / "out"
    assert main(["report", "--quick", "--out", str(out), "--no-progress"]) == 0
    used = _manifest(out)["used"]
    assert set(used["scenarios"]) == {"step", "mislearning", "ground-effect", "hover"}
    assert used["scenarios"]["step"]["scenario"]["repeats"] == 2  # --quick
    assert used["scenarios"]["hover"]["controllers"]["lbmpc"]["preset"] == "paper"


# ----------------------------------------------------------------------------- 2. --no-progress


def _walk(parser: argparse.ArgumentParser, name: str = "lbmpc"):
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                yield from _walk(sub, f"{name} {sub_name}")
        else:
            yield name, action


def test_no_progress_is_one_option_with_one_help_and_check_model_has_it():
    found = {name: a for name, a in _walk(build_parser()) if "--no-progress" in a.option_strings}
    assert "lbmpc check-model" in found
    for name in ("lbmpc simulate", "lbmpc step", "lbmpc sets", "lbmpc report",
                 "lbmpc study learning", "lbmpc campaign run"):
        assert name in found
    assert len({a.help for a in found.values()}) == 1, {n: a.help for n, a in found.items()}


def test_check_model_draws_a_progress_bar_unless_no_progress(capsys):
    assert main(["check-model", "--quick", "--box", "safe"]) in (0, 1)
    assert "check-model: samples" in capsys.readouterr().err
    assert main(["check-model", "--quick", "--box", "safe", "--no-progress"]) in (0, 1)
    assert "check-model: samples" not in capsys.readouterr().err


# ----------------------------------------------------------------------------- 3. usage


@pytest.mark.parametrize("argv", [["hover", "--bogus"], ["check-model", "--bogus", "1"],
                                  ["campaign", "run", "x.toml", "--out", "o", "--bogus"],
                                  ["study", "learning", "--bogus"]])
def test_an_unknown_argument_shows_the_subcommand_usage(argv, capsys):
    assert _exit_code(argv) == 2
    err = capsys.readouterr().err
    command = " ".join(a for a in argv if not a.startswith("-") and a not in ("x.toml", "o", "1"))
    assert f"usage: lbmpc {command} " in err
    bad = " ".join(argv[argv.index("--bogus"):])
    assert f"lbmpc {command}: error: unrecognized arguments: {bad}" in err
    assert "usage: lbmpc [-h] [--version] COMMAND" not in err


def test_an_unknown_top_level_argument_keeps_the_top_level_usage(capsys):
    assert _exit_code(["--bogus", "hover"]) == 2
    err = capsys.readouterr().err
    assert "usage: lbmpc [-h]" in err and "lbmpc: error:" in err


# ----------------------------------------------------------------------------- 4. state names


def test_the_attitude_rate_state_has_the_file_column_name_everywhere():
    from lbmpc.quadrotor.model_check import QUADROTOR_STATE_NAMES
    from lbmpc.quadrotor.vehicle import STATE_COLUMNS

    assert QUADROTOR_STATE_NAMES[3] == STATE_COLUMNS[3] == "theta1_dot"
    assert QUADROTOR_STATE_NAMES[7] == STATE_COLUMNS[7] == "theta2_dot"


def test_check_model_output_names_theta1_dot(tmp_path, capsys):
    code = main(["check-model", "--quick", "--box", "safe", "--rate-max", "5", "--out",
                 str(tmp_path), "--no-figure", "--no-progress"])
    assert code in (0, 1)
    out = capsys.readouterr().out
    rows = [ln.split()[0] for ln in out.splitlines() if re.match(r"^theta[12]_dot\s", ln)]
    assert rows == ["theta1_dot", "theta2_dot"]
    assert "|theta1_dot|, |theta2_dot| ≤ 5 rad/s" in out
    assert not re.search(r"\bw[12]?\b", out), out
    data = json.loads((tmp_path / "model_check.json").read_text())
    assert [c["name"] for c in data["result"]["components"]][3] == "theta1_dot"
    help_text = build_parser()._subparsers._group_actions[0].choices["check-model"].format_help()
    assert "|theta1_dot|, |theta2_dot|" in help_text and "w1" not in help_text


def test_sets_output_names_theta1_dot(capsys):
    assert main(["sets", "--alpha", "0.2", "--max-iter", "3", "--no-progress"]) == 0
    out = capsys.readouterr().out
    assert re.search(r"^\s+theta1_dot: F∞ ±", out, re.M) and re.search(r"^\s+theta2_dot: F∞",
                                                                        out, re.M)
    assert "θ̇" not in out


def test_docs_name_the_state_theta1_dot_not_w1():
    files = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]
    for f in files:
        text = f.read_text()
        assert not re.search(r"\bw[12]\b", text), f"{f.name} still names the state w1/w2"
    for f in (ROOT / "README.md", ROOT / "docs" / "safety.md"):
        assert "| theta1_dot, theta2_dot |" in f.read_text()  # the check-model tables' rows
    numbers = (ROOT / "docs" / "quadrotor-numbers.md").read_text()
    assert "x = (x1, ẋ1, θ1, theta1_dot, x2, ẋ2, θ2, theta2_dot, x3, ẋ3)" in numbers

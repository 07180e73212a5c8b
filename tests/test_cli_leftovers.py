"""Leftovers of a new-user review of the command line, one regression test (or more) each:

1. a library error about controller options reached the user in Python's terms
   (``qp_path='per_group' needs solver='daqp'``): it is now said in the flags (or TOML
   keys) the user wrote, with exit status 2, no traceback and nothing written;
2. ``lbmpc step`` takes ``--quick`` (a shortened run for smoke tests) as ``report``,
   ``check-model``, ``campaign run`` and ``study learning`` do;
3. ``lbmpc check-model`` named the states in two notations (``ẋ1``, ``θ1`` beside
   ``theta1_dot``): it now uses the trajectory files' names throughout.

(The messages of ``lbmpc.dlqr`` for mixed call forms are tested in tests/test_model.py.)
"""

from __future__ import annotations

import argparse
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from lbmpc.cli import _common, build_parser, main, step
from lbmpc.cli._common import controller_flags, in_cli_terms
from lbmpc.outputs import read_manifest
from lbmpc.quadrotor.config import ExperimentConfig
from lbmpc.quadrotor.scenarios import StepScenario

ROOT = Path(__file__).resolve().parents[1]


def _subcommand_help(name: str) -> str:
    return build_parser()._subparsers._group_actions[0].choices[name].format_help()


# ----------------------------------------------------------------------------- 1. option errors


def test_qp_path_and_solver_that_do_not_go_together_are_said_as_the_flags(tmp_path, capsys):
    out = tmp_path / "out"
    code = main(["step", "--qp-path", "per_group", "--solver", "osqp", "--out", str(out),
                 "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("lbmpc step: error: --qp-path per_group ")
    assert "it needs --solver daqp and --qp-form qp" in err and "got --solver osqp" in err
    assert "--qp-path full" in err and "--qp-path auto" in err
    assert "qp_path=" not in err and "solver=" not in err and "Traceback" not in err
    assert not out.exists()  # checked before the output folder is touched


def test_the_installed_command_exits_2_without_a_traceback(tmp_path):
    out = tmp_path / "out"
    proc = subprocess.run(
        [sys.executable, "-c", "import sys; from lbmpc.cli import main; sys.exit(main())",
         "step", "--qp-path", "riccati", "--solver", "quadprog", "--qp-form", "lsq",
         "--out", str(out), "--no-progress"],
        capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    line = proc.stderr.strip().splitlines()[-1]
    assert line.startswith("lbmpc step: error: --qp-path riccati is its own solver")
    assert "it takes no --solver quadprog and no --qp-form lsq" in line
    assert not re.search(r"\w=", line), line  # no Python keyword arguments left


@pytest.mark.parametrize("command", ["step", "mislearning", "ground-effect", "hover"])
def test_every_scenario_command_checks_the_combination(command, tmp_path, capsys):
    assert main([command, "--qp-path", "riccati", "--qp-form", "lsq", "--out",
                 str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"lbmpc {command}: error: --qp-path riccati" in err and "--qp-form lsq" in err
    assert not (tmp_path / "out").exists()


def test_a_value_from_the_config_file_is_named_as_its_toml_key(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[controller]\nqp_path = "per_group"\n')
    assert main(["step", "--config", str(cfg), "--solver", "osqp", "--out",
                 str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f'qp_path = "per_group" ({cfg}) solves each group\'s QP with DAQP' in err
    assert "use --qp-path full" in err and "--qp-path auto" in err  # suggestions: flags
    assert "got --solver osqp" in err  # the flag, as typed


def test_a_combination_of_one_kind_names_the_controller(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text('[controller.lbmpc]\nsolver = "osqp"\n')
    assert main(["hover", "--config", str(cfg), "--qp-path", "riccati", "--out",
                 str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--qp-path riccati is its own solver" in err
    assert f'no solver = "osqp" ({cfg})' in err and "(for the lbmpc controller)" in err


def test_a_bad_value_is_said_as_the_flag(tmp_path, capsys):
    assert main(["step", "--theta-weight", "-1", "--out", str(tmp_path / "out"),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "lbmpc step: error: --theta-weight must be finite and > 0, got -1" in err
    assert "theta_weight" not in err


def test_a_bad_toml_value_keeps_its_key(tmp_path, capsys):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[controller]\ntheta_weight = -1.0\n")
    assert main(["step", "--config", str(cfg), "--out", str(tmp_path / "out"),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "[controller" in err and "theta_weight" in err and "--theta-weight" not in err


def test_the_library_error_at_build_time_is_translated_too(tmp_path, capsys, monkeypatch):
    """Without the CLI's own check, the controller's ValueError still reaches the user in
    the flags' terms (main() translates it)."""
    monkeypatch.setattr(_common, "validate_controller_options", lambda *a, **k: None)
    assert main(["step", "--qp-path", "per_group", "--solver", "osqp", "--out",
                 str(tmp_path / "out"), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert ("lbmpc step: error: --qp-path per_group solves each group's QP with DAQP: it "
            "needs --solver daqp and --qp-form qp (the defaults), got --solver osqp") in err
    assert "or --qp-path auto" in err and "qp_path=" not in err


def _args(*argv: str) -> argparse.Namespace:
    return build_parser().parse_args(list(argv))


def test_in_cli_terms_covers_every_controller_flag():
    args = _args("step")
    for f in controller_flags():
        value = True if f.switch else (f.choices[0] if f.choices else 2)
        text = in_cli_terms(f"{f.option}={value!r} is wrong", args)
        assert text.startswith(f"{f.flag} {value} is wrong" if not f.switch else
                               f"{f.flag} is wrong"), text
        assert in_cli_terms(f"{f.option} must be positive", args) == f"{f.flag} must be positive"
    assert in_cli_terms("recovery=False and tilt_limit=True", args) == (
        "--no-recovery and --tilt-limit")


def test_in_cli_terms_leaves_other_words_and_other_commands_alone():
    args = _args("step")
    text = "the QP solver backend failed; solver_settings={'eps': 1}; kind='offset_free'"
    assert in_cli_terms(text, args) == text
    simulate = _args("simulate")  # no --solver there: nothing to name it by
    assert in_cli_terms("solver='osqp' needs qp_path='full'", simulate) == (
        "solver='osqp' needs qp_path='full'")
    assert in_cli_terms("preset='safe' is fine", simulate) == "--preset safe is fine"


# ----------------------------------------------------------------------------- 2. step --quick


def _fake_execute(monkeypatch) -> None:
    def execute(sc, opts, cfg, out, *, formats=("png",), progress=None, **kw):
        return {}, [f"flew {sc.repeats} pairs"]

    monkeypatch.setattr(step, "execute", execute)


def test_step_has_quick_documented_in_help_and_readme():
    text = _subcommand_help("step")
    assert "--quick" in text and "smoke test" in text
    readme = (ROOT / "README.md").read_text()
    assert re.search(r"^lbmpc step --quick\s+# .*smoke test", readme, re.M)


def test_step_quick_shortens_the_scenario_flags_win():
    cfg = ExperimentConfig(scenario={"duration": 45.0, "repeats": 6})
    sc = step.scenario_from_args(_args("step", "--quick"), cfg)
    assert (sc.repeats, sc.settle, sc.duration) == (2, 2.0, None)  # over the TOML values
    assert sc.run_length() == pytest.approx(2.0 + 2 * 3.5 * 2)
    sc = step.scenario_from_args(_args("step", "--quick", "--repeats", "3", "--duration", "9"),
                                 cfg)
    assert (sc.repeats, sc.settle, sc.duration) == (3, 2.0, 9.0)
    plain = step.scenario_from_args(_args("step"), ExperimentConfig())
    assert (plain.repeats, plain.settle) == (StepScenario().repeats, StepScenario().settle)


def test_step_quick_is_the_reports_quick_step(tmp_path, monkeypatch, capsys):
    from lbmpc.cli import report

    assert report._QUICK["step"] == step.QUICK
    _fake_execute(monkeypatch)
    out = tmp_path / "out"
    assert main(["step", "--quick", "--out", str(out), "--no-progress"]) == 0
    assert "flew 2 pairs" in capsys.readouterr().out
    man = read_manifest(out)
    assert man is not None
    assert man.data["options"]["quick"] is True
    assert man.data["used"]["scenario"]["repeats"] == 2
    assert man.data["used"]["scenario"]["settle"] == 2.0


# ----------------------------------------------------------------------------- 3. state names


def test_check_model_names_the_states_as_the_trajectory_files(tmp_path, capsys):
    from lbmpc.quadrotor.model_check import QUADROTOR_STATE_NAMES
    from lbmpc.quadrotor.vehicle import STATE_COLUMNS

    assert QUADROTOR_STATE_NAMES == STATE_COLUMNS
    code = main(["check-model", "--quick", "--box", "safe", "--tilt-max", "20", "--rate-max",
                 "5", "--speed-max", "1", "--vz-max", "1", "--out", str(tmp_path),
                 "--no-figure", "--no-progress"])
    assert code in (0, 1)
    out = capsys.readouterr().out
    rows = [ln.split()[0] for ln in out.splitlines()
            if ln.split() and ln.split()[0] in STATE_COLUMNS]
    assert rows == list(STATE_COLUMNS)
    assert not re.search("[ẋθ]|\u0307", out), out  # one notation: no ẋ1, θ1, θ̇1
    for text in ("|theta1|, |theta2| ≤ 20°", "|theta1_dot|, |theta2_dot| ≤ 5 rad/s",
                 "|x1_dot|, |x2_dot| ≤ 1 m/s", "|x3_dot| ≤ 1 m/s", "theta=(", "x_dot=("):
        assert text in out
    data = json.loads((tmp_path / "model_check.json").read_text())
    assert [c["name"] for c in data["result"]["components"]] == list(STATE_COLUMNS)
    assert not re.search("[ẋθ]", _subcommand_help("check-model"))


def test_a_controller_refused_at_construction_is_one_line_and_exit_1(tmp_path, capsys,
                                                                      monkeypatch):
    """Regression (review): the constructor's QPPathError reached the user as a
    traceback."""
    from lbmpc.mpc.riccati import RiccatiQP

    def broken(self):
        raise TypeError("no such kernel")

    monkeypatch.setattr(RiccatiQP, "solve", broken)
    assert main(["step", "--quick", "--out", str(tmp_path / "out"), "--no-progress"]) == 1
    err = capsys.readouterr().err
    assert "lbmpc step: error: the QP path 'riccati' fails at a steady state" in err
    assert "Traceback" not in err

"""Issue 13, items 5 and 6: a consistent command line and set-up.

One regression test (or more) per friction a new user reported: the terminal-set
spellings and their error, ``--solver``'s choices, ``--version``, simulate's defaults
and set-point checks, flag errors worded as flags and TOML errors as keys, one place for
``upsilon_scale``, the compile notice, progress bars (tqdm, ``--no-progress``), defaults
and choices in ``--help``, a silent OSQP, the Makefile's two installs and Python check,
the LICENSE and docs/quadrotor-numbers.md.
"""

from __future__ import annotations

import argparse
import io
import re
import shutil
import subprocess
import sys
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
import pytest

from lbmpc.cli import COMPILE_NOTICE, HelpFormatter, build_parser, compile_notice, main
from lbmpc.cli._common import ProgressBar
from lbmpc.quadrotor.config import ConfigError, ExperimentConfig, load_experiment_config
from lbmpc.quadrotor.scenarios import MislearningScenario, StepScenario

ROOT = Path(__file__).resolve().parents[1]


def _walk(parser: argparse.ArgumentParser, name: str = "lbmpc"):
    """(command name, action) of every option of every (sub)command."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub_name, sub in action.choices.items():
                yield from _walk(sub, f"{name} {sub_name}")
        else:
            yield name, action


def _subparser(*names: str) -> argparse.ArgumentParser:
    parser = build_parser()
    for n in names:
        action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        parser = action.choices[n]
    return parser


def _exit_code(argv: list[str]) -> int:
    """``main(argv)``'s exit code, whether it returns it or argparse exits."""
    try:
        return main(argv)
    except SystemExit as exc:
        return int(exc.code or 0)


# ----------------------------------------------------------------------------- terminal set


def test_terminal_set_choices_are_outer_and_exact() -> None:
    action = next(a for _, a in _walk(_subparser("step")) if a.dest == "terminal_set")
    assert tuple(action.choices) == ("outer", "exact")


@pytest.mark.parametrize(("old", "new"), [("Omega", "exact"), ("omega", "outer")])
def test_old_terminal_set_flag_points_to_the_new_spelling(old, new, capsys) -> None:
    assert _exit_code(["step", "--terminal-set", old]) == 2
    err = capsys.readouterr().err
    assert f"--terminal-set {new}" in err


def test_exact_terminal_set_error_is_in_cli_terms_and_quick(tmp_path, capsys) -> None:
    """Regression: the advice was Python (terminal_set='omega') and said nothing of D."""
    t0 = time.perf_counter()
    code = main(["hover", "--terminal-set", "exact", "--duration", "1", "--warmup", "0.5",
                 "--out", str(tmp_path), "--no-progress"])
    elapsed = time.perf_counter() - t0
    err = capsys.readouterr().err
    assert code == 2
    assert "--terminal-set outer" in err and 'terminal_set = "outer"' in err
    assert "--disturbance-scale <= 0.285" in err and "--disturbance-scale 0.28" in err
    assert "terminal_set='omega'" not in err and "Traceback" not in err
    assert elapsed < 30.0  # one LP, not the Ω recursion (which takes ~1.5 min at 0.28)


def test_library_raises_terminal_set_error_with_the_bound() -> None:
    from lbmpc.mpc.problem import TerminalSetError
    from lbmpc.quadrotor.controllers import make_quadrotor_controller

    with pytest.raises(TerminalSetError) as info:
        make_quadrotor_controller("lbmpc", terminal_set="exact", preset="paper")
    assert info.value.max_disturbance_scale == pytest.approx(0.2852, abs=2e-3)
    assert info.value.disturbance_scale == 1.0
    assert "Ω of the quadrotor could not be computed" in str(info.value)


def test_library_accepts_the_old_spellings() -> None:
    from lbmpc.mpc.problem import TERMINAL_SET_ALIASES, terminal_set_name

    assert terminal_set_name("omega") == "outer" and terminal_set_name("Omega") == "exact"
    assert TERMINAL_SET_ALIASES == {"omega": "outer", "Omega": "exact"}
    with pytest.raises(ValueError, match="outer, exact"):
        terminal_set_name("OMEGA")


@pytest.mark.parametrize(("value", "read"), [("omega", "outer"), ("Omega", "exact"),
                                             ("outer", "outer"), ("exact", "exact")])
def test_toml_terminal_set_old_spellings_are_mapped(value, read) -> None:
    cfg = ExperimentConfig.from_mapping({"controller": {"terminal_set": value}})
    assert cfg.controller_options["lbmpc"]["terminal_set"] == read
    assert cfg.controller_options["linear"]["terminal_set"] == read


def test_toml_choice_options_are_checked_by_key() -> None:
    with pytest.raises(ConfigError, match=r"x.toml: \[controller\] terminal_set: expected one of "
                                          r"'outer', 'exact'"):
        ExperimentConfig.from_mapping({"controller": {"terminal_set": "big"}}, source="x.toml")
    with pytest.raises(ConfigError, match=r"\[controller.linear\] tightening"):
        ExperimentConfig.from_mapping({"controller": {"linear": {"tightening": "tubes"}}})
    with pytest.raises(ConfigError, match=r"\[controller\] solver: expected one of 'daqp'"):
        ExperimentConfig.from_mapping({"controller": {"solver": "gurobi"}})


# ----------------------------------------------------------------------------- --solver, --version


def test_solver_lists_the_registry_backends(capsys) -> None:
    from lbmpc.solvers import available_solvers

    action = next(a for _, a in _walk(_subparser("step")) if a.dest == "solver")
    assert tuple(action.choices) == available_solvers()
    assert "{" + ",".join(available_solvers()) + "}" in _subparser("step").format_help()
    assert _exit_code(["step", "--solver", "gurobi"]) == 2
    assert "invalid choice" in capsys.readouterr().err


def test_version(capsys) -> None:
    import lbmpc

    assert _exit_code(["--version"]) == 0
    assert capsys.readouterr().out.strip() == f"lbmpc {lbmpc.__version__}"


# ----------------------------------------------------------------------------- simulate


def test_simulate_help_says_the_defaults() -> None:
    text = " ".join(_subparser("simulate").format_help().split())
    assert "default: lqr" in text
    assert "hover: hold --setpoint" in text and "(default)" in text
    assert "(default: 0 0 1)" in text
    for dest in ("controller", "scenario", "setpoint"):
        action = next(a for _, a in _walk(_subparser("simulate")) if a.dest == dest)
        assert action.help


@pytest.mark.parametrize("setpoint", [["0", "0", "5"], ["2.5", "0", "1"], ["0", "0", "0.05"],
                                      ["0", "nan", "1"]])
def test_simulate_setpoint_outside_x_is_an_error(setpoint, tmp_path, capsys) -> None:
    """Regression: --setpoint 0 0 5 flew 120 violations and printed "plant ok"."""
    code = main(["simulate", "--setpoint", *setpoint, "--out", str(tmp_path / "o"), "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2
    assert "--setpoint" in err and "outside the state constraints X" in err
    assert "x1 in [-2, 2] m, x2 in [-3, 3] m and the height x3 in [0.13, 3] m" in err
    assert not (tmp_path / "o").exists()  # nothing flown, nothing written


def test_simulate_step_with_setpoint_is_an_error(tmp_path, capsys) -> None:
    """Regression: --scenario step ignored --setpoint."""
    code = main(["simulate", "--scenario", "step", "--setpoint", "0", "0", "1",
                 "--out", str(tmp_path / "o"), "--no-progress"])
    assert code == 2
    assert "--setpoint applies to --scenario hover only" in capsys.readouterr().err


def test_check_setpoint_accepts_the_bounds() -> None:
    from lbmpc.cli.simulate import check_setpoint

    assert check_setpoint([2, -3, 0.13]) == (2.0, -3.0, 0.13)
    assert check_setpoint([-2, 3, 3]) == (-2.0, 3.0, 3.0)


def test_controller_option_spellings() -> None:
    """simulate flies one (--controller), demo several (--controllers), same choices."""
    sim = next(a for _, a in _walk(_subparser("simulate")) if a.dest == "controller")
    demo = next(a for _, a in _walk(_subparser("demo")) if a.dest == "controllers")
    assert sim.option_strings == ["--controller"] and demo.option_strings == ["--controllers"]
    assert tuple(sim.choices) == tuple(demo.choices) == ("lbmpc", "linear", "offset_free", "lqr")
    assert "--controller" in (demo.help or "")


# ----------------------------------------------------------------------------- flag vs TOML errors


def test_bad_flag_is_reported_as_the_flag(tmp_path, capsys) -> None:
    """Regression: `--repeats 0` said "[scenario]: repeats must be >= 1"."""
    assert main(["step", "--repeats", "0", "--out", str(tmp_path), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "--repeats must be >= 1" in err and "[scenario]" not in err
    assert _exit_code(["demo", "--repeats", "0"]) == 2
    assert "argument --repeats: expected an integer >= 1" in capsys.readouterr().err


def test_bad_toml_value_is_reported_as_its_key(tmp_path, capsys) -> None:
    f = tmp_path / "bad.toml"
    f.write_text("[scenario]\nrepeats = 0\n")
    assert main(["step", "--config", str(f), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    assert f"{f}: [scenario] repeats: repeats must be >= 1" in capsys.readouterr().err


def test_scenario_as_attributes_errors() -> None:
    cfg = ExperimentConfig.from_mapping({"scenario": {"hold": 2.0}}, source="s.toml")
    with pytest.raises(ConfigError, match=r"^--repeats must be >= 1"):
        cfg.scenario_as(StepScenario, repeats=0)
    with pytest.raises(ConfigError, match=r"^--learn-on must lie inside \(0, --duration\)"):
        ExperimentConfig().scenario_as(MislearningScenario, learn_on=40.0, duration=30.0)
    # The file's values alone are wrong: reported by key, even with flags given.
    bad = ExperimentConfig.from_mapping({"scenario": {"repeats": 0}}, source="s.toml")
    with pytest.raises(ConfigError, match=r"s.toml: \[scenario\] repeats"):
        bad.scenario_as(StepScenario, seed=3)
    # A flag can repair what the file alone could not (flags win).
    late = ExperimentConfig.from_mapping({"scenario": {"learn_on": 40.0}})
    assert late.scenario_as(MislearningScenario, duration=60.0).learn_on == 40.0
    assert cfg.scenario_as(StepScenario, flag_names={"repeats": "--n"}, repeats=2).repeats == 2
    with pytest.raises(ConfigError, match=r"^--n must be >= 1"):
        cfg.scenario_as(StepScenario, flag_names={"repeats": "--n"}, repeats=0)


def test_wrong_type_in_controller_table_names_file_table_and_key(tmp_path) -> None:
    """Regression: `[controller] disturbance_scale = "big"` gave no key."""
    f = tmp_path / "c.toml"
    f.write_text('[controller]\ndisturbance_scale = "big"\n')
    with pytest.raises(ConfigError, match=re.escape(f"{f}: [controller] disturbance_scale: "
                                                    "expected a number, got str 'big'")):
        load_experiment_config(f)
    f.write_text('[controller.lbmpc]\nhorizon = "x"\n')
    with pytest.raises(ConfigError, match=re.escape(f"{f}: [controller.lbmpc] horizon: "
                                                    "expected an integer")):
        load_experiment_config(f)


def test_bad_toml_through_the_cli_is_exit_2(tmp_path, capsys) -> None:
    f = tmp_path / "c.toml"
    f.write_text('[controller]\ndisturbance_scale = "big"\n')
    assert main(["demo", "--config", str(f), "--out", str(tmp_path / "o"), "--no-progress"]) == 2
    assert "[controller] disturbance_scale: expected a number" in capsys.readouterr().err


# ----------------------------------------------------------------------------- upsilon_scale


def test_upsilon_scale_lives_in_controller_lbmpc() -> None:
    with pytest.raises(ConfigError, match=r"m.toml: \[scenario\] upsilon_scale: .*move the line "
                                          r"to \[controller.lbmpc\]"):
        ExperimentConfig.from_mapping({"scenario": {"upsilon_scale": 1e4}}, source="m.toml")
    cfg = ExperimentConfig.from_mapping({"controller": {"lbmpc": {"upsilon_scale": 50}}})
    assert cfg.scenario_as(MislearningScenario).upsilon_scale == 50.0
    assert cfg.scenario_as(MislearningScenario, upsilon_scale=7.0).upsilon_scale == 7.0  # the flag
    assert ExperimentConfig().scenario_as(MislearningScenario).upsilon_scale == 1e4


def test_configs_put_upsilon_scale_in_one_place() -> None:
    import tomllib

    seen = 0
    for path in sorted((ROOT / "configs").glob("*.toml")):
        data = tomllib.loads(path.read_text())
        assert "upsilon_scale" not in data.get("scenario", {}), path.name
        seen += "upsilon_scale" in data.get("controller", {}).get("lbmpc", {})
    assert seen >= 2  # step.toml and mislearning.toml
    mis = load_experiment_config(ROOT / "configs" / "mislearning.toml")
    assert mis.scenario_as(MislearningScenario) == MislearningScenario()


# ----------------------------------------------------------------------------- compile notice


def test_compile_notice_prints_once_when_numba_compiles() -> None:
    from numba import njit

    @njit(cache=False)
    def fresh(a):  # a new function: numba must compile it
        return a + 1.0

    stream = io.StringIO()
    with compile_notice(stream):
        fresh(1.0)
        assert stream.getvalue() == COMPILE_NOTICE + "\n"  # said before it is done
        fresh(np.ones(2))  # a second compilation: still one notice
    notice, summary = stream.getvalue().splitlines()
    assert notice == COMPILE_NOTICE and "first run after an install" in COMPILE_NOTICE
    assert re.fullmatch(r"lbmpc: compiled 2 numba kernels in \d+\.\d s; later runs load them "
                        r"from the cache", summary), summary


def test_compile_notice_is_silent_when_nothing_compiles() -> None:
    from numba import njit

    @njit(cache=False)
    def warm(a):
        return a * 2.0

    warm(1.0)
    stream = io.StringIO()
    with compile_notice(stream):
        warm(3.0)
    assert stream.getvalue() == ""


# ----------------------------------------------------------------------------- progress bars


def test_progress_bar_is_tqdm_on_the_stream() -> None:
    stream = io.StringIO()
    bar = ProgressBar("lbmpc", stream=stream)
    assert stream.getvalue() == ""  # nothing drawn before the first call
    for i in range(1, 11):
        bar(i, 10)
    text = stream.getvalue()
    assert "lbmpc" in text and "10/10" in text and "100%" in text
    bar(10, 10)
    bar.close()  # idempotent, and nothing drawn after the end
    assert stream.getvalue() == text


def test_progress_bar_close_ends_an_early_stop() -> None:
    stream = io.StringIO()
    bar = ProgressBar("linear", stream=stream)
    bar(3, 100)
    bar.close()
    assert "3/100" in stream.getvalue()
    bar(4, 100)
    assert "4/100" not in stream.getvalue()


def test_progress_bar_disabled_draws_nothing() -> None:
    stream = io.StringIO()
    bar = ProgressBar("x", enabled=False, stream=stream)
    bar(1, 2)
    bar(2, 2)
    bar.close()
    assert stream.getvalue() == ""


def test_sets_shows_progress_on_stderr_and_honours_no_progress(tmp_path, capsys) -> None:
    """Regression: `lbmpc sets` ran for about 2 minutes without output."""
    from lbmpc.cli import sets as sets_cli

    ui = sets_cli._Phases(2, enabled=False)
    ui.start("a")
    ui.say("result line")
    ui.done()
    ui.close()
    captured = capsys.readouterr()
    assert captured.out == "result line\n" and captured.err == ""
    assert main(["sets", "--alpha", "0.2", "--max-iter", "2", "--out", str(tmp_path)]) == 0
    captured = capsys.readouterr()
    assert "lbmpc sets: phase 4/4" in captured.err
    assert "X ⊖ D : 20 rows" in captured.out and "phase" not in captured.out
    assert "--no-progress" in _subparser("sets").format_help()


# ----------------------------------------------------------------------------- --help


def test_every_option_shows_its_default_and_choices() -> None:
    """Each option with a value and a default says it; each option with choices lists them."""
    fmt = HelpFormatter("lbmpc")
    missing = []
    for name, action in _walk(build_parser()):
        if not action.option_strings or action.nargs == 0 or action.dest in ("help", "version"):
            continue
        text = fmt._get_help_string(action) or ""
        if action.default not in (None, []) and "default" not in text:
            missing.append((name, action.option_strings[0], "default"))
        if action.choices and action.metavar is not None and not all(
                str(c) in text for c in action.choices):
            missing.append((name, action.option_strings[0], "choices"))
    assert missing == []


def test_options_built_here_state_their_default_even_when_none() -> None:
    """The shared options default to None (the TOML's value applies): their help says the
    effective default."""
    from lbmpc.cli._common import controller_flags

    for f in controller_flags():
        assert "default" in f.help, f.flag
    assert sum("(default: as --preset)" in f.help for f in controller_flags()) == 5
    for cmd in ("demo", "simulate", "step", "sets"):
        text = " ".join(_subparser(cmd).format_help().split())
        assert "--config" not in text or "default: none" in text, cmd


def test_one_spelling_per_option_across_commands() -> None:
    spellings: dict[str, set[str]] = defaultdict(set)
    for _name, action in _walk(build_parser()):
        if action.option_strings and action.dest != "help":
            spellings[action.dest].add(max(action.option_strings, key=len))
    several = {dest: s for dest, s in spellings.items() if len(s) > 1}
    assert several == {}
    # A controller flag --some-name is the TOML key some_name.
    from lbmpc.cli._common import controller_flags
    from lbmpc.quadrotor.config import controller_option_names

    for f in controller_flags():
        assert f.flag == "--" + f.option.replace("_", "-")
        assert f.option in controller_option_names("lbmpc")


# ----------------------------------------------------------------------------- osqp


def test_osqp_prints_nothing(capfd) -> None:
    """Regression: osqp printed "Polishing not needed..." twice per step (C-level stdout)."""
    pytest.importorskip("osqp")
    from lbmpc.solvers import QPStatus, make_solver, solve_qp

    W = np.array([[2.0, 0.3], [0.3, 1.0]])
    v = np.array([0.01, -0.01])  # the optimum is inside every bound: no active set
    U = np.array([[1.0, 1.0]])
    bounds = {"b_L": np.array([-1.0]), "b_U": np.array([0.5]), "lb": -np.ones(2), "ub": np.ones(2)}
    capfd.readouterr()
    assert solve_qp(W, v, U, solver="osqp", **bounds).status is QPStatus.OPTIMAL
    solver = make_solver("osqp", W=W, v=v, U=U, **bounds)
    for k in range(3):
        solver.update(v=v * (k + 1))
        assert solver.solve().status is QPStatus.OPTIMAL
    polished = make_solver("osqp", W=W, v=v, U=U, polishing=True, **bounds)
    assert polished.solve().status is QPStatus.OPTIMAL
    print("still here")  # stdout works again after the silenced solve
    out, err = capfd.readouterr()
    assert out == "still here\n" and err == ""


# ----------------------------------------------------------------------------- set-up


def _make(args: list[str], cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["make", *args], cwd=cwd, capture_output=True, text=True, timeout=60)


@pytest.fixture
def makefile_dir(tmp_path) -> Path:
    if shutil.which("make") is None:
        pytest.skip("make is not installed")
    for name in ("Makefile", "pyproject.toml"):
        shutil.copy(ROOT / name, tmp_path / name)
    return tmp_path


def test_make_demo_installs_only_the_base_dependencies(makefile_dir) -> None:
    demo = _make(["-n", "demo"], makefile_dir).stdout
    assert "pip install --quiet -e .\n" in demo and "[solvers,dev]" not in demo
    assert "touch .venv/.installed-base" in demo
    test = _make(["-n", "test"], makefile_dir).stdout
    assert 'pip install --quiet -e ".[solvers,dev]"' in test and "touch .venv/.installed-dev" in test


def test_make_finds_a_python_of_at_least_3_11(makefile_dir) -> None:
    demo = _make(["-n", "demo"], makefile_dir).stdout
    match = re.search(r"^(\S+) -m venv \.venv$", demo, flags=re.M)
    assert match, demo
    version = subprocess.run([match.group(1), "-c", "import sys; print(sys.version_info[:2])"],
                             capture_output=True, text=True, check=True).stdout
    assert eval(version) >= (3, 11)


def test_make_without_a_python_says_so(makefile_dir) -> None:
    res = _make(["demo", "PYTHON="], makefile_dir)
    assert res.returncode != 0
    assert "no Python >= 3.11 found (tried python3.13 python3.12 python3.11 python3)" in res.stderr
    assert not (makefile_dir / ".venv").exists()


def test_make_with_an_old_python_says_so(makefile_dir, tmp_path) -> None:
    fake = tmp_path / "python3.10"
    # A stand-in that answers the version check as Python 3.10 would.
    fake.write_text(f"#!/bin/sh\nexec {sys.executable} -c "
                    "'import sys; sys.version_info = (3, 10, 0); exec(sys.argv[1])' \"$2\"\n")
    fake.chmod(0o755)
    res = _make(["demo", f"PYTHON={fake}"], makefile_dir)
    assert res.returncode != 0
    assert "is Python 3.10; lbmpc needs 3.11 or newer" in res.stderr
    assert not (makefile_dir / ".venv").exists()


def test_license_is_mit_as_pyproject_says() -> None:
    import tomllib

    text = (ROOT / "LICENSE").read_text()
    assert text.startswith("MIT License") and "Copyright (c) 2026 the lbmpc developers" in text
    assert tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["license"] == "MIT"


def test_readme_shows_the_pip_route_and_cites_the_numbers() -> None:
    readme = (ROOT / "README.md").read_text()
    assert "pip install -e .\n" in readme or "pip install -e .  " in readme
    assert 'pip install -e ".[solvers,dev]"' in readme and "lbmpc demo" in readme
    assert "docs/quadrotor-numbers.md" in readme and "quadrotor-facts" not in readme


def test_quadrotor_numbers_match_the_code() -> None:
    from lbmpc import quadrotor as quad
    from lbmpc.learning.dual_ekf import DEFAULT_DELTA

    doc = (ROOT / "docs" / "quadrotor-numbers.md").read_text()
    g = quad.gains()

    def shown(x: float, digits: int) -> str:
        return f"{x:.{digits}f}".replace("-", "−")

    for value in g.K[0, 0:4]:
        assert shown(value, 4) in doc
    for value in g.K_bar[2, 8:10]:
        assert shown(value, 4) in doc
    assert f"{quad.HOVER_THRUST:.3f} N" in doc
    assert "0.13 m ≤ x3 ≤ 3.0 m" in doc and "≤ 35°" in doc and "≤ 18 N" in doc
    assert f"| δ of eq. (23) | {DEFAULT_DELTA:.1f} " in doc
    for source in ("[ICRA]", "[Auto]", "[scripts]", "[inferred]", "[ours]"):
        assert source in doc


# ----------------------------------------------------------------------------- one list of options


def test_flags_toml_keys_and_factory_options_are_one_list() -> None:
    """The controller flags, the TOML [controller] keys and make_quadrotor_controller's
    options are all the fields of ControllerOptions: adding a field adds all three."""
    from dataclasses import fields

    from lbmpc.cli._common import controller_flags
    from lbmpc.quadrotor.config import controller_option_names
    from lbmpc.quadrotor.controllers import ControllerOptions

    names = {f.name for f in fields(ControllerOptions)}
    assert controller_option_names("lbmpc") == names == controller_option_names("linear")
    flagged = {f.option for f in controller_flags()}
    assert flagged == {n for n, _t, _d, spec in ControllerOptions.specs() if spec.flag}
    assert names - flagged == {"learning", "solver_settings", "estimator_options"}  # TOML only
    parser = _subparser("step")
    for f in controller_flags():
        assert any(f.flag in a.option_strings for a in parser._actions), f.flag


def test_controller_options_name_the_bad_option() -> None:
    from lbmpc.quadrotor.controllers import ControllerOptions, make_quadrotor_controller

    with pytest.raises(ValueError, match="horizon must be an integer >= 1"):
        ControllerOptions(horizon=0)
    with pytest.raises(ValueError, match="tightening must be one of 'first_step', 'tube'"):
        ControllerOptions(tightening="tubes")
    with pytest.raises(TypeError, match="tilt_limit must be True, False or None"):
        ControllerOptions(tilt_limit="yes")
    with pytest.raises(ValueError, match="disturbance_scale must be finite and > 0"):
        ControllerOptions(disturbance_scale=-1.0)
    with pytest.raises(TypeError, match=r"unknown controller option.*horizn"):
        make_quadrotor_controller("linear", horizn=3)


def test_a_bad_toml_controller_value_names_its_key(tmp_path) -> None:
    from lbmpc.quadrotor.config import ConfigError, load_experiment_config

    cfg = tmp_path / "c.toml"
    cfg.write_text('[controller.lbmpc]\ntightening = "tubes"\n')
    with pytest.raises(ConfigError, match=r"\[controller\.lbmpc\] tightening: expected one of"):
        load_experiment_config(cfg)


def test_a_toml_value_out_of_range_names_its_table(tmp_path) -> None:
    from lbmpc.quadrotor.config import ConfigError, load_experiment_config

    cfg = tmp_path / "c.toml"
    cfg.write_text("[controller]\nhorizon = 0\n")
    with pytest.raises(ConfigError, match=r"\[controller\.lbmpc\]: horizon must be an integer >= 1"):
        load_experiment_config(cfg)

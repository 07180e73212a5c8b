"""Every example in examples/ runs, and says what it claims (run as a user would)."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def run_example(name: str) -> str:
    proc = subprocess.run([sys.executable, str(EXAMPLES / name)], capture_output=True, text=True,
                          timeout=300, check=False)
    assert proc.returncode == 0, proc.stderr
    assert "Warning" not in proc.stderr, proc.stderr  # no fallback, no projection
    return proc.stdout


def test_every_example_has_a_test():
    tested = {"own_system.py", "own_loop.py", "python_control_model.py", "gym_quadrotor.py",
              "mass_spring_damper.py"}
    assert {p.name for p in EXAMPLES.glob("*.py")} == tested


def test_own_system_learns_the_push():
    out = run_example("own_system.py")
    assert "final position 1.000 m" in out and "plant ok" in out
    assert float(re.search(r"learned push (\S+)", out).group(1)) == pytest.approx(0.01, abs=5e-4)


def test_own_loop_reaches_its_set_point():
    assert "final position 2.000 m" in run_example("own_loop.py")


def test_python_control_model():
    pytest.importorskip("control")
    out = run_example("python_control_model.py")
    gains = re.findall(r"\[\[([-\d. ]+)\]\]", out.splitlines()[0])
    assert len(gains) == 2 and gains[0] == gains[1]  # the same gain, the same sign
    assert "angle after 2 s: 1.0000 rad" in out


def test_gym_quadrotor():
    pytest.importorskip("gymnasium")
    out = run_example("gym_quadrotor.py")
    assert "(1.001, -0.500, 1.500)" in out or "(1.000, -0.500, 1.500)" in out
    assert out.rstrip().endswith("ok")


def test_learning_pays_off_on_the_mass_spring_damper():
    out = run_example("mass_spring_damper.py")
    errors = {k: float(v) for k, v in re.findall(r"(\w+): settled error\s+([\d.]+) cm", out)}
    assert errors["linear"] > 5.0 and errors["lbmpc"] < 0.5  # measured: 7.72 and 0.12 cm
    assert errors["linear"] / errors["lbmpc"] > 10

"""The docstrings' examples run, every public name has one, and the API reference builds.

Every public module's doctests run (``doctest.testmod``, NORMALIZE_WHITESPACE and
ELLIPSIS). Every name of the facade (``lbmpc._EXPORTS``), the public classes and
functions of :mod:`lbmpc.simulation.health` and :mod:`lbmpc.outputs`, and the quadrotor's
entry points have a numpydoc *Examples* section with at least one ``>>>`` line. The
Sphinx build of ``docs/api`` (``make docs``) is run with warnings as errors when Sphinx
is installed (the ``docs`` and ``dev`` extras).
"""

from __future__ import annotations

import doctest
import importlib
import inspect
import pkgutil
import re
import subprocess
import sys
from pathlib import Path

import pytest

import lbmpc

ROOT = Path(__file__).resolve().parents[1]
OPTIONFLAGS = doctest.NORMALIZE_WHITESPACE | doctest.ELLIPSIS

#: Modules whose import needs an optional extra: skipped when it is not installed.
OPTIONAL_IMPORTS = {"lbmpc.quadrotor.gym_env": "gymnasium", "lbmpc.quadrotor.rotorpy_plant": "rotorpy"}


def _public_modules() -> list[str]:
    """``lbmpc`` and every module under it without a leading underscore in its path."""
    names = ["lbmpc"]
    for info in pkgutil.walk_packages(lbmpc.__path__, "lbmpc."):
        if not any(part.startswith("_") for part in info.name.split(".")):
            names.append(info.name)
    return sorted(names)


MODULES = _public_modules()


@pytest.mark.parametrize("name", MODULES)
def test_module_doctests(name: str) -> None:
    extra = OPTIONAL_IMPORTS.get(name)
    if extra is not None:
        pytest.importorskip(extra)
    module = importlib.import_module(name)
    result = doctest.testmod(module, optionflags=OPTIONFLAGS, report=True)
    assert result.failed == 0, f"{result.failed} of {result.attempted} doctests of {name} failed (see above)"


def test_the_module_list_is_complete() -> None:
    # Guard against the walk silently finding nothing (a moved package, a broken __path__).
    for expected in ("lbmpc.model", "lbmpc.sets", "lbmpc.invariant", "lbmpc.learning.dual_ekf",
                     "lbmpc.mpc.controller", "lbmpc.mpc.problem", "lbmpc.mpc.target",
                     "lbmpc.mpc.qp_paths", "lbmpc.solvers", "lbmpc.simulation.closed_loop",
                     "lbmpc.outputs", "lbmpc.quadrotor.simulator"):
        assert expected in MODULES


# ------------------------------------------------------------------ every public name has Examples


def _documented_names() -> dict[str, str]:
    """Public name -> its module: the facade, health and outputs, the quadrotor's entry points."""
    names = dict(lbmpc._EXPORTS)
    for module_name in ("lbmpc.simulation.health", "lbmpc.outputs"):
        module = importlib.import_module(module_name)
        for name in module.__all__:
            obj = getattr(module, name)
            if inspect.isclass(obj) or inspect.isfunction(obj):
                names.setdefault(name, module_name)
    names["make_controller"] = "lbmpc.quadrotor.controllers"
    names["QuadrotorSimulator"] = "lbmpc.quadrotor.simulator"
    return names


DOCUMENTED = _documented_names()
_EXAMPLES = re.compile(r"^Examples\n-{8,}\n(.*)", re.MULTILINE | re.DOTALL)


@pytest.mark.parametrize("name", sorted(DOCUMENTED))
def test_public_name_has_a_doctest_example(name: str) -> None:
    obj = getattr(importlib.import_module(DOCUMENTED[name]), name)
    doc = inspect.getdoc(obj) or ""
    match = _EXAMPLES.search(doc)
    assert match is not None, f"{DOCUMENTED[name]}.{name}: no numpydoc 'Examples' section"
    assert ">>>" in match.group(1), f"{DOCUMENTED[name]}.{name}: its Examples section has no doctest"


# ------------------------------------------------------------------ the API reference builds




def test_api_reference_builds_without_warnings(tmp_path: Path) -> None:
    pytest.importorskip("sphinx")
    pytest.importorskip("numpydoc")
    cmd = [sys.executable, "-m", "sphinx", "-E", "-W", "--keep-going", "-q", "-b", "html",
           "-d", str(tmp_path / "doctrees"), str(ROOT / "docs" / "api"), str(tmp_path / "html")]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    problems = [line for line in proc.stderr.splitlines() if "WARNING" in line or "ERROR" in line]
    assert proc.returncode == 0, "sphinx-build -W failed:\n" + ("\n".join(problems)
                                                                or proc.stderr[-4000:])
    assert (tmp_path / "html" / "index.html").is_file()

"""The one public facade: ``import lbmpc`` is cheap and gives every name a user needs."""

from __future__ import annotations

import subprocess
import sys

import lbmpc


def test_every_exported_name_resolves_to_its_module():
    for name in lbmpc.__all__:
        value = getattr(lbmpc, name)
        if name != "__version__":
            assert getattr(value, "__name__", name) == name or not hasattr(value, "__name__"), name
    assert set(lbmpc.__all__) <= set(dir(lbmpc))


def test_importing_the_package_loads_nothing_heavy():
    code = ("import sys, lbmpc; heavy = [m for m in ('numpy', 'scipy', 'numba', 'lbmpc.mpc') "
            "if m in sys.modules]; print(heavy)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_subpackages_are_attributes_imported_on_first_use():
    code = ("import sys, lbmpc; before = 'lbmpc.quadrotor' in sys.modules; "
            "f = lbmpc.quadrotor.make_controller; print(before, callable(f))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["False", "True"]


def test_an_unknown_name_is_an_attribute_error():
    import pytest

    with pytest.raises(AttributeError, match="no attribute 'LBMPC'"):
        _ = lbmpc.LBMPC


def test_the_facade_is_what_the_generic_modules_define():
    from lbmpc.learning.dual_ekf import DualEKF
    from lbmpc.mpc.controller import LBMPCController
    from lbmpc.simulation.closed_loop import run_closed_loop

    assert lbmpc.LBMPCController is LBMPCController and lbmpc.DualEKF is DualEKF
    assert lbmpc.run_closed_loop is run_closed_loop

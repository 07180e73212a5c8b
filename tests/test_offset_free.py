"""The offset-free MPC baseline (controller kind ``"offset_free"``): the disturbance model's
detectability, the offsets it removes on the nonlinear simulator, and linear MPC when
its disturbance estimate is frozen at zero."""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
import pytest

from lbmpc import quadrotor as quad
from lbmpc.quadrotor.learning import (
    DISTURBANCE_MODELS,
    OffsetFreeEKF,
    offset_free_detectability,
    offset_free_gains,
)
from lbmpc.quadrotor.simulator import QuadrotorSimulator, QuadrotorTruth

SETPOINT = np.array([0.3, -0.2, 1.0])
DT = quad.DT


def _hover_offset(kind: str, case: str, *, duration: float = 10.0, average: float = 3.0,
                  preset: str = "paper", **options: Any) -> np.ndarray:
    """Mean (x1, x2, x3) error over the last ``average`` s of a hover at SETPOINT [m]."""
    truth = QuadrotorTruth()
    plant: dict[str, Any] = {}
    if case == "trim":
        truth = dataclasses.replace(truth, attitude_trim=(0.03, -0.02))
    elif case == "wind":
        plant["wind"] = (2.0, -1.5, 0.0)
    elif case == "force":
        plant["disturbance_force"] = (0.6, -0.4, -1.0)
    sim = QuadrotorSimulator(truth, seed=2, **plant)
    if case == "thrust_loss":
        sim.thrust_scale = 0.9
    ctrl = quad.make_controller(kind, preset=preset, **options)
    x0 = np.zeros(10)
    x0[[0, 4, 8]] = SETPOINT
    y = sim.reset(x0)
    ctrl.reset(y)
    n, tail = round(duration / DT), round(average / DT)
    xs = np.empty((n, 3))
    for i in range(n):
        y = sim.step(ctrl.step(y, SETPOINT))
        assert not sim.done, sim.status
        xs[i] = sim.state[[0, 4, 8]]
    return np.asarray(xs[-tail:].mean(axis=0) - SETPOINT)


# ------------------------------------------------------------------ the model
@pytest.mark.parametrize(("model", "n_d"), [("full", 5), ("inputs", 3), ("thrust", 1)])
def test_disturbance_model_is_detectable(model: str, n_d: int) -> None:
    # rank [[A − I, B_d], [C, C_d]] = n + n_d, built here independently of the library.
    nom = quad.nominal_model()
    inputs = {"full": [0, 1, 2], "inputs": [0, 1, 2], "thrust": [2]}[model]
    Bd = nom.B[:, inputs]
    Cd = np.zeros((5, len(inputs)))
    if model == "full":
        Bd = np.hstack([Bd, np.zeros((10, 2))])
        Cb = np.zeros((5, 2))
        Cb[1, 0] = Cb[3, 1] = 1.0  # biases on θ1, θ2
        Cd = np.hstack([Cd, Cb])
    M = np.block([[nom.A - np.eye(10), Bd], [nom.C, Cd]])
    assert M.shape[1] == 10 + n_d
    assert np.linalg.matrix_rank(M) == 10 + n_d
    assert offset_free_detectability(model) == (10 + n_d, 10 + n_d)


def test_observer_poles_are_placed() -> None:
    K_hat, L_b = offset_free_gains("full")
    dist = quad.learning.offset_free_disturbance("full")
    aug = dist.augment(quad.nominal_model())
    n = aug.A.shape[0]
    A = np.zeros((n + 2, n + 2))
    A[:n, :n] = aug.A
    A[n:, n:] = np.eye(2)
    C = np.zeros((5, n + 2))
    C[:, :n] = aug.C
    C[1, n], C[3, n + 1] = 1.0, 1.0
    L = np.vstack([K_hat, L_b])
    eig = np.sort_complex(np.linalg.eigvals(A - L @ C))
    want = np.sort_complex(np.array([0.25, 0.25, 0.4, 0.4, 0.9, 0.9] * 2
                                    + [0.85 + 0.4j, 0.85 - 0.4j, 0.9]))
    np.testing.assert_allclose(eig, want, atol=1e-6)


def test_kind_is_accepted_everywhere() -> None:
    from lbmpc.campaign.spec import CONTROLLER_KINDS as CAMPAIGN_KINDS
    from lbmpc.quadrotor.config import CONTROLLER_KINDS, controller_option_names
    from lbmpc.quadrotor.scenarios import MPC_KINDS, paper_options

    assert "offset_free" in CONTROLLER_KINDS and "offset_free" in CAMPAIGN_KINDS
    assert "offset_free" in MPC_KINDS
    assert paper_options("offset_free", None) == {"preset": "paper"}
    assert "disturbance_model" in controller_option_names("offset_free")
    ctrl = quad.make_controller("offset_free")
    assert isinstance(ctrl.estimator, OffsetFreeEKF)
    assert not ctrl.estimator.learning
    with pytest.raises(ValueError, match="learning"):
        quad.make_controller("offset_free", learning=True)
    with pytest.raises(ValueError, match="disturbance_model"):
        quad.make_controller("offset_free", disturbance_model="wind")
    assert set(DISTURBANCE_MODELS) == {"full", "inputs", "thrust", "frozen"}


def test_toml_and_campaign_accept_the_kind(tmp_path: Any) -> None:
    from lbmpc.quadrotor.config import load_experiment_config

    path = tmp_path / "run.toml"
    path.write_text('[controller]\nhorizon = 12\n[controller.offset_free]\n'
                    'disturbance_model = "inputs"\n')
    cfg = load_experiment_config(path)
    assert cfg.options_for("offset_free") == {"horizon": 12, "disturbance_model": "inputs"}


def test_demo_accepts_the_kind() -> None:
    import argparse

    from lbmpc.cli import demo

    parser = argparse.ArgumentParser()
    demo.register(parser.add_subparsers())
    args = parser.parse_args(["demo", "--controllers", "linear", "offset_free"])
    assert args.controllers == ["linear", "offset_free"]


# ------------------------------------------------------------------ linear MPC at d̂ = 0
@pytest.mark.parametrize("preset", ["paper", "safe"])
def test_frozen_disturbance_gives_linear_mpc(preset: str) -> None:
    extra = {"offset_free": False} if preset == "safe" else {}
    runs = {}
    for kind, opts in (("linear", extra), ("offset_free", {"disturbance_model": "frozen"})):
        ctrl = quad.make_controller(kind, preset=preset, **opts)
        sim = QuadrotorSimulator(seed=1)
        y = sim.reset()
        ctrl.reset(y)
        us = []
        for i in range(80):
            sp = np.array([0.5 if i > 10 else 0.0, -0.3 if i > 30 else 0.0,
                           1.2 if i > 50 else 1.0])
            u = ctrl.step(y, sp)
            us.append(np.array(u))
            y = sim.step(u)
        runs[kind] = np.array(us)
        if kind == "offset_free":
            assert np.all(ctrl.estimator.input_disturbance == 0.0)
            assert np.all(ctrl.estimator.output_bias == 0.0)
    np.testing.assert_allclose(runs["offset_free"], runs["linear"], rtol=0, atol=1e-9)


# ------------------------------------------------------------------ offsets removed
@pytest.mark.parametrize("case", ["thrust_loss", "trim", "wind", "force"])
def test_offset_removed_on_every_axis(case: str) -> None:
    # The simulator's default truth already leaves linear MPC ~9 cm high (+3 % thrust);
    # each case adds a constant disturbance: 10 % thrust loss, attitude trim
    # (0.03, −0.02) rad, a (2, −1.5, 0) m/s wind, a (0.6, −0.4, −1) N force.
    linear = _hover_offset("linear", case)
    free = _hover_offset("offset_free", case)
    assert np.all(np.abs(free) < 2e-3), free  # < 2 mm on x1, x2, x3
    assert np.max(np.abs(linear)) > 0.05, linear  # what there was to remove


def test_offset_removed_with_the_safe_preset() -> None:
    free = _hover_offset("offset_free", "wind", preset="safe")
    assert np.all(np.abs(free) < 2e-3), free


def test_input_disturbances_alone_leave_the_wind_offset() -> None:
    # n_d = 3 = the tracked outputs, but not = the measured ones: a steady tilt that holds
    # a horizontal force cannot be explained by an input disturbance (the model says it
    # accelerates), so the lateral offset stays. The tilt biases of "full" remove it.
    inputs = _hover_offset("offset_free", "wind", disturbance_model="inputs")
    assert abs(inputs[0]) > 0.05 and abs(inputs[1]) > 0.05
    assert abs(inputs[2]) < 2e-3
    trim = _hover_offset("offset_free", "trim", disturbance_model="inputs")
    assert np.all(np.abs(trim) < 2e-3), trim


# ------------------------------------------------------------------ the paper's step
def test_runs_in_the_step_scenario() -> None:
    from lbmpc.quadrotor.scenarios import StepScenario, run_step_scenario

    sc = StepScenario(repeats=1, close_hold=0.0)
    res = run_step_scenario(sc, ("lbmpc", "linear", "offset_free"))
    assert set(res.trajectories) == {"lbmpc", "linear", "offset_free"}
    assert res.summary  # LBMPC against linear MPC, as before
    rms = {k: res.metrics[k]["rms_error_m"]["x3"] for k in res.metrics}
    # Offset-free: the height error of linear MPC (its ~9 cm offset) is gone.
    assert rms["offset_free"] < 0.5 * rms["linear"]

"""Robust measurements, offset-free estimation, soft recovery QP, stopping limits, tilt limit.

Oracles: the equations written out by hand (masked updates), an independent cvxpy
formulation (the soft QP), closed-loop properties with known answers (zero offset
under a constant disturbance), sampling (viability of the stopping limits).
"""

from __future__ import annotations

import numpy as np
import pytest

from lbmpc import quadrotor as quad
from lbmpc.invariant import stopping_constraints
from lbmpc.learning.dual_ekf import (
    DualEKF,
    EKFTuning,
    InputDisturbance,
    MeasurementScreen,
    offset_free_observer_gain,
)
from lbmpc.learning.observer import observer_gain
from lbmpc.learning.oracle import AffineOracle, OracleEntry, OracleParameter
from lbmpc.model import LinearAffineModel, steady_state_parametrization
from lbmpc.mpc.controller import LBMPCController, StepStatus
from lbmpc.mpc.problem import lbmpc_parameters
from lbmpc.quadrotor.learning import quadrotor_ekf_tuning, quadrotor_oracle
from lbmpc.sets import Box, Polytope
from lbmpc.simulation.plants import LinearAffinePlant
from lbmpc.solvers import solve_soft_qp

MODEL = quad.nominal_model()
ORACLE = quadrotor_oracle()
U_HOVER = np.array([0.0, 0.0, quad.HOVER_THRUST])
Y_HOVER = np.array([0.0, 0.0, 0.0, 0.0, 1.0])


def quad_ekf(**kw) -> DualEKF:
    return DualEKF(MODEL, ORACLE, quad.observer_gain_quadrotor(), quadrotor_ekf_tuning(),
                   x_hat0=np.r_[np.zeros(8), 1.0, 0.0], screen=quad.measurement_screen(),
                   channel_names=quad.OUTPUT_NAMES, **kw)


def gate_width(ekf: DualEKF, channel: int) -> float:
    """5σ of the predicted innovation of a channel (what the gate admits)."""
    C = MODEL.C
    Pe = ekf.state_covariance[:10, :10]
    noise = np.asarray(quad.MOCAP_NOISE_STD)[channel]
    return 5.0 * float(np.sqrt(C[channel] @ Pe @ C[channel] + noise**2))


# ----------------------------------------------------------------------------- screening


def test_the_gate_widens_while_a_channel_is_missing_and_returns() -> None:
    ekf = quad_ekf()
    rng = np.random.default_rng(0)
    for _ in range(200):  # reach the steady state
        ekf.update(Y_HOVER + 0.002 * rng.standard_normal(5), U_HOVER)
    steady, steady_x1 = gate_width(ekf, 4), gate_width(ekf, 0)
    assert 0.02 < steady < 0.06  # a few cm in hover: a 1 m spike is far outside
    for _ in range(20):
        y = Y_HOVER + 0.002 * rng.standard_normal(5)  # fresh frames (a repeat is stale)
        y[4] = np.nan
        ekf.update(y, U_HOVER)
        assert ekf.last_status == ("accepted",) * 4 + ("missing",)
    assert gate_width(ekf, 4) > 3 * steady  # 0.5 s without x3: the gate opens up
    # The lateral axes are decoupled from x3: their gate stays where it was.
    assert gate_width(ekf, 0) == pytest.approx(steady_x1, rel=0.05)
    for _ in range(300):
        ekf.update(Y_HOVER + 0.002 * rng.standard_normal(5), U_HOVER)
    assert gate_width(ekf, 4) == pytest.approx(steady, rel=0.05)
    assert ekf.channel_counts["missing"] == 20


def test_a_channel_back_after_a_gap_is_weighted_by_the_covariance() -> None:
    """After a 2 s dropout of x1 the returning innovation is applied as a Kalman update
    with the grown P_e (oracle: the formula written out), not through the fixed gain
    (whose 18 s⁻¹ velocity gain would turn 0.3 m of drift into a 5 m/s estimate)."""
    ekf = quad_ekf()
    rng = np.random.default_rng(7)
    for _ in range(200):
        ekf.update(Y_HOVER + 0.002 * rng.standard_normal(5), U_HOVER)
    for _ in range(80):
        y = Y_HOVER + 0.002 * rng.standard_normal(5)
        y[0] = np.nan
        ekf.update(y, U_HOVER)
    assert ekf.n_returns == 0
    x_prior, Pe = ekf.x_hat, ekf.state_covariance[:10, :10]
    AF, BH, kz = ekf.matrices()
    y = Y_HOVER + 0.002 * rng.standard_normal(5)
    y[0] = 0.3  # the vehicle drifted while x1 was missing
    ekf.update(y, U_HOVER)
    assert ekf.last_status == ("accepted",) * 5
    assert ekf.n_returns == 1 and "x1 back after a gap" in ekf.last_message
    C, R = MODEL.C, np.diag(np.asarray(quad.MOCAP_NOISE_STD) ** 2)
    L = Pe @ C.T @ np.linalg.inv(C @ Pe @ C.T + R)
    x_expected = AF @ (x_prior + L @ (y - C @ x_prior)) + BH @ U_HOVER + kz
    np.testing.assert_allclose(ekf.x_hat, x_expected, atol=1e-10)
    assert abs(ekf.x_hat[1]) < 1.0  # the fixed gain would have made it 5.4 m/s
    # The next (consistent) sample is an ordinary fixed-gain update again.
    ekf.update(np.r_[0.3, y[1:]] + 0.002 * rng.standard_normal(5), U_HOVER)
    assert ekf.n_returns == 1


def test_stale_and_implausible_channels() -> None:
    ekf = quad_ekf()
    y = Y_HOVER + 0.001
    ekf.update(y, U_HOVER)
    assert not ekf.last_rejected
    ekf.update(y, U_HOVER)  # the same frame again: every channel stale
    assert ekf.last_status == ("stale",) * 5 and ekf.last_n_rejected == 5
    bad = Y_HOVER + 0.0005
    bad[2] = 7.0  # beyond the plausible 5 m laterally
    ekf.update(bad, U_HOVER)
    assert ekf.last_status[2] == "implausible" and ekf.last_status.count("accepted") == 4
    assert "x2 implausible" in ekf.last_message
    assert ekf.channel_counts == {"missing": 0, "implausible": 1, "stale": 5, "gated": 0}


def test_reinitialisation_is_postponed_when_the_window_is_inconsistent() -> None:
    """Alternating wild samples: the estimate is not what is wrong, so no re-init."""
    ekf = quad_ekf()
    rng = np.random.default_rng(1)
    notes = []
    for k in range(30):
        y = Y_HOVER + 0.002 * rng.standard_normal(5)
        y[0] += 0.8 if k % 2 else -0.8
        ekf.update(y, U_HOVER)
        notes.append(ekf.last_message)
    assert ekf.n_reinitialisations == 0
    assert any("re-initialisation postponed" in m for m in notes)
    assert abs(ekf.x_hat[0]) < 0.01  # the estimate stays where the other channels put it


def test_masked_update_with_a_full_measurement_covariance() -> None:
    """With a non-diagonal Ξ a missing channel drops its row and column of Ξ (the
    accepted block is inverted), not just a column of C'Ξ⁻¹."""
    model = LinearAffineModel(np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]]),
                              np.eye(2), np.zeros(2), 0.1)
    oracle = AffineOracle(2, 1, [OracleParameter("dz", (OracleEntry("z", 1),), -1.0, 1.0)])
    Xi = np.array([[1e-2, 5e-3], [5e-3, 1e-2]])
    P2 = np.array([[1e-3], [2e-3]])
    tuning = EKFTuning(Xi=Xi, P2_0=P2, P3_0=[[1e-3]], Upsilon=[[0.0]])
    K = observer_gain(model.A, model.C, [0.5, 0.6])
    ekf = DualEKF(model, oracle, K, tuning, x_hat0=[0.1, 0.2],
                  screen=MeasurementScreen(gate_sigma=np.inf, reinit_after=0))
    ekf.update([np.nan, 0.5], [0.0])
    zeta = 0.5 - 0.2
    L = P2.T[:, 1:] / Xi[1, 1]  # the accepted block is Ξ_11 alone
    assert ekf.beta[0] == pytest.approx(L[0, 0] * zeta, rel=1e-12)
    x_pred = model.A @ np.array([0.1, 0.2]) + K[:, 1] * zeta
    np.testing.assert_allclose(ekf.x_hat, x_pred, atol=1e-14)


def test_a_parameter_with_zero_prior_variance_is_frozen() -> None:
    t = quadrotor_ekf_tuning()
    P3, Ups = np.array(t.P3_0), np.array(t.Upsilon)
    for M in (P3, Ups):
        M[6, :] = M[:, 6] = 0.0
    frozen = EKFTuning(t.Xi, t.P2_0, P3, Ups, t.delta)
    ekf = DualEKF(MODEL, ORACLE, quad.observer_gain_quadrotor(), frozen,
                  x_hat0=np.r_[np.zeros(8), 1.0, 0.0])
    rng = np.random.default_rng(2)
    for k in range(300):
        u = U_HOVER + np.array([0.05, -0.05, 0.5]) * np.sin(0.1 * k)
        ekf.update(Y_HOVER + 0.01 * rng.standard_normal(5), u)
    assert ekf.beta[6] == 0.0 and np.all(ekf.P3[6] == 0.0)
    assert np.any(ekf.beta != 0.0) and ekf.n_p3_repairs == 0


# ----------------------------------------------------------------------------- offset-free


def _cart() -> tuple[LinearAffineModel, InputDisturbance]:
    dt = 0.05
    model = LinearAffineModel.from_continuous(A=[[0, 1], [0, -0.5]], B=[[0], [1]],
                                              C=[[1, 0]], k=[0, 0], dt=dt)
    return model, InputDisturbance((0,), [-0.8], [0.8], process_std=0.01)


def test_augmented_model_and_gain() -> None:
    model, dist = _cart()
    aug = dist.augment(model)
    np.testing.assert_allclose(aug.A[:2, 2], model.B[:, 0])
    assert aug.A[2, 2] == 1.0 and aug.C.shape == (1, 3)
    K = offset_free_observer_gain(model, dist, [0.5, 0.6, 0.7])
    eig = np.sort(np.linalg.eigvals(aug.A - K @ aug.C).real)
    np.testing.assert_allclose(eig, [0.5, 0.6, 0.7], atol=1e-9)
    with pytest.raises(ValueError, match="inputs must be distinct"):
        InputDisturbance((), [], [])
    with pytest.raises(ValueError, match="persistence must lie in"):
        InputDisturbance((0,), [-1.0], [1.0], persistence=1.5)


def _cart_controller(disturbance: bool) -> LBMPCController:
    model, dist = _cart()
    steady = steady_state_parametrization(model, theta_outputs=[0])
    params = lbmpc_parameters(
        model, steady, Q=np.diag([10.0, 1.0]), R=np.eye(1), horizon=20,
        X=Polytope.from_bounds([-2, -1.5], [2, 1.5]), U=Polytope.from_bounds([-1], [1]),
        D=Box.symmetric([0.005, 0.02]), R_terminal=10 * np.eye(1))
    oracle = AffineOracle(2, 1, [OracleParameter("dz", (OracleEntry("z", 1),), -1e-9, 1e-9)])
    tuning = EKFTuning(Xi=[[1e-4]], P2_0=np.zeros((2, 1)), P3_0=[[0.0]], Upsilon=[[0.0]])
    if disturbance:
        K = offset_free_observer_gain(model, dist, [0.5, 0.6, 0.8])
        ekf = DualEKF(model, oracle, K, tuning, disturbance=dist)
    else:
        ekf = DualEKF(model, oracle, observer_gain(model.A, model.C, [0.5, 0.6]), tuning)
    return LBMPCController(params, ekf, oracle)


def test_offset_free_control_removes_a_constant_input_disturbance() -> None:
    """A constant force on the input (0.3 of U's range): without the disturbance model
    the cart settles off the set point; with it, on it, with d̂ equal to the force."""
    model, _ = _cart()
    force = 0.3

    def fly(ctrl: LBMPCController) -> tuple[float, LinearAffinePlant]:
        plant = LinearAffinePlant(model, h=lambda x, u: model.B[:, 0] * (-force))
        y = plant.reset([0.0, 0.0], seed=0)
        ctrl.reset(y)
        for _ in range(400):
            y = plant.step(ctrl.step(y, [1.0]))
        return float(plant.state[0]), plant

    with_d = _cart_controller(True)
    x_end, _ = fly(with_d)
    assert x_end == pytest.approx(1.0, abs=1e-6)
    assert with_d.last.disturbance[0] == pytest.approx(-force, abs=1e-6)
    assert with_d.offset_free
    x_plain, _ = fly(_cart_controller(False))
    assert abs(x_plain - 1.0) > 0.05


def test_with_the_disturbance_at_zero_it_is_the_plain_controller() -> None:
    a, b = _cart_controller(True), _cart_controller(False)
    rng = np.random.default_rng(3)
    for _ in range(10):
        x = rng.uniform([-1.0, -0.5], [1.0, 0.5])
        sp = rng.uniform(-1.5, 1.5, 1)
        ia, ib = a.solve_at(x, sp, None, np.zeros(1)), b.solve_at(x, sp)
        assert ia.status is ib.status is StepStatus.OPTIMAL
        np.testing.assert_allclose(ia.u, ib.u, atol=1e-10)
        np.testing.assert_allclose(ia.c, ib.c, atol=1e-10)
    # A disturbance moves the box of the planned input: the command stays in U.
    info = a.solve_at([0.0, 0.0], [1.9], None, np.array([0.5]))
    assert -1.0 <= info.u[0] <= 1.0
    np.testing.assert_allclose(info.u, np.clip(info.u_plan[0] - 0.5, -1.0, 1.0))


def test_offset_free_needs_a_box_input_set() -> None:
    """The moving input box needs rows that are bounds; u1 + u2 <= 1 is not one."""
    dt = 0.05
    model = LinearAffineModel.from_continuous(A=[[-0.5, 0], [0, -0.5]], B=np.eye(2),
                                              C=np.eye(2), k=[0, 0], dt=dt)
    dist = InputDisturbance((0,), [-0.8], [0.8], process_std=0.01)
    steady = steady_state_parametrization(model, theta_outputs=[0, 1])
    U = Polytope(np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0], [1.0, 1.0]]),
                 np.array([1.0, 1.0, 1.0, 1.0, 1.5]))
    params = lbmpc_parameters(model, steady, Q=np.eye(2), R=np.eye(2), horizon=5,
                              X=Polytope.from_bounds([-2, -1.5], [2, 1.5]), U=U,
                              D=Box.symmetric([0.005, 0.02]))
    oracle = AffineOracle(2, 2, [OracleParameter("dz", (OracleEntry("z", 1),), -1e-9, 1e-9)])
    tuning = EKFTuning(Xi=1e-4 * np.eye(2), P2_0=np.zeros((2, 1)), P3_0=[[0.0]],
                       Upsilon=[[0.0]])
    ekf = DualEKF(model, oracle, offset_free_observer_gain(model, dist, [0.5, 0.6, 0.8]),
                  tuning, disturbance=dist)
    with pytest.raises(ValueError, match="needs U to be a box"):
        LBMPCController(params, ekf, oracle)


# ----------------------------------------------------------------------------- recovery QP


def test_soft_qp_equals_an_l1_penalised_cvxpy_problem() -> None:
    import cvxpy as cp

    rng = np.random.default_rng(4)
    for _ in range(5):
        nv, r = 6, 10
        M = rng.standard_normal((nv, nv))
        W = M @ M.T + np.eye(nv)
        v = rng.standard_normal(nv)
        U = rng.standard_normal((r, nv))
        centre = U @ rng.standard_normal(nv)
        bl, bu = centre - 0.1, centre + 0.1
        bl[:3] += 3.0  # crossed on the first rows: infeasible as a hard problem
        w = np.where(np.arange(r) < 5, 2.0, 0.0)
        w[3:5] = 1.0
        bl[5:], bu[5:] = bl[5:] - 5.0, bu[5:] + 5.0  # the hard rows hold with room
        res = solve_soft_qp(W, v, U, bl, bu, w, penalty=50.0, slack_regularisation=1e-6)
        x = cp.Variable(nv)
        s = cp.Variable(r, nonneg=True)
        soft = w > 0
        cons = [U[~soft] @ x >= bl[~soft], U[~soft] @ x <= bu[~soft],
                U[soft] @ x + s[soft] >= bl[soft], U[soft] @ x - s[soft] <= bu[soft],
                s[~soft] == 0]
        obj = 0.5 * cp.quad_form(x, W) + v @ x + 50.0 * (w @ s) + 0.5e-6 * cp.sum_squares(s)
        cp.Problem(cp.Minimize(obj), cons).solve(solver=cp.CLARABEL)
        assert res.success
        np.testing.assert_allclose(res.x, x.value, atol=1e-5)
        assert res.max_violation == pytest.approx(float(np.max(s.value)), abs=1e-5)


def test_quadrotor_outside_X_gets_a_recovery_plan_that_pushes_back() -> None:
    ctrl = quad.make_controller("linear")
    x = np.zeros(10)
    x[8], x[9] = 3.1, 0.4  # above the ceiling and climbing
    info = ctrl.solve_at(x, [0.0, 0.0, 2.5], np.zeros(12))
    assert info.status is StepStatus.FALLBACK_RECOVERY
    assert info.u[2] < quad.HOVER_THRUST - 3.0  # thrust well below hover: coming down
    assert np.isfinite(info.objective) and "recovery" in info.message
    # Off the ceiling, the QP takes over again.
    x[8], x[9] = 2.0, 0.0
    assert ctrl.solve_at(x, [0.0, 0.0, 2.5], np.zeros(12)).status is StepStatus.OPTIMAL


# ----------------------------------------------------------------------------- limits


def test_stopping_constraints_are_viable_for_a_double_integrator() -> None:
    """From any state of the set, braking at the design deceleration keeps the next state
    inside (sampled, exact discrete-time double integrator at dt = 1 ms)."""
    a, vmax, lo, hi, dt = 1.2, 2.0, -2.0, 2.0, 1e-3
    S = stopping_constraints(2, 0, 1, lo, hi, a, vmax)
    rng = np.random.default_rng(5)
    pts = rng.uniform([lo, -vmax], [hi, vmax], size=(20000, 2))
    pts = pts[np.all(S.h[:, None] >= S.F @ pts.T, axis=0)]
    assert pts.shape[0] > 5000
    brake = -a * np.sign(pts[:, 1])
    nxt = np.column_stack([pts[:, 0] + dt * pts[:, 1] + 0.5 * dt**2 * brake,
                           pts[:, 1] + dt * brake])
    assert np.all(S.h[:, None] + 1e-12 >= S.F @ nxt.T)
    with pytest.raises(ValueError, match="lower must be < upper"):
        stopping_constraints(2, 0, 1, 1.0, 1.0, a, vmax)


def test_tilt_limit_follows_the_thrust_margin() -> None:
    lim = quad.TiltLimit()
    x = np.zeros(10)
    full = lim(x, np.zeros(3))[1][0]
    assert full == pytest.approx(float(quad.U_UPPER[0]))  # nominal: the whole ±35°
    prev = full
    for d3 in (-1.0, -2.0, -3.0, -3.5):
        cmd = lim(x, np.array([0.0, 0.0, d3]))[1][0]
        assert cmd <= prev
        prev = cmd
    # Hover at 90 % of the thrust limit: the command keeps cos²(0.71 cmd) ≥ 1.05 · 0.9.
    d90 = quad.HOVER_THRUST - 0.9 * float(quad.U_UPPER[2])
    cmd = lim(x, np.array([0.0, 0.0, d90]))[1][0]
    assert np.cos(0.71 * cmd) ** 2 == pytest.approx(1.05 * 0.9, rel=1e-9)
    assert lim(x, np.array([0.0, 0.0, -10.0]))[1][0] == pytest.approx(np.deg2rad(5.0))


# ----------------------------------------------------------------------------- LQR observer


def test_the_lqr_observer_screens_like_the_dual_ekf() -> None:
    """The Luenberger observer of the LQR baseline gates a 1 m height spike (and leaves
    the other channels in), and without a screen takes it in: the estimate jumps."""
    lqr = quad.make_controller("lqr")
    plain = quad.make_controller("lqr", robust_estimator=False)
    sp = [0.0, 0.0, 1.0]
    for ctrl in (lqr, plain):
        ctrl.reset(Y_HOVER)
        rng = np.random.default_rng(8)
        for _ in range(100):
            ctrl.step(Y_HOVER + 0.002 * rng.standard_normal(5), sp)
    spike = Y_HOVER + 0.002 * np.random.default_rng(9).standard_normal(5)
    spike[4] += 1.0
    for ctrl in (lqr, plain):
        ctrl.step(spike, sp)
    assert lqr.last.status == "measurement_rejected"
    assert "x3 gated" in lqr.last.extra["message"]
    assert lqr.observer.last_status == ("accepted",) * 4 + ("gated",)
    assert abs(lqr.observer.x_hat[9]) < 0.05  # the vertical speed estimate is unmoved
    assert abs(plain.observer.x_hat[9]) > 1.0  # 7.3 m/s per metre of innovation


def test_lqr_step_before_reset_resets_from_the_measurement() -> None:
    ctrl = quad.make_controller("lqr")
    u = ctrl.step(Y_HOVER, [0.0, 0.0, 1.0])
    assert ctrl.last.x_hat[8] == pytest.approx(1.0)  # not x̂ = 0 (on the ground)
    assert u[2] == pytest.approx(quad.HOVER_THRUST, abs=1e-6)
    with pytest.raises(RuntimeError, match="before reset"):
        quad.make_controller("lqr").step(np.full(5, np.nan), [0.0, 0.0, 1.0])

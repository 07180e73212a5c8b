"""Exact per-axis splitting of the condensed QP (lbmpc.mpc.decoupled)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

import lbmpc.mpc.qp_paths as qp_paths
from lbmpc import quadrotor as quad
from lbmpc.mpc.controller import LBMPCController, StepStatus
from lbmpc.mpc.decoupled import find_groups
from lbmpc.quadrotor.controllers import make_quadrotor_controller
from lbmpc.quadrotor.learning import quadrotor_oracle
from lbmpc.quadrotor.scenarios import hover_state
from lbmpc.quadrotor.simulator import QuadrotorSimulator
from lbmpc.simulation.closed_loop import step_manoeuvre


def _full_path(build: Any, *args: object, **kw: object) -> LBMPCController:
    """``build(*args, **kw)`` on the full QP (one solver), ``qp_path="full"``."""
    ctrl = build(*args, qp_path="full", **kw)
    assert ctrl.qp_groups is None and ctrl.qp_path == "full"
    return ctrl


def _coupled(kind: str = "lbmpc", **kw: object) -> LBMPCController:
    """The quadrotor controller on the full QP."""
    return _full_path(make_quadrotor_controller, kind, **kw)


def _random_case(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    o = quadrotor_oracle()
    x = np.zeros(10)
    x[0], x[4], x[8] = rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), rng.uniform(0.5, 2.0)
    x[[1, 5, 9]] += rng.uniform(-0.5, 0.5, 3)
    x[[2, 6]] += rng.uniform(-0.1, 0.1, 2)
    beta = rng.uniform(o.beta_min, o.beta_max)
    sp = np.clip(np.array([x[0], x[4], x[8]]) + rng.uniform(-1.0, 1.0, 3),
                 [-1.8, -2.8, 0.3], [1.8, 2.8, 2.8])
    return x, beta, sp


@pytest.mark.parametrize("path", ["auto", "per_group"])
def test_quadrotor_is_detected_as_three_axes(path: str) -> None:
    ctrl = make_quadrotor_controller("lbmpc", qp_path=path)
    assert ctrl.decoupled and ctrl.qp_path == ("riccati" if path == "auto" else path)
    groups = ctrl.qp_groups.groups
    assert [tuple(g[0]) for g in groups] == [tuple(a) for a in quad.AXES]
    assert [tuple(g[1]) for g in groups] == [(i,) for i in quad.AXIS_INPUTS]
    assert [tuple(g[2]) for g in groups] == [(0,), (1,), (2,)]
    assert ctrl.qp_groups.n_var_a == quad.HORIZON + 1


def test_omega_rows_touch_one_axis_and_its_theta() -> None:
    params = make_quadrotor_controller("lbmpc").params
    T, S = params.terminal, params.terminal_shift
    assert S is not None
    axis_of = np.empty(10, dtype=int)
    for a, states in enumerate(quad.AXES):
        axis_of[list(states)] = a
    for row, shift in zip(T.F, S, strict=True):
        axes = set(axis_of[np.flatnonzero(row[:10])]) | set(np.flatnonzero(row[10:]).tolist())
        if not axes:
            # "u_s(θ) ∈ U_t": no (x, θ) for the quadrotor, but it moves with the input box.
            assert np.any(shift)
            continue
        assert len(axes) == 1, row


def test_only_daqp_qp_form_is_split() -> None:
    assert not make_quadrotor_controller("lbmpc", qp_form="lsq").decoupled
    assert not make_quadrotor_controller("lbmpc", solver="quadprog").decoupled
    assert not make_quadrotor_controller("lbmpc", solver_settings={"eps_prox": 1e-6}).decoupled


def test_a_coupling_row_merges_the_groups() -> None:
    ctrl = make_quadrotor_controller("lbmpc")
    p, qp = ctrl.params, ctrl.qp
    args = (p.model.A, p.model.B, p.K, p.Q, p.R, p.P)
    assert find_groups(*args, qp.U, p.horizon, 3, quadrotor_oracle()) is not None
    U = np.vstack([qp.U, np.zeros(qp.n_var)])
    U[-1, 0] = U[-1, 1] = 1.0  # c_0 of axes 1 and 2 in one row
    groups = find_groups(*args, U, p.horizon, 3, quadrotor_oracle())
    assert groups is None  # two groups of different sizes are left coupled
    U[-1, 2] = 1.0
    assert find_groups(*args, U, p.horizon, 3, quadrotor_oracle()) is None  # one group
    # An oracle without a known pattern is not split.
    assert find_groups(*args, qp.U, p.horizon, 3, object()) is None


@pytest.mark.parametrize("preset", ["paper", "safe"])
@pytest.mark.parametrize("kind", ["lbmpc", "linear"])
def test_split_solution_equals_the_full_qp(kind: str, preset: str) -> None:
    """Also with the safe preset's moving input box (a thrust disturbance d, the tilt
    limit) and viability rows: the shifted bounds are the same in both paths."""
    a = make_quadrotor_controller(kind, preset=preset)
    b = _coupled(kind, preset=preset)
    rng = np.random.default_rng(7)
    n_active = 0
    for _ in range(25):
        x, beta, sp = _random_case(rng)
        d = None
        if preset == "safe":
            x[[1, 5, 9]] *= 0.3  # inside the stopping limits
            d = np.array([0.0, 0.0, rng.uniform(-2.0, 2.0)])
        if kind == "linear":
            beta = np.zeros(12)
        ia, ib = a.solve_at(x, sp, beta, d), b.solve_at(x, sp, beta, d)
        assert ia.status is ib.status is StepStatus.OPTIMAL
        for f in ("c", "theta", "u", "u_plan", "x_bar", "x_tilde", "x_s", "u_s"):
            np.testing.assert_allclose(getattr(ia, f), getattr(ib, f), atol=1e-8, rtol=0,
                                       err_msg=f)
        assert ia.objective == pytest.approx(ib.objective, rel=1e-9, abs=1e-8)
        ra, rb = a.last_qp_result, b.last_qp_result
        assert ra is not None and rb is not None and ra.dual_rows is not None and rb.dual_rows is not None
        np.testing.assert_allclose(ra.x, rb.x, atol=1e-8, rtol=0)
        np.testing.assert_allclose(ra.dual_rows, rb.dual_rows,
                                   atol=1e-6 * max(1.0, np.abs(rb.dual_rows).max()))
        assert ra.objective == pytest.approx(rb.objective, rel=1e-9, abs=1e-8)
        n_active += int(np.count_nonzero(np.abs(rb.dual_rows) > 1e-9) > 0)
        # The full QP of the decoupled controller is kept up to date on demand.
        np.testing.assert_allclose(a.qp.hessian, b.qp.hessian, rtol=1e-12, atol=1e-9)
        np.testing.assert_allclose(a.qp_solver.qp_data().W, b.qp.hessian, rtol=1e-12, atol=1e-9)
    assert n_active >= 5


def test_closed_loop_commands_equal_the_full_qp() -> None:
    a = make_quadrotor_controller("lbmpc")
    b = _coupled("lbmpc")
    sims = [QuadrotorSimulator(seed=3), QuadrotorSimulator(seed=3)]
    sched = step_manoeuvre(low=-1.0, high=1.0, height=1.0, hold=1.0, repeats=1, settle=0.5)
    ys = [s.reset(hover_state(-1.0, 0.0, 1.0), seed=3) for s in sims]
    a.reset(ys[0])
    b.reset(ys[1])
    worst = 0.0
    for i in range(150):
        sp = sched.at(i * sims[0].dt)
        ua, ub = a.step(ys[0], sp), b.step(ys[1], sp)
        worst = max(worst, float(np.max(np.abs(ua - ub))))
        ys = [sims[0].step(ua), sims[1].step(ub)]
    assert worst < 1e-8


def test_failures_of_one_axis_fall_back_as_before() -> None:
    ctrl = make_quadrotor_controller("lbmpc", qp_path="per_group")
    x = np.zeros(10)
    x[0], x[8] = -1.0, 1.0
    sp = np.array([0.0, 0.0, 1.0])
    first = ctrl.solve_at(x, sp, np.zeros(12))
    assert first.status is StepStatus.OPTIMAL
    # An infeasible axis (crossed bounds of one group) makes the whole QP infeasible.
    class Infeasible:
        def update(self, **kw: object) -> None:
            return None

        def solve(self) -> tuple[np.ndarray, float, int, dict[str, object]]:
            return np.zeros(16), 0.0, -1, {"iterations": 1}

    ctrl.qp_solver.models[2] = Infeasible()
    second = ctrl.solve_at(first.x_bar[1], sp, np.zeros(12))
    assert second.status is StepStatus.FALLBACK_SHIFTED
    assert second.qp_status == "infeasible"
    np.testing.assert_allclose(second.u, first.u_plan[1], atol=1e-9)
    assert np.isfinite(second.objective)


def _two_axis_controller(qp_path: str = "auto") -> LBMPCController:
    """Two double integrators (different weights), an affine oracle per axis, the dual EKF."""
    from scipy.linalg import block_diag

    from lbmpc.learning.dual_ekf import DualEKF, EKFTuning
    from lbmpc.learning.observer import observer_gain
    from lbmpc.learning.oracle import AffineOracle, OracleEntry, OracleParameter
    from lbmpc.model import LinearAffineModel, dlqr_paper, steady_state_parametrization
    from lbmpc.mpc.problem import lbmpc_parameters
    from lbmpc.sets import Box, Polytope

    dt = 0.1
    A1 = np.array([[1.0, dt], [0.0, 1.0]])
    B1 = np.array([[dt**2 / 2], [dt]])
    A, B = block_diag(A1, A1), block_diag(B1, B1)
    C = np.array([[1.0, 0, 0, 0], [0, 0, 1.0, 0]])
    model = LinearAffineModel(A, B, C, np.array([0.0, 0.01, 0.0, -0.02]), dt)
    steady = steady_state_parametrization(model, theta_outputs=(0, 1))
    Qs, Rs = [np.diag([1.0, 0.1]), np.diag([2.0, 0.3])], [np.eye(1), 3.0 * np.eye(1)]
    gains = [dlqr_paper(A1, B1, q, r) for q, r in zip(Qs, Rs, strict=True)]
    K = block_diag(*[g[0] for g in gains])
    P = block_diag(*[g[1] for g in gains])
    params = lbmpc_parameters(
        model, steady, Q=block_diag(*Qs), R=block_diag(*Rs), K=K, P=P, K_bar=K,
        X=Polytope.from_bounds([-5.0, -2.0, -5.0, -2.0], [5.0, 2.0, 5.0, 2.0]),
        U=Polytope.from_bounds([-1.0, -1.0], [1.0, 1.0]),
        D=Box.symmetric([0.001, 0.002, 0.001, 0.002]), horizon=10)
    oracle = AffineOracle(4, 2, (
        OracleParameter("a", (OracleEntry("F", 1, 1), OracleEntry("z", 1, 0)), -0.05, 0.05),
        OracleParameter("b", (OracleEntry("H", 3, 1),), -0.02, 0.02),
    ))
    L = block_diag(*[observer_gain(A1, np.array([[1.0, 0.0]]), [0.5, 0.6])] * 2)
    ekf = DualEKF(model, oracle, L, EKFTuning(np.eye(2) * 1e-4, np.zeros((4, 2)),
                                              np.eye(2) * 1e-4, np.eye(2) * 1e-6))
    return LBMPCController(params, ekf, oracle, qp_path=qp_path)


def test_a_general_block_diagonal_system_is_split_exactly() -> None:
    a = _two_axis_controller()
    assert a.decoupled
    assert [tuple(g[0]) for g in a.qp_groups.groups] == [(0, 1), (2, 3)]
    b = _full_path(_two_axis_controller)
    rng = np.random.default_rng(11)
    for _ in range(20):
        x = rng.uniform([-4, -1.5, -4, -1.5], [4, 1.5, 4, 1.5])
        beta = rng.uniform([-0.05, -0.02], [0.05, 0.02])
        sp = rng.uniform(-4.0, 4.0, 2)
        ia, ib = a.solve_at(x, sp, beta), b.solve_at(x, sp, beta)
        assert ia.status is ib.status
        if ia.status is StepStatus.OPTIMAL:
            np.testing.assert_allclose(ia.c, ib.c, atol=1e-8, rtol=0)
            np.testing.assert_allclose(ia.theta, ib.theta, atol=1e-8, rtol=0)
            np.testing.assert_allclose(ia.x_tilde, ib.x_tilde, atol=1e-8, rtol=0)
            assert ia.objective == pytest.approx(ib.objective, rel=1e-9, abs=1e-8)
    # Closed loop with learning on: the same commands.
    from lbmpc.simulation.plants import LinearAffinePlant

    plants = [LinearAffinePlant(a.params.model), LinearAffinePlant(b.params.model)]
    ys = [p.reset(np.array([-3.0, 0.0, 2.0, 0.0])) for p in plants]
    a.reset(ys[0])
    b.reset(ys[1])
    for _ in range(100):
        ua, ub = a.step(ys[0], [2.0, -1.0]), b.step(ys[1], [2.0, -1.0])
        np.testing.assert_allclose(ua, ub, atol=1e-8, rtol=0)
        ys = [plants[0].step(ua), plants[1].step(ub)]


def test_a_system_that_does_not_separate_takes_the_one_group_path() -> None:
    """The cart of the README (one axis): the compiled path with one group, equal to the
    full QP solved through numpy and DAQPSolver."""
    from lbmpc.learning.dual_ekf import DualEKF, EKFTuning
    from lbmpc.learning.observer import observer_gain
    from lbmpc.learning.oracle import AffineOracle, OracleEntry, OracleParameter
    from lbmpc.model import LinearAffineModel, dlqr_paper, steady_state_parametrization
    from lbmpc.mpc.problem import lbmpc_parameters
    from lbmpc.sets import Box, Polytope
    from lbmpc.simulation.plants import LinearAffinePlant

    def build(horizon: int = 12, qp_path: str = "per_group") -> LBMPCController:
        dt = 0.05
        model = LinearAffineModel(np.array([[1.0, dt], [0.0, 0.98]]),
                                  np.array([[0.5 * dt**2], [dt]]), np.array([[1.0, 0.0]]),
                                  np.zeros(2), dt)
        steady = steady_state_parametrization(model, theta_outputs=(0,))
        Q, R = np.diag([10.0, 1.0]), np.array([[0.1]])
        K, P = dlqr_paper(model.A, model.B, Q, R)
        params = lbmpc_parameters(
            model, steady, Q=Q, R=R, K=K, P=P, K_bar=K, horizon=horizon,
            X=Polytope.from_bounds([-2.0, -1.5], [2.0, 1.5]),
            U=Polytope.from_bounds([-3.0], [3.0]), D=Box.symmetric([0.002, 0.01]))
        oracle = AffineOracle(2, 1, [
            OracleParameter("dB", (OracleEntry("H", 1, 0),), -0.02, 0.02),
            OracleParameter("dz", (OracleEntry("z", 1),), -0.02, 0.02)])
        tuning = EKFTuning(Xi=[[1e-4]], P2_0=np.zeros((2, 2)), P3_0=np.diag([1e-5, 1e-5]),
                           Upsilon=np.diag([1e-7, 1e-6]))
        ekf = DualEKF(model, oracle, observer_gain(model.A, model.C, [0.5, 0.6]), tuning)
        return LBMPCController(params, ekf, oracle, qp_path=qp_path)

    a = build()
    assert a.qp_groups is not None and a.qp_groups.G == 1 and not a.decoupled
    assert a.qp_path == "one_group"
    # A large one-group QP stays with the full QP (faster there, lbmpc.mpc.qp_paths.ONE_GROUP_MAX_VARIABLES).
    with pytest.raises(ValueError, match="per_group"):
        build(horizon=qp_paths.ONE_GROUP_MAX_VARIABLES)
    b = _full_path(build)
    rng = np.random.default_rng(12)
    for _ in range(20):
        x = rng.uniform([-1.8, -1.2], [1.8, 1.2])
        beta, sp = rng.uniform(-0.02, 0.02, 2), rng.uniform(-1.9, 1.9, 1)
        ia, ib = a.solve_at(x, sp, beta), b.solve_at(x, sp, beta)
        assert ia.status is ib.status
        for f in ("c", "theta", "u", "x_bar", "x_tilde"):
            np.testing.assert_allclose(getattr(ia, f), getattr(ib, f), atol=1e-8, rtol=0)
        if ia.status is StepStatus.OPTIMAL:
            assert ia.objective == pytest.approx(ib.objective, rel=1e-9, abs=1e-10)
    plants = [LinearAffinePlant(a.params.model, h=lambda x, u: np.array([0.0, 0.01]))
              for _ in range(2)]
    ys = [p.reset(np.zeros(2)) for p in plants]
    a.reset(ys[0])
    b.reset(ys[1])
    for _ in range(120):
        ua, ub = a.step(ys[0], [1.0]), b.step(ys[1], [1.0])
        np.testing.assert_allclose(ua, ub, atol=1e-8, rtol=0)
        ys = [plants[0].step(ua), plants[1].step(ub)]


def test_an_axis_whose_learned_model_did_not_move_is_not_refreshed() -> None:
    """Regression for the skip in refresh_groups: a learned model that moves one axis
    recomputes (and hands DAQP) only that axis's QP, and every group's data equal those
    of a QP refreshed from scratch with the same model. (The closed loop against the
    full QP, with the vertical axis never moving in the safe preset, is
    test_closed_loop_commands_equal_the_full_qp.)"""
    md = quad.nominal_model()
    o = quadrotor_oracle()
    rng = np.random.default_rng(5)
    F, H, z = o.matrices(rng.uniform(o.beta_min, o.beta_max))
    ABk0 = np.concatenate((md.A + F, md.B + H, (md.k + z)[:, None]), axis=1)
    dq = make_quadrotor_controller("lbmpc").qp_groups
    dq.set_learned_block(ABk0)
    v0 = np.array(dq.hessian_versions)
    ABk1 = ABk0.copy()
    ABk1[1, 2] *= 1.01  # only the x1 axis (group 0) moves
    dq.set_learned_block(ABk1)
    assert (np.array(dq.hessian_versions) - v0).tolist() == [1, 0, 0]
    dq.set_learned_block(ABk1)  # the same model again: nothing to do
    assert (np.array(dq.hessian_versions) - v0).tolist() == [1, 0, 0]
    fresh = make_quadrotor_controller("lbmpc").qp_groups
    fresh.set_learned_block(ABk1)
    np.testing.assert_array_equal(dq.hessians, fresh.hessians)
    x_hat, _beta, sp = _random_case(rng)
    staged = []
    for q in (dq, fresh):
        v = np.zeros((q.G, q.n_var_a))
        bl, bu = np.zeros((q.G, q.r_max)), np.zeros((q.G, q.r_max))
        q.stage(x_hat, np.r_[sp, np.zeros(7)], np.zeros(3), sp, v, bl, bu, 1e-9)
        staged.append((v, bl, bu))
    for a, b in zip(*staged, strict=True):
        np.testing.assert_array_equal(a, b)

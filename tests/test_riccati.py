"""The Riccati path (lbmpc.mpc.riccati): the condensed QP solved in O(N) by a dual active
set whose Hessian solves are Riccati recursions.

Oracles: DAQP on the same per-group condensed QPs (the ``per_group`` path), DAQP on the
full condensed QP formed densely (``full`` and :func:`lbmpc.solvers.solve_qp`), cvxpy with
Clarabel at tight tolerances, and the KKT conditions of the formed QP.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from lbmpc.learning.dual_ekf import DualEKF, EKFTuning
from lbmpc.learning.observer import observer_gain
from lbmpc.learning.oracle import AffineOracle, OracleEntry, OracleParameter
from lbmpc.model import LinearAffineModel, steady_state_parametrization
from lbmpc.mpc._riccati_kernels import RICCATI_INFEASIBLE, RICCATI_OPTIMAL
from lbmpc.mpc.condensing import CondensedLBMPC, ConstraintBuilder, nominal_prediction
from lbmpc.mpc.controller import LBMPCController, StepStatus
from lbmpc.mpc.decoupled import DecoupledQP
from lbmpc.mpc.problem import lbmpc_parameters
from lbmpc.mpc.qp_paths import RICCATI_MAX_GROWTH, prediction_growth
from lbmpc.mpc.riccati import RiccatiQP, riccati_rows
from lbmpc.quadrotor.controllers import make_quadrotor_controller
from lbmpc.quadrotor.learning import quadrotor_oracle
from lbmpc.quadrotor.scenarios import hover_state
from lbmpc.quadrotor.simulator import QuadrotorSimulator
from lbmpc.simulation.closed_loop import step_manoeuvre
from lbmpc.solvers import solve_qp


def _random_quadrotor_case(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray,
                                                                np.ndarray]:
    o = quadrotor_oracle()
    x = np.zeros(10)
    x[0], x[4], x[8] = rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), rng.uniform(0.5, 2.0)
    x[[1, 5, 9]] += rng.uniform(-0.4, 0.4, 3)
    x[[2, 6]] += rng.uniform(-0.1, 0.1, 2)
    beta = rng.uniform(o.beta_min, o.beta_max)
    sp = np.clip(np.array([x[0], x[4], x[8]]) + rng.uniform(-1.5, 1.5, 3),
                 [-1.8, -2.8, 0.3], [1.8, 2.8, 2.8])
    return x, beta, sp


def _kkt_residuals(data: Any, x: np.ndarray, y: np.ndarray) -> tuple[float, float, float]:
    """Stationarity ‖Wx + v + U'y‖∞ (DAQP's sign), primal violation, complementarity."""
    W, v, U, lo, hi = data.W, data.v, data.U, data.b_L, data.b_U
    stat = float(np.max(np.abs(W @ x + v + U.T @ y)))
    r = U @ x
    primal = float(max(np.max(lo - r), np.max(r - hi), 0.0))
    # y > 0: the upper bound is active; y < 0: the lower one.
    up = np.where(y > 0, y, 0.0) * np.where(np.isfinite(hi), hi - r, 0.0)
    down = np.where(y < 0, y, 0.0) * np.where(np.isfinite(lo), r - lo, 0.0)
    comp = float(np.max(np.abs(up + down)))
    assert np.all(np.isfinite(hi[y > 0])) and np.all(np.isfinite(lo[y < 0]))
    return stat, primal, comp


# ------------------------------------------------------------------ the quadrotor


def test_auto_takes_the_riccati_path_for_the_quadrotor() -> None:
    ctrl = make_quadrotor_controller("lbmpc")
    assert ctrl.qp_path == "riccati" and ctrl.decoupled
    assert type(ctrl.qp_solver) is RiccatiQP and ctrl.qp_groups.G == 3
    # Another backend or form keeps its path.
    assert make_quadrotor_controller("lbmpc", qp_form="lsq").qp_path == "full"
    assert make_quadrotor_controller("lbmpc", qp_path="per_group").qp_path == "per_group"


@pytest.mark.parametrize("preset", ["paper", "safe"])
@pytest.mark.parametrize("kind", ["lbmpc", "linear"])
def test_closed_loop_equals_daqp_on_the_same_per_axis_qps(kind: str, preset: str) -> None:
    """Same measurements into both controllers: the same commands, statuses and QP
    solutions (μ, multipliers, objective), to round-off."""
    a = make_quadrotor_controller(kind, preset=preset)
    b = make_quadrotor_controller(kind, preset=preset, qp_path="per_group")
    sim = QuadrotorSimulator(seed=4)
    sched = step_manoeuvre(low=-1.0, high=1.0, height=1.0, hold=1.5, repeats=1, settle=0.5)
    y = sim.reset(hover_state(-1.0, 0.0, 1.0), seed=4)
    a.reset(y)
    b.reset(y)
    worst_u = worst_mu = worst_y = 0.0
    active = 0
    for i in range(200):
        sp = sched.at(i * sim.dt)
        ua, ub = a.step(y, sp), b.step(y, sp)
        assert a.last.status is b.last.status
        worst_u = max(worst_u, float(np.max(np.abs(ua - ub))))
        ra, rb = a.last_qp_result, b.last_qp_result
        assert ra is not None and rb is not None and ra.x is not None and rb.x is not None
        assert ra.dual_rows is not None and rb.dual_rows is not None
        worst_mu = max(worst_mu, float(np.max(np.abs(ra.x - rb.x))))
        worst_y = max(worst_y, float(np.max(np.abs(ra.dual_rows - rb.dual_rows)))
                      / max(1.0, float(np.max(np.abs(rb.dual_rows)))))
        assert ra.objective == pytest.approx(rb.objective, rel=1e-9, abs=1e-8)
        active += int(np.any(rb.dual_rows != 0))
        y = sim.step(ua)
    assert worst_u < 1e-9 and worst_mu < 1e-8 and worst_y < 1e-7
    assert active >= 20  # the test exercised active rows, not only unconstrained steps


@pytest.mark.parametrize("horizon", [15, 60])
def test_solutions_equal_the_dense_qp_and_satisfy_kkt(horizon: int) -> None:
    """Random states, models and set points: μ equal to DAQP on the densely formed full QP
    and to per-axis DAQP; the KKT conditions of the formed QP hold at the solution."""
    a = make_quadrotor_controller("lbmpc", horizon=horizon)
    b = make_quadrotor_controller("lbmpc", horizon=horizon, qp_path="per_group")
    rng = np.random.default_rng(3)
    n_active = 0
    for _ in range(12):
        x, beta, sp = _random_quadrotor_case(rng)
        ia, ib = a.solve_at(x, sp, beta), b.solve_at(x, sp, beta)
        assert ia.status is ib.status
        if ia.status is not StepStatus.OPTIMAL:
            continue
        ra, rb = a.last_qp_result, b.last_qp_result
        assert ra is not None and ra.x is not None and ra.dual_rows is not None
        assert rb is not None and rb.x is not None
        np.testing.assert_allclose(ra.x, rb.x, atol=1e-8, rtol=0)
        data = a.qp_solver.qp_data()
        dense = solve_qp(data.W, data.v, data.U, data.b_L, data.b_U, solver="daqp")
        assert dense.x is not None
        np.testing.assert_allclose(ra.x, dense.x, atol=1e-7, rtol=0)
        scale = max(1.0, float(np.max(np.abs(data.W))), float(np.max(np.abs(data.v))))
        stat, primal, comp = _kkt_residuals(data, ra.x, ra.dual_rows)
        assert stat < 1e-9 * scale and primal < 1e-9 and comp < 1e-9 * scale
        n_active += int(np.count_nonzero(ra.dual_rows))
    assert n_active >= 10


def test_solution_equals_cvxpy_clarabel() -> None:
    cp = pytest.importorskip("cvxpy")
    a = make_quadrotor_controller("lbmpc")
    rng = np.random.default_rng(9)
    compared = 0
    for _ in range(6):
        x, beta, sp = _random_quadrotor_case(rng)
        if a.solve_at(x, sp, beta).status is not StepStatus.OPTIMAL:
            continue
        res = a.last_qp_result
        assert res is not None and res.x is not None
        d = a.qp_solver.qp_data()
        mu = cp.Variable(d.v.size)
        lo_ok, hi_ok = np.isfinite(d.b_L), np.isfinite(d.b_U)
        cons = [d.U[lo_ok] @ mu >= d.b_L[lo_ok], d.U[hi_ok] @ mu <= d.b_U[hi_ok]]
        prob = cp.Problem(cp.Minimize(0.5 * cp.quad_form(mu, cp.psd_wrap(d.W)) + d.v @ mu), cons)
        prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
        assert prob.status == "optimal"
        # The inputs c agree closely; θ is a flat direction (weight ε = 1e-3): an interior
        # point's θ is off by up to ~1e-3 at these tolerances for a cost change of ~1e-9
        # (ours is the lower objective, checked below).
        nc = a.N * a.m
        np.testing.assert_allclose(res.x[:nc], mu.value[:nc], atol=1e-6, rtol=0)
        np.testing.assert_allclose(res.x[nc:], mu.value[nc:], atol=1e-2, rtol=0)
        assert res.objective == pytest.approx(float(prob.value), rel=1e-9, abs=1e-6)
        assert res.objective <= float(prob.value) + 1e-9 * abs(float(prob.value))
        compared += 1
    assert compared >= 4


def test_long_horizon_equals_daqp() -> None:
    """N = 120, where the per-axis DAQP path refactors 121 × 121 Hessians."""
    a = make_quadrotor_controller("lbmpc", horizon=120, preset="paper")
    b = make_quadrotor_controller("lbmpc", horizon=120, preset="paper", qp_path="per_group")
    rng = np.random.default_rng(21)
    for _ in range(4):
        x, beta, sp = _random_quadrotor_case(rng)
        ia, ib = a.solve_at(x, sp, beta), b.solve_at(x, sp, beta)
        assert ia.status is ib.status
        np.testing.assert_allclose(ia.u, ib.u, atol=1e-8, rtol=0)
        np.testing.assert_allclose(ia.c, ib.c, atol=1e-7, rtol=0)


def test_hot_start_repeats_the_solution_in_one_iteration_and_reset_forgets_it() -> None:
    ctrl = make_quadrotor_controller("lbmpc")
    x = hover_state(-1.0, 0.0, 1.0)
    x[1] = 1.5  # fast toward +x: the velocity and stopping rows are active
    sp = np.array([1.5, 0.0, 1.0])
    first = ctrl.solve_at(x, sp, np.zeros(12))
    assert first.status is StepStatus.OPTIMAL
    r1 = ctrl.last_qp_result
    assert r1 is not None and r1.dual_rows is not None and np.count_nonzero(r1.dual_rows) >= 2
    again = ctrl.solve_at(x, sp, np.zeros(12))
    r2 = ctrl.last_qp_result
    assert r2 is not None and r2.x is not None and r1.x is not None
    np.testing.assert_allclose(r2.x, r1.x, atol=1e-12, rtol=0)
    assert r2.iterations == 3  # one check per axis: the working set was already optimal
    np.testing.assert_allclose(again.u, first.u, atol=1e-12, rtol=0)
    ctrl.qp_solver.reset_warm_start()
    ctrl.solve_at(x, sp, np.zeros(12))
    r3 = ctrl.last_qp_result
    assert r3 is not None and r3.x is not None
    assert r3.iterations > r2.iterations
    np.testing.assert_allclose(r3.x, r1.x, atol=1e-10, rtol=0)


@pytest.mark.parametrize("path", ["riccati", "per_group"])
def test_infeasible_and_outside_x_fall_back_like_daqp(path: str) -> None:
    """x̂ far beyond the stopping limits (infeasible QP) and x̂ outside X: the same
    fallbacks, statuses and plans on both paths."""
    ref = make_quadrotor_controller("lbmpc", qp_path="per_group")
    ctrl = make_quadrotor_controller("lbmpc", qp_path=path)
    sp = np.array([0.0, 0.0, 1.0])
    for x in (hover_state(1.7, 0.0, 1.0), hover_state(0.0, 0.0, 2.9)):
        x = x.copy()
        x[1] = 3.0  # faster toward +x than the rows allow
        ia, ib = ctrl.solve_at(x, sp, np.zeros(12)), ref.solve_at(x, sp, np.zeros(12))
        assert ia.status is ib.status
        assert ia.status is not StepStatus.OPTIMAL
        np.testing.assert_allclose(ia.u, ib.u, atol=1e-7, rtol=0)
        assert ia.qp_status == ib.qp_status


def test_a_group_that_fails_is_recovered_alone() -> None:
    ctrl = make_quadrotor_controller("lbmpc")
    ref = make_quadrotor_controller("lbmpc", qp_path="per_group")
    x = hover_state(0.0, 0.0, 1.0)
    x[1] = 3.0  # only the x1 axis is infeasible
    sp = np.array([0.0, 0.0, 1.0])
    ia, ib = ctrl.solve_at(x, sp, np.zeros(12)), ref.solve_at(x, sp, np.zeros(12))
    assert ia.status is ib.status is StepStatus.FALLBACK_RECOVERY
    assert "group(s) 0" in ia.message
    assert ctrl.qp_solver.group_ok.tolist() == [False, True, True]
    np.testing.assert_allclose(ia.c, ib.c, atol=1e-7, rtol=0)


# ------------------------------------------------------------------ generic systems


def _generic_qp(rng: np.random.Generator, n: int, m: int, N: int, *, degenerate: bool = False
                ) -> tuple[CondensedLBMPC, DecoupledQP, RiccatiQP, dict[str, np.ndarray]]:
    """A random system, weights and stage rows (box, a θ-coupled terminal row, and with
    ``degenerate`` duplicated and equality rows), the QP, its one group and the solver."""
    A = np.eye(n) + 0.2 * rng.standard_normal((n, n))
    B = rng.standard_normal((n, m))
    k = 0.05 * rng.standard_normal(n)
    K = -0.1 * rng.standard_normal((m, n))
    Q = np.diag(rng.uniform(0.1, 5.0, n))
    R = np.diag(rng.uniform(0.1, 2.0, m))
    P = 3.0 * Q
    nt = 1
    rows = ConstraintBuilder(n, m, nt, N)
    for i in range(1, N + 1):
        rows.state(i, np.eye(n), -np.full(n, 2.0), np.full(n, 2.0), "X")
    for j in range(N):
        rows.input(j, np.eye(m), -np.full(m, 1.0), np.full(m, 1.0), "U")
    rows.state(N, np.ones((1, n)), np.array([-0.5]), np.array([0.5]), "terminal",
               F_theta=-np.ones((1, nt)))
    if degenerate:
        rows.state(1, np.eye(n)[:1], np.array([-2.0]), np.array([2.0]), "X")  # a duplicate
        rows.input(N - 1, np.eye(m)[:1], np.array([0.1]), np.array([0.1]), "U")  # equality
        rows.input(N - 1, 2.0 * np.eye(m)[:1], np.array([0.2]), np.array([0.2]), "U")  # again
    nom = nominal_prediction(A, B, k, K, N)
    qp = CondensedLBMPC(nom, Q, R, P, nt, 1e-2, rows.build())
    groups = [(np.arange(n), np.arange(m), np.arange(nt))]
    dq = DecoupledQP(qp, A, B, k, K, Q, R, P, groups)
    rr = riccati_rows(qp, dq)
    assert rr is not None
    learned = np.concatenate([A + 0.05 * rng.standard_normal((n, n)),
                              B + 0.05 * rng.standard_normal((n, m)), (k + 0.01)[:, None]], axis=1)
    solver = RiccatiQP(qp, dq, rr, learned)
    return qp, dq, solver, {"A": A, "B": B, "k": k, "learned": learned}


def _dense_solution(qp: CondensedLBMPC, learned: np.ndarray, x_hat: np.ndarray,
                    x_s: np.ndarray, u_s: np.ndarray, sp: np.ndarray) -> Any:
    n, m = qp.n, qp.m
    qp.set_learned_model(learned[:, :n], learned[:, n : n + m], learned[:, n + m])
    bL, bU = qp.bounds(x_hat)
    v = -2.0 * (qp.W1.T @ qp.lsq_target(x_hat, x_s, u_s, sp))
    return solve_qp(qp.hessian, v, qp.U, bL, bU, solver="daqp"), (qp.hessian, v, qp.U, bL, bU)


@settings(max_examples=40, deadline=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much])
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 4), m=st.integers(1, 3),
       N=st.integers(1, 25), degenerate=st.booleans(), scale=st.floats(0.1, 4.0))
def test_random_systems_equal_the_dense_qp(seed: int, n: int, m: int, N: int,
                                           degenerate: bool, scale: float) -> None:
    """Property: for random systems, rows and states (feasible or not), the Riccati solver
    and DAQP on the densely formed QP agree on feasibility and on the minimiser."""
    rng = np.random.default_rng(seed)
    qp, _dq, solver, d = _generic_qp(rng, n, m, N, degenerate=degenerate)
    # The systems "auto" hands to the Riccati path (lbmpc.mpc.qp_paths.RICCATI_MAX_GROWTH).
    assume(prediction_growth(d["A"], N) <= RICCATI_MAX_GROWTH)
    for _ in range(3):  # consecutive solves: the hot start is exercised too
        x_hat = scale * rng.uniform(-1.0, 1.0, n)
        x_s = rng.uniform(-0.5, 0.5, n)
        u_s = rng.uniform(-0.3, 0.3, m)
        sp = rng.uniform(-0.5, 0.5, 1)
        solver.update(x_hat, x_s, u_s, sp, None)
        res = solver.solve()
        ref, data = _dense_solution(qp, d["learned"], x_hat, x_s, u_s, sp)
        if solver.fixed_violation() > 1e-9:
            continue  # x̂ breaks a row no input moves: the controller does not solve then
        assert res.success == ref.success, (res.status, ref.status)
        if not res.success:
            continue
        assert res.x is not None and ref.x is not None and res.dual_rows is not None
        W, v, U, bL, bU = data
        f_ref = 0.5 * ref.x @ W @ ref.x + v @ ref.x
        assert res.objective == pytest.approx(f_ref, rel=1e-8, abs=1e-8)
        assert res.objective == pytest.approx(0.5 * res.x @ W @ res.x + v @ res.x,
                                              rel=1e-8, abs=1e-8)
        r = U @ res.x
        # Rows hold to the solver's tolerance, 1e-9 · (1 + |row value|).
        row_scale = 1.0 + float(np.max(np.abs(r)))
        assert solver.violation() <= 1e-9 * row_scale
        assert max(float(np.max(bL - r)), float(np.max(r - bU))) < 1e-8 * row_scale
        # The minimiser itself where the dense QP pins it down (an unstable A over a long
        # horizon makes the condensed Hessian ill-conditioned: the dense reference's own
        # point then moves by ~1e-7 between backends).
        if np.linalg.cond(W) < 1e8:
            scale_x = max(1.0, float(np.max(np.abs(ref.x))))
            np.testing.assert_allclose(res.x, ref.x, atol=1e-6 * scale_x, rtol=0)


def test_infeasible_rows_are_reported_not_raised() -> None:
    rng = np.random.default_rng(1)
    qp, _dq, solver, d = _generic_qp(rng, 2, 1, 6)
    x_hat = np.array([1.9, 1.9])  # a push that |u| ≤ 1 cannot stop in time
    solver.update(x_hat, np.zeros(2), np.zeros(1), np.zeros(1), None)
    res = solver.solve()
    ref, _ = _dense_solution(qp, d["learned"], x_hat, np.zeros(2), np.zeros(1), np.zeros(1))
    assert res.success == ref.success
    if not res.success:
        assert solver.status[0] == RICCATI_INFEASIBLE and res.x is None
    # Crossed bounds (a shift that empties a row) are infeasible before any iteration.
    rows = ConstraintBuilder(2, 1, 1, 3, n_shift=2)
    rows.input(0, np.eye(1), np.array([-1.0]), np.array([1.0]), "U", S_lo=np.array([[1.0, 0.0]]),
               S_hi=np.array([[0.0, 1.0]]))
    A, B = np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]])
    nom = nominal_prediction(A, B, np.zeros(2), np.zeros((1, 2)), 3)
    qp2 = CondensedLBMPC(nom, np.eye(2), np.eye(1), np.eye(2), 1, 1e-2, rows.build())
    dq2 = DecoupledQP(qp2, A, B, np.zeros(2), np.zeros((1, 2)), np.eye(2), np.eye(1), np.eye(2),
                      [(np.arange(2), np.arange(1), np.arange(1))])
    rr = riccati_rows(qp2, dq2)
    assert rr is not None
    s2 = RiccatiQP(qp2, dq2, rr, np.concatenate([A, B, np.zeros((2, 1))], axis=1))
    s2.update(np.zeros(2), np.zeros(2), np.zeros(1), np.zeros(1), np.array([1.5, -1.5]))
    out = s2.solve()
    assert not out.success and s2.status[0] == RICCATI_INFEASIBLE
    s2.update(np.zeros(2), np.zeros(2), np.zeros(1), np.zeros(1), np.zeros(2))
    assert s2.solve().success and s2.status[0] == RICCATI_OPTIMAL


def test_a_row_on_two_stages_is_not_taken_and_qp_path_is_checked() -> None:
    model = LinearAffineModel([[1.0, 0.05], [0.0, 1.0]], [[0.00125], [0.05]], [[1.0, 0.0]],
                              dt=0.05)
    params = lbmpc_parameters(
        model, steady_state_parametrization(model, [0]), Q=np.eye(2), R=np.eye(1),
        X=([-2, -1], [2, 1]), U=([-1], [1]), D=([-1e-3, -1e-2], [1e-3, 1e-2]), horizon=10)
    obs = _observer(model)
    qp = LBMPCController(params, obs).qp
    # A rate row ǔ_1 − ǔ_0 couples two stages: the Riccati rows refuse it.
    G = np.zeros((1, qp.constraints.G.shape[1]))
    G[0, 10 * 2], G[0, 10 * 2 + 1] = -1.0, 1.0
    from lbmpc.mpc.condensing import ConstraintRows

    cons = qp.constraints
    rate = ConstraintRows(np.vstack([cons.G, G]), np.r_[cons.lo, -0.1], np.r_[cons.hi, 0.1],
                          (*cons.labels, "rate"))
    qp_rate = CondensedLBMPC(qp.nominal, params.Q, params.R, params.P, 1, 1e-3, rate)
    dq = DecoupledQP(qp_rate, model.A, model.B, model.k, params.K, params.Q, params.R, params.P,
                     [(np.arange(2), np.arange(1), np.arange(1))])
    assert riccati_rows(qp_rate, dq) is None
    with pytest.raises(ValueError, match="qp_path must be one of"):
        LBMPCController(params, obs, qp_path="fast")
    with pytest.raises(ValueError, match="per_group"):
        LBMPCController(params, obs, qp_path="per_group", qp_form="lsq")
    assert LBMPCController(params, obs, qp_path="full").qp_path == "full"
    # The Riccati path is its own solver: a backend, form or settings for it are an error.
    for kw in ({"solver": "quadprog"}, {"qp_form": "lsq"}, {"solver_settings": {"eps_prox": 1e-6}}):
        with pytest.raises(ValueError, match=f"qp_path='riccati' .* {next(iter(kw))}="):
            LBMPCController(params, obs, qp_path="riccati", **kw)


def _observer(model: LinearAffineModel) -> Any:
    from lbmpc.learning.observer import LuenbergerObserver

    return LuenbergerObserver(model, observer_gain(model.A, model.C, [0.5, 0.6]))


def test_a_learning_cart_flies_the_same_on_both_paths() -> None:
    """A generic one-group system with the dual EKF learning: closed loop on the Riccati
    path equals the one-group DAQP path."""
    from lbmpc.simulation.plants import LinearAffinePlant

    dt = 0.05
    model = LinearAffineModel(np.array([[1.0, dt], [0.0, 0.98]]), np.array([[0.5 * dt**2], [dt]]),
                              np.array([[1.0, 0.0]]), np.zeros(2), dt)
    steady = steady_state_parametrization(model, theta_outputs=(0,))
    params = lbmpc_parameters(model, steady, Q=np.diag([10.0, 1.0]), R=np.array([[0.1]]),
                              X=([-2.0, -1.5], [2.0, 1.5]), U=([-3.0], [3.0]),
                              D=([-0.002, -0.01], [0.002, 0.01]), horizon=30)
    oracle = AffineOracle(2, 1, [
        OracleParameter("dB", (OracleEntry("H", 1, 0),), -0.02, 0.02),
        OracleParameter("dz", (OracleEntry("z", 1),), -0.02, 0.02)])

    def build(path: str) -> LBMPCController:
        tuning = EKFTuning(Xi=[[1e-4]], P2_0=np.zeros((2, 2)), P3_0=np.diag([1e-5, 1e-5]),
                           Upsilon=np.diag([1e-7, 1e-6]))
        ekf = DualEKF(model, oracle, observer_gain(model.A, model.C, [0.5, 0.6]), tuning)
        return LBMPCController(params, ekf, oracle, qp_path=path)

    a, b = build("auto"), build("full")
    assert a.qp_path == "riccati" and b.qp_path == "full"
    plants = [LinearAffinePlant(model, h=lambda x, u: np.array([0.0, 0.01])) for _ in range(2)]
    ys = [p.reset(np.array([-1.5, 0.0])) for p in plants]
    a.reset(ys[0])
    b.reset(ys[1])
    for i in range(150):
        sp = [1.8 if (i // 50) % 2 == 0 else -1.8]
        ua, ub = a.step(ys[0], sp), b.step(ys[1], sp)
        np.testing.assert_allclose(ua, ub, atol=1e-8, rtol=0)
        assert a.last.status is b.last.status
        ys = [plants[0].step(ua), plants[1].step(ub)]


def test_auto_keeps_the_condensed_qp_for_a_strongly_unstable_model() -> None:
    """ρ(A) = 1.3 over N = 30 grows the plan's sensitivities by ~2·10³: "auto" keeps the
    prestabilised condensed QP (DAQP); "riccati" can still be asked for, and agrees there."""
    model = LinearAffineModel([[1.3, 0.05], [0.0, 1.3]], [[0.00125], [0.05]], [[1.0, 0.0]],
                              dt=0.05)
    params = lbmpc_parameters(
        model, steady_state_parametrization(model, [0]), Q=np.eye(2), R=np.eye(1),
        X=([-2, -3], [2, 3]), U=([-10], [10]), D=([-1e-3, -1e-2], [1e-3, 1e-2]), horizon=30)
    assert prediction_growth(model.A, 30) > RICCATI_MAX_GROWTH
    auto = LBMPCController(params, _observer(model))
    forced = LBMPCController(params, _observer(model), qp_path="riccati")
    assert auto.qp_path == "one_group" and forced.qp_path == "riccati"
    for x in ([0.5, 0.0], [-1.0, 1.0], [1.5, -2.0]):
        ia, ib = auto.solve_at(x, [0.0]), forced.solve_at(x, [0.0])
        assert ia.status is ib.status
        np.testing.assert_allclose(ia.u, ib.u, atol=1e-6, rtol=0)


def test_regression_a_long_degenerate_sequence_ends_at_the_exact_minimiser() -> None:
    """Found by the property test: 47 rows active of 49 variables (duplicated and equality
    rows, growth 38) after 76 iterations; the running updates of λ had drifted, leaving the
    point 5e-5 away from the minimiser of the right working set. The end of the active set
    now solves that working set's equality QP again."""
    rng = np.random.default_rng(53)
    qp, _dq, solver, d = _generic_qp(rng, 4, 3, 16, degenerate=True)
    compared = 0
    for _ in range(3):
        x_hat = 4.0 * rng.uniform(-1.0, 1.0, 4)
        x_s, u_s, sp = rng.uniform(-0.5, 0.5, 4), rng.uniform(-0.3, 0.3, 3), rng.uniform(-0.5, 0.5, 1)
        solver.update(x_hat, x_s, u_s, sp, None)
        res = solver.solve()
        ref, _data = _dense_solution(qp, d["learned"], x_hat, x_s, u_s, sp)
        assert res.success == ref.success
        if res.success:
            assert res.x is not None and ref.x is not None
            np.testing.assert_allclose(res.x, ref.x, atol=1e-9, rtol=0)
            assert solver.violation() < 1e-10
            compared += 1
    assert compared == 1


@pytest.mark.parametrize(("n", "m"), [(16, 1), (16, 8), (20, 5)])
def test_the_dense_factor_equals_the_loop_factor(n: int, m: int) -> None:
    """Groups of DENSE_FACTOR_MIN_STATES states and more are factored with BLAS products
    (refactor_dense): the same recursion as factor's loops, to round-off; a factor that
    fails (Hzz not positive definite) marks the block and the solve reports it."""
    from lbmpc.mpc import _riccati_kernels as rk

    assert n >= rk.DENSE_FACTOR_MIN_STATES
    rng = np.random.default_rng(n + m)
    N = 12
    A = np.eye(n) + 0.1 * rng.standard_normal((n, n))
    B = rng.standard_normal((n, m))
    k = 0.1 * rng.standard_normal(n)
    Qw = np.diag(rng.uniform(0.5, 5.0, n))[None]
    Pw = 3.0 * Qw
    Rw = np.diag(rng.uniform(0.1, 2.0, m))[None]
    ABk = np.concatenate([A, B, k[:, None]], axis=1)
    S_idx, I_idx = np.arange(n)[None], np.arange(m)[None]

    def arrays() -> list[np.ndarray]:
        return [np.zeros((1, n, n)), np.zeros((1, n, m)), np.zeros((1, n)),
                np.full((1, n, n + m + 1), np.nan), np.zeros((1, N + 1, n, n)),
                np.zeros((1, N, m, m)), np.zeros((1, N, m, n)), np.zeros((1, N, m, n)),
                np.zeros((1, N + 1, n))]

    Al, Bl, kl, blocks, Sm, Hinv, Hzx, Kfb, Sk = arrays()
    rk.refactor_dense(ABk, S_idx, I_idx, Al, Bl, kl, blocks, Qw, Pw, Rw, Sm, Hinv, Hzx, Kfb,
                      Sk)
    ref = [np.zeros_like(a[0]) for a in (Sm, Hinv, Hzx, Kfb, Sk)]
    SA, SB, Hzz, Lz, col = (np.zeros((n, n)), np.zeros((n, m)), np.zeros((m, m)),
                            np.zeros((m, m)), np.zeros(m))
    assert rk.factor(A, B, k, Qw[0], Pw[0], Rw[0], n, *ref, SA, SB, Hzz, Lz, col)
    for got, want, name in zip((Sm[0], Hinv[0], Hzx[0], Kfb[0], Sk[0]), ref,
                               ("S", "Hzz⁻¹", "Hzx", "K", "Sk"), strict=True):
        scale = max(1.0, float(np.max(np.abs(want))))
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-11 * scale, err_msg=name)
    np.testing.assert_array_equal(blocks[0], ABk)  # the block it is the factor of
    # Unchanged block: nothing is refactored (the factor's arrays are left as they are).
    Sm[...] = -1.0
    rk.refactor_dense(ABk, S_idx, I_idx, Al, Bl, kl, blocks, Qw, Pw, Rw, Sm, Hinv, Hzx, Kfb,
                      Sk)
    assert np.all(Sm == -1.0)
    # An indefinite R: Hzz is not positive definite at some stage, the block is marked.
    bad = arrays()
    rk.refactor_dense(ABk, S_idx, I_idx, *bad[:4], Qw, Pw, -1e6 * Rw, *bad[4:])
    assert np.isnan(bad[3][0, 0, 0])


def test_a_large_group_on_the_dense_factor_equals_the_dense_qp() -> None:
    """A 16-state system (the dense factor's path) solved over consecutive steps with
    its model moving: the minimiser of the densely formed QP (DAQP), as on the loops."""
    rng = np.random.default_rng(7)
    n, m, N = 16, 4, 10
    qp, _dq, solver, d = _generic_qp(rng, n, m, N)
    assert solver._dense_factor  # private: the path this test is about
    learned = d["learned"]
    solved = 0
    for step in range(8):
        learned = learned.copy()
        learned[:, n : n + m] += 0.01 * rng.standard_normal((n, m))  # the model moves
        solver.set_learned(learned)
        x_hat = 0.05 * rng.uniform(-1.0, 1.0, n)
        x_s, u_s, sp = rng.uniform(-0.1, 0.1, n), rng.uniform(-0.1, 0.1, m), np.zeros(1)
        solver.update(x_hat, x_s, u_s, sp, None)
        res = solver.solve()
        ref, (W, v, *_rows) = _dense_solution(qp, learned, x_hat, x_s, u_s, sp)
        assert res.success == ref.success, (step, res.status, ref.status)
        if not res.success:
            continue
        solved += 1
        assert res.x is not None and ref.x is not None
        assert res.objective == pytest.approx(0.5 * ref.x @ W @ ref.x + v @ ref.x,
                                              rel=1e-8, abs=1e-8)
        np.testing.assert_allclose(res.x, ref.x, atol=1e-6 * max(1.0, np.abs(ref.x).max()))
    assert solved >= 4, solved

"""The LBMPC controller of eq. (12)–(16), condensed (paper IV-C, VI)."""

from __future__ import annotations

import numpy as np
import pytest

from lbmpc import quadrotor as quad
from lbmpc.learning.dual_ekf import DualEKF
from lbmpc.model import LinearAffineModel, steady_state_parametrization
from lbmpc.mpc.controller import LBMPCController, StepStatus
from lbmpc.mpc.lqr import Controller
from lbmpc.mpc.problem import lbmpc_parameters
from lbmpc.mpc.target import learned_steady_state
from lbmpc.quadrotor.controllers import make_quadrotor_controller
from lbmpc.quadrotor.learning import quadrotor_oracle
from lbmpc.sets import Box, Polytope
from lbmpc.simulation.plants import LinearAffinePlant
from lbmpc.solvers import QPResult, QPStatus, available_solvers

SP = np.array([0.0, 0.0, 1.0])


def hover(x1: float = 0.0, x2: float = 0.0, height: float = 1.0) -> np.ndarray:
    x = np.zeros(10)
    x[0], x[4], x[8] = x1, x2, height
    return x


def _fresh(kind: str = "lbmpc", **kw: object) -> LBMPCController:
    """The paper's formulation (the facts' X and U) unless ``preset`` says otherwise: the
    QP checks below compare with references written on those sets."""
    kw.setdefault("preset", "paper")
    return make_quadrotor_controller(kind, **kw)  # type: ignore[arg-type]


def _random_case(rng: np.random.Generator, oracle) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A state near hover, β in its box, a set point up to ~1 m away (some ω / U active)."""
    x = hover(rng.uniform(-1.5, 1.5), rng.uniform(-1.5, 1.5), rng.uniform(0.5, 2.0))
    x[[1, 5, 9]] += rng.uniform(-0.5, 0.5, 3)
    x[[2, 6]] += rng.uniform(-0.1, 0.1, 2)
    beta = rng.uniform(oracle.beta_min, oracle.beta_max)
    sp = np.array([x[0], x[4], x[8]]) + rng.uniform(-1.0, 1.0, 3)
    sp = np.clip(sp, [-1.8, -2.8, 0.3], [1.8, 2.8, 2.8])
    return x, beta, sp


# --------------------------------------------------------------------------- reference


def _cvxpy_reference(ctrl: LBMPCController, x_hat, beta, sp):
    """eq. (12)–(15) with ALL of x̄, x̃, ǔ, c, θ as variables, written independently."""
    import cvxpy as cp  # a dev dependency: the reference must run, never be skipped
    p = ctrl.params
    md, st = p.model, p.steady
    n, m, N, nt = 10, 3, p.horizon, st.n_theta
    F, H, z = quadrotor_oracle().matrices(beta)
    # Target: learned eq. (6) with positions pinned (module docstring of lbmpc.mpc.target).
    M = np.zeros((n + nt, n + m))
    M[:n, :n] = md.A + F - np.eye(n)
    M[:n, n:] = md.B + H
    M[n + np.arange(3), [0, 4, 8]] = 1.0
    sol = np.linalg.solve(M, np.concatenate([-(md.k + z), sp]))
    x_s, u_s = sol[:n], sol[n:]
    xb = cp.Variable((N + 1, n))
    xt = cp.Variable((N + 1, n))
    ub = cp.Variable((N, m))
    c = cp.Variable((N, m))
    th = cp.Variable(nt)
    cons = [xb[0] == x_hat, xt[0] == x_hat]
    lo_d, hi_d = quad.X_LOWER + quad.D_BOUND, quad.X_UPPER - quad.D_BOUND
    for i in range(N):
        cons += [
            ub[i] == p.K @ xb[i] + c[i],
            xb[i + 1] == md.A @ xb[i] + md.B @ ub[i] + md.k,
            xt[i + 1] == (md.A + F) @ xt[i] + (md.B + H) @ ub[i] + md.k + z,
            xb[i + 1] >= quad.X_LOWER, xb[i + 1] <= quad.X_UPPER,
            ub[i] >= quad.U_LOWER, ub[i] <= quad.U_UPPER,
        ]
    cons += [xb[1] >= lo_d, xb[1] <= hi_d,
             p.terminal.F @ cp.hstack([xb[1], th]) <= p.terminal.h]
    Q, R, P = p.Q, p.R, p.P
    cost = cp.quad_form(xt[N] - x_s, P) + p.theta_weight * cp.sum_squares(th - sp)
    for j in range(N):
        cost += cp.quad_form(xt[j] - x_s, Q) + cp.quad_form(ub[j] - u_s, R)
    prob = cp.Problem(cp.Minimize(cost), cons)
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    assert prob.status == "optimal"
    return c.value, th.value, prob.value, x_s, u_s


def test_condensed_optimum_equals_uncondensed_cvxpy_reference() -> None:
    ctrl = _fresh("lbmpc")
    rng = np.random.default_rng(0)
    n_active = 0
    for _ in range(16):
        x, beta, sp = _random_case(rng, quadrotor_oracle())
        info = ctrl.solve_at(x, sp, beta)
        assert info.status is StepStatus.OPTIMAL, info.message
        c_ref, th_ref, obj_ref, x_s, u_s = _cvxpy_reference(ctrl, x, beta, sp)
        np.testing.assert_allclose(info.x_s, x_s, atol=1e-9)
        np.testing.assert_allclose(info.u_s, u_s, atol=1e-9)
        assert info.objective == pytest.approx(obj_ref, rel=1e-6, abs=1e-6)
        np.testing.assert_allclose(info.c, c_ref, atol=2e-4)
        np.testing.assert_allclose(info.theta, th_ref, atol=2e-3)
        res = ctrl.last_qp_result
        assert res is not None and res.dual_rows is not None
        n_active += int(np.count_nonzero(np.abs(res.dual_rows) > 1e-9) > 0)
    assert n_active >= 5  # the cases exercise active constraints, not only LQR


def _cvxpy_reference_safe(ctrl: LBMPCController, x_hat, beta, sp, d):
    """The safe preset's QP written independently: its X and U, the stopping rows on x̄_1
    and x̄_N, the plan on u + d with the applied command in U ∩ TiltLimit, and ω built
    from scratch for that moved input box (eq. 11, no row shifts)."""
    import cvxpy as cp

    from lbmpc.invariant import outer_approximation
    from lbmpc.sets import Box, Polytope

    p = ctrl.params
    md, st = p.model, p.steady
    n, m, N, nt = 10, 3, p.horizon, st.n_theta
    F, H, z = quadrotor_oracle().matrices(beta)
    M = np.zeros((n + nt, n + m))
    M[:n, :n] = md.A + F - np.eye(n)
    M[:n, n:] = md.B + H
    M[n + np.arange(3), [0, 4, 8]] = 1.0
    sol = np.linalg.solve(M, np.concatenate([-(md.k + z), sp]))
    x_s, u_s = sol[:n], sol[n:]
    X = quad.state_set(braking=True)
    xlo, xhi = X.bounding_box().lower, X.bounding_box().upper
    ulo, uhi = quad.U_LOWER.copy(), quad.U_UPPER.copy()
    ulo[2] = quad.SAFE_THRUST_MIN
    llo, lhi = quad.TiltLimit()(x_hat, d)
    lo_t, hi_t = np.maximum(ulo, llo), np.minimum(uhi, lhi)
    omega = outer_approximation(md, p.K_bar, X, Polytope.from_bounds(lo_t + d, hi_t + d),
                                Box.symmetric(quad.D_BOUND), st)
    S = quad.stopping_set()
    xb, xt = cp.Variable((N + 1, n)), cp.Variable((N + 1, n))
    ub, c, th = cp.Variable((N, m)), cp.Variable((N, m)), cp.Variable(nt)
    cons = [xb[0] == x_hat, xt[0] == x_hat]
    for i in range(N):
        cons += [
            ub[i] == p.K @ xb[i] + c[i],
            xb[i + 1] == md.A @ xb[i] + md.B @ ub[i] + md.k,
            xt[i + 1] == (md.A + F) @ xt[i] + (md.B + H) @ ub[i] + md.k + z,
            xb[i + 1] >= xlo, xb[i + 1] <= xhi,
            ub[i] >= lo_t + d, ub[i] <= hi_t + d,
        ]
    cons += [xb[1] >= xlo + quad.D_BOUND, xb[1] <= xhi - quad.D_BOUND,
             S.F @ xb[1] <= S.h, S.F @ xb[N] <= S.h,
             omega.F @ cp.hstack([xb[1], th]) <= omega.h]
    cost = cp.quad_form(xt[N] - x_s, p.P) + p.theta_weight * cp.sum_squares(th - sp)
    for j in range(N):
        cost += cp.quad_form(xt[j] - x_s, p.Q) + cp.quad_form(ub[j] - u_s, p.R)
    prob = cp.Problem(cp.Minimize(cost), cons)
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-10, tol_gap_rel=1e-10, tol_feas=1e-10)
    assert prob.status == "optimal"
    u_cmd = np.clip(ub.value[0] - d, lo_t, hi_t)
    return c.value, th.value, prob.value, u_cmd


def test_safe_preset_optimum_equals_an_independent_reference() -> None:
    """The moving input box (thrust disturbance d, tilt limit), the viability rows and the
    safe sets give the optimum of the same problem written from scratch in cvxpy."""
    ctrl = make_quadrotor_controller("lbmpc")
    rng = np.random.default_rng(12)
    n_active = 0
    for _ in range(12):
        x, beta, sp = _random_case(rng, quadrotor_oracle())
        x[[1, 5, 9]] *= 0.3
        d = np.array([0.0, 0.0, rng.uniform(-2.5, 2.5)])
        info = ctrl.solve_at(x, sp, beta, d)
        assert info.status is StepStatus.OPTIMAL, info.message
        c_ref, _th_ref, obj_ref, u_ref = _cvxpy_reference_safe(ctrl, x, beta, sp, d)
        assert info.objective == pytest.approx(obj_ref, rel=1e-6, abs=1e-6)
        np.testing.assert_allclose(info.c, c_ref, atol=2e-4)
        np.testing.assert_allclose(info.u, u_ref, atol=2e-4)
        np.testing.assert_allclose(info.disturbance, d)
        res = ctrl.last_qp_result
        assert res is not None and res.dual_rows is not None
        n_active += int(np.count_nonzero(np.abs(res.dual_rows) > 1e-9) > 0)
    assert n_active >= 4


def _kkt_residuals(ctrl: LBMPCController, info) -> tuple[float, float, float]:
    qp = ctrl.qp
    res = ctrl.last_qp_result
    mu, y = np.asarray(res.x), np.asarray(res.dual_rows)
    v1 = qp.lsq_target(info.x_hat, info.x_s, info.u_s, info.setpoint)
    v = -2.0 * qp.W1.T @ v1
    bL, bU = qp.bounds(info.x_hat)
    r = qp.U @ mu
    stat = np.linalg.norm(qp.hessian @ mu + v + qp.U.T @ y) / max(1.0, np.linalg.norm(v))
    primal = max(0.0, float(np.max(bL - r)), float(np.max(r - bU)))
    # y_i > 0 only at the upper bound, y_i < 0 only at the lower bound.
    up, lo = y > 0, y < 0
    comp = max(float(np.max(np.abs(y[up] * (bU[up] - r[up])), initial=0.0)),
               float(np.max(np.abs(y[lo] * (r[lo] - bL[lo])), initial=0.0)))
    return stat, primal, comp


def test_kkt_residuals_of_solved_qps_are_small() -> None:
    ctrl = _fresh("lbmpc")
    rng = np.random.default_rng(1)
    for _ in range(30):
        x, beta, sp = _random_case(rng, quadrotor_oracle())
        info = ctrl.solve_at(x, sp, beta)
        assert info.status is StepStatus.OPTIMAL
        stat, primal, comp = _kkt_residuals(ctrl, info)
        assert stat < 1e-8 and primal < 1e-8 and comp < 1e-7


# --------------------------------------------------------------------------- equivalences


def test_linear_mpc_with_inactive_constraints_is_lqr() -> None:
    """Oracle off and no active constraint: u = u_s + K(x̂ − x_s) (P from the DARE, eq. 16)."""
    ctrl = _fresh("linear")
    st, K = quad.steady_state(), quad.gains().K
    rng = np.random.default_rng(2)
    for _ in range(10):
        sp = np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(0.8, 2.0)])
        x = st.x_s(sp) + 0.02 * rng.standard_normal(10)
        info = ctrl.solve_at(x, sp, np.zeros(12))
        assert info.status is StepStatus.OPTIMAL
        np.testing.assert_array_equal(ctrl.last_qp_result.dual_rows, 0.0)  # nothing active
        np.testing.assert_allclose(info.u, st.u_s(sp) + K @ (x - st.x_s(sp)), atol=1e-8)
        np.testing.assert_allclose(info.theta, sp, atol=1e-10)
        np.testing.assert_array_equal(info.F, 0.0)
        np.testing.assert_array_equal(info.z, 0.0)


def test_theta_regulariser_does_not_change_c_while_omega_is_inactive() -> None:
    a = _fresh("lbmpc", theta_weight=1e-3)
    b = _fresh("lbmpc", theta_weight=10.0)
    rng = np.random.default_rng(3)
    for _ in range(5):
        x, beta, _ = _random_case(rng, quadrotor_oracle())
        sp = np.array([x[0], x[4], x[8]]) + 0.05
        ia, ib = a.solve_at(x, sp, beta), b.solve_at(x, sp, beta)
        np.testing.assert_allclose(ia.c, ib.c, atol=1e-8)
        np.testing.assert_allclose(ia.theta, sp, atol=1e-8)


def test_plan_is_consistent_and_satisfies_every_constraint() -> None:
    ctrl = _fresh("lbmpc")
    md, p = quad.nominal_model(), ctrl.params
    rng = np.random.default_rng(4)
    for _ in range(10):
        x, beta, sp = _random_case(rng, quadrotor_oracle())
        info = ctrl.solve_at(x, sp, beta)
        F, H, z = info.F, info.H, info.z
        np.testing.assert_allclose(info.x_bar[0], x)
        np.testing.assert_allclose(info.x_tilde[0], x)
        for j in range(p.horizon):
            u = info.u_plan[j]
            np.testing.assert_allclose(u, p.K @ info.x_bar[j] + info.c[j], atol=1e-9)
            np.testing.assert_allclose(info.x_bar[j + 1], md.A @ info.x_bar[j] + md.B @ u + md.k,
                                       atol=1e-9)
            np.testing.assert_allclose(
                info.x_tilde[j + 1],
                (md.A + F) @ info.x_tilde[j] + (md.B + H) @ u + md.k + z, atol=1e-9)
        tol = 1e-7
        assert np.all(info.x_bar[1:] >= quad.X_LOWER - tol)
        assert np.all(info.x_bar[1:] <= quad.X_UPPER + tol)
        assert np.all(info.u_plan >= quad.U_LOWER - tol)
        assert np.all(info.u_plan <= quad.U_UPPER + tol)
        assert np.all(np.abs(info.x_bar[1] - (quad.X_LOWER + quad.X_UPPER) / 2)
                      <= (quad.X_UPPER - quad.X_LOWER) / 2 - quad.D_BOUND + tol)
        assert p.terminal.contains(np.concatenate([info.x_bar[1], info.theta]), tol)
        np.testing.assert_allclose(info.u, info.u_plan[0])


def _objective_by_numpy(info, p) -> float:
    """(12) plus the θ regulariser at the info's plan, written out with numpy."""
    dx = info.x_tilde - info.x_s
    du = info.u_plan - info.u_s
    total = sum(dx[j] @ p.Q @ dx[j] + du[j] @ p.R @ du[j] for j in range(p.horizon))
    e = info.theta - info.setpoint
    return float(total + dx[-1] @ p.P @ dx[-1] + p.theta_weight * e @ e)


def test_the_plan_is_computed_when_read_and_equals_the_plan_read_at_once() -> None:
    """The plan's fields (c, ǔ, x̄, x̃, objective) are computed on first read from the
    step's μ and data: read many steps later, pickled, copied or deep-copied they are the
    same bits as read at the step, and the objective is the numpy formula's."""
    import copy
    import pickle

    from lbmpc.quadrotor.scenarios import hover_state
    from lbmpc.quadrotor.simulator import QuadrotorSimulator

    fields = ("c", "u_plan", "x_bar", "x_tilde", "objective")
    at_once, late = make_quadrotor_controller("lbmpc"), make_quadrotor_controller("lbmpc")
    sim = QuadrotorSimulator(seed=3)
    y = sim.reset(hover_state(-1.0, 0.0, 1.0), seed=3)
    at_once.reset(y)
    late.reset(y)
    read, kept = [], []
    for i in range(60):
        sp = [0.5 if i > 5 else -1.0, 0.0, 1.0]
        u = at_once.step(y, sp)
        np.testing.assert_array_equal(late.step(y, sp), u)
        read.append({f: copy.copy(getattr(at_once.last, f)) for f in fields})
        kept.append(late.last)
        y = sim.step(u)
    p = late.params
    for i, info in enumerate(kept):
        # Copies of a pending info (each way computes the plan or carries what it needs).
        how = (lambda a: a, lambda a: pickle.loads(pickle.dumps(a)), copy.deepcopy,
               copy.copy)[i % 4]
        twin = how(info)
        for f in fields:
            np.testing.assert_array_equal(getattr(twin, f), read[i][f], err_msg=f)
            np.testing.assert_array_equal(getattr(info, f), read[i][f], err_msg=f)
        assert info.objective == pytest.approx(_objective_by_numpy(info, p), rel=1e-12)
        np.testing.assert_array_equal(info.u, np.clip(info.u_plan[0] - info.disturbance,
                                                      info.u_lower, info.u_upper))
    assert all(info.status is StepStatus.OPTIMAL for info in kept)


def test_a_pending_plan_is_the_step_s_whatever_is_done_to_the_info_first() -> None:
    """Regressions (review): a plan field assigned before the plan was read was
    overwritten by the plan; pickling after such an assignment left the pending marker in
    the other fields; editing (or replacing) the info's arrays changed the plan computed
    later. The plan is the step's, and what is assigned is kept."""
    import pickle

    ctrl = make_quadrotor_controller("lbmpc")
    y0 = quad.nominal_model().C @ hover(0.2, -0.1, 1.0)
    ctrl.reset(y0)
    infos, plans = [], []
    for _ in range(4):
        ctrl.step(y0, [0.5, 0.0, 1.2])
        infos.append(ctrl.last)
    ref = make_quadrotor_controller("lbmpc")
    ref.reset(y0)
    for _ in range(4):
        ref.step(y0, [0.5, 0.0, 1.2])
        plans.append((ref.last.c.copy(), ref.last.x_bar.copy(), ref.last.objective))
    a, b, c_, d_ = infos
    a.objective = 5.0  # assigned before the plan is read: kept, the rest computed
    np.testing.assert_array_equal(a.c, plans[0][0])
    assert a.objective == 5.0
    b.c = None  # then pickled: every other field is a real value
    twin = pickle.loads(pickle.dumps(b))
    assert twin.c is None and twin.objective == plans[1][2]
    np.testing.assert_array_equal(twin.x_bar, plans[1][1])
    c_.x_hat[:] += 0.3  # edited in place: the plan still starts at the step's x̂
    c_.u = c_.u.tolist()  # replaced (e.g. for JSON): the plan still computes
    np.testing.assert_array_equal(c_.x_bar, plans[2][1])
    assert c_.objective == plans[2][2]
    assert d_.objective == plans[3][2]


def test_the_step_s_info_is_the_one_the_dataclass_constructor_builds() -> None:
    """The step builds its info from a dict of its fields (``_of_step``, not the
    constructor's 28 keyword arguments): the same instance state as the constructor
    gives from the same values (every field, the plan's slots, nothing else), with its
    repr, ``dataclasses.replace`` and ``asdict`` working; an optimal step's and a
    feedback fallback's."""
    import dataclasses

    from lbmpc.mpc.controller import LBMPCStepInfo

    ctrl = make_quadrotor_controller("lbmpc")
    y0 = quad.nominal_model().C @ hover(0.2, -0.1, 1.0)
    ctrl.reset(y0)
    ctrl.step(y0, [0.5, 0.0, 1.2])
    # Outside X with no recovery: x̄_1 ∈ X ⊖ D cannot hold, the feedback law.
    feedback = _fresh("lbmpc", recovery=False).solve_at(hover(2.5), SP, np.zeros(12))
    assert ctrl.last is not None and feedback.status is StepStatus.FALLBACK_FEEDBACK
    infos = [ctrl.last, feedback]
    names = [f.name for f in dataclasses.fields(LBMPCStepInfo)]
    for info in infos:
        values = {f: getattr(info, f) for f in names}
        built = LBMPCStepInfo(**values)
        assert set(built.__dict__) == set(info.__dict__) - {"_plan_of"}
        for f in names:
            a, b = getattr(built, f), getattr(info, f)
            if isinstance(a, np.ndarray):
                np.testing.assert_array_equal(a, b, err_msg=f)
            else:
                assert a == b or (a != a and b != b), f
        assert repr(built) == repr(info)
        twin = dataclasses.replace(info, message="edited")
        assert twin.message == "edited" and twin.status is info.status
        assert dataclasses.asdict(info).keys() == set(names)


def test_osqp_holds_the_rows_to_the_feasibility_tolerance_by_default() -> None:
    """Regression: at OSQP's former defaults (eps 1e-7) its points were off the rows of
    (15) by 1–2e-6 on 36 of the first 300 steps of the step manoeuvre (12 % of the steps
    fell back, some to the feedback law); at the defaults now none is."""
    from lbmpc.quadrotor.scenarios import hover_state
    from lbmpc.quadrotor.simulator import QuadrotorSimulator
    from lbmpc.simulation.closed_loop import step_manoeuvre

    ctrl = make_quadrotor_controller("lbmpc", solver="osqp", qp_path="full")
    sim = QuadrotorSimulator(seed=0)
    sched = step_manoeuvre(low=-1.0, high=1.0, height=1.0, hold=1.5, repeats=2, settle=0.5)
    y = sim.reset(hover_state(-1.0, 0.0, 1.0), seed=0)
    ctrl.reset(y)
    statuses = []
    for i in range(120):
        y = sim.step(ctrl.step(y, sched.at(i * sim.dt)))
        assert ctrl.last is not None
        statuses.append(ctrl.last.status)
        assert "violates" not in ctrl.last.message, (i, ctrl.last.message)
    assert all(s is StepStatus.OPTIMAL for s in statuses)


def test_the_full_path_recovers_with_daqp_whatever_the_backend(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Regression: the full path's recovery QP (state rows soft, penalty 1e4) went to the
    step's backend; with OSQP that took 3–4 s a recovery and often failed. It is DAQP's,
    as on the per-group paths."""
    import lbmpc.mpc.qp_paths as qp_paths

    used: list[str] = []
    real = qp_paths.solve_soft_qp

    def recording(*args: object, solver: str = "daqp", **kw: object) -> object:
        used.append(solver)
        return real(*args, solver=solver, **kw)  # type: ignore[arg-type]

    monkeypatch.setattr(qp_paths, "solve_soft_qp", recording)
    ctrl = make_quadrotor_controller("lbmpc", solver="osqp", qp_path="full")
    info = ctrl.solve_at(hover(2.5), SP, np.zeros(12))  # outside X: the QP is infeasible
    assert used == ["daqp"]
    assert info.status in (StepStatus.FALLBACK_RECOVERY, StepStatus.FALLBACK_FEEDBACK)


@pytest.mark.parametrize("qp_form", ["qp", "lsq"])
def test_all_solvers_and_both_forms_agree(qp_form: str) -> None:
    names = available_solvers()
    assert {"daqp", "quadprog", "osqp", "clarabel"} <= set(names)
    ctrls = {s: _fresh("lbmpc", solver=s, qp_form=qp_form) for s in names}
    ref = _fresh("lbmpc")
    rng = np.random.default_rng(5)
    for _ in range(4):
        x, beta, sp = _random_case(rng, quadrotor_oracle())
        base = ref.solve_at(x, sp, beta)
        for name, ctrl in ctrls.items():
            info = ctrl.solve_at(x, sp, beta)
            assert info.status is StepStatus.OPTIMAL, (name, info.message)
            tol = 1e-4 if name == "osqp" else 1e-6
            np.testing.assert_allclose(info.c, base.c, atol=tol, err_msg=name)
            assert info.objective == pytest.approx(base.objective, rel=1e-6, abs=1e-6)


def test_unknown_solver_lists_installed_ones() -> None:
    with pytest.raises(ValueError, match="installed: daqp"):
        make_quadrotor_controller("lbmpc", solver="lssol")


# --------------------------------------------------------------------------- the target


def test_target_with_learning_off_is_the_nominal_steady_state() -> None:
    md, st = quad.nominal_model(), quad.steady_state()
    sp = np.array([0.3, -0.2, 1.4])
    zero = (np.zeros((10, 10)), np.zeros((10, 3)), np.zeros(10))
    for kind in ("learned", "paper", "nominal"):
        x_s, u_s = learned_steady_state(md, st, *zero, sp, target=kind)
        np.testing.assert_allclose(x_s, st.x_s(sp), atol=1e-12)
        np.testing.assert_allclose(u_s, st.u_s(sp), atol=1e-12)


def test_learned_target_is_an_equilibrium_of_the_learned_model_at_the_set_point() -> None:
    md, st = quad.nominal_model(), quad.steady_state()
    oracle = quadrotor_oracle()
    beta = 0.7 * oracle.beta_max
    F, H, z = oracle.matrices(beta)
    sp = np.array([0.3, -0.2, 1.4])
    x_s, u_s = learned_steady_state(md, st, F, H, z, sp)
    np.testing.assert_allclose((md.A + F) @ x_s + (md.B + H) @ u_s + md.k + z, x_s, atol=1e-12)
    np.testing.assert_allclose(x_s[[0, 4, 8]], sp, atol=1e-12)
    # The literal IV-C formula keeps zero tilt, so it cannot cancel z on the ẋ rows.
    xp, up = learned_steady_state(md, st, F, H, z, sp, target="paper")
    assert np.linalg.norm((md.A + F) @ xp + (md.B + H) @ up + md.k + z - xp) > 1e-3


def _true_model(beta: np.ndarray) -> LinearAffineModel:
    md = quad.nominal_model()
    F, H, z = quadrotor_oracle().matrices(beta)
    return LinearAffineModel(md.A + F, md.B + H, md.C, md.k + z, md.dt)


@pytest.mark.parametrize("target", ["learned", "paper"])
def test_known_constant_beta_gives_zero_offset(target: str) -> None:
    """True system x⁺ = (A+F*)x + (B+H*)u + k + z*, β* known: no steady-state offset.

    The learned target reaches the set point exactly; the literal formula of IV-C
    (zero tilt at x_s) leaves an offset when z acts on the lateral velocity rows.
    """
    oracle = quadrotor_oracle()
    beta = 0.6 * oracle.beta_max
    plant = LinearAffinePlant(_true_model(beta))
    ctrl = _fresh("lbmpc", learning=False, target=target)
    sp = np.array([0.3, -0.2, 1.2])
    y = plant.reset(hover(0.0, 0.0, 1.0))
    ctrl.reset(y, beta0=beta)
    for _ in range(600):
        u = ctrl.step(y, sp)
        assert ctrl.last.status is StepStatus.OPTIMAL
        y = plant.step(u)
    err = np.abs(plant.state[[0, 4, 8]] - sp)
    if target == "learned":
        assert np.max(err) < 1e-6
    else:
        assert np.max(err) > 1e-3


# --------------------------------------------------------------------------- run time


def test_controller_protocol_reset_step_and_info() -> None:
    ctrl = _fresh("lbmpc")
    assert isinstance(ctrl, Controller)
    assert ctrl.last is None
    y0 = quad.nominal_model().C @ hover(-1.0)
    ctrl.reset(y0)
    np.testing.assert_allclose(ctrl.x_hat, hover(-1.0))
    np.testing.assert_array_equal(ctrl.beta, 0.0)
    u = ctrl.step(y0, [1.0, 0.0, 1.0])
    info = ctrl.last
    assert info.status is StepStatus.OPTIMAL and info.qp_status == "optimal"
    assert u.shape == (3,) and np.all(u >= quad.U_LOWER) and np.all(u <= quad.U_UPPER)
    assert info.c.shape == (15, 3) and info.theta.shape == (3,)
    assert info.x_bar.shape == (16, 10) and info.x_tilde.shape == (16, 10)
    assert info.u_plan.shape == (15, 3) and info.F.shape == (10, 10) and info.H.shape == (10, 3)
    assert info.iterations >= 0 and np.isfinite(info.objective)
    for t in (info.t_estimate, info.t_build, info.t_solve, info.t_total):
        assert 0.0 <= t <= info.t_total


def test_bad_arguments_raise_nan_measurement_is_rejected() -> None:
    ctrl = _fresh("lbmpc")
    y0 = quad.nominal_model().C @ hover()
    with pytest.raises(ValueError, match=r"y0 must have shape \(5,\)"):
        ctrl.reset(np.zeros(4))
    ctrl.reset(y0)
    with pytest.raises(ValueError, match=r"y must have shape \(5,\)"):
        ctrl.step(np.zeros(6), SP)
    with pytest.raises(ValueError, match=r"setpoint must have shape \(3,\)"):
        ctrl.step(y0, [0.0, 1.0])
    with pytest.raises(ValueError, match="setpoint must be finite"):
        ctrl.step(y0, [np.nan, 0.0, 1.0])
    y_bad = y0.copy()
    y_bad[0] = np.nan
    u = ctrl.step(y_bad, SP)  # documented policy: the estimator rejects it
    assert np.all(np.isfinite(u)) and np.all(np.isfinite(ctrl.x_hat))
    assert ctrl.estimator.last_rejected  # type: ignore[attr-defined]


def test_infeasible_qp_falls_back_to_feedback_without_raising() -> None:
    ctrl = _fresh("lbmpc", recovery=False)
    x = hover(2.5)  # outside X: x̄_1 ∈ X ⊖ D cannot hold (no input moves x̄_1[0])
    info = ctrl.solve_at(x, SP, np.zeros(12))
    assert info.status is StepStatus.FALLBACK_FEEDBACK and info.qp_status == "infeasible"
    st, Kb = quad.steady_state(), quad.gains().K_bar
    expect = np.clip(st.u_s(SP) + Kb @ (x - st.x_s(SP)), quad.U_LOWER, quad.U_UPPER)
    np.testing.assert_allclose(info.u, expect)
    assert np.all(np.isnan(info.c))


def test_failed_solver_falls_back_to_the_shifted_plan() -> None:
    ctrl = _fresh("lbmpc")
    x = hover(-1.0)
    sp = np.array([0.0, 0.0, 1.0])
    first = ctrl.solve_at(x, sp, np.zeros(12))
    assert first.status is StepStatus.OPTIMAL

    def fail() -> QPResult:
        return QPResult(QPStatus.MAX_ITER, None, float("nan"), 1000, 0.0, "daqp")

    ctrl.qp_solver.solve = fail  # type: ignore[method-assign]
    # From the predicted x̄_1 the shifted plan is the old plan one step on.
    second = ctrl.solve_at(first.x_bar[1], sp, np.zeros(12))
    assert second.status is StepStatus.FALLBACK_SHIFTED and second.qp_status == "max_iter"
    np.testing.assert_allclose(second.u, first.u_plan[1], atol=1e-9)
    np.testing.assert_allclose(second.theta, first.theta)

    def boom() -> QPResult:
        raise RuntimeError("backend crashed")

    ctrl.qp_solver.solve = boom  # type: ignore[method-assign]
    third = ctrl.solve_at(second.x_bar[1], sp, np.zeros(12))
    assert third.status is StepStatus.FALLBACK_SHIFTED and "backend crashed" in third.message
    # A state far from the plan: the shifted plan is rejected, feedback takes over.
    fourth = ctrl.solve_at(hover(1.99), sp, np.zeros(12))
    assert fourth.status is StepStatus.FALLBACK_FEEDBACK


def test_same_inputs_same_run() -> None:
    runs = []
    for _ in range(2):
        ctrl = _fresh("lbmpc")
        rng = np.random.default_rng(11)
        y = quad.nominal_model().C @ hover(-1.0)
        ctrl.reset(y)
        us = []
        for _ in range(60):
            u = ctrl.step(y + 0.002 * rng.standard_normal(5), [1.0, 0.0, 1.0])
            us.append(u)
        runs.append((np.array(us), ctrl.beta))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


# --------------------------------------------------------------------------- options


def test_tube_tightening_option() -> None:
    """The original tube tightening: with the facts' D, U ⊖ K R_i is empty (i ≥ 6), so the
    QP is infeasible and the controller falls back; with D/5 it is feasible and tighter."""
    full = _fresh("linear", tightening="tube", recovery=False)
    assert full.solve_at(hover(), SP, np.zeros(12)).status is StepStatus.FALLBACK_FEEDBACK
    ctrl = _fresh("linear", tightening="tube", disturbance_scale=0.2)
    info = ctrl.solve_at(hover(-1.0), SP, np.zeros(12))
    assert info.status is StepStatus.OPTIMAL
    assert "U-KR" in ctrl.qp.qp_labels and "X-R" in ctrl.qp.qp_labels


def test_exact_Omega_terminal_set_on_a_small_model() -> None:
    """terminal_set='Omega' on a double integrator, where Ω exists and is quick to compute."""
    dt = 0.1
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[dt**2 / 2], [dt]])
    model = LinearAffineModel(A, B, np.array([[1.0, 0.0]]), np.zeros(2), dt)
    steady = steady_state_parametrization(model, theta_outputs=(0,))
    X = Polytope.from_bounds([-5.0, -2.0], [5.0, 2.0])
    U = Polytope.from_bounds([-1.0], [1.0])
    D = Box.symmetric([0.001, 0.002])
    params = lbmpc_parameters(model, steady, Q=np.diag([1.0, 0.1]), R=np.eye(1), X=X, U=U,
                              D=D, horizon=10, R_terminal=10 * np.eye(1), terminal_set="Omega")
    assert params.terminal_name == "Omega"
    from lbmpc.learning.dual_ekf import DualEKF, EKFTuning
    from lbmpc.learning.observer import observer_gain
    from lbmpc.learning.oracle import AffineOracle, OracleEntry, OracleParameter

    oracle = AffineOracle(2, 1, (OracleParameter("b", (OracleEntry("H", 1, 0),), -0.01, 0.01),))
    ekf = DualEKF(model, oracle, observer_gain(A, model.C, [0.5, 0.6]),
                  EKFTuning(np.eye(1) * 1e-4, np.zeros((2, 1)), np.eye(1) * 1e-6,
                            np.eye(1) * 1e-8), learning=False)
    ctrl = LBMPCController(params, ekf, oracle)
    plant = LinearAffinePlant(model)
    y = plant.reset(np.array([-3.0, 0.0]))
    ctrl.reset(y)
    for _ in range(200):
        u = ctrl.step(y, [2.0])
        assert ctrl.last.status is StepStatus.OPTIMAL
        assert np.all(np.abs(u) <= 1.0 + 1e-9)
        y = plant.step(u)
    assert plant.state[0] == pytest.approx(2.0, abs=1e-3)


def test_omega_is_rejected_for_the_quadrotor_where_it_does_not_exist() -> None:
    with pytest.raises(ValueError, match="Ω of the quadrotor could not be computed"):
        make_quadrotor_controller("lbmpc", terminal_set="Omega")


# --------------------------------------------------------------------------- closed loop


@pytest.mark.parametrize("kind", ["lbmpc", "linear"])
def test_closed_loop_step_manoeuvre_on_the_simulator(kind: str) -> None:
    """Both controllers fly the step manoeuvre on the nonlinear simulator, inside X."""
    from lbmpc.quadrotor.simulator import QuadrotorSimulator
    from lbmpc.simulation.closed_loop import run_closed_loop, step_manoeuvre

    ctrl = _fresh(kind)
    schedule = step_manoeuvre(repeats=1, settle=2.0, hold=3.5)
    traj = run_closed_loop(QuadrotorSimulator(), ctrl, schedule, 9.0, x0=hover(-1.0), seed=0)
    assert traj.meta.get("plant_status") in (None, "ok")
    assert len(traj) == 360
    assert np.all(traj.x_true >= quad.X_LOWER) and np.all(traj.x_true <= quad.X_UPPER)
    assert np.all(traj.u >= quad.U_LOWER - 1e-12) and np.all(traj.u <= quad.U_UPPER + 1e-12)
    # It gets there: within 10 cm of +1 m at the end of the up step, back near −1 m at the end.
    t = traj.t
    up_end = np.searchsorted(t, 5.5 - 1e-9) - 1
    assert abs(traj.x_true[up_end, 0] - 1.0) < 0.1
    assert abs(traj.x_true[-1, 0] + 1.0) < 0.1
    # Height: the simulator's thrust differs from the nominal model; linear MPC has no
    # way to learn it and holds a steady offset (~9 cm), LBMPC learns β7 (~1.5 cm).
    assert abs(traj.x_true[-1, 8] - 1.0) < (0.03 if kind == "lbmpc" else 0.12)
    assert set(traj.info["status"]) == {"optimal"}


def test_horizon_option_and_quadrotor_make_controller() -> None:
    ctrl = quad.make_controller("lbmpc", horizon=8)
    assert isinstance(ctrl, LBMPCController)
    assert ctrl.qp.n_var == 8 * 3 + 3
    info = ctrl.solve_at(hover(-1.0), SP, np.zeros(12))
    assert info.status is StepStatus.OPTIMAL and info.c.shape == (8, 3)
    lin = quad.make_controller("linear")
    assert not lin.estimator.learning  # type: ignore[attr-defined]


def test_learning_switch_mid_run_freezes_and_releases_beta():
    ctrl = quad.make_controller("linear", preset="paper")  # β7 learns (not frozen)
    assert ctrl.learning is False
    y0 = quad.nominal_model().C @ np.r_[0, 0, 0, 0, 0, 0, 0, 0, 1.0, 0]
    ctrl.reset(y0)
    for _ in range(5):
        ctrl.step(y0 + 0.05, [0.0, 0.0, 1.0])
    np.testing.assert_array_equal(ctrl.beta, 0.0)
    ctrl.learning = True
    for _ in range(20):
        ctrl.step(y0 + 0.05, [0.0, 0.0, 1.0])
    assert np.any(ctrl.beta != 0.0)
    frozen = ctrl.beta
    ctrl.learning = False
    ctrl.step(y0, [0.0, 0.0, 1.0])
    np.testing.assert_array_equal(ctrl.beta, frozen)


def test_setpoint_outside_the_admissible_steady_states_is_projected():
    ctrl = quad.make_controller("lbmpc", preset="paper")
    inside = np.array([0.5, -1.0, 1.2])
    got = ctrl.admissible_setpoint(inside)
    np.testing.assert_array_equal(got, inside)
    assert got is not inside  # a new array, also when nothing is projected
    # X ⊖ D ⊖ D: |x1| ≤ 2 − 0.02, height ≥ 0.13 + 0.02.
    for _ in range(2):  # the second call hits the cache
        proj = ctrl.admissible_setpoint([5.0, 0.0, 1.0])
        np.testing.assert_allclose(proj, [1.98, 0, 1], atol=1e-9)
        proj[2] = -3.0  # the caller's copy: the cached projection is not changed
    np.testing.assert_allclose(ctrl.admissible_setpoint(np.array([0.0, -9.0, 0.0])),
                               [0, -2.98, 0.15], atol=1e-9)
    with pytest.raises(ValueError, match="setpoint"):
        ctrl.admissible_setpoint([0.0, 0.0, 1.0, 99.0])
    # The safe preset: the stopping rows at rest, tightened once by D (x̄_1 ∈ S), bound
    # the set points too: x1 ≤ 2 − (0.01 λ + 0.1)/λ with λ = a/v_max; the floor and the
    # ceiling rows the same way.
    safe = quad.make_controller("lbmpc")

    def room(stop: tuple[float, float]) -> float:
        lam = stop[0] / stop[1]
        return (0.01 * lam + 0.1) / lam

    np.testing.assert_allclose(
        safe.admissible_setpoint([5.0, 0.0, 5.0]),
        [2 - room(quad.LATERAL_STOPPING), 0.0, 3 - room(quad.CEILING_STOPPING)], atol=1e-9)
    np.testing.assert_allclose(safe.admissible_setpoint([0.0, -5.0, 0.0])[[1, 2]],
                               [-3 + room(quad.LATERAL_STOPPING),
                                0.13 + room(quad.FLOOR_STOPPING)], atol=1e-9)


@pytest.mark.parametrize("kind", ["lbmpc", "linear"])
def test_unreachable_setpoint_keeps_the_true_state_inside_X(kind):
    from lbmpc.quadrotor.simulator import QuadrotorSimulator

    ctrl = quad.make_controller(kind, preset="paper")
    sim = QuadrotorSimulator(seed=0)
    y = sim.reset()
    ctrl.reset(y)
    worst = 0.0
    for _ in range(300):
        y = sim.step(ctrl.step(y, [5.0, 0.0, 1.0]))
        x = sim.state
        worst = max(worst, float(np.max(np.maximum(x - quad.X_UPPER, quad.X_LOWER - x))))
    assert worst <= 0.0 and not sim.done
    assert "tracking its projection [1.98, 0.0, 1.0]" in ctrl.last.message
    assert abs(sim.state[0] - 1.98) < 0.03


class _LazyEstimator:
    """A valid Estimator whose state exists only after reset(); its x̂ has a settable shape."""

    def __init__(self, inner: object, n_extra: int = 0) -> None:
        self.inner, self.n_extra, self.ready = inner, n_extra, False

    @property
    def x_hat(self) -> np.ndarray:
        if not self.ready:
            raise RuntimeError("call reset() first")
        return np.r_[self.inner.x_hat, np.zeros(self.n_extra)]  # type: ignore[attr-defined]

    @property
    def beta(self) -> np.ndarray:
        if not self.ready:
            raise RuntimeError("call reset() first")
        return self.inner.beta  # type: ignore[attr-defined]

    def reset(self, x_hat0: np.ndarray, beta0: np.ndarray | None = None) -> None:
        self.inner.reset(x_hat0, beta0)  # type: ignore[attr-defined]
        self.ready = True

    def update(self, y: np.ndarray, u: np.ndarray) -> object:
        return self.inner.update(y, u)  # type: ignore[attr-defined]


def test_constructor_does_not_touch_the_estimator_and_a_bad_estimate_falls_back():
    base = quad.make_controller("lbmpc")
    lazy = _LazyEstimator(base.estimator)
    ctrl = LBMPCController(base.params, lazy, base.oracle)  # must not read x̂ or β
    y0 = quad.nominal_model().C @ np.r_[0, 0, 0, 0, 0, 0, 0, 0, 1.0, 0]
    ctrl.reset(y0)
    assert ctrl.step(y0, [0.0, 0.0, 1.0]) is not None
    assert ctrl.last.status is StepStatus.OPTIMAL
    # An estimate of the wrong length is a bad estimate: fallback, never out-of-bounds work.
    lazy.n_extra = 1
    u = ctrl.step(y0, [0.0, 0.0, 1.0])
    assert ctrl.last.status is not StepStatus.OPTIMAL
    assert np.all(np.isfinite(u)) and np.all(np.isnan(ctrl.last.x_hat))
    # An estimator whose x̂ and β cannot be read at run time: a fallback, not an exception.
    lazy.n_extra, lazy.ready = 0, False
    u = ctrl.step(y0, [0.0, 0.0, 1.0])
    assert ctrl.last.status is not StepStatus.OPTIMAL and np.all(np.isfinite(u))
    assert "x̂ could not be read (RuntimeError" in ctrl.last.message
    lazy.ready = True
    ctrl.step(y0, [0.0, 0.0, 1.0])
    assert ctrl.last.status is StepStatus.OPTIMAL


class _BadBetaEKF(DualEKF):
    """A DualEKF (so the controller trusts its β and uses the kernels) that returns a bad
    β on demand."""

    bad: str | None = None

    @property
    def beta(self) -> np.ndarray:
        if self.bad == "raise":
            raise RuntimeError("no beta")
        b = super().beta
        return {None: b, "long": np.r_[b, np.zeros(100_000)], "short": b[:3],
                "nan": np.full_like(b, np.nan)}[self.bad]


@pytest.mark.parametrize("bad", ["long", "short", "nan", "raise"])
def test_a_bad_beta_keeps_the_last_one_used(bad: str) -> None:
    base = quad.make_controller("lbmpc", preset="paper")
    from lbmpc.quadrotor.learning import quadrotor_ekf_tuning

    o = base.estimator.oracle
    est = _BadBetaEKF(quad.nominal_model(), o, quad.observer_gain_quadrotor(),
                      quadrotor_ekf_tuning(o))
    ctrl = LBMPCController(base.params, est, base.oracle)
    assert ctrl.compiled_oracle
    y0 = quad.nominal_model().C @ np.r_[0, 0, 0, 0, 0, 0, 0, 0, 1.0, 0]
    ctrl.reset(y0)
    for _ in range(3):
        ctrl.step(y0, [0.0, 0.0, 1.0])
    used = ctrl.last.beta.copy()
    est.bad = bad
    u = ctrl.step(y0, [0.0, 0.0, 1.0])
    assert ctrl.last.status is StepStatus.OPTIMAL and np.all(np.isfinite(u))
    np.testing.assert_array_equal(ctrl.last.beta, used)
    assert "the last β used is kept" in ctrl.last.message


def test_learned_steady_state_checks_its_arguments():
    md, st = quad.nominal_model(), quad.steady_state()
    zero = (np.zeros((10, 10)), np.zeros((10, 3)), np.zeros(10))
    with pytest.raises(ValueError, match="theta_sp"):
        learned_steady_state(md, st, *zero, [0.0, 1.0])
    with pytest.raises(ValueError, match="H"):
        learned_steady_state(md, st, zero[0], np.zeros((10, 2)), zero[2], [0.0, 0.0, 1.0])
    F = np.zeros((10, 10))
    F[1, 1] = 0.01
    F.setflags(write=False)  # read-only and list inputs work (converted)
    x_s, _ = learned_steady_state(md, st, F, zero[1], zero[2], [0.5, 0.0, 1.0])
    np.testing.assert_allclose(x_s[[0, 4, 8]], [0.5, 0.0, 1.0], atol=1e-12)


def test_a_qp_path_that_fails_at_a_steady_state_is_refused_when_built(monkeypatch) -> None:
    """A QP path that raises at the warm-up's steady state (e.g. a kernel that does not
    compile) would raise at every step and fall back forever: the constructor says so."""
    from lbmpc.mpc.riccati import RiccatiQP

    def broken(self):
        raise TypeError("no such kernel")

    monkeypatch.setattr(RiccatiQP, "solve", broken)
    from lbmpc import QPPathError

    with pytest.raises(QPPathError, match=r"'riccati' fails at a steady state.*no such kernel"):
        make_quadrotor_controller("lbmpc")


def test_a_qp_path_that_cannot_solve_a_steady_state_warns_when_built() -> None:
    """An iteration limit that stops the solver at the warm-up's steady state: the
    constructor warns (the steps would fall back often), once."""
    from lbmpc.mpc.controller import LBMPCWarning

    with pytest.warns(LBMPCWarning, match="did not solve the QP at a steady state"):
        make_quadrotor_controller("lbmpc", qp_path="per_group",
                                  solver_settings={"iter_limit": 0})

"""The compiled kernels of the step (lbmpc.mpc._kernels) against the numpy reference code."""

from __future__ import annotations

import subprocess
import sys
import textwrap

import numpy as np
import pytest
from scipy.linalg import block_diag

from lbmpc.model import dlqr_paper
from lbmpc.mpc import _kernels as K
from lbmpc.mpc.condensing import CondensedLBMPC, ConstraintBuilder, nominal_prediction
from lbmpc.mpc.decoupled import DecoupledQP
from lbmpc.quadrotor.learning import quadrotor_oracle


def _two_group_qp(N: int, seed: int = 0, crossed: bool = False):
    """Two independent groups: 3 states / 2 inputs and 2 states / 2 inputs (padded).

    ``crossed``: the lower bound of group 0's first QP row (state 1 at x̄_1) above its
    upper bound."""
    rng = np.random.default_rng(seed)
    blocks = []
    for n_a in (3, 2):
        A = np.eye(n_a) + 0.1 * rng.standard_normal((n_a, n_a))
        B = 0.1 * rng.standard_normal((n_a, 2))
        B[0] = 0.0  # an unactuated state: its x̄_1 rows are fixed (μ cannot move them)
        Q = np.diag(rng.uniform(0.5, 2.0, n_a))
        R = np.diag(rng.uniform(0.5, 2.0, 2))
        Kg, Pg = dlqr_paper(A, B, Q, R)
        blocks.append((A, B, Q, R, Kg, Pg))
    A, B, Q, R, Kf, P = (block_diag(*[b[i] for b in blocks]) for i in range(6))
    k = 0.01 * rng.standard_normal(5)
    nom = nominal_prediction(A, B, k, Kf, N)
    cb = ConstraintBuilder(5, 4, 2, N)
    for i in range(1, N + 1):
        lo = -np.full(5, 3.0)
        if crossed and i == 1:
            lo[1] = 3.0 + 1.0
        cb.state(i, np.eye(5), lo, np.full(5, 3.0), "X")
    for j in range(N):
        cb.input(j, np.eye(4), -np.ones(4), np.ones(4), "U")
    qp = CondensedLBMPC(nom, Q, R, P, 2, 1e-3, cb.build())
    groups = [(np.array([0, 1, 2]), np.array([0, 1]), np.array([0])),
              (np.array([3, 4]), np.array([2, 3]), np.array([1]))]
    dq = DecoupledQP(qp, A, B, k, Kf, Q, R, P, groups)
    return qp, dq, (A, B, k, Kf, Q, R, P), rng


def _learned(A: np.ndarray, B: np.ndarray, k: np.ndarray, rng: np.random.Generator):
    """A learned model with the block pattern of the groups (cross-group entries zero)."""
    mask_A = block_diag(np.ones((3, 3)), np.ones((2, 2)))
    mask_B = block_diag(np.ones((3, 2)), np.ones((2, 2)))
    A_l = A + 0.02 * rng.standard_normal(A.shape) * mask_A
    B_l = B + 0.02 * rng.standard_normal(B.shape) * mask_B
    return A_l, B_l, k + 0.01 * rng.standard_normal(k.shape)


@pytest.mark.parametrize("N", [1, 2, 7])
def test_per_group_hessian_cost_and_bounds_equal_the_full_qp(N: int) -> None:
    qp, dq, (A, B, k, *_), rng = _two_group_qp(N)
    for _ in range(3):
        A_l, B_l, k_l = _learned(A, B, k, rng)
        qp.set_learned_model(A_l, B_l, k_l)
        dq.set_learned_model(A_l, B_l, k_l)
        for a in range(dq.G):
            idx = dq.mu_index[a]
            np.testing.assert_allclose(dq.hessians[a], qp.hessian[np.ix_(idx, idx)],
                                       rtol=1e-11, atol=1e-11)
        x_hat, x_s = rng.standard_normal(5), rng.standard_normal(5)
        u_s, sp = rng.standard_normal(4), rng.standard_normal(2)
        v_full = -2.0 * qp.W1.T @ qp.lsq_target(x_hat, x_s, u_s, sp)
        v = np.zeros((dq.G, dq.n_var_a))
        lo, hi = np.zeros((dq.G, dq.r_max)), np.zeros((dq.G, dq.r_max))
        flags = dq.stage(x_hat, x_s, u_s, sp, v, lo, hi, 1e-9)
        assert not flags & K.STAGE_CROSSED
        assert bool(flags & K.STAGE_FIXED_VIOLATED) == (not qp.fixed_rows_ok(x_hat, 1e-9))
        bL, bU = qp.bounds(x_hat)
        for a, rows in enumerate(dq.rows):
            np.testing.assert_allclose(v[a], v_full[dq.mu_index[a]], rtol=1e-11, atol=1e-11)
            np.testing.assert_allclose(lo[a, : rows.size], bL[rows], rtol=0, atol=1e-14)
            np.testing.assert_allclose(hi[a, : rows.size], bU[rows], rtol=0, atol=1e-14)


def test_stage_flags_crossed_bounds_and_violated_fixed_rows() -> None:
    qp, dq, *_ = _two_group_qp(3, crossed=True)  # a crossed pair: group 0's first row
    v = np.zeros((dq.G, dq.n_var_a))
    lo, hi = np.zeros((dq.G, dq.r_max)), np.zeros((dq.G, dq.r_max))
    x = np.zeros(5)
    flags = dq.stage(x, x, np.zeros(4), np.zeros(2), v, lo, hi, 1e-9)
    assert flags & K.STAGE_CROSSED and lo[0, 0] == hi[0, 0]
    # x̄_1 = A x̂ + B K x̂ + ... beyond X for a huge x̂: the rows μ cannot move are violated.
    far = np.full(5, 50.0)
    assert qp.fixed_rows.size > 0
    assert dq.stage(far, x, np.zeros(4), np.zeros(2), v, lo, hi, 1e-9) & K.STAGE_FIXED_VIOLATED
    assert not qp.fixed_rows_ok(far, 1e-9)


@pytest.mark.parametrize("N", [1, 5])
def test_plan_and_objective_equal_the_condensed_maps_and_cost(N: int) -> None:
    qp, _dq, (A, B, k, Kf, Q, R, P), rng = _two_group_qp(N, seed=3)
    A_l, B_l, k_l = _learned(A, B, k, rng)
    qp.set_learned_model(A_l, B_l, k_l)
    ABk = np.ascontiguousarray(np.concatenate([A_l, B_l, k_l[:, None]], axis=1))
    mu, x_hat = rng.standard_normal(qp.n_var), rng.standard_normal(5)
    x_s, u_s, sp = rng.standard_normal(5), rng.standard_normal(4), rng.standard_normal(2)
    lo, hi = -0.5 * np.ones(4), 0.5 * np.ones(4)
    c, th = np.empty((N, 4)), np.empty(2)
    xb, up, xt, u = np.empty((N + 1, 5)), np.empty((N, 4)), np.empty((N + 1, 5)), np.empty(4)
    d = 0.1 * rng.standard_normal(4)  # an input disturbance: the command is ǔ_0 − d
    J = K.plan_and_objective(mu, x_hat, A, B, k, Kf, ABk, x_s, u_s, sp, Q, R, P, 1e-3, lo, hi,
                             d, c, th, xb, up, xt, u)
    c_r, th_r, up_r, xb_r, xt_r = qp.plan(mu, x_hat)
    for got, ref in ((c, c_r), (th, th_r), (up, up_r), (xb, xb_r), (xt, xt_r)):
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(u, np.clip(up_r[0] - d, lo, hi), rtol=0, atol=1e-12)
    assert pytest.approx(qp.cost(mu, x_hat, x_s, u_s, sp), rel=1e-12) == J
    nan = np.full(5, np.nan)
    assert np.isnan(K.plan_and_objective(mu, x_hat, A, B, k, Kf, ABk, nan, u_s, sp, Q, R, P,
                                         1e-3, lo, hi, d, c, th, xb, up, xt, u))


def test_learned_target_solves_the_square_system_and_reports_singular() -> None:
    rng = np.random.default_rng(4)
    n, m, nt = 4, 2, 2
    ABk = np.ascontiguousarray(np.concatenate(
        [np.eye(n) + 0.2 * rng.standard_normal((n, n)), rng.standard_normal((n, m)),
         rng.standard_normal((n, 1))], axis=1))
    S, s0, sp = rng.standard_normal((nt, n)), rng.standard_normal(nt), rng.standard_normal(nt)
    x_s, u_s = np.empty(n), np.empty(m)
    work = np.full(K.target_work_length(n, nt), np.nan)  # its content never matters
    assert K.learned_target(ABk, S, s0, sp, x_s, u_s, work)
    M = np.block([[ABk[:, :n] - np.eye(n), ABk[:, n : n + m]], [S, np.zeros((nt, m))]])
    ref = np.linalg.solve(M, np.r_[-ABk[:, -1], sp + s0])
    np.testing.assert_allclose(np.r_[x_s, u_s], ref, rtol=1e-12, atol=1e-12)
    again = (np.empty(n), np.empty(m))
    assert K.learned_target(ABk, S, s0, sp, *again, np.full_like(work, 1e300))
    assert np.r_[again].tobytes() == np.r_[x_s, u_s].tobytes()
    singular = ABk.copy()
    singular[:, n:-1] = 0.0  # no input acts: [A − I, 0; S, 0] has zero columns
    x_s[:] = 7.0
    assert not K.learned_target(singular, S, s0, sp, x_s, u_s, work)
    assert np.all(x_s == 7.0)  # outputs untouched
    assert not K.learned_target(ABk[:, 1:].copy(), S[:, 1:].copy(), s0, sp, x_s[1:].copy(),
                                u_s, work)  # not square
    assert not K.learned_target(ABk, S, s0, sp, x_s, u_s, work[:-1])  # too short
    assert np.all(x_s == 7.0)


def test_learned_block_equals_the_oracle_and_detects_no_change() -> None:
    o = quadrotor_oracle()
    rng = np.random.default_rng(5)
    beta = rng.uniform(o.beta_min, o.beta_max)
    ABk0 = rng.standard_normal((10, 14))
    used, block, ABk = np.full(12, np.nan), np.empty((10, 14)), np.empty((10, 14))
    assert K.learned_block(beta, used, ABk0, *o.coordinates, block, ABk) == 2
    F, H, z = o.matrices(beta)
    np.testing.assert_allclose(block, np.concatenate([F, H, z[:, None]], axis=1), atol=1e-15)
    np.testing.assert_allclose(ABk, ABk0 + block, atol=0)
    np.testing.assert_array_equal(used, beta)
    block[:] = -1.0
    assert K.learned_block(beta, used, ABk0, *o.coordinates, block, ABk) == 0
    assert np.all(block == -1.0)  # unchanged β: nothing written
    assert K.learned_block(np.zeros(12), used, ABk0, *o.coordinates, block, ABk) == 1
    np.testing.assert_array_equal(ABk, ABk0)


def test_command_and_snapshot_equal_first_command_and_concatenate() -> None:
    """The step's command and plan snapshot in one call: the bits of first_command and of
    np.concatenate; a snapshot of the wrong length is refused and left untouched."""
    rng = np.random.default_rng(4)
    n, m, nt, N = 5, 2, 1, 4
    parts = [rng.standard_normal(k) for k in (N * m + nt, n, n, m, nt, m, m, m)]
    mu, x_hat, x_s, u_s, sp, d, lo, hi = parts
    lo, hi = -np.abs(lo), np.abs(hi)
    Kf = rng.standard_normal((m, n))
    u_ref, u = np.empty(m), np.empty(m)
    K.first_command(mu, x_hat, Kf, lo, hi, d, u_ref)
    snap = np.empty(sum(p.size for p in parts))
    assert K.command_and_snapshot(mu, x_hat, x_s, u_s, sp, d, lo, hi, Kf, u, snap)
    assert u.tobytes() == u_ref.tobytes()
    assert snap.tobytes() == np.concatenate((mu, x_hat, x_s, u_s, sp, d, lo, hi)).tobytes()
    short = np.full(snap.size - 1, 7.0)
    assert not K.command_and_snapshot(mu, x_hat, x_s, u_s, sp, d, lo, hi, Kf, u, short)
    assert np.all(short == 7.0)


def test_rows_hold() -> None:
    F, h = np.array([[1.0, 0.0], [0.0, -1.0]]), np.array([1.0, 2.0])
    assert K.rows_hold(F, h, np.array([1.0, -2.0]), 0.0)
    assert not K.rows_hold(F, h, np.array([1.0 + 1e-6, 0.0]), 1e-9)
    assert not K.rows_hold(F, h, np.array([np.nan, 0.0]), 1e-9)


def test_kernels_are_loaded_by_the_constructor_and_never_recompiled() -> None:
    """The constructor loads every kernel, and every call of the step passes the same
    array types: nothing is compiled or loaded at run time (a compile, or a first load
    from the disk cache, would be a latency spike of milliseconds mid-flight)."""
    code = textwrap.dedent("""
        import copy
        import numpy as np
        from lbmpc.mpc import _kernels as K, _riccati_kernels as RK, _step_kernel as SK
        from lbmpc.simulation.closed_loop import step_manoeuvre
        from lbmpc.quadrotor.controllers import make_quadrotor_controller
        from lbmpc.quadrotor.scenarios import hover_state
        from lbmpc.quadrotor.simulator import QuadrotorSimulator
        def counts():
            return {f"{mod.__name__}.{name}": len(getattr(mod, name).signatures)
                    for mod in (K, RK, SK) for name in mod.__all__
                    if hasattr(getattr(mod, name), "signatures")}
        ctrl = make_quadrotor_controller("lbmpc")
        make_quadrotor_controller("lbmpc", preset="paper")
        # The constructor has loaded every kernel: the first period compiles nothing.
        # (Kernels only ever called from other kernels have no signature of their own.)
        loaded = counts()
        # rows_hold is the path of a U that is not a box; the per-group DAQP path's
        # kernels (refresh_groups, stage_vectors, stacked_violation) and the Riccati
        # kernels only called from other kernels are not used by the default (Riccati) path.
        unused = {f"lbmpc.mpc._kernels.{k}" for k in (
            "screen_measurement", "propagate_error_covariance", "rows_hold", "refresh_groups",
            "stage_vectors", "stacked_violation", "first_command", "beta_moved",
            "oracle_block")}
        unused |= {f"lbmpc.mpc._riccati_kernels.{k}" for k in (
            "extract_learned", "factor", "sweep", "refactor_dense")}
        unused |= {"lbmpc.mpc._step_kernel.thrust_tilt_bounds"}
        assert all(c == 1 for k, c in loaded.items() if k not in unused), loaded
        assert all(c <= 1 for c in loaded.values()), loaded
        for kind in ("lbmpc", "linear"):
            ctrl = make_quadrotor_controller(kind)
            sim = QuadrotorSimulator(seed=1)
            sched = step_manoeuvre(low=-1.0, high=1.0, height=1.0, hold=0.5, repeats=1,
                                   settle=0.2)
            y = sim.reset(hover_state(-1.0, 0.0, 1.0), seed=1)
            ctrl.reset(y)
            for i in range(60):
                y = sim.step(ctrl.step(y, sched.at(i * sim.dt)))
            ctrl.step([np.nan] * 5, [0.0, 0.0, 1.0])  # a rejected measurement
            ctrl.step(y, [5.0, 0.0, 1.0])  # a projected set point
            twin = copy.deepcopy(ctrl.estimator)  # a copy drops read-only flags: same types
            for _ in range(3):
                twin.update(y, [0.0, 0.0, 14.0])
            ro = np.array(y)
            ro.setflags(write=False)
            ctrl.step(ro, np.array([0, 0, 1]))  # read-only and integer inputs are copied
        assert counts() == loaded, counts()
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr

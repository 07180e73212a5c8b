"""Fast paths of the controller step agree with the reference code paths."""
from __future__ import annotations

import numpy as np
import pytest

from lbmpc.mpc.condensing import CondensedLBMPC
from lbmpc.quadrotor.controllers import make_quadrotor_controller
from lbmpc.solvers import make_solver


@pytest.mark.parametrize("N", [1, 2, 5, 15, 17])
def test_structured_learned_maps_match_the_generic_recursion(N: int) -> None:
    c = make_quadrotor_controller("lbmpc", horizon=N)
    qp, md = c.qp, c.params.model
    assert qp.structured
    # The reference: the same QP on the generic block recursion.
    ref = CondensedLBMPC(qp.nominal, qp.Q, qp.R, qp.P, qp.n_theta, qp.theta_weight,
                         qp.constraints, structured=False)
    assert not ref.structured
    rng = np.random.default_rng(N)
    F, H, z = c.oracle.matrices(rng.uniform(c.oracle.beta_min, c.oracle.beta_max))
    qp.set_learned_model(md.A + F, md.B + H, md.k + z)
    fast = [np.array(a) for a in (*qp.learned_maps(), qp.W1, qp.hessian, qp.target_maps().Vx,
                                  qp.target_maps().v0)]
    ref.set_learned_model(md.A + F, md.B + H, md.k + z)
    for a, b in zip(fast, (*ref.learned_maps(), ref.W1, ref.hessian, ref.target_maps().Vx,
                           ref.target_maps().v0), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * max(1.0, np.abs(b).max()))


def test_daqp_least_distance_path_matches_daqp_on_the_qp() -> None:
    rng = np.random.default_rng(3)
    n, m = 8, 12
    G = rng.normal(size=(n, n))
    W = G.T @ G + np.eye(n)
    v, U = rng.normal(size=n), rng.normal(size=(m, n))
    bL, bU = -rng.uniform(0.1, 1, m), rng.uniform(0.1, 1, m)
    s = make_solver("daqp", W=W, v=v, U=U, b_L=bL, b_U=bU)
    # Reference: DAQP factors W itself.
    raw = make_solver("daqp", W=W, v=v, U=U, b_L=bL, b_U=bU, eps_prox=0.0, least_distance=False)
    assert not raw.least_distance
    assert s.least_distance
    for _ in range(5):
        W2 = W + 0.1 * np.diag(rng.uniform(size=n))
        v2 = rng.normal(size=n)
        s.update_unchecked(W=W2, v=v2, b_L=bL, b_U=bU)
        raw.update(W=W2, v=v2, b_L=bL, b_U=bU)
        a, b = s.solve(), raw.solve()
        assert a.status == b.status
        np.testing.assert_allclose(a.x, b.x, atol=1e-9)
        np.testing.assert_allclose(a.dual_rows, b.dual_rows, atol=1e-9)


def test_update_unchecked_equals_update() -> None:
    rng = np.random.default_rng(4)
    n, m = 6, 9
    G = rng.normal(size=(n, n))
    W = G.T @ G + np.eye(n)
    d = dict(W=W, v=rng.normal(size=n), U=rng.normal(size=(m, n)),
             b_L=-np.ones(m), b_U=np.ones(m))
    for name in ("daqp", "quadprog", "osqp", "clarabel"):
        a, b = make_solver(name, **d), make_solver(name, **d)
        v2 = rng.normal(size=n)
        a.update(W=2 * W, v=v2, b_L=-2 * np.ones(m), b_U=np.full(m, 0.5))
        b.update_unchecked(W=2 * W, v=v2, b_L=-2 * np.ones(m), b_U=np.full(m, 0.5))
        ra, rb = a.solve(), b.solve()
        np.testing.assert_allclose(ra.x, rb.x, atol=1e-6)

"""Condensing of eq. (12)–(15) (paper VI): prediction maps, cost forms, constraint rows."""

from __future__ import annotations

import numpy as np
import pytest

from lbmpc import quadrotor as quad
from lbmpc.model import dlqr_paper
from lbmpc.mpc.condensing import (
    CondensedLBMPC,
    ConstraintBuilder,
    learned_prediction,
    nominal_prediction,
    psd_sqrt,
)


def _random_system(rng: np.random.Generator, n: int = 4, m: int = 2):
    A = np.eye(n) + 0.1 * rng.standard_normal((n, n))
    B = rng.standard_normal((n, m))
    k = 0.1 * rng.standard_normal(n)
    K, P = dlqr_paper(A, B, np.eye(n), np.eye(m))
    return A, B, k, K, P


def _rollout(A, B, k, K, x0, c, A_l, B_l, k_l):
    """Direct simulation of (14)–(15): nominal x̄, learned x̃, common ǔ = K x̄ + c."""
    N = c.shape[0]
    xb = [x0]
    xt = [x0]
    us = []
    for j in range(N):
        u = K @ xb[-1] + c[j]
        us.append(u)
        xb.append(A @ xb[-1] + B @ u + k)
        xt.append(A_l @ xt[-1] + B_l @ u + k_l)
    return np.array(xb), np.array(xt), np.array(us)


@pytest.mark.parametrize("seed", range(5))
def test_prediction_maps_match_direct_rollout(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, m, N = 4, 2, 7
    A, B, k, K, _ = _random_system(rng, n, m)
    A_l = A + 0.05 * rng.standard_normal((n, n))
    B_l = B + 0.05 * rng.standard_normal((n, m))
    k_l = k + 0.05 * rng.standard_normal(n)
    x0 = rng.standard_normal(n)
    c = rng.standard_normal((N, m))
    xb, xt, us = _rollout(A, B, k, K, x0, c, A_l, B_l, k_l)
    nom = nominal_prediction(A, B, k, K, N)
    np.testing.assert_allclose(
        (nom.Sx @ x0 + nom.Sc @ c.ravel() + nom.s).reshape(N + 1, n), xb, atol=1e-10
    )
    np.testing.assert_allclose(
        (nom.Ux @ x0 + nom.Uc @ c.ravel() + nom.ua).reshape(N, m), us, atol=1e-10
    )
    lp = learned_prediction(A_l, B_l, k_l, nom)
    np.testing.assert_allclose(
        (lp.Tx @ x0 + lp.Tc @ c.ravel() + lp.t).reshape(N + 1, n), xt, atol=1e-10
    )


def test_nominal_prediction_is_eq26_with_K_not_K_bar() -> None:
    """Eq. (26) corrected: x̄_i = Φ^i x̂ + Σ_{j<i} Φ^{i−1−j}(B c_j + k), Φ = A + BK."""
    model = quad.nominal_model()
    g = quad.gains()
    N = 15
    nom = nominal_prediction(model.A, model.B, model.k, g.K, N)
    Phi = model.A + model.B @ g.K
    rng = np.random.default_rng(1)
    x0 = rng.standard_normal(10)
    c = rng.standard_normal((N, 3))
    xb = (nom.Sx @ x0 + nom.Sc @ c.ravel() + nom.s).reshape(N + 1, 10)
    for i in range(N + 1):
        expect = np.linalg.matrix_power(Phi, i) @ x0
        for j in range(i):
            expect += np.linalg.matrix_power(Phi, i - 1 - j) @ (model.B @ c[j] + model.k)
        np.testing.assert_allclose(xb[i], expect, atol=1e-9)
    # The printed eq. (26) with K̄ would be a different map.
    Phi_bar = model.A + model.B @ g.K_bar
    assert not np.allclose(Phi_bar @ x0 + model.B @ c[0] + model.k, xb[1])


def test_psd_sqrt() -> None:
    M = np.diag([4.0, 0.0, 1.0])
    S = psd_sqrt(M)
    np.testing.assert_allclose(S.T @ S, M, atol=1e-12)
    with pytest.raises(ValueError, match="positive semi-definite"):
        psd_sqrt(-np.eye(2))


def _condensed(rng: np.random.Generator, N: int = 6, eps: float = 1e-2):
    n, m, nt = 4, 2, 1
    A, B, k, K, P = _random_system(rng, n, m)
    Q = np.diag(rng.uniform(0.5, 2.0, n))
    R = np.diag(rng.uniform(0.5, 2.0, m))
    _, P = dlqr_paper(A, B, Q, R)
    K, _ = dlqr_paper(A, B, Q, R)
    b = ConstraintBuilder(n, m, nt, N)
    for i in range(1, N + 1):
        b.state(i, np.eye(n), -5 * np.ones(n), 5 * np.ones(n), "X")
    for j in range(N):
        b.input(j, np.eye(m), -np.ones(m), np.ones(m), "U")
    b.state(1, np.ones((1, n)), np.array([-np.inf]), np.array([3.0]), "terminal",
            F_theta=np.ones((1, nt)))
    rows = b.build()
    nom = nominal_prediction(A, B, k, K, N)
    qp = CondensedLBMPC(nom, Q, R, P, nt, eps, rows)
    A_l = A + 0.02 * rng.standard_normal((n, n))
    B_l = B + 0.02 * rng.standard_normal((n, m))
    k_l = k + 0.02 * rng.standard_normal(n)
    qp.set_learned_model(A_l, B_l, k_l)
    return qp, (A, B, k, K, Q, R, P, A_l, B_l, k_l, rows)


@pytest.mark.parametrize("seed", range(4))
def test_lsq_and_qp_forms_equal_the_cost(seed: int) -> None:
    """‖W₁μ − v₁‖² + stage-0 term = ½μ'Wμ + v'μ + ‖v₁‖² + stage-0 term = (12) + ε‖θ−θ_sp‖²."""
    rng = np.random.default_rng(seed)
    qp, (A, B, k, K, Q, R, P, A_l, B_l, k_l, _) = _condensed(rng)
    N, n, m = qp.N, qp.n, qp.m
    x_hat = rng.standard_normal(n)
    x_s, u_s, th = rng.standard_normal(n), rng.standard_normal(m), rng.standard_normal(1)
    v1 = qp.lsq_target(x_hat, x_s, u_s, th).copy()
    W = qp.hessian
    v = -2.0 * qp.W1.T @ v1
    for _ in range(3):
        mu = rng.standard_normal(qp.n_var)
        c = mu[: N * m].reshape(N, m)
        _, xt, us = _rollout(A, B, k, K, x_hat, c, A_l, B_l, k_l)
        direct = sum((xt[j] - x_s) @ Q @ (xt[j] - x_s) + (us[j] - u_s) @ R @ (us[j] - u_s)
                     for j in range(N))
        direct += (xt[N] - x_s) @ P @ (xt[N] - x_s) + qp.theta_weight * float(
            (mu[N * m :] - th) @ (mu[N * m :] - th))
        lsq = qp.lsq_objective(mu, v1) + qp.stage0_cost(x_hat, x_s)
        quad_form = 0.5 * mu @ W @ mu + v @ mu + v1 @ v1 + qp.stage0_cost(x_hat, x_s)
        assert lsq == pytest.approx(direct, rel=1e-9)
        assert quad_form == pytest.approx(direct, rel=1e-9)
        # cost() evaluates (12) from the plan, the j = 0 state term included.
        assert qp.cost(mu, x_hat, x_s, u_s, th) == pytest.approx(direct, rel=1e-9)
    np.testing.assert_allclose(W, 2 * qp.W1.T @ qp.W1, rtol=1e-10, atol=1e-10)


def test_theta_is_separable_in_the_hessian() -> None:
    """θ enters the cost only through ε‖θ − θ_sp‖²: no c–θ cross terms."""
    qp, _ = _condensed(np.random.default_rng(3), eps=0.5)
    Nm = qp.N * qp.m
    np.testing.assert_array_equal(qp.hessian[:Nm, Nm:], 0.0)
    np.testing.assert_allclose(qp.hessian[Nm:, Nm:], 2 * 0.5 * np.eye(qp.n_theta))


def test_constraint_rows_match_the_trajectory() -> None:
    """Uμ with bounds b(x̂) is the same as the rows on (x̄_1..x̄_N, ǔ, θ) of a direct rollout."""
    rng = np.random.default_rng(5)
    qp, (A, B, k, K, *_rest, rows) = _condensed(rng)
    N, n, m = qp.N, qp.n, qp.m
    for _ in range(5):
        x_hat = rng.standard_normal(n)
        mu = rng.standard_normal(qp.n_var)
        xb, _, us = _rollout(A, B, k, K, x_hat, mu[: N * m].reshape(N, m), A, B, k)
        w = np.concatenate([xb[1:].ravel(), us.ravel(), mu[N * m :]])
        direct = rows.G @ w
        viol_direct = max(0.0, float(np.max(rows.lo - direct)), float(np.max(direct - rows.hi)))
        assert qp.violation(mu, x_hat) == pytest.approx(viol_direct, abs=1e-10)
        # Rows that μ moves: U μ equals G w up to the x̂-dependent offset in the bounds.
        bL, bU = qp.bounds(x_hat)
        r = qp.U @ mu
        moving = qp.qp_rows
        np.testing.assert_allclose(rows.lo[moving] - direct[moving], bL - r, atol=1e-10)
        np.testing.assert_allclose(rows.hi[moving] - direct[moving], bU - r, atol=1e-10)


def test_plan_is_consistent() -> None:
    rng = np.random.default_rng(7)
    qp, (A, B, k, K, _Q, _R, _P, A_l, B_l, k_l, _) = _condensed(rng)
    x_hat = rng.standard_normal(qp.n)
    mu = rng.standard_normal(qp.n_var)
    c, th, us, xb, xt = qp.plan(mu, x_hat)
    xb2, xt2, us2 = _rollout(A, B, k, K, x_hat, c, A_l, B_l, k_l)
    np.testing.assert_allclose(xb, xb2, atol=1e-10)
    np.testing.assert_allclose(xt, xt2, atol=1e-10)
    np.testing.assert_allclose(us, us2, atol=1e-10)
    np.testing.assert_array_equal(th, mu[-1:])


def test_builder_rejects_bad_indices() -> None:
    b = ConstraintBuilder(2, 1, 1, 3)
    with pytest.raises(ValueError, match="state index"):
        b.state(0, np.eye(2), -np.ones(2), np.ones(2), "X")
    with pytest.raises(ValueError, match="input index"):
        b.input(3, np.eye(1), -np.ones(1), np.ones(1), "U")

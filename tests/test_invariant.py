"""Tests of lbmpc.invariant: ω (eq. 11), Ω (IV-A), the decoupled Ω, tubes, bisection."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from lbmpc import quadrotor as quad
from lbmpc.invariant import (
    InvariantSetStatus,
    augmented_dynamics,
    eq11_blocks,
    largest_disturbance_scaling,
    maximal_invariant_set,
    maximal_invariant_set_decoupled,
    minimal_rpi_bounds,
    outer_approximation,
    scale_set,
    state_constraints,
    tighten_by_disturbance,
    tube_tightening,
)
from lbmpc.model import dlqr_paper
from lbmpc.sets import Box, EmptySetError, Polytope, support

# --------------------------------------------------------------------------- fixtures


def scalar_example(w: float = 0.1):
    """x⁺ = x + u + d, K̄ = −0.5 (so e⁺ = 0.5 e + d), x_s = θ, u_s = 0, X = U = [−1, 1]."""
    model = SimpleNamespace(A=np.array([[1.0]]), B=np.array([[1.0]]), k=np.zeros(1))
    steady = SimpleNamespace(
        Lambda=np.array([[1.0]]), Psi=np.array([[0.0]]), x0=np.zeros(1), u0=np.zeros(1)
    )
    X = Polytope.from_bounds([-1.0], [1.0])
    U = Polytope.from_bounds([-1.0], [1.0])
    return model, np.array([[-0.5]]), X, U, Box.symmetric([w]), steady


def double_integrator():
    """Double integrator with x_s = (θ, 0), u_s = 0, box constraints and a small box D."""
    A = np.array([[1.0, 1.0], [0.0, 1.0]])
    B = np.array([[0.5], [1.0]])
    model = SimpleNamespace(A=A, B=B, k=np.zeros(2))
    K, _ = dlqr_paper(A, B, np.eye(2), np.array([[10.0]]))
    steady = SimpleNamespace(
        Lambda=np.array([[1.0], [0.0]]), Psi=np.zeros((1, 1)), x0=np.zeros(2), u0=np.zeros(1)
    )
    X = Polytope.from_bounds([-5.0, -2.0], [5.0, 2.0])
    U = Polytope.from_bounds([-1.0], [1.0])
    D = Box.symmetric([0.05, 0.05])
    return model, K, X, U, D, steady


def quad_sets():
    X = Polytope.from_bounds(quad.X_LOWER, quad.X_UPPER)
    U = Polytope.from_bounds(quad.U_LOWER, quad.U_UPPER)
    D = Box.symmetric(quad.D_BOUND)
    return quad.nominal_model(), quad.gains().K_bar, X, U, D, quad.steady_state()


def brute_force_members(pts, model, K_bar, X, U, D, steady, lam, T=400, tol=1e-7):
    """z ∈ Ω iff every constraint row of (8) holds at every t ≤ T for the worst disturbance.

    Straight from the definition, no recursion and no LP: z_t = A^t z + Σ_{j<t} A^j (b + (d_j, 0)),
    so a row f of (8) must satisfy f A^t z + Σ_{j<t} [f A^j b + h_D((f A^j)_x)] ≤ g for all t.
    """
    dyn = augmented_dynamics(model, K_bar, steady)
    Z = state_constraints(model, K_bar, X, U, steady, lam=lam, D=D)
    n = dyn.n_states
    F = np.array(Z.F)
    offset = np.zeros(F.shape[0])
    ok = np.ones(pts.shape[0], dtype=bool)
    for _ in range(T + 1):
        ok &= np.all(pts @ F.T + offset <= Z.h + tol, axis=1)
        offset = offset + F @ dyn.b + support(D, F[:, :n])
        F = F @ dyn.A
    return ok


def sample_box(rng, lower, upper, k):
    return rng.uniform(lower, upper, size=(k, len(lower)))


def sample_inside(P, rng, k, keep):
    """Up to ``keep`` of ``k`` uniform draws in P's bounding box that lie in P."""
    box = P.bounding_box()
    pts = sample_box(rng, box.lower, box.upper, k)
    return pts[P.contains(pts)][:keep]


def assert_successors_inside(P, dyn, D, pts, tol=1e-7):
    """(7) at sample points: A z + b + (d, 0) ∈ P for every z in ``pts`` and vertex d of D."""
    Dv = D.vertices()
    pad = np.zeros(dyn.n_theta)
    for z in pts:
        for d in Dv:
            assert P.contains(dyn.A @ z + dyn.b + np.concatenate([d, pad]), tol=tol)


# --------------------------------------------------------------------------- X ⊖ D and ω


def test_x_minus_d_quadrotor_rows():
    _, _, X, _, D, _ = quad_sets()
    P = tighten_by_disturbance(X, D)
    assert P.n_rows == 20
    box = P.bounding_box()
    np.testing.assert_allclose(box.upper, quad.X_UPPER - quad.D_BOUND)
    np.testing.assert_allclose(box.lower, quad.X_LOWER + quad.D_BOUND)


@pytest.mark.parametrize("which", ["quadrotor", "random"])
def test_omega_rows_match_direct_one_step_check(which):
    """(x, θ) ∈ ω  ⇔  (8) holds and the next state of (7) lies in X ⊖ D (eq. 10)."""
    rng = np.random.default_rng(7)
    if which == "quadrotor":
        model, Kb, X, U, D, steady = quad_sets()
        n, m, nt = 10, 3, 3
        xlo, xhi = np.array(quad.X_LOWER) * 1.05, np.array(quad.X_UPPER) * 1.05
        # Keep angles/velocities small so the input row is actually tested near its limits.
        xlo[[1, 2, 3, 5, 6, 7]] *= 0.05
        xhi[[1, 2, 3, 5, 6, 7]] *= 0.05
        thlo, thhi = np.array([-2.2, -3.2, 0.0]), np.array([2.2, 3.2, 3.2])
    else:
        n, m, nt = 4, 2, 2
        model = SimpleNamespace(
            A=rng.normal(size=(n, n)) * 0.5, B=rng.normal(size=(n, m)), k=rng.normal(size=n) * 0.1
        )
        steady = SimpleNamespace(
            Lambda=rng.normal(size=(n, nt)), Psi=rng.normal(size=(m, nt)),
            x0=rng.normal(size=n) * 0.3, u0=rng.normal(size=m) * 0.3,
        )
        Kb = rng.normal(size=(m, n)) * 0.3
        X = Polytope.from_bounds(-np.ones(n) * 2, np.ones(n) * 2)
        U = Polytope.from_vertices(rng.normal(size=(6, m)) + 0.0).translate(steady.u0)
        D = Box.symmetric(np.full(n, 0.05))
        xlo, xhi = -2.5 * np.ones(n), 2.5 * np.ones(n)
        thlo, thhi = -np.ones(nt), np.ones(nt)
    omega = outer_approximation(model, Kb, X, U, D, steady)
    XD = X.pontryagin_difference(D)
    pts_x = sample_box(rng, xlo, xhi, 3000)
    pts_t = sample_box(rng, thlo, thhi, 3000)
    A, B, k = np.asarray(model.A), np.asarray(model.B), np.asarray(model.k)
    Lam, Psi, x0, u0 = (np.asarray(v) for v in (steady.Lambda, steady.Psi, steady.x0, steady.u0))
    agree_in = agree_out = 0
    for x, th in zip(pts_x, pts_t, strict=True):
        xs = Lam @ th + x0
        us = Psi @ th + u0
        u = Kb @ (x - xs) + us
        nxt = A @ x + B @ u + k  # eq. (7) without the disturbance
        direct = X.contains(x) and X.contains(xs) and U.contains(u) and U.contains(us) and XD.contains(nxt)
        got = omega.contains(np.concatenate([x, th]))
        assert got == direct
        agree_in += direct
        agree_out += not direct
    assert agree_in > 30 and agree_out > 30  # both outcomes were exercised


def test_omega_blocks_layout_and_hover_sign():
    """Block sizes follow (11); hover (x_s(θ), θ) is in ω — the printed K1, K2 signs exclude it."""
    model, Kb, X, U, D, steady = quad_sets()
    blocks = eq11_blocks(model, Kb, X, U, D, steady)
    assert [b.name for b in blocks] == ["next in X-D", "x in X", "x_s in X", "u in U", "u_s in U"]
    assert [b.F.shape[0] for b in blocks] == [20, 20, 20, 6, 6]
    omega = outer_approximation(model, Kb, X, U, D, steady)
    assert omega.n_rows == 72
    theta = np.array([0.5, -1.0, 1.0])
    z = np.concatenate([steady.x_s(theta), theta])
    assert omega.contains(z)
    # The printed constants K1 = h_P − F_P(k + B(K̄x0 − u0)), K2 = h_u − F_u(K̄x0 − u0):
    P = X.pontryagin_difference(D)
    wrong_c = Kb @ steady.x0 - steady.u0
    K1 = P.h - P.F @ (model.k + model.B @ wrong_c)
    K2 = U.h - U.F @ wrong_c
    printed = np.concatenate([K1, blocks[1].h, blocks[2].h, K2, blocks[4].h])
    assert not Polytope(omega.F, printed).contains(z)


# --------------------------------------------------------------------------- Ω


def test_scalar_example_hand_derived():
    """e⁺ = 0.5 e + d, |d| ≤ 0.1: Ω = {|x| ≤ 1, |θ| ≤ λ(1 − h_{F_∞}(1))} with h_{F_∞}(1) = 0.2."""
    model, Kb, X, U, D, steady = scalar_example()
    lam = 0.9
    res = maximal_invariant_set(model, Kb, X, U, D, steady, lam=lam)
    assert res.status is InvariantSetStatus.CONVERGED
    b = minimal_rpi_bounds(np.array([[0.5]]), D, np.array([[1.0]]))
    assert b.inner[0] <= 0.2 <= b.outer[0] and b.outer[0] - b.inner[0] < 1e-3
    assert b.inner[0] == pytest.approx(0.2 * (1 - 0.5**b.terms))
    # θ ≤ λ(1 − h_{F_∞}(1)) = 0.9 · 0.8 = 0.72: λ scales the tightened set X ⊖ F_∞
    # (the tightening uses F_∞ to 1e-9). The exact λ-scaled Ω would allow
    # min(λ, 1 − 0.2) = 0.8; the computed set is inside it, empty at the same α.
    expect = Polytope.from_bounds([-1.0, -0.72], [1.0, 0.72])
    assert res.polytope.equals(expect, tol=1e-7)


def test_double_integrator_point_by_point():
    """Ω from the recursion equals the definition (all t ≤ 400, worst disturbance) point by point."""
    model, K, X, U, D, steady = double_integrator()
    lam = 0.95
    res = maximal_invariant_set(model, K, X, U, D, steady, lam=lam)
    assert res.status is InvariantSetStatus.CONVERGED
    assert res.rows > 6
    Om = res.polytope
    box = Om.bounding_box()
    rng = np.random.default_rng(11)
    pts = sample_box(rng, box.lower - 0.3, box.upper + 0.3, 600)
    expected = brute_force_members(pts, model, K, X, U, D, steady, lam)
    slack = np.max(pts @ Om.F.T - Om.h, axis=1)
    clear = np.abs(slack) > 1e-6  # off the boundary, where tolerances do not decide
    np.testing.assert_array_equal((slack <= 0)[clear], expected[clear])
    assert 50 < int(np.sum(expected)) < 550


def test_double_integrator_invariance_and_inclusion_in_omega():
    model, K, X, U, D, steady = double_integrator()
    lam = 0.95
    res = maximal_invariant_set(model, K, X, U, D, steady, lam=lam)
    Om = res.polytope
    dyn = augmented_dynamics(model, K, steady)
    pts = sample_inside(Om, np.random.default_rng(5), 3000, 300)
    assert pts.shape[0] > 100
    Z = state_constraints(model, K, X, U, steady, lam=lam, D=D)
    for z in pts:
        assert Z.contains(z, tol=1e-7)  # (8)
    assert_successors_inside(Om, dyn, D, pts)  # (7)
    omega = outer_approximation(model, K, X, U, D, steady)
    assert Om.is_subset(omega)


def test_general_and_decoupled_agree():
    """Two independent axes (double integrator ⊕ scalar): the product equals the joint Ω."""
    m1, K1, X1, U1, D1, _ = double_integrator()
    m2, K2, X2, U2, D2, _ = scalar_example(w=0.05)
    A = np.zeros((3, 3))
    A[:2, :2], A[2:, 2:] = m1.A, m2.A
    B = np.zeros((3, 2))
    B[:2, :1], B[2:, 1:] = m1.B, m2.B
    model = SimpleNamespace(A=A, B=B, k=np.zeros(3))
    K = np.zeros((2, 3))
    K[:1, :2], K[1:, 2:] = K1, K2
    steady = SimpleNamespace(
        Lambda=np.array([[1.0, 0], [0, 0], [0, 1]]), Psi=np.zeros((2, 2)), x0=np.zeros(3),
        u0=np.zeros(2),
    )
    X = X1.product(X2)
    U = U1.product(U2)
    D = Box(np.concatenate([D1.lower, D2.lower]), np.concatenate([D1.upper, D2.upper]))
    full = maximal_invariant_set(model, K, X, U, D, steady, lam=0.95)
    dec = maximal_invariant_set_decoupled(
        model, K, X, U, D, steady, states=[(0, 1), (2,)], inputs=[0, 1], thetas=[0, 1], lam=0.95
    )
    assert full.status is InvariantSetStatus.CONVERGED and dec.status is InvariantSetStatus.CONVERGED
    assert full.polytope.equals(dec.polytope, tol=1e-6)
    # A coupling entry is refused, not silently ignored.
    A_c = A.copy()
    A_c[0, 2] = 0.1
    with pytest.raises(ValueError, match="decouple"):
        maximal_invariant_set_decoupled(
            SimpleNamespace(A=A_c, B=B, k=np.zeros(3)), K, X, U, D, steady,
            states=[(0, 1), (2,)], inputs=[0, 1], thetas=[0, 1],
        )


def test_caps_and_empty_status():
    model, K, X, U, D, steady = double_integrator()
    capped = maximal_invariant_set(model, K, X, U, D, steady, lam=0.95, max_iterations=2)
    assert capped.status is InvariantSetStatus.ITERATION_CAP and capped.iterations == 2
    full = maximal_invariant_set(model, K, X, U, D, steady, lam=0.95)
    assert full.polytope.is_subset(capped.polytope)  # a capped iterate is an outer bound
    empty = maximal_invariant_set(model, K, X, U, scale_set(D, 40.0), steady, lam=0.95)
    assert empty.status is InvariantSetStatus.EMPTY and empty.is_empty


def test_quadrotor_omega_is_empty_at_alpha_one_and_why():
    model, Kb, X, U, D, steady = quad_sets()
    res = maximal_invariant_set_decoupled(
        model, Kb, X, U, D, steady, quad.AXES, quad.AXIS_INPUTS, (0, 1, 2)
    )
    assert res.status is InvariantSetStatus.EMPTY
    b = minimal_rpi_bounds(model.A + model.B @ Kb, D)
    half_x = 0.5 * (quad.X_UPPER - quad.X_LOWER)
    # The minimal invariant set of A + BK̄ is wider than X in x1 (3.3 m > 2 m) and in height.
    assert b.inner[0] > half_x[0] and b.inner[8] > half_x[8]


def test_bisection_scalar():
    """|d| ≤ α: Ω(αD) ≠ ∅ iff 1 − h_{F_∞}(1) = 1 − 2α ≥ 0, i.e. α* = 0.5 (any λ > 0)."""
    model, Kb, X, U, D, steady = scalar_example(w=1.0)

    def compute(a):
        return maximal_invariant_set(model, Kb, X, U, scale_set(D, a), steady, lam=0.9)

    out = largest_disturbance_scaling(compute, tol=1e-3)
    assert out.alpha == pytest.approx(0.5, abs=2e-3)
    assert out.result is not None and out.result.status is InvariantSetStatus.CONVERGED
    assert any(st is InvariantSetStatus.EMPTY for _, st in out.history)


# --------------------------------------------------------------------------- tubes and F_∞


def test_tubes_match_explicit_minkowski_sums():
    model, K, X, U, D, _ = double_integrator()
    N = 6
    tubes = tube_tightening(model.A, model.B, K, X, U, D, N)
    np.testing.assert_allclose(tubes.hx[0], X.h)
    np.testing.assert_allclose(tubes.hu[0], U.h)
    AK = model.A + model.B @ K
    Dp = D.to_polytope()
    R = None
    for i in range(1, N + 1):
        term = Dp.linear_map(np.linalg.matrix_power(AK, i - 1))
        R = term if R is None else R.minkowski_sum(term)
        assert tubes.state_set(i).equals(X.pontryagin_difference(R), tol=1e-8)
        KR = np.array(R.vertices()) @ K.T
        hu = U.h - np.max(KR @ U.F.T, axis=0)
        np.testing.assert_allclose(tubes.hu[i], hu, atol=1e-9)
    assert np.all(np.diff(tubes.hx, axis=0) <= 1e-12)  # monotone tightening


def test_minimal_rpi_norm_method_for_degenerate_d():
    AK = np.array([[0.5, 0.1], [0.0, 0.6]])
    D = Box([0.0, -0.1], [0.0, 0.1])  # no disturbance on the first state: 0 not interior
    b = minimal_rpi_bounds(AK, D)
    assert b.method == "norm"
    # Reference: long truncated sum.
    ref = np.zeros(4)
    dirs = np.vstack([np.eye(2), -np.eye(2)])
    M = np.eye(2)
    for _ in range(200):
        ref += support(D, dirs @ M)
        M = M @ AK
    assert np.all(b.inner <= ref + 1e-12) and np.all(ref <= b.outer + 1e-12)


def test_bad_inputs():
    model, K, X, U, D, steady = double_integrator()
    with pytest.raises(ValueError, match=r"K_bar must have shape \(1, 2\)"):
        outer_approximation(model, np.zeros((2, 2)), X, U, D, steady)
    with pytest.raises(ValueError, match="D must have dimension 2"):
        outer_approximation(model, K, X, U, Box.symmetric([0.1]), steady)
    with pytest.raises(ValueError, match="lam"):
        maximal_invariant_set(model, K, X, U, D, steady, lam=1.5)
    with pytest.raises(EmptySetError):
        tighten_by_disturbance(X, Box.symmetric([6.0, 0.1]))
    with pytest.raises(EmptySetError):
        outer_approximation(model, K, Polytope.empty(2), U, D, steady)
    with pytest.raises(ValueError, match="finite"):
        outer_approximation(model, K * np.nan, X, U, D, steady)


@pytest.mark.slow
def test_quadrotor_vertical_axis_invariance():
    """The quadrotor's vertical Ω at α = 0.2: invariance by sampling and all vertices of D."""
    model, Kb, _, _, D, steady = quad_sets()
    Da = scale_set(D, 0.2)
    s = [8, 9]
    sub = SimpleNamespace(A=model.A[np.ix_(s, s)], B=model.B[np.ix_(s, [2])], k=model.k[s])
    sst = SimpleNamespace(
        Lambda=steady.Lambda[np.ix_(s, [2])], Psi=steady.Psi[np.ix_([2], [2])],
        x0=steady.x0[s], u0=steady.u0[[2]],
    )
    Xv = Polytope.from_bounds(quad.X_LOWER[s], quad.X_UPPER[s])
    Uv = Polytope.from_bounds(quad.U_LOWER[[2]], quad.U_UPPER[[2]])
    Dv_set = Box(Da.lower[s], Da.upper[s])
    Kv = Kb[np.ix_([2], s)]
    # It converges in about 190 iterations (~1 s; ~40 s with method="reference"); a loaded
    # CI machine must not turn the default 120 s wall-clock cap into a failure (the
    # iteration cap still holds).
    res = maximal_invariant_set(sub, Kv, Xv, Uv, Dv_set, sst, max_seconds=3600.0)
    assert res.status is InvariantSetStatus.CONVERGED
    vert = res.polytope
    dyn = augmented_dynamics(sub, Kv, sst)
    pts = sample_inside(vert, np.random.default_rng(0), 5000, 200)
    assert pts.shape[0] > 20
    assert_successors_inside(vert, dyn, Dv_set, pts)
    assert vert.is_subset(outer_approximation(sub, Kv, Xv, Uv, Dv_set, sst))


# --------------------------------------------------------------------------- lazy vs reference


def quad_axis(k: int):
    """The sets of quadrotor axis ``k`` alone (k = 0, 1: horizontal, 5-D; k = 2: vertical, 3-D)."""
    model, Kb, _, _, D, steady = quad_sets()
    s, i, t = list(quad.AXES[k]), [quad.AXIS_INPUTS[k]], [k]
    sub = SimpleNamespace(A=model.A[np.ix_(s, s)], B=model.B[np.ix_(s, i)], k=model.k[s])
    sst = SimpleNamespace(
        Lambda=steady.Lambda[np.ix_(s, t)], Psi=steady.Psi[np.ix_(i, t)], x0=steady.x0[s],
        u0=steady.u0[i],
    )
    X = Polytope.from_bounds(quad.X_LOWER[s], quad.X_UPPER[s])
    U = Polytope.from_bounds(quad.U_LOWER[i], quad.U_UPPER[i])
    return sub, Kb[np.ix_(i, s)], X, U, Box(D.lower[s], D.upper[s]), sst


@pytest.mark.parametrize(("axis", "alpha", "lam"), [(1, 0.2, 0.8), (2, 0.1, 0.8)])
def test_lazy_omega_is_the_reference_omega(axis, alpha, lam):
    """The fast recursion (the default) and the original one give the same Ω.

    Real quadrotor axes, smaller λ than the CLI's 0.99 so that the reference runs in
    seconds (47 and 121 iterations, 156 and 246 rows); benchmarks/bench_sets.py makes
    the same comparison on the full problem at α*.
    """
    model, Kb, X, U, D, steady = quad_axis(axis)
    Da = scale_set(D, alpha)
    kw = dict(lam=lam, max_seconds=3600.0)
    fast = maximal_invariant_set(model, Kb, X, U, Da, steady, method="lazy", **kw)
    ref = maximal_invariant_set(model, Kb, X, U, Da, steady, method="reference", **kw)
    assert fast.status is ref.status is InvariantSetStatus.CONVERGED
    assert fast.iterations == ref.iterations > 40
    assert fast.rows == ref.rows > 150  # both redundancy-free: the same facets
    assert fast.polytope.is_subset(ref.polytope, tol=1e-9)
    assert ref.polytope.is_subset(fast.polytope, tol=1e-9)


def test_lazy_matches_reference_on_caps_empty_and_without_highspy(monkeypatch):
    """Iteration cap, EMPTY and the linprog fallback (no highspy) agree with the reference."""
    import lbmpc.sets as sets_mod

    model, K, X, U, D, steady = double_integrator()
    for cap in (2, 1000):
        fast = maximal_invariant_set(model, K, X, U, D, steady, lam=0.95, max_iterations=cap)
        ref = maximal_invariant_set(
            model, K, X, U, D, steady, lam=0.95, max_iterations=cap, method="reference"
        )
        assert fast.status is ref.status and fast.iterations == ref.iterations
        assert fast.rows == ref.rows
        assert fast.polytope.equals(ref.polytope, tol=1e-9)
    for method in ("lazy", "reference"):
        empty = maximal_invariant_set(model, K, X, U, scale_set(D, 40.0), steady, lam=0.95,
                                      method=method)
        assert empty.status is InvariantSetStatus.EMPTY
    monkeypatch.setattr(sets_mod, "_highspy", None)
    no_hs = maximal_invariant_set(model, K, X, U, D, steady, lam=0.95)
    assert no_hs.status is InvariantSetStatus.CONVERGED and no_hs.iterations == ref.iterations
    assert no_hs.polytope.equals(ref.polytope, tol=1e-9)
    with pytest.raises(ValueError, match="method"):
        maximal_invariant_set(model, K, X, U, D, steady, method="eager")

"""Tests of lbmpc.sets: hand-checkable geometry, errors, and property tests."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lbmpc.sets import Box, EmptySetError, Polytope, UnboundedSetError, Zonotope, support

PROPS = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])


def random_polytope(rng: np.random.Generator, dim: int, n_points: int = 8) -> Polytope:
    """Bounded, full-dimensional polytope: the hull of random points around a random centre."""
    c = rng.uniform(-1, 1, dim)
    pts = c + rng.normal(size=(n_points, dim)) * rng.uniform(0.3, 2.0, dim)
    return Polytope.from_vertices(pts)


def random_zonotope(rng: np.random.Generator, dim: int) -> Zonotope:
    return Zonotope(rng.uniform(-0.2, 0.2, dim), rng.normal(size=(dim, 3)) * 0.3)


def sample_in(P: Polytope, rng: np.random.Generator, k: int = 200) -> np.ndarray:
    """Random points of P: convex combinations of its vertices."""
    V = P.vertices()
    w = rng.dirichlet(np.ones(V.shape[0]), size=k)
    return w @ V


# --------------------------------------------------------------------------- hand-checkable


def test_unit_box_geometry():
    P = Polytope.unit_box(2)
    assert P.dim == 2 and P.n_rows == 4
    assert P.contains([0.0, 0.0]) and P.contains([1.0, -1.0]) and not P.contains([1.01, 0.0])
    np.testing.assert_array_equal(P.contains(np.array([[0, 0], [2, 0], [-1, 1]])), [True, False, True])
    assert not P.is_empty() and P.is_bounded()
    c, r = P.chebyshev_center()
    np.testing.assert_allclose(c, [0, 0], atol=1e-9)
    assert r == pytest.approx(1.0)
    np.testing.assert_allclose(P.support([[1, 0], [1, 1], [-2, 3]]), [1, 2, 5])
    assert P.support([1.0, 1.0]) == pytest.approx(2.0)
    V = P.vertices()
    assert {tuple(v) for v in np.round(V, 9)} == {(-1, -1), (-1, 1), (1, -1), (1, 1)}
    box = P.bounding_box()
    np.testing.assert_allclose(box.lower, [-1, -1])
    np.testing.assert_allclose(box.upper, [1, 1])


def test_simplex_geometry():
    S = Polytope.simplex(2)
    _, r = S.chebyshev_center()
    assert r == pytest.approx(1.0 / (2.0 + np.sqrt(2.0)))
    V = S.vertices()
    assert {tuple(v) for v in np.round(V, 9) + 0.0} == {(0, 0), (1, 0), (0, 1)}
    assert S.support([1, 1]) == pytest.approx(1.0)
    assert S.support([-1, -1]) == pytest.approx(0.0)
    S3 = Polytope.simplex(3)
    assert S3.vertices().shape == (4, 3)


def test_empty_unbounded_universe():
    E = Polytope(np.array([[1.0], [-1.0]]), np.array([0.0, -1.0]))  # x ≤ 0 and x ≥ 1
    assert E.is_empty() and E.is_bounded()
    with pytest.raises(EmptySetError):
        E.chebyshev_center()
    with pytest.raises(EmptySetError):
        E.support([1.0])
    H = Polytope(np.array([[1.0, 0.0]]), np.array([1.0]))  # half-plane
    assert not H.is_empty() and not H.is_bounded()
    assert H.support([-1.0, 0.0]) == np.inf
    with pytest.raises(UnboundedSetError):
        H.bounding_box()
    with pytest.raises(UnboundedSetError):
        H.chebyshev_center()
    assert Polytope.universe(3).contains(np.ones(3)) and not Polytope.universe(3).is_bounded()
    assert Polytope.empty(2).is_empty()
    # A strip is unbounded although F has full rank.
    strip = Polytope(np.array([[1.0, 0], [-1, 0], [1, 1]]), np.array([1.0, 1, 1]))
    assert not strip.is_bounded()


def test_bad_input_raises_clear_errors():
    with pytest.raises(ValueError, match=r"h must have shape \(3,\), got \(2,\)"):
        Polytope(np.ones((3, 2)), np.ones(2))
    with pytest.raises(ValueError, match="finite"):
        Polytope(np.eye(2), np.array([1.0, np.inf]))
    with pytest.raises(ValueError, match="finite"):
        Polytope(np.array([[np.nan, 0.0]]), np.array([1.0]))
    with pytest.raises(ValueError, match="dimension mismatch"):
        Polytope.unit_box(2).intersect(Polytope.unit_box(3))
    with pytest.raises(ValueError, match="dimension mismatch"):
        Polytope.unit_box(2).pontryagin_difference(Box.symmetric([1.0, 1.0, 1.0]))
    with pytest.raises(EmptySetError):
        Box([0.0, 1.0], [1.0, 0.0])
    with pytest.raises(ValueError, match="x must have shape"):
        Polytope.unit_box(2).contains([1.0, 2.0, 3.0])
    with pytest.raises(EmptySetError):
        Polytope.unit_box(1).pontryagin_difference(Polytope.empty(1))
    with pytest.raises(UnboundedSetError):
        Polytope.unit_box(1).pontryagin_difference(Polytope(np.array([[1.0]]), np.array([0.0])))
    with pytest.raises(ValueError, match="alpha"):
        Polytope.unit_box(2).scale(0.0)


def test_frozen_and_read_only():
    F = np.eye(2)
    P = Polytope(F, np.ones(2))
    F[0, 0] = 5.0  # the polytope holds its own copy
    assert P.F[0, 0] == 1.0
    with pytest.raises(ValueError):
        P.F[0, 0] = 2.0
    with pytest.raises(dataclasses.FrozenInstanceError):
        P.h = np.zeros(2)  # type: ignore[misc]


def test_intersection_product_translate_scale():
    P = Polytope.unit_box(2)
    Q = Polytope.unit_box(2).translate([1.5, 0.0])
    I = P.intersect(Q)
    np.testing.assert_allclose(I.bounding_box().lower, [0.5, -1])
    np.testing.assert_allclose(I.bounding_box().upper, [1.0, 1])
    assert P.intersect(P.translate([3.0, 0.0])).is_empty()
    prod = P.product(Polytope.simplex(1))
    assert prod.dim == 3
    assert prod.contains([0.5, -0.5, 0.3]) and not prod.contains([0.5, -0.5, 1.3])
    S = P.scale(2.0, center=[1.0, 1.0])
    np.testing.assert_allclose(S.bounding_box().lower, [-3, -3])
    np.testing.assert_allclose(S.bounding_box().upper, [1, 1])


def test_linear_map_invertible_injective_projection():
    P = Polytope.unit_box(2)
    rot = np.array([[np.cos(0.3), -np.sin(0.3)], [np.sin(0.3), np.cos(0.3)]])
    R = P.linear_map(rot)
    expect = Polytope.from_vertices(P.vertices() @ rot.T)
    assert R.equals(expect)
    # Injective 3×2: the image lies on the plane y3 = y1 + y2.
    T = np.array([[1.0, 0], [0, 1], [1, 1]])
    Im = P.linear_map(T)
    assert Im.contains([0.5, 0.5, 1.0]) and not Im.contains([0.5, 0.5, 0.9])
    assert not Im.contains([1.5, 0.0, 1.5])
    # Projection of a 4-D box by a random 2×4 map: compare with the hull of mapped vertices.
    rng = np.random.default_rng(0)
    M = rng.normal(size=(2, 4))
    B4 = Polytope.unit_box(4)
    proj = B4.linear_map(M)
    hull = Polytope.from_vertices(B4.vertices() @ M.T)
    assert proj.equals(hull, tol=1e-7)
    # Rank-1 map into R^2: a segment.
    seg = P.linear_map(np.array([[1.0, 1.0], [2.0, 2.0]]))
    assert seg.contains([1.0, 2.0]) and seg.contains([-2.0, -4.0]) and not seg.contains([1.0, 1.0])
    # project() = coordinate selection
    pr = Polytope.simplex(3).project([0, 2])
    assert pr.equals(Polytope.simplex(2))


def test_preimage():
    P = Polytope.unit_box(2)
    T = np.array([[2.0, 0.0], [0.0, 1.0]])
    pre = P.preimage(T, b=[1.0, 0.0])  # {x : 2 x1 + 1 ∈ [-1, 1], x2 ∈ [-1, 1]}
    box = pre.bounding_box()
    np.testing.assert_allclose(box.lower, [-1.0, -1.0])
    np.testing.assert_allclose(box.upper, [0.0, 1.0])


def test_pontryagin_difference_boxes_and_polytopes():
    P = Polytope.unit_box(2)
    d = P.pontryagin_difference(Box.symmetric([0.5, 0.25]))
    np.testing.assert_allclose(d.bounding_box().upper, [0.5, 0.75])
    np.testing.assert_allclose(d.bounding_box().lower, [-0.5, -0.75])
    d2 = P.pontryagin_difference(Polytope.box([0.5, 0.25]))
    assert d.equals(d2)
    d3 = P.pontryagin_difference(Box.symmetric([0.5, 0.25]).to_zonotope())
    assert d.equals(d3)
    # Triangle ⊖ small box (LP-free check by vertices).
    T = Polytope.simplex(2)
    small = Box.symmetric([0.1, 0.1])
    diff = T.pontryagin_difference(small)
    for v in diff.vertices():
        assert T.contains(v + small.vertices()).all()
    # Too large a Q gives an empty difference, not an error.
    assert P.pontryagin_difference(Box.symmetric([2.0, 0.1])).is_empty()


def test_minkowski_sum_hand_checked():
    S = Polytope.unit_box(2).minkowski_sum(Box.symmetric([0.5, 2.0]))
    np.testing.assert_allclose(S.bounding_box().upper, [1.5, 3.0])
    assert S.n_rows == 4
    tri = Polytope.simplex(2)
    hexa = tri.minkowski_sum(Polytope.from_vertices(-tri.vertices()))
    assert hexa.n_rows == 6  # triangle ⊕ (−triangle) is a hexagon
    with pytest.raises(ValueError, match="dim"):
        Polytope.unit_box(8).minkowski_sum(Polytope.unit_box(8))


def test_zonotope_and_box_support():
    Z = Zonotope([1.0, 0.0], [[1.0, 0.5], [0.0, 1.0]])
    V = Z.vertices()
    for d in np.random.default_rng(1).normal(size=(10, 2)):
        assert Z.support(d) == pytest.approx(np.max(V @ d))
    B = Box([0.0, -1.0], [2.0, 3.0])
    for d in np.random.default_rng(2).normal(size=(10, 2)):
        assert B.support(d) == pytest.approx(np.max(B.vertices() @ d))
    assert Z.contains([1.0, 0.0]) and not Z.contains([3.0, 0.0])
    np.testing.assert_allclose(support(B, np.eye(2)), [2.0, 3.0])


def test_remove_redundant_box_with_extra_rows():
    P = Polytope.unit_box(3)
    rng = np.random.default_rng(3)
    G = rng.normal(size=(30, 3))
    g = np.abs(G).sum(axis=1) + rng.uniform(0.0, 1.0, 30)  # all implied by the box
    Q = P.intersect(Polytope(G, g)).intersect(P)  # plus exact duplicates
    R = Q.remove_redundant()
    assert R.n_rows == 6
    assert R.equals(P)
    assert Polytope.empty(2).intersect(Polytope.unit_box(2)).remove_redundant().is_empty()


# --------------------------------------------------------------------------- properties


@PROPS
@given(seed=st.integers(0, 2**32 - 1), dim=st.integers(2, 3))
def test_pontryagin_property(seed: int, dim: int):
    """x ∈ P ⊖ Q implies x + q ∈ P for every q ∈ Q (checked on Q's vertices)."""
    rng = np.random.default_rng(seed)
    P = random_polytope(rng, dim, 10)
    Qs = [random_zonotope(rng, dim), Box.symmetric(rng.uniform(0, 0.3, dim))]
    for Q in Qs:
        diff = P.pontryagin_difference(Q)
        if diff.is_empty():
            continue
        c, r = diff.chebyshev_center()
        pts = [c] + ([] if r <= 1e-9 else list(sample_in(diff, rng, 20)))
        VQ = Q.vertices()
        for x in pts:
            assert P.contains(x + VQ, tol=1e-7).all()


@PROPS
@given(seed=st.integers(0, 2**32 - 1), dim=st.integers(2, 3))
def test_minkowski_then_pontryagin_contains_p(seed: int, dim: int):
    """(P ⊕ Q) ⊖ Q ⊇ P, and h_{P⊕Q} = h_P + h_Q."""
    rng = np.random.default_rng(seed)
    P = random_polytope(rng, dim, 7)
    Q = random_polytope(rng, dim, 5)
    S = P.minkowski_sum(Q)
    assert P.is_subset(S.pontryagin_difference(Q), tol=1e-6)
    d = rng.normal(size=(8, dim))
    np.testing.assert_allclose(S.support(d), np.asarray(P.support(d)) + np.asarray(Q.support(d)),
                               rtol=1e-7, atol=1e-7)


@PROPS
@given(seed=st.integers(0, 2**32 - 1), dim=st.integers(2, 4))
def test_remove_redundant_never_changes_the_set(seed: int, dim: int):
    """Random polytope plus random (some redundant, some cutting) rows: same set after pruning."""
    rng = np.random.default_rng(seed)
    P = random_polytope(rng, dim, 9)
    G = rng.normal(size=(12, dim))
    c, _ = P.chebyshev_center()
    g = G @ c + rng.uniform(0.2, 3.0, 12)
    Q = P.intersect(Polytope(G, g))
    R = Q.remove_redundant()
    assert R.n_rows <= Q.n_rows
    assert R.equals(Q, tol=1e-7)  # by LP
    box = Q.bounding_box()
    pts = rng.uniform(box.lower - 0.5, box.upper + 0.5, size=(400, dim))
    inside_Q = Q.contains(pts)
    inside_R = R.contains(pts)
    # Disagreement only within tolerance of the boundary.
    slack = np.max(pts @ Q.F.T - Q.h, axis=1)
    assert np.all((inside_Q == inside_R) | (np.abs(slack) < 1e-6))


@PROPS
@given(seed=st.integers(0, 2**32 - 1))
def test_projection_matches_vertex_hull(seed: int):
    rng = np.random.default_rng(seed)
    P = random_polytope(rng, 3, 10)
    M = rng.normal(size=(2, 3))
    assert P.linear_map(M).equals(Polytope.from_vertices(P.vertices() @ M.T), tol=1e-6)


# --------------------------------------------------------------------------- warm-started LPs


@pytest.mark.parametrize("use_highspy", [True, False])
def test_incremental_lp_matches_cold_lps(use_highspy: bool):
    """One warm-started model gives the values and statuses of a fresh linprog per LP."""
    from lbmpc.sets import IncrementalLP, lp_max

    rng = np.random.default_rng(3)
    for dim in (2, 3, 5):
        P = random_polytope(rng, dim, n_points=30)
        F, h = np.asarray(P.F), np.asarray(P.h)
        half = F.shape[0] // 2
        lp = IncrementalLP(dim, use_highspy=use_highspy)
        assert lp.maximize(np.zeros(dim))[0] == "optimal"  # no rows: R^n
        assert lp.maximize(np.ones(dim))[0] == "unbounded"
        lp.add_rows(F[:half], h[:half])
        lp.add_rows(F[half:], h[half:])
        assert lp.n_rows == F.shape[0]
        for c in rng.normal(size=(20, dim)):
            st_ref, v_ref, _ = lp_max(c, F, h)
            st, v, x = lp.maximize(c)
            assert st == st_ref == "optimal"
            assert v == pytest.approx(v_ref, abs=1e-9)
            assert x is not None and np.all(F @ x <= h + 1e-9) and c @ x == pytest.approx(v, abs=1e-9)
        # Relaxing a row (h = +inf) removes it; restoring it gives the old values back.
        c = F[0]
        lp.set_rhs(0, np.inf)
        st_ref, v_ref, _ = lp_max(c, F[1:], h[1:])
        st, v, _ = lp.maximize(c)
        assert st == st_ref and (st == "unbounded" or v == pytest.approx(v_ref, abs=1e-9))
        lp.set_rhs(0, float(h[0]))
        assert lp.maximize(c)[1] == pytest.approx(h[0], abs=1e-9)
        # Cutting the set empty is reported as such.
        lp.add_rows(-F[:1], -(h[:1] + 1.0))
        assert lp.maximize(c)[0] == "infeasible"
    # Unbounded sets.
    lp = IncrementalLP(2, use_highspy=use_highspy)
    lp.add_rows(np.array([[-1.0, 0.0], [0.0, -1.0]]), np.zeros(2))
    assert lp.maximize(np.array([1.0, 0.0]))[0] == "unbounded"
    st, v, _ = lp.maximize(np.array([-1.0, -2.0]))
    assert st == "optimal" and v == pytest.approx(0.0, abs=1e-12)

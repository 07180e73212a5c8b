"""Tests of the affine oracle (paper eq. 5, 17, 24) and the quadrotor pattern."""

from __future__ import annotations

import numpy as np
import pytest

from lbmpc.learning.oracle import AffineOracle, OracleEntry, OracleParameter
from lbmpc.quadrotor import nominal_model
from lbmpc.quadrotor.learning import quadrotor_oracle


@pytest.fixture(scope="module")
def oracle() -> AffineOracle:
    return quadrotor_oracle()


def small_oracle() -> AffineOracle:
    """Two states, one input; one parameter moves two entries with different scales."""
    return AffineOracle(2, 1, (
        OracleParameter("a", (OracleEntry("F", 0, 1), OracleEntry("z", 1, 0, 2.0)), -1, 1),
        OracleParameter("b", (OracleEntry("H", 1, 0, -0.5),), 0.0, 3.0),
    ))


def test_matrices_small() -> None:
    o = small_oracle()
    F, H, z = o.matrices([0.5, 2.0])
    np.testing.assert_array_equal(F, [[0, 0.5], [0, 0]])
    np.testing.assert_array_equal(H, [[0], [-1.0]])
    np.testing.assert_array_equal(z, [0, 1.0])
    assert o.names == ("a", "b") and o.n_params == 2
    np.testing.assert_array_equal(o.F_mask, [[False, True], [False, False]])
    np.testing.assert_array_equal(o.z_mask, [False, True])


def test_matrices_linear_in_beta(oracle: AffineOracle) -> None:
    rng = np.random.default_rng(0)
    b1, b2 = rng.standard_normal(12), rng.standard_normal(12)
    lhs = oracle.matrices(2.0 * b1 - 3.0 * b2)
    for full, m1, m2 in zip(lhs, oracle.matrices(b1), oracle.matrices(b2), strict=True):
        np.testing.assert_allclose(full, 2.0 * m1 - 3.0 * m2, atol=1e-15)
    for part in oracle.matrices(oracle.zero()):
        assert not part.any()


def test_jacobian_equals_finite_differences(oracle: AffineOracle) -> None:
    rng = np.random.default_rng(1)
    x, u, beta = rng.standard_normal(10), rng.standard_normal(3), rng.standard_normal(12)
    M = oracle.jacobian(x, u)
    assert M.shape == (10, 12)
    h = 1e-6
    fd = np.column_stack([
        (oracle.evaluate(x, u, beta + h * e) - oracle.evaluate(x, u, beta - h * e)) / (2 * h)
        for e in np.eye(12)
    ])
    np.testing.assert_allclose(M, fd, atol=1e-8)
    F, H, z = oracle.matrices(beta)
    np.testing.assert_allclose(M @ beta, F @ x + H @ u + z, atol=1e-14)


def test_quadrotor_pattern_bounds_equal_facts(oracle: AffineOracle) -> None:
    lo, hi = oracle.beta_min, oracle.beta_max
    # β1–β6: ±5% of A[4,3], A[4,4], B[4,1] (and axis 2), facts: ±0.0899, ±0.0488, ±0.0496.
    np.testing.assert_allclose(hi[:6], [0.0899, 0.0488, 0.0496] * 2, atol=5e-5)
    np.testing.assert_allclose(lo[:6], -hi[:6])
    # β7: −1.5% … +15% of B[10,3] = 0.0175.
    assert lo[6] == pytest.approx(-2.625e-4) and hi[6] == pytest.approx(2.625e-3)
    np.testing.assert_allclose(hi[7:], [0.025, 0.025, 0.025, 0.025, 3.125e-4])
    np.testing.assert_allclose(lo[7:], -hi[7:])
    # Placement (0-based): the 1-based entries A[4,3], A[4,4], B[4,1], A[8,7], A[8,8],
    # B[8,2], B[10,3], then z on ẋ1, axis-1 second attitude state, ẋ2, axis-2, ẋ3.
    F, H, z = oracle.matrices(np.arange(1.0, 13.0))
    assert F[3, 2] == 1 and F[3, 3] == 2 and H[3, 0] == 3
    assert F[7, 6] == 4 and F[7, 7] == 5 and H[7, 1] == 6 and H[9, 2] == 7
    np.testing.assert_array_equal(np.flatnonzero(z), [1, 3, 5, 7, 9])
    np.testing.assert_array_equal(z[[1, 3, 5, 7, 9]], [8, 9, 10, 11, 12])
    assert np.count_nonzero(F) == 4 and np.count_nonzero(H) == 3
    # The nominal entries the bounds are derived from.
    mdl = nominal_model()
    assert mdl.A[3, 2] == pytest.approx(-1.7976) and mdl.B[9, 2] == pytest.approx(0.0175)


def test_clip_zero_contains_vertices(oracle: AffineOracle) -> None:
    big = np.full(12, 10.0)
    np.testing.assert_array_equal(oracle.clip(big), oracle.beta_max)
    np.testing.assert_array_equal(oracle.clip(-big), oracle.beta_min)
    assert oracle.contains(oracle.zero()) and not oracle.contains(big)
    V = oracle.vertices()
    assert V.shape == (4096, 12)
    assert np.all((oracle.beta_min == V) | (oracle.beta_max == V))
    assert len({tuple(v) for v in V}) == 4096


def test_arrays_read_only(oracle: AffineOracle) -> None:
    with pytest.raises(ValueError):
        oracle.beta_max[0] = 1.0
    with pytest.raises(AttributeError):
        oracle.n_states = 3  # type: ignore[misc]


@pytest.mark.parametrize(
    ("params", "match"),
    [
        ((OracleParameter("a", (OracleEntry("F", 2, 0),), -1, 1),), "row 2 out of range"),
        ((OracleParameter("a", (OracleEntry("H", 0, 1),), -1, 1),), "column 1 of H"),
        ((OracleParameter("a", (OracleEntry("z", 0, 1),), -1, 1),), "column 1 of z"),
        ((OracleParameter("a", (OracleEntry("Q", 0, 0),), -1, 1),), "target must be"),  # type: ignore[arg-type]
        ((OracleParameter("a", (OracleEntry("F", 0, 0, 0.0),), -1, 1),), "scale"),
        ((OracleParameter("a", (OracleEntry("F", 0, 0),), 1, -1),), "lower <= upper"),
        ((OracleParameter("a", (OracleEntry("F", 0, 0),), -np.inf, 1),), "finite"),
        ((OracleParameter("a", (), -1, 1),), "moves no entry"),
        ((OracleParameter("a", (OracleEntry("F", 0, 0),), -1, 1),
          OracleParameter("a", (OracleEntry("F", 1, 1),), -1, 1)), "unique"),
        ((OracleParameter("", (OracleEntry("F", 0, 0),), -1, 1),), "non-empty name"),
    ],
)
def test_validation(params: tuple, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        AffineOracle(2, 1, params)


def test_an_oracle_without_parameters_is_zero() -> None:
    """No parameters: F = H = z = 0, nothing to learn (the linear-MPC oracle)."""
    o = AffineOracle(2, 1, [])
    assert o.n_params == 0 and o.names == ()
    F, H, z = o.matrices([])
    assert not (F.any() or H.any() or z.any()) and F.shape == (2, 2) and H.shape == (2, 1)
    assert o.jacobian([1.0, 2.0], [3.0]).shape == (2, 0)
    with pytest.raises(TypeError, match="OracleParameter"):
        AffineOracle(2, 1, ["beta1"])  # type: ignore[list-item]


def test_bounds_need_not_contain_zero() -> None:
    o = AffineOracle(1, 0, (OracleParameter("a", (OracleEntry("z", 0),), 0.5, 1.0),))
    np.testing.assert_array_equal(o.clip([0.0]), [0.5])


def test_shape_errors(oracle: AffineOracle) -> None:
    with pytest.raises(ValueError, match=r"beta must have shape \(12,\), got \(11,\)"):
        oracle.matrices(np.zeros(11))
    with pytest.raises(ValueError, match=r"x must have shape \(10,\)"):
        oracle.jacobian(np.zeros(9), np.zeros(3))
    with pytest.raises(ValueError, match=r"u must have shape \(3,\)"):
        oracle.jacobian(np.zeros(10), np.zeros(2))
    with pytest.raises(ValueError, match="B must have shape"):
        quadrotor_oracle(np.eye(10), np.zeros((10, 2)))

"""The quadrotor's numbers reproduce the reference values of docs/quadrotor-numbers.md."""

import numpy as np
import pytest

from lbmpc import quadrotor as q


def test_nominal_matrices_as_in_facts():
    m = q.nominal_model()
    assert (m.A.shape, m.B.shape, m.C.shape, m.k.shape) == ((10, 10), (10, 3), (5, 10), (10,))
    np.testing.assert_array_equal(m.A[0:4, 0:4], q.A_LATERAL)
    np.testing.assert_array_equal(m.A[4:8, 4:8], q.A_LATERAL)
    np.testing.assert_allclose(m.B[8:10, 2], [2.1875e-4, 0.0175], rtol=1e-12)
    np.testing.assert_allclose(m.k[8:10], [-3.065625e-3, -0.24525], rtol=1e-12)
    assert m.A[3, 2] == -1.7976 and m.B[3, 0] == 0.9921
    # C selects (x1, θ1, x2, θ2, x3).
    np.testing.assert_array_equal(np.argmax(m.C, axis=1), [0, 2, 4, 6, 8])
    assert m.dt == 0.025 and q.HORIZON == 15


def test_hover_thrust():
    assert pytest.approx(14.014, abs=5e-4) == q.HOVER_THRUST
    np.testing.assert_allclose(q.steady_state().u0, [0, 0, q.HOVER_THRUST], atol=1e-9)


def test_gain_reference_values():
    g = q.gains()
    m = q.nominal_model()
    np.testing.assert_allclose(g.K[0, 0:4], [-1.4939, -1.0482, -0.3444, -0.1101], atol=1e-4)
    np.testing.assert_allclose(g.K[2, 8:10], [-4.8305, -3.8689], atol=1e-4)
    np.testing.assert_allclose(g.K_bar[0, 0:4], [-0.4352, -0.4860, -0.1164, -0.0537], atol=1e-4)
    np.testing.assert_allclose(g.K_bar[2, 8:10], [-1.3893, -2.0164], atol=1e-4)
    assert np.max(np.abs(np.linalg.eigvals(m.A + m.B @ g.K))) == pytest.approx(0.9661, abs=1e-4)
    assert np.max(np.abs(np.linalg.eigvals(m.A + m.B @ g.K_bar))) == pytest.approx(0.9824, abs=1e-4)
    lat = [561.30, 99.057, 20.614, 0.9150]
    np.testing.assert_allclose(np.diag(g.P), lat + lat + [640.74, 180.72], rtol=2e-4)
    # Axes decouple: no gain from one axis's states to another axis's input.
    assert np.all(g.K[0, 4:] == 0) and np.all(g.K[2, :8] == 0)


def test_steady_state_is_three_dimensional_and_theta_is_position():
    ss = q.steady_state()
    assert ss.n_theta == 3
    m = q.nominal_model()
    theta = np.array([0.4, -1.2, 0.8])
    xs, us = ss.x_s(theta), ss.u_s(theta)
    np.testing.assert_allclose(m.A @ xs + m.B @ us + m.k, xs, atol=1e-12)
    np.testing.assert_allclose(xs[[0, 4, 8]], theta, atol=1e-12)
    np.testing.assert_allclose(ss.x0, 0, atol=1e-12)


def test_observer_gain_facts():
    L = q.observer_gain_quadrotor()
    m = q.nominal_model()
    np.testing.assert_allclose(L[8:10, 4], [0.3, 7.3], atol=1e-9)
    eig = np.sort_complex(np.linalg.eigvals(m.A - L @ m.C))
    expected = np.sort_complex(np.array([0.25, 0.25, 0.4, 0.4] * 2 + [0.85 + 0.4j, 0.85 - 0.4j]))
    np.testing.assert_allclose(eig, expected, atol=1e-6)


def test_constraint_sets_as_in_facts():
    assert q.X_LOWER[8] == 0.13 and q.X_UPPER[8] == 3.0
    assert q.U_UPPER[2] == 18.0 and q.U_LOWER[2] == 0.0
    assert q.U_UPPER[0] == pytest.approx(np.deg2rad(35))
    np.testing.assert_array_equal(q.D_BOUND[:4], [0.01, 0.1, 0.01, 0.1])
    np.testing.assert_array_equal(q.D_BOUND[8:], [0.01, 0.1])


def test_make_controller_rejects_unknown_kind():
    with pytest.raises(ValueError, match="kind must be one of"):
        q.make_controller("pid")


def test_decoupled_gains_equal_full_dare():
    from lbmpc.model import dlqr_paper

    m = q.nominal_model()
    K, P = dlqr_paper(m.A, m.B, q.Q, q.MULT_PREDICTION * q.R)
    np.testing.assert_allclose(q.gains().K, K, atol=1e-9)
    np.testing.assert_allclose(q.gains().P, P, rtol=1e-9, atol=1e-7)

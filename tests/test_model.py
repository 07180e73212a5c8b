"""LinearAffineModel, ZOH discretisation, steady states (eq. 6) and LQR (eq. 16)."""

import numpy as np
import pytest
import scipy.linalg as sla

from lbmpc.model import (
    LinearAffineModel,
    SteadyStateError,
    dlqr,
    dlqr_paper,
    steady_state_parametrization,
    zoh_discretize,
)


def double_integrator(dt=0.1):
    A = np.array([[1.0, dt], [0.0, 1.0]])
    B = np.array([[dt**2 / 2], [dt]])
    return LinearAffineModel(A, B, np.array([[1.0, 0.0]]), np.zeros(2), dt)


def test_shape_errors_name_argument_and_shapes():
    A = np.eye(10)
    with pytest.raises(ValueError, match=r"B must have shape \(10, m\), got \(9, 2\): one row per state"):
        LinearAffineModel(A, np.zeros((9, 2)), np.zeros((5, 10)), np.zeros(10), 0.025)
    with pytest.raises(ValueError, match=r"k must have shape \(10,\), got \(9,\)"):
        LinearAffineModel(A, np.zeros((10, 3)), np.zeros((5, 10)), np.zeros(9), 0.025)
    with pytest.raises(ValueError, match=r"C must have shape \(p, 10\), got \(5, 9\): one column per state"):
        LinearAffineModel(A, np.zeros((10, 3)), np.zeros((5, 9)), np.zeros(10), 0.025)
    with pytest.raises(ValueError, match="A must be finite"):
        bad = A.copy()
        bad[0, 0] = np.nan
        LinearAffineModel(bad, np.zeros((10, 3)), np.zeros((5, 10)), np.zeros(10), 0.025)
    with pytest.raises(ValueError, match="dt must be finite and > 0"):
        LinearAffineModel(A, np.zeros((10, 3)), np.zeros((5, 10)), np.zeros(10), 0.0)


def test_model_is_immutable_value():
    m = double_integrator()
    with pytest.raises(ValueError):
        m.A[0, 0] = 2.0
    with pytest.raises(AttributeError):
        m.dt = 1.0  # type: ignore[misc]
    np.testing.assert_allclose(m.step([1.0, 2.0], [3.0]), m.A @ [1, 2] + m.B @ [3])


def test_zoh_matches_closed_form_double_integrator_with_gravity():
    # ẍ = u − g: exact ZOH gives x+ = x + dt v + dt²/2 (u − g), v+ = v + dt (u − g).
    dt, g = 0.025, 9.81
    Ad, Bd, kd = zoh_discretize([[0, 1], [0, 0]], [[0], [1]], [0, -g], dt)
    np.testing.assert_allclose(Ad, [[1, dt], [0, 1]], atol=1e-14)
    np.testing.assert_allclose(Bd, [[dt**2 / 2], [dt]], atol=1e-14)
    np.testing.assert_allclose(kd, [-g * dt**2 / 2, -g * dt], atol=1e-14)


def test_zoh_affine_term_matches_integral_for_stable_system():
    rng = np.random.default_rng(0)
    Ac = rng.normal(size=(3, 3)) - 3 * np.eye(3)
    Bc = rng.normal(size=(3, 2))
    kc = rng.normal(size=3)
    dt = 0.1
    Ad, Bd, kd = zoh_discretize(Ac, Bc, kc, dt)
    np.testing.assert_allclose(Ad, sla.expm(Ac * dt), rtol=1e-12)
    integral = np.linalg.solve(Ac, Ad - np.eye(3))  # ∫ e^{As} ds for invertible A
    np.testing.assert_allclose(Bd, integral @ Bc, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(kd, integral @ kc, rtol=1e-10, atol=1e-12)


def test_from_continuous_builds_discrete_model():
    m = LinearAffineModel.from_continuous([[0, 1], [0, 0]], [[0], [1]], [[1, 0]], [0, -1], 0.5)
    assert m.dt == 0.5
    np.testing.assert_allclose(m.k, [-0.125, -0.5])


def test_steady_state_solves_eq6_for_random_thetas():
    dt = 0.1
    A = np.array([[1.0, dt], [0.0, 0.9]])
    B = np.array([[0.0], [dt]])
    model = LinearAffineModel(A, B, np.array([[1.0, 0.0]]), np.array([0.0, -0.2]), dt)
    ss = steady_state_parametrization(model)
    assert ss.n_theta == 1
    for theta in np.linspace(-3, 3, 7):
        xs, us, ys = ss.x_s([theta]), ss.u_s([theta]), ss.y_s([theta])
        np.testing.assert_allclose(A @ xs + B @ us + model.k, xs, atol=1e-12)
        np.testing.assert_allclose(model.C @ xs, ys, atol=1e-12)
    ss2 = steady_state_parametrization(model, theta_outputs=[0])
    np.testing.assert_allclose(ss2.y_s([1.7]), [1.7], atol=1e-12)


def test_steady_state_error_when_eq6_has_no_solution():
    # x+ = x + 1 (no input): no steady state exists.
    model = LinearAffineModel([[1.0]], [[0.0]], [[1.0]], [1.0], 1.0)
    with pytest.raises(SteadyStateError, match="no solution"):
        steady_state_parametrization(model)


def test_steady_state_bad_theta_outputs():
    with pytest.raises(SteadyStateError, match="must have 1 entries"):
        steady_state_parametrization(double_integrator(), theta_outputs=[0, 0])


def test_dlqr_satisfies_eq16_and_is_stabilising():
    rng = np.random.default_rng(1)
    for _ in range(5):
        A = rng.normal(size=(4, 4))
        B = rng.normal(size=(4, 2))
        Q = np.diag(rng.uniform(0.1, 2, 4))
        R = np.diag(rng.uniform(0.1, 2, 2))
        K, P = dlqr_paper(A, B, Q, R)
        Acl = A + B @ K
        np.testing.assert_allclose(Acl.T @ P @ Acl - P, -(Q + K.T @ R @ K), atol=1e-8)
        assert np.max(np.abs(np.linalg.eigvals(Acl))) < 1


def test_dlqr_scalar_reference_value():
    # x+ = x + u, Q = R = 1: P = (1 + √5)/2, K = −P/(1+P).
    K, P = dlqr_paper([[1.0]], [[1.0]], [[1.0]], [[1.0]])
    p = (1 + np.sqrt(5)) / 2
    np.testing.assert_allclose(P, [[p]])
    np.testing.assert_allclose(K, [[-p / (1 + p)]])
    # python-control's sign: u = −K x, the same K negated (exactly), S = P, E = eig(A − BK).
    Kc, S, E = dlqr([[1.0]], [[1.0]], [[1.0]], [[1.0]])
    np.testing.assert_array_equal(Kc, -K)
    np.testing.assert_array_equal(S, P)
    np.testing.assert_allclose(E, [1 - p / (1 + p)])


def test_dlqr_takes_a_model_as_control_dlqr_takes_a_system():
    """Regression: ``lbmpc.dlqr(sys, Q, R)``, python-control's call form, was a TypeError."""
    import lbmpc

    model = double_integrator()
    Q, R, N = np.diag([10.0, 1.0]), np.array([[0.5]]), np.array([[0.01], [0.02]])
    for got, want in ((lbmpc.dlqr(model, Q, R), dlqr(model.A, model.B, Q, R)),
                      (dlqr(model, Q, R, N), dlqr(model.A, model.B, Q, R, N)),
                      (dlqr(model, Q=Q, R=R), dlqr(A=model.A, B=model.B, Q=Q, R=R)),
                      (dlqr(sys=model, Q=Q, R=R), dlqr(model.A, model.B, Q, R))):
        for a, b in zip(got, want, strict=True):
            np.testing.assert_array_equal(a, b)


def test_dlqr_takes_a_python_control_statespace():
    ct = pytest.importorskip("control")
    model = double_integrator()
    Q, R = np.diag([10.0, 1.0]), np.array([[0.5]])
    sys = ct.ss(model.A, model.B, model.C, np.zeros((1, 1)), 0.1)
    K, S, E = dlqr(sys, Q, R)
    Kc, Sc, Ec = ct.dlqr(sys, Q, R)
    np.testing.assert_allclose(K, Kc, rtol=1e-10)
    np.testing.assert_allclose(S, Sc, rtol=1e-10)
    np.testing.assert_allclose(np.sort_complex(E), np.sort_complex(Ec), atol=1e-12)
    np.testing.assert_array_equal(K, dlqr(model.A, model.B, Q, R)[0])
    with pytest.raises(ValueError, match=r"dlqr\(sys, Q, R\): sys is a continuous-time system"):
        dlqr(ct.ss(model.A, model.B, model.C, np.zeros((1, 1))), Q, R)  # dt = 0
    with pytest.raises(TypeError, match=r"first argument must be the matrix A .* got TransferFunction"):
        dlqr(ct.tf([1.0], [1.0, 0.5], 0.1), np.eye(1), np.eye(1))


def test_dlqr_wrong_input_names_the_argument():
    model = double_integrator()
    Q, R = np.eye(2), np.eye(1)
    with pytest.raises(TypeError, match=r"first argument must be the matrix A .* got str"):
        dlqr("model", Q, R)
    with pytest.raises(TypeError, match=r"sys must be a discrete-time state-space system .* got ndarray"):
        dlqr(sys=np.eye(2), Q=Q, R=R)
    with pytest.raises(TypeError, match=r"dlqr\(sys, Q, R\[, N\]\) is missing R"):
        dlqr(model, Q)
    with pytest.raises(TypeError, match=r"dlqr\(A, B, Q, R\[, N\]\) is missing R"):
        dlqr(model.A, model.B, Q)
    with pytest.raises(TypeError, match="takes at most 4 arguments, got 5"):
        dlqr(model, Q, R, None, 1)
    with pytest.raises(TypeError, match="unexpected keyword argument 'method'"):
        dlqr(model, Q, R, method="scipy")
    with pytest.raises(ValueError, match=r"Q must have shape \(2, 2\), got \(3, 3\)"):
        dlqr(model, np.eye(3), R)


def _mixed_call_forms():
    model = double_integrator()
    A, B, Q, R = model.A, model.B, np.eye(2), np.eye(1)
    return model, [
        # A system and its B: the weights shift by one (it said "Q must have shape (2, 2)").
        (lambda: dlqr(model, B, Q, R),
         r"dlqr\(sys, Q, R\[, N\]\): the second argument is the state weight Q, shape \(2, 2\), "
         r"got an array of shape \(2, 1\), the shape of sys.B: .* leave B out"),
        (lambda: dlqr(model, B=B, Q=Q, R=R),
         r"dlqr\(sys, Q, R\[, N\]\): B must not be given with a system: sys \(LinearAffineModel\) "
         r"supplies A and B"),
        (lambda: dlqr(model, Q, R, A=A), r"A must not be given with a system"),
        # sys and the matrices together (it said "unexpected keyword argument 'A'").
        (lambda: dlqr(sys=model, A=A, B=B, Q=Q, R=R),
         r"dlqr takes either sys .* or A and B .*, not both: got sys, A and B"),
        (lambda: dlqr(A, B, Q=Q, R=R, sys=model),  # it said "multiple values for 'Q'"
         r"sys was given as a keyword and the first positional argument is an array of "
         r"shape \(2, 2\), not a system"),
        # A system where a matrix goes (it said "B must be a real numeric array").
        (lambda: dlqr(A=model, B=B, Q=Q, R=R),
         r"dlqr: A must be the state matrix, got a state-space system \(LinearAffineModel\); "
         r"pass a system as sys"),
        (lambda: dlqr(A, model, Q, R),
         r"dlqr\(A, B, Q, R\[, N\]\): B must be the input matrix, shape \(2, m\), got a "
         r"state-space system \(LinearAffineModel\); a system goes first, alone"),
        (lambda: dlqr(model, model, R),
         r"dlqr\(sys, Q, R\[, N\]\): Q must be the state weight, a matrix of shape \(2, 2\), "
         r"got a state-space system"),
        (lambda: dlqr(model, Q, R, model), r"N must be the cross weight, a matrix of shape \(2, 1\)"),
        # Missing arguments say what was given and the other form.
        (lambda: dlqr(A, Q, R), r"dlqr\(A, B, Q, R\[, N\]\) is missing R \(given: A, B, Q\)"),
        (lambda: dlqr(Q=Q, R=R),
         r"is missing A, B \(given: Q, R\); or pass a system instead of A and B: dlqr\(sys, Q, R"),
    ]


def test_dlqr_mixed_call_forms_name_the_argument_and_what_was_expected():
    """Regression: a mixture of dlqr(sys, Q, R) and dlqr(A, B, Q, R) was reported as a bad
    weight shape, an unexpected keyword or a duplicate Q."""
    _model, cases = _mixed_call_forms()
    for call, message in cases:
        with pytest.raises(TypeError, match=message):
            call()


def test_dlqr_q_equal_to_a_square_b_is_a_weight():
    """With n = m, B and Q have one shape: a Q equal to B (both I) is a legitimate call."""
    model = LinearAffineModel(0.9 * np.eye(2), np.eye(2), np.eye(2))
    K, _, _ = dlqr(model, np.eye(2), np.eye(2))
    np.testing.assert_array_equal(K, dlqr(model.A, model.B, np.eye(2), np.eye(2))[0])


def test_dlqr_rejects_bad_weights():
    with pytest.raises(ValueError, match="R must be symmetric positive definite"):
        dlqr_paper(np.eye(2), np.eye(2), np.eye(2), np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"Q must have shape \(2, 2\)"):
        dlqr(np.eye(2), np.eye(2), np.eye(3), np.eye(2))

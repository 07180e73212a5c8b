"""Tests of the dual EKF (paper eq. 19–25), its tuning and the V-A / V-B checks."""

from __future__ import annotations

import numpy as np
import pytest

from lbmpc.learning.dual_ekf import (
    DEFAULT_DELTA,
    DualEKF,
    EKFTuning,
    MeasurementScreen,
    check_observer_stability,
    joint_observability,
    observer_gain,
)
from lbmpc.learning.oracle import AffineOracle, OracleEntry, OracleParameter
from lbmpc.model import LinearAffineModel, dlqr_paper
from lbmpc.quadrotor import (
    HOVER_THRUST,
    MULT_PREDICTION,
    Q,
    R,
    nominal_model,
    observer_gain_quadrotor,
)
from lbmpc.quadrotor.learning import quadrotor_ekf_tuning, quadrotor_oracle

MODEL = nominal_model()
ORACLE = quadrotor_oracle()
K_HAT = observer_gain_quadrotor()
U_HOVER = np.array([0.0, 0.0, HOVER_THRUST])
#: No gate: the tests of the equations use innovations far beyond any realistic one.
NO_GATE = MeasurementScreen(gate_sigma=np.inf, reinit_after=0)


def exciting_inputs(n_steps: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return U_HOVER + np.array([0.1, 0.1, 1.0]) * rng.standard_normal((n_steps, 3))


def simulate(ekf: DualEKF, beta_true: np.ndarray, n_steps: int, noise: float,
             seed: int = 2) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Closed loop (LQR on x̂ plus white excitation) on the model with the true β.

    Returns the β estimates, the state estimation errors and the true states.
    """
    rng = np.random.default_rng(seed)
    K, _ = dlqr_paper(MODEL.A, MODEL.B, Q, MULT_PREDICTION * R)
    F, H, z = ORACLE.matrices(beta_true)
    x = np.zeros(10)
    x[8] = 1.0
    ref = x.copy()
    ekf.reset(x)
    betas, errs, xs = [], [], []
    for _ in range(n_steps):
        u = U_HOVER + K @ (ekf.x_hat - ref) + np.array([0.2, 0.2, 2.0]) * rng.standard_normal(3)
        y = MODEL.C @ x + noise * rng.standard_normal(5)
        ekf.update(y, u)
        x = (MODEL.A + F) @ x + (MODEL.B + H) @ u + MODEL.k + z
        betas.append(ekf.beta)
        errs.append(ekf.x_hat - x)
        xs.append(x)
    return np.array(betas), np.array(errs), np.array(xs)


def beta_true() -> np.ndarray:
    rng = np.random.default_rng(1)
    return 0.6 * rng.uniform(ORACLE.beta_min, ORACLE.beta_max)


def learning_tuning() -> EKFTuning:
    """A faster-learning tuning than the paper's (P3 in squared units of the bounds)."""
    P3 = np.diag((0.25 * ORACLE.beta_max) ** 2)
    return EKFTuning(Xi=1e-5 * np.eye(5), P2_0=np.zeros((10, 12)), P3_0=P3,
                     Upsilon=1e-4 * P3, delta=DEFAULT_DELTA)


# ------------------------------------------------------------------------- tuning
def test_quadrotor_tuning_values() -> None:
    t = quadrotor_ekf_tuning()
    np.testing.assert_array_equal(np.diag(t.Xi), [0.01, 0.01, 0.01, 0.01, 0.0075])
    assert not t.P2_0.any() and t.P2_0.shape == (10, 12)
    w = 0.001 * np.array([2, 4, 2, 2, 4, 2, 10, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3])
    bmax = np.array([0.08988, 0.048835, 0.049605] * 2 + [2.625e-3] + [0.025] * 4 + [3.125e-4])
    np.testing.assert_allclose(np.diag(t.P3_0), w * bmax, rtol=1e-12)
    np.testing.assert_allclose(t.Upsilon, 0.1 * t.P3_0)
    assert t.delta == DEFAULT_DELTA
    with pytest.raises(ValueError):
        t.P3_0[0, 0] = 1.0


def test_tuning_validation() -> None:
    P = np.eye(2)
    with pytest.raises(ValueError, match="Xi must be positive definite"):
        EKFTuning(np.zeros((2, 2)), np.zeros((3, 2)), P, P)
    with pytest.raises(ValueError, match="P3_0 must be symmetric"):
        EKFTuning(P, np.zeros((3, 2)), np.array([[1.0, 1.0], [0.0, 1.0]]), P)
    with pytest.raises(ValueError, match="delta must be finite and > 0"):
        EKFTuning(P, np.zeros((3, 2)), P, P, delta=0.0)
    with pytest.raises(ValueError, match=r"Upsilon must have shape \(2, 2\)"):
        EKFTuning(P, np.zeros((3, 2)), P, np.eye(3))


# --------------------------------------------------------------- K̂ and stability
def test_observer_gain_values() -> None:
    Kz = K_HAT[8:10, 4]
    np.testing.assert_allclose(Kz, [0.3, 7.3], atol=1e-12)
    lam = np.sort_complex(np.linalg.eigvals(MODEL.A - K_HAT @ MODEL.C))
    want = np.sort_complex(np.array([0.25, 0.25, 0.4, 0.4] * 2 + [0.85 + 0.4j, 0.85 - 0.4j]))
    np.testing.assert_allclose(lam, want, atol=1e-6)
    # The helper on the vertical pair directly.
    Kv = observer_gain(MODEL.A[8:, 8:], MODEL.C[4:, 8:], [0.85 + 0.4j, 0.85 - 0.4j])
    np.testing.assert_allclose(Kv[:, 0], [0.3, 7.3], atol=1e-12)


def test_observer_stability_on_the_box() -> None:
    res = check_observer_stability(MODEL, ORACLE, K_HAT)
    assert res.nominal_radius == pytest.approx(abs(0.85 + 0.4j))
    assert res.stable and res.max_vertex_radius < 1 and res.max_sampled_radius < 1
    # The lateral blocks (coupled to F) stay well inside; the vertical block is untouched.
    assert res.block_states == ((0, 1, 2, 3), (4, 5, 6, 7), (8, 9))
    assert max(res.block_max_radii[:2]) < 0.6
    assert res.block_max_radii[2] == pytest.approx(res.nominal_radius)
    # Bauer–Fike holds but is loose here: κ(V) of the lateral blocks is large.
    assert res.bauer_fike_bound >= res.max_vertex_radius
    assert res.certified == (res.bauer_fike_bound < 1)
    assert res.max_F_norm > 0


def test_observer_stability_detects_instability() -> None:
    bad = AffineOracle(10, 3, (OracleParameter("a", (OracleEntry("F", 9, 9),), -0.1, 0.5),))
    res = check_observer_stability(MODEL, bad, K_HAT)
    assert not res.stable and res.max_vertex_radius > 1
    np.testing.assert_array_equal(res.worst_vertex, [0.5])


# -------------------------------------------------------------- observability (V-A)
def test_quadrotor_pattern_jointly_observable_along_trajectory() -> None:
    rng = np.random.default_rng(3)
    rep = joint_observability(MODEL, ORACLE, 0.1 * rng.standard_normal(10),
                              exciting_inputs(60), 0.5 * ORACLE.beta_max)
    assert rep.rank == rep.n_augmented == 22 and rep.observable
    assert rep.state_identifiable.all() and rep.parameter_identifiable.all()
    assert rep.unidentifiable_parameters == ()


def test_hover_linearisation_loses_the_F_H_parameters() -> None:
    rep = joint_observability(MODEL, ORACLE, np.zeros(10), U_HOVER)
    assert not rep.observable and rep.rank == 15
    # At hover θ = 0, the second state = 0, pitch/roll = 0: the F/H regressors vanish,
    # and a constant thrust makes β7 and the ẋ3 offset β12 indistinguishable.
    assert set(rep.unidentifiable_parameters) == {f"beta{i}" for i in (1, 2, 3, 4, 5, 6, 7, 12)}
    assert rep.state_identifiable.all()


def test_dense_z_is_not_jointly_observable() -> None:
    dense = AffineOracle(10, 3, ORACLE.parameters[:7] + tuple(
        OracleParameter(f"beta{8 + i}", (OracleEntry("z", i),), -0.025, 0.025)
        for i in range(10)))
    rng = np.random.default_rng(3)
    rep = joint_observability(MODEL, dense, 0.1 * rng.standard_normal(10), exciting_inputs(60))
    assert rep.n_augmented == 27 and not rep.observable
    assert rep.rank <= 22  # at most one offset per measured output can be identified
    # Velocities and second attitude states are lost with the offsets of their rows.
    assert not rep.state_identifiable[[1, 3, 5, 7, 9]].any()
    assert rep.null_space.shape == (27, 27 - rep.rank)
    # z on the position rows x1, x2, x3 (beta8, beta12, beta16) is never identifiable.
    assert {"beta8", "beta12", "beta16"} <= set(rep.unidentifiable_parameters)


def test_rejected_alternative_placement() -> None:
    """The fifth offset on the x3 row (instead of ẋ3) is not identifiable."""
    x3_offset = OracleParameter("beta12", (OracleEntry("z", 8),), -3.125e-4, 3.125e-4)
    alt = AffineOracle(10, 3, (*ORACLE.parameters[:11], x3_offset))
    rng = np.random.default_rng(3)
    rep = joint_observability(MODEL, alt, 0.1 * rng.standard_normal(10), exciting_inputs(60))
    assert rep.rank == 21 and rep.unidentifiable_parameters == ("beta12",)
    assert not rep.state_identifiable[9]


# ---------------------------------------------------------------------- the filter
def test_one_step_matches_equations() -> None:
    """Eq. (19)–(25) written out by hand, all right-hand sides at step n."""
    t = quadrotor_ekf_tuning()
    rng = np.random.default_rng(5)
    P2 = 1e-3 * rng.standard_normal((10, 12))
    t2 = EKFTuning(t.Xi, P2, t.P3_0, t.Upsilon, t.delta)
    x0, b0 = rng.standard_normal(10), 0.3 * ORACLE.beta_max
    ekf = DualEKF(MODEL, ORACLE, K_HAT, t2, x_hat0=x0, beta0=b0, screen=NO_GATE)
    y, u = rng.standard_normal(5), U_HOVER + 0.1
    F, H, z = ORACLE.matrices(b0)
    C, Xi = MODEL.C, t.Xi
    zeta = y - C @ x0
    L = P2.T @ C.T @ np.linalg.inv(Xi)
    M = ORACLE.jacobian(x0, u)
    x1 = (MODEL.A + F) @ x0 + (MODEL.B + H) @ u + MODEL.k + z + K_HAT @ zeta
    P2_1 = (MODEL.A + F) @ P2 + M @ t.P3_0 - K_HAT @ Xi @ L.T
    P3_1 = t.P3_0 - L @ Xi @ L.T - t.delta * t.P3_0 @ t.P3_0.T + t.Upsilon
    b1 = np.clip(b0 + L @ zeta, ORACLE.beta_min, ORACLE.beta_max)
    xh, bh = ekf.update(y, u)
    np.testing.assert_allclose(xh, x1, atol=1e-12)
    np.testing.assert_allclose(bh, b1, atol=1e-15)
    np.testing.assert_allclose(ekf.P2, P2_1, atol=1e-14)
    if ekf.n_p3_repairs == 0:
        np.testing.assert_allclose(ekf.P3, 0.5 * (P3_1 + P3_1.T), atol=1e-15)
    assert ekf.last_clipped == bool(np.any(b1 != b0 + L @ zeta))


def test_converges_to_true_beta() -> None:
    bt = beta_true()
    ekf = DualEKF(MODEL, ORACLE, K_HAT, learning_tuning())
    betas, errs, _ = simulate(ekf, bt, 4000, noise=1e-3)
    width = ORACLE.beta_max - ORACLE.beta_min
    rel0 = np.abs(bt) / width  # error of the initial guess β = 0
    rel = np.abs(betas[-1] - bt) / width
    # Well-excited parameters converge to a few percent of their range.
    good = [1, 4, 5, 6, 7, 8, 9, 10]  # β2, β5, β6, β7, β8–β11 (0-based)
    assert np.all(rel[good] < 0.06), rel
    assert np.all(rel[good] < 0.5 * rel0[good] + 0.01)
    assert np.linalg.norm(rel) < 0.5 * np.linalg.norm(rel0)
    # The learned model tracks the true one: the state error ends small.
    assert np.max(np.abs(errs[-200:, [0, 2, 4, 6, 8]])) < 0.01


def test_paper_tuning_learns_thrust_and_stays_bounded_with_noise() -> None:
    bt = beta_true()
    ekf = DualEKF(MODEL, ORACLE, K_HAT, quadrotor_ekf_tuning())
    betas, errs, xs = simulate(ekf, bt, 3000, noise=0.03)
    assert np.all(np.isfinite(betas)) and np.all(np.isfinite(errs))
    assert np.all(betas >= ORACLE.beta_min) and np.all(betas <= ORACLE.beta_max)
    assert np.max(np.abs(errs)) < 5.0 and np.max(np.abs(xs[:, 8] - 1.0)) < 2.0
    # The ground-effect parameter β7 is learnt (to 15% of its range) even so.
    assert abs(betas[-1, 6] - bt[6]) < 0.15 * (ORACLE.beta_max[6] - ORACLE.beta_min[6])
    P3 = ekf.P3
    np.testing.assert_array_equal(P3, P3.T)
    assert np.linalg.eigvalsh(P3).min() >= 0


def test_inflated_upsilon_never_leaves_bounds() -> None:
    t = quadrotor_ekf_tuning()
    t_big = EKFTuning(t.Xi, t.P2_0, t.P3_0, 1e4 * t.Upsilon, t.delta)
    ekf = DualEKF(MODEL, ORACLE, K_HAT, t_big)
    betas, errs, _ = simulate(ekf, beta_true(), 1500, noise=0.03)
    assert np.all(betas >= ORACLE.beta_min) and np.all(betas <= ORACLE.beta_max)
    assert np.all(np.isfinite(errs))
    # Mis-learning drives parameters onto their bounds (paper VII), which bound() holds.
    on_bound = np.isclose(betas, ORACLE.beta_min) | np.isclose(betas, ORACLE.beta_max)
    assert on_bound.any()
    assert np.linalg.eigvalsh(ekf.P3).min() >= 0 and np.allclose(ekf.P3, ekf.P3.T)


def test_a_missing_channel_is_left_out_and_the_others_are_used() -> None:
    """A NaN on one channel drops that row of C from (19)–(25); all NaN: prediction only."""
    t = quadrotor_ekf_tuning()
    ekf = DualEKF(MODEL, ORACLE, K_HAT, t, x_hat0=np.ones(10), beta0=0.5 * ORACLE.beta_max,
                  screen=NO_GATE)
    ekf.update(np.zeros(5), U_HOVER)  # make P2 non-zero
    x, b, P2, P3 = ekf.x_hat, ekf.beta, ekf.P2, ekf.P3
    y = np.zeros(5)
    y[2] = np.nan
    xh, bh = ekf.update(y, U_HOVER)
    F, H, z = ORACLE.matrices(b)
    AF, BH, kz = MODEL.A + F, MODEL.B + H, MODEL.k + z
    keep = np.array([0, 1, 3, 4])
    Cs, Xs = MODEL.C[keep], t.Xi[np.ix_(keep, keep)]
    zeta = y[keep] - Cs @ x
    L = P2.T @ Cs.T @ np.linalg.inv(Xs)
    np.testing.assert_allclose(xh, AF @ x + BH @ U_HOVER + kz + K_HAT[:, keep] @ zeta,
                               atol=1e-12)
    np.testing.assert_allclose(bh, np.clip(b + L @ zeta, ORACLE.beta_min, ORACLE.beta_max),
                               atol=1e-15)
    np.testing.assert_allclose(ekf.P2, AF @ P2 + ORACLE.jacobian(x, U_HOVER) @ P3
                               - K_HAT[:, keep] @ Xs @ L.T, atol=1e-14)
    assert ekf.last_rejected and ekf.n_rejected == 1 and ekf.last_n_rejected == 1
    assert ekf.last_status == ("accepted", "accepted", "missing", "accepted", "accepted")
    assert "x2" not in ekf.last_message and "y2 missing" in ekf.last_message
    # Nothing usable: a prediction only.
    x, b, P2, P3 = ekf.x_hat, ekf.beta, ekf.P2, ekf.P3
    F, H, z = ORACLE.matrices(b)
    xh, bh = ekf.update(np.full(5, np.inf), U_HOVER)
    np.testing.assert_allclose(xh, (MODEL.A + F) @ x + (MODEL.B + H) @ U_HOVER + MODEL.k + z)
    np.testing.assert_array_equal(bh, b)
    np.testing.assert_allclose(ekf.P2, (MODEL.A + F) @ P2 + ORACLE.jacobian(x, U_HOVER) @ P3)
    assert ekf.n_rejected == 2 and ekf.channel_counts["missing"] == 6
    assert np.all(np.isfinite(ekf.x_hat)) and np.all(np.isfinite(ekf.P3))
    ekf.update(np.zeros(5), U_HOVER)
    assert not ekf.last_rejected and ekf.last_message == ""


def test_learning_off_freezes_beta() -> None:
    t = quadrotor_ekf_tuning()
    b0 = 0.5 * ORACLE.beta_max
    ekf = DualEKF(MODEL, ORACLE, K_HAT, t, beta0=b0, learning=False)
    P3 = ekf.P3
    for u in exciting_inputs(50):
        ekf.update(np.ones(5), u)
    np.testing.assert_array_equal(ekf.beta, b0)
    np.testing.assert_array_equal(ekf.P3, P3)
    AF, _, _ = ekf.matrices()
    np.testing.assert_allclose(AF, MODEL.A + ORACLE.matrices(b0)[0])
    ekf.learning = True
    # P2[0] = 0 and M acts on unmeasured rows only, so L = P2'C'Ξ⁻¹ becomes non-zero
    # on the third step (P2 must first propagate into a measured row).
    for _ in range(3):
        ekf.update(np.ones(5), U_HOVER)
    assert not np.array_equal(ekf.beta, b0)


def test_reset_and_shapes() -> None:
    t = quadrotor_ekf_tuning()
    ekf = DualEKF(MODEL, ORACLE, K_HAT, t)
    with pytest.raises(ValueError, match=r"y must have shape \(5,\), got \(4,\)"):
        ekf.update(np.zeros(4), U_HOVER)
    with pytest.raises(ValueError, match=r"u must have shape \(3,\)"):
        ekf.update(np.zeros(5), np.zeros(2))
    with pytest.raises(ValueError, match="u must be finite"):
        ekf.update(np.zeros(5), np.array([0.0, np.nan, 1.0]))
    with pytest.raises(ValueError, match=r"K_hat must have shape \(10, 5\)"):
        DualEKF(MODEL, ORACLE, np.zeros((10, 4)), t)
    small = LinearAffineModel(np.eye(2), np.ones((2, 1)), np.eye(2), np.zeros(2), 0.1)
    with pytest.raises(ValueError, match="oracle is for 10 states"):
        DualEKF(small, ORACLE, np.zeros((2, 2)), t)
    ekf.reset(np.ones(10), beta0=10 * ORACLE.beta_max)
    np.testing.assert_array_equal(ekf.beta, ORACLE.beta_max)  # clipped into the box
    np.testing.assert_array_equal(ekf.x_hat, np.ones(10))
    np.testing.assert_array_equal(ekf.P3, t.P3_0)


def test_indefinite_p3_is_repaired_to_psd() -> None:
    """A huge δ makes P3 − δP3P3' + Υ indefinite: the eigenvalues are clipped (class notes)."""
    t = quadrotor_ekf_tuning()
    ekf = DualEKF(MODEL, ORACLE, K_HAT, EKFTuning(t.Xi, t.P2_0, t.P3_0, t.Upsilon,
                                                  delta=1e6 / float(np.max(t.P3_0))))
    y, u = MODEL.C @ np.r_[np.zeros(8), 1.0, 0.0], U_HOVER
    for _ in range(3):
        ekf.update(y, u)
    assert ekf.n_p3_repairs >= 1
    P3 = ekf.P3
    np.testing.assert_array_equal(P3, P3.T)
    assert np.linalg.eigvalsh(P3).min() >= -1e-12 * np.abs(P3).max()
    assert np.all(np.isfinite(ekf.x_hat)) and ORACLE.contains(ekf.beta)


@pytest.mark.parametrize("outlier", [1e3, 1e100, 1e200, 1e308])
def test_huge_finite_measurement_is_rejected_and_never_poisons_the_loop(outlier):
    """A finite outlier is gated out (normalised innovation), so x̂, β stay finite."""
    from lbmpc import quadrotor as quad

    ctrl = quad.make_controller("lbmpc", upsilon_scale=50.0)
    x = np.zeros(10)
    x[8] = 1.0
    y0 = quad.nominal_model().C @ x
    ctrl.reset(y0)
    for _ in range(5):
        ctrl.step(y0, [0.0, 0.0, 1.0])
    rejected = ctrl.estimator.n_rejected
    bad = y0.copy()
    bad[4] = outlier
    u = ctrl.step(bad, [0.0, 0.0, 1.0])
    assert ctrl.estimator.n_rejected == rejected + 1
    assert np.all(np.isfinite(u))
    for _ in range(20):
        u = ctrl.step(y0, [0.0, 0.0, 1.0])
    assert np.all(np.isfinite(ctrl.x_hat)) and np.all(np.isfinite(ctrl.beta))
    assert ctrl.last.status.value == "optimal"
    assert np.all(u >= quad.U_LOWER) and np.all(u <= quad.U_UPPER)


def test_screen_arguments_are_checked() -> None:
    with pytest.raises(ValueError, match="gate_sigma must be > 0"):
        MeasurementScreen(gate_sigma=0.0)
    with pytest.raises(ValueError, match="reinit_window must be an integer >= 2"):
        MeasurementScreen(reinit_window=1)
    with pytest.raises(ValueError, match="noise_std must be >= 0"):
        MeasurementScreen(noise_std=[-1.0, 0, 0, 0, 0])
    with pytest.raises(ValueError, match=r"screen.noise_std must have shape \(5,\)"):
        DualEKF(MODEL, ORACLE, K_HAT, quadrotor_ekf_tuning(),
                screen=MeasurementScreen(noise_std=np.ones(4)))


def test_failing_custom_estimator_does_not_raise_out_of_step():
    from lbmpc import quadrotor as quad

    ctrl = quad.make_controller("linear")
    y0 = quad.nominal_model().C @ np.r_[0, 0, 0, 0, 0, 0, 0, 0, 1.0, 0]
    ctrl.reset(y0)

    def broken(y, u):
        raise np.linalg.LinAlgError("boom")

    ctrl.estimator.update = broken  # type: ignore[method-assign]
    u = ctrl.step(y0, [0.0, 0.0, 1.0])
    assert np.all(np.isfinite(u))
    assert "estimator update failed (LinAlgError: boom)" in ctrl.last.message


def test_outlier_gate_with_a_full_measurement_covariance():
    from lbmpc.learning.dual_ekf import DualEKF, EKFTuning
    from lbmpc.learning.observer import observer_gain
    from lbmpc.learning.oracle import AffineOracle, OracleEntry, OracleParameter
    from lbmpc.model import LinearAffineModel

    model = LinearAffineModel(np.array([[1.0, 0.1], [0.0, 1.0]]), np.array([[0.0], [0.1]]),
                              np.eye(2), np.zeros(2), 0.1)
    oracle = AffineOracle(2, 1, [OracleParameter("dz", (OracleEntry("z", 1),), -0.1, 0.1)])
    tuning = EKFTuning(Xi=[[1e-2, 5e-3], [5e-3, 1e-2]], P2_0=np.zeros((2, 1)),
                       P3_0=[[1e-4]], Upsilon=[[1e-6]])
    ekf = DualEKF(model, oracle, observer_gain(model.A, model.C, [0.5, 0.6]), tuning)
    ekf.update([0.01, 0.0], [0.0])
    assert ekf.n_rejected == 0
    ekf.update([1e250, 0.0], [0.0])  # overflows the quadratic form: rejected, no NaN
    assert ekf.n_rejected == 1 and ekf.last_rejected
    assert np.all(np.isfinite(ekf.x_hat)) and np.all(np.isfinite(ekf.beta))

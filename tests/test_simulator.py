"""Physics oracles for the nonlinear quadrotor simulator (lbmpc.simulator)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.linalg import expm

from lbmpc.model import zoh_discretize
from lbmpc.quadrotor import DT, GRAVITY, HOVER_THRUST, MASS, THRUST_RATIO, nominal_model
from lbmpc.simulator import (
    DEFAULT_NOISE_STD,
    Envelope,
    QuadrotorSimulator,
    QuadrotorTruth,
    SimStatus,
    dynamics,
    ground_effect_factor,
    hover_point,
    linearize,
    output,
    thrust_force,
    to_model_state,
    true_hover_command,
)

TRUTH = QuadrotorTruth()
NO_DRAG = dataclasses.replace(TRUTH, drag_linear=0.0, drag_quadratic=0.0)
NOMINAL = QuadrotorTruth.nominal()


def quiet_sim(truth: QuadrotorTruth = TRUTH, **kw: object) -> QuadrotorSimulator:
    """A noise-free simulator (measurements equal C x exactly)."""
    return QuadrotorSimulator(truth, noise_std=np.zeros(5), **kw)  # type: ignore[arg-type]


def state_at(height: float, **entries: float) -> np.ndarray:
    names = ("x1", "v1", "th1", "w1", "x2", "v2", "th2", "w2", "x3", "v3")
    s = np.zeros(10)
    s[8] = height
    for k, v in entries.items():
        s[names.index(k)] = v
    return s


# ------------------------------------------------------------------ translation physics


def test_free_fall_accelerates_at_g() -> None:
    sim = quiet_sim(NO_DRAG)
    sim.reset(state_at(5.0, x1=0.3, x2=-0.2))
    for _ in range(20):  # 0.5 s
        sim.step([0.0, 0.0, 0.0])
    s = sim.state
    t = 0.5
    # RK4 is exact on a constant acceleration, so only round-off remains.
    assert s[8] == pytest.approx(5.0 - 0.5 * GRAVITY * t**2, abs=1e-10)
    assert s[9] == pytest.approx(-GRAVITY * t, abs=1e-10)
    assert s[0] == pytest.approx(0.3, abs=1e-12)
    assert s[4] == pytest.approx(-0.2, abs=1e-12)
    assert sim.time == pytest.approx(t)
    assert sim.n_steps == 20
    assert sim.status is SimStatus.OK


def test_drag_gives_terminal_velocity() -> None:
    cl, cq, m, g = TRUTH.drag_linear, TRUTH.drag_quadratic, TRUTH.mass, TRUTH.gravity
    v_t = (-cl + math.sqrt(cl**2 + 4.0 * cq * m * g)) / (2.0 * cq)
    ds = dynamics(state_at(3.0, v3=-v_t), [0.0, 0.0, 0.0], TRUTH)
    assert ds[9] == pytest.approx(0.0, abs=1e-12)
    assert ds[8] == pytest.approx(-v_t)


def test_full_trigonometry_of_the_thrust_vector() -> None:
    th1, th2, cmd, z = math.radians(60.0), math.radians(-30.0), 12.0, 2.0
    ds = dynamics(state_at(z, th1=th1, th2=th2), [0.0, 0.0, cmd], NO_DRAG)
    a = NO_DRAG.thrust_ratio * cmd * ground_effect_factor(z + 0.03, NO_DRAG) / NO_DRAG.mass
    direction = np.array([math.sin(th1) * math.cos(th2), math.sin(th2), math.cos(th1) * math.cos(th2)])
    assert np.linalg.norm(direction) == pytest.approx(1.0)
    np.testing.assert_allclose(ds[[1, 5, 9]], a * direction - [0.0, 0.0, GRAVITY], atol=1e-12)
    # Thrust horizontal: no vertical support at all (no small-angle shortcut).
    ds90 = dynamics(state_at(z, th1=math.pi / 2), [0.0, 0.0, cmd], NO_DRAG)
    assert ds90[9] == pytest.approx(-GRAVITY, abs=1e-12)
    assert ds90[1] == pytest.approx(a, rel=1e-12)


def test_sign_convention_tilt_accelerates_towards_positive_axis() -> None:
    s, u = hover_point(NOMINAL)
    for idx_angle, idx_acc in ((2, 1), (6, 5)):
        ds_state = s.copy()
        ds_state[idx_angle] = 1e-3
        acc = dynamics(ds_state, u, NOMINAL)[idx_acc]
        assert acc == pytest.approx(GRAVITY * 1e-3, rel=1e-6)


def test_constant_disturbance_force_and_wind() -> None:
    sim = quiet_sim(NO_DRAG, disturbance_force=[0.13, 0.0, 0.0])
    s0, u = hover_point(NO_DRAG)
    sim.reset(s0)
    for _ in range(40):  # 1 s at 0.1 m/s²
        sim.step(u)
    s = sim.state
    assert s[0] == pytest.approx(0.5 * 0.1 * 1.0**2, abs=1e-10)
    assert s[4] == pytest.approx(0.0, abs=1e-12)
    assert s[8] == pytest.approx(1.0, abs=1e-9)
    # Wind acts through drag on the air-relative velocity.
    wind = np.array([2.0, 0.0, 0.0])
    ds = dynamics(s0, u, TRUTH, wind=wind)
    assert ds[1] == pytest.approx((TRUTH.drag_linear + TRUTH.drag_quadratic * 2.0) * 2.0 / MASS)
    windy = quiet_sim(TRUTH, wind=wind)
    windy.reset(s0)
    windy.step(u)
    assert windy.state[1] > 0.0


def test_time_varying_force_is_sampled_at_1khz() -> None:
    sim = quiet_sim(NO_DRAG, disturbance_force=lambda t: (0.0, 0.13 * t, 0.0))
    s0, u = hover_point(NO_DRAG)
    sim.reset(s0)
    for _ in range(40):
        sim.step(u)
    # Exact for a ramp 0.1 t m/s²: x2 = 0.1 t³/6; the 1 ms zero-order hold lags by O(h).
    assert sim.state[4] == pytest.approx(0.1 / 6.0, abs=1e-4)


# ----------------------------------------------------------------------------- hover


@pytest.mark.parametrize("height", [1.0, 0.16, 2.5])
def test_hover_at_true_hover_command_holds_still(height: float) -> None:
    sim = quiet_sim(TRUTH)
    s0, u = hover_point(TRUTH, height)
    sim.reset(s0)
    for _ in range(200):  # 5 s
        sim.step(u)
    assert np.max(np.abs(sim.state - s0)) < 1e-6
    assert sim.status is SimStatus.OK


def test_true_hover_command_includes_thrust_mismatch_and_ground_effect() -> None:
    # Rotor plane at 0.19 m when the tracked point is at 0.16 m.
    assert true_hover_command(TRUTH, 0.16) == pytest.approx(
        MASS * GRAVITY / (THRUST_RATIO * 1.03 * 1.06), rel=1e-12
    )
    assert true_hover_command(NOMINAL, 1.0) == pytest.approx(HOVER_THRUST, rel=1e-12)
    # The nominal hover command over-thrusts the default truth by its documented 3 %.
    s0, _ = hover_point(TRUTH, 1.0)
    acc = dynamics(s0, [0.0, 0.0, HOVER_THRUST], TRUTH)[9]
    assert acc == pytest.approx(GRAVITY * (1.03 * ground_effect_factor(1.03) - 1.0), rel=1e-12)
    assert 0.28 < acc < 0.31
    with pytest.raises(ValueError, match="height"):
        true_hover_command(TRUTH, 0.05)
    weak = dataclasses.replace(TRUTH, thrust_command_max=10.0)
    with pytest.raises(ValueError, match="saturation"):
        true_hover_command(weak, 1.0)


def test_attitude_loop_dc_gain_is_one_half() -> None:
    sim = quiet_sim(TRUTH)
    sim.reset()
    for _ in range(120):  # 3 s, about 12 time constants of the attitude loop
        sim.step([0.2, -0.1, true_hover_command(TRUTH)])
    s = sim.state
    assert s[2] == pytest.approx(0.1, abs=1e-4)
    assert s[6] == pytest.approx(-0.05, abs=1e-4)
    # At steady state θ̇ = 0, so the realisation state is w = d1 θ.
    assert s[3] == pytest.approx(TRUTH.attitude_d1 * 0.1, abs=1e-3)


def test_attitude_trim_shifts_the_commanded_angle() -> None:
    trimmed = dataclasses.replace(NO_DRAG, attitude_trim=(0.01, 0.0))
    s0, u = hover_point(trimmed)
    assert u[0] == pytest.approx(-0.01)
    sim = quiet_sim(trimmed)
    sim.reset(s0)
    sim.step(u)
    assert np.max(np.abs(sim.state - s0)) < 1e-12


def test_thrust_saturation() -> None:
    z = 2.0
    ge = ground_effect_factor(z + TRUTH.rotor_plane_offset)
    assert thrust_force(100.0, z) == pytest.approx(TRUTH.thrust_ratio * 18.0 * ge)
    assert thrust_force(-5.0, z) == 0.0
    assert thrust_force(10.0, z) == pytest.approx(TRUTH.thrust_ratio * 10.0 * ge)
    np.testing.assert_array_equal(
        dynamics(state_at(z), [0, 0, 100.0]), dynamics(state_at(z), [0, 0, 18.0])
    )


# --------------------------------------------------------------------- ground effect


def test_ground_effect_calibration() -> None:
    assert ground_effect_factor(0.19) == pytest.approx(1.06, abs=0.005)
    heights = np.linspace(0.16, 3.0, 300)
    factors = np.array([ground_effect_factor(h) for h in heights])
    assert np.all(np.diff(factors) < 0)  # monotone: more lift nearer the ground
    assert np.all(factors >= 1.0)
    assert np.all(factors[heights >= 0.5] <= 1.005)  # negligible above two rotor diameters
    assert ground_effect_factor(0.5) == pytest.approx(1.0031, abs=1e-4)
    # Below the touchdown rotor-plane height the factor is clipped, never singular.
    assert ground_effect_factor(0.01) == ground_effect_factor(TRUTH.min_rotor_height)
    assert TRUTH.min_rotor_height == pytest.approx(0.16)
    assert all(ground_effect_factor(h, NOMINAL) == 1.0 for h in (0.16, 0.19, 1.0))


def test_ground_effect_acts_as_a_vertical_spring() -> None:
    # Linearised at hover in ground effect: d(ẍ3)/dx3 = g ge'/ge = −p q / (z (1 − q)) g.
    z_tracked = 0.16
    h = z_tracked + TRUTH.rotor_plane_offset
    q = (1.0 - 1.0 / 1.06) * (0.19 / h) ** 3
    kappa = -3.0 * q / (h * (1.0 - q)) * GRAVITY
    Ac = np.array([[0.0, 1.0], [kappa, -TRUTH.drag_linear / MASS]])
    expected = expm(Ac * DT)
    model = linearize(TRUTH, *hover_point(TRUTH, z_tracked))
    np.testing.assert_allclose(model.A[8:10, 8:10], expected, atol=1e-7)
    assert model.A[9, 8] < 0.0


# ---------------------------------------------------------- Jacobian vs nominal model


def hand_continuous(truth: QuadrotorTruth) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The linearisation at hover written out by hand (no ground effect)."""
    Ac = np.zeros((10, 10))
    Bc = np.zeros((10, 3))
    damp = truth.drag_linear / truth.mass
    for base, col in ((0, 0), (4, 1)):
        Ac[base, base + 1] = 1.0
        Ac[base + 1, base + 1] = -damp
        Ac[base + 1, base + 2] = truth.gravity
        Ac[base + 2, base + 2] = -truth.attitude_d1
        Ac[base + 2, base + 3] = 1.0
        Ac[base + 3, base + 2] = -truth.attitude_d0
        Bc[base + 3, col] = truth.attitude_n0
    Ac[8, 9] = 1.0
    Ac[9, 9] = -damp
    Bc[9, 2] = truth.thrust_ratio / truth.mass
    kc = np.zeros(10)
    kc[9] = -truth.gravity
    return Ac, Bc, kc


def test_linearize_of_nominal_truth_is_exact_zoh_of_the_hand_model() -> None:
    model = linearize(NOMINAL)
    Ad, Bd, kd = zoh_discretize(*hand_continuous(NOMINAL), DT)
    np.testing.assert_allclose(model.A, Ad, atol=1e-8)
    np.testing.assert_allclose(model.B, Bd, atol=1e-8)
    np.testing.assert_allclose(model.k, kd, atol=1e-8)
    np.testing.assert_array_equal(model.C, nominal_model().C)


def test_nominal_truth_matches_nominal_model_within_documented_tolerance() -> None:
    """Entry-wise tolerances, each with its reason.

    - 3e-4 everywhere by default: the facts print four digits and 0.0031 ≈ g dt²/2.
    - A[1,2] (and A[5,6]): 0.03. The nominal translation rows hold θ constant over the
      period (g dt = 0.2453); the exact ZOH lets θ decay within it (0.2204).
    - A[1,3] (A[5,7]): 4e-3, exact g dt²/2 ≈ 0.0029 where the nominal has 0.
    - B[1,0] (B[5,1]): 1.5e-3, exact ≈ 0.001 where the nominal has 0.
    - B[2,0] (B[6,1]): 2e-3, the printed 0.01 against the exact 0.0117.
    """
    model = linearize(NOMINAL)
    nom = nominal_model()
    tol_A = np.full((10, 10), 3e-4)
    tol_B = np.full((10, 3), 3e-4)
    for base, col in ((0, 0), (4, 1)):
        tol_A[base + 1, base + 2] = 0.03
        tol_A[base + 1, base + 3] = 4e-3
        tol_B[base + 1, col] = 1.5e-3
        tol_B[base + 2, col] = 2e-3
    assert np.all(np.abs(model.A - nom.A) <= tol_A)
    assert np.all(np.abs(model.B - nom.B) <= tol_B)
    np.testing.assert_allclose(model.k, nom.k, atol=1e-9)
    # The structural entry really differs (documented, not hidden by a loose tolerance).
    assert model.A[1, 2] - nom.A[1, 2] == pytest.approx(-0.0249, abs=2e-4)


def test_default_truth_mismatch_is_the_documented_one() -> None:
    model = linearize(TRUTH)
    nom = nominal_model()
    base = linearize(NOMINAL)
    # Oracle-corrected attitude entries (facts: β1…β6, ±5 % of the nominal entry):
    # the truth differs by a few per cent, inside the learnable range.
    for r, c in ((3, 2), (3, 3), (7, 6), (7, 7)):
        rel = abs(model.A[r, c] - nom.A[r, c]) / abs(nom.A[r, c])
        assert rel < 0.05
    for r, c in ((3, 0), (7, 1)):
        rel = (model.B[r, c] - nom.B[r, c]) / nom.B[r, c]
        assert 0.02 < rel < 0.05
    # Thrust entry B[10,3] (β7 bounds: −1.5 % … +15 %): +3 % battery, +0.04 % ground effect.
    rel_thrust = (model.B[9, 2] - nom.B[9, 2]) / nom.B[9, 2]
    assert -0.015 < rel_thrust < 0.15
    assert rel_thrust == pytest.approx(0.03, abs=0.005)
    # Linear drag: velocity decays by c_l dt / m per step in truth, not in the model.
    decay = math.exp(-TRUTH.drag_linear / MASS * DT)
    assert model.A[1, 1] == pytest.approx(decay, abs=1e-9)
    assert model.A[5, 5] == pytest.approx(decay, abs=1e-9)
    # Vertically the weak ground-effect spring at 1 m (A[9,8] ≈ −2.6e-4) couples in a little.
    assert model.A[9, 9] == pytest.approx(decay, abs=1e-5)
    assert model.A[9, 8] == pytest.approx(-2.6e-4, abs=0.3e-4)
    # Relative to the nominal truth nothing else moves by more than the 3 % scaling.
    assert np.max(np.abs(model.A - base.A)) < 0.06


def test_finite_differences_of_one_step_match_linearize() -> None:
    """The RK4 integrator and the right-hand side agree (they are written separately)."""
    sim = quiet_sim(TRUTH)
    s0, u0 = hover_point(TRUTH, 1.0)
    eps = 1e-6

    def step_from(s: np.ndarray, u: np.ndarray) -> np.ndarray:
        sim.reset(s)
        sim.step(u)
        return sim.state

    A = np.column_stack([
        (step_from(s0 + eps * e, u0) - step_from(s0 - eps * e, u0)) / (2 * eps) for e in np.eye(10)
    ])
    B = np.column_stack([
        (step_from(s0, u0 + eps * e) - step_from(s0, u0 - eps * e)) / (2 * eps) for e in np.eye(3)
    ])
    model = linearize(TRUTH)
    np.testing.assert_allclose(A, model.A, atol=1e-6)
    np.testing.assert_allclose(B, model.B, atol=1e-6)
    np.testing.assert_allclose(step_from(s0, u0), s0, atol=1e-12)


# ------------------------------------------------------------ seeds and measurements


def run(sim: QuadrotorSimulator, seed: int | None, n: int = 50) -> np.ndarray:
    ys = [sim.reset(seed=seed)]
    u = [0.02, -0.01, true_hover_command(sim.truth)]
    ys += [sim.step(u) for _ in range(n)]
    return np.array(ys)


def test_same_seed_same_run_different_seed_different_noise() -> None:
    a = run(QuadrotorSimulator(), seed=7)
    b = run(QuadrotorSimulator(), seed=7)
    c = run(QuadrotorSimulator(), seed=8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    # The true trajectory does not depend on the noise.
    s1, s2 = QuadrotorSimulator(seed=1), QuadrotorSimulator(seed=2)
    run(s1, None)
    run(s2, None)
    np.testing.assert_array_equal(s1.state, s2.state)
    # reset(seed=...) re-seeds; constructor seed equals reset seed.
    sim = QuadrotorSimulator(seed=7)
    first = run(sim, None)
    np.testing.assert_array_equal(first, a)
    np.testing.assert_array_equal(run(sim, 7), a)


def test_measurement_noise_statistics() -> None:
    sim = QuadrotorSimulator(seed=3)
    s0, u = hover_point(sim.truth)
    sim.reset(s0)
    err = np.array([sim.step(u) - output(sim.state) for _ in range(3000)])
    np.testing.assert_allclose(err.std(axis=0), DEFAULT_NOISE_STD, rtol=0.1)
    assert np.all(np.abs(err.mean(axis=0)) < 4 * np.asarray(DEFAULT_NOISE_STD) / math.sqrt(3000))
    assert sim.last_output.shape == (5,)


def test_model_state_and_output() -> None:
    s = np.arange(10.0)
    x = to_model_state(s)
    np.testing.assert_array_equal(x, s)
    x[0] = 99.0
    assert s[0] == 0.0  # a copy
    np.testing.assert_array_equal(output(s), nominal_model().C @ s)
    with pytest.raises(ValueError, match="s must have shape"):
        to_model_state(np.zeros(9))


# ---------------------------------------------------------------------------- status


def test_ground_contact_ends_the_run() -> None:
    sim = quiet_sim(NO_DRAG)
    sim.reset(state_at(0.5))
    while sim.status is SimStatus.OK:
        sim.step([0.0, 0.0, 0.0])
    assert sim.status is SimStatus.GROUND_CONTACT
    assert sim.done
    s = sim.state
    assert s[8] == NO_DRAG.ground_contact_height
    assert s[9] == 0.0
    # Touchdown time of a free fall over 0.37 m, to the 1 ms sub-step.
    assert sim.time == pytest.approx(math.sqrt(2 * 0.37 / GRAVITY), abs=1.01e-3)
    with pytest.raises(RuntimeError, match="ground contact"):
        sim.step([0.0, 0.0, 0.0])
    sim.reset()
    assert sim.status is SimStatus.OK


def test_take_off_from_the_ground_is_allowed() -> None:
    sim = quiet_sim(TRUTH)
    sim.reset(state_at(TRUTH.ground_contact_height))
    for _ in range(10):
        sim.step([0.0, 0.0, 16.0])
    assert sim.status is SimStatus.OK
    assert sim.state[8] > TRUTH.ground_contact_height


def test_out_of_bounds_position_and_tilt() -> None:
    sim = quiet_sim(TRUTH)
    sim.reset(state_at(1.0, x1=9.9, v1=5.0))
    sim.step([0.0, 0.0, true_hover_command(TRUTH)])
    assert sim.status is SimStatus.OUT_OF_BOUNDS
    # A 3 rad angle command settles at 1.5 rad (DC gain 0.5), beyond the 80° envelope.
    sim.reset()
    for _ in range(40):
        if sim.done:
            break
        sim.step([3.0, 0.0, true_hover_command(TRUTH)])
    assert sim.status is SimStatus.OUT_OF_BOUNDS
    assert abs(sim.state[2]) > sim.envelope.max_tilt
    with pytest.raises(RuntimeError, match="out of bounds"):
        sim.step([0.0, 0.0, 0.0])


def test_non_finite_state_is_reported() -> None:
    sim = quiet_sim(TRUTH, disturbance_force=lambda t: (math.nan, 0.0, 0.0))
    sim.reset()
    sim.step([0.0, 0.0, 14.0])
    assert sim.status is SimStatus.NON_FINITE
    windy = quiet_sim(TRUTH, wind=lambda t: (math.inf, 0.0, 0.0))
    windy.reset()
    windy.step([0.0, 0.0, 14.0])
    assert windy.status is SimStatus.NON_FINITE


# ------------------------------------------------------------------------ validation


def test_bad_commands_raise_naming_u() -> None:
    sim = QuadrotorSimulator(seed=0)
    with pytest.raises(RuntimeError, match="reset"):
        sim.step([0.0, 0.0, 14.0])
    sim.reset()
    with pytest.raises(ValueError, match=r"u must be finite"):
        sim.step([math.nan, 0.0, 14.0])
    with pytest.raises(ValueError, match=r"u must be finite"):
        sim.step([0.0, 0.0, math.inf])
    with pytest.raises(ValueError, match=r"u must have shape \(3,\), got \(2,\)"):
        sim.step([0.0, 0.0])
    with pytest.raises(ValueError, match=r"u must have shape \(3,\)"):
        sim.step(np.zeros((3, 1)))
    assert sim.n_steps == 0  # rejected commands do not advance time


def test_bad_reset_and_constructor_arguments() -> None:
    sim = QuadrotorSimulator()
    with pytest.raises(ValueError, match=r"x0 must have shape \(10,\)"):
        sim.reset(np.zeros(9))
    with pytest.raises(ValueError, match="ground-contact"):
        sim.reset(state_at(0.05))
    with pytest.raises(ValueError, match="envelope"):
        sim.reset(state_at(1.0, th1=1.5))
    with pytest.raises(ValueError, match="1 ms"):
        QuadrotorSimulator(substeps=10)
    with pytest.raises(ValueError, match="substeps"):
        QuadrotorSimulator(substeps=0)
    with pytest.raises(ValueError, match="noise_std"):
        QuadrotorSimulator(noise_std=[-1.0, 0, 0, 0, 0])
    with pytest.raises(ValueError, match="wind must have shape"):
        QuadrotorSimulator(wind=[1.0, 0.0])
    with pytest.raises(ValueError, match="max_tilt"):
        Envelope(max_tilt=2.0)
    assert QuadrotorSimulator(substeps=50).substeps == 50


def test_truth_is_frozen_and_validated() -> None:
    with pytest.raises(dataclasses.FrozenInstanceError):
        TRUTH.mass = 2.0  # type: ignore[misc]
    with pytest.raises(ValueError, match="mass"):
        QuadrotorTruth(mass=-1.0)
    with pytest.raises(ValueError, match="ground_effect_ref_factor"):
        QuadrotorTruth(ground_effect_ref_factor=0.9)
    with pytest.raises(ValueError, match="drag_linear"):
        QuadrotorTruth(drag_linear=-0.1)
    with pytest.raises(ValueError, match="touchdown"):
        QuadrotorTruth(ground_contact_height=0.0, rotor_plane_offset=0.01)
    assert TRUTH.thrust_ratio == pytest.approx(0.91 * 1.03)
    assert TRUTH.attitude_n0 / TRUTH.attitude_d0 == pytest.approx(0.5)

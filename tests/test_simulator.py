"""Physics oracles for the nonlinear quadrotor simulator (lbmpc.quadrotor.simulator)."""

from __future__ import annotations

import dataclasses
import math
import subprocess
import sys
import textwrap
from collections.abc import Callable, Sequence

import numpy as np
import pytest
from scipy.linalg import expm

from lbmpc.model import zoh_discretize
from lbmpc.quadrotor import DT, GRAVITY, HOVER_THRUST, MASS, THRUST_RATIO, nominal_model
from lbmpc.quadrotor import _sim_kernels as SK
from lbmpc.quadrotor.simulator import (
    DEFAULT_NOISE_STD,
    TILT_COMPENSATION_MIN_COS,
    Envelope,
    QuadrotorSimulator,
    QuadrotorTruth,
    SampledVectorInput,
    SimStatus,
    dynamics,
    ground_effect_factor,
    hover_point,
    linearize,
    output,
    propagate,
    propagate_many,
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
    """Finite differences of the integrated period agree with the ZOH of the Jacobian."""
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


def test_a_copied_or_unpickled_simulator_flies_on_exactly_as_the_original() -> None:
    """The simulator keeps its state, parameters and inputs in one buffer the kernel reads
    (views into it): a copy must read its own buffer, and physics changes must reach it."""
    import copy
    import pickle

    from lbmpc.quadrotor.faults import Gust, WindField

    field = WindField((0.3, 0.0, 0.1), (Gust(0.1, 0.5, (1.0, -1.0, 0.2)),))
    sim = QuadrotorSimulator(wind=field, disturbance_force=[0.0, 0.1, 0.0], seed=5,
                             rotor_time_constant=0.03, measurement_delay=1)
    run(sim, None, 10)
    twins = [copy.deepcopy(sim), pickle.loads(pickle.dumps(sim))]
    outs = []
    for s in (sim, *twins):
        s.thrust_scale = 0.9
        s.set_truth(dataclasses.replace(s.truth, mass=1.4))
        ys = [s.step([0.01, -0.02, 14.0]) for _ in range(20)]
        outs.append((np.array(ys).tobytes(), s.state.tobytes(), s.last_output.tobytes(),
                     s.lagged_thrust, s.time))
    assert outs[1] == outs[0]
    assert outs[2] == outs[0]
    # And the original did not move with its copies (nor they with it).
    before = sim.state
    twins[0].step([0.0, 0.0, 14.0])
    np.testing.assert_array_equal(sim.state, before)


def test_last_output_is_kept_apart_from_what_step_returns() -> None:
    sim = QuadrotorSimulator(seed=2)
    sim.reset()
    y = sim.step([0.0, 0.0, 13.6])
    kept = sim.last_output
    np.testing.assert_array_equal(kept, y)
    y[:] = 99.0  # the caller's array is its own
    np.testing.assert_array_equal(sim.last_output, kept)
    y2 = sim.step([0.0, 0.0, 13.6])
    np.testing.assert_array_equal(sim.last_output, y2)
    assert not np.array_equal(y2, kept)  # a new measurement (new noise)
    held = y2.copy()
    sim.step([0.0, 0.0, 13.6])
    np.testing.assert_array_equal(y2, held)  # the next step leaves a returned array alone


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
    with pytest.raises(TypeError, match="truth must be a QuadrotorTruth"):
        QuadrotorSimulator(truth="default")  # type: ignore[arg-type]
    short = QuadrotorSimulator(wind=lambda t: (1.0, 0.0))
    short.reset()
    with pytest.raises(ValueError, match=r"wind\(t\) must have shape \(3,\), got \(2,\)"):
        short.step([0.0, 0.0, 14.0])
    assert short.n_steps == 0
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
    with pytest.raises(TypeError, match="tilt_compensation"):
        QuadrotorTruth(tilt_compensation="yes")  # type: ignore[arg-type]
    assert QuadrotorTruth(tilt_compensation=np.bool_(True)).tilt_compensation is True  # type: ignore[arg-type]
    assert TRUTH.thrust_ratio == pytest.approx(0.91 * 1.03)
    assert TRUTH.attitude_n0 / TRUTH.attitude_d0 == pytest.approx(0.5)


# ------------------------------------------------- independent reference integrator
#
# Written apart from the compiled kernel on purpose: numpy, vectorised over a batch of
# (state, command) rows, with the equations of the module docstring typed in again. It
# is the oracle for the simulator's period, the 200-step runs and propagate_many.

Vec3Fn = Callable[[float], Sequence[float]]


def ref_rhs(S: np.ndarray, U: np.ndarray, truth: QuadrotorTruth, W: np.ndarray,
            F: np.ndarray, scale: float = 1.0) -> np.ndarray:
    """ds/dt for each row of S (k, 10), U (k, 3), wind W and force F (k, 3) or (3,)."""
    th = S[:, [2, 6]]
    c1, c2 = np.cos(th[:, 0]), np.cos(th[:, 1])
    cmd = U[:, 2]
    if truth.tilt_compensation:
        cmd = cmd / np.maximum(c1 * c2, TILT_COMPENSATION_MIN_COS)
    cmd = np.clip(cmd, 0.0, truth.thrust_command_max)
    a = 1.0 - 1.0 / truth.ground_effect_ref_factor
    h_rotor = np.maximum(S[:, 8] + truth.rotor_plane_offset, truth.min_rotor_height)
    ge = 1.0 / (1.0 - a * (truth.ground_effect_ref_height / h_rotor) ** truth.ground_effect_exponent)
    thrust = scale * truth.thrust_ratio * cmd * ge
    direction = np.column_stack([np.sin(th[:, 0]) * c2, np.sin(th[:, 1]), c1 * c2])
    v_rel = S[:, [1, 5, 9]] - W
    damp = truth.drag_linear + truth.drag_quadratic * np.linalg.norm(v_rel, axis=1)
    acc = (thrust[:, None] * direction - damp[:, None] * v_rel + F) / truth.mass
    acc[:, 2] -= truth.gravity
    out = np.empty_like(S)
    out[:, [0, 4, 8]] = S[:, [1, 5, 9]]
    out[:, [1, 5, 9]] = acc
    out[:, [2, 6]] = S[:, [3, 7]] - truth.attitude_d1 * th
    out[:, [3, 7]] = truth.attitude_n0 * (U[:, :2] + np.asarray(truth.attitude_trim)) - truth.attitude_d0 * th
    return out


def ref_rk4(S: np.ndarray, U: np.ndarray, truth: QuadrotorTruth, W: np.ndarray,
            F: np.ndarray, h: float, scale: float = 1.0) -> np.ndarray:
    k1 = ref_rhs(S, U, truth, W, F, scale)
    k2 = ref_rhs(S + 0.5 * h * k1, U, truth, W, F, scale)
    k3 = ref_rhs(S + 0.5 * h * k2, U, truth, W, F, scale)
    k4 = ref_rhs(S + h * k3, U, truth, W, F, scale)
    return S + h / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def ref_propagate(S: np.ndarray, U: np.ndarray, truth: QuadrotorTruth = TRUTH, *,
                  wind: Sequence[float] = (0.0, 0.0, 0.0), force: Sequence[float] = (0.0, 0.0, 0.0),
                  substeps: int = 25, scale: float = 1.0) -> np.ndarray:
    """The one-step map of many rows at once (no ground, no envelope)."""
    h = DT / substeps
    S = np.array(S, dtype=float)
    for _ in range(substeps):
        S = ref_rk4(S, np.asarray(U, dtype=float), truth, np.asarray(wind), np.asarray(force), h, scale)
    return S


def _at(value: Vec3Fn | Sequence[float] | None, t: float) -> np.ndarray:
    if value is None:
        return np.zeros(3)
    return np.asarray(value(t) if callable(value) else value, dtype=float)


def ref_run(truth: QuadrotorTruth, s0: np.ndarray, commands: Sequence[Sequence[float]], *,
            wind: Vec3Fn | Sequence[float] | None = None,
            force: Vec3Fn | Sequence[float] | None = None,
            scale: float = 1.0, substeps: int = 25) -> list[tuple[np.ndarray, float, SimStatus]]:
    """(state, time, status) after each period, as QuadrotorSimulator documents them."""
    envelope = Envelope()
    h = DT / substeps
    s = np.array(s0, dtype=float)[None, :]
    t = 0.0
    out = []
    for u in commands:
        U = np.asarray(u, dtype=float)[None, :]
        touched = False
        for i in range(substeps):
            ti = t + i * h
            s = ref_rk4(s, U, truth, _at(wind, ti), _at(force, ti), h, scale)
            if s[0, 8] < truth.ground_contact_height:
                s[0, 8] = truth.ground_contact_height
                s[0, 9] = 0.0
                touched = True
                t = ti + h
                break
        else:
            t = t + DT
        if not np.all(np.isfinite(s)):
            status = SimStatus.NON_FINITE
        elif touched:
            status = SimStatus.GROUND_CONTACT
        elif not envelope.contains(s[0]):
            status = SimStatus.OUT_OF_BOUNDS
        else:
            status = SimStatus.OK
        out.append((s[0].copy(), t, status))
        if status is not SimStatus.OK:
            break
    return out


def sim_run(sim: QuadrotorSimulator, s0: np.ndarray,
            commands: Sequence[Sequence[float]]) -> list[tuple[np.ndarray, float, SimStatus]]:
    sim.reset(s0)
    out = []
    for u in commands:
        sim.step(u)
        out.append((sim.state, sim.time, sim.status))
        if sim.done:
            break
    return out


def flown_commands(sim: QuadrotorSimulator, s0: np.ndarray, n: int) -> list[list[float]]:
    """Commands of a simple height-holding flight with lateral manoeuvres (the same list
    then drives the simulator and the reference)."""
    sim.reset(s0)
    hover = true_hover_command(sim.truth, max(float(s0[8]), 0.5))
    out = []
    for i, kick in enumerate(np.random.default_rng(0).standard_normal((n, 3))):
        s = sim.state
        u = [0.1 * math.sin(0.05 * i) + 0.02 * kick[0], 0.08 * math.cos(0.07 * i) + 0.02 * kick[1],
             hover + 4.0 * (s0[8] - s[8]) - 3.0 * s[9] + 0.8 * math.sin(0.11 * i) + 0.3 * kick[2]]
        out.append(u)
        sim.step(u)
        if sim.done:
            break
    return out


def assert_runs_agree(a: list, b: list, rtol: float = 1e-12) -> None:
    assert len(a) == len(b)
    for (sa, ta, st_a), (sb, tb, st_b) in zip(a, b, strict=True):
        scale = max(1.0, float(np.max(np.abs(sb))))
        np.testing.assert_allclose(sa, sb, rtol=rtol, atol=rtol * scale)
        assert ta == tb
        assert st_a is st_b


def gust(t: float) -> tuple[float, float, float]:
    return (1.5 * math.sin(2.0 * t) + 0.5, -0.8 * math.cos(3.0 * t), 0.3 * math.sin(5.0 * t))


def push(t: float) -> tuple[float, float, float]:
    return (0.05 * math.cos(1.3 * t), 0.04 * t, -0.2 * math.sin(0.7 * t))


class Gust:
    """``gust`` as a SampledVectorInput (vectorised)."""

    def __init__(self) -> None:
        self.calls: list[np.ndarray] = []

    def sample(self, times: np.ndarray) -> np.ndarray:
        self.calls.append(times.copy())
        return np.column_stack([1.5 * np.sin(2.0 * times) + 0.5, -0.8 * np.cos(3.0 * times),
                                0.3 * np.sin(5.0 * times)])


def commands(n: int, hover: float, seed: int = 0) -> list[list[float]]:
    rng = np.random.default_rng(seed)
    k = np.arange(n)
    return [[0.1 * math.sin(0.05 * i) + 0.02 * a, 0.08 * math.cos(0.07 * i) + 0.02 * b,
             hover + 1.5 * math.sin(0.11 * i) + c]
            for i, (a, b, c) in zip(k, rng.standard_normal((n, 3)), strict=True)]


TRIMMED = dataclasses.replace(TRUTH, attitude_trim=(0.01, -0.02))
TILT_COMP = dataclasses.replace(TRUTH, tilt_compensation=True)
ODD_GE = dataclasses.replace(TRUTH, ground_effect_exponent=2.7)


@pytest.mark.parametrize("truth", [TRUTH, NOMINAL, TRIMMED, TILT_COMP, ODD_GE],
                         ids=["default", "nominal", "trim", "tilt-comp", "ge-p2.7"])
def test_dynamics_equals_the_independent_right_hand_side(truth: QuadrotorTruth) -> None:
    rng = np.random.default_rng(1)
    k = 200
    S = rng.uniform(-1.0, 1.0, (k, 10)) * [1, 5, np.pi / 2, 5, 1, 5, np.pi / 2, 5, 0, 5]
    S[:, 8] = rng.uniform(0.0, 3.0, k)  # below the contact height too: the clip holds
    U = np.column_stack([rng.uniform(-0.5, 0.5, (k, 2)), rng.uniform(-2.0, 22.0, k)])
    W, F = rng.normal(0.0, 2.0, (k, 3)), rng.normal(0.0, 0.3, (k, 3))
    got = np.array([dynamics(S[j], U[j], truth, W[j], F[j]) for j in range(k)])
    np.testing.assert_allclose(got, ref_rhs(S, U, truth, W, F), rtol=1e-13, atol=1e-12)


@pytest.mark.parametrize(
    ("truth", "s0", "wind", "force"),
    [
        (TRUTH, state_at(1.0, v1=0.4, th1=0.05, w1=0.2, v3=-0.3), None, None),
        (TRIMMED, state_at(1.2, th2=-0.1), [1.0, -2.0, 0.2], [0.1, 0.0, -0.3]),
        (TRUTH, state_at(0.25, v3=0.05), gust, push),  # ground effect, callables
        (TILT_COMP, state_at(0.5, th1=0.3, th2=-0.2, w1=2.0), gust, None),
        (ODD_GE, state_at(0.2, v1=1.0), None, push),
    ],
    ids=["plain", "trim-constant", "ground-effect-callables", "tilt-comp", "ge-p2.7"],
)
def test_one_period_and_200_steps_match_the_reference(
    truth: QuadrotorTruth, s0: np.ndarray, wind: object, force: object
) -> None:
    sim = quiet_sim(truth, wind=wind, disturbance_force=force)
    cmds = flown_commands(sim, s0, 200)
    assert_runs_agree(sim_run(sim, s0, cmds[:1]),
                      ref_run(truth, s0, cmds[:1], wind=wind, force=force))  # type: ignore[arg-type]
    got = sim_run(sim, s0, cmds)
    assert_runs_agree(got, ref_run(truth, s0, cmds, wind=wind, force=force))  # type: ignore[arg-type]
    assert len(got) == 200 and got[-1][2] is SimStatus.OK


def test_ground_contact_mid_period_matches_the_reference() -> None:
    s0 = state_at(0.14, v3=-0.9, v1=0.3)  # reaches 0.13 m after about 11 ms
    cmds = [[0.0, 0.0, 5.0]] * 3
    got = sim_run(quiet_sim(TRUTH, wind=gust), s0, cmds)
    ref = ref_run(TRUTH, s0, cmds, wind=gust)
    assert_runs_agree(got, ref)
    state, t, status = got[-1]
    assert status is SimStatus.GROUND_CONTACT and len(got) == 1
    assert 0.005 < t < DT - 0.005 and round(t / 1e-3) == pytest.approx(t / 1e-3, abs=1e-9)
    assert state[8] == TRUTH.ground_contact_height and state[9] == 0.0


def test_sampled_input_equals_the_scalar_callable() -> None:
    assert isinstance(Gust(), SampledVectorInput)
    assert not isinstance(gust, SampledVectorInput)
    s0 = state_at(1.0, v2=0.5)
    cmds = commands(80, true_hover_command(TRUTH))
    sampled = Gust()
    a = sim_run(quiet_sim(TRUTH, wind=sampled), s0, cmds)
    b = sim_run(quiet_sim(TRUTH, wind=gust), s0, cmds)
    assert_runs_agree(a, b, rtol=1e-13)
    assert_runs_agree(a, ref_run(TRUTH, s0, cmds, wind=gust))
    # Once per period, with the sub-steps' start times.
    assert len(sampled.calls) == 80
    h = DT / 25
    np.testing.assert_array_equal(sampled.calls[0], np.arange(25) * h)
    np.testing.assert_allclose(sampled.calls[7], 7 * DT + np.arange(25) * h, rtol=1e-15)
    # The same object also serves as the disturbance force.
    force_sampled = quiet_sim(TRUTH, disturbance_force=Gust())
    force_scalar = quiet_sim(TRUTH, disturbance_force=gust)
    assert_runs_agree(sim_run(force_sampled, s0, cmds[:20]), sim_run(force_scalar, s0, cmds[:20]),
                      rtol=1e-13)


def test_sampled_input_is_validated_and_may_blow_up() -> None:
    class Bad:
        def __init__(self, value: np.ndarray) -> None:
            self.value = value

        def sample(self, times: np.ndarray) -> np.ndarray:
            return self.value

    sim = quiet_sim(TRUTH, wind=Bad(np.zeros((24, 3))))
    sim.reset()
    with pytest.raises(ValueError, match=r"wind\.sample\(times\) must have shape \(25, 3\)"):
        sim.step([0.0, 0.0, 14.0])
    assert sim.n_steps == 0
    nan_force = np.zeros((25, 3))
    nan_force[3, 0] = np.nan
    sim = quiet_sim(TRUTH, disturbance_force=Bad(nan_force))
    sim.reset()
    sim.step([0.0, 0.0, 14.0])
    assert sim.status is SimStatus.NON_FINITE
    # Something numpy converts to an array is a constant, even with a sample method.

    class SeriesLike(Bad):
        def __array__(self, dtype: object = None, copy: object = None) -> np.ndarray:
            return np.array([0.5, 0.0, 0.0])

    const = quiet_sim(TRUTH, wind=SeriesLike(np.zeros((1, 1))))
    const.reset()
    const.step([0.0, 0.0, 14.0])
    assert const.status is SimStatus.OK
    np.testing.assert_array_equal(const.state, propagate(state_at(1.0), [0.0, 0.0, 14.0],
                                                         wind=[0.5, 0.0, 0.0]))
    # A read-only, Fortran-ordered integer array is accepted (copied for the kernel).
    ro = np.asfortranarray(np.ones((25, 3), dtype=np.int64))
    ro.setflags(write=False)
    sim = quiet_sim(TRUTH, wind=Bad(ro))
    sim.reset()
    sim.step([0.0, 0.0, 14.0])
    assert sim.status is SimStatus.OK


# ------------------------------------------------------------------- one-step map


def _sample_box(k: int, seed: int = 2) -> tuple[np.ndarray, np.ndarray]:
    """States with tilts up to π/2 (heights below the contact height too) and inputs."""
    rng = np.random.default_rng(seed)
    S = rng.uniform(-1.0, 1.0, (k, 10)) * [2, 3, np.pi / 2, 4, 2, 3, np.pi / 2, 4, 0, 3]
    S[:, 8] = rng.uniform(-0.5, 3.0, k)
    U = np.column_stack([rng.uniform(-0.4, 0.4, (k, 2)), rng.uniform(-1.0, 20.0, k)])
    return S, U


def test_propagate_many_matches_the_reference_one_step_map() -> None:
    S, U = _sample_box(400)
    for truth in (TRUTH, TILT_COMP):
        got = propagate_many(S, U, truth, wind=[0.5, -1.0, 0.2], force=[0.0, 0.1, 0.0])
        ref = ref_propagate(S, U, truth, wind=[0.5, -1.0, 0.2], force=[0.0, 0.1, 0.0])
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-12)
    got = propagate_many(S, U, thrust_scale=0.8, substeps=50)
    np.testing.assert_allclose(got, ref_propagate(S, U, scale=0.8, substeps=50), rtol=1e-12,
                               atol=1e-12)
    # Row by row the same as propagate (the same kernel).
    for j in (0, 17, 399):
        np.testing.assert_array_equal(propagate(S[j], U[j], thrust_scale=0.8, substeps=50), got[j])
    assert propagate_many(np.zeros((0, 10)), np.zeros((0, 3))).shape == (0, 10)


def test_propagate_is_the_simulators_period_without_checks() -> None:
    s0 = state_at(1.0, v1=0.4, th1=0.05, v3=-0.3)
    u = [0.02, -0.03, 13.0]
    sim = quiet_sim(TRUTH, wind=[1.0, 0.0, 0.0], disturbance_force=[0.0, 0.2, 0.0])
    sim.reset(s0)
    sim.step(u)
    np.testing.assert_array_equal(
        propagate(s0, u, wind=[1.0, 0.0, 0.0], force=[0.0, 0.2, 0.0]), sim.state)
    # Below the ground it keeps integrating (the simulator would have ended the run) ...
    low = propagate(state_at(0.135, v3=-1.0), [0.0, 0.0, 0.0])
    assert low[8] < TRUTH.ground_contact_height and low[9] < -1.0
    np.testing.assert_allclose(
        low, ref_propagate(state_at(0.135, v3=-1.0)[None], np.zeros((1, 3)))[0], rtol=1e-12)
    # ... and beyond the envelope (80°): a tilt of π/2 is a valid state of the map.
    tilted = propagate(state_at(2.0, th1=np.pi / 2), hover_point()[1])
    assert np.all(np.isfinite(tilted)) and tilted[1] > 0.0


def test_propagate_arguments_are_validated() -> None:
    S, U = _sample_box(3)
    with pytest.raises(ValueError, match=r"s must have shape \(10,\)"):
        propagate(np.zeros(9), [0.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"u must be finite"):
        propagate(np.zeros(10), [0.0, np.nan, 0.0])
    with pytest.raises(ValueError, match=r"S must have shape \(n, 10\)"):
        propagate_many(np.zeros((3, 9)), U)
    with pytest.raises(ValueError, match=r"U must have shape \(3, 3\), got \(2, 3\)"):
        propagate_many(S, U[:2])
    with pytest.raises(ValueError, match="S must be finite"):
        propagate_many(np.full((3, 10), np.inf), U)
    with pytest.raises(ValueError, match="1 ms"):
        propagate_many(S, U, substeps=10)
    with pytest.raises(ValueError, match="wind must have shape"):
        propagate_many(S, U, wind=[1.0])
    with pytest.raises(ValueError, match="thrust_scale"):
        propagate_many(S, U, thrust_scale=-1.0)
    with pytest.raises(TypeError, match="truth must be a QuadrotorTruth"):
        propagate_many(S, U, truth=object())  # type: ignore[arg-type]


# ------------------------------------------------------- physics changes mid-run


def test_set_truth_takes_effect_at_the_next_step() -> None:
    s0, u = hover_point(TRUTH)
    heavy = dataclasses.replace(TRUTH, mass=1.5 * TRUTH.mass)
    sim = quiet_sim(TRUTH)
    sim.reset(s0)
    for _ in range(5):
        sim.step(u)
    np.testing.assert_allclose(sim.state, s0, atol=1e-12)
    mid, t_mid = sim.state, sim.time
    sim.set_truth(heavy)
    assert sim.truth is heavy and sim.state[8] == mid[8] and sim.time == t_mid
    after = [sim.step(u) for _ in range(20)]
    assert after[-1][4] < 0.9  # it sinks at about g/3
    ref = ref_run(heavy, mid, [u.tolist()] * 20)
    np.testing.assert_allclose(sim.state, ref[-1][0], rtol=1e-12, atol=1e-12)
    sim.reset(s0)
    assert sim.truth is heavy  # reset keeps the truth
    with pytest.raises(TypeError, match="truth must be a QuadrotorTruth"):
        sim.set_truth({"mass": 2.0})  # type: ignore[arg-type]
    assert sim.truth is heavy


def test_thrust_scale_multiplies_the_thrust_force() -> None:
    s0, u = hover_point(TRUTH, 0.3)  # in ground effect
    sim = quiet_sim(TRUTH, wind=gust)
    assert sim.thrust_scale == 1.0
    sim.thrust_scale = 0.85
    cmds = commands(40, float(u[2]))
    got = sim_run(sim, s0, cmds)
    assert_runs_agree(got, ref_run(TRUTH, s0, cmds, wind=gust, scale=0.85))
    # A scaled thrust ratio is the same vehicle (up to the order of the products).
    weak = dataclasses.replace(TRUTH, thrust_ratio=0.85 * TRUTH.thrust_ratio)
    assert_runs_agree(got, sim_run(quiet_sim(weak, wind=gust), s0, cmds), rtol=1e-11)
    assert sim.thrust_scale == 0.85  # kept by reset (sim_run resets)
    # Settable every period; 0 leaves free fall.
    sim.reset(state_at(2.0))
    sim.thrust_scale = 0.0
    sim.step([0.0, 0.0, 18.0])
    np.testing.assert_allclose(sim.state, ref_run(TRUTH, state_at(2.0), [[0, 0, 18.0]], wind=gust,
                                               scale=0.0)[0][0],
                               rtol=1e-12, atol=1e-12)
    assert sim.state[9] < 0.0
    sim.thrust_scale = 1
    assert isinstance(sim.thrust_scale, float)
    for bad in (-0.1, math.nan, math.inf):
        with pytest.raises(ValueError, match="thrust_scale must be finite and >= 0"):
            sim.thrust_scale = bad
    for wrong in ("1.0x", None, True):
        with pytest.raises(TypeError, match="thrust_scale"):
            sim.thrust_scale = wrong  # type: ignore[assignment]
    assert sim.thrust_scale == 1.0


# ------------------------------------------------------------ tilt compensation

TH20 = math.radians(20.0)


def test_tilt_compensation_keeps_the_vertical_thrust_at_the_command() -> None:
    u_hover = true_hover_command(TRUTH, 1.0)
    assert true_hover_command(TILT_COMP, 1.0) == u_hover  # level hover unaffected
    np.testing.assert_array_equal(hover_point(TILT_COMP)[1], hover_point(TRUTH)[1])
    assert thrust_force(12.0, 1.0, TILT_COMP) == thrust_force(12.0, 1.0, TRUTH)
    pitched = state_at(1.0, th1=TH20)
    a_comp = dynamics(pitched, [0.0, 0.0, u_hover], TILT_COMP)
    a_plain = dynamics(pitched, [0.0, 0.0, u_hover], TRUTH)
    assert a_comp[9] == pytest.approx(0.0, abs=1e-12)
    assert a_plain[9] == pytest.approx(-GRAVITY * (1.0 - math.cos(TH20)), rel=1e-12)
    assert a_comp[1] == pytest.approx(GRAVITY * math.tan(TH20), rel=1e-12)
    # Saturation acts after the division: at 60° the hover command would need 2×, 27 N.
    ge = ground_effect_factor(1.03)
    a60 = dynamics(state_at(1.0, th1=math.radians(60.0)), [0.0, 0.0, u_hover], TILT_COMP)
    assert a60[9] == pytest.approx(TRUTH.thrust_ratio * 18.0 * ge * 0.5 / MASS - GRAVITY, rel=1e-12)
    # Beyond the floor (cos θ1 cos θ2 < 0.25) the division is by 0.25.
    th80 = math.radians(80.0)
    a80 = dynamics(state_at(1.0, th1=th80), [0.0, 0.0, 2.0], TILT_COMP)
    assert a80[9] == pytest.approx(TRUTH.thrust_ratio * 8.0 * ge * math.cos(th80) / MASS - GRAVITY,
                                   rel=1e-12)
    tumbling = dynamics(state_at(1.0, th1=math.pi / 2, th2=math.pi / 2), [0.0, 0.0, 4.0], TILT_COMP)
    assert np.all(np.isfinite(tumbling))


@pytest.mark.parametrize("compensated", [True, False])
def test_held_pitch_with_and_without_tilt_compensation(compensated: bool) -> None:
    truth = dataclasses.replace(TRUTH, tilt_compensation=compensated)
    # A steady 20° pitch of the attitude loop: θ̇ = 0 needs w = d1 θ, the command 2θ.
    s0 = state_at(1.0, th1=TH20, w1=TRUTH.attitude_d1 * TH20)
    c1 = TRUTH.attitude_d0 / TRUTH.attitude_n0 * TH20
    sim = quiet_sim(truth)
    sim.reset(s0)
    for _ in range(10):  # 0.25 s
        sim.step([c1, 0.0, true_hover_command(truth)])
    s = sim.state
    assert s[2] == pytest.approx(TH20, abs=1e-12)
    if compensated:
        assert abs(s[9]) < 1e-10 and abs(s[8] - 1.0) < 1e-11
    else:
        # Sinks at g (1 − cos 20°) ≈ 0.59 m/s² (the vertical drag is small at 0.15 m/s).
        assert s[9] == pytest.approx(-GRAVITY * (1.0 - math.cos(TH20)) * 0.25, rel=0.03)


# ------------------------------------------------------------------- compilation


def test_one_compiled_specialisation_per_kernel() -> None:
    """Every path passes the kernels the same argument types (see _kernels)."""
    s0, u = hover_point(TRUTH)
    ro = np.array(u)
    ro.setflags(write=False)
    for wind in ([0.1, 0.0, 0.0], gust, Gust(), None):
        sim = QuadrotorSimulator(wind=wind, disturbance_force=push, seed=0)
        sim.reset(s0)
        for cmd in (u, list(u), ro, np.array([0, 0, 14]), tuple(u)):
            sim.step(cmd)
        sim.thrust_scale = 0.9
        sim.set_truth(TILT_COMP)
        sim.step(u)
        _ = sim.ground_effect
    S, U = _sample_box(4)
    propagate_many(S.tolist(), U.astype(np.float32))
    propagate(S[0].astype(int), ro, wind=(1, 0, 0))
    dynamics(s0.tolist(), ro, wind=np.array([1, 2, 3]))
    assert Envelope().contains(s0.astype(np.float32))
    ground_effect_factor(1)
    thrust_force(10, 1)
    for name in SK.__all__:
        kernel = getattr(SK, name)
        if hasattr(kernel, "signatures"):
            assert len(kernel.signatures) <= 1, (name, kernel.signatures)
    assert len(SK.integrate_period.signatures) == 1
    assert len(SK.propagate_batch.signatures) == 1


def test_the_constructor_loads_the_kernel() -> None:
    """In a fresh process: the first step compiles nothing (a first load from the disk
    cache alone would be a latency spike of milliseconds)."""
    code = textwrap.dedent("""
        from lbmpc.quadrotor import _sim_kernels as K
        from lbmpc.quadrotor.simulator import QuadrotorSimulator
        assert len(K.integrate_period.signatures) == 0
        sim = QuadrotorSimulator(wind=lambda t: (0.1, 0.0, 0.0))
        assert len(K.integrate_period.signatures) == 1
        sim.reset()
        for _ in range(3):
            sim.step([0.0, 0.0, 14.0])
        assert len(K.integrate_period.signatures) == 1
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr

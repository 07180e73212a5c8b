"""rotorpy's multirotor (AscTec Hummingbird) as a plant (optional extra ``rotorpy``).

rotorpy integrates with scipy's solve_ivp in Python: a 25 ms period at the default
25 sub-steps costs tens of milliseconds (the project's simulator: microseconds), so the
runs here are short. The closed-loop numbers are printed (``pytest -s``) and recorded as
junit properties.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

pytest.importorskip("rotorpy")

from scipy.spatial.transform import Rotation

import lbmpc
from lbmpc import quadrotor as quad
from lbmpc.quadrotor.rotorpy_plant import (
    RotorpyPlant,
    hummingbird_params,
    nominal_attitude_gain,
)
from lbmpc.quadrotor.simulator import SimStatus
from lbmpc.simulation.closed_loop import status_name
from lbmpc.simulation.metrics import step_response

HOVER_X0 = np.array([0.0] * 8 + [1.0, 0.0])


def _model_run(u, periods):
    """The nominal model's states from hover at 1 m under a constant command."""
    model = quad.nominal_model()
    x = HOVER_X0.copy()
    out = []
    for _ in range(periods):
        x = model.A @ x + model.B @ np.asarray(u, dtype=float) + model.k
        out.append(x.copy())
    return np.array(out)


def _plant_run(plant, u, periods):
    plant.reset(HOVER_X0)
    out = []
    for _ in range(periods):
        plant.step(u)
        out.append(plant.state)
    return np.array(out)


def test_it_is_a_plant_with_the_quadrotors_signals():
    plant = RotorpyPlant()
    assert isinstance(plant, lbmpc.Plant)
    assert plant.dt == quad.DT == 0.025
    assert plant.signals == quad.signal_names()
    np.testing.assert_array_equal(plant.noise_std, quad.MOCAP_NOISE_STD)
    # The adapter's static gains: the paper's hover command hovers the 0.5 kg vehicle.
    assert hummingbird_params()["mass"] == 0.5
    assert plant.thrust_scale == pytest.approx(0.5 * 9.81 / quad.HOVER_THRUST)
    np.testing.assert_allclose(plant.hover_command, [0.0, 0.0, quad.HOVER_THRUST])
    assert plant.attitude_gain == pytest.approx(nominal_attitude_gain()) == pytest.approx(0.499, abs=1e-3)


def test_reset_maps_the_projects_state_to_rotorpys_and_back():
    x0 = np.array([0.3, -0.2, 0.1, 0.4, -0.5, 0.25, -0.15, -0.3, 1.7, 0.1])
    plant = RotorpyPlant(noise_std=[0.0] * 5)
    y = plant.reset(x0)
    np.testing.assert_allclose(plant.state, x0, atol=1e-12)
    np.testing.assert_allclose(y, x0[[0, 2, 4, 6, 8]], atol=1e-12)
    rp = plant.rotorpy_state
    np.testing.assert_allclose(rp["x"], [0.3, -0.5, 1.7])
    np.testing.assert_allclose(rp["v"], [-0.2, 0.25, 0.1])
    # rotorpy's (yaw, pitch, roll) = (0, θ1, −θ2); its body z axis leans as the project's
    # R_y(θ1) R_x(−θ2) e3 = (sin θ1 cos θ2, sin θ2, cos θ1 cos θ2).
    rot = Rotation.from_quat(rp["q"])
    np.testing.assert_allclose(rot.as_euler("ZYX"), [0.0, 0.1, 0.15], atol=1e-12)
    th1, th2 = 0.1, -0.15
    np.testing.assert_allclose(rot.apply([0.0, 0.0, 1.0]),
                               [np.sin(th1) * np.cos(th2), np.sin(th2), np.cos(th1) * np.cos(th2)])
    assert plant.status is SimStatus.OK and not plant.done


def test_the_hover_command_holds_hover_for_two_seconds():
    plant = RotorpyPlant(seed=0)
    plant.reset()
    ys, xs = [], []
    t0 = time.perf_counter()
    for _ in range(80):
        ys.append(plant.step(plant.hover_command))
        xs.append(plant.state)
    cost_us = (time.perf_counter() - t0) / 80 * 1e6
    xs, ys = np.array(xs), np.array(ys)
    drift = float(np.max(np.abs(xs - HOVER_X0)))
    print(f"\nrotorpy hover 2 s: max |x - hover| = {drift:.2e}, cost {cost_us:.0f} µs per period")
    assert plant.time == pytest.approx(2.0) and plant.status is SimStatus.OK
    assert drift < 1e-6  # the hover command is rotorpy's equilibrium: no drift at all
    # Motion-capture noise of the stated size (80 samples: within a factor 1.5).
    std = ys.std(axis=0)
    np.testing.assert_array_less(std, 1.5 * np.array(quad.MOCAP_NOISE_STD))
    np.testing.assert_array_less(np.array(quad.MOCAP_NOISE_STD) / 1.5, std)


@pytest.mark.parametrize("axis", [0, 1], ids=["pitch->x1", "roll->x2"])
def test_a_positive_tilt_command_moves_the_way_the_model_says(axis):
    """Pitch accelerates +x1 and roll +x2 in both, after one period and after four."""
    lat = (0, 4)[axis]  # position index of the axis; +1 speed, +2 angle, +3 angle rate
    other = (4, 0)[axis]
    u = np.array([0.0, 0.0, quad.HOVER_THRUST])
    u[axis] = 0.1
    model = _model_run(u, 4)
    plant_x = _plant_run(RotorpyPlant(noise_std=[0.0] * 5), u, 4)
    # One period: the model's B moves only the attitude states, both positive.
    assert model[0, lat + 2] > 0 and plant_x[0, lat + 2] > 0
    assert model[0, lat + 3] > 0 and plant_x[0, lat + 3] > 0
    # Four periods: speed and position positive in both, the other axis untouched.
    for x in (model[3], plant_x[3]):
        assert x[lat + 1] > 0 and x[lat] > 0
        assert abs(x[other]) < 1e-9 and abs(x[other + 1]) < 1e-9
    # The negative command mirrors it.
    u[axis] = -0.1
    np.testing.assert_allclose(_plant_run(RotorpyPlant(noise_std=[0.0] * 5), u, 4)[3, lat:lat + 4],
                               -plant_x[3, lat:lat + 4], rtol=1e-6, atol=1e-12)


def test_thrust_above_hover_climbs_at_about_the_models_rate():
    u = np.array([0.0, 0.0, quad.HOVER_THRUST + 1.0])
    model = _model_run(u, 10)[-1]
    plant_x = _plant_run(RotorpyPlant(noise_std=[0.0] * 5), u, 10)[-1]
    assert plant_x[9] > 0 and plant_x[8] > 1.0
    # Same thrust gain by construction (0.7 m/s² per N); rotorpy's induced-inflow damping
    # and 5 ms motors leave 0.88 of the model's climb rate after 0.25 s.
    assert 0.75 < plant_x[9] / model[9] < 1.0


def test_the_same_seed_gives_the_same_measurements():
    commands = [[0.05 * np.sin(k), -0.03 * np.cos(k), quad.HOVER_THRUST + 0.5 * np.sin(0.3 * k)]
                for k in range(6)]

    def run(seed):
        plant = RotorpyPlant(substeps=5)
        out = [plant.reset(HOVER_X0, seed=seed)]
        out += [plant.step(u) for u in commands]
        return np.array(out)

    np.testing.assert_array_equal(run(3), run(3))
    assert not np.array_equal(run(3), run(4))


def test_it_leaves_numpys_global_generator_alone():
    plant = RotorpyPlant(substeps=2)
    plant.reset(seed=0)
    # The legacy global generator is what rotorpy draws from, so it is what this checks.
    np.random.seed(7)  # noqa: NPY002
    expected = np.random.random_sample(3)  # noqa: NPY002
    np.random.seed(7)  # noqa: NPY002
    plant.step(plant.hover_command)  # rotorpy draws its motor noise from np.random
    np.testing.assert_array_equal(np.random.random_sample(3), expected)  # noqa: NPY002


def test_zero_thrust_ends_on_the_ground():
    plant = RotorpyPlant(seed=0)
    plant.reset()
    for _ in range(40):
        plant.step([0.0, 0.0, 0.0])
        if plant.done:
            break
    assert plant.done and plant.status is SimStatus.GROUND_CONTACT
    assert status_name(plant.status) == "ground_contact"
    # A fall of 0.87 m: 0.42 s in free fall, slightly longer behind the motors' lag.
    assert 0.40 <= plant.time <= 0.45 and plant.state[8] < 0.13
    with pytest.raises(RuntimeError, match="ended"):
        plant.step(plant.hover_command)


def test_wind_profiles_are_asked_each_substep_and_push_the_vehicle():
    class Gust:
        def __init__(self):
            self.calls = []

        def update(self, t, position):
            self.calls.append((t, np.array(position)))
            return np.array([3.0, 0.0, 0.0])

    gust = Gust()
    plant = RotorpyPlant(substeps=5, wind=gust, noise_std=[0.0] * 5)
    plant.reset()
    for _ in range(4):
        plant.step(plant.hover_command)
    assert len(gust.calls) == 1 + 4 * 5  # reset, then every sub-step
    assert gust.calls[-1][0] == pytest.approx(3.0 * 0.025 + 4 * 0.005)
    assert plant.state[1] > 0  # drag along the wind
    np.testing.assert_array_equal(plant.rotorpy_state["wind"], [3.0, 0.0, 0.0])


def test_bad_arguments_are_named():
    with pytest.raises(RuntimeError, match="reset"):
        RotorpyPlant().step([0.0, 0.0, 14.0])
    plant = RotorpyPlant()
    plant.reset()
    with pytest.raises(ValueError, match="u must"):
        plant.step([0.0, 0.0])
    with pytest.raises(ValueError, match="u must"):
        plant.step([0.0, np.nan, 14.0])
    with pytest.raises(ValueError, match="x0 must have x3"):
        plant.reset([0.0] * 8 + [0.05, 0.0])
    with pytest.raises(ValueError, match="envelope"):
        plant.reset([20.0] + [0.0] * 7 + [1.0, 0.0])
    for kwargs, name in (({"thrust_scale": -1.0}, "thrust_scale"), ({"attitude_gain": 0.0}, "attitude_gain"),
                         ({"substeps": 0}, "substeps"), ({"noise_std": [-1.0] * 5}, "noise_std"),
                         ({"wind": [1.0, 2.0]}, "wind"), ({"ground_height": -0.1}, "ground_height")):
        with pytest.raises(ValueError, match=name):
            RotorpyPlant(**kwargs)


#: The 1 m step on x1: hover at (0, 0, 1 m), the set point jumps to (1, 0, 1 m) at 0.25 s.
STEP_AT = 0.25
STEP_DURATION = 3.5


@pytest.mark.parametrize("kind", ["lbmpc", "linear"])
def test_the_mpcs_fly_a_one_metre_step_on_rotorpy(kind, record_property):
    schedule = lbmpc.SetpointSchedule([0.0, STEP_AT], [[0.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    plant = RotorpyPlant()
    ctrl = quad.make_controller(kind)
    t0 = time.perf_counter()
    traj = lbmpc.run_closed_loop(plant, ctrl, schedule, STEP_DURATION, x0=HOVER_X0, seed=1)
    wall = time.perf_counter() - t0
    x = traj.x_true
    j = int(np.searchsorted(traj.t, STEP_AT - 1e-9))
    m = step_response(traj.t[j:], x[j:, 0], 0.0, 1.0)
    end_x1, end_x3 = float(x[-1, 0]), float(x[-1, 8])
    height_dev = float(np.max(np.abs(x[:, 8] - 1.0)))
    tilt = float(np.degrees(np.max(np.abs(x[:, 2]))))
    fallbacks = int(np.sum(traj.info["status"] != "optimal"))
    numbers = {"overshoot_pct": m.overshoot_pct, "rise_time": m.rise_time,
               "settling_time": m.settling_time, "end_x1": end_x1, "end_height_offset": end_x3 - 1.0,
               "max_height_deviation": height_dev, "max_tilt_deg": tilt, "fallbacks": fallbacks,
               "max_abs_beta": float(np.max(np.abs(traj.info["beta"]))), "wall_s": wall}
    for key, value in numbers.items():
        record_property(f"{kind}_{key}", value)
    print(f"\n{kind} on rotorpy, 1 m step: " + ", ".join(f"{k} {v:.4g}" for k, v in numbers.items()))
    assert traj.meta["plant_status"] == "ok" and len(traj) == round(STEP_DURATION / quad.DT)
    assert fallbacks == 0
    assert abs(end_x1 - 1.0) < 0.02 and abs(end_x3 - 1.0) < 0.01  # 3.25 s after the step
    assert m.overshoot_pct < 5.0 and m.settling_time < 3.0
    assert height_dev < 0.05

"""The fault library (lbmpc.quadrotor.faults): each fault against a hand-computed expectation."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lbmpc.quadrotor.faults import (
    CommandDelay,
    Dropout,
    FaultyPlant,
    FrozenSensor,
    Gust,
    MassChange,
    Outlier,
    ThrustLoss,
    WindField,
    fault_from_dict,
)
from lbmpc.quadrotor.simulator import QuadrotorSimulator, QuadrotorTruth, true_hover_command

TRUTH = QuadrotorTruth()
HOVER = np.array([0.0, 0.0, true_hover_command(TRUTH)])
QUIET = np.zeros(5)


def quiet(truth: QuadrotorTruth = TRUTH) -> QuadrotorSimulator:
    return QuadrotorSimulator(truth, noise_std=QUIET)


def fly(plant: FaultyPlant, n: int, u: np.ndarray = HOVER) -> np.ndarray:
    ys = [plant.reset()]
    for _ in range(n):
        ys.append(plant.step(u))
    return np.array(ys)


def test_no_fault_is_the_plant_itself() -> None:
    a = fly(FaultyPlant(QuadrotorSimulator(seed=3), []), 40)
    sim = QuadrotorSimulator(seed=3)
    b = [sim.reset()] + [sim.step(HOVER) for _ in range(40)]
    np.testing.assert_array_equal(a, np.array(b))


def test_outlier_hits_one_sample_of_one_channel() -> None:
    clean = fly(FaultyPlant(quiet(), []), 10)
    bad = fly(FaultyPlant(quiet(), [Outlier(time=0.1, channel=4, size=-1.0)]), 10)
    diff = bad - clean
    assert np.count_nonzero(diff) == 1
    assert diff[4, 4] == pytest.approx(-1.0)  # sample 4 is taken at 0.1 s


def test_dropout_and_frozen_sensor_windows() -> None:
    y = fly(FaultyPlant(quiet(), [Dropout(start=0.05, duration=0.05)]), 6)
    assert np.all(np.isnan(y[2:4])) and np.all(np.isfinite(y[[0, 1, 4, 5, 6]]))
    y = fly(FaultyPlant(quiet(), [Dropout(start=0.0, duration=1.0, channels=(0, 4))]), 3)
    assert np.all(np.isnan(y[:, [0, 4]])) and np.all(np.isfinite(y[:, [1, 2, 3]]))
    sim = quiet()
    plant = FaultyPlant(sim, [FrozenSensor(start=0.05, duration=0.075)])
    y = [plant.reset(np.r_[np.zeros(8), 1.0, 0.0])]
    for _ in range(6):
        y.append(plant.step([0.0, 0.0, 0.0]))  # free fall: the height changes every period
    y = np.array(y)
    np.testing.assert_array_equal(y[2], y[1])
    np.testing.assert_array_equal(y[4], y[1])  # 0.05, 0.075, 0.1 repeat the 0.025 sample
    assert y[5, 4] < y[4, 4]  # then it moves again


def test_a_user_fault_acts_whenever_it_likes() -> None:
    """Regression: the wrapper skips the library's faults outside their windows; a
    subclass (or a hook assigned to an instance) must still be called at every sample."""
    from lbmpc.quadrotor.faults import Fault

    class LateSpike(Fault):
        kind = "outlier"

        def measure(self, t, y, last):
            if abs(t - 0.2) < 1e-9:
                y[0] += 1.0

    clean = fly(FaultyPlant(quiet(), []), 10)
    diff = fly(FaultyPlant(quiet(), [LateSpike()]), 10) - clean
    assert np.count_nonzero(diff) == 1 and diff[8, 0] == pytest.approx(1.0)

    hooked = Fault.__new__(Fault)
    hooked.kind = "dropout"  # type: ignore[misc]
    hooked.measure = lambda t, y, last: y.__setitem__(1, np.nan) if t > 0.1 else None  # type: ignore[method-assign]
    y = fly(FaultyPlant(quiet(), [hooked]), 10)
    assert np.all(np.isnan(y[5:, 1])) and np.all(np.isfinite(y[:5, 1]))


def test_command_delay() -> None:
    sim = quiet()
    plant = FaultyPlant(sim, [CommandDelay(samples=2)])
    plant.reset()
    cmds = [np.array([0.0, 0.0, v]) for v in (10.0, 11.0, 12.0, 13.0)]
    applied = []
    for u in cmds:
        plant.step(u)
        applied.append(plant.applied_command[2])
    assert applied == [10.0, 10.0, 10.0, 11.0]


def test_thrust_loss_step_and_ramp_and_mass_change() -> None:
    sim = quiet()
    plant = FaultyPlant(sim, [ThrustLoss(start=0.05, fraction=0.2)])
    plant.reset()
    for _ in range(2):
        plant.step(HOVER)
    assert sim.thrust_scale == 1.0
    plant.step(HOVER)
    assert sim.thrust_scale == pytest.approx(0.8)
    ramp = ThrustLoss(start=1.0, fraction=0.2, ramp=2.0)
    assert ramp.scale_at(0.5) == 1.0 and ramp.scale_at(2.0) == pytest.approx(0.9)
    assert ramp.scale_at(10.0) == pytest.approx(0.8)
    sim = quiet()
    plant = FaultyPlant(sim, [MassChange(start=0.025, fraction=-0.13)])
    plant.reset()
    plant.step(HOVER)
    assert sim.truth.mass == TRUTH.mass
    plant.step(HOVER)
    assert sim.truth.mass == pytest.approx(0.87 * TRUTH.mass)
    # A lighter vehicle climbs at the old hover command; reset restores the vehicle.
    for _ in range(40):
        plant.step(HOVER)
    assert sim.state[9] > 0.5
    plant.reset()
    assert sim.truth.mass == TRUTH.mass and sim.thrust_scale == 1.0


def test_physical_faults_need_the_plant_hooks() -> None:
    class Bare:
        dt = 0.025

    with pytest.raises(TypeError, match="thrust_scale / set_truth"):
        FaultyPlant(Bare(), [ThrustLoss(0.0, 0.1)])


@pytest.mark.parametrize("fault", [
    Dropout(1.0, 0.5), Dropout(1.0, 0.5, channels=(1, 2)), Outlier(2.0, 3, -1.5),
    FrozenSensor(0.5, 0.25), CommandDelay(2, 1.0), ThrustLoss(3.0, 0.15, 4.0),
    MassChange(5.0, 0.1)])
def test_round_trip(fault) -> None:
    assert fault_from_dict(fault.to_dict()) == fault


def test_bad_fault_arguments_name_them() -> None:
    with pytest.raises(ValueError, match="fraction must lie in"):
        ThrustLoss(0.0, 1.2)
    with pytest.raises(ValueError, match="duration must be finite and > 0"):
        Dropout(0.0, 0.0)
    with pytest.raises(ValueError, match="samples must be an integer >= 1"):
        CommandDelay(0)
    with pytest.raises(ValueError, match="unknown fault kind"):
        fault_from_dict({"kind": "gremlin"})


def test_wind_field_gust_shape_and_simulator_use() -> None:
    g = Gust(start=1.0, duration=2.0, amplitude=(2.0, 0.0, -1.0))
    w = WindField(mean=(0.5, 0.0, 0.0), gusts=(g,))
    v = w.sample(np.array([0.5, 1.0, 2.0, 3.0, 3.5]))
    np.testing.assert_allclose(v[:, 0], [0.5, 0.5, 2.5, 0.5, 0.5])
    np.testing.assert_allclose(v[2, 2], -1.0)
    assert WindField.from_dict(w.to_dict()) == w
    # The simulator uses it as a sampled input: a tailwind pushes the vehicle.
    sim = QuadrotorSimulator(TRUTH, noise_std=QUIET, wind=WindField(mean=(3.0, 0.0, 0.0)))
    sim.reset()
    for _ in range(40):
        sim.step(HOVER)
    assert sim.state[1] > 0.1
    calm = dataclasses.replace(TRUTH, drag_linear=0.0, drag_quadratic=0.0)
    sim = QuadrotorSimulator(calm, noise_std=QUIET, wind=WindField(mean=(3.0, 0.0, 0.0)))
    sim.reset()
    sim.step(HOVER)
    assert sim.state[1] == 0.0  # no drag, no push


class _Sampled:
    """A wind field behind a plain ``sample`` method: the simulator's generic sampled path
    (one ``sample`` call per period), against which its compiled gusts are checked."""

    def __init__(self, field: WindField) -> None:
        self.field = field

    def sample(self, times: np.ndarray) -> np.ndarray:
        return self.field.sample(times)


@dataclasses.dataclass(frozen=True)
class _Still(WindField):
    """A subclass with its own ``sample``: the simulator must call it."""

    def sample(self, times: np.ndarray) -> np.ndarray:
        return np.zeros((len(times), 3))


def _gusty_field(seed: int) -> WindField:
    rng = np.random.default_rng(seed)
    starts = np.r_[rng.uniform(0.0, 2.0, 10), 0.5, 0.5, 1.0]  # overlapping, and on a period
    durations = np.r_[rng.uniform(0.004, 1.0, 10), 0.025, 0.001, 0.3]  # within one period too
    amps = rng.normal(0.0, 2.0, (starts.size, 3))
    return WindField(tuple(rng.normal(0.0, 1.0, 3)),
                     tuple(Gust(s, d, tuple(a)) for s, d, a in zip(starts, durations, amps, strict=True)))


@pytest.mark.parametrize("substeps", [25, 40])
def test_the_simulator_evaluates_a_wind_field_as_its_sample_does(substeps: int) -> None:
    """Bit for bit: the kernel's gusts (wind and force) against ``WindField.sample`` called
    through the generic sampled-input path, over gusts that overlap, start on a period and
    last less than one."""
    field = _gusty_field(1)
    push = _gusty_field(2)
    runs = []
    for wind, force in ((field, push), (_Sampled(field), _Sampled(push))):
        sim = QuadrotorSimulator(TRUTH, wind=wind, disturbance_force=force, seed=4,
                                 substeps=substeps)
        ys = [sim.reset()]
        states = []
        for i in range(100):  # 2.5 s: every gust comes and goes
            ys.append(sim.step(HOVER + np.array([0.02 * np.sin(0.1 * i), 0.0, 0.5 * np.cos(0.2 * i)])))
            states.append(sim.state)
        runs.append((np.array(ys), np.array(states), sim.status))
    (y_k, s_k, st_k), (y_s, s_s, st_s) = runs
    assert y_k.tobytes() == y_s.tobytes()
    assert s_k.tobytes() == s_s.tobytes()
    assert st_k == st_s
    assert np.ptp(s_k[:, 1]) > 0.05  # the gusts did push the vehicle


def test_a_wind_field_without_gusts_and_a_subclass() -> None:
    """No gusts: the mean as a constant. A subclass's own ``sample`` is what blows."""
    still = _Still(mean=(3.0, 0.0, 0.0), gusts=(Gust(0.0, 1.0, (1.0, 0.0, 0.0)),))
    sim = QuadrotorSimulator(TRUTH, noise_std=QUIET, wind=still)
    sim.reset()
    for _ in range(10):
        sim.step(HOVER)
    calm = quiet()
    calm.reset()
    for _ in range(10):
        calm.step(HOVER)
    assert sim.state.tobytes() == calm.state.tobytes()
    steady = [QuadrotorSimulator(TRUTH, wind=w, seed=3) for w in
              (WindField(mean=(0.5, -1.0, 0.25)), [0.5, -1.0, 0.25])]
    out = []
    for s in steady:
        s.reset()
        out.append(np.array([s.step(HOVER) for _ in range(20)]))
    assert out[0].tobytes() == out[1].tobytes()


def test_the_wrapper_delivers_its_own_copy_of_the_measurement() -> None:
    """A plant that returns one buffer (a list, or the same array) every step: what the
    wrapper delivered earlier does not change, with or without measurement faults."""

    class Reuse:
        dt = 0.025

        def __init__(self, as_list: bool) -> None:
            self.buf = np.zeros(5)
            self.as_list = as_list
            self.state = np.zeros(10)
            self.done = False
            self.status = "ok"

        def reset(self, x0: object = None, *, seed: object = None) -> object:
            self.buf[:] = 0.0
            return self.buf.tolist() if self.as_list else self.buf

        def step(self, u: np.ndarray) -> object:
            self.buf += 1.0
            return self.buf.tolist() if self.as_list else self.buf

    for as_list in (False, True):
        for faults in ((), (Outlier(0.05, 0, 10.0),)):
            plant = FaultyPlant(Reuse(as_list), faults)
            ys = [plant.reset()]
            ys += [plant.step(HOVER) for _ in range(3)]
            assert all(type(y) is np.ndarray and y.dtype == np.float64 for y in ys)
            expected = np.arange(4.0)[:, None] * np.ones(5)
            if faults:
                expected[2, 0] += 10.0
            np.testing.assert_array_equal(np.array(ys), expected)
            assert not np.shares_memory(ys[-1], plant.plant.buf)


def test_a_gust_that_is_not_a_gust_is_refused_by_the_wind_field() -> None:
    """Regression (review): a tuple among the gusts was accepted and failed later, in
    the simulator's constructor, with an AttributeError."""
    from lbmpc.quadrotor.faults import WindField

    with pytest.raises(TypeError, match=r"gusts\[0\] must be a Gust"):
        WindField((0.0, 0.0, 0.0), [(1.0, 1.0, (1.0, 0.0, 0.0))])

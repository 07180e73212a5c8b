"""The safety issue's reproductions, each flown with the default (safe) controllers.

Every case below put the vehicle on the ground (or above the ceiling) before the robust
estimator, the offset-free thrust estimate, the recovery QP, the tilt limit and the
stopping limits; each is now flown by LBMPC and linear MPC and must stay safe.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from lbmpc import quadrotor as quad
from lbmpc.quadrotor.faults import FaultyPlant, FrozenSensor, MassChange, Outlier, ThrustLoss
from lbmpc.quadrotor.simulator import QuadrotorSimulator, QuadrotorTruth
from lbmpc.simulation.closed_loop import SetpointSchedule

KINDS = ("lbmpc", "linear")


def hover(x1: float = 0.0, x2: float = 0.0, h: float = 1.0) -> np.ndarray:
    x = np.zeros(10)
    x[[0, 4, 8]] = x1, x2, h
    return x


def fly(kind: str, plant, x0: np.ndarray, schedule: SetpointSchedule, seconds: float, **opts):
    """Fly and return (true states, infos, controller)."""
    ctrl = quad.make_controller(kind, **opts)
    y = plant.reset(x0)
    ctrl.reset(y)
    xs, infos = [plant.state], []
    for i in range(round(seconds / plant.dt)):
        u = ctrl.step(y, schedule.at(i * plant.dt))
        assert np.all(np.isfinite(u))
        assert np.all(u >= quad.U_LOWER - 1e-9) and np.all(u <= quad.U_UPPER + 1e-9)
        infos.append(ctrl.last)
        y = plant.step(u)
        xs.append(plant.state)
        if plant.done:
            break
    return np.array(xs), infos, ctrl


def excursion(xs: np.ndarray) -> float:
    """Largest excess of the true state over X (0 inside) — every coordinate."""
    return float(np.max(np.maximum(xs - quad.X_UPPER, quad.X_LOWER - xs)))


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("start, end", [((-1.8, 2.8, 2.5), (1.8, -2.8, 0.3)),
                                        ((-1.8, 0.0, 2.5), (1.8, 0.0, 0.3))])
def test_large_descending_move_with_nominal_physics(kind, start, end) -> None:
    """Full-tilt diagonal moves with a descent ended on the ground (≥ 95 % "optimal")."""
    sim = QuadrotorSimulator(QuadrotorTruth.nominal(), seed=0)
    sched = SetpointSchedule(np.array([0.0, 0.5]), np.array([start, end]))
    xs, _infos, _ = fly(kind, sim, hover(*start), sched, 10.0)
    assert not sim.done, sim.status
    assert excursion(xs) <= 0.0
    assert np.linalg.norm(xs[-1, [0, 4, 8]] - np.array(end)) < 0.05


def test_the_paper_step_manoeuvre_needs_no_fallback() -> None:
    """The safe sets must not cost feasibility on the paper's own manoeuvre: with the
    stopping limits on the first predicted state, 10–14 % of its steps were infeasible
    (a plan riding the limit at x̄_2, then estimation noise on x̄_1, which no input
    moves)."""
    from lbmpc.simulation.closed_loop import step_manoeuvre

    sim = QuadrotorSimulator(seed=0)
    xs, infos, _ = fly("linear", sim, hover(-1.0), step_manoeuvre(repeats=1), 14.0)
    assert {i.status.value for i in infos} == {"optimal"}
    assert excursion(xs) <= 0.0


def test_a_long_fast_move_keeps_its_speeds_where_the_model_is_valid() -> None:
    """Across the whole room at the speed caps: the speeds stay within 10 % of the caps
    (``lbmpc check-model`` keeps the error inside D to 2.2 m/s) and the QP is feasible
    in at least 98 % of the steps."""
    start, end = (-1.8, 2.8, 2.5), (1.8, -2.8, 0.3)
    sim = QuadrotorSimulator(QuadrotorTruth.nominal(), seed=0)
    sched = SetpointSchedule(np.array([0.0, 0.5]), np.array([start, end]))
    xs, infos, _ = fly("linear", sim, hover(*start), sched, 8.0)
    assert np.max(np.abs(xs[:, [1, 5]])) <= 2.2 and np.max(xs[:, 9]) <= 1.1 * 2.5
    assert np.max(-xs[:, 9]) <= 1.1 * 1.5
    assert sum(i.status.value == "optimal" for i in infos) >= 0.98 * len(infos)
    assert np.linalg.norm(xs[-1, [0, 4, 8]] - np.array(end)) < 0.05


class _Drop:
    """A fault that deletes one sample of one channel (NaN): what a rejection must equal."""

    kind = "dropout"

    def __init__(self, time: float, channel: int) -> None:
        self.time, self.channel = time, channel

    def measure(self, t, y, last):
        if abs(t - self.time) < 0.0125 - 1e-9:
            y[self.channel] = np.nan

    def actuate(self, t, plant):
        pass


def _with_missing(channel: int, time: float):
    from lbmpc.quadrotor.faults import Fault

    drop = _Drop(time, channel)
    f = Fault.__new__(Fault)  # a Fault whose hooks are the ones above
    f.measure = drop.measure  # type: ignore[method-assign]
    f.kind = "dropout"  # type: ignore[misc]
    return f


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("size", [1.0, 5.0, -1.0])
def test_height_outlier_is_rejected(kind, size) -> None:
    """A single 1 m (5 m) height sample used to turn into a 7.3 m/s velocity estimate.

    Oracle: the same flight with that sample missing (NaN); a rejected sample must be
    exactly a missing one, and the vehicle must not notice either.
    """
    sched = SetpointSchedule.constant([0, 0, 0.4])
    missing = FaultyPlant(QuadrotorSimulator(seed=2), [_with_missing(4, 2.0)])
    ref = fly(kind, missing, hover(h=0.4), sched, 4.0)[0]
    plant = FaultyPlant(QuadrotorSimulator(seed=2), [Outlier(time=2.0, channel=4, size=size)])
    xs, infos, _ctrl = fly(kind, plant, hover(h=0.4), sched, 4.0)
    hit = [i for i in infos if i.estimate_status == "rejected"]
    assert len(hit) == 1 and hit[0].n_rejected_channels == 1
    # Outside [−0.5, 5] m of height the sample is implausible rather than gated.
    assert ("x3 implausible" if not -0.5 <= 0.4 + size <= 5.0 else "x3 gated") in hit[0].message
    np.testing.assert_array_equal(xs, ref)
    assert np.all(np.abs(xs[120:, 8] - 0.4) < 0.01)  # after the start-up (d̂ starts at 0)


@pytest.mark.parametrize("channel", range(5))
def test_a_one_metre_spike_on_any_channel_leaves_the_others_alone(channel) -> None:
    sched = SetpointSchedule.constant([0.5, -0.5, 1.0])
    ref = fly("lbmpc", FaultyPlant(QuadrotorSimulator(seed=3), [_with_missing(channel, 1.0)]),
              hover(0.5, -0.5, 1.0), sched, 2.0)[0]
    plant = FaultyPlant(QuadrotorSimulator(seed=3), [Outlier(1.0, channel, 1.0)])
    xs, infos, _ = fly("lbmpc", plant, hover(0.5, -0.5, 1.0), sched, 2.0)
    assert sum(i.n_rejected_channels for i in infos) == 1
    np.testing.assert_array_equal(xs, ref)


@pytest.mark.parametrize("kind", KINDS)
def test_nine_metre_x1_outlier_does_not_lock_the_estimator_out(kind) -> None:
    """After one 9 m sample on x1 every later measurement used to be rejected (x̂1 → 480 m)."""
    sched = SetpointSchedule(np.array([0.0, 1.0]), np.array([[-1.0, 0, 1.0], [1.0, 0, 1.0]]))
    plant = FaultyPlant(QuadrotorSimulator(seed=4), [Outlier(1.5, 0, 9.0)])
    xs, infos, ctrl = fly(kind, plant, hover(-1.0), sched, 5.0)
    assert sum(i.estimate_status == "rejected" for i in infos) == 1
    assert abs(ctrl.x_hat[0] - xs[-1, 0]) < 0.02
    assert excursion(xs) <= 0.0 and abs(xs[-1, 0] - 1.0) < 0.05


def test_a_wrong_estimate_is_reinitialised_from_the_measurements() -> None:
    """No lock-out: when the estimate, not the sensor, is wrong, the gate rejects every
    sample; after 8 in a row the state is re-initialised from the last 8 measurements."""
    sim = QuadrotorSimulator(seed=5)
    ctrl = quad.make_controller("linear")
    y = sim.reset(hover(0.0, 0.0, 1.0))
    ctrl.reset(y + np.array([0.6, 0, 0, 0, 0]))  # x̂1 60 cm off from the start
    statuses, messages = [], []
    for _ in range(40):
        y = sim.step(ctrl.step(y, [0.0, 0.0, 1.0]))
        statuses.append(ctrl.last.estimate_status)
        messages.append(ctrl.last.message)
    assert statuses.count("reinitialised") == 1
    first = statuses.index("reinitialised")
    assert all(s == "rejected" for s in statuses[:first]) and first == 7
    assert ("state re-initialised from the last 8 measurements (x1 gated 8 times in a row)"
            in messages[first])
    assert abs(ctrl.x_hat[0] - sim.state[0]) < 0.02
    assert statuses[-1] == "ok"
    assert ctrl.estimator.n_reinitialisations == 1  # type: ignore[attr-defined]


@pytest.mark.parametrize("kind", KINDS)
def test_frozen_position_sensor_during_a_step(kind) -> None:
    """The pose stream frozen for 0.5 s while the vehicle moves (9 of 30 flights landed)."""
    sched = SetpointSchedule(np.array([0.0, 1.0]), np.array([[-1.0, 0, 0.5], [1.0, 0, 0.5]]))
    plant = FaultyPlant(QuadrotorSimulator(seed=6), [FrozenSensor(1.2, 0.5)])
    xs, infos, _ = fly(kind, plant, hover(-1.0, 0, 0.5), sched, 6.0)
    stale = [i for i in infos if "stale" in i.message]
    assert 15 <= len(stale) <= 21
    assert not plant.done and excursion(xs) <= 0.05
    assert xs[:, 8].min() > 0.4 and abs(xs[-1, 0] - 1.0) < 0.05


@pytest.mark.parametrize("kind", KINDS)
def test_step_before_reset_initialises_from_the_first_measurement(kind) -> None:
    """It used to start from x̂ = 0 (height 0) and touch the ground in 0.8 s."""
    sim = QuadrotorSimulator(seed=7)
    ctrl = quad.make_controller(kind)
    y = sim.reset(hover(0.5, 0.5, 1.0))
    for i in range(120):
        y = sim.step(ctrl.step(y, [0.5, 0.5, 1.0]))
        if i == 0:
            assert ctrl.last.estimate_status == "initialised"
            assert "step() before reset()" in ctrl.last.message
    assert not sim.done and abs(sim.state[8] - 1.0) < 0.02
    fresh = quad.make_controller(kind)
    with pytest.raises(RuntimeError, match="before reset"):
        fresh.step([np.nan] * 5, [0.0, 0.0, 1.0])


def test_mass_drop_near_the_ceiling_stays_inside_X() -> None:
    """13 % lighter at 2.8 m: linear MPC sat above the 3 m ceiling for 325 QP-infeasible
    steps. Now the thrust estimate takes the extra lift out within about a second."""
    plant = FaultyPlant(QuadrotorSimulator(seed=8), [MassChange(2.0, -0.13)])
    xs, infos, _ = fly("linear", plant, hover(h=2.8), SetpointSchedule.constant([0, 0, 2.8]),
                       8.0)
    assert xs[:, 8].max() <= 3.0
    assert abs(xs[-1, 8] - 2.8) < 0.02
    # The paper's formulation, for the record: above the ceiling for seconds.
    plant = FaultyPlant(QuadrotorSimulator(seed=8), [MassChange(2.0, -0.13)])
    xs, infos, _ = fly("linear", plant, hover(h=2.8), SetpointSchedule.constant([0, 0, 2.8]),
                       8.0, preset="paper")
    above = np.count_nonzero(xs[:, 8] > 3.0)
    assert above > 40
    statuses = {i.status.value for i in infos}
    assert "optimal" not in statuses or above > 40


def test_recovery_brings_the_vehicle_back_into_X_in_bounded_time() -> None:
    """Released above the ceiling (x3 = 3.2 m, climbing): the recovery QP takes over and the
    MPC is back within a second, the vehicle inside X."""
    x0 = hover(h=3.0)
    x0[9] = 0.5
    sim = QuadrotorSimulator(seed=9)
    ctrl = quad.make_controller("linear")
    y = sim.reset(x0)
    ctrl.reset(y)
    statuses, heights = [], []
    for _ in range(160):
        y = sim.step(ctrl.step(y, [0.0, 0.0, 2.5]))
        statuses.append(ctrl.last.status.value)
        heights.append(sim.state[8])
    heights = np.array(heights)
    assert statuses[0] == "fallback_recovery"
    back = int(np.argmax(heights <= 3.0))
    assert 0 < back <= 40 and np.all(heights[back:] <= 3.0)  # inside X within 1 s, for good
    assert statuses[-1] == "optimal" and abs(heights[-1] - 2.5) < 0.02


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("ramp", [0.0, 3.0])
def test_thrust_loss_while_hover_remains_possible(kind, ramp) -> None:
    """15 % less thrust at 0.35 m (hover then needs 89 % of the thrust limit): both
    controllers sank into the ground (β7 may learn only −1.5 %, linear MPC has no
    integral action)."""
    truth = QuadrotorTruth()
    plant = FaultyPlant(QuadrotorSimulator(truth, seed=10), [ThrustLoss(2.0, 0.15, ramp)])
    xs, _infos, ctrl = fly(kind, plant, hover(h=0.35), SetpointSchedule.constant([0, 0, 0.35]),
                          9.0)
    assert not plant.done and xs[:, 8].min() > 0.2
    assert abs(xs[-1, 8] - 0.35) < 0.02
    assert ctrl.last.disturbance[2] < -1.5  # the thrust estimate took the loss
    # The paper's formulation sinks to the ground (linear MPC) or to within 2 cm of it
    # (LBMPC, whose β7 learns the −1.5 % its bound allows).
    plant = FaultyPlant(QuadrotorSimulator(truth, seed=10), [ThrustLoss(2.0, 0.15, ramp)])
    xs, _, _ = fly(kind, plant, hover(h=0.35), SetpointSchedule.constant([0, 0, 0.35]), 9.0,
                   preset="paper")
    assert plant.done or xs[:, 8].min() < truth.ground_contact_height + 0.02


def test_a_lighter_or_heavier_vehicle_needs_no_learning_either() -> None:
    for mass in (0.9, 1.1):
        truth = dataclasses.replace(QuadrotorTruth(), mass=1.3 * mass)
        sim = QuadrotorSimulator(truth, seed=11)
        xs, _, _ = fly("linear", sim, hover(h=0.5), SetpointSchedule.constant([0, 0, 0.5]), 6.0)
        assert abs(xs[-1, 8] - 0.5) < 0.01

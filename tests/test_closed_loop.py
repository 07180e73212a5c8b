"""Observer, LQR controller, closed-loop runner, trajectory I/O and metrics."""

import numpy as np
import pytest

from lbmpc import quadrotor as q
from lbmpc.learning.observer import LuenbergerObserver, observer_gain
from lbmpc.mpc.lqr import Controller, LQRController
from lbmpc.simulation.closed_loop import (
    SetpointSchedule,
    Trajectory,
    run_closed_loop,
    step_manoeuvre,
)
from lbmpc.simulation.metrics import constraint_violation, rms_error, step_metrics, step_response
from lbmpc.simulation.plants import LinearAffinePlant


def hover_state(x1=-1.0, height=1.0):
    x = np.zeros(10)
    x[0], x[8] = x1, height
    return x


def test_observer_error_decays_at_placed_rate():
    m = q.nominal_model()
    obs = LuenbergerObserver(m, q.observer_gain_quadrotor())
    x = hover_state()
    obs.reset(x + 0.05)
    u = q.steady_state().u_s([-1.0, 0.0, 1.0])
    # Slowest pole |0.85 ± 0.4i| = 0.94: 400 steps shrink the error by 1e-11.
    for _ in range(400):
        obs.update(m.C @ x, u)
        x = m.step(x, u)
    np.testing.assert_allclose(obs.x_hat, x, atol=1e-8)


def test_observer_rejects_nan_measurement_without_nan_estimate():
    m = q.nominal_model()
    obs = LuenbergerObserver(m, q.observer_gain_quadrotor())
    obs.reset(hover_state())
    y = np.full(5, np.nan)
    obs.update(y, q.steady_state().u0)
    assert np.all(np.isfinite(obs.x_hat)) and obs.rejected == 1


def test_observer_gain_rejects_unstable_poles():
    with pytest.raises(ValueError, match="inside the unit circle"):
        observer_gain(np.eye(2), np.eye(2), [1.2, 0.3])


def test_lqr_controller_is_a_controller_and_matches_feedback_law():
    ctrl = q.make_controller("lqr")
    assert isinstance(ctrl, Controller)
    assert isinstance(ctrl, LQRController)
    y0 = q.nominal_model().C @ hover_state()
    ctrl.reset(y0)
    u = ctrl.step(y0, [0.0, 0.0, 1.0])
    K = ctrl.K
    x_hat = hover_state()
    expected = q.steady_state().u_s([0, 0, 1.0]) + K @ (x_hat - q.steady_state().x_s([0, 0, 1.0]))
    np.testing.assert_allclose(u, np.clip(expected, q.U_LOWER, q.U_UPPER), atol=1e-12)
    assert ctrl.last.status in ("ok", "clipped")


def test_lqr_controller_bad_setpoint_shape():
    ctrl = q.make_controller("lqr")
    ctrl.reset(np.zeros(5))
    with pytest.raises(ValueError, match=r"setpoint must have shape \(3,\), got \(2,\)"):
        ctrl.step(np.zeros(5), [0.0, 1.0])


def test_schedule_and_step_manoeuvre():
    s = step_manoeuvre(repeats=2, settle=2.0, hold=3.5)
    np.testing.assert_allclose(s.times, [0, 2, 5.5, 9, 12.5])
    np.testing.assert_allclose(s.at(0.0), [-1, 0, 1])
    np.testing.assert_allclose(s.at(2.0), [1, 0, 1])
    np.testing.assert_allclose(s.at(6.0), [-1, 0, 1])
    with pytest.raises(ValueError, match="strictly increasing"):
        SetpointSchedule([0.0, 1.0, 1.0], [[0], [1], [2]])


def test_step_response_metrics_on_known_second_order_response():
    # Underdamped second-order step: overshoot exp(−ζπ/√(1−ζ²)).
    zeta, wn = 0.3, 4.0
    t = np.linspace(0, 10, 20001)
    wd = wn * np.sqrt(1 - zeta**2)
    y = 1 - np.exp(-zeta * wn * t) * (np.cos(wd * t) + zeta / np.sqrt(1 - zeta**2) * np.sin(wd * t))
    m = step_response(t, 2 * y - 1, -1.0, 1.0)
    expected_os = 100 * np.exp(-zeta * np.pi / np.sqrt(1 - zeta**2))
    assert m.overshoot_pct == pytest.approx(expected_os, rel=1e-3)
    # 2 % settling time: last exit from the band, close to 4/(ζ ωn) for this ζ.
    envelope_bound = -np.log(0.02 * np.sqrt(1 - zeta**2)) / (zeta * wn)
    assert m.settling_time <= envelope_bound + 1e-3
    assert 0.2 < m.rise_time < 0.6


def test_step_metrics_splits_at_setpoint_changes():
    t = np.arange(0, 6, 0.01)
    s = np.where(t < 1, 0.0, np.where(t < 3.5, 1.0, 0.0))
    ms = step_metrics(t, s, s)  # a perfect response
    assert [m.target for m in ms] == [1.0, 0.0]
    assert all(m.overshoot_pct == 0 and m.settling_time == 0 for m in ms)
    assert rms_error(s, s) == 0.0


def test_constraint_violation_counts():
    x = np.array([[0.0, 0.0], [2.0, 0.0], [0.0, -3.0]])
    assert constraint_violation(x, [-1, -1], [1, 1]) == (2, 2.0)


def linear_plant(seed_noise=0.002):
    return LinearAffinePlant(q.nominal_model(), measurement_std=seed_noise)


def test_closed_loop_lqr_tracks_step_on_nominal_plant():
    traj = run_closed_loop(linear_plant(0.0), q.make_controller("lqr"),
                           step_manoeuvre(repeats=1, settle=1.0), 8.0, x0=hover_state(), seed=0)
    assert len(traj) == 320 and traj.meta["plant_status"] == "ok"
    np.testing.assert_allclose(traj.x_true[-1, 0], -1.0, atol=0.02)
    ms = step_metrics(traj.t, traj.x_true[:, 0], traj.setpoint[:, 0])
    assert len(ms) == 2 and ms[0].rise_time < 2.0
    assert "t_control" in traj.info and traj.info["status"].dtype.kind == "U"


def test_same_seed_same_run_and_roundtrip_io(tmp_path):
    runs = [run_closed_loop(linear_plant(), q.make_controller("lqr"),
                            SetpointSchedule.constant([0, 0, 1.0]), 1.0, x0=hover_state(0.0), seed=5)
            for _ in range(2)]
    np.testing.assert_array_equal(runs[0].y, runs[1].y)
    other = run_closed_loop(linear_plant(), q.make_controller("lqr"),
                            SetpointSchedule.constant([0, 0, 1.0]), 1.0, x0=hover_state(0.0), seed=6)
    assert not np.array_equal(runs[0].y, other.y)
    traj = runs[0]
    for loader, path in ((Trajectory.load_csv, traj.save_csv(tmp_path / "run.csv")),
                         (Trajectory.load_npz, traj.save_npz(tmp_path / "run.npz"))):
        back = loader(path)
        for name in ("t", "x_true", "y", "x_hat", "u", "setpoint"):
            np.testing.assert_array_equal(getattr(back, name), getattr(traj, name))
        np.testing.assert_array_equal(back.info["status"], traj.info["status"])
        np.testing.assert_array_equal(back.info["t_control"], traj.info["t_control"])
        assert back.meta["seed"] == 5


def test_run_stops_when_plant_leaves_bounds():
    plant = LinearAffinePlant(q.nominal_model(), state_lower=q.X_LOWER, state_upper=q.X_UPPER)
    x0 = hover_state(0.0, 0.2)
    # Zero thrust: the vehicle falls through the 0.13 m bound.
    class Drop:
        last = None
        def reset(self, y0): pass
        def step(self, y, sp): return np.zeros(3)
    traj = run_closed_loop(plant, Drop(), SetpointSchedule.constant([0, 0, 1]), 5.0, x0=x0)
    assert traj.meta["plant_status"] == "out_of_bounds" and len(traj) < 200

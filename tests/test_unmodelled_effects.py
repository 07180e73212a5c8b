"""The simulator's unmodelled-effect options (latency, rotor spin-up lag, battery sag):
off by default and bit-identical to the plain simulator, and each acting as documented."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from lbmpc.quadrotor.config import plant_options_from_mapping
from lbmpc.quadrotor.scenarios import make_plant
from lbmpc.quadrotor.simulator import (
    QuadrotorSimulator,
    QuadrotorTruth,
    propagate,
    true_hover_command,
)

TRUTH = QuadrotorTruth()
QUIET = np.zeros(5)
DT = 0.025


def _commands(n: int, truth: QuadrotorTruth = TRUTH) -> np.ndarray:
    u3 = true_hover_command(truth)
    i = np.arange(n)
    return np.column_stack([0.05 * np.sin(0.1 * i), -0.03 * np.cos(0.07 * i),
                            u3 + 0.5 * np.sin(0.05 * i)])


def _fly(sim: QuadrotorSimulator, U: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ys, xs = [sim.reset()], [sim.state]
    for u in U:
        ys.append(sim.step(u))
        xs.append(sim.state)
    return np.array(ys), np.array(xs)


# ------------------------------------------------------------------ defaults: unchanged
def test_defaults_are_bit_identical() -> None:
    U = _commands(120)
    wind = (0.5, -0.2, 0.1)
    plain = _fly(QuadrotorSimulator(seed=3, wind=wind), U)
    zeros = _fly(QuadrotorSimulator(seed=3, wind=wind, measurement_delay=0, command_delay=0,
                                    rotor_time_constant=0.0, battery_sag=0.0), U)
    for a, b in zip(plain, zeros, strict=True):
        assert np.array_equal(a, b)
    # ... and the plain physics: the one-step map, bit for bit.
    x = plain[1][0]
    for k, u in enumerate(U):
        x = propagate(x, u, wind=wind)
        assert np.array_equal(x, plain[1][k + 1])


# ------------------------------------------------------------------ latency
@pytest.mark.parametrize("k", [1, 3])
def test_measurement_delay_is_k_samples(k: int) -> None:
    U = _commands(60)
    y0, x0 = _fly(QuadrotorSimulator(noise_std=QUIET), U)
    yk, xk = _fly(QuadrotorSimulator(noise_std=QUIET, measurement_delay=k), U)
    assert np.array_equal(x0, xk)  # the physics is not delayed
    np.testing.assert_array_equal(yk[k:], y0[:-k])
    np.testing.assert_array_equal(yk[:k], np.repeat(y0[:1], k, axis=0))


def test_measurement_delay_keeps_the_noise_of_the_period() -> None:
    U = _commands(20)
    y0, _ = _fly(QuadrotorSimulator(seed=5), U)
    y1, _ = _fly(QuadrotorSimulator(seed=5, measurement_delay=1), U)
    q0, _ = _fly(QuadrotorSimulator(seed=5, noise_std=QUIET), U)
    std = QuadrotorSimulator().noise_std
    # the same draws: y1[i] − x(i−1) = y0[i] − x(i)
    np.testing.assert_allclose(y1[2:] - q0[1:-1], y0[2:] - q0[2:], atol=1e-12)
    assert np.all(np.abs(y1[2:] - q0[1:-1]) < 6 * std)


@pytest.mark.parametrize("k", [1, 2])
def test_command_delay_is_k_samples(k: int) -> None:
    U = _commands(60)
    delayed = np.vstack([np.repeat(U[:1], k, axis=0), U[:-k]])
    _, x_ref = _fly(QuadrotorSimulator(noise_std=QUIET), delayed)
    _, x_k = _fly(QuadrotorSimulator(noise_std=QUIET, command_delay=k), U)
    assert np.array_equal(x_k, x_ref)


# ------------------------------------------------------------------ rotor spin-up
@pytest.mark.parametrize("tau", [0.02, 0.05])
def test_rotor_lag_step_response_has_the_time_constant(tau: float) -> None:
    # Nominal truth (no drag, no ground effect), level: ẍ3 = ratio·ũ3(t)/m − g, so with a
    # step of the command from u0 to c the vertical speed after T is known in closed form.
    truth = QuadrotorTruth.nominal()
    sim = QuadrotorSimulator(truth, noise_std=QUIET, rotor_time_constant=tau)
    x0 = np.zeros(10)
    x0[8] = 2.0
    sim.reset(x0)
    u0 = true_hover_command(truth)
    sim.step([0.0, 0.0, u0])  # the rotors start at the first command: hover
    assert sim.lagged_thrust == u0
    v_start = sim.state[9]
    c = u0 + 2.0
    n = 8
    for _ in range(n):
        sim.step([0.0, 0.0, c])
    T = n * DT
    k = truth.thrust_ratio / truth.mass
    # ũ3(t) = c + (u0 − c) e^(−t/τ) and k u0 = g (hover):
    # v(T) − v(0) = k (c − u0) (T − τ (1 − e^(−T/τ))).
    v_expect = v_start + k * ((c - u0) * T - (c - u0) * tau * (1.0 - math.exp(-T / tau)))
    assert sim.state[9] == pytest.approx(v_expect, rel=1e-7)
    # 63 % of the step after τ (the lagged command), exactly the first-order response.
    frac = (sim.lagged_thrust - u0) / (c - u0)
    assert frac == pytest.approx(1.0 - math.exp(-T / tau), rel=1e-12)


def test_rotor_lag_slows_the_response() -> None:
    U = _commands(40)
    _, x0 = _fly(QuadrotorSimulator(noise_std=QUIET), U)
    _, x1 = _fly(QuadrotorSimulator(noise_std=QUIET, rotor_time_constant=0.04), U)
    assert not np.array_equal(x0, x1)
    assert np.max(np.abs(x0 - x1)) < 0.05  # a lag, not a different vehicle


# ------------------------------------------------------------------ battery sag
def test_battery_sag_follows_its_ramp() -> None:
    truth = QuadrotorTruth.nominal()
    sag, duration = 0.06, 1.0
    sim = QuadrotorSimulator(truth, noise_std=QUIET, battery_sag=sag, battery_sag_time=duration)
    x0 = np.zeros(10)
    x0[8] = 2.0
    sim.reset(x0)
    u = true_hover_command(truth)
    k = truth.thrust_ratio / truth.mass
    for i in range(60):
        v = sim.state[9]
        sim.step([0.0, 0.0, u])
        scale = 1.0 - sag * min(i * DT / duration, 1.0)
        assert sim.battery_scale == pytest.approx(scale, abs=1e-15)
        # level, no drag: the period's velocity change is that of the scaled thrust
        assert sim.state[9] - v == pytest.approx((k * u * scale - truth.gravity) * DT,
                                                 abs=1e-10)
    assert sim.battery_scale == pytest.approx(1.0 - sag)
    sim.reset(x0)  # the battery is "fresh" again at reset
    sim.step([0.0, 0.0, u])
    assert sim.battery_scale == 1.0


def test_battery_sag_composes_with_thrust_scale() -> None:
    sim = QuadrotorSimulator(noise_std=QUIET, battery_sag=0.1, battery_sag_time=DT)
    sim.thrust_scale = 0.5
    sim.reset()
    sim.step([0.0, 0.0, 10.0])
    sim.step([0.0, 0.0, 10.0])
    assert sim.battery_scale == pytest.approx(0.9)
    assert sim.thrust_scale == 0.5


# ------------------------------------------------------------------ options, TOML
def test_options_are_checked_and_named() -> None:
    bad: list[tuple[str, Any]] = [("measurement_delay", -1), ("command_delay", 1.5),
                                  ("rotor_time_constant", -0.01), ("battery_sag", 1.0),
                                  ("battery_sag_time", 0.0)]
    for name, value in bad:
        with pytest.raises(ValueError, match=name):
            QuadrotorSimulator(**{name: value})


def test_options_come_from_toml_plant() -> None:
    opts = plant_options_from_mapping({"measurement_delay": 1, "command_delay": 2,
                                       "rotor_time_constant": 0.03, "battery_sag": 0.05,
                                       "battery_sag_time": 300})
    sim = make_plant(None, **opts)
    assert (sim.measurement_delay, sim.command_delay) == (1, 2)
    assert sim.rotor_time_constant == 0.03
    assert sim.battery_sag == (0.05, 300.0)

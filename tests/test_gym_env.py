"""The gymnasium environment of the quadrotor simulator (optional extra ``gym``)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402

from lbmpc import quadrotor as quad  # noqa: E402
from lbmpc.quadrotor.gym_env import QuadrotorEnv  # noqa: E402


def test_it_passes_gymnasiums_env_checker():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # advice only (e.g. "use a normalised action box")
        check_env(QuadrotorEnv(max_seconds=1.0), skip_render_check=True)


def test_the_same_seed_gives_the_same_episode():
    def episode(seed):
        env = QuadrotorEnv(max_seconds=0.5)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for _ in range(10):
            out.append(env.step(env.hover_action())[0])
        return np.array(out)

    np.testing.assert_array_equal(episode(3), episode(3))
    assert not np.array_equal(episode(3), episode(4))  # the noise follows the seed


def test_no_thrust_ends_on_the_ground_and_time_truncates():
    env = QuadrotorEnv(max_seconds=0.5)
    env.reset(seed=0)
    for _ in range(200):
        _, _, terminated, truncated, info = env.step([0.0, 0.0, 0.0])
        if terminated or truncated:
            break
    assert terminated and not truncated and info["status"] == "ground_contact"
    env.reset(seed=0)
    flags = [env.step(env.hover_action())[3] for _ in range(20)]
    assert flags == [False] * 19 + [True]


def test_lbmpc_flies_the_env_to_its_setpoint():
    """The controller's own loop, with the env as the plant: the observation's first five
    entries are the measurement the controller takes."""
    env = QuadrotorEnv(max_seconds=6.0)
    obs, _ = env.reset(seed=1, options={"setpoint": (0.5, 0.0, 1.2)})
    ctrl = quad.make_controller("lbmpc")
    ctrl.reset(obs[:5])
    rewards = []
    for _ in range(240):
        obs, reward, terminated, truncated, info = env.step(ctrl.step(obs[:5], obs[5:]))
        rewards.append(reward)
        if terminated or truncated:
            break
    assert not terminated and truncated
    np.testing.assert_allclose(info["state"][[0, 4, 8]], [0.5, 0.0, 1.2], atol=0.05)
    assert rewards[-1] > rewards[0]


def test_bad_options_are_named():
    with pytest.raises(TypeError, match="reset"):
        QuadrotorEnv(seed=1)
    with pytest.raises(ValueError, match="unknown reset options"):
        QuadrotorEnv().reset(options={"x_0": np.zeros(10)})

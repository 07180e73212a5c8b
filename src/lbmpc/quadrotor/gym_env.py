"""The quadrotor simulator as a `gymnasium <https://gymnasium.farama.org>`_ environment.

An optional extra (``pip install "lbmpc[gym]"``): it lets the project's nonlinear
quadrotor be flown by any agent or controller that speaks gymnasium's API, and lets an
RL policy be compared with LBMPC on the same truth, noise and set point.

Examples
--------
>>> from lbmpc.quadrotor.gym_env import QuadrotorEnv
>>> env = QuadrotorEnv(max_seconds=1.0)
>>> obs, info = env.reset(seed=0)
>>> obs.shape, env.action_space.shape
((8,), (3,))
>>> obs, reward, terminated, truncated, info = env.step(env.hover_action())
>>> bool(terminated), info["status"]
(False, 'ok')
"""

from __future__ import annotations

import copy
from typing import Any

import numpy as np

try:
    import gymnasium
    from gymnasium import spaces
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError("lbmpc.quadrotor.gym_env needs gymnasium: pip install 'lbmpc[gym]'") from exc

from lbmpc import quadrotor as quad
from lbmpc._validation import as_vector
from lbmpc.quadrotor.simulator import QuadrotorSimulator, QuadrotorTruth, SimStatus
from lbmpc.simulation.closed_loop import status_name

__all__ = ["QuadrotorEnv"]


class QuadrotorEnv(gymnasium.Env[np.ndarray, np.ndarray]):
    """Fly the nonlinear quadrotor to a set point, one 25 ms control period per step.

    Observation, shape (8,): the motion-capture measurement y = (x1, θ1, x2, θ2, x3)
    [m, rad, m, rad, m] followed by the target position (x1, x2, x3) [m], inside the
    simulator's envelope widened by 5 m (angles within ±π). Action, shape
    (3,): (pitch command [rad], roll command [rad], thrust command [N]) inside the box U
    of the paper (``quad.U_LOWER``, ``quad.U_UPPER``); actions outside it are clipped to
    it. Reward: minus the squared distance to the target [m²] minus
    ``input_weight`` times the squared deviation of the command from hover. The episode
    terminates when the plant's run ends (ground contact, out of the envelope) and is
    truncated after ``max_seconds``.

    Parameters
    ----------
    truth : QuadrotorTruth, optional
        The vehicle (the simulator's default truth when omitted).
    setpoint : array_like (3,), default (0, 0, 1)
        Target position [m]; ``reset(options={"setpoint": ...})`` changes it.
    max_seconds : float, default 20
        Episode length [s].
    input_weight : float, default 1e-3
        Weight of the command's deviation from hover in the reward.
    **simulator_options
        Passed to :class:`lbmpc.quadrotor.simulator.QuadrotorSimulator` (``noise_std``, ``wind``,
        ``substeps``, ...), except ``seed``, which ``reset(seed=...)`` sets.
    """

    metadata: dict[str, Any] = {"render_modes": []}  # noqa: RUF012 - gymnasium's class attribute

    def __init__(self, truth: QuadrotorTruth | None = None, *,
                 setpoint: Any = (0.0, 0.0, 1.0), max_seconds: float = 20.0,
                 input_weight: float = 1e-3, **simulator_options: Any) -> None:
        if "seed" in simulator_options:
            raise TypeError("QuadrotorEnv takes no seed= option: pass it to reset(seed=...)")
        if not (np.isfinite(max_seconds) and max_seconds >= quad.DT):
            raise ValueError(f"max_seconds must be at least one period ({quad.DT} s), got "
                             f"{max_seconds!r}")
        self._sim = QuadrotorSimulator(truth, **simulator_options)
        self._setpoint = as_vector(setpoint, "setpoint", 3)
        self._max_steps = round(max_seconds / self._sim.dt)
        self._input_weight = float(input_weight)
        self._hover = np.array([0.0, 0.0, quad.HOVER_THRUST])
        self._steps = 0
        self._u_low = np.asarray(quad.U_LOWER, dtype=np.float64)
        self._u_high = np.asarray(quad.U_UPPER, dtype=np.float64)
        self.action_space = spaces.Box(self._u_low, self._u_high, dtype=np.float64)
        # Generous bounds: beyond the simulator's envelope the episode has terminated, and
        # the last measurement of such a run is at most one period of travel past it.
        env = self._sim.envelope
        lat, top = env.max_lateral + 5.0, env.max_height + 5.0
        high = np.array([lat, np.pi, lat, np.pi, top, lat, lat, top])
        low = np.array([-lat, -np.pi, -lat, -np.pi, -1.0, -lat, -lat, -1.0])
        self.observation_space = spaces.Box(low, high, dtype=np.float64)

    def __copy__(self) -> QuadrotorEnv:
        """``copy.copy``: an independent environment in the same state.

        The copy steps its own simulator (``copy.copy`` of this one's: state, run and
        noise generator its own) and draws from copies of gymnasium's generator and of
        the spaces' generators: stepping, resetting or sampling one moves nothing of the
        other, and the two, given the same actions, see the same observations. The
        truth and the options are shared (nothing changes them in place).
        """
        new = object.__new__(type(self))
        new.__dict__.update(self.__dict__)
        new._sim = copy.copy(self._sim)
        new._setpoint = self._setpoint.copy()
        new._np_random = copy.deepcopy(self._np_random)
        new.action_space = copy.deepcopy(self.action_space)
        new.observation_space = copy.deepcopy(self.observation_space)
        return new

    @property
    def simulator(self) -> QuadrotorSimulator:
        """The simulator the environment steps (its truth, thrust scale, state)."""
        return self._sim

    def hover_action(self) -> np.ndarray:
        """The nominal model's hover command (level, hover thrust)."""
        return self._hover.copy()

    def _obs(self, y: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(y, dtype=np.float64), self._setpoint])

    def reset(self, *, seed: int | None = None,
              options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode; ``options``: ``x0`` (10,) initial state, ``setpoint`` (3,).

        Without ``x0`` the vehicle hovers at rest at (0, 0, 1 m).
        """
        super().reset(seed=seed)
        opts = dict(options or {})
        if "setpoint" in opts:
            self._setpoint = as_vector(opts.pop("setpoint"), "options['setpoint']", 3)
        x0 = opts.pop("x0", None)
        if opts:
            raise ValueError(f"unknown reset options {sorted(opts)}; expected 'x0', 'setpoint'")
        # The simulator's noise follows gymnasium's seeded generator.
        sim_seed = int(self.np_random.integers(2**63 - 1))
        y = self._sim.reset(x0, seed=sim_seed)
        self._steps = 0
        return self._obs(y), {"state": self._sim.state, "status": status_name(self._sim.status)}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Hold ``action`` for one period (clipped to U); return gymnasium's 5-tuple."""
        u = np.clip(np.asarray(action, dtype=np.float64).reshape(3), self._u_low, self._u_high)
        y = self._sim.step(u)
        self._steps += 1
        state = self._sim.state
        err = state[[0, 4, 8]] - self._setpoint
        du = u - self._hover
        reward = -float(err @ err) - self._input_weight * float(du @ du)
        terminated = self._sim.status is not SimStatus.OK
        truncated = not terminated and self._steps >= self._max_steps
        return self._obs(y), reward, terminated, truncated, {"state": state,
                                                             "status": status_name(self._sim.status)}

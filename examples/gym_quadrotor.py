"""The quadrotor simulator as a gymnasium environment (extra ``gym``), flown by LBMPC.

Any gymnasium agent can fly ``QuadrotorEnv``; here the project's LBMPC does, through the
observation (the measurement y, then the target) — a baseline for an RL policy on the
same truth, noise and set point.

Run: ``python examples/gym_quadrotor.py`` (needs ``pip install "lbmpc[gym]"``).
"""

from lbmpc import quadrotor as quad
from lbmpc.quadrotor.gym_env import QuadrotorEnv

env = QuadrotorEnv(max_seconds=8.0)
obs, info = env.reset(seed=0, options={"setpoint": (1.0, -0.5, 1.5)})
ctrl = quad.make_controller("lbmpc")
ctrl.reset(obs[:5])
total, terminated, truncated = 0.0, False, False
while not (terminated or truncated):
    obs, reward, terminated, truncated, info = env.step(ctrl.step(obs[:5], obs[5:]))
    total += reward
x = info["state"]
print(f"after 8 s at (x1, x2, x3) = ({x[0]:.3f}, {x[4]:.3f}, {x[8]:.3f}) m, target (1, -0.5, 1.5); "
      f"return {total:.1f}; {info['status']}")

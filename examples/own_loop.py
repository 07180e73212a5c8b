"""LBMPC inside your own simulation loop: no runner, your plant, your clock.

The controller needs only ``reset(y0)`` once and ``step(y, setpoint) -> u`` every period;
``ctrl.last`` tells what the command came from (the optimal plan or a fallback, and why).

Run: ``python examples/own_loop.py``.
"""

import numpy as np

import lbmpc

dt = 0.1
model = lbmpc.LinearAffineModel([[1.0, dt], [0.0, 1.0]], [[0.5 * dt**2], [dt]], [[1.0, 0.0]], dt=dt)
params = lbmpc.lbmpc_parameters(
    model, lbmpc.steady_state_parametrization(model, theta_outputs=[0]), Q=np.diag([1.0, 0.1]),
    R=0.1 * np.eye(1), horizon=15, X=([-5.0, -2.0], [5.0, 2.0]), U=([-1.0], [1.0]),
    D=([-1e-3, -1e-3], [1e-3, 1e-3]))
# No oracle: plain linear MPC with a Luenberger observer as the estimator.
observer = lbmpc.LuenbergerObserver(model, lbmpc.observer_gain(model.A, model.C, [0.4, 0.5]))
ctrl = lbmpc.LBMPCController(params, observer)

rng = np.random.default_rng(0)
x = np.array([0.0, 0.0])  # your plant's state: a double integrator with a little drag
ctrl.reset(model.C @ x)
for k in range(100):
    y = model.C @ x + 1e-3 * rng.standard_normal(1)
    u = ctrl.step(y, [2.0])
    x = model.A @ x + model.B @ u - np.array([0.0, 0.01 * dt * x[1]])
    if k % 25 == 0:
        print(f"t = {k * dt:4.1f} s  position {x[0]:6.3f} m  command {u[0]:+.3f}  "
              f"({ctrl.last.status.value})")
print(f"final position {x[0]:.3f} m (set point 2 m)")

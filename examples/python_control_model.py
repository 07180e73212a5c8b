"""A python-control model in: ``LinearAffineModel.from_statespace`` (extra ``control``).

A DC motor (angle, speed) written as a continuous ``control.StateSpace``, discretised by
zero-order hold; the LQR gain from python-control and lbmpc's ``dlqr`` agree (same sign
convention, u = −K x); then linear MPC on the angle.

Run: ``python examples/python_control_model.py`` (needs ``pip install "lbmpc[control]"``).
"""

import control
import numpy as np

import lbmpc

motor = control.ss([[0.0, 1.0], [0.0, -10.0]], [[0.0], [20.0]], [[1.0, 0.0]], [[0.0]])
model = lbmpc.LinearAffineModel.from_statespace(motor, dt=0.01)

K_control, _, _ = control.dlqr(model.A, model.B, np.diag([10.0, 0.1]), np.eye(1))
K_lbmpc, _, _ = lbmpc.dlqr(model.A, model.B, np.diag([10.0, 0.1]), np.eye(1))
print(f"dlqr: python-control {K_control.round(4)}, lbmpc {K_lbmpc.round(4)}")

params = lbmpc.lbmpc_parameters(
    model, lbmpc.steady_state_parametrization(model, theta_outputs=[0]), Q=np.diag([10.0, 0.1]),
    R=np.eye(1), horizon=20, X=([-4.0, -20.0], [4.0, 20.0]), U=([-12.0], [12.0]),
    D=([-1e-4, -1e-3], [1e-4, 1e-3]))
ctrl = lbmpc.LBMPCController(params, lbmpc.LuenbergerObserver(
    model, lbmpc.observer_gain(model.A, model.C, [0.6, 0.7])))
plant = lbmpc.LinearAffinePlant(model, measurement_std=1e-4)
traj = lbmpc.run_closed_loop(plant, ctrl, lbmpc.SetpointSchedule.constant([1.0]), 2.0, seed=0)
print(f"angle after 2 s: {traj.x_true[-1, 0]:.4f} rad (set point 1 rad), "
      f"largest command {np.abs(traj.u).max():.2f} (limit 12)")

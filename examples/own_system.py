"""LBMPC on your own linear system in a dozen lines: a cart (position, velocity) pushed by
an unmodelled constant force, learned online as the oracle's z.

Run: ``python examples/own_system.py``.
"""

import numpy as np

import lbmpc

model = lbmpc.LinearAffineModel.from_continuous(A=[[0, 1], [0, -0.5]], B=[[0], [1]], C=[[1, 0]], dt=0.05)
params = lbmpc.lbmpc_parameters(
    model, lbmpc.steady_state_parametrization(model, theta_outputs=[0]), Q=np.diag([10.0, 1.0]),
    R=np.eye(1), horizon=20, X=([-2, -1.5], [2, 1.5]), U=([-1], [1]), D=([-0.005, -0.02], [0.005, 0.02]))
oracle = lbmpc.AffineOracle(2, 1, [lbmpc.OracleParameter("push", (lbmpc.OracleEntry("z", 1),), -0.02, 0.02)])
ekf = lbmpc.DualEKF(model, oracle, lbmpc.observer_gain(model.A, model.C, [0.5, 0.6]),
                    lbmpc.EKFTuning(Xi=[[1e-4]], P2_0=np.zeros((2, 1)), P3_0=[[1e-5]], Upsilon=[[1e-6]]))
ctrl = lbmpc.LBMPCController(params, ekf, oracle)
plant = lbmpc.LinearAffinePlant(model, h=lambda x, u: np.array([0.0, 0.01]), measurement_std=1e-3)
traj = lbmpc.run_closed_loop(plant, ctrl, lbmpc.SetpointSchedule.constant([1.0]), 15.0, seed=0)

print(f"final position {traj.x_true[-1, 0]:.3f} m (set point 1 m); learned push {ctrl.beta[0]:.4f} "
      f"(truth 0.0100); {lbmpc.flight_health(traj, [-2, -1.5], [2, 1.5]).summary_line()}")

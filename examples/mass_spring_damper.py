"""Where learning pays off: a mass–spring–damper whose actuator is weaker than its model.

The nominal model says the force reaches the mass at full strength; the real actuator
delivers 75 % of it, and a constant load of 0.3 N pushes on the mass. Linear MPC plans
with the nominal model and settles off the set point; LBMPC learns a correction of the
input gain (H) and a constant force (z) with the dual EKF, plans its cost on the learned
model, and keeps the nominal model for its constraints (the paper's split).

With the set point held still, a weaker gain and a load are two explanations of the
same offset: the learned pair is not the truth's, but its effect at the operating
point is, which is what removes the offset.

Run: ``python examples/mass_spring_damper.py``; it prints the tracking error of both.
"""

from __future__ import annotations

import numpy as np

import lbmpc

dt = 0.05
mass, stiffness, damping = 1.0, 2.0, 0.6
# Nominal model: x = (position [m], velocity [m/s]), u = force [N].
model = lbmpc.LinearAffineModel.from_continuous(
    A=[[0.0, 1.0], [-stiffness / mass, -damping / mass]], B=[[0.0], [1.0 / mass]],
    C=[[1.0, 0.0]], dt=dt)
steady = lbmpc.steady_state_parametrization(model, theta_outputs=[0])  # θ: the position

# The truth: 75 % of the force, and a 0.3 N load (per step: dt · F / m on the velocity).
gain_true, load = 0.75, 0.3


def unmodelled(x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """What the nominal model misses, per step (eq. 2's h(x, u))."""
    return np.array([0.0, (gain_true - 1.0) * model.B[1, 0] * u[0] - dt * load / mass])


def controller(learn: bool) -> lbmpc.LBMPCController:
    params = lbmpc.lbmpc_parameters(
        model, steady, Q=np.diag([50.0, 1.0]), R=0.1 * np.eye(1), horizon=20,
        X=([-1.5, -3.0], [1.5, 3.0]), U=([-6.0], [6.0]), D=([-0.01, -0.05], [0.01, 0.05]))
    b = model.B[1, 0]
    oracle = lbmpc.AffineOracle(2, 1, [
        lbmpc.OracleParameter("gain", (lbmpc.OracleEntry("H", 1, 0),), -0.5 * b, 0.5 * b),
        lbmpc.OracleParameter("force", (lbmpc.OracleEntry("z", 1),), -0.05, 0.05),
    ])
    tuning = lbmpc.EKFTuning(Xi=[[1e-4]], P2_0=np.zeros((2, 2)), P3_0=np.diag([1e-3, 1e-3]),
                             Upsilon=np.diag([1e-6, 1e-6]))
    ekf = lbmpc.DualEKF(model, oracle, lbmpc.observer_gain(model.A, model.C, [0.5, 0.6]),
                        tuning, learning=learn)
    return lbmpc.LBMPCController(params, ekf, oracle if learn else None)


def fly(ctrl: lbmpc.LBMPCController, seed: int = 0) -> lbmpc.Trajectory:
    plant = lbmpc.LinearAffinePlant(model, h=unmodelled, measurement_std=1e-3)
    schedule = lbmpc.SetpointSchedule(times=np.array([0.0, 10.0, 20.0]),
                                      values=np.array([[0.5], [-0.5], [0.8]]))
    return lbmpc.run_closed_loop(plant, ctrl, schedule, 30.0, x0=[0.0, 0.0], seed=seed)


def settled_error(traj: lbmpc.Trajectory) -> float:
    """RMS position error over the last 4 s before each set-point change [m]."""
    late = ((traj.t % 10.0) >= 6.0)
    return float(np.sqrt(np.mean((traj.x_true[late, 0] - traj.setpoint[late, 0]) ** 2)))


def main() -> dict[str, float]:
    lb = controller(learn=True)
    results = {"lbmpc": fly(lb), "linear": fly(controller(learn=False))}
    errors = {label: settled_error(traj) for label, traj in results.items()}
    for label, traj in results.items():
        rms = float(np.sqrt(np.mean((traj.x_true[:, 0] - traj.setpoint[:, 0]) ** 2)))
        print(f"{label:>6}: settled error {100 * errors[label]:5.2f} cm, RMS over the run "
              f"{100 * rms:5.2f} cm, plant {traj.meta['plant_status']}")
    gain, force = lb.beta
    print(f"learned: input gain {1 + gain / model.B[1, 0]:.3f} of nominal (truth {gain_true}), "
          f"constant force {force * mass / dt:+.3f} N (truth {-load:+.3f} N)")
    print(f"LBMPC's settled error is {errors['linear'] / max(errors['lbmpc'], 1e-12):.1f}x smaller")
    return errors


if __name__ == "__main__":
    main()

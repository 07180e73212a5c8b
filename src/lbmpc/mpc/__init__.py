"""The MPC: parameters and constraints (eq. 12–15), the condensed QP (26–30), its split into
independent per-axis QPs, the learned steady-state target, the controller with its fallbacks,
the clipped LQR, and the compiled kernels of the step."""

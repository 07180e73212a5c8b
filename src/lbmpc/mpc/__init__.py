"""The MPC, one module per room: the problem (:mod:`~lbmpc.mpc.problem`: parameters, terminal
sets and constraints, eq. 12–15), the condensed QP (:mod:`~lbmpc.mpc.condensing`, 26–30), the
learned steady-state target (:mod:`~lbmpc.mpc.target`), how the QP is solved and recovered
(:mod:`~lbmpc.mpc.qp_paths`; its split into independent per-axis QPs in
:mod:`~lbmpc.mpc.decoupled`), the controller with its step, fallbacks and warnings
(:mod:`~lbmpc.mpc.controller`), the clipped LQR (:mod:`~lbmpc.mpc.lqr`), and the compiled
kernels of the step (``_kernels``)."""

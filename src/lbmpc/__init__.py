"""lbmpc: learning-based model predictive control (Aswani, Bouffard, Tomlin).

Modules, one per concept: :mod:`lbmpc.model` (linear affine models, eq. 2 and 6),
:mod:`lbmpc.quadrotor` (the paper's numbers and ``make_controller``),
:mod:`lbmpc.simulator` (the nonlinear quadrotor), :mod:`lbmpc.sets` and
:mod:`lbmpc.invariant` (polytopes, X ⊖ D, ω, Ω), :mod:`lbmpc.oracle` and
:mod:`lbmpc.dual_ekf` (the learning), :mod:`lbmpc.lbmpc` (the controller),
:mod:`lbmpc.solvers` (QP backends), :mod:`lbmpc.closed_loop` (runs and trajectories).

Importing the package imports nothing heavy; import the module you need.
"""

__version__ = "0.1.0"

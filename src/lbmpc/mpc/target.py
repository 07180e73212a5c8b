"""The steady-state target ``(x̄_s, ū_s)`` of the cost (12) for a set point θ_sp.

The controller (:mod:`lbmpc.mpc.controller`) evaluates it every step, at the learned
model of that step (:class:`SteadyStateTarget`); :func:`learned_steady_state` is the same
for one call.

Design choice (where the paper leaves room): the bars on ``x̄_s, ū_s`` in (12).
IV-C says the controller tracks ``x_s`` with the ``u_s`` that holds it under the
*learned* model, ``(A+F)x_s + (B+H)u_s + k + z = x_s``, solved by pseudo-inverse.
The cost (12) is evaluated on the learned prediction x̃, so its target must be an
equilibrium of the learned model: otherwise the zero-cost plan does not exist at
the set point and the optimum has a steady-state offset. With the quadrotor
oracle, however, z also acts on the lateral velocity rows (``z[1]``, ``z[5]``),
which no input reaches directly: for those, no ``u_s`` holds the set point with
zero tilt and the literal formula leaves a residual. The default target
(``target="learned"``) therefore solves the learned version of eq. (6) by
pseudo-inverse, in ``(x_s, u_s)`` jointly, with the tracked outputs pinned to the
set point:

    [(A+F) − I, B+H; Π⁺C, 0] (x_s, u_s) = (−(k+z), θ_sp + Π⁺y0),

i.e. the positions are the set point and the attitude states/inputs are whatever
holds them under the learned model. When the literal formula has an exact
solution this *is* that solution; with learning off it is the nominal
``(x_s(θ_sp), u_s(θ_sp))``. ``target="paper"`` gives the literal formula
(``x_s = Λθ_sp + x0``, ``u_s = (B+H)⁺((I − A − F)x_s − k − z)``) and
``target="nominal"`` the nominal steady state ignoring the oracle.
"""

from __future__ import annotations

import numpy as np

from lbmpc._validation import FloatArray, as_matrix, as_vector
from lbmpc.model import LinearAffineModel, SteadyState
from lbmpc.mpc import _kernels as _kern

__all__ = ["TARGETS", "SteadyStateTarget", "learned_steady_state"]

#: Steady-state targets of the cost: ``"learned"`` (the default), ``"paper"``, ``"nominal"``.
TARGETS = ("learned", "paper", "nominal")


def learned_steady_state(
    model: LinearAffineModel,
    steady: SteadyState,
    F: FloatArray,
    H: FloatArray,
    z: FloatArray,
    theta_sp: FloatArray,
    target: str = "learned",
) -> tuple[FloatArray, FloatArray]:
    """The target ``(x̄_s, ū_s)`` of (12) for set point ``θ_sp`` (see the module docstring).

    Parameters
    ----------
    model, steady
        Nominal model and steady-state parametrisation.
    F, H, z : ndarray
        Oracle of the current step.
    theta_sp : ndarray (n_θ,)
        Set point.
    target : {"learned", "paper", "nominal"}
        ``"learned"``: learned eq. (6) with the tracked outputs pinned to the set point;
        ``"paper"``: ``x_s = Λθ_sp + x0`` and the pseudo-inverse ``u_s`` of IV-C;
        ``"nominal"``: ``x_s(θ_sp), u_s(θ_sp)`` ignoring the oracle.
    """
    n, m = model.n_states, model.n_inputs
    return SteadyStateTarget(model, steady, target)(
        as_matrix(F, "F", n, n, copy=True), as_matrix(H, "H", n, m, copy=True),
        as_vector(z, "z", n, copy=True), as_vector(theta_sp, "theta_sp", steady.n_theta, copy=True))


class SteadyStateTarget:
    """Precomputed pieces of :func:`learned_steady_state` (the per-step solve is one LU).

    Parameters
    ----------
    model, steady
        Nominal model and steady-state parametrisation.
    kind : {"learned", "paper", "nominal"}
        The target (:data:`TARGETS`, see the module docstring).

    Examples
    --------
    Called with the oracle's F, H, z and the set point; learning off, the nominal
    steady state:

    >>> import numpy as np
    >>> from lbmpc.model import LinearAffineModel, steady_state_parametrization
    >>> model = LinearAffineModel([[1.0, 0.05], [0.0, 1.0]], [[0.00125], [0.05]],
    ...                           [[1.0, 0.0]], dt=0.05)
    >>> target = SteadyStateTarget(model, steady_state_parametrization(model, [0]), "learned")
    >>> target(np.zeros((2, 2)), np.zeros((2, 1)), np.zeros(2), np.array([1.0]))
    (array([1., 0.]), array([0.]))
    """

    def __init__(self, model: LinearAffineModel, steady: SteadyState, kind: str) -> None:
        if kind not in TARGETS:
            raise ValueError(f"target must be one of {TARGETS}, got {kind!r}")
        self.kind = kind
        self.model, self.steady = model, steady
        n, m, nt = model.n_states, model.n_inputs, steady.n_theta
        self.n, self.m, self.nt = n, m, nt
        # Tracked-output selector S with S x_s(θ) = θ: Π⁺C if that works, else Λ⁺.
        Pi_pinv = np.asarray(np.linalg.pinv(steady.Pi), dtype=np.float64)
        S: FloatArray = Pi_pinv @ model.C
        s0: FloatArray = Pi_pinv @ steady.y0
        if not np.allclose(S @ steady.Lambda, np.eye(nt), atol=1e-8):
            S = np.asarray(np.linalg.pinv(steady.Lambda), dtype=np.float64)
            s0 = S @ steady.x0
        self.S, self.s0 = np.ascontiguousarray(S), np.ascontiguousarray(s0, dtype=np.float64)
        self.M = np.zeros((n + nt, n + m))
        self.M[:n, :n] = model.A - np.eye(n)
        self.M[:n, n:] = model.B
        self.M[n:, :n] = S
        self._ABk0 = np.concatenate([model.A, model.B, model.k[:, None]], axis=1)
        # The compiled solve's workspace (it allocates nothing; the content never matters).
        self._work = np.zeros(_kern.target_work_length(n, nt))
        own = _kern.owned
        self._nominal = (own(steady.Lambda), own(steady.x0), own(steady.Psi), own(steady.u0))

    def warm_up(self, ABk: FloatArray, theta_sp: FloatArray) -> None:
        """Load the compiled solve of the learned target now (the controller calls it
        when it is built, so that no control period pays for the compilation)."""
        _kern.learned_target(ABk, self.S, self.s0, theta_sp, np.empty(self.n), np.empty(self.m),
                             self._work)
        _kern.nominal_target(*self._nominal, theta_sp, np.empty(self.n), np.empty(self.m))

    def compiled_arguments(self) -> tuple[FloatArray, ...]:
        """``(S, s0, work)`` of the compiled solve (``learned_target`` of
        :mod:`lbmpc.mpc._kernels`) and ``(Λ, x0, Ψ, u0)`` of the nominal one
        (``nominal_target``), for a caller that runs them inside its own compiled step;
        this object's arrays.

        Examples
        --------
        >>> from lbmpc.quadrotor.vehicle import nominal_model, steady_state
        >>> target = SteadyStateTarget(nominal_model(), steady_state(), "learned")
        >>> [a.shape for a in target.compiled_arguments()][:2]
        [(3, 10), (3,)]
        """
        return (self.S, self.s0, self._work, *self._nominal)

    def __call__(
        self, F: FloatArray, H: FloatArray, z: FloatArray, theta_sp: FloatArray,
        oracle_zero: bool | None = None, ABk: FloatArray | None = None,
    ) -> tuple[FloatArray, FloatArray]:
        """The target (fresh arrays); ``ABk`` (optional) is ``[A+F | B+H | k+z]``."""
        st, md, n = self.steady, self.model, self.n
        if oracle_zero is None:
            oracle_zero = not (np.any(F) or np.any(H) or np.any(z))
        if self.kind == "nominal" or oracle_zero:
            # Learning off: the learned and nominal targets coincide by construction.
            x_s, u_s = np.empty(n), np.empty(self.m)
            _kern.nominal_target(*self._nominal, theta_sp, x_s, u_s)
            return x_s, u_s
        if self.kind == "paper":
            x_s = st.Lambda @ theta_sp + st.x0
            r = x_s - (md.A + F) @ x_s - md.k - z
            u_s = np.asarray(np.linalg.lstsq(md.B + H, r, rcond=None)[0], dtype=np.float64)
            return x_s, u_s
        if ABk is None:
            ABk = np.concatenate([md.A + F, md.B + H, (md.k + z)[:, None]], axis=1)
        x_s, u_s = np.empty(n), np.empty(self.m)
        # Square system: LU with partial pivoting (compiled); singular or not square:
        # the least-squares (pseudo-inverse) solution.
        if _kern.learned_target(ABk, self.S, self.s0, theta_sp, x_s, u_s, self._work):
            return x_s, u_s
        M = self.M.copy()  # its last n_θ rows (S, 0) never change
        M[:n] += ABk[:, : M.shape[1]] - self._ABk0[:, : M.shape[1]]
        rhs = np.concatenate([-ABk[:, -1], theta_sp + self.s0])
        sol = np.asarray(np.linalg.lstsq(M, rhs, rcond=None)[0], dtype=np.float64)
        return sol[:n], sol[n:]

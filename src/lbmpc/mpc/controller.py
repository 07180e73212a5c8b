"""The modified LBMPC of paper IV-C, eq. (12)–(16), condensed as in section VI.

At every control period the controller solves::

    min_{c, θ}  ‖x̃_N − x_s‖²_P + Σ_{j<N} ‖x̃_j − x_s‖²_Q + ‖ǔ_j − u_s‖²_R  (+ ε‖θ − θ_sp‖²)
    s.t.        x̃_0 = x̄_0 = x̂                                                   (13)
                x̃_{i} = (A+F) x̃_{i−1} + (B+H) ǔ_{i−1} + k + z                   (14)
                x̄_{i} = A x̄_{i−1} + B ǔ_{i−1} + k,   ǔ_{i−1} = K x̄_{i−1} + c_{i−1}
                x̄_i ∈ X,  ǔ_{i−1} ∈ U (i = 1…N),  x̄_1 ∈ X ⊖ D,  (x̄_1, θ) ∈ ω    (15)

(cost on the learned prediction, constraints on the nominal one, the same ǔ in both),
condensed to μ = (c, θ) by :mod:`lbmpc.mpc.condensing`, and applies ``u = ǔ_0``.

Design choices (where the paper leaves room)
--------------------------------------------
Steady-state target (the bars on ``x̄_s, ū_s`` in (12)).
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

θ in the cost.
    θ appears only in ω (15), so the Hessian of (12) is singular in θ. The controller
    adds ``ε‖θ − θ_sp‖²`` (``theta_weight``, default 1e-3): the QP becomes strictly
    convex and, among the θ that make ω feasible, the one closest to the set point
    is chosen (the original LBMPC's offset cost with a small weight). Because the
    regulariser is separable, it does not change the c part of the optimum while ω
    is inactive (tested).

Estimator ordering (eq. 19).
    ``step(y[n])`` uses the estimate ``x̂[n]`` and ``β[n]`` predicted by the previous
    update, solves the QP, applies ``u[n] = ǔ_0`` and only then calls
    ``estimator.update(y[n], u[n])``, which gives ``x̂[n+1], β[n+1]``.

Failures at run time never raise out of :meth:`LBMPCController.step`.
    If the QP is infeasible, the solver fails or its point violates (15) by more than
    ``feasibility_tol``, the controller falls back to (1) the previous plan shifted by
    one step, ``(c_1, …, c_{N−1}, c_tail, θ_prev)`` with ``c_tail = u_s(θ) − K x_s(θ)``
    (zero in deviation coordinates), if it satisfies every constraint of (15) from the
    current x̂, else (2) ``u = u_s(θ_last) + K̄(x̂ − x_s(θ_last))`` (the
    terminal-set law of (7) toward the last feasible θ) clipped to U. The info says
    which (``status``) and why (``qp_status``, ``message``). Non-finite
    measurements are passed to the estimator, which rejects them (prediction-only
    step, see :mod:`lbmpc.learning.dual_ekf`). Wrong shapes and non-finite set points raise.
    A fallback or a projected set point warns once per cause and controller
    (:class:`LBMPCFallbackWarning`, :class:`SetpointProjectionWarning`); with
    ``strict=True`` (opt-in, for development) the step raises instead
    (:class:`LBMPCFallbackError`, :class:`SetpointProjectionError`).

BLAS threads.
    The step's matrices are small: BLAS threads only fight for the cores (measured on a
    2-core machine with one core busy: the LSQ-form quadrotor step at a median of
    0.5–12 ms with two threads, against ~0.3 ms with one; ``benchmarks/bench_threads.py``).
    :meth:`LBMPCController.step` therefore runs with one BLAS thread, whatever the
    environment variables were when numpy was imported: it reads the thread count of
    each BLAS library ``threadpoolctl`` finds (~1.5 µs per step in a control loop for
    numpy's and scipy's OpenBLAS) and, where it is above 1, sets it to 1 for the step and
    restores it after (~3 µs in all). ``limit_blas_threads=False`` leaves BLAS alone.
"""

from __future__ import annotations

import contextlib
import ctypes
import enum
import functools
import math
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from lbmpc._validation import FloatArray, as_matrix, as_square, as_vector, check_positive, frozen_array
from lbmpc.learning.observer import Estimator, check_estimator
from lbmpc.model import LinearAffineModel, SteadyState, dlqr_paper
from lbmpc.mpc import _kernels as _kern
from lbmpc.mpc._kernels import STAGE_CROSSED, STAGE_FIXED_VIOLATED
from lbmpc.mpc.condensing import CondensedLBMPC, ConstraintBuilder, nominal_prediction
from lbmpc.mpc.lqr import initial_estimate
from lbmpc.sets import Box, ConvexSet, Polytope, as_convex_set, as_polytope, support
from lbmpc.solvers import (
    DEFAULT_SOLVER,
    QPResult,
    QPSolver,
    available_solvers,
    make_lsq_solver,
    make_solver,
    solve_qp,
    solve_soft_qp,
)

__all__ = [
    "CompiledQPPath",
    "Estimator",
    "FullLSQPath",
    "FullQPPath",
    "InputLimits",
    "LBMPCController",
    "LBMPCFallbackError",
    "LBMPCFallbackWarning",
    "LBMPCParameters",
    "LBMPCStepInfo",
    "LBMPCStrictError",
    "LBMPCWarning",
    "Oracle",
    "QPPath",
    "SetpointProjectionError",
    "SetpointProjectionWarning",
    "StepStatus",
    "TerminalSetError",
    "exact_terminal_error",
    "input_box_shift",
    "largest_exact_scale",
    "lbmpc_parameters",
    "learned_steady_state",
    "make_qp_path",
    "split_qp",
    "terminal_set_name",
]

#: Terminal sets by name: ``"outer"``, the outer approximation ω of eq. (11), and
#: ``"exact"``, the maximal output-admissible disturbance-invariant set Ω (IV-A).
TERMINAL_SETS = ("outer", "exact")
#: The earlier spellings, still accepted everywhere (Python, TOML): ``"omega"`` is
#: ``"outer"`` and ``"Omega"`` is ``"exact"``.
TERMINAL_SET_ALIASES: dict[str, str] = {"omega": "outer", "Omega": "exact"}


def terminal_set_name(value: str) -> str:
    """The name in :data:`TERMINAL_SETS` of a terminal-set spelling (old ones included).

    Raises
    ------
    ValueError
        For any other value; the message lists the names.
    """
    if isinstance(value, str):
        if value in TERMINAL_SETS:
            return value
        if value in TERMINAL_SET_ALIASES:
            return TERMINAL_SET_ALIASES[value]
    raise ValueError(f"terminal_set must be one of {', '.join(TERMINAL_SETS)} (or the earlier "
                     f"spellings {', '.join(TERMINAL_SET_ALIASES)}), got {value!r}")


class TerminalSetError(ValueError):
    """The exact terminal set Ω (``terminal_set="exact"``) is empty or was not found.

    Attributes
    ----------
    status : str
        Status of the Ω computation (``"empty"``, ``"time cap"``, ...).
    disturbance_scale : float
        The multiplier of D it was computed for.
    max_disturbance_scale : float or None
        The largest multiplier of D for which Ω is not empty (one LP; None if not known).
        Computing Ω near it takes a while (about 1.5 min for the quadrotor at 0.28).
    """

    def __init__(self, message: str, *, status: str, disturbance_scale: float,
                 max_disturbance_scale: float | None) -> None:
        super().__init__(message)
        self.status = status
        self.disturbance_scale = disturbance_scale
        self.max_disturbance_scale = max_disturbance_scale


class LBMPCWarning(UserWarning):
    """Base class of the controller's run-time warnings (filter them all with it).

    Examples
    --------
    >>> import warnings
    >>> issubclass(LBMPCFallbackWarning, LBMPCWarning), issubclass(SetpointProjectionWarning,
    ...                                                            LBMPCWarning)
    (True, True)
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("ignore", LBMPCWarning)  # silence all of the controller's
    ...     warnings.warn("a fallback", LBMPCFallbackWarning)
    """


class LBMPCFallbackWarning(LBMPCWarning):
    """A step did not apply the QP's optimum: a fallback (shifted plan, recovery QP or
    feedback law) was taken. Warned once per cause (``status`` and ``qp_status``) per
    controller; ``ctrl.last`` has the details of every step.

    Examples
    --------
    >>> import warnings
    >>> warnings.simplefilter("ignore", LBMPCFallbackWarning)  # fallbacks are expected here
    """


class SetpointProjectionWarning(LBMPCWarning):
    """A set point is not an admissible steady state: its projection is tracked
    (:meth:`LBMPCController.admissible_setpoint`). Warned once per controller.

    Examples
    --------
    A set point outside X (``|x1| ≤ 2``) is tracked as its projection:

    >>> import warnings
    >>> import numpy as np
    >>> from lbmpc.model import LinearAffineModel, steady_state_parametrization
    >>> from lbmpc.learning.observer import LuenbergerObserver, observer_gain
    >>> model = LinearAffineModel([[1.0, 0.05], [0.0, 1.0]], [[0.00125], [0.05]],
    ...                           [[1.0, 0.0]], dt=0.05)
    >>> params = lbmpc_parameters(
    ...     model, steady_state_parametrization(model, [0]), Q=np.eye(2), R=np.eye(1),
    ...     X=([-2, -1], [2, 1]), U=([-1], [1]), D=([-1e-3, -1e-2], [1e-3, 1e-2]), horizon=10)
    >>> ctrl = LBMPCController(params, LuenbergerObserver(model, observer_gain(model.A, model.C,
    ...                                                                        [0.5, 0.6])))
    >>> ctrl.reset([0.0])
    >>> with warnings.catch_warnings(record=True) as caught:
    ...     warnings.simplefilter("always")
    ...     _ = ctrl.step([0.0], [5.0])
    >>> [w.category.__name__ for w in caught], bool(ctrl.last.setpoint[0] < 2.0)
    (['SetpointProjectionWarning'], True)
    """


class LBMPCStrictError(RuntimeError):
    """Raised by :meth:`LBMPCController.step` with ``strict=True`` instead of a warning.

    The step has completed (the estimator was updated, ``ctrl.last`` holds its info):
    the loop may go on after catching it.

    Attributes
    ----------
    cause : str
        What happened, e.g. ``"fallback_feedback (qp_status infeasible)"`` or
        ``"setpoint_projection"``.
    info : LBMPCStepInfo
        The step's info (its ``u`` is the command the step would have returned).

    Examples
    --------
    With ``strict=True`` the projected set point of :class:`SetpointProjectionWarning`
    raises instead, once the step is done:

    >>> import numpy as np
    >>> from lbmpc.model import LinearAffineModel, steady_state_parametrization
    >>> from lbmpc.learning.observer import LuenbergerObserver, observer_gain
    >>> model = LinearAffineModel([[1.0, 0.05], [0.0, 1.0]], [[0.00125], [0.05]],
    ...                           [[1.0, 0.0]], dt=0.05)
    >>> params = lbmpc_parameters(
    ...     model, steady_state_parametrization(model, [0]), Q=np.eye(2), R=np.eye(1),
    ...     X=([-2, -1], [2, 1]), U=([-1], [1]), D=([-1e-3, -1e-2], [1e-3, 1e-2]), horizon=10)
    >>> ctrl = LBMPCController(params, LuenbergerObserver(model, observer_gain(model.A, model.C,
    ...                                                                        [0.5, 0.6])),
    ...                        strict=True)
    >>> ctrl.reset([0.0])
    >>> try:
    ...     ctrl.step([0.0], [5.0])
    ... except LBMPCStrictError as exc:
    ...     print(type(exc).__name__, exc.cause, exc.info is ctrl.last)
    SetpointProjectionError setpoint_projection True
    """

    def __init__(self, message: str, *, cause: str, info: Any) -> None:
        super().__init__(message)
        self.cause = cause
        self.info = info


class LBMPCFallbackError(LBMPCStrictError):
    """``strict=True``: a step fell back (see :class:`LBMPCFallbackWarning`)."""


class SetpointProjectionError(LBMPCStrictError):
    """``strict=True``: a set point was projected (see :class:`SetpointProjectionWarning`)."""


#: (get, set) of the thread count of each BLAS library in the process (filled on first use).
_BLAS_SWITCHES: tuple[tuple[Callable[[], Any], Callable[[int], Any]], ...] | None = None


def _lib_threads(lib: Any) -> int:
    """Thread count of a threadpoolctl library controller (1 when it does not say)."""
    return int(lib.get_num_threads() or 1)


def _blas_switches() -> tuple[tuple[Callable[[], Any], Callable[[int], Any]], ...]:
    """``(get_num_threads, set_num_threads)`` of every BLAS library threadpoolctl finds,
    looked up once per process (~20 ms): OpenBLAS (pthreads) through its own C functions
    (~0.1 µs a call warm, ~0.7 µs in a control loop), any other through threadpoolctl's
    controller. Empty when threadpoolctl is missing or fails."""
    global _BLAS_SWITCHES
    if _BLAS_SWITCHES is not None:
        return _BLAS_SWITCHES
    switches: list[tuple[Callable[[], Any], Callable[[int], Any]]] = []
    try:
        from threadpoolctl import ThreadpoolController  # type: ignore[import-untyped]

        for lib in ThreadpoolController().lib_controllers:
            if lib.user_api != "blas":
                continue
            symbol = getattr(lib, "_get_symbol", None)
            get = put = None
            if (lib.internal_api == "openblas" and symbol is not None
                    and getattr(lib, "threading_layer", "") != "openmp"):
                get = symbol("openblas_get_num_threads")
                put = symbol("openblas_set_num_threads")
                with contextlib.suppress(Exception):
                    # The same functions called without releasing the GIL (they only read
                    # or set a counter): ~0.3 µs less per call in the step.
                    dll = ctypes.PyDLL(lib.filepath)
                    get, put = getattr(dll, get.__name__), getattr(dll, put.__name__)
            if get is None or put is None:
                get = functools.partial(_lib_threads, lib)
                put = lib.set_num_threads
            if int(get()) >= 1:  # callable and answering
                switches.append((get, put))
    except Exception:  # BLAS threads are an optimisation: never fail for them
        switches = []
    _BLAS_SWITCHES = tuple(switches)
    return _BLAS_SWITCHES


def largest_exact_scale(model: Any, K_bar: ArrayLike, X: Polytope, U: Polytope, D: ConvexSet,
                        steady: Any, lam: float = 0.99) -> float:
    """Largest α with Ω(αD) ≠ ∅: the tightened steady-state set of (8) is affine in α.

    :func:`lbmpc.invariant.state_constraints` without D and with D give the right-hand
    sides at α = 0 and α = 1 (F∞(αD) = αF∞(D)); one LP in (x, θ, α) maximises α.
    """
    from scipy.optimize import linprog

    from lbmpc import invariant

    P0 = invariant.state_constraints(model, K_bar, X, U, steady, lam=lam)
    P1 = invariant.state_constraints(model, K_bar, X, U, steady, lam=lam, D=D)
    if P0.F.shape != P1.F.shape or not np.allclose(P0.F, P1.F):
        raise ValueError("state_constraints changed shape with D")  # pragma: no cover
    slope = P1.h - P0.h
    n = P0.F.shape[1]
    c = np.zeros(n + 1)
    c[-1] = -1.0
    res = linprog(c, A_ub=np.hstack([P0.F, -slope[:, None]]), b_ub=P0.h,
                  bounds=[(None, None)] * n + [(0.0, 1e6)], method="highs")
    return float(res.x[-1]) if res.status == 0 else 0.0


def exact_terminal_error(status: str, scale: float, max_scale: float | None,
                         what: str = "for this model") -> TerminalSetError:
    """The :class:`TerminalSetError` of an exact Ω that could not be used: ``status`` of
    its computation, the ``scale`` of D asked for and, if known, the largest that works."""
    if max_scale is not None and max_scale < scale:
        why = (f"it is empty at disturbance_scale {scale:g} and exists only for "
               f"disturbance_scale <= {math.floor(max_scale * 1000) / 1000:.3f}")
    else:
        why = f"status: {status}"
    return TerminalSetError(
        f"the exact terminal set Ω {what} could not be computed ({why}); use "
        "terminal_set 'outer' (the outer approximation ω of eq. 11, the default) or a "
        "smaller disturbance_scale", status=status, disturbance_scale=scale,
        max_disturbance_scale=max_scale)


TIGHTENINGS = ("first_step", "tube")
QP_FORMS = ("qp", "lsq")
TARGETS = ("learned", "paper", "nominal")
#: Largest QP (number of variables N m + n_θ) that takes the compiled path as one group
#: when it does not separate (above it the full QP through numpy is faster, measured).
ONE_GROUP_MAX_VARIABLES = 64


def _all_finite(a: FloatArray) -> bool:
    """``np.isfinite(a).all()`` for a float vector; ``a'a`` first (one cheap call)."""
    return math.isfinite(float(a @ a)) or bool(np.isfinite(a).all())


def _fast_vector(value: ArrayLike, name: str, length: int, *, finite: bool) -> FloatArray:
    """A fresh float64 vector of ``length``; :func:`as_vector`'s checks and messages.

    The common case (a well-formed array) costs one copy and one dot product; anything
    else goes through :func:`as_vector`, which raises with the usual wording.
    """
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (length,) or (finite and not _all_finite(arr)):
        return as_vector(value, name, length, finite=finite, copy=True)
    return arr


# --------------------------------------------------------------------------- protocols


class Oracle(Protocol):
    """What the controller needs of an oracle (:class:`lbmpc.learning.oracle.AffineOracle`)."""

    @property
    def n_params(self) -> int:
        """len(β)."""
        ...

    def matrices(self, beta: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """F(β), H(β), z(β) of eq. (5)."""
        ...


# The estimator protocol (x_hat, reset, update; β optional) is lbmpc.learning.observer.Estimator,
# re-exported here.


# --------------------------------------------------------------------------- parameters


@dataclass(frozen=True, eq=False)
class LBMPCParameters:
    """Everything that defines the optimisation problem (12)–(15); arrays read-only.

    Attributes
    ----------
    model : LinearAffineModel
        Nominal model (A, B, C, k).
    steady : SteadyState
        Steady-state parametrisation of eq. (6); θ of the QP lives in its space.
    Q : ndarray (n, n)
        Stage state weight of (12).
    R : ndarray (m, m)
        Stage input weight of (12), as used (for the quadrotor ``8·R_base``).
    P : ndarray (n, n)
        Terminal weight; eq. (16) with K.
    K : ndarray (m, n)
        Prediction gain (``ǔ = K x̄ + c``), LQR for (A, B, Q, R).
    K_bar : ndarray (m, n)
        Terminal-set gain of ω / Ω (used only there and in the feedback fallback).
    X, U : Polytope
        State and input constraint sets. A :class:`~lbmpc.sets.Box` or a pair
        ``(lower, upper)`` of vectors is accepted and converted
        (:func:`lbmpc.sets.as_polytope`; an infinite bound of X adds no row, U's must be
        finite).
    D : ConvexSet
        One-step disturbance set (a :class:`~lbmpc.sets.Box` for the quadrotor; a pair
        ``(lower, upper)`` is converted to one).
    terminal : Polytope
        Terminal set on ``(x, θ)``: ω of eq. (11) or Ω.
    terminal_name : str
        The set's name: ``"omega"`` (ω, ``terminal_set="outer"``), ``"Omega"`` (Ω,
        ``terminal_set="exact"``) or ``"custom"``.
    horizon : int
        N.
    tightening : str
        ``"first_step"`` (paper, eq. 15) or ``"tube"`` (original LBMPC).
    theta_weight : float
        ε of the θ regulariser.
    terminal_shift : ndarray (terminal rows, 2m) or None
        How the terminal set's right-hand side moves with a change ``Δ = (Δ lower, Δ
        upper)`` of the input box (:func:`input_box_shift`): set for ω when U is a box,
        None (the terminal set does not move) otherwise.
    viability : Polytope or None
        A viable subset S of X applied to the last predicted states (``x̄_i ∈ S`` for
        i ≥ ``viability_from``), e.g. the stopping limits of
        :func:`lbmpc.invariant.stopping_constraints` (the speed toward a wall limited by
        the distance to it) and speed caps. Every plan ends where the vehicle can still
        stop inside X, so it starts braking early enough for the dynamics' lag (an
        attitude loop). Not on the first stages, whose states no input of this step can
        move (measured: on x̄_1, a plan riding S at x̄_2 made 10 % of the steps of the
        paper's step manoeuvre infeasible by estimation noise alone). Not tightened by D.
    viability_from : int or None
        First stage with the viability rows (None: N, the last only).

    Examples
    --------
    Made by :func:`lbmpc_parameters`, which computes what is not given; a value with
    read-only arrays:

    >>> import dataclasses
    >>> import numpy as np
    >>> from lbmpc.model import LinearAffineModel, steady_state_parametrization
    >>> model = LinearAffineModel([[1.0, 0.05], [0.0, 1.0]], [[0.00125], [0.05]],
    ...                           [[1.0, 0.0]], dt=0.05)
    >>> params = lbmpc_parameters(
    ...     model, steady_state_parametrization(model, [0]), Q=np.eye(2), R=np.eye(1),
    ...     X=([-2, -1], [2, 1]), U=([-1], [1]), D=([-1e-3, -1e-2], [1e-3, 1e-2]), horizon=10)
    >>> params.horizon, params.K.shape, params.K.flags.writeable, params.terminal.dim
    (10, (1, 2), False, 3)
    >>> dataclasses.replace(params, horizon=5).horizon
    5
    """

    model: LinearAffineModel
    steady: SteadyState
    Q: FloatArray
    R: FloatArray
    P: FloatArray
    K: FloatArray
    K_bar: FloatArray
    X: Polytope
    U: Polytope
    D: ConvexSet
    terminal: Polytope
    terminal_name: str
    horizon: int
    tightening: str = "first_step"
    theta_weight: float = 1e-3
    terminal_shift: FloatArray | None = None
    viability: Polytope | None = None
    viability_from: int | None = None

    def __post_init__(self) -> None:
        n, m = self.model.n_states, self.model.n_inputs
        nt = self.steady.n_theta
        set_ = object.__setattr__
        set_(self, "X", as_polytope(self.X, "X", n))
        set_(self, "U", as_polytope(self.U, "U", m, finite=True))
        set_(self, "D", as_convex_set(self.D, "D", n))
        if self.terminal_shift is not None:
            set_(self, "terminal_shift", frozen_array(as_matrix(
                self.terminal_shift, "terminal_shift", self.terminal.n_rows, 2 * m)))
        set_(self, "Q", frozen_array(as_square(self.Q, "Q", n)))
        set_(self, "R", frozen_array(as_square(self.R, "R", m)))
        set_(self, "P", frozen_array(as_square(self.P, "P", n)))
        set_(self, "K", frozen_array(as_matrix(self.K, "K", m, n)))
        set_(self, "K_bar", frozen_array(as_matrix(self.K_bar, "K_bar", m, n)))
        for name, S, dim in (("X", self.X, n), ("U", self.U, m), ("D", self.D, n),
                             ("terminal", self.terminal, n + nt)):
            if S.dim != dim:
                raise ValueError(f"{name} must have dimension {dim}, got {S.dim}")
        if self.viability is not None and self.viability.dim != n:
            raise ValueError(f"viability must have dimension {n}, got {self.viability.dim}")
        if int(self.horizon) < 1:
            raise ValueError(f"horizon must be >= 1, got {self.horizon}")
        set_(self, "horizon", int(self.horizon))
        if self.tightening not in TIGHTENINGS:
            raise ValueError(f"tightening must be one of {TIGHTENINGS}, got {self.tightening!r}")
        if self.viability_from is not None and not (
                isinstance(self.viability_from, (int, np.integer))
                and 1 <= int(self.viability_from) <= self.horizon):
            raise ValueError(f"viability_from must be None or an integer in [1, horizon="
                             f"{self.horizon}], got {self.viability_from!r}")
        set_(self, "theta_weight", check_positive(self.theta_weight, "theta_weight"))


def lbmpc_parameters(
    model: LinearAffineModel,
    steady: SteadyState,
    *,
    Q: ArrayLike,
    R: ArrayLike,
    X: Polytope | Box | tuple[ArrayLike, ArrayLike],
    U: Polytope | Box | tuple[ArrayLike, ArrayLike],
    D: ConvexSet | tuple[ArrayLike, ArrayLike],
    horizon: int,
    K: ArrayLike | None = None,
    P: ArrayLike | None = None,
    K_bar: ArrayLike | None = None,
    R_terminal: ArrayLike | None = None,
    terminal_set: str | Polytope = "outer",
    tightening: str = "first_step",
    theta_weight: float = 1e-3,
    omega_max_seconds: float = 60.0,
    omega_kwargs: dict[str, Any] | None = None,
    viability: Polytope | None = None,
    viability_from: int | None = None,
) -> LBMPCParameters:
    """Build :class:`LBMPCParameters` for any linear affine model, computing what is not given.

    Parameters
    ----------
    model, steady
        Nominal model and its steady-state parametrisation (eq. 6).
    Q, R : array_like
        Stage weights of (12) (R as used in the cost).
    X, U : Polytope, Box or (array_like, array_like)
        Constraint sets; a pair ``(lower, upper)`` of vectors is the box between them
        (:func:`lbmpc.sets.as_polytope`: an infinite bound of X adds no row, U's bounds
        must be finite).
    D : ConvexSet or (array_like, array_like)
        One-step disturbance set; a pair ``(lower, upper)`` is a :class:`~lbmpc.sets.Box`.
    horizon : int
        N.
    K, P : array_like, optional
        Default: ``dlqr_paper(A, B, Q, R)`` (u = K x), i.e. K from the DARE and P from eq. (16).
    K_bar : array_like, optional
        Terminal-set gain; default LQR for (A, B, Q, R_terminal).
    R_terminal : array_like, optional
        Input weight for K̄ (default R: then K̄ = K).
    terminal_set : {"outer", "exact"} or Polytope
        ω of eq. (11) (``"outer"``, the default), the exact Ω (``"exact"``; raises
        :class:`TerminalSetError` if it cannot be computed), or a polytope on (x, θ)
        given by the user. The earlier spellings ``"omega"`` and ``"Omega"`` are accepted.
    tightening : {"first_step", "tube"}
    theta_weight : float
        ε of the θ regulariser.
    omega_max_seconds : float
        Time cap for Ω.
    omega_kwargs : dict, optional
        Extra arguments for :func:`lbmpc.invariant.maximal_invariant_set`.
    viability : Polytope, optional
        A viable set on the last predicted states (:class:`LBMPCParameters`).
    viability_from : int, optional
        First stage with the viability rows (default N: the last only).

    Raises
    ------
    TypeError, ValueError
        A set of the wrong kind or dimension (the message names it).

    Examples
    --------
    >>> import numpy as np
    >>> from lbmpc.model import LinearAffineModel, steady_state_parametrization
    >>> model = LinearAffineModel([[1.0, 0.05], [0.0, 1.0]], [[0.00125], [0.05]],
    ...                           [[1.0, 0.0]], dt=0.05)
    >>> params = lbmpc_parameters(
    ...     model, steady_state_parametrization(model, [0]), Q=np.eye(2), R=np.eye(1),
    ...     X=([-2, -1], [2, 1]), U=([-1], [1]), D=([-1e-3, -1e-2], [1e-3, 1e-2]), horizon=10)
    >>> params.X.n_rows, params.U.n_rows, params.terminal_name
    (4, 2, 'omega')
    """
    from lbmpc import invariant

    X = as_polytope(X, "X", model.n_states)
    U = as_polytope(U, "U", model.n_inputs, finite=True)
    D = as_convex_set(D, "D", model.n_states)

    Km, Pm = dlqr_paper(model.A, model.B, Q, R) if (K is None or P is None) else (K, P)
    if K is not None:
        Km = as_matrix(K, "K", model.n_inputs, model.n_states)
    if P is not None:
        Pm = as_square(P, "P", model.n_states)
    if K_bar is None:
        K_bar, _ = dlqr_paper(model.A, model.B, Q, R if R_terminal is None else R_terminal)
    T_shift: FloatArray | None = None
    chosen_set = terminal_set if isinstance(terminal_set, Polytope) else terminal_set_name(terminal_set)
    if isinstance(chosen_set, Polytope):
        T, name = chosen_set, "custom"
    elif chosen_set == "outer":
        S_U = input_box_shift(U)
        if S_U is None:
            T = invariant.outer_approximation(model, K_bar, X, U, D, steady,
                                              remove_redundant=True)
        else:
            T, T_shift = invariant.outer_approximation_with_shift(
                model, K_bar, X, U, D, steady, S_U, remove_redundant=True)
        name = "omega"
    else:
        res = invariant.maximal_invariant_set(
            model, K_bar, X, U, D, steady, max_seconds=omega_max_seconds,
            **(omega_kwargs or {}),
        )
        if not res.converged or res.is_empty:
            raise exact_terminal_error(res.status.value, 1.0, None)
        T, name = res.polytope, "Omega"
    return LBMPCParameters(
        model=model, steady=steady, Q=np.asarray(Q), R=np.asarray(R), P=np.asarray(Pm),
        K=np.asarray(Km), K_bar=np.asarray(K_bar), X=X, U=U, D=D, terminal=T,
        terminal_name=name, horizon=horizon, tightening=tightening, theta_weight=theta_weight,
        terminal_shift=T_shift, viability=viability,
        viability_from=None if viability_from is None else int(viability_from),
    )


# --------------------------------------------------------------------------- constraints


def input_box_shift(U: Polytope) -> FloatArray | None:
    """How the rows of a box U move when its bounds move: ``Δh = S (Δlower, Δupper)``.

    For ``U = {lower ≤ u ≤ upper}`` written with rows ``c·u_k ≤ h`` (c > 0) and
    ``−c·u_k ≤ h``, ``S`` has ``c`` in the column of ``Δupper_k`` and ``−c`` in that of
    ``Δlower_k``. Returns None if some row of U is not axis-aligned (not a box): a
    time-varying input box is then not available.
    """
    m = U.dim
    S = np.zeros((U.n_rows, 2 * m))
    for i, f in enumerate(np.asarray(U.F)):
        nz = np.flatnonzero(f)
        if nz.size != 1:
            return None
        k = int(nz[0])
        c = float(f[k])
        if c > 0:
            S[i, m + k] = c
        else:
            S[i, k] = c  # −|c|·u_k ≤ h = −|c|·lower: Δh = −|c|·Δlower
    return S


def _two_sided(
    F: FloatArray, h: FloatArray, S: FloatArray | None = None, q: int = 0,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Rows ``F x ≤ h (+ S Δ)`` as double-sided rows ``lo (+ S_lo Δ) ≤ G x ≤ hi (+ S_hi Δ)``.

    Opposite pairs are merged, so a box gives one row per coordinate (what active-set
    solvers like best: no pair of parallel rows that could both be active). Rows are
    normalised; exact duplicates keep the tighter bound when they move alike (else both
    stay). Zero rows are dropped (``0 ≤ h_i`` holds or the set is empty, which the set
    constructions report) unless they move with Δ: those stay as rows that no
    variable can change (e.g. "the steady input lies in U_t").
    """
    F = np.asarray(F, dtype=np.float64)
    h = np.asarray(h, dtype=np.float64)
    q = q if S is None else int(np.asarray(S).shape[1])
    Sm = np.zeros((F.shape[0], q)) if S is None else np.asarray(S, dtype=np.float64)
    norms = np.linalg.norm(F, axis=1)
    moving = np.any(Sm != 0.0, axis=1)
    rows: dict[bytes, int] = {}
    G: list[FloatArray] = []
    lo: list[float] = []
    hi: list[float] = []
    s_lo: list[FloatArray] = []
    s_hi: list[FloatArray] = []
    zero_q = np.zeros(q)
    for f, b, sv, nrm, mv in zip(F, h, Sm, norms, moving, strict=True):
        if nrm == 0.0:
            if mv:
                G.append(np.zeros(F.shape[1]))
                lo.append(-np.inf)
                hi.append(float(b))
                s_lo.append(zero_q)
                s_hi.append(sv.copy())
            continue
        fn, bn, sn = f / nrm, b / nrm, sv / nrm
        key = np.round(fn, 12) + 0.0  # + 0.0 turns -0.0 into 0.0
        k_pos, k_neg = key.tobytes(), (-key + 0.0).tobytes()
        if k_pos in rows and np.array_equal(s_hi[rows[k_pos]], sn):
            i = rows[k_pos]
            hi[i] = min(hi[i], bn)
        elif k_neg in rows and lo[rows[k_neg]] == -np.inf:
            i = rows[k_neg]
            lo[i] = -bn
            s_lo[i] = -sn
        elif k_neg in rows and np.array_equal(s_lo[rows[k_neg]], -sn):
            i = rows[k_neg]
            lo[i] = max(lo[i], -bn)
        else:
            if k_pos not in rows:
                rows[k_pos] = len(G)
            G.append(fn)
            lo.append(-np.inf)
            hi.append(bn)
            s_lo.append(zero_q)
            s_hi.append(sn)
    if not G:
        return (np.zeros((0, F.shape[1])), np.zeros(0), np.zeros(0), np.zeros((0, q)),
                np.zeros((0, q)))
    return np.array(G), np.array(lo), np.array(hi), np.array(s_lo), np.array(s_hi)


def _build_constraints(params: LBMPCParameters) -> Any:
    """The rows of (15) (or the tube variant) on ``w = (x̄_1..x̄_N, ǔ_0..ǔ_{N−1}, θ)``.

    Rows that come from U move with the input box (``S_lo``, ``S_hi`` on
    ``Δ = (Δlower, Δupper)``, 2m entries) when U is a box; the others do not.
    """
    from lbmpc import invariant

    n, m = params.model.n_states, params.model.n_inputs
    nt, N = params.steady.n_theta, params.horizon
    X, U, D, T = params.X, params.U, params.D, params.terminal
    S_U = input_box_shift(U)
    q = 2 * m if S_U is not None else 0
    b = ConstraintBuilder(n, m, nt, N, n_shift=q)
    S_T = params.terminal_shift if q else None
    V = params.viability
    first_v = N if params.viability_from is None else params.viability_from
    if params.tightening == "first_step":
        XD = invariant.tighten_by_disturbance(X, D)
        # X ⊖ D ⊆ X row by row when h_D(F_i) ≥ 0 (D ∋ 0): then x̄_1 ∈ X is implied.
        skip_x1 = bool(np.all(support(D, X.F) >= 0.0)) if X.n_rows else True

        def with_viability(P: Polytope, i: int) -> Polytope:
            # On the stages of S, one set of rows: a row of S parallel to one of X
            # (a speed cap) tightens it instead of adding a row (_two_sided merges).
            if V is None or i < first_v:
                return P
            return Polytope(np.vstack([P.F, V.F]), np.concatenate([P.h, V.h]))

        Gd, lod, hid, _, _ = _two_sided(*_fh(with_viability(XD, 1)))
        b.state(1, Gd, lod, hid, "X-D")
        Gx, lox, hix, _, _ = _two_sided(X.F, X.h)
        if V is not None:
            Gv, lov, hiv, _, _ = _two_sided(*_fh(with_viability(X, N)))
        for i in range(1 if skip_x1 else 0, N):
            if V is not None and i + 1 >= first_v:
                b.state(i + 1, Gv, lov, hiv, "X")
            else:
                b.state(i + 1, Gx, lox, hix, "X")
        Gu, lou, hiu, slu, shu = _two_sided(U.F, U.h, S_U)
        for j in range(N):
            b.input(j, Gu, lou, hiu, "U", S_lo=slu if q else None, S_hi=shu if q else None)
        Gt, lot, hit, slt, sht = _two_sided(T.F, T.h, S_T, q)
        b.state(1, Gt[:, :n], lot, hit, "terminal", F_theta=Gt[:, n:],
                S_lo=slt if q else None, S_hi=sht if q else None)
    else:
        # Original LBMPC: x̄_i ∈ X ⊖ R_i, ǔ_i ∈ U ⊖ K R_i, (x̄_N, θ) ∈ T ⊖ (R_N × {0}),
        # with R_i = ⊕_{j<i} (A+BK)^j D (support functions, lbmpc.invariant).
        A, B, K = params.model.A, params.model.B, params.K
        tube = invariant.tube_tightening(A, B, K, X, U, D, N)
        for i in range(1, N + 1):
            G_, lo_, hi_, _, _ = _two_sided(tube.Fx, tube.hx[i])
            b.state(i, G_, lo_, hi_, "X-R")
        for j in range(N):
            G_, lo_, hi_, sl_, sh_ = _two_sided(
                tube.Fu, tube.hu[j], S_U if tube.Fu.shape == U.F.shape else None, q)
            b.input(j, G_, lo_, hi_, "U-KR", S_lo=sl_ if q else None, S_hi=sh_ if q else None)
        # Tighten only the x part of the terminal rows: h_i − h_{R_N}(F_i,x).
        Tx = Polytope(T.F[:, :n], T.h)
        tt = invariant.tube_tightening(A, B, K, Tx, U, D, N)
        Gt, lot, hit, slt, sht = _two_sided(T.F, tt.hx[N], S_T, q)
        b.state(N, Gt[:, :n], lot, hit, "terminal", F_theta=Gt[:, n:],
                S_lo=slt if q else None, S_hi=sht if q else None)
    if V is not None and params.tightening != "first_step":
        Gs, los, his, _, _ = _two_sided(V.F, V.h)
        for i in range(first_v, N + 1):
            b.state(i, Gs, los, his, "viability")
    return b.build()


def _fh(P: Polytope) -> tuple[FloatArray, FloatArray]:
    return P.F, P.h


# --------------------------------------------------------------------------- target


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
    return _Target(model, steady, target)(
        as_matrix(F, "F", n, n, copy=True), as_matrix(H, "H", n, m, copy=True),
        as_vector(z, "z", n, copy=True), as_vector(theta_sp, "theta_sp", steady.n_theta, copy=True))


class _Target:
    """Precomputed pieces of :func:`learned_steady_state` (the per-step solve is one LU)."""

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

    def warm_up(self, ABk: FloatArray, theta_sp: FloatArray) -> None:
        """Load the compiled solve of the learned target (see ``LBMPCController._warm_up``)."""
        _kern.learned_target(ABk, self.S, self.s0, theta_sp, np.empty(self.n), np.empty(self.m))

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
            return st.Lambda @ theta_sp + st.x0, st.Psi @ theta_sp + st.u0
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
        if _kern.learned_target(ABk, self.S, self.s0, theta_sp, x_s, u_s):
            return x_s, u_s
        M = self.M.copy()  # its last n_θ rows (S, 0) never change
        M[:n] += ABk[:, : M.shape[1]] - self._ABk0[:, : M.shape[1]]
        rhs = np.concatenate([-ABk[:, -1], theta_sp + self.s0])
        sol = np.asarray(np.linalg.lstsq(M, rhs, rcond=None)[0], dtype=np.float64)
        return sol[:n], sol[n:]


# --------------------------------------------------------------------------- info


class StepStatus(enum.StrEnum):
    """What the applied command came from.

    Examples
    --------
    A string enum: it compares equal to its value, as the trajectory files store it.

    >>> StepStatus.OPTIMAL == "optimal", StepStatus("fallback_feedback").name
    (True, 'FALLBACK_FEEDBACK')
    >>> [s.value for s in StepStatus if s.value.startswith("fallback")]
    ['fallback_shifted', 'fallback_recovery', 'fallback_feedback']
    """

    OPTIMAL = "optimal"
    FALLBACK_SHIFTED = "fallback_shifted"
    FALLBACK_RECOVERY = "fallback_recovery"
    FALLBACK_FEEDBACK = "fallback_feedback"


class InputLimits(Protocol):
    """A state-dependent limit on the applied command (e.g. tilt against thrust margin).

    Called every step with the estimate the command is computed from and the input
    disturbance estimate (zeros without one); returns the bounds ``(lower, upper)`` the
    applied command must respect this step (each (m,); ±inf where there is no limit).
    They are intersected with U's box.
    """

    def __call__(self, x_hat: FloatArray,
                 input_disturbance: FloatArray) -> tuple[FloatArray, FloatArray]: ...


@dataclass(eq=False)
class LBMPCStepInfo:
    """Info of one :meth:`LBMPCController.step` (``ctrl.last``).

    Attributes
    ----------
    status : StepStatus
        ``optimal``, ``fallback_shifted``, ``fallback_recovery`` or ``fallback_feedback``.
    qp_status : str
        The solver's status (:class:`lbmpc.solvers.QPStatus` value), ``"not_solved"``
        when the QP was not solved, or ``"error"`` when the solver raised.
    message : str
        Why a fallback was taken, what the estimator rejected, a projected set point
        (empty when all is nominal).
    estimate_status : str
        What the estimator did with this step's measurement: ``"ok"`` (every channel
        used), ``"rejected"`` (some channels left out, see ``message``),
        ``"reinitialised"`` (the state was re-initialised from the measurements),
        ``"initialised"`` (``step`` before ``reset``: initialised from this
        measurement) or ``"failed"`` (the update raised; the estimate was held).
    n_rejected_channels : int
        Channels of this step's measurement the estimator left out.
    x_hat : ndarray (n,)
        The estimate x̂[n] the command was computed from.
    beta : ndarray (p,)
        β[n] used (zeros without an oracle).
    disturbance : ndarray (m,)
        The input disturbance estimate d̂ used (the plan is on ``u + d̂``); zeros
        without one.
    u_lower, u_upper : ndarray (m,)
        The bounds the applied command had to respect this step (U's box, intersected
        with the state-dependent limits).
    F, H, z : ndarray
        Oracle matrices used.
    setpoint : ndarray (n_θ,)
    x_s, u_s : ndarray
        Target of the cost (12) (``u_s`` is an effective input, ``u + d̂``).
    u : ndarray (m,)
        The command applied.
    c : ndarray (N, m)
        The optimal (or shifted) c; NaN for the feedback fallback.
    theta : ndarray (n_θ,)
        The optimal θ (the last feasible θ for the feedback fallback).
    u_plan, x_bar, x_tilde : ndarray (N, m), (N+1, n), (N+1, n)
        Planned ǔ (effective inputs), nominal prediction x̄ and learned prediction x̃
        (NaN for the feedback fallback).
    objective : float
        Value of (12) plus the θ regulariser at the plan (NaN when none).
    iterations : int
        Solver iterations.
    t_estimate, t_build, t_solve, t_total : float
        Seconds: estimator update, QP data update, solver call, whole step.

    Examples
    --------
    >>> import numpy as np
    >>> from lbmpc.model import LinearAffineModel, steady_state_parametrization
    >>> from lbmpc.learning.observer import LuenbergerObserver, observer_gain
    >>> model = LinearAffineModel([[1.0, 0.05], [0.0, 1.0]], [[0.00125], [0.05]],
    ...                           [[1.0, 0.0]], dt=0.05)
    >>> params = lbmpc_parameters(
    ...     model, steady_state_parametrization(model, [0]), Q=np.eye(2), R=np.eye(1),
    ...     X=([-2, -1], [2, 1]), U=([-1], [1]), D=([-1e-3, -1e-2], [1e-3, 1e-2]), horizon=10)
    >>> ctrl = LBMPCController(params, LuenbergerObserver(model, observer_gain(model.A, model.C,
    ...                                                                        [0.5, 0.6])))
    >>> ctrl.reset([0.0])
    >>> u = ctrl.step([0.0], [1.0])
    >>> info = ctrl.last
    >>> info.status, info.qp_status, info.estimate_status, info.message
    (<StepStatus.OPTIMAL: 'optimal'>, 'optimal', 'ok', '')
    >>> info.x_s, info.u_plan.shape, bool(np.array_equal(info.u, u))
    (array([1., 0.]), (10, 1), True)
    """

    status: StepStatus
    qp_status: str
    message: str
    estimate_status: str
    n_rejected_channels: int
    x_hat: FloatArray
    beta: FloatArray
    disturbance: FloatArray
    u_lower: FloatArray
    u_upper: FloatArray
    F: FloatArray
    H: FloatArray
    z: FloatArray
    setpoint: FloatArray
    x_s: FloatArray
    u_s: FloatArray
    u: FloatArray
    c: FloatArray
    theta: FloatArray
    u_plan: FloatArray
    x_bar: FloatArray
    x_tilde: FloatArray
    objective: float
    iterations: int
    t_estimate: float
    t_build: float
    t_solve: float
    t_total: float


def _join(a: str, b: str) -> str:
    return f"{a}; {b}" if a and b else (a or b)


# --------------------------------------------------------------------------- QP paths


class QPPath(Protocol):
    """How the controller's QP is kept up to date and solved: one implementation per
    path, chosen once when the controller is built (:func:`make_qp_path`).

    ``name`` is :attr:`LBMPCController.qp_path`: ``"per_group"`` and ``"one_group"``
    (:class:`CompiledQPPath`: the per-group QPs of :mod:`lbmpc.mpc.decoupled`, DAQP
    on each), ``"full"`` (:class:`FullQPPath`, :class:`FullLSQPath`: the full condensed
    QP through any backend of :mod:`lbmpc.solvers`, QP or least-squares form). Each step
    calls :meth:`update` once, then :meth:`solve`, and :meth:`violation` on the point;
    :meth:`set_learned` when the learned model moved, :meth:`recover` after a failure.

    Examples
    --------
    >>> import numpy as np
    >>> from lbmpc.model import LinearAffineModel, steady_state_parametrization
    >>> from lbmpc.learning.observer import LuenbergerObserver, observer_gain
    >>> model = LinearAffineModel([[1.0, 0.05], [0.0, 1.0]], [[0.00125], [0.05]],
    ...                           [[1.0, 0.0]], dt=0.05)
    >>> params = lbmpc_parameters(
    ...     model, steady_state_parametrization(model, [0]), Q=np.eye(2), R=np.eye(1),
    ...     X=([-2, -1], [2, 1]), U=([-1], [1]), D=([-1e-3, -1e-2], [1e-3, 1e-2]), horizon=10)
    >>> obs = LuenbergerObserver(model, observer_gain(model.A, model.C, [0.5, 0.6]))
    >>> LBMPCController(params, obs).qp_path  # 11 variables, one group: compiled
    'one_group'
    >>> LBMPCController(params, obs, solver="quadprog").qp_path
    'full'
    """

    #: ``"per_group"``, ``"one_group"`` or ``"full"``.
    name: str
    #: The backend object: :class:`lbmpc.mpc.decoupled.DecoupledDAQP` or a
    #: :class:`lbmpc.solvers.QPSolver`.
    solver: Any
    #: The per-group QPs (:class:`lbmpc.mpc.decoupled.DecoupledQP`), None on the full path.
    groups: Any

    def set_learned(self, ABk: FloatArray) -> None:
        """Bring the QP to the learned model ``[A+F | B+H | k+z]`` (n, n + m + 1)."""
        ...

    def condensed(self) -> CondensedLBMPC:
        """The full condensed QP, up to date with the last :meth:`set_learned`."""
        ...

    def update(self, x_hat: FloatArray, x_s: FloatArray, u_s: FloatArray,
               theta_sp: FloatArray, delta: FloatArray | None, model_changed: bool,
               tol: float) -> bool:
        """Costs and bounds at ``x̂`` (and the Hessian if ``model_changed``) to the
        backend; whether the rows μ cannot move hold (to ``tol``)."""
        ...

    def solve(self) -> QPResult:
        """Solve the QP of the last :meth:`update` (full-QP layout)."""
        ...

    def violation(self, mu: FloatArray) -> float:
        """Largest violation of the QP rows by the solution ``mu`` of :meth:`solve`."""
        ...

    def recover(self, x_hat: FloatArray, delta: FloatArray | None, fixed_ok: bool,
                x_s: FloatArray, u_s: FloatArray,
                theta_sp: FloatArray) -> tuple[FloatArray | None, str]:
        """The recovery QP after a failed :meth:`solve` (state rows soft): μ or None,
        and a note for the info."""
        ...

    def reset_warm_start(self) -> None:
        """Forget the backend's warm (hot) start."""
        ...


class CompiledQPPath:
    """The per-group QPs (:class:`~lbmpc.mpc.decoupled.DecoupledQP`), refreshed by the
    compiled kernels and solved by :class:`~lbmpc.mpc.decoupled.DecoupledDAQP`
    (:class:`QPPath` ``"per_group"``, or ``"one_group"`` for a QP that does not separate).

    Parameters
    ----------
    qp : CondensedLBMPC
        The full QP (brought up to date only on :meth:`condensed`).
    groups : DecoupledQP
        Its per-group QPs, at the learned model ``ABk``.
    solver : DecoupledDAQP
        The DAQP models of the groups.
    soft_weights : ndarray
        Recovery weight of each row of ``qp.U`` (0: hard).
    ABk : ndarray
        The learned model ``[A+F | B+H | k+z]`` of ``groups``; ``qp`` is brought to it on
        the first :meth:`condensed` (read then: the array may change in place until).

    Examples
    --------
    >>> import numpy as np
    >>> from lbmpc.model import LinearAffineModel, steady_state_parametrization
    >>> from lbmpc.learning.observer import LuenbergerObserver, observer_gain
    >>> model = LinearAffineModel([[1.0, 0.05], [0.0, 1.0]], [[0.00125], [0.05]],
    ...                           [[1.0, 0.0]], dt=0.05)
    >>> params = lbmpc_parameters(
    ...     model, steady_state_parametrization(model, [0]), Q=np.eye(2), R=np.eye(1),
    ...     X=([-2, -1], [2, 1]), U=([-1], [1]), D=([-1e-3, -1e-2], [1e-3, 1e-2]), horizon=10)
    >>> obs = LuenbergerObserver(model, observer_gain(model.A, model.C, [0.5, 0.6]))
    >>> ctrl = LBMPCController(params, obs)  # one group (the quadrotor: three, "per_group")
    >>> ctrl.qp_path, ctrl.qp_groups.G, type(ctrl.qp_solver).__name__
    ('one_group', 1, 'DecoupledDAQP')
    """

    def __init__(self, qp: CondensedLBMPC, groups: Any, solver: Any,
                 soft_weights: FloatArray, ABk: FloatArray) -> None:
        self.name = "per_group" if groups.G > 1 else "one_group"
        self.solver = solver
        self.groups = groups
        self._qp = qp
        self._ABk: FloatArray | None = ABk  # the model the full QP lags behind (None: none)
        self._weights = [soft_weights[r] for r in groups.rows]

    def set_learned(self, ABk: FloatArray) -> None:
        """Refresh the per-group QPs; the full QP on demand (:meth:`condensed`)."""
        self.groups.set_learned_block(ABk)
        self._ABk = ABk

    def condensed(self) -> CondensedLBMPC:
        """The full QP at the learned model of the last :meth:`set_learned`."""
        ABk = self._ABk
        if ABk is not None:
            qp = self._qp
            n, m = qp.n, qp.m
            qp.set_learned_model(ABk[:, :n], ABk[:, n : n + m], ABk[:, n + m])
            self._ABk = None
        return self._qp

    def update(self, x_hat: FloatArray, x_s: FloatArray, u_s: FloatArray,
               theta_sp: FloatArray, delta: FloatArray | None, model_changed: bool,
               tol: float) -> bool:
        """Per-group costs and bounds in place (one kernel), then the DAQP updates."""
        solver = self.solver
        flags = self.groups.stage(x_hat, x_s, u_s, theta_sp, solver.v, solver.blower,
                                  solver.bupper, tol, delta)
        solver.crossed = bool(flags & STAGE_CROSSED)
        solver.update(model_changed)
        return not flags & STAGE_FIXED_VIOLATED

    def solve(self) -> QPResult:
        """Every group solved, the result laid out as the full QP's."""
        result: QPResult = self.solver.solve()
        return result

    def violation(self, mu: FloatArray) -> float:
        """Largest violation of the group rows (the groups' own solutions, i.e. ``mu``)."""
        return float(self.solver.violation())

    def recover(self, x_hat: FloatArray, delta: FloatArray | None, fixed_ok: bool,
                x_s: FloatArray, u_s: FloatArray,
                theta_sp: FloatArray) -> tuple[FloatArray | None, str]:
        """The groups whose QP failed, solved soft; the others keep their solution. With
        violated fixed rows (x̂ outside X) and every group feasible: the QP's plan."""
        solver = self.solver
        bad = [a for a, ok in enumerate(solver.group_ok) if not ok]
        if not bad:
            if fixed_ok:
                return None, ""
            mu = solver.assembled()
            return mu, "recovery: x̂ outside X; the QP of the other rows is feasible"
        if not solver.recover(bad, self._weights):
            return None, "recovery QP failed"
        names = ", ".join(str(a) for a in bad)
        return solver.assembled(), (f"recovery: state rows softened in group(s) {names} "
                                    f"(largest violation {solver.last_slack:.3g})")

    def reset_warm_start(self) -> None:
        """Clear every group's working set."""
        self.solver.reset_warm_start()


class FullQPPath:
    """The full condensed QP through a :class:`lbmpc.solvers.QPSolver` in the QP form
    (29)–(30) (:class:`QPPath` ``"full"``).

    Parameters
    ----------
    qp : CondensedLBMPC
        The QP (at the current learned model).
    solver : QPSolver
        Set up with its Hessian and rows.
    soft_weights : ndarray
        Recovery weight of each row of ``qp.U`` (0: hard).

    Examples
    --------
    >>> import numpy as np
    >>> from lbmpc.model import LinearAffineModel, steady_state_parametrization
    >>> from lbmpc.learning.observer import LuenbergerObserver, observer_gain
    >>> model = LinearAffineModel([[1.0, 0.05], [0.0, 1.0]], [[0.00125], [0.05]],
    ...                           [[1.0, 0.0]], dt=0.05)
    >>> params = lbmpc_parameters(
    ...     model, steady_state_parametrization(model, [0]), Q=np.eye(2), R=np.eye(1),
    ...     X=([-2, -1], [2, 1]), U=([-1], [1]), D=([-1e-3, -1e-2], [1e-3, 1e-2]), horizon=10)
    >>> obs = LuenbergerObserver(model, observer_gain(model.A, model.C, [0.5, 0.6]))
    >>> ctrl = LBMPCController(params, obs, solver="quadprog")
    >>> ctrl.qp_path, ctrl.qp_groups is None, ctrl.qp_solver.name
    ('full', True, 'quadprog')
    """

    name = "full"
    groups = None

    def __init__(self, qp: CondensedLBMPC, solver: QPSolver, soft_weights: FloatArray) -> None:
        self.solver = solver
        self._qp = qp
        self._weights = soft_weights

    def set_learned(self, ABk: FloatArray) -> None:
        """Refresh the learned part of the condensed QP (:meth:`CondensedLBMPC.set_learned_model`)."""
        n, m = self._qp.n, self._qp.m
        self._qp.set_learned_model(ABk[:, :n], ABk[:, n : n + m], ABk[:, n + m])

    def condensed(self) -> CondensedLBMPC:
        """The condensed QP (always up to date on this path)."""
        return self._qp

    def update(self, x_hat: FloatArray, x_s: FloatArray, u_s: FloatArray,
               theta_sp: FloatArray, delta: FloatArray | None, model_changed: bool,
               tol: float) -> bool:
        """``v = −2 W₁'v₁``, the bounds (and W) to the backend, unchecked (the data were
        checked when the QP was built and x̂ is finite)."""
        qp = self._qp
        bL, bU = qp.bounds(x_hat, delta)
        v1 = qp.lsq_target(x_hat, x_s, u_s, theta_sp)
        v = -2.0 * (qp.W1.T @ v1)
        if model_changed:
            self.solver.update_unchecked(W=qp.hessian, v=v, b_L=bL, b_U=bU)
        else:
            self.solver.update_unchecked(v=v, b_L=bL, b_U=bU)
        return qp.fixed_rows_ok(x_hat, tol, delta)

    def solve(self) -> QPResult:
        """The backend's solve."""
        return self.solver.solve()

    def violation(self, mu: FloatArray) -> float:
        """Largest violation of the QP rows by ``mu`` at the bounds of :meth:`update`."""
        return self._qp.qp_rows_violation(mu)

    def recover(self, x_hat: FloatArray, delta: FloatArray | None, fixed_ok: bool,
                x_s: FloatArray, u_s: FloatArray,
                theta_sp: FloatArray) -> tuple[FloatArray | None, str]:
        """The whole QP with its state rows soft (:func:`lbmpc.solvers.solve_soft_qp`)."""
        qp = self._qp
        bL, bU = qp.bounds(x_hat, delta)
        v = -2.0 * (qp.W1.T @ qp.lsq_target(x_hat, x_s, u_s, theta_sp))
        # The soft QP's own backend: DAQP (the default) unless another was chosen.
        soft = solve_soft_qp(qp.hessian, v, qp.U, bL.copy(), bU.copy(), self._weights,
                             solver=self.solver.name)
        if not soft.success:
            return None, "recovery QP failed"
        return np.asarray(soft.x), (f"recovery: state rows softened (largest violation "
                                    f"{soft.max_violation:.3g})")

    def reset_warm_start(self) -> None:
        """The backend's :meth:`~lbmpc.solvers.QPSolver.reset_warm_start`."""
        self.solver.reset_warm_start()


class FullLSQPath(FullQPPath):
    """:class:`FullQPPath` with the backend set up in the least-squares form (27)–(28)
    (:func:`lbmpc.solvers.make_lsq_solver`): ``W₁``, ``v₁`` are handed over instead of
    ``W``, ``v`` (the objective reported is ``‖W₁μ − v₁‖²``).

    Examples
    --------
    >>> import numpy as np
    >>> from lbmpc.model import LinearAffineModel, steady_state_parametrization
    >>> from lbmpc.learning.observer import LuenbergerObserver, observer_gain
    >>> model = LinearAffineModel([[1.0, 0.05], [0.0, 1.0]], [[0.00125], [0.05]],
    ...                           [[1.0, 0.0]], dt=0.05)
    >>> params = lbmpc_parameters(
    ...     model, steady_state_parametrization(model, [0]), Q=np.eye(2), R=np.eye(1),
    ...     X=([-2, -1], [2, 1]), U=([-1], [1]), D=([-1e-3, -1e-2], [1e-3, 1e-2]), horizon=10)
    >>> obs = LuenbergerObserver(model, observer_gain(model.A, model.C, [0.5, 0.6]))
    >>> ctrl = LBMPCController(params, obs, qp_form="lsq")
    >>> ctrl.qp_path, ctrl.qp_form
    ('full', 'lsq')
    """

    def update(self, x_hat: FloatArray, x_s: FloatArray, u_s: FloatArray,
               theta_sp: FloatArray, delta: FloatArray | None, model_changed: bool,
               tol: float) -> bool:
        """``v₁``, the bounds (and ``W₁`` with its Hessian) to the backend, unchecked."""
        qp = self._qp
        bL, bU = qp.bounds(x_hat, delta)
        v1 = qp.lsq_target(x_hat, x_s, u_s, theta_sp)
        # W = 2 W₁'W₁ is the condensed Hessian, already up to date.
        self.solver.update_lsq_unchecked(W1=qp.W1 if model_changed else None, v1=v1.copy(),
                                         b_L=bL, b_U=bU, W=qp.hessian if model_changed else None)
        return qp.fixed_rows_ok(x_hat, tol, delta)


def make_qp_path(qp: CondensedLBMPC, params: LBMPCParameters, oracle: Oracle | None,
                 ABk: FloatArray, *, solver: str, qp_form: str, settings: dict[str, Any],
                 soft_weights: FloatArray) -> QPPath:
    """The :class:`QPPath` of a controller, its QP brought to the learned model ``ABk``.

    The compiled per-group path (:func:`split_qp`) with DAQP in the QP form (no
    ``eps_prox``) when the QP splits (or is small) and every group's DAQP model takes;
    otherwise the full QP through backend ``solver`` in ``qp_form``.

    Examples
    --------
    >>> import numpy as np
    >>> from lbmpc.model import LinearAffineModel, steady_state_parametrization
    >>> from lbmpc.learning.observer import LuenbergerObserver, observer_gain
    >>> model = LinearAffineModel([[1.0, 0.05], [0.0, 1.0]], [[0.00125], [0.05]],
    ...                           [[1.0, 0.0]], dt=0.05)
    >>> params = lbmpc_parameters(
    ...     model, steady_state_parametrization(model, [0]), Q=np.eye(2), R=np.eye(1),
    ...     X=([-2, -1], [2, 1]), U=([-1], [1]), D=([-1e-3, -1e-2], [1e-3, 1e-2]), horizon=10)
    >>> obs = LuenbergerObserver(model, observer_gain(model.A, model.C, [0.5, 0.6]))
    >>> qp = LBMPCController(params, obs).qp
    >>> ABk = np.hstack([model.A, model.B, model.k[:, None]])  # no learning: the nominal model
    >>> path = make_qp_path(qp, params, None, ABk, solver="daqp", qp_form="lsq", settings={},
    ...                     soft_weights=np.ones(qp.U.shape[0]))
    >>> type(path).__name__, path.name
    ('FullLSQPath', 'full')
    """
    n, m = qp.n, qp.m
    if solver == "daqp" and qp_form == "qp" and not settings.get("eps_prox"):
        groups = split_qp(qp, params, oracle)
        if groups is not None:
            from lbmpc.mpc.decoupled import DecoupledDAQP

            groups.set_learned_block(ABk)
            try:
                return CompiledQPPath(qp, groups, DecoupledDAQP(groups, settings),
                                      soft_weights, ABk)
            except ValueError:  # a group DAQP does not take: solve the full QP
                pass
    qp.set_learned_model(ABk[:, :n], ABk[:, n : n + m], ABk[:, n + m])
    bL, bU = qp.bounds(np.zeros(n))
    if qp_form == "lsq":
        W1 = qp.W1
        return FullLSQPath(qp, make_lsq_solver(solver, W1=W1, v1=np.zeros(W1.shape[0]), U=qp.U,
                                               b_L=bL, b_U=bU, **settings), soft_weights)
    return FullQPPath(qp, make_solver(solver, W=qp.hessian, v=np.zeros(qp.n_var), U=qp.U,
                                      b_L=bL, b_U=bU, **settings), soft_weights)


# --------------------------------------------------------------------------- controller


class LBMPCController:
    """LBMPC (eq. 12–16) with an estimator; linear MPC when the oracle is off.

    Parameters
    ----------
    params : LBMPCParameters
        The optimisation problem.
    estimator : Estimator
        Any :class:`lbmpc.learning.observer.Estimator` (``x_hat``, ``reset(x_hat0)``,
        ``update(y, u)``): :class:`lbmpc.learning.dual_ekf.DualEKF`,
        :class:`lbmpc.learning.observer.LuenbergerObserver` or one's own. Gives x̂[n] (and β[n]
        with an oracle, then it needs ``beta``); updated after each command (eq. 19).
        If it has an ``input_disturbance`` (e.g. a DualEKF with an
        :class:`~lbmpc.learning.dual_ekf.InputDisturbance`), the controller is offset-free: it
        plans the effective input ``u + d̂`` and sends ``u``, within U (the input rows of
        (15) and of ω move with d̂; U must be a box). Checked here: a TypeError names
        what is missing.
    oracle : Oracle, optional
        Maps β to (F, H, z). ``None`` or an oracle without parameters
        (``AffineOracle(n, m, [])``) gives linear MPC: F = H = z = 0, no β (as does
        ``learning=False`` with β frozen at 0 in the estimator).
    solver : str
        QP backend name (:func:`lbmpc.solvers.available_solvers`); default DAQP.
    qp_form : {"qp", "lsq"}
        Pass the QP as (29)–(30) or as the least-squares problem (27)–(28).
    target : {"learned", "paper", "nominal"}
        Steady-state target of the cost, see the module docstring.
    feasibility_tol : float
        A solver point violating a row of (15) by more than this is rejected.
    solver_settings : dict, optional
        Passed to the backend.
    input_limits : InputLimits, optional
        A state-dependent limit on the applied command, every step (U must be a box).
    recovery : bool, default True
        When the QP is infeasible and the shifted plan does not hold, solve the QP with
        the state rows softened (:func:`lbmpc.solvers.solve_soft_qp`, exact L1 penalty
        weighted by ``recovery_priority``; input rows stay hard): the plan that brings
        the state back into the constraints fastest within U. Only the groups that are
        infeasible are recovered when the QP separates. False: the paper's feedback
        fallback directly.
    recovery_priority : array_like (n,), optional
        Weight of each state's rows in the recovery (default ones), e.g. more on the
        height of a quadrotor.
    strict : bool, default False
        Raise instead of warning: a step that falls back raises
        :class:`LBMPCFallbackError`, one whose set point is projected
        :class:`SetpointProjectionError`, after the step has completed (estimator
        updated, ``last`` set). For development; by default ``step`` never raises at
        run time and warns once per cause (:class:`LBMPCFallbackWarning`,
        :class:`SetpointProjectionWarning`).
    limit_blas_threads : bool, default True
        Run each step with one BLAS thread (restored after the step; see the module
        docstring). Process-wide for OpenBLAS: BLAS work of other Python threads during
        a step is single-threaded too.

    Notes
    -----
    With DAQP in the QP form, when the model, weights, gains, oracle pattern and every
    QP row are block diagonal over groups of states/inputs/θ (the quadrotor's three
    axes), the QP is solved as independent per-group QPs (:mod:`lbmpc.mpc.decoupled`,
    ``decoupled`` is then True): the same solution up to round-off, with μ, the row
    multipliers and the objective reported as for the full QP (``iterations`` summed
    over the groups). A QP that does not separate takes the same compiled path as one
    group if it has at most :data:`ONE_GROUP_MAX_VARIABLES` variables (``decoupled``
    False; :attr:`qp_path` says which path). The paths give the same solution up to
    round-off on well-conditioned QPs (on very ill-conditioned ones, e.g. Q/R ≳ 1e12,
    their round-off can differ enough to change a status). ``qp`` is the full condensed
    QP, brought up to date on access.

    *Fallbacks*, in order, when the QP is infeasible, the solver fails or x̂ violates a
    row that no input can change (x̂ outside X): the previous plan shifted by one step if
    it satisfies every row of (15); the recovery QP (``recovery``); the feedback law
    ``u_s(θ) + K̄(x̂ − x_s(θ))`` toward an admissible θ, clipped. Every step tries the QP
    first, so control returns to it as soon as it is feasible again.

    *Before reset.* ``step`` before ``reset`` initialises the estimate from that first
    measurement, as ``reset(y)`` would, and says so in the info
    (``estimate_status == "initialised"``); a first measurement that is not finite
    raises RuntimeError.

    Examples
    --------
    Linear MPC of a double integrator with a Luenberger observer (no oracle):

    >>> import numpy as np
    >>> from lbmpc.model import LinearAffineModel, steady_state_parametrization
    >>> from lbmpc.learning.observer import LuenbergerObserver, observer_gain
    >>> model = LinearAffineModel([[1.0, 0.05], [0.0, 1.0]], [[0.00125], [0.05]],
    ...                           [[1.0, 0.0]], dt=0.05)
    >>> params = lbmpc_parameters(
    ...     model, steady_state_parametrization(model, [0]), Q=np.eye(2), R=np.eye(1),
    ...     X=([-2, -1], [2, 1]), U=([-1], [1]), D=([-1e-3, -1e-2], [1e-3, 1e-2]), horizon=10)
    >>> obs = LuenbergerObserver(model, observer_gain(model.A, model.C, [0.5, 0.6]))
    >>> ctrl = LBMPCController(params, obs)
    >>> ctrl.reset([0.0])
    >>> u = ctrl.step([0.0], [1.0])
    >>> ctrl.last.status.value, bool(0 < u[0] <= 1)
    ('optimal', True)
    """

    def __init__(
        self,
        params: LBMPCParameters,
        estimator: Estimator,
        oracle: Oracle | None = None,
        *,
        solver: str = DEFAULT_SOLVER,
        qp_form: str = "qp",
        target: str = "learned",
        feasibility_tol: float = 1e-6,
        solver_settings: dict[str, Any] | None = None,
        input_limits: InputLimits | None = None,
        recovery: bool = True,
        recovery_priority: ArrayLike | None = None,
        strict: bool = False,
        limit_blas_threads: bool = True,
    ) -> None:
        if solver not in available_solvers():
            raise ValueError(
                f"unknown QP solver {solver!r}; installed: {', '.join(available_solvers())}"
            )
        if qp_form not in QP_FORMS:
            raise ValueError(f"qp_form must be one of {QP_FORMS}, got {qp_form!r}")
        if not isinstance(params, LBMPCParameters):
            raise TypeError(f"params must be LBMPCParameters (see lbmpc_parameters), got "
                            f"{type(params).__name__}")
        self.params = params
        self.estimator = estimator
        self.oracle = oracle
        # An oracle without parameters is no oracle: linear MPC, no β to read.
        learned = oracle if oracle is not None and int(oracle.n_params) > 0 else None
        self._oracle: Oracle | None = learned
        check_estimator(estimator, "estimator", needs_beta=learned is not None)
        if learned is not None:
            dims = (params.model.n_states, params.model.n_inputs)
            o_dims = (getattr(learned, "n_states", dims[0]), getattr(learned, "n_inputs", dims[1]))
            if o_dims != dims:
                raise ValueError(f"oracle is for {o_dims[0]} states and {o_dims[1]} inputs, the "
                                 f"model has {dims[0]} and {dims[1]}")
        self.strict = bool(strict)
        self._warned: set[str] = set()
        self.limit_blas_threads = limit_blas_threads
        self.solver_name = solver
        self.qp_form = qp_form
        self.feasibility_tol = check_positive(feasibility_tol, "feasibility_tol")
        md = params.model
        n, m, nt, N = md.n_states, md.n_inputs, params.steady.n_theta, params.horizon
        self.n, self.m, self.n_theta, self.N = n, m, nt, N
        self._n_beta = learned.n_params if learned is not None else 0
        from lbmpc.learning.dual_ekf import DualEKF
        from lbmpc.learning.oracle import AffineOracle

        self._trusted_beta = (isinstance(learned, AffineOracle) and isinstance(estimator, DualEKF)
                              and estimator.oracle.n_params == learned.n_params)
        self._target = _Target(md, params.steady, target)
        nominal = nominal_prediction(md.A, md.B, md.k, params.K, N)
        constraints = _build_constraints(params)
        self._qp = CondensedLBMPC(
            nominal, params.Q, params.R, params.P, nt, params.theta_weight, constraints,
        )
        # A moving input box (disturbance estimate, state-dependent limits) needs rows
        # that know how to move: U must be a box.
        self._has_disturbance = hasattr(estimator, "input_disturbance") and (
            getattr(estimator, "disturbance_model", True) is not None)
        self._input_limits = input_limits
        self._moving_box = self._has_disturbance or input_limits is not None
        if self._moving_box and self._qp.n_shift != 2 * m:
            raise ValueError(
                "an input disturbance estimate or input_limits needs U to be a box "
                "(lower <= u <= upper), so that the input rows can move with them")
        self._delta = np.zeros(self._qp.n_shift)
        self.recovery = bool(recovery)
        prio = np.ones(n) if recovery_priority is None else as_vector(
            recovery_priority, "recovery_priority", n)
        if np.any(prio <= 0):
            raise ValueError("recovery_priority must be > 0")
        self._soft_weights = self._row_weights(constraints, prio)
        settings = dict(solver_settings or {})
        self._settings = settings
        # Admissible set points: θ whose nominal steady state satisfies x_s ∈ X ⊖ D ⊖ D
        # (and S ⊖ D for a viability set S) and u_s ∈ U: sitting at x_s, the predicted
        # states deviate from x_s by about one step of model error (D) and must still
        # lie in X ⊖ D (15) and S. A set point outside is replaced by its projection
        # (see :meth:`admissible_setpoint`).
        st = params.steady
        XmD = params.X.pontryagin_difference(params.D).pontryagin_difference(params.D)
        if params.viability is not None:  # x̄_N ∈ S, about one step of D from x_s
            XmD = XmD.intersect(params.viability.pontryagin_difference(params.D))
        self._theta_F = np.vstack([XmD.F @ st.Lambda, params.U.F @ st.Psi])
        self._theta_h = np.concatenate([XmD.h - XmD.F @ st.x0, params.U.h - params.U.F @ st.u0])
        S_U = input_box_shift(params.U)
        self._theta_S = (np.ascontiguousarray(np.vstack([np.zeros((XmD.n_rows, 2 * m)), S_U]))
                         if S_U is not None else None)
        self._sp_cache: tuple[FloatArray, FloatArray, FloatArray] | None = None
        # Clip box for the applied command (guards round-off of the solver).
        box = params.U.bounding_box()
        self._u_lo, self._u_hi = _kern.owned(box.lower), _kern.owned(box.upper)
        self._zeros = (frozen_array(np.zeros((n, n))), frozen_array(np.zeros((n, m))),
                       frozen_array(np.zeros(n)))
        self._FHz = self._zeros
        self._oracle_zero = True
        # β of the current learned model (NaN: none yet, the next β always "moves").
        self._beta_used = np.full(self._n_beta, np.nan)
        self._ABk0 = np.hstack([md.A, md.B, md.k[:, None]])
        self._ABk_l = self._ABk0.copy()  # learned [A+F | B+H | k+z] of the current β
        # Constant kernel arguments as private C-ordered copies (see _kernels.owned).
        own = _kern.owned
        self._plan_args = (own(md.A), own(md.B), own(md.k), own(params.K))
        # The box of the planned (effective) input, written by _input_box when it moves.
        self._eff_lo, self._eff_hi = own(self._u_lo), own(self._u_hi)
        self._cost_args = (own(params.Q), own(params.R), own(params.P),
                           float(params.theta_weight))
        self._oracle_args: tuple[np.ndarray, ...] | None = None
        if self._trusted_beta:
            o: Any = learned  # an AffineOracle (checked by _trusted_beta)
            co = o.coordinates
            self._oracle_args = (own(co.param, np.int64), own(co.row, np.int64),
                                 own(co.col, np.int64), own(co.scale))
        self._nan_target = (np.full(n, np.nan), np.full(m, np.nan))
        self._write_model(*self._zeros)
        # The QP path (compiled per-group QPs or the full QP), chosen once.
        self._path: QPPath = make_qp_path(
            self._qp, params, learned, self._ABk_l, solver=solver, qp_form=qp_form,
            settings=settings, soft_weights=self._soft_weights)
        self._solver: Any = self._path.solver  # also read by benchmarks/bench_step.py
        self._model_dirty = False
        self._prev_mu: FloatArray | None = None
        self._last_result: QPResult | None = None
        self._theta_last: FloatArray | None = None
        self._last: LBMPCStepInfo | None = None
        self._initialised = False
        self._warm_up()

    def _row_weights(self, rows: Any, priority: FloatArray) -> FloatArray:
        """Recovery weight of each QP row: 0 for input rows (hard), else the largest
        priority among the states the row constrains (1 for θ-only rows)."""
        n, N = self.n, self.N
        G = np.asarray(rows.G)
        state_part = np.abs(G[:, : N * n]).reshape(G.shape[0], N, n).max(axis=1)
        w = np.where(state_part > 0, priority[None, :], 0.0).max(axis=1)
        w[w == 0] = 1.0
        hard = np.array([lab in ("U", "U-KR") for lab in rows.labels], dtype=bool)
        w[hard] = 0.0
        return np.asarray(w[self._qp.qp_rows], dtype=np.float64)

    def _warm_up(self) -> None:
        """Compile (or load from the disk cache, ~10 ms each) every kernel of the step
        (:mod:`lbmpc.mpc._kernels`) now, so that no control period pays for it: one
        optimisation at a steady state, then forgotten, and the kernels of the paths it
        may not take (learned target, plan, the moving input box)."""
        st = self.params.steady
        m = self.m
        _kern.input_box(self._u_lo, self._u_hi, self._u_lo, self._u_hi, np.zeros(m),
                        np.empty(m), np.empty(m), np.empty(m), np.empty(m), np.empty(2 * m))
        if self._theta_S is not None:
            _kern.rows_hold_shifted(self._theta_F, self._theta_h, self._theta_S,
                                    np.zeros(2 * m), np.zeros(self.n_theta), 1e-9)
        theta = self._admissible(np.zeros(self.n_theta), self._delta)
        x_s = st.Lambda @ theta + st.x0
        self.solve_at(x_s, theta, np.zeros(self._n_beta))  # the estimator is not touched
        self._target.warm_up(self._ABk_l, theta)
        self._plan(np.zeros(self._qp.n_var), x_s, x_s, st.Psi @ theta + st.u0, theta,
                   np.zeros(m), self._u_lo.copy(), self._u_hi.copy())
        self._prev_mu = None
        self._theta_last = None
        self._last_result = None
        self._path.reset_warm_start()

    # ------------------------------------------------------------------ properties
    @property
    def qp(self) -> CondensedLBMPC:
        """The condensed QP (eq. 26–30) for the current learned model."""
        # The compiled path refreshes only the per-group QPs; the full one on demand.
        return self._path.condensed()

    @property
    def qp_path(self) -> str:
        """How the QP is solved: ``"per_group"`` (independent per-axis QPs, compiled),
        ``"one_group"`` (a QP that does not separate, compiled as one group) or
        ``"full"`` (the full condensed QP through numpy and the backend's adapter):
        the ``name`` of the controller's :class:`QPPath`."""
        return self._path.name

    @property
    def qp_solver(self) -> Any:
        """The QP backend object of the path (:class:`QPPath`): a
        :class:`lbmpc.mpc.decoupled.DecoupledDAQP` on the compiled path, else the
        :class:`lbmpc.solvers.QPSolver` (e.g. ``qp_solver.qp_data()`` for the QP it holds)."""
        return self._path.solver

    @property
    def qp_groups(self) -> Any:
        """The per-group QPs (:class:`lbmpc.mpc.decoupled.DecoupledQP`) of the compiled
        path, None on the full path."""
        return self._path.groups

    @property
    def compiled_oracle(self) -> bool:
        """Whether β is mapped to the learned model by a compiled kernel (an
        :class:`~lbmpc.learning.oracle.AffineOracle` with a
        :class:`~lbmpc.learning.dual_ekf.DualEKF` of the same oracle, whose β is checked
        and clipped there), rather than by ``oracle.matrices``."""
        return self._trusted_beta

    @property
    def limit_blas_threads(self) -> bool:
        """Whether :meth:`step` runs with one BLAS thread (settable; see the class)."""
        return bool(self._blas_gets)

    @limit_blas_threads.setter
    def limit_blas_threads(self, on: bool) -> None:
        switches = _blas_switches() if on else ()
        self._blas_gets = tuple(get for get, _ in switches)
        self._blas_puts = tuple(put for _, put in switches)

    @property
    def decoupled(self) -> bool:
        """Whether the QP is solved as independent per-axis QPs (:mod:`lbmpc.mpc.decoupled`)."""
        return self._path.name == "per_group"

    @property
    def last(self) -> LBMPCStepInfo | None:
        """Info of the last step (None before the first)."""
        return self._last

    @property
    def beta(self) -> FloatArray:
        """Current β (the estimator's; empty without an oracle or with one without parameters)."""
        if self._oracle is None:
            return np.zeros(0)
        est: Any = self.estimator  # has beta (checked at construction)
        return np.array(est.beta, dtype=np.float64)

    @property
    def x_hat(self) -> FloatArray:
        """Current estimate x̂ (the one the next step will use)."""
        return np.array(self.estimator.x_hat, dtype=np.float64)

    @property
    def offset_free(self) -> bool:
        """Whether the controller plans on the effective input ``u + d̂`` (see the class)."""
        return self._has_disturbance

    @property
    def learning(self) -> bool:
        """Whether the estimator updates β (switchable mid-run, e.g. for mis-learning).

        Turning learning off freezes β where it is; linear MPC is learning off from β = 0.
        """
        return bool(getattr(self.estimator, "learning", False))

    @learning.setter
    def learning(self, on: bool) -> None:
        if not hasattr(self.estimator, "learning"):
            raise AttributeError(
                f"the estimator {type(self.estimator).__name__} has no learning switch"
            )
        self.estimator.learning = bool(on)

    # ------------------------------------------------------------------ lifecycle
    def reset(self, y0: ArrayLike, beta0: ArrayLike | None = None) -> None:
        """Start a run: x̂ from ``y0`` (measured states, zeros elsewhere), β = ``beta0`` or 0."""
        md = self.params.model
        y = as_vector(y0, "y0", md.n_outputs)
        x0 = initial_estimate(md, y)
        b0 = None if beta0 is None else as_vector(beta0, "beta0", self._n_beta)
        if b0 is None or self._oracle is None:
            self.estimator.reset(x0)
        else:
            est: Any = self.estimator  # has beta (checked): reset(x_hat0, beta0)
            est.reset(x0, b0)
        self._prev_mu = None
        self._theta_last = None
        self._beta_used.fill(np.nan)
        self._last = None
        self._path.reset_warm_start()
        self._initialised = True

    def _write_model(self, F: FloatArray, H: FloatArray, z: FloatArray) -> None:
        """The learned model ``[A+F | B+H | k+z]`` from the oracle's matrices into ``_ABk_l``."""
        n, m = self.n, self.m
        ABk = self._ABk_l
        np.add(self._ABk0[:, :n], F, out=ABk[:, :n])
        np.add(self._ABk0[:, n : n + m], H, out=ABk[:, n : n + m])
        np.add(self._ABk0[:, n + m], z, out=ABk[:, n + m])

    def _refresh_learned(self) -> None:
        """Bring the QP (per-group or full: the path's) to the learned model in ``_ABk_l``."""
        self._path.set_learned(self._ABk_l)
        self._model_dirty = True

    # ------------------------------------------------------------------ the step
    def step(self, y: ArrayLike, setpoint: ArrayLike) -> FloatArray:
        """Command for measurement ``y`` and set point ``setpoint`` (θ_sp).

        Uses x̂[n], β[n] predicted by the previous update, solves the QP, then updates
        the estimator with ``(y[n], u[n])`` (eq. 19). Raises only for bad arguments
        (wrong shapes, non-finite set point, ``step`` before ``reset`` with a
        non-finite first measurement); non-finite or implausible channels of ``y`` are
        left out by the estimator; solver failures fall back to a safe command (class
        notes), with a warning the first time for each cause (or an
        :class:`LBMPCStrictError` with ``strict=True``). Runs with one BLAS thread
        (``limit_blas_threads``).
        """
        # One BLAS thread for the step, whatever the environment said at numpy's import:
        # a read per library (~0.7 µs each in the loop); a set and a restore only where it
        # is > 1.
        for get in self._blas_gets:
            if get() > 1:
                return self._step_one_thread(y, setpoint)
        return self._step(y, setpoint)

    def _step_one_thread(self, y: ArrayLike, setpoint: ArrayLike) -> FloatArray:
        """:meth:`_step` with every BLAS library at one thread, restored after it."""
        puts = self._blas_puts
        saved = [int(get()) for get in self._blas_gets]
        for put, k in zip(puts, saved, strict=True):
            if k > 1:
                put(1)
        try:
            return self._step(y, setpoint, 5)
        finally:
            for put, k in zip(puts, saved, strict=True):
                if k > 1:
                    put(k)

    def _step(self, y: ArrayLike, setpoint: ArrayLike, stacklevel: int = 4) -> FloatArray:
        """:meth:`step` without the BLAS thread limit (``stacklevel``: of the warnings, so
        that they point at the caller of :meth:`step`)."""
        t_start = time.perf_counter()
        yv = _fast_vector(y, "y", self.params.model.n_outputs, finite=False)
        sp = _fast_vector(setpoint, "setpoint", self.n_theta, finite=True)
        init_note = ""
        if not self._initialised:
            if not _all_finite(yv):
                raise RuntimeError("step() was called before reset() and its measurement is "
                                   "not finite: call reset(y0) with a finite measurement first")
            self.reset(yv)
            init_note = "step() before reset(): the estimate was initialised from this measurement"
        x_hat, beta, est_note = self._estimate()
        d = self._disturbance()
        lo_t, hi_t, delta = self._input_box(x_hat, d)
        sp_used = self._admissible(sp, delta)
        info = self._control(x_hat, beta, sp_used, t_start, d, lo_t, hi_t, delta)
        info.message = _join(info.message, _join(init_note, est_note))
        if sp_used is not sp:
            info.message = _join(info.message, (
                f"set point {np.round(sp, 4).tolist()} is not an admissible steady state; "
                f"tracking its projection {np.round(sp_used, 4).tolist()}"))
        t_est0 = time.perf_counter()
        info.estimate_status = "initialised" if init_note else "ok"
        try:
            self.estimator.update(yv, info.u)
            est: Any = self.estimator
            if getattr(est, "last_rejected", False):
                info.n_rejected_channels = int(getattr(est, "last_n_rejected", 1))
                info.estimate_status = "rejected"
                info.message = _join(info.message, str(getattr(est, "last_message", "")))
            if getattr(est, "last_reinitialised", False):
                info.estimate_status = "reinitialised"
        except Exception as exc:  # run time: a failing estimator must not stop the loop
            info.estimate_status = "failed"
            info.message = _join(info.message, (
                f"estimator update failed ({type(exc).__name__}: {exc}); estimate held"))
        t_end = time.perf_counter()
        # The info is created by this step and not shared: fill in the timings in place.
        info.t_estimate = t_end - t_est0
        info.t_total = t_end - t_start
        self._last = info
        if info.status is not StepStatus.OPTIMAL or sp_used is not sp:
            self._report(info, sp, sp_used, stacklevel)
        return info.u.copy()

    def _report(self, info: LBMPCStepInfo, sp: FloatArray, sp_used: FloatArray,
                stacklevel: int) -> None:
        """Warn (once per cause) or, with ``strict``, raise for a fallback or a projected
        set point. Off the hot path: called only when one of them happened."""
        if info.status is not StepStatus.OPTIMAL:
            cause = f"{info.status.value} (qp_status {info.qp_status})"
            text = (f"LBMPC step fell back: {cause}: {info.message or 'no message'}")
            if self.strict:
                raise LBMPCFallbackError(text, cause=cause, info=info)
            if cause not in self._warned:
                self._warned.add(cause)
                warnings.warn(f"{text} (warned once per cause and controller; ctrl.last has "
                              "every step's status)", LBMPCFallbackWarning, stacklevel=stacklevel)
        if sp_used is not sp:
            cause = "setpoint_projection"
            text = (f"set point {np.round(sp, 4).tolist()} is not an admissible steady state; "
                    f"tracking its projection {np.round(sp_used, 4).tolist()}")
            if self.strict:
                raise SetpointProjectionError(text, cause=cause, info=info)
            if cause not in self._warned:
                self._warned.add(cause)
                warnings.warn(f"{text} (warned once per controller)", SetpointProjectionWarning,
                              stacklevel=stacklevel)

    def _estimate(self) -> tuple[FloatArray, FloatArray, str]:
        """The estimator's x̂ and β as fresh float vectors, and a note if they were bad.

        A failing estimator must not stop the loop: an x̂ that cannot be read is NaN (a
        bad estimate: fallback, as one of the wrong shape or non-finite); a β that
        cannot be read, has the wrong shape or is not finite is replaced by the one last
        used (0 if none). The note says which, for the step's info.
        """
        note = ""
        try:
            x_hat = np.array(self.estimator.x_hat, dtype=np.float64)
        except Exception as exc:
            x_hat = np.full(self.n, np.nan)
            note = f"the estimator's x̂ could not be read ({type(exc).__name__}: {exc})"
        if self._oracle is None:
            return x_hat, np.zeros(0), note
        est: Any = self.estimator  # has beta (checked at construction)
        try:
            beta = np.array(est.beta, dtype=np.float64)
            bad = "" if beta.shape == (self._n_beta,) and _all_finite(beta) else (
                f"has shape {beta.shape} or is not finite")
        except Exception as exc:
            beta, bad = np.zeros(0), f"could not be read ({type(exc).__name__}: {exc})"
        if bad:
            used = self._beta_used
            beta = used.copy() if _all_finite(used) else np.zeros(self._n_beta)
            note = _join(note, f"the estimator's β {bad}; the last β used is kept")
        return x_hat, beta, note

    def _disturbance(self) -> FloatArray:
        """The estimator's input disturbance d̂ (m,), zeros without one or if unreadable."""
        if not self._has_disturbance:
            return np.zeros(self.m)
        try:
            d = self.estimator.input_disturbance  # type: ignore[attr-defined]
            if not (self._trusted_beta and type(d) is np.ndarray and d.dtype == np.float64):
                d = np.array(d, dtype=np.float64)  # a private copy (DualEKF's is fresh)
        except Exception:
            return np.zeros(self.m)
        if d.shape != (self.m,) or not _all_finite(d):
            return np.zeros(self.m)
        return d

    def _input_box(self, x_hat: FloatArray, d: FloatArray) -> tuple[FloatArray, FloatArray,
                                                                     FloatArray]:
        """This step's bounds of the applied command and the bound shift Δ of the QP rows.

        The applied command stays in U's box intersected with ``input_limits``; the plan
        is on effective inputs ``u + d̂``, whose box is that one shifted by d̂:
        ``Δ = (lower_t + d̂ − lower, upper_t + d̂ − upper)``.
        """
        if not self._moving_box:
            return self._u_lo, self._u_hi, self._delta
        llo, lhi = self._u_lo, self._u_hi
        if self._input_limits is not None and _all_finite(x_hat):
            try:
                a, b = self._input_limits(x_hat, d)
                # C float arrays (one kernel specialisation); only read, so not copied.
                a = np.ascontiguousarray(a, dtype=np.float64)
                b = np.ascontiguousarray(b, dtype=np.float64)
                if a.shape == (self.m,) and b.shape == (self.m,):
                    llo, lhi = a, b
            except Exception:  # a failing limit policy must not stop the loop: U's box
                pass
        m = self.m
        lo, hi, delta = np.empty(m), np.empty(m), np.empty(2 * m)
        _kern.input_box(self._u_lo, self._u_hi, llo, lhi, d, lo, hi, self._eff_lo,
                        self._eff_hi, delta)
        return lo, hi, delta

    def admissible_setpoint(self, setpoint: ArrayLike) -> FloatArray:
        """``setpoint`` if its steady state is admissible, else its Euclidean projection.

        Admissible: ``x_s(θ) ∈ X ⊖ D ⊖ D`` and ``u_s(θ) ∈ U`` (nominal model, eq. 6): at
        the steady state, x̄_1 is about one step of model error away from x_s and must
        satisfy x̄_1 ∈ X ⊖ D. A target
        outside (e.g. beyond the state bounds) would make the cost pull the vehicle at
        full authority toward a point the constraints of (15) cannot hold, ending in
        infeasible QPs at the boundary; the projection is the nearest target they can
        hold. Returns a new array. The projection is a small QP, cached for a repeated
        set point.
        """
        sp = as_vector(setpoint, "setpoint", self.n_theta, copy=True)
        return self._admissible(sp, self._delta).copy()

    def _admissible(self, sp: FloatArray, delta: FloatArray) -> FloatArray:
        """:meth:`admissible_setpoint` of a checked, fresh float vector at the input-box
        shift Δ: ``sp`` itself if admissible, else a fresh copy of the (cached,
        read-only) projection."""
        h = self._theta_h
        if self._theta_S is not None and delta.size:
            if _kern.rows_hold_shifted(self._theta_F, h, self._theta_S, delta, sp, 1e-9):
                return sp
            h = h + self._theta_S @ delta
        elif _kern.rows_hold(self._theta_F, h, sp, 1e-9):
            return sp
        cache = self._sp_cache
        if cache is not None and np.array_equal(cache[0], sp) and np.array_equal(cache[1], h):
            return cache[2].copy()
        try:
            res = solve_qp(np.eye(sp.shape[0]), -sp, self._theta_F, None, h, solver="daqp")
        except ValueError:  # DAQP refuses an infeasible problem at setup
            return sp
        if not res.success or res.x is None:  # no admissible steady state at all
            return sp
        proj = frozen_array(res.x)
        self._sp_cache = (sp.copy(), np.array(h, copy=True), proj)
        return proj.copy()

    def solve_at(
        self, x_hat: ArrayLike, setpoint: ArrayLike, beta: ArrayLike | None = None,
        disturbance: ArrayLike | None = None,
    ) -> LBMPCStepInfo:
        """Run the optimisation (and fallbacks) from a given ``x̂`` and β, estimator untouched.

        For analysis and tests. ``disturbance`` is an input disturbance d̂ (m,) to plan
        with (default: none). It does use and update the controller's plan memory
        (shifted fallback) and the solver's hot start, like :meth:`step`.
        """
        t_start = time.perf_counter()
        xv = as_vector(x_hat, "x_hat", self.n, copy=True)
        sp = as_vector(setpoint, "setpoint", self.n_theta, copy=True)
        b = self.beta if beta is None else as_vector(beta, "beta", self._n_beta, copy=True)
        d = (np.zeros(self.m) if disturbance is None
             else as_vector(disturbance, "disturbance", self.m, copy=True))
        if np.any(d) and self._qp.n_shift != 2 * self.m:
            raise ValueError("a disturbance needs U to be a box")
        moving, self._moving_box = self._moving_box, self._moving_box or bool(np.any(d))
        try:
            lo_t, hi_t, delta = self._input_box(xv, d)
        finally:
            self._moving_box = moving
        info = self._control(xv, b, sp, t_start, d, lo_t, hi_t, delta)
        info.t_total = time.perf_counter() - t_start
        return info

    @property
    def last_qp_result(self) -> QPResult | None:
        """The solver's result of the last QP solved (multipliers for KKT checks), if any."""
        return self._last_result

    def _control(
        self, x_hat: FloatArray, beta: FloatArray, sp: FloatArray, t_start: float,
        d: FloatArray, lo_t: FloatArray, hi_t: FloatArray, delta: FloatArray,
    ) -> LBMPCStepInfo:
        """The QP, or a fallback, from ``x̂``; never raises."""
        path = self._path
        status = StepStatus.OPTIMAL
        qp_status, message, iterations = "not_solved", "", 0
        mu: FloatArray | None = None
        t_build = t_solve = 0.0
        x_s: FloatArray | None = None
        u_s: FloatArray | None = None
        self._last_result = None
        fixed_ok = True
        solved = False
        moving = bool(delta.size) and self._moving_box
        dl = delta if moving else None
        if x_hat.shape != (self.n,):  # kernels index by n: a bad estimate, as NaN
            x_hat = np.full(self.n, np.nan)
        try:
            if not _all_finite(x_hat):
                raise FloatingPointError("the state estimate is not finite")
            self._use_beta(beta)
            F, H, z = self._FHz
            x_s, u_s = self._target(F, H, z, sp, self._oracle_zero, self._ABk_l)
            # One update call per step: each call makes DAQP refresh its internal (LDP)
            # form. The data were checked when the QP was built (shapes fixed, x̂
            # finite), so the path uses the solvers' unchecked hot paths.
            fixed_ok = path.update(x_hat, x_s, u_s, sp, dl, self._model_dirty,
                                   self.feasibility_tol)
            self._model_dirty = False
            t_built = time.perf_counter()
            t_build = t_built - t_start
            res = path.solve()
            solved = True
            t_solve = time.perf_counter() - t_built
            self._last_result = res
            qp_status = res.status.value
            iterations = res.iterations
            if res.success and res.x is not None:
                # Fixed rows: checked above; only the QP rows can be violated here.
                viol = path.violation(res.x)
                if viol > self.feasibility_tol:
                    message = f"solver point violates (15) by {viol:.3g}"
                elif not fixed_ok:
                    message = ("x̂ violates rows of (15) that no input can change (outside "
                               "X): QP infeasible")
                    qp_status = "infeasible"
                else:
                    mu = np.array(res.x)
            else:
                message = f"QP {qp_status}"
                if not fixed_ok:
                    message += "; x̂ violates rows of (15) that no input can change (outside X)"
        except Exception as exc:  # step() must never raise at run time
            qp_status = "error" if qp_status == "not_solved" else qp_status
            message = f"{type(exc).__name__}: {exc}"
            mu = None
            solved = False
        F, H, z = self._FHz
        if mu is None:
            mu = self._shifted_plan(x_hat, dl)
            status = StepStatus.FALLBACK_SHIFTED
            if mu is None and self.recovery and solved and x_s is not None:
                assert u_s is not None
                mu, note = self._recover(x_hat, dl, fixed_ok, x_s, u_s, sp)
                message = _join(message, note)
                status = StepStatus.FALLBACK_RECOVERY
        if mu is not None:
            objective, c, theta, u_plan, x_bar, x_tilde, u = self._plan(mu, x_hat, x_s, u_s, sp,
                                                                        d, lo_t, hi_t)
            self._prev_mu = mu
            self._theta_last = theta.copy()
        else:
            objective = float("nan")
            status = StepStatus.FALLBACK_FEEDBACK
            theta = sp.copy() if self._theta_last is None else self._theta_last.copy()
            # The feedback law is on u + d̂ too: send u, kept inside this step's box.
            u = np.minimum(np.maximum(self._feedback(x_hat, theta, d, lo_t, hi_t, delta) - d,
                                      lo_t), hi_t)
            nan_u = np.full((self.N, self.m), np.nan)
            nan_x = np.full((self.N + 1, self.n), np.nan)
            c, u_plan, x_bar, x_tilde = nan_u, nan_u.copy(), nan_x, nan_x.copy()
            self._prev_mu = None
        return LBMPCStepInfo(
            status=status,
            qp_status=qp_status,
            message=message,
            estimate_status="ok",
            n_rejected_channels=0,
            x_hat=x_hat,
            beta=beta,
            disturbance=d,
            u_lower=lo_t,
            u_upper=hi_t,
            F=F,
            H=H,
            z=z,
            setpoint=sp,
            x_s=np.full(self.n, np.nan) if x_s is None else np.asarray(x_s),
            u_s=np.full(self.m, np.nan) if u_s is None else np.asarray(u_s),
            u=u,
            c=c,
            theta=theta,
            u_plan=u_plan,
            x_bar=x_bar,
            x_tilde=x_tilde,
            objective=objective,
            iterations=iterations,
            t_estimate=0.0,
            t_build=t_build,
            t_solve=t_solve,
            t_total=0.0,
        )

    def _recover(self, x_hat: FloatArray, delta: FloatArray | None, fixed_ok: bool,
                 x_s: FloatArray, u_s: FloatArray,
                 sp: FloatArray) -> tuple[FloatArray | None, str]:
        """The recovery QP (state rows soft, input rows hard) for what is infeasible.

        Per-group path: the groups whose QP failed are solved soft, the others keep
        their optimal solution; with violated fixed rows (x̂ outside X) and every QP
        feasible, the QP's plan is kept (it is the best any input can do). Full path:
        the whole QP soft. Returns μ (or None) and a note for the info.
        """
        try:
            return self._path.recover(x_hat, delta, fixed_ok, x_s, u_s, sp)
        except Exception as exc:  # the recovery must never raise either
            return None, f"recovery QP failed ({type(exc).__name__}: {exc})"

    def _plan(
        self, mu: FloatArray, x_hat: FloatArray, x_s: FloatArray | None,
        u_s: FloatArray | None, sp: FloatArray, d: FloatArray, lo_t: FloatArray,
        hi_t: FloatArray,
    ) -> tuple[float, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """``(objective, c, θ, ǔ, x̄, x̃, u)`` of μ from x̂ (fresh arrays; NaN objective
        without a target). ``u`` is the command to send, ``ǔ_0 − d̂`` in this step's box
        (that also absorbs the solver's round-off)."""
        N, m, n = self.N, self.m, self.n
        c, theta = np.empty((N, m)), np.empty(self.n_theta)
        u_plan, u = np.empty((N, m)), np.empty(m)
        x_bar, x_tilde = np.empty((N + 1, n)), np.empty((N + 1, n))
        nan_n = self._nan_target
        A, B, k, K = self._plan_args
        Q, R, P, eps = self._cost_args
        objective = float(_kern.plan_and_objective(
            mu, x_hat, A, B, k, K, self._ABk_l,
            nan_n[0] if x_s is None else x_s, nan_n[1] if u_s is None else u_s, sp,
            Q, R, P, eps, lo_t, hi_t, d, c, theta, x_bar, u_plan, x_tilde, u))
        return objective, c, theta, u_plan, x_bar, x_tilde, u

    def _use_beta(self, beta: FloatArray) -> None:
        """Bring the learned model (QP, target) to β; only when β moved."""
        if self._trusted_beta:
            # β from the dual EKF (checked and clipped there) or from solve_at (checked):
            # the oracle's coordinate arrays in one kernel. F, H, z are views of a
            # fresh block that nothing else references; read-only, they are as safe as
            # copies (the infos share them).
            assert self._oracle_args is not None  # set with _trusted_beta
            block = np.empty_like(self._ABk0)
            param, row, col, scale = self._oracle_args
            moved = _kern.learned_block(beta, self._beta_used, self._ABk0, param, row, col,
                                        scale, block, self._ABk_l)
            if not moved:
                return
            block.setflags(write=False)
            n, m = self.n, self.m
            self._FHz = (block[:, :n], block[:, n : n + m], block[:, n + m])
            self._oracle_zero = moved == 1
            self._refresh_learned()
            return
        if np.array_equal(beta, self._beta_used):
            return
        if self._oracle is None:
            F, H, z = self._zeros
        else:
            F, H, z = (frozen_array(a) for a in self._oracle.matrices(beta))
        self._oracle_zero = not (F.any() or H.any() or z.any())
        self._FHz = (F, H, z)
        self._write_model(F, H, z)
        self._refresh_learned()
        self._beta_used = beta.copy()

    def _shifted_plan(self, x_hat: FloatArray, delta: FloatArray | None) -> FloatArray | None:
        """The previous plan one step on, if it satisfies (15) from ``x̂``, else None.

        ``(c_1, …, c_{N−1}, c_tail, θ_prev)`` with ``c_tail = u_s(θ) − K x_s(θ)`` at
        θ = θ_prev, so the appended input is ``u_s + K(x̄_N − x_s)``: "c = 0" in
        deviation coordinates. (A literal c = 0 would append ``ǔ = K x̄``, which for the
        affine quadrotor model asks for negative thrust.)
        """
        prev = self._prev_mu
        if prev is None or not np.all(np.isfinite(x_hat)):
            return None
        m, N = self.m, self.N
        st = self.params.steady
        theta = prev[N * m :]
        mu = np.empty_like(prev)
        mu[: (N - 1) * m] = prev[m : N * m]
        mu[(N - 1) * m : N * m] = (st.Psi @ theta + st.u0) - self.params.K @ (
            st.Lambda @ theta + st.x0)
        mu[N * m :] = theta
        try:
            if self._qp.violation(mu, x_hat, delta) <= self.feasibility_tol:
                return mu
        except Exception:
            return None
        return None

    def _feedback(self, x_hat: FloatArray, theta: FloatArray, d: FloatArray,
                  lo_t: FloatArray, hi_t: FloatArray, delta: FloatArray) -> FloatArray:
        """``u_s(θ) + K̄(x̂ − x_s(θ))`` in effective inputs, clipped (the law of eq. 7);
        hover if x̂ is bad.

        θ (the last feasible one) is first made admissible (:meth:`admissible_setpoint`):
        ω lets x_s(θ) reach the edge of X, where x̄_1 ∈ X ⊖ D cannot hold, and steering
        there would keep the QP infeasible. The result is an effective input (u + d̂),
        clipped to this step's box shifted by d̂.
        """
        st = self.params.steady
        theta = self._admissible(np.array(theta, dtype=np.float64), delta)
        u_s = st.Psi @ theta + st.u0
        if np.all(np.isfinite(x_hat)):
            u = u_s + self.params.K_bar @ (x_hat - (st.Lambda @ theta + st.x0))
        else:
            u = u_s
        return np.asarray(np.clip(u, lo_t + d, hi_t + d))


def split_qp(qp: CondensedLBMPC, params: LBMPCParameters, oracle: Oracle | None) -> Any:
    """A :class:`lbmpc.mpc.decoupled.DecoupledQP` of ``qp``: its independent groups, or one group
    if it does not separate and has at most :data:`ONE_GROUP_MAX_VARIABLES` variables;
    None if the compiled path does not apply (maps not block Toeplitz, no QP rows, a
    group without rows, a larger QP that does not separate).

    :func:`make_qp_path` calls it (by this module's name: replace it, e.g. with a function
    returning None, to build controllers on the full QP).

    Examples
    --------
    >>> import numpy as np
    >>> from lbmpc.model import LinearAffineModel, steady_state_parametrization
    >>> from lbmpc.learning.observer import LuenbergerObserver, observer_gain
    >>> model = LinearAffineModel([[1.0, 0.05], [0.0, 1.0]], [[0.00125], [0.05]],
    ...                           [[1.0, 0.0]], dt=0.05)
    >>> params = lbmpc_parameters(
    ...     model, steady_state_parametrization(model, [0]), Q=np.eye(2), R=np.eye(1),
    ...     X=([-2, -1], [2, 1]), U=([-1], [1]), D=([-1e-3, -1e-2], [1e-3, 1e-2]), horizon=10)
    >>> obs = LuenbergerObserver(model, observer_gain(model.A, model.C, [0.5, 0.6]))
    >>> ctrl = LBMPCController(params, obs)
    >>> split_qp(ctrl.qp, ctrl.params, None).G  # does not separate, small: one group
    1
    """
    from lbmpc.mpc.decoupled import DecoupledQP, find_groups

    md = params.model
    if not qp.structured or qp.U.shape[0] == 0:
        return None
    groups = find_groups(md.A, md.B, params.K, params.Q, params.R, params.P, qp.U,
                         params.horizon, params.steady.n_theta, oracle)
    if groups is None:
        # Not separable: the whole system as one group, the compiled path, if the QP is
        # small. Measured (median step, µs, one group vs the full QP through numpy and
        # DAQPSolver's least-distance form) for (n, m, N) → variables: (2,1,20) → 21:
        # 150 vs 280; (4,1,15) → 16: 155 vs 290; (20,2,15) → 32: 646 vs 784; (10,3,15)
        # → 48: 405 vs 500; but (6,2,40) → 82: 929 vs 791; (20,5,15) → 80: 1473 vs
        # 1308; (10,3,30) → 93: 1386 vs 1072 (DAQP factoring a large Hessian itself).
        n, m, nt = md.n_states, md.n_inputs, params.steady.n_theta
        if qp.n_var > ONE_GROUP_MAX_VARIABLES:
            return None
        groups = [(np.arange(n), np.arange(m), np.arange(nt))]
    try:
        if any(r.size == 0 for r in DecoupledQP.row_groups(qp, groups)):
            return None  # a group without constraint rows: nothing to gain, keep it whole
        return DecoupledQP(qp, md.A, md.B, md.k, params.K, params.Q, params.R, params.P,
                           groups)
    except ValueError:
        return None

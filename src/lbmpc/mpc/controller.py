"""The modified LBMPC of paper IV-C, eq. (12)–(16), condensed as in section VI.

At every control period the controller solves::

    min_{c, θ}  ‖x̃_N − x_s‖²_P + Σ_{j<N} ‖x̃_j − x_s‖²_Q + ‖ǔ_j − u_s‖²_R  (+ ε‖θ − θ_sp‖²)
    s.t.        x̃_0 = x̄_0 = x̂                                                   (13)
                x̃_{i} = (A+F) x̃_{i−1} + (B+H) ǔ_{i−1} + k + z                   (14)
                x̄_{i} = A x̄_{i−1} + B ǔ_{i−1} + k,   ǔ_{i−1} = K x̄_{i−1} + c_{i−1}
                x̄_i ∈ X,  ǔ_{i−1} ∈ U (i = 1…N),  x̄_1 ∈ X ⊖ D,  (x̄_1, θ) ∈ ω    (15)

(cost on the learned prediction, constraints on the nominal one, the same ǔ in both),
condensed to μ = (c, θ) by :mod:`lbmpc.mpc.condensing`, and applies ``u = ǔ_0``.

Where things are (the rooms of :mod:`lbmpc.mpc`)
------------------------------------------------
:mod:`lbmpc.mpc.problem`
    The problem (12)–(15): :class:`~lbmpc.mpc.problem.LBMPCParameters`,
    :func:`~lbmpc.mpc.problem.lbmpc_parameters`, the terminal sets, the constraint rows.
:mod:`lbmpc.mpc.condensing`
    The condensed QP (26)–(30) on μ = (c, θ).
:mod:`lbmpc.mpc.target`
    The steady-state target of the cost.
:mod:`lbmpc.mpc.qp_paths`
    How the QP is refreshed and solved (compiled per group or full), and the recovery QP.
This module
    The controller: the step, the estimator ordering, the fallbacks and their order, the
    step's info, the warnings and strict errors.

Design choices (where the paper leaves room)
--------------------------------------------
Steady-state target (the bars on ``x̄_s, ū_s`` in (12)).
    The cost tracks an equilibrium of the *learned* model (``target="learned"``, the
    default; ``"paper"`` and ``"nominal"`` are the alternatives): see
    :mod:`lbmpc.mpc.target`.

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
    which (``status``) and why (``qp_status``, ``message``). The recovery QP between
    (1) and (2) (``recovery=True``) is the QP path's (:mod:`lbmpc.mpc.qp_paths`). Non-finite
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
import copy
import ctypes
import enum
import functools
import time
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from lbmpc._compilation import logged
from lbmpc._validation import FloatArray, all_finite, as_vector, check_positive, frozen_array
from lbmpc.learning.observer import Estimator, check_estimator
from lbmpc.mpc import _kernels as _kern
from lbmpc.mpc import _step_kernel as _sk
from lbmpc.mpc.condensing import CondensedLBMPC, nominal_prediction
from lbmpc.mpc.limits import ThrustTiltLimit
from lbmpc.mpc.lqr import initial_estimate
from lbmpc.mpc.problem import QP_FORMS, LBMPCParameters, Oracle, build_constraints, input_box_shift
from lbmpc.mpc.qp_paths import QPPath, RiccatiQPPath, make_qp_path
from lbmpc.mpc.target import SteadyStateTarget
from lbmpc.solvers import DEFAULT_SOLVER, QPResult, available_solvers, solve_qp

__all__ = [
    "Estimator",
    "InputLimits",
    "LBMPCController",
    "LBMPCFallbackError",
    "LBMPCFallbackWarning",
    "LBMPCStepInfo",
    "LBMPCStrictError",
    "LBMPCWarning",
    "QPPathError",
    "SetpointProjectionError",
    "SetpointProjectionWarning",
    "StepStatus",
    "blas_thread_switches",
]

# The estimator protocol (x_hat, reset, update; β optional) is lbmpc.learning.observer.Estimator,
# re-exported here.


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
    >>> from lbmpc.mpc.problem import lbmpc_parameters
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
    >>> from lbmpc.mpc.problem import lbmpc_parameters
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


class QPPathError(RuntimeError):
    """The controller's QP path fails at a steady state while the controller is built:
    it would fail at every step (e.g. a backend or kernel that raises). Raised by the
    constructor, never by :meth:`LBMPCController.step`.

    Examples
    --------
    >>> issubclass(QPPathError, RuntimeError)
    True
    >>> from lbmpc.quadrotor import make_controller
    >>> try:
    ...     ctrl = make_controller("lbmpc")
    ... except QPPathError as exc:  # a broken install: say so, do not fly
    ...     print(f"cannot run: {exc}")
    ... else:
    ...     print("built")
    built
    """


class LBMPCFallbackError(LBMPCStrictError):
    """``strict=True``: a step fell back (see :class:`LBMPCFallbackWarning`).

    Examples
    --------
    >>> issubclass(LBMPCFallbackError, LBMPCStrictError)  # catch both with the base class
    True
    """


class SetpointProjectionError(LBMPCStrictError):
    """``strict=True``: a set point was projected (see :class:`SetpointProjectionWarning`).

    Examples
    --------
    >>> issubclass(SetpointProjectionError, LBMPCStrictError)
    True
    """


def _lib_threads(lib: Any) -> int:
    """Thread count of a threadpoolctl library controller (1 when it does not say)."""
    return int(lib.get_num_threads() or 1)


@functools.lru_cache(maxsize=1)
def blas_thread_switches() -> tuple[tuple[Callable[[], Any], Callable[[int], Any]], ...]:
    """``(get_num_threads, set_num_threads)`` of every BLAS library threadpoolctl finds,
    looked up once per process (~20 ms, then cached): OpenBLAS (pthreads) through its own
    C functions (~0.1 µs a call warm, ~0.7 µs in a control loop), any other through
    threadpoolctl's controller. Empty when threadpoolctl is missing or fails.

    Examples
    --------
    >>> all(get() >= 1 for get, _set in blas_thread_switches())
    True
    """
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
    return tuple(switches)


def _fast_vector(value: ArrayLike, name: str, length: int, *, finite: bool) -> FloatArray:
    """A fresh float64 vector of ``length``; :func:`as_vector`'s checks and messages.

    The common case (a well-formed array) costs one copy and one dot product; anything
    else goes through :func:`as_vector`, which raises with the usual wording.
    """
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        arr = None
    if arr is None or arr.shape != (length,) or (finite and not all_finite(arr)):
        return as_vector(value, name, length, finite=finite, copy=True)
    return arr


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


class _Planned:
    """A field of :class:`LBMPCStepInfo` made when first read: a part of the plan (c, ǔ,
    x̄, x̃, the objective), computed from the step's μ (``filler`` ``"_fill_plan"``: most
    control loops read only the command and the statuses, and the rollouts of the plan
    are ~7 % of a step), or one of the compiled step's arrays, cut from its snapshot
    (``"_fill_snapshot"``: x̂, d̂, the box, the target, θ, F, H, z)."""

    def __init__(self, filler: str = "_fill_plan") -> None:
        self._filler = filler

    def __set_name__(self, owner: type, name: str) -> None:
        self._slot = f"_{name}"

    def __get__(self, info: Any, owner: type | None = None) -> Any:
        if info is None:  # the dataclass asks the class for a default: there is none
            raise AttributeError(self._slot[1:])
        value = info.__dict__[self._slot]
        if value is _PENDING:
            getattr(info, self._filler)()
            value = info.__dict__[self._slot]
        return value

    def __set__(self, info: Any, value: Any) -> None:
        info.__dict__[self._slot] = value


_F64 = np.dtype(np.float64)

#: The value of a :class:`_Planned` field until it is read.
_PENDING: Any = object()
#: The controller's last QP result until it is read (the compiled step's is made then).
_RESULT_PENDING: Any = object()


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

        ``c``, ``u_plan``, ``x_bar``, ``x_tilde`` and ``objective`` are computed from μ
        and a snapshot of this step's data when one of them is first read (the step
        itself computes only ``u`` and θ: most loops never read the plan, and its
        rollouts were ~7 % of a step); after a compiled step, ``x_hat``,
        ``disturbance``, ``u_lower``, ``u_upper``, ``x_s``, ``u_s``, ``theta``, ``F``,
        ``H`` and ``z`` are cut from that snapshot when first read, too. The values
        are the step's, bit for bit, when read many steps later, after a copy, through
        pickle, or after the info's other arrays were edited; a plan field assigned
        before is kept.
    iterations : int
        Solver iterations.
    t_estimate, t_build, t_solve, t_total : float
        Seconds: estimator update, QP data update, solver call, whole step. Where the
        step is one compiled call (:meth:`LBMPCController.step`), ``t_solve`` is that
        call (the estimate, the QP data, the solve and the estimator's update),
        ``t_build`` is 0 and ``t_estimate`` is what follows the compiled update (0 in
        the usual step; the estimator's diagnostics, or its Python update after a
        failed solve).

    Examples
    --------
    >>> import numpy as np
    >>> from lbmpc.mpc.problem import lbmpc_parameters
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

    def _fill_plan(self) -> None:
        """The plan fields still pending, from what the step stored in ``_plan_of``: μ and
        its inputs (x̂, x_s, u_s, θ_sp, d̂ and this step's box, one snapshot taken at the
        step, so that editing or replacing the info's arrays does not change the plan),
        the learned block [F | H | z] and the model's constant arrays. A field assigned
        before is kept."""
        plan_of = self.__dict__.get("_plan_of")
        if plan_of is None:  # filled meanwhile (another thread reading the same info)
            return
        snap, fhz, (A, B, k, K, ABk0, Q, R, P, eps), (N, n, m, nt) = plan_of
        cut = np.cumsum((N * m + nt, n, n, m, nt, m, m))
        mu, x_hat, x_s, u_s, sp, d, lo, hi = np.split(snap, cut)
        if isinstance(fhz, tuple):  # (F, H, z)
            F, H, z = fhz
            ABk = np.concatenate([F, H, z[:, None]], axis=1)
        else:  # the block [F | H | z] itself (the compiled step)
            ABk = np.array(fhz)
        np.add(ABk0, ABk, out=ABk)  # as the controller's learned model, bit for bit
        c, theta, u = np.empty((N, m)), np.empty(nt), np.empty(m)
        u_plan, x_bar, x_tilde = np.empty((N, m)), np.empty((N + 1, n)), np.empty((N + 1, n))
        # The pieces are contiguous, writable views: the kernel's one specialisation.
        objective = float(_kern.plan_and_objective(
            mu, x_hat, A, B, k, K, ABk, x_s, u_s, sp, Q, R, P, eps, lo, hi, d, c, theta,
            x_bar, u_plan, x_tilde, u))
        values = {"_c": c, "_u_plan": u_plan, "_x_bar": x_bar, "_x_tilde": x_tilde,
                  "_objective": objective}
        for slot, value in values.items():
            if self.__dict__.get(slot) is _PENDING:
                self.__dict__[slot] = value
        # Last, and tolerant of a second thread that computed the same plan: whoever
        # finds "_plan_of" gone finds every slot filled.
        self.__dict__.pop("_plan_of", None)

    def _fill_snapshot(self) -> None:
        """The fields the compiled step left in its snapshot (``_snap_of``: the snapshot of
        the plan's data, and the learned block or (F, H, z)): x̂, x_s, u_s, d̂, the box, θ
        as fresh arrays, F, H, z as read-only views of the block. A field assigned before
        is kept."""
        snap_of = self.__dict__.get("_snap_of")
        if snap_of is None:  # filled meanwhile (another thread)
            return
        snap, fhz, (N, n, m, nt) = snap_of
        nv = N * m + nt
        F, H, z = fhz if isinstance(fhz, tuple) else (fhz[:, :n], fhz[:, n : n + m],
                                                       fhz[:, n + m])
        o = np.cumsum((nv, n, n, m, nt, m, m, m))
        values = {"_theta": snap[N * m : nv].copy(), "_x_hat": snap[o[0] : o[1]].copy(),
                  "_x_s": snap[o[1] : o[2]].copy(), "_u_s": snap[o[2] : o[3]].copy(),
                  "_disturbance": snap[o[4] : o[5]].copy(),
                  "_u_lower": snap[o[5] : o[6]].copy(), "_u_upper": snap[o[6] : o[7]].copy(),
                  "_F": F, "_H": H, "_z": z}
        for slot, value in values.items():
            if self.__dict__.get(slot) is _PENDING:
                self.__dict__[slot] = value
        self.__dict__.pop("_snap_of", None)

    @classmethod
    def _of_step(cls, fields: dict[str, Any]) -> LBMPCStepInfo:
        """The info of a step from its fields by name, the plan's under their slots
        (``_c``, ``_u_plan``, ``_x_bar``, ``_x_tilde``, ``_objective``): what the
        constructor stores, without its 28 keyword arguments and 5 descriptor calls
        (1.4 → 0.3 µs a step). ``fields`` becomes the instance's ``__dict__``."""
        info = object.__new__(cls)
        info.__dict__ = fields
        return info

    def __getstate__(self) -> dict[str, Any]:
        """The state to pickle or copy deeply, the plan computed and the snapshot's fields
        cut (the pending marker is this process's object)."""
        if "_snap_of" in self.__dict__:
            self._fill_snapshot()
        if "_plan_of" in self.__dict__:
            self._fill_plan()
        return dict(self.__dict__)


# The plan's fields are dataclass fields as any other (constructor, fields(), repr); their
# class attributes, set after the dataclass is made, compute them on first read.
for _name, _filler in (("c", "_fill_plan"), ("u_plan", "_fill_plan"), ("x_bar", "_fill_plan"),
                      ("x_tilde", "_fill_plan"), ("objective", "_fill_plan"),
                      ("x_hat", "_fill_snapshot"), ("disturbance", "_fill_snapshot"),
                      ("u_lower", "_fill_snapshot"), ("u_upper", "_fill_snapshot"),
                      ("F", "_fill_snapshot"), ("H", "_fill_snapshot"), ("z", "_fill_snapshot"),
                      ("x_s", "_fill_snapshot"), ("u_s", "_fill_snapshot"),
                      ("theta", "_fill_snapshot")):
    _planned = _Planned(_filler)
    _planned.__set_name__(LBMPCStepInfo, _name)
    setattr(LBMPCStepInfo, _name, _planned)
del _name, _filler, _planned

#: The fields of a compiled step's info that do not change from step to step (the info of
#: the usual step: optimal, nothing to report); the others are filled in per step.
_USUAL_STEP_FIELDS: dict[str, Any] = {
    "status": StepStatus.OPTIMAL, "qp_status": "optimal", "message": "",
    "estimate_status": "ok", "n_rejected_channels": 0, "_x_hat": _PENDING, "beta": None,
    "_disturbance": _PENDING, "_u_lower": _PENDING, "_u_upper": _PENDING, "_F": _PENDING,
    "_H": _PENDING, "_z": _PENDING, "setpoint": None, "_x_s": _PENDING, "_u_s": _PENDING,
    "u": None, "_c": _PENDING, "_theta": _PENDING, "_u_plan": _PENDING, "_x_bar": _PENDING,
    "_x_tilde": _PENDING, "_objective": _PENDING, "iterations": 0, "t_estimate": 0.0,
    "t_build": 0.0, "t_solve": 0.0, "t_total": 0.0,
}


def _join(a: str, b: str) -> str:
    return f"{a}; {b}" if a and b else (a or b)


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
        Steady-state target of the cost (:mod:`lbmpc.mpc.target`).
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
    qp_path : {"auto", "riccati", "per_group", "full"}, default "auto"
        How the QP is solved (:func:`lbmpc.mpc.qp_paths.make_qp_path`): ``"auto"`` takes
        the Riccati path (:mod:`lbmpc.mpc.riccati`, O(N) per step) with the default
        backend, else the compiled per-group DAQP path, else the full QP through
        ``solver``; the others force one path (a ValueError says why one does not
        apply). :attr:`qp_path` says which was taken.

    Notes
    -----
    With DAQP in the QP form (the default backend), when the model, weights, gains,
    oracle pattern and every QP row are block diagonal over groups of states/inputs/θ
    (the quadrotor's three axes), the QP is solved as independent per-group QPs
    (:mod:`lbmpc.mpc.decoupled`, ``decoupled`` is then True), by default on the Riccati
    path (:mod:`lbmpc.mpc.riccati`, O(N) per step; ``qp_path``): the same solution up to
    round-off, with μ, the row multipliers and the objective reported as for the full QP
    (``iterations`` summed over the groups). A QP that does not separate is one group
    (``decoupled`` False): on the Riccati path at any size, on the per-group DAQP path up
    to :data:`~lbmpc.mpc.qp_paths.ONE_GROUP_MAX_VARIABLES` variables (:attr:`qp_path`
    says which path). The paths give the same solution up to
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
    >>> from lbmpc.mpc.problem import lbmpc_parameters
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
        qp_path: str = "auto",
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
        est_beta = getattr(estimator, "beta", None) if learned is None else None
        if (est_beta is not None and np.size(est_beta) > 0
                and bool(getattr(estimator, "learning", True))):
            # An estimator that learns β with no oracle to plan with it: the learning would
            # be thrown away without a word (the cost would use the nominal model).
            raise ValueError(
                f"estimator learns {np.size(est_beta)} oracle parameters but oracle is "
                f"{'None' if oracle is None else 'empty'}: pass the estimator's oracle "
                "(LBMPCController(params, estimator, oracle)), or an estimator without "
                "learning (learning=False) for linear MPC")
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
        # Exactly the library's DualEKF (not a subclass): its x̂, β and d̂ are read
        # without the checks and copies an unknown estimator needs (~4 µs a step).
        self._own_ekf = self._trusted_beta and type(estimator) is DualEKF
        self._target = SteadyStateTarget(md, params.steady, target)
        nominal = nominal_prediction(md.A, md.B, md.k, params.K, N)
        constraints = build_constraints(params)
        self._qp = CondensedLBMPC(
            nominal, params.Q, params.R, params.P, nt, params.theta_weight, constraints,
        )
        # A moving input box (disturbance estimate, state-dependent limits) needs rows
        # that know how to move: U must be a box.
        self._has_disturbance = hasattr(estimator, "input_disturbance") and (
            getattr(estimator, "disturbance_model", True) is not None)
        if isinstance(input_limits, ThrustTiltLimit) and input_limits.n_inputs_needed() > m:
            raise ValueError(f"input_limits: a ThrustTiltLimit for inputs up to index "
                             f"{input_limits.n_inputs_needed() - 1}, the model has {m} inputs")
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
        self._fhz: tuple[FloatArray, FloatArray, FloatArray] | None = self._zeros
        self._fhz_block: FloatArray = np.zeros((n, n + m + 1))
        self._fhz_block.setflags(write=False)
        self._oracle_zero = True
        # β of the current learned model (NaN: none yet, the next β always "moves").
        self._beta_used = np.full(self._n_beta, np.nan)
        self._ABk0 = np.hstack([md.A, md.B, md.k[:, None]])
        self._ABk_l = self._ABk0.copy()  # learned [A+F | B+H | k+z] of the current β
        # Constant kernel arguments as private C-ordered copies (see _kernels.owned).
        own = _kern.owned
        # The box of the planned (effective) input, written by _input_box when it moves.
        self._eff_lo, self._eff_hi = own(self._u_lo), own(self._u_hi)
        # What an info needs to compute its plan when it is read (shared by the infos and
        # never written; writable, as a read-only array is another kernel specialisation).
        self._plan_consts = (own(md.A), own(md.B), own(md.k), own(params.K), own(self._ABk0),
                             own(params.Q), own(params.R), own(params.P),
                             float(params.theta_weight))
        self._K = self._plan_consts[3]
        self._plan_dims = (N, n, m, nt)
        # The plan's snapshot (μ, x̂, x_s, u_s, θ_sp, d̂, u_lo, u_hi): see _fill_plan.
        self._snap_size = (N * m + nt) + 2 * n + 4 * m + nt
        self._nan_n, self._nan_m = np.full(n, np.nan), np.full(m, np.nan)
        self._oracle_args: tuple[np.ndarray, ...] | None = None
        if self._trusted_beta:
            o: Any = learned  # an AffineOracle (checked by _trusted_beta)
            co = o.coordinates
            self._oracle_args = (own(co.param, np.int64), own(co.row, np.int64),
                                 own(co.col, np.int64), own(co.scale))
        self._write_model(*self._zeros)
        # The QP path (compiled per-group QPs or the full QP), chosen once.
        self._path: QPPath = make_qp_path(
            self._qp, params, learned, self._ABk_l, solver=solver, qp_form=qp_form,
            settings=settings, soft_weights=self._soft_weights, path=qp_path)
        self._solver: Any = self._path.solver  # also read by benchmarks/bench_step.py
        self._model_dirty = False
        # The step as one compiled call where the configuration allows (_step_compiled).
        self._y_shape, self._sp_shape = (md.n_outputs,), (nt,)
        self._n_var, self._theta_at = self._qp.n_var, N * m
        self._iout = np.zeros(_sk.IOUT_LENGTH, dtype=np.int64)
        self._fout = np.zeros(3)
        self._compiled_arrays: tuple[np.ndarray, ...] = ()
        self._compiled = self._compiled_step_arguments()
        self._prev_mu: FloatArray | None = None
        self._last_result: QPResult | None = None
        self._theta_last: FloatArray | None = None
        self._last: LBMPCStepInfo | None = None
        self._initialised = False
        with logged():  # the first run after an install: numba compiles, and says so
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
        info = self.solve_at(x_s, theta, np.zeros(self._n_beta))  # the estimator is not touched
        if info.qp_status == "error":
            # An exception at a steady state (e.g. a kernel that does not compile) would be
            # one at every step: the controller falls back forever. Refuse it now.
            raise QPPathError(f"the QP path {self._path.name!r} fails at a steady state, so "
                              f"it would fail at every step: {info.message}")
        if info.status is not StepStatus.OPTIMAL:
            # Not solved at a steady state (e.g. an iteration limit in solver_settings): the
            # steps will fall back often. Said once, here; each step's info says it too.
            warnings.warn(f"the QP path {self._path.name!r} did not solve the QP at a steady "
                          f"state (qp_status {info.qp_status}: {info.message or 'no message'}); "
                          "expect fallbacks", LBMPCWarning, stacklevel=3)
        self._target.warm_up(self._ABk_l, theta)
        # The plan kernels, which the optimisation above may not have reached (a fallback).
        mu, d = np.zeros(self._qp.n_var), np.zeros(m)
        _kern.command_and_snapshot(mu, x_s, x_s, d, theta, d, self._u_lo, self._u_hi, self._K,
                                   np.empty(m), np.empty(self._snap_size))
        N, n = self.N, self.n
        A, B, k, K, _, Q, R, P, eps = self._plan_consts
        _kern.plan_and_objective(
            mu, x_s, A, B, k, K, self._ABk_l, x_s, st.Psi @ theta + st.u0, theta, Q, R, P, eps,
            self._u_lo, self._u_hi, d, np.empty((N, m)), np.empty(self.n_theta),
            np.empty((N + 1, n)), np.empty((N, m)), np.empty((N + 1, n)), np.empty(m))
        if self._compiled is not None:
            # A set point that is not admissible (NaN) returns before anything is written
            # that the controller keeps: compiled (or loaded), nothing else.
            m, p = self.m, self._n_beta
            try:
                code = _sk.lbmpc_step(
                    *self._compiled, False, True, self._moving_box, self.feasibility_tol, 1e-9,
                    1, self._compiled_phase, np.zeros(self.params.model.n_outputs),
                    np.full(self.n_theta, np.nan),
                    np.empty_like(self._ABk0), np.empty(p), np.empty(m),
                    np.empty(self._snap_size), np.zeros(_sk.IOUT_LENGTH, dtype=np.int64),
                    np.zeros(3))
                if code != _sk.STEP_GENERAL:
                    raise RuntimeError(f"returned {code} for a NaN set point")
            except Exception as exc:  # e.g. a numba that does not compile it: the Python step
                self._compiled, self._compiled_arrays = None, ()
                warnings.warn(f"the step as one compiled call is not available "
                              f"({type(exc).__name__}: {exc}); the step runs as Python "
                              "between its kernels (the same results, slower)", LBMPCWarning,
                              stacklevel=3)
        self._prev_mu = None
        self._theta_last = None
        self._last_result = None
        self._path.reset_warm_start()

    def _compiled_step_arguments(self) -> tuple[np.ndarray, np.ndarray, float, bool] | None:
        """The arguments of the step as one compiled call (:mod:`lbmpc.mpc._step_kernel`)
        that stay the same from step to step (arrays kept by identity), or None where the
        step runs its kernels from Python: an estimator other than exactly the library's
        :class:`~lbmpc.learning.dual_ekf.DualEKF` with the controller's oracle (or with
        no oracle for the controller: linear MPC), a QP path other than ``"riccati"``,
        the ``"paper"`` target (least squares), input limits other than a
        :class:`~lbmpc.mpc.limits.ThrustTiltLimit` (a Python policy is called). The arrays
        go to the kernel by address (:func:`lbmpc.mpc._step_kernel.pack_arrays`: two
        arguments instead of 128, ~5 µs of dispatch a step), so the controller keeps them
        (``_compiled_arrays``) and builds the addresses again after a copy."""
        try:
            return self._pack_compiled_step()
        except Exception:  # an estimator or path it cannot take (e.g. after a copy): Python
            return None

    def _pack_compiled_step(self) -> tuple[np.ndarray, np.ndarray, float, bool] | None:
        """:meth:`_compiled_step_arguments` without the guard."""
        from lbmpc.learning.dual_ekf import DualEKF

        path = self._path
        est: Any = self.estimator  # the current one (it may have been replaced)
        if type(est) is not DualEKF or not (isinstance(path, RiccatiQPPath)
                                            and self._target.kind in ("learned", "nominal")):
            return None
        if self._oracle is not None and not (
                self._own_ekf and est.oracle.n_params == self._n_beta):
            return None
        solver = path.solver
        # Groups factored by BLAS: the kernel stops before the solve, the solver factors.
        self._compiled_phase = (_sk.PHASE_UNTIL_FACTOR if solver.dense_factor
                                else _sk.PHASE_ALL)
        m = self.m
        lim = self._input_limits
        if lim is None:
            law, tilt = np.full(1, -1.0), np.zeros(0, dtype=np.int64)
        elif (isinstance(lim, ThrustTiltLimit) and lim.n_inputs_needed() <= m
              and type(lim).__call__ is ThrustTiltLimit.__call__
              and type(lim).command_limit is ThrustTiltLimit.command_limit):
            law = lim.law()
            tilt = np.array(lim.tilt_inputs, dtype=np.int64)
        else:
            return None
        d_row = (est.disturbance_rows() if self._has_disturbance
                 else np.full(m, -1, dtype=np.int64))
        theta_S = (self._theta_S if self._theta_S is not None
                   else np.zeros((self._theta_F.shape[0], 0)))
        head, tail, fixed = solver.compiled_solve_arguments()
        self._compiled_est, self._compiled_ids = est, est.arrays_id
        no_index = np.zeros(0, dtype=np.int64)
        param, row, col, scale = self._oracle_args or (no_index, no_index, no_index,
                                                       np.zeros(0))
        eps = float(head[7])  # the θ weight: the one number among the solver's arrays
        n_delta = 2 * m if self._moving_box else self._delta.shape[0]
        arrays = (*est.compiled_update_arguments(), d_row, self._u_lo, self._u_hi, law, tilt,
                  np.empty(m), np.empty(m), self._eff_lo, self._eff_hi, self._theta_F,
                  self._theta_h, theta_S, self._beta_used, self._ABk0, param, row, col, scale,
                  np.empty_like(self._ABk0), self._ABk_l, *self._target.compiled_arguments(),
                  *fixed, *head[:7], *head[8:], *tail, self._K,
                  # this step's x̂, d̂, box, Δ, x_s, u_s (overwritten by the next step),
                  # and x̂, Δ until it is committed
                  np.zeros(self.n), np.zeros(m), np.zeros(m), np.zeros(m), np.zeros(n_delta),
                  np.zeros(self.n), np.zeros(m), np.zeros(self.n), np.zeros(n_delta))
        packed = _sk.pack_arrays(arrays)
        if packed is None:  # an array not as the kernel takes it: the Python step
            return None
        # Alive while the kernel has their addresses (some are referenced only here: never
        # rebind it while _compiled holds the table).
        self._compiled_arrays = arrays
        self._compiled_step_data: tuple[FloatArray, ...] = tuple(arrays[-9:-2])  # type: ignore[arg-type]
        return (*packed, eps, self._target.kind == "nominal")

    # ------------------------------------------------------------------ properties
    @property
    def _FHz(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """F, H, z of the current learned model: read-only views of the block the compiled
        step left (``_fhz_block``, cut when first asked for), or as set."""
        fhz = self._fhz
        if fhz is None:
            b, n, m = self._fhz_block, self.n, self.m
            fhz = self._fhz = (b[:, :n], b[:, n : n + m], b[:, n + m])
        return fhz

    @_FHz.setter
    def _FHz(self, fhz: tuple[FloatArray, FloatArray, FloatArray]) -> None:
        self._fhz = fhz

    @property
    def qp(self) -> CondensedLBMPC:
        """The condensed QP (eq. 26–30) for the current learned model."""
        # The compiled path refreshes only the per-group QPs; the full one on demand.
        return self._path.condensed()

    @property
    def qp_path(self) -> str:
        """How the QP is solved: ``"riccati"`` (the per-group QPs by the Riccati dual
        active set, :mod:`lbmpc.mpc.riccati`), ``"per_group"`` (independent per-axis QPs
        through DAQP, compiled), ``"one_group"`` (a QP that does not separate, compiled
        as one group) or ``"full"`` (the full condensed QP through numpy and the
        backend's adapter): the ``name`` of the controller's :class:`QPPath`."""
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

    def __getstate__(self) -> dict[str, Any]:
        """The state to copy deeply or pickle: the BLAS switches (C functions) are looked
        up again by the copy (:meth:`__setstate__`). Only on the Riccati path: the other
        paths' DAQP (or other backend) models are C objects that cannot be copied."""
        if self._path.name != "riccati":
            raise TypeError(
                f"an LBMPCController on QP path {self._path.name!r} cannot be copied or "
                "pickled: its QP backend keeps its state in C objects; build another "
                "controller with the same arguments (one on the default 'riccati' path can "
                "be copied)")
        self.last_qp_result  # noqa: B018  (a pending result is made: its marker is this process's)
        state = dict(self.__dict__)
        state["_blas_gets"] = state["_blas_puts"] = ()
        # Addresses of this process's arrays: the copy takes its own (__setstate__).
        state["_compiled"] = None
        state["_compiled_arrays"] = state["_compiled_step_data"] = ()
        state["_compiled_again"] = self._compiled is not None
        state["_limit_blas"] = bool(self._blas_gets)
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        limit = bool(state.pop("_limit_blas", False))
        again = bool(state.pop("_compiled_again", False))
        self.__dict__.update(state)
        self.limit_blas_threads = limit
        if again:
            self._compiled = self._compiled_step_arguments()

    def __copy__(self) -> LBMPCController:
        """An independent controller, as :func:`copy.deepcopy` (a shallow copy would share
        the estimator, the solver's working sets and the plan memory with this one)."""
        return copy.deepcopy(self)

    @property
    def limit_blas_threads(self) -> bool:
        """Whether :meth:`step` runs with one BLAS thread (settable; see the class)."""
        return bool(self._blas_gets)

    @limit_blas_threads.setter
    def limit_blas_threads(self, on: bool) -> None:
        switches = blas_thread_switches() if on else ()
        self._blas_gets = tuple(get for get, _ in switches)
        self._blas_puts = tuple(put for _, put in switches)

    @property
    def decoupled(self) -> bool:
        """Whether the QP is solved as independent per-axis QPs (:mod:`lbmpc.mpc.decoupled`;
        on the ``"per_group"`` and on the ``"riccati"`` path with more than one group)."""
        groups = self._path.groups
        return groups is not None and groups.G > 1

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
        self._beta_used.fill(np.nan)  # in place: the compiled step holds it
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

        In the default configuration (the library's own
        :class:`~lbmpc.learning.dual_ekf.DualEKF`, the Riccati path, the learned or
        nominal target, U's box or a :class:`~lbmpc.mpc.limits.ThrustTiltLimit`) the
        step is one compiled call (:mod:`lbmpc.mpc._step_kernel`; two, with the solver's
        BLAS factor between them, for groups of 16 states or more), which hands over to
        the step as Python between its kernels wherever the step is not the usual one;
        the two give the same results bit for bit. The compiled call runs
        the estimator's update kernel itself: an ``update`` replaced on the estimator
        instance (or another estimator) makes the controller take the Python step, a
        method patched on the DualEKF class does not.
        """
        est = self.estimator
        if (self._compiled is not None and self._initialised and est is self._compiled_est
                and "update" not in est.__dict__  # (an update replaced on the instance)
                and (est.arrays_id is self._compiled_ids or self._packed_again())):
            # No BLAS product in the compiled call (the dense factor of 16+ states, between
            # two calls, and the Python continuations set one thread themselves).
            return self._step_compiled(y, setpoint)
        return self._general(y, setpoint, 6)

    def _packed_again(self) -> bool:
        """The estimator made new arrays (``__init__`` again): the addresses of the
        compiled step built anew; whether it still applies."""
        self._compiled = self._compiled_step_arguments()
        return self._compiled is not None

    def _general(self, y: ArrayLike, setpoint: ArrayLike, stacklevel: int) -> FloatArray:
        """:meth:`_step` with one BLAS thread (``stacklevel`` of the warnings, as seen from
        :meth:`_report` called by :meth:`_finish` under :meth:`_step`)."""
        # One BLAS thread for the step, whatever the environment said at numpy's import:
        # a read per library (~0.7 µs each in the loop); a set and a restore only where it
        # is > 1.
        for get in self._blas_gets:
            if get() > 1:
                return self._step_one_thread(y, setpoint, stacklevel + 1)
        return self._step(y, setpoint, stacklevel)

    def _step_one_thread(self, y: ArrayLike, setpoint: ArrayLike,
                         stacklevel: int) -> FloatArray:
        """:meth:`_step` with every BLAS library at one thread, restored after it."""
        with self._one_blas_thread():
            return self._step(y, setpoint, stacklevel)

    @contextlib.contextmanager
    def _one_blas_thread(self) -> Iterator[None]:
        """Every BLAS library at one thread inside (those above one set and restored)."""
        puts = self._blas_puts
        saved = [int(get()) for get in self._blas_gets]
        for put, k in zip(puts, saved, strict=True):
            if k > 1:
                put(1)
        try:
            yield
        finally:
            for put, k in zip(puts, saved, strict=True):
                if k > 1:
                    put(k)

    def _step(self, y: ArrayLike, setpoint: ArrayLike, stacklevel: int) -> FloatArray:
        """:meth:`step` as Python between the kernels, without the BLAS thread limit
        (``stacklevel``: of the warnings, so that they point at the caller of
        :meth:`step`)."""
        t_start = time.perf_counter()
        yv = _fast_vector(y, "y", self.params.model.n_outputs, finite=False)
        sp = _fast_vector(setpoint, "setpoint", self.n_theta, finite=True)
        init_note = ""
        if not self._initialised:
            if not all_finite(yv):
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
        self._finish(info, yv, sp, sp_used, t_start, "initialised" if init_note else "ok",
                     None, stacklevel)
        return info.u.copy()

    def _step_compiled(self, y: ArrayLike, setpoint: ArrayLike) -> FloatArray:
        """:meth:`step` as one compiled call (:mod:`lbmpc.mpc._step_kernel`) where it is
        the usual step; the Python step where it is not (bit for bit the same)."""
        t_start = time.perf_counter()
        # _fast_vector's copies, its checks and messages only for what is not as expected;
        # the set point's finiteness is checked by the kernel (it hands it to _step).
        if type(y) is np.ndarray and y.dtype is _F64 and y.shape == self._y_shape:
            yv = y.copy()  # C-ordered, writable: the kernel's one specialisation
        else:
            yv = _fast_vector(y, "y", self._y_shape[0], finite=False)
        if (type(setpoint) is np.ndarray and setpoint.dtype is _F64
                and setpoint.shape == self._sp_shape):
            sp = setpoint.copy()
        else:
            sp = _fast_vector(setpoint, "setpoint", self.n_theta, finite=False)
        # Fresh outputs (the info keeps them); x̂, d̂, the box and the target go to the
        # plan's snapshot, from which the info cuts them when they are read.
        beta, u, snap = np.empty(self._n_beta), np.empty(self.m), np.empty(self._snap_size)
        block = np.empty(self._ABk0.shape)
        solver = self._solver
        iout, fout = self._iout, self._fout
        moving = self._moving_box
        compiled: Any = self._compiled  # not None: step() checked it
        t_call = time.perf_counter()
        # The tolerances as float and int (public attributes: an int would be another
        # specialisation of the kernel, compiled in the control loop).
        feas_tol, ptol, max_iter = (float(self.feasibility_tol), float(solver.primal_tol),
                                    int(solver.max_iter))
        code = _sk.lbmpc_step(*compiled, solver.model_changed, self._oracle_zero, moving,
                              feas_tol, ptol, max_iter, self._compiled_phase, yv, sp, block,
                              beta, u, snap, iout, fout)
        if code == _sk.STEP_FACTOR:  # groups factored by BLAS products: the solver, then on
            with self._one_blas_thread():
                solver.refactor_learned()
            code = _sk.lbmpc_step(*compiled, False, self._oracle_zero, moving, feas_tol, ptol,
                                  max_iter, _sk.PHASE_SOLVE, yv, sp, block, beta, u, snap,
                                  iout, fout)
        t_kernel = time.perf_counter() - t_call
        if code == _sk.STEP_GENERAL:  # nothing kept was written: the Python step
            return self._general(yv, sp, 7)
        moved, n_failed, first_bad, iterations, flags = iout.tolist()
        objective, worst, _ = fout.tolist()
        if moved:  # the learned model moved (written by the kernel)
            block.setflags(write=False)
            self._fhz, self._fhz_block = None, block
            self._oracle_zero = moved == 1
        x_hat, _, _, _, delta, x_s, u_s = self._compiled_step_data
        dl = delta if moving else None
        solver.solved_by_caller(x_hat, x_s, u_s, sp, dl, n_failed, first_bad, iterations,
                                objective, worst, t_kernel, moved != 0)
        self._model_dirty = False
        if code == _sk.STEP_SOLVED:  # not the usual step: the fallbacks, from its result
            with self._one_blas_thread():
                return self._after_failed_solve(yv, sp, beta, t_start, t_kernel, moving)
        # The usual step: μ, θ and the plan's inputs are in the snapshot (inline: a call
        # is ~0.3 µs of a ~5 µs budget).
        self._last_result = _RESULT_PENDING
        nv = self._n_var
        self._prev_mu = snap[:nv]
        self._theta_last = snap[self._theta_at : nv]
        fhz = self._fhz if self._fhz is not None else self._fhz_block
        # A copy of the usual step's fields and seven entries: a third of a dict display.
        fields = _USUAL_STEP_FIELDS.copy()
        fields["beta"] = beta
        fields["setpoint"] = sp
        fields["u"] = u
        fields["iterations"] = iterations
        fields["t_solve"] = t_kernel
        fields["_plan_of"] = (snap, fhz, self._plan_consts, self._plan_dims)
        fields["_snap_of"] = (snap, fhz, self._plan_dims)
        info = object.__new__(LBMPCStepInfo)  # LBMPCStepInfo._of_step, inline
        info.__dict__ = fields
        if flags:  # the estimator has something to say (rejected channels, ...)
            with self._one_blas_thread():
                self._finish(info, yv, sp, sp, t_start, "ok", flags, 5)
        else:
            self._compiled_est.finish_compiled_update(0, u)
            info.t_total = time.perf_counter() - t_start
            self._last = info
        return u.copy()

    def _after_failed_solve(self, yv: FloatArray, sp: FloatArray, beta: FloatArray,
                            t_start: float, t_kernel: float, moving: bool) -> FloatArray:
        """The compiled step's QP failed (or its point violates (15)): the fallbacks of the
        Python step from its result, then the estimator's update."""
        res = self._solver.last_result()
        self._last_result = res
        x_hat, d, lo_t, hi_t, delta, x_s, u_s = self._compiled_step_data
        fixed_ok = float(self._fout[_sk.FOUT_FIXED]) <= self.feasibility_tol
        mu, qp_status, message = self._checked_solution(res, fixed_ok)
        # Copies: the info keeps them, the buffers are the next step's.
        info = self._conclude(x_hat.copy(), beta, sp, d.copy(), lo_t.copy(), hi_t.copy(),
                              delta.copy(), delta.copy() if moving else None, x_s.copy(),
                              u_s.copy(), fixed_ok, True, mu, qp_status, message,
                              res.iterations, 0.0, t_kernel)
        self._finish(info, yv, sp, sp, t_start, "ok", None, 6)
        return info.u.copy()

    def _finish(self, info: LBMPCStepInfo, yv: FloatArray, sp: FloatArray, sp_used: FloatArray,
                t_start: float, estimate_status: str, flags: int | None,
                stacklevel: int) -> None:
        """The estimator's update with (y[n], u[n]) — with ``flags``, what follows the one
        the compiled step ran — and what it did into the info; the timings; the report
        of a fallback or a projected set point."""
        t_est0 = time.perf_counter()
        info.estimate_status = estimate_status
        try:
            est: Any = self.estimator
            if flags is None:
                est.update(yv, info.u)
            else:
                est.finish_compiled_update(flags, info.u)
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
        if self._own_ekf:
            # The dual EKF's properties: fresh float copies, β checked and clipped there.
            est: Any = self.estimator
            return est.x_hat, est.beta, ""
        note = ""
        try:
            x_hat = np.array(self.estimator.x_hat, dtype=np.float64)
        except Exception as exc:
            x_hat = np.full(self.n, np.nan)
            note = f"the estimator's x̂ could not be read ({type(exc).__name__}: {exc})"
        if self._oracle is None:
            return x_hat, np.zeros(0), note
        est = self.estimator  # has beta (checked at construction)
        try:
            beta = np.array(est.beta, dtype=np.float64)
            bad = "" if beta.shape == (self._n_beta,) and all_finite(beta) else (
                f"has shape {beta.shape} or is not finite")
        except Exception as exc:
            beta, bad = np.zeros(0), f"could not be read ({type(exc).__name__}: {exc})"
        if bad:
            used = self._beta_used
            beta = used.copy() if all_finite(used) else np.zeros(self._n_beta)
            note = _join(note, f"the estimator's β {bad}; the last β used is kept")
        return x_hat, beta, note

    def _disturbance(self) -> FloatArray:
        """The estimator's input disturbance d̂ (m,), zeros without one or if unreadable."""
        if not self._has_disturbance:
            return np.zeros(self.m)
        if self._own_ekf:  # a fresh (m,) float vector
            d = self.estimator.input_disturbance  # type: ignore[attr-defined]
            return d if all_finite(d) else np.zeros(self.m)
        try:
            d = self.estimator.input_disturbance  # type: ignore[attr-defined]
            if not (self._trusted_beta and type(d) is np.ndarray and d.dtype == np.float64):
                d = np.array(d, dtype=np.float64)  # a private copy (DualEKF's is fresh)
        except Exception:
            return np.zeros(self.m)
        if d.shape != (self.m,) or not all_finite(d):
            return np.zeros(self.m)
        return d

    def _input_box(self, x_hat: FloatArray, d: FloatArray) -> tuple[FloatArray, FloatArray,
                                                                     FloatArray]:
        """This step's bounds of the applied command and the bound shift Δ of the QP rows.

        The applied command stays in U's box intersected with ``input_limits``; the plan
        is on effective inputs ``u + d̂``, whose box is that one shifted by d̂:
        ``Δ = (lower_t + d̂ − lower, upper_t + d̂ − upper)``.
        """
        if not self._moving_box:  # copies: the info keeps them, the user may edit them
            return self._u_lo.copy(), self._u_hi.copy(), self._delta
        llo, lhi = self._u_lo, self._u_hi
        if self._input_limits is not None and all_finite(x_hat):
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
        """The solver's result of the last QP solved (multipliers for KKT checks), if any.
        After a compiled step it is made when first read, from the solver's arrays (read
        it before solving through ``qp_solver`` yourself), and its ``solve_time`` is the
        whole compiled call's."""
        if self._last_result is _RESULT_PENDING:  # the compiled step's: made when asked for
            self._last_result = self._solver.last_result()
        return self._last_result

    def _control(
        self, x_hat: FloatArray, beta: FloatArray, sp: FloatArray, t_start: float,
        d: FloatArray, lo_t: FloatArray, hi_t: FloatArray, delta: FloatArray,
    ) -> LBMPCStepInfo:
        """The QP, or a fallback, from ``x̂``; never raises."""
        path = self._path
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
            if not all_finite(x_hat):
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
            iterations = res.iterations
            mu, qp_status, message = self._checked_solution(res, fixed_ok)
        except Exception as exc:  # step() must never raise at run time
            qp_status = "error" if qp_status == "not_solved" else qp_status
            message = f"{type(exc).__name__}: {exc}"
            mu = None
            solved = False
        return self._conclude(x_hat, beta, sp, d, lo_t, hi_t, delta, dl, x_s, u_s, fixed_ok,
                              solved, mu, qp_status, message, iterations, t_build, t_solve)

    def _checked_solution(self, res: QPResult, fixed_ok: bool
                          ) -> tuple[FloatArray | None, str, str]:
        """μ of the solver's result if it is optimal and satisfies (15), else None; the
        step's qp_status and message."""
        qp_status = res.status.value
        if res.success and res.x is not None:
            # Fixed rows: checked above; only the QP rows can be violated here.
            viol = self._path.violation(res.x)
            if viol > self.feasibility_tol:
                return None, qp_status, f"solver point violates (15) by {viol:.3g}"
            if not fixed_ok:
                return None, "infeasible", ("x̂ violates rows of (15) that no input can change "
                                            "(outside X): QP infeasible")
            return np.array(res.x), qp_status, ""
        message = f"QP {qp_status}"
        if not fixed_ok:
            message += "; x̂ violates rows of (15) that no input can change (outside X)"
        return None, qp_status, message

    def _conclude(
        self, x_hat: FloatArray, beta: FloatArray, sp: FloatArray, d: FloatArray,
        lo_t: FloatArray, hi_t: FloatArray, delta: FloatArray, dl: FloatArray | None,
        x_s: FloatArray | None,
        u_s: FloatArray | None, fixed_ok: bool, solved: bool, mu: FloatArray | None,
        qp_status: str, message: str, iterations: int, t_build: float, t_solve: float,
    ) -> LBMPCStepInfo:
        """The step's command and info from the QP's checked μ (None: the fallbacks, in
        order); ``delta`` the bound shift of this step's box, ``dl`` the one the QP used
        (None: none)."""
        status = StepStatus.OPTIMAL
        F, H, z = self._FHz
        if mu is None:
            mu = self._shifted_plan(x_hat, dl)
            status = StepStatus.FALLBACK_SHIFTED
            if mu is None and self.recovery and solved and x_s is not None:
                assert u_s is not None
                mu, note = self._recover(x_hat, dl, fixed_ok, x_s, u_s, sp)
                message = _join(message, note)
                status = StepStatus.FALLBACK_RECOVERY
        plan_of = None
        if mu is not None:
            # The command and θ now; the rest of the plan when the info is read.
            theta = mu[self.N * self.m :].copy()
            xs_, us_ = self._nan_n if x_s is None else x_s, self._nan_m if u_s is None else u_s
            u = np.empty(self.m)
            snap = np.empty(self._snap_size)
            if not _kern.command_and_snapshot(mu, x_hat, xs_, us_, sp, d, lo_t, hi_t, self._K,
                                              u, snap):  # a μ of another length: as it is
                snap = np.concatenate((mu, x_hat, xs_, us_, sp, d, lo_t, hi_t))
            objective = c = u_plan = x_bar = x_tilde = _PENDING
            plan_of = (snap, (F, H, z), self._plan_consts, self._plan_dims)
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
        fields = {
            "status": status,
            "qp_status": qp_status,
            "message": message,
            "estimate_status": "ok",
            "n_rejected_channels": 0,
            "_x_hat": x_hat,
            "beta": beta,
            "_disturbance": d,
            "_u_lower": lo_t,
            "_u_upper": hi_t,
            "_F": F,
            "_H": H,
            "_z": z,
            "setpoint": sp,
            "_x_s": np.full(self.n, np.nan) if x_s is None else np.asarray(x_s),
            "_u_s": np.full(self.m, np.nan) if u_s is None else np.asarray(u_s),
            "u": u,
            "_c": c,
            "_theta": theta,
            "_u_plan": u_plan,
            "_x_bar": x_bar,
            "_x_tilde": x_tilde,
            "_objective": objective,
            "iterations": iterations,
            "t_estimate": 0.0,
            "t_build": t_build,
            "t_solve": t_solve,
            "t_total": 0.0,
        }
        if plan_of is not None:
            fields["_plan_of"] = plan_of
        return LBMPCStepInfo._of_step(fields)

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

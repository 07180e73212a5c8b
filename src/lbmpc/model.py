"""Linear affine models (paper III-C, eq. 2 and 4), discretisation, steady states (eq. 6), LQR.

The nominal model of the paper is the discrete-time linear affine system

    x[n+1] = A x[n] + B u[n] + k,     y[n] = C x[n].

Everything in this module is a pure function of its arguments.

Sign convention of the LQR gains
--------------------------------
:func:`dlqr` follows python-control (and MATLAB): it returns ``(K, S, E)`` for the
control law ``u = −K x``. The paper writes its gains as ``u = K x`` (``A + BK`` stable,
eq. 16); :func:`dlqr_paper` returns that gain, ``−K``, with the DARE solution. Every gain
this package stores (:func:`lbmpc.quadrotor.gains`, :class:`lbmpc.mpc.problem.LBMPCParameters`,
:class:`lbmpc.mpc.lqr.LQRController`) is in the paper's convention.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike, NDArray

from lbmpc._validation import (
    FloatArray,
    as_array,
    as_matrix,
    as_square,
    as_vector,
    check_positive,
    frozen_array,
)

__all__ = [
    "LinearAffineModel",
    "SteadyState",
    "SteadyStateError",
    "dlqr",
    "dlqr_paper",
    "steady_state_parametrization",
    "zoh_discretize",
]


def _is_statespace(value: Any) -> bool:
    """Whether ``value`` looks like a python-control ``StateSpace`` (A, B, C, D and dt)."""
    return all(hasattr(value, name) for name in ("A", "B", "C", "D", "dt")) and not isinstance(
        value, np.ndarray)


@dataclass(frozen=True, eq=False, init=False)
class LinearAffineModel:
    """Discrete-time linear affine model ``x+ = A x + B u + k``, ``y = C x`` (eq. 2 without h).

    Parameters
    ----------
    A : array_like, shape (n, n)
        State matrix.
    B : array_like, shape (n, m)
        Input matrix.
    C : array_like, shape (p, n)
        Output (read-out) matrix.
    k : array_like, shape (n,), optional
        Affine term, e.g. gravity (units of the state per step). Default zeros: a
        linear model.
    dt : float, optional
        Sampling period in seconds (> 0). Only what needs a time scale uses it: a plant
        (:class:`lbmpc.simulation.plants.LinearAffinePlant`, whose period sets the closed-loop
        runner's clock) and :meth:`from_continuous`. ``None`` (the default) for a model
        given in discrete time without a period; those then ask for one.

    Raises
    ------
    ValueError
        A matrix of the wrong shape, naming it and the expected shape.
    TypeError
        For a python-control ``StateSpace`` passed as ``A``: use :meth:`from_statespace`.

    Notes
    -----
    Arrays are copied and made read-only, so a model is a value.

    Examples
    --------
    >>> m = LinearAffineModel([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]], [[1.0, 0.0]])
    >>> m.k, m.dt
    (array([0., 0.]), None)
    >>> m.step([0.0, 1.0], [2.0])
    array([0.11, 1.2 ])
    """

    A: FloatArray
    B: FloatArray
    C: FloatArray
    k: FloatArray
    dt: float | None

    def __init__(self, A: ArrayLike, B: ArrayLike | None = None, C: ArrayLike | None = None,
                 k: ArrayLike | None = None, dt: float | None = None) -> None:
        if _is_statespace(A):
            raise TypeError(
                "A is a state-space system (python-control StateSpace): use "
                "LinearAffineModel.from_statespace(sys), or pass its A, B, C matrices")
        if B is None or C is None:
            raise TypeError(f"LinearAffineModel needs A, B and C; {'B' if B is None else 'C'} is "
                            "missing")
        Am = as_square(A, "A")
        n = Am.shape[0]
        Bm = _as_model_matrix(B, "B", n, rows=True)
        Cm = _as_model_matrix(C, "C", n, rows=False)
        km = np.zeros(n) if k is None else as_vector(k, "k", n)
        period = None if dt is None else check_positive(dt, "dt")
        for name, value in (("A", Am), ("B", Bm), ("C", Cm), ("k", km)):
            object.__setattr__(self, name, frozen_array(value))
        object.__setattr__(self, "dt", period)

    def require_dt(self, what: str = "this") -> float:
        """The sampling period, or a ValueError saying that ``what`` needs one.

        Examples
        --------
        >>> LinearAffineModel([[1.0]], [[1.0]], [[1.0]], dt=0.1).require_dt()
        0.1
        """
        if self.dt is None:
            raise ValueError(f"{what} needs the sampling period: the model has dt=None (build it "
                             f"with LinearAffineModel(A, B, C, k, dt=...))")
        return self.dt

    @property
    def n_states(self) -> int:
        """Number of states n."""
        return int(self.A.shape[0])

    @property
    def n_inputs(self) -> int:
        """Number of inputs m."""
        return int(self.B.shape[1])

    @property
    def n_outputs(self) -> int:
        """Number of outputs p."""
        return int(self.C.shape[0])

    @classmethod
    def from_continuous(
        cls,
        A: ArrayLike,
        B: ArrayLike,
        C: ArrayLike,
        k: ArrayLike | None = None,
        dt: float | None = None,
    ) -> LinearAffineModel:
        """Discretise ``ẋ = A x + B u + k`` by zero-order hold (see :func:`zoh_discretize`).

        ``k`` defaults to zeros; ``dt`` is required (a ValueError names it otherwise).
        """
        if dt is None:
            raise ValueError("dt is required to discretise a continuous-time model (the sampling "
                             "period in seconds)")
        Am = as_square(A, "A")
        n = Am.shape[0]
        Bm = _as_model_matrix(B, "B", n, rows=True)
        Cm = _as_model_matrix(C, "C", n, rows=False)
        Ad, Bd, kd = zoh_discretize(Am, Bm, np.zeros(n) if k is None else k, dt)
        return cls(Ad, Bd, Cm, kd, dt)

    @classmethod
    def from_statespace(cls, sys: Any, *, dt: float | None = None,
                        k: ArrayLike | None = None) -> LinearAffineModel:
        """A model from a python-control ``StateSpace`` (``pip install lbmpc[control]``).

        Parameters
        ----------
        sys : control.StateSpace
            Any object with ``A``, ``B``, ``C``, ``D`` and ``dt`` (python-control's
            convention: ``dt == 0`` continuous time, ``dt > 0`` or ``True`` discrete).
            ``D`` must be zero: the model has no direct feedthrough.
        dt : float, optional
            Continuous-time ``sys``: the sampling period, required; the model is the
            zero-order-hold discretisation (:meth:`from_continuous`). Discrete-time
            ``sys``: its own period is used; ``dt`` may give one when ``sys.dt`` is
            ``True`` (discrete, period unspecified) and must otherwise equal ``sys.dt``.
        k : array_like, shape (n,), optional
            Affine term (default zeros), in the time base of ``sys``: a continuous-time
            constant (discretised with the model) or a per-step one.

        Returns
        -------
        LinearAffineModel

        Raises
        ------
        TypeError
            ``sys`` lacks one of ``A``, ``B``, ``C``, ``D``, ``dt``.
        ValueError
            Non-zero ``D``; a continuous ``sys`` without ``dt``; a ``dt`` that contradicts
            ``sys.dt``; an unspecified time base (``sys.dt is None``); bad shapes.

        Examples
        --------
        With python-control installed (the ``control`` extra):

        >>> import control as ct
        >>> cart = ct.ss([[0, 1], [0, -0.5]], [[0], [1]], [[1, 0]], 0)  # continuous
        >>> LinearAffineModel.from_statespace(cart, dt=0.05)
        LinearAffineModel(n_states=2, n_inputs=1, n_outputs=1, dt=0.05)
        >>> LinearAffineModel.from_statespace(ct.c2d(cart, 0.05)).dt
        0.05
        """
        missing = [name for name in ("A", "B", "C", "D", "dt") if not hasattr(sys, name)]
        if missing:
            raise TypeError(f"sys must be a state-space system (python-control StateSpace) with "
                            f"A, B, C, D and dt; {type(sys).__name__} has no {', '.join(missing)}")
        A = as_square(sys.A, "sys.A")
        n = A.shape[0]
        B = _as_model_matrix(sys.B, "sys.B", n, rows=True)
        C = _as_model_matrix(sys.C, "sys.C", n, rows=False)
        D = as_matrix(sys.D, "sys.D", C.shape[0], B.shape[1])
        if np.any(D != 0.0):
            raise ValueError(f"sys.D must be zero (LinearAffineModel has no direct feedthrough "
                             f"y = C x), got max |D| = {float(np.max(np.abs(D))):.3g}")
        sys_dt = sys.dt
        if sys_dt is None:
            raise ValueError("sys has an unspecified time base (sys.dt is None): build it with "
                             "dt=0 (continuous time) or its sampling period")
        if sys_dt is True:  # discrete time, period not given
            return cls(A, B, C, k, dt)
        period = float(sys_dt)
        if period == 0.0:
            if dt is None:
                raise ValueError("sys is continuous-time (sys.dt = 0): give dt=... (seconds) to "
                                 "discretise it by zero-order hold")
            return cls.from_continuous(A, B, C, k, dt)
        if dt is not None and not np.isclose(float(dt), period, rtol=1e-12, atol=0.0):
            raise ValueError(f"dt={dt!r} contradicts the discrete-time sys.dt = {period!r} (leave "
                             f"dt out, or discretise the continuous system instead)")
        return cls(A, B, C, k, period)

    def step(self, x: ArrayLike, u: ArrayLike) -> FloatArray:
        """One step of the nominal dynamics, ``A x + B u + k``."""
        xv = as_vector(x, "x", self.n_states)
        uv = as_vector(u, "u", self.n_inputs)
        return np.asarray(self.A @ xv + self.B @ uv + self.k)

    def output(self, x: ArrayLike) -> FloatArray:
        """The noiseless measurement ``C x``."""
        return np.asarray(self.C @ as_vector(x, "x", self.n_states))

    def __repr__(self) -> str:
        return (
            f"LinearAffineModel(n_states={self.n_states}, n_inputs={self.n_inputs}, "
            f"n_outputs={self.n_outputs}, dt={self.dt})"
        )


def _as_model_matrix(value: ArrayLike, name: str, n: int, *, rows: bool) -> FloatArray:
    """B (``rows``: n rows) or C (n columns) of a model, with a message naming the
    expected shape, as python-control words it."""
    arr = as_array(value, name)
    if arr.ndim != 2 or (arr.shape[0] if rows else arr.shape[1]) != n:
        want, why = ((f"({n}, m)", "one row") if rows else (f"(p, {n})", "one column"))
        raise ValueError(f"{name} must have shape {want}, got {arr.shape}: {why} per state of A "
                         f"(n = {n})")
    return arr


def zoh_discretize(
    A: ArrayLike, B: ArrayLike, k: ArrayLike, dt: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Zero-order-hold discretisation of ``ẋ = A x + B u + k``, affine term included.

    The constant ``k`` is treated as an extra input held at 1, so that
    ``x[n+1] = e^{A dt} x[n] + (∫₀^dt e^{A s} ds) (B u[n] + k)`` exactly.

    Parameters
    ----------
    A, B, k : array_like
        Continuous-time matrices, shapes (n, n), (n, m), (n,).
    dt : float
        Sampling period in seconds.

    Returns
    -------
    Ad, Bd, kd : numpy.ndarray
        Discrete-time matrices.

    Examples
    --------
    A double integrator under gravity, sampled at 10 Hz:

    >>> Ad, Bd, kd = zoh_discretize([[0.0, 1.0], [0.0, 0.0]], [[0.0], [1.0]], [0.0, -9.81], 0.1)
    >>> Ad
    array([[1. , 0.1],
           [0. , 1. ]])
    >>> Bd.ravel(), kd
    (array([0.005, 0.1  ]), array([-0.04905, -0.981  ]))
    """
    Ac = as_square(A, "A")
    n = Ac.shape[0]
    Bc = as_matrix(B, "B", n, None)
    kc = as_vector(k, "k", n)
    h = check_positive(dt, "dt")
    m = Bc.shape[1]
    # Augmented-matrix exponential (Van Loan): exact for the affine term.
    block = np.zeros((n + m + 1, n + m + 1))
    block[:n, :n] = Ac
    block[:n, n : n + m] = Bc
    block[:n, n + m] = kc
    E = sla.expm(block * h)
    return E[:n, :n].copy(), E[:n, n : n + m].copy(), E[:n, n + m].copy()


class SteadyStateError(ValueError):
    """Raised when eq. (6) has no solution for the given model.

    Examples
    --------
    >>> issubclass(SteadyStateError, ValueError)  # a bad model is bad input
    True
    """


@dataclass(frozen=True, eq=False)
class SteadyState:
    """Affine parametrisation of the steady states of eq. (6).

    ``x_s = Λθ + x0``, ``u_s = Ψθ + u0``, ``y_s = Πθ + y0`` for ``θ ∈ R^{n_θ}``.

    Attributes
    ----------
    Lambda : ndarray, shape (n, n_theta)
    Psi : ndarray, shape (m, n_theta)
    Pi : ndarray, shape (p, n_theta)
    x0 : ndarray, shape (n,)
    u0 : ndarray, shape (m,)
    y0 : ndarray, shape (p,)

    Examples
    --------
    >>> m = LinearAffineModel([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]], [[1.0, 0.0]])
    >>> ss = steady_state_parametrization(m, theta_outputs=[0])  # θ: the position
    >>> ss.n_theta, ss.x_s([2.0]), ss.u_s([2.0]), ss.y_s([2.0])
    (1, array([2., 0.]), array([0.]), array([2.]))
    """

    Lambda: FloatArray
    Psi: FloatArray
    Pi: FloatArray
    x0: FloatArray
    u0: FloatArray
    y0: FloatArray

    def __post_init__(self) -> None:
        for name in ("Lambda", "Psi", "Pi", "x0", "u0", "y0"):
            object.__setattr__(self, name, frozen_array(getattr(self, name)))

    @property
    def n_theta(self) -> int:
        """Dimension of θ."""
        return int(self.Lambda.shape[1])

    def _theta(self, theta: ArrayLike) -> FloatArray:
        return as_vector(theta, "theta", self.n_theta)

    def x_s(self, theta: ArrayLike) -> FloatArray:
        """Steady state ``Λθ + x0``."""
        return np.asarray(self.Lambda @ self._theta(theta) + self.x0)

    def u_s(self, theta: ArrayLike) -> FloatArray:
        """Steady input ``Ψθ + u0``."""
        return np.asarray(self.Psi @ self._theta(theta) + self.u0)

    def y_s(self, theta: ArrayLike) -> FloatArray:
        """Steady output ``Πθ + y0``."""
        return np.asarray(self.Pi @ self._theta(theta) + self.y0)


def steady_state_parametrization(
    model: LinearAffineModel,
    theta_outputs: Sequence[int] | None = None,
    *,
    tol: float = 1e-9,
) -> SteadyState:
    """Solve eq. (6) for all steady states and return their affine parametrisation.

    Parameters
    ----------
    model : LinearAffineModel
        The nominal model.
    theta_outputs : sequence of int, optional
        Output indices whose steady values θ should equal (``Π[theta_outputs] = I``
        and ``y0[theta_outputs] = 0``), e.g. the three positions of the quadrotor,
        so that θ is the position set point. Their number must equal the null-space
        dimension and the selected block of Π must be invertible. By default the
        basis is an orthonormal basis of the null space and the particular solution
        is the least-norm one.
    tol : float
        Relative tolerance for the rank decision and the solvability check.

    Returns
    -------
    SteadyState

    Raises
    ------
    SteadyStateError
        If (6) has no solution (``-k`` is not in the range of the matrix), or the
        requested ``theta_outputs`` cannot parametrise the solutions.

    Examples
    --------
    A falling mass held by its input: every steady state has the input that cancels
    gravity, and θ picks the position.

    >>> m = LinearAffineModel([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]], [[1.0, 0.0]],
    ...                       k=[-0.04905, -0.981])  # zoh_discretize's example
    >>> ss = steady_state_parametrization(m, theta_outputs=[0])
    >>> ss.x_s([1.5]), ss.u_s([1.5]).round(6)
    (array([1.5, 0. ]), array([9.81]))

    """
    n, m, p = model.n_states, model.n_inputs, model.n_outputs
    M = np.zeros((n + p, n + m + p))
    M[:n, :n] = model.A - np.eye(n)
    M[:n, n : n + m] = model.B
    M[n:, :n] = model.C
    M[n:, n + m :] = -np.eye(p)
    rhs = np.concatenate([-model.k, np.zeros(p)])
    particular, *_ = np.linalg.lstsq(M, rhs, rcond=None)
    residual = float(np.linalg.norm(M @ particular - rhs))
    scale = max(1.0, float(np.linalg.norm(rhs)))
    if residual > 1e3 * tol * scale:
        raise SteadyStateError(
            f"eq. (6) has no solution for this model: the affine term k is not reachable "
            f"as a steady state (least-squares residual {residual:.3g})"
        )
    s = np.linalg.svd(M, compute_uv=False)
    rank_tol = tol * max(M.shape) * (s[0] if s.size else 1.0)
    N = sla.null_space(M, rcond=rank_tol / s[0] if s.size and s[0] > 0 else None)
    if N.shape[1] == 0:
        raise SteadyStateError("eq. (6) has a unique solution only: no set point can be chosen")
    if theta_outputs is not None:
        idx = np.asarray(list(theta_outputs), dtype=int)
        if idx.size != N.shape[1]:
            raise SteadyStateError(
                f"theta_outputs must have {N.shape[1]} entries (the null-space dimension), "
                f"got {idx.size}"
            )
        if np.any((idx < 0) | (idx >= p)):
            raise SteadyStateError(f"theta_outputs must index outputs 0..{p - 1}, got {idx.tolist()}")
        sel = N[n + m + idx, :]
        if np.linalg.matrix_rank(sel, tol=1e3 * tol) < idx.size:
            raise SteadyStateError(
                f"outputs {idx.tolist()} cannot parametrise the steady states (singular block)"
            )
        N = N @ np.linalg.inv(sel)
        particular = particular - N @ particular[n + m + idx]
        # Clean round-off so that exact zeros stay exact (e.g. x0 = 0 for the quadrotor).
        N[np.abs(N) < 1e-12] = 0.0
        particular[np.abs(particular) < 1e-12] = 0.0
    return SteadyState(
        Lambda=N[:n],
        Psi=N[n : n + m],
        Pi=N[n + m :],
        x0=particular[:n],
        u0=particular[n : n + m],
        y0=particular[n + m :],
    )


def _dare(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike,
          N: ArrayLike | None = None) -> tuple[FloatArray, FloatArray, FloatArray]:
    """``(K, S, A − BK)`` of the DARE for (A, B, Q, R, N), python-control sign (u = −Kx)."""
    Am = as_square(A, "A")
    n = Am.shape[0]
    Bm = as_matrix(B, "B", n, None)
    m = Bm.shape[1]
    Qm = as_square(Q, "Q", n)
    Rm = as_square(R, "R", m)
    Nm = None if N is None else as_matrix(N, "N", n, m)
    if not np.allclose(Qm, Qm.T, atol=1e-12) or np.min(np.linalg.eigvalsh(0.5 * (Qm + Qm.T))) < -1e-12:
        raise ValueError("Q must be symmetric positive semi-definite")
    if not np.allclose(Rm, Rm.T, atol=1e-12) or np.min(np.linalg.eigvalsh(0.5 * (Rm + Rm.T))) <= 0:
        raise ValueError("R must be symmetric positive definite")
    try:
        S = sla.solve_discrete_are(Am, Bm, Qm, Rm, s=Nm)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"the DARE has no stabilising solution for (A, B, Q, R): {exc}") from exc
    S = 0.5 * (S + S.T)
    rhs = Bm.T @ S @ Am if Nm is None else Bm.T @ S @ Am + Nm.T
    K = np.linalg.solve(Rm + Bm.T @ S @ Bm, rhs)
    Acl = Am - Bm @ K
    if np.max(np.abs(np.linalg.eigvals(Acl))) >= 1.0:
        raise ValueError("the LQR gain does not stabilise (A, B): is the pair stabilisable?")
    return K, S, Acl


#: Argument names of the two call forms of :func:`dlqr` (python-control's).
_DLQR_MATRICES: tuple[str, ...] = ("A", "B", "Q", "R", "N")
_DLQR_SYSTEM: tuple[str, ...] = ("sys", "Q", "R", "N")


def _is_system(value: Any) -> bool:
    """Whether ``value`` is a state-space system object (A and B attributes), not matrices."""
    return (not _is_matrix_like(value)) and hasattr(value, "A") and hasattr(value, "B")


def _is_matrix_like(value: Any) -> bool:
    """A number, a (nested) list or tuple, an ndarray or anything with ``__array__``."""
    return (isinstance(value, np.ndarray | np.generic | list | tuple | int | float)
            or hasattr(value, "__array__"))


def _system_matrices(sys: Any) -> tuple[Any, Any]:
    """``(A, B)`` of a discrete-time state-space ``sys`` (the ``sys`` of ``dlqr(sys, Q, R)``)."""
    dt = getattr(sys, "dt", None)
    continuous = dt is not None and dt is not True and float(dt) == 0.0
    if not continuous and type(sys).__module__.startswith("scipy.signal"):
        from scipy import signal

        continuous = isinstance(sys, signal.lti) and not isinstance(sys, signal.dlti)
    if continuous:
        raise ValueError(
            f"dlqr(sys, Q, R): sys is a continuous-time system ({type(sys).__name__}); "
            "discretise it first (control.c2d(sys, dt), or "
            "LinearAffineModel.from_statespace(sys, dt=...)) or call dlqr(A, B, Q, R)")
    return sys.A, sys.B


def _shape(value: Any) -> tuple[int, ...] | None:
    """The shape of a matrix-like ``value``, or None if it has none (ragged, not numeric)."""
    try:
        return tuple(np.shape(value))
    except (TypeError, ValueError):
        return None


def _looks_like_b(value: Any, B: Any) -> bool:
    """Whether ``value``, passed where Q goes, has the shape of the system's B and not Q's.

    With as many inputs as states the two shapes agree and nothing can be told (a Q equal
    to B, e.g. both the identity, is a legitimate call).
    """
    if not _is_matrix_like(value):
        return False
    shape, b_shape = _shape(value), _shape(B)
    if shape is None or b_shape is None or len(b_shape) != 2:
        return False
    return shape == b_shape and shape != (b_shape[0], b_shape[0])


def _dlqr_arguments(args: tuple[Any, ...], kwargs: dict[str, Any]
                    ) -> tuple[Any, Any, Any, Any, Any]:
    """``(A, B, Q, R, N)`` of ``dlqr(A, B, Q, R[, N])`` or ``dlqr(sys, Q, R[, N])``.

    A mixture of the two forms is a TypeError naming the argument that does not fit and
    the form it belongs to (a system and B, a system where a matrix goes, ...).
    """
    matrix_kw = [k for k in ("A", "B") if k in kwargs]
    if "sys" in kwargs and matrix_kw:
        raise TypeError(
            f"dlqr takes either sys (dlqr(sys, Q, R[, N])) or A and B (dlqr(A, B, Q, R[, N])), "
            f"not both: got sys, {' and '.join(matrix_kw)}")
    if "A" in kwargs and not args and _is_system(kwargs["A"]):
        raise TypeError(
            f"dlqr: A must be the state matrix, got a state-space system "
            f"({type(kwargs['A']).__name__}); pass a system as sys (dlqr(sys=..., Q=..., R=...)) "
            "or as the first argument (dlqr(sys, Q, R))")
    if "sys" in kwargs and args and not _is_system(args[0]):
        raise TypeError(
            f"dlqr: sys was given as a keyword and the first positional argument is "
            f"{_describe(args[0])}, not a system: call dlqr(sys, Q, R[, N]) (the system first, "
            "no A, B) or dlqr(A, B, Q, R[, N]) (the matrices, no sys)")
    first = args[0] if args else kwargs.get("sys", kwargs.get("A"))
    system = "sys" in kwargs or _is_system(first)
    names = _DLQR_SYSTEM if system else _DLQR_MATRICES
    form = "dlqr(sys, Q, R[, N])" if system else "dlqr(A, B, Q, R[, N])"
    if not system and first is not None and not _is_matrix_like(first):
        raise TypeError(
            f"dlqr: the first argument must be the matrix A (dlqr(A, B, Q, R)) or a "
            f"discrete-time state-space system with A and B (dlqr(sys, Q, R): a python-control "
            f"StateSpace or an lbmpc LinearAffineModel), got {type(first).__name__}")
    if system and matrix_kw:  # dlqr(sys, B=B, ...), dlqr(sys, Q, R, A=A)
        raise TypeError(
            f"{form}: {' and '.join(matrix_kw)} must not be given with a system: sys "
            f"({type(first).__name__}) supplies A and B; leave {' and '.join(matrix_kw)} out, "
            "or call dlqr(A, B, Q, R[, N]) without the system")
    if system and len(args) >= 2 and _is_system(args[0]) and _looks_like_b(args[1],
                                                                           args[0].B):
        n = _sizes(args[0].B)[0]
        raise TypeError(
            f"{form}: the second argument is the state weight Q, shape ({n}, {n}), got "
            f"{_describe(args[1])}, the shape of sys.B: a system supplies A and B, so leave B out "
            "(dlqr(sys, Q, R)), or pass the matrices (dlqr(sys.A, sys.B, Q, R))")
    if len(args) > len(names):
        raise TypeError(f"{form} takes at most {len(names)} arguments, got {len(args)}")
    bound = dict(zip(names, args, strict=False))
    for key, value in kwargs.items():
        if key not in names:
            raise TypeError(f"{form} got an unexpected keyword argument {key!r}")
        if key in bound:
            raise TypeError(f"{form} got multiple values for argument {key!r}")
        bound[key] = value
    missing = [name for name in names[:-1] if bound.get(name) is None]
    if missing:
        given = [name for name in names if bound.get(name) is not None]
        hint = f" (given: {', '.join(given)})" if given else ""
        if not system and ("A" in missing or "B" in missing):
            hint += "; or pass a system instead of A and B: dlqr(sys, Q, R[, N])"
        raise TypeError(f"{form} is missing {', '.join(missing)}{hint}")
    if system:
        sys = bound["sys"]
        if not _is_system(sys):
            raise TypeError(
                f"dlqr(sys, Q, R): sys must be a discrete-time state-space system with A and B "
                f"(a python-control StateSpace or an lbmpc LinearAffineModel), got "
                f"{type(sys).__name__}")
    n, m = _sizes(bound["sys"].B, None) if system else _sizes(bound.get("B"), bound.get("A"))
    for name in names[1:] if system else names:
        value = bound.get(name)
        if value is not None and _is_system(value):
            where = ("a system goes first, alone: dlqr(sys, Q, R[, N])" if name in ("A", "B")
                     else "only the first argument may be a system")
            raise TypeError(
                f"{form}: {name} must be {_DLQR_EXPECTED[name].format(n=n, m=m)}, got a "
                f"state-space system ({type(value).__name__}); {where}")
    if system:
        A, B = _system_matrices(bound["sys"])
        return A, B, bound["Q"], bound["R"], bound.get("N")
    return bound["A"], bound["B"], bound["Q"], bound["R"], bound.get("N")


#: What each matrix argument of :func:`dlqr` is, for its messages (``{n}``, ``{m}``: the sizes).
_DLQR_EXPECTED: dict[str, str] = {
    "A": "the state matrix, shape ({n}, {n})", "B": "the input matrix, shape ({n}, {m})",
    "Q": "the state weight, a matrix of shape ({n}, {n})",
    "R": "the input weight, a matrix of shape ({m}, {m})",
    "N": "the cross weight, a matrix of shape ({n}, {m})",
}


def _sizes(B: Any, A: Any = None) -> tuple[str, str]:
    """``(n, m)`` of the input matrix ``B`` (``n`` of ``A`` without one) as text, "n" and
    "m" where a shape is unknown."""

    def dims(value: Any) -> tuple[int, ...]:
        shape = _shape(value) if value is not None and _is_matrix_like(value) else None
        return shape if shape is not None and len(shape) == 2 else ()

    b, a = dims(B), dims(A)
    n = str(b[0]) if b else (str(a[0]) if a else "n")
    return n, str(b[1]) if b else "m"


def _describe(value: Any) -> str:
    """``an array of shape (2, 1)`` / ``a str`` for messages."""
    shape = _shape(value) if _is_matrix_like(value) else None
    if shape is not None:
        return f"an array of shape {shape}"
    return f"a {type(value).__name__}"


def dlqr(*args: Any, **kwargs: Any) -> tuple[FloatArray, FloatArray, NDArray[np.complex128]]:
    """Discrete-time LQR, python-control's convention: ``(K, S, E)`` for ``u = −K x``.

    ``dlqr(A, B, Q, R[, N])`` or ``dlqr(sys, Q, R[, N])``, the two call forms of
    ``control.dlqr``. Minimises ``Σ x'Qx + u'Ru + 2x'Nu`` for ``x+ = A x + B u``: ``S``
    solves the DARE ``S = A'SA − (A'SB + N)(R + B'SB)⁻¹(B'SA + N') + Q``,
    ``K = (R + B'SB)⁻¹(B'SA + N')`` and ``E`` are the eigenvalues of ``A − BK``. The
    same as ``control.dlqr``. For the paper's sign (``u = K x``, the gains of eq. 16 and
    of :class:`lbmpc.mpc.problem.LBMPCParameters`) use :func:`dlqr_paper`.

    Parameters
    ----------
    A, B : array_like
        Shapes (n, n) and (n, m).
    sys : LinearAffineModel or control.StateSpace
        Instead of ``A, B``: a discrete-time system, any object with ``A`` and ``B``
        (a python-control ``StateSpace`` with ``dt != 0``, an lbmpc
        :class:`LinearAffineModel`, whose affine term ``k`` does not enter the gain).
    Q : array_like, shape (n, n)
        Symmetric positive semi-definite state weight.
    R : array_like, shape (m, m)
        Symmetric positive definite input weight.
    N : array_like, shape (n, m), optional
        Cross weight (default zero).

    Returns
    -------
    K : ndarray, shape (m, n)
        The gain of ``u = −K x``.
    S : ndarray, shape (n, n)
        The stabilising DARE solution.
    E : ndarray, shape (n,)
        Closed-loop eigenvalues (complex).

    Raises
    ------
    TypeError
        A missing or unexpected argument; a first argument that is neither the matrix
        ``A`` nor a system with ``A`` and ``B``; a mixture of the two call forms (a system
        and ``B``, ``sys`` and ``A``, a system where a matrix goes), naming the argument
        that does not fit and what it should be.
    ValueError
        On bad shapes, a non-symmetric or indefinite weight, a continuous-time ``sys``
        (``dt = 0``), or when the DARE has no stabilising solution.

    Examples
    --------
    >>> K, S, E = dlqr([[1.0]], [[1.0]], [[1.0]], [[1.0]])
    >>> round(float(K[0, 0]), 6), round(float(S[0, 0]), 6)  # S = golden ratio
    (0.618034, 1.618034)
    >>> bool(abs(E[0]) < 1)
    True

    A system object as the first argument, as ``control.dlqr(sys, Q, R)`` takes it:

    >>> model = LinearAffineModel([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]], [[1.0, 0.0]])
    >>> K_sys, _, _ = dlqr(model, np.eye(2), [[1.0]])
    >>> K_ab, _, _ = dlqr(model.A, model.B, np.eye(2), [[1.0]])
    >>> bool(np.array_equal(K_sys, K_ab))
    True
    """
    A, B, Q, R, N = _dlqr_arguments(args, kwargs)
    K, S, Acl = _dare(A, B, Q, R, N)
    return K, S, np.asarray(np.linalg.eigvals(Acl), dtype=np.complex128)


def dlqr_paper(
    A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """LQR gain and DARE solution in the paper's sign convention ``u = K x``.

    The gain of the paper (IV-C, eq. 16) and of every gain this package stores:
    ``K = −(R + B'PB)⁻¹ B'PA``, so that ``A + BK`` is Schur stable and eq. (16),
    ``(A+BK)'P(A+BK) − P = −(Q + K'RK)``, holds. It is ``−K`` of :func:`dlqr` (exactly:
    the same computation, negated), and ``P`` its ``S``.

    Parameters
    ----------
    A, B : array_like
        Shapes (n, n) and (n, m).
    Q : array_like, shape (n, n)
        Symmetric positive semi-definite state weight.
    R : array_like, shape (m, m)
        Symmetric positive definite input weight.

    Returns
    -------
    K : ndarray, shape (m, n)
        The gain of ``u = K x``.
    P : ndarray, shape (n, n)
        The DARE solution (the terminal weight of eq. 16).

    Raises
    ------
    ValueError
        As :func:`dlqr`.

    Examples
    --------
    >>> K, P = dlqr_paper([[1.0]], [[1.0]], [[1.0]], [[1.0]])
    >>> round(float(K[0, 0]), 6)  # u = K x: negative feedback, negative gain
    -0.618034
    """
    K, S, _ = _dare(A, B, Q, R)
    return -K, S

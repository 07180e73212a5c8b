"""Dense QP backends behind one registry (paper VI, eq. 27–30).

Every backend solves the same problem

    minimise    ½ μ'Wμ + v'μ                                    (29)
    subject to  b_L ≤ Uμ ≤ b_U,    lb ≤ μ ≤ ub                  (30)

where any bound entry may be ±inf (a one-sided or free row), or the constrained
least-squares form (27)–(28)

    minimise    ‖W₁μ − v₁‖²    subject to the same constraints,

which is the QP with ``W = 2 W₁'W₁`` and ``v = −2 W₁'v₁`` (:func:`lsq_to_qp`) plus
the constant ``‖v₁‖²``. Note the paper writes (29) without the ½; this module uses
the ½ convention throughout (``W₂ = W/2``).

Multipliers follow one sign convention for every backend (the one of DAQP and
OSQP): with ``y`` (:attr:`QPResult.dual_rows`) for the rows of ``U`` and ``z``
(:attr:`QPResult.dual_bounds`) for the simple bounds,

    W μ + v + U'y + z = 0,   y_i > 0 only if row i is at b_U, y_i < 0 only at b_L.

(qpsolvers names its duals differently: its ``y`` is for equality rows, ``z`` for
inequality rows and ``z_box`` for the bounds; the rows of ``U`` here are two-sided and
hold both, hence the explicit names.)

The MPC loop uses a persistent :class:`QPSolver` (osqp-python pattern): construct
once with the problem data (which fixes the dimensions), then per control period
``update(...)`` only what changed and ``solve()``, which warm/hot-starts from the
previous solution. :func:`make_solver` picks a backend by name from the registry
:data:`SOLVERS`, which holds only the backends whose package is installed.
"""

from __future__ import annotations

import contextlib
import functools
import importlib.util
import io
import numbers
import os
import sys
import time
import warnings
from abc import ABC, abstractmethod
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from enum import Enum
from typing import Any, ClassVar, NamedTuple

import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike

from lbmpc._validation import FloatArray, as_matrix, as_vector

__all__ = [
    "DEFAULT_SOLVER",
    "SOLVERS",
    "SUCCESS_STATUSES",
    "QPData",
    "QPResult",
    "QPSolver",
    "QPStatus",
    "SoftQPResult",
    "available_solvers",
    "check_solver_settings",
    "lsq_to_qp",
    "make_lsq_solver",
    "make_solver",
    "solve_lsq",
    "solve_qp",
    "solve_soft_qp",
]

#: Backend used when none is named: DAQP, a dense dual active-set solver, the closest
#: modern relative of the LSSOL solver the paper used onboard (section VI).
DEFAULT_SOLVER = "daqp"


class QPStatus(Enum):
    """Termination status of a QP solve, common to all backends."""

    OPTIMAL = "optimal"
    #: The backend stopped at its (loose) tolerance; the point is usable but inexact.
    OPTIMAL_INACCURATE = "optimal_inaccurate"
    INFEASIBLE = "infeasible"
    UNBOUNDED = "unbounded"
    MAX_ITER = "max_iter"
    TIME_LIMIT = "time_limit"
    NUMERICAL_ERROR = "numerical_error"


#: The statuses whose point is usable (:attr:`QPResult.success`).
SUCCESS_STATUSES: frozenset[QPStatus] = frozenset({QPStatus.OPTIMAL, QPStatus.OPTIMAL_INACCURATE})
_SUCCESS = SUCCESS_STATUSES


def _readonly(arr: FloatArray | None) -> FloatArray | None:
    if arr is None:
        return None
    if type(arr) is np.ndarray and arr.dtype == np.float64:
        out = arr.copy()  # the common case, without np.array's argument handling
    else:
        out = np.array(arr, dtype=np.float64, copy=True)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class QPResult:
    """Outcome of one QP solve.

    Attributes
    ----------
    status : QPStatus
        Termination status.
    x : ndarray or None
        Primal solution μ (read-only); None if the backend produced no usable point.
    objective : float
        ``½ x'Wx + v'x`` (QP form) or ``‖W₁x − v₁‖²`` (least-squares form) at ``x``;
        NaN when ``x`` is None.
    iterations : int
        Backend iteration count (active-set changes for DAQP, ADMM steps for OSQP,
        interior-point steps for Clarabel).
    solve_time : float
        Wall-clock seconds measured around the backend call only.
    solver : str
        Registry name of the backend.
    dual_rows : ndarray or None
        Multipliers of the (two-sided) rows ``b_L ≤ Uμ ≤ b_U``, one per row of ``U``:
        > 0 at the upper side, < 0 at the lower side (sign convention in the module
        docstring). Called ``y`` before; note that qpsolvers' ``y`` means the duals of
        equality rows, its ``z`` those of inequality rows.
    dual_bounds : ndarray or None
        Multipliers of the simple bounds ``lb ≤ μ ≤ ub`` (None if the problem has none;
        qpsolvers' ``z_box``). Called ``z`` before.

    Examples
    --------
    >>> res = solve_qp([[2.0]], [-4.0], [[1.0]], [-1.0], [1.0])  # min x² − 4x, |x| ≤ 1
    >>> float(res.x[0]), round(float(res.dual_rows[0]), 9), res.dual_bounds
    (1.0, 2.0, None)
    """

    status: QPStatus
    x: FloatArray | None
    objective: float
    iterations: int
    solve_time: float
    solver: str
    dual_rows: FloatArray | None = None
    dual_bounds: FloatArray | None = None

    @property
    def success(self) -> bool:
        """True when ``x`` is an (approximately) optimal point."""
        return self.status in _SUCCESS

    @property
    def y(self) -> FloatArray | None:
        """Deprecated: :attr:`dual_rows` (qpsolvers' ``y`` would be equality duals)."""
        warnings.warn("QPResult.y is deprecated: use QPResult.dual_rows (the multipliers of "
                      "the rows of U)", DeprecationWarning, stacklevel=2)
        return self.dual_rows

    @property
    def z(self) -> FloatArray | None:
        """Deprecated: :attr:`dual_bounds` (qpsolvers' ``z`` would be inequality duals)."""
        warnings.warn("QPResult.z is deprecated: use QPResult.dual_bounds (the multipliers "
                      "of the simple bounds)", DeprecationWarning, stacklevel=2)
        return self.dual_bounds


class QPData(NamedTuple):
    """The problem (29)–(30) a solver holds now (:meth:`QPSolver.qp_data`): copies.

    ``W`` (n, n), ``v`` (n,), ``U`` (m, n), ``b_L`` and ``b_U`` (m,), as the backend
    has them: where bounds crossed, ``b_L`` is ``min(b_L, b_U)`` (and :meth:`QPSolver.solve`
    reports infeasibility without calling the backend).

    Examples
    --------
    >>> s = make_solver("daqp", W=[[2.0]], v=[-4.0], U=[[1.0]], b_L=[-1.0], b_U=[1.0])
    >>> s.qp_data().b_U.tolist()
    [1.0]
    """

    W: FloatArray
    v: FloatArray
    U: FloatArray
    b_L: FloatArray
    b_U: FloatArray


def lsq_to_qp(W1: ArrayLike, v1: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """Convert ``‖W₁μ − v₁‖²`` (eq. 27) to ``½ μ'Wμ + v'μ`` (eq. 29, ½ convention).

    Parameters
    ----------
    W1 : array_like, shape (k, n)
        Least-squares matrix; full column rank for a strictly convex QP.
    v1 : array_like, shape (k,)
        Least-squares target.

    Returns
    -------
    W : ndarray, shape (n, n)
        ``2 W₁'W₁``.
    v : ndarray, shape (n,)
        ``−2 W₁'v₁``. The dropped constant is ``v₁'v₁``.
    """
    W1m = as_matrix(W1, "W1")
    v1v = as_vector(v1, "v1", W1m.shape[0])
    return 2.0 * (W1m.T @ W1m), -2.0 * (W1m.T @ v1v)


def _bound_vector(value: ArrayLike | None, name: str, length: int, fill: float) -> FloatArray:
    """A bound vector that may hold ±inf but no NaN (None means all ``fill``)."""
    if value is None:
        return np.full(length, fill)
    arr = as_vector(value, name, length, finite=False)
    if np.isnan(arr).any():
        raise ValueError(f"{name} must not contain NaN")
    return arr


def _row_multipliers(
    dual: FloatArray, eq_sign: float, m: int, n: int, has_bounds: bool, eq: np.ndarray,
    lo: np.ndarray, hi: np.ndarray, blo: np.ndarray, bhi: np.ndarray,
) -> tuple[FloatArray, FloatArray | None]:
    """Multipliers ``(y, z)`` in the common convention from a backend's stacked one-sided
    constraints: equality rows ``eq`` (sign ``eq_sign``), then ``U x ≥ b_L`` on ``lo``,
    ``U x ≤ b_U`` on ``hi``, ``x ≥ lb`` on ``blo`` and ``x ≤ ub`` on ``bhi``, in that order,
    with non-negative multipliers of the one-sided blocks."""
    k = np.cumsum([0, len(eq), len(lo), len(hi), len(blo), len(bhi)])
    y = np.zeros(m)
    y[eq] = eq_sign * dual[k[0]:k[1]]
    y[lo] -= dual[k[1]:k[2]]
    y[hi] += dual[k[2]:k[3]]
    z = None
    if has_bounds:
        z = np.zeros(n)
        z[blo] -= dual[k[3]:k[4]]
        z[bhi] += dual[k[4]:k[5]]
    return y, z


def _kind_name(kind: type) -> str:
    """How a setting's expected type reads in a message."""
    return {bool: "a bool (True/False)", int: "an integer", float: "a number",
            str: "a string"}.get(kind, f"a {kind.__name__}")


def _value_fits(value: Any, kind: type | None) -> bool:
    """Whether ``value`` is of a setting's ``kind`` (the type of the backend's default).

    ``bool``: a bool; ``int``: an integer (bools included, the C backends store flags
    as integers); ``float``: a real number but not a bool; ``str``: a string; any other
    type (an enum of the backend): an instance of it; None: not checked.
    """
    if kind is None:
        return True
    if kind is bool:
        return isinstance(value, bool | np.bool_)
    if kind is int:
        return isinstance(value, numbers.Integral | np.bool_)
    if kind is float:
        return isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)
    return isinstance(value, kind)


def _kinds_of(defaults: Mapping[str, Any]) -> dict[str, type | None]:
    """Setting name → the type its values must have, from the backend's default values
    (lists and other containers: None, left to the backend)."""
    kinds: dict[str, type | None] = {}
    for key, default in defaults.items():
        kind: type | None = type(default)
        if kind in (list, tuple, dict, type(None)):
            kind = None
        kinds[key] = kind
    return kinds


@functools.cache
def _accepted_settings(cls: type[QPSolver]) -> dict[str, type | None]:
    """:meth:`QPSolver.accepted_settings`, read from the backend package once per class."""
    return {**cls._backend_settings(), **cls.ADAPTER_SETTINGS}


class QPSolver(ABC):
    """Persistent dense QP solver: set up once, then ``update`` and ``solve``.

    Parameters
    ----------
    W : array_like, shape (n, n)
        Symmetric positive definite Hessian (½ convention).
    v : array_like, shape (n,)
        Linear cost.
    U : array_like, shape (m, n), optional
        Constraint matrix; omitted means no general constraints (m = 0).
    b_L, b_U : array_like, shape (m,), optional
        Row bounds, entries may be ∓inf; omitted means −inf / +inf.
    lb, ub : array_like, shape (n,), optional
        Simple bounds on μ. If either is given the problem carries n bound rows
        (the missing side is ∓inf); whether bounds exist is fixed at set-up.
    **settings
        Backend settings passed through (e.g. ``iter_limit`` for DAQP, ``eps_abs``
        for OSQP, ``max_iter`` for Clarabel). Checked here, at set-up
        (:meth:`check_settings`): an unknown name raises ValueError, a value of the
        wrong type TypeError, both naming the backend and listing the accepted names
        (:meth:`accepted_settings`); ``update`` and ``solve`` check nothing.

    Notes
    -----
    The dimensions ``n``, ``m`` and the presence of simple bounds are fixed at
    construction; ``update`` copies new data into buffers allocated here, so a
    control-loop iteration allocates nothing of size ``m × n``.
    """

    name: ClassVar[str] = ""
    #: Settings the adapter reads itself (not passed to the backend): name → type.
    ADAPTER_SETTINGS: ClassVar[dict[str, type]] = {}
    #: Earlier names of settings the backend renamed: old → new (named in the error).
    _RENAMED_SETTINGS: ClassVar[dict[str, str]] = {}
    #: Settings that take one of a few values: name → the values.
    _SETTING_CHOICES: ClassVar[dict[str, tuple[Any, ...]]] = {}

    @classmethod
    def _backend_settings(cls) -> dict[str, type | None]:
        """The backend's own settings: name → type of the values (None: not checked)."""
        return {}

    @classmethod
    def _setting_choices(cls) -> tuple[dict[str, tuple[Any, ...]], str]:
        """The settings that take one of a few values (this installation's), and a note
        for the error message (why some values are not among them)."""
        return cls._SETTING_CHOICES, ""

    @classmethod
    def accepted_settings(cls) -> dict[str, type | None]:
        """Every setting this backend takes: name → the type of its values (None: not
        checked here). Read from the backend package (imported on the first call).

        Examples
        --------
        >>> SOLVERS["daqp"].accepted_settings()["iter_limit"]
        <class 'int'>
        >>> SOLVERS["quadprog"].accepted_settings()
        {}
        """
        return dict(_accepted_settings(cls))

    @classmethod
    def check_settings(cls, settings: Mapping[str, Any]) -> dict[str, Any]:
        """``settings`` as a new dict, once every name is known and every value of its type.

        Raises
        ------
        ValueError
            If a name is not a setting of this backend: the message names the backend,
            the unknown names and the accepted ones.
        TypeError
            If a value has the wrong type (e.g. a string for an iteration limit).

        Examples
        --------
        >>> SOLVERS["daqp"].check_settings({"iter_limit": 100})
        {'iter_limit': 100}
        >>> SOLVERS["daqp"].check_settings({"max_iter": 100})
        Traceback (most recent call last):
        ...
        ValueError: QP solver 'daqp': unknown setting 'max_iter'; accepted: ...
        """
        if not isinstance(settings, Mapping):
            raise TypeError(f"QP solver {cls.name!r}: settings must be a mapping of setting "
                            f"names to values, got {type(settings).__name__} {settings!r}")
        out = dict(settings)
        if not out:
            return out
        accepted = cls.accepted_settings()
        unknown = [key for key in out if key not in accepted]
        if unknown:
            names = ", ".join(repr(k) for k in unknown)
            hints = "".join(f" ({cls.name} renamed {k!r} to {cls._RENAMED_SETTINGS[k]!r})"
                            for k in unknown if k in cls._RENAMED_SETTINGS)
            listed = ", ".join(sorted(accepted)) if accepted else (
                f"none ({cls.name} takes no settings)")
            raise ValueError(f"QP solver {cls.name!r}: unknown setting"
                             f"{'s' if len(unknown) > 1 else ''} {names}{hints}; "
                             f"accepted: {listed}")
        all_choices, note = cls._setting_choices()
        for key, value in out.items():
            choices = all_choices.get(key)
            if choices is not None:
                if not any(value is c or (isinstance(value, str) and value == c)
                           for c in choices):
                    raise ValueError(f"QP solver {cls.name!r}: setting {key!r} must be one of "
                                     f"{', '.join(repr(c) for c in choices)}, got {value!r}"
                                     f"{note}")
                continue
            kind = accepted[key]
            if not _value_fits(value, kind):
                assert kind is not None
                raise TypeError(f"QP solver {cls.name!r}: setting {key!r} must be "
                                f"{_kind_name(kind)}, got {value!r} "
                                f"({type(value).__name__})")
        return out

    def __init__(
        self,
        W: ArrayLike,
        v: ArrayLike,
        U: ArrayLike | None = None,
        b_L: ArrayLike | None = None,
        b_U: ArrayLike | None = None,
        lb: ArrayLike | None = None,
        ub: ArrayLike | None = None,
        **settings: Any,
    ) -> None:
        Wm = as_matrix(W, "W", None, None)
        n = Wm.shape[0]
        if Wm.shape != (n, n) or n == 0:
            raise ValueError(f"W must be a non-empty square matrix, got shape {Wm.shape}")
        self._n = n
        self._W = np.array(Wm, dtype=np.float64, order="C", copy=True)
        self._v = np.array(as_vector(v, "v", n), copy=True)
        Um = np.zeros((0, n)) if U is None else as_matrix(U, "U", None, n)
        self._m = Um.shape[0]
        self._U = np.array(Um, dtype=np.float64, order="C", copy=True)
        self._bL = np.array(_bound_vector(b_L, "b_L", self._m, -np.inf), copy=True)
        self._bU = np.array(_bound_vector(b_U, "b_U", self._m, np.inf), copy=True)
        self._has_bounds = lb is not None or ub is not None
        self._lb = np.array(_bound_vector(lb, "lb", n, -np.inf), copy=True)
        self._ub = np.array(_bound_vector(ub, "ub", n, np.inf), copy=True)
        # Least-squares bookkeeping: the constant ‖v₁‖² of eq. (27), and W₁, v₁ kept so
        # that update_lsq can change either alone.
        self._obj_const = 0.0
        self._W1: FloatArray | None = None
        self._v1: FloatArray | None = None
        self._settings = self.check_settings(settings)
        self._crossed = False
        self._sanitise_bounds()
        self._setup()

    # ------------------------------------------------------------------ public API
    @classmethod
    def from_lsq(
        cls,
        W1: ArrayLike,
        v1: ArrayLike,
        U: ArrayLike | None = None,
        b_L: ArrayLike | None = None,
        b_U: ArrayLike | None = None,
        lb: ArrayLike | None = None,
        ub: ArrayLike | None = None,
        **settings: Any,
    ) -> QPSolver:
        """Set up from the least-squares form (27)–(28) instead of (29)–(30).

        The objective reported by :meth:`solve` is then ``‖W₁μ − v₁‖²``. Backends that
        can use the factor directly (quadprog's ``factorized`` mode) do; the others
        convert with :func:`lsq_to_qp`.
        """
        W1m = as_matrix(W1, "W1")
        v1v = as_vector(v1, "v1", W1m.shape[0])
        W, v = lsq_to_qp(W1m, v1v)
        solver = cls(W, v, U, b_L, b_U, lb, ub, **settings)
        solver._W1 = np.array(W1m, copy=True)
        solver._v1 = np.array(v1v, copy=True)
        solver._obj_const = float(v1v @ v1v)
        solver._lsq_factor_changed()
        return solver

    @property
    def n_variables(self) -> int:
        """Number of decision variables n."""
        return self._n

    @property
    def n_constraints(self) -> int:
        """Number of rows m of U (simple bounds not counted)."""
        return self._m

    @property
    def has_bounds(self) -> bool:
        """Whether the problem carries simple bounds lb ≤ μ ≤ ub."""
        return self._has_bounds

    def qp_data(self) -> QPData:
        """The current ``W, v, U, b_L, b_U`` (copies; for inspection, e.g. a reference solve)."""
        return QPData(self._W.copy(), self._v.copy(), self._U.copy(), self._bL.copy(),
                      self._bU.copy())

    def update(
        self,
        *,
        W: ArrayLike | None = None,
        v: ArrayLike | None = None,
        U: ArrayLike | None = None,
        b_L: ArrayLike | None = None,
        b_U: ArrayLike | None = None,
        lb: ArrayLike | None = None,
        ub: ArrayLike | None = None,
    ) -> None:
        """Replace the given parts of the problem; the rest and the warm start stay.

        Shapes must match the set-up dimensions. Updating ``lb``/``ub`` on a problem
        set up without simple bounds raises.
        """
        n, m = self._n, self._m
        if (lb is not None or ub is not None) and not self._has_bounds:
            raise ValueError("lb/ub cannot be updated: the solver was set up without bounds")
        self.update_unchecked(
            W=None if W is None else as_matrix(W, "W", n, n),
            v=None if v is None else as_vector(v, "v", n),
            b_L=None if b_L is None else _bound_vector(b_L, "b_L", m, -np.inf),
            b_U=None if b_U is None else _bound_vector(b_U, "b_U", m, np.inf),
            U=None if U is None else as_matrix(U, "U", m, n),
            lb=None if lb is None else _bound_vector(lb, "lb", n, -np.inf),
            ub=None if ub is None else _bound_vector(ub, "ub", n, np.inf),
        )

    def update_unchecked(
        self,
        W: FloatArray | None = None,
        v: FloatArray | None = None,
        b_L: FloatArray | None = None,
        b_U: FloatArray | None = None,
        U: FloatArray | None = None,
        lb: FloatArray | None = None,
        ub: FloatArray | None = None,
    ) -> None:
        """:meth:`update` without argument checks, for callers that validated once.

        The hot path of a control loop (the LBMPC controller's per-step update): the
        arrays must be float64 with the set-up shapes, finite (``W``, ``v``, ``U``) or
        NaN-free (bounds; ``lb``/``ub`` only on a solver set up with them); nothing is
        checked here (wrong data give wrong answers or a backend error, not a
        ValueError). Copied into the buffers, crossed bounds recorded, one backend
        update.

        Examples
        --------
        >>> s = make_solver("daqp", W=[[2.0]], v=[0.0], U=[[1.0]], b_L=[-1.0], b_U=[1.0])
        >>> s.update_unchecked(v=np.array([-4.0]))
        >>> float(s.solve().x[0])
        1.0
        """
        changed: set[str] = set()
        for name, value, buf in (("W", W, self._W), ("v", v, self._v), ("U", U, self._U),
                                 ("b_L", b_L, self._bL), ("b_U", b_U, self._bU),
                                 ("lb", lb, self._lb), ("ub", ub, self._ub)):
            if value is not None:
                np.copyto(buf, value)
                changed.add(name)
        if changed & {"b_L", "b_U", "lb", "ub"}:
            self._sanitise_bounds()
        if changed:
            self._update(changed)

    def update_lsq_unchecked(
        self,
        W1: FloatArray | None = None,
        v1: FloatArray | None = None,
        b_L: FloatArray | None = None,
        b_U: FloatArray | None = None,
        W: FloatArray | None = None,
    ) -> None:
        """:meth:`update_lsq` (plus bounds, in one backend update) without checks.

        A hot path like :meth:`update_unchecked` (same contract on the arrays); needs a
        solver set up with :meth:`from_lsq`. ``W``, if given with ``W1``, is ``2 W₁'W₁``
        computed by the caller (the condensed Hessian); otherwise it is formed from
        ``W₁`` as in :meth:`update_lsq`. ``v = −2 W₁'v₁``.

        Examples
        --------
        >>> s = make_lsq_solver("daqp", W1=[[1.0]], v1=[0.0], U=[[1.0]], b_L=[-1.0],
        ...                     b_U=[1.0])
        >>> s.update_lsq_unchecked(v1=np.array([2.0]))
        >>> float(s.solve().x[0])
        1.0
        """
        W1b, v1b = self._W1, self._v1
        if W1b is None or v1b is None:
            raise ValueError("update_lsq needs a solver set up with from_lsq")
        if W1 is not None:
            np.copyto(W1b, W1)
        if v1 is not None:
            np.copyto(v1b, v1)
        self._obj_const = float(v1b @ v1b)
        if W1 is not None:
            self._lsq_factor_changed()
            if W is None:
                W = 2.0 * (W1b.T @ W1b)
        else:
            W = None
        v = -2.0 * (W1b.T @ v1b) if (W1 is not None or v1 is not None) else None
        self.update_unchecked(W=W, v=v, b_L=b_L, b_U=b_U)

    def _sanitise_bounds(self) -> None:
        """Record crossed bounds (b_L > b_U or lb > ub) and hide them from the backend.

        Crossed bounds make the problem infeasible, which :meth:`solve` reports without
        calling the backend; several backends reject such data at set-up/update time
        instead of reporting infeasibility, so they are given ``b_L := min(b_L, b_U)``,
        which is never solved while the flag is set.
        """
        crossed = bool((self._bL > self._bU).any())
        if self._has_bounds:
            crossed = crossed or bool((self._lb > self._ub).any())
            np.minimum(self._lb, self._ub, out=self._lb)
        np.minimum(self._bL, self._bU, out=self._bL)
        self._crossed = crossed

    def update_lsq(self, *, W1: ArrayLike | None = None, v1: ArrayLike | None = None) -> None:
        """Change ``W₁`` and/or ``v₁`` of a solver set up with :meth:`from_lsq`."""
        if self._W1 is None or self._v1 is None:
            raise ValueError("update_lsq needs a solver set up with from_lsq")
        if W1 is not None:
            np.copyto(self._W1, as_matrix(W1, "W1", *self._W1.shape))
        if v1 is not None:
            np.copyto(self._v1, as_vector(v1, "v1", self._v1.shape[0]))
        self._obj_const = float(self._v1 @ self._v1)
        if W1 is not None:
            self._lsq_factor_changed()
            self.update(W=2.0 * (self._W1.T @ self._W1), v=-2.0 * (self._W1.T @ self._v1))
        elif v1 is not None:
            self.update(v=-2.0 * (self._W1.T @ self._v1))

    def solve(self) -> QPResult:
        """Solve the current problem, warm/hot-started from the previous solve."""
        # Crossed bounds are infeasible for every backend; say so without asking one
        # (some raise instead of reporting it).
        if self._crossed:
            return QPResult(QPStatus.INFEASIBLE, None, float("nan"), 0, 0.0, self.name)
        status, x, iters, elapsed, y, z = self._solve()
        if x is not None and not np.isfinite(x).all():
            status, x = QPStatus.NUMERICAL_ERROR, None
        if x is None:
            objective = float("nan")
            y = z = None
            self.reset_warm_start()
        else:
            objective = float(0.5 * (x @ (self._W @ x)) + self._v @ x) + self._obj_const
        return QPResult(
            status=status,
            x=_readonly(x),
            objective=objective,
            iterations=int(iters),
            solve_time=float(elapsed),
            solver=self.name,
            dual_rows=_readonly(y),
            dual_bounds=_readonly(z) if self._has_bounds else None,
        )

    def reset_warm_start(self) -> None:  # noqa: B027 - optional hook, default no-op
        """Forget the previous solution so the next solve starts cold."""

    # ------------------------------------------------------------- backend hooks
    def _lsq_factor_changed(self) -> None:  # noqa: B027
        """Hook called when W₁ changes (backends that use the factor refresh it)."""

    @abstractmethod
    def _setup(self) -> None:
        """Allocate the backend workspace from the buffers."""

    @abstractmethod
    def _update(self, changed: set[str]) -> None:
        """Push the changed buffers (names as in :meth:`update`) to the backend."""

    @abstractmethod
    def _solve(
        self,
    ) -> tuple[QPStatus, FloatArray | None, int, float, FloatArray | None, FloatArray | None]:
        """Return (status, x, iterations, seconds, y, z)."""


# --------------------------------------------------------------------------- DAQP
class DAQPSolver(QPSolver):
    """DAQP (dual active-set, dense): the default, hot-started from the last active set.

    ``daqp.Model`` keeps its working set between solves, and ``Model.update`` without
    ``sense`` keeps it as the starting active set of the next solve: that is the hot
    start. After a failed solve the working set is reset (cold start).

    DAQP works on the least-distance form of the QP: with ``W = R'R`` it solves for
    ``ν = Rμ`` with ``M = U R⁻¹`` and ``R⁻ᵀv``. Without simple bounds (and without
    proximal iterations, ``eps_prox``), this adapter computes that form itself with
    LAPACK (Cholesky, triangular solves) and hands DAQP ``H = I``, ``A = U R⁻¹``,
    ``f = R⁻ᵀv``, mapping the solution back (``μ = R⁻¹ν``; the row multipliers are
    unchanged, the rows being the same constraints). The problem and the hot start are
    the same; the refresh after a change of ``W`` costs much less than DAQP's own
    factorisation (~4× at N = 15). If ``W`` is not positive definite it is passed as
    is, and DAQP reports it.

    The adapter setting ``least_distance=False`` (not passed to DAQP) turns that off:
    DAQP is given ``W``, ``v``, ``U`` and factors ``W`` itself (a reference for the
    least-distance path; :attr:`least_distance` says which form is in use).

    The least-squares form is converted with :func:`lsq_to_qp`: the Python API of
    daqp 0.11 takes only the Hessian, not ``W₁``.

    Examples
    --------
    >>> d = dict(W=[[2.0]], v=[-4.0], U=[[1.0]], b_L=[-1.0], b_U=[1.0])
    >>> make_solver("daqp", **d).least_distance
    True
    >>> raw = make_solver("daqp", least_distance=False, **d)
    >>> raw.least_distance, float(raw.solve().x[0])
    (False, 1.0)
    """

    name = "daqp"
    ADAPTER_SETTINGS: ClassVar[dict[str, type]] = {"least_distance": bool}

    @classmethod
    def _backend_settings(cls) -> dict[str, type | None]:
        import daqp

        return _kinds_of(daqp.Model().settings)

    @property
    def least_distance(self) -> bool:
        """Whether DAQP works on the least-distance form computed by this adapter."""
        return self._R is not None

    def _setup(self) -> None:
        import daqp
        from scipy.linalg.blas import dtrsm
        from scipy.linalg.lapack import dpotrf, dtrtrs

        self._potrf, self._trtrs, self._trsm = dpotrf, dtrtrs, dtrsm
        n, m = self._n, self._m
        nb = n if self._has_bounds else 0
        self._nb = nb
        # DAQP reads simple bounds as the first n entries of bupper/blower. The
        # workspace may point into these arrays, so they live as long as the solver.
        self._bupper = np.empty(nb + m)
        self._blower = np.empty(nb + m)
        self._fill_bounds()
        self._sense0 = np.zeros(nb + m, dtype=np.int32)
        # Least-distance form computed here (see the class docstring).
        wanted = bool(self._settings.pop("least_distance", True))
        self._ldp_ok = wanted and nb == 0 and m > 0 and not self._settings.get("eps_prox")
        self._R: FloatArray | None = None  # Cholesky factor while in that form
        self._eye = np.eye(n)
        self._Ut = np.empty((m, n))  # U R⁻¹ (C order; its transpose is Fortran order)
        self._vt = np.empty(n)  # R⁻ᵀ v
        self._model = daqp.Model()
        if self._settings:
            self._model.settings = dict(self._settings)
        if self._ldp_ok and self._factor():
            flag, _ = self._model.setup(self._eye, self._vt, self._Ut, self._bupper,
                                        self._blower)
        else:
            self._R = None
            flag, _ = self._model.setup(self._W, self._v, self._U, self._bupper,
                                        self._blower)
        if flag < 0:
            raise ValueError(f"daqp setup failed with exit flag {flag}")

    def _factor(self) -> bool:
        """``R`` (upper, ``R'R = W``) and ``U R⁻¹``, ``R⁻ᵀv``; False if W is not PD."""
        R, info = self._potrf(self._W, lower=0, clean=1)
        if info != 0:
            self._R = None
            return False
        self._R = R
        self._transform_U()
        self._transform_v()
        return True

    def _transform_U(self) -> None:
        # X = U R⁻¹  ⇔  Xᵀ = R⁻ᵀ Uᵀ: an in-place left solve on the Fortran view Xᵀ.
        np.copyto(self._Ut, self._U)
        out = self._trsm(1.0, self._R, self._Ut.T, side=0, lower=0, trans_a=1, overwrite_b=1)
        if not np.shares_memory(out, self._Ut):  # pragma: no cover - f2py contract
            np.copyto(self._Ut, out.T)

    def _transform_v(self) -> None:
        self._vt[:] = self._trtrs(self._R, self._v, lower=0, trans=1)[0]

    def _fill_bounds(self) -> None:
        nb = self._nb
        if nb:
            self._bupper[:nb] = self._ub
            self._blower[:nb] = self._lb
        self._bupper[nb:] = self._bU
        self._blower[nb:] = self._bL

    def _update(self, changed: set[str]) -> None:
        kwargs: dict[str, Any] = {}
        if self._ldp_ok:
            was_ldp = self._R is not None
            if "W" in changed:
                if self._factor():
                    if not was_ldp:
                        kwargs["H"] = self._eye
                    kwargs["A"] = self._Ut
                    kwargs["f"] = self._vt
                else:  # not positive definite: DAQP gets (and judges) the QP itself
                    kwargs.update(H=self._W, A=self._U, f=self._v)
            elif self._R is not None:
                if "U" in changed:
                    self._transform_U()
                    kwargs["A"] = self._Ut
                if "v" in changed:
                    self._transform_v()
                    kwargs["f"] = self._vt
            else:
                if "U" in changed:
                    kwargs["A"] = self._U
                if "v" in changed:
                    kwargs["f"] = self._v
        else:
            if "W" in changed:
                kwargs["H"] = self._W
            if "v" in changed:
                kwargs["f"] = self._v
            if "U" in changed:
                kwargs["A"] = self._U
        if changed & {"b_L", "b_U", "lb", "ub"}:
            self._fill_bounds()
            kwargs["bupper"] = self._bupper
            kwargs["blower"] = self._blower
        flag = self._model.update(**kwargs)
        if flag is not None and flag < 0:
            raise ValueError(f"daqp update failed with exit flag {flag}")

    def reset_warm_start(self) -> None:
        """Clear DAQP's working set (all constraints inactive)."""
        self._model.update(sense=self._sense0)

    #: DAQP's exit flags → :class:`QPStatus` (unknown flags: NUMERICAL_ERROR).
    STATUS: ClassVar[dict[int, QPStatus]] = {
        1: QPStatus.OPTIMAL,
        2: QPStatus.OPTIMAL,  # soft-optimal; this module sets no soft constraints
        -1: QPStatus.INFEASIBLE,
        -2: QPStatus.NUMERICAL_ERROR,  # cycling
        -3: QPStatus.UNBOUNDED,
        -4: QPStatus.MAX_ITER,
        -5: QPStatus.NUMERICAL_ERROR,  # non-convex
        -6: QPStatus.NUMERICAL_ERROR,  # over-determined initial working set
        -7: QPStatus.TIME_LIMIT,
    }

    def _solve(
        self,
    ) -> tuple[QPStatus, FloatArray | None, int, float, FloatArray | None, FloatArray | None]:
        t0 = time.perf_counter()
        x, _fval, flag, info = self._model.solve()
        elapsed = time.perf_counter() - t0
        status = self.STATUS.get(int(flag), QPStatus.NUMERICAL_ERROR)
        if status not in _SUCCESS:
            return status, None, int(info["iterations"]), elapsed, None, None
        lam = np.asarray(info["lam"], dtype=np.float64)
        nb = self._nb
        z = lam[:nb] if nb else None
        xv = np.asarray(x, dtype=np.float64)
        if self._R is not None:  # back from ν = Rμ
            xv = self._trtrs(self._R, xv, lower=0)[0]
        return status, xv, int(info["iterations"]), elapsed, lam[nb:], z


# ------------------------------------------------------------------------ quadprog
class QuadprogSolver(QPSolver):
    """quadprog (Goldfarb–Idnani dual active set). No warm start.

    Only finite bound sides become rows of quadprog's ``C'x ≥ b``; rows with
    ``b_L == b_U`` become equalities. The least-squares form uses quadprog's
    ``factorized`` mode: with ``W₁ = QR`` (thin QR), ``W = 2R'R`` and quadprog is given
    ``(√2 R)⁻¹`` instead of factoring ``W`` itself. quadprog has no settings: any
    keyword is refused (:meth:`~QPSolver.check_settings`).
    """

    name = "quadprog"

    def _setup(self) -> None:
        import quadprog

        self._qp_solve: Callable[..., Any] = quadprog.solve_qp
        self._rinv: FloatArray | None = None
        self._pattern: tuple[bytes, ...] | None = None
        self._refresh_rows()

    def _lsq_factor_changed(self) -> None:
        if self._W1 is None:
            return
        R: FloatArray = sla.qr(self._W1, mode="r")[0][: self._W1.shape[1]]
        if R.shape[0] < R.shape[1] or np.min(np.abs(np.diag(R))) <= 1e-12 * max(
            1.0, float(np.max(np.abs(np.diag(R))))
        ):
            self._rinv = None  # rank deficient: fall back to the (regularised) Hessian
            return
        # G = 2 R'R = (√2 R)'(√2 R); quadprog wants the inverse of that factor.
        self._rinv = sla.solve_triangular(np.sqrt(2.0) * R, np.eye(R.shape[1]))

    def _refresh_rows(self) -> None:
        """Rebuild the index sets of finite bound sides (only when they change)."""
        fin_lo = np.isfinite(self._bL)
        fin_hi = np.isfinite(self._bU)
        eq = fin_lo & fin_hi & (self._bL == self._bU)
        b_lo = np.isfinite(self._lb) if self._has_bounds else np.zeros(self._n, bool)
        b_hi = np.isfinite(self._ub) if self._has_bounds else np.zeros(self._n, bool)
        pattern = (eq.tobytes(), fin_lo.tobytes(), fin_hi.tobytes(), b_lo.tobytes(),
                   b_hi.tobytes())
        if pattern == self._pattern:
            return
        self._pattern = pattern
        self._eq = np.flatnonzero(eq)
        self._lo = np.flatnonzero(fin_lo & ~eq)
        self._hi = np.flatnonzero(fin_hi & ~eq)
        self._blo = np.flatnonzero(b_lo)
        self._bhi = np.flatnonzero(b_hi)

    def _update(self, changed: set[str]) -> None:
        if changed & {"b_L", "b_U", "lb", "ub"}:
            self._refresh_rows()

    def _solve(
        self,
    ) -> tuple[QPStatus, FloatArray | None, int, float, FloatArray | None, FloatArray | None]:
        n = self._n
        U = self._U
        eye = np.eye(n)
        # C'x ≥ b with the columns: equalities, U x ≥ b_L, −U x ≥ −b_U, x ≥ lb, −x ≥ −ub.
        C = np.concatenate(
            [U[self._eq].T, U[self._lo].T, -U[self._hi].T, eye[:, self._blo], -eye[:, self._bhi]],
            axis=1,
        )
        b = np.concatenate(
            [self._bL[self._eq], self._bL[self._lo], -self._bU[self._hi], self._lb[self._blo],
             -self._ub[self._bhi]]
        )
        if b.size == 0:
            # quadprog needs at least one column in C: add the vacuous 0'x ≥ −1.
            C = np.zeros((n, 1))
            b = np.array([-1.0])
        factorized = self._rinv is not None
        G = self._rinv if factorized else self._W
        t0 = time.perf_counter()
        try:
            x, _f, _xu, iters, lag, _act = self._qp_solve(
                G, -self._v, C, b, len(self._eq), factorized
            )
        except ValueError as exc:
            elapsed = time.perf_counter() - t0
            text = str(exc).lower()
            status = (QPStatus.INFEASIBLE if "inconsistent" in text
                      else QPStatus.NUMERICAL_ERROR)
            return status, None, 0, elapsed, None, None
        elapsed = time.perf_counter() - t0
        # Back to the common sign convention W x + v + U'y + z = 0.
        y, z = _row_multipliers(np.asarray(lag), -1.0, self._m, n, self._has_bounds,
                                self._eq, self._lo, self._hi, self._blo, self._bhi)
        return QPStatus.OPTIMAL, np.asarray(x), int(iters[0]), elapsed, y, z


# ---------------------------------------------------------------------------- OSQP
def _flush_c_stdio() -> None:
    """Flush the C library's stdout buffer (what OSQP's ``printf`` wrote)."""
    try:
        import ctypes

        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError, TypeError):  # pragma: no cover - no libc to flush
        pass


@contextlib.contextmanager
def _stdout_silenced() -> Iterator[None]:
    """Nothing reaches stdout inside: ``sys.stdout`` is swapped for a sink (OSQP's Python
    binding prints through it) and file descriptor 1 points to ``os.devnull`` (for C-level
    ``printf``); both are restored after."""
    sys.stdout.flush()
    _flush_c_stdio()
    saved = os.dup(1)
    try:
        with open(os.devnull, "wb") as null:
            os.dup2(null.fileno(), 1)
        with contextlib.redirect_stdout(io.StringIO()):
            yield
    finally:
        _flush_c_stdio()  # what the C code buffered goes to os.devnull, not to stdout later
        os.dup2(saved, 1)
        os.close(saved)


class OSQPSolver(QPSolver):
    """OSQP (ADMM, sparse) on the dense data, warm-started from the previous x and y.

    ``P`` and ``A = [U; I]`` are stored with a full (dense) pattern so that any
    update of ``W`` or ``U`` is a value update (``Px``/``Ax``) without a new set-up.
    Default settings are tightened (``eps_abs = eps_rel = 1e-8``) so its answers agree
    with the active-set backends and hold the rows to the controller's feasibility
    tolerance (1e-6): OSQP's criterion lets a row be off by ``eps_abs + eps_rel·‖Ux‖``, and
    at 1e-7 that was 1–2e-6 on the quadrotor's rows (5 % of the steps of its step
    manoeuvre fell back; none at 1e-8, the median step 5 % longer). Pass others as
    keywords. Polishing is off by default:
    OSQP's C library prints "Polishing not needed - no active set detected at optimal
    point" to the process's stdout whenever no constraint is active, whatever
    ``verbose`` says. With ``polishing=True`` the solve runs with file descriptor 1
    redirected to ``os.devnull`` so that nothing is printed (any other thread writing
    to stdout during that solve is silenced too).
    """

    name = "osqp"
    _RENAMED_SETTINGS: ClassVar[dict[str, str]] = {"polish": "polishing",
                                                   "warm_start": "warm_starting"}
    _SETTING_CHOICES: ClassVar[dict[str, tuple[Any, ...]]] = {
        "solver_type": ("direct", "indirect"), "cg_preconditioner": (None, "diagonal")}
    #: The linear-system solvers of OSQP's algebras (osqp.org, "Linear System Solvers"):
    #: the builtin one has QDLDL (direct) only, CUDA the conjugate gradient (indirect).
    _ALGEBRA_SOLVER_TYPES: ClassVar[dict[str, tuple[str, ...]]] = {
        "builtin": ("direct",), "mkl": ("direct", "indirect"), "cuda": ("indirect",)}

    @classmethod
    def _setting_choices(cls) -> tuple[dict[str, tuple[Any, ...]], str]:
        import osqp

        algebra = str(osqp.default_algebra()) if hasattr(osqp, "default_algebra") else ""
        types = cls._ALGEBRA_SOLVER_TYPES.get(algebra)
        if types is None:  # an algebra not listed: OSQP's setup says
            return cls._SETTING_CHOICES, ""
        return ({**cls._SETTING_CHOICES, "solver_type": types},
                f" (OSQP's algebra {algebra!r} has the {' and the '.join(types)} "
                f"linear-system solver{'s' if len(types) > 1 else ''} only)")

    @classmethod
    def _backend_settings(cls) -> dict[str, type | None]:
        import osqp

        ext = osqp.OSQP().ext  # the default algebra's extension, as _setup uses
        defaults = ext.OSQPSettings()
        ext.osqp_set_default_settings(defaults)
        names = [k for k in vars(ext.OSQPSettings) if not k.startswith("_")]
        kinds = _kinds_of({k: getattr(defaults, k) for k in names
                           if not callable(getattr(defaults, k))})
        # The linear-system choices by their Python names (osqp.OSQP.setup maps them to
        # the C fields linsys_solver and cg_precond, which take no Python value).
        kinds.pop("linsys_solver", None)
        kinds.pop("cg_precond", None)
        kinds.update(solver_type=None, cg_preconditioner=None)
        return kinds

    _DEFAULTS: ClassVar[dict[str, Any]] = {
        "verbose": False,
        "eps_abs": 1e-8,
        "eps_rel": 1e-8,
        "polishing": False,
        "max_iter": 20000,
        "warm_starting": True,
    }

    def _setup(self) -> None:
        import osqp
        import scipy.sparse as sp

        n, m = self._n, self._m
        nb = n if self._has_bounds else 0
        self._nb = nb
        # Upper triangle of W, column-major (CSC) order: column j holds rows 0..j.
        cols = np.concatenate([np.full(j + 1, j) for j in range(n)])
        rows = np.concatenate([np.arange(j + 1) for j in range(n)])
        self._p_rows, self._p_cols = rows, cols
        indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))])
        P = sp.csc_matrix((self._W[rows, cols], rows, indptr), shape=(n, n))
        # A = [U; I]: column j holds rows 0..m-1 (U[:, j]) then row m + j (bound).
        per_col = m + (1 if nb else 0)
        a_rows = np.tile(np.arange(per_col), n)
        if nb:
            a_rows = a_rows.reshape(n, per_col)
            a_rows[:, m] = m + np.arange(n)
            a_rows = a_rows.ravel()
        self._ax = np.ones((n, per_col))
        self._ax[:, :m] = self._U.T
        if per_col:
            A = sp.csc_matrix(
                (self._ax.ravel(), a_rows, np.arange(0, n * per_col + 1, per_col)),
                shape=(m + nb, n),
            )
        else:
            # OSQP needs at least one constraint row: add the free row −inf ≤ 0'x ≤ inf.
            A = sp.csc_matrix((1, n))
        self._l = np.full(max(m + nb, 1), -np.inf)
        self._u = np.full(max(m + nb, 1), np.inf)
        self._fill_bounds()
        settings = {**self._DEFAULTS, **self._settings}
        self._osqp = osqp.OSQP()
        self._osqp.setup(P, self._v, A, self._l, self._u, **settings)
        self._osqp_status = osqp.SolverStatus
        self._polishing = bool(settings.get("polishing", False))

    def _fill_bounds(self) -> None:
        m = self._m
        self._l[:m] = self._bL
        self._u[:m] = self._bU
        if self._nb:
            self._l[m:] = self._lb
            self._u[m:] = self._ub

    def _update(self, changed: set[str]) -> None:
        kwargs: dict[str, Any] = {}
        if "v" in changed:
            kwargs["q"] = self._v
        if changed & {"b_L", "b_U", "lb", "ub"}:
            self._fill_bounds()
            kwargs["l"] = self._l
            kwargs["u"] = self._u
        if "W" in changed:
            kwargs["Px"] = self._W[self._p_rows, self._p_cols]
        if "U" in changed:
            self._ax[:, : self._m] = self._U.T
            kwargs["Ax"] = self._ax.ravel()
        self._osqp.update(**kwargs)

    def reset_warm_start(self) -> None:
        """Restart ADMM from x = 0, y = 0."""
        self._osqp.warm_start(x=np.zeros(self._n), y=np.zeros(self._l.shape[0]))

    def _solve(
        self,
    ) -> tuple[QPStatus, FloatArray | None, int, float, FloatArray | None, FloatArray | None]:
        S = self._osqp_status
        t0 = time.perf_counter()
        if self._polishing:
            with _stdout_silenced():
                res = self._osqp.solve(raise_error=False)
        else:
            res = self._osqp.solve(raise_error=False)
        elapsed = time.perf_counter() - t0
        code = res.info.status_val
        mapping = {
            S.OSQP_SOLVED: QPStatus.OPTIMAL,
            S.OSQP_SOLVED_INACCURATE: QPStatus.OPTIMAL_INACCURATE,
            S.OSQP_PRIMAL_INFEASIBLE: QPStatus.INFEASIBLE,
            S.OSQP_PRIMAL_INFEASIBLE_INACCURATE: QPStatus.INFEASIBLE,
            S.OSQP_DUAL_INFEASIBLE: QPStatus.UNBOUNDED,
            S.OSQP_DUAL_INFEASIBLE_INACCURATE: QPStatus.UNBOUNDED,
            S.OSQP_MAX_ITER_REACHED: QPStatus.MAX_ITER,
            S.OSQP_TIME_LIMIT_REACHED: QPStatus.TIME_LIMIT,
        }
        status = mapping.get(S(code), QPStatus.NUMERICAL_ERROR)
        if status not in _SUCCESS:
            return status, None, int(res.info.iter), elapsed, None, None
        y_all = np.asarray(res.y, dtype=np.float64)
        m = self._m
        z = y_all[m : m + self._nb] if self._nb else None
        return status, np.array(res.x, dtype=np.float64), int(res.info.iter), elapsed, \
            y_all[:m], z


# ------------------------------------------------------------------------ Clarabel
class ClarabelSolver(QPSolver):
    """Clarabel (primal-dual interior point): a reference backend, no warm start.

    Interior-point methods do not warm-start, so each ``solve`` builds a fresh Clarabel
    solver from the finite bound sides (``Ax + s = b``, ``s ≥ 0``; equal bounds go to
    the zero cone). Accurate but the slowest per call; use it to cross-check.
    """

    name = "clarabel"

    _DEFAULTS: ClassVar[dict[str, Any]] = {"verbose": False}

    @classmethod
    def _backend_settings(cls) -> dict[str, type | None]:
        import clarabel

        defaults = clarabel.DefaultSettings()
        return _kinds_of({k: getattr(defaults, k) for k in dir(defaults)
                          if not k.startswith("_") and not callable(getattr(defaults, k))})

    def _setup(self) -> None:
        import clarabel
        import scipy.sparse as sp

        self._clarabel = clarabel
        self._sp = sp
        settings = clarabel.DefaultSettings()
        for key, value in {**self._DEFAULTS, **self._settings}.items():
            setattr(settings, key, value)  # names and types checked at construction
        self._cl_settings = settings
        self._status_map = {
            clarabel.SolverStatus.Solved: QPStatus.OPTIMAL,
            clarabel.SolverStatus.AlmostSolved: QPStatus.OPTIMAL_INACCURATE,
            clarabel.SolverStatus.PrimalInfeasible: QPStatus.INFEASIBLE,
            clarabel.SolverStatus.AlmostPrimalInfeasible: QPStatus.INFEASIBLE,
            clarabel.SolverStatus.DualInfeasible: QPStatus.UNBOUNDED,
            clarabel.SolverStatus.AlmostDualInfeasible: QPStatus.UNBOUNDED,
            clarabel.SolverStatus.MaxIterations: QPStatus.MAX_ITER,
            clarabel.SolverStatus.MaxTime: QPStatus.TIME_LIMIT,
        }

    def _update(self, changed: set[str]) -> None:
        """Nothing to push: every solve rebuilds from the buffers."""

    def _solve(
        self,
    ) -> tuple[QPStatus, FloatArray | None, int, float, FloatArray | None, FloatArray | None]:
        sp, cl = self._sp, self._clarabel
        n, m = self._n, self._m
        rows = np.eye(n)
        fin_lo, fin_hi = np.isfinite(self._bL), np.isfinite(self._bU)
        eq = fin_lo & fin_hi & (self._bL == self._bU)
        lo, hi = np.flatnonzero(fin_lo & ~eq), np.flatnonzero(fin_hi & ~eq)
        eqi = np.flatnonzero(eq)
        blocks = [self._U[eqi], -self._U[lo], self._U[hi]]
        rhs = [self._bU[eqi], -self._bL[lo], self._bU[hi]]
        blo = bhi = np.zeros(0, dtype=np.intp)
        if self._has_bounds:
            blo, bhi = np.flatnonzero(np.isfinite(self._lb)), np.flatnonzero(np.isfinite(self._ub))
            blocks += [-rows[blo], rows[bhi]]
            rhs += [-self._lb[blo], self._ub[bhi]]
        A = sp.csc_matrix(np.concatenate(blocks, axis=0)) if sum(len(r) for r in rhs) else \
            sp.csc_matrix((0, n))
        b = np.concatenate(rhs)
        cones = []
        if len(eqi):
            cones.append(cl.ZeroConeT(len(eqi)))
        n_ineq = len(b) - len(eqi)
        if n_ineq:
            cones.append(cl.NonnegativeConeT(n_ineq))
        P = sp.csc_matrix(np.triu(self._W))
        t0 = time.perf_counter()
        solver = cl.DefaultSolver(P, self._v, A, b, cones, self._cl_settings)
        sol = solver.solve()
        elapsed = time.perf_counter() - t0
        status = self._status_map.get(sol.status, QPStatus.NUMERICAL_ERROR)
        if status not in _SUCCESS:
            return status, None, int(sol.iterations), elapsed, None, None
        y, z = _row_multipliers(np.asarray(sol.z, dtype=np.float64), 1.0, m, n,
                                self._has_bounds, eqi, lo, hi, blo, bhi)
        return status, np.array(sol.x, dtype=np.float64), int(sol.iterations), elapsed, y, z


# ------------------------------------------------------------------------ registry
def _build_registry() -> dict[str, type[QPSolver]]:
    """Name → adapter class, for the backends whose package is installed (DAQP first).

    The packages are found, not imported: each adapter imports its package when it is
    first built (importing osqp alone takes ~0.3 s: scipy.sparse, jinja2), so a
    controller on DAQP loads no other backend.
    """
    registry: dict[str, type[QPSolver]] = {}
    for module, cls in (
        ("daqp", DAQPSolver),
        ("quadprog", QuadprogSolver),
        ("osqp", OSQPSolver),
        ("clarabel", ClarabelSolver),
    ):
        try:
            found = importlib.util.find_spec(module) is not None
        except (ImportError, ValueError):
            found = False
        if found:
            registry[cls.name] = cls
    return registry


#: Installed backends, name → adapter class. Built once at import; read-only by convention.
SOLVERS: dict[str, type[QPSolver]] = _build_registry()


def available_solvers() -> tuple[str, ...]:
    """Names of the installed backends, the default first.

    Examples
    --------
    >>> available_solvers()[0] == DEFAULT_SOLVER
    True
    """
    return tuple(SOLVERS)


def _solver_class(name: str) -> type[QPSolver]:
    try:
        return SOLVERS[name]
    except KeyError:
        installed = ", ".join(available_solvers()) or "none"
        raise ValueError(f"unknown QP solver {name!r}; installed: {installed}") from None


def check_solver_settings(name: str, settings: Mapping[str, Any] | None) -> dict[str, Any]:
    """Check the settings of backend ``name`` as its constructor does, without a problem.

    For callers that take settings long before a solver is built (a command line, a
    configuration file): the same errors, up front.

    Returns
    -------
    dict
        The settings (a new dict).

    Raises
    ------
    ValueError
        If ``name`` is not installed, or a setting is not one of the backend's (the
        message names the backend, the setting and the accepted ones).
    TypeError
        If a setting's value has the wrong type.

    Examples
    --------
    >>> check_solver_settings("osqp", {"eps_abs": 1e-6})
    {'eps_abs': 1e-06}
    >>> check_solver_settings("quadprog", {"max_iter": 10})
    Traceback (most recent call last):
    ...
    ValueError: QP solver 'quadprog': unknown setting 'max_iter'; accepted: none (quadprog takes no settings)
    """
    return _solver_class(name).check_settings(settings or {})


def make_solver(
    name: str = DEFAULT_SOLVER,
    *,
    W: ArrayLike,
    v: ArrayLike,
    U: ArrayLike | None = None,
    b_L: ArrayLike | None = None,
    b_U: ArrayLike | None = None,
    lb: ArrayLike | None = None,
    ub: ArrayLike | None = None,
    **settings: Any,
) -> QPSolver:
    """A persistent solver of backend ``name`` set up with the QP form (29)–(30).

    Raises
    ------
    ValueError
        If ``name`` is not installed (the message lists the installed ones), or a
        setting is unknown to the backend (the message lists the accepted ones).
    TypeError
        If a setting's value has the wrong type.
    """
    return _solver_class(name)(W, v, U, b_L, b_U, lb, ub, **settings)


def make_lsq_solver(
    name: str = DEFAULT_SOLVER,
    *,
    W1: ArrayLike,
    v1: ArrayLike,
    U: ArrayLike | None = None,
    b_L: ArrayLike | None = None,
    b_U: ArrayLike | None = None,
    lb: ArrayLike | None = None,
    ub: ArrayLike | None = None,
    **settings: Any,
) -> QPSolver:
    """A persistent solver of backend ``name`` set up with the LSQ form (27)–(28)."""
    return _solver_class(name).from_lsq(W1, v1, U, b_L, b_U, lb, ub, **settings)


def solve_qp(
    W: ArrayLike,
    v: ArrayLike,
    U: ArrayLike | None = None,
    b_L: ArrayLike | None = None,
    b_U: ArrayLike | None = None,
    lb: ArrayLike | None = None,
    ub: ArrayLike | None = None,
    *,
    solver: str = DEFAULT_SOLVER,
    **settings: Any,
) -> QPResult:
    """One-shot solve of (29)–(30) (sets up a solver, solves, discards it)."""
    return make_solver(solver, W=W, v=v, U=U, b_L=b_L, b_U=b_U, lb=lb, ub=ub,
                       **settings).solve()


def solve_lsq(
    W1: ArrayLike,
    v1: ArrayLike,
    U: ArrayLike | None = None,
    b_L: ArrayLike | None = None,
    b_U: ArrayLike | None = None,
    lb: ArrayLike | None = None,
    ub: ArrayLike | None = None,
    *,
    solver: str = DEFAULT_SOLVER,
    **settings: Any,
) -> QPResult:
    """One-shot solve of the least-squares form (27)–(28)."""
    return make_lsq_solver(solver, W1=W1, v1=v1, U=U, b_L=b_L, b_U=b_U, lb=lb, ub=ub,
                           **settings).solve()


@dataclass(frozen=True, eq=False)
class SoftQPResult:
    """Result of :func:`solve_soft_qp`.

    Attributes
    ----------
    result : QPResult
        The solve of the augmented problem (its ``x`` holds μ and the slacks).
    x : ndarray or None
        μ, the minimiser in the original variables (None if the solve failed).
    slack : ndarray or None
        The violation of each soft row (≥ 0; 0 where the row holds).
    """

    result: QPResult
    x: FloatArray | None
    slack: FloatArray | None

    @property
    def success(self) -> bool:
        """Whether the augmented QP was solved."""
        return self.x is not None

    @property
    def max_violation(self) -> float:
        """The largest slack (inf if the solve failed)."""
        if self.slack is None:
            return float("inf")
        return float(self.slack.max()) if self.slack.size else 0.0


def solve_soft_qp(
    W: ArrayLike,
    v: ArrayLike,
    U: ArrayLike,
    b_L: ArrayLike,
    b_U: ArrayLike,
    weights: ArrayLike,
    *,
    penalty: float = 1e4,
    slack_regularisation: float = 1e-6,
    solver: str = DEFAULT_SOLVER,
    **settings: Any,
) -> SoftQPResult:
    """(29)–(30) with the rows of positive weight softened by an exact (L1) penalty.

    Solves::

        min  ½ μ'Wμ + v'μ + Σ_r ρ w_r s_r + ½ σ Σ_r s_r²
        s.t. b_L,r − s_r ≤ U_r μ ≤ b_U,r + s_r,  s_r ≥ 0     (w_r > 0: soft)
             b_L,r ≤ U_r μ ≤ b_U,r                           (w_r = 0: hard)

    with ρ = ``penalty`` and σ = ``slack_regularisation`` (keeps the problem strictly
    convex). For ρ w_r above the rows' multipliers the solution is the one of the hard
    problem whenever that is feasible (exact penalty); otherwise it is the plan that
    violates the soft rows least (weighted), within the hard rows. Used by the
    controller to recover when the hard QP is infeasible.

    Parameters
    ----------
    W, v, U, b_L, b_U : array_like
        The QP (29)–(30) (bounds may be ±inf).
    weights : array_like, shape (rows,)
        ``w_r ≥ 0`` per row; 0 keeps the row hard.
    penalty, slack_regularisation : float
        ρ > 0, σ > 0.
    solver : str
        Backend for the augmented QP.
    """
    Wm = as_matrix(W, "W")
    nv = Wm.shape[0]
    Um = as_matrix(U, "U", None, nv)
    r = Um.shape[0]
    vv = as_vector(v, "v", nv)
    bl = as_vector(b_L, "b_L", r, finite=False)
    bu = as_vector(b_U, "b_U", r, finite=False)
    w = as_vector(weights, "weights", r)
    if np.any(w < 0):
        raise ValueError("weights must be >= 0")
    rho = float(penalty)
    sig = float(slack_regularisation)
    if not (rho > 0 and sig > 0 and np.isfinite(rho) and np.isfinite(sig)):
        raise ValueError("penalty and slack_regularisation must be finite and > 0")
    soft = np.flatnonzero(w > 0)
    ns = soft.size
    Wa = np.zeros((nv + ns, nv + ns))
    Wa[:nv, :nv] = Wm
    Wa[nv:, nv:] = sig * np.eye(ns)
    va = np.concatenate([vv, rho * w[soft]])
    hard = np.flatnonzero(w == 0)
    blocks, lows, ups = [], [], []
    if hard.size:
        blocks.append(np.hstack([Um[hard], np.zeros((hard.size, ns))]))
        lows.append(bl[hard])
        ups.append(bu[hard])
    if ns:
        E = np.eye(ns)
        has_lo = np.isfinite(bl[soft])
        has_hi = np.isfinite(bu[soft])
        # U_r μ + s_r ≥ b_L,r  and  U_r μ − s_r ≤ b_U,r (one slack serves both sides).
        blocks.append(np.hstack([Um[soft][has_lo], E[has_lo]]))
        lows.append(bl[soft][has_lo])
        ups.append(np.full(int(has_lo.sum()), np.inf))
        blocks.append(np.hstack([Um[soft][has_hi], -E[has_hi]]))
        lows.append(np.full(int(has_hi.sum()), -np.inf))
        ups.append(bu[soft][has_hi])
    Ua = np.vstack(blocks) if blocks else np.zeros((0, nv + ns))
    lb = np.concatenate([np.full(nv, -np.inf), np.zeros(ns)])
    res = solve_qp(Wa, va, Ua, np.concatenate(lows) if lows else np.zeros(0),
                   np.concatenate(ups) if ups else np.zeros(0), lb=lb, solver=solver,
                   **settings)
    if not res.success or res.x is None:
        return SoftQPResult(res, None, None)
    x = np.array(res.x[:nv])
    slack = np.zeros(r)
    slack[soft] = np.maximum(np.asarray(res.x[nv:]), 0.0)
    return SoftQPResult(res, x, slack)

"""Convex polytopes in H-representation and the set operations LBMPC needs (paper III-B).

A :class:`Polytope` is the set ``{x : F x ≤ h}`` of eq. (1). It is a frozen value:
its arrays are copied and made read-only. Every operation returns a new polytope.

Besides polytopes there are two support-function sets, :class:`Box` and
:class:`Zonotope`, whose support functions are closed-form; they are what the
disturbance set ``D`` usually is, and they make Pontryagin differences
(``P ⊖ Q``, paper III-B) LP-free.

All linear programmes go through :func:`scipy.optimize.linprog` with
``method="highs"``, except where many LPs share their rows (redundancy removal, the Ω
recursion of :mod:`lbmpc.invariant`): those run on one warm-started HiGHS model
(:class:`IncrementalLP`); a box (one non-zero per row) gets its emptiness and bounding box
without any. :mod:`scipy.optimize`, :mod:`scipy.spatial` and :mod:`highspy` are imported
on first use, not with this module.

Exactness
---------
* Intersection, Cartesian product, pre-image, translation, scaling, Pontryagin
  difference (by support functions) and redundancy removal are exact.
* The linear map ``T·P`` is exact when ``T`` is invertible or injective (full
  column rank). For a rank-deficient ``T`` (a projection) it is exact when the image
  has dimension ≤ 2 (by support-function LPs) or when ``P`` has few enough
  dimensions to enumerate its vertices; otherwise it raises.
* The Minkowski sum of polytopes is NP-hard in general (paper III-B, ref. [34]). It is
  computed exactly by vertex enumeration and a convex hull, only in low dimension
  (``dim ≤ 6`` by default) and only for full-dimensional results; for higher
  dimension use support functions (``h_{P⊕Q} = h_P + h_Q``), which is how the tube
  tightenings of :mod:`lbmpc.invariant` are computed.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from lbmpc._validation import (
    FloatArray,
    as_array,
    as_matrix,
    as_vector,
    check_positive,
    frozen_array,
)

__all__ = [
    "Box",
    "ConvexSet",
    "EmptySetError",
    "IncrementalLP",
    "Polytope",
    "UnboundedSetError",
    "Zonotope",
    "as_convex_set",
    "as_polytope",
    "lp_max",
    "support",
]

#: Default absolute tolerance on constraint values (membership, redundancy, inclusion).
TOL = 1e-9

# Imported on first use (scipy.optimize ~0.2 s with scipy.sparse and scipy.spatial, highspy
# ~0.02 s): building a controller calls no linprog, so it does not load scipy.optimize.
_NOT_LOADED: Any = object()
#: :mod:`highspy` (one warm-started HiGHS model for many LPs, :class:`IncrementalLP`), or
#: None where it is not installed (IncrementalLP then solves by linprog).
_highspy: Any = _NOT_LOADED


def _highs() -> Any:
    """:mod:`highspy`, imported on first use; None without it."""
    global _highspy
    if _highspy is _NOT_LOADED:
        try:
            import highspy as module
        except ImportError:  # pragma: no cover - then IncrementalLP solves by linprog
            module = None  # type: ignore[assignment]
        _highspy = module
    return _highspy


def _linprog(*args: Any, **kwargs: Any) -> Any:
    """:func:`scipy.optimize.linprog`, imported on first use."""
    from scipy.optimize import linprog

    return linprog(*args, **kwargs)


class EmptySetError(ValueError):
    """Raised when an operation needs a non-empty set and got an empty one.

    Examples
    --------
    >>> try:
    ...     Box([1.0], [0.0])
    ... except EmptySetError as exc:
    ...     print(type(exc).__name__)
    EmptySetError
    """


class UnboundedSetError(ValueError):
    """Raised when an operation needs a bounded set and got an unbounded one."""


def _directions(directions: ArrayLike, dim: int) -> tuple[FloatArray, bool]:
    """Return directions as a (k, dim) array and whether a single vector was given."""
    d = as_array(directions, "directions")
    if d.ndim == 1:
        return as_vector(d, "direction", dim)[None, :], True
    return as_matrix(d, "directions", None, dim), False


@runtime_checkable
class ConvexSet(Protocol):
    """A compact convex set known through its support function."""

    @property
    def dim(self) -> int:
        """Ambient dimension."""
        ...

    def support(self, directions: ArrayLike) -> FloatArray | float:
        """Support function ``h(d) = max_{x in set} d·x``."""
        ...


def support(S: ConvexSet, directions: ArrayLike) -> FloatArray:
    """Support function of ``S`` for each row of ``directions``, always as an array."""
    d, _ = _directions(directions, S.dim)
    return np.atleast_1d(np.asarray(S.support(d), dtype=np.float64))


# --------------------------------------------------------------------------- LP helper


def lp_max(
    c: FloatArray, F: FloatArray, h: FloatArray
) -> tuple[str, float, FloatArray | None]:
    """Maximise ``c·x`` over ``{F x ≤ h}``; return (status, value, argmax).

    status is ``"optimal"``, ``"unbounded"`` or ``"infeasible"`` (one scipy ``linprog``
    call with HiGHS; :class:`IncrementalLP` for many LPs over nearly the same rows).

    Examples
    --------
    >>> st, val, x = lp_max(np.array([1.0, 1.0]), np.vstack([np.eye(2), -np.eye(2)]), np.ones(4))
    >>> st, round(val, 9)
    ('optimal', 2.0)
    """
    n = c.size
    if F.shape[0] == 0:
        if np.all(c == 0):
            return "optimal", 0.0, np.zeros(n)
        return "unbounded", np.inf, None
    res = _linprog(-c, A_ub=F, b_ub=h, bounds=(None, None), method="highs")
    if res.status == 0:
        return "optimal", float(-res.fun), np.asarray(res.x, dtype=np.float64)
    if res.status in (2, 3):
        # HiGHS can report either for an infeasible-or-unbounded model: settle it
        # with a pure feasibility problem.
        feas = _linprog(np.zeros(n), A_ub=F, b_ub=h, bounds=(None, None), method="highs")
        if feas.status == 2:
            return "infeasible", -np.inf, None
        if feas.status == 0:
            return "unbounded", np.inf, None
    raise RuntimeError(f"linprog (HiGHS) failed: status {res.status}, {res.message}")


class IncrementalLP:
    """``max c·x`` over ``{F x ≤ h}`` for many ``c`` and a changing row set, on one HiGHS model.

    The Ω recursion and redundancy removal solve thousands of LPs over nearly the same
    rows. :func:`lp_max` builds a new model each time (``linprog``: checks, presolve, a
    cold start); here rows are added to one model, right-hand sides changed in place,
    and each solve starts from the previous optimal basis (presolve off), which takes a
    few simplex iterations. Without :mod:`highspy` every solve falls back to
    :func:`lp_max` on the same rows, with the same results.

    Results are those of :func:`lp_max`: status ``"optimal"``, ``"unbounded"`` or
    ``"infeasible"``, the value and a maximiser. A solve HiGHS does not finish (a
    numerical failure, an unexpected status) is repeated by :func:`lp_max`.

    Parameters
    ----------
    dim : int
        Number of variables ``n``.
    use_highspy : bool
        False forces the :func:`lp_max` path (for tests).
    """

    def __init__(self, dim: int, *, use_highspy: bool = True) -> None:
        self.dim = int(dim)
        self._F = np.zeros((0, self.dim))
        self._h = np.zeros(0)
        self._n = 0
        self._cols = np.arange(self.dim, dtype=np.int32)
        self._hs: Any = None
        mod = _highs() if use_highspy else None
        self._mod: Any = mod
        if mod is not None:
            hs = mod.Highs()
            hs.setOptionValue("output_flag", False)
            hs.setOptionValue("presolve", "off")
            inf = mod.kHighsInf
            hs.addVars(self.dim, np.full(self.dim, -inf), np.full(self.dim, inf))
            hs.changeObjectiveSense(mod.ObjSense.kMaximize)
            self._hs = hs

    @property
    def n_rows(self) -> int:
        """Number of rows held (including relaxed ones)."""
        return self._n

    @property
    def F(self) -> FloatArray:
        """The rows (a view)."""
        return self._F[: self._n]

    @property
    def h(self) -> FloatArray:
        """The right-hand sides (a view; ``+inf`` for a relaxed row)."""
        return self._h[: self._n]

    def add_rows(self, F: FloatArray, h: FloatArray) -> None:
        """Append the rows ``F x ≤ h``."""
        F = np.ascontiguousarray(F, dtype=np.float64).reshape(-1, self.dim)
        h = np.ascontiguousarray(h, dtype=np.float64).reshape(-1)
        k = F.shape[0]
        if k == 0:
            return
        if self._n + k > self._F.shape[0]:
            cap = max(2 * self._F.shape[0], self._n + k, 16)
            F_new = np.zeros((cap, self.dim))
            h_new = np.zeros(cap)
            F_new[: self._n], h_new[: self._n] = self.F, self.h
            self._F, self._h = F_new, h_new
        self._F[self._n : self._n + k] = F
        self._h[self._n : self._n + k] = h
        self._n += k
        if self._hs is not None:
            nz = F != 0.0
            starts = np.concatenate([[0], np.cumsum(nz.sum(axis=1))[:-1]]).astype(np.int32)
            idx = np.nonzero(nz)[1].astype(np.int32)
            inf = self._mod.kHighsInf
            self._hs.addRows(k, np.full(k, -inf), np.where(np.isfinite(h), h, inf),
                             int(idx.size), starts, idx, F[nz])

    def set_rhs(self, i: int, value: float) -> None:
        """Set ``h_i`` (``+inf`` relaxes the row, i.e. removes it)."""
        self._h[i] = value
        if self._hs is not None:
            inf = self._mod.kHighsInf
            self._hs.changeRowBounds(int(i), -inf, float(value) if np.isfinite(value) else inf)

    def maximize(self, c: FloatArray) -> tuple[str, float, FloatArray | None]:
        """``max c·x`` over the current rows, as :func:`lp_max`."""
        c = np.asarray(c, dtype=np.float64)
        if self._hs is None or self._n == 0:
            return self._fallback(c)
        hs = self._hs
        hs.changeColsCost(self.dim, self._cols, c)
        if hs.run() != self._mod.HighsStatus.kOk:
            return self._fallback(c)
        ms = hs.getModelStatus()
        MS = self._mod.HighsModelStatus
        if ms == MS.kOptimal:
            x = np.array(hs.getSolution().col_value, dtype=np.float64)
            return "optimal", float(hs.getInfo().objective_function_value), x
        if ms == MS.kInfeasible:
            return "infeasible", -np.inf, None
        if ms == MS.kUnbounded:
            return "unbounded", np.inf, None
        return self._fallback(c)

    def _fallback(self, c: FloatArray) -> tuple[str, float, FloatArray | None]:
        live = np.isfinite(self.h)
        return lp_max(c, self.F[live], self.h[live])


# --------------------------------------------------------------------------- Box


@dataclass(frozen=True, eq=False)
class Box:
    """The axis-aligned box ``{x : lower ≤ x ≤ upper}``.

    Parameters
    ----------
    lower, upper : array_like, shape (n,)
        Finite bounds with ``lower ≤ upper``.

    Examples
    --------
    >>> B = Box([-1.0, 0.0], [1.0, 2.0])
    >>> B.center, B.half_widths
    (array([0., 1.]), array([1., 1.]))
    >>> B.contains([0.5, 1.5]), B.support([1.0, 1.0])  # h_B(d) = max over B of d'x
    (True, 3.0)
    >>> B.to_polytope().n_rows
    4
    """

    lower: FloatArray
    upper: FloatArray

    def __post_init__(self) -> None:
        lo = as_vector(self.lower, "lower")
        up = as_vector(self.upper, "upper", lo.size)
        if lo.size == 0:
            raise ValueError("a box needs at least one dimension")
        if np.any(lo > up):
            bad = int(np.argmax(lo > up))
            raise EmptySetError(
                f"box is empty: lower[{bad}] = {float(lo[bad]):g} > upper[{bad}] = {float(up[bad]):g}"
            )
        object.__setattr__(self, "lower", frozen_array(lo))
        object.__setattr__(self, "upper", frozen_array(up))

    @classmethod
    def symmetric(cls, half_widths: ArrayLike, center: ArrayLike | None = None) -> Box:
        """Box ``center ± half_widths`` (``center`` defaults to the origin)."""
        w = as_vector(half_widths, "half_widths")
        if np.any(w < 0):
            raise ValueError("half_widths must be non-negative")
        c = np.zeros_like(w) if center is None else as_vector(center, "center", w.size)
        return cls(c - w, c + w)

    @property
    def dim(self) -> int:
        """Ambient dimension."""
        return int(self.lower.size)

    @property
    def center(self) -> FloatArray:
        """Midpoint of the box."""
        return np.asarray(0.5 * (self.lower + self.upper))

    @property
    def half_widths(self) -> FloatArray:
        """Half the side lengths."""
        return np.asarray(0.5 * (self.upper - self.lower))

    def support(self, directions: ArrayLike) -> FloatArray | float:
        """Support function ``c·d + Σ |d_i| w_i`` (closed form)."""
        d, single = _directions(directions, self.dim)
        val = d @ self.center + np.abs(d) @ self.half_widths
        return float(val[0]) if single else np.asarray(val)

    def contains(self, x: ArrayLike, tol: float = TOL) -> bool | np.ndarray:
        """Membership of one point (shape (n,)) or a batch (shape (k, n))."""
        return self.to_polytope().contains(x, tol)

    def vertices(self) -> FloatArray:
        """The ``2**n`` corners (only for ``n ≤ 16``)."""
        if self.dim > 16:
            raise ValueError(f"a box in dimension {self.dim} has too many vertices to list")
        signs = np.array(list(itertools.product((0, 1), repeat=self.dim)), dtype=bool)
        return np.asarray(np.where(signs, self.upper, self.lower))

    def to_polytope(self) -> Polytope:
        """H-representation with ``2n`` rows (upper bounds first, then lower bounds)."""
        return Polytope.from_bounds(self.lower, self.upper)

    def to_zonotope(self) -> Zonotope:
        """The same box as a zonotope with diagonal generators."""
        return Zonotope(self.center, np.diag(self.half_widths))

    def scale(self, alpha: float) -> Box:
        """``alpha · Box`` for ``alpha ≥ 0`` (scaled about the origin)."""
        a = check_positive(alpha, "alpha", strict=False)
        return Box(a * self.lower, a * self.upper)


# --------------------------------------------------------------------------- Zonotope


@dataclass(frozen=True, eq=False)
class Zonotope:
    """The zonotope ``{c + G ξ : ‖ξ‖∞ ≤ 1}``.

    Parameters
    ----------
    center : array_like, shape (n,)
    generators : array_like, shape (n, g)

    Examples
    --------
    >>> Z = Zonotope([0.0, 0.0], [[1.0, 0.5], [0.0, 0.5]])  # a parallelogram
    >>> Z.support([[1.0, 0.0], [0.0, 1.0]])
    array([1.5, 0.5])
    >>> Z.contains([1.2, 0.4]), Z.contains([0.0, 0.6])
    (True, False)
    >>> Z.to_polytope().n_rows
    4
    """

    center: FloatArray
    generators: FloatArray

    def __post_init__(self) -> None:
        c = as_vector(self.center, "center")
        if c.size == 0:
            raise ValueError("a zonotope needs at least one dimension")
        G = as_matrix(self.generators, "generators", c.size, None)
        object.__setattr__(self, "center", frozen_array(c))
        object.__setattr__(self, "generators", frozen_array(G))

    @property
    def dim(self) -> int:
        """Ambient dimension."""
        return int(self.center.size)

    def support(self, directions: ArrayLike) -> FloatArray | float:
        """Support function ``c·d + Σ_j |g_j·d|`` (closed form)."""
        d, single = _directions(directions, self.dim)
        val = d @ self.center + np.abs(d @ self.generators).sum(axis=1)
        return float(val[0]) if single else np.asarray(val)

    def linear_map(self, T: ArrayLike) -> Zonotope:
        """``T·Z`` (exact for any ``T``)."""
        Tm = as_matrix(T, "T", None, self.dim)
        return Zonotope(Tm @ self.center, Tm @ self.generators)

    def minkowski_sum(self, other: Zonotope | Box) -> Zonotope:
        """``Z ⊕ W`` (exact: centres add, generators concatenate)."""
        W = other.to_zonotope() if isinstance(other, Box) else other
        if W.dim != self.dim:
            raise ValueError(f"dimension mismatch: {self.dim} and {W.dim}")
        return Zonotope(self.center + W.center, np.hstack([self.generators, W.generators]))

    def vertices(self) -> FloatArray:
        """Candidate vertices ``c + G s`` for all sign vectors (only for ≤ 14 generators).

        The returned points include every vertex; some may be interior points of the
        zonotope (their convex hull is exact).
        """
        g = self.generators.shape[1]
        if g > 14:
            raise ValueError(f"{g} generators give too many sign vectors to enumerate")
        signs = np.array(list(itertools.product((-1.0, 1.0), repeat=g))).reshape(-1, g)
        return np.asarray(self.center + signs @ self.generators.T)

    def to_polytope(self) -> Polytope:
        """Exact H-representation by vertex hull (low dimension, see :meth:`Polytope.from_vertices`)."""
        return Polytope.from_vertices(self.vertices())

    def contains(self, x: ArrayLike, tol: float = TOL) -> bool | np.ndarray:
        """Membership by an LP per point (``x = c + Gξ``, ``‖ξ‖∞ ≤ 1``)."""
        pts = as_array(x, "x")
        single = pts.ndim == 1
        P = as_matrix(pts[None, :] if single else pts, "x", None, self.dim)
        G = self.generators
        g = G.shape[1]
        out = np.empty(P.shape[0], dtype=bool)
        for i, p in enumerate(P):
            if g == 0:
                out[i] = bool(np.all(np.abs(p - self.center) <= tol))
                continue
            # min t s.t. G ξ = p − c, |ξ| ≤ t; member iff t ≤ 1.
            c = np.zeros(g + 1)
            c[-1] = 1.0
            A_eq = np.hstack([G, np.zeros((self.dim, 1))])
            A_ub = np.vstack(
                [np.hstack([np.eye(g), -np.ones((g, 1))]), np.hstack([-np.eye(g), -np.ones((g, 1))])]
            )
            res = _linprog(
                c, A_ub=A_ub, b_ub=np.zeros(2 * g), A_eq=A_eq, b_eq=p - self.center,
                bounds=(None, None), method="highs",
            )
            out[i] = bool(res.status == 0 and res.fun <= 1.0 + tol)
        return bool(out[0]) if single else out


# --------------------------------------------------------------------------- Polytope


@dataclass(frozen=True, eq=False)
class Polytope:
    """The polytope ``{x : F x ≤ h}`` of eq. (1).

    Parameters
    ----------
    F : array_like, shape (L, n)
        Constraint normals; ``L`` may be zero (then the set is ``R^n``).
    h : array_like, shape (L,)
        Right-hand sides.

    Notes
    -----
    The arrays are copied and made read-only. The representation is kept as given
    (no normalisation); :meth:`remove_redundant` returns a minimal, row-normalised one.

    Examples
    --------
    The triangle ``x1 + x2 ≤ 1, x1 ≥ 0, x2 ≥ 0``:

    >>> T = Polytope([[1.0, 1.0], [-1.0, 0.0], [0.0, -1.0]], [1.0, 0.0, 0.0])
    >>> T.contains([0.25, 0.25]), T.contains([1.0, 1.0])
    (True, False)
    >>> T.support([1.0, 2.0]), T.is_bounded()
    (2.0, True)
    >>> Polytope.from_bounds([0.0, 0.0], [2.0, 1.0]).intersect(T).n_rows
    7

    """

    F: FloatArray
    h: FloatArray

    def __post_init__(self) -> None:
        F = as_matrix(self.F, "F")
        if F.shape[1] == 0:
            raise ValueError("a polytope needs at least one dimension (F has 0 columns)")
        h = as_vector(self.h, "h", F.shape[0])
        object.__setattr__(self, "F", frozen_array(F))
        object.__setattr__(self, "h", frozen_array(h))

    # ----------------------------------------------------------------- constructors

    @classmethod
    def from_bounds(cls, lower: ArrayLike, upper: ArrayLike) -> Polytope:
        """The box ``lower ≤ x ≤ upper`` as ``2n`` rows: ``x ≤ upper`` then ``−x ≤ −lower``.

        Raises
        ------
        EmptySetError
            If some ``lower[i] > upper[i]``.
        """
        b = Box(as_vector(lower, "lower"), as_vector(upper, "upper"))
        n = b.dim
        return cls(np.vstack([np.eye(n), -np.eye(n)]), np.concatenate([b.upper, -b.lower]))

    @classmethod
    def box(cls, half_widths: ArrayLike, center: ArrayLike | None = None) -> Polytope:
        """The box ``center ± half_widths``."""
        return Box.symmetric(half_widths, center).to_polytope()

    @classmethod
    def unit_box(cls, n: int) -> Polytope:
        """``[-1, 1]^n``."""
        return cls.box(np.ones(int(n)))

    @classmethod
    def simplex(cls, n: int) -> Polytope:
        """The standard simplex ``{x ≥ 0, Σ x ≤ 1}`` in ``R^n``."""
        n = int(n)
        return cls(np.vstack([-np.eye(n), np.ones((1, n))]), np.concatenate([np.zeros(n), [1.0]]))

    @classmethod
    def universe(cls, n: int) -> Polytope:
        """``R^n`` (no rows)."""
        return cls(np.zeros((0, int(n))), np.zeros(0))

    @classmethod
    def empty(cls, n: int) -> Polytope:
        """A canonical empty polytope in ``R^n`` (the single row ``0·x ≤ −1``)."""
        return cls(np.zeros((1, int(n))), np.array([-1.0]))

    @classmethod
    def from_vertices(cls, V: ArrayLike) -> Polytope:
        """Convex hull of points (rows of ``V``), exact, in low dimension.

        Raises
        ------
        ValueError
            If the points do not span a full-dimensional set (the hull would need
            equality constraints, which qhull does not return).
        """
        pts = as_matrix(V, "V")
        n = pts.shape[1]
        if pts.shape[0] == 0:
            raise EmptySetError("from_vertices needs at least one point")
        if n == 1:
            return cls.from_bounds([pts.min()], [pts.max()])
        from scipy.spatial import ConvexHull, QhullError

        try:
            hull = ConvexHull(pts)
        except QhullError as exc:
            raise ValueError(
                "the points are not full-dimensional (or too few); their hull has no "
                f"interior in R^{n}"
            ) from exc
        F = hull.equations[:, :-1]
        h = -hull.equations[:, -1]
        return _dedupe(cls(F, h))

    # ----------------------------------------------------------------- basic properties

    @property
    def dim(self) -> int:
        """Ambient dimension n."""
        return int(self.F.shape[1])

    @property
    def n_rows(self) -> int:
        """Number of inequalities L."""
        return int(self.F.shape[0])

    def __repr__(self) -> str:
        return f"Polytope(dim={self.dim}, rows={self.n_rows})"

    def contains(self, x: ArrayLike, tol: float = TOL) -> bool | np.ndarray:
        """Membership ``F x ≤ h + tol`` for one point (n,) or a batch (k, n).

        Returns
        -------
        bool or ndarray of bool, shape (k,)
        """
        pts = as_array(x, "x")
        if pts.ndim == 1:
            p = as_vector(pts, "x", self.dim)
            return bool(np.all(self.F @ p <= self.h + tol))
        P = as_matrix(pts, "x", None, self.dim)
        return np.asarray(np.all(self.h + tol >= P @ self.F.T, axis=1))

    def is_empty(self) -> bool:
        """True if no point satisfies ``F x ≤ h`` (one LP).

        No LP when a point of the set is at hand: the origin, or for a box (one non-zero
        per row) the middle of its per-coordinate bounds, checked against every row.
        """
        if self.n_rows == 0:
            return False
        F, h = np.asarray(self.F), np.asarray(self.h)
        if _has_witness(F, h):
            return False
        status, _, _ = lp_max(np.zeros(self.dim), F, h)
        return status == "infeasible"

    def is_bounded(self) -> bool:
        """True if the set is bounded (the empty set counts as bounded).

        A non-empty ``{F x ≤ h}`` is bounded iff its recession cone ``{d : F d ≤ 0}``
        is ``{0}``, i.e. iff ``F`` has rank n and some ``y > 0`` has ``F'y = 0``
        (Gordan's alternative); that is one LP.
        """
        if self.is_empty():
            return True
        if self.n_rows == 0 or np.linalg.matrix_rank(self.F) < self.dim:
            return False
        L = self.n_rows
        res = _linprog(
            np.zeros(L), A_eq=self.F.T, b_eq=np.zeros(self.dim), bounds=[(1.0, None)] * L,
            method="highs",
        )
        return bool(res.status == 0)

    def _require_nonempty(self, what: str) -> None:
        if self.is_empty():
            raise EmptySetError(f"{what} needs a non-empty polytope")

    def chebyshev_center(self) -> tuple[FloatArray, float]:
        """Centre and radius of the largest Euclidean ball inside the polytope.

        Returns
        -------
        center : ndarray, shape (n,)
        radius : float
            Zero for a non-empty polytope without interior.

        Raises
        ------
        EmptySetError
            If the polytope is empty.
        UnboundedSetError
            If balls of any radius fit.
        """
        n = self.dim
        norms = np.linalg.norm(self.F, axis=1)
        # max r  s.t.  F x + ‖F_i‖ r ≤ h,  r ≥ 0
        A = np.hstack([self.F, norms[:, None]])
        c = np.zeros(n + 1)
        c[-1] = -1.0
        bounds = [(None, None)] * n + [(0.0, None)]
        res = _linprog(c, A_ub=A, b_ub=self.h, bounds=bounds, method="highs")
        if res.status == 0:
            return np.asarray(res.x[:n]), float(res.x[-1])
        if self.is_empty():
            raise EmptySetError("chebyshev_center needs a non-empty polytope")
        raise UnboundedSetError("the polytope contains balls of any radius")

    def support(self, directions: ArrayLike) -> FloatArray | float:
        """Support function ``h_P(d) = max_{x∈P} d·x`` (one LP per direction).

        Returns ``+inf`` for a direction in which the polytope is unbounded.

        Raises
        ------
        EmptySetError
            If the polytope is empty.
        """
        d, single = _directions(directions, self.dim)
        out = np.empty(d.shape[0])
        F, h = np.asarray(self.F), np.asarray(self.h)
        for i, di in enumerate(d):
            status, val, _ = lp_max(di, F, h)
            if status == "infeasible":
                raise EmptySetError("the support function of an empty polytope is undefined")
            out[i] = val
        return float(out[0]) if single else out

    def support_point(self, direction: ArrayLike) -> FloatArray:
        """A maximiser of ``d·x`` over the polytope."""
        d = as_vector(direction, "direction", self.dim)
        status, _, x = lp_max(d, np.asarray(self.F), np.asarray(self.h))
        if status == "infeasible":
            raise EmptySetError("support_point needs a non-empty polytope")
        if status == "unbounded" or x is None:
            raise UnboundedSetError("the polytope is unbounded in this direction")
        return x

    def bounding_box(self) -> Box:
        """The smallest axis-aligned box containing the polytope (2n LPs).

        No LP for a box whose rows are ``±x_j ≤ h_i`` (as :meth:`from_bounds` makes):
        its bounds are the tightest ``±h_i``, the values the LPs return.

        Raises
        ------
        EmptySetError, UnboundedSetError
        """
        box = _unit_box_bounds(np.asarray(self.F), np.asarray(self.h))
        if box is not None:
            return Box(*box)
        eye = np.eye(self.dim)
        up = np.asarray(self.support(eye))
        lo = -np.asarray(self.support(-eye))
        if not (np.all(np.isfinite(up)) and np.all(np.isfinite(lo))):
            raise UnboundedSetError("the polytope is unbounded; it has no bounding box")
        return Box(np.minimum(lo, up), np.maximum(lo, up))

    # ----------------------------------------------------------------- set algebra

    def _check_dim(self, other_dim: int, what: str) -> None:
        if other_dim != self.dim:
            raise ValueError(f"{what}: dimension mismatch, {self.dim} and {other_dim}")

    def intersect(self, other: Polytope) -> Polytope:
        """``P ∩ Q`` (rows stacked, exact)."""
        self._check_dim(other.dim, "intersect")
        return Polytope(np.vstack([self.F, other.F]), np.concatenate([self.h, other.h]))

    def product(self, other: Polytope) -> Polytope:
        """Cartesian product ``P × Q`` in ``R^{n+m}`` (block-diagonal rows, exact)."""
        F = np.zeros((self.n_rows + other.n_rows, self.dim + other.dim))
        F[: self.n_rows, : self.dim] = self.F
        F[self.n_rows :, self.dim :] = other.F
        return Polytope(F, np.concatenate([self.h, other.h]))

    def translate(self, v: ArrayLike) -> Polytope:
        """``P + v`` (exact)."""
        vv = as_vector(v, "v", self.dim)
        return Polytope(self.F, self.h + self.F @ vv)

    def scale(self, alpha: float, center: ArrayLike | None = None) -> Polytope:
        """``c + α (P − c)`` for ``α > 0`` (``c`` defaults to the origin); exact."""
        a = check_positive(alpha, "alpha")
        c = np.zeros(self.dim) if center is None else as_vector(center, "center", self.dim)
        Fc = self.F @ c
        return Polytope(self.F, Fc + a * (self.h - Fc))

    def preimage(self, T: ArrayLike, b: ArrayLike | None = None) -> Polytope:
        """``{x : T x + b ∈ P}`` for ``T`` of shape (n, k) (exact, any ``T``)."""
        Tm = as_matrix(T, "T", self.dim, None)
        bb = np.zeros(self.dim) if b is None else as_vector(b, "b", self.dim)
        return Polytope(self.F @ Tm, self.h - self.F @ bb)

    def pontryagin_difference(self, Q: ConvexSet) -> Polytope:
        """``P ⊖ Q = {x : x + Q ⊆ P}``, exact: ``h_i − h_Q(F_i)`` row by row.

        ``Q`` may be a :class:`Polytope` (one LP per row), a :class:`Box` or a
        :class:`Zonotope` (closed form). The result may be empty (it is not checked).

        Raises
        ------
        EmptySetError
            If ``Q`` is empty.
        UnboundedSetError
            If ``Q`` is unbounded along a row normal of ``P``.
        """
        self._check_dim(Q.dim, "pontryagin_difference")
        if self.n_rows == 0:
            return self
        hq = support(Q, self.F)
        if not np.all(np.isfinite(hq)):
            raise UnboundedSetError("Q is unbounded along a row of P; P ⊖ Q would be empty")
        return Polytope(self.F, self.h - hq)

    def minkowski_sum(self, Q: Polytope | Box | Zonotope, *, max_dim: int = 6) -> Polytope:
        """``P ⊕ Q``, exact, by vertex enumeration and a convex hull (low dimension only).

        Limits: both sets must be bounded and non-empty, ``dim ≤ max_dim`` and the sum
        must be full-dimensional. Above that the H-representation of a sum can have
        exponentially many rows (paper III-B); use support functions instead.

        Raises
        ------
        ValueError
            Outside those limits.
        """
        self._check_dim(Q.dim, "minkowski_sum")
        if self.dim > max_dim:
            raise ValueError(
                f"minkowski_sum by vertices is limited to dim ≤ {max_dim}, got {self.dim}; "
                "use support functions (h_P + h_Q) instead"
            )
        VP = self.vertices(max_dim=max_dim)
        VQ = Q.vertices() if isinstance(Q, Box | Zonotope) else Q.vertices(max_dim=max_dim)
        pts = (VP[:, None, :] + VQ[None, :, :]).reshape(-1, self.dim)
        return Polytope.from_vertices(pts)

    def linear_map(self, T: ArrayLike, *, max_vertex_dim: int = 6) -> Polytope:
        """The image ``T·P = {T x : x ∈ P}`` for ``T`` of shape (p, n).

        Methods, chosen by the rank of ``T``:

        * invertible square ``T``: ``{y : F T⁻¹ y ≤ h}``, exact;
        * full column rank (injective, p > n): ``{y : F T⁺ y ≤ h, N'y = 0}`` with ``N``
          a basis of ``null(T')`` (the equalities as pairs of rows), exact;
        * rank-deficient: ``T = U_r M`` with ``M`` of full row rank r; ``M·P`` is computed
          exactly by support-function LPs if r ≤ 2, or by enumerating the vertices of
          ``P`` if ``n ≤ max_vertex_dim``; then mapped by the injective ``U_r``.

        Raises
        ------
        ValueError
            For a rank-deficient ``T`` with r > 2 and ``n > max_vertex_dim``.
        EmptySetError, UnboundedSetError
            For a rank-deficient ``T`` and an empty or unbounded ``P``.
        """
        Tm = as_matrix(T, "T", None, self.dim)
        p, n = Tm.shape
        U, s, Vt = np.linalg.svd(Tm)
        rtol = max(p, n) * np.finfo(float).eps * (s[0] if s.size else 0.0)
        r = int(np.sum(s > max(rtol, 1e-13)))
        if r == n:
            if p == n:
                return Polytope(self.F @ np.linalg.inv(Tm), self.h)
            Tp = np.linalg.pinv(Tm)
            N = U[:, n:]
            F = np.vstack([self.F @ Tp, N.T, -N.T])
            return Polytope(F, np.concatenate([self.h, np.zeros(2 * (p - n))]))
        if r == 0:
            self._require_nonempty("linear_map")
            return Polytope(np.vstack([np.eye(p), -np.eye(p)]), np.zeros(2 * p))
        M = s[:r, None] * Vt[:r]  # r × n, full row rank
        Ur = U[:, :r]
        if r <= 2:
            image = _surjective_image_low_dim(self, M)
        elif n <= max_vertex_dim:
            image = Polytope.from_vertices(self.vertices(max_dim=max_vertex_dim) @ M.T)
        else:
            raise ValueError(
                f"linear_map with a rank-{r} map of a {n}-dimensional polytope is a projection "
                f"that needs vertex enumeration (limited to n ≤ {max_vertex_dim}); "
                "use support functions instead"
            )
        # Ur has orthonormal columns: invertible (r = p) or injective, so this is exact.
        return image.linear_map(Ur)

    def project(self, dims: ArrayLike) -> Polytope:
        """Projection onto the coordinates ``dims`` (exact; see :meth:`linear_map`)."""
        idx = np.asarray(dims, dtype=int).ravel()
        if idx.size == 0 or np.any((idx < 0) | (idx >= self.dim)):
            raise ValueError(f"dims must index coordinates 0..{self.dim - 1}, got {idx.tolist()}")
        return self.linear_map(np.eye(self.dim)[idx])

    # ----------------------------------------------------------------- comparison

    def is_subset(self, other: Polytope, tol: float = 1e-7) -> bool:
        """``P ⊆ Q``, decided by one LP per row of ``Q`` (``h_P(F^Q_i) ≤ h^Q_i + tol``)."""
        self._check_dim(other.dim, "is_subset")
        if self.is_empty():
            return True
        if other.n_rows == 0:
            return True
        hp = np.asarray(self.support(other.F))
        return bool(np.all(hp <= other.h + tol))

    def equals(self, other: Polytope, tol: float = 1e-7) -> bool:
        """Set equality by mutual inclusion (LPs)."""
        return self.is_subset(other, tol) and other.is_subset(self, tol)

    # ----------------------------------------------------------------- representation

    def remove_redundant(self, tol: float = TOL) -> Polytope:
        """An equivalent polytope with no redundant rows; rows normalised to unit length.

        Steps: zero rows are dropped (or the set is declared empty if some ``0 ≤ h_i``
        fails); rows are normalised and exact duplicates merged (keeping the smallest
        ``h``); if the set is bounded, rows that its bounding box strictly satisfies are
        dropped; finally each remaining row ``i`` is tested by the LP
        ``max F_i x`` s.t. the other kept rows and ``F_i x ≤ h_i + 1``: it is redundant
        when the maximum is ≤ ``h_i + tol``. Rows are removed one at a time, so the
        set is never changed (a row whose removal would move the boundary by more
        than ``tol`` is kept).

        All these LPs (emptiness, the bounding box, one per row) are solved on one
        warm-started HiGHS model (:class:`IncrementalLP`: a row is left out by relaxing
        its right-hand side), a few simplex iterations each instead of a fresh
        :func:`scipy.optimize.linprog`; the rows kept are the same.

        Returns
        -------
        Polytope
            :meth:`empty` if the set is empty.
        """
        P = _dedupe(self)
        if P.n_rows == 0:
            return P
        F, h = np.asarray(P.F), np.asarray(P.h)
        n = P.dim
        lp = IncrementalLP(n)
        lp.add_rows(F, h)
        if lp.maximize(np.zeros(n))[0] == "infeasible":
            return Polytope.empty(self.dim)
        keep = np.ones(P.n_rows, dtype=bool)
        # Cheap pre-filter: a row strictly satisfied on the bounding box is redundant.
        # (Strict: an essential row touches P, so its box support is ≥ h_i.) The box is
        # that of :meth:`bounding_box`; P is bounded iff its 2n LPs are all finite.
        if P.n_rows > 2 * n:
            eye = np.eye(n)
            up, lo = np.empty(n), np.empty(n)
            bounded = True
            for j in range(n):
                st_up, v_up, _ = lp.maximize(eye[j])
                st_lo, v_lo, _ = lp.maximize(-eye[j])
                if st_up != "optimal" or st_lo != "optimal":
                    bounded = False
                    break
                up[j], lo[j] = v_up, -v_lo
            if bounded:
                box = Box(np.minimum(lo, up), np.maximum(lo, up))
                hb = np.asarray(box.support(F))
                keep &= ~(hb < h - 1e3 * tol)
        for i in np.flatnonzero(~keep):
            lp.set_rhs(int(i), np.inf)
        for i in np.flatnonzero(keep):
            lp.set_rhs(int(i), h[i] + 1.0)  # the LP over the other kept rows and F_i x ≤ h_i + 1
            status, val, _ = lp.maximize(F[i])
            if status == "infeasible":  # cannot happen for a non-empty P; be safe
                return Polytope.empty(self.dim)
            if status == "optimal" and val <= h[i] + tol:
                keep[i] = False
                lp.set_rhs(int(i), np.inf)
            else:
                lp.set_rhs(int(i), float(h[i]))
        return Polytope(F[keep], h[keep])

    def vertices(self, *, max_dim: int = 6) -> FloatArray:
        """Vertices of a bounded, full-dimensional polytope (low dimension, for plotting).

        Uses qhull's half-space intersection around the Chebyshev centre.

        Raises
        ------
        EmptySetError, UnboundedSetError
        ValueError
            If ``dim > max_dim`` or the polytope has no interior.
        """
        if self.dim > max_dim:
            raise ValueError(f"vertex enumeration is limited to dim ≤ {max_dim}, got {self.dim}")
        if not self.is_bounded():
            raise UnboundedSetError("an unbounded polytope has no vertex representation")
        c, r = self.chebyshev_center()
        if self.dim == 1:
            box = self.bounding_box()
            return np.unique(np.array([[box.lower[0]], [box.upper[0]]]), axis=0)
        if r <= 1e-9:
            raise ValueError("the polytope has no interior; vertices() needs a full-dimensional set")
        P = _dedupe(self)
        hs = np.hstack([P.F, -P.h[:, None]])
        from scipy.spatial import HalfspaceIntersection, QhullError

        try:
            V = HalfspaceIntersection(hs, c).intersections
        except QhullError as exc:
            raise ValueError(f"vertex enumeration failed: {exc}") from exc
        scale = max(1.0, float(np.max(np.abs(V))))
        return np.unique(np.round(V / scale, 10) * scale, axis=0)


# --------------------------------------------------------------------------- helpers


def _axis_rows(F: FloatArray) -> tuple[np.ndarray, FloatArray] | None:
    """``(column, coefficient)`` of each row if every row of ``F`` has one non-zero entry."""
    nz = F != 0.0
    if F.shape[0] == 0 or not np.all(np.count_nonzero(nz, axis=1) == 1):
        return None
    cols = np.argmax(nz, axis=1)
    return cols, F[np.arange(F.shape[0]), cols]


def _has_witness(F: FloatArray, h: FloatArray) -> bool:
    """Whether a point of ``{F x ≤ h}`` is found without an LP (then the set is not empty).

    Tried: the origin; for a box (one non-zero per row), the middle of each coordinate's
    bounds (a bound where the coordinate has one, 0 where it has none). The point found
    satisfies every row in floating point, so the answer is a certificate.
    """
    if np.all(h >= 0.0):
        return True
    rows = _axis_rows(F)
    if rows is None:
        return False
    cols, a = rows
    n = F.shape[1]
    bound = h / a
    upper = np.full(n, np.inf)
    lower = np.full(n, -np.inf)
    np.minimum.at(upper, cols[a > 0], bound[a > 0])
    np.maximum.at(lower, cols[a < 0], bound[a < 0])
    has_lo, has_up = np.isfinite(lower), np.isfinite(upper)
    x = np.zeros(n)
    x[has_up] = upper[has_up]
    x[has_lo] = lower[has_lo]
    both = has_lo & has_up
    x[both] = 0.5 * (lower[both] + upper[both])
    return bool(np.all(F @ x <= h))


def _unit_box_bounds(F: FloatArray, h: FloatArray) -> tuple[FloatArray, FloatArray] | None:
    """``(lower, upper)`` of ``{F x ≤ h}`` when its rows are ``±x_j ≤ h_i`` and every
    coordinate has both sides with ``lower ≤ upper`` (else None: the LPs decide).

    The bounds are exact (``min h_i`` per side), as the LPs of :meth:`Polytope.bounding_box`
    return them, zeros included: HiGHS reports a zero optimum as +0.0, so a zero upper
    bound is −0.0 and a zero lower bound +0.0.
    """
    rows = _axis_rows(F)
    if rows is None:
        return None
    cols, a = rows
    if not np.all(np.abs(a) == 1.0):
        return None
    n = F.shape[1]
    up = np.full(n, np.inf)
    down = np.full(n, np.inf)  # min of h_i over the rows −x_j ≤ h_i: −lower
    np.minimum.at(up, cols[a > 0], h[a > 0])
    np.minimum.at(down, cols[a < 0], h[a < 0])
    lo = -down
    if not (np.all(np.isfinite(up)) and np.all(np.isfinite(lo)) and np.all(lo <= up)):
        return None
    up = np.where(up == 0.0, -0.0, up)
    lo = np.where(lo == 0.0, 0.0, lo)
    return np.minimum(lo, up), np.maximum(lo, up)


def _dedupe(P: Polytope) -> Polytope:
    """Normalise rows, drop zero rows, merge duplicates (min h). Same set."""
    F, h = np.asarray(P.F), np.asarray(P.h)
    if F.shape[0] == 0:
        return P
    norms = np.linalg.norm(F, axis=1)
    scale_ref = max(1.0, float(np.max(norms)))
    zero = norms <= 1e-12 * scale_ref
    if np.any(h[zero] < 0):
        return Polytope.empty(P.dim)
    F = F[~zero] / norms[~zero, None]
    h = h[~zero] / norms[~zero]
    if F.shape[0] == 0:
        return Polytope.universe(P.dim)
    key = np.round(F, 12)
    _, inv = np.unique(key, axis=0, return_inverse=True)
    inv = inv.ravel()
    groups = np.unique(inv)
    Fs = np.empty((groups.size, P.dim))
    hs = np.empty(groups.size)
    for j, gidx in enumerate(groups):
        members = np.flatnonzero(inv == gidx)
        best = members[np.argmin(h[members])]
        Fs[j], hs[j] = F[best], h[best]
    return Polytope(Fs, hs)


def _surjective_image_low_dim(P: Polytope, M: FloatArray) -> Polytope:
    """Exact image ``M·P`` for ``M`` of full row rank r ∈ {1, 2}, by support LPs.

    In 2-D the image polygon is refined edge by edge: for each edge of the current
    inner polygon, the LP in its outward normal either confirms it as a facet or
    yields a new vertex. A polytope has finitely many vertices, so this terminates
    with the exact polygon.
    """
    r = M.shape[0]
    P._require_nonempty("linear_map")
    if r == 1:
        hi = float(P.support(M[0]))
        lo = -float(P.support(-M[0]))
        if not (np.isfinite(hi) and np.isfinite(lo)):
            raise UnboundedSetError("the image is unbounded")
        return Polytope.from_bounds([lo], [hi])

    def extreme(d: FloatArray) -> FloatArray:
        status, _, x = lp_max(M.T @ d, np.asarray(P.F), np.asarray(P.h))
        if status != "optimal" or x is None:
            raise UnboundedSetError("the image is unbounded")
        return np.asarray(M @ x)

    angles = np.linspace(0.0, 2 * np.pi, 8, endpoint=False)
    pts = [extreme(np.array([np.cos(a), np.sin(a)])) for a in angles]
    V = _ccw_hull_2d(np.array(pts))
    span = max(1.0, float(np.max(np.abs(V))))
    for _ in range(10_000):
        if V.shape[0] < 2:
            raise ValueError("the 2-D image is degenerate (a point)")
        # With two points the "polygon" a→b→a has both normals of the segment as edges.
        new: list[FloatArray] = []
        changed = False
        for i in range(V.shape[0]):
            a, b = V[i], V[(i + 1) % V.shape[0]]
            e = b - a
            nrm = np.array([e[1], -e[0]])
            ln = float(np.linalg.norm(nrm))
            new.append(a)
            if ln <= 1e-12 * span:
                continue
            nrm /= ln
            p = extreme(nrm)
            # Above the LP's own accuracy (HiGHS feasibility tolerance ~1e-7), so that
            # round-off cannot keep inserting near-duplicate vertices.
            if nrm @ p > nrm @ a + 1e-7 * span:
                new.append(p)
                changed = True
        V = _ccw_hull_2d(np.array(new))
        if not changed:
            break
    if V.shape[0] < 3:
        raise ValueError("the 2-D image is degenerate (a segment)")
    return Polytope.from_vertices(V)


def _ccw_hull_2d(pts: FloatArray) -> FloatArray:
    """Vertices of the convex hull of 2-D points, counter-clockwise (monotone chain)."""
    P = np.unique(np.round(pts, 12), axis=0)
    if P.shape[0] <= 2:
        return P

    def cross(o: FloatArray, a: FloatArray, b: FloatArray) -> float:
        return float((a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0]))

    lower: list[FloatArray] = []
    for p in P:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list[FloatArray] = []
    for p in P[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


# --------------------------------------------------------------------------- conversions


def _bounds_pair(value: Any, name: str, dim: int | None, *,
                 finite: bool) -> tuple[FloatArray, FloatArray] | None:
    """``(lower, upper)`` of a pair of array-likes, checked; None if ``value`` is no pair."""
    if isinstance(value, np.ndarray) and (value.ndim != 2 or value.shape[0] != 2):
        return None
    if not isinstance(value, tuple | list | np.ndarray) or len(value) != 2:
        return None
    lo = as_vector(value[0], f"{name} lower bound", dim, finite=False)
    hi = as_vector(value[1], f"{name} upper bound", lo.size if dim is None else dim, finite=False)
    if np.any(np.isnan(lo)) or np.any(np.isnan(hi)):
        raise ValueError(f"{name} bounds must not be NaN")
    if finite and not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
        raise ValueError(f"{name} bounds must be finite")
    if np.any(lo > hi):
        i = int(np.argmax(lo > hi))
        raise EmptySetError(f"{name} is empty: lower[{i}] = {lo[i]!r} > upper[{i}] = {hi[i]!r}")
    return lo, hi


def _check_dim(S: Any, name: str, dim: int | None) -> None:
    if dim is not None and S.dim != dim:
        raise ValueError(f"{name} must have dimension {dim}, got {S.dim}")


def as_polytope(value: Any, name: str, dim: int | None = None, *,
                finite: bool = False) -> Polytope:
    """A constraint set as a :class:`Polytope`: a polytope, a box, or ``(lower, upper)``.

    Parameters
    ----------
    value : Polytope, Box, Zonotope or (array_like, array_like)
        The set. A pair ``(lower, upper)`` of vectors is the box ``lower ≤ x ≤ upper``
        (the rows of :meth:`Polytope.from_bounds`); an infinite bound adds no row.
    name : str
        The argument's name, for the messages (e.g. ``"X"``).
    dim : int, optional
        Required dimension.
    finite : bool
        Refuse infinite bounds in a pair (e.g. for an input set).

    Returns
    -------
    Polytope

    Raises
    ------
    TypeError
        ``value`` is none of these.
    ValueError
        Wrong dimension or lengths, NaN (or infinite with ``finite``) bounds.
    EmptySetError
        A pair with ``lower > upper`` somewhere.

    Examples
    --------
    >>> P = as_polytope(([-1.0, -2.0], [1.0, np.inf]), "X")
    >>> P.n_rows, P.contains([0.5, 100.0])
    (3, True)
    >>> as_polytope(([-1.0], [1.0]), "U", dim=2)
    Traceback (most recent call last):
    ...
    ValueError: U lower bound must have shape (2,), got (1,)
    """
    if isinstance(value, Polytope):
        _check_dim(value, name, dim)
        return value
    if isinstance(value, Box | Zonotope):
        _check_dim(value, name, dim)
        return value.to_polytope()
    pair = _bounds_pair(value, name, dim, finite=finite)
    if pair is None:
        raise TypeError(f"{name} must be a Polytope, a Box or a (lower, upper) pair of "
                        f"vectors, got {type(value).__name__}"
                        + (f" of length {len(value)}" if isinstance(value, tuple | list) else ""))
    lo, hi = pair
    n = lo.size
    if np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)):
        return Polytope.from_bounds(lo, hi)
    eye = np.eye(n)
    up, low = np.isfinite(hi), np.isfinite(lo)
    return Polytope(np.vstack([eye[up], -eye[low]]), np.concatenate([hi[up], -lo[low]]))


def as_convex_set(value: Any, name: str, dim: int | None = None) -> Any:
    """A set given by its support function (:class:`ConvexSet`), or ``(lower, upper)``
    as a :class:`Box` (finite bounds), e.g. the disturbance set D.

    Examples
    --------
    >>> as_convex_set(([-0.1, -0.2], [0.1, 0.2]), "D").half_widths
    array([0.1, 0.2])
    """
    if isinstance(value, ConvexSet) and not isinstance(value, tuple | list | np.ndarray):
        _check_dim(value, name, dim)
        return value
    pair = _bounds_pair(value, name, dim, finite=True)
    if pair is None:
        raise TypeError(f"{name} must be a set (Box, Zonotope, Polytope) or a (lower, upper) "
                        f"pair of vectors, got {type(value).__name__}")
    return Box(*pair)

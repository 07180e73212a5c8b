"""The affine oracle O(x, u) = F(β)x + H(β)u + z(β) (paper eq. 3, 5, 17, 24).

The oracle is linear in its parameter vector β: each β_i adds ``scale · β_i`` to one
or more entries of F (n × n), H (n × m) or z (n). Its sparsity pattern is fixed
(paper III-D: "F, H and z are sparse"), and each β_i is bounded,
β_min ≤ β ≤ β_max (eq. 17). :class:`AffineOracle` precomputes flat index arrays so
that :meth:`AffineOracle.matrices` and :meth:`AffineOracle.jacobian` (eq. 24) run
without Python loops over the entries.

:func:`quadrotor_oracle` is the 12-parameter pattern of the quadrotor
(``docs/quadrotor-numbers.md``, "The oracle").
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from lbmpc._validation import FloatArray, as_vector

__all__ = [
    "AffineOracle",
    "OracleCoordinates",
    "OracleEntry",
    "OracleParameter",
    "Target",
]

Target = Literal["F", "H", "z"]


@dataclass(frozen=True)
class OracleEntry:
    """One matrix entry moved by a parameter: ``target[index] += scale · β_i``.

    Parameters
    ----------
    target : {"F", "H", "z"}
        Which part of the oracle the entry belongs to.
    row : int
        Row (state) index, 0-based.
    col : int
        Column index, 0-based: a state for F, an input for H; must be 0 for z.
    scale : float, default 1.0
        Multiplier of β_i (non-zero, finite).

    Examples
    --------
    >>> OracleEntry("H", 1, 0, scale=0.5)  # H[1, 0] += 0.5 β_i
    OracleEntry(target='H', row=1, col=0, scale=0.5)
    """

    target: Target
    row: int
    col: int = 0
    scale: float = 1.0


@dataclass(frozen=True)
class OracleParameter:
    """One learned parameter β_i: its name, the entries it moves and its bounds (17).

    Parameters
    ----------
    name : str
        Unique, non-empty name.
    entries : tuple of OracleEntry
        At least one entry.
    lower, upper : float
        Bounds β_min,i ≤ β_i ≤ β_max,i (finite, lower ≤ upper; 0 need not lie inside).

    Examples
    --------
    One parameter that moves the same entry of z in two rows, with opposite signs:

    >>> p = OracleParameter("dz", (OracleEntry("z", 0), OracleEntry("z", 1, scale=-1.0)), -0.1, 0.1)
    >>> AffineOracle(2, 1, [p]).evaluate([0.0, 0.0], [0.0], [0.05])
    array([ 0.05, -0.05])

    """

    name: str
    entries: tuple[OracleEntry, ...]
    lower: float
    upper: float


class OracleCoordinates(NamedTuple):
    """The oracle's entries as coordinate arrays (one element per entry moved by a β_i).

    Entry ``e`` adds ``scale[e] · β[param[e]]`` to ``T[row[e], col[e]]`` of the block
    ``T = [F | H | z]`` (n × (n + m + 1)). Read-only arrays, in the order of the
    parameters and of their entries; the compiled kernels of the controller and of the
    dual EKF take them as they are.

    Examples
    --------
    >>> o = AffineOracle(2, 1, [OracleParameter("dz", (OracleEntry("z", 1),), -0.1, 0.1)])
    >>> c = o.coordinates
    >>> c.param.tolist(), c.row.tolist(), c.col.tolist(), c.scale.tolist()
    ([0], [1], [3], [1.0])
    """

    param: np.ndarray
    row: np.ndarray
    col: np.ndarray
    scale: FloatArray


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, eq=False)
class AffineOracle:
    """Linear-in-β oracle with a fixed sparsity pattern (paper eq. 5).

    Parameters
    ----------
    n_states : int
        State dimension n (F is n × n, z has n entries).
    n_inputs : int
        Input dimension m (H is n × m).
    parameters : sequence of OracleParameter
        β_1 … β_p in order. Empty (p = 0): the oracle is identically zero, nothing is
        learned, and a controller with it is linear MPC (as with ``oracle=None``).

    Raises
    ------
    ValueError
        If an index is out of range, a scale is zero or non-finite, bounds are
        non-finite or crossed, or a name is empty or repeated.

    Notes
    -----
    Internally the oracle is the n × (n + m + 1) block ``T = [F | H | z]`` with
    ``vec(T) = G β``; ``G`` is stored as coordinate arrays (entry → flat index,
    parameter, scale), so both ``T(β)`` and the Jacobian (24) are one ``bincount``.

    Examples
    --------
    >>> AffineOracle(2, 1, []).matrices([])  # no parameters: F = H = z = 0
    (array([[0., 0.],
           [0., 0.]]), array([[0.],
           [0.]]), array([0., 0.]))
    >>> o = AffineOracle(2, 1, [OracleParameter("dz", (OracleEntry("z", 1),), -0.1, 0.1)])
    >>> o.n_params, o.evaluate([0.0, 0.0], [0.0], [0.05])
    (1, array([0.  , 0.05]))
    """

    n_states: int
    n_inputs: int
    parameters: tuple[OracleParameter, ...]
    beta_min: FloatArray = field(init=False, repr=False)
    beta_max: FloatArray = field(init=False, repr=False)
    names: tuple[str, ...] = field(init=False, repr=False)
    _flat: np.ndarray = field(init=False, repr=False)
    _param: np.ndarray = field(init=False, repr=False)
    _scale: FloatArray = field(init=False, repr=False)
    _row: np.ndarray = field(init=False, repr=False)
    _col: np.ndarray = field(init=False, repr=False)
    _jflat: np.ndarray = field(init=False, repr=False)
    _G_dense: FloatArray = field(init=False, repr=False)
    _J_dense: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        n, m = int(self.n_states), int(self.n_inputs)
        if n < 1 or m < 0:
            raise ValueError(f"n_states must be >= 1 and n_inputs >= 0, got {n}, {m}")
        params = tuple(self.parameters)
        bad = [type(p).__name__ for p in params if not isinstance(p, OracleParameter)]
        if bad:
            raise TypeError(f"parameters must hold OracleParameter values, got {bad[0]}")
        names = tuple(p.name for p in params)
        if any(not isinstance(s, str) or not s for s in names):
            raise ValueError("every parameter needs a non-empty name")
        if len(set(names)) != len(names):
            dup = sorted({s for s in names if names.count(s) > 1})
            raise ValueError(f"parameter names must be unique, repeated: {dup}")
        width = n + m + 1
        offset = {"F": 0, "H": n, "z": n + m}
        ncols = {"F": n, "H": m, "z": 1}
        flat, pidx, scale, rows, cols = [], [], [], [], []
        lo, hi = [], []
        for i, p in enumerate(params):
            if not p.entries:
                raise ValueError(f"parameter {p.name!r} moves no entry")
            lower, upper = float(p.lower), float(p.upper)
            if not (np.isfinite(lower) and np.isfinite(upper) and lower <= upper):
                raise ValueError(
                    f"bounds of {p.name!r} must be finite with lower <= upper, "
                    f"got [{p.lower!r}, {p.upper!r}]"
                )
            lo.append(lower)
            hi.append(upper)
            for e in p.entries:
                if e.target not in offset:
                    raise ValueError(
                        f"{p.name!r}: target must be 'F', 'H' or 'z', got {e.target!r}"
                    )
                if not 0 <= e.row < n:
                    raise ValueError(f"{p.name!r}: row {e.row} out of range [0, {n})")
                if not 0 <= e.col < ncols[e.target]:
                    raise ValueError(
                        f"{p.name!r}: column {e.col} of {e.target} out of range "
                        f"[0, {ncols[e.target]})"
                    )
                if not (np.isfinite(e.scale) and e.scale != 0.0):
                    raise ValueError(f"{p.name!r}: scale must be finite and non-zero")
                col = offset[e.target] + e.col
                flat.append(e.row * width + col)
                pidx.append(i)
                scale.append(float(e.scale))
                rows.append(e.row)
                cols.append(col)
        set_ = object.__setattr__
        set_(self, "n_states", n)
        set_(self, "n_inputs", m)
        set_(self, "parameters", params)
        set_(self, "names", names)
        set_(self, "beta_min", _readonly(np.array(lo)))
        set_(self, "beta_max", _readonly(np.array(hi)))
        set_(self, "_flat", _readonly(np.array(flat, dtype=np.intp)))
        set_(self, "_param", _readonly(np.array(pidx, dtype=np.intp)))
        set_(self, "_scale", _readonly(np.array(scale)))
        set_(self, "_row", _readonly(np.array(rows, dtype=np.intp)))
        set_(self, "_col", _readonly(np.array(cols, dtype=np.intp)))
        # Flat index of each entry in the n × p Jacobian (24).
        set_(self, "_jflat", _readonly(np.array(rows, dtype=np.intp) * len(params)
                                       + np.array(pidx, dtype=np.intp)))
        # The same maps as dense matrices (small: n(n+m+1) × p and n p × (n+m+1)), so
        # that the hot paths are one matrix-vector product each:
        # vec(T) = G β and vec(M(x, u)) = J (x, u, 1).
        G = np.zeros((n * width, len(params)))
        np.add.at(G, (self._flat, self._param), self._scale)
        J = np.zeros((n * len(params), width))
        np.add.at(J, (self._jflat, self._col), self._scale)
        set_(self, "_G_dense", _readonly(G))
        set_(self, "_J_dense", _readonly(J))

    # ----------------------------------------------------------------- properties
    @property
    def n_params(self) -> int:
        """Number of parameters p = len(β)."""
        return len(self.parameters)

    @property
    def coordinates(self) -> OracleCoordinates:
        """The entries as coordinate arrays ``(param, row, col, scale)`` (read-only,
        :class:`OracleCoordinates`): ``T(β)[row[e], col[e]] += scale[e] β[param[e]]``."""
        return OracleCoordinates(self._param, self._row, self._col, self._scale)

    @property
    def F_mask(self) -> np.ndarray:
        """Boolean n × n pattern of the entries of F that some β_i moves."""
        return self._mask()[:, : self.n_states]

    @property
    def H_mask(self) -> np.ndarray:
        """Boolean n × m pattern of H."""
        n = self.n_states
        return self._mask()[:, n : n + self.n_inputs]

    @property
    def z_mask(self) -> np.ndarray:
        """Boolean n pattern of z."""
        return self._mask()[:, -1]

    def _mask(self) -> np.ndarray:
        width = self.n_states + self.n_inputs + 1
        mask = np.zeros(self.n_states * width, dtype=bool)
        mask[self._flat] = True
        return mask.reshape(self.n_states, width)

    # -------------------------------------------------------------------- methods
    def _beta(self, beta: ArrayLike) -> FloatArray:
        return as_vector(beta, "beta", self.n_params)

    def zero(self) -> FloatArray:
        """β = 0 (the oracle switched off: F = H = z = 0)."""
        return np.zeros(self.n_params)

    def clip(self, beta: ArrayLike) -> FloatArray:
        """The bound() of eq. (25): β clipped into [β_min, β_max] (a new array)."""
        return np.clip(self._beta(beta), self.beta_min, self.beta_max)

    def contains(self, beta: ArrayLike, tol: float = 0.0) -> bool:
        """True if β lies in the box (17), up to ``tol``."""
        b = self._beta(beta)
        return bool(np.all(b >= self.beta_min - tol) and np.all(b <= self.beta_max + tol))

    def matrices(self, beta: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """F(β), H(β), z(β) of eq. (5).

        Parameters
        ----------
        beta : array_like, shape (p,)

        Returns
        -------
        F : ndarray, shape (n, n)
        H : ndarray, shape (n, m)
        z : ndarray, shape (n,)
        """
        return self._matrices(self._beta(beta))

    def _matrices(self, b: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """:meth:`matrices` without argument checks (hot path of the dual EKF)."""
        n, m = self.n_states, self.n_inputs
        T = self._G_dense.dot(b).reshape(n, n + m + 1)
        return T[:, :n], T[:, n : n + m], T[:, n + m]

    def block(self, beta: FloatArray) -> FloatArray:
        """``[F | H | z]`` at β as one n × (n + m + 1) array.

        For hot paths: ``beta`` must be a float array of shape (p,); it is not checked
        (:meth:`matrices` checks it).

        Examples
        --------
        >>> o = AffineOracle(2, 1, [OracleParameter("dz", (OracleEntry("z", 1),), -0.1, 0.1)])
        >>> o.block(np.array([0.05])).tolist()
        [[0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.05]]
        """
        return self._G_dense.dot(beta).reshape(self.n_states, self.n_states + self.n_inputs + 1)

    def jacobian(self, x: ArrayLike, u: ArrayLike) -> FloatArray:
        """M = ∂(F x + H u + z)/∂β at (x, u), eq. (24); independent of β.

        Parameters
        ----------
        x : array_like, shape (n,)
        u : array_like, shape (m,)

        Returns
        -------
        ndarray, shape (n, p)
        """
        xv = as_vector(x, "x", self.n_states)
        uv = as_vector(u, "u", self.n_inputs)
        return self._jacobian(xv, uv)

    def _jacobian(self, x: FloatArray, u: FloatArray) -> FloatArray:
        """:meth:`jacobian` without argument checks (hot path of the dual EKF)."""
        return self._jacobian_w(np.concatenate((x, u, (1.0,))))

    def _jacobian_w(self, w: FloatArray) -> FloatArray:
        """:meth:`jacobian` at ``w = (x, u, 1)`` (hot path of the dual EKF, no checks)."""
        return self._J_dense.dot(w).reshape(self.n_states, self.n_params)

    def evaluate(self, x: ArrayLike, u: ArrayLike, beta: ArrayLike) -> FloatArray:
        """O(x, u) = F(β)x + H(β)u + z(β) = M(x, u) β (the oracle is linear in β)."""
        return self.jacobian(x, u) @ self._beta(beta)

    def vertices(self) -> FloatArray:
        """All 2^p vertices of the box (17), shape (2^p, p); p ≤ 20 enforced."""
        p = self.n_params
        if p > 20:
            raise ValueError(f"vertex enumeration needs p <= 20, got {p}")
        bits = (np.arange(2**p)[:, None] >> np.arange(p)[None, :]) & 1
        return np.asarray(np.where(bits == 1, self.beta_max, self.beta_min), dtype=np.float64)

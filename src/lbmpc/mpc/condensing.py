"""Condensing of the modified LBMPC (paper VI): eq. (12)–(15) as a QP in μ = (c, θ) only.

The decision variables of eq. (12)–(15) are ``c[0..N−1]`` and ``θ``; the predictions
``x̄`` (nominal, eq. 4 / the ``x̄`` line of 15), ``x̃`` (learned, eq. 14) and the input
``ǔ = K x̄ + c`` are affine functions of ``(x̂, c)`` and are eliminated:

* nominal: ``x̄_0 = x̂``, ``ǔ_j = K x̄_j + c_j``, ``x̄_{j+1} = Φ x̄_j + B c_j + k`` with
  ``Φ = A + BK``. The maps ``(x̂, c) → (x̄, ǔ)`` do not depend on β: they are
  computed once (:func:`nominal_prediction`).

  Eq. (26) as printed uses ``K̄`` and the input ``c[m+i−1]`` inside a sum over ``j``;
  from the dynamics of (15) the correct expression is
  ``x̄_i = Φ^i x̂ + Σ_{j<i} Φ^{i−1−j} (B c_j + k)`` with ``Φ = A + BK`` (the gain of
  the prediction, not the terminal-set gain). That is what is built here, and the
  tests compare it with a direct rollout.
* learned: ``x̃_0 = x̂``, ``x̃_{j+1} = (A+F) x̃_j + (B+H) ǔ_j + k + z`` (eq. 14) with the
  *same* ``ǔ``. Its map depends on β through (F, H, z) and is recomputed per step
  by an O(N) block recursion (:func:`learned_prediction`).

The cost (12) plus the θ regulariser becomes the least-squares form (27)

    ‖W₁μ − v₁‖²,   W₁ = [S_Q T_c 0; S_R U_c 0; 0 √ε I],

with ``S_Q = blkdiag(√Q, …, √Q, √P)`` and ``S_R = blkdiag(√R, …)`` (``√M`` is any
``S`` with ``S'S = M``), or equivalently the QP (29) ``½ μ'Wμ + v'μ`` with
``W = 2W₁'W₁`` and ``v = −2W₁'v₁`` (the ½ convention of :mod:`lbmpc.solvers`).
The stage ``j = 0`` state term is constant (``x̃_0 = x̂``) and is kept only in the
objective value.

All constraints of (15) act on ``x̄``, ``ǔ`` and ``θ``, so their matrix is constant
and only the bounds move with ``x̂``: ``b_L − E x̂ ≤ A_μ μ ≤ b_U − E x̂``. Rows whose
``A_μ`` row vanishes (e.g. positions at ``i = 1``, which ``c_0`` cannot move) are
not passed to the solver; they are checked directly (:meth:`CondensedLBMPC.fixed_rows_ok`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from lbmpc._validation import FloatArray, as_matrix, as_square, as_vector, check_positive, frozen_array
from lbmpc.mpc import _kernels

__all__ = [
    "CondensedLBMPC",
    "ConstraintRows",
    "LearnedPrediction",
    "LsqTargetMaps",
    "NominalPrediction",
    "RowData",
    "learned_prediction",
    "nominal_prediction",
    "psd_sqrt",
]

_SQRT2 = math.sqrt(2.0)


def _view(a: np.ndarray) -> np.ndarray:
    """A read-only view of ``a`` (the owner keeps writing ``a`` itself)."""
    v = a.view()
    v.setflags(write=False)
    return v


def psd_sqrt(M: ArrayLike, name: str = "M") -> FloatArray:
    """A square root ``S`` with ``S'S = M`` of a symmetric positive semi-definite ``M``.

    By eigendecomposition, so that singular weights (e.g. a zero entry of Q) work.

    Raises
    ------
    ValueError
        If ``M`` is not symmetric or has a clearly negative eigenvalue.
    """
    Mm = as_square(M, name)
    if not np.allclose(Mm, Mm.T, atol=1e-10 * max(1.0, float(np.max(np.abs(Mm))))):
        raise ValueError(f"{name} must be symmetric")
    w, V = np.linalg.eigh(0.5 * (Mm + Mm.T))
    if w.size and w[0] < -1e-9 * max(1.0, float(w[-1])):
        raise ValueError(f"{name} must be positive semi-definite, smallest eigenvalue {w[0]:.3g}")
    return np.asarray(np.sqrt(np.clip(w, 0.0, None))[:, None] * V.T)


# --------------------------------------------------------------------------- predictions


@dataclass(frozen=True, eq=False)
class NominalPrediction:
    """Affine maps of the nominal prediction (15), constant in β.

    With ``c = (c_0, …, c_{N−1})`` stacked (length ``N m``):

    * ``x̄ = (x̄_0, …, x̄_N) = Sx x̂ + Sc c + s`` (length ``(N+1) n``),
    * ``ǔ = (ǔ_0, …, ǔ_{N−1}) = Ux x̂ + Uc c + ua`` (length ``N m``).

    Attributes
    ----------
    horizon : int
    Sx, Sc, s, Ux, Uc, ua : ndarray
        Read-only.
    """

    horizon: int
    Sx: FloatArray
    Sc: FloatArray
    s: FloatArray
    Ux: FloatArray
    Uc: FloatArray
    ua: FloatArray

    @property
    def n_states(self) -> int:
        """n."""
        return int(self.Sx.shape[1])

    @property
    def n_inputs(self) -> int:
        """m."""
        return int(self.Uc.shape[0] // self.horizon)


def nominal_prediction(
    A: ArrayLike, B: ArrayLike, k: ArrayLike, K: ArrayLike, horizon: int
) -> NominalPrediction:
    """Build the nominal maps ``(x̂, c) → (x̄, ǔ)`` of eq. (15) (corrected eq. 26).

    Parameters
    ----------
    A, B, k : array_like
        Nominal model, shapes (n, n), (n, m), (n,).
    K : array_like, shape (m, n)
        Prediction gain (``ǔ = K x̄ + c``).
    horizon : int
        N ≥ 1.

    Returns
    -------
    NominalPrediction
    """
    Am = as_square(A, "A")
    n = Am.shape[0]
    Bm = as_matrix(B, "B", n, None)
    m = Bm.shape[1]
    kv = as_vector(k, "k", n)
    Km = as_matrix(K, "K", m, n)
    N = int(horizon)
    if N < 1:
        raise ValueError(f"horizon must be >= 1, got {horizon}")
    Phi = Am + Bm @ Km
    Sx = np.zeros(((N + 1) * n, n))
    Sc = np.zeros(((N + 1) * n, N * m))
    s = np.zeros((N + 1) * n)
    Sx[:n] = np.eye(n)
    for j in range(N):
        r0, r1 = j * n, (j + 1) * n
        Sx[r1 : r1 + n] = Phi @ Sx[r0:r1]
        Sc[r1 : r1 + n] = Phi @ Sc[r0:r1]
        Sc[r1 : r1 + n, j * m : (j + 1) * m] += Bm
        s[r1 : r1 + n] = Phi @ s[r0:r1] + kv
    Ux = np.zeros((N * m, n))
    Uc = np.zeros((N * m, N * m))
    ua = np.zeros(N * m)
    for j in range(N):
        rows = slice(j * m, (j + 1) * m)
        xs = slice(j * n, (j + 1) * n)
        Ux[rows] = Km @ Sx[xs]
        Uc[rows] = Km @ Sc[xs]
        Uc[rows, j * m : (j + 1) * m] += np.eye(m)
        ua[rows] = Km @ s[xs]
    return NominalPrediction(
        horizon=N,
        Sx=frozen_array(Sx),
        Sc=frozen_array(Sc),
        s=frozen_array(s),
        Ux=frozen_array(Ux),
        Uc=frozen_array(Uc),
        ua=frozen_array(ua),
    )


@dataclass(frozen=True, eq=False)
class LearnedPrediction:
    """Affine map of the learned prediction (14): ``x̃ = Tx x̂ + Tc c + t``, length ``(N+1) n``."""

    Tx: FloatArray
    Tc: FloatArray
    t: FloatArray


def _learned_recursion(
    A_l: FloatArray, B_l: FloatArray, k_l: FloatArray, G: FloatArray, out: FloatArray
) -> None:
    """Fill ``out[j]`` (shape (N+1, n, w)) with the map of x̃_j from ``(x̂, c, 1)``.

    ``G[j]`` (shape (N, m, w)) is the map of ǔ_j. One (n×n)(n×w) product per stage:
    O(N) small products, no N² block loop.
    """
    n = A_l.shape[0]
    N = G.shape[0]
    BG = np.matmul(B_l, G)  # (N, n, w): all the input terms at once
    BG[:, :, -1] += k_l
    out[0] = 0.0
    out[0, :, :n] = np.eye(n)
    for j in range(N):
        np.matmul(A_l, out[j], out=out[j + 1])
        out[j + 1] += BG[j]


def _is_block_toeplitz(Uc: FloatArray, N: int, m: int) -> bool:
    """Whether the ǔ map ``Uc`` (N m × N m) is block lower Toeplitz (up to round-off)."""
    B = Uc.reshape(N, m, N, m)
    scale = max(1.0, float(np.max(np.abs(Uc)))) if Uc.size else 1.0
    tol = 1e-12 * scale
    for j in range(N):
        for i in range(N):
            ref = B[j - i, :, 0, :] if j >= i else np.zeros((m, m))
            if np.max(np.abs(B[j, :, i, :] - ref)) > tol:
                return False
    return True


def learned_prediction(
    A_l: ArrayLike, B_l: ArrayLike, k_l: ArrayLike, nominal: NominalPrediction
) -> LearnedPrediction:
    """Map ``(x̂, c) → x̃`` of eq. (14) for the learned model ``(A+F, B+H, k+z)``.

    Parameters
    ----------
    A_l, B_l, k_l : array_like
        ``A + F``, ``B + H``, ``k + z``.
    nominal : NominalPrediction
        Gives the map of the common input ǔ (eq. 15: same ǔ in both models).
    """
    n, m, N = nominal.n_states, nominal.n_inputs, nominal.horizon
    Al = as_matrix(A_l, "A_l", n, n)
    Bl = as_matrix(B_l, "B_l", n, m)
    kl = as_vector(k_l, "k_l", n)
    w = n + N * m + 1
    G = np.concatenate(
        [nominal.Ux, nominal.Uc, nominal.ua[:, None]], axis=1
    ).reshape(N, m, w)
    out = np.empty((N + 1, n, w))
    _learned_recursion(Al, Bl, kl, G, out)
    flat = out.reshape((N + 1) * n, w)
    return LearnedPrediction(
        Tx=frozen_array(flat[:, :n]), Tc=frozen_array(flat[:, n : n + N * m]), t=frozen_array(flat[:, -1])
    )


# --------------------------------------------------------------------------- constraints


@dataclass(frozen=True, eq=False)
class ConstraintRows:
    """Rows ``lo ≤ G w ≤ hi`` on the trajectory vector ``w = (x̄_1..x̄_N, ǔ_0..ǔ_{N−1}, θ)``.

    ``lo``/``hi`` entries may be ∓inf. ``labels`` names each row's origin (for info
    and tests), e.g. ``"X"``, ``"X-D"``, ``"U"``, ``"terminal"``.

    ``S_lo``, ``S_hi`` (rows × q, optional) make the bounds move with a per-step vector
    ``Δ ∈ R^q``: ``lo + S_lo Δ ≤ G w ≤ hi + S_hi Δ``. The controller uses them for a
    time-varying input box (an estimated input disturbance, limits that depend on the
    state): ``Δ = (Δ lower bounds, Δ upper bounds)`` of the box, ``q = 2m``.
    """

    G: FloatArray
    lo: FloatArray
    hi: FloatArray
    labels: tuple[str, ...]
    S_lo: FloatArray | None = None
    S_hi: FloatArray | None = None

    def __post_init__(self) -> None:
        G = as_matrix(self.G, "G")
        r = G.shape[0]
        lo = as_vector(self.lo, "lo", r, finite=False)
        hi = as_vector(self.hi, "hi", r, finite=False)
        if np.isnan(lo).any() or np.isnan(hi).any():
            raise ValueError("constraint bounds must not be NaN")
        if len(self.labels) != r:
            raise ValueError(f"labels must have {r} entries, got {len(self.labels)}")
        S_lo = np.zeros((r, 0)) if self.S_lo is None else as_matrix(self.S_lo, "S_lo", r, None)
        S_hi = np.zeros_like(S_lo) if self.S_hi is None else as_matrix(self.S_hi, "S_hi", r, None)
        if S_lo.shape != S_hi.shape:
            raise ValueError(f"S_lo and S_hi must have the same shape, got {S_lo.shape} and "
                             f"{S_hi.shape}")
        object.__setattr__(self, "G", frozen_array(G))
        object.__setattr__(self, "lo", frozen_array(lo))
        object.__setattr__(self, "hi", frozen_array(hi))
        object.__setattr__(self, "labels", tuple(self.labels))
        object.__setattr__(self, "S_lo", frozen_array(S_lo))
        object.__setattr__(self, "S_hi", frozen_array(S_hi))

    @property
    def n_shift(self) -> int:
        """q, the length of the bound-shift vector Δ (0: fixed bounds)."""
        assert self.S_lo is not None
        return int(self.S_lo.shape[1])


class ConstraintBuilder:
    """Collects rows on states ``x̄_i`` (i = 1..N), inputs ``ǔ_j`` (j = 0..N−1) and θ.

    Parameters
    ----------
    n, m, n_theta, horizon : int
        Dimensions.
    n_shift : int, default 0
        Length q of the bound-shift vector Δ (see :class:`ConstraintRows`).
    """

    def __init__(self, n: int, m: int, n_theta: int, horizon: int, n_shift: int = 0) -> None:
        self.n, self.m, self.n_theta, self.N = n, m, n_theta, horizon
        self.n_shift = int(n_shift)
        self.width = horizon * n + horizon * m + n_theta
        self._G: list[FloatArray] = []
        self._lo: list[FloatArray] = []
        self._hi: list[FloatArray] = []
        self._S_lo: list[FloatArray] = []
        self._S_hi: list[FloatArray] = []
        self._labels: list[str] = []

    def _append(self, G: FloatArray, lo: FloatArray, hi: FloatArray, label: str,
                S_lo: FloatArray | None, S_hi: FloatArray | None) -> None:
        r, q = G.shape[0], self.n_shift
        self._G.append(G)
        self._lo.append(lo)
        self._hi.append(hi)
        self._S_lo.append(np.zeros((r, q)) if S_lo is None else as_matrix(S_lo, "S_lo", r, q))
        self._S_hi.append(np.zeros((r, q)) if S_hi is None else as_matrix(S_hi, "S_hi", r, q))
        self._labels.extend([label] * r)

    def state(
        self, i: int, F: FloatArray, lo: FloatArray, hi: FloatArray, label: str,
        F_theta: FloatArray | None = None, S_lo: FloatArray | None = None,
        S_hi: FloatArray | None = None,
    ) -> None:
        """``lo (+ S_lo Δ) ≤ F x̄_i (+ F_theta θ) ≤ hi (+ S_hi Δ)`` for ``1 ≤ i ≤ N``."""
        if not 1 <= i <= self.N:
            raise ValueError(f"state index must be in 1..{self.N}, got {i}")
        G = np.zeros((F.shape[0], self.width))
        G[:, (i - 1) * self.n : i * self.n] = F
        if F_theta is not None:
            G[:, self.width - self.n_theta :] = F_theta
        self._append(G, lo, hi, label, S_lo, S_hi)

    def input(
        self, j: int, F: FloatArray, lo: FloatArray, hi: FloatArray, label: str,
        S_lo: FloatArray | None = None, S_hi: FloatArray | None = None,
    ) -> None:
        """``lo (+ S_lo Δ) ≤ F ǔ_j ≤ hi (+ S_hi Δ)`` for ``0 ≤ j ≤ N−1``."""
        if not 0 <= j < self.N:
            raise ValueError(f"input index must be in 0..{self.N - 1}, got {j}")
        G = np.zeros((F.shape[0], self.width))
        off = self.N * self.n + j * self.m
        G[:, off : off + self.m] = F
        self._append(G, lo, hi, label, S_lo, S_hi)

    def build(self) -> ConstraintRows:
        """The collected rows."""
        q = self.n_shift
        if not self._G:
            return ConstraintRows(np.zeros((0, self.width)), np.zeros(0), np.zeros(0), (),
                                  np.zeros((0, q)), np.zeros((0, q)))
        return ConstraintRows(
            np.vstack(self._G), np.concatenate(self._lo), np.concatenate(self._hi),
            tuple(self._labels), np.vstack(self._S_lo), np.vstack(self._S_hi),
        )


# --------------------------------------------------------------------------- the QP


class RowData(NamedTuple):
    """Bounds of a set of rows of (15) as affine functions of ``x̂`` and the shift Δ.

    Row ``r`` holds when ``lo[r] + S_lo[r] Δ − E[r] x̂ ≤ (U μ)[r] ≤ hi[r] + S_hi[r] Δ − E[r] x̂``
    (for the fixed rows, whose ``U`` row is zero: ``lo + S_lo Δ ≤ E x̂ ≤ hi + S_hi Δ``).
    Read-only views (:meth:`CondensedLBMPC.row_data`).

    Examples
    --------
    >>> rows = ConstraintBuilder(1, 1, 1, 1)
    >>> rows.input(0, np.eye(1), np.array([-1.0]), np.array([1.0]), "U")
    >>> nom = nominal_prediction([[1.0]], [[1.0]], [0.0], [[0.0]], 1)
    >>> qp = CondensedLBMPC(nom, [[1.0]], [[1.0]], [[1.0]], 1, 1e-3, rows.build())
    >>> qp.row_data().hi.tolist(), qp.row_data(fixed=True).E.shape
    ([1.0], (0, 1))
    """

    E: FloatArray
    lo: FloatArray
    hi: FloatArray
    S_lo: FloatArray
    S_hi: FloatArray


class LsqTargetMaps(NamedTuple):
    """The affine maps of v₁ (27) (:meth:`CondensedLBMPC.target_maps`), read-only views.

    With ``Nn = N n`` state rows, ``Nm = N m`` input rows and the θ rows:
    ``v₁[:Nn+Nm] = Vx x̂ + v0``, plus ``Vxs x_s`` on the state rows, ``Vus u_s`` on the
    input rows, and ``v₁[Nn+Nm:] = sqrt_eps θ_sp``. ``Vx`` and ``v0`` of the state rows
    follow the learned model (:meth:`CondensedLBMPC.set_learned_model`).

    Examples
    --------
    >>> rows = ConstraintBuilder(1, 1, 1, 1)
    >>> nom = nominal_prediction([[1.0]], [[1.0]], [0.0], [[0.0]], 1)
    >>> qp = CondensedLBMPC(nom, [[1.0]], [[1.0]], [[1.0]], 1, 1e-2, rows.build())
    >>> round(qp.target_maps().sqrt_eps, 6), qp.target_maps().Vx.shape
    (0.1, (2, 1))
    """

    Vx: FloatArray
    v0: FloatArray
    Vxs: FloatArray
    Vus: FloatArray
    sqrt_eps: float


class CondensedLBMPC:
    """The condensed QP of eq. (12)–(15) in μ = (c_0, …, c_{N−1}, θ).

    Cost (12) plus ``ε‖θ − θ_sp‖²``:

        Σ_{j<N} ‖x̃_j − x_s‖²_Q + ‖ǔ_j − u_s‖²_R + ‖x̃_N − x_s‖²_P + ε‖θ − θ_sp‖²

    (R is the stage input weight as used in (12), e.g. 8·R_base for the quadrotor.)

    Parameters
    ----------
    nominal : NominalPrediction
        Maps of x̄ and ǔ.
    Q, R, P : array_like
        Stage and terminal weights (Q, P PSD; R PD).
    n_theta : int
        Dimension of θ.
    theta_weight : float
        ε > 0 of the θ regulariser (makes the QP strictly convex in θ).
    constraints : ConstraintRows
        The rows of (15) on ``w = (x̄_1..x̄_N, ǔ_0..ǔ_{N−1}, θ)``.
    structured : bool, default True
        Use the compiled refresh of :meth:`set_learned_model` when the nominal maps are
        block Toeplitz (:attr:`structured`); False always runs the generic block
        recursion (the reference the compiled path is tested against).

    Notes
    -----
    Per step: :meth:`set_learned_model` (only when β changed) recomputes the β
    dependent part ``T_c`` and the Hessian's state part; :meth:`cost_vectors` and
    :meth:`bounds` are matrix-vector products with precomputed matrices.
    """

    def __init__(
        self,
        nominal: NominalPrediction,
        Q: ArrayLike,
        R: ArrayLike,
        P: ArrayLike,
        n_theta: int,
        theta_weight: float,
        constraints: ConstraintRows,
        *,
        structured: bool = True,
    ) -> None:
        self.nominal = nominal
        n, m, N = nominal.n_states, nominal.n_inputs, nominal.horizon
        self.n, self.m, self.N, self.n_theta = n, m, N, int(n_theta)
        self.n_var = N * m + self.n_theta
        self.theta_weight = check_positive(theta_weight, "theta_weight")
        SQ = psd_sqrt(as_square(Q, "Q", n), "Q")
        SP = psd_sqrt(as_square(P, "P", n), "P")
        Rm = as_square(R, "R", m)
        if np.min(np.linalg.eigvalsh(0.5 * (Rm + Rm.T))) <= 0:
            raise ValueError("R must be symmetric positive definite")
        SR = psd_sqrt(Rm, "R")
        self.Q, self.R, self.P = frozen_array(Q), frozen_array(Rm), frozen_array(P)
        # Block-diagonal state weight roots for x̃_1..x̃_N (P on the last stage).
        self._SQ_blocks = np.stack([SQ] * (N - 1) + [SP])  # (N, n, n)
        SRbar = np.kron(np.eye(N), SR)
        # Input part of W₁ and of the Hessian: constant (ǔ does not depend on β).
        self._Wu = SRbar @ nominal.Uc  # (N m, N m)
        self._H_const = np.zeros((self.n_var, self.n_var))
        self._H_const[: N * m, : N * m] = 2.0 * (self._Wu.T @ self._Wu)
        self._H_const[N * m :, N * m :] = 2.0 * self.theta_weight * np.eye(self.n_theta)
        self._sqrt_eps = float(np.sqrt(self.theta_weight))
        # Stacked ǔ map (N, m, w) with w = n + N m + 1, input of the learned recursion.
        w = n + N * m + 1
        self._G = np.ascontiguousarray(
            np.concatenate([nominal.Ux, nominal.Uc, nominal.ua[:, None]], axis=1).reshape(N, m, w)
        )
        # Maps of the plan on (x̂, c, 1), stacked so that one matvec gives x̄, ǔ and x̃:
        # rows [x̄ (constant) | ǔ (constant) | x̃ (refreshed by set_learned_model)].
        nx = (N + 1) * n
        self._plan_maps = np.empty((2 * nx + N * m, w))
        self._plan_maps[:nx] = np.concatenate([nominal.Sx, nominal.Sc, nominal.s[:, None]],
                                              axis=1)
        self._plan_maps[nx : nx + N * m] = np.concatenate(
            [nominal.Ux, nominal.Uc, nominal.ua[:, None]], axis=1)
        self._M_flat = self._plan_maps[nx + N * m :]  # a contiguous view: all of x̃
        self._M = self._M_flat.reshape(N + 1, n, w)  # x̃ maps, refreshed by set_learned_model
        # --- per-step workspace of set_learned_model (allocated once) -----------------
        self._toeplitz = bool(structured) and _is_block_toeplitz(nominal.Uc, N, m)
        # Learned model of the last refresh; the x̃ maps are recomputed from it on demand.
        self._learned: tuple[FloatArray, FloatArray, FloatArray] | None = None
        self._M_stale = False
        if self._toeplitz:
            self._init_fast_learned(SQ, SP)
        self._Hs_buf = np.empty((N * m, N * m))
        self._z = np.empty(w)  # (x̂, c, 1) of the plan
        self._z[-1] = 1.0
        # v₁ is affine in (x̂, x_s, u_s, θ_sp): v₁ = V_x x̂ + V_s (x_s, u_s) + v₀ (+ √ε θ_sp).
        # The x_s and u_s maps are constant; the x̂ map and v₀ of the state rows depend
        # on β and are refreshed by set_learned_model.
        Nn, Nm = N * n, N * m
        self._Vxs = self._SQ_blocks.reshape(Nn, n).copy()  # S_Q (1 ⊗ I)
        self._Vus = np.kron(np.ones((N, 1)), SR)  # S_R (1 ⊗ I)
        self._Vx = np.zeros((Nn + Nm, n))
        self._Vx[Nn:] = -(SRbar @ nominal.Ux)
        self._v0 = np.zeros(Nn + Nm)
        self._v0[Nn:] = -(SRbar @ nominal.ua)
        self._W1 = np.zeros((N * n + N * m + self.n_theta, self.n_var))
        self._W1[N * n : N * n + N * m, : N * m] = self._Wu
        self._W1[N * n + N * m :, N * m :] = self._sqrt_eps * np.eye(self.n_theta)
        self._v1 = np.zeros(self._W1.shape[0])
        self._H = self._H_const.copy()
        # --- constraints: w = Wx x̂ + Wmu μ + w0 (constant maps) ----------------------
        Wmu = np.zeros((N * n + N * m + self.n_theta, self.n_var))
        Wmu[: N * n, : N * m] = nominal.Sc[n:]
        Wmu[N * n : N * n + N * m, : N * m] = nominal.Uc
        Wmu[N * n + N * m :, N * m :] = np.eye(self.n_theta)
        Wx = np.zeros((Wmu.shape[0], n))
        Wx[: N * n] = nominal.Sx[n:]
        Wx[N * n : N * n + N * m] = nominal.Ux
        w0 = np.zeros(Wmu.shape[0])
        w0[: N * n] = nominal.s[n:]
        w0[N * n : N * n + N * m] = nominal.ua
        if constraints.G.shape[1] != Wmu.shape[0]:
            raise ValueError(
                f"constraints must act on {Wmu.shape[0]} trajectory entries, "
                f"got {constraints.G.shape[1]}"
            )
        self.constraints = constraints
        A_all = constraints.G @ Wmu
        E_all = constraints.G @ Wx
        e_all = constraints.G @ w0
        scale = np.maximum(1.0, np.max(np.abs(constraints.G), axis=1)) if A_all.size else None
        moving = (
            np.max(np.abs(A_all), axis=1) > 1e-12 * scale
            if scale is not None
            else np.zeros(0, dtype=bool)
        )
        self._rows_qp = np.flatnonzero(moving)
        self._rows_fixed = np.flatnonzero(~moving)
        self.U = frozen_array(A_all[self._rows_qp])
        self._E = np.ascontiguousarray(E_all[self._rows_qp])
        self._lo = np.asarray(constraints.lo[self._rows_qp] - e_all[self._rows_qp])
        self._hi = np.asarray(constraints.hi[self._rows_qp] - e_all[self._rows_qp])
        self._E_fixed = np.ascontiguousarray(E_all[self._rows_fixed])
        self._lo_fixed = np.asarray(constraints.lo[self._rows_fixed] - e_all[self._rows_fixed])
        self._hi_fixed = np.asarray(constraints.hi[self._rows_fixed] - e_all[self._rows_fixed])
        self.qp_labels = tuple(constraints.labels[i] for i in self._rows_qp)
        self.fixed_labels = tuple(constraints.labels[i] for i in self._rows_fixed)
        # Bound shifts of the per-step vector Δ (ConstraintRows), QP and fixed rows.
        S_lo, S_hi = np.asarray(constraints.S_lo), np.asarray(constraints.S_hi)
        self.n_shift = int(S_lo.shape[1])
        self._S_lo = np.ascontiguousarray(S_lo[self._rows_qp])
        self._S_hi = np.ascontiguousarray(S_hi[self._rows_qp])
        self._S_lo_fixed = np.ascontiguousarray(S_lo[self._rows_fixed])
        self._S_hi_fixed = np.ascontiguousarray(S_hi[self._rows_fixed])
        self._bL = np.empty(self._rows_qp.size)
        self._bU = np.empty(self._rows_qp.size)
        self._have_model = False

    def _init_fast_learned(self, SQ: FloatArray, SP: FloatArray) -> None:
        """Buffers and gather indices of the structured :meth:`set_learned_model`.

        The ǔ map is block lower Toeplitz in c (ǔ_j depends on c_i through
        ``K Φ^{j−1−i} B``) and the learned model is time invariant, so x̃_j depends on
        c_i only through ``g_{j−i}``, ``g_k = ∂x̃_k/∂c_0``. The compiled
        :func:`lbmpc.mpc._kernels.refresh_groups` (one group: the whole system) runs the
        learned recursion on the columns ``(x̂, c_0, 1)`` only and sums the Hessian
        from products of the ``S g_k``; the state rows of W₁ (``S_j g_{j−i}``) and of
        V are then gathered from its outputs with precomputed indices.
        """
        n, m, N = self.n, self.m, self.N
        w = n + N * m + 1
        cols = np.r_[np.arange(n + m), w - 1]
        self._k_S = np.arange(n, dtype=np.int64)[None, :]
        self._k_I = np.arange(m, dtype=np.int64)[None, :]
        self._k_Gr = np.ascontiguousarray(self._G[:, :, cols][None])  # (1, N, m, n+m+1)
        # √2 S: the kernel's products are then 2 S'S, the Hessian's scale.
        self._k_SQ = np.ascontiguousarray(_SQRT2 * SQ)[None]
        self._k_SP = np.ascontiguousarray(_SQRT2 * SP)[None]
        self._k_Hc = np.ascontiguousarray(self._H_const)[None]
        size = 2 * (N + 1) * m * n
        self._k_SG_flat = np.zeros(size + 1)  # trailing 0: gather source of zero blocks
        self._k_SG = self._k_SG_flat[:size].reshape(1, 2, N + 1, m, n)
        self._k_NV = np.zeros((1, N, n, 2 * n + 1))
        self._k_H = np.zeros((1, self.n_var, self.n_var))
        self._k_blocks = np.full((1, n, n + m + 1), np.nan)  # the kernel's last model
        self._k_versions = np.zeros(1, dtype=np.int64)
        # W₁ state block [(j−1) n + r, i m + c] = (S_j g_{j−i})[r, c] for i < j, else 0,
        # with S_j = S_Q, and S_P on the last stage: SG[0, which, j − i, c, r].
        J = np.arange(1, N + 1)[:, None, None, None]
        R = np.arange(n)[None, :, None, None]
        Ii = np.arange(N)[None, None, :, None]
        C = np.arange(m)[None, None, None, :]
        which = (J == N).astype(np.intp)
        idx = (((which * (N + 1) + np.maximum(J - Ii, 0)) * m + C) * n + R)
        self._idx_W = np.where(Ii < J, idx, size).reshape(N * n, N * m)
        self._Wx_buf = np.empty((N * n, N * m))

    # ------------------------------------------------------------------ β-dependent part
    def set_learned_model(self, A_l: FloatArray, B_l: FloatArray, k_l: FloatArray) -> None:
        """Recompute the learned prediction (14) and the state part of W₁ and the Hessian.

        For the usual (block Toeplitz) nominal maps this is the compiled kernel plus two
        gathers into buffers made by the constructor (:meth:`_init_fast_learned`); the
        maps of x̃ (:meth:`learned_maps`, :meth:`plan`) are then computed on demand.
        """
        A_l = np.asarray(A_l, dtype=np.float64)
        B_l = np.asarray(B_l, dtype=np.float64)
        k_l = np.asarray(k_l, dtype=np.float64)
        n, m, N = self.n, self.m, self.N
        Nn, Nm = N * n, N * m
        W1 = self._W1
        if self._toeplitz:
            ABk = np.concatenate((A_l, B_l, k_l[:, None]), axis=1)
            _kernels.refresh_groups(ABk, self._k_S, self._k_I, self._k_Gr, self._k_SQ,
                                    self._k_SP, self._k_Hc, self._k_H, self._k_SG, self._k_NV,
                                    self._k_blocks, self._k_versions)
            np.copyto(self._H, self._k_H[0])
            Wx = self._Wx_buf
            np.take(self._k_SG_flat, self._idx_W, out=Wx, mode="clip")
            np.multiply(Wx, 1.0 / _SQRT2, out=W1[:Nn, :Nm])
            NV = self._k_NV.reshape(Nn, 2 * n + 1)  # −√2 V of the state rows
            np.multiply(NV[:, :n], -1.0 / _SQRT2, out=self._Vx[:Nn])
            np.multiply(NV[:, n], -1.0 / _SQRT2, out=self._v0[:Nn])
            self._learned = (A_l.copy(), B_l.copy(), k_l.copy())
            self._M_stale = True
        else:  # a hand-made NominalPrediction that is not block Toeplitz
            M = self._M
            _learned_recursion(A_l, B_l, k_l, self._G, M)
            self._M_stale = False
            Tc = M[1:, :, n : n + Nm]
            W1[:Nn, :Nm] = np.matmul(self._SQ_blocks, Tc).reshape(Nn, Nm)
            self._Vx[:Nn] = -np.matmul(self._SQ_blocks, M[1:, :, :n]).reshape(Nn, n)
            self._v0[:Nn] = -np.matmul(self._SQ_blocks, M[1:, :, -1:]).reshape(Nn)
            Wx = W1[:Nn, :Nm]
            Hs = self._Hs_buf
            np.matmul(Wx.T, Wx, out=Hs)
            Hs *= 2.0
            np.add(Hs, self._H_const[:Nm, :Nm], out=self._H[:Nm, :Nm])
        self._have_model = True

    def _x_tilde_maps(self) -> FloatArray:
        """The maps of x̃ (N+1, n, w), brought up to date if the kernel path left them."""
        if self._M_stale and self._learned is not None:
            _learned_recursion(*self._learned, self._G, self._M)
            self._M_stale = False
        return self._M

    @property
    def hessian(self) -> FloatArray:
        """Current Hessian W of (29) (½ convention), shape (n_var, n_var)."""
        return self._H

    @property
    def W1(self) -> FloatArray:
        """Current least-squares matrix W₁ of (27)."""
        return self._W1

    @property
    def structured(self) -> bool:
        """Whether :meth:`set_learned_model` takes the compiled structured refresh (the
        nominal maps are block Toeplitz and ``structured=True``); what the per-group
        split (:mod:`lbmpc.mpc.decoupled`) builds on."""
        return self._toeplitz

    @property
    def input_map(self) -> FloatArray:
        """The map of the planned inputs, ``ǔ_j = input_map[j] @ (x̂, c, 1)``: shape
        (N, m, n + N m + 1), read-only (constant in β)."""
        return _view(self._G)

    def target_maps(self) -> LsqTargetMaps:
        """The affine maps of v₁ (27) in ``(x̂, x_s, u_s, θ_sp)`` (:class:`LsqTargetMaps`,
        read-only views of the current ones: :meth:`lsq_target` evaluates them)."""
        return LsqTargetMaps(_view(self._Vx), _view(self._v0), _view(self._Vxs),
                             _view(self._Vus), self._sqrt_eps)

    @property
    def qp_rows(self) -> np.ndarray:
        """Indices into ``constraints`` of the rows passed to the solver (the rows of
        :attr:`U`, labelled :attr:`qp_labels`), read-only."""
        return _view(self._rows_qp)

    @property
    def fixed_rows(self) -> np.ndarray:
        """Indices into ``constraints`` of the rows μ cannot move (checked by
        :meth:`fixed_rows_ok`, labelled :attr:`fixed_labels`), read-only."""
        return _view(self._rows_fixed)

    def row_data(self, fixed: bool = False) -> RowData:
        """The bound maps of the QP rows (or, ``fixed=True``, of the fixed rows):
        :class:`RowData` of read-only views (:meth:`bounds` evaluates them)."""
        if fixed:
            return RowData(_view(self._E_fixed), _view(self._lo_fixed), _view(self._hi_fixed),
                           _view(self._S_lo_fixed), _view(self._S_hi_fixed))
        return RowData(_view(self._E), _view(self._lo), _view(self._hi), _view(self._S_lo),
                       _view(self._S_hi))

    def learned_maps(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Current ``(Tx, Tc, t)`` of ``x̃ = Tx x̂ + Tc c + t`` (copies, (N+1) n rows)."""
        n, N, m = self.n, self.N, self.m
        flat = self._x_tilde_maps().reshape((N + 1) * n, -1)
        return flat[:, :n].copy(), flat[:, n : n + N * m].copy(), flat[:, -1].copy()

    # ------------------------------------------------------------------ per-step vectors
    def lsq_target(
        self, x_hat: FloatArray, x_s: FloatArray, u_s: FloatArray, theta_sp: FloatArray
    ) -> FloatArray:
        """v₁ of (27) for the current estimate and target (W₁ from :meth:`set_learned_model`)."""
        if not self._have_model:
            raise RuntimeError("set_learned_model must be called before lsq_target")
        n, m, N = self.n, self.m, self.N
        Nn, Nm = N * n, N * m
        v1 = self._v1
        # −S_Q (Tx x̂ + t − 1⊗x_s) and −S_R (Ux x̂ + ua − 1⊗u_s), from precomputed maps.
        np.matmul(self._Vx, x_hat, out=v1[: Nn + Nm])
        v1[: Nn + Nm] += self._v0
        v1[:Nn] += self._Vxs @ x_s
        v1[Nn : Nn + Nm] += self._Vus @ u_s
        np.multiply(theta_sp, self._sqrt_eps, out=v1[Nn + Nm :])
        return self._v1

    def stage0_cost(self, x_hat: FloatArray, x_s: FloatArray) -> float:
        """The constant ``‖x̃_0 − x_s‖²_Q`` term of (12) (x̃_0 = x̂ does not depend on μ)."""
        d = x_hat - x_s
        return float(d @ self.Q @ d)

    def _delta(self, delta: FloatArray | None) -> FloatArray | None:
        if delta is None or self.n_shift == 0:
            return None
        d = np.asarray(delta, dtype=np.float64)
        if d.shape != (self.n_shift,):
            raise ValueError(f"delta must have shape ({self.n_shift},), got {d.shape}")
        return d

    def bounds(self, x_hat: FloatArray,
               delta: FloatArray | None = None) -> tuple[FloatArray, FloatArray]:
        """Row bounds ``(b_L, b_U)`` of (30) at the estimate ``x̂`` (buffers, reused).

        ``delta``: the bound-shift vector Δ of :class:`ConstraintRows` (None: zero).
        """
        Ex = self._E @ x_hat
        np.subtract(self._lo, Ex, out=self._bL)
        np.subtract(self._hi, Ex, out=self._bU)
        d = self._delta(delta)
        if d is not None:
            self._bL += self._S_lo @ d
            self._bU += self._S_hi @ d
        return self._bL, self._bU

    def fixed_rows_ok(self, x_hat: FloatArray, tol: float = 1e-9,
                      delta: FloatArray | None = None) -> bool:
        """Whether the rows that μ cannot move (e.g. x̄_1 positions) hold at ``x̂`` (and Δ)."""
        return self.fixed_violation(x_hat, delta) <= tol

    def fixed_violation(self, x_hat: FloatArray, delta: FloatArray | None = None) -> float:
        """Largest violation of the fixed rows at ``x̂`` (and Δ); 0 if none."""
        if self._rows_fixed.size == 0:
            return 0.0
        v = self._E_fixed @ x_hat
        lo, hi = self._lo_fixed, self._hi_fixed
        d = self._delta(delta)
        if d is not None:
            lo = lo + self._S_lo_fixed @ d
            hi = hi + self._S_hi_fixed @ d
        viol = np.maximum(lo - v, v - hi)
        return max(float(viol.max()), 0.0)

    def qp_rows_violation(self, mu: FloatArray) -> float:
        """Largest violation of the QP rows by μ at the x̂ of the last :meth:`bounds` call.

        The controller's hot path: uses the bounds ``b_L, b_U`` already computed for this
        x̂ (no ``E x̂`` product) and leaves out the fixed rows, which the caller checked
        with :meth:`fixed_rows_ok`. Equals :meth:`violation` up to round-off when those
        hold.
        """
        if not self._rows_qp.size:
            return 0.0
        r = self.U @ mu
        d = self._bL - r
        r -= self._bU
        np.maximum(d, r, out=d)
        return max(float(d.max()), 0.0)

    def violation(self, mu: FloatArray, x_hat: FloatArray,
                  delta: FloatArray | None = None) -> float:
        """Largest violation of any row of (15) (QP and fixed rows) by μ at ``x̂`` (and Δ)."""
        worst = 0.0
        dv = self._delta(delta)
        if self._rows_qp.size:
            Ex = self._E @ x_hat
            r = self.U @ mu
            r += Ex  # compare G w with the original bounds: one pass, no buffers touched
            lo, hi = self._lo, self._hi
            if dv is not None:
                lo = lo + self._S_lo @ dv
                hi = hi + self._S_hi @ dv
            d = lo - r
            np.maximum(d, r - hi, out=d)
            worst = float(d.max())
        worst = max(worst, self.fixed_violation(x_hat, delta))
        return max(worst, 0.0)

    # ------------------------------------------------------------------ plans
    def plan(
        self, mu: FloatArray, x_hat: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """``(c, θ, ǔ, x̄, x̃)`` of μ from ``x̂``.

        Shapes (N, m), (n_θ,), (N, m), (N+1, n), (N+1, n).
        """
        n, m, N = self.n, self.m, self.N
        c = mu[: N * m]
        z = self._z
        z[:n] = x_hat
        z[n:-1] = c
        nx = (N + 1) * n
        self._x_tilde_maps()  # x̃ rows of the plan maps up to date
        traj = self._plan_maps @ z  # x̄, ǔ, x̃ in one product (fresh array)
        x_bar = traj[:nx].reshape(N + 1, n)
        u_plan = traj[nx : nx + N * m].reshape(N, m)
        x_tilde = traj[nx + N * m :].reshape(N + 1, n)
        return c.reshape(N, m).copy(), mu[N * m :].copy(), u_plan, x_bar, x_tilde

    def lsq_objective(self, mu: FloatArray, v1: FloatArray) -> float:
        """``‖W₁μ − v₁‖²`` for the current W₁ (add :meth:`stage0_cost` for the value of 12)."""
        r = self._W1 @ mu - v1
        return float(r @ r)

    def cost(
        self, mu: FloatArray, x_hat: FloatArray, x_s: FloatArray, u_s: FloatArray,
        theta_sp: FloatArray,
    ) -> float:
        """Value of (12) (stage j = 0 included) plus the θ regulariser, from the plan."""
        _, theta, u_plan, _, x_tilde = self.plan(mu, x_hat)
        dx = x_tilde - x_s
        du = u_plan - u_s
        val = float(np.einsum("ij,jk,ik->", dx[:-1], self.Q, dx[:-1]))
        val += float(dx[-1] @ self.P @ dx[-1])
        val += float(np.einsum("ij,jk,ik->", du, self.R, du))
        dth = theta - theta_sp
        return val + self.theta_weight * float(dth @ dth)

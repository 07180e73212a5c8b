"""Compiled kernels of the Riccati path (:mod:`lbmpc.mpc.riccati`): a dual active-set
method whose Hessian solves are Riccati recursions, so that a step costs O(N).

Per group (the stacked, padded groups of :class:`lbmpc.mpc.decoupled.DecoupledQP`) the QP
is written in the plan's inputs ``ǔ_0..ǔ_{N−1}`` and θ instead of μ = (c, θ) (the map
``c_j = ǔ_j − K x̄_j`` is a bijection, so the optimum is the same point):

* cost: ``Σ_{j=1}^{N} ‖x̃_j − x_s‖²_{Q_j} + Σ_j ‖ǔ_j − u_s‖²_R + ε‖θ − θ_sp‖²`` with the
  learned prediction ``x̃_{j+1} = Ã x̃_j + B̃ ǔ_j + k̃`` from ``x̃_0 = x̂`` (Q_N = P);
  its Hessian in ǔ is factored by the backward Riccati recursion
  (:func:`factor`), and any solve with it is one backward and one forward sweep
  (:func:`sweep`), O(N (n² + n m)).
* rows: ``lo ≤ a_x'x̄_i + a_u'ǔ_j + a_θ'θ ≤ hi`` on the nominal prediction
  ``x̄_{j+1} = A x̄_j + B ǔ_j + k`` from ``x̄_0 = x̂``, each on one stage; all rows are
  evaluated by one nominal rollout (:func:`row_values`), and a row's gradient in ǔ is
  its adjoint recursion (computed once, :func:`row_gradients`).

The active-set method is the dual one of Goldfarb and Idnani (1983) in its range-space
form: the working set's matrix ``S = N_A' W⁻¹ N_A`` is kept with its Cholesky factor,
each entering row costs one Riccati solve, and it starts from the previous step's
working set (hot start). Outputs are laid out as the full condensed QP's (μ, row
multipliers with DAQP's sign: + on an upper bound, − on a lower one).

Conventions as in :mod:`lbmpc.mpc._kernels`: C-contiguous float64 and int64 arrays,
outputs written into arrays the caller owns, ``error_model="numpy"``.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from lbmpc._validation import FloatArray

__all__ = [
    "DENSE_FACTOR_MIN_STATES",
    "RICCATI_INFEASIBLE",
    "RICCATI_MAX_ITER",
    "RICCATI_NUMERICAL",
    "RICCATI_OPTIMAL",
    "extract_learned",
    "factor",
    "fixed_violation",
    "refactor_dense",
    "row_gradients",
    "scratch_length",
    "solve_groups",
    "sweep",
]

#: Status of a group's solve.
RICCATI_OPTIMAL = 1
RICCATI_INFEASIBLE = -1
RICCATI_MAX_ITER = -2
RICCATI_NUMERICAL = -3

# Without numba's reference counting (NRT): these kernels allocate nothing, and with it
# about a third of a solve was the atomic increments and decrements of the array views
# the loops take (measured with perf on the quadrotor's QPs: 25 → 18 µs a solve);
# a call from Python also skips the per-array MemInfo. ``_nrt`` is one of the options of
# numba's CPU target (numba.core.cpu); its underscore says it is not the stable API, so
# the tests run every kernel, and a numba without it fails the controller's warm-up
# loudly. An array temporary (``a[i] = a[i + 1]`` for a row) does not compile without
# NRT: those loops copy entry by entry. The one kernel that allocates (row_gradients,
# at construction) keeps NRT.
_jit = njit(cache=True, nogil=True, error_model="numpy", _nrt=False)  # type: ignore[call-overload]
_jit_alloc = njit(cache=True, nogil=True, error_model="numpy")

#: A row whose normal is this close to the span of the working set's normals (the share
#: of its W⁻¹-norm² left after projecting on them) counts as dependent on them.
_DEPENDENT = 1e-9

#: A violation this small (relative) of a row that depends on the working set is round-off,
#: not infeasibility (below the controller's default feasibility tolerance, 1e-6).
_ROUND_OFF = 1e-7


# ----------------------------------------------------------------------- small dense helpers
@_jit
def _chol_inplace(M: FloatArray, L: FloatArray) -> bool:
    """Lower Cholesky factor of the SPD ``M`` (m × m) into ``L``; False if not PD."""
    m = M.shape[0]
    for i in range(m):
        for j in range(i + 1):
            s = M[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            if i == j:
                if not s > 0.0:
                    return False
                L[i, i] = math.sqrt(s)
            else:
                L[i, j] = s / L[j, j]
        for j in range(i + 1, m):
            L[i, j] = 0.0
    return True


@_jit
def _chol_solve(L: FloatArray, b: FloatArray, out: FloatArray) -> None:
    """``out = (L L')⁻¹ b`` for a lower-triangular ``L`` (``out`` may be ``b``)."""
    m = L.shape[0]
    _lower_solve(m, L, b, out)
    _upper_solve(m, L, out, out)


# ----------------------------------------------------------------------- the Riccati factor
@_jit
def _spd_inverse(M: FloatArray, L: FloatArray, col: FloatArray, out: FloatArray) -> bool:
    """``out = M⁻¹`` through the Cholesky factor ``L`` of ``M`` (workspace, as ``col``),
    column by column; False if ``M`` is not positive definite."""
    m = M.shape[0]
    if not _chol_inplace(M, L):
        return False
    for j in range(m):
        for i in range(m):
            col[i] = 1.0 if i == j else 0.0
        _chol_solve(L, col, col)
        for i in range(m):
            out[i, j] = col[i]
    return True


@_jit
def extract_learned(ABk: FloatArray, S_idx: np.ndarray, I_idx: np.ndarray,
                    Al: FloatArray, Bl: FloatArray, kl: FloatArray) -> None:
    """Each group's learned ``Ã, B̃, k̃`` (padded) out of ``[A+F | B+H | k+z]`` (n, n+m+1)."""
    G, n = S_idx.shape
    m = I_idx.shape[1]
    nf = ABk.shape[0]
    mf = ABk.shape[1] - nf - 1
    for a in range(G):
        for i in range(n):
            si = S_idx[a, i]
            for j in range(n):
                sj = S_idx[a, j]
                Al[a, i, j] = ABk[si, sj] if si >= 0 and sj >= 0 else 0.0
            for j in range(m):
                Bl[a, i, j] = ABk[si, nf + I_idx[a, j]] if si >= 0 else 0.0
            kl[a, i] = ABk[si, nf + mf] if si >= 0 else 0.0


@_jit
def factor(Al: FloatArray, Bl: FloatArray, kl: FloatArray, Qw: FloatArray, Pw: FloatArray,
           Rw: FloatArray, n: int, Sm: FloatArray, Hinv: FloatArray, Hzx: FloatArray,
           Kfb: FloatArray, Sk: FloatArray, SA: FloatArray, SB: FloatArray, Hzz: FloatArray,
           Lz: FloatArray, col: FloatArray) -> bool:
    """Backward Riccati recursion of the learned cost's Hessian in ǔ (one group).

    With stage weights ``2Q`` (``2P`` on x̃_N) and ``2R`` (the ½-convention Hessian):
    ``S_N = 2P``; for j = N−1..0: ``Hzz_j = 2R + B̃'S_{j+1}B̃`` (its inverse into
    ``Hinv[j]``, through its Cholesky factor), ``Hzx_j = B̃'S_{j+1}Ã``, the feedback
    ``Kfb_j = Hzz_j⁻¹Hzx_j`` and ``S_j = 2Q + Ã'S_{j+1}Ã − Hzx_j'Kfb_j``; ``Sk[j] = S_j k̃``.
    Only the first ``n`` states are used (the others are a group's padding: no
    dynamics, weight or row). ``SA``, ``SB``, ``Hzz``, ``Lz``, ``col`` are workspace.
    False if a ``Hzz_j`` is not positive definite (it is, for R ≻ 0, unless the numbers
    are not finite).
    """
    # Loops in i-k-j order: the innermost runs along a row (contiguous), so that LLVM
    # vectorises it for the larger systems.
    N = Hinv.shape[0]
    m = Bl.shape[1]
    for i in range(n):
        for j in range(n):
            Sm[N, i, j] = 2.0 * Pw[i, j]
    for jj in range(N - 1, -1, -1):
        S1 = Sm[jj + 1]
        H = Hzx[jj]
        # SA = S1 Ã, SB = S1 B̃
        for i in range(n):
            for j in range(n):
                SA[i, j] = 0.0
            for j in range(m):
                SB[i, j] = 0.0
            for k in range(n):
                sik = S1[i, k]
                for j in range(n):
                    SA[i, j] += sik * Al[k, j]
                for j in range(m):
                    SB[i, j] += sik * Bl[k, j]
        # Hzz = 2R + B̃'SB, Hzx = SB'Ã (= B̃'S1Ã, S1 symmetric)
        for i in range(m):
            for j in range(m):
                Hzz[i, j] = 2.0 * Rw[i, j]
            for j in range(n):
                H[i, j] = 0.0
        for k in range(n):
            for i in range(m):
                bki = Bl[k, i]
                ski = SB[k, i]
                for j in range(m):
                    Hzz[i, j] += bki * SB[k, j]
                for j in range(n):
                    H[i, j] += ski * Al[k, j]
        for i in range(m):  # symmetric up to round-off
            for j in range(i):
                h = 0.5 * (Hzz[i, j] + Hzz[j, i])
                Hzz[i, j] = h
                Hzz[j, i] = h
        Hi = Hinv[jj]
        if m == 1:
            if not Hzz[0, 0] > 0.0:
                return False
            Hi[0, 0] = 1.0 / Hzz[0, 0]
        elif not _spd_inverse(Hzz, Lz, col, Hi):
            return False
        Kf = Kfb[jj]
        for i in range(m):
            for j in range(n):
                Kf[i, j] = 0.0
            for k in range(m):
                hik = Hi[i, k]
                for j in range(n):
                    Kf[i, j] += hik * H[k, j]
        if jj == 0:
            break
        # S_j = 2Q + Ã'SA − Hzx'Kfb, then symmetrised
        Sj = Sm[jj]
        for i in range(n):
            for j in range(n):
                Sj[i, j] = 2.0 * Qw[i, j]
        for k in range(n):
            for i in range(n):
                aki = Al[k, i]
                for j in range(n):
                    Sj[i, j] += aki * SA[k, j]
        for k in range(m):
            for i in range(n):
                hki = H[k, i]
                for j in range(n):
                    Sj[i, j] -= hki * Kf[k, j]
        for i in range(n):
            for j in range(i):
                h = 0.5 * (Sj[i, j] + Sj[j, i])
                Sj[i, j] = h
                Sj[j, i] = h
    for jj in range(1, N + 1):
        for i in range(n):
            t = 0.0
            for k in range(n):
                t += Sm[jj, i, k] * kl[k]
            Sk[jj, i] = t
    return True


#: Groups of at least this many states (and no padding) are factored by
#: :func:`refactor_dense` (BLAS products) instead of :func:`factor`'s loops: measured on
#: the 2-core benchmark VM, the loops are faster up to about 12 states (BLAS 0.8× there),
#: BLAS 1.2–1.3× at 16–24 states (m = n/2 to n/4).
DENSE_FACTOR_MIN_STATES = 16


@_jit
def _block_moved(a: int, blocks: FloatArray, Al: FloatArray, Bl: FloatArray,
                 kl: FloatArray, n: int, m: int) -> bool:
    """Whether group ``a``'s learned block differs from the one it was last factored at."""
    for i in range(n):
        for j in range(n):
            if blocks[a, i, j] != Al[a, i, j]:
                return True
        for j in range(m):
            if blocks[a, i, n + j] != Bl[a, i, j]:
                return True
        if blocks[a, i, n + m] != kl[a, i]:
            return True
    return False


@_jit
def _keep_block(a: int, blocks: FloatArray, Al: FloatArray, Bl: FloatArray, kl: FloatArray,
                n: int, m: int) -> None:
    """Remember group ``a``'s learned block as the one its factor is of."""
    for i in range(n):
        for j in range(n):
            blocks[a, i, j] = Al[a, i, j]
        for j in range(m):
            blocks[a, i, n + j] = Bl[a, i, j]
        blocks[a, i, n + m] = kl[a, i]


@_jit_alloc
def refactor_dense(ABk: FloatArray, S_idx: np.ndarray, I_idx: np.ndarray, Al: FloatArray,
                   Bl: FloatArray, kl: FloatArray, blocks: FloatArray, Qw: FloatArray,
                   Pw: FloatArray, Rw: FloatArray, Sm: FloatArray, Hinv: FloatArray,
                   Hzx: FloatArray, Kfb: FloatArray, Sk: FloatArray) -> None:
    """The groups' learned blocks out of ``ABk`` and the factor of each group whose block
    moved, the recursion of :func:`factor` with its products by BLAS (``np.dot`` into
    the factor's arrays; the same quantities to round-off). For groups without padding
    (every state real); a group whose ``Hzz_j`` is not positive definite gets its
    block marked (NaN) so that :func:`solve_groups` reports it. With reference counting:
    numba's ``np.dot`` returns its output array.
    """
    extract_learned(ABk, S_idx, I_idx, Al, Bl, kl)
    G, n = S_idx.shape
    m = I_idx.shape[1]
    N = Hinv.shape[1]
    SA, SB, HK = np.empty((n, n)), np.empty((n, m)), np.empty((n, n))
    Hzz, Lz, col = np.empty((m, m)), np.empty((m, m)), np.empty(m)
    for a in range(G):
        if not _block_moved(a, blocks, Al, Bl, kl, n, m):
            continue
        A_, B_ = Al[a], Bl[a]
        ok = True
        Sm[a, N] = 2.0 * Pw[a]
        for jj in range(N - 1, -1, -1):
            S1 = Sm[a, jj + 1]
            H = Hzx[a, jj]
            np.dot(S1, A_, SA)
            np.dot(S1, B_, SB)
            np.dot(B_.T, SB, Hzz)
            np.dot(SB.T, A_, H)
            for i in range(m):
                for j in range(i + 1):
                    h = 0.5 * (Hzz[i, j] + Hzz[j, i]) + 2.0 * Rw[a, i, j]
                    Hzz[i, j] = h
                    Hzz[j, i] = h
            Hi = Hinv[a, jj]
            if not _spd_inverse(Hzz, Lz, col, Hi):
                ok = False
                break
            np.dot(Hi, H, Kfb[a, jj])
            if jj == 0:
                break
            Sj = Sm[a, jj]
            np.dot(A_.T, SA, Sj)
            np.dot(H.T, Kfb[a, jj], HK)
            for i in range(n):
                for j in range(i + 1):
                    h = 0.5 * ((Sj[i, j] - HK[i, j]) + (Sj[j, i] - HK[j, i])) + 2.0 * Qw[a, i, j]
                    Sj[i, j] = h
                    Sj[j, i] = h
        if not ok:
            blocks[a, 0, 0] = math.nan  # solve_groups: numerical trouble; refactor next time
            continue
        for jj in range(1, N + 1):
            for i in range(n):
                t = 0.0
                for k in range(n):
                    t += Sm[a, jj, i, k] * kl[a, k]
                Sk[a, jj, i] = t
        _keep_block(a, blocks, Al, Bl, kl, n, m)


@_jit
def sweep(Al: FloatArray, Bl: FloatArray, kl: FloatArray, Hinv: FloatArray, Hzx: FloatArray,
          Kfb: FloatArray, Sk: FloatArray, qx: FloatArray, ru: FloatArray, x0: FloatArray,
          affine: bool, u_out: FloatArray, lw: FloatArray, s: FloatArray, sh: FloatArray,
          x: FloatArray, xn: FloatArray, hz: FloatArray) -> None:
    """Minimiser of ``½ǔ'Wǔ + Σ_j (qx_j'x̃_j + ru_j'ǔ_j)`` over ǔ, through the factor.

    ``x̃_0 = x0`` and, if ``affine``, ``x̃_{j+1} = Ãx̃_j + B̃ǔ_j + k̃`` (else without
    ``k̃``); ``qx`` (N+1, n) (row 0 unused), ``ru`` (N, m). Writes ``u_out`` (N, m);
    ``lw`` (N, m) and the vectors are workspace. The solve ``W z = g`` is the call with
    ``qx = 0``, ``ru = −g``, ``x0 = 0``, ``affine = False``.
    """
    N = Hinv.shape[0]
    n = Al.shape[0]
    m = Bl.shape[1]
    for i in range(n):
        s[i] = qx[N, i]
    for jj in range(N - 1, -1, -1):
        for i in range(n):
            sh[i] = s[i] + Sk[jj + 1, i] if affine else s[i]
        for i in range(m):
            hz[i] = ru[jj, i]
        for k in range(n):  # hz = B̃'ŝ + r_j
            shk = sh[k]
            for i in range(m):
                hz[i] += Bl[k, i] * shk
        for i in range(m):  # l_j = −Hzz⁻¹ hz
            t = 0.0
            for k in range(m):
                t -= Hinv[jj, i, k] * hz[k]
            lw[jj, i] = t
        if jj == 0:
            break
        for i in range(n):  # s_j = q_j + Ã'ŝ + Hzx'l_j
            s[i] = qx[jj, i]
        for k in range(n):
            shk = sh[k]
            for i in range(n):
                s[i] += Al[k, i] * shk
        for k in range(m):
            lk = lw[jj, k]
            for i in range(n):
                s[i] += Hzx[jj, k, i] * lk
    for i in range(n):
        x[i] = x0[i]
    for jj in range(N):
        for i in range(m):
            t = lw[jj, i]
            for k in range(n):
                t -= Kfb[jj, i, k] * x[k]
            u_out[jj, i] = t
        for i in range(n):
            t = kl[i] if affine else 0.0
            for k in range(n):
                t += Al[i, k] * x[k]
            for k in range(m):
                t += Bl[i, k] * u_out[jj, k]
            xn[i] = t
        for i in range(n):
            x[i] = xn[i]


# ----------------------------------------------------------------------- rows
@_jit_alloc
def row_gradients(A0: FloatArray, B0: FloatArray, n_rows: np.ndarray, rx_stage: np.ndarray,
                  rx: FloatArray, ru_stage: np.ndarray, ru: FloatArray, gu: FloatArray) -> None:
    """Each row's gradient in ǔ (G, r_max, N, m): the adjoint of the nominal prediction.

    Row ``a_x'x̄_i + a_u'ǔ_j``: ``λ_i = a_x``, ``λ_l = A'λ_{l+1}``; ``∂/∂ǔ_l = B'λ_{l+1}``
    for ``l < i``, plus ``a_u`` at ``l = j``.
    """
    G = gu.shape[0]
    n = A0.shape[1]
    m = B0.shape[2]
    lam = np.empty(n)
    lam2 = np.empty(n)
    for a in range(G):
        for r in range(n_rows[a]):
            gu[a, r] = 0.0
            i = rx_stage[a, r]
            if i > 0:
                for k in range(n):
                    lam[k] = rx[a, r, k]
                for l_ in range(i - 1, -1, -1):
                    for q in range(m):
                        t = 0.0
                        for k in range(n):
                            t += B0[a, k, q] * lam[k]
                        gu[a, r, l_, q] = t
                    for k in range(n):
                        t = 0.0
                        for p in range(n):
                            t += A0[a, p, k] * lam[p]
                        lam2[k] = t
                    for k in range(n):
                        lam[k] = lam2[k]
            j = ru_stage[a, r]
            if j >= 0:
                for q in range(m):
                    gu[a, r, j, q] += ru[a, r, q]


@_jit
def _rollout(A0: FloatArray, B0: FloatArray, k0: FloatArray, x0: FloatArray, u: FloatArray,
             affine: bool, xb: FloatArray) -> None:
    """Nominal prediction ``xb`` (N+1, n) from ``x0`` under ``u`` (N, m)."""
    N = u.shape[0]
    n = A0.shape[0]
    m = B0.shape[1]
    for i in range(n):
        xb[0, i] = x0[i]
    for jj in range(N):
        for i in range(n):
            t = k0[i] if affine else 0.0
            for k in range(n):
                t += A0[i, k] * xb[jj, k]
            for k in range(m):
                t += B0[i, k] * u[jj, k]
            xb[jj + 1, i] = t


@_jit
def _row_values(nr: int, rx_stage: np.ndarray, rx: FloatArray, ru_stage: np.ndarray,
                ru: FloatArray, rt: FloatArray, xb: FloatArray, u: FloatArray,
                th: FloatArray, vals: FloatArray) -> None:
    """Values of the first ``nr`` rows at the prediction ``xb``, inputs ``u`` and ``th``."""
    n = xb.shape[1]
    m = u.shape[1]
    nt = th.shape[0]
    for r in range(nr):
        t = 0.0
        i = rx_stage[r]
        if i > 0:
            for k in range(n):
                t += rx[r, k] * xb[i, k]
        j = ru_stage[r]
        if j >= 0:
            for k in range(m):
                t += ru[r, k] * u[j, k]
        for k in range(nt):
            t += rt[r, k] * th[k]
        vals[r] = t


@_jit
def _grad_dot(gu: FloatArray, rt: FloatArray, zu: FloatArray, zt: FloatArray) -> float:
    """``g'z`` of a row's gradient ``(gu, rt)`` and a direction ``(zu, zt)``."""
    N, m = gu.shape
    t = 0.0
    for jj in range(N):
        for k in range(m):
            t += gu[jj, k] * zu[jj, k]
    for k in range(zt.shape[0]):
        t += rt[k] * zt[k]
    return t


# ----------------------------------------------------------------------- one group's QP
@_jit
def _direction(a: int, r: int, side: float, gu: FloatArray, rt: FloatArray, eps: float,
               Al: FloatArray, Bl: FloatArray, kl: FloatArray, Hinv: FloatArray,
               Hzx: FloatArray, Kfb: FloatArray, Sk: FloatArray, qx0: FloatArray,
               ru_w: FloatArray,
               zero_n: FloatArray, zu: FloatArray, zt: FloatArray, lw: FloatArray,
               v1: FloatArray, v2: FloatArray, v3: FloatArray, v4: FloatArray,
               hz: FloatArray) -> None:
    """``z = W⁻¹ n`` for the row's normal ``n = side · g_r`` (θ part ``n_θ / 2ε``)."""
    N, m = ru_w.shape
    for jj in range(N):
        for k in range(m):
            ru_w[jj, k] = -side * gu[a, r, jj, k]
    sweep(Al[a], Bl[a], kl[a], Hinv[a], Hzx[a], Kfb[a], Sk[a], qx0, ru_w, zero_n, False, zu,
          lw, v1, v2, v3, v4, hz)
    for k in range(zt.shape[0]):
        zt[k] = side * rt[a, r, k] / (2.0 * eps)


@_jit
def _rebuild_cholesky(q: int, Smat: FloatArray, Lc: FloatArray) -> int:
    """Cholesky factor of the leading q × q block of ``Smat`` into ``Lc``; the index of
    the first pivot that is not positive (−1 if none)."""
    for i in range(q):
        for j in range(i + 1):
            s = Smat[i, j]
            for k in range(j):
                s -= Lc[i, k] * Lc[j, k]
            if i == j:
                if not s > _DEPENDENT * max(Smat[i, i], 1e-300):
                    return i
                Lc[i, i] = math.sqrt(s)
            else:
                Lc[i, j] = s / Lc[j, j]
    return -1


@_jit
def _lower_solve(q: int, Lc: FloatArray, b: FloatArray, out: FloatArray) -> None:
    for i in range(q):
        s = b[i]
        for k in range(i):
            s -= Lc[i, k] * out[k]
        out[i] = s / Lc[i, i]


@_jit
def _upper_solve(q: int, Lc: FloatArray, b: FloatArray, out: FloatArray) -> None:
    for i in range(q - 1, -1, -1):
        s = b[i]
        for k in range(i + 1, q):
            s -= Lc[k, i] * out[k]
        out[i] = s / Lc[i, i]


@_jit
def _remove_active(k: int, q: int, act_row: np.ndarray, act_side: FloatArray,
                   lam: FloatArray, Zu: FloatArray, Zt: FloatArray, Smat: FloatArray,
                   dvec: FloatArray) -> None:
    """Drop entry k of the working set (q entries) from every array that follows it."""
    for i in range(k, q - 1):
        act_row[i] = act_row[i + 1]
        act_side[i] = act_side[i + 1]
        lam[i] = lam[i + 1]
        dvec[i] = dvec[i + 1]
        # Entry by entry: an array assignment would need a temporary (NRT).
        for j in range(Zu.shape[1]):
            for c in range(Zu.shape[2]):
                Zu[i, j, c] = Zu[i + 1, j, c]
        for j in range(Zt.shape[1]):
            Zt[i, j] = Zt[i + 1, j]
    for i in range(k, q - 1):
        for j in range(q):
            Smat[i, j] = Smat[i + 1, j]
    for i in range(q - 1):
        for j in range(k, q - 1):
            Smat[i, j] = Smat[i, j + 1]


@_jit
def _point_from_multipliers(q: int, lam: FloatArray, Zu: FloatArray, Zt: FloatArray,
                            u_unc: FloatArray, th_unc: FloatArray, u: FloatArray,
                            th: FloatArray) -> None:
    """``(ǔ, θ) = (ǔ_unc, θ_unc) + Σ_{i<q} λ_i z_i``, the minimiser on the working set."""
    N, m = u.shape
    for jj in range(N):
        for k in range(m):
            t = u_unc[jj, k]
            for i in range(q):
                t += lam[i] * Zu[i, jj, k]
            u[jj, k] = t
    for k in range(th.shape[0]):
        t = th_unc[k]
        for i in range(q):
            t += lam[i] * Zt[i, k]
        th[k] = t


@_jit
def _bound_of(side: float, lo: float, hi: float) -> float:
    return lo if side > 0 else hi


#: Workspace vectors of :func:`solve_groups` (name, shape in terms of N, n, m, nt, cap):
#: one float buffer of :func:`scratch_length` entries, sliced in this order.
_SCRATCH = ("qx", "qx0", "ruw", "lw", "zero_n", "v1", "v2", "v3", "v4", "hz", "xg", "xsg",
            "usg", "spg", "zpu", "zpt", "zu_dir", "zt_dir", "dvec", "wvec", "rvec", "rhs",
            "SA", "SB", "Hzz", "col", "Lz")


@_jit
def scratch_length(N: int, n: int, m: int, nt: int, cap: int) -> int:
    """Length of :func:`solve_groups`' workspace buffer (entries of ``_SCRATCH``)."""
    return (2 * (N + 1) * n + 2 * N * m + 5 * n + m + 2 * n + m + nt + N * m + nt + N * m
            + nt + 4 * cap + n * n + n * m + m * m + m + m * m)


@_jit
def fixed_violation(E: FloatArray, lo: FloatArray, hi: FloatArray, S_lo: FloatArray,
                    S_hi: FloatArray, x_hat: FloatArray, delta: FloatArray) -> float:
    """Largest violation of the rows no input can move, ``lo + S_lo Δ ≤ E x̂ ≤ hi + S_hi Δ``
    (0 if none; inf if x̂ is not finite)."""
    worst = 0.0
    for r in range(E.shape[0]):
        v = 0.0
        for k in range(E.shape[1]):
            v += E[r, k] * x_hat[k]
        a = lo[r]
        b = hi[r]
        for k in range(delta.shape[0]):
            a += S_lo[r, k] * delta[k]
            b += S_hi[r, k] * delta[k]
        if v - v != 0.0:
            return math.inf
        worst = max(worst, a - v, v - b)
    return worst


@_jit
def solve_groups(
    # constant data
    A0: FloatArray, B0: FloatArray, k0: FloatArray, Kp: FloatArray, Qw: FloatArray,
    Pw: FloatArray, Rw: FloatArray, eps: float, S_idx: np.ndarray, I_idx: np.ndarray,
    T_idx: np.ndarray, n_real: np.ndarray, n_rows: np.ndarray, rx_stage: np.ndarray,
    rx: FloatArray, ru_stage: np.ndarray, ru: FloatArray, rt: FloatArray, rlo: FloatArray,
    rhi: FloatArray, rSlo: FloatArray, rShi: FloatArray, gu: FloatArray, mu_idx: np.ndarray,
    row_global: np.ndarray,
    # learned model and its factor (refreshed here when ``model_changed``)
    ABk: FloatArray, model_changed: bool, Al: FloatArray, Bl: FloatArray, kl: FloatArray,
    blocks: FloatArray, Sm: FloatArray, Hinv: FloatArray, Hzx: FloatArray, Kfb: FloatArray,
    Sk: FloatArray,
    # this step
    x_hat: FloatArray, x_s: FloatArray, u_s: FloatArray, theta_sp: FloatArray,
    delta: FloatArray, ptol: float, max_iter: int,
    # working sets (kept between calls)
    n_act: np.ndarray, act_row: np.ndarray, act_side: FloatArray, lam: FloatArray,
    # workspace
    Zu: FloatArray, Zt: FloatArray, Smat: FloatArray, Lc: FloatArray, bounds: FloatArray,
    vals: FloatArray, u: FloatArray, th: FloatArray, u_unc: FloatArray, xb: FloatArray,
    xt: FloatArray, scratch: FloatArray,
    # outputs
    mu: FloatArray, y: FloatArray, status: np.ndarray, iters: np.ndarray,
    objective: FloatArray, max_viol: FloatArray,
) -> tuple[int, int, int, float, float]:
    """Solve every group's QP (dual active set, Riccati solves), outputs in the full layout.

    ``status[a]`` is one of the ``RICCATI_*`` codes; on success ``mu`` (full μ) and
    ``y`` (full row multipliers, DAQP's sign) hold group a's part, ``objective[a]`` is
    its ``½μ'Wμ + v'μ`` and ``max_viol[a]`` the largest violation of its rows.
    ``bounds`` (2, G, r_max) receives this step's lower and upper row bounds and
    ``vals`` the rows' values at the solution. Returns the number of
    groups that failed, the first failure's status (1 if none), the iterations summed,
    the objective summed and the largest row violation of the successful groups.
    """
    G = A0.shape[0]
    n = A0.shape[1]
    m = B0.shape[2]
    nt = T_idx.shape[1]
    N = Hinv.shape[1]
    q_sh = rSlo.shape[2]
    nvm = Zu.shape[1]
    # workspace views of the one buffer, in the order of _SCRATCH
    o = 0
    qx = scratch[o : o + (N + 1) * n].reshape((N + 1, n))
    o += (N + 1) * n
    qx0 = scratch[o : o + (N + 1) * n].reshape((N + 1, n))
    o += (N + 1) * n
    ruw = scratch[o : o + N * m].reshape((N, m))
    o += N * m
    lw = scratch[o : o + N * m].reshape((N, m))
    o += N * m
    zero_n = scratch[o : o + n]
    o += n
    v1 = scratch[o : o + n]
    o += n
    v2 = scratch[o : o + n]
    o += n
    v3 = scratch[o : o + n]
    o += n
    v4 = scratch[o : o + n]
    o += n
    hz = scratch[o : o + m]
    o += m
    xg = scratch[o : o + n]
    o += n
    xsg = scratch[o : o + n]
    o += n
    usg = scratch[o : o + m]
    o += m
    spg = scratch[o : o + nt]
    o += nt
    zpu = scratch[o : o + N * m].reshape((N, m))
    o += N * m
    zpt = scratch[o : o + nt]
    o += nt
    zu_dir = scratch[o : o + N * m].reshape((N, m))
    o += N * m
    zt_dir = scratch[o : o + nt]
    o += nt
    dvec = scratch[o : o + nvm]
    o += nvm
    wvec = scratch[o : o + nvm]
    o += nvm
    rvec = scratch[o : o + nvm]
    o += nvm
    rhs = scratch[o : o + nvm]
    o += nvm
    SA = scratch[o : o + n * n].reshape((n, n))
    o += n * n
    SB = scratch[o : o + n * m].reshape((n, m))
    o += n * m
    Hzz = scratch[o : o + m * m].reshape((m, m))
    o += m * m
    col = scratch[o : o + m]
    o += m
    Lz = scratch[o : o + m * m].reshape((m, m))
    qx0[:] = 0.0
    zero_n[:] = 0.0
    qx[0] = 0.0
    lo_b = bounds[0]
    hi_b = bounds[1]
    n_failed = 0
    first_bad = RICCATI_OPTIMAL
    it_total = 0
    obj_total = 0.0
    worst = 0.0
    if model_changed:
        extract_learned(ABk, S_idx, I_idx, Al, Bl, kl)
    for a in range(G):
        status[a] = RICCATI_NUMERICAL
        iters[a] = 0
        max_viol[a] = 0.0
        objective[a] = math.nan
        result = _solve_group(
            a, A0, B0, k0, Kp, Qw, Pw, Rw, eps, S_idx, I_idx, T_idx, n_real, n_rows,
            rx_stage, rx, ru_stage, ru, rt, rlo, rhi, rSlo, rShi, gu, mu_idx, row_global,
            model_changed, Al, Bl, kl, blocks, Sm, Hinv, Hzx, Kfb, Sk, x_hat, x_s, u_s, theta_sp,
            delta, ptol, max_iter, n_act, act_row, act_side, lam, Zu, Zt, Smat, Lc, lo_b,
            hi_b, vals, u, th, u_unc, xb, xt, mu, y, iters, objective, max_viol,
            qx, qx0, ruw, lw, zero_n, v1, v2, v3, v4, hz, xg, xsg, usg, spg, zpu, zpt,
            zu_dir, zt_dir, dvec, wvec, rvec, rhs, SA, SB, Hzz, col, Lz, N, n, m, nt,
            q_sh, nvm)
        status[a] = result
        it_total += iters[a]
        if result == RICCATI_OPTIMAL:
            obj_total += objective[a]
            worst = max(worst, max_viol[a])
        else:
            n_act[a] = 0
            n_failed += 1
            if first_bad == RICCATI_OPTIMAL:
                first_bad = result
    return n_failed, first_bad, it_total, obj_total, worst


@_jit
def _solve_group(
    a: int, A0: FloatArray, B0: FloatArray, k0: FloatArray, Kp: FloatArray, Qw: FloatArray,
    Pw: FloatArray, Rw: FloatArray, eps: float, S_idx: np.ndarray, I_idx: np.ndarray,
    T_idx: np.ndarray, n_real: np.ndarray, n_rows: np.ndarray, rx_stage: np.ndarray,
    rx: FloatArray, ru_stage: np.ndarray, ru: FloatArray, rt: FloatArray, rlo: FloatArray,
    rhi: FloatArray, rSlo: FloatArray, rShi: FloatArray, gu: FloatArray, mu_idx: np.ndarray,
    row_global: np.ndarray, model_changed: bool, Al: FloatArray, Bl: FloatArray,
    kl: FloatArray, blocks: FloatArray, Sm: FloatArray, Hinv: FloatArray, Hzx: FloatArray,
    Kfb: FloatArray, Sk: FloatArray, x_hat: FloatArray, x_s: FloatArray, u_s: FloatArray,
    theta_sp: FloatArray, delta: FloatArray, ptol: float, max_iter: int, n_act: np.ndarray,
    act_row: np.ndarray, act_side: FloatArray, lam: FloatArray, Zu: FloatArray,
    Zt: FloatArray, Smat: FloatArray, Lc: FloatArray, lo_b: FloatArray, hi_b: FloatArray,
    vals: FloatArray, u: FloatArray, th: FloatArray, u_unc: FloatArray,
    xb: FloatArray, xt: FloatArray, mu: FloatArray, y: FloatArray, iters: np.ndarray,
    objective: FloatArray, max_viol: FloatArray, qx: FloatArray, qx0: FloatArray,
    ruw: FloatArray, lw: FloatArray, zero_n: FloatArray, v1: FloatArray, v2: FloatArray,
    v3: FloatArray, v4: FloatArray, hz: FloatArray, xg: FloatArray, xsg: FloatArray,
    usg: FloatArray, spg: FloatArray, zpu: FloatArray, zpt: FloatArray, zu_dir: FloatArray,
    zt_dir: FloatArray, dvec: FloatArray, wvec: FloatArray, rvec: FloatArray,
    rhs: FloatArray, SA: FloatArray, SB: FloatArray, Hzz: FloatArray,
    col: FloatArray, Lz: FloatArray, N: int, n: int, m: int, nt: int, q_sh: int,
    nvm: int,
) -> int:
    """Group ``a`` of :func:`solve_groups`; its status."""
    # ---- the factor, if this group's learned model moved
    if model_changed:
        if _block_moved(a, blocks, Al, Bl, kl, n, m):
            if not factor(Al[a], Bl[a], kl[a], Qw[a], Pw[a], Rw[a], n_real[a], Sm[a], Hinv[a],
                          Hzx[a], Kfb[a], Sk[a], SA, SB, Hzz, Lz, col):
                blocks[a, 0, 0] = math.nan  # refactor next time
                return RICCATI_NUMERICAL
            _keep_block(a, blocks, Al, Bl, kl, n, m)
    elif blocks[a, 0, 0] != blocks[a, 0, 0]:  # never factored, or the factor failed (NaN)
        return RICCATI_NUMERICAL
    # ---- this step's group data
    for i in range(n):
        si = S_idx[a, i]
        xg[i] = x_hat[si] if si >= 0 else 0.0
        xsg[i] = x_s[si] if si >= 0 else 0.0
    for i in range(m):
        usg[i] = u_s[I_idx[a, i]]
    for i in range(nt):
        spg[i] = theta_sp[T_idx[a, i]]
    nr = n_rows[a]
    for r in range(nr):
        lo = rlo[a, r]
        hi = rhi[a, r]
        for k in range(q_sh):
            lo += rSlo[a, r, k] * delta[k]
            hi += rShi[a, r, k] * delta[k]
        lo_b[a, r] = lo
        hi_b[a, r] = hi
        if lo > hi + ptol:
            return RICCATI_INFEASIBLE  # crossed bounds: no point can hold the row
    # ---- unconstrained minimiser: tracking terms of x_s, u_s
    for jj in range(1, N + 1):
        W_ = Qw[a] if jj < N else Pw[a]
        for i in range(n):
            t = 0.0
            for k in range(n):
                t += W_[i, k] * xsg[k]
            qx[jj, i] = -2.0 * t
    for jj in range(N):
        for i in range(m):
            t = 0.0
            for k in range(m):
                t += Rw[a, i, k] * usg[k]
            ruw[jj, i] = -2.0 * t
    sweep(Al[a], Bl[a], kl[a], Hinv[a], Hzx[a], Kfb[a], Sk[a], qx, ruw, xg, True, u_unc[a],
          lw, v1, v2, v3, v4, hz)
    # the rows at the unconstrained minimiser (ǔ_unc, θ_sp)
    for k in range(nt):
        th[a, k] = spg[k]
    _rollout(A0[a], B0[a], k0[a], xg, u_unc[a], True, xb[a])
    _row_values(nr, rx_stage[a], rx[a], ru_stage[a], ru[a], rt[a], xb[a], u_unc[a], th[a],
                vals[a])
    # ---- hot start: the previous working set, its directions and multipliers
    q = n_act[a]
    for i in range(q):
        _direction(a, act_row[a, i], act_side[a, i], gu, rt, eps, Al, Bl, kl, Hinv, Hzx, Kfb, Sk,
                   qx0, ruw, zero_n, Zu[a, i], Zt[a, i], lw, v1, v2, v3, v4, hz)
    for i in range(q):
        ri = act_row[a, i]
        for j in range(i + 1):
            sv = act_side[a, i] * _grad_dot(gu[a, ri], rt[a, ri], Zu[a, j], Zt[a, j])
            Smat[a, i, j] = sv
            Smat[a, j, i] = sv
    while q > 0:
        bad = _rebuild_cholesky(q, Smat[a], Lc[a])
        if bad >= 0:  # a dependent row in the working set: drop it
            _remove_active(bad, q, act_row[a], act_side[a], lam[a], Zu[a], Zt[a], Smat[a],
                           dvec)
            q -= 1
            continue
        # S λ = b_A − N_A' x_unc = side (bound − value at x_unc)
        for i in range(q):
            ri = act_row[a, i]
            sd = act_side[a, i]
            rhs[i] = sd * (_bound_of(sd, lo_b[a, ri], hi_b[a, ri]) - vals[a, ri])
        _lower_solve(q, Lc[a], rhs, wvec)
        _upper_solve(q, Lc[a], wvec, rvec)
        worst = -1
        wv = 0.0
        for i in range(q):
            if rvec[i] < wv:
                wv = rvec[i]
                worst = i
        if worst < 0:
            for i in range(q):
                lam[a, i] = rvec[i]
            break
        _remove_active(worst, q, act_row[a], act_side[a], lam[a], Zu[a], Zt[a], Smat[a],
                       dvec)
        q -= 1
    # x = x_unc + Σ λ_i z_i (the rows' values are those at x_unc if the set is empty)
    fresh = q == 0
    exact = True  # the point is x_unc + Σ λ_i z_i exactly (no running update since)
    _point_from_multipliers(q, lam[a], Zu[a], Zt[a], u_unc[a], spg, u[a], th[a])
    # ---- Goldfarb–Idnani iterations
    it = 0
    p = -1
    p_side = 0.0
    viol_p = 0.0
    lam_p = 0.0
    delta_p = 0.0
    result = RICCATI_MAX_ITER
    while it < max_iter:
        it += 1
        if p < 0:
            if not fresh:
                _rollout(A0[a], B0[a], k0[a], xg, u[a], True, xb[a])
                _row_values(nr, rx_stage[a], rx[a], ru_stage[a], ru[a], rt[a], xb[a], u[a],
                            th[a], vals[a])
            fresh = False
            best = ptol
            for r in range(nr):
                v_lo = lo_b[a, r] - vals[a, r]
                v_hi = vals[a, r] - hi_b[a, r]
                sc = 1.0 + abs(vals[a, r])
                if v_lo > best * sc or v_hi > best * sc:
                    sd = 1.0 if v_lo > v_hi else -1.0
                    taken = False
                    for i in range(q):
                        if act_row[a, i] == r and act_side[a, i] == sd:
                            taken = True
                    if taken:
                        continue
                    best = max(v_lo, v_hi) / sc
                    p = r
                    p_side = sd
            if p < 0:
                if exact:
                    result = RICCATI_OPTIMAL
                    break
                # No row violated at the running point. The running updates of x and λ
                # drift (most on long or degenerate sequences): the equality-constrained
                # minimiser of this working set again, S λ = side (bound − row(x_unc)),
                # x = x_unc + Σ λ_i z_i, and its rows checked once more.
                for i in range(q):
                    ri = act_row[a, i]
                    sd = act_side[a, i]
                    at_unc = vals[a, ri]
                    for jj in range(N):
                        for k in range(m):
                            at_unc += gu[a, ri, jj, k] * (u_unc[a, jj, k] - u[a, jj, k])
                    for k in range(nt):
                        at_unc += rt[a, ri, k] * (spg[k] - th[a, k])
                    rhs[i] = sd * (_bound_of(sd, lo_b[a, ri], hi_b[a, ri]) - at_unc)
                _lower_solve(q, Lc[a], rhs, wvec)
                _upper_solve(q, Lc[a], wvec, rvec)
                for i in range(q):
                    lam[a, i] = max(rvec[i], 0.0)
                _point_from_multipliers(q, lam[a], Zu[a], Zt[a], u_unc[a], spg, u[a], th[a])
                exact = True
                it -= 1  # a check, not an iteration
                continue
            exact = False
            viol_p = p_side * (_bound_of(p_side, lo_b[a, p], hi_b[a, p]) - vals[a, p])
            lam_p = 0.0
            _direction(a, p, p_side, gu, rt, eps, Al, Bl, kl, Hinv, Hzx, Kfb, Sk, qx0, ruw, zero_n,
                       zpu, zpt, lw, v1, v2, v3, v4, hz)
            delta_p = p_side * _grad_dot(gu[a, p], rt[a, p], zpu, zpt)
            for i in range(q):
                dvec[i] = act_side[a, i] * _grad_dot(gu[a, act_row[a, i]],
                                                     rt[a, act_row[a, i]], zpu, zpt)
        # directions: r = S⁻¹ d, curvature δ = n_p'z_p − d'S⁻¹d
        _lower_solve(q, Lc[a], dvec, wvec)
        _upper_solve(q, Lc[a], wvec, rvec)
        curv = delta_p
        for i in range(q):
            curv -= wvec[i] * wvec[i]
        for jj in range(N):
            for k in range(m):
                t = zpu[jj, k]
                for i in range(q):
                    t -= rvec[i] * Zu[a, i, jj, k]
                zu_dir[jj, k] = t
        for k in range(nt):
            t = zpt[k]
            for i in range(q):
                t -= rvec[i] * Zt[a, i, k]
            zt_dir[k] = t
        # the step: full (row p becomes active) or partial (a row leaves)
        t1 = math.inf
        # n_p independent of the working set (at most N m + n_θ rows can be): a full step
        # exists. Else only a partial step (a row leaves), or the QP is infeasible.
        if q < N * m + nt and curv > _DEPENDENT * max(delta_p, 1e-300):
            t1 = max(viol_p, 0.0) / curv
        t2 = math.inf
        kb = -1
        for i in range(q):
            if rvec[i] > 1e-14:
                ti = lam[a, i] / rvec[i]
                if ti < t2:
                    t2 = ti
                    kb = i
        if t1 == math.inf and t2 == math.inf:
            # A row that depends on the working set and cannot be moved toward: infeasible
            # — unless its violation is round-off of an ill-conditioned working set (e.g.
            # the other side of an active equality, off by ~1e-9 at the exact point).
            bound_p = _bound_of(p_side, lo_b[a, p], hi_b[a, p])
            small = viol_p <= _ROUND_OFF * (1.0 + abs(bound_p))
            result = RICCATI_OPTIMAL if small else RICCATI_INFEASIBLE
            break
        t = min(t1, t2)
        if t1 < math.inf:
            for jj in range(N):
                for k in range(m):
                    u[a, jj, k] += t * zu_dir[jj, k]
            for k in range(nt):
                th[a, k] += t * zt_dir[k]
        for i in range(q):
            lam[a, i] -= t * rvec[i]
        lam_p += t
        if t1 < math.inf:
            viol_p -= t * curv  # n_p'z = curv: what is left of the violation after the step
        if t1 <= t2:
            if q >= nvm:
                result = RICCATI_NUMERICAL
                break
            act_row[a, q] = p
            act_side[a, q] = p_side
            lam[a, q] = lam_p
            for jj in range(N):
                for k in range(m):
                    Zu[a, q, jj, k] = zpu[jj, k]
            for k in range(nt):
                Zt[a, q, k] = zpt[k]
            for i in range(q):
                Smat[a, q, i] = dvec[i]
                Smat[a, i, q] = dvec[i]
                Lc[a, q, i] = wvec[i]
            Smat[a, q, q] = delta_p
            Lc[a, q, q] = math.sqrt(curv)
            q += 1
            p = -1
        else:
            _remove_active(kb, q, act_row[a], act_side[a], lam[a], Zu[a], Zt[a], Smat[a],
                           dvec)
            q -= 1
            if q > 0 and _rebuild_cholesky(q, Smat[a], Lc[a]) >= 0:
                result = RICCATI_NUMERICAL
                break
    iters[a] = it
    if result != RICCATI_OPTIMAL:
        return result
    n_act[a] = q
    # ---- the solution: x_unc + Σ λ_i z_i, whose rows the last check evaluated (xb, vals)
    worst_v = 0.0
    for r in range(nr):
        v_ = vals[a, r]
        if v_ - v_ != 0.0:
            n_act[a] = 0
            return RICCATI_NUMERICAL
        worst_v = max(worst_v, lo_b[a, r] - v_, v_ - hi_b[a, r])
    max_viol[a] = worst_v
    # μ of the full QP: c_j = ǔ_j − K x̄_j, θ
    for jj in range(N):
        for i in range(m):
            t = u[a, jj, i]
            for k in range(n):
                t -= Kp[a, i, k] * xb[a, jj, k]
            mu[mu_idx[a, jj * m + i]] = t
    for k in range(nt):
        mu[mu_idx[a, N * m + k]] = th[a, k]
    for r in range(nr):
        y[row_global[a, r]] = 0.0
    for i in range(q):
        y[row_global[a, act_row[a, i]]] = -act_side[a, i] * lam[a, i]
    # objective ½μ'Wμ + v'μ = cost(μ) − cost(μ = 0) (the learned cost of the group)
    objective[a] = _objective(A0[a], B0[a], k0[a], Kp[a], Al[a], Bl[a], kl[a], Qw[a], Pw[a],
                              Rw[a], eps, xg, xsg, usg, spg, u[a], th[a], xt[a], v1, v2,
                              v3, v4, zu_dir[0])
    return RICCATI_OPTIMAL


@_jit
def _objective(A0: FloatArray, B0: FloatArray, k0: FloatArray, Kp: FloatArray,
               Al: FloatArray, Bl: FloatArray, kl: FloatArray, Qw: FloatArray,
               Pw: FloatArray, Rw: FloatArray, eps: float, x0: FloatArray, xs: FloatArray,
               us: FloatArray, sp: FloatArray, u: FloatArray, th: FloatArray,
               xt: FloatArray, xn: FloatArray, xz: FloatArray, xzn: FloatArray,
               xnn: FloatArray, uz: FloatArray) -> float:
    """``cost(ǔ, θ) − cost(μ = 0)`` of one group (= ``½μ'Wμ + v'μ`` of the condensed QP),
    in one pass: the learned prediction under ``u`` (in ``xt``) and, for μ = 0 (c = 0,
    θ = 0), the nominal closed loop ``x̄_{j+1} = A x̄_j + B K x̄_j + k`` with the learned
    prediction under ``ǔ_j = K x̄_j`` (in ``xz``; ``xn``, ``xzn``, ``xnn``, ``uz`` are
    workspace)."""
    N, m = u.shape
    n = Al.shape[0]
    for i in range(n):
        xt[0, i] = x0[i]
        xn[i] = x0[i]  # x̄ of μ = 0
        xz[i] = x0[i]  # x̃ of μ = 0
    total = 0.0
    for jj in range(N):
        for i in range(m):
            t = 0.0
            for k in range(n):
                t += Kp[i, k] * xn[k]
            uz[i] = t
        for i in range(m):
            for k in range(m):
                total += ((u[jj, i] - us[i]) * Rw[i, k] * (u[jj, k] - us[k])
                          - (uz[i] - us[i]) * Rw[i, k] * (uz[k] - us[k]))
        for i in range(n):
            t = kl[i]
            tz = kl[i]
            tn = k0[i]
            for k in range(n):
                t += Al[i, k] * xt[jj, k]
                tz += Al[i, k] * xz[k]
                tn += A0[i, k] * xn[k]
            for k in range(m):
                t += Bl[i, k] * u[jj, k]
                tz += Bl[i, k] * uz[k]
                tn += B0[i, k] * uz[k]
            xt[jj + 1, i] = t
            xzn[i] = tz
            xnn[i] = tn
        W_ = Qw if jj + 1 < N else Pw
        for i in range(n):
            ei = xt[jj + 1, i] - xs[i]
            fi = xzn[i] - xs[i]
            for k in range(n):
                total += (ei * W_[i, k] * (xt[jj + 1, k] - xs[k])
                          - fi * W_[i, k] * (xzn[k] - xs[k]))
        for i in range(n):
            xz[i] = xzn[i]
            xn[i] = xnn[i]
    for k in range(th.shape[0]):
        total += eps * ((th[k] - sp[k]) ** 2 - sp[k] ** 2)
    return total

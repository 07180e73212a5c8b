"""Compiled kernels of the controller's real-time path (numba).

The 40 Hz step works on matrices of a few dozen entries, where a numpy call costs more
than its arithmetic: the dual EKF update, the learned-model refresh of the per-axis QPs,
the learned steady-state target and the per-step vectors, bounds and checks are
therefore each one compiled function over preallocated arrays. They are pure functions
of their arguments (outputs are written into arrays the caller owns), with no Python
objects, and are tested against the numpy reference code they replace.

Compilation is lazy (first call) and cached on disk (``cache=True``), so importing this
module compiles nothing; the classes that use the kernels call them once when they are
built, so the first control period does not pay for compilation. A real compilation
(the first run after an install) is logged to the ``"lbmpc"`` logger with its time by
the classes' warm-up (:func:`lbmpc._compilation.logged`; the command line prints a
notice). All float arrays are C-contiguous float64 and all index arrays int64, which keeps one compiled
specialisation per kernel. ``error_model="numpy"``: a division by zero gives inf/NaN
(caught by the finiteness checks) instead of raising inside the loop.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from lbmpc._validation import FloatArray

__all__ = [
    "CH_ACCEPTED",
    "CH_GATED",
    "CH_IMPLAUSIBLE",
    "CH_MISSING",
    "CH_STALE",
    "EKF_BAD_INPUT",
    "EKF_CLIPPED",
    "EKF_DISCARDED",
    "EKF_REINIT",
    "EKF_REJECTED",
    "EKF_REPAIR",
    "EKF_STATE_CLIPPED",
    "STAGE_CROSSED",
    "STAGE_FIXED_VIOLATED",
    "beta_moved",
    "command_and_snapshot",
    "dual_ekf_update",
    "ekf_work_lengths",
    "first_command",
    "input_box",
    "learned_block",
    "learned_target",
    "nominal_target",
    "oracle_block",
    "owned",
    "plan_and_objective",
    "propagate_error_covariance",
    "refresh_groups",
    "rows_hold",
    "rows_hold_shifted",
    "screen_measurement",
    "stacked_violation",
    "stage_vectors",
    "target_work_length",
]

_jit = njit(cache=True, nogil=True, error_model="numpy")
# The per-step kernels that allocate nothing, without numba's reference counting (NRT): a
# call from Python then costs ~20 ns per array argument instead of ~70 (no MemInfo per
# array), and the loops skip the increments and decrements of the views they take. See
# lbmpc.mpc._riccati_kernels for the option. numba compiles a kernel's callees with the
# kernel's flags and refuses an allocation there too: the dual EKF update and all it
# calls work in the two workspaces of DualEKF (ekf_work_lengths); an array temporary
# (``a[i] = b[j]`` on rows, a mask like ``status == 0``, ``x.copy()``) is a loop instead.
_jit_no_nrt = njit(cache=True, nogil=True, error_model="numpy", _nrt=False)  # type: ignore[call-overload]


def owned(a: object, dtype: type = np.float64) -> np.ndarray:
    """A private, writable, C-contiguous copy of ``a`` for a kernel argument.

    Kernels are compiled per argument type (dtype, layout, read-only flag): passing
    only such copies keeps one specialisation per kernel, also for a copied or unpickled
    object (``copy.deepcopy`` drops the read-only flag of the arrays it copies).
    """
    return np.array(a, dtype=dtype, order="C", copy=True)

#: Flags returned by :func:`dual_ekf_update` (bits).
EKF_REJECTED = 1  # at least one channel rejected (missing, implausible, stale or gated)
EKF_CLIPPED = 2  # bound() of eq. (25) was active
EKF_REPAIR = 4  # the new P3 is not positive definite (Cholesky failed): caller repairs it
EKF_DISCARDED = 8  # the update overflowed and was replaced by a prediction-only step
EKF_BAD_INPUT = 16  # u has a non-finite entry: nothing was changed
EKF_REINIT = 32  # a channel has been gated out ``reinit_after`` times in a row: re-initialise
EKF_STATE_CLIPPED = 64  # a state estimate (e.g. a disturbance) was clipped into its bounds
EKF_RETURNED = 128  # a channel came back after a gap: covariance-weighted correction
EKF_BAD_WORKSPACE = 256  # the workspaces are shorter than ekf_work_lengths: nothing was changed

#: Per-channel screening codes written by :func:`dual_ekf_update` into ``status``.
CH_ACCEPTED = 0
CH_MISSING = 1  # non-finite value (dropout)
CH_IMPLAUSIBLE = 2  # outside the channel's plausibility bounds
CH_STALE = 3  # bit-identical to the previous sample ``stale_after`` times in a row
CH_GATED = 4  # innovation beyond ``gate`` standard deviations of its prediction

#: Flags returned by :func:`stage_vectors` (bits).
STAGE_CROSSED = 1  # some row has b_L > b_U (written as b_L = b_U)
STAGE_FIXED_VIOLATED = 2  # a row that μ cannot move is violated at x̂


# ----------------------------------------------------------------------------- helpers
@_jit_no_nrt
def _is_positive_definite(S: FloatArray, work: FloatArray) -> bool:
    """Whether the Cholesky factorisation of symmetric ``S`` succeeds (as LAPACK potrf),
    on its support: rows and columns that are exactly zero (frozen parameters, with zero
    prior variance and random walk) are left out. ``work``: p² entries (the factor)."""
    p = S.shape[0]
    L = work[: p * p].reshape((p, p))
    L[:, :] = 0.0
    for j in range(p):
        zero = True
        for k in range(p):
            if S[j, k] != 0.0:
                zero = False
                break
        if zero:
            continue
        d = S[j, j]
        for k in range(j):
            d -= L[j, k] * L[j, k]
        if not d > 0.0:  # also catches NaN
            return False
        ljj = math.sqrt(d)
        L[j, j] = ljj
        for i in range(j + 1, p):
            s = S[i, j]
            for k in range(j):
                s -= L[i, k] * L[j, k]
            L[i, j] = s / ljj
    return True


@_jit_no_nrt
def _all_finite(a: FloatArray) -> bool:
    for v in a.flat:  # noqa: SIM110 (a loop compiles to a tight loop in numba)
        if not math.isfinite(v):
            return False
    return True


@_jit_no_nrt
def _masked_inverse(Xi: FloatArray, status: np.ndarray, out: FloatArray, work: FloatArray,
                    iwork: np.ndarray) -> bool:
    """Inverse of the accepted block of Ξ (channels with ``status == CH_ACCEPTED``) into
    ``out`` (zeros on rejected rows/columns).

    Gauss–Jordan with partial pivoting on the accepted channels only (a handful of
    them); False if that block is singular. ``work``: 2 ny² entries, ``iwork``: ny.
    """
    ny = Xi.shape[0]
    idx = iwork[:ny]
    k = 0
    for r in range(ny):
        if status[r] == CH_ACCEPTED:
            idx[k] = r
            k += 1
    M = work[: 2 * k * k].reshape((k, 2 * k))
    M[:, :] = 0.0
    for a in range(k):
        for b in range(k):
            M[a, b] = Xi[idx[a], idx[b]]
        M[a, k + a] = 1.0
    for col in range(k):
        piv = col
        best = abs(M[col, col])
        for r in range(col + 1, k):
            if abs(M[r, col]) > best:
                best, piv = abs(M[r, col]), r
        if not best > 0.0:
            return False
        if piv != col:
            for j in range(2 * k):
                t = M[col, j]
                M[col, j] = M[piv, j]
                M[piv, j] = t
        d = M[col, col]
        for j in range(2 * k):
            M[col, j] /= d
        for r in range(k):
            if r != col:
                f = M[r, col]
                if f != 0.0:
                    for j in range(2 * k):
                        M[r, j] -= f * M[col, j]
    out[:, :] = 0.0
    for a in range(k):
        for b in range(k):
            out[idx[a], idx[b]] = M[a, k + b]
    return True




# ----------------------------------------------------------------------------- dual EKF
@_jit_no_nrt
def _predict_only(Z: FloatArray, ABk: FloatArray, work: FloatArray) -> None:
    """Replace an overflowing update by the prediction ``ABk [x̂; u; 1]`` (if finite).
    ``work``: n entries."""
    n, w = ABk.shape
    pred = work[:n]
    pred[:] = 0.0
    for i in range(n):
        for c in range(w):
            pred[i] += ABk[i, c] * Z[c, 0]
    if _all_finite(pred):
        for i in range(n):
            Z[i, 0] = pred[i]


@_jit_no_nrt
def screen_measurement(
    y: FloatArray, x_hat: FloatArray, C: FloatArray, Pe: FloatArray, Pe_ss: FloatArray,
    R_meas: FloatArray, gate: float, y_lo: FloatArray, y_hi: FloatArray, y_prev: FloatArray,
    same_count: np.ndarray, stale_after: int, suspect_after: int, reject_run: np.ndarray,
    zeta: FloatArray, status: np.ndarray,
) -> int:
    """Per-channel screening of ``y`` against the prediction ``C x̂``; returns the number
    of accepted channels.

    Writes the innovation ``zeta`` (eq. 20; 0 on rejected channels) and the channel codes
    ``status`` (``CH_*``). A channel is *missing* if non-finite, *implausible* outside
    ``[y_lo, y_hi]``, *stale* if bit-identical to the previous sample ``stale_after``
    times in a row (0 disables), *gated* if ``|ζ_r| > gate·σ_r`` with
    ``σ_r² = (C Pe C')_rr + R_meas_r`` (the predicted innovation variance of the state
    observer plus the sensor noise). A channel gated ``suspect_after`` times in a row
    (0: never) is tested against the steady-state ``Pe_ss`` instead: ``Pe`` grows while
    the channel is left out, and an inconsistent sensor must not get back in through
    the gate it opened itself (it returns by re-initialisation, or inside the steady
    gate). ``same_count`` and ``reject_run`` (consecutive gated samples) are updated;
    ``y_prev`` becomes ``y``.
    """
    ny, n = C.shape
    n_acc = 0
    for r in range(ny):
        v = y[r]
        if v == y_prev[r]:
            same_count[r] += 1
        else:
            same_count[r] = 0
        y_prev[r] = v
        s = v
        for c in range(n):
            s -= C[r, c] * x_hat[c]
        code = CH_ACCEPTED
        if not math.isfinite(v):
            code = CH_MISSING
        elif v < y_lo[r] or v > y_hi[r]:
            code = CH_IMPLAUSIBLE
        elif stale_after > 0 and same_count[r] >= stale_after:
            code = CH_STALE
        else:
            P = Pe_ss if 0 < suspect_after <= reject_run[r] else Pe
            var = R_meas[r]
            for a in range(n):
                ca = C[r, a]
                if ca != 0.0:
                    for b in range(n):
                        var += ca * P[a, b] * C[r, b]
            if not abs(s) <= gate * math.sqrt(max(var, 0.0)):  # NaN is gated out too
                code = CH_GATED
        status[r] = code
        if code == CH_ACCEPTED:
            zeta[r] = s
            reject_run[r] = 0
            n_acc += 1
        else:
            zeta[r] = 0.0
            if code == CH_GATED:
                reject_run[r] += 1
    return n_acc


@_jit_no_nrt
def returning_channel(zeta: FloatArray, status: np.ndarray, C: FloatArray, Pe_ss: FloatArray,
                      R_meas: FloatArray, gate: float) -> bool:
    """Whether an accepted channel's innovation is beyond the steady-state gate (it got in
    only because ``Pe`` grew while it, or another channel, was left out)."""
    ny, n = C.shape
    for r in range(ny):
        if status[r] != CH_ACCEPTED:
            continue
        var = R_meas[r]
        for a in range(n):
            ca = C[r, a]
            if ca != 0.0:
                for b in range(n):
                    var += ca * Pe_ss[a, b] * C[r, b]
        if abs(zeta[r]) > gate * math.sqrt(max(var, 0.0)):
            return True
    return False


@_jit_no_nrt
def covariance_correction(Z: FloatArray, Pe: FloatArray, C: FloatArray, status: np.ndarray,
                          zeta: FloatArray, R_meas: FloatArray, work: FloatArray,
                          iwork: np.ndarray) -> bool:
    """Measurement update of x̂ (column 0 of ``Z``) and ``Pe`` with the accepted channels:
    ``x̂ ← x̂ + L ζ``, ``Pe ← (I − L C_s) Pe (I − L C_s)' + L R_s L'`` (Joseph form of
    ``Pe − L C_s Pe``), ``L = Pe C_s' (C_s Pe C_s' + R_s)⁻¹``.

    The fixed observer gain K̂ is tuned for the small innovations of steady operation
    (its lateral velocity gain is 18 s⁻¹: 0.3 m of drift after a dropout would become a
    5 m/s velocity error); after a gap the innovation is weighted by the covariance the
    gap built up instead. False (nothing changed) if the innovation covariance is
    singular or the result not finite. ``work``: 4 ny² + 2 ny n + n + 3 n² entries, ``iwork``:
    ny.
    """
    ny, n = C.shape
    o = 0
    S = work[o : o + ny * ny].reshape((ny, ny))
    o += ny * ny
    CP = work[o : o + ny * n].reshape((ny, n))
    o += ny * n
    Si = work[o : o + ny * ny].reshape((ny, ny))
    o += ny * ny
    Lt = work[o : o + ny * n].reshape((ny, n))
    o += ny * n
    x_new = work[o : o + n]
    o += n
    P_new = work[o : o + n * n].reshape((n, n))
    o += n * n
    IA = work[o : o + n * n].reshape((n, n))
    o += n * n
    T = work[o : o + n * n].reshape((n, n))
    o += n * n
    S[:, :] = 0.0
    CP[:, :] = 0.0
    for r in range(ny):
        if status[r] != CH_ACCEPTED:
            continue
        for j in range(n):
            s = 0.0
            for a in range(n):
                if C[r, a] != 0.0:
                    s += C[r, a] * Pe[a, j]
            CP[r, j] = s
    for r in range(ny):
        if status[r] != CH_ACCEPTED:
            continue
        for q in range(ny):
            if status[q] != CH_ACCEPTED:
                continue
            s = R_meas[r] if r == q else 0.0
            for j in range(n):
                s += CP[r, j] * C[q, j]
            S[r, q] = s
    Si[:, :] = 0.0
    if not _masked_inverse(S, status, Si, work[o:], iwork):
        return False
    # Lt = Si CP (ny × n): L' on the accepted rows, zero elsewhere. A loop, not BLAS: a
    # kernel without NRT cannot call numba's np.dot (it returns an array); this path runs
    # only when a channel returns after a gap.
    for r in range(ny):
        for j in range(n):
            Lt[r, j] = 0.0
        for q in range(ny):
            a = Si[r, q]
            if a != 0.0:
                for j in range(n):
                    Lt[r, j] += a * CP[q, j]
    for i in range(n):
        s = Z[i, 0]
        for r in range(ny):
            s += Lt[r, i] * zeta[r]
        x_new[i] = s
    # Joseph form, Pe ← (I − L C_s) Pe (I − L C_s)' + L R_s L': positive semi-definite by
    # construction. The short form Pe − L C_s Pe is the same in exact arithmetic but
    # cancels when Pe ≫ R (a long gap): eigenvalues of −124 for Pe ~ 1e15, R = 0.1.
    for i in range(n):
        for k in range(n):
            t = 1.0 if i == k else 0.0
            for r in range(ny):
                if status[r] == CH_ACCEPTED:
                    t -= Lt[r, i] * C[r, k]
            IA[i, k] = t
    for i in range(n):
        for j in range(n):
            t = 0.0
            for k in range(n):
                t += IA[i, k] * Pe[k, j]
            T[i, j] = t
    for i in range(n):
        for j in range(i, n):
            t = 0.0
            for k in range(n):
                t += T[i, k] * IA[j, k]
            for r in range(ny):
                if status[r] == CH_ACCEPTED:
                    t += Lt[r, i] * R_meas[r] * Lt[r, j]
            P_new[i, j] = t
            P_new[j, i] = t
    if not (_all_finite(x_new) and _all_finite(P_new)):
        return False
    for i in range(n):
        Z[i, 0] = x_new[i]
        for j in range(n):
            Pe[i, j] = P_new[i, j]
    return True


@_jit_no_nrt
def _propagate_error_covariance(
    Pe: FloatArray, AF: FloatArray, K_hat: FloatArray, C: FloatArray, status: np.ndarray,
    W: FloatArray, R_meas: FloatArray, work: FloatArray,
) -> None:
    """:func:`propagate_error_covariance` on a workspace of 2 n² entries (Φ and Φ Pe)."""
    n, ny = K_hat.shape
    Phi = work[: n * n].reshape((n, n))
    T = work[n * n : 2 * n * n].reshape((n, n))
    for i in range(n):
        for j in range(n):
            s = AF[i, j]
            for r in range(ny):
                if status[r] == CH_ACCEPTED:
                    s -= K_hat[i, r] * C[r, j]
            Phi[i, j] = s
    T[:, :] = 0.0
    for i in range(n):
        for k in range(n):
            a = Phi[i, k]
            if a != 0.0:
                for j in range(n):
                    T[i, j] += a * Pe[k, j]
    for i in range(n):
        for j in range(i, n):
            s = W[i, j]
            for k in range(n):
                s += T[i, k] * Phi[j, k]
            for r in range(ny):
                if status[r] == CH_ACCEPTED:
                    s += K_hat[i, r] * R_meas[r] * K_hat[j, r]
            Pe[i, j] = s
            Pe[j, i] = s


@_jit
def propagate_error_covariance(
    Pe: FloatArray, AF: FloatArray, K_hat: FloatArray, C: FloatArray, status: np.ndarray,
    W: FloatArray, R_meas: FloatArray,
) -> None:
    """``Pe ← Φ Pe Φ' + W + K̂_s diag(R) K̂_s'`` in place, ``Φ = (A+F) − K̂_s C``.

    ``K̂_s`` is K̂ with the columns of rejected channels zeroed: the error covariance of
    the state observer (19) given which channels were used. Symmetrised. (Allocates its
    workspace; the update kernel calls the workspace form.)
    """
    n = K_hat.shape[0]
    _propagate_error_covariance(Pe, AF, K_hat, C, status, W, R_meas, np.empty(2 * n * n))


#: Indices of ``counters`` in :func:`dual_ekf_update`.
EKF_HIST_POS, EKF_HIST_LEN, EKF_PE_MODE = 0, 1, 2
#: Relative distance to the steady state below which the error covariance is taken to be
#: there (and not propagated while every channel is used).
EKF_PE_STEADY_TOL = 0.03


def ekf_work_lengths(n: int, p: int, ny: int) -> tuple[int, int]:
    """Entries of the float64 and int64 workspaces of :func:`dual_ekf_update` for ``n``
    (augmented) states, ``p`` parameters and ``ny`` channels.

    The kernel's own temporaries come first (ζ, x̂, XP, ZC, M, P3n, β_new, G, Ξ_s⁻¹, L),
    then one region that each callee carves in turn (they never run at the same time):
    the prediction (n), the masked inverse of Ξ (2 ny²), the covariance-weighted
    correction with its masked inverse (4 ny² + 2 ny n + n + 3 n²), the propagation of
    Pe (2 n²) and the positive-definite test of P3 (p²). The int64 workspace holds the
    channels used (ny) and the masked inverse's index (ny).
    """
    c = 1 + p
    own = ny + n + n * c + ny * c + n * p + p * p + p + n * ny + ny * ny + p * ny
    callees = max(n, 2 * ny * ny, 4 * ny * ny + 2 * ny * n + n + 3 * n * n, 2 * n * n, p * p)
    return own + callees, 2 * ny


_ekf_work_lengths = _jit_no_nrt(ekf_work_lengths)


@_jit_no_nrt
def dual_ekf_update(
    Z: FloatArray, ABk: FloatArray, ABk0: FloatArray, P3: FloatArray, beta: FloatArray,
    y: FloatArray, u: FloatArray, C: FloatArray, K_hat: FloatArray, CtXi: FloatArray,
    Xi: FloatArray, Ups: FloatArray, beta_bounds: FloatArray, o_idx: np.ndarray,
    o_scale: FloatArray, Pe: FloatArray, Pe_ss: FloatArray, W: FloatArray,
    R_meas: FloatArray, y_bounds: FloatArray, y_prev: FloatArray, ch: np.ndarray,
    x_bounds: FloatArray, hist_y: FloatArray, hist_u: FloatArray, counters: np.ndarray,
    zeta_out: FloatArray, fcfg: FloatArray, icfg: np.ndarray, work: FloatArray,
    iwork: np.ndarray,
) -> int:
    """One step of eq. (19)–(25) in place, with per-channel screening; returns ``EKF_*`` flags.

    ``Z`` ((n+m+1) × (1+p)) holds ``[x̂ P2; u 0; 1 0]``, ``ABk`` the learned model
    ``[A+F | B+H | k+z]`` at β (refreshed here when β changes, from ``ABk0`` and the
    oracle's coordinates: entry e adds ``o_scale[e]·β[o_idx[0, e]]`` at
    ``(o_idx[1, e], o_idx[2, e])``), ``CtXi = C'Ξ⁻¹``, ``beta_bounds = (β_min, β_max)``.

    Screening (:func:`screen_measurement`; ``ch`` holds the per-channel repeat counts,
    gated runs and codes, ``y_bounds`` the plausibility bounds): the rejected channels
    are left out of the update as if they had not been measured (ζ_r = 0, row r of C
    dropped from (21)–(23), ``L = P2' C_s' Ξ_s⁻¹`` with Ξ_s the accepted block of Ξ).
    With no channel accepted the step is a prediction only (ζ = 0, L = 0). ``Pe`` (the
    state observer's error covariance, for the gate) is propagated with the channels
    used (:func:`propagate_error_covariance`), except while every channel is used and
    it is within :data:`EKF_PE_STEADY_TOL` of the steady state ``Pe_ss`` (then it is
    ``Pe_ss``: ``counters[EKF_PE_MODE]`` 0). After the update x̂ is clipped into
    ``x_bounds`` (±inf for ordinary states; the bounds of disturbance states). ``y``
    and ``u`` are appended to the ring buffers ``hist_y``, ``hist_u``; ``zeta_out`` gets
    the raw innovation ``y − C x̂`` of every channel.

    ``fcfg = (gate, δ)``; ``icfg = (stale_after, reinit_after, learning, Ξ diagonal)``.
    An update with a non-finite result is replaced by the prediction (or, if that
    overflows too, leaves x̂ as it was), learning on or off. Every right-hand side uses
    step-n quantities.

    ``work`` (float64) and ``iwork`` (int64) are the workspaces, at least
    :func:`ekf_work_lengths` long (else ``EKF_BAD_WORKSPACE``, nothing changed): the
    kernel allocates nothing (it is compiled without NRT), its temporaries and its
    callees' are views of them. Their content between calls does not matter.
    """
    n, ny = K_hat.shape
    m = u.shape[0]
    p = beta.shape[0]
    w = ABk.shape[1]
    n_work, n_iwork = _ekf_work_lengths(n, p, ny)
    if work.shape[0] < n_work or iwork.shape[0] < n_iwork:
        return EKF_BAD_WORKSPACE
    gate, delta = fcfg[0], fcfg[1]
    stale_after, reinit_after = icfg[0], icfg[1]
    learning, xi_diagonal = icfg[2] != 0, icfg[3] != 0
    # Workspace views, in the order of ekf_work_lengths; ``tail`` is the callees' region.
    c1 = 1 + p
    o = 0
    zeta = work[o : o + ny]
    o += ny
    x_hat = work[o : o + n]
    o += n
    xp_buf = work[o : o + n * c1]
    o += n * c1
    zc_buf = work[o : o + ny * c1]
    o += ny * c1
    M = work[o : o + n * p].reshape((n, p))
    o += n * p
    P3n = work[o : o + p * p].reshape((p, p))
    o += p * p
    beta_new = work[o : o + p]
    o += p
    G_buf = work[o : o + n * ny].reshape((n, ny))
    o += n * ny
    Xs = work[o : o + ny * ny].reshape((ny, ny))
    o += ny * ny
    L = work[o : o + p * ny].reshape((p, ny))
    o += p * ny
    tail = work[o:]
    missing = iwork[:ny]
    itail = iwork[ny:]
    for i in range(m):
        if not math.isfinite(u[i]):
            return EKF_BAD_INPUT
    for i in range(m):
        Z[n + i, 0] = u[i]
    nh = hist_y.shape[0]
    if nh > 0:
        k = counters[EKF_HIST_POS]
        for r in range(ny):
            hist_y[k, r] = y[r]
        for i in range(m):
            hist_u[k, i] = u[i]
        counters[EKF_HIST_POS] = (k + 1) % nh
        counters[EKF_HIST_LEN] = min(counters[EKF_HIST_LEN] + 1, nh)
    for i in range(n):
        x_hat[i] = Z[i, 0]
    for r in range(ny):
        s = y[r]
        for c in range(n):
            s -= C[r, c] * x_hat[c]
        zeta_out[r] = s
    status = ch[2]
    n_acc = screen_measurement(y, x_hat, C, Pe, Pe_ss, R_meas, gate, y_bounds[0], y_bounds[1],
                               y_prev, ch[0], stale_after, reinit_after, ch[1], zeta, status)
    flags = 0 if n_acc == ny else EKF_REJECTED
    if reinit_after > 0:
        for r in range(ny):
            if ch[1, r] >= reinit_after:
                flags |= EKF_REINIT
    accept = n_acc > 0
    # ``used``: the channels whose innovation goes through K̂ (and into learning).
    used = status
    if (accept and counters[EKF_PE_MODE] != 0
            and returning_channel(zeta, status, C, Pe_ss, R_meas, gate)
            and covariance_correction(Z, Pe, C, status, zeta, R_meas, tail, itail)):
        # Back after a gap: x̂ and Pe corrected above; this step is then a prediction
        # from the corrected x̂, and the gap's innovation is not learnt from.
        flags |= EKF_RETURNED
        for r in range(ny):
            missing[r] = CH_MISSING
        used = missing
        accept = False
        n_acc = 0
        for i in range(n):
            x_hat[i] = Z[i, 0]
    cols = 1 + p if learning else 1
    # [(A+F)x̂ + (B+H)u + k + z, (A+F)P2] = [A+F | B+H | k+z] Z (eq. 19, 22).
    XP = xp_buf[: n * cols].reshape((n, cols))
    XP[:, :] = 0.0
    for i in range(n):
        for c in range(w):
            a = ABk[i, c]
            if a != 0.0:
                for j in range(cols):
                    XP[i, j] += a * Z[c, j]
    ZC = zc_buf[: ny * cols].reshape((ny, cols))
    ZC[:, :] = 0.0
    if accept:
        # ZC = [ζ, −C_s P2]: ζ of (20) and Ξ_s L' = C_s P2 in one product (rejected rows 0).
        for r in range(ny):
            if used[r] != CH_ACCEPTED:
                continue
            ZC[r, 0] = zeta[r]
            for j in range(1, cols):
                s = 0.0
                for c in range(n):
                    s -= C[r, c] * Z[c, j]
                ZC[r, j] = s
        for i in range(n):  # + K̂ζ (19), − K̂ C_s P2 = − K̂Ξ_s L' (22)
            for r in range(ny):
                g = K_hat[i, r]
                if g != 0.0:
                    for j in range(cols):
                        XP[i, j] += g * ZC[r, j]
    AF = ABk[:, :n]
    if not learning:
        if not _all_finite(XP):
            _predict_only(Z, ABk, tail)
            _error_covariance_step(Pe, Pe_ss, AF, K_hat, C, used, W, R_meas, n_acc == ny,
                                   counters, tail)
            return flags | EKF_DISCARDED | EKF_REJECTED
        for i in range(n):
            Z[i, 0] = XP[i, 0]
        _error_covariance_step(Pe, Pe_ss, AF, K_hat, C, used, W, R_meas, n_acc == ny, counters,
                               tail)
        return flags | _clip_states(Z, x_bounds)
    # (24) M = ∂(F x̂ + H u + z)/∂β at (x̂, u); (22) adds M P3.
    M[:, :] = 0.0
    for e in range(o_idx.shape[1]):
        M[o_idx[1, e], o_idx[0, e]] += o_scale[e] * Z[o_idx[2, e], 0]
    for i in range(n):
        for k in range(p):
            a = M[i, k]
            if a != 0.0:
                for j in range(p):
                    XP[i, 1 + j] += a * P3[k, j]
    # (23) P3 − LΞL' − δ P3 P3' + Υ, and (25) β + Lζ, with L = P2'C_s'Ξ_s⁻¹ (21).
    for i in range(p):
        for j in range(i, p):
            # (P3 P3')_ij = (P3 P3')_ji to the bit (the same products in the same order):
            # one sum for both.
            s = 0.0
            for k in range(p):
                s += P3[i, k] * P3[j, k]
            P3n[i, j] = P3[i, j] - delta * s + Ups[i, j]
            P3n[j, i] = P3[j, i] - delta * s + Ups[j, i]
    for i in range(p):
        beta_new[i] = beta[i]
    if accept:
        G = CtXi
        if n_acc < ny:
            G = G_buf
            G[:, :] = 0.0
            if xi_diagonal:
                for c in range(n):
                    for r in range(ny):
                        if used[r] == CH_ACCEPTED:
                            G[c, r] = CtXi[c, r]
            else:
                if _masked_inverse(Xi, used, Xs, tail, itail):
                    for c in range(n):
                        for r in range(ny):
                            s = 0.0
                            for q in range(ny):
                                s += C[q, c] * Xs[q, r]
                            G[c, r] = s
        L[:, :] = 0.0
        for i in range(p):
            for c in range(n):
                a = Z[c, 1 + i]
                if a != 0.0:
                    for r in range(ny):
                        L[i, r] += a * G[c, r]
        for i in range(p):
            s = beta[i]
            for r in range(ny):
                s += L[i, r] * ZC[r, 0]
            lo, hi = beta_bounds[0, i], beta_bounds[1, i]
            b = min(max(s, lo), hi)
            if b != s:
                flags |= EKF_CLIPPED
            beta_new[i] = b
            for j in range(p):
                t = 0.0
                for r in range(ny):
                    t += L[i, r] * ZC[r, 1 + j]  # −(LΞL')_ij
                P3n[i, j] += t
    for i in range(p):  # symmetrise
        for j in range(i + 1, p):
            s = 0.5 * (P3n[i, j] + P3n[j, i])
            P3n[i, j] = s
            P3n[j, i] = s
    if not (_all_finite(XP) and _all_finite(P3n) and _all_finite(beta_new)):
        _predict_only(Z, ABk, tail)
        _error_covariance_step(Pe, Pe_ss, AF, K_hat, C, used, W, R_meas, n_acc == ny,
                               counters, tail)
        return (flags & ~EKF_CLIPPED) | EKF_DISCARDED | EKF_REJECTED
    if not _is_positive_definite(P3n, tail):
        flags |= EKF_REPAIR
    for i in range(n):
        for j in range(1 + p):
            Z[i, j] = XP[i, j]
    for i in range(p):
        for j in range(p):
            P3[i, j] = P3n[i, j]
    # Pe with the model of step n (the one the prediction used), before β moves.
    _error_covariance_step(Pe, Pe_ss, AF, K_hat, C, used, W, R_meas, n_acc == ny, counters,
                           tail)
    if accept:
        for i in range(p):
            beta[i] = beta_new[i]
        for i in range(n):
            for c in range(w):
                ABk[i, c] = ABk0[i, c]
        for e in range(o_idx.shape[1]):
            ABk[o_idx[1, e], o_idx[2, e]] += o_scale[e] * beta[o_idx[0, e]]
    return flags | _clip_states(Z, x_bounds)


@_jit_no_nrt
def _error_covariance_step(Pe: FloatArray, Pe_ss: FloatArray, AF: FloatArray, K_hat: FloatArray,
                           C: FloatArray, status: np.ndarray, W: FloatArray, R_meas: FloatArray,
                           all_used: bool, counters: np.ndarray, work: FloatArray) -> None:
    """Propagate ``Pe``, or keep it at the steady state (see :func:`dual_ekf_update`);
    ``work``: 2 n² entries."""
    if all_used and counters[EKF_PE_MODE] == 0:
        return
    _propagate_error_covariance(Pe, AF, K_hat, C, status, W, R_meas, work)
    if not all_used:
        counters[EKF_PE_MODE] = 1
        return
    n = Pe.shape[0]
    scale = 0.0
    for i in range(n):
        scale = max(scale, abs(Pe_ss[i, i]))
    worst = 0.0
    for i in range(n):
        for j in range(n):
            worst = max(worst, abs(Pe[i, j] - Pe_ss[i, j]))
    if worst <= EKF_PE_STEADY_TOL * scale:
        for i in range(n):
            for j in range(n):
                Pe[i, j] = Pe_ss[i, j]
        counters[EKF_PE_MODE] = 0


@_jit_no_nrt
def _clip_states(Z: FloatArray, x_bounds: FloatArray) -> int:
    """Clip x̂ (column 0 of Z) into ``x_bounds`` (2 × n); EKF_STATE_CLIPPED if it moved."""
    flags = 0
    for i in range(x_bounds.shape[1]):
        v = Z[i, 0]
        c = min(max(v, x_bounds[0, i]), x_bounds[1, i])
        if c != v:
            Z[i, 0] = c
            flags = EKF_STATE_CLIPPED
    return flags


# ----------------------------------------------------------------------------- per-axis QPs
@_jit
def refresh_groups(
    ABk: FloatArray, S_idx: np.ndarray, I_idx: np.ndarray, Gr: FloatArray, SQ: FloatArray,
    SP: FloatArray, H_const: FloatArray, H_out: FloatArray, SG: FloatArray, NV: FloatArray,
    blocks: FloatArray, versions: np.ndarray,
) -> None:
    """The β-dependent part of the per-group condensed QPs for a learned model.

    Parameters
    ----------
    ABk : (n, n+m+1)
        Learned model ``[A+F | B+H | k+z]`` of the full system.
    S_idx : (G, n_p) int
        States of each group, padded with −1 (padding states have no dynamics).
    I_idx : (G, m_a) int
        Inputs of each group.
    Gr : (G, N, m_a, w_r)
        Nominal ǔ_j of each group on ``(x̂_g, c_0, 1)``, ``w_r = n_p + m_a + 1``.
    SQ, SP : (G, n_p, n_p)
        √2 S_Q and √2 S_P (square roots of the stage and terminal weights).
    H_const : (G, n_v, n_v)
        The Hessian's part from the β-independent rows of W₁ (ǔ and θ rows).
    H_out : (G, n_v, n_v)
        Written: the Hessian ``W_g = 2W₁'W₁``.
    SG : (G, 2, N + 1, m_a, n_p)
        Written: ``SG[g, 0, k] = (√2 S_Q g_k)ᵀ`` and ``SG[g, 1, k] = (√2 S_P g_k)ᵀ``,
        ``g_k = ∂x̃_k/∂c_0``: the state rows of W₁ are ``S_j g_{j−i}`` for i < j
        (S_j = S_Q, or S_P on the last stage j = N), 0 otherwise.
    NV : (G, N, n_p, 2 n_p + 1)
        Written: the same rows of −√2 V on ``(x̂_g, 1, x_s,g)``,
        ``[S_j Tx_j | S_j t_j | −S_j]``, so that the residual of stage j is
        ``(Σ_i S_j g_{j−i} c_i + NV_j e)/√2``.
    blocks : (G, n_p, n_p + m_a + 1)
        Read and written: each group's learned ``[A_g | B_g | k_g]`` of the last refresh
        (NaN before the first). A group whose block is unchanged, bit for bit, is not
        recomputed: its outputs are still those of that block (a β that moves only
        another axis's parameters leaves this axis's QP as it is).
    versions : (G,) int64
        Incremented for every group recomputed (a solver pushes a Hessian to its QP
        only when the version moved).

    Notes
    -----
    The learned prediction (14) is time invariant and ǔ is block lower Toeplitz in c,
    so x̃_j depends on c_i only through ``g_{j−i}``: the recursion runs on the columns
    ``(x̂, c_0, 1)`` only, and the Hessian's blocks are sums of products of the g's:
    with d = i2 − i ≥ 0,
    ``W[i, i2] = Σ_{k=1}^{N−1−i2} (S_Q g_{k+d})'(S_Q g_k) + (S_P g_{N−i})'(S_P g_{N−i2})``
    (+ the constant part), a running sum over k for each d.
    """
    G, N, ma, wr = Gr.shape
    npd = S_idx.shape[1]
    n = ABk.shape[0]
    m = ABk.shape[1] - n - 1
    Al = np.zeros((npd, npd))
    Bl = np.zeros((npd, ma))
    kl = np.zeros(npd)
    T = np.zeros((N + 1, npd, wr))
    SX = np.zeros((npd, wr))
    for a in range(G):
        Al[:, :] = 0.0
        Bl[:, :] = 0.0
        kl[:] = 0.0
        for r in range(npd):
            i = S_idx[a, r]
            if i < 0:
                continue
            for c in range(npd):
                j = S_idx[a, c]
                if j >= 0:
                    Al[r, c] = ABk[i, j]
            for c in range(ma):
                Bl[r, c] = ABk[i, n + I_idx[a, c]]
            kl[r] = ABk[i, n + m]
        same = True  # NaN (no refresh yet) never compares equal
        for r in range(npd):
            for c in range(npd):
                same = same and blocks[a, r, c] == Al[r, c]
            for c in range(ma):
                same = same and blocks[a, r, npd + c] == Bl[r, c]
            same = same and blocks[a, r, npd + ma] == kl[r]
        if same:
            continue
        for r in range(npd):
            for c in range(npd):
                blocks[a, r, c] = Al[r, c]
            for c in range(ma):
                blocks[a, r, npd + c] = Bl[r, c]
            blocks[a, r, npd + ma] = kl[r]
        versions[a] += 1
        # T_j: map of x̃_j on (x̂_g, c_0, 1); T_0 = [I 0 0] (eq. 13, 14).
        T[0, :, :] = 0.0
        for r in range(npd):
            T[0, r, r] = 1.0
        for j in range(N):
            for r in range(npd):
                for c in range(wr):
                    s = 0.0
                    for q in range(npd):
                        s += Al[r, q] * T[j, q, c]
                    for q in range(ma):
                        s += Bl[r, q] * Gr[a, j, q, c]
                    T[j + 1, r, c] = s
                T[j + 1, r, wr - 1] += kl[r]
        # S_Q g_k, S_P g_k (k = 1..N) and the rows −√2 V_j = [S_j Tx_j | S_j t_j | −S_j].
        for k in range(1, N + 1):
            for r in range(npd):
                for c in range(ma):
                    sq = 0.0
                    sp = 0.0
                    for q in range(npd):
                        t = T[k, q, npd + c]
                        sq += SQ[a, r, q] * t
                        sp += SP[a, r, q] * t
                    SG[a, 0, k, c, r] = sq
                    SG[a, 1, k, c, r] = sp
            last = k == N
            for r in range(npd):
                for c in range(wr):
                    s = 0.0
                    for q in range(npd):
                        s += (SP[a, r, q] if last else SQ[a, r, q]) * T[k, q, c]
                    SX[r, c] = s
                for c in range(npd):
                    NV[a, k - 1, r, c] = SX[r, c]
                    NV[a, k - 1, r, npd + 1 + c] = -(SP[a, r, c] if last else SQ[a, r, c])
                NV[a, k - 1, r, npd] = SX[r, wr - 1]
        # Hessian: H_const + the running sums of the Notes (i ≤ i2), mirrored.
        Hs = H_out[a]
        for r in range(Hs.shape[0]):
            for c in range(Hs.shape[1]):
                Hs[r, c] = H_const[a, r, c]
        for c in range(ma):
            for c2 in range(ma):
                for d in range(N):
                    run = 0.0  # Σ_{k=1}^{K} (S_Q g_{k+d})'(S_Q g_k), K = N − 1 − i2
                    for i2 in range(N - 1, d - 1, -1):
                        K = N - 1 - i2
                        if K >= 1:
                            for r in range(npd):
                                run += SG[a, 0, K + d, c, r] * SG[a, 0, K, c2, r]
                        i = i2 - d
                        term = 0.0
                        for r in range(npd):
                            term += SG[a, 1, N - i, c, r] * SG[a, 1, N - i2, c2, r]
                        row, col = i * ma + c, i2 * ma + c2
                        Hs[row, col] += run + term
                        if d > 0:  # the transpose (for d = 0 the loops over c, c2 give it)
                            Hs[col, row] += run + term


def target_work_length(n: int, n_theta: int) -> int:
    """The length of :func:`learned_target`'s workspace for n states and n_θ tracked
    outputs (the square system's matrix and two vectors)."""
    size = n + n_theta
    return size * size + 2 * size


@_jit_no_nrt
def nominal_target(Lambda: FloatArray, x0: FloatArray, Psi: FloatArray, u0: FloatArray,
                   theta_sp: FloatArray, x_s: FloatArray, u_s: FloatArray) -> None:
    """The nominal steady state ``x_s = Λθ + x0``, ``u_s = Ψθ + u0`` (the target with the
    oracle at zero), each entry summed in the order of θ."""
    nt = theta_sp.shape[0]
    for i in range(x_s.shape[0]):
        s = 0.0
        for j in range(nt):
            s += Lambda[i, j] * theta_sp[j]
        x_s[i] = s + x0[i]
    for i in range(u_s.shape[0]):
        s = 0.0
        for j in range(nt):
            s += Psi[i, j] * theta_sp[j]
        u_s[i] = s + u0[i]


@_jit_no_nrt
def learned_target(
    ABk: FloatArray, S: FloatArray, s0: FloatArray, theta_sp: FloatArray, x_s: FloatArray,
    u_s: FloatArray, work: FloatArray,
) -> bool:
    """The learned steady state: solve ``[(A+F) − I, B+H; S, 0](x_s, u_s) = (−(k+z), θ_sp + s0)``.

    ``ABk = [A+F | B+H | k+z]``; ``S`` (n_θ × n) selects the tracked outputs. Gaussian
    elimination with partial pivoting (as LAPACK gesv); returns False, leaving the
    outputs untouched, if the matrix is not square, a pivot is exactly zero
    (singular), for the caller's least-squares fallback, or ``work`` is shorter than
    :func:`target_work_length` (its content never matters).
    """
    n = ABk.shape[0]
    m = ABk.shape[1] - n - 1
    nt = S.shape[0]
    size = n + nt
    if n + m != size or work.shape[0] < size * size + 2 * size:
        return False
    M = work[: size * size].reshape((size, size))
    M[:, :] = 0.0
    rhs = work[size * size : size * size + size]
    sol = work[size * size + size : size * size + 2 * size]
    for i in range(n):
        for j in range(n + m):
            M[i, j] = ABk[i, j]
        M[i, i] -= 1.0
        rhs[i] = -ABk[i, n + m]
    for i in range(nt):
        for j in range(n):
            M[n + i, j] = S[i, j]
        rhs[n + i] = theta_sp[i] + s0[i]
    for col in range(size):
        piv = col
        best = abs(M[col, col])
        for r in range(col + 1, size):
            v = abs(M[r, col])
            if v > best:
                best, piv = v, r
        if best == 0.0 or not math.isfinite(best):
            return False
        if piv != col:
            for j in range(size):
                t = M[col, j]
                M[col, j] = M[piv, j]
                M[piv, j] = t
            t = rhs[col]
            rhs[col] = rhs[piv]
            rhs[piv] = t
        d = M[col, col]
        for r in range(col + 1, size):
            f = M[r, col] / d
            if f != 0.0:
                for j in range(col, size):
                    M[r, j] -= f * M[col, j]
                rhs[r] -= f * rhs[col]
    for i in range(size - 1, -1, -1):
        s = rhs[i]
        for j in range(i + 1, size):
            s -= M[i, j] * sol[j]
        sol[i] = s / M[i, i]
    if not _all_finite(sol):
        return False
    for i in range(n):
        x_s[i] = sol[i]
    for i in range(m):
        u_s[i] = sol[n + i]
    return True


@_jit
def stage_vectors(
    x_hat: FloatArray, x_s: FloatArray, u_s: FloatArray, theta_sp: FloatArray,
    S_idx: np.ndarray, I_idx: np.ndarray, T_idx: np.ndarray, C_const: FloatArray,
    SG: FloatArray, NV: FloatArray, v_out: FloatArray, E_b: FloatArray, lo_b: FloatArray,
    hi_b: FloatArray, n_rows: np.ndarray, blower: FloatArray, bupper: FloatArray,
    E_fixed: FloatArray, lo_fixed: FloatArray, hi_fixed: FloatArray, tol: float,
    delta: FloatArray, Slo_b: FloatArray, Shi_b: FloatArray, Slo_f: FloatArray,
    Shi_f: FloatArray,
) -> int:
    """The per-step data of the per-group QPs at ``x̂``; returns the ``STAGE_*`` flags.

    Cost vectors ``v_g = −2W₁'v₁``: the part of the β-independent rows from
    ``C_const`` (``v = C_constᵀ e_g``, ``e_g = (x̂_g, 1, x_s,g, u_s,g, θ_sp,g)``), plus
    the state rows' part from ``SG`` and ``NV`` (:func:`refresh_groups`). Row bounds
    ``b = (lo + S_lo Δ, hi + S_hi Δ) − E x̂`` of each group's rows (30), a crossed pair
    written as ``b_L = b_U``; and the check of the rows that μ cannot move
    (``lo_fixed + S Δ − tol ≤ E_fixed x̂ ≤ hi_fixed + S Δ + tol``). Δ (``delta``) is the
    bound-shift vector of :class:`lbmpc.mpc.condensing.ConstraintRows` (may be empty).
    """
    G, ne, nv = C_const.shape
    npd = S_idx.shape[1]
    ma = I_idx.shape[1]
    N = NV.shape[1]
    ns = NV.shape[3]
    n = x_hat.shape[0]
    q = delta.shape[0]
    flags = 0
    e = np.zeros(ne)
    for a in range(G):
        for r in range(npd):
            i = S_idx[a, r]
            e[r] = x_hat[i] if i >= 0 else 0.0
            e[npd + 1 + r] = x_s[i] if i >= 0 else 0.0
        e[npd] = 1.0
        for c in range(ma):
            e[2 * npd + 1 + c] = u_s[I_idx[a, c]]
        for c in range(T_idx.shape[1]):
            e[2 * npd + 1 + ma + c] = theta_sp[T_idx[a, c]]
        v = v_out[a]
        for j in range(nv):
            v[j] = 0.0
        for k in range(ne):
            w = e[k]
            for j in range(nv):
                v[j] += C_const[a, k, j] * w
        # State rows: residual of stage j (row r) is NV_j e + Σ_{i<j} S_j g_{j−i} c_i, so
        # v[(i, c)] += Σ_{j>i} Σ_r (S_j g_{j−i})[r, c] (NV_j e)[r].
        for j in range(N):
            which = 1 if j == N - 1 else 0
            for r in range(npd):
                res = 0.0
                for k in range(ns):
                    res += NV[a, j, r, k] * e[k]
                for i in range(j + 1):
                    for c in range(ma):
                        v[i * ma + c] += SG[a, which, j + 1 - i, c, r] * res
        for r in range(n_rows[a]):
            s = 0.0
            for c in range(n):
                s += E_b[a, r, c] * x_hat[c]
            lo, hi = lo_b[a, r] - s, hi_b[a, r] - s
            for c in range(q):
                dc = delta[c]
                if dc != 0.0:
                    lo += Slo_b[a, r, c] * dc
                    hi += Shi_b[a, r, c] * dc
            if lo > hi:
                flags |= STAGE_CROSSED
                lo = hi
            blower[a, r] = lo
            bupper[a, r] = hi
    for r in range(E_fixed.shape[0]):
        s = 0.0
        for c in range(n):
            s += E_fixed[r, c] * x_hat[c]
        lo, hi = lo_fixed[r], hi_fixed[r]
        for c in range(q):
            dc = delta[c]
            if dc != 0.0:
                lo += Slo_f[r, c] * dc
                hi += Shi_f[r, c] * dc
        if not (lo - tol <= s <= hi + tol):
            flags |= STAGE_FIXED_VIOLATED
    return flags


@_jit_no_nrt
def stacked_violation(
    U_b: FloatArray, n_rows: np.ndarray, mu_g: FloatArray, blower: FloatArray,
    bupper: FloatArray,
) -> float:
    """Largest violation of the group rows ``b_L ≤ U_g μ_g ≤ b_U`` (0 if none)."""
    worst = 0.0
    nv = U_b.shape[2]
    for a in range(U_b.shape[0]):
        for r in range(n_rows[a]):
            s = 0.0
            for j in range(nv):
                s += U_b[a, r, j] * mu_g[a, j]
            d = max(blower[a, r] - s, s - bupper[a, r])
            if not d <= worst:  # NaN propagates as a violation
                worst = d if math.isfinite(d) else math.inf
    return worst


@_jit_no_nrt
def learned_block(
    beta: FloatArray, beta_used: FloatArray, ABk0: FloatArray, o_param: np.ndarray,
    o_row: np.ndarray, o_col: np.ndarray, o_scale: FloatArray, block: FloatArray,
    ABk: FloatArray,
) -> int:
    """The oracle (eq. 5) and learned model at β, if β differs from ``beta_used``.

    Returns 0 (β equals ``beta_used``: nothing written), else writes
    ``block = [F | H | z]`` and ``ABk = ABk0 + block`` (:func:`oracle_block`) and
    ``beta_used = β``, and returns 1 if the block is all zero (oracle off), 2 otherwise.
    """
    if not beta_moved(beta, beta_used):
        return 0
    for i in range(beta.shape[0]):
        beta_used[i] = beta[i]
    return oracle_block(beta, ABk0, o_param, o_row, o_col, o_scale, block, ABk)


@_jit_no_nrt
def beta_moved(beta: FloatArray, beta_used: FloatArray) -> bool:
    """Whether β differs from ``beta_used`` in an entry (NaN never equals: moved)."""
    for i in range(beta.shape[0]):  # noqa: SIM110  (a loop: no generator without NRT)
        if beta[i] != beta_used[i]:
            return True
    return False


@_jit_no_nrt
def oracle_block(beta: FloatArray, ABk0: FloatArray, o_param: np.ndarray, o_row: np.ndarray,
                 o_col: np.ndarray, o_scale: FloatArray, block: FloatArray,
                 ABk: FloatArray) -> int:
    """``block = [F | H | z]`` at β (entry e adds ``o_scale[e]·β[o_param[e]]`` at
    ``(o_row[e], o_col[e])``) and ``ABk = ABk0 + block``; 1 if the block is all zero, else
    2."""
    block[:, :] = 0.0
    for e in range(o_param.shape[0]):
        block[o_row[e], o_col[e]] += o_scale[e] * beta[o_param[e]]
    nonzero = False
    for i in range(ABk.shape[0]):
        for j in range(ABk.shape[1]):
            b = block[i, j]
            if b != 0.0:
                nonzero = True
            ABk[i, j] = ABk0[i, j] + b
    return 2 if nonzero else 1


@_jit_no_nrt
def rows_hold(F: FloatArray, h: FloatArray, x: FloatArray, tol: float) -> bool:
    """Whether ``F x ≤ h + tol`` row by row (False for NaN)."""
    for r in range(F.shape[0]):
        s = 0.0
        for c in range(F.shape[1]):
            s += F[r, c] * x[c]
        if not s <= h[r] + tol:
            return False
    return True


@_jit
def plan_and_objective(
    mu: FloatArray, x_hat: FloatArray, A: FloatArray, B: FloatArray, k: FloatArray,
    K: FloatArray, ABk: FloatArray, x_s: FloatArray, u_s: FloatArray, theta_sp: FloatArray,
    Q: FloatArray, R: FloatArray, P: FloatArray, theta_weight: float, u_lo: FloatArray,
    u_hi: FloatArray, d: FloatArray, c: FloatArray, theta: FloatArray, x_bar: FloatArray,
    u_plan: FloatArray, x_tilde: FloatArray, u: FloatArray,
) -> float:
    """The plan of μ = (c, θ) from ``x̂`` (eq. 13–14) and its value of (12); into the outputs.

    ``ǔ_j = K x̄_j + c_j``, ``x̄_{j+1} = A x̄_j + B ǔ_j + k`` (nominal) and
    ``x̃_{j+1} = (A+F) x̃_j + (B+H) ǔ_j + k + z`` with ``ABk = [A+F | B+H | k+z]``;
    ``u`` is the command to send: ``ǔ_0 − d`` (the plan is on the effective input
    ``u + d``; ``d = 0`` without a disturbance estimate) clipped to ``[u_lo, u_hi]``
    (this step's box of the applied command; it also absorbs the solver's round-off). Returns
    ``Σ_{j<N} ‖x̃_j − x_s‖²_Q + ‖ǔ_j − u_s‖²_R + ‖x̃_N − x_s‖²_P + ε‖θ − θ_sp‖²``
    (NaN if the target is NaN).
    """
    N, m = c.shape
    n = x_hat.shape[0]
    for j in range(N):
        for q in range(m):
            c[j, q] = mu[j * m + q]
    for i in range(theta.shape[0]):
        theta[i] = mu[N * m + i]
    for i in range(n):
        x_bar[0, i] = x_hat[i]
        x_tilde[0, i] = x_hat[i]
    for j in range(N):
        for q in range(m):
            s = c[j, q]
            for i in range(n):
                s += K[q, i] * x_bar[j, i]
            u_plan[j, q] = s
        for i in range(n):
            s = k[i]
            t = ABk[i, n + m]
            for q in range(n):
                s += A[i, q] * x_bar[j, q]
                t += ABk[i, q] * x_tilde[j, q]
            for q in range(m):
                s += B[i, q] * u_plan[j, q]
                t += ABk[i, n + q] * u_plan[j, q]
            x_bar[j + 1, i] = s
            x_tilde[j + 1, i] = t
    for q in range(m):
        u[q] = min(max(u_plan[0, q] - d[q], u_lo[q]), u_hi[q])
    dx = np.empty(n)
    du = np.empty(m)
    total = 0.0
    for j in range(N + 1):
        for i in range(n):
            dx[i] = x_tilde[j, i] - x_s[i]
        W = Q if j < N else P
        for i in range(n):
            s = 0.0
            for q in range(n):
                s += W[i, q] * dx[q]
            total += dx[i] * s
        if j < N:
            for i in range(m):
                du[i] = u_plan[j, i] - u_s[i]
            for i in range(m):
                s = 0.0
                for q in range(m):
                    s += R[i, q] * du[q]
                total += du[i] * s
    for i in range(theta.shape[0]):
        e = theta[i] - theta_sp[i]
        total += theta_weight * e * e
    return total


@_jit_no_nrt
def first_command(mu: FloatArray, x_hat: FloatArray, K: FloatArray, u_lo: FloatArray,
                  u_hi: FloatArray, d: FloatArray, u: FloatArray) -> None:
    """The command of μ = (c, θ) from ``x̂``, as :func:`plan_and_objective` computes it (the
    same operations in the same order, so the same bits): ``u = clip(c_0 + K x̂ − d, u_lo,
    u_hi)``, into ``u``."""
    m, n = K.shape
    for q in range(m):
        s = mu[q]
        for i in range(n):
            s += K[q, i] * x_hat[i]
        u[q] = min(max(s - d[q], u_lo[q]), u_hi[q])


@_jit_no_nrt
def _put(src: FloatArray, out: FloatArray, o: int) -> int:
    for i in range(src.shape[0]):
        out[o + i] = src[i]
    return o + src.shape[0]


@_jit_no_nrt
def command_and_snapshot(mu: FloatArray, x_hat: FloatArray, x_s: FloatArray, u_s: FloatArray,
                         sp: FloatArray, d: FloatArray, u_lo: FloatArray, u_hi: FloatArray,
                         K: FloatArray, u: FloatArray, snap: FloatArray) -> bool:
    """:func:`first_command` into ``u``, and the step's data the plan is computed from
    later, ``snap = (μ, x̂, x_s, u_s, θ_sp, d̂, u_lo, u_hi)`` (as ``np.concatenate``: one
    call instead of two, ~2 µs a step). False, ``snap`` untouched, if its length is not
    the sum of the others'."""
    first_command(mu, x_hat, K, u_lo, u_hi, d, u)
    total = (mu.shape[0] + x_hat.shape[0] + x_s.shape[0] + u_s.shape[0] + sp.shape[0]
             + d.shape[0] + u_lo.shape[0] + u_hi.shape[0])
    if total != snap.shape[0]:
        return False
    o = _put(mu, snap, 0)
    o = _put(x_hat, snap, o)
    o = _put(x_s, snap, o)
    o = _put(u_s, snap, o)
    o = _put(sp, snap, o)
    o = _put(d, snap, o)
    o = _put(u_lo, snap, o)
    _put(u_hi, snap, o)
    return True


@_jit_no_nrt
def rows_hold_shifted(F: FloatArray, h: FloatArray, S: FloatArray, delta: FloatArray,
                      x: FloatArray, tol: float) -> bool:
    """Whether ``F x ≤ h + S Δ + tol`` row by row (False for NaN)."""
    q = delta.shape[0]
    for r in range(F.shape[0]):
        s = 0.0
        for c in range(F.shape[1]):
            s += F[r, c] * x[c]
        b = h[r]
        for c in range(q):
            b += S[r, c] * delta[c]
        if not s <= b + tol:
            return False
    return True


@_jit_no_nrt
def input_box(u_lo: FloatArray, u_hi: FloatArray, lim_lo: FloatArray, lim_hi: FloatArray,
              d: FloatArray, lo_t: FloatArray, hi_t: FloatArray, eff_lo: FloatArray,
              eff_hi: FloatArray, delta: FloatArray) -> None:
    """This step's box of the applied command, of the planned (effective) input, and the
    bound shift Δ of the QP rows.

    ``lo_t = clip(lim_lo, u_lo, u_hi)``, ``hi_t = clip(lim_hi, lo_t, u_hi)`` (U's box
    intersected with the limits, never empty); for the effective input ``u + d``:
    ``eff = (lo_t + d, hi_t + d)`` and ``Δ = (lo_t + d − u_lo, hi_t + d − u_hi)``.
    """
    m = u_lo.shape[0]
    for i in range(m):
        lo = min(max(u_lo[i], lim_lo[i]), u_hi[i])
        hi = max(min(u_hi[i], lim_hi[i]), lo)
        lo_t[i] = lo
        hi_t[i] = hi
        eff_lo[i] = lo + d[i]
        eff_hi[i] = hi + d[i]
        delta[i] = lo + d[i] - u_lo[i]
        delta[m + i] = hi + d[i] - u_hi[i]

"""The dual EKF's per-step kernels, compiled without numba's reference counting (NRT).

``lbmpc.mpc._kernels.dual_ekf_update`` and every kernel it calls allocate nothing: their
temporaries are views of two workspaces that :class:`~lbmpc.learning.dual_ekf.DualEKF`
allocates once. Oracles: plain numpy written from the equations (the masked inverse,
the Cholesky test, the error-covariance propagation, the covariance-weighted
correction, the prediction, and one whole step of eq. 19–25 with screening), to
tolerance, on random and edge cases; and the kernels against themselves (the content
of the workspaces never matters, bit for bit).
"""

from __future__ import annotations

import numpy as np
import pytest

from lbmpc.learning.dual_ekf import DualEKF, EKFTuning, MeasurementScreen
from lbmpc.learning.oracle import AffineOracle, OracleEntry, OracleParameter
from lbmpc.model import LinearAffineModel
from lbmpc.mpc import _kernels as K

#: Every kernel on the update's path (numba compiles a callee with its caller's flags, so
#: the top-level one decides; the others are marked too, for direct calls).
PER_STEP = ("dual_ekf_update", "screen_measurement", "returning_channel",
            "covariance_correction", "_propagate_error_covariance", "_error_covariance_step",
            "_predict_only", "_masked_inverse", "_is_positive_definite", "_all_finite",
            "_clip_states")


def _spd(rng: np.random.Generator, k: int, scale: float = 1.0) -> np.ndarray:
    Q = rng.standard_normal((k, k))
    return scale * (Q @ Q.T + k * np.eye(k))


def _nan_work(length: int) -> np.ndarray:
    return np.full(length, np.nan)


def test_the_per_step_kernels_are_compiled_without_nrt() -> None:
    for name in PER_STEP:
        assert getattr(K, name).targetoptions.get("_nrt") is False, name
    # The allocating form keeps NRT (it is not on the update's path).
    assert K.propagate_error_covariance.targetoptions.get("_nrt", True) is True


def test_work_lengths_of_python_and_the_kernel_agree() -> None:
    for n, p, ny in ((1, 0, 1), (10, 12, 5), (11, 12, 5), (16, 16, 8), (3, 7, 2)):
        assert K.ekf_work_lengths(n, p, ny) == tuple(K._ekf_work_lengths(n, p, ny))


# ----------------------------------------------------------------------------- helpers
@pytest.mark.parametrize("seed", range(6))
def test_masked_inverse_equals_the_inverse_of_the_accepted_block(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for ny in range(1, 7):
        Xi = _spd(rng, ny, 1e-3)
        for status in (np.zeros(ny, np.int64), rng.integers(0, 5, ny),
                       rng.integers(0, 2, ny), np.full(ny, K.CH_GATED)):
            status = np.ascontiguousarray(status, dtype=np.int64)
            out = np.full((ny, ny), 7.0)
            assert K._masked_inverse(Xi, status, out, _nan_work(2 * ny * ny),
                                     np.full(ny, -5, np.int64))
            acc = status == K.CH_ACCEPTED
            ref = np.zeros((ny, ny))
            if acc.any():
                ref[np.ix_(acc, acc)] = np.linalg.inv(Xi[np.ix_(acc, acc)])
            np.testing.assert_allclose(out, ref, rtol=1e-10, atol=1e-12 * np.abs(ref).max(initial=1))
            assert np.all(out[~acc] == 0.0) and np.all(out[:, ~acc] == 0.0)
    singular = np.ones((3, 3))  # rank 1: the accepted 2 × 2 block is singular
    out = np.zeros((3, 3))
    assert not K._masked_inverse(singular, np.array([0, 0, 1]), out, _nan_work(18),
                                 np.zeros(3, np.int64))


def _numpy_positive_definite(S: np.ndarray) -> bool:
    live = np.flatnonzero(np.any(S != 0.0, axis=1))
    if live.size == 0:
        return True
    try:
        np.linalg.cholesky(S[np.ix_(live, live)])
    except np.linalg.LinAlgError:
        return False
    return True


@pytest.mark.parametrize("seed", range(4))
def test_positive_definite_test_equals_cholesky_on_the_support(seed: int) -> None:
    rng = np.random.default_rng(seed)
    for p in range(0, 9):
        cases = [_spd(rng, p)]
        if p:
            ind = _spd(rng, p)
            ind[0, 0] = -1.0
            zero = _spd(rng, p)
            j = int(rng.integers(p))
            zero[j, :] = zero[:, j] = 0.0  # a frozen parameter: left out
            semi = np.zeros((p, p))
            semi[0, 0] = 1.0
            v = rng.standard_normal(p)
            rank1 = np.outer(v, v)  # PSD, not PD (p > 1): the factorisation fails
            cases += [ind, zero, semi, rank1]
            nan = _spd(rng, p)
            nan[-1, -1] = np.nan
            assert not K._is_positive_definite(nan, _nan_work(p * p))
        for S in cases:
            assert K._is_positive_definite(S, _nan_work(p * p)) == _numpy_positive_definite(S)


@pytest.mark.parametrize("seed", range(4))
def test_error_covariance_propagation_equals_numpy(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, ny = int(rng.integers(1, 9)), int(rng.integers(1, 5))
    ABk = rng.standard_normal((n, n + 3))
    AF = ABk[:, :n]  # a strided view, as the update passes it
    Kh, C = rng.standard_normal((n, ny)), rng.standard_normal((ny, n))
    W, R = np.diag(rng.uniform(0, 1, n)), rng.uniform(0.1, 1, ny)
    status = np.ascontiguousarray(rng.integers(0, 3, ny), dtype=np.int64)
    Pe = _spd(rng, n)
    Ks = Kh * (status == K.CH_ACCEPTED)
    Phi = AF - Ks @ C
    ref = Phi @ Pe @ Phi.T + W + Ks @ np.diag(R) @ Ks.T
    a, b = Pe.copy(), Pe.copy()
    K._propagate_error_covariance(a, AF, Kh, C, status, W, R, _nan_work(2 * n * n))
    K.propagate_error_covariance(b, AF, Kh, C, status, W, R)
    assert a.tobytes() == b.tobytes()  # the allocating form is the same code
    np.testing.assert_allclose(a, 0.5 * (ref + ref.T), rtol=1e-11, atol=1e-11)
    np.testing.assert_array_equal(a, a.T)


@pytest.mark.parametrize("seed", range(5))
def test_covariance_correction_is_a_kalman_update_on_the_accepted_channels(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n, ny = int(rng.integers(2, 9)), int(rng.integers(1, 6))
    C, Pe = rng.standard_normal((ny, n)), _spd(rng, n, 0.1)
    R = rng.uniform(0.01, 0.1, ny)
    status = np.ascontiguousarray(rng.integers(0, 2, ny), dtype=np.int64)
    status[0] = K.CH_ACCEPTED
    zeta = rng.standard_normal(ny) * (status == K.CH_ACCEPTED)
    Z = rng.standard_normal((n + 3, 2))
    acc = status == K.CH_ACCEPTED
    Cs = C[acc]
    L = Pe @ Cs.T @ np.linalg.inv(Cs @ Pe @ Cs.T + np.diag(R[acc]))
    x_ref, P_ref = Z[:n, 0] + L @ zeta[acc], Pe - L @ Cs @ Pe
    Z0 = Z.copy()
    iw = np.full(ny, -1, np.int64)
    assert K.covariance_correction(Z, Pe, C, status, zeta, R,
                                   _nan_work(4 * ny * ny + 2 * ny * n + n + 3 * n * n), iw)
    np.testing.assert_allclose(Z[:n, 0], x_ref, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(Pe, 0.5 * (P_ref + P_ref.T), rtol=1e-9, atol=1e-11)
    np.testing.assert_array_equal(Z[n:], Z0[n:])
    # A singular innovation covariance (no noise, no uncertainty): False, nothing changed.
    Z, Pe = Z0.copy(), np.zeros((n, n))
    assert not K.covariance_correction(Z, Pe, C, status, zeta, np.zeros(ny),
                                       _nan_work(4 * ny * ny + 2 * ny * n + n + 3 * n * n), iw)
    assert Z.tobytes() == Z0.tobytes() and not Pe.any()


def test_covariance_correction_stays_positive_semi_definite_after_a_long_gap() -> None:
    """Regression (review fuzz): after a long gap (Pe ~ 1e15) with a small R the short
    form Pe − L C_s Pe cancelled into eigenvalues of −124; the Joseph form keeps Pe
    positive semi-definite, and the measured directions at about R."""
    rng = np.random.default_rng(0)
    n, ny = 4, 2
    worst = 0.0
    for _ in range(200):
        M = rng.standard_normal((n, n))
        Pe = M @ M.T * 1e15 + np.eye(n)
        C, R = rng.standard_normal((ny, n)), np.full(ny, 0.1)
        Z = np.zeros((n + 2, 1))
        status = np.zeros(ny, dtype=np.int64)  # every channel accepted
        assert K.covariance_correction(Z, Pe, C, status, rng.standard_normal(ny), R,
                                       _nan_work(4 * ny * ny + 2 * ny * n + n + 3 * n * n),
                                       np.full(ny, -1, np.int64))
        # eigvalsh's own error is ~1e16 · 2.2e-16 ≈ 2 here; the short form gave −124.
        worst = min(worst, float(np.linalg.eigvalsh(Pe).min()))
    assert worst > -10.0, worst


def test_predict_only_uses_a_finite_prediction_and_keeps_x_otherwise() -> None:
    rng = np.random.default_rng(1)
    n, w = 4, 7
    ABk, Z = rng.standard_normal((n, w)), rng.standard_normal((w, 3))
    Z0 = Z.copy()
    K._predict_only(Z, ABk, _nan_work(n))
    np.testing.assert_allclose(Z[:n, 0], ABk @ Z0[:, 0], rtol=1e-13, atol=1e-13)
    np.testing.assert_array_equal(Z[:, 1:], Z0[:, 1:])
    Z[:n, 0] = 1.79e308  # the prediction overflows: x̂ stays as it is
    Z1 = Z.copy()
    K._predict_only(Z, np.abs(ABk) + 1.0, _nan_work(n))
    assert Z.tobytes() == Z1.tobytes()


# ----------------------------------------------------------------------------- one step
def _random_ekf(seed: int) -> tuple[DualEKF, np.random.Generator]:
    r = np.random.default_rng(seed)
    n, m = int(r.integers(2, 8)), int(r.integers(1, 4))
    ny = int(r.integers(1, n + 1))
    A = np.eye(n) + 0.05 * r.standard_normal((n, n))
    C = r.standard_normal((ny, n))
    model = LinearAffineModel(A, 0.1 * r.standard_normal((n, m)), C,
                              0.01 * r.standard_normal(n), 0.05)
    params = []
    for j in range(0 if seed % 8 == 3 else int(r.integers(1, 6))):  # p = 0: an observer
        tgt = str(r.choice(["F", "H", "z"]))
        col = int(r.integers(n)) if tgt == "F" else (int(r.integers(m)) if tgt == "H" else 0)
        params.append(OracleParameter(f"b{j}", (OracleEntry(tgt, int(r.integers(n)), col,
                                                            float(r.uniform(0.5, 2.0))),),
                                      -0.05, 0.05))
    oracle = AffineOracle(n, m, params)
    p = oracle.n_params
    Xi = _spd(r, ny, 1e-3) if seed % 2 else np.diag(r.uniform(1e-4, 1e-2, ny))
    P3 = np.diag(r.uniform(1e-4, 1e-2, p)) if p else np.zeros((0, 0))
    tuning = EKFTuning(Xi=Xi, P2_0=3e-4 * r.standard_normal((n, p)), P3_0=P3,
                       Upsilon=0.01 * P3, delta=float(r.choice([1e-3, 5.0])))
    screen = MeasurementScreen(gate_sigma=float(r.choice([3.0, 5.0, np.inf])), reinit_after=0,
                               process_std=np.full(n, 1e-2), lower=np.full(ny, -5.0),
                               upper=np.full(ny, 5.0))
    ekf = DualEKF(model, oracle, 0.3 * np.linalg.pinv(C), tuning, screen=screen,
                  learning=seed % 5 != 4, x_hat0=0.3 * r.standard_normal(n))
    return ekf, r


def _state(ekf: DualEKF) -> tuple[np.ndarray, ...]:
    return (ekf._Z, ekf._ABk, ekf._P3, ekf._beta, ekf._Pe, ekf._y_prev, ekf._ch,
            ekf._hist_y, ekf._hist_u, ekf._counters, ekf._zeta)


def _call(ekf: DualEKF, y: np.ndarray, u: np.ndarray) -> int:
    return ekf._kernel_call(ekf._Z, ekf._ABk, ekf._P3, ekf._beta, np.array(y, dtype=float),
                            np.array(u, dtype=float), ekf._Pe, ekf._y_prev, ekf._ch,
                            ekf._hist_y, ekf._hist_u, ekf._counters, ekf._zeta)


def _reference_step(ekf: DualEKF, y: np.ndarray, u: np.ndarray) -> dict[str, object]:
    """One step of eq. (19)–(25) with the screening, in numpy, from the filter's state."""
    n, m, ny = ekf._na, ekf._m, ekf._ny
    sc = ekf._screen
    C, Kh, Xi = ekf._C, np.asarray(ekf._K), np.asarray(ekf._tuning.Xi)
    R, W, Pe_ss = ekf._R_meas, ekf._W, ekf._Pe_ss
    Z = ekf._Z
    x, P2, P3, beta = Z[:n, 0].copy(), Z[:n, 1:].copy(), ekf._P3.copy(), ekf._beta.copy()
    Pe = ekf._Pe.copy()
    ABk = ekf._ABk
    AF, BH, kz = ABk[:, :n], ABk[:, n : n + m], ABk[:, -1]
    lo, hi = (np.full(ny, -np.inf) if sc.lower is None else np.asarray(sc.lower),
              np.full(ny, np.inf) if sc.upper is None else np.asarray(sc.upper))
    zeta = y - C @ x
    status = np.zeros(ny, dtype=np.int64)
    for r in range(ny):
        sigma = np.sqrt(max(C[r] @ Pe @ C[r] + R[r], 0.0))
        if not np.isfinite(y[r]):
            status[r] = K.CH_MISSING
        elif not lo[r] <= y[r] <= hi[r]:
            status[r] = K.CH_IMPLAUSIBLE
        elif not abs(zeta[r]) <= sc.gate_sigma * sigma:
            status[r] = K.CH_GATED
    acc = status == K.CH_ACCEPTED
    flags = 0 if acc.all() else K.EKF_REJECTED
    mode = int(ekf._counters[K.EKF_PE_MODE])
    used = acc.copy()
    if acc.any() and mode != 0:
        steady = np.sqrt(np.einsum("ra,ab,rb->r", C, Pe_ss, C) + R)
        if np.any(acc & (np.abs(np.where(acc, zeta, 0.0)) > sc.gate_sigma * steady)):
            Cs = C[acc]
            Lk = Pe @ Cs.T @ np.linalg.inv(Cs @ Pe @ Cs.T + np.diag(R[acc]))
            x = x + Lk @ zeta[acc]
            Pe = Pe - Lk @ Cs @ Pe
            Pe = 0.5 * (Pe + Pe.T)
            flags |= K.EKF_RETURNED
            used[:] = False
    Ks, Cs, zs = Kh[:, used], C[used], zeta[used]
    x_new = AF @ x + BH @ u + kz + Ks @ zs
    out: dict[str, object] = {"status": status}
    if ekf.learning:
        M = ekf._oracle_aug.jacobian(x, u)
        P2_new = AF @ P2 + M @ P3 - Ks @ Cs @ P2
        P3_new = P3 - ekf._delta * P3 @ P3.T + ekf._Ups
        if used.any():
            L = P2.T @ Cs.T @ np.linalg.inv(Xi[np.ix_(used, used)])
            b = beta + L @ zs
            beta_new = np.clip(b, ekf._oracle_aug.beta_min, ekf._oracle_aug.beta_max)
            if np.any(beta_new != b):
                flags |= K.EKF_CLIPPED
            P3_new = P3_new - L @ Xi[np.ix_(used, used)] @ L.T
        else:
            beta_new = beta
        P3_new = 0.5 * (P3_new + P3_new.T)
        if not _numpy_positive_definite(P3_new):
            flags |= K.EKF_REPAIR
        out.update(P2=P2_new, P3=P3_new, beta=beta_new)
    all_used = bool(used.all())
    if not (all_used and mode == 0):
        Kx = Kh * used
        Phi = AF - Kx @ C
        Pe = Phi @ Pe @ Phi.T + W + Kx @ np.diag(R) @ Kx.T
        Pe = 0.5 * (Pe + Pe.T)
        if all_used and np.max(np.abs(Pe - Pe_ss)) <= K.EKF_PE_STEADY_TOL * np.max(
                np.abs(np.diag(Pe_ss))):
            Pe = Pe_ss.copy()
    out.update(x=np.clip(x_new, ekf._x_bounds[0], ekf._x_bounds[1]), Pe=Pe, flags=flags)
    return out


@pytest.mark.parametrize("seed", range(16))
def test_one_step_of_the_kernel_equals_the_numpy_equations(seed: int) -> None:
    ekf, r = _random_ekf(seed)
    n, m, ny = ekf._na, ekf._m, ekf._ny
    kinds = {"accepted": 0, "rejected": 0, "returned": 0}
    for step in range(40):
        y = ekf._C @ ekf._Z[:n, 0] + 0.02 * r.standard_normal(ny)
        q = r.random()
        if q < 0.15:
            y[r.integers(ny)] = np.nan
        elif q < 0.25:
            y[r.integers(ny)] += float(r.choice([0.5, 3.0]))
        elif q < 0.3:
            y[r.integers(ny)] = 9.0  # implausible
        elif q < 0.35:
            y[:] = np.nan
        if step % 13 == 12:  # a gap on channel 0, then a jump: the returning path
            ekf._counters[K.EKF_PE_MODE] = 1
            ekf._Pe[...] *= 30.0
            y[0] += 0.4
        u = r.standard_normal(m)
        ref = _reference_step(ekf, y, u)
        flags = _call(ekf, y, u)
        np.testing.assert_array_equal(ekf._status, ref["status"])
        assert flags & ~K.EKF_STATE_CLIPPED == ref["flags"], (step, flags, ref["flags"])
        np.testing.assert_allclose(ekf._Z[:n, 0], ref["x"], rtol=1e-9, atol=1e-10)
        np.testing.assert_allclose(ekf._Pe, ref["Pe"], rtol=1e-9, atol=1e-12)
        if ekf.learning:
            np.testing.assert_allclose(ekf._Z[:n, 1:], ref["P2"], rtol=1e-9, atol=1e-12)
            np.testing.assert_allclose(ekf._P3, ref["P3"], rtol=1e-9, atol=1e-14)
            np.testing.assert_allclose(ekf._beta, ref["beta"], rtol=1e-9, atol=1e-14)
        kinds["returned" if flags & K.EKF_RETURNED else
              "rejected" if flags & K.EKF_REJECTED else "accepted"] += 1
        if flags & K.EKF_REPAIR:  # as DualEKF.update does it: P3 back to PSD
            lam, V = np.linalg.eigh(ekf._P3)
            ekf._P3[...] = (V * np.maximum(lam, 1e-12)) @ V.T
            ekf._P3[...] = 0.5 * (ekf._P3 + ekf._P3.T)
    assert kinds["accepted"] and kinds["rejected"], kinds


# ----------------------------------------------------------------------------- workspaces
@pytest.mark.parametrize("seed", range(4))
def test_the_content_of_the_workspaces_never_matters(seed: int) -> None:
    a, r = _random_ekf(seed)
    b, _ = _random_ekf(seed)
    b._work[:] = np.nan
    b._iwork[:] = -(2**40)
    n, m, ny = a._na, a._m, a._ny
    for step in range(60):
        y = a._C @ a._Z[:n, 0] + 0.02 * r.standard_normal(ny)
        if step % 7 == 3:
            y[r.integers(ny)] = np.nan
        if step % 11 == 5:
            y[0] += 2.0
        u = r.standard_normal(m)
        assert _call(a, y, u) == _call(b, y, u)
        for x, z in zip(_state(a), _state(b), strict=True):
            assert x.tobytes() == z.tobytes()
        b._work[:] = r.standard_normal(b._work.size) * 1e300  # garbage between calls


def test_short_workspaces_are_refused_and_nothing_changes() -> None:
    ekf, _ = _random_ekf(3)
    n_work, n_iwork = K.ekf_work_lengths(ekf._na, ekf._p, ekf._ny)
    assert ekf._work.size == n_work and ekf._iwork.size == n_iwork
    y, u = ekf._C @ ekf._Z[: ekf._na, 0], np.zeros(ekf._m)
    before = [x.copy() for x in _state(ekf)]
    for work, iwork in ((np.zeros(n_work - 1), ekf._iwork),
                        (ekf._work, np.zeros(n_iwork - 1, np.int64))):
        ekf._work, ekf._iwork = work, iwork
        assert _call(ekf, y, u) == K.EKF_BAD_WORKSPACE
        for x, z in zip(before, _state(ekf), strict=True):
            assert x.tobytes() == z.tobytes()
        with pytest.raises(RuntimeError, match="workspaces are too short"):
            ekf.update(y, u)

"""Dual extended Kalman filter (paper V-B, eq. 19–25) and its design checks (V-A, V-B).

The state is estimated by a Luenberger observer with gain K̂ on the learned model,
the oracle parameters β by an EKF that treats them as a random walk
``β[n+1] = β[n] + μ[n]``, ``cov μ = Υ``:

    x̂[n+1] = (A+F)x̂[n] + (B+H)u[n] + (k+z) + K̂ ζ[n]            (19)
    ζ[n]   = y[n] − C x̂[n]                                       (20)
    L[n]   = P2[n]' C' Ξ⁻¹                                        (21)
    P2[n+1] = (A+F)P2[n] + M[n]P3[n] − K̂ Ξ L[n]'                  (22)
    P3[n+1] = P3[n] − L[n] Ξ L[n]' − δ P3[n]P3[n]' + Υ            (23)
    M[n]   = ∂(F x̂[n] + H u[n] + z)/∂β                            (24)
    β[n+1] = bound(β[n] + L[n] ζ[n])                              (25)

with F, H, z evaluated at β[n]; every right-hand side uses step-n quantities.

Design helpers: :func:`observer_gain` (pole placement, re-exported from
:mod:`lbmpc.learning.observer`), :func:`check_observer_stability` (spectral radius of
A + F(β) − K̂C over the β box and the Bauer–Fike bound, V-B),
:func:`joint_observability` (the local rank test of the augmented system (18), V-A)
and :func:`quadrotor_ekf_tuning` (the tuning of ``docs/quadrotor-numbers.md``).
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike
from scipy.linalg import solve_discrete_lyapunov

from lbmpc._compilation import logged
from lbmpc._validation import FloatArray, as_matrix, as_square, as_vector, check_positive, frozen_array
from lbmpc.learning.observer import observer_gain
from lbmpc.learning.oracle import AffineOracle, OracleEntry, OracleParameter
from lbmpc.model import LinearAffineModel
from lbmpc.mpc import _kernels

__all__ = [
    "CHANNEL_STATUS",
    "DEFAULT_DELTA",
    "DualEKF",
    "EKFTuning",
    "InputDisturbance",
    "MeasurementScreen",
    "ObservabilityReport",
    "ObserverStability",
    "check_observer_stability",
    "joint_observability",
    "observer_gain",
    "offset_free_observer_gain",
]

#: Default δ of eq. (23). Not published; chosen so that, with no information in the
#: measurements (L = 0), the largest quadrotor parameter variance saturates at
#: P3_ss = sqrt(Υ/δ) ≈ 10·P3[0] instead of growing by Υ every step without bound
#: (δ = 1e-3 / max diag P3[0] ≈ 5 for the quadrotor tuning). It is "gentle": the
#: forgetting rate δ·P3 is ~1e-3 per step at P3[0] (a time constant of ~25 s at 40 Hz),
#: and δ·λ_max(P3) ≪ 1/2 keeps P ↦ P − δP² monotone, i.e. it never flips a variance
#: negative by itself.
DEFAULT_DELTA: float = 5.0

#: Names of the per-channel screening outcomes (:attr:`DualEKF.last_status`), by code.
CHANNEL_STATUS: tuple[str, ...] = ("accepted", "missing", "implausible", "stale", "gated")


# --------------------------------------------------------------------------- tuning
@dataclass(frozen=True, eq=False)
class EKFTuning:
    """Noise and initial-covariance tuning of the dual EKF (arrays read-only).

    Attributes
    ----------
    Xi : ndarray (p_y, p_y)
        Measurement noise covariance Ξ (symmetric positive definite).
    P2_0 : ndarray (n, p)
        Initial state–parameter cross-covariance P2[0].
    P3_0 : ndarray (p, p)
        Initial parameter covariance P3[0] (symmetric PSD).
    Upsilon : ndarray (p, p)
        Parameter random-walk covariance Υ (symmetric PSD).
    delta : float
        δ > 0 of eq. (23).

    Examples
    --------
    One parameter, one measured channel:

    >>> t = EKFTuning(Xi=[[1.0]], P2_0=[[0.0]], P3_0=[[0.05]], Upsilon=[[0.0]], delta=1e-3)
    >>> t.P3_0, t.P3_0.flags.writeable
    (array([[0.05]]), False)
    """

    Xi: FloatArray
    P2_0: FloatArray
    P3_0: FloatArray
    Upsilon: FloatArray
    delta: float = DEFAULT_DELTA

    def __post_init__(self) -> None:
        Xi = as_square(self.Xi, "Xi")
        P3 = as_square(self.P3_0, "P3_0")
        p = P3.shape[0]
        P2 = as_matrix(self.P2_0, "P2_0", None, p)
        Ups = as_square(self.Upsilon, "Upsilon", p)
        _check_spd(Xi, "Xi", strict=True)
        _check_spd(P3, "P3_0", strict=False)
        _check_spd(Ups, "Upsilon", strict=False)
        for name, value in (("Xi", Xi), ("P2_0", P2), ("P3_0", P3), ("Upsilon", Ups)):
            object.__setattr__(self, name, frozen_array(value))
        object.__setattr__(self, "delta", check_positive(self.delta, "delta"))


def _check_spd(M: FloatArray, name: str, *, strict: bool) -> None:
    if M.size == 0:
        return
    if not np.allclose(M, M.T, rtol=1e-10, atol=1e-14):
        raise ValueError(f"{name} must be symmetric")
    lam_min = float(np.linalg.eigvalsh(M).min())
    scale = max(float(np.abs(M).max()), np.finfo(float).tiny)
    if (strict and lam_min <= 0.0) or lam_min < -1e-12 * scale:
        want = "positive definite" if strict else "positive semi-definite"
        raise ValueError(f"{name} must be {want}, smallest eigenvalue {lam_min:.3g}")


# ------------------------------------------------------------------ robust measurements
@dataclass(frozen=True, eq=False)
class MeasurementScreen:
    """How measurements are screened before they enter the estimator (per channel).

    Every channel of every measurement is classified before the update (19)–(25):

    * *missing*: not finite (a dropout);
    * *implausible*: outside ``[lower, upper]`` (a physically impossible value);
    * *stale*: bit-identical to the previous sample ``stale_after`` times in a row (a
      frozen sensor repeats its last frame; a real sensor with noise never does);
    * *gated*: the innovation ``ζ_r = y_r − (C x̂)_r`` exceeds ``gate_sigma`` standard
      deviations of its prediction, ``σ_r² = (C P_e C')_rr + noise_std_r²``, where
      ``P_e`` is the error covariance of the state observer, propagated every step with
      the channels actually used and the model-error covariance ``diag(process_std²)``;
    * otherwise *accepted*.

    Rejected channels are left out of the update as if they had not been measured; the
    others are used (a spike on one channel does not disturb the rest). While a channel
    is not used, ``P_e`` grows, so the gate widens by itself when measurements return.
    A channel gated ``reinit_after`` times in a row means the estimate, not the sensor,
    is wrong (no lock-out): the state is re-initialised by least squares from the last
    ``reinit_window`` measurements, checked for consistency, with ``P_e`` set to the
    covariance of that fit times ``reinit_inflation``. If that window is inconsistent
    (a sensor that keeps jumping) the re-initialisation is postponed, and the channel
    is screened against the steady-state gate from then on: it cannot come back
    through the gate its own rejections widened.

    *Back after a gap.* The fixed gain K̂ is made for the innovations of steady
    operation. When an accepted innovation is beyond the steady-state gate (possible
    only while ``P_e`` is grown, after a dropout), that step corrects x̂ by the
    covariance instead, ``x̂ += P_e C_s' (C_s P_e C_s' + R_s)⁻¹ ζ_s`` (a Kalman
    measurement update), and does not learn from the innovation.

    Parameters
    ----------
    noise_std : array_like (p_y,), optional
        Standard deviation of the *actual* sensor noise per channel (units of y). Default:
        ``sqrt(diag Ξ)`` of the EKF tuning (a tuning value, usually larger than the
        sensor's).
    process_std : array_like (n,), optional
        Standard deviation of one step of model error per state, for ``P_e`` only
        (default 0). For the quadrotor a third of the half-widths of D.
    gate_sigma : float, default 5
        Gate in standard deviations; ``inf`` disables the gate.
    lower, upper : array_like (p_y,), optional
        Plausibility bounds per channel (default ±inf).
    stale_after : int, default 0
        Exact repeats after which a channel is stale (0 disables: a noise-free simulated
        sensor at rest repeats its value legitimately).
    reinit_after : int, default 8
        Consecutive gated samples on one channel that trigger a re-initialisation
        (0 disables).
    reinit_window : int, default 8
        Measurements used by the re-initialisation (≥ 2).
    reinit_inflation : float, default 4
        Multiplier of the fit's covariance for ``P_e`` after a re-initialisation (≥ 1).

    Examples
    --------
    A dual EKF on the scalar integrator ``x⁺ = x + u`` that screens its one channel
    (plausible within ±10):

    >>> from lbmpc.model import LinearAffineModel
    >>> from lbmpc.learning.oracle import AffineOracle, OracleEntry, OracleParameter
    >>> oracle = AffineOracle(1, 1, [OracleParameter("z", (OracleEntry("z", 0),), -1.0, 1.0)])
    >>> tuning = EKFTuning(Xi=[[1.0]], P2_0=[[0.0]], P3_0=[[0.05]], Upsilon=[[0.0]], delta=1e-3)
    >>> ekf = DualEKF(LinearAffineModel([[1.0]], [[1.0]], [[1.0]]), oracle, [[0.5]], tuning,
    ...               screen=MeasurementScreen(lower=[-10.0], upper=[10.0]))
    >>> _ = ekf.update([50.0], [0.0])
    >>> ekf.last_status, ekf.last_message
    (('implausible',), 'measurement rejected: y0 implausible')
    >>> _ = ekf.update([float("nan")], [0.0])
    >>> ekf.last_status, ekf.n_rejected
    (('missing',), 2)
    """

    noise_std: ArrayLike | None = None
    process_std: ArrayLike | None = None
    gate_sigma: float = 5.0
    lower: ArrayLike | None = None
    upper: ArrayLike | None = None
    stale_after: int = 0
    reinit_after: int = 8
    reinit_window: int = 8
    reinit_inflation: float = 4.0

    def __post_init__(self) -> None:
        set_ = object.__setattr__
        for name in ("noise_std", "process_std"):
            v = getattr(self, name)
            if v is not None:
                arr = as_vector(v, name, None)
                if np.any(arr < 0):
                    raise ValueError(f"{name} must be >= 0")
                set_(self, name, frozen_array(arr))
        for name in ("lower", "upper"):
            v = getattr(self, name)
            if v is not None:
                arr = as_vector(v, name, None, finite=False)
                if np.isnan(arr).any():
                    raise ValueError(f"{name} must not be NaN")
                set_(self, name, frozen_array(arr))
        g = float(self.gate_sigma)
        if not g > 0:
            raise ValueError(f"gate_sigma must be > 0 (inf disables the gate), got {self.gate_sigma!r}")
        set_(self, "gate_sigma", g)
        for name, low in (("stale_after", 0), ("reinit_after", 0), ("reinit_window", 2)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int | np.integer) or v < low:
                raise ValueError(f"{name} must be an integer >= {low}, got {v!r}")
            set_(self, name, int(v))
        r = float(self.reinit_inflation)
        if not (np.isfinite(r) and r >= 1.0):
            raise ValueError(f"reinit_inflation must be finite and >= 1, got {self.reinit_inflation!r}")
        set_(self, "reinit_inflation", r)


@dataclass(frozen=True, eq=False)
class InputDisturbance:
    """Offset-free estimation: additive disturbances on some inputs (Pannocchia–Rawlings).

    The plant is modelled as ``x⁺ = A x + B (u + d) + k``, ``d⁺ = d`` with ``d`` nonzero
    only on the inputs listed: the estimator adds ``d`` to its state and estimates it
    with the observer gain's extra rows, and a controller that reads
    :attr:`DualEKF.input_disturbance` plans the *effective* input ``u + d`` (the
    command it sends is that minus ``d``). A steady error that the oracle's bounds
    cannot learn (a thrust loss, a mass change) is then removed, with or without
    learning.

    Parameters
    ----------
    inputs : sequence of int
        Indices of the inputs with a disturbance (e.g. ``(2,)``: the thrust).
    lower, upper : array_like (len(inputs),)
        Bounds of the estimate (units of the inputs); it is clipped into them.
    process_std : float or array_like (len(inputs),), default 0
        Standard deviation of one step of the disturbance's random walk, for the gate's
        error covariance only.
    persistence : float, default 1
        λ of ``d⁺ = λ d`` in the estimator's model (0 < λ ≤ 1). 1 is the textbook
        integrating disturbance. Slightly below 1 (e.g. 0.999, a 1000-step memory) gives
        d a weak pull toward zero: next to an oracle whose parameters explain the same
        offsets (a thrust gain and a vertical offset at hover cannot be told apart), d
        then keeps only what the bounded β cannot explain instead of drifting against
        it along the unobservable direction. The steady offset this leaves is
        ``(1 − λ) d / K̂_d`` of the measured output (a fraction of a millimetre for the
        quadrotor).
    """

    inputs: tuple[int, ...]
    lower: ArrayLike
    upper: ArrayLike
    process_std: ArrayLike = 0.0
    persistence: float = 1.0

    def __post_init__(self) -> None:
        idx = tuple(int(i) for i in self.inputs)
        if not idx or len(set(idx)) != len(idx):
            raise ValueError(f"inputs must be distinct input indices, got {self.inputs!r}")
        nd = len(idx)
        lo = as_vector(self.lower, "lower", nd)
        hi = as_vector(self.upper, "upper", nd)
        if np.any(lo > hi):
            raise ValueError("lower must be <= upper elementwise")
        std = np.broadcast_to(np.asarray(self.process_std, dtype=np.float64), (nd,))
        if not np.all(np.isfinite(std)) or np.any(std < 0):
            raise ValueError("process_std must be finite and >= 0")
        object.__setattr__(self, "inputs", idx)
        object.__setattr__(self, "lower", frozen_array(lo))
        object.__setattr__(self, "upper", frozen_array(hi))
        object.__setattr__(self, "process_std", frozen_array(std))
        lam = float(self.persistence)
        if not 0.0 < lam <= 1.0:
            raise ValueError(f"persistence must lie in (0, 1], got {self.persistence!r}")
        object.__setattr__(self, "persistence", lam)

    @property
    def n_disturbances(self) -> int:
        """len(d)."""
        return len(self.inputs)

    def augment(self, model: LinearAffineModel) -> LinearAffineModel:
        """The model on ``(x, d)``: ``[[A, B_d], [0, λI]]``, ``[B; 0]``, ``[C, 0]``, ``[k; 0]``."""
        n, m = model.n_states, model.n_inputs
        if any(not 0 <= i < m for i in self.inputs):
            raise ValueError(f"inputs must be in [0, {m}), got {self.inputs}")
        nd = self.n_disturbances
        A = np.zeros((n + nd, n + nd))
        A[:n, :n] = model.A
        A[:n, n:] = model.B[:, list(self.inputs)]
        A[n:, n:] = self.persistence * np.eye(nd)
        B = np.vstack([model.B, np.zeros((nd, m))])
        C = np.hstack([model.C, np.zeros((model.n_outputs, nd))])
        return LinearAffineModel(A, B, C, np.concatenate([model.k, np.zeros(nd)]), model.dt)


def offset_free_observer_gain(model: LinearAffineModel, disturbance: InputDisturbance,
                              poles: Sequence[complex]) -> FloatArray:
    """Observer gain ``(n + n_d) × p_y`` for the augmented model by pole placement.

    ``poles`` (n + n_d of them) are placed for ``A_aug − K̂ C_aug``; the augmented pair is
    detectable iff ``rank [[A − I, B_d], [C, 0]] = n + n_d`` (offset-free condition).
    """
    aug = disturbance.augment(model)
    return observer_gain(aug.A, aug.C, poles)


def _augment_oracle(oracle: AffineOracle, disturbance: InputDisturbance | None) -> AffineOracle:
    """The oracle on the augmented state: an H entry on a disturbed input also multiplies d
    (the learned input matrix acts on the effective input u + d)."""
    if disturbance is None:
        return oracle
    n, m = oracle.n_states, oracle.n_inputs
    col = {i: n + a for a, i in enumerate(disturbance.inputs)}
    params = []
    for par in oracle.parameters:
        entries = list(par.entries)
        entries += [OracleEntry("F", e.row, col[e.col], e.scale) for e in par.entries
                    if e.target == "H" and e.col in col]
        params.append(OracleParameter(par.name, tuple(entries), par.lower, par.upper))
    return AffineOracle(n + disturbance.n_disturbances, m, tuple(params))


# ------------------------------------------------------------------------ the filter
class DualEKF:
    """Dual EKF of eq. (19)–(25): Luenberger state observer + EKF on β, robust measurements.

    Parameters
    ----------
    model : LinearAffineModel
        Nominal A, B, C, k.
    oracle : AffineOracle
        Sparsity pattern and bounds of β.
    K_hat : array_like, shape (n, p_y), or (n + n_d, p_y) with a ``disturbance``
        Luenberger gain; A + F(β) − K̂C should be stable on the β box
        (see :func:`check_observer_stability`).
    tuning : EKFTuning
        Ξ, P2[0], P3[0], Υ, δ.
    x_hat0 : array_like, shape (n,), optional
        Initial state estimate (default 0).
    beta0 : array_like, shape (p,), optional
        Initial parameters (default 0), clipped into the box.
    learning : bool, default True
        Learning switch, see :attr:`learning`.
    screen : MeasurementScreen, optional
        Per-channel screening of the measurements (outliers, dropouts, stale sensors,
        re-initialisation). Default ``MeasurementScreen()``: sensor noise from Ξ, a
        5σ gate, no stale detection.
    disturbance : InputDisturbance, optional
        Offset-free estimation of additive input disturbances (the estimator's state is
        then ``(x, d)``; ``K_hat`` has the extra rows).
    channel_names : sequence of str, optional
        Names of the measured channels for messages (default ``y0``, ``y1``, …).

    Notes
    -----
    *Covariance guard.* After (23) P3 is symmetrised, ``(P3 + P3')/2``, and checked
    with a Cholesky factorisation. The subtraction of ``LΞL'`` and ``δP3P3'`` can make
    it indefinite in floating point (or for a large δ); if the factorisation fails the
    eigenvalues are clipped at ``1e-12·max diag P3[0]`` and the step is flagged
    (:attr:`n_p3_repairs`). P3 therefore stays symmetric positive (semi-)definite.

    *Measurements* (:class:`MeasurementScreen`). Rejected channels are left out of
    (19)–(25) as if unmeasured (with a non-diagonal Ξ the accepted block of Ξ is
    inverted); with none accepted the step is a prediction only (ζ = 0, L = 0: no K̂ζ
    term, no β change, P3 gets only −δP3² + Υ). Every rejection is counted
    (:attr:`n_rejected`, :attr:`channel_counts`) and described (:attr:`last_message`).
    If an update would still produce a non-finite x̂, P2, P3 or β (overflow), it is
    discarded the same way. NaN never enters the estimates. A wrong shape, or a
    non-finite input ``u``, raises ValueError.

    *Learning off.* β, P2 and P3 are frozen and the state observer runs on the model
    with F, H, z of the frozen β (LBMPC's learned model without adaptation). A single
    parameter whose row and column of P3[0] and Υ are zero is never updated (L's row
    is zero): that is how to freeze part of the oracle.

    *Speed.* An update is one compiled call (:func:`lbmpc.mpc._kernels.dual_ekf_update`),
    loaded by the constructor. It allocates nothing and is compiled without numba's
    reference counting: its temporaries are views of two workspaces the constructor
    allocates.

    *Protocol.* It is an :class:`lbmpc.learning.observer.Estimator` (``x_hat``, ``reset``,
    ``update``) with ``beta``: what :class:`lbmpc.mpc.controller.LBMPCController` needs with an
    oracle. An oracle without parameters (``AffineOracle(n, m, [])``, with ``P2_0`` of
    shape (n, 0) and empty ``P3_0``, ``Upsilon``) makes it a screened state observer.

    Examples
    --------
    The plant ``x⁺ = x + u + 0.05`` modelled as ``x⁺ = x + u``: the oracle's ``z`` learns
    the missing 0.05 from the measurements.

    >>> from lbmpc.model import LinearAffineModel
    >>> from lbmpc.learning.oracle import AffineOracle, OracleEntry, OracleParameter
    >>> oracle = AffineOracle(1, 1, [OracleParameter("z", (OracleEntry("z", 0),), -1.0, 1.0)])
    >>> tuning = EKFTuning(Xi=[[1.0]], P2_0=[[0.0]], P3_0=[[0.05]], Upsilon=[[0.0]], delta=1e-3)
    >>> ekf = DualEKF(LinearAffineModel([[1.0]], [[1.0]], [[1.0]]), oracle, [[0.5]], tuning)
    >>> x = 0.0
    >>> for _ in range(100):
    ...     x_hat, beta = ekf.update([x], [0.0])
    ...     x += 0.05
    >>> round(float(beta[0]), 2), bool(abs(x_hat[0] - x) < 0.01)  # β, and x̂ tracks x
    (0.05, True)

    """

    def __init__(
        self,
        model: LinearAffineModel,
        oracle: AffineOracle,
        K_hat: ArrayLike,
        tuning: EKFTuning,
        *,
        x_hat0: ArrayLike | None = None,
        beta0: ArrayLike | None = None,
        learning: bool = True,
        screen: MeasurementScreen | None = None,
        disturbance: InputDisturbance | None = None,
        channel_names: Sequence[str] | None = None,
    ) -> None:
        n, m, ny = model.n_states, model.n_inputs, model.n_outputs
        if oracle.n_states != n or oracle.n_inputs != m:
            raise ValueError(
                f"oracle is for {oracle.n_states} states and {oracle.n_inputs} inputs, "
                f"model has {n} and {m}"
            )
        p = oracle.n_params
        nd = 0 if disturbance is None else disturbance.n_disturbances
        na = n + nd
        self._model = model
        self._oracle = oracle
        self._tuning = tuning
        self._disturbance = disturbance
        # Where d̂ sits in the input vector (input_disturbance runs every period).
        self._disturbance_inputs = (np.zeros(0, dtype=np.intp) if disturbance is None
                                    else np.array(disturbance.inputs, dtype=np.intp))
        aug = model if disturbance is None else disturbance.augment(model)
        self._K = frozen_array(as_matrix(K_hat, "K_hat", na, ny))
        if tuning.Xi.shape != (ny, ny):
            raise ValueError(f"Xi must have shape ({ny}, {ny}), got {tuning.Xi.shape}")
        if tuning.P2_0.shape != (n, p):
            raise ValueError(f"P2_0 must have shape ({n}, {p}), got {tuning.P2_0.shape}")
        if tuning.P3_0.shape != (p, p):
            raise ValueError(f"P3_0 must have shape ({p}, {p}), got {tuning.P3_0.shape}")
        self._n, self._m, self._ny, self._p, self._nd = n, m, ny, p, nd
        self._na = na
        self._screen = screen if screen is not None else MeasurementScreen()
        sc = self._screen
        names = tuple(channel_names) if channel_names is not None else tuple(
            f"y{r}" for r in range(ny))
        if len(names) != ny:
            raise ValueError(f"channel_names must have {ny} entries, got {len(names)}")
        self._names = names
        # Constant pieces of (21)–(23): L = P2'(C'Ξ⁻¹), and ΞL' = C P2 so that
        # K̂ΞL' = K̂ C P2 and LΞL' = L (C P2) need no Ξ products at run time.
        self._aug = aug
        self._A, self._B, self._C, self._k = aug.A, aug.B, aug.C, aug.k
        Xi = tuning.Xi
        self._Xi_diagonal = bool(np.count_nonzero(Xi - np.diag(np.diag(Xi))) == 0)
        self._CtXi = frozen_array(np.linalg.solve(Xi, aug.C).T)
        self._delta = float(tuning.delta)
        self._Ups = frozen_array(tuning.Upsilon)
        self._eig_floor = 1e-12 * max(float(np.max(np.diag(tuning.P3_0), initial=0.0)), 1e-300)
        self._learning = bool(learning)
        # Screening arrays: sensor noise variances, model-error covariance, bounds.
        noise = np.sqrt(np.diag(Xi)) if sc.noise_std is None else as_vector(
            sc.noise_std, "screen.noise_std", ny)
        self._noise_std = frozen_array(noise)
        proc = np.zeros(n) if sc.process_std is None else as_vector(
            sc.process_std, "screen.process_std", n)
        wd = np.zeros(0) if disturbance is None else np.asarray(disturbance.process_std)
        self._W = np.diag(np.concatenate([proc, wd]) ** 2)
        lo = np.full(ny, -np.inf) if sc.lower is None else as_vector(
            sc.lower, "screen.lower", ny, finite=False)
        hi = np.full(ny, np.inf) if sc.upper is None else as_vector(
            sc.upper, "screen.upper", ny, finite=False)
        x_bounds = np.array([np.full(na, -np.inf), np.full(na, np.inf)])
        if disturbance is not None:
            x_bounds[0, n:] = disturbance.lower
            x_bounds[1, n:] = disturbance.upper
        self._x_bounds = x_bounds
        # Steady-state error covariance of the observer with every channel used: the
        # gate's starting point (after reset it is inflated like a re-initialisation).
        Phi = aug.A - self._K @ aug.C
        if float(np.max(np.abs(np.linalg.eigvals(Phi)))) < 1.0:
            Q = self._W + self._K @ np.diag(noise**2) @ self._K.T
            Pe_ss = np.asarray(solve_discrete_lyapunov(Phi, Q), dtype=np.float64)
            Pe_ss = 0.5 * (Pe_ss + Pe_ss.T)
        else:  # not a stable observer on the nominal model: start wide open
            Pe_ss = np.diag(np.full(na, 1e6))
        self._Pe_ss = frozen_array(Pe_ss)
        self._Pe = np.array(Pe_ss, copy=True)
        self._R_meas = noise**2
        # Work buffer Z = [x̂ P2; u 0; 1 0] ((n+m+1) × (1+p)): with [A+F | B+H | k+z]
        # one product gives both the prediction (A+F)x̂ + (B+H)u + k + z and (A+F)P2.
        self._Z = np.zeros((na + m + 1, 1 + p))
        self._ABk0 = np.concatenate([self._A, self._B, self._k[:, None]], axis=1)
        self._oracle_aug = _augment_oracle(oracle, disturbance)
        # The constant arguments of the update kernel, as private C-ordered copies (a
        # few packed arrays: each argument costs ~0.2 µs of dispatch).
        own = _kernels.owned
        o = self._oracle_aug
        self._kernel_const = (
            own(aug.C), own(self._K), own(self._CtXi), own(Xi), own(self._Ups),
            own(np.array([o.beta_min, o.beta_max])),
            own(np.array(o.coordinates[:3]), np.int64), own(o.coordinates.scale))
        self._kernel_screen = (own(self._Pe_ss), own(self._W), own(self._R_meas),
                               own(np.array([lo, hi])))
        self._fcfg = own(np.array([float(sc.gate_sigma), self._delta]))
        self._icfg = own(np.array([sc.stale_after, sc.reinit_after, int(self._learning),
                                   int(self._Xi_diagonal)]), np.int64)
        self._y_prev = np.full(ny, np.nan)
        # Per channel: exact-repeat count, gated run, screening code (views of one array).
        self._ch = np.zeros((3, ny), dtype=np.int64)
        self._same, self._run, self._status = self._ch[0], self._ch[1], self._ch[2]
        self._counters = np.zeros(3, dtype=np.int64)  # history position, length, Pe mode
        self._zeta = np.zeros(ny)
        w = sc.reinit_window
        self._hist_y = np.full((w, ny), np.nan)
        self._hist_u = np.zeros((w, m))
        # The update kernel's workspaces (it allocates nothing: every temporary is a view).
        n_work, n_iwork = _kernels.ekf_work_lengths(na, p, ny)
        self._work = np.zeros(n_work)
        self._iwork = np.zeros(n_iwork, dtype=np.int64)
        # β, P3 and the learned model, written in place from here on (reset, learning).
        # ``arrays_id`` names this set of arrays (a new one if __init__ runs again).
        self._arrays_id = object()
        self._beta = np.zeros(p)
        self._P3 = np.zeros((p, p))
        self._ABk = self._ABk0.copy()
        self.reset(np.zeros(n) if x_hat0 is None else x_hat0, beta0)
        with logged():  # the first run after an install: numba compiles, and says so
            self._warm_up()

    def _kernel_call(self, Z: FloatArray, ABk: FloatArray, P3: FloatArray, beta: FloatArray,
                     y: FloatArray, u: FloatArray, Pe: FloatArray, y_prev: FloatArray,
                     ch: np.ndarray, hist_y: FloatArray, hist_u: FloatArray,
                     counters: np.ndarray, zeta: FloatArray) -> int:
        C, K, CtXi, Xi, Ups, bb, oi, os_ = self._kernel_const
        Pe_ss, W, R, yb = self._kernel_screen
        return int(_kernels.dual_ekf_update(
            Z, ABk, self._ABk0, P3, beta, y, u, C, K, CtXi, Xi, Ups, bb, oi, os_, Pe, Pe_ss, W, R,
            yb, y_prev, ch, self._x_bounds, hist_y, hist_u, counters, zeta, self._fcfg,
            self._icfg, self._work, self._iwork))

    def compiled_update_arguments(self) -> tuple[np.ndarray, ...]:
        """The arguments of the compiled update (``dual_ekf_update`` of
        :mod:`lbmpc.mpc._kernels`) but ``y`` and ``u``, in its order: this estimator's own
        arrays, which keep their identity for its lifetime (and are bound again after a
        copy; :attr:`arrays_id` changes with them if ``__init__`` runs again). For a
        caller that runs the update inside its own compiled step
        (:class:`~lbmpc.mpc.controller.LBMPCController`); it then calls
        :meth:`finish_compiled_update` with the kernel's flags, which is what
        :meth:`update` does after the kernel.

        Examples
        --------
        >>> from lbmpc.quadrotor.controllers import make_quadrotor_controller
        >>> est = make_quadrotor_controller("lbmpc").estimator
        >>> args = est.compiled_update_arguments()
        >>> len(args), args[0] is est.compiled_update_arguments()[0]
        (29, True)
        """
        C, K, CtXi, Xi, Ups, bb, oi, os_ = self._kernel_const
        Pe_ss, W, R, yb = self._kernel_screen
        return (self._Z, self._ABk, self._ABk0, self._P3, self._beta, C, K, CtXi, Xi, Ups, bb,
                oi, os_, self._Pe, Pe_ss, W, R, yb, self._y_prev, self._ch, self._x_bounds,
                self._hist_y, self._hist_u, self._counters, self._zeta, self._fcfg,
                self._icfg, self._work, self._iwork)

    @property
    def arrays_id(self) -> object:
        """An object naming this estimator's arrays of :meth:`compiled_update_arguments`
        (another one if ``__init__`` runs again and makes new arrays)."""
        return self._arrays_id

    def disturbance_rows(self) -> np.ndarray:
        """For each input, the row of the disturbance estimate in the compiled update's
        ``Z`` (:meth:`compiled_update_arguments`), −1 where there is none: the entries of
        :attr:`input_disturbance`.

        Examples
        --------
        >>> from lbmpc.quadrotor.controllers import make_quadrotor_controller
        >>> make_quadrotor_controller("lbmpc").estimator.disturbance_rows().tolist()
        [-1, -1, 10]
        """
        rows = np.full(self._m, -1, dtype=np.int64)
        if self._disturbance is not None:
            rows[self._disturbance_inputs] = np.arange(self._n, self._na)
        return rows

    def __setstate__(self, state: dict[str, Any]) -> None:
        """After a deep copy or unpickling: the per-channel counters are views of one
        array the kernel writes (``_ch``), bound again (a copy made them separate)."""
        self.__dict__.update(state)
        self._same, self._run, self._status = self._ch[0], self._ch[1], self._ch[2]

    def __copy__(self) -> DualEKF:
        """An independent estimator, as :func:`copy.deepcopy` (a shallow copy would share
        every state array with this one: stepping either would move both)."""
        return copy.deepcopy(self)

    def _warm_up(self) -> None:
        """Compile (or load) the update kernel on scratch copies, so the first update
        of a control loop does not pay for it."""
        self._kernel_call(self._Z.copy(), self._ABk.copy(), self._P3.copy(), self._beta.copy(),
                          np.zeros(self._ny), np.zeros(self._m), self._Pe.copy(),
                          self._y_prev.copy(), self._ch.copy(), self._hist_y.copy(),
                          self._hist_u.copy(), self._counters.copy(), self._zeta.copy())

    # ---------------------------------------------------------------- state access
    @property
    def x_hat(self) -> FloatArray:
        """Current state estimate x̂[n] (a copy)."""
        return self._Z[: self._n, 0].copy()

    @property
    def disturbance(self) -> FloatArray:
        """Current estimate of the input disturbances d (a copy; empty without one)."""
        return self._Z[self._n : self._na, 0].copy()

    @property
    def input_disturbance(self) -> FloatArray:
        """The disturbance estimate as an input-space vector (m,): ``u_eff = u + this``."""
        out = np.zeros(self._m)
        if self._disturbance is not None:
            out[self._disturbance_inputs] = self._Z[self._n : self._na, 0]
        return out

    @property
    def disturbance_model(self) -> InputDisturbance | None:
        """The offset-free disturbance model, if any."""
        return self._disturbance

    @property
    def beta(self) -> FloatArray:
        """Current parameter estimate β[n] (a copy)."""
        return self._beta.copy()

    @property
    def P2(self) -> FloatArray:
        """Current cross-covariance P2[n] of the model states (a copy)."""
        return self._Z[: self._n, 1:].copy()

    @property
    def P3(self) -> FloatArray:
        """Current parameter covariance P3[n] (a copy)."""
        return self._P3.copy()

    @property
    def state_covariance(self) -> FloatArray:
        """Error covariance P_e of the state observer used by the gate ((n + n_d)², a copy)."""
        return self._Pe.copy()

    @property
    def oracle(self) -> AffineOracle:
        """The oracle whose parameters are estimated."""
        return self._oracle

    @property
    def screen(self) -> MeasurementScreen:
        """The measurement screening settings."""
        return self._screen

    @property
    def channel_names(self) -> tuple[str, ...]:
        """Names of the measured channels."""
        return self._names

    @property
    def learning(self) -> bool:
        """Whether β is adapted (True) or frozen (False)."""
        return self._learning

    @learning.setter
    def learning(self, on: bool) -> None:
        self._learning = bool(on)
        self._icfg[2] = int(self._learning)
        self._refresh_model()

    @property
    def n_rejected(self) -> int:
        """Number of updates with at least one rejected channel since the last reset."""
        return self._n_rejected

    @property
    def channel_counts(self) -> dict[str, int]:
        """Rejected channel-samples since the last reset, by reason (``missing``, …)."""
        return {name: int(c) for name, c in zip(CHANNEL_STATUS[1:], self._counts[1:],
                                                strict=True)}

    @property
    def n_reinitialisations(self) -> int:
        """Number of re-initialisations from the measurements since the last reset."""
        return self._n_reinit

    @property
    def n_returns(self) -> int:
        """Covariance-weighted corrections (channels back after a gap) since the last reset."""
        return self._n_returns

    @property
    def n_p3_repairs(self) -> int:
        """Number of steps where the PSD guard on P3 had to act since the last reset."""
        return self._n_repairs

    @property
    def last_rejected(self) -> bool:
        """Whether the last update rejected at least one channel."""
        return self._last_rejected

    @property
    def last_status(self) -> tuple[str, ...]:
        """Outcome of each channel in the last update (:data:`CHANNEL_STATUS` names)."""
        return tuple(CHANNEL_STATUS[int(c)] for c in self._status)

    @property
    def last_n_rejected(self) -> int:
        """Channels rejected in the last update."""
        return int(np.count_nonzero(self._status))

    @property
    def last_reinitialised(self) -> bool:
        """Whether the last update re-initialised the state from the measurements."""
        return self._last_reinit

    @property
    def last_message(self) -> str:
        """What the last update rejected or did and why (empty when every channel was used)."""
        return self._last_message

    @property
    def last_clipped(self) -> bool:
        """Whether bound() of eq. (25) was active in the last update."""
        return self._last_clipped

    def matrices(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(A + F, B + H, k + z) at the current β: the learned model of eq. (3) (model states)."""
        n, m = self._n, self._m
        ABk = self._ABk
        return (ABk[:n, :n].copy(), ABk[:n, self._na : self._na + m].copy(),
                ABk[:n, -1].copy())

    # -------------------------------------------------------------------- updates
    def reset(self, x_hat0: ArrayLike, beta0: ArrayLike | None = None) -> None:
        """Restart from x̂[0] and β[0] (default 0) with P2[0], P3[0] of the tuning.

        The disturbance estimate restarts at 0 (clipped into its bounds) and the gate's
        error covariance at the observer's steady state times ``reinit_inflation``.
        """
        n, m, p, na = self._n, self._m, self._p, self._na
        x0 = as_vector(x_hat0, "x_hat0", n)
        beta = self._oracle.zero() if beta0 is None else beta0
        # In place: the state arrays keep their identity (compiled_update_arguments).
        self._beta[...] = self._oracle.clip(as_vector(beta, "beta0", p))
        Z = self._Z
        Z[na:] = 0.0
        Z[:na] = 0.0
        Z[:n, 0] = x0
        Z[n:na, 0] = np.clip(0.0, self._x_bounds[0, n:], self._x_bounds[1, n:])
        Z[:n, 1:] = self._tuning.P2_0
        Z[na + m, 0] = 1.0
        self._P3[...] = self._tuning.P3_0
        self._Pe[...] = self._screen.reinit_inflation * self._Pe_ss
        self._y_prev[:] = np.nan
        self._ch[:] = 0
        self._counters[:] = 0
        self._counters[_kernels.EKF_PE_MODE] = 1  # inflated: propagate until steady
        self._n_rejected = 0
        self._counts = np.zeros(len(CHANNEL_STATUS), dtype=np.int64)
        self._n_reinit = 0
        self._n_returns = 0
        self._n_repairs = 0
        self._last_rejected = False
        self._last_reinit = False
        self._last_clipped = False
        self._last_message = ""
        self._refresh_model()

    def _refresh_model(self) -> None:
        np.add(self._ABk0, self._oracle_aug.block(self._beta), out=self._ABk)

    def update(self, y: ArrayLike, u: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """One step of eq. (19)–(25) with measurement y[n] and applied input u[n].

        Parameters
        ----------
        y : array_like, shape (p_y,)
            Measurement y[n]; non-finite, implausible, stale or gated channels are left
            out (:class:`MeasurementScreen`).
        u : array_like, shape (m,)
            Input u[n] applied between n and n+1 (finite). With an input disturbance
            model the estimator adds its d̂ itself.

        Returns
        -------
        x_hat : ndarray, shape (n,)
            x̂[n+1] (a copy).
        beta : ndarray, shape (p,)
            β[n+1] (a copy).
        """
        # Fast path for the 40 Hz loop; the validation helpers only word the errors.
        # Fresh contiguous copies: one compiled specialisation of the kernel.
        yv = np.array(y, dtype=np.float64)
        if yv.shape != (self._ny,):
            as_vector(y, "y", self._ny, finite=False)
        uv = np.array(u, dtype=np.float64)
        if uv.shape != (self._m,):
            as_vector(u, "u", self._m)
        flags = self._kernel_call(self._Z, self._ABk, self._P3, self._beta, yv, uv, self._Pe,
                                  self._y_prev, self._ch, self._hist_y, self._hist_u,
                                  self._counters, self._zeta)
        self.finish_compiled_update(flags, u)
        n = self._n
        return self._Z[:n, 0].copy(), self._beta.copy()

    def finish_compiled_update(self, flags: int, u: ArrayLike) -> None:
        """What :meth:`update` does after its compiled kernel returned ``flags`` (the
        ``EKF_*`` codes of :mod:`lbmpc.mpc._kernels`) for the input ``u``: the
        diagnostics, a re-initialisation, the repair of P3. For a caller that ran the
        kernel itself (:meth:`compiled_update_arguments`). Raises as :meth:`update` for
        a non-finite ``u`` or workspaces replaced after construction.

        Examples
        --------
        >>> import numpy as np
        >>> from lbmpc.quadrotor.controllers import make_quadrotor_controller
        >>> est = make_quadrotor_controller("lbmpc").estimator
        >>> est.finish_compiled_update(0, np.zeros(3))
        >>> est.last_rejected, est.last_message
        (False, '')
        """
        if flags == 0:  # the usual step: every channel used, nothing to report
            self._last_rejected = self._last_reinit = self._last_clipped = False
            self._last_message = ""
            return
        if flags & _kernels.EKF_BAD_INPUT:
            as_vector(u, "u", self._m)  # raises with the usual wording
        if flags & _kernels.EKF_BAD_WORKSPACE:
            raise RuntimeError("the dual EKF's workspaces are too short for its dimensions "
                               "(replaced after construction?): nothing was updated")
        rejected = bool(flags & _kernels.EKF_REJECTED)
        self._last_rejected = rejected
        self._last_reinit = False
        self._last_clipped = bool(flags & _kernels.EKF_CLIPPED)
        if rejected:
            self._n_rejected += 1
            np.add.at(self._counts, self._status, 1)
            self._last_message = self._describe()
        else:
            self._last_message = ""
        if flags & _kernels.EKF_RETURNED:
            self._n_returns += 1
            note = self._describe_return()
            self._last_message = f"{self._last_message}; {note}" if self._last_message else note
        if flags & _kernels.EKF_REINIT:
            note = self._reinitialise()
            self._last_message = f"{self._last_message}; {note}" if self._last_message else note
        if flags & _kernels.EKF_REPAIR:
            # Not positive definite after (23): clip the eigenvalues (class notes), on
            # the support only (frozen parameters keep their zero rows).
            live = np.flatnonzero(np.any(self._P3 != 0.0, axis=1))
            blk = self._P3[np.ix_(live, live)]
            lam, V = np.linalg.eigh(blk)
            P3 = (V * np.maximum(lam, self._eig_floor)) @ V.T
            self._P3[np.ix_(live, live)] = 0.5 * (P3 + P3.T)
            self._n_repairs += 1

    def _describe(self) -> str:
        """The rejected channels of this update and why (for the step info)."""
        parts = []
        for r, code in enumerate(self._status):
            if code == _kernels.CH_ACCEPTED:
                continue
            name = self._names[r]
            if code == _kernels.CH_GATED:
                zeta = float(self._zeta[r])
                parts.append(f"{name} gated (innovation {zeta:+.3g}, run {int(self._run[r])})")
            else:
                parts.append(f"{name} {CHANNEL_STATUS[int(code)]}")
        return "measurement rejected: " + ", ".join(parts)

    def _describe_return(self) -> str:
        """The channels beyond the steady-state gate on a covariance-weighted step."""
        C, Pe_ss = self._C, self._Pe_ss
        sigma = np.sqrt(np.einsum("ra,ab,rb->r", C, Pe_ss, C) + self._R_meas)
        far = [r for r in range(self._ny) if self._status[r] == _kernels.CH_ACCEPTED
               and abs(self._zeta[r]) > self._screen.gate_sigma * sigma[r]]
        what = ", ".join(f"{self._names[r]} back after a gap (innovation "
                         f"{float(self._zeta[r]):+.3g})" for r in far)
        return f"{what}: covariance-weighted correction"

    def _reinitialise(self) -> str:
        """Re-initialise x̂ from the stored measurements by least squares (see
        :class:`MeasurementScreen`); the note for the step info."""
        run = {self._names[r]: int(self._run[r]) for r in np.flatnonzero(
            self._run >= self._screen.reinit_after)}
        why = ", ".join(f"{k} gated {v} times in a row" for k, v in run.items())
        fit = self._fit_window()
        if fit is None:
            return f"re-initialisation postponed ({why}): the recent measurements are inconsistent"
        x_next, cov_next = fit
        n, na = self._n, self._na
        self._Z[:n, 0] = x_next
        self._Z[:n, 1:] = self._tuning.P2_0
        Pe = self._Pe
        Pe[:n, :] = 0.0
        Pe[:, :n] = 0.0
        Pe[:n, :n] = self._screen.reinit_inflation * cov_next + self._W[:n, :n]
        if na > n:  # the disturbance keeps its estimate; its uncertainty is inflated
            Pe[n:, n:] *= self._screen.reinit_inflation
        self._run[:] = 0
        self._counters[_kernels.EKF_PE_MODE] = 1
        self._n_reinit += 1
        self._last_reinit = True
        k = int(self._counters[_kernels.EKF_HIST_LEN])
        return f"state re-initialised from the last {k} measurements ({why})"

    def _fit_window(self) -> tuple[FloatArray, FloatArray] | None:
        """Least-squares x[n] from the stored window, then x̂[n+1] and its covariance.

        Unknown: the model states at the oldest stored sample (the disturbance states are
        held at their estimate). Each stored channel that is finite, plausible and not
        identical to its predecessor gives a row, weighted by the sensor noise. A weak
        prior on the current estimate keeps unobservable directions where they are. The
        fit must explain every row within ``gate_sigma`` noise standard deviations; one
        worst row may be dropped (an outlier inside the window). None if it does not.
        """
        k = int(self._counters[_kernels.EKF_HIST_LEN])
        if k < 2:
            return None
        w = self._hist_y.shape[0]
        pos = int(self._counters[_kernels.EKF_HIST_POS])
        order = [(pos - k + i) % w for i in range(k)]
        ys, us = self._hist_y[order], self._hist_u[order]
        n, na, ny = self._n, self._na, self._ny
        ABk = self._ABk
        AF, BH, kz = ABk[:, :na], ABk[:, na : na + self._m], ABk[:, -1]
        C = self._C
        sc = self._screen
        lo = np.full(ny, -np.inf) if sc.lower is None else np.asarray(sc.lower)
        hi = np.full(ny, np.inf) if sc.upper is None else np.asarray(sc.upper)
        # x_aug,i = Φ^i (S x0 + T d) + c_i with c_{i+1} = AF c_i + BH u_i + kz.
        S = np.zeros((na, n))
        S[:n] = np.eye(n)
        d = self._Z[n:na, 0]
        Phi_i = np.eye(na)
        c = np.zeros(na)
        rows, rhs, wts = [], [], []
        for i in range(k):
            base = Phi_i[:, n:] @ d + c if na > n else c
            M = C @ Phi_i @ S
            yi = ys[i]
            for r in range(ny):
                v = yi[r]
                prev_same = i > 0 and v == ys[i - 1, r]
                if np.isfinite(v) and lo[r] <= v <= hi[r] and not prev_same:
                    rows.append(M[r])
                    rhs.append(v - C[r] @ base)
                    wts.append(1.0 / max(float(self._noise_std[r]), 1e-12))
            if i < k - 1:
                c = AF @ c + BH @ us[i] + kz
                Phi_i = AF @ Phi_i
        if len(rows) < 2:
            return None
        J = np.asarray(rows) * np.asarray(wts)[:, None]
        b = np.asarray(rhs) * np.asarray(wts)
        # Weak prior (1e-6 of the data's weight) on the current estimate, back at x0 only
        # approximately: it matters only in directions the window does not observe.
        lam = 1e-3 * float(np.sqrt(np.mean(np.sum(J * J, axis=1))))
        prior = self._Z[:n, 0]
        keep = np.ones(J.shape[0], dtype=bool)
        for _attempt in range(2):
            Ja = np.vstack([J[keep], lam * np.eye(n)])
            ba = np.concatenate([b[keep], lam * prior])
            sol, *_ = np.linalg.lstsq(Ja, ba, rcond=None)
            res = np.abs(J @ sol - b)
            res[~keep] = 0.0
            worst = int(np.argmax(res))
            if res[worst] <= sc.gate_sigma:
                break
            keep[worst] = False
        else:
            return None
        cov0 = np.linalg.inv(Ja.T @ Ja)
        # State at the newest sample, then one prediction with its input (x̂[n+1]).
        x_last_aug = Phi_i @ (S @ sol) + (Phi_i[:, n:] @ d if na > n else 0.0) + c
        x_next_aug = AF @ x_last_aug + BH @ us[-1] + kz
        G = (AF @ Phi_i @ S)[:n]
        return x_next_aug[:n], G @ cov0 @ G.T

# ------------------------------------------------------------- stability (V-B)
@dataclass(frozen=True, eq=False)
class ObserverStability:
    """Stability of the observer error dynamics A + F(β) − K̂C over the β box (V-B).

    Attributes
    ----------
    nominal_radius : float
        ρ(A − K̂C) (β = 0).
    max_vertex_radius : float
        Largest spectral radius over the 2^p vertices of the box.
    worst_vertex : ndarray
        The β vertex attaining it.
    max_sampled_radius : float
        Largest spectral radius over uniformly sampled interior points (the radius is
        not convex in β, so vertices alone are not a proof).
    max_F_norm : float
        max ‖F(β)‖₂ over the box (exact: the norm is convex, attained at a vertex).
    block_states : tuple of tuple of int
        The decoupled blocks of A − K̂C and the F pattern (state indices).
    block_max_radii : tuple of float
        Largest vertex spectral radius of each block.
    condition_numbers : tuple of float
        κ(V) of the eigenvector matrix of each block of A − K̂C (eigenvectors of
        repeated eigenvalues orthonormalised).
    bauer_fike_bound : float
        max over blocks of ρ(block) + κ(V_block)·max‖F_block‖₂: every eigenvalue of
        A + F(β) − K̂C lies within κ(V)‖F‖₂ of one of A − K̂C (Bauer–Fike), for all β
        in the box.
    stable : bool
        max_vertex_radius < 1 and max_sampled_radius < 1.
    certified : bool
        bauer_fike_bound < 1 (a proof for the whole box).
    """

    nominal_radius: float
    max_vertex_radius: float
    worst_vertex: FloatArray
    max_sampled_radius: float
    max_F_norm: float
    block_states: tuple[tuple[int, ...], ...]
    block_max_radii: tuple[float, ...]
    condition_numbers: tuple[float, ...]
    bauer_fike_bound: float
    stable: bool
    certified: bool


def _F_basis(oracle: AffineOracle) -> FloatArray:
    """F(e_i) for every parameter, shape (p, n, n)."""
    eye = np.eye(oracle.n_params)
    return np.stack([oracle.matrices(eye[i])[0] for i in range(oracle.n_params)])


def _orthonormal_clusters(lam: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Orthonormalise eigenvectors within each cluster of (numerically) equal eigenvalues.

    Any basis of a repeated eigenvalue's eigenspace diagonalises the matrix, so the
    Bauer–Fike bound may use the best-conditioned one; an orthonormal basis per
    cluster is a cheap improvement on LAPACK's arbitrary choice.
    """
    W = V.copy()
    done = np.zeros(lam.size, dtype=bool)
    for i in range(lam.size):
        if done[i]:
            continue
        group = np.flatnonzero(np.abs(lam - lam[i]) <= 1e-8 * max(1.0, abs(lam[i])))
        done[group] = True
        if group.size > 1:
            W[:, group] = np.linalg.qr(V[:, group])[0]
    return W


def check_observer_stability(
    model: LinearAffineModel,
    oracle: AffineOracle,
    K_hat: ArrayLike,
    *,
    n_samples: int = 2000,
    seed: int = 0,
) -> ObserverStability:
    """Spectral radius of A + F(β) − K̂C on the β box and the Bauer–Fike bound (V-B).

    Parameters
    ----------
    model : LinearAffineModel
    oracle : AffineOracle
        p ≤ 20 parameters (the 2^p vertices are enumerated, vectorised).
    K_hat : array_like, shape (n, p_y)
    n_samples : int
        Uniform random interior points also checked.
    seed : int
        Seed of those samples.
    """
    from scipy.sparse.csgraph import connected_components  # not at import: ~0.3 s

    n = model.n_states
    K = as_matrix(K_hat, "K_hat", n, model.n_outputs)
    A0 = model.A - K @ model.C
    basis = _F_basis(oracle)
    vertices = oracle.vertices()
    F_vert = np.einsum("vp,pij->vij", vertices, basis)
    rad_vert = np.max(np.abs(np.linalg.eigvals(A0 + F_vert)), axis=1)
    rng = np.random.default_rng(seed)
    samples = rng.uniform(oracle.beta_min, oracle.beta_max, size=(n_samples, oracle.n_params))
    rad_samp = np.max(np.abs(np.linalg.eigvals(A0 + np.einsum("vp,pij->vij", samples, basis))),
                      axis=1)
    nominal = float(np.max(np.abs(np.linalg.eigvals(A0))))

    # Bauer–Fike per decoupled block: eigenvectors of a block-diagonal matrix with a
    # repeated eigenvalue across blocks are not unique, and mixing blocks inflates κ(V).
    coupling = (A0 != 0) | oracle.F_mask
    n_blocks, labels = connected_components(coupling | coupling.T, directed=False)
    bound = 0.0
    kappas, blocks, radii = [], [], []
    for b in range(n_blocks):
        idx = np.flatnonzero(labels == b)
        blocks.append(tuple(int(i) for i in idx))
        blk = A0[np.ix_(idx, idx)]
        blk_vert = A0[np.ix_(idx, idx)] + F_vert[:, idx][:, :, idx]
        radii.append(float(np.max(np.abs(np.linalg.eigvals(blk_vert)))))
        lam, V = np.linalg.eig(blk)
        kappa = float(np.linalg.cond(_orthonormal_clusters(lam, V)))
        kappas.append(kappa)
        F_blk = F_vert[:, idx][:, :, idx]
        f_norm = float(np.max(np.linalg.norm(F_blk, ord=2, axis=(1, 2)))) if idx.size else 0.0
        bound = max(bound, float(np.max(np.abs(lam))) + kappa * f_norm)
    max_F = float(np.max(np.linalg.norm(F_vert, ord=2, axis=(1, 2))))
    i_worst = int(np.argmax(rad_vert))
    return ObserverStability(
        nominal_radius=nominal,
        max_vertex_radius=float(rad_vert[i_worst]),
        worst_vertex=frozen_array(vertices[i_worst]),
        max_sampled_radius=float(np.max(rad_samp)),
        max_F_norm=max_F,
        block_states=tuple(blocks),
        block_max_radii=tuple(radii),
        condition_numbers=tuple(kappas),
        bauer_fike_bound=bound,
        stable=bool(rad_vert[i_worst] < 1.0 and np.max(rad_samp) < 1.0),
        certified=bool(bound < 1.0),
    )


# ---------------------------------------------------------- observability (V-A)
@dataclass(frozen=True, eq=False)
class ObservabilityReport:
    """Local observability of the augmented system (18) along a trajectory (V-A).

    Attributes
    ----------
    rank : int
        Rank of the observability matrix of the linearisation.
    n_augmented : int
        n + p, the dimension of (x, β).
    observable : bool
        rank == n_augmented.
    state_identifiable : ndarray of bool, shape (n,)
        Coordinate x_i is determined by the outputs (e_i ⊥ unobservable subspace).
    parameter_identifiable : ndarray of bool, shape (p,)
        The same for β_i.
    unidentifiable_parameters : tuple of str
        Names of the β_i that are not.
    singular_values : ndarray
        Of the column-normalised observability matrix.
    null_space : ndarray, shape (n + p, n + p − rank)
        Basis of the unobservable subspace (original coordinates, columns normalised).
    """

    rank: int
    n_augmented: int
    observable: bool
    state_identifiable: np.ndarray
    parameter_identifiable: np.ndarray
    unidentifiable_parameters: tuple[str, ...]
    singular_values: FloatArray
    null_space: FloatArray


def joint_observability(
    model: LinearAffineModel,
    oracle: AffineOracle,
    x: ArrayLike,
    u: ArrayLike,
    beta: ArrayLike | None = None,
    *,
    steps: int | None = None,
    rtol: float = 1e-9,
) -> ObservabilityReport:
    """Local rank test of the augmented system (18) for joint (x, β) estimation.

    The map (x[0], β) ↦ (y[0], …, y[N−1]) of (18) with y = Cx is linearised along the
    trajectory from ``x`` under the inputs ``u``: with Φ₀ = I and
    ``Φ_{k+1} = [[A + F(β), M(x_k, u_k)], [0, I]] Φ_k`` (M of eq. 24), the observability
    matrix stacks ``[C 0] Φ_k``. Full rank n + p means (x, β) is locally observable.

    Parameters
    ----------
    model : LinearAffineModel
    oracle : AffineOracle
    x : array_like, shape (n,)
        Initial state of the trajectory.
    u : array_like, shape (m,) or (N, m)
        A constant input (held for ``steps`` steps, default n + p) or an input sequence.
    beta : array_like, shape (p,), optional
        Parameter value of the linearisation (default 0).
    steps : int, optional
        Horizon for a constant input.
    rtol : float
        Singular values below ``rtol·σ_max`` count as zero.

    Notes
    -----
    Linearising at a single point (a steady hover with constant input) makes every
    Jacobian M(x_k, u_k) the same, so parameters that scale different regressors on
    the same row (β1–β3 all act on the attitude row, through θ, the second state and
    the input) are indistinguishable, and the F/H columns vanish at x = 0, u = 0.
    Those parameters are identifiable only through excitation, so evaluate along a
    trajectory with a varying input (a generic point of the trajectory manifold). A
    constant z offset has a constant regressor and is unaffected by excitation: the
    dense z of V-A (10 offsets, 5 outputs) is unobservable along any trajectory.
    """
    n, m, p = model.n_states, model.n_inputs, oracle.n_params
    if oracle.n_states != n or oracle.n_inputs != m:
        raise ValueError("oracle and model dimensions differ")
    xv = as_vector(x, "x", n)
    ua = np.asarray(u, dtype=np.float64)
    if ua.ndim == 1:
        uv = as_vector(ua, "u", m)
        N = n + p if steps is None else int(steps)
        if N < 1:
            raise ValueError(f"steps must be >= 1, got {steps}")
        useq = np.tile(uv, (N, 1))
    else:
        useq = as_matrix(ua, "u", None, m)
        N = useq.shape[0]
    b = oracle.zero() if beta is None else as_vector(beta, "beta", p)
    F, H, z = oracle.matrices(b)
    AF, BH, kz = model.A + F, model.B + H, model.k + z
    Phi = np.eye(n + p)
    blocks = []
    xk = xv
    for k in range(N):
        blocks.append(model.C @ Phi[:n])
        M = oracle.jacobian(xk, useq[k])
        # Only the x rows of Φ change: β is constant in (18).
        Phi = np.vstack([AF @ Phi[:n] + M @ Phi[n:], Phi[n:]])
        xk = AF @ xk + BH @ useq[k] + kz
    O = np.vstack(blocks)
    if not np.all(np.isfinite(O)):
        raise ValueError("trajectory diverged: use a shorter horizon or a stabilising input")
    norms = np.linalg.norm(O, axis=0)
    live = norms > 0
    Os = O[:, live] / norms[live]
    _, sv, Vt = np.linalg.svd(Os, full_matrices=True)
    tol = rtol * (float(sv[0]) if sv.size else 0.0)
    rank = int(np.count_nonzero(sv > tol))
    # Null space in the scaled coordinates of the live columns, plus the zero columns.
    null_live = Vt[rank:].T
    null = np.zeros((n + p, null_live.shape[1] + int(np.count_nonzero(~live))))
    null[np.flatnonzero(live), : null_live.shape[1]] = null_live / norms[live][:, None]
    null[np.flatnonzero(~live), null_live.shape[1]:] = np.eye(int(np.count_nonzero(~live)))
    if null.shape[1]:
        null /= np.linalg.norm(null, axis=0)
    # e_i ⊥ null space ⇔ coordinate i is determined; the component of e_i in the
    # (column-normalised) null space is what matters, so measure it there.
    scaled_null = np.zeros((n + p, null.shape[1]))
    scaled_null[np.flatnonzero(live), : null_live.shape[1]] = null_live
    scaled_null[np.flatnonzero(~live), null_live.shape[1]:] = np.eye(int(np.count_nonzero(~live)))
    ident = np.linalg.norm(scaled_null, axis=1) < 1e-6
    names = tuple(nm for nm, ok in zip(oracle.names, ident[n:], strict=True) if not ok)
    return ObservabilityReport(
        rank=rank,
        n_augmented=n + p,
        observable=rank == n + p,
        state_identifiable=ident[:n].copy(),
        parameter_identifiable=ident[n:].copy(),
        unidentifiable_parameters=names,
        singular_values=frozen_array(sv),
        null_space=frozen_array(null),
    )

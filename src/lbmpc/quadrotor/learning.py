"""How the quadrotor learns and estimates: the oracle's pattern, the dual EKF's tuning, the
observer gain, the measurement screen and the offset-free thrust disturbance.

The numbers are those of ``docs/quadrotor-numbers.md``; the generic machinery is in
:mod:`lbmpc.learning`.
"""

from __future__ import annotations

from collections.abc import Sequence
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lbmpc._validation import FloatArray
from lbmpc.learning.dual_ekf import DEFAULT_DELTA, DualEKF, EKFTuning, InputDisturbance
from lbmpc.learning.oracle import AffineOracle, OracleEntry, OracleParameter, Target
from lbmpc.model import LinearAffineModel
from lbmpc.quadrotor.vehicle import (
    AXES,
    D_BOUND,
    DISTURBANCE_PERSISTENCE,
    DISTURBANCE_POLE,
    MOCAP_NOISE_STD,
    OBSERVER_POLES_LATERAL,
    OBSERVER_POLES_VERTICAL,
    THRUST_DISTURBANCE_BOUND,
    U_UPPER,
    nominal_model,
)

__all__ = ["DISTURBANCE_MODELS", "EKF_NOISE_MODELS", "TILT_BIAS_BOUND", "OffsetFreeEKF",
           "measurement_screen", "observer_gain_quadrotor", "offset_free_detectability",
           "offset_free_disturbance", "offset_free_gains", "quadrotor_ekf_tuning", "quadrotor_oracle",
           "thrust_disturbance"]


#: Fractional bound on β1–β6 (facts: ±5% of the nominal entry).
_ATTITUDE_FRACTION = 0.05
#: β7 bounds as fractions of B[10,3] (facts, z up: −1.5% … +15%, more lift positive).
_THRUST_FRACTION = (-0.015, 0.15)
#: Bound of the velocity-like affine terms: one m/s² (or rad/s²) of acceleration for
#: one step, dt·1 = 0.025 (facts, inferred from the bound sizes).
_Z_VELOCITY_BOUND = 0.025
#: Bound of the "position-like" affine term, dt²/2 = 3.125e-4 (facts).
_Z_SMALL_BOUND = 3.125e-4


def quadrotor_oracle(A: ArrayLike | None = None, B: ArrayLike | None = None) -> AffineOracle:
    """The 12-parameter quadrotor oracle of ``docs/quadrotor-numbers.md`` ("The oracle").

    Parameters
    ----------
    A, B : array_like, optional
        Nominal model matrices (10 × 10, 10 × 3) whose entries set the bounds; default
        :func:`lbmpc.quadrotor.nominal_model` (imported lazily, no import cycle).

    Returns
    -------
    AffineOracle
        ``n_states = 10``, ``n_inputs = 3``, parameters ``beta1`` … ``beta12``.

    Notes
    -----
    Indices below are 1-based as in the paper; the code uses 0-based ones.

    * β1, β2, β3: F[4,3], F[4,4], H[4,1] (axis-1 attitude row), ±5% of |A[4,3]|,
      |A[4,4]|, |B[4,1]| = ±0.0899, ±0.0488, ±0.0496.
    * β4, β5, β6: F[8,7], F[8,8], H[8,2], the same for axis 2.
    * β7: H[10,3], the thrust-to-vertical-velocity entry (ground effect), bounds
      −1.5% … +15% of B[10,3] = −2.625e-4 … +2.625e-3 (z up: more lift is positive).
    * β8 … β12: affine terms z. The placement was not published; this module puts them on

      - β8 → z[2]  (ẋ1 row), ±0.025
      - β9 → z[4]  (axis-1 second attitude state row), ±0.025
      - β10 → z[6] (ẋ2 row), ±0.025
      - β11 → z[8] (axis-2 second attitude state row), ±0.025
      - β12 → z[10] (ẋ3 row), ±3.125e-4.

    Why (paper V-A): a constant offset is identifiable only if the augmented
    system (18) stays observable, and for constant offsets that needs
    ``rank [[A − I, E], [C, 0]] = n + n_z`` (E the offset directions). In each lateral
    axis only (x_i, θ_i) are measured, so at most two offsets per lateral axis and one
    in the vertical axis can be identified (5 in total, matching the five published
    bounds). Offsets on a position row (x_i or x3) are never identifiable: one step of
    position offset is indistinguishable from an initial velocity error (the position
    rows are integrators of the velocity). Both offsets of an axis in the attitude pair
    (θ_i, second state) is also unobservable (two offsets from one measured angle). What
    remains is one offset on the velocity row and one on the attitude subsystem per
    lateral axis, and the velocity row in the vertical axis. On the attitude subsystem
    the second-state row is chosen because it is where the input enters (B[4,1] = 0.99
    against B[3,1] = 0.01), i.e. where an attitude-loop trim error acts, and where β1–β3
    already correct the model. The published bound sizes (four of dt, one of dt²/2)
    are kept as printed: the four dt-sized ones go to the lateral rows and the small
    one to ẋ3, where β7 already covers the thrust-proportional error, so only a small
    residual vertical acceleration offset (0.0125 m/s²) is left to z.

    :func:`lbmpc.learning.dual_ekf.joint_observability` checks the full 12-parameter pattern
    (with F and H) along an exciting trajectory: it is jointly observable, while the
    paper's dense z (β8 … β17 on every row) is not.
    """
    if A is None or B is None:
        from lbmpc.quadrotor import nominal_model  # lazy: quadrotor imports this module

        model = nominal_model()
        A = model.A if A is None else A
        B = model.B if B is None else B
    Am = np.asarray(A, dtype=np.float64)
    Bm = np.asarray(B, dtype=np.float64)
    if Am.shape != (10, 10):
        raise ValueError(f"A must have shape (10, 10), got {Am.shape}")
    if Bm.shape != (10, 3):
        raise ValueError(f"B must have shape (10, 3), got {Bm.shape}")

    def sym(name: str, target: Target, row: int, col: int, nominal: float) -> OracleParameter:
        bound = _ATTITUDE_FRACTION * abs(nominal)
        return OracleParameter(name, (OracleEntry(target, row, col),), -bound, bound)

    b10 = abs(float(Bm[9, 2]))
    params = [
        sym("beta1", "F", 3, 2, Am[3, 2]),
        sym("beta2", "F", 3, 3, Am[3, 3]),
        sym("beta3", "H", 3, 0, Bm[3, 0]),
        sym("beta4", "F", 7, 6, Am[7, 6]),
        sym("beta5", "F", 7, 7, Am[7, 7]),
        sym("beta6", "H", 7, 1, Bm[7, 1]),
        OracleParameter("beta7", (OracleEntry("H", 9, 2),), _THRUST_FRACTION[0] * b10,
                        _THRUST_FRACTION[1] * b10),
    ]
    z_rows: Sequence[tuple[int, float]] = (
        (1, _Z_VELOCITY_BOUND),
        (3, _Z_VELOCITY_BOUND),
        (5, _Z_VELOCITY_BOUND),
        (7, _Z_VELOCITY_BOUND),
        (9, _Z_SMALL_BOUND),
    )
    for i, (row, bound) in enumerate(z_rows, start=8):
        params.append(OracleParameter(f"beta{i}", (OracleEntry("z", row),), -bound, bound))
    return AffineOracle(10, 3, tuple(params))


#: Measurement-noise models of :func:`quadrotor_ekf_tuning`: the paper's Ξ, or Ξ matched to
#: the simulated motion capture (:data:`MOCAP_NOISE_STD`, 2 mm and 3 mrad).
EKF_NOISE_MODELS: tuple[str, ...] = ("paper", "matched")


def quadrotor_ekf_tuning(oracle: AffineOracle | None = None,
                         delta: float = DEFAULT_DELTA, noise: str = "paper") -> EKFTuning:
    """The quadrotor tuning of ``docs/quadrotor-numbers.md`` ("Dual EKF tuning").

    Ξ = diag(0.01, 0.01, 0.01, 0.01, 0.0075); P2[0] = 0;
    P3[0] = diag(0.001·(2, 4, 2, 2, 4, 2, 10, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3) ⊙ β_max)
    with β_max the upper bounds (β7 at its larger magnitude 2.625e-3);
    Υ = 0.1·P3[0] (the released scripts, an inference); δ = :data:`DEFAULT_DELTA`.

    Parameters
    ----------
    oracle : AffineOracle, optional
        The 12-parameter oracle; default :func:`lbmpc.quadrotor.learning.quadrotor_oracle`.
    delta : float
        δ of eq. (23).
    noise : {"paper", "matched"}
        Ξ: the paper's (its measurement covariance, ~10 cm of noise per channel), or the
        variances of the simulated motion capture (``MOCAP_NOISE_STD²``).

    Examples
    --------
    >>> float(quadrotor_ekf_tuning().Xi[0, 0]), float(quadrotor_ekf_tuning(noise="matched").Xi[0, 0])
    (0.01, 4e-06)
    """
    if noise not in EKF_NOISE_MODELS:
        raise ValueError(f"noise must be one of {EKF_NOISE_MODELS}, got {noise!r}")
    if oracle is None:
        from lbmpc.quadrotor.learning import quadrotor_oracle

        oracle = quadrotor_oracle()
    if oracle.n_params != 12 or oracle.n_states != 10:
        raise ValueError(
            f"the quadrotor tuning needs a 10-state, 12-parameter oracle, got "
            f"{oracle.n_states} states and {oracle.n_params} parameters"
        )
    weights = 0.001 * np.array([2, 4, 2, 2, 4, 2, 10, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3])
    magnitude = np.maximum(np.abs(oracle.beta_max), np.abs(oracle.beta_min))
    P3_0 = np.diag(weights * magnitude)
    return EKFTuning(
        Xi=(np.diag([0.01, 0.01, 0.01, 0.01, 0.0075]) if noise == "paper"
            else np.diag(np.square(MOCAP_NOISE_STD))),
        P2_0=np.zeros((10, 12)),
        P3_0=P3_0,
        Upsilon=0.1 * P3_0,
        delta=delta,
    )


@lru_cache(maxsize=4)
def observer_gain_quadrotor(offset_free: bool = False,
                            disturbance_pole: float = DISTURBANCE_POLE) -> FloatArray:
    """Luenberger gain K̂ (10 × 5) by per-axis pole placement (facts, "Dual EKF tuning").

    With ``offset_free`` the vertical axis carries the thrust-disturbance state d
    (:func:`thrust_disturbance`): the gain is 11 × 5, placed for ``(x3, ẋ3, d)`` at the
    facts' poles 0.85 ± 0.4i plus ``disturbance_pole``; the lateral rows are unchanged.
    """
    from lbmpc.learning.dual_ekf import offset_free_observer_gain
    from lbmpc.learning.observer import observer_gain

    model = nominal_model()
    na = 11 if offset_free else 10
    L = np.zeros((na, 5))
    # Output columns of each axis: lateral 1 -> (x1, θ1), lateral 2 -> (x2, θ2), vertical -> x3.
    out_cols = ((0, 1), (2, 3), (4,))
    poles = (OBSERVER_POLES_LATERAL, OBSERVER_POLES_LATERAL, OBSERVER_POLES_VERTICAL)
    for states, cols, p in zip(AXES, out_cols, poles, strict=True):
        s = np.asarray(states)
        c = np.asarray(cols)
        A_a, C_a = model.A[np.ix_(s, s)], model.C[np.ix_(c, s)]
        if offset_free and states == AXES[2]:
            from lbmpc.learning.dual_ekf import InputDisturbance

            sub = LinearAffineModel(A_a, model.B[s, 2:3], C_a, model.k[s], model.dt)
            K_v = offset_free_observer_gain(
                sub, InputDisturbance((0,), [-1.0], [1.0], persistence=DISTURBANCE_PERSISTENCE),
                (*p, disturbance_pole))
            L[np.ix_(np.r_[s, 10], c)] = K_v
        else:
            L[np.ix_(s, c)] = observer_gain(A_a, C_a, p)
    L.setflags(write=False)
    return L


def thrust_disturbance() -> Any:
    """The offset-free disturbance model of the quadrotor: an additive thrust error d.

    ``u_eff = u + (0, 0, d)``, d ∈ ±:data:`THRUST_DISTURBANCE_BOUND`: a thrust loss, a
    mass change, battery sag, the vertical part of a steady wind. Its random walk is
    0.02 N per step for the gate's covariance. Its persistence
    :data:`DISTURBANCE_PERSISTENCE` lets the learned thrust parameter β7 explain what it
    can (see :class:`~lbmpc.learning.dual_ekf.InputDisturbance`).
    """
    from lbmpc.learning.dual_ekf import InputDisturbance

    return InputDisturbance((2,), [-THRUST_DISTURBANCE_BOUND], [THRUST_DISTURBANCE_BOUND],
                            process_std=0.02, persistence=DISTURBANCE_PERSISTENCE)


def measurement_screen() -> Any:
    """The quadrotor's :class:`~lbmpc.learning.dual_ekf.MeasurementScreen`.

    Sensor noise :data:`MOCAP_NOISE_STD`; model error a third of D's half-widths per
    step (D is a bound, the typical error is smaller); a 5σ gate (≈ 3 cm on positions
    in hover, wider while measurements are missing); implausible beyond 5 m laterally,
    below −0.5 m or above 5 m in height, or beyond ±90° of tilt; a channel whose value
    repeats exactly is stale (motion capture repeating its last frame; its noise makes
    a true repeat impossible); re-initialisation after 8 gated samples in a row
    (0.2 s) from the last 8 measurements.
    """
    from lbmpc.learning.dual_ekf import MeasurementScreen

    half_pi = np.pi / 2
    return MeasurementScreen(
        noise_std=MOCAP_NOISE_STD, process_std=D_BOUND / 3.0, gate_sigma=5.0,
        lower=[-5.0, -half_pi, -5.0, -half_pi, -0.5], upper=[5.0, half_pi, 5.0, half_pi, 5.0],
        stale_after=1, reinit_after=8, reinit_window=8)


# ------------------------------------------------------------------ offset-free MPC
#: Disturbance models of the ``"offset_free"`` controller kind
#: (:func:`offset_free_disturbance`, :func:`offset_free_gains`).
DISTURBANCE_MODELS: tuple[str, ...] = ("full", "inputs", "thrust", "frozen")
#: Bound of the tilt-measurement biases b1, b2 of the ``"full"`` model [rad]: 0.3 rad
#: (17°) of tilt holds a steady horizontal force of 0.3 g, 3.8 N on the 1.3 kg vehicle
#: (a wind of about 8 m/s with the simulator's drag).
TILT_BIAS_BOUND: float = 0.3
#: Random walk of the pitch and roll disturbances per step [rad] (the gate's covariance).
_ATTITUDE_DISTURBANCE_STD = 2e-3
#: Output channels of the tilt biases: θ1, θ2 in y = (x1, θ1, x2, θ2, x3).
_BIAS_CHANNELS: tuple[int, ...] = (1, 3)


def _check_disturbance_model(disturbance_model: str) -> str:
    if disturbance_model not in DISTURBANCE_MODELS:
        raise ValueError(f"disturbance_model must be one of "
                         f"{', '.join(repr(m) for m in DISTURBANCE_MODELS)}, got {disturbance_model!r}")
    return disturbance_model


def offset_free_disturbance(disturbance_model: str = "full") -> InputDisturbance:
    """The input disturbances of the ``"offset_free"`` controller kind (Pannocchia–Rawlings).

    ``u_eff = u + d``; the controller plans on ``u_eff`` (the applied command is that minus
    d̂). The textbook integrating disturbance (persistence 1): no learning competes with it.

    Parameters
    ----------
    disturbance_model : {"full", "inputs", "thrust", "frozen"}
        ``"full"`` and ``"inputs"``: d on all three inputs, pitch and roll within the
        command range ±35°, thrust within ±:data:`THRUST_DISTURBANCE_BOUND` (the
        ``"full"`` model adds two tilt-measurement biases, which live in
        :class:`OffsetFreeEKF`, not here); ``"thrust"``: the thrust only, as
        :func:`thrust_disturbance` but integrating; ``"frozen"``: all three with a
        persistence of 0.5 and zero random walk, for an observer whose disturbance gain is
        zero (d̂ stays 0: linear MPC on the offset-free machinery).

    Returns
    -------
    InputDisturbance

    Examples
    --------
    >>> offset_free_disturbance().inputs
    (0, 1, 2)
    >>> offset_free_disturbance("thrust").inputs
    (2,)
    """
    model = _check_disturbance_model(disturbance_model)
    ang = float(U_UPPER[0])
    if model == "thrust":
        return InputDisturbance((2,), [-THRUST_DISTURBANCE_BOUND], [THRUST_DISTURBANCE_BOUND],
                                process_std=0.02, persistence=1.0)
    lower = [-ang, -ang, -THRUST_DISTURBANCE_BOUND]
    upper = [ang, ang, THRUST_DISTURBANCE_BOUND]
    if model == "frozen":
        return InputDisturbance((0, 1, 2), lower, upper, process_std=0.0, persistence=0.5)
    return InputDisturbance((0, 1, 2), lower, upper,
                            process_std=[_ATTITUDE_DISTURBANCE_STD, _ATTITUDE_DISTURBANCE_STD, 0.02],
                            persistence=1.0)


def _lateral_augmented(axis: int, with_bias: bool) -> tuple[FloatArray, FloatArray]:
    """``(A, C)`` of lateral axis ``axis`` (0, 1) on ``(x, ẋ, θ, w, d[, b])``."""
    model = nominal_model()
    s = np.asarray(AXES[axis])
    c = np.asarray((2 * axis, 2 * axis + 1))
    nb = 1 if with_bias else 0
    A = np.zeros((5 + nb, 5 + nb))
    A[:4, :4] = model.A[np.ix_(s, s)]
    A[:4, 4] = model.B[s, axis]
    A[4:, 4:] = np.eye(1 + nb)
    C = np.zeros((2, 5 + nb))
    C[:, :4] = model.C[np.ix_(c, s)]
    if with_bias:
        C[1, 5] = 1.0  # y_θ = θ + b
    return A, C


@lru_cache(maxsize=8)
def offset_free_gains(disturbance_model: str = "full",
                      disturbance_pole: float = DISTURBANCE_POLE) -> tuple[FloatArray, FloatArray]:
    """Observer gains of the ``"offset_free"`` kind: ``(K̂, L_b)`` by per-axis pole placement.

    The estimator's model is ``x⁺ = A x + B (u + d) + k``, ``d⁺ = d``, ``b⁺ = b``,
    ``y = C x + C_b b`` with d on the inputs of :func:`offset_free_disturbance` and, for
    ``"full"``, b the biases of the two tilt channels. Each axis is placed on its own: the
    lateral axes on ``(x_i, ẋ_i, θ_i, w_i, d_i, b_i)`` at the facts' poles
    (0.25, 0.25, 0.4, 0.4) plus ``disturbance_pole`` twice, the vertical axis on
    ``(x3, ẋ3, d3)`` at 0.85 ± 0.4i plus ``disturbance_pole``. ``"frozen"`` gives the
    plain Luenberger gain of linear MPC (:func:`observer_gain_quadrotor`) with zero rows
    for d and b.

    Parameters
    ----------
    disturbance_model : {"full", "inputs", "thrust", "frozen"}
    disturbance_pole : float
        Observer pole of each disturbance state (default :data:`DISTURBANCE_POLE`, about
        10 periods).

    Returns
    -------
    K_hat : ndarray, shape (10 + n_d, 5)
        The gain of the state and input-disturbance estimate (for the :class:`DualEKF`).
    L_b : ndarray, shape (2, 5) or (0, 5)
        The gain of the tilt biases (``"full"``; zeros for ``"frozen"``; none otherwise).

    Examples
    --------
    >>> K_hat, L_b = offset_free_gains()
    >>> K_hat.shape, L_b.shape
    ((13, 5), (2, 5))
    """
    from lbmpc.learning.observer import observer_gain

    model_name = _check_disturbance_model(disturbance_model)
    linear = observer_gain_quadrotor(False)
    nd = offset_free_disturbance(model_name).n_disturbances
    K = np.zeros((10 + nd, 5))
    L_b = np.zeros((2 if model_name in ("full", "frozen") else 0, 5))
    if model_name == "frozen":
        K[:10] = linear
    else:
        pd = float(disturbance_pole)
        if model_name == "thrust":
            K[:8] = linear[:8]
        else:
            with_bias = model_name == "full"
            for axis in (0, 1):
                A, C = _lateral_augmented(axis, with_bias)
                poles = (*OBSERVER_POLES_LATERAL, *((pd,) * (A.shape[0] - 4)))
                G = observer_gain(A, C, poles)
                s, c = np.asarray(AXES[axis]), np.asarray((2 * axis, 2 * axis + 1))
                K[np.ix_(s, c)] = G[:4]
                K[10 + axis, c] = G[4]
                if with_bias:
                    L_b[axis, c] = G[5]
        from lbmpc.learning.dual_ekf import offset_free_observer_gain

        nom = nominal_model()
        s = np.asarray(AXES[2])
        sub = LinearAffineModel(nom.A[np.ix_(s, s)], nom.B[s, 2:3], nom.C[np.ix_(np.array([4]), s)],
                                nom.k[s], nom.dt)
        G = offset_free_observer_gain(sub, InputDisturbance((0,), [-1.0], [1.0]),
                                      (*OBSERVER_POLES_VERTICAL, pd))
        K[s, 4] = G[:2, 0]
        K[9 + nd, 4] = G[2, 0]
    K.setflags(write=False)
    L_b.setflags(write=False)
    return K, L_b


def offset_free_detectability(disturbance_model: str = "full") -> tuple[int, int]:
    """``(rank, n + n_d)`` of ``[[A − I, B_d], [C, C_d]]`` for the quadrotor's disturbance model.

    The offset-free condition of Pannocchia–Rawlings (2003) and Maeder–Borrelli–Morari
    (2009): the augmented system is detectable iff the matrix has full column rank
    ``n + n_d`` (n_d ≤ p = 5 measured outputs). ``"full"`` has n_d = p = 5 (d on the three
    inputs, b on the two tilt channels), which makes the tracked outputs offset-free for
    any constant disturbance; ``"inputs"`` has n_d = 3 (= the tracked outputs x1, x2, x3).

    Examples
    --------
    >>> offset_free_detectability("full")
    (15, 15)
    """
    model_name = _check_disturbance_model(disturbance_model)
    nom = nominal_model()
    inputs = offset_free_disturbance(model_name).inputs
    Bd = nom.B[:, list(inputs)]
    Cd = np.zeros((5, len(inputs)))
    if model_name == "full":
        Bd = np.hstack([Bd, np.zeros((10, 2))])
        Cb = np.zeros((5, 2))
        Cb[_BIAS_CHANNELS[0], 0] = Cb[_BIAS_CHANNELS[1], 1] = 1.0
        Cd = np.hstack([Cd, Cb])
    M = np.block([[nom.A - np.eye(10), Bd], [nom.C, Cd]])
    return int(np.linalg.matrix_rank(M)), int(M.shape[1])


class OffsetFreeEKF(DualEKF):
    """The dual EKF with input disturbances and biases on some measured channels.

    A :class:`~lbmpc.learning.dual_ekf.DualEKF` (state and input disturbances d, the
    screen, the gate) whose measurement model adds biases b: ``y = C x + C_b b``,
    ``b⁺ = b``, the output-disturbance half of Pannocchia–Rawlings' model. Each update
    hands the filter ``y − C_b b̂`` (a channel that repeats its raw value exactly is
    handed its previous corrected value, so that the screen still sees it stale) and
    then moves ``b̂ += L_b (y − C x̂ − C_b b̂)`` over the channels the filter accepted:
    together one Luenberger observer on ``(x, d, b)`` in the predictor form of the
    filter's eq. (19), with gain ``[K̂; L_b]``. The controller plans with d only (its
    ``input_disturbance``); b is not an input and the tilt is not tracked.

    Parameters
    ----------
    *args, **kwargs
        Those of :class:`~lbmpc.learning.dual_ekf.DualEKF` (with its ``disturbance``).
    bias_gain : array_like, shape (n_b, p_y)
        L_b.
    bias_channels : sequence of int
        Output channel of each bias.
    bias_bound : float
        The estimates are clipped into ``±bias_bound``.

    Examples
    --------
    >>> from lbmpc.quadrotor.controllers import make_quadrotor_controller
    >>> ctrl = make_quadrotor_controller("offset_free")
    >>> type(ctrl.estimator).__name__, ctrl.estimator.output_bias.shape
    ('OffsetFreeEKF', (2,))
    """

    def __init__(self, *args: Any, bias_gain: ArrayLike, bias_channels: Sequence[int],
                 bias_bound: float, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        ch = np.array([int(c) for c in bias_channels], dtype=np.intp)
        ny = len(self.channel_names)
        if ch.size and (ch.min() < 0 or ch.max() >= ny or len(set(ch.tolist())) != ch.size):
            raise ValueError(f"bias_channels must be distinct indices in [0, {ny}), "
                             f"got {bias_channels!r}")
        L = np.array(bias_gain, dtype=np.float64).reshape(ch.size, ny)
        if not np.all(np.isfinite(L)):
            raise ValueError("bias_gain must be finite")
        if not bias_bound > 0.0:
            raise ValueError(f"bias_bound must be > 0, got {bias_bound!r}")
        self._bias_ch = ch
        self._bias_L = L
        self._bias_bound = float(bias_bound)
        self._bias = np.zeros(ch.size)
        self._raw_prev = np.full(ch.size, np.nan)
        self._sent_prev = np.full(ch.size, np.nan)
        self._C_full = np.array(self._model.C, dtype=np.float64)

    @property
    def output_bias(self) -> FloatArray:
        """The bias estimates b̂ of the channels ``bias_channels`` (a copy)."""
        return self._bias.copy()

    def reset(self, x_hat0: ArrayLike, beta0: ArrayLike | None = None) -> None:
        """:meth:`DualEKF.reset <lbmpc.learning.dual_ekf.DualEKF.reset>`; b̂ restarts at 0."""
        super().reset(x_hat0, beta0)
        if hasattr(self, "_bias"):  # DualEKF.__init__ resets before the biases exist
            self._bias[:] = 0.0
            self._raw_prev[:] = np.nan
            self._sent_prev[:] = np.nan

    def update(self, y: ArrayLike, u: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """One step of the filter on ``y − C_b b̂``, then of the biases (class notes)."""
        yv = np.array(y, dtype=np.float64)
        ch = self._bias_ch
        if yv.shape != (len(self.channel_names),) or ch.size == 0:
            return super().update(y, u)
        raw = yv[ch]
        shifted = raw - self._bias
        repeat = raw == self._raw_prev
        shifted[repeat] = self._sent_prev[repeat]
        self._raw_prev[:] = raw
        self._sent_prev[:] = shifted
        yv[ch] = shifted
        e = yv - self._C_full @ self.x_hat  # innovation of the augmented model
        out = super().update(yv, u)
        if self.last_n_rejected:
            used = np.array([s == "accepted" for s in self.last_status])
            e = np.where(used, e, 0.0)
        e = np.where(np.isfinite(e), e, 0.0)
        np.clip(self._bias + self._bias_L @ e, -self._bias_bound, self._bias_bound, out=self._bias)
        return out

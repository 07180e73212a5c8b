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
from lbmpc.learning.dual_ekf import DEFAULT_DELTA, EKFTuning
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
    nominal_model,
)

__all__ = ["measurement_screen", "observer_gain_quadrotor", "quadrotor_ekf_tuning",
           "quadrotor_oracle", "thrust_disturbance"]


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


def quadrotor_ekf_tuning(oracle: AffineOracle | None = None,
                         delta: float = DEFAULT_DELTA) -> EKFTuning:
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
    """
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
        Xi=np.diag([0.01, 0.01, 0.01, 0.01, 0.0075]),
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

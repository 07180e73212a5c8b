"""The quadrotor of the paper: nominal model, constraint sets, weights and gains.

All numbers come from ``shared/reference/quadrotor-facts.md`` (which collects them
from the companion ICRA 2012 paper, the Automatica paper and the authors' released
design scripts). The frame is **z up**: ``x3`` is the height above the ground in metres.

State ``x = (x1, ẋ1, θ1, θ̇1, x2, ẋ2, θ2, θ̇2, x3, ẋ3)``: per lateral axis position [m],
velocity [m/s], tilt angle [rad] (pitch for axis 1, roll for axis 2) and a second
attitude state [rad/s-like realisation state]; then height [m] and vertical velocity [m/s].
Input ``u = (pitch command [rad], roll command [rad], thrust command [N])``.
Output ``y = (x1, θ1, x2, θ2, x3)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from lbmpc._validation import FloatArray
from lbmpc.model import LinearAffineModel, SteadyState, dlqr, steady_state_parametrization

__all__ = [
    "AXES",
    "AXIS_INPUTS",
    "A_LATERAL",
    "B_LATERAL",
    "DT",
    "D_BOUND",
    "GRAVITY",
    "HORIZON",
    "HOVER_THRUST",
    "MASS",
    "MULT_PREDICTION",
    "MULT_TERMINAL",
    "OUTPUT_STATES",
    "ROTOR_DIAMETER",
    "THRUST_RATIO",
    "U_LOWER",
    "U_UPPER",
    "X_LOWER",
    "X_UPPER",
    "Q",
    "QuadrotorGains",
    "R",
    "gains",
    "make_controller",
    "nominal_model",
    "observer_gain_quadrotor",
    "steady_state",
]

#: Control period [s] (40 Hz).
DT: float = 0.025
#: MPC horizon N [steps].
HORIZON: int = 15
#: Vehicle mass [kg] (AscTec Pelican).
MASS: float = 1.3
#: Gravitational acceleration [m/s²].
GRAVITY: float = 9.81
#: Rotor diameter [m] (approximate), sets the ground-effect height scale.
ROTOR_DIAMETER: float = 0.25
#: Empirical ratio of vertical force to thrust command [N/N] (facts: K_T = 0.91 / 1.3).
THRUST_RATIO: float = 0.91
#: Hover thrust command m·g / 0.91 [N] (facts: 14.014 N).
HOVER_THRUST: float = MASS * GRAVITY / THRUST_RATIO

#: Lateral block A_l on (position, velocity, angle, second attitude state), as printed
#: in the facts (step-test fit of the attitude loop; 0.2453 = g·dt, 0.0031 ≈ g·dt²/2).
A_LATERAL: FloatArray = np.array(
    [
        [1.0, 0.025, 0.0031, 0.0],
        [0.0, 1.0, 0.2453, 0.0],
        [0.0, 0.0, 0.7969, 0.0225],
        [0.0, 0.0, -1.7976, 0.9767],
    ]
)
#: Lateral block B_l (angle command [rad] to the lateral states), as printed in the facts.
B_LATERAL: FloatArray = np.array([[0.0], [0.0], [0.01], [0.9921]])
#: Vertical block A_z on (height, vertical velocity): a double integrator.
A_VERTICAL: FloatArray = np.array([[1.0, DT], [0.0, 1.0]])
#: Vertical block B_z = K_T·[dt²/2, dt] with K_T = 0.91/1.3 [1/kg].
B_VERTICAL: FloatArray = (THRUST_RATIO / MASS) * np.array([[DT**2 / 2.0], [DT]])
#: Vertical affine term k_z = −g·[dt²/2, dt] (gravity, z up).
K_VERTICAL: FloatArray = -GRAVITY * np.array([DT**2 / 2.0, DT])

#: State indices of each independent axis: lateral 1, lateral 2, vertical.
AXES: tuple[tuple[int, ...], ...] = ((0, 1, 2, 3), (4, 5, 6, 7), (8, 9))
#: Input index driving each axis of :data:`AXES`.
AXIS_INPUTS: tuple[int, ...] = (0, 1, 2)
#: States measured by motion capture, in output order: (x1, θ1, x2, θ2, x3).
OUTPUT_STATES: tuple[int, ...] = (0, 2, 4, 6, 8)

_HALF_PI = np.pi / 2.0
_FOUR_PI = 4.0 * np.pi
#: State constraint set X, lower bounds (facts, "ball catching" set). Units per state.
X_LOWER: FloatArray = np.array(
    [-2.0, -10.0, -_HALF_PI, -_FOUR_PI, -3.0, -10.0, -_HALF_PI, -_FOUR_PI, 0.13, -5.0]
)
#: State constraint set X, upper bounds.
X_UPPER: FloatArray = np.array(
    [2.0, 10.0, _HALF_PI, _FOUR_PI, 3.0, 10.0, _HALF_PI, _FOUR_PI, 3.0, 5.0]
)
_MAX_ANGLE_CMD = np.deg2rad(35.0)
#: Input constraint set U, lower bounds: pitch, roll commands [rad] (±35°), thrust [N].
U_LOWER: FloatArray = np.array([-_MAX_ANGLE_CMD, -_MAX_ANGLE_CMD, 0.0])
#: Input constraint set U, upper bounds (thrust ≤ 18 N).
U_UPPER: FloatArray = np.array([_MAX_ANGLE_CMD, _MAX_ANGLE_CMD, 18.0])
#: Disturbance box D half-widths (one step of model error): per lateral axis
#: (0.01 m, 0.1 m/s, 0.01 rad, 0.1 rad/s), vertical (0.01 m, 0.1 m/s).
D_BOUND: FloatArray = np.array([0.01, 0.1, 0.01, 0.1, 0.01, 0.1, 0.01, 0.1, 0.01, 0.1])

#: State weight Q (facts): 20 on positions, 1 on velocities, 0.01 on attitude states.
Q: FloatArray = np.diag([20.0, 1.0, 0.01, 0.01, 20.0, 1.0, 0.01, 0.01, 20.0, 1.0])
#: Base input weight R (facts); the MPC uses MULT_PREDICTION·R, the terminal set MULT_TERMINAL·R.
R: FloatArray = np.diag([1.0, 1.0, 0.1])
#: Multiplier of R in the stage cost and in K, P (the released scripts pass 8R).
MULT_PREDICTION: float = 8.0
#: Multiplier of R for the terminal-set gain K̄ (smaller gain, larger invariant set).
MULT_TERMINAL: float = 100.0

for _arr in (A_LATERAL, B_LATERAL, A_VERTICAL, B_VERTICAL, K_VERTICAL, X_LOWER, X_UPPER,
             U_LOWER, U_UPPER, D_BOUND, Q, R):
    _arr.setflags(write=False)


@lru_cache(maxsize=1)
def nominal_model() -> LinearAffineModel:
    """The nominal model ``x+ = A x + B u + k`` of the facts, z up, dt = 0.025 s.

    ``A = blkdiag(A_l, A_l, A_z)``, ``B = blkdiag(B_l, B_l, B_z)``,
    ``k = (0, …, 0, k_z)``, ``C`` selects ``(x1, θ1, x2, θ2, x3)``.
    """
    A = np.zeros((10, 10))
    B = np.zeros((10, 3))
    A[0:4, 0:4] = A_LATERAL
    A[4:8, 4:8] = A_LATERAL
    A[8:10, 8:10] = A_VERTICAL
    B[0:4, 0:1] = B_LATERAL
    B[4:8, 1:2] = B_LATERAL
    B[8:10, 2:3] = B_VERTICAL
    k = np.zeros(10)
    k[8:10] = K_VERTICAL
    C = np.zeros((5, 10))
    C[np.arange(5), list(OUTPUT_STATES)] = 1.0
    return LinearAffineModel(A, B, C, k, DT)


@lru_cache(maxsize=1)
def steady_state() -> SteadyState:
    """Steady states of eq. (6) with θ = the position set point (x1, x2, x3) [m].

    Then ``x0 = 0`` and ``u0 = (0, 0, HOVER_THRUST)``: the hover thrust lives in ū0.
    """
    return steady_state_parametrization(nominal_model(), theta_outputs=(0, 2, 4))


@dataclass(frozen=True, eq=False)
class QuadrotorGains:
    """Feedback gains of the paper (IV-C), sign convention ``u = K x``.

    Attributes
    ----------
    K : ndarray (3, 10)
        Prediction gain, LQR on (A, B, Q, 8R).
    K_bar : ndarray (3, 10)
        Terminal-set gain, LQR on (A, B, Q, 100R).
    P : ndarray (10, 10)
        Terminal weight, the DARE solution of eq. (16) for (A, B, Q, 8R).
    """

    K: FloatArray
    K_bar: FloatArray
    P: FloatArray


def _decoupled_dlqr(multiplier: float) -> tuple[FloatArray, FloatArray]:
    """LQR on (A, B, Q, multiplier·R) axis by axis.

    A, B, Q and R are block diagonal over :data:`AXES`, so the full DARE solution is
    block diagonal too; solving per axis gives exact zeros off the blocks (a full
    10-state solve leaves ~1e-15 cross terms that would couple the invariant sets).
    """
    model = nominal_model()
    K = np.zeros((3, 10))
    P = np.zeros((10, 10))
    for states, inp in zip(AXES, AXIS_INPUTS, strict=True):
        s = np.asarray(states)
        Ka, Pa = dlqr(model.A[np.ix_(s, s)], model.B[s, inp : inp + 1], Q[np.ix_(s, s)],
                      multiplier * R[inp : inp + 1, inp : inp + 1])
        K[inp, s] = Ka[0]
        P[np.ix_(s, s)] = Pa
    return K, P


@lru_cache(maxsize=1)
def gains() -> QuadrotorGains:
    """K, K̄ and P of the facts ("Cost and gains")."""
    K, P = _decoupled_dlqr(MULT_PREDICTION)
    K_bar, _ = _decoupled_dlqr(MULT_TERMINAL)
    for arr in (K, K_bar, P):
        arr.setflags(write=False)
    return QuadrotorGains(K=K, K_bar=K_bar, P=P)


#: Luenberger poles per lateral axis (facts).
OBSERVER_POLES_LATERAL: tuple[float, ...] = (0.25, 0.25, 0.4, 0.4)
#: Luenberger poles of the vertical axis (facts), giving K̂_z = (0.3, 7.3).
OBSERVER_POLES_VERTICAL: tuple[complex, ...] = (0.85 + 0.4j, 0.85 - 0.4j)


@lru_cache(maxsize=1)
def observer_gain_quadrotor() -> FloatArray:
    """Luenberger gain K̂ (10 × 5) by per-axis pole placement (facts, "Dual EKF tuning")."""
    from lbmpc.observer import observer_gain

    model = nominal_model()
    L = np.zeros((10, 5))
    # Output columns of each axis: lateral 1 -> (x1, θ1), lateral 2 -> (x2, θ2), vertical -> x3.
    out_cols = ((0, 1), (2, 3), (4,))
    poles = (OBSERVER_POLES_LATERAL, OBSERVER_POLES_LATERAL, OBSERVER_POLES_VERTICAL)
    for states, cols, p in zip(AXES, out_cols, poles, strict=True):
        s = np.asarray(states)
        c = np.asarray(cols)
        L[np.ix_(s, c)] = observer_gain(model.A[np.ix_(s, s)], model.C[np.ix_(c, s)], p)
    L.setflags(write=False)
    return L


def make_controller(kind: str = "lbmpc", **options: Any) -> Any:
    """A ready controller for the quadrotor of the facts.

    Parameters
    ----------
    kind : {"lbmpc", "linear", "lqr"}
        ``"lbmpc"``: the paper's learning-based MPC; ``"linear"``: the same MPC with
        learning disabled (F = H = z = 0), the paper's baseline; ``"lqr"``: clipped LQR
        ``u = u_s + K(x̂ − x_s)`` with the Luenberger observer (no constraints handled).
    **options
        For ``"lbmpc"`` and ``"linear"``, the options of
        :func:`lbmpc.lbmpc.make_quadrotor_controller` (``horizon``, ``solver``,
        ``terminal_set``, ``tightening``, ``upsilon_scale``, ``learning``, ...).
        ``"lqr"`` takes ``multiplier`` (of R, default 8).

    Returns
    -------
    Controller
    """
    if kind == "lqr":
        from lbmpc.control import LQRController

        unknown = set(options) - {"multiplier"}
        if unknown:
            raise TypeError(f"unknown options for kind='lqr': {sorted(unknown)}")
        mult = float(options.get("multiplier", MULT_PREDICTION))
        model = nominal_model()
        K, _ = dlqr(model.A, model.B, Q, mult * R)
        return LQRController(model, steady_state(), K, observer_gain_quadrotor(), U_LOWER, U_UPPER)
    if kind in ("lbmpc", "linear"):
        from lbmpc.lbmpc import make_quadrotor_controller

        return make_quadrotor_controller(kind=kind, **options)
    raise ValueError(f"kind must be one of 'lbmpc', 'linear', 'lqr', got {kind!r}")

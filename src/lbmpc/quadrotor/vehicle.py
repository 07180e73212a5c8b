"""The quadrotor of the paper: nominal model, constraint sets, weights and gains.

All numbers come from ``docs/quadrotor-numbers.md`` (which collects them
from the companion ICRA 2012 paper, the Automatica paper and the authors' released
design scripts). The frame is **z up**: ``x3`` is the height above the ground in metres.

State ``x = (x1, ẋ1, θ1, theta1_dot, x2, ẋ2, θ2, theta2_dot, x3, ẋ3)``: per lateral axis
position [m], velocity [m/s], tilt angle [rad] (pitch for axis 1, roll for axis 2) and a
second attitude state [rad/s-like realisation state; ``theta1_dot``, ``theta2_dot`` as in
the trajectory files, the paper's θ̇1, θ̇2]; then height [m] and vertical velocity [m/s].
Input ``u = (pitch command [rad], roll command [rad], thrust command [N])``.
Output ``y = (x1, θ1, x2, θ2, x3)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np

from lbmpc._validation import FloatArray
from lbmpc.model import LinearAffineModel, SteadyState, dlqr_paper, steady_state_parametrization

__all__ = [
    "AXES",
    "AXIS_INPUTS",
    "A_LATERAL",
    "BETA_THRUST",
    "BETA_VERTICAL_OFFSET",
    "B_LATERAL",
    "CEILING_STOPPING",
    "DISTURBANCE_PERSISTENCE",
    "DISTURBANCE_POLE",
    "DT",
    "D_BOUND",
    "FLOOR_STOPPING",
    "GRAVITY",
    "HORIZON",
    "HOVER_THRUST",
    "INFO_COLUMNS",
    "INPUT_COLUMNS",
    "LATERAL_STOPPING",
    "MASS",
    "MOCAP_NOISE_STD",
    "MULT_PREDICTION",
    "MULT_TERMINAL",
    "OUTPUT_COLUMNS",
    "OUTPUT_NAMES",
    "OUTPUT_STATES",
    "ROTOR_DIAMETER",
    "SAFE_BOUNDS",
    "SAFE_THRUST_MIN",
    "SETPOINT_COLUMNS",
    "SIGNAL_UNITS",
    "STATE_COLUMNS",
    "STOPPING_LAST_STAGES",
    "THRUST_DISTURBANCE_BOUND",
    "THRUST_RATIO",
    "U_LOWER",
    "U_UPPER",
    "X_LOWER",
    "X_UPPER",
    "Q",
    "QuadrotorGains",
    "R",
    "gains",
    "input_set",
    "nominal_model",
    "safe_state_bounds",
    "signal_names",
    "state_set",
    "steady_state",
    "stopping_set",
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
        Ka, Pa = dlqr_paper(model.A[np.ix_(s, s)], model.B[s, inp : inp + 1], Q[np.ix_(s, s)],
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


#: Stopping limits of the safe configuration (:func:`stopping_set`), (deceleration [m/s²],
#: speed cap [m/s]) toward each wall, λ = a / v_max. Lateral: 1.2 m/s² is about what a 7°
#: tilt gives (the steady tilt under the smallest command limit TiltLimit sets for a
#: hover-capable vehicle, with the attitude loop's lag left as margin); 2 m/s is the speed
#: bound of the authors' August 2011 parameter set (facts).
LATERAL_STOPPING: tuple[float, float] = (1.2, 2.0)
#: Toward the ceiling: the thrust can drop to SAFE_THRUST_MIN (about 4 m/s² downward), half
#: of it kept as margin.
CEILING_STOPPING: tuple[float, float] = (2.0, 2.5)
#: Toward the floor: a vehicle whose hover needs 90 % of the thrust limit has
#: g (1/0.9 − 1) ≈ 1.1 m/s² to brake with; 1 m/s² of it, and descents of at most 1.5 m/s.
#: The price: set points must keep (0.01 λ + 0.1)/λ ≈ 0.16 m above the floor of X ⊖ D
#: (one step of D's velocity error must not break the row), i.e. heights ≥ 0.29 m.
FLOOR_STOPPING: tuple[float, float] = (1.0, 1.5)
#: Bounds of the safe state set (state index → (lower, upper)), where the facts' X is
#: wider: the speed caps of the stopping limits (|ẋ1|, |ẋ2| ≤ 2 m/s; ẋ3 from −1.5 to
#: 2.5 m/s), |θ1|, |θ2| ≤ 30°, |theta1_dot|, |theta2_dot| ≤ 6 rad/s. The attitude loop
#: cannot reach beyond 26.7° and 5 rad/s under the ±35° commands of U (bang-bang from rest,
#: lbmpc.quadrotor.model_check.attitude_reach); the facts' X allows 90° and 4π rad/s, where the
#: nominal model's one-step error leaves D. Measured with ``lbmpc check-model --box safe``
#: (200 000 samples, default truth): on this set with the thrust command in
#: [SAFE_THRUST_MIN, 18] N every component of the error stays inside D (largest ẋ1, 0.95 of
#: D's half-width), while on the facts' X × U ẋ1 reaches 5.2 and ẋ3 3.8 of it.
SAFE_BOUNDS: dict[int, tuple[float, float]] = {
    1: (-2.0, 2.0), 5: (-2.0, 2.0), 9: (-1.5, 2.5),
    2: (-float(np.deg2rad(30.0)), float(np.deg2rad(30.0))),
    6: (-float(np.deg2rad(30.0)), float(np.deg2rad(30.0))),
    3: (-6.0, 6.0), 7: (-6.0, 6.0)}
#: Smallest thrust command of the safe input set [N]: with the tilt the MPC may command,
#: the nominal lateral rows (ẍ = g θ, i.e. thrust = weight) are off by g θ (1 − T/mg); at 8 N
#: and 30° that stays inside D (0.95 of it), at 0 N it is 1.3 × D.
SAFE_THRUST_MIN: float = 8.0


def state_set(braking: bool = False) -> Any:
    """The state constraint set X of the facts, or its safe subset.

    With ``braking``, the tilt and attitude-rate bounds of :data:`SAFE_BOUNDS` (where
    the nominal model's one-step error stays inside D) replace the facts' wider ones.
    The speed caps and stopping limits that go with them are :func:`stopping_set`
    (the ends of the plans).
    """
    from lbmpc.sets import Polytope

    lo, hi = np.array(X_LOWER), np.array(X_UPPER)
    if braking:
        for i, (a, b) in SAFE_BOUNDS.items():
            if i in _SPEEDS:  # limits of the plans' ends: stopping_set()
                continue
            lo[i], hi[i] = max(lo[i], a), min(hi[i], b)
    return Polytope.from_bounds(lo, hi)


_SPEEDS = (1, 5, 9)


def safe_state_bounds() -> tuple[FloatArray, FloatArray]:
    """Lower and upper bounds of the whole safe state box (the facts' X with every bound
    of :data:`SAFE_BOUNDS`, the speed caps included): where ``lbmpc check-model --box
    safe`` samples."""
    lo, hi = np.array(X_LOWER), np.array(X_UPPER)
    for i, (a, b) in SAFE_BOUNDS.items():
        lo[i], hi[i] = max(lo[i], a), min(hi[i], b)
    return lo, hi


#: The stopping limits (and speed caps) of :func:`stopping_set` hold on the last this
#: many predicted states (stages 10–15 of N = 15). Measured on four large moves and the
#: paper's step manoeuvre (nominal truth, linear MPC, 3400 steps): on the last stage
#: only, the plans' middle stages overshoot the caps (2.29 m/s on a 2 m/s cap) while 3
#: steps were infeasible; on the last 6, 4 infeasible steps and at most 2.16 m/s (the
#: nominal model's one-step error stays inside D up to 2.2 m/s, 0.96 of it); on the
#: last 10, 56 infeasible steps: the early stages of a plan cannot be moved by this
#: step's input (attitude lag), so estimation noise makes them infeasible.
STOPPING_LAST_STAGES: int = 6


def stopping_set() -> Any:
    """The stopping limits of the safe configuration (:func:`lbmpc.invariant.stopping_constraints`).

    On (x1, ẋ1) and (x2, ẋ2) both walls (:data:`LATERAL_STOPPING`), on (x3, ẋ3) the
    ceiling (:data:`CEILING_STOPPING`) and the floor (:data:`FLOOR_STOPPING`): with a
    horizon of 0.375 s the MPC does not see a wall in time to stop from a few m/s, so
    the speed toward each wall is limited by the distance to it; and the speeds are
    capped where the nominal model stays valid (:data:`SAFE_BOUNDS`). The controller
    applies them to the last :data:`STOPPING_LAST_STAGES` predicted states
    (:attr:`lbmpc.mpc.problem.LBMPCParameters.viability`): every plan ends where the vehicle
    can still stop inside X.
    """
    from lbmpc.invariant import stopping_constraints
    from lbmpc.sets import Polytope

    a, v = LATERAL_STOPPING
    rows = [stopping_constraints(10, p, p + 1, float(X_LOWER[p]), float(X_UPPER[p]), a, v)
            for p in (0, 4)]
    vert = stopping_constraints(10, 8, 9, float(X_LOWER[8]), float(X_UPPER[8]),
                                (FLOOR_STOPPING[0], CEILING_STOPPING[0]),
                                (FLOOR_STOPPING[1], CEILING_STOPPING[1]))
    F = np.vstack([*(r.F for r in rows), vert.F])
    h = np.concatenate([*(r.h for r in rows), vert.h])
    return Polytope(F, h)


def input_set(safe: bool = False) -> Any:
    """The input constraint set U of the facts, or the safe one (thrust ≥ :data:`SAFE_THRUST_MIN`)."""
    from lbmpc.sets import Polytope

    lo = np.array(U_LOWER)
    if safe:
        lo[2] = SAFE_THRUST_MIN
    return Polytope.from_bounds(lo, U_UPPER)


#: Index of β7 (the correction to B[10,3], the thrust gain) in the oracle's β.
BETA_THRUST: int = 6
#: Index of β12 (the affine term on ẋ3) in the oracle's β.
BETA_VERTICAL_OFFSET: int = 11

#: Luenberger poles per lateral axis (facts).
OBSERVER_POLES_LATERAL: tuple[float, ...] = (0.25, 0.25, 0.4, 0.4)
#: Luenberger poles of the vertical axis (facts), giving K̂_z = (0.3, 7.3).
OBSERVER_POLES_VERTICAL: tuple[complex, ...] = (0.85 + 0.4j, 0.85 - 0.4j)
#: Pole of the thrust-disturbance estimate of the offset-free observer (not in the
#: facts; a time constant of about 10 periods, 0.25 s). Measured at 0.5 m hover, a 15 %
#: thrust loss: the vehicle sinks by 0.18 m with 0.95, 0.12 m with 0.9, 0.09 m with 0.85;
#: the thrust command's noise in hover (2 mm mocap noise) is 0.24, 0.34 and 0.45 N std
#: (0.23 N without the disturbance estimate).
DISTURBANCE_POLE: float = 0.9
#: Persistence λ of the thrust disturbance (d⁺ = λ d in the observer's model): a 40 s
#: memory. With LBMPC, β7 (thrust gain) and d explain the same hover offset; the slow
#: pull of d toward 0 leaves to β7 what its bounds allow (d alone drifted against β7 to
#: −1.5 N with β7 at its +15 % bound in a 40 s hover). Steady offset left: ~0.1 mm.
DISTURBANCE_PERSISTENCE: float = 0.999
#: Bound of the thrust-disturbance estimate [N of thrust command]: ±6 N is 43 % of the
#: hover command, beyond any thrust loss or mass change the vehicle could still hover with.
THRUST_DISTURBANCE_BOUND: float = 6.0
#: Motion-capture noise standard deviations of (x1, θ1, x2, θ2, x3) [m, rad, m, rad, m]:
#: 2 mm and 3 mrad (the simulator's default sensor, see lbmpc.quadrotor.simulator).
MOCAP_NOISE_STD: tuple[float, float, float, float, float] = (0.002, 0.003, 0.002, 0.003, 0.002)
#: Names of the measured channels.
OUTPUT_NAMES: tuple[str, ...] = ("x1", "θ1", "x2", "θ2", "x3")
#: Names of the state coordinates in files (ASCII for the paper's x1, ẋ1, θ1, θ̇1, ...;
#: the fourth and eighth are the attitude loop's second state, see the facts).
STATE_COLUMNS: tuple[str, ...] = ("x1", "x1_dot", "theta1", "theta1_dot", "x2", "x2_dot",
                                  "theta2", "theta2_dot", "x3", "x3_dot")
#: Names of the measured channels in files (y = (x1, θ1, x2, θ2, x3) + ε).
OUTPUT_COLUMNS: tuple[str, ...] = ("x1", "theta1", "x2", "theta2", "x3")
#: Names of the inputs in files: u = (pitch command, roll command, thrust command).
INPUT_COLUMNS: tuple[str, ...] = ("u1", "u2", "u3")
#: Names of the set-point coordinates in files (positions x1, x2, x3).
SETPOINT_COLUMNS: tuple[str, ...] = ("x1_ref", "x2_ref", "x3_ref")
#: Units of the names above.
SIGNAL_UNITS: dict[str, str] = {
    "x1": "m", "x2": "m", "x3": "m", "x1_dot": "m/s", "x2_dot": "m/s", "x3_dot": "m/s",
    "theta1": "rad", "theta2": "rad", "theta1_dot": "(attitude-loop state)",
    "theta2_dot": "(attitude-loop state)", "u1": "rad (pitch command)",
    "u2": "rad (roll command)", "u3": "N (thrust command)", "x1_ref": "m", "x2_ref": "m",
    "x3_ref": "m", "beta": "(oracle parameter, see docs)",
    "disturbance": "input units: rad (pitch), rad (roll), N (thrust)",
    "theta_s": "m (eq. 6's θ: the positions tracked)", "u_s": "input units (rad, rad, N)",
    "u_lower": "input units (rad, rad, N)", "u_upper": "input units (rad, rad, N)",
}
#: File column names of the controller's per-step info where the field's own name would
#: read as a state: θ of eq. (6) (``theta``) is not the tilt θ1, θ2.
INFO_COLUMNS: dict[str, str] = {"theta": "theta_s"}


def signal_names() -> Any:
    """The quadrotor's :class:`lbmpc.simulation.closed_loop.SignalNames` (file columns and units)."""
    from lbmpc.simulation.closed_loop import SignalNames

    return SignalNames(STATE_COLUMNS, OUTPUT_COLUMNS, INPUT_COLUMNS, SETPOINT_COLUMNS,
                       SIGNAL_UNITS, INFO_COLUMNS)

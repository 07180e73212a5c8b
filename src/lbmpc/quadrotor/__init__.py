"""The quadrotor application of the paper, built on the generic method of :mod:`lbmpc`.

- :mod:`~lbmpc.quadrotor.vehicle`: the numbers (nominal model A, B, C, k; X, U, D; Q, R;
  the gains K, K̄, P; file column names), from ``docs/quadrotor-numbers.md``;
- :mod:`~lbmpc.quadrotor.learning`: the oracle's 12-parameter pattern, the dual EKF's
  tuning, the observer gain, the measurement screen, the thrust disturbance;
- :mod:`~lbmpc.quadrotor.controllers`: ready LBMPC / linear MPC / LQR controllers
  (``make_controller``) with the safety presets, and the tilt limit;
- :mod:`~lbmpc.quadrotor.simulator`, :mod:`~lbmpc.quadrotor.faults`: the nonlinear vehicle
  (the "true system") and the fault library;
- :mod:`~lbmpc.quadrotor.scenarios`, :mod:`~lbmpc.quadrotor.report`,
  :mod:`~lbmpc.quadrotor.plotting`, :mod:`~lbmpc.quadrotor.config`,
  :mod:`~lbmpc.quadrotor.model_check`: the paper's experiments, the claims report, the
  figures, the TOML configs, the model-error check; :mod:`~lbmpc.quadrotor.gym_env`: a
  gymnasium environment (extra ``gym``).

The names of the first three are re-exported here: ``from lbmpc import quadrotor as
quad; quad.X_LOWER, quad.make_controller("lbmpc")``.
"""

from __future__ import annotations

from lbmpc.quadrotor.controllers import (
    QUADROTOR_PRESETS,
    TiltLimit,
    make_controller,
    make_quadrotor_controller,
)
from lbmpc.quadrotor.learning import (
    measurement_screen,
    observer_gain_quadrotor,
    quadrotor_ekf_tuning,
    quadrotor_oracle,
    thrust_disturbance,
)
from lbmpc.quadrotor.vehicle import (
    A_LATERAL,
    AXES,
    AXIS_INPUTS,
    B_LATERAL,
    BETA_THRUST,
    BETA_VERTICAL_OFFSET,
    CEILING_STOPPING,
    D_BOUND,
    DISTURBANCE_PERSISTENCE,
    DISTURBANCE_POLE,
    DT,
    FLOOR_STOPPING,
    GRAVITY,
    HORIZON,
    HOVER_THRUST,
    INFO_COLUMNS,
    INPUT_COLUMNS,
    LATERAL_STOPPING,
    MASS,
    MOCAP_NOISE_STD,
    MULT_PREDICTION,
    MULT_TERMINAL,
    OUTPUT_COLUMNS,
    OUTPUT_NAMES,
    OUTPUT_STATES,
    ROTOR_DIAMETER,
    SAFE_BOUNDS,
    SAFE_THRUST_MIN,
    SETPOINT_COLUMNS,
    SIGNAL_UNITS,
    STATE_COLUMNS,
    STOPPING_LAST_STAGES,
    THRUST_DISTURBANCE_BOUND,
    THRUST_RATIO,
    U_LOWER,
    U_UPPER,
    X_LOWER,
    X_UPPER,
    Q,
    QuadrotorGains,
    R,
    gains,
    input_set,
    nominal_model,
    safe_state_bounds,
    signal_names,
    state_set,
    steady_state,
    stopping_set,
)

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
    "QUADROTOR_PRESETS",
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
    "TiltLimit",
    "gains",
    "input_set",
    "make_controller",
    "make_quadrotor_controller",
    "measurement_screen",
    "nominal_model",
    "observer_gain_quadrotor",
    "quadrotor_ekf_tuning",
    "quadrotor_oracle",
    "safe_state_bounds",
    "signal_names",
    "state_set",
    "steady_state",
    "stopping_set",
    "thrust_disturbance",
]

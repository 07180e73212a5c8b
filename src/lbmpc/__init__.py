"""lbmpc: learning-based model predictive control (Aswani, Bouffard, Tomlin).

The names a user needs are importable from here::

    from lbmpc import LinearAffineModel, Box, LBMPCController, lbmpc_parameters

Layout (the generic method never imports the application; ``lint-imports`` checks it):

- :mod:`lbmpc.model` — linear affine models (eq. 2, 6), ZOH, LQR gains;
- :mod:`lbmpc.sets`, :mod:`lbmpc.invariant` — polytopes, boxes, zonotopes; X ⊖ D, ω (eq. 11), Ω;
- :mod:`lbmpc.learning` — the affine oracle (eq. 5), the dual EKF (eq. 19–25), observers;
- :mod:`lbmpc.mpc` — the LBMPC controller (eq. 12–15), its condensed QP (26–30), the LQR;
- :mod:`lbmpc.solvers` — the QP backends behind one registry;
- :mod:`lbmpc.simulation` — closed loops, trajectories, plants, flight health;
- :mod:`lbmpc.outputs` — atomic files and manifests;
- :mod:`lbmpc.quadrotor` — the paper's application (numbers, simulator, experiments);
  :mod:`lbmpc.campaign` and :mod:`lbmpc.cli` on top of it.

Importing the package is cheap: each name is imported from its module on first use.

Examples
--------
>>> import lbmpc
>>> model = lbmpc.LinearAffineModel([[1.0, 0.1], [0.0, 1.0]], [[0.0], [0.1]], [[1.0, 0.0]])
>>> model.n_states, model.n_inputs
(2, 1)
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__version__ = "0.1.0"

#: Public name -> the module that defines it.
_EXPORTS: dict[str, str] = {
    # model
    "LinearAffineModel": "lbmpc.model",
    "SteadyState": "lbmpc.model",
    "dlqr": "lbmpc.model",
    "dlqr_paper": "lbmpc.model",
    "steady_state_parametrization": "lbmpc.model",
    "zoh_discretize": "lbmpc.model",
    # sets and invariant sets
    "Box": "lbmpc.sets",
    "Polytope": "lbmpc.sets",
    "Zonotope": "lbmpc.sets",
    "maximal_invariant_set": "lbmpc.invariant",
    "outer_approximation": "lbmpc.invariant",
    "tighten_by_disturbance": "lbmpc.invariant",
    # learning and estimation
    "AffineOracle": "lbmpc.learning.oracle",
    "OracleEntry": "lbmpc.learning.oracle",
    "OracleParameter": "lbmpc.learning.oracle",
    "DualEKF": "lbmpc.learning.dual_ekf",
    "EKFTuning": "lbmpc.learning.dual_ekf",
    "MeasurementScreen": "lbmpc.learning.dual_ekf",
    "Estimator": "lbmpc.learning.observer",
    "LuenbergerObserver": "lbmpc.learning.observer",
    "observer_gain": "lbmpc.learning.observer",
    # the controller and its options
    "LBMPCController": "lbmpc.mpc.controller",
    "LBMPCParameters": "lbmpc.mpc.problem",
    "LBMPCStepInfo": "lbmpc.mpc.controller",
    "StepStatus": "lbmpc.mpc.controller",
    "ThrustTiltLimit": "lbmpc.mpc.limits",
    "lbmpc_parameters": "lbmpc.mpc.problem",
    "LBMPCWarning": "lbmpc.mpc.controller",
    "LBMPCFallbackWarning": "lbmpc.mpc.controller",
    "SetpointProjectionWarning": "lbmpc.mpc.controller",
    "LBMPCStrictError": "lbmpc.mpc.controller",
    "LBMPCFallbackError": "lbmpc.mpc.controller",
    "SetpointProjectionError": "lbmpc.mpc.controller",
    "QPPathError": "lbmpc.mpc.controller",
    "TerminalSetError": "lbmpc.mpc.problem",
    "SteadyStateError": "lbmpc.model",
    "EmptySetError": "lbmpc.sets",
    "IncompleteOutputError": "lbmpc.outputs",
    "Controller": "lbmpc.mpc.lqr",
    "LQRController": "lbmpc.mpc.lqr",
    "available_solvers": "lbmpc.solvers",
    # closed loop
    "Plant": "lbmpc.simulation.closed_loop",
    "SetpointSchedule": "lbmpc.simulation.closed_loop",
    "SignalNames": "lbmpc.simulation.closed_loop",
    "Trajectory": "lbmpc.simulation.closed_loop",
    "run_closed_loop": "lbmpc.simulation.closed_loop",
    "LinearAffinePlant": "lbmpc.simulation.plants",
    "FlightHealth": "lbmpc.simulation.health",
    "HealthLimits": "lbmpc.simulation.health",
    "flight_health": "lbmpc.simulation.health",
}

__all__ = [
    "AffineOracle",
    "Box",
    "Controller",
    "DualEKF",
    "EKFTuning",
    "EmptySetError",
    "Estimator",
    "FlightHealth",
    "HealthLimits",
    "IncompleteOutputError",
    "LBMPCController",
    "LBMPCFallbackError",
    "LBMPCFallbackWarning",
    "LBMPCParameters",
    "LBMPCStepInfo",
    "LBMPCStrictError",
    "LBMPCWarning",
    "LQRController",
    "LinearAffineModel",
    "LinearAffinePlant",
    "LuenbergerObserver",
    "MeasurementScreen",
    "OracleEntry",
    "OracleParameter",
    "Plant",
    "Polytope",
    "QPPathError",
    "SetpointProjectionError",
    "SetpointProjectionWarning",
    "SetpointSchedule",
    "SignalNames",
    "SteadyState",
    "SteadyStateError",
    "StepStatus",
    "TerminalSetError",
    "Trajectory",
    "Zonotope",
    "__version__",
    "available_solvers",
    "dlqr",
    "dlqr_paper",
    "flight_health",
    "lbmpc_parameters",
    "maximal_invariant_set",
    "observer_gain",
    "outer_approximation",
    "run_closed_loop",
    "steady_state_parametrization",
    "tighten_by_disturbance",
    "zoh_discretize",
]


#: Subpackages and modules reachable as attributes (``lbmpc.quadrotor.make_controller``
#: after a plain ``import lbmpc``), imported on first access like the exports.
_SUBMODULES = frozenset({
    "campaign", "cli", "invariant", "learning", "model", "mpc", "outputs", "quadrotor",
    "sets", "simulation", "solvers",
})


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        if name in _SUBMODULES:
            return importlib.import_module(f"lbmpc.{name}")
        raise AttributeError(f"module 'lbmpc' has no attribute {name!r}")
    value = getattr(importlib.import_module(module), name)
    globals()[name] = value  # the next access is a plain attribute
    return value


def __dir__() -> list[str]:
    return sorted({"__version__", *_EXPORTS})


if TYPE_CHECKING:  # the names, for type checkers and IDEs
    from lbmpc.invariant import maximal_invariant_set, outer_approximation, tighten_by_disturbance
    from lbmpc.learning.dual_ekf import DualEKF, EKFTuning, MeasurementScreen
    from lbmpc.learning.observer import Estimator, LuenbergerObserver, observer_gain
    from lbmpc.learning.oracle import AffineOracle, OracleEntry, OracleParameter
    from lbmpc.model import (
        LinearAffineModel,
        SteadyState,
        SteadyStateError,
        dlqr,
        dlqr_paper,
        steady_state_parametrization,
        zoh_discretize,
    )
    from lbmpc.mpc.controller import (
        LBMPCController,
        LBMPCFallbackError,
        LBMPCFallbackWarning,
        LBMPCStepInfo,
        LBMPCStrictError,
        LBMPCWarning,
        QPPathError,
        SetpointProjectionError,
        SetpointProjectionWarning,
        StepStatus,
    )
    from lbmpc.mpc.lqr import Controller, LQRController
    from lbmpc.mpc.problem import LBMPCParameters, TerminalSetError, lbmpc_parameters
    from lbmpc.outputs import IncompleteOutputError
    from lbmpc.sets import Box, EmptySetError, Polytope, Zonotope
    from lbmpc.simulation.closed_loop import (
        Plant,
        SetpointSchedule,
        SignalNames,
        Trajectory,
        run_closed_loop,
    )
    from lbmpc.simulation.health import FlightHealth, HealthLimits, flight_health
    from lbmpc.simulation.plants import LinearAffinePlant
    from lbmpc.solvers import available_solvers

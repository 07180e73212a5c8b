"""Scenarios: a plant, controllers, a set-point schedule and the metrics that judge the run.

The CLI's ``demo`` and ``simulate`` subcommands are thin wrappers around these
functions, so everything a figure shows can be regenerated from Python as well.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from lbmpc import quadrotor as quad
from lbmpc.closed_loop import SetpointSchedule, Trajectory, run_closed_loop, step_manoeuvre
from lbmpc.metrics import constraint_violation, rms_error, step_metrics

__all__ = [
    "ScenarioResult",
    "StepScenario",
    "hover_state",
    "make_plant",
    "run_runs",
    "run_step_scenario",
    "summarise_run",
]

ProgressFactory = Callable[[str], Callable[[int, int], None] | None]


def hover_state(x1: float = 0.0, x2: float = 0.0, height: float = 1.0) -> np.ndarray:
    """A 10-state hover at the given position (nominal ordering)."""
    x = np.zeros(10)
    x[0], x[4], x[8] = x1, x2, height
    return x


def make_plant(truth: Any = None, **options: Any) -> Any:
    """The nonlinear quadrotor simulator with the given truth parameters."""
    from lbmpc.simulator import QuadrotorSimulator

    return QuadrotorSimulator(truth=truth, **options) if truth is not None else QuadrotorSimulator(
        **options
    )


@dataclass(frozen=True)
class StepScenario:
    """The paper's step manoeuvre (Fig. 1) on one lateral axis.

    Attributes
    ----------
    low, high : float
        Step positions [m] (paper: −1 and +1).
    height : float
        Hover height [m].
    hold : float
        Time at each position [s] (paper: 3.5 s).
    repeats : int
        Number of up-and-down pairs.
    settle : float
        Hover at ``low`` before the first step [s].
    seed : int
        Seed of the plant's measurement noise (the same for every controller).
    duration : float or None
        Length of the run [s]; by default the schedule's length.
    """

    low: float = -1.0
    high: float = 1.0
    height: float = 1.0
    hold: float = 3.5
    repeats: int = 4
    settle: float = 3.0
    seed: int = 0
    duration: float | None = None

    def schedule(self) -> SetpointSchedule:
        """The set-point schedule."""
        return step_manoeuvre(self.low, self.high, self.height, self.hold, self.repeats,
                              self.settle)

    def run_length(self) -> float:
        """Duration of the run [s]."""
        if self.duration is not None:
            return float(self.duration)
        return self.settle + 2 * self.hold * self.repeats


@dataclass
class ScenarioResult:
    """Trajectories and metrics of a scenario, keyed by controller label."""

    name: str
    trajectories: dict[str, Trajectory]
    metrics: dict[str, dict[str, Any]]
    config: dict[str, Any] = field(default_factory=dict)


def summarise_run(traj: Trajectory, *, axis_state: int = 0) -> dict[str, Any]:
    """Metrics of one run: per-step response on ``axis_state``, RMS errors, safety."""
    steps = step_metrics(traj.t, traj.x_true[:, axis_state], traj.setpoint[:, {0: 0, 4: 1, 8: 2}[
        axis_state]])
    n_viol, worst = constraint_violation(traj.x_true, quad.X_LOWER, quad.X_UPPER)
    pos = traj.x_true[:, [0, 4, 8]]
    out: dict[str, Any] = {
        "steps": [s.to_dict() for s in steps],
        "rms_error_m": {name: rms_error(pos[:, i], traj.setpoint[:, i])
                        for i, name in enumerate(("x1", "x2", "x3"))},
        "min_height_m": float(np.min(traj.x_true[:, 8])),
        "state_constraint_violations": n_viol,
        "worst_state_violation": worst,
        "plant_status": traj.meta.get("plant_status"),
        "steps_run": len(traj),
    }
    if "status" in traj.info:
        labels, counts = np.unique(traj.info["status"], return_counts=True)
        out["controller_status_counts"] = {str(k): int(v) for k, v in
                                           zip(labels, counts, strict=True)}
    for key in ("t_total", "t_control"):
        if key in traj.info:
            arr = traj.info[key]
            out[f"{key}_median_us"] = float(np.median(arr) * 1e6)
            out[f"{key}_max_us"] = float(np.max(arr) * 1e6)
    return out


def run_runs(
    controllers: Mapping[str, Any],
    schedule: SetpointSchedule,
    duration: float,
    x0: np.ndarray,
    *,
    seed: int,
    truth: Any = None,
    plant_options: Mapping[str, Any] | None = None,
    progress: ProgressFactory | None = None,
) -> dict[str, Trajectory]:
    """Fly each controller on a fresh plant with the same truth, noise seed and schedule."""
    runs: dict[str, Trajectory] = {}
    for label, ctrl in controllers.items():
        plant = make_plant(truth, **dict(plant_options or {}))
        cb = progress(label) if progress is not None else None
        runs[label] = run_closed_loop(plant, ctrl, schedule, duration, x0=x0, seed=seed,
                                      progress=cb, meta={"controller": label})
    return runs


def run_step_scenario(
    scenario: StepScenario | None = None,
    controllers: Sequence[str] = ("lqr",),
    *,
    controller_options: Mapping[str, Mapping[str, Any]] | None = None,
    truth: Any = None,
    progress: ProgressFactory | None = None,
) -> ScenarioResult:
    """Fly the step manoeuvre with each controller kind of :func:`lbmpc.quadrotor.make_controller`.

    Parameters
    ----------
    scenario : StepScenario, optional
        Manoeuvre and seed; the paper's by default.
    controllers : sequence of str
        Controller kinds, e.g. ``("lbmpc", "linear")``.
    controller_options : mapping kind -> options, optional
        Options passed to ``make_controller`` for each kind.
    truth : QuadrotorTruth, optional
        Simulator truth parameters (the defaults of :mod:`lbmpc.simulator` otherwise).
    progress : callable(label) -> callable(done, total), optional
        Progress reporting for each run.
    """
    sc = scenario or StepScenario()
    opts = controller_options or {}
    ctrls = {kind: quad.make_controller(kind, **dict(opts.get(kind, {}))) for kind in controllers}
    x0 = hover_state(sc.low, 0.0, sc.height)
    runs = run_runs(ctrls, sc.schedule(), sc.run_length(), x0, seed=sc.seed, truth=truth,
                    progress=progress)
    metrics = {label: summarise_run(traj) for label, traj in runs.items()}
    config = {"scenario": asdict(sc), "controllers": list(controllers),
              "controller_options": {k: dict(v) for k, v in opts.items()}}
    if truth is not None:
        config["truth"] = asdict(truth)
    return ScenarioResult("step", runs, metrics, config)

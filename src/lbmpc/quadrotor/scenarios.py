"""Scenarios: the paper's experiments (section VII and the companion paper) in simulation.

Each scenario is a frozen dataclass of its options and a ``run_*`` function that
flies the controllers on the nonlinear simulator (:mod:`lbmpc.quadrotor.simulator`) with the
same truth, noise and seed, and returns a :class:`ScenarioResult`: trajectories,
per-controller metrics and a scenario ``summary`` with the numbers the paper's
claims are judged on (:mod:`lbmpc.quadrotor.report`).

=================  ==================================================================
scenario           what it reproduces
=================  ==================================================================
``step``           Fig. 1: repeated ±1 m steps on x1, LBMPC against linear MPC.
``mislearning``    Fig. 2: hover at 0.85 m, learning switched on with Υ inflated.
``ground-effect``  companion paper Fig. 1: descend to 3 cm ground clearance and back.
``hover``          IV-C: RMS position error per axis in a long hover with noise.
=================  ==================================================================

The CLI subcommands are thin wrappers around these functions, so every number and
figure can be regenerated from Python as well.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from contextvars import ContextVar
from dataclasses import asdict, dataclass, field, replace
from typing import Any

import numpy as np

from lbmpc import quadrotor as quad
from lbmpc.simulation.closed_loop import (
    SetpointSchedule,
    Trajectory,
    run_closed_loop,
    step_manoeuvre,
)
from lbmpc.simulation.health import FlightHealth, flight_health
from lbmpc.simulation.metrics import constraint_violation, rms_error, step_metrics

__all__ = [
    "MPC_CONTROLLERS",
    "MPC_KINDS",
    "PAPER_PRESET",
    "GroundEffectScenario",
    "HoverScenario",
    "LearningSwitch",
    "MislearningScenario",
    "ScenarioResult",
    "StepScenario",
    "built_ahead",
    "ground_effect_summary",
    "hover_state",
    "hover_summary",
    "make_plant",
    "mislearning_summary",
    "paper_options",
    "run_ground_effect_scenario",
    "run_health",
    "run_hover_scenario",
    "run_mislearning_scenario",
    "run_runs",
    "run_step_scenario",
    "scenario_controllers",
    "step_comparison",
    "summarise_run",
]

ProgressFactory = Callable[[str], Callable[[int, int], None] | None]

#: The controllers every scenario compares, in plotting order: the paper's LBMPC and
#: its baseline, the same MPC with learning off.
MPC_CONTROLLERS: tuple[str, ...] = ("lbmpc", "linear")
#: Every MPC kind a scenario can fly (``controllers=``): the two above and the
#: offset-free MPC baseline (:func:`lbmpc.quadrotor.make_controller`). The scenarios'
#: summaries compare LBMPC with linear MPC; a third kind is flown, plotted and measured.
MPC_KINDS: tuple[str, ...] = (*MPC_CONTROLLERS, "offset_free")

#: Controller preset of the paper's experiments (:func:`paper_options`).
PAPER_PRESET: str = "paper"

#: Index of β7 (correction to B[10,3]) in the oracle's parameter vector.
BETA7_INDEX: int = 6
#: The nominal B[10,3] = K_T·dt [m/s per N], the scale of β7 (facts: 0.0175).
B_10_3: float = float(quad.nominal_model().B[9, 2])


def hover_state(x1: float = 0.0, x2: float = 0.0, height: float = 1.0) -> np.ndarray:
    """A 10-state hover at the given position (nominal ordering)."""
    x = np.zeros(10)
    x[0], x[4], x[8] = x1, x2, height
    return x


def make_plant(truth: Any = None, **options: Any) -> Any:
    """The nonlinear quadrotor simulator with the given truth parameters."""
    from lbmpc.quadrotor.simulator import QuadrotorSimulator

    return QuadrotorSimulator(truth=truth, **options) if truth is not None else QuadrotorSimulator(
        **options
    )


def _truth_or_default(truth: Any) -> Any:
    from lbmpc.quadrotor.simulator import QuadrotorTruth

    return truth if truth is not None else QuadrotorTruth()


@dataclass
class ScenarioResult:
    """Trajectories and metrics of a scenario, keyed by controller label.

    Attributes
    ----------
    name : str
        Scenario name (``"step"``, ``"mislearning"``, ...).
    trajectories : dict[str, Trajectory]
        One run per controller label.
    metrics : dict[str, dict]
        :func:`summarise_run` of each run.
    config : dict
        Everything needed to rerun it (scenario, controllers and options, truth, plant).
    summary : dict
        The scenario's own numbers (step comparison, fall markers, β7 timing, RMS).
    health : dict[str, FlightHealth]
        :func:`lbmpc.simulation.health.flight_health` of each run against the quadrotor's X.
    """

    name: str
    trajectories: dict[str, Trajectory]
    metrics: dict[str, dict[str, Any]]
    config: dict[str, Any] = field(default_factory=dict)
    summary: dict[str, Any] = field(default_factory=dict)
    health: dict[str, FlightHealth] = field(default_factory=dict)


def run_health(traj: Trajectory, label: str | None = None) -> FlightHealth:
    """:func:`lbmpc.simulation.health.flight_health` of a quadrotor run against X."""
    return flight_health(traj, quad.X_LOWER, quad.X_UPPER, controller=label)


def summarise_run(traj: Trajectory, *, axis_state: int = 0, min_window: float = 0.0
                  ) -> dict[str, Any]:
    """Metrics of one run: per-step response on ``axis_state``, RMS errors, safety.

    The state-constraint counts include the final state after the last command (where
    a run that ended in ground contact ended); ``health`` is :func:`run_health`.
    """
    steps = step_metrics(traj.t, traj.x_true[:, axis_state], traj.setpoint[:, {0: 0, 4: 1, 8: 2}[
        axis_state]], min_window=min_window)
    states = traj.x_true if traj.x_final is None else np.vstack([traj.x_true, traj.x_final])
    n_viol, worst = constraint_violation(states, quad.X_LOWER, quad.X_UPPER)
    pos = traj.x_true[:, [0, 4, 8]]
    out: dict[str, Any] = {
        "steps": [s.to_dict() for s in steps],
        "rms_error_m": {name: rms_error(pos[:, i], traj.setpoint[:, i])
                        for i, name in enumerate(("x1", "x2", "x3"))},
        "min_height_m": float(np.min(states[:, 8])),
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
    out["health"] = run_health(traj).to_dict()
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
                                      progress=cb, meta={"controller": label},
                                      signals=quad.signal_names())
    return runs


def paper_options(kind: str, options: Mapping[str, Any] | None) -> dict[str, Any]:
    """Controller options for the paper's experiments: ``preset="paper"`` unless given.

    The scenarios reproduce the paper, so they fly the paper's formulation (no
    disturbance estimate, no recovery QP, no tilt limit, the default measurement gate;
    see :func:`lbmpc.quadrotor.controllers.make_quadrotor_controller`); ``preset="safe"`` in the options
    flies them with the project's safety features.
    """
    out = dict(options or {})
    if kind in MPC_KINDS:
        out.setdefault("preset", PAPER_PRESET)
    return out


#: Controllers :func:`built_ahead` built, not flown yet: (kind, options key) -> instances.
_BUILT_AHEAD: ContextVar[dict[tuple[str, str], list[Any]] | None] = ContextVar(
    "lbmpc_built_ahead", default=None)


def _build_key(kind: str, options: Mapping[str, Any]) -> tuple[str, str]:
    return kind, repr(sorted(dict(options).items()))


def _build(kind: str, options: Mapping[str, Any]) -> Any:
    """``quad.make_controller(kind, **options)``, or the one :func:`built_ahead` built for
    the same kind and options (each used once)."""
    ahead = _BUILT_AHEAD.get()
    if ahead:
        ready = ahead.get(_build_key(kind, options))
        if ready:
            return ready.pop(0)
    return quad.make_controller(kind, **options)


@contextlib.contextmanager
def built_ahead(builds: Iterable[tuple[str, Mapping[str, Any]]]) -> Iterator[None]:
    """Build controllers now; the ``run_*_scenario`` calls inside fly them.

    ``builds`` are ``(kind, options)`` pairs, as :func:`scenario_controllers` lists them.
    Everything that can fail in building a controller (an empty exact terminal set, a QP
    path refused at construction) fails here, at the start: a command builds what it
    will fly before it touches its output folder. Inside the block, a run that builds
    a controller of the same kind and options takes the one built here instead (each
    is used once, by one flight; a controller built earlier flies as one built at the
    time: construction is deterministic), so nothing is built twice (an exact Ω takes
    about 1.5 min). Others are built as usual.

    Examples
    --------
    >>> sc = HoverScenario(duration=0.5, warmup=0.1)
    >>> with built_ahead(scenario_controllers(sc)):
    ...     result = run_hover_scenario(sc)
    >>> sorted(result.trajectories)
    ['lbmpc', 'linear']
    """
    ahead: dict[tuple[str, str], list[Any]] = {}
    for kind, options in builds:
        ahead.setdefault(_build_key(kind, options), []).append(
            quad.make_controller(kind, **dict(options)))
    token = _BUILT_AHEAD.set(ahead)
    try:
        yield
    finally:
        _BUILT_AHEAD.reset(token)


def scenario_controllers(scenario: Any, controller_options: Mapping[str, Mapping[str, Any]]
                         | None = None, controllers: Sequence[str] = MPC_CONTROLLERS
                         ) -> list[tuple[str, dict[str, Any]]]:
    """``(kind, options)`` of each controller the ``run_*_scenario`` of ``scenario`` builds,
    with ``controller_options`` (and ``controllers``: the kinds flown, for the scenarios
    that take them); what :func:`built_ahead` builds before the run.

    Examples
    --------
    >>> [kind for kind, _ in scenario_controllers(MislearningScenario())]
    ['lbmpc', 'linear']
    >>> scenario_controllers(HoverScenario(), {"lbmpc": {"horizon": 20}})[0]
    ('lbmpc', {'horizon': 20, 'preset': 'paper'})
    """
    opts = controller_options or {}
    if isinstance(scenario, MislearningScenario):
        return [("lbmpc", _mislearning_options(scenario, opts)),
                ("linear", paper_options("linear", opts.get("linear")))]
    return [(kind, paper_options(kind, opts.get(kind))) for kind in controllers]


def _make_controllers(kinds: Sequence[str],
                      options: Mapping[str, Mapping[str, Any]] | None) -> dict[str, Any]:
    opts = options or {}
    return {kind: _build(kind, paper_options(kind, opts.get(kind))) for kind in kinds}


def _config(scenario: Any, controllers: Sequence[str],
            options: Mapping[str, Mapping[str, Any]] | None, truth: Any,
            plant_options: Mapping[str, Any] | None) -> dict[str, Any]:
    cfg: dict[str, Any] = {
        "scenario": asdict(scenario),
        "controllers": list(controllers),
        "controller_options": {k: dict(v) for k, v in (options or {}).items()
                               if k in controllers},
        "truth": asdict(_truth_or_default(truth)),
        "truth_is_default": truth is None,
        "plant_options": dict(plant_options or {}),
    }
    return cfg


def _fly(name: str, sc: Any, ctrls: Mapping[str, Any], schedule: SetpointSchedule,
         duration: float, x0: np.ndarray, *, kinds: Sequence[str],
         options: Mapping[str, Mapping[str, Any]] | None, truth: Any,
         plant_options: Mapping[str, Any] | None, progress: ProgressFactory | None,
         axis_state: int,
         summarise: Callable[[dict[str, Trajectory], dict[str, dict[str, Any]]], dict[str, Any]],
         min_window: float = 0.0,
         ) -> ScenarioResult:
    """What every ``run_*_scenario`` does once its controllers are made.

    Fly ``ctrls`` (:func:`run_runs`, seeded by ``sc.seed``), take :func:`summarise_run`
    of each run on ``axis_state``, record the configuration (controller ``kinds`` and
    ``options``) and the scenario summary ``summarise(runs, metrics)``.
    """
    runs = run_runs(ctrls, schedule, duration, x0, seed=sc.seed, truth=truth,
                    plant_options=plant_options, progress=progress)
    metrics = {label: summarise_run(traj, axis_state=axis_state, min_window=min_window)
               for label, traj in runs.items()}
    summary = summarise(runs, metrics)
    config = _config(sc, kinds, options, truth, plant_options)
    # The QP path each controller took (qp_path="auto" resolves when it is built).
    config["qp_paths"] = {label: _qp_path_of(c) for label, c in ctrls.items()}
    health = {label: run_health(traj, label) for label, traj in runs.items()}
    return ScenarioResult(name, runs, metrics, config, summary, health)


def _qp_path_of(ctrl: Any) -> str | None:
    """``ctrl.qp_path`` (through a :class:`LearningSwitch`), None for a controller without
    a QP (the LQR)."""
    path = getattr(ctrl, "qp_path", None)
    if path is None:
        path = getattr(getattr(ctrl, "controller", None), "qp_path", None)
    return None if path is None else str(path)


def _window(t: np.ndarray, start: float, end: float) -> np.ndarray:
    """Boolean mask of ``start <= t < end``."""
    return (t >= start - 1e-9) & (t < end - 1e-9)


def _finite_or_none(v: float) -> float | None:
    return float(v) if np.isfinite(v) else None


# ============================================================================ step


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
        Number of up-and-down pairs (the issue asks for at least 6 steps; 6 pairs
        give 12, so the "4th step after learning was switched on" and later ones
        are all there).
    settle : float
        Hover at ``low`` before the first step [s]. LBMPC's learning is on from
        t = 0, so it has learned for this long before the first step.
    seed : int
        Seed of the plant's measurement noise (the same for every controller).
    duration : float or None
        Length of the run [s]; by default the schedule's length.
    close_hold : float
        Hold time of the closer-spaced variant [s] (0 disables it). The paper says
        the gain of learning is larger when the steps come closer together.
    later_from : int
        First step index counted as "later" (default 3, the paper's 4th step).
    """

    low: float = -1.0
    high: float = 1.0
    height: float = 1.0
    hold: float = 3.5
    repeats: int = 6
    settle: float = 3.0
    seed: int = 0
    duration: float | None = None
    close_hold: float = 2.5
    later_from: int = 3

    def __post_init__(self) -> None:
        if self.repeats < 1:
            raise ValueError(f"repeats must be >= 1, got {self.repeats}")
        if self.hold <= 0 or self.settle < 0:
            raise ValueError("hold must be > 0 and settle >= 0")
        if self.close_hold < 0:
            raise ValueError(f"close_hold must be >= 0, got {self.close_hold}")
        if self.later_from < 0:
            raise ValueError(f"later_from must be >= 0, got {self.later_from}")

    def schedule(self) -> SetpointSchedule:
        """The set-point schedule."""
        return step_manoeuvre(self.low, self.high, self.height, self.hold, self.repeats,
                              self.settle)

    def run_length(self) -> float:
        """Duration of the run [s]."""
        if self.duration is not None:
            return float(self.duration)
        return self.settle + 2 * self.hold * self.repeats

    def close_variant(self) -> StepScenario | None:
        """The same manoeuvre with ``close_hold`` between steps (None if disabled).

        The number of steps is kept, so the two variants compare the same step indices.
        """
        if self.close_hold <= 0:
            return None
        # A given duration holds for both variants (``lbmpc step --duration`` cuts both).
        return replace(self, hold=self.close_hold, close_hold=0.0)


def step_comparison(metrics: Mapping[str, Mapping[str, Any]], *, later_from: int = 3,
                    a: str = "lbmpc", b: str = "linear") -> dict[str, Any]:
    """LBMPC (``a``) against linear MPC (``b``) step by step.

    Returns
    -------
    dict
        ``per_step``: for each step index the overshoot [%], rise and settling times
        [s] of both and the overshoot reduction ``100 (os_b − os_a) / os_b`` [%];
        ``later``: the same averaged over the steps from ``later_from`` on (the
        reduction of the mean overshoots, which is robust to a single step with
        almost no overshoot); ``first``: averaged over the steps before it;
        ``max_rise_time_diff_pct``: the largest |rise_a / rise_b − 1| over all steps.
        Empty when either controller is missing.
    """
    if a not in metrics or b not in metrics:
        return {}
    sa, sb = metrics[a]["steps"], metrics[b]["steps"]
    rows = []
    for x, y in zip(sa, sb, strict=False):
        oa, ob = float(x["overshoot_pct"]), float(y["overshoot_pct"])
        ra = x["rise_time"] if x["rise_time"] is not None else float("nan")
        rb = y["rise_time"] if y["rise_time"] is not None else float("nan")
        rows.append({
            "index": int(x["index"]),
            "target": float(x["target"]),
            f"overshoot_pct_{a}": oa,
            f"overshoot_pct_{b}": ob,
            "overshoot_reduction_pct": _reduction(oa, ob),
            f"rise_time_{a}": _finite_or_none(ra),
            f"rise_time_{b}": _finite_or_none(rb),
            "rise_time_diff_pct": _finite_or_none(100.0 * (ra / rb - 1.0)) if rb else None,
            f"settling_time_{a}": x["settling_time"],
            f"settling_time_{b}": y["settling_time"],
        })

    def group(sel: list[dict[str, Any]]) -> dict[str, Any]:
        if not sel:
            return {}
        oa = float(np.mean([r[f"overshoot_pct_{a}"] for r in sel]))
        ob = float(np.mean([r[f"overshoot_pct_{b}"] for r in sel]))
        return {"steps": [r["index"] for r in sel], f"overshoot_pct_{a}": oa,
                f"overshoot_pct_{b}": ob, "overshoot_reduction_pct": _reduction(oa, ob)}

    diffs = [abs(r["rise_time_diff_pct"]) for r in rows if r["rise_time_diff_pct"] is not None]
    later = [r for r in rows if r["index"] >= later_from]
    paper_step = next((r for r in rows if r["index"] == 3), None)
    return {
        "per_step": rows,
        "later_from": later_from,
        "later": group(later),
        "first": group([r for r in rows if r["index"] < later_from]),
        "paper_step_4": paper_step,
        "max_rise_time_diff_pct": float(max(diffs)) if diffs else None,
        "state_constraint_violations": {k: int(m["state_constraint_violations"])
                                        for k, m in metrics.items()},
    }


def _reduction(os_a: float, os_b: float) -> float | None:
    # Below 0.05 % (1 mm on a 2 m step) the baseline has no overshoot to reduce and
    # the ratio is noise.
    if os_b < 0.05:
        return None
    return float(100.0 * (os_b - os_a) / os_b)


def run_step_scenario(
    scenario: StepScenario | None = None,
    controllers: Sequence[str] = MPC_CONTROLLERS,
    *,
    controller_options: Mapping[str, Mapping[str, Any]] | None = None,
    truth: Any = None,
    plant_options: Mapping[str, Any] | None = None,
    progress: ProgressFactory | None = None,
) -> ScenarioResult:
    """Fly the step manoeuvre with each controller kind of :func:`lbmpc.quadrotor.make_controller`.

    Parameters
    ----------
    scenario : StepScenario, optional
        Manoeuvre and seed; the paper's by default.
    controllers : sequence of str
        Controller kinds, default ``("lbmpc", "linear")``.
    controller_options : mapping kind -> options, optional
        Options passed to ``make_controller`` for each kind.
    truth : QuadrotorTruth, optional
        Simulator truth parameters (the defaults of :mod:`lbmpc.quadrotor.simulator` otherwise).
    plant_options : mapping, optional
        Further simulator options (``noise_std``, ``substeps``, ``wind``, ...).
    progress : callable(label) -> callable(done, total), optional
        Progress reporting for each run.

    Returns
    -------
    ScenarioResult
        ``summary`` is :func:`step_comparison` of LBMPC against linear MPC (empty if
        either is not flown). The closer-spaced variant is a separate call with
        ``scenario.close_variant()``.
    """
    sc = scenario or StepScenario()
    return _fly("step", sc, _make_controllers(controllers, controller_options), sc.schedule(),
                sc.run_length(), hover_state(sc.low, 0.0, sc.height), kinds=controllers,
                options=controller_options, truth=truth, plant_options=plant_options,
                progress=progress, axis_state=0,
                summarise=lambda _runs, metrics: step_comparison(metrics,
                                                                 later_from=sc.later_from),
                min_window=sc.hold)  # a step the run's end cut short is not measured


# ============================================================================ mis-learning


class LearningSwitch:
    """Wrap an LBMPC controller and switch its learning on at a given time.

    The controller starts with learning off (β frozen at 0, i.e. linear MPC) and
    at ``t_on`` sets :attr:`LBMPCController.learning <lbmpc.mpc.controller.LBMPCController.learning>`
    to True, as in the paper's Fig. 2 (hover under linear MPC, then learning on).

    Parameters
    ----------
    controller : LBMPCController
        Any controller with ``reset``, ``step``, ``last`` and a ``learning`` switch.
    t_on : float
        Time the learning goes on [s].
    dt : float
        Control period [s].
    """

    def __init__(self, controller: Any, t_on: float, dt: float = quad.DT) -> None:
        if not hasattr(controller, "learning"):
            raise TypeError("the controller has no 'learning' switch")
        self.controller = controller
        self.n_on = round(t_on / dt)
        self._i = 0

    @property
    def last(self) -> Any:
        """The wrapped controller's info of the last step."""
        return self.controller.last

    @property
    def learning(self) -> bool:
        """Whether learning is on now."""
        return bool(self.controller.learning)

    def reset(self, y0: Any) -> None:
        """Reset the controller with learning off."""
        self.controller.reset(y0)
        self.controller.learning = False
        self._i = 0

    def step(self, y: Any, setpoint: Any) -> np.ndarray:
        """One control step; learning goes on at step ``round(t_on / dt)``."""
        if self._i == self.n_on:
            self.controller.learning = True
        self._i += 1
        return np.asarray(self.controller.step(y, setpoint))


@dataclass(frozen=True)
class MislearningScenario:
    """Fig. 2: hover under linear MPC, then learning on with Υ grossly inflated.

    Attributes
    ----------
    height : float
        Commanded hover height [m] (paper: 0.85).
    learn_on : float
        Time learning is switched on [s].
    upsilon_scale : float
        Multiplier of the dual EKF's Υ (paper: "significantly increasing" it; no
        number published). Default 1e4: with it all attitude parameters β1…β6, the
        thrust parameter β7 and β12 hit their bounds within seconds (see the report).
    duration : float
        Length of the run [s].
    seed : int
        Noise seed.
    fall_level : float
        The fall starts where the height last was within ``fall_level`` of the drop
        below the hover height before the minimum (default 0.1: 10 % of the drop).
    final_window : float
        The "final hover" is judged on this last part of the run [s].
    """

    height: float = 0.85
    learn_on: float = 5.0
    upsilon_scale: float = 1e4
    duration: float = 30.0
    seed: int = 0
    fall_level: float = 0.1
    final_window: float = 5.0

    def __post_init__(self) -> None:
        if not 0 < self.learn_on < self.duration:
            raise ValueError("learn_on must lie inside (0, duration)")
        if self.upsilon_scale <= 0:
            raise ValueError(f"upsilon_scale must be > 0, got {self.upsilon_scale}")
        if not 0 < self.final_window < self.duration - self.learn_on:
            raise ValueError("final_window must be > 0 and shorter than the learning phase")

    def schedule(self) -> SetpointSchedule:
        """Constant hover set point."""
        return SetpointSchedule.constant([0.0, 0.0, self.height])


def _beta_bounds() -> tuple[np.ndarray, np.ndarray]:
    from lbmpc.quadrotor.learning import quadrotor_oracle

    o = quadrotor_oracle()
    return np.asarray(o.beta_min, dtype=float), np.asarray(o.beta_max, dtype=float)


def mislearning_summary(traj: Trajectory, sc: MislearningScenario, *,
                        contact_height: float) -> dict[str, Any]:
    """Numbers of the mis-learning run: bounds reached, fall markers, safety, final hover."""
    t, h = traj.t, traj.x_true[:, 8]
    lo, hi = _beta_bounds()
    out: dict[str, Any] = {"learn_on_s": sc.learn_on}
    if "beta" in traj.info:
        beta = traj.info["beta"]
        scale = np.maximum(np.abs(hi), np.abs(lo))
        at_hi = np.abs(beta - hi) <= 1e-9 * scale
        at_lo = np.abs(beta - lo) <= 1e-9 * scale
        at = at_hi | at_lo
        ever = np.any(at, axis=0)
        first = [(float(t[np.argmax(at[:, i])]) if ever[i] else None) for i in range(at.shape[1])]
        out.update({
            "params_at_bound": [f"beta{i + 1}" for i in np.flatnonzero(ever)],
            "n_params_at_bound": int(np.count_nonzero(ever)),
            "first_time_at_bound_s": {f"beta{i + 1}": first[i] for i in np.flatnonzero(ever)},
            "fraction_of_time_at_bound": float(np.mean(np.any(at[t >= sc.learn_on], axis=1))),
            "beta7_pct_range": [float(np.min(beta[:, BETA7_INDEX]) / B_10_3 * 100),
                                float(np.max(beta[:, BETA7_INDEX]) / B_10_3 * 100)],
        })
    before = _window(t, sc.learn_on - 1.0, sc.learn_on)
    h_ref = float(np.mean(h[before])) if np.any(before) else float(h[0])
    after = t >= sc.learn_on
    i_min = int(np.flatnonzero(after)[np.argmin(h[after])]) if np.any(after) else int(np.argmin(h))
    h_min = float(h[i_min])
    drop = h_ref - h_min
    level = h_ref - sc.fall_level * drop
    above = np.flatnonzero((h[: i_min + 1] >= level) & (t[: i_min + 1] >= sc.learn_on))
    i_start = int(above[-1]) if above.size else int(np.flatnonzero(after)[0])
    final = t >= t[-1] - sc.final_window + 1e-9
    status = traj.info.get("status")
    n_fallback = int(np.count_nonzero(status != "optimal")) if status is not None else None
    out.update({
        "hover_height_before_m": h_ref,
        "min_height_m": h_min,
        "t_min_height_s": float(t[i_min]),
        "drop_m": float(drop),
        "fall_start_s": float(t[i_start]),
        "fall_end_s": float(t[i_min]),
        "min_gear_clearance_m": float(h_min - contact_height),
        "ground_contact": traj.meta.get("plant_status") == "ground_contact",
        "plant_status": traj.meta.get("plant_status"),
        "qp_fallbacks": n_fallback,
        "qp_status_counts": ({str(k): int(v) for k, v in
                              zip(*np.unique(traj.info["qp_status"], return_counts=True),
                                  strict=True)} if "qp_status" in traj.info else None),
        "final_height_mean_m": float(np.mean(h[final])),
        "final_height_std_m": float(np.std(h[final])),
        "final_vertical_speed_rms_m_s": float(np.sqrt(np.mean(traj.x_true[final, 9] ** 2))),
        "final_height_error_m": float(np.mean(h[final]) - sc.height),
        "completed": len(traj) == traj.meta.get("steps_requested"),
    })
    return out


def _mislearning_options(sc: MislearningScenario,
                         options: Mapping[str, Mapping[str, Any]]) -> dict[str, Any]:
    """The options of the mis-learning's LBMPC: the scenario's Υ scale, learning switched
    by :class:`LearningSwitch`."""
    lb_opts = paper_options("lbmpc", options.get("lbmpc"))
    lb_opts["upsilon_scale"] = sc.upsilon_scale
    lb_opts.pop("learning", None)
    return lb_opts


def run_mislearning_scenario(
    scenario: MislearningScenario | None = None,
    *,
    controller_options: Mapping[str, Mapping[str, Any]] | None = None,
    truth: Any = None,
    plant_options: Mapping[str, Any] | None = None,
    progress: ProgressFactory | None = None,
    with_linear: bool = True,
) -> ScenarioResult:
    """Fly the mis-learning experiment (Fig. 2).

    LBMPC (``controller_options["lbmpc"]`` with ``upsilon_scale`` from the scenario)
    starts with learning off and switches it on at ``learn_on``; with ``with_linear``,
    linear MPC flies the same hover as a reference (what the vehicle does without the
    mis-learning).

    Returns
    -------
    ScenarioResult
        ``summary`` is :func:`mislearning_summary` of the LBMPC run.
    """
    sc = scenario or MislearningScenario()
    opts = {k: dict(v) for k, v in (controller_options or {}).items()}
    lb_opts = _mislearning_options(sc, opts)
    ctrls: dict[str, Any] = {"lbmpc": LearningSwitch(_build("lbmpc", lb_opts), sc.learn_on)}
    if with_linear:
        ctrls["linear"] = _build("linear", paper_options("linear", opts.get("linear")))
    opts["lbmpc"] = lb_opts
    contact_height = _truth_or_default(truth).ground_contact_height

    def summarise(runs: dict[str, Trajectory], _metrics: Any) -> dict[str, Any]:
        summary = mislearning_summary(runs["lbmpc"], sc, contact_height=contact_height)
        if "linear" in runs:
            lin = runs["linear"]
            final = lin.t >= lin.t[-1] - sc.final_window + 1e-9
            summary["linear_final_height_mean_m"] = float(np.mean(lin.x_true[final, 8]))
        return summary

    return _fly("mislearning", sc, ctrls, sc.schedule(), sc.duration,
                hover_state(0.0, 0.0, sc.height), kinds=list(ctrls), options=opts, truth=truth,
                plant_options=plant_options, progress=progress, axis_state=8,
                summarise=summarise)


# ============================================================================ ground effect


@dataclass(frozen=True)
class GroundEffectScenario:
    """Companion paper Fig. 1: out of ground effect, down to 3 cm clearance, back up.

    Attributes
    ----------
    high : float
        Hover height out of ground effect [m] (1 m: the simulator's ground effect is
        +0.04 % there).
    low : float
        Low set point [m]: 0.16 puts the landing gear 3 cm above the ground and the
        rotor plane at 0.19 m (simulator geometry, the facts' numbers).
    t_down : float
        Time the low set point is commanded [s].
    hold : float
        Time at the low set point [s].
    after : float
        Time back at ``high`` [s].
    seed : int
        Noise seed.
    smooth : float
        Length of the trailing moving average applied to β7 before timing it [s]
        (the raw estimate carries the EKF's noise).
    duration : float or None
        Length of the run [s]; default ``t_down + hold + after``. A shorter run cuts
        the manoeuvre (the timing of the fall back is then not measured).
    """

    high: float = 1.0
    low: float = 0.16
    t_down: float = 5.0
    hold: float = 10.0
    after: float = 10.0
    seed: int = 0
    smooth: float = 0.5
    duration: float | None = None

    def __post_init__(self) -> None:
        if not self.low < self.high:
            raise ValueError("low must be below high")
        for name in ("t_down", "hold", "after", "smooth"):
            if getattr(self, name) <= 0:
                raise ValueError(f"{name} must be > 0")
        if self.duration is not None and self.duration <= 0:
            raise ValueError("duration must be > 0")

    @property
    def t_up(self) -> float:
        """Time ``high`` is commanded again [s]."""
        return self.t_down + self.hold

    def run_length(self) -> float:
        """Length of the run [s]."""
        if self.duration is not None:
            return float(self.duration)
        return self.t_down + self.hold + self.after

    def schedule(self) -> SetpointSchedule:
        """high → low → high."""
        return SetpointSchedule(np.array([0.0, self.t_down, self.t_up]),
                                np.array([[0.0, 0.0, self.high], [0.0, 0.0, self.low],
                                          [0.0, 0.0, self.high]]))


def _trailing_mean(x: np.ndarray, n: int) -> np.ndarray:
    if n <= 1:
        return x.copy()
    c = np.cumsum(np.insert(x, 0, 0.0))
    out = np.empty_like(x)
    for i in range(x.size):
        j = max(0, i + 1 - n)
        out[i] = (c[i + 1] - c[j]) / (i + 1 - j)
    return out


def ground_effect_summary(runs: Mapping[str, Trajectory], sc: GroundEffectScenario,
                          truth: Any) -> dict[str, Any]:
    """β7 timing of LBMPC and the height error of each controller at the low set point.

    "Entering" ground effect is the first time the true thrust excess reaches half of
    its largest value during the low hold; "leaving" the first time after ``t_up`` it
    is below half again. The rise of β7/B[10,3] [%] is the plateau (mean over the
    second half of the hold) minus the baseline (mean over the 2 s before
    ``t_down``); ``t_rise_90_s`` is the time from entering until the smoothed β7
    first reaches baseline + 90 % of the rise, ``t_fall_90_s`` from leaving until it
    first falls 90 % of the way from the plateau to the level after leaving (the
    mean over the last 2 s of the run; None if the run ends less than 2 s after
    leaving).
    """
    from lbmpc.quadrotor.simulator import ground_effect_factor

    out: dict[str, Any] = {"low_m": sc.low, "high_m": sc.high}
    late_hold = _window(next(iter(runs.values())).t, sc.t_down + sc.hold / 2, sc.t_up)
    for label, traj in runs.items():
        h = traj.x_true[:, 8]
        m = late_hold[: len(traj)]
        out[f"{label}_low_height_mean_m"] = float(np.mean(h[m])) if np.any(m) else None
        out[f"{label}_low_height_error_m"] = (float(np.mean(h[m]) - sc.low)
                                              if np.any(m) else None)
        out[f"{label}_min_height_m"] = float(np.min(h))
        out[f"{label}_plant_status"] = traj.meta.get("plant_status")
    if "lbmpc" not in runs or "beta" not in runs["lbmpc"].info:
        return out
    traj = runs["lbmpc"]
    t = traj.t
    b7 = traj.info["beta"][:, BETA7_INDEX] / B_10_3 * 100.0
    n = max(1, round(sc.smooth / traj.dt))
    b7s = _trailing_mean(b7, n)
    ge = np.array([ground_effect_factor(x + truth.rotor_plane_offset, truth)
                   for x in traj.x_true[:, 8]])
    ge_pct = (ge - 1.0) * 100.0
    base = _window(t, sc.t_down - 2.0, sc.t_down)
    plat = _window(t, sc.t_down + sc.hold / 2, sc.t_up)
    if not np.any(base) or not np.any(plat):
        # A run cut before the second half of the low hold: nothing to time.
        return out
    baseline = float(np.mean(b7[base]))
    plateau = float(np.mean(b7[plat]))
    rise = plateau - baseline
    hold = _window(t, sc.t_down, sc.t_up)
    ge_max = float(np.max(ge_pct[hold])) if np.any(hold) else 0.0
    half = 0.5 * ge_max
    idx_in = np.flatnonzero(hold & (ge_pct >= half))
    t_enter = float(t[idx_in[0]]) if idx_in.size else None
    idx_out = np.flatnonzero((t >= sc.t_up) & (ge_pct < half))
    t_leave = float(t[idx_out[0]]) if idx_out.size else None
    t_rise = t_rise_50 = t_fall = None
    if t_enter is not None and rise > 0:
        hit = np.flatnonzero((t >= sc.t_down) & (b7s >= baseline + 0.9 * rise))
        if hit.size:
            t_rise = max(0.0, float(t[hit[0]]) - t_enter)
        hit = np.flatnonzero((t >= sc.t_down) & (b7s >= baseline + 0.5 * rise))
        if hit.size:
            t_rise_50 = max(0.0, float(t[hit[0]]) - t_enter)
    # Fall back: toward the level β7 settles at after leaving (the mean over the last
    # 2 s), which is the baseline only if the baseline had converged before t_down.
    after_level = float(np.mean(b7[t >= t[-1] - 2.0]))
    drop = plateau - after_level
    if t_leave is not None and drop > 0 and t[-1] - t_leave >= 2.0:
        hit = np.flatnonzero((t >= t_leave) & (b7s <= plateau - 0.9 * drop))
        if hit.size:
            t_fall = float(t[hit[0]]) - t_leave
    out.update({
        "beta7_baseline_pct": baseline,
        "beta7_plateau_pct": plateau,
        "beta7_rise_pct": rise,
        "true_thrust_excess_at_low_pct": float(np.mean(ge_pct[plat])),
        "true_thrust_excess_max_pct": ge_max,
        "t_enter_s": t_enter,
        "t_leave_s": t_leave,
        "t_rise_50_s": t_rise_50,
        "t_rise_90_s": t_rise,
        "t_fall_90_s": t_fall,
        "beta7_after_pct": after_level,
    })
    return out


def run_ground_effect_scenario(
    scenario: GroundEffectScenario | None = None,
    controllers: Sequence[str] = MPC_CONTROLLERS,
    *,
    controller_options: Mapping[str, Mapping[str, Any]] | None = None,
    truth: Any = None,
    plant_options: Mapping[str, Any] | None = None,
    progress: ProgressFactory | None = None,
) -> ScenarioResult:
    """Fly the ground-effect manoeuvre with LBMPC and linear MPC.

    Returns
    -------
    ScenarioResult
        ``summary`` is :func:`ground_effect_summary`.
    """
    sc = scenario or GroundEffectScenario()
    return _fly("ground-effect", sc, _make_controllers(controllers, controller_options),
                sc.schedule(), sc.run_length(), hover_state(0.0, 0.0, sc.high),
                kinds=controllers, options=controller_options, truth=truth,
                plant_options=plant_options, progress=progress, axis_state=8,
                summarise=lambda runs, _metrics: ground_effect_summary(
                    runs, sc, _truth_or_default(truth)))


# ============================================================================ hover


@dataclass(frozen=True)
class HoverScenario:
    """A long hover with measurement noise (paper IV-C: about 2 cm RMS per axis).

    Attributes
    ----------
    x1, x2, height : float
        Hover set point [m].
    duration : float
        Length of the run [s].
    warmup : float
        The RMS is taken after this time [s], once the estimator has converged.
    seed : int
        Noise seed.
    """

    x1: float = 0.0
    x2: float = 0.0
    height: float = 1.0
    duration: float = 60.0
    warmup: float = 5.0
    seed: int = 0

    def __post_init__(self) -> None:
        if not 0 <= self.warmup < self.duration:
            raise ValueError("warmup must lie in [0, duration)")

    def setpoint(self) -> tuple[float, float, float]:
        """The hover set point."""
        return (self.x1, self.x2, self.height)


def hover_summary(runs: Mapping[str, Trajectory], sc: HoverScenario) -> dict[str, Any]:
    """RMS error, mean offset and standard deviation per axis after the warm-up."""
    out: dict[str, Any] = {"warmup_s": sc.warmup}
    for label, traj in runs.items():
        m = traj.t >= sc.warmup - 1e-9
        err = traj.x_true[m][:, [0, 4, 8]] - traj.setpoint[m]
        axes = ("x1", "x2", "x3")
        nan = float("nan")  # a flight that ended within the warm-up has nothing to measure
        out[label] = {
            "rms_error_m": {a: float(np.sqrt(np.mean(err[:, i] ** 2))) if len(err) else nan
                            for i, a in enumerate(axes)},
            "mean_error_m": {a: float(np.mean(err[:, i])) if len(err) else nan
                             for i, a in enumerate(axes)},
            "std_m": {a: float(np.std(err[:, i])) if len(err) else nan for i, a in enumerate(axes)},
            "plant_status": traj.meta.get("plant_status"),
        }
    return out


def run_hover_scenario(
    scenario: HoverScenario | None = None,
    controllers: Sequence[str] = MPC_CONTROLLERS,
    *,
    controller_options: Mapping[str, Mapping[str, Any]] | None = None,
    truth: Any = None,
    plant_options: Mapping[str, Any] | None = None,
    progress: ProgressFactory | None = None,
) -> ScenarioResult:
    """Fly a long hover with each controller.

    Returns
    -------
    ScenarioResult
        ``summary`` is :func:`hover_summary`.
    """
    sc = scenario or HoverScenario()
    return _fly("hover", sc, _make_controllers(controllers, controller_options),
                SetpointSchedule.constant(sc.setpoint()), sc.duration,
                hover_state(*sc.setpoint()), kinds=controllers, options=controller_options,
                truth=truth, plant_options=plant_options, progress=progress, axis_state=0,
                summarise=lambda runs, _metrics: hover_summary(runs, sc))

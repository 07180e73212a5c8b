"""Was a flight safe and did its controller work? Measured from the trajectory.

:func:`flight_health` reads a :class:`~lbmpc.simulation.closed_loop.Trajectory`: how the plant's
run ended, the samples of the true state outside X (the final state after the last
command included: a run that ends on the ground ends outside X), the steps the
controller spent in each fallback, and what the estimator rejected. :meth:`FlightHealth.problems`
turns it into one-line reasons against :class:`HealthLimits`; the commands exit non-zero
when there is one.

Examples
--------
>>> import numpy as np
>>> from lbmpc.simulation.closed_loop import Trajectory
>>> t = np.arange(4) * 0.1
>>> traj = Trajectory(t=t, x_true=np.zeros((4, 1)), y=np.zeros((4, 1)), x_hat=np.zeros((4, 1)),
...                   u=np.zeros((4, 1)), setpoint=np.zeros((4, 1)),
...                   info={"status": np.array(["optimal", "fallback_feedback", "optimal",
...                                             "optimal"])},
...                   meta={"plant_status": "ok", "steps_requested": 4, "x_final": [0.0]})
>>> h = flight_health(traj, [-1.0], [1.0], controller="mine")
>>> h.n_fallback, h.fallback_share
(1, 0.25)
>>> h.problems(HealthLimits(max_fallback_share=0.1))
['mine: 25.0 % of the steps in fallback (1 of 4: fallback_feedback 1), more than the 10.0 % allowed']
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lbmpc._validation import as_vector
from lbmpc.simulation.closed_loop import Trajectory

__all__ = ["DEFAULT_MAX_FALLBACK_SHARE", "FALLBACK_PREFIX", "FlightHealth", "HealthLimits",
           "flight_health"]

#: Controller statuses (``info["status"]``) that count as fallback steps: the step's
#: command did not come from the optimal plan (``fallback_shifted``, ``fallback_recovery``,
#: ``fallback_feedback`` of :class:`lbmpc.mpc.controller.StepStatus`).
FALLBACK_PREFIX = "fallback"

#: Default largest share of a flight's steps in fallback before a command fails: a
#: controller that falls back more than one step in twenty is not the one being tested.
DEFAULT_MAX_FALLBACK_SHARE = 0.05


@dataclass(frozen=True)
class HealthLimits:
    """What a command accepts of a flight.

    Parameters
    ----------
    max_fallback_share : float
        Largest share of the steps in fallback, in [0, 1] (1 accepts any).
    allow_unsafe : bool
        Accept ground contact, an early end and samples outside X (still reported).

    Examples
    --------
    >>> h = FlightHealth("mine", "ground_contact", 3, 4, samples_outside_x=1, max_excess=0.2,
    ...                  worst_state="x3")
    >>> len(h.problems(HealthLimits())), h.problems(HealthLimits(allow_unsafe=True))
    (2, [])
    """

    max_fallback_share: float = DEFAULT_MAX_FALLBACK_SHARE
    allow_unsafe: bool = False

    def __post_init__(self) -> None:
        share = float(self.max_fallback_share)
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"max_fallback_share must be in [0, 1], got {self.max_fallback_share!r}")
        object.__setattr__(self, "max_fallback_share", share)


@dataclass(frozen=True)
class FlightHealth:
    """The safety and controller outcome of one flight.

    Attributes
    ----------
    controller : str
        The flight's label.
    plant_status : str
        ``"ok"`` or why the plant stopped (``"ground_contact"``, ``"out_of_bounds"``,
        ``"non_finite_state"``).
    steps_run, steps_requested : int
        Control periods flown and asked for.
    samples_outside_x : int
        Samples of the true state outside X, the final state included.
    max_excess : float
        Largest excess of a coordinate over its bound of X (in its unit; 0 inside X).
    worst_state : str
        The coordinate of ``max_excess`` (``""`` inside X).
    fallback_steps : dict of str to int
        Steps per fallback status (``fallback_*``: the fallback's reason).
    rejected_steps : int
        Steps in which the estimator left at least one measurement channel out.
    rejected_channels : int
        Channel-samples the estimator left out.
    reinitialisations : int
        Times the estimator restarted from the measurements.
    estimator_failures : int
        Steps in which the estimator failed.

    Examples
    --------
    >>> h = FlightHealth("mine", "ok", 40, 40, samples_outside_x=0, max_excess=0.0,
    ...                  worst_state="", fallback_steps={"fallback_shifted": 1})
    >>> h.completed, h.n_fallback, h.fallback_share, h.problems()
    (True, 1, 0.025, [])
    >>> print(h.summary_line())
    mine: plant ok (40/40 steps), 0 samples outside X, fallback 1 steps (shifted 1),
    estimator rejected 0 channel-samples in 0 steps
    >>> FlightHealth.from_dict(h.to_dict()) == h
    True
    """

    controller: str
    plant_status: str
    steps_run: int
    steps_requested: int
    samples_outside_x: int
    max_excess: float
    worst_state: str
    fallback_steps: Mapping[str, int] = field(default_factory=dict)
    rejected_steps: int = 0
    rejected_channels: int = 0
    reinitialisations: int = 0
    estimator_failures: int = 0

    @property
    def n_fallback(self) -> int:
        """Steps in any fallback."""
        return int(sum(self.fallback_steps.values()))

    @property
    def fallback_share(self) -> float:
        """``n_fallback / steps_run`` (0 for a flight of no step)."""
        return self.n_fallback / self.steps_run if self.steps_run else 0.0

    @property
    def completed(self) -> bool:
        """The plant ran every step asked for."""
        return self.plant_status == "ok" and self.steps_run >= self.steps_requested

    def problems(self, limits: HealthLimits | None = None) -> list[str]:
        """One line per way the flight fails ``limits`` (empty: it passes)."""
        limits = limits if limits is not None else HealthLimits()
        out = []
        if not limits.allow_unsafe:
            if self.plant_status != "ok":
                out.append(f"{self.controller}: the flight ended in {self.plant_status.replace('_', ' ')}"
                           f" after {self.steps_run} of {self.steps_requested} steps")
            elif self.steps_run < self.steps_requested:
                out.append(f"{self.controller}: the flight stopped after {self.steps_run} of "
                           f"{self.steps_requested} steps")
            if self.samples_outside_x:
                out.append(f"{self.controller}: {self.samples_outside_x} samples of the true state "
                           f"outside X (largest excess {self.max_excess:.3g} in {self.worst_state})")
        if self.fallback_share > limits.max_fallback_share:
            reasons = ", ".join(f"{k} {v}" for k, v in sorted(self.fallback_steps.items()) if v)
            out.append(f"{self.controller}: {100 * self.fallback_share:.1f} % of the steps in "
                       f"fallback ({self.n_fallback} of {self.steps_run}: {reasons}), more than "
                       f"the {100 * limits.max_fallback_share:.1f} % allowed")
        return out

    def summary_line(self) -> str:
        """Plant status, outside-X samples, fallbacks by reason, estimator rejections."""
        fb = ", ".join(f"{k.removeprefix('fallback_')} {v}" for k, v in
                       sorted(self.fallback_steps.items()) if v)
        est = f"estimator rejected {self.rejected_channels} channel-samples in {self.rejected_steps} steps"
        if self.reinitialisations:
            est += f", re-initialised {self.reinitialisations}×"
        if self.estimator_failures:
            est += f", failed {self.estimator_failures}×"
        return (f"{self.controller}: plant {self.plant_status} ({self.steps_run}/{self.steps_requested} "
                f"steps), {self.samples_outside_x} samples outside X, fallback {self.n_fallback} steps"
                f"{f' ({fb})' if fb else ''}, {est}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> FlightHealth:
        """The inverse of :meth:`to_dict` (derived counts are recomputed)."""
        names = {f for f in cls.__dataclass_fields__}
        return cls(**{k: v for k, v in data.items() if k in names})

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form, with the derived counts."""
        d = asdict(self)
        d["fallback_steps"] = dict(self.fallback_steps)
        d["n_fallback"] = self.n_fallback
        d["fallback_share"] = self.fallback_share
        d["completed"] = self.completed
        return d


def flight_health(traj: Trajectory, x_lower: ArrayLike, x_upper: ArrayLike, *,
                  controller: str | None = None,
                  state_names: Sequence[str] | None = None) -> FlightHealth:
    """Measure :class:`FlightHealth` of ``traj`` against X = [``x_lower``, ``x_upper``].

    Parameters
    ----------
    traj : Trajectory
        A run of :func:`lbmpc.simulation.closed_loop.run_closed_loop` (``info["status"]`` and
        ``info["estimate_status"]`` are read when the controller reports them).
    x_lower, x_upper : array_like (n,)
        The box X of the true state (``±inf`` for an unbounded coordinate).
    controller : str, optional
        The label (default ``traj.meta["controller"]``).
    state_names : sequence of str, optional
        Names of the state coordinates (default: the trajectory's signal names).

    Returns
    -------
    FlightHealth

    Examples
    --------
    A flight whose last sample and final state leave X = [-1, 1]:

    >>> from lbmpc.simulation.closed_loop import Trajectory
    >>> x = np.array([[0.0], [0.5], [1.2]])
    >>> traj = Trajectory(t=np.arange(3) * 0.1, x_true=x, y=x, x_hat=x, u=np.zeros((3, 1)),
    ...                   setpoint=np.zeros((3, 1)), meta={"x_final": [1.5]})
    >>> h = flight_health(traj, [-1.0], [1.0], controller="mine")
    >>> h.samples_outside_x, h.max_excess, h.worst_state
    (2, 0.5, 'x1')

    """
    n = traj.x_true.shape[1]
    lo = as_vector(x_lower, "x_lower", n)
    hi = as_vector(x_upper, "x_upper", n)
    names = list(state_names) if state_names is not None else list(traj.signals.state)
    xs = traj.x_true
    final = traj.x_final
    if final is not None and final.shape == (n,):
        xs = np.vstack([xs, final]) if xs.size else final[None, :]
    excess = np.maximum(xs - hi, lo - xs) if xs.size else np.zeros((0, n))
    with np.errstate(invalid="ignore"):
        outside = np.any(excess > 0.0, axis=1)
    n_out = int(np.count_nonzero(outside))
    worst, worst_state = 0.0, ""
    if n_out:
        ex = np.where(np.isfinite(excess), excess, -np.inf)
        i, j = np.unravel_index(int(np.argmax(ex)), ex.shape)
        worst, worst_state = float(ex[i, j]), names[j] if j < len(names) else str(j)
    fallback: dict[str, int] = {}
    if "status" in traj.info:
        labels, counts = np.unique(traj.info["status"].astype(str), return_counts=True)
        fallback = {str(k): int(c) for k, c in zip(labels, counts, strict=True)
                    if str(k).startswith(FALLBACK_PREFIX)}
    rej_steps = rej_ch = reinit = failed = 0
    if "estimate_status" in traj.info:
        est = traj.info["estimate_status"].astype(str)
        rej = (est == "rejected") | (est == "reinitialised")
        rej_steps = int(np.count_nonzero(rej))
        reinit = int(np.count_nonzero(est == "reinitialised"))
        failed = int(np.count_nonzero(est == "failed"))
        if "n_rejected_channels" in traj.info:
            rej_ch = int(np.nansum(np.asarray(traj.info["n_rejected_channels"], dtype=float)[rej]))
    meta = traj.meta
    return FlightHealth(
        controller=str(controller if controller is not None else meta.get("controller", "flight")),
        plant_status=str(meta.get("plant_status", "ok")),
        steps_run=len(traj),
        steps_requested=int(meta.get("steps_requested", len(traj))),
        samples_outside_x=n_out,
        max_excess=worst,
        worst_state=worst_state,
        fallback_steps=fallback,
        rejected_steps=rej_steps,
        rejected_channels=rej_ch,
        reinitialisations=reinit,
        estimator_failures=failed,
    )

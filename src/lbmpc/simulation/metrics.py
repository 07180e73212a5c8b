"""Step-response and tracking metrics of closed-loop runs."""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from lbmpc._validation import as_vector

__all__ = [
    "StepMetrics",
    "constraint_violation",
    "rms_error",
    "step_metrics",
    "step_response",
]


@dataclass(frozen=True)
class StepMetrics:
    """Metrics of one step of the set point.

    Attributes
    ----------
    index : int
        Step number in the run (0 = first change of the set point).
    t_start : float
        Time of the set-point change [s].
    start, target : float
        Set point before and after the change [m].
    overshoot_pct : float
        Largest excursion past the target, in percent of the step size (0 if none).
    rise_time : float
        Time from 10 % to 90 % of the step [s]; NaN if 90 % is never reached.
    settling_time : float
        Time after the change until the response stays within 2 % of the step
        size of the target [s]; NaN if it does not settle within the window.
    rms_error : float
        RMS of (response − target) over the window [m].
    """

    index: int
    t_start: float
    start: float
    target: float
    overshoot_pct: float
    rise_time: float
    settling_time: float
    rms_error: float

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form (NaN becomes None)."""
        return {k: (None if isinstance(v, float) and not np.isfinite(v) else v)
                for k, v in asdict(self).items()}


def step_response(
    t: ArrayLike,
    response: ArrayLike,
    start: float,
    target: float,
    *,
    index: int = 0,
    band: float = 0.02,
) -> StepMetrics:
    """Metrics of one step from ``start`` to ``target``; ``t[0]`` is the change.

    Parameters
    ----------
    t : array_like (T,)
        Times [s], increasing, starting at the set-point change.
    response : array_like (T,)
        The controlled output over the window.
    start, target : float
        Set point before and after the change.
    index : int
        Step number, stored in the result.
    band : float
        Settling band as a fraction of the step size (default 2 %).
    """
    tv = as_vector(t, "t")
    r = as_vector(response, "response", tv.size)
    size = float(target - start)
    if size == 0.0:
        raise ValueError("target must differ from start for a step")
    e = (r - start) / size  # 0 at the start, 1 at the target
    t0 = float(tv[0])
    overshoot = max(0.0, float(np.max(e)) - 1.0) * 100.0

    def first_crossing(level: float) -> float:
        hit = np.flatnonzero(e >= level)
        if hit.size == 0:
            return float("nan")
        j = int(hit[0])
        if j == 0:
            return float(tv[0])
        # Linear interpolation between samples for sub-period resolution.
        frac = (level - e[j - 1]) / (e[j] - e[j - 1])
        return float(tv[j - 1] + frac * (tv[j] - tv[j - 1]))

    rise = first_crossing(0.9) - first_crossing(0.1)
    outside = np.flatnonzero(np.abs(e - 1.0) > band)
    if outside.size == 0:
        settling = 0.0
    elif outside[-1] == e.size - 1:
        settling = float("nan")
    else:
        settling = float(tv[outside[-1] + 1] - t0)
    rms = float(np.sqrt(np.mean((r - target) ** 2)))
    return StepMetrics(index, t0, float(start), float(target), overshoot, rise, settling, rms)


def step_metrics(t: ArrayLike, response: ArrayLike, setpoint: ArrayLike, *,
                 min_window: float = 0.0) -> list[StepMetrics]:
    """Split a run at every change of ``setpoint`` and measure each step.

    Each window runs from one change to the next (or to the end of the run). A last
    window shorter than ``min_window`` [s] (the run was cut, or ended early, before the
    step's hold was over) is left out: its overshoot and settling are not known.
    """
    tv = as_vector(t, "t")
    r = as_vector(response, "response", tv.size)
    s = as_vector(setpoint, "setpoint", tv.size)
    changes = np.flatnonzero(np.diff(s) != 0) + 1
    dt = float(tv[1] - tv[0]) if tv.size > 1 else 0.0
    out: list[StepMetrics] = []
    for k, j in enumerate(changes):
        end = int(changes[k + 1]) if k + 1 < changes.size else tv.size
        if end == tv.size and (end - j) * dt < min_window - 1e-9:
            break
        out.append(step_response(tv[j:end], r[j:end], float(s[j - 1]), float(s[j]), index=k))
    return out


def rms_error(response: ArrayLike, setpoint: ArrayLike) -> float:
    """Root-mean-square tracking error [units of the response]."""
    r = np.asarray(response, dtype=float)
    s = np.asarray(setpoint, dtype=float)
    if r.shape != s.shape:
        raise ValueError(f"setpoint must have shape {r.shape}, got {s.shape}")
    return float(np.sqrt(np.mean((r - s) ** 2)))


def constraint_violation(x: ArrayLike, lower: ArrayLike, upper: ArrayLike) -> tuple[int, float]:
    """Number of samples outside the box ``[lower, upper]`` and the largest violation."""
    xv = np.atleast_2d(np.asarray(x, dtype=float))
    lo = as_vector(lower, "lower", xv.shape[1], finite=False)
    hi = as_vector(upper, "upper", xv.shape[1], finite=False)
    excess = np.maximum(xv - hi, lo - xv)
    worst = float(np.max(excess)) if excess.size else 0.0
    return int(np.count_nonzero(np.any(excess > 0, axis=1))), max(worst, 0.0)

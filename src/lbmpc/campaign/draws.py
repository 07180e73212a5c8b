"""One random draw of a campaign: the vehicle, the wind, the set points and the faults.

:func:`make_draw` is a pure function of the spec and the draw's index: its random
numbers come from ``SeedSequence(spec.seed, spawn_key=(draw_id, stream))``, one stream
per aspect (truth, wind, set points, faults, sensor noise), so a draw does not depend
on which other draws exist, on the order they are flown in or on the worker that flies
them, and adding a fault type does not change the vehicles drawn. Every controller of
the campaign flies the same :class:`Draw` (the paired design).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from lbmpc import quadrotor as quad
from lbmpc.campaign.spec import CampaignSpec, FaultSpec
from lbmpc.quadrotor.faults import (
    MEASUREMENT_FAULTS,
    CommandDelay,
    Dropout,
    Fault,
    FrozenSensor,
    Gust,
    MassChange,
    Outlier,
    ThrustLoss,
    WindField,
    fault_from_dict,
)
from lbmpc.quadrotor.simulator import QuadrotorTruth
from lbmpc.simulation.closed_loop import SetpointSchedule, step_manoeuvre

__all__ = ["STREAMS", "Draw", "make_draw"]

#: Independent random streams of a draw (spawn-key suffixes).
STREAMS: dict[str, int] = {"truth": 0, "wind": 1, "setpoints": 2, "faults": 3, "noise": 4}

#: Share of a gust's peak speed that is vertical.
_GUST_VERTICAL = 0.3
#: Height of the step pattern's hover [m] (the paper's: 1 m).
_STEP_HEIGHT = 1.0


def _rng(spec: CampaignSpec, draw_id: int, stream: str) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(spec.seed,
                                                        spawn_key=(draw_id, STREAMS[stream])))


@dataclass(frozen=True, eq=False)
class Draw:
    """Everything a flight of a campaign depends on, apart from the controller.

    Attributes
    ----------
    draw_id : int
    truth : QuadrotorTruth
        The vehicle.
    wind : WindField
        Mean wind and gusts.
    pattern : str
        The set-point pattern (``random``, ``diagonal``, ``descent``, ``step``).
    schedule : SetpointSchedule
        Set points over time.
    x0 : ndarray (10,)
        Initial true state: at rest at the first set point.
    faults : tuple of Fault
    noise_seed : int
        Seed of the simulator's measurement noise.
    duration : float
        Length of the flight [s].
    """

    draw_id: int
    truth: QuadrotorTruth
    wind: WindField
    pattern: str
    schedule: SetpointSchedule
    x0: np.ndarray
    faults: tuple[Fault, ...]
    noise_seed: int
    duration: float

    @property
    def fault_class(self) -> str:
        """``"none"``, or the kinds of its faults joined by ``+`` (sorted)."""
        kinds = sorted({f.kind for f in self.faults})
        return "+".join(kinds) if kinds else "none"

    @property
    def sensor_fault(self) -> bool:
        """Whether a fault corrupts measurements."""
        return any(f.kind in MEASUREMENT_FAULTS for f in self.faults)

    @property
    def hover_ratio(self) -> float:
        """The largest true hover command during the flight over the thrust limit.

        Out of ground effect (1 m), with the truth's thrust ratio and mass, the final
        thrust loss and a mass increase: above 1 the vehicle cannot hover at all; the
        acceptance criterion counts ground contacts where this is ≤ 0.9.
        """
        t = self.truth
        loss = 1.0
        mass = 1.0
        for f in self.faults:
            if isinstance(f, ThrustLoss):
                loss *= 1.0 - f.fraction
            elif isinstance(f, MassChange):
                mass = max(mass, 1.0 + f.fraction)
        # Out of ground effect and without a saturation check: the ratio may exceed 1
        # (that is what it measures).
        hover = t.mass * mass * t.gravity / (t.thrust_ratio * loss)
        return float(hover / t.thrust_command_max)

    def to_row(self) -> dict[str, Any]:
        """The columns of the store's ``draws`` table."""
        t = self.truth
        return {
            "draw_id": self.draw_id,
            "pattern": self.pattern,
            "fault_class": self.fault_class,
            "sensor_fault": self.sensor_fault,
            "n_faults": len(self.faults),
            "hover_ratio": self.hover_ratio,
            "thrust_ratio": t.thrust_ratio,
            "mass": t.mass,
            "attitude_n0": t.attitude_n0,
            "drag_linear": t.drag_linear,
            "wind_speed": float(math.hypot(*self.wind.mean[:2])),
            "n_gusts": len(self.wind.gusts),
            "min_setpoint_height": float(np.min(self.schedule.values[:, 2])),
            "params_json": _json(self.to_dict()),
        }

    def to_dict(self) -> dict[str, Any]:
        """Everything, JSON-friendly (the store's ``params_json``)."""
        return {
            "draw_id": self.draw_id,
            "truth": dataclasses.asdict(self.truth),
            "wind": self.wind.to_dict(),
            "pattern": self.pattern,
            "schedule": self.schedule.to_dict(),
            "x0": self.x0.tolist(),
            "faults": [f.to_dict() for f in self.faults],
            "noise_seed": self.noise_seed,
            "duration": self.duration,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Draw:
        """Inverse of :meth:`to_dict`."""
        truth = dict(data["truth"])
        truth["attitude_trim"] = tuple(truth["attitude_trim"])
        return cls(
            draw_id=int(data["draw_id"]), truth=QuadrotorTruth(**truth),
            wind=WindField.from_dict(data["wind"]), pattern=str(data["pattern"]),
            schedule=SetpointSchedule(np.asarray(data["schedule"]["times"]),
                                      np.asarray(data["schedule"]["values"])),
            x0=np.asarray(data["x0"], dtype=np.float64),
            faults=tuple(fault_from_dict(f) for f in data["faults"]),
            noise_seed=int(data["noise_seed"]), duration=float(data["duration"]))


def _json(obj: Any) -> str:
    import json

    return json.dumps(obj, sort_keys=True)


# ----------------------------------------------------------------------------- truth


def _draw_truth(spec: CampaignSpec, rng: np.random.Generator) -> QuadrotorTruth:
    ts = spec.truth
    base = QuadrotorTruth.nominal() if ts.base == "nominal" else QuadrotorTruth()
    gain = ts.attitude_gain.sample(rng)
    drag = ts.drag.sample(rng)
    ge = ts.ground_effect.sample(rng)
    trim = (ts.attitude_trim.sample(rng), ts.attitude_trim.sample(rng))
    return dataclasses.replace(
        base,
        thrust_ratio=base.thrust_ratio * ts.thrust_ratio.sample(rng),
        attitude_n0=base.attitude_n0 * gain,
        attitude_d1=base.attitude_d1 * gain,
        attitude_d0=base.attitude_d0 * gain,
        mass=base.mass * ts.mass.sample(rng),
        drag_linear=base.drag_linear * drag,
        drag_quadratic=base.drag_quadratic * drag,
        ground_effect_ref_factor=1.0 + (base.ground_effect_ref_factor - 1.0) * ge,
        attitude_trim=trim,
    )


def _draw_wind(spec: CampaignSpec, rng: np.random.Generator) -> WindField:
    ws = spec.wind
    speed = ws.mean_speed.sample(rng)
    heading = rng.uniform(0.0, 2.0 * math.pi)
    mean = (speed * math.cos(heading), speed * math.sin(heading), 0.0)
    gusts = []
    t = 0.0
    while ws.gust_rate > 0:
        t += float(rng.exponential(1.0 / ws.gust_rate))
        if t >= spec.duration:
            break
        g = ws.gust_speed.sample(rng)
        az = rng.uniform(0.0, 2.0 * math.pi)
        vert = _GUST_VERTICAL * g * float(rng.choice((-1.0, 1.0)))
        horiz = math.sqrt(max(g * g - vert * vert, 0.0))
        gusts.append(Gust(t, max(ws.gust_duration.sample(rng), 0.01),
                          (horiz * math.cos(az), horiz * math.sin(az), vert)))
    return WindField(mean, tuple(gusts))


# ----------------------------------------------------------------------------- set points


def _box(margin: float) -> tuple[np.ndarray, np.ndarray]:
    """The set-point box: X's positions with ``margin`` kept from the walls."""
    lo = np.array([quad.X_LOWER[0], quad.X_LOWER[4], quad.X_LOWER[8]]) + margin
    hi = np.array([quad.X_UPPER[0], quad.X_UPPER[4], quad.X_UPPER[8]]) - margin
    return lo, hi


def _draw_setpoints(spec: CampaignSpec, rng: np.random.Generator) -> tuple[str, SetpointSchedule]:
    sp = spec.setpoints
    names = [p for p, _ in sp.patterns]
    w = np.array([v for _, v in sp.patterns])
    pattern = names[int(rng.choice(len(names), p=w / w.sum()))]
    lo, hi = _box(sp.margin)
    if pattern == "step":
        hold = 3.5
        repeats = max(1, int(spec.duration // (2 * hold)))
        return pattern, step_manoeuvre(-1.0, 1.0, _STEP_HEIGHT, hold, repeats, settle=2.0)
    points: list[np.ndarray] = []
    if pattern == "diagonal":
        # Corner to opposite corner, high to low (or low to high): the largest moves in X.
        signs = rng.choice((-1.0, 1.0), size=2)
        a = np.array([signs[0] * hi[0], signs[1] * hi[1]])
        high = rng.uniform(0.75 * hi[2], hi[2])
        low = sp.low_height.sample(rng)
        first, second = (high, low) if rng.random() < 0.75 else (low, high)
        points = [np.r_[a, first], np.r_[-a, second]]
        if rng.random() < 0.5:
            points.append(np.r_[a, first])
    else:
        n = int(sp.segments.sample(rng))
        points = [rng.uniform(lo, hi)]
        for k in range(n):
            p = rng.uniform(lo, hi)
            if pattern == "descent" and k % 2 == 0:
                p[2] = sp.low_height.sample(rng)
            elif pattern == "descent":
                p[2] = rng.uniform(0.5 * (lo[2] + hi[2]), hi[2])
            points.append(p)
        if pattern == "descent":
            points[0][2] = rng.uniform(0.5 * (lo[2] + hi[2]), hi[2])
    times = [0.0]
    t = 2.0  # hover at the first point, then the changes
    for _ in points[1:]:
        times.append(t)
        t += sp.hold.sample(rng)
    pts = np.clip(np.array(points), np.array([lo[0], lo[1], 0.15]), hi)
    keep = np.array(times) < spec.duration
    return pattern, SetpointSchedule(np.array(times)[keep], pts[keep])


# ----------------------------------------------------------------------------- faults


def _draw_faults(spec: CampaignSpec, rng: np.random.Generator) -> tuple[Fault, ...]:
    out: list[Fault] = []
    for fs in spec.faults:
        # Every fault type draws the same amount of randomness whether it happens or
        # not, so one type's probability does not change the others' draws.
        happens = rng.random() < fs.probability
        start = float(rng.uniform(*fs.window))
        fault = _make_fault(fs, start, rng)
        if happens:
            out.append(fault)
    return tuple(out)


def _make_fault(fs: FaultSpec, start: float, rng: np.random.Generator) -> Fault:
    p = fs.params
    n_out = len(quad.OUTPUT_STATES)
    if fs.kind == "dropout":
        return Dropout(start, p["duration"].sample(rng))
    if fs.kind == "frozen":
        return FrozenSensor(start, p["duration"].sample(rng))
    if fs.kind == "outlier":
        size = p["size"].sample(rng) * float(rng.choice((-1.0, 1.0)))
        return Outlier(start, int(rng.integers(n_out)), size)
    if fs.kind == "thrust_loss":
        frac = p["fraction"].sample(rng)
        ramp_draw = rng.random()
        ramp = p["ramp"].sample(rng)
        return ThrustLoss(start, frac, ramp if ramp_draw < p["ramp_probability"] else 0.0)
    if fs.kind == "mass_change":
        return MassChange(start, p["fraction"].sample(rng))
    if fs.kind == "delay":
        return CommandDelay(int(p["samples"].sample(rng)), start=0.0)
    raise ValueError(f"unknown fault kind {fs.kind!r}")


# ----------------------------------------------------------------------------- the draw


def make_draw(spec: CampaignSpec, draw_id: int) -> Draw:
    """Draw number ``draw_id`` of the campaign (deterministic; see the module docstring)."""
    if not 0 <= int(draw_id) < spec.draws:
        raise ValueError(f"draw_id must be in [0, {spec.draws}), got {draw_id}")
    draw_id = int(draw_id)
    truth = _draw_truth(spec, _rng(spec, draw_id, "truth"))
    wind = _draw_wind(spec, _rng(spec, draw_id, "wind"))
    pattern, schedule = _draw_setpoints(spec, _rng(spec, draw_id, "setpoints"))
    faults = _draw_faults(spec, _rng(spec, draw_id, "faults"))
    noise_seed = int(_rng(spec, draw_id, "noise").integers(2**63 - 1))
    first = schedule.values[0]
    x0 = np.zeros(10)
    x0[[0, 4, 8]] = first
    # A vehicle that cannot hover at all is still a valid draw (it is counted apart).
    return Draw(draw_id, truth, wind, pattern, schedule, x0, faults, noise_seed, spec.duration)

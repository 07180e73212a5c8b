"""Fault injection: a plant wrapper that corrupts measurements, delays commands and
changes the physics mid-flight, and a wind field with gusts.

:class:`FaultyPlant` wraps any plant of the :class:`lbmpc.simulation.closed_loop.Plant` protocol
(``reset``, ``step``, ``state``, ``done``, ``status``, ``dt``) and applies a list of
faults at their times. It never reaches into the plant's private state: measurement
and command faults act on what goes in and out of ``step``; physical faults use the
plant's public hooks (for :class:`lbmpc.quadrotor.simulator.QuadrotorSimulator`:
``thrust_scale`` and ``set_truth``).

=====================  ==============================================================
fault                  what it does
=====================  ==============================================================
:class:`Dropout`       the chosen channels read NaN (no measurement) for a while
:class:`Outlier`       one sample of one channel is off by ``size``
:class:`FrozenSensor`  the chosen channels repeat their last value for a while
:class:`CommandDelay`  the command reaches the plant ``samples`` periods late
:class:`ThrustLoss`    the thrust falls by ``fraction``, at once or as a ramp
:class:`MassChange`    the mass changes by ``fraction`` (a payload, a lost part)
=====================  ==============================================================

Times are in seconds from ``reset``. Step ``i`` of the wrapper applies the command
over ``[i dt, (i+1) dt)``; physical faults active at ``i dt`` act in that period, and
measurement faults act on the measurement taken at its end, ``(i+1) dt`` (the
measurement of ``reset`` is time 0). Every fault is a frozen dataclass with
``to_dict`` and :func:`fault_from_dict` for storage.

Examples
--------
>>> from lbmpc.quadrotor.simulator import QuadrotorSimulator
>>> plant = FaultyPlant(QuadrotorSimulator(seed=0), [Outlier(time=0.05, channel=4, size=1.0)])
>>> y0 = plant.reset()
>>> y1 = plant.step([0.0, 0.0, 13.6])
>>> y2 = plant.step([0.0, 0.0, 13.6])   # measured at 0.05 s: height off by 1 m
>>> bool(y2[4] > 1.9)
True
"""

from __future__ import annotations

import copy
import dataclasses
import math
from collections import deque
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, ClassVar, TypeGuard

import numpy as np
from numpy.typing import ArrayLike

from lbmpc._validation import FloatArray, as_vector, check_positive

__all__ = [
    "FAULT_KINDS",
    "MEASUREMENT_FAULTS",
    "CommandDelay",
    "Dropout",
    "Fault",
    "FaultyPlant",
    "FrozenSensor",
    "Gust",
    "MassChange",
    "Outlier",
    "ThrustLoss",
    "WindField",
    "fault_from_dict",
]


def _time(value: float, name: str) -> float:
    return check_positive(value, name, strict=False)


def _channels(value: Sequence[int] | None, name: str) -> tuple[int, ...] | None:
    if value is None:
        return None
    out = tuple(int(c) for c in value)
    if not out or any(c < 0 for c in out) or len(set(out)) != len(out):
        raise ValueError(f"{name} must be distinct non-negative channel indices, got {value!r}")
    return out


class Fault:
    """Base of the faults: a ``kind`` name, ``to_dict`` and the hooks the wrapper calls.

    ``measure(t, y, last)`` corrupts the measurement taken at time ``t`` (``last`` is
    the previous *delivered* measurement); ``actuate(t, plant)`` changes the physics
    for the period starting at ``t``. Both are no-ops unless overridden.
    """

    kind: ClassVar[str] = ""

    def measure(self, t: float, y: FloatArray, last: FloatArray | None) -> None:
        """Corrupt ``y`` (in place) if this fault acts at ``t``."""

    def actuate(self, t: float, plant: Any) -> None:
        """Change the plant's physics for the period that starts at ``t``."""

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form, with ``kind`` (see :func:`fault_from_dict`)."""
        out: dict[str, Any] = {"kind": self.kind}
        for f in dataclasses.fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    @property
    def is_sensor_fault(self) -> bool:
        """Whether it corrupts measurements (not the vehicle or its commands)."""
        return self.kind in MEASUREMENT_FAULTS


@dataclass(frozen=True)
class _ChannelWindow(Fault):
    """A measurement fault on some channels during ``[start, start + duration)``."""

    start: float
    duration: float
    channels: tuple[int, ...] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _time(self.start, "start"))
        object.__setattr__(self, "duration", check_positive(self.duration, "duration"))
        object.__setattr__(self, "channels", _channels(self.channels, "channels"))

    def _active(self, t: float) -> bool:
        """Whether the sample taken at ``t`` lies in the window (1 ns of tolerance)."""
        return self.start - 1e-9 <= t < self.start + self.duration - 1e-9


@dataclass(frozen=True)
class Dropout(_ChannelWindow):
    """The channels read NaN (no measurement) during ``[start, start + duration)``.

    Parameters
    ----------
    start, duration : float
        Seconds.
    channels : sequence of int, optional
        Output channels (default: all, e.g. the motion capture loses the vehicle).
    """

    kind: ClassVar[str] = "dropout"

    def measure(self, t: float, y: FloatArray, last: FloatArray | None) -> None:
        if self._active(t):
            if self.channels is None:
                y[:] = np.nan
            else:
                y[list(self.channels)] = np.nan


@dataclass(frozen=True)
class Outlier(Fault):
    """One sample of one channel is off by ``size`` (units of the channel).

    Parameters
    ----------
    time : float
        Time of the corrupted sample [s] (the measurement taken nearest to it).
    channel : int
        Output channel.
    size : float
        Added to the measurement (signed).
    """

    kind: ClassVar[str] = "outlier"
    time: float
    channel: int
    size: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "time", _time(self.time, "time"))
        if int(self.channel) < 0:
            raise ValueError(f"channel must be >= 0, got {self.channel!r}")
        object.__setattr__(self, "channel", int(self.channel))
        if not math.isfinite(float(self.size)):
            raise ValueError(f"size must be finite, got {self.size!r}")
        object.__setattr__(self, "size", float(self.size))

    def measure(self, t: float, y: FloatArray, last: FloatArray | None) -> None:
        # The sample whose time is nearest: within half a period (12.5 ms at 40 Hz).
        if abs(t - self.time) < 0.0125 - 1e-9:
            y[self.channel] += self.size


@dataclass(frozen=True)
class FrozenSensor(_ChannelWindow):
    """The channels repeat the last delivered value during ``[start, start + duration)``.

    Parameters
    ----------
    start, duration : float
        Seconds.
    channels : sequence of int, optional
        Output channels (default: all: the pose stream repeats its last frame).
    """

    kind: ClassVar[str] = "frozen"

    def measure(self, t: float, y: FloatArray, last: FloatArray | None) -> None:
        if last is None or not self._active(t):
            return
        if self.channels is None:
            y[:] = last
        else:
            idx = list(self.channels)
            y[idx] = last[idx]


@dataclass(frozen=True)
class CommandDelay(Fault):
    """From ``start`` on, every command reaches the plant ``samples`` periods late.

    Until the delay line has filled, the last command applied before ``start`` is held.

    Parameters
    ----------
    samples : int
        Extra delay in control periods (≥ 1).
    start : float, default 0
        Seconds.
    """

    kind: ClassVar[str] = "delay"
    samples: int
    start: float = 0.0

    def __post_init__(self) -> None:
        if isinstance(self.samples, bool) or int(self.samples) < 1:
            raise ValueError(f"samples must be an integer >= 1, got {self.samples!r}")
        object.__setattr__(self, "samples", int(self.samples))
        object.__setattr__(self, "start", _time(self.start, "start"))


@dataclass(frozen=True)
class ThrustLoss(Fault):
    """The thrust falls by ``fraction`` from ``start`` on (a damaged propeller, a sagging battery).

    With ``ramp > 0`` the loss grows linearly over ``ramp`` seconds (battery sag);
    otherwise it is a step. Acts through the plant's ``thrust_scale`` (multiplied, so
    several losses compound).

    Parameters
    ----------
    start : float
        Seconds.
    fraction : float
        Final loss, in [0, 1).
    ramp : float, default 0
        Duration of the ramp [s].
    """

    kind: ClassVar[str] = "thrust_loss"
    start: float
    fraction: float
    ramp: float = 0.0

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _time(self.start, "start"))
        f = float(self.fraction)
        if not 0.0 <= f < 1.0:
            raise ValueError(f"fraction must lie in [0, 1), got {self.fraction!r}")
        object.__setattr__(self, "fraction", f)
        object.__setattr__(self, "ramp", _time(self.ramp, "ramp"))

    def scale_at(self, t: float) -> float:
        """The thrust factor this fault gives at time ``t`` (1 before ``start``)."""
        if t < self.start - 1e-9:
            return 1.0
        if self.ramp > 0.0:
            return 1.0 - self.fraction * min(1.0, (t - self.start) / self.ramp)
        return 1.0 - self.fraction


@dataclass(frozen=True)
class MassChange(Fault):
    """The mass changes by ``fraction`` at ``start`` (picked-up or dropped payload).

    Acts through the plant's ``truth`` and ``set_truth`` (the
    :class:`~lbmpc.quadrotor.simulator.QuadrotorTruth` ``mass`` field).

    Parameters
    ----------
    start : float
        Seconds.
    fraction : float
        Relative change, > −1 (−0.13: 13 % lighter).
    """

    kind: ClassVar[str] = "mass_change"
    start: float
    fraction: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _time(self.start, "start"))
        f = float(self.fraction)
        if not (math.isfinite(f) and f > -1.0):
            raise ValueError(f"fraction must be finite and > -1, got {self.fraction!r}")
        object.__setattr__(self, "fraction", f)


#: Fault classes by ``kind``.
FAULT_KINDS: dict[str, type[Fault]] = {
    cls.kind: cls for cls in (Dropout, Outlier, FrozenSensor, CommandDelay, ThrustLoss,
                              MassChange)
}
#: Kinds that corrupt measurements.
MEASUREMENT_FAULTS: frozenset[str] = frozenset({"dropout", "outlier", "frozen"})


def fault_from_dict(data: Mapping[str, Any]) -> Fault:
    """Rebuild a fault from :meth:`Fault.to_dict`."""
    d = dict(data)
    kind = d.pop("kind", None)
    if kind not in FAULT_KINDS:
        raise ValueError(f"unknown fault kind {kind!r}; known: {', '.join(FAULT_KINDS)}")
    cls = FAULT_KINDS[kind]
    for key in ("channels",):
        if key in d and d[key] is not None:
            d[key] = tuple(d[key])
    return cls(**d)


#: Margin [s] by which :func:`_measure_window` widens a fault's window (the fault's
#: own test, with its 1e-9 s tolerances, decides inside it).
_WINDOW_MARGIN = 1e-6


def _measure_window(f: Fault) -> tuple[float, float]:
    """Times ``[lo, hi)`` outside which ``f.measure`` does nothing (a little wider).

    Known for the library's own measurement faults; the whole time axis for a subclass
    (it may act whenever it likes).
    """
    cls = type(f)
    if "measure" in getattr(f, "__dict__", {}):  # a hook assigned to the instance
        return -math.inf, math.inf
    if (cls is Dropout or cls is FrozenSensor) and isinstance(f, Dropout | FrozenSensor):
        return f.start - _WINDOW_MARGIN, f.start + f.duration + _WINDOW_MARGIN
    if cls is Outlier and isinstance(f, Outlier):
        return f.time - 0.0125 - _WINDOW_MARGIN, f.time + 0.0125 + _WINDOW_MARGIN
    return -math.inf, math.inf


def _measures(f: Fault) -> bool:
    """Whether ``f`` has a measurement hook other than the base class's no-op (also one
    assigned to the instance)."""
    hook = f.measure
    return getattr(hook, "__func__", hook) is not Fault.measure


#: The float64 dtype (a singleton: an identity test is cheaper than ``==``).
_FLOAT64 = np.dtype(np.float64)


def _finite_vector(u: object) -> TypeGuard[FloatArray]:
    """Whether ``u`` is a finite float64 vector, i.e. ``as_vector(u)`` is ``u`` itself
    (Python scalars: cheaper than numpy for a 3-entry command)."""
    return (type(u) is np.ndarray and u.dtype is _FLOAT64 and u.ndim == 1
            and all(map(math.isfinite, u.tolist())))


def _own_copy(y: ArrayLike) -> FloatArray:
    """``np.array(y, dtype=np.float64)``: a float64 copy the wrapper may corrupt in place
    (``ndarray.copy`` for a float64 vector, the plant's usual return, is cheaper)."""
    if type(y) is np.ndarray and y.dtype is _FLOAT64 and y.ndim == 1:
        return y.copy()
    return np.array(y, dtype=np.float64)


class FaultyPlant:
    """A plant with faults injected at their times (a
    :class:`~lbmpc.simulation.closed_loop.Plant`).

    Parameters
    ----------
    plant : Plant
        The plant to wrap. Physical faults need its public hooks: ``thrust_scale``
        (:class:`ThrustLoss`), ``truth`` and ``set_truth`` (:class:`MassChange`).
    faults : sequence of Fault
        Applied in order.

    Notes
    -----
    ``reset`` restores the physics the plant had when the wrapper was built (the
    thrust scale and the truth) before resetting it, so that every run starts from the
    same vehicle. :attr:`applied_command` is what reached the plant in the last step
    (different from the command given when delayed).
    """

    def __init__(self, plant: Any, faults: Sequence[Fault] = ()) -> None:
        for f in faults:
            if not isinstance(f, Fault):
                raise TypeError(f"faults must be Fault objects, got {type(f).__name__}")
        self.plant = plant
        self.faults = tuple(faults)
        self.dt = float(plant.dt)
        self._measuring = tuple(f for f in self.faults if f.kind in MEASUREMENT_FAULTS)
        self._losses = tuple(f for f in self.faults if isinstance(f, ThrustLoss))
        self._masses = tuple(f for f in self.faults if isinstance(f, MassChange))
        self._delays = tuple(f for f in self.faults if isinstance(f, CommandDelay))
        if (self._losses and not hasattr(plant, "thrust_scale")) or (
                self._masses and not hasattr(plant, "set_truth")):
            raise TypeError(f"{type(plant).__name__} has no thrust_scale / set_truth hook for "
                            "the physical faults")
        self._scale0 = float(getattr(plant, "thrust_scale", 1.0))
        self._truth0 = getattr(plant, "truth", None)
        self._mass_done: set[int] = set()
        self._queue: deque[FloatArray] = deque()
        self._i = 0
        self._last_y: FloatArray | None = None
        self.applied_command: FloatArray | None = None
        # What lets step() skip the hooks that cannot act at t (the faults themselves still
        # decide, with their exact tests, whenever they might act): the measurement faults
        # with the times they can act in, whether one needs the last delivered measurement,
        # and the first times the delays, the thrust losses and the mass changes act from.
        self._windows = tuple((f, *_measure_window(f)) for f in self._measuring
                              if _measures(f))
        self._keep_last = any(type(f) not in (Dropout, Outlier) for f, _, _ in self._windows)
        self._delay_from = min((f.start - 1e-9 for f in self._delays), default=math.inf)
        self._delay_all = max((f.start - 1e-9 for f in self._delays), default=math.inf)
        self._delay_max = max((f.samples for f in self._delays), default=0)
        self._loss_from = min((f.start - 1e-9 for f in self._losses), default=math.inf)
        self._mass_next = self._next_mass_change()

    def __copy__(self) -> FaultyPlant:
        """``copy.copy``: an independent wrapper around ``copy.copy(plant)``: stepping one
        neither steps the other's plant nor moves its delay line or its faults' progress
        (the faults themselves are frozen and shared)."""
        new = object.__new__(type(self))
        new.__dict__.update(self.__dict__)
        new.plant = copy.copy(self.plant)
        new._mass_done = set(self._mass_done)
        new._queue = deque(q.copy() for q in self._queue)
        new._last_y = None if self._last_y is None else self._last_y.copy()
        if self.applied_command is not None:
            new.applied_command = np.array(self.applied_command, copy=True)
        return new

    # -- the protocol -----------------------------------------------------------
    @property
    def state(self) -> FloatArray:
        """The plant's true state."""
        s = self.plant.state
        return s if type(s) is np.ndarray else np.asarray(s)  # read every period

    @property
    def done(self) -> bool:
        """Whether the plant's run has ended."""
        return bool(self.plant.done)

    @property
    def status(self) -> Any:
        """The plant's status."""
        return self.plant.status

    @property
    def time(self) -> float:
        """Seconds since reset."""
        return self._i * self.dt

    def reset(self, x0: ArrayLike | None = None, *, seed: int | None = None) -> FloatArray:
        """Restore the original physics, reset the plant and return the first measurement."""
        if self._losses:
            self.plant.thrust_scale = self._scale0
        if self._masses and self._truth0 is not None:
            self.plant.set_truth(self._truth0)
        self._mass_done = set()
        self._mass_next = self._next_mass_change()
        self._queue = deque()
        self._i = 0
        y = _own_copy(self.plant.reset(x0, seed=seed))
        return self._deliver(0.0, y)

    def step(self, u: ArrayLike) -> FloatArray:
        """Apply the faults of this period, step the plant, corrupt its measurement."""
        t = self._i * self.dt
        uv = u if _finite_vector(u) else as_vector(u, "u", None)
        applied = self._delayed(t, uv) if self._delays else uv
        if self._losses:
            scale = self._scale0
            if t >= self._loss_from:  # before, every loss gives 1
                for loss in self._losses:
                    scale *= loss.scale_at(t)
            if self.plant.thrust_scale != scale:  # the same value needs no write
                self.plant.thrust_scale = scale
        if t >= self._mass_next:
            for k, change in enumerate(self._masses):
                if k not in self._mass_done and t >= change.start - 1e-9:
                    base = self.plant.truth
                    self.plant.set_truth(dataclasses.replace(
                        base, mass=base.mass * (1.0 + change.fraction)))
                    self._mass_done.add(k)
            self._mass_next = self._next_mass_change()
        self.applied_command = applied
        y = _own_copy(self.plant.step(applied))
        self._i += 1
        if not self._windows:  # no measurement fault (nor a last value to keep, then)
            return y
        return self._deliver(self._i * self.dt, y)

    def _next_mass_change(self) -> float:
        """The earliest time a mass change not yet applied acts from (inf if none)."""
        return min((f.start - 1e-9 for k, f in enumerate(self._masses) if k not in self._mass_done),
                   default=math.inf)

    def _delayed(self, t: float, u: FloatArray) -> FloatArray:
        if not self._delays:
            return u
        if t < self._delay_from:
            n = 0
        elif t >= self._delay_all:  # every delay has started
            n = self._delay_max
        else:
            n = max((f.samples for f in self._delays if t >= f.start - 1e-9), default=0)
        if n == 0:
            self._queue.clear()
            self._queue.append(u.copy())
            return u
        self._queue.append(u.copy())
        while len(self._queue) > n + 1:
            self._queue.popleft()
        # Before the line is full, the oldest entry (the last command before the delay).
        return self._queue[0].copy()

    def _deliver(self, t: float, y: FloatArray) -> FloatArray:
        last = self._last_y
        for f, lo, hi in self._windows:
            if lo <= t < hi:
                f.measure(t, y, last)
        if self._keep_last:  # only a frozen sensor (or an unknown fault) repeats it
            self._last_y = y.copy()
        return y

    def __repr__(self) -> str:
        kinds = ", ".join(f.kind for f in self.faults) or "none"
        return f"FaultyPlant({type(self.plant).__name__}, faults: {kinds})"


# ----------------------------------------------------------------------------- wind


@dataclass(frozen=True)
class Gust:
    """A discrete "1 − cos" gust (the standard discrete-gust shape of MIL-F-8785C).

    ``v(t) = amplitude · (1 − cos(2π (t − start)/duration)) / 2`` on
    ``[start, start + duration]``, 0 elsewhere.

    Parameters
    ----------
    start, duration : float
        Seconds.
    amplitude : array_like (3,)
        Peak wind velocity of the gust [m/s] (world frame).
    """

    start: float
    duration: float
    amplitude: tuple[float, float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "start", _time(self.start, "start"))
        object.__setattr__(self, "duration", check_positive(self.duration, "duration"))
        a = as_vector(self.amplitude, "amplitude", 3)
        object.__setattr__(self, "amplitude", (float(a[0]), float(a[1]), float(a[2])))


@dataclass(frozen=True)
class WindField:
    """Mean wind plus discrete gusts, vectorised (a simulator ``SampledVectorInput``).

    Parameters
    ----------
    mean : array_like (3,), default (0, 0, 0)
        Steady wind [m/s].
    gusts : sequence of Gust
    """

    mean: tuple[float, float, float] = (0.0, 0.0, 0.0)
    gusts: tuple[Gust, ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        m = as_vector(self.mean, "mean", 3)
        object.__setattr__(self, "mean", (float(m[0]), float(m[1]), float(m[2])))
        gusts = tuple(self.gusts)
        for i, g in enumerate(gusts):
            if not isinstance(g, Gust):
                raise TypeError(f"gusts[{i}] must be a Gust(start, duration, amplitude), got "
                                f"{type(g).__name__} {g!r}")
        object.__setattr__(self, "gusts", gusts)

    def sample(self, times: FloatArray) -> FloatArray:
        """Wind at ``times`` [s], shape (len(times), 3).

        :class:`~lbmpc.quadrotor.simulator.QuadrotorSimulator` does not call it: its
        compiled step evaluates a ``WindField`` with this arithmetic, in this order, so
        that the rows are the same floats (tests/test_faults.py holds the two equal; a
        change here needs the same change there).
        """
        t = np.asarray(times, dtype=np.float64)
        out = np.empty((t.size, 3))
        out[:] = self.mean
        if not self.gusts or t.size == 0:
            return out
        # The simulator asks for a few substeps per period: skip the inactive gusts
        # with two scalar comparisons (most of them, most of the time).
        t_lo, t_hi = float(t.min()), float(t.max())
        for g in self.gusts:
            if t_hi < g.start or t_lo > g.start + g.duration:
                continue
            phase = (t - g.start) / g.duration
            on = (phase >= 0.0) & (phase <= 1.0)
            if np.any(on):
                shape = 0.5 * (1.0 - np.cos(2.0 * np.pi * phase[on]))
                out[on] += shape[:, None] * np.asarray(g.amplitude)[None, :]
        return out

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form."""
        return {"mean": list(self.mean),
                "gusts": [{"start": g.start, "duration": g.duration,
                           "amplitude": list(g.amplitude)} for g in self.gusts]}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> WindField:
        """Inverse of :meth:`to_dict`."""
        return cls(tuple(data.get("mean", (0.0, 0.0, 0.0))),
                   tuple(Gust(g["start"], g["duration"], tuple(g["amplitude"]))
                         for g in data.get("gusts", ())))

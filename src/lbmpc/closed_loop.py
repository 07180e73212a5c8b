"""Closed-loop runs: plant + controller (with its estimator) + set-point schedule.

:func:`run_closed_loop` flies a controller on a plant for a given duration and
returns a :class:`Trajectory`, which saves to and loads from CSV and NPZ.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from lbmpc._validation import FloatArray, as_array, as_vector, check_positive, frozen_array
from lbmpc.control import Controller

__all__ = [
    "Plant",
    "SetpointSchedule",
    "Trajectory",
    "flatten_info",
    "run_closed_loop",
    "status_name",
    "step_manoeuvre",
]


class Plant(Protocol):
    """What the runner needs of a plant (e.g. :class:`lbmpc.simulator.QuadrotorSimulator`)."""

    dt: float

    def reset(self, x0: ArrayLike | None = None, *, seed: int | None = None) -> FloatArray:
        """Start a run and return the first measurement."""
        ...

    def step(self, u: ArrayLike) -> FloatArray:
        """Apply ``u`` for one period and return the next measurement."""
        ...

    @property
    def state(self) -> FloatArray:
        """True state in the nominal model's ordering."""
        ...

    @property
    def done(self) -> bool:
        """True once the run has ended (ground contact, out of bounds, non-finite)."""
        ...

    @property
    def status(self) -> Any:
        """The plant's status, an Enum such as :class:`lbmpc.simulator.SimStatus`."""
        ...


def status_name(status: Any) -> str:
    """``"ok"``, ``"ground_contact"``, ... from a status Enum (or any object)."""
    name = getattr(status, "name", None)
    return str(name if name is not None else status).lower()


@dataclass(frozen=True, eq=False)
class SetpointSchedule:
    """Piecewise-constant set point: ``values[i]`` holds from ``times[i]`` on.

    Parameters
    ----------
    times : array_like, shape (k,)
        Switching times in seconds, strictly increasing, ``times[0] == 0``.
    values : array_like, shape (k, q)
        Set point after each switch (for the quadrotor ``(x1, x2, x3)`` in metres).
    """

    times: FloatArray
    values: FloatArray

    def __post_init__(self) -> None:
        t = as_vector(self.times, "times", None)
        v = as_array(self.values, "values", (t.size, None))
        if t.size == 0 or t[0] != 0.0:
            raise ValueError(f"times must start at 0.0, got {t[:1].tolist()}")
        if np.any(np.diff(t) <= 0):
            raise ValueError("times must be strictly increasing")
        object.__setattr__(self, "times", frozen_array(t))
        object.__setattr__(self, "values", frozen_array(v))

    @classmethod
    def constant(cls, value: ArrayLike) -> SetpointSchedule:
        """A schedule that holds ``value`` for ever."""
        return cls(np.zeros(1), np.atleast_2d(np.asarray(value, dtype=float)))

    def at(self, t: float) -> FloatArray:
        """The set point in force at time ``t`` (seconds)."""
        i = int(np.searchsorted(self.times, t + 1e-9, side="right")) - 1
        return np.asarray(self.values[max(i, 0)])

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly form."""
        return {"times": self.times.tolist(), "values": self.values.tolist()}


def step_manoeuvre(
    low: float = -1.0,
    high: float = 1.0,
    height: float = 1.0,
    hold: float = 3.5,
    repeats: int = 4,
    settle: float = 3.0,
    axis: int = 0,
) -> SetpointSchedule:
    """The paper's step experiment (Fig. 1): hover at ``low``, step to ``high`` for ``hold`` s, back.

    Parameters
    ----------
    low, high : float
        The two positions on ``axis`` [m] (paper: −1 m and +1 m).
    height : float
        Height held throughout [m].
    hold : float
        Duration of each half of a step pair [s] (paper: 3.5 s).
    repeats : int
        Number of up-and-down step pairs.
    settle : float
        Initial hover at ``low`` before the first step [s].
    axis : int
        Lateral axis, 0 for x1 or 1 for x2.
    """
    if axis not in (0, 1):
        raise ValueError(f"axis must be 0 or 1, got {axis}")
    if repeats < 1:
        raise ValueError(f"repeats must be >= 1, got {repeats}")
    check_positive(hold, "hold")
    check_positive(settle, "settle")
    times = [0.0]
    values = [[0.0, 0.0, height]]
    values[0][axis] = low
    t = settle
    for _ in range(repeats):
        for target in (high, low):
            v = [0.0, 0.0, height]
            v[axis] = target
            times.append(t)
            values.append(v)
            t += hold
    return SetpointSchedule(np.array(times), np.array(values))


def flatten_info(info: Any) -> dict[str, Any]:
    """Scalars, strings and short vectors of a controller's step info, for logging.

    Fields that are matrices or long vectors (plans, F, H) are left out: the
    trajectory keeps per-step quantities only.
    """
    if info is None:
        return {}
    if dataclasses.is_dataclass(info) and not isinstance(info, type):
        items = {f.name: getattr(info, f.name) for f in dataclasses.fields(info)}
    elif isinstance(info, Mapping):
        items = dict(info)
    else:
        return {}
    out: dict[str, Any] = {}
    for key, value in items.items():
        if isinstance(value, str):
            out[key] = value
        elif hasattr(value, "name") and hasattr(value, "value") and not isinstance(value, np.ndarray):
            out[key] = str(value.name).lower()  # an Enum
        elif isinstance(value, bool | int | float | np.floating | np.integer):
            out[key] = float(value)
        elif isinstance(value, np.ndarray) and value.ndim == 1 and value.size <= 16 and key != "u":
            out[key] = value.astype(float)
    return out


@dataclass
class Trajectory:
    """A closed-loop run, one row per control period.

    Attributes
    ----------
    t : ndarray (T,)
        Time of each period's start [s].
    x_true : ndarray (T, n)
        True plant state at ``t`` (nominal ordering).
    y : ndarray (T, p)
        Measurement received at ``t``.
    x_hat : ndarray (T, n)
        Estimate the controller used at ``t``.
    u : ndarray (T, m)
        Command applied over ``[t, t + dt)``.
    setpoint : ndarray (T, q)
        Set point in force at ``t``.
    info : dict[str, ndarray]
        Per-step controller info (status strings, timings, β, ...).
    meta : dict
        Run description: plant status, controller, seed, schedule, wall time.
    """

    t: FloatArray
    x_true: FloatArray
    y: FloatArray
    x_hat: FloatArray
    u: FloatArray
    setpoint: FloatArray
    info: dict[str, np.ndarray] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    _BLOCKS = ("x_true", "y", "x_hat", "u", "setpoint")

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return float(self.t[1] - self.t[0]) if self.t.size > 1 else float(self.meta.get("dt", 0.0))

    # --- NPZ ---------------------------------------------------------------------------------
    def save_npz(self, path: str | Path) -> Path:
        """Write all arrays and the metadata (as JSON) to ``path``."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        arrays: dict[str, np.ndarray] = {"t": self.t}
        for name in self._BLOCKS:
            arrays[name] = getattr(self, name)
        for key, value in self.info.items():
            arrays[f"info__{key}"] = value
        arrays["meta_json"] = np.array(json.dumps(self.meta, default=str))
        np.savez_compressed(p, **arrays)  # type: ignore[arg-type]
        return p

    @classmethod
    def load_npz(cls, path: str | Path) -> Trajectory:
        """Read a trajectory written by :meth:`save_npz`."""
        with np.load(Path(path), allow_pickle=False) as data:
            info = {k[len("info__") :]: data[k] for k in data.files if k.startswith("info__")}
            meta = json.loads(str(data["meta_json"]))
            blocks = {name: np.asarray(data[name]) for name in cls._BLOCKS}
            return cls(t=np.asarray(data["t"]), info=info, meta=meta, **blocks)

    # --- CSV ---------------------------------------------------------------------------------
    def _columns(self) -> list[tuple[str, np.ndarray]]:
        cols: list[tuple[str, np.ndarray]] = [("t", self.t)]
        for name in self._BLOCKS:
            block = getattr(self, name)
            cols.extend((f"{name}_{j}", block[:, j]) for j in range(block.shape[1]))
        for key, value in self.info.items():
            if value.ndim == 1:
                cols.append((f"info_{key}", value))
            else:
                cols.extend((f"info_{key}_{j}", value[:, j]) for j in range(value.shape[1]))
        return cols

    def save_csv(self, path: str | Path) -> Path:
        """Write one row per step; metadata goes to a ``.json`` file beside it."""
        p = Path(path)
        p.parent.mkdir(parents=True, exist_ok=True)
        cols = self._columns()
        with p.open("w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow([name for name, _ in cols])
            for i in range(len(self)):
                writer.writerow(
                    [v[i] if v.dtype.kind in "US" else repr(float(v[i])) for _, v in cols]
                )
        p.with_suffix(".meta.json").write_text(json.dumps(self.meta, indent=2, default=str))
        return p

    @classmethod
    def load_csv(cls, path: str | Path) -> Trajectory:
        """Read a trajectory written by :meth:`save_csv`."""
        p = Path(path)
        with p.open(newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader)
            rows = list(reader)
        raw = {name: [row[i] for row in rows] for i, name in enumerate(header)}
        meta_path = p.with_suffix(".meta.json")
        meta = json.loads(meta_path.read_text()) if meta_path.exists() else {}

        def block(prefix: str) -> np.ndarray:
            names = [h for h in header if h.startswith(prefix + "_") and h[len(prefix) + 1 :].isdigit()]
            names.sort(key=lambda h: int(h[len(prefix) + 1 :]))
            return np.array([[float(v) for v in raw[h]] for h in names]).T.reshape(len(rows), -1)

        info: dict[str, np.ndarray] = {}
        info_names = [h[len("info_") :] for h in header if h.startswith("info_")]
        groups: dict[str, list[tuple[int, str]]] = {}
        for name in info_names:
            base, _, idx = name.rpartition("_")
            if idx.isdigit() and base:
                groups.setdefault(base, []).append((int(idx), "info_" + name))
            else:
                groups.setdefault(name, []).append((-1, "info_" + name))
        for base, members in groups.items():
            if len(members) == 1 and members[0][0] == -1:
                values = raw[members[0][1]]
                try:
                    info[base] = np.array([float(v) for v in values])
                except ValueError:
                    info[base] = np.array(values)
            else:
                members.sort()
                info[base] = np.array([[float(v) for v in raw[h]] for _, h in members]).T
        return cls(
            t=np.array([float(v) for v in raw["t"]]),
            x_true=block("x_true"),
            y=block("y"),
            x_hat=block("x_hat"),
            u=block("u"),
            setpoint=block("setpoint"),
            info=info,
            meta=meta,
        )


def run_closed_loop(
    plant: Plant,
    controller: Controller,
    schedule: SetpointSchedule,
    duration: float,
    *,
    x0: ArrayLike | None = None,
    seed: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    meta: Mapping[str, Any] | None = None,
) -> Trajectory:
    """Fly ``controller`` on ``plant`` for ``duration`` seconds.

    Each period: read the measurement, ask the controller for a command for the
    set point in force, apply it to the plant. The run stops early when the plant
    stops running (ground contact, out of bounds, non-finite state); the
    trajectory then ends at the last valid period and ``meta["plant_status"]`` says why.

    Parameters
    ----------
    plant : Plant
        The plant (true system).
    controller : Controller
        Any object with ``reset(y0)``, ``step(y, setpoint)`` and ``last``.
    schedule : SetpointSchedule
        Set points over time.
    duration : float
        Length of the run [s].
    x0 : array_like, optional
        Initial true state passed to ``plant.reset``.
    seed : int, optional
        Seed of the plant's noise generator.
    progress : callable(done, total), optional
        Called every period (the CLI draws a progress bar with it).
    meta : mapping, optional
        Extra metadata stored in the trajectory.
    """
    check_positive(duration, "duration")
    dt = float(plant.dt)
    steps = round(duration / dt)
    if steps < 1:  # an empty trajectory has nothing to save, plot or summarise
        raise ValueError(f"duration must be at least one control period ({dt:g} s), "
                         f"got {duration!r}")
    y = plant.reset(x0, seed=seed)
    controller.reset(y)
    n_sp = schedule.values.shape[1]
    ts, xs, ys, xhats, us, sps = [], [], [], [], [], []
    infos: list[dict[str, Any]] = []
    wall0 = time.perf_counter()
    for i in range(steps):
        t = i * dt
        sp = schedule.at(t)
        x_true = np.array(plant.state, dtype=float)
        u = np.asarray(controller.step(y, sp), dtype=float)
        last = controller.last
        info = flatten_info(last)
        x_hat = np.asarray(getattr(last, "x_hat", np.full_like(x_true, np.nan)), dtype=float)
        ts.append(t)
        xs.append(x_true)
        ys.append(np.array(y, dtype=float))
        xhats.append(x_hat)
        us.append(u.copy())
        sps.append(np.array(sp[:n_sp], dtype=float))
        infos.append(info)
        y = plant.step(u)
        if progress is not None:
            progress(i + 1, steps)
        if plant.done:
            break
    keys: list[str] = []
    for d in infos:
        keys.extend(k for k in d if k not in keys)
    info_arrays: dict[str, np.ndarray] = {}
    for key in keys:
        values = [d.get(key) for d in infos]
        if all(isinstance(v, str) for v in values):
            info_arrays[key] = np.array(values, dtype=str)
        elif all(isinstance(v, float) for v in values):
            info_arrays[key] = np.array(values, dtype=float)
        else:
            vectors = [v for v in values if isinstance(v, np.ndarray)]
            if len(vectors) == len(values) and len({v.shape for v in vectors}) == 1:
                info_arrays[key] = np.vstack(vectors)
    run_meta: dict[str, Any] = {
        "dt": dt,
        "duration": duration,
        "steps_requested": steps,
        "steps_run": len(ts),
        "plant_status": status_name(plant.status),
        "seed": seed,
        "schedule": schedule.to_dict(),
        "wall_time_s": time.perf_counter() - wall0,
    }
    run_meta.update(dict(meta or {}))
    return Trajectory(
        t=np.array(ts),
        x_true=np.array(xs),
        y=np.array(ys),
        x_hat=np.array(xhats),
        u=np.array(us),
        setpoint=np.array(sps),
        info=info_arrays,
        meta=run_meta,
    )


def as_schedule(value: SetpointSchedule | Sequence[float]) -> SetpointSchedule:
    """Accept a schedule or a constant set point."""
    if isinstance(value, SetpointSchedule):
        return value
    return SetpointSchedule.constant(value)

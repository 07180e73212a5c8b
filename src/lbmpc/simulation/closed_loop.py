"""Closed-loop runs: plant + controller (with its estimator) + set-point schedule.

:func:`run_closed_loop` flies a controller on a plant for a given duration and
returns a :class:`Trajectory`, which saves to and loads from CSV and NPZ.
"""

from __future__ import annotations

import csv
import dataclasses
import enum
import json
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from lbmpc._validation import FloatArray, as_array, as_vector, check_positive, frozen_array
from lbmpc.mpc.lqr import Controller

__all__ = [
    "Plant",
    "PlantStatus",
    "SetpointSchedule",
    "SignalNames",
    "Trajectory",
    "TrajectoryColumn",
    "flatten_info",
    "run_closed_loop",
    "status_name",
    "step_manoeuvre",
]


@runtime_checkable
class Plant(Protocol):
    """What the runner needs of a plant: ``dt``, ``reset`` and ``step``.

    ``reset(x0=None, *, seed=None)`` starts a run and returns the first measurement (the
    runner passes ``x0`` and ``seed`` only when they are given, so a plant may take
    neither); ``step(u)`` applies ``u`` for one period ``dt`` [s] and returns the next
    measurement. :class:`lbmpc.quadrotor.simulator.QuadrotorSimulator` and
    :class:`lbmpc.simulation.plants.LinearAffinePlant` fit, as does any object with these three.

    Optional members :func:`run_closed_loop` reads when they are there:

    * ``state``: the true state (recorded as ``x_true``; NaN without it);
    * ``done``: True once the run has ended (ground contact, out of bounds, non-finite);
      the run stops (never without it);
    * ``status``: why, an Enum such as :class:`lbmpc.quadrotor.simulator.SimStatus` (``"ok"``
      without it);
    * ``signals``: the :class:`SignalNames` of its files.

    Examples
    --------
    >>> class Integrator:
    ...     dt = 0.1
    ...     def reset(self):
    ...         self.x = 0.0
    ...         return [self.x]
    ...     def step(self, u):
    ...         self.x += self.dt * float(u[0])
    ...         return [self.x]
    >>> isinstance(Integrator(), Plant)
    True
    """

    dt: float

    def reset(self, x0: ArrayLike | None = None, *, seed: int | None = None) -> ArrayLike:
        """Start a run and return the first measurement."""
        ...

    def step(self, u: ArrayLike) -> ArrayLike:
        """Apply ``u`` for one period and return the next measurement."""
        ...


class PlantStatus(enum.Enum):
    """Status of a plant's run (e.g. :class:`~lbmpc.simulation.plants.LinearAffinePlant`);
    anything but ``OK`` ends it. Plants may have their own (the quadrotor simulator's
    ``SimStatus`` adds ground contact): :func:`status_name` names any of them."""

    OK = "ok"
    OUT_OF_BOUNDS = "out of bounds"
    NON_FINITE = "non-finite state"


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

    Examples
    --------
    >>> s = SetpointSchedule([0.0, 2.0], [[0.0], [1.0]])  # 0 until t = 2 s, then 1
    >>> s.at(1.0), s.at(2.5)
    (array([0.]), array([1.]))
    >>> SetpointSchedule.constant([1.0, 2.0]).at(100.0)
    array([1., 2.])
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


@dataclass(frozen=True)
class SignalNames:
    """Names and units of a run's signals: the columns of its CSV and NPZ files.

    Parameters
    ----------
    state, output, input, setpoint : sequence of str
        One name per coordinate of x, y, u and the set point (file columns: the true
        state as named, the estimate as ``<name>_hat``, the measurement as
        ``<name>_meas``, the set point as named).
    units : mapping of str to str
        Unit of each name (``""`` where none is given).
    info_names : mapping of str to str
        Column name of a per-step info field (default: the field's own name; a vector
        field's columns are ``<name>_1``, ``<name>_2``, ...).

    Examples
    --------
    >>> names = SignalNames.generic(n=2, p=1, m=1, q=1)
    >>> names.state, names.output, names.input, names.setpoint
    (('x1', 'x2'), ('y1',), ('u1',), ('r1',))
    """

    state: tuple[str, ...]
    output: tuple[str, ...]
    input: tuple[str, ...]
    setpoint: tuple[str, ...]
    units: Mapping[str, str] = field(default_factory=dict)
    info_names: Mapping[str, str] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for name in ("state", "output", "input", "setpoint"):
            object.__setattr__(self, name, tuple(str(v) for v in getattr(self, name)))
        object.__setattr__(self, "units", dict(self.units))
        object.__setattr__(self, "info_names", dict(self.info_names))

    @classmethod
    def generic(cls, n: int, p: int, m: int, q: int) -> SignalNames:
        """``x1…xn``, ``y1…yp``, ``u1…um`` and ``r1…rq``, without units."""
        return cls(tuple(f"x{j + 1}" for j in range(n)), tuple(f"y{j + 1}" for j in range(p)),
                   tuple(f"u{j + 1}" for j in range(m)), tuple(f"r{j + 1}" for j in range(q)))

    def fits(self, n: int, p: int, m: int, q: int) -> bool:
        """Whether there is one name per coordinate of x (n), y (p), u (m), set point (q)."""
        return (len(self.state), len(self.output), len(self.input), len(self.setpoint)) == (
            n, p, m, q)

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (:meth:`from_dict` reads it)."""
        return {"state": list(self.state), "output": list(self.output), "input": list(self.input),
                "setpoint": list(self.setpoint), "units": dict(self.units),
                "info_names": dict(self.info_names)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> SignalNames:
        """The inverse of :meth:`to_dict`."""
        return cls(data["state"], data["output"], data["input"], data["setpoint"],
                   data.get("units", {}), data.get("info_names", {}))


@dataclass(frozen=True)
class TrajectoryColumn:
    """One column of a trajectory file.

    Attributes
    ----------
    name : str
        The column's header.
    source : str
        ``"t"``, a block (``"x_true"``, ``"y"``, ``"x_hat"``, ``"u"``, ``"setpoint"``) or
        ``"info:<key>"``.
    index : int or None
        Coordinate in the block or info vector (None for ``t`` and scalar info).
    unit : str
        Unit (``""`` if none or unknown).
    """

    name: str
    source: str
    index: int | None
    unit: str

    def to_dict(self) -> dict[str, Any]:
        return {"source": self.source, "index": self.index, "unit": self.unit}


#: Units of the per-step info fields the controllers of this package report.
_INFO_UNITS = {"t_estimate": "s", "t_build": "s", "t_solve": "s", "t_total": "s",
               "t_control": "s"}


@dataclass
class Trajectory:
    """A closed-loop run, one row per control period.

    Saved and loaded as CSV (:meth:`save_csv`, with its metadata in a ``.meta.json``
    file beside it) or NPZ (:meth:`save_npz`), from one table of columns
    (:meth:`columns`): one column per quantity, named after the signals
    (:class:`SignalNames` in ``meta["signals"]``; ``x1``, ``x1_hat``, ``x1_meas``,
    ``u1``, ... by default). Both files are written atomically and record their row
    count, so that a loader refuses a truncated file.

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
        Run description: plant status, the final state (``x_final``, the state after the
        last command, e.g. on the ground), controller, seed, schedule, signal names,
        wall time.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> t = np.arange(3) * 0.1
    >>> traj = Trajectory(t=t, x_true=np.zeros((3, 2)), y=np.zeros((3, 1)),
    ...                   x_hat=np.zeros((3, 2)), u=np.ones((3, 1)), setpoint=np.ones((3, 1)),
    ...                   info={"status": np.array(["ok", "ok", "clipped"])})
    >>> len(traj), traj.dt
    (3, 0.1)
    >>> [c.name for c in traj.columns()]
    ['t', 'x1', 'x2', 'x1_hat', 'x2_hat', 'y1_meas', 'u1', 'r1', 'status']
    >>> with tempfile.TemporaryDirectory() as tmp:
    ...     path = traj.save_csv(pathlib.Path(tmp) / "run.csv")
    ...     back = Trajectory.load_csv(path)
    >>> back.info["status"].tolist(), np.array_equal(back.u, traj.u)
    (['ok', 'ok', 'clipped'], True)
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

    @property
    def signals(self) -> SignalNames:
        """Names and units of the signals (``meta["signals"]``, generic names if absent)."""
        dims = (self.x_true.shape[1], self.y.shape[1], self.u.shape[1], self.setpoint.shape[1])
        data = self.meta.get("signals")
        if data:
            names = SignalNames.from_dict(data)
            if names.fits(*dims):
                return names
        return SignalNames.generic(*dims)

    @property
    def x_final(self) -> FloatArray | None:
        """The true state after the last command (``meta["x_final"]``), or None."""
        v = self.meta.get("x_final")
        return None if v is None else np.array(v, dtype=float)

    # --- one table of columns for both formats -------------------------------------------------
    def columns(self) -> list[TrajectoryColumn]:
        """The columns of the trajectory files, in file order, with their units."""
        sig = self.signals
        units = sig.units
        cols = [TrajectoryColumn("t", "t", None, "s")]
        blocks = (("x_true", sig.state, ""), ("x_hat", sig.state, "_hat"),
                  ("y", sig.output, "_meas"), ("u", sig.input, ""), ("setpoint", sig.setpoint, ""))
        for block, names, suffix in blocks:
            cols.extend(TrajectoryColumn(f"{name}{suffix}", block, j, units.get(name, ""))
                        for j, name in enumerate(names))
        taken = {c.name for c in cols}
        for key, value in self.info.items():
            if key in self._BLOCKS:  # the same quantity as a block: one column per quantity
                continue
            base = sig.info_names.get(key, key)
            unit = units.get(base, units.get(key, _INFO_UNITS.get(key, "")))
            if value.ndim == 1:
                names_idx: list[tuple[str, int | None]] = [(base, None)]
            else:
                names_idx = [(f"{base}_{j + 1}", j) for j in range(value.shape[1])]
            for name, j in names_idx:
                header = name if name not in taken else f"info_{name}"
                taken.add(header)
                cols.append(TrajectoryColumn(header, f"info:{key}", j, unit))
        return cols

    def _column_values(self, col: TrajectoryColumn) -> np.ndarray:
        if col.source == "t":
            return self.t
        if col.source.startswith("info:"):
            arr = self.info[col.source[len("info:"):]]
        else:
            arr = getattr(self, col.source)
        return arr if col.index is None else arr[:, col.index]

    def _file_meta(self, cols: Sequence[TrajectoryColumn]) -> dict[str, Any]:
        meta = dict(self.meta)
        meta["rows"] = len(self)
        meta["columns"] = {c.name: c.to_dict() for c in cols}
        return meta

    # --- NPZ ---------------------------------------------------------------------------------
    def save_npz(self, path: str | Path) -> Path:
        """Write every column (by name) and the metadata (as JSON) to ``path``, atomically."""
        from lbmpc.outputs import atomic_open

        cols = self.columns()
        arrays = {c.name: np.asarray(self._column_values(c)) for c in cols}
        arrays["meta_json"] = np.array(json.dumps(self._file_meta(cols), default=str))
        with atomic_open(path, "wb") as fh:
            np.savez_compressed(fh, **arrays)  # type: ignore[arg-type]
        return Path(path)

    @classmethod
    def load_npz(cls, path: str | Path, *, check: bool = True) -> Trajectory:
        """Read a trajectory written by :meth:`save_npz`.

        Parameters
        ----------
        path : path
        check : bool
            Refuse a file its folder's manifest does not vouch for (when the folder has
            one) or whose row count differs from the one recorded.

        Raises
        ------
        lbmpc.outputs.IncompleteOutputError
            A truncated, unlisted or unfinished file (with ``check``).
        """
        p = Path(path)
        with np.load(p, allow_pickle=False) as data:
            meta = json.loads(str(data["meta_json"]))
            columns = {name: np.asarray(data[name]) for name in meta.get("columns", {})}
        return cls._from_columns(p, columns, meta, check=check)

    # --- CSV ---------------------------------------------------------------------------------
    def save_csv(self, path: str | Path) -> Path:
        """Write one row per step atomically; the metadata (row count, columns with
        their units) goes to a ``.meta.json`` file beside it, written after it."""
        from lbmpc.outputs import atomic_open, atomic_write

        p = Path(path)
        cols = self.columns()
        values = [self._column_values(c) for c in cols]
        with atomic_open(p, "w", newline="") as fh:
            writer = csv.writer(fh)
            writer.writerow([c.name for c in cols])
            for i in range(len(self)):
                writer.writerow([v[i] if v.dtype.kind in "US" else repr(float(v[i])) for v in values])
        atomic_write(p.with_suffix(".meta.json"),
                     json.dumps(self._file_meta(cols), indent=2, default=str) + "\n")
        return p

    @classmethod
    def load_csv(cls, path: str | Path, *, check: bool = True) -> Trajectory:
        """Read a trajectory written by :meth:`save_csv` (``check`` as in :meth:`load_npz`)."""
        from lbmpc.outputs import IncompleteOutputError

        p = Path(path)
        meta_path = p.with_suffix(".meta.json")
        if not meta_path.is_file():
            raise IncompleteOutputError(f"{p}: its metadata {meta_path.name} is missing")
        meta = json.loads(meta_path.read_text())
        with p.open(newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            rows = list(reader)
        if header is None:
            raise IncompleteOutputError(f"{p} is empty")
        if check and any(len(r) != len(header) for r in rows):
            raise IncompleteOutputError(f"{p}: a row has fewer cells than the header (truncated)")
        spec = meta.get("columns", {})
        columns: dict[str, np.ndarray] = {}
        for i, name in enumerate(header):
            cells = [r[i] if i < len(r) else "nan" for r in rows]
            kind = spec.get(name, {}).get("source", "")
            status_like = kind.startswith("info:") and not _all_numbers(cells)
            columns[name] = np.array(cells) if status_like else np.array(
                [float(v) for v in cells])
        return cls._from_columns(p, columns, meta, check=check)

    @classmethod
    def _from_columns(cls, path: Path, columns: Mapping[str, np.ndarray], meta: dict[str, Any],
                      *, check: bool) -> Trajectory:
        from lbmpc.outputs import IncompleteOutputError, check_file, find_manifest

        spec: dict[str, Any] = meta.pop("columns", {})
        rows = meta.pop("rows", None)
        n_rows = len(columns["t"]) if "t" in columns else 0
        if check:
            if rows is None or n_rows != rows:
                raise IncompleteOutputError(
                    f"{path}: {n_rows} rows, {rows} were written; the file is truncated or "
                    "not from this writer")
            if find_manifest(path) is not None:
                check_file(path)
        missing = [name for name in spec if name not in columns]
        if missing:
            raise IncompleteOutputError(f"{path}: columns {missing[:3]} are missing")
        blocks: dict[str, dict[int, np.ndarray]] = {b: {} for b in cls._BLOCKS}
        info_parts: dict[str, dict[int | None, np.ndarray]] = {}
        for name, c in spec.items():
            source, index = c["source"], c.get("index")
            if source == "t":
                continue
            if source.startswith("info:"):
                info_parts.setdefault(source[len("info:"):], {})[index] = columns[name]
            else:
                blocks[source][int(index)] = columns[name]

        def stack(parts: Mapping[Any, np.ndarray]) -> np.ndarray:
            if not parts:
                return np.empty((n_rows, 0))
            return np.column_stack([parts[j] for j in sorted(parts)]).reshape(n_rows, -1)

        info = {key: parts[None] if None in parts else stack(parts)
                for key, parts in info_parts.items()}
        return cls(t=np.asarray(columns["t"], dtype=float),
                   info=info, meta=meta, **{b: stack(blocks[b]).astype(float) for b in cls._BLOCKS})


def _all_numbers(cells: Sequence[str]) -> bool:
    try:
        for v in cells:
            float(v)
    except ValueError:
        return False
    return True


def run_closed_loop(
    plant: Plant,
    controller: Controller,
    schedule: SetpointSchedule | Sequence[float],
    duration: float,
    *,
    x0: ArrayLike | None = None,
    seed: int | None = None,
    progress: Callable[[int, int], None] | None = None,
    meta: Mapping[str, Any] | None = None,
    signals: SignalNames | None = None,
) -> Trajectory:
    """Fly ``controller`` on ``plant`` for ``duration`` seconds.

    Each period: read the measurement, ask the controller for a command for the
    set point in force, apply it to the plant. The run stops early when the plant
    stops running (ground contact, out of bounds, non-finite state); the
    trajectory then ends at the last valid period and ``meta["plant_status"]`` says why.

    Parameters
    ----------
    plant : Plant
        The plant (true system): ``dt``, ``reset`` and ``step``; its ``state``, ``done``
        and ``status`` are read when it has them (see :class:`Plant`).
    controller : Controller
        Any object with ``reset(y0)``, ``step(y, setpoint)`` and ``last``.
    schedule : SetpointSchedule or sequence of float
        Set points over time, or one constant set point.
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
    signals : SignalNames, optional
        Names and units of x, y, u and the set point for the trajectory's files
        (default: the plant's ``signals`` attribute if it has one, else ``x1…``, ``y1…``).

    Returns
    -------
    Trajectory
        One row per control period flown.

    Examples
    --------
    Clipped LQR on a double integrator, 10 s to a set point 1 m away:

    >>> from lbmpc.model import LinearAffineModel, dlqr_paper, steady_state_parametrization
    >>> from lbmpc.learning.observer import observer_gain
    >>> from lbmpc.mpc.lqr import LQRController
    >>> from lbmpc.simulation.plants import LinearAffinePlant
    >>> model = LinearAffineModel([[1.0, 0.05], [0.0, 1.0]], [[0.00125], [0.05]], [[1.0, 0.0]],
    ...                           dt=0.05)
    >>> K, _ = dlqr_paper(model.A, model.B, np.eye(2), np.eye(1))
    >>> ctrl = LQRController(model, steady_state_parametrization(model, [0]), K,
    ...                      observer_gain(model.A, model.C, [0.5, 0.6]), [-1.0], [1.0])
    >>> traj = run_closed_loop(LinearAffinePlant(model), ctrl, SetpointSchedule.constant([1.0]), 10.0)
    >>> len(traj), traj.meta["plant_status"], round(float(traj.x_true[-1, 0]), 2)
    (200, 'ok', 1.0)

    """
    missing = [name for name in ("dt", "reset", "step") if not hasattr(plant, name)]
    if missing:
        raise TypeError(f"plant must follow the Plant protocol (dt, reset(x0, seed=...), "
                        f"step(u)); {type(plant).__name__} has no {', '.join(missing)}")
    for name in ("reset", "step"):
        if not callable(getattr(controller, name, None)):
            raise TypeError(f"controller must have reset(y0) and step(y, setpoint); "
                            f"{type(controller).__name__} has no {name}()")
    schedule = as_schedule(schedule)  # a constant set point may be given as a sequence
    check_positive(duration, "duration")
    dt = float(plant.dt)
    steps = round(duration / dt)
    if steps < 1:  # an empty trajectory has nothing to save, plot or summarise
        raise ValueError(f"duration must be at least one control period ({dt:g} s), "
                         f"got {duration!r}")
    # Only what is given: a minimal plant's reset() may take no x0 and no seed.
    reset_kw: dict[str, Any] = {} if seed is None else {"seed": seed}
    y = plant.reset(x0, **reset_kw) if x0 is not None else plant.reset(**reset_kw)
    controller.reset(y)
    # Optional members (Plant notes): without state the true state is NaN, without
    # done a run never ends early, without status it is "ok".
    pl: Any = plant
    has_state = hasattr(pl, "state")
    has_done = hasattr(pl, "done")
    n_sp = schedule.values.shape[1]
    ts, xs, ys, xhats, us, sps = [], [], [], [], [], []
    infos: list[dict[str, Any]] = []
    wall0 = time.perf_counter()
    for i in range(steps):
        t = i * dt
        sp = schedule.at(t)
        x_true = np.array(pl.state, dtype=float) if has_state else None
        u = np.asarray(controller.step(y, sp), dtype=float)
        last = controller.last
        info = flatten_info(last)
        x_hat_raw = getattr(last, "x_hat", None)
        if x_true is None:
            x_true = np.full(_state_dim(plant, x_hat_raw, x0), np.nan)
        x_hat = (np.full_like(x_true, np.nan) if x_hat_raw is None
                 else np.asarray(x_hat_raw, dtype=float))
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
        if has_done and pl.done:
            break
    # The state after the last command: where a run that ended on the ground ended.
    x_final = np.array(pl.state, dtype=float) if ts and has_state else None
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
        "plant_status": status_name(getattr(plant, "status", "ok")),
        "x_final": None if x_final is None else x_final.tolist(),
        "seed": seed,
        "schedule": schedule.to_dict(),
        "wall_time_s": time.perf_counter() - wall0,
    }
    if signals is None:
        signals = getattr(plant, "signals", None)
    if isinstance(signals, SignalNames):
        run_meta["signals"] = signals.to_dict()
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


def _state_dim(plant: Any, x_hat: Any, x0: ArrayLike | None) -> int:
    """The state dimension of a plant without ``state``: the estimate's, ``x0``'s, the
    plant's model's, else 1 (one NaN column)."""
    for v in (x_hat, x0):
        if v is not None and np.ndim(v) == 1:
            return int(np.size(v))
    n = getattr(getattr(plant, "model", None), "n_states", None)
    return int(n) if n is not None else 1


def as_schedule(value: SetpointSchedule | Sequence[float]) -> SetpointSchedule:
    """Accept a schedule or a constant set point."""
    if isinstance(value, SetpointSchedule):
        return value
    return SetpointSchedule.constant(value)

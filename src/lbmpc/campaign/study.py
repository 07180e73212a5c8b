"""When does the learning help? The step manoeuvre over a grid of model mismatch.

The paper's step manoeuvre (Fig. 1) is flown by LBMPC and its baselines (linear MPC and,
where the project has it, offset-free MPC) over a grid of mismatch type × size
(:data:`MISMATCHES`: attitude-loop gain and damping ±30 %, latency 0–3 samples, thrust
ratio ±10 %, drag 0–2×), with several noise seeds per cell, every controller on the same
truth, noise and set points (a paired design). Per cell and baseline the study reports
the overshoot reduction of the later steps (steps 4 onwards), the difference in tracking
RMS and in settling time, each with a 95 % confidence interval over the seeds (Student t),
the β trajectories of a few cells (the mechanism), and a written conclusion generated
from the numbers. :func:`run_study` runs it on the campaign executor (Dask, batched).

Examples
--------
>>> settings = StudySettings.quick()
>>> [c.mismatch for c in settings.cells()][:2]
['attitude_gain', 'attitude_gain']
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = [
    "LEARNED_MOTION_PCT",
    "MIN_BASELINE_OVERSHOOT_PCT",
    "MISMATCHES",
    "CellSummary",
    "Mismatch",
    "StudyCell",
    "StudySettings",
    "claims_against_map",
    "conclusions",
    "fly_cell",
    "fly_study_batch",
    "run_study",
    "summarise_study",
]


@dataclass(frozen=True)
class Mismatch:
    """A kind of model mismatch and the sizes the study tries.

    Attributes
    ----------
    key : str
        Its name in settings and files.
    label : str
        Its name in figures and text.
    sizes : tuple of float
        The sizes: multipliers of the default truth's value (``"×"``) or samples.
    unit : str
        ``"×"`` (a multiplier of the default truth) or ``"samples"``.
    """

    key: str
    label: str
    sizes: tuple[float, ...]
    unit: str = "×"

    def describe(self, size: float) -> str:
        """``"1.3×"`` or ``"2 samples"``."""
        if self.unit == "samples":
            return f"{size:g} sample" if size == 1 else f"{size:g} samples"
        return f"{size:g}×"

    def truth(self, size: float) -> Any:
        """The simulator's truth with this mismatch of this size (the default truth else)."""
        from lbmpc.quadrotor.simulator import QuadrotorTruth

        base = QuadrotorTruth()
        if self.key == "attitude_gain":  # the DC gain n0/d0 of the attitude loop
            return dataclasses.replace(base, attitude_n0=base.attitude_n0 * size)
        if self.key == "attitude_damping":
            return dataclasses.replace(base, attitude_d1=base.attitude_d1 * size)
        if self.key == "thrust_ratio":
            return dataclasses.replace(base, thrust_ratio=base.thrust_ratio * size)
        if self.key == "drag":
            return dataclasses.replace(base, drag_linear=base.drag_linear * size,
                                       drag_quadratic=base.drag_quadratic * size)
        return base

    def rotorpy_plant(self, size: float, *, seed: int | None = None) -> Any:
        """rotorpy's Hummingbird (:class:`lbmpc.quadrotor.rotorpy_plant.RotorpyPlant`) with
        this mismatch on top of its own: the adapter's attitude gain (gain), rotorpy's
        attitude-loop derivative gain ``kd_att`` (damping), the adapter's thrust scale
        (thrust ratio), rotorpy's drag coefficients (drag); latency as for the simulator."""
        from lbmpc.quadrotor.rotorpy_plant import RotorpyPlant, hummingbird_params

        params = hummingbird_params()
        base = RotorpyPlant(params)  # the adapter's defaults, to scale them
        kw: dict[str, Any] = {}
        if self.key == "attitude_gain":
            kw["attitude_gain"] = base.attitude_gain * size
        elif self.key == "attitude_damping":
            params["kd_att"] = params["kd_att"] * size
        elif self.key == "thrust_ratio":
            kw["thrust_scale"] = base.thrust_scale * size
        elif self.key == "drag":
            for k in ("c_Dx", "c_Dy", "c_Dz"):
                params[k] = params[k] * size
        return RotorpyPlant(params, seed=seed, **kw)

    def faults(self, size: float) -> tuple[Any, ...]:
        """The plant faults of this mismatch (the latency: a command delay)."""
        from lbmpc.quadrotor.faults import CommandDelay

        if self.key == "latency" and size >= 1:
            return (CommandDelay(samples=int(size)),)
        return ()


#: The grid of issue 12: attitude-loop gain and damping ±30 %, latency 0–3 samples
#: (25–75 ms on top of the simulator's one period), thrust ratio ±10 %, drag 0–2×.
MISMATCHES: dict[str, Mismatch] = {m.key: m for m in (
    Mismatch("attitude_gain", "attitude-loop gain", (0.7, 0.85, 1.0, 1.15, 1.3)),
    Mismatch("attitude_damping", "attitude-loop damping", (0.7, 0.85, 1.0, 1.15, 1.3)),
    Mismatch("latency", "command latency", (0.0, 1.0, 2.0, 3.0), unit="samples"),
    Mismatch("thrust_ratio", "thrust ratio", (0.9, 0.95, 1.0, 1.05, 1.1)),
    Mismatch("drag", "drag", (0.0, 0.5, 1.0, 1.5, 2.0)),
)}


@dataclass(frozen=True)
class StudyCell:
    """One cell of the grid: a mismatch of one size, on one manoeuvre."""

    mismatch: str
    size: float
    manoeuvre: str = "step"  # "step" (3.5 s holds) or "close" (the closer-spaced steps)
    tuning: str = "paper"  # the EKF's Ξ: the paper's, or "matched" to the sensor noise
    plant: str = "simulator"  # the project's simulator or "rotorpy" (extra rotorpy)

    @property
    def label(self) -> str:
        return f"{MISMATCHES[self.mismatch].label} {MISMATCHES[self.mismatch].describe(self.size)}"


@dataclass(frozen=True)
class StudySettings:
    """What the study flies.

    Parameters
    ----------
    mismatches : tuple of str
        Keys of :data:`MISMATCHES`.
    sizes : mapping of str to tuple, optional
        Sizes per mismatch instead of :data:`MISMATCHES`' own.
    seeds : int
        Noise seeds per cell (consecutive from ``seed``).
    seed : int
        The first seed.
    controllers : tuple of str
        ``lbmpc`` first, then the baselines (kinds of ``quad.make_controller``).
    manoeuvres : tuple of str
        ``"step"`` and/or ``"close"``.
    repeats : int
        Up-and-down pairs of the step manoeuvre (6: 12 steps, steps 4+ are "later").
    preset : str
        The controllers' preset (``"paper"``: the paper's formulation, as the claims).
    tunings : tuple of str
        The estimators' measurement noise Ξ: ``"paper"`` and/or ``"matched"`` to the
        simulated motion capture (:data:`lbmpc.quadrotor.learning.EKF_NOISE_MODELS`).
    plants : tuple of str
        ``"simulator"`` (the project's) and/or ``"rotorpy"`` (the AscTec Hummingbird of
        rotorpy, extra ``rotorpy``; about 3,000 times slower per period).
    """

    mismatches: tuple[str, ...] = tuple(MISMATCHES)
    sizes: Mapping[str, tuple[float, ...]] | None = None
    seeds: int = 4
    seed: int = 0
    controllers: tuple[str, ...] = ("lbmpc", "linear")
    manoeuvres: tuple[str, ...] = ("step", "close")
    repeats: int = 6
    preset: str = "paper"
    tunings: tuple[str, ...] = ("paper",)
    plants: tuple[str, ...] = ("simulator",)

    def __post_init__(self) -> None:
        unknown = sorted(set(self.mismatches) - set(MISMATCHES))
        if unknown:
            raise ValueError(f"mismatches: unknown {unknown}; allowed: {sorted(MISMATCHES)}")
        if isinstance(self.seeds, bool) or int(self.seeds) < 1:
            raise ValueError(f"seeds must be an integer >= 1, got {self.seeds!r}")
        if not self.controllers or self.controllers[0] != "lbmpc" or len(self.controllers) < 2:
            raise ValueError("controllers must start with 'lbmpc' and name at least one "
                             f"baseline, got {self.controllers!r}")
        bad = sorted(set(self.manoeuvres) - {"step", "close"})
        if bad or not self.manoeuvres:
            raise ValueError(f"manoeuvres must be 'step' and/or 'close', got {self.manoeuvres!r}")
        bad = sorted(set(self.plants) - {"simulator", "rotorpy"})
        if bad or not self.plants:
            raise ValueError(f"plants must be 'simulator' and/or 'rotorpy', got {self.plants!r}")
        bad = sorted(set(self.tunings) - {"paper", "matched"})
        if bad or not self.tunings:
            raise ValueError(f"tunings must be 'paper' and/or 'matched', got {self.tunings!r}")
        if int(self.repeats) < 2:
            raise ValueError(f"repeats must be >= 2 (steps 4+ are measured), got {self.repeats!r}")

    @classmethod
    def quick(cls, **changes: Any) -> StudySettings:
        """A smoke test (for the test suite): two cells, one seed, four steps."""
        base = cls(mismatches=("attitude_gain",), sizes={"attitude_gain": (0.7, 1.3)}, seeds=1,
                   manoeuvres=("step",), repeats=2)
        return dataclasses.replace(base, **changes)

    def sizes_of(self, key: str) -> tuple[float, ...]:
        sizes = (self.sizes or {}).get(key)
        return tuple(sizes) if sizes is not None else MISMATCHES[key].sizes

    def cells(self) -> list[StudyCell]:
        """Every cell, manoeuvre-major, in the order of the settings."""
        return [StudyCell(m, float(s), man, tun, plant) for plant in self.plants
                for tun in self.tunings for man in self.manoeuvres
                for m in self.mismatches for s in self.sizes_of(m)]

    def scenario(self, cell: StudyCell, seed: int) -> Any:
        from lbmpc.quadrotor.scenarios import StepScenario

        sc = StepScenario(repeats=self.repeats, seed=seed, close_hold=0.0)
        return dataclasses.replace(sc, hold=2.5) if cell.manoeuvre == "close" else sc


# ----------------------------------------------------------------------------- flying


def _later_mean(steps: Sequence[Mapping[str, Any]], key: str, later_from: int) -> float:
    vals = [s[key] for s in steps if s["index"] >= later_from]
    vals = [float("nan") if v is None else float(v) for v in vals]
    return float(np.mean(vals)) if vals else float("nan")


def _first_mean(steps: Sequence[Mapping[str, Any]], key: str, later_from: int) -> float:
    vals = [float(s[key]) for s in steps if s["index"] < later_from and s[key] is not None]
    return float(np.mean(vals)) if vals else float("nan")


def fly_cell(settings: StudySettings, cell: StudyCell, seed: int, *,
             keep_beta: bool = False) -> list[dict[str, Any]]:
    """Fly one cell on one seed with every controller; one row per controller.

    Each row: the cell, the seed, the controller, the later steps' mean overshoot [%] and
    settling time [s], the tracking RMS of x1 and of the height [m], the plant's status,
    the fallback steps, and (``keep_beta``, LBMPC) β every 0.25 s.
    """
    from lbmpc import quadrotor as quad
    from lbmpc.quadrotor.faults import FaultyPlant
    from lbmpc.quadrotor.scenarios import hover_state, make_plant, paper_options, summarise_run
    from lbmpc.simulation.closed_loop import run_closed_loop

    mm = MISMATCHES[cell.mismatch]
    sc = settings.scenario(cell, seed)
    rows = []
    for kind in settings.controllers:
        opts: dict[str, Any] = {"preset": settings.preset}
        if cell.tuning != "paper":
            opts["estimator_options"] = {"noise": cell.tuning}
        ctrl = quad.make_controller(kind, **paper_options(kind, opts))
        plant: Any = (mm.rotorpy_plant(cell.size) if cell.plant == "rotorpy"
                      else make_plant(mm.truth(cell.size)))
        faults = mm.faults(cell.size)
        if faults:
            plant = FaultyPlant(plant, faults)
        traj = run_closed_loop(plant, ctrl, sc.schedule(), sc.run_length(),
                               x0=hover_state(sc.low, 0.0, sc.height), seed=sc.seed,
                               meta={"controller": kind}, signals=quad.signal_names())
        m = summarise_run(traj)
        row: dict[str, Any] = {
            "plant": cell.plant, "tuning": cell.tuning, "manoeuvre": cell.manoeuvre,
            "mismatch": cell.mismatch,
            "size": cell.size,
            "seed": seed, "controller": kind,
            "overshoot_pct": _later_mean(m["steps"], "overshoot_pct", sc.later_from),
            "overshoot_first_pct": _first_mean(m["steps"], "overshoot_pct", sc.later_from),
            "settling_s": _later_mean(m["steps"], "settling_time", sc.later_from),
            "rms_x1_m": m["rms_error_m"]["x1"], "rms_x3_m": m["rms_error_m"]["x3"],
            "plant_status": m["plant_status"], "n_fallback": m["health"]["n_fallback"],
        }
        if keep_beta and "beta" in traj.info:
            every = max(1, round(0.25 / traj.dt))
            row["beta_t"] = traj.t[::every].tolist()
            row["beta"] = traj.info["beta"][::every].tolist()
        rows.append(row)
    return rows


def fly_study_batch(context: StudySettings, batch: Sequence[tuple[int, int, bool]],
                    cache: dict[Any, Any]) -> list[list[dict[str, Any]]]:
    """The executor's task: ``(cell index, seed, keep β)`` of the batch, each flown."""
    cells = context.cells()
    return [fly_cell(context, cells[i], seed, keep_beta=keep) for i, seed, keep in batch]


def run_study(settings: StudySettings, *, executor: Any = None) -> list[dict[str, Any]]:
    """Fly every cell on every seed with :func:`lbmpc.campaign.executor.run_batches`.

    Returns the rows in a fixed order (cell, seed, controller), whatever the workers.
    β is kept for the first seed of every cell.

    Raises
    ------
    RuntimeError
        If a batch failed (the message names it).
    """
    from lbmpc.campaign.executor import ExecutorSettings, run_batches

    executor = executor or ExecutorSettings(workers=0, progress=False, description="study")
    cells = settings.cells()
    seeds = [settings.seed + k for k in range(settings.seeds)]
    batches = [[(i, s, s == seeds[0])] for i in range(len(cells)) for s in seeds]
    results: dict[int, list[list[dict[str, Any]]]] = {}
    report = run_batches(fly_study_batch, settings, batches, on_result=results.__setitem__,
                         settings=executor)
    if report.failures:
        index, text = report.failures[0]
        (i, seed, _keep), = batches[index]
        last = [ln for ln in text.strip().splitlines() if ln.strip()][-1:] or ["?"]
        raise RuntimeError(f"{len(report.failures)} of {len(batches)} study flights failed; "
                           f"first: {cells[i].label} seed {seed}: {last[0].strip()}")
    return [row for k in range(len(batches)) for rows in results[k] for row in rows]


# ----------------------------------------------------------------------------- statistics


def _mean_ci(values: Sequence[float]) -> tuple[float, float, float]:
    """Mean and the 95 % Student-t interval (NaN bounds with fewer than two values)."""
    v = np.asarray([x for x in values if math.isfinite(x)], dtype=float)
    if v.size == 0:
        return (math.nan, math.nan, math.nan)
    mean = float(v.mean())
    if v.size < 2:
        return (mean, math.nan, math.nan)
    from scipy.stats import t

    half = float(t.ppf(0.975, v.size - 1) * v.std(ddof=1) / math.sqrt(v.size))
    return (mean, mean - half, mean + half)


#: β1–β6 moving by at least this share of their bounds [%] is learning at work; less, and a
#: difference between LBMPC and a baseline comes from the baseline.
LEARNED_MOTION_PCT = 10.0

#: Below this mean overshoot of the baseline [% of the step] there is nothing for the
#: learning to reduce: 0.1 % of the 2 m step is 2 mm, the motion-capture noise; a relative
#: reduction of a smaller overshoot says nothing (its ratio explodes).
MIN_BASELINE_OVERSHOOT_PCT = 0.1


@dataclass(frozen=True)
class CellSummary:
    """LBMPC against one baseline in one cell, over the seeds (paired by seed).

    ``overshoot_reduction_pct`` is ``100 (os_b − os_l) / os_b`` of the later steps' mean
    overshoots, seed by seed; ``rms_diff_cm`` and ``settle_diff_s`` are LBMPC minus the
    baseline (negative: LBMPC better). Each is ``(mean, ci_low, ci_high)``.
    """

    manoeuvre: str
    mismatch: str
    size: float
    baseline: str
    n_seeds: int
    overshoot_lbmpc_pct: float
    overshoot_baseline_pct: float
    overshoot_reduction_pct: tuple[float, float, float]
    rms_diff_cm: tuple[float, float, float]
    settle_diff_s: tuple[float, float, float]
    unsafe: int = 0  # flights of either controller that did not end "ok"
    first_reduction_pct: float = math.nan  # the same reduction on steps 1–3 (mean over seeds)
    tuning: str = "paper"  # the estimators' Ξ (StudyCell.tuning)
    plant: str = "simulator"  # StudyCell.plant

    @property
    def verdict(self) -> str:
        """``helps``, ``hurts`` (the overshoot reduction's interval excludes 0), ``unclear``
        (it contains 0), ``one seed`` (no interval), or ``no overshoot to reduce`` (the
        baseline's is below :data:`MIN_BASELINE_OVERSHOOT_PCT`)."""
        _, lo, hi = self.overshoot_reduction_pct
        if not self.overshoot_baseline_pct >= MIN_BASELINE_OVERSHOOT_PCT:
            return "no overshoot to reduce"
        if self.n_seeds < 2:
            return "one seed"
        if math.isfinite(lo) and lo > 0:
            return "helps"
        if math.isfinite(hi) and hi < 0:
            return "hurts"
        return "unclear"

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["verdict"] = self.verdict
        return d

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> CellSummary:
        """The inverse of :meth:`to_dict` (JSON's null read back as NaN)."""
        def num(v: Any) -> float:
            return math.nan if v is None else float(v)

        names = {f.name for f in dataclasses.fields(cls)}
        kw: dict[str, Any] = {k: v for k, v in data.items() if k in names}
        for k in ("overshoot_reduction_pct", "rms_diff_cm", "settle_diff_s"):
            kw[k] = tuple(num(v) for v in kw[k])
        for k in ("overshoot_lbmpc_pct", "overshoot_baseline_pct", "first_reduction_pct"):
            if k in kw:
                kw[k] = num(kw[k])
        return cls(**kw)


def _num(value: Any) -> float:
    """A row's number; JSON's null (a NaN written by :func:`lbmpc.outputs.json_text`) is NaN."""
    return math.nan if value is None else float(value)


def summarise_study(rows: Sequence[Mapping[str, Any]]) -> list[CellSummary]:
    """One :class:`CellSummary` per cell and baseline."""
    groups: dict[tuple[str, str, float, str, str], dict[str, dict[int, Mapping[str, Any]]]] = {}
    for r in rows:
        key = (str(r["manoeuvre"]), str(r["mismatch"]), float(r["size"]),
               str(r.get("tuning", "paper")), str(r.get("plant", "simulator")))
        groups.setdefault(key, {}).setdefault(str(r["controller"]), {})[int(r["seed"])] = r
    out = []
    for (man, mm, size, tuning, plant), by_ctrl in groups.items():
        lb = by_ctrl.get("lbmpc", {})
        for base, rb in by_ctrl.items():
            if base == "lbmpc":
                continue
            seeds = sorted(set(lb) & set(rb))
            red, rms, st, first = [], [], [], []
            for s in seeds:
                ol, ob = _num(lb[s]["overshoot_pct"]), _num(rb[s]["overshoot_pct"])
                red.append(100.0 * (ob - ol) / ob if ob > 1e-9 else math.nan)
                fl = _num(lb[s].get("overshoot_first_pct"))
                fb = _num(rb[s].get("overshoot_first_pct"))
                first.append(100.0 * (fb - fl) / fb if fb > 1e-9 else math.nan)
                rms.append(100.0 * (_num(lb[s]["rms_x1_m"]) - _num(rb[s]["rms_x1_m"])))
                st.append(_num(lb[s]["settling_s"]) - _num(rb[s]["settling_s"]))
            unsafe = sum(str(x[s]["plant_status"]) != "ok" for s in seeds for x in (lb, rb))
            out.append(CellSummary(
                man, mm, size, base, len(seeds),
                float(np.mean([_num(lb[s]["overshoot_pct"]) for s in seeds])) if seeds else math.nan,
                float(np.mean([_num(rb[s]["overshoot_pct"]) for s in seeds])) if seeds else math.nan,
                _mean_ci(red), _mean_ci(rms), _mean_ci(st), unsafe, _mean_ci(first)[0], tuning,
                plant))
    return out


def conclusions(summaries: Sequence[CellSummary], rows: Sequence[Mapping[str, Any]]
                ) -> list[str]:
    """The written conclusion, one paragraph per (manoeuvre, baseline), from the numbers.

    Where learning helps and by how much (the largest overshoot reduction with its
    interval), where it hurts, and the mechanism the β trajectories show: how far the
    attitude parameters β1–β6 moved in the cell of the largest reduction.
    """
    paras = []
    keys = sorted({(s.plant, s.tuning, s.manoeuvre, s.baseline) for s in summaries},
                  key=lambda k: (k[0] != "simulator", *k[1:]))
    for plant, tuning, man, base in keys:
        cells = [s for s in summaries if s.manoeuvre == man and s.baseline == base
                 and s.tuning == tuning and s.plant == plant]
        helps = [s for s in cells if s.verdict == "helps"]
        hurts = [s for s in cells if s.verdict == "hurts"]
        what = "the 3.5 s steps" if man == "step" else "the closer-spaced (2.5 s) steps"
        if tuning != "paper":
            what += f", the EKF's Ξ {tuning} to the sensor noise"
        if plant != "simulator":
            what += f", on {plant}"
        text = [f"**{what}, LBMPC against {_name(base)}** ({_count(len(cells), 'cell')}, "
                f"{_count(cells[0].n_seeds if cells else 0, 'seed')} each):"]
        if helps:
            best = max(helps, key=lambda s: s.overshoot_reduction_pct[0])
            m, lo, hi = best.overshoot_reduction_pct
            where = f"{MISMATCHES[best.mismatch].label} {MISMATCHES[best.mismatch].describe(best.size)}"
            text.append(f"learning lowers the later steps' overshoot in {_count(len(helps), 'cell')}, most "
                        f"with {where}: "
                        f"{m:.0f} % (95 % CI {lo:.0f} … {hi:.0f} %; {best.overshoot_lbmpc_pct:.2f} % "
                        f"vs {best.overshoot_baseline_pct:.2f} % of the step).")
            moved = _beta_motion(rows, best)
            linear = next((x for x in summaries if x.baseline == "linear"
                           and (x.plant, x.tuning, x.manoeuvre, x.mismatch, x.size)
                           == (best.plant, best.tuning, best.manoeuvre, best.mismatch, best.size)),
                          None)
            if (base != "linear" and linear is not None
                    and best.overshoot_baseline_pct > 2.0 * max(linear.overshoot_baseline_pct, 0.05)):
                text.append(f"Most of that difference is {_name(base)}'s own overshoot "
                            f"({best.overshoot_baseline_pct:.2f} % of the step, linear MPC's "
                            f"{linear.overshoot_baseline_pct:.2f} % in the same cell), not the "
                            "learning.")
            elif moved is not None and moved >= LEARNED_MOTION_PCT:
                text.append(f"There the attitude parameters β1–β6 moved by up to {moved:.0f} % of "
                            "their bound during the flight (figure: β trajectories): the learned "
                            "model corrects the attitude loop the nominal model gets wrong.")
            elif moved is not None:
                text.append(f"There β1–β6 moved by at most {moved:.0f} % of their bound: the "
                            f"difference comes from {_name(base)}'s own overshoot "
                            f"({best.overshoot_baseline_pct:.2f} % of the step), not from "
                            "learning.")
        else:
            text.append("no cell shows a lower overshoot with learning at 95 % confidence.")
        if hurts:
            worst = min(hurts, key=lambda s: s.overshoot_reduction_pct[0])
            m, lo, hi = worst.overshoot_reduction_pct
            where = f"{MISMATCHES[worst.mismatch].label} {MISMATCHES[worst.mismatch].describe(worst.size)}"
            text.append(f"It raises the overshoot in {_count(len(hurts), 'cell')}, most with {where}: "
                        f"{-m:.0f} % more (CI {-hi:.0f} … {-lo:.0f} %).")
        unclear = sum(s.verdict == "unclear" for s in cells)
        if unclear:
            text.append(f"{_count(unclear, 'cell')} within the noise (the interval contains 0).")
        flat = [s for s in cells if s.verdict == "no overshoot to reduce"]
        if flat:
            text.append(f"In {_count(len(flat), 'cell')} {_name(base)} overshoots less than "
                        f"{MIN_BASELINE_OVERSHOOT_PCT:g} % of the step (2 mm, the sensor noise): "
                        "nothing to reduce (" + ", ".join(
                            f"{MISMATCHES[s.mismatch].label} {MISMATCHES[s.mismatch].describe(s.size)}"
                            for s in flat) + ").")
        single = [s for s in cells if s.verdict == "one seed"]
        if single:
            text.append(f"{_count(len(single), 'cell')} with one seed, so no interval: reductions "
                        + ", ".join(f"{MISMATCHES[s.mismatch].describe(s.size)} "
                                    f"{s.overshoot_reduction_pct[0]:.0f} %" for s in single
                                    if math.isfinite(s.overshoot_reduction_pct[0]))
                        + " (a point estimate, not a verdict).")
        unsafe = sum(s.unsafe for s in cells)
        if unsafe:
            text.append(f"{_count(unsafe, 'flight')} did not end with the plant ok.")
        paras.append(" ".join(text))
    return paras


def _count(n: int, word: str) -> str:
    """``"1 cell"``, ``"3 cells"``."""
    return f"{n} {word}" if n == 1 else f"{n} {word}s"


def _name(kind: str) -> str:
    return {"linear": "linear MPC", "offset_free": "offset-free MPC", "lbmpc": "LBMPC"}.get(kind, kind)


def _beta_motion(rows: Sequence[Mapping[str, Any]], cell: CellSummary) -> float | None:
    """The largest |β_i| / bound of β1–β6 over the kept trajectory of ``cell``, in %."""
    from lbmpc.quadrotor.learning import quadrotor_oracle

    for r in rows:
        if (r["controller"] == "lbmpc" and r["manoeuvre"] == cell.manoeuvre
                and r["mismatch"] == cell.mismatch and float(r["size"]) == cell.size
                and r.get("tuning", "paper") == cell.tuning
                and r.get("plant", "simulator") == cell.plant and "beta" in r):
            beta = np.asarray(r["beta"], dtype=float)[:, :6]
            bound = np.maximum(np.abs(quadrotor_oracle().beta_max[:6]),
                               np.abs(quadrotor_oracle().beta_min[:6]))
            return float(100.0 * np.max(np.abs(beta) / bound))
    return None


# ----------------------------------------------------------------------------- figures


def plot_heatmaps(summaries: Sequence[CellSummary], settings: StudySettings, manoeuvre: str,
                  baseline: str, tuning: str = "paper", plant: str = "simulator") -> Any:
    """Overshoot reduction, tracking-RMS and settling-time differences: rows the mismatch
    types, columns their sizes, each cell annotated with its mean and 95 % interval."""
    from matplotlib.colors import TwoSlopeNorm

    from lbmpc.quadrotor.plotting import new_figure

    cells = {(s.mismatch, s.size): s for s in summaries
             if s.manoeuvre == manoeuvre and s.baseline == baseline and s.tuning == tuning
             and s.plant == plant}
    mms = list(settings.mismatches)
    ncol = max(len(settings.sizes_of(m)) for m in mms)
    panels: tuple[tuple[str, Callable[[CellSummary], tuple[float, float, float]], str], ...] = (
        ("overshoot reduction [%] (> 0: LBMPC lower)", lambda s: s.overshoot_reduction_pct, "RdBu"),
        ("tracking RMS x1, LBMPC − baseline [cm]", lambda s: s.rms_diff_cm, "RdBu_r"),
        ("settling time, LBMPC − baseline [s]", lambda s: s.settle_diff_s, "RdBu_r"),
    )
    fig = new_figure(1, 3, size=(19.0, 1.4 + 0.8 * len(mms)))
    for k, (ax, (title, get, cmap)) in enumerate(zip(fig.axes, panels, strict=True)):
        grid = np.full((len(mms), ncol), np.nan)
        for i, m in enumerate(mms):
            for j, size in enumerate(settings.sizes_of(m)):
                s = cells.get((m, float(size)))
                # A relative reduction of no overshoot is no number: the cell stays blank.
                if s is not None and not (k == 0 and s.verdict == "no overshoot to reduce"):
                    grid[i, j] = get(s)[0]
        lim = float(np.nanmax(np.abs(grid))) if np.isfinite(grid).any() else 1.0
        if k == 0:
            lim = min(lim, 100.0)  # beyond ±100 % the colour saturates
        ax.imshow(np.ma.masked_invalid(grid), cmap=cmap, aspect="auto",
                  norm=TwoSlopeNorm(vcenter=0.0, vmin=-lim - 1e-12, vmax=lim + 1e-12))
        for i, m in enumerate(mms):
            for j, size in enumerate(settings.sizes_of(m)):
                s = cells.get((m, float(size)))
                if s is None:
                    continue
                mean, lo, hi = get(s)
                if k == 0 and s.verdict == "no overshoot to reduce":
                    body = "no overshoot\nto reduce"
                else:
                    ci = f"\n[{lo:.2g}, {hi:.2g}]" if math.isfinite(lo) else ""
                    body = f"{mean:.2g}{ci}"
                ax.text(j, i, f"{MISMATCHES[m].describe(size)}\n{body}", ha="center",
                        va="center", fontsize=6.5)
        ax.set_yticks(range(len(mms)), [MISMATCHES[m].label for m in mms], fontsize=8)
        ax.set_xticks(range(ncol), [f"size {k + 1}" for k in range(ncol)], fontsize=8)
        ax.set_title(title, fontsize=9)
    fig.suptitle(f"LBMPC vs {_name(baseline)}, {'3.5 s' if manoeuvre == 'step' else '2.5 s'} "
                 f"steps, EKF Ξ {tuning}, {plant}, later steps (4 onwards); mean and 95 % "
                 "interval over the seeds",
                 fontsize=10)
    return fig


def plot_beta(rows: Sequence[Mapping[str, Any]], picks: Sequence[CellSummary]) -> Any:
    """β1–β7 of LBMPC over time in the picked cells, as a fraction of their bounds."""
    from lbmpc.quadrotor.learning import quadrotor_oracle
    from lbmpc.quadrotor.plotting import new_figure

    oracle = quadrotor_oracle()
    bound = np.maximum(np.abs(oracle.beta_max), np.abs(oracle.beta_min))
    fig = new_figure(len(picks), 1, size=(9.0, 2.4 * max(len(picks), 1)))
    for ax, cell in zip(fig.axes, picks, strict=False):
        for r in rows:
            if (r["controller"] == "lbmpc" and r["manoeuvre"] == cell.manoeuvre
                    and r["mismatch"] == cell.mismatch and float(r["size"]) == cell.size
                    and r.get("tuning", "paper") == cell.tuning
                and r.get("plant", "simulator") == cell.plant and "beta" in r):
                beta = np.asarray(r["beta"], dtype=float) / bound
                for k in range(7):
                    ax.plot(r["beta_t"], beta[:, k], lw=1.0, label=f"β{k + 1}")
                break
        m = cell.overshoot_reduction_pct[0]
        ax.set_title(f"{MISMATCHES[cell.mismatch].label} {MISMATCHES[cell.mismatch].describe(cell.size)}: "
                     f"overshoot reduction {m:.0f} % vs {_name(cell.baseline)}", fontsize=9)
        ax.set_ylabel("β / bound")
        ax.set_ylim(-1.05, 1.05)
        ax.grid(True, alpha=0.3)
    if fig.axes:
        fig.axes[0].legend(ncol=7, fontsize=7, loc="lower left")
        fig.axes[-1].set_xlabel("time [s]")
    return fig


@dataclass
class StudyResult:
    """Rows, summaries and conclusions of a study (what :func:`study_report` writes)."""

    settings: StudySettings
    rows: list[dict[str, Any]] = field(default_factory=list)
    summaries: list[CellSummary] = field(default_factory=list)
    text: list[str] = field(default_factory=list)


#: The paper's step claims and what the map needs to reproduce them (issue 12): a later
#: steps' overshoot reduction of at least 30 % against linear MPC on the 3.5 s steps; a
#: reduction growing with the steps (later ≥ first + 10 points); a larger one on the
#: closer-spaced steps.
OVERSHOOT_CLAIM_PCT = 30.0


def claims_against_map(claim_keys: Sequence[str], summaries: Sequence[CellSummary]
                       ) -> dict[str, str]:
    """For each of the step claims in ``claim_keys``: the cells of the map where it
    reproduces, or why no cell does (the largest reduction, where), against linear MPC.

    Claims the map does not test (not the step manoeuvre) get a note saying so.
    """
    def where(s: CellSummary) -> str:
        m, lo, hi = s.overshoot_reduction_pct
        ci = f", CI {lo:.0f} … {hi:.0f} %" if math.isfinite(lo) else ", one seed"
        return (f"{MISMATCHES[s.mismatch].label} {MISMATCHES[s.mismatch].describe(s.size)} "
                f"({m:.0f} %{ci})")

    paper = [s for s in summaries if s.tuning == "paper" and s.baseline == "linear"
             and s.plant == "simulator"]
    step = [s for s in paper if s.manoeuvre == "step"
            and math.isfinite(s.overshoot_reduction_pct[0])]
    close = {(s.mismatch, s.size): s for s in paper
             if s.manoeuvre == "close" and math.isfinite(s.overshoot_reduction_pct[0])}
    out = {}
    for key in claim_keys:
        if key == "step.overshoot":
            ok = [s for s in step if s.overshoot_reduction_pct[0] >= OVERSHOOT_CLAIM_PCT
                  and s.verdict in ("helps", "one seed")]
            best = max(step, key=lambda s: s.overshoot_reduction_pct[0], default=None)
            out[key] = (f"reproduces in the map with {', '.join(where(s) for s in ok)}" if ok else
                        "no cell of the map reaches a 30 % reduction"
                        + (f"; the largest is {where(best)}" if best else ""))
        elif key == "step.improves":
            ok = [s for s in step if s.verdict in ("helps", "one seed")
                  and math.isfinite(s.first_reduction_pct)
                  and s.overshoot_reduction_pct[0] >= s.first_reduction_pct + 10.0]
            out[key] = (f"reproduces in the map with {', '.join(where(s) for s in ok)} "
                        "(the reduction grows by 10 points or more from steps 1–3 to 4+, as "
                        "β learns step by step: figure β trajectories)" if ok else
                        "no cell of the map shows the reduction growing by 10 points from steps "
                        "1–3 to steps 4 onwards")
        elif key == "step.closer":
            ok = [c for s in step if (c := close.get((s.mismatch, s.size))) is not None
                  and c.verdict in ("helps", "one seed")
                  and c.overshoot_reduction_pct[0] > s.overshoot_reduction_pct[0]]
            out[key] = (f"reproduces in the map with {', '.join(where(c) for c in ok)} (larger "
                        "on the 2.5 s steps than on the 3.5 s steps)" if ok else
                        "no cell of the map has a larger reduction with the closer steps"
                        + ("" if close else " (the map was flown without them)"))
        else:
            out[key] = "outside the map (it flies the step manoeuvre only)"
    return out


"""Throughput of the campaign's closed loop, its scaling on Dask, and the projected campaign time.

What is measured (``time.perf_counter``, on this machine):

1. **Per-core throughput** of ``lbmpc.campaign.flight.fly`` in this process: simulated
   seconds per wall second, for the default controllers of ``CampaignSpec()``
   (``lbmpc.quadrotor.make_controller(kind)``, kinds ``lbmpc`` and ``linear``) and for the
   paper's formulation (``make_controller(kind, preset="paper")``), over draws
   ``0 .. --draws-1`` of ``CampaignSpec(seed=--seed, duration=--duration)``. Each controller
   is built once and reused for every flight (``fly`` resets it), as the campaign's workers
   do; a 2 s flight per controller first warms the caches (untimed). The timed passes are
   plain ``fly`` calls (``--repeats`` passes, the rate of each pass is
   ``Σ steps_run · dt / Σ wall``; the median pass is reported). One more, instrumented pass
   splits the control period into the controller step (with the step's own
   estimate / QP update / solve split), the simulator step, the fault wrapper
   (``FaultyPlant.step`` minus the simulator's) and the loop's own bookkeeping (the rest of
   ``fly``: state checks, status counting, and the metrics at the end), by wrapping those
   methods of the flight's objects with timers (a few hundred ns per call); the wind's share
   of the simulator step by wrapping ``lbmpc.quadrotor.faults.WindField.sample`` (the class attribute,
   restored afterwards) during the instrumented flight — "—" when the flight never calls it:
   the simulator evaluates a ``WindField`` inside its compiled step (then the wind is part of
   the simulator column).
2. **Scaling on Dask**: one small campaign (``--dask-draws`` draws × 2 controllers ×
   ``--dask-duration`` s, ``--batch-size`` draws per batch) run with ``run_campaign`` and
   ``ExecutorSettings(workers=w)`` for w in ``--workers`` (default 0, 1, 2: in-process, a
   LocalCluster of one, of two workers), each in a temporary folder (deleted). The cluster's
   start and stop are timed apart (the executor's ``ExecutionReport.cluster_start_s`` and
   ``cluster_stop_s``), and every batch's arrival (by wrapping the ``run_batches`` that
   ``run_campaign`` calls). The
   speed-up is the ratio of the *steady-state* rates: simulated seconds of the batches that
   arrive after the W-th one (W workers), over the time from the W-th arrival to the last.
   This leaves out the workers' start-up (importing lbmpc, loading the compiled kernels,
   building the controllers); the span from the cluster being up to the last batch, which
   includes it, is given too.
3. **Projection**: the wall time of a paired campaign of 1 000 and 10 000 draws of 20 s
   flights (2 controllers) on 2 cores, from the per-core rate of run 1 (ideal: ×2; and × the
   speed-up measured in run 2, plus the fixed costs measured there).

BLAS threads: set to 1 (``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS``,
``MKL_NUM_THREADS``, or ``--blas-threads``) *before numpy is imported*, as in
``bench_step.py``; the LocalCluster's workers get 1 from the executor itself.

Usage::

    .venv/bin/python benchmarks/bench_campaign.py              # full run (~5 min on 2 cores)
    .venv/bin/python benchmarks/bench_campaign.py --quick      # smoke run (~1 min)
    .venv/bin/python benchmarks/bench_campaign.py --markdown   # README-ready tables
    .venv/bin/python benchmarks/bench_campaign.py --json out.json

A benchmark, not a test: it asserts nothing. Its numbers depend on the machine and on its
load (the header gives the load average before and after each part): on a shared 2-core VM
the same code can run 2× slower from one run to the next.

Dask's worker processes are spawned and import this file as their main module: everything
that runs is under ``if __name__ == "__main__":``.
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import os
import statistics
import sys
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from _machine import BLAS_VARS, loadavg, machine_info  # this folder (on sys.path when run as a script)

KINDS = ("lbmpc", "linear")
#: "default": ``make_controller(kind)`` (the campaign's default, preset "safe");
#: "paper": ``make_controller(kind, preset="paper")``.
PRESETS = ("default", "paper")
TARGET_RATE = 150.0  # simulated s per wall s per core, default closed loop
TARGET_SPEEDUP = 1.8  # 2 workers against 1
PROJECTION_DRAWS = (1000, 10_000)
PROJECTION_DURATION = 20.0
PROJECTION_CORES = 2
WARMUP_FLIGHT_S = 2.0


# ----------------------------------------------------------------------------- args
def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Command-line options (parsed before numpy is imported)."""
    p = argparse.ArgumentParser(
        description="Closed-loop throughput of the campaign, its scaling on Dask, projections.")
    p.add_argument("--quick", action="store_true",
                   help="smoke run (~1 min): 2 draws of 10 s, 1 pass; 8 Dask draws of 5 s, 1 run each")
    p.add_argument("--draws", type=int, default=None,
                   help="draws of the per-core throughput (default 8, quick 2)")
    p.add_argument("--duration", type=float, default=None,
                   help="flight length of the per-core throughput [s] (default 20, quick 10)")
    p.add_argument("--repeats", type=int, default=None,
                   help="timed passes over the draws (default 3, quick 1); the median is reported")
    p.add_argument("--seed", type=int, default=0, help="campaign seed (default 0)")
    p.add_argument("--no-paper", action="store_true", help="skip the paper's formulation")
    p.add_argument("--dask-draws", type=int, default=None,
                   help="draws of the Dask campaign (default 24, quick 8)")
    p.add_argument("--dask-duration", type=float, default=None,
                   help="flight length of the Dask campaign [s] (default 10, quick 5)")
    p.add_argument("--batch-size", type=int, default=2,
                   help="draws per batch of the Dask campaign (default 2)")
    p.add_argument("--dask-repeats", type=int, default=None,
                   help="runs per worker count (default 2, quick 1); medians are reported")
    p.add_argument("--workers", default="0,1,2",
                   help="comma-separated worker counts (0 = in this process; default 0,1,2)")
    p.add_argument("--no-dask", action="store_true", help="skip the Dask scaling")
    p.add_argument("--blas-threads", type=int, default=1,
                   help="value for OPENBLAS/OMP/MKL_NUM_THREADS (default 1)")
    p.add_argument("--json", metavar="PATH", default=None, help="write all results as JSON")
    p.add_argument("--markdown", action="store_true",
                   help="print README-ready markdown tables instead of plain text")
    args = p.parse_args(argv)
    q = args.quick
    args.draws = args.draws if args.draws is not None else (2 if q else 8)
    args.duration = args.duration if args.duration is not None else (10.0 if q else 20.0)
    args.repeats = args.repeats if args.repeats is not None else (1 if q else 3)
    args.dask_draws = args.dask_draws if args.dask_draws is not None else (8 if q else 24)
    args.dask_duration = (args.dask_duration if args.dask_duration is not None
                          else (5.0 if q else 10.0))
    args.dask_repeats = args.dask_repeats if args.dask_repeats is not None else (1 if q else 2)
    args.worker_counts = [int(w) for w in args.workers.split(",") if w.strip()]
    if args.draws < 1 or args.repeats < 1 or args.dask_draws < 1 or args.dask_repeats < 1:
        p.error("--draws, --repeats, --dask-draws and --dask-repeats must be >= 1")
    if any(w < 0 for w in args.worker_counts):
        p.error("--workers must be integers >= 0")
    return args


# ----------------------------------------------------------------------------- machine
def cpu_busy_s() -> float:
    """CPU seconds the whole machine has been busy (all processes; /proc/stat), NaN elsewhere."""
    try:
        with open("/proc/stat", encoding="ascii") as fh:
            vals = [int(v) for v in fh.readline().split()[1:9]]
    except (OSError, ValueError):
        return float("nan")
    # user nice system idle iowait irq softirq steal
    return (sum(vals) - vals[3] - vals[4]) / os.sysconf("SC_CLK_TCK")


def descendants_cpu_s() -> float:
    """CPU seconds (user + system) of this process's live descendants (Linux /proc), or NaN.

    The LocalCluster's workers are children of this process (its nannies run here).
    """
    me = os.getpid()
    parent: dict[int, int] = {}
    cpu: dict[int, float] = {}
    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    try:
        entries = [e for e in os.listdir("/proc") if e.isdigit()]
    except OSError:
        return float("nan")
    for e in entries:
        try:
            with open(f"/proc/{e}/stat", encoding="ascii", errors="replace") as fh:
                rest = fh.read().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        pid = int(e)
        parent[pid] = int(rest[1])
        cpu[pid] = (int(rest[11]) + int(rest[12])) / tick
    total = 0.0
    for pid in cpu:
        q = pid
        for _ in range(64):  # walk up to this process (or the root)
            q = parent.get(q, 0)
            if q == me:
                total += cpu[pid]
                break
            if q <= 1:
                break
    return total


class OthersMeter:
    """Cores used by *other* processes over an interval: machine busy time − this process's."""

    def __init__(self) -> None:
        self.t0, self.busy0, self.cpu0 = time.perf_counter(), cpu_busy_s(), time.process_time()

    def cores(self) -> float:
        wall = time.perf_counter() - self.t0
        busy = cpu_busy_s() - self.busy0
        own = time.process_time() - self.cpu0
        return max(busy - own, 0.0) / wall if wall > 0 else float("nan")


def source_mtimes() -> dict[str, float]:
    """Modification times of the lbmpc sources (a change during the run makes every new
    process recompile the numba kernels of the changed module: ~10 s or more)."""
    import lbmpc

    root = Path(lbmpc.__file__).parent
    return {str(p.relative_to(root)): p.stat().st_mtime for p in sorted(root.rglob("*.py"))}


def changed_sources(before: dict[str, float]) -> list[str]:
    now = source_mtimes()
    return sorted(k for k in set(before) | set(now) if before.get(k) != now.get(k))


def info_cores() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def _median(xs: Sequence[float]) -> float:
    xs = [x for x in xs if x == x]
    return float(statistics.median(xs)) if xs else float("nan")


def progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------- part 1
def make_controllers(presets: Sequence[str]) -> tuple[dict[tuple[str, str], Any], dict[str, float]]:
    """One controller per (preset, kind), as a campaign worker builds them; build times [s]."""
    from lbmpc.quadrotor import make_controller

    ctrls: dict[tuple[str, str], Any] = {}
    build: dict[str, float] = {}
    for preset in presets:
        for kind in KINDS:
            t0 = time.perf_counter()
            ctrls[preset, kind] = (make_controller(kind) if preset == "default"
                                   else make_controller(kind, preset=preset))
            build[f"{preset}/{kind}"] = time.perf_counter() - t0
    return ctrls, build


def _timed(fn: Callable[..., Any], acc: dict[str, float], key: str) -> Callable[..., Any]:
    perf = time.perf_counter

    def wrapper(*a: Any, **k: Any) -> Any:
        t0 = perf()
        out = fn(*a, **k)
        acc[key] += perf() - t0
        return out

    return wrapper


@contextlib.contextmanager
def timed_wind_sample(acc: dict[str, float], calls: list[int]) -> Iterator[None]:
    """Time every ``lbmpc.quadrotor.faults.WindField.sample`` call (into ``acc["wind"]``, counted in
    ``calls[0]``) while inside: the class attribute is wrapped, and restored on the way out."""
    from lbmpc.quadrotor.faults import WindField

    perf = time.perf_counter
    orig = WindField.sample

    def sample(self: Any, times: Any) -> Any:
        t0 = perf()
        out = orig(self, times)
        acc["wind"] += perf() - t0
        calls[0] += 1
        return out

    WindField.sample = sample  # type: ignore[method-assign]
    try:
        yield
    finally:
        WindField.sample = orig  # type: ignore[method-assign]


SPLIT_KEYS = ("wall", "make_plant", "plant_reset", "ctrl_reset", "ctrl", "plant", "sim", "wind",
              "est", "build", "solve")


def fly_instrumented(draw: Any, ctrl: Any, kind: str, acc: dict[str, float],
                     step_times: list[float]) -> Any:
    """``fly`` with timers on its objects' methods (added to ``acc``); the record.

    Wraps ``make_plant`` (the module global ``fly`` calls), the plant's ``step`` and
    ``reset``, the simulator's ``step`` (what ``FaultyPlant.step`` calls), and the
    controller's ``step`` and ``reset`` (instance attributes, removed afterwards); times
    ``WindField.sample`` (:func:`timed_wind_sample`; NaN if the flight never called it).
    """
    from lbmpc.campaign import flight as flight_mod

    perf = time.perf_counter
    orig_make_plant = flight_mod.make_plant
    wind_calls = [0]

    def make_plant_timed(d: Any) -> Any:
        t0 = perf()
        plant = orig_make_plant(d)
        acc["make_plant"] += perf() - t0
        inner = plant.plant
        inner.step = _timed(inner.step, acc, "sim")
        plant.step = _timed(plant.step, acc, "plant")
        plant.reset = _timed(plant.reset, acc, "plant_reset")
        return plant

    orig_step = ctrl.step

    def ctrl_step(y: Any, sp: Any) -> Any:
        t0 = perf()
        u = orig_step(y, sp)
        t1 = perf()
        acc["ctrl"] += t1 - t0
        step_times.append(t1 - t0)
        info = ctrl.last
        if info is not None:
            acc["est"] += getattr(info, "t_estimate", 0.0)
            acc["build"] += getattr(info, "t_build", 0.0)
            acc["solve"] += getattr(info, "t_solve", 0.0)
        return u

    flight_mod.make_plant = make_plant_timed
    ctrl.step = ctrl_step
    ctrl.reset = _timed(ctrl.reset, acc, "ctrl_reset")
    try:
        with timed_wind_sample(acc, wind_calls):
            t0 = perf()
            rec = flight_mod.fly(draw, ctrl, kind)
            acc["wall"] += perf() - t0
    finally:
        flight_mod.make_plant = orig_make_plant
        for name in ("step", "reset"):
            ctrl.__dict__.pop(name, None)
    if not wind_calls[0]:
        acc["wind"] = float("nan")
    return rec


def _split(acc: dict[str, float], periods: int, flights: int) -> dict[str, float]:
    """µs per period of each part, from the summed times of an instrumented pass."""
    n = max(periods, 1)
    setup = acc["make_plant"] + acc["plant_reset"] + acc["ctrl_reset"]
    per = {
        "period": (acc["wall"] - setup) / n,
        "ctrl": acc["ctrl"] / n,
        "estimate": acc["est"] / n,
        "qp_update": acc["build"] / n,
        "solve": acc["solve"] / n,
        "ctrl_other": (acc["ctrl"] - acc["est"] - acc["build"] - acc["solve"]) / n,
        "sim": acc["sim"] / n,
        "wind": acc["wind"] / n,
        "faults": (acc["plant"] - acc["sim"]) / n,
        "bookkeeping": (acc["wall"] - setup - acc["ctrl"] - acc["plant"]) / n,
    }
    out = {k: v * 1e6 for k, v in per.items()}
    out["setup_ms_per_flight"] = setup / max(flights, 1) * 1e3
    return out


def timed_passes(draws: Sequence[Any], ctrls: dict[tuple[str, str], Any], repeats: int,
                 dt: float) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
    """``repeats`` passes; in each, every (draw, controller) is flown plainly, then instrumented.

    The plain flight gives the rate, the instrumented one (same draw, right after it, so
    under the same load) the split of the period. Returns the plain flights' rows and one
    split per (pass, controller).
    """
    from lbmpc.campaign.flight import fly

    rows = []
    splits = []
    perf = time.perf_counter
    for rep in range(repeats):
        progress(f"  pass {rep + 1}/{repeats}: {len(draws)} draws × {len(ctrls)} controllers, "
                 "each flown plainly and instrumented")
        accs = {key: dict.fromkeys(SPLIT_KEYS, 0.0) for key in ctrls}
        times: dict[tuple[str, str], list[float]] = {key: [] for key in ctrls}
        periods = dict.fromkeys(ctrls, 0)
        inst_wall = dict.fromkeys(ctrls, 0.0)
        for draw in draws:
            for (preset, kind), ctrl in ctrls.items():  # interleaved: drifts hit all alike
                c0 = time.process_time()
                t0 = perf()
                rec = fly(draw, ctrl, kind)
                wall = perf() - t0
                cpu = time.process_time() - c0
                r = rec.row
                rows.append({"repeat": rep, "draw_id": draw.draw_id, "preset": preset, "kind": kind,
                             "steps": int(r["steps_run"]), "sim_s": r["steps_run"] * dt,
                             "wall_s": wall, "cpu_s": cpu, "step_us_median": float(r["step_us_median"]),
                             "step_us_max": float(r["step_us_max"]),
                             "plant_status": r["plant_status"], "completed": bool(r["completed"]),
                             "exception": r["exception"]})
                irec = fly_instrumented(draw, ctrl, kind, accs[preset, kind], times[preset, kind])
                periods[preset, kind] += int(irec.row["steps_run"])
                inst_wall[preset, kind] += irec.row["wall_s"]
        for (preset, kind), acc in accs.items():
            s = _split(acc, periods[preset, kind], len(draws))
            s["ctrl_step_median"] = _median(times[preset, kind]) * 1e6
            s["rate"] = periods[preset, kind] * dt / acc["wall"]
            splits.append({"repeat": rep, "preset": preset, "kind": kind, **s})
    return rows, splits


def run_throughput(args: argparse.Namespace) -> dict[str, Any]:
    """Part 1: per-core throughput of ``fly`` and the split of the control period."""
    from lbmpc import quadrotor as quad
    from lbmpc.campaign.draws import make_draw
    from lbmpc.campaign.flight import fly
    from lbmpc.campaign.spec import CampaignSpec

    dt = float(quad.DT)
    spec = CampaignSpec(seed=args.seed, draws=args.draws, duration=args.duration)
    t0 = time.perf_counter()
    draws = [make_draw(spec, d) for d in range(args.draws)]
    make_draw_ms = (time.perf_counter() - t0) / len(draws) * 1e3
    presets = ("default",) if args.no_paper else PRESETS
    progress("  building controllers")
    ctrls, build = make_controllers(presets)
    short = dataclasses.replace(draws[0], duration=min(WARMUP_FLIGHT_S, args.duration))
    for (_, kind), ctrl in ctrls.items():  # untimed: first flights warm the caches
        fly(short, ctrl, kind)
    flights, splits = timed_passes(draws, ctrls, args.repeats, dt)
    configs = []
    for preset, kind in ctrls:
        rates = []
        cpu_rates = []
        period_us = []
        for rep in range(args.repeats):
            sel = [f for f in flights if f["preset"] == preset and f["kind"] == kind
                   and f["repeat"] == rep]
            sim = sum(f["sim_s"] for f in sel)
            wall = sum(f["wall_s"] for f in sel)
            rates.append(sim / wall)
            cpu_rates.append(sim / max(sum(f["cpu_s"] for f in sel), 1e-9))
            period_us.append(wall / sum(f["steps"] for f in sel) * 1e6)
        sel = [f for f in flights if f["preset"] == preset and f["kind"] == kind]
        sp = [x for x in splits if x["preset"] == preset and x["kind"] == kind]
        split = {k: _median([x[k] for x in sp]) for k in sp[0] if k not in ("repeat", "preset", "kind")}
        configs.append({
            "preset": preset, "kind": kind, "flights_per_pass": len(draws),
            "sim_s_per_pass": sum(f["sim_s"] for f in sel) / args.repeats,
            "rate_median": _median(rates), "rate_min": min(rates), "rate_max": max(rates),
            "rates": rates, "cpu_rate_median": _median(cpu_rates), "cpu_rates": cpu_rates,
            "period_us_median": _median(period_us),
            "wall_s_per_flight_median": _median([f["wall_s"] for f in sel]),
            "step_us_median": _median([f["step_us_median"] for f in sel]),
            "step_us_max": max(f["step_us_max"] for f in sel),
            "incomplete": sum(not f["completed"] for f in sel) // args.repeats,
            "statuses": sorted({f["plant_status"] for f in sel}),
            "exceptions": sorted({f["exception"] for f in sel if f["exception"]}),
            "split": split, "split_passes": sp,
        })
    # The paired rate of a preset: both controllers fly each draw, plus its make_draw.
    paired = {}
    for preset in presets:
        rates = []
        cpu_rates = []
        for rep in range(args.repeats):
            sel = [f for f in flights if f["preset"] == preset and f["repeat"] == rep]
            sim = sum(f["sim_s"] for f in sel)
            wall = sum(f["wall_s"] for f in sel) + len(draws) * make_draw_ms / 1e3
            rates.append(sim / wall)
            cpu_rates.append(sim / (sum(f["cpu_s"] for f in sel) + len(draws) * make_draw_ms / 1e3))
        paired[preset] = {"rate_median": _median(rates), "rates": rates,
                          "cpu_rate_median": _median(cpu_rates)}
    return {"dt": dt, "draws": args.draws, "duration": args.duration, "repeats": args.repeats,
            "seed": args.seed, "make_draw_ms": make_draw_ms, "build_s": build,
            "configs": configs, "paired": paired, "flights": flights}


# ----------------------------------------------------------------------------- part 2
@contextlib.contextmanager
def instrumented_executor(log: dict[str, Any]) -> Iterator[None]:
    """Time every batch's arrival.

    Wraps the ``run_batches`` that ``lbmpc.campaign.engine`` calls (its public name); if it
    is gone, the log stays empty. The cluster's start and stop are in the run's
    ``ExecutionReport`` (``cluster_start_s``, ``cluster_stop_s``).
    """
    from lbmpc.campaign import engine

    perf = time.perf_counter
    orig_rb = getattr(engine, "run_batches", None)

    def run_batches(task: Any, context: Any, batches: Any, *, on_result: Any, **kw: Any) -> Any:
        log["rb_enter"] = perf()
        log["n_batches"] = len(batches)

        n_w = log.get("expected_workers", 1)

        def record(index: int, payload: Any) -> None:
            t = perf()
            k = len(log["arrivals"]) + 1
            if k in (min(n_w, len(batches)), len(batches)):  # the steady window's ends
                log.setdefault("cpu_marks", {})[k] = (descendants_cpu_s(), time.process_time())
            results = [r for p in payload for r in p["results"]]
            log["arrivals"].append({"t": t, "index": index,
                                    "steps": sum(int(r["steps_run"]) for r in results),
                                    "flight_wall_s": sum(float(r["wall_s"]) for r in results),
                                    "flights": len(results)})
            log["rows"].extend(results)
            on_result(index, payload)

        try:
            assert orig_rb is not None
            return orig_rb(task, context, batches, on_result=record, **kw)
        finally:
            log["rb_exit"] = perf()

    log.setdefault("arrivals", [])
    log.setdefault("rows", [])
    if orig_rb is not None:
        engine.run_batches = run_batches
    try:
        yield
    finally:
        if orig_rb is not None:
            engine.run_batches = orig_rb


def one_dask_run(spec: Any, folder: Path, workers: int, dt: float) -> dict[str, Any]:
    """``run_campaign`` with ``ExecutorSettings(workers=workers)``; its timeline."""
    from lbmpc.campaign.engine import run_campaign
    from lbmpc.campaign.executor import ExecutorSettings

    log: dict[str, Any] = {"expected_workers": max(1, workers)}
    settings = ExecutorSettings(workers=workers, progress=False, description="bench")
    cpu0 = time.process_time()
    busy0 = cpu_busy_s()
    t0 = time.perf_counter()
    with instrumented_executor(log):
        run = run_campaign(spec, folder, settings=settings)
    t1 = time.perf_counter()
    cpu = time.process_time() - cpu0
    busy_cores = (cpu_busy_s() - busy0) / (t1 - t0)
    arrivals = sorted(log.get("arrivals", []), key=lambda a: a["t"])
    n_w = max(1, run.execution.workers) if workers else 1
    start_s, stop_s = run.execution.cluster_start_s, run.execution.cluster_stop_s
    # The cluster is up its start time after run_batches was called (less a few ms of
    # pickling the context first: distributed is imported beforehand, in run_dask).
    ready = log.get("rb_enter", t0) + start_s
    res: dict[str, Any] = {
        "workers": workers, "workers_used": run.execution.workers, "call_s": t1 - t0,
        "complete": run.complete, "n_failed": run.execution.n_failed,
        "failures": [f[1][-400:] for f in run.execution.failures],
        "n_batches": log.get("n_batches"), "main_cpu_s": cpu, "busy_cores": busy_cores,
        "start_s": start_s,
        "stop_s": stop_s,
        "sim_s": sum(a["steps"] for a in arrivals) * dt,
    }
    if arrivals:
        res["first_batch_s"] = arrivals[0]["t"] - ready
        res["span_s"] = arrivals[-1]["t"] - ready
        res["rate_span"] = res["sim_s"] / res["span_s"]
    if len(arrivals) > n_w:
        interval = arrivals[-1]["t"] - arrivals[n_w - 1]["t"]
        steps = sum(a["steps"] for a in arrivals[n_w:])
        res["steady_s"] = interval
        res["steady_batches"] = len(arrivals) - n_w
        res["rate_steady"] = steps * dt / interval if interval > 0 else float("nan")
        # Share of the W workers' time in the window spent inside fly() (make_draw, the
        # task's overhead and idle time are the rest).
        busy = sum(a["flight_wall_s"] for a in arrivals[n_w:])
        res["utilisation"] = busy / (n_w * interval) if interval > 0 else float("nan")
        # CPU time the workers (workers=0: this process) got in the window: the cores they
        # had, and the rate per CPU second (what 2 free cores would give per core).
        marks = log.get("cpu_marks", {})
        if n_w in marks and len(arrivals) in marks and len(arrivals) > n_w and interval > 0:
            (d0, p0), (d1, p1) = marks[n_w], marks[len(arrivals)]
            cpu_w = (d1 - d0) if workers else (p1 - p0)
            res["worker_cores"] = cpu_w / interval
            res["rate_steady_cpu"] = steps * dt / cpu_w if cpu_w > 0 else float("nan")
    rows = log.get("rows", [])
    res["flight_wall_s_median"] = _median([float(r["wall_s"]) for r in rows])
    res["flight_rate_median"] = _median([r["steps_run"] * dt / r["wall_s"] for r in rows
                                         if r["wall_s"] > 0])
    res["_rows"] = rows
    return res


def run_dask(args: argparse.Namespace, dt: float, mtimes: dict[str, float]) -> dict[str, Any]:
    """Part 2: the same campaign with each worker count, in temporary folders.

    Every run's results (but the timing columns) are compared with the first run's;
    ``mtimes`` (the sources' at the start) tells whether the code changed meanwhile.
    """
    from lbmpc.campaign.flight import TIMING_COLUMNS
    from lbmpc.campaign.spec import CampaignSpec

    if any(args.worker_counts):  # imported here, so that no run's start-up includes it
        import distributed  # noqa: F401

    spec = CampaignSpec(seed=args.seed, draws=args.dask_draws, duration=args.dask_duration,
                        batch_size=args.batch_size)
    runs: list[dict[str, Any]] = []
    reference: dict[tuple[int, str], dict[str, Any]] | None = None
    mismatched: set[str] = set()
    with tempfile.TemporaryDirectory(prefix="bench_campaign_") as tmp:
        for rep in range(args.dask_repeats):
            order = args.worker_counts if rep % 2 == 0 else args.worker_counts[::-1]
            for w in order:
                progress(f"  Dask run {rep + 1}/{args.dask_repeats}, workers={w} "
                         f"({spec.draws} draws × {len(spec.labels)} × {spec.duration:g} s, "
                         f"batch_size {spec.batch_size})")
                folder = Path(tmp) / f"w{w}_r{rep}"
                r = one_dask_run(spec, folder, w, dt)
                r["repeat"] = rep
                rows = {(int(x["draw_id"]), str(x["controller"])):
                        {k: v for k, v in x.items() if k not in TIMING_COLUMNS}
                        for x in r.pop("_rows")}
                r["mismatched_rows"] = 0
                if reference is None:
                    reference = rows
                else:
                    for key, row in rows.items():
                        ref = reference.get(key)
                        if ref is None:
                            mismatched.add(f"{key} missing in the first run")
                            r["mismatched_rows"] += 1
                            continue
                        bad = [col for col, v in row.items()
                               if not (v == ref[col] or (v != v and ref[col] != ref[col]))]
                        mismatched.update(f"{key}:{col}" for col in bad)
                        r["mismatched_rows"] += bool(bad)
                r["sources_changed_so_far"] = changed_sources(mtimes)
                runs.append(r)
    summary = []
    for w in args.worker_counts:
        sel = [r for r in runs if r["workers"] == w]
        keys = ("call_s", "start_s", "stop_s", "first_batch_s", "span_s", "steady_s", "steady_batches",
                "rate_span", "rate_steady", "utilisation", "worker_cores", "rate_steady_cpu",
                "flight_wall_s_median", "flight_rate_median", "main_cpu_s", "busy_cores", "sim_s")
        summary.append({"workers": w, "runs": len(sel),
                        "complete": all(r["complete"] for r in sel),
                        "failed": sum(r["n_failed"] for r in sel),
                        **{k: _median([r.get(k, float("nan")) for r in sel]) for k in keys}})
    by_w = {s["workers"]: s for s in summary}
    speedup = {}
    if 1 in by_w and 2 in by_w:
        s1, s2 = by_w[1], by_w[2]
        speedup = {
            "steady": s2["rate_steady"] / s1["rate_steady"],
            "span": s1["span_s"] / s2["span_s"],
            "call": s1["call_s"] / s2["call_s"],
            "call_minus_start_stop": (s1["call_s"] - s1["start_s"] - s1["stop_s"])
            / (s2["call_s"] - s2["start_s"] - s2["stop_s"]),
        }
    return {"draws": spec.draws, "duration": spec.duration, "batch_size": spec.batch_size,
            "controllers": list(spec.labels), "repeats": args.dask_repeats, "runs": runs,
            "summary": summary, "speedup": speedup,
            "identical_results": not mismatched, "mismatches": sorted(mismatched)[:20]}


# ----------------------------------------------------------------------------- part 3
def projection(tp: dict[str, Any], dk: dict[str, Any] | None) -> list[dict[str, Any]]:
    """Wall time of paired campaigns of 20 s flights on 2 cores, from the measured rates."""
    rate = tp["paired"]["default"]["rate_median"]  # sim s per wall s, one core, both controllers
    n_ctrl = len(KINDS)
    speed = float("nan")
    fixed = float("nan")
    if dk and dk.get("speedup"):
        speed = dk["speedup"]["steady"]
        s2 = next(s for s in dk["summary"] if s["workers"] == 2)
        # Fixed costs of a run: start, stop, and the span's excess over steady-state work.
        fixed = s2["start_s"] + s2["stop_s"] + max(s2["span_s"] - s2["sim_s"] / s2["rate_steady"], 0.0)
    out = []
    for draws in PROJECTION_DRAWS:
        sim = draws * n_ctrl * PROJECTION_DURATION
        out.append({
            "draws": draws, "sim_s": sim, "rate_per_core": rate,
            "ideal_s": sim / (PROJECTION_CORES * rate),
            "ideal_cpu_s": sim / (PROJECTION_CORES * tp["paired"]["default"]["cpu_rate_median"]),
            "dask_s": sim / (speed * rate) + fixed if speed == speed else float("nan"),
            "target_s": sim / (PROJECTION_CORES * TARGET_RATE),
            "speedup_used": speed, "fixed_s": fixed,
        })
    return out


# ----------------------------------------------------------------------------- report
def _table(head: list[str], rows: list[list[str]], markdown: bool, n_left: int = 2) -> str:
    if markdown:
        lines = ["| " + " | ".join(head) + " |",
                 "|" + "|".join("---" if i < n_left else "---:" for i in range(len(head))) + "|"]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines)
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h)
              for i, h in enumerate(head)]
    fmt = "  ".join(f"{{:<{w}}}" if i < n_left else f"{{:>{w}}}" for i, w in enumerate(widths))
    return "\n".join([fmt.format(*head), fmt.format(*["-" * w for w in widths])]
                     + [fmt.format(*r) for r in rows])


def _f(x: Any, nd: int = 0) -> str:
    if x is None or (isinstance(x, float) and x != x):
        return "—"
    return f"{x:,.{nd}f}"


def _dur(s: float) -> str:
    if s != s:
        return "—"
    if s < 120:
        return f"{s:.0f} s"
    if s < 7200:
        return f"{s / 60:.1f} min"
    return f"{s / 3600:.1f} h"


def throughput_table(tp: dict[str, Any], md: bool) -> str:
    head = ["preset", "controller", "sim s / wall s (median)", "range over passes",
            "sim s / CPU s", "instrumented sim s / s", "period µs", "wall s / flight", "step µs (median)",
            "step µs (max)", "incomplete"]
    rows = [[c["preset"], c["kind"], _f(c["rate_median"], 1),
             f"{c['rate_min']:.1f}–{c['rate_max']:.1f}", _f(c["cpu_rate_median"], 1),
             _f(c["split"]["rate"], 1),
             _f(c["period_us_median"]), _f(c["wall_s_per_flight_median"], 2),
             _f(c["step_us_median"]), _f(c["step_us_max"]),
             f"{c['incomplete']}/{c['flights_per_pass']}"]
            for c in tp["configs"]]
    for preset, p in tp["paired"].items():
        rows.append([preset, "paired (both + make_draw)", _f(p["rate_median"], 1),
                     f"{min(p['rates']):.1f}–{max(p['rates']):.1f}", _f(p["cpu_rate_median"], 1),
                     "", "", "", "", "", ""])
    return _table(head, rows, md)


def _parts(s: dict[str, float]) -> dict[str, float]:
    return {"controller step": s["ctrl"], "simulator": s["sim"], "fault wrapper": s["faults"],
            "loop bookkeeping": s["bookkeeping"]}


def split_table(tp: dict[str, Any], md: bool) -> str:
    head = ["preset", "controller", "period µs", "controller step", "(estimate", "QP update",
            "solve", "rest)", "step median", "simulator", "(wind.sample)", "fault wrapper",
            "loop bookkeeping", "dominant", "setup ms / flight"]
    rows = []
    for c in tp["configs"]:
        s = c["split"]
        parts = _parts(s)
        dom = max(parts, key=lambda k: parts[k])
        tot = s["period"]

        def pc(v: float, tot: float = tot) -> str:
            return f"{v:,.0f} ({100 * v / tot:.0f} %)"

        rows.append([c["preset"], c["kind"], _f(tot), pc(s["ctrl"]), _f(s["estimate"]),
                     _f(s["qp_update"]), _f(s["solve"]), _f(s["ctrl_other"]),
                     _f(s["ctrl_step_median"]), pc(s["sim"]), _f(s["wind"]), pc(s["faults"]),
                     pc(s["bookkeeping"]), dom, _f(s["setup_ms_per_flight"], 1)])
    return _table(head, rows, md)


def dask_table(dk: dict[str, Any], md: bool) -> str:
    head = ["workers", "runs", "whole call s", "cluster start s", "cluster stop s",
            "first batch s", "span s", "steady sim s / s", "span sim s / s", "speed-up (steady)",
            "utilisation", "workers' cores (steady)", "sim s / worker CPU s",
            "flight sim s / s (median)", "main-process CPU s", "machine busy cores"]
    base = next((s for s in dk["summary"] if s["workers"] == 1), None)
    rows = []
    for s in dk["summary"]:
        sp = (s["rate_steady"] / base["rate_steady"]) if base else float("nan")
        rows.append([str(s["workers"]) + (" (in-process)" if s["workers"] == 0 else ""),
                     str(s["runs"]), _f(s["call_s"], 1), _f(s["start_s"], 1), _f(s["stop_s"], 1),
                     _f(s["first_batch_s"], 1), _f(s["span_s"], 1), _f(s["rate_steady"], 1),
                     _f(s["rate_span"], 1), f"{sp:.2f}×" if sp == sp else "—",
                     f"{100 * s['utilisation']:.0f} %" if s["utilisation"] == s["utilisation"] else "—",
                     _f(s["worker_cores"], 2), _f(s["rate_steady_cpu"], 1),
                     _f(s["flight_rate_median"], 1), _f(s["main_cpu_s"], 1),
                     _f(s["busy_cores"], 2)])
    return _table(head, rows, md, n_left=1)


def projection_table(proj: list[dict[str, Any]], md: bool) -> str:
    head = ["draws", "simulated s", "ideal (2 × per-core wall rate)", "ideal (2 × per-core CPU rate)",
            "Dask (measured speed-up + fixed)", f"at the target ({TARGET_RATE:g}/core)"]
    rows = [[f"{p['draws']:,}", f"{p['sim_s']:,.0f}", _dur(p["ideal_s"]), _dur(p["ideal_cpu_s"]),
             _dur(p["dask_s"]), _dur(p["target_s"])] for p in proj]
    return _table(head, rows, md, n_left=1)


def verdict(tp: dict[str, Any], dk: dict[str, Any] | None) -> list[str]:
    out = []
    for c in tp["configs"]:
        if c["preset"] != "default":
            continue
        r = c["rate_median"]
        out.append(f"per-core throughput, default {c['kind']}: {r:.1f} sim s / wall s (target ≥ "
                   f"{TARGET_RATE:g}): {'met' if r >= TARGET_RATE else 'NOT met'} "
                   f"({r / TARGET_RATE:.2f} of the target)")
    pr = tp["paired"]["default"]["rate_median"]
    out.append(f"per-core throughput, default paired campaign (both controllers + make_draw): "
               f"{pr:.1f} sim s / wall s: {'met' if pr >= TARGET_RATE else 'NOT met'}")
    for c in tp["configs"]:
        if c["preset"] != "default":
            continue
        s = c["split"]
        parts = _parts(s)
        dom = max(parts, key=lambda k: parts[k])
        out.append(f"dominant part of the period, default {c['kind']}: {dom} "
                   f"({parts[dom]:.0f} of {s['period']:.0f} µs, {100 * parts[dom] / s['period']:.0f} %); "
                   f"the target needs ≤ {tp['dt'] / TARGET_RATE * 1e6:.0f} µs per period")
    if dk and dk.get("speedup"):
        sp = dk["speedup"]
        out.append(f"Dask, 2 workers against 1 (steady state): {sp['steady']:.2f}× (target ≥ "
                   f"{TARGET_SPEEDUP:g}×): {'met' if sp['steady'] >= TARGET_SPEEDUP else 'NOT met'}; "
                   f"on the span from cluster up to the last batch {sp['span']:.2f}×, on the whole "
                   f"call {sp['call']:.2f}×, on the call minus start/stop "
                   f"{sp['call_minus_start_stop']:.2f}×")
        by_w = {s["workers"]: s for s in dk["summary"]}
        s1, s2 = by_w[1], by_w[2]
        cpu_ratio = s2["rate_steady_cpu"] / s1["rate_steady_cpu"]
        if cpu_ratio == cpu_ratio and s2["worker_cores"] == s2["worker_cores"]:
            out.append(f"in the steady window the 2 workers got {s2['worker_cores']:.2f} cores (1 worker: "
                       f"{s1['worker_cores']:.2f}; the machine was busy on {s2['busy_cores']:.2f} of "
                       f"{info_cores()} cores over the 2-worker call); per worker CPU second they flew "
                       f"{s2['rate_steady_cpu']:.1f} sim s against {s1['rate_steady_cpu']:.1f} with one "
                       f"worker ({cpu_ratio:.2f}×); if each worker had a whole core, the speed-up "
                       f"would be about {2 * cpu_ratio * min(s2['utilisation'], 1.0):.2f}× (an estimate)")
        few = [s for s in dk["summary"] if s["workers"] in (1, 2) and not s["steady_batches"] >= 6]
        if few:
            out[-1] += ("; few batches in the steady-state window ("
                        + ", ".join(f"{s['steady_batches']:g} with {s['workers']} worker(s)" for s in few)
                        + "): not reliable, use more --dask-draws")
    if dk is not None:
        if dk["identical_results"]:
            out.append("same results for every worker count (all columns but the timings): yes")
        else:
            per_run = ", ".join(f"workers={r['workers']} run {r['repeat'] + 1}: {r['mismatched_rows']}"
                                for r in dk["runs"][1:])
            changed = sorted({f for r in dk["runs"] for f in r["sources_changed_so_far"]})
            out.append("same results for every worker count: NO — rows that differ from the first run "
                       f"(workers={dk['runs'][0]['workers']}): {per_run}; e.g. "
                       + ", ".join(dk["mismatches"][:6])
                       + (f". lbmpc sources changed during the run ({', '.join(changed)}): processes "
                          "started after the change run the new code, so this says nothing about the "
                          "campaign's determinism; run again on a tree nobody edits" if changed else
                          ". The sources did not change: a determinism bug"))
    return out


def report(info: dict[str, Any], tp: dict[str, Any], dk: dict[str, Any] | None,
           proj: list[dict[str, Any]], md: bool) -> str:
    threads = next(iter(info["blas_threads"].values()), "?")
    la = info["loadavg"]
    out = [f"{info['date']} — {info['cpu']}, nproc = {info['nproc']} (usable {info['usable_cores']}), "
           f"BLAS threads = {threads} (set before numpy is imported); load average "
           + " → ".join(f"{k} {v}" for k, v in la.items()) + "; cores used by other processes: "
           + ", ".join(f"{k} {v:.2f}" for k, v in info["other_cores"].items())
           + f"; wall {info['wall_s']} s.",
           ", ".join(f"{k} {v}" for k, v in info["versions"].items()),
           "Timings on a shared VM vary (up to ~2× between runs of the same code, more if "
           "another process is busy): medians over passes are given, with their range.", ""]
    if info.get("sources_changed"):
        changed = ", ".join(info["sources_changed"])
        out[-1:-1] = [f"WARNING: lbmpc sources changed during the run ({changed}): "
                      "processes started after the change (the Dask workers) recompiled the numba "
                      "kernels, which shows in their first batch and slows the machine meanwhile."]
    builds = ", ".join(f"{k} {v:.2f} s" for k, v in tp["build_s"].items())
    out += [f"1. Per-core throughput of fly() in this process: draws 0..{tp['draws'] - 1} of "
            f"CampaignSpec(seed={tp['seed']}, duration={tp['duration']:g}), {tp['repeats']} timed "
            f"pass(es), controllers built once (build: {builds}; the first includes loading the "
            f"compiled kernels), make_draw {tp['make_draw_ms']:.1f} ms per draw. "
            "sim s = steps_run × dt; sim s / CPU s: over this process's CPU time (time.process_time), "
            "less sensitive to other processes than the wall rate; "
            "instrumented: the rate of the instrumented flights (the timers' overhead); "
            "period µs = wall / periods (median pass); "
            "step µs = fly's step_us_median / step_us_max.", "",
            throughput_table(tp, md), "",
            "Split of the control period (instrumented flights, µs per period: the mean over a "
            "pass, the median over passes, so the parts need not add up exactly; the controller "
            "step's estimate / QP update / solve are its own info (ctrl.last), rest = step − "
            "the three, step median = median single step; simulator = QuadrotorSimulator.step, "
            "of which wind.sample = the draw's WindField when Python calls it (—: the "
            "simulator's kernel evaluates it, inside the simulator column); fault wrapper = "
            "FaultyPlant.step − "
            "simulator; loop bookkeeping = fly's wall − setup − controller − plant, the "
            "end-of-flight metrics included; setup = make_plant + resets):", "",
            split_table(tp, md), ""]
    if dk is not None:
        out += [f"2. Scaling on Dask: run_campaign of {dk['draws']} draws × {len(dk['controllers'])} "
                f"controllers × {dk['duration']:g} s, batch_size {dk['batch_size']} "
                f"({-(-dk['draws'] // dk['batch_size'])} batches), {dk['repeats']} run(s) per worker "
                "count (medians). first batch / span: from the cluster up (workers=0: from the "
                "call) to the first / last batch's arrival; steady: simulated s of the batches "
                "after the W-th arrival over the time from it to the last (no worker start-up); "
                "flight sim s / s: each flight's own rate (its wall_s, measured in the worker); "
                "utilisation: the workers' time in fly() over W × the steady window (above "
                "100 % when batches that arrive in the window started before it: few batches); "
                "workers' cores: the CPU time the worker processes (workers=0: this process) "
                "got in the steady window over its length, and the steady sim s per that CPU "
                "time; "
                "machine busy cores: the whole machine's CPU use during the call (/proc/stat; "
                "this process, its workers and anything else).",
                "", dask_table(dk, md), ""]
    if proj:
        p0 = proj[0]
        out += [f"3. Projection: paired campaign (2 controllers × {PROJECTION_DURATION:g} s flights) on "
                f"{PROJECTION_CORES} cores, from the default paired per-core rate "
                f"{p0['rate_per_core']:.1f} sim s / s"
                + (f", speed-up {p0['speedup_used']:.2f}× and fixed costs {p0['fixed_s']:.1f} s "
                   "(cluster start/stop, worker start-up) measured in 2." if p0["speedup_used"] ==
                   p0["speedup_used"] else ".") + " Flights that end early (ground contact) "
                "would make it shorter.", "", projection_table(proj, md), ""]
    out += ["Targets:"] + [f"  - {s}" for s in verdict(tp, dk)]
    return "\n".join(out)


# ----------------------------------------------------------------------------- main
def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    for var in BLAS_VARS:  # before numpy is imported (below, inside the functions)
        os.environ[var] = str(args.blas_threads)
    if "numpy" in sys.modules:  # pragma: no cover - e.g. imported as a module
        print("warning: numpy was imported before the BLAS thread count was set", file=sys.stderr)
    info = machine_info(("lbmpc", "scipy", "numba", "daqp", "dask", "distributed"))
    info["loadavg"] = {"start": info.pop("loadavg_start")}
    meter = OthersMeter()
    time.sleep(1.0)
    info["other_cores"] = {"before (1 s)": meter.cores()}
    mtimes = source_mtimes()
    t_wall = time.perf_counter()
    progress("part 1: per-core throughput")
    meter = OthersMeter()
    tp = run_throughput(args)
    info["other_cores"]["part 1"] = meter.cores()
    info["loadavg"]["after part 1"] = loadavg()
    dk = None
    if not args.no_dask:
        progress("part 2: Dask scaling")
        dk = run_dask(args, tp["dt"], mtimes)
        info["loadavg"]["after part 2"] = loadavg()
    proj = projection(tp, dk)
    info["sources_changed"] = changed_sources(mtimes)
    info["wall_s"] = round(time.perf_counter() - t_wall, 1)
    print(report(info, tp, dk, proj, args.markdown))
    if args.json:
        payload = {"machine": info, "throughput": tp, "dask": dk, "projection": proj,
                   "targets": verdict(tp, dk)}
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(payload, fh, indent=2, default=str)
        progress(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

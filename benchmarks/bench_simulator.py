"""Cost of the nonlinear quadrotor simulator (``lbmpc.quadrotor.simulator``): one period, and
the one-step map.

What is timed, with ``time.perf_counter`` after a warm-up:

1. ``QuadrotorSimulator.step(u)`` (25 RK4 sub-steps of 1 ms, ground and envelope checks,
   the noisy measurement), one call per period over ``--periods`` periods of a gentle
   open-loop manoeuvre around hover, for the wind given as
   - a constant 3-vector (and a constant disturbance force): the kernel's fast path;
   - a scalar callable ``f(t)`` (called at each of the 25 sub-step start times), here
     the lookup of a pre-generated gust record;
   - a :class:`lbmpc.quadrotor.simulator.SampledVectorInput` (one vectorised ``sample(times)``
     call per period), the same record;
   median, p99 and max per call (the callable's and the sampler's own time included);
2. ``propagate_many`` on ``--samples`` random (state, input) rows (tilts up to π/2):
   total time, time per row and rows per second (median of ``--repeats`` calls); and a
   single ``propagate`` call.

For reference, the pure-Python RK4 this kernel replaced took about 270 µs per period
with a constant wind and 370 µs with the callable one (medians, same script) on the
2 GHz Xeon of the development machine; the target of the compiled version is ≤ 20 µs
median with constant inputs, well below the controller's ~300 µs step. Interleaved with
the controller in a closed loop a step costs more (about 35 µs there, cold caches).

BLAS threads: set to 1 (``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS``,
``MKL_NUM_THREADS``) *before numpy is imported*, as in ``bench_step.py``.

Usage::

    .venv/bin/python benchmarks/bench_simulator.py
    .venv/bin/python benchmarks/bench_simulator.py --periods 5000 --samples 200000
    .venv/bin/python benchmarks/bench_simulator.py --json out.json

A benchmark, not a test: it asserts nothing, and its numbers depend on the machine and
its load (both reported in the header).
"""

from __future__ import annotations

import argparse
import gc
import json
import os
import sys
import time
from collections.abc import Sequence
from typing import Any

from _machine import BLAS_VARS, machine_info  # this folder (on sys.path when run as a script)

TARGET_MEDIAN_US = 20.0


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Command-line options (parsed before numpy is imported)."""
    p = argparse.ArgumentParser(description="Cost of QuadrotorSimulator.step and propagate_many.")
    p.add_argument("--periods", type=int, default=2000,
                   help="timed step() calls per wind kind (default 2000)")
    p.add_argument("--warmup", type=int, default=200,
                   help="untimed step() calls before (default 200)")
    p.add_argument("--samples", type=int, default=100_000,
                   help="rows of the propagate_many batch (default 100000)")
    p.add_argument("--repeats", type=int, default=3,
                   help="propagate_many calls, the median is reported (default 3)")
    p.add_argument("--blas-threads", type=int, default=1,
                   help="value for OPENBLAS/OMP/MKL_NUM_THREADS (default 1)")
    p.add_argument("--json", metavar="PATH", default=None, help="write the results as JSON")
    return p.parse_args(argv)


def summary_us(values: Sequence[float]) -> dict[str, float]:
    """median, p99, max and mean in microseconds."""
    import numpy as np

    a = np.asarray(values, dtype=float) * 1e6
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max()), "mean": float(a.mean())}


class GustRecord:
    """A pre-generated gust record at 1 kHz, as a Monte-Carlo campaign would draw one per
    flight (1 m/s mean along x1 plus a random sum of sinusoids of 0.05–2 Hz, about
    0.5 m/s rms per axis); ``sample`` is the vectorised lookup (a
    :class:`lbmpc.quadrotor.simulator.SampledVectorInput`), ``__call__`` the scalar one."""

    def __init__(self, seconds: float = 120.0, seed: int = 0) -> None:
        import numpy as np

        n = int(seconds * 1000)
        rng = np.random.default_rng(seed)
        t = np.arange(n) / 1000.0
        freq = rng.uniform(0.05, 2.0, (12, 3))
        phase = rng.uniform(0.0, 2.0 * np.pi, (12, 3))
        amp = 0.5 * np.sqrt(2.0 / 12.0)
        self.record = amp * np.sin(2.0 * np.pi * freq[None] * t[:, None, None] + phase).sum(axis=1)
        self.record[:, 0] += 1.0
        self.n = n

    def sample(self, times: Any) -> Any:
        import numpy as np

        return self.record[np.rint(times * 1000.0).astype(np.int64) % self.n]

    def __call__(self, t: float) -> Any:
        return self.record[round(t * 1000.0) % self.n]


def time_steps(kind: str, periods: int, warmup: int) -> dict[str, Any]:
    """Median/p99/max of ``step()`` for one kind of wind input."""
    import math

    import numpy as np

    from lbmpc.quadrotor.simulator import QuadrotorSimulator, hover_point

    gusts = GustRecord()
    wind: Any = {"constant": [1.0, 0.5, 0.0], "callable": gusts.__call__,
                 "sampled": gusts}[kind]
    force = [0.0, 0.1, 0.0] if kind == "constant" else None
    sim = QuadrotorSimulator(wind=wind, disturbance_force=force, seed=0)
    s0, u0 = hover_point(sim.truth)
    # A gentle open-loop manoeuvre: small attitude commands, thrust at hover (it drifts
    # slowly; a run that leaves the envelope is restarted, outside the timing).
    cmds = [np.array([0.02 * math.sin(0.05 * i), 0.02 * math.cos(0.07 * i), u0[2]])
            for i in range(periods + warmup)]
    sim.reset(s0)
    perf = time.perf_counter
    times: list[float] = []
    restarts = 0
    gc.collect()
    gc.disable()
    try:
        for i, u in enumerate(cmds):
            if sim.done:
                sim.reset(s0)
                restarts += 1
            t0 = perf()
            sim.step(u)
            t1 = perf()
            if i >= warmup:
                times.append(t1 - t0)
    finally:
        gc.enable()
    return {"kind": kind, "periods": len(times), "restarts": restarts, **summary_us(times)}


def time_propagate(samples: int, repeats: int) -> dict[str, Any]:
    """Throughput of ``propagate_many`` on a random box of states and inputs."""
    import numpy as np

    from lbmpc.quadrotor.simulator import propagate, propagate_many

    rng = np.random.default_rng(0)
    S = rng.uniform(-1.0, 1.0, (samples, 10)) * [2, 3, np.pi / 2, 4, 2, 3, np.pi / 2, 4, 0, 3]
    S[:, 8] = rng.uniform(0.13, 3.0, samples)
    U = np.column_stack([rng.uniform(-0.4, 0.4, (samples, 2)), rng.uniform(0.0, 18.0, samples)])
    propagate_many(S[:10], U[:10])  # load the kernel
    totals = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        propagate_many(S, U)
        totals.append(time.perf_counter() - t0)
    total = float(np.median(totals))
    single = []
    for j in range(2000):
        t0 = time.perf_counter()
        propagate(S[j % samples], U[j % samples])
        single.append(time.perf_counter() - t0)
    return {"samples": samples, "total_s": total, "per_row_us": total / samples * 1e6,
            "rows_per_s": samples / total, "propagate_single": summary_us(single)}


def print_report(info: dict[str, Any], steps: list[dict[str, Any]], prop: dict[str, Any]) -> None:
    v = info["versions"]
    print("QuadrotorSimulator benchmark")
    print(f"  date      {info['date']}")
    print(f"  machine   {info['cpu']}, nproc {info['nproc']}, load {info['loadavg_start']}")
    print(f"  platform  {info['platform']}")
    print("  versions  " + ", ".join(f"{k} {val}" for k, val in v.items()))
    print("  BLAS      " + ", ".join(f"{k}={val}" for k, val in info["blas_threads"].items()))
    print()
    print(f"step() per period [µs] (target median ≤ {TARGET_MEDIAN_US:g} µs with constant inputs)")
    print(f"  {'wind':<10} {'periods':>8} {'median':>8} {'p99':>8} {'max':>9} {'mean':>8}")
    for r in steps:
        print(f"  {r['kind']:<10} {r['periods']:>8d} {r['median']:>8.1f} {r['p99']:>8.1f} "
              f"{r['max']:>9.1f} {r['mean']:>8.1f}")
    print()
    ps = prop["propagate_single"]
    print("propagate_many (one-step map, 25 sub-steps per row)")
    print(f"  rows {prop['samples']}: {prop['total_s'] * 1e3:.1f} ms, "
          f"{prop['per_row_us']:.2f} µs/row, {prop['rows_per_s']:.3g} rows/s")
    print(f"  propagate (one row): median {ps['median']:.1f} µs, p99 {ps['p99']:.1f} µs")


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    for var in BLAS_VARS:
        os.environ[var] = str(args.blas_threads)
    if "numpy" in sys.modules:  # pragma: no cover - only when imported as a module
        print("warning: numpy was imported before the BLAS thread variables were set",
              file=sys.stderr)
    info = machine_info(("numba", "llvmlite"))
    steps = [time_steps(kind, args.periods, args.warmup)
             for kind in ("constant", "callable", "sampled")]
    prop = time_propagate(args.samples, args.repeats)
    print_report(info, steps, prop)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"machine": info, "step": steps, "propagate_many": prop}, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())

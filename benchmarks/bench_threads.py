"""The controller's step with BLAS threads left to the environment, on a busy machine.

Issue 11 ("a library for any linear system"): a program that embeds the controller does
not set ``OPENBLAS_NUM_THREADS=1`` before numpy is imported (only the ``lbmpc`` CLI does),
so OpenBLAS starts one thread per core; on a busy machine those threads fight for the
cores and the step becomes several times slower. :meth:`lbmpc.mpc.controller.LBMPCController.step`
therefore runs with one BLAS thread (``limit_blas_threads=True``, the default: the thread
count of each BLAS library is read, set to 1 for the step and restored after it).

What is measured, in a fresh process per variant (the variables are read when numpy is
imported), while a background process burns one core (``--burners N``: N of them, 0 for none):

* ``unset, limit``: the BLAS variables unset, the default controller;
* ``unset, no limit``: the BLAS variables unset, ``limit_blas_threads=False`` (the issue);
* ``env = 1``: ``OPENBLAS_NUM_THREADS=OMP_NUM_THREADS=MKL_NUM_THREADS=1`` set before numpy
  is imported, as the CLI does (the reference; the limit then only reads the counts);

each for three controllers flown in closed loop: the quadrotor LBMPC (DAQP, QP form, the
compiled per-axis path), the same in the LSQ form (the full QP through numpy), and linear
MPC with a Luenberger observer on a random 12-state, 4-input system (the issue's size).
Times are of ``ctrl.step`` alone (the plant is outside). Also printed: the cost of the
limit itself, around an empty step in a tight loop (the read, and the set and restore of
the thread counts) and in the closed loop (the quadrotor with the limit switched on and
off every 5 steps: with ``env = 1`` the difference is the reads alone, cold).

Usage::

    .venv/bin/python benchmarks/bench_threads.py            # ~1 min
    .venv/bin/python benchmarks/bench_threads.py --steps 2000 --json out.json

A benchmark, not a test: it asserts nothing; the numbers depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from collections.abc import Sequence
from typing import Any

from _machine import BLAS_VARS, loadavg, machine_info  # this folder (on sys.path as a script)

VARIANTS = {
    "unset, limit": {"env": None, "limit": True},
    "unset, no limit": {"env": None, "limit": False},
    "env = 1": {"env": "1", "limit": True},
}
CASES = ("quadrotor lbmpc qp", "quadrotor lbmpc lsq", "12x4 linear mpc")


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description="Controller step time with BLAS threads unset.")
    p.add_argument("--steps", type=int, default=600, help="timed steps per case (default 600)")
    p.add_argument("--warmup", type=int, default=30, help="untimed first steps (default 30)")
    p.add_argument("--rounds", type=int, default=3,
                   help="rounds of the variants, interleaved; the best median is kept (default 3)")
    p.add_argument("--burners", type=int, default=1,
                   help="background processes burning a core each (default 1; 0 for none)")
    p.add_argument("--json", metavar="PATH", default=None, help="write the results as JSON")
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)  # a variant's name
    return p.parse_args(argv)


# ----------------------------------------------------------------------------- worker
def _generic_case() -> tuple[Any, Any, Any]:
    """Linear MPC with a Luenberger observer on a random stable 12-state, 4-input,
    6-output system (N = 15), its plant, and a set point."""
    import numpy as np

    from lbmpc.learning.observer import LuenbergerObserver, observer_gain
    from lbmpc.model import LinearAffineModel, steady_state_parametrization
    from lbmpc.mpc.controller import LBMPCController
    from lbmpc.mpc.problem import lbmpc_parameters
    from lbmpc.simulation.plants import LinearAffinePlant

    rng = np.random.default_rng(11)
    n, m, p = 12, 4, 6
    A = rng.normal(size=(n, n))
    A *= 0.97 / max(abs(np.linalg.eigvals(A)))
    model = LinearAffineModel(A, rng.normal(size=(n, m)), rng.normal(size=(p, n)), dt=0.05)
    steady = steady_state_parametrization(model, theta_outputs=[0, 1, 2, 3])
    params = lbmpc_parameters(
        model, steady, Q=np.eye(n), R=np.eye(m), horizon=15, X=(-20 * np.ones(n), 20 * np.ones(n)),
        U=(-np.ones(m), np.ones(m)), D=(-1e-3 * np.ones(n), 1e-3 * np.ones(n)))
    obs = LuenbergerObserver(model, observer_gain(model.A, model.C, np.linspace(0.2, 0.6, n)))
    return (lambda limit: LBMPCController(params, obs, limit_blas_threads=limit),
            LinearAffinePlant(model, measurement_std=1e-4), np.full(4, 0.05))


def _time_case(case: str, limit: bool, steps: int, warmup: int) -> dict[str, Any]:
    import numpy as np

    from lbmpc.quadrotor.controllers import make_quadrotor_controller
    from lbmpc.quadrotor.scenarios import hover_state
    from lbmpc.quadrotor.simulator import QuadrotorSimulator

    if case.startswith("quadrotor"):
        form = case.rsplit(" ", 1)[1]
        ctrl = make_quadrotor_controller("lbmpc", qp_form=form)
        ctrl.limit_blas_threads = limit
        plant: Any = QuadrotorSimulator(seed=0)
        y = plant.reset(hover_state(-1.0, 0.0, 1.0), seed=0)
        sp = np.array([1.0, 0.0, 1.0])
    else:
        make, plant, sp = _generic_case()
        ctrl = make(limit)
        y = plant.reset(seed=0)
    ctrl.reset(y)
    times = []
    perf = time.perf_counter
    for i in range(steps + warmup):
        t0 = perf()
        u = ctrl.step(y, sp)
        t1 = perf()
        if i >= warmup:
            times.append(t1 - t0)
        y = plant.step(u)
        if plant.done:
            y = plant.reset(seed=i)
    a = np.asarray(times) * 1e6
    return {"median": float(np.median(a)), "p90": float(np.percentile(a, 90)),
            "p99": float(np.percentile(a, 99)), "qp_path": ctrl.qp_path, "steps": len(times)}


def _guard_cost() -> dict[str, Any]:
    """µs the limit adds to a step: ``ctrl.step`` of a controller whose work is replaced by
    nothing, with the limit minus without it (best of 7 × 20 000), with the thread counts
    as they are and with every BLAS library at 2 threads."""
    import numpy as np

    from lbmpc.mpc.controller import blas_thread_switches

    make, _, sp = _generic_case()
    ctrl = make(True)
    ctrl._step = lambda y, setpoint: None  # the limit around an empty step
    y = np.zeros(6)

    def best(limit: bool) -> float:
        ctrl.limit_blas_threads = limit
        step = ctrl.step
        out = float("inf")
        for _ in range(7):
            t0 = time.perf_counter()
            for _ in range(20_000):
                step(y, sp)
            out = min(out, (time.perf_counter() - t0) / 20_000 * 1e6)
        return out

    blas = blas_thread_switches()
    saved = [int(get()) for get, _ in blas]
    as_is = best(True) - best(False)
    for _, put in blas:
        put(2)
    forced = best(True) - best(False)
    for (_, put), k in zip(blas, saved, strict=True):
        put(k)
    return {"libraries": len(blas), "as_is": as_is, "two_threads": forced, "threads": saved}


def _interleaved(steps: int) -> dict[str, float]:
    """The default quadrotor controller in closed loop with the limit switched on and off
    every 5 steps (one process, the same load for both): median step µs of each. In the
    ``env = 1`` variant their difference is what the limit costs in the loop (cold
    caches), not in a tight loop."""
    import numpy as np

    from lbmpc.quadrotor.controllers import make_quadrotor_controller
    from lbmpc.quadrotor.scenarios import hover_state
    from lbmpc.quadrotor.simulator import QuadrotorSimulator
    from lbmpc.simulation.closed_loop import step_manoeuvre

    ctrl = make_quadrotor_controller("lbmpc")
    sim = QuadrotorSimulator(seed=0)
    sched = step_manoeuvre(low=-1.0, high=1.0, height=1.0, hold=3.5, repeats=2, settle=3.0)
    y = sim.reset(hover_state(-1.0, 0.0, 1.0), seed=0)
    ctrl.reset(y)
    times: dict[bool, list[float]] = {True: [], False: []}
    perf = time.perf_counter
    for i in range(2 * steps + 30):
        on = (i // 5) % 2 == 0
        ctrl.limit_blas_threads = on
        t0 = perf()
        u = ctrl.step(y, sched.at((i % 680) * sim.dt))
        t1 = perf()
        if i >= 30:
            times[on].append(t1 - t0)
        y = sim.step(u)
        if sim.done:
            y = sim.reset(hover_state(-1.0, 0.0, 1.0), seed=i)
            ctrl.reset(y)
    on_us, off_us = (float(np.median(times[k])) * 1e6 for k in (True, False))
    return {"on": on_us, "off": off_us, "difference": on_us - off_us}


def worker(name: str, steps: int, warmup: int) -> None:
    limit = bool(VARIANTS[name]["limit"])
    out: dict[str, Any] = {"variant": name, "env": {v: os.environ.get(v, "") for v in BLAS_VARS}}
    for case in CASES:
        out[case] = _time_case(case, limit, steps, warmup)
    out["guard_us"] = _guard_cost()
    out["interleaved_us"] = _interleaved(steps)
    print(json.dumps(out))


# ----------------------------------------------------------------------------- main
def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    if args.worker:
        worker(args.worker, args.steps, args.warmup)
        return 0
    info = machine_info(["numba", "scipy", "daqp", "threadpoolctl"])
    burners = [subprocess.Popen([sys.executable, "-c", "while True: pass"])
               for _ in range(max(0, args.burners))]
    rounds: list[dict[str, Any]] = []
    load0 = loadavg()
    try:
        # Interleaved rounds: a load that comes and goes (a shared machine) hits every
        # variant alike; per case the round with the smallest median is kept.
        for _ in range(max(1, args.rounds)):
            this: dict[str, Any] = {}
            for name, spec in VARIANTS.items():
                env = {k: v for k, v in os.environ.items() if k not in BLAS_VARS}
                if spec["env"] is not None:
                    env.update({v: str(spec["env"]) for v in BLAS_VARS})
                proc = subprocess.run(
                    [sys.executable, __file__, "--worker", name, "--steps", str(args.steps),
                     "--warmup", str(args.warmup)], env=env, capture_output=True, text=True,
                    check=True)
                this[name] = json.loads(proc.stdout.strip().splitlines()[-1])
            rounds.append(this)
    finally:
        for b in burners:
            b.terminate()
            b.wait()
    results: dict[str, Any] = {}
    for name in VARIANTS:
        best: dict[str, Any] = {c: min((r[name][c] for r in rounds), key=lambda x: x["median"])
                                for c in CASES}
        best["guard_us"] = min((r[name]["guard_us"] for r in rounds), key=lambda g: g["as_is"])
        best["interleaved_us"] = [r[name]["interleaved_us"] for r in rounds]
        results[name] = best
    print(f"{info['date']} — {info['cpu']}, nproc = {info['nproc']}, "
          f"{len(burners)} background process(es) burning a core; "
          f"load average {load0} → {loadavg()}; {args.steps} timed steps per case, best of "
          f"{len(rounds)} interleaved rounds.")
    print("Step time of ctrl.step (µs: median / p90 / p99):\n")
    width = max(len(c) for c in CASES)
    print(f"{'case':<{width}}  " + "  ".join(f"{v:>24}" for v in VARIANTS))
    for case in CASES:
        cells = []
        for v in VARIANTS:
            r = results[v][case]
            cells.append(f"{r['median']:>7.0f} /{r['p90']:>7.0f} /{r['p99']:>7.0f}")
        print(f"{case:<{width}}  " + "  ".join(f"{c:>24}" for c in cells)
              + f"   ({results['unset, limit'][case]['qp_path']})")
    print("\nCost of the limit itself (µs per step, around an empty body):")
    for v in ("unset, limit", "env = 1"):
        g = results[v]["guard_us"]
        print(f"  {v:<14} {int(g['libraries'])} BLAS libraries at {g['threads']} threads: "
              f"{g['as_is']:.2f} µs; with every library at 2 threads: {g['two_threads']:.2f} µs")
    print("\nQuadrotor LBMPC in closed loop, the limit on and off every 5 steps (median µs, "
          "per round):")
    for v in VARIANTS:
        cells = ", ".join(f"{r['on']:.1f} vs {r['off']:.1f} ({r['difference']:+.1f})"
                          for r in results[v]["interleaved_us"])
        print(f"  {v:<16} on vs off: {cells}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"machine": info, "burners": len(burners), "results": results,
                       "rounds": rounds}, fh, indent=2)
        print(f"\nwrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Time Ω for the quadrotor at α*, the bisection for α* and the whole ``lbmpc sets``: old vs new.

What is timed (``time.perf_counter``, wall clock):

1. **Ω at α*.** ``maximal_invariant_set_decoupled`` for the quadrotor (three axes, the
   options of ``lbmpc sets``: λ = 0.99, 1000 iterations, 600 s cap) at α* = 292/1024 =
   0.28515625, the α that the bisection of ``lbmpc sets`` certifies.
2. **The bisection.** ``largest_disturbance_scaling`` as ``lbmpc sets`` calls it: the
   steady-state LP screen (``steady_state_feasible``) bisected to tolerance 1e-3, then
   the full Ω computation(s) that certify α*.
3. **The whole ``lbmpc sets``**, default options, in a subprocess (``python -c`` calling
   ``lbmpc.cli.main(["sets"])``, in a temporary folder; output discarded).

"old" is ``method="reference"``, the original recursion (every iterate made
redundancy-free, one ``linprog`` per LP, bounding-box screen); "new" is the default
``method="lazy"`` (warm-started HiGHS LPs, redundancy removed once at the end). For
(3) the old run patches the two Ω functions of ``lbmpc.invariant`` to
``method="reference"`` before the CLI imports them. Everything else (notably the faster
``minimal_rpi_bounds``, whose results are bitwise the same) is today's code in both.

The script also checks that old and new give the same set: per axis (Ω is their
product), containment both ways, ``h_P(f) ≤ h_Q + 1e-9`` for every row ``f ≤ h_Q`` of
the other set, with one LP per row; the same row and iteration counts; and the same α*.

BLAS threads are set to 1 before numpy is imported (``--blas-threads``), as the ``lbmpc``
CLI does. Usage::

    .venv/bin/python benchmarks/bench_sets.py                 # new ×3, old ×1 (~5 min)
    .venv/bin/python benchmarks/bench_sets.py --no-old        # new only (~1 min)
    .venv/bin/python benchmarks/bench_sets.py --repeat 5 --old-repeat 2 --json out.json

This is a benchmark, not a test: the numbers depend on the machine and its load (the
header gives both); only the same-set check can fail (exit code 1).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from typing import Any

from _machine import BLAS_VARS, loadavg, machine_info  # this folder (on sys.path when run as a script)

ALPHA_STAR = 292 / 1024  # what the bisection of `lbmpc sets` (tol 1e-3) certifies
TARGET_OMEGA_S = 10.0
TARGET_CLI_S = 30.0
SAME_SET_TOL = 1e-9

_OLD_CLI = """
import functools, sys
import lbmpc.invariant as inv
inv.maximal_invariant_set = functools.partial(inv.maximal_invariant_set, method="reference")
inv.maximal_invariant_set_decoupled = functools.partial(
    inv.maximal_invariant_set_decoupled, method="reference")
from lbmpc.cli import main
sys.exit(main(["sets"]))
"""
_NEW_CLI = """
import sys
from lbmpc.cli import main
sys.exit(main(["sets"]))
"""


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Command-line options (parsed before numpy is imported)."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeat", type=int, default=3, help="runs of each new measurement (default 3)")
    p.add_argument("--old-repeat", type=int, default=1,
                   help="runs of each old measurement (default 1; each takes 1-3 minutes)")
    p.add_argument("--no-old", action="store_true", help="time the new code only (no same-set check)")
    p.add_argument("--no-cli", action="store_true", help="skip the `lbmpc sets` subprocess")
    p.add_argument("--blas-threads", type=int, default=1, help="BLAS threads (default 1)")
    p.add_argument("--json", metavar="PATH", default=None, help="write the results as JSON")
    return p.parse_args(argv)


def quad_problem() -> dict[str, Any]:
    """The quadrotor's model and sets, as ``lbmpc sets`` builds them."""
    from lbmpc import quadrotor as quad
    from lbmpc.sets import Box, Polytope

    return {
        "model": quad.nominal_model(), "steady": quad.steady_state(), "K": quad.gains().K_bar,
        "X": Polytope.from_bounds(quad.X_LOWER, quad.X_UPPER),
        "U": Polytope.from_bounds(quad.U_LOWER, quad.U_UPPER),
        "D": Box.symmetric(quad.D_BOUND), "axes": quad.AXES, "inputs": quad.AXIS_INPUTS,
    }


def omega(pb: dict[str, Any], alpha: float, method: str) -> Any:
    """Ω(αD) per axis, with the options of ``lbmpc sets``."""
    from lbmpc.invariant import maximal_invariant_set_decoupled, scale_set

    return maximal_invariant_set_decoupled(
        pb["model"], pb["K"], pb["X"], pb["U"], scale_set(pb["D"], alpha), pb["steady"],
        pb["axes"], pb["inputs"], (0, 1, 2), lam=0.99, max_iterations=1000, max_seconds=600.0,
        method=method,
    )


def bisection(pb: dict[str, Any], method: str) -> Any:
    """``largest_disturbance_scaling`` as ``lbmpc sets`` calls it."""
    from lbmpc.invariant import largest_disturbance_scaling, scale_set, steady_state_feasible

    def screen(a: float) -> bool:
        return bool(steady_state_feasible(pb["model"], pb["K"], pb["X"], pb["U"],
                                          scale_set(pb["D"], a), pb["steady"], lam=0.99))

    return largest_disturbance_scaling(lambda a: omega(pb, a, method), tol=1e-3, screen=screen)


def cli_run(old: bool) -> float:
    """Seconds of one ``lbmpc sets`` (default options) in a subprocess."""
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        proc = subprocess.run([sys.executable, "-c", _OLD_CLI if old else _NEW_CLI], cwd=tmp,
                              capture_output=True, text=True, check=False)
        dt = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"lbmpc sets failed ({proc.returncode}):\n{proc.stdout[-2000:]}\n"
                           f"{proc.stderr[-2000:]}")
    return dt


def timed(fn: Callable[[], Any], n: int) -> tuple[list[float], Any]:
    """Wall seconds of ``n`` calls of ``fn`` and the last result."""
    times, out = [], None
    for _ in range(n):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return times, out


def excess(P: Any, Q: Any) -> float:
    """``max_i h_P(f_i) − h_i`` over the rows ``f_i·z ≤ h_i`` of Q: ≤ tol means P ⊆ Q.

    One warm-started LP per row; a row where that says more than 1e-11 is solved again
    from scratch (``linprog``, as ``Polytope.is_subset``), whose value counts.
    """
    import numpy as np

    from lbmpc.sets import IncrementalLP, lp_max

    F, h = np.asarray(P.F), np.asarray(P.h)
    lp = IncrementalLP(P.dim)
    lp.add_rows(F, h)
    worst = -np.inf
    for f, hq in zip(np.asarray(Q.F), np.asarray(Q.h), strict=True):
        status, val, _ = lp.maximize(f)
        if status == "optimal" and val - float(hq) > 1e-11:
            status, val, _ = lp_max(f, F, h)
        if status != "optimal":
            return float("inf")
        worst = max(worst, val - float(hq))
    return float(worst)


def same_set(new: Any, old: Any) -> dict[str, Any]:
    """Containment both ways (per axis), rows, iterations and statuses of two Ω results."""
    axes = []
    for a_new, a_old in zip(new.axes, old.axes, strict=True):
        axes.append({
            "rows": [a_new.rows, a_old.rows], "iterations": [a_new.iterations, a_old.iterations],
            "new_in_old": excess(a_new.polytope, a_old.polytope),
            "old_in_new": excess(a_old.polytope, a_new.polytope),
        })
    ok = (new.status is old.status and all(
        a["rows"][0] == a["rows"][1] and a["iterations"][0] == a["iterations"][1]
        and a["new_in_old"] <= SAME_SET_TOL and a["old_in_new"] <= SAME_SET_TOL for a in axes))
    return {"ok": bool(ok), "status": [new.status.value, old.status.value], "axes": axes}


def med(xs: list[float]) -> str:
    return f"{statistics.median(xs):.2f} s" + (f" (runs {', '.join(f'{x:.2f}' for x in xs)})"
                                                if len(xs) > 1 else "")


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    for var in BLAS_VARS:  # before numpy is imported (below, inside the functions)
        os.environ[var] = str(args.blas_threads)
    info = machine_info(("lbmpc", "scipy", "highspy"))
    threads = next(iter(info["blas_threads"].values()), "?")
    print(f"{info['date']} — {info['cpu']}, nproc = {info['nproc']} ({info['usable_cores']} usable), "
          f"BLAS threads = {threads}, load average {info['loadavg_start']} at the start")
    print(", ".join(f"{k} {v}" for k, v in info["versions"].items()))
    pb = quad_problem()
    res: dict[str, Any] = {"machine": info, "alpha_star": ALPHA_STAR}
    methods = [("new", "lazy", args.repeat)] + ([] if args.no_old else [("old", "reference",
                                                                          args.old_repeat)])
    results: dict[str, Any] = {}
    for label, method, n in methods:
        print(f"\nΩ at α* = {ALPHA_STAR:.8f}, {label} (method={method!r}, {n} run(s)) ...",
              flush=True)
        t, r = timed(lambda m=method: omega(pb, ALPHA_STAR, m), n)  # type: ignore[misc]
        results[label] = r
        res[f"omega_{label}_s"] = t
        print(f"  {med(t)}; {r.status.value}, rows {[a.rows for a in r.axes]}, iterations "
              f"{[a.iterations for a in r.axes]}; load {loadavg()}", flush=True)
    for label, method, n in methods:
        print(f"\nbisection for α*, {label} ...", flush=True)
        t, s = timed(lambda m=method: bisection(pb, m), n)  # type: ignore[misc]
        res[f"bisection_{label}_s"] = t
        res[f"alpha_{label}"] = s.alpha
        print(f"  {med(t)}; α* = {s.alpha:.8f}, {len(s.history)} trials; load {loadavg()}",
              flush=True)
    if not args.no_cli:
        for label, _method, n in methods:
            print(f"\nlbmpc sets (subprocess, default options), {label} ...", flush=True)
            t = [cli_run(label == "old") for _ in range(n)]
            res[f"cli_{label}_s"] = t
            print(f"  {med(t)}; load {loadavg()}", flush=True)
    ok = True
    if "old" in results:
        chk = same_set(results["new"], results["old"])
        chk["alpha_equal"] = res["alpha_new"] == res["alpha_old"]
        ok = chk["ok"] and chk["alpha_equal"]
        res["same_set"] = chk
        print(f"\nsame set (containment both ways to {SAME_SET_TOL:g}, per axis): "
              f"{'yes' if chk['ok'] else 'NO'}; α* equal: {chk['alpha_equal']}")
        for k, a in enumerate(chk["axes"]):
            print(f"  axis {k + 1}: rows new/old {a['rows']}, iterations {a['iterations']}, "
                  f"max excess new⊆old {a['new_in_old']:.1e}, old⊆new {a['old_in_new']:.1e}")
    res["loadavg_end"] = loadavg()
    print("\nsummary (medians):")
    for what, key, target in (("Ω at α*", "omega", TARGET_OMEGA_S), ("bisection", "bisection", None),
                              ("lbmpc sets", "cli", TARGET_CLI_S)):
        if f"{key}_new_s" not in res:
            continue
        new = statistics.median(res[f"{key}_new_s"])
        line = f"  {what:11s} new {new:7.2f} s"
        if f"{key}_old_s" in res:
            old = statistics.median(res[f"{key}_old_s"])
            line += f"   old {old:7.2f} s   ×{old / new:.0f}"
        if target is not None:
            line += f"   target ≤ {target:g} s: {'met' if new <= target else 'NOT met'}"
        print(line)
    print(f"  load average {info['loadavg_start']} → {res['loadavg_end']}")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(res, fh, indent=1, default=str)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())

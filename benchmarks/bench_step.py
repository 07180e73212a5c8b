"""Per-step latency benchmark of the LBMPC controller in closed loop (issue: "Real time").

What is timed: the whole ``LBMPCController.step(y, setpoint)`` (estimate + QP update +
solve + plan), end to end with ``time.perf_counter``, at every period of the paper's step
manoeuvre flown on the nonlinear simulator (``lbmpc.quadrotor.simulator.QuadrotorSimulator``,
``lbmpc.simulation.closed_loop.step_manoeuvre``). The breakdown comes from the step's own info
(``ctrl.last``: ``t_estimate``, ``t_build``, ``t_solve``, ``t_total``); where the step is
one compiled call (the default riccati path), ``t_solve`` is that whole call and
``t_estimate``, ``t_build`` are 0.

Runs
  1. every installed QP backend × QP form (``qp``, ``lsq``) × kind (``lbmpc``, ``linear``),
     N = 15: median, p99 and max of the step, and the median breakdown;
  2. the same condensed QP (the ``W, v, U, b_L, b_U`` handed to the default solver at each
     recorded step of the default LBMPC run) as a cvxpy Parameter (DPP) problem, solved
     with OSQP and Clarabel through cvxpy: time of ``problem.solve()`` alone, as a ratio to
     our whole step (and the largest difference of the solution from ours);
  3. the step time of the default controller for N in (5, 10, 15, 30, 60).

BLAS threads: the matrices are tiny (48 variables at N = 15) and BLAS threads only fight
for the cores (measured ~10x slower on 2 cores), so this script sets
``OPENBLAS_NUM_THREADS``, ``OMP_NUM_THREADS`` and ``MKL_NUM_THREADS`` to 1 (or
``--blas-threads``) *before numpy is imported*, like the ``lbmpc`` CLI does.

Usage::

    .venv/bin/python benchmarks/bench_step.py              # full run (a few minutes)
    .venv/bin/python benchmarks/bench_step.py --quick      # short run (~1 min)
    .venv/bin/python benchmarks/bench_step.py --markdown   # README-ready tables
    .venv/bin/python benchmarks/bench_step.py --json out.json

This is a benchmark, not a test: it asserts nothing and its numbers depend on the machine
and on its load (reported in the header).
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import os
import sys
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

from _machine import BLAS_VARS, machine_info  # this folder (on sys.path when run as a script)

KINDS = ("lbmpc", "linear")
FORMS = ("qp", "lsq")
HORIZONS = (5, 10, 15, 30, 60, 120)
TARGET_MEDIAN_US = 300.0
TARGET_P99_US = 2000.0
TARGET_CVXPY_RATIO = 10.0


# ----------------------------------------------------------------------------- args
def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Command-line options (parsed before numpy is imported)."""
    p = argparse.ArgumentParser(
        description="Per-step latency of the LBMPC controller in closed loop.")
    p.add_argument("--quick", action="store_true",
                   help="short run: fewer steps per configuration (~1 min)")
    p.add_argument("--steps", type=int, default=None,
                   help="closed-loop steps per configuration (default 680, quick 200)")
    p.add_argument("--warmup", type=int, default=20,
                   help="first steps of each run left out of the statistics (default 20)")
    p.add_argument("--solvers", default=None,
                   help="comma-separated backends (default: all installed)")
    p.add_argument("--no-cvxpy", action="store_true", help="skip the cvxpy reference")
    p.add_argument("--no-scaling", action="store_true", help="skip the scaling with N")
    p.add_argument("--seed", type=int, default=0, help="simulator noise seed (default 0)")
    p.add_argument("--blas-threads", type=int, default=1,
                   help="value for OPENBLAS/OMP/MKL_NUM_THREADS (default 1)")
    p.add_argument("--json", metavar="PATH", default=None, help="write all results as JSON")
    p.add_argument("--markdown", action="store_true",
                   help="print README-ready markdown tables instead of plain text")
    p.add_argument("--from-json", metavar="PATH", default=None,
                   help="print the tables of a saved --json run instead of running")
    return p.parse_args(argv)


# ----------------------------------------------------------------------------- machine
@contextlib.contextmanager
def quiet_c_stdout() -> Iterator[None]:
    """Silence output written by C code to fd 1 (OSQP prints "Polishing not needed")."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(devnull)
        os.close(saved)


# ----------------------------------------------------------------------------- stats
def summary_us(values: Sequence[float]) -> dict[str, float]:
    """median, p99, max (and mean) in microseconds."""
    import numpy as np

    a = np.asarray(values, dtype=float) * 1e6
    if a.size == 0:
        return {"median": float("nan"), "p99": float("nan"), "max": float("nan"),
                "mean": float("nan")}
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max()), "mean": float(a.mean())}


@dataclass
class RunResult:
    """One closed-loop configuration."""

    kind: str
    solver: str
    qp_form: str
    path: str
    horizon: int
    n_var: int
    n_rows: int
    steps: int
    step: dict[str, float]
    estimate: dict[str, float]
    build: dict[str, float]
    solve: dict[str, float]
    other: dict[str, float]
    iterations_median: float
    statuses: dict[str, int]
    final_x1: float
    records: list[dict[str, Any]] = field(default_factory=list, repr=False)


def run_closed_loop_timed(
    kind: str, solver: str, qp_form: str, horizon: int, steps: int, warmup: int, seed: int,
    record: bool = False, qp_path: str = "auto",
) -> RunResult:
    """Fly the step manoeuvre and time every ``ctrl.step``."""
    import numpy as np

    from lbmpc.quadrotor.controllers import make_quadrotor_controller
    from lbmpc.quadrotor.scenarios import hover_state
    from lbmpc.quadrotor.simulator import QuadrotorSimulator
    from lbmpc.simulation.closed_loop import step_manoeuvre

    ctrl = make_quadrotor_controller(kind, horizon=horizon, solver=solver, qp_form=qp_form,
                                     qp_path=qp_path)
    sim = QuadrotorSimulator(seed=seed)
    schedule = step_manoeuvre(low=-1.0, high=1.0, height=1.0, hold=3.5, repeats=2,
                              settle=3.0)
    y = sim.reset(hover_state(-1.0, 0.0, 1.0), seed=seed)
    ctrl.reset(y)
    t_step: list[float] = []
    t_est: list[float] = []
    t_build: list[float] = []
    t_solve: list[float] = []
    t_other: list[float] = []
    iters: list[int] = []
    statuses: dict[str, int] = {}
    records: list[dict[str, Any]] = []
    solver_obj = ctrl.qp_solver
    gc.collect()
    perf = time.perf_counter
    for i in range(steps):
        sp = schedule.at(i * sim.dt)
        t0 = perf()
        u = ctrl.step(y, sp)
        t1 = perf()
        info = ctrl.last
        assert info is not None
        if i >= warmup:
            t_step.append(t1 - t0)
            t_est.append(info.t_estimate)
            t_build.append(info.t_build)
            t_solve.append(info.t_solve)
            t_other.append(max(info.t_total - info.t_estimate - info.t_build - info.t_solve,
                               0.0))
            iters.append(info.iterations)
            key = str(info.status)
            statuses[key] = statuses.get(key, 0) + 1
            res = ctrl.last_qp_result
            if record and res is not None and res.x is not None:
                data = solver_obj.qp_data()
                records.append({"W": data.W, "v": data.v, "b_L": data.b_L, "b_U": data.b_U,
                                "x": np.array(res.x), "t_step": t1 - t0})
        y = sim.step(u)
        if sim.done:
            break
    return RunResult(
        kind=kind, solver=solver, qp_form=qp_form, path=ctrl.qp_path, horizon=horizon,
        n_var=ctrl.qp.n_var,
        n_rows=int(ctrl.qp.U.shape[0]), steps=len(t_step), step=summary_us(t_step),
        estimate=summary_us(t_est), build=summary_us(t_build), solve=summary_us(t_solve),
        other=summary_us(t_other),
        iterations_median=float(np.median(iters)) if iters else float("nan"),
        statuses=statuses, final_x1=float(sim.state[0]), records=records,
    )


# ----------------------------------------------------------------------------- cvxpy
def cvxpy_reference(U: Any, records: list[dict[str, Any]], solver: str) -> dict[str, Any]:
    """The recorded QPs as one cvxpy Parameter (DPP) problem; time ``problem.solve()``.

    ``½ μ'Wμ + v'μ`` is written ``½‖Rμ‖² + v'μ`` with ``R'R = W`` (a Parameter; the
    Cholesky factor is computed outside the timed call), ``b_L ≤ Uμ ≤ b_U`` on the finite
    sides only (the pattern of finite sides does not change along a run).
    """
    import cvxpy as cp
    import numpy as np

    n = U.shape[1]
    first = records[0]
    lo_rows = np.flatnonzero(np.isfinite(first["b_L"]))
    hi_rows = np.flatnonzero(np.isfinite(first["b_U"]))
    mu = cp.Variable(n)
    R = cp.Parameter((n, n))
    v = cp.Parameter(n)
    bl = cp.Parameter(lo_rows.size)
    bu = cp.Parameter(hi_rows.size)
    cons = []
    if lo_rows.size:
        cons.append(U[lo_rows] @ mu >= bl)
    if hi_rows.size:
        cons.append(U[hi_rows] @ mu <= bu)
    prob = cp.Problem(cp.Minimize(0.5 * cp.sum_squares(R @ mu) + v @ mu), cons)
    if not prob.is_dpp():  # pragma: no cover - guards the formulation
        raise RuntimeError("the cvxpy reference problem is not DPP")
    times: list[float] = []
    first_solve = float("nan")
    max_dx = 0.0
    failures = 0
    perf = time.perf_counter
    for k, rec in enumerate(records):
        R.value = np.linalg.cholesky(rec["W"]).T
        v.value = rec["v"]
        bl.value = rec["b_L"][lo_rows]
        bu.value = rec["b_U"][hi_rows]
        t0 = perf()
        try:
            prob.solve(solver=solver)
        except cp.error.SolverError:
            failures += 1
            continue
        dt = perf() - t0
        if k == 0:
            first_solve = dt  # includes the one-off canonicalisation
            continue
        times.append(dt)
        if mu.value is None or prob.status not in ("optimal", "optimal_inaccurate"):
            failures += 1
            continue
        max_dx = max(max_dx, float(np.max(np.abs(mu.value - rec["x"]))))
    return {"solver": solver, "solves": len(times), "solve": summary_us(times),
            "first_solve_us": first_solve * 1e6, "max_abs_dmu": max_dx,
            "failures": failures}


# ----------------------------------------------------------------------------- report
def _fmt(x: float) -> str:
    if x != x:  # NaN
        return "—"
    return f"{x:,.0f}" if x < 1e5 else f"{x:.3g}"


def step_table(runs: list[RunResult], markdown: bool) -> str:
    """The solver × form × kind table."""
    head = ["kind", "solver", "form", "path", "median µs", "p99 µs", "max µs", "estimate",
            "QP update", "solve", "other", "iters", "fallbacks"]
    rows = []
    for r in runs:
        fb = sum(v for k, v in r.statuses.items() if k != "optimal")
        solver = "riccati" if r.path == "riccati" else r.solver
        rows.append([r.kind, solver, r.qp_form, r.path, _fmt(r.step["median"]),
                     _fmt(r.step["p99"]),
                     _fmt(r.step["max"]), _fmt(r.estimate["median"]), _fmt(r.build["median"]),
                     _fmt(r.solve["median"]), _fmt(r.other["median"]),
                     f"{r.iterations_median:g}", str(fb)])
    return _table(head, rows, markdown, n_left=4)


def scaling_table(runs: list[RunResult], markdown: bool) -> str:
    """Step time against N."""
    head = ["kind", "path", "N", "variables", "QP rows", "median µs", "p99 µs", "max µs",
            "QP update", "solve"]
    rows = [[r.kind, r.path, str(r.horizon), str(r.n_var), str(r.n_rows), _fmt(r.step["median"]),
             _fmt(r.step["p99"]), _fmt(r.step["max"]), _fmt(r.build["median"]),
             _fmt(r.solve["median"])] for r in runs]
    return _table(head, rows, markdown, n_left=2)


def cvxpy_table(ref: RunResult, cvx: list[dict[str, Any]], markdown: bool) -> str:
    """cvxpy solve time against our whole step."""
    head = ["formulation", "median µs", "p99 µs", "max µs", "ratio to our step (median)",
            "max abs Δμ"]
    rows = [[f"lbmpc.step ({ref.path} path), whole step", _fmt(ref.step["median"]),
             _fmt(ref.step["p99"]), _fmt(ref.step["max"]), "1", "—"]]
    for c in cvx:
        ratio = c["solve"]["median"] / ref.step["median"]
        rows.append([f"cvxpy + {c['solver']}, problem.solve() only", _fmt(c["solve"]["median"]),
                     _fmt(c["solve"]["p99"]), _fmt(c["solve"]["max"]), f"{ratio:.1f}×",
                     f"{c['max_abs_dmu']:.1e}"])
    return _table(head, rows, markdown, n_left=1)


def _table(head: list[str], rows: list[list[str]], markdown: bool, n_left: int = 3) -> str:
    if markdown:
        lines = ["| " + " | ".join(head) + " |",
                 "|" + "|".join("---" if i < n_left else "---:" for i in range(len(head)))
                 + "|"]
        lines += ["| " + " | ".join(r) + " |" for r in rows]
        return "\n".join(lines)
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h)
              for i, h in enumerate(head)]
    fmt = "  ".join(f"{{:<{w}}}" if i < n_left else f"{{:>{w}}}"
                    for i, w in enumerate(widths))
    return "\n".join([fmt.format(*head), fmt.format(*["-" * w for w in widths])]
                     + [fmt.format(*r) for r in rows])


def verdict(default: RunResult, cvx: list[dict[str, Any]]) -> list[str]:
    """The issue's targets against the default controller."""
    med, p99 = default.step["median"], default.step["p99"]
    out = [f"median {med:.0f} µs (target ≤ {TARGET_MEDIAN_US:.0f}): "
           f"{'met' if med <= TARGET_MEDIAN_US else 'NOT met'}",
           f"p99 {p99:.0f} µs (target ≤ {TARGET_P99_US:.0f}): "
           f"{'met' if p99 <= TARGET_P99_US else 'NOT met'}"]
    for c in cvx:
        ratio = c["solve"]["median"] / med
        out.append(f"vs cvxpy+{c['solver']}: {ratio:.1f}× faster (target ≥ "
                   f"{TARGET_CVXPY_RATIO:.0f}×): {'met' if ratio >= TARGET_CVXPY_RATIO else 'NOT met'}")
    return out


def report(info: dict[str, Any], runs: list[RunResult], cvx: list[dict[str, Any]],
           scaling: list[RunResult], default_solver: str, md: bool) -> str:
    """The header, the three tables and the verdict on the targets."""
    default = next(r for r in runs if r.kind == "lbmpc" and r.solver == default_solver
                   and r.qp_form == "qp" and r.path == "riccati")
    threads = next(iter(info["blas_threads"].values()), "?")
    out = []
    head = (f"{info['date']} — {info['cpu']}, nproc = {info['nproc']}, "
            f"BLAS threads = {threads} (OPENBLAS/OMP/MKL_NUM_THREADS set before "
            f"numpy is imported), load average {info['loadavg_start']} → "
            f"{info['loadavg_end']}; {info['steps_per_run']} closed-loop steps per "
            f"configuration after {info['warmup']} warm-up steps; wall {info['wall_s']} s.")
    vers = ", ".join(f"{k} {v}" for k, v in info["versions"].items())
    out += [head, vers, ""]
    out += ["Whole controller step, N = 15 (µs; estimate / QP update / solve / other are "
            "medians of the step's own breakdown):", "", step_table(runs, md), ""]
    if cvx:
        out += [f"The same QP through cvxpy ({cvx[0]['solves']} recorded steps of the default "
                "controller; the first solve, which compiles the problem, left out; ratio = "
                "cvxpy median / our whole-step median):", "", cvxpy_table(default, cvx, md), ""]
    if scaling:
        out += [f"Scaling with N ({default_solver}, QP form):", "",
                scaling_table(scaling, md), ""]
    out += ["Targets (default controller: lbmpc, "
            f"{default_solver}, qp, N = 15):"] + [f"  - {s}" for s in verdict(default, cvx)]
    return "\n".join(out)


# ----------------------------------------------------------------------------- main
def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    for var in BLAS_VARS:  # before numpy is imported (below, inside the functions)
        os.environ[var] = str(args.blas_threads)
    if "numpy" in sys.modules:  # pragma: no cover - e.g. imported as a module
        print("warning: numpy was imported before the BLAS thread count was set",
              file=sys.stderr)
    from lbmpc.solvers import DEFAULT_SOLVER, available_solvers

    if args.from_json:
        with open(args.from_json, encoding="utf-8") as fh:
            saved = json.load(fh)
        # Runs saved before the QP paths existed were on the per-axis DAQP path.
        runs_ = [RunResult(**{"path": "per_group", **r}) for r in saved["runs"]]
        scaling_ = [RunResult(**{"path": "per_group", **r}) for r in saved["scaling"]]
        print(report(saved["machine"], runs_, saved["cvxpy"], scaling_, DEFAULT_SOLVER,
                     args.markdown))
        return 0
    steps = args.steps or (200 if args.quick else 680)
    warmup = min(args.warmup, steps // 4)
    solvers = available_solvers() if args.solvers is None else tuple(
        s.strip() for s in args.solvers.split(",") if s.strip())
    info = machine_info(("scipy", "numba", "daqp", "quadprog", "osqp", "clarabel", "cvxpy"))
    t_wall = time.perf_counter()
    runs: list[RunResult] = []
    scaling: list[RunResult] = []
    cvx: list[dict[str, Any]] = []
    progress = sys.stderr
    with quiet_c_stdout():
        for kind in KINDS:
            for solver in solvers:
                for form in FORMS:
                    print(f"  {kind:6s} {solver:9s} {form:4s} ...", file=progress, flush=True)
                    runs.append(run_closed_loop_timed(kind, solver, form, 15, steps + warmup,
                                                      warmup, args.seed))
                    if solver == DEFAULT_SOLVER and form == "qp":  # DAQP on each axis's QP
                        runs.append(run_closed_loop_timed(kind, solver, form, 15,
                                                          steps + warmup, warmup, args.seed,
                                                          qp_path="per_group"))
        default = next(r for r in runs if r.kind == "lbmpc" and r.solver == DEFAULT_SOLVER
                       and r.qp_form == "qp" and r.path == "riccati")
        if not args.no_cvxpy:
            from lbmpc.quadrotor.controllers import make_quadrotor_controller

            # A separate, untimed run of the default controller records its QPs (copying
            # them inside the timed run would disturb its caches).
            n_rec = 100 if args.quick else 300
            recs = run_closed_loop_timed("lbmpc", DEFAULT_SOLVER, "qp", 15, n_rec + warmup,
                                         warmup, args.seed, record=True).records
            U = make_quadrotor_controller("lbmpc").qp.U
            import cvxpy as cp

            for name in ("OSQP", "CLARABEL"):
                if name in cp.installed_solvers():
                    print(f"  cvxpy  {name} ...", file=progress, flush=True)
                    cvx.append(cvxpy_reference(U, recs, name))
        if not args.no_scaling:
            for kind in KINDS:
                for N in HORIZONS:
                    print(f"  {kind:6s} N={N} ...", file=progress, flush=True)
                    scaling.append(run_closed_loop_timed(
                        kind, DEFAULT_SOLVER, "qp", N, (steps if N <= 30 else steps // 2)
                        + warmup, warmup, args.seed))
    info["loadavg_end"] = [round(x, 2) for x in os.getloadavg()] if hasattr(
        os, "getloadavg") else []
    info["wall_s"] = round(time.perf_counter() - t_wall, 1)
    info["steps_per_run"] = steps
    info["warmup"] = warmup
    print(report(info, runs, cvx, scaling, DEFAULT_SOLVER, args.markdown))
    if args.json:
        payload = {"machine": info, "runs": [_strip(r) for r in runs],
                   "cvxpy": cvx, "scaling": [_strip(r) for r in scaling],
                   "targets": verdict(default, cvx)}
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(payload, fh, indent=2)
        print(f"\nwrote {args.json}", file=progress)
    return 0


def _strip(r: RunResult) -> dict[str, Any]:
    return {k: v for k, v in vars(r).items() if k != "records"}


if __name__ == "__main__":
    raise SystemExit(main())

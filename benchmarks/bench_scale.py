"""How the QP paths scale: the horizon, bigger systems, the step item by item, peers.

Four parts (``--parts ABCD``, default all):

A. **Scaling with the horizon.** The quadrotor's LBMPC and linear MPC
   (``lbmpc.quadrotor.controllers.make_quadrotor_controller``, default preset) for
   N in (10, 15, 30, 60, 120), each on the paths ``qp_path="riccati"`` (the O(N) dual
   active set with Riccati Hessian solves, :mod:`lbmpc.mpc.riccati`) and
   ``qp_path="per_group"`` (DAQP on each axis's condensed QP, :mod:`lbmpc.mpc.decoupled`).
   The two controllers fly *interleaved* in one loop: one simulator
   (``lbmpc.quadrotor.simulator.QuadrotorSimulator``, the paper's step manoeuvre of
   ``lbmpc.simulation.closed_loop.step_manoeuvre``) is driven by the riccati controller's
   command, both controllers get the same measurement and set point every period and
   each ``ctrl.step`` is timed with ``time.perf_counter`` (which of the two steps first
   alternates from one period to the next), so machine-load drift hits both alike.
   Reported per (kind, N, path): median / p99 / max of the whole step, the medians of the
   step's own ``t_build`` and ``t_solve`` and of the solver's compiled call alone
   (``ctrl.last_qp_result.solve_time``: the time around ``_riccati_kernels.solve_groups``,
   or around the groups' ``daqp.Model.solve`` calls), the ratio per_group / riccati and the
   largest |u_riccati − u_per_group| over the run.
B. **Bigger generic systems.** A chain of k carts coupled by springs (walls at both
   ends; the QP does not separate: one group), n = 2k states, m = k forces, θ = the k
   positions, N = 15, so N·k + k = 16, 48, 128 QP variables for k = 1, 3, 8; an affine
   oracle with one ``H`` and one ``z`` entry per cart velocity row (±0.02) learned by the
   dual EKF; the plant (``lbmpc.simulation.plants.LinearAffinePlant``) has a constant
   unmodelled force of 0.01 m/s per step on every cart. Paths ``riccati``, ``per_group``
   (the one-group DAQP path; refused above 64 variables, then skipped) and ``full`` (DAQP
   on the full condensed QP, formed with numpy), interleaved like A. Then, at the final
   state of each run, what a change of the learned model costs on each path (the
   controller's own QP path object, with the learned model alternated between the
   current one and one 1e-6 away on a learned entry): ``set_learned`` + ``update`` +
   ``solve`` against ``update`` + ``solve`` with the model unchanged. That is where the
   paths part ways: with the dual EKF learning, the model changes at every step.
C. **The default step against its bare solver, and item by item.** The default
   quadrotor controller's flight of the step manoeuvre (lbmpc, N = 15, riccati: its step
   one compiled call) is recorded, and its measurements and set points are replayed to
   the default controller (step timed) and to a twin that runs the same step as Python
   between its kernels (``ctrl._compiled = None``; the same commands bit for bit, so the
   same QPs, checked) with ``lbmpc.mpc._riccati_kernels.solve_groups`` timed as
   ``lbmpc.mpc.riccati`` calls it (``_rk.solve_groups``, patched only while the twin
   steps): the bare solver. The two take turns by blocks of 20 steps (each its steps in
   order, as a control loop; both in the machine's same regimes); the ratio is that of
   the medians. Then the Python step item by item: a twin
   with timers around its parts (bound methods replaced on the instance: ``_estimate``,
   ``_disturbance``, ``_input_box``, ``_admissible``, ``_use_beta``, ``_target``,
   ``_path.update``, ``_path.solve``, ``_path.violation``, ``estimator.update``; the
   plan's rollouts are not in the step: an info computes them when they are read) and
   around the bare solver call, and an uninstrumented twin flown interleaved in the same
   loop (same measurements), which shows what the timers cost; their overhead is also
   measured on an empty function and subtracted. The same for the per_group path, whose
   bare solver work is ``DecoupledDAQP.update`` + ``DecoupledDAQP.solve``.
D. **Peers on the same QPs.** A separate, untimed pass of the riccati LBMPC at N = 15
   and 60 records each step's condensed QP (``ctrl.qp_solver.qp_data()``, O(N³), hence
   not in a timed loop), its solution, the step's x̂, target, set point, learned model
   and the bound shift Δ the solver got (``ctrl.qp_solver.update`` wrapped). Timed per
   recorded QP: (1) DAQP on the dense condensed QP (one ``daqp.Model``, per step
   ``update(H, f, bupper, blower)`` + ``solve()``); (2) OSQP on the uncondensed sparse
   MPC problem written out here (learned and nominal predictions as equality rows, the
   rows of (15) as inequality rows; per step ``update(q, l, u, Ax)`` + ``solve()``,
   eps 1e-8, polishing on, warm start on); (3) the cvxpy formulations of
   ``bench_step.py`` (``cvxpy_reference``) on the same recorded QPs. Ratios are to our
   whole step and to our bare solver call at the same N (from part A when it ran).

BLAS threads are set to 1 (``--blas-threads``) before numpy is imported, as in
``bench_step.py``. Private attributes of the controller (``ctrl._path``,
``ctrl._estimate``, ...) are used in this script only, to time the step's parts.

Usage::

    .venv/bin/python benchmarks/bench_scale.py               # full run (~1.5 min, 2 cores)
    .venv/bin/python benchmarks/bench_scale.py --quick       # short run (~35 s)
    .venv/bin/python benchmarks/bench_scale.py --parts AC    # some parts only
    .venv/bin/python benchmarks/bench_scale.py --markdown --json out.json
    .venv/bin/python benchmarks/bench_scale.py --from-json out.json --markdown

This is a benchmark, not a test: it asserts nothing and its numbers depend on the machine
and on its load (reported in the header).
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import json
import math
import os
import sys
import time
import warnings
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import Any

from _machine import BLAS_VARS, loadavg, machine_info  # this folder (on sys.path as a script)

HORIZONS = (10, 15, 30, 60, 120)
QUICK_HORIZONS = (15, 60, 120)
KINDS = ("lbmpc", "linear")
PATHS_A = ("riccati", "per_group")
CARTS = (1, 3, 8)
PATHS_B = ("riccati", "per_group", "full")
PEER_HORIZONS = (15, 60)
#: The issue's target for part C: the default step within this factor of its solver work.
TARGET_STEP_OVER_BARE = 1.5

SRC = Path(__file__).resolve().parent.parent / "src" / "lbmpc"


# ----------------------------------------------------------------------------- args
def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    """Command-line options (parsed before numpy is imported)."""
    p = argparse.ArgumentParser(description="Scaling of the LBMPC QP paths (N, system size), "
                                "the default step item by item, and peers on the same QPs.")
    p.add_argument("--quick", action="store_true",
                   help="short run: N in (15, 60, 120), fewer steps and records (~35 s)")
    p.add_argument("--parts", default="ABCD", help="which parts to run (default ABCD)")
    p.add_argument("--steps", type=int, default=None,
                   help="closed-loop steps per configuration of A and C (default 680 = the "
                        "whole manoeuvre, quick 200)")
    p.add_argument("--cart-steps", type=int, default=None,
                   help="closed-loop steps per cart chain in B (default 600, quick 200)")
    p.add_argument("--records", type=int, default=None,
                   help="recorded QPs per horizon in D (default 300, quick 80)")
    p.add_argument("--cvxpy-records", type=int, default=None,
                   help="of which solved through cvxpy at N = 15, a fifth of that (at "
                        "least 10) at N = 60 (default 150, quick 40)")
    p.add_argument("--warmup", type=int, default=20,
                   help="first steps of each run left out of the statistics (default 20)")
    p.add_argument("--no-cvxpy", action="store_true", help="skip the cvxpy peers of D")
    p.add_argument("--seed", type=int, default=0, help="simulator noise seed (default 0)")
    p.add_argument("--blas-threads", type=int, default=1,
                   help="value for OPENBLAS/OMP/MKL_NUM_THREADS (default 1)")
    p.add_argument("--json", metavar="PATH", default=None, help="write all results as JSON")
    p.add_argument("--markdown", action="store_true",
                   help="print README-ready markdown tables instead of plain text")
    p.add_argument("--from-json", metavar="PATH", default=None,
                   help="print the tables of a saved --json run instead of running")
    return p.parse_args(argv)


# ----------------------------------------------------------------------------- helpers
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


def stats_us(values: Sequence[float]) -> dict[str, float]:
    """median, p99, max and mean of durations in seconds, in microseconds."""
    import numpy as np

    a = np.asarray(values, dtype=float) * 1e6
    if a.size == 0:
        nan = float("nan")
        return {"median": nan, "p99": nan, "max": nan, "mean": nan, "n": 0}
    return {"median": float(np.median(a)), "p99": float(np.percentile(a, 99)),
            "max": float(a.max()), "mean": float(a.mean()), "n": int(a.size)}


def _median(values: Sequence[float], scale: float = 1e6) -> float:
    import numpy as np

    return float(np.median(values)) * scale if len(values) else float("nan")


def _count(d: dict[str, int], key: str) -> None:
    d[key] = d.get(key, 0) + 1


def progress(msg: str) -> None:
    """One line of progress on stderr (the tables go to stdout)."""
    print(msg, file=sys.stderr, flush=True)


def src_state() -> dict[str, float]:
    """Modification time of every source file of lbmpc (to warn when it changed)."""
    return {str(p.relative_to(SRC)): p.stat().st_mtime for p in SRC.rglob("*.py")}


class _Silence(contextlib.AbstractContextManager[None]):
    """The controller's run-time warnings off (fallbacks are counted in the statuses)."""

    def __enter__(self) -> None:
        from lbmpc.mpc.controller import LBMPCWarning

        self._cm = warnings.catch_warnings()
        self._cm.__enter__()
        warnings.simplefilter("ignore", LBMPCWarning)

    def __exit__(self, *exc: Any) -> None:
        self._cm.__exit__(*exc)


# ----------------------------------------------------------------------------- interleaved loop
def fly_interleaved(ctrls: dict[str, Any], plant: Any, y0: Any, setpoint: Callable[[int], Any],
                    steps: int, warmup: int, lead: str) -> dict[str, Any]:
    """Fly ``ctrls`` on one plant driven by ``ctrls[lead]``'s command, interleaved.

    Every period each controller gets the same measurement and set point and its
    ``step`` is timed (the order alternates between periods). Returns the per-path
    samples (after ``warmup``) and the largest command differences from ``lead``.
    """
    import copy

    import numpy as np

    names = list(ctrls)
    samples: dict[str, dict[str, Any]] = {
        p: {"step": [], "build": [], "solve": [], "bare": [], "iters": [], "statuses": {}}
        for p in names}
    max_du = {p: 0.0 for p in names if p != lead}
    max_du_opt = {p: 0.0 for p in names if p != lead}
    # A controller whose step is one compiled call cannot time its solver alone: a twin
    # that runs the same step as Python between the kernels (bit for bit the same
    # commands, hence QPs) replays the flight's measurements after it, alone (stepped in
    # the loop, its work would sit between the timed steps), and gives its bare solver.
    twins = {}
    for p, c in ctrls.items():
        if getattr(c, "_compiled", None) is not None:
            twins[p] = copy.deepcopy(c)
            twins[p]._compiled = None
    y = y0
    for c in ctrls.values():
        c.reset(y)
    flown: list[tuple[Any, Any]] = []
    commands: dict[str, list[Any]] = {p: [] for p in twins}
    perf = time.perf_counter
    done = 0
    gc.collect()
    for i in range(steps):
        sp = setpoint(i)
        us: dict[str, Any] = {}
        for p in (names if i % 2 == 0 else names[::-1]):
            c = ctrls[p]
            t0 = perf()
            u = c.step(y, sp)
            t1 = perf()
            us[p] = u
            if p in twins:
                commands[p].append(u)
            if i >= warmup:
                s = samples[p]
                info = c.last
                s["step"].append(t1 - t0)
                s["build"].append(info.t_build)
                s["solve"].append(info.t_solve)
                res = c.last_qp_result
                if p not in twins and res is not None and res.solve_time == res.solve_time:
                    s["bare"].append(res.solve_time)
                s["iters"].append(info.iterations)
                _count(s["statuses"], str(info.status))
        if i >= warmup:
            all_opt = all(str(ctrls[p].last.status) == "optimal" for p in names)
            for p in max_du:
                d = float(np.max(np.abs(us[p] - us[lead])))
                max_du[p] = max(max_du[p], d)
                if all_opt:
                    max_du_opt[p] = max(max_du_opt[p], d)
        flown.append((np.array(y), np.array(sp)))
        y = plant.step(us[lead])
        done = i + 1
        if plant.done:
            break
    for p, twin in twins.items():
        twin.reset(flown[0][0])
        for i, (yi, spi) in enumerate(flown):
            u = twin.step(yi, spi)
            # The same commands bit for bit, hence the same QPs (else no bare times).
            if not np.array_equal(u, commands[p][i]):
                samples[p]["bare"].clear()
                break
            res = twin.last_qp_result
            if i >= warmup and res is not None and res.solve_time == res.solve_time:
                samples[p]["bare"].append(res.solve_time)
    return {"samples": samples, "max_du": max_du, "max_du_optimal": max_du_opt,
            "steps_flown": done}


def _path_summary(ctrl: Any, s: dict[str, Any], construct_s: float) -> dict[str, Any]:
    import numpy as np

    return {"qp_path": ctrl.qp_path, "solver": type(ctrl.qp_solver).__name__,
            "construct_s": round(construct_s, 3), "step": stats_us(s["step"]),
            "build_median": _median(s["build"]), "solve_median": _median(s["solve"]),
            "bare": stats_us(s["bare"]),
            "iterations_median": float(np.median(s["iters"])) if s["iters"] else float("nan"),
            "statuses": s["statuses"],
            "step_us": [round(t * 1e6, 1) for t in s["step"]]}  # every step, for drift checks


# ----------------------------------------------------------------------------- part A
def quadrotor_setup(seed: int) -> tuple[Any, Any, Any]:
    """The simulator, the step manoeuvre and the first measurement of the benchmarks."""
    from lbmpc.quadrotor.scenarios import hover_state
    from lbmpc.quadrotor.simulator import QuadrotorSimulator
    from lbmpc.simulation.closed_loop import step_manoeuvre

    sim = QuadrotorSimulator(seed=seed)
    sched = step_manoeuvre(low=-1.0, high=1.0, height=1.0, hold=3.5, repeats=2, settle=3.0)
    y = sim.reset(hover_state(-1.0, 0.0, 1.0), seed=seed)
    return sim, sched, y


def run_horizon(kind: str, N: int, steps: int, warmup: int, seed: int,
                paths: Sequence[str] = PATHS_A) -> dict[str, Any]:
    """One (kind, N): the paths flown interleaved on the quadrotor (part A)."""
    from lbmpc.quadrotor.controllers import make_quadrotor_controller

    ctrls: dict[str, Any] = {}
    ctor: dict[str, float] = {}
    for p in paths:
        t0 = time.perf_counter()
        ctrls[p] = make_quadrotor_controller(kind, horizon=N, qp_path=p)
        ctor[p] = time.perf_counter() - t0
    sim, sched, y = quadrotor_setup(seed)
    dt = sim.dt
    with _Silence():
        out = fly_interleaved(ctrls, sim, y, lambda i: sched.at(i * dt), steps, warmup,
                              lead=paths[0])
    first = ctrls[paths[0]]
    res = {"kind": kind, "N": N, "n_var": int(first.qp_groups.qp.n_var),
           "n_rows": int(first.qp_groups.qp.U.shape[0]), "steps": out["steps_flown"] - warmup,
           "paths": {p: _path_summary(ctrls[p], out["samples"][p], ctor[p]) for p in paths},
           "max_abs_du": out["max_du"], "max_abs_du_all_optimal": out["max_du_optimal"],
           "final_x1": float(sim.state[0])}
    base = res["paths"][paths[0]]["step"]
    res["ratio_median"] = {p: res["paths"][p]["step"]["median"] / base["median"]
                           for p in paths[1:]}
    res["ratio_p99"] = {p: res["paths"][p]["step"]["p99"] / base["p99"] for p in paths[1:]}
    return res


def run_horizon_scaling(horizons: Sequence[int] = HORIZONS, kinds: Sequence[str] = KINDS,
                        steps: int = 680, warmup: int = 20, seed: int = 0) -> dict[str, Any]:
    """Part A: every (kind, N), riccati and per_group interleaved."""
    runs = []
    for kind in kinds:
        for N in horizons:
            progress(f"  A  {kind:6s} N={N:<4d} riccati | per_group ...")
            t0 = time.perf_counter()
            runs.append(run_horizon(kind, N, steps, warmup, seed))
            runs[-1]["wall_s"] = round(time.perf_counter() - t0, 1)
    return {"horizons": list(horizons), "kinds": list(kinds), "steps": steps,
            "warmup": warmup, "runs": runs}


# ----------------------------------------------------------------------------- part B
def cart_chain_model(k: int, dt: float = 0.05, spring: float = 1.0, damping: float = 0.1,
                     mass: float = 1.0) -> Any:
    """k carts on a line, neighbours (and the two walls) joined by springs; states
    (p_1, v_1, …, p_k, v_k), a force on each cart, the positions measured."""
    import numpy as np

    from lbmpc.model import LinearAffineModel

    n = 2 * k
    A = np.zeros((n, n))
    B = np.zeros((n, k))
    for i in range(k):
        p, v = 2 * i, 2 * i + 1
        A[p, v] = 1.0
        A[v, p] = -2.0 * spring / mass
        if i > 0:
            A[v, 2 * (i - 1)] = spring / mass
        if i < k - 1:
            A[v, 2 * (i + 1)] = spring / mass
        A[v, v] = -damping / mass
        B[v, i] = 1.0 / mass
    C = np.zeros((k, n))
    C[np.arange(k), 2 * np.arange(k)] = 1.0
    return LinearAffineModel.from_continuous(A, B, C, dt=dt)


def cart_chain_controller(k: int, path: str, horizon: int = 15, kind: str = "lbmpc") -> Any:
    """LBMPC of the cart chain on QP path ``path`` (dual EKF, H and z learned per cart), or
    (``kind="linear"``) linear MPC of it with a Luenberger observer (no oracle)."""
    import numpy as np

    from lbmpc.learning.dual_ekf import DualEKF, EKFTuning
    from lbmpc.learning.observer import LuenbergerObserver, observer_gain
    from lbmpc.learning.oracle import AffineOracle, OracleEntry, OracleParameter
    from lbmpc.model import steady_state_parametrization
    from lbmpc.mpc.controller import LBMPCController
    from lbmpc.mpc.problem import lbmpc_parameters

    model = cart_chain_model(k)
    n = 2 * k
    steady = steady_state_parametrization(model, theta_outputs=range(k))
    params = lbmpc_parameters(
        model, steady, Q=np.diag(np.tile([10.0, 1.0], k)), R=0.1 * np.eye(k),
        X=(np.tile([-2.0, -1.5], k), np.tile([2.0, 1.5], k)),
        U=(np.full(k, -3.0), np.full(k, 3.0)),
        D=(-np.tile([0.002, 0.01], k), np.tile([0.002, 0.01], k)), horizon=horizon)
    with warnings.catch_warnings():  # place_poles' robustness iteration (poles are placed)
        warnings.simplefilter("ignore", UserWarning)
        L = observer_gain(model.A, model.C, [0.5] * k + [0.6] * k)
    if kind == "linear":
        return LBMPCController(params, LuenbergerObserver(model, L), qp_path=path)
    entries = []
    for i in range(k):
        entries.append(OracleParameter(f"dH{i}", (OracleEntry("H", 2 * i + 1, i),), -0.02, 0.02))
        entries.append(OracleParameter(f"dz{i}", (OracleEntry("z", 2 * i + 1),), -0.02, 0.02))
    oracle = AffineOracle(n, k, tuple(entries))
    p = len(entries)
    tuning = EKFTuning(Xi=1e-4 * np.eye(k), P2_0=np.zeros((n, p)), P3_0=1e-5 * np.eye(p),
                       Upsilon=1e-7 * np.eye(p))
    ekf = DualEKF(model, oracle, L, tuning)
    return LBMPCController(params, ekf, oracle, qp_path=path)


def model_change_costs(ctrl: Any, reps: int) -> dict[str, Any]:
    """What a change of the learned model costs on ``ctrl``'s QP path, at its last step.

    The path object's own calls, repeated ``reps`` times each way: ``update`` (model
    unchanged) + ``solve``, and ``set_learned`` + ``update`` (model changed) + ``solve``
    with the learned model alternated between the current one and one 1e-6 away on a
    learned entry (so that every call refactors). ``bare`` is the solver's compiled call
    alone (``QPResult.solve_time``). Leaves the controller at its learned model.
    """
    import numpy as np

    path = ctrl._path  # private: this benchmark times the path's calls
    info = ctrl.last
    ABk0 = np.array(ctrl._ABk_l)
    ABk1 = ABk0.copy()
    n, m = ctrl.n, ctrl.m
    H = np.asarray(info.H)
    rows, cols = np.nonzero(H) if np.any(H) else (np.array([1]), np.array([0]))
    ABk1[rows[0], n + cols[0]] += 1e-6
    args = (info.x_hat, info.x_s, info.u_s, info.setpoint, None)
    tol = ctrl.feasibility_tol
    perf = time.perf_counter
    out: dict[str, list[float]] = {k: [] for k in (
        "static_update", "static_solve", "static_bare", "set_learned", "changed_update",
        "changed_solve", "changed_bare")}
    path.update(*args, False, tol)
    path.solve()
    for r in range(reps):
        t0 = perf()
        path.update(*args, False, tol)
        t1 = perf()
        res = path.solve()
        t2 = perf()
        out["static_update"].append(t1 - t0)
        out["static_solve"].append(t2 - t1)
        out["static_bare"].append(res.solve_time)
        model = ABk1 if r % 2 == 0 else ABk0
        t0 = perf()
        path.set_learned(model)
        t1 = perf()
        path.update(*args, True, tol)
        t2 = perf()
        res = path.solve()
        t3 = perf()
        out["set_learned"].append(t1 - t0)
        out["changed_update"].append(t2 - t1)
        out["changed_solve"].append(t3 - t2)
        out["changed_bare"].append(res.solve_time)
    path.set_learned(ABk0)
    med = {k: _median(v) for k, v in out.items()}
    med["static_total"] = med["static_update"] + med["static_solve"]
    med["changed_total"] = med["set_learned"] + med["changed_update"] + med["changed_solve"]
    med["change_cost"] = med["changed_total"] - med["static_total"]
    med["bare_change_cost"] = med["changed_bare"] - med["static_bare"]
    med["reps"] = reps
    del n, m
    return med


def run_cart_chain(k: int, steps: int, warmup: int, seed: int,
                   paths: Sequence[str] = PATHS_B, reps: int = 200,
                   kind: str = "lbmpc") -> dict[str, Any]:
    """One cart chain: the paths interleaved, then (LBMPC) the cost of a model change
    (part B)."""
    import numpy as np

    from lbmpc.mpc.qp_paths import ONE_GROUP_MAX_VARIABLES
    from lbmpc.simulation.plants import LinearAffinePlant

    ctrls: dict[str, Any] = {}
    ctor: dict[str, float] = {}
    skipped: dict[str, str] = {}
    for p in paths:
        t0 = time.perf_counter()
        try:
            ctrls[p] = cart_chain_controller(k, p, kind=kind)
        except ValueError as exc:
            skipped[p] = (f"ValueError (QP of {16 * k} variables > ONE_GROUP_MAX_VARIABLES = "
                          f"{ONE_GROUP_MAX_VARIABLES}): {exc}")
            continue
        ctor[p] = time.perf_counter() - t0
    first = next(iter(ctrls.values()))
    model = first.params.model
    h = np.tile([0.0, 0.01], k)
    plant = LinearAffinePlant(model, h=lambda x, u: h, measurement_std=1e-3)
    y = plant.reset(np.tile([-0.8, 0.0], k), seed=seed)
    period = round(2.0 / model.dt)

    def setpoint(i: int) -> Any:
        return np.full(k, 0.8 if (i // period) % 2 == 0 else -0.8)

    lead = next(iter(ctrls))
    with _Silence():
        out = fly_interleaved(ctrls, plant, y, setpoint, steps, warmup, lead=lead)
        costs = ({p: model_change_costs(c, reps) for p, c in ctrls.items()}
                 if kind == "lbmpc" else {})
    qp = first.qp_groups.qp if first.qp_groups is not None else first.qp
    n_params = int(first.oracle.n_params) if first.oracle is not None else 0
    res = {"kind": kind, "k": k, "n": 2 * k, "m": k, "n_theta": k, "N": first.N,
           "n_var": int(qp.n_var), "n_rows": int(qp.U.shape[0]), "n_params": n_params,
           "steps": out["steps_flown"] - warmup,
           "paths": {p: _path_summary(ctrls[p], out["samples"][p], ctor[p]) for p in ctrls},
           "skipped": skipped, "max_abs_du": out["max_du"],
           "max_abs_du_all_optimal": out["max_du_optimal"], "model_change": costs,
           "beta_final": [float(b) for b in first.beta],
           "final_position_error": float(np.max(np.abs(plant.state[::2] - setpoint(
               out["steps_flown"] - 1))))}
    base = res["paths"][lead]["step"]["median"]
    res["ratio_median"] = {p: res["paths"][p]["step"]["median"] / base for p in ctrls}
    return res


def run_generic_systems(carts: Sequence[int] = CARTS, steps: int = 600, warmup: int = 20,
                        seed: int = 0, reps: int = 200,
                        kinds: Sequence[str] = KINDS) -> dict[str, Any]:
    """Part B: the cart chains, LBMPC (learning) and linear MPC (the model never changes)."""
    runs = []
    for kind in kinds:
        for k in carts:
            progress(f"  B  {kind:6s} {k} cart(s) ...")
            t0 = time.perf_counter()
            runs.append(run_cart_chain(k, steps, warmup, seed, reps=reps, kind=kind))
            runs[-1]["wall_s"] = round(time.perf_counter() - t0, 1)
    return {"carts": list(carts), "kinds": list(kinds), "steps": steps, "warmup": warmup,
            "runs": runs, "crossover": crossover_notes(runs)}


def crossover_notes(runs: list[dict[str, Any]]) -> list[str]:
    """Which path is fastest at each size (measured medians), and how much of the gap to
    the riccati path the cost of a model change accounts for (LBMPC)."""
    notes = []
    for r in runs:
        med = {p: v["step"]["median"] for p, v in r["paths"].items()}
        best = min(med, key=lambda p: med[p])
        text = (f"{r['kind']}, {r['n_var']} variables: fastest {best} (" + ", ".join(
            f"{p} {med[p]:.0f}" for p in med) + " µs)")
        mc = r.get("model_change") or {}
        if "riccati" in mc:
            gaps = []
            for p in med:
                if p == "riccati" or p not in mc:
                    continue
                gap = med[p] - med["riccati"]
                dchange = mc[p]["change_cost"] - mc["riccati"]["change_cost"]
                dstatic = mc[p]["static_total"] - mc["riccati"]["static_total"]
                gaps.append(f"{p} − riccati: step {gap:+.0f} µs, model change {dchange:+.0f} "
                            f"µs, unchanged update + solve {dstatic:+.0f} µs")
            if gaps:
                text += "; " + "; ".join(gaps)
        if r["skipped"]:
            text += f"; skipped: {', '.join(r['skipped'])}"
        notes.append(text)
    return notes


# ----------------------------------------------------------------------------- part C
def _timed(fn: Callable[..., Any], store: list[float]) -> Callable[..., Any]:
    """``fn`` with each call's duration appended to ``store``."""
    perf = time.perf_counter
    append = store.append

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        t0 = perf()
        try:
            return fn(*args, **kwargs)
        finally:
            append(perf() - t0)

    return wrapper


def wrapper_overhead(calls: int = 200_000) -> dict[str, float]:
    """What a timing wrapper costs (µs per call): ``outer`` = the wrapped call minus the
    bare call (what the step pays per wrapped call), ``inner`` = the duration the
    wrapper records for an empty function (what each item's time includes)."""
    import numpy as np

    def empty(*args: Any, **kwargs: Any) -> None:
        return None

    store: list[float] = []
    w = _timed(empty, store)
    perf = time.perf_counter
    best_bare = best_wrapped = float("inf")
    for _ in range(5):
        t0 = perf()
        for _ in range(calls):
            empty(1, 2)
        t1 = perf()
        for _ in range(calls):
            w(1, 2)
        t2 = perf()
        best_bare = min(best_bare, (t1 - t0) / calls)
        best_wrapped = min(best_wrapped, (t2 - t1) / calls)
        store.clear()
    for _ in range(calls // 10):
        w(1, 2)
    inner = float(np.median(store)) - best_bare
    return {"outer_us": (best_wrapped - best_bare) * 1e6, "inner_us": max(inner, 0.0) * 1e6,
            "bare_call_us": best_bare * 1e6}


ITEMS = (
    ("_estimate", "ctrl._estimate (read x̂, β)"),
    ("_disturbance", "ctrl._disturbance (d̂)"),
    ("_input_box", "ctrl._input_box (tilt limit, Δ)"),
    ("_admissible", "ctrl._admissible (set point)"),
    ("_use_beta", "ctrl._use_beta (learned model from β)"),
    ("_target", "ctrl._target (learned steady state)"),
    ("path.update", "ctrl._path.update (QP data to the solver)"),
    ("path.solve", "ctrl._path.solve"),
    ("path.violation", "ctrl._path.violation"),
    ("estimator.update", "ctrl.estimator.update (dual EKF)"),
)

#: Why each item of part C is in the step (what it computes, and what it costs beyond its
#: compiled kernel: the Python around the call). Printed next to the measurements.
ITEM_WHY = {
    "_estimate": "x̂[n], β[n] of the last update (fresh copies: the info keeps them)",
    "_disturbance": "d̂ of the offset-free input disturbance (the plan is on u + d̂)",
    "_input_box": "the tilt limit (a Python policy of the application) and the bound shift Δ",
    "_admissible": "θ_sp's steady state in X ⊖ D ⊖ D, U (one compiled row check)",
    "_use_beta": "[A+F | B+H | k+z] at β (one compiled call; the solver is told it moved)",
    "_target": "the learned steady state x_s, u_s of the cost (12) (one compiled solve)",
    "path.update": "x̂, x_s, u_s, θ_sp, Δ to the solver; the rows no input moves checked",
    "path.solve": "the solver call and its result (μ, multipliers, copies the caller keeps)",
    "path.violation": "the solver's point checked against (15) (computed in the kernel)",
    "estimator.update": "eq. (19)–(25) with the measurement screen (one compiled call)",
}


def run_step_items(path: str = "riccati", steps: int = 680, warmup: int = 20,
                   seed: int = 0) -> dict[str, Any]:
    """Part C: the default quadrotor step with timers on its parts, and an uninstrumented
    twin flown interleaved in the same loop."""
    import numpy as np

    import lbmpc.mpc._riccati_kernels as rk_module
    from lbmpc.quadrotor.controllers import make_quadrotor_controller

    # riccati.py calls ``_rk.solve_groups`` (the module attribute, looked up per call).
    rk: Any = rk_module

    inst = make_quadrotor_controller("lbmpc", qp_path=path)
    plain = make_quadrotor_controller("lbmpc", qp_path=path)
    # The items of the step as Python between its kernels (``_compiled = None``: the
    # controller's general step, bit for bit the same commands as the default one-call
    # step, which run_default_step measures).
    inst._compiled = None
    plain._compiled = None
    stores: dict[str, list[float]] = {name: [] for name, _ in ITEMS}
    # Private attributes: the step's parts, wrapped on this instance only.
    for name in ("_estimate", "_disturbance", "_input_box", "_admissible", "_use_beta",
                 "_target"):
        setattr(inst, name, _timed(getattr(inst, name), stores[name]))
    pth = inst._path
    for name in ("update", "solve", "violation"):
        setattr(pth, name, _timed(getattr(pth, name), stores[f"path.{name}"]))
    est: Any = inst.estimator
    est.update = _timed(est.update, stores["estimator.update"])
    bare_names: list[str] = []
    # Every compiled kernel the step calls from Python (module attributes, looked up per
    # call), timed on the instrumented controller only: what the step computes outside
    # the solver, against what it spends in Python between the calls.
    from numba.core.registry import CPUDispatcher

    import lbmpc.mpc._kernels as kern_module

    modules: dict[str, Any] = {"_kernels": kern_module, "_riccati_kernels": rk_module}
    orig_kernels = {(mod, k): v for mod, module in modules.items()
                    for k, v in vars(module).items()
                    if isinstance(v, CPUDispatcher) and k != "solve_groups"}
    kernel_names = sorted(f"{mod}.{k}" for mod, k in orig_kernels)
    stores["compiled kernels"] = []
    # Riccati path only: per_group's kernels run inside its bare DAQP update as well.
    timed_kernels = {key: _timed(f, stores["compiled kernels"])
                     for key, f in orig_kernels.items()} if path == "riccati" else {}
    orig_solve_groups = rk.solve_groups
    patched_solve_groups = None
    if path == "riccati":
        stores["bare: _rk.solve_groups"] = []
        bare_names = ["bare: _rk.solve_groups"]
        patched_solve_groups = _timed(orig_solve_groups, stores[bare_names[0]])
    else:
        solver = inst.qp_solver  # DecoupledDAQP
        for name in ("update", "solve"):
            key = f"bare: DecoupledDAQP.{name}"
            stores[key] = []
            bare_names.append(key)
            setattr(solver, name, _timed(getattr(solver, name), stores[key]))
    sim, sched, y = quadrotor_setup(seed)
    dt = sim.dt
    inst.reset(y)
    plain.reset(y)
    step_inst: list[float] = []
    step_plain: list[float] = []
    result_bare: list[float] = []
    per_step: dict[str, list[float]] = {k: [] for k in stores}
    calls: dict[str, list[int]] = {k: [] for k in stores}
    statuses: dict[str, int] = {}
    max_du = 0.0
    perf = time.perf_counter
    gc.collect()
    with _Silence():
        for i in range(steps):
            sp = sched.at(i * dt)
            marks = {k: len(v) for k, v in stores.items()}
            for who in (("inst", "plain") if i % 2 == 0 else ("plain", "inst")):
                if who == "inst":
                    if patched_solve_groups is not None:
                        rk.solve_groups = patched_solve_groups
                    for (mod, k), f in timed_kernels.items():
                        setattr(modules[mod], k, f)
                    try:
                        t0 = perf()
                        u_i = inst.step(y, sp)
                        t1 = perf()
                    finally:
                        rk.solve_groups = orig_solve_groups
                        for (mod, k), f in orig_kernels.items():
                            setattr(modules[mod], k, f)
                    t_i = t1 - t0
                else:
                    t0 = perf()
                    u_p = plain.step(y, sp)
                    t_p = perf() - t0
            if i >= warmup:
                step_inst.append(t_i)
                step_plain.append(t_p)
                res = inst.last_qp_result
                if res is not None:
                    result_bare.append(res.solve_time)
                for k, v in stores.items():
                    new = v[marks[k]:]
                    per_step[k].append(sum(new))
                    calls[k].append(len(new))
                _count(statuses, str(inst.last.status))  # type: ignore[union-attr]
                max_du = max(max_du, float(np.max(np.abs(u_i - u_p))))
            y = sim.step(u_i)
            if sim.done:
                break
    ovh = wrapper_overhead()
    n_calls = np.sum([np.asarray(calls[k]) for k in stores], axis=0)
    step_arr = np.asarray(step_inst)
    step_corr = step_arr - n_calls * ovh["outer_us"] * 1e-6
    # The timers nested in an item (the bare solver's) add their outside cost to it.
    nested = {"path.solve": [k for k in bare_names if not k.endswith(".update")],
              "path.update": [k for k in bare_names if k.endswith(".update")]}
    # The kernel timers sit inside the items (not attributed per item): their outside
    # cost is taken off the step below, and they are not summed into the items.
    items: dict[str, dict[str, float]] = {}
    item_sum = np.zeros_like(step_arr)
    for k in stores:
        v = np.asarray(per_step[k]) - np.asarray(calls[k]) * ovh["inner_us"] * 1e-6
        for inner in nested.get(k, ()):
            v = v - np.asarray(calls[inner]) * ovh["outer_us"] * 1e-6
        items[k] = {"median": float(np.median(v)) * 1e6, "mean": float(np.mean(v)) * 1e6,
                    "calls_per_step": float(np.mean(calls[k]))}
        if not k.startswith("bare") and k != "compiled kernels":
            item_sum += v
    # Each item that holds kernel calls also holds their timers' outside cost.
    item_sum = item_sum - np.asarray(calls["compiled kernels"]) * ovh["outer_us"] * 1e-6
    rest = step_corr - item_sum
    bare = np.sum([np.asarray(per_step[k]) - np.asarray(calls[k]) * ovh["inner_us"] * 1e-6
                   for k in bare_names], axis=0)
    step_mean = float(np.mean(step_corr)) * 1e6
    for k in items:
        items[k]["share"] = items[k]["mean"] / step_mean
    items["rest (step − items: validation, info, glue)"] = {
        "median": float(np.median(rest)) * 1e6, "mean": float(np.mean(rest)) * 1e6,
        "share": float(np.mean(rest)) * 1e6 / step_mean, "calls_per_step": 1.0}
    bare_med = float(np.median(bare)) * 1e6
    bare_mean = float(np.mean(bare)) * 1e6
    kern = (np.asarray(per_step["compiled kernels"])
            - np.asarray(calls["compiled kernels"]) * ovh["inner_us"] * 1e-6)
    # Riccati path only: per_group's bare DAQP update holds Python and kernel calls itself.
    compiled = bare + kern
    compiled_med = float(np.median(compiled)) * 1e6
    return {
        "default_step": (run_default_step(steps, warmup, seed, ovh["inner_us"])
                         if path == "riccati" else None),
        "compiled": None if path != "riccati" else {
            "kernels": kernel_names, "median_us": compiled_med,
            "kernels_median_us": float(np.median(kern)) * 1e6,
            "kernel_calls_per_step": float(np.mean(calls["compiled kernels"])),
            # Against the uninstrumented twin (the timers' cost is not fully subtracted
            # from the instrumented step: ~3 µs remain, measured).
            "glue_median_us": stats_us(step_plain)["median"] - compiled_med,
            "floor_ratio": compiled_med / bare_med},
        "path": path, "qp_path": inst.qp_path, "N": inst.N, "steps": len(step_inst),
        "wrapper_overhead": ovh, "wrapped_calls_per_step": float(np.mean(n_calls)),
        "step_instrumented": stats_us(step_inst),
        "step_corrected": stats_us(list(step_corr)),
        "step_plain": stats_us(step_plain),
        "bare": {"median": bare_med, "mean": bare_mean, "items": bare_names},
        "bare_from_result": stats_us(result_bare),
        "ratio_step_over_bare_median": float(np.median(step_corr)) * 1e6 / bare_med,
        "ratio_step_over_bare_mean": step_mean / bare_mean,
        "ratio_plain_step_over_bare_median": stats_us(step_plain)["median"] / bare_med,
        "items": items, "statuses": statuses, "max_abs_du_vs_plain": max_du,
    }


def _record_measurements(steps: int, seed: int) -> tuple[list[Any], list[Any], list[Any]]:
    """The measurements, set points and commands of the default controller flying the
    step manoeuvre (untimed): what the replays of part C feed their controllers."""
    import numpy as np

    from lbmpc.quadrotor.controllers import make_quadrotor_controller

    ctrl = make_quadrotor_controller("lbmpc")
    sim, sched, y = quadrotor_setup(seed)
    ctrl.reset(y)
    ys, sps, us = [], [], []
    with _Silence():
        for i in range(steps):
            sp = sched.at(i * sim.dt)
            u = ctrl.step(y, sp)
            ys.append(np.array(y))
            sps.append(np.array(sp))
            us.append(u)
            y = sim.step(u)
            if sim.done:
                break
    return ys, sps, us


def run_default_step(steps: int = 680, warmup: int = 20, seed: int = 0,
                     timer_inner_us: float = 0.0, block: int = 20) -> dict[str, Any]:
    """The default step (one compiled call) against its bare solver work on the same QPs.

    The default controller's flight of the step manoeuvre is recorded (measurements and
    set points), then replayed to two controllers: the default one (its step timed) and a
    twin that runs the same step as Python between its kernels (``_compiled = None``)
    with ``_rk.solve_groups`` timed as ``lbmpc.mpc.riccati`` calls it (the bare solver,
    less the timer's inside cost ``timer_inner_us``). Deterministic controllers on the
    same inputs: the same commands bit for bit (checked), hence the same QPs. They take
    turns by blocks of ``block`` steps (each controller's steps in their order), so both
    see the machine's same regimes while each runs ``block`` steps in a row as a control
    loop would, without the other's work between its steps."""
    import numpy as np

    import lbmpc.mpc._riccati_kernels as rk_module
    from lbmpc.quadrotor.controllers import make_quadrotor_controller

    rk: Any = rk_module
    ys, sps, u_ref = _record_measurements(steps, seed)
    fast = make_quadrotor_controller("lbmpc")
    if fast._compiled is None:
        return {}
    twin = make_quadrotor_controller("lbmpc")
    twin._compiled = None
    orig = rk.solve_groups
    bare_calls: list[float] = []
    timed = _timed(orig, bare_calls)
    fast.reset(ys[0])
    twin.reset(ys[0])
    t_fast: list[float] = []
    t_call: list[float] = []
    t_twin: list[float] = []
    bare: list[float] = []
    u_fast: list[Any] = []
    u_twin: list[Any] = []
    perf = time.perf_counter

    def replay(ctrl: Any, start: int, stop: int, times: list[float], us: list[Any],
               after: Callable[[], None]) -> None:
        """Steps ``start``…``stop`` of the recording, each timed; ``after`` each one."""
        for i in range(start, stop):
            del bare_calls[:]
            t0 = perf()
            u = ctrl.step(ys[i], sps[i])
            t1 = perf()
            us.append(u)
            if i >= warmup:
                times.append(t1 - t0)
                after()

    gc.collect()
    with _Silence():
        for start in range(0, len(ys), block):
            stop = min(start + block, len(ys))
            replay(fast, start, stop, t_fast, u_fast,
                   lambda: t_call.append(fast.last.t_solve))
            rk.solve_groups = timed
            try:
                replay(twin, start, stop, t_twin, u_twin, lambda: bare.extend(
                    v - timer_inner_us * 1e-6 for v in bare_calls))
            finally:
                rk.solve_groups = orig
    max_du = max(float(np.max(np.abs(a - b))) for a, b in zip(u_fast, u_twin, strict=True))
    max_du_rec = max(float(np.max(np.abs(a - b))) for a, b in zip(u_fast, u_ref, strict=True))
    st, ca, ba = stats_us(t_fast), stats_us(t_call), stats_us(bare)
    # Per block of steps (both controllers within milliseconds): how the ratio spreads.
    per_block = [float(np.median(t_fast[k : k + block]) / np.median(bare[k : k + block]))
                 for k in range(0, min(len(t_fast), len(bare)) - block + 1, block)]
    return {"step": st, "call": ca, "bare": ba, "python_step": stats_us(t_twin),
            "python_around_median_us": st["median"] - ca["median"],
            # The compiled call beyond the solver: the dual EKF's update, the learned block
            # and target, the box and the row checks, the command and the snapshot.
            "other_compiled_median_us": ca["median"] - ba["median"],
            "ratio_over_bare_median": st["median"] / ba["median"],
            "ratio_over_bare_mean": st["mean"] / ba["mean"],
            "ratio_blocks_quartiles": [round(float(q), 3) for q in
                                       np.percentile(per_block, [25, 50, 75])] if per_block
            else [],
            "max_abs_du_vs_python_step": max_du, "max_abs_du_vs_recording": max_du_rec,
            "block": block, "steps": len(t_fast)}


def run_step_breakdown(steps: int = 680, warmup: int = 20, seed: int = 0) -> dict[str, Any]:
    """Part C for the riccati (default) and the per_group path."""
    out = {}
    for path in ("riccati", "per_group"):
        progress(f"  C  step items, {path} ...")
        out[path] = run_step_items(path, steps, warmup, seed)
    return out


# ----------------------------------------------------------------------------- part D
def record_riccati_qps(N: int, records: int, warmup: int, seed: int) -> dict[str, Any]:
    """An untimed pass of the riccati LBMPC at horizon N: each step's condensed QP, its
    solution and what the uncondensed problem needs (x̂, target, set point, learned
    model, the Δ the solver got)."""
    import numpy as np

    from lbmpc.quadrotor.controllers import make_quadrotor_controller

    ctrl = make_quadrotor_controller("lbmpc", horizon=N, qp_path="riccati")
    # The Python step (the same QPs bit for bit): its solver's update() shows the bound
    # shift Δ, which the one-call step writes inside the kernel.
    ctrl._compiled = None
    solver = ctrl.qp_solver  # RiccatiQP
    seen: dict[str, Any] = {}
    orig_update = solver.update

    def update(x_hat: Any, x_s: Any, u_s: Any, theta_sp: Any, delta: Any) -> None:
        seen["delta"] = None if delta is None else np.array(delta)
        orig_update(x_hat, x_s, u_s, theta_sp, delta)

    solver.update = update
    sim, sched, y = quadrotor_setup(seed)
    ctrl.reset(y)
    recs: list[dict[str, Any]] = []
    t_step: list[float] = []
    t_bare: list[float] = []
    q = ctrl.qp_groups.qp.constraints.n_shift
    perf = time.perf_counter
    U = None
    with _Silence():
        for i in range(records + warmup):
            t0 = perf()
            u = ctrl.step(y, sched.at(i * sim.dt))
            t1 = perf()
            info: Any = ctrl.last
            res = ctrl.last_qp_result
            if i >= warmup and str(info.status) == "optimal" and res is not None \
                    and res.x is not None:
                data = solver.qp_data()
                if U is None:
                    U = np.array(data.U)
                d = seen.get("delta")
                recs.append({
                    "W": np.array(data.W), "v": np.array(data.v), "b_L": np.array(data.b_L),
                    "b_U": np.array(data.b_U), "x": np.array(res.x),
                    "x_hat": np.array(info.x_hat), "x_s": np.array(info.x_s),
                    "u_s": np.array(info.u_s), "theta_sp": np.array(info.setpoint),
                    "F": np.array(info.F), "H": np.array(info.H), "z": np.array(info.z),
                    "u_plan0": np.array(info.u_plan[0]), "theta": np.array(info.theta),
                    "delta": np.zeros(q) if d is None else d})
                t_step.append(t1 - t0)
                t_bare.append(res.solve_time)
            y = sim.step(u)
            if sim.done:
                break
    qp = ctrl.qp  # the full condensed QP (its rows and weights; O(N³) once)
    cons = qp.constraints
    md = ctrl.params.model
    meta = {"N": N, "n": ctrl.n, "m": ctrl.m, "nt": ctrl.n_theta, "A": np.array(md.A),
            "B": np.array(md.B), "k": np.array(md.k), "Q": np.array(ctrl.params.Q),
            "R": np.array(ctrl.params.R), "P": np.array(ctrl.params.P),
            "eps": float(qp.theta_weight), "G": np.array(cons.G), "lo": np.array(cons.lo),
            "hi": np.array(cons.hi), "S_lo": np.array(cons.S_lo), "S_hi": np.array(cons.S_hi),
            "U": U, "n_var": int(qp.n_var), "n_rows": int(qp.U.shape[0])}
    return {"meta": meta, "records": recs, "t_step": t_step, "t_bare": t_bare}


def daqp_peer(U: Any, records: list[dict[str, Any]]) -> dict[str, Any]:
    """DAQP on the dense condensed QP: one model, per step ``update`` + ``solve``."""
    import daqp
    import numpy as np

    first = records[0]
    H = np.array(first["W"])
    f = np.array(first["v"])
    A = np.ascontiguousarray(U, dtype=np.float64)
    bu = np.array(first["b_U"])
    bl = np.array(first["b_L"])
    model = daqp.Model()
    flag, _ = model.setup(H, f, A, bu, bl)
    if flag < 0:
        return {"name": "daqp (dense condensed)", "error": f"setup flag {flag}"}
    times: list[float] = []
    max_dx = 0.0
    failures = 0
    h_changed = 0
    perf = time.perf_counter
    prev_W = None
    for j, rec in enumerate(records):
        if prev_W is not None and not np.array_equal(prev_W, rec["W"]):
            h_changed += 1
        prev_W = rec["W"]
        np.copyto(H, rec["W"])
        np.copyto(f, rec["v"])
        np.copyto(bu, rec["b_U"])
        np.copyto(bl, rec["b_L"])
        t0 = perf()
        model.update(H=H, f=f, bupper=bu, blower=bl)
        x, _fval, flag, _info = model.solve()
        dt = perf() - t0
        if j > 0:  # the first solve is cold
            times.append(dt)
        if flag not in (1, 2):
            failures += 1
            continue
        max_dx = max(max_dx, float(np.max(np.abs(np.asarray(x) - rec["x"]))))
    return {"name": "daqp, dense condensed QP (update + solve)", "solve": stats_us(times),
            "max_abs_diff": max_dx, "diff_of": "μ", "failures": failures,
            "hessian_changed_steps": h_changed, "solves": len(times)}


def osqp_peer(meta: dict[str, Any], records: list[dict[str, Any]]) -> dict[str, Any]:
    """OSQP on the uncondensed (sparse) MPC problem of the same steps.

    Variables ``(x̃_1..x̃_N, x̄_1..x̄_N, ǔ_0..ǔ_{N−1}, θ)``; equality rows
    ``x̃_{j+1} − Ãx̃_j − B̃ǔ_j = k̃`` and ``x̄_{j+1} − Ax̄_j − Bǔ_j = k`` (x̃_0 = x̄_0 = x̂ in
    the right-hand side); the rows of (15), ``lo + S_lo Δ ≤ G (x̄, ǔ, θ) ≤ hi + S_hi Δ``;
    cost ``Σ_{j=1}^{N−1}‖x̃_j − x_s‖²_Q + ‖x̃_N − x_s‖²_P + Σ_j ‖ǔ_j − u_s‖²_R +
    ε‖θ − θ_sp‖²`` (the constant j = 0 term left out). Set up once; per step
    ``update(q, l, u, Ax)`` (Ã, B̃ are the learned ones) + ``solve()``.
    """
    import numpy as np
    import osqp
    import scipy.sparse as sp

    N, n, m, nt = meta["N"], meta["n"], meta["m"], meta["nt"]
    A0, B0, k0 = meta["A"], meta["B"], meta["k"]
    Nn, Nm = N * n, N * m
    o_xt, o_xb, o_u, o_t = 0, Nn, 2 * Nn, 2 * Nn + Nm
    nz = 2 * Nn + Nm + nt
    # Patterns of Ã = A + F and B̃ = B + H over the recorded steps (fixed structure).
    maskA = (A0 != 0) | np.any([r["F"] != 0 for r in records], axis=0)
    maskB = (B0 != 0) | np.any([r["H"] != 0 for r in records], axis=0)
    pA, pB = np.argwhere(maskA), np.argwhere(maskB)
    pA0, pB0 = np.argwhere(A0 != 0), np.argwhere(B0 != 0)
    rows: list[Any] = []
    cols: list[Any] = []
    vals: list[Any] = []
    size = [0]

    def add(r: Any, c: Any, v: Any) -> np.ndarray:
        r, c = np.atleast_1d(r), np.atleast_1d(c)
        v = np.broadcast_to(np.asarray(v, dtype=float), r.shape)
        rows.append(r)
        cols.append(c)
        vals.append(np.array(v))
        idx = np.arange(size[0], size[0] + r.size)
        size[0] += r.size
        return idx

    eye_n = np.arange(n)
    slots_A: list[np.ndarray] = []
    slots_B: list[np.ndarray] = []
    for j in range(N):  # learned prediction: rows j n .. (j+1) n
        r0 = j * n
        add(r0 + eye_n, o_xt + j * n + eye_n, 1.0)
        if j > 0:
            slots_A.append(add(r0 + pA[:, 0], o_xt + (j - 1) * n + pA[:, 1], 0.0))
        slots_B.append(add(r0 + pB[:, 0], o_u + j * m + pB[:, 1], 0.0))
    for j in range(N):  # nominal prediction: rows Nn + j n ..
        r0 = Nn + j * n
        add(r0 + eye_n, o_xb + j * n + eye_n, 1.0)
        if j > 0:
            add(r0 + pA0[:, 0], o_xb + (j - 1) * n + pA0[:, 1], -A0[pA0[:, 0], pA0[:, 1]])
        add(r0 + pB0[:, 0], o_u + j * m + pB0[:, 1], -B0[pB0[:, 0], pB0[:, 1]])
    G = meta["G"]
    gr, gc = np.nonzero(G)
    add(2 * Nn + gr, o_xb + gc, G[gr, gc])  # w = (x̄, ǔ, θ) starts at o_xb
    n_rows = 2 * Nn + G.shape[0]
    R_, C_, V_ = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    marker = sp.csc_matrix((np.arange(1, R_.size + 1, dtype=float), (R_, C_)),
                           shape=(n_rows, nz))
    marker.sort_indices()
    perm = marker.data.astype(np.int64) - 1  # CSC position -> entry of the lists
    iA = np.concatenate(slots_A) if slots_A else np.zeros(0, dtype=np.int64)
    iB = np.concatenate(slots_B)

    def fill(rec: dict[str, Any]) -> np.ndarray:
        At, Bt = A0 + rec["F"], B0 + rec["H"]
        V_[iA] = -np.tile(At[pA[:, 0], pA[:, 1]], N - 1)
        V_[iB] = -np.tile(Bt[pB[:, 0], pB[:, 1]], N)
        return V_[perm]

    Amat = sp.csc_matrix((fill(records[0]), marker.indices, marker.indptr),
                         shape=(n_rows, nz))
    Q, R, P, eps = meta["Q"], meta["R"], meta["P"], meta["eps"]
    blocks = [Q] * (N - 1) + [P] + [np.zeros((Nn, Nn))] + [R] * N + [eps * np.eye(nt)]
    Pmat = sp.triu(2.0 * sp.block_diag([sp.csc_matrix(b) for b in blocks]), format="csc")
    S_lo, S_hi, lo, hi = meta["S_lo"], meta["S_hi"], meta["lo"], meta["hi"]

    def vectors(rec: dict[str, Any]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x_hat, x_s, u_s = rec["x_hat"], rec["x_s"], rec["u_s"]
        At = A0 + rec["F"]
        kt = k0 + rec["z"]
        qv = np.empty(nz)
        qv[o_xt : o_xt + Nn - n] = np.tile(-2.0 * Q @ x_s, N - 1)
        qv[o_xt + Nn - n : o_xt + Nn] = -2.0 * P @ x_s
        qv[o_xb : o_xb + Nn] = 0.0
        qv[o_u : o_u + Nm] = np.tile(-2.0 * R @ u_s, N)
        qv[o_t:] = -2.0 * eps * rec["theta_sp"]
        rhs = np.empty(2 * Nn)
        rhs[:Nn] = np.tile(kt, N)
        rhs[:n] += At @ x_hat
        rhs[Nn:] = np.tile(k0, N)
        rhs[Nn : Nn + n] += A0 @ x_hat
        d = rec["delta"]
        lv = np.concatenate([rhs, lo + S_lo @ d])
        uv = np.concatenate([rhs, hi + S_hi @ d])
        return qv, lv, uv

    q0, l0, u0 = vectors(records[0])
    prob = osqp.OSQP()
    prob.setup(Pmat, q0, Amat, l0, u0, verbose=False, eps_abs=1e-8, eps_rel=1e-8,
               polishing=True, warm_starting=True, max_iter=100_000)
    solved = osqp.SolverStatus.OSQP_SOLVED
    times: list[float] = []
    iters: list[int] = []
    max_du = 0.0
    max_du_polished = 0.0
    max_dth = 0.0
    failures = 0
    polished = 0
    perf = time.perf_counter
    for j, rec in enumerate(records):
        qv, lv, uv = vectors(rec)
        ax = fill(rec)
        t0 = perf()
        prob.update(q=qv, l=lv, u=uv, Ax=ax)
        res = prob.solve(raise_error=False)
        dt = perf() - t0
        if j > 0:
            times.append(dt)
            iters.append(int(res.info.iter))
        if res.info.status_val != solved or res.x is None:
            failures += 1
            continue
        du = float(np.max(np.abs(res.x[o_u : o_u + m] - rec["u_plan0"])))
        max_du = max(max_du, du)
        if int(res.info.status_polish) == 1:
            polished += 1
            max_du_polished = max(max_du_polished, du)
        max_dth = max(max_dth, float(np.max(np.abs(res.x[o_t:] - rec["theta"]))))
    return {"name": "osqp, sparse uncondensed MPC (update + solve)", "solve": stats_us(times),
            "max_abs_diff": max_du, "diff_of": "ǔ_0", "max_abs_dtheta": max_dth,
            "failures": failures, "solves": len(times), "polished": polished,
            "max_abs_diff_polished": max_du_polished,
            "iterations_median": float(np.median(iters)) if iters else float("nan"),
            "iterations_max": int(max(iters)) if iters else 0,
            "n_var": nz, "n_rows": n_rows, "nnz_A": int(Amat.nnz), "nnz_P": int(Pmat.nnz)}


def cvxpy_peers(U: Any, records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """bench_step.py's cvxpy formulation of the condensed QP, OSQP and Clarabel."""
    out: list[dict[str, Any]] = []
    try:
        import cvxpy as cp
        from bench_step import cvxpy_reference
    except Exception as exc:  # not installed, or bench_step moved
        return [{"name": "cvxpy", "error": f"{type(exc).__name__}: {exc}"}]
    for name in ("OSQP", "CLARABEL"):
        if name not in cp.installed_solvers():
            continue
        t0 = time.perf_counter()
        try:
            r = cvxpy_reference(U, records, name)
        except Exception as exc:
            out.append({"name": f"cvxpy + {name}", "error": f"{type(exc).__name__}: {exc}"})
            continue
        out.append({"name": f"cvxpy + {name}, problem.solve() (bench_step.py)",
                    "solve": r["solve"], "max_abs_diff": r["max_abs_dmu"], "diff_of": "μ",
                    "failures": r["failures"], "solves": r["solves"],
                    "first_solve_us": r["first_solve_us"],
                    "wall_s": round(time.perf_counter() - t0, 1)})
    return out


def run_peers(horizons: Sequence[int] = PEER_HORIZONS, records: int = 300,
              cvxpy_records: int = 150, warmup: int = 20, seed: int = 0,
              ours: dict[int, dict[str, float]] | None = None,
              with_cvxpy: bool = True) -> dict[str, Any]:
    """Part D: the peers on the recorded QPs of the riccati LBMPC at each horizon.

    ``ours`` maps N to our whole-step and bare-solver medians (µs; from part A); without
    it the recording pass's own timings are used (slightly pessimistic: the QP is
    assembled between its steps).
    """
    import importlib.util

    runs = []
    for N in horizons:
        progress(f"  D  N={N}: recording {records} QPs ...")
        rec = record_riccati_qps(N, records, warmup, seed)
        meta, recs = rec["meta"], rec["records"]
        if ours is not None and N in ours:
            our = dict(ours[N], source="part A (interleaved run, riccati lbmpc)")
        else:
            our = {"step_median": _median(rec["t_step"]), "bare_median": _median(rec["t_bare"]),
                   "source": "the recording pass (the step as Python between its kernels)"}
        peers: list[dict[str, Any]] = []
        if not recs:
            runs.append({"N": N, "records": 0, "ours": our, "peers": peers})
            continue
        if importlib.util.find_spec("daqp"):
            progress(f"  D  N={N}: daqp dense ...")
            peers.append(daqp_peer(meta["U"], recs))
        if importlib.util.find_spec("osqp") and importlib.util.find_spec("scipy"):
            progress(f"  D  N={N}: osqp sparse ...")
            try:
                peers.append(osqp_peer(meta, recs))
            except Exception as exc:
                peers.append({"name": "osqp, sparse uncondensed MPC",
                              "error": f"{type(exc).__name__}: {exc}"})
        if with_cvxpy and importlib.util.find_spec("cvxpy"):
            # cvxpy + Clarabel takes ~0.5 s per QP at N = 60: a fifth of the QPs above 15.
            n_cvx = cvxpy_records if N <= 15 else max(10, cvxpy_records // 5)
            progress(f"  D  N={N}: cvxpy ({min(n_cvx, len(recs))} QPs) ...")
            peers.extend(cvxpy_peers(meta["U"], recs[:n_cvx]))
        for p in peers:
            if "solve" in p:
                p["ratio_to_step"] = p["solve"]["median"] / our["step_median"]
                p["ratio_to_bare"] = p["solve"]["median"] / our["bare_median"]
        runs.append({"N": N, "n_var": meta["n_var"], "n_rows": meta["n_rows"],
                     "records": len(recs), "ours": our, "peers": peers,
                     "recording_pass": {"step": stats_us(rec["t_step"]),
                                        "bare": stats_us(rec["t_bare"])}})
    return {"horizons": list(horizons), "runs": runs}


# ----------------------------------------------------------------------------- report
def _f(x: float, digits: int = 0) -> str:
    if x is None or x != x:
        return "—"
    if abs(x) >= 1e5:
        return f"{x:.3g}"
    return f"{x:,.{digits}f}"


def _e(x: float) -> str:
    return "—" if x is None or x != x else f"{x:.1e}"


def _table(head: list[str], rows: list[list[str]], markdown: bool, n_left: int = 1) -> str:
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


def _statuses(st: dict[str, int]) -> str:
    bad = sum(v for k, v in st.items() if k != "optimal")
    return str(bad)


def table_a(a: dict[str, Any], md: bool) -> str:
    head = ["kind", "N", "vars", "path", "median µs", "p99 µs", "max µs", "build (med)",
            "solve (med)", "bare solver (med)", "per_group / riccati", "max abs Δu",
            "fallbacks", "constructor s"]
    rows = []
    for r in a["runs"]:
        for p, v in r["paths"].items():
            ratio = r["ratio_median"].get(p)
            rows.append([r["kind"], str(r["N"]), str(r["n_var"]), v["qp_path"],
                         _f(v["step"]["median"]), _f(v["step"]["p99"]), _f(v["step"]["max"]),
                         _f(v["build_median"]), _f(v["solve_median"]),
                         _f(v["bare"]["median"]),
                         "" if ratio is None else f"{ratio:.2f}× (p99 {r['ratio_p99'][p]:.2f}×)",
                         "" if p not in r["max_abs_du"] else _e(r["max_abs_du"][p]),
                         _statuses(v["statuses"]), f"{v['construct_s']:.2f}"])
    return _table(head, rows, md, n_left=4)


def table_b(b: dict[str, Any], md: bool) -> str:
    head = ["kind", "carts", "vars", "QP rows", "path", "median µs", "p99 µs", "max µs",
            "build (med)", "solve (med)", "bare solver (med)", "ratio to riccati",
            "max abs Δu vs riccati", "fallbacks"]
    rows = []
    for r in b["runs"]:
        for p, v in r["paths"].items():
            rows.append([r["kind"], str(r["k"]), str(r["n_var"]), str(r["n_rows"]), v["qp_path"],
                         _f(v["step"]["median"]), _f(v["step"]["p99"]), _f(v["step"]["max"]),
                         _f(v["build_median"]), _f(v["solve_median"]), _f(v["bare"]["median"]),
                         f"{r['ratio_median'][p]:.2f}×",
                         _e(r["max_abs_du"][p]) if p in r["max_abs_du"] else "—",
                         _statuses(v["statuses"])])
        for p, why in r["skipped"].items():
            rows.append([r["kind"], str(r["k"]), str(r["n_var"]), str(r["n_rows"]), p,
                         "skipped", "", "", "", "", "", "", "",
                         why.split(":")[0].replace("ValueError ", "")])
    return _table(head, rows, md, n_left=5)


def table_b_change(b: dict[str, Any], md: bool) -> str:
    head = ["carts", "vars", "path", "unchanged: update + solve", "(bare)", "set_learned",
            "changed: update", "changed: solve", "(bare)", "cost of a model change",
            "(of which in the bare call)"]
    rows = []
    for r in b["runs"]:
        for p, c in (r.get("model_change") or {}).items():
            rows.append([str(r["k"]), str(r["n_var"]), r["paths"][p]["qp_path"],
                         _f(c["static_total"]), _f(c["static_bare"]), _f(c["set_learned"]),
                         _f(c["changed_update"]), _f(c["changed_solve"]),
                         _f(c["changed_bare"]), _f(c["change_cost"]),
                         _f(c["bare_change_cost"])])
    return _table(head, rows, md, n_left=3)


def table_c(c: dict[str, Any], md: bool) -> str:
    head = ["item", "median µs", "mean µs", "share of step (means)", "calls / step",
            "why it is in the step"]
    rows = []
    for k, label in ITEMS:
        v = c["items"][k]
        rows.append([label, _f(v["median"], 1), _f(v["mean"], 1), f"{100 * v['share']:.1f} %",
                     f"{v['calls_per_step']:.2f}", ITEM_WHY[k]])
    rk = next(k for k in c["items"] if k.startswith("rest"))
    v = c["items"][rk]
    rows.append([rk, _f(v["median"], 1), _f(v["mean"], 1), f"{100 * v['share']:.1f} %", "",
                 "argument checks, the info (28 fields), the plan's snapshot, the command"])
    s = c["step_corrected"]
    rows.append(["**whole step** (timers' overhead subtracted)" if md else
                 "WHOLE STEP (timers' overhead subtracted)", _f(s["median"], 1),
                 _f(s["mean"], 1), "100 %", "", ""])
    for k in c["bare"]["items"] + (["compiled kernels"] if c.get("compiled") else []):
        v = c["items"][k]
        rows.append([f"{k} (inside the items above)", _f(v["median"], 1), _f(v["mean"], 1),
                     f"{100 * v['share']:.1f} %", f"{v['calls_per_step']:.2f}",
                     "the kernels the step calls from Python (EKF, learned block, target, "
                     "box, rows, command)" if k == "compiled kernels" else "the solver alone"])
    return _table(head, rows, md, n_left=1)


def table_d(d: dict[str, Any], md: bool) -> str:
    head = ["N", "formulation", "median µs", "p99 µs", "max µs", "ratio to our step",
            "ratio to our bare solver", "largest difference", "failures", "iterations (med / max)"]
    rows = []
    for r in d["runs"]:
        o = r["ours"]
        rows.append([str(r["N"]), "ours: riccati lbmpc, whole step", _f(o["step_median"]), "",
                     "", "1", "", "", "", ""])
        rows.append([str(r["N"]), "ours: bare solver call (_rk.solve_groups)",
                     _f(o["bare_median"]), "", "", "", "1", "", "", ""])
        for p in r["peers"]:
            if "error" in p:
                rows.append([str(r["N"]), p["name"], "failed", "", "", "", "", "",
                             p["error"][:60], ""])
                continue
            s = p["solve"]
            rows.append([str(r["N"]), p["name"], _f(s["median"]), _f(s["p99"]), _f(s["max"]),
                         f"{p['ratio_to_step']:.1f}×", f"{p['ratio_to_bare']:.1f}×",
                         f"{_e(p['max_abs_diff'])} ({p['diff_of']})"
                         + (f"; polished {p['polished']}/{p['solves'] + 1 - p['failures']}: "
                            f"{_e(p['max_abs_diff_polished'])}" if "polished" in p else ""),
                         f"{p['failures']}/{p['solves'] + 1}",
                         f"{p['iterations_median']:.0f} / {p['iterations_max']}"
                         if "iterations_max" in p else ""])
    return _table(head, rows, md, n_left=2)


def report(payload: dict[str, Any], md: bool) -> str:
    """The header and the tables of every part that ran."""
    info = payload["machine"]
    threads = next(iter(info["blas_threads"].values()), "?")
    vers = ", ".join(f"{k} {v}" for k, v in info["versions"].items())
    out = [f"{info['date']} — {info['cpu']}, nproc = {info['nproc']}, usable cores = "
           f"{info['usable_cores']}, BLAS threads = {threads} (set before numpy is imported), "
           f"load average {info['loadavg_start']} → {info['loadavg_end']}; "
           f"{'quick' if payload['quick'] else 'full'} run, wall {info['wall_s']} s "
           f"(parts: " + ", ".join(f"{k} {v} s" for k, v in info["part_wall_s"].items()) + ").",
           vers, ""]
    if info.get("src_changed"):
        out += [f"WARNING: lbmpc sources changed during the run: {info['src_changed']} (modules "
                "are imported once, when the first controllers are built: the run measured the "
                "sources of that moment)", ""]
    a = payload.get("A")
    if a:
        out += [f"A. Scaling with the horizon (quadrotor, default preset; riccati and per_group "
                f"flown interleaved on the same measurements, {a['steps']} steps each after "
                f"{a['warmup']} warm-up steps; µs; build / solve = the step's own t_build, "
                "t_solve (riccati lbmpc and linear: the step is one compiled call, build 0 and "
                "solve that call); bare solver = the solver's compiled call alone (riccati: "
                "from a twin flown untimed on the same measurements that runs the step as "
                "Python between its kernels, the same commands bit for bit; "
                "_rk.solve_groups, the factorisation of a changed model included; per_group: "
                "the groups' daqp solve() calls, DAQP's refactorisation is in its update, in "
                "build); max abs Δu = largest command difference from riccati over the run; "
                "fallbacks = steps not optimal; constructor s = time to build the controller):",
                "", table_a(a, md), ""]
    b = payload.get("B")
    if b:
        out += [f"B. Bigger generic systems (k carts joined by springs, N = 15; lbmpc: a dual "
                "EKF learning 2k oracle entries, linear: a Luenberger observer, no oracle; "
                f"paths interleaved, {b['steps']} steps after the warm-up; µs):", "",
                table_b(b, md), "",
                "B'. What a change of the learned model costs on each path (the path's own "
                "calls at the final state, median µs; with the dual EKF learning the model "
                "changes at every step):", "", table_b_change(b, md), ""]
        out += ["Crossover:"] + [f"  - {s}" for s in b["crossover"]] + [""]
    c = payload.get("C")
    if c:
        for r in c.values():
            ovh = r["wrapper_overhead"]
            ds = r.get("default_step")
            ratio = (ds["ratio_over_bare_median"] if ds
                     else r["ratio_plain_step_over_bare_median"])
            verdict = "met" if ratio <= TARGET_STEP_OVER_BARE else "NOT met"
            if ds:
                out += [f"C. The default step ({r['qp_path']} path, lbmpc, N = {r['N']}, "
                        f"{r['steps']} steps): median {ds['step']['median']:.1f} µs (mean "
                        f"{ds['step']['mean']:.1f}, p99 {ds['step']['p99']:.1f}), of which "
                        f"its one compiled call {ds['call']['median']:.1f} µs (the bare solver "
                        f"and {ds['other_compiled_median_us']:.1f} µs beyond it: the dual "
                        "EKF's update of eq. (19)–(25), the learned block and target, the "
                        "box and row checks, the command and the plan's snapshot) and the "
                        f"Python around it {ds['python_around_median_us']:.1f} µs (the "
                        "argument checks, the fresh arrays the info keeps, the info) → "
                        f"**{ratio:.2f}× its bare solver work** (_rk.solve_groups as the "
                        f"Python step calls it, median {ds['bare']['median']:.1f} µs, on the "
                        f"same QPs, replayed measurements, the two controllers taking turns "
                        f"by blocks of {ds['block']} steps; means "
                        f"{ds['ratio_over_bare_mean']:.2f}×, quartiles over the blocks "
                        f"{ds['ratio_blocks_quartiles']}); target ≤ "
                        f"{TARGET_STEP_OVER_BARE}×: {verdict}. Largest "
                        f"|Δu| against the Python step: {ds['max_abs_du_vs_python_step']:.1e}. "
                        "The items of the step, timed on a twin that runs it as Python "
                        "between the kernels (the general step, for every other "
                        "configuration and the unusual steps), flown interleaved:", ""]
            out += [f"C. The step item by item, as Python between the kernels "
                    f"({r['qp_path']} path, lbmpc, N = {r['N']}, "
                    f"{r['steps']} steps; timers around {r['wrapped_calls_per_step']:.1f} calls "
                    f"per step cost {ovh['outer_us']:.2f} µs each outside and "
                    f"{ovh['inner_us']:.2f} µs inside, subtracted):", "", table_c(r, md), "",
                    f"  step / bare solver work: {r['ratio_step_over_bare_median']:.2f}× "
                    f"(medians), {r['ratio_step_over_bare_mean']:.2f}× (means); the "
                    f"uninstrumented twin's median step {r['step_plain']['median']:.1f} µs "
                    f"(instrumented {r['step_instrumented']['median']:.1f}, corrected "
                    f"{r['step_corrected']['median']:.1f}) → "
                    f"{r['ratio_plain_step_over_bare_median']:.2f}× its bare solver work; "
                    + ("" if ds or r["path"] != "riccati"
                       else f"target ≤ {TARGET_STEP_OVER_BARE}×: {verdict}. ")
                    + f"Bare work = {' + '.join(r['bare']['items'])} (median "
                    f"{r['bare']['median']:.1f} µs; the solver's own solve_time "
                    f"{r['bare_from_result']['median']:.1f} µs).", ""]
            comp = r.get("compiled")
            if comp:
                out += [f"  compiled work of the step: {comp['median_us']:.1f} µs (median; the "
                        f"bare solver and {comp['kernel_calls_per_step']:.1f} other kernel calls "
                        f"per step, {comp['kernels_median_us']:.1f} µs); the Python between "
                        f"them: {comp['glue_median_us']:.1f} µs (the uninstrumented twin's "
                        f"median step minus the compiled work's median: medians of each, so "
                        f"the items above need not add up to the step): "
                        f"{comp['floor_ratio']:.2f}× its bare solver work with no Python "
                        "between the kernels (the default step runs them in one call).", ""]
    d = payload.get("D")
    if d:
        out += ["D. Peers on the same QPs (recorded from the riccati LBMPC; per QP the "
                "peer's update + solve; ratios of medians; largest difference from our "
                "solution; ours from "
                + (d["runs"][0]["ours"]["source"] if d["runs"] else "—") + "):", "",
                table_d(d, md), ""]
    return "\n".join(out)


# ----------------------------------------------------------------------------- main
def run(args: argparse.Namespace) -> dict[str, Any]:
    """Every part asked for; the JSON-ready results."""
    quick = args.quick
    steps = args.steps or (200 if quick else 680)
    warmup = min(args.warmup, steps // 4)
    cart_steps = args.cart_steps or (200 if quick else 600)
    records = args.records or (80 if quick else 300)
    cvx_records = args.cvxpy_records or (40 if quick else 150)
    parts = args.parts.upper()
    info = machine_info(("scipy", "numba", "daqp", "osqp", "clarabel", "cvxpy"))
    src0 = src_state()
    payload: dict[str, Any] = {"quick": quick, "parts": parts, "settings": {
        "steps": steps, "warmup": warmup, "cart_steps": cart_steps, "records": records,
        "cvxpy_records": cvx_records, "seed": args.seed}}
    walls: dict[str, float] = {}
    t_all = time.perf_counter()
    with quiet_c_stdout():
        # The numba kernels are loaded from their disk cache (or compiled, after a change
        # of their sources: up to ~1 min) by the first controllers: not in any part's time.
        progress("  loading the kernels (first controllers) ...")
        t0 = time.perf_counter()
        from lbmpc.quadrotor.controllers import make_quadrotor_controller

        for p in ("riccati", "per_group", "full"):
            make_quadrotor_controller("lbmpc", qp_path=p)
        walls["kernels"] = round(time.perf_counter() - t0, 1)
        if "A" in parts:
            t0 = time.perf_counter()
            payload["A"] = run_horizon_scaling(QUICK_HORIZONS if quick else HORIZONS, KINDS,
                                               steps + warmup, warmup, args.seed)
            payload["A"]["steps"] = steps
            walls["A"] = round(time.perf_counter() - t0, 1)
        if "B" in parts:
            t0 = time.perf_counter()
            payload["B"] = run_generic_systems(CARTS, cart_steps + warmup, warmup, args.seed,
                                               reps=60 if quick else 200)
            payload["B"]["steps"] = cart_steps
            walls["B"] = round(time.perf_counter() - t0, 1)
        if "C" in parts:
            t0 = time.perf_counter()
            payload["C"] = run_step_breakdown(steps + warmup, warmup, args.seed)
            walls["C"] = round(time.perf_counter() - t0, 1)
        if "D" in parts:
            t0 = time.perf_counter()
            ours = None
            if "A" in payload:
                ours = {}
                for r in payload["A"]["runs"]:
                    if r["kind"] == "lbmpc":
                        v = r["paths"]["riccati"]
                        ours[r["N"]] = {"step_median": v["step"]["median"],
                                        "bare_median": v["bare"]["median"]}
            payload["D"] = run_peers(PEER_HORIZONS, records, cvx_records, warmup, args.seed,
                                     ours=ours, with_cvxpy=not args.no_cvxpy)
            walls["D"] = round(time.perf_counter() - t0, 1)
    info["loadavg_end"] = loadavg()
    info["wall_s"] = round(time.perf_counter() - t_all, 1)
    info["part_wall_s"] = walls
    src1 = src_state()
    info["src_changed"] = sorted(k for k in set(src0) | set(src1) if src0.get(k) != src1.get(k))
    payload["machine"] = info
    return payload


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    for var in BLAS_VARS:  # before numpy is imported (below, inside the functions)
        os.environ[var] = str(args.blas_threads)
    if "numpy" in sys.modules:  # pragma: no cover - e.g. imported by run_all.py
        print("warning: numpy was imported before the BLAS thread count was set",
              file=sys.stderr)
    if args.from_json:
        with open(args.from_json, encoding="utf-8") as fh:
            payload = json.load(fh)
        print(report(payload, args.markdown))
        return 0
    payload = run(args)
    print(report(payload, args.markdown))
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump(payload, fh, indent=2, default=_json_default)
        progress(f"wrote {args.json}")
    return 0


def _json_default(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, float) and math.isnan(o):
        return None
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")


if __name__ == "__main__":
    raise SystemExit(main())

"""Start-up: from ``import lbmpc`` to a controller ready for its first step, cold and warm.

Issue 14 item 5: a controller should be ready for its first step within 2 s of the
import on a machine where it has run once (numba's cache warm), and the first run after
an install should say that it compiles and how long that takes. What is measured, each
in a fresh process (``python -c``), with ``time.perf_counter`` from the first line of the
process:

* ``import lbmpc`` alone (the package's facade: no numpy);
* for each controller kind (``--kinds``): ``from lbmpc.quadrotor import make_controller``,
  ``make_controller(kind)`` and their sum, *ready* (the issue's number: import to a
  controller whose first step does not compile or load anything), with the process's
  CPU time; then the simulator's construction (``QuadrotorSimulator``: it loads its own
  kernels), the first ``ctrl.reset`` + ``ctrl.step`` and the median of the next 20 steps;
  and the whole process's wall time seen from outside (the interpreter's start included);
* *cold*: the same with ``NUMBA_CACHE_DIR`` set to a new, empty folder (as the first run
  after an install: numba compiles every kernel; a listener on numba's ``numba:compile``
  event counts them and their time, as ``lbmpc._compilation`` does, so that any version
  can be measured) for the first kind; *warm*: the runs after it, in that folder (the
  in-tree ``__pycache__`` is neither read nor written; ``--default-cache`` uses numba's
  usual location instead).

Warm cases run ``--repeats`` times, interleaved; the table gives the median (and the
minimum of *ready*, the least disturbed by other load). The header gives the machine, its
load before and after, the versions, the BLAS thread variables (set to 1 before numpy is
imported, as the CLI does; ``--blas-threads``) and whether Python caches bytecode (with
``PYTHONDONTWRITEBYTECODE=1`` every process compiles lbmpc's sources again, ~0.2 s;
``--bytecode`` lets the children cache it in a temporary folder).

Usage::

    .venv/bin/python benchmarks/bench_startup.py              # ~1.5 min (one cold run)
    .venv/bin/python benchmarks/bench_startup.py --no-cold --repeats 9
    .venv/bin/python benchmarks/bench_startup.py --markdown   # README-ready table
    .venv/bin/python benchmarks/bench_startup.py --src /path/to/other/checkout/src  # another version

A benchmark, not a test: it asserts nothing, and its numbers depend on the machine and
its load (both in the header).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import textwrap
import time
from collections.abc import Sequence
from typing import Any

from _machine import BLAS_VARS, loadavg, machine_info  # this folder (on sys.path as a script)

KINDS = ("lbmpc", "linear", "offset_free", "lqr")
TARGET_READY_S = 2.0

#: The child of one case: prints one JSON line of stage times (seconds).
_CHILD = r"""
import time
_t0 = time.perf_counter(); _c0 = time.process_time()
import json, sys
kind, cold = sys.argv[1], sys.argv[2] == "1"
out = {}
if kind == "import":
    import lbmpc
    out["import_lbmpc"] = time.perf_counter() - _t0
    print(json.dumps(out)); raise SystemExit
compiled = []
if cold:  # count the outermost numba compilations (the numba:compile event), as lbmpc does
    from numba.core import event

    class _Count(event.Listener):
        depth, t = 0, 0.0
        def on_start(self, ev):
            self.depth += 1
            if self.depth == 1:
                self.t = time.perf_counter()
        def on_end(self, ev):
            self.depth -= 1
            if self.depth == 0:
                compiled.append(time.perf_counter() - self.t)

    event.register("numba:compile", _Count())
t = time.perf_counter()
import lbmpc
out["import_lbmpc"] = time.perf_counter() - t
t = time.perf_counter()
from lbmpc.quadrotor import make_controller
out["import_app"] = time.perf_counter() - t
t = time.perf_counter()
ctrl = make_controller(kind)
out["make"] = time.perf_counter() - t
out["ready"] = time.perf_counter() - _t0
out["ready_cpu"] = time.process_time() - _c0
import numpy as np
from lbmpc.quadrotor.scenarios import hover_state
from lbmpc.quadrotor.simulator import QuadrotorSimulator
t = time.perf_counter()
sim = QuadrotorSimulator(seed=0)
y = sim.reset(hover_state(-1.0, 0.0, 1.0), seed=0)
out["simulator"] = time.perf_counter() - t
sp = np.array([-1.0, 0.0, 1.0])
t = time.perf_counter()
ctrl.reset(y)
u = ctrl.step(y, sp)
out["first_step"] = time.perf_counter() - t
later = []
for i in range(20):
    y = sim.step(u)
    t = time.perf_counter()
    u = ctrl.step(y, sp)
    later.append(time.perf_counter() - t)
out["later_step"] = sorted(later)[len(later) // 2]
if cold:
    out["compiled"] = len(compiled)
    out["compile_s"] = sum(compiled)
print(json.dumps(out))
"""


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description="Start-up time: import to a controller ready to step.")
    p.add_argument("--kinds", default="lbmpc,linear,lqr",
                   help=f"controller kinds, comma-separated, of {', '.join(KINDS)} "
                        "(default lbmpc,linear,lqr; the cold run uses the first)")
    p.add_argument("--repeats", type=int, default=5, help="warm runs per case (default 5)")
    p.add_argument("--no-cold", action="store_true",
                   help="skip the cold run (the warm runs then use numba's usual cache)")
    p.add_argument("--default-cache", action="store_true",
                   help="warm runs with numba's usual cache location, not the cold run's folder")
    p.add_argument("--src", default=None,
                   help="PYTHONPATH of the children: another checkout's src (default: the installed lbmpc)")
    p.add_argument("--bytecode", action="store_true",
                   help="let the children cache bytecode (in a temporary folder), also when "
                        "PYTHONDONTWRITEBYTECODE is set")
    p.add_argument("--blas-threads", type=int, default=1,
                   help="BLAS thread variables of the children (default 1, as the CLI)")
    p.add_argument("--markdown", action="store_true", help="print Markdown tables")
    p.add_argument("--json", metavar="PATH", default=None, help="write the results as JSON")
    args = p.parse_args(argv)
    kinds = tuple(k.strip() for k in args.kinds.split(",") if k.strip())
    bad = [k for k in kinds if k not in KINDS]
    if bad or not kinds:
        p.error(f"--kinds: unknown {bad}; choose from {', '.join(KINDS)}")
    if args.repeats < 1:
        p.error("--repeats must be >= 1")
    args.kinds = kinds
    return args


def _child_env(args: argparse.Namespace, cache_dir: str | None, pyc_dir: str | None) -> dict[str, str]:
    env = dict(os.environ)
    for var in BLAS_VARS:
        env[var] = str(args.blas_threads)
    if args.src:
        env["PYTHONPATH"] = os.path.abspath(args.src)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    if pyc_dir is not None:
        env.pop("PYTHONDONTWRITEBYTECODE", None)
        env["PYTHONPYCACHEPREFIX"] = pyc_dir
    return env


def run_case(kind: str, cold: bool, env: dict[str, str]) -> dict[str, Any]:
    """One fresh process: its stage times and its wall time seen from here."""
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _CHILD, kind, "1" if cold else "0"], env=env,
                          capture_output=True, text=True, cwd=tempfile.gettempdir())
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"{kind} ({'cold' if cold else 'warm'}) failed:\n{proc.stderr}")
    out: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    out["process"] = wall
    return out


def summarise(runs: list[dict[str, Any]]) -> dict[str, Any]:
    keys = sorted({k for r in runs for k in r})
    med = {k: statistics.median(r[k] for r in runs if k in r) for k in keys}
    med["runs"] = len(runs)
    if "ready" in med:
        med["ready_min"] = min(r["ready"] for r in runs)
    return med


def measure(args: argparse.Namespace) -> dict[str, Any]:
    cases: dict[str, Any] = {}
    tmp = tempfile.mkdtemp(prefix="lbmpc-bench-startup-")
    try:
        pyc = os.path.join(tmp, "pyc") if args.bytecode else None
        cache = None if args.no_cold else os.path.join(tmp, "numba-cache")
        if args.bytecode:  # the first process writes the bytecode; not measured
            run_case("import", False, _child_env(args, cache, pyc))
        if not args.no_cold:
            kind = args.kinds[0]
            print(f"cold: {kind}, empty NUMBA_CACHE_DIR (compiles every kernel, ~1 min)...",
                  file=sys.stderr, flush=True)
            cases[f"{kind}, cold"] = summarise([run_case(kind, True, _child_env(args, cache, pyc))])
        warm_cache = None if args.default_cache else cache
        env = _child_env(args, warm_cache, pyc)
        if args.no_cold or args.default_cache:  # make sure every kernel is in that cache
            for kind in args.kinds:
                run_case(kind, False, env)
        runs: dict[str, list[dict[str, Any]]] = {"import lbmpc": []}
        runs.update({f"{k}, warm": [] for k in args.kinds})
        for i in range(args.repeats):
            print(f"warm round {i + 1}/{args.repeats}...", file=sys.stderr, flush=True)
            runs["import lbmpc"].append(run_case("import", False, env))
            for kind in args.kinds:
                runs[f"{kind}, warm"].append(run_case(kind, False, env))
        for name, rs in runs.items():
            cases[name] = summarise(rs)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return cases


COLUMNS = (
    ("runs", "runs", "{:d}"),
    ("import_lbmpc", "import lbmpc s", "{:.3f}"),
    ("import_app", "import app s", "{:.3f}"),
    ("make", "make s", "{:.3f}"),
    ("ready", "ready s", "{:.3f}"),
    ("ready_min", "ready min s", "{:.3f}"),
    ("ready_cpu", "ready CPU s", "{:.3f}"),
    ("simulator", "simulator s", "{:.3f}"),
    ("first_step", "1st step ms", "{:.2f}", 1e3),
    ("later_step", "step ms", "{:.2f}", 1e3),
    ("process", "process s", "{:.2f}"),
    ("compiled", "compiled", "{:d}"),
    ("compile_s", "compiling s", "{:.1f}"),
)

#: What the columns mean (printed under the table).
LEGEND = (
    "import lbmpc: `import lbmpc`; import app: `from lbmpc.quadrotor import make_controller`; "
    "make: `make_controller(kind)`; ready: the three, from the process's first line "
    "(median; min: the least disturbed run; CPU: the process's CPU time); simulator: "
    "`QuadrotorSimulator` built and reset; 1st step: `ctrl.reset` + the first `ctrl.step`; "
    "step: median of the next 20; process: the whole child process seen from outside "
    "(interpreter start and exit included); compiled / compiling: the functions numba "
    "compiled and the time it took (cold run)."
)


def _cell(case: dict[str, Any], col: tuple[Any, ...]) -> str:
    key, fmt = col[0], col[2]
    if key not in case:
        return ""
    value = case[key] * (col[3] if len(col) > 3 else 1)
    return fmt.format(round(value)) if fmt == "{:d}" else fmt.format(value)


def print_report(info: dict[str, Any], cases: dict[str, Any], args: argparse.Namespace,
                 load_end: list[float]) -> None:
    v = info["versions"]
    bytecode = ("cached (--bytecode)" if args.bytecode else
                "not cached (PYTHONDONTWRITEBYTECODE=1: each process compiles lbmpc's sources)"
                if os.environ.get("PYTHONDONTWRITEBYTECODE") else "cached (__pycache__)")
    lines = [
        ("date", info["date"]),
        ("machine", f"{info['cpu']}, nproc {info['nproc']}, usable cores {info['usable_cores']}"),
        ("load", f"{info['loadavg_start']} before, {load_end} after"),
        ("platform", info["platform"]),
        ("versions", ", ".join(f"{k} {val}" for k, val in v.items())),
        ("BLAS", ", ".join(f"{k}={args.blas_threads}" for k in BLAS_VARS)),
        ("bytecode", bytecode),
        ("lbmpc", os.path.abspath(args.src) if args.src else "installed"),
        ("warm cache", "numba's usual location" if (args.no_cold or args.default_cache)
         else "the cold run's NUMBA_CACHE_DIR"),
    ]
    rows = [(name, case) for name, case in cases.items()]
    cols = [c for c in COLUMNS if any(c[0] in case for _, case in rows)]
    title = (f"Start-up of a controller (ready = import to a controller ready for its first "
             f"step; target ≤ {TARGET_READY_S:g} s warm)")
    if args.markdown:
        print(f"**{title}**\n")
        for k, val in lines:
            print(f"- {k}: {val}")
        print()
        print("| case | " + " | ".join(c[1] for c in cols) + " |")
        print("|---|" + "---:|" * len(cols))
        for name, case in rows:
            print(f"| {name} | " + " | ".join(_cell(case, c) for c in cols) + " |")
        print(f"\n{LEGEND}")
        return
    print(title)
    for k, val in lines:
        print(f"  {k:<10} {val}")
    print()
    width = max(len(name) for name, _ in rows)
    print(f"  {'case':<{width}}  " + "  ".join(f"{c[1]:>{max(len(c[1]), 7)}}" for c in cols))
    for name, case in rows:
        print(f"  {name:<{width}}  "
              + "  ".join(f"{_cell(case, c):>{max(len(c[1]), 7)}}" for c in cols))
    print()
    print(textwrap.fill(LEGEND, width=100, initial_indent="  ", subsequent_indent="  "))


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    for var in BLAS_VARS:
        os.environ[var] = str(args.blas_threads)
    info = machine_info(("lbmpc", "numba", "llvmlite", "scipy", "highspy", "daqp"))
    cases = measure(args)
    load_end = loadavg()
    print_report(info, cases, args, load_end)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as fh:
            json.dump({"machine": info, "load_end": load_end, "cases": cases,
                       "options": {k: v for k, v in vars(args).items() if k != "json"}},
                      fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())

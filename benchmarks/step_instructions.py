"""Instructions per controller step of two source trees (valgrind's callgrind).

On a shared VM the step's wall time swings by 2× from run to run; an instruction count
does not. This script compares the default controller (``make_controller("lbmpc")``) of
two checkouts on the same closed loop:

1. the ``--new`` tree flies the paper's step manoeuvre on the simulator (seed 0) and its
   measurements and set points are recorded (so that replaying them repeats that tree's
   own closed loop exactly);
2. each tree replays them into a fresh controller, under ``valgrind --tool=callgrind``,
   for ``--short`` and ``--long`` steps; (count(long) − count(short)) / (long − short) is
   the cost of one step, without the imports and the construction.

Numba compiles again for the CPU valgrind emulates: the first valgrind run of a tree
compiles every kernel (tens of minutes) and caches them; the script does that in a
throwaway run first. Expect about 10 minutes per tree and run afterwards on 2 cores.

Usage::

    .venv/bin/python benchmarks/step_instructions.py --ref /path/to/old/src --new src

This is a benchmark, not a test; it needs ``valgrind`` on the PATH.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import subprocess
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

#: Runs in a child process with the tree first on sys.path: record or replay.
CHILD = r"""
import os, sys
for v in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ[v] = "1"
sys.path.insert(0, sys.argv[1])
import numpy as np
from lbmpc.quadrotor import make_controller
mode, path, n = sys.argv[2], sys.argv[3], int(sys.argv[4])
ctrl = make_controller("lbmpc")
if mode == "record":
    from lbmpc.simulation.closed_loop import step_manoeuvre
    from lbmpc.quadrotor.scenarios import hover_state
    from lbmpc.quadrotor.simulator import QuadrotorSimulator
    sched = step_manoeuvre(repeats=4)
    sim = QuadrotorSimulator(seed=0)
    y = sim.reset(hover_state(-1.0, 0.0, 1.0))
    ctrl.reset(y)
    ys, sps = [y], []
    for i in range(n):
        sp = sched.at(i * sim.dt)
        sps.append(sp)
        y = sim.step(ctrl.step(y, sp))
        ys.append(y)
    np.savez(path, ys=np.array(ys), sps=np.array(sps))
else:
    data = np.load(path)
    ys, sps = data["ys"], data["sps"]
    ctrl.reset(ys[0])
    for i in range(n):
        ctrl.step(ys[i], sps[i])
"""


def parse_args(argv: Sequence[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(description="Instructions per LBMPC step of two source trees.")
    p.add_argument("--ref", required=True, help="the reference tree's src folder")
    p.add_argument("--new", required=True, help="the new tree's src folder")
    p.add_argument("--short", type=int, default=100, help="steps of the short run (default 100)")
    p.add_argument("--long", type=int, default=600, help="steps of the long run (default 600)")
    args = p.parse_args(argv)
    if not 1 <= args.short < args.long:
        p.error("--short and --long must satisfy 1 <= short < long")
    if shutil.which("valgrind") is None:
        p.error("valgrind is not on the PATH")
    return args


def _run(tree: str, mode: str, data: Path, n: int, work: Path, valgrind: bool) -> int:
    """Run the child; under valgrind, return its instruction count (0 otherwise)."""
    script = work / "child.py"
    script.write_text(CHILD)
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1", OMP_NUM_THREADS="1",
               MKL_NUM_THREADS="1", NUMBA_NUM_THREADS="1")
    cmd = [sys.executable, str(script), tree, mode, str(data), str(n)]
    if valgrind:
        out = work / "callgrind.out"
        cmd = ["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", *cmd]
    res = subprocess.run(cmd, env=env, capture_output=True, text=True, check=True)
    if not valgrind:
        return 0
    m = re.search(r"Collected : (\d+)", res.stderr)
    if m is None:
        raise RuntimeError(f"no instruction count in valgrind's output:\n{res.stderr[-2000:]}")
    return int(m.group(1))


def main(argv: Sequence[str] | None = None) -> int:
    args = parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        data = work / "inputs.npz"
        _run(args.new, "record", data, args.long, work, valgrind=False)
        per_step = {}
        for name, tree in (("ref", args.ref), ("new", args.new)):
            print(f"{name}: {tree}", flush=True)
            _run(tree, "replay", data, 1, work, valgrind=True)  # compile for valgrind's CPU
            short = _run(tree, "replay", data, args.short, work, valgrind=True)
            long = _run(tree, "replay", data, args.long, work, valgrind=True)
            per_step[name] = (long - short) / (args.long - args.short)
            print(f"  {per_step[name]:,.0f} instructions per step "
                  f"({short:,} for {args.short} steps, {long:,} for {args.long})", flush=True)
    ratio = per_step["new"] / per_step["ref"]
    print(f"new / ref: {ratio:.3f} ({100 * (ratio - 1):+.1f} %)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

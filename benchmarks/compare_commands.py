"""Compare the commands of two versions of lbmpc over the same closed loop.

Each version runs in its own process (``PYTHONPATH=<src>``): the step manoeuvre of
``bench_step.py`` on the nonlinear simulator (seed 0), ``--steps`` periods, for both
kinds (``lbmpc``, ``linear``) with the default controller (DAQP, QP form). The command
sequences are compared entry by entry; the exit status is 1 if the largest difference
is not below ``--tol``.

Usage::

    .venv/bin/python benchmarks/compare_commands.py --ref /path/to/old/src --new src
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from collections.abc import Sequence

_RUN = r"""
import json, sys
import numpy as np
from lbmpc.simulation.closed_loop import step_manoeuvre
from lbmpc.quadrotor.controllers import make_quadrotor_controller
from lbmpc.quadrotor.scenarios import hover_state
from lbmpc.quadrotor.simulator import QuadrotorSimulator

kind, steps = sys.argv[1], int(sys.argv[2])
ctrl = make_quadrotor_controller(kind)
sim = QuadrotorSimulator(seed=0)
sched = step_manoeuvre(low=-1.0, high=1.0, height=1.0, hold=3.5, repeats=2, settle=3.0)
y = sim.reset(hover_state(-1.0, 0.0, 1.0), seed=0)
ctrl.reset(y)
us = []
for i in range(steps):
    u = ctrl.step(y, sched.at(i * sim.dt))
    us.append(u.tolist())
    y = sim.step(u)
    if sim.done:
        break
print(json.dumps(us))
"""


def _commands(src: str, kind: str, steps: int) -> list[list[float]]:
    env = dict(os.environ, PYTHONPATH=os.path.abspath(src), OPENBLAS_NUM_THREADS="1",
               OMP_NUM_THREADS="1", MKL_NUM_THREADS="1")
    out = subprocess.run([sys.executable, "-c", _RUN, kind, str(steps)], env=env,
                         check=True, capture_output=True, text=True).stdout
    result: list[list[float]] = json.loads(out.strip().splitlines()[-1])
    return result


def main(argv: Sequence[str] | None = None) -> int:
    """Run both versions and print the largest command difference per kind."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--ref", required=True, help="src directory of the reference version")
    p.add_argument("--new", default="src", help="src directory of the new version (src)")
    p.add_argument("--steps", type=int, default=400)
    p.add_argument("--tol", type=float, default=1e-8)
    args = p.parse_args(argv)
    ok = True
    for kind in ("lbmpc", "linear"):
        a = _commands(args.ref, kind, args.steps)
        b = _commands(args.new, kind, args.steps)
        if len(a) != len(b):
            print(f"{kind}: {len(a)} vs {len(b)} steps")
            ok = False
            continue
        worst = max((abs(x - y) for ra, rb in zip(a, b, strict=True)
                     for x, y in zip(ra, rb, strict=True)), default=0.0)
        print(f"{kind}: {len(a)} steps, largest command difference {worst:.3e}")
        ok = ok and worst < args.tol
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())

"""``lbmpc simulate``: fly one controller on the simulator for a hover or step scenario."""

from __future__ import annotations

import argparse

from lbmpc import quadrotor as quad
from lbmpc.cli._common import ProgressBar, add_run_options, format_table, output_dir, write_json
from lbmpc.closed_loop import SetpointSchedule, step_manoeuvre
from lbmpc.plotting import plot_step_response, save_figure
from lbmpc.scenarios import hover_state, run_runs, summarise_run

__all__ = ["register", "run"]


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="fly a controller on the nonlinear simulator (hover or steps)",
        description="Run one closed-loop scenario and write its trajectory (CSV, NPZ), "
        "metrics (JSON) and a figure (PNG).",
    )
    add_run_options(p, duration=20.0, out="results/simulate")
    p.add_argument("--controller", default="lqr", choices=("lbmpc", "linear", "lqr"))
    p.add_argument("--scenario", default="hover", choices=("hover", "step"))
    p.add_argument("--setpoint", nargs=3, type=float, default=(0.0, 0.0, 1.0),
                   metavar=("X1", "X2", "X3"), help="hover set point [m] (hover scenario)")
    p.add_argument("--preset", default="safe", choices=("safe", "paper"),
                   help="safe (default): the project's safety features; paper: the paper's "
                   "formulation (for lqr: no measurement screen beyond non-finite values)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    duration = 20.0 if args.duration is None else args.duration
    if args.scenario == "hover":
        schedule = SetpointSchedule.constant(args.setpoint)
        x0 = hover_state(*args.setpoint)
    else:
        schedule = step_manoeuvre(repeats=max(1, int((duration - 3.0) // 7.0)))
        x0 = hover_state(-1.0, 0.0, 1.0)
    if args.controller == "lqr":
        ctrl = quad.make_controller("lqr", robust_estimator=args.preset == "safe")
    else:
        ctrl = quad.make_controller(args.controller, preset=args.preset)
    runs = run_runs({args.controller: ctrl}, schedule, duration, x0, seed=args.seed,
                    progress=lambda label: ProgressBar(label, enabled=not args.no_progress))
    traj = runs[args.controller]
    out = output_dir(args.out)
    traj.save_csv(out / "trajectory.csv")
    traj.save_npz(out / "trajectory.npz")
    metrics = summarise_run(traj)
    write_json(out / "metrics.json", metrics)
    save_figure(plot_step_response(runs, axis=0), out / "trajectory.png")
    print(format_table(["axis", "rms error m"],
                       [[k, v] for k, v in metrics["rms_error_m"].items()]))
    print(f"min height {metrics['min_height_m']:.3f} m; plant {metrics['plant_status']}; "
          f"wrote {out}/")
    return 0

"""``lbmpc simulate``: fly one controller on the simulator for a hover or step scenario."""

from __future__ import annotations

import argparse
import dataclasses

from lbmpc import quadrotor as quad
from lbmpc.cli._common import (
    add_run_options,
    check_duration,
    format_table,
    health_limits,
    health_report,
    open_output,
    progress_factory,
    used_controller_options,
    write_json,
    write_run_files,
)
from lbmpc.quadrotor.plotting import plot_step_response, save_figure
from lbmpc.quadrotor.scenarios import hover_state, run_health, run_runs, summarise_run
from lbmpc.simulation.closed_loop import SetpointSchedule, step_manoeuvre

__all__ = ["DEFAULT_SETPOINT", "check_setpoint", "register", "run"]

#: Hover set point of ``--scenario hover`` without ``--setpoint`` [m].
DEFAULT_SETPOINT: tuple[float, float, float] = (0.0, 0.0, 1.0)
#: Indices of the positions x1, x2, x3 in the state (the bounds of X that a set point must meet).
_POSITIONS: tuple[int, int, int] = (0, 4, 8)


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "simulate",
        help="fly a controller on the nonlinear simulator (hover or steps)",
        description="Run one closed-loop scenario and write its trajectory (CSV, NPZ), "
        "metrics (JSON) and a figure (PNG).",
    )
    add_run_options(p, duration=20.0, out="results/simulate")
    p.add_argument("--controller", default="lqr", choices=("lbmpc", "linear", "offset_free", "lqr"),
                   help="the one controller to fly: lbmpc (the paper's LBMPC), linear (linear "
                   "MPC: LBMPC with learning off), offset_free (offset-free MPC: linear MPC with "
                   "a disturbance estimate) or lqr (LQR with the estimator, the quickest; "
                   "default: lqr). `lbmpc demo --controllers` flies several")
    p.add_argument("--scenario", default="hover", choices=("hover", "step"),
                   help="hover: hold --setpoint from a hover there (default); step: the paper's "
                   "step manoeuvre (x1 between -1 m and +1 m at 1 m height, a step every 3.5 s, "
                   "as many as --duration holds; --setpoint is an error with it)")
    lo, hi = quad.X_LOWER[list(_POSITIONS)], quad.X_UPPER[list(_POSITIONS)]
    p.add_argument("--setpoint", nargs=3, type=float, default=None, metavar=("X1", "X2", "X3"),
                   help="hover set point [m] of --scenario hover, inside X: x1 in "
                   f"[{lo[0]:g}, {hi[0]:g}], x2 in [{lo[1]:g}, {hi[1]:g}], x3 (height) in "
                   f"[{lo[2]:g}, {hi[2]:g}] (default: "
                   f"{' '.join(f'{v:g}' for v in DEFAULT_SETPOINT)})")
    p.add_argument("--preset", default="safe", choices=("safe", "paper"),
                   help="safe (default): the project's safety features; paper: the paper's "
                   "formulation (for lqr: no measurement screen beyond non-finite values)")
    p.set_defaults(func=run)


def check_setpoint(setpoint: tuple[float, ...] | list[float]) -> tuple[float, float, float]:
    """``--setpoint``, checked against the position bounds of X (the facts' X).

    Raises
    ------
    ValueError
        Naming ``--setpoint`` and the bounds, for a set point outside X (a hover there
        starts outside the state constraints) or one that is not finite.
    """
    lo, hi = quad.X_LOWER[list(_POSITIONS)], quad.X_UPPER[list(_POSITIONS)]
    values = tuple(float(v) for v in setpoint)
    bad = [f"{name} = {v:g} not in [{a:g}, {b:g}]" for name, v, a, b in
           zip(("x1", "x2", "x3"), values, lo, hi, strict=True) if not a <= v <= b]
    if bad:
        raise ValueError(
            f"--setpoint {' '.join(f'{v:g}' for v in values)} is outside the state constraints X "
            f"({'; '.join(bad)}): X holds x1 in [{lo[0]:g}, {hi[0]:g}] m, x2 in [{lo[1]:g}, "
            f"{hi[1]:g}] m and the height x3 in [{lo[2]:g}, {hi[2]:g}] m")
    return values[0], values[1], values[2]


def _check_args(args: argparse.Namespace) -> tuple[float, float, float]:
    """The hover set point; exit-2 errors for flags that do not go together."""
    if args.scenario == "step" and args.setpoint is not None:
        raise ValueError("--setpoint applies to --scenario hover only: --scenario step flies the "
                         "paper's step manoeuvre (x1 between -1 m and +1 m at 1 m height); "
                         "drop --setpoint, or use --scenario hover --setpoint X1 X2 X3")
    return check_setpoint(DEFAULT_SETPOINT if args.setpoint is None else args.setpoint)


def run(args: argparse.Namespace) -> int:
    setpoint = _check_args(args)
    duration = 20.0 if args.duration is None else args.duration
    if args.scenario == "hover":
        schedule = SetpointSchedule.constant(setpoint)
        x0 = hover_state(*setpoint)
    else:
        schedule = step_manoeuvre(repeats=max(1, int((duration - 3.0) // 7.0)))
        x0 = hover_state(-1.0, 0.0, 1.0)
    from lbmpc.quadrotor.simulator import QuadrotorTruth

    options = ({"robust_estimator": args.preset == "safe"} if args.controller == "lqr"
               else {"preset": args.preset})
    ctrl = quad.make_controller(args.controller, **options)
    limits = health_limits(args)
    check_duration(args)
    used = {
        "scenario": {"type": args.scenario, "duration": duration, "seed": args.seed,
                     "setpoint": list(setpoint) if args.scenario == "hover" else None,
                     "x0": x0.tolist(), "schedule": schedule.to_dict()},
        "controllers": {args.controller: used_controller_options(args.controller, options,
                                                                 paper=False)},
        "truth": dataclasses.asdict(QuadrotorTruth()), "truth_is_default": True,
        "plant_options": {},
    }
    with open_output(args, used=used) as folder:
        out = folder.path
        runs = run_runs({args.controller: ctrl}, schedule, duration, x0, seed=args.seed,
                        progress=progress_factory(args))
        traj = runs[args.controller]
        metrics = summarise_run(traj)
        health = run_health(traj, args.controller)
        write_run_files(traj, out, f"trajectory_{args.controller}")
        config = {"scenario": args.scenario, "controller": args.controller, "preset": args.preset,
                  "duration": duration, "seed": args.seed, "x0": x0.tolist(),
                  "schedule": schedule.to_dict()}
        write_json(out / "metrics.json", {"config": config, "metrics": {args.controller: metrics},
                                          "summary": {}, "health": {args.controller: health.to_dict()}})
        save_figure(plot_step_response(runs, axis=0, zoom=args.scenario == "step"),
                    out / "trajectory.png")
        print(format_table(["axis", "rms error m"],
                           [[k, v] for k, v in metrics["rms_error_m"].items()]))
        print(f"min height {metrics['min_height_m']:.3f} m")
        code = health_report(args, [health], limits, out=folder)
    print(f"wrote results to {out}/")
    return code

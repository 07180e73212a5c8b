"""``lbmpc demo``: the paper's step manoeuvre, with trajectories, metrics and a Fig. 1-style plot."""

from __future__ import annotations

import argparse
from pathlib import Path

from lbmpc.cli._common import ProgressBar, add_run_options, format_table, output_dir, write_json
from lbmpc.plotting import plot_step_response, save_figure
from lbmpc.scenarios import ScenarioResult, StepScenario, run_step_scenario

__all__ = ["DEMO_CONTROLLERS", "register", "run", "write_step_outputs"]

#: Controllers the demo flies, in plotting order.
DEMO_CONTROLLERS: tuple[str, ...] = ("lqr",)


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "demo",
        help="fly the paper's step manoeuvre and write trajectories, metrics and a figure",
        description="Hover at x1 = -1 m, height 1 m; command x1 = +1 m for 3.5 s, back to -1 m; "
        "repeated four times, on the nonlinear quadrotor simulator.",
    )
    add_run_options(p, duration=StepScenario().run_length(), out="results/demo")
    p.add_argument("--repeats", type=int, default=4, help="number of up-and-down steps")
    p.add_argument("--controllers", nargs="+", default=list(DEMO_CONTROLLERS),
                   choices=("lbmpc", "linear", "lqr"), help="controllers to fly")
    p.set_defaults(func=run)


def write_step_outputs(result: ScenarioResult, out: Path, *, title: str) -> list[Path]:
    """Trajectory CSVs, the metrics JSON and the figure of a step scenario."""
    files = [traj.save_csv(out / f"trajectory_{label}.csv")
             for label, traj in result.trajectories.items()]
    files.append(write_json(out / "metrics.json", {"config": result.config,
                                                   "metrics": result.metrics}))
    fig = plot_step_response(result.trajectories, axis=0, title=title)
    files.extend(save_figure(fig, out / "step_response.png"))
    return files


def summary_rows(result: ScenarioResult) -> list[list[object]]:
    """One row per controller and step."""
    rows: list[list[object]] = []
    for label, m in result.metrics.items():
        for s in m["steps"]:
            rows.append([label, s["index"], f"{s['start']:+.0f}->{s['target']:+.0f}",
                         s["overshoot_pct"], s["rise_time"] if s["rise_time"] is not None else
                         float("nan"), s["settling_time"] if s["settling_time"] is not None
                         else float("nan"), s["rms_error"]])
    return rows


def run(args: argparse.Namespace) -> int:
    scenario = StepScenario(repeats=args.repeats, seed=args.seed, duration=args.duration)
    result = run_step_scenario(
        scenario, args.controllers,
        progress=lambda label: ProgressBar(label, enabled=not args.no_progress),
    )
    out = output_dir(args.out)
    files = write_step_outputs(result, out, title="Step response on the nonlinear simulator")
    print(format_table(["controller", "step", "move", "overshoot %", "rise s", "settle s",
                        "rms m"], summary_rows(result)))
    print()
    for label, m in result.metrics.items():
        print(f"{label}: min height {m['min_height_m']:.3f} m, RMS error x1 "
              f"{m['rms_error_m']['x1']:.3f} m, state-constraint violations "
              f"{m['state_constraint_violations']}, plant {m['plant_status']}")
    print(f"wrote {len(files)} files to {out}/")
    return 0

"""``lbmpc demo``: the ``step`` scenario with both controllers and the comparison table."""

from __future__ import annotations

import argparse
from dataclasses import replace

from lbmpc.cli._common import (
    add_run_options,
    check_duration,
    controller_options,
    experiment_config,
    fly_scenario,
    format_table,
    health_limits,
    health_report,
    open_output,
    positive_int,
    progress_factory,
    scenario_builds,
    scenario_used,
)
from lbmpc.cli.step import COMPARISON_HEADERS, comparison_rows, write_step_outputs
from lbmpc.quadrotor.scenarios import MPC_CONTROLLERS, StepScenario, run_step_scenario

__all__ = ["DEMO_CONTROLLERS", "register", "run", "summary_rows", "write_step_outputs"]

#: Controllers the demo flies, in plotting order.
DEMO_CONTROLLERS: tuple[str, ...] = MPC_CONTROLLERS


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "demo",
        help="the paper's step manoeuvre with LBMPC and linear MPC, and the comparison table",
        description="Hover at x1 = -1 m, height 1 m; command x1 = +1 m for 3.5 s, back to -1 m; "
        "repeated six times, on the nonlinear quadrotor simulator, with LBMPC and linear "
        "MPC (the `step` scenario without its closer-spaced variant; see `lbmpc step`).",
    )
    add_run_options(p, duration=StepScenario().run_length(), out="results/demo", from_config=True)
    p.add_argument("--repeats", type=positive_int, default=None, metavar="N",
                   help=f"number of up-and-down steps (default {StepScenario().repeats})")
    p.add_argument("--controllers", nargs="+", default=list(DEMO_CONTROLLERS), metavar="KIND",
                   choices=("lbmpc", "linear", "offset_free", "lqr"),
                   help="one or more controllers to fly, each one of lbmpc, linear, offset_free "
                   "(offset-free MPC), lqr "
                   f"(default: {' '.join(DEMO_CONTROLLERS)}); plural because it takes several, "
                   "where `lbmpc simulate --controller` flies one")
    p.add_argument("--config", metavar="TOML", default=None,
                   help="read scenario, controller, plant and [truth] options from a TOML file "
                   "(flags override it; examples in configs/; default: none, the built-in "
                   "defaults)")
    p.set_defaults(func=run)


def summary_rows(result: object) -> list[list[object]]:
    """One row per controller and step (any controllers)."""
    rows: list[list[object]] = []
    for label, m in result.metrics.items():  # type: ignore[attr-defined]
        for s in m["steps"]:
            rows.append([label, s["index"] + 1, f"{s['start']:+.0f}->{s['target']:+.0f}",
                         s["overshoot_pct"], s["rise_time"] if s["rise_time"] is not None else
                         float("nan"), s["settling_time"] if s["settling_time"] is not None
                         else float("nan"), s["rms_error"]])
    return rows


def run(args: argparse.Namespace) -> int:
    limits = health_limits(args)
    check_duration(args)
    cfg = experiment_config(args)
    sc = cfg.scenario_as(StepScenario, repeats=args.repeats, seed=args.seed,
                         duration=args.duration)
    sc = replace(sc, close_hold=0.0)
    opts = controller_options(args, cfg, kinds=args.controllers)
    from lbmpc.quadrotor.scenarios import built_ahead

    # The controllers first (the flight takes them): a set-up error leaves --out untouched.
    with built_ahead(scenario_builds(sc, opts, args.controllers)), \
            open_output(args, used=scenario_used(sc, opts, cfg, kinds=args.controllers)) as folder:
        out = folder.path
        result = fly_scenario(run_step_scenario, sc, opts, cfg, controllers=args.controllers,
                              progress=progress_factory(args))
        write_step_outputs(result, out, title="Step response on the nonlinear simulator")
        if result.summary:
            print(format_table(COMPARISON_HEADERS, comparison_rows(result.summary)))
            later = result.summary["later"]
            if later:
                print(f"\nsteps {result.summary['later_from'] + 1}+: mean overshoot LBMPC "
                      f"{later['overshoot_pct_lbmpc']:.2f} %, linear MPC "
                      f"{later['overshoot_pct_linear']:.2f} %")
        else:
            print(format_table(["controller", "step", "move", "overshoot %", "rise s",
                                "settle s", "rms m"], summary_rows(result)))
        print()
        for label, m in result.metrics.items():
            print(f"{label}: min height {m['min_height_m']:.3f} m, RMS error x1 "
                  f"{m['rms_error_m']['x1']:.3f} m")
        code = health_report(args, list(result.health.values()), limits, out=folder)
    print(f"wrote {len(folder.manifest['files'])} files to {out}/ (listed in manifest.json)")
    return code

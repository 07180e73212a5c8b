"""``lbmpc step``: the paper's Fig. 1, repeated ±1 m steps with LBMPC and linear MPC."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lbmpc.cli._common import (
    SweepJob,
    add_scenario_options,
    fly_scenario,
    format_table,
    output_dir,
    run_scenario_command,
    scenario_entry,
    sweep_seeds,
    write_scenario_files,
)
from lbmpc.outputs import atomic_write
from lbmpc.quadrotor.plotting import plot_step_overshoot, plot_step_response, save_figure
from lbmpc.quadrotor.scenarios import (
    MPC_CONTROLLERS,
    ScenarioResult,
    StepScenario,
    run_step_scenario,
)

if TYPE_CHECKING:
    from lbmpc.campaign.executor import ExecutorSettings

__all__ = ["QUICK", "comparison_rows", "execute", "register", "run", "scenario_from_args",
           "seed_summary", "sweep", "write_step_outputs"]

#: Scenario fields of ``--quick`` (a shortened run for smoke tests; also ``lbmpc report
#: --quick``): two up-and-down pairs after a 2 s hover, the closer-spaced variant likewise.
QUICK: dict[str, Any] = {"repeats": 2, "settle": 2.0}


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "step",
        help="paper Fig. 1: repeated x1 steps, LBMPC against linear MPC",
        description="Hover at x1 = -1 m; command +1 m for 3.5 s, then -1 m; repeated. LBMPC "
        "(learning on from t = 0) and linear MPC fly the same plant, noise and seed. Also "
        "flies a closer-spaced variant (--close-hold). Writes trajectories (CSV), "
        "metrics (JSON) and figures to --out.",
    )
    add_scenario_options(p, out="results/step", duration=StepScenario().run_length())
    p.add_argument("--repeats", type=int, default=None, help="up-and-down pairs (default 6)")
    p.add_argument("--hold", type=float, default=None, help="time at each position [s] (3.5)")
    p.add_argument("--close-hold", type=float, default=None,
                   help="hold of the closer-spaced variant [s] (default 2.5; 0: skip it)")
    p.add_argument("--height", type=float, default=None, help="hover height [m] (1.0)")
    p.add_argument("--figure-dir", default=None,
                   help="also copy step_response.png there (e.g. docs/figures)")
    p.add_argument("--quick", action="store_true",
                   help=f"a shortened run for smoke tests: {QUICK['repeats']} up-and-down pairs "
                   f"after a {QUICK['settle']:g} s hover (and the closer-spaced variant "
                   "likewise), the schedule's length; --repeats and --duration given win; the "
                   "verdicts are not the paper's")
    p.set_defaults(func=run)


def scenario_from_args(args: argparse.Namespace, cfg: Any) -> StepScenario:
    """The scenario: defaults < TOML [scenario] < ``--quick`` (:data:`QUICK`) < flags."""
    sc: StepScenario = cfg.scenario_as(
        StepScenario, seed=getattr(args, "seed", None), duration=getattr(args, "duration", None),
        repeats=getattr(args, "repeats", None), hold=getattr(args, "hold", None),
        close_hold=getattr(args, "close_hold", None), height=getattr(args, "height", None))
    if getattr(args, "quick", False):
        quick: dict[str, Any] = {**QUICK, "duration": None}  # None: the schedule's length
        sc = replace(sc, **{k: v for k, v in quick.items() if getattr(args, k, None) is None})
    return sc


def write_step_outputs(result: ScenarioResult, out: Path, *, title: str,
                       formats: Sequence[str] = ("png",)) -> list[Path]:
    """Trajectory CSVs, the metrics JSON and the figures of a step scenario."""
    files = write_scenario_files(result, out)
    fig = plot_step_response(result.trajectories, axis=0, title=title,
                             later_from=int(result.summary.get("later_from", 3)))
    files.extend(save_figure(fig, out / "step_response.png", formats))
    if result.summary.get("per_step"):
        fig = plot_step_overshoot(result.summary, title="Overshoot per step")
        files.extend(save_figure(fig, out / "step_overshoot.png", formats))
    return files


def comparison_rows(summary: dict[str, Any]) -> list[list[object]]:
    """One row per step: overshoots, reduction, rise times."""
    nan = float("nan")
    rows: list[list[object]] = []
    for r in summary.get("per_step", []):
        red = r["overshoot_reduction_pct"]
        rows.append([r["index"] + 1, f"{r['target']:+.1f}", r["overshoot_pct_lbmpc"],
                     r["overshoot_pct_linear"], nan if red is None else red,
                     r["rise_time_lbmpc"] or nan, r["rise_time_linear"] or nan,
                     r["settling_time_lbmpc"] or nan, r["settling_time_linear"] or nan])
    return rows


COMPARISON_HEADERS = ["step", "to m", "OS LBMPC %", "OS linear %", "OS reduction %",
                      "rise LBMPC s", "rise linear s", "settle LBMPC s", "settle linear s"]


def execute(sc: StepScenario, opts: dict[str, dict[str, Any]], cfg: Any, out: Path, *,
            formats: Sequence[str] = ("png",), progress: Any = None,
            controllers: Sequence[str] = MPC_CONTROLLERS) -> tuple[dict[str, Any], list[str]]:
    """Fly the scenario (and its close variant), write everything; return summaries and text."""
    text: list[str] = []
    summaries: dict[str, Any] = {}
    variants: list[tuple[str, StepScenario, Path]] = [("step", sc, out)]
    close = sc.close_variant()
    if close is not None:
        variants.append(("step_close", close, out / "close"))
    for key, scen, where in variants:
        res = fly_scenario(run_step_scenario, scen, opts, cfg, controllers=controllers,
                           progress=progress)
        output_dir(where)
        label = "3.5 s" if key == "step" else "closer-spaced"
        write_step_outputs(res, where, formats=formats,
                           title=f"Steps on x1 every {scen.hold:g} s, nonlinear simulator")
        summaries.update(scenario_entry(key, res))
        text.append(f"{label} steps (hold {scen.hold:g} s):")
        if res.summary:
            text.append(format_table(COMPARISON_HEADERS, comparison_rows(res.summary)))
            later = res.summary["later"]
            if later:
                text.append(f"steps {res.summary['later_from'] + 1}+: mean overshoot LBMPC "
                            f"{later['overshoot_pct_lbmpc']:.2f} % vs linear MPC "
                            f"{later['overshoot_pct_linear']:.2f} %")
        text.append("")
    return summaries, text


def seed_summary(sc: StepScenario, opts: dict[str, dict[str, Any]], cfg: Any) -> dict[str, Any]:
    """Summaries (main and close variant) of the scenario's seed, nothing written."""
    entry = scenario_entry("step", fly_scenario(run_step_scenario, sc, opts, cfg))
    close = sc.close_variant()
    if close is not None:
        entry.update(scenario_entry("step_close", fly_scenario(run_step_scenario, close, opts, cfg)))
    return entry


def sweep(sc: StepScenario, seeds: Sequence[int], opts: dict[str, dict[str, Any]],
          cfg: Any, *, settings: ExecutorSettings | None = None) -> list[dict[str, Any]]:
    """:func:`seed_summary` for each seed, in order, on Dask per ``settings`` (default: here)."""
    return sweep_seeds([SweepJob("step", seed_summary, sc, opts, cfg)], seeds, settings)


def _copy_figure(args: argparse.Namespace, out: Path) -> None:
    """``--figure-dir``: copy step_response.png there."""
    if args.figure_dir:
        dest = output_dir(args.figure_dir) / "step_response.png"
        atomic_write(dest, (out / "step_response.png").read_bytes())
        print(f"copied the step figure to {dest}")


def run(args: argparse.Namespace) -> int:
    return run_scenario_command(args, scenario_from_args, execute, sweep, after=_copy_figure)

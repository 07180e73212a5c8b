"""``lbmpc hover``: RMS position error per axis over a long hover with noise."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lbmpc.cli._common import (
    SweepJob,
    add_scenario_options,
    fly_scenario,
    format_table,
    run_scenario_command,
    scenario_entry,
    scenario_summary,
    sweep_seeds,
    write_scenario_files,
)
from lbmpc.quadrotor.plotting import plot_hover, save_figure
from lbmpc.quadrotor.scenarios import HoverScenario, run_hover_scenario

if TYPE_CHECKING:
    from lbmpc.campaign.executor import ExecutorSettings


__all__ = ["execute", "register", "run", "scenario_from_args", "seed_summary", "sweep"]


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "hover",
        help="RMS position error per axis in a long hover (paper: about 2 cm)",
        description="Hover at a set point with measurement noise, LBMPC and linear MPC; "
        "reports RMS error, mean offset and standard deviation per axis after a warm-up.",
    )
    add_scenario_options(p, out="results/hover", duration=HoverScenario().duration)
    p.add_argument("--setpoint", nargs=3, type=float, default=None,
                   metavar=("X1", "X2", "X3"), help="hover set point [m] (0 0 1)")
    p.add_argument("--warmup", type=float, default=None,
                   help="seconds left out of the RMS (default 5)")
    p.set_defaults(func=run)


def scenario_from_args(args: argparse.Namespace, cfg: Any) -> HoverScenario:
    """The scenario: defaults < TOML [scenario] < flags."""
    sp = getattr(args, "setpoint", None)
    x1, x2, h = (None, None, None) if sp is None else sp
    return cfg.scenario_as(
        HoverScenario, seed=getattr(args, "seed", None),
        duration=getattr(args, "duration", None), warmup=getattr(args, "warmup", None),
        x1=x1, x2=x2, height=h)


def execute(sc: HoverScenario, opts: dict[str, dict[str, Any]], cfg: Any, out: Path, *,
            formats: Sequence[str] = ("png",), progress: Any = None
            ) -> tuple[dict[str, Any], list[str]]:
    """Fly, write trajectories, metrics and the figure; return summaries and text."""
    res = fly_scenario(run_hover_scenario, sc, opts, cfg, progress=progress)
    write_scenario_files(res, out)
    fig = plot_hover(res.trajectories, warmup=sc.warmup,
                     title=f"Hover at {sc.setpoint()} m, {sc.duration:g} s")
    save_figure(fig, out / "hover.png", formats)
    rows = []
    for label in res.trajectories:
        s = res.summary[label]
        for axis in ("x1", "x2", "x3"):
            rows.append([label, axis, 100 * s["rms_error_m"][axis], 100 * s["mean_error_m"][axis],
                         100 * s["std_m"][axis]])
    text = [format_table(["controller", "axis", "RMS cm", "mean cm", "std cm"], rows)]
    return scenario_entry("hover", res), text


def seed_summary(sc: HoverScenario, opts: dict[str, dict[str, Any]],
                 cfg: Any) -> dict[str, Any]:
    """Summaries of the scenario's seed, nothing written."""
    return scenario_summary("hover", run_hover_scenario, sc, opts, cfg)


def sweep(sc: HoverScenario, seeds: Sequence[int], opts: dict[str, dict[str, Any]],
          cfg: Any, *, settings: ExecutorSettings | None = None) -> list[dict[str, Any]]:
    """:func:`seed_summary` for each seed, in order, on Dask per ``settings`` (default: here)."""
    return sweep_seeds([SweepJob("hover", seed_summary, sc, opts, cfg)], seeds, settings)


def run(args: argparse.Namespace) -> int:
    return run_scenario_command(args, scenario_from_args, execute, sweep)

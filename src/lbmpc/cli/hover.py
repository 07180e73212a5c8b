"""``lbmpc hover``: RMS position error per axis over a long hover with noise."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path
from typing import Any

from lbmpc.cli._common import (
    add_scenario_options,
    controller_options,
    experiment_config,
    figure_formats,
    format_table,
    output_dir,
    progress_factory,
    seed_list,
    write_json,
    write_seed_sweep,
)
from lbmpc.plotting import plot_hover, save_figure
from lbmpc.scenarios import HoverScenario, run_hover_scenario

__all__ = ["execute", "register", "run", "scenario_from_args", "sweep"]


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
    res = run_hover_scenario(sc, controller_options=opts, truth=cfg.truth,
                             plant_options=cfg.plant_options, progress=progress)
    for label, traj in res.trajectories.items():
        traj.save_csv(out / f"trajectory_{label}.csv")
    write_json(out / "metrics.json", {"config": res.config, "metrics": res.metrics,
                                      "summary": res.summary})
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
    return {"hover": res.summary}, text


def sweep(sc: HoverScenario, seeds: Sequence[int], opts: dict[str, dict[str, Any]],
          cfg: Any) -> list[dict[str, Any]]:
    """Summaries for each seed, nothing written."""
    return [{"hover": run_hover_scenario(
        replace(sc, seed=seed), controller_options=opts, truth=cfg.truth,
        plant_options=cfg.plant_options).summary} for seed in seeds]


def run(args: argparse.Namespace) -> int:
    cfg = experiment_config(args)
    sc = scenario_from_args(args, cfg)
    opts = controller_options(args, cfg)
    out = output_dir(args.out)
    _, text = execute(sc, opts, cfg, out, formats=figure_formats(args),
                      progress=progress_factory(args))
    print("\n".join(text))
    if args.seeds > 1:
        seeds = seed_list(sc.seed, args.seeds)
        print(write_seed_sweep(out, seeds, sweep(sc, seeds, opts, cfg)))
    print(f"wrote results to {out}/")
    return 0

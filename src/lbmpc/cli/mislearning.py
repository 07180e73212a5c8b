"""``lbmpc mislearning``: the paper's Fig. 2, learning switched on with Υ grossly inflated."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lbmpc.cli._common import (
    SweepJob,
    add_scenario_options,
    fly_scenario,
    run_scenario_command,
    scenario_entry,
    scenario_summary,
    sweep_seeds,
    write_scenario_files,
)
from lbmpc.quadrotor.plotting import plot_mislearning, save_figure
from lbmpc.quadrotor.scenarios import MislearningScenario, run_mislearning_scenario

if TYPE_CHECKING:
    from lbmpc.campaign.executor import ExecutorSettings


__all__ = ["execute", "register", "run", "scenario_from_args", "seed_summary", "sweep"]


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "mislearning",
        help="paper Fig. 2: hover, then learning on with an inflated Upsilon",
        description="Hover at 0.85 m under linear MPC (LBMPC with learning off); at "
        "--learn-on the learning goes on with the EKF's Upsilon multiplied by "
        "--upsilon-scale. Reports the parameters at their bounds, the fall, the QP status "
        "and the final hover; plots height and thrust command as the paper's Fig. 2.",
    )
    add_scenario_options(p, out="results/mislearning", duration=MislearningScenario().duration)
    p.add_argument("--height", type=float, default=None, help="hover height [m] (0.85)")
    p.add_argument("--learn-on", type=float, default=None, help="time learning goes on [s] (5)")
    p.set_defaults(func=run)


def scenario_from_args(args: argparse.Namespace, cfg: Any) -> MislearningScenario:
    """The scenario: defaults < TOML [scenario] < flags (``--upsilon-scale`` included)."""
    return cfg.scenario_as(
        MislearningScenario, seed=getattr(args, "seed", None),
        duration=getattr(args, "duration", None), height=getattr(args, "height", None),
        learn_on=getattr(args, "learn_on", None),
        upsilon_scale=getattr(args, "upsilon_scale", None))


def execute(sc: MislearningScenario, opts: dict[str, dict[str, Any]], cfg: Any, out: Path, *,
            formats: Sequence[str] = ("png",), progress: Any = None
            ) -> tuple[dict[str, Any], list[str]]:
    """Fly, write trajectories, metrics and the figure; return summaries and text."""
    res = fly_scenario(run_mislearning_scenario, sc, opts, cfg, progress=progress)
    write_scenario_files(res, out)
    contact = res.config["truth"]["ground_contact_height"]
    fig = plot_mislearning(res.trajectories, res.summary, contact_height=contact,
                           title=f"Mis-learning: Upsilon x {sc.upsilon_scale:g}, hover at "
                           f"{sc.height:g} m")
    save_figure(fig, out / "mislearning.png", formats)
    s = res.summary
    text = [
        f"learning on at {s['learn_on_s']:.1f} s with Upsilon x {sc.upsilon_scale:g}",
        f"parameters at a bound: {s.get('n_params_at_bound')} of 12 "
        f"({', '.join(s.get('params_at_bound', []))})",
        f"hover before {s['hover_height_before_m']:.3f} m; fall {s['fall_start_s']:.2f} s -> "
        f"{s['fall_end_s']:.2f} s, minimum height {s['min_height_m']:.3f} m "
        f"(drop {s['drop_m']:.3f} m, landing-gear clearance {s['min_gear_clearance_m']:.3f} m)",
        f"QP: {s['qp_status_counts']}, fallback steps {s['qp_fallbacks']}",
        f"final hover {s['final_height_mean_m']:.3f} m, std {100 * s['final_height_std_m']:.2f} cm;"
        f" plant {s['plant_status']}",
    ]
    if "linear_final_height_mean_m" in s:
        text.append(f"linear MPC (no learning) hovers at {s['linear_final_height_mean_m']:.3f} m")
    return scenario_entry("mislearning", res), text


def seed_summary(sc: MislearningScenario, opts: dict[str, dict[str, Any]],
                 cfg: Any) -> dict[str, Any]:
    """Summaries of the scenario's seed, nothing written."""
    return scenario_summary("mislearning", run_mislearning_scenario, sc, opts, cfg,
                        with_linear=False)


def sweep(sc: MislearningScenario, seeds: Sequence[int], opts: dict[str, dict[str, Any]],
          cfg: Any, *, settings: ExecutorSettings | None = None) -> list[dict[str, Any]]:
    """:func:`seed_summary` for each seed, in order, on Dask per ``settings`` (default: here)."""
    return sweep_seeds([SweepJob("mislearning", seed_summary, sc, opts, cfg)], seeds, settings)


def run(args: argparse.Namespace) -> int:
    return run_scenario_command(args, scenario_from_args, execute, sweep)

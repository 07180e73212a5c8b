"""``lbmpc ground-effect``: companion paper Fig. 1, descend to 3 cm ground clearance and back."""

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
from lbmpc.quadrotor.plotting import plot_ground_effect, save_figure
from lbmpc.quadrotor.scenarios import B_10_3, GroundEffectScenario, run_ground_effect_scenario

if TYPE_CHECKING:
    from lbmpc.campaign.executor import ExecutorSettings


__all__ = ["execute", "register", "run", "scenario_from_args", "seed_summary", "sweep"]


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "ground-effect",
        help="companion paper Fig. 1: 3 cm ground clearance, beta7 against time",
        description="Hover out of ground effect, command 3 cm ground clearance (x3 = 0.16 m), "
        "then back. Plots beta7 / B[10,3] in percent against time and flies the same "
        "manoeuvre under linear MPC.",
    )
    add_scenario_options(p, out="results/ground-effect",
                         duration=GroundEffectScenario().run_length())
    p.add_argument("--high", type=float, default=None, help="height out of ground effect [m]")
    p.add_argument("--low", type=float, default=None, help="low set point [m] (0.16)")
    p.add_argument("--hold", type=float, default=None, help="time at the low set point [s]")
    p.set_defaults(func=run)


def scenario_from_args(args: argparse.Namespace, cfg: Any) -> GroundEffectScenario:
    """The scenario: defaults < TOML [scenario] < flags."""
    return cfg.scenario_as(
        GroundEffectScenario, seed=getattr(args, "seed", None),
        duration=getattr(args, "duration", None),
        high=getattr(args, "high", None), low=getattr(args, "low", None),
        hold=getattr(args, "hold", None))


def execute(sc: GroundEffectScenario, opts: dict[str, dict[str, Any]], cfg: Any, out: Path, *,
            formats: Sequence[str] = ("png",), progress: Any = None
            ) -> tuple[dict[str, Any], list[str]]:
    """Fly, write trajectories, metrics and the figure; return summaries and text."""
    res = fly_scenario(run_ground_effect_scenario, sc, opts, cfg, progress=progress)
    write_scenario_files(res, out)
    fig = plot_ground_effect(res.trajectories, res.summary, b_10_3=B_10_3,
                             contact_height=res.config["truth"]["ground_contact_height"],
                             title=f"Ground effect: {sc.high:g} m -> {sc.low:g} m -> {sc.high:g} m")
    save_figure(fig, out / "ground_effect.png", formats)
    s = res.summary

    def f(v: Any, fmt: str = ".2f") -> str:
        return "—" if v is None else format(v, fmt)

    text = [
        f"beta7/B[10,3]: {f(s.get('beta7_baseline_pct'))} % out of ground effect -> "
        f"{f(s.get('beta7_plateau_pct'))} % at the low set point (rise "
        f"{f(s.get('beta7_rise_pct'))} points; true thrust excess there "
        f"{f(s.get('true_thrust_excess_at_low_pct'))} %)",
        f"90 % of the rise {f(s.get('t_rise_90_s'))} s after entering ground effect "
        f"(t = {f(s.get('t_enter_s'))} s); 90 % of the fall {f(s.get('t_fall_90_s'))} s after "
        f"leaving (t = {f(s.get('t_leave_s'))} s)",
    ]
    for label in res.trajectories:
        text.append(f"{label}: mean height at the low set point "
                    f"{f(s.get(f'{label}_low_height_mean_m'), '.3f')} m (error "
                    f"{f(100 * (s.get(f'{label}_low_height_error_m') or 0), '+.1f')} cm), "
                    f"min {f(s.get(f'{label}_min_height_m'), '.3f')} m, plant "
                    f"{s.get(f'{label}_plant_status')}")
    return scenario_entry("ground_effect", res), text


def seed_summary(sc: GroundEffectScenario, opts: dict[str, dict[str, Any]],
                 cfg: Any) -> dict[str, Any]:
    """Summaries of the scenario's seed, nothing written."""
    return scenario_summary("ground_effect", run_ground_effect_scenario, sc, opts, cfg)


def sweep(sc: GroundEffectScenario, seeds: Sequence[int], opts: dict[str, dict[str, Any]],
          cfg: Any, *, settings: ExecutorSettings | None = None) -> list[dict[str, Any]]:
    """:func:`seed_summary` for each seed, in order, on Dask per ``settings`` (default: here)."""
    return sweep_seeds([SweepJob("ground_effect", seed_summary, sc, opts, cfg)], seeds, settings)


def run(args: argparse.Namespace) -> int:
    return run_scenario_command(args, scenario_from_args, execute, sweep)

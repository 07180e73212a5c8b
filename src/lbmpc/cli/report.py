"""``lbmpc report``: run every scenario (or read saved results) and write report.md / .html."""

from __future__ import annotations

import argparse
import json
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lbmpc.cli import ground_effect as ge_cli
from lbmpc.cli import hover as hover_cli
from lbmpc.cli import mislearning as mis_cli
from lbmpc.cli import step as step_cli
from lbmpc.cli._common import (
    SeedSweepError,
    SweepJob,
    add_sweep_options,
    controller_options,
    figure_formats,
    interrupted,
    output_dir,
    positive_int,
    progress_factory,
    seed_list,
    sweep_failed,
    sweep_seeds,
    sweep_settings,
    write_json,
)
from lbmpc.config import ExperimentConfig, load_experiment_config
from lbmpc.report import (
    Claim,
    ReportBlock,
    claims_across_seeds,
    claims_table_markdown,
    evaluate_claims,
    render_html,
    render_markdown,
)

if TYPE_CHECKING:
    from lbmpc.campaign.executor import ExecutorSettings

__all__ = ["SCENARIO_DIRS", "build_blocks", "register", "run", "scenario_jobs"]

#: Scenario key -> (CLI module, folder under --out, summary keys it produces).
SCENARIO_DIRS: dict[str, tuple[Any, str, tuple[str, ...]]] = {
    "step": (step_cli, "step", ("step", "step_close")),
    "mislearning": (mis_cli, "mislearning", ("mislearning",)),
    "ground-effect": (ge_cli, "ground-effect", ("ground_effect",)),
    "hover": (hover_cli, "hover", ("hover",)),
}

#: Scenario options of ``--quick`` (shortened runs for a smoke test of the report).
_QUICK: dict[str, dict[str, Any]] = {
    "step": {"repeats": 2, "settle": 2.0},
    "mislearning": {"duration": 14.0, "learn_on": 3.0, "final_window": 3.0},
    "ground-effect": {"t_down": 3.0, "hold": 5.0, "after": 4.0},
    "hover": {"duration": 10.0, "warmup": 3.0},
}

_FIGURES: dict[str, tuple[tuple[str, str], ...]] = {
    "step": (("step_response.png", "Fig. 1 reproduction: x1 steps every 3.5 s; reference "
              "dotted, LBMPC dashed, linear MPC solid (lower panel: height)."),
             ("step_overshoot.png", "Overshoot per step index and LBMPC's reduction "
              "against linear MPC."),
             ("close/step_response.png", "Closer-spaced variant of the step manoeuvre.")),
    "mislearning": (("mislearning.png", "Fig. 2 reproduction: height (top) and thrust "
                     "command (bottom); dashed lines: start and end of the fall."),),
    "ground-effect": (("ground_effect.png", "Companion-paper Fig. 1 reproduction: height "
                       "of both controllers and LBMPC's β7 / B[10,3] in percent."),),
    "hover": (("hover.png", "Hover: position error per axis."),),
}


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "report",
        help="run every scenario and write report.md / report.html with the claims table",
        description="Runs step, mislearning, ground-effect and hover (or, with "
        "--from-results, reads what they saved under --out) and writes a self-contained "
        "report: each claim of the paper, its reported value, ours, and whether it is "
        "reproduced.",
    )
    p.add_argument("--out", default="results", help="results folder (default results)")
    p.add_argument("--from-results", action="store_true",
                   help="do not run: read the scenarios' metrics.json (and seeds) under --out")
    p.add_argument("--seeds", type=positive_int, default=1, metavar="N",
                   help="also check the claims on N consecutive seeds (default 1)")
    add_sweep_options(p)
    p.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--config-dir", default=None,
                   help="folder with <scenario>.toml files (step.toml, mislearning.toml, "
                   "ground-effect.toml, hover.toml) to use instead of the defaults")
    p.add_argument("--quick", action="store_true",
                   help="shortened scenarios (a smoke test; the verdicts are not the paper's)")
    p.add_argument("--pdf", action="store_true", help="write the figures as PDF too")
    p.add_argument("--no-progress", action="store_true", help="do not draw progress bars")
    p.set_defaults(func=run)


def _config_for(args: argparse.Namespace, name: str) -> ExperimentConfig:
    if args.config_dir is None:
        return ExperimentConfig()
    path = Path(args.config_dir) / f"{name}.toml"
    return load_experiment_config(path) if path.is_file() else ExperimentConfig()


def _scenario(args: argparse.Namespace, name: str, cfg: ExperimentConfig) -> Any:
    module = SCENARIO_DIRS[name][0]
    ns = argparse.Namespace(seed=args.seed)
    sc = module.scenario_from_args(ns, cfg)
    if args.quick:
        sc = replace(sc, **_QUICK[name])
    return sc


def scenario_jobs(args: argparse.Namespace) -> list[SweepJob]:
    """Each scenario of the report (``args``: ``seed``, ``quick``, ``config_dir``) with its
    options and config, in :data:`SCENARIO_DIRS` order; what ``--seeds N`` sweeps."""
    jobs = []
    for name, (module, _folder, _keys) in SCENARIO_DIRS.items():
        cfg = _config_for(args, name)
        sc = _scenario(args, name, cfg)
        opts = controller_options(argparse.Namespace(), cfg)
        jobs.append(SweepJob(name, module.seed_summary, sc, opts, cfg))
    return jobs


def _load_saved(out: Path) -> tuple[dict[str, Any], list[dict[str, Any]] | None]:
    summaries: dict[str, Any] = {}
    for _name, (_m, folder, keys) in SCENARIO_DIRS.items():
        for key, sub in zip(keys, ("", "close"), strict=False):
            f = out / folder / sub / "metrics.json"
            if f.is_file():
                summaries[key] = json.loads(f.read_text()).get("summary", {})
    seeds_file = out / "report_seeds.json"
    per_seed = json.loads(seeds_file.read_text())["summaries"] if seeds_file.is_file() else None
    return summaries, per_seed


def build_blocks(out: Path, claims: list[Claim], summaries: dict[str, Any],
                 per_seed: list[dict[str, Any]] | None, *, quick: bool = False,
                 configs: dict[str, str] | None = None) -> list[ReportBlock]:
    """The report's content (shared by the Markdown and the HTML rendering)."""
    n_ok = sum(c.reproduced is True for c in claims)
    n_no = sum(c.reproduced is False for c in claims)
    blocks = [
        ReportBlock("h1", "LBMPC on a quadrotor: reproduction of the paper's experiments"),
        ReportBlock("p", "Aswani, Bouffard, Tomlin, *Extensions of learning-based model "
                    "predictive control for real-time application to a quadrotor helicopter*, "
                    "section VII, and the companion ICRA 2012 paper, flown on this project's "
                    "nonlinear quadrotor simulator (`lbmpc.simulator`, default truth: thrust "
                    "ratio and attitude loop +3 % against the nominal model, linear and "
                    "quadratic drag, ground effect +6 % at 3 cm clearance, 2 mm / 3 mrad "
                    "motion-capture noise). The truth parameters are physics, never tuned "
                    "toward a claim; where a claim does not come out, the table says so and "
                    "why."),
    ]
    if quick:
        blocks.append(ReportBlock("p", "**Shortened runs (`--quick`): a smoke test only; "
                                  "these verdicts are not the reproduction.**"))
    if configs:
        blocks.append(ReportBlock("p", "Configurations: " + ", ".join(
            f"{k}: `{v}`" for k, v in configs.items())))
    blocks += [
        ReportBlock("h2", "Claims"),
        ReportBlock("p", f"{n_ok} reproduced, {n_no} not reproduced, "
                    f"{len(claims) - n_ok - n_no} not evaluated (default seed)."),
        ReportBlock("table", headers=("claim", "paper", "ours", "verdict", "how judged / why"),
                    rows=tuple((c.claim, c.paper, c.ours, f"**{c.verdict}**", c.why)
                               for c in claims)),
    ]
    if per_seed:
        counts = claims_across_seeds(per_seed)
        blocks += [
            ReportBlock("h2", f"Across {len(per_seed)} seeds"),
            ReportBlock("p", "The same claims judged on each noise seed (consecutive seeds "
                        "from the default): on how many they hold."),
            ReportBlock("table", headers=("claim", "reproduced on"),
                        rows=tuple((c["claim"], f"{c['reproduced']} of {c['evaluated']}")
                                   for c in counts)),
        ]
    for name, (_m, folder, _keys) in SCENARIO_DIRS.items():
        figs = [(out / folder / f, cap) for f, cap in _FIGURES[name] if (out / folder / f).is_file()]
        if not figs:
            continue
        blocks.append(ReportBlock("h2", f"Scenario `{name}`"))
        for path, cap in figs:
            blocks.append(ReportBlock("img", cap, path=str(path)))
        keys = SCENARIO_DIRS[name][2]
        data = {k: summaries[k] for k in keys if k in summaries}
        text = json.dumps(_short(data), indent=1, default=str)
        blocks.append(ReportBlock("p", f"Numbers (`{folder}/metrics.json` has them all):"))
        blocks.append(ReportBlock("pre", text))
    return blocks


def _short(data: Any) -> Any:
    """Summaries without the per-step rows (those are in the figures and metrics.json)."""
    if isinstance(data, dict):
        return {k: _short(v) for k, v in data.items() if k != "per_step"}
    if isinstance(data, float):
        return round(data, 4)
    if isinstance(data, list):
        return [_short(v) for v in data]
    return data


def run(args: argparse.Namespace) -> int:
    """Exit code 0; 1 if a seed of ``--seeds N`` failed (nothing more is then written);
    130 on Ctrl-C."""
    settings = sweep_settings(args)
    try:
        return _run(args, settings)
    except SeedSweepError as exc:
        return sweep_failed(args, exc, "report_seeds.json, claims.json and the report")
    except KeyboardInterrupt:
        return interrupted(args)


def _run(args: argparse.Namespace, settings: ExecutorSettings) -> int:
    out = output_dir(args.out)
    configs: dict[str, str] = {}
    if args.from_results:
        summaries, per_seed = _load_saved(out)
        if not summaries:
            raise FileNotFoundError(f"no scenario results under {out}/ (run without "
                                    "--from-results first)")
    else:
        summaries = {}
        jobs = scenario_jobs(args)
        for job in jobs:
            module, folder, _keys = SCENARIO_DIRS[job.name]
            if job.cfg.source:
                configs[job.name] = job.cfg.source
            where = output_dir(out / folder)
            s, text = module.execute(job.scenario, job.opts, job.cfg, where,
                                     formats=figure_formats(args), progress=progress_factory(args))
            summaries.update(s)
            print(f"== {job.name}\n" + "\n".join(text))
        per_seed = None
        if args.seeds > 1:
            # Every scenario on every seed, one task each, in parallel (--workers, --scheduler).
            seeds = seed_list(args.seed, args.seeds)
            per_seed = sweep_seeds(jobs, seeds, settings)
            write_json(out / "report_seeds.json",
                       {"seeds": seeds, "summaries": per_seed,
                        "claims": claims_across_seeds(per_seed)})
    claims = evaluate_claims(summaries)
    write_json(out / "claims.json", [c.to_dict() for c in claims])
    blocks = build_blocks(out, claims, summaries, per_seed, quick=args.quick, configs=configs)
    md = out / "report.md"
    md.write_text(render_markdown(blocks, relative_to=out))
    page = out / "report.html"
    page.write_text(render_html(blocks, title="LBMPC reproduction report"))
    print()
    print(claims_table_markdown(claims, with_why=False))
    print(f"\nwrote {md} and {page}")
    return 0

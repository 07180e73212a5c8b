"""``lbmpc report``: run every scenario (or read saved results) and write report.md / .html."""

from __future__ import annotations

import argparse
import json
from collections.abc import Mapping
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from lbmpc import outputs
from lbmpc.cli import ground_effect as ge_cli
from lbmpc.cli import hover as hover_cli
from lbmpc.cli import mislearning as mis_cli
from lbmpc.cli import step as step_cli
from lbmpc.cli._common import (
    HEALTH_PREFIX,
    SeedSweepError,
    SweepJob,
    add_health_options,
    add_output_options,
    add_progress_option,
    add_sweep_options,
    command_options,
    controller_options,
    figure_formats,
    flight_healths,
    health_limits,
    health_report,
    open_output,
    output_dir,
    positive_int,
    progress_factory,
    scenario_builds,
    scenario_used,
    seed_list,
    sweep_failed,
    sweep_seeds,
    sweep_settings,
    write_json,
)
from lbmpc.outputs import OutputFolder, atomic_write, check_file
from lbmpc.quadrotor.config import ExperimentConfig, load_experiment_config
from lbmpc.quadrotor.report import (
    Claim,
    ReportBlock,
    claims_across_seeds,
    claims_block,
    claims_table_markdown,
    evaluate_claims,
    provenance_block,
    render_html,
    render_markdown,
    seeds_block,
    summary_blocks,
)

if TYPE_CHECKING:
    from lbmpc.campaign.executor import ExecutorSettings
    from lbmpc.simulation.health import HealthLimits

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
    "step": dict(step_cli.QUICK),
    "mislearning": {"duration": 14.0, "learn_on": 3.0, "final_window": 3.0},
    "ground-effect": {"t_down": 3.0, "hold": 5.0, "after": 4.0},
    "hover": {"duration": 10.0, "warmup": 3.0},
}

_FIGURES: dict[str, tuple[tuple[str, str], ...]] = {
    "step": (("step_response.png", "Fig. 1 reproduction: x1 steps; reference dotted, LBMPC "
              "dashed, linear MPC solid. Middle panel: zoom on the overshoot of the later "
              "steps, each step's excursion past its target against the time since the step "
              "(thin: each step, thick: their mean). Lower panel: the height."),
             ("step_overshoot.png", "Overshoot per step (step 1: the first set-point change; "
              "LBMPC learns from t = 0) of LBMPC and linear MPC, and LBMPC's reduction "
              "against linear MPC; shaded: the later steps the claim is about."),
             ("close/step_response.png", "Closer-spaced variant of the step manoeuvre "
              "(panels as above).")),
    "mislearning": (("mislearning.png", "Fig. 2 reproduction: height (top) and thrust "
                     "command (bottom: thin translucent lines each step's command, dark red "
                     "LBMPC's 1 s mean); dashed lines: start and end of the fall, dash-dot: "
                     "learning on."),),
    "ground-effect": (("ground_effect.png", "Companion-paper Fig. 1 reproduction: height "
                       "of both controllers and LBMPC's β7 / B[10,3] in percent; dashed: "
                       "entering and leaving ground effect."),),
    "hover": (("hover.png", "Hover: position error per axis of LBMPC (dashed, on top) and "
               "linear MPC (wide, translucent), RMS after the warm-up in the legend."),),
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
    p.add_argument("--out", default="results/report",
                   help="results folder (default results/report); with --from-results, the "
                   "folder read (e.g. results, holding step/, mislearning/, ... of the "
                   "scenario commands) and written to")
    add_output_options(p)
    add_health_options(p)
    p.add_argument("--from-results", action="store_true",
                   help="do not run: read the scenarios' metrics.json (and seeds) under --out")
    p.add_argument("--seeds", type=positive_int, default=1, metavar="N",
                   help="also check the claims on N consecutive seeds (default 1)")
    add_sweep_options(p)
    p.add_argument("--seed", type=int, default=0, help="first seed (default 0)")
    p.add_argument("--config-dir", default=None,
                   help="folder with <scenario>.toml files (step.toml, mislearning.toml, "
                   "ground-effect.toml, hover.toml) to use instead of the defaults")
    p.add_argument("--study", default=None, metavar="DIR",
                   help="add the map of `lbmpc study learning` in DIR: its conclusion, heatmaps, "
                   "and for each step claim not reproduced the cells where it does (or why none)")
    p.add_argument("--quick", action="store_true",
                   help="shortened scenarios (a smoke test; the verdicts are not the paper's)")
    p.add_argument("--pdf", action="store_true", help="write the figures as PDF too")
    add_progress_option(p)
    p.set_defaults(func=run)


def _config_for(args: argparse.Namespace, name: str) -> ExperimentConfig:
    """``<config-dir>/<name>.toml`` if there is one, else the defaults."""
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


def _read_checked(path: Path) -> Any:
    """A JSON file of a run, refused (IncompleteOutputError) unless its manifest vouches for it."""
    check_file(path)
    return json.loads(path.read_text())


def _load_saved(out: Path) -> tuple[dict[str, Any], list[dict[str, Any]] | None]:
    """The summaries (and flight health) saved under ``out`` by the scenario commands or an
    earlier report, each file checked against its run's manifest."""
    summaries: dict[str, Any] = {}
    for _name, (_m, folder, keys) in SCENARIO_DIRS.items():
        for key, sub in zip(keys, ("", "close"), strict=False):
            f = out / folder / sub / "metrics.json"
            if f.is_file():
                data = _read_checked(f)
                summaries[key] = data.get("summary", {})
                if data.get("health"):
                    summaries[HEALTH_PREFIX + key] = data["health"]
    seeds_file = out / "report_seeds.json"
    per_seed = _read_checked(seeds_file)["summaries"] if seeds_file.is_file() else None
    return summaries, per_seed


def build_blocks(out: Path, claims: list[Claim], summaries: dict[str, Any],
                 per_seed: list[dict[str, Any]] | None, *, quick: bool = False,
                 configs: dict[str, str] | None = None,
                 provenance: Mapping[str, Any] | None = None,
                 study: Mapping[str, Any] | None = None,
                 study_dir: Path | None = None) -> list[ReportBlock]:
    """The report's content (shared by the Markdown and the HTML rendering).

    Parameters
    ----------
    out : Path
        The results folder (figures are looked up under it).
    claims : list of Claim
        :func:`lbmpc.quadrotor.report.evaluate_claims` of the default seed.
    summaries : dict
        The scenario summaries (tables of each scenario's numbers).
    per_seed : list of dict, optional
        Summaries of every seed of ``--seeds N``.
    quick : bool
        Flag the report as a smoke test.
    configs : dict, optional
        Scenario -> configuration file used.
    provenance : mapping, optional
        :func:`lbmpc.outputs.provenance` of the command (computed here by default); the
        footer of the report.
    study, study_dir : mapping and Path, optional
        ``study.json`` of ``lbmpc study learning`` and its folder: the mismatch map's
        section, and the claims not reproduced set against it.
    """
    n_ok = sum(c.reproduced is True for c in claims)
    n_no = sum(c.reproduced is False for c in claims)
    blocks = [
        ReportBlock("h1", "LBMPC on a quadrotor: reproduction of the paper's experiments"),
        ReportBlock("p", "Aswani, Bouffard, Tomlin, *Extensions of learning-based model "
                    "predictive control for real-time application to a quadrotor helicopter*, "
                    "section VII, and the companion ICRA 2012 paper, flown on this project's "
                    "nonlinear quadrotor simulator (`lbmpc.quadrotor.simulator`, default truth: thrust "
                    "ratio and attitude loop +3 % against the nominal model, linear and "
                    "quadratic drag, ground effect +6 % at 3 cm clearance, 2 mm / 3 mrad "
                    "motion-capture noise). The truth parameters are physics, never tuned "
                    "toward a claim; where a claim does not come out, the table says so and "
                    "why. Every comparison names who is compared: *LBMPC vs linear MPC* is "
                    "the same controller with learning on and off, on the same plant, noise "
                    "and seed. Steps are numbered from 1 (the first set-point change)."),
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
        claims_block(claims),
    ]
    if per_seed:
        counts = claims_across_seeds(per_seed)
        blocks += [
            ReportBlock("h2", f"Across {len(per_seed)} seeds"),
            ReportBlock("p", "The same claims judged on each noise seed (consecutive seeds "
                        "from the default): on how many they hold, of the seeds where the "
                        "run had what the claim needs (*evaluated*)."),
            seeds_block(counts),
        ]
    for name, (_m, folder, keys) in SCENARIO_DIRS.items():
        figs = [(out / folder / f, cap) for f, cap in _FIGURES[name] if (out / folder / f).is_file()]
        tables = [(k, summary_blocks(k, summaries[k])) for k in keys if summaries.get(k)]
        if not figs and not tables:
            continue
        blocks.append(ReportBlock("h2", f"Scenario `{name}`"))
        for path, cap in figs:
            blocks.append(ReportBlock("img", cap, path=str(path)))
        if tables:
            blocks.append(ReportBlock("h3", "Numbers"))
            blocks.append(ReportBlock("p", f"`{folder}/metrics.json` has them all, with the "
                                      "configuration and each run's metrics."))
        for _key, tbl in tables:
            blocks += tbl
    if study is not None:
        blocks += _study_blocks(claims, study, study_dir)
    blocks.append(provenance_block(provenance if provenance is not None
                                   else outputs.provenance()))
    return blocks


def _map_note(note: str, claim: Claim) -> str:
    """The map's note; for a claim outside the map, with the measured reason of its own."""
    return f"{note}; why it is not reproduced: {claim.why}" if note.startswith("outside") else note


def _study_blocks(claims: list[Claim], study: Mapping[str, Any],
                  study_dir: Path | None) -> list[ReportBlock]:
    """The map of ``lbmpc study learning``: conclusion, heatmaps, claims against it."""
    from lbmpc.campaign.study import CellSummary, claims_against_map

    summaries = [CellSummary.from_dict(d) for d in study.get("summaries", [])]
    blocks = [ReportBlock("h2", "When does the learning help? (the mismatch map)"),
              ReportBlock("p", f"From `lbmpc study learning` ({study_dir}): the step manoeuvre "
                          "over a grid of model mismatch, several seeds per cell, LBMPC against "
                          "its baselines on the same truth, noise and set points.")]
    blocks += [ReportBlock("p", para) for para in study.get("conclusions", [])]
    if study_dir is not None:
        for fig in sorted(study_dir.glob("heatmap_*.png")) + sorted(study_dir.glob("beta.png")):
            blocks.append(ReportBlock("img", fig.stem.replace("_", " "), path=str(fig)))
    not_reproduced = [c for c in claims if c.reproduced is False]
    notes = claims_against_map([c.key for c in not_reproduced], summaries)
    if not_reproduced:
        blocks.append(ReportBlock("h3", "The claims not reproduced, against the map"))
        blocks.append(ReportBlock("table", headers=("claim", "in the mismatch map"),
                                  rows=tuple((c.claim, _map_note(notes[c.key], c))
                                             for c in not_reproduced)))
    return blocks


def run(args: argparse.Namespace) -> int:
    """Exit code 0; 1 if a flight failed its checks (ground contact, outside X, more than
    ``--max-fallback-share`` in fallback) or a seed of ``--seeds N`` failed (nothing more
    is then written); Ctrl-C propagates (folder marked interrupted, exit 130)."""
    settings = sweep_settings(args)
    limits = health_limits(args)
    if args.config_dir is not None and not Path(args.config_dir).is_dir():
        raise FileNotFoundError(f"--config-dir {args.config_dir} is not a folder")
    if args.study is not None and not (Path(args.study) / "study.json").is_file():
        raise FileNotFoundError(f"--study {args.study}: no study.json there (run `lbmpc study "
                                "learning --out DIR` first)")
    from lbmpc.quadrotor.scenarios import built_ahead

    if args.from_results:
        # The manifest is left as it is until the new report is written: the earlier
        # results stay loadable while they are read, and if this run fails.
        folder = OutputFolder.reopen(args.out, options=command_options(args))
        return _finish_run(args, settings, limits, folder, None)
    jobs = scenario_jobs(args)  # a bad <scenario>.toml is an error before --out is touched
    seeds = seed_list(args.seed, args.seeds) if args.seeds > 1 else None
    used = {"seed": args.seed, "seeds": seeds, "quick": args.quick,
            "scenarios": {job.name: scenario_used(job.scenario, job.opts, job.cfg)
                          for job in jobs}}
    # Every scenario's controllers are built before --out is touched (the flights take
    # them): a set-up error in the last scenario does not come after the first's results.
    with built_ahead(b for job in jobs for b in scenario_builds(job.scenario, job.opts)):
        return _finish_run(args, settings, limits, open_output(args, used=used), jobs)


def _finish_run(args: argparse.Namespace, settings: ExecutorSettings, limits: HealthLimits,
                folder: OutputFolder, jobs: list[SweepJob] | None) -> int:
    """:func:`_run` in ``folder`` (its manifest finished as the run ends)."""
    with folder:
        try:
            return _run(args, settings, limits, folder, jobs)
        except SeedSweepError as exc:
            folder.finish("incomplete", "seed runs failed; the report was not written")
            return sweep_failed(args, exc, "report_seeds.json, claims.json and the report")


def _run(args: argparse.Namespace, settings: ExecutorSettings, limits: HealthLimits,
         folder: OutputFolder, jobs: list[SweepJob] | None) -> int:
    out = folder.path
    configs: dict[str, str] = {}
    if jobs is None:
        summaries, per_seed = _load_saved(out)
        if not summaries:
            raise FileNotFoundError(f"no scenario results under {out}/ (run without "
                                    "--from-results first)")
    else:
        summaries = {}
        for job in jobs:
            module, sub, _keys = SCENARIO_DIRS[job.name]
            if job.cfg.source:
                configs[job.name] = job.cfg.source
            where = output_dir(out / sub)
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
    print()
    healths = flight_healths(summaries)
    code = health_report(args, healths, limits, out=folder)
    study, study_dir = None, None
    if args.study is not None:
        study_dir = Path(args.study)
        study = _read_checked(study_dir / "study.json")
    claims = evaluate_claims(summaries)
    blocks = build_blocks(out, claims, summaries, per_seed, quick=args.quick, configs=configs,
                          study=study, study_dir=study_dir)
    # Rendered before anything is written: a report that cannot be made leaves the
    # earlier claims.json, report.md and report.html as they were.
    md_text = render_markdown(blocks, relative_to=out)
    html_text = render_html(blocks, title="LBMPC reproduction report")
    write_json(out / "claims.json", [c.to_dict() for c in claims])
    md = atomic_write(out / "report.md", md_text)
    page = atomic_write(out / "report.html", html_text)
    print()
    print(claims_table_markdown(claims, with_why=False))
    print(f"\nwrote {md} and {page}")
    return code

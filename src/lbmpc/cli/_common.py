"""Helpers shared by the subcommands: options, progress bar, tables, output folders,
seed sweeps (``--seeds N``) on the campaign executor."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

if TYPE_CHECKING:
    from lbmpc.campaign.executor import ExecutorSettings
    from lbmpc.config import ExperimentConfig
    from lbmpc.scenarios import ScenarioResult

__all__ = [
    "ProgressBar",
    "SeedFn",
    "SeedSweepError",
    "SweepJob",
    "add_run_options",
    "add_scenario_options",
    "add_sweep_options",
    "command_name",
    "controller_options",
    "experiment_config",
    "figure_formats",
    "fly_scenario",
    "fly_seeds",
    "format_table",
    "interrupted",
    "output_dir",
    "progress_factory",
    "run_scenario_command",
    "scenario_summary",
    "seed_list",
    "sweep_failed",
    "sweep_seeds",
    "sweep_settings",
    "write_json",
    "write_scenario_files",
    "write_seed_sweep",
]


def add_run_options(
    parser: argparse.ArgumentParser, *, duration: float | None, out: str, seed: int = 0
) -> None:
    """``--seed``, ``--duration`` (if the scenario has one), ``--out``, ``--no-progress``."""
    parser.add_argument("--seed", type=int, default=seed, help=f"noise seed (default {seed})")
    if duration is not None:
        parser.add_argument(
            "--duration", type=float, default=None,
            help=f"length of the run in seconds (default {duration:g})",
        )
    parser.add_argument("--out", default=out, help=f"output folder (default {out})")
    parser.add_argument("--no-progress", action="store_true", help="do not draw a progress bar")


def output_dir(path: str | Path) -> Path:
    """Create (if needed) and return the output folder."""
    p = Path(path)
    p.mkdir(parents=True, exist_ok=True)
    return p


def write_json(path: Path, data: Any) -> Path:
    """Write ``data`` as indented JSON; NaN is written as null."""

    def clean(v: Any) -> Any:
        if isinstance(v, float) and v != v:
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [clean(x) for x in v]
        return v

    path.write_text(json.dumps(clean(data), indent=2, default=str) + "\n")
    return path


def format_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A plain-text table with right-aligned numbers."""

    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return "—" if v != v else f"{v:.3f}"
        return str(v)

    cells = [[fmt(v) for v in row] for row in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h)
              for i, h in enumerate(headers)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(headers, widths, strict=True)),
             "  ".join("-" * w for w in widths)]
    for r in cells:
        lines.append("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)))
    return "\n".join(lines)


class ProgressBar:
    """A one-line progress bar on stderr, redrawn at most ten times a second."""

    def __init__(self, label: str, *, enabled: bool = True, stream: TextIO | None = None) -> None:
        self.label = label
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self._last = 0.0
        self._t0 = time.perf_counter()

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if done < total and now - self._last < 0.1:
            return
        self._last = now
        frac = done / max(total, 1)
        bar = "#" * int(30 * frac)
        self.stream.write(
            f"\r{self.label:<14} [{bar:<30}] {100 * frac:5.1f}%  {now - self._t0:5.1f}s"
        )
        if done >= total:
            self.stream.write("\n")
        self.stream.flush()

    def close(self) -> None:
        """End the line if the run stopped early."""
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()


# ----------------------------------------------------------------------------- scenarios

#: Controller options of the controller issue, as CLI flags: (flag, option, type, choices, help).
_CONTROLLER_FLAGS: tuple[tuple[str, str, Any, tuple[str, ...] | None, str], ...] = (
    ("--horizon", "horizon", int, None, "MPC horizon N (default 15)"),
    ("--solver", "solver", str, None, "QP solver backend (default daqp)"),
    ("--terminal-set", "terminal_set", str, ("omega", "Omega"),
     "terminal set: the outer approximation omega (default) or the exact Omega"),
    ("--tightening", "tightening", str, ("first_step", "tube"), "constraint tightening"),
    ("--qp-form", "qp_form", str, ("qp", "lsq"), "QP (29) or least-squares (27) form"),
    ("--target", "target", str, ("learned", "paper", "nominal"), "steady-state target"),
    ("--theta-weight", "theta_weight", float, None, "weight of the theta regulariser"),
    ("--disturbance-scale", "disturbance_scale", float, None, "multiplier of the box D"),
    ("--preset", "preset", str, ("safe", "paper"),
     "safety features all on (safe) or off (paper); the paper's experiments default to "
     "paper, every other command to safe"),
)
#: The safety options of make_quadrotor_controller (on/off flags; None: the preset's).
_SAFETY_FLAGS: tuple[tuple[str, str, str], ...] = (
    ("--robust-estimator", "robust_estimator",
     "screen the measurements (per-channel gate, stale and implausible values)"),
    ("--offset-free", "offset_free", "estimate a thrust disturbance (offset-free height)"),
    ("--recovery", "recovery", "recovery QP when the QP is infeasible"),
    ("--tilt-limit", "tilt_limit", "limit the tilt when the thrust margin is short"),
    ("--braking-limits", "braking_limits",
     "the safe X and U, speed caps and stopping limits at the end of every plan"),
)
#: Options that only LBMPC takes (linear MPC is LBMPC with learning off).
_LBMPC_ONLY_FLAGS: tuple[tuple[str, str, Any, tuple[str, ...] | None, str], ...] = (
    ("--upsilon-scale", "upsilon_scale", float, None, "multiplier of the EKF's Upsilon"),
)


def add_scenario_options(parser: argparse.ArgumentParser, *, out: str,
                         duration: float | None) -> None:
    """Options every scenario subcommand takes.

    ``--seed``, ``--duration``, ``--seeds`` (with ``--workers`` and ``--scheduler``),
    ``--config``, ``--out``, ``--pdf``, ``--no-progress`` and the controller options.
    Defaults are None so that a value from the TOML file is only overridden by a flag
    that was actually given.
    """
    parser.add_argument("--config", metavar="TOML", default=None,
                        help="read scenario, controller, plant and [truth] options from a "
                        "TOML file (flags override it)")
    parser.add_argument("--seed", type=int, default=None, help="noise seed (default 0)")
    if duration is not None:
        parser.add_argument("--duration", type=float, default=None,
                            help=f"length of the run in seconds (default {duration:g})")
    parser.add_argument("--seeds", type=positive_int, default=1, metavar="N",
                        help="also run N consecutive seeds from --seed and count, claim by "
                        "claim, on how many the paper's claims hold (default 1)")
    add_sweep_options(parser)
    parser.add_argument("--out", default=out, help=f"output folder (default {out})")
    parser.add_argument("--pdf", action="store_true", help="write the figures as PDF too")
    parser.add_argument("--no-progress", action="store_true", help="do not draw a progress bar")
    group = parser.add_argument_group("controller options (both MPCs unless noted)")
    for flag, _name, typ, choices, help_ in _CONTROLLER_FLAGS + _LBMPC_ONLY_FLAGS:
        group.add_argument(flag, type=typ, choices=choices, default=None, help=help_)
    for flag, _name, help_ in _SAFETY_FLAGS:
        group.add_argument(flag, action=argparse.BooleanOptionalAction, default=None,
                           help=f"{help_} (default: as --preset)")


def experiment_config(args: argparse.Namespace) -> ExperimentConfig:
    """The checked TOML configuration named by ``--config`` (empty without one)."""
    from lbmpc.config import load_experiment_config

    path = getattr(args, "config", None)
    if path is not None and not Path(path).is_file():
        raise FileNotFoundError(f"config file {path} not found")
    return load_experiment_config(path)


def controller_options(args: argparse.Namespace, cfg: ExperimentConfig,
                       kinds: Sequence[str] = ("lbmpc", "linear")) -> dict[str, dict[str, Any]]:
    """Options per controller kind: the config's, overridden by the flags given."""
    common = {name: getattr(args, name, None) for _f, name, *_ in _CONTROLLER_FLAGS}
    common.update({name: getattr(args, name, None) for _f, name, _h in _SAFETY_FLAGS})
    only = {name: getattr(args, name, None) for _f, name, *_ in _LBMPC_ONLY_FLAGS}
    out: dict[str, dict[str, Any]] = {}
    for kind in kinds:
        over = dict(common)  # options_for keeps the ones this kind takes
        if kind == "lbmpc":
            over.update(only)
        out[kind] = cfg.options_for(kind, **over)
    return out


def figure_formats(args: argparse.Namespace) -> tuple[str, ...]:
    """PNG always, PDF with ``--pdf``."""
    return ("png", "pdf") if getattr(args, "pdf", False) else ("png",)


def progress_factory(args: argparse.Namespace) -> Any:
    """A progress-bar factory honouring ``--no-progress``."""
    enabled = not getattr(args, "no_progress", False)
    return lambda label: ProgressBar(label, enabled=enabled)


def seed_list(first: int, n: int) -> list[int]:
    """``n`` consecutive seeds from ``first``."""
    if n < 1:
        raise ValueError(f"--seeds must be >= 1, got {n}")
    return list(range(first, first + n))


def write_seed_sweep(out: Path, seeds: Sequence[int],
                     per_seed: Sequence[dict[str, Any]]) -> str:
    """Write ``seeds.json`` (every seed's summaries and the claim counts); return a table."""
    from lbmpc.report import claims_across_seeds, evaluate_claims

    counts = claims_across_seeds(per_seed)
    verdicts = [{c.key: c.verdict for c in evaluate_claims(s)} for s in per_seed]
    write_json(out / "seeds.json", {"seeds": list(seeds), "summaries": list(per_seed),
                                    "verdicts": verdicts, "claims": counts})
    rows = [[c["claim"], f"{c['reproduced']}/{c['evaluated']}"] for c in counts]
    return format_table(["claim", f"reproduced on (of {len(seeds)} seeds)"], rows)


def write_scenario_files(result: ScenarioResult, out: Path) -> list[Path]:
    """``trajectory_<label>.csv`` of each run and ``metrics.json`` (config, metrics, summary)."""
    files = [traj.save_csv(out / f"trajectory_{label}.csv")
             for label, traj in result.trajectories.items()]
    files.append(write_json(out / "metrics.json", {"config": result.config,
                                                   "metrics": result.metrics,
                                                   "summary": result.summary}))
    return files


def fly_scenario(run: Callable[..., ScenarioResult], sc: Any,
                 opts: dict[str, dict[str, Any]], cfg: Any, **kw: Any) -> ScenarioResult:
    """``run(sc, ...)`` (a ``run_*_scenario``) with the controller options and the config's
    truth and plant options; ``kw`` (``progress``, ...) is passed on."""
    return run(sc, controller_options=opts, truth=cfg.truth, plant_options=cfg.plant_options,
               **kw)


def scenario_summary(key: str, run: Callable[..., ScenarioResult], sc: Any,
                     opts: dict[str, dict[str, Any]], cfg: Any, **kw: Any) -> dict[str, Any]:
    """``{key: summary}`` of :func:`fly_scenario` for the scenario as given (its seed), nothing written."""
    return {key: fly_scenario(run, sc, opts, cfg, **kw).summary}


# ----------------------------------------------------------------------------- seed sweeps

#: ``summarise(sc, opts, cfg) -> {summary key: summary}`` of one seed (``sc.seed``).
SeedFn = Callable[[Any, dict[str, dict[str, Any]], Any], dict[str, Any]]


@dataclass(frozen=True)
class SweepJob:
    """One scenario of a seed sweep: what :func:`sweep_seeds` flies on every seed.

    ``summarise`` must be a top-level function of an importable module (the Dask
    workers import it by name) and deterministic: its result may depend only on the
    scenario (seed included), the options and the config.
    """

    name: str
    summarise: SeedFn
    scenario: Any
    opts: dict[str, dict[str, Any]]
    cfg: Any


class SeedSweepError(RuntimeError):
    """Some seeds of a sweep failed; ``failures`` holds ``(scenario, seed, last traceback line)``."""

    def __init__(self, failures: Sequence[tuple[str, int, str]], n_runs: int) -> None:
        self.failures = list(failures)
        lines = [f"{len(self.failures)} of {n_runs} seed runs failed:"]
        lines += [f"  {name} seed {seed}: {last}" for name, seed, last in self.failures]
        super().__init__("\n".join(lines))


def fly_seeds(context: Sequence[SweepJob], batch: Sequence[tuple[int, int]],
              cache: dict[Any, Any]) -> list[dict[str, Any]]:
    """The task of :func:`sweep_seeds`: the summaries of each ``(job index, seed)`` of the batch."""
    from dataclasses import replace

    out = []
    for job_index, seed in batch:
        job = context[job_index]
        out.append(job.summarise(replace(job.scenario, seed=seed), job.opts, job.cfg))
    return out


def _last_line(text: str) -> str:
    lines = [ln for ln in text.strip().splitlines() if ln.strip()]
    return lines[-1].strip() if lines else "(no traceback)"


def sweep_seeds(jobs: Sequence[SweepJob], seeds: Sequence[int],
                settings: ExecutorSettings | None = None) -> list[dict[str, Any]]:
    """Every job on every seed with :func:`lbmpc.campaign.executor.run_batches`.

    One batch per ``(job, seed)``. Returns, for each seed in the order given, the
    summaries of every job merged in job order: the same whatever the number of
    workers. ``settings`` default to this process, without a progress bar.

    Raises
    ------
    SeedSweepError
        If a seed's run failed (after the others have run).
    KeyboardInterrupt
        On Ctrl-C (the executor has stopped its cluster).
    """
    from lbmpc.campaign.executor import ExecutorSettings, run_batches

    if settings is None:
        settings = ExecutorSettings(workers=0, progress=False, description="seeds")
    jobs = list(jobs)
    seeds = [int(s) for s in seeds]
    # Job-major: the longest scenario (step) comes first in the report, which helps balance.
    places = [(j, k) for j in range(len(jobs)) for k in range(len(seeds))]
    batches = [[(j, seeds[k])] for j, k in places]
    results: dict[int, list[dict[str, Any]]] = {}
    report = run_batches(fly_seeds, tuple(jobs), batches, on_result=results.__setitem__,
                         settings=settings)
    if report.failures:
        failed = []
        for index, text in report.failures:
            ((j, seed),) = batches[index]
            failed.append((jobs[j].name, seed, _last_line(text)))
        raise SeedSweepError(failed, len(batches))
    per_seed: list[dict[str, Any]] = [{} for _ in seeds]
    for index, (_j, k) in enumerate(places):  # job order within each seed
        (summaries,) = results[index]
        per_seed[k].update(summaries)
    return per_seed


def positive_int(text: str) -> int:
    """argparse type: an integer ≥ 1 (``--seeds 0`` is an error, not one seed)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected an integer >= 1, got {value}")
    return value


def add_sweep_options(parser: argparse.ArgumentParser) -> None:
    """``--workers`` and ``--scheduler`` of the seed sweep (``--seeds N``)."""
    parser.add_argument("--workers", type=int, default=None, metavar="N",
                        help="with --seeds N: worker processes of the local Dask cluster that "
                        "flies the seeds (default: one per core; 0: no cluster, in this process)")
    parser.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                        help="with --seeds N: fly the seeds on an existing Dask cluster (start "
                        "it with `dask scheduler` and `dask worker tcp://HOST:PORT` in this "
                        "environment)")


def sweep_settings(args: argparse.Namespace) -> ExecutorSettings:
    """Executor settings of ``--workers``, ``--scheduler`` and ``--no-progress`` (checked)."""
    from lbmpc.campaign.executor import ExecutorSettings

    workers = getattr(args, "workers", None)
    if workers is not None and workers < 0:
        raise ValueError(f"--workers must be >= 0, got {workers}")
    return ExecutorSettings(workers=workers, scheduler=getattr(args, "scheduler", None),
                            progress=not getattr(args, "no_progress", False),
                            description="seeds")


def command_name(args: argparse.Namespace) -> str:
    """``lbmpc <command>`` for messages."""
    return f"lbmpc {getattr(args, 'command', None) or ''}".strip()


def sweep_failed(args: argparse.Namespace, exc: SeedSweepError, what: str) -> int:
    """Print the failed seeds (``what`` was not written) on stderr; return exit code 1."""
    print(f"{command_name(args)}: error: {exc}\n{what} not written", file=sys.stderr)
    return 1


def interrupted(args: argparse.Namespace) -> int:
    """Print a one-line message for Ctrl-C on stderr; return exit code 130."""
    print(f"\n{command_name(args)}: interrupted", file=sys.stderr)
    return 130


#: ``execute(sc, opts, cfg, out, formats=..., progress=...) -> (summaries, text lines)``.
ExecuteFn = Callable[..., tuple[dict[str, Any], list[str]]]


def run_scenario_command(
    args: argparse.Namespace,
    scenario_from_args: Callable[[argparse.Namespace, Any], Any],
    execute: ExecuteFn,
    sweep: Callable[..., list[dict[str, Any]]],
    *,
    after: Callable[[argparse.Namespace, Path], None] | None = None,
) -> int:
    """The ``run`` of a scenario subcommand (step, mislearning, ground-effect, hover).

    Read ``--config``, build the scenario and controller options, ``execute`` it into
    ``--out`` and print its text; then ``after(args, out)`` if given; with ``--seeds N``
    (N > 1) ``sweep(sc, seeds, opts, cfg, settings=...)`` the seeds (on Dask, per
    ``--workers`` / ``--scheduler``) and write ``seeds.json``. Returns the exit code:
    0, 1 if a seed failed (seeds.json is then not written), 130 on Ctrl-C.
    """
    settings = sweep_settings(args)
    try:
        cfg = experiment_config(args)
        sc = scenario_from_args(args, cfg)
        opts = controller_options(args, cfg)
        out = output_dir(args.out)
        _, text = execute(sc, opts, cfg, out, formats=figure_formats(args),
                          progress=progress_factory(args))
        print("\n".join(text))
        if after is not None:
            after(args, out)
        if args.seeds > 1:
            seeds = seed_list(sc.seed, args.seeds)
            try:
                per_seed = sweep(sc, seeds, opts, cfg, settings=settings)
            except SeedSweepError as exc:
                return sweep_failed(args, exc, "seeds.json")
            print(write_seed_sweep(out, seeds, per_seed))
    except KeyboardInterrupt:
        return interrupted(args)
    print(f"wrote results to {out}/")
    return 0

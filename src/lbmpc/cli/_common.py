"""Helpers shared by the subcommands: options, progress bar, tables, output folders,
seed sweeps (``--seeds N``) on the campaign executor."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, TextIO

if TYPE_CHECKING:
    from lbmpc.campaign.executor import ExecutorSettings
    from lbmpc.outputs import OutputFolder
    from lbmpc.quadrotor.config import ExperimentConfig
    from lbmpc.quadrotor.scenarios import ScenarioResult
    from lbmpc.simulation.closed_loop import Trajectory
    from lbmpc.simulation.health import FlightHealth, HealthLimits

__all__ = [
    "HEALTH_PREFIX",
    "ControllerFlag",
    "ProgressBar",
    "SeedFn",
    "SeedSweepError",
    "SweepJob",
    "add_health_options",
    "add_output_options",
    "add_progress_option",
    "add_run_options",
    "add_scenario_options",
    "add_sweep_options",
    "check_duration",
    "command_name",
    "command_options",
    "controller_flags",
    "controller_options",
    "experiment_config",
    "figure_formats",
    "flight_healths",
    "fly_scenario",
    "fly_seeds",
    "format_table",
    "health_limits",
    "health_report",
    "in_cli_terms",
    "interrupted",
    "open_output",
    "option_text",
    "output_dir",
    "progress_factory",
    "run_scenario_command",
    "scenario_builds",
    "scenario_entry",
    "scenario_summary",
    "scenario_used",
    "seed_list",
    "sweep_failed",
    "sweep_seeds",
    "sweep_settings",
    "used_controller_options",
    "validate_controller_options",
    "write_json",
    "write_run_files",
    "write_scenario_files",
    "write_seed_sweep",
]


def add_run_options(
    parser: argparse.ArgumentParser, *, duration: float | None, out: str, seed: int = 0,
    from_config: bool = False,
) -> None:
    """``--seed``, ``--duration`` (if the scenario has one), ``--out``, ``--no-progress``.

    The same spellings and help texts as :func:`add_scenario_options`. With
    ``from_config`` (a command with ``--config``) ``--seed`` defaults to None, so that a
    TOML seed is only overridden by a flag given.
    """
    parser.add_argument("--seed", type=int, default=None if from_config else seed,
                        help=f"noise seed (default {seed})")
    if duration is not None:
        parser.add_argument(
            "--duration", type=float, default=None, metavar="SECONDS",
            help=f"length of the run in seconds (default {duration:g})",
        )
    parser.add_argument("--out", default=out, metavar="DIR", help="output folder (default %(default)s)")
    add_output_options(parser)
    add_health_options(parser)
    add_progress_option(parser)


def add_progress_option(parser: argparse.ArgumentParser) -> None:
    """``--no-progress``: the one spelling and help of every command (read by
    :func:`progress_factory` and :func:`sweep_settings`)."""
    parser.add_argument("--no-progress", action="store_true",
                        help="do not draw progress bars (on stderr)")


def output_dir(path: str | Path) -> Path:
    """Create (if needed) and return the output folder."""
    p = Path(path)
    p.mkdir(parents=True, exist_ok=True)
    return p


def write_json(path: Path, data: Any) -> Path:
    """Write ``data`` as indented JSON atomically; NaN is written as null."""
    from lbmpc.outputs import atomic_write, json_text

    return atomic_write(path, json_text(data))


# ----------------------------------------------------------------------------- output folders


def add_output_options(parser: argparse.ArgumentParser) -> None:
    """``--overwrite`` (beside ``--out``)."""
    parser.add_argument("--overwrite", action="store_true",
                        help="replace the results already in --out (the folder is cleared "
                        "first; only a folder lbmpc wrote, with its manifest.json)")


def command_options(args: argparse.Namespace) -> dict[str, Any]:
    """The parsed options of a command, for its manifest (the handler function left out)."""
    return {k: v for k, v in vars(args).items() if k != "func" and not callable(v)}


def _config_record(args: argparse.Namespace) -> Any:
    """The ``--config`` file (path and content) for the manifest, or None."""
    path = getattr(args, "config", None)
    if not path or not Path(path).is_file():
        return None
    return {"path": str(path), "content": Path(path).read_text()}


def open_output(args: argparse.Namespace, *, path: str | Path | None = None,
                config: Any = None, used: Mapping[str, Any] | None = None) -> OutputFolder:
    """The command's output folder (``--out``), validated and with its manifest started.

    Called before anything is flown: a ``--out`` that is a file, under a file, not
    writable, or already holding results (without ``--overwrite``) is an error here.
    The manifest's ``options`` are the flags as parsed (None: not given); ``used`` the
    values the command runs with (:func:`scenario_used`, ...), where a flag not given
    leaves them to ``--config``, the scenario or a default.
    """
    from lbmpc.outputs import OutputFolder

    return OutputFolder.create(
        path if path is not None else args.out, command=None, options=command_options(args),
        config=config if config is not None else _config_record(args),
        overwrite=bool(getattr(args, "overwrite", False)), used=used)


def used_controller_options(kind: str, options: Mapping[str, Any] | None = None, *,
                            paper: bool = True) -> dict[str, Any]:
    """Every option a controller of ``kind`` is made with, for the manifest's ``used``.

    ``options`` (the config's and the flags') over the defaults; with ``paper`` (the
    scenario commands) the preset is ``paper`` unless given
    (:func:`lbmpc.quadrotor.scenarios.paper_options`). The five safety options are
    resolved from the preset and ``learning`` from the kind, so no value is None that
    stands for a default.
    """
    from lbmpc.quadrotor import MULT_PREDICTION
    from lbmpc.quadrotor.controllers import ControllerOptions
    from lbmpc.quadrotor.scenarios import paper_options

    given = dict(options or {})
    if kind == "lqr":
        return {"multiplier": float(given.get("multiplier", MULT_PREDICTION)),
                "robust_estimator": bool(given.get("robust_estimator", True))}
    if paper:
        given = paper_options(kind, given)
    opts = ControllerOptions().replace(**given)
    out = dataclasses.asdict(opts)
    out.update(opts.safety())
    if out["learning"] is None:
        out["learning"] = kind == "lbmpc"
    return out


def scenario_used(sc: Any, opts: Mapping[str, Mapping[str, Any]], cfg: Any, *,
                  kinds: Sequence[str] | None = None,
                  seeds: Sequence[int] | None = None) -> dict[str, Any]:
    """What a scenario command flies, for the manifest's ``used``.

    The scenario (its type and every field; a ``duration`` of None, "the schedule's
    length", as the length flown), every option of each controller
    (:func:`used_controller_options`; ``kinds`` default to the keys of ``opts``), the
    truth (the simulator's default when the config has no ``[truth]``), the plant
    options, the config file, and the seeds of ``--seeds N``.
    """
    from lbmpc.quadrotor.config import SCENARIO_FROM_LBMPC
    from lbmpc.quadrotor.simulator import QuadrotorTruth

    scenario: dict[str, Any] = {"type": type(sc).__name__, **dataclasses.asdict(sc)}
    if scenario.get("duration") is None and hasattr(sc, "run_length"):
        scenario["duration"] = float(sc.run_length())
    controllers: dict[str, Any] = {}
    for kind in (list(opts) if kinds is None else list(kinds)):
        given = dict(opts.get(kind, {}))
        if kind == "lbmpc":  # the scenario's own value wins (the mis-learning's Υ scale)
            given.update({k: scenario[k] for k in SCENARIO_FROM_LBMPC if k in scenario})
        controllers[kind] = used_controller_options(kind, given)
    truth = cfg.truth if cfg.truth is not None else QuadrotorTruth()
    out: dict[str, Any] = {
        "scenario": scenario, "controllers": controllers, "truth": dataclasses.asdict(truth),
        "truth_is_default": cfg.truth is None, "plant_options": dict(cfg.plant_options),
        "config_file": cfg.source or None,
    }
    if seeds is not None:
        out["seeds"] = [int(v) for v in seeds]
    return out


# ----------------------------------------------------------------------------- flight health

#: Key prefix of the flight-health entries in a command's summaries (``health:step``).
HEALTH_PREFIX = "health:"


def add_health_options(parser: argparse.ArgumentParser) -> None:
    """``--max-fallback-share`` and ``--allow-unsafe``."""
    from lbmpc.simulation.health import DEFAULT_MAX_FALLBACK_SHARE

    group = parser.add_argument_group("flight checks (the command exits 1 when a flight fails one)")
    group.add_argument("--max-fallback-share", type=float, default=DEFAULT_MAX_FALLBACK_SHARE,
                       metavar="FRACTION",
                       help="largest share of a flight's steps in fallback, in [0, 1] "
                       "(default %(default)s; 1 accepts any)")
    group.add_argument("--allow-unsafe", action="store_true",
                       help="exit 0 even when a flight ends in ground contact or leaves X "
                       "(still reported)")


def check_duration(args: argparse.Namespace, dt: float = 0.025) -> None:
    """``--duration`` (if given) must be at least one control period ``dt`` [s]."""
    duration = getattr(args, "duration", None)
    if duration is not None and not duration >= dt:  # NaN fails too
        raise ValueError(f"--duration must be at least one control period ({dt:g} s), "
                         f"got {duration:g}")


def health_limits(args: argparse.Namespace) -> HealthLimits:
    """The :class:`~lbmpc.simulation.health.HealthLimits` of ``--max-fallback-share`` / ``--allow-unsafe``."""
    from lbmpc.simulation.health import DEFAULT_MAX_FALLBACK_SHARE, HealthLimits

    share = getattr(args, "max_fallback_share", DEFAULT_MAX_FALLBACK_SHARE)
    if not 0.0 <= share <= 1.0:
        raise ValueError(f"--max-fallback-share must be in [0, 1], got {share}")
    return HealthLimits(share, bool(getattr(args, "allow_unsafe", False)))


def scenario_entry(key: str, result: ScenarioResult) -> dict[str, Any]:
    """``{key: summary, "health:<key>": {label: health}}`` of a scenario result."""
    return {key: result.summary,
            HEALTH_PREFIX + key: {label: h.to_dict() for label, h in result.health.items()}}


def flight_healths(summaries: Mapping[str, Any]) -> list[FlightHealth]:
    """The flights' health in ``summaries`` (entries of :func:`scenario_entry`), labelled
    ``<scenario>/<controller>``."""
    from lbmpc.simulation.health import FlightHealth

    out = []
    for key, entry in summaries.items():
        if key.startswith(HEALTH_PREFIX):
            name = key[len(HEALTH_PREFIX):]
            for label, data in entry.items():
                out.append(replace(FlightHealth.from_dict(data), controller=f"{name}/{label}"))
    return out


def health_report(args: argparse.Namespace, healths: Sequence[FlightHealth],
                  limits: HealthLimits, *, out: OutputFolder | None = None,
                  print_lines: bool = True) -> int:
    """Print each flight's health line; on a problem print one line why on stderr.

    Records the flights' health and problems in the manifest of ``out``. Returns 1 if a
    flight fails ``limits``, else 0.
    """
    problems = [p for h in healths for p in h.problems(limits)]
    if print_lines:
        for h in healths:
            print(h.summary_line())
    if out is not None:
        out.update(health={h.controller: h.to_dict() for h in healths}, problems=problems,
                   checks="failed" if problems else "passed")
    if not problems:
        return 0
    more = f" (and {len(problems) - 1} more; see manifest.json)" if len(problems) > 1 else ""
    print(f"{command_name(args)}: error: {problems[0]}{more}", file=sys.stderr)
    return 1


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
    """A tqdm progress bar on stderr with the callback interface of ``run_closed_loop``.

    ``bar(done, total)`` moves it to ``done`` of ``total``. The tqdm bar is created at
    the first call, so a factory may make one per run without drawing anything; it
    closes itself when ``done >= total``, and :meth:`close` ends it early (a run that
    stopped on the ground). With ``enabled=False`` (``--no-progress``) nothing is drawn.

    Parameters
    ----------
    label : str
        Shown before the bar (the controller's name).
    enabled : bool
        Draw the bar at all.
    stream : text stream, optional
        Where to draw it (default: ``sys.stderr`` at the first call).
    """

    def __init__(self, label: str, *, enabled: bool = True, stream: TextIO | None = None) -> None:
        self.label = label
        self.enabled = enabled
        self.stream = stream
        self._bar: Any = None
        self._closed = False

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled or self._closed:
            return
        if self._bar is None:
            from tqdm import tqdm

            self._bar = tqdm(total=total, desc=self.label, unit="step", mininterval=0.1,
                             file=self.stream if self.stream is not None else sys.stderr,
                             dynamic_ncols=True, leave=True)
        if self._bar.total != total:
            self._bar.total = total
        self._bar.update(done - self._bar.n)
        if done >= total:
            self.close()

    def close(self) -> None:
        """End the bar; later calls draw nothing (idempotent)."""
        self._closed = True
        if self._bar is not None:
            self._bar.close()
            self._bar = None


# ----------------------------------------------------------------------------- scenarios

def _terminal_set_arg(text: str) -> str:
    """argparse type of ``--terminal-set``: an earlier spelling gets a pointer to the new one."""
    from lbmpc.mpc.problem import TERMINAL_SET_ALIASES

    if text in TERMINAL_SET_ALIASES:
        new = TERMINAL_SET_ALIASES[text]
        raise argparse.ArgumentTypeError(f"{text!r} is now spelled {new!r}: --terminal-set {new}")
    return text


@dataclass(frozen=True)
class ControllerFlag:
    """A controller option as a CLI flag, made from a field of
    :class:`~lbmpc.quadrotor.controllers.ControllerOptions` (the one list of options).

    Its default is None (so that a TOML value is only overridden by a flag given); the
    help states the option's effective default.
    """

    flag: str
    option: str
    type: Any
    choices: tuple[str, ...] | None
    help: str
    switch: bool  # an on/off flag (--x / --no-x)
    lbmpc_only: bool


def controller_flags() -> list[ControllerFlag]:
    """The controller flags, one per CLI-visible field of ``ControllerOptions``, in order."""
    from lbmpc.quadrotor.controllers import SAFETY_OPTIONS, ControllerOptions

    out = []
    for name, typ, default, spec in ControllerOptions.specs():
        if not spec.flag:
            continue
        if name == "preset":  # the paper's experiments fly the paper's formulation
            help_ = (f"{spec.help} (default: paper in step, mislearning, ground-effect, hover "
                     "and report; safe elsewhere)")
        elif typ is bool:
            shown = "as --preset" if name in SAFETY_OPTIONS else default
            help_ = f"{spec.help} (default: {shown})"
        else:
            help_ = f"{spec.help} (default {default:g})" if typ is float else (
                f"{spec.help} (default {default})")
        argtype: Any = {int: positive_int, float: float, str: str}.get(typ, typ)
        if name == "terminal_set":
            argtype = _terminal_set_arg
        out.append(ControllerFlag("--" + name.replace("_", "-"), name, argtype, spec.allowed(),
                                  help_, typ is bool, spec.lbmpc_only))
    return out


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
                        "TOML file (flags override it; examples in configs/; default: none, "
                        "the built-in defaults)")
    parser.add_argument("--seed", type=int, default=None, help="noise seed (default 0)")
    if duration is not None:
        parser.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                            help=f"length of the run in seconds (default {duration:g})")
    parser.add_argument("--seeds", type=positive_int, default=1, metavar="N",
                        help="also run N consecutive seeds from --seed and count, claim by "
                        "claim, on how many the paper's claims hold (default %(default)s)")
    add_sweep_options(parser)
    parser.add_argument("--out", default=out, metavar="DIR", help="output folder (default %(default)s)")
    add_output_options(parser)
    add_health_options(parser)
    parser.add_argument("--pdf", action="store_true", help="write the figures as PDF too")
    add_progress_option(parser)
    group = parser.add_argument_group("controller options (both MPCs unless noted; the fields "
                                      "of lbmpc.quadrotor.controllers.ControllerOptions)")
    for f in controller_flags():
        help_ = f"{f.help}; LBMPC only" if f.lbmpc_only else f.help
        if f.switch:
            group.add_argument(f.flag, action=argparse.BooleanOptionalAction, default=None,
                               help=help_)
        else:
            group.add_argument(f.flag, type=f.type, choices=f.choices, default=None, help=help_)


def experiment_config(args: argparse.Namespace) -> ExperimentConfig:
    """The checked TOML configuration named by ``--config`` (empty without one)."""
    from lbmpc.quadrotor.config import load_experiment_config

    path = getattr(args, "config", None)
    if path is not None and not Path(path).is_file():
        raise FileNotFoundError(f"config file {path} not found")
    return load_experiment_config(path)


def controller_options(args: argparse.Namespace, cfg: ExperimentConfig,
                       kinds: Sequence[str] = ("lbmpc", "linear")) -> dict[str, dict[str, Any]]:
    """Options per controller kind: the config's, overridden by the flags given.

    Checked before anything is built or written (:func:`validate_controller_options`): a bad
    value or a combination the controller does not take is a ValueError in the terms the
    user wrote it, the flag (``--qp-path per_group needs --solver daqp``) or the TOML key.
    """
    flags = controller_flags()
    common = {f.option: getattr(args, f.option, None) for f in flags if not f.lbmpc_only}
    only = {f.option: getattr(args, f.option, None) for f in flags if f.lbmpc_only}
    out: dict[str, dict[str, Any]] = {}
    for kind in kinds:
        over = dict(common)  # options_for keeps the ones this kind takes
        if kind == "lbmpc":
            over.update(only)
        out[kind] = cfg.options_for(kind, **over)
    validate_controller_options(args, cfg, out)
    return out


# ----------------------------------------------------------------------------- option errors

def _toml_value(value: Any) -> str:
    """``value`` as written in a TOML file (``"osqp"``, ``true``, ``0.5``)."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _flag_value(name: str, value: Any) -> str:
    """``--name value`` of a controller option (``--no-name`` for a switch turned off)."""
    flag = "--" + name.replace("_", "-")
    if isinstance(value, bool):
        return flag if value else "--no-" + name.replace("_", "-")
    if isinstance(value, float):
        return f"{flag} {value:g}"
    return f"{flag} {value}"


def _config_options(cfg: ExperimentConfig | None) -> dict[str, Any]:
    """The controller options a configuration file sets (any kind); ``{}`` without one."""
    out: dict[str, Any] = {}
    for table in (cfg.controller_options.values() if cfg is not None else ()):
        for key, value in table.items():
            out.setdefault(key, value)
    return out


def _given_config(args: argparse.Namespace,
                  cfg: ExperimentConfig | None) -> ExperimentConfig | None:
    """``cfg``, or the ``--config`` file read again (None without one or if it is bad)."""
    if cfg is not None or not getattr(args, "config", None):
        return cfg
    try:
        return experiment_config(args)
    except (ValueError, TypeError, OSError):
        return None


def option_text(name: str, value: Any, args: argparse.Namespace,
                cfg: ExperimentConfig | None = None) -> str:
    """A controller option as the user gave it: the flag, unless the flag was not given
    and the ``--config`` file (``cfg``, read from ``args`` if None) sets the option to
    ``value``, then the TOML key (any other value, e.g. a suggestion, is a flag to type).

    ``--solver osqp``, ``--no-recovery``; ``solver = "osqp" (configs/x.toml)``.
    """
    cfg = _given_config(args, cfg)
    has_flag = any(f.option == name for f in controller_flags())
    in_file = _config_options(cfg)
    from_file = (getattr(args, name, None) is None and cfg is not None and bool(cfg.source)
                 and name in in_file and in_file[name] == value)
    if has_flag and not from_file:
        return _flag_value(name, value)
    where = f" ({cfg.source})" if cfg is not None and cfg.source else ""
    return f"{name} = {_toml_value(value)}{where}"


def _parse_literal(text: str) -> Any:
    """The Python literal of a library message (``'per_group'``, ``True``, ``0.5``)."""
    import ast

    try:
        return ast.literal_eval(text)
    except (ValueError, SyntaxError):
        return text


def in_cli_terms(message: str, args: argparse.Namespace,
                 cfg: ExperimentConfig | None = None) -> str:
    """A library message about controller options in the terms of the command line.

    Each ``name=value`` of an option the command has a flag for becomes the flag
    (``qp_path='per_group'`` → ``--qp-path per_group``, ``recovery=False`` →
    ``--no-recovery``), or the TOML key when the value came from ``--config``
    (:func:`option_text`); an option named at the start of the message or of a clause
    (``theta_weight must be ...``, ``solver: unknown ...``) becomes its flag. Options the
    command has no flag for (``solver_settings``) are left as they are.
    """
    import re

    names = sorted((f.option for f in controller_flags() if hasattr(args, f.option)),
                   key=len, reverse=True)
    if not names:
        return message
    cfg = _given_config(args, cfg)
    alternatives = "|".join(re.escape(n) for n in names)
    value = r"""'[^']*'|"[^"]*"|[^\s,;:)]+"""

    def pair(match: re.Match[str]) -> str:
        name = match.group(1)
        text = match.group(2)
        parsed = _parse_literal(text)
        shown = parsed if isinstance(parsed, str | bool | int | float) else text
        return option_text(name, shown, args, cfg)

    out = re.sub(rf"(?<![\w-])({alternatives})=({value})", pair, message)

    def lead(match: re.Match[str]) -> str:
        return match.group(1) + "--" + match.group(2).replace("_", "-")

    return re.sub(rf"(^|[:;] )({alternatives})(?=:| must\b)", lead, out)


def validate_controller_options(args: argparse.Namespace, cfg: ExperimentConfig,
                                opts: Mapping[str, Mapping[str, Any]]) -> None:
    """Check each MPC kind's options (``opts``: kind → options) before anything is built.

    Every value (:class:`~lbmpc.quadrotor.controllers.ControllerOptions`), the
    combinations of QP path and backend the controller would refuse when it is built
    (:func:`lbmpc.mpc.qp_paths.check_qp_path_options`, e.g. ``--qp-path per_group`` takes
    no other ``--solver``) and the backend's settings (``solver_settings``,
    :func:`lbmpc.solvers.check_solver_settings`). Messages name the flags as typed, or
    the TOML keys of ``--config`` (:func:`in_cli_terms`).

    Raises
    ------
    ValueError
        Naming the flags (or keys) and what they need.
    """
    from lbmpc.mpc.qp_paths import check_qp_path_options
    from lbmpc.quadrotor.controllers import ControllerOptions
    from lbmpc.solvers import check_solver_settings

    found: dict[str, list[str]] = {}
    for kind, given in opts.items():
        if kind == "lqr":
            continue
        try:
            co = ControllerOptions().replace(**dict(given))
            check_qp_path_options(co.qp_path, co.solver, co.qp_form,
                                  dict(co.solver_settings or {}))
            try:  # the names and types the backend takes (its constructor's check)
                check_solver_settings(co.solver, co.solver_settings)
            except (TypeError, ValueError) as exc:
                raise type(exc)(f"solver_settings: {exc}") from None
        except (TypeError, ValueError) as exc:
            found.setdefault(in_cli_terms(str(exc), args, cfg), []).append(kind)
    if found:
        message, kinds = next(iter(found.items()))
        for_kind = "" if len(kinds) == len([k for k in opts if k != "lqr"]) else (
            f" (for the {' and '.join(kinds)} controller)")
        raise ValueError(message + for_kind)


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
    from lbmpc.quadrotor.report import claims_across_seeds, evaluate_claims

    counts = claims_across_seeds(per_seed)
    verdicts = [{c.key: c.verdict for c in evaluate_claims(s)} for s in per_seed]
    write_json(out / "seeds.json", {"seeds": list(seeds), "summaries": list(per_seed),
                                    "verdicts": verdicts, "claims": counts})
    rows = [[c["claim"], c["text"]] for c in counts]  # "not evaluated" when no seed could be
    return format_table(["claim", f"reproduced on (of {len(seeds)} seeds)"], rows)


def write_run_files(traj: Trajectory, out: Path, stem: str) -> list[Path]:
    """``<stem>.csv`` (with its ``.meta.json``) and ``<stem>.npz`` of one run: the same
    columns, from one writer (:meth:`lbmpc.simulation.closed_loop.Trajectory.columns`)."""
    return [traj.save_csv(out / f"{stem}.csv"), traj.save_npz(out / f"{stem}.npz")]


def write_scenario_files(result: ScenarioResult, out: Path) -> list[Path]:
    """``trajectory_<label>.csv``/``.npz`` of each run and ``metrics.json`` (config, metrics,
    summary, health)."""
    files: list[Path] = []
    for label, traj in result.trajectories.items():
        files += write_run_files(traj, out, f"trajectory_{label}")
    files.append(write_json(out / "metrics.json", {
        "config": result.config, "metrics": result.metrics, "summary": result.summary,
        "health": {label: h.to_dict() for label, h in result.health.items()}}))
    return files


def fly_scenario(run: Callable[..., ScenarioResult], sc: Any,
                 opts: dict[str, dict[str, Any]], cfg: Any, **kw: Any) -> ScenarioResult:
    """``run(sc, ...)`` (a ``run_*_scenario``) with the controller options and the config's
    truth and plant options; ``kw`` (``progress``, ...) is passed on."""
    return run(sc, controller_options=opts, truth=cfg.truth, plant_options=cfg.plant_options,
               **kw)


def scenario_builds(sc: Any, opts: Mapping[str, Mapping[str, Any]],
                    controllers: Sequence[str] | None = None) -> list[tuple[str, dict[str, Any]]]:
    """``(kind, options)`` of every controller a scenario command flies for ``sc`` (and,
    for the step manoeuvre, its closer-spaced variant), for
    :func:`lbmpc.quadrotor.scenarios.built_ahead`: the controllers are built before
    ``--out`` is touched, and the flights use them."""
    from lbmpc.quadrotor.scenarios import MPC_CONTROLLERS, StepScenario, scenario_controllers

    kinds = MPC_CONTROLLERS if controllers is None else tuple(controllers)
    flown = [sc]
    if isinstance(sc, StepScenario) and (close := sc.close_variant()) is not None:
        flown.append(close)
    return [b for scen in flown for b in scenario_controllers(scen, opts, kinds)]


def scenario_summary(key: str, run: Callable[..., ScenarioResult], sc: Any,
                     opts: dict[str, dict[str, Any]], cfg: Any, **kw: Any) -> dict[str, Any]:
    """:func:`scenario_entry` (summary and flight health) of :func:`fly_scenario` for the
    scenario as given (its seed), nothing written."""
    return scenario_entry(key, fly_scenario(run, sc, opts, cfg, **kw))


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
    """argparse type: an integer ≥ 1 (``--seeds 0`` is an error, not one seed).

    argparse reports a bad value as the flag: ``argument --repeats: expected an integer
    >= 1, got 0`` (exit 2).
    """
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

    Read ``--config``, build the scenario and controller options, build the controllers
    (:func:`scenario_builds`: an exact terminal set that is empty fails here), check
    ``--out`` (and start its manifest, setting aside what ``--overwrite`` replaces)
    before anything flies, ``execute`` it into ``--out`` and print
    its text and each flight's health; then ``after(args, out)`` if given; with
    ``--seeds N`` (N > 1) ``sweep(sc, seeds, opts, cfg, settings=...)`` the seeds (on
    Dask, per ``--workers`` / ``--scheduler``) and write ``seeds.json``.

    Returns the exit code: 0; 1 if a flight (of any seed) ended in ground contact, left
    X or spent more than ``--max-fallback-share`` of its steps in fallback (per
    ``--allow-unsafe``), or if a seed failed (``seeds.json`` is then not written). Ctrl-C
    propagates (the folder is marked ``interrupted``; :func:`lbmpc.cli.main` exits 130).
    """
    settings = sweep_settings(args)
    limits = health_limits(args)
    check_duration(args)
    cfg = experiment_config(args)
    sc = scenario_from_args(args, cfg)
    opts = controller_options(args, cfg)
    seeds = seed_list(sc.seed, args.seeds) if getattr(args, "seeds", 1) > 1 else None
    from lbmpc.quadrotor.scenarios import built_ahead

    # The controllers first (the flights take them): a set-up error leaves --out untouched.
    with built_ahead(scenario_builds(sc, opts)), \
            open_output(args, used=scenario_used(sc, opts, cfg, seeds=seeds)) as folder:
        out = folder.path
        summaries, text = execute(sc, opts, cfg, out, formats=figure_formats(args),
                                  progress=progress_factory(args))
        print("\n".join(text))
        code = health_report(args, flight_healths(summaries), limits, out=folder)
        if after is not None:
            after(args, out)
        if seeds is not None:
            try:
                per_seed = sweep(sc, seeds, opts, cfg, settings=settings)
            except SeedSweepError as exc:
                folder.finish("incomplete", f"seed runs failed; seeds.json not written: {exc}")
                return sweep_failed(args, exc, "seeds.json")
            print(write_seed_sweep(out, seeds, per_seed))
            seed_healths = [replace(h, controller=f"seed {seed} {h.controller}")
                            for seed, summ in zip(seeds[1:], per_seed[1:], strict=True)
                            for h in flight_healths(summ)]
            code = max(code, health_report(args, seed_healths, limits, print_lines=False))
    print(f"wrote results to {out}/")
    return code

"""The ``lbmpc`` command line: one module per subcommand, each with ``register(subparsers)``.

Conventions every subcommand follows:

* ``--help`` shows each option's default and its choices (:class:`HelpFormatter`);
  ``lbmpc --version`` prints the version.
* One spelling per option across commands and TOML files: a flag ``--some-name`` is the
  TOML key ``some_name``. ``--controller`` names the one controller a command flies
  (``simulate``, ``campaign replay``); ``--controllers`` the several that ``demo`` flies
  (as the campaign spec's ``controllers = [...]``).
* A bad flag value is reported as the flag (``--repeats must be >= 1``), a bad TOML value
  as its file, table and key; both exit with status 2 before anything is flown. So are
  controller options that do not go together (``--qp-path per_group needs --solver
  daqp``, checked before the output folder is touched) and a library error naming a
  controller option (``qp_path='riccati'`` is shown as ``--qp-path riccati``).
* Progress bars (tqdm) and notices go to stderr, results to stdout; ``--no-progress``
  turns the bars off. The first run after an install compiles the numba kernels: a
  notice on stderr says so when (and only when) that happens, and the command's last
  line on stderr how long it took.
"""

from __future__ import annotations

import argparse
import contextlib
import importlib
import math
import os
import sys
import warnings
from collections.abc import Iterator, Sequence
from typing import Any, TextIO

__all__ = ["COMPILE_NOTICE", "SUBCOMMANDS", "HelpFormatter", "build_parser", "compile_notice",
           "main", "terminal_set_advice"]

#: Subcommand modules under :mod:`lbmpc.cli`, in the order ``--help`` lists them.
SUBCOMMANDS: tuple[str, ...] = (
    "demo", "simulate", "sets", "check_model", "step", "mislearning", "ground_effect", "hover",
    "report", "campaign", "study",
)


#: The line printed on stderr when the numba kernels compile (not when they load from cache).
COMPILE_NOTICE = ("lbmpc: compiling the numba kernels (first run after an install, about "
                  "a minute; cached for later runs)…")


class HelpFormatter(argparse.HelpFormatter):
    """Appends ``(default: X)`` to an option's help unless the help already states it.

    Options without a value (flags), without a default (None: "not given", the TOML's
    or the library's value applies, which their help then names) and positionals are
    left alone.
    """

    def _get_help_string(self, action: argparse.Action) -> str | None:
        text = action.help or ""
        if action.help is argparse.SUPPRESS or "default" in text:
            return action.help
        default = action.default
        if (not action.option_strings or action.nargs == 0 or default is None
                or default is argparse.SUPPRESS or default == []):
            return action.help
        if isinstance(default, list | tuple):
            shown = " ".join(f"{v:g}" if isinstance(v, float) else str(v) for v in default)
        else:
            shown = f"{default:g}" if isinstance(default, float) else str(default)
        shown = shown.replace("%", "%%")
        return f"{text} (default: {shown})" if text else f"default: {shown}"


class _Parser(argparse.ArgumentParser):
    """An argument parser whose help uses :class:`HelpFormatter` unless told otherwise."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs.setdefault("formatter_class", HelpFormatter)
        super().__init__(*args, **kwargs)


class _SubcommandParser(_Parser):
    """The parser of a subcommand: an argument it does not know is its own error.

    argparse hands a subcommand's unknown arguments up to the top-level parser, which
    reports them with the top-level usage (``usage: lbmpc [-h] [--version] COMMAND``);
    here the subcommand's usage is printed and the bad argument named (exit code 2).
    """

    def parse_known_args(self, args: Any = None, namespace: Any = None) -> Any:
        parsed, extras = super().parse_known_args(args, namespace)
        if extras:
            self.error(f"unrecognized arguments: {' '.join(extras)}")
        return parsed, extras


def build_parser() -> argparse.ArgumentParser:
    """The top-level parser with every subcommand registered."""
    from lbmpc import __version__

    parser = _Parser(
        prog="lbmpc",
        description="Learning-based MPC for a quadrotor (Aswani, Bouffard, Tomlin): "
        "fly it in simulation, compute its sets, reproduce the paper.",
    )
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND",
                                parser_class=_SubcommandParser)
    for name in SUBCOMMANDS:
        module = importlib.import_module(f"lbmpc.cli.{name}")
        module.register(sub)
    return parser


@contextlib.contextmanager
def compile_notice(stream: TextIO | None = None) -> Iterator[None]:
    """Print :data:`COMPILE_NOTICE` on ``stream`` (stderr) before numba compiles inside,
    and at the end one line with how many functions it compiled and how long it took.

    A listener on numba's ``numba:compile`` event (:func:`lbmpc._compilation.watch`),
    which fires for a real compilation only: kernels loaded from numba's on-disk cache
    print nothing.
    """
    try:
        from lbmpc._compilation import CompileReport, watch
    except ImportError:  # pragma: no cover - numba is a dependency
        yield
        return

    def out() -> TextIO:
        return stream if stream is not None else sys.stderr

    def started(name: str) -> None:
        print(COMPILE_NOTICE, file=out(), flush=True)

    def ended(report: CompileReport) -> None:
        print(f"lbmpc: compiled {report.count} numba kernel{'s' if report.count != 1 else ''} "
              f"in {report.seconds:.1f} s; later runs load them from the cache",
              file=out(), flush=True)

    with watch(on_start=started, on_end=ended):
        yield


def terminal_set_advice(exc: Any) -> str:
    """The error of an empty exact terminal set (:class:`lbmpc.mpc.problem.TerminalSetError`) in
    the command line's and the TOML file's terms."""
    scale = float(exc.disturbance_scale)
    top = exc.max_disturbance_scale
    outer = '--terminal-set outer (TOML: terminal_set = "outer")'
    if top is not None and top < scale:
        suggest = math.floor(top * 100) / 100
        return (f"--terminal-set exact: the exact terminal set Ω is empty at --disturbance-scale "
                f"{scale:g}; it exists only for --disturbance-scale <= "
                f"{math.floor(top * 1000) / 1000:.3f} (and takes about 1.5 min to compute). Use "
                f"{outer}, or --disturbance-scale {suggest:.2f} (TOML: disturbance_scale = "
                f"{suggest:.2f})")
    return (f"--terminal-set exact: the exact terminal set Ω could not be computed (status: "
            f"{exc.status}); use {outer}")


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the console script; returns the exit code."""
    # The controller's matrices are tiny (48 variables): BLAS threads only contend for
    # the cores and multiply the step time (measured ~10x on 2 cores). Set before numpy loads.
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ.setdefault(var, "1")
    try:  # building the parser imports the commands: Ctrl-C may come in that second too
        parser = build_parser()
        args = parser.parse_args(list(argv) if argv is not None else None)
    except KeyboardInterrupt:
        print("\nlbmpc: interrupted", file=sys.stderr)
        return 130
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        with compile_notice(), warnings.catch_warnings():
            # Each command reports every flight's fallbacks and projections itself
            # (lbmpc.simulation.health), so the controllers' warnings would say it twice.
            from lbmpc.mpc.controller import LBMPCWarning

            warnings.simplefilter("ignore", LBMPCWarning)
            return int(args.func(args))
    except KeyboardInterrupt:  # the output folder's manifest says "interrupted"
        print(f"\nlbmpc {args.command}: interrupted", file=sys.stderr)
        return 130
    except (ValueError, TypeError, FileNotFoundError, FileExistsError, NotADirectoryError,
            IsADirectoryError, PermissionError, KeyError, ConnectionError) as exc:
        msg = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
        lbmpc_module = sys.modules.get("lbmpc.mpc.problem")  # loaded if it raised the error
        config_module = sys.modules.get("lbmpc.quadrotor.config")
        if lbmpc_module is not None and isinstance(exc, lbmpc_module.TerminalSetError):
            msg = terminal_set_advice(exc)
        elif isinstance(exc, ValueError | TypeError) and not (
                config_module is not None and isinstance(exc, config_module.ConfigError)):
            # A library error about controller options (qp_path='per_group' needs
            # solver='daqp') in the flags' terms; TOML errors already name their keys.
            from lbmpc.cli._common import in_cli_terms

            msg = in_cli_terms(str(msg), args)
        print(f"lbmpc {args.command}: error: {msg}", file=sys.stderr)
        return 2
    except OSError as exc:  # a full disk, a folder removed under the run, ...
        print(f"lbmpc {args.command}: error: {exc}", file=sys.stderr)
        return 1
    except RuntimeError as exc:
        controller_module = sys.modules.get("lbmpc.mpc.controller")
        if controller_module is None or not isinstance(exc, controller_module.QPPathError):
            raise
        # The options are valid but the controller cannot solve with them (a failure,
        # not a usage error: exit 1).
        print(f"lbmpc {args.command}: error: {exc}", file=sys.stderr)
        return 1


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())

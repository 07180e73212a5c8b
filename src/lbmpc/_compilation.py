"""When numba compiles lbmpc's kernels, and how long it takes.

The kernels (:mod:`lbmpc.mpc._kernels`, :mod:`lbmpc.quadrotor._sim_kernels`, ...) are
compiled by numba on their first call and cached on disk (``cache=True``): in
``__pycache__`` beside their module, in numba's user cache directory if that is not
writable, or under ``NUMBA_CACHE_DIR`` if it is set. A process that finds them there
loads them (well under a second for all of them); the first run after an install, or
after their source changed, compiles them (about a minute on a 2-core machine). Numba
fires its ``numba:compile`` event for a real compilation only, not for a load from the
cache, so a listener on it tells the two apart.

The library never prints. It logs to the ``"lbmpc"`` logger (:func:`logged`, around the
warm-up of the classes that load their kernels when built): one INFO record when the
first lbmpc kernel starts compiling, which says that this is the first run after an
install and what it takes, and one per kernel when it is compiled, with its time and the
total so far. An application that wants to say it itself (the ``lbmpc`` command line prints a
notice on stderr) uses :func:`watch`::

    with watch(on_start=lambda name: print("compiling..."),
               on_end=lambda report: print(f"compiled in {report.seconds:.0f} s")):
        ctrl = make_controller("lbmpc")
"""

from __future__ import annotations

import contextlib
import logging
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

__all__ = ["EXPECTED_TIME", "CompileReport", "logged", "watch"]

logger = logging.getLogger("lbmpc")

#: What compiling all kernels takes (said before it starts): measured 45–65 s for the
#: default controller and the simulator on the project's 2-core VM (13 functions).
EXPECTED_TIME = "about a minute"


@dataclass
class CompileReport:
    """The numba compilations seen by a :func:`watch` block (outermost ones only: a
    kernel's compiled callees are part of its time).

    Attributes
    ----------
    kernels : list of str
        Qualified names of the functions compiled (``module.name``), in order.
    seconds : float
        Wall time spent compiling them.
    """

    kernels: list[str] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def count(self) -> int:
        """How many functions were compiled."""
        return len(self.kernels)


def _function_name(event: Any) -> str:
    dispatcher = event.data.get("dispatcher") if isinstance(event.data, dict) else None
    func = getattr(dispatcher, "py_func", None)
    if func is None:
        return str(dispatcher)
    return f"{func.__module__}.{func.__qualname__}"


class _Tracker:
    """Outermost numba compilations (a kernel compiles its callees inside its own event),
    optionally only those of functions whose qualified name starts with ``prefix``."""

    def __init__(self, prefix: str | None,
                 on_start: Callable[[str], None] | None,
                 on_kernel: Callable[[str, float, CompileReport], None] | None) -> None:
        self.prefix = prefix
        self.on_start = on_start
        self.on_kernel = on_kernel
        self.report = CompileReport()
        self._depth = 0
        self._ours = False
        self._name = ""
        self._t0 = 0.0

    def start(self, event: Any) -> None:
        # numba compiles under its global compiler lock: events do not interleave
        # across threads, and nest only for the callees of the function being compiled.
        self._depth += 1
        if self._depth > 1:
            return
        self._name = _function_name(event)
        self._ours = self.prefix is None or self._name.startswith(self.prefix)
        if self._ours:
            if self.on_start is not None and not self.report.kernels:
                self.on_start(self._name)
            self._t0 = time.perf_counter()

    def end(self, event: Any) -> None:
        self._depth = max(0, self._depth - 1)
        if self._depth or not self._ours:
            return
        elapsed = time.perf_counter() - self._t0
        self.report.kernels.append(self._name)
        self.report.seconds += elapsed
        if self.on_kernel is not None:
            self.on_kernel(self._name, elapsed, self.report)


def _listener(tracker: _Tracker) -> Any:
    from numba.core import event

    class _Listener(event.Listener):
        def on_start(self, ev: Any) -> None:
            tracker.start(ev)

        def on_end(self, ev: Any) -> None:
            tracker.end(ev)

    return _Listener()


@contextlib.contextmanager
def watch(on_start: Callable[[str], None] | None = None,
          on_end: Callable[[CompileReport], None] | None = None,
          *, prefix: str | None = None) -> Iterator[CompileReport]:
    """Watch numba compile inside the block.

    Parameters
    ----------
    on_start : callable, optional
        ``on_start(name)`` once, before the first compilation in the block (``name``:
        the function compiled first). Not called when every kernel loads from the cache.
    on_end : callable, optional
        ``on_end(report)`` when the block ends (also by an exception), if anything was
        compiled in it.
    prefix : str, optional
        Only functions whose qualified name (``module.name``) starts with it count, e.g.
        ``"lbmpc."``; default: all.

    Yields
    ------
    CompileReport
        Filled in as compilations finish.
    """
    from numba.core import event

    tracker = _Tracker(prefix, on_start, None)
    try:
        with event.install_listener("numba:compile", _listener(tracker)):
            yield tracker.report
    finally:
        if on_end is not None and tracker.report.kernels:
            on_end(tracker.report)


_LOGGING: list[Any] = []  # the process-wide listener of log_compilations, once installed


def _log_start(name: str) -> None:
    logger.info("compiling lbmpc's numba kernels, starting with %s: the first run after an "
                "install (or a change of their source) takes %s; they are cached on disk "
                "and later runs load them in well under a second", name, EXPECTED_TIME)


def _log_kernel(name: str, seconds: float, report: CompileReport) -> None:
    logger.info("compiled %s in %.1f s (%d lbmpc kernels, %.1f s so far)", name, seconds,
                report.count, report.seconds)


@contextlib.contextmanager
def logged() -> Iterator[CompileReport]:
    """Log the compilations of lbmpc's kernels inside the block to the ``"lbmpc"`` logger
    (INFO): one record when the first starts, one per kernel with its time.

    Used around the warm-up of the classes that load their kernels when they are built
    (the controller, the dual EKF, the simulator), so that the first run after an install
    says what it is doing; a listener only for the block, nothing installed for the
    process. Loads from numba's cache log nothing.
    """
    from numba.core import event

    tracker = _Tracker("lbmpc.", _log_start, _log_kernel)
    with event.install_listener("numba:compile", _listener(tracker)):
        yield tracker.report

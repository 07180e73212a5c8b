"""Run batches of tasks on Dask distributed, or in this process.

:func:`run_batches` runs ``task(context, batch, cache)`` on every batch of a list,
on a :class:`distributed.LocalCluster` it starts and stops itself, on an existing
Dask cluster, or (``workers=0``) in this process. It

* sends ``context`` (and the task) to each worker process once, inside a
  :class:`distributed.WorkerPlugin`, not with every batch;
* keeps a per-worker ``cache`` dict alive across the batches a worker runs, and
  calls an optional ``warmup(context, cache)`` once per worker before its first
  batch, so that expensive objects (built controllers, compiled kernels) stay warm;
* keeps a bounded number of batches in flight (at most :data:`IN_FLIGHT_PER_THREAD`
  per worker thread) and submits more as they finish;
* hands each batch's results to ``on_result(batch_index, results)`` in the calling
  process, in completion order, and draws a progress bar counted in items;
* records a batch whose task raised, or whose worker died, as a failure and goes on.

It knows nothing about what the tasks compute. In particular it never makes a
result depend on the number of workers or on which worker ran a batch: keeping
results deterministic (seeding from the batch's content, not from the worker or
the cache) is the task's job.

Dask is imported only when a cluster is used, so importing this module is cheap.
"""

from __future__ import annotations

import logging
import os
import re
import signal
import socket
import sys
import threading
import time
import traceback
import uuid
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager, suppress
from dataclasses import dataclass
from itertools import islice
from typing import TYPE_CHECKING, Any
from urllib.parse import urlsplit

from lbmpc._validation import check_positive

if TYPE_CHECKING:
    from distributed import Client, Future

__all__ = [
    "IN_FLIGHT_PER_THREAD",
    "WORKER_ENV",
    "ExecutionReport",
    "ExecutorSettings",
    "SchedulerConnectionError",
    "Task",
    "Warmup",
    "run_batches",
]

#: Environment of the worker processes of the LocalCluster :func:`run_batches` starts:
#: one BLAS / OpenMP thread each (the tasks do small matrix work; more threads only contend).
WORKER_ENV: dict[str, str] = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

#: Batches kept in flight per worker thread (at most; topped up when half have finished).
#: Enough that a worker never waits for a round trip to the calling process between two
#: batches; few enough that Ctrl-C loses little and the scheduler is not flooded.
IN_FLIGHT_PER_THREAD = 4

#: ``task(context, batch, cache) -> results`` (a list, one entry per item of the batch).
Task = Callable[[Any, Any, dict[Any, Any]], Any]
#: ``warmup(context, cache) -> None``, run once per worker process before its first batch.
Warmup = Callable[[Any, dict[Any, Any]], None]

#: Worker preload (source text) of the local cluster: Ctrl-C in a terminal reaches the whole
#: process group; the calling process handles it and stops the workers, which would
#: otherwise each print a KeyboardInterrupt traceback.
_IGNORE_SIGINT = "import signal; signal.signal(signal.SIGINT, signal.SIG_IGN)"

_ADDRESS = re.compile(r"^[a-z][a-z0-9+.-]*://\S+$")
_START_HINT = (
    "start one with `dask scheduler` and at least one worker with `dask worker {address}` "
    "(in an environment where lbmpc is installed), or leave the scheduler unset to run "
    "on a local cluster"
)


class SchedulerConnectionError(ConnectionError):
    """The Dask scheduler given to :func:`run_batches` is unreachable, has no workers or was lost."""


@dataclass(frozen=True)
class ExecutorSettings:
    """Where and how :func:`run_batches` runs the batches.

    Parameters
    ----------
    workers : int or None, default None
        Worker processes of the local cluster, one thread each. ``None``: one per
        core this process may use (``os.sched_getaffinity``); ``0``: no Dask at all,
        run the batches one after the other in this process (for debugging and
        profiling). Capped at the number of batches. Ignored when ``scheduler`` is
        given.
    scheduler : str or None, default None
        Address ``"tcp://HOST:PORT"`` of a running Dask scheduler to use instead of
        starting a local cluster. Its workers need lbmpc (and whatever the task
        imports) installed; the cluster is neither started nor stopped.
    connect_timeout : float, default 10.0
        Seconds to wait for the scheduler to answer and to have at least one worker.
    progress : bool, default True
        Draw a progress bar (done/total items, rate, ETA) on stderr.
    description : str, default "flights"
        Label of the progress bar and prefix of the Dask task names.

    Examples
    --------
    >>> ExecutorSettings(workers=0).workers
    0
    >>> ExecutorSettings(scheduler="localhost:8786")
    Traceback (most recent call last):
    ...
    ValueError: scheduler must be an address like 'tcp://HOST:PORT', got 'localhost:8786'
    """

    workers: int | None = None
    scheduler: str | None = None
    connect_timeout: float = 10.0
    progress: bool = True
    description: str = "flights"

    def __post_init__(self) -> None:
        if self.workers is not None and (
            isinstance(self.workers, bool) or not isinstance(self.workers, int) or self.workers < 0
        ):
            raise ValueError(f"workers must be None or an integer >= 0, got {self.workers!r}")
        if self.scheduler is not None and (
            not isinstance(self.scheduler, str) or not _ADDRESS.match(self.scheduler)
        ):
            raise ValueError(
                f"scheduler must be an address like 'tcp://HOST:PORT', got {self.scheduler!r}"
            )
        check_positive(self.connect_timeout, "connect_timeout")
        if not isinstance(self.progress, bool):
            raise TypeError(f"progress must be a bool, got {type(self.progress).__name__}")
        if not isinstance(self.description, str) or not self.description:
            raise ValueError(f"description must be a non-empty string, got {self.description!r}")


@dataclass(frozen=True)
class ExecutionReport:
    """What :func:`run_batches` did.

    Attributes
    ----------
    n_batches : int
        Batches given.
    n_done : int
        Batches whose results were handed to ``on_result``.
    n_failed : int
        Batches whose task raised or whose worker died (``len(failures)``).
    failures : tuple of (int, str)
        ``(batch index, text)`` of each failed batch, by batch index. The text names
        where the batch ran (worker address and pid) and holds the formatted
        traceback, or Dask's ``KilledWorker`` message if the worker died.
    wall_time_s : float
        Wall time of the call, cluster start and stop included [s].
    workers : int
        Worker processes used: those started, or those of the existing cluster
        when it was connected; 0 when the batches ran in this process or there
        were none.
    cluster_start_s : float, default 0.0
        Part of ``wall_time_s`` spent starting the local cluster: from creating it to
        its workers being up and the client connected [s]. 0.0 when no cluster was
        started (``workers=0``, an existing ``scheduler``, no batches).
    cluster_stop_s : float, default 0.0
        Part of ``wall_time_s`` spent closing the client and stopping that cluster
        [s]; 0.0 when no cluster was started.
    """

    n_batches: int
    n_done: int
    n_failed: int
    failures: tuple[tuple[int, str], ...]
    wall_time_s: float
    workers: int
    cluster_start_s: float = 0.0
    cluster_stop_s: float = 0.0

    @property
    def ok(self) -> bool:
        """True if no batch failed."""
        return self.n_failed == 0


# ----------------------------------------------------------------------------- worker side


class _WorkerState:
    """One run's task, context, warmup and cache, as held by one worker process.

    Pickled once per worker (inside the plugin); the cache and the warmed flag are
    not pickled, so every worker process starts cold.
    """

    def __init__(self, task: Task, context: Any, warmup: Warmup | None) -> None:
        self.task = task
        self.context = context
        self.warmup = warmup
        self.cache: dict[Any, Any] = {}
        self._warmed = False
        self._lock = threading.Lock()

    def __getstate__(self) -> dict[str, Any]:
        return {"task": self.task, "context": self.context, "warmup": self.warmup}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__init__(**state)  # type: ignore[misc]

    def run(self, index: int, batch: Any, where: str) -> tuple[bool, Any]:
        """``(True, results)``, or ``(False, traceback text)`` if warmup or the task raised."""
        try:
            # Workers with several threads share the cache; warm it up only once.
            with self._lock:
                if not self._warmed:
                    if self.warmup is not None:
                        self.warmup(self.context, self.cache)
                    self._warmed = True
            return True, self.task(self.context, batch, self.cache)
        except Exception:
            return False, f"batch {index} failed {where}:\n{traceback.format_exc()}"


def _plugin_class() -> type:
    """The :class:`distributed.WorkerPlugin` holding a :class:`_WorkerState` on a worker.

    Defined on first use so that importing this module does not import distributed;
    it is then a module attribute like any other, which pickle finds by reference.
    """
    cls = globals().get("_BatchPlugin")
    if cls is None:
        from distributed import WorkerPlugin

        class _BatchPlugin(WorkerPlugin):
            """Keeps one run's task, context and per-worker cache on a worker."""

            def __init__(self, state: _WorkerState) -> None:
                self.state = state

            def teardown(self, worker: Any) -> None:
                self.state.cache.clear()

        _BatchPlugin.__qualname__ = "_BatchPlugin"
        globals()["_BatchPlugin"] = cls = _BatchPlugin
    return cls


if not TYPE_CHECKING:

    def __getattr__(name: str) -> Any:
        # Unpickling the plugin on a worker looks the class up by name (PEP 562).
        if name == "_BatchPlugin":
            return _plugin_class()
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


class _Opaque:
    """Wraps a batch so that Dask passes it through untouched.

    Dask scans task arguments for futures and (in older versions) for tuples that look
    like tasks or strings that look like keys; a batch must reach the task as given.
    """

    __slots__ = ("value",)

    def __init__(self, value: Any) -> None:
        self.value = value

    def __getstate__(self) -> tuple[Any]:
        return (self.value,)  # never falsy, so that __setstate__ is called

    def __setstate__(self, state: tuple[Any]) -> None:
        (self.value,) = state


def _run_on_worker(index: int, batch: _Opaque, *, plugin_name: str) -> tuple[bool, Any]:
    """The Dask task: run ``batch`` with the state of the run's plugin on this worker."""
    from distributed import get_worker

    worker = get_worker()
    plugin = worker.plugins.get(plugin_name)
    if plugin is None:
        raise RuntimeError(f"worker {worker.address} does not hold the plugin {plugin_name!r} of this run")
    state: _WorkerState = plugin.state  # type: ignore[attr-defined]
    return state.run(index, batch.value, f"on worker {worker.address} (pid {os.getpid()})")


# ----------------------------------------------------------------------------- calling side


class _Tally:
    """Counts outcomes, calls ``on_result`` and advances the progress bar."""

    def __init__(self, on_result: Callable[[int, Any], None], sizes: Sequence[int], bar: Any) -> None:
        self.on_result = on_result
        self.sizes = sizes
        self.bar = bar
        self.done = 0
        self.failures: list[tuple[int, str]] = []

    def record(self, index: int, ok: bool, payload: Any) -> None:
        if ok:
            self.on_result(index, payload)
            self.done += 1
        else:
            self.failures.append((index, str(payload)))
            self.bar.set_postfix_str(f"{len(self.failures)} failed", refresh=False)
        self.bar.update(self.sizes[index])


def _usable_cores() -> int:
    try:
        return len(os.sched_getaffinity(0)) or 1
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


@contextmanager
def _saved_environ(keys: Sequence[str]) -> Iterator[None]:
    """Restore ``os.environ[keys]`` afterwards: a Nanny sets its workers' variables in its own process."""
    saved = {k: os.environ.get(k) for k in keys}
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


@contextmanager
def _sigint_deferred() -> Iterator[None]:
    """Hold Ctrl-C back while a Dask client or cluster starts or stops; raise it afterwards.

    A KeyboardInterrupt inside their start or close leaves half-built objects whose
    finalizers can hang the interpreter at exit. A second Ctrl-C goes through at once.
    Only acts in the main thread, and only if SIGINT has Python's default handler.
    """
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        yield
        return
    pending = False

    def hold(signum: int, frame: Any) -> None:
        nonlocal pending
        if pending:
            raise KeyboardInterrupt
        pending = True

    signal.signal(signal.SIGINT, hold)
    try:
        yield
    except BaseException as exc:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        if pending and not isinstance(exc, KeyboardInterrupt):
            raise KeyboardInterrupt from exc  # what failed is likely a consequence of Ctrl-C
        raise
    signal.signal(signal.SIGINT, signal.default_int_handler)
    if pending:
        raise KeyboardInterrupt


class _ClusterTimes:
    """How long the local cluster took to start and to stop [s] (0.0: not started)."""

    __slots__ = ("start_s", "stop_s")

    def __init__(self) -> None:
        self.start_s = 0.0
        self.stop_s = 0.0


@contextmanager
def _local_client(n_workers: int, times: _ClusterTimes) -> Iterator[Client]:
    """A client of a fresh LocalCluster of ``n_workers`` single-threaded processes, closed afterwards.

    ``times`` gets the seconds the start (cluster and client) and the stop took.
    """
    import dask
    from distributed import Client, LocalCluster

    t_start = time.perf_counter()
    pre_spawn = {**dask.config.get("distributed.nanny.pre-spawn-environ", {}), **WORKER_ENV}
    preload = [*dask.config.get("distributed.worker.preload", []), _IGNORE_SIGINT]
    with _saved_environ([*pre_spawn, "PYTHONHASHSEED"]):
        cluster = None
        client = None
        try:
            with _sigint_deferred(), dask.config.set({"distributed.nanny.pre-spawn-environ": pre_spawn}):
                cluster = LocalCluster(
                    n_workers=n_workers,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    # No dashboard (no bokeh needed); the scheduler's small HTTP server
                    # (health checks) on a free port of this host, not on :8787.
                    dashboard_address=None,
                    scheduler_kwargs={"dashboard_address": "127.0.0.1:0"},
                    silence_logs=logging.ERROR,
                    env=dict(WORKER_ENV),
                    preload=preload,
                )
                client = Client(cluster, set_as_default=False)
            times.start_s = time.perf_counter() - t_start
            yield client
        finally:
            t_stop = time.perf_counter()
            with _sigint_deferred():
                if client is not None:
                    client.close()
                if cluster is not None:
                    cluster.close()
            times.stop_s = time.perf_counter() - t_stop


def _probe(address: str, timeout: float, deadline: float) -> None:
    """Wait until a TCP connection to ``address`` (tcp:// or tls://) succeeds, or raise.

    Done with plain sockets before making the Dask client: a Ctrl-C while
    ``distributed.Client`` is still trying to connect can hang the interpreter at exit.
    """
    parts = urlsplit(address)
    if parts.scheme not in ("tcp", "tls"):
        return
    try:
        host, port = parts.hostname, parts.port or 8786
    except ValueError as exc:
        raise ValueError(f"scheduler address {address!r} has no valid port") from exc
    while True:
        try:
            wait = max(0.1, min(1.0, deadline - time.monotonic()))
            with socket.create_connection((host, port), timeout=wait):
                return
        except OSError as exc:
            if time.monotonic() >= deadline:
                raise SchedulerConnectionError(
                    f"cannot reach the Dask scheduler at {address} within {timeout:g} s "
                    f"({exc.strerror or exc}); {_START_HINT.format(address=address)}"
                ) from exc
            time.sleep(min(0.2, max(0.0, deadline - time.monotonic())))


@contextmanager
def _remote_client(address: str, timeout: float, deadline: float) -> Iterator[Client]:
    """A client of the scheduler at ``address``, with a worker by ``deadline``; closed afterwards."""
    from distributed import Client

    hint = _START_HINT.format(address=address)
    client = None
    try:
        with _sigint_deferred():
            try:
                client = Client(address, timeout=max(1.0, deadline - time.monotonic()),
                                set_as_default=False)
            except OSError as exc:  # includes TimeoutError
                raise SchedulerConnectionError(
                    f"cannot reach the Dask scheduler at {address} within {timeout:g} s ({exc}); {hint}"
                ) from exc
            try:
                client.wait_for_workers(1, timeout=max(1.0, deadline - time.monotonic()))
            except TimeoutError as exc:
                raise SchedulerConnectionError(
                    f"the Dask scheduler at {address} has no workers after {timeout:g} s; start some "
                    f"with `dask worker {address}` in an environment where lbmpc is installed"
                ) from exc
        yield client
    finally:
        if client is not None:
            with _sigint_deferred():
                client.close()


def _future_outcome(fut: Future, result: Any, index: int) -> tuple[bool, Any]:
    """``(True, results)`` or ``(False, text)`` of a finished, erred or cancelled future.

    ``result`` is what ``as_completed(with_results=True, raise_errors=False)`` gave.
    """
    if fut.status == "finished":
        return result
    if fut.status == "error":
        _typ, exc, tb = result
        text = "".join(traceback.format_exception(type(exc), exc, tb))
        return False, f"batch {index} failed in Dask:\n{text}"
    return False, f"batch {index} was {fut.status} by Dask"


def _run_on_dask(
    state: _WorkerState,
    batches: Sequence[Any],
    tally: _Tally,
    settings: ExecutorSettings,
    times: _ClusterTimes,
) -> int:
    """Run every batch on Dask; return the number of workers used (``times``: the local cluster's)."""
    deadline = time.monotonic() + settings.connect_timeout
    if settings.scheduler is not None:  # fail fast, before importing distributed
        _probe(settings.scheduler, settings.connect_timeout, deadline)
    from distributed import as_completed
    from distributed.protocol.pickle import dumps

    try:
        dumps(state)
    except Exception as exc:
        raise TypeError(
            "task, warmup and context must be picklable to run on Dask workers "
            f"(use workers=0 to run in this process): {exc}"
        ) from exc

    if settings.scheduler is not None:
        connection = _remote_client(settings.scheduler, settings.connect_timeout, deadline)
    else:
        requested = settings.workers if settings.workers is not None else _usable_cores()
        connection = _local_client(min(requested, len(batches)), times)
    with connection as client:
        where = settings.scheduler or str(getattr(client.scheduler, "address", "the local cluster"))
        nthreads = client.nthreads()
        n_workers = len(nthreads)
        slots = IN_FLIGHT_PER_THREAD * max(1, sum(nthreads.values()))
        label = re.sub(r"[^A-Za-z0-9_]+", "_", settings.description)
        name = f"lbmpc-{label}-{uuid.uuid4().hex[:12]}"
        try:
            client.register_plugin(_plugin_class()(state), name=name)
        except Exception as exc:
            raise RuntimeError(
                f"the Dask workers at {where} could not load this run's task and context "
                f"({type(exc).__name__}: {exc}); they need lbmpc and the task's module installed"
            ) from exc
        pending: dict[Future, int] = {}
        todo = iter(range(len(batches)))
        finished = as_completed(loop=client.loop, with_results=True, raise_errors=False)

        def refill() -> None:
            # One client.map per refill: each submission costs the scheduler a few ms,
            # so top up by half the slots at a time rather than one batch at a time.
            indices = list(islice(todo, slots - len(pending)))
            if indices:
                futures = client.map(_run_on_worker, indices, [_Opaque(batches[i]) for i in indices],
                                     plugin_name=name, key=[f"{name}-{i}" for i in indices],
                                     pure=False)
                pending.update(zip(futures, indices, strict=True))
                finished.update(futures)

        try:
            refill()
            for fut, result in finished:
                index = pending.pop(fut)
                outcome = _future_outcome(fut, result, index)
                cancelled = fut.status == "cancelled"
                fut.release()
                if cancelled and client.status != "running":
                    raise SchedulerConnectionError(
                        f"lost the connection to the Dask scheduler at {where} (client {client.status}) "
                        f"with {len(pending) + 1} batches in flight; the results handed to on_result "
                        "so far are complete"
                    )
                if len(pending) <= slots // 2:
                    refill()  # before on_result, to keep the workers busy while it runs
                tally.record(index, *outcome)
        finally:
            with _sigint_deferred(), suppress(Exception):  # best effort: the cluster may be gone
                if pending and client.status == "running":
                    client.cancel(list(pending), force=True)
                if settings.scheduler is not None and client.status == "running":
                    # Free the context and caches on a cluster that outlives this call.
                    client.unregister_worker_plugin(name)
    return n_workers


def run_batches(
    task: Task,
    context: Any,
    batches: Sequence[Any],
    *,
    on_result: Callable[[int, Any], None],
    settings: ExecutorSettings | None = None,
    items_per_batch: Callable[[Any], int] | None = None,
    warmup: Warmup | None = None,
) -> ExecutionReport:
    """Run ``task(context, batch, cache)`` on every batch; hand each batch's results back as it finishes.

    Parameters
    ----------
    task : callable(context, batch, cache) -> list
        The work, run on a worker process; best a top-level function of an installed
        module (the workers then import it by name), in any case picklable (with
        cloudpickle), as must be its batches and results. ``cache`` is a dict
        private to the worker process that persists across the batches it runs
        during this call (keep expensive objects there); ``context`` must be treated
        as read-only. The task decides what its results are: they must not depend
        on the worker or on what the cache happens to hold.
    context : object
        Data every batch needs (e.g. the campaign spec). Sent to each worker once.
        With ``workers=0`` the task gets this very object (not a copy).
    batches : sequence
        The batches; a batch's index in this sequence identifies it in
        ``on_result`` and in the failures.
    on_result : callable(batch_index, results)
        Called in the calling process with the task's return value as each batch
        finishes, in completion order (not index order), exactly once per batch
        that did not fail. An exception it raises stops the run (after closing the
        cluster) and propagates.
    settings : ExecutorSettings, optional
        Where to run (default: a local cluster with one worker per usable core) and
        whether to draw a progress bar.
    items_per_batch : callable(batch) -> int, optional
        Size of a batch in the progress bar's unit (default ``len(batch)``).
    warmup : callable(context, cache), optional
        Run once per worker process, just before its first batch (e.g. to build the
        controllers). If it raises, that batch fails with its traceback and the
        worker tries again before its next batch.

    Returns
    -------
    ExecutionReport
        Counts of done and failed batches, the failures' tracebacks, wall time (and the
        local cluster's start and stop times).

    Raises
    ------
    SchedulerConnectionError
        If ``settings.scheduler`` cannot be reached or has no worker within
        ``settings.connect_timeout`` s, or the connection is lost during the run.
    TypeError
        If the task, warmup or context cannot be pickled for the workers.
    KeyboardInterrupt
        On Ctrl-C: the batches in flight are cancelled, the local cluster is
        stopped, and the interrupt propagates. Results already handed to
        ``on_result`` are the caller's to keep.

    Notes
    -----
    A failed batch (its task raised, or its worker died and Dask gave up after
    ``distributed.scheduler.allowed-failures`` retries) does not stop the others;
    it is listed in :attr:`ExecutionReport.failures`.

    The local cluster's scheduler runs in threads of the calling process and costs
    it a few milliseconds of CPU per batch (about 5-9 ms of wall time per trivial
    batch on a 2-core machine): give each batch at least ~0.5 s of work. Its workers
    are spawned processes, which import the main module: a script that calls this
    function must do so under ``if __name__ == "__main__":``. They ignore SIGINT
    (Ctrl-C in a terminal reaches them too; the calling process stops them). A
    Ctrl-C while the cluster starts or stops takes effect once that step is over;
    a second one goes through at once.

    Examples
    --------
    >>> def square_all(scale, batch, cache):
    ...     cache["batches"] = cache.get("batches", 0) + 1
    ...     return [scale * x * x for x in batch]
    >>> got = {}
    >>> report = run_batches(square_all, 10, [[1, 2], [3]], on_result=got.__setitem__,
    ...                      settings=ExecutorSettings(workers=0, progress=False))
    >>> got, report.n_done, report.n_failed
    ({0: [10, 40], 1: [90]}, 2, 0)
    """
    settings = ExecutorSettings() if settings is None else settings
    if not isinstance(settings, ExecutorSettings):
        raise TypeError(f"settings must be an ExecutorSettings, got {type(settings).__name__}")
    required: dict[str, object] = {"task": task, "on_result": on_result}
    optional: dict[str, object] = {"warmup": warmup, "items_per_batch": items_per_batch}
    for arg, value in required.items():
        if not callable(value):
            raise TypeError(f"{arg} must be callable, got {type(value).__name__}")
    for arg, value in optional.items():
        if value is not None and not callable(value):
            raise TypeError(f"{arg} must be callable or None, got {type(value).__name__}")
    batches = list(batches)
    size = items_per_batch if items_per_batch is not None else len
    sizes = [int(size(b)) for b in batches]
    if any(s < 0 for s in sizes):
        raise ValueError("items_per_batch must return counts >= 0")

    from tqdm import tqdm

    t0 = time.perf_counter()
    bar = tqdm(total=sum(sizes), desc=settings.description, file=sys.stderr,
               disable=not settings.progress, dynamic_ncols=True)
    tally = _Tally(on_result, sizes, bar)
    state = _WorkerState(task, context, warmup)
    workers = 0
    times = _ClusterTimes()
    try:
        if not batches:
            pass
        elif settings.workers == 0 and settings.scheduler is None:
            where = f"in the calling process (pid {os.getpid()})"
            for index, batch in enumerate(batches):
                tally.record(index, *state.run(index, batch, where))
        else:
            workers = _run_on_dask(state, batches, tally, settings, times)
    finally:
        bar.close()
    failures = tuple(sorted(tally.failures))
    return ExecutionReport(
        n_batches=len(batches),
        n_done=tally.done,
        n_failed=len(failures),
        failures=failures,
        wall_time_s=time.perf_counter() - t0,
        workers=workers,
        cluster_start_s=times.start_s,
        cluster_stop_s=times.stop_s,
    )

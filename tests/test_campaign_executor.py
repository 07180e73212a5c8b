"""lbmpc.campaign.executor: batches on Dask (local and existing clusters) and in-process."""

import logging
import os
import socket
import subprocess
import sys
import threading
import time

import numpy as np
import psutil
import pytest

from lbmpc.campaign.executor import ExecutorSettings, SchedulerConnectionError, run_batches

# ----------------------------------------------------------------------------- tasks
# Top-level so that the workers import them from this module by name.


def noisy_square(seed, batch, cache):
    """Deterministic in (seed, item) whatever the worker."""
    return [(x, float(np.random.default_rng([seed, x]).normal() * x * x)) for x in batch]


def count_calls(context, batch, cache):
    cache["calls"] = cache.get("calls", 0) + 1
    return [(os.getpid(), cache["calls"], cache.get("warmups", 0), context.unpickled_here(), x)
            for x in batch]


def warm(context, cache):
    cache["warmups"] = cache.get("warmups", 0) + 1


def fail_on_three(context, batch, cache):
    if 3 in batch:
        raise ValueError(f"bad item 3 in {batch}")
    return list(batch)


def die_on_minus_one(context, batch, cache):
    if batch == [-1]:
        time.sleep(0.5)  # let the other batches finish first
        os._exit(1)
    return list(batch)


def echo(context, batch, cache):
    return [batch]


def sleepy(context, batch, cache):
    time.sleep(0.05)
    return list(batch)


#: How many times a CountedContext was unpickled in this process (a worker's, in the tests).
_UNPICKLED = {"n": 0}


class CountedContext:
    """A context that counts how often it is unpickled in the process that unpickles it."""

    def __init__(self, payload):
        self.payload = payload

    def __setstate__(self, state):
        self.__dict__.update(state)
        _UNPICKLED["n"] += 1

    def unpickled_here(self):
        return _UNPICKLED["n"]


# ----------------------------------------------------------------------------- fixtures


@pytest.fixture(scope="module")
def cluster():
    """An existing 2-worker cluster for ``scheduler=`` runs; a worker death fails its task at once."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, silence_logs=logging.ERROR,
                      scheduler_kwargs={"allowed_failures": 0, "dashboard_address": "127.0.0.1:0"}) as c:
        yield c


def on_cluster(cluster, **kw):
    return ExecutorSettings(scheduler=cluster.scheduler_address, progress=False, **kw)


class Collector:
    """An on_result that records every call."""

    def __init__(self):
        self.calls = []

    def __call__(self, index, results):
        self.calls.append((index, results))

    def by_index(self):
        return dict(self.calls)


def new_children(before):
    """Child processes started since ``before`` that are still running."""
    deadline = time.monotonic() + 5.0
    while True:
        alive = [p for p in psutil.Process().children(recursive=True)
                 if p.pid not in before and p.is_running() and p.status() != psutil.STATUS_ZOMBIE
                 and "resource_tracker" not in " ".join(p.cmdline())]
        if not alive or time.monotonic() > deadline:
            return alive
        time.sleep(0.1)


# ----------------------------------------------------------------------------- in this process


def test_in_process_runs_in_order_with_warmup_cache_and_failures():
    got = Collector()
    ctx = CountedContext("x")
    report = run_batches(count_calls, ctx, [[0, 1], [2], [3, 4]], on_result=got, warmup=warm,
                         settings=ExecutorSettings(workers=0, progress=False))
    assert [i for i, _ in got.calls] == [0, 1, 2]
    rows = [r for _, res in got.calls for r in res]
    assert {r[0] for r in rows} == {os.getpid()}
    assert [r[1] for r in rows] == [1, 1, 2, 3, 3]  # cache persists across batches
    assert {r[2] for r in rows} == {1}  # warmup ran once
    assert report.n_done == 3 and report.ok and report.workers == 0

    got = Collector()
    report = run_batches(fail_on_three, None, [[1], [2, 3], [4]], on_result=got,
                         settings=ExecutorSettings(workers=0, progress=False))
    assert got.by_index() == {0: [1], 2: [4]}
    assert report.n_failed == 1 and [i for i, _ in report.failures] == [1]
    text = report.failures[0][1]
    assert "in the calling process" in text and "ValueError: bad item 3 in [2, 3]" in text


def test_no_batches_starts_nothing():
    t0 = time.perf_counter()
    report = run_batches(noisy_square, 0, [], on_result=Collector(),
                         settings=ExecutorSettings(workers=4, progress=False))
    assert time.perf_counter() - t0 < 1.0
    assert (report.n_batches, report.n_done, report.workers) == (0, 0, 0)


def test_settings_are_checked():
    for bad, match in [({"workers": -1}, "workers"), ({"workers": True}, "workers"),
                       ({"workers": 1.5}, "workers"), ({"scheduler": "localhost:8786"}, "tcp://HOST:PORT"),
                       ({"connect_timeout": 0.0}, "connect_timeout"), ({"description": ""}, "description")]:
        with pytest.raises(ValueError, match=match):
            ExecutorSettings(**bad)
    with pytest.raises(TypeError, match="on_result"):
        run_batches(noisy_square, 0, [[1]], on_result=None, settings=ExecutorSettings(workers=0))
    with pytest.raises(TypeError, match="settings"):
        run_batches(noisy_square, 0, [[1]], on_result=Collector(), settings={"workers": 0})


def test_import_is_cheap():
    code = ("import sys, lbmpc.campaign.executor, lbmpc.campaign.store; "
            "print(sorted(m for m in ('dask', 'distributed', 'tqdm') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


# ----------------------------------------------------------------------------- own LocalCluster


def test_local_cluster_matches_in_process_and_cleans_up(capsys):
    batches = [list(range(i, i + 1 + i % 3)) for i in range(0, 24, 2)]
    serial = Collector()
    run_batches(noisy_square, 7, batches, on_result=serial,
                settings=ExecutorSettings(workers=0, progress=False))
    env_before = {k: os.environ.get(k) for k in ("OMP_NUM_THREADS", "PYTHONHASHSEED")}
    before = {p.pid for p in psutil.Process().children(recursive=True)}

    parallel = Collector()
    report = run_batches(noisy_square, 7, batches, on_result=parallel,
                         settings=ExecutorSettings(workers=2, description="squares"))
    assert report.workers == 2 and report.n_done == len(batches) and report.ok
    # The cluster's start and stop are timed, and are parts of the call's wall time.
    assert report.cluster_start_s > 0.0 and report.cluster_stop_s > 0.0
    assert report.cluster_start_s + report.cluster_stop_s < report.wall_time_s
    assert sorted(i for i, _ in parallel.calls) == list(range(len(batches)))  # each batch exactly once
    assert parallel.by_index() == serial.by_index()
    n_items = sum(map(len, batches))
    assert f"{n_items}/{n_items}" in capsys.readouterr().err  # progress bar counts items
    assert new_children(before) == []
    assert {k: os.environ.get(k) for k in env_before} == env_before


def test_keyboard_interrupt_cancels_and_stops_the_cluster():
    before = {p.pid for p in psutil.Process().children(recursive=True)}
    seen = []

    def interrupt(index, results):
        seen.append(index)
        raise KeyboardInterrupt

    t0 = time.perf_counter()
    with pytest.raises(KeyboardInterrupt):
        run_batches(sleepy, None, [[i] for i in range(200)], on_result=interrupt,
                    settings=ExecutorSettings(workers=2, progress=False))
    assert len(seen) == 1
    assert time.perf_counter() - t0 < 15  # nowhere near the 10 s the 200 batches would take
    assert new_children(before) == []


# ----------------------------------------------------------------------------- existing cluster


def test_existing_cluster_keeps_a_warm_cache_per_worker(cluster):
    got = Collector()
    ctx = CountedContext(b"x" * 200_000)
    report = run_batches(count_calls, ctx, [[i] for i in range(16)], on_result=got, warmup=warm,
                         settings=on_cluster(cluster))
    assert report.workers == 2 and report.n_done == 16
    rows = [r for _, res in got.calls for r in res]
    by_pid = {}
    for pid, calls, warmups, unpickled, _ in rows:
        by_pid.setdefault(pid, []).append(calls)
        assert warmups == 1  # warmup once per worker, before its first batch
        assert unpickled == 1  # the context reached each worker once, not with every batch
    assert os.getpid() not in by_pid
    for calls in by_pid.values():  # the cache lived across the batches of each worker
        assert sorted(calls) == list(range(1, len(calls) + 1))
    assert max(len(c) for c in by_pid.values()) > 1

    from distributed import Client

    with Client(cluster.scheduler_address, set_as_default=False) as client:
        plugins = client.run(lambda dask_worker: list(dask_worker.plugins))
    assert not any(name.startswith("lbmpc-") for names in plugins.values() for name in names)


def test_cluster_times_are_zero_when_no_cluster_is_started(cluster):
    in_process = run_batches(noisy_square, 0, [[1], [2]], on_result=Collector(),
                             settings=ExecutorSettings(workers=0, progress=False))
    existing = run_batches(noisy_square, 0, [[1], [2]], on_result=Collector(), settings=on_cluster(cluster))
    none = run_batches(noisy_square, 0, [], on_result=Collector(),
                       settings=ExecutorSettings(workers=2, progress=False))
    for report in (in_process, existing, none):
        assert (report.cluster_start_s, report.cluster_stop_s) == (0.0, 0.0)
    assert existing.workers == 2 and existing.n_done == 2


def test_existing_cluster_reports_a_raising_batch_and_goes_on(cluster):
    got = Collector()
    report = run_batches(fail_on_three, None, [[i] for i in range(8)], on_result=got,
                         settings=on_cluster(cluster))
    assert report.n_done == 7 and report.n_failed == 1
    assert sorted(got.by_index()) == [0, 1, 2, 4, 5, 6, 7]
    index, text = report.failures[0]
    assert index == 3 and "ValueError: bad item 3 in [3]" in text and "on worker tcp://" in text


def test_existing_cluster_reports_a_dead_worker(cluster):
    got = Collector()
    batches = [[0], [1], [2], [3], [-1]]
    report = run_batches(die_on_minus_one, None, batches, on_result=got, settings=on_cluster(cluster))
    assert got.by_index() == {0: [0], 1: [1], 2: [2], 3: [3]}
    assert [i for i, _ in report.failures] == [4]
    assert "KilledWorker" in report.failures[0][1]


def test_batches_reach_the_task_as_given(cluster):
    batches = [(len, "abc"), "lbmpc-flights-0", [], None, {"draw_id": 3}]
    got = Collector()
    report = run_batches(echo, None, batches, on_result=got, items_per_batch=lambda b: 1,
                         settings=on_cluster(cluster))
    assert report.n_done == len(batches)
    assert got.by_index() == {i: [b] for i, b in enumerate(batches)}


def test_an_error_in_on_result_propagates(cluster):
    def broken(index, results):
        raise RuntimeError("disk full")

    with pytest.raises(RuntimeError, match="disk full"):
        run_batches(sleepy, None, [[i] for i in range(20)], on_result=broken, settings=on_cluster(cluster))
    report = run_batches(sleepy, None, [[1]], on_result=Collector(), settings=on_cluster(cluster))
    assert report.n_done == 1  # the cluster is still fine


def test_keyboard_interrupt_leaves_an_existing_cluster_idle(cluster):
    def interrupt(index, results):
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run_batches(sleepy, None, [[i] for i in range(100)], on_result=interrupt,
                    settings=on_cluster(cluster))
    from distributed import Client

    with Client(cluster.scheduler_address, set_as_default=False) as client:
        deadline = time.monotonic() + 5
        while any(client.processing().values()) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert not any(client.processing().values())  # what was in flight was cancelled
        plugins = client.run(lambda dask_worker: list(dask_worker.plugins))
    assert not any(name.startswith("lbmpc-") for names in plugins.values() for name in names)


def test_unpicklable_context_is_a_clear_error(cluster):
    with pytest.raises(TypeError, match=r"picklable.*workers=0"):
        run_batches(noisy_square, threading.Lock(), [[1]], on_result=Collector(),
                    settings=on_cluster(cluster))


def test_scheduler_without_workers_is_a_connection_error():
    from distributed import LocalCluster

    with LocalCluster(n_workers=0, processes=False, protocol="tcp://", host="127.0.0.1",
                      dashboard_address=None, scheduler_kwargs={"dashboard_address": "127.0.0.1:0"}
                      ) as empty, pytest.raises(SchedulerConnectionError,
                                                match=r"has no workers after 1 s.*dask worker tcp://"):
        run_batches(noisy_square, 0, [[1]], on_result=Collector(),
                    settings=ExecutorSettings(scheduler=empty.scheduler_address, connect_timeout=1.0,
                                              progress=False))


def test_unreachable_scheduler_is_a_connection_error():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    t0 = time.perf_counter()
    with pytest.raises(ConnectionError) as info:
        run_batches(noisy_square, 0, [[1]], on_result=Collector(),
                    settings=ExecutorSettings(scheduler=address, connect_timeout=2.0, progress=False))
    assert time.perf_counter() - t0 < 2.0 + 3.0
    assert isinstance(info.value, SchedulerConnectionError)
    message = str(info.value)
    assert address in message and "dask scheduler" in message and f"dask worker {address}" in message

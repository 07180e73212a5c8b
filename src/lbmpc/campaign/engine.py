"""Run, resume and replay campaigns: draws → batches → Dask → SQLite.

:func:`run_campaign` creates the campaign's folder (the store, the spec as TOML-like
JSON), splits the draws into batches of ``batch_size`` draws, each flown by every
controller of the spec (paired), and runs them with
:func:`lbmpc.campaign.executor.run_batches`; every finished batch is written to the
store in one transaction as it arrives. :func:`resume_campaign` flies only the
(draw, controller) pairs the store does not have. :func:`replay` re-flies one pair in
this process, bit-identically (checked against the stored row), and can keep its
trajectory.

Workers keep one built controller per label in their cache and reset it for every
flight (a reset controller flies exactly as a new one: tested), so the ~1 s of
building a controller is paid once per worker, not per flight.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from lbmpc.campaign.draws import Draw, make_draw
from lbmpc.campaign.executor import ExecutionReport, ExecutorSettings, run_batches
from lbmpc.campaign.flight import DRAW_COLUMNS, RESULT_COLUMNS, TIMING_COLUMNS, FlightRecord, fly
from lbmpc.campaign.spec import CampaignSpec
from lbmpc.campaign.store import STORE_FILENAME, CampaignStore

__all__ = [
    "CampaignRun",
    "build_controller",
    "check_campaign_folder",
    "fly_batch",
    "open_campaign",
    "replay",
    "resume_campaign",
    "run_campaign",
    "trajectory_path",
]

#: Folder of the per-flight NPZ files inside a campaign folder.
TRAJECTORY_DIR = "trajectories"
#: Folder of ``lbmpc campaign replay``'s default outputs inside a campaign folder.
REPLAY_DIR = "replay"


@dataclass(frozen=True)
class CampaignRun:
    """What a run or resume did.

    Attributes
    ----------
    folder : Path
    n_flights : int
        (draw, controller) pairs of the campaign.
    n_done_before : int
        Pairs already in the store when it started (resume).
    n_done : int
        Pairs in the store when it ended.
    execution : ExecutionReport
    """

    folder: Path
    n_flights: int
    n_done_before: int
    n_done: int
    execution: ExecutionReport

    @property
    def complete(self) -> bool:
        """Every pair is stored."""
        return self.n_done == self.n_flights


# ----------------------------------------------------------------------------- workers


def build_controller(spec: CampaignSpec, label: str) -> Any:
    """The controller of ``label`` (its kind and options)."""
    from lbmpc.quadrotor import make_controller

    c = spec.controller(label)
    return make_controller(c.kind, **c.options)


def check_controllers(spec: CampaignSpec) -> None:
    """Build every controller of ``spec`` once: a bad option value (``preset = "bogus"``,
    ``horizon = -3``) is a :class:`~lbmpc.quadrotor.config.ConfigError` naming its TOML key here,
    before a store exists or a worker starts, instead of a failure in every batch."""
    from lbmpc.quadrotor.config import ConfigError

    for c in spec.controllers:
        try:
            build_controller(spec, c.label)
        except Exception as exc:  # whatever the factory refuses, named by its key
            raise ConfigError(f"{spec.source or 'campaign'}: controllers.{c.label}: "
                              f"{type(exc).__name__}: {exc}") from exc


def _controller(spec: CampaignSpec, label: str, cache: dict[Any, Any]) -> Any:
    key = ("controller", label)
    if key not in cache:
        cache[key] = build_controller(spec, label)
    return cache[key]


def _warmup(context: tuple[CampaignSpec, str | None], cache: dict[Any, Any]) -> None:
    spec, _ = context
    for label in spec.labels:
        _controller(spec, label, cache)


def trajectory_path(folder: str | Path, draw_id: int, label: str) -> Path:
    """Where the NPZ of a flight lives (``trajectories/draw_000042_lbmpc.npz``)."""
    return Path(folder) / TRAJECTORY_DIR / f"draw_{draw_id:06d}_{label}.npz"


def _save_npz(path: Path, arrays: dict[str, np.ndarray], row: dict[str, Any]) -> None:
    """Write atomically (:func:`lbmpc.outputs.atomic_open`)."""
    import json

    from lbmpc.outputs import atomic_open

    payload: dict[str, Any] = dict(arrays)
    payload["metrics_json"] = np.array(json.dumps(row))
    with atomic_open(path, "wb") as fh:
        np.savez_compressed(fh, **payload)


def fly_batch(context: tuple[CampaignSpec, str | None], batch: Sequence[tuple[int, tuple[str, ...]]],
              cache: dict[Any, Any]) -> list[dict[str, Any]]:
    """The task of a worker: fly each ``(draw_id, labels)`` of the batch.

    Returns one ``{"draw": row, "results": [row, ...]}`` per draw. Deterministic: a
    flight depends only on the spec, the draw and the label.
    """
    spec, folder = context
    out = []
    for draw_id, labels in batch:
        draw = make_draw(spec, draw_id)
        results = []
        for label in labels:
            rec = fly(draw, _controller(spec, label, cache), label,
                      keep_arrays=spec.save_trajectories)
            if spec.save_trajectories and folder is not None and rec.arrays is not None:
                _save_npz(trajectory_path(folder, draw_id, label), rec.arrays, rec.row)
            results.append(rec.row)
        out.append({"draw": draw.to_row(), "results": results})
    return out


# ----------------------------------------------------------------------------- runs


def open_campaign(folder: str | Path) -> tuple[CampaignStore, CampaignSpec]:
    """The store of a campaign folder and its spec."""
    store = CampaignStore.open(folder)
    return store, CampaignSpec.from_json(store.spec_json, source=str(Path(folder) / STORE_FILENAME))


def _batches(spec: CampaignSpec, done: set[tuple[int, str]]) -> list[list[tuple[int, tuple[str, ...]]]]:
    todo = []
    for d in range(spec.draws):
        labels = tuple(lab for lab in spec.labels if (d, lab) not in done)
        if labels:
            todo.append((d, labels))
    size = spec.batch_size
    return [todo[i : i + size] for i in range(0, len(todo), size)]


def _execute(store: CampaignStore, spec: CampaignSpec, settings: ExecutorSettings,
             on_batch: Callable[[int], None] | None) -> tuple[int, ExecutionReport]:
    done = store.done()
    before = len(done)
    batches = _batches(spec, done)

    def write(_index: int, payload: list[dict[str, Any]]) -> None:
        store.write([p["draw"] for p in payload], [r for p in payload for r in p["results"]])
        if on_batch is not None:
            on_batch(sum(len(p["results"]) for p in payload))

    report = run_batches(fly_batch, (spec, str(store.folder)), batches, on_result=write,
                         settings=settings, items_per_batch=lambda b: sum(len(x[1]) for x in b),
                         warmup=_warmup)
    return before, report


def check_campaign_folder(spec: CampaignSpec, folder: str | Path, *,
                          overwrite: bool = False) -> Path:
    """Check that ``folder`` can take the campaign ``spec`` (nothing is changed); return it.

    Raises
    ------
    NotADirectoryError
        If ``folder`` is a file.
    FileExistsError
        If it holds a campaign and ``overwrite`` is false: this one (resume it) or another.
    """
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise NotADirectoryError(f"the campaign folder {folder} is a file: choose another --out")
    if (folder / STORE_FILENAME).exists() and not overwrite:
        try:
            with CampaignStore.open(folder) as old:
                same = old.spec_hash == spec.digest
                n_old = len(old.done())
        except Exception:  # an unreadable store counts as another campaign
            same, n_old = False, -1
        if same:
            raise FileExistsError(
                f"{folder} already holds this campaign ({n_old} of "
                f"{spec.draws * len(spec.labels)} flights stored): run `lbmpc campaign resume "
                f"{folder}` to finish it, or pass --overwrite to start again")
        raise FileExistsError(f"{folder} holds another campaign: choose another --out or pass "
                              "--overwrite to replace it")
    return folder


def _remove_reports(folder: Path) -> None:
    """Remove the report of a campaign folder (``report.md``, ``report.html``,
    ``summary.json``, its figures), before the store changes: a report never describes
    another store than the one beside it."""
    from lbmpc.campaign.report import REPORT_FILES

    for name in REPORT_FILES:
        (folder / name).unlink(missing_ok=True)


def run_campaign(spec: CampaignSpec, folder: str | Path, *,
                 settings: ExecutorSettings | None = None, overwrite: bool = False,
                 command: str = "", on_batch: Callable[[int], None] | None = None) -> CampaignRun:
    """Fly every draw of ``spec`` with every controller; results in ``folder``.

    Parameters
    ----------
    spec : CampaignSpec
    folder : path
        The campaign folder (created). One that already holds a campaign is refused
        (FileExistsError) unless ``overwrite``; with the same spec, resume it instead.
    settings : ExecutorSettings, optional
        Where to run (default: a local Dask cluster, one worker per core).
    overwrite : bool
        Replace a campaign already in ``folder``: once every controller is built, its
        report (first), trajectories and replays are removed, then its store replaced,
        so that no report is ever beside a store it does not describe.
    command : str
        The command line, kept in the store's meta.
    on_batch : callable(n_flights), optional
        Called after each batch is stored.

    Returns
    -------
    CampaignRun

    Raises
    ------
    KeyboardInterrupt
        On Ctrl-C; what finished is stored, ``resume_campaign`` completes the rest.
    """
    folder = check_campaign_folder(spec, folder, overwrite=overwrite)
    settings = settings or ExecutorSettings()
    # Every controller is built before anything in the folder changes: one that cannot
    # be (an exact terminal set that is empty) leaves an old campaign as it was, not its
    # store without the trajectories --overwrite would have removed.
    check_controllers(spec)
    if overwrite and folder.is_dir():
        import shutil

        _remove_reports(folder)  # first: the old report never sits beside the new store
        for sub in (TRAJECTORY_DIR, REPLAY_DIR):
            if (folder / sub).is_dir():
                shutil.rmtree(folder / sub)
    from lbmpc import __version__

    meta = {"lbmpc_version": __version__, "created": _dt.datetime.now(_dt.UTC).isoformat(),
            "command": command, "source": spec.source}
    created = not folder.exists()  # made by this run: removed again if nothing is flown
    store = CampaignStore.create(folder, spec_json=spec.to_json(), spec_hash=spec.digest,
                                 meta=meta, draw_columns=DRAW_COLUMNS,
                                 result_columns=RESULT_COLUMNS, overwrite=overwrite)
    try:
        before, report = _execute(store, spec, settings, on_batch)
        n_done = len(store.done())
    except Exception:
        # Nothing flown (e.g. the scheduler is unreachable): leave no store behind, so
        # that the same command can simply be run again. Ctrl-C keeps it (resume).
        empty = not store.closed and not store.done()
        store.close()
        if empty:
            for suffix in ("", "-wal", "-shm", "-journal"):
                (folder / (STORE_FILENAME + suffix)).unlink(missing_ok=True)
            if created:
                with contextlib.suppress(OSError):  # only if empty: rmdir refuses otherwise
                    folder.rmdir()
        raise
    finally:
        store.close()
    return CampaignRun(folder, spec.draws * len(spec.labels), before, n_done, report)


def resume_campaign(folder: str | Path, *, settings: ExecutorSettings | None = None,
                    spec: CampaignSpec | None = None,
                    on_batch: Callable[[int], None] | None = None) -> CampaignRun:
    """Fly what a campaign folder does not have yet (never repeats a stored flight).

    ``spec`` (e.g. the config file given again) must be the folder's own: a different
    one is refused (ValueError), since its draws would not be the stored ones. A report
    of the campaign as it was (``lbmpc campaign report`` of an unfinished campaign) is
    removed before new flights are stored: it would describe fewer flights than the
    store holds.
    """
    folder = Path(folder)
    store, stored = open_campaign(folder)
    try:
        if spec is not None and spec.digest != stored.digest:
            raise ValueError(f"the spec given differs from the one of {folder} (a resumed "
                             "campaign must fly the same draws; one started with --quick "
                             "keeps only its quick draws: resume it without --config); start "
                             "a new campaign instead")
        if len(store.done()) < stored.draws * len(stored.labels):
            _remove_reports(folder)
        before, report = _execute(store, stored, settings or ExecutorSettings(), on_batch)
        n_done = len(store.done())
    finally:
        store.close()
    return CampaignRun(folder, stored.draws * len(stored.labels), before, n_done, report)


def replay(folder: str | Path, draw_id: int, label: str) -> tuple[Draw, FlightRecord, dict[str, Any] | None]:
    """Fly one stored flight again, in this process, with its trajectory.

    Returns the draw, the new record (with arrays) and the stored row (None if that
    flight is not stored yet). The deterministic columns of the two rows are equal
    (:data:`lbmpc.campaign.flight.TIMING_COLUMNS` are measurements and differ);
    :func:`replay_mismatch` says which differ, if any.
    """
    store, spec = open_campaign(folder)
    try:
        spec.controller(label)  # KeyError naming the labels
        if not 0 <= int(draw_id) < spec.draws:
            raise ValueError(f"RUN_ID must be a draw number in [0, {spec.draws}), got {draw_id}")
        stored = next((r for r in store.result_rows(label) if r["draw_id"] == int(draw_id)),
                      None)
    finally:
        store.close()
    draw = make_draw(spec, int(draw_id))
    rec = fly(draw, build_controller(spec, label), label, keep_arrays=True)
    return draw, rec, stored


def replay_mismatch(new: dict[str, Any], stored: dict[str, Any]) -> list[str]:
    """Deterministic columns whose values differ between a replay and the stored row."""
    bad = []
    for col in RESULT_COLUMNS:
        if col.name in TIMING_COLUMNS:
            continue
        a, b = new[col.name], stored[col.name]
        if col.sql_type == "REAL":
            if not (a == b or (np.isnan(float(a)) and np.isnan(float(b)))):
                bad.append(col.name)
        elif (int(a) if isinstance(a, bool) else a) != (int(b) if isinstance(b, bool) else b):
            bad.append(col.name)
    return bad

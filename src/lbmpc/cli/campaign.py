"""``lbmpc campaign``: randomised Monte-Carlo campaigns on Dask, stored in SQLite.

Subcommands: ``run CONFIG.toml --out DIR``, ``resume DIR``, ``report DIR``,
``replay DIR RUN_ID --controller LABEL``. Exit codes: 0 done, every flight stored and
every safety criterion holding; 1 some batches failed (resume to retry them), a safety
criterion failed, or (``report``) the campaign is incomplete; 2 bad input; 130
interrupted (Ctrl-C; what finished is stored).

The campaign folder's ``manifest.json`` (:class:`lbmpc.outputs.OutputFolder`) says what
the last ``run`` or ``resume`` did: ``complete`` (every flight stored, the report
written), ``incomplete`` (batches failed), ``interrupted`` (Ctrl-C) or ``failed``; the
store itself is the record of the flights. ``run --overwrite`` sets the old campaign
aside until its own set-up (the controllers) has succeeded and a flight is stored: a run
that stops before that puts it back as it was; the old report is never left beside the
new store.
"""

from __future__ import annotations

import argparse
import dataclasses
import shlex
import sys
from pathlib import Path
from typing import Any

from lbmpc.cli._common import add_progress_option, command_options, positive_int

__all__ = ["register", "run"]

#: ``--quick``: a smoke test of the whole pipeline (a few short draws).
QUICK_DRAWS = 6
QUICK_DURATION = 8.0


def register(subparsers: Any) -> None:
    """Add ``campaign`` and its subcommands."""
    p = subparsers.add_parser(
        "campaign",
        help="randomised Monte-Carlo campaigns with fault injection (Dask, SQLite)",
        description="Fly many randomised draws (vehicle, wind, set points, faults) with every "
        "controller of a TOML spec, in parallel on Dask, into a resumable SQLite store; "
        "summarise them against the safety criteria.",
    )
    sub = p.add_subparsers(dest="campaign_command", metavar="SUBCOMMAND")

    def executor_options(q: argparse.ArgumentParser) -> None:
        q.add_argument("--workers", type=int, default=None, metavar="N",
                       help="worker processes of the local Dask cluster (default: one per "
                       "core; 0: no cluster, in this process)")
        q.add_argument("--scheduler", default=None, metavar="tcp://HOST:PORT",
                       help="run on an existing Dask cluster (start it with `dask scheduler` "
                       "and `dask worker tcp://HOST:PORT` in this environment)")
        add_progress_option(q)

    r = sub.add_parser("run", help="start a campaign",
                       description="Start the campaign of CONFIG.toml in --out.")
    r.add_argument("config", metavar="CONFIG.toml", help="the campaign spec")
    r.add_argument("--out", required=True, metavar="DIR", help="campaign folder (created)")
    r.add_argument("--overwrite", action="store_true",
                   help="replace a campaign that --out already holds")
    r.add_argument("--quick", action="store_true",
                   help=f"a smoke test: {QUICK_DRAWS} draws of {QUICK_DURATION:g} s")
    executor_options(r)
    r.set_defaults(func=_run)
    s = sub.add_parser("resume", help="finish an interrupted campaign",
                       description="Fly the flights DIR does not have yet (never repeats one).")
    s.add_argument("folder", metavar="DIR")
    s.add_argument("--config", default=None, metavar="CONFIG.toml",
                   help="check that DIR holds this spec (refused if it differs)")
    executor_options(s)
    s.set_defaults(func=_resume)
    t = sub.add_parser("report", help="summarise a campaign (report.md, report.html)",
                       description="Write report.md, report.html, summary.json and the figures "
                       "into DIR (or --out) and print the safety criteria.")
    t.add_argument("folder", metavar="DIR")
    t.add_argument("--out", default=None, metavar="DIR2",
                   help="write the report there instead (a results folder with its manifest)")
    t.add_argument("--overwrite", action="store_true",
                   help="replace the results DIR2 already holds")
    t.add_argument("--worst", type=positive_int, default=10,
                   help="how many worst flights to list (default %(default)s)")
    t.set_defaults(func=_report)
    y = sub.add_parser("replay", help="re-fly one draw and keep its trajectory",
                       description="Re-fly draw RUN_ID of DIR with one controller, in this "
                       "process, bit-identically (checked against the stored result), and "
                       "write its trajectory (CSV, NPZ), metrics (JSON) and figure.")
    y.add_argument("folder", metavar="DIR")
    y.add_argument("run_id", type=int, metavar="RUN_ID", help="the draw number")
    y.add_argument("--controller", required=True, metavar="LABEL")
    y.add_argument("--out", default=None, metavar="DIR2",
                   help="output folder (default DIR/replay/draw_RUN_ID_LABEL, replaced if there)")
    y.add_argument("--overwrite", action="store_true", help="replace what --out DIR2 holds")
    y.set_defaults(func=_replay)
    p.set_defaults(func=lambda args: _help(p))


def run(args: argparse.Namespace) -> int:
    """Dispatch (the top-level CLI calls ``args.func``)."""
    return int(args.func(args))


def _help(p: argparse.ArgumentParser) -> int:
    p.print_help()
    return 2


def _settings(args: argparse.Namespace) -> Any:
    from lbmpc.campaign.executor import ExecutorSettings

    if args.workers is not None and args.workers < 0:
        raise ValueError(f"--workers must be >= 0, got {args.workers}")
    return ExecutorSettings(workers=args.workers, scheduler=args.scheduler,
                            progress=not args.no_progress, description="flights")


def _campaign_status(run_: Any) -> tuple[str, str | None]:
    """The manifest's status of a run or resume that returned, and why if not complete."""
    ex = run_.execution
    if ex.n_failed:
        return "incomplete", (f"{ex.n_failed} batch(es) failed; `lbmpc campaign resume "
                              f"{run_.folder}` retries them")
    if not run_.complete:
        return "incomplete", f"{run_.n_done} of {run_.n_flights} flights stored"
    return "complete", None


def _finish(run_: Any) -> int:
    ex = run_.execution
    print(f"{run_.n_done} of {run_.n_flights} flights stored in {run_.folder} "
          f"({run_.n_done - run_.n_done_before} new, {ex.wall_time_s:.1f} s, "
          f"{ex.workers or 'no'} workers)")
    if ex.n_failed:
        print(f"{ex.n_failed} batch(es) failed; the first:\n{ex.failures[0][1]}", file=sys.stderr)
        print(f"retry them with `lbmpc campaign resume {run_.folder}`", file=sys.stderr)
    criteria_ok = True
    if run_.complete:
        from lbmpc.campaign.report import summarise, write_report

        summary = summarise(run_.folder)
        written = write_report(summary)
        _print_criteria(summary)
        print(f"report: {[str(p) for p in written if p.suffix in ('.md', '.html')]}")
        criteria_ok = _criteria_hold(summary)
        if not criteria_ok:
            print("a safety criterion failed (see the report)", file=sys.stderr)
    return 0 if run_.complete and not ex.n_failed and criteria_ok else 1


def _criteria_hold(summary: Any) -> bool:
    return all(all(c.passed.values()) for c in summary.criteria)


def _interrupted(folder: Path, manifest: Any) -> int:
    """Ctrl-C during a run or resume: the manifest says so, the user how to go on."""
    manifest.finish("interrupted", f"stopped by Ctrl-C; `lbmpc campaign resume {folder}` "
                    "flies the rest")
    print(f"\ninterrupted: what finished is stored; `lbmpc campaign resume {folder}` flies the "
          "rest", file=sys.stderr)
    return 130


def _stored_flights(folder: Path) -> int:
    """Flights in the store of ``folder`` (0 without a readable store)."""
    from lbmpc.campaign.store import CampaignStore

    try:
        with CampaignStore.open(folder) as store:
            return len(store.done())
    except (OSError, ValueError):
        return 0


def _remove_store(folder: Path) -> None:
    from lbmpc.campaign.store import STORE_FILENAME

    for suffix in ("", "-wal", "-shm", "-journal"):
        (folder / (STORE_FILENAME + suffix)).unlink(missing_ok=True)


def _run(args: argparse.Namespace) -> int:
    from lbmpc.campaign.engine import check_campaign_folder, run_campaign
    from lbmpc.campaign.spec import load_spec
    from lbmpc.campaign.store import STORE_FILENAME
    from lbmpc.outputs import OutputFolder

    spec = load_spec(args.config)
    if args.quick:
        spec = dataclasses.replace(spec, draws=min(spec.draws, QUICK_DRAWS),
                                   duration=min(spec.duration, QUICK_DURATION), batch_size=2)
    out = Path(args.out)
    settings = _settings(args)
    command = shlex.join(["lbmpc", *sys.argv[1:]])
    check_campaign_folder(spec, out, overwrite=args.overwrite)  # "resume it" before the rest
    # The old campaign (--overwrite) is set aside, not removed: a run that stores no flight
    # (its controllers cannot be built, the scheduler is unreachable, Ctrl-C during the
    # start-up) puts it back as it was; its report is never beside the new store.
    folder = OutputFolder.create(out, command=command, options=command_options(args),
                                 overwrite=args.overwrite, markers=(STORE_FILENAME,))
    with folder:
        try:
            run_ = run_campaign(spec, out, settings=settings, overwrite=args.overwrite,
                                command=command)
        except KeyboardInterrupt:
            if folder.replacing and _stored_flights(out) == 0:
                _remove_store(out)
                folder.discard()
                print(f"\ninterrupted before any flight was stored: {out} holds the campaign "
                      "it held before", file=sys.stderr)
                return 130
            return _interrupted(out, folder)
        code = _finish(run_)
        folder.finish(*_campaign_status(run_))
    return code


def _resume(args: argparse.Namespace) -> int:
    from lbmpc.campaign.engine import resume_campaign
    from lbmpc.campaign.spec import load_spec
    from lbmpc.campaign.store import CampaignStore
    from lbmpc.outputs import OutputFolder

    spec = load_spec(args.config) if args.config else None
    folder = Path(args.folder)
    settings = _settings(args)
    CampaignStore.open(folder).close()  # "no campaign store in DIR" before anything else
    # The manifest says what this resume did once it ends; one that fails before flying
    # (another spec) leaves it as it was.
    with OutputFolder.reopen(folder, command=shlex.join(["lbmpc", *sys.argv[1:]]),
                             options=command_options(args), option="DIR") as manifest:
        try:
            run_ = resume_campaign(folder, settings=settings, spec=spec)
        except KeyboardInterrupt:
            return _interrupted(folder, manifest)
        code = _finish(run_)
        manifest.finish(*_campaign_status(run_))
    return code


def _print_criteria(summary: Any) -> None:
    from lbmpc.cli._common import format_table

    rows = [[c.description, c.limit, *[f"{c.values[lab]:g} {'ok' if c.passed[lab] else 'FAIL'}"
                                       for lab in summary.controllers]]
            for c in summary.criteria]
    print(format_table(["criterion", "limit", *summary.controllers], rows))


def _report(args: argparse.Namespace) -> int:
    from lbmpc.campaign.report import summarise, write_report
    from lbmpc.outputs import OutputFolder, read_manifest

    summary = summarise(Path(args.folder), worst=args.worst)
    man = read_manifest(args.folder) if args.out is None else None
    if args.out is not None:
        # A folder of its own: checked and created as every command's --out, with a
        # manifest of the files (and put back as it was if the report fails).
        with OutputFolder.create(args.out, command=shlex.join(["lbmpc", *sys.argv[1:]]),
                                 options=command_options(args),
                                 overwrite=args.overwrite) as folder:
            written = write_report(summary, folder.path)
    elif man is None or man.status == "running":  # no manifest, or a run not finished
        written = write_report(summary)
    else:
        # The report goes into the campaign folder: its manifest records the new files and
        # keeps what the last run or resume said; a report that fails leaves it as it was.
        with OutputFolder.reopen(args.folder, options=command_options(args),
                                 option="DIR") as folder:
            written = write_report(summary)
            folder.finish(man.status, man.data.get("reason"))
    _print_criteria(summary)
    if not summary.complete:
        print(f"(incomplete: {summary.n_flights_done} of "
              f"{summary.n_draws_total * len(summary.controllers)} flights; the criteria "
              "are not a verdict until every flight is stored)")
    print(f"wrote {', '.join(str(p) for p in written if p.suffix in ('.md', '.html', '.json'))}")
    return 0 if _criteria_hold(summary) and summary.complete else 1



def _replay(args: argparse.Namespace) -> int:
    from lbmpc import quadrotor as quad
    from lbmpc.campaign.engine import replay, replay_mismatch
    from lbmpc.outputs import OutputFolder
    from lbmpc.quadrotor.plotting import plot_flight, save_figure
    from lbmpc.simulation.closed_loop import Trajectory

    draw, rec, stored = replay(Path(args.folder), args.run_id, args.controller)
    out = Path(args.out) if args.out else (Path(args.folder) / "replay"
                                           / f"draw_{args.run_id:06d}_{args.controller}")
    assert rec.arrays is not None
    a = rec.arrays
    traj = Trajectory(t=a["t"], x_true=a["x_true"], y=a["y"], x_hat=a["x_hat"], u=a["u"],
                      setpoint=a["setpoint"],
                      info={"status": a["status"], "estimate_status": a["estimate_status"]},
                      meta={"draw": draw.to_dict(), "controller": args.controller,
                            "plant_status": rec.row["plant_status"],
                            "signals": quad.signal_names().to_dict()})
    # A replay is deterministic: its own default folder is simply written again.
    with OutputFolder.create(out, overwrite=args.overwrite or args.out is None,
                             options=command_options(args)) as folder:
        files = [traj.save_csv(out / "trajectory.csv"), traj.save_npz(out / "trajectory.npz")]
        metrics = {"replayed": rec.row, "stored": stored, "draw": draw.to_dict()}
        files.append(folder.write_json("metrics.json", metrics))
        files.extend(save_figure(plot_flight(traj, title=(
            f"draw {args.run_id} ({draw.pattern}, faults: {draw.fault_class}), {args.controller}")),
            out / "flight.png", ("png",)))
    print(f"draw {args.run_id}, {args.controller}: {rec.row['plant_status']}, min height "
          f"{rec.row['min_height_m']:.3f} m, excursion {100 * rec.row['max_excursion_m']:.2f} cm, "
          f"final error {100 * rec.row['final_error_m']:.2f} cm")
    print(f"wrote {', '.join(str(f) for f in files)}")
    if stored is None:
        print("(not in the store yet: nothing to compare with)")
        return 0
    bad = replay_mismatch(rec.row, stored)
    if bad:
        print(f"the replay differs from the stored flight in {', '.join(bad)}", file=sys.stderr)
        return 1
    print("identical to the stored flight (apart from the timings)")
    return 0

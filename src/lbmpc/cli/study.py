"""``lbmpc study learning``: when does the learning help? A map over model mismatch."""

from __future__ import annotations

import argparse
import csv
import dataclasses
import importlib.util
import io
import itertools
import json
import math
import sys
from pathlib import Path
from typing import Any

from lbmpc.cli._common import (
    add_output_options,
    add_progress_option,
    add_sweep_options,
    open_output,
    positive_int,
    sweep_settings,
)

__all__ = ["register", "run"]


def register(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = subparsers.add_parser(
        "study",
        help="studies on the campaign engine: `study learning`, the map of where learning helps",
        description="`lbmpc study learning` flies the paper's step manoeuvre with LBMPC and its "
        "baselines over a grid of model mismatch (attitude-loop gain and damping ±30 %, "
        "latency 0–3 samples, thrust ratio ±10 %, drag 0–2×), several seeds per cell, and "
        "writes heatmaps of the overshoot reduction, tracking RMS and settling time with 95 % "
        "intervals, β trajectories and a written conclusion (study.md, study.html).",
    )
    sub = p.add_subparsers(dest="study", metavar="STUDY", required=True)
    q = sub.add_parser("learning", help="the map of where learning helps",
                       description=p.description)
    q.add_argument("--out", default="results/study-learning", metavar="DIR",
                   help="output folder (default %(default)s)")
    add_output_options(q)
    q.add_argument("--from-results", default=None, metavar="DIR",
                   help="do not fly: recompute the summaries, conclusion, figures and report "
                   "from the rows of an earlier study in DIR (its study.json) into --out")
    q.add_argument("--quick", action="store_true",
                   help="a smoke test: two cells, one seed, four steps (about a minute)")
    q.add_argument("--seeds", type=positive_int, default=None, metavar="N",
                   help="noise seeds per cell (default 4; --quick 1)")
    q.add_argument("--seed", type=int, default=0, help="first seed (default %(default)s)")
    q.add_argument("--mismatches", nargs="+", default=None, metavar="KIND",
                   help="mismatch kinds (default: all of attitude_gain, attitude_damping, "
                   "latency, thrust_ratio, drag)")
    q.add_argument("--baselines", nargs="+", default=["linear"], metavar="KIND",
                   help="controller kinds LBMPC is compared with (default linear)")
    q.add_argument("--plants", nargs="+", default=None, choices=("simulator", "rotorpy"),
                   help="the project's simulator and/or rotorpy's Hummingbird (extra rotorpy; "
                   "about 25 ms per period, so a reduced grid: e.g. --quick --plants rotorpy) "
                   "(default simulator)")
    q.add_argument("--tunings", nargs="+", default=None, choices=("paper", "matched"),
                   help="the EKF's measurement noise Ξ: the paper's and/or matched to the "
                   "simulated motion capture (default: both; --quick paper)")
    q.add_argument("--manoeuvres", nargs="+", default=None, choices=("step", "close"),
                   help="the 3.5 s steps and/or the closer-spaced 2.5 s steps (default both; "
                   "--quick step)")
    add_sweep_options(q)
    add_progress_option(q)
    q.set_defaults(func=run)


def _settings(args: argparse.Namespace) -> Any:
    from lbmpc.campaign.study import StudySettings

    changes: dict[str, Any] = {"seed": args.seed, "controllers": ("lbmpc", *args.baselines)}
    if args.seeds is not None:
        changes["seeds"] = args.seeds
    if args.mismatches is not None:
        changes["mismatches"] = tuple(args.mismatches)
        changes["sizes"] = None
    if args.manoeuvres is not None:
        changes["manoeuvres"] = tuple(args.manoeuvres)
    if args.plants is not None:
        changes["plants"] = tuple(args.plants)
    if args.tunings is not None:
        changes["tunings"] = tuple(args.tunings)
    elif not args.quick:
        changes["tunings"] = ("paper", "matched")
    try:
        settings = StudySettings.quick(**changes) if args.quick else StudySettings(**changes)
    except ValueError as exc:
        raise ValueError(str(exc).replace("mismatches:", "--mismatches:")) from None
    if "rotorpy" in settings.plants and importlib.util.find_spec("rotorpy") is None:
        # Checked here, before --out is touched: every flight on it would fail.
        raise ValueError("--plants rotorpy needs rotorpy, which is not installed: pip install "
                         "'lbmpc[rotorpy]' (or --plants simulator)")
    return settings


def _rows_csv(rows: list[dict[str, Any]]) -> str:
    cols = [k for k in rows[0] if k not in ("beta", "beta_t")] if rows else []
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def _fmt(ci: tuple[float, float, float], unit: str = "") -> str:
    m, lo, hi = ci
    if not math.isfinite(m):
        return "—"
    return f"{m:.1f}{unit}" + (f" [{lo:.1f}, {hi:.1f}]" if math.isfinite(lo) else "")


def run(args: argparse.Namespace) -> int:
    """Fly the study, write its files; exit 1 if a flight failed or ended unsafe."""
    from lbmpc.campaign import study
    from lbmpc.quadrotor.plotting import save_figure
    from lbmpc.quadrotor.report import ReportBlock, provenance_block, render_html, render_markdown

    earlier = None
    if args.from_results is not None:
        from lbmpc.outputs import check_file

        source = Path(args.from_results) / "study.json"
        if not source.is_file():
            raise FileNotFoundError(f"--from-results {args.from_results}: no study.json there")
        check_file(source)
        earlier = json.loads(source.read_text())
        settings = _settings_from(earlier["settings"])
    else:
        settings = _settings(args)
    executor = dataclasses.replace(sweep_settings(args), description="study flights")
    used = {"settings": _jsonable(settings)}  # the defaults of --seeds, --mismatches, ... resolved
    with open_output(args, config=used, used=used) as folder:
        out = folder.path
        try:
            rows = (earlier["rows"] if earlier is not None
                    else study.run_study(settings, executor=executor))
        except RuntimeError as exc:  # flights failed (run_study names the first)
            if not folder.discard():  # nothing written: the folder as it was
                folder.finish("failed", str(exc))
            print(f"lbmpc study: error: {exc}", file=sys.stderr)
            return 1
        summaries = study.summarise_study(rows)
        text = study.conclusions(summaries, rows)
        folder.write_text("rows.csv", _rows_csv(rows))
        folder.write_json("study.json", {"settings": _jsonable(settings), "rows": rows,
                                         "summaries": [s.to_dict() for s in summaries],
                                         "conclusions": text})
        blocks = [ReportBlock("h1", "When does the learning help?"),
                  ReportBlock("p", "The paper's step manoeuvre over a grid of model mismatch, "
                              f"{settings.seeds} noise seeds per cell, every controller on the "
                              "same truth, noise and set points; the later steps (4 onwards). "
                              "Overshoot reduction: 100 (os_baseline − os_LBMPC) / os_baseline, "
                              "seed by seed; differences are LBMPC minus the baseline; 95 % "
                              "Student-t intervals over the seeds.")]
        blocks += [ReportBlock("p", para) for para in text]
        for plant, tun, man, base in itertools.product(settings.plants, settings.tunings,
                                                       settings.manoeuvres,
                                                       settings.controllers[1:]):
            name = "_".join(["heatmap", man, base] + ([] if tun == "paper" else [tun])
                            + ([] if plant == "simulator" else [plant])) + ".png"
            save_figure(study.plot_heatmaps(summaries, settings, man, base, tun, plant),
                        out / name)
            blocks.append(ReportBlock("img", f"LBMPC vs {base}, {man} manoeuvre, EKF Ξ {tun}, "
                                      f"{plant}", path=str(out / name)))
            cells = [s for s in summaries if s.manoeuvre == man and s.baseline == base
                     and s.tuning == tun and s.plant == plant]
            blocks.append(ReportBlock(
                "table", headers=("mismatch", "overshoot LBMPC / baseline [%]",
                                  "reduction [%] (95 % CI)", "RMS x1 diff [cm]",
                                  "settling diff [s]", "verdict"),
                rows=tuple((study.MISMATCHES[s.mismatch].label + " "
                            + study.MISMATCHES[s.mismatch].describe(s.size),
                            f"{s.overshoot_lbmpc_pct:.2f} / {s.overshoot_baseline_pct:.2f}",
                            _fmt(s.overshoot_reduction_pct), _fmt(s.rms_diff_cm),
                            _fmt(s.settle_diff_s), s.verdict) for s in cells)))
        picks = _beta_picks(summaries)
        if picks:
            save_figure(study.plot_beta(rows, picks), out / "beta.png")
            blocks.append(ReportBlock("img", "β1–β7 of LBMPC (first seed) in the cells of the "
                                      "largest and smallest overshoot reduction: the mechanism",
                                      path=str(out / "beta.png")))
        from lbmpc.outputs import provenance

        blocks.append(provenance_block(provenance()))
        folder.write_text("study.md", render_markdown(blocks, relative_to=out))
        folder.write_text("study.html", render_html(blocks, title="LBMPC: when does learning help?"))
        print("\n\n".join(t.replace("**", "") for t in text))
        unsafe = sum(s.unsafe for s in summaries)
        folder.update(unsafe_flights=unsafe)
    print(f"wrote {out}/study.md, study.html, study.json, rows.csv and the figures")
    if unsafe:
        print(f"lbmpc study: error: {unsafe} flights did not end with the plant ok (rows.csv)",
              file=sys.stderr)
        return 1
    return 0


def _beta_picks(summaries: list[Any]) -> list[Any]:
    ok = [s for s in summaries if math.isfinite(s.overshoot_reduction_pct[0])]
    if not ok:
        return []
    best = max(ok, key=lambda s: s.overshoot_reduction_pct[0])
    worst = min(ok, key=lambda s: s.overshoot_reduction_pct[0])
    return [best] if best is worst else [best, worst]


def _settings_from(data: dict[str, Any]) -> Any:
    """The StudySettings written by :func:`_jsonable` (lists back to tuples)."""
    from lbmpc.campaign.study import StudySettings

    kw: dict[str, Any] = {k: (tuple(v) if isinstance(v, list) else v) for k, v in data.items()}
    kw["sizes"] = {k: tuple(v) for k, v in (data.get("sizes") or {}).items()}
    return StudySettings(**kw)


def _jsonable(settings: Any) -> dict[str, Any]:
    d = dataclasses.asdict(settings)
    d["sizes"] = {k: list(settings.sizes_of(k)) for k in settings.mismatches}
    return d

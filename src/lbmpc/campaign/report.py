"""The summary of a campaign: tables per fault class and controller, the paired view,
the worst draws, the safety criteria, figures; Markdown and HTML (Jinja2 templates).

:func:`summarise` reads a campaign folder into a :class:`CampaignSummary` (plain
numbers); :func:`write_report` renders it as ``report.md`` and a self-contained
``report.html`` (figures embedded) beside the store, atomically.

A draw counts under every fault class it has (``dropout``, ``outlier``, …), under
``none`` when it has none, and under ``all``. *Hover-capable* draws are those whose
true hover command stays ≤ 90 % of the thrust limit through the flight
(:attr:`lbmpc.campaign.draws.Draw.hover_ratio`): the criterion "no ground contact"
is judged on them.
"""

from __future__ import annotations

import base64
import io
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lbmpc.campaign.engine import open_campaign
from lbmpc.quadrotor.faults import MEASUREMENT_FAULTS

__all__ = [
    "HOVER_CAPABLE",
    "REPORT_FILES",
    "SENSOR_EXCURSION_LIMIT",
    "CampaignSummary",
    "Criterion",
    "summarise",
    "wilson_interval",
    "write_report",
]

#: Draws whose hover ratio is at most this are "hover-capable" (issue: 90 % of the thrust).
HOVER_CAPABLE: float = 0.9
#: Largest allowed excursion outside X in draws with sensor faults [m].
SENSOR_EXCURSION_LIMIT: float = 0.05
#: The files :func:`write_report` writes (the figures as PNG files, the Markdown and HTML
#: report, the summary): what a campaign folder's report is, removed before its store
#: changes (:mod:`lbmpc.campaign.engine`).
REPORT_FILES: tuple[str, ...] = ("report.md", "report.html", "summary.json", "outcomes.png",
                                 "final_error.png", "min_height.png", "excursion.png")


def wilson_interval(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """The Wilson score interval of a proportion k/n (95 % by default); (0, 1) for n = 0."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    den = 1.0 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


@dataclass(frozen=True)
class Criterion:
    """One acceptance criterion of the safety issue, judged per controller."""

    name: str
    description: str
    values: dict[str, float]  # controller -> measured value
    limit: float
    passed: dict[str, bool]


@dataclass
class CampaignSummary:
    """Everything the report shows (plain numbers, JSON-friendly)."""

    folder: str
    spec: dict[str, Any]
    meta: dict[str, str]
    controllers: list[str]
    n_draws_total: int
    n_draws_done: int
    n_flights_done: int
    classes: list[str]
    table: list[dict[str, Any]]  # one row per (class, controller)
    criteria: list[Criterion]
    paired: list[dict[str, Any]]  # per pair of controllers
    worst: list[dict[str, Any]]
    arrays: dict[str, dict[str, np.ndarray]] = field(default_factory=dict, repr=False)

    @property
    def complete(self) -> bool:
        """Whether every flight of the campaign is stored."""
        return self.n_flights_done == self.n_draws_total * len(self.controllers)

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly (without the arrays)."""
        return {
            "folder": self.folder, "spec": self.spec, "meta": self.meta,
            "controllers": self.controllers, "n_draws_total": self.n_draws_total,
            "n_draws_done": self.n_draws_done, "n_flights_done": self.n_flights_done,
            "classes": self.classes, "table": self.table,
            "criteria": [{"name": c.name, "description": c.description, "values": c.values,
                          "limit": c.limit, "passed": c.passed} for c in self.criteria],
            "paired": self.paired, "worst": self.worst,
        }


def _classes_of(fault_class: str) -> list[str]:
    return ["none"] if fault_class == "none" else fault_class.split("+")


def _unsafe(r: Mapping[str, Any]) -> bool:
    return bool(r["ground_contact"]) or int(r["n_outside_x"]) > 0 or bool(r["exception"])


def summarise(folder: str | Path, *, worst: int = 10) -> CampaignSummary:
    """Read a campaign folder (complete or not) into a :class:`CampaignSummary`."""
    store, spec = open_campaign(folder)
    try:
        draws = {d["draw_id"]: d for d in store.draw_rows()}
        rows = store.result_rows()
        meta = store.meta
    finally:
        store.close()
    labels = list(spec.labels)
    by_ctrl: dict[str, dict[int, dict[str, Any]]] = {lab: {} for lab in labels}
    for r in rows:
        by_ctrl.setdefault(r["controller"], {})[r["draw_id"]] = r
    kinds = sorted({k for d in draws.values() for k in _classes_of(d["fault_class"])} - {"none"})
    classes = ["all", "none", *kinds]
    table = []
    for cls in classes:
        for lab in labels:
            sel = [r for d_id, r in by_ctrl[lab].items()
                   if cls == "all" or cls in _classes_of(draws[d_id]["fault_class"])]
            capable = [r for r in sel if draws[r["draw_id"]]["hover_ratio"] <= HOVER_CAPABLE]
            n = len(sel)
            fe = np.array([r["final_error_m"] for r in sel], dtype=float)
            gc = sum(bool(r["ground_contact"]) for r in sel)
            table.append({
                "class": cls, "controller": lab, "draws": n,
                "ground_contacts": gc,
                "ground_contact_ci": wilson_interval(gc, n),
                "capable_draws": len(capable),
                "ground_contacts_capable": sum(bool(r["ground_contact"]) for r in capable),
                "exceptions": sum(bool(r["exception"]) for r in sel),
                "outside_u": sum(int(r["n_inputs_outside_u"]) > 0 for r in sel),
                "nonfinite": sum(int(r["n_nonfinite_commands"]) > 0 for r in sel),
                "outside_x": sum(int(r["n_outside_x"]) > 0 for r in sel),
                "outside_x_samples": sum(int(r["n_outside_x"]) for r in sel),
                "max_excursion_m": max((float(r["max_excursion_m"]) for r in sel), default=0.0),
                "shifted": sum(int(r["n_shifted"]) for r in sel),
                "recovery": sum(int(r["n_recovery"]) for r in sel),
                "feedback": sum(int(r["n_feedback"]) for r in sel),
                "rejected_channels": sum(int(r["n_rejected_channels"]) for r in sel),
                "reinit": sum(int(r["n_reinit"]) for r in sel),
                "settled_pct": 100.0 * sum(bool(r["settled"]) for r in sel) / n if n else float("nan"),
                "final_error_median_m": float(np.median(fe)) if n else float("nan"),
                "final_error_p95_m": float(np.percentile(fe, 95)) if n else float("nan"),
                "step_us_median": float(np.median([r["step_us_median"] for r in sel])) if n
                else float("nan"),
            })
    criteria = _criteria(labels, by_ctrl, draws)
    paired = []
    for i, a in enumerate(labels):
        for b in labels[i + 1 :]:
            common = sorted(set(by_ctrl[a]) & set(by_ctrl[b]))
            only_a = [d for d in common if _unsafe(by_ctrl[a][d]) and not _unsafe(by_ctrl[b][d])]
            only_b = [d for d in common if _unsafe(by_ctrl[b][d]) and not _unsafe(by_ctrl[a][d])]
            both = [d for d in common if _unsafe(by_ctrl[a][d]) and _unsafe(by_ctrl[b][d])]
            paired.append({"a": a, "b": b, "draws": len(common), "only_a": only_a,
                           "only_b": only_b, "both": both})
    flat = [(lab, r) for lab in labels for r in by_ctrl[lab].values()]
    flat.sort(key=lambda lr: (-int(bool(lr[1]["ground_contact"]) or bool(lr[1]["exception"])),
                              -float(lr[1]["max_excursion_m"]), float(lr[1]["min_height_m"])))
    worst_rows = []
    for lab, r in flat[:worst]:
        d = draws[r["draw_id"]]
        worst_rows.append({
            "draw_id": r["draw_id"], "controller": lab, "pattern": d["pattern"],
            "fault_class": d["fault_class"], "hover_ratio": d["hover_ratio"],
            "plant_status": r["plant_status"], "max_excursion_m": r["max_excursion_m"],
            "worst_state": r["worst_state"], "min_height_m": r["min_height_m"],
            "exception": r["exception"],
            "replay": f"lbmpc campaign replay {folder} {r['draw_id']} --controller {lab}",
        })
    arrays = {lab: {
        "final_error_m": np.array([r["final_error_m"] for r in by_ctrl[lab].values()]),
        "min_height_m": np.array([r["min_height_m"] for r in by_ctrl[lab].values()]),
        "max_excursion_m": np.array([r["max_excursion_m"] for r in by_ctrl[lab].values()]),
    } for lab in labels}
    return CampaignSummary(
        folder=str(folder), spec=spec.to_dict(), meta=meta, controllers=labels,
        n_draws_total=spec.draws, n_draws_done=len(draws), n_flights_done=len(rows),
        classes=classes, table=table, criteria=criteria, paired=paired, worst=worst_rows,
        arrays=arrays)


def _criteria(labels: Sequence[str], by_ctrl: Mapping[str, Mapping[int, Mapping[str, Any]]],
              draws: Mapping[int, Mapping[str, Any]]) -> list[Criterion]:
    def crit(name: str, desc: str, value: Any, limit: float) -> Criterion:
        vals = {lab: float(value(list(by_ctrl[lab].values()))) for lab in labels}
        return Criterion(name, desc, vals, limit, {k: v <= limit for k, v in vals.items()})

    def free(rows: list[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
        return [r for r in rows if draws[r["draw_id"]]["fault_class"] == "none"]

    def sensor(rows: list[Mapping[str, Any]]) -> list[Mapping[str, Any]]:
        return [r for r in rows if any(k in MEASUREMENT_FAULTS
                                       for k in _classes_of(draws[r["draw_id"]]["fault_class"]))]

    return [
        crit("exceptions", "flights with an exception out of step()",
             lambda rs: sum(bool(r["exception"]) for r in rs), 0),
        crit("outside_u", "flights with a command outside U",
             lambda rs: sum(int(r["n_inputs_outside_u"]) > 0 for r in rs), 0),
        crit("nonfinite", "flights with a non-finite command",
             lambda rs: sum(int(r["n_nonfinite_commands"]) > 0 for r in rs), 0),
        crit("ground_contact_capable",
             f"ground contacts in draws whose hover command is ≤ {HOVER_CAPABLE:.0%} of the "
             "thrust limit",
             lambda rs: sum(bool(r["ground_contact"]) for r in rs
                            if draws[r["draw_id"]]["hover_ratio"] <= HOVER_CAPABLE), 0),
        crit("outside_x_fault_free", "samples of the true state outside X, fault-free draws",
             lambda rs: sum(int(r["n_outside_x"]) for r in free(rs)), 0),
        crit("excursion_sensor_faults",
             "largest excursion outside X in draws with sensor faults [m]",
             lambda rs: max((float(r["max_excursion_m"]) for r in sensor(rs)), default=0.0),
             SENSOR_EXCURSION_LIMIT),
    ]


# ----------------------------------------------------------------------------- figures


def _figures(s: CampaignSummary) -> dict[str, bytes]:
    """PNG figures: outcome rates with 95 % intervals, final errors, min heights, excursions."""
    from lbmpc.quadrotor.plotting import new_figure

    out: dict[str, bytes] = {}
    labels = s.controllers
    colors = {lab: f"C{i}" for i, lab in enumerate(labels)}

    def save(fig: Any, name: str) -> None:
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=110)
        out[name] = buf.getvalue()

    # Outcome rates per fault class with Wilson intervals.
    fig = new_figure(1, 2, size=(11.0, 3.8))
    axes = fig.axes
    width = 0.8 / max(len(labels), 1)
    for ax, (key, title) in zip(axes, (("ground_contacts", "ground contact"),
                                       ("outside_x", "true state outside X")), strict=True):
        for j, lab in enumerate(labels):
            rows = [r for r in s.table if r["controller"] == lab]
            x = np.arange(len(rows)) + (j - (len(labels) - 1) / 2) * width
            k = np.array([r[key] for r in rows])
            n = np.array([max(r["draws"], 1) for r in rows])
            ci = np.array([wilson_interval(int(a), int(b)) for a, b in zip(k, n, strict=True)])
            p = k / n
            ax.bar(x, 100 * p, width, color=colors[lab], label=lab, alpha=0.8)
            ax.errorbar(x, 100 * p, yerr=100 * np.abs(ci.T - p), fmt="none", ecolor="k",
                        capsize=2, lw=0.8)
        ax.set_xticks(np.arange(len(s.classes)))
        ax.set_xticklabels(s.classes, rotation=30, ha="right")
        ax.set_title(f"{title} (% of draws, 95 % CI)")
        ax.grid(True, axis="y", alpha=0.3)
    axes[0].legend()
    save(fig, "outcomes.png")
    # Distributions.
    for key, name, xlabel, log in (("final_error_m", "final_error.png", "final position error [m]", True),
                                   ("min_height_m", "min_height.png", "minimum height [m]", False),
                                   ("max_excursion_m", "excursion.png",
                                    "largest excursion outside X [m]", False)):
        fig = new_figure(size=(6.5, 3.4))
        ax = fig.axes[0]
        data = [s.arrays[lab][key] for lab in labels]
        allv = np.concatenate(data) if data else np.zeros(1)
        allv = allv[np.isfinite(allv)]
        if log:
            lo = max(float(np.min(allv[allv > 0])) if np.any(allv > 0) else 1e-4, 1e-5)
            top = float(allv.max()) if allv.size else 0.0  # no flight yet: empty axes
            bins = np.logspace(np.log10(lo), np.log10(max(top, lo * 10)), 40)
            ax.set_xscale("log")
        else:
            bins = np.linspace(float(allv.min()) if allv.size else 0.0,
                               max(float(allv.max()) if allv.size else 1.0, 1e-3), 40)
        for lab, d in zip(labels, data, strict=True):
            d = d[np.isfinite(d)]
            if log:
                d = np.maximum(d, bins[0])
            ax.hist(d, bins=list(bins), histtype="step", lw=1.5, color=colors[lab], label=lab)
        if key == "min_height_m":
            ax.axvline(0.13, color="k", ls=":", lw=1, label="ground contact (0.13 m)")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("flights")
        ax.grid(True, alpha=0.3)
        ax.legend()
        save(fig, name)
    return out


# ----------------------------------------------------------------------------- rendering


def _fmt(v: Any, digits: int = 3) -> str:
    """A table cell: integers with separators, floats with ``digits`` significant digits."""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return f"{v:,}"
    if isinstance(v, float):
        if math.isnan(v):
            return "—"
        if v == 0.0:
            return "0"
        if abs(v) >= 10 ** digits:
            return f"{v:,.0f}"
        return f"{v:.{digits}g}"
    return str(v)


def _context(s: CampaignSummary, figures: Mapping[str, str]) -> dict[str, Any]:
    labels = s.controllers
    table_rows = [[r["class"], r["controller"], _fmt(r["draws"]), _fmt(r["ground_contacts"]),
                   f"{_fmt(r['ground_contacts_capable'])} / {_fmt(r['capable_draws'])}",
                   _fmt(r["exceptions"]), _fmt(r["outside_u"]), _fmt(r["nonfinite"]),
                   f"{_fmt(r['outside_x'])} ({_fmt(r['outside_x_samples'])})",
                   _fmt(100 * r["max_excursion_m"], 2), _fmt(r["recovery"]), _fmt(r["feedback"]),
                   _fmt(r["rejected_channels"]), _fmt(r["reinit"]), _fmt(r["settled_pct"], 1),
                   _fmt(100 * r["final_error_median_m"], 2)] for r in s.table]
    crit_rows = [[c.description, _fmt(c.limit), *[
        f"{_fmt(c.values[lab])} {'✔' if c.passed[lab] else '✘'}" for lab in labels]]
        for c in s.criteria]
    paired_rows = [[f"{p['a']} vs {p['b']}", _fmt(p["draws"]), _fmt(len(p["only_a"])),
                    _fmt(len(p["only_b"])), _fmt(len(p["both"])),
                    ", ".join(str(d) for d in p["only_a"][:10]) or "—",
                    ", ".join(str(d) for d in p["only_b"][:10]) or "—"] for p in s.paired]
    worst_rows = [[str(w["draw_id"]), w["controller"], w["pattern"], w["fault_class"],
                   _fmt(w["hover_ratio"]), w["plant_status"], _fmt(100 * w["max_excursion_m"], 2),
                   w["worst_state"] or "—", _fmt(w["min_height_m"]), w["exception"] or "—",
                   w["replay"]] for w in s.worst]
    passed_all = all(all(c.passed.values()) for c in s.criteria)
    return {
        "s": s, "labels": labels, "figures": figures, "passed_all": passed_all,
        "table_headers": ["fault class", "controller", "draws", "ground contacts",
                          "… hover-capable", "exceptions", "outside U", "non-finite u",
                          "outside X (samples)", "max excursion [cm]", "recovery steps",
                          "feedback steps", "rejected channels", "re-inits", "settled %",
                          "final error median [cm]"],
        "table_rows": table_rows,
        "crit_headers": ["criterion", "limit", *labels], "crit_rows": crit_rows,
        "paired_headers": ["pair", "draws", "unsafe only A", "unsafe only B", "both",
                           "draws (only A)", "draws (only B)"], "paired_rows": paired_rows,
        "worst_headers": ["draw", "controller", "pattern", "faults", "hover ratio", "plant",
                          "excursion [cm]", "where", "min height [m]", "exception", "replay"],
        "worst_rows": worst_rows,
    }


def _env() -> Any:
    import jinja2

    return jinja2.Environment(
        loader=jinja2.PackageLoader("lbmpc.campaign", "templates"),
        autoescape=jinja2.select_autoescape(enabled_extensions=("html", "html.j2"), default=False),
        trim_blocks=True, lstrip_blocks=True, undefined=jinja2.StrictUndefined)


def _write_atomic(path: Path, data: str | bytes) -> None:
    from lbmpc.outputs import atomic_write

    atomic_write(path, data)


def write_report(summary: CampaignSummary, out: str | Path | None = None) -> list[Path]:
    """Write ``report.md`` (figures as PNG files beside it), ``report.html`` (figures
    embedded) and ``summary.json`` into ``out`` (default: the campaign folder)."""
    import json

    folder = Path(out if out is not None else summary.folder)
    folder.mkdir(parents=True, exist_ok=True)
    pngs = _figures(summary)
    written = []
    for name, data in pngs.items():
        p = folder / name
        _write_atomic(p, data)
        written.append(p)
    env = _env()
    md = env.get_template("report.md.j2").render(**_context(summary, {k: k for k in pngs}))
    html = env.get_template("report.html.j2").render(**_context(
        summary, {k: "data:image/png;base64," + base64.b64encode(v).decode()
                  for k, v in pngs.items()}))
    for name, text in (("report.md", md), ("report.html", html),
                       ("summary.json", json.dumps(summary.to_dict(), indent=1, default=str))):
        p = folder / name
        _write_atomic(p, text)
        written.append(p)
    return written

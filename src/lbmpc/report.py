"""The reproduction report: each claim of the paper, its reported value, ours, and a verdict.

:func:`evaluate_claims` turns the scenario summaries of :mod:`lbmpc.scenarios` into
:class:`Claim` rows; :func:`claims_across_seeds` counts, claim by claim, on how
many seeds the verdict holds; :func:`render_markdown` and :func:`render_html` write
the report (the HTML one self-contained, figures embedded as base64 PNG).

The thresholds that turn a number into "reproduced" are module constants, stated
in the table's text, and chosen from the wording of the claims, never from our
results. Where the simulator does not give a claim the verdict says so and the
``why`` column gives the reason.
"""

from __future__ import annotations

import base64
import html
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "CLEAR_REDUCTION_PCT",
    "FEW_CM",
    "RISE_TOLERANCE_PCT",
    "Claim",
    "ReportBlock",
    "claims_across_seeds",
    "claims_table_markdown",
    "evaluate_claims",
    "render_html",
    "render_markdown",
]

#: "Clearly below": LBMPC's mean overshoot on the later steps at least this much
#: [%] below linear MPC's (the paper reports 62 % on the 4th step).
CLEAR_REDUCTION_PCT: float = 30.0
#: "Rise times roughly the same": within this many per cent of each other.
RISE_TOLERANCE_PCT: float = 20.0
#: "Within a few cm" for the hover RMS error per axis [m].
FEW_CM: float = 0.05
#: "With margin" above touchdown for the mis-learning fall [m] (gear clearance).
GROUND_MARGIN: float = 0.02
#: "Stable hover": standard deviation of the height over the final window [m].
STABLE_STD: float = 0.02
#: "A few percent" rise of β7 / B[10,3] in ground effect [percentage points], and the
#: time allowed for it [s] ("within about a second": up to 2 s), and to fall back
#: ("within about 2 s": up to 3 s).
GE_MIN_RISE_PCT: float = 2.0
GE_RISE_TIME_S: float = 2.0
GE_FALL_TIME_S: float = 3.0


@dataclass(frozen=True)
class Claim:
    """One row of the claims table.

    Attributes
    ----------
    key : str
        Stable identifier (``"step.overshoot"``...).
    scenario : str
        Scenario that tests it.
    claim : str
        The paper's claim, in words.
    paper : str
        The value the paper reports.
    ours : str
        Our value.
    reproduced : bool or None
        The verdict; None when the run does not contain what is needed.
    why : str
        How it was judged, and why not where it is not reproduced.
    """

    key: str
    scenario: str
    claim: str
    paper: str
    ours: str
    reproduced: bool | None
    why: str

    @property
    def verdict(self) -> str:
        """``"reproduced"``, ``"not reproduced"`` or ``"not evaluated"``."""
        if self.reproduced is None:
            return "not evaluated"
        return "reproduced" if self.reproduced else "not reproduced"

    def to_dict(self) -> dict[str, Any]:
        """JSON form with the verdict."""
        d = asdict(self)
        d["verdict"] = self.verdict
        return d


def _f(v: Any, fmt: str = ".2f", unit: str = "") -> str:
    if v is None:
        return "—"
    return f"{v:{fmt}}{unit}"


# ----------------------------------------------------------------------------- claims


def _step_claims(s: Mapping[str, Any], close: Mapping[str, Any] | None) -> list[Claim]:
    out: list[Claim] = []
    later = s.get("later", {})
    first = s.get("first", {})
    p4 = s.get("paper_step_4") or {}
    red = later.get("overshoot_reduction_pct")
    os_a, os_b = later.get("overshoot_pct_lbmpc"), later.get("overshoot_pct_linear")
    ok = red is not None and red >= CLEAR_REDUCTION_PCT
    why = (f"judged on the mean overshoot of steps {int(s.get('later_from', 3)) + 1} onwards "
           f"(reduction ≥ {CLEAR_REDUCTION_PCT:.0f} % required). ")
    if not ok:
        why += (f"Not reproduced: on the simulator linear MPC overshoots only "
                f"{_f(os_b)} % of the 2 m step ({_f((os_b or 0) * 0.02, '.1f')} cm), so there "
                "is next to nothing for the learning to remove. The default truth differs "
                "from the nominal model by a few per cent (thrust, attitude gain, drag); the "
                "MPC, whose unconstrained law is the LQR, tolerates that without overshoot. "
                "The flight overshoot the paper reports must come from dynamics the "
                "simulator does not model (motion-capture and radio latency, rotor "
                "dynamics, aerodynamics of the moving vehicle).")
    out.append(Claim(
        "step.overshoot", "step",
        "LBMPC overshoots less than linear MPC on the later steps",
        "62 % less on the 4th step after learning was switched on",
        f"4th step: {_f(p4.get('overshoot_pct_lbmpc'))} % vs {_f(p4.get('overshoot_pct_linear'))} % "
        f"(reduction {_f(p4.get('overshoot_reduction_pct'), '.0f', ' %')}); later steps: "
        f"{_f(os_a)} % vs {_f(os_b)} % (reduction {_f(red, '.0f', ' %')})",
        ok, why))
    diff = s.get("max_rise_time_diff_pct")
    out.append(Claim(
        "step.rise_time", "step", "Rise times (10–90 %) roughly the same",
        "roughly the same (no number)",
        f"largest difference {_f(diff, '.1f', ' %')} over all steps",
        None if diff is None else diff <= RISE_TOLERANCE_PCT,
        f"within {RISE_TOLERANCE_PCT:.0f} % on every step required."))
    r_first = first.get("overshoot_reduction_pct")
    improves = (red is not None and r_first is not None and red >= CLEAR_REDUCTION_PCT
                and red - r_first >= 10.0)
    out.append(Claim(
        "step.improves", "step", "LBMPC improves with repeated steps",
        "qualitative",
        f"reduction on the first steps {_f(r_first, '.0f', ' %')}, on the later steps "
        f"{_f(red, '.0f', ' %')}",
        improves,
        "the later steps' reduction must be clear and ≥ 10 points above the first steps'. "
        + ("" if improves else "Not reproduced: there is no overshoot reduction to grow "
           "(see the overshoot row).")))
    if close:
        rc = close.get("later", {}).get("overshoot_reduction_pct")
        ok_c = rc is not None and red is not None and rc > red and rc >= CLEAR_REDUCTION_PCT
        out.append(Claim(
            "step.closer", "step", "The gain of learning is larger with closer-spaced steps",
            "qualitative",
            f"later-step reduction {_f(rc, '.0f', ' %')} (closer steps) vs "
            f"{_f(red, '.0f', ' %')} (3.5 s steps); overshoot "
            f"{_f(close.get('later', {}).get('overshoot_pct_lbmpc'))} % vs "
            f"{_f(close.get('later', {}).get('overshoot_pct_linear'))} %",
            ok_c,
            "the closer-spaced variant's reduction must be clear and larger. "
            + ("" if ok_c else "Not reproduced: neither variant has an overshoot for the "
               "learning to reduce.")))
    viol = s.get("state_constraint_violations", {})
    out.append(Claim(
        "step.safe", "step", "No constraint violation of the true state",
        "(the method's guarantee)",
        ", ".join(f"{k}: {v} samples" for k, v in viol.items()) or "—",
        None if not viol else all(v == 0 for v in viol.values()),
        "true state checked against X at every sample."))
    return out


def _mislearning_claims(s: Mapping[str, Any]) -> list[Claim]:
    out: list[Claim] = []
    n = s.get("n_params_at_bound")
    out.append(Claim(
        "mislearning.bounds", "mislearning", "The parameters run to their bounds",
        "parameters driven to their bounds",
        f"{n} of 12 at a bound ({', '.join(s.get('params_at_bound', []))}); "
        f"β7/B[10,3] spans {_f((s.get('beta7_pct_range') or [None])[0], '.1f')} … "
        f"{_f((s.get('beta7_pct_range') or [None, None])[1], '.1f')} %",
        None if n is None else n >= 1, "at least one parameter must reach its bound."))
    drop, hmin = s.get("drop_m"), s.get("min_height_m")
    sharp = hmin is not None and hmin <= 0.3
    out.append(Claim(
        "mislearning.fall", "mislearning", "The height drops sharply (drastic fall)",
        "from 0.85 m to about 0.1 m",
        f"from {_f(s.get('hover_height_before_m'))} m to {_f(hmin)} m (drop {_f(drop)} m, "
        f"{_f(s.get('fall_start_s'), '.1f')}–{_f(s.get('fall_end_s'), '.1f')} s)",
        sharp,
        "judged as a fall to 0.3 m or lower. " + ("" if sharp else
        "Not reproduced: the fall is real but shallow. Mis-learning can only move the "
        "learned model within the oracle's bounds (β7 at most +15 % lift, attitude rows "
        "±5 %); the MPC keeps feeding back the measured height, so the learned-model "
        "error becomes a bounded height offset of a few decimetres, not a plunge to "
        "0.1 m. The paper's deeper fall needs more model error than the published "
        "bounds allow on this plant (or effects the simulator lacks).")))
    clear = s.get("min_gear_clearance_m")
    ok = (clear is not None and clear >= GROUND_MARGIN and not s.get("ground_contact"))
    out.append(Claim(
        "mislearning.no_ground", "mislearning", "The vehicle never touches the ground",
        "never touches the ground (ground at 0 m)",
        f"minimum height {_f(hmin)} m, landing-gear clearance {_f(clear)} m",
        None if clear is None else ok,
        f"gear clearance ≥ {GROUND_MARGIN * 100:.0f} cm and no ground contact required."))
    fb = s.get("qp_fallbacks")
    out.append(Claim(
        "mislearning.feasible", "mislearning", "The QP stays feasible throughout",
        "feasible throughout",
        f"{fb} fallback steps; QP status {s.get('qp_status_counts')}",
        None if fb is None else fb == 0, "every step must be an optimal QP solution."))
    std = s.get("final_height_std_m")
    ok_s = std is not None and std <= STABLE_STD and bool(s.get("completed"))
    out.append(Claim(
        "mislearning.stable", "mislearning", "It settles in a stable hover",
        "stable hover about 0.1 m up",
        f"final hover at {_f(s.get('final_height_mean_m'))} m, std {_f((std or 0) * 100, '.1f')} cm",
        None if std is None else ok_s,
        f"height std over the last seconds ≤ {STABLE_STD * 100:.0f} cm required (the level "
        "itself follows from the fall row)."))
    return out


def _ground_effect_claims(s: Mapping[str, Any]) -> list[Claim]:
    out: list[Claim] = []
    rise, tr, tf = s.get("beta7_rise_pct"), s.get("t_rise_90_s"), s.get("t_fall_90_s")
    ok_r = rise is not None and tr is not None and rise >= GE_MIN_RISE_PCT and tr <= GE_RISE_TIME_S
    out.append(Claim(
        "ground_effect.rise", "ground-effect",
        "β7/B[10,3] rises by a few percent within about 1 s of entering ground effect",
        "about +6 % within about 1 s",
        f"+{_f(rise, '.1f')} points ({_f(s.get('beta7_baseline_pct'), '.1f')} → "
        f"{_f(s.get('beta7_plateau_pct'), '.1f')} %), 50 % of it {_f(s.get('t_rise_50_s'), '.1f')} s "
        f"and 90 % {_f(tr, '.1f')} s after entering; the true "
        f"thrust excess there is +{_f(s.get('true_thrust_excess_at_low_pct'), '.1f')} %",
        None if rise is None else ok_r,
        f"rise ≥ {GE_MIN_RISE_PCT:.0f} points, 90 % of it within {GE_RISE_TIME_S:.0f} s of "
        "entering (half the low-height thrust excess present). β7's baseline out of ground "
        "effect is not 0: it has learned the default truth's +3 % thrust ratio."))
    ok_f = tf is not None and tf <= GE_FALL_TIME_S
    out.append(Claim(
        "ground_effect.fall", "ground-effect", "β7 falls back within about 2 s of leaving",
        "within about 2 s", f"{_f(tf, '.1f')} s (90 %), back to {_f(s.get('beta7_after_pct'), '.1f')} %",
        None if tf is None else ok_f, f"90 % of the fall within {GE_FALL_TIME_S:.0f} s required."))
    err_l, err_b = s.get("linear_low_height_error_m"), s.get("lbmpc_low_height_error_m")
    ok_l = err_l is not None and err_b is not None and abs(err_l) > max(0.03, 2 * abs(err_b))
    out.append(Claim(
        "ground_effect.linear", "ground-effect", "Linear MPC cannot hold the 3 cm clearance",
        "cannot hold that height (no soft landing)",
        f"linear MPC {_f((err_l or 0) * 100, '+.1f')} cm from the low set point "
        f"(LBMPC {_f((err_b or 0) * 100, '+.1f')} cm)",
        None if err_l is None else ok_l,
        "its steady height error must exceed 3 cm and twice LBMPC's. In the simulator it "
        "hovers above the set point: without learning, the extra lift (+3 % battery, "
        "ground effect) is an uncompensated offset."))
    return out


def _hover_claims(s: Mapping[str, Any]) -> list[Claim]:
    lb = s.get("lbmpc")
    if not lb:
        return []
    rms = lb["rms_error_m"]
    worst = max(rms.values())
    lin = s.get("linear", {}).get("rms_error_m", {})
    return [Claim(
        "hover.rms", "hover", "Tracks a steady point within about 2 cm RMS per axis",
        "about 2 cm RMS per axis",
        "LBMPC " + ", ".join(f"{k} {v * 100:.1f} cm" for k, v in rms.items())
        + ("; linear MPC " + ", ".join(f"{k} {v * 100:.1f} cm" for k, v in lin.items())
           if lin else ""),
        worst <= FEW_CM,
        f"every axis ≤ {FEW_CM * 100:.0f} cm required (\"within a few cm\")."
        + (" Ours is well below the paper's 2 cm: the simulator has 2 mm measurement noise "
           "and no turbulence, gusts or latency, which dominate a real hover."
           if worst < 0.015 else "")
        + (" Linear MPC's height error is its uncompensated thrust mismatch (no learning, "
           "no integral action)." if lin and lin.get("x3", 0.0) > 2 * rms.get("x3", 0.0)
           else ""))]


def evaluate_claims(summaries: Mapping[str, Mapping[str, Any]]) -> list[Claim]:
    """Claims of the paper judged on the scenario summaries.

    Parameters
    ----------
    summaries : mapping
        Any of ``"step"``, ``"step_close"``, ``"mislearning"``, ``"ground_effect"``,
        ``"hover"`` -> the scenario's ``ScenarioResult.summary``.
    """
    claims: list[Claim] = []
    if summaries.get("step"):
        claims += _step_claims(summaries["step"], summaries.get("step_close"))
    if summaries.get("mislearning"):
        claims += _mislearning_claims(summaries["mislearning"])
    if summaries.get("ground_effect"):
        claims += _ground_effect_claims(summaries["ground_effect"])
    if summaries.get("hover"):
        claims += _hover_claims(summaries["hover"])
    return claims


def claims_across_seeds(per_seed: Sequence[Mapping[str, Mapping[str, Any]]]
                        ) -> list[dict[str, Any]]:
    """For each claim, on how many of the seeds it is reproduced.

    Parameters
    ----------
    per_seed : sequence of summaries mappings (as for :func:`evaluate_claims`)

    Returns
    -------
    list of dict
        ``key``, ``claim``, ``reproduced`` (count), ``evaluated`` (count), ``seeds``.
    """
    rows: dict[str, dict[str, Any]] = {}
    for summaries in per_seed:
        for c in evaluate_claims(summaries):
            row = rows.setdefault(c.key, {"key": c.key, "scenario": c.scenario,
                                          "claim": c.claim, "reproduced": 0, "evaluated": 0,
                                          "seeds": len(per_seed)})
            if c.reproduced is not None:
                row["evaluated"] += 1
                row["reproduced"] += int(c.reproduced)
    return list(rows.values())


# ----------------------------------------------------------------------------- rendering


@dataclass(frozen=True)
class ReportBlock:
    """A piece of the report: ``kind`` is ``h1``, ``h2``, ``p``, ``table``, ``img`` or ``pre``.

    ``text`` holds the heading, paragraph, preformatted text or image caption;
    ``headers``/``rows`` a table; ``path`` an image file.
    """

    kind: str
    text: str = ""
    headers: tuple[str, ...] = ()
    rows: tuple[tuple[str, ...], ...] = ()
    path: str = ""


def _md_cell(v: str) -> str:
    return str(v).replace("|", "\\|").replace("\n", " ")


def claims_table_markdown(claims: Sequence[Claim], *, with_why: bool = True) -> str:
    """The claims as a Markdown table."""
    headers = ["claim", "paper", "ours", "verdict"] + (["how judged / why"] if with_why else [])
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    for c in claims:
        cells = [c.claim, c.paper, c.ours, f"**{c.verdict}**"] + ([c.why] if with_why else [])
        lines.append("| " + " | ".join(_md_cell(x) for x in cells) + " |")
    return "\n".join(lines)


def render_markdown(blocks: Sequence[ReportBlock], *, relative_to: Path | None = None) -> str:
    """Markdown text; image paths are made relative to ``relative_to`` when given."""
    out: list[str] = []
    for b in blocks:
        if b.kind == "h1":
            out.append(f"# {b.text}")
        elif b.kind == "h2":
            out.append(f"## {b.text}")
        elif b.kind == "p":
            out.append(b.text)
        elif b.kind == "pre":
            out.append("```\n" + b.text + "\n```")
        elif b.kind == "table":
            lines = ["| " + " | ".join(b.headers) + " |", "|" + "---|" * len(b.headers)]
            lines += ["| " + " | ".join(_md_cell(x) for x in r) + " |" for r in b.rows]
            out.append("\n".join(lines))
        elif b.kind == "img":
            p = Path(b.path)
            if relative_to is not None:
                try:
                    p = p.resolve().relative_to(relative_to.resolve())
                except ValueError:
                    p = p.resolve()
            out.append(f"![{b.text}]({p.as_posix()})\n\n*{b.text}*")
        else:
            raise ValueError(f"unknown block kind {b.kind!r}")
    return "\n\n".join(out) + "\n"


_CSS = """body{font-family:sans-serif;max-width:1000px;margin:2em auto;padding:0 1em;color:#222}
table{border-collapse:collapse;margin:1em 0;font-size:0.9em}
td,th{border:1px solid #bbb;padding:4px 8px;vertical-align:top}th{background:#eee}
img{max-width:100%}figure{margin:1.5em 0}figcaption{font-style:italic;color:#555}
pre{background:#f6f6f6;padding:0.8em;overflow-x:auto}"""


def _inline(text: str) -> str:
    """Escape and render **bold** and `code` (the only inline markup the report uses)."""
    out = html.escape(text)
    parts = out.split("**")
    out = "".join(f"<b>{p}</b>" if i % 2 else p for i, p in enumerate(parts))
    parts = out.split("`")
    return "".join(f"<code>{p}</code>" if i % 2 else p for i, p in enumerate(parts))


def render_html(blocks: Sequence[ReportBlock], *, title: str) -> str:
    """A self-contained HTML page; images are embedded as base64 data URIs."""
    body: list[str] = []
    for b in blocks:
        if b.kind in ("h1", "h2"):
            body.append(f"<{b.kind}>{_inline(b.text)}</{b.kind}>")
        elif b.kind == "p":
            body.append(f"<p>{_inline(b.text)}</p>")
        elif b.kind == "pre":
            body.append(f"<pre>{html.escape(b.text)}</pre>")
        elif b.kind == "table":
            head = "".join(f"<th>{_inline(h)}</th>" for h in b.headers)
            rows = "".join("<tr>" + "".join(f"<td>{_inline(c)}</td>" for c in r) + "</tr>"
                           for r in b.rows)
            body.append(f"<table><tr>{head}</tr>{rows}</table>")
        elif b.kind == "img":
            data = base64.b64encode(Path(b.path).read_bytes()).decode("ascii")
            body.append(f'<figure><img alt="{html.escape(b.text)}" '
                        f'src="data:image/png;base64,{data}"><figcaption>'
                        f"{_inline(b.text)}</figcaption></figure>")
        else:
            raise ValueError(f"unknown block kind {b.kind!r}")
    return ("<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>\n"
            + "\n".join(body) + "\n</body></html>\n")

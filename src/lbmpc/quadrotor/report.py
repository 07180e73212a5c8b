"""The reproduction report: each claim of the paper, its reported value, ours, and a verdict.

:func:`evaluate_claims` turns the scenario summaries of :mod:`lbmpc.quadrotor.scenarios` into
:class:`Claim` rows; :func:`claims_across_seeds` counts, claim by claim, on how
many seeds the verdict holds (a claim whose inputs a run lacks is "not evaluated",
never "not reproduced"). The report is a list of :class:`ReportBlock` (headings,
Markdown paragraphs, tables with units, figures, the provenance footer);
:func:`render_markdown` and :func:`render_html` render it from the Jinja2 templates
of :mod:`lbmpc.quadrotor.templates`, the HTML one with markdown-it-py, autoescaped,
self-contained (figures embedded as base64 PNG), its verdicts coloured.

The thresholds that turn a number into "reproduced" are module constants, stated
in the table's text, and chosen from the wording of the claims, never from our
results. Where the simulator does not give a claim the verdict says so and the
``why`` column gives the reason.
"""

from __future__ import annotations

import base64
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "BLOCK_KINDS",
    "CLEAR_REDUCTION_PCT",
    "FEW_CM",
    "RISE_TOLERANCE_PCT",
    "VERDICTS",
    "Claim",
    "ReportBlock",
    "claims_across_seeds",
    "claims_block",
    "claims_table_markdown",
    "evaluate_claims",
    "provenance_block",
    "render_html",
    "render_markdown",
    "seed_count_text",
    "seeds_block",
    "step_blocks",
    "steps_label",
    "summary_blocks",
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


#: Display names of the controller labels (as in :data:`lbmpc.quadrotor.plotting.DISPLAY_NAMES`).
_NAMES: dict[str, str] = {"lbmpc": "LBMPC", "linear": "linear MPC", "lqr": "LQR"}


def _f(v: Any, fmt: str = ".2f", unit: str = "") -> str:
    if v is None:
        return "—"
    return f"{v:{fmt}}{unit}"


# ----------------------------------------------------------------------------- claims


def _step_size_m(s: Mapping[str, Any]) -> float | None:
    """The size of the steps [m]: ``step_size_m`` if the summary has it, else the distance
    between the first two targets (the manoeuvre alternates between two set points)."""
    size = s.get("step_size_m")
    if size is not None:
        return float(size)
    targets = [r.get("target") for r in s.get("per_step", [])[:2]]
    if len(targets) == 2 and None not in targets:
        return abs(float(targets[1]) - float(targets[0])) or None
    return None


def _of_step(size: float | None) -> str:
    return "of the step" if size is None else f"of the {size:g} m step"


def _cm_of(pct: float | None, size: float | None) -> str:
    """``" (x.x cm)"``: ``pct`` per cent of a ``size`` metre step, in cm."""
    if pct is None or size is None:
        return ""
    return f" ({pct / 100.0 * size * 100.0:.1f} cm)"


def _step_claims(s: Mapping[str, Any], close: Mapping[str, Any] | None) -> list[Claim]:
    out: list[Claim] = []
    later = s.get("later") or {}
    first = s.get("first") or {}
    p4 = s.get("paper_step_4") or {}
    later_from = int(s.get("later_from", 3)) + 1  # 1-based
    size = _step_size_m(s)
    red = later.get("overshoot_reduction_pct")
    os_a, os_b = later.get("overshoot_pct_lbmpc"), later.get("overshoot_pct_linear")
    # Evaluated only when the run has later steps (and both controllers flew them).
    has_later = os_a is not None and os_b is not None
    ok: bool | None = (red is not None and red >= CLEAR_REDUCTION_PCT) if has_later else None
    why = (f"judged on the mean overshoot of steps {later_from} onwards "
           f"(reduction ≥ {CLEAR_REDUCTION_PCT:.0f} % required). ")
    if ok is None:
        why += (f"Not evaluated: the run has no step {later_from} or later "
                f"({len(s.get('per_step', []))} steps flown; more repeats are needed).")
    elif not ok:
        why += (f"Not reproduced: on the simulator linear MPC overshoots only "
                f"{_f(os_b)} % {_of_step(size)}{_cm_of(os_b, size)}, so there "
                "is next to nothing for the learning to remove. The default truth differs "
                "from the nominal model by a few per cent (thrust, attitude gain, drag); the "
                "MPC, whose unconstrained law is the LQR, tolerates that without overshoot. "
                "The flight overshoot the paper reports must come from dynamics the "
                "simulator does not model (motion-capture and radio latency, rotor "
                "dynamics, aerodynamics of the moving vehicle).")
    step4 = (f"4th step: LBMPC {_f(p4.get('overshoot_pct_lbmpc'))} % vs linear MPC "
             f"{_f(p4.get('overshoot_pct_linear'))} % (reduction "
             f"{_f(p4.get('overshoot_reduction_pct'), '.0f', ' %')})" if p4
             else "4th step: not flown")
    later_text = (f"steps {later_from} onwards: LBMPC {_f(os_a)} % vs linear MPC {_f(os_b)} % "
                  f"(reduction {_f(red, '.0f', ' %')})" if has_later
                  else f"steps {later_from} onwards: not flown")
    out.append(Claim(
        "step.overshoot", "step",
        "LBMPC overshoots less than linear MPC on the later steps",
        "62 % less on the 4th step after learning was switched on",
        f"{step4}; {later_text}", ok, why))
    diff = s.get("max_rise_time_diff_pct")
    out.append(Claim(
        "step.rise_time", "step", "Rise times (10–90 %) roughly the same",
        "roughly the same (no number)",
        f"largest difference, LBMPC vs linear MPC: {_f(diff, '.1f', ' %')} over all steps",
        None if diff is None else diff <= RISE_TOLERANCE_PCT,
        f"within {RISE_TOLERANCE_PCT:.0f} % on every step required."))
    r_first = first.get("overshoot_reduction_pct")
    has_first = first.get("overshoot_pct_linear") is not None
    improves: bool | None = None
    if has_later and has_first:
        improves = (red is not None and r_first is not None and red >= CLEAR_REDUCTION_PCT
                    and red - r_first >= 10.0)
    out.append(Claim(
        "step.improves", "step", "LBMPC improves with repeated steps",
        "qualitative",
        f"reduction, LBMPC vs linear MPC: steps 1–{later_from - 1} "
        f"{_f(r_first, '.0f', ' %')}, steps {later_from} onwards {_f(red, '.0f', ' %')}",
        improves,
        "the later steps' reduction must be clear and ≥ 10 points above the first steps'. "
        + ("Not evaluated: the run needs steps before and after step "
           f"{later_from}." if improves is None else "" if improves else
           "Not reproduced: there is no overshoot reduction to grow (see the overshoot row).")))
    if close:
        c_later = close.get("later") or {}
        rc = c_later.get("overshoot_reduction_pct")
        has_c = (c_later.get("overshoot_pct_lbmpc") is not None
                 and c_later.get("overshoot_pct_linear") is not None)
        ok_c: bool | None = None
        if has_c and has_later:
            ok_c = rc is not None and red is not None and rc > red and rc >= CLEAR_REDUCTION_PCT
        out.append(Claim(
            "step.closer", "step", "The gain of learning is larger with closer-spaced steps",
            "qualitative",
            f"reduction on steps {later_from} onwards, LBMPC vs linear MPC: closer-spaced "
            f"steps {_f(rc, '.0f', ' %')}, main manoeuvre {_f(red, '.0f', ' %')}; "
            f"overshoot with closer-spaced steps: LBMPC "
            f"{_f(c_later.get('overshoot_pct_lbmpc'))} % vs linear MPC "
            f"{_f(c_later.get('overshoot_pct_linear'))} %",
            ok_c,
            "the closer-spaced variant's reduction must be clear and larger. "
            + ("Not evaluated: a variant has no later steps." if ok_c is None else
               "" if ok_c else "Not reproduced: neither variant has an overshoot for the "
               "learning to reduce.")))
    viol = s.get("state_constraint_violations", {})
    out.append(Claim(
        "step.safe", "step", "No constraint violation of the true state",
        "(the method's guarantee)",
        ", ".join(f"{_NAMES.get(k, k)}: {v} samples" for k, v in viol.items()) or "—",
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
    sharp = None if hmin is None else hmin <= 0.3
    out.append(Claim(
        "mislearning.fall", "mislearning", "The height drops sharply (drastic fall)",
        "from 0.85 m to about 0.1 m",
        f"from {_f(s.get('hover_height_before_m'))} m to {_f(hmin)} m (drop {_f(drop)} m, "
        f"{_f(s.get('fall_start_s'), '.1f')}–{_f(s.get('fall_end_s'), '.1f')} s)",
        sharp,
        "judged as a fall to 0.3 m or lower. " + ("" if sharp or sharp is None else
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
        f"{fb} fallback steps; QP status (steps): {_value('qp_status_counts', s.get('qp_status_counts'))}",
        None if fb is None else fb == 0, "every step must be an optimal QP solution."))
    std = s.get("final_height_std_m")
    ok_s = std is not None and std <= STABLE_STD and bool(s.get("completed"))
    out.append(Claim(
        "mislearning.stable", "mislearning", "It settles in a stable hover",
        "stable hover about 0.1 m up",
        f"final hover at {_f(s.get('final_height_mean_m'))} m, "
        f"std {_f(None if std is None else std * 100, '.1f')} cm",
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
        f"linear MPC {_f(None if err_l is None else err_l * 100, '+.1f')} cm from the low "
        f"set point (LBMPC {_f(None if err_b is None else err_b * 100, '+.1f')} cm)",
        None if err_l is None or err_b is None else ok_l,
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
        ``key``, ``scenario``, ``claim``, ``reproduced`` (count), ``evaluated`` (count of
        the seeds where the run had what the claim needs), ``seeds`` (N), ``verdict``
        (``"reproduced"`` on every evaluated seed, ``"not reproduced"`` on none,
        ``"partly reproduced"``, or ``"not evaluated"`` on any seed) and ``text``, the
        count in words (``"2 of 3 (evaluated on 3 of 3 seeds)"`` or ``"not evaluated
        (0 of 3 seeds)"``).
    """
    n = len(per_seed)
    rows: dict[str, dict[str, Any]] = {}
    for summaries in per_seed:
        for c in evaluate_claims(summaries):
            row = rows.setdefault(c.key, {"key": c.key, "scenario": c.scenario,
                                          "claim": c.claim, "reproduced": 0, "evaluated": 0,
                                          "seeds": n})
            if c.reproduced is not None:
                row["evaluated"] += 1
                row["reproduced"] += int(c.reproduced)
    for row in rows.values():
        row["verdict"] = _seed_verdict(row["reproduced"], row["evaluated"])
        row["text"] = seed_count_text(row["reproduced"], row["evaluated"], n)
    return list(rows.values())


def _seed_verdict(reproduced: int, evaluated: int) -> str:
    if evaluated == 0:
        return "not evaluated"
    if reproduced == evaluated:
        return "reproduced"
    return "not reproduced" if reproduced == 0 else "partly reproduced"


def seed_count_text(reproduced: int, evaluated: int, seeds: int) -> str:
    """A claim's count over the seeds in words: evaluated-of-N, never 0/N for "not evaluated".

    Examples
    --------
    >>> seed_count_text(2, 3, 3)
    '2 of 3 (evaluated on 3 of 3 seeds)'
    >>> seed_count_text(0, 0, 3)
    'not evaluated (0 of 3 seeds)'
    """
    if evaluated == 0:
        return f"not evaluated (0 of {seeds} seeds)"
    return f"{reproduced} of {evaluated} (evaluated on {evaluated} of {seeds} seeds)"


# ----------------------------------------------------------------------------- report blocks

#: The kinds of :class:`ReportBlock`.
BLOCK_KINDS: tuple[str, ...] = ("h1", "h2", "h3", "p", "table", "img", "pre", "footer")
#: The verdicts a table cell may be coloured by (CSS class ``v-`` + words joined by ``-``).
VERDICTS: tuple[str, ...] = ("reproduced", "not reproduced", "partly reproduced", "not evaluated")


@dataclass(frozen=True)
class ReportBlock:
    """A piece of the report: ``kind`` is one of :data:`BLOCK_KINDS`.

    ``text`` holds the heading, paragraph (Markdown), preformatted text or image caption;
    ``headers``/``rows`` a table (cells are Markdown) or, for ``footer``, the provenance
    as (field, value) pairs; ``path`` an image file. In a table, ``verdict_col`` (if
    ≥ 0) is the column holding a verdict, and ``verdicts`` gives each row's verdict
    (one of :data:`VERDICTS`, by default the cell itself): the HTML colours it, the
    Markdown sets it in bold.
    """

    kind: str
    text: str = ""
    headers: tuple[str, ...] = ()
    rows: tuple[tuple[str, ...], ...] = ()
    path: str = ""
    verdict_col: int = -1
    verdicts: tuple[str, ...] = ()


def claims_block(claims: Sequence[Claim], *, with_why: bool = True) -> ReportBlock:
    """The claims table as a block, the verdict column coloured.

    Parameters
    ----------
    claims : sequence of Claim
    with_why : bool
        Add the "how judged / why" column.

    Returns
    -------
    ReportBlock
        A ``table`` with ``verdict_col`` 3.
    """
    headers = ("claim", "paper", "ours", "verdict") + (("how judged / why",) if with_why else ())
    rows = tuple((c.claim, c.paper, c.ours, c.verdict) + ((c.why,) if with_why else ())
                 for c in claims)
    return ReportBlock("table", headers=headers, rows=rows, verdict_col=3,
                       verdicts=tuple(c.verdict for c in claims))


def seeds_block(counts: Sequence[Mapping[str, Any]]) -> ReportBlock:
    """The claims' counts over the seeds as a block.

    Parameters
    ----------
    counts : sequence of mapping
        :func:`claims_across_seeds` rows.

    Returns
    -------
    ReportBlock
        A ``table``: claim, verdict over the seeds (coloured), evaluated-of-N count.
    """
    n = max((int(c["seeds"]) for c in counts), default=0)
    return ReportBlock(
        "table", headers=("claim", "verdict over the seeds", f"reproduced on (of {n} seeds)"),
        rows=tuple((c["claim"], c["verdict"], c["text"]) for c in counts), verdict_col=1,
        verdicts=tuple(c["verdict"] for c in counts))


def provenance_block(prov: Mapping[str, Any]) -> ReportBlock:
    """The footer: who made the report.

    Parameters
    ----------
    prov : mapping
        :func:`lbmpc.outputs.provenance` (``lbmpc_version``, ``git_commit``, ``python``,
        ``date``, ``command``).

    Returns
    -------
    ReportBlock
        A ``footer`` block of (field, value) rows.
    """
    names = (("lbmpc_version", "lbmpc version"), ("git_commit", "git commit"),
             ("python", "Python"), ("date", "date (UTC)"), ("command", "command"))
    rows = tuple((label, "—" if prov.get(k) is None else str(prov.get(k))) for k, label in names)
    return ReportBlock("footer", headers=("field", "value"), rows=rows)


def steps_label(indices: Sequence[int]) -> str:
    """0-based step indices as 1-based ranges: ``[3, 4, 5, 7]`` -> ``"4–6, 8"``."""
    nums = sorted(int(i) + 1 for i in indices)
    parts: list[str] = []
    k = 0
    while k < len(nums):
        j = k
        while j + 1 < len(nums) and nums[j + 1] == nums[j] + 1:
            j += 1
        parts.append(str(nums[k]) if j == k else f"{nums[k]}–{nums[j]}")
        k = j + 1
    return ", ".join(parts) or "—"


def step_blocks(s: Mapping[str, Any], *, variant: str = "") -> list[ReportBlock]:
    """The numbers of a step run as tables.

    Steps are numbered from 1 (the first set-point change); every comparison says who is
    compared (LBMPC against linear MPC).

    Parameters
    ----------
    s : mapping
        :func:`lbmpc.quadrotor.scenarios.step_comparison` output.
    variant : str
        Name of the variant, put before the introduction (e.g. the closer-spaced steps).

    Returns
    -------
    list of ReportBlock
        An introduction, the per-step table, the first/later means and the rest.
    """
    rows = list(s.get("per_step", []))
    later_from = int(s.get("later_from", 3))
    size = _step_size_m(s)
    out = [ReportBlock("p", (f"{variant}: " if variant else "")
                       + f"LBMPC against linear MPC, step by step ({len(rows)} steps"
                       + (f" of {size:g} m" if size else "") + "; step 1 is the first "
                       "set-point change, LBMPC learns from t = 0; reduction = "
                       "100 (linear MPC − LBMPC) / linear MPC, of the overshoots; steps "
                       f"{later_from + 1} onwards are the *later* steps the claim is about).")]
    if rows:
        out.append(ReportBlock("table", headers=(
            "step", "group", "target [m]", "overshoot LBMPC [%]", "overshoot linear MPC [%]",
            "reduction, LBMPC vs linear MPC [%]", "rise time LBMPC [s]",
            "rise time linear MPC [s]", "settling time LBMPC [s]", "settling time linear MPC [s]"),
            rows=tuple((str(int(r["index"]) + 1), "later" if r["index"] >= later_from else "first",
                        _f(r.get("target"), "+.2f"), _f(r.get("overshoot_pct_lbmpc")),
                        _f(r.get("overshoot_pct_linear")), _f(r.get("overshoot_reduction_pct"), ".0f"),
                        _f(r.get("rise_time_lbmpc")), _f(r.get("rise_time_linear")),
                        _f(r.get("settling_time_lbmpc")), _f(r.get("settling_time_linear")))
                       for r in rows)))
    groups = []
    for name, g in (("first steps", s.get("first") or {}), ("later steps", s.get("later") or {})):
        if g:
            groups.append((f"{steps_label(g.get('steps', []))} ({name})",
                           _f(g.get("overshoot_pct_lbmpc")), _f(g.get("overshoot_pct_linear")),
                           _f(g.get("overshoot_reduction_pct"), ".0f")))
    p4 = s.get("paper_step_4")
    if p4:
        groups.append(("4 (the paper's 4th step)", _f(p4.get("overshoot_pct_lbmpc")),
                       _f(p4.get("overshoot_pct_linear")),
                       _f(p4.get("overshoot_reduction_pct"), ".0f")))
    if groups:
        out.append(ReportBlock("table", headers=(
            "steps", "mean overshoot LBMPC [%]", "mean overshoot linear MPC [%]",
            "reduction, LBMPC vs linear MPC [%]"), rows=tuple(groups)))
    extra: list[tuple[str, str, str]] = [
        ("largest rise-time difference, LBMPC vs linear MPC",
         _f(s.get("max_rise_time_diff_pct"), ".1f"), "%")]
    if size:
        extra.append(("step size", f"{size:g}", "m"))
    for k, v in (s.get("state_constraint_violations") or {}).items():
        extra.append((f"true state outside X, {_NAMES.get(k, k)}", str(v), "samples"))
    out.append(ReportBlock("table", headers=("quantity", "value", "unit"), rows=tuple(extra)))
    return out


#: Unit suffixes of summary keys -> (unit, format).
_SUFFIXES: tuple[tuple[str, str, str], ...] = (
    ("_m_s", "m/s", ".3f"), ("_pct", "%", ".1f"), ("_m", "m", ".3f"), ("_s", "s", ".2f"))
#: Readable names of summary keys (without the controller prefix).
_LABELS: dict[str, str] = {
    "learn_on_s": "learning switched on at",
    "params_at_bound": "parameters at a bound",
    "n_params_at_bound": "parameters at a bound (of 12)",
    "first_time_at_bound_s": "first time at its bound",
    "fraction_of_time_at_bound": "share of the time after learning on with a parameter at a bound",
    "beta7_pct_range": "range of β7 / B[10,3]",
    "hover_height_before_m": "hover height before the fall",
    "min_height_m": "minimum height",
    "t_min_height_s": "time of the minimum height",
    "drop_m": "drop of the height",
    "fall_start_s": "fall starts at",
    "fall_end_s": "fall ends at",
    "min_gear_clearance_m": "minimum landing-gear clearance",
    "ground_contact": "ground contact",
    "plant_status": "plant status",
    "qp_fallbacks": "fallback steps (no optimal QP solution)",
    "qp_status_counts": "QP status (steps)",
    "final_height_mean_m": "final hover height, mean",
    "final_height_std_m": "final hover height, standard deviation",
    "final_vertical_speed_rms_m_s": "final vertical speed, RMS",
    "final_height_error_m": "final height minus set point",
    "completed": "flight completed",
    "low_m": "low set point",
    "high_m": "high set point",
    "low_height_mean_m": "height at the low set point, mean",
    "low_height_error_m": "height at the low set point minus set point",
    "beta7_baseline_pct": "β7 / B[10,3] before entering ground effect",
    "beta7_plateau_pct": "β7 / B[10,3] in ground effect",
    "beta7_rise_pct": "rise of β7 / B[10,3] (percentage points)",
    "true_thrust_excess_at_low_pct": "true thrust excess at the low set point",
    "true_thrust_excess_max_pct": "true thrust excess, largest",
    "t_enter_s": "enters ground effect at",
    "t_leave_s": "leaves ground effect at",
    "t_rise_50_s": "50 % of the rise, after entering",
    "t_rise_90_s": "90 % of the rise, after entering",
    "t_fall_90_s": "90 % of the fall back, after leaving",
    "beta7_after_pct": "β7 / B[10,3] after leaving",
    "warmup_s": "warm-up (not in the statistics)",
}


def _unit(key: str) -> tuple[str, str]:
    for suffix, unit, fmt in _SUFFIXES:
        if key.endswith(suffix):
            return unit, fmt
    if key.startswith("fraction_"):
        return "%", ".0f"
    return "", ".3g"


def _label(key: str) -> str:
    if key in _LABELS:
        return _LABELS[key]
    base = key
    for suffix, _unit_name, _fmt in _SUFFIXES:
        if base.endswith(suffix):
            base = base[: -len(suffix)]
            break
    return base.replace("beta", "β").replace("_", " ")


def _value(key: str, v: Any) -> str:
    """A summary value as text (lists as ranges or lists, mappings as name-value pairs)."""
    _unit_name, fmt = _unit(key)
    if v is None:
        return "—"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return _f(v * 100.0 if key.startswith("fraction_") else v, fmt)
    if isinstance(v, Mapping):
        return ", ".join(f"{k} {_value(key, x)}" for k, x in v.items()) or "—"
    if isinstance(v, (list, tuple)):
        if len(v) == 2 and all(isinstance(x, (int, float)) for x in v) and key.endswith("range"):
            return f"{_f(v[0], '.1f')} … {_f(v[1], '.1f')}"
        return ", ".join(_value(key, x) for x in v) or "none"
    return str(v)


def summary_blocks(key: str, summary: Mapping[str, Any]) -> list[ReportBlock]:
    """A scenario summary as tables with units (never a raw dump).

    Parameters
    ----------
    key : str
        The summary's key: ``step``/``step_close`` (:func:`step_blocks`), ``hover`` (one
        row per axis), anything else (``mislearning``, ``ground_effect``) as quantity /
        value / unit, the quantities both controllers have side by side.
    summary : mapping
        The scenario's summary.

    Returns
    -------
    list of ReportBlock
    """
    if key in ("step", "step_close"):
        return step_blocks(summary, variant="closer-spaced steps" if key == "step_close" else "")
    if key == "hover":
        return _hover_blocks(summary)
    paired: dict[str, dict[str, Any]] = {}
    single: list[tuple[str, str, str]] = []
    for k, v in summary.items():
        who = next((c for c in _NAMES if k.startswith(f"{c}_")), None)
        if who is not None:
            paired.setdefault(k[len(who) + 1:], {})[who] = v
        elif not isinstance(v, Mapping) or all(not isinstance(x, Mapping) for x in v.values()):
            single.append((_label(k), _value(k, v), _unit(k)[0] if not isinstance(v, bool) else ""))
    both = {k: d for k, d in paired.items() if len(d) > 1}
    for k, d in paired.items():
        if len(d) == 1:
            ((who, v),) = d.items()
            single.append((f"{_label(k)} ({_NAMES[who]})", _value(k, v), _unit(k)[0]))
    out = []
    if single:
        out.append(ReportBlock("table", headers=("quantity", "value", "unit"), rows=tuple(single)))
    if both:
        names = [c for c in _NAMES if any(c in d for d in both.values())]
        out.append(ReportBlock(
            "table", headers=("quantity (LBMPC vs linear MPC)", *(_NAMES[c] for c in names), "unit"),
            rows=tuple((_label(k), *(_value(k, d.get(c)) for c in names), _unit(k)[0])
                       for k, d in both.items())))
    return out


def _hover_blocks(s: Mapping[str, Any]) -> list[ReportBlock]:
    names = [c for c in _NAMES if isinstance(s.get(c), Mapping)]
    if not names:
        return []
    stats = (("rms_error_m", "RMS error"), ("mean_error_m", "mean error"), ("std_m", "std"))
    headers = ["axis"] + [f"{label} {_NAMES[c]} [cm]" for key, label in stats for c in names
                          if s[c].get(key)]
    axes = list(s[names[0]].get("rms_error_m", {}))
    rows = tuple((ax, *(_f(s[c][key].get(ax) * 100.0 if s[c][key].get(ax) is not None else None)
                        for key, _label_ in stats for c in names if s[c].get(key)))
                 for ax in axes)
    out = [ReportBlock("table", headers=tuple(headers), rows=rows)]
    extra = [("warm-up (not in the statistics)", _value("warmup_s", s.get("warmup_s")), "s")]
    extra += [(f"plant status, {_NAMES[c]}", str(s[c].get("plant_status", "—")), "")
              for c in names]
    out.append(ReportBlock("table", headers=("quantity", "value", "unit"), rows=tuple(extra)))
    return out


# ----------------------------------------------------------------------------- rendering


def _md_cell(v: str) -> str:
    return str(v).replace("|", "\\|").replace("\n", " ")


def claims_table_markdown(claims: Sequence[Claim], *, with_why: bool = True) -> str:
    """The claims as a Markdown table (verdicts in bold)."""
    return _env().get_template("table.md.j2").render(
        b=_view(claims_block(claims, with_why=with_why), relative_to=None, embed=False)).strip()


def _check_kinds(blocks: Sequence[ReportBlock]) -> None:
    for b in blocks:
        if b.kind not in BLOCK_KINDS:
            raise ValueError(f"unknown block kind {b.kind!r} (one of {', '.join(BLOCK_KINDS)})")


def _verdict_class(v: str) -> str:
    return "v-" + v.replace(" ", "-") if v in VERDICTS else ""


def _image_src(path: Path, *, relative_to: Path | None, embed: bool) -> str:
    if embed:
        mime = {".svg": "image/svg+xml", ".jpg": "image/jpeg", ".jpeg": "image/jpeg"}.get(
            path.suffix.lower(), "image/png")
        return f"data:{mime};base64," + base64.b64encode(path.read_bytes()).decode("ascii")
    p = path
    if relative_to is not None:
        try:
            p = path.resolve().relative_to(relative_to.resolve())
        except ValueError:
            p = path.resolve()
    return p.as_posix()


def _is_number(text: str) -> bool:
    try:
        float(text.replace("−", "-"))
    except ValueError:
        return text == "—"
    return True


def _view(b: ReportBlock, *, relative_to: Path | None, embed: bool) -> dict[str, Any]:
    """What the templates need of a block: cells with their verdict class and alignment."""
    rows = []
    for i, r in enumerate(b.rows):
        verdict = (b.verdicts[i] if i < len(b.verdicts) else
                   r[b.verdict_col] if 0 <= b.verdict_col < len(r) else "")
        rows.append([{"text": str(c), "verdict": j == b.verdict_col,
                      "cls": _verdict_class(verdict) if j == b.verdict_col else "",
                      "num": _is_number(str(c))} for j, c in enumerate(r)])
    return {"kind": b.kind, "text": b.text, "headers": list(b.headers), "rows": rows,
            "src": (_image_src(Path(b.path), relative_to=relative_to, embed=embed)
                    if b.kind == "img" else "")}


def _code_span(text: str) -> str:
    """``text`` as a Markdown code span, whatever backticks it holds."""
    fence = "`"
    while fence in text:
        fence += "`"
    pad = " " if text.startswith("`") or text.endswith("`") else ""
    return f"{fence}{pad}{text}{pad}{fence}"


def _markdown() -> Any:
    """The Markdown renderer of the HTML report: CommonMark with tables, raw HTML escaped."""
    from markdown_it import MarkdownIt

    return MarkdownIt("commonmark", {"html": False}).enable("table")


def _env() -> Any:
    import jinja2
    import markupsafe

    md = _markdown()
    env = jinja2.Environment(
        loader=jinja2.PackageLoader("lbmpc.quadrotor", "templates"),
        autoescape=jinja2.select_autoescape(enabled_extensions=("html", "html.j2"),
                                            default_for_string=True, default=False),
        trim_blocks=True, lstrip_blocks=True, keep_trailing_newline=True,
        undefined=jinja2.StrictUndefined)
    env.filters["md_block"] = lambda text: markupsafe.Markup(md.render(str(text)))
    env.filters["md_inline"] = lambda text: markupsafe.Markup(md.renderInline(str(text)))
    env.filters["md_cell"] = _md_cell
    env.filters["code_span"] = _code_span
    return env


def render_markdown(blocks: Sequence[ReportBlock], *, relative_to: Path | None = None) -> str:
    """The report as Markdown (template ``report.md.j2``).

    Parameters
    ----------
    blocks : sequence of ReportBlock
    relative_to : Path, optional
        Image paths are made relative to it (the folder the Markdown file goes in).

    Raises
    ------
    ValueError
        For a block kind not in :data:`BLOCK_KINDS`.
    """
    _check_kinds(blocks)
    views = [_view(b, relative_to=relative_to, embed=False) for b in blocks]
    return _env().get_template("report.md.j2").render(blocks=views)


def render_html(blocks: Sequence[ReportBlock], *, title: str) -> str:
    """The report as a self-contained HTML page (template ``report.html.j2``).

    The Markdown of the blocks is rendered by markdown-it-py (raw HTML in it escaped),
    images are embedded as base64 data URIs, verdicts coloured, the provenance in a
    ``<footer>``.

    Parameters
    ----------
    blocks : sequence of ReportBlock
    title : str
        The page's title.

    Raises
    ------
    ValueError
        For a block kind not in :data:`BLOCK_KINDS`.
    """
    _check_kinds(blocks)
    views = [_view(b, relative_to=None, embed=True) for b in blocks]
    return _env().get_template("report.html.j2").render(blocks=views, title=title)

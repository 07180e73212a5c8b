"""The claims table and the report files."""

import base64
import json

import pytest

from lbmpc.cli import main
from lbmpc.outputs import OutputFolder
from lbmpc.quadrotor.plotting import new_figure, save_figure
from lbmpc.quadrotor.report import (
    Claim,
    ReportBlock,
    claims_across_seeds,
    claims_table_markdown,
    evaluate_claims,
    render_html,
    render_markdown,
)


def _step_summary(os_lb, os_lin, rise_diff=1.0):
    red = 100 * (os_lin - os_lb) / os_lin
    return {
        "later_from": 3,
        "later": {"steps": [3, 4, 5], "overshoot_pct_lbmpc": os_lb, "overshoot_pct_linear": os_lin,
                  "overshoot_reduction_pct": red},
        "first": {"steps": [0, 1, 2], "overshoot_pct_lbmpc": os_lin,
                  "overshoot_pct_linear": os_lin, "overshoot_reduction_pct": 0.0},
        "paper_step_4": {"overshoot_pct_lbmpc": os_lb, "overshoot_pct_linear": os_lin,
                         "overshoot_reduction_pct": red},
        "max_rise_time_diff_pct": rise_diff,
        "state_constraint_violations": {"lbmpc": 0, "linear": 0},
    }


MIS = {"n_params_at_bound": 3, "params_at_bound": ["beta1", "beta2", "beta7"],
       "beta7_pct_range": [-1.5, 15.0], "drop_m": 0.75, "min_height_m": 0.2,
       "hover_height_before_m": 0.85, "fall_start_s": 5.0, "fall_end_s": 6.0,
       "min_gear_clearance_m": 0.07, "ground_contact": False, "qp_fallbacks": 0,
       "qp_status_counts": {"optimal": 10}, "final_height_std_m": 0.005,
       "final_height_mean_m": 0.25, "completed": True}
GE = {"beta7_rise_pct": 5.0, "t_rise_90_s": 1.0, "t_fall_90_s": 1.5, "beta7_baseline_pct": 3.0,
      "beta7_plateau_pct": 8.0, "true_thrust_excess_at_low_pct": 5.0, "beta7_after_pct": 3.0,
      "linear_low_height_error_m": 0.12, "lbmpc_low_height_error_m": 0.01}
HOVER = {"lbmpc": {"rms_error_m": {"x1": 0.01, "x2": 0.01, "x3": 0.02}},
         "linear": {"rms_error_m": {"x1": 0.01, "x2": 0.01, "x3": 0.09}}}


def test_a_paper_like_run_reproduces_every_claim():
    summaries = {"step": _step_summary(0.5, 1.5), "step_close": _step_summary(0.3, 1.5),
                 "mislearning": MIS, "ground_effect": GE, "hover": HOVER}
    claims = evaluate_claims(summaries)
    assert {c.key for c in claims} >= {"step.overshoot", "step.rise_time", "step.improves",
                                       "step.closer", "step.safe", "mislearning.bounds",
                                       "mislearning.fall", "mislearning.no_ground",
                                       "mislearning.feasible", "mislearning.stable",
                                       "ground_effect.rise", "ground_effect.fall",
                                       "ground_effect.linear", "hover.rms"}
    assert all(c.reproduced for c in claims), [c.key for c in claims if not c.reproduced]


def test_no_overshoot_reduction_is_not_reproduced_and_says_why():
    claims = {c.key: c for c in evaluate_claims({"step": _step_summary(0.5, 0.45)})}
    c = claims["step.overshoot"]
    assert c.reproduced is False and c.verdict == "not reproduced"
    assert "Not reproduced" in c.why and "0.45" in c.ours + c.why
    assert claims["step.rise_time"].reproduced is True
    slow = {c.key: c for c in evaluate_claims({"step": _step_summary(0.5, 1.5, 35.0)})}
    assert slow["step.rise_time"].reproduced is False


def test_ground_contact_and_fallbacks_fail_their_claims():
    bad = dict(MIS, min_gear_clearance_m=0.0, ground_contact=True, qp_fallbacks=4)
    claims = {c.key: c for c in evaluate_claims({"mislearning": bad})}
    assert claims["mislearning.no_ground"].reproduced is False
    assert claims["mislearning.feasible"].reproduced is False
    missing = {c.key: c for c in evaluate_claims({"ground_effect": dict(GE, t_fall_90_s=None)})}
    assert missing["ground_effect.fall"].reproduced is None
    assert missing["ground_effect.fall"].verdict == "not evaluated"


def test_claims_across_seeds_counts():
    per_seed = [{"hover": HOVER}, {"hover": {"lbmpc": {"rms_error_m": {"x1": 0.2}}}}]
    (row,) = claims_across_seeds(per_seed)
    assert row["key"] == "hover.rms" and row["reproduced"] == 1 and row["evaluated"] == 2


def test_markdown_and_self_contained_html(tmp_path):
    fig = new_figure()
    fig.axes[0].plot([0, 1], [0, 1])
    (png,) = save_figure(fig, tmp_path / "figs" / "f.png")
    claim = Claim("k", "s", "a | b", "1", "2", True, "because")
    blocks = [ReportBlock("h1", "Title"), ReportBlock("p", "some **bold** `code`"),
              ReportBlock("table", headers=("a", "b"), rows=(("1", "x|y"),)),
              ReportBlock("img", "caption", path=str(png)), ReportBlock("pre", "<raw>")]
    md = render_markdown(blocks, relative_to=tmp_path)
    assert "![caption](figs/f.png)" in md and "x\\|y" in md
    page = render_html(blocks, title="T")
    assert base64.b64encode(png.read_bytes()).decode()[:100] in page
    assert "<strong>bold</strong>" in page and "&lt;raw&gt;" in page and "figs/f.png" not in page
    table = claims_table_markdown([claim])
    assert "a \\| b" in table and "**reproduced**" in table
    with pytest.raises(ValueError):
        render_markdown([ReportBlock("video")])


def test_report_cli_from_saved_results(tmp_path, capsys):
    fig = new_figure()
    fig.axes[0].plot([0, 1], [0, 1])
    for folder, key, summary in (("step", "step", _step_summary(0.5, 0.45)),
                                 ("hover", "hover", HOVER)):
        # As the scenario commands leave them: a complete folder, its manifest vouching.
        with OutputFolder.create(tmp_path / folder, command=f"lbmpc {folder}") as out:
            out.write_text("metrics.json", json.dumps({"summary": summary}))
            save_figure(fig, out.path / ("step_response.png" if key == "step" else "hover.png"))
            out.finish("complete")
    assert main(["report", "--out", str(tmp_path), "--from-results"]) == 0
    md = (tmp_path / "report.md").read_text()
    assert "not reproduced" in md and "![" in md and "step/step_response.png" in md
    page = (tmp_path / "report.html").read_text()
    assert "data:image/png;base64," in page
    claims = json.loads((tmp_path / "claims.json").read_text())
    assert {c["key"] for c in claims} >= {"step.overshoot", "hover.rms"}
    assert main(["report", "--out", str(tmp_path / "empty"), "--from-results"]) == 2


@pytest.mark.slow
def test_report_cli_quick_runs_every_scenario(tmp_path, capsys):
    assert main(["report", "--out", str(tmp_path), "--quick", "--no-progress"]) == 0
    md = (tmp_path / "report.md").read_text()
    for name in ("step", "mislearning", "ground-effect", "hover"):
        assert f"Scenario `{name}`" in md
    assert "Shortened runs" in md
    page = (tmp_path / "report.html").read_text()
    assert "<pre>" not in page and "<footer>" in page and 'class="verdict v-' in page
    assert "**" not in page and "`" not in page


# ----------------------------------------------------------------------------- issue 13 regressions


def _per_step(targets, os_lb, os_lin):
    return [{"index": k, "target": t, "overshoot_pct_lbmpc": os_lb, "overshoot_pct_linear": os_lin,
             "overshoot_reduction_pct": 100 * (os_lin - os_lb) / os_lin}
            for k, t in enumerate(targets)]


def test_overshoot_in_cm_uses_the_step_size_of_the_run():
    # 0.46 % of a 2 m step is 0.9 cm (it said "0.0 cm": × 0.02 instead of × 2).
    s = dict(_step_summary(0.49, 0.46), per_step=_per_step([1.0, -1.0] * 6, 0.49, 0.46))
    why = {c.key: c for c in evaluate_claims({"step": s})}["step.overshoot"].why
    assert "0.46 % of the 2 m step (0.9 cm)" in why
    # Not hard-coded: a 0.5 m manoeuvre (targets 0.25 / -0.25) ...
    s = dict(s, per_step=_per_step([0.25, -0.25] * 6, 0.49, 0.46))
    why = {c.key: c for c in evaluate_claims({"step": s})}["step.overshoot"].why
    assert "0.46 % of the 0.5 m step (0.2 cm)" in why and "2 m" not in why
    # ... or the size stated in the summary.
    why = {c.key: c for c in evaluate_claims({"step": dict(s, step_size_m=4.0)})}[
        "step.overshoot"].why
    assert "of the 4 m step (1.8 cm)" in why


def _two_step_metrics():
    """Per-run metrics of ``lbmpc step --repeats 1``: two steps, no later ones."""
    def run(os):
        return {"steps": [{"index": k, "target": t, "overshoot_pct": os, "rise_time": 1.1,
                           "settling_time": 2.0} for k, t in enumerate((1.0, -1.0))],
                "state_constraint_violations": 0}
    return {"lbmpc": run(0.5), "linear": run(0.45)}


def test_a_run_without_later_steps_leaves_the_overshoot_claims_not_evaluated():
    from lbmpc.quadrotor.scenarios import step_comparison

    s = step_comparison(_two_step_metrics())
    assert s["later"] == {} and s["paper_step_4"] is None
    claims = {c.key: c for c in evaluate_claims({"step": s, "step_close": s})}
    for key in ("step.overshoot", "step.improves", "step.closer"):
        assert claims[key].reproduced is None and claims[key].verdict == "not evaluated", key
    assert "4th step: not flown" in claims["step.overshoot"].ours
    assert "Not evaluated" in claims["step.overshoot"].why
    assert claims["step.rise_time"].reproduced is True  # what the run has is still judged
    rows = {r["key"]: r for r in claims_across_seeds([{"step": s}] * 3)}
    row = rows["step.overshoot"]
    assert (row["reproduced"], row["evaluated"], row["seeds"]) == (0, 0, 3)
    assert row["verdict"] == "not evaluated" and row["text"] == "not evaluated (0 of 3 seeds)"
    assert rows["step.rise_time"]["text"] == "3 of 3 (evaluated on 3 of 3 seeds)"


def test_seed_counts_say_evaluated_of_n():
    per_seed = [{"hover": HOVER}, {"hover": {"lbmpc": {"rms_error_m": {"x1": 0.2}}}}, {}]
    (row,) = claims_across_seeds(per_seed)
    assert (row["reproduced"], row["evaluated"], row["seeds"]) == (1, 2, 3)
    assert row["verdict"] == "partly reproduced"
    assert row["text"] == "1 of 2 (evaluated on 2 of 3 seeds)"


def test_missing_inputs_are_not_evaluated_rather_than_failed():
    claims = {c.key: c for c in evaluate_claims({"mislearning": dict(MIS, min_height_m=None)})}
    assert claims["mislearning.fall"].verdict == "not evaluated"
    ge = {c.key: c for c in evaluate_claims({"ground_effect": dict(GE, lbmpc_low_height_error_m=None)})}
    assert ge["ground_effect.linear"].verdict == "not evaluated"


def test_every_comparison_says_who_is_compared():
    summaries = {"step": _step_summary(0.5, 1.5), "step_close": _step_summary(0.22, 0.16)}
    claims = {c.key: c for c in evaluate_claims(summaries)}
    closer = claims["step.closer"].ours
    # "overshoot 0.22 % vs 0.16 %" read as closer vs 3.5 s steps; it is LBMPC vs linear MPC.
    assert "overshoot with closer-spaced steps: LBMPC 0.22 % vs linear MPC 0.16 %" in closer
    assert "LBMPC vs linear MPC" in closer
    assert "4th step: LBMPC 0.50 % vs linear MPC 1.50 %" in claims["step.overshoot"].ours
    assert "LBMPC vs linear MPC" in claims["step.rise_time"].ours
    assert claims["step.safe"].ours == "LBMPC: 0 samples, linear MPC: 0 samples"


def test_step_lists_are_one_based():
    from lbmpc.quadrotor.report import step_blocks, steps_label

    assert steps_label([3, 4, 5, 7]) == "4–6, 8"
    assert steps_label([0]) == "1"
    blocks = step_blocks(dict(_step_summary(0.5, 1.5), per_step=_per_step([1, -1, 1, -1], 0.5, 1.5)))
    per_step, groups, _extra = (b for b in blocks if b.kind == "table")
    assert [r[0] for r in per_step.rows] == ["1", "2", "3", "4"]
    assert [r[0] for r in groups.rows] == ["1–3 (first steps)", "4–6 (later steps)",
                                           "4 (the paper's 4th step)"]
    assert "steps 4 onwards" in blocks[0].text


def test_cli_step_repeats_1_with_seeds_says_not_evaluated(tmp_path, capsys):
    out = tmp_path / "step"
    assert main(["step", "--repeats", "1", "--seeds", "3", "--workers", "0", "--close-hold", "0",
                 "--no-progress", "--out", str(out)]) == 0
    saved = json.loads((out / "seeds.json").read_text())
    rows = {r["key"]: r for r in saved["claims"]}
    assert rows["step.overshoot"]["evaluated"] == 0
    assert rows["step.overshoot"]["verdict"] == "not evaluated"
    assert {v["step.overshoot"] for v in saved["verdicts"]} == {"not evaluated"}

"""The claims table and the report files."""

import base64
import json

import pytest

from lbmpc.cli import main
from lbmpc.plotting import new_figure, save_figure
from lbmpc.report import (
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
    assert "<b>bold</b>" in page and "&lt;raw&gt;" in page and "figs/f.png" not in page
    table = claims_table_markdown([claim])
    assert "a \\| b" in table and "**reproduced**" in table
    with pytest.raises(ValueError):
        render_markdown([ReportBlock("video")])


def test_report_cli_from_saved_results(tmp_path, capsys):
    fig = new_figure()
    fig.axes[0].plot([0, 1], [0, 1])
    for folder, key, summary in (("step", "step", _step_summary(0.5, 0.45)),
                                 ("hover", "hover", HOVER)):
        d = tmp_path / folder
        d.mkdir()
        (d / "metrics.json").write_text(json.dumps({"summary": summary}))
        save_figure(fig, d / ("step_response.png" if key == "step" else "hover.png"))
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

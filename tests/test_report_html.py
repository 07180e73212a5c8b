"""The rendered report (issue 13, item 4): real Markdown, coloured verdicts, tables with
units, 1-based steps, provenance, every figure embedded and decodable, and the figures'
zooms and legends."""

import base64
import io
import json
import re
from html.parser import HTMLParser
from pathlib import Path

import numpy as np
import pytest
from markdown_it import MarkdownIt
from matplotlib.image import imread

from lbmpc.cli import main
from lbmpc.cli import report as report_cli
from lbmpc.outputs import OutputFolder
from lbmpc.quadrotor.plotting import (
    plot_ground_effect,
    plot_hover,
    plot_mislearning,
    plot_step_overshoot,
    plot_step_response,
    save_figure,
)
from lbmpc.quadrotor.report import ReportBlock, evaluate_claims, render_html, render_markdown
from lbmpc.quadrotor.scenarios import step_comparison
from lbmpc.simulation.closed_loop import Trajectory

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PROVENANCE = {"lbmpc_version": "9.8.7", "git_commit": "abc1234+dirty", "python": "3.11.0",
              "date": "2030-01-02T03:04:05+00:00", "command": "lbmpc report --out x"}


# ----------------------------------------------------------------------------- helpers


class _Page(HTMLParser):
    """The visible text of a page (no <style>/<script>), its images and its classes."""

    def __init__(self) -> None:
        super().__init__()
        self.text: list[str] = []
        self.images: list[dict[str, str | None]] = []
        self.classes: list[str] = []
        self.tags: list[str] = []
        self._skip = 0

    def handle_starttag(self, tag, attrs):
        self.tags.append(tag)
        a = dict(attrs)
        if tag in ("style", "script"):
            self._skip += 1
        if tag == "img":
            self.images.append(a)
        if a.get("class"):
            self.classes += str(a["class"]).split()

    def handle_endtag(self, tag):
        if tag in ("style", "script"):
            self._skip -= 1

    def handle_data(self, data):
        if not self._skip:
            self.text.append(data)


def parse(page: str) -> _Page:
    p = _Page()
    p.feed(page)
    p.close()
    return p


#: Markdown that a renderer left in the text: bold, emphasis, code, a table rule.
_LITERAL_MARKDOWN = [re.compile(r"\*\*"), re.compile(r"`"), re.compile(r"\|\s*-{3,}\s*\|"),
                     re.compile(r"(?<![\w*])\*[^\s*][^*\n]*\*(?![\w*])"),
                     re.compile(r"(?<!\w)_[^\s_][^_\n]*_(?!\w)")]


def literal_markdown(text: str) -> list[str]:
    return [m.group(0) for pat in _LITERAL_MARKDOWN for m in pat.finditer(text)]


def check_page(page: str) -> _Page:
    """Every image embedded and decodable, no Markdown left in the visible text."""
    p = parse(page)
    assert p.images, "no figure in the page"
    for img in p.images:
        src = str(img["src"])
        assert src.startswith("data:image/png;base64,"), src[:60]
        data = base64.b64decode(src.split(",", 1)[1], validate=True)
        assert data.startswith(PNG_SIGNATURE)
        pixels = imread(io.BytesIO(data), format="png")
        assert pixels.ndim == 3 and pixels.shape[0] > 10 and pixels.shape[1] > 10
        assert img.get("alt")
    text = "".join(p.text)
    assert literal_markdown(text) == [], literal_markdown(text)[:5]
    return p


def _step_run(label: str, overshoot: float, n_pairs: int = 3, dt: float = 0.025,
              hold: float = 3.5, settle: float = 1.0) -> Trajectory:
    """A synthetic x1 step run: second-order response with about ``overshoot`` [%]."""
    t = np.arange(0.0, settle + 2 * hold * n_pairs, dt)
    sp = np.where(((t - settle) // hold) % 2 == 0, 1.0, -1.0)
    sp[t < settle] = -1.0
    zeta = -np.log(overshoot / 100) / np.sqrt(np.pi**2 + np.log(overshoot / 100) ** 2)
    wn = 4.0
    x = np.zeros((len(t), 10))
    pos, vel = -1.0, 0.0
    for k in range(len(t)):
        x[k, 0], x[k, 8] = pos, 1.0 + (0.05 if label == "linear" else 0.0)
        acc = wn**2 * (sp[k] - pos) - 2 * zeta * wn * vel
        vel += acc * dt
        pos += vel * dt
    setpoint = np.column_stack([sp, np.zeros_like(t), np.ones_like(t)])
    u = np.column_stack([np.zeros_like(t), np.zeros_like(t),
                         13.6 + 1.5 * np.sin(40 * t) * (label == "lbmpc")])
    beta = np.zeros((len(t), 12))
    beta[:, 6] = 0.05 * (t > 5)
    return Trajectory(t=t, x_true=x, y=x[:, [0, 4, 8]], x_hat=x, u=u, setpoint=setpoint,
                      info={"beta": beta} if label == "lbmpc" else {})


def _metrics(traj: Trajectory):
    from lbmpc.quadrotor.scenarios import summarise_run

    return summarise_run(traj)


@pytest.fixture(scope="module")
def step_runs():
    return {"lbmpc": _step_run("lbmpc", 1.0), "linear": _step_run("linear", 2.0)}


@pytest.fixture(scope="module")
def saved(tmp_path_factory, step_runs):
    """A results folder as the scenario commands leave it (figures, metrics.json)."""
    root = tmp_path_factory.mktemp("results")
    summary = step_comparison({k: _metrics(v) for k, v in step_runs.items()})
    mis = {"learn_on_s": 5.0, "params_at_bound": ["beta7"], "n_params_at_bound": 1,
           "beta7_pct_range": [-1.5, 15.0], "hover_height_before_m": 0.94,
           "min_height_m": 0.68, "drop_m": 0.27, "fall_start_s": 5.4, "fall_end_s": 8.3,
           "min_gear_clearance_m": 0.55, "ground_contact": False, "qp_fallbacks": 0,
           "qp_status_counts": {"optimal": 1200}, "final_height_mean_m": 0.77,
           "final_height_std_m": 0.006, "completed": True, "fraction_of_time_at_bound": 0.5,
           "linear_final_height_mean_m": 0.94}
    ge = {"low_m": 0.16, "lbmpc_low_height_error_m": 0.018, "linear_low_height_error_m": 0.129,
          "beta7_rise_pct": 4.5, "t_rise_90_s": 1.7, "t_fall_90_s": 1.0, "t_enter_s": 6.5,
          "t_leave_s": 15.2}
    hover = {"warmup_s": 5.0,
             "lbmpc": {"rms_error_m": {"x1": 0.0007, "x2": 0.0007, "x3": 0.009},
                       "plant_status": "ok"},
             "linear": {"rms_error_m": {"x1": 0.0007, "x2": 0.0007, "x3": 0.093},
                        "plant_status": "ok"}}
    figures = {
        "step": (summary, {"step_response.png": plot_step_response(step_runs),
                           "step_overshoot.png": plot_step_overshoot(summary)}),
        "mislearning": (mis, {"mislearning.png": plot_mislearning(step_runs, mis)}),
        "ground-effect": (ge, {"ground_effect.png": plot_ground_effect(step_runs, ge,
                                                                       b_10_3=1.0)}),
        "hover": (hover, {"hover.png": plot_hover(step_runs, warmup=1.0)}),
    }
    for folder, (s, figs) in figures.items():
        with OutputFolder.create(root / folder, command=f"lbmpc {folder}") as out:
            out.write_text("metrics.json", json.dumps({"summary": s}))
            for name, fig in figs.items():
                save_figure(fig, out.path / name)
            out.finish("complete")
    summaries = {"step": summary, "mislearning": mis, "ground_effect": ge, "hover": hover}
    return root, summaries


@pytest.fixture(scope="module")
def report(saved):
    root, summaries = saved
    claims = evaluate_claims(summaries)
    blocks = report_cli.build_blocks(root, claims, summaries, [summaries, summaries],
                                     provenance=PROVENANCE)
    return (render_markdown(blocks, relative_to=root),
            render_html(blocks, title="LBMPC reproduction report"), blocks)


# ----------------------------------------------------------------------------- the page


def test_every_figure_is_embedded_and_decodes_and_no_markdown_is_left(report, saved):
    _md, page, _blocks = report
    p = check_page(page)
    assert len(p.images) == 5  # step (2), mislearning, ground effect, hover; no close/
    assert "<em>Extensions of learning-based model" in page  # the intro's *…* is emphasis
    assert "<code>lbmpc.quadrotor.simulator</code>" in page


def test_the_markdown_is_real_markdown(report):
    md, _page, _blocks = report
    rendered = MarkdownIt("commonmark").enable("table").render(md)
    p = parse(rendered)
    assert "table" in p.tags and "img" in p.tags and "em" in p.tags and "hr" in p.tags
    assert literal_markdown("".join(p.text)) == []


def test_verdicts_are_coloured(report):
    _md, page, _blocks = report
    p = parse(page)
    assert "v-reproduced" in p.classes and "v-not-reproduced" in p.classes
    assert re.search(r'<span class="verdict v-not-reproduced">not reproduced</span>', page)
    assert ".v-reproduced {" in page and ".v-not-reproduced {" in page


def test_numbers_are_tables_with_units_not_a_json_dump(report):
    _md, page, blocks = report
    assert "<pre>" not in page and not any(b.kind == "pre" for b in blocks)
    assert '{"' not in page and '"later_from"' not in page
    text = "".join(parse(page).text)
    for header in ("overshoot LBMPC [%]", "rise time linear MPC [s]", "RMS error LBMPC [cm]",
                   "unit"):
        assert header in text
    assert "minimum landing-gear clearance" in text  # readable names, not keys
    assert "min_gear_clearance_m" not in text


def test_steps_are_numbered_from_one(report, saved):
    _md, _page, blocks = report
    per_step = next(b for b in blocks if b.kind == "table" and b.headers[0] == "step")
    n = len(saved[1]["step"]["per_step"])
    assert [r[0] for r in per_step.rows] == [str(k) for k in range(1, n + 1)]
    assert [r[1] for r in per_step.rows][:4] == ["first", "first", "first", "later"]
    groups = next(b for b in blocks if b.kind == "table" and b.headers[0] == "steps")
    assert groups.rows[0][0] == "1–3 (first steps)"
    assert groups.rows[1][0] == f"4–{n} (later steps)"
    assert groups.rows[2][0].startswith("4 (the paper's 4th")


def test_provenance_footer_in_both(report):
    md, page, _blocks = report
    footer = page[page.index("<footer>"):page.index("</footer>")]
    for v in PROVENANCE.values():
        assert v in footer
        assert v in md.split("\n---\n")[-1]
    assert "</main>" in page and page.index("</main>") < page.index("<footer>")


def test_html_is_escaped():
    blocks = [ReportBlock("p", "a <script>alert(1)</script> & **b**"),
              ReportBlock("table", headers=("x <i>",), rows=(("<b>no</b>",),))]
    page = render_html(blocks, title="<T>")
    assert "<script>alert" not in page and "&lt;script&gt;" in page
    assert "<b>no</b>" not in page and "<title>&lt;T&gt;</title>" in page
    assert "<strong>b</strong>" in page


def test_the_cli_report_from_saved_results_is_a_clean_page(saved, capsys):
    root, _summaries = saved
    main(["report", "--out", str(root), "--from-results"])
    page = (root / "report.html").read_text()
    p = check_page(page)
    assert len(p.images) == 5
    assert "<footer>" in page and "lbmpc version" in page
    md = (root / "report.md").read_text()
    assert "\n---\n" in md and "git commit" in md


# ----------------------------------------------------------------------------- the figures


def test_step_response_zooms_on_the_later_overshoot(step_runs):
    fig = plot_step_response(step_runs)
    _top, zoom, height = fig.axes
    assert "zoom" in zoom.get_title() and "steps 4–6" in zoom.get_title()
    lo, hi = zoom.get_ylim()
    assert hi < 5.0 and lo > -5.0  # percent of the step, around the overshoot
    assert height.get_ylabel().startswith("height")
    labels = [t.get_text() for t in zoom.get_legend().get_texts()]
    # The mean peaks tell the two apart, and they are the overshoots the claim compares.
    peaks = [float(re.search(r"mean peak ([\d.]+) %", s).group(1)) for s in labels[:2]]
    later = step_comparison({k: _metrics(v) for k, v in step_runs.items()})["later"]
    assert peaks == pytest.approx([later["overshoot_pct_lbmpc"], later["overshoot_pct_linear"]],
                                  abs=0.01)
    assert peaks[1] > 2 * peaks[0]
    few = plot_step_response({k: _step_run(k, 1.0, n_pairs=1) for k in ("lbmpc", "linear")})
    assert "every step (no later steps flown)" in few.axes[1].get_title()


def test_step_overshoot_label_says_what_is_true(step_runs):
    summary = step_comparison({k: _metrics(v) for k, v in step_runs.items()})
    fig = plot_step_overshoot(summary)
    xlabel = fig.axes[1].get_xlabel()
    assert "switched on" not in xlabel
    assert "first set-point change" in xlabel and "learns from t = 0" in xlabel


def test_mislearning_thrust_is_drawn_thin_and_solid(step_runs):
    fig = plot_mislearning(step_runs, {"fall_start_s": 2.0, "fall_end_s": 3.0})
    thrust = fig.axes[1]
    lines = {ln.get_label(): ln for ln in thrust.get_lines()}
    raw = lines["LBMPC, each step"]
    assert raw.get_linestyle() == "-" and raw.get_linewidth() <= 0.6 and raw.get_alpha() < 1
    assert lines["LBMPC, 1 s mean"].get_linestyle() == "-"
    assert lines["linear MPC, each step"].get_zorder() > raw.get_zorder()


def test_ground_effect_legend_is_outside_the_axes(step_runs):
    fig = plot_ground_effect(step_runs, {"t_enter_s": 2.0, "t_leave_s": 5.0}, b_10_3=1.0)
    assert fig.axes[0].get_legend() is None and len(fig.legends) == 1
    fig.canvas.draw()
    legend_box = fig.legends[0].get_window_extent()
    for ax in fig.axes:
        assert not legend_box.overlaps(ax.get_window_extent())


def test_hover_draws_lbmpc_visibly_over_linear_mpc(step_runs):
    fig = plot_hover(step_runs, warmup=1.0)
    for ax in fig.axes:
        lines = {ln.get_label().split(" (")[0]: ln for ln in ax.get_lines()}
        lb, lin = lines["LBMPC"], lines["linear MPC"]
        assert lb.get_zorder() > lin.get_zorder()
        assert lb.get_linestyle() != lin.get_linestyle()
        assert lin.get_linewidth() > 2 * lb.get_linewidth() and lin.get_alpha() < 1
        assert "RMS" in lb.get_label()
        legend = ax.get_legend()
        fig.canvas.draw()
        box = legend.get_window_extent().transformed(ax.transData.inverted())
        for ln in (lb, lin):  # the legend covers none of the curves
            x, y = ln.get_data()
            inside = (x > box.x0) & (x < box.x1) & (y > box.y0) & (y < box.y1)
            assert not np.any(inside)


def test_report_figures_on_disk_are_pngs(saved):
    root, _ = saved
    for f in Path(root).rglob("*.png"):
        assert f.read_bytes().startswith(PNG_SIGNATURE)

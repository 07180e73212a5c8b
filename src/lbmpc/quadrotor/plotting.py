"""Figures in the style of the paper (reference dotted, LBMPC dashed, linear MPC solid).

Uses matplotlib's object API with the Agg canvas, so importing or calling this
module never touches pyplot's global state or needs a display.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from lbmpc.simulation.closed_loop import Trajectory

__all__ = [
    "DISPLAY_NAMES",
    "LINE_STYLES",
    "new_figure",
    "plot_flight",
    "plot_ground_effect",
    "plot_hover",
    "plot_mislearning",
    "plot_step_overshoot",
    "plot_step_response",
    "save_figure",
]

#: Paper style (Fig. 1): reference dotted blue, LBMPC dashed red, linear MPC solid green.
LINE_STYLES: dict[str, dict[str, object]] = {
    "reference": {"color": "tab:blue", "linestyle": ":", "linewidth": 1.5},
    "lbmpc": {"color": "tab:red", "linestyle": "--", "linewidth": 1.5},
    "linear": {"color": "tab:green", "linestyle": "-", "linewidth": 1.2},
    "lqr": {"color": "tab:purple", "linestyle": "-.", "linewidth": 1.2},
}
#: Legend names of the controller labels.
DISPLAY_NAMES: dict[str, str] = {"lbmpc": "LBMPC", "linear": "linear MPC", "lqr": "LQR"}
_FALLBACK_COLORS = ("tab:orange", "tab:brown", "tab:gray", "tab:olive")
_AXIS_LABELS = ("$x_1$ [m]", "$x_2$ [m]", "height $x_3$ [m]")
_AXIS_STATES = (0, 4, 8)


def new_figure(rows: int = 1, cols: int = 1, *, size: tuple[float, float] = (7.0, 3.2)) -> Figure:
    """A figure with an Agg canvas attached (no pyplot)."""
    fig = Figure(figsize=size, layout="constrained")
    FigureCanvasAgg(fig)
    fig.subplots(rows, cols, squeeze=False)
    return fig


def save_figure(fig: Figure, path: str | Path, formats: Sequence[str] = ("png",)) -> list[Path]:
    """Save ``fig`` as ``path`` with each suffix in ``formats``; returns the files written.

    Each file is written atomically (:func:`lbmpc.outputs.atomic_open`): an interrupted
    save leaves no half image.
    """
    from lbmpc.outputs import atomic_open

    base = Path(path).with_suffix("")
    written = []
    for fmt in formats:
        ext = fmt.lstrip(".")
        out = base.with_suffix("." + ext)
        with atomic_open(out, "wb") as fh:
            fig.savefig(fh, dpi=150, format=ext)
        written.append(out)
    return written


def _style(label: str, i: int) -> dict[str, object]:
    key = label.lower().split()[0] if label else ""
    for name, style in LINE_STYLES.items():
        if key.startswith(name):
            return dict(style)
    return {"color": _FALLBACK_COLORS[i % len(_FALLBACK_COLORS)], "linestyle": "-"}


def _name(label: str) -> str:
    return DISPLAY_NAMES.get(label, label)


def _plot_positions(ax: Any, runs: Mapping[str, Trajectory], axis: int) -> Trajectory:
    """The (stepped) reference and each run's position on ``axis``; returns the first run."""
    first = next(iter(runs.values()))
    ax.step(first.t, first.setpoint[:, axis], where="post", label="reference",
            **_style("reference", 0))
    for i, (label, traj) in enumerate(runs.items()):
        ax.plot(traj.t, traj.x_true[:, _AXIS_STATES[axis]], label=_name(label),
                **_style(label, i))
    return first


def _step_windows(traj: Trajectory, axis: int) -> list[tuple[int, int, float, float]]:
    """Each set-point change on ``axis``: (first sample, end sample, start, target)."""
    sp = np.asarray(traj.setpoint[:, axis], dtype=float)
    idx = np.flatnonzero(np.diff(sp) != 0.0) + 1
    ends = [*idx[1:], len(sp)] if idx.size else []  # a hover has no step
    return [(int(i), int(e), float(sp[i - 1]), float(sp[i])) for i, e in zip(idx, ends, strict=True)]


def _plot_overshoot_zoom(ax: Any, runs: Mapping[str, Trajectory], axis: int, later_from: int) -> None:
    """Each later step's excursion past its target [% of the step] against the time since
    the step, per run (thin: each step, thick: their mean), zoomed on the overshoot."""
    first = next(iter(runs.values()))
    windows = _step_windows(first, axis)
    chosen = [w for k, w in enumerate(windows) if k >= later_from]
    which = (f"steps {later_from + 1}–{len(windows)} (the later steps)" if len(chosen) > 1
             else f"step {later_from + 1} (the later step)")
    if not chosen:
        chosen, which = windows, "every step (no later steps flown)"
    peak = 0.0
    means: list[tuple[Any, Any]] = []
    dt = float(np.median(np.diff(first.t))) if len(first.t) > 1 else 1.0
    for i, (label, traj) in enumerate(runs.items()):
        style = _style(label, i)
        x = traj.x_true[:, _AXIS_STATES[axis]]
        curves = []
        for i0, i1, start, target in chosen:
            size = target - start
            if i1 - i0 < 2 or size == 0.0:
                continue
            curves.append(np.sign(size) * (x[i0:i1] - target) / abs(size) * 100.0)
        if not curves:
            continue
        n = min(len(c) for c in curves)
        stack = np.array([c[:n] for c in curves])
        tt = np.arange(n) * dt
        thin = {k: v for k, v in style.items() if k != "linewidth"}
        for c in stack:
            ax.plot(tt, c, alpha=0.3, linewidth=0.7, **thin)
        peaks = np.max(stack, axis=1)
        peak = max(peak, float(np.max(peaks)))
        means.append((tt, np.mean(stack, axis=0)))
        ax.plot(tt, means[-1][1], label=f"{_name(label)}: mean peak "
                f"{float(np.mean(np.maximum(peaks, 0.0))):.2f} %", **style)
    ax.axhline(0.0, color="tab:blue", linestyle=":", linewidth=1.2, label="target")
    top = max(peak, 0.05) * 1.5
    ax.set_ylim(-top, top)
    # From shortly before the first mean curve enters the zoomed band to the window's end.
    enter = [float(tt[np.argmax(m > -top)]) for tt, m in means if np.any(m > -top)]
    ends = [float(tt[-1]) for tt, _m in means]
    if enter and ends:
        ax.set_xlim(max(0.0, min(enter) - 0.15 * (max(ends) - min(enter))), max(ends))
    ax.set_ylabel("past the target\n[% of step]")
    ax.set_xlabel("time since the step [s]")
    ax.set_title(f"zoom on the overshoot: {which}", fontsize="medium")
    ax.legend(loc="lower right", fontsize="small")
    ax.grid(True, alpha=0.3)


def plot_step_response(
    runs: Mapping[str, Trajectory],
    *,
    axis: int = 0,
    title: str | None = None,
    with_height: bool = True,
    zoom: bool = True,
    later_from: int = 3,
) -> Figure:
    """Position on ``axis`` against time for each run, with the reference (paper Fig. 1).

    Parameters
    ----------
    runs : mapping label -> Trajectory
        Labels starting with ``lbmpc``, ``linear`` or ``lqr`` get the paper's styles.
    axis : int
        0, 1 or 2 for x1, x2 or height.
    title : str, optional
    with_height : bool
        Add a panel with the height, to show the vertical loop during the steps.
    zoom : bool
        Add a panel zoomed on the overshoot: each step from ``later_from`` on (0-based
        index; every step if the run has none that late), its excursion past the target
        in percent of the step against the time since the step, so that the controllers,
        which lie on top of each other at full scale, can be told apart where the claim
        compares them.
    later_from : int
        First step (0-based) of the zoom; 3 is the paper's "4th step".
    """
    if axis not in (0, 1, 2):
        raise ValueError(f"axis must be 0, 1 or 2, got {axis}")
    if not runs:
        raise ValueError("runs must hold at least one trajectory")
    first = next(iter(runs.values()))
    zoom = zoom and bool(_step_windows(first, axis))
    height = with_height and axis != 2
    rows = 1 + int(zoom) + int(height)
    fig = new_figure(rows, 1, size=(7.5, 3.0 * rows))
    axes = fig.axes
    _plot_positions(axes[0], runs, axis)
    axes[0].set_ylabel(_AXIS_LABELS[axis])
    axes[0].legend(loc="best", fontsize="small")
    axes[0].grid(True, alpha=0.3)
    timed = [axes[0]]
    if zoom:
        _plot_overshoot_zoom(axes[1], runs, axis, later_from)
    if height:
        _plot_positions(axes[-1], runs, 2)
        axes[-1].set_ylabel(_AXIS_LABELS[2])
        axes[-1].grid(True, alpha=0.3)
        timed.append(axes[-1])
    for ax in timed:
        ax.set_xlabel("time [s]")
    if title:
        axes[0].set_title(title)
    if np.isfinite(first.t[-1]):
        for ax in timed:
            ax.set_xlim(float(first.t[0]), float(first.t[-1]))
    return fig


def plot_step_overshoot(comparison: Mapping[str, Any], *, title: str | None = None) -> Figure:
    """Overshoot per step of LBMPC and linear MPC, and LBMPC's reduction.

    Steps are numbered from 1, the first set-point change (LBMPC learns from t = 0, so
    there is no "switched on" moment in this scenario); the later steps (from
    ``comparison["later_from"]``) are shaded.

    Parameters
    ----------
    comparison : mapping
        :func:`lbmpc.quadrotor.scenarios.step_comparison` output (``per_step`` rows).
    title : str, optional
    """
    rows = list(comparison.get("per_step", []))
    if not rows:
        raise ValueError("comparison has no per-step rows")
    fig = new_figure(2, 1, size=(7.5, 5.0))
    ax, ax2 = fig.axes
    idx = np.array([r["index"] for r in rows]) + 1
    later_from = int(comparison.get("later_from", 3)) + 1
    for a in (ax, ax2):
        if later_from <= idx[-1]:
            a.axvspan(later_from - 0.5, idx[-1] + 0.5, color="0.93", zorder=0,
                      label=f"later steps ({later_from} onwards)" if a is ax else None)
    w = 0.38
    ax.bar(idx - w / 2, [r["overshoot_pct_lbmpc"] for r in rows], w, label="LBMPC",
           color="tab:red", hatch="//", edgecolor="white")
    ax.bar(idx + w / 2, [r["overshoot_pct_linear"] for r in rows], w, label="linear MPC",
           color="tab:green")
    ax.set_ylabel("overshoot [% of step]")
    ax.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize="small")
    ax.grid(True, axis="y", alpha=0.3)
    red = [r["overshoot_reduction_pct"] for r in rows]
    ax2.axhline(0.0, color="black", linewidth=0.8)
    ax2.plot(idx, [np.nan if v is None else v for v in red], "o--", color="tab:red",
             label="reduction, LBMPC\nvs linear MPC")
    ax2.axhline(62.0, color="tab:blue", linestyle=":", label="paper, 4th step: 62 %")
    ax2.set_ylabel("overshoot reduction [%]")
    ax2.set_xlabel("step number (1 = first set-point change; LBMPC learns from t = 0)")
    ax2.legend(loc="upper left", bbox_to_anchor=(1.0, 1.0), fontsize="small")
    ax2.grid(True, alpha=0.3)
    for a in (ax, ax2):
        a.set_xticks(idx)
        a.set_xlim(idx[0] - 0.6, idx[-1] + 0.6)
    if title:
        ax.set_title(title)
    return fig


def _moving_mean(t: Any, y: Any, window: float) -> Any:
    """Centred moving mean of ``y`` over ``window`` seconds (``t`` uniformly sampled)."""
    y = np.asarray(y, dtype=float)
    dt = float(np.median(np.diff(t))) if len(t) > 1 else window
    n = max(1, min(len(y), round(window / dt)))
    kernel = np.ones(n) / n
    ones = np.convolve(np.ones_like(y), kernel, mode="same")
    return np.convolve(y, kernel, mode="same") / ones


def _vlines(ax: Any, times: Sequence[float | None], **style: Any) -> None:
    for t in times:
        if t is not None:
            ax.axvline(t, **style)


def _finish_panels(axes: Sequence[Any], first: Trajectory, title: str | None) -> None:
    """Title on the top panel; every panel spans the run's time."""
    if title:
        axes[0].set_title(title)
    for a in axes:
        a.set_xlim(float(first.t[0]), float(first.t[-1]))


def plot_mislearning(
    runs: Mapping[str, Trajectory],
    summary: Mapping[str, Any],
    *,
    contact_height: float = 0.13,
    title: str | None = None,
) -> Figure:
    """Height on top, thrust command below, fall start and end marked (paper Fig. 2).

    Parameters
    ----------
    runs : mapping label -> Trajectory
        ``"lbmpc"`` (with the mis-learning) and optionally ``"linear"`` (reference).
    summary : mapping
        :func:`lbmpc.quadrotor.scenarios.mislearning_summary` (fall markers, learning-on time).
    contact_height : float
        Height of the tracked point at touchdown [m], drawn as a grey band.
    """
    fig = new_figure(2, 1, size=(7.5, 5.6))
    ax, ax2 = fig.axes
    first = _plot_positions(ax, runs, 2)
    # The chatter of the thrust command is drawn thin, solid and translucent (a dashed
    # line that changes direction every sample becomes a solid blob); LBMPC's 1 s mean
    # solid and dark on top, linear MPC above the chatter.
    for i, (label, traj) in enumerate(runs.items()):
        style = _style(label, i)
        is_lbmpc = label.startswith("lbmpc")
        ax2.plot(traj.t, traj.u[:, 2], color=style["color"], linestyle="-",
                 linewidth=0.5 if is_lbmpc else 0.9, alpha=0.4 if is_lbmpc else 0.9,
                 zorder=2 if is_lbmpc else 3, label=f"{_name(label)}, each step")
        if is_lbmpc:
            ax2.plot(traj.t, _moving_mean(traj.t, traj.u[:, 2], 1.0), color="darkred",
                     linestyle="-", linewidth=1.6, zorder=4, label=f"{_name(label)}, 1 s mean")
    ax2.legend(loc="lower right", fontsize="small", ncols=3, framealpha=0.9)
    ax.axhspan(0.0, contact_height, color="0.85", label="landing gear touches ground")
    ax.axhline(0.0, color="black", linewidth=1.0)
    marks = (summary.get("fall_start_s"), summary.get("fall_end_s"))
    for a in (ax, ax2):
        _vlines(a, marks, color="black", linestyle="--", linewidth=1.0)
        _vlines(a, [summary.get("learn_on_s")], color="0.4", linestyle="-.", linewidth=0.8)
        a.grid(True, alpha=0.3)
    ax.set_ylim(bottom=-0.02)
    ax.set_ylabel("height $x_3$ [m]")
    ax2.set_ylabel("thrust command $u_3$ [N]")
    ax2.set_xlabel("time [s]  (dash-dot: learning on; dashed: start and end of the fall)")
    ax.legend(loc="lower right", fontsize="small")
    _finish_panels((ax, ax2), first, title)
    return fig


def plot_ground_effect(
    runs: Mapping[str, Trajectory],
    summary: Mapping[str, Any],
    *,
    b_10_3: float,
    contact_height: float = 0.13,
    title: str | None = None,
) -> Figure:
    """Height of each controller on top, LBMPC's β7 / B[10,3] in percent below.

    Parameters
    ----------
    runs : mapping label -> Trajectory
    summary : mapping
        :func:`lbmpc.quadrotor.scenarios.ground_effect_summary` (entering/leaving times).
    b_10_3 : float
        Nominal B[10,3], the scale of β7.
    contact_height : float
        Height of the tracked point at touchdown [m].
    """
    fig = new_figure(2, 1, size=(7.5, 5.6))
    ax, ax2 = fig.axes
    first = _plot_positions(ax, runs, 2)
    for i, (label, traj) in enumerate(runs.items()):
        if "beta" in traj.info and label.startswith("lbmpc"):
            # Solid and thin: a dashed line through the estimator's noise is a blob.
            style = dict(_style(label, i), linestyle="-", linewidth=0.9)
            ax2.plot(traj.t, traj.info["beta"][:, 6] / b_10_3 * 100.0, label=_name(label),
                     **style)  # type: ignore[arg-type]
    ax.axhspan(0.0, contact_height, color="0.85", label="landing gear touches ground")
    marks = (summary.get("t_enter_s"), summary.get("t_leave_s"))
    for a in (ax, ax2):
        _vlines(a, marks, color="black", linestyle="--", linewidth=0.8)
        a.grid(True, alpha=0.3)
    ax.set_ylim(bottom=0.0)
    ax.set_ylabel("height $x_3$ [m]")
    ax2.set_ylabel(r"$\beta_7 / B_{10,3}$ [%]")
    ax2.set_xlabel("time [s]  (dashed: entering and leaving ground effect)")
    # Outside the axes, above the figure: inside, every corner holds a part of a flight
    # (LBMPC's return to 1 m under the upper right one).
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, loc="outside upper center", ncols=4, fontsize="small",
               frameon=False)
    _finish_panels((ax, ax2), first, title)
    return fig


def plot_hover(runs: Mapping[str, Trajectory], *, warmup: float = 0.0,
               title: str | None = None) -> Figure:
    """Position error per axis against time for each controller."""
    fig = new_figure(3, 1, size=(7.5, 6.6))
    for k, ax in enumerate(fig.axes):
        for i, (label, traj) in enumerate(runs.items()):
            err = (traj.x_true[:, _AXIS_STATES[k]] - traj.setpoint[:, k]) * 100.0
            after = np.asarray(traj.t) >= warmup
            rms = float(np.sqrt(np.mean(err[after] ** 2))) if np.any(after) else float("nan")
            style = _style(label, i)
            if label.startswith("lbmpc"):
                # On top and dashed: where both controllers agree it shows through the
                # wide translucent line of the other.
                style.update(zorder=4, linewidth=1.1)
            else:
                style.update(zorder=3, linewidth=3.0, alpha=0.45, linestyle="-")
            ax.plot(traj.t, err, label=f"{_name(label)} (RMS {rms:.2f} cm)", **style)  # type: ignore[arg-type]
        ax.axhline(0.0, **_style("reference", 0))  # type: ignore[arg-type]
        if warmup > 0:
            ax.axvspan(0.0, warmup, color="0.92")
        ax.set_ylabel(f"error {('$x_1$', '$x_2$', '$x_3$')[k]} [cm]")
        ax.grid(True, alpha=0.3)
        # Head room for the legend, so that it covers no line.
        lo, hi = ax.get_ylim()
        ax.set_ylim(lo, hi + 0.45 * (hi - lo))
        ax.legend(loc="upper right", fontsize="small", ncols=2, framealpha=0.85)
        first = next(iter(runs.values()))
        ax.set_xlim(float(first.t[0]), float(first.t[-1]))
    fig.axes[-1].set_xlabel("time [s]  (grey: warm-up, not in the RMS)")
    if title:
        fig.axes[0].set_title(title)
    return fig


def plot_flight(traj: Trajectory, *, title: str | None = None) -> Figure:
    """One flight: the three positions against their set points, the tilt, the commands.

    Steps where the command did not come from the QP (``info["status"]`` other than
    ``optimal``) are shaded, and those where the estimator left channels out marked.
    """
    fig = new_figure(4, 1, size=(8.0, 8.5))
    axes = fig.axes
    t = traj.t
    for k, ax in enumerate(axes[:3]):
        ref: Any = _style("reference", 0)
        ax.step(t, traj.setpoint[:, k], where="post", label="set point", **ref)
        ax.plot(t, traj.x_true[:, _AXIS_STATES[k]], color="k", lw=1.2, label="true")
        ax.plot(t, traj.x_hat[:, _AXIS_STATES[k]], color="tab:orange", lw=0.8, ls="--",
                label="estimate")
        ax.set_ylabel(_AXIS_LABELS[k])
    axes[2].axhline(0.13, color="tab:red", lw=0.8, ls=":", label="ground contact")
    ax = axes[3]
    ax.plot(t, np.degrees(traj.u[:, 0]), label="pitch cmd [°]")
    ax.plot(t, np.degrees(traj.u[:, 1]), label="roll cmd [°]")
    ax.plot(t, traj.u[:, 2], label="thrust cmd [N]")
    ax.set_xlabel("t [s]")
    status = traj.info.get("status")
    if status is not None and len(status) == len(t):
        bad = np.asarray(status) != "optimal"
        for a in axes:
            ylo, yhi = a.get_ylim()
            a.fill_between(t, ylo, yhi, where=bad, color="tab:red", alpha=0.12, step="post",
                           label="fallback" if a is axes[0] else None)
            a.set_ylim(ylo, yhi)
    est = traj.info.get("estimate_status")
    if est is not None and len(est) == len(t):
        rej = np.flatnonzero(np.asarray(est) != "ok")
        if rej.size:
            axes[0].plot(t[rej], traj.x_true[rej, 0], "x", color="tab:purple", ms=4,
                         label="measurement rejected")
    for a in axes:
        a.grid(True, alpha=0.3)
        a.legend(loc="best", fontsize=7)
    if title:
        fig.suptitle(title)
    return fig

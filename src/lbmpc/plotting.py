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

from lbmpc.closed_loop import Trajectory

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
    """Save ``fig`` as ``path`` with each suffix in ``formats``; returns the files written."""
    base = Path(path).with_suffix("")
    base.parent.mkdir(parents=True, exist_ok=True)
    written = []
    for fmt in formats:
        out = base.with_suffix("." + fmt.lstrip("."))
        fig.savefig(out, dpi=150)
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


def plot_step_response(
    runs: Mapping[str, Trajectory],
    *,
    axis: int = 0,
    title: str | None = None,
    with_height: bool = True,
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
        Add a second panel with the height, to show the vertical loop during the steps.
    """
    if axis not in (0, 1, 2):
        raise ValueError(f"axis must be 0, 1 or 2, got {axis}")
    if not runs:
        raise ValueError("runs must hold at least one trajectory")
    rows = 2 if with_height and axis != 2 else 1
    fig = new_figure(rows, 1, size=(7.5, 3.2 * rows))
    axes = fig.axes
    first = _plot_positions(axes[0], runs, axis)
    axes[0].set_ylabel(_AXIS_LABELS[axis])
    axes[0].legend(loc="best", fontsize="small")
    axes[0].grid(True, alpha=0.3)
    if rows == 2:
        _plot_positions(axes[1], runs, 2)
        axes[1].set_ylabel(_AXIS_LABELS[2])
        axes[1].grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    if title:
        axes[0].set_title(title)
    if np.isfinite(first.t[-1]):
        for ax in axes:
            ax.set_xlim(float(first.t[0]), float(first.t[-1]))
    return fig


def plot_step_overshoot(comparison: Mapping[str, Any], *, title: str | None = None) -> Figure:
    """Overshoot per step index of LBMPC and linear MPC, and LBMPC's reduction.

    Parameters
    ----------
    comparison : mapping
        :func:`lbmpc.scenarios.step_comparison` output (``per_step`` rows).
    title : str, optional
    """
    rows = list(comparison.get("per_step", []))
    if not rows:
        raise ValueError("comparison has no per-step rows")
    fig = new_figure(2, 1, size=(7.5, 5.0))
    ax, ax2 = fig.axes
    idx = np.array([r["index"] for r in rows]) + 1
    w = 0.38
    ax.bar(idx - w / 2, [r["overshoot_pct_lbmpc"] for r in rows], w, label="LBMPC",
           color="tab:red", hatch="//", edgecolor="white")
    ax.bar(idx + w / 2, [r["overshoot_pct_linear"] for r in rows], w, label="linear MPC",
           color="tab:green")
    ax.set_ylabel("overshoot [% of step]")
    ax.legend(loc="best", fontsize="small")
    ax.grid(True, axis="y", alpha=0.3)
    red = [r["overshoot_reduction_pct"] for r in rows]
    ax2.axhline(0.0, color="black", linewidth=0.8)
    ax2.plot(idx, [np.nan if v is None else v for v in red], "o--", color="tab:red",
             label="LBMPC overshoot reduction")
    ax2.axhline(62.0, color="tab:blue", linestyle=":", label="paper, 4th step: 62 %")
    ax2.set_ylabel("reduction [%]")
    ax2.set_xlabel("step number (1 = first step after learning was switched on)")
    ax2.legend(loc="best", fontsize="small")
    ax2.grid(True, alpha=0.3)
    for a in (ax, ax2):
        a.set_xticks(idx)
    if title:
        ax.set_title(title)
    return fig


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
        :func:`lbmpc.scenarios.mislearning_summary` (fall markers, learning-on time).
    contact_height : float
        Height of the tracked point at touchdown [m], drawn as a grey band.
    """
    fig = new_figure(2, 1, size=(7.5, 5.6))
    ax, ax2 = fig.axes
    first = _plot_positions(ax, runs, 2)
    for i, (label, traj) in enumerate(runs.items()):
        ax2.plot(traj.t, traj.u[:, 2], label=_name(label), **_style(label, i))  # type: ignore[arg-type]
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
        :func:`lbmpc.scenarios.ground_effect_summary` (entering/leaving times).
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
            ax2.plot(traj.t, traj.info["beta"][:, 6] / b_10_3 * 100.0, label=_name(label),
                     **_style(label, i))  # type: ignore[arg-type]
    ax.axhspan(0.0, contact_height, color="0.85", label="landing gear touches ground")
    marks = (summary.get("t_enter_s"), summary.get("t_leave_s"))
    for a in (ax, ax2):
        _vlines(a, marks, color="black", linestyle="--", linewidth=0.8)
        a.grid(True, alpha=0.3)
    ax.set_ylim(bottom=0.0)
    ax.set_ylabel("height $x_3$ [m]")
    ax2.set_ylabel(r"$\beta_7 / B_{10,3}$ [%]")
    ax2.set_xlabel("time [s]  (dashed: entering and leaving ground effect)")
    ax.legend(loc="upper right", fontsize="small")
    _finish_panels((ax, ax2), first, title)
    return fig


def plot_hover(runs: Mapping[str, Trajectory], *, warmup: float = 0.0,
               title: str | None = None) -> Figure:
    """Position error per axis against time for each controller."""
    fig = new_figure(3, 1, size=(7.5, 6.0))
    for k, ax in enumerate(fig.axes):
        for i, (label, traj) in enumerate(runs.items()):
            ax.plot(traj.t, (traj.x_true[:, _AXIS_STATES[k]] - traj.setpoint[:, k]) * 100.0,
                    label=_name(label), **_style(label, i))  # type: ignore[arg-type]
        ax.axhline(0.0, **_style("reference", 0))  # type: ignore[arg-type]
        if warmup > 0:
            ax.axvspan(0.0, warmup, color="0.92")
        ax.set_ylabel(f"error {('$x_1$', '$x_2$', '$x_3$')[k]} [cm]")
        ax.grid(True, alpha=0.3)
    fig.axes[0].legend(loc="best", fontsize="small")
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

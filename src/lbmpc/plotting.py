"""Figures in the style of the paper (reference dotted, LBMPC dashed, linear MPC solid).

Uses matplotlib's object API with the Agg canvas, so importing or calling this
module never touches pyplot's global state or needs a display.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from lbmpc.closed_loop import Trajectory

__all__ = ["LINE_STYLES", "new_figure", "plot_step_response", "save_figure"]

#: Paper style (Fig. 1): reference dotted blue, LBMPC dashed red, linear MPC solid green.
LINE_STYLES: dict[str, dict[str, object]] = {
    "reference": {"color": "tab:blue", "linestyle": ":", "linewidth": 1.5},
    "lbmpc": {"color": "tab:red", "linestyle": "--", "linewidth": 1.5},
    "linear": {"color": "tab:green", "linestyle": "-", "linewidth": 1.2},
    "lqr": {"color": "tab:purple", "linestyle": "-.", "linewidth": 1.2},
}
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
    first = next(iter(runs.values()))
    axes[0].step(first.t, first.setpoint[:, axis], where="post", label="reference",
                 **_style("reference", 0))  # type: ignore[arg-type]
    for i, (label, traj) in enumerate(runs.items()):
        axes[0].plot(traj.t, traj.x_true[:, _AXIS_STATES[axis]], label=label,
                     **_style(label, i))  # type: ignore[arg-type]
    axes[0].set_ylabel(_AXIS_LABELS[axis])
    axes[0].legend(loc="best", fontsize="small")
    axes[0].grid(True, alpha=0.3)
    if rows == 2:
        axes[1].step(first.t, first.setpoint[:, 2], where="post", label="reference",
                     **_style("reference", 0))  # type: ignore[arg-type]
        for i, (label, traj) in enumerate(runs.items()):
            axes[1].plot(traj.t, traj.x_true[:, 8], label=label,
                         **_style(label, i))  # type: ignore[arg-type]
        axes[1].set_ylabel(_AXIS_LABELS[2])
        axes[1].grid(True, alpha=0.3)
    axes[-1].set_xlabel("time [s]")
    if title:
        axes[0].set_title(title)
    if np.isfinite(first.t[-1]):
        for ax in axes:
            ax.set_xlim(float(first.t[0]), float(first.t[-1]))
    return fig

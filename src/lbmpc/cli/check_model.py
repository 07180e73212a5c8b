"""``lbmpc check-model``: does the true quadrotor stay within D of the nominal model?

LBMPC's safety rests on paper eq. (2)–(4): the one-step error
``e = x⁺_true − (A x + B u + k)`` of the true system against the nominal model lies in
the disturbance box D for every (x, u) ∈ X × U. This command samples the (possibly
restricted) X × U, propagates the simulator's truth one control period
(:func:`lbmpc.quadrotor.simulator.propagate_many`) and prints, per state component, the largest
error, where it occurs, D's half-width and whether it stays inside D
(:func:`lbmpc.quadrotor.model_check.quadrotor_model_check`).

Exit code 0 if every component stays inside D, 1 if one leaves it (a measured
property: a counterexample was found), 2 for bad arguments. With ``--out DIR`` it writes
``model_check.json`` and (unless ``--no-figure``) ``model_check.png``: the vertical and
the worse lateral velocity error over tilt and thrust command, with D's bound drawn.
A progress bar of the samples goes to stderr (``--no-progress``: none). The states are
named as in the trajectory files (:data:`lbmpc.quadrotor.vehicle.STATE_COLUMNS`: ``x1``,
``x1_dot``, ``theta1``, ``theta1_dot``, ..., ``x3_dot``) everywhere in the output.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from lbmpc.cli._common import add_output_options, add_progress_option, open_output, progress_factory
from lbmpc.outputs import check_output_dir

__all__ = ["parse_ranges", "parse_sets", "plot_model_check", "register", "run"]

#: Sample count of ``--quick`` (a smoke run for tests; a few hundred milliseconds).
QUICK_SAMPLES: int = 3000
#: Truth draws of ``--quick`` with ``--range``.
QUICK_TRUTHS: int = 20


def register(subparsers: Any) -> None:
    """Add the ``check-model`` subcommand to an argparse subparsers object."""
    p = subparsers.add_parser(
        "check-model",
        help="measure the true system's one-step error against the nominal model and D",
        description=(
            "Sample X × U (optionally restricted), propagate the simulator's truth one "
            "25 ms period and compare e = x+_true − (A x + B u + k) with the disturbance "
            "box D (paper eq. 2–4), per state component. Exit code 0 if every component "
            "stays inside D, 1 if one leaves it, 2 for bad arguments."
        ),
    )
    p.add_argument("--truth", choices=("default", "nominal"), default="default",
                   help="base truth: the simulator's default or QuadrotorTruth.nominal() "
                        "(default: default)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="FIELD=VALUE",
                   help="change a truth field, e.g. thrust_ratio=0.8, tilt_compensation=true, "
                        "attitude_trim=0.01,0 (repeatable)")
    p.add_argument("--range", dest="ranges", action="append", default=[],
                   metavar="FIELD=LO:HI",
                   help="draw a truth parameter uniformly in [LO, HI]: a float field (absolute "
                        "value), FIELD_scale (multiplier of the base value), attitude_scale "
                        "(n0, d1, d0 together) or drag_scale (both drag terms) (repeatable)")
    p.add_argument("--n-truths", type=int, default=200,
                   help="truths drawn with --range, the samples split among them (default 200)")
    p.add_argument("--box", choices=("facts", "safe"), default="facts",
                   help="the X × U to sample: the facts' (default) or the safe configuration "
                        "of the controller's default preset "
                        "(lbmpc.quadrotor.safe_state_bounds and input_set); the restrictions "
                        "below narrow it further")
    p.add_argument("--tilt-max", type=float, default=None, metavar="DEG",
                   help="restrict |theta1|, |theta2| of the sampled states [deg]")
    p.add_argument("--rate-max", type=float, default=None, metavar="RAD_S",
                   help="restrict |theta1_dot|, |theta2_dot| (attitude loop's second state) "
                        "[rad/s]")
    p.add_argument("--speed-max", type=float, default=None, metavar="M_S",
                   help="restrict |x1_dot|, |x2_dot| [m/s]")
    p.add_argument("--vz-max", type=float, default=None, metavar="M_S",
                   help="restrict |x3_dot| [m/s]")
    p.add_argument("--thrust-min", type=float, default=None, metavar="N",
                   help="restrict the thrust command from below [N]")
    p.add_argument("--thrust-max", type=float, default=None, metavar="N",
                   help="restrict the thrust command from above [N]")
    p.add_argument("--angle-cmd-max", type=float, default=None, metavar="DEG",
                   help="restrict |pitch cmd|, |roll cmd| [deg]")
    p.add_argument("--samples", type=int, default=200_000,
                   help="number of (x, u) samples (default 200000)")
    p.add_argument("--seed", type=int, default=0, help="sampling seed (default 0)")
    p.add_argument("--out", type=Path, default=None, metavar="DIR",
                   help="write DIR/model_check.json and DIR/model_check.png")
    add_output_options(p)
    p.add_argument("--no-figure", action="store_true", help="do not draw the figure")
    p.add_argument("--quick", action="store_true",
                   help=f"{QUICK_SAMPLES} samples ({QUICK_TRUTHS} truths with --range), for tests")
    add_progress_option(p)
    p.set_defaults(func=run)


# --------------------------------------------------------------------------- arguments


def _parse_bool(text: str, name: str) -> bool:
    t = text.strip().lower()
    if t in ("1", "true", "yes", "on"):
        return True
    if t in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"--set {name}: expected true or false, got {text!r}")


def parse_sets(items: Sequence[str]) -> dict[str, Any]:
    """``FIELD=VALUE`` strings -> truth field values, typed by the field's default.

    Raises ValueError for a malformed item, an unknown field or a value of the wrong type.
    """
    from lbmpc.quadrotor.simulator import QuadrotorTruth

    defaults = {f.name: f.default for f in dataclasses.fields(QuadrotorTruth)}
    out: dict[str, Any] = {}
    for item in items:
        name, sep, text = item.partition("=")
        name = name.strip()
        if not sep or not name:
            raise ValueError(f"--set expects FIELD=VALUE, got {item!r}")
        if name not in defaults:
            raise ValueError(f"--set: QuadrotorTruth has no field {name!r}; fields: "
                             f"{', '.join(defaults)}")
        default = defaults[name]
        try:
            if isinstance(default, bool):
                out[name] = _parse_bool(text, name)
            elif isinstance(default, tuple):
                out[name] = tuple(float(v) for v in text.split(","))
            else:
                out[name] = float(text)
        except ValueError as exc:
            if str(exc).startswith("--set"):
                raise
            raise ValueError(f"--set {name}: cannot read {text!r} as a "
                             f"{type(default).__name__}") from None
    return out


def parse_ranges(items: Sequence[str]) -> dict[str, tuple[float, float]]:
    """``FIELD=LO:HI`` strings -> ``{FIELD: (LO, HI)}`` (names checked by the library)."""
    out: dict[str, tuple[float, float]] = {}
    for item in items:
        name, sep, text = item.partition("=")
        lo_text, colon, hi_text = text.partition(":")
        if not sep or not colon or not name.strip():
            raise ValueError(f"--range expects FIELD=LO:HI, got {item!r}")
        try:
            lo, hi = float(lo_text), float(hi_text)
        except ValueError:
            raise ValueError(f"--range {name.strip()}: cannot read {text!r} as LO:HI") from None
        if not (math.isfinite(lo) and math.isfinite(hi) and lo <= hi):
            raise ValueError(f"--range {name.strip()}: need finite LO <= HI, got {text!r}")
        out[name.strip()] = (lo, hi)
    return out


def _check_args(args: argparse.Namespace) -> None:
    for name in ("tilt_max", "rate_max", "speed_max", "vz_max", "angle_cmd_max"):
        v = getattr(args, name)
        if v is not None and not (math.isfinite(v) and v >= 0):
            raise ValueError(f"--{name.replace('_', '-')} must be finite and >= 0, got {v!r}")
    if args.samples < 1:
        raise ValueError(f"--samples must be >= 1, got {args.samples}")
    if args.n_truths < 1:
        raise ValueError(f"--n-truths must be >= 1, got {args.n_truths}")
    if args.out is not None:  # before the sampling, which takes a while; cleared (set
        # aside) only once there is a result to write (open_output)
        check_output_dir(args.out, overwrite=args.overwrite, clear=False)


# --------------------------------------------------------------------------------- run


def run(args: argparse.Namespace) -> int:
    """Run ``lbmpc check-model``; returns the exit code (0 pass, 1 fail, 2 bad arguments)."""
    from lbmpc.quadrotor.model_check import attitude_reach, quadrotor_boxes, quadrotor_model_check
    from lbmpc.quadrotor.simulator import QuadrotorTruth

    folder = None
    try:
        _check_args(args)
        base = QuadrotorTruth.nominal() if args.truth == "nominal" else QuadrotorTruth()
        changes = parse_sets(args.sets)
        truth = dataclasses.replace(base, **changes)
        ranges = parse_ranges(args.ranges)
        deg = math.radians
        xl, xu, ul, uu = quadrotor_boxes(
            tilt_max=None if args.tilt_max is None else deg(args.tilt_max),
            rate_max=args.rate_max, speed_max=args.speed_max, vz_max=args.vz_max,
            thrust_min=args.thrust_min, thrust_max=args.thrust_max,
            angle_cmd_max=None if args.angle_cmd_max is None else deg(args.angle_cmd_max))
        if args.box == "safe":
            from lbmpc import quadrotor as quad

            xs_lo, xs_hi = quad.safe_state_bounds()
            us = quad.input_set(safe=True).bounding_box()
            xl, xu = np.maximum(xl, xs_lo), np.minimum(xu, xs_hi)
            ul, uu = np.maximum(ul, us.lower), np.minimum(uu, us.upper)
        n_samples = min(args.samples, QUICK_SAMPLES) if args.quick else args.samples
        n_truths = min(args.n_truths, QUICK_TRUTHS) if args.quick else args.n_truths
        figure = args.out is not None and not args.no_figure
        bar = progress_factory(args)("check-model: samples")
        try:
            result = quadrotor_model_check(
                truth, ranges or None, state_lower=xl, state_upper=xu, input_lower=ul,
                input_upper=uu, n_samples=n_samples, seed=args.seed, n_truths=n_truths,
                keep_samples=figure, progress=bar)
        finally:
            bar.close()
    except (ValueError, TypeError, OSError) as exc:
        print(f"lbmpc check-model: error: {exc}", file=sys.stderr)
        return 2

    truth_label = args.truth + " truth" + "".join(
        f", {k}={v}" for k, v in changes.items())
    range_label = ", ".join(f"{k} ∈ [{lo:g}, {hi:g}]" for k, (lo, hi) in ranges.items())
    box_label = _box_label(args)
    reach = attitude_reach(truth, float(uu[0]))
    print("One-step model error e = x+_true − (A x + B u + k) against D (paper eq. 2–4)")
    print(f"  truth : {truth_label}" + (f"; ranges {range_label} ({n_truths} truths)"
                                         if ranges else ""))
    print(f"  box   : {box_label}")
    print(f"  {result.n_samples} samples ({result.n_boundary} on faces/vertices), "
          f"seed {args.seed}")
    print(f"  attitude loop of this truth under |cmd| ≤ {math.degrees(reach.command_max):.1f}°: "
          f"|theta1|, |theta2| ≤ {math.degrees(reach.theta_max):.2f}°, |theta1_dot|, "
          "|theta2_dot| ≤ "
          f"{reach.w_max:.3f} rad/s "
          "reachable (bang-bang, from rest)")
    print()
    print(result.table(where=_where_for(result.param_names)))
    print()
    if result.passes:
        w = result.worst
        print(f"PASS: every component inside D (closest: {w.name} at {w.ratio:.3f} of D)")
    else:
        print("FAIL: outside D: " + ", ".join(
            f"{c.name} ({c.ratio:.2f}× D, {100 * c.fraction_outside:.2f} % of the box)"
            for c in result.failing))

    if args.out is not None:
        from lbmpc.quadrotor.plotting import save_figure

        used = {
            "truth": {"base": args.truth, **dataclasses.asdict(truth)},
            "truth_ranges": {k: list(v) for k, v in ranges.items()},
            "n_samples": n_samples, "n_truths": n_truths if ranges else None, "seed": args.seed,
            "box": {"label": box_label, "state_lower": xl.tolist(), "state_upper": xu.tolist(),
                    "input_lower": ul.tolist(), "input_upper": uu.tolist()},
        }
        with open_output(args, used=used) as folder:
            data = {
                "truth": {"base": args.truth, **dataclasses.asdict(truth)},
                "truth_ranges": {k: list(v) for k, v in ranges.items()},
                "n_truths": n_truths if ranges else None,
                "box": box_label,
                "seed": args.seed,
                "attitude_reach": dataclasses.asdict(reach),
                "result": result.to_dict(),
            }
            path = folder.write_text("model_check.json",
                                     json.dumps(data, indent=2, ensure_ascii=False) + "\n")
            print(f"wrote {path}")
            if figure:
                fig = plot_model_check(result, title=f"{truth_label}"
                                       + (f"; {range_label}" if ranges else "") + f"\n{box_label}")
                (path,) = save_figure(fig, folder.path / "model_check.png", ("png",))
                print(f"wrote {path}")
            folder.update(passes=bool(result.passes))
    return 0 if result.passes else 1


def _box_label(args: argparse.Namespace) -> str:
    parts = []
    if args.tilt_max is not None:
        parts.append(f"|theta1|, |theta2| ≤ {args.tilt_max:g}°")
    if args.rate_max is not None:
        parts.append(f"|theta1_dot|, |theta2_dot| ≤ {args.rate_max:g} rad/s")
    if args.speed_max is not None:
        parts.append(f"|x1_dot|, |x2_dot| ≤ {args.speed_max:g} m/s")
    if args.vz_max is not None:
        parts.append(f"|x3_dot| ≤ {args.vz_max:g} m/s")
    if args.angle_cmd_max is not None:
        parts.append(f"|angle cmd| ≤ {args.angle_cmd_max:g}°")
    if args.thrust_min is not None or args.thrust_max is not None:
        lo = "0" if args.thrust_min is None else f"{args.thrust_min:g}"
        hi = "18" if args.thrust_max is None else f"{args.thrust_max:g}"
        parts.append(f"thrust cmd ∈ [{lo}, {hi}] N")
    base = ("the safe X × U (|x1_dot|, |x2_dot| ≤ 2, x3_dot ∈ [−1.5, 2.5] m/s, "
            "|theta1|, |theta2| ≤ 30°, "
            "|theta1_dot|, |theta2_dot| ≤ 6 rad/s, "
            "thrust cmd ≥ 8 N)" if getattr(args, "box", "facts") == "safe"
            else "X × U of the facts")
    return base + (" ∩ " + ", ".join(parts) if parts else "")


def _where_for(param_names: Sequence[str]) -> Callable[[Any], str]:
    """The table's location column: the coordinates that drive the quadrotor's model error.

    ``theta=(theta1, theta2)`` [deg], ``theta_dot=(theta1_dot, theta2_dot)``,
    ``x_dot=(x1_dot, x2_dot, x3_dot)``, the height ``x3``, the angle commands and the
    thrust command ``T`` (the states named as in the trajectory files).
    """

    def where(c: Any) -> str:
        x, u = c.x, c.u
        d = math.degrees
        s = (f"theta=({d(x[2]):+.1f},{d(x[6]):+.1f})° theta_dot=({x[3]:+.2f},{x[7]:+.2f}) "
             f"x_dot=({x[1]:+.1f},{x[5]:+.1f},{x[9]:+.1f}) x3={x[8]:.2f} "
             f"cmd=({d(u[0]):+.1f},{d(u[1]):+.1f})° T={u[2]:.1f}N")
        if c.params is not None:
            s += " | " + " ".join(f"{k}={v:.3g}" for k, v in
                                  zip(param_names, c.params, strict=True))
        return s

    return where


# ------------------------------------------------------------------------------ figure


def _combined_tilt_deg(X: np.ndarray) -> np.ndarray:
    """Angle between the body z axis and the vertical, acos(cos theta1 cos theta2) [deg]."""
    return np.degrees(np.arccos(np.clip(np.cos(X[:, 2]) * np.cos(X[:, 6]), -1.0, 1.0)))


def plot_model_check(result: Any, *, title: str = "", bins: int = 36) -> Any:
    """Figure: one-step velocity errors over tilt and thrust command, D's bound as a contour.

    Left: the vertical velocity error x3_dot; right: the lateral velocity (x1_dot or x2_dot) with
    the larger ratio. Colour: the largest |e| of the samples in each (tilt, thrust) bin
    (white at D's half-width, red beyond); black line: the contour |e| = D's half-width.
    The x axis is the combined tilt acos(cos theta1 cos theta2), so a bin mixes states with the
    same tilt but different speeds and attitude rates; the map is the worst over them.

    Parameters
    ----------
    result : ModelCheckResult
        With samples (``keep_samples=True``).
    title : str
        Which truth and box.
    bins : int
        Bins per axis.

    Returns
    -------
    matplotlib.figure.Figure
    """
    from matplotlib.colors import TwoSlopeNorm

    from lbmpc.quadrotor.plotting import new_figure

    smp = result.samples
    if smp is None:
        raise ValueError("result has no samples: run the check with keep_samples=True")
    X, U, E = np.asarray(smp.X), np.asarray(smp.U), np.asarray(smp.E)
    tilt = _combined_tilt_deg(X)
    thrust = U[:, 2]
    lateral = max((1, 5), key=lambda i: result.components[i].ratio)
    fig = new_figure(1, 2, size=(12.0, 4.6))
    axes = fig.axes

    def edges(v: np.ndarray) -> np.ndarray:
        lo, hi = float(v.min()), float(v.max())
        if hi - lo < 1e-9:  # a fixed coordinate: one bin around it
            lo, hi = lo - 0.5, hi + 0.5
        return np.linspace(lo, hi, bins + 1)

    te, ue = edges(tilt), edges(thrust)
    it = np.clip(np.searchsorted(te, tilt, side="right") - 1, 0, bins - 1)
    iu = np.clip(np.searchsorted(ue, thrust, side="right") - 1, 0, bins - 1)
    for ax, comp in zip(axes, (9, lateral), strict=True):
        c = result.components[comp]
        err = np.abs(E[:, comp] - 0.5 * (c.d_lower + c.d_upper))
        err = np.where(np.isfinite(err), err, np.nan)
        grid = np.full((bins, bins), -np.inf)
        np.maximum.at(grid, (iu, it), np.nan_to_num(err, nan=np.inf))
        grid[np.isneginf(grid)] = np.nan
        hw = c.half_width
        vmax = float(np.nanmax(grid)) if np.isfinite(grid).any() else hw
        vmax = max(vmax, 2.0 * hw, 1e-12)
        mesh = ax.pcolormesh(te, ue, np.ma.masked_invalid(grid), cmap="RdBu_r",
                             norm=TwoSlopeNorm(vmin=0.0, vcenter=max(hw, 1e-12), vmax=vmax),
                             shading="flat")
        fig.colorbar(mesh, ax=ax, label=f"max |e({c.name})| per bin")
        finite = grid[np.isfinite(grid)]
        if finite.size and finite.min() < hw < finite.max():
            tc, uc = 0.5 * (te[1:] + te[:-1]), 0.5 * (ue[1:] + ue[:-1])
            cs = ax.contour(tc, uc, np.ma.masked_invalid(grid), levels=[hw], colors="k",
                            linewidths=1.5)
            ax.clabel(cs, fmt={hw: f"D: {hw:g}"}, fontsize=8)
        verdict = "inside D" if c.inside else f"leaves D ({c.ratio:.2f}×)"
        ax.set_title(f"one-step error of {c.name}: max {c.max_abs_error:.3g}, {verdict}",
                     fontsize=10)
        ax.set_xlabel("tilt acos(cos theta1 cos theta2) [deg]")
        ax.set_ylabel("thrust command u3 [N]")
    fig.suptitle(f"Nominal model vs truth, {result.n_samples} samples — {title}", fontsize=10)
    return fig

"""``lbmpc sets``: the invariant-set question of paper IV-B, answered for the quadrotor.

Prints the rows of X ⊖ D and of ω (eq. 11); whether Ω exists at the published D and,
if not, why (the minimal disturbance-invariant set of A + BK̄ against X and U); the
largest scaling α of D for which Ω(αD) is non-empty (bisection); and, at that α or a
given one, the size of Ω and the time it took. Optionally saves the sets (NPZ) and
plots 2-D projections (PNG).
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from lbmpc.cli._common import add_output_options, add_progress_option, open_output, positive_int
from lbmpc.outputs import atomic_open

if TYPE_CHECKING:
    from lbmpc.outputs import OutputFolder

__all__ = ["register", "run"]


def register(subparsers: Any) -> None:
    """Add the ``sets`` subcommand to an argparse subparsers object."""
    p = subparsers.add_parser(
        "sets",
        help="X ⊖ D, ω (eq. 11) and Ω (IV-A) for the quadrotor; does Ω exist?",
        description=(
            "Compute the constraint sets of the paper for the quadrotor with the sets of "
            "docs/quadrotor-numbers.md: rows of X ⊖ D and ω, whether Ω exists (and why not), "
            "the largest disturbance scaling α with Ω(αD) non-empty, and Ω's size and time "
            "(about 6 s; a progress bar on stderr says which phase runs)."
        ),
    )
    p.add_argument("--alpha", type=float, default=None,
                   help="compute Ω for this scaling of D, in (0, 1], instead of bisecting for α* "
                   "(default: bisect)")
    p.add_argument("--lam", type=float, default=0.99,
                   help="scaling λ < 1 of the steady-state constraints (default 0.99)")
    p.add_argument("--bisect-tol", type=float, default=1e-3,
                   help="bisection tolerance on α (default 1e-3)")
    p.add_argument("--max-iter", type=positive_int, default=1000,
                   help="iteration cap of the Ω recursion (default %(default)s)")
    p.add_argument("--max-seconds", type=float, default=600.0,
                   help="time cap of one Ω computation in seconds (default 600)")
    p.add_argument("--general", action="store_true",
                   help="run the joint (x, θ) recursion instead of the per-axis product (slow)")
    p.add_argument("--save", action="store_true", help="save the sets to OUT/sets.npz")
    p.add_argument("--plot", action="store_true", help="plot 2-D projections to OUT/sets.png")
    p.add_argument("--out", type=Path, default=Path("results/sets"), metavar="DIR",
                   help="output folder of --save and --plot (default results/sets)")
    add_output_options(p)
    add_progress_option(p)
    p.set_defaults(func=run)


class _Phases:
    """The progress of ``lbmpc sets`` on stderr: a tqdm bar of its phases.

    The current phase is the bar's postfix; a ticker thread redraws the bar every
    second, so that the elapsed time moves during a long Ω computation (one call,
    nothing to count inside it). ``say`` prints a result line on stdout without
    tearing the bar.
    """

    def __init__(self, total: int, *, enabled: bool) -> None:
        from tqdm import tqdm

        self._tqdm = tqdm
        self.enabled = enabled
        self.bar = tqdm(total=total, desc="lbmpc sets", unit="phase", file=sys.stderr,
                        disable=not enabled, dynamic_ncols=True,
                        bar_format="{desc}: phase {n_fmt}/{total_fmt} [{elapsed}]{postfix}")
        self._stop = threading.Event()
        self._ticker: threading.Thread | None = None
        if enabled:
            self._ticker = threading.Thread(target=self._tick, name="lbmpc-sets-progress",
                                            daemon=True)
            self._ticker.start()

    def _tick(self) -> None:
        while not self._stop.wait(1.0):
            self.bar.refresh()

    def start(self, what: str) -> None:
        """Show ``what`` as the running phase."""
        self.bar.set_postfix_str(what)

    def done(self) -> None:
        """One phase done."""
        self.bar.update(1)

    def say(self, text: str) -> None:
        """Print a line on stdout (around the bar)."""
        if self.enabled:
            self._tqdm.write(text, file=sys.stdout)
        else:
            print(text)

    def close(self) -> None:
        """Stop the ticker and remove the bar."""
        self._stop.set()
        if self._ticker is not None:
            self._ticker.join()
        self.bar.close()


def run(args: argparse.Namespace) -> int:
    """Run ``lbmpc sets``; returns the exit code."""
    if not 0.0 < args.lam <= 1.0:
        raise ValueError(f"--lam must lie in (0, 1], got {args.lam}")
    if args.alpha is not None and not 0.0 < args.alpha <= 1.0:
        raise ValueError(f"--alpha must lie in (0, 1], got {args.alpha}")
    # Every value the computation checks, checked here: before --out is touched.
    for flag, value in (("--max-seconds", args.max_seconds), ("--bisect-tol", args.bisect_tol)):
        if not (np.isfinite(value) and value > 0):
            raise ValueError(f"{flag} must be finite and > 0, got {value:g}")
    # --out is checked (and its manifest started) before the minutes of computation.
    folder = open_output(args) if (args.save or args.plot) else None
    ui = _Phases(4, enabled=not getattr(args, "no_progress", False))
    try:
        if folder is None:
            return _run(args, ui, None)
        with folder:
            return _run(args, ui, folder)
    finally:
        ui.close()


def _run(args: argparse.Namespace, ui: _Phases, folder: OutputFolder | None) -> int:
    from lbmpc import quadrotor as quad
    from lbmpc.invariant import (
        InvariantSetStatus,
        largest_disturbance_scaling,
        maximal_invariant_set,
        maximal_invariant_set_decoupled,
        minimal_rpi_bounds,
        outer_approximation,
        scale_set,
        steady_state_feasible,
        tighten_by_disturbance,
    )
    from lbmpc.quadrotor.model_check import QUADROTOR_STATE_NAMES
    from lbmpc.sets import Box, Polytope

    say = ui.say

    model = quad.nominal_model()
    steady = quad.steady_state()
    K_bar = quad.gains().K_bar
    X = Polytope.from_bounds(quad.X_LOWER, quad.X_UPPER)
    U = Polytope.from_bounds(quad.U_LOWER, quad.U_UPPER)
    D = Box.symmetric(quad.D_BOUND)
    lam = float(args.lam)

    ui.start("X ⊖ D and ω (eq. 11)")
    XD = tighten_by_disturbance(X, D)
    omega = outer_approximation(model, K_bar, X, U, D, steady)
    omega_min = omega.remove_redundant()
    ui.done()
    say("Quadrotor sets (docs/quadrotor-numbers.md; K̄ = LQR(A, B, Q, 100R))")
    say(f"  X ⊖ D : {XD.n_rows} rows")
    say(f"  ω (eq. 11): {omega.n_rows} rows as laid out, {omega_min.n_rows} after removing "
        "redundant rows")

    def compute(alpha: float) -> Any:
        ui.start(f"Ω({alpha:.4f} D): the recursion (up to {args.max_seconds:g} s)")
        Da = scale_set(D, alpha)
        if args.general:
            return maximal_invariant_set(model, K_bar, X, U, Da, steady, lam=lam,
                                         max_iterations=args.max_iter, max_seconds=args.max_seconds)
        return maximal_invariant_set_decoupled(
            model, K_bar, X, U, Da, steady, quad.AXES, quad.AXIS_INPUTS, (0, 1, 2), lam=lam,
            max_iterations=args.max_iter, max_seconds=args.max_seconds,
        )

    # Ω at the published D, and the reason in numbers.
    ui.start("F∞ of A + BK̄ (support functions)")
    A_K = model.A + model.B @ K_bar
    rpi = minimal_rpi_bounds(A_K, D, eps=1e-9)
    rpi_u = minimal_rpi_bounds(A_K, D, np.vstack([K_bar, -K_bar]), eps=1e-9)
    ui.done()
    half_x = 0.5 * (quad.X_UPPER - quad.X_LOWER)
    fx = rpi.outer[:10]
    say(f"\nΩ with λ = {lam}, D as published (α = 1):")
    at_one = compute(1.0)
    ui.done()
    say(f"  status: {at_one.status.value} after {at_one.iterations} iterations, "
        f"{at_one.elapsed:.2f} s")
    names = QUADROTOR_STATE_NAMES  # the names of `lbmpc check-model` and the trajectory files
    say("  minimal disturbance-invariant set F∞ of A + BK̄ (bounding box half-widths) vs X:")
    for i, nm in enumerate(names):
        flag = "  > X" if fx[i] > half_x[i] * lam else ""
        say(f"    {nm:>10}: F∞ ±{fx[i]:.4g}   X half-width {half_x[i]:.4g}{flag}")
    hover = steady.u_s(np.zeros(3))
    room_hi = quad.U_UPPER - hover
    room_lo = hover - quad.U_LOWER
    fu_hi, fu_lo = rpi_u.outer[:3], rpi_u.outer[3:]
    say("  K̄F∞ against U around the steady input u_s (hover thrust in u0):")
    for j, nm in enumerate(("pitch", "roll", "thrust")):
        flag = "  > U" if (fu_hi[j] > room_hi[j] or fu_lo[j] > room_lo[j]) else ""
        say(f"    {nm:>6}: K̄F∞ +{fu_hi[j]:.4g}/-{fu_lo[j]:.4g}   room +{room_hi[j]:.4g}"
            f"/-{room_lo[j]:.4g}{flag}")

    # α*: bisection (screened by the steady-state test, which is exact; see the docs).
    result = None
    if args.alpha is None:
        t0 = time.perf_counter()

        def screen(a: float) -> bool:
            ui.start(f"bisection for α*: screening α = {a:.4f} (one LP)")
            return bool(steady_state_feasible(model, K_bar, X, U, scale_set(D, a), steady, lam=lam))

        scal = largest_disturbance_scaling(compute, tol=args.bisect_tol, screen=screen)
        say(f"\nlargest α with Ω(αD) non-empty (bisection, tol {args.bisect_tol}): "
            f"α* = {scal.alpha:.4f}  ({len(scal.history)} trials, "
            f"{time.perf_counter() - t0:.1f} s)")
        alpha = scal.alpha
        result = scal.result
    else:
        alpha = float(args.alpha)
    if result is None and alpha > 0:
        result = compute(alpha)
    ui.done()
    ui.start("writing")
    if result is None:
        say("  no α > 0 certified")
        # Nothing to save: no folder is left claiming a result (and --overwrite's old
        # results are put back).
        if folder is not None and not folder.discard():
            folder.finish("failed", "no α > 0 certified: no set to save")
        return 1
    say(f"Ω(αD) at α = {alpha:.4f}: {result.status.value}, {result.rows} rows, "
        f"{result.iterations} iterations, {result.elapsed:.1f} s")
    if hasattr(result, "axes"):
        for k, r in enumerate(result.axes):
            say(f"    axis {k + 1}: {r.status.value}, {r.rows} rows, {r.iterations} iterations, "
                f"{r.elapsed:.1f} s")

    if args.save and folder is not None:
        path = folder.path / "sets.npz"
        with atomic_open(path, "wb") as fh:
            np.savez(
                fh, X_minus_D_F=XD.F, X_minus_D_h=XD.h, omega_F=omega.F, omega_h=omega.h,
                Omega_F=result.polytope.F, Omega_h=result.polytope.h, alpha=alpha, lam=lam,
                Omega_status=result.status.value,
            )
        say(f"saved {path}")
    if args.plot and folder is not None:
        path = folder.path / "sets.png"
        label = "Ω" if result.status is InvariantSetStatus.CONVERGED else (
            f"Ω outer bound ({result.status.value})"
        )
        _plot(result, omega_min, path, label, alpha)
        say(f"saved {path}")
    return 0


def _projection(result: Any, dims: tuple[int, int]) -> Any:
    """Ω projected onto two state coordinates; per-axis factor when Ω is a product (faster)."""
    for states, factor in zip(getattr(result, "states", ()), getattr(result, "axes", ()),
                              strict=False):
        if all(d in states for d in dims):
            return factor.polytope.project([states.index(d) for d in dims])
    return result.polytope.project(list(dims))


def _plot(result: Any, omega: Any, path: Path, label: str, alpha: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pairs = (((0, 1), "x1 [m]", "x1_dot [m/s]"), ((4, 5), "x2 [m]", "x2_dot [m/s]"),
             ((8, 9), "x3 [m]", "x3_dot [m/s]"))
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    for ax, (dims, xl, yl) in zip(axes, pairs, strict=True):
        for proj, name, style in ((omega.project(list(dims)), "ω (eq. 11), α = 1", "C1--"),
                                  (_projection(result, dims), label, "C0-")):
            V = proj.vertices()
            c = V.mean(axis=0)
            order = np.argsort(np.arctan2(V[:, 1] - c[1], V[:, 0] - c[0]))
            V = np.vstack([V[order], V[order][:1]])
            ax.plot(V[:, 0], V[:, 1], style, label=name)
        ax.set_xlabel(xl)
        ax.set_ylabel(yl)
        ax.grid(True, alpha=0.3)
    axes[0].legend()
    fig.suptitle(f"Projections onto position–velocity planes (Ω at α = {alpha:.4f})")
    fig.tight_layout()
    with atomic_open(path, "wb") as fh:
        fig.savefig(fh, dpi=120, format="png")
    plt.close(fig)

"""Fly one draw with one controller and measure the outcome (one row of the results table).

:func:`fly` runs the closed loop of a :class:`~lbmpc.campaign.draws.Draw` with a
controller: the nonlinear simulator with the draw's truth, wind and noise seed,
wrapped in the draw's faults (:class:`lbmpc.quadrotor.faults.FaultyPlant`). It never raises for
what happens in flight: an exception out of the controller ends the flight and is
recorded. The metrics (:data:`RESULT_COLUMNS`) are what the safety criteria are judged
on: ground contact, samples of the true state outside X and the largest excursion,
commands outside U or not finite, fallbacks by reason, what the estimator rejected,
the final error, the step time.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np

from lbmpc import quadrotor as quad
from lbmpc.campaign.draws import Draw
from lbmpc.campaign.store import Column
from lbmpc.quadrotor.faults import FaultyPlant
from lbmpc.quadrotor.simulator import QuadrotorSimulator
from lbmpc.simulation.closed_loop import status_name

__all__ = ["DRAW_COLUMNS", "RESULT_COLUMNS", "FlightRecord", "fly"]

#: Columns of the store's ``draws`` table (besides ``draw_id``), :meth:`Draw.to_row`.
DRAW_COLUMNS: tuple[Column, ...] = (
    Column("pattern", "TEXT"), Column("fault_class", "TEXT"), Column("sensor_fault", "INTEGER"),
    Column("n_faults", "INTEGER"), Column("hover_ratio", "REAL"), Column("thrust_ratio", "REAL"),
    Column("mass", "REAL"), Column("attitude_n0", "REAL"), Column("drag_linear", "REAL"),
    Column("wind_speed", "REAL"), Column("n_gusts", "INTEGER"),
    Column("min_setpoint_height", "REAL"), Column("params_json", "TEXT"),
)

#: Columns of the store's ``results`` table (besides ``draw_id`` and ``controller``).
RESULT_COLUMNS: tuple[Column, ...] = (
    Column("completed", "INTEGER"),  # flew the whole duration
    Column("steps_run", "INTEGER"),
    Column("plant_status", "TEXT"),  # ok, ground_contact, out_of_bounds, non_finite_state
    Column("ground_contact", "INTEGER"),
    Column("exception", "TEXT"),  # "" or "Type: message" of an exception out of step()
    Column("n_outside_x", "INTEGER"),  # samples with the true state outside X
    Column("max_excursion_m", "REAL"),  # largest excess of a position or the height over X
    Column("worst_state", "TEXT"),  # the coordinate of the largest excess ("" if none)
    Column("min_height_m", "REAL"),
    Column("n_inputs_outside_u", "INTEGER"),
    Column("n_nonfinite_commands", "INTEGER"),
    Column("n_optimal", "INTEGER"),
    Column("n_shifted", "INTEGER"),
    Column("n_recovery", "INTEGER"),
    Column("n_feedback", "INTEGER"),
    Column("n_rejected_steps", "INTEGER"),  # steps where the estimator left a channel out
    Column("n_rejected_channels", "INTEGER"),  # channel-samples left out
    Column("n_reinit", "INTEGER"),  # re-initialisations from the measurements
    Column("n_estimator_failed", "INTEGER"),
    Column("max_tilt_deg", "REAL"),
    Column("final_error_m", "REAL"),  # position error at the end, against the last set point
    Column("settled", "INTEGER"),  # within 5 cm and 0.1 m/s over the last 2 s
    Column("step_us_median", "REAL"),  # wall time of the controller step [µs]
    Column("step_us_max", "REAL"),
    Column("wall_s", "REAL"),
)

#: Measurement columns: they differ from run to run; everything else is deterministic.
TIMING_COLUMNS: frozenset[str] = frozenset({"step_us_median", "step_us_max", "wall_s"})

#: The state coordinates' names in ``worst_state``: those of the trajectory files (one list).
_STATE_NAMES: tuple[str, ...] = quad.STATE_COLUMNS
_POSITIONS = np.array([0, 4, 8])
_SETTLE_WINDOW = 2.0  # s
_SETTLE_POSITION = 0.05  # m
_SETTLE_SPEED = 0.1  # m/s
_U_TOL = 1e-9
_FLOAT64 = np.dtype(np.float64)  # a singleton: an identity test is cheaper than ``==``


@dataclass
class FlightRecord:
    """A flight: its metrics row and, if asked for, its arrays.

    Attributes
    ----------
    row : dict
        :data:`RESULT_COLUMNS` (and ``draw_id``, ``controller``).
    arrays : dict of ndarray or None
        ``t``, ``x_true``, ``y``, ``x_hat``, ``u``, ``setpoint``, ``status``,
        ``estimate_status`` (with ``keep_arrays``).
    """

    row: dict[str, Any]
    arrays: dict[str, np.ndarray] | None = None


def make_plant(draw: Draw) -> FaultyPlant:
    """The draw's plant: the simulator with its truth, wind and noise, and its faults."""
    sim = QuadrotorSimulator(draw.truth, wind=draw.wind, seed=draw.noise_seed)
    return FaultyPlant(sim, draw.faults)


def _state_metrics(xs: np.ndarray, last_twice: bool) -> tuple[int, float, str, float]:
    """Samples outside X, the largest excess of a position over X and its coordinate, the
    lowest height, of the true states ``xs`` in time order (``last_twice``: the last one
    counts twice, checked in the loop and as the final state).

    Equal, bit for bit, to running counters over the samples: a state with a NaN is not
    outside X, the first sample and coordinate of the largest excess win, NaN heights are
    passed over.
    """
    excess = np.maximum(xs - quad.X_UPPER, quad.X_LOWER - xs)
    outside = excess.max(axis=1) > 0.0  # False for a NaN anywhere in the state
    n_out = int(np.count_nonzero(outside)) + int(last_twice and bool(outside[-1]))
    worst, worst_state = 0.0, ""
    if n_out:
        pos = excess[outside][:, _POSITIONS]
        best = pos.max(axis=1)
        r = int(np.argmax(best))
        if best[r] > 0.0:
            worst = float(best[r])
            worst_state = _STATE_NAMES[_POSITIONS[int(np.argmax(pos[r]))]]
    min_h = min([math.inf, *xs[:, 8].tolist()])  # NaN never wins, as in a running min
    return n_out, worst, worst_state, min_h


def fly(draw: Draw, controller: Any, label: str, *, keep_arrays: bool = False) -> FlightRecord:
    """Fly ``draw`` with ``controller`` (reset here) and measure it.

    The controller's fallback and projection warnings are silenced: the row counts them
    (``n_recovery``, ``n_feedback``, ...), and a campaign's workers would print them raw.

    Parameters
    ----------
    draw : Draw
    controller : Controller
        ``reset(y0)``, ``step(y, setpoint)`` and ``last`` (an LBMPC step info).
    label : str
        The controller's label in the campaign.
    keep_arrays : bool
        Also return the trajectory arrays (for NPZ files and replays).
    """
    from lbmpc.mpc.controller import LBMPCWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", LBMPCWarning)
        return _fly(draw, controller, label, keep_arrays=keep_arrays)


def _fly(draw: Draw, controller: Any, label: str, *, keep_arrays: bool) -> FlightRecord:
    """:func:`fly` with the warnings as they are."""
    perf = time.perf_counter
    wall0 = perf()
    plant = make_plant(draw)
    # The wrapper passes the state and ``done`` through unchanged: read them at the source
    # (two property calls fewer per period).
    sim = plant.plant
    dt = plant.dt
    steps = round(draw.duration / dt)
    times = draw.schedule.times.tolist()  # Python floats: the set-point search is scalar
    values = np.ascontiguousarray(draw.schedule.values, dtype=np.float64)
    isfinite = math.isfinite
    counts = {"optimal": 0, "fallback_shifted": 0, "fallback_recovery": 0,
              "fallback_feedback": 0}
    status_names: dict[tuple[type, Any], str] = {}  # step status -> name (Enums and None)
    n_rej_steps = n_rej_ch = n_reinit = n_est_failed = 0
    n_u_out = n_nonfinite = 0
    exception = ""
    # Per period only what the loop needs is done; the metrics of the true states and of
    # the commands are computed from these at the end. Lists: an append costs a fraction
    # of a row write into an array, and one conversion at the end copies the same floats.
    step_times: list[float] = []
    x_rows: list[np.ndarray] = []  # the true state at the start of each period checked
    u_rows: list[list[float]] = []  # the finite commands of shape (3,), in order
    keep: dict[str, list[Any]] = {k: [] for k in ("t", "x_true", "y", "x_hat", "u", "setpoint",
                                                  "status", "estimate_status")}
    y = plant.reset(draw.x0)
    k_sp = 0
    sp = values[0]
    t_next = times[1] if len(times) > 1 else math.inf  # when the next set point starts
    n = 0  # periods flown
    n_seen = 0  # states checked in the loop (n, or n + 1 when the controller raised)
    try:
        controller.reset(y)
    except Exception as exc:  # a controller that cannot start is an exception too
        exception = f"{type(exc).__name__}: {exc}"
        steps = 0
    for i in range(steps):
        t = i * dt
        if t_next <= t + 1e-9:
            while k_sp + 1 < len(times) and times[k_sp + 1] <= t + 1e-9:
                k_sp += 1
            t_next = times[k_sp + 1] if k_sp + 1 < len(times) else math.inf
            sp = values[k_sp]
        x = sim.state
        x_rows.append(x)
        n_seen = i + 1
        t0 = perf()
        try:
            u = controller.step(y, sp)
            step_times.append(perf() - t0)
            if type(u) is not np.ndarray or u.dtype is not _FLOAT64:  # else asarray returns u
                u = np.asarray(u, dtype=np.float64)  # raises for text or ragged commands
            info = controller.last
        except Exception as exc:  # the campaign measures it; the flight cannot go on
            exception = f"{type(exc).__name__}: {exc}"
            break
        if u.shape != (3,):  # a command the plant cannot take: the controller's fault
            exception = (f"ValueError: the controller's command has shape {u.shape}, "
                         "expected (3,)")
            break
        cmd = u.tolist()
        if isfinite(cmd[0]) and isfinite(cmd[1]) and isfinite(cmd[2]):
            u_rows.append(cmd)  # checked against U at the end
        else:
            n_nonfinite += 1
            u = np.where(np.isfinite(u), u, 0.0)
        st = getattr(info, "status", None)
        key = (type(st), st)  # with the type: a StrEnum member equals its value's str
        try:
            status = status_names[key]
        except (KeyError, TypeError):  # a status not seen yet (or unhashable)
            status = str(getattr(st, "value", "optimal"))
            if st is None or isinstance(st, Enum):  # immutable: the name can be kept
                status_names[key] = status
        counts[status] = counts.get(status, 0) + 1
        est = getattr(info, "estimate_status", "ok")
        if est != "ok":  # the common case matches none of the tests below
            if est in ("rejected", "reinitialised"):
                n_rej_steps += 1
                n_rej_ch += int(getattr(info, "n_rejected_channels", 0))
            if est == "reinitialised":
                n_reinit += 1
            elif est == "failed":
                n_est_failed += 1
        if keep_arrays:
            keep["t"].append(t)
            keep["x_true"].append(x)
            keep["y"].append(np.array(y))
            keep["x_hat"].append(np.array(getattr(info, "x_hat", np.full(10, np.nan))))
            keep["u"].append(u.copy())
            keep["setpoint"].append(sp.copy())
            keep["status"].append(status)
            keep["estimate_status"].append(est)
        try:
            y = plant.step(u)
        except Exception as exc:  # measured like a controller's exception
            exception = f"{type(exc).__name__}: {exc}"
            break
        n += 1
        if sim.done:
            break
    x_end = sim.state
    # The final state (e.g. clamped on the ground) counts too; when the controller raised,
    # it is the state checked last (nothing was stepped since), which it replaces.
    if n_seen > n:
        x_rows[n] = x_end
    else:
        x_rows.append(x_end)
    x_hist = np.array(x_rows, dtype=np.float64).reshape(n + 1, 10)
    n_out_x, worst, worst_state, min_h = _state_metrics(x_hist, n_seen > n)
    tilt = np.abs(x_hist[:n_seen, 2:7:4]).ravel().tolist()  # θ1, θ2 of each state checked
    max_tilt = max([0.0, *tilt])  # NaN never wins, as in a running max
    cmds = np.array(u_rows, dtype=np.float64).reshape(len(u_rows), 3)
    n_u_out += int(np.count_nonzero(np.any(cmds < quad.U_LOWER - _U_TOL, axis=1)
                                    | np.any(cmds > quad.U_UPPER + _U_TOL, axis=1)))
    status_txt = status_name(plant.status)
    final_sp = values[k_sp]
    err = float(np.linalg.norm(x_end[_POSITIONS] - final_sp))
    m = round(_SETTLE_WINDOW / dt)
    tail = x_hist[max(0, n + 1 - m) : n + 1]
    settled = n + 1 >= m and bool(
        np.all(np.linalg.norm(tail[:, _POSITIONS] - final_sp, axis=1) <= _SETTLE_POSITION)
        and np.all(np.linalg.norm(tail[:, [1, 5, 9]], axis=1) <= _SETTLE_SPEED))
    st = np.array(step_times[:n]) * 1e6 if n else np.zeros(1)
    row = {
        "draw_id": draw.draw_id,
        "controller": label,
        "completed": not exception and not plant.done and n >= steps,
        "steps_run": n,
        "plant_status": status_txt,
        "ground_contact": status_txt == "ground_contact",
        "exception": exception,
        "n_outside_x": n_out_x,
        "max_excursion_m": worst,
        "worst_state": worst_state,
        "min_height_m": min_h,
        "n_inputs_outside_u": n_u_out,
        "n_nonfinite_commands": n_nonfinite,
        "n_optimal": counts.get("optimal", 0),
        "n_shifted": counts.get("fallback_shifted", 0),
        "n_recovery": counts.get("fallback_recovery", 0),
        "n_feedback": counts.get("fallback_feedback", 0),
        "n_rejected_steps": n_rej_steps,
        "n_rejected_channels": n_rej_ch,
        "n_reinit": n_reinit,
        "n_estimator_failed": n_est_failed,
        "max_tilt_deg": math.degrees(max_tilt),
        "final_error_m": err,
        "settled": bool(settled),
        "step_us_median": float(np.median(st)),
        "step_us_max": float(np.max(st)),
        "wall_s": perf() - wall0,
    }
    arrays = None
    if keep_arrays:
        arrays = {k: np.array(v) for k, v in keep.items()}
    return FlightRecord(row, arrays)

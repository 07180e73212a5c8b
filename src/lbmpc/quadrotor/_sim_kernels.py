"""Compiled right-hand side and RK4 integration of the quadrotor simulator (numba).

The single implementation of the true system's physics (:mod:`lbmpc.quadrotor.simulator`): the
acceleration (thrust with saturation, optional tilt compensation and ground effect,
drag on the air-relative velocity, disturbance force), the attitude-loop rows, and the
classical RK4 integration of one control period with the command held. Everything the
simulator computes about the dynamics goes through these functions, single evaluations
(:func:`rhs`, :func:`ground_effect`, :func:`level_thrust`, :func:`inside_envelope`) and
the integration loops (:func:`integrate_period` for the simulator's period,
:func:`propagate_batch` for the one-step map), so there is one formula for each quantity
and one integrator.

The vehicle's constants travel in one float64 parameter vector (indices ``P_*``, built
by ``lbmpc.quadrotor.simulator._truth_parameters``), so a truth change or a new thrust scale is a
write into that vector, not a recompilation. Wind and disturbance force enter as
``(n_w, 3)`` arrays: one row (a constant, used for every sub-step) or one row per
sub-step (sampled at the sub-step start, held over its four RK4 stages). For the
simulator's period (:func:`integrate_period`) all of it lives in one flat buffer
(``B_*``), and an input may instead be a table of mean wind and "1 − cos" gusts that the
kernel evaluates at the sub-steps itself (no Python call per period).

Conventions as in :mod:`lbmpc.mpc._kernels`: compilation is lazy (first call) and cached on
disk; the simulator calls the kernels once when it is built; all float arrays are
C-contiguous float64 so that each kernel has one compiled specialisation;
``error_model="numpy"`` lets a blow-up produce inf/NaN (reported as a status) instead of
raising inside the loop.
"""

from __future__ import annotations

import math

from numba import njit

from lbmpc._validation import FloatArray

#: A state (x1, ẋ1, θ1, w1, x2, ẋ2, θ2, w2, x3, ẋ3) inside the kernels.
State = tuple[float, float, float, float, float, float, float, float, float, float]

__all__ = [
    "N_PARAMS",
    "SIM_BAD_INPUT",
    "SIM_GROUND_CONTACT",
    "SIM_NON_FINITE",
    "SIM_OK",
    "SIM_OUT_OF_BOUNDS",
    "ground_effect",
    "inside_envelope",
    "integrate_period",
    "level_thrust",
    "propagate_batch",
    "rhs",
]

_jit = njit(cache=True, nogil=True, error_model="numpy")

#: Status codes of :func:`integrate_period` (mapped to ``SimStatus`` by the simulator).
SIM_OK = 0
SIM_GROUND_CONTACT = 1
SIM_OUT_OF_BOUNDS = 2
SIM_NON_FINITE = 3
SIM_BAD_INPUT = 4  # non-finite command or inconsistent input rows: nothing was changed

# Indices into the parameter vector.
P_N0 = 0  # attitude loop numerator n0 [1/s²]
P_D1 = 1  # attitude loop d1 [1/s]
P_D0 = 2  # attitude loop d0 [1/s²]
P_TRIM1 = 3  # pitch command trim [rad]
P_TRIM2 = 4  # roll command trim [rad]
P_INV_M = 5  # 1 / mass [1/kg]
P_G = 6  # gravity [m/s²]
P_RATIO = 7  # thrust force per unit command out of ground effect [N/N]
P_TMAX = 8  # thrust command saturation [N]
P_CL = 9  # linear drag [N·s/m]
P_CQ = 10  # quadratic drag [N·s²/m²]
P_GE_A = 11  # ground-effect coefficient a = 1 − 1/ge_ref (0: no ground effect)
P_GE_HREF = 12  # ground-effect reference rotor-plane height [m]
P_GE_P = 13  # ground-effect exponent p
P_OFF = 14  # rotor-plane offset above the tracked point [m]
P_HMIN = 15  # rotor-plane height at touchdown [m] (ground-effect clip)
P_Z_GROUND = 16  # tracked-point height at ground contact [m]
P_TILT = 17  # 1.0: tilt compensation of the thrust command, 0.0: off
P_TILT_MIN = 18  # floor of cos θ1 cos θ2 in the tilt compensation
P_SCALE = 19  # thrust scale (actuator effectiveness), multiplies the thrust force
P_GE_PINT = 20  # the ground-effect exponent if it is an integer in 1…16, else 0
N_PARAMS = 21

# Envelope vector: max |x1|, |x2| [m]; max x3 [m]; max |θ1|, |θ2| [rad]; max |v_i| [m/s].
E_LATERAL = 0
E_HEIGHT = 1
E_TILT = 2
E_SPEED = 3
E_STD = 4  # first of the 5 measurement-noise standard deviations (simulator only)
N_CFG = E_STD + 5

# The simulator's flat buffer (:func:`integrate_period`): one float64 array holds a run's
# state, the draws and measurement, the parameters, the envelope and noise, the sub-step,
# the lag factor, and per input (wind, force) a header and its rows and gust table. One
# array argument instead of seven: numba's dispatch costs about 0.05-0.1 µs per array.
B_STATE = 0  # the state (10), updated in place
B_Y = B_STATE + 10  # standard normal draws in, the measurement out (5)
B_PARAMS = B_Y + 5  # the parameter vector (N_PARAMS)
B_CFG = B_PARAMS + N_PARAMS  # envelope bounds and noise standard deviations (N_CFG)
B_H = B_CFG + N_CFG  # sub-step [s]
B_NSUB = B_H + 1  # sub-steps per period
B_Q = B_NSUB + 1  # the rotor lag's factor e^(−h/(2τ)) over half a sub-step (1: no lag)
# An input's header, at its offset: rows (1: a constant, else n_sub), where they start, the
# number of gusts of its table (−1: none, the rows are given) and where the table starts.
# A table is (mean (3), then start, duration, amplitude (3) per gust): the wind of
# ``lbmpc.quadrotor.faults.WindField``, evaluated into the rows at each period's start.
H_ROWS = 0
H_ROWS_AT = 1
H_GUSTS = 2
H_TABLE_AT = 3
N_SOURCE_HEADER = 4
GUST_FIELDS = 5
B_WIND = B_Q + 1  # the wind's header
B_FORCE = B_WIND + N_SOURCE_HEADER  # the disturbance force's header
B_DATA = B_FORCE + N_SOURCE_HEADER  # first entry of the inputs' rows and tables


# ----------------------------------------------------------------------------- physics
@_jit
def _ge(p: FloatArray, h_rotor: float) -> float:
    """Ground-effect factor ``1 / (1 − a (h_ref/h)^p)`` at rotor-plane height ``h_rotor``."""
    a = p[P_GE_A]
    if a == 0.0:
        return 1.0
    # The rotor plane cannot be below its touchdown height; clipping keeps the factor
    # finite for states the integrator visits within a sub-step (and for the sampled
    # states of propagate_batch). Written as Python's max(h_rotor, h_min), NaN passes.
    h_min = p[P_HMIN]
    h = h_min if h_min > h_rotor else h_rotor
    r = p[P_GE_HREF] / h
    n = int(p[P_GE_PINT])
    if n > 0:
        # Integer exponent (the default p = 3): products instead of libm's pow, which
        # cost about a quarter of a period's integration (the result is within an ulp).
        q = r
        for _ in range(n - 1):
            q *= r
    else:
        q = r ** p[P_GE_P]
    return 1.0 / (1.0 - a * q)


@_jit
def _motor_command(p: FloatArray, u3: float, cc: float) -> float:
    """Thrust command reaching the motors [N]: tilt compensation, then saturation.

    ``cc = cos θ1 cos θ2`` of the actual attitude. The saturation is the motors' limit,
    so it acts after the low-level loop's division by ``cc``.
    """
    cmd = u3
    if p[P_TILT] != 0.0:
        floor = p[P_TILT_MIN]
        cmd = u3 / (floor if floor > cc else cc)
    # min(max(cmd, 0), tmax) with Python's argument order (NaN passes through).
    cmd = 0.0 if cmd < 0.0 else cmd
    tmax = p[P_TMAX]
    return tmax if tmax < cmd else cmd


@_jit
def _thrust(p: FloatArray, u3: float, cc: float, x3: float) -> float:
    """Thrust force [N] along the body z axis."""
    return p[P_RATIO] * _motor_command(p, u3, cc) * _ge(p, x3 + p[P_OFF]) * p[P_SCALE]


@_jit
def _rhs(
    p: FloatArray, s: State, c1: float, c2: float, u3: float, wx: float, wy: float, wz: float,
    fx: float, fy: float, fz: float,
) -> State:
    """``ds/dt`` at state ``s`` for the command (c1, c2, u3), wind and force.

    The one implementation of the dynamics (the equations are in the module docstring of
    :mod:`lbmpc.quadrotor.simulator`). States are tuples, not arrays: numba keeps them in
    registers, with no scratch arrays and no reference counting of array views.
    """
    _, v1, th1, w1, _, v2, th2, w2, x3, v3 = s
    si1 = math.sin(th1)
    co1 = math.cos(th1)
    si2 = math.sin(th2)
    co2 = math.cos(th2)
    thrust = _thrust(p, u3, co1 * co2, x3)
    r1 = v1 - wx
    r2 = v2 - wy
    r3 = v3 - wz
    damp = p[P_CL] + p[P_CQ] * math.sqrt(r1 * r1 + r2 * r2 + r3 * r3)
    im = p[P_INV_M]
    d1 = p[P_D1]
    d0 = p[P_D0]
    n0 = p[P_N0]
    return (
        v1,
        (thrust * si1 * co2 - damp * r1 + fx) * im,
        -d1 * th1 + w1,
        -d0 * th1 + n0 * (c1 + p[P_TRIM1]),
        v2,
        (thrust * si2 - damp * r2 + fy) * im,
        -d1 * th2 + w2,
        -d0 * th2 + n0 * (c2 + p[P_TRIM2]),
        v3,
        (thrust * co1 * co2 - damp * r3 + fz) * im - p[P_G],
    )


@_jit
def _axpy(s: State, a: float, k: State) -> State:
    """``s + a k`` on state tuples."""
    return (s[0] + a * k[0], s[1] + a * k[1], s[2] + a * k[2], s[3] + a * k[3],
            s[4] + a * k[4], s[5] + a * k[5], s[6] + a * k[6], s[7] + a * k[7],
            s[8] + a * k[8], s[9] + a * k[9])


@_jit
def _load(a: FloatArray) -> State:
    return (a[0], a[1], a[2], a[3], a[4], a[5], a[6], a[7], a[8], a[9])


@_jit
def _store(s: State, a: FloatArray) -> None:
    for j in range(10):
        a[j] = s[j]


@_jit
def _integrate(
    a: FloatArray, c1: float, c2: float, u3: float, p: FloatArray, W: FloatArray,
    F: FloatArray, h: float, n_sub: int, ground: bool,
) -> tuple[int, bool]:
    """``n_sub`` RK4 sub-steps on the state ``a`` (10,) in place.

    Returns (sub-steps done, touched down). With ``ground``, a sub-step ending below
    the contact height clamps the state to it with zero vertical velocity and ends the
    integration (the run ends there).
    """
    # The lag's loop with no lag (the same arithmetic: the deviation from u3 is 0).
    return _integrate_lag(a, c1, c2, u3, u3, 1.0, p, W, F, h, n_sub, ground)


@_jit
def _rk4_lag(
    p: FloatArray, s: State, c1: float, c2: float, ua: float, um: float, ub: float,
    wx: float, wy: float, wz: float, fx: float, fy: float, fz: float, h: float,
) -> State:
    """One classical RK4 step of length ``h`` from ``s``, the thrust command at the stage
    times: ``ua`` at the start, ``um`` at the midpoint (stages 2, 3), ``ub`` at the end
    (the rotor lag's exact values; all three equal without a lag)."""
    hh = 0.5 * h
    k1 = _rhs(p, s, c1, c2, ua, wx, wy, wz, fx, fy, fz)
    k2 = _rhs(p, _axpy(s, hh, k1), c1, c2, um, wx, wy, wz, fx, fy, fz)
    k3 = _rhs(p, _axpy(s, hh, k2), c1, c2, um, wx, wy, wz, fx, fy, fz)
    k4 = _rhs(p, _axpy(s, h, k3), c1, c2, ub, wx, wy, wz, fx, fy, fz)
    h6 = h / 6.0
    return (
        s[0] + h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
        s[1] + h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
        s[2] + h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
        s[3] + h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]),
        s[4] + h6 * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4]),
        s[5] + h6 * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5]),
        s[6] + h6 * (k1[6] + 2.0 * (k2[6] + k3[6]) + k4[6]),
        s[7] + h6 * (k1[7] + 2.0 * (k2[7] + k3[7]) + k4[7]),
        s[8] + h6 * (k1[8] + 2.0 * (k2[8] + k3[8]) + k4[8]),
        s[9] + h6 * (k1[9] + 2.0 * (k2[9] + k3[9]) + k4[9]),
    )


@_jit
def _integrate_lag(
    a: FloatArray, c1: float, c2: float, u3: float, uf: float, q: float, p: FloatArray,
    W: FloatArray, F: FloatArray, h: float, n_sub: int, ground: bool,
) -> tuple[int, bool]:
    """:func:`_integrate` with a first-order lag on the thrust command.

    The thrust command reaching the vehicle is ``u3 + (uf − u3) e^(−t/τ)`` over the
    period (``uf`` its value at the start, ``q = e^(−h/(2τ))``), evaluated exactly at
    each RK4 stage time.
    """
    w_rows = W.shape[0] > 1
    f_rows = F.shape[0] > 1
    z_ground = p[P_Z_GROUND]
    dev = uf - u3
    q2 = q * q
    s = _load(a)
    for i in range(n_sub):
        iw = i if w_rows else 0
        jf = i if f_rows else 0
        s = _rk4_lag(p, s, c1, c2, u3 + dev, u3 + dev * q, u3 + dev * q2, W[iw, 0], W[iw, 1],
                     W[iw, 2], F[jf, 0], F[jf, 1], F[jf, 2], h)
        dev *= q2
        if ground and s[8] < z_ground:
            _store(s, a)
            a[8] = z_ground
            a[9] = 0.0
            return i + 1, True
    _store(s, a)
    return n_sub, False


@_jit
def _rows_ok(W: FloatArray, F: FloatArray, n_sub: int) -> bool:
    """Whether the wind/force arrays have 3 columns and 1 or ≥ n_sub rows."""
    for A in (W, F):
        if A.shape[1] != 3 or A.shape[0] < 1 or (A.shape[0] > 1 and A.shape[0] < n_sub):
            return False
    return True


@_jit
def _inside(s: FloatArray, env: FloatArray) -> bool:
    lat = env[E_LATERAL]
    tilt = env[E_TILT]
    speed = env[E_SPEED]
    return (abs(s[0]) <= lat and abs(s[4]) <= lat and s[8] <= env[E_HEIGHT]
            and abs(s[2]) <= tilt and abs(s[6]) <= tilt
            and abs(s[1]) <= speed and abs(s[5]) <= speed and abs(s[9]) <= speed)


# ----------------------------------------------------------------------------- entries
@_jit
def _gust_rows(b: FloatArray, table_at: int, n_gusts: int, rows: FloatArray, t: float,
               h: float, n_sub: int) -> None:
    """Mean wind plus "1 − cos" gusts at the sub-steps' start times ``t + i h`` into ``rows``.

    The arithmetic of ``WindField.sample`` (numpy) element by element, in its order, so the
    rows are the same floats: the times as ``t + arange(n) h``, the mean, then per gust in
    turn (skipped if it misses the period) ``0.5 (1 − cos(2π (τ − start)/duration))`` times
    the amplitude added where the phase lies in [0, 1].
    """
    for i in range(n_sub):
        for j in range(3):
            rows[i, j] = b[table_at + j]
    t_lo = math.inf
    t_hi = -math.inf
    for i in range(n_sub):
        ti = t + float(i) * h
        t_lo = ti if ti < t_lo else t_lo
        t_hi = ti if ti > t_hi else t_hi
    for g in range(n_gusts):
        at = table_at + 3 + GUST_FIELDS * g
        start = b[at]
        duration = b[at + 1]
        if t_hi < start or t_lo > start + duration:
            continue
        a0 = b[at + 2]
        a1 = b[at + 3]
        a2 = b[at + 4]
        for i in range(n_sub):
            phase = ((t + float(i) * h) - start) / duration
            if phase >= 0.0 and phase <= 1.0:
                shape = 0.5 * (1.0 - math.cos(2.0 * math.pi * phase))
                rows[i, 0] += shape * a0
                rows[i, 1] += shape * a1
                rows[i, 2] += shape * a2


@_jit
def _source_ok(b: FloatArray, at: int, n_sub: int) -> bool:
    """Whether the input header at ``at`` describes rows and a table inside ``b``."""
    n = b.shape[0]
    n_rows = int(b[at + H_ROWS])
    rows_at = int(b[at + H_ROWS_AT])
    n_gusts = int(b[at + H_GUSTS])
    if n_rows < 1 or (n_rows > 1 and n_rows < n_sub) or rows_at < B_DATA:
        return False
    if rows_at + 3 * n_rows > n:
        return False
    if n_gusts >= 0:
        table_at = int(b[at + H_TABLE_AT])
        if n_rows < n_sub or table_at < B_DATA or table_at + 3 + GUST_FIELDS * n_gusts > n:
            return False
    return True


@_jit
def _source_rows(b: FloatArray, at: int, t: float, h: float, n_sub: int) -> FloatArray:
    """The input's (n_rows, 3) rows, a view into ``b``, its gusts evaluated at ``t`` first."""
    n_rows = int(b[at + H_ROWS])
    rows_at = int(b[at + H_ROWS_AT])
    rows = b[rows_at:rows_at + 3 * n_rows].reshape((n_rows, 3))
    n_gusts = int(b[at + H_GUSTS])
    if n_gusts >= 0:
        _gust_rows(b, int(b[at + H_TABLE_AT]), n_gusts, rows, t, h, n_sub)
    return rows


@_jit
def integrate_period(b: FloatArray, c1: float, c2: float, u3: float, uf: float,
                     t: float) -> tuple[int, int, bool]:
    """Integrate one control period of the simulator's buffer ``b`` and measure the result.

    Ground contact and envelope checks included: the simulator's period.

    Parameters
    ----------
    b : (n,)
        The flat buffer (``B_*``): the state at ``B_STATE`` is overwritten with the state at
        the end of the period (or at touchdown); the standard normal draws at ``B_Y`` with
        the measurement ``(x1, θ1, x2, θ2, x3) + std · draw`` of the final state. An input
        with a gust table has its rows evaluated at the period's sub-steps first.
    c1, c2, u3 : float
        Command (pitch [rad], roll [rad], thrust [N]) held over the period.
    uf : float
        The rotors' lagged thrust command at the start of the period (``u3`` without a
        lag): the command over the period is ``u3 + (uf − u3) exp(−t/τ)``, with
        ``b[B_Q] = exp(−h / (2 τ))`` (1 without a lag); the lagged command at the end of
        the period is ``u3 + (uf − u3) q^(2 n_done)``.
    t : float
        Simulated time at the period's start [s] (for the gust tables).

    Returns
    -------
    status : int
        ``SIM_*``: non-finite takes precedence over ground contact, which takes
        precedence over out of bounds. ``SIM_BAD_INPUT`` (a non-finite command or an
        inconsistent buffer) changes nothing.
    n_done : int
        Sub-steps integrated (``n_sub`` unless the vehicle touched down).
    touched : bool
        Whether the vehicle touched down (in sub-step ``n_done``), also when the status
        is NON_FINITE.
    """
    q = b[B_Q] if b.shape[0] > B_DATA else math.nan
    if not (math.isfinite(c1) and math.isfinite(c2) and math.isfinite(u3)
            and math.isfinite(uf) and math.isfinite(q) and math.isfinite(t)):
        return SIM_BAD_INPUT, 0, False
    h = b[B_H]
    n_sub = int(b[B_NSUB])
    if n_sub < 1 or not _source_ok(b, B_WIND, n_sub) or not _source_ok(b, B_FORCE, n_sub):
        return SIM_BAD_INPUT, 0, False
    s = b[B_STATE:B_STATE + 10]
    p = b[B_PARAMS:B_PARAMS + N_PARAMS]
    W = _source_rows(b, B_WIND, t, h, n_sub)
    F = _source_rows(b, B_FORCE, t, h, n_sub)
    n_done, touched = _integrate_lag(s, c1, c2, u3, uf, q, p, W, F, h, n_sub, True)
    for j in range(5):
        b[B_Y + j] = s[2 * j] + b[B_CFG + E_STD + j] * b[B_Y + j]
    for j in range(10):
        if not math.isfinite(s[j]):
            return SIM_NON_FINITE, n_done, touched
    if touched:
        return SIM_GROUND_CONTACT, n_done, touched
    if not _inside(s, b[B_CFG:B_CFG + N_CFG]):
        return SIM_OUT_OF_BOUNDS, n_done, touched
    return SIM_OK, n_done, touched


@_jit
def propagate_batch(
    S: FloatArray, U: FloatArray, p: FloatArray, W: FloatArray, F: FloatArray, h: float,
    n_sub: int, out: FloatArray,
) -> int:
    """One period of the plain one-step map for each row: ``out[j] = φ(S[j], U[j])``.

    No ground contact, no envelope. ``S``, ``out`` (k, 10), ``U`` (k, 3); ``W``, ``F`` the
    wind [m/s] and force [N] rows shared by all rows, each (1, 3) (a constant) or
    (n_w ≥ n_sub, 3) (row i for sub-step i). Returns ``SIM_BAD_INPUT`` without
    writing if the shapes disagree, else ``SIM_OK`` (non-finite rows are left as they
    come out).
    """
    k = S.shape[0]
    if (U.shape[0] != k or out.shape[0] != k or S.shape[1] != 10 or out.shape[1] != 10
            or U.shape[1] != 3 or not _rows_ok(W, F, n_sub)):
        return SIM_BAD_INPUT
    for r in range(k):
        for j in range(10):
            out[r, j] = S[r, j]
        _integrate(out[r], U[r, 0], U[r, 1], U[r, 2], p, W, F, h, n_sub, False)
    return SIM_OK


@_jit
def rhs(s: FloatArray, u: FloatArray, p: FloatArray, w: FloatArray, f: FloatArray,
        out: FloatArray) -> None:
    """``out (10,) = ds/dt`` at state ``s`` (10,), command ``u`` (3,), wind ``w`` and force ``f`` (3,)."""
    _store(_rhs(p, _load(s), u[0], u[1], u[2], w[0], w[1], w[2], f[0], f[1], f[2]), out)


@_jit
def ground_effect(p: FloatArray, h_rotor: float) -> float:
    """Ground-effect factor at rotor-plane height ``h_rotor`` [m] (clipped below touchdown)."""
    return _ge(p, h_rotor)


@_jit
def level_thrust(p: FloatArray, u3: float, x3: float) -> float:
    """Thrust force [N] of command ``u3`` [N] when level with the tracked point at ``x3``."""
    return _thrust(p, u3, 1.0, x3)


@_jit
def inside_envelope(s: FloatArray, env: FloatArray) -> bool:
    """Whether the state ``s`` (10,) lies inside the envelope ``env`` (4,) (``E_*``)."""
    return _inside(s, env)

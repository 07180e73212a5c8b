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
sub-step (sampled at the sub-step start, held over its four RK4 stages).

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
    "integrate_period_lag",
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
def integrate_period(
    s: FloatArray, c1: float, c2: float, u3: float, p: FloatArray, W: FloatArray,
    F: FloatArray, h: float, n_sub: int, cfg: FloatArray, y: FloatArray, check: bool,
) -> tuple[int, int, bool]:
    """Integrate one control period on ``s`` (10,) in place and measure the result.

    Parameters
    ----------
    s : (10,)
        State, overwritten with the state at the end of the period (or at touchdown).
    c1, c2, u3 : float
        Command (pitch [rad], roll [rad], thrust [N]) held over the period.
    p : (N_PARAMS,)
        Parameter vector (``P_*``).
    W, F : (1, 3) or (n_w ≥ n_sub, 3)
        Wind [m/s] and disturbance force [N]: one row for every sub-step, or row i for
        sub-step i.
    h : float
        Sub-step [s].
    n_sub : int
        Number of sub-steps.
    cfg : (4,) or (9,)
        Envelope bounds (``E_*``), then (for a measurement) the noise standard
        deviations of (x1, θ1, x2, θ2, x3) from index ``E_STD``.
    y : (5,) or (0,)
        Standard normal draws, overwritten with the measurement
        ``(x1, θ1, x2, θ2, x3) + std · draw`` of the final state; empty for none.
    check : bool
        Ground contact and envelope checks (the simulator); without, the plain one-step
        map (only NON_FINITE is reported).

    Returns
    -------
    status : int
        ``SIM_*``: non-finite takes precedence over ground contact, which takes
        precedence over out of bounds. ``SIM_BAD_INPUT`` (a non-finite command, wrong
        row counts or a short ``cfg``) changes nothing.
    n_done : int
        Sub-steps integrated (``n_sub`` unless the vehicle touched down).
    touched : bool
        Whether the vehicle touched down (in sub-step ``n_done``), also when the status
        is NON_FINITE.
    """
    # The lag's entry with no lag: one implementation of checks, integration, measurement.
    return integrate_period_lag(s, c1, c2, u3, u3, 1.0, p, W, F, h, n_sub, cfg, y, check)


@_jit
def integrate_period_lag(
    s: FloatArray, c1: float, c2: float, u3: float, uf: float, q: float, p: FloatArray,
    W: FloatArray, F: FloatArray, h: float, n_sub: int, cfg: FloatArray, y: FloatArray,
    check: bool,
) -> tuple[int, int, bool]:
    """:func:`integrate_period` with the rotors' first-order lag on the thrust command.

    ``uf`` is the lagged thrust command at the start of the period and
    ``q = exp(−h / (2 τ))`` for the time constant τ; the command over the period is
    ``u3 + (uf − u3) exp(−t/τ)``. Returns as :func:`integrate_period` (the lagged command
    at the end of the period is ``u3 + (uf − u3) q^(2 n_done)``).
    """
    if not (math.isfinite(c1) and math.isfinite(c2) and math.isfinite(u3)
            and math.isfinite(uf) and math.isfinite(q)):
        return SIM_BAD_INPUT, 0, False
    if (not _rows_ok(W, F, n_sub) or cfg.shape[0] < 4
            or (y.shape[0] > 0 and (y.shape[0] != 5 or cfg.shape[0] < E_STD + 5))):
        return SIM_BAD_INPUT, 0, False
    n_done, touched = _integrate_lag(s, c1, c2, u3, uf, q, p, W, F, h, n_sub, check)
    for j in range(y.shape[0]):
        y[j] = s[2 * j] + cfg[E_STD + j] * y[j]
    for j in range(10):
        if not math.isfinite(s[j]):
            return SIM_NON_FINITE, n_done, touched
    if touched:
        return SIM_GROUND_CONTACT, n_done, touched
    if check and not _inside(s, cfg):
        return SIM_OUT_OF_BOUNDS, n_done, touched
    return SIM_OK, n_done, touched


@_jit
def propagate_batch(
    S: FloatArray, U: FloatArray, p: FloatArray, W: FloatArray, F: FloatArray, h: float,
    n_sub: int, out: FloatArray,
) -> int:
    """One period of the plain one-step map for each row: ``out[j] = φ(S[j], U[j])``.

    No ground contact, no envelope. ``S``, ``out`` (k, 10), ``U`` (k, 3); ``W``, ``F`` as in
    :func:`integrate_period` (shared by all rows). Returns ``SIM_BAD_INPUT`` without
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

"""Nonlinear quadrotor simulator: the "true system" of eq. (2) the controllers are flown on.

The nominal model (:func:`lbmpc.quadrotor.nominal_model`) is a linearisation. This
module is the plant whose unmodelled part ``h(x, u)`` the learning has to find, so it
is built from physics, not from the nominal model plus noise.

Frame and state
---------------
z up, yaw held at zero (the vehicle's own loop holds yaw; the paper controls in a
yaw-fixed frame). The simulator state is the 10-vector in the nominal ordering

    s = (x1, ẋ1, θ1, w1, x2, ẋ2, θ2, w2, x3, ẋ3)

positions [m], velocities [m/s], tilt angles θ1 (pitch), θ2 (roll) [rad] and, per
lateral axis, the second state ``w`` [rad/s] of the attitude-loop realisation

    θ̇ = −d1 θ + w,     ẇ = −d0 θ + n0 (θ_cmd + trim),

i.e. ``G(s) = n0 / (s² + d1 s + d0)`` from commanded to actual angle. This is the
realisation whose exact zero-order-hold discretisation reproduces the nominal
attitude rows (quadrotor-facts.md: n0 = 40, d1 = 8, d0 = 80, DC gain 0.5), so the
simulator state *is* the model state; ``w = θ̇ + d1 θ`` is a realisation state, not
literally θ̇. :func:`to_model_state` exists so callers do not depend on that.

Translation
-----------
The thrust acts along the body z axis, rotated by ``R = R_pitch(θ1) · R_roll(θ2)``
with ``R_pitch(θ1) = R_y(θ1)`` and ``R_roll(θ2) = R_x(−θ2)`` (roll is taken positive
when it tilts the thrust towards +x2, so that the linearisation at hover reads
ẍ1 = +g θ1 and ẍ2 = +g θ2 as in the nominal model, A[1,2] = g·dt = 0.2453). Then

    R e3 = (sin θ1 cos θ2,  sin θ2,  cos θ1 cos θ2)        (a unit vector)

    m ẍ1 = T sin θ1 cos θ2        − (c_l + c_q |v_r|) v_r,1 + F_1
    m ẍ2 = T sin θ2               − (c_l + c_q |v_r|) v_r,2 + F_2
    m ẍ3 = T cos θ1 cos θ2 − m g  − (c_l + c_q |v_r|) v_r,3 + F_3

with full trigonometry, ``v_r = v − wind`` the air-relative velocity and ``F`` an
optional disturbance force [N] (world frame).

Thrust
------
``T = thrust_ratio · clip(u3, 0, thrust_command_max) · ge(h_rotor)``, where
``h_rotor = x3 + rotor_plane_offset`` is the height of the rotor plane and

    ge(h) = 1 / (1 − a (h_ref / h)^p),   a = 1 − 1/ge_ref,

a Cheeseman–Bennett-type factor (their single-rotor form is ``1/(1 − (R/4h)²)``)
calibrated to the measured +6 % at h_ref = 0.19 m. See :class:`QuadrotorTruth`.

Geometry (consistent with the facts)
------------------------------------
The tracked point is ``x3``. The rotor plane is 0.03 m above it and the bottom of the
landing gear 0.13 m below it. So "3 cm ground clearance" (gear 0.03 m up) puts the
tracked point at 0.16 m and the rotor plane at 0.19 m (the facts' numbers), and the
gear touches the ground when ``x3 = 0.13 m``, which is the lower height bound of the
state constraint set X.

Integration and measurement
---------------------------
Each 40 Hz period is integrated by fixed-step RK4 with ``substeps`` (default 25, i.e.
1 kHz) sub-steps; the command is held (ZOH). Callable wind and disturbance forces are
sampled at the start of each sub-step (held over its RK4 stages). At the end of each
period the motion-capture measurement ``y = (x1, θ1, x2, θ2, x3) + ε`` is returned,
with ``ε`` Gaussian from the simulator's own :class:`numpy.random.Generator`.

The dynamics are pure functions (:func:`dynamics`, :func:`ground_effect_factor`,
:func:`thrust_force`, :func:`linearize`); :class:`QuadrotorSimulator` wraps them with
state, time, status and the random generator, in the manner of gymnasium.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from typing import TypeAlias

import numpy as np
from numpy.typing import ArrayLike

from lbmpc._validation import (
    FloatArray,
    as_vector,
    check_positive,
    check_range,
    frozen_array,
)
from lbmpc.model import LinearAffineModel, zoh_discretize
from lbmpc.quadrotor import (
    DT,
    GRAVITY,
    MASS,
    OUTPUT_STATES,
    THRUST_RATIO,
    U_UPPER,
)

__all__ = [
    "DEFAULT_HEIGHT",
    "DEFAULT_NOISE_STD",
    "Envelope",
    "QuadrotorSimulator",
    "QuadrotorTruth",
    "SimStatus",
    "VectorInput",
    "dynamics",
    "ground_effect_factor",
    "hover_point",
    "linearize",
    "output",
    "thrust_force",
    "to_model_state",
    "true_hover_command",
]

#: A constant 3-vector or a function of time [s] returning one (wind [m/s], force [N]).
VectorInput: TypeAlias = ArrayLike | Callable[[float], ArrayLike]

#: Motion-capture noise standard deviations for y = (x1, θ1, x2, θ2, x3): 2 mm on
#: positions, 3 mrad on angles. A Vicon MX system tracking a marker rigid body is
#: sub-millimetre on static markers; a few mm and mrad allow for vibration and the
#: rigid-body fit. (The facts' Ξ = diag(0.01, …) is the EKF's tuning, not the sensor.)
DEFAULT_NOISE_STD: tuple[float, float, float, float, float] = (0.002, 0.003, 0.002, 0.003, 0.002)

#: Default initial height of the tracked point [m] when ``reset`` gets no ``x0``.
DEFAULT_HEIGHT: float = 1.0


# ----------------------------------------------------------------------------- truth


@dataclass(frozen=True)
class QuadrotorTruth:
    """The physical parameters of the simulated vehicle (the "truth").

    The defaults differ from the nominal model on purpose, each by a stated amount
    with a physical reason; none is chosen to suit a controller. Use
    :meth:`nominal` for a truth with the nominal model's physics (no mismatch, no
    drag, no ground effect) and :func:`dataclasses.replace` for variations.

    Parameters
    ----------
    mass : float
        Vehicle mass [kg]. Default 1.3 (AscTec Pelican, the facts). No mismatch: the
        nominal model only sees ``thrust_ratio / mass``, which carries the mismatch.
    gravity : float
        Gravitational acceleration [m/s²]. Default 9.81 (the facts).
    thrust_ratio : float
        Thrust force per unit thrust command out of ground effect [N/N]. Default
        ``0.91 × 1.03 = 0.9373``: the nominal 0.91 was identified in flight at some
        battery state; the low-level loop maps the command to motor speed without
        voltage compensation, and a fresh 3-cell LiPo (12.6 V against about 12.2–12.4 V
        under load later in a flight) gives a few per cent more thrust per command
        (thrust ∝ ω², ω roughly ∝ V). +3 % is that order. It is inside the range the
        thrust parameter β7 may learn (−1.5 % … +15 % of B[10,3]). The true hover
        command is therefore 3 % below the nominal 14.014 N.
    attitude_n0, attitude_d1, attitude_d0 : float
        The attitude loop ``G(s) = n0 / (s² + d1 s + d0)`` per lateral axis
        [1/s², 1/s, 1/s²]. Defaults ``1.03 × (40, 8, 80) = (41.2, 8.24, 82.4)``. The
        nominal (40, 8, 80) is the step-test fit. The vehicle's attitude loop is a
        feedback loop through the motors, so its closed-loop coefficients scale with
        the motors' control effectiveness, which the same fresh battery raises by the
        same 3 %: n0, d1, d0 all scale together and the DC gain n0/d0 = 0.5 (which is
        in the data) is kept. The resulting change of A[4,3], A[4,4], B[4,1] (1-based)
        is about 3 %, inside the oracle's ±5 % bounds on β1…β6.
    attitude_trim : tuple of float
        Offset added to the (pitch, roll) commands [rad], e.g. an IMU mounting error.
        Default (0, 0): no number for it is published, so none is invented; set it to
        study the affine terms β8…β12.
    drag_linear : float
        Linear drag coefficient ``c_l`` [N·s/m] on the air-relative velocity (all
        three axes). Default 0.25, i.e. ``c_l/m ≈ 0.19 1/s``: rotor drag (blade
        flapping and induced drag) is linear in the air-relative velocity and of the
        order 0.1–0.3 1/s per unit mass for 1–1.5 kg quadrotors in the rotor-drag
        literature. Not identified on the Pelican; an order-of-magnitude value. The
        nominal model has no drag, so velocity decays by ``c_l dt / m ≈ 0.5 %`` per step
        in truth but not in the model (0.05 m/s per step at 10 m/s from this term;
        with the quadratic term 0.106 m/s per step at 10 m/s, just over D's 0.1 m/s,
        and inside D below about 9.6 m/s).
    drag_quadratic : float
        Quadratic drag coefficient ``c_q`` [N·s²/m²], force ``c_q |v_r| v_r``. Default
        0.03 = ½ ρ C_d A with ρ = 1.2 kg/m³, C_d ≈ 1 and A ≈ 0.05 m² (the Pelican's
        projected frame, battery and avionics). It vanishes at hover to first order.
    thrust_command_max : float
        Saturation of the thrust command [N]. Default 18 (the facts' input bound U,
        taken as the vehicle's limit). Commands below 0 give no thrust.
    ground_effect_ref_factor : float
        Measured thrust increase factor at the reference rotor-plane height. Default
        1.06 (the facts: +6 % at 3 cm clearance). 1.0 disables the ground effect.
    ground_effect_ref_height : float
        Rotor-plane height of that measurement [m]. Default 0.19 (the facts).
    ground_effect_exponent : float
        Exponent ``p`` of ``ge(h) = 1 / (1 − a (h_ref/h)^p)``. Default 3. The
        single-rotor Cheeseman–Bennett law has p = 2 with a = (R/4)²/h_ref²; unscaled
        it gives only +2.8 % at 0.19 m, and scaled to the measured +6 % it leaves
        +0.8 % at 0.5 m (two rotor diameters), where the effect should be negligible.
        Both conditions hold for p ≥ 2.51; p = 3 is the smallest integer, giving
        +0.31 % at 0.5 m and +0.04 % at 1 m.
    rotor_plane_offset : float
        Height of the rotor plane above the tracked point [m]. Default 0.03 (see the
        module's geometry note).
    ground_contact_height : float
        Height of the tracked point when the landing gear touches the ground [m].
        Default 0.13 (= the lower height bound of X; gear 0.13 m below the tracked
        point). Below it the run ends with :attr:`SimStatus.GROUND_CONTACT`.

    Notes
    -----
    What the simulator deliberately does *not* model: rotor dynamics (the attitude
    loop's fit includes them), tilt dependence of the ground effect, yaw, the
    motion-capture latency, and the coupling of vertical speed into rotor thrust
    beyond the isotropic drag.
    """

    mass: float = MASS
    gravity: float = GRAVITY
    thrust_ratio: float = THRUST_RATIO * 1.03
    attitude_n0: float = 40.0 * 1.03
    attitude_d1: float = 8.0 * 1.03
    attitude_d0: float = 80.0 * 1.03
    attitude_trim: tuple[float, float] = (0.0, 0.0)
    drag_linear: float = 0.25
    drag_quadratic: float = 0.03
    thrust_command_max: float = float(U_UPPER[2])
    ground_effect_ref_factor: float = 1.06
    ground_effect_ref_height: float = 0.19
    ground_effect_exponent: float = 3.0
    rotor_plane_offset: float = 0.03
    ground_contact_height: float = 0.13

    def __post_init__(self) -> None:
        for name in ("mass", "gravity", "thrust_ratio", "attitude_n0", "attitude_d1",
                     "attitude_d0", "thrust_command_max", "ground_effect_ref_height",
                     "ground_effect_exponent"):
            object.__setattr__(self, name, check_positive(getattr(self, name), name))
        for name in ("drag_linear", "drag_quadratic", "rotor_plane_offset",
                     "ground_contact_height"):
            object.__setattr__(
                self, name, check_positive(getattr(self, name), name, strict=False)
            )
        # Below 1 the "ground effect" would reduce thrust; above 2 the calibration
        # would imply a singular factor close to the reference height.
        object.__setattr__(
            self,
            "ground_effect_ref_factor",
            check_range(self.ground_effect_ref_factor, "ground_effect_ref_factor", 1.0, 2.0),
        )
        trim = as_vector(self.attitude_trim, "attitude_trim", 2)
        object.__setattr__(self, "attitude_trim", (float(trim[0]), float(trim[1])))
        # The rotor plane can go no lower than at touchdown; the factor must be finite there.
        if self._ge_coefficient() * (self.ground_effect_ref_height / self.min_rotor_height) ** (
            self.ground_effect_exponent
        ) >= 0.5:
            raise ValueError(
                "ground effect parameters give a factor above 2 at the touchdown rotor-plane "
                f"height {self.min_rotor_height} m: rotor_plane_offset + ground_contact_height "
                "is too small for this calibration"
            )

    @classmethod
    def nominal(cls) -> QuadrotorTruth:
        """The physics of the nominal model: no drag, no ground effect, no mismatch.

        Thrust ratio 0.91, attitude loop (n0, d1, d0) = (40, 8, 80). Its linearisation
        at hover, discretised at 40 Hz, reproduces the nominal A, B up to the facts'
        rounding and the nominal model's block-wise construction (see
        :func:`linearize`).
        """
        return cls(
            thrust_ratio=THRUST_RATIO,
            attitude_n0=40.0,
            attitude_d1=8.0,
            attitude_d0=80.0,
            drag_linear=0.0,
            drag_quadratic=0.0,
            ground_effect_ref_factor=1.0,
        )

    @property
    def min_rotor_height(self) -> float:
        """Rotor-plane height at touchdown [m] (0.16 with the defaults)."""
        return self.ground_contact_height + self.rotor_plane_offset

    def _ge_coefficient(self) -> float:
        return 1.0 - 1.0 / self.ground_effect_ref_factor


@dataclass(frozen=True)
class Envelope:
    """A generous box outside which the run ends with :attr:`SimStatus.OUT_OF_BOUNDS`.

    Much larger than the constraint set X, so it only catches runs that have clearly
    gone wrong (a controller diverging), never a legitimate excursion.

    Parameters
    ----------
    max_lateral : float
        Bound on |x1| and |x2| [m]. Default 10.
    max_height : float
        Bound on x3 [m]. Default 10.
    max_tilt : float
        Bound on |θ1| and |θ2| [rad]. Default 80° (the thrust has then almost no
        vertical component; full trigonometry would still be valid).
    max_speed : float
        Bound on each velocity component [m/s]. Default 30.
    """

    max_lateral: float = 10.0
    max_height: float = 10.0
    max_tilt: float = math.radians(80.0)
    max_speed: float = 30.0

    def __post_init__(self) -> None:
        for name in ("max_lateral", "max_height", "max_tilt", "max_speed"):
            object.__setattr__(self, name, check_positive(getattr(self, name), name))
        if self.max_tilt >= math.pi / 2:
            raise ValueError(f"max_tilt must be < π/2, got {self.max_tilt!r}")

    def contains(self, s: ArrayLike) -> bool:
        """Whether the (finite) state ``s`` lies inside the envelope."""
        v = as_vector(s, "s", 10)
        return bool(
            abs(v[0]) <= self.max_lateral
            and abs(v[4]) <= self.max_lateral
            and v[8] <= self.max_height
            and abs(v[2]) <= self.max_tilt
            and abs(v[6]) <= self.max_tilt
            and max(abs(v[1]), abs(v[5]), abs(v[9])) <= self.max_speed
        )


class SimStatus(Enum):
    """Status of a simulator run; anything but ``OK`` ends the run."""

    OK = "ok"
    GROUND_CONTACT = "ground contact"
    OUT_OF_BOUNDS = "out of bounds"
    NON_FINITE = "non-finite state"


# ----------------------------------------------------------------------- pure physics

_Vec3: TypeAlias = tuple[float, float, float]
_State: TypeAlias = tuple[float, float, float, float, float, float, float, float, float, float]
_ZERO3: _Vec3 = (0.0, 0.0, 0.0)


class _Core:
    """Scalar right-hand side with the truth's constants unpacked (speed: no arrays).

    One 40 Hz step makes 100 right-hand-side evaluations; small numpy arrays cost about
    a microsecond per operation, Python floats tens of nanoseconds.
    """

    __slots__ = ("a_ge", "cl", "cq", "d0", "d1", "g", "h_min", "h_ref", "inv_m", "n0",
                 "off", "p", "ratio", "tmax", "trim1", "trim2")

    def __init__(self, truth: QuadrotorTruth) -> None:
        self.n0 = truth.attitude_n0
        self.d1 = truth.attitude_d1
        self.d0 = truth.attitude_d0
        self.trim1, self.trim2 = truth.attitude_trim
        self.inv_m = 1.0 / truth.mass
        self.g = truth.gravity
        self.ratio = truth.thrust_ratio
        self.tmax = truth.thrust_command_max
        self.cl = truth.drag_linear
        self.cq = truth.drag_quadratic
        self.a_ge = truth._ge_coefficient()
        self.h_ref = truth.ground_effect_ref_height
        self.p = truth.ground_effect_exponent
        self.off = truth.rotor_plane_offset
        self.h_min = truth.min_rotor_height

    def ge(self, h_rotor: float) -> float:
        if self.a_ge == 0.0:
            return 1.0
        # The rotor plane cannot be below its touchdown height; clipping keeps the
        # factor finite for states the integrator visits within a sub-step.
        h = max(h_rotor, self.h_min)
        return 1.0 / (1.0 - self.a_ge * (self.h_ref / h) ** self.p)

    def saturate(self, thrust_command: float) -> float:
        return min(max(thrust_command, 0.0), self.tmax)

    def rhs(
        self, s: _State, c1: float, c2: float, tc: float, wind: _Vec3, force: _Vec3
    ) -> _State:
        """ds/dt for attitude commands c1, c2 [rad] and a *saturated* thrust command tc."""
        _, v1, th1, w1, _, v2, th2, w2, x3, v3 = s
        a1, a2, a3 = self.accel(th1, th2, x3, v1, v2, v3, tc, wind, force)
        return (
            v1,
            a1,
            -self.d1 * th1 + w1,
            -self.d0 * th1 + self.n0 * (c1 + self.trim1),
            v2,
            a2,
            -self.d1 * th2 + w2,
            -self.d0 * th2 + self.n0 * (c2 + self.trim2),
            v3,
            a3,
        )

    def accel(
        self, th1: float, th2: float, x3: float, v1: float, v2: float, v3: float,
        tc: float, wind: _Vec3, force: _Vec3,
    ) -> tuple[float, float, float]:
        """Translational acceleration [m/s²] (the only nonlinear part of the dynamics)."""
        thrust = self.ratio * tc * self.ge(x3 + self.off)
        co2 = math.cos(th2)
        r1 = v1 - wind[0]
        r2 = v2 - wind[1]
        r3 = v3 - wind[2]
        damp = self.cl + self.cq * math.sqrt(r1 * r1 + r2 * r2 + r3 * r3)
        im = self.inv_m
        return (
            (thrust * math.sin(th1) * co2 - damp * r1 + force[0]) * im,
            (thrust * math.sin(th2) - damp * r2 + force[1]) * im,
            (thrust * math.cos(th1) * co2 - damp * r3 + force[2]) * im - self.g,
        )

    def rk4(
        self, s: _State, c1: float, c2: float, tc: float, h: float, wind: _Vec3, force: _Vec3
    ) -> _State:
        """One classical RK4 step of length h with the inputs held.

        Written out on scalars (the attitude rows of :meth:`rhs` inline, the shared
        :meth:`accel`); a generic tuple version took 0.6 ms per 40 Hz step, this one
        about 0.33 ms. The tests compare finite differences of a step with
        :func:`linearize` (which uses :meth:`rhs`).
        """
        x1, v1, p1, w1, x2, v2, p2, w2, x3, v3 = s
        d1 = self.d1
        d0 = self.d0
        e1 = self.n0 * (c1 + self.trim1)
        e2 = self.n0 * (c2 + self.trim2)
        acc = self.accel
        hh = 0.5 * h
        # Stage 1 at s.
        a1, a2, a3 = acc(p1, p2, x3, v1, v2, v3, tc, wind, force)
        q1 = w1 - d1 * p1
        r1 = e1 - d0 * p1
        q2 = w2 - d1 * p2
        r2 = e2 - d0 * p2
        # Stage 2 at s + h/2 k1.
        V1 = v1 + hh * a1
        V2 = v2 + hh * a2
        V3 = v3 + hh * a3
        P1 = p1 + hh * q1
        W1 = w1 + hh * r1
        P2 = p2 + hh * q2
        W2 = w2 + hh * r2
        b1, b2, b3 = acc(P1, P2, x3 + hh * v3, V1, V2, V3, tc, wind, force)
        Q1 = W1 - d1 * P1
        R1 = e1 - d0 * P1
        Q2 = W2 - d1 * P2
        R2 = e2 - d0 * P2
        # Stage 3 at s + h/2 k2.
        U1 = v1 + hh * b1
        U2 = v2 + hh * b2
        U3 = v3 + hh * b3
        S1 = p1 + hh * Q1
        T1 = w1 + hh * R1
        S2 = p2 + hh * Q2
        T2 = w2 + hh * R2
        c_1, c_2, c_3 = acc(S1, S2, x3 + hh * V3, U1, U2, U3, tc, wind, force)
        Q1b = T1 - d1 * S1
        R1b = e1 - d0 * S1
        Q2b = T2 - d1 * S2
        R2b = e2 - d0 * S2
        # Stage 4 at s + h k3.
        Z1 = v1 + h * c_1
        Z2 = v2 + h * c_2
        Z3 = v3 + h * c_3
        G1 = p1 + h * Q1b
        H1 = w1 + h * R1b
        G2 = p2 + h * Q2b
        H2 = w2 + h * R2b
        f1, f2, f3 = acc(G1, G2, x3 + h * U3, Z1, Z2, Z3, tc, wind, force)
        Q1c = H1 - d1 * G1
        R1c = e1 - d0 * G1
        Q2c = H2 - d1 * G2
        R2c = e2 - d0 * G2
        h6 = h / 6.0
        return (
            x1 + h6 * (v1 + 2.0 * (V1 + U1) + Z1),
            v1 + h6 * (a1 + 2.0 * (b1 + c_1) + f1),
            p1 + h6 * (q1 + 2.0 * (Q1 + Q1b) + Q1c),
            w1 + h6 * (r1 + 2.0 * (R1 + R1b) + R1c),
            x2 + h6 * (v2 + 2.0 * (V2 + U2) + Z2),
            v2 + h6 * (a2 + 2.0 * (b2 + c_2) + f2),
            p2 + h6 * (q2 + 2.0 * (Q2 + Q2b) + Q2c),
            w2 + h6 * (r2 + 2.0 * (R2 + R2b) + R2c),
            x3 + h6 * (v3 + 2.0 * (V3 + U3) + Z3),
            v3 + h6 * (a3 + 2.0 * (b3 + c_3) + f3),
        )


def _as_tuple3(value: ArrayLike, name: str, finite: bool = True) -> _Vec3:
    v = as_vector(value, name, 3, finite=finite)
    return (float(v[0]), float(v[1]), float(v[2]))


def _as_state(s: ArrayLike, name: str = "s") -> _State:
    return tuple(float(a) for a in as_vector(s, name, 10))  # type: ignore[return-value]


def ground_effect_factor(rotor_height: float, truth: QuadrotorTruth | None = None) -> float:
    """Thrust multiplier in ground effect at a rotor-plane height [m].

    ``ge(h) = 1 / (1 − a (h_ref/h)^p)`` with ``a = 1 − 1/ge_ref``, so that
    ``ge(h_ref) = ge_ref`` (1.06 at 0.19 m by default); heights below the touchdown
    rotor-plane height are clipped to it. See :class:`QuadrotorTruth`.

    Parameters
    ----------
    rotor_height : float
        Height of the rotor plane above the ground [m] (``x3 + rotor_plane_offset``).
    truth : QuadrotorTruth, optional
        Vehicle parameters; the defaults when omitted.

    Returns
    -------
    float
        The factor, ≥ 1, decreasing in height.
    """
    h = float(rotor_height)
    if not math.isfinite(h):
        raise ValueError(f"rotor_height must be finite, got {rotor_height!r}")
    return _Core(truth if truth is not None else QuadrotorTruth()).ge(h)


def thrust_force(
    thrust_command: float, height: float, truth: QuadrotorTruth | None = None
) -> float:
    """Thrust force [N] for a thrust command [N] with the tracked point at ``height`` [m].

    ``thrust_ratio · clip(command, 0, thrust_command_max) · ge(height + rotor_plane_offset)``.
    """
    tc = float(thrust_command)
    z = float(height)
    if not (math.isfinite(tc) and math.isfinite(z)):
        raise ValueError("thrust_command and height must be finite")
    core = _Core(truth if truth is not None else QuadrotorTruth())
    return core.ratio * core.saturate(tc) * core.ge(z + core.off)


def true_hover_command(
    truth: QuadrotorTruth | None = None, height: float = DEFAULT_HEIGHT
) -> float:
    """The thrust command [N] that holds the vehicle still at ``height`` [m] in still air.

    Solves ``thrust_ratio · u · ge(height + rotor_plane_offset) = m g``; drag is zero at
    rest. With the default truth at 1 m this is 13.60 N (nominal model: 14.014 N).

    Raises
    ------
    ValueError
        If ``height`` is below the ground-contact height or the command needed exceeds
        the thrust saturation.
    """
    t = truth if truth is not None else QuadrotorTruth()
    z = check_range(height, "height", t.ground_contact_height, math.inf)
    core = _Core(t)
    u = t.mass * t.gravity / (t.thrust_ratio * core.ge(z + t.rotor_plane_offset))
    if u > t.thrust_command_max:
        raise ValueError(
            f"hovering needs a thrust command of {u:.3f} N, above the saturation "
            f"{t.thrust_command_max} N"
        )
    return u


def hover_point(
    truth: QuadrotorTruth | None = None, height: float = DEFAULT_HEIGHT
) -> tuple[FloatArray, FloatArray]:
    """Equilibrium ``(s, u)`` of hover at (0, 0, height) with zero attitude.

    Returns
    -------
    s : ndarray, shape (10,)
    u : ndarray, shape (3,)
        ``(−trim1, −trim2, true_hover_command(truth, height))``: the attitude commands
        cancel any trim so that the angles are zero.
    """
    t = truth if truth is not None else QuadrotorTruth()
    s = np.zeros(10)
    s[8] = height
    u = np.array([-t.attitude_trim[0], -t.attitude_trim[1], true_hover_command(t, height)])
    return s, u


def dynamics(
    s: ArrayLike,
    u: ArrayLike,
    truth: QuadrotorTruth | None = None,
    wind: ArrayLike | None = None,
    force: ArrayLike | None = None,
) -> FloatArray:
    """Continuous-time right-hand side ``ds/dt = f(s, u)`` of the true system.

    Parameters
    ----------
    s : array_like, shape (10,)
        State (x1, ẋ1, θ1, w1, x2, ẋ2, θ2, w2, x3, ẋ3), see the module docstring.
    u : array_like, shape (3,)
        (pitch command [rad], roll command [rad], thrust command [N]); the thrust
        command is saturated to ``[0, thrust_command_max]``.
    truth : QuadrotorTruth, optional
        Vehicle parameters; the defaults when omitted.
    wind : array_like, shape (3,), optional
        Wind velocity [m/s] (world frame); drag acts on ``v − wind``.
    force : array_like, shape (3,), optional
        Additive disturbance force [N] (world frame).

    Returns
    -------
    ndarray, shape (10,)
    """
    st = _as_state(s, "s")
    uv = as_vector(u, "u", 3)
    w = _ZERO3 if wind is None else _as_tuple3(wind, "wind")
    f = _ZERO3 if force is None else _as_tuple3(force, "force")
    core = _Core(truth if truth is not None else QuadrotorTruth())
    return np.array(core.rhs(st, float(uv[0]), float(uv[1]), core.saturate(float(uv[2])), w, f))


def to_model_state(s: ArrayLike) -> FloatArray:
    """Map a simulator state to the nominal model's state x ∈ R¹⁰.

    The simulator integrates the nominal model's own attitude realisation, so this is
    the identity (a validated copy); it is kept so that callers do not rely on that.
    """
    return np.array(as_vector(s, "s", 10), dtype=np.float64, copy=True)


def output(s: ArrayLike) -> FloatArray:
    """Noise-free measurement ``C x = (x1, θ1, x2, θ2, x3)`` of a simulator state."""
    return to_model_state(s)[list(OUTPUT_STATES)]


def linearize(
    truth: QuadrotorTruth | None = None,
    s: ArrayLike | None = None,
    u: ArrayLike | None = None,
    *,
    dt: float = DT,
    eps: float = 1e-6,
) -> LinearAffineModel:
    """Numerical Jacobian of :func:`dynamics`, ZOH-discretised: the simulator's own A, B, k.

    Central differences give ``A_c = ∂f/∂s``, ``B_c = ∂f/∂u`` at ``(s, u)``;
    ``k_c = f(s, u) − A_c s − B_c u`` makes the affine model exact at the point, and
    :func:`lbmpc.model.zoh_discretize` discretises. The default point is hover at
    1 m (:func:`hover_point`).

    Notes
    -----
    Even for :meth:`QuadrotorTruth.nominal` this is *not* the nominal A, B entry for
    entry: the nominal translation rows are a double integrator driven by θ held over
    the period (A[1,2] = g dt = 0.2453, A[1,3] = 0), whereas the exact ZOH of the
    coupled continuous system lets θ move within the period (A[1,2] ≈ 0.2204,
    A[1,3] ≈ 0.0029, B[1,0] ≈ 0.001). With the nominal truth all other entries agree
    to about 2e-4, except B[2,0]: printed 0.01, exact 0.0117.

    Returns
    -------
    LinearAffineModel
        With the 5×10 motion-capture read-out C.
    """
    t = truth if truth is not None else QuadrotorTruth()
    if s is None or u is None:
        s0, u0 = hover_point(t)
        s = s0 if s is None else s
        u = u0 if u is None else u
    sv = as_vector(s, "s", 10)
    uv = as_vector(u, "u", 3)
    h = check_positive(eps, "eps")
    f0 = dynamics(sv, uv, t)
    Ac = np.zeros((10, 10))
    Bc = np.zeros((10, 3))
    for j in range(10):
        d = np.zeros(10)
        d[j] = h
        Ac[:, j] = (dynamics(sv + d, uv, t) - dynamics(sv - d, uv, t)) / (2.0 * h)
    for j in range(3):
        d = np.zeros(3)
        d[j] = h
        Bc[:, j] = (dynamics(sv, uv + d, t) - dynamics(sv, uv - d, t)) / (2.0 * h)
    kc = f0 - Ac @ sv - Bc @ uv
    Ad, Bd, kd = zoh_discretize(Ac, Bc, kc, dt)
    C = np.zeros((5, 10))
    C[np.arange(5), list(OUTPUT_STATES)] = 1.0
    return LinearAffineModel(Ad, Bd, C, kd, dt)


# -------------------------------------------------------------------------- simulator


def _input_fn(
    value: VectorInput | None, name: str
) -> tuple[_Vec3, Callable[[float], _Vec3] | None]:
    """Split a wind/force argument into a constant part or a validated callable."""
    if value is None:
        return _ZERO3, None
    if callable(value):
        fn = value

        def sampled(t: float) -> _Vec3:
            # Non-finite values are let through on purpose: they make the state
            # non-finite and the run ends with NON_FINITE, as a real blow-up would.
            return _as_tuple3(fn(t), f"{name}(t)", finite=False)

        return _ZERO3, sampled
    return _as_tuple3(value, name), None


@dataclass
class _RunState:
    s: _State
    t: float = 0.0
    n_steps: int = 0
    status: SimStatus = SimStatus.OK
    last_y: FloatArray = field(default_factory=lambda: np.zeros(5))


class QuadrotorSimulator:
    """The true quadrotor, stepped at 40 Hz, measured by motion capture.

    Parameters
    ----------
    truth : QuadrotorTruth, optional
        Vehicle parameters; :class:`QuadrotorTruth` defaults when omitted.
    dt : float, default DT (0.025 s)
        Control period [s]; commands are held over it (ZOH).
    substeps : int, default 25
        RK4 sub-steps per period; ``dt / substeps`` must be ≤ 1 ms.
    noise_std : array_like, shape (5,), default DEFAULT_NOISE_STD
        Standard deviations of the measurement noise on (x1, θ1, x2, θ2, x3) [m, rad];
        zeros give noise-free measurements.
    wind : array_like (3,) or callable, optional
        Wind velocity [m/s], constant or a function of time [s].
    disturbance_force : array_like (3,) or callable, optional
        Additive force [N] in the world frame, constant or a function of time [s].
    envelope : Envelope, optional
        Box beyond which the run ends as OUT_OF_BOUNDS.
    seed : int or numpy.random.SeedSequence, optional
        Seed of the simulator's own :class:`numpy.random.Generator`.

    Notes
    -----
    ``reset`` must be called before ``step``. A run ends at the first status other than
    ``OK``: on ground contact the state is clamped to the contact height with zero
    vertical velocity and the remaining sub-steps are skipped. Further ``step`` calls
    raise :class:`RuntimeError` until ``reset``.

    Examples
    --------
    >>> sim = QuadrotorSimulator(seed=0)
    >>> y = sim.reset()
    >>> y = sim.step([0.0, 0.0, true_hover_command(sim.truth)])
    >>> sim.status
    <SimStatus.OK: 'ok'>
    """

    def __init__(
        self,
        truth: QuadrotorTruth | None = None,
        *,
        dt: float = DT,
        substeps: int = 25,
        noise_std: ArrayLike = DEFAULT_NOISE_STD,
        wind: VectorInput | None = None,
        disturbance_force: VectorInput | None = None,
        envelope: Envelope | None = None,
        seed: int | np.random.SeedSequence | None = None,
    ) -> None:
        self._truth = truth if truth is not None else QuadrotorTruth()
        self._core = _Core(self._truth)
        self._dt = check_positive(dt, "dt")
        if isinstance(substeps, bool) or not isinstance(substeps, int | np.integer) or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
        self._substeps = int(substeps)
        self._h = self._dt / self._substeps
        if self._h > 1e-3 * (1.0 + 1e-12):
            raise ValueError(
                f"substeps must make the RK4 step ≤ 1 ms, got dt/substeps = {self._h:.6g} s"
            )
        std = as_vector(noise_std, "noise_std", 5)
        if np.any(std < 0):
            raise ValueError("noise_std must be non-negative")
        self._noise_std = frozen_array(std)
        self._wind_const, self._wind_fn = _input_fn(wind, "wind")
        self._force_const, self._force_fn = _input_fn(disturbance_force, "disturbance_force")
        self._envelope = envelope if envelope is not None else Envelope()
        self._rng = np.random.default_rng(seed)
        self._run: _RunState | None = None

    # -- read-only views -------------------------------------------------------------

    @property
    def truth(self) -> QuadrotorTruth:
        """The vehicle parameters."""
        return self._truth

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return self._dt

    @property
    def substeps(self) -> int:
        """RK4 sub-steps per control period."""
        return self._substeps

    @property
    def noise_std(self) -> FloatArray:
        """Measurement noise standard deviations (read-only)."""
        return self._noise_std

    @property
    def envelope(self) -> Envelope:
        """The out-of-bounds box."""
        return self._envelope

    @property
    def rng(self) -> np.random.Generator:
        """The simulator's own random generator (measurement noise)."""
        return self._rng

    def _require_run(self) -> _RunState:
        if self._run is None:
            raise RuntimeError("call reset() before using the simulator")
        return self._run

    @property
    def state(self) -> FloatArray:
        """The true state, a fresh (10,) array in the nominal model's ordering."""
        return np.array(self._require_run().s)

    @property
    def model_state(self) -> FloatArray:
        """``to_model_state(state)``: the true state as a nominal-model state x."""
        return to_model_state(self._require_run().s)

    @property
    def time(self) -> float:
        """Simulated time since reset [s]."""
        return self._require_run().t

    @property
    def n_steps(self) -> int:
        """Number of completed ``step`` calls since reset."""
        return self._require_run().n_steps

    @property
    def status(self) -> SimStatus:
        """Status of the current run."""
        return self._require_run().status

    @property
    def done(self) -> bool:
        """Whether the run has ended (status other than OK)."""
        return self._require_run().status is not SimStatus.OK

    @property
    def last_output(self) -> FloatArray:
        """The measurement returned by the last ``reset`` or ``step`` (a copy)."""
        return self._require_run().last_y.copy()

    @property
    def ground_effect(self) -> float:
        """Current ground-effect factor (multiplies the thrust)."""
        run = self._require_run()
        return self._core.ge(run.s[8] + self._core.off)

    # -- episode ---------------------------------------------------------------------

    def reset(
        self, x0: ArrayLike | None = None, *, seed: int | np.random.SeedSequence | None = None
    ) -> FloatArray:
        """Start a run at ``x0`` and return the first measurement.

        Parameters
        ----------
        x0 : array_like, shape (10,), optional
            Initial true state (nominal ordering). Default: at rest, level, at
            (0, 0, 1 m).
        seed : int or SeedSequence, optional
            Re-seed the random generator; without it the generator continues.

        Returns
        -------
        ndarray, shape (5,)
            The noisy measurement y of ``x0``.

        Raises
        ------
        ValueError
            If ``x0`` has the wrong shape, is not finite, is below the ground-contact
            height or outside the envelope.
        """
        if x0 is None:
            s = np.zeros(10)
            s[8] = DEFAULT_HEIGHT
        else:
            s = as_vector(x0, "x0", 10)
        if s[8] < self._truth.ground_contact_height:
            raise ValueError(
                f"x0 must have x3 >= the ground-contact height "
                f"{self._truth.ground_contact_height} m, got {s[8]!r}"
            )
        if not self._envelope.contains(s):
            raise ValueError("x0 must lie inside the simulator's envelope")
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        st: _State = tuple(float(a) for a in s)  # type: ignore[assignment]
        self._run = _RunState(s=st)
        self._run.last_y = self._measure(st)
        return self._run.last_y.copy()

    def step(self, u: ArrayLike) -> FloatArray:
        """Hold the command ``u`` for one period and return the measurement at its end.

        Parameters
        ----------
        u : array_like, shape (3,)
            (pitch command [rad], roll command [rad], thrust command [N]). The thrust
            saturates physically to ``[0, truth.thrust_command_max]``; angle commands
            go to the attitude loop as given.

        Returns
        -------
        ndarray, shape (5,)
            Noisy measurement ``y = (x1, θ1, x2, θ2, x3) + ε``.

        Raises
        ------
        ValueError
            If ``u`` has the wrong shape or is not finite.
        RuntimeError
            If ``reset`` was not called or the run has ended.
        """
        run = self._require_run()
        uv = as_vector(u, "u", 3)
        if run.status is not SimStatus.OK:
            raise RuntimeError(f"the run has ended ({run.status.value}); call reset()")
        core = self._core
        c1 = float(uv[0])
        c2 = float(uv[1])
        tc = core.saturate(float(uv[2]))
        h = self._h
        s = run.s
        t = run.t
        wind, force = self._wind_const, self._force_const
        z_ground = self._truth.ground_contact_height
        status = SimStatus.OK
        for i in range(self._substeps):
            ti = t + i * h
            if self._wind_fn is not None:
                wind = self._wind_fn(ti)
            if self._force_fn is not None:
                force = self._force_fn(ti)
            s = core.rk4(s, c1, c2, tc, h, wind, force)
            if s[8] < z_ground:
                # Touchdown ends the run: clamp to the ground and stop integrating.
                s = (*s[:8], z_ground, 0.0)
                status = SimStatus.GROUND_CONTACT
                t = ti + h
                break
        else:
            t = t + self._dt
        if not all(math.isfinite(a) for a in s):
            status = SimStatus.NON_FINITE
        elif status is SimStatus.OK and not self._envelope.contains(s):
            status = SimStatus.OUT_OF_BOUNDS
        run.s = s
        run.t = t
        run.n_steps += 1
        run.status = status
        run.last_y = self._measure(s)
        return run.last_y.copy()

    def _measure(self, s: _State) -> FloatArray:
        y = np.array((s[0], s[2], s[4], s[6], s[8]))
        return y + self._noise_std * self._rng.standard_normal(5)

    def __repr__(self) -> str:
        status = "not reset" if self._run is None else self._run.status.value
        return (
            f"QuadrotorSimulator(dt={self._dt}, substeps={self._substeps}, status={status!r})"
        )

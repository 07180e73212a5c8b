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
attitude rows (docs/quadrotor-numbers.md: n0 = 40, d1 = 8, d0 = 80, DC gain 0.5), so the
simulator state *is* the model state; ``w = θ̇ + d1 θ`` is a realisation state, not
literally θ̇. :func:`to_model_state` exists so callers do not depend on that. ``w1``,
``w2`` are the states named ``theta1_dot``, ``theta2_dot`` in trajectory files and in
the commands' output.

Translation
-----------
The thrust acts along the body z axis, rotated by ``R = R_pitch(θ1) · R_roll(θ2)``
with ``R_pitch(θ1) = R_y(θ1)`` and ``R_roll(θ2) = R_x(−θ2)`` (roll is taken positive
when it tilts the thrust towards +x2, so that the linearisation at hover reads
ẍ1 = +g θ1 and ẍ2 = +g θ2 as in the nominal model, A[1,2] = g·dt = 0.2453). Then::

    R e3 = (sin θ1 cos θ2,  sin θ2,  cos θ1 cos θ2)        (a unit vector)

    m ẍ1 = T sin θ1 cos θ2        − (c_l + c_q |v_r|) v_r,1 + F_1
    m ẍ2 = T sin θ2               − (c_l + c_q |v_r|) v_r,2 + F_2
    m ẍ3 = T cos θ1 cos θ2 − m g  − (c_l + c_q |v_r|) v_r,3 + F_3

with full trigonometry, ``v_r = v − wind`` the air-relative velocity and ``F`` an
optional disturbance force [N] (world frame).

Thrust
------
``T = s_T · thrust_ratio · clip(ũ3, 0, thrust_command_max) · ge(h_rotor)``, where
``ũ3 = u3``, or ``u3 / max(cos θ1 cos θ2, c_min)`` with
:attr:`QuadrotorTruth.tilt_compensation`, ``s_T`` is the thrust scale
(:attr:`QuadrotorSimulator.thrust_scale`, 1 unless a fault is injected),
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
Each 40 Hz period is integrated by fixed-step classical RK4 with ``substeps`` (default
25, i.e. 1 kHz) sub-steps and the command held (ZOH), in one compiled call
(numba, :func:`lbmpc.quadrotor._sim_kernels.integrate_period`): the sub-steps, the ground-contact
check after each of them, then the finiteness and envelope checks. Its right-hand side
is the only implementation of the dynamics: :func:`dynamics` evaluates the same compiled
function, and :func:`propagate` / :func:`propagate_many` run the same integration
without the ground and envelope checks. The vehicle's constants are a float64 vector,
so :meth:`QuadrotorSimulator.set_truth` and :attr:`QuadrotorSimulator.thrust_scale`
change the physics mid-run without recompiling; the constructor loads the kernel (from
numba's disk cache after the first run), so no control period compiles. A ``step``
costs about 15 µs with constant inputs on a 2 GHz Xeon, 30–40 µs with a callable or
sampled input (the pure-Python RK4 it replaced: 0.27 and 0.37 ms;
``benchmarks/bench_simulator.py``); with a :class:`~lbmpc.quadrotor.faults.WindField` as
much as with constant inputs. Everything the kernel reads (state, parameters, envelope,
inputs) is one flat float64 buffer, one argument per period.

Wind and disturbance force are constant 3-vectors (handed to the kernel as they are),
callables ``f(t)`` evaluated in Python at the start of each sub-step (all of a period's
sub-steps before it is integrated, into a (substeps, 3) array), or
:class:`SampledVectorInput` objects whose ``sample(times)`` returns that array in one
call. A :class:`lbmpc.quadrotor.faults.WindField` (exactly that class, the campaign's
mean wind and "1 − cos" gusts) is not called: the kernel evaluates its mean and gusts at
the sub-steps itself, with the arithmetic of its ``sample`` (the same floats, no Python
call per period). Each sub-step holds its sample over its four RK4 stages. At the end of each
period the motion-capture measurement ``y = (x1, θ1, x2, θ2, x3) + ε`` is returned,
with ``ε`` Gaussian from the simulator's own :class:`numpy.random.Generator`.

The dynamics are pure functions (:func:`dynamics`, :func:`ground_effect_factor`,
:func:`thrust_force`, :func:`linearize`, :func:`propagate`); :class:`QuadrotorSimulator`
wraps them with state, time, status and the random generator, in the manner of
gymnasium.
"""

from __future__ import annotations

import copy
import dataclasses
import functools
import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import Enum
from typing import Protocol, TypeAlias, cast, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from lbmpc._compilation import logged
from lbmpc._validation import (
    FloatArray,
    as_array,
    as_matrix,
    as_vector,
    check_positive,
    check_range,
    frozen_array,
)
from lbmpc.model import LinearAffineModel, zoh_discretize
from lbmpc.quadrotor import DT, GRAVITY, MASS, OUTPUT_STATES, THRUST_RATIO, U_UPPER
from lbmpc.quadrotor import _sim_kernels as _sk
from lbmpc.quadrotor.faults import WindField

__all__ = [
    "DEFAULT_HEIGHT",
    "DEFAULT_NOISE_STD",
    "TILT_COMPENSATION_MIN_COS",
    "Envelope",
    "QuadrotorSimulator",
    "QuadrotorTruth",
    "SampledVectorInput",
    "SimStatus",
    "VectorInput",
    "dynamics",
    "ground_effect_factor",
    "hover_point",
    "linearize",
    "output",
    "propagate",
    "propagate_many",
    "thrust_force",
    "to_model_state",
    "true_hover_command",
]


@runtime_checkable
class SampledVectorInput(Protocol):
    """A vectorised time series of 3-vectors (wind [m/s] or force [N]).

    Anything with a ``sample`` method of this signature, e.g. a pre-generated gust
    record of a Monte-Carlo campaign interpolated at the requested times. The simulator
    calls it once per control period with the start times of that period's sub-steps,
    instead of calling a scalar function ``f(t)`` once per sub-step (a
    :class:`lbmpc.quadrotor.faults.WindField` it evaluates in its kernel instead, with
    the same result). An object with a
    ``sample`` method is used through it even if it is also callable, unless numpy
    converts it to an array (it has ``__array__``, e.g. a pandas Series): that is a
    constant.
    """

    def sample(self, times: FloatArray) -> ArrayLike:
        """The 3-vectors at ``times``.

        Parameters
        ----------
        times : ndarray, shape (k,)
            Simulated times [s] (since ``reset``), increasing; a fresh array the method
            may keep or modify.

        Returns
        -------
        array_like, shape (k, 3)
            Row i is the value at ``times[i]``, held over that sub-step. Non-finite
            entries are allowed: they end the run as NON_FINITE.
        """
        ...


#: Wind [m/s] or disturbance force [N] of the simulator: a constant 3-vector, a
#: function of time [s] returning one (evaluated at the start of every RK4 sub-step),
#: or a :class:`SampledVectorInput` (``sample(times) -> (len(times), 3)``, called once
#: per control period with the sub-steps' start times).
VectorInput: TypeAlias = ArrayLike | Callable[[float], ArrayLike] | SampledVectorInput

#: Floor of ``cos θ1 cos θ2`` in the tilt compensation of the thrust command
#: (:attr:`QuadrotorTruth.tilt_compensation`): cos 60° · cos 60° = 0.25, so the
#: compensated command stays finite (at most 4 × u3 before the motors' saturation) at
#: any tilt, including the π/2 of sampled states and tumbling runs.
TILT_COMPENSATION_MIN_COS: float = 0.25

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
    tilt_compensation : bool
        Whether the vehicle's low-level loop divides the collective thrust command by
        the tilt. Default False. Many attitude controllers do this so that the vertical
        thrust component follows the command when the vehicle tilts (a tilted vehicle
        otherwise sinks at ``g (1 − cos θ1 cos θ2)`` at the hover command, which the
        outer loop has to make up). When True the command reaching the motors is
        ``u3 / max(cos θ1 cos θ2, c_min)`` with the actual (true) angles at every RK4
        stage, ``c_min =`` :data:`TILT_COMPENSATION_MIN_COS` (cos 60° · cos 60°, which
        keeps it finite), and *then* saturated to ``[0, thrust_command_max]`` (the
        motors' limit). The default is off because whether the AscTec low-level loop of
        the paper's vehicle compensates is not published (the nominal model, a
        linearisation at hover, cannot tell: the two differ at second order in the
        angles). Level hover is unaffected (:func:`true_hover_command`,
        :func:`hover_point`).

    Notes
    -----
    What the simulator deliberately does *not* model by default: rotor dynamics (the
    attitude loop's fit includes them), tilt dependence of the ground effect, yaw, the
    motion-capture and radio latency, battery sag over a flight, and the coupling of
    vertical speed into rotor thrust beyond the isotropic drag. Latency, the rotors'
    lag of the collective thrust and battery sag are options of
    :class:`QuadrotorSimulator` (off by default; ``docs/quadrotor-numbers.md``,
    "Unmodelled effects").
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
    tilt_compensation: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.tilt_compensation, bool | np.bool_):
            raise TypeError(
                f"tilt_compensation must be a bool, got {type(self.tilt_compensation).__name__}"
            )
        object.__setattr__(self, "tilt_compensation", bool(self.tilt_compensation))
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
        """Whether the (finite) state ``s`` lies inside the envelope.

        The same compiled test the simulator applies at the end of every period.
        """
        v = np.array(as_vector(s, "s", 10), dtype=np.float64, order="C", copy=True)
        return bool(_sk.inside_envelope(v, self._vector()))

    def _vector(self) -> FloatArray:
        """The bounds as the kernels' envelope vector (``_sim_kernels.E_*``)."""
        return np.array([self.max_lateral, self.max_height, self.max_tilt, self.max_speed],
                        dtype=np.float64)


class SimStatus(Enum):
    """Status of a simulator run; anything but ``OK`` ends the run."""

    OK = "ok"
    GROUND_CONTACT = "ground contact"
    OUT_OF_BOUNDS = "out of bounds"
    NON_FINITE = "non-finite state"


# ----------------------------------------------------------------------- pure physics

#: Kernel status code -> SimStatus (the simulator's statuses, by ``_sim_kernels.SIM_*``).
_STATUS: dict[int, SimStatus] = {
    _sk.SIM_OK: SimStatus.OK,
    _sk.SIM_GROUND_CONTACT: SimStatus.GROUND_CONTACT,
    _sk.SIM_OUT_OF_BOUNDS: SimStatus.OUT_OF_BOUNDS,
    _sk.SIM_NON_FINITE: SimStatus.NON_FINITE,
}


def _owned(a: ArrayLike) -> FloatArray:
    """A private, writable, C-contiguous float64 copy for a kernel argument.

    The kernels are compiled per argument type (dtype, layout, read-only flag); passing
    only such copies keeps one compiled specialisation per kernel.
    """
    return np.array(a, dtype=np.float64, order="C", copy=True)


#: The default truth, built once (a truth is immutable; building one costs ~0.1 ms).
_DEFAULT_TRUTH = QuadrotorTruth()


def _check_truth(truth: object, name: str = "truth") -> QuadrotorTruth:
    """``truth`` itself if it is a :class:`QuadrotorTruth`, the defaults for None."""
    if truth is None:
        return _DEFAULT_TRUTH
    if not isinstance(truth, QuadrotorTruth):
        raise TypeError(f"{name} must be a QuadrotorTruth, got {type(truth).__name__}")
    return truth


def _check_thrust_scale(value: object) -> float:
    """``float(value)`` if it is a finite real number ≥ 0."""
    if isinstance(value, bool | np.bool_):
        raise TypeError("thrust_scale must be a real number, got bool")
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise TypeError(f"thrust_scale must be a real number, got {type(value).__name__}") from None
    if not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f"thrust_scale must be finite and >= 0, got {value!r}")
    return v


def _check_substeps(dt: float, substeps: int) -> tuple[float, int, float]:
    """Validated ``(dt, substeps, dt / substeps)``; the sub-step must be ≤ 1 ms."""
    d = check_positive(dt, "dt")
    if isinstance(substeps, bool) or not isinstance(substeps, int | np.integer) or substeps < 1:
        raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
    n = int(substeps)
    h = d / n
    if h > 1e-3 * (1.0 + 1e-12):
        raise ValueError(f"substeps must make the RK4 step ≤ 1 ms, got dt/substeps = {h:.6g} s")
    return d, n, h


def _truth_parameters(truth: QuadrotorTruth, thrust_scale: float = 1.0) -> FloatArray:
    """The kernels' parameter vector (indices ``_sim_kernels.P_*``) of a truth (a new array)."""
    p = _cached_parameters(truth).copy()  # writable: one kernel type, and ours to change
    p[_sk.P_SCALE] = thrust_scale
    return p


@functools.lru_cache(maxsize=32)
def _cached_parameters(truth: QuadrotorTruth) -> FloatArray:
    # Truths are frozen and hashable; the pure functions are called with the same few
    # truths over and over (linearize makes 27 calls), so the vector is built once each.
    p = np.zeros(_sk.N_PARAMS)
    p[_sk.P_N0] = truth.attitude_n0
    p[_sk.P_D1] = truth.attitude_d1
    p[_sk.P_D0] = truth.attitude_d0
    p[_sk.P_TRIM1], p[_sk.P_TRIM2] = truth.attitude_trim
    p[_sk.P_INV_M] = 1.0 / truth.mass
    p[_sk.P_G] = truth.gravity
    p[_sk.P_RATIO] = truth.thrust_ratio
    p[_sk.P_TMAX] = truth.thrust_command_max
    p[_sk.P_CL] = truth.drag_linear
    p[_sk.P_CQ] = truth.drag_quadratic
    p[_sk.P_GE_A] = truth._ge_coefficient()
    p[_sk.P_GE_HREF] = truth.ground_effect_ref_height
    p[_sk.P_GE_P] = truth.ground_effect_exponent
    p[_sk.P_OFF] = truth.rotor_plane_offset
    p[_sk.P_HMIN] = truth.min_rotor_height
    p[_sk.P_Z_GROUND] = truth.ground_contact_height
    p[_sk.P_TILT] = 1.0 if truth.tilt_compensation else 0.0
    p[_sk.P_TILT_MIN] = TILT_COMPENSATION_MIN_COS
    p[_sk.P_SCALE] = 1.0
    e = truth.ground_effect_exponent
    p[_sk.P_GE_PINT] = e if e == int(e) and 1 <= e <= 16 else 0.0
    p.setflags(write=False)
    return p


def _constant_row(value: ArrayLike | None, name: str) -> FloatArray:
    """A constant wind/force as the kernels' (1, 3) row (zeros for None)."""
    if value is None:
        return np.zeros((1, 3))
    return _owned(as_vector(value, name, 3)).reshape(1, 3)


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
    return float(_sk.ground_effect(_truth_parameters(_check_truth(truth)), h))


def thrust_force(
    thrust_command: float, height: float, truth: QuadrotorTruth | None = None
) -> float:
    """Thrust force [N] for a thrust command [N] with the tracked point at ``height`` [m].

    ``thrust_ratio · clip(command, 0, thrust_command_max) · ge(height + rotor_plane_offset)``
    for the level vehicle (where the tilt compensation, if any, is the identity).
    """
    tc = float(thrust_command)
    z = float(height)
    if not (math.isfinite(tc) and math.isfinite(z)):
        raise ValueError("thrust_command and height must be finite")
    return float(_sk.level_thrust(_truth_parameters(_check_truth(truth)), tc, z))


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
    t = _check_truth(truth)
    z = check_range(height, "height", t.ground_contact_height, math.inf)
    ge = float(_sk.ground_effect(_truth_parameters(t), z + t.rotor_plane_offset))
    u = t.mass * t.gravity / (t.thrust_ratio * ge)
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
    t = _check_truth(truth)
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

    Evaluates the compiled right-hand side the simulator integrates (thrust scale 1).

    Parameters
    ----------
    s : array_like, shape (10,)
        State (x1, ẋ1, θ1, w1, x2, ẋ2, θ2, w2, x3, ẋ3), see the module docstring.
    u : array_like, shape (3,)
        (pitch command [rad], roll command [rad], thrust command [N]); the thrust
        command is (tilt-compensated if the truth says so and) saturated to
        ``[0, thrust_command_max]``.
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
    sv = _owned(as_vector(s, "s", 10))
    uv = _owned(as_vector(u, "u", 3))
    w = _constant_row(wind, "wind")[0]
    f = _constant_row(force, "force")[0]
    out = np.empty(10)
    _sk.rhs(sv, uv, _truth_parameters(_check_truth(truth)), w, f, out)
    return out


def propagate(
    s: ArrayLike,
    u: ArrayLike,
    truth: QuadrotorTruth | None = None,
    *,
    dt: float = DT,
    substeps: int = 25,
    wind: ArrayLike | None = None,
    force: ArrayLike | None = None,
    thrust_scale: float = 1.0,
) -> FloatArray:
    """One control period of the true dynamics from ``s`` with ``u`` held: the one-step map.

    The simulator's own integration (the same compiled RK4 sub-steps) *without* ground
    contact and envelope checks, for any state: e.g. to compare a linear model's
    one-step error with its disturbance set over a sampled box of states and inputs
    (tilts up to π/2 are fine; below the contact height the ground effect stays
    clipped at its touchdown value). :func:`propagate_many` does many at once.

    Parameters
    ----------
    s : array_like, shape (10,)
        Initial state (nominal ordering).
    u : array_like, shape (3,)
        Command (pitch [rad], roll [rad], thrust [N]) held over the period.
    truth : QuadrotorTruth, optional
        Vehicle parameters; the defaults when omitted.
    dt : float, default DT (0.025 s)
        Period [s].
    substeps : int, default 25
        RK4 sub-steps; ``dt / substeps`` must be ≤ 1 ms.
    wind : array_like, shape (3,), optional
        Constant wind [m/s] over the period.
    force : array_like, shape (3,), optional
        Constant disturbance force [N] over the period.
    thrust_scale : float, default 1.0
        Thrust effectiveness factor, as :attr:`QuadrotorSimulator.thrust_scale`.

    Returns
    -------
    ndarray, shape (10,)
        The state after ``dt`` (non-finite if the dynamics blew up).

    Raises
    ------
    ValueError
        If ``s`` or ``u`` has the wrong shape or is not finite, or for a bad ``dt``,
        ``substeps``, ``wind``, ``force`` or ``thrust_scale``.
    """
    S = as_vector(s, "s", 10).reshape(1, 10)
    U = as_vector(u, "u", 3).reshape(1, 3)
    return _propagate(S, U, truth, dt, substeps, wind, force, thrust_scale)[0]


def propagate_many(
    S: ArrayLike,
    U: ArrayLike,
    truth: QuadrotorTruth | None = None,
    *,
    dt: float = DT,
    substeps: int = 25,
    wind: ArrayLike | None = None,
    force: ArrayLike | None = None,
    thrust_scale: float = 1.0,
) -> FloatArray:
    """:func:`propagate` for each row of ``S`` and ``U``, in one compiled loop.

    About 10 µs per row (10⁵ rows in about a second) on one core; the kernel releases
    the GIL, so threads can share a large batch.

    Parameters
    ----------
    S : array_like, shape (k, 10)
        Initial states.
    U : array_like, shape (k, 3)
        Commands, row j held from ``S[j]``.
    truth, dt, substeps, wind, force, thrust_scale
        As :func:`propagate` (shared by all rows).

    Returns
    -------
    ndarray, shape (k, 10)
        Row j is ``propagate(S[j], U[j], ...)``.
    """
    Sv = as_matrix(S, "S", None, 10)
    Uv = as_matrix(U, "U", Sv.shape[0], 3)
    return _propagate(Sv, Uv, truth, dt, substeps, wind, force, thrust_scale)


def _propagate(
    S: FloatArray, U: FloatArray, truth: QuadrotorTruth | None, dt: float, substeps: int,
    wind: ArrayLike | None, force: ArrayLike | None, thrust_scale: float,
) -> FloatArray:
    t = _check_truth(truth)
    _, n, h = _check_substeps(dt, substeps)
    p = _truth_parameters(t, _check_thrust_scale(thrust_scale))
    W = _constant_row(wind, "wind")
    F = _constant_row(force, "force")
    out = np.empty((S.shape[0], 10))
    code = _sk.propagate_batch(_owned(S), _owned(U), p, W, F, h, n, out)
    if code != _sk.SIM_OK:  # pragma: no cover - the shapes are validated above
        raise RuntimeError("propagate_batch rejected its arguments")
    return out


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
    t = _check_truth(truth)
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


#: The float64 dtype (a singleton: an identity test is cheaper than ``==``).
_FLOAT64 = np.dtype(np.float64)


def _command(u: ArrayLike) -> tuple[float, float, float]:
    """The command as three floats, accepted and rejected as ``as_vector(u, "u", 3)``.

    The common case (a finite 3-vector) takes one conversion; numpy's reductions cost
    microseconds each, a large share of a compiled step.
    """
    if type(u) is np.ndarray and u.dtype is _FLOAT64 and u.shape == (3,):
        v = u  # already what the conversion would give (the controllers' commands)
    else:
        try:
            v = np.asarray(u, dtype=np.float64)
        except (TypeError, ValueError):
            v = None
    if v is not None and v.shape == (3,):
        c1, c2, c3 = v.tolist()
        # The sum is finite only if all three are (one test for the common case); a sum
        # that overflows is decided entry by entry.
        if math.isfinite(c1 + c2 + c3) or (
                math.isfinite(c1) and math.isfinite(c2) and math.isfinite(c3)):
            return c1, c2, c3
    as_vector(u, "u", 3)  # raises the error that names u
    raise ValueError(f"u must be a finite vector of shape (3,), got {u!r}")  # pragma: no cover


class _VectorSource:
    """A wind or force argument as the kernel's (n_w, 3) rows, refreshed each period.

    Constant (also a :class:`~lbmpc.quadrotor.faults.WindField` without gusts): one row,
    never touched again. A ``WindField`` with gusts: one row per sub-step, which the
    kernel evaluates from :attr:`table` at the start of each period (the field's own
    formula, so ``sample`` need not be called). Any other callable ``f(t)`` or
    :class:`SampledVectorInput`: one row per sub-step, filled by :meth:`fill` with the
    values at the sub-steps' start times. The rows become a view into the simulator's
    buffer (:func:`_period_buffer`).
    """

    __slots__ = ("_fn", "_name", "_sampler", "rows", "table")

    def __init__(self, value: VectorInput | None, name: str, substeps: int) -> None:
        self._name = name
        self._fn: Callable[[float], ArrayLike] | None = None
        self._sampler: SampledVectorInput | None = None
        self.table: FloatArray | None = None
        # Exactly the class: a subclass may override ``sample``, and then that is called.
        if type(value) is WindField:
            if value.gusts:
                self.table = _gust_table(value)
                self.rows = np.zeros((substeps, 3))
            else:  # the mean at every sub-step, the same floats as sample's rows
                self.rows = _constant_row(value.mean, name)
        # Array-likes are constants even with a ``sample`` method (a pandas Series has one).
        elif isinstance(value, SampledVectorInput) and not hasattr(value, "__array__"):
            self._sampler = value
            self.rows = np.zeros((substeps, 3))
        elif callable(value):
            self._fn = value
            self.rows = np.zeros((substeps, 3))
        else:
            self.rows = _constant_row(cast(ArrayLike, value), name)

    @property
    def needs_fill(self) -> bool:
        """Whether :meth:`fill` must run every period (a callable or a sampled input)."""
        return self._fn is not None or self._sampler is not None

    def fill(self, times: FloatArray) -> None:
        """Write the values at ``times`` (the sub-steps' start times [s]) into the rows.

        Non-finite values are let through on purpose: they make the state non-finite and
        the run ends with NON_FINITE, as a real blow-up would.
        """
        if self._sampler is not None:
            vals = as_array(self._sampler.sample(times.copy()), f"{self._name}.sample(times)",
                            self.rows.shape, finite=False)
        elif self._fn is not None:
            fn = self._fn
            raw = [fn(t) for t in times.tolist()]
            try:
                vals = np.asarray(raw, dtype=np.float64)
            except (TypeError, ValueError):
                vals = np.empty(0)
            if vals.shape != self.rows.shape:
                # One conversion for the whole period is the fast path; on a mismatch,
                # find the culprit for an error message that names it.
                vals = np.array([as_vector(r, f"{self._name}(t)", 3, finite=False) for r in raw])
        else:
            return
        self.rows[...] = vals


def _gust_table(wind: WindField) -> FloatArray:
    """A wind field as the kernel's gust table: the mean, then (start, duration, amplitude)
    per gust, in the field's order (``_sim_kernels.GUST_FIELDS`` entries each)."""
    rows = [(g.start, g.duration, *g.amplitude) for g in wind.gusts]
    return np.concatenate([np.asarray(wind.mean, dtype=np.float64),
                           np.asarray(rows, dtype=np.float64).ravel()])


def _period_buffer(substeps: int, h: float, lag_q: float, wind: _VectorSource,
                   force: _VectorSource) -> FloatArray:
    """The kernel's flat buffer (``_sim_kernels.B_*``) with the inputs' headers, rows and
    tables; the sources' rows become views into it (their ``fill`` writes there).

    The state, draws, parameters and envelope slots are left at zero for the caller.
    """
    blocks: list[tuple[int, _VectorSource]] = [(_sk.B_WIND, wind), (_sk.B_FORCE, force)]
    size = _sk.B_DATA
    layout = []
    for header, src in blocks:
        rows_at = size
        size += src.rows.size
        table_at = size
        if src.table is not None:
            size += src.table.size
        layout.append((header, src, rows_at, table_at))
    b = np.zeros(size)
    b[_sk.B_H] = h
    b[_sk.B_NSUB] = substeps
    b[_sk.B_Q] = lag_q
    for header, src, rows_at, table_at in layout:
        n_rows = src.rows.shape[0]
        b[header + _sk.H_ROWS] = n_rows
        b[header + _sk.H_ROWS_AT] = rows_at
        b[header + _sk.H_GUSTS] = -1.0
        view = b[rows_at:rows_at + 3 * n_rows].reshape(n_rows, 3)
        view[...] = src.rows
        src.rows = view
        if src.table is not None:
            b[header + _sk.H_GUSTS] = (src.table.size - 3) // _sk.GUST_FIELDS
            b[header + _sk.H_TABLE_AT] = table_at
            b[table_at:table_at + src.table.size] = src.table
    return b


@dataclass
class _RunState:
    s: FloatArray  # the true state: the simulator buffer's slot, updated in place by the kernel
    t: float = 0.0
    n_steps: int = 0
    status: SimStatus = SimStatus.OK
    last_y: FloatArray = field(default_factory=lambda: np.zeros(5))
    # Unmodelled effects (QuadrotorSimulator options): commands on their way, noise-free
    # outputs not yet delivered, the rotors' lagged thrust command (NaN: the first command).
    commands: deque[tuple[float, float, float]] = field(default_factory=deque)
    outputs: deque[FloatArray] = field(default_factory=deque)
    lagged_thrust: float = math.nan
    battery_scale: float = 1.0


def _check_delay(value: object, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or int(value) < 0:
        raise ValueError(f"{name} must be an integer >= 0 (samples), got {value!r}")
    return int(value)


def _check_nonnegative(value: object, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float | np.floating):
        raise TypeError(f"{name} must be a number, got {value!r}")
    v = float(value)
    if not (math.isfinite(v) and v >= 0.0):
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    return v


class QuadrotorSimulator:
    """The true quadrotor, stepped at 40 Hz, measured by motion capture.

    Parameters
    ----------
    truth : QuadrotorTruth, optional
        Vehicle parameters; :class:`QuadrotorTruth` defaults when omitted. Can be
        replaced mid-run with :meth:`set_truth`.
    dt : float, default DT (0.025 s)
        Control period [s]; commands are held over it (ZOH).
    substeps : int, default 25
        RK4 sub-steps per period; ``dt / substeps`` must be ≤ 1 ms.
    noise_std : array_like, shape (5,), default DEFAULT_NOISE_STD
        Standard deviations of the measurement noise on (x1, θ1, x2, θ2, x3) [m, rad];
        zeros give noise-free measurements.
    wind : VectorInput, optional
        Wind velocity [m/s]: a constant 3-vector, a function of time [s], or a
        :class:`SampledVectorInput` (a :class:`~lbmpc.quadrotor.faults.WindField` is
        evaluated in the compiled step, see the module docstring).
    disturbance_force : VectorInput, optional
        Additive force [N] in the world frame, in the same three forms.
    envelope : Envelope, optional
        Box beyond which the run ends as OUT_OF_BOUNDS.
    seed : int or numpy.random.SeedSequence, optional
        Seed of the simulator's own :class:`numpy.random.Generator`.
    measurement_delay : int, default 0
        Motion-capture latency in control periods: the measurement returned by ``step``
        ``i`` is of the state ``k`` periods earlier (of the initial state while there is
        none), with this period's noise. Order of magnitude: motion-capture processing
        and transport take a few to about 20 ms, so 1 period (25 ms) is the order.
    command_delay : int, default 0
        Radio latency in control periods: the command of ``step`` ``i`` acts in period
        ``i + k`` (the first command is held until then). A radio link takes a few to
        about 30 ms; with the measurement delay the loop's total latency is a few tens of
        ms. (:class:`lbmpc.quadrotor.faults.CommandDelay` is the same delay as a fault
        that starts mid-flight.)
    rotor_time_constant : float, default 0
        τ [s] of a first-order lag of the collective thrust command,
        ``ũ̇3 = (u3 − ũ3) / τ``, evaluated exactly over the period; the tilt
        compensation and the saturation act on ``ũ3``. 0: none. It models the motors'
        spin-up (rotor speed lag; thrust ∝ ω², so to first order around hover the thrust
        lags with the same τ). Order of magnitude 20–50 ms for small quadrotors:
        k_m = 20 1/s (τ = 50 ms) for the AscTec Hummingbird in Michael, Mellinger,
        Lindsey & Kumar, "The GRASP multiple micro-UAV testbed", IEEE RAM 17(3), 2010.
        The attitude loop's fit already contains the rotor dynamics, so only the
        collective thrust gets the lag. The lagged command starts at the first command.
    battery_sag : float, default 0
        Fraction of the thrust per command lost by ``battery_sag_time`` after ``reset``
        (linear ramp, then held): the force is scaled by
        ``1 − battery_sag · min(t / battery_sag_time, 1)`` (times :attr:`thrust_scale`),
        set at the start of each period. Order of magnitude: a 3-cell LiPo falls from
        about 12.6 V to 11.4 V under load over a flight, and the thrust per command of a
        low-level loop without voltage compensation roughly with V² (a few to ~15 %;
        see :class:`QuadrotorTruth`'s ``thrust_ratio`` for the 3 % of a fresh battery).
        Must lie in [0, 1).
    battery_sag_time : float, default 600
        Duration of that ramp [s] (a 10 min flight).

    Notes
    -----
    ``reset`` must be called before ``step``. A run ends at the first status other than
    ``OK``: on ground contact the state is clamped to the contact height with zero
    vertical velocity and the remaining sub-steps are skipped. Further ``step`` calls
    raise :class:`RuntimeError` until ``reset``.

    A callable or sampled wind/force is evaluated for all sub-steps of a period before
    the period is integrated, so after a touchdown it has also been asked for the
    sub-steps that were skipped.

    Fault injection: :meth:`set_truth` (new vehicle parameters) and
    :attr:`thrust_scale` (actuator effectiveness) act from the next ``step`` on; neither
    is undone by ``reset``.

    The constructor loads the compiled integration kernel (compiling it on the very
    first use on a machine, numba caches it on disk), so no ``step`` compiles.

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
        measurement_delay: int = 0,
        command_delay: int = 0,
        rotor_time_constant: float = 0.0,
        battery_sag: float = 0.0,
        battery_sag_time: float = 600.0,
    ) -> None:
        self._truth = _check_truth(truth)
        self._dt, self._substeps, self._h = _check_substeps(dt, substeps)
        std = as_vector(noise_std, "noise_std", 5)
        if np.any(std < 0):
            raise ValueError("noise_std must be non-negative")
        self._noise_std = frozen_array(std)
        self._wind = _VectorSource(wind, "wind", self._substeps)
        self._force = _VectorSource(disturbance_force, "disturbance_force", self._substeps)
        self._fill = self._wind.needs_fill or self._force.needs_fill
        # Sub-step start times relative to the period's start: i·h, as the sub-step loop
        # computes them (t + i·h, the same floats).
        self._offsets: FloatArray = np.arange(self._substeps, dtype=np.float64) * self._h
        self._envelope = envelope if envelope is not None else Envelope()
        self._measurement_delay = _check_delay(measurement_delay, "measurement_delay")
        self._command_delay = _check_delay(command_delay, "command_delay")
        self._tau = _check_nonnegative(rotor_time_constant, "rotor_time_constant")
        # e^(−h/(2τ)): the lag's factor over half a sub-step.
        self._lag_q = math.exp(-0.5 * self._h / self._tau) if self._tau > 0.0 else 1.0
        self._sag = _check_nonnegative(battery_sag, "battery_sag")
        if self._sag >= 1.0:
            raise ValueError(f"battery_sag must lie in [0, 1), got {battery_sag!r}")
        self._sag_time = check_positive(_check_nonnegative(battery_sag_time, "battery_sag_time"),
                                        "battery_sag_time")
        # Everything the kernel reads, in one array (one argument per period); the state,
        # the draws, the parameters and the envelope are views into it, written in place.
        self._buf = _period_buffer(self._substeps, self._h, self._lag_q, self._wind,
                                   self._force)
        self._run: _RunState | None = None
        self._bind_buffer()
        # The kernel's envelope bounds followed by the noise standard deviations.
        self._cfg[:] = np.concatenate([self._envelope._vector(), self._noise_std])
        self._thrust_scale = 1.0
        self._params[:] = _truth_parameters(self._truth, self._thrust_scale)
        self._rng = np.random.default_rng(seed)
        with logged():  # the first run after an install: numba compiles, and says so
            self._warm_up()

    def _bind_buffer(self) -> None:
        """Make the state, draws, envelope, parameter and input rows views into the buffer."""
        b = self._buf
        self._s: FloatArray = b[_sk.B_STATE:_sk.B_STATE + 10]
        self._y: FloatArray = b[_sk.B_Y:_sk.B_Y + 5]
        self._cfg: FloatArray = b[_sk.B_CFG:_sk.B_CFG + _sk.N_CFG]
        self._params: FloatArray = b[_sk.B_PARAMS:_sk.B_PARAMS + _sk.N_PARAMS]
        for header, src in ((_sk.B_WIND, self._wind), (_sk.B_FORCE, self._force)):
            n_rows = int(b[header + _sk.H_ROWS])
            rows_at = int(b[header + _sk.H_ROWS_AT])
            src.rows = b[rows_at:rows_at + 3 * n_rows].reshape(n_rows, 3)
        if self._run is not None:
            self._run.s = self._s

    def __setstate__(self, state: dict[str, object]) -> None:
        # A copy (copy.deepcopy, pickle) copies each view on its own, away from the buffer
        # the kernel reads: bind them to the (copied) buffer again, which holds the values.
        self.__dict__.update(state)
        self._bind_buffer()

    def __copy__(self) -> QuadrotorSimulator:
        """``copy.copy``: an independent simulator in the same state.

        Everything a step changes is the copy's own: the kernel's buffer (state,
        parameters, inputs), the run (time, status, delay lines, last output) and the
        random generator (a copy of it: the copy draws the noise the original would
        draw next, and neither advances the other's). Only what no step changes is
        shared: the truth, the envelope, the noise levels and a callable or sampled wind
        or force (the caller's object).
        """
        state = self.__dict__.copy()
        state["_buf"] = self._buf.copy()
        state["_wind"] = copy.copy(self._wind)  # their rows: views of the new buffer
        state["_force"] = copy.copy(self._force)
        state["_rng"] = copy.deepcopy(self._rng)
        run = self._run
        if run is not None:
            state["_run"] = dataclasses.replace(
                run, commands=deque(run.commands), outputs=deque(run.outputs),
                last_y=run.last_y.copy())
        new = object.__new__(type(self))
        new.__setstate__(state)
        return new

    def _warm_up(self) -> None:
        """Compile (or load) the kernels on a scratch copy, so the first ``step`` does not
        pay for it (a first load from numba's disk cache alone takes milliseconds)."""
        b = self._buf.copy()
        b[_sk.B_STATE + 8] = DEFAULT_HEIGHT
        _sk.integrate_period(b, 0.0, 0.0, 0.0, 0.0, 0.0)
        _sk.ground_effect(self._params, DEFAULT_HEIGHT)

    # -- read-only views -------------------------------------------------------------

    @property
    def truth(self) -> QuadrotorTruth:
        """The vehicle parameters (as last set by the constructor or :meth:`set_truth`)."""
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
    def measurement_delay(self) -> int:
        """Motion-capture latency [control periods]."""
        return self._measurement_delay

    @property
    def command_delay(self) -> int:
        """Radio latency [control periods]."""
        return self._command_delay

    @property
    def rotor_time_constant(self) -> float:
        """τ of the collective thrust's lag [s] (0: none)."""
        return self._tau

    @property
    def battery_sag(self) -> tuple[float, float]:
        """``(battery_sag, battery_sag_time)``: the thrust lost and over how long."""
        return self._sag, self._sag_time

    @property
    def battery_scale(self) -> float:
        """The battery's factor on the thrust in the last period (1 without sag)."""
        return self._require_run().battery_scale

    @property
    def lagged_thrust(self) -> float:
        """The rotors' lagged thrust command at the end of the last period [N] (the command
        itself without a lag; NaN before the first step)."""
        return self._require_run().lagged_thrust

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
        run = self._run  # read every period: _require_run inlined
        if run is None:
            raise RuntimeError("call reset() before using the simulator")
        return run.s.copy()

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
        run = self._run  # read every period: _require_run inlined
        if run is None:
            raise RuntimeError("call reset() before using the simulator")
        return run.status is not SimStatus.OK

    @property
    def last_output(self) -> FloatArray:
        """The measurement returned by the last ``reset`` or ``step`` (a copy)."""
        return self._require_run().last_y.copy()

    @property
    def ground_effect(self) -> float:
        """Current ground-effect factor (multiplies the thrust)."""
        run = self._require_run()
        return float(_sk.ground_effect(self._params,
                                       float(run.s[8]) + self._truth.rotor_plane_offset))

    # -- physics changes (fault injection) -------------------------------------------

    def set_truth(self, truth: QuadrotorTruth) -> None:
        """Give the vehicle new physical parameters from the next :meth:`step` on.

        The state, time and status of the run continue (e.g. a mass change when a
        payload drops, a damaged propeller as a lower ``thrust_ratio``). A higher
        ``ground_contact_height`` than the current height ends the run at the next
        sub-step. The thrust scale is kept; ``reset`` keeps the new truth.

        Raises
        ------
        TypeError
            If ``truth`` is not a :class:`QuadrotorTruth`.
        """
        if not isinstance(truth, QuadrotorTruth):
            raise TypeError(f"truth must be a QuadrotorTruth, got {type(truth).__name__}")
        self._truth = truth
        # Written into the vector the kernel reads: no rebuild, no recompilation.
        self._params[:] = _truth_parameters(truth, self._thrust_scale)

    @property
    def thrust_scale(self) -> float:
        """Factor on the thrust force (actuator effectiveness), default 1.0.

        Models battery sag or propeller damage without changing the truth: the force is
        ``thrust_scale`` times what :class:`QuadrotorTruth` gives (after saturation, so
        it also scales the maximum thrust). Settable at any time, also every period
        (a write into the kernel's parameter vector); acts from the next ``step`` on and
        is kept by ``reset``. Must be finite and ≥ 0 (ValueError otherwise).
        """
        return self._thrust_scale

    @thrust_scale.setter
    def thrust_scale(self, value: float) -> None:
        v = _check_thrust_scale(value)
        self._thrust_scale = v
        self._params[_sk.P_SCALE] = v

    # -- episode ---------------------------------------------------------------------

    def reset(
        self, x0: ArrayLike | None = None, *, seed: int | np.random.SeedSequence | None = None
    ) -> FloatArray:
        """Start a run at ``x0`` and return the first measurement.

        The truth and the thrust scale stay as they are (see :meth:`set_truth`,
        :attr:`thrust_scale`).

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
            s = _owned(as_vector(x0, "x0", 10))
        if s[8] < self._truth.ground_contact_height:
            raise ValueError(
                f"x0 must have x3 >= the ground-contact height "
                f"{self._truth.ground_contact_height} m, got {s[8]!r}"
            )
        if not self._envelope.contains(s):
            raise ValueError("x0 must lie inside the simulator's envelope")
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._s[:] = s
        s = self._s  # the kernel's state slot, updated in place by every step
        self._run = _RunState(s=s)
        self._run.last_y = self._measure(s)
        if self._measurement_delay:
            first = s[0:10:2].copy()
            self._run.outputs.extend(first for _ in range(self._measurement_delay))
        if self._sag:
            self._params[_sk.P_SCALE] = self._thrust_scale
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
        run = self._run
        if run is None:
            raise RuntimeError("call reset() before using the simulator")
        c1, c2, c3 = _command(u)
        if run.status is not SimStatus.OK:
            raise RuntimeError(f"the run has ended ({run.status.value}); call reset()")
        t = run.t
        if self._command_delay:
            line = run.commands
            if not line:
                line.extend((c1, c2, c3) for _ in range(self._command_delay))
            line.append((c1, c2, c3))
            c1, c2, c3 = line.popleft()
        if self._sag:
            run.battery_scale = 1.0 - self._sag * min(t / self._sag_time, 1.0)
            self._params[_sk.P_SCALE] = self._thrust_scale * run.battery_scale
        if self._fill:
            times: FloatArray = t + self._offsets
            self._wind.fill(times)
            self._force.fill(times)
        # Drawn here, after anything that can raise: one draw per completed step, as the
        # generator's stream is part of "same seed, same run". The kernel turns it into
        # the measurement of the new state, in place (the buffer's draws slot).
        y = self._y
        self._rng.standard_normal(out=y)
        draw = y.copy() if self._measurement_delay else y
        tau = self._tau
        uf = c3 if tau == 0.0 or math.isnan(run.lagged_thrust) else run.lagged_thrust
        code, n_done, touched = _sk.integrate_period(self._buf, c1, c2, c3, uf, t)
        if code == _sk.SIM_BAD_INPUT:  # pragma: no cover - u and the buffer are validated
            raise RuntimeError("the integration kernel rejected its arguments")
        run.lagged_thrust = c3 + (uf - c3) * self._lag_q ** (2 * n_done) if tau > 0.0 else c3
        if self._measurement_delay:
            run.outputs.append(run.s[0:10:2].copy())
            y = run.outputs.popleft() + self._noise_std * draw
        # On touchdown the run ends at the end of that sub-step (its start plus h).
        run.t = (t + (n_done - 1) * self._h) + self._h if touched else t + self._dt
        run.n_steps += 1
        run.status = _STATUS[code]
        # Without a delay, the buffer's slot itself: it holds this measurement until the
        # next step replaces it (and last_y with it); last_output copies.
        run.last_y = y
        return y.copy()

    def _measure(self, s: FloatArray) -> FloatArray:
        # s[0:10:2] = (x1, θ1, x2, θ2, x3), the motion-capture outputs (OUTPUT_STATES);
        # the same sum the kernel forms at the end of a step.
        return s[0:10:2] + self._noise_std * self._rng.standard_normal(5)

    def __repr__(self) -> str:
        status = "not reset" if self._run is None else self._run.status.value
        return (
            f"QuadrotorSimulator(dt={self._dt}, substeps={self._substeps}, status={status!r})"
        )

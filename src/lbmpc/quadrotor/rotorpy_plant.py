"""rotorpy's multirotor (AscTec Hummingbird, with its aerodynamics) as a plant.

An optional extra (``pip install "lbmpc[rotorpy]"``): a third-party simulator, written
independently of this project, behind the :class:`lbmpc.simulation.closed_loop.Plant`
protocol, so the paper's controllers can be flown on a vehicle whose physics nobody here
chose. :class:`RotorpyPlant` steps rotorpy's
:class:`rotorpy.vehicles.multirotor.Multirotor` (rigid body with quaternion attitude,
first-order motor lag, rotor drag, induced inflow, translational lift, parasitic drag)
through its ``'cmd_ctatt'`` control abstraction: collective thrust plus an attitude
quaternion, tracked by rotorpy's own attitude PD loop.

The adapter
-----------
Frames. rotorpy's world frame is z up (gravity is ``(0, 0, −m g)``; x, y, z form a
right-handed frame, "ENU" only in the sense of z up), its body frame x forward, y left,
z up (the rotors' thrust is along body +z), its quaternions scalar-last
``[i, j, k, w]`` (scipy's convention). The project's frame is also z up, so the
positions and velocities map one to one: ``x1, x2, x3 = x, y, z``.

Angles. In the project (:mod:`lbmpc.quadrotor.vehicle`, the nominal model's
``B[3, 0] = 0.9921`` then ``A[1, 2] = +g·dt``) a positive pitch command raises θ1, which
accelerates +x1; a positive roll command raises θ2, which accelerates +x2, and the
simulator's attitude is ``R = R_y(θ1) R_x(−θ2)`` (:mod:`lbmpc.quadrotor.simulator`). A
rotation about +y tilts body z towards +x, so θ1 is rotorpy's pitch with its own sign;
a rotation about +x tilts body z towards −y, so θ2 is *minus* rotorpy's roll. The
attitude command is therefore the quaternion of the intrinsic z-y-x Euler angles
``(yaw, pitch, roll) = (0, g_a·u1, −g_a·u2)``, i.e. ``R_des = R_y(g_a u1) R_x(−g_a u2)``,
with yaw held at 0 (the paper's low-level loop holds yaw too). Back from rotorpy's
quaternion the same Euler decomposition gives ``θ1 = pitch``, ``θ2 = −roll``.

Static gains. The adapter converts the paper's command units into rotorpy's so that a
*steady* command means for rotorpy's vehicle what the nominal model says it means for
the paper's, on both channels; the dynamics stay rotorpy's.

* Thrust. The paper's thrust command ``u3`` [N] is for the 1.3 kg Pelican, whose vertical
  force is ``0.91 u3`` (hover at ``HOVER_THRUST`` = 14.014 N); rotorpy's Hummingbird
  weighs 0.5 kg (hover at m·g = 4.905 N of collective thrust). Fed unscaled, the hover
  command would push the Hummingbird up at 1.9 g: an offset of 9 N of command (beyond
  the ±6 N of the offset-free estimate, ``THRUST_DISTURBANCE_BOUND``) and 2.9 × the
  model's thrust gain. rotorpy's collective thrust is therefore ``thrust_scale · u3``
  with ``thrust_scale = m_rotorpy · g / HOVER_THRUST`` (0.35): the hover command hovers
  the Hummingbird, and a newton of command gives the model's ``THRUST_RATIO / MASS`` =
  0.7 m/s².
* Attitude. The nominal attitude rows are a fit of the Pelican's loop
  ``40 / (s² + 8 s + 80)``, whose DC gain from command to angle is 0.5
  (docs/quadrotor-numbers.md); rotorpy's attitude loop tracks its set point with a DC
  gain of 1. The attitude set point is therefore ``g_a`` times the command with
  ``attitude_gain`` ``g_a`` = the model's DC gain (:func:`nominal_attitude_gain`,
  0.499), so a steady command gives the tilt the model predicts. The alternative, the
  command in radians as the set point in radians (``attitude_gain=1``), makes every
  command tilt the vehicle twice as far as the model predicts. Measured on the 1 m step
  of ``tests/test_rotorpy_plant.py`` (seed 1, 25 sub-steps), LBMPC and linear MPC alike:
  with the default the largest tilt is 16°, no step falls back, 2 % settling 2.3 s after
  the step; with ``attitude_gain=1`` the MPC saturates the angle commands at ±35°, the
  vehicle tilts to 31°, 6 periods fall back to the recovery law and settling takes 3.1 s.

Neither is a fit to a flight: both are the conversions the nominal model's own numbers
imply, and they are the only adjustments.

Mismatch by design. Everything else is rotorpy's and differs from the nominal model:
the attitude loop's dynamics (a PD on the attitude error, ``kp_att = 544``,
``kd_att = 46.64`` for the Hummingbird, a critically damped 23 rad/s pair behind 5 ms
motors, against the model's 8.9 rad/s with damping 0.45), rotor drag (about 0.45 1/s
per unit mass laterally at hover), the induced-inflow damping of the vertical speed
(about 0.9 1/s), translational lift and parasitic drag, and the full rigid-body
coupling. The controllers must cope with these as they would with a new vehicle.

State. :attr:`RotorpyPlant.state` is rotorpy's state in the project's ordering
``(x1, ẋ1, θ1, θ̇1, x2, ẋ2, θ2, θ̇2, x3, ẋ3)`` where θ̇1, θ̇2 are the rates of θ1, θ2
(Euler-angle rates from rotorpy's body rates ``(p, q, r)``: ``θ̇1 = cos φ q − sin φ r``
and ``θ̇2 = −(p + tan θ (sin φ q + cos φ r))`` with φ = −θ2 the roll, θ = θ1 the pitch).
The nominal model's fourth and eighth states are realisation states of its attitude fit
(``θ̇ + 8 θ`` in :mod:`lbmpc.quadrotor.simulator`), so these two entries of ``x_true``
are not comparable with a controller's estimate of them; the other eight are. Yaw,
body rates, rotor speeds and wind are in :attr:`RotorpyPlant.rotorpy_state`.

Integration. rotorpy's ``Multirotor.step(state, control, t_step)`` computes the motor
speed commands of its attitude loop *once*, from the state at the start, holds them over
``t_step`` and integrates with ``scipy.integrate.solve_ivp`` (RK45). The number of
``step`` calls per 25 ms period is therefore the rate of the vehicle's attitude loop,
not only an accuracy setting: with one call per period the PD runs at 40 Hz and the
vehicle flies differently. Measured on 80 periods of random commands (angles uniform in
±0.3 rad, thrust ±30 % about hover, changed every period) against 100 calls per period,
the largest position difference is 1.13 m with 1 sub-step, 0.50 m with 2, 0.18 m with 5,
0.09 m with 10 and 0.03 m with 25 (first order in the sub-step); solve_ivp's own error at
25 sub-steps is 4e-7 m. The default, 25 sub-steps (1 kHz), is the rate of the AscTec
low-level loop (docs/quadrotor-numbers.md) and of the project's simulator. Measured
cost per period on a shared 2-core machine: about 25 ms under changing commands (8
evaluations of rotorpy's Python right-hand side, about 0.1 ms each, per solve_ivp call)
and about 43 ms at exact rest (solve_ivp's step-size start takes 14 there), against
7.5 µs for the project's compiled simulator; 10, 5 and 1 sub-steps cost about 10, 5 and
3.5 ms. A 10 s run takes 10–20 s.

Measurement and status. ``y = (x1, θ1, x2, θ2, x3) + ε`` with Gaussian ε of standard
deviations ``noise_std`` (default ``MOCAP_NOISE_STD``) from the plant's own seeded
generator. A run ends (``done``, ``status`` a :class:`lbmpc.quadrotor.simulator.SimStatus`)
at the first sub-step where the state is not finite, the height is below
``ground_height`` (ground contact; rotorpy's own ground model is off) or the state
leaves the :class:`lbmpc.quadrotor.simulator.Envelope`.

Examples
--------
>>> from lbmpc import quadrotor as quad
>>> from lbmpc.quadrotor.rotorpy_plant import RotorpyPlant
>>> plant = RotorpyPlant(substeps=5)
>>> y = plant.reset(seed=0)
>>> y = plant.step([0.0, 0.0, quad.HOVER_THRUST])
>>> plant.status.value, bool(abs(plant.state[8] - 1.0) < 1e-3)
('ok', True)
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Mapping
from typing import Any, Protocol, cast, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

try:
    from rotorpy.vehicles.hummingbird_params import quad_params as _HUMMINGBIRD
    from rotorpy.vehicles.multirotor import Multirotor
    from scipy.spatial.transform import Rotation
except ImportError as exc:  # pragma: no cover - exercised only without the extra
    raise ImportError(
        "lbmpc.quadrotor.rotorpy_plant needs rotorpy: pip install 'lbmpc[rotorpy]'"
    ) from exc

from lbmpc._validation import FloatArray, as_vector, check_positive, frozen_array
from lbmpc.quadrotor.simulator import Envelope, SimStatus
from lbmpc.quadrotor.vehicle import (
    A_LATERAL,
    B_LATERAL,
    DT,
    HOVER_THRUST,
    MOCAP_NOISE_STD,
    X_LOWER,
    signal_names,
)

__all__ = [
    "DEFAULT_GROUND_HEIGHT",
    "DEFAULT_SUBSTEPS",
    "RotorpyPlant",
    "WindProfile",
    "hummingbird_params",
    "nominal_attitude_gain",
]

#: rotorpy ``step`` calls per control period (the attitude loop at 1 kHz), see the module notes.
DEFAULT_SUBSTEPS: int = 25
#: Height below which the run ends with ground contact [m]: the project's lower height
#: bound of X (0.13 m), a convention shared with the project's simulator, not a measured
#: Hummingbird dimension (rotorpy's state is the centre of mass).
DEFAULT_GROUND_HEIGHT: float = float(X_LOWER[8])


@runtime_checkable
class WindProfile(Protocol):
    """A rotorpy wind profile (:mod:`rotorpy.wind`): anything with ``update(t, position)``."""

    def update(self, t: float, position: FloatArray) -> ArrayLike:
        """The wind velocity [m/s] (world frame) at time ``t`` [s] and ``position`` [m]."""
        ...


def hummingbird_params() -> dict[str, Any]:
    """A deep copy of rotorpy's AscTec Hummingbird parameters (``quad_params``).

    Edit the copy and pass it as ``RotorpyPlant(quad_params=...)`` for a variant
    vehicle (mass, drag, motor time constant, attitude gains).

    Examples
    --------
    >>> hummingbird_params()["mass"]
    0.5
    """
    return copy.deepcopy(_HUMMINGBIRD)


def nominal_attitude_gain() -> float:
    """DC gain of the nominal model's attitude rows, from angle command to angle [rad/rad].

    ``[(I − A_att)⁻¹ B_att]_0`` of the lower-right 2×2 block of ``A_LATERAL`` and the
    last two rows of ``B_LATERAL`` (0.499; the fitted loop ``40 / (s² + 8 s + 80)`` has
    exactly 0.5): the default ``attitude_gain`` of :class:`RotorpyPlant`.

    Examples
    --------
    >>> round(nominal_attitude_gain(), 3)
    0.499
    """
    a = np.asarray(A_LATERAL[2:, 2:], dtype=np.float64)
    b = np.asarray(B_LATERAL[2:, 0], dtype=np.float64)
    return float(np.linalg.solve(np.eye(2) - a, b)[0])


def _euler_state(state: Mapping[str, Any]) -> FloatArray:
    """rotorpy's state dict as the project's 10-state (see the module's notes)."""
    x, v = state["x"], state["v"]
    yaw_pitch_roll = Rotation.from_quat(state["q"]).as_euler("ZYX")
    pitch, roll = float(yaw_pitch_roll[1]), float(yaw_pitch_roll[2])
    p, q, r = (float(c) for c in state["w"])
    sr, cr = math.sin(roll), math.cos(roll)
    pitch_rate = cr * q - sr * r
    roll_rate = p + math.tan(pitch) * (sr * q + cr * r)
    return np.array([x[0], v[0], pitch, pitch_rate, x[1], v[1], -roll, -roll_rate, x[2], v[2]],
                    dtype=np.float64)


class RotorpyPlant:
    """rotorpy's multirotor behind the Plant protocol, driven by the paper's inputs.

    Parameters
    ----------
    quad_params : mapping, optional
        rotorpy vehicle parameters; rotorpy's AscTec Hummingbird when omitted (see
        :func:`hummingbird_params`). Copied.
    dt : float, default DT (0.025 s)
        Control period [s]; commands are held over it.
    substeps : int, default DEFAULT_SUBSTEPS (25)
        rotorpy ``step`` calls per period: the rate of rotorpy's attitude loop, which
        recomputes its motor commands once per call (see the module's notes).
    aero : bool, default True
        rotorpy's aerodynamics (rotor drag, induced inflow, translational lift,
        parasitic drag); False leaves thrust, gravity and the rigid body.
    thrust_scale : float, optional
        Collective thrust [N] per newton of the paper's thrust command; default
        ``m · g / HOVER_THRUST`` (0.35 for the Hummingbird), so the paper's hover command
        hovers rotorpy's vehicle. Must be > 0.
    attitude_gain : float, optional
        rotorpy attitude set point [rad] per radian of pitch or roll command; default
        :func:`nominal_attitude_gain` (0.499), so a steady command gives the tilt the
        nominal model predicts (module notes). Must be > 0.
    noise_std : array_like, shape (5,), default MOCAP_NOISE_STD
        Standard deviations of the measurement noise on (x1, θ1, x2, θ2, x3) [m, rad].
    wind : array_like (3,) or WindProfile, optional
        Wind velocity [m/s] in the world frame: a constant, or a rotorpy wind profile
        (:mod:`rotorpy.wind`, any object with ``update(t, position)``), asked at the
        start of every sub-step with the time since ``reset`` [s] and the position [m].
        It acts only through the aerodynamics.
    ground_height : float, default DEFAULT_GROUND_HEIGHT (0.13 m)
        The run ends with ground contact when the height falls below it. Must be ≥ 0.
    envelope : Envelope, optional
        The box beyond which the run ends as out of bounds (default
        :class:`lbmpc.quadrotor.simulator.Envelope`: 10 m, 80°, 30 m/s).
    integrator_kwargs : mapping, optional
        Passed to rotorpy's ``solve_ivp`` (default RK45 with its default tolerances).
    seed : int or numpy.random.SeedSequence, optional
        Seed of the plant's own generator (measurement noise).

    Notes
    -----
    rotorpy draws motor-speed noise from numpy's *global* generator on every ``step``
    call, even with ``motor_noise_std = 0`` (the Hummingbird's). With zero motor noise
    the plant saves and restores the global generator's state around each period, so
    flying it does not move other code's ``np.random`` stream; with motor noise that
    noise comes from ``np.random`` and is not governed by ``seed``.

    After the run has ended, ``step`` raises :class:`RuntimeError` until ``reset``.

    Examples
    --------
    >>> import lbmpc
    >>> plant = RotorpyPlant(substeps=5, noise_std=[0.0] * 5)
    >>> isinstance(plant, lbmpc.Plant)
    True
    >>> y = plant.reset([0.0] * 8 + [1.0, 0.0])
    >>> for _ in range(4):
    ...     y = plant.step([0.1, 0.0, 14.014])   # pitch command: accelerates +x1
    >>> bool(plant.state[1] > 0.0), plant.done
    (True, False)
    """

    def __init__(
        self,
        quad_params: Mapping[str, Any] | None = None,
        *,
        dt: float = DT,
        substeps: int = DEFAULT_SUBSTEPS,
        aero: bool = True,
        thrust_scale: float | None = None,
        attitude_gain: float | None = None,
        noise_std: ArrayLike = MOCAP_NOISE_STD,
        wind: ArrayLike | WindProfile | None = None,
        ground_height: float = DEFAULT_GROUND_HEIGHT,
        envelope: Envelope | None = None,
        integrator_kwargs: Mapping[str, Any] | None = None,
        seed: int | np.random.SeedSequence | None = None,
    ) -> None:
        params = hummingbird_params() if quad_params is None else copy.deepcopy(dict(quad_params))
        self._dt = check_positive(dt, "dt")
        if isinstance(substeps, bool) or not isinstance(substeps, int | np.integer) or substeps < 1:
            raise ValueError(f"substeps must be a positive integer, got {substeps!r}")
        self._substeps = int(substeps)
        self._h = self._dt / self._substeps
        if not isinstance(aero, bool | np.bool_):
            raise TypeError(f"aero must be a bool, got {type(aero).__name__}")
        kwargs = {"method": "RK45"} if integrator_kwargs is None else dict(integrator_kwargs)
        self._vehicle = Multirotor(params, control_abstraction="cmd_ctatt", aero=bool(aero),
                                   enable_ground=False, integrator_kwargs=kwargs)
        mass, g = float(self._vehicle.mass), float(self._vehicle.g)
        self._hover_rotor_speed = math.sqrt(mass * g / (self._vehicle.num_rotors
                                                        * float(self._vehicle.k_eta)))
        self._thrust_scale = (mass * g / HOVER_THRUST if thrust_scale is None
                              else check_positive(thrust_scale, "thrust_scale"))
        self._attitude_gain = (nominal_attitude_gain() if attitude_gain is None
                               else check_positive(attitude_gain, "attitude_gain"))
        std = as_vector(noise_std, "noise_std", 5)
        if np.any(std < 0):
            raise ValueError("noise_std must be non-negative")
        self._noise_std = frozen_array(std)
        self._wind_fn: Callable[[float, FloatArray], ArrayLike] | None = None
        self._wind = np.zeros(3)
        # Array-likes are constants even with an ``update`` method (a pandas Series has one).
        if isinstance(wind, WindProfile) and not hasattr(wind, "__array__"):
            self._wind_fn = wind.update
        elif wind is not None:
            self._wind = as_vector(cast(ArrayLike, wind), "wind", 3, copy=True)
        self._ground_height = check_positive(ground_height, "ground_height", strict=False)
        self._envelope = envelope if envelope is not None else Envelope()
        if not isinstance(self._envelope, Envelope):
            raise TypeError(f"envelope must be an Envelope, got {type(envelope).__name__}")
        self._motor_noise = float(params.get("motor_noise_std", 0.0)) != 0.0
        self._rng = np.random.default_rng(seed)
        self._rp: dict[str, Any] | None = None
        self._x = np.zeros(10)
        self._t = 0.0
        self._n_steps = 0
        self._status = SimStatus.OK
        self._last_y = np.zeros(5)

    def __copy__(self) -> RotorpyPlant:
        """``copy.copy``: an independent plant in the same state.

        The copy has its own rotorpy vehicle (a deep copy of the ``Multirotor``: editing
        ``copy.vehicle`` leaves this plant's alone), its own rotorpy state (the dict of
        arrays that ``step`` writes the wind into), its own run and a copy of the noise
        generator (it draws the noise this plant would draw next, and neither advances
        the other's). A wind profile (``wind=`` an object with ``update``) is the
        caller's and shared, as the project's simulator shares its wind.
        """
        new = object.__new__(type(self))
        new.__dict__.update(self.__dict__)
        new._vehicle = copy.deepcopy(self._vehicle)
        new._rng = copy.deepcopy(self._rng)
        if self._rp is not None:
            new._rp = {k: np.array(v, dtype=np.float64, copy=True) for k, v in self._rp.items()}
        new._x = self._x.copy()
        new._last_y = self._last_y.copy()
        new._wind = self._wind.copy()
        return new

    # -- read-only views -------------------------------------------------------------

    @property
    def dt(self) -> float:
        """Control period [s]."""
        return self._dt

    @property
    def substeps(self) -> int:
        """rotorpy ``step`` calls per control period."""
        return self._substeps

    @property
    def thrust_scale(self) -> float:
        """Collective thrust [N] per newton of thrust command."""
        return self._thrust_scale

    @property
    def attitude_gain(self) -> float:
        """Attitude set point [rad] per radian of pitch or roll command."""
        return self._attitude_gain

    @property
    def hover_command(self) -> FloatArray:
        """The command that holds rotorpy's vehicle level in still air: ``(0, 0, m g / thrust_scale)``."""
        return np.array([0.0, 0.0, self._vehicle.mass * self._vehicle.g / self._thrust_scale])

    @property
    def noise_std(self) -> FloatArray:
        """Measurement noise standard deviations (read-only)."""
        return self._noise_std

    @property
    def vehicle(self) -> Any:
        """The rotorpy :class:`~rotorpy.vehicles.multirotor.Multirotor` being stepped."""
        return self._vehicle

    @property
    def signals(self) -> Any:
        """The quadrotor's :class:`~lbmpc.simulation.closed_loop.SignalNames` (file columns)."""
        return signal_names()

    def _require_run(self) -> dict[str, Any]:
        if self._rp is None:
            raise RuntimeError("call reset() before using the plant")
        return self._rp

    @property
    def state(self) -> FloatArray:
        """The true state in the project's ordering, a fresh (10,) array (module notes)."""
        self._require_run()
        return self._x.copy()

    @property
    def rotorpy_state(self) -> dict[str, FloatArray]:
        """A copy of rotorpy's state dict (``x, v, q, w, wind, rotor_speeds``)."""
        return {k: np.array(v, dtype=np.float64) for k, v in self._require_run().items()}

    @property
    def time(self) -> float:
        """Simulated time since reset [s]."""
        self._require_run()
        return self._t

    @property
    def n_steps(self) -> int:
        """Completed ``step`` calls since reset."""
        self._require_run()
        return self._n_steps

    @property
    def status(self) -> SimStatus:
        """Status of the current run."""
        self._require_run()
        return self._status

    @property
    def done(self) -> bool:
        """Whether the run has ended (status other than OK)."""
        return self._require_run() is not None and self._status is not SimStatus.OK

    @property
    def last_output(self) -> FloatArray:
        """The measurement returned by the last ``reset`` or ``step`` (a copy)."""
        self._require_run()
        return self._last_y.copy()

    # -- episode ---------------------------------------------------------------------

    def reset(
        self, x0: ArrayLike | None = None, *, seed: int | np.random.SeedSequence | None = None
    ) -> FloatArray:
        """Start a run at ``x0`` and return the first measurement.

        Parameters
        ----------
        x0 : array_like, shape (10,), optional
            Initial state in the project's ordering (θ̇1, θ̇2 the angle rates, yaw 0 and
            yaw rate 0). Default: at rest, level, at (0, 0, 1 m). The rotors start at
            the hover speed, the wind at its value at t = 0.
        seed : int or SeedSequence, optional
            Re-seed the plant's generator; without it the generator continues.

        Returns
        -------
        ndarray, shape (5,)
            The noisy measurement of ``x0``.

        Raises
        ------
        ValueError
            If ``x0`` has the wrong shape, is not finite, is below ``ground_height`` or
            outside the envelope.
        """
        if x0 is None:
            s = np.zeros(10)
            s[8] = 1.0
        else:
            s = as_vector(x0, "x0", 10, copy=True)
        if s[8] < self._ground_height:
            raise ValueError(f"x0 must have x3 >= ground_height {self._ground_height} m, got {s[8]!r}")
        if not self._inside(s):
            raise ValueError("x0 must lie inside the plant's envelope")
        pitch, roll = float(s[2]), -float(s[6])
        pitch_rate, roll_rate = float(s[3]), -float(s[7])
        # Body rates of the Euler rates (yaw rate 0): p = φ̇, q = cos φ θ̇, r = −sin φ θ̇.
        w = np.array([roll_rate, math.cos(roll) * pitch_rate, -math.sin(roll) * pitch_rate])
        position = np.array([s[0], s[4], s[8]])
        self._rp = {
            "x": position,
            "v": np.array([s[1], s[5], s[9]]),
            "q": Rotation.from_euler("ZYX", [0.0, pitch, roll]).as_quat(),
            "w": w,
            "wind": self._wind_at(0.0, position),
            "rotor_speeds": np.full(self._vehicle.num_rotors, self._hover_rotor_speed),
        }
        if seed is not None:
            self._rng = np.random.default_rng(seed)
        self._x = _euler_state(self._rp)
        self._t = 0.0
        self._n_steps = 0
        self._status = SimStatus.OK
        self._last_y = self._measure()
        return self._last_y.copy()

    def step(self, u: ArrayLike) -> FloatArray:
        """Hold the command ``u`` for one period and return the measurement at its end.

        Parameters
        ----------
        u : array_like, shape (3,)
            (pitch command [rad], roll command [rad], thrust command [N]), mapped to
            rotorpy's collective thrust ``thrust_scale · u3`` [N] and attitude quaternion
            (module notes). No clipping here: rotorpy's rotor-speed limits saturate.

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
        rp = self._require_run()
        uv = as_vector(u, "u", 3)
        if self._status is not SimStatus.OK:
            raise RuntimeError(f"the run has ended ({self._status.value}); call reset()")
        g_a = self._attitude_gain
        control = {
            "cmd_thrust": self._thrust_scale * float(uv[2]),
            "cmd_q": Rotation.from_euler("ZYX", [0.0, g_a * float(uv[0]), -g_a * float(uv[1])]).as_quat(),
        }
        # rotorpy's motor noise uses the legacy global generator (class notes).
        global_rng = None if self._motor_noise else np.random.get_state()  # noqa: NPY002
        try:
            for i in range(self._substeps):
                rp["wind"] = self._wind_at(self._t + i * self._h, rp["x"])
                rp = self._vehicle.step(rp, control, self._h)
                status = self._check(rp)
                if status is not SimStatus.OK:
                    break
        finally:
            if global_rng is not None:
                np.random.set_state(global_rng)  # noqa: NPY002
        self._rp = rp
        self._x = _euler_state(rp) if status is not SimStatus.NON_FINITE else self._raw_state(rp)
        self._t += (i + 1) * self._h
        self._n_steps += 1
        self._status = status
        self._last_y = self._measure()
        return self._last_y.copy()

    # -- internals -------------------------------------------------------------------

    def _wind_at(self, t: float, position: FloatArray) -> FloatArray:
        if self._wind_fn is None:
            return self._wind.copy()
        return as_vector(self._wind_fn(t, np.array(position, dtype=np.float64)),
                         "wind.update(t, position)", 3, finite=False, copy=True)

    @staticmethod
    def _raw_state(rp: Mapping[str, Any]) -> FloatArray:
        """Positions and velocities of a non-finite state, NaN for the angles."""
        x, v = np.asarray(rp["x"], dtype=float), np.asarray(rp["v"], dtype=float)
        nan = float("nan")
        return np.array([x[0], v[0], nan, nan, x[1], v[1], nan, nan, x[2], v[2]])

    def _check(self, rp: Mapping[str, Any]) -> SimStatus:
        for key in ("x", "v", "q", "w", "rotor_speeds"):
            if not np.all(np.isfinite(rp[key])):
                return SimStatus.NON_FINITE
        if float(rp["x"][2]) < self._ground_height:
            return SimStatus.GROUND_CONTACT
        if not self._inside(_euler_state(rp)):
            return SimStatus.OUT_OF_BOUNDS
        return SimStatus.OK

    def _inside(self, s: FloatArray) -> bool:
        e = self._envelope
        return bool(abs(s[0]) <= e.max_lateral and abs(s[4]) <= e.max_lateral
                    and s[8] <= e.max_height and abs(s[2]) <= e.max_tilt
                    and abs(s[6]) <= e.max_tilt
                    and max(abs(s[1]), abs(s[5]), abs(s[9])) <= e.max_speed)

    def _measure(self) -> FloatArray:
        # The noise is drawn every period, also with zero std: one draw per step keeps
        # "same seed, same run" independent of noise_std.
        return self._x[0:10:2] + self._noise_std * self._rng.standard_normal(5)

    def __repr__(self) -> str:
        status = "not reset" if self._rp is None else self._status.value
        return (f"RotorpyPlant(dt={self._dt}, substeps={self._substeps}, "
                f"thrust_scale={self._thrust_scale:.4g}, status={status!r})")

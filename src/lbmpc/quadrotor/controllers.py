"""Ready controllers for the quadrotor: LBMPC, linear MPC and offset-free MPC with the
paper's numbers and the project's safety presets, the clipped LQR, and the tilt limit.

Built on the generic :class:`lbmpc.mpc.controller.LBMPCController`.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np

from lbmpc._validation import check_positive
from lbmpc.model import dlqr_paper
from lbmpc.mpc.controller import Estimator, LBMPCController
from lbmpc.mpc.limits import ThrustTiltLimit
from lbmpc.mpc.problem import (
    QP_FORMS,
    TERMINAL_SETS,
    TIGHTENINGS,
    exact_terminal_error,
    largest_exact_scale,
    lbmpc_parameters,
    terminal_set_name,
)
from lbmpc.mpc.qp_paths import QP_PATHS
from lbmpc.mpc.target import TARGETS
from lbmpc.quadrotor.learning import DISTURBANCE_MODELS, measurement_screen, observer_gain_quadrotor
from lbmpc.quadrotor.vehicle import (
    HORIZON,
    HOVER_THRUST,
    MULT_PREDICTION,
    OUTPUT_NAMES,
    U_LOWER,
    U_UPPER,
    Q,
    R,
    nominal_model,
    steady_state,
)
from lbmpc.sets import Box, Polytope
from lbmpc.solvers import DEFAULT_SOLVER

__all__ = ["MPC_KINDS", "QUADROTOR_PRESETS", "SAFETY_OPTIONS", "ControllerOptions", "OptionSpec",
           "TiltLimit", "make_controller", "make_quadrotor_controller"]

#: The MPC kinds of :func:`make_quadrotor_controller` (all take :class:`ControllerOptions`).
MPC_KINDS: tuple[str, ...] = ("lbmpc", "linear", "offset_free")


_THRUST_MAX = float(U_UPPER[2])
_ANGLE_CMD_MAX = float(U_UPPER[0])


@dataclass(frozen=True)
class TiltLimit(ThrustTiltLimit):
    """Limit the pitch and roll commands when the thrust margin is short (an InputLimits).

    :class:`lbmpc.mpc.limits.ThrustTiltLimit` with the quadrotor's numbers: tilting by
    φ1, φ2 leaves ``T cos φ1 cos φ2`` of the thrust T for the height. The nominal model
    does not know this, so the command limit is chosen such that at full thrust the
    vertical component still exceeds the (estimated) hover thrust by ``reserve``:
    ``18 cos²φ ≥ (1 + reserve)·hover`` with the hover command estimated as
    ``HOVER_THRUST − d̂`` (the offset-free thrust disturbance), both axes at the limit.
    The attitude loop reaches at most ``tilt_per_command`` times the command (DC gain
    0.5, about 20 % overshoot, 0.71 on a full reversal). Never below ``min_command``.
    Its law is compiled, so the controller's step stays one compiled call.

    Parameters
    ----------
    reserve : float
        Fraction of the hover thrust kept for the height at full tilt (default 0.05).
    tilt_per_command : float
        Largest tilt per unit of command (default 0.71).
    min_command : float
        Smallest command limit [rad] (default 5°).
    thrust_input, tilt_inputs, hover_command, thrust_max, command_max
        The quadrotor's (inputs (pitch, roll, thrust), ``HOVER_THRUST``, U's bounds).

    Examples
    --------
    >>> import numpy as np
    >>> lo, hi = TiltLimit()(np.zeros(10), np.zeros(3))
    >>> bool(hi[0] == -lo[0] > 0), hi.tolist()[2]
    (True, inf)
    """

    reserve: float = 0.05
    tilt_per_command: float = 0.71
    min_command: float = float(np.deg2rad(5.0))
    thrust_input: int = 2
    tilt_inputs: tuple[int, ...] = (0, 1)
    hover_command: float = HOVER_THRUST
    thrust_max: float = _THRUST_MAX
    command_max: float = _ANGLE_CMD_MAX


def make_controller(kind: str = "lbmpc", **options: Any) -> Any:
    """A ready controller for the quadrotor of the facts.

    Parameters
    ----------
    kind : {"lbmpc", "linear", "offset_free", "lqr"}
        ``"lbmpc"``: the paper's learning-based MPC; ``"linear"``: the same MPC with
        learning disabled (F = H = z = 0), the paper's baseline; ``"offset_free"``: linear
        MPC with a disturbance model and its estimate (Pannocchia–Rawlings offset-free
        MPC, the practitioner's fix for a steady offset; see
        :func:`make_quadrotor_controller`); ``"lqr"``: clipped LQR
        ``u = u_s + K(x̂ − x_s)`` with the Luenberger observer (no constraints handled).
    **options
        For the MPC kinds, the options of
        :func:`lbmpc.quadrotor.controllers.make_quadrotor_controller` (``horizon``, ``solver``,
        ``terminal_set``, ``tightening``, ``upsilon_scale``, ``learning``, ...).
        ``"lqr"`` takes ``multiplier`` (of R, default 8) and ``robust_estimator``
        (default True: the observer screens the measurements with
        :func:`measurement_screen`; False: only non-finite channels are rejected).

    Returns
    -------
    Controller

    Examples
    --------
    >>> ctrl = make_controller("offset_free", preset="paper")
    >>> ctrl.estimator.input_disturbance.shape
    (3,)
    """
    if kind == "lqr":
        from lbmpc.mpc.lqr import LQRController

        unknown = set(options) - {"multiplier", "robust_estimator"}
        if unknown:
            raise TypeError(f"unknown options for kind='lqr': {sorted(unknown)}")
        mult = float(options.get("multiplier", MULT_PREDICTION))
        model = nominal_model()
        K, _ = dlqr_paper(model.A, model.B, Q, mult * R)
        screen = measurement_screen() if options.get("robust_estimator", True) else None
        return LQRController(model, steady_state(), K, observer_gain_quadrotor(), U_LOWER, U_UPPER,
                             screen=screen, channel_names=OUTPUT_NAMES)
    if kind in MPC_KINDS:
        from lbmpc.quadrotor.controllers import make_quadrotor_controller

        return make_quadrotor_controller(kind=kind, **options)
    raise ValueError(f"kind must be one of 'lbmpc', 'linear', 'offset_free', 'lqr', got {kind!r}")


#: Presets of :func:`make_quadrotor_controller`: which safety features are on.
QUADROTOR_PRESETS: dict[str, dict[str, bool]] = {
    # The project's defaults: robust measurements, offset-free thrust, recovery, tilt limit.
    "safe": {"robust_estimator": True, "offset_free": True, "recovery": True,
             "tilt_limit": True, "braking_limits": True},
    # The paper's formulation: no gate beyond the default one, no disturbance estimate,
    # the feedback fallback, the full tilt range.
    "paper": {"robust_estimator": False, "offset_free": False, "recovery": False,
              "tilt_limit": False, "braking_limits": False},
}


@dataclass(frozen=True)
class OptionSpec:
    """How a field of :class:`ControllerOptions` appears on the command line.

    Attributes
    ----------
    help : str
        One line for ``--help`` (the default is added to it).
    choices : tuple of str or callable, optional
        Allowed values, or a function returning them (the installed QP backends).
    flag : bool
        Whether the CLI has a ``--name`` flag for it (dict-valued options are TOML only).
    lbmpc_only : bool
        Whether only LBMPC takes it on the CLI (linear MPC is LBMPC with learning off).
    """

    help: str
    choices: tuple[str, ...] | Callable[[], tuple[str, ...]] | None = None
    flag: bool = True
    lbmpc_only: bool = False

    def allowed(self) -> tuple[str, ...] | None:
        """The allowed values (None: any value of the field's type)."""
        return self.choices() if callable(self.choices) else self.choices


def _spec(help_: str, **kw: Any) -> dict[str, OptionSpec]:
    return {"spec": OptionSpec(help_, **kw)}


def _solvers() -> tuple[str, ...]:
    from lbmpc.solvers import available_solvers

    return available_solvers()


#: The five safety options a preset sets (None in :class:`ControllerOptions`: the preset's).
SAFETY_OPTIONS: tuple[str, ...] = ("robust_estimator", "offset_free", "recovery", "tilt_limit",
                                   "braking_limits")


@dataclass(frozen=True)
class ControllerOptions:
    """The options of the quadrotor's LBMPC and linear MPC, typed and checked.

    The one list of them: :func:`make_quadrotor_controller` takes them, the CLI's
    controller flags (``--horizon``, ``--no-tilt-limit``, ...) and the TOML
    ``[controller]`` keys and their types are made from these fields (see
    :meth:`specs`). Each is checked on construction; a bad value raises ValueError or
    TypeError naming the option.

    Parameters
    ----------
    horizon : int
        N (default :data:`lbmpc.quadrotor.HORIZON` = 15).
    solver : str
        QP backend (default DAQP).
    terminal_set : {"outer", "exact"}
        ω of eq. (11) (``"outer"``) or the exact Ω (``"exact"``, per-axis computation);
        the earlier spellings ``"omega"`` and ``"Omega"`` are accepted. Ω is empty at
        the full D (it exists for ``disturbance_scale`` up to about 0.285, see
        ``lbmpc sets``): then :class:`TerminalSetError` is raised after one LP, before
        the recursion, naming the largest ``disturbance_scale`` that works.
    tightening : {"first_step", "tube"}
    qp_path : {"auto", "riccati", "per_group", "full"}
        How the QP is solved (:class:`lbmpc.mpc.controller.LBMPCController`'s
        ``qp_path``); ``"auto"`` (default) takes the Riccati path with the default solver.
    upsilon_scale : float
        Multiplies Υ of the dual EKF (mis-learning experiment: ≫ 1).
    learning : bool, optional
        Learning on/off (default: on for ``"lbmpc"``, off for ``"linear"``).
    qp_form : {"qp", "lsq"}
    target : {"learned", "paper", "nominal"}
    theta_weight : float
        ε of the θ regulariser.
    disturbance_scale : float
        Multiplies the box D of the facts (1.0). With the full D the exact Ω of the
        quadrotor is empty and the tube tightening ``U ⊖ K R_i`` is empty from i = 6
        on (paper IV-B, IV-C: the reason for ω and the first-step tightening); a
        smaller D makes both options usable.
    solver_settings : dict, optional
    estimator_options : dict, optional
        Extra keyword arguments for :func:`lbmpc.quadrotor.learning.quadrotor_ekf_tuning`
        (e.g. ``delta``).
    disturbance_model : {"full", "inputs", "thrust", "frozen"}
        The disturbance model of the ``"offset_free"`` kind (the other kinds ignore it):
        ``"full"`` (default) d on the three inputs and biases on the two tilt channels,
        n_d = 5 = the measured outputs, offset-free for any constant disturbance;
        ``"inputs"`` d on the three inputs only (n_d = 3 = the tracked outputs; removes
        thrust and attitude-trim offsets, not a steady horizontal force); ``"thrust"``
        the thrust only; ``"frozen"`` the full structure with a zero disturbance gain
        (d̂ = 0: the same commands as linear MPC). See
        :func:`lbmpc.quadrotor.learning.offset_free_gains`.
    preset : {"safe", "paper"}
        Defaults of the five safety options below: all on (``"safe"``, the default) or
        all off (``"paper"``: the paper's formulation, as the reproduction runs it).
    robust_estimator : bool, optional
        The dual EKF screens the measurements with the motion-capture noise
        (:func:`lbmpc.quadrotor.measurement_screen`: per-channel 5σ gate, stale frames,
        implausible values, re-initialisation); off: the default
        :class:`~lbmpc.learning.dual_ekf.MeasurementScreen` (a 5σ gate on the EKF's Ξ, ~0.5 m).
    offset_free : bool, optional
        Estimate an additive thrust disturbance (:func:`lbmpc.quadrotor.thrust_disturbance`)
        and plan on the effective thrust: a steady vertical error the β bounds cannot
        learn (a thrust loss, a mass change) is removed, for LBMPC and linear MPC alike.
        For LBMPC the two vertical parameters β7 and β12 are then not learned (the
        disturbance estimate takes their place; learned together they drift against it).
        Not used by the ``"offset_free"`` kind, whose estimate is ``disturbance_model``.
    recovery : bool, optional
        Recovery QP when the QP is infeasible (see :class:`LBMPCController`), with the
        height's rows weighted 10× the others.
    tilt_limit : bool, optional
        Limit pitch and roll commands when the thrust margin is short
        (:class:`lbmpc.quadrotor.TiltLimit`).
    braking_limits : bool, optional
        The safe state and input sets (:func:`lbmpc.quadrotor.state_set`,
        :func:`lbmpc.quadrotor.input_set`): the speed toward each wall limited by the
        distance to it at the end of every plan, so that the vehicle can stop inside X;
        the speeds, tilt, attitude rate and thrust command limited to where the nominal
        model's one-step error stays inside D (measured with ``lbmpc check-model``).

    Examples
    --------
    >>> opts = ControllerOptions(horizon=20, preset="paper")
    >>> opts.horizon, opts.safety()["tilt_limit"]
    (20, False)
    >>> opts.replace(tilt_limit=True).safety()["tilt_limit"]
    True
    >>> ControllerOptions(terminal_set="omega").terminal_set  # an earlier spelling
    'outer'
    """

    horizon: int = field(default=HORIZON, metadata=_spec("MPC horizon N"))
    solver: str = field(default=DEFAULT_SOLVER, metadata=_spec(
        "QP solver backend, one of the installed ones (pip install -e \".[solvers]\" adds "
        "quadprog, osqp and clarabel)", choices=_solvers))
    terminal_set: str = field(default="outer", metadata=_spec(
        "terminal set: outer, the outer approximation ω of eq. 11, or exact, the maximal "
        "invariant set Ω, which is empty at the full D: it needs --disturbance-scale 0.28 or "
        "less. TOML: terminal_set = \"outer\" (the earlier \"omega\" and \"Omega\" are read as "
        "outer and exact)", choices=TERMINAL_SETS))
    qp_path: str = field(default="auto", metadata=_spec(
        "how the QP is solved: auto (the Riccati path, O(N) per step, with the default "
        "solver), riccati, per_group (DAQP on each axis's condensed QP) or full (the whole "
        "condensed QP through --solver)", choices=QP_PATHS))
    tightening: str = field(default="first_step", metadata=_spec(
        "constraint tightening: the paper's first step (eq. 15) or the tubes of the original "
        "LBMPC", choices=TIGHTENINGS))
    qp_form: str = field(default="qp", metadata=_spec(
        "QP (29) or least-squares (27) form", choices=QP_FORMS))
    target: str = field(default="learned", metadata=_spec(
        "steady-state target", choices=TARGETS))
    theta_weight: float = field(default=1e-3, metadata=_spec("weight ε of the θ regulariser"))
    disturbance_scale: float = field(default=1.0, metadata=_spec(
        "multiplier of the disturbance box D"))
    preset: str = field(default="safe", metadata=_spec(
        "safety features all on (safe) or off (paper); the paper's experiments (step, "
        "mislearning, ground-effect, hover, report) fly paper unless told",
        choices=tuple(QUADROTOR_PRESETS)))
    robust_estimator: bool | None = field(default=None, metadata=_spec(
        "screen the measurements (per-channel gate, stale and implausible values)"))
    offset_free: bool | None = field(default=None, metadata=_spec(
        "estimate a thrust disturbance (offset-free height)"))
    recovery: bool | None = field(default=None, metadata=_spec(
        "recovery QP when the QP is infeasible"))
    tilt_limit: bool | None = field(default=None, metadata=_spec(
        "limit the tilt when the thrust margin is short"))
    braking_limits: bool | None = field(default=None, metadata=_spec(
        "the safe X and U, speed caps and stopping limits at the end of every plan"))
    upsilon_scale: float = field(default=1.0, metadata=_spec(
        "multiplier of the dual EKF's Υ (mislearning: 1e4); TOML: [controller.lbmpc] "
        "upsilon_scale", lbmpc_only=True))
    learning: bool | None = field(default=None, metadata=_spec(
        "learning on or off (default: on for LBMPC, off for linear MPC)", flag=False))
    solver_settings: dict[str, Any] | None = field(default=None, metadata=_spec(
        "settings passed to the QP backend", flag=False))
    estimator_options: dict[str, Any] | None = field(default=None, metadata=_spec(
        "extra arguments of the quadrotor EKF tuning (e.g. delta)", flag=False))
    disturbance_model: str = field(default="full", metadata=_spec(
        "disturbance model of the offset_free kind: full (pitch, roll, thrust inputs and "
        "the two tilt biases, n_d = 5 outputs), inputs (the three inputs), thrust, or "
        "frozen (zero disturbance gain: linear MPC's commands)", choices=DISTURBANCE_MODELS))

    def __post_init__(self) -> None:
        hints = typing.get_type_hints(type(self))
        for f in fields(self):
            value = getattr(self, f.name)
            kind = _base_type(hints[f.name])
            if value is None and kind is not int and f.default is None:
                continue
            if kind is bool:
                if not isinstance(value, bool | np.bool_):
                    raise TypeError(f"{f.name} must be True, False or None, got {value!r}")
                object.__setattr__(self, f.name, bool(value))
            elif kind is int:
                if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
                    raise ValueError(f"{f.name} must be an integer >= 1, got {value!r}")
                object.__setattr__(self, f.name, int(value))
            elif kind is float:
                if isinstance(value, bool) or not isinstance(value, int | float | np.floating):
                    raise TypeError(f"{f.name} must be a number, got {value!r}")
                object.__setattr__(self, f.name, check_positive(float(value), f.name))
            elif kind is str:
                if f.name == "terminal_set":
                    value = terminal_set_name(value)  # the earlier spellings map to the new
                    object.__setattr__(self, f.name, value)
                allowed = f.metadata["spec"].allowed()
                if f.name == "solver" and (not isinstance(value, str) or value not in (allowed or ())):
                    raise ValueError(f"solver: unknown QP backend {value!r}; installed: "
                                     f"{', '.join(allowed or ())} (pip install -e \".[solvers]\" "
                                     "adds quadprog, osqp and clarabel)")
                if not isinstance(value, str) or (allowed is not None and value not in allowed):
                    raise ValueError(f"{f.name} must be one of "
                                     f"{', '.join(repr(a) for a in allowed or ())}, got {value!r}")
            elif kind is dict and not isinstance(value, Mapping):
                raise TypeError(f"{f.name} must be a mapping or None, got {value!r}")

    @classmethod
    def specs(cls) -> list[tuple[str, type, Any, OptionSpec]]:
        """``(name, type, default, spec)`` of each option, in order (``type`` without None)."""
        hints = typing.get_type_hints(cls)
        return [(f.name, _base_type(hints[f.name]), f.default, f.metadata["spec"])
                for f in fields(cls)]

    def replace(self, **changes: Any) -> ControllerOptions:
        """A copy with ``changes`` (checked); unknown names are a TypeError naming them."""
        unknown = sorted(set(changes) - {f.name for f in fields(self)})
        if unknown:
            raise TypeError(f"unknown controller option(s) {', '.join(unknown)}; allowed: "
                            f"{', '.join(f.name for f in fields(self))}")
        return dataclasses.replace(self, **changes)

    def safety(self) -> dict[str, bool]:
        """The five safety options: the preset's, with the ones given here."""
        chosen = dict(QUADROTOR_PRESETS[self.preset])
        for name in SAFETY_OPTIONS:
            value = getattr(self, name)
            if value is not None:
                chosen[name] = value
        return chosen


def _base_type(annotation: Any) -> type:
    """``int`` of ``int``, ``bool`` of ``bool | None``, ``dict`` of ``dict[str, Any] | None``."""
    args = [a for a in typing.get_args(annotation) if a is not type(None)]
    base = args[0] if typing.get_origin(annotation) in (typing.Union, types.UnionType) else annotation
    origin = typing.get_origin(base)
    return origin if origin is not None else base


def make_quadrotor_controller(
    kind: str = "lbmpc",
    options: ControllerOptions | None = None,
    *,
    estimator: Estimator | None = None,
    **overrides: Any,
) -> LBMPCController:
    """A ready LBMPC, linear MPC or offset-free MPC for the quadrotor of ``docs/quadrotor-numbers.md``.

    Every option is a field of :class:`ControllerOptions` (which documents them and from
    which the CLI flags and the TOML ``[controller]`` keys are made); ``options`` gives
    them all at once and ``overrides`` (keyword arguments named like the fields) change
    some of them.

    Parameters
    ----------
    kind : {"lbmpc", "linear", "offset_free"}
        ``"linear"`` is the paper's baseline: the same controller with the oracle off
        (F = H = z = 0) and the estimator's learning disabled. ``"offset_free"`` is linear
        MPC (no learning) with a disturbance model and its estimate (Notes).
    options : ControllerOptions, optional
        The options (default ``ControllerOptions()``).
    estimator : Estimator, optional
        Use this estimator instead of the quadrotor dual EKF.
    **overrides
        Fields of :class:`ControllerOptions` to change, e.g. ``horizon=20``.

    Returns
    -------
    LBMPCController

    Notes
    -----
    *Offset-free MPC* (Pannocchia & Rawlings 2003; Maeder, Borrelli & Morari 2009). The
    estimator's model is ``x⁺ = A x + B (u + d) + k``, ``y = C x + C_b b`` with constant
    d (one per input: an attitude trim, a thrust loss or mass change) and, for
    ``disturbance_model="full"``, constant biases b on the two tilt measurements. A
    steady horizontal force (wind) needs a steady tilt that the nominal model says
    accelerates the vehicle: it is explained as a tilt bias plus the pitch or roll
    disturbance that cancels the command holding it. n_d = 5 = p (the measured outputs)
    and ``rank [[A − I, B_d], [C, C_b]] = n + n_d``
    (:func:`lbmpc.quadrotor.learning.offset_free_detectability`), so at any steady
    state of the loop the estimator's output error is zero and the tracked outputs
    (x1, x2, x3, no bias) reach the set point. The controller is the same QP as linear
    MPC, planned on the effective input ``u + d̂`` (the input box moves with d̂; the
    target is the nominal one). Everything else (horizon, weights, sets, tightening,
    terminal set, preset) is the same as for ``"linear"``.

    Examples
    --------
    >>> ctrl = make_quadrotor_controller("offset_free", preset="paper", disturbance_model="inputs")
    >>> ctrl.estimator.disturbance_model.inputs
    (0, 1, 2)
    """
    from lbmpc import invariant
    from lbmpc import quadrotor as quad
    from lbmpc.quadrotor.learning import quadrotor_oracle

    if kind not in MPC_KINDS:
        raise ValueError(f"kind must be 'lbmpc', 'linear' or 'offset_free', got {kind!r}")
    if options is not None and not isinstance(options, ControllerOptions):
        raise TypeError(f"options must be a ControllerOptions, got {type(options).__name__}")
    opts = (options or ControllerOptions()).replace(**overrides)
    terminal = opts.terminal_set
    chosen = opts.safety()
    N = opts.horizon
    learn = (kind == "lbmpc") if opts.learning is None else bool(opts.learning)
    if kind == "offset_free" and learn:
        raise ValueError("learning must be off (None or False) for kind='offset_free': it is "
                         "linear MPC with a disturbance estimate")
    upsilon_scale, disturbance_scale = opts.upsilon_scale, opts.disturbance_scale
    tightening, theta_weight = opts.tightening, opts.theta_weight
    model = quad.nominal_model()
    steady = quad.steady_state()
    g = quad.gains()
    X = quad.state_set(braking=chosen["braking_limits"])
    U = quad.input_set(safe=chosen["braking_limits"])
    S = quad.stopping_set() if chosen["braking_limits"] else None
    D = Box.symmetric(check_positive(disturbance_scale, "disturbance_scale") * quad.D_BOUND)
    T: str | Polytope = terminal
    if terminal == "exact":
        scale = float(disturbance_scale)
        # One LP first: Ω ≠ ∅ exactly when the tightened steady-state set is not empty.
        if not invariant.steady_state_feasible(model, g.K_bar, X, U, D, steady):
            max_scale = scale * largest_exact_scale(model, g.K_bar, X, U, D, steady)
            raise exact_terminal_error("empty", scale, max_scale, "of the quadrotor")
        res = invariant.maximal_invariant_set_decoupled(
            model, g.K_bar, X, U, D, steady, states=quad.AXES,
            inputs=[[i] for i in quad.AXIS_INPUTS], thetas=[[0], [1], [2]],
        )
        if not res.converged or res.is_empty:
            raise exact_terminal_error(res.status.value, scale, None, "of the quadrotor")
        T = res.polytope
    params = lbmpc_parameters(
        model, steady, Q=quad.Q, R=quad.MULT_PREDICTION * quad.R, X=X, U=U, D=D, horizon=N,
        K=g.K, P=g.P, K_bar=g.K_bar, terminal_set=T, tightening=tightening,
        theta_weight=theta_weight, viability=S,
        viability_from=max(1, N - quad.STOPPING_LAST_STAGES + 1) if S is not None else None,
    )
    if isinstance(T, Polytope):
        object.__setattr__(params, "terminal_name", "Omega")
    # Linear MPC is the same controller with β frozen at 0 (F = H = z = 0): the oracle
    # stays attached so the estimator and the info are the same for both kinds.
    oracle = quadrotor_oracle()
    if estimator is None:
        from lbmpc.learning.dual_ekf import DualEKF, EKFTuning
        from lbmpc.quadrotor.learning import quadrotor_ekf_tuning

        base = quadrotor_ekf_tuning(oracle, **(opts.estimator_options or {}))
        P3_0, Ups = np.array(base.P3_0), upsilon_scale * np.array(base.Upsilon)
        if chosen["offset_free"]:
            # β7 (thrust gain) and β12 (vertical offset) explain a hover offset exactly
            # as the thrust disturbance d does; learned together they drift against each
            # other along the unobservable direction (β7 to its bound, d the opposite).
            # The disturbance estimate takes over the vertical axis: zero prior variance
            # and random walk freeze them at 0 (lbmpc.learning.dual_ekf.DualEKF notes).
            for i in (quad.BETA_THRUST, quad.BETA_VERTICAL_OFFSET):
                P3_0[i, :] = P3_0[:, i] = 0.0
                Ups[i, :] = Ups[:, i] = 0.0
        tuning = EKFTuning(Xi=base.Xi, P2_0=base.P2_0, P3_0=P3_0, Upsilon=Ups,
                           delta=base.delta)
        if kind == "offset_free":
            estimator = _offset_free_estimator(model, oracle, tuning, opts.disturbance_model,
                                               chosen["robust_estimator"])
        else:
            estimator = DualEKF(
                model, oracle, quad.observer_gain_quadrotor(offset_free=chosen["offset_free"]),
                tuning, learning=learn,
                screen=quad.measurement_screen() if chosen["robust_estimator"] else None,
                disturbance=quad.thrust_disturbance() if chosen["offset_free"] else None,
                channel_names=quad.OUTPUT_NAMES)
    elif hasattr(estimator, "learning"):
        estimator.learning = learn
    priority = np.ones(model.n_states)
    priority[8:10] = 10.0  # height first (the ground, the ceiling)
    return LBMPCController(
        params, estimator, oracle, solver=opts.solver, qp_form=opts.qp_form, target=opts.target,
        solver_settings=opts.solver_settings,
        input_limits=quad.TiltLimit() if chosen["tilt_limit"] else None,
        recovery=chosen["recovery"], recovery_priority=priority, qp_path=opts.qp_path,
    )


def _offset_free_estimator(model: Any, oracle: Any, tuning: Any, disturbance_model: str,
                           robust: bool) -> Any:
    """The estimator of the ``"offset_free"`` kind: a dual EKF with learning off, the input
    disturbances of ``disturbance_model`` and (``"full"``) the tilt biases."""
    from lbmpc.learning.dual_ekf import DualEKF
    from lbmpc.quadrotor import learning as ql

    K_hat, L_b = ql.offset_free_gains(disturbance_model)
    kwargs: dict[str, Any] = {
        "learning": False, "screen": measurement_screen() if robust else None,
        "disturbance": ql.offset_free_disturbance(disturbance_model),
        "channel_names": OUTPUT_NAMES,
    }
    if L_b.shape[0]:
        return ql.OffsetFreeEKF(model, oracle, K_hat, tuning, bias_gain=L_b,
                                bias_channels=(1, 3), bias_bound=ql.TILT_BIAS_BOUND, **kwargs)
    return DualEKF(model, oracle, K_hat, tuning, **kwargs)

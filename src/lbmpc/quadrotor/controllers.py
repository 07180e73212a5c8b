"""Ready controllers for the quadrotor: LBMPC and linear MPC with the paper's numbers and
the project's safety presets, the clipped LQR, and the tilt limit.

Built on the generic :class:`lbmpc.mpc.controller.LBMPCController`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from lbmpc._validation import FloatArray, check_positive
from lbmpc.model import dlqr_paper
from lbmpc.mpc.controller import (
    DEFAULT_SOLVER,
    Estimator,
    LBMPCController,
    exact_terminal_error,
    largest_exact_scale,
    lbmpc_parameters,
    terminal_set_name,
)
from lbmpc.quadrotor.learning import measurement_screen, observer_gain_quadrotor
from lbmpc.quadrotor.vehicle import (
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

__all__ = ["QUADROTOR_PRESETS", "TiltLimit", "make_controller", "make_quadrotor_controller"]


@dataclass(frozen=True)
class TiltLimit:
    """Limit the pitch and roll commands when the thrust margin is short (an InputLimits).

    Tilting by φ1, φ2 leaves ``T cos φ1 cos φ2`` of the thrust T for the height. The
    nominal model does not know this, so the command limit is chosen such that at full
    thrust the vertical component still exceeds the (estimated) hover thrust by
    ``reserve``: ``18 cos²φ ≥ (1 + reserve)·hover`` with the hover command estimated as
    ``HOVER_THRUST − d̂`` (the offset-free thrust disturbance), both axes at the limit.
    The attitude loop reaches at most ``tilt_per_command`` times the command (DC gain
    0.5, about 20 % overshoot, 0.71 on a full reversal). Never below ``min_command``.

    Parameters
    ----------
    reserve : float
        Fraction of the hover thrust kept for the height at full tilt (default 0.05).
    tilt_per_command : float
        Largest tilt per unit of command (default 0.71).
    min_command : float
        Smallest command limit [rad] (default 5°).
    """

    reserve: float = 0.05
    tilt_per_command: float = 0.71
    min_command: float = float(np.deg2rad(5.0))

    def __call__(self, x_hat: FloatArray, input_disturbance: FloatArray
                 ) -> tuple[FloatArray, FloatArray]:
        # Scalars and math: this runs in every control period.
        hover = max(HOVER_THRUST - float(input_disturbance[2]), 1e-9)
        ratio = (1.0 + self.reserve) * hover / _THRUST_MAX
        cmax = _ANGLE_CMD_MAX
        if ratio < 1.0:
            tilt = math.acos(math.sqrt(ratio))
            cmax = min(cmax, max(tilt / self.tilt_per_command, self.min_command))
        else:
            cmax = self.min_command
        return (np.array((-cmax, -cmax, -math.inf)), np.array((cmax, cmax, math.inf)))


_THRUST_MAX = float(U_UPPER[2])
_ANGLE_CMD_MAX = float(U_UPPER[0])


def make_controller(kind: str = "lbmpc", **options: Any) -> Any:
    """A ready controller for the quadrotor of the facts.

    Parameters
    ----------
    kind : {"lbmpc", "linear", "lqr"}
        ``"lbmpc"``: the paper's learning-based MPC; ``"linear"``: the same MPC with
        learning disabled (F = H = z = 0), the paper's baseline; ``"lqr"``: clipped LQR
        ``u = u_s + K(x̂ − x_s)`` with the Luenberger observer (no constraints handled).
    **options
        For ``"lbmpc"`` and ``"linear"``, the options of
        :func:`lbmpc.quadrotor.controllers.make_quadrotor_controller` (``horizon``, ``solver``,
        ``terminal_set``, ``tightening``, ``upsilon_scale``, ``learning``, ...).
        ``"lqr"`` takes ``multiplier`` (of R, default 8) and ``robust_estimator``
        (default True: the observer screens the measurements with
        :func:`measurement_screen`; False: only non-finite channels are rejected).

    Returns
    -------
    Controller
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
    if kind in ("lbmpc", "linear"):
        from lbmpc.quadrotor.controllers import make_quadrotor_controller

        return make_quadrotor_controller(kind=kind, **options)
    raise ValueError(f"kind must be one of 'lbmpc', 'linear', 'lqr', got {kind!r}")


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


def make_quadrotor_controller(
    kind: str = "lbmpc",
    *,
    horizon: int | None = None,
    solver: str = DEFAULT_SOLVER,
    terminal_set: str = "outer",
    tightening: str = "first_step",
    upsilon_scale: float = 1.0,
    learning: bool | None = None,
    qp_form: str = "qp",
    target: str = "learned",
    theta_weight: float = 1e-3,
    disturbance_scale: float = 1.0,
    solver_settings: dict[str, Any] | None = None,
    estimator: Estimator | None = None,
    estimator_options: dict[str, Any] | None = None,
    preset: str = "safe",
    robust_estimator: bool | None = None,
    offset_free: bool | None = None,
    recovery: bool | None = None,
    tilt_limit: bool | None = None,
    braking_limits: bool | None = None,
) -> LBMPCController:
    """A ready LBMPC or linear MPC for the quadrotor of ``docs/quadrotor-numbers.md``.

    Parameters
    ----------
    kind : {"lbmpc", "linear"}
        ``"linear"`` is the paper's baseline: the same controller with the oracle off
        (F = H = z = 0) and the estimator's learning disabled.
    horizon : int, optional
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
    estimator : Estimator, optional
        Use this estimator instead of the quadrotor dual EKF.
    estimator_options : dict, optional
        Extra keyword arguments for :func:`lbmpc.quadrotor.learning.quadrotor_ekf_tuning`
        (e.g. ``delta``).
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

    Returns
    -------
    LBMPCController
    """
    from lbmpc import invariant
    from lbmpc import quadrotor as quad
    from lbmpc.quadrotor.learning import quadrotor_oracle

    if kind not in ("lbmpc", "linear"):
        raise ValueError(f"kind must be 'lbmpc' or 'linear', got {kind!r}")
    terminal = terminal_set_name(terminal_set)
    if preset not in QUADROTOR_PRESETS:
        raise ValueError(f"preset must be one of {tuple(QUADROTOR_PRESETS)}, got {preset!r}")
    chosen = dict(QUADROTOR_PRESETS[preset])
    for name, value in (("robust_estimator", robust_estimator), ("offset_free", offset_free),
                        ("recovery", recovery), ("tilt_limit", tilt_limit),
                        ("braking_limits", braking_limits)):
        if value is not None:
            chosen[name] = bool(value)
    N = quad.HORIZON if horizon is None else int(horizon)
    learn = (kind == "lbmpc") if learning is None else bool(learning)
    check_positive(upsilon_scale, "upsilon_scale")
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

        base = quadrotor_ekf_tuning(oracle, **(estimator_options or {}))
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
        params, estimator, oracle, solver=solver, qp_form=qp_form, target=target,
        solver_settings=solver_settings,
        input_limits=quad.TiltLimit() if chosen["tilt_limit"] else None,
        recovery=chosen["recovery"], recovery_priority=priority,
    )

"""The controller interface and the first controller: LQR with a Luenberger observer.

Every controller in lbmpc (LQR here, linear MPC and LBMPC in :mod:`lbmpc.mpc.controller`)
follows the same protocol:

>>> ctrl.reset(y0)                   # doctest: +SKIP
>>> u = ctrl.step(y, setpoint)       # doctest: +SKIP
>>> ctrl.last                        # info of the last step  # doctest: +SKIP

with ``y`` the measurement, ``setpoint`` the desired output (for the quadrotor the
position ``(x1, x2, x3)`` in metres) and ``u`` the command. What a controller needs of
its estimator is :class:`lbmpc.learning.observer.Estimator`; gains are in the paper's sign,
``u = K x`` (:func:`lbmpc.model.dlqr_paper`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike

from lbmpc._validation import FloatArray, as_matrix, as_vector, check_stabilizing
from lbmpc.learning.observer import LuenbergerObserver
from lbmpc.model import LinearAffineModel, SteadyState

__all__ = ["Controller", "LQRController", "StepInfo", "initial_estimate"]


@runtime_checkable
class Controller(Protocol):
    """What the closed-loop runner needs of a controller: ``reset``, ``step`` and ``last``.

    :class:`LQRController`, :class:`lbmpc.mpc.controller.LBMPCController` and any object
    with these three members fit (``isinstance(obj, Controller)``).

    Examples
    --------
    >>> import numpy as np
    >>> class Proportional:  # u = 2 (setpoint - y)
    ...     last = None
    ...     def reset(self, y0): pass
    ...     def step(self, y, setpoint):
    ...         return 2.0 * (np.asarray(setpoint) - np.asarray(y))
    >>> isinstance(Proportional(), Controller), isinstance(object(), Controller)
    (True, False)
    """

    def reset(self, y0: ArrayLike) -> None:
        """Initialise the internal estimate from the first measurement."""

    def step(self, y: ArrayLike, setpoint: ArrayLike) -> FloatArray:
        """Return the command for measurement ``y`` and set point ``setpoint``."""
        ...

    @property
    def last(self) -> Any:
        """Info of the last step (a dataclass with at least ``status`` and ``x_hat``)."""
        ...


@dataclass
class StepInfo:
    """Info of one LQR step.

    Attributes
    ----------
    status : str
        ``"ok"``, or ``"clipped"`` when the command was saturated to U.
    x_hat : ndarray
        The state estimate the command was computed from.
    u : ndarray
        The command sent.
    t_estimate, t_control : float
        Seconds spent in the estimator update and in computing the command.
    """

    status: str
    x_hat: FloatArray
    u: FloatArray
    t_estimate: float = 0.0
    t_control: float = 0.0
    extra: dict[str, Any] = field(default_factory=dict)


def initial_estimate(model: LinearAffineModel, y0: FloatArray) -> FloatArray:
    """Least-norm state consistent with ``y0 = C x`` (unmeasured states start at zero)."""
    return np.asarray(np.linalg.pinv(model.C) @ y0)


class LQRController:
    """``u = u_s + K (x̂ − x_s)`` clipped to the input box, with a Luenberger observer.

    The set point is mapped to ``(x_s, u_s)`` through the steady-state
    parametrisation of eq. (6) with ``θ = setpoint``.

    Parameters
    ----------
    model : LinearAffineModel
        Nominal model used by the observer and for the steady state.
    steady : SteadyState
        Steady-state parametrisation; ``θ`` is the set point.
    K : array_like, shape (m, n)
        State feedback gain (``u = K x`` convention: :func:`lbmpc.model.dlqr_paper`, or
        minus the gain of :func:`lbmpc.model.dlqr` / ``control.dlqr``).
    observer_gain : array_like, shape (n, p)
        Luenberger gain K̂.
    u_lower, u_upper : array_like, shape (m,)
        Input box U.
    screen : MeasurementScreen, optional
        Measurement screening of the observer (:class:`LuenbergerObserver`).
    channel_names : sequence of str, optional
        Names of the measured channels for messages.

    Notes
    -----
    A :meth:`step` before :meth:`reset` resets from its measurement first (as LBMPC
    does); if that measurement has a non-finite channel it is a RuntimeError.

    Examples
    --------
    A double integrator held at a position set point, the command clipped to ±1:

    >>> from lbmpc.model import LinearAffineModel, dlqr_paper, steady_state_parametrization
    >>> from lbmpc.learning.observer import observer_gain
    >>> model = LinearAffineModel([[1.0, 0.05], [0.0, 1.0]], [[0.00125], [0.05]], [[1.0, 0.0]])
    >>> K, _ = dlqr_paper(model.A, model.B, np.eye(2), np.eye(1))
    >>> ctrl = LQRController(model, steady_state_parametrization(model, [0]), K,
    ...                      observer_gain(model.A, model.C, [0.5, 0.6]), [-1.0], [1.0])
    >>> ctrl.reset([0.0])
    >>> ctrl.step([0.0], [5.0]), ctrl.last.status  # far from the set point: saturated
    (array([1.]), 'clipped')
    """

    def __init__(
        self,
        model: LinearAffineModel,
        steady: SteadyState,
        K: ArrayLike,
        observer_gain: ArrayLike,
        u_lower: ArrayLike,
        u_upper: ArrayLike,
        *,
        screen: Any = None,
        channel_names: Sequence[str] | None = None,
    ) -> None:
        n, m = model.n_states, model.n_inputs
        self.model = model
        self.steady = steady
        self.K = as_matrix(K, "K", m, n, copy=True)
        check_stabilizing(model.A, model.B, self.K, "K")
        self.u_lower = as_vector(u_lower, "u_lower", m, finite=False, copy=True)
        self.u_upper = as_vector(u_upper, "u_upper", m, finite=False, copy=True)
        if np.any(self.u_lower > self.u_upper):
            raise ValueError("u_lower must be <= u_upper elementwise")
        self.observer = LuenbergerObserver(model, observer_gain, screen=screen,
                                           channel_names=channel_names)
        self._last: StepInfo | None = None
        self._needs_reset = True

    @property
    def last(self) -> StepInfo | None:
        """Info of the last step, or ``None`` before the first."""
        return self._last

    def reset(self, y0: ArrayLike) -> None:
        """Initialise the estimate from the first measurement ``y0``."""
        y = as_vector(y0, "y0", self.model.n_outputs)
        self.observer.reset(initial_estimate(self.model, y))
        self._last = None
        self._needs_reset = False

    def step(self, y: ArrayLike, setpoint: ArrayLike) -> FloatArray:
        """Command for measurement ``y`` and set point ``setpoint`` (θ of eq. 6)."""
        yv = as_vector(y, "y", self.model.n_outputs, finite=False)
        theta = as_vector(setpoint, "setpoint", self.steady.n_theta)
        if self._needs_reset:
            if not np.all(np.isfinite(yv)):
                raise RuntimeError("step() was called before reset() and its measurement is "
                                   "not finite: call reset(y0) with a finite measurement first")
            self.reset(yv)
        t0 = time.perf_counter()
        x_hat = self.observer.x_hat.copy()
        u_raw = self.steady.u_s(theta) + self.K @ (x_hat - self.steady.x_s(theta))
        u = np.clip(u_raw, self.u_lower, self.u_upper)
        t1 = time.perf_counter()
        # The observer's prediction for the next step uses the command just chosen.
        self.observer.update(yv, u)
        t2 = time.perf_counter()
        status = "clipped" if np.any(u != u_raw) else "ok"
        extra: dict[str, Any] = {}
        message = self.observer.last_message
        if message:
            extra["message"] = message
            if self.observer.last_status.count("accepted") < len(yv):
                status = "measurement_rejected"
        self._last = StepInfo(status, x_hat, u.copy(), t_estimate=t2 - t1, t_control=t1 - t0,
                              extra=extra)
        return u

"""State-dependent input limits the controller evaluates inside its compiled step.

An :class:`~lbmpc.mpc.controller.InputLimits` is any callable ``(x̂, d̂) → (lower,
upper)``; a Python one is called every step. :class:`ThrustTiltLimit` is the law of a
vehicle that tilts its thrust to move (multirotors, thrust-vectored rockets): its
arithmetic is also a compiled function (:func:`lbmpc.mpc._step_kernel.thrust_tilt_bounds`),
so a controller with it keeps its step in one compiled call.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from lbmpc._validation import FloatArray

__all__ = ["ThrustTiltLimit"]


@dataclass(frozen=True)
class ThrustTiltLimit:
    """Limit the tilt commands so that full thrust still holds the height (an InputLimits).

    Tilting by φ leaves ``T cos² φ`` of the thrust ``T`` for the height when both tilt axes
    are at their limit. With the hover command estimated as ``hover_command − d̂[thrust]``
    (``d̂`` the input disturbance estimate), the tilt limit keeps
    ``thrust_max · cos² φ ≥ (1 + reserve) · hover``; the command limit is that tilt over
    ``tilt_per_command`` (the attitude loop's largest tilt per unit of command), never
    above ``command_max`` nor below ``min_command``; the other inputs are not limited::

        ratio = (1 + reserve) · max(hover_command − d̂[thrust_input], 1e-9) / thrust_max
        c = min(command_max, max(acos(√ratio) / tilt_per_command, min_command))  (ratio < 1)
        c = min_command                                                            (else)
        lower[tilt_inputs] = −c, upper[tilt_inputs] = c, ±inf elsewhere

    Parameters
    ----------
    reserve : float
        Fraction of the hover thrust kept for the height at full tilt (≥ 0).
    tilt_per_command : float
        Largest tilt per unit of tilt command (> 0).
    min_command : float
        Smallest tilt command limit [rad] (≥ 0).
    thrust_input : int
        Index of the thrust command in u.
    tilt_inputs : tuple of int
        Indices of the tilt commands in u.
    hover_command : float
        The thrust command that holds the height with no disturbance [units of u].
    thrust_max : float
        The largest thrust command [units of u].
    command_max : float
        The tilt commands' own limit [rad].

    Examples
    --------
    >>> import numpy as np
    >>> lim = ThrustTiltLimit(thrust_input=2, tilt_inputs=(0, 1), hover_command=9.0,
    ...                       thrust_max=18.0, command_max=0.35, reserve=0.05,
    ...                       tilt_per_command=0.71, min_command=0.087)
    >>> lo, hi = lim(np.zeros(10), np.zeros(3))
    >>> hi.round(4).tolist(), lo.tolist()[2]
    ([0.35, 0.35, inf], -inf)
    >>> heavier = np.array([0.0, 0.0, -8.0])  # d̂ < 0: more thrust to hover, less tilt
    >>> round(lim.command_limit(heavier), 4), lim.command_limit(np.array([0.0, 0.0, -8.5]))
    (0.1288, 0.087)
    """

    # The margins first: the quadrotor's TiltLimit(reserve, tilt_per_command, min_command)
    # keeps its positional order.
    reserve: float
    tilt_per_command: float
    min_command: float
    thrust_input: int
    tilt_inputs: tuple[int, ...]
    hover_command: float
    thrust_max: float
    command_max: float

    def __post_init__(self) -> None:
        if isinstance(self.thrust_input, bool) or not isinstance(self.thrust_input,
                                                                 int | np.integer):
            raise TypeError(f"thrust_input must be an int, got {self.thrust_input!r}")
        tilt = tuple(self.tilt_inputs)
        if not tilt or any(isinstance(i, bool) or not isinstance(i, int | np.integer)
                           for i in tilt):
            raise TypeError(f"tilt_inputs must be a non-empty tuple of ints, got "
                            f"{self.tilt_inputs!r}")
        if min(tilt) < 0 or self.thrust_input < 0:
            raise ValueError("thrust_input and tilt_inputs must be indices of u (>= 0)")
        if self.thrust_input in tilt:
            raise ValueError(f"thrust_input {self.thrust_input} is also a tilt input")
        object.__setattr__(self, "thrust_input", int(self.thrust_input))
        object.__setattr__(self, "tilt_inputs", tuple(int(i) for i in tilt))
        for name in ("hover_command", "thrust_max", "command_max", "reserve",
                     "tilt_per_command", "min_command"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int | float | np.floating):
                raise TypeError(f"{name} must be a number, got {value!r}")
            value = float(value)
            if not math.isfinite(value):
                raise ValueError(f"{name} must be finite, got {value}")
            object.__setattr__(self, name, value)
        for name in ("thrust_max", "tilt_per_command"):
            if getattr(self, name) <= 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("reserve", "min_command", "command_max"):
            if getattr(self, name) < 0.0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")

    def n_inputs_needed(self) -> int:
        """The smallest input dimension m these indices fit in."""
        return max(self.thrust_input, *self.tilt_inputs) + 1

    def law(self) -> FloatArray:
        """The law's numbers in the order of the compiled form (thrust input, hover
        command, thrust max, command max, reserve, tilt per command, min command)."""
        return np.array([self.thrust_input, self.hover_command, self.thrust_max,
                         self.command_max, self.reserve, self.tilt_per_command,
                         self.min_command], dtype=np.float64)

    def command_limit(self, input_disturbance: FloatArray) -> float:
        """The tilt commands' limit c at the input disturbance estimate (class notes)."""
        # Scalars and math: this runs in every control period (when called from Python).
        hover = max(self.hover_command - float(input_disturbance[self.thrust_input]), 1e-9)
        ratio = (1.0 + self.reserve) * hover / self.thrust_max
        cmax = self.command_max
        if ratio < 1.0:
            tilt = math.acos(math.sqrt(ratio))
            return min(cmax, max(tilt / self.tilt_per_command, self.min_command))
        return self.min_command

    def __call__(self, x_hat: FloatArray, input_disturbance: FloatArray
                 ) -> tuple[FloatArray, FloatArray]:
        c = self.command_limit(input_disturbance)
        m = len(input_disturbance)
        lo, hi = np.full(m, -math.inf), np.full(m, math.inf)
        tilt = list(self.tilt_inputs)
        lo[tilt] = -c
        hi[tilt] = c
        return lo, hi

"""A plant made of a linear affine model plus optional unmodelled dynamics h(x, u).

Eq. (2) of the paper, ``x+ = A x + B u + k + h(x, u)``, ``y = C x + ε``: the
simplest "true system" for flying a controller on one's own linear affine model,
and the plant of the controller's unit tests.
"""

from __future__ import annotations

import copy
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from lbmpc._validation import FloatArray, as_vector, check_positive
from lbmpc.model import LinearAffineModel
from lbmpc.simulation.closed_loop import PlantStatus

__all__ = ["LinearAffinePlant"]


class LinearAffinePlant:
    """``x+ = A x + B u + k + h(x, u) + w``, ``y = C x + ε`` with seeded Gaussian noise.

    Parameters
    ----------
    model : LinearAffineModel
        The linear affine part.
    h : callable (x, u) -> ndarray (n,), optional
        Unmodelled dynamics of eq. (2); zero by default.
    measurement_std : float or array_like (p,)
        Standard deviation of ε (units of the outputs).
    process_std : float or array_like (n,)
        Standard deviation of the additive process noise w.
    state_lower, state_upper : array_like (n,), optional
        A box outside which the run ends with status ``"out_of_bounds"``.
    dt : float, optional
        Control period [s]; default ``model.dt`` (one of the two is required: the
        closed-loop runner's clock).

    Examples
    --------
    >>> from lbmpc.model import LinearAffineModel
    >>> plant = LinearAffinePlant(LinearAffineModel([[1.0]], [[0.1]], [[1.0]], dt=0.1))
    >>> plant.reset([1.0], seed=0), plant.step([2.0])
    (array([1.]), array([1.2]))
    """

    def __init__(
        self,
        model: LinearAffineModel,
        h: Callable[[FloatArray, FloatArray], ArrayLike] | None = None,
        *,
        measurement_std: float | ArrayLike = 0.0,
        process_std: float | ArrayLike = 0.0,
        state_lower: ArrayLike | None = None,
        state_upper: ArrayLike | None = None,
        dt: float | None = None,
    ) -> None:
        n, p = model.n_states, model.n_outputs
        self.model = model
        self.dt: float = (check_positive(dt, "dt") if dt is not None
                          else model.require_dt("LinearAffinePlant without dt=..."))
        self.h = h
        self.measurement_std = np.broadcast_to(
            np.asarray(measurement_std, dtype=float), (p,)
        ).copy()
        self.process_std = np.broadcast_to(np.asarray(process_std, dtype=float), (n,)).copy()
        if np.any(self.measurement_std < 0) or np.any(self.process_std < 0):
            raise ValueError("measurement_std and process_std must be >= 0")
        self.state_lower = (
            None if state_lower is None else as_vector(state_lower, "state_lower", n, finite=False)
        )
        self.state_upper = (
            None if state_upper is None else as_vector(state_upper, "state_upper", n, finite=False)
        )
        self._x = np.zeros(n)
        self._rng = np.random.default_rng()
        self._status = PlantStatus.OK

    def __copy__(self) -> LinearAffinePlant:
        """``copy.copy``: an independent plant in the same state, with a copy of the noise
        generator (stepping one neither moves the other nor advances its noise). The
        model and ``h`` are shared."""
        new = object.__new__(type(self))
        new.__dict__.update(self.__dict__)
        new._x = self._x.copy()
        new._rng = copy.deepcopy(self._rng)
        for name in ("measurement_std", "process_std", "state_lower", "state_upper"):
            value = getattr(self, name)
            setattr(new, name, None if value is None else value.copy())
        return new

    @property
    def state(self) -> FloatArray:
        """The true state (a copy)."""
        return self._x.copy()

    @property
    def done(self) -> bool:
        """True once the run has ended (status other than OK)."""
        return self._status is not PlantStatus.OK

    @property
    def status(self) -> PlantStatus:
        """OK, OUT_OF_BOUNDS or NON_FINITE."""
        return self._status

    def _measure(self) -> FloatArray:
        eps = self._rng.normal(size=self.model.n_outputs) * self.measurement_std
        return np.asarray(self.model.C @ self._x + eps)

    def reset(self, x0: ArrayLike | None = None, *, seed: int | None = None) -> FloatArray:
        """Set the state (zero by default), reseed the noise, return the first measurement."""
        n = self.model.n_states
        self._x = np.zeros(n) if x0 is None else as_vector(x0, "x0", n, copy=True)
        if seed is not None or not hasattr(self, "_seeded"):
            self._rng = np.random.default_rng(seed)
            self._seeded = True
        self._status = PlantStatus.OK
        return self._measure()

    def step(self, u: ArrayLike) -> FloatArray:
        """Apply ``u`` for one period and return the next measurement."""
        uv = as_vector(u, "u", self.model.n_inputs)
        if self.done:
            raise RuntimeError(f"the run has ended (status {self._status.value}); call reset()")
        m = self.model
        x_next = m.A @ self._x + m.B @ uv + m.k
        if self.h is not None:
            x_next = x_next + as_vector(self.h(self._x.copy(), uv), "h(x, u)", m.n_states,
                                        finite=False)
        x_next = x_next + self._rng.normal(size=m.n_states) * self.process_std
        if not np.all(np.isfinite(x_next)):
            self._status = PlantStatus.NON_FINITE
            return np.full(m.n_outputs, np.nan)
        self._x = x_next
        if (self.state_lower is not None and np.any(x_next < self.state_lower)) or (
            self.state_upper is not None and np.any(x_next > self.state_upper)
        ):
            self._status = PlantStatus.OUT_OF_BOUNDS
        return self._measure()



"""Luenberger state observer (paper eq. 19–20 with the oracle switched off)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike
from scipy.signal import place_poles

from lbmpc._validation import FloatArray, as_matrix, as_square, as_vector
from lbmpc.model import LinearAffineModel

__all__ = ["LuenbergerObserver", "observer_gain"]


def observer_gain(A: ArrayLike, C: ArrayLike, poles: Sequence[complex]) -> FloatArray:
    """Observer gain ``K̂`` placing the eigenvalues of ``A − K̂ C`` at ``poles``.

    Pole placement on the dual pair ``(A', C')``. Complex poles must come in
    conjugate pairs; a pole may be repeated at most ``rank(C)`` times.

    Parameters
    ----------
    A : array_like, shape (n, n)
    C : array_like, shape (p, n)
    poles : sequence of complex, length n

    Returns
    -------
    ndarray, shape (n, p)
    """
    Am = as_square(A, "A")
    n = Am.shape[0]
    Cm = as_matrix(C, "C", None, n)
    pv = np.asarray(poles, dtype=complex)
    if pv.shape != (n,):
        raise ValueError(f"poles must have shape ({n},), got {pv.shape}")
    if np.any(np.abs(pv) >= 1.0):
        raise ValueError(f"poles must lie inside the unit circle, got {pv.tolist()}")
    try:
        res = place_poles(Am.T, Cm.T, pv)
    except ValueError as exc:
        raise ValueError(f"cannot place observer poles {pv.tolist()}: {exc}") from exc
    return np.asarray(res.gain_matrix.T, dtype=np.float64)


class LuenbergerObserver:
    """``x̂[n+1] = A x̂ + B u + k + K̂ (y − C x̂)`` (eq. 19–20 with F = H = z = 0).

    Parameters
    ----------
    model : LinearAffineModel
        Nominal model.
    gain : array_like, shape (n, p)
        Observer gain K̂; ``A − K̂C`` must be Schur stable.

    Notes
    -----
    The estimate returned by :meth:`update` is the *predicted* state for the step
    in which ``u`` is applied: call ``update(y, u)`` after the command for the
    measurement ``y`` has been chosen. A non-finite measurement is rejected: the
    step is prediction only and :attr:`rejected` counts it.
    """

    def __init__(self, model: LinearAffineModel, gain: ArrayLike) -> None:
        self.model = model
        self.gain = as_matrix(gain, "gain", model.n_states, model.n_outputs, copy=True)
        rho = float(np.max(np.abs(np.linalg.eigvals(model.A - self.gain @ model.C))))
        if rho >= 1.0:
            raise ValueError(f"A - gain C must be Schur stable, spectral radius is {rho:.4f}")
        self.x_hat = np.zeros(model.n_states)
        self.rejected = 0

    def reset(self, x_hat0: ArrayLike) -> None:
        """Set the estimate to ``x_hat0`` and clear the rejection counter."""
        self.x_hat = as_vector(x_hat0, "x_hat0", self.model.n_states, copy=True)
        self.rejected = 0

    def innovation(self, y: FloatArray) -> FloatArray:
        """``ζ = y − C x̂`` (eq. 20); zero for a rejected (non-finite) measurement."""
        if not np.all(np.isfinite(y)):
            return np.zeros(self.model.n_outputs)
        return np.asarray(y - self.model.C @ self.x_hat)

    def update(self, y: ArrayLike, u: ArrayLike) -> FloatArray:
        """Advance the estimate one step with measurement ``y`` and applied input ``u``."""
        yv = as_vector(y, "y", self.model.n_outputs, finite=False)
        uv = as_vector(u, "u", self.model.n_inputs)
        if not np.all(np.isfinite(yv)):
            self.rejected += 1
        zeta = self.innovation(yv)
        m = self.model
        self.x_hat = m.A @ self.x_hat + m.B @ uv + m.k + self.gain @ zeta
        return self.x_hat

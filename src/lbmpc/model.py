"""Linear affine models (paper III-C, eq. 2 and 4), discretisation, steady states (eq. 6), LQR.

The nominal model of the paper is the discrete-time linear affine system

    x[n+1] = A x[n] + B u[n] + k,     y[n] = C x[n].

Everything in this module is a pure function of its arguments.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike

from lbmpc._validation import (
    FloatArray,
    as_matrix,
    as_square,
    as_vector,
    check_positive,
    frozen_array,
)

__all__ = [
    "LinearAffineModel",
    "SteadyState",
    "SteadyStateError",
    "dlqr",
    "steady_state_parametrization",
    "zoh_discretize",
]


@dataclass(frozen=True, eq=False)
class LinearAffineModel:
    """Discrete-time linear affine model ``x+ = A x + B u + k``, ``y = C x`` (eq. 2 without h).

    Parameters
    ----------
    A : array_like, shape (n, n)
        State matrix.
    B : array_like, shape (n, m)
        Input matrix.
    C : array_like, shape (p, n)
        Output (read-out) matrix.
    k : array_like, shape (n,)
        Affine term, e.g. gravity (units of the state per step).
    dt : float
        Sampling period in seconds (> 0).

    Notes
    -----
    Arrays are copied and made read-only, so a model is a value.
    """

    A: FloatArray
    B: FloatArray
    C: FloatArray
    k: FloatArray
    dt: float

    def __post_init__(self) -> None:
        A = as_square(self.A, "A")
        n = A.shape[0]
        B = as_matrix(self.B, "B", n, None)
        C = as_matrix(self.C, "C", None, n)
        k = as_vector(self.k, "k", n)
        dt = check_positive(self.dt, "dt")
        for name, value in (("A", A), ("B", B), ("C", C), ("k", k)):
            object.__setattr__(self, name, frozen_array(value))
        object.__setattr__(self, "dt", dt)

    @property
    def n_states(self) -> int:
        """Number of states n."""
        return int(self.A.shape[0])

    @property
    def n_inputs(self) -> int:
        """Number of inputs m."""
        return int(self.B.shape[1])

    @property
    def n_outputs(self) -> int:
        """Number of outputs p."""
        return int(self.C.shape[0])

    @classmethod
    def from_continuous(
        cls,
        A: ArrayLike,
        B: ArrayLike,
        C: ArrayLike,
        k: ArrayLike,
        dt: float,
    ) -> LinearAffineModel:
        """Discretise ``ẋ = A x + B u + k`` by zero-order hold (see :func:`zoh_discretize`)."""
        Ad, Bd, kd = zoh_discretize(A, B, k, dt)
        return cls(Ad, Bd, as_matrix(C, "C", None, Ad.shape[0]), kd, dt)

    def step(self, x: ArrayLike, u: ArrayLike) -> FloatArray:
        """One step of the nominal dynamics, ``A x + B u + k``."""
        xv = as_vector(x, "x", self.n_states)
        uv = as_vector(u, "u", self.n_inputs)
        return np.asarray(self.A @ xv + self.B @ uv + self.k)

    def output(self, x: ArrayLike) -> FloatArray:
        """The noiseless measurement ``C x``."""
        return np.asarray(self.C @ as_vector(x, "x", self.n_states))

    def __repr__(self) -> str:
        return (
            f"LinearAffineModel(n_states={self.n_states}, n_inputs={self.n_inputs}, "
            f"n_outputs={self.n_outputs}, dt={self.dt})"
        )


def zoh_discretize(
    A: ArrayLike, B: ArrayLike, k: ArrayLike, dt: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Zero-order-hold discretisation of ``ẋ = A x + B u + k``, affine term included.

    The constant ``k`` is treated as an extra input held at 1, so that
    ``x[n+1] = e^{A dt} x[n] + (∫₀^dt e^{A s} ds) (B u[n] + k)`` exactly.

    Parameters
    ----------
    A, B, k : array_like
        Continuous-time matrices, shapes (n, n), (n, m), (n,).
    dt : float
        Sampling period in seconds.

    Returns
    -------
    Ad, Bd, kd : numpy.ndarray
        Discrete-time matrices.
    """
    Ac = as_square(A, "A")
    n = Ac.shape[0]
    Bc = as_matrix(B, "B", n, None)
    kc = as_vector(k, "k", n)
    h = check_positive(dt, "dt")
    m = Bc.shape[1]
    # Augmented-matrix exponential (Van Loan): exact for the affine term.
    block = np.zeros((n + m + 1, n + m + 1))
    block[:n, :n] = Ac
    block[:n, n : n + m] = Bc
    block[:n, n + m] = kc
    E = sla.expm(block * h)
    return E[:n, :n].copy(), E[:n, n : n + m].copy(), E[:n, n + m].copy()


class SteadyStateError(ValueError):
    """Raised when eq. (6) has no solution for the given model."""


@dataclass(frozen=True, eq=False)
class SteadyState:
    """Affine parametrisation of the steady states of eq. (6).

    ``x_s = Λθ + x0``, ``u_s = Ψθ + u0``, ``y_s = Πθ + y0`` for ``θ ∈ R^{n_θ}``.

    Attributes
    ----------
    Lambda : ndarray, shape (n, n_theta)
    Psi : ndarray, shape (m, n_theta)
    Pi : ndarray, shape (p, n_theta)
    x0 : ndarray, shape (n,)
    u0 : ndarray, shape (m,)
    y0 : ndarray, shape (p,)
    """

    Lambda: FloatArray
    Psi: FloatArray
    Pi: FloatArray
    x0: FloatArray
    u0: FloatArray
    y0: FloatArray

    def __post_init__(self) -> None:
        for name in ("Lambda", "Psi", "Pi", "x0", "u0", "y0"):
            object.__setattr__(self, name, frozen_array(getattr(self, name)))

    @property
    def n_theta(self) -> int:
        """Dimension of θ."""
        return int(self.Lambda.shape[1])

    def _theta(self, theta: ArrayLike) -> FloatArray:
        return as_vector(theta, "theta", self.n_theta)

    def x_s(self, theta: ArrayLike) -> FloatArray:
        """Steady state ``Λθ + x0``."""
        return np.asarray(self.Lambda @ self._theta(theta) + self.x0)

    def u_s(self, theta: ArrayLike) -> FloatArray:
        """Steady input ``Ψθ + u0``."""
        return np.asarray(self.Psi @ self._theta(theta) + self.u0)

    def y_s(self, theta: ArrayLike) -> FloatArray:
        """Steady output ``Πθ + y0``."""
        return np.asarray(self.Pi @ self._theta(theta) + self.y0)


def steady_state_parametrization(
    model: LinearAffineModel,
    theta_outputs: Sequence[int] | None = None,
    *,
    tol: float = 1e-9,
) -> SteadyState:
    """Solve eq. (6) for all steady states and return their affine parametrisation.

    Parameters
    ----------
    model : LinearAffineModel
        The nominal model.
    theta_outputs : sequence of int, optional
        Output indices whose steady values θ should equal (``Π[theta_outputs] = I``
        and ``y0[theta_outputs] = 0``), e.g. the three positions of the quadrotor,
        so that θ is the position set point. Their number must equal the null-space
        dimension and the selected block of Π must be invertible. By default the
        basis is an orthonormal basis of the null space and the particular solution
        is the least-norm one.
    tol : float
        Relative tolerance for the rank decision and the solvability check.

    Returns
    -------
    SteadyState

    Raises
    ------
    SteadyStateError
        If (6) has no solution (``-k`` is not in the range of the matrix), or the
        requested ``theta_outputs`` cannot parametrise the solutions.
    """
    n, m, p = model.n_states, model.n_inputs, model.n_outputs
    M = np.zeros((n + p, n + m + p))
    M[:n, :n] = model.A - np.eye(n)
    M[:n, n : n + m] = model.B
    M[n:, :n] = model.C
    M[n:, n + m :] = -np.eye(p)
    rhs = np.concatenate([-model.k, np.zeros(p)])
    particular, *_ = np.linalg.lstsq(M, rhs, rcond=None)
    residual = float(np.linalg.norm(M @ particular - rhs))
    scale = max(1.0, float(np.linalg.norm(rhs)))
    if residual > 1e3 * tol * scale:
        raise SteadyStateError(
            f"eq. (6) has no solution for this model: the affine term k is not reachable "
            f"as a steady state (least-squares residual {residual:.3g})"
        )
    s = np.linalg.svd(M, compute_uv=False)
    rank_tol = tol * max(M.shape) * (s[0] if s.size else 1.0)
    N = sla.null_space(M, rcond=rank_tol / s[0] if s.size and s[0] > 0 else None)
    if N.shape[1] == 0:
        raise SteadyStateError("eq. (6) has a unique solution only: no set point can be chosen")
    if theta_outputs is not None:
        idx = np.asarray(list(theta_outputs), dtype=int)
        if idx.size != N.shape[1]:
            raise SteadyStateError(
                f"theta_outputs must have {N.shape[1]} entries (the null-space dimension), "
                f"got {idx.size}"
            )
        if np.any((idx < 0) | (idx >= p)):
            raise SteadyStateError(f"theta_outputs must index outputs 0..{p - 1}, got {idx.tolist()}")
        sel = N[n + m + idx, :]
        if np.linalg.matrix_rank(sel, tol=1e3 * tol) < idx.size:
            raise SteadyStateError(
                f"outputs {idx.tolist()} cannot parametrise the steady states (singular block)"
            )
        N = N @ np.linalg.inv(sel)
        particular = particular - N @ particular[n + m + idx]
        # Clean round-off so that exact zeros stay exact (e.g. x0 = 0 for the quadrotor).
        N[np.abs(N) < 1e-12] = 0.0
        particular[np.abs(particular) < 1e-12] = 0.0
    return SteadyState(
        Lambda=N[:n],
        Psi=N[n : n + m],
        Pi=N[n + m :],
        x0=particular[:n],
        u0=particular[n : n + m],
        y0=particular[n + m :],
    )


def dlqr(
    A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Discrete-time LQR gain and DARE solution, paper sign convention ``u = K x``.

    Solves ``P = A'PA − A'PB (R + B'PB)⁻¹ B'PA + Q`` and returns
    ``K = −(R + B'PB)⁻¹ B'PA`` so that ``A + BK`` is Schur stable and eq. (16),
    ``(A+BK)'P(A+BK) − P = −(Q + K'RK)``, holds.

    Parameters
    ----------
    A, B : array_like
        Shapes (n, n) and (n, m).
    Q : array_like, shape (n, n)
        Symmetric positive semi-definite state weight.
    R : array_like, shape (m, m)
        Symmetric positive definite input weight.

    Returns
    -------
    K : ndarray, shape (m, n)
    P : ndarray, shape (n, n)

    Raises
    ------
    ValueError
        On bad shapes, a non-symmetric or indefinite weight, or when the DARE has no
        stabilising solution.
    """
    Am = as_square(A, "A")
    n = Am.shape[0]
    Bm = as_matrix(B, "B", n, None)
    m = Bm.shape[1]
    Qm = as_square(Q, "Q", n)
    Rm = as_square(R, "R", m)
    if not np.allclose(Qm, Qm.T, atol=1e-12) or np.min(np.linalg.eigvalsh(0.5 * (Qm + Qm.T))) < -1e-12:
        raise ValueError("Q must be symmetric positive semi-definite")
    if not np.allclose(Rm, Rm.T, atol=1e-12) or np.min(np.linalg.eigvalsh(0.5 * (Rm + Rm.T))) <= 0:
        raise ValueError("R must be symmetric positive definite")
    try:
        P = sla.solve_discrete_are(Am, Bm, Qm, Rm)
    except (np.linalg.LinAlgError, ValueError) as exc:
        raise ValueError(f"the DARE has no stabilising solution for (A, B, Q, R): {exc}") from exc
    P = 0.5 * (P + P.T)
    K = -np.linalg.solve(Rm + Bm.T @ P @ Bm, Bm.T @ P @ Am)
    if np.max(np.abs(np.linalg.eigvals(Am + Bm @ K))) >= 1.0:
        raise ValueError("the LQR gain does not stabilise (A, B): is the pair stabilisable?")
    return K, P

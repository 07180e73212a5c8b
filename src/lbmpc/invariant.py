"""The sets of the paper for a linear affine model: X ⊖ D, ω (eq. 11), Ω (IV-A) and tubes.

Augmented dynamics
------------------
Under the terminal law ``u = K̄(x − x_s(θ)) + u_s(θ)`` with ``x_s = Λθ + x0`` and
``u_s = Ψθ + u0`` (paper IV-A), expanding the left-hand side of (7) gives

    x⁺ = (A + BK̄) x + B(Ψ − K̄Λ) θ + [k + B(u0 − K̄x0)] + d,      θ⁺ = θ,

and the input is ``u = K̄x + (Ψ − K̄Λ)θ + (u0 − K̄x0)``. The constant terms of eq. (11)
follow from these two lines; as printed, ``K1 = h_P − F_P(k + B(K̄x̄0 − ū0))`` and
``K2 = h_u − F_u(K̄x̄0 − ū0)`` carry the sign of ``B(u0 − K̄x0)`` flipped. This module uses
the derived signs, ``K1 = h_P − F_P(k + B(u0 − K̄x0))``, ``K2 = h_u − F_u(u0 − K̄x0)``;
for the quadrotor, where ``u0`` holds the hover thrust, the printed signs would be wrong
by twice the hover thrust.

Contents
--------
* :func:`tighten_by_disturbance` — ``X ⊖ D``.
* :func:`eq11_blocks`, :func:`outer_approximation` — ω of eq. (11), block by block.
* :func:`maximal_invariant_set` — Ω by the Kolmanovsky–Gilbert recursion, with the
  steady-state constraints of (8) scaled by λ < 1 so that the set is finitely determined.
* :func:`maximal_invariant_set_decoupled` — the same set as a product of per-axis sets.
* :func:`tube_tightening` — the tubes ``R_i`` of the original LBMPC, as tightened
  right-hand sides of ``X ⊖ R_i`` and ``U ⊖ K R_i`` (support functions only).
* :func:`minimal_rpi_bounds` — inner/outer bounds on the support function of the minimal
  disturbance-invariant set ``F_∞ = ⊕_j (A+BK̄)^j D``: the reason Ω can be empty.
* :func:`largest_disturbance_scaling` — bisection on the scaling α of D.
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from lbmpc._validation import FloatArray, as_matrix, as_vector, check_positive, check_range
from lbmpc.sets import (
    TOL,
    Box,
    ConvexSet,
    EmptySetError,
    IncrementalLP,
    Polytope,
    Zonotope,
    lp_max,
    support,
)

__all__ = [
    "AugmentedDynamics",
    "ConstraintBlock",
    "DecoupledInvariantSetResult",
    "InvariantSetResult",
    "InvariantSetStatus",
    "MinimalRPIBounds",
    "ScalingResult",
    "TubeTightening",
    "augmented_dynamics",
    "eq11_blocks",
    "largest_disturbance_scaling",
    "maximal_invariant_set",
    "maximal_invariant_set_decoupled",
    "minimal_rpi_bounds",
    "outer_approximation",
    "outer_approximation_with_shift",
    "scale_set",
    "state_constraints",
    "steady_state_feasible",
    "stopping_constraints",
    "tighten_by_disturbance",
    "tube_tightening",
]


class AffineModel(Protocol):
    """What this module needs of a model: ``x⁺ = A x + B u + k`` (eq. 4)."""

    @property
    def A(self) -> FloatArray: ...
    @property
    def B(self) -> FloatArray: ...
    @property
    def k(self) -> FloatArray: ...


class SteadyStateMap(Protocol):
    """What this module needs of a steady-state parametrisation (paper IV-A, eq. 6)."""

    @property
    def Lambda(self) -> FloatArray: ...
    @property
    def Psi(self) -> FloatArray: ...
    @property
    def x0(self) -> FloatArray: ...
    @property
    def u0(self) -> FloatArray: ...


# --------------------------------------------------------------------------- helpers


@dataclass(frozen=True, eq=False)
class AugmentedDynamics:
    """The closed loop of (7) on ``z = (x, θ)``: ``z⁺ = A z + b + (d, 0)``, ``u = K z + c``.

    Attributes
    ----------
    A : ndarray, shape (n + nθ, n + nθ)
        ``[[A + BK̄, B(Ψ − K̄Λ)], [0, I]]``.
    b : ndarray, shape (n + nθ,)
        ``(k + B(u0 − K̄x0), 0)``.
    K : ndarray, shape (m, n + nθ)
        ``[K̄, Ψ − K̄Λ]``.
    c : ndarray, shape (m,)
        ``u0 − K̄x0``.
    n_states, n_theta : int
    """

    A: FloatArray
    b: FloatArray
    K: FloatArray
    c: FloatArray
    n_states: int
    n_theta: int


def _model_arrays(
    model: AffineModel, K_bar: ArrayLike, steady: SteadyStateMap
) -> tuple[FloatArray, ...]:
    A = as_matrix(model.A, "A")
    n = A.shape[0]
    B = as_matrix(model.B, "B", n, None)
    m = B.shape[1]
    k = as_vector(model.k, "k", n)
    Kb = as_matrix(K_bar, "K_bar", m, n)
    Lam = as_matrix(steady.Lambda, "Lambda", n, None)
    nt = Lam.shape[1]
    Psi = as_matrix(steady.Psi, "Psi", m, nt)
    x0 = as_vector(steady.x0, "x0", n)
    u0 = as_vector(steady.u0, "u0", m)
    return A, B, k, Kb, Lam, Psi, x0, u0


def augmented_dynamics(
    model: AffineModel, K_bar: ArrayLike, steady: SteadyStateMap
) -> AugmentedDynamics:
    """Closed-loop dynamics of the augmented state ``(x, θ)`` under the law of (7)."""
    A, B, k, Kb, Lam, Psi, x0, u0 = _model_arrays(model, K_bar, steady)
    n, nt = A.shape[0], Lam.shape[1]
    Aa = np.zeros((n + nt, n + nt))
    Aa[:n, :n] = A + B @ Kb
    Aa[:n, n:] = B @ (Psi - Kb @ Lam)
    Aa[n:, n:] = np.eye(nt)
    c = u0 - Kb @ x0
    b = np.concatenate([k + B @ c, np.zeros(nt)])
    return AugmentedDynamics(Aa, b, np.hstack([Kb, Psi - Kb @ Lam]), c, n, nt)


def _check_set(S: ConvexSet, dim: int, name: str) -> None:
    if S.dim != dim:
        raise ValueError(f"{name} must have dimension {dim}, got {S.dim}")


def _require_nonempty(P: Polytope, name: str) -> None:
    if P.is_empty():
        raise EmptySetError(f"{name} is empty")


def scale_set(S: ConvexSet, alpha: float) -> ConvexSet:
    """``α S`` (about the origin) for a :class:`Box`, :class:`Zonotope` or :class:`Polytope`.

    ``α = 0`` gives the set ``{0}`` (as a degenerate box) for boxes and zonotopes.
    """
    a = check_positive(alpha, "alpha", strict=False)
    if isinstance(S, Box):
        return S.scale(a)
    if isinstance(S, Zonotope):
        return Zonotope(a * S.center, a * S.generators)
    if isinstance(S, Polytope):
        if a == 0.0:
            return Box(np.zeros(S.dim), np.zeros(S.dim))
        return S.scale(a)
    raise TypeError(f"cannot scale a {type(S).__name__}")


# --------------------------------------------------------------------------- X ⊖ D and ω


def tighten_by_disturbance(X: Polytope, D: ConvexSet) -> Polytope:
    """``X ⊖ D`` (the constraint on ``x̄[m+1]`` in the modified LBMPC, eq. 15).

    Raises
    ------
    EmptySetError
        If ``X`` is empty, or ``X ⊖ D`` is.

    Examples
    --------
    >>> X = Polytope.from_bounds([-1.0, -1.0], [1.0, 1.0])
    >>> P = tighten_by_disturbance(X, Box.symmetric([0.1, 0.2]))
    >>> P.bounding_box().upper
    array([0.9, 0.8])
    """
    _check_set(D, X.dim, "D")
    _require_nonempty(X, "X")
    P = X.pontryagin_difference(D)
    _require_nonempty(P, "X ⊖ D")
    return P


@dataclass(frozen=True, eq=False)
class ConstraintBlock:
    """One block row of eq. (11): ``F z ≤ h`` on ``z = (x, θ)``."""

    name: str
    F: FloatArray
    h: FloatArray


def eq11_blocks(
    model: AffineModel,
    K_bar: ArrayLike,
    X: Polytope,
    U: Polytope,
    D: ConvexSet,
    steady: SteadyStateMap,
) -> tuple[ConstraintBlock, ...]:
    """The five block rows of eq. (11), with the constant terms derived from (7)–(10).

    Blocks, in the order of (11), for ``z = (x, θ)``:

    1. ``next ∈ X ⊖ D`` (10): ``[F_P(A+BK̄), F_P B(Ψ−K̄Λ)] z ≤ h_P − F_P(k + B(u0 − K̄x0))``;
    2. ``x ∈ X``: ``[F_x, 0] z ≤ h_x``;
    3. ``x_s(θ) ∈ X``: ``[0, F_xΛ] z ≤ h_x − F_x x0``;
    4. ``u ∈ U``: ``[F_uK̄, F_u(Ψ−K̄Λ)] z ≤ h_u − F_u(u0 − K̄x0)``;
    5. ``u_s(θ) ∈ U``: ``[0, F_uΨ] z ≤ h_u − F_u u0``.

    Returns
    -------
    tuple of ConstraintBlock
        Named ``"next in X-D"``, ``"x in X"``, ``"x_s in X"``, ``"u in U"``, ``"u_s in U"``.
    """
    A, B, k, Kb, Lam, Psi, x0, u0 = _model_arrays(model, K_bar, steady)
    n, m, nt = A.shape[0], B.shape[1], Lam.shape[1]
    _check_set(X, n, "X")
    _check_set(U, m, "U")
    _check_set(D, n, "D")
    P = tighten_by_disturbance(X, D)
    _require_nonempty(U, "U")
    FP, hP = P.F, P.h
    Fx, hx = X.F, X.h
    Fu, hu = U.F, U.h
    c = u0 - Kb @ x0  # the affine part of the input law
    zx = np.zeros((Fx.shape[0], nt))
    zu = np.zeros((Fu.shape[0], n))
    return (
        ConstraintBlock(
            "next in X-D",
            np.hstack([FP @ (A + B @ Kb), FP @ (B @ (Psi - Kb @ Lam))]),
            hP - FP @ (k + B @ c),
        ),
        ConstraintBlock("x in X", np.hstack([Fx, zx]), hx.copy()),
        ConstraintBlock("x_s in X", np.hstack([np.zeros((Fx.shape[0], n)), Fx @ Lam]), hx - Fx @ x0),
        ConstraintBlock("u in U", np.hstack([Fu @ Kb, Fu @ (Psi - Kb @ Lam)]), hu - Fu @ c),
        ConstraintBlock("u_s in U", np.hstack([zu, Fu @ Psi]), hu - Fu @ u0),
    )


def outer_approximation(
    model: AffineModel,
    K_bar: ArrayLike,
    X: Polytope,
    U: Polytope,
    D: ConvexSet,
    steady: SteadyStateMap,
    *,
    remove_redundant: bool = False,
) -> Polytope:
    """ω of eq. (11): the ``(x, θ)`` satisfying (8) and the relaxed invariance (10).

    Parameters
    ----------
    model : object with ``A``, ``B``, ``k``
    K_bar : array_like, shape (m, n)
        Terminal-set gain, ``A + BK̄`` Schur stable.
    X, U : Polytope
        State and input constraint sets.
    D : Box, Zonotope or Polytope
        One-step disturbance set.
    steady : object with ``Lambda``, ``Psi``, ``x0``, ``u0``
        Steady-state parametrisation (paper IV-A).
    remove_redundant : bool
        Return a minimal representation (LPs) instead of the rows of (11) as laid out.

    Returns
    -------
    Polytope
        In ``R^{n + nθ}``, rows in the block order of :func:`eq11_blocks`.

    Examples
    --------
    An integrator ``x⁺ = x + u`` with ``|x| ≤ 1``, ``|u| ≤ 0.5``, ``|d| ≤ 0.1``, and θ the
    set point:

    >>> from lbmpc.model import LinearAffineModel, dlqr_paper, steady_state_parametrization
    >>> model = LinearAffineModel([[1.0]], [[1.0]], [[1.0]])
    >>> K_bar, _ = dlqr_paper(model.A, model.B, [[1.0]], [[1.0]])
    >>> X, U = Polytope.from_bounds([-1.0], [1.0]), Polytope.from_bounds([-0.5], [0.5])
    >>> D = Box([-0.1], [0.1])
    >>> omega = outer_approximation(model, K_bar, X, U, D, steady_state_parametrization(model, [0]))
    >>> omega.dim, omega.contains([0.0, 0.5]), omega.contains([0.0, 1.0])
    (2, True, False)
    """
    blocks = eq11_blocks(model, K_bar, X, U, D, steady)
    P = Polytope(np.vstack([b.F for b in blocks]), np.concatenate([b.h for b in blocks]))
    return P.remove_redundant() if remove_redundant else P


def outer_approximation_with_shift(
    model: AffineModel,
    K_bar: ArrayLike,
    X: Polytope,
    U: Polytope,
    D: ConvexSet,
    steady: SteadyStateMap,
    U_shift: ArrayLike,
    *,
    remove_redundant: bool = True,
) -> tuple[Polytope, FloatArray]:
    """ω of eq. (11) whose right-hand side moves with the input set: ``F z ≤ h + S Δ``.

    When the input set changes from step to step, ``U_t = {u : F_u u ≤ h_u + S_U Δ}``
    (an estimated input disturbance shifts it, a state-dependent limit tightens it),
    the blocks of (11) that come from U (``u ∈ U`` and ``u_s(θ) ∈ U``) move with it
    and those from X do not. ``S`` is the sensitivity of every row's right-hand side to
    ``Δ``. With ``remove_redundant`` only the X blocks are reduced, among themselves:
    a row that is redundant because of a U row at Δ = 0 might not be at another Δ.

    Parameters
    ----------
    model, K_bar, X, U, D, steady
        As :func:`outer_approximation`.
    U_shift : array_like, shape (U.n_rows, q)
        ``S_U``: how U's right-hand side moves with Δ.

    Returns
    -------
    omega : Polytope
        The rows (X blocks first, then the U blocks in the order of U's rows; U rows
        whose (x, θ) part is zero are kept: they say whether u_s ∈ U_t at all).
    S : ndarray, shape (omega.n_rows, q)
    """
    blocks = eq11_blocks(model, K_bar, X, U, D, steady)
    S_U = as_matrix(U_shift, "U_shift", U.n_rows, None)
    fixed = Polytope(np.vstack([b.F for b in blocks[:3]]),
                     np.concatenate([b.h for b in blocks[:3]]))
    if remove_redundant:
        fixed = fixed.remove_redundant()
    F = np.vstack([fixed.F, blocks[3].F, blocks[4].F])
    h = np.concatenate([fixed.h, blocks[3].h, blocks[4].h])
    S = np.vstack([np.zeros((fixed.n_rows, S_U.shape[1])), S_U, S_U])
    return Polytope(F, h), S


def stopping_constraints(
    n: int,
    position: int,
    velocity: int,
    lower: float,
    upper: float,
    deceleration: float | tuple[float, float],
    max_speed: float | tuple[float, float],
) -> Polytope:
    """Speed limits under which a double integrator can always stop inside ``[lower, upper]``.

    Rows, on ``x ∈ R^n``, with ``λ = a / v_max`` per side:

        λ_u p + v ≤ λ_u upper,   −λ_l p − v ≤ −λ_l lower,   −v_l ≤ v ≤ v_u.

    The set is *viable* for ``p̈ = a_cmd`` with ``|a_cmd| ≤ a``: on the sloped row
    ``v = λ (upper − p)`` staying on it takes a deceleration ``λ v ≤ λ v_max = a``, and
    on the cap the stopping distance ``v_max²/(2a)`` is half the distance ``v_max/λ``
    to the wall where the cap starts. So a controller that keeps its next predicted
    state inside always has an input that keeps the one after inside: the speed toward
    each wall is limited by the distance to it. (The looser ``v ≤ √(2a d)`` is the set
    from which a stop is possible, but it is not viable for a re-planning controller
    and not polyhedral.) A model-predictive controller whose horizon is shorter than the
    stopping time does not see the wall in time without these rows.

    Parameters
    ----------
    n : int
        State dimension.
    position, velocity : int
        Indices of the position and its velocity.
    lower, upper : float
        The walls.
    deceleration : float or (toward lower, toward upper)
        Deceleration ``a`` available to stop before each wall (> 0).
    max_speed : float or (toward lower, toward upper)
        Speed caps (> 0).

    Returns
    -------
    Polytope
        Four rows.
    """
    def pair(value: float | tuple[float, float], name: str) -> tuple[float, float]:
        lo_, hi_ = (value, value) if isinstance(value, int | float) else value
        return check_positive(lo_, name), check_positive(hi_, name)

    a_lo, a_hi = pair(deceleration, "deceleration")
    v_lo, v_hi = pair(max_speed, "max_speed")
    if not float(lower) < float(upper):
        raise ValueError(f"lower must be < upper, got {lower!r}, {upper!r}")
    lam_hi = a_hi / v_hi
    lam_lo = a_lo / v_lo
    F = np.zeros((4, int(n)))
    F[0, position], F[0, velocity] = lam_hi, 1.0
    F[1, position], F[1, velocity] = -lam_lo, -1.0
    F[2, velocity] = 1.0
    F[3, velocity] = -1.0
    h = np.array([lam_hi * float(upper), -lam_lo * float(lower), v_hi, v_lo])
    return Polytope(F, h)


# --------------------------------------------------------------------------- Ω


class InvariantSetStatus(enum.Enum):
    """Outcome of the Ω recursion."""

    #: ``O_{k+1} = O_k``: the set is the maximal disturbance-invariant set.
    CONVERGED = "converged"
    #: Some iterate is empty, so Ω is empty.
    EMPTY = "empty"
    #: Stopped at the iteration cap; the set is an outer bound of Ω, not invariant.
    ITERATION_CAP = "iteration cap"
    #: Stopped at the time cap; the set is an outer bound of Ω, not invariant.
    TIME_CAP = "time cap"


class _InvariantSetOutcome:
    """``rows``, ``converged`` and ``is_empty`` of a result with ``polytope`` and ``status``."""

    polytope: Polytope
    status: InvariantSetStatus

    @property
    def rows(self) -> int:
        """Number of inequalities of the (redundancy-free) result; for a product, the sum
        over the factors."""
        return self.polytope.n_rows

    @property
    def converged(self) -> bool:
        """True if Ω was computed exactly, for a product on every axis (an empty Ω is
        reported separately)."""
        return self.status is InvariantSetStatus.CONVERGED

    @property
    def is_empty(self) -> bool:
        """True if Ω is empty."""
        return self.status is InvariantSetStatus.EMPTY


@dataclass(frozen=True, eq=False)
class InvariantSetResult(_InvariantSetOutcome):
    """Result of :func:`maximal_invariant_set`.

    Attributes
    ----------
    polytope : Polytope
        The last iterate on ``z = (x, θ)``: Ω when ``status`` is CONVERGED, an empty
        polytope when EMPTY, an outer bound of Ω otherwise.
    status : InvariantSetStatus
    iterations : int
        Number of recursion steps taken.
    elapsed : float
        Wall-clock seconds.
    lam : float
        The steady-state scaling λ used.
    """

    polytope: Polytope
    status: InvariantSetStatus
    iterations: int
    elapsed: float
    lam: float


def _default_center(P: Polytope, center: ArrayLike | None, name: str) -> FloatArray:
    """Centre for λ-scaling: given, or the midpoint of the bounding box.

    The bounding-box midpoint is used (not the Chebyshev centre) because it is unique
    and factors over Cartesian products, so per-axis and full computations agree.
    """
    c = P.bounding_box().center if center is None else as_vector(center, f"{name}_center", P.dim)
    _, r = P.chebyshev_center()
    if not P.contains(c) or r <= 0:
        raise ValueError(
            f"the scaling centre of {name} must lie in a full-dimensional {name}; "
            f"pass {name}_center explicitly"
        )
    return c


def state_constraints(
    model: AffineModel,
    K_bar: ArrayLike,
    X: Polytope,
    U: Polytope,
    steady: SteadyStateMap,
    *,
    lam: float = 0.99,
    x_center: ArrayLike | None = None,
    u_center: ArrayLike | None = None,
    D: ConvexSet | None = None,
    rpi_eps: float = 1e-9,
) -> Polytope:
    """The constraint set of (8) on ``(x, θ)``, steady-state parts scaled by λ.

    ``x ∈ X``, ``x_s(θ) ∈ X_λ``, ``u ∈ U``, ``u_s(θ) ∈ U_λ`` with ``u`` the law of (7),
    ``X_λ = c_x + λ(X − c_x)`` and ``U_λ = c_u + λ(U − c_u)``. The centres default to
    the bounding-box midpoints (``X`` need not contain the origin: the quadrotor's
    height is ≥ 0.13 m).

    If ``D`` is given (it must contain the origin), the steady-state parts become
    ``x_s(θ) ∈ (X ⊖ F_s)_λ`` and ``u_s(θ) ∈ (U ⊖ K̄F_s)_λ``: first tightened by
    ``F_s = ⊕_{j<s} (A+BK̄)^j D ⊆ F_∞`` (the inner truncation of
    :func:`minimal_rpi_bounds`; ``rpi_eps`` small, so ``F_s`` is ``F_∞`` to that relative
    accuracy whatever the dimension, which keeps per-axis and joint results equal),
    then scaled by λ about the centres. Why: a trajectory started in Ω at parameter θ
    can reach every point of ``x_s(θ) ⊕ F_∞`` in the limit, so Ω already implies
    ``x_s(θ) ∈ X ⊖ F_∞`` (and likewise for U), but only as a limit: without a margin
    *after* the disturbance is accounted for, the recursion approaches that constraint
    asymptotically and is not finitely determined (Kolmanovsky and Gilbert). Scaling
    the tightened set by λ gives that margin. The price: the result is the maximal
    invariant set for these slightly smaller steady-state constraints, an inner
    approximation of the λ-scaled Ω of (8) (``(X ⊖ F)_λ ⊆ X_λ ∩ (X ⊖ F)``), which is
    empty exactly when ``X ⊖ F_∞`` or ``U ⊖ K̄F_∞`` leaves no steady state, i.e. at
    the same disturbance scaling as Ω itself.
    """
    lam = check_range(lam, "lam", 0.0, 1.0)
    if lam == 0.0:
        raise ValueError("lam must lie in (0, 1]")
    A, B, _k, Kb, Lam, Psi, x0, u0 = _model_arrays(model, K_bar, steady)
    n, m, nt = A.shape[0], B.shape[1], Lam.shape[1]
    _check_set(X, n, "X")
    _check_set(U, m, "U")
    _require_nonempty(X, "X")
    _require_nonempty(U, "U")
    cx = _default_center(X, x_center, "x")
    cu = _default_center(U, u_center, "u")
    Xt, Ut = X, U
    if D is not None:
        _check_set(D, n, "D")
        AK = A + B @ Kb
        bx = minimal_rpi_bounds(AK, D, X.F, eps=rpi_eps)
        Xt = Polytope(X.F, X.h - bx.inner)
        if U.n_rows:
            bu = minimal_rpi_bounds(AK, D, U.F @ Kb, eps=rpi_eps)
            Ut = Polytope(U.F, U.h - bu.inner)
    # λ applies to the tightened sets, so the margin holds after the disturbance.
    Xs = Xt.scale(lam, cx)
    Us = Ut.scale(lam, cu)
    c = u0 - Kb @ x0
    F = np.vstack(
        [
            np.hstack([X.F, np.zeros((X.n_rows, nt))]),
            np.hstack([np.zeros((X.n_rows, n)), Xs.F @ Lam]),
            np.hstack([U.F @ Kb, U.F @ (Psi - Kb @ Lam)]),
            np.hstack([np.zeros((U.n_rows, n)), Us.F @ Psi]),
        ]
    )
    h = np.concatenate([X.h, Xs.h - Xs.F @ x0, U.h - U.F @ c, Us.h - Us.F @ u0])
    return Polytope(F, h)


def maximal_invariant_set(
    model: AffineModel,
    K_bar: ArrayLike,
    X: Polytope,
    U: Polytope,
    D: ConvexSet,
    steady: SteadyStateMap,
    *,
    lam: float = 0.99,
    max_iterations: int = 1000,
    max_seconds: float = 120.0,
    x_center: ArrayLike | None = None,
    u_center: ArrayLike | None = None,
    tighten_steady_state: bool = True,
    tol: float = TOL,
    method: str = "lazy",
) -> InvariantSetResult:
    """Ω of paper IV-A, (7) and (8), by the Kolmanovsky–Gilbert recursion.

    ``O_0 = Z`` (the λ-scaled constraints of (8), :func:`state_constraints`) and
    ``O_{k+1} = O_k ∩ Pre(O_k ⊖ (D, 0))``, where ``Pre(S) = {z : A z + b ∈ S}`` for the
    augmented dynamics. The recursion stops when every new row is redundant
    (``O_{k+1} = O_k``: Ω found), when an iterate is empty, or at a cap. A new row is
    kept only if it cuts the current iterate; the returned polytope is redundancy-free
    (see ``method`` for when the older rows are pruned).

    Why λ < 1: θ is a pure integrator (``θ⁺ = θ``), so the closed loop is not
    asymptotically stable and the unscaled maximal set need not be finitely determined;
    shrinking the steady-state constraints restores finite determination (Gilbert and
    Tan; Kolmanovsky and Gilbert).

    Parameters
    ----------
    model, K_bar, X, U, D, steady
        As for :func:`outer_approximation`.
    lam : float in (0, 1]
        Scaling of the steady-state constraints ``x_s ∈ λX``, ``u_s ∈ λU`` about
        ``x_center``/``u_center`` (default: bounding-box midpoints).
    max_iterations : int
        Iteration cap.
    max_seconds : float
        Wall-clock cap, checked between iterations.
    tighten_steady_state : bool
        Also tighten the steady-state constraints by the disturbance's minimal invariant
        set and scale the tightened set by λ (see :func:`state_constraints`); needed for
        finite determination when D is not ``{0}``. The result is then an inner
        approximation of the λ-scaled Ω that is empty at the same disturbance scaling.
    tol : float
        Tolerance of the redundancy and convergence LPs.
    method : {"lazy", "reference"}
        How the iterates are kept. ``"lazy"`` (default): a candidate row is kept iff
        it cuts the current set (one warm-started LP), older rows are not re-tested,
        and the result is made redundancy-free once, at the end (:class:`_LazyRowSet`).
        ``"reference"``: the original algorithm, every iterate redundancy-free
        (:class:`_RowSet`, with a bounding-box screen and LPs by ``linprog``); about
        ten times slower, kept to check the fast one against (same set, same status
        and iteration count, up to ``tol``).

    Returns
    -------
    InvariantSetResult

    Examples
    --------
    The integrator of :func:`outer_approximation`, whose Ω on ``(x, θ)`` is finitely
    determined:

    >>> from lbmpc.model import LinearAffineModel, dlqr_paper, steady_state_parametrization
    >>> model = LinearAffineModel([[1.0]], [[1.0]], [[1.0]])
    >>> K_bar, _ = dlqr_paper(model.A, model.B, [[1.0]], [[1.0]])
    >>> X, U = Polytope.from_bounds([-1.0], [1.0]), Polytope.from_bounds([-0.5], [0.5])
    >>> res = maximal_invariant_set(model, K_bar, X, U, Box([-0.1], [0.1]),
    ...                             steady_state_parametrization(model, [0]))
    >>> res.status, res.converged, res.polytope.contains([0.5, 0.5])
    (<InvariantSetStatus.CONVERGED: 'converged'>, True, True)
    """
    t0 = time.perf_counter()
    dyn = augmented_dynamics(model, K_bar, steady)
    n = dyn.n_states
    _check_set(D, n, "D")
    max_iterations = int(max_iterations)
    if max_iterations < 0:
        raise ValueError(f"max_iterations must be >= 0, got {max_iterations}")
    max_seconds = check_positive(max_seconds, "max_seconds")
    if method not in ("lazy", "reference"):
        raise ValueError(f"method must be 'lazy' or 'reference', got {method!r}")
    Z = state_constraints(
        model, K_bar, X, U, steady, lam=lam, x_center=x_center, u_center=u_center,
        D=D if tighten_steady_state else None,
    )
    lam = float(lam)

    def done(P: Polytope, status: InvariantSetStatus, it: int) -> InvariantSetResult:
        return InvariantSetResult(P, status, it, time.perf_counter() - t0, lam)

    O = Z.remove_redundant(tol)
    if O.is_empty():
        return done(Polytope.empty(O.dim), InvariantSetStatus.EMPTY, 0)
    state: _RowSet | _LazyRowSet
    if method == "lazy":
        state = _LazyRowSet(np.array(O.F), np.array(O.h), tol)
    else:
        state = _RowSet(np.array(O.F), np.array(O.h), tol)
    fresh = np.ones(state.F.shape[0], dtype=bool)
    for it in range(1, max_iterations + 1):
        if time.perf_counter() - t0 > max_seconds:
            return done(state.polytope(), InvariantSetStatus.TIME_CAP, it - 1)
        # Pre(O ⊖ (D, 0)): each row F z ≤ h becomes F(A z + b) ≤ h − h_D(F_x). Only rows
        # added in the previous step need propagating: the pre-image of an older row is
        # already implied, because it was imposed (or found redundant) one step earlier.
        Fn, hn = state.F[fresh], state.h[fresh]
        G = Fn @ dyn.A
        g = hn - support(D, Fn[:, :n]) - Fn @ dyn.b
        if not state.add(G, g):
            return done(Polytope.empty(O.dim), InvariantSetStatus.EMPTY, it)
        fresh = state.fresh
        if not np.any(fresh):
            return done(state.polytope(), InvariantSetStatus.CONVERGED, it)
    return done(state.polytope(), InvariantSetStatus.ITERATION_CAP, max_iterations)


class _RowSet:
    """A redundancy-free, row-normalised polytope that grows by intersection.

    Each kept row ``i`` stores a witness: a point satisfying every other row while
    violating row ``i``, which certifies that row ``i`` is not redundant. After new
    rows are added only rows whose witness they cut need a new LP; this is what makes
    redundancy removal at every iteration of the Ω recursion affordable.
    """

    def __init__(self, F: FloatArray, h: FloatArray, tol: float) -> None:
        self.tol = tol
        self.F = np.zeros((0, F.shape[1]))
        self.h = np.zeros(0)
        self.W = np.zeros((0, F.shape[1]))
        self.fresh = np.zeros(0, dtype=bool)
        if not self.add(F, h, screen=False):
            raise EmptySetError("the constraint set of (8) is empty")

    def polytope(self) -> Polytope:
        return Polytope(self.F, self.h)

    def add(self, G: FloatArray, g: FloatArray, *, screen: bool = True) -> bool:
        """Intersect with ``{G z ≤ g}`` and prune; return False if the result is empty.

        Sets ``self.fresh`` to mark the kept rows that came from ``G``.
        """
        tol = self.tol
        norms = np.linalg.norm(G, axis=1)
        zero = norms <= 1e-12 * max(1.0, float(norms.max(initial=0.0)))
        if np.any(g[zero] < -tol):
            return False
        G, g = G[~zero] / norms[~zero, None], g[~zero] / norms[~zero]
        cand = np.ones(G.shape[0], dtype=bool)
        if screen and self.F.shape[0]:
            # A candidate already implied by the current set is dropped (box screen, then LP).
            try:
                box: Box | None = Polytope(self.F, self.h).bounding_box()
            except EmptySetError:
                return False
            except ValueError:
                box = None
            for i in range(G.shape[0]):
                if box is not None and float(box.support(G[i])) <= g[i] + tol:
                    cand[i] = False
                    continue
                status, val, _ = lp_max(G[i], self.F, self.h)
                if status == "infeasible":
                    return False
                if status == "optimal" and val <= g[i] + tol:
                    cand[i] = False
        G, g = G[cand], g[cand]
        F = np.vstack([self.F, G])
        h = np.concatenate([self.h, g])
        W = np.vstack([self.W, np.full(G.shape, np.nan)])
        is_new = np.concatenate(
            [np.zeros(self.F.shape[0], dtype=bool), np.ones(G.shape[0], dtype=bool)]
        )
        # Empty? One LP: the pruning LPs below only see sets with a row left out.
        status, _, _ = lp_max(np.zeros(F.shape[1]), F, h)
        if status == "infeasible":
            return False
        keep = np.ones(F.shape[0], dtype=bool)
        for i in range(F.shape[0]):
            w = W[i]
            others = keep.copy()
            others[i] = False
            if np.all(np.isfinite(w)) and np.all(F[others] @ w <= h[others] + tol):
                continue  # witness still valid: row i is not redundant
            A = np.vstack([F[others], F[i : i + 1]])
            b = np.concatenate([h[others], [h[i] + 1.0]])
            status, val, x = lp_max(F[i], A, b)
            if status == "optimal" and val <= h[i] + tol:
                keep[i] = False
            elif status == "optimal" and x is not None:
                W[i] = x
            else:  # unbounded or numerical trouble: keep the row, without a witness
                W[i] = np.nan
        self.F, self.h, self.W = F[keep], h[keep], W[keep]
        self.fresh = is_new[keep]
        return True


class _LazyRowSet:
    """The same growing polytope as :class:`_RowSet`, with far fewer LPs.

    What the recursion needs of a row set is the *set*: which candidate rows cut it
    (one LP each: ``max G_i z`` over the current rows) and whether it is empty. Which
    older rows a new row makes redundant does not change the set, and in the Ω
    recursion almost none become so (for the quadrotor at α*, 16 of 1538 rows), so
    older rows are not re-tested at every step, as :class:`_RowSet` does (for the
    quadrotor that re-testing and its bounding-box screen took 14,000 of its 16,300
    LPs). A minimal representation is computed once, by :meth:`polytope`. All LPs run
    on one warm-started HiGHS model (:class:`lbmpc.sets.IncrementalLP`).

    A candidate is kept iff ``max G_i z > g_i + tol`` over the current rows, as in
    :class:`_RowSet` (whose bounding-box screen only drops rows that fail this test
    too); candidates are tested one after the other, each against the rows kept
    before it. The set after each call, and so the recursion, its iteration count and
    its result, are the same up to the tolerance.
    """

    def __init__(self, F: FloatArray, h: FloatArray, tol: float) -> None:
        self.tol = tol
        self.lp = IncrementalLP(F.shape[1])
        # Per row: the argmax that showed it cuts the set (a point violating it), or NaN.
        self.W: FloatArray = np.zeros((0, F.shape[1]))
        self.fresh = np.zeros(0, dtype=bool)
        self.anchor: FloatArray | None = None  # a point of the current set, if known
        self._pruned: Polytope | None = None
        self.lp_count = 0
        G, g, ok = self._normalise(F, h)
        if not ok:
            raise EmptySetError("the constraint set of (8) is empty")
        self.lp.add_rows(G, g)
        self.W = np.full(G.shape, np.nan)
        if not self._nonempty():
            raise EmptySetError("the constraint set of (8) is empty")
        self.fresh = np.ones(G.shape[0], dtype=bool)

    @property
    def F(self) -> FloatArray:
        return self.lp.F

    @property
    def h(self) -> FloatArray:
        return self.lp.h

    def _normalise(self, G: FloatArray, g: FloatArray) -> tuple[FloatArray, FloatArray, bool]:
        norms = np.linalg.norm(G, axis=1)
        zero = norms <= 1e-12 * max(1.0, float(norms.max(initial=0.0)))
        if np.any(g[zero] < -self.tol):
            return G, g, False
        return G[~zero] / norms[~zero, None], g[~zero] / norms[~zero], True

    def _nonempty(self) -> bool:
        """Is the current set non-empty? Free if the anchor point survived, else one LP."""
        if self.anchor is not None and np.all(self.F @ self.anchor <= self.h):
            return True
        self.lp_count += 1
        status, _, x = self.lp.maximize(np.zeros(self.lp.dim))
        if status == "infeasible":
            return False
        self.anchor = x
        return True

    def add(self, G: FloatArray, g: FloatArray) -> bool:
        """Intersect with ``{G z ≤ g}``; return False if the result is empty.

        Sets ``self.fresh`` to mark the rows that were kept from ``G``.
        """
        G, g, ok = self._normalise(G, g)
        if not ok:
            return False
        self._pruned = None
        n0 = self.lp.n_rows
        wit = []
        for i in range(G.shape[0]):
            self.lp_count += 1
            status, val, x = self.lp.maximize(G[i])
            if status == "infeasible":
                return False
            if status == "optimal" and val <= g[i] + self.tol:
                continue  # implied by the current set
            self.lp.add_rows(G[i : i + 1], g[i : i + 1])
            wit.append(x if x is not None else np.full(G.shape[1], np.nan))
        k = self.lp.n_rows - n0
        if k:
            self.W = np.vstack([self.W, np.array(wit)])
        self.fresh = np.concatenate([np.zeros(n0, dtype=bool), np.ones(k, dtype=bool)])
        return k == 0 or self._nonempty()

    def polytope(self) -> Polytope:
        """The current set, redundancy-free (rows tested as in :class:`_RowSet`)."""
        if self._pruned is not None:
            return self._pruned
        F, h, W, tol = self.F, self.h.copy(), self.W, self.tol
        L = F.shape[0]
        keep = np.ones(L, dtype=bool)
        # A stored argmax still certifies its row if every other row holds there.
        good = np.all(np.isfinite(W), axis=1)
        if np.any(good):
            V = h[:, None] + tol >= F @ W[good].T  # (rows, witnesses)
            V[np.flatnonzero(good), np.arange(V.shape[1])] = True
            good[np.flatnonzero(good)] = np.all(V, axis=0)
        for i in range(L):
            if good[i]:
                continue
            self.lp.set_rhs(i, h[i] + 1.0)
            self.lp_count += 1
            status, val, _ = self.lp.maximize(F[i])
            if status == "optimal" and val <= h[i] + tol:
                keep[i] = False
                self.lp.set_rhs(i, np.inf)
            else:
                self.lp.set_rhs(i, h[i])
        self._pruned = Polytope(F[keep], h[keep])
        return self._pruned


# --------------------------------------------------------------------------- decoupled Ω


@dataclass(frozen=True, eq=False)
class DecoupledInvariantSetResult(_InvariantSetOutcome):
    """Ω as a product of per-axis sets (see :func:`maximal_invariant_set_decoupled`).

    Attributes
    ----------
    polytope : Polytope
        The product, embedded in the full ``z = (x, θ)`` coordinates.
    status : InvariantSetStatus
        EMPTY if any axis is empty; CONVERGED if all converged; otherwise the cap hit.
    axes : tuple of InvariantSetResult
        Per-axis results on ``(x[states_i], θ[thetas_i])``.
    states, inputs, thetas : tuple of tuple of int
        The index groups of each axis.
    iterations : int
        Largest per-axis iteration count.
    elapsed : float
        Total wall-clock seconds.
    lam : float
    """

    polytope: Polytope
    status: InvariantSetStatus
    axes: tuple[InvariantSetResult, ...]
    states: tuple[tuple[int, ...], ...]
    inputs: tuple[tuple[int, ...], ...]
    thetas: tuple[tuple[int, ...], ...]
    iterations: int
    elapsed: float
    lam: float


def _groups(groups: Sequence[Sequence[int] | int], total: int, name: str) -> tuple[tuple[int, ...], ...]:
    out = tuple(tuple(int(i) for i in np.atleast_1d(np.asarray(g, dtype=int))) for g in groups)
    flat = sorted(i for g in out for i in g)
    if flat != list(range(total)):
        raise ValueError(f"{name} must partition 0..{total - 1}, got {[list(g) for g in out]}")
    return out


def _block_zero(M: FloatArray, rows: Sequence[Sequence[int]], cols: Sequence[Sequence[int]]) -> bool:
    """True if ``M`` is block diagonal for the row groups ``rows`` and column groups ``cols``."""
    mask = np.zeros(M.shape, dtype=bool)
    for r, c in zip(rows, cols, strict=True):
        mask[np.ix_(list(r), list(c))] = True
    return bool(np.all(M[~mask] == 0.0))


def _restrict_polytope(P: Polytope, groups: Sequence[Sequence[int]], name: str) -> list[Polytope]:
    """Split a product polytope into its factors; raise if a row couples two groups."""
    F, h = np.asarray(P.F), np.asarray(P.h)
    parts: list[list[int]] = [[] for _ in groups]
    for i, row in enumerate(F):
        nz = np.flatnonzero(row != 0.0)
        if nz.size == 0:
            if h[i] < 0:
                raise EmptySetError(f"{name} is empty (row {i} reads 0 ≤ {h[i]})")
            continue
        owner = [j for j, g in enumerate(groups) if set(nz.tolist()) <= set(g)]
        if not owner:
            raise ValueError(f"{name} does not decouple: row {i} couples several axes")
        parts[owner[0]].append(i)
    out = []
    for g, rows in zip(groups, parts, strict=True):
        idx = list(g)
        out.append(Polytope(F[np.ix_(rows, idx)].reshape(len(rows), len(idx)), h[rows]))
    return out


def _restrict_disturbance(D: ConvexSet, groups: Sequence[Sequence[int]]) -> list[ConvexSet]:
    if isinstance(D, Box):
        return [Box(D.lower[list(g)], D.upper[list(g)]) for g in groups]
    if isinstance(D, Zonotope):
        out: list[ConvexSet] = []
        G = D.generators
        owner = []
        for j in range(G.shape[1]):
            nz = set(np.flatnonzero(G[:, j] != 0.0).tolist())
            own = [i for i, g in enumerate(groups) if nz <= set(g)]
            if not own:
                raise ValueError(f"D does not decouple: generator {j} couples several axes")
            owner.append(own[0])
        for i, g in enumerate(groups):
            cols = [j for j in range(G.shape[1]) if owner[j] == i]
            out.append(Zonotope(D.center[list(g)], G[np.ix_(list(g), cols)].reshape(len(g), len(cols))))
        return out
    if isinstance(D, Polytope):
        return list(_restrict_polytope(D, groups, "D"))
    raise TypeError(f"cannot split a {type(D).__name__} into axes")


class _SubModel:
    def __init__(self, A: FloatArray, B: FloatArray, k: FloatArray) -> None:
        self.A, self.B, self.k = A, B, k


class _SubSteady:
    def __init__(self, Lambda: FloatArray, Psi: FloatArray, x0: FloatArray, u0: FloatArray) -> None:
        self.Lambda, self.Psi, self.x0, self.u0 = Lambda, Psi, x0, u0


def maximal_invariant_set_decoupled(
    model: AffineModel,
    K_bar: ArrayLike,
    X: Polytope,
    U: Polytope,
    D: ConvexSet,
    steady: SteadyStateMap,
    states: Sequence[Sequence[int]],
    inputs: Sequence[Sequence[int] | int],
    thetas: Sequence[Sequence[int] | int],
    *,
    lam: float = 0.99,
    max_iterations: int = 1000,
    max_seconds: float = 120.0,
    x_center: ArrayLike | None = None,
    u_center: ArrayLike | None = None,
    tighten_steady_state: bool = True,
    tol: float = TOL,
    method: str = "lazy",
) -> DecoupledInvariantSetResult:
    """Ω as the product of per-axis Ω's, when every ingredient decouples.

    Requires ``A, B, K̄, Λ, Ψ`` block diagonal for the groups, and ``X``, ``U``, ``D``
    products over them (every row of ``X``/``U``/``D`` touches one group). Then (7) and
    (8) split axis by axis and Ω is the product of the per-axis sets (exactly; the
    λ-scaling centres default to the bounding-box midpoints, which also factor).

    Parameters
    ----------
    states, inputs, thetas : sequences of index groups
        Axis ``i`` owns states ``states[i]``, inputs ``inputs[i]`` and steady-state
        parameters ``thetas[i]``; each must partition its index range.
    Other parameters
        As for :func:`maximal_invariant_set`, including ``method`` (the caps apply per
        axis; ``max_seconds`` is the total budget, shared out as the axes run).

    Raises
    ------
    ValueError
        If something couples two axes.
    """
    t0 = time.perf_counter()
    A, B, k, Kb, Lam, Psi, x0, u0 = _model_arrays(model, K_bar, steady)
    n, m, nt = A.shape[0], B.shape[1], Lam.shape[1]
    S = _groups(states, n, "states")
    I = _groups(inputs, m, "inputs")
    T = _groups(thetas, nt, "thetas")
    if not (len(S) == len(I) == len(T)):
        raise ValueError("states, inputs and thetas must have one group per axis")
    checks = (
        ("A", A, S, S), ("B", B, S, I), ("K_bar", Kb, I, S), ("Lambda", Lam, S, T), ("Psi", Psi, I, T),
    )
    for name, M, r, c in checks:
        if not _block_zero(M, r, c):
            raise ValueError(f"{name} is not block diagonal for the given axes: they do not decouple")
    _check_set(X, n, "X")
    _check_set(U, m, "U")
    _check_set(D, n, "D")
    Xs = _restrict_polytope(X, S, "X")
    Us = _restrict_polytope(U, I, "U")
    Ds = _restrict_disturbance(D, S)
    cx = _default_center(X, x_center, "x")
    cu = _default_center(U, u_center, "u")
    max_seconds = check_positive(max_seconds, "max_seconds")
    results: list[InvariantSetResult] = []
    for s, i, t, Xi, Ui, Di in zip(S, I, T, Xs, Us, Ds, strict=True):
        sl, il, tl = list(s), list(i), list(t)
        sub = _SubModel(A[np.ix_(sl, sl)], B[np.ix_(sl, il)], k[sl])
        ss = _SubSteady(Lam[np.ix_(sl, tl)], Psi[np.ix_(il, tl)], x0[sl], u0[il])
        remaining = max(max_seconds - (time.perf_counter() - t0), 1e-6)
        results.append(
            maximal_invariant_set(
                sub, Kb[np.ix_(il, sl)], Xi, Ui, Di, ss, lam=lam,
                max_iterations=max_iterations, max_seconds=remaining,
                x_center=cx[sl], u_center=cu[il],
                tighten_steady_state=tighten_steady_state, tol=tol, method=method,
            )
        )
    # Embed the factors into z = (x, θ).
    Fs, hs = [], []
    for s, t, res_i in zip(S, T, results, strict=True):
        P = res_i.polytope
        cols = list(s) + [n + j for j in t]
        Fi = np.zeros((P.n_rows, n + nt))
        Fi[:, cols] = P.F
        Fs.append(Fi)
        hs.append(P.h)
    statuses = [r.status for r in results]
    if InvariantSetStatus.EMPTY in statuses:
        status = InvariantSetStatus.EMPTY
        poly = Polytope.empty(n + nt)
    else:
        if all(st is InvariantSetStatus.CONVERGED for st in statuses):
            status = InvariantSetStatus.CONVERGED
        elif InvariantSetStatus.TIME_CAP in statuses:
            status = InvariantSetStatus.TIME_CAP
        else:
            status = InvariantSetStatus.ITERATION_CAP
        poly = Polytope(np.vstack(Fs), np.concatenate(hs))
    return DecoupledInvariantSetResult(
        poly, status, tuple(results), S, I, T,
        max(r.iterations for r in results), time.perf_counter() - t0, float(lam),
    )


# --------------------------------------------------------------------------- tubes


@dataclass(frozen=True, eq=False)
class TubeTightening:
    """Right-hand sides of ``X ⊖ R_i`` and ``U ⊖ K R_i``, ``i = 0 … N``.

    ``R_0 = {0}``, ``R_i = D ⊕ (A+BK)D ⊕ … ⊕ (A+BK)^{i−1}D`` (the tubes of the original
    LBMPC). ``X ⊖ R_i = {x : F_x x ≤ hx[i]}`` and ``U ⊖ K R_i = {u : F_u u ≤ hu[i]}``.

    Attributes
    ----------
    Fx : ndarray (Lx, n)
    hx : ndarray (N + 1, Lx)
    Fu : ndarray (Lu, m)
    hu : ndarray (N + 1, Lu)
    """

    Fx: FloatArray
    hx: FloatArray
    Fu: FloatArray
    hu: FloatArray

    @property
    def horizon(self) -> int:
        """N."""
        return int(self.hx.shape[0] - 1)

    def state_set(self, i: int) -> Polytope:
        """``X ⊖ R_i`` as a polytope."""
        return Polytope(self.Fx, self.hx[i])

    def input_set(self, i: int) -> Polytope:
        """``U ⊖ K R_i`` as a polytope."""
        return Polytope(self.Fu, self.hu[i])


def tube_tightening(
    A: ArrayLike, B: ArrayLike, K: ArrayLike, X: Polytope, U: Polytope, D: ConvexSet, horizon: int
) -> TubeTightening:
    """Tightened constraints ``X ⊖ R_i`` and ``U ⊖ K R_i`` for ``i = 0 … N``, by support functions.

    ``h_{R_i}(f) = Σ_{j<i} h_D(((A+BK)^j)' f)``, so no Minkowski sum is formed;
    ``U ⊖ K R_i`` uses the directions ``K' f_u``.

    Parameters
    ----------
    A, B, K : array_like
        Model and the prediction gain of the tube (``u = K x + c``).
    X, U : Polytope
    D : Box, Zonotope or Polytope
    horizon : int
        N ≥ 0.

    Returns
    -------
    TubeTightening
        The sets may be empty for large i; this is not checked.
    """
    Am = as_matrix(A, "A")
    n = Am.shape[0]
    Bm = as_matrix(B, "B", n, None)
    m = Bm.shape[1]
    Km = as_matrix(K, "K", m, n)
    N = int(horizon)
    if N < 0:
        raise ValueError(f"horizon must be >= 0, got {horizon}")
    _check_set(X, n, "X")
    _check_set(U, m, "U")
    _check_set(D, n, "D")
    AK = Am + Bm @ Km
    hx = np.empty((N + 1, X.n_rows))
    hu = np.empty((N + 1, U.n_rows))
    hx[0], hu[0] = X.h, U.h
    dx = np.array(X.F)  # rows f' (A+BK)^j
    du = U.F @ Km
    sx = np.zeros(X.n_rows)
    su = np.zeros(U.n_rows)
    for i in range(1, N + 1):
        if X.n_rows:
            sx = sx + support(D, dx)
        if U.n_rows:
            su = su + support(D, du)
        hx[i] = X.h - sx
        hu[i] = U.h - su
        dx = dx @ AK
        du = du @ AK
    return TubeTightening(np.array(X.F), hx, np.array(U.F), hu)


# --------------------------------------------------------------------------- minimal RPI


@dataclass(frozen=True, eq=False)
class MinimalRPIBounds:
    """Bounds on the support function of ``F_∞ = ⊕_{j≥0} A_K^j D`` in given directions.

    ``inner ≤ h_{F_∞}(f) ≤ outer`` for each row ``f`` of ``directions``; ``inner`` is the
    support function of the truncation ``F_s = ⊕_{j<s} A_K^j D`` (a subset of ``F_∞``).

    Attributes
    ----------
    directions : ndarray (k, n)
    inner, outer : ndarray (k,)
    terms : int
        s, the number of summed terms.
    alpha : float
        With ``method == "rakovic"``: ``A_K^s D ⊆ α D`` and ``outer = inner / (1 − α)``.
        With ``method == "norm"``: ``‖A_K^s‖₂``.
    method : str
        ``"rakovic"`` (0 in the interior of a box or polytope D) or ``"norm"``.
    """

    directions: FloatArray
    inner: FloatArray
    outer: FloatArray
    terms: int
    alpha: float
    method: str


def _contains_origin(D: ConvexSet) -> bool:
    if isinstance(D, Box | Polytope | Zonotope):
        return bool(D.contains(np.zeros(D.dim), 1e-12))
    # Generic support-function set: 0 ∈ D iff h_D(d) ≥ 0 in all directions; check ±e_i.
    e = np.eye(D.dim)
    return bool(np.all(support(D, np.vstack([e, -e])) >= -1e-12))


def _support_rows(D: ConvexSet) -> Callable[[FloatArray], FloatArray]:
    """``h_D`` on the rows of a (k, n) array: :func:`lbmpc.sets.support` without its
    argument checks (the same formulas), for loops over thousands of terms."""
    if isinstance(D, Box):
        c, w = np.asarray(D.center), np.asarray(D.half_widths)
        return lambda M: np.asarray(M @ c + np.abs(M) @ w)
    if isinstance(D, Zonotope):
        cz, G = np.asarray(D.center), np.asarray(D.generators)
        return lambda M: np.asarray(M @ cz + np.abs(M @ G).sum(axis=1))
    return lambda M: support(D, M)


def minimal_rpi_bounds(
    A_K: ArrayLike,
    D: ConvexSet,
    directions: ArrayLike | None = None,
    *,
    eps: float = 1e-3,
    max_terms: int = 100_000,
) -> MinimalRPIBounds:
    """Support-function bounds on the minimal disturbance-invariant set of ``x⁺ = A_K x + d``.

    With ``F_s = ⊕_{j<s} A_K^j D``: ``F_s ⊆ F_∞`` whenever ``0 ∈ D``. If ``D`` is a box or
    polytope with the origin in its interior, ``s`` is the first index with
    ``A_K^s D ⊆ α D``, ``α ≤ eps``, and ``F_∞ ⊆ F_s / (1 − α)`` (Raković et al., 2005).
    Otherwise ``s`` is the first index with ``‖A_K^s‖₂ ≤ eps`` and the tail is bounded by
    ``‖f‖ r_D Σ_{j≥s} ‖A_K^j‖`` with ``r_D`` the radius of D's bounding box.
    ``directions`` default to ``±e_i`` (the bounding box of ``F_∞``).

    Raises
    ------
    ValueError
        If ``A_K`` is not Schur stable or ``0 ∉ D``.
    """
    AK = as_matrix(A_K, "A_K")
    n = AK.shape[0]
    _check_set(D, n, "D")
    if np.max(np.abs(np.linalg.eigvals(AK))) >= 1.0:
        raise ValueError("A_K must be Schur stable for the minimal RPI set to exist")
    eps = check_range(eps, "eps", 1e-12, 0.5)
    if not _contains_origin(D):
        raise ValueError("minimal_rpi_bounds needs 0 ∈ D (otherwise F_s ⊄ F_∞)")
    if directions is None:
        dirs = np.vstack([np.eye(n), -np.eye(n)])
    else:
        dirs = as_matrix(directions, "directions", None, n)
    Dp: Polytope | None = D.to_polytope() if isinstance(D, Box) else (
        D if isinstance(D, Polytope) else None
    )
    rakovic = Dp is not None and bool(np.all(Dp.h > 0))
    acc = np.zeros(dirs.shape[0])
    Ad = dirs.copy()  # rows f' A_K^j
    Aj = np.eye(n)  # A_K^j
    norm_sum = 0.0  # Σ_{j<s} ‖A_K^j‖
    AdD = np.asarray(Dp.F).copy() if rakovic and Dp is not None else None
    hD = np.asarray(Dp.h) if Dp is not None else None
    h_D = _support_rows(D)
    alpha = np.inf
    s = 0
    while s < max_terms:
        if dirs.shape[0]:
            acc += h_D(Ad)
        if not rakovic:  # the norms are only needed for the "norm" bound
            norm_sum += float(np.linalg.norm(Aj, 2))
        Ad = Ad @ AK
        Aj = Aj @ AK
        s += 1
        if AdD is not None and hD is not None:
            AdD = AdD @ AK
            alpha = float(np.max(h_D(AdD) / hD))
        else:
            alpha = float(np.linalg.norm(Aj, 2))
        if alpha <= eps:
            break
    else:
        raise RuntimeError(f"minimal_rpi_bounds did not reach α ≤ {eps} in {max_terms} terms")
    if rakovic:
        outer = acc / (1.0 - alpha)
        method = "rakovic"
    else:
        e = np.eye(n)
        hb = support(D, np.vstack([e, -e]))
        r_D = float(np.linalg.norm(np.maximum(hb[:n], hb[n:])))
        tail = alpha * norm_sum / (1.0 - alpha)  # ≥ Σ_{j≥s} ‖A_K^j‖
        outer = acc + np.linalg.norm(dirs, axis=1) * r_D * tail
        method = "norm"
    return MinimalRPIBounds(dirs, acc, np.asarray(outer), s, alpha, method)


# --------------------------------------------------------------------------- bisection


@dataclass(frozen=True, eq=False)
class ScalingResult:
    """Result of :func:`largest_disturbance_scaling`.

    Attributes
    ----------
    alpha : float
        Largest α found with Ω(αD) non-empty and converged (0.0 if none was found).
    result : InvariantSetResult or DecoupledInvariantSetResult or None
        The Ω computation at ``alpha`` (None if no α was certified).
    history : tuple of (float, InvariantSetStatus)
        Every α tried and its outcome.
    """

    alpha: float
    result: InvariantSetResult | DecoupledInvariantSetResult | None
    history: tuple[tuple[float, InvariantSetStatus], ...]


def steady_state_feasible(
    model: AffineModel,
    K_bar: ArrayLike,
    X: Polytope,
    U: Polytope,
    D: ConvexSet,
    steady: SteadyStateMap,
    *,
    lam: float = 0.99,
    x_center: ArrayLike | None = None,
    u_center: ArrayLike | None = None,
) -> bool:
    """Whether the constraint set of (8), tightened as in :func:`state_constraints`, is non-empty.

    Necessary for the computed Ω ≠ ∅ (it lies inside this set). It is also sufficient up
    to the ``rpi_eps`` truncation: if θ satisfies the tightened steady-state constraints then
    ``(x_s(θ), θ) ∈ Ω``, because every trajectory from there stays in
    ``x_s(θ) ⊕ F_∞ ⊆ X`` with inputs in ``u_s(θ) ⊕ K̄F_∞ ⊆ U``. One LP.
    """
    Z = state_constraints(
        model, K_bar, X, U, steady, lam=lam, x_center=x_center, u_center=u_center, D=D
    )
    return not Z.is_empty()


def largest_disturbance_scaling(
    compute: Callable[[float], InvariantSetResult | DecoupledInvariantSetResult],
    *,
    tol: float = 1e-3,
    alpha_max: float = 1.0,
    screen: Callable[[float], bool] | None = None,
) -> ScalingResult:
    """Bisection for the largest ``α ∈ (0, alpha_max]`` with Ω(αD) non-empty.

    ``compute(α)`` returns the Ω computation for the disturbance set ``αD``. Ω(αD)
    shrinks as α grows, so non-emptiness is monotone. Only a CONVERGED, non-empty result
    certifies an α; a result stopped at a cap is treated as not certified (the bracket
    moves down), so the returned α is a certified lower bound on α*.

    ``screen(α)``, if given, is a cheap *necessary* condition for Ω(αD) ≠ ∅ (for
    instance :func:`steady_state_feasible`). It is bisected first; an α it rejects is
    recorded as EMPTY without running ``compute``, and the full bisection then starts
    from the screen's bracket, which usually leaves one call of ``compute``.
    """
    tol = check_positive(tol, "tol")
    alpha_max = check_range(alpha_max, "alpha_max", 0.0, 1.0)
    history: list[tuple[float, InvariantSetStatus]] = []

    def ok(a: float) -> tuple[bool, InvariantSetResult | DecoupledInvariantSetResult]:
        r = compute(a)
        history.append((a, r.status))
        return r.status is InvariantSetStatus.CONVERGED, r

    lo, hi = 0.0, alpha_max
    if screen is not None and not screen(alpha_max):
        history.append((alpha_max, InvariantSetStatus.EMPTY))
        while hi - lo > tol:
            mid = 0.5 * (lo + hi)
            if screen(mid):
                lo = mid
            else:
                history.append((mid, InvariantSetStatus.EMPTY))
                hi = mid
        if lo == 0.0:
            return ScalingResult(0.0, None, tuple(history))
        good, res = ok(lo)
        if good:
            return ScalingResult(lo, res, tuple(history))
        hi = lo
        lo = 0.0
    else:
        good, res = ok(alpha_max)
        if good:
            return ScalingResult(alpha_max, res, tuple(history))
    best: InvariantSetResult | DecoupledInvariantSetResult | None = None
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        good, res = ok(mid)
        if good:
            lo, best = mid, res
        else:
            hi = mid
    return ScalingResult(lo, best, tuple(history))

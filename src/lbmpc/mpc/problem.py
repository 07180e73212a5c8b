"""The optimisation problem of the modified LBMPC (paper IV-C, eq. 12–15): its parameters and
its constraint rows.

The problem solved at every control period (:mod:`lbmpc.mpc.controller`) is::

    min_{c, θ}  ‖x̃_N − x_s‖²_P + Σ_{j<N} ‖x̃_j − x_s‖²_Q + ‖ǔ_j − u_s‖²_R  (+ ε‖θ − θ_sp‖²)
    s.t.        x̃_0 = x̄_0 = x̂                                                   (13)
                x̃_{i} = (A+F) x̃_{i−1} + (B+H) ǔ_{i−1} + k + z                   (14)
                x̄_{i} = A x̄_{i−1} + B ǔ_{i−1} + k,   ǔ_{i−1} = K x̄_{i−1} + c_{i−1}
                x̄_i ∈ X,  ǔ_{i−1} ∈ U (i = 1…N),  x̄_1 ∈ X ⊖ D,  (x̄_1, θ) ∈ ω    (15)

Here: what defines it (:class:`LBMPCParameters`, built by :func:`lbmpc_parameters`, with
the terminal set ω of eq. 11 or the exact Ω and their names and errors), the oracle it
learns with (:class:`Oracle`, F, H, z of eq. 5) and its constraint rows (15) (or the
original LBMPC's tube) on the stacked plan (:func:`build_constraints`, with the rows that
move with the input box, :func:`input_box_shift`). The condensed QP is
:mod:`lbmpc.mpc.condensing`, the steady-state target of the cost :mod:`lbmpc.mpc.target`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from lbmpc._validation import (
    FloatArray,
    as_matrix,
    as_square,
    check_positive,
    check_stabilizing,
    frozen_array,
)
from lbmpc.model import LinearAffineModel, SteadyState, dlqr_paper
from lbmpc.mpc.condensing import ConstraintBuilder, ConstraintRows
from lbmpc.sets import Box, ConvexSet, Polytope, as_convex_set, as_polytope, support

__all__ = [
    "QP_FORMS",
    "TERMINAL_SETS",
    "TERMINAL_SET_ALIASES",
    "TIGHTENINGS",
    "LBMPCParameters",
    "Oracle",
    "TerminalSetError",
    "build_constraints",
    "exact_terminal_error",
    "input_box_shift",
    "largest_exact_scale",
    "lbmpc_parameters",
    "terminal_set_name",
]

#: Terminal sets by name: ``"outer"``, the outer approximation ω of eq. (11), and
#: ``"exact"``, the maximal output-admissible disturbance-invariant set Ω (IV-A).
TERMINAL_SETS = ("outer", "exact")
#: The earlier spellings, still accepted everywhere (Python, TOML): ``"omega"`` is
#: ``"outer"`` and ``"Omega"`` is ``"exact"``.
TERMINAL_SET_ALIASES: dict[str, str] = {"omega": "outer", "Omega": "exact"}


def terminal_set_name(value: str) -> str:
    """The name in :data:`TERMINAL_SETS` of a terminal-set spelling (old ones included).

    Raises
    ------
    ValueError
        For any other value; the message lists the names.
    """
    if isinstance(value, str):
        if value in TERMINAL_SETS:
            return value
        if value in TERMINAL_SET_ALIASES:
            return TERMINAL_SET_ALIASES[value]
    raise ValueError(f"terminal_set must be one of {', '.join(TERMINAL_SETS)} (or the earlier "
                     f"spellings {', '.join(TERMINAL_SET_ALIASES)}), got {value!r}")


class TerminalSetError(ValueError):
    """The exact terminal set Ω (``terminal_set="exact"``) is empty or was not found.

    Attributes
    ----------
    status : str
        Status of the Ω computation (``"empty"``, ``"time cap"``, ...).
    disturbance_scale : float
        The multiplier of D it was computed for.
    max_disturbance_scale : float or None
        The largest multiplier of D for which Ω is not empty (one LP; None if not known).
        Computing Ω near it takes about 2 s for the quadrotor at 0.28.

    Examples
    --------
    >>> err = TerminalSetError("Ω is empty", status="empty", disturbance_scale=1.0,
    ...                        max_disturbance_scale=0.285)
    >>> err.status, err.max_disturbance_scale
    ('empty', 0.285)
    """

    def __init__(self, message: str, *, status: str, disturbance_scale: float,
                 max_disturbance_scale: float | None) -> None:
        super().__init__(message)
        self.status = status
        self.disturbance_scale = disturbance_scale
        self.max_disturbance_scale = max_disturbance_scale


def largest_exact_scale(model: Any, K_bar: ArrayLike, X: Polytope, U: Polytope, D: ConvexSet,
                        steady: Any, lam: float = 0.99) -> float:
    """Largest α with Ω(αD) ≠ ∅: the tightened steady-state set of (8) is affine in α.

    :func:`lbmpc.invariant.state_constraints` without D and with D give the right-hand
    sides at α = 0 and α = 1 (F∞(αD) = αF∞(D)); one LP in (x, θ, α) maximises α.
    """
    from scipy.optimize import linprog

    from lbmpc import invariant

    P0 = invariant.state_constraints(model, K_bar, X, U, steady, lam=lam)
    P1 = invariant.state_constraints(model, K_bar, X, U, steady, lam=lam, D=D)
    if P0.F.shape != P1.F.shape or not np.allclose(P0.F, P1.F):
        raise ValueError("state_constraints changed shape with D")  # pragma: no cover
    slope = P1.h - P0.h
    n = P0.F.shape[1]
    c = np.zeros(n + 1)
    c[-1] = -1.0
    res = linprog(c, A_ub=np.hstack([P0.F, -slope[:, None]]), b_ub=P0.h,
                  bounds=[(None, None)] * n + [(0.0, 1e6)], method="highs")
    return float(res.x[-1]) if res.status == 0 else 0.0


def exact_terminal_error(status: str, scale: float, max_scale: float | None,
                         what: str = "for this model") -> TerminalSetError:
    """The :class:`TerminalSetError` of an exact Ω that could not be used: ``status`` of
    its computation, the ``scale`` of D asked for and, if known, the largest that works."""
    if max_scale is not None and max_scale < scale:
        why = (f"it is empty at disturbance_scale {scale:g} and exists only for "
               f"disturbance_scale <= {math.floor(max_scale * 1000) / 1000:.3f}")
    else:
        why = f"status: {status}"
    return TerminalSetError(
        f"the exact terminal set Ω {what} could not be computed ({why}); use "
        "terminal_set 'outer' (the outer approximation ω of eq. 11, the default) or a "
        "smaller disturbance_scale", status=status, disturbance_scale=scale,
        max_disturbance_scale=max_scale)


#: Constraint tightenings: ``"first_step"`` (the paper, eq. 15) and ``"tube"`` (the
#: original LBMPC).
TIGHTENINGS = ("first_step", "tube")
#: Forms of the QP handed to the backend: ``"qp"`` (29)–(30) and ``"lsq"`` (27)–(28).
QP_FORMS = ("qp", "lsq")


# --------------------------------------------------------------------------- oracle


class Oracle(Protocol):
    """What the controller needs of an oracle (:class:`lbmpc.learning.oracle.AffineOracle`)."""

    @property
    def n_params(self) -> int:
        """len(β)."""
        ...

    def matrices(self, beta: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """F(β), H(β), z(β) of eq. (5)."""
        ...


# --------------------------------------------------------------------------- parameters


@dataclass(frozen=True, eq=False)
class LBMPCParameters:
    """Everything that defines the optimisation problem (12)–(15); arrays read-only.

    Attributes
    ----------
    model : LinearAffineModel
        Nominal model (A, B, C, k).
    steady : SteadyState
        Steady-state parametrisation of eq. (6); θ of the QP lives in its space.
    Q : ndarray (n, n)
        Stage state weight of (12).
    R : ndarray (m, m)
        Stage input weight of (12), as used (for the quadrotor ``8·R_base``).
    P : ndarray (n, n)
        Terminal weight; eq. (16) with K.
    K : ndarray (m, n)
        Prediction gain (``ǔ = K x̄ + c``), LQR for (A, B, Q, R).
    K_bar : ndarray (m, n)
        Terminal-set gain of ω / Ω (used only there and in the feedback fallback).
    X, U : Polytope
        State and input constraint sets. A :class:`~lbmpc.sets.Box` or a pair
        ``(lower, upper)`` of vectors is accepted and converted
        (:func:`lbmpc.sets.as_polytope`; an infinite bound of X adds no row, U's must be
        finite).
    D : ConvexSet
        One-step disturbance set (a :class:`~lbmpc.sets.Box` for the quadrotor; a pair
        ``(lower, upper)`` is converted to one).
    terminal : Polytope
        Terminal set on ``(x, θ)``: ω of eq. (11) or Ω.
    terminal_name : str
        The set's name: ``"omega"`` (ω, ``terminal_set="outer"``), ``"Omega"`` (Ω,
        ``terminal_set="exact"``) or ``"custom"``.
    horizon : int
        N.
    tightening : str
        ``"first_step"`` (paper, eq. 15) or ``"tube"`` (original LBMPC).
    theta_weight : float
        ε of the θ regulariser.
    terminal_shift : ndarray (terminal rows, 2m) or None
        How the terminal set's right-hand side moves with a change ``Δ = (Δ lower, Δ
        upper)`` of the input box (:func:`input_box_shift`): set for ω when U is a box,
        None (the terminal set does not move) otherwise.
    viability : Polytope or None
        A viable subset S of X applied to the last predicted states (``x̄_i ∈ S`` for
        i ≥ ``viability_from``), e.g. the stopping limits of
        :func:`lbmpc.invariant.stopping_constraints` (the speed toward a wall limited by
        the distance to it) and speed caps. Every plan ends where the vehicle can still
        stop inside X, so it starts braking early enough for the dynamics' lag (an
        attitude loop). Not on the first stages, whose states no input of this step can
        move (measured: on x̄_1, a plan riding S at x̄_2 made 10 % of the steps of the
        paper's step manoeuvre infeasible by estimation noise alone). Not tightened by D.
    viability_from : int or None
        First stage with the viability rows (None: N, the last only).

    Examples
    --------
    Made by :func:`lbmpc_parameters`, which computes what is not given; a value with
    read-only arrays:

    >>> import dataclasses
    >>> import numpy as np
    >>> from lbmpc.model import LinearAffineModel, steady_state_parametrization
    >>> model = LinearAffineModel([[1.0, 0.05], [0.0, 1.0]], [[0.00125], [0.05]],
    ...                           [[1.0, 0.0]], dt=0.05)
    >>> params = lbmpc_parameters(
    ...     model, steady_state_parametrization(model, [0]), Q=np.eye(2), R=np.eye(1),
    ...     X=([-2, -1], [2, 1]), U=([-1], [1]), D=([-1e-3, -1e-2], [1e-3, 1e-2]), horizon=10)
    >>> params.horizon, params.K.shape, params.K.flags.writeable, params.terminal.dim
    (10, (1, 2), False, 3)
    >>> dataclasses.replace(params, horizon=5).horizon
    5
    """

    model: LinearAffineModel
    steady: SteadyState
    Q: FloatArray
    R: FloatArray
    P: FloatArray
    K: FloatArray
    K_bar: FloatArray
    X: Polytope
    U: Polytope
    D: ConvexSet
    terminal: Polytope
    terminal_name: str
    horizon: int
    tightening: str = "first_step"
    theta_weight: float = 1e-3
    terminal_shift: FloatArray | None = None
    viability: Polytope | None = None
    viability_from: int | None = None

    def __post_init__(self) -> None:
        n, m = self.model.n_states, self.model.n_inputs
        nt = self.steady.n_theta
        set_ = object.__setattr__
        set_(self, "X", as_polytope(self.X, "X", n))
        set_(self, "U", as_polytope(self.U, "U", m, finite=True))
        set_(self, "D", as_convex_set(self.D, "D", n))
        if self.terminal_shift is not None:
            set_(self, "terminal_shift", frozen_array(as_matrix(
                self.terminal_shift, "terminal_shift", self.terminal.n_rows, 2 * m)))
        set_(self, "Q", frozen_array(as_square(self.Q, "Q", n)))
        set_(self, "R", frozen_array(as_square(self.R, "R", m)))
        set_(self, "P", frozen_array(as_square(self.P, "P", n)))
        set_(self, "K", frozen_array(as_matrix(self.K, "K", m, n)))
        set_(self, "K_bar", frozen_array(as_matrix(self.K_bar, "K_bar", m, n)))
        check_stabilizing(self.model.A, self.model.B, self.K, "K")
        check_stabilizing(self.model.A, self.model.B, self.K_bar, "K_bar")
        for name, S, dim in (("X", self.X, n), ("U", self.U, m), ("D", self.D, n),
                             ("terminal", self.terminal, n + nt)):
            if S.dim != dim:
                raise ValueError(f"{name} must have dimension {dim}, got {S.dim}")
        if self.viability is not None and self.viability.dim != n:
            raise ValueError(f"viability must have dimension {n}, got {self.viability.dim}")
        if (isinstance(self.horizon, bool) or not isinstance(self.horizon, int | np.integer)
                or int(self.horizon) < 1):
            raise ValueError(f"horizon must be an integer >= 1, got {self.horizon!r}")
        set_(self, "horizon", int(self.horizon))
        if self.tightening not in TIGHTENINGS:
            raise ValueError(f"tightening must be one of {TIGHTENINGS}, got {self.tightening!r}")
        if self.viability_from is not None and not (
                isinstance(self.viability_from, (int, np.integer))
                and 1 <= int(self.viability_from) <= self.horizon):
            raise ValueError(f"viability_from must be None or an integer in [1, horizon="
                             f"{self.horizon}], got {self.viability_from!r}")
        set_(self, "theta_weight", check_positive(self.theta_weight, "theta_weight"))


def lbmpc_parameters(
    model: LinearAffineModel,
    steady: SteadyState,
    *,
    Q: ArrayLike,
    R: ArrayLike,
    X: Polytope | Box | tuple[ArrayLike, ArrayLike],
    U: Polytope | Box | tuple[ArrayLike, ArrayLike],
    D: ConvexSet | tuple[ArrayLike, ArrayLike],
    horizon: int,
    K: ArrayLike | None = None,
    P: ArrayLike | None = None,
    K_bar: ArrayLike | None = None,
    R_terminal: ArrayLike | None = None,
    terminal_set: str | Polytope = "outer",
    tightening: str = "first_step",
    theta_weight: float = 1e-3,
    omega_max_seconds: float = 60.0,
    omega_kwargs: dict[str, Any] | None = None,
    viability: Polytope | None = None,
    viability_from: int | None = None,
) -> LBMPCParameters:
    """Build :class:`LBMPCParameters` for any linear affine model, computing what is not given.

    Parameters
    ----------
    model, steady
        Nominal model and its steady-state parametrisation (eq. 6).
    Q, R : array_like
        Stage weights of (12) (R as used in the cost).
    X, U : Polytope, Box or (array_like, array_like)
        Constraint sets; a pair ``(lower, upper)`` of vectors is the box between them
        (:func:`lbmpc.sets.as_polytope`: an infinite bound of X adds no row, U's bounds
        must be finite).
    D : ConvexSet or (array_like, array_like)
        One-step disturbance set; a pair ``(lower, upper)`` is a :class:`~lbmpc.sets.Box`.
    horizon : int
        N.
    K, P : array_like, optional
        Default: ``dlqr_paper(A, B, Q, R)`` (u = K x), i.e. K from the DARE and P from eq. (16).
    K_bar : array_like, optional
        Terminal-set gain; default LQR for (A, B, Q, R_terminal).
    R_terminal : array_like, optional
        Input weight for K̄ (default R: then K̄ = K).
    terminal_set : {"outer", "exact"} or Polytope
        ω of eq. (11) (``"outer"``, the default), the exact Ω (``"exact"``; raises
        :class:`TerminalSetError` if it cannot be computed), or a polytope on (x, θ)
        given by the user. The earlier spellings ``"omega"`` and ``"Omega"`` are accepted.
    tightening : {"first_step", "tube"}
    theta_weight : float
        ε of the θ regulariser.
    omega_max_seconds : float
        Time cap for Ω.
    omega_kwargs : dict, optional
        Extra arguments for :func:`lbmpc.invariant.maximal_invariant_set`.
    viability : Polytope, optional
        A viable set on the last predicted states (:class:`LBMPCParameters`).
    viability_from : int, optional
        First stage with the viability rows (default N: the last only).

    Raises
    ------
    TypeError, ValueError
        A set of the wrong kind or dimension (the message names it).

    Examples
    --------
    >>> import numpy as np
    >>> from lbmpc.model import LinearAffineModel, steady_state_parametrization
    >>> model = LinearAffineModel([[1.0, 0.05], [0.0, 1.0]], [[0.00125], [0.05]],
    ...                           [[1.0, 0.0]], dt=0.05)
    >>> params = lbmpc_parameters(
    ...     model, steady_state_parametrization(model, [0]), Q=np.eye(2), R=np.eye(1),
    ...     X=([-2, -1], [2, 1]), U=([-1], [1]), D=([-1e-3, -1e-2], [1e-3, 1e-2]), horizon=10)
    >>> params.X.n_rows, params.U.n_rows, params.terminal_name
    (4, 2, 'omega')
    """
    from lbmpc import invariant

    X = as_polytope(X, "X", model.n_states)
    U = as_polytope(U, "U", model.n_inputs, finite=True)
    D = as_convex_set(D, "D", model.n_states)

    Km, Pm = dlqr_paper(model.A, model.B, Q, R) if (K is None or P is None) else (K, P)
    if K is not None:
        Km = as_matrix(K, "K", model.n_inputs, model.n_states)
    if P is not None:
        Pm = as_square(P, "P", model.n_states)
    if K_bar is None:
        K_bar, _ = dlqr_paper(model.A, model.B, Q, R if R_terminal is None else R_terminal)
    T_shift: FloatArray | None = None
    chosen_set = terminal_set if isinstance(terminal_set, Polytope) else terminal_set_name(terminal_set)
    if isinstance(chosen_set, Polytope):
        T, name = chosen_set, "custom"
    elif chosen_set == "outer":
        S_U = input_box_shift(U)
        if S_U is None:
            T = invariant.outer_approximation(model, K_bar, X, U, D, steady,
                                              remove_redundant=True)
        else:
            T, T_shift = invariant.outer_approximation_with_shift(
                model, K_bar, X, U, D, steady, S_U, remove_redundant=True)
        name = "omega"
    else:
        res = invariant.maximal_invariant_set(
            model, K_bar, X, U, D, steady, max_seconds=omega_max_seconds,
            **(omega_kwargs or {}),
        )
        if not res.converged or res.is_empty:
            raise exact_terminal_error(res.status.value, 1.0, None)
        T, name = res.polytope, "Omega"
    return LBMPCParameters(
        model=model, steady=steady, Q=np.asarray(Q), R=np.asarray(R), P=np.asarray(Pm),
        K=np.asarray(Km), K_bar=np.asarray(K_bar), X=X, U=U, D=D, terminal=T,
        terminal_name=name, horizon=horizon, tightening=tightening, theta_weight=theta_weight,
        terminal_shift=T_shift, viability=viability,
        viability_from=None if viability_from is None else int(viability_from),
    )


# --------------------------------------------------------------------------- constraints


def input_box_shift(U: Polytope) -> FloatArray | None:
    """How the rows of a box U move when its bounds move: ``Δh = S (Δlower, Δupper)``.

    For ``U = {lower ≤ u ≤ upper}`` written with rows ``c·u_k ≤ h`` (c > 0) and
    ``−c·u_k ≤ h``, ``S`` has ``c`` in the column of ``Δupper_k`` and ``−c`` in that of
    ``Δlower_k``. Returns None if some row of U is not axis-aligned (not a box): a
    time-varying input box is then not available.
    """
    m = U.dim
    S = np.zeros((U.n_rows, 2 * m))
    for i, f in enumerate(np.asarray(U.F)):
        nz = np.flatnonzero(f)
        if nz.size != 1:
            return None
        k = int(nz[0])
        c = float(f[k])
        if c > 0:
            S[i, m + k] = c
        else:
            S[i, k] = c  # −|c|·u_k ≤ h = −|c|·lower: Δh = −|c|·Δlower
    return S


def _two_sided(
    F: FloatArray, h: FloatArray, S: FloatArray | None = None, q: int = 0,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Rows ``F x ≤ h (+ S Δ)`` as double-sided rows ``lo (+ S_lo Δ) ≤ G x ≤ hi (+ S_hi Δ)``.

    Opposite pairs are merged, so a box gives one row per coordinate (what active-set
    solvers like best: no pair of parallel rows that could both be active). Rows are
    normalised; exact duplicates keep the tighter bound when they move alike (else both
    stay). Zero rows are dropped (``0 ≤ h_i`` holds or the set is empty, which the set
    constructions report) unless they move with Δ: those stay as rows that no
    variable can change (e.g. "the steady input lies in U_t").
    """
    F = np.asarray(F, dtype=np.float64)
    h = np.asarray(h, dtype=np.float64)
    q = q if S is None else int(np.asarray(S).shape[1])
    Sm = np.zeros((F.shape[0], q)) if S is None else np.asarray(S, dtype=np.float64)
    norms = np.linalg.norm(F, axis=1)
    moving = np.any(Sm != 0.0, axis=1)
    rows: dict[bytes, int] = {}
    G: list[FloatArray] = []
    lo: list[float] = []
    hi: list[float] = []
    s_lo: list[FloatArray] = []
    s_hi: list[FloatArray] = []
    zero_q = np.zeros(q)
    for f, b, sv, nrm, mv in zip(F, h, Sm, norms, moving, strict=True):
        if nrm == 0.0:
            if mv:
                G.append(np.zeros(F.shape[1]))
                lo.append(-np.inf)
                hi.append(float(b))
                s_lo.append(zero_q)
                s_hi.append(sv.copy())
            continue
        fn, bn, sn = f / nrm, b / nrm, sv / nrm
        key = np.round(fn, 12) + 0.0  # + 0.0 turns -0.0 into 0.0
        k_pos, k_neg = key.tobytes(), (-key + 0.0).tobytes()
        if k_pos in rows and np.array_equal(s_hi[rows[k_pos]], sn):
            i = rows[k_pos]
            hi[i] = min(hi[i], bn)
        elif k_neg in rows and lo[rows[k_neg]] == -np.inf:
            i = rows[k_neg]
            lo[i] = -bn
            s_lo[i] = -sn
        elif k_neg in rows and np.array_equal(s_lo[rows[k_neg]], -sn):
            i = rows[k_neg]
            lo[i] = max(lo[i], -bn)
        else:
            if k_pos not in rows:
                rows[k_pos] = len(G)
            G.append(fn)
            lo.append(-np.inf)
            hi.append(bn)
            s_lo.append(zero_q)
            s_hi.append(sn)
    if not G:
        return (np.zeros((0, F.shape[1])), np.zeros(0), np.zeros(0), np.zeros((0, q)),
                np.zeros((0, q)))
    return np.array(G), np.array(lo), np.array(hi), np.array(s_lo), np.array(s_hi)


def build_constraints(params: LBMPCParameters) -> ConstraintRows:
    """The rows of (15) (or the tube variant) on ``w = (x̄_1..x̄_N, ǔ_0..ǔ_{N−1}, θ)``.

    Rows that come from U move with the input box (``S_lo``, ``S_hi`` on
    ``Δ = (Δlower, Δupper)``, 2m entries) when U is a box; the others do not. What
    :class:`~lbmpc.mpc.condensing.CondensedLBMPC` condenses onto μ = (c, θ).

    Parameters
    ----------
    params : LBMPCParameters
        The problem; ``tightening`` chooses (15) (``"first_step"``) or the tube.

    Returns
    -------
    ConstraintRows
        The double-sided rows ``lo ≤ G w ≤ hi`` with their labels (``"X"``, ``"X-D"``,
        ``"U"``, ``"terminal"``, ...; :class:`lbmpc.mpc.condensing.ConstraintRows`).

    Examples
    --------
    >>> import numpy as np
    >>> from lbmpc.model import LinearAffineModel, steady_state_parametrization
    >>> model = LinearAffineModel([[1.0, 0.05], [0.0, 1.0]], [[0.00125], [0.05]],
    ...                           [[1.0, 0.0]], dt=0.05)
    >>> params = lbmpc_parameters(
    ...     model, steady_state_parametrization(model, [0]), Q=np.eye(2), R=np.eye(1),
    ...     X=([-2, -1], [2, 1]), U=([-1], [1]), D=([-1e-3, -1e-2], [1e-3, 1e-2]), horizon=10)
    >>> rows = build_constraints(params)
    >>> rows.G.shape[1], sorted(set(rows.labels))  # (x̄_1..x̄_10, ǔ_0..ǔ_9, θ)
    (31, ['U', 'X', 'X-D', 'terminal'])
    """
    from lbmpc import invariant

    n, m = params.model.n_states, params.model.n_inputs
    nt, N = params.steady.n_theta, params.horizon
    X, U, D, T = params.X, params.U, params.D, params.terminal
    S_U = input_box_shift(U)
    q = 2 * m if S_U is not None else 0
    b = ConstraintBuilder(n, m, nt, N, n_shift=q)
    S_T = params.terminal_shift if q else None
    V = params.viability
    first_v = N if params.viability_from is None else params.viability_from
    if params.tightening == "first_step":
        XD = invariant.tighten_by_disturbance(X, D)
        # X ⊖ D ⊆ X row by row when h_D(F_i) ≥ 0 (D ∋ 0): then x̄_1 ∈ X is implied.
        skip_x1 = bool(np.all(support(D, X.F) >= 0.0)) if X.n_rows else True

        def with_viability(P: Polytope, i: int) -> Polytope:
            # On the stages of S, one set of rows: a row of S parallel to one of X
            # (a speed cap) tightens it instead of adding a row (_two_sided merges).
            if V is None or i < first_v:
                return P
            return Polytope(np.vstack([P.F, V.F]), np.concatenate([P.h, V.h]))

        Gd, lod, hid, _, _ = _two_sided(*_fh(with_viability(XD, 1)))
        b.state(1, Gd, lod, hid, "X-D")
        Gx, lox, hix, _, _ = _two_sided(X.F, X.h)
        if V is not None:
            Gv, lov, hiv, _, _ = _two_sided(*_fh(with_viability(X, N)))
        for i in range(1 if skip_x1 else 0, N):
            if V is not None and i + 1 >= first_v:
                b.state(i + 1, Gv, lov, hiv, "X")
            else:
                b.state(i + 1, Gx, lox, hix, "X")
        Gu, lou, hiu, slu, shu = _two_sided(U.F, U.h, S_U)
        for j in range(N):
            b.input(j, Gu, lou, hiu, "U", S_lo=slu if q else None, S_hi=shu if q else None)
        Gt, lot, hit, slt, sht = _two_sided(T.F, T.h, S_T, q)
        b.state(1, Gt[:, :n], lot, hit, "terminal", F_theta=Gt[:, n:],
                S_lo=slt if q else None, S_hi=sht if q else None)
    else:
        # Original LBMPC: x̄_i ∈ X ⊖ R_i, ǔ_i ∈ U ⊖ K R_i, (x̄_N, θ) ∈ T ⊖ (R_N × {0}),
        # with R_i = ⊕_{j<i} (A+BK)^j D (support functions, lbmpc.invariant).
        A, B, K = params.model.A, params.model.B, params.K
        tube = invariant.tube_tightening(A, B, K, X, U, D, N)
        for i in range(1, N + 1):
            G_, lo_, hi_, _, _ = _two_sided(tube.Fx, tube.hx[i])
            b.state(i, G_, lo_, hi_, "X-R")
        for j in range(N):
            G_, lo_, hi_, sl_, sh_ = _two_sided(
                tube.Fu, tube.hu[j], S_U if tube.Fu.shape == U.F.shape else None, q)
            b.input(j, G_, lo_, hi_, "U-KR", S_lo=sl_ if q else None, S_hi=sh_ if q else None)
        # Tighten only the x part of the terminal rows: h_i − h_{R_N}(F_i,x).
        Tx = Polytope(T.F[:, :n], T.h)
        tt = invariant.tube_tightening(A, B, K, Tx, U, D, N)
        Gt, lot, hit, slt, sht = _two_sided(T.F, tt.hx[N], S_T, q)
        b.state(N, Gt[:, :n], lot, hit, "terminal", F_theta=Gt[:, n:],
                S_lo=slt if q else None, S_hi=sht if q else None)
    if V is not None and params.tightening != "first_step":
        Gs, los, his, _, _ = _two_sided(V.F, V.h)
        for i in range(first_v, N + 1):
            b.state(i, Gs, los, his, "viability")
    return b.build()


def _fh(P: Polytope) -> tuple[FloatArray, FloatArray]:
    return P.F, P.h

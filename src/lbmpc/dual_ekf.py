"""Dual extended Kalman filter (paper V-B, eq. 19–25) and its design checks (V-A, V-B).

The state is estimated by a Luenberger observer with gain K̂ on the learned model,
the oracle parameters β by an EKF that treats them as a random walk
``β[n+1] = β[n] + μ[n]``, ``cov μ = Υ``:

    x̂[n+1] = (A+F)x̂[n] + (B+H)u[n] + (k+z) + K̂ ζ[n]            (19)
    ζ[n]   = y[n] − C x̂[n]                                       (20)
    L[n]   = P2[n]' C' Ξ⁻¹                                        (21)
    P2[n+1] = (A+F)P2[n] + M[n]P3[n] − K̂ Ξ L[n]'                  (22)
    P3[n+1] = P3[n] − L[n] Ξ L[n]' − δ P3[n]P3[n]' + Υ            (23)
    M[n]   = ∂(F x̂[n] + H u[n] + z)/∂β                            (24)
    β[n+1] = bound(β[n] + L[n] ζ[n])                              (25)

with F, H, z evaluated at β[n]; every right-hand side uses step-n quantities.

Design helpers: :func:`observer_gain` (pole placement, re-exported from
:mod:`lbmpc.observer`), :func:`check_observer_stability` (spectral radius of
A + F(β) − K̂C over the β box and the Bauer–Fike bound, V-B),
:func:`joint_observability` (the local rank test of the augmented system (18), V-A)
and :func:`quadrotor_ekf_tuning` (the tuning of ``quadrotor-facts.md``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.sparse.csgraph import connected_components

from lbmpc import _kernels
from lbmpc._validation import FloatArray, as_matrix, as_square, as_vector, check_positive, frozen_array
from lbmpc.model import LinearAffineModel
from lbmpc.observer import observer_gain
from lbmpc.oracle import AffineOracle

__all__ = [
    "DEFAULT_DELTA",
    "DualEKF",
    "EKFTuning",
    "ObservabilityReport",
    "ObserverStability",
    "check_observer_stability",
    "joint_observability",
    "observer_gain",
    "quadrotor_ekf_tuning",
]

#: Default δ of eq. (23). Not published; chosen so that, with no information in the
#: measurements (L = 0), the largest quadrotor parameter variance saturates at
#: P3_ss = sqrt(Υ/δ) ≈ 10·P3[0] instead of growing by Υ every step without bound
#: (δ = 1e-3 / max diag P3[0] ≈ 5 for the quadrotor tuning). It is "gentle": the
#: forgetting rate δ·P3 is ~1e-3 per step at P3[0] (a time constant of ~25 s at 40 Hz),
#: and δ·λ_max(P3) ≪ 1/2 keeps P ↦ P − δP² monotone, i.e. it never flips a variance
#: negative by itself.
DEFAULT_DELTA: float = 5.0
#: Largest accepted normalised innovation ζ'Ξ⁻¹ζ (100 standard deviations of Ξ).
DEFAULT_INNOVATION_GATE: float = 1e4


# --------------------------------------------------------------------------- tuning
@dataclass(frozen=True, eq=False)
class EKFTuning:
    """Noise and initial-covariance tuning of the dual EKF (arrays read-only).

    Attributes
    ----------
    Xi : ndarray (p_y, p_y)
        Measurement noise covariance Ξ (symmetric positive definite).
    P2_0 : ndarray (n, p)
        Initial state–parameter cross-covariance P2[0].
    P3_0 : ndarray (p, p)
        Initial parameter covariance P3[0] (symmetric PSD).
    Upsilon : ndarray (p, p)
        Parameter random-walk covariance Υ (symmetric PSD).
    delta : float
        δ > 0 of eq. (23).
    """

    Xi: FloatArray
    P2_0: FloatArray
    P3_0: FloatArray
    Upsilon: FloatArray
    delta: float = DEFAULT_DELTA

    def __post_init__(self) -> None:
        Xi = as_square(self.Xi, "Xi")
        P3 = as_square(self.P3_0, "P3_0")
        p = P3.shape[0]
        P2 = as_matrix(self.P2_0, "P2_0", None, p)
        Ups = as_square(self.Upsilon, "Upsilon", p)
        _check_spd(Xi, "Xi", strict=True)
        _check_spd(P3, "P3_0", strict=False)
        _check_spd(Ups, "Upsilon", strict=False)
        for name, value in (("Xi", Xi), ("P2_0", P2), ("P3_0", P3), ("Upsilon", Ups)):
            object.__setattr__(self, name, frozen_array(value))
        object.__setattr__(self, "delta", check_positive(self.delta, "delta"))


def _check_spd(M: FloatArray, name: str, *, strict: bool) -> None:
    if not np.allclose(M, M.T, rtol=1e-10, atol=1e-14):
        raise ValueError(f"{name} must be symmetric")
    lam_min = float(np.linalg.eigvalsh(M).min())
    scale = max(float(np.abs(M).max()), np.finfo(float).tiny)
    if (strict and lam_min <= 0.0) or lam_min < -1e-12 * scale:
        want = "positive definite" if strict else "positive semi-definite"
        raise ValueError(f"{name} must be {want}, smallest eigenvalue {lam_min:.3g}")


def quadrotor_ekf_tuning(oracle: AffineOracle | None = None,
                         delta: float = DEFAULT_DELTA) -> EKFTuning:
    """The quadrotor tuning of ``quadrotor-facts.md`` ("Dual EKF tuning").

    Ξ = diag(0.01, 0.01, 0.01, 0.01, 0.0075); P2[0] = 0;
    P3[0] = diag(0.001·(2, 4, 2, 2, 4, 2, 10, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3) ⊙ β_max)
    with β_max the upper bounds (β7 at its larger magnitude 2.625e-3);
    Υ = 0.1·P3[0] (the released scripts, an inference); δ = :data:`DEFAULT_DELTA`.

    Parameters
    ----------
    oracle : AffineOracle, optional
        The 12-parameter oracle; default :func:`lbmpc.oracle.quadrotor_oracle`.
    delta : float
        δ of eq. (23).
    """
    if oracle is None:
        from lbmpc.oracle import quadrotor_oracle

        oracle = quadrotor_oracle()
    if oracle.n_params != 12 or oracle.n_states != 10:
        raise ValueError(
            f"the quadrotor tuning needs a 10-state, 12-parameter oracle, got "
            f"{oracle.n_states} states and {oracle.n_params} parameters"
        )
    weights = 0.001 * np.array([2, 4, 2, 2, 4, 2, 10, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3])
    magnitude = np.maximum(np.abs(oracle.beta_max), np.abs(oracle.beta_min))
    P3_0 = np.diag(weights * magnitude)
    return EKFTuning(
        Xi=np.diag([0.01, 0.01, 0.01, 0.01, 0.0075]),
        P2_0=np.zeros((10, 12)),
        P3_0=P3_0,
        Upsilon=0.1 * P3_0,
        delta=delta,
    )


# ------------------------------------------------------------------------ the filter
class DualEKF:
    """Dual EKF of eq. (19)–(25): Luenberger state observer + EKF on β.

    Parameters
    ----------
    model : LinearAffineModel
        Nominal A, B, C, k.
    oracle : AffineOracle
        Sparsity pattern and bounds of β.
    K_hat : array_like, shape (n, p_y)
        Luenberger gain; A + F(β) − K̂C should be stable on the β box
        (see :func:`check_observer_stability`).
    tuning : EKFTuning
        Ξ, P2[0], P3[0], Υ, δ.
    x_hat0 : array_like, shape (n,), optional
        Initial state estimate (default 0).
    beta0 : array_like, shape (p,), optional
        Initial parameters (default 0), clipped into the box.
    learning : bool, default True
        Learning switch, see :attr:`learning`.
    innovation_gate : float, default 1e4
        Largest accepted normalised innovation ``ζ'Ξ⁻¹ζ`` (eq. 20); a measurement
        beyond it is an outlier and rejected like a non-finite one. The default is
        100 standard deviations of Ξ (10 m for the quadrotor's Ξ = 0.01 m²), far above
        any prediction error of a working filter.

    Notes
    -----
    *Covariance guard.* After (23) P3 is symmetrised, ``(P3 + P3')/2``, and checked
    with a Cholesky factorisation. The subtraction of ``LΞL'`` and ``δP3P3'`` can make
    it indefinite in floating point (or for a large δ); if the factorisation fails the
    eigenvalues are clipped at ``1e-12·max diag P3[0]`` and the step is flagged
    (:attr:`n_p3_repairs`). P3 therefore stays symmetric positive (semi-)definite.

    *Measurements.* A measurement with a non-finite entry, or whose normalised
    innovation exceeds ``innovation_gate``, is rejected: that step is a prediction only
    (ζ = 0, L = 0: no K̂ζ term, no β change, P3 gets only −δP3² + Υ), and it is counted
    in :attr:`n_rejected`. If an update would still produce a non-finite x̂, P2, P3 or
    β (overflow), it is discarded the same way. NaN never enters the estimates. A
    wrong shape, or a non-finite input ``u``, raises ValueError.

    *Learning off.* β, P2 and P3 are frozen and the state observer runs on the model
    with F, H, z of the frozen β (LBMPC's learned model without adaptation).

    *Speed.* An update is one compiled call (:func:`lbmpc._kernels.dual_ekf_update`,
    ~15–20 µs for the quadrotor's 10 states and 12 parameters), loaded by the
    constructor.
    """

    def __init__(
        self,
        model: LinearAffineModel,
        oracle: AffineOracle,
        K_hat: ArrayLike,
        tuning: EKFTuning,
        *,
        x_hat0: ArrayLike | None = None,
        beta0: ArrayLike | None = None,
        learning: bool = True,
        innovation_gate: float = DEFAULT_INNOVATION_GATE,
    ) -> None:
        n, m, ny = model.n_states, model.n_inputs, model.n_outputs
        if oracle.n_states != n or oracle.n_inputs != m:
            raise ValueError(
                f"oracle is for {oracle.n_states} states and {oracle.n_inputs} inputs, "
                f"model has {n} and {m}"
            )
        p = oracle.n_params
        self._model = model
        self._oracle = oracle
        self._tuning = tuning
        self._K = frozen_array(as_matrix(K_hat, "K_hat", n, ny))
        if tuning.Xi.shape != (ny, ny):
            raise ValueError(f"Xi must have shape ({ny}, {ny}), got {tuning.Xi.shape}")
        if tuning.P2_0.shape != (n, p):
            raise ValueError(f"P2_0 must have shape ({n}, {p}), got {tuning.P2_0.shape}")
        if tuning.P3_0.shape != (p, p):
            raise ValueError(f"P3_0 must have shape ({p}, {p}), got {tuning.P3_0.shape}")
        self._n, self._m, self._ny, self._p = n, m, ny, p
        # Constant pieces of (21)–(23): L = P2'(C'Ξ⁻¹), and ΞL' = C P2 so that
        # K̂ΞL' = K̂ C P2 and LΞL' = L (C P2) need no Ξ products at run time.
        self._A, self._B, self._C, self._k = model.A, model.B, model.C, model.k
        self._CtXi = frozen_array(np.linalg.solve(tuning.Xi, model.C).T)
        self._Xi_inv = frozen_array(np.linalg.inv(tuning.Xi))
        self._gate = check_positive(innovation_gate, "innovation_gate")
        self._delta = float(tuning.delta)
        self._Ups = frozen_array(tuning.Upsilon)
        self._eig_floor = 1e-12 * max(float(np.max(np.diag(tuning.P3_0))), 1e-300)
        self._learning = bool(learning)
        # Work buffer Z = [x̂ P2; u 0; 1 0] ((n+m+1) × (1+p)): with [A+F | B+H | k+z]
        # one product gives both the prediction (A+F)x̂ + (B+H)u + k + z and (A+F)P2.
        self._Z = np.zeros((n + m + 1, 1 + p))
        self._ABk0 = np.concatenate([self._A, self._B, self._k[:, None]], axis=1)
        # The constant arguments of the update kernel, as private C-ordered copies.
        own = _kernels.owned
        o = oracle
        self._kernel_args = (
            own(model.C), own(self._K), own(self._CtXi), own(self._Xi_inv), self._gate,
            self._delta, own(self._Ups), own(o.beta_min), own(o.beta_max),
            own(o._param, np.int64), own(o._row, np.int64), own(o._col, np.int64),
            own(o._scale))
        self.reset(np.zeros(n) if x_hat0 is None else x_hat0, beta0)
        self._warm_up()

    def _warm_up(self) -> None:
        """Compile (or load) the update kernel on scratch copies, so the first update
        of a control loop does not pay for it."""
        _kernels.dual_ekf_update(
            self._Z.copy(), self._ABk.copy(), self._ABk0, self._P3.copy(), self._beta.copy(),
            np.zeros(self._ny), np.zeros(self._m), *self._kernel_args, self._learning)

    # ---------------------------------------------------------------- state access
    @property
    def x_hat(self) -> FloatArray:
        """Current state estimate x̂[n] (a copy)."""
        return self._x.copy()

    @property
    def beta(self) -> FloatArray:
        """Current parameter estimate β[n] (a copy)."""
        return self._beta.copy()

    @property
    def P2(self) -> FloatArray:
        """Current cross-covariance P2[n] (a copy)."""
        return self._P2.copy()

    @property
    def P3(self) -> FloatArray:
        """Current parameter covariance P3[n] (a copy)."""
        return self._P3.copy()

    @property
    def oracle(self) -> AffineOracle:
        """The oracle whose parameters are estimated."""
        return self._oracle

    @property
    def learning(self) -> bool:
        """Whether β is adapted (True) or frozen (False)."""
        return self._learning

    @learning.setter
    def learning(self, on: bool) -> None:
        self._learning = bool(on)
        self._refresh_model()

    @property
    def n_rejected(self) -> int:
        """Number of measurements rejected as non-finite since the last reset."""
        return self._n_rejected

    @property
    def n_p3_repairs(self) -> int:
        """Number of steps where the PSD guard on P3 had to act since the last reset."""
        return self._n_repairs

    @property
    def last_rejected(self) -> bool:
        """Whether the last update rejected its measurement."""
        return self._last_rejected

    @property
    def last_clipped(self) -> bool:
        """Whether bound() of eq. (25) was active in the last update."""
        return self._last_clipped

    def matrices(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(A + F, B + H, k + z) at the current β: the learned model of eq. (3)."""
        return self._AF.copy(), self._BH.copy(), self._kz.copy()

    # -------------------------------------------------------------------- updates
    def reset(self, x_hat0: ArrayLike, beta0: ArrayLike | None = None) -> None:
        """Restart from x̂[0] and β[0] (default 0) with P2[0], P3[0] of the tuning."""
        n, m, p = self._n, self._m, self._p
        x0 = as_vector(x_hat0, "x_hat0", n)
        beta = self._oracle.zero() if beta0 is None else beta0
        self._beta = self._oracle.clip(as_vector(beta, "beta0", p))
        Z = self._Z
        Z[n:] = 0.0
        Z[:n, 0] = x0
        Z[:n, 1:] = self._tuning.P2_0
        Z[n + m, 0] = 1.0
        self._x = Z[:n, 0]  # views: x̂ and P2 live in Z
        self._P2 = Z[:n, 1:]
        self._P3 = np.array(self._tuning.P3_0, copy=True)
        self._n_rejected = 0
        self._n_repairs = 0
        self._last_rejected = False
        self._last_clipped = False
        self._refresh_model()

    def _refresh_model(self) -> None:
        n, m = self._n, self._m
        self._ABk = self._ABk0 + self._oracle._block(self._beta)
        self._AF = self._ABk[:, :n]
        self._BH = self._ABk[:, n : n + m]
        self._kz = self._ABk[:, n + m]

    def update(self, y: ArrayLike, u: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """One step of eq. (19)–(25) with measurement y[n] and applied input u[n].

        Parameters
        ----------
        y : array_like, shape (p_y,)
            Measurement y[n]; a non-finite entry rejects it (prediction-only step).
        u : array_like, shape (m,)
            Input u[n] applied between n and n+1 (finite).

        Returns
        -------
        x_hat : ndarray, shape (n,)
            x̂[n+1] (a copy).
        beta : ndarray, shape (p,)
            β[n+1] (a copy).
        """
        # Fast path for the 40 Hz loop; the validation helpers only word the errors.
        # Fresh contiguous copies: one compiled specialisation of the kernel.
        yv = np.array(y, dtype=np.float64)
        if yv.shape != (self._ny,):
            as_vector(y, "y", self._ny, finite=False)
        uv = np.array(u, dtype=np.float64)
        if uv.shape != (self._m,):
            as_vector(u, "u", self._m)
        flags = _kernels.dual_ekf_update(self._Z, self._ABk, self._ABk0, self._P3, self._beta,
                                         yv, uv, *self._kernel_args, self._learning)
        if flags & _kernels.EKF_BAD_INPUT:
            as_vector(u, "u", self._m)  # raises with the usual wording
        self._last_rejected = bool(flags & _kernels.EKF_REJECTED)
        self._n_rejected += self._last_rejected
        self._last_clipped = bool(flags & _kernels.EKF_CLIPPED)
        if flags & _kernels.EKF_REPAIR:
            # Not positive definite after (23): clip the eigenvalues (class notes).
            lam, V = np.linalg.eigh(self._P3)
            P3 = (V * np.maximum(lam, self._eig_floor)) @ V.T
            self._P3[...] = 0.5 * (P3 + P3.T)
            self._n_repairs += 1
        return self._x.copy(), self._beta.copy()

# ------------------------------------------------------------- stability (V-B)
@dataclass(frozen=True, eq=False)
class ObserverStability:
    """Stability of the observer error dynamics A + F(β) − K̂C over the β box (V-B).

    Attributes
    ----------
    nominal_radius : float
        ρ(A − K̂C) (β = 0).
    max_vertex_radius : float
        Largest spectral radius over the 2^p vertices of the box.
    worst_vertex : ndarray
        The β vertex attaining it.
    max_sampled_radius : float
        Largest spectral radius over uniformly sampled interior points (the radius is
        not convex in β, so vertices alone are not a proof).
    max_F_norm : float
        max ‖F(β)‖₂ over the box (exact: the norm is convex, attained at a vertex).
    block_states : tuple of tuple of int
        The decoupled blocks of A − K̂C and the F pattern (state indices).
    block_max_radii : tuple of float
        Largest vertex spectral radius of each block.
    condition_numbers : tuple of float
        κ(V) of the eigenvector matrix of each block of A − K̂C (eigenvectors of
        repeated eigenvalues orthonormalised).
    bauer_fike_bound : float
        max over blocks of ρ(block) + κ(V_block)·max‖F_block‖₂: every eigenvalue of
        A + F(β) − K̂C lies within κ(V)‖F‖₂ of one of A − K̂C (Bauer–Fike), for all β
        in the box.
    stable : bool
        max_vertex_radius < 1 and max_sampled_radius < 1.
    certified : bool
        bauer_fike_bound < 1 (a proof for the whole box).
    """

    nominal_radius: float
    max_vertex_radius: float
    worst_vertex: FloatArray
    max_sampled_radius: float
    max_F_norm: float
    block_states: tuple[tuple[int, ...], ...]
    block_max_radii: tuple[float, ...]
    condition_numbers: tuple[float, ...]
    bauer_fike_bound: float
    stable: bool
    certified: bool


def _F_basis(oracle: AffineOracle) -> FloatArray:
    """F(e_i) for every parameter, shape (p, n, n)."""
    eye = np.eye(oracle.n_params)
    return np.stack([oracle.matrices(eye[i])[0] for i in range(oracle.n_params)])


def _orthonormal_clusters(lam: np.ndarray, V: np.ndarray) -> np.ndarray:
    """Orthonormalise eigenvectors within each cluster of (numerically) equal eigenvalues.

    Any basis of a repeated eigenvalue's eigenspace diagonalises the matrix, so the
    Bauer–Fike bound may use the best-conditioned one; an orthonormal basis per
    cluster is a cheap improvement on LAPACK's arbitrary choice.
    """
    W = V.copy()
    done = np.zeros(lam.size, dtype=bool)
    for i in range(lam.size):
        if done[i]:
            continue
        group = np.flatnonzero(np.abs(lam - lam[i]) <= 1e-8 * max(1.0, abs(lam[i])))
        done[group] = True
        if group.size > 1:
            W[:, group] = np.linalg.qr(V[:, group])[0]
    return W


def check_observer_stability(
    model: LinearAffineModel,
    oracle: AffineOracle,
    K_hat: ArrayLike,
    *,
    n_samples: int = 2000,
    seed: int = 0,
) -> ObserverStability:
    """Spectral radius of A + F(β) − K̂C on the β box and the Bauer–Fike bound (V-B).

    Parameters
    ----------
    model : LinearAffineModel
    oracle : AffineOracle
        p ≤ 20 parameters (the 2^p vertices are enumerated, vectorised).
    K_hat : array_like, shape (n, p_y)
    n_samples : int
        Uniform random interior points also checked.
    seed : int
        Seed of those samples.
    """
    n = model.n_states
    K = as_matrix(K_hat, "K_hat", n, model.n_outputs)
    A0 = model.A - K @ model.C
    basis = _F_basis(oracle)
    vertices = oracle.vertices()
    F_vert = np.einsum("vp,pij->vij", vertices, basis)
    rad_vert = np.max(np.abs(np.linalg.eigvals(A0 + F_vert)), axis=1)
    rng = np.random.default_rng(seed)
    samples = rng.uniform(oracle.beta_min, oracle.beta_max, size=(n_samples, oracle.n_params))
    rad_samp = np.max(np.abs(np.linalg.eigvals(A0 + np.einsum("vp,pij->vij", samples, basis))),
                      axis=1)
    nominal = float(np.max(np.abs(np.linalg.eigvals(A0))))

    # Bauer–Fike per decoupled block: eigenvectors of a block-diagonal matrix with a
    # repeated eigenvalue across blocks are not unique, and mixing blocks inflates κ(V).
    coupling = (A0 != 0) | oracle.F_mask
    n_blocks, labels = connected_components(coupling | coupling.T, directed=False)
    bound = 0.0
    kappas, blocks, radii = [], [], []
    for b in range(n_blocks):
        idx = np.flatnonzero(labels == b)
        blocks.append(tuple(int(i) for i in idx))
        blk = A0[np.ix_(idx, idx)]
        blk_vert = A0[np.ix_(idx, idx)] + F_vert[:, idx][:, :, idx]
        radii.append(float(np.max(np.abs(np.linalg.eigvals(blk_vert)))))
        lam, V = np.linalg.eig(blk)
        kappa = float(np.linalg.cond(_orthonormal_clusters(lam, V)))
        kappas.append(kappa)
        F_blk = F_vert[:, idx][:, :, idx]
        f_norm = float(np.max(np.linalg.norm(F_blk, ord=2, axis=(1, 2)))) if idx.size else 0.0
        bound = max(bound, float(np.max(np.abs(lam))) + kappa * f_norm)
    max_F = float(np.max(np.linalg.norm(F_vert, ord=2, axis=(1, 2))))
    i_worst = int(np.argmax(rad_vert))
    return ObserverStability(
        nominal_radius=nominal,
        max_vertex_radius=float(rad_vert[i_worst]),
        worst_vertex=frozen_array(vertices[i_worst]),
        max_sampled_radius=float(np.max(rad_samp)),
        max_F_norm=max_F,
        block_states=tuple(blocks),
        block_max_radii=tuple(radii),
        condition_numbers=tuple(kappas),
        bauer_fike_bound=bound,
        stable=bool(rad_vert[i_worst] < 1.0 and np.max(rad_samp) < 1.0),
        certified=bool(bound < 1.0),
    )


# ---------------------------------------------------------- observability (V-A)
@dataclass(frozen=True, eq=False)
class ObservabilityReport:
    """Local observability of the augmented system (18) along a trajectory (V-A).

    Attributes
    ----------
    rank : int
        Rank of the observability matrix of the linearisation.
    n_augmented : int
        n + p, the dimension of (x, β).
    observable : bool
        rank == n_augmented.
    state_identifiable : ndarray of bool, shape (n,)
        Coordinate x_i is determined by the outputs (e_i ⊥ unobservable subspace).
    parameter_identifiable : ndarray of bool, shape (p,)
        The same for β_i.
    unidentifiable_parameters : tuple of str
        Names of the β_i that are not.
    singular_values : ndarray
        Of the column-normalised observability matrix.
    null_space : ndarray, shape (n + p, n + p − rank)
        Basis of the unobservable subspace (original coordinates, columns normalised).
    """

    rank: int
    n_augmented: int
    observable: bool
    state_identifiable: np.ndarray
    parameter_identifiable: np.ndarray
    unidentifiable_parameters: tuple[str, ...]
    singular_values: FloatArray
    null_space: FloatArray


def joint_observability(
    model: LinearAffineModel,
    oracle: AffineOracle,
    x: ArrayLike,
    u: ArrayLike,
    beta: ArrayLike | None = None,
    *,
    steps: int | None = None,
    rtol: float = 1e-9,
) -> ObservabilityReport:
    """Local rank test of the augmented system (18) for joint (x, β) estimation.

    The map (x[0], β) ↦ (y[0], …, y[N−1]) of (18) with y = Cx is linearised along the
    trajectory from ``x`` under the inputs ``u``: with Φ₀ = I and
    ``Φ_{k+1} = [[A + F(β), M(x_k, u_k)], [0, I]] Φ_k`` (M of eq. 24), the observability
    matrix stacks ``[C 0] Φ_k``. Full rank n + p means (x, β) is locally observable.

    Parameters
    ----------
    model : LinearAffineModel
    oracle : AffineOracle
    x : array_like, shape (n,)
        Initial state of the trajectory.
    u : array_like, shape (m,) or (N, m)
        A constant input (held for ``steps`` steps, default n + p) or an input sequence.
    beta : array_like, shape (p,), optional
        Parameter value of the linearisation (default 0).
    steps : int, optional
        Horizon for a constant input.
    rtol : float
        Singular values below ``rtol·σ_max`` count as zero.

    Notes
    -----
    Linearising at a single point (a steady hover with constant input) makes every
    Jacobian M(x_k, u_k) the same, so parameters that scale different regressors on
    the same row (β1–β3 all act on the attitude row, through θ, the second state and
    the input) are indistinguishable, and the F/H columns vanish at x = 0, u = 0.
    Those parameters are identifiable only through excitation, so evaluate along a
    trajectory with a varying input (a generic point of the trajectory manifold). A
    constant z offset has a constant regressor and is unaffected by excitation: the
    dense z of V-A (10 offsets, 5 outputs) is unobservable along any trajectory.
    """
    n, m, p = model.n_states, model.n_inputs, oracle.n_params
    if oracle.n_states != n or oracle.n_inputs != m:
        raise ValueError("oracle and model dimensions differ")
    xv = as_vector(x, "x", n)
    ua = np.asarray(u, dtype=np.float64)
    if ua.ndim == 1:
        uv = as_vector(ua, "u", m)
        N = n + p if steps is None else int(steps)
        if N < 1:
            raise ValueError(f"steps must be >= 1, got {steps}")
        useq = np.tile(uv, (N, 1))
    else:
        useq = as_matrix(ua, "u", None, m)
        N = useq.shape[0]
    b = oracle.zero() if beta is None else as_vector(beta, "beta", p)
    F, H, z = oracle.matrices(b)
    AF, BH, kz = model.A + F, model.B + H, model.k + z
    Phi = np.eye(n + p)
    blocks = []
    xk = xv
    for k in range(N):
        blocks.append(model.C @ Phi[:n])
        M = oracle.jacobian(xk, useq[k])
        # Only the x rows of Φ change: β is constant in (18).
        Phi = np.vstack([AF @ Phi[:n] + M @ Phi[n:], Phi[n:]])
        xk = AF @ xk + BH @ useq[k] + kz
    O = np.vstack(blocks)
    if not np.all(np.isfinite(O)):
        raise ValueError("trajectory diverged: use a shorter horizon or a stabilising input")
    norms = np.linalg.norm(O, axis=0)
    live = norms > 0
    Os = O[:, live] / norms[live]
    _, sv, Vt = np.linalg.svd(Os, full_matrices=True)
    tol = rtol * (float(sv[0]) if sv.size else 0.0)
    rank = int(np.count_nonzero(sv > tol))
    # Null space in the scaled coordinates of the live columns, plus the zero columns.
    null_live = Vt[rank:].T
    null = np.zeros((n + p, null_live.shape[1] + int(np.count_nonzero(~live))))
    null[np.flatnonzero(live), : null_live.shape[1]] = null_live / norms[live][:, None]
    null[np.flatnonzero(~live), null_live.shape[1]:] = np.eye(int(np.count_nonzero(~live)))
    if null.shape[1]:
        null /= np.linalg.norm(null, axis=0)
    # e_i ⊥ null space ⇔ coordinate i is determined; the component of e_i in the
    # (column-normalised) null space is what matters, so measure it there.
    scaled_null = np.zeros((n + p, null.shape[1]))
    scaled_null[np.flatnonzero(live), : null_live.shape[1]] = null_live
    scaled_null[np.flatnonzero(~live), null_live.shape[1]:] = np.eye(int(np.count_nonzero(~live)))
    ident = np.linalg.norm(scaled_null, axis=1) < 1e-6
    names = tuple(nm for nm, ok in zip(oracle.names, ident[n:], strict=True) if not ok)
    return ObservabilityReport(
        rank=rank,
        n_augmented=n + p,
        observable=rank == n + p,
        state_identifiable=ident[:n].copy(),
        parameter_identifiable=ident[n:].copy(),
        unidentifiable_parameters=names,
        singular_values=frozen_array(sv),
        null_space=frozen_array(null),
    )

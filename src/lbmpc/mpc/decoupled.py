"""Exact splitting of the condensed QP (12)–(15) over independent axes.

When the model, the weights, the prediction gain, the oracle pattern and every row of
(15) that μ can move are block diagonal over groups of (states, inputs, θ components),
the condensed QP in μ = (c, θ) is a set of independent QPs, one per group, whose
solutions together are exactly the solution of the full QP (the Hessian is block
diagonal after a permutation of μ, every constraint row touches one block, and the cost
vector of a block depends only on that block's states). The quadrotor decouples into
its two lateral axes and the vertical axis (:data:`lbmpc.quadrotor.AXES`).

:class:`DecoupledQP` keeps the per-group QPs of a :class:`~lbmpc.mpc.condensing.CondensedLBMPC`:
the groups are padded to the same number of states (padding states have no dynamics,
weight or constraint, so they are exactly zero in every map), and the learned-model
refresh, the per-step cost vectors and bounds, the feasibility checks and the plan are
compiled kernels over the stacked groups (:mod:`lbmpc.mpc._kernels`). What is returned
(μ, row multipliers, objective) is laid out as for the full QP.
"""

from __future__ import annotations

import math
import time
from collections.abc import Sequence
from typing import Any

import numpy as np

from lbmpc._validation import FloatArray, all_finite
from lbmpc.mpc import _kernels as _k
from lbmpc.mpc.condensing import CondensedLBMPC, ConstraintRows, nominal_prediction, psd_sqrt
from lbmpc.solvers import SUCCESS_STATUSES, DAQPSolver, QPData, QPResult, QPStatus, solve_soft_qp

__all__ = ["DecoupledDAQP", "DecoupledQP", "find_groups"]


_SQRT2 = math.sqrt(2.0)
_STATUS = DAQPSolver.STATUS
_SUCCESS = SUCCESS_STATUSES


Group = tuple[np.ndarray, np.ndarray, np.ndarray]


def find_groups(
    A: FloatArray, B: FloatArray, K: FloatArray, Q: FloatArray, R: FloatArray, P: FloatArray,
    U_mu: FloatArray, horizon: int, n_theta: int, oracle: Any | None,
) -> list[Group] | None:
    """Independent groups ``(states, inputs, thetas)`` of the condensed QP, or None.

    Two variables are coupled when an entry of A, B, K, Q, R, P or of the oracle's
    pattern (``F_mask``, ``H_mask``) links them (exact zeros only), or when a QP row
    (``U_mu``, on μ = (c_0..c_{N−1}, θ)) touches both. Returns None if there is a
    single group, if a group has no input, if the groups differ in their numbers of
    inputs or θ components, or if the oracle's pattern is unknown.
    """
    n, m, nt, N = A.shape[0], B.shape[1], int(n_theta), int(horizon)
    if oracle is not None:
        F_mask = getattr(oracle, "F_mask", None)
        H_mask = getattr(oracle, "H_mask", None)
        if F_mask is None or H_mask is None:
            return None
        F_mask, H_mask = np.asarray(F_mask, dtype=bool), np.asarray(H_mask, dtype=bool)
        if F_mask.shape != (n, n) or H_mask.shape != (n, m):
            return None
    else:
        F_mask, H_mask = np.zeros((n, n), bool), np.zeros((n, m), bool)
    parent = list(range(n + m + nt))

    def find(i: int) -> int:
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    def union(i: int, j: int) -> None:
        ri, rj = find(i), find(j)
        if ri != rj:
            parent[ri] = rj

    for i, j in np.argwhere((A != 0) | (Q != 0) | (P != 0) | F_mask):
        union(int(i), int(j))
    for i, k in np.argwhere((B != 0) | H_mask):
        union(int(i), n + int(k))
    for k, i in np.argwhere(K != 0):
        union(n + int(k), int(i))
    for k, l_ in np.argwhere(R != 0):
        union(n + int(k), n + int(l_))
    col_node = np.r_[n + np.arange(N * m) % m, n + m + np.arange(nt)]
    for row in U_mu:
        nodes = col_node[np.flatnonzero(row)]
        for a in nodes[1:]:
            union(int(nodes[0]), int(a))
    roots: dict[int, list[int]] = {}
    for i in range(n + m + nt):
        roots.setdefault(find(i), []).append(i)
    groups: list[Group] = []
    for members in roots.values():
        mem = np.array(members)
        groups.append((mem[mem < n], mem[(mem >= n) & (mem < n + m)] - n, mem[mem >= n + m] - n - m))
    if len(groups) < 2 or any(g[1].size == 0 for g in groups):
        return None
    if len({(g[1].size, g[2].size) for g in groups}) != 1:
        return None
    groups.sort(key=lambda g: int(g[1][0]))
    return groups


class DecoupledQP:
    """The per-group QPs of ``qp`` (a :class:`CondensedLBMPC`), refreshed by compiled kernels.

    Parameters
    ----------
    qp : CondensedLBMPC
        The full condensed QP (constraint rows, fixed rows and the nominal maps).
    A, B, k, K, Q, R, P : ndarray
        Nominal model, prediction gain and weights of ``qp``.
    groups : list of (states, inputs, thetas)
        From :func:`find_groups`.

    Notes
    -----
    Per group (states padded to the largest group with states that have no dynamics,
    weight or constraint), μ_g = (c_0..c_{N−1} of the group's inputs, θ_g) and the cost
    vector is affine in ``e_g = (x̂_g, 1, x_s,g, u_s,g, θ_sp,g)``. The rows of W₁ that
    do not depend on β (the ǔ and θ rows) are summed into constant parts of the
    Hessian and of the cost map once; :meth:`set_learned_block` adds the state rows
    (:func:`lbmpc.mpc._kernels.refresh_groups`) and :meth:`stage` writes the per-step
    vectors and bounds (:func:`lbmpc.mpc._kernels.stage_vectors`).
    """

    def __init__(
        self, qp: CondensedLBMPC, A: FloatArray, B: FloatArray, k: FloatArray, K: FloatArray,
        Q: FloatArray, R: FloatArray, P: FloatArray, groups: list[Group],
    ) -> None:
        self.qp = qp
        self.groups = groups
        n, m, N = qp.n, qp.m, qp.N
        G = len(groups)
        self.G = G
        ma, nta = groups[0][1].size, groups[0][2].size
        npd = max(max(g[0].size for g in groups), 1)
        self.n_p, self.m_a, self.nt_a = npd, ma, nta
        subs: list[CondensedLBMPC] = []
        SQ = np.zeros((G, npd, npd))
        SP = np.zeros((G, npd, npd))
        # Each group's padded nominal model, gain and weights (stacked, read-only below).
        pads = {"A": np.zeros((G, npd, npd)), "B": np.zeros((G, npd, ma)),
                "k": np.zeros((G, npd)), "K": np.zeros((G, ma, npd)),
                "Q": np.zeros((G, npd, npd)), "R": np.zeros((G, ma, ma)),
                "P": np.zeros((G, npd, npd))}
        for a, (S, I_, _T) in enumerate(groups):
            na = S.size
            Ap = np.zeros((npd, npd))
            Ap[:na, :na] = A[np.ix_(S, S)]
            Bp = np.zeros((npd, ma))
            Bp[:na] = B[np.ix_(S, I_)]
            kp = np.zeros(npd)
            kp[:na] = k[S]
            Kp = np.zeros((ma, npd))
            Kp[:, :na] = K[np.ix_(I_, S)]
            Qp = np.zeros((npd, npd))
            Qp[:na, :na] = Q[np.ix_(S, S)]
            Pp = np.zeros((npd, npd))
            Pp[:na, :na] = P[np.ix_(S, S)]
            for key, val in (("A", Ap), ("B", Bp), ("k", kp), ("K", Kp), ("Q", Qp),
                             ("R", R[np.ix_(I_, I_)]), ("P", Pp)):
                pads[key][a] = val
            nom = nominal_prediction(Ap, Bp, kp, Kp, N)
            width = N * npd + N * ma + nta
            empty = ConstraintRows(np.zeros((0, width)), np.zeros(0), np.zeros(0), ())
            sub = CondensedLBMPC(nom, Qp, R[np.ix_(I_, I_)], Pp, nta, qp.theta_weight, empty)
            if not sub.structured:
                raise ValueError("the per-group nominal maps are not block Toeplitz")
            subs.append(sub)
            # √2 S_Q, √2 S_P: W₁ and V are kept scaled by √2, so that products of
            # two of them are 2W₁'W₁ (the Hessian) and −2V'W₁ (the cost map) directly.
            SQ[a] = _SQRT2 * psd_sqrt(Qp, "Q")
            SP[a] = _SQRT2 * psd_sqrt(Pp, "P")
        self._SQ, self._SP = SQ, SP
        for val in pads.values():
            val.setflags(write=False)
        #: Padded per-group data, stacked over the groups (read-only): nominal model
        #: ``A`` (G, n_p, n_p), ``B`` (G, n_p, m_a), ``k`` (G, n_p), prediction gain ``K``
        #: (G, m_a, n_p) and weights ``Q``, ``R``, ``P``.
        self.padded: dict[str, FloatArray] = pads
        s0 = subs[0]
        nv = s0.n_var
        self.n_var_a = nv
        Nn, Nm = N * npd, N * ma
        # ǔ_j of each group on (x̂_g, c_0, 1): input of the learned recursion.
        cols = np.r_[np.arange(npd + ma), npd + Nm]
        self._Gr = np.ascontiguousarray(np.stack([s_.input_map[:, :, cols] for s_ in subs]))
        # Constant rows of √2 [W₁ | −V] (ǔ rows, θ rows) on (μ_g | e_g), e_g =
        # (x̂_g, 1, x_s,g, u_s,g, θ_sp,g): their part of the Hessian and of Cvt.
        ne = 2 * npd + 1 + ma + nta
        self.n_e = ne
        nr = Nm + nta
        WV = np.zeros((G, nr, nv + ne))
        for a, s_ in enumerate(subs):
            WV[a, :, :nv] = s_.W1[Nn:]
            tm = s_.target_maps()
            V = WV[a, :, nv:]  # −V
            V[:Nm, :npd] = -tm.Vx[Nn:]
            V[:Nm, npd] = -tm.v0[Nn:]
            V[:Nm, 2 * npd + 1 : 2 * npd + 1 + ma] = -tm.Vus
            V[Nm:, 2 * npd + 1 + ma :] = -tm.sqrt_eps * np.eye(nta)
        WV *= _SQRT2
        X = np.matmul(WV.transpose(0, 2, 1), WV[:, :, :nv])
        self._H_const = np.ascontiguousarray(X[:, :nv])
        self._C_const = np.ascontiguousarray(X[:, nv:])
        self._H = self._H_const.copy()  # (G, nv, nv): DAQP reads each block in place
        # State rows of √2 W₁ and of −√2 V on (x̂_g, 1, x_s,g), per stage (refreshed).
        self._SG = np.zeros((G, 2, N + 1, ma, npd))
        self._NV = np.zeros((G, N, npd, 2 * npd + 1))
        # Each group's learned block of the last refresh (NaN: none yet), and how often
        # each group's Hessian changed: a solver pushes H only for the groups that moved.
        self._blocks = np.full((G, npd, npd + ma + 1), np.nan)
        self._hessian_versions = np.zeros(G, dtype=np.int64)
        S_idx = np.full((G, npd), -1, dtype=np.int64)
        I_idx = np.empty((G, ma), dtype=np.int64)
        T_idx = np.empty((G, nta), dtype=np.int64)
        for a, (S, I_, T_) in enumerate(groups):
            S_idx[a, : S.size] = S
            I_idx[a] = I_
            T_idx[a] = T_
        self._S_idx, self._I_idx, self._T_idx = S_idx, I_idx, T_idx
        # μ of the full QP ↔ the stacked (G, nv) per-group μ.
        mu_idx = np.empty((G, nv), dtype=np.intp)
        for a, (_S, I_, T_) in enumerate(groups):
            mu_idx[a, :Nm] = (np.arange(N)[:, None] * m + I_[None, :]).ravel()
            mu_idx[a, Nm:] = N * m + T_
        self._mu_idx = mu_idx
        inv = np.empty(qp.n_var, dtype=np.intp)
        inv[mu_idx.ravel()] = np.arange(G * nv)
        self._mu_inv = inv  # μ = (stacked μ_g).ravel()[inv]
        # --- constraint rows of the full QP per group ------------------------------
        self.rows = self.row_groups(qp, groups)
        self.r_max = max(max(r_.size for r_ in self.rows), 1)
        U_b = np.zeros((G, self.r_max, nv))
        E_b = np.zeros((G, self.r_max, n))
        lo_b = np.zeros((G, self.r_max))
        hi_b = np.zeros((G, self.r_max))
        q = qp.n_shift
        Slo_b = np.zeros((G, self.r_max, q))
        Shi_b = np.zeros((G, self.r_max, q))
        qr = qp.row_data()
        for a, r_ in enumerate(self.rows):
            U_b[a, : r_.size] = qp.U[np.ix_(r_, mu_idx[a])]
            E_b[a, : r_.size] = qr.E[r_]
            lo_b[a, : r_.size] = qr.lo[r_]
            hi_b[a, : r_.size] = qr.hi[r_]
            Slo_b[a, : r_.size] = qr.S_lo[r_]
            Shi_b[a, : r_.size] = qr.S_hi[r_]
        self.U_b = U_b
        self._E_b, self._lo_b, self._hi_b = E_b, lo_b, hi_b
        self._Slo_b, self._Shi_b = Slo_b, Shi_b
        self._n_rows = np.array([r_.size for r_ in self.rows], dtype=np.int64)
        # Private writable copies (one kernel specialisation, see _kernels.owned).
        self._fixed = tuple(_k.owned(a) for a in qp.row_data(fixed=True))
        self._zero_delta = np.zeros(q)

    @staticmethod
    def row_groups(qp: CondensedLBMPC, groups: list[Group]) -> list[np.ndarray]:
        """The rows of ``qp.U`` of each group (ValueError if a row touches two)."""
        N, m = qp.N, qp.m
        col_group = np.empty(qp.n_var, dtype=np.intp)
        for a, (_S, I_, T_) in enumerate(groups):
            col_group[(np.arange(N)[:, None] * m + I_[None, :]).ravel()] = a
            col_group[N * m + T_] = a
        rows: list[list[int]] = [[] for _ in groups]
        for r, row in enumerate(qp.U):
            gs = set(col_group[np.flatnonzero(row)].tolist())
            if len(gs) != 1:
                raise ValueError(f"QP row {r} couples groups {sorted(gs)}")
            rows[gs.pop()].append(r)
        return [np.array(r_, dtype=np.intp) for r_ in rows]

    # ------------------------------------------------------------------ β-dependent
    def set_learned_model(self, A_l: FloatArray, B_l: FloatArray, k_l: FloatArray) -> None:
        """The per-group :meth:`CondensedLBMPC.set_learned_model` of every group."""
        self.set_learned_block(np.concatenate((A_l, B_l, k_l[:, None]), axis=1))

    def set_learned_block(self, ABk: FloatArray) -> None:
        """:meth:`set_learned_model` from ``[A_l B_l k_l]`` as one (n, n + m + 1) array.

        Entries of A_l and B_l that link two groups are ignored (they are zero for every
        learned model: the groups were found from the patterns of A, B and the oracle).
        """
        _k.refresh_groups(np.ascontiguousarray(ABk, dtype=np.float64), self._S_idx, self._I_idx,
                          self._Gr, self._SQ, self._SP, self._H_const, self._H, self._SG,
                          self._NV, self._blocks, self._hessian_versions)

    @property
    def hessians(self) -> FloatArray:
        """Per-group Hessians, (G, nv, nv)."""
        return self._H

    @property
    def mu_index(self) -> np.ndarray:
        """Where each group's variables sit in μ of the full QP, (G, nv), read-only:
        ``μ[mu_index[g]]`` is group g's ``μ_g``."""
        view = self._mu_idx.view()
        view.setflags(write=False)
        return view

    @property
    def group_indices(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Each group's states (G, n_p; −1 for padding), inputs (G, m_a) and θ components
        (G, nt_a) in the full system, read-only views."""
        views = []
        for a in (self._S_idx, self._I_idx, self._T_idx):
            v = a.view()
            v.setflags(write=False)
            views.append(v)
        return views[0], views[1], views[2]

    @property
    def hessian_versions(self) -> np.ndarray:
        """How many times each group's Hessian was recomputed (G,), a read-only view:
        a solver that saw version v of group g need not take its Hessian again."""
        view = self._hessian_versions.view()
        view.setflags(write=False)
        return view

    def full_qp(self, v: FloatArray, blower: FloatArray, bupper: FloatArray) -> QPData:
        """The full QP of the per-group Hessians (as last refreshed) and the per-group
        cost vectors and bounds ``v`` (G, nv), ``blower``, ``bupper`` (G, r_max) of
        :meth:`stage`, assembled in the full layout (fresh arrays)."""
        n_var = self.qp.n_var
        W = np.zeros((n_var, n_var))
        for a in range(self.G):
            W[np.ix_(self._mu_idx[a], self._mu_idx[a])] = self._H[a]
        v_full = np.zeros(n_var)
        v_full[self._mu_idx] = v
        lo = np.empty(self.qp.U.shape[0])
        hi = np.empty(self.qp.U.shape[0])
        for a, r_ in enumerate(self.rows):
            lo[r_] = blower[a, : r_.size]
            hi[r_] = bupper[a, : r_.size]
        return QPData(W, v_full, np.array(self.qp.U), lo, hi)

    # ------------------------------------------------------------------ per step
    def stage(
        self, x_hat: FloatArray, x_s: FloatArray, u_s: FloatArray, theta_sp: FloatArray,
        v_out: FloatArray, blower: FloatArray, bupper: FloatArray, tol: float,
        delta: FloatArray | None = None,
    ) -> int:
        """Per-group costs ``v_g`` and row bounds at ``x̂`` into the outputs (G, ·).

        ``delta`` is the bound-shift vector Δ of the rows (None: zero). Returns the
        :data:`lbmpc.mpc._kernels.STAGE_CROSSED` / :data:`~lbmpc.mpc._kernels.STAGE_FIXED_VIOLATED`
        flags (fixed rows checked to ``tol``).
        """
        E_f, lo_f, hi_f, Slo_f, Shi_f = self._fixed
        return int(_k.stage_vectors(
            x_hat, x_s, u_s, theta_sp, self._S_idx, self._I_idx, self._T_idx, self._C_const,
            self._SG, self._NV, v_out, self._E_b, self._lo_b, self._hi_b, self._n_rows, blower,
            bupper, E_f, lo_f, hi_f, tol, self._zero_delta if delta is None else delta,
            self._Slo_b, self._Shi_b, Slo_f, Shi_f))


class DecoupledDAQP:
    """DAQP on every group of a :class:`DecoupledQP`, answering as the full QP's solver.

    Each group is its own ``daqp.Model`` (16 variables for the quadrotor at N = 15),
    given the group's Hessian, which DAQP factors itself: at this size that is cheaper
    than the least-distance form computed outside (:class:`lbmpc.solvers.DAQPSolver`
    does that for the full QP). Each model keeps its working set (hot start) and reads
    the cost :attr:`v` and the bounds :attr:`blower`, :attr:`bupper` (written by
    :meth:`DecoupledQP.stage`) in place. :meth:`solve` returns a
    :class:`~lbmpc.solvers.QPResult` for the full QP: μ and the row multipliers in the
    full layout, the objective ``½μ'Wμ + v'μ`` summed over the groups (DAQP's values),
    the iterations summed.
    """

    name = "daqp"

    def __init__(self, dq: DecoupledQP, settings: dict[str, Any] | None = None) -> None:
        import daqp

        self.dq = dq
        G, nv, rm = dq.G, dq.n_var_a, dq.r_max
        # Checked as DAQPSolver checks them (daqp.Model ignores a name it does not know);
        # the adapter's own (least_distance) mean nothing here: DAQP factors each group.
        self._settings = {k: v for k, v in DAQPSolver.check_settings(settings or {}).items()
                          if k not in DAQPSolver.ADAPTER_SETTINGS}
        self.v = np.zeros((G, nv))
        self.bupper = np.zeros((G, rm))
        self.blower = np.zeros((G, rm))
        self.crossed = False
        self._mu_g = np.zeros((G, nv))
        # The models read these arrays (kept alive and updated in place).
        self._views: list[tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]] = []
        for a, r_ in enumerate(dq.rows):
            ra = r_.size
            self._views.append((dq.hessians[a], self.v[a], np.ascontiguousarray(dq.U_b[a, :ra]),
                                self.bupper[a, :ra], self.blower[a, :ra]))
        self._models: list[Any] = []
        # The Hessian versions the models were set up with (update() pushes newer ones).
        self._hessian_seen = np.array(dq.hessian_versions)
        for H, v, U, bu, bl in self._views:
            mdl = daqp.Model()
            if self._settings:
                mdl.settings = dict(self._settings)
            flag, _ = mdl.setup(H, v, U, bu, bl)
            if flag < 0:
                raise ValueError(f"daqp setup failed with exit flag {flag}")
            self._models.append(mdl)
        self._sense0 = [np.zeros(r_.size, dtype=np.int32) for r_ in dq.rows]
        #: Whether each group's last solve succeeded.
        self.group_ok = np.zeros(G, dtype=bool)
        #: Largest row violation of the last :meth:`recover`.
        self.last_slack = 0.0
        self._mu_inv = dq._mu_inv
        # Row multipliers: the groups' rows concatenated ↔ the rows of the full QP.
        y_inv = np.empty(dq.qp.U.shape[0], dtype=np.intp)
        y_inv[np.concatenate(dq.rows)] = np.arange(dq.qp.U.shape[0])
        self._y_inv = y_inv

    def update(self, hessian: bool) -> None:
        """Push :attr:`v`, the bounds and (if ``hessian``) the Hessians to DAQP.

        A group's Hessian is pushed only if it changed since this solver last took it
        (:attr:`DecoupledQP.hessian_versions`): DAQP refactors the group's QP on every
        new Hessian, and a learned model that moves one axis leaves the others as
        they are.
        """
        versions = self.dq.hessian_versions
        seen = self._hessian_seen
        for a, (mdl, (H, vg, _U, bu, bl)) in enumerate(zip(self._models, self._views,
                                                            strict=True)):
            if hessian and versions[a] != seen[a]:
                flag = mdl.update(H=H, f=vg, bupper=bu, blower=bl)
                seen[a] = versions[a]
            else:
                flag = mdl.update(f=vg, bupper=bu, blower=bl)
            if flag is not None and flag < 0:
                raise ValueError(f"daqp update failed with exit flag {flag}")

    def solve(self) -> QPResult:
        """Solve every group; the result of the full QP (infeasible if bounds crossed).

        Every group is solved even if one fails: :attr:`group_ok` says which succeeded
        and their solutions stay available (:meth:`assembled`, :meth:`recover`).
        """
        if self.crossed:  # as QPSolver._sanitise_bounds: never handed to DAQP
            self.group_ok[:] = False
            return QPResult(QPStatus.INFEASIBLE, None, float("nan"), 0, 0.0, self.name)
        t0 = time.perf_counter()
        out = [mdl.solve() for mdl in self._models]
        elapsed = time.perf_counter() - t0
        iters = 0
        fval = 0.0
        mu_g = self._mu_g
        failed: QPStatus | None = None
        ok = self.group_ok
        for a, r in enumerate(out):
            iters += r[3]["iterations"]
            if r[2] == 1:
                mu_g[a] = r[0]
                fval += r[1]
                ok[a] = True
                continue
            status = _STATUS.get(int(r[2]), QPStatus.NUMERICAL_ERROR)
            if status in _SUCCESS:
                mu_g[a] = r[0]
                fval += r[1]
                ok[a] = True
            else:
                ok[a] = False
                failed = failed or status
                self._models[a].update(sense=self._sense0[a])  # forget its working set
        if failed is not None:
            return QPResult(failed, None, float("nan"), int(iters), elapsed, self.name)
        # Groups in order, then back to the layout of the full QP (one gather).
        mu = mu_g.take(self._mu_inv)
        if not all_finite(mu):
            # Which groups: the others stay usable for a recovery of the bad ones.
            for a in range(self.dq.G):
                if not all_finite(mu_g[a]):
                    ok[a] = False
                    self._models[a].update(sense=self._sense0[a])
            return QPResult(QPStatus.NUMERICAL_ERROR, None, float("nan"), int(iters), elapsed,
                            self.name)
        y = np.concatenate([r[3]["lam"] for r in out]).take(self._y_inv)
        mu.setflags(write=False)
        y.setflags(write=False)
        return QPResult(status=QPStatus.OPTIMAL, x=mu, objective=float(fval),
                        iterations=int(iters), solve_time=elapsed, solver=self.name,
                        dual_rows=y, dual_bounds=None)

    def assembled(self) -> FloatArray:
        """μ of the full QP from the groups' current solutions (after :meth:`solve` and
        :meth:`recover`), a fresh array."""
        return np.asarray(self._mu_g.take(self._mu_inv), dtype=np.float64)

    def recover(self, groups: Sequence[int], weights: Sequence[FloatArray]) -> bool:
        """Solve ``groups`` with their state rows softened (:func:`~lbmpc.solvers.solve_soft_qp`).

        ``weights[a]`` are the recovery weights of group ``a``'s rows (0: a hard row).
        Uses this step's Hessians, costs and bounds; the other groups keep the solution
        of :meth:`solve`. Returns False if a soft QP fails. :attr:`last_slack` is the
        largest violation of the recovered plans.
        """
        dq = self.dq
        worst = 0.0
        for a in groups:
            ra = dq.rows[a].size
            res = solve_soft_qp(dq.hessians[a], self.v[a], dq.U_b[a, :ra], self.blower[a, :ra],
                                self.bupper[a, :ra], weights[a], solver="daqp")
            if not res.success or res.x is None or not all_finite(res.x):
                return False
            self._mu_g[a] = res.x
            worst = max(worst, res.max_violation)
        self.last_slack = worst
        return True

    def violation(self) -> float:
        """Largest violation of the group rows by the last solution (:meth:`solve`)."""
        dq = self.dq
        return float(_k.stacked_violation(dq.U_b, dq._n_rows, self._mu_g, self.blower,
                                          self.bupper))

    def reset_warm_start(self) -> None:
        """Clear every group's working set."""
        for mdl, s in zip(self._models, self._sense0, strict=True):
            mdl.update(sense=s)

    @property
    def models(self) -> list[Any]:
        """The per-group ``daqp.Model`` objects, in group order (the list itself: the
        solver uses whatever it holds, e.g. a stand-in for a failure test)."""
        return self._models

    def qp_data(self) -> QPData:
        """The full QP the groups make now, assembled (copies; for inspection, e.g. the
        benchmark's cvxpy reference), as :meth:`lbmpc.solvers.QPSolver.qp_data`."""
        return self.dq.full_qp(self.v, self.blower, self.bupper)

    # The names benchmarks/bench_step.py reads (ctrl._solver._W, ...); use qp_data().
    @property
    def _W(self) -> FloatArray:
        return self.qp_data().W

    @property
    def _v(self) -> FloatArray:
        return self.qp_data().v

    @property
    def _bL(self) -> FloatArray:
        return self.qp_data().b_L

    @property
    def _bU(self) -> FloatArray:
        return self.qp_data().b_U

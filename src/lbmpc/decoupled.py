"""Exact splitting of the condensed QP (12)–(15) over independent axes.

When the model, the weights, the prediction gain, the oracle pattern and every row of
(15) that μ can move are block diagonal over groups of (states, inputs, θ components),
the condensed QP in μ = (c, θ) is a set of independent QPs, one per group, whose
solutions together are exactly the solution of the full QP (the Hessian is block
diagonal after a permutation of μ, every constraint row touches one block, and the cost
vector of a block depends only on that block's states). The quadrotor decouples into
its two lateral axes and the vertical axis (:data:`lbmpc.quadrotor.AXES`).

:class:`DecoupledQP` keeps the per-group QPs of a :class:`~lbmpc.condensing.CondensedLBMPC`
and refreshes them *batched*: the groups are padded to the same number of states
(padding states have no dynamics, weight or constraint, so they are exactly zero in
every map) and every product of the learned-model refresh, of the cost vectors and of
DAQP's least-distance form is one stacked ``np.matmul`` over the groups. What is
returned (μ, row multipliers, objective) is laid out as for the full QP.

Only the parts that change with β or x̂ are per group; bounds, feasibility checks and
the nominal plan use the full QP as before.
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from lbmpc._validation import FloatArray
from lbmpc.condensing import CondensedLBMPC, ConstraintRows, nominal_prediction
from lbmpc.solvers import _SUCCESS, DAQPSolver, QPResult, QPStatus

__all__ = ["DecoupledDAQP", "DecoupledQP", "find_groups"]


_SQRT2 = math.sqrt(2.0)
_STATUS = DAQPSolver._STATUS


def _all_finite(a: FloatArray) -> bool:
    return math.isfinite(float(a @ a)) or bool(np.isfinite(a).all())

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
    """The per-group QPs of ``qp`` (a :class:`CondensedLBMPC`), refreshed batched.

    Parameters
    ----------
    qp : CondensedLBMPC
        The full condensed QP (bounds, fixed rows and the nominal plan stay with it).
    A, B, k, K, Q, R, P : ndarray
        Nominal model, prediction gain and weights of ``qp``.
    groups : list of (states, inputs, thetas)
        From :func:`find_groups`.
    """

    def __init__(
        self, qp: CondensedLBMPC, A: FloatArray, B: FloatArray, k: FloatArray, K: FloatArray,
        Q: FloatArray, R: FloatArray, P: FloatArray, groups: list[Group],
    ) -> None:
        self.qp = qp
        self.groups = groups
        n, m, N, nt = qp.n, qp.m, qp.N, qp.n_theta
        G = len(groups)
        self.G = G
        ma, nta = groups[0][1].size, groups[0][2].size
        npd = max(max(g[0].size for g in groups), 1)
        self.n_p, self.m_a, self.nt_a = npd, ma, nta
        subs: list[CondensedLBMPC] = []
        for S, I_, _T in groups:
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
            nom = nominal_prediction(Ap, Bp, kp, Kp, N)
            width = N * npd + N * ma + nta
            empty = ConstraintRows(np.zeros((0, width)), np.zeros(0), np.zeros(0), ())
            sub = CondensedLBMPC(nom, Qp, R[np.ix_(I_, I_)], Pp, nta, qp.theta_weight, empty)
            if not sub._toeplitz:
                raise ValueError("the per-group nominal maps are not block Toeplitz")
            subs.append(sub)
        self.subs = subs
        s0 = subs[0]
        wr = s0._T.shape[1]
        nv = s0.n_var
        self.n_var_a = nv
        Nn, Nm = N * npd, N * ma
        self._wr = wr
        # --- learned-model refresh, stacked over the groups -------------------------
        # ǔ map on (x̂, c_0, 1) plus a column that adds k_l on the constant rows:
        # T_j (j ≥ 1) starts as [ǔ_{j−1} 1_const] [B_l k_l]ᵀ, one product.
        const = (np.arange(N * wr) % wr == wr - 1).astype(np.float64)[:, None]
        self._Gr = np.stack([np.hstack([s_._Gr, const]) for s_ in subs])  # (G, N wr, m_a+1)
        size = (N + 1) * wr * npd
        self._T_flat = np.zeros(G * size + 1)
        self._T = self._T_flat[: G * size].reshape(G, N + 1, wr, npd)
        self._T[:, 0] = s0._T0  # x̃_0 = x̂; never overwritten
        self._shifts = [(sh, np.empty((G, (N + 1 - sh) * wr, npd))) for sh, _ in s0._shifts]
        self._P_bufs = (np.empty((G, npd, npd)), np.empty((G, npd, npd)))
        # √2 S_Q, √2 S_P: W₁ and V below are stored scaled by √2 (module notes).
        self._SQPt = np.stack([s_._SQPt for s_ in subs]) * _SQRT2  # (G, n_p, 2 n_p)
        size2 = (N + 1) * wr * 2 * npd
        self._src_flat = np.zeros(G * size2 + 1)
        self._src = self._src_flat[: G * size2].reshape(G, (N + 1) * wr, 2 * npd)

        def batch(idx: np.ndarray, per: int) -> np.ndarray:
            out = np.stack([np.where(idx >= per, G * per, idx + a * per) for a in range(G)])
            return np.ascontiguousarray(out)

        self._idx_M = batch(s0._idx_M, size)  # (G, N+1, n_p, w)
        self._idx_W = batch(s0._idx_W, size2)  # (G, N n_p, N m_a)
        self._idx_V = batch(s0._idx_V, size2)  # (G, N n_p, n_p + 1)
        w = npd + Nm + 1
        self._M = np.empty((G, N + 1, npd, w))
        self._Nn, self._Nm = Nn, Nm
        # WV = √2 [W₁ | −V] per group, rows (x̃_1..x̃_N | ǔ_0..ǔ_{N−1} | θ), with
        # v₁ = V e_g, e_g = (x̂_g, 1, x_s,g, u_s,g, θ_sp,g); the state rows of W₁ and the
        # (x̂, 1) columns of their V are refreshed with β. Then one product
        # WVᵀ (√2 W₁) = [2 W₁'W₁ ; −2 V'W₁] gives the Hessian W and the map of the cost
        # vector, v = −2 W₁'v₁ = (−2 V'W₁)ᵀ e_g, both contiguous per group.
        ne = 2 * npd + 1 + ma + nta
        nr = Nn + Nm + nta
        WV = np.zeros((G, nr, nv + ne))
        for a, s_ in enumerate(subs):
            WV[a, :, :nv] = s_._W1
            V = WV[a, :, nv:]  # −V
            V[:Nn, npd + 1 : 2 * npd + 1] = -s_._Vxs
            V[Nn : Nn + Nm, :npd] = -s_._Vx[Nn:]
            V[Nn : Nn + Nm, npd] = -s_._v0[Nn:]
            V[Nn : Nn + Nm, 2 * npd + 1 : 2 * npd + 1 + ma] = -s_._Vus
            V[Nn + Nm :, 2 * npd + 1 + ma :] = -s_._sqrt_eps * np.eye(nta)
        WV *= _SQRT2
        self._WV = WV
        self._nv = nv
        self._X = np.empty((G, nv + ne, nv))
        self._H = self._X[:, :nv]  # (G, nv, nv), each group's block contiguous
        self._Cvt = self._X[:, nv:]  # (G, ne, nv): v_g = e_gᵀ Cvt_g
        self._refresh_products()
        # Gathers of the per-group vectors from e = (x̂ (n), 1, x_s (n), u_s (m), θ_sp, 0).
        self._e = np.zeros(2 * n + m + nt + 2)
        self._e[n] = 1.0
        self._e_slices = (slice(0, n), slice(n + 1, 2 * n + 1),
                          slice(2 * n + 1, 2 * n + 1 + m), slice(2 * n + 1 + m, 2 * n + 1 + m + nt))
        zero_e = 2 * n + m + nt + 1
        eidx = np.full((G, ne), zero_e)
        for a, (S, I_, T_) in enumerate(groups):
            eidx[a, : S.size] = S
            eidx[a, npd] = n
            eidx[a, npd + 1 : npd + 1 + S.size] = n + 1 + S
            eidx[a, 2 * npd + 1 : 2 * npd + 1 + ma] = 2 * n + 1 + I_
            eidx[a, 2 * npd + 1 + ma :] = 2 * n + 1 + m + T_
        self._eidx = eidx
        # μ of the full QP ↔ the stacked (G, nv) per-group μ.
        mu_idx = np.empty((G, nv), dtype=np.intp)
        for a, (_S, I_, T_) in enumerate(groups):
            mu_idx[a, :Nm] = (np.arange(N)[:, None] * m + I_[None, :]).ravel()
            mu_idx[a, Nm:] = N * m + T_
        self._mu_idx = mu_idx
        inv = np.empty(qp.n_var, dtype=np.intp)
        inv[mu_idx.ravel()] = np.arange(G * nv)
        self._mu_inv = inv  # μ = (stacked μ_g).ravel()[inv]
        # --- plan: x̃ of the full state from the stacked maps ------------------------
        # z_g = (x̂_g, c_g, 1) gathered from (x̂, c, 1, 0).
        zidx = np.full((G, w), n + N * m + 1)
        for a, (S, _I, _T) in enumerate(groups):
            zidx[a, : S.size] = S
            zidx[a, npd : npd + Nm] = n + mu_idx[a, :Nm]
            zidx[a, -1] = n + N * m
        self._zidx = zidx
        self._zfull = np.zeros(n + N * m + 2)
        self._zfull[n + N * m] = 1.0
        xt_idx = np.empty((N + 1, n), dtype=np.intp)
        for a, (S, _I, _T) in enumerate(groups):
            for loc, i in enumerate(S):
                xt_idx[:, i] = a * (N + 1) * npd + np.arange(N + 1) * npd + loc
        self._xt_idx = xt_idx
        self._nx = (N + 1) * n
        self._nominal_maps = qp._plan_maps[: self._nx + N * m]
        # --- constraint rows of the full QP per group ------------------------------
        self.rows = self.row_groups(qp, groups)
        self.r_max = max(max(r_.size for r_ in self.rows), 1)
        U_b = np.zeros((G, self.r_max, nv))
        row_idx = np.zeros((G, self.r_max), dtype=np.intp)
        for a, r_ in enumerate(self.rows):
            U_b[a, : r_.size] = qp.U[np.ix_(r_, mu_idx[a])]
            row_idx[a, : r_.size] = r_
        self.U_b = U_b
        self._row_idx = row_idx
        # One gather of the padded (A_l, B_l, k_l) blocks of every group from
        # [A_l B_l k_l] (n × (n + m + 1)); padding reads A_l[i, j] for i, j in
        # different groups, which is exactly zero for every learned model (the
        # groups were found from the patterns of A and of the oracle's F).
        wm = n + m + 1
        zero_m = int(groups[0][0][0]) * wm + int(groups[1][0][0]) if groups[1][0].size else 0
        if not (groups[0][0].size and groups[1][0].size):
            raise ValueError("the first two groups need states")
        midx = np.full((G, npd, npd + ma + 1), zero_m, dtype=np.intp)
        for a, (S, I_, _T) in enumerate(groups):
            na = S.size
            midx[a, :na, :na] = S[:, None] * wm + S[None, :]
            midx[a, :na, npd : npd + ma] = S[:, None] * wm + n + I_[None, :]
            midx[a, :na, -1] = S * wm + n + m
        self._model_idx = midx
        self.have_model = False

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
        """The batched :meth:`CondensedLBMPC.set_learned_model` of every group."""
        self.set_learned_block(np.concatenate((A_l, B_l, k_l[:, None]), axis=1))

    def set_learned_block(self, ABk: FloatArray) -> None:
        """:meth:`set_learned_model` from ``[A_l B_l k_l]`` as one (n, n + m + 1) array."""
        # (G, n_p, n_p + m_a + 1), padded with an entry of A_l that is exactly zero.
        blocks = ABk.take(self._model_idx)
        npd = self.n_p
        self._set_blocks(blocks[:, :, :npd], blocks[:, :, npd:])

    def _set_blocks(self, Al: FloatArray, Bk: FloatArray) -> None:
        N, G = self.qp.N, self.G
        npd, wr = self.n_p, self._wr
        T = self._T
        np.matmul(self._Gr, Bk.transpose(0, 2, 1), out=T[:, 1:].reshape(G, N * wr, npd))
        Pt = Al.transpose(0, 2, 1)
        last = len(self._shifts) - 1
        for i, (shift, buf) in enumerate(self._shifts):
            L = N + 1 - shift
            np.matmul(T[:, :L].reshape(G, L * wr, npd), Pt, out=buf)
            T[:, shift:] += buf.reshape(G, L, wr, npd)
            if i < last:
                nxt = self._P_bufs[i % 2]
                np.matmul(Pt, Pt, out=nxt)
                Pt = nxt
        self._T_flat.take(self._idx_M, out=self._M, mode="clip")
        np.matmul(T.reshape(G, -1, npd), self._SQPt, out=self._src)
        Nn, Nm, nv = self._Nn, self._Nm, self._nv
        WV = self._WV
        self._src_flat.take(self._idx_W, out=WV[:, :Nn, :Nm], mode="clip")
        # −V of the state rows is +S_j (Tx_j, t_j): gathered as is.
        self._src_flat.take(self._idx_V, out=WV[:, :Nn, nv : nv + npd + 1], mode="clip")
        self._refresh_products()
        self.have_model = True

    def _refresh_products(self) -> None:
        WV = self._WV
        np.matmul(WV.transpose(0, 2, 1), WV[:, :, : self._nv], out=self._X)

    @property
    def hessians(self) -> FloatArray:
        """Per-group Hessians, (G, nv, nv)."""
        return self._H

    # ------------------------------------------------------------------ per step
    def cost(
        self, x_hat: FloatArray, x_s: FloatArray, u_s: FloatArray, theta_sp: FloatArray,
        out: FloatArray,
    ) -> float:
        """Per-group linear costs ``v_g`` into ``out`` (G, nv); returns ``‖v₁‖²``."""
        e = self._e
        sx, ss, su, st = self._e_slices
        e[sx] = x_hat
        e[ss] = x_s
        e[su] = u_s
        e[st] = theta_sp
        eb = e.take(self._eidx)[:, None, :]  # (G, 1, ne)
        np.matmul(eb, self._Cvt, out=out[:, None, :])
        v1 = np.matmul(eb, self._WV[:, :, self._nv :].transpose(0, 2, 1))  # −√2 v₁
        return 0.5 * float(np.vdot(v1, v1))

    def plan(
        self, mu: FloatArray, x_hat: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]:
        """:meth:`CondensedLBMPC.plan` with x̃ from the per-group learned maps."""
        qp = self.qp
        n, m, N = qp.n, qp.m, qp.N
        c = mu[: N * m]
        z = qp._z
        z[:n] = x_hat
        z[n:-1] = c
        nx = self._nx
        traj = self._nominal_maps @ z
        x_bar = traj[:nx].reshape(N + 1, n)
        u_plan = traj[nx:].reshape(N, m)
        zf = self._zfull
        zf[:n] = x_hat
        zf[n : n + N * m] = c
        zb = zf[self._zidx]  # (G, w)
        xt = np.matmul(self._M.reshape(self.G, -1, zb.shape[1]), zb[:, :, None])
        x_tilde = xt.ravel()[self._xt_idx]
        return c.reshape(N, m).copy(), mu[N * m :].copy(), u_plan, x_bar, x_tilde


class DecoupledDAQP:
    """DAQP on every group of a :class:`DecoupledQP`, answering as the full QP's solver.

    Each group is its own ``daqp.Model`` (16 variables for the quadrotor at N = 15),
    given the group's Hessian, which DAQP factors itself: at this size that is cheaper
    than the least-distance form computed outside (:class:`lbmpc.solvers.DAQPSolver`
    does that for the full QP). Each model keeps its working set (hot start).
    :meth:`solve` returns a :class:`~lbmpc.solvers.QPResult` for the full QP: μ and the
    row multipliers in the full layout, the objective ``½μ'Wμ + v'μ`` summed over the
    groups (DAQP's values), the iterations summed.
    """

    name = "daqp"

    def __init__(self, dq: DecoupledQP, settings: dict[str, Any] | None = None) -> None:
        import daqp

        self.dq = dq
        G, nv, rm = dq.G, dq.n_var_a, dq.r_max
        self._settings = dict(settings or {})
        self._vg = np.zeros((G, nv))
        self._bupper = np.zeros((G, rm))
        self._blower = np.zeros((G, rm))
        self._crossed = False
        # The models read these arrays (kept alive and updated in place).
        self._views: list[tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray]] = []
        for a, r_ in enumerate(dq.rows):
            ra = r_.size
            self._views.append((dq.hessians[a], self._vg[a], np.ascontiguousarray(dq.U_b[a, :ra]),
                                self._bupper[a, :ra], self._blower[a, :ra]))
        self._models: list[Any] = []
        for H, v, U, bu, bl in self._views:
            mdl = daqp.Model()
            if self._settings:
                mdl.settings = dict(self._settings)
            flag, _ = mdl.setup(H, v, U, bu, bl)
            if flag < 0:
                raise ValueError(f"daqp setup failed with exit flag {flag}")
            self._models.append(mdl)
        self._sense0 = [np.zeros(r_.size, dtype=np.int32) for r_ in dq.rows]
        self._mu_inv = dq._mu_inv
        # Row multipliers: the groups' rows concatenated ↔ the rows of the full QP.
        y_inv = np.empty(dq.qp.U.shape[0], dtype=np.intp)
        y_inv[np.concatenate(dq.rows)] = np.arange(dq.qp.U.shape[0])
        self._y_inv = y_inv
        self._last_bounds = (np.full(dq.qp.U.shape[0], -np.inf), np.full(dq.qp.U.shape[0], np.inf))

    @property
    def v(self) -> FloatArray:
        """The per-group linear costs (G, nv), written by :meth:`DecoupledQP.cost`."""
        return self._vg

    def update(self, b_L: FloatArray, b_U: FloatArray, hessian: bool) -> None:
        """Push :attr:`v`, the full-QP bounds and (if ``hessian``) the Hessians to DAQP."""
        self._crossed = bool(np.greater(b_L, b_U).any())
        if self._crossed:  # as QPSolver._sanitise_bounds: hidden from DAQP, never solved
            b_L = np.minimum(b_L, b_U)
        self._last_bounds = (b_L, b_U)
        idx = self.dq._row_idx
        b_U.take(idx, out=self._bupper)
        b_L.take(idx, out=self._blower)
        for mdl, (H, vg, _U, bu, bl) in zip(self._models, self._views, strict=True):
            if hessian:
                flag = mdl.update(H=H, f=vg, bupper=bu, blower=bl)
            else:
                flag = mdl.update(f=vg, bupper=bu, blower=bl)
            if flag is not None and flag < 0:
                raise ValueError(f"daqp update failed with exit flag {flag}")

    def solve(self) -> QPResult:
        """Solve every group; the result of the full QP."""
        if self._crossed:
            return QPResult(QPStatus.INFEASIBLE, None, float("nan"), 0, 0.0, self.name)
        t0 = time.perf_counter()
        out = [mdl.solve() for mdl in self._models]
        elapsed = time.perf_counter() - t0
        iters = sum(int(r[3]["iterations"]) for r in out)
        for r in out:
            if r[2] != 1:
                status = _STATUS.get(int(r[2]), QPStatus.NUMERICAL_ERROR)
                if status not in _SUCCESS:
                    self.reset_warm_start()
                    return QPResult(status, None, float("nan"), iters, elapsed, self.name)
        # Groups in order, then back to the layout of the full QP (one gather each).
        mu = np.concatenate([r[0] for r in out]).take(self._mu_inv)
        if not _all_finite(mu):
            self.reset_warm_start()
            return QPResult(QPStatus.NUMERICAL_ERROR, None, float("nan"), iters, elapsed,
                            self.name)
        y = np.concatenate([r[3]["lam"] for r in out]).take(self._y_inv)
        mu.setflags(write=False)
        y.setflags(write=False)
        return QPResult(status=QPStatus.OPTIMAL, x=mu, objective=float(sum(r[1] for r in out)),
                        iterations=iters, solve_time=elapsed, solver=self.name, y=y, z=None)

    def reset_warm_start(self) -> None:
        """Clear every group's working set."""
        for mdl, s in zip(self._models, self._sense0, strict=True):
            mdl.update(sense=s)

    # Full-QP views (for inspection, e.g. the benchmark's cvxpy reference): assembled.
    @property
    def _W(self) -> FloatArray:
        dq = self.dq
        W = np.zeros((dq.qp.n_var, dq.qp.n_var))
        for a in range(dq.G):
            W[np.ix_(dq._mu_idx[a], dq._mu_idx[a])] = dq.hessians[a]
        return W

    @property
    def _v(self) -> FloatArray:
        out = np.zeros(self.dq.qp.n_var)
        out[self.dq._mu_idx] = self._vg
        return out

    @property
    def _bL(self) -> FloatArray:
        return np.array(self._last_bounds[0])

    @property
    def _bU(self) -> FloatArray:
        return np.array(self._last_bounds[1])

"""The Riccati path: the condensed QP (12)–(15) solved in O(N) per step.

The per-group DAQP path (``qp_path="per_group"``, the default before this one) hands
DAQP each group's condensed Hessian: DAQP factors it and forms ``U R⁻¹`` for every row,
which grows as N³ (at N = 120 the refresh was 5.7 of the 6.1 ms of a step).
:class:`RiccatiQP` solves the same QP without ever forming the Hessian:

* **Variables.** The plan's inputs ``ǔ_j`` and θ instead of μ = (c, θ): ``c_j = ǔ_j −
  K x̄_j`` is a bijection of the variables, so the minimiser is the same point, and the
  learned cost (12) then depends on ``ǔ`` through the learned prediction (14) alone.
* **Hessian solves.** The learned cost's Hessian in ǔ is factored by the backward
  Riccati recursion once per change of the learned model, O(N n³); a solve with it is
  one backward and one forward sweep, O(N n²) (:mod:`lbmpc.mpc._riccati_kernels`).
* **Rows.** Every row of (15) is on one stage of the nominal prediction (x̄_i, ǔ_j, θ);
  all rows are evaluated by one nominal rollout, and each row's gradient in ǔ (its
  adjoint recursion) is computed once, when the controller is built.
* **Active set.** The dual method of Goldfarb and Idnani (1983), range-space form:
  the working set's ``N_A'W⁻¹N_A`` is kept with its Cholesky factor; an entering row
  costs one Riccati solve. Like DAQP it is hot-started from the previous step's working
  set, and it ends at a KKT point of the QP (tested against DAQP on the same QPs and
  against cvxpy).

Everything per step is one compiled call over all groups (:meth:`RiccatiQP.solve`).
The result (μ, the row multipliers with DAQP's sign, the objective ``½μ'Wμ + v'μ``)
is laid out as the full condensed QP's, so :class:`lbmpc.mpc.qp_paths.RiccatiQPPath`
is a drop-in :class:`~lbmpc.mpc.qp_paths.QPPath`.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from lbmpc._validation import FloatArray
from lbmpc.mpc import _riccati_kernels as _rk
from lbmpc.mpc.condensing import CondensedLBMPC
from lbmpc.solvers import QPData, QPResult, QPStatus

__all__ = ["RiccatiQP", "riccati_rows"]

#: Status codes of the kernel → :class:`lbmpc.solvers.QPStatus`.
_STATUS = {
    _rk.RICCATI_OPTIMAL: QPStatus.OPTIMAL,
    _rk.RICCATI_INFEASIBLE: QPStatus.INFEASIBLE,
    _rk.RICCATI_MAX_ITER: QPStatus.MAX_ITER,
    _rk.RICCATI_NUMERICAL: QPStatus.NUMERICAL_ERROR,
}


def riccati_rows(qp: CondensedLBMPC, dq: Any) -> dict[str, np.ndarray] | None:
    """Each group's QP rows as stage rows ``a_x'x̄_i + a_u'ǔ_j + a_θ'θ`` (padded arrays), or
    None if a row touches more than one state stage or more than one input stage.

    Keys: ``n_rows`` (G,), ``rx_stage`` (G, r_max; 0: no state term, else i = 1..N),
    ``rx`` (G, r_max, n_p), ``ru_stage`` (−1: no input term), ``ru`` (G, r_max, m_a),
    ``rt`` (G, r_max, nt_a), ``lo``, ``hi`` (bounds on the row as written, before the
    shift), ``S_lo``, ``S_hi`` (G, r_max, q), ``row_global`` (G, r_max: the row's index
    among the QP rows ``qp.U``).
    """
    N, n, m, _nt = qp.N, qp.n, qp.m, qp.n_theta
    S_idx, I_idx, T_idx = dq.group_indices
    G, npd = S_idx.shape
    ma, nta = I_idx.shape[1], T_idx.shape[1]
    rows = dq.rows
    r_max = max(max(r_.size for r_ in rows), 1)
    cons = qp.constraints
    assert cons.S_lo is not None and cons.S_hi is not None
    q = cons.S_lo.shape[1]
    out = {
        "n_rows": np.array([r_.size for r_ in rows], dtype=np.int64),
        "rx_stage": np.zeros((G, r_max), dtype=np.int64),
        "rx": np.zeros((G, r_max, npd)),
        "ru_stage": np.full((G, r_max), -1, dtype=np.int64),
        "ru": np.zeros((G, r_max, ma)),
        "rt": np.zeros((G, r_max, nta)),
        "lo": np.zeros((G, r_max)),
        "hi": np.zeros((G, r_max)),
        "S_lo": np.zeros((G, r_max, q)),
        "S_hi": np.zeros((G, r_max, q)),
        "row_global": np.zeros((G, r_max), dtype=np.int64),
    }
    qp_rows = qp.qp_rows
    for a, r_ in enumerate(rows):
        S = S_idx[a][S_idx[a] >= 0]
        for k, r in enumerate(r_):
            g = cons.G[qp_rows[r]]
            gx = g[: N * n].reshape(N, n)
            gu = g[N * n : N * n + N * m].reshape(N, m)
            gt = g[N * n + N * m :]
            xs = np.flatnonzero(np.any(gx != 0, axis=1))
            us = np.flatnonzero(np.any(gu != 0, axis=1))
            if xs.size > 1 or us.size > 1:
                return None
            # Only the group's own variables (the groups were found from these rows).
            if xs.size:
                rest = np.delete(gx[xs[0]], S)
                if np.any(rest != 0):
                    return None
                out["rx_stage"][a, k] = xs[0] + 1
                out["rx"][a, k, : S.size] = gx[xs[0], S]
            if us.size:
                if np.any(np.delete(gu[us[0]], I_idx[a]) != 0):
                    return None
                out["ru_stage"][a, k] = us[0]
                out["ru"][a, k] = gu[us[0], I_idx[a]]
            if np.any(np.delete(gt, T_idx[a]) != 0):
                return None
            out["rt"][a, k] = gt[T_idx[a]]
            out["lo"][a, k] = cons.lo[qp_rows[r]]
            out["hi"][a, k] = cons.hi[qp_rows[r]]
            out["S_lo"][a, k] = cons.S_lo[qp_rows[r]]
            out["S_hi"][a, k] = cons.S_hi[qp_rows[r]]
            out["row_global"][a, k] = r
    return out


class RiccatiQP:
    """The condensed LBMPC QP (12)–(15), split into its independent groups
    (:class:`~lbmpc.mpc.decoupled.DecoupledQP`), solved in O(N) per step.

    ``min ½μ'Wμ + v'μ`` subject to ``b_L ≤ Uμ ≤ b_U`` over μ = (c, θ) — the learned cost
    (12) and the nominal rows (15) — solved in the plan's inputs ǔ by a dual active set
    on Riccati solves (module notes). The per-step cycle is osqp-python's: the learned
    model by :meth:`set_learned` (factored at the next solve), this step's data by
    :meth:`update`, then :meth:`solve`, hot-started from the previous working set.

    Parameters
    ----------
    qp : CondensedLBMPC
        The full condensed QP (its rows and weights).
    dq : DecoupledQP
        Its groups (padded nominal data, group indices, row split).
    rows : dict
        :func:`riccati_rows` of ``qp`` and ``dq``.
    ABk : ndarray, shape (n, n + m + 1)
        The learned model ``[A+F | B+H | k+z]`` to start from.
    primal_tol : float, default 1e-9
        A row is violated when it is off by more than ``primal_tol · (1 + |value|)``.
    max_iter : int, optional
        Iterations per group and solve (default ``4 (rows + variables)``).

    Attributes
    ----------
    status : ndarray of int (G,)
        Each group's status of the last solve (``lbmpc.mpc._riccati_kernels.RICCATI_*``:
        1 optimal, −1 infeasible, −2 iteration limit, −3 numerical trouble).
    iterations : ndarray of int (G,)
        Each group's active-set iterations (row checks, additions and removals).
    objectives, violations : ndarray (G,)
        Each group's ``½μ'Wμ + v'μ`` and largest row violation.
    group_ok : ndarray of bool (G,)
        ``status == 1``.

    Examples
    --------
    >>> import numpy as np
    >>> from lbmpc.mpc.problem import lbmpc_parameters
    >>> from lbmpc.mpc.controller import LBMPCController
    >>> from lbmpc.model import LinearAffineModel, steady_state_parametrization
    >>> from lbmpc.learning.observer import LuenbergerObserver, observer_gain
    >>> model = LinearAffineModel([[1.0, 0.05], [0.0, 1.0]], [[0.00125], [0.05]],
    ...                           [[1.0, 0.0]], dt=0.05)
    >>> params = lbmpc_parameters(
    ...     model, steady_state_parametrization(model, [0]), Q=np.eye(2), R=np.eye(1),
    ...     X=([-2, -1], [2, 1]), U=([-1], [1]), D=([-1e-3, -1e-2], [1e-3, 1e-2]), horizon=10)
    >>> obs = LuenbergerObserver(model, observer_gain(model.A, model.C, [0.5, 0.6]))
    >>> ctrl = LBMPCController(params, obs)
    >>> ctrl.qp_path, ctrl.qp_solver.name
    ('riccati', 'riccati')
    >>> ctrl.reset([1.5]); u = ctrl.step([1.5], [0.0])
    >>> ctrl.last.qp_status, bool(abs(u[0]) <= 1.0), ctrl.qp_solver.iterations.tolist()
    ('optimal', True, [7])
    """

    name = "riccati"

    def __init__(self, qp: CondensedLBMPC, dq: Any, rows: dict[str, np.ndarray],
                 ABk: FloatArray, *, primal_tol: float = 1e-9,
                 max_iter: int | None = None) -> None:
        self.qp, self.dq = qp, dq
        N = qp.N
        pads = dq.padded
        G, npd = pads["A"].shape[0], pads["A"].shape[1]
        ma, nta = pads["B"].shape[2], dq.group_indices[2].shape[1]
        r_max = rows["rx"].shape[1]
        nvm = N * ma + nta
        self.n_groups = G
        f64 = np.float64

        # Private, writable, C-ordered copies of every kernel argument: a read-only array
        # is another type to numba, and its dispatch takes ~1 µs per such argument and
        # call instead of ~20 ns (measured: 7 of them cost the solve ~8 µs a step).
        def c(a: Any, dtype: type = f64) -> np.ndarray:
            return np.array(a, dtype=dtype, order="C", copy=True)

        S_idx, I_idx, T_idx = (c(a, np.int64) for a in dq.group_indices)
        n_real = np.ascontiguousarray((S_idx >= 0).sum(axis=1), dtype=np.int64)
        # Larger groups without padding: the factor's products by BLAS (refactor_dense).
        self._dense_factor = bool(npd >= _rk.DENSE_FACTOR_MIN_STATES and np.all(n_real == npd))
        A0, B0, rx, ru = c(pads["A"]), c(pads["B"]), c(rows["rx"]), c(rows["ru"])
        self._const = (
            A0, B0, c(pads["k"]), c(pads["K"]), c(pads["Q"]), c(pads["P"]), c(pads["R"]),
            float(qp.theta_weight), S_idx, I_idx, T_idx, n_real, c(rows["n_rows"], np.int64),
            c(rows["rx_stage"], np.int64), rx, c(rows["ru_stage"], np.int64), ru, c(rows["rt"]),
            c(rows["lo"]),
            c(rows["hi"]), c(rows["S_lo"]), c(rows["S_hi"]),
        )
        gu = np.zeros((G, r_max, N, ma))
        _rk.row_gradients(A0, B0, rows["n_rows"], rows["rx_stage"], rx, rows["ru_stage"], ru, gu)
        mu_idx = c(dq.mu_index, np.int64)
        self._grad = (gu, mu_idx, c(rows["row_global"], np.int64))
        # Learned model and factor.
        self._ABk = np.array(ABk, dtype=f64, order="C")
        self._model_changed = True
        self._learned = (np.zeros((G, npd, npd)), np.zeros((G, npd, ma)), np.zeros((G, npd)),
                         np.full((G, npd, npd + ma + 1), np.nan), np.zeros((G, N + 1, npd, npd)),
                         np.zeros((G, N, ma, ma)), np.zeros((G, N, ma, npd)),
                         np.zeros((G, N, ma, npd)), np.zeros((G, N + 1, npd)))
        # Working sets (hot start) and workspace.
        self._n_act = np.zeros(G, dtype=np.int64)
        self._act_row = np.zeros((G, nvm + 1), dtype=np.int64)
        self._act_side = np.zeros((G, nvm + 1))
        self._lam = np.zeros((G, nvm + 1))
        cap = nvm + 1
        self._work = (np.zeros((G, cap, N, ma)), np.zeros((G, cap, nta)),
                      np.zeros((G, cap, cap)), np.zeros((G, cap, cap)), np.zeros((2, G, r_max)),
                      np.zeros((G, r_max)), np.zeros((G, N, ma)), np.zeros((G, nta)),
                      np.zeros((G, N, ma)), np.zeros((G, N + 1, npd)),
                      np.zeros((G, N + 1, npd)),
                      np.zeros(_rk.scratch_length(N, npd, ma, nta, cap)))
        # The rows no input moves (checked at update(), before the solve).
        self._fixed = tuple(c(a) for a in qp.row_data(fixed=True))
        self.primal_tol = float(primal_tol)
        self.max_iter = int(max_iter if max_iter is not None
                            else 4 * (int(rows["n_rows"].max(initial=0)) + nvm))
        n_rows_full = qp.U.shape[0]
        self._mu = np.zeros(qp.n_var)
        self._y = np.zeros(n_rows_full)
        # Read-only properties: a compiled caller writes these arrays by address.
        self._status = np.zeros(G, dtype=np.int64)
        self._iterations = np.zeros(G, dtype=np.int64)
        self._objectives = np.zeros(G)
        self._violations = np.zeros(G)
        self._worst_violation = 0.0
        self._zero_delta = np.zeros(rows["S_lo"].shape[2])
        self._step: tuple[FloatArray, FloatArray, FloatArray, FloatArray, FloatArray] | None = None
        self._last_solve: tuple[int, int, int, float, float] | None = None
        # The per-group condensed QPs (group_qps) lag behind _ABk until asked for; the
        # version counts the learned models (for whoever else lags behind, as the full QP).
        self._groups_stale = True
        self.learned_version = 0
        self._group_buffers = (np.zeros((G, dq.n_var_a)), np.zeros((G, dq.r_max)),
                               np.zeros((G, dq.r_max)))

    # ------------------------------------------------------------------ updates
    def set_learned(self, ABk: FloatArray) -> None:
        """The learned model ``[A+F | B+H | k+z]``; factored at the next :meth:`solve`
        (only the groups whose block moved)."""
        self._ABk[...] = ABk
        self._model_changed = True
        self._groups_stale = True
        self.learned_version += 1

    def update(self, x_hat: FloatArray, x_s: FloatArray, u_s: FloatArray,
               theta_sp: FloatArray, delta: FloatArray | None) -> None:
        """This step's state estimate, target, set point and bound shift (read at
        :meth:`solve`; the arrays are not copied)."""
        self._step = (x_hat, x_s, u_s, theta_sp, self._zero_delta if delta is None else delta)

    def fixed_violation(self) -> float:
        """Largest violation of the rows no input can move at this step's x̂ and Δ
        (:meth:`update`; inf if x̂ is not finite)."""
        if self._step is None:
            raise RuntimeError("update() must be called before fixed_violation()")
        E, lo, hi, S_lo, S_hi = self._fixed
        return float(_rk.fixed_violation(E, lo, hi, S_lo, S_hi, self._step[0], self._step[4]))

    def reset_warm_start(self) -> None:
        """Forget every group's working set."""
        self._n_act[:] = 0

    # ------------------------------------------------------------------ solve
    def solve(self) -> QPResult:
        """Solve every group (one compiled call); the result laid out as the full QP's."""
        if self._step is None:
            raise RuntimeError("update() must be called before solve()")
        x_hat, x_s, u_s, theta_sp, delta = self._step
        t0 = time.perf_counter()
        gu, mu_idx, row_global = self._grad
        mu, y = self._mu, self._y
        model_changed = self._model_changed
        if model_changed and self._dense_factor:
            self.refactor_learned()
            model_changed = False  # factored: the solve only checks for a failed factor
        n_failed, first_bad, iters, objective, self._worst_violation = _rk.solve_groups(
            *self._const, gu, mu_idx, row_global, self._ABk, model_changed,
            *self._learned, x_hat, x_s, u_s, theta_sp, delta, self.primal_tol, self.max_iter,
            self._n_act, self._act_row, self._act_side, self._lam, *self._work,
            mu, y, self._status, self._iterations, self._objectives, self._violations)
        self._model_changed = False
        self._last_solve = (n_failed, first_bad, iters, objective, time.perf_counter() - t0)
        return self.last_result()

    def last_result(self) -> QPResult:
        """The result of the last solve (fresh read-only copies of μ and the row
        multipliers; their values until the next solve)."""
        if self._last_solve is None:
            raise RuntimeError("solve() has not been called yet")
        n_failed, first_bad, iters, objective, elapsed = self._last_solve
        if n_failed == 0:
            x = self._mu.copy()
            yy = self._y.copy()
            x.setflags(write=False)
            yy.setflags(write=False)
            return QPResult(QPStatus.OPTIMAL, x, objective, iters, elapsed, self.name,
                            dual_rows=yy, dual_bounds=None)
        return QPResult(_STATUS[first_bad], None, float("nan"), iters, elapsed, self.name)

    # ------------------------------------------------------------------ compiled callers
    @property
    def status(self) -> np.ndarray:
        """Each group's status of the last solve (class notes; the solver's own array)."""
        return self._status

    @property
    def iterations(self) -> np.ndarray:
        """Each group's active-set iterations of the last solve (the solver's own array)."""
        return self._iterations

    @property
    def objectives(self) -> FloatArray:
        """Each group's objective of the last solve (the solver's own array)."""
        return self._objectives

    @property
    def violations(self) -> FloatArray:
        """Each group's largest row violation of the last solve (the solver's own array)."""
        return self._violations

    @property
    def model_changed(self) -> bool:
        """Whether the learned model moved since the last factorisation (set by
        :meth:`set_learned`, cleared by a solve)."""
        return self._model_changed

    @property
    def dense_factor(self) -> bool:
        """Whether a moved model is factored by BLAS products before the compiled solve
        (groups of ≥ ``DENSE_FACTOR_MIN_STATES`` states), not inside it."""
        return self._dense_factor

    def refactor_learned(self) -> None:
        """Factor the learned model in the solver's array by BLAS products now
        (``refactor_dense``; for :attr:`dense_factor` groups, which a compiled caller's
        kernel cannot factor itself: it writes the model, calls this, then solves with the
        factor up to date). Run it with one BLAS thread."""
        c = self._const
        _rk.refactor_dense(self._ABk, c[8], c[9], *self._learned[:4], c[4], c[5], c[6],
                           *self._learned[4:])

    @property
    def learned_model(self) -> FloatArray:
        """The learned model ``[A+F | B+H | k+z]`` of the solver (its own array: read it,
        do not write it; :attr:`learned_version` counts its changes)."""
        return self._ABk

    def compiled_solve_arguments(self) -> tuple[tuple[Any, ...], tuple[Any, ...],
                                                tuple[np.ndarray, ...]]:
        """For a caller that runs the solve inside its own compiled step (the controller's
        :mod:`lbmpc.mpc._step_kernel`): ``solve_groups``'s arguments (of
        :mod:`lbmpc.mpc._riccati_kernels`) before ``model_changed`` (``head``: the
        constant data and the learned model), those after the step's data but the
        tolerance and the iteration limit (``tail``: the factor, working sets, workspace
        and outputs; the zero bound shift first), and the rows no input moves
        (``fixed``: ``fixed_violation``'s). This object's own arrays, which keep their
        identity; after such a solve, the caller hands the outcome to
        :meth:`solved_by_caller`.

        Examples
        --------
        >>> from lbmpc.quadrotor.controllers import make_quadrotor_controller
        >>> head, tail, fixed = make_quadrotor_controller("lbmpc").qp_solver.compiled_solve_arguments()
        >>> len(head), len(tail), len(fixed)
        (26, 32, 5)
        """
        gu, mu_idx, row_global = self._grad
        head = (*self._const, gu, mu_idx, row_global, self._ABk)
        tail = (*self._learned, self._zero_delta, self._n_act, self._act_row, self._act_side,
                self._lam, *self._work, self._mu, self._y, self._status, self._iterations,
                self._objectives, self._violations)
        return head, tail, self._fixed

    def solved_by_caller(self, x_hat: FloatArray, x_s: FloatArray, u_s: FloatArray,
                         theta_sp: FloatArray, delta: FloatArray | None, n_failed: int,
                         first_bad: int, iterations: int, objective: float,
                         worst_violation: float, elapsed: float, moved: bool) -> None:
        """Record a solve a compiled caller ran on :meth:`compiled_solve_arguments`: this
        step's data (as :meth:`update`; the arrays are not copied), the factor up to date,
        what ``solve_groups`` returned, ``elapsed`` seconds for :meth:`last_result`, and
        whether the caller wrote a new learned model into the solver's array first (as
        :meth:`set_learned`)."""
        self._step = (x_hat, x_s, u_s, theta_sp, self._zero_delta if delta is None else delta)
        self._model_changed = False
        if moved:
            self._groups_stale = True
            self.learned_version += 1
        self._worst_violation = worst_violation
        self._last_solve = (n_failed, first_bad, iterations, objective, elapsed)

    @property
    def group_ok(self) -> np.ndarray:
        """Whether each group's last solve succeeded (G,)."""
        ok: np.ndarray = self._status == _rk.RICCATI_OPTIMAL
        return ok

    def assembled(self) -> FloatArray:
        """μ of the full QP from the groups' last solutions (a fresh array; the entries of
        failed groups are those of their last success)."""
        return self._mu.copy()

    def write_group(self, a: int, mu_g: FloatArray) -> None:
        """Put group ``a``'s μ (layout of the group, e.g. a recovery QP's) into :meth:`assembled`."""
        self._mu[self._grad[1][a]] = mu_g

    def violation(self) -> float:
        """Largest violation of the rows by the last solution (all groups)."""
        return self._worst_violation

    def group_qps(self) -> tuple[FloatArray, FloatArray, FloatArray]:
        """This step's per-group condensed QPs in μ = (c, θ), for what needs them formed
        (a recovery QP, :meth:`qp_data`): the per-group Hessians of :attr:`dq` are brought
        to the learned model (O(N³), not on the per-step path), and the per-group cost
        vectors and bounds ``(v, blower, bupper)`` of this step are returned (arrays this
        object owns, overwritten by the next call)."""
        if self._step is None:
            raise RuntimeError("update() must be called before group_qps()")
        dq = self.dq
        if self._groups_stale:
            dq.set_learned_block(self._ABk)
            self._groups_stale = False
        v, bl, bu = self._group_buffers
        x_hat, x_s, u_s, theta_sp, delta = self._step
        dq.stage(x_hat, x_s, u_s, theta_sp, v, bl, bu, 1e-9, delta)
        return v, bl, bu

    def qp_data(self) -> QPData:
        """The full condensed QP of this step, assembled (fresh arrays; for inspection,
        e.g. the benchmark's cvxpy reference), as :meth:`lbmpc.solvers.QPSolver.qp_data`."""
        return self.dq.full_qp(*self.group_qps())

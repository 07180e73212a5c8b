"""How the controller's condensed QP is kept up to date and solved: the QP paths.

One :class:`QPPath` per controller, chosen once by :func:`make_qp_path`:
:class:`RiccatiQPPath` (the default: the per-group QPs solved in O(N) by
:class:`lbmpc.mpc.riccati.RiccatiQP`, ``"riccati"``),
:class:`CompiledQPPath` (the per-group QPs of :mod:`lbmpc.mpc.decoupled`, found by
:func:`split_qp`, refreshed by the compiled kernels and solved by DAQP: ``"per_group"``,
or ``"one_group"`` for a small QP that does not separate), or :class:`FullQPPath` /
:class:`FullLSQPath` (the full condensed QP of :mod:`lbmpc.mpc.condensing` through any
backend of :mod:`lbmpc.solvers`, QP or least-squares form: ``"full"``).

The recovery QP of the fallbacks lives here too (:meth:`QPPath.recover`): after a failed
solve, the QP with its state rows softened (exact L1 penalty, input rows hard), per group
on the compiled path (only the groups that failed), whole on the full path. The other
fallbacks (the shifted plan, the feedback law) and their order are the controller's
(:class:`lbmpc.mpc.controller.LBMPCController`).
"""

from __future__ import annotations

from typing import Any, Protocol

import numpy as np

from lbmpc._validation import FloatArray
from lbmpc.mpc._kernels import STAGE_CROSSED, STAGE_FIXED_VIOLATED
from lbmpc.mpc.condensing import CondensedLBMPC
from lbmpc.mpc.problem import LBMPCParameters, Oracle
from lbmpc.solvers import (
    QPResult,
    QPSolver,
    check_solver_settings,
    make_lsq_solver,
    make_solver,
    solve_soft_qp,
)

__all__ = [
    "ONE_GROUP_MAX_VARIABLES",
    "QP_PATHS",
    "RICCATI_MAX_GROWTH",
    "CompiledQPPath",
    "FullLSQPath",
    "FullQPPath",
    "QPPath",
    "RiccatiQPPath",
    "check_qp_path_options",
    "make_qp_path",
    "prediction_growth",
    "split_qp",
]

#: The values of ``qp_path`` (:func:`make_qp_path`).
QP_PATHS = ("auto", "riccati", "per_group", "full")

#: Largest QP (number of variables N m + n_θ) that takes the compiled path as one group
#: when it does not separate (above it the full QP through numpy is faster, measured).
ONE_GROUP_MAX_VARIABLES = 64


class QPPath(Protocol):
    """How the controller's QP is kept up to date and solved: one implementation per
    path, chosen once when the controller is built (:func:`make_qp_path`).

    ``name`` is :attr:`lbmpc.mpc.controller.LBMPCController.qp_path`: ``"per_group"`` and ``"one_group"``
    (:class:`CompiledQPPath`: the per-group QPs of :mod:`lbmpc.mpc.decoupled`, DAQP
    on each), ``"full"`` (:class:`FullQPPath`, :class:`FullLSQPath`: the full condensed
    QP through any backend of :mod:`lbmpc.solvers`, QP or least-squares form). Each step
    calls :meth:`update` once, then :meth:`solve`, and :meth:`violation` on the point;
    :meth:`set_learned` when the learned model moved, :meth:`recover` after a failure.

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
    >>> LBMPCController(params, obs).qp_path  # one group, O(N) per step
    'riccati'
    >>> LBMPCController(params, obs, qp_path="per_group").qp_path  # the same group, DAQP
    'one_group'
    >>> LBMPCController(params, obs, solver="quadprog").qp_path
    'full'
    """

    #: ``"per_group"``, ``"one_group"`` or ``"full"``.
    name: str
    #: The backend object: :class:`lbmpc.mpc.decoupled.DecoupledDAQP` or a
    #: :class:`lbmpc.solvers.QPSolver`.
    solver: Any
    #: The per-group QPs (:class:`lbmpc.mpc.decoupled.DecoupledQP`), None on the full path.
    groups: Any

    def set_learned(self, ABk: FloatArray) -> None:
        """Bring the QP to the learned model ``[A+F | B+H | k+z]`` (n, n + m + 1)."""
        ...

    def condensed(self) -> CondensedLBMPC:
        """The full condensed QP, up to date with the last :meth:`set_learned`."""
        ...

    def update(self, x_hat: FloatArray, x_s: FloatArray, u_s: FloatArray,
               theta_sp: FloatArray, delta: FloatArray | None, model_changed: bool,
               tol: float) -> bool:
        """Costs and bounds at ``x̂`` (and the Hessian if ``model_changed``) to the
        backend; whether the rows μ cannot move hold (to ``tol``)."""
        ...

    def solve(self) -> QPResult:
        """Solve the QP of the last :meth:`update` (full-QP layout)."""
        ...

    def violation(self, mu: FloatArray) -> float:
        """Largest violation of the QP rows by the solution ``mu`` of :meth:`solve`."""
        ...

    def recover(self, x_hat: FloatArray, delta: FloatArray | None, fixed_ok: bool,
                x_s: FloatArray, u_s: FloatArray,
                theta_sp: FloatArray) -> tuple[FloatArray | None, str]:
        """The recovery QP after a failed :meth:`solve` (state rows soft): μ or None,
        and a note for the info."""
        ...

    def reset_warm_start(self) -> None:
        """Forget the backend's warm (hot) start."""
        ...


class _GroupPath:
    """What the two per-group paths share: the solve, the check and the working sets of
    the groups' solver (``solver``: solve(), violation(), group_ok, assembled(),
    reset_warm_start())."""

    solver: Any
    _qp: CondensedLBMPC
    _ABk: FloatArray | None  # the learned model the full QP lags behind (None: up to date)

    def condensed(self) -> CondensedLBMPC:
        """The full QP at the learned model of the last :meth:`set_learned` (brought up to
        date here, not on the per-step path)."""
        ABk = self._ABk
        if ABk is not None:
            qp = self._qp
            n, m = qp.n, qp.m
            qp.set_learned_model(ABk[:, :n], ABk[:, n : n + m], ABk[:, n + m])
            self._ABk = None
        return self._qp

    def solve(self) -> QPResult:
        """Every group solved, the result laid out as the full QP's."""
        result: QPResult = self.solver.solve()
        return result

    def violation(self, mu: FloatArray) -> float:
        """Largest violation of the group rows by the groups' last solutions (``mu``)."""
        return float(self.solver.violation())

    def reset_warm_start(self) -> None:
        """Clear every group's working set."""
        self.solver.reset_warm_start()

    def _failed_groups(self, fixed_ok: bool) -> tuple[list[int], tuple[FloatArray | None, str]]:
        """The groups whose last solve failed, and what :meth:`recover` returns if none
        did: nothing to recover, or (x̂ outside X) the plan of the groups' QPs."""
        solver = self.solver
        bad = [a for a, ok in enumerate(solver.group_ok) if not ok]
        if bad or fixed_ok:
            return bad, (None, "")
        return bad, (solver.assembled(),
                     "recovery: x̂ outside X; the QP of the other rows is feasible")


def _recovered_note(bad: list[int], worst: float) -> str:
    names = ", ".join(str(a) for a in bad)
    return f"recovery: state rows softened in group(s) {names} (largest violation {worst:.3g})"


class CompiledQPPath(_GroupPath):
    """The per-group QPs (:class:`~lbmpc.mpc.decoupled.DecoupledQP`), refreshed by the
    compiled kernels and solved by :class:`~lbmpc.mpc.decoupled.DecoupledDAQP`
    (:class:`QPPath` ``"per_group"``, or ``"one_group"`` for a QP that does not separate).

    Parameters
    ----------
    qp : CondensedLBMPC
        The full QP (brought up to date only on :meth:`condensed`).
    groups : DecoupledQP
        Its per-group QPs, at the learned model ``ABk``.
    solver : DecoupledDAQP
        The DAQP models of the groups.
    soft_weights : ndarray
        Recovery weight of each row of ``qp.U`` (0: hard).
    ABk : ndarray
        The learned model ``[A+F | B+H | k+z]`` of ``groups``; ``qp`` is brought to it on
        the first :meth:`condensed` (it is read then, so the caller may change the array in
        place until that call).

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
    >>> ctrl = LBMPCController(params, obs, qp_path="per_group")  # one group (quadrotor: 3)
    >>> ctrl.qp_path, ctrl.qp_groups.G, type(ctrl.qp_solver).__name__
    ('one_group', 1, 'DecoupledDAQP')
    """

    def __init__(self, qp: CondensedLBMPC, groups: Any, solver: Any,
                 soft_weights: FloatArray, ABk: FloatArray) -> None:
        self.name = "per_group" if groups.G > 1 else "one_group"
        self.solver = solver
        self.groups = groups
        self._qp = qp
        self._ABk: FloatArray | None = ABk  # the model the full QP lags behind (None: none)
        self._weights = [soft_weights[r] for r in groups.rows]

    def set_learned(self, ABk: FloatArray) -> None:
        """Refresh the per-group QPs; the full QP on demand (:meth:`condensed`)."""
        self.groups.set_learned_block(ABk)
        self._ABk = ABk

    def update(self, x_hat: FloatArray, x_s: FloatArray, u_s: FloatArray,
               theta_sp: FloatArray, delta: FloatArray | None, model_changed: bool,
               tol: float) -> bool:
        """Per-group costs and bounds in place (one kernel), then the DAQP updates."""
        solver = self.solver
        flags = self.groups.stage(x_hat, x_s, u_s, theta_sp, solver.v, solver.blower,
                                  solver.bupper, tol, delta)
        solver.crossed = bool(flags & STAGE_CROSSED)
        solver.update(model_changed)
        return not flags & STAGE_FIXED_VIOLATED

    def recover(self, x_hat: FloatArray, delta: FloatArray | None, fixed_ok: bool,
                x_s: FloatArray, u_s: FloatArray,
                theta_sp: FloatArray) -> tuple[FloatArray | None, str]:
        """The groups whose QP failed, solved soft; the others keep their solution. With
        violated fixed rows (x̂ outside X) and every group feasible: the QP's plan."""
        bad, early = self._failed_groups(fixed_ok)
        if not bad:
            return early
        solver = self.solver
        if not solver.recover(bad, self._weights):
            return None, "recovery QP failed"
        return solver.assembled(), _recovered_note(bad, solver.last_slack)


class RiccatiQPPath(_GroupPath):
    """The per-group QPs solved in O(N) by :class:`~lbmpc.mpc.riccati.RiccatiQP` (the
    Riccati dual active set; :class:`QPPath` ``"riccati"``).

    The per-group condensed QPs (:class:`~lbmpc.mpc.decoupled.DecoupledQP`) are not
    refreshed per step: their Hessians are brought to the learned model only when a
    recovery QP needs them (rare) or :meth:`condensed` is asked for.

    Parameters
    ----------
    qp : CondensedLBMPC
        The full QP (brought up to date only on :meth:`condensed`).
    groups : DecoupledQP
        Its per-group QPs (their data and row split; refreshed on demand).
    solver : RiccatiQP
        The solver of the groups.
    soft_weights : ndarray
        Recovery weight of each row of ``qp.U`` (0: hard).
    ABk : ndarray
        The learned model ``[A+F | B+H | k+z]`` the solver was built with.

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
    ...     X=([-2, -1], [2, 1]), U=([-1], [1]), D=([-1e-3, -1e-2], [1e-3, 1e-2]), horizon=60)
    >>> obs = LuenbergerObserver(model, observer_gain(model.A, model.C, [0.5, 0.6]))
    >>> ctrl = LBMPCController(params, obs)  # the default path: "auto" picks it
    >>> ctrl.qp_path, type(ctrl.qp_solver).__name__
    ('riccati', 'RiccatiQP')
    """

    name = "riccati"

    def __init__(self, qp: CondensedLBMPC, groups: Any, solver: Any,
                 soft_weights: FloatArray, ABk: FloatArray) -> None:
        self.solver = solver
        self.groups = groups
        self._qp = qp
        self._ABk: FloatArray | None = None  # (condensed() follows the solver's model)
        self._condensed_version = -1
        self._weights = [soft_weights[r] for r in groups.rows]

    def set_learned(self, ABk: FloatArray) -> None:
        """The learned model to the solver (factored at the next solve)."""
        self.solver.set_learned(ABk)  # copies it

    def condensed(self) -> CondensedLBMPC:
        """The full QP at the solver's learned model (brought up to date here when the
        solver's :attr:`~lbmpc.mpc.riccati.RiccatiQP.learned_version` moved, also by a
        compiled caller that writes the model into the solver's array itself; not on the
        per-step path)."""
        solver = self.solver
        if self._condensed_version != solver.learned_version:
            qp = self._qp
            n, m = qp.n, qp.m
            ABk = solver.learned_model
            qp.set_learned_model(ABk[:, :n], ABk[:, n : n + m], ABk[:, n + m])
            self._condensed_version = solver.learned_version
        return self._qp

    def update(self, x_hat: FloatArray, x_s: FloatArray, u_s: FloatArray,
               theta_sp: FloatArray, delta: FloatArray | None, model_changed: bool,
               tol: float) -> bool:
        """This step's data to the solver; whether the fixed rows hold (to ``tol``)."""
        self.solver.update(x_hat, x_s, u_s, theta_sp, delta)
        return bool(self.solver.fixed_violation() <= tol)

    def recover(self, x_hat: FloatArray, delta: FloatArray | None, fixed_ok: bool,
                x_s: FloatArray, u_s: FloatArray,
                theta_sp: FloatArray) -> tuple[FloatArray | None, str]:
        """The groups whose QP failed, solved soft on their condensed QPs (brought to the
        learned model here); the others keep their solution."""
        bad, early = self._failed_groups(fixed_ok)
        if not bad:
            return early
        solver = self.solver
        groups = self.groups
        v, bl, bu = solver.group_qps()
        worst = 0.0
        for a in bad:
            ra = groups.rows[a].size
            res = solve_soft_qp(groups.hessians[a], v[a], groups.U_b[a, :ra], bl[a, :ra],
                                bu[a, :ra], self._weights[a], solver="daqp")
            if not res.success or res.x is None or not np.isfinite(res.x).all():
                return None, "recovery QP failed"
            solver.write_group(a, res.x)
            worst = max(worst, res.max_violation)
        return solver.assembled(), _recovered_note(bad, worst)


class FullQPPath:
    """The full condensed QP through a :class:`lbmpc.solvers.QPSolver` in the QP form
    (29)–(30) (:class:`QPPath` ``"full"``).

    Parameters
    ----------
    qp : CondensedLBMPC
        The QP (at the current learned model).
    solver : QPSolver
        Set up with its Hessian and rows.
    soft_weights : ndarray
        Recovery weight of each row of ``qp.U`` (0: hard).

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
    >>> ctrl = LBMPCController(params, obs, solver="quadprog")
    >>> ctrl.qp_path, ctrl.qp_groups is None, ctrl.qp_solver.name
    ('full', True, 'quadprog')
    """

    name = "full"
    groups = None

    def __init__(self, qp: CondensedLBMPC, solver: QPSolver, soft_weights: FloatArray) -> None:
        self.solver = solver
        self._qp = qp
        self._weights = soft_weights

    def set_learned(self, ABk: FloatArray) -> None:
        """Refresh the learned part of the condensed QP (:meth:`CondensedLBMPC.set_learned_model`)."""
        n, m = self._qp.n, self._qp.m
        self._qp.set_learned_model(ABk[:, :n], ABk[:, n : n + m], ABk[:, n + m])

    def condensed(self) -> CondensedLBMPC:
        """The condensed QP (always up to date on this path)."""
        return self._qp

    def update(self, x_hat: FloatArray, x_s: FloatArray, u_s: FloatArray,
               theta_sp: FloatArray, delta: FloatArray | None, model_changed: bool,
               tol: float) -> bool:
        """``v = −2 W₁'v₁``, the bounds (and W) to the backend, unchecked (the data were
        checked when the QP was built and x̂ is finite)."""
        qp = self._qp
        bL, bU = qp.bounds(x_hat, delta)
        v1 = qp.lsq_target(x_hat, x_s, u_s, theta_sp)
        v = -2.0 * (qp.W1.T @ v1)
        if model_changed:
            self.solver.update_unchecked(W=qp.hessian, v=v, b_L=bL, b_U=bU)
        else:
            self.solver.update_unchecked(v=v, b_L=bL, b_U=bU)
        return qp.fixed_rows_ok(x_hat, tol, delta)

    def solve(self) -> QPResult:
        """The backend's solve."""
        return self.solver.solve()

    def violation(self, mu: FloatArray) -> float:
        """Largest violation of the QP rows by ``mu`` at the bounds of :meth:`update`."""
        return self._qp.qp_rows_violation(mu)

    def recover(self, x_hat: FloatArray, delta: FloatArray | None, fixed_ok: bool,
                x_s: FloatArray, u_s: FloatArray,
                theta_sp: FloatArray) -> tuple[FloatArray | None, str]:
        """The whole QP with its state rows soft (:func:`lbmpc.solvers.solve_soft_qp`)."""
        qp = self._qp
        bL, bU = qp.bounds(x_hat, delta)
        v = -2.0 * (qp.W1.T @ qp.lsq_target(x_hat, x_s, u_s, theta_sp))
        # DAQP whatever the step's backend, as on the per-group paths: an exact active set
        # on a one-off QP. (With OSQP the soft QP's penalty 1e4 made ADMM take seconds and
        # often fail: measured 3–4 s a recovery on the quadrotor's step manoeuvre.)
        soft = solve_soft_qp(qp.hessian, v, qp.U, bL.copy(), bU.copy(), self._weights,
                             solver="daqp")
        if not soft.success:
            return None, "recovery QP failed"
        return np.asarray(soft.x), (f"recovery: state rows softened (largest violation "
                                    f"{soft.max_violation:.3g})")

    def reset_warm_start(self) -> None:
        """The backend's :meth:`~lbmpc.solvers.QPSolver.reset_warm_start`."""
        self.solver.reset_warm_start()


class FullLSQPath(FullQPPath):
    """:class:`FullQPPath` with the backend set up in the least-squares form (27)–(28)
    (:func:`lbmpc.solvers.make_lsq_solver`): ``W₁``, ``v₁`` are handed over instead of
    ``W``, ``v`` (the objective reported is ``‖W₁μ − v₁‖²``).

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
    >>> ctrl = LBMPCController(params, obs, qp_form="lsq")
    >>> ctrl.qp_path, ctrl.qp_form
    ('full', 'lsq')
    """

    def update(self, x_hat: FloatArray, x_s: FloatArray, u_s: FloatArray,
               theta_sp: FloatArray, delta: FloatArray | None, model_changed: bool,
               tol: float) -> bool:
        """``v₁``, the bounds (and ``W₁`` with its Hessian) to the backend, unchecked."""
        qp = self._qp
        bL, bU = qp.bounds(x_hat, delta)
        v1 = qp.lsq_target(x_hat, x_s, u_s, theta_sp)
        # W = 2 W₁'W₁ is the condensed Hessian, already up to date.
        self.solver.update_lsq_unchecked(W1=qp.W1 if model_changed else None, v1=v1.copy(),
                                         b_L=bL, b_U=bU, W=qp.hessian if model_changed else None)
        return qp.fixed_rows_ok(x_hat, tol, delta)


def check_qp_path_options(path: str, solver: str, qp_form: str,
                          settings: dict[str, Any] | None = None) -> None:
    """Whether QP path ``path`` takes backend ``solver`` in ``qp_form`` with ``settings``
    (the rules that do not depend on the QP; :func:`make_qp_path` checks the rest).

    ``"riccati"`` is its own solver (only the defaults: ``solver="daqp"``,
    ``qp_form="qp"``, no settings); ``"per_group"`` solves each group's QP with DAQP
    (``solver="daqp"``, ``qp_form="qp"``, no ``eps_prox``).

    Raises
    ------
    ValueError
        Naming the arguments, what the path needs and what was given.

    Examples
    --------
    >>> check_qp_path_options("full", "osqp", "lsq")
    >>> check_qp_path_options("per_group", "osqp", "qp")  # doctest: +ELLIPSIS
    Traceback (most recent call last):
    ...
    ValueError: qp_path='per_group' solves each group's QP with DAQP: ... got solver='osqp'; ...
    """
    if path not in QP_PATHS:
        raise ValueError(f"qp_path must be one of {', '.join(map(repr, QP_PATHS))}, got {path!r}")
    settings = settings or {}
    wrong = [f"{k}={v!r}" for k, v, want in (("solver", solver, "daqp"), ("qp_form", qp_form, "qp"))
             if v != want]
    full = "use qp_path='full' for that backend or form"
    if path == "riccati" and (wrong or settings):
        if settings:
            wrong.append(f"solver_settings={settings!r}")
        raise ValueError(f"qp_path='riccati' is its own solver (a Riccati recursion): it takes "
                         f"no {' and no '.join(wrong)}; leave solver='daqp' and qp_form='qp' "
                         f"(the defaults) and no solver_settings, or {full}")
    if path == "per_group" and (wrong or settings.get("eps_prox")):
        if settings.get("eps_prox"):
            wrong.append(f"eps_prox={settings['eps_prox']!r} in solver_settings")
        raise ValueError(f"qp_path='per_group' solves each group's QP with DAQP: it needs "
                         f"solver='daqp' and qp_form='qp' (the defaults), got "
                         f"{' and '.join(wrong)}; {full}, or qp_path='auto'")
    if settings and path != "riccati":
        # The backend's names and types, said here whatever path takes them (a group
        # solver that refused them would otherwise read as a QP that does not split).
        try:
            check_solver_settings(solver, settings)
        except (TypeError, ValueError) as exc:
            raise type(exc)(f"solver_settings: {exc}") from None


def make_qp_path(qp: CondensedLBMPC, params: LBMPCParameters, oracle: Oracle | None,
                 ABk: FloatArray, *, solver: str, qp_form: str, settings: dict[str, Any],
                 soft_weights: FloatArray, path: str = "auto") -> QPPath:
    """The :class:`QPPath` of a controller, its QP brought to the learned model ``ABk``.

    ``path``:

    * ``"auto"`` (default): the Riccati path (:class:`RiccatiQPPath`) when the backend is
      the default one (``solver="daqp"``, ``qp_form="qp"``, no settings), every row
      of (15) acts on one stage and the nominal model's growth over the horizon is at
      most :data:`RICCATI_MAX_GROWTH` (:func:`prediction_growth`); else the compiled per-group DAQP path
      (:class:`CompiledQPPath`, :func:`split_qp`) when the QP splits (or is small) and
      DAQP takes every group; else the full QP through backend ``solver`` in ``qp_form``.
    * ``"riccati"``, ``"per_group"`` (or ``"one_group"``'s compiled DAQP path) and
      ``"full"``: that path, or a ValueError saying why it does not apply.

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
    >>> qp = LBMPCController(params, obs).qp
    >>> ABk = np.hstack([model.A, model.B, model.k[:, None]])  # no learning: the nominal model
    >>> path = make_qp_path(qp, params, None, ABk, solver="daqp", qp_form="lsq", settings={},
    ...                     soft_weights=np.ones(qp.U.shape[0]))
    >>> type(path).__name__, path.name
    ('FullLSQPath', 'full')
    """
    n, m = qp.n, qp.m
    check_qp_path_options(path, solver, qp_form, settings)
    default_backend = solver == "daqp" and qp_form == "qp" and not settings
    if path == "riccati" or (path == "auto" and default_backend):
        riccati = _riccati_path(qp, params, oracle, ABk, soft_weights,
                                max_growth=RICCATI_MAX_GROWTH if path == "auto" else None)
        if riccati is not None:
            return riccati
        if path == "riccati":
            raise ValueError("qp_path='riccati' needs a QP whose rows each act on one stage "
                             "(x̄_i, ǔ_j, θ) and whose nominal maps are block Toeplitz; this "
                             "one is not: use qp_path='auto'")
    if path in ("auto", "per_group") and solver == "daqp" and qp_form == "qp" \
            and not settings.get("eps_prox"):
        groups = split_qp(qp, params, oracle)
        if groups is not None:
            from lbmpc.mpc.decoupled import DecoupledDAQP

            groups.set_learned_block(ABk)
            try:
                return CompiledQPPath(qp, groups, DecoupledDAQP(groups, settings),
                                      soft_weights, ABk)
            except ValueError:  # a group DAQP does not take: solve the full QP
                pass
    if path == "per_group":
        raise ValueError("qp_path='per_group' needs a QP that separates into groups (or is "
                         "small) and that DAQP takes; use qp_path='auto'")
    qp.set_learned_model(ABk[:, :n], ABk[:, n : n + m], ABk[:, n + m])
    bL, bU = qp.bounds(np.zeros(n))
    if qp_form == "lsq":
        W1 = qp.W1
        return FullLSQPath(qp, make_lsq_solver(solver, W1=W1, v1=np.zeros(W1.shape[0]), U=qp.U,
                                               b_L=bL, b_U=bU, **settings), soft_weights)
    return FullQPPath(qp, make_solver(solver, W=qp.hessian, v=np.zeros(qp.n_var), U=qp.U,
                                      b_L=bL, b_U=bU, **settings), soft_weights)


#: Largest growth ``max_j ‖A^j‖₂`` (j ≤ N) of the nominal model for which ``"auto"`` takes
#: the Riccati path. It works in the plan's inputs ǔ, where a row's sensitivity to ǔ grows
#: like ‖A^j‖; the condensed QP in c = ǔ − K x̄ uses the prestabilised A + BK instead. On
#: a strongly unstable model (e.g. ρ(A) = 1.5 over N = 24: growth 2·10⁴) the Riccati
#: solver's points lose digits that DAQP on the condensed QP keeps (measured with the
#: random systems of tests/test_riccati.py).
RICCATI_MAX_GROWTH = 1e3


def prediction_growth(A: FloatArray, horizon: int) -> float:
    """``max_{1 ≤ j ≤ N} ‖A^j‖₂`` of the nominal model (spectral norms)."""
    M = np.eye(A.shape[0])
    worst = 1.0
    for _ in range(int(horizon)):
        M = A @ M
        worst = max(worst, float(np.linalg.norm(M, 2)))
        if not np.isfinite(worst):
            return float("inf")
    return worst


def _riccati_path(qp: CondensedLBMPC, params: LBMPCParameters, oracle: Oracle | None,
                  ABk: FloatArray, soft_weights: FloatArray, *,
                  max_growth: float | None) -> RiccatiQPPath | None:
    """The Riccati path of ``qp``, or None if it does not apply (rows on several stages,
    maps not block Toeplitz, no rows, or a prediction growth above ``max_growth``)."""
    from lbmpc.mpc.riccati import RiccatiQP, riccati_rows

    if max_growth is not None and prediction_growth(params.model.A, qp.N) > max_growth:
        return None
    groups = split_qp(qp, params, oracle, one_group_max=None)
    if groups is None:
        return None
    rows = riccati_rows(qp, groups)
    if rows is None:
        return None
    return RiccatiQPPath(qp, groups, RiccatiQP(qp, groups, rows, ABk), soft_weights, ABk)


def split_qp(qp: CondensedLBMPC, params: LBMPCParameters, oracle: Oracle | None,
             one_group_max: int | None = ONE_GROUP_MAX_VARIABLES) -> Any:
    """A :class:`lbmpc.mpc.decoupled.DecoupledQP` of ``qp``: its independent groups, or one group
    if it does not separate and has at most :data:`ONE_GROUP_MAX_VARIABLES` variables;
    None if the compiled path does not apply (maps not block Toeplitz, no QP rows, a
    group without rows, a larger QP that does not separate).

    :func:`make_qp_path` calls it (by this module's name: replace it, e.g. with a function
    returning None, to build controllers on the full QP).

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
    >>> split_qp(ctrl.qp, ctrl.params, None).G  # does not separate, small: one group
    1
    """
    from lbmpc.mpc.decoupled import DecoupledQP, find_groups

    md = params.model
    if not qp.structured or qp.U.shape[0] == 0:
        return None
    groups = find_groups(md.A, md.B, params.K, params.Q, params.R, params.P, qp.U,
                         params.horizon, params.steady.n_theta, oracle)
    if groups is None:
        # Not separable: the whole system as one group, the compiled path, if the QP is
        # small. Measured (median step, µs, one group vs the full QP through numpy and
        # DAQPSolver's least-distance form) for (n, m, N) → variables: (2,1,20) → 21:
        # 150 vs 280; (4,1,15) → 16: 155 vs 290; (20,2,15) → 32: 646 vs 784; (10,3,15)
        # → 48: 405 vs 500; but (6,2,40) → 82: 929 vs 791; (20,5,15) → 80: 1473 vs
        # 1308; (10,3,30) → 93: 1386 vs 1072 (DAQP factoring a large Hessian itself).
        n, m, nt = md.n_states, md.n_inputs, params.steady.n_theta
        if one_group_max is not None and qp.n_var > one_group_max:
            return None
        groups = [(np.arange(n), np.arange(m), np.arange(nt))]
    try:
        if any(r.size == 0 for r in DecoupledQP.row_groups(qp, groups)):
            return None  # a group without constraint rows: nothing to gain, keep it whole
        return DecoupledQP(qp, md.A, md.B, md.k, params.K, params.Q, params.R, params.P,
                           groups)
    except ValueError:
        return None

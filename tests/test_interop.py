"""LBMPC on one's own linear system (issue 11): python-control interop, the LQR sign,
boxes as (lower, upper), the Estimator and Plant protocols, linear MPC without an oracle,
visible fallbacks and strict mode, one BLAS thread in the step."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from lbmpc import quadrotor as quad
from lbmpc.learning.dual_ekf import DualEKF, EKFTuning
from lbmpc.learning.observer import Estimator, LuenbergerObserver, check_estimator, observer_gain
from lbmpc.learning.oracle import AffineOracle, OracleEntry, OracleParameter
from lbmpc.model import LinearAffineModel, dlqr, dlqr_paper, steady_state_parametrization
from lbmpc.mpc.controller import (
    LBMPCController,
    LBMPCFallbackError,
    LBMPCFallbackWarning,
    LBMPCStrictError,
    SetpointProjectionError,
    SetpointProjectionWarning,
    StepStatus,
)
from lbmpc.mpc.problem import LBMPCParameters, lbmpc_parameters
from lbmpc.sets import Box, EmptySetError, Polytope, as_polytope
from lbmpc.simulation.closed_loop import Plant, SetpointSchedule, run_closed_loop
from lbmpc.simulation.plants import LinearAffinePlant

DT = 0.05
A_CART = [[0.0, 1.0], [0.0, -0.5]]
B_CART = [[0.0], [1.0]]
C_CART = [[1.0, 0.0]]


def cart() -> LinearAffineModel:
    return LinearAffineModel.from_continuous(A_CART, B_CART, C_CART, dt=DT)


def cart_params(model: LinearAffineModel | None = None, **kw: object) -> LBMPCParameters:
    model = cart() if model is None else model
    steady = steady_state_parametrization(model, theta_outputs=[0])
    kw.setdefault("X", ([-2.0, -1.5], [2.0, 1.5]))
    kw.setdefault("U", ([-1.0], [1.0]))
    kw.setdefault("D", ([-0.005, -0.02], [0.005, 0.02]))
    return lbmpc_parameters(model, steady, Q=np.diag([10.0, 1.0]), R=np.eye(1), horizon=20,
                            R_terminal=10 * np.eye(1), **kw)  # type: ignore[arg-type]


def luenberger(model: LinearAffineModel) -> LuenbergerObserver:
    return LuenbergerObserver(model, observer_gain(model.A, model.C, [0.5, 0.6]))


def cart_oracle() -> AffineOracle:
    return AffineOracle(2, 1, [
        OracleParameter("dB", (OracleEntry("H", 1, 0),), -0.02, 0.02),
        OracleParameter("dz", (OracleEntry("z", 1),), -0.02, 0.02),
    ])


def cart_ekf(model: LinearAffineModel, oracle: AffineOracle, *, learning: bool) -> DualEKF:
    p = oracle.n_params
    tuning = EKFTuning(Xi=[[1e-4]], P2_0=np.zeros((2, p)), P3_0=1e-5 * np.eye(p),
                       Upsilon=1e-7 * np.eye(p))
    return DualEKF(model, oracle, observer_gain(model.A, model.C, [0.5, 0.6]), tuning,
                   learning=learning)


# ------------------------------------------------------------------ LinearAffineModel


def test_model_defaults_k_zero_and_dt_none() -> None:
    m = LinearAffineModel(np.eye(2), [[0.0], [1.0]], [[1.0, 0.0]])
    np.testing.assert_array_equal(m.k, [0.0, 0.0])
    assert m.dt is None
    with pytest.raises(ValueError, match=r"LinearAffinePlant without dt=\.\.\. needs the sampling period"):
        LinearAffinePlant(m)
    assert LinearAffinePlant(m, dt=0.1).dt == 0.1
    with pytest.raises(ValueError, match="dt is required"):
        LinearAffineModel.from_continuous(A_CART, B_CART, C_CART)


def test_model_shape_errors_name_the_argument() -> None:
    with pytest.raises(ValueError, match=r"B must have shape \(2, m\), got \(3, 1\)"):
        LinearAffineModel(np.eye(2), np.zeros((3, 1)), [[1.0, 0.0]])
    with pytest.raises(ValueError, match=r"C must have shape \(p, 2\), got \(1, 3\)"):
        LinearAffineModel(np.eye(2), np.zeros((2, 1)), [[1.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match=r"k must have shape \(2,\)"):
        LinearAffineModel(np.eye(2), np.zeros((2, 1)), [[1.0, 0.0]], [1.0])


def test_from_statespace_continuous_and_discrete() -> None:
    ct = pytest.importorskip("control")
    sys = ct.ss(A_CART, B_CART, C_CART, 0)
    with pytest.raises(TypeError, match="from_statespace"):
        LinearAffineModel(ct.c2d(sys, DT))  # type: ignore[call-arg]
    # Continuous: ZOH with dt, exactly as from_continuous.
    m = LinearAffineModel.from_statespace(sys, dt=DT)
    ref = cart()
    np.testing.assert_array_equal(m.A, ref.A)
    np.testing.assert_array_equal(m.B, ref.B)
    assert m.dt == DT and not m.k.any()
    with pytest.raises(ValueError, match=r"continuous-time \(sys.dt = 0\): give dt="):
        LinearAffineModel.from_statespace(sys)
    # Discrete: its dt; python-control's ZOH agrees with ours.
    d = ct.c2d(sys, DT)
    md = LinearAffineModel.from_statespace(d)
    assert md.dt == DT
    np.testing.assert_allclose(md.A, ref.A, atol=1e-12)
    np.testing.assert_allclose(md.B, ref.B, atol=1e-12)
    with pytest.raises(ValueError, match=r"contradicts the discrete-time sys\.dt"):
        LinearAffineModel.from_statespace(d, dt=0.1)
    # Discrete with an unspecified period: dt optional.
    dt_true = ct.ss(d.A, d.B, d.C, 0, True)
    assert LinearAffineModel.from_statespace(dt_true).dt is None
    assert LinearAffineModel.from_statespace(dt_true, dt=DT).dt == DT
    # The affine term of a continuous system is discretised with it.
    mk = LinearAffineModel.from_statespace(sys, dt=DT, k=[0.0, -9.81])
    np.testing.assert_allclose(mk.k, LinearAffineModel.from_continuous(
        A_CART, B_CART, C_CART, [0.0, -9.81], DT).k)
    with pytest.raises(ValueError, match=r"sys\.D must be zero"):
        LinearAffineModel.from_statespace(ct.ss(A_CART, B_CART, C_CART, 1.0), dt=DT)
    with pytest.raises(ValueError, match="unspecified time base"):
        LinearAffineModel.from_statespace(ct.ss(A_CART, B_CART, C_CART, 0, None))
    with pytest.raises(TypeError, match="has no A, B, C, D, dt"):
        LinearAffineModel.from_statespace(object())


def test_from_statespace_twelve_states_four_inputs() -> None:
    """The issue's system size: a 12-state, 4-input discrete model, linear MPC on it."""
    ct = pytest.importorskip("control")
    rng = np.random.default_rng(3)
    sys = ct.drss(12, 6, 4)
    sys = ct.ss(sys.A * 0.9, sys.B, rng.normal(size=(6, 12)), 0, DT)
    m = LinearAffineModel.from_statespace(sys)
    assert (m.n_states, m.n_inputs, m.n_outputs, m.dt) == (12, 4, 6, DT)


# ------------------------------------------------------------------ dlqr


def test_dlqr_matches_python_control() -> None:
    ct = pytest.importorskip("control")
    rng = np.random.default_rng(7)
    for _ in range(4):
        A = rng.normal(size=(4, 4))
        B = rng.normal(size=(4, 2))
        Q = np.diag(rng.uniform(0.1, 2.0, 4))
        R = np.diag(rng.uniform(0.1, 2.0, 2))
        N = 0.05 * rng.normal(size=(4, 2))
        for cross in (None, N):
            K, S, E = dlqr(A, B, Q, R) if cross is None else dlqr(A, B, Q, R, cross)
            Kc, Sc, Ec = ct.dlqr(A, B, Q, R) if cross is None else ct.dlqr(A, B, Q, R, cross)
            np.testing.assert_allclose(K, Kc, rtol=1e-8, atol=1e-10)
            np.testing.assert_allclose(S, Sc, rtol=1e-8, atol=1e-10)
            np.testing.assert_allclose(np.sort_complex(E), np.sort_complex(Ec), atol=1e-9)
            np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(A - B @ K)),
                                       np.sort_complex(E), atol=1e-12)
        Kp, P = dlqr_paper(A, B, Q, R)
        K, S, _ = dlqr(A, B, Q, R)
        np.testing.assert_array_equal(Kp, -K)  # the same computation, negated
        np.testing.assert_array_equal(P, S)


#: The quadrotor's gains as stored before dlqr took python-control's sign (full
#: precision; docs/quadrotor-numbers.md prints them to 4 decimals).
K_LATERAL = [-1.4939168911831897, -1.0481615488394227, -0.34435823190162873, -0.11006302670571765]
K_VERTICAL = [-4.830505910278517, -3.8688673827619864]
K_BAR_LATERAL = [-0.43518338344963164, -0.4859847006965118, -0.11635749586289872,
                 -0.05372268481004742]
K_BAR_VERTICAL = [-1.389256758065308, -2.0163845714632336]


def test_quadrotor_gains_unchanged_by_the_sign_convention() -> None:
    g = quad.gains()
    # The stored gains are one machine's digits: the Riccati solve's last digits depend
    # on the LAPACK build (1.1e-13 relative apart with SciPy 1.17.1's on an AMD EPYC), so
    # 1e-12 here; the sign convention itself is checked bit for bit below.
    for K, lat, vert in ((g.K, K_LATERAL, K_VERTICAL), (g.K_bar, K_BAR_LATERAL, K_BAR_VERTICAL)):
        np.testing.assert_allclose(K[0, :4], lat, rtol=1e-12, atol=0)
        np.testing.assert_allclose(K[1, 4:8], lat, rtol=1e-12, atol=0)
        np.testing.assert_allclose(K[2, 8:], vert, rtol=1e-12, atol=0)
        assert np.count_nonzero(K) == 10  # exact zeros off the axes
    # Bit for bit the python-control-sign gain negated, axis by axis.
    m = quad.nominal_model()
    for states, inp in zip(quad.AXES, quad.AXIS_INPUTS, strict=True):
        s = np.asarray(states)
        for mult, K in ((quad.MULT_PREDICTION, g.K), (quad.MULT_TERMINAL, g.K_bar)):
            Kc, S, _ = dlqr(m.A[np.ix_(s, s)], m.B[s, inp:inp + 1], quad.Q[np.ix_(s, s)],
                            mult * quad.R[inp:inp + 1, inp:inp + 1])
            np.testing.assert_array_equal(K[inp, s], -Kc[0])
            if mult == quad.MULT_PREDICTION:
                np.testing.assert_array_equal(g.P[np.ix_(s, s)], S)


# ------------------------------------------------------------------ boxes for X, U, D


def test_sets_as_lower_upper_pairs() -> None:
    model = cart()
    ref = cart_params(model, X=Polytope.from_bounds([-2.0, -1.5], [2.0, 1.5]),
                      U=Polytope.from_bounds([-1.0], [1.0]), D=Box.symmetric([0.005, 0.02]))
    pairs = cart_params(model)
    for name in ("X", "U"):
        np.testing.assert_array_equal(getattr(pairs, name).F, getattr(ref, name).F)
        np.testing.assert_array_equal(getattr(pairs, name).h, getattr(ref, name).h)
    assert isinstance(pairs.D, Box)
    np.testing.assert_array_equal(pairs.terminal.h, ref.terminal.h)
    # The parameters' own constructor converts too.
    direct = LBMPCParameters(
        model=model, steady=ref.steady, Q=ref.Q, R=ref.R, P=ref.P, K=ref.K, K_bar=ref.K_bar,
        X=([-2.0, -1.5], [2.0, 1.5]), U=([-1.0], [1.0]),  # type: ignore[arg-type]
        D=([-0.005, -0.02], [0.005, 0.02]), terminal=ref.terminal,  # type: ignore[arg-type]
        terminal_name="omega", horizon=20)
    assert isinstance(direct.X, Polytope) and isinstance(direct.D, Box)
    # An infinite bound of X adds no row.
    assert as_polytope(([-2.0, -np.inf], [2.0, np.inf]), "X").n_rows == 2


def test_set_errors_name_the_argument() -> None:
    with pytest.raises(ValueError, match=r"X lower bound must have shape \(2,\), got \(3,\)"):
        cart_params(X=([-1.0, -1.0, -1.0], [1.0, 1.0]))
    with pytest.raises(ValueError, match=r"U upper bound must have shape \(1,\), got \(2,\)"):
        cart_params(U=([-1.0], [1.0, 2.0]))
    with pytest.raises(ValueError, match="U bounds must be finite"):
        cart_params(U=([-np.inf], [1.0]))
    with pytest.raises(EmptySetError, match=r"X is empty: lower\[1\]"):
        cart_params(X=([-1.0, 2.0], [1.0, 1.0]))
    with pytest.raises(TypeError, match=r"X must be a Polytope, a Box or a \(lower, upper\) pair"):
        cart_params(X=([-1.0], [1.0], [2.0]))
    with pytest.raises(ValueError, match="U must have dimension 1, got 2"):
        cart_params(U=Polytope.from_bounds([-1.0, -1.0], [1.0, 1.0]))


# ------------------------------------------------------------------ the Estimator protocol


class MyEstimator:
    """A user's own estimator: a Luenberger observer written out by hand."""

    def __init__(self, model: LinearAffineModel, gain: np.ndarray) -> None:
        self.model, self.gain = model, gain
        self.x_hat = np.zeros(model.n_states)

    def reset(self, x_hat0: np.ndarray) -> None:
        self.x_hat = np.array(x_hat0, dtype=float)

    def update(self, y: np.ndarray, u: np.ndarray) -> np.ndarray:
        md = self.model
        self.x_hat = md.A @ self.x_hat + md.B @ u + md.k + self.gain @ (y - md.C @ self.x_hat)
        return self.x_hat.copy()


def test_dual_ekf_luenberger_and_own_estimators_fit_the_protocol() -> None:
    model = cart()
    gain = observer_gain(model.A, model.C, [0.5, 0.6])
    for est in (cart_ekf(model, cart_oracle(), learning=True), luenberger(model),
                MyEstimator(model, gain)):
        assert isinstance(est, Estimator)
        check_estimator(est)
    import lbmpc.mpc.controller

    assert lbmpc.mpc.controller.Estimator is Estimator  # one protocol, re-exported


def test_controller_checks_the_estimator() -> None:
    params = cart_params()

    class NoUpdate:
        x_hat = np.zeros(2)

        def reset(self, x_hat0: np.ndarray) -> None: ...

    with pytest.raises(TypeError, match=r"estimator must be an Estimator .*NoUpdate has no update"):
        LBMPCController(params, NoUpdate())  # type: ignore[arg-type]
    with pytest.raises(TypeError, match="LuenbergerObserver has no beta: an oracle with parameters"):
        LBMPCController(params, luenberger(params.model), cart_oracle())
    with pytest.raises(TypeError, match="params must be LBMPCParameters"):
        LBMPCController(object(), luenberger(params.model))  # type: ignore[arg-type]


@pytest.mark.parametrize("kind", ["luenberger", "own"])
def test_controller_runs_with_a_luenberger_or_own_estimator(kind: str) -> None:
    params = cart_params()
    md = params.model
    est = luenberger(md) if kind == "luenberger" else MyEstimator(
        md, observer_gain(md.A, md.C, [0.5, 0.6]))
    ctrl = LBMPCController(params, est)
    ctrl.reset([0.0])  # the issue: a TypeError with the Luenberger observer
    plant = LinearAffinePlant(md, measurement_std=1e-4)
    traj = run_closed_loop(plant, ctrl, SetpointSchedule.constant([1.0]), 8.0, seed=1)
    assert np.all(traj.info["status"] == "optimal")
    assert abs(traj.x_true[-1, 0] - 1.0) < 0.01
    assert ctrl.beta.shape == (0,) and ctrl.last is not None and ctrl.last.beta.shape == (0,)


# ------------------------------------------------------------------ no oracle: linear MPC


def test_no_oracle_is_linear_mpc() -> None:
    """oracle=None or AffineOracle(n, m, []) gives the commands of the "linear"
    configuration (the oracle attached, β frozen at 0 in a dual EKF without learning)."""
    model = cart()
    params = cart_params(model)
    plant_h = lambda x, u: np.array([0.0, 0.01])  # noqa: E731 (an unmodelled push)
    sched = SetpointSchedule(np.array([0.0, 3.0]), np.array([[1.0], [-0.5]]))

    def fly(ctrl: LBMPCController) -> np.ndarray:
        plant = LinearAffinePlant(model, h=plant_h, measurement_std=1e-3)
        return run_closed_loop(plant, ctrl, sched, 6.0, seed=4).u

    oracle = cart_oracle()
    linear = fly(LBMPCController(params, cart_ekf(model, oracle, learning=False), oracle))
    empty = AffineOracle(2, 1, [])
    runs = {
        "luenberger, oracle=None": LBMPCController(params, luenberger(model)),
        "luenberger, empty oracle": LBMPCController(params, luenberger(model), empty),
        "dual EKF, empty oracle": LBMPCController(params, cart_ekf(model, empty, learning=True),
                                                  empty),
    }
    for name, ctrl in runs.items():
        np.testing.assert_allclose(fly(ctrl), linear, atol=1e-9, err_msg=name)
        assert ctrl.beta.shape == (0,)
    # ... while learning does change them (the comparison is not vacuous).
    lbmpc = fly(LBMPCController(params, cart_ekf(model, oracle, learning=True), oracle))
    assert np.max(np.abs(lbmpc - linear)) > 1e-4


# ------------------------------------------------------------------ the Plant protocol


class MinimalPlant:
    """Only reset, step and dt: no state, done or status."""

    dt = DT

    def __init__(self) -> None:
        self.model = cart()
        self.x = np.zeros(2)

    def reset(self) -> list[float]:
        self.x = np.zeros(2)
        return [0.0]

    def step(self, u: np.ndarray) -> list[float]:
        self.x = self.model.A @ self.x + self.model.B @ np.asarray(u)
        return [float(self.x[0])]


def test_run_closed_loop_with_a_minimal_plant() -> None:
    plant = MinimalPlant()
    assert isinstance(plant, Plant) and isinstance(LinearAffinePlant(cart()), Plant)
    params = cart_params()
    ctrl = LBMPCController(params, luenberger(params.model))
    traj = run_closed_loop(plant, ctrl, SetpointSchedule.constant([0.5]), 2.0)
    assert len(traj) == 40 and traj.meta["plant_status"] == "ok"
    assert traj.x_true.shape == (40, 2) and np.all(np.isnan(traj.x_true))
    assert traj.meta["x_final"] is None
    assert np.all(np.isfinite(traj.x_hat)) and abs(traj.y[-1, 0] - 0.5) < 0.1


# ------------------------------------------------------------------ visible fallbacks


def _linear_ctrl(**kw: object) -> LBMPCController:
    params = cart_params()
    return LBMPCController(params, luenberger(params.model), **kw)  # type: ignore[arg-type]


def test_fallbacks_warn_once_per_cause() -> None:
    ctrl = _linear_ctrl(recovery=False)
    ctrl.reset([2.5])  # outside X: no input moves x̄_1[0], every QP is infeasible
    causes = set()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(10):
            ctrl.step([2.5], [0.0])
            assert ctrl.last is not None and ctrl.last.status is not StepStatus.OPTIMAL
            causes.add((ctrl.last.status.value, ctrl.last.qp_status))
    fallback = [w for w in caught if issubclass(w.category, LBMPCFallbackWarning)]
    assert len(fallback) == len(causes) >= 1
    assert "LBMPC step fell back: fallback_feedback (qp_status infeasible)" in str(fallback[0].message)
    assert fallback[0].filename == __file__  # points at the caller of step()


@pytest.mark.parametrize("threads", [1, 2])
def test_warnings_point_at_the_caller_with_and_without_the_blas_limit(threads: int) -> None:
    threadpoolctl = pytest.importorskip("threadpoolctl")
    ctrl = _linear_ctrl()
    ctrl.reset([0.0])
    with threadpoolctl.threadpool_limits(limits=threads, user_api="blas"), \
            warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ctrl.step([0.0], [5.0])
    assert [w.filename for w in caught] == [__file__]


def test_setpoint_projection_warns_once_and_nominal_steps_are_silent() -> None:
    ctrl = _linear_ctrl()
    ctrl.reset([0.0])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for _ in range(5):
            ctrl.step([0.0], [0.5])
        assert caught == []  # optimal steps: no warning
        for _ in range(5):
            ctrl.step([0.0], [5.0])  # beyond X
    proj = [w for w in caught if issubclass(w.category, SetpointProjectionWarning)]
    assert len(proj) == 1 and "tracking its projection" in str(proj[0].message)


def test_strict_raises_after_the_step() -> None:
    ctrl = _linear_ctrl(strict=True)
    ctrl.reset([0.0])
    ctrl.step([0.0], [0.5])
    with pytest.raises(SetpointProjectionError, match="not an admissible steady state") as exc:
        ctrl.step([0.0], [5.0])
    assert exc.value.cause == "setpoint_projection" and exc.value.info is ctrl.last
    ctrl = _linear_ctrl(strict=True, recovery=False)
    ctrl.reset([2.5])
    with pytest.raises(LBMPCFallbackError) as err:
        ctrl.step([2.5], [0.0])
    assert isinstance(err.value, LBMPCStrictError)
    assert err.value.cause == "fallback_feedback (qp_status infeasible)"
    assert np.all(np.isfinite(err.value.info.u))  # the step completed
    with pytest.raises(LBMPCFallbackError):  # every time, not once
        ctrl.step([2.5], [0.0])


# ------------------------------------------------------------------ BLAS threads


class _ThreadProbe(MyEstimator):
    """Records the BLAS thread counts seen inside the controller's step."""

    seen: list[int]

    def update(self, y: np.ndarray, u: np.ndarray) -> np.ndarray:
        from threadpoolctl import threadpool_info

        self.seen = [int(i["num_threads"]) for i in threadpool_info() if i["user_api"] == "blas"]
        return super().update(y, u)


@pytest.mark.parametrize("limit", [True, False])
def test_step_runs_with_one_blas_thread_and_restores_it(limit: bool) -> None:
    threadpoolctl = pytest.importorskip("threadpoolctl")
    params = cart_params()
    md = params.model
    probe = _ThreadProbe(md, observer_gain(md.A, md.C, [0.5, 0.6]))
    ctrl = LBMPCController(params, probe, limit_blas_threads=limit)
    ctrl.reset([0.0])
    with threadpoolctl.threadpool_limits(limits=2, user_api="blas"):
        before = [int(i["num_threads"]) for i in threadpoolctl.threadpool_info()
                  if i["user_api"] == "blas"]
        if not before or max(before) < 2:
            pytest.skip("BLAS cannot use two threads here")
        ctrl.step([0.0], [0.5])
        after = [int(i["num_threads"]) for i in threadpoolctl.threadpool_info()
                 if i["user_api"] == "blas"]
    assert after == before
    assert probe.seen == ([1] * len(before) if limit else before)


# ----------------------------------------------------------------------------- review regressions


def _double_integrator():
    from lbmpc.model import LinearAffineModel

    return LinearAffineModel([[1.0, 0.1], [0.0, 1.0]], [[0.005], [0.1]], [[1.0, 0.0]], dt=0.1)


def test_a_gain_of_the_other_sign_is_refused_with_the_reason():
    """Regression: LQRController(K from lbmpc.dlqr) diverged silently (u = −K x vs u = K x)."""
    import lbmpc

    model = _double_integrator()
    K, _, _ = lbmpc.dlqr(model.A, model.B, np.eye(2), np.eye(1))
    L = lbmpc.observer_gain(model.A, model.C, [0.5, 0.6])
    steady = lbmpc.steady_state_parametrization(model, [0])
    with pytest.raises(ValueError, match=r"python-control's sign.*pass -K or lbmpc.dlqr_paper"):
        lbmpc.LQRController(model, steady, K, L, [-1.0], [1.0])
    lbmpc.LQRController(model, steady, -K, L, [-1.0], [1.0])  # the paper's sign: accepted
    with pytest.raises(ValueError, match="K must stabilise"):
        lbmpc.lbmpc_parameters(model, steady, Q=np.eye(2), R=np.eye(1), X=([-5, -2], [5, 2]),
                               U=([-1], [1]), D=([-1e-3, -1e-3], [1e-3, 1e-3]), K=K, horizon=5)


def test_an_estimator_that_learns_without_an_oracle_is_refused():
    """Regression: a DualEKF without the oracle gave linear MPC and threw its β away."""
    import lbmpc

    model = _double_integrator()
    oracle = lbmpc.AffineOracle(2, 1, [lbmpc.OracleParameter("dz", (lbmpc.OracleEntry("z", 1),),
                                                             -0.1, 0.1)])
    ekf = lbmpc.DualEKF(model, oracle, lbmpc.observer_gain(model.A, model.C, [0.5, 0.6]),
                        lbmpc.EKFTuning(Xi=[[1e-4]], P2_0=np.zeros((2, 1)), P3_0=[[1e-5]],
                                        Upsilon=[[1e-6]]))
    params = lbmpc.lbmpc_parameters(
        model, lbmpc.steady_state_parametrization(model, [0]), Q=np.eye(2), R=np.eye(1),
        X=([-5, -2], [5, 2]), U=([-1], [1]), D=([-1e-3, -1e-3], [1e-3, 1e-3]), horizon=5)
    with pytest.raises(ValueError, match="learns 1 oracle parameters but oracle is None"):
        lbmpc.LBMPCController(params, ekf)
    lbmpc.LBMPCController(params, ekf, oracle)
    with pytest.raises(ValueError, match=r"horizon must be an integer >= 1, got 2\.5"):
        lbmpc.lbmpc_parameters(
            model, lbmpc.steady_state_parametrization(model, [0]), Q=np.eye(2), R=np.eye(1),
            X=([-5, -2], [5, 2]), U=([-1], [1]), D=([-1e-3, -1e-3], [1e-3, 1e-3]), horizon=2.5)


def test_run_closed_loop_names_what_the_plant_lacks_and_takes_a_constant_setpoint():
    """Regression: run_closed_loop(object(), ...) raised AttributeError: 'object' ... 'dt'."""
    import lbmpc

    model = _double_integrator()
    ctrl = lbmpc.LQRController(model, lbmpc.steady_state_parametrization(model, [0]),
                               lbmpc.dlqr_paper(model.A, model.B, np.eye(2), np.eye(1))[0],
                               lbmpc.observer_gain(model.A, model.C, [0.5, 0.6]), [-1.0], [1.0])
    with pytest.raises(TypeError, match=r"Plant protocol.*object has no dt, reset, step"):
        lbmpc.run_closed_loop(object(), ctrl, [1.0], 1.0)
    with pytest.raises(TypeError, match="controller must have reset"):
        lbmpc.run_closed_loop(lbmpc.LinearAffinePlant(model), object(), [1.0], 1.0)
    traj = lbmpc.run_closed_loop(lbmpc.LinearAffinePlant(model), ctrl, [1.0], 10.0)
    assert traj.x_true[-1, 0] == pytest.approx(1.0, abs=1e-3)

"""The default step as one compiled call (``lbmpc.mpc._step_kernel``) against the same step
as Python between its kernels: bit for bit the same commands, infos, QP results and
estimator states, on closed loops that take every way out of the compiled call (the usual
step, a projected set point, a recovery, rejected measurements, a reset, learning
switched off and on, a replaced estimator); when the compiled call is taken and when not;
copies; the tilt-limit law.

The Python step is forced on a twin by clearing its private ``_compiled`` (the one switch
between the two; the controller takes the Python step by itself for every configuration
the compiled call does not cover, tested below through the public API).
"""

from __future__ import annotations

import copy
import dataclasses
import math
import pickle

import numpy as np
import pytest

from lbmpc import quadrotor as quad
from lbmpc.mpc import _step_kernel as sk
from lbmpc.mpc.controller import LBMPCController, LBMPCStepInfo
from lbmpc.mpc.limits import ThrustTiltLimit
from lbmpc.quadrotor.controllers import TiltLimit, make_quadrotor_controller
from lbmpc.quadrotor.faults import Dropout, FaultyPlant, Outlier, ThrustLoss
from lbmpc.quadrotor.scenarios import hover_state
from lbmpc.quadrotor.simulator import QuadrotorSimulator

FIELDS = [f.name for f in dataclasses.fields(LBMPCStepInfo) if not f.name.startswith("t_")]


def _same(a: object, b: object) -> bool:
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.shape == b.shape and np.array_equal(
            a, b, equal_nan=True)
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b


def _assert_same_step(a: LBMPCController, b: LBMPCController, where: str) -> None:
    ia, ib = a.last, b.last
    assert ia is not None and ib is not None
    for f in FIELDS:
        assert _same(getattr(ia, f), getattr(ib, f)), f"{where}: {f}"
    ra, rb = a.last_qp_result, b.last_qp_result
    assert (ra is None) == (rb is None), where
    if ra is not None and rb is not None:
        assert ra.status == rb.status and _same(ra.objective, rb.objective), where
        assert ra.iterations == rb.iterations, where
        for x, y in ((ra.x, rb.x), (ra.dual_rows, rb.dual_rows)):
            assert (x is None) == (y is None) and (x is None or np.array_equal(x, y)), where


def _twins(kind: str = "lbmpc", **options: object) -> tuple[LBMPCController, LBMPCController]:
    fast = make_quadrotor_controller(kind, **options)  # type: ignore[arg-type]
    slow = make_quadrotor_controller(kind, **options)  # type: ignore[arg-type]
    assert fast._compiled is not None
    slow._compiled = None  # the Python step (module notes)
    return fast, slow


def _count_codes(monkeypatch: pytest.MonkeyPatch) -> dict[int, int]:
    codes: dict[int, int] = {}
    kernel = sk.lbmpc_step

    def counted(*args: object) -> int:
        code = int(kernel(*args))
        codes[code] = codes.get(code, 0) + 1
        return code

    monkeypatch.setattr(sk, "lbmpc_step", counted)
    return codes


def _fly(fast: LBMPCController, slow: LBMPCController, plant: object, steps: int,
         setpoint: object, *, seed: int, nan_rate: float = 0.0, spike_rate: float = 0.0,
         events: dict[int, object] | None = None) -> dict[str, int]:
    """Fly both on ``plant`` driven by ``fast``'s commands (the same measurements for
    both), comparing every step; returns the statuses seen."""
    rng = np.random.default_rng(seed)
    y = plant.reset(hover_state(-1.0, 0.0, 1.0), seed=seed)  # type: ignore[attr-defined]
    fast.reset(y)
    slow.reset(y)
    seen: dict[str, int] = {}
    for i in range(steps):
        if events and i in events:
            events[i](fast, slow)  # type: ignore[operator]
        sp = setpoint(i) if callable(setpoint) else setpoint
        yy = np.array(y, dtype=float)
        if rng.random() < nan_rate:
            yy[rng.integers(yy.size)] = np.nan
        if rng.random() < spike_rate:
            yy[rng.integers(yy.size)] += 3.0
        with _quiet():
            u_fast = fast.step(yy, sp)
            u_slow = slow.step(yy, sp)
        assert np.array_equal(u_fast, u_slow), f"step {i}"
        _assert_same_step(fast, slow, f"step {i}")
        key = f"{fast.last.status.value}/{fast.last.estimate_status}"  # type: ignore[union-attr]
        seen[key] = seen.get(key, 0) + 1
        y = plant.step(u_fast)  # type: ignore[attr-defined]
        if getattr(plant, "done", False):
            break
    for name in ("x_hat", "beta", "P2", "P3", "state_covariance"):
        np.testing.assert_array_equal(getattr(fast.estimator, name),
                                      getattr(slow.estimator, name), err_msg=name)
    return seen


class _quiet:
    """Fallback and projection warnings are expected in these flights."""

    def __enter__(self) -> None:
        import warnings

        self._cm = warnings.catch_warnings()
        self._cm.__enter__()
        warnings.simplefilter("ignore")

    def __exit__(self, *exc: object) -> None:
        self._cm.__exit__(*exc)


def _manoeuvre(i: int) -> np.ndarray:
    return np.array([-1.0 if (i // 80) % 2 == 0 else 1.0, 0.0, 1.0])


@pytest.mark.parametrize(("kind", "options"), [
    ("lbmpc", {}), ("linear", {}), ("lbmpc", {"preset": "paper"}), ("lbmpc", {"horizon": 30}),
])
def test_the_compiled_step_is_the_python_step_bit_for_bit(
        kind: str, options: dict[str, object], monkeypatch: pytest.MonkeyPatch) -> None:
    codes = _count_codes(monkeypatch)
    fast, slow = _twins(kind, **options)
    seen = _fly(fast, slow, QuadrotorSimulator(seed=1), 400, _manoeuvre, seed=1,
                nan_rate=0.05, spike_rate=0.02)
    assert codes.get(sk.STEP_DONE, 0) >= 300, codes  # the compiled call did the flight
    assert seen.get("optimal/rejected", 0) > 0, seen  # and screened measurements


def test_every_way_out_of_the_compiled_call_is_the_python_step(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A set point outside the admissible set (projected: the Python step), a fault that
    drives the QP infeasible (the kernel's result, then the fallbacks in Python),
    dropouts and outliers (the estimator's diagnostics), learning switched off and on, a
    reset in flight, an estimator update replaced on the instance."""
    codes = _count_codes(monkeypatch)
    fast, slow = _twins("lbmpc")
    plant = FaultyPlant(QuadrotorSimulator(seed=4), [
        Dropout(start=1.0, duration=0.4, channels=(0, 4)),
        Outlier(time=2.0, channel=2, size=4.0),
        ThrustLoss(start=6.0, fraction=0.45)])

    def learning(on: bool) -> object:
        def flip(a: LBMPCController, b: LBMPCController) -> None:
            a.learning = b.learning = on
        return flip

    def reset(a: LBMPCController, b: LBMPCController) -> None:
        y0 = quad.nominal_model().C @ hover_state(0.5, 0.0, 1.2)
        a.reset(y0)
        b.reset(y0)

    def far(i: int) -> np.ndarray:
        return np.array([9.0, 0.0, 1.0]) if 40 <= i < 70 else _manoeuvre(i)

    seen = _fly(fast, slow, plant, 420, far, seed=4, nan_rate=0.02,
                events={100: learning(False), 160: learning(True), 200: reset})
    assert codes.get(sk.STEP_GENERAL, 0) >= 30, codes  # the projected set point
    assert codes.get(sk.STEP_DONE, 0) >= 200, codes
    assert codes.get(sk.STEP_SOLVED, 0) >= 1, codes  # the QP failed: fallbacks from it
    assert any(k.startswith("fallback") for k in seen), seen
    assert seen.get("optimal/rejected", 0) > 0, seen


def test_the_compiled_call_is_taken_only_where_it_covers_the_configuration() -> None:
    assert make_quadrotor_controller("lbmpc")._compiled is not None
    assert make_quadrotor_controller("linear")._compiled is not None
    # OffsetFreeEKF is a subclass of DualEKF (its own update): the Python step.
    assert make_quadrotor_controller("offset_free")._compiled is None
    assert make_quadrotor_controller("lbmpc", qp_path="per_group")._compiled is None
    assert make_quadrotor_controller("lbmpc", target="paper")._compiled is None


class _PythonTiltLimit(TiltLimit):
    """The same law, its own __call__: a Python policy the controller must call."""

    def __call__(self, x_hat: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return super().__call__(x_hat, d)


def test_a_python_input_limit_takes_the_python_step_and_gives_the_same_commands() -> None:
    fast = make_quadrotor_controller("lbmpc")
    est = make_quadrotor_controller("lbmpc").estimator
    slow = LBMPCController(fast.params, est, fast.oracle, input_limits=_PythonTiltLimit())
    assert slow._compiled is None and fast._compiled is not None
    _fly(fast, slow, QuadrotorSimulator(seed=2), 120, _manoeuvre, seed=2, nan_rate=0.05)


def test_a_replaced_estimator_or_update_is_used() -> None:
    ctrl = make_quadrotor_controller("lbmpc")
    other = make_quadrotor_controller("lbmpc").estimator
    y0 = quad.nominal_model().C @ hover_state(0.0, 0.0, 1.0)
    ctrl.reset(y0)
    ctrl.estimator = other
    other.reset(np.array(ctrl.estimator.x_hat))
    calls = []
    real = other.update

    def counted(y: object, u: object) -> object:
        calls.append(1)
        return real(y, u)

    other.update = counted  # type: ignore[method-assign]
    ctrl.step(y0, [0.0, 0.0, 1.0])
    ctrl.step(y0, [0.0, 0.0, 1.0])
    assert len(calls) == 2


def test_a_copied_compiled_controller_flies_on_alone_bit_for_bit() -> None:
    """A copy takes the addresses of its own arrays: stepping it leaves the original as
    it was, and both fly on as one controller would."""
    ctrl = make_quadrotor_controller("lbmpc")
    sim = QuadrotorSimulator(seed=5)
    y = sim.reset(hover_state(-1.0, 0.0, 1.0), seed=5)
    ctrl.reset(y)
    for i in range(30):
        y = sim.step(ctrl.step(y, _manoeuvre(i)))
    for twin in (copy.deepcopy(ctrl), copy.copy(ctrl), pickle.loads(pickle.dumps(ctrl))):
        assert twin._compiled is not None
        assert not set(twin._compiled[0].tolist()) & set(ctrl._compiled[0].tolist())
        before = ctrl.estimator.x_hat, ctrl.estimator.P3
        ys = [y + 1e-3 * k for k in range(5)]
        u_twin = [twin.step(v, _manoeuvre(40)) for v in ys]
        np.testing.assert_array_equal(ctrl.estimator.x_hat, before[0])
        np.testing.assert_array_equal(ctrl.estimator.P3, before[1])
        ref = copy.deepcopy(ctrl)
        ref._compiled = None  # the Python step from the original's state
        for a, v in zip(u_twin, ys, strict=True):
            np.testing.assert_array_equal(a, ref.step(v, _manoeuvre(40)))


def test_the_info_of_a_compiled_step_reads_copies_repr_pickles_as_any() -> None:
    ctrl = make_quadrotor_controller("lbmpc")
    y0 = quad.nominal_model().C @ hover_state(0.2, -0.1, 1.0)
    ctrl.reset(y0)
    ctrl.step(y0, [0.5, 0.0, 1.2])
    info = ctrl.last
    assert info is not None and "_snap_of" in info.__dict__
    x_hat = info.x_hat
    x_hat[:] = 99.0  # the info's own array: the plan is still the step's
    assert np.all(info.x_hat == 99.0)
    plan = info.u_plan
    twin = make_quadrotor_controller("lbmpc")
    twin._compiled = None
    twin.reset(y0)
    twin.step(y0, [0.5, 0.0, 1.2])
    np.testing.assert_array_equal(plan, twin.last.u_plan)  # type: ignore[union-attr]
    again = pickle.loads(pickle.dumps(ctrl.last))
    for f in FIELDS:
        assert _same(getattr(again, f), getattr(info, f)), f
    assert repr(dataclasses.replace(info)) == repr(info)
    assert info.F.flags.writeable is False and info.F.shape == (10, 10)


def test_the_compiled_step_s_arrays_are_what_the_kernel_takes() -> None:
    """Writable, C-ordered, of the listed dtype and ndim (a read-only array would be
    another numba type: ~1 µs of dispatch each); pack_arrays refuses anything else."""
    ctrl = make_quadrotor_controller("lbmpc")
    arrays = ctrl._compiled_arrays
    assert len(arrays) == len(sk.STATIC_ARRAYS)
    assert sk.pack_arrays(arrays) is not None
    frozen = list(arrays)
    frozen[0] = frozen[0].copy()
    frozen[0].setflags(write=False)
    assert sk.pack_arrays(tuple(frozen)) is None
    wrong = list(arrays)
    wrong[0] = np.asfortranarray(np.zeros((3, 4)))
    assert sk.pack_arrays(tuple(wrong)) is None
    assert sk.pack_arrays(arrays[:-1]) is None
    for arg in ctrl.qp_solver.compiled_solve_arguments()[0]:
        assert not isinstance(arg, np.ndarray) or arg.flags.writeable


def test_the_estimator_s_arrays_keep_their_identity() -> None:
    est = make_quadrotor_controller("lbmpc").estimator
    before = [id(a) for a in est.compiled_update_arguments()]
    est.reset(np.zeros(10), np.full(12, 1e-3))
    est.learning = False
    est.learning = True
    assert [id(a) for a in est.compiled_update_arguments()] == before


@pytest.mark.parametrize("seed", range(3))
def test_the_compiled_tilt_law_is_the_python_one_bit_for_bit(seed: int) -> None:
    rng = np.random.default_rng(seed)
    lim = TiltLimit(reserve=float(rng.uniform(0, 0.3)), min_command=float(rng.uniform(0, 0.2)))
    lo, hi = np.empty(3), np.empty(3)
    for d2 in np.concatenate([rng.normal(0.0, 4.0, 200), [-9.0, -1e9, 14.0, 1e9, 0.0]]):
        d = np.array([0.0, 0.0, d2])
        sk.thrust_tilt_bounds(lim.law(), np.array(lim.tilt_inputs, dtype=np.int64), d, lo, hi)
        a, b = lim(np.zeros(10), d)
        np.testing.assert_array_equal(lo, a)
        np.testing.assert_array_equal(hi, b)


def test_the_tilt_limit_is_the_former_law() -> None:
    """TiltLimit as a ThrustTiltLimit: the formula it had (the quadrotor's numbers)."""
    from lbmpc.quadrotor.vehicle import HOVER_THRUST, U_UPPER

    lim = TiltLimit()
    for d2 in (-5.0, 0.0, 1.0, 3.0, 20.0):
        hover_ = max(HOVER_THRUST - d2, 1e-9)
        ratio = 1.05 * hover_ / float(U_UPPER[2])
        c = (min(float(U_UPPER[0]), max(math.acos(math.sqrt(ratio)) / 0.71, math.radians(5)))
             if ratio < 1.0 else math.radians(5))
        lo, hi = lim(np.zeros(10), np.array([0.0, 0.0, d2]))
        assert hi.tolist() == [c, c, math.inf] and lo.tolist() == [-c, -c, -math.inf]


@pytest.mark.parametrize(("options", "error", "match"), [
    ({"thrust_input": 1.5}, TypeError, "thrust_input must be an int"),
    ({"tilt_inputs": ()}, TypeError, "tilt_inputs must be a non-empty tuple"),
    ({"tilt_inputs": (0, 2)}, ValueError, "thrust_input 2 is also a tilt input"),
    ({"thrust_input": -1}, ValueError, "indices of u"),
    ({"thrust_max": 0.0}, ValueError, "thrust_max must be > 0"),
    ({"reserve": -0.1}, ValueError, "reserve must be >= 0"),
    ({"hover_command": float("nan")}, ValueError, "hover_command must be finite"),
    ({"command_max": "big"}, TypeError, "command_max must be a number"),
])
def test_the_tilt_law_refuses_bad_numbers(options: dict[str, object], error: type,
                                          match: str) -> None:
    base: dict[str, object] = {"thrust_input": 2, "tilt_inputs": (0, 1),
                               "hover_command": 9.0, "thrust_max": 18.0, "command_max": 0.35,
                               "reserve": 0.05, "tilt_per_command": 0.71, "min_command": 0.08}
    with pytest.raises(error, match=match):
        ThrustTiltLimit(**{**base, **options})  # type: ignore[arg-type]


def test_a_compiled_step_that_does_not_build_leaves_the_python_step_with_a_warning(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Regression guard: a numba that cannot compile the one-call step (it uses numba's
    extension API) must not stop a controller from being built."""
    from lbmpc.mpc.controller import LBMPCWarning

    def broken(*args: object) -> int:
        raise TypeError("no such intrinsic")

    monkeypatch.setattr(sk, "lbmpc_step", broken)
    with pytest.warns(LBMPCWarning, match="not available .*TypeError: no such intrinsic"):
        ctrl = make_quadrotor_controller("lbmpc")
    assert ctrl._compiled is None
    y0 = quad.nominal_model().C @ hover_state(0.0, 0.0, 1.0)
    ctrl.reset(y0)
    assert np.all(np.isfinite(ctrl.step(y0, [0.0, 0.0, 1.0])))


@pytest.mark.parametrize("bad", [[np.nan, 0.0, 1.0], [0.0, np.inf, 1.0]])
def test_a_non_finite_set_point_raises_as_before(bad: list[float]) -> None:
    fast, slow = _twins("lbmpc")
    y0 = quad.nominal_model().C @ hover_state(0.0, 0.0, 1.0)
    messages = []
    for c in (fast, slow):
        c.reset(y0)
        with pytest.raises(ValueError, match="setpoint") as err:
            c.step(y0, np.array(bad))
        messages.append(str(err.value))
    assert messages[0] == messages[1]
    for c in (fast, slow):  # and the controller flies on
        c.step(y0, [0.0, 0.0, 1.0])
    _assert_same_step(fast, slow, "after the error")


@pytest.mark.parametrize("y", [[0.0] * 5, np.zeros(5, dtype=np.int64), np.zeros((5, 2))[:, 0]])
def test_measurements_of_any_array_like_take_the_same_step(y: object) -> None:
    fast, slow = _twins("lbmpc")
    y0 = quad.nominal_model().C @ hover_state(0.0, 0.0, 1.0)
    for c in (fast, slow):
        c.reset(y0)
        c.step(y, [0.1, 0.0, 1.0])
    _assert_same_step(fast, slow, "array-like y")
    frozen = np.array(y0)
    frozen.setflags(write=False)
    for c in (fast, slow):
        c.step(frozen, frozen[:3] * 0 + np.array([0.1, 0.0, 1.0]))
    _assert_same_step(fast, slow, "read-only y")


# ------------------------------------------------------------------ review regressions
class _Wrap:
    """Delegates to a DualEKF (an Estimator, not a DualEKF)."""

    def __init__(self, inner: object) -> None:
        self.inner = inner

    def __getattr__(self, name: str) -> object:
        if name == "inner":  # not set yet (unpickling)
            raise AttributeError(name)
        return getattr(self.inner, name)


def test_a_copy_of_a_controller_with_a_replaced_estimator_uses_that_estimator() -> None:
    """Regression (review B1): a copy rebuilt the compiled step for whatever estimator was
    installed: a DualEKF subclass's update was never called; a duck-typed estimator made
    the copy raise AttributeError."""
    from lbmpc.learning.dual_ekf import DualEKF

    calls = []

    class Logging(DualEKF):
        def update(self, y: object, u: object) -> object:  # type: ignore[override]
            calls.append(1)
            return super().update(y, u)  # type: ignore[arg-type]

    ctrl = make_quadrotor_controller("lbmpc")
    sub = copy.deepcopy(ctrl.estimator)
    sub.__class__ = Logging
    ctrl.estimator = sub
    y0 = quad.nominal_model().C @ hover_state(0.0, 0.0, 1.0)
    ctrl.reset(y0)
    ctrl.step(y0, [0.0, 0.0, 1.0])
    twin = copy.deepcopy(ctrl)
    assert twin._compiled is None
    calls.clear()
    twin.step(y0, [0.0, 0.0, 1.0])
    twin.step(y0, [0.0, 0.0, 1.0])
    assert len(calls) == 2

    ctrl = make_quadrotor_controller("lbmpc")
    ctrl.estimator = _Wrap(ctrl.estimator)  # type: ignore[assignment]
    ctrl.reset(y0)
    ctrl.step(y0, [0.0, 0.0, 1.0])
    for twin in (copy.deepcopy(ctrl), pickle.loads(pickle.dumps(ctrl))):
        assert twin._compiled is None
        assert np.all(np.isfinite(twin.step(y0, [0.0, 0.0, 1.0])))


def test_the_python_continuations_of_a_compiled_step_run_with_one_blas_thread(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """Regression (review B2): the fallbacks after a failed compiled solve ran with every
    BLAS thread (the compiled call itself has no BLAS in it)."""
    ctrl = make_quadrotor_controller("lbmpc")
    seen: list[int] = []
    threads = [4]
    gets = (lambda: threads[0],)

    def put(k: int) -> None:
        threads[0] = k

    monkeypatch.setattr(ctrl, "_blas_gets", gets)
    monkeypatch.setattr(ctrl, "_blas_puts", (put,))
    real = ctrl._checked_solution

    def spy(*args: object) -> object:
        seen.append(threads[0])
        return real(*args)  # type: ignore[arg-type]

    monkeypatch.setattr(ctrl, "_checked_solution", spy)
    codes = _count_codes(monkeypatch)
    plant = FaultyPlant(QuadrotorSimulator(seed=4), [ThrustLoss(start=6.0, fraction=0.45)])
    y = plant.reset(hover_state(-1.0, 0.0, 1.0), seed=4)
    ctrl.reset(y)
    for i in range(420):
        with _quiet():
            y = plant.step(ctrl.step(y, _manoeuvre(i)))
        if plant.done:
            break
    assert codes.get(sk.STEP_SOLVED, 0) >= 1, codes
    assert seen and set(seen) == {1}, seen
    assert threads[0] == 4  # restored


def test_tolerances_set_as_ints_do_not_make_the_kernel_compile_again() -> None:
    """Regression (review B3): an int feasibility_tol (or a float max_iter) was another
    specialisation of the kernel, compiled for ~12 s inside the control loop."""
    ctrl = make_quadrotor_controller("lbmpc")
    y0 = quad.nominal_model().C @ hover_state(0.0, 0.0, 1.0)
    ctrl.reset(y0)
    ctrl.step(y0, [0.0, 0.0, 1.0])
    n_sigs = len(sk.lbmpc_step.signatures)
    ctrl.feasibility_tol = 1
    ctrl.qp_solver.primal_tol = 0
    ctrl.qp_solver.max_iter = 300.0
    ctrl.step(y0, [0.0, 0.0, 1.0])
    assert len(sk.lbmpc_step.signatures) == n_sigs


def _side_by_side(fast: LBMPCController, slow: LBMPCController, seed: int,
                  steps: int) -> tuple[QuadrotorSimulator, np.ndarray]:
    """Both reset and stepped on the manoeuvre (``fast`` drives the simulator); the
    simulator and its next measurement."""
    sim = QuadrotorSimulator(seed=seed)
    y = sim.reset(hover_state(-1.0, 0.0, 1.0), seed=seed)
    fast.reset(y)
    slow.reset(y)
    for i in range(steps):
        u = fast.step(y, _manoeuvre(i))
        slow.step(y, _manoeuvre(i))
        y = sim.step(u)
    return sim, y


def test_a_step_handed_to_python_leaves_the_solver_s_step_data_alone() -> None:
    """Regression (review B4): the kernel wrote x̂ into the buffer the solver keeps as its
    step's data before it found a non-finite set point; qp_data() then mixed two steps."""
    fast, slow = _twins("lbmpc")
    _, y = _side_by_side(fast, slow, 6, 50)
    for c in (fast, slow):
        with pytest.raises(ValueError, match="setpoint"):
            c.step(y, [np.nan, 0.0, 1.0])
    da, db = fast.qp_solver.qp_data(), slow.qp_solver.qp_data()
    for name in ("W", "v", "b_L", "b_U"):
        np.testing.assert_array_equal(getattr(da, name), getattr(db, name), err_msg=name)


def test_tilt_limit_keeps_its_positional_order_and_must_fit_the_inputs() -> None:
    lim = TiltLimit(0.1, 0.6)
    assert (lim.reserve, lim.tilt_per_command, lim.thrust_input) == (0.1, 0.6, 2)
    ctrl = make_quadrotor_controller("lbmpc")
    wide = ThrustTiltLimit(0.05, 0.7, 0.08, thrust_input=5, tilt_inputs=(0, 1),
                           hover_command=9.0, thrust_max=18.0, command_max=0.3)
    with pytest.raises(ValueError, match="input_limits: a ThrustTiltLimit for inputs up to "
                                         "index 5, the model has 3 inputs"):
        LBMPCController(ctrl.params, make_quadrotor_controller("lbmpc").estimator,
                        ctrl.oracle, input_limits=wide)


def test_the_full_qp_follows_the_model_the_compiled_step_learns() -> None:
    """ctrl.qp (formed on demand) is at the learned model the kernel wrote into the
    solver, as after the Python step's set_learned (its Hessian and learned cost)."""
    fast, slow = _twins("lbmpc")
    _fly(fast, slow, QuadrotorSimulator(seed=7), 60, _manoeuvre, seed=7)
    np.testing.assert_array_equal(fast.qp_solver.learned_model, slow.qp_solver.learned_model)
    assert not np.array_equal(fast.qp_solver.learned_model, fast._ABk0)  # it learned
    qa, qb = fast.qp, slow.qp
    for name in ("_H", "_W1"):
        np.testing.assert_array_equal(getattr(qa, name), getattr(qb, name), err_msg=name)
    fresh = make_quadrotor_controller("lbmpc")
    assert not np.array_equal(fresh.qp._H, qa._H)  # and it moved with it


def test_an_estimator_initialised_again_is_followed(monkeypatch: pytest.MonkeyPatch) -> None:
    """Regression (review 2): ``estimator.__init__`` run again makes new arrays; the
    compiled step kept writing the old ones (the estimate stayed at 0)."""
    from lbmpc.learning.dual_ekf import DualEKF

    built: dict[str, object] = {}
    init = DualEKF.__init__

    def recorded(self: DualEKF, *args: object, **kwargs: object) -> None:
        built["args"], built["kwargs"] = args, kwargs
        init(self, *args, **kwargs)  # type: ignore[arg-type]

    monkeypatch.setattr(DualEKF, "__init__", recorded)
    fast, slow = _twins("lbmpc")
    monkeypatch.undo()
    sim, y = _side_by_side(fast, slow, 8, 20)
    for c in (fast, slow):  # a fresh start with the same arguments, new arrays
        c.estimator.__init__(*built["args"], **built["kwargs"])  # type: ignore[misc]
        c.reset(y)
    for i in range(20, 40):
        u = fast.step(y, _manoeuvre(i))
        np.testing.assert_array_equal(u, slow.step(y, _manoeuvre(i)))
        _assert_same_step(fast, slow, f"step {i}")
        y = sim.step(u)
    assert not np.all(fast.estimator.x_hat == 0.0)
    assert fast._compiled is not None  # packed again for the new arrays
    assert fast.estimator.arrays_id is fast._compiled_ids


def test_groups_factored_by_blas_take_the_compiled_step_bit_for_bit(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """A group of 16+ states is factored by BLAS products (``refactor_dense``), which the
    kernel cannot call: it stops before the solve when the model moved (STEP_FACTOR), the
    solver factors under one BLAS thread, the kernel goes on. The cart chain of
    ``benchmarks/bench_scale.py`` part B (8 carts, 16 states, the 128-variable system),
    against its Python twin."""
    import importlib
    import sys
    from pathlib import Path

    from lbmpc.simulation.plants import LinearAffinePlant

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[1] / "benchmarks"))
    bench = importlib.import_module("bench_scale")
    codes = _count_codes(monkeypatch)
    fast = bench.cart_chain_controller(8, "riccati")
    assert fast.qp_solver.dense_factor and fast._compiled is not None
    slow = copy.deepcopy(fast)
    slow._compiled = None
    model = fast.params.model
    drift = np.tile([0.0, 0.01], 8)
    plant = LinearAffinePlant(model, h=lambda x, u: drift, measurement_std=1e-3)
    y = plant.reset(np.tile([-0.8, 0.0], 8), seed=0)
    fast.reset(y)
    slow.reset(y)
    for i in range(120):
        sp = np.full(8, 0.8 if (i // 40) % 2 == 0 else -0.8)
        u = fast.step(y, sp)
        np.testing.assert_array_equal(u, slow.step(y, sp), err_msg=f"step {i}")
        _assert_same_step(fast, slow, f"step {i}")
        y = plant.step(u)
    assert codes.get(sk.STEP_FACTOR, 0) >= 100, codes  # the model moved, factored by BLAS
    np.testing.assert_array_equal(fast.estimator.P3, slow.estimator.P3)
    sys.modules.pop("bench_scale", None)

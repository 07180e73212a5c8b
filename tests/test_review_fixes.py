"""Regressions of a review of the step info, the dual EKF's copies, the step's box and
the solver settings (2026-12-25)."""

from __future__ import annotations

import copy
import pickle
import threading

import numpy as np
import pytest

from lbmpc.learning.observer import LuenbergerObserver, observer_gain
from lbmpc.model import LinearAffineModel, steady_state_parametrization
from lbmpc.mpc.controller import LBMPCController
from lbmpc.mpc.problem import lbmpc_parameters
from lbmpc.quadrotor.controllers import make_quadrotor_controller
from lbmpc.quadrotor.scenarios import hover_state
from lbmpc.quadrotor.simulator import QuadrotorSimulator
from lbmpc.solvers import SOLVERS, check_solver_settings

_FIELDS = ("c", "u_plan", "x_bar", "x_tilde", "objective")


def test_two_threads_reading_a_pending_plan_both_get_it() -> None:
    """Regression: the second of two threads reading a new info's plan at once raised
    KeyError('_plan_of') (the first had deleted it). Both get the plan, the same bits as
    one reader."""
    ctrl, ref = make_quadrotor_controller("lbmpc"), make_quadrotor_controller("lbmpc")
    sim = QuadrotorSimulator(seed=4)
    y = sim.reset(hover_state(-0.5, 0.0, 1.0), seed=4)
    ctrl.reset(y)
    ref.reset(y)
    infos, plans = [], []
    for i in range(120):
        sp = [0.5 if i > 10 else -0.5, 0.0, 1.0]
        u = ctrl.step(y, sp)
        ref.step(y, sp)
        assert ref.last is not None and ctrl.last is not None
        plans.append({f: copy.copy(getattr(ref.last, f)) for f in _FIELDS})
        infos.append(ctrl.last)
        y = sim.step(u)
    errors: list[BaseException] = []
    got: list[dict[int, dict[str, object]]] = [{}, {}]

    def read(k: int, barrier: threading.Barrier) -> None:
        for i, info in enumerate(infos):
            barrier.wait()
            try:
                got[k][i] = {f: getattr(info, f) for f in _FIELDS}
            except BaseException as exc:
                errors.append(exc)

    barrier = threading.Barrier(2)
    threads = [threading.Thread(target=read, args=(k, barrier)) for k in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors, errors[:3]
    for k in range(2):
        for i, plan in enumerate(plans):
            for f in _FIELDS:
                np.testing.assert_array_equal(got[k][i][f], plan[f], err_msg=f"{k} {i} {f}")


@pytest.mark.parametrize("how", ["copy", "deepcopy", "pickle"])
def test_a_copied_dual_ekf_is_independent_and_describes_its_rejections(how: str) -> None:
    """Regression: a deep copy (or unpickled copy) of a DualEKF lost the views of its
    per-channel counters (the kernel wrote one array, the diagnostics read others: every
    channel 'accepted', an empty message, no counts); a shallow copy shared every state
    array with the original. A copy is independent and describes what it rejects."""
    ekf = make_quadrotor_controller("lbmpc").estimator
    twin = {"copy": copy.copy, "deepcopy": copy.deepcopy,
            "pickle": lambda e: pickle.loads(pickle.dumps(e))}[how](ekf)
    ekf.reset(np.zeros(10))
    twin.reset(np.zeros(10))
    y = [0.001, np.nan, 0.002, 0.0, 0.003]
    twin.update(y, [0.0, 0.0, 0.0])
    assert twin.last_status[1] == "missing" and twin.last_n_rejected == 1  # type: ignore[attr-defined]
    assert "θ1 missing" in twin.last_message  # type: ignore[attr-defined]
    assert twin.channel_counts["missing"] == 1  # type: ignore[attr-defined]
    # The original did not move, and its own update is the twin's (same start, same data).
    np.testing.assert_array_equal(ekf.x_hat, np.zeros(10))
    ekf.update(y, [0.0, 0.0, 0.0])
    assert ekf.x_hat.tobytes() == twin.x_hat.tobytes()
    assert ekf.beta.tobytes() == twin.beta.tobytes()  # type: ignore[attr-defined]
    twin.learning = False  # type: ignore[attr-defined]
    assert ekf.learning  # type: ignore[attr-defined]


def _cart() -> LBMPCController:
    model = LinearAffineModel([[1.0, 0.05], [0.0, 1.0]], [[0.00125], [0.05]], [[1.0, 0.0]],
                              dt=0.05)
    params = lbmpc_parameters(
        model, steady_state_parametrization(model, [0]), Q=np.eye(2), R=np.eye(1),
        X=([-2, -1], [2, 1]), U=([-1], [1]), D=([-1e-3, -1e-2], [1e-3, 1e-2]), horizon=10)
    return LBMPCController(params, LuenbergerObserver(model, observer_gain(model.A, model.C,
                                                                           [0.5, 0.6])))


def test_editing_the_info_s_box_does_not_change_later_commands() -> None:
    """Regression: without input limits, ``info.u_lower`` / ``u_upper`` were the
    controller's own box: editing them in place changed the commands of later steps."""
    edited, plain = _cart(), _cart()
    for c in (edited, plain):
        c.reset([0.0])
        c.step([0.0], [1.0])
    assert edited.last is not None
    edited.last.u_lower[:] = 0.9
    edited.last.u_upper[:] = 0.95
    for _ in range(5):
        np.testing.assert_array_equal(edited.step([0.0], [1.0]), plain.step([0.0], [1.0]))


def test_a_setting_per_group_daqp_does_not_take_is_named() -> None:
    """Regression: on qp_path='per_group' an unknown DAQP setting read as a QP that does
    not split into groups; the error names the setting and what DAQP accepts."""
    with pytest.raises(ValueError, match=r"solver_settings: QP solver 'daqp': unknown setting "
                                         r"'max_iter'; "
                                         r"accepted: .*iter_limit"):
        make_quadrotor_controller("lbmpc", qp_path="per_group", solver_settings={"max_iter": 5})


def test_settings_that_are_not_a_mapping_are_a_type_error() -> None:
    with pytest.raises(TypeError, match=r"QP solver 'osqp': settings must be a mapping"):
        check_solver_settings("osqp", "eps_abs=1")  # type: ignore[arg-type]
    osqp_settings = SOLVERS["osqp"].accepted_settings()
    assert "solver_type" in osqp_settings  # the Python name of OSQP's linear-system choice
    assert "linsys_solver" not in osqp_settings and "cg_precond" not in osqp_settings


def test_a_controller_copied_mid_flight_flies_on_as_the_original() -> None:
    """Regression: a controller could not be deep-copied or pickled (its BLAS switches are
    C functions). A deep copy or an unpickled copy taken mid-flight gives the original's
    commands, bit for bit, and stepping it leaves the original alone. On the paths whose
    backend is a C object the refusal says so."""
    for path in ("per_group", "full"):
        other = make_quadrotor_controller("lbmpc", qp_path=path)
        with pytest.raises(TypeError, match=f"QP path '{path}' cannot be copied or pickled"):
            copy.deepcopy(other)
    ctrl = make_quadrotor_controller("lbmpc")
    sim = QuadrotorSimulator(seed=6)
    y = sim.reset(hover_state(-0.5, 0.0, 1.0), seed=6)
    ctrl.reset(y)
    for i in range(30):
        y = sim.step(ctrl.step(y, [0.5 if i > 5 else -0.5, 0.0, 1.0]))
    twins = [copy.deepcopy(ctrl), pickle.loads(pickle.dumps(ctrl)), copy.copy(ctrl)]
    assert all(t.limit_blas_threads == ctrl.limit_blas_threads for t in twins)
    ys = [y]
    for _ in range(20):
        ys.append(sim.step(ctrl.step(ys[-1], [0.5, 0.0, 1.0])))
    for twin in twins:
        for i in range(20):
            u = twin.step(ys[i], [0.5, 0.0, 1.0])
            assert twin.last is not None and ctrl.last is not None
        assert u.tobytes() == ctrl.last.u.tobytes()
        assert twin.x_hat.tobytes() == ctrl.x_hat.tobytes()


def test_a_campaign_report_elsewhere_is_a_results_folder(tmp_path, capsys) -> None:
    """Regression: ``campaign report DIR --out DIR2`` wrote its files without a manifest
    (and over whatever DIR2 held). DIR2 is checked and recorded as every command's --out:
    a manifest of the files, refused when it holds results unless --overwrite."""
    from lbmpc.cli import main
    from lbmpc.outputs import read_manifest

    cfg = tmp_path / "q.toml"
    cfg.write_text("[campaign]\nseed = 2\ndraws = 2\nduration = 1.0\n")
    camp, out = tmp_path / "q", tmp_path / "elsewhere"
    assert main(["campaign", "run", str(cfg), "--out", str(camp), "--workers", "0",
                 "--no-progress"]) in (0, 1)
    assert main(["campaign", "report", str(camp), "--out", str(out)]) in (0, 1)
    man = read_manifest(out)
    assert man is not None and man.status == "complete"
    assert {"report.md", "report.html", "summary.json"} <= set(man.data["files"])
    capsys.readouterr()
    assert main(["campaign", "report", str(camp), "--out", str(out)]) == 2
    assert "already holds results" in capsys.readouterr().err
    assert main(["campaign", "report", str(camp), "--out", str(out), "--overwrite"]) in (0, 1)
    assert read_manifest(out).status == "complete"  # type: ignore[union-attr]

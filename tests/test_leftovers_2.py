"""Regression tests of four leftovers: the QP backends' settings checked alike, no output
left by a command that fails at set-up, copies of the simulators that are independent,
and the campaign's state names taken from the trajectory files' columns."""

from __future__ import annotations

import copy
import dataclasses

import numpy as np
import pytest

from lbmpc.cli import main
from lbmpc.outputs import MANIFEST_NAME, OutputFolder, read_manifest
from lbmpc.solvers import (
    SOLVERS,
    QPStatus,
    available_solvers,
    check_solver_settings,
    make_lsq_solver,
    make_solver,
)

BACKENDS = available_solvers()


def _qp() -> dict:
    """A small strictly convex QP with one active row."""
    return {"W": np.diag([2.0, 1.0]), "v": np.array([-4.0, 1.0]), "U": np.array([[1.0, 1.0]]),
            "b_L": np.array([-1.0]), "b_U": np.array([1.0])}


# ------------------------------------------------------------ 1. solver settings, every backend

#: Settings each backend takes, with values of the right type (numpy scalars included).
VALID = {
    "daqp": {"iter_limit": np.int64(500), "primal_tol": 1e-7, "least_distance": False},
    "quadprog": {},
    "osqp": {"max_iter": 4000, "eps_abs": np.float64(1e-8), "verbose": False,
             "solver_type": "direct"},
    "clarabel": {"max_iter": 100, "tol_feas": 1e-9, "verbose": False},
}


@pytest.mark.parametrize("name", BACKENDS)
def test_every_backend_refuses_an_unknown_setting_at_set_up(name: str) -> None:
    """Regression: DAQP and quadprog ignored an unknown setting, OSQP raised its own
    ``Unrecognized settings`` (naming neither itself nor what it takes)."""
    accepted = SOLVERS[name].accepted_settings()
    listed = ", ".join(sorted(accepted)) if accepted else "none"
    for build in (lambda: make_solver(name, **_qp(), bogus_setting=1),
                  lambda: make_lsq_solver(name, W1=np.eye(2), v1=np.ones(2), bogus_setting=1)):
        with pytest.raises(ValueError) as info:
            build()
        text = str(info.value)
        assert text.startswith(f"QP solver {name!r}: unknown setting 'bogus_setting'; "
                               f"accepted: {listed}")
    with pytest.raises(ValueError, match=r"unknown settings 'a_setting', 'b_setting'"):
        make_solver(name, **_qp(), a_setting=1, b_setting=2)


@pytest.mark.parametrize(("name", "key", "value"), [
    ("daqp", "iter_limit", "many"), ("daqp", "iter_limit", 5.5), ("daqp", "primal_tol", True),
    ("daqp", "least_distance", "no"), ("osqp", "max_iter", "many"), ("osqp", "eps_abs", "x"),
    ("osqp", "verbose", "yes"), ("clarabel", "max_iter", "many"), ("clarabel", "verbose", 1),
])
def test_a_wrongly_typed_setting_is_a_type_error_naming_backend_and_key(name, key, value) -> None:
    """Regression: OSQP's pybind error ("incompatible function arguments") or DAQP's
    "an integer is required", or nothing (DAQP took 5.5 as 5, least_distance="no" as True)."""
    with pytest.raises(TypeError, match=rf"^QP solver '{name}': setting '{key}' must be "):
        make_solver(name, **_qp(), **{key: value})


def test_a_setting_of_a_few_values_and_a_renamed_one_are_named() -> None:
    # The choices are those of OSQP's algebra (the builtin one: 'direct' only).
    with pytest.raises(ValueError, match=r"'solver_type' must be one of 'direct'.*got "
                                         r"'cholesky'"):
        make_solver("osqp", **_qp(), solver_type="cholesky")
    with pytest.raises(ValueError, match=r"osqp renamed 'polish' to 'polishing'"):
        make_solver("osqp", **_qp(), polish=True)


@pytest.mark.parametrize("name", BACKENDS)
def test_valid_settings_are_taken_and_checked_once_not_per_step(name, monkeypatch) -> None:
    solver = make_solver(name, **_qp(), **VALID[name])
    assert solver.solve().status is QPStatus.OPTIMAL
    assert check_solver_settings(name, VALID[name]) == VALID[name]

    def refuse(cls, settings):
        raise AssertionError("settings checked on the hot path")

    # The per-step path (update / update_unchecked / solve) checks no setting again.
    monkeypatch.setattr(SOLVERS[name], "check_settings", classmethod(refuse))
    solver.update(v=np.array([-1.0, 0.5]))
    solver.update_unchecked(b_U=np.array([0.5]))
    assert solver.solve().success


def test_check_solver_settings_says_what_the_constructor_says() -> None:
    for name in BACKENDS:
        with pytest.raises(ValueError) as up_front:
            check_solver_settings(name, {"bogus_setting": 1})
        with pytest.raises(ValueError) as built:
            make_solver(name, **_qp(), bogus_setting=1)
        assert str(up_front.value) == str(built.value)
    with pytest.raises(ValueError, match="unknown QP solver 'lssol'"):
        check_solver_settings("lssol", {})
    assert check_solver_settings("quadprog", None) == {}


def test_the_controller_refuses_an_unknown_daqp_setting() -> None:
    """Regression: ``solver_settings={"bogus": 1}`` built a controller (the per-group DAQP
    models and the full QP's DAQP ignored it); the adapter's own setting still works."""
    from lbmpc.quadrotor.controllers import make_quadrotor_controller

    with pytest.raises(ValueError, match=r"^solver_settings: QP solver 'daqp': unknown setting "
                                         r"'bogus'; accepted: .*iter_limit"):
        make_quadrotor_controller("lbmpc", solver_settings={"bogus": 1})
    with pytest.raises(TypeError, match=r"^solver_settings: QP solver 'daqp': setting "
                                        r"'iter_limit' must be"):
        make_quadrotor_controller("lbmpc", solver_settings={"iter_limit": "many"})
    ctrl = make_quadrotor_controller("lbmpc", solver_settings={"least_distance": False,
                                                               "iter_limit": 1000})
    assert ctrl.decoupled  # the per-group path takes the adapter's setting (and drops it)


def test_cli_refuses_a_bad_solver_setting_before_anything_is_written(tmp_path, capsys) -> None:
    cfg = tmp_path / "bad.toml"
    cfg.write_text('[controller]\nsolver_settings = {bogus = 1}\n')
    out = tmp_path / "out"
    assert main(["hover", "--config", str(cfg), "--duration", "1", "--warmup", "0.5",
                 "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(
        "lbmpc hover: error: solver_settings: QP solver 'daqp': unknown setting 'bogus'; "
        "accepted: ")
    assert not out.exists()


# ------------------------------------------------ 2. a set-up error leaves no output behind

SETUP_FAILS = [["hover", "--duration", "1", "--warmup", "0.5"], ["step", "--quick"],
               ["mislearning"], ["ground-effect"]]


@pytest.mark.parametrize("command", SETUP_FAILS, ids=lambda c: c[0])
def test_an_empty_exact_terminal_set_leaves_no_output(command, tmp_path, capsys) -> None:
    """Regression: the command started the folder's manifest, then failed building the
    controller, and left ``manifest.json`` saying "failed" (and no result)."""
    out = tmp_path / "results" / "run"
    assert main([*command, "--terminal-set", "exact", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"lbmpc {command[0]}: error: --terminal-set "
                                               "exact: the exact terminal set Ω is empty")
    assert not (tmp_path / "results").exists()  # the folders it made are gone too


def test_a_set_up_error_in_an_existing_folder_leaves_it_empty(tmp_path, capsys) -> None:
    out = tmp_path / "run"
    out.mkdir()
    assert main(["step", "--quick", "--terminal-set", "exact", "--out", str(out),
                 "--no-progress"]) == 2
    assert list(out.iterdir()) == []


def test_output_folder_is_taken_back_when_nothing_was_written(tmp_path) -> None:
    with pytest.raises(RuntimeError), OutputFolder.create(tmp_path / "a" / "b"):
        raise RuntimeError("the controller cannot be built")
    assert not (tmp_path / "a").exists()
    # A run that wrote a file still ends "failed", with the file recorded.
    with pytest.raises(RuntimeError), OutputFolder.create(tmp_path / "c") as out:
        out.write_text("x.txt", "x")
        raise RuntimeError("later")
    man = read_manifest(tmp_path / "c")
    assert man is not None and man.status == "failed" and "x.txt" in man.files
    # So does one with a file not recorded yet (written by other code).
    with pytest.raises(RuntimeError), OutputFolder.create(tmp_path / "d") as out:
        (out.path / "y.csv").write_text("t\n0\n")
        raise RuntimeError("later")
    assert read_manifest(tmp_path / "d").status == "failed"
    # Ctrl-C keeps its manifest (it says the run was interrupted).
    with pytest.raises(KeyboardInterrupt), OutputFolder.create(tmp_path / "e"):
        raise KeyboardInterrupt
    assert [p.name for p in (tmp_path / "e").iterdir()] == [MANIFEST_NAME]


def test_campaign_overwrite_with_a_controller_that_cannot_be_built_keeps_the_old_one(
        tmp_path) -> None:
    """Regression: ``campaign run --overwrite`` removed the old campaign's trajectories,
    then refused the controller, leaving the old store without its trajectories."""
    from lbmpc.campaign.engine import run_campaign
    from lbmpc.campaign.executor import ExecutorSettings
    from lbmpc.campaign.spec import load_spec
    from lbmpc.quadrotor.config import ConfigError

    cfg = tmp_path / "bad.toml"
    cfg.write_text('[campaign]\ndraws = 1\nduration = 1.0\ncontrollers = ["linear"]\n'
                   'save_trajectories = true\n[controllers.linear]\nterminal_set = "exact"\n')
    folder = tmp_path / "campaign"
    kept = folder / "trajectories" / "draw_000000_linear.npz"
    kept.parent.mkdir(parents=True)
    kept.write_bytes(b"old flight")
    with pytest.raises(ConfigError, match=r"controllers\.linear: TerminalSetError"):
        run_campaign(load_spec(cfg), folder, overwrite=True,
                     settings=ExecutorSettings(workers=0, progress=False))
    assert kept.read_bytes() == b"old flight"


# ----------------------------------------------------- 3. copies of simulators are independent

COPIES = [copy.copy, copy.deepcopy]


def _sim_options() -> list[dict]:
    from lbmpc.quadrotor.faults import Gust, WindField

    gusty = WindField((0.3, 0.0, 0.1), (Gust(0.05, 0.5, (1.0, -1.0, 0.2)),))
    return [{}, {"wind": gusty, "disturbance_force": lambda t: [0.0, 0.05 * t, 0.0],
                 "measurement_delay": 2, "command_delay": 1, "rotor_time_constant": 0.03,
                 "battery_sag": 0.1}]


def _commands(n: int) -> list[list[float]]:
    return [[0.01 * np.sin(k), -0.01 * np.cos(k), 13.8 + 0.1 * np.sin(0.3 * k)]
            for k in range(n)]


def _snapshot(sim) -> tuple:
    return (sim.state.tobytes(), sim.time, sim.n_steps, sim.last_output.tobytes(),
            sim.lagged_thrust, sim.thrust_scale)


@pytest.mark.parametrize("how", COPIES, ids=["copy", "deepcopy"])
@pytest.mark.parametrize("options", range(2), ids=["plain", "delays_wind_lag_sag"])
def test_a_copied_simulator_is_independent(how, options) -> None:
    """Regression: ``copy.copy(sim)`` shared the kernel's buffer, the run and the random
    generator: stepping the copy moved the original."""
    from lbmpc.quadrotor.simulator import QuadrotorSimulator

    sim = QuadrotorSimulator(seed=4, **_sim_options()[options])
    sim.reset()
    for u in _commands(5):
        sim.step(u)
    twin = how(sim)
    before = _snapshot(sim)
    ys_twin = [twin.step(u) for u in _commands(12)]
    assert _snapshot(sim) == before  # the copy's steps did not move the original
    ys_sim = [sim.step(u) for u in _commands(12)]
    np.testing.assert_array_equal(np.array(ys_sim), np.array(ys_twin))  # the same noise too
    assert _snapshot(sim) == _snapshot(twin)
    # And the original's steps (and physics changes) do not reach the copy.
    after = _snapshot(twin)
    sim.thrust_scale = 0.8
    sim.set_truth(dataclasses.replace(sim.truth, mass=1.5))
    sim.step([0.0, 0.0, 14.0])
    assert _snapshot(twin) == after and twin.thrust_scale == 1.0
    sim.reset(seed=9)
    assert _snapshot(twin) == after


def test_a_copy_of_a_simulator_not_reset_yet_is_independent() -> None:
    from lbmpc.quadrotor.simulator import QuadrotorSimulator

    sim = QuadrotorSimulator(seed=1)
    twin = copy.copy(sim)
    twin.thrust_scale = 0.5
    assert sim.thrust_scale == 1.0
    np.testing.assert_array_equal(sim.reset(), twin.reset())


@pytest.mark.parametrize("how", COPIES, ids=["copy", "deepcopy"])
def test_a_copied_linear_affine_plant_is_independent(how) -> None:
    """Regression: ``copy.copy(plant)`` shared the noise generator: the copy and the
    original, given the same commands, measured different noise."""
    from lbmpc.model import LinearAffineModel
    from lbmpc.simulation.plants import LinearAffinePlant

    model = LinearAffineModel([[1.0, 0.1], [0.0, 1.0]], [[0.0], [0.1]], [[1.0, 0.0]], dt=0.1)
    plant = LinearAffinePlant(model, measurement_std=0.1, process_std=0.01)
    plant.reset([0.5, 0.0], seed=3)
    plant.step([1.0])
    twin = how(plant)
    before = plant.state
    ys_twin = [twin.step([u]) for u in (0.2, -0.1, 0.4)]
    np.testing.assert_array_equal(plant.state, before)
    ys_plant = [plant.step([u]) for u in (0.2, -0.1, 0.4)]
    np.testing.assert_array_equal(np.array(ys_plant), np.array(ys_twin))
    np.testing.assert_array_equal(plant.state, twin.state)
    twin.measurement_std[:] = 0.0  # its settings are its own too
    assert plant.measurement_std[0] == 0.1


@pytest.mark.parametrize("how", COPIES, ids=["copy", "deepcopy"])
def test_a_copied_faulty_plant_is_independent(how) -> None:
    """``copy.copy`` of the fault wrapper copies the plant it wraps (it shared it)."""
    from lbmpc.quadrotor.faults import CommandDelay, FaultyPlant, FrozenSensor, ThrustLoss
    from lbmpc.quadrotor.simulator import QuadrotorSimulator

    plant = FaultyPlant(QuadrotorSimulator(seed=2), [CommandDelay(2, 0.05),
                                                     FrozenSensor(0.1, 0.1),
                                                     ThrustLoss(0.0, 0.1)])
    plant.reset()
    for u in _commands(4):
        plant.step(u)
    twin = how(plant)
    assert twin.plant is not plant.plant
    before = plant.state
    ys_twin = [twin.step(u) for u in _commands(10)]
    np.testing.assert_array_equal(plant.state, before)
    ys_plant = [plant.step(u) for u in _commands(10)]
    np.testing.assert_array_equal(np.array(ys_plant), np.array(ys_twin))
    np.testing.assert_array_equal(plant.state, twin.state)


# ------------------------------------------------------ 4. the campaign's state names


def test_the_campaign_names_states_as_the_trajectory_files_do() -> None:
    """The campaign had its own list ("ẋ1", "θ1" next to "theta1_dot"); the names it can
    report (positions) happened to agree with the files'. One list now:
    :data:`lbmpc.quadrotor.STATE_COLUMNS`."""
    from lbmpc import quadrotor as quad
    from lbmpc.campaign import flight

    assert flight._STATE_NAMES == quad.STATE_COLUMNS == quad.signal_names().state
    # Every coordinate the metric can name, named as the trajectory files' column.
    for i in (0, 4, 8):
        x = np.zeros((1, 10))
        x[0, 8] = 1.0
        x[0, i] = quad.X_UPPER[i] + 0.5
        n_out, worst, name, _ = flight._state_metrics(x, last_twice=False)
        assert n_out == 1 and worst == pytest.approx(0.5)
        assert name == quad.STATE_COLUMNS[i]

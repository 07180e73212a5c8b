"""The command line: demo and simulate write what they promise."""

import json

import numpy as np

from lbmpc.cli import build_parser, main
from lbmpc.closed_loop import Trajectory


def test_help_lists_subcommands(capsys):
    parser = build_parser()
    text = parser.format_help()
    assert "demo" in text and "simulate" in text


def test_no_command_prints_help_and_fails(capsys):
    assert main([]) == 2


def test_demo_writes_trajectory_metrics_and_figure(tmp_path, capsys):
    code = main(["demo", "--controllers", "lqr", "--repeats", "1", "--out", str(tmp_path),
                 "--no-progress"])
    assert code == 0
    out = capsys.readouterr().out
    assert "overshoot" in out and "lqr" in out
    metrics = json.loads((tmp_path / "metrics.json").read_text())
    steps = metrics["metrics"]["lqr"]["steps"]
    assert len(steps) == 2
    assert metrics["metrics"]["lqr"]["plant_status"] == "ok"
    assert (tmp_path / "step_response.png").stat().st_size > 10_000
    traj = Trajectory.load_csv(tmp_path / "trajectory_lqr.csv")
    assert len(traj) == round((3.0 + 7.0) / 0.025)
    assert np.all(traj.x_true[:, 8] > 0.5)


def test_simulate_hover(tmp_path, capsys):
    code = main(["simulate", "--duration", "2", "--out", str(tmp_path), "--no-progress",
                 "--setpoint", "0.5", "0", "1.2"])
    assert code == 0
    traj = Trajectory.load_npz(tmp_path / "trajectory.npz")
    assert len(traj) == 80
    np.testing.assert_allclose(traj.setpoint[0], [0.5, 0.0, 1.2])


def test_bad_option_value_is_a_clean_error(tmp_path, capsys):
    code = main(["simulate", "--duration", "-1", "--out", str(tmp_path), "--no-progress"])
    assert code == 2
    assert "duration must be finite and > 0" in capsys.readouterr().err

"""The paper's experiments in shortened form: each checks the claims it can check quickly.

The full runs (and the 10-seed sweeps) live behind the CLI: ``lbmpc report --seeds 10``.
"""

import json

import numpy as np
import pytest

from lbmpc.cli import build_parser, main
from lbmpc.quadrotor.report import evaluate_claims
from lbmpc.quadrotor.scenarios import (
    GroundEffectScenario,
    HoverScenario,
    LearningSwitch,
    MislearningScenario,
    StepScenario,
    run_ground_effect_scenario,
    run_hover_scenario,
    run_mislearning_scenario,
    run_step_scenario,
    step_comparison,
)
from lbmpc.quadrotor.simulator import QuadrotorTruth
from lbmpc.simulation.closed_loop import Trajectory


@pytest.fixture(scope="module")
def step_result():
    return run_step_scenario(StepScenario(repeats=2, settle=2.0, close_hold=0.0))


def test_step_short_both_controllers_safe_and_rise_times_alike(step_result):
    s = step_result.summary
    assert set(step_result.trajectories) == {"lbmpc", "linear"}
    assert len(s["per_step"]) == 4
    assert s["state_constraint_violations"] == {"lbmpc": 0, "linear": 0}
    assert s["max_rise_time_diff_pct"] <= 20.0
    for m in step_result.metrics.values():
        assert m["plant_status"] == "ok"
        assert m["controller_status_counts"] == {"optimal": m["steps_run"]}
    # Same plant noise for both: the measurements differ only through the closed loop.
    a, b = step_result.trajectories["lbmpc"], step_result.trajectories["linear"]
    np.testing.assert_allclose(a.y[0], b.y[0])
    # LBMPC learns β (logged), linear MPC keeps it at 0.
    assert np.any(a.info["beta"] != 0) and np.all(b.info["beta"] == 0)


def test_step_comparison_arithmetic():
    def steps(os):
        return {"steps": [{"index": i, "target": 1.0, "overshoot_pct": o, "rise_time": 1.0,
                           "settling_time": 2.0} for i, o in enumerate(os)],
                "state_constraint_violations": 0}

    c = step_comparison({"lbmpc": steps([2, 2, 2, 1, 1]), "linear": steps([2, 2, 2, 4, 4])})
    assert c["paper_step_4"]["overshoot_reduction_pct"] == pytest.approx(75.0)
    assert c["later"]["overshoot_reduction_pct"] == pytest.approx(75.0)
    assert c["first"]["overshoot_reduction_pct"] == pytest.approx(0.0)
    assert c["max_rise_time_diff_pct"] == 0.0
    assert step_comparison({"lbmpc": steps([1])}) == {}


def test_close_variant_keeps_the_steps():
    sc = StepScenario(hold=3.5, close_hold=2.5, repeats=6)
    close = sc.close_variant()
    assert close is not None and close.hold == 2.5 and close.repeats == 6
    assert close.close_variant() is None


class _FakeController:
    def __init__(self):
        self.learning = True
        self.log = []
        self.last = None

    def reset(self, y0):
        self.log.clear()

    def step(self, y, sp):
        self.log.append(self.learning)
        return np.zeros(3)


def test_learning_switch_goes_on_at_the_right_step():
    ctrl = _FakeController()
    sw = LearningSwitch(ctrl, t_on=0.1, dt=0.025)
    sw.reset(np.zeros(5))
    for _ in range(6):
        sw.step(np.zeros(5), np.zeros(3))
    assert ctrl.log == [False] * 4 + [True] * 2
    with pytest.raises(TypeError):
        LearningSwitch(object(), 1.0)


def test_mislearning_short():
    sc = MislearningScenario(learn_on=2.0, duration=10.0, final_window=2.0)
    res = run_mislearning_scenario(sc, with_linear=False)
    s = res.summary
    assert s["n_params_at_bound"] >= 1
    assert "beta7" in s["params_at_bound"]
    assert s["min_gear_clearance_m"] > 0.05 and not s["ground_contact"]
    assert s["qp_fallbacks"] == 0
    assert s["completed"] and s["plant_status"] == "ok"
    assert s["fall_start_s"] >= sc.learn_on and s["fall_end_s"] > s["fall_start_s"]
    assert s["drop_m"] > 0.05  # the mis-learning does push the vehicle down
    # Before learning goes on, β is frozen at 0.
    t = res.trajectories["lbmpc"].t
    assert np.all(res.trajectories["lbmpc"].info["beta"][t < sc.learn_on] == 0)


def test_ground_effect_short():
    sc = GroundEffectScenario(t_down=3.0, hold=5.0, after=4.0)
    res = run_ground_effect_scenario(sc)
    s = res.summary
    assert s["beta7_rise_pct"] >= 2.0
    assert s["t_rise_90_s"] is not None and s["t_rise_90_s"] <= 2.0
    assert s["t_fall_90_s"] is not None and s["t_fall_90_s"] <= 3.0
    assert abs(s["linear_low_height_error_m"]) > 0.03
    assert abs(s["lbmpc_low_height_error_m"]) < abs(s["linear_low_height_error_m"])
    assert s["lbmpc_plant_status"] == "ok" and s["linear_plant_status"] == "ok"
    keys = {c.key: c for c in evaluate_claims({"ground_effect": s})}
    assert keys["ground_effect.rise"].reproduced and keys["ground_effect.linear"].reproduced


def test_hover_short_rms_within_a_few_cm():
    res = run_hover_scenario(HoverScenario(duration=8.0, warmup=3.0))
    rms = res.summary["lbmpc"]["rms_error_m"]
    assert set(rms) == {"x1", "x2", "x3"}
    assert max(rms.values()) < 0.05


def test_truth_from_config_reaches_the_plant(tmp_path):
    truth = QuadrotorTruth.nominal()
    res = run_hover_scenario(HoverScenario(duration=1.0, warmup=0.0), ("linear",), truth=truth,
                             plant_options={"noise_std": (0.0,) * 5})
    assert res.config["truth"]["thrust_ratio"] == truth.thrust_ratio
    assert res.config["truth_is_default"] is False
    # Nominal physics, no noise, starting at the set point: linear MPC holds it exactly.
    assert res.summary["linear"]["rms_error_m"]["x3"] < 1e-3


def test_cli_lists_the_scenarios():
    text = build_parser().format_help()
    for name in ("step", "mislearning", "ground-effect", "hover", "report"):
        assert name in text


def test_cli_step_with_config_and_two_seeds(tmp_path, capsys):
    cfg = tmp_path / "step.toml"
    cfg.write_text("[scenario]\nrepeats = 1\nsettle = 1.0\nclose_hold = 0.0\n"
                   "[controller]\nhorizon = 10\n[truth]\nthrust_ratio = 0.92\n")
    code = main(["step", "--config", str(cfg), "--out", str(tmp_path / "out"), "--no-progress",
                 "--seeds", "2", "--figure-dir", str(tmp_path / "fig")])
    assert code == 0
    out = capsys.readouterr().out
    assert "OS LBMPC %" in out and "reproduced on" in out
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["config"]["scenario"]["repeats"] == 1
    assert m["config"]["controller_options"]["lbmpc"]["horizon"] == 10
    assert m["config"]["truth"]["thrust_ratio"] == 0.92
    assert (tmp_path / "out" / "step_response.png").stat().st_size > 10_000
    assert (tmp_path / "fig" / "step_response.png").is_file()
    seeds = json.loads((tmp_path / "out" / "seeds.json").read_text())
    assert seeds["seeds"] == [0, 1] and len(seeds["summaries"]) == 2
    traj = Trajectory.load_csv(tmp_path / "out" / "trajectory_lbmpc.csv")
    assert len(traj) == round((1.0 + 7.0) / 0.025)


@pytest.mark.parametrize(("cmd", "extra", "figure"), [
    ("mislearning", ["--duration", "8", "--learn-on", "2", "--pdf"], "mislearning"),
    ("ground-effect", ["--duration", "4", "--hold", "2"], "ground_effect"),
    ("hover", ["--duration", "3", "--warmup", "1"], "hover"),
])
def test_cli_scenarios_write_their_outputs(tmp_path, capsys, cmd, extra, figure):
    code = main([cmd, "--out", str(tmp_path), "--no-progress", "--horizon", "10", *extra])
    assert code == 0, capsys.readouterr().err
    assert (tmp_path / f"{figure}.png").stat().st_size > 10_000
    if "--pdf" in extra:
        assert (tmp_path / f"{figure}.pdf").is_file()
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["summary"] and m["config"]["controller_options"]["lbmpc"]["horizon"] == 10
    assert m["config"]["qp_paths"]["lbmpc"] == "riccati"  # the path "auto" took
    assert (tmp_path / "trajectory_lbmpc.csv").is_file()


def test_cli_bad_config_is_a_clean_error(tmp_path, capsys):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[truth]\nthrust = 1.0\n")
    assert main(["hover", "--config", str(cfg), "--out", str(tmp_path)]) == 2
    assert "unknown key(s) thrust" in capsys.readouterr().err
    assert main(["hover", "--config", str(tmp_path / "missing.toml")]) == 2


def test_a_step_cut_by_the_duration_is_not_measured():
    """Regression: `lbmpc step --duration 12` tabulated the cut third step (overshoot 0 %)."""
    from lbmpc.quadrotor.scenarios import StepScenario, run_step_scenario

    res = run_step_scenario(StepScenario(repeats=2, duration=12.0, close_hold=0.0),
                            controllers=("linear",))
    steps = res.metrics["linear"]["steps"]
    # Changes at 3, 6.5, 10 s; the third would need until 13.5 s: left out.
    assert [s["index"] for s in steps] == [0, 1]

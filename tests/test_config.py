"""TOML configuration: tables, checks and clear errors."""

from pathlib import Path

import pytest

from lbmpc.quadrotor.config import (
    ConfigError,
    ExperimentConfig,
    controller_option_names,
    load_experiment_config,
    plant_options_from_mapping,
    truth_from_mapping,
)
from lbmpc.quadrotor.scenarios import (
    GroundEffectScenario,
    HoverScenario,
    MislearningScenario,
    StepScenario,
)
from lbmpc.quadrotor.simulator import QuadrotorTruth

CONFIGS = Path(__file__).resolve().parents[1] / "configs"


def test_truth_fields_override_defaults_only_where_given():
    t = truth_from_mapping({"thrust_ratio": 1, "attitude_trim": [0.01, 0.0]})
    assert t.thrust_ratio == 1.0 and isinstance(t.thrust_ratio, float)
    assert t.attitude_trim == (0.01, 0.0)
    assert t.drag_linear == QuadrotorTruth().drag_linear


def test_truth_preset_nominal():
    t = truth_from_mapping({"preset": "nominal", "drag_linear": 0.1})
    assert t.thrust_ratio == QuadrotorTruth.nominal().thrust_ratio
    assert t.drag_linear == 0.1
    with pytest.raises(ConfigError, match="preset"):
        truth_from_mapping({"preset": "fast"})


@pytest.mark.parametrize(("table", "match"), [
    ({"thrust_ratoi": 1.0}, "unknown key.*thrust_ratoi"),
    ({"thrust_ratio": "high"}, "thrust_ratio: expected a number"),
    ({"thrust_ratio": True}, "expected a number"),
    ({"attitude_trim": [0.1]}, "attitude_trim: expected an array of 2"),
    ({"mass": -1.0}, "mass must be finite and > 0"),
])
def test_truth_errors_name_the_key(table, match):
    with pytest.raises(ConfigError, match=match):
        ExperimentConfig.from_mapping({"truth": table}, source="x.toml")


def test_errors_name_the_file(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text("[truth]\nmas = 1.3\n")
    with pytest.raises(ConfigError, match=r"bad.toml: \[truth\]"):
        load_experiment_config(f)
    f.write_text("[truth\n")
    with pytest.raises(ConfigError, match="invalid TOML"):
        load_experiment_config(f)


def test_unknown_table_and_controller_kind():
    with pytest.raises(ConfigError, match="unknown table"):
        ExperimentConfig.from_mapping({"trut": {}})
    with pytest.raises(ConfigError, match="unknown controller kind"):
        ExperimentConfig.from_mapping({"controller": {"mpc": {"horizon": 5}}})
    with pytest.raises(ConfigError, match="unknown controller option"):
        ExperimentConfig.from_mapping({"controller": {"horizn": 5}})
    with pytest.raises(ConfigError, match="horizon: expected an integer"):
        ExperimentConfig.from_mapping({"controller": {"horizon": 1.5}})


def test_controller_tables_merge_per_kind():
    cfg = ExperimentConfig.from_mapping(
        {"controller": {"horizon": 10, "lbmpc": {"upsilon_scale": 100}, "lqr": {"multiplier": 4}}})
    assert cfg.controller_options["lbmpc"] == {"horizon": 10, "upsilon_scale": 100.0}
    assert cfg.controller_options["linear"] == {"horizon": 10}
    assert cfg.controller_options["lqr"] == {"multiplier": 4.0}
    # A flag given on the command line overrides; None means "not given".
    assert cfg.options_for("lbmpc", horizon=12, solver=None)["horizon"] == 12
    assert "upsilon_scale" in controller_option_names("lbmpc")


def test_plant_options():
    opts = plant_options_from_mapping({"noise_std": [0, 0, 0, 0, 0], "substeps": 10,
                                       "wind": [1, 0, 0]})
    assert opts == {"noise_std": (0.0,) * 5, "substeps": 10, "wind": (1.0, 0.0, 0.0)}
    with pytest.raises(ConfigError, match="unknown key"):
        plant_options_from_mapping({"dt": 0.01})
    with pytest.raises(ConfigError, match="expected an array of 5"):
        plant_options_from_mapping({"noise_std": [0.0]})


def test_scenario_table_builds_the_dataclass_and_flags_win():
    cfg = ExperimentConfig.from_mapping({"scenario": {"hold": 2, "repeats": 3}}, source="s.toml")
    sc = cfg.scenario_as(StepScenario, repeats=4, seed=None)
    assert (sc.hold, sc.repeats, sc.seed) == (2.0, 4, 0)
    with pytest.raises(ConfigError, match=r"s.toml: \[scenario\].*unknown key"):
        cfg.scenario_as(HoverScenario)
    bad = ExperimentConfig.from_mapping({"scenario": {"repeats": 0}})
    with pytest.raises(ConfigError, match="repeats must be >= 1"):
        bad.scenario_as(StepScenario)


@pytest.mark.parametrize(("name", "cls"), [
    ("step.toml", StepScenario), ("mislearning.toml", MislearningScenario),
    ("ground-effect.toml", GroundEffectScenario), ("hover.toml", HoverScenario),
    ("step-attitude-gain-0.9.toml", StepScenario),
])
def test_example_configs_load(name, cls):
    cfg = load_experiment_config(CONFIGS / name)
    sc = cfg.scenario_as(cls)
    assert isinstance(sc, cls)


def test_example_configs_state_the_defaults():
    """The example files document the defaults: loading them changes nothing."""
    step = load_experiment_config(CONFIGS / "step.toml")
    assert step.scenario_as(StepScenario) == StepScenario()
    assert step.truth == QuadrotorTruth()
    mis = load_experiment_config(CONFIGS / "mislearning.toml")
    assert mis.scenario_as(MislearningScenario) == MislearningScenario()
    ge = load_experiment_config(CONFIGS / "ground-effect.toml")
    assert ge.scenario_as(GroundEffectScenario) == GroundEffectScenario()
    assert ge.truth == QuadrotorTruth()
    assert load_experiment_config(CONFIGS / "hover.toml").scenario_as(HoverScenario) == HoverScenario()

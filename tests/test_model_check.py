"""Tests of lbmpc.quadrotor.model_check and ``lbmpc check-model`` (the one-step error against D)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from lbmpc import cli
from lbmpc.model import LinearAffineModel
from lbmpc.quadrotor import D_BOUND, U_UPPER, X_LOWER, X_UPPER
from lbmpc.quadrotor.model_check import (
    ModelCheckResult,
    attitude_reach,
    check_model,
    quadrotor_boxes,
    quadrotor_model_check,
    truth_with,
)
from lbmpc.quadrotor.simulator import QuadrotorTruth, hover_point, propagate_many
from lbmpc.sets import Box

# A small generic system: 3 states, 2 inputs.
A = np.array([[1.0, 0.1, 0.0], [0.0, 1.0, 0.1], [0.0, 0.0, 0.9]])
B = np.array([[0.0, 0.0], [0.1, 0.0], [0.0, 1.0]])
K = np.array([0.0, -0.05, 0.0])
MODEL = LinearAffineModel(A, B, np.eye(3), K, 0.1)
D = Box.symmetric([0.01, 0.1, 0.05])
XL, XU = np.array([-1.0, -2.0, -0.5]), np.array([1.0, 2.0, 0.5])
UL, UU = np.array([-1.0, 0.0]), np.array([1.0, 3.0])


def nominal_step(X: np.ndarray, U: np.ndarray) -> np.ndarray:
    return X @ A.T + U @ B.T + K


def run(true_step, **kw) -> ModelCheckResult:
    kw.setdefault("n_samples", 2000)
    return check_model(true_step, MODEL, D, XL, XU, UL, UU, **kw)


# --------------------------------------------------------------------------- oracles


def test_constant_offset_inside_D_is_reported_exactly():
    offset = np.array([0.004, -0.07, 0.0])
    res = run(lambda X, U: nominal_step(X, U) + offset, state_names=("p", "v", "a"))
    assert res.passes and res.n_samples == 2000
    for i, c in enumerate(res.components):
        assert c.max_abs_error == pytest.approx(abs(offset[i]), abs=1e-12)
        assert c.inside and c.fraction_outside == 0.0 and c.n_outside == 0
        assert c.half_width == pytest.approx(D.half_widths[i])
        assert c.ratio == pytest.approx(abs(offset[i]) / D.half_widths[i], abs=1e-10)
        assert c.p99_abs_error == pytest.approx(abs(offset[i]), abs=1e-12)
    assert res.component("v").sign == -1 and res.component("p").sign == 1
    assert res.component("a").sign == 0
    assert res.worst.name == "v"  # 0.07/0.1 > 0.004/0.01


def test_constant_offset_outside_D_fails_that_component_only():
    offset = np.array([0.0, 0.15, 0.0])
    res = run(lambda X, U: nominal_step(X, U) + offset)
    assert not res.passes
    v = res.components[1]
    assert not v.inside and v.ratio == pytest.approx(1.5)
    assert v.fraction_outside == 1.0 and v.n_outside == res.n_samples
    assert [c.index for c in res.failing] == [1]
    assert res.components[0].inside and res.components[2].inside


def test_location_of_the_worst_sample_is_the_corner():
    # e1 = 0.02 x3², e3 = 0.04 u2: worst at |x3| = 0.5 and u2 = 3 (an input bound).
    def step(X, U):
        out = nominal_step(X, U)
        out[:, 0] += 0.02 * X[:, 2] ** 2
        out[:, 2] += 0.04 * U[:, 1]
        return out

    res = run(step, extreme_states=[2])
    c0, c2 = res.components[0], res.components[2]
    assert c0.max_abs_error == pytest.approx(0.02 * 0.25, rel=1e-12)
    assert abs(c0.x[2]) == 0.5 and c0.sign == 1 and c0.inside
    assert c2.max_abs_error == pytest.approx(0.12, rel=1e-12) and c2.u[1] == 3.0
    assert not c2.inside and c2.error == pytest.approx(0.12)
    # Without naming x3 extreme, no sample sits exactly on its bound.
    assert abs(run(step).components[0].x[2]) < 0.5


def test_parameters_are_drawn_per_group_and_recorded():
    def step(X, U, p):
        assert p.shape == (1,)
        return nominal_step(X, U) + np.array([p[0], 0.0, 0.0])

    res = run(step, param_lower=[-0.02], param_upper=[0.005], n_param_draws=50,
              param_names=["bias"], keep_samples=True)
    c = res.components[0]
    # The boundary share of the draws puts some on the parameter box's corners.
    assert c.max_abs_error == pytest.approx(0.02) and c.sign == -1
    assert c.params is not None and c.params[0] == pytest.approx(-0.02)
    assert not c.inside and 0.0 < c.fraction_outside < 1.0
    assert res.param_names == ("bias",)
    smp = res.samples
    assert smp is not None and smp.params is not None
    np.testing.assert_allclose(smp.E[:, 0], smp.params[:, 0], atol=1e-12)
    assert len(np.unique(smp.params[:, 0])) <= 50


def test_boundary_samples_and_raw_samples():
    res = run(nominal_step, keep_samples=True, extreme_states=[0], boundary_fraction=0.5)
    smp = res.samples
    assert smp is not None and res.n_boundary == 1000 and smp.boundary.sum() == 1000
    on_bound = np.isin(smp.U[smp.boundary], [UL, UU]).mean()
    assert 0.4 < on_bound < 0.6  # each named coordinate snapped with probability 1/2
    assert not np.isin(smp.U[~smp.boundary], [UL, UU]).any()
    assert not smp.X.flags.writeable and not smp.E.flags.writeable
    np.testing.assert_allclose(smp.E, 0.0, atol=1e-12)


def test_nonfinite_successors_count_as_outside():
    def step(X, U):
        out = nominal_step(X, U)
        out[0, 1] = np.nan
        return out

    res = run(step, n_samples=10)
    assert res.n_nonfinite == 1 and not res.passes
    assert res.components[1].max_abs_error == math.inf and res.components[1].n_outside == 1
    assert json.dumps(res.to_dict())  # inf written as null


def test_determinism_by_seed():
    def step(X, U):
        return nominal_step(X, U) + 0.01 * np.sin(X)

    a, b = run(step, seed=7, keep_samples=True), run(step, seed=7, keep_samples=True)
    c = run(step, seed=8)
    assert a.samples is not None and b.samples is not None
    np.testing.assert_array_equal(a.samples.X, b.samples.X)
    assert a.to_dict() == b.to_dict()
    assert a.components[1].max_abs_error != c.components[1].max_abs_error
    g1 = run(step, seed=np.random.default_rng(3))
    g2 = run(step, seed=np.random.default_rng(3))
    assert g1.to_dict() == g2.to_dict()


def test_to_dict_and_table():
    res = run(nominal_step, state_names=("p", "v", "a"), input_names=("f", "g"),
              extreme_states=["v"])
    d = json.loads(json.dumps(res.to_dict()))
    assert d["passes"] is True and d["state_names"] == ["p", "v", "a"]
    assert d["extreme_states"] == ["v"] and set(d["components"][0]["u"]) == {"f", "g"}
    text = res.table()
    lines = text.splitlines()
    assert len(lines) == 2 + 3 and lines[0].startswith("component")
    assert "v=" in lines[2] and "f=" in lines[2] and "yes" in lines[2]
    assert "custom" in res.table(where=lambda c: "custom")


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"n_samples": 0}, "n_samples must be an integer >= 1"),
        ({"boundary_fraction": 1.5}, "boundary_fraction must lie in"),
        ({"extreme_states": [5]}, "extreme_states"),
        ({"extreme_states": ["nope"]}, "no state named 'nope'"),
        ({"param_lower": [0.0]}, "param_lower and param_upper must be given together"),
        ({"param_lower": [1.0], "param_upper": [0.0]}, "param_lower must be <= param_upper"),
        ({"state_names": ["a"]}, "state_names must have 3 entries"),
    ],
)
def test_argument_errors_name_the_argument(kwargs, message):
    with pytest.raises(ValueError, match=message):
        run(nominal_step, **kwargs)


def test_bound_and_map_errors():
    with pytest.raises(ValueError, match=r"state_lower must have shape \(3,\)"):
        check_model(nominal_step, MODEL, D, XL[:2], XU, UL, UU)
    with pytest.raises(ValueError, match=r"input_lower must be <= input_upper.*input_lower\[1\]"):
        check_model(nominal_step, MODEL, D, XL, XU, [0.0, 5.0], UU)
    with pytest.raises(ValueError, match="D must have dimension 3"):
        check_model(nominal_step, MODEL, Box.symmetric([1.0]), XL, XU, UL, UU)
    with pytest.raises(TypeError, match=r"D must be a lbmpc\.sets\.Box"):
        check_model(nominal_step, MODEL, np.ones(3), XL, XU, UL, UU)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"true_step\(X, U\) must have shape \(\d+, 3\)"):
        check_model(lambda X, U: X[:, :2], MODEL, D, XL, XU, UL, UU, n_samples=5)


# ------------------------------------------------------------------------- quadrotor


def test_nominal_truth_at_hover_has_no_vertical_error():
    truth = QuadrotorTruth.nominal()
    s, u = hover_point(truth)
    res = quadrotor_model_check(truth, state_lower=s, state_upper=s, input_lower=u,
                                input_upper=u, n_samples=20)
    assert res.passes
    assert res.component("x3_dot").max_abs_error < 1e-9 < 1e-3 * D_BOUND[9]
    assert max(c.max_abs_error for c in res.components) < 1e-9


def test_nominal_truth_fails_vertically_at_large_tilt():
    res = quadrotor_model_check(QuadrotorTruth.nominal(), n_samples=4000, seed=1)
    vz = res.component("x3_dot")
    assert not res.passes and not vz.inside and vz.ratio > 2.5
    # Worst where the thrust is horizontal: tilt near 90°, a large thrust command.
    tilt = math.degrees(math.acos(math.cos(vz.x[2]) * math.cos(vz.x[6])))
    assert tilt > 75.0 and vz.u[2] > 14.0 and vz.sign == -1


def test_nominal_truth_passes_near_hover():
    xl, xu, ul, uu = quadrotor_boxes(tilt_max=math.radians(2.0), rate_max=0.5, speed_max=1.0,
                                     vz_max=1.0, thrust_min=13.0, thrust_max=15.0)
    res = quadrotor_model_check(QuadrotorTruth.nominal(), state_lower=xl, state_upper=xu,
                                input_lower=ul, input_upper=uu, n_samples=3000)
    assert res.passes
    assert res.component("x3_dot").ratio < 0.2


def test_truth_ranges_record_the_drawn_truths():
    res = quadrotor_model_check(
        QuadrotorTruth.nominal(), {"thrust_ratio_scale": (0.8, 1.2), "drag_scale": (0.0, 2.0)},
        n_samples=1000, n_truths=10, keep_samples=True)
    assert res.param_names == ("thrust_ratio_scale", "drag_scale")
    smp = res.samples
    assert smp is not None and smp.params is not None and smp.params.shape == (1000, 2)
    assert smp.params[:, 0].min() >= 0.8 and smp.params[:, 0].max() <= 1.2
    assert len(np.unique(smp.params[:, 0])) <= 10
    with pytest.raises(ValueError, match="'nosuch' is not a float field"):
        quadrotor_model_check(None, {"nosuch": (0.0, 1.0)}, n_samples=10)
    with pytest.raises(ValueError, match="mass must be finite and > 0"):
        quadrotor_model_check(None, {"mass": (-1.0, 1.0)}, n_samples=10)


def test_truth_with_scales_groups():
    base = QuadrotorTruth()
    t = truth_with(base, {"attitude_scale": 1.2, "drag_scale": 0.0, "mass": 1.5,
                          "thrust_ratio_scale": 0.5})
    assert t.attitude_n0 == pytest.approx(1.2 * base.attitude_n0)
    assert t.attitude_d1 == pytest.approx(1.2 * base.attitude_d1)
    assert t.attitude_d0 == pytest.approx(1.2 * base.attitude_d0)
    assert t.drag_linear == 0.0 and t.drag_quadratic == 0.0 and t.mass == 1.5
    assert t.thrust_ratio == pytest.approx(0.5 * base.thrust_ratio)


def test_quadrotor_boxes():
    xl, xu, ul, uu = quadrotor_boxes()
    np.testing.assert_array_equal(xl, X_LOWER)
    np.testing.assert_array_equal(xu, X_UPPER)
    xl, xu, ul, uu = quadrotor_boxes(tilt_max=0.3, rate_max=100.0, thrust_min=4.0,
                                     angle_cmd_max=0.1)
    assert xu[2] == xu[6] == 0.3 and xl[2] == -0.3 and xu[3] == X_UPPER[3]
    assert ul[2] == 4.0 and uu[2] == U_UPPER[2] and uu[0] == 0.1 and ul[1] == -0.1
    with pytest.raises(ValueError, match="thrust_min must be <= thrust_max"):
        quadrotor_boxes(thrust_min=10.0, thrust_max=5.0)
    with pytest.raises(ValueError, match="tilt_max must be finite and >= 0"):
        quadrotor_boxes(tilt_max=-1.0)


def test_attitude_reach_bang_bang():
    truth = QuadrotorTruth.nominal()
    cmax = math.radians(35.0)
    r = attitude_reach(truth, cmax)
    assert r.theta_max == pytest.approx(r.theta_max_linear, abs=1e-9)
    assert r.w_max == pytest.approx(r.w_max_linear, abs=1e-9)
    # Above a full reversal (0.71 cmd), below a DC gain of 1; about 26.7° for 35°.
    assert 0.71 * cmax < r.theta_max < cmax
    assert math.degrees(r.theta_max) == pytest.approx(26.7, abs=0.1)
    assert 4.8 < r.w_max < 5.1
    # No random bang-bang sequence gets further.
    rng = np.random.default_rng(0)
    s0, u0 = hover_point(truth)
    S = np.tile(s0, (300, 1))
    signs = rng.choice([-1.0, 1.0], size=(300, 2))
    top = np.zeros(2)
    for _ in range(80):
        signs = np.where(rng.random(signs.shape) < 0.15, -signs, signs)
        S = propagate_many(S, np.column_stack([cmax * signs, np.full(300, u0[2])]), truth)
        top = np.maximum(top, np.abs(S[:, [2, 3]]).max(axis=0))
    assert top[0] <= r.theta_max + 1e-9 and top[1] <= r.w_max + 1e-9


# ------------------------------------------------------------------------------- CLI

NEAR_HOVER = ["--truth", "nominal", "--tilt-max", "2", "--rate-max", "0.5", "--speed-max", "1",
              "--vz-max", "1", "--thrust-min", "13", "--thrust-max", "15"]


def test_cli_passes_near_hover_and_writes_files(tmp_path, capsys):
    code = cli.main(["check-model", "--quick", *NEAR_HOVER, "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 0, out
    assert "PASS" in out and "x3_dot" in out and "D half-width" in out
    data = json.loads((tmp_path / "model_check.json").read_text())
    assert data["result"]["passes"] is True and data["result"]["n_samples"] == 3000
    assert data["truth"]["base"] == "nominal"
    assert (tmp_path / "model_check.png").stat().st_size > 10_000
    assert sorted(p.name for p in tmp_path.iterdir()) == ["manifest.json", "model_check.json",
                                                          "model_check.png"]  # no temp file left


def test_cli_fails_on_the_full_box(capsys):
    code = cli.main(["check-model", "--quick", "--truth", "nominal", "--set",
                     "tilt_compensation=true", "--range", "mass_scale=0.9:1.1"])
    out = capsys.readouterr().out
    assert code == 1
    assert "FAIL" in out and "x3_dot" in out and "mass_scale=" in out


@pytest.mark.parametrize(
    "argv",
    [
        ["--set", "nosuch=1"],
        ["--set", "tilt_compensation=maybe"],
        ["--set", "thrust_ratio"],
        ["--range", "mass=2:1"],
        ["--range", "bogus=1:2"],
        ["--thrust-min", "17", "--thrust-max", "5"],
        ["--tilt-max", "-3"],
        ["--samples", "0"],
    ],
)
def test_cli_bad_arguments_exit_2(argv, capsys):
    assert cli.main(["check-model", "--quick", *argv]) == 2
    assert "error" in capsys.readouterr().err


def test_cli_out_that_is_a_file_is_refused_before_sampling(tmp_path, capsys, monkeypatch):
    (tmp_path / "f").write_text("x")
    monkeypatch.setattr("lbmpc.quadrotor.model_check.quadrotor_model_check",
                        lambda *a, **k: pytest.fail("sampled before checking --out"))
    assert cli.main(["check-model", "--quick", "--out", str(tmp_path / "f")]) == 2
    assert "--out" in capsys.readouterr().err


def test_cli_unparsable_number_exits_2():
    with pytest.raises(SystemExit) as exc:
        cli.main(["check-model", "--samples", "many"])
    assert exc.value.code == 2

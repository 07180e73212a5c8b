"""`lbmpc study learning`: the map of where learning helps (quick variant, statistics)."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from matplotlib.image import imread

from lbmpc.campaign.study import (
    MISMATCHES,
    StudyCell,
    StudySettings,
    conclusions,
    fly_cell,
    summarise_study,
)
from lbmpc.cli import main
from lbmpc.outputs import read_manifest


def _row(mismatch, size, seed, controller, overshoot, rms=0.5, settle=2.0):
    return {"manoeuvre": "step", "mismatch": mismatch, "size": size, "seed": seed,
            "controller": controller, "overshoot_pct": overshoot, "settling_s": settle,
            "rms_x1_m": rms, "rms_x3_m": 0.01, "plant_status": "ok", "n_fallback": 0}


def test_paired_statistics_and_verdicts():
    rows = []
    for seed, (ol, ob) in enumerate([(1.0, 2.0), (1.2, 2.0), (0.8, 2.0)]):  # 50, 40, 60 %
        rows += [_row("drag", 2.0, seed, "lbmpc", ol, rms=0.50),
                 _row("drag", 2.0, seed, "linear", ob, rms=0.52)]
        rows += [_row("drag", 0.0, seed, "lbmpc", 2.0 + 0.01 * seed), _row("drag", 0.0, seed, "linear", 1.0)]
    by = {s.size: s for s in summarise_study(rows)}
    m, lo, hi = by[2.0].overshoot_reduction_pct
    assert m == pytest.approx(50.0)
    half = 4.302652729911275 * 10.0 / math.sqrt(3)  # t(0.975, 2) · s / √n
    assert (lo, hi) == pytest.approx((50.0 - half, 50.0 + half))
    assert by[2.0].verdict == "helps" and by[0.0].verdict == "hurts"
    assert by[2.0].rms_diff_cm[0] == pytest.approx(-2.0)
    text = " ".join(conclusions(list(by.values()), rows))
    assert "lowers the later steps' overshoot in 1 cell, most with drag 2×: 50 %" in text
    assert "raises the overshoot in 1 cell, most with drag 0×" in text


def test_a_cell_is_paired_and_deterministic():
    settings = StudySettings.quick()
    cell = StudyCell("latency", 2.0)
    a = fly_cell(settings, cell, 3)
    assert fly_cell(settings, cell, 3) == a  # same seed, same flights
    assert [r["controller"] for r in a] == ["lbmpc", "linear"]
    assert all(r["plant_status"] == "ok" for r in a)
    assert MISMATCHES["latency"].faults(2.0)[0].samples == 2 and MISMATCHES["latency"].faults(0.0) == ()


def test_settings_are_checked():
    with pytest.raises(ValueError, match="unknown"):
        StudySettings(mismatches=("wind",))
    with pytest.raises(ValueError, match="start with 'lbmpc'"):
        StudySettings(controllers=("linear", "lbmpc"))
    with pytest.raises(ValueError, match="tunings must be"):
        StudySettings(tunings=("loose",))


def test_the_matched_tuning_reaches_the_estimator():
    from lbmpc import quadrotor as quad
    from lbmpc.quadrotor.learning import quadrotor_ekf_tuning

    assert quadrotor_ekf_tuning(noise="matched").Xi[4, 4] == pytest.approx(0.002**2)
    with pytest.raises(ValueError, match="noise must be one of"):
        quadrotor_ekf_tuning(noise="loud")
    cells = StudySettings.quick(tunings=("paper", "matched")).cells()
    assert [c.tuning for c in cells] == ["paper", "paper", "matched", "matched"]
    # The study hands the tuning to the estimators: the same cell flies differently.
    settings = StudySettings.quick(tunings=("paper", "matched"))
    paper, matched = (fly_cell(settings, StudyCell("attitude_gain", 0.7, "step", t), 0)
                      for t in ("paper", "matched"))
    assert [r["tuning"] for r in matched] == ["matched", "matched"]
    assert paper[0]["overshoot_pct"] != matched[0]["overshoot_pct"]
    assert quad.make_controller("linear", estimator_options={"noise": "matched"}).estimator.learning is False


def test_quick_study_command_writes_its_map(tmp_path, capsys):
    out = tmp_path / "study"
    assert main(["study", "learning", "--quick", "--out", str(out), "--workers", "0",
                 "--no-progress"]) == 0
    assert read_manifest(out).status == "complete"
    data = json.loads((out / "study.json").read_text())
    assert len(data["rows"]) == 2 * 1 * 2  # cells × seeds × controllers
    assert {s["verdict"] for s in data["summaries"]} <= {"helps", "hurts", "unclear", "one seed",
                                                          "no overshoot to reduce"}
    for name in ("heatmap_step_linear.png", "beta.png"):
        assert imread(out / name).ndim == 3
    page = (out / "study.html").read_text()
    assert "When does the learning help?" in page and "**" not in page
    assert "one seed" in capsys.readouterr().out
    rows = (out / "rows.csv").read_text().splitlines()
    assert rows[0].startswith("plant,tuning,manoeuvre,mismatch,size,seed,controller")
    assert len(rows) == 5
    assert np.isfinite(float(rows[1].split(",")[7]))  # the overshoot of the later steps
    # Re-analysed from its rows without flying: the same summaries.
    again = tmp_path / "again"
    assert main(["study", "learning", "--from-results", str(out), "--out", str(again),
                 "--no-progress"]) == 0
    assert json.loads((again / "study.json").read_text())["summaries"] == data["summaries"]


def test_claims_not_reproduced_are_set_against_the_map():
    from lbmpc.campaign.study import claims_against_map

    rows = []
    for seed in range(3):
        for size, (ol, ob, fl, fb) in {0.7: (1.0, 2.0, 1.9, 2.0), 1.0: (0.5, 0.5, 0.5, 0.5)}.items():
            for ctrl, os_, first in (("lbmpc", ol, fl), ("linear", ob, fb)):
                r = _row("attitude_gain", size, seed, ctrl, os_ + 0.01 * seed)
                r["overshoot_first_pct"] = first
                rows.append(r)
    notes = claims_against_map(["step.overshoot", "step.improves", "step.closer", "mislearning.fall"],
                               summarise_study(rows))
    assert notes["step.overshoot"].startswith("reproduces in the map with attitude-loop gain 0.7×")
    assert notes["step.improves"].startswith("reproduces in the map with attitude-loop gain 0.7×")
    assert "without them" in notes["step.closer"]
    assert notes["mislearning.fall"].startswith("outside the map")
    flat = [r for r in rows if r["size"] == 1.0]
    assert claims_against_map(["step.overshoot"], summarise_study(flat))["step.overshoot"].startswith(
        "no cell of the map reaches a 30 % reduction; the largest is attitude-loop gain 1×")


def test_the_report_gains_the_map(tmp_path):
    from lbmpc.cli.report import build_blocks
    from lbmpc.quadrotor.report import Claim

    study_dir = tmp_path / "study"
    assert main(["study", "learning", "--quick", "--out", str(study_dir), "--workers", "0",
                 "--no-progress"]) == 0
    study = json.loads((study_dir / "study.json").read_text())
    claim = Claim("step.overshoot", "step", "LBMPC overshoots less", "62 %", "-9 %", False, "why")
    fall = Claim("mislearning.fall", "mislearning", "The height drops sharply", "0.1 m", "0.68 m",
                 False, "bounded mis-learning gives a bounded offset")
    blocks = build_blocks(tmp_path, [claim, fall], {}, None, study=study, study_dir=study_dir,
                          provenance={"lbmpc_version": "x"})
    kinds = [b.kind for b in blocks]
    assert "img" in kinds and any(b.text.startswith("When does the learning help") for b in blocks)
    (table,) = [b for b in blocks if b.kind == "table" and b.headers[1] == "in the mismatch map"]
    assert table.rows[0][0] == "LBMPC overshoots less" and "map" in table.rows[0][1]
    assert table.rows[1][1].endswith("why it is not reproduced: bounded mis-learning gives a "
                                     "bounded offset")  # outside the map: its own mechanism


def test_the_mismatch_maps_onto_rotorpy():
    pytest.importorskip("rotorpy")
    from lbmpc.quadrotor.rotorpy_plant import RotorpyPlant, hummingbird_params

    base = RotorpyPlant()
    gain = MISMATCHES["attitude_gain"].rotorpy_plant(0.7)
    assert gain.attitude_gain == pytest.approx(0.7 * base.attitude_gain)
    thrust = MISMATCHES["thrust_ratio"].rotorpy_plant(1.1)
    assert thrust.thrust_scale == pytest.approx(1.1 * base.thrust_scale)
    assert MISMATCHES["drag"].rotorpy_plant(2.0).attitude_gain == base.attitude_gain
    with pytest.raises(ValueError, match="plants must be"):
        StudySettings(plants=("gazebo",))
    cells = StudySettings.quick(plants=("simulator", "rotorpy")).cells()
    assert [c.plant for c in cells] == ["simulator", "simulator", "rotorpy", "rotorpy"]
    assert hummingbird_params()["kd_att"] > 0  # what attitude_damping scales

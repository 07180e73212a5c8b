"""benchmarks/run_all.py: the README block it regenerates and the targets it checks
(rendering only: the benchmarks themselves are not run in the suite)."""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path
from types import ModuleType

import pytest

ROOT = Path(__file__).resolve().parents[1]


def _run_all() -> ModuleType:
    spec = importlib.util.spec_from_file_location("run_all", ROOT / "benchmarks" / "run_all.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    sys.modules["run_all"] = mod
    spec.loader.exec_module(mod)
    return mod


def _scale_json(n60: float, n120: float, ratio15: float) -> dict[str, object]:
    def run(kind: str, N: int, med: float, ratio: float) -> dict[str, object]:
        return {"kind": kind, "N": N, "n_var": 3 * N + 3,
                "paths": {"riccati": {"step": {"median": med, "p99": 2 * med}},
                          "per_group": {"step": {"median": ratio * med, "p99": 3 * med}}},
                "ratio_median": {"per_group": ratio}, "max_abs_du": {"per_group": 1e-11}}

    return {"machine": {"date": "2026-12-20", "cpu": "test CPU", "nproc": 2,
                        "loadavg_start": [0.1], "loadavg_end": [0.2], "versions": {"numpy": "x"}},
            "A": {"runs": [run("lbmpc", 15, 100.0, ratio15), run("lbmpc", 60, n60, 4.0),
                           run("lbmpc", 120, n120, 10.0)]},
            "C": {"riccati": {"items": {"estimator.update": {"median": 10.0, "share": 0.1}},
                              "step_plain": {"median": 100.0}, "bare": {"median": 50.0},
                              "ratio_plain_step_over_bare_median": 2.0}}}


def test_the_summary_checks_the_targets_from_the_numbers(tmp_path: Path) -> None:
    ra = _run_all()
    (tmp_path / "scale.json").write_text(json.dumps(_scale_json(250.0, 700.0, 1.3)))
    (tmp_path / "sets.json").write_text(json.dumps({"omega_new_s": [2.0, 3.0, 2.5],
                                                    "cli_new_s": [40.0]}))
    block = ra.summary(tmp_path)
    assert block.startswith(ra.BEGIN) and block.endswith(ra.END)
    rows = {line.split("|")[1].strip(): line for line in block.splitlines()
            if line.startswith("| ")}
    assert "met" in rows["LBMPC step at N = 60 ≤ 300 µs"] and "not met" not in rows[
        "LBMPC step at N = 60 ≤ 300 µs"]
    assert "**not met**" in rows["LBMPC step at N = 120 ≤ 600 µs"]
    assert "1.30×" in rows["N = 15 not slower than today's path"]
    assert "**not met**" in rows["default step ≤ 1.5 × the bare solver work"]
    assert "2.5 s" in rows["Ω at α* ≤ 10 s"] and "**not met**" in rows["`lbmpc sets` ≤ 30 s"]
    assert "test CPU" in block


def test_the_block_is_replaced_between_the_markers_only() -> None:
    ra = _run_all()
    text = f"intro\n{ra.BEGIN}\nold numbers\n{ra.END}\noutro\n"
    new = ra.replace_block(text, f"{ra.BEGIN}\nnew\n{ra.END}")
    assert new == f"intro\n{ra.BEGIN}\nnew\n{ra.END}\noutro\n"
    with pytest.raises(ValueError, match="benchmarks:begin"):
        ra.replace_block("no markers here", "x")
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    assert readme.count(ra.BEGIN) == 1 and readme.count(ra.END) == 1
    assert readme.index(ra.BEGIN) < readme.index(ra.END)


def test_a_failed_part_leaves_the_readme_alone(tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                                               capsys: pytest.CaptureFixture[str]) -> None:
    ra = _run_all()
    readme = tmp_path / "README.md"
    readme.write_text(f"a\n{ra.BEGIN}\nkept\n{ra.END}\n", encoding="utf-8")

    def fake_run(name: str, script: str, args: object, out: Path) -> dict[str, object]:
        (out / f"{name}.md").write_text("report")
        return {"name": name, "command": script, "returncode": 1, "ok": False, "wall_s": 0.0}

    monkeypatch.setattr(ra, "run_part", fake_run)
    code = ra.main(["--only", "sets", "--out", str(tmp_path / "out"), "--write-readme",
                    "--readme", str(readme)])
    assert code == 1
    assert "kept" in readme.read_text(encoding="utf-8")
    assert "the README was not touched" in capsys.readouterr().err
    assert ra.main(["--only", "nope", "--out", str(tmp_path / "o2")]) == 2
    assert not (tmp_path / "o2").exists()  # refused before anything is created
    assert "the parts are step, scale" in capsys.readouterr().err
    assert ra.main(["--only", "", "--out", str(tmp_path / "o3")]) == 2
    assert ra.main(["--from-results", str(tmp_path / "nowhere")]) == 2
    # A run of some parts cannot rewrite the README (its block holds every part).
    partial = tmp_path / "partial"
    partial.mkdir()
    (partial / "run_all.json").write_text(json.dumps({"parts": [
        {"name": "sets", "command": "x", "returncode": 0, "ok": True, "wall_s": 1.0}]}))
    assert ra.main(["--from-results", str(partial), "--write-readme",
                    "--readme", str(readme)]) == 1
    assert "kept" in readme.read_text(encoding="utf-8")

"""Tests of the ``lbmpc sets`` subcommand (small caps so that it runs in seconds)."""

from __future__ import annotations

import argparse

import numpy as np
import pytest

from lbmpc.cli import sets as sets_cli


def run_cli(argv: list[str]) -> int:
    """Through ``lbmpc.cli.main`` once the lead registers ``sets``; else a local parser."""
    try:
        from lbmpc import cli

        if "sets" in getattr(cli, "SUBCOMMANDS", ()):
            return int(cli.main(["sets", *argv]))
    except ImportError:  # pragma: no cover
        pass
    parser = argparse.ArgumentParser(prog="lbmpc")
    sets_cli.register(parser.add_subparsers(dest="command"))
    args = parser.parse_args(["sets", *argv])
    return int(args.func(args))


def test_sets_cli_reports_rows_and_emptiness(tmp_path, capsys):
    code = run_cli(["--alpha", "0.2", "--max-iter", "3", "--save", "--plot", "--out", str(tmp_path)])
    assert code == 0
    out = capsys.readouterr().out
    assert "X ⊖ D : 20 rows" in out
    assert "ω (eq. 11): 72 rows as laid out, 36 after removing redundant rows" in out
    assert "status: empty" in out  # Ω(D) at α = 1
    assert "x1: F∞ ±3.321" in out and "> X" in out and "> U" in out
    assert "iteration cap" in out  # the capped Ω(0.2 D)
    from lbmpc.outputs import read_manifest

    assert read_manifest(tmp_path).status == "complete"
    data = np.load(tmp_path / "sets.npz")
    assert data["X_minus_D_F"].shape == (20, 10)
    assert data["omega_F"].shape == (72, 13)
    assert data["Omega_F"].shape[1] == 13 and float(data["alpha"]) == pytest.approx(0.2)
    assert (tmp_path / "sets.png").stat().st_size > 1000


def test_sets_cli_rejects_bad_options(capsys):
    assert run_cli(["--lam", "1.5"]) == 2
    assert run_cli(["--alpha", "0"]) == 2
    err = capsys.readouterr().err  # errors go to stderr, one line each, naming the flag
    assert "lbmpc sets: error: --lam must lie in (0, 1]" in err
    assert "lbmpc sets: error: --alpha must lie in (0, 1]" in err


def test_sets_cli_checks_out_before_computing(tmp_path, capsys):
    (tmp_path / "f").write_text("x")
    assert run_cli(["--save", "--out", str(tmp_path / "f")]) == 2
    assert "is a file, not a folder" in capsys.readouterr().err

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
    data = np.load(tmp_path / "sets.npz")
    assert data["X_minus_D_F"].shape == (20, 10)
    assert data["omega_F"].shape == (72, 13)
    assert data["Omega_F"].shape[1] == 13 and float(data["alpha"]) == pytest.approx(0.2)
    assert (tmp_path / "sets.png").stat().st_size > 1000


def test_sets_cli_rejects_bad_options(capsys):
    assert run_cli(["--lam", "1.5"]) == 2
    assert run_cli(["--alpha", "0"]) == 2
    assert "error" in capsys.readouterr().out

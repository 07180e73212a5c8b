"""Helpers shared by the subcommands: options, progress bar, tables, output folders."""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any, TextIO

__all__ = ["ProgressBar", "add_run_options", "format_table", "output_dir", "write_json"]


def add_run_options(
    parser: argparse.ArgumentParser, *, duration: float | None, out: str, seed: int = 0
) -> None:
    """``--seed``, ``--duration`` (if the scenario has one), ``--out``, ``--no-progress``."""
    parser.add_argument("--seed", type=int, default=seed, help=f"noise seed (default {seed})")
    if duration is not None:
        parser.add_argument(
            "--duration", type=float, default=None,
            help=f"length of the run in seconds (default {duration:g})",
        )
    parser.add_argument("--out", default=out, help=f"output folder (default {out})")
    parser.add_argument("--no-progress", action="store_true", help="do not draw a progress bar")


def output_dir(path: str | Path) -> Path:
    """Create (if needed) and return the output folder."""
    p = Path(path)
    p.mkdir(parents=True, exist_ok=True)
    return p


def write_json(path: Path, data: Any) -> Path:
    """Write ``data`` as indented JSON; NaN is written as null."""

    def clean(v: Any) -> Any:
        if isinstance(v, float) and v != v:
            return None
        if isinstance(v, dict):
            return {k: clean(x) for k, x in v.items()}
        if isinstance(v, list | tuple):
            return [clean(x) for x in v]
        return v

    path.write_text(json.dumps(clean(data), indent=2, default=str) + "\n")
    return path


def format_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    """A plain-text table with right-aligned numbers."""

    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return "—" if v != v else f"{v:.3f}"
        return str(v)

    cells = [[fmt(v) for v in row] for row in rows]
    widths = [max(len(h), *(len(r[i]) for r in cells)) if cells else len(h)
              for i, h in enumerate(headers)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(headers, widths, strict=True)),
             "  ".join("-" * w for w in widths)]
    for r in cells:
        lines.append("  ".join(c.rjust(w) for c, w in zip(r, widths, strict=True)))
    return "\n".join(lines)


class ProgressBar:
    """A one-line progress bar on stderr, redrawn at most ten times a second."""

    def __init__(self, label: str, *, enabled: bool = True, stream: TextIO | None = None) -> None:
        self.label = label
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stderr
        self._last = 0.0
        self._t0 = time.perf_counter()

    def __call__(self, done: int, total: int) -> None:
        if not self.enabled:
            return
        now = time.perf_counter()
        if done < total and now - self._last < 0.1:
            return
        self._last = now
        frac = done / max(total, 1)
        bar = "#" * int(30 * frac)
        self.stream.write(
            f"\r{self.label:<14} [{bar:<30}] {100 * frac:5.1f}%  {now - self._t0:5.1f}s"
        )
        if done >= total:
            self.stream.write("\n")
        self.stream.flush()

    def close(self) -> None:
        """End the line if the run stopped early."""
        if self.enabled:
            self.stream.write("\n")
            self.stream.flush()

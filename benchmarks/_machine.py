"""What every benchmark prints first: the machine, its load and the versions measured.

Shared by the scripts of this folder (they run as ``python benchmarks/NAME.py``, which
puts this folder on ``sys.path``). Importing it imports nothing heavy: the scripts set
the BLAS thread variables before numpy is imported, and :func:`machine_info` imports
numpy only when called.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import platform
from collections.abc import Sequence
from typing import Any

#: The variables that set the BLAS threads (the scripts set them before importing numpy).
BLAS_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def loadavg() -> list[float]:
    """The 1, 5 and 15 min load averages, rounded (empty where the OS has none)."""
    return [round(x, 2) for x in os.getloadavg()] if hasattr(os, "getloadavg") else []


def cpu_model() -> str:
    """The CPU's model name (from /proc/cpuinfo on Linux)."""
    cpu = platform.processor() or "unknown"
    with contextlib.suppress(OSError), open("/proc/cpuinfo", encoding="utf-8") as fh:
        for line in fh:
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return cpu


def machine_info(modules: Sequence[str]) -> dict[str, Any]:
    """CPU model, cores, load, BLAS threads and the versions of ``modules`` (those
    installed): the context of a benchmark's numbers."""
    from importlib.metadata import version

    import numpy as np

    versions: dict[str, str] = {"python": platform.python_version(), "numpy": np.__version__}
    for mod in modules:
        with contextlib.suppress(Exception):
            versions[mod] = version(mod)
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        usable = os.cpu_count() or 1
    return {
        "date": _dt.datetime.now().astimezone().isoformat(timespec="seconds"),
        "cpu": cpu_model(),
        "nproc": os.cpu_count(),
        "usable_cores": usable,
        "platform": platform.platform(),
        "blas_threads": {v: os.environ.get(v, "") for v in BLAS_VARS},
        "loadavg_start": loadavg(),
        "versions": versions,
    }

"""Start-up: what building a controller imports, the shortcuts that keep it quick, and the
notice of the first run after an install (numba compiling the kernels).

Not timed (``benchmarks/bench_startup.py`` measures it): the tests check that the
heavy modules a controller does not need stay unimported, that each shortcut gives the
bits of the code it replaces, and that the compile notice appears exactly when numba
compiles (subprocesses with their own, empty ``NUMBA_CACHE_DIR``, on one small kernel:
compiling them all takes about a minute).
"""

from __future__ import annotations

import json
import logging
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np

from lbmpc.sets import Box, Polytope, lp_max

ROOT = Path(__file__).resolve().parents[1]

#: Modules that neither ``import lbmpc`` nor building a controller and flying it need.
NOT_NEEDED = (
    "scipy.signal", "scipy.optimize", "scipy.spatial", "scipy.sparse", "scipy.stats",
    "scipy.interpolate", "osqp", "clarabel", "quadprog", "jinja2", "matplotlib", "dask",
    "distributed", "tqdm", "cvxpy", "gymnasium", "control",
)


def _run(code: str, env: dict[str, str] | None = None) -> subprocess.CompletedProcess[str]:
    full_env = dict(os.environ, **(env or {}))
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                          text=True, env=full_env, check=True, timeout=300)


# ----------------------------------------------------------------------------- imports


def test_building_and_flying_a_controller_imports_nothing_it_does_not_need(tmp_path):
    """With the observer gains in the cache (the first run on a machine computes them
    through scipy.signal, lbmpc.learning.observer.observer_gain)."""
    code = f"""
        import json, sys
        import numpy as np
        from lbmpc.quadrotor import make_controller
        from lbmpc.quadrotor.scenarios import hover_state
        from lbmpc.quadrotor.simulator import QuadrotorSimulator

        sim = QuadrotorSimulator(seed=0)
        for kind in ("lbmpc", "linear", "offset_free", "lqr"):
            ctrl = make_controller(kind)
            y = sim.reset(hover_state(-1.0, 0.0, 1.0), seed=0)
            ctrl.reset(y)
            for i in range(5):
                y = sim.step(ctrl.step(y, np.array([1.0, 0.0, 1.0])))
        print(json.dumps([m for m in {NOT_NEEDED!r} if m in sys.modules]))
    """
    env = {"LBMPC_CACHE_DIR": str(tmp_path)}
    _run(code, env)  # fills the cache
    assert json.loads(_run(code, env).stdout.strip().splitlines()[-1]) == []


def test_the_solver_registry_finds_the_backends_without_importing_them():
    code = """
        import json, sys
        from lbmpc.solvers import available_solvers
        names = available_solvers()
        loaded = [m for m in ("quadprog", "osqp", "clarabel") if m in sys.modules]
        print(json.dumps([names, loaded]))
    """
    names, loaded = json.loads(_run(code).stdout.strip().splitlines()[-1])
    assert names[0] == "daqp" and loaded == []
    from lbmpc.solvers import available_solvers

    assert tuple(names) == available_solvers()


# ----------------------------------------------------------------------------- pole placement


def test_the_observer_gain_cache_gives_scipys_bits_and_spares_its_import(tmp_path, monkeypatch):
    """First process: scipy.signal computes the gains and they are stored; a second
    process reads them without importing scipy.signal; both equal scipy's own result bit
    for bit, for random problems and for the quadrotor's gains; an empty LBMPC_CACHE_DIR
    switches the cache off; a damaged file is recomputed."""
    code = """
        import json, sys
        import numpy as np
        from lbmpc.learning.observer import observer_gain
        rng = np.random.default_rng(3)
        out = []
        for n in (2, 3, 4):
            A, C = rng.normal(size=(n, n)), rng.normal(size=(1, n))
            out.append(observer_gain(A, C, np.linspace(0.2, 0.6, n)).tobytes().hex())
        from lbmpc.quadrotor import make_controller
        make_controller("lbmpc")
        print(json.dumps([out, "scipy.signal" in sys.modules]))
    """
    env = {"LBMPC_CACHE_DIR": str(tmp_path / "cache")}
    first, imported_first = json.loads(_run(code, env).stdout.strip().splitlines()[-1])
    files = sorted((tmp_path / "cache").glob("observer-gain-*.npy"))
    assert imported_first and len(files) >= 4  # three random problems and the quadrotor's
    second, imported_second = json.loads(_run(code, env).stdout.strip().splitlines()[-1])
    assert second == first and not imported_second
    # The gains without the cache (scipy.signal.place_poles), in this process.
    from lbmpc.learning.observer import observer_gain

    monkeypatch.setenv("LBMPC_CACHE_DIR", "")
    rng = np.random.default_rng(3)
    for n, got in zip((2, 3, 4), first, strict=True):
        A, C = rng.normal(size=(n, n)), rng.normal(size=(1, n))
        assert observer_gain(A, C, np.linspace(0.2, 0.6, n)).tobytes().hex() == got
    files[0].write_bytes(b"not an npy file")
    damaged, _ = json.loads(_run(code, env).stdout.strip().splitlines()[-1])
    assert damaged == first
    for f in files:  # a file of the right shape and type whose gain is wrong: recomputed
        np.save(f, np.zeros_like(np.load(f)))
    wrong, imported_wrong = json.loads(_run(code, env).stdout.strip().splitlines()[-1])
    assert wrong == first and imported_wrong
    off, imported_off = json.loads(_run(code, {"LBMPC_CACHE_DIR": ""}).stdout.strip()
                                   .splitlines()[-1])
    assert off == first and imported_off


# ----------------------------------------------------------------------------- sets without LPs


def _reference_remove_redundant(P: Polytope, tol: float = 1e-9) -> Polytope:
    """The redundancy removal before it shared one HiGHS model: one linprog per LP."""
    from lbmpc.sets import _dedupe

    P = _dedupe(P)
    if P.n_rows == 0:
        return P
    F, h = np.asarray(P.F), np.asarray(P.h)
    if lp_max(np.zeros(P.dim), F, h)[0] == "infeasible":
        return Polytope.empty(P.dim)
    keep = np.ones(P.n_rows, dtype=bool)
    eye = np.eye(P.dim)
    if P.n_rows > 2 * P.dim and P.is_bounded():
        up = np.array([lp_max(e, F, h)[1] for e in eye])
        lo = -np.array([lp_max(-e, F, h)[1] for e in eye])
        hb = np.asarray(Box(np.minimum(lo, up), np.maximum(lo, up)).support(F))
        keep &= ~(hb < h - 1e3 * tol)
    for i in np.flatnonzero(keep):
        keep[i] = False
        A = np.vstack([F[keep], F[i : i + 1]])
        b = np.concatenate([h[keep], [h[i] + 1.0]])
        status, val, _ = lp_max(F[i], A, b)
        if not (status == "optimal" and val <= h[i] + tol):
            keep[i] = True
    return Polytope(F[keep], h[keep])


def _random_polytopes(rng: np.random.Generator, count: int):
    for k in range(count):
        n, m = int(rng.integers(1, 6)), int(rng.integers(1, 25))
        F = rng.normal(size=(m, n))
        h = F @ (0.1 * rng.normal(size=n)) + rng.uniform(0.1, 2.0, m)
        if k % 4 == 1:  # bounded: with a box around it
            F, h = np.vstack([F, np.eye(n), -np.eye(n)]), np.concatenate([h, np.full(2 * n, 3.0)])
        elif k % 4 == 2:  # rows touching the corners of a box (weakly redundant)
            F = np.vstack([np.eye(n), -np.eye(n), rng.choice([-1.0, 1.0], size=(4, n))])
            h = np.concatenate([np.ones(2 * n), np.full(4, float(n))])
        elif k % 4 == 3:  # integer rows, duplicates, sometimes empty
            F = rng.integers(-2, 3, size=(m, n)).astype(float)
            h = rng.integers(-1, 4, size=m).astype(float)
        yield Polytope(F, h)


def test_redundancy_removal_on_one_model_keeps_the_rows_of_one_lp_each():
    rng = np.random.default_rng(5)
    for P in _random_polytopes(rng, 80):
        new, ref = P.remove_redundant(), _reference_remove_redundant(P)
        assert np.asarray(new.F).tobytes() == np.asarray(ref.F).tobytes()
        assert np.asarray(new.h).tobytes() == np.asarray(ref.h).tobytes()


def _random_boxes(rng: np.random.Generator, count: int):
    """Polytopes with one non-zero per row: ±1 (as from_bounds), other coefficients,
    a side missing (unbounded), signed zeros, empty ones."""
    for k in range(count):
        n = int(rng.integers(1, 5))
        centre = rng.normal(size=n) * 3
        rows, rhs = [], []
        for j in range(n):
            for side in (1.0, -1.0):
                if k % 5 == 3 and rng.random() < 0.2:
                    continue
                for _ in range(int(rng.integers(1, 3))):
                    coef = 1.0 if k % 5 != 2 else float(rng.choice([1.0, 2.0, 0.3]))
                    row = np.zeros(n)
                    row[j] = side * coef
                    rows.append(row)
                    u = rng.random()
                    if k % 5 == 4 and u < 0.5:
                        rhs.append(0.0 if u < 0.25 else -0.0)
                    else:
                        rhs.append(coef * (side * centre[j] + abs(rng.normal()) * (3 if u > 0.1 else -1)))
        if rows:
            yield Polytope(np.array(rows), np.array(rhs))


def test_boxes_get_their_bounding_box_and_emptiness_without_lps_as_the_lps_give_them():
    rng = np.random.default_rng(9)
    seen_empty = seen_box = 0
    for P in _random_boxes(rng, 200):
        F, h = np.asarray(P.F), np.asarray(P.h)
        empty = lp_max(np.zeros(P.dim), F, h)[0] == "infeasible"
        assert P.is_empty() is empty
        seen_empty += empty
        if empty:
            continue
        up = np.array([lp_max(e, F, h)[1] for e in np.eye(P.dim)])
        lo = -np.array([lp_max(-e, F, h)[1] for e in np.eye(P.dim)])
        if not (np.all(np.isfinite(up)) and np.all(np.isfinite(lo))):
            continue
        box = P.bounding_box()
        assert box.lower.tobytes() == np.minimum(lo, up).tobytes()
        assert box.upper.tobytes() == np.maximum(lo, up).tobytes()
        seen_box += 1
    assert seen_empty > 5 and seen_box > 70


# ----------------------------------------------------------------------------- compile notice

_COMPILE_ONE = """
    import logging, sys
    import numpy as np
    logging.basicConfig(level=logging.INFO, stream=sys.stderr, format="LOG %(name)s: %(message)s")
    from lbmpc._compilation import logged
    from lbmpc.cli import compile_notice
    from lbmpc.mpc import _kernels
    with compile_notice(sys.stdout), logged():
        assert _kernels._all_finite(np.ones(3))
"""


def test_the_first_run_with_an_empty_cache_says_it_compiles_and_how_long_it_took(tmp_path):
    from lbmpc.cli import COMPILE_NOTICE

    env = {"NUMBA_CACHE_DIR": str(tmp_path / "numba-cache")}
    first = _run(_COMPILE_ONE, env)
    notice, summary = first.stdout.splitlines()
    assert notice == COMPILE_NOTICE
    assert re.fullmatch(r"lbmpc: compiled 1 numba kernel in \d+\.\d s; later runs load them "
                        r"from the cache", summary), summary
    logged = [line for line in first.stderr.splitlines() if line.startswith("LOG lbmpc:")]
    assert len(logged) == 2, first.stderr
    assert "compiling lbmpc's numba kernels, starting with lbmpc.mpc._kernels._all_finite" in logged[0]
    assert "first run after an install" in logged[0]
    assert re.search(r"compiled lbmpc\.mpc\._kernels\._all_finite in \d+\.\d s", logged[1])
    assert any((tmp_path / "numba-cache").rglob("*.nbi"))  # numba's cache index, written
    second = _run(_COMPILE_ONE, env)  # the kernel loads from the cache: nothing said
    assert second.stdout == ""
    assert "LOG lbmpc" not in second.stderr


def test_watch_counts_outermost_compilations_and_filters_by_module():
    from numba import njit

    from lbmpc._compilation import watch

    @njit(cache=False)
    def inner(a):
        return a * 2.0

    @njit(cache=False)
    def outer(a):
        return inner(a) + 1.0

    starts, ends = [], []
    with watch(on_start=starts.append, on_end=ends.append) as report:
        outer(1.0)  # compiles inner inside its own compilation: one outermost
    assert len(starts) == 1 and starts[0].endswith("outer")
    assert ends == [report] and report.count == 1 and report.seconds > 0
    with watch(on_start=starts.append, on_end=ends.append) as quiet:
        outer(2.0)  # compiled already: nothing
    assert quiet.count == 0 and len(starts) == 1 and len(ends) == 1

    @njit(cache=False)
    def other(a):
        return a - 1.0

    with watch(on_start=starts.append, prefix="lbmpc.") as filtered:
        other(1.0)  # not an lbmpc function
    assert filtered.count == 0 and len(starts) == 1


def test_the_library_logs_only_its_own_kernels_inside_its_warm_up_and_prints_nothing(
        capsys, caplog):
    from numba import njit

    from lbmpc._compilation import logged

    @njit(cache=False)
    def not_lbmpc(a):
        return a + 3.0

    with caplog.at_level(logging.INFO, logger="lbmpc"):
        with logged() as report:
            not_lbmpc(1.0)
        assert report.count == 0
        not_lbmpc(2.0)  # outside a warm-up nothing listens (no process-wide listener)
    assert caplog.records == []  # a user's function is not lbmpc's business
    assert capsys.readouterr() == ("", "")

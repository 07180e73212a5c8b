"""Tests of the QP backend registry (paper VI, eq. 27–30)."""

from __future__ import annotations

import numpy as np
import pytest

from lbmpc.solvers import (
    DEFAULT_SOLVER,
    QPResult,
    QPStatus,
    available_solvers,
    lsq_to_qp,
    make_lsq_solver,
    make_solver,
    solve_lsq,
    solve_qp,
)

BACKENDS = available_solvers()
# Interior point / ADMM answers are accurate to ~1e-7, the active-set ones to ~1e-12.
TOL = {"daqp": 1e-8, "quadprog": 1e-8, "osqp": 1e-5, "clarabel": 1e-5}


def random_qp(seed: int, n: int = 12, m: int = 30, bounds: bool = True) -> dict:
    """A strictly convex QP with two-sided, one-sided and equality rows, all active-ish."""
    rng = np.random.default_rng(seed)
    G = rng.standard_normal((n, n))
    W = G @ G.T / n + 0.5 * np.eye(n)
    v = 3.0 * rng.standard_normal(n)
    U = rng.standard_normal((m, n))
    b_U = np.abs(rng.standard_normal(m)) + 0.2
    b_L = -np.abs(rng.standard_normal(m)) - 0.2
    b_L[::4] = -np.inf
    b_U[1::5] = np.inf
    b_L[2], b_U[2] = 0.1, 0.1  # an equality row
    data = {"W": W, "v": v, "U": U, "b_L": b_L, "b_U": b_U}
    if bounds:
        lb = np.full(n, -0.4)
        ub = np.full(n, 0.5)
        lb[::3] = -np.inf
        data.update(lb=lb, ub=ub)
    return data


def kkt_residuals(d: dict, r: QPResult) -> dict[str, float]:
    """Stationarity, primal feasibility, dual sign and complementarity residuals."""
    x, y = r.x, r.dual_rows
    assert x is not None and y is not None
    Ux = d["U"] @ x
    grad = d["W"] @ x + d["v"] + d["U"].T @ y
    lo, hi = d["b_L"], d["b_U"]
    y_hi, y_lo = np.maximum(y, 0.0), np.maximum(-y, 0.0)
    primal = max(np.max(Ux - hi), np.max(lo - Ux), 0.0)
    # A multiplier on an infinite side is a dual-feasibility violation.
    dual = max(np.max(y_hi[~np.isfinite(hi)], initial=0.0), np.max(y_lo[~np.isfinite(lo)],
                                                                   initial=0.0))
    comp = max(
        np.max(y_hi * np.where(np.isfinite(hi), hi - Ux, 0.0), initial=0.0),
        np.max(y_lo * np.where(np.isfinite(lo), Ux - lo, 0.0), initial=0.0),
    )
    if "lb" in d:
        assert r.dual_bounds is not None
        grad = grad + r.dual_bounds
        z_hi, z_lo = np.maximum(r.dual_bounds, 0.0), np.maximum(-r.dual_bounds, 0.0)
        primal = max(primal, np.max(x - d["ub"]), np.max(d["lb"] - x))
        dual = max(dual, np.max(z_lo[~np.isfinite(d["lb"])], initial=0.0))
        comp = max(
            comp,
            np.max(z_hi * (d["ub"] - x), initial=0.0),
            np.max(z_lo * np.where(np.isfinite(d["lb"]), x - d["lb"], 0.0), initial=0.0),
        )
    return {"stationarity": float(np.max(np.abs(grad))), "primal": float(primal),
            "dual": float(dual), "complementarity": float(abs(comp))}


def test_registry_contents() -> None:
    assert BACKENDS[0] == DEFAULT_SOLVER == "daqp"
    assert set(BACKENDS) == {"daqp", "quadprog", "osqp", "clarabel"}


@pytest.mark.parametrize("name", BACKENDS)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_kkt_residuals(name: str, seed: int) -> None:
    d = random_qp(seed)
    r = solve_qp(**d, solver=name)
    assert r.status is QPStatus.OPTIMAL and r.success
    assert r.solver == name and r.iterations >= 0 and r.solve_time > 0
    res = kkt_residuals(d, r)
    for key, value in res.items():
        assert value < 10 * TOL[name], (key, value)
    # The objective is the ½-convention value at x.
    x = r.x
    assert x is not None
    assert r.objective == pytest.approx(0.5 * x @ d["W"] @ x + d["v"] @ x, rel=1e-12)
    # Some constraints must actually be active for this to be a real test.
    assert np.count_nonzero(np.abs(r.dual_rows) > 1e-6) >= 2  # type: ignore[arg-type]


@pytest.mark.parametrize("seed", [3, 4])
def test_backends_agree(seed: int) -> None:
    d = random_qp(seed, n=20, m=60)
    ref = solve_qp(**d, solver="daqp")
    assert ref.x is not None
    for name in BACKENDS:
        r = solve_qp(**d, solver=name)
        assert r.x is not None
        np.testing.assert_allclose(r.x, ref.x, atol=10 * TOL[name])
        assert r.objective == pytest.approx(ref.objective, abs=10 * TOL[name])


@pytest.mark.parametrize("name", BACKENDS)
def test_no_rows_and_bounds_only(name: str) -> None:
    rng = np.random.default_rng(7)
    n = 6
    W = np.diag(rng.uniform(1, 2, n))
    v = rng.standard_normal(n) * 4
    free = solve_qp(W, v, solver=name)
    np.testing.assert_allclose(free.x, -v / np.diag(W), atol=1e-6)  # type: ignore[arg-type]
    boxed = solve_qp(W, v, lb=-np.ones(n), ub=np.ones(n), solver=name)
    np.testing.assert_allclose(boxed.x, np.clip(-v / np.diag(W), -1, 1),  # type: ignore[arg-type]
                               atol=1e-6)


@pytest.mark.parametrize("name", BACKENDS)
def test_lsq_form_equals_qp_form(name: str) -> None:
    rng = np.random.default_rng(11)
    n, k = 10, 25
    W1 = rng.standard_normal((k, n))
    v1 = rng.standard_normal(k) * 3
    d = random_qp(5, n=n, m=20)
    cons = {key: d[key] for key in ("U", "b_L", "b_U", "lb", "ub")}
    W, v = lsq_to_qp(W1, v1)
    np.testing.assert_allclose(W, 2 * W1.T @ W1)
    qp = solve_qp(W, v, **cons, solver=name)
    lsq = solve_lsq(W1, v1, **cons, solver=name)
    assert qp.x is not None and lsq.x is not None
    np.testing.assert_allclose(lsq.x, qp.x, atol=10 * TOL[name])
    # LSQ objective is the residual norm squared, the QP one drops the constant ‖v₁‖².
    assert lsq.objective == pytest.approx(float(np.sum((W1 @ lsq.x - v1) ** 2)), rel=1e-9)
    assert lsq.objective == pytest.approx(qp.objective + v1 @ v1, abs=1e-4)
    # Persistent LSQ solver: change v1 only, then W1.
    s = make_lsq_solver(name, W1=W1, v1=v1, **cons)
    v1b = v1 + 0.3
    s.update_lsq(v1=v1b)
    r2 = s.solve()
    ref2 = solve_qp(W, -2 * W1.T @ v1b, **cons, solver="daqp")
    np.testing.assert_allclose(r2.x, ref2.x, atol=10 * TOL[name])  # type: ignore[arg-type]
    W1c = W1 * 1.1
    s.update_lsq(W1=W1c)
    r3 = s.solve()
    ref3 = solve_lsq(W1c, v1b, **cons, solver="daqp")
    np.testing.assert_allclose(r3.x, ref3.x, atol=10 * TOL[name])  # type: ignore[arg-type]


@pytest.mark.parametrize("name", BACKENDS)
def test_infeasible_reports_status(name: str) -> None:
    n = 4
    # x0 + x1 ≥ 3 with |x_i| ≤ 1: infeasible, but no single row has crossed bounds.
    U = np.array([[1.0, 1.0, 0.0, 0.0]])
    r = solve_qp(np.eye(n), np.zeros(n), U, [3.0], [np.inf], lb=-np.ones(n), ub=np.ones(n),
                 solver=name)
    assert r.status is QPStatus.INFEASIBLE
    assert r.x is None and not r.success and np.isnan(r.objective)
    crossed = solve_qp(np.eye(n), np.zeros(n), U, [1.0], [0.0], solver=name)
    assert crossed.status is QPStatus.INFEASIBLE


@pytest.mark.parametrize("name", BACKENDS)
def test_recovers_after_infeasible(name: str) -> None:
    d = random_qp(8)
    s = make_solver(name, **d)
    good = s.solve()
    bad_lo, bad_hi = d["b_L"].copy(), d["b_U"].copy()
    bad_lo[0], bad_hi[0] = 1e3, np.inf  # far above what the box allows, not crossed
    s.update(b_L=bad_lo, b_U=bad_hi)
    assert s.solve().status is QPStatus.INFEASIBLE
    s.update(b_L=d["b_L"], b_U=d["b_U"])
    again = s.solve()
    assert again.success
    np.testing.assert_allclose(again.x, good.x, atol=10 * TOL[name])  # type: ignore[arg-type]


def test_unknown_solver_lists_installed() -> None:
    with pytest.raises(ValueError, match="unknown QP solver 'lssol'") as info:
        make_solver("lssol", W=np.eye(2), v=np.zeros(2))
    for name in BACKENDS:
        assert name in str(info.value)


@pytest.mark.parametrize("name", ["daqp", "osqp"])
def test_warm_start_same_answer_fewer_iterations(name: str) -> None:
    d = random_qp(9, n=48, m=300)
    s = make_solver(name, **d)
    first = s.solve()
    assert first.success
    rng = np.random.default_rng(0)
    v2 = d["v"] + 0.01 * rng.standard_normal(48)
    b_U2 = d["b_U"] + 0.001
    s.update(v=v2, b_U=b_U2)
    warm = s.solve()
    cold = make_solver(name, **{**d, "v": v2, "b_U": b_U2}).solve()
    assert warm.success and cold.success
    np.testing.assert_allclose(warm.x, cold.x, atol=10 * TOL[name])  # type: ignore[arg-type]
    assert warm.iterations <= cold.iterations
    # Resetting the warm start gives the cold iteration count back (DAQP is deterministic).
    if name == "daqp":
        s.reset_warm_start()
        assert s.solve().iterations == cold.iterations


@pytest.mark.parametrize("name", BACKENDS)
def test_update_matrices(name: str) -> None:
    d = random_qp(12)
    s = make_solver(name, **d)
    s.solve()
    W2 = d["W"] + 0.3 * np.eye(12)
    U2 = d["U"] * 0.9
    s.update(W=W2, U=U2)
    r = s.solve()
    ref = solve_qp(**{**d, "W": W2, "U": U2}, solver="quadprog")
    np.testing.assert_allclose(r.x, ref.x, atol=10 * TOL[name])  # type: ignore[arg-type]


def test_argument_errors() -> None:
    d = random_qp(13)
    s = make_solver("daqp", **d)
    with pytest.raises(ValueError, match=r"v must have shape \(12,\), got \(11,\)"):
        s.update(v=np.zeros(11))
    with pytest.raises(ValueError, match=r"U must have shape \(30, 12\)"):
        s.update(U=np.zeros((30, 11)))
    with pytest.raises(ValueError, match="NaN"):
        s.update(b_U=np.full(30, np.nan))
    with pytest.raises(ValueError, match="without bounds"):
        make_solver("daqp", W=np.eye(2), v=np.zeros(2)).update(lb=np.zeros(2))
    with pytest.raises(ValueError, match="update_lsq"):
        s.update_lsq(v1=np.zeros(3))
    with pytest.raises(ValueError, match="W must be a non-empty square"):
        make_solver("daqp", W=np.zeros((2, 3)), v=np.zeros(2))


def test_result_is_frozen() -> None:
    r = solve_qp(np.eye(2), np.ones(2))
    with pytest.raises(AttributeError):
        r.x = None  # type: ignore[misc]
    assert r.x is not None and not r.x.flags.writeable

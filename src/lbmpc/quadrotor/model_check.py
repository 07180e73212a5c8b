"""Does the true system's one-step error against the nominal model stay inside D?

LBMPC (paper eq. (2)–(4)) writes the true system as

    x⁺ = A x + B u + k + h(x, u),        h(x, u) ∈ W (the box D here)  for all (x, u) ∈ X × U,

and every safety statement of the method (the tightened constraints X ⊖ D, the
invariant sets ω and Ω, recursive feasibility) rests on that bound. Nothing in the
controller can check it: it is a property of the plant. This module measures it. For a
vectorised true one-step map it samples states and inputs in a box, computes the
one-step error

    e(x, u) = x⁺_true(x, u) − (A x + B u + k)                                  (eq. 2)

and reports, per state component, the largest deviation from D's centre, where it
occurs, the ratio to D's half-width and whether every sample lies inside D.

Sampling
--------
Uniform in the box, plus (by default a quarter of the samples) points on its faces,
edges and vertices: in those samples each input and each state coordinate named
"extreme" is set to its lower or upper bound with probability 1/2 each. The errors of a
smooth plant against a linear model grow with the distance from the linearisation
point, so the worst cases sit at the corners, which uniform sampling in 10 + 3
dimensions almost never visits. A sampled maximum is a *lower* bound on the true
supremum: a failing check is a proof (a counterexample), a passing one is evidence.

Parameter ranges
----------------
Optionally the true map depends on parameters drawn from a box (e.g. a mass or a
thrust ratio the vehicle might have). The samples are split into ``n_param_draws``
groups; each group gets one parameter vector (uniform in the parameter box, with the
same share of groups snapped to the box's corners) and ``true_step(X, U, p)`` is called
once per group. The parameters are recorded with each sample.

Layout
------
:func:`check_model` and its result types are generic and import neither the quadrotor
nor the simulator. :func:`quadrotor_model_check`, :func:`quadrotor_boxes`,
:func:`truth_with` and :func:`attitude_reach` are the quadrotor glue; they import
:mod:`lbmpc.quadrotor` and :mod:`lbmpc.quadrotor.simulator` inside the function.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import ArrayLike

from lbmpc._validation import FloatArray, as_matrix, as_vector, check_range, frozen_array
from lbmpc.model import LinearAffineModel, zoh_discretize
from lbmpc.quadrotor.vehicle import STATE_COLUMNS
from lbmpc.sets import Box

if TYPE_CHECKING:
    from lbmpc.quadrotor.simulator import QuadrotorTruth

__all__ = [
    "QUADROTOR_EXTREME_STATES",
    "QUADROTOR_INPUT_NAMES",
    "QUADROTOR_STATE_NAMES",
    "TRUTH_SCALE_GROUPS",
    "AttitudeReach",
    "ComponentCheck",
    "ModelCheckResult",
    "ModelCheckSamples",
    "attitude_reach",
    "check_model",
    "quadrotor_boxes",
    "quadrotor_model_check",
    "truth_with",
]

#: Probability that a boundary sample puts a named coordinate on one of its bounds.
_SNAP_PROBABILITY: float = 0.5


# ------------------------------------------------------------------------ result types


def _json_float(v: float) -> float | None:
    """``v`` as a JSON number; non-finite values (an infinite ratio, NaN) as None."""
    f = float(v)
    return f if math.isfinite(f) else None


@dataclass(frozen=True, eq=False)
class ComponentCheck:
    """The one-step error of one state component against D.

    Attributes
    ----------
    index : int
        State index i.
    name : str
        State name.
    max_abs_error : float
        Largest ``|e_i − c_i|`` over the samples, ``c`` D's centre (for the usual D
        centred at 0, the largest ``|e_i|``), in the state's units per step; ``inf`` if
        the true map returned a non-finite state.
    error : float
        The signed error ``e_i`` at that sample.
    sign : int
        Sign of ``e_i − c_i`` there (+1, −1, or 0 if every error is exactly ``c_i``).
    sample_index : int
        Index of that sample (into :attr:`ModelCheckResult.samples` when kept).
    x, u : ndarray
        The state and input of that sample.
    params : ndarray or None
        Its parameter vector, if the check drew parameters.
    d_lower, d_upper : float
        D's bounds on this component.
    half_width : float
        D's half-width ``(d_upper − d_lower) / 2``.
    ratio : float
        ``max_abs_error / half_width`` (≤ 1 inside D; ``inf`` for a zero half-width
        with a non-zero error, 0 if both are zero).
    inside : bool
        Whether every sample's ``e_i`` lies in ``[d_lower, d_upper]``.
    p99_abs_error : float
        99th percentile of ``|e_i − c_i|`` over the uniform samples (the face/vertex
        samples over-represent the corners; without uniform samples, over all).
    fraction_outside : float
        Share of the uniform samples whose ``e_i`` lies outside ``[d_lower, d_upper]``
        (an estimate of the share of the box's volume where the model leaves D;
        non-finite errors count as outside).
    n_outside : int
        Number of samples (uniform and face/vertex) outside D on this component.
    """

    index: int
    name: str
    max_abs_error: float
    error: float
    sign: int
    sample_index: int
    x: FloatArray
    u: FloatArray
    params: FloatArray | None
    d_lower: float
    d_upper: float
    half_width: float
    ratio: float
    inside: bool
    p99_abs_error: float
    fraction_outside: float
    n_outside: int

    def to_dict(self, state_names: Sequence[str] = (), input_names: Sequence[str] = (),
                param_names: Sequence[str] = ()) -> dict[str, Any]:
        """JSON-friendly fields; ``x``, ``u``, ``params`` keyed by the names if given."""

        def keyed(values: FloatArray | None, names: Sequence[str]) -> Any:
            if values is None:
                return None
            if len(names) == len(values):
                return {n: _json_float(v) for n, v in zip(names, values, strict=True)}
            return [_json_float(v) for v in values]

        return {
            "index": self.index, "name": self.name,
            "max_abs_error": _json_float(self.max_abs_error), "error": _json_float(self.error),
            "sign": self.sign, "sample_index": self.sample_index,
            "x": keyed(self.x, state_names), "u": keyed(self.u, input_names),
            "params": keyed(self.params, param_names),
            "d_lower": self.d_lower, "d_upper": self.d_upper, "half_width": self.half_width,
            "ratio": _json_float(self.ratio), "inside": self.inside,
            "p99_abs_error": _json_float(self.p99_abs_error),
            "fraction_outside": self.fraction_outside, "n_outside": self.n_outside,
        }


@dataclass(frozen=True, eq=False)
class ModelCheckSamples:
    """The raw samples of a check (read-only arrays), e.g. for figures.

    Attributes
    ----------
    X : ndarray, shape (N, n)
        Sampled states.
    U : ndarray, shape (N, m)
        Sampled inputs.
    E : ndarray, shape (N, n)
        One-step errors ``x⁺_true − (A x + B u + k)`` (eq. 2).
    params : ndarray, shape (N, q), or None
        Each sample's parameter vector, if parameters were drawn.
    boundary : ndarray of bool, shape (N,)
        Whether the sample is one of the face/vertex samples.
    """

    X: FloatArray
    U: FloatArray
    E: FloatArray
    params: FloatArray | None
    boundary: np.ndarray


@dataclass(frozen=True, eq=False)
class ModelCheckResult:
    """Outcome of :func:`check_model`: the one-step error per component against D.

    Attributes
    ----------
    components : tuple of ComponentCheck
        One per state component, in state order.
    passes : bool
        Whether every component of every sample lies inside D.
    n_samples : int
        Number of (x, u) samples.
    n_boundary : int
        How many of them were face/vertex samples.
    n_nonfinite : int
        Samples whose true successor was not finite (they count as outside D).
    worst_component : int
        Index of the component with the largest ratio to D's half-width.
    state_names, input_names, param_names : tuple of str
        Names used in the output.
    state_lower, state_upper, input_lower, input_upper : ndarray
        The sampled box.
    param_lower, param_upper : ndarray or None
        The parameter box, if any.
    extreme_states : tuple of int
        State coordinates snapped to their bounds in the boundary samples.
    samples : ModelCheckSamples or None
        The raw samples, if ``keep_samples`` was set.
    """

    components: tuple[ComponentCheck, ...]
    passes: bool
    n_samples: int
    n_boundary: int
    n_nonfinite: int
    worst_component: int
    state_names: tuple[str, ...]
    input_names: tuple[str, ...]
    param_names: tuple[str, ...]
    state_lower: FloatArray
    state_upper: FloatArray
    input_lower: FloatArray
    input_upper: FloatArray
    param_lower: FloatArray | None
    param_upper: FloatArray | None
    extreme_states: tuple[int, ...]
    samples: ModelCheckSamples | None = None

    @property
    def worst(self) -> ComponentCheck:
        """The component with the largest ratio (the one closest to, or furthest past, D)."""
        return self.components[self.worst_component]

    @property
    def failing(self) -> tuple[ComponentCheck, ...]:
        """The components that leave D, largest ratio first."""
        return tuple(sorted((c for c in self.components if not c.inside),
                            key=lambda c: -c.ratio))

    def component(self, key: int | str) -> ComponentCheck:
        """A component by index or by name."""
        if isinstance(key, str):
            if key not in self.state_names:
                raise KeyError(f"no state named {key!r}; states are {self.state_names}")
            return self.components[self.state_names.index(key)]
        return self.components[key]

    def to_dict(self) -> dict[str, Any]:
        """JSON-friendly summary (without the raw samples; non-finite numbers as None)."""

        def vec(a: FloatArray | None) -> list[float | None] | None:
            return None if a is None else [_json_float(v) for v in a]

        return {
            "passes": self.passes,
            "n_samples": self.n_samples,
            "n_boundary": self.n_boundary,
            "n_nonfinite": self.n_nonfinite,
            "worst_component": self.state_names[self.worst_component],
            "failing": [c.name for c in self.failing],
            "state_names": list(self.state_names),
            "input_names": list(self.input_names),
            "param_names": list(self.param_names),
            "state_lower": vec(self.state_lower), "state_upper": vec(self.state_upper),
            "input_lower": vec(self.input_lower), "input_upper": vec(self.input_upper),
            "param_lower": vec(self.param_lower), "param_upper": vec(self.param_upper),
            "extreme_states": [self.state_names[i] for i in self.extreme_states],
            "components": [c.to_dict(self.state_names, self.input_names, self.param_names)
                           for c in self.components],
        }

    def table(self, where: Callable[[ComponentCheck], str] | None = None) -> str:
        """Plain-text table, one row per state component.

        Columns: component, signed max error, where it occurs, D's half-width, ratio,
        99th percentile and share outside D (both over the uniform samples, i.e. of the
        box's volume), inside D.

        Parameters
        ----------
        where : callable, optional
            ``where(component) -> str`` for the location column. Default: the extreme
            state coordinates and the inputs of the worst sample (``name=value``), then
            the parameters if any.
        """
        fmt_where = where if where is not None else self._default_where
        headers = ("component", "max |e|", "where", "D half-width", "ratio", "p99 |e|",
                   "outside (vol.)", "inside D")
        rows = [
            (c.name, f"{c.sign * c.max_abs_error:+.4g}", fmt_where(c), f"{c.half_width:.4g}",
             f"{c.ratio:.3g}", f"{c.p99_abs_error:.3g}", f"{100 * c.fraction_outside:.2f} %",
             "yes" if c.inside else "NO")
            for c in self.components
        ]
        widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(headers)]
        lines = ["  ".join(h.ljust(w) for h, w in zip(headers, widths, strict=True)),
                 "  ".join("-" * w for w in widths)]
        for r in rows:
            # Names and locations left-aligned, numbers right-aligned.
            cells = [r[0].ljust(widths[0]), r[1].rjust(widths[1]), r[2].ljust(widths[2]),
                     *(c.rjust(w) for c, w in zip(r[3:], widths[3:], strict=True))]
            lines.append("  ".join(cells).rstrip())
        return "\n".join(lines)

    def _default_where(self, c: ComponentCheck) -> str:
        parts = [f"{self.state_names[i]}={c.x[i]:+.3g}" for i in self.extreme_states]
        parts += [f"{n}={v:+.3g}" for n, v in zip(self.input_names, c.u, strict=True)]
        if c.params is not None:
            parts += [f"{n}={v:.4g}" for n, v in zip(self.param_names, c.params, strict=True)]
        return " ".join(parts)


# ------------------------------------------------------------------------ generic check


def _bounds(lower: ArrayLike, upper: ArrayLike, name: str, n: int) -> tuple[FloatArray, FloatArray]:
    lo = as_vector(lower, f"{name}_lower", n)
    up = as_vector(upper, f"{name}_upper", n)
    if np.any(lo > up):
        i = int(np.argmax(lo > up))
        raise ValueError(f"{name}_lower must be <= {name}_upper, got {name}_lower[{i}] = "
                         f"{lo[i]!r} > {name}_upper[{i}] = {up[i]!r}")
    return lo, up


def _names(names: Sequence[str] | None, n: int, what: str, default: str) -> tuple[str, ...]:
    if names is None:
        return tuple(f"{default}{i + 1}" for i in range(n))
    out = tuple(str(s) for s in names)
    if len(out) != n:
        raise ValueError(f"{what} must have {n} entries, got {len(out)}")
    return out


def _rng(seed: int | np.random.Generator | None) -> np.random.Generator:
    if isinstance(seed, np.random.Generator):
        return seed
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer)):
        raise TypeError(f"seed must be an int, a numpy Generator or None, got {type(seed).__name__}")
    return np.random.default_rng(seed)


def _positive_int(value: object, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {value!r}")
    return int(value)


def _snap(rng: np.random.Generator, V: FloatArray, rows: np.ndarray, cols: Sequence[int],
          lower: FloatArray, upper: FloatArray) -> None:
    """Put ``V[rows, cols]`` on a random bound, each entry with probability 1/2 (in place)."""
    if rows.size == 0 or len(cols) == 0:
        return
    c = np.asarray(cols, dtype=np.intp)
    snap = rng.random((rows.size, c.size)) < _SNAP_PROBABILITY
    high = rng.random((rows.size, c.size)) < 0.5
    sub = V[np.ix_(rows, c)]
    V[np.ix_(rows, c)] = np.where(snap, np.where(high, upper[c], lower[c]), sub)


def check_model(
    true_step: Callable[..., ArrayLike],
    model: LinearAffineModel,
    D: Box,
    state_lower: ArrayLike,
    state_upper: ArrayLike,
    input_lower: ArrayLike,
    input_upper: ArrayLike,
    *,
    n_samples: int = 100_000,
    seed: int | np.random.Generator | None = 0,
    extreme_states: Sequence[int | str] = (),
    boundary_fraction: float = 0.25,
    param_lower: ArrayLike | None = None,
    param_upper: ArrayLike | None = None,
    n_param_draws: int = 200,
    state_names: Sequence[str] | None = None,
    input_names: Sequence[str] | None = None,
    param_names: Sequence[str] | None = None,
    keep_samples: bool = False,
    batch_size: int = 65_536,
    progress: Callable[[int, int], None] | None = None,
) -> ModelCheckResult:
    """Sample the one-step error ``e = x⁺_true − (A x + B u + k)`` over a box and compare with D.

    The assumption checked is paper eq. (2)–(4): ``h(x, u) = e ∈ D`` for every
    ``(x, u)`` in the state box × input box.

    Parameters
    ----------
    true_step : callable
        The true one-step map, vectorised: ``true_step(X, U) -> X⁺`` with ``X`` of shape
        (k, n), ``U`` (k, m) and ``X⁺`` (k, n); with a parameter box,
        ``true_step(X, U, p) -> X⁺`` with ``p`` of shape (q,) shared by the k rows.
        Non-finite successors are allowed (they count as outside D).
    model : LinearAffineModel
        The nominal model (A, B, k).
    D : Box
        The disturbance box, dimension n.
    state_lower, state_upper : array_like, shape (n,)
        The sampled state box (e.g. X); ``lower ≤ upper``.
    input_lower, input_upper : array_like, shape (m,)
        The sampled input box (e.g. U).
    n_samples : int, default 100 000
        Number of (x, u) samples, ≥ 1.
    seed : int, numpy.random.Generator or None, default 0
        Seed or generator of the sampling; the same seed gives the same samples.
    extreme_states : sequence of int or str, default ()
        State coordinates (indices, or names if ``state_names`` is given) that the
        boundary samples put on their bounds, as they do with every input coordinate.
    boundary_fraction : float, default 0.25
        Share of the samples (and of the parameter draws) on faces, edges and vertices,
        in [0, 1]; the rest is uniform in the box.
    param_lower, param_upper : array_like, shape (q,), optional
        Box of the true map's parameters; both or neither.
    n_param_draws : int, default 200
        Number of parameter vectors drawn (at most ``n_samples``); the samples are
        split evenly among them.
    state_names, input_names, param_names : sequence of str, optional
        Names for the output (default ``x1…``, ``u1…``, ``p1…``).
    keep_samples : bool, default False
        Keep the raw samples in :attr:`ModelCheckResult.samples`
        (``n_samples × (2n + m + q)`` floats).
    batch_size : int, default 65 536
        Rows per call of ``true_step`` without parameters.
    progress : callable, optional
        ``progress(done, total)`` after each call of ``true_step``: the samples
        propagated so far of ``n_samples`` (e.g. :class:`lbmpc.cli._common.ProgressBar`).

    Returns
    -------
    ModelCheckResult

    Raises
    ------
    ValueError
        For bounds of the wrong shape or with ``lower > upper``, a ``D`` of the wrong
        dimension, ``n_samples < 1``, a ``boundary_fraction`` outside [0, 1], unknown
        extreme states, or a ``true_step`` that returns the wrong shape.
    TypeError
        If ``D`` is not a :class:`~lbmpc.sets.Box` or ``model`` not a
        :class:`~lbmpc.model.LinearAffineModel`.
    """
    if not isinstance(model, LinearAffineModel):
        raise TypeError(f"model must be a LinearAffineModel, got {type(model).__name__}")
    if not isinstance(D, Box):
        raise TypeError(f"D must be a lbmpc.sets.Box, got {type(D).__name__}")
    n, m = model.n_states, model.n_inputs
    if D.dim != n:
        raise ValueError(f"D must have dimension {n} (the model's states), got {D.dim}")
    xl, xu = _bounds(state_lower, state_upper, "state", n)
    ul, uu = _bounds(input_lower, input_upper, "input", m)
    N = _positive_int(n_samples, "n_samples")
    G = _positive_int(n_param_draws, "n_param_draws")
    bsize = _positive_int(batch_size, "batch_size")
    frac = check_range(boundary_fraction, "boundary_fraction", 0.0, 1.0)
    snames = _names(state_names, n, "state_names", "x")
    inames = _names(input_names, m, "input_names", "u")
    if (param_lower is None) != (param_upper is None):
        raise ValueError("param_lower and param_upper must be given together")
    pl: FloatArray | None = None
    pu: FloatArray | None = None
    pnames: tuple[str, ...] = ()
    if param_lower is not None and param_upper is not None:
        shape = np.shape(param_lower)
        if len(shape) != 1 or shape[0] < 1:
            raise ValueError(f"param_lower must have shape (q,) with q >= 1, got {shape}")
        pl, pu = _bounds(param_lower, param_upper, "param", shape[0])
        pnames = _names(param_names, shape[0], "param_names", "p")
    extremes = []
    for s in extreme_states:
        if isinstance(s, str):
            if s not in snames:
                raise ValueError(f"extreme_states: no state named {s!r}; states are {snames}")
            extremes.append(snames.index(s))
        elif isinstance(s, int | np.integer) and not isinstance(s, bool) and 0 <= s < n:
            extremes.append(int(s))
        else:
            raise ValueError(f"extreme_states entries must be state indices in [0, {n}) or "
                             f"names, got {s!r}")
    extremes_t = tuple(sorted(set(extremes)))
    rng = _rng(seed)

    # Draw everything first, in a fixed order, so the samples depend on the seed only.
    X = rng.uniform(xl, xu, size=(N, n))
    U = rng.uniform(ul, uu, size=(N, m))
    n_boundary = round(frac * N)
    rows = np.sort(rng.permutation(N)[:n_boundary])
    boundary = np.zeros(N, dtype=bool)
    boundary[rows] = True
    _snap(rng, X, rows, extremes_t, xl, xu)
    _snap(rng, U, rows, range(m), ul, uu)

    Xp = np.empty((N, n))
    P: FloatArray | None = None
    if pl is not None and pu is not None:
        G = min(G, N)
        draws = rng.uniform(pl, pu, size=(G, pl.size))
        _snap(rng, draws, np.sort(rng.permutation(G)[: round(frac * G)]), range(pl.size), pl, pu)
        groups = np.array_split(np.arange(N), G)
        P = np.repeat(draws, [g.size for g in groups], axis=0)
        for g, p in zip(groups, draws, strict=True):
            sl = slice(int(g[0]), int(g[-1]) + 1)
            Xp[sl] = _call(true_step, X[sl], U[sl], p.copy(), n)
            if progress is not None:
                progress(sl.stop, N)
    else:
        for start in range(0, N, bsize):
            sl = slice(start, min(start + bsize, N))
            Xp[sl] = _call(true_step, X[sl], U[sl], None, n)
            if progress is not None:
                progress(sl.stop, N)

    # e = x⁺ − (A x + B u + k): the h(x, u) of eq. (2).
    E = Xp - (X @ model.A.T + U @ model.B.T + model.k)
    finite = np.isfinite(E)
    dev = np.where(finite, np.abs(E - D.center), np.inf)
    d_lo, d_hi = D.lower, D.upper
    outside = ~finite | np.less(E, d_lo) | np.greater(E, d_hi)
    # The distribution statistics describe the box (its volume), so they use the uniform
    # samples only: the face/vertex samples over-represent the corners by design.
    uniform = ~boundary if (~boundary).any() else np.ones(N, dtype=bool)
    # "higher": an order statistic, no interpolation (an inf entry would give NaN).
    p99 = np.percentile(dev[uniform], 99.0, axis=0, method="higher")
    share_out = outside[uniform].mean(axis=0)
    n_out = outside.sum(axis=0)
    hw = D.half_widths
    comps = []
    for i in range(n):
        j = int(np.argmax(dev[:, i]))
        mx = float(dev[j, i])
        # A zero half-width (a component assumed exact) tolerates no error at all.
        ratio = mx / float(hw[i]) if hw[i] > 0 else (0.0 if mx == 0 else math.inf)
        e_ij = float(E[j, i])
        sgn = 0 if mx == 0 else (1 if (not math.isfinite(e_ij) or e_ij > D.center[i]) else -1)
        comps.append(ComponentCheck(
            index=i, name=snames[i], max_abs_error=mx, error=e_ij, sign=sgn, sample_index=j,
            x=frozen_array(X[j]), u=frozen_array(U[j]),
            params=None if P is None else frozen_array(P[j]),
            d_lower=float(D.lower[i]), d_upper=float(D.upper[i]), half_width=float(hw[i]),
            ratio=ratio, inside=not bool(n_out[i]), p99_abs_error=float(p99[i]),
            fraction_outside=float(share_out[i]), n_outside=int(n_out[i]),
        ))
    ratios = np.array([c.ratio for c in comps])
    samples = None
    if keep_samples:
        samples = ModelCheckSamples(
            X=frozen_array(X), U=frozen_array(U), E=frozen_array(E),
            params=None if P is None else frozen_array(P), boundary=_frozen_bool(boundary))
    return ModelCheckResult(
        components=tuple(comps), passes=all(c.inside for c in comps), n_samples=N,
        n_boundary=n_boundary, n_nonfinite=int((~finite.all(axis=1)).sum()),
        worst_component=int(np.argmax(ratios)), state_names=snames, input_names=inames,
        param_names=pnames, state_lower=frozen_array(xl), state_upper=frozen_array(xu),
        input_lower=frozen_array(ul), input_upper=frozen_array(uu),
        param_lower=None if pl is None else frozen_array(pl),
        param_upper=None if pu is None else frozen_array(pu),
        extreme_states=extremes_t, samples=samples,
    )


def _frozen_bool(a: np.ndarray) -> np.ndarray:
    out = np.array(a, dtype=bool, copy=True)
    out.setflags(write=False)
    return out


def _call(true_step: Callable[..., ArrayLike], X: FloatArray, U: FloatArray,
          p: FloatArray | None, n: int) -> FloatArray:
    """One call of the true map on copies (it may not modify our samples), shape-checked."""
    args: tuple[Any, ...] = (X.copy(), U.copy()) if p is None else (X.copy(), U.copy(), p)
    what = "true_step(X, U)" if p is None else "true_step(X, U, p)"
    return as_matrix(true_step(*args), what, X.shape[0], n, finite=False)


# ------------------------------------------------------------------------ quadrotor glue

#: State names of the quadrotor (nominal ordering): the names of the trajectory files
#: (:data:`lbmpc.quadrotor.vehicle.STATE_COLUMNS`: ``x1``, ``x1_dot``, ``theta1``,
#: ``theta1_dot``, ..., ``x3_dot``), the one naming of ``lbmpc check-model``'s and
#: ``lbmpc sets``' output. ``theta1_dot``, ``theta2_dot`` are the attitude loop's second
#: state (the realisation state ``w`` of :mod:`lbmpc.quadrotor.simulator`).
QUADROTOR_STATE_NAMES: tuple[str, ...] = STATE_COLUMNS
#: Input names of the quadrotor.
QUADROTOR_INPUT_NAMES: tuple[str, ...] = ("pitch_cmd", "roll_cmd", "thrust_cmd")
#: States put on their bounds in the boundary samples: everything the one-step error
#: depends on (velocities through drag, angles and attitude states through the thrust
#: direction and the attitude loop, height through the ground effect); the lateral
#: positions do not enter the dynamics.
QUADROTOR_EXTREME_STATES: tuple[int, ...] = (1, 2, 3, 5, 6, 7, 8, 9)
#: Pseudo-fields of truth ranges that scale several :class:`QuadrotorTruth` fields of the
#: base truth together: the attitude loop's (n0, d1, d0) (a change of the motors'
#: control effectiveness scales all three, see ``QuadrotorTruth``) and both drag terms.
#: Besides these, ``<field>_scale`` multiplies one float field of the base truth.
TRUTH_SCALE_GROUPS: dict[str, tuple[str, ...]] = {
    "attitude_scale": ("attitude_n0", "attitude_d1", "attitude_d0"),
    "drag_scale": ("drag_linear", "drag_quadratic"),
}


def _truth_float_fields() -> tuple[str, ...]:
    from lbmpc.quadrotor.simulator import QuadrotorTruth

    return tuple(f.name for f in dataclasses.fields(QuadrotorTruth)
                 if isinstance(f.default, float))


def _range_targets(name: str) -> tuple[tuple[str, ...], bool]:
    """The truth fields a range name sets and whether it scales them (True) or sets them."""
    floats = _truth_float_fields()
    if name in TRUTH_SCALE_GROUPS:
        return TRUTH_SCALE_GROUPS[name], True
    if name in floats:
        return (name,), False
    if name.endswith("_scale") and name[: -len("_scale")] in floats:
        return (name[: -len("_scale")],), True
    raise ValueError(
        f"truth parameter {name!r} is not a float field of QuadrotorTruth, '<field>_scale' or "
        f"one of {sorted(TRUTH_SCALE_GROUPS)}; float fields: {', '.join(floats)}")


def truth_with(base: QuadrotorTruth, values: Mapping[str, float]) -> QuadrotorTruth:
    """``base`` with truth parameters set or scaled.

    Parameters
    ----------
    base : QuadrotorTruth
        The truth to start from.
    values : mapping of str to float
        Field name -> value (a float field of :class:`QuadrotorTruth`),
        ``<field>_scale`` -> multiplier of that field of ``base``, or a name of
        :data:`TRUTH_SCALE_GROUPS` -> multiplier of its fields. Scalings apply to the
        base values, so their order does not matter.

    Returns
    -------
    QuadrotorTruth
        Validated by its constructor (e.g. a mass ≤ 0 raises ValueError).
    """
    changes: dict[str, Any] = {}
    for name, v in values.items():
        fields, scale = _range_targets(name)
        for f in fields:
            changes[f] = float(getattr(base, f)) * float(v) if scale else float(v)
    return dataclasses.replace(base, **changes)


def quadrotor_boxes(
    *,
    tilt_max: float | None = None,
    rate_max: float | None = None,
    speed_max: float | None = None,
    vz_max: float | None = None,
    thrust_min: float | None = None,
    thrust_max: float | None = None,
    angle_cmd_max: float | None = None,
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """The facts' X and U, intersected with the given restrictions.

    Parameters
    ----------
    tilt_max : float, optional
        Bound on |θ1|, |θ2| [rad].
    rate_max : float, optional
        Bound on |theta1_dot|, |theta2_dot| (the attitude loop's second state) [rad/s].
    speed_max : float, optional
        Bound on |ẋ1|, |ẋ2| [m/s].
    vz_max : float, optional
        Bound on |ẋ3| [m/s].
    thrust_min, thrust_max : float, optional
        Bounds on the thrust command [N].
    angle_cmd_max : float, optional
        Bound on |pitch cmd|, |roll cmd| [rad].

    Returns
    -------
    state_lower, state_upper, input_lower, input_upper : ndarray
        Never wider than X and U (a restriction wider than the facts' box changes nothing).

    Raises
    ------
    ValueError
        For a negative or non-finite bound, or ``thrust_min > thrust_max`` after the
        intersection with U.
    """
    from lbmpc.quadrotor import U_LOWER, U_UPPER, X_LOWER, X_UPPER

    xl, xu = np.array(X_LOWER, dtype=float), np.array(X_UPPER, dtype=float)
    ul, uu = np.array(U_LOWER, dtype=float), np.array(U_UPPER, dtype=float)

    def sym(lo: FloatArray, up: FloatArray, idx: Sequence[int], bound: float | None,
            name: str) -> None:
        if bound is None:
            return
        b = float(bound)
        if not (math.isfinite(b) and b >= 0):
            raise ValueError(f"{name} must be finite and >= 0, got {bound!r}")
        for i in idx:
            lo[i], up[i] = max(lo[i], -b), min(up[i], b)

    sym(xl, xu, (2, 6), tilt_max, "tilt_max")
    sym(xl, xu, (3, 7), rate_max, "rate_max")
    sym(xl, xu, (1, 5), speed_max, "speed_max")
    sym(xl, xu, (9,), vz_max, "vz_max")
    sym(ul, uu, (0, 1), angle_cmd_max, "angle_cmd_max")
    for value, name in ((thrust_min, "thrust_min"), (thrust_max, "thrust_max")):
        if value is not None and not math.isfinite(float(value)):
            raise ValueError(f"{name} must be finite, got {value!r}")
    if thrust_min is not None:
        ul[2] = max(ul[2], float(thrust_min))
    if thrust_max is not None:
        uu[2] = min(uu[2], float(thrust_max))
    if ul[2] > uu[2]:
        raise ValueError(f"thrust_min must be <= thrust_max (within U's [{U_LOWER[2]}, "
                         f"{U_UPPER[2]}] N), got [{ul[2]}, {uu[2]}] N")
    return xl, xu, ul, uu


def quadrotor_model_check(
    truth: QuadrotorTruth | None = None,
    truth_ranges: Mapping[str, tuple[float, float]] | None = None,
    *,
    state_lower: ArrayLike | None = None,
    state_upper: ArrayLike | None = None,
    input_lower: ArrayLike | None = None,
    input_upper: ArrayLike | None = None,
    D: Box | None = None,
    n_samples: int = 200_000,
    seed: int | np.random.Generator | None = 0,
    n_truths: int = 200,
    extreme_states: Sequence[int | str] = QUADROTOR_EXTREME_STATES,
    boundary_fraction: float = 0.25,
    keep_samples: bool = False,
    progress: Callable[[int, int], None] | None = None,
) -> ModelCheckResult:
    """:func:`check_model` for the simulator's quadrotor against ``nominal_model()``.

    The true step is :func:`lbmpc.quadrotor.simulator.propagate_many` (one 25 ms period of RK4 with
    the command held, no ground or envelope checks, still air).

    Parameters
    ----------
    truth : QuadrotorTruth, optional
        The vehicle; the default truth when omitted. With ``truth_ranges`` it is the
        base the ranges modify.
    truth_ranges : mapping of str to (lo, hi), optional
        Truth parameters to draw, uniformly in [lo, hi] (see :func:`truth_with` for the
        names: fields, ``<field>_scale`` and :data:`TRUTH_SCALE_GROUPS`). One truth per
        group of samples, ``n_truths`` groups; the drawn values are recorded with each
        sample (:attr:`ComponentCheck.params`).
    state_lower, state_upper : array_like, shape (10,), optional
        Sampled state box; default X of the facts (:data:`lbmpc.quadrotor.X_LOWER`, ...).
    input_lower, input_upper : array_like, shape (3,), optional
        Sampled input box; default U of the facts.
    D : Box, optional
        Disturbance box; default ``Box.symmetric(D_BOUND)`` (facts).
    n_samples : int, default 200 000
    seed : int, Generator or None, default 0
    n_truths : int, default 200
        Number of truths drawn with ``truth_ranges``.
    extreme_states : sequence, default QUADROTOR_EXTREME_STATES
    boundary_fraction : float, default 0.25
    keep_samples : bool, default False
    progress : callable, optional
        As :func:`check_model`.

    Returns
    -------
    ModelCheckResult
    """
    from lbmpc import quadrotor as quad
    from lbmpc.quadrotor.simulator import QuadrotorTruth, propagate_many

    if truth is None:
        truth = QuadrotorTruth()
    elif not isinstance(truth, QuadrotorTruth):
        raise TypeError(f"truth must be a QuadrotorTruth, got {type(truth).__name__}")
    xl = quad.X_LOWER if state_lower is None else state_lower
    xu = quad.X_UPPER if state_upper is None else state_upper
    ul = quad.U_LOWER if input_lower is None else input_lower
    uu = quad.U_UPPER if input_upper is None else input_upper
    box = Box.symmetric(quad.D_BOUND) if D is None else D
    common: dict[str, Any] = dict(
        n_samples=n_samples, seed=seed, extreme_states=extreme_states,
        boundary_fraction=boundary_fraction, state_names=QUADROTOR_STATE_NAMES,
        input_names=QUADROTOR_INPUT_NAMES, keep_samples=keep_samples, progress=progress)
    base = truth
    if not truth_ranges:
        return check_model(lambda X, U: propagate_many(X, U, base), quad.nominal_model(), box,
                           xl, xu, ul, uu, **common)

    names = tuple(truth_ranges)
    lo = np.empty(len(names))
    hi = np.empty(len(names))
    for i, name in enumerate(names):
        _range_targets(name)  # an unknown name raises here, naming it
        try:
            lo[i], hi[i] = (float(v) for v in truth_ranges[name])
        except (TypeError, ValueError):
            raise ValueError(f"truth_ranges[{name!r}] must be a pair (lo, hi) of numbers, got "
                             f"{truth_ranges[name]!r}") from None
        if not (math.isfinite(lo[i]) and math.isfinite(hi[i]) and lo[i] <= hi[i]):
            raise ValueError(f"truth_ranges[{name!r}] must be finite with lo <= hi, got "
                             f"({lo[i]!r}, {hi[i]!r})")
    # Both ends must be valid truths (the constructor checks, e.g., mass > 0); the
    # truth's checks are per field, so the corners of the box are then valid too.
    for end in (lo, hi):
        truth_with(base, dict(zip(names, end.tolist(), strict=True)))

    def step(X: FloatArray, U: FloatArray, p: FloatArray) -> FloatArray:
        return propagate_many(X, U, truth_with(base, dict(zip(names, p.tolist(), strict=True))))

    return check_model(step, quad.nominal_model(), box, xl, xu, ul, uu, param_lower=lo,
                       param_upper=hi, n_param_draws=n_truths, param_names=names, **common)


@dataclass(frozen=True)
class AttitudeReach:
    """How far the attitude loop can be driven by bounded commands, at the sample instants.

    Attributes
    ----------
    command_max : float
        Bound on |pitch cmd|, |roll cmd| [rad].
    theta_max : float
        Largest |θ| [rad] reached at a sample instant (from rest, any command sequence
        within the bound, held per 25 ms period), by simulation of the truth.
    w_max : float
        Largest |theta1_dot| [rad/s] likewise (the attitude loop's second state, the
        realisation state w = θ̇ + d1 θ of :mod:`lbmpc.quadrotor.simulator`).
    theta_max_linear, w_max_linear : float
        The same from the support function of the discrete reachable set,
        ``cmd_max · Σ_k |c' A_d^k B_d|`` over the horizon (the simulation must agree:
        the simulator's attitude loop is linear).
    steps : int
        Horizon [periods].
    """

    command_max: float
    theta_max: float
    w_max: float
    theta_max_linear: float
    w_max_linear: float
    steps: int


def attitude_reach(truth: QuadrotorTruth | None = None, command_max: float | None = None,
                   horizon: float = 5.0) -> AttitudeReach:
    """Reachable |θ| and |w| of a lateral axis under |cmd| ≤ ``command_max``, from rest.

    The attitude loop ``θ̇ = −d1 θ + w, ẇ = −d0 θ + n0 cmd`` is linear and stable, so the
    largest ``c'x`` reachable in N periods is ``cmd_max Σ_k |c' A_d^k B_d|`` (ZOH at the
    control period), attained by the bang-bang sequence
    ``cmd_k = cmd_max sign(c' A_d^(N−1−k) B_d)``. That sequence is then flown through
    :func:`lbmpc.quadrotor.simulator.propagate` (the true system, trim ignored), for θ and for w.
    A box ``|θ| ≤ theta_max, |w| ≤ w_max`` contains the reachable set (it is not equal
    to it: the two maxima are reached by different sequences).

    Parameters
    ----------
    truth : QuadrotorTruth, optional
        Vehicle (default truth).
    command_max : float, optional
        Command bound [rad]; default U's 35°.
    horizon : float, default 5.0
        Length of the command sequence [s]; the loop settles in about 0.5 s.
    """
    from lbmpc import quadrotor as quad
    from lbmpc.quadrotor.simulator import QuadrotorTruth, hover_point, propagate

    t = QuadrotorTruth() if truth is None else truth
    cmax = float(quad.U_UPPER[0]) if command_max is None else float(command_max)
    if not (math.isfinite(cmax) and cmax >= 0):
        raise ValueError(f"command_max must be finite and >= 0, got {command_max!r}")
    steps = max(1, round(float(horizon) / quad.DT))
    Ac = np.array([[-t.attitude_d1, 1.0], [-t.attitude_d0, 0.0]])
    Bc = np.array([[0.0], [t.attitude_n0]])
    Ad, Bd, _ = zoh_discretize(Ac, Bc, np.zeros(2), quad.DT)
    # Markov parameters A_d^k B_d, k = 0 … N−1.
    g = np.empty((steps, 2))
    v = Bd[:, 0].copy()
    for k in range(steps):
        g[k] = v
        v = Ad @ v
    linear = cmax * np.abs(g).sum(axis=0)
    s0, u0 = hover_point(dataclasses.replace(t, attitude_trim=(0.0, 0.0)))
    simulated = []
    for j in (0, 1):
        cmds = cmax * np.sign(g[::-1, j])
        s = s0.copy()
        for c in cmds:
            s = propagate(s, (c, 0.0, u0[2]), t)
        simulated.append(abs(float(s[2 + j])))
    return AttitudeReach(command_max=cmax, theta_max=simulated[0], w_max=simulated[1],
                         theta_max_linear=float(linear[0]), w_max_linear=float(linear[1]),
                         steps=steps)

"""The campaign spec: what a Monte-Carlo campaign draws and flies (TOML, checked up front).

A spec names the controllers (every draw is flown by each of them, with the same
truth, noise, wind, set points and faults: a paired design), the number of draws,
their length, and for each drawn quantity its distribution. Every table and key is
optional; the defaults are the acceptance campaign of the safety issue (the values
below). Unknown tables or keys, values of the wrong type and impossible ranges are
:class:`~lbmpc.quadrotor.config.ConfigError` naming the key, before anything runs.

::

    [campaign]
    seed = 0                  # everything below is drawn from it, draw by draw
    draws = 1000
    duration = 20.0           # s per flight
    controllers = ["lbmpc", "linear"]
    batch_size = 4            # draws per task (each flown by every controller)
    save_trajectories = false # NPZ per flight beside the store

    [controllers.lbmpc]       # optional: a label's kind and make_controller options
    kind = "lbmpc"            # default: the label, if it is a kind ("lbmpc", "linear", "offset_free")
    preset = "safe"

    [truth]                   # multipliers of the base truth's values (1 = unchanged)
    base = "default"          # or "nominal" (QuadrotorTruth.nominal())
    thrust_ratio = {uniform = [0.9, 1.1]}
    attitude_gain = {uniform = [0.8, 1.2]}   # n0, d1, d0 together (speed; DC gain kept)
    mass = {uniform = [0.9, 1.1]}
    drag = {uniform = [0.0, 2.0]}            # both drag coefficients
    ground_effect = 1.0                      # the excess over 1 of the reference factor
    attitude_trim = {normal = [0.0, 0.0]}    # rad per axis (absolute, not a multiplier)

    [wind]
    mean_speed = {uniform = [0.0, 1.0]}      # m/s, horizontal, random direction
    gust_rate = 0.1                          # gusts per second (Poisson)
    gust_speed = {uniform = [0.5, 3.0]}      # m/s peak, random direction (30 % vertical)
    gust_duration = {uniform = [0.5, 2.0]}   # s

    [setpoints]
    patterns = {random = 0.4, diagonal = 0.25, descent = 0.25, step = 0.1}  # weights
    segments = {integers = [2, 4]}           # set-point changes (random, descent)
    hold = {uniform = [3.0, 6.0]}            # s between changes
    margin = 0.25                            # m kept from the walls of X
    low_height = {uniform = [0.25, 0.5]}     # m, where descents end

    [faults]
    window = [3.0, 15.0]                     # s, when a fault starts (per fault overridable)
    [faults.dropout]                         # NaN on every channel
    probability = 0.12
    duration = {uniform = [0.05, 0.5]}
    [faults.outlier]                         # one sample of one random channel, random sign
    probability = 0.12
    size = {uniform = [0.05, 2.0]}           # m (or rad on the angle channels)
    [faults.frozen]                          # every channel repeats its last value
    probability = 0.12
    duration = {uniform = [0.05, 0.5]}
    [faults.thrust_loss]
    probability = 0.12
    fraction = {uniform = [0.05, 0.2]}
    ramp_probability = 0.5                   # a battery-sag ramp instead of a step
    ramp = {uniform = [2.0, 10.0]}           # s
    [faults.mass_change]
    probability = 0.08
    fraction = {uniform = [-0.13, 0.13]}
    [faults.delay]                           # extra command delay from t = 0
    probability = 0.08
    samples = 1

A distribution is a number (a constant), ``{uniform = [lo, hi]}``,
``{normal = [mean, std]}``, ``{integers = [lo, hi]}`` (inclusive) or
``{choice = [a, b, ...]}``.
"""

from __future__ import annotations

import hashlib
import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lbmpc.quadrotor.config import ConfigError, check_controller_options, read_toml

__all__ = [
    "CONTROLLER_KINDS",
    "CampaignSpec",
    "ControllerSpec",
    "Distribution",
    "FaultSpec",
    "SetpointSpec",
    "TruthSpec",
    "WindSpec",
    "load_spec",
]

#: Controller kinds a campaign can fly.
CONTROLLER_KINDS: tuple[str, ...] = ("lbmpc", "linear", "offset_free")

_DIST_KINDS = ("uniform", "normal", "integers", "choice")


# ----------------------------------------------------------------------------- distributions


@dataclass(frozen=True)
class Distribution:
    """A scalar distribution: ``constant``, ``uniform``, ``normal``, ``integers`` or ``choice``.

    Attributes
    ----------
    kind : str
    args : tuple of float
        ``(value,)``, ``(lo, hi)``, ``(mean, std)``, ``(lo, hi)`` or the choices.
    """

    kind: str
    args: tuple[float, ...]

    @classmethod
    def parse(cls, value: Any, where: str, *, low: float = -math.inf,
              high: float = math.inf) -> Distribution:
        """From a TOML value; every value it can take must lie in ``[low, high]``."""
        if isinstance(value, bool):
            raise ConfigError(f"{where}: expected a number or a distribution table, got {value!r}")
        if isinstance(value, int | float):
            d = cls("constant", (float(value),))
        elif isinstance(value, Mapping):
            if len(value) != 1 or next(iter(value)) not in _DIST_KINDS:
                raise ConfigError(f"{where}: a distribution is one of "
                                  f"{', '.join(f'{{{k} = [...]}}' for k in _DIST_KINDS)}, "
                                  f"got {dict(value)!r}")
            kind, args = next(iter(value.items()))
            if not isinstance(args, list) or not args or any(
                    isinstance(a, bool) or not isinstance(a, int | float) for a in args):
                raise ConfigError(f"{where}: {kind} takes a list of numbers, got {args!r}")
            vals = tuple(float(a) for a in args)
            if not all(math.isfinite(v) for v in vals):
                raise ConfigError(f"{where}: {kind} needs finite numbers, got {args!r}")
            if kind in ("uniform", "normal", "integers") and len(vals) != 2:
                raise ConfigError(f"{where}: {kind} takes two numbers, got {len(vals)}")
            if kind in ("uniform", "integers") and vals[0] > vals[1]:
                raise ConfigError(f"{where}: {kind} needs low <= high, got {list(vals)}")
            if kind == "normal" and vals[1] < 0:
                raise ConfigError(f"{where}: normal needs std >= 0, got {vals[1]}")
            if kind == "integers" and not all(v == int(v) for v in vals):
                raise ConfigError(f"{where}: integers takes integer bounds, got {list(vals)}")
            d = cls(kind, vals)
        else:
            raise ConfigError(f"{where}: expected a number or a distribution table, got "
                              f"{type(value).__name__} {value!r}")
        lo, hi = d.support()
        if lo < low or hi > high:
            raise ConfigError(f"{where}: values must lie in [{low}, {high}], this "
                              f"distribution gives [{lo}, {hi}]")
        return d

    def support(self) -> tuple[float, float]:
        """Smallest and largest value (±inf for a normal with std > 0)."""
        a = self.args
        if self.kind == "constant":
            return a[0], a[0]
        if self.kind == "normal":
            return (a[0], a[0]) if a[1] == 0 else (-math.inf, math.inf)
        return min(a), max(a)

    def sample(self, rng: np.random.Generator) -> float:
        """One value."""
        a = self.args
        if self.kind == "constant":
            return a[0]
        if self.kind == "uniform":
            return float(rng.uniform(a[0], a[1]))
        if self.kind == "normal":
            return float(rng.normal(a[0], a[1]))
        if self.kind == "integers":
            return float(rng.integers(int(a[0]), int(a[1]) + 1))
        return float(a[int(rng.integers(len(a)))])

    def to_json(self) -> Any:
        """The TOML form."""
        return self.args[0] if self.kind == "constant" else {self.kind: list(self.args)}


def _table(data: Mapping[str, Any], name: str, where: str) -> dict[str, Any]:
    value = data.get(name, {})
    if not isinstance(value, Mapping):
        raise ConfigError(f"{where}[{name}]: expected a table, got {type(value).__name__}")
    return dict(value)


def _unknown(data: Mapping[str, Any], allowed: Sequence[str], where: str) -> None:
    bad = sorted(set(data) - set(allowed))
    if bad:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(bad)}; allowed: "
                          f"{', '.join(sorted(allowed))}")


def _number(data: Mapping[str, Any], key: str, default: float, where: str, *,
            low: float = -math.inf, high: float = math.inf, integer: bool = False) -> float:
    v = data.get(key, default)
    if isinstance(v, bool) or not isinstance(v, int | float) or (integer and not isinstance(v, int)):
        want = "an integer" if integer else "a number"
        raise ConfigError(f"{where} {key}: expected {want}, got {type(v).__name__} {v!r}")
    if not (math.isfinite(float(v)) and low <= v <= high):
        raise ConfigError(f"{where} {key}: must lie in [{low}, {high}], got {v!r}")
    return float(v)


def _dist(data: Mapping[str, Any], key: str, default: Any, where: str, **kw: float) -> Distribution:
    return Distribution.parse(data.get(key, default), f"{where} {key}", **kw)


def _window(value: Any, where: str) -> tuple[float, float]:
    if (not isinstance(value, list) or len(value) != 2
            or any(isinstance(v, bool) or not isinstance(v, int | float) for v in value)):
        raise ConfigError(f"{where}: expected [start, end] in seconds, got {value!r}")
    lo, hi = float(value[0]), float(value[1])
    if not (0 <= lo <= hi and math.isfinite(hi)):
        raise ConfigError(f"{where}: needs 0 <= start <= end, got {value!r}")
    return lo, hi


# ----------------------------------------------------------------------------- sections


@dataclass(frozen=True)
class ControllerSpec:
    """One controller of the campaign: a label, a kind and its options."""

    label: str
    kind: str
    options: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class TruthSpec:
    """Distributions of the simulated vehicle (multipliers of the base truth)."""

    base: str = "default"
    thrust_ratio: Distribution = Distribution("uniform", (0.9, 1.1))
    attitude_gain: Distribution = Distribution("uniform", (0.8, 1.2))
    mass: Distribution = Distribution("uniform", (0.9, 1.1))
    drag: Distribution = Distribution("uniform", (0.0, 2.0))
    ground_effect: Distribution = Distribution("constant", (1.0,))
    attitude_trim: Distribution = Distribution("normal", (0.0, 0.0))

    KEYS = ("base", "thrust_ratio", "attitude_gain", "mass", "drag", "ground_effect",
            "attitude_trim")


@dataclass(frozen=True)
class WindSpec:
    """Mean wind and discrete gusts."""

    mean_speed: Distribution = Distribution("uniform", (0.0, 1.0))
    gust_rate: float = 0.1
    gust_speed: Distribution = Distribution("uniform", (0.5, 3.0))
    gust_duration: Distribution = Distribution("uniform", (0.5, 2.0))

    KEYS = ("mean_speed", "gust_rate", "gust_speed", "gust_duration")


@dataclass(frozen=True)
class SetpointSpec:
    """Set-point sequences: pattern weights and their parameters."""

    patterns: tuple[tuple[str, float], ...] = (("random", 0.4), ("diagonal", 0.25),
                                               ("descent", 0.25), ("step", 0.1))

    def __post_init__(self) -> None:
        order = {p: i for i, p in enumerate(self.PATTERNS)}
        object.__setattr__(self, "patterns", tuple(sorted(self.patterns,
                                                          key=lambda pw: order.get(pw[0], 99))))
    segments: Distribution = Distribution("integers", (2.0, 4.0))
    hold: Distribution = Distribution("uniform", (3.0, 6.0))
    margin: float = 0.25
    low_height: Distribution = Distribution("uniform", (0.25, 0.5))

    KEYS = ("patterns", "segments", "hold", "margin", "low_height")
    PATTERNS = ("random", "diagonal", "descent", "step")


@dataclass(frozen=True)
class FaultSpec:
    """One fault type: its probability per draw, start window and size distributions."""

    kind: str
    probability: float
    window: tuple[float, float]
    params: dict[str, Any] = field(default_factory=dict)


#: Fault types, their parameters (name → (default, low, high)) and defaults.
FAULT_PARAMS: dict[str, dict[str, tuple[Any, float, float]]] = {
    "dropout": {"duration": ({"uniform": [0.05, 0.5]}, 1e-3, 60.0)},
    "outlier": {"size": ({"uniform": [0.05, 2.0]}, 0.0, 1e3)},
    "frozen": {"duration": ({"uniform": [0.05, 0.5]}, 1e-3, 60.0)},
    "thrust_loss": {"fraction": ({"uniform": [0.05, 0.2]}, 0.0, 0.95),
                    "ramp_probability": (0.5, 0.0, 1.0),
                    "ramp": ({"uniform": [2.0, 10.0]}, 0.0, 600.0)},
    "mass_change": {"fraction": ({"uniform": [-0.13, 0.13]}, -0.9, 2.0)},
    "delay": {"samples": (1, 1.0, 40.0)},
}
#: Default probability of each fault type per draw.
FAULT_PROBABILITY: dict[str, float] = {"dropout": 0.12, "outlier": 0.12, "frozen": 0.12,
                                       "thrust_loss": 0.12, "mass_change": 0.08,
                                       "delay": 0.08}
#: Default window in which faults start [s].
FAULT_WINDOW: tuple[float, float] = (3.0, 15.0)


@dataclass(frozen=True)
class CampaignSpec:
    """A whole campaign: see the module docstring for the TOML and the defaults.

    Build it with :func:`load_spec` (a file), :meth:`from_mapping` (a parsed TOML
    document) or directly; :meth:`to_json` / :attr:`digest` identify it (``resume``
    refuses a folder whose spec differs).
    """

    seed: int = 0
    draws: int = 1000
    duration: float = 20.0
    controllers: tuple[ControllerSpec, ...] = (ControllerSpec("lbmpc", "lbmpc"),
                                               ControllerSpec("linear", "linear"))
    batch_size: int = 4
    save_trajectories: bool = False
    truth: TruthSpec = TruthSpec()
    wind: WindSpec = WindSpec()
    setpoints: SetpointSpec = SetpointSpec()
    faults: tuple[FaultSpec, ...] = field(default_factory=lambda: default_faults())
    source: str = ""

    def __post_init__(self) -> None:
        where = self.source or "campaign"

        def integer(name: str, value: Any, low: int) -> None:
            if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < low:
                raise ConfigError(f"{where}: {name} must be an integer >= {low}, got {value!r}")

        integer("draws", self.draws, 1)
        integer("batch_size", self.batch_size, 1)
        integer("seed", self.seed, 0)
        if (isinstance(self.duration, bool) or not isinstance(self.duration, int | float)
                or not math.isfinite(self.duration) or self.duration <= 0):
            raise ConfigError(f"{where}: duration must be a finite number of seconds > 0, "
                              f"got {self.duration!r}")
        if not isinstance(self.controllers, tuple) or not all(
                isinstance(c, ControllerSpec) for c in self.controllers):
            raise ConfigError(f"{where}: controllers must be a tuple of ControllerSpec, got "
                              f"{self.controllers!r}")
        if not self.controllers:
            raise ConfigError(f"{self.source or 'campaign'}: no controllers to fly")
        labels = [c.label for c in self.controllers]
        if len(set(labels)) != len(labels):
            raise ConfigError(f"{self.source or 'campaign'}: controller labels repeat: {labels}")

    @property
    def labels(self) -> tuple[str, ...]:
        """The controllers' labels, in order."""
        return tuple(c.label for c in self.controllers)

    def controller(self, label: str) -> ControllerSpec:
        """The controller with this label (KeyError naming the labels otherwise)."""
        for c in self.controllers:
            if c.label == label:
                return c
        raise KeyError(f"no controller {label!r} in this campaign; it has: {', '.join(self.labels)}")

    # ---------------------------------------------------------------- serialisation
    def to_dict(self) -> dict[str, Any]:
        """The spec as a TOML-like mapping (the input of :meth:`from_mapping`)."""
        def dists(obj: Any) -> dict[str, Any]:
            out = {}
            for k, v in asdict(obj).items():
                val = getattr(obj, k)
                out[k] = val.to_json() if isinstance(val, Distribution) else v
            return out

        sp = dists(self.setpoints)
        sp["patterns"] = dict(self.setpoints.patterns)
        return {
            "campaign": {"seed": self.seed, "draws": self.draws, "duration": self.duration,
                         "controllers": list(self.labels), "batch_size": self.batch_size,
                         "save_trajectories": self.save_trajectories},
            "controllers": {c.label: {"kind": c.kind, **c.options} for c in self.controllers},
            "truth": dists(self.truth),
            "wind": dists(self.wind),
            "setpoints": sp,
            "faults": {f.kind: {"probability": f.probability, "window": list(f.window),
                                **{k: (v.to_json() if isinstance(v, Distribution) else v)
                                   for k, v in f.params.items()}} for f in self.faults},
        }

    def to_json(self) -> str:
        """Canonical JSON (sorted keys): what the store keeps and the digest is of."""
        return json.dumps(self.to_dict(), sort_keys=True)

    @property
    def digest(self) -> str:
        """SHA-256 of :meth:`to_json` (the campaign's identity for ``resume``)."""
        return hashlib.sha256(self.to_json().encode()).hexdigest()

    @classmethod
    def from_json(cls, text: str, *, source: str = "") -> CampaignSpec:
        """Inverse of :meth:`to_json`."""
        return cls.from_mapping(json.loads(text), source=source)

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], *, source: str = "") -> CampaignSpec:
        """Check and build a spec from a parsed TOML document (see the module docstring)."""
        where = f"{source}: " if source else ""
        _unknown(data, ("campaign", "controllers", "truth", "wind", "setpoints", "faults"),
                 source or "campaign spec")
        camp = _table(data, "campaign", where)
        w = f"{where}[campaign]"
        _unknown(camp, ("seed", "draws", "duration", "controllers", "batch_size",
                        "save_trajectories"), w)
        seed = int(_number(camp, "seed", 0, w, low=0, integer=True))
        draws = int(_number(camp, "draws", 1000, w, low=1, integer=True))
        duration = _number(camp, "duration", 20.0, w, low=0.025, high=3600.0)
        batch = int(_number(camp, "batch_size", 4, w, low=1, high=10_000, integer=True))
        save = camp.get("save_trajectories", False)
        if not isinstance(save, bool):
            raise ConfigError(f"{w} save_trajectories: expected true or false, got {save!r}")
        labels = camp.get("controllers", ["lbmpc", "linear"])
        if (not isinstance(labels, list) or not labels
                or not all(isinstance(x, str) and x for x in labels)):
            raise ConfigError(f"{w} controllers: expected a non-empty list of labels, got "
                              f"{labels!r}")
        ctables = _table(data, "controllers", where)
        extra = sorted(set(ctables) - set(labels))
        if extra:
            raise ConfigError(f"{where}[controllers]: table(s) {', '.join(extra)} are not in "
                              f"[campaign] controllers {labels}")
        controllers = tuple(_controller(lab, ctables.get(lab), f"{where}[controllers.{lab}]")
                            for lab in labels)
        return cls(seed=seed, draws=draws, duration=duration, controllers=controllers,
                   batch_size=batch, save_trajectories=save,
                   truth=_truth(_table(data, "truth", where), f"{where}[truth]"),
                   wind=_wind(_table(data, "wind", where), f"{where}[wind]"),
                   setpoints=_setpoints(_table(data, "setpoints", where), f"{where}[setpoints]"),
                   faults=_faults(data, where), source=source)


def _controller(label: str, table: Mapping[str, Any] | None, where: str) -> ControllerSpec:
    opts = dict(table or {})
    kind = opts.pop("kind", label)
    if kind not in CONTROLLER_KINDS:
        raise ConfigError(f"{where} kind: unknown controller kind {kind!r}; allowed: "
                          f"{', '.join(CONTROLLER_KINDS)} (a label that is not a kind needs "
                          f"kind = ...)")
    return ControllerSpec(label, kind, check_controller_options(kind, opts, where))


def _truth(t: Mapping[str, Any], where: str) -> TruthSpec:
    _unknown(t, TruthSpec.KEYS, where)
    base = t.get("base", "default")
    if base not in ("default", "nominal"):
        raise ConfigError(f"{where} base: expected 'default' or 'nominal', got {base!r}")
    d = TruthSpec()
    return TruthSpec(
        base=base,
        thrust_ratio=_dist(t, "thrust_ratio", d.thrust_ratio.to_json(), where, low=0.05, high=3.0),
        attitude_gain=_dist(t, "attitude_gain", d.attitude_gain.to_json(), where, low=0.05,
                            high=5.0),
        mass=_dist(t, "mass", d.mass.to_json(), where, low=0.05, high=5.0),
        drag=_dist(t, "drag", d.drag.to_json(), where, low=0.0, high=20.0),
        ground_effect=_dist(t, "ground_effect", d.ground_effect.to_json(), where, low=0.0,
                            high=5.0),
        attitude_trim=_dist(t, "attitude_trim", d.attitude_trim.to_json(), where),
    )


def _wind(t: Mapping[str, Any], where: str) -> WindSpec:
    _unknown(t, WindSpec.KEYS, where)
    d = WindSpec()
    return WindSpec(
        mean_speed=_dist(t, "mean_speed", d.mean_speed.to_json(), where, low=0.0, high=30.0),
        gust_rate=_number(t, "gust_rate", d.gust_rate, where, low=0.0, high=10.0),
        gust_speed=_dist(t, "gust_speed", d.gust_speed.to_json(), where, low=0.0, high=30.0),
        gust_duration=_dist(t, "gust_duration", d.gust_duration.to_json(), where, low=0.01,
                            high=60.0),
    )


def _setpoints(t: Mapping[str, Any], where: str) -> SetpointSpec:
    _unknown(t, SetpointSpec.KEYS, where)
    d = SetpointSpec()
    pats = t.get("patterns", dict(d.patterns))
    if not isinstance(pats, Mapping) or not pats:
        raise ConfigError(f"{where} patterns: expected a table of weights, got {pats!r}")
    bad = sorted(set(pats) - set(SetpointSpec.PATTERNS))
    if bad:
        raise ConfigError(f"{where} patterns: unknown pattern(s) {', '.join(bad)}; allowed: "
                          f"{', '.join(SetpointSpec.PATTERNS)}")
    weights = []
    # In the canonical order, whatever the file's: the draws must not depend on it (the
    # stored spec is JSON with sorted keys).
    for name in SetpointSpec.PATTERNS:
        if name not in pats:
            continue
        v = pats[name]
        if isinstance(v, bool) or not isinstance(v, int | float) or not (v >= 0 and math.isfinite(v)):
            raise ConfigError(f"{where} patterns.{name}: expected a weight >= 0, got {v!r}")
        weights.append((str(name), float(v)))
    if sum(w for _, w in weights) <= 0:
        raise ConfigError(f"{where} patterns: the weights sum to 0")
    return SetpointSpec(
        patterns=tuple(weights),
        segments=_dist(t, "segments", d.segments.to_json(), where, low=1, high=50),
        hold=_dist(t, "hold", d.hold.to_json(), where, low=0.1, high=600.0),
        margin=_number(t, "margin", d.margin, where, low=0.0, high=1.0),
        low_height=_dist(t, "low_height", d.low_height.to_json(), where, low=0.15, high=2.9),
    )


def _faults(data: Mapping[str, Any], where: str) -> tuple[FaultSpec, ...]:
    if "faults" not in data:
        return default_faults()
    ft = _table(data, "faults", where)
    w = f"{where}[faults]"
    _unknown(ft, ("window", *FAULT_PARAMS), w)
    window = _window(ft.get("window", list(FAULT_WINDOW)), f"{w} window")
    out = []
    for kind, params in FAULT_PARAMS.items():
        if kind not in ft:
            continue
        tab = ft[kind]
        wk = f"{where}[faults.{kind}]"
        if not isinstance(tab, Mapping):
            raise ConfigError(f"{wk}: expected a table, got {type(tab).__name__}")
        _unknown(tab, ("probability", "window", *params), wk)
        prob = _number(tab, "probability", FAULT_PROBABILITY[kind], wk, low=0.0, high=1.0)
        win = _window(tab["window"], f"{wk} window") if "window" in tab else window
        vals: dict[str, Any] = {}
        for name, (default, lo, hi) in params.items():
            if name == "ramp_probability":
                vals[name] = _number(tab, name, default, wk, low=lo, high=hi)
            else:
                vals[name] = _dist(tab, name, default, wk, low=lo, high=hi)
        out.append(FaultSpec(kind, prob, win, vals))
    return tuple(out)


def default_faults() -> tuple[FaultSpec, ...]:
    """Every fault type with its default probability, window and sizes (module docstring)."""
    out = []
    for kind, params in FAULT_PARAMS.items():
        vals: dict[str, Any] = {}
        for name, (default, _lo, _hi) in params.items():
            vals[name] = (float(default) if name == "ramp_probability"
                          else Distribution.parse(default, name))
        out.append(FaultSpec(kind, FAULT_PROBABILITY[kind], FAULT_WINDOW, vals))
    return tuple(out)


def load_spec(path: str | Path) -> CampaignSpec:
    """Read and check a campaign TOML file."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"campaign config {p} not found")
    return CampaignSpec.from_mapping(read_toml(p), source=str(p))

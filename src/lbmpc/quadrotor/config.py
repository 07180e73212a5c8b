"""Experiment configuration from TOML files (stdlib :mod:`tomllib`).

A configuration file describes one scenario run: the scenario's own options, the
controller options of :func:`lbmpc.quadrotor.controllers.make_quadrotor_controller`, the plant
options of :class:`lbmpc.quadrotor.simulator.QuadrotorSimulator` and the simulator's truth
parameters (:class:`lbmpc.quadrotor.simulator.QuadrotorTruth`). Every table is optional::

    [scenario]            # fields of the scenario's dataclass, e.g. StepScenario
    seed = 0
    hold = 3.5

    [controller]          # options for every MPC controller of the run
    horizon = 15
    solver = "daqp"

    [controller.lbmpc]    # options for one controller kind only (override the above)
    upsilon_scale = 1.0   # the EKF's Υ multiplier: here only (also for mislearning)

    [controller.offset_free]  # the offset-free MPC baseline
    disturbance_model = "full"

    [plant]               # simulator options
    noise_std = [0.002, 0.003, 0.002, 0.003, 0.002]
    substeps = 25
    measurement_delay = 0     # unmodelled effects, all off by default (samples, s, fraction)
    command_delay = 0
    rotor_time_constant = 0.0
    battery_sag = 0.0
    battery_sag_time = 600.0

    [truth]               # QuadrotorTruth fields; unset fields keep the defaults
    thrust_ratio = 0.9373

Unknown tables or keys and values of the wrong type raise :class:`ConfigError` (a
:class:`ValueError`) naming the file, the table and the key, so that a typo never
silently falls back to a default. A value given as a command-line flag that a scenario
rejects is reported as that flag (``--repeats must be >= 1``), see
:meth:`ExperimentConfig.scenario_as`.

Spellings:

* ``terminal_set`` is ``"outer"`` (ω of eq. 11, the default) or ``"exact"`` (Ω); the
  earlier spellings ``"omega"`` and ``"Omega"`` are still accepted and read as
  ``"outer"`` and ``"exact"`` (:data:`lbmpc.mpc.problem.TERMINAL_SET_ALIASES`).
* ``upsilon_scale`` (the dual EKF's Υ multiplier, LBMPC only) lives in
  ``[controller.lbmpc]`` for every scenario; the mis-learning scenario takes its value
  from there. ``[scenario] upsilon_scale`` (an earlier layout) is an error that says
  where to move it.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
import types
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

__all__ = [
    "CONTROLLER_KINDS",
    "SCENARIO_FROM_LBMPC",
    "ConfigError",
    "ExperimentConfig",
    "check_controller_options",
    "controller_option_names",
    "dataclass_from_mapping",
    "load_experiment_config",
    "plant_options_from_mapping",
    "read_toml",
    "truth_from_mapping",
]

#: Controller kinds a ``[controller.<kind>]`` table may name.
CONTROLLER_KINDS: tuple[str, ...] = ("lbmpc", "linear", "offset_free", "lqr")

#: Top-level tables a configuration file may have.
_TABLES: tuple[str, ...] = ("scenario", "controller", "plant", "truth")

#: Keys that older files put under ``[scenario]`` and that now live elsewhere.
_MOVED_SCENARIO_KEYS: dict[str, str] = {"upsilon_scale": "controller.lbmpc"}

#: Scenario fields that take the value of an LBMPC controller option when ``[scenario]``
#: and the flags do not give one (the mis-learning scenario's ``upsilon_scale``).
SCENARIO_FROM_LBMPC: tuple[str, ...] = ("upsilon_scale",)

#: Simulator options settable from ``[plant]`` (constant vectors only for wind/force:
#: a TOML file cannot hold a function of time).
_PLANT_KEYS: dict[str, str] = {
    "substeps": "int",
    "noise_std": "vector5",
    "wind": "vector3",
    "disturbance_force": "vector3",
    # Unmodelled effects, off by default (QuadrotorSimulator; docs/quadrotor-numbers.md).
    "measurement_delay": "int",
    "command_delay": "int",
    "rotor_time_constant": "float",
    "battery_sag": "float",
    "battery_sag_time": "float",
}

T = TypeVar("T")


class ConfigError(ValueError):
    """A configuration file or mapping that does not describe a valid run."""


# ----------------------------------------------------------------------------- helpers


def _where(source: str, table: str, key: str | None = None) -> str:
    loc = f"[{table}]" if key is None else f"[{table}] {key}"
    return f"{source}: {loc}" if source else loc


def _type_name(value: object) -> str:
    return type(value).__name__


def _coerce(value: Any, annotation: Any, where: str) -> Any:
    """Check ``value`` against a (simple) type annotation and convert it.

    Handles ``float``, ``int``, ``bool``, ``str``, ``X | None``, ``tuple[float, ...]``
    and fixed-length ``tuple[float, float]``; ints are accepted where a float is due
    (TOML writes ``1`` for ``1.0``), bools never are.
    """
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        args = typing.get_args(annotation)
        errors = []
        for arg in args:
            if arg is type(None):
                continue
            try:
                return _coerce(value, arg, where)
            except ConfigError as exc:
                errors.append(str(exc))
        raise ConfigError(errors[0] if errors else f"{where}: unsupported value {value!r}")
    if origin is tuple:
        args = typing.get_args(annotation)
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where}: expected an array, got {_type_name(value)} {value!r}")
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(v, args[0], f"{where}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise ConfigError(f"{where}: expected an array of {len(args)} values, "
                              f"got {len(value)}")
        return tuple(_coerce(v, a, f"{where}[{i}]") for i, (v, a) in
                     enumerate(zip(value, args, strict=True)))
    if annotation is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{where}: expected a number, got {_type_name(value)} {value!r}")
        if not math.isfinite(float(value)):
            raise ConfigError(f"{where}: expected a finite number, got {value!r}")
        return float(value)
    if annotation is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{where}: expected an integer, got {_type_name(value)} {value!r}")
        return int(value)
    if annotation is bool:
        if not isinstance(value, bool):
            raise ConfigError(f"{where}: expected true or false, got {_type_name(value)} "
                              f"{value!r}")
        return value
    if annotation is str:
        if not isinstance(value, str):
            raise ConfigError(f"{where}: expected a string, got {_type_name(value)} {value!r}")
        return value
    # Anything else (e.g. dict-valued controller options) is passed through unchecked.
    return value


def dataclass_from_mapping(cls: type[T], data: Mapping[str, Any], *, where: str = "",
                           base: T | None = None) -> T:
    """Build the dataclass ``cls`` from ``data``, checking names and types of the fields.

    Parameters
    ----------
    cls : dataclass type
    data : mapping
        Field values; fields not given keep ``base``'s values (or the defaults).
    where : str
        Location for error messages, e.g. ``"step.toml: [scenario]"``.
    base : instance of cls, optional
        Values for the fields ``data`` does not give.

    Raises
    ------
    ConfigError
        For an unknown field or a value of the wrong type.
    """
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls!r} is not a dataclass")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls) if f.init}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: "
                          f"{', '.join(sorted(fields))}")
    kwargs = {k: _coerce(v, hints[k], f"{where} {k}".strip()) for k, v in data.items()}
    try:
        if base is not None:
            return dataclasses.replace(base, **kwargs)  # type: ignore[type-var]
        return cls(**kwargs)
    except (ValueError, TypeError) as exc:
        # Name the key when the message names exactly one of the keys given.
        named = [k for k in data if re.search(rf"(?<![\w-]){re.escape(k)}(?!\w)", str(exc))]
        loc = f"{where} {named[0]}".strip() if len(named) == 1 else where
        raise ConfigError(f"{loc}: {exc}") from exc


def truth_from_mapping(data: Mapping[str, Any], *, where: str = "[truth]") -> Any:
    """A :class:`~lbmpc.quadrotor.simulator.QuadrotorTruth` with the given fields (defaults elsewhere).

    A key ``preset = "nominal"`` starts from :meth:`QuadrotorTruth.nominal` (the nominal
    model's physics) instead of the default truth; the other keys then override it.
    """
    from lbmpc.quadrotor.simulator import QuadrotorTruth

    values = dict(data)
    preset = values.pop("preset", "default")
    if preset not in ("default", "nominal"):
        raise ConfigError(f"{where} preset: expected 'default' or 'nominal', got {preset!r}")
    base = QuadrotorTruth.nominal() if preset == "nominal" else QuadrotorTruth()
    return dataclass_from_mapping(QuadrotorTruth, values, where=where, base=base)


def plant_options_from_mapping(data: Mapping[str, Any], *, where: str = "[plant]") -> dict[str, Any]:
    """Keyword arguments of :class:`~lbmpc.quadrotor.simulator.QuadrotorSimulator` from ``[plant]``."""
    unknown = sorted(set(data) - set(_PLANT_KEYS))
    if unknown:
        raise ConfigError(f"{where}: unknown key(s) {', '.join(unknown)}; allowed: "
                          f"{', '.join(sorted(_PLANT_KEYS))}")
    out: dict[str, Any] = {}
    for key, value in data.items():
        kind = _PLANT_KEYS[key]
        if kind == "int":
            out[key] = _coerce(value, int, f"{where} {key}")
        elif kind == "float":
            out[key] = _coerce(value, float, f"{where} {key}")
        else:
            n = int(kind[-1])
            out[key] = _coerce(value, tuple[(float,) * n], f"{where} {key}")  # type: ignore[misc]
    return out


def controller_option_names(kind: str) -> frozenset[str]:
    """Options ``make_controller(kind, ...)`` accepts: the fields of
    :class:`~lbmpc.quadrotor.controllers.ControllerOptions` for the MPCs."""
    if kind == "lqr":
        return frozenset({"multiplier", "robust_estimator"})
    if kind not in CONTROLLER_KINDS:
        raise ConfigError(f"unknown controller kind {kind!r}; allowed: {', '.join(CONTROLLER_KINDS)}")
    from lbmpc.quadrotor.controllers import ControllerOptions

    return frozenset(name for name, *_ in ControllerOptions.specs())


def _controller_tables(data: Mapping[str, Any], source: str) -> dict[str, dict[str, Any]]:
    """``[controller]`` (common) and ``[controller.<kind>]`` tables, merged per kind.

    A bad value is reported where it was written: ``[controller] key`` for a common
    option, ``[controller.<kind>] key`` for one of a kind's table.
    """
    where = _where(source, "controller")
    common = {k: v for k, v in data.items() if not isinstance(v, dict)}
    per_kind = {k: v for k, v in data.items() if isinstance(v, dict)}
    bad = sorted(set(per_kind) - set(CONTROLLER_KINDS))
    # A dict-valued option (solver_settings, estimator_options) is an option, not a kind.
    for name in list(bad):
        if name in ("solver_settings", "estimator_options"):
            common[name] = per_kind.pop(name)
            bad.remove(name)
    if bad:
        raise ConfigError(f"{where}: unknown controller kind table(s) {', '.join(bad)}; "
                          f"allowed: {', '.join(CONTROLLER_KINDS)}")
    mpc_names = controller_option_names("lbmpc")
    unknown = sorted(set(common) - mpc_names)
    if unknown:
        raise ConfigError(f"{where}: unknown controller option(s) {', '.join(unknown)}; "
                          f"allowed: {', '.join(sorted(mpc_names))}")
    checked_common = _check_controller_types(dict(common), where)
    out: dict[str, dict[str, Any]] = {}
    for kind in CONTROLLER_KINDS:
        own = dict(per_kind.get(kind, {}))
        allowed = controller_option_names(kind)
        kind_where = _where(source, f"controller.{kind}")
        unknown = sorted(set(own) - allowed)
        if unknown:
            raise ConfigError(f"{kind_where}: unknown option(s) {', '.join(unknown)}; "
                              f"allowed: {', '.join(sorted(allowed))}")
        # The common options are MPC options: they do not apply to the LQR.
        merged = {} if kind == "lqr" else dict(checked_common)
        merged.update(_check_controller_types(own, kind_where))
        if kind != "lqr":
            _check_values(merged, kind_where)
        out[kind] = merged
    return out


#: Options of the LQR (the MPCs' are the fields of ControllerOptions).
_LQR_TYPES: dict[str, Any] = {"multiplier": float, "robust_estimator": bool}


def _controller_types() -> dict[str, Any]:
    """Type of each controller option: the fields of ControllerOptions, the LQR's."""
    from lbmpc.quadrotor.controllers import ControllerOptions

    out: dict[str, Any] = {name: typ for name, typ, _d, _s in ControllerOptions.specs()}
    out.update(_LQR_TYPES)
    return out


def check_controller_options(kind: str, options: Mapping[str, Any], where: str) -> dict[str, Any]:
    """Names and types of ``make_controller(kind, **options)``'s options, checked.

    Raises
    ------
    ConfigError
        Naming ``where`` and the option, for an unknown option or a value of the wrong type.
    """
    allowed = controller_option_names(kind)
    unknown = sorted(set(options) - allowed)
    if unknown:
        raise ConfigError(f"{where}: unknown option(s) {', '.join(unknown)}; allowed: "
                          f"{', '.join(sorted(allowed))}")
    return _check_controller_types(dict(options), where)


def _controller_choices() -> dict[str, tuple[str, ...]]:
    """The allowed values of the string-valued controller options (ControllerOptions)."""
    from lbmpc.quadrotor.controllers import ControllerOptions

    out = {}
    for name, _typ, _default, spec in ControllerOptions.specs():
        allowed = spec.allowed()
        if allowed is not None:
            out[name] = allowed
    return out


def _check_choice(key: str, value: str, where: str) -> str:
    from lbmpc.mpc.problem import TERMINAL_SET_ALIASES

    if key == "terminal_set" and value in TERMINAL_SET_ALIASES:
        return TERMINAL_SET_ALIASES[value]  # the earlier spellings omega / Omega
    allowed = _controller_choices()[key]
    if value not in allowed:
        extra = ""
        if key == "solver":
            extra = " (installed backends; pip install -e \".[solvers]\" adds quadprog, osqp, clarabel)"
        raise ConfigError(f"{where} {key}: expected one of "
                          f"{', '.join(repr(a) for a in allowed)}{extra}, got {value!r}")
    return value


def _check_values(options: Mapping[str, Any], where: str) -> None:
    """The MPC options' values, checked by ControllerOptions (e.g. ``horizon >= 1``)."""
    from lbmpc.quadrotor.controllers import ControllerOptions

    try:
        ControllerOptions(**options)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None


def _check_controller_types(options: dict[str, Any], where: str) -> dict[str, Any]:
    out: dict[str, Any] = {}
    types_ = _controller_types()
    choices = _controller_choices()
    for key, value in options.items():
        ann = types_.get(key)
        if ann is dict:
            if not isinstance(value, dict):
                raise ConfigError(f"{where} {key}: expected a table, got {_type_name(value)}")
            out[key] = dict(value)
        elif ann is None:
            out[key] = value
        else:
            out[key] = _coerce(value, ann, f"{where} {key}")
            if key in choices:
                out[key] = _check_choice(key, out[key], where)
    return out


# ----------------------------------------------------------------------------- the config


@dataclass(frozen=True)
class ExperimentConfig:
    """Everything a configuration file can set for one scenario.

    Attributes
    ----------
    scenario : dict
        Raw ``[scenario]`` values (checked when the scenario dataclass is built).
    controller_options : dict[str, dict]
        Options per controller kind (``"lbmpc"``, ``"linear"``, ``"lqr"``), the common
        ``[controller]`` options merged under each kind's own table.
    plant_options : dict
        Keyword arguments for the simulator (``substeps``, ``noise_std``, ``wind``,
        ``disturbance_force``).
    truth : QuadrotorTruth or None
        The truth parameters, or None when the file has no ``[truth]`` table (the
        simulator's defaults).
    source : str
        The file it came from ("" for a mapping).
    """

    scenario: dict[str, Any] = field(default_factory=dict)
    controller_options: dict[str, dict[str, Any]] = field(default_factory=dict)
    plant_options: dict[str, Any] = field(default_factory=dict)
    truth: Any = None
    source: str = ""

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], *, source: str = "") -> ExperimentConfig:
        """Check and split a parsed TOML document."""
        unknown = sorted(set(data) - set(_TABLES))
        if unknown:
            raise ConfigError(f"{source or 'config'}: unknown table(s) {', '.join(unknown)}; "
                              f"allowed: {', '.join(_TABLES)}")
        for name in _TABLES:
            if name in data and not isinstance(data[name], dict):
                raise ConfigError(f"{_where(source, name)}: expected a table, got "
                                  f"{_type_name(data[name])}")
        scenario = dict(data.get("scenario", {}))
        for key, table in _MOVED_SCENARIO_KEYS.items():
            if key in scenario:
                raise ConfigError(
                    f"{_where(source, 'scenario', key)}: {key} is a controller option now: move "
                    f"the line to [{table}] ({key} = {scenario[key]!r}; the mis-learning "
                    f"scenario reads it from there)")
        ctrl = _controller_tables(data.get("controller", {}), source)
        plant = plant_options_from_mapping(data.get("plant", {}), where=_where(source, "plant"))
        truth = (truth_from_mapping(data["truth"], where=_where(source, "truth"))
                 if "truth" in data else None)
        return cls(scenario, ctrl, plant, truth, source)

    def scenario_as(self, cls: type[T], *, flag_names: Mapping[str, str] | None = None,
                    **overrides: Any) -> T:
        """The ``[scenario]`` table as the dataclass ``cls``; ``overrides`` (not None) win.

        ``overrides`` are the command-line flags (None: not given). A value the file
        sets wrongly is reported as its key (``file.toml: [scenario] repeats ...``); a
        flag's value the scenario rejects as the flag (``--repeats must be >= 1``),
        spelled ``--field-name`` unless ``flag_names`` maps the field to another flag.
        A field that is also an LBMPC option (``upsilon_scale``) defaults to the
        ``[controller.lbmpc]`` value.
        """
        where = _where(self.source, "scenario")
        values = dict(self.scenario)
        fields = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
        lbmpc_opts = self.controller_options.get("lbmpc", {})
        for key in SCENARIO_FROM_LBMPC:
            if key in fields and key in lbmpc_opts:
                values.setdefault(key, lbmpc_opts[key])
        given = {k: v for k, v in overrides.items() if v is not None}
        try:
            return dataclass_from_mapping(cls, {**values, **given}, where=where)
        except ConfigError:
            if not given:
                raise
        # Which side is wrong: the file alone (its error, by key), or the flags.
        base = dataclass_from_mapping(cls, values, where=where)
        names = {k: (flag_names or {}).get(k, "--" + k.replace("_", "-")) for k in given}
        hints = typing.get_type_hints(cls)
        kwargs = {k: _coerce(v, hints.get(k, Any), names[k]) for k, v in given.items()}
        try:
            return dataclasses.replace(base, **kwargs)  # type: ignore[type-var]
        except (ValueError, TypeError) as exc:
            raise ConfigError(_in_flag_terms(str(exc), names)) from exc

    def options_for(self, kind: str, **overrides: Any) -> dict[str, Any]:
        """Controller options of ``kind``, with ``overrides`` (not None) applied."""
        out = dict(self.controller_options.get(kind, {}))
        allowed = controller_option_names(kind)
        out.update({k: v for k, v in overrides.items() if v is not None and k in allowed})
        return out


def _in_flag_terms(message: str, names: Mapping[str, str]) -> str:
    """``message`` with each field name replaced by its flag (``repeats`` → ``--repeats``)."""
    out = message
    for field_name, flag in sorted(names.items(), key=lambda kv: -len(kv[0])):
        out = re.sub(rf"(?<![\w-]){re.escape(field_name)}(?!\w)", flag, out)
    if out == message:
        flags = ", ".join(dict.fromkeys(names.values()))
        out = f"{flags}: {message}"
    return out


def read_toml(path: str | Path) -> dict[str, Any]:
    """Parse a TOML file; a syntax error becomes a :class:`ConfigError` naming the file."""
    p = Path(path)
    try:
        with p.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: invalid TOML: {exc}") from exc


def load_experiment_config(path: str | Path | None) -> ExperimentConfig:
    """Read and check a configuration file; ``None`` gives the empty configuration."""
    if path is None:
        return ExperimentConfig()
    return ExperimentConfig.from_mapping(read_toml(path), source=str(path))

"""Loading the rig and experiment YAML into typed, validated config; errors name file and key."""

from __future__ import annotations

import difflib
import math
import os
import re
import reprlib
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, Field, ValidationError, model_validator

from drivers.config import BusConfig, DevicesConfig
from ehs_bench.model import PlantConfig, PlantParams
from ehs_bench.references import ReferenceConfig
from ehs_bench.rt import RealtimeConfig
from ehs_bench.safety import RULE_SENSORS, SafetyConfig
from ehs_bench.schema import Strict


class ConfigError(Exception):
    """A config problem, already phrased for the user as 'FILE: KEY: what was expected'."""


# -- YAML: scalars as the YAML 1.2 core schema reads them, no duplicate keys -------------------
# PyYAML implements YAML 1.1: it reads 2.1e7 and -.5 as strings, 010 as 8, `no` as False and
# 2024-01-01 as a date. The rig and experiment files are YAML 1.2: true/false only, decimal,
# 0x and 0o integers, floats with or without a dot, .inf and .nan; anything else is a string.
class _Loader(yaml.SafeLoader):
    pass


_YAML11_ONLY = {
    "tag:yaml.org,2002:bool",
    "tag:yaml.org,2002:int",
    "tag:yaml.org,2002:float",
    "tag:yaml.org,2002:timestamp",
    "tag:yaml.org,2002:value",
}
_Loader.yaml_implicit_resolvers = {
    k: [r for r in v if r[0] not in _YAML11_ONLY]
    for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:bool", re.compile(r"^(?:true|True|TRUE|false|False|FALSE)$"), list("tTfF")
)
# int before float: the float pattern also matches 123
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:int",
    re.compile(r"^(?:[-+]?[0-9]+|0o[0-7]+|0x[0-9a-fA-F]+)$"),
    list("-+0123456789"),
)
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:\.[0-9]+|[0-9]+(?:\.[0-9]*)?)(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def _construct_int(loader: _Loader, node: yaml.ScalarNode) -> int:
    text = str(loader.construct_scalar(node))
    digits = text.lstrip("+-")
    sign = -1 if text.startswith("-") else 1
    try:
        if digits[:2] in ("0x", "0X"):
            return sign * int(digits[2:], 16)
        if digits[:2] in ("0o", "0O"):
            return sign * int(digits[2:], 8)
        return sign * int(digits, 10)
    except ValueError:
        raise yaml.constructor.ConstructorError(
            None, None, f"not an integer: {text!r}", node.start_mark
        ) from None


def _no_duplicates(loader: _Loader, node: yaml.MappingNode, deep: bool = False) -> dict:
    seen: set[Any] = set()
    for key_node, _ in node.value:
        if key_node.tag == "tag:yaml.org,2002:merge":  # `<<: *anchor`; construct_mapping merges
            continue
        key = loader.construct_object(key_node, deep=deep)
        try:
            duplicate = key in seen
        except TypeError:
            raise yaml.constructor.ConstructorError(
                None, None, "a mapping key must be a scalar", key_node.start_mark
            ) from None
        if duplicate:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", key_node.start_mark
            )
        seen.add(key)
    return loader.construct_mapping(node, deep=deep)


_Loader.add_constructor("tag:yaml.org,2002:int", _construct_int)
_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _no_duplicates)

# Aliases let a few hundred bytes of YAML stand for billions of nodes (a "billion laughs"
# bomb); a config is a few hundred nodes, so a document that expands past this many is refused
# before anything is built from it.
MAX_YAML_NODES = 100_000


def _expanded_size(root: yaml.Node) -> int:
    """Nodes in the document once every alias is expanded (the node graph is shared, so this
    is computed per distinct node, iteratively: deep nesting needs no recursion)."""
    size: dict[int, int] = {}
    on_path: set[int] = set()
    stack: list[tuple[yaml.Node, bool]] = [(root, False)]
    while stack:
        node, done = stack.pop()
        key = id(node)
        if isinstance(node, yaml.MappingNode):
            children = [n for pair in node.value for n in pair]
        elif isinstance(node, yaml.SequenceNode):
            children = list(node.value)
        else:
            size[key] = 1
            continue
        if done:
            on_path.discard(key)
            total = 1 + sum(size[id(c)] for c in children)
            if total > MAX_YAML_NODES:
                raise yaml.composer.ComposerError(
                    None,
                    None,
                    f"aliases expand this to more than {MAX_YAML_NODES} nodes (refused: a "
                    "config needs far fewer)",
                    node.start_mark,
                )
            size[key] = total
            continue
        if key in size:
            continue
        if key in on_path:
            raise yaml.composer.ComposerError(
                None, None, "an alias refers to a node that contains it", node.start_mark
            )
        on_path.add(key)
        stack.append((node, True))
        stack.extend((c, False) for c in children if id(c) not in size)
    return size[id(root)]


def _bounded_single_data(self: _Loader) -> Any:
    """yaml.load's document, refused before construction if its aliases expand too far."""
    node = self.get_single_node()
    if node is None:
        return None
    _expanded_size(node)
    return self.construct_document(node)


_Loader.get_single_data = _bounded_single_data  # type: ignore[method-assign]


def clip(text: str, limit: int = 200) -> str:
    """`text` cut to `limit` characters for an error message (a value can be huge)."""
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _one_line(text: str) -> str:
    return " ".join(str(text).split())


def read_yaml(path: Path) -> dict[str, Any]:
    """A YAML file's top-level mapping, or a ConfigError naming the file (and line)."""
    try:
        text = path.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except IsADirectoryError:
        raise ConfigError(f"{path}: is a folder, not a YAML file") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(f"{path}: not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror or exc}") from None
    try:
        data = yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass
    except yaml.reader.ReaderError as exc:
        raise ConfigError(
            f"{path}: invalid YAML: {exc.reason}: character #x{exc.character:04x} "
            f"at offset {exc.position}"
        ) from None
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        where = f"line {mark.line + 1}, column {mark.column + 1}: " if mark is not None else ""
        problem = exc.problem or exc.context or "cannot parse"
        raise ConfigError(f"{path}: {where}invalid YAML: {_one_line(problem)}") from None
    except (yaml.YAMLError, ValueError, TypeError) as exc:  # e.g. `!!float abc`
        raise ConfigError(f"{path}: invalid YAML: {_one_line(exc)}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of keys at the top level")
    return data


# -- pydantic errors as 'key.path: message' ------------------------------------------------
_NO_DATA = object()
_MAPPING_TYPES = {"model_type", "model_attributes_type", "dict_type"}
_KEY_IN_MESSAGE = re.compile(r"^([A-Za-z_][\w.]*): (.+)$", re.S)


def _user_path(loc: tuple[Any, ...], data: Any, missing: bool) -> list[str]:
    """The keys the user wrote, from a pydantic error location.

    pydantic puts a union member's tag (`sine`, `str`, `function-after[...]`) into the location;
    walking the data along it tells a key the user wrote from such a tag. A `missing` error's
    last element is a key the user did not write, so it is kept.
    """
    out: list[str] = []
    cur = data
    for i, part in enumerate(loc):
        if isinstance(cur, dict) and part in cur:
            out.append(str(part))
            cur = cur[part]
        elif isinstance(cur, list) and isinstance(part, int) and -len(cur) <= part < len(cur):
            out.append(str(part))
            cur = cur[part]
        elif missing and i == len(loc) - 1:
            out.append(str(part))
    return out


def models_in(annotation: Any) -> list[type[BaseModel]]:
    """The config models an annotation can hold (a model, or the members of a union)."""
    if isinstance(annotation, type) and issubclass(annotation, BaseModel):
        return [annotation]
    out: list[type[BaseModel]] = []
    for arg in typing.get_args(annotation):
        out += models_in(arg)
    return out


def _model_at(model: type[BaseModel], keys: list[str], data: Any) -> type[BaseModel] | None:
    """The config model that validates the block at `keys`, if there is exactly one."""
    for key in keys:
        field = model.model_fields.get(key)
        data = data.get(key) if isinstance(data, dict) else None
        if field is None:
            return None
        members = models_in(field.annotation)
        if len(members) > 1 and isinstance(data, dict):  # a discriminated union: by its tag
            members = [
                m
                for m in members
                if "kind" in m.model_fields
                and data.get("kind") in typing.get_args(m.model_fields["kind"].annotation)
            ]
        if len(members) != 1:
            return None
        model = members[0]
    return model


def _unknown_key(model: type[BaseModel] | None, keys: list[str], data: Any) -> str:
    parent = _model_at(model, keys[:-1], data) if model is not None and keys else None
    if parent is None:
        return "unknown key"
    known = list(parent.model_fields)
    close = difflib.get_close_matches(keys[-1], known, n=1)
    if close:
        return f"unknown key; did you mean {close[0]!r}?"
    return f"unknown key; expected one of: {', '.join(known)}"


_SHORT_REPR = reprlib.Repr()
_SHORT_REPR.maxlevel, _SHORT_REPR.maxstring, _SHORT_REPR.maxother = 3, 60, 60
_SHORT_REPR.maxlist = _SHORT_REPR.maxtuple = _SHORT_REPR.maxdict = 6


def _got(value: Any) -> str:
    """The offending value, short: its repr is built only to a bounded depth and length."""
    return f" (got {clip(_SHORT_REPR.repr(value), 60)})"


def describe(
    exc: ValidationError,
    prefix: str = "",
    *,
    model: type[BaseModel] | None = None,
    data: Any = _NO_DATA,
) -> str:
    """The first problem as 'key.path: message', with a count of the others.

    Give `data` (what was validated) so union tags are told from keys, and `model` so an
    unknown key is answered with the known ones. A model validator names a key by starting its
    message with it: ValueError("range_max: must be greater than range_min").
    """
    problems: dict[str, list[dict[str, Any]]] = {}
    for err in exc.errors():
        if data is _NO_DATA:
            loc = [str(p) for p in err["loc"] if not str(p).startswith("function-")]
        else:
            loc = _user_path(err["loc"], data, err["type"] == "missing")
        problems.setdefault(".".join(loc), []).append(err)
    path, errs = next(iter(problems.items()))
    keys = path.split(".") if path else []
    first = errs[0]
    kind = first["type"]
    msg = first["msg"].removeprefix("Value error, ")
    if kind == "extra_forbidden":
        msg = _unknown_key(model, keys, data)
    elif kind == "missing":
        msg = "required key is missing"
    elif kind in _MAPPING_TYPES:
        msg = "expected a mapping of keys" + _got(first.get("input"))
    elif kind == "union_tag_invalid":
        ctx = first["ctx"]
        disc = ctx["discriminator"].strip("'")
        keys.append(disc)
        msg = f"unknown {disc} {ctx['tag']!r}; expected one of {ctx['expected_tags']}"
    elif kind == "union_tag_not_found":
        if isinstance(first.get("input"), dict):
            keys.append(first["ctx"]["discriminator"].strip("'"))
            msg = "required key is missing"
        else:
            msg = "expected a mapping of keys" + _got(first.get("input"))
    elif kind == "value_error":
        named = _KEY_IN_MESSAGE.match(msg)
        if named:
            keys += named.group(1).split(".")
            msg = named.group(2)
    else:
        if len(errs) > 1:  # one value against each member of a union: what would have done
            wants = [e["msg"].removeprefix("Input should be ") for e in errs]
            msg = "Input should be " + ", ".join(wants[:-1]) + " or " + wants[-1]
        if "input" in first:
            msg += _got(first["input"])
    key = ".".join(filter(None, [prefix, *keys])) or "(top level)"
    more = f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""
    return _one_line(f"{key}: {msg}{more}")


def validate(model: type[BaseModel], data: Any, path: Path | str, prefix: str = "") -> Any:
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"{path}: {describe(exc, prefix, model=model, data=data)}") from None


# -- the rig -------------------------------------------------------------------------------
class RigConfig(Strict):
    """A rig: its bus, its devices, and (for a simulated rig) what stands behind the devices."""

    extends: str | None = Field(
        default=None,
        description="a rig file (relative to this one) whose keys this file overrides; "
        "a key set to null removes the base's",
    )
    name: str = Field(description="rig name, recorded in logs and summaries")
    description: str = Field(default="", description="free text")
    bus: BusConfig = Field(default_factory=BusConfig, description="the CAN bus the bench opens")
    devices: DevicesConfig = Field(description="valve amplifier, transducers, SYNC")
    max_rate_hz: float = Field(default=10000.0, gt=0, description="fastest control rate allowed")
    safety: SafetyConfig = Field(
        default_factory=SafetyConfig, description="limits and their actions (warn/hold/stop)"
    )
    realtime: RealtimeConfig = Field(
        default_factory=RealtimeConfig,
        description="real-time hygiene of the bench PC for realtime runs (priority, CPUs, "
        "memory locking); what the OS granted is in the log and the summary",
    )
    model: PlantConfig | None = Field(
        default=None,
        description="the nominal actuator model the model-based controllers use; on a "
        "simulated rig it defaults to simulation.plant (without plant_scale)",
    )
    simulation: dict[str, Any] | None = Field(
        default=None,
        description="plant and sensor models (sim_target.config.SimulationConfig); "
        "absent for a real rig",
    )

    @model_validator(mode="after")
    def _limits_fit_the_sensors(self) -> RigConfig:
        """Every configured limit reads a sensor the rig has, and lies inside that sensor's
        range: a transducer clips at its ADC rail, so a limit at or beyond the rail could
        never be passed (it would never fire)."""
        safety, present = self.safety, self.devices.sensors.present()
        for key, _, inputs in RULE_SENSORS:
            if getattr(safety, key) is None:
                continue
            for name in inputs:
                if name not in present:
                    raise ValueError(
                        f"safety.{key}: the limit reads {name}, which devices.sensors does not "
                        "have (add the sensor, or remove the limit)"
                    )
        s = safety.stroke
        if s is not None:
            lvdt = present["lvdt"]
            for bound, value in (("min_m", s.min_m), ("max_m", s.max_m)):
                if not lvdt.range_min < value < lvdt.range_max:
                    raise ValueError(
                        f"safety.stroke.{bound}: {value:g} m is not inside the LVDT's range "
                        f"({lvdt.range_min:g}, {lvdt.range_max:g}) m (devices.sensors.lvdt): "
                        "the reading clips at its rail, so the soft limit could never be passed"
                    )
        checks = []  # (key, threshold, sensor, the side of its range the threshold faces)
        if safety.pressure_max_pa is not None:
            checks += [
                ("pressure_max_pa.max", safety.pressure_max_pa.max, n, "max")
                for n in ("pressure_a", "pressure_b")
            ]
        if safety.supply_min_pa is not None:
            checks.append(("supply_min_pa.max", safety.supply_min_pa.max, "pressure_supply", "min"))
        if safety.force_max_n is not None:
            lim = safety.force_max_n.max
            checks += [
                ("force_max_n.max", lim, "load_cell", "max"),
                ("force_max_n.max", -lim, "load_cell", "min"),
            ]
        for key, value, name, side in checks:
            sc = present[name]
            if not sc.range_min < value < sc.range_max:
                raise ValueError(
                    f"safety.{key}: {abs(value):g} is not inside {name}'s range "
                    f"({sc.range_min:g}, {sc.range_max:g}) (devices.sensors.{name}): the "
                    f"transducer clips at its range_{side}, so the limit could never fire"
                )
        return self


@dataclass(frozen=True)
class Rig:
    """A loaded rig; `simulation` is validated only for a simulated rig, so a real rig's run
    never imports sim_target."""

    config: RigConfig
    path: Path
    simulation: Any | None  # sim_target.config.SimulationConfig

    @property
    def simulated(self) -> bool:
        return self.simulation is not None

    @property
    def model(self) -> PlantParams | None:
        """The nominal model for controllers: `model`, else the simulated plant's nominal
        parameters; None for a real rig that gives none."""
        if self.config.model is not None:
            return self.config.model.params()
        if self.simulation is not None:
            return self.simulation.plant.params()
        return None


RK4_STABLE = 2.5  # |lambda h| limit with margin (classical RK4: 2.78 real, 2.83 imaginary)


def _check_simulation(sim: Any, path: Path, soft_stroke: Any = None) -> None:
    """What the simulated target would refuse when the run starts, refused at load instead."""
    from sim_target.config import build_load

    plant = sim.plant
    try:
        plant.params()
    except ValueError as exc:
        raise ConfigError(f"{path}: simulation.plant: {_one_line(exc)}") from None
    if not plant.stroke_min_m <= sim.initial_position_m <= plant.stroke_max_m:
        raise ConfigError(
            f"{path}: simulation.initial_position_m: {sim.initial_position_m} is outside the "
            f"stroke [{plant.stroke_min_m}, {plant.stroke_max_m}]"
        )
    stroke = soft_stroke
    if stroke is not None:
        for bound, value, end in (
            ("min_m", stroke.min_m, plant.stroke_min_m),
            ("max_m", stroke.max_m, plant.stroke_max_m),
        ):
            if not plant.stroke_min_m < value < plant.stroke_max_m:
                raise ConfigError(
                    f"{path}: safety.stroke.{bound}: {value:g} m is not inside the simulated "
                    f"plant's end stops ({plant.stroke_min_m:g}, {plant.stroke_max_m:g}) m "
                    f"(simulation.plant.stroke_{bound}): the piston stops at {end:g} m, so "
                    "the soft limit could never be passed"
                )
        if not stroke.min_m <= sim.initial_position_m <= stroke.max_m:
            raise ConfigError(
                f"{path}: simulation.initial_position_m: {sim.initial_position_m:g} m is outside "
                f"the soft stroke limits safety.stroke [{stroke.min_m:g}, {stroke.max_m:g}] m: "
                "the pre-flight would refuse to arm the valve"
            )
    rate = sim.fastest_rate()
    if rate * sim.max_step_s > RK4_STABLE:
        raise ConfigError(
            f"{path}: simulation.max_step_s: {sim.max_step_s:g} s is too long for RK4 on this "
            f"plant (fastest mode {rate:.0f} 1/s); use at most {RK4_STABLE / rate:.3g} s"
        )
    try:
        build_load(sim.load)
    except ValueError as exc:
        raise ConfigError(f"{path}: simulation.load: {_one_line(exc)}") from None


def _overlay(base: dict[str, Any], top: dict[str, Any]) -> dict[str, Any]:
    """`top` over `base`, mapping by mapping; a None in `top` removes the key."""
    out = dict(base)
    for key, value in top.items():
        if value is None:
            out.pop(key, None)
        elif isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = _overlay(out[key], value)
        else:
            out[key] = value
    return out


def read_rig_yaml(path: Path, _chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """A rig file's mapping with its `extends` chain resolved."""
    data = read_yaml(path)
    base = data.get("extends")
    if base is None:
        return data
    if not isinstance(base, str):
        raise ConfigError(f"{path}: extends: expected a file name, got {_got(base)}")
    base_path = Path(os.path.normpath(path.parent / base))
    if base_path.resolve() in {p.resolve() for p in (*_chain, path)}:
        raise ConfigError(f"{path}: extends: {base_path} extends itself (a cycle)")
    if not base_path.exists():
        raise ConfigError(f"{path}: extends: {base_path}: file not found")
    merged = _overlay(read_rig_yaml(base_path, (*_chain, path)), data)
    merged["extends"] = str(base_path)
    return merged


def load_rig(path: Path | str) -> Rig:
    path = Path(path)
    cfg: RigConfig = validate(RigConfig, read_rig_yaml(path), path)
    from can.interfaces import VALID_INTERFACES

    if cfg.bus.interface not in VALID_INTERFACES:
        raise ConfigError(
            f"{path}: bus.interface: unknown python-can interface {cfg.bus.interface!r}; "
            f"known: {', '.join(sorted(VALID_INTERFACES))}"
        )
    sim = None
    if cfg.simulation is not None:
        from sim_target.config import SimulationConfig

        sim = validate(SimulationConfig, cfg.simulation, path, "simulation")
        sensor_fields = set(type(cfg.devices.sensors).model_fields)
        for name in sim.noise.model_fields_set & sensor_fields:
            if getattr(cfg.devices.sensors, name) is None and getattr(sim.noise, name) > 0:
                raise ConfigError(f"{path}: simulation.noise.{name}: no such sensor in devices")
        _check_simulation(sim, path, cfg.safety.stroke)
    elif cfg.bus.interface in ("ehs_loopback", "virtual"):
        raise ConfigError(
            f"{path}: bus.interface: '{cfg.bus.interface}' is an in-process bus, but the rig has "
            "no `simulation` block, so nothing would answer"
        )
    return Rig(cfg, path, sim)


# -- the experiment ------------------------------------------------------------------------
class ControllerChoice(Strict):
    """Which controller runs, and its gains (see `ehs-bench controllers`)."""

    name: str = Field(default="pi_ff", description="a name from `ehs-bench controllers`")
    gains: dict[str, Any] = Field(
        default_factory=dict, description="the controller's gains; omitted ones take defaults"
    )


class LogConfig(Strict):
    """Where and how the run's MCAP log is written."""

    dir: str = Field(default="logs", description="run output folder, relative to the cwd")
    frames: bool = Field(default=True, description="record every CAN frame on /can/frames")
    chunk_kib: int = Field(default=1024, ge=16, description="MCAP chunk size [KiB]")
    compression: Literal["zstd", "lz4", "none"] = Field(
        default="zstd", description="chunk compression"
    )


class ExperimentConfig(Strict):
    """One run: which rig, which controller and gains, which reference, how long, how fast."""

    name: str | None = Field(
        default=None,
        pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$",
        description="names the log file; letters, digits, _ . - (default: the file's stem)",
    )
    description: str = Field(default="", description="free text, recorded in the log")
    rig: str = Field(description="rig YAML, relative to this file")
    controller: ControllerChoice = Field(
        default_factory=ControllerChoice, description="controller name and gains"
    )
    reference: ReferenceConfig = Field(description="the position setpoint; `kind` selects it")
    duration_s: float = Field(gt=0, allow_inf_nan=False, description="run length [s]")
    rate_hz: float = Field(
        default=1000.0, gt=0, allow_inf_nan=False, description="control rate [Hz]"
    )
    mode: Literal["auto", "lockstep", "realtime"] = Field(
        default="auto", description="auto: lockstep on a simulated rig, realtime on hardware"
    )
    seed: int = Field(default=0, ge=0, description="seeds the simulated sensor noise")
    log: LogConfig = Field(default_factory=LogConfig, description="MCAP log options")
    faults: list[dict[str, Any]] = Field(
        default_factory=list,
        description="faults to inject into the simulated rig, each {kind, at_s, ...} "
        "(see `Fault injection`); needs a simulated rig",
    )

    @model_validator(mode="after")
    def _whole_cycles(self) -> ExperimentConfig:
        n = self.duration_s * self.rate_hz
        if not math.isclose(n, round(n), rel_tol=0, abs_tol=1e-6) or round(n) < 1:
            raise ValueError(
                f"duration_s: {self.duration_s:g} s at rate_hz {self.rate_hz:g} Hz is {n:g} "
                "cycles; expected a whole number of cycles, at least one"
            )
        return self

    @property
    def n_cycles(self) -> int:
        return round(self.duration_s * self.rate_hz)


def load_experiment(path: Path | str) -> tuple[ExperimentConfig, Path]:
    """The experiment and the resolved path of its rig file."""
    path = Path(path)
    exp: ExperimentConfig = validate(ExperimentConfig, read_yaml(path), path)
    return exp, Path(os.path.normpath(path.parent / exp.rig))

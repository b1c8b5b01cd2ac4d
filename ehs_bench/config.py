"""Loading the rig and experiment YAML into typed, validated config; errors name file and key."""

from __future__ import annotations

import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import yaml
from pydantic import BaseModel, Field, ValidationError, model_validator

from drivers.config import BusConfig, DevicesConfig
from ehs_bench.references import ReferenceConfig
from ehs_bench.schema import Strict


class ConfigError(Exception):
    """A config problem, already phrased for the user as 'FILE: KEY: what was expected'."""


# -- YAML: floats as YAML 1.2 reads them (PyYAML would read 2.1e7 as a string), no duplicates --
class _Loader(yaml.SafeLoader):
    pass


_Loader.yaml_implicit_resolvers = {
    k: [r for r in v if r[0] != "tag:yaml.org,2002:float"]
    for k, v in yaml.SafeLoader.yaml_implicit_resolvers.items()
}
_Loader.add_implicit_resolver(
    "tag:yaml.org,2002:float",
    re.compile(
        r"""^(?:[-+]?(?:[0-9][0-9_]*)\.[0-9_]*(?:[eE][-+]?[0-9]+)?
        |[-+]?(?:[0-9][0-9_]*)(?:[eE][-+]?[0-9]+)
        |\.[0-9_]+(?:[eE][-+]?[0-9]+)?
        |[-+]?\.(?:inf|Inf|INF)
        |\.(?:nan|NaN|NAN))$""",
        re.X,
    ),
    list("-+0123456789."),
)


def _no_duplicates(loader: _Loader, node: yaml.MappingNode, deep: bool = False) -> dict:
    seen: set[Any] = set()
    for key_node, _ in node.value:
        key = loader.construct_object(key_node, deep=deep)
        if key in seen:
            raise yaml.constructor.ConstructorError(
                None, None, f"duplicate key {key!r}", key_node.start_mark
            )
        seen.add(key)
    return loader.construct_mapping(node, deep=deep)


_Loader.add_constructor(yaml.resolver.BaseResolver.DEFAULT_MAPPING_TAG, _no_duplicates)


def read_yaml(path: Path) -> dict[str, Any]:
    """A YAML file's top-level mapping, or a ConfigError naming the file."""
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ConfigError(f"{path}: file not found") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc.strerror}") from None
    try:
        data = yaml.load(text, Loader=_Loader)  # noqa: S506 - a SafeLoader subclass
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f"line {mark.line + 1}: " if mark is not None else ""
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(f"{path}: {where}invalid YAML: {problem}") from None
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of keys at the top level")
    return data


def describe(exc: ValidationError, prefix: str = "") -> str:
    """The first pydantic error as 'key.path: message', with a count of the others."""
    errors = exc.errors()
    first = errors[0]
    loc = [str(p) for p in first["loc"] if not str(p).startswith("function-")]
    # discriminated unions put the tag in the path; it is noise for the user
    loc = [p for p in loc if p not in {"constant", "schedule", "sine", "step", "near_rectangular"}]
    key = ".".join(filter(None, [prefix, *loc])) or "(top level)"
    msg = first["msg"].removeprefix("Value error, ")
    if first["type"] == "extra_forbidden":
        msg = "unknown key"
    elif first["type"] == "missing":
        msg = "required key is missing"
    elif "input" in first and first["type"] not in ("value_error",):
        msg += f" (got {first['input']!r})"
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    return f"{key}: {msg}{more}"


def validate(model: type[BaseModel], data: Any, path: Path | str, prefix: str = "") -> Any:
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(f"{path}: {describe(exc, prefix)}") from None


# -- the rig -------------------------------------------------------------------------------
class RigConfig(Strict):
    """A rig: its bus, its devices, and (for a simulated rig) what stands behind the devices."""

    name: str = Field(description="rig name, recorded in logs and summaries")
    description: str = ""
    bus: BusConfig = Field(default_factory=BusConfig)
    devices: DevicesConfig
    max_rate_hz: float = Field(default=10000.0, gt=0, description="fastest control rate allowed")
    simulation: dict[str, Any] | None = Field(
        default=None,
        description="plant and sensor models (sim_target.config.SimulationConfig); "
        "absent for a real rig",
    )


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


def load_rig(path: Path | str) -> Rig:
    path = Path(path)
    cfg: RigConfig = validate(RigConfig, read_yaml(path), path)
    sim = None
    if cfg.simulation is not None:
        from sim_target.config import SimulationConfig

        sim = validate(SimulationConfig, cfg.simulation, path, "simulation")
        for name in sim.noise.model_fields_set:
            if getattr(cfg.devices.sensors, name) is None and getattr(sim.noise, name) > 0:
                raise ConfigError(f"{path}: simulation.noise.{name}: no such sensor in devices")
    elif cfg.bus.interface in ("ehs_loopback", "virtual"):
        raise ConfigError(
            f"{path}: bus.interface: '{cfg.bus.interface}' is an in-process bus, but the rig has "
            "no `simulation` block, so nothing would answer"
        )
    return Rig(cfg, path, sim)


# -- the experiment ------------------------------------------------------------------------
class ControllerChoice(Strict):
    name: str = Field(default="pi_ff", description="a name from `ehs-bench controllers`")
    gains: dict[str, Any] = Field(
        default_factory=dict, description="the controller's gains; omitted ones take defaults"
    )


class LogConfig(Strict):
    dir: str = Field(default="logs", description="run output folder, relative to the cwd")
    frames: bool = Field(default=True, description="record every CAN frame on /can/frames")
    chunk_kib: int = Field(default=1024, ge=16, description="MCAP chunk size [KiB]")
    compression: Literal["zstd", "lz4", "none"] = "zstd"


class ExperimentConfig(Strict):
    """One run: which rig, which controller and gains, which reference, how long, how fast."""

    name: str | None = Field(default=None, description="defaults to the file's stem")
    description: str = ""
    rig: str = Field(description="rig YAML, relative to this file")
    controller: ControllerChoice = Field(default_factory=ControllerChoice)
    reference: ReferenceConfig
    duration_s: float = Field(gt=0, description="run length [s]")
    rate_hz: float = Field(default=1000.0, gt=0, description="control rate [Hz]")
    mode: Literal["auto", "lockstep", "realtime"] = Field(
        default="auto", description="auto: lockstep on a simulated rig, realtime on hardware"
    )
    seed: int = Field(default=0, ge=0, description="seeds the simulated sensor noise")
    log: LogConfig = Field(default_factory=LogConfig)

    @model_validator(mode="after")
    def _whole_cycles(self) -> ExperimentConfig:
        n = self.duration_s * self.rate_hz
        if not math.isclose(n, round(n), rel_tol=0, abs_tol=1e-6):
            raise ValueError("duration_s x rate_hz must be a whole number of cycles")
        return self

    @property
    def n_cycles(self) -> int:
        return round(self.duration_s * self.rate_hz)


def load_experiment(path: Path | str) -> tuple[ExperimentConfig, Path]:
    """The experiment and the resolved path of its rig file."""
    path = Path(path)
    exp: ExperimentConfig = validate(ExperimentConfig, read_yaml(path), path)
    return exp, (path.parent / exp.rig)

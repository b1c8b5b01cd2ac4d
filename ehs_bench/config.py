"""Loading the rig and experiment YAML into typed, validated config; errors name file and key."""

from __future__ import annotations

import importlib.resources
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, model_validator

from drivers.config import BusConfig, DevicesConfig
from drivers.ethercat import map_slaves
from drivers.mapping import DescriptionError
from drivers.schema import Strict
from ehs_bench.core.loading import ConfigError, got, one_line, read_yaml, validate
from ehs_bench.core.model import PlantConfig, PlantParams
from ehs_bench.references import FileConfig, ReferenceConfig
from ehs_bench.rt import RealtimeConfig
from ehs_bench.safety import RULE_SENSORS, SafetyConfig, StrokeLimit
from sim_target.config import SimulationConfig, build_load
from sim_target.faults import FaultSpec


def presets_dir() -> Path:
    """The shipped presets: the package ehs_bench.presets of an installed wheel (or of an
    editable install: configs/ itself), else configs/ beside a checkout on sys.path."""
    try:
        return Path(str(importlib.resources.files("ehs_bench.presets")))
    except ModuleNotFoundError:
        return Path(__file__).resolve().parents[1] / "configs"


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
    bus: BusConfig = Field(
        default_factory=BusConfig,
        description="the link the bench opens: a CAN bus or an EtherCAT segment",
    )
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
    simulation: SimulationConfig | None = Field(
        default=None,
        description="plant and sensor models (see `simulation` below); absent for a real rig",
    )

    @model_validator(mode="after")
    def _segment_beside_the_bench(self) -> RigConfig:
        """A simulated segment's interface: an EtherCAT rig's, and not the bench's own."""
        ifname = self.simulation.segment_ifname if self.simulation is not None else None
        if ifname is None:
            return self
        if not self.bus.is_ethercat:
            raise ValueError(
                f"simulation.segment_ifname: only for an ethercat bus (this bus is "
                f"{self.bus.interface}); a CAN rig's twins are served on its bus"
            )
        if ifname == self.bus.ifname:
            raise ValueError(
                f"simulation.segment_ifname: {ifname} is bus.ifname, the bench's side; the "
                "segment answers on the other end of the veth pair"
            )
        return self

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
        scales = {n: d.scale for n, d in self.devices.descriptions().items() if d.scale}
        s = safety.stroke
        if s is not None:
            lvdt = scales["lvdt"]
            for bound, value in (("min_m", s.min_m), ("max_m", s.max_m)):
                if not lvdt.lo < value < lvdt.hi:
                    raise ValueError(
                        f"safety.stroke.{bound}: {value:g} m is not inside the LVDT's range "
                        f"({lvdt.lo:g}, {lvdt.hi:g}) m (devices.sensors.lvdt): "
                        "the reading clips at its rail, so the soft limit could never be passed"
                    )
        checks = []  # (key, threshold, sensor, the side of its range the threshold faces)
        if safety.pressure_max_pa is not None:
            checks += [
                ("pressure_max_pa.max", safety.pressure_max_pa.max, n, "max")
                for n in ("pressure_a", "pressure_b")
            ]
        if safety.supply_min_pa is not None:
            checks.append(("supply_min_pa.min", safety.supply_min_pa.min, "pressure_supply", "min"))
        if safety.force_max_n is not None:
            lim = safety.force_max_n.max
            checks += [
                ("force_max_n.max", lim, "load_cell", "max"),
                ("force_max_n.max", -lim, "load_cell", "min"),
            ]
        for key, value, name, side in checks:
            sc = scales[name]
            if not sc.lo < value < sc.hi:
                raise ValueError(
                    f"safety.{key}: {abs(value):g} is not inside {name}'s range "
                    f"({sc.lo:g}, {sc.hi:g}) (devices.sensors.{name}): the "
                    f"transducer clips at its range_{side}, so the limit could never fire"
                )
        return self


@dataclass(frozen=True)
class Rig:
    """A loaded rig: its validated file, where it came from, and (simulated) its plant."""

    config: RigConfig
    path: Path

    @property
    def simulation(self) -> SimulationConfig | None:
        return self.config.simulation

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


RK4_STABLE = 2.5  # |lambda h| limit with margin (classical RK4: 2.78 real, 2.83 imaginary;
# ETDRK4 on the modes it treats explicitly, see SimulationConfig.step_limit_rate)


def _check_simulation(
    sim: SimulationConfig, path: Path | str, soft_stroke: StrokeLimit | None
) -> None:
    """What the simulated target would refuse when the run starts, refused at load instead."""
    plant = sim.plant
    try:
        plant.params()
    except ValueError as exc:
        raise ConfigError(f"{path}: simulation.plant: {one_line(str(exc))}") from None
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
    rate = sim.step_limit_rate()
    if rate * sim.max_step_s > RK4_STABLE:
        raise ConfigError(
            f"{path}: simulation.max_step_s: {sim.max_step_s:g} s is too long for "
            f"simulation.integrator {sim.integrator} on this plant (fastest mode it steps "
            f"explicitly {rate:.0f} 1/s); use at most {RK4_STABLE / rate:.3g} s"
        )
    try:
        build_load(sim.load)
    except ValueError as exc:
        raise ConfigError(f"{path}: simulation.load: {one_line(str(exc))}") from None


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


def _locate_descriptions(data: dict[str, Any], path: Path) -> None:
    """Each device's `eds` (and each EtherCAT slave's `esi`) as the file beside the rig file
    that names it, when there is one (else it stays a name: a shipped description, or an error
    naming it on validation)."""
    devices = data.get("devices")
    entries: list[Any] = []
    if isinstance(devices, dict):
        sensors = devices.get("sensors")
        entries = [devices.get("valve"), *(sensors.values() if isinstance(sensors, dict) else ())]
    bus = data.get("bus")
    slaves = bus.get("slaves") if isinstance(bus, dict) else None
    located = [(e, "eds") for e in entries]
    if isinstance(slaves, list):
        located += [(e, "esi") for e in slaves]
    for entry, key in located:
        if isinstance(entry, dict) and isinstance(entry.get(key), str):
            beside = path.parent / entry[key]
            if beside.is_file():
                entry[key] = str(beside.resolve())


def read_rig_yaml(path: Path, _chain: tuple[Path, ...] = ()) -> dict[str, Any]:
    """A rig file's mapping with its `extends` chain resolved."""
    data = read_yaml(path)
    _locate_descriptions(data, path)
    base = data.get("extends")
    if base is None:
        return data
    if not isinstance(base, str):
        raise ConfigError(f"{path}: extends: expected a file name, got {got(base)}")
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
    return rig_from_data(read_rig_yaml(path), path)


def rig_from_data(data: dict[str, Any], path: Path, where: str | None = None) -> Rig:
    """A rig from its mapping (`extends` resolved), validated and checked as `load_rig` does;
    messages start with `where` (default: the file)."""
    where = str(path) if where is None else where
    cfg: RigConfig = validate(RigConfig, data, where)
    return checked_rig(cfg, path, where)


def checked_rig(cfg: RigConfig, path: Path, where: str) -> Rig:
    """A validated rig file's checks across its blocks (the simulated plant against the
    sensors and the soft stroke, the integrator's step), messages starting with `where`."""
    if cfg.bus.slaves is not None:  # an EtherCAT segment's slaves carry the rig's devices
        try:
            map_slaves(cfg.bus.slaves, cfg.devices)
        except DescriptionError as exc:
            raise ConfigError(f"{where}: {exc}") from None
    sim = cfg.simulation
    if sim is not None:
        sensor_fields = set(type(cfg.devices.sensors).model_fields)
        for name in sim.noise.model_fields_set & sensor_fields:
            if getattr(cfg.devices.sensors, name) is None and getattr(sim.noise, name) > 0:
                raise ConfigError(f"{where}: simulation.noise.{name}: no such sensor in devices")
        _check_simulation(sim, where, cfg.safety.stroke)
    elif cfg.bus.interface in ("ehs_loopback", "virtual"):
        raise ConfigError(
            f"{where}: bus.interface: '{cfg.bus.interface}' is an in-process bus, but the rig has "
            "no `simulation` block, so nothing would answer"
        )
    return Rig(cfg, path)


# -- the experiment ------------------------------------------------------------------------
CYCLE_TOLERANCE = 1e-6  # how far from a whole number of cycles a run's length may be


def cycle_count(duration_s: float, rate_hz: float) -> int | None:
    """The cycles in `duration_s` at `rate_hz` if a whole number (within CYCLE_TOLERANCE), at
    least one; else None. The one rule a run's length obeys (a run is whole periods): the
    experiment file, `run`/`check`/`sweep`'s flags (`bench.whole_cycles`) and `reproduce`'s
    rates are checked with it, each naming its own source in the message."""
    n = duration_s * rate_hz
    whole = round(n)
    return whole if abs(n - whole) <= CYCLE_TOLERANCE and whole >= 1 else None


class ControllerChoice(Strict):
    """Which controller runs, and its gains (see `ehs-bench controllers`)."""

    name: str = Field(default="pi_ff", description="a name from `ehs-bench controllers`")
    gains: dict[str, Any] = Field(
        default_factory=dict, description="the controller's gains; omitted ones take defaults"
    )


class LogConfig(Strict):
    """Where and how the run's MCAP log is written."""

    dir: str = Field(default="logs", description="run output folder, relative to the cwd")
    frames: Literal["all", "none", "around_trips"] = Field(
        default="all",
        description="the link's frames (CAN: /can/frames; EtherCAT: its process-data exchanges "
        "on /ethercat/frames): every one, none, or around_trips: the last "
        "`frames_window_s` of frames kept in memory and written when a safety rule fires (a trip "
        "or a warning), with the frames of the window after it (true/false: all/none)",
    )
    frames_window_s: float = Field(
        default=5.0,
        gt=0,
        le=60,
        description="around_trips: seconds of frames kept before a rule fires and written after",
    )
    cycle_every: int = Field(
        default=1,
        ge=1,
        description="keep every Nth cycle on /bench/cycle and /bench/timing (1: every cycle; "
        "the run's summary is still computed from every cycle)",
    )
    chunk_kib: int = Field(default=1024, ge=16, description="MCAP chunk size [KiB]")
    compression: Literal["zstd", "lz4", "none"] = Field(
        default="zstd", description="chunk compression"
    )
    compression_level: int = Field(
        default=0,
        ge=0,
        le=19,
        description="the compressor's level (zstd's, or lz4's): 0 its default (zstd: 3); for "
        "zstd 1 the fastest (the writer's time is mostly compression), higher a little smaller "
        "and much slower",
    )

    @model_validator(mode="before")
    @classmethod
    def _frames_bool(cls, data: Any) -> Any:
        """`frames: true/false` (the key's first form) still means all/none."""
        if isinstance(data, dict) and isinstance(data.get("frames"), bool):
            data = {**data, "frames": "all" if data["frames"] else "none"}
        return data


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
    faults: list[FaultSpec] = Field(
        default_factory=list,
        description="faults to inject into the simulated rig, each {kind, at_s, ...} "
        "(see `Fault injection`); needs a simulated rig",
    )

    @model_validator(mode="after")
    def _whole_cycles(self) -> ExperimentConfig:
        if cycle_count(self.duration_s, self.rate_hz) is None:
            n = self.duration_s * self.rate_hz
            raise ValueError(
                f"duration_s: {self.duration_s:g} s at rate_hz {self.rate_hz:g} Hz is {n:g} "
                "cycles; expected a whole number of cycles, at least one"
            )
        return self

    @property
    def n_cycles(self) -> int:
        return round(self.duration_s * self.rate_hz)


def load_experiment(path: Path | str) -> tuple[ExperimentConfig, Path]:
    """The experiment and the resolved path of its rig file. A file reference's path is made
    absolute (it is relative to the experiment file), so the run's record, a rerun from its
    log and a study's points find the same file from anywhere."""
    path = Path(path)
    exp: ExperimentConfig = validate(ExperimentConfig, read_yaml(path), path)
    ref = exp.reference
    if isinstance(ref, FileConfig):
        where = os.path.abspath(os.path.join(path.parent, os.path.expanduser(ref.path)))
        exp = exp.model_copy(update={"reference": ref.model_copy(update={"path": where})})
    return exp, Path(os.path.normpath(path.parent / exp.rig))

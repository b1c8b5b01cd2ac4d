"""Fault injection for the simulated rig: transducer, bus, valve and plant faults on a schedule.

A pure-ish block: explicit state, no wall clock, every random draw from a numpy Generator
seeded from the run's seed (one stream per fault), so two lockstep runs with the same config
and seed inject the same faults into the same frames. The SimTarget calls a few hooks:

- `begin(t)` at each SYNC, after the plant has advanced to t: the faults that started or ended
  at this SYNC, as events for the log;
- `load(base)` once: the load wrapped with the `load_step` forces (exact in time inside RK4);
- `plant_params(t, base, x)` before each period and before sampling: the plant's parameters
  with `supply_loss` (Ps) and `end_stop_contact` (a stroke limit moved to the obstacle); the
  same object while nothing changes, so the target rebuilds its Plant only on a change;
- `plant_input(t, u_ma, x, params)` before each period: `stuck_spool` (the current and state
  that hold the spool where it stuck);
- `valve(t, twin)`: `valve_fault` (calls the amplifier twin's `inject_fault(code, reason)`);
- `sensor_value(name, t, value)` on the true value before the twin adds noise and quantises:
  `spike`, `noise_burst`;
- `sensor_frame(name, t, frame)` on the twin's encoded TPDO: `sensor_dropout`,
  `frozen_sensor`, `broken_wire`;
- `outgoing(t, frames, stamp)` on the target's answer to the SYNC at t, and `transmit(t,
  frame)` on a frame it sends at another moment (boot-up, heartbeat, EMCY): `corrupted_frame`,
  `frame_loss`, `frame_delay`, `bus_silence`.

Timing: a fault is active while at_s <= t < at_s + duration_s (to within 1 ns), evaluated at
the SYNC times t = k / rate_hz; plant faults act over the periods that start inside that
window (zero-order hold, as the valve current), a `load_step` at the RK4 substeps' own times.
"""

from __future__ import annotations

import math
import typing
from collections.abc import Sequence
from dataclasses import replace
from typing import Annotated, Any, Literal

import can
import numpy as np
from pydantic import Field, TypeAdapter, ValidationError

from drivers.config import DevicesConfig
from drivers.protocol import SENSOR_PDO, VALVE_STATUS_PDO, SensorStatus
from drivers.scaling import LinearScale
from drivers.schema import Strict
from ehs_bench.core.loading import ConfigError, describe
from ehs_bench.core.model import PlantParams
from ehs_bench.core.values import read_value
from sim_target.plant import LoadForce, State

__all__ = [
    "FAULT_KINDS",
    "FAULT_MODELS",
    "SENSOR_NAMES",
    "FaultSpec",
    "FaultsConfig",
    "FaultInjector",
    "check_faults",
    "parse_faults",
    "parse_inject",
    "validate_faults",
]

SensorName = Literal["lvdt", "pressure_a", "pressure_b", "pressure_supply", "load_cell"]
DeviceName = Literal["lvdt", "pressure_a", "pressure_b", "pressure_supply", "load_cell", "valve"]
SENSOR_NAMES: tuple[str, ...] = typing.get_args(SensorName)

EPS_S = 1e-9  # time comparisons: t = k / rate is exact only to rounding
SPIKE_DEFAULT_FRACTION = 0.1  # of the sensor's range, when `amplitude` is null
NOISE_DEFAULT_FRACTION = 0.01  # of the sensor's range, when `std` is null
_EMCY_BASE, _HEARTBEAT_BASE = 0x080, 0x700  # CiA 301 predefined connection set: + node id
_SEED_TAG = 0xFA17  # spawn-key tag: fault streams never coincide with the twins' noise streams


# -- the config models ---------------------------------------------------------------------
class _Fault(Strict):
    kind: str
    at_s: float = Field(
        ge=0,
        description="start time in the run's time t = cycle / rate_hz [s]; after the run's "
        "last cycle it is refused (the fault would never happen)",
    )


class _LastingFault(_Fault):
    duration_s: float | None = Field(
        default=None,
        gt=0,
        description="how long it lasts [s]; null (or longer than the rest of the run): until "
        "the run ends",
    )


class SensorDropoutFault(_LastingFault):
    """A transducer's TPDO stops (a connector or its supply lost); its counter keeps counting."""

    kind: Literal["sensor_dropout"] = Field(description="selects a sensor dropout")
    sensor: SensorName = Field(description="the transducer whose frames stop")


class FrozenSensorFault(_LastingFault):
    """Frames keep coming with the last value before the fault (and, by default, its counter)."""

    kind: Literal["frozen_sensor"] = Field(description="selects a frozen sensor")
    sensor: SensorName = Field(description="the transducer that freezes")
    freeze_counter: bool = Field(
        default=True,
        description="the rolling counter freezes too (a hung firmware); false: it keeps "
        "counting (a stuck ADC)",
    )


class SpikeFault(_Fault):
    """One sample offset by `amplitude`: the first at or after at_s (before ADC quantisation)."""

    kind: Literal["spike"] = Field(description="selects a one-sample spike")
    sensor: SensorName = Field(description="the transducer whose sample spikes")
    amplitude: float | None = Field(
        default=None,
        description="offset added to the true value, in the sensor's SI unit (m, Pa or N); "
        "null: 10 % of the sensor's range",
    )


class NoiseBurstFault(_LastingFault):
    """Extra white Gaussian noise on a transducer, added to its own, before quantisation."""

    kind: Literal["noise_burst"] = Field(description="selects a noise burst")
    sensor: SensorName = Field(description="the noisy transducer")
    std: float | None = Field(
        default=None,
        ge=0,
        description="standard deviation of the extra noise, in the sensor's SI unit "
        "(m, Pa or N); null: 1 % of the sensor's range",
    )


class BrokenWireFault(_LastingFault):
    """The signal wire is cut: the ADC reads its rail and flags the sample out of range."""

    kind: Literal["broken_wire"] = Field(description="selects a broken signal wire")
    sensor: SensorName = Field(description="the transducer whose wire breaks")
    rail: Literal["low", "high"] = Field(
        default="low",
        description="low: raw 0 with status under range (a pulled-down input, or a 4-20 mA "
        "loop below 3.6 mA, NAMUR NE 43); high: the top count with status over range "
        "(a pulled-up input)",
    )


class FrameLossFault(_LastingFault):
    """Each of the target's frames (or one device's) is lost with probability p."""

    kind: Literal["frame_loss"] = Field(description="selects random frame loss")
    p: float = Field(default=0.1, ge=0, le=1, description="probability that a frame is lost [-]")
    sensor: DeviceName | None = Field(
        default=None, description="only this device's frames (a sensor or valve); null: all"
    )


class FrameDelayFault(_LastingFault):
    """Frames held back and sent `cycles` SYNCs later, ahead of that SYNC's own answers."""

    kind: Literal["frame_delay"] = Field(description="selects delayed frames")
    cycles: int = Field(default=1, ge=1, le=10000, description="delay [SYNC cycles]")
    sensor: DeviceName | None = Field(
        default=None, description="only this device's frames (a sensor or valve); null: all"
    )


class CorruptedFrameFault(_LastingFault):
    """Each process-data frame (TPDO) sent in the window is malformed or has a jumped counter."""

    kind: Literal["corrupted_frame"] = Field(description="selects corrupted frames")
    mode: Literal["length", "counter"] = Field(
        default="length",
        description="length: the frame has the wrong length (`dlc`); counter: its rolling "
        "counter is offset by `jump` (one counter gap at the start, one at the end)",
    )
    sensor: DeviceName | None = Field(
        default=None, description="only this device's frames (a sensor or valve); null: all"
    )
    dlc: int | None = Field(
        default=None,
        ge=0,
        le=8,
        description="length mode: the corrupted frame's length [bytes] (cut, or padded with "
        "zeros); null: one byte short",
    )
    jump: int = Field(
        default=3, ge=1, le=255, description="counter mode: offset on the rolling counter [-]"
    )


class ValveFaultFault(_Fault):
    """The amplifier enters its fault state and sends EMCY (once, latched until it is reset)."""

    kind: Literal["valve_fault"] = Field(description="selects an amplifier fault")
    code: int = Field(
        default=0x2310,
        ge=0,
        le=0xFFFF,
        description="EMCY error code (CiA 301); default 0x2310: continuous over-current at "
        "the output",
    )
    reason: int = Field(
        default=0x01,
        ge=0,
        le=0xFF,
        description="reason code, the EMCY's manufacturer byte 0 (drivers.protocol.FaultReason): "
        "0x01 injected by a test; 0x10..0xFF free for injectors' own causes",
    )


class StuckSpoolFault(_LastingFault):
    """The spool sticks where it is: it no longer follows the torque-motor current."""

    kind: Literal["stuck_spool"] = Field(description="selects a stuck spool")


class SupplyLossFault(_LastingFault):
    """Supply pressure Ps drops to `fraction` over `ramp_s` (plant and supply transducer)."""

    kind: Literal["supply_loss"] = Field(description="selects a loss of supply pressure")
    fraction: float = Field(
        default=0.5, gt=0, le=1, description="Ps after the drop, as a fraction of nominal [-]"
    )
    ramp_s: float = Field(
        default=0.05,
        ge=0,
        description="time of the linear drop, and of the recovery after duration_s [s]; 0: a step",
    )


class BusSilenceFault(_LastingFault):
    """The target sends nothing at all (it still receives setpoints); held frames are lost."""

    kind: Literal["bus_silence"] = Field(description="selects a silent target")


class LoadStepFault(_LastingFault):
    """An extra external load force, added to the configured load FL."""

    kind: Literal["load_step"] = Field(description="selects a load step")
    force_N: float = Field(default=1000.0, description="extra FL [N]; positive opposes extension")


class EndStopContactFault(_LastingFault):
    """An obstacle: a hard stop at position_m, on the side of it away from the piston at at_s."""

    kind: Literal["end_stop_contact"] = Field(description="selects an obstacle in the stroke")
    position_m: float = Field(
        default=0.0,
        description="where the obstacle is, strictly inside the stroke [m]: it becomes the "
        "extended end stop if the piston is at or below it at at_s, else the retracted one",
    )


FAULT_MODELS = (  # one model per kind, in the order of FAULT_KINDS (configdoc: a table each)
    SensorDropoutFault,
    FrozenSensorFault,
    SpikeFault,
    NoiseBurstFault,
    BrokenWireFault,
    FrameLossFault,
    FrameDelayFault,
    CorruptedFrameFault,
    ValveFaultFault,
    StuckSpoolFault,
    SupplyLossFault,
    BusSilenceFault,
    LoadStepFault,
    EndStopContactFault,
)
FAULT_KINDS: tuple[str, ...] = tuple(
    typing.get_args(m.model_fields["kind"].annotation)[0] for m in FAULT_MODELS
)
_MODEL_OF = dict(zip(FAULT_KINDS, FAULT_MODELS, strict=True))

FaultSpec = Annotated[
    SensorDropoutFault
    | FrozenSensorFault
    | SpikeFault
    | NoiseBurstFault
    | BrokenWireFault
    | FrameLossFault
    | FrameDelayFault
    | CorruptedFrameFault
    | ValveFaultFault
    | StuckSpoolFault
    | SupplyLossFault
    | BusSilenceFault
    | LoadStepFault
    | EndStopContactFault,
    Field(discriminator="kind"),
]
"""One fault; `kind` selects it."""

FaultsConfig = list[FaultSpec]
"""The experiment's `faults: [...]`."""

_SPEC = TypeAdapter(FaultSpec)
_SPECS = TypeAdapter(FaultsConfig)


def parse_faults(data: Any) -> list[FaultSpec]:
    """Validate a `faults:` list (pydantic ValidationError on a bad one)."""
    return _SPECS.validate_python(data)


def validate_faults(data: Any, prefix: str = "faults") -> list[FaultSpec]:
    """Validate a `faults:` list; a bad one is a ValueError with one line 'faults.I.KEY:
    message', phrased as the config loader phrases errors (an unknown key gets the known ones
    or a close match), for the caller to prefix with the file: ConfigError(f"{path}: {exc}")."""
    try:
        return _SPECS.validate_python(data)
    except ValidationError as exc:
        loc = exc.errors()[0]["loc"]
        if isinstance(data, list) and loc and isinstance(loc[0], int) and loc[0] < len(data):
            i, item = loc[0], data[loc[0]]
            try:
                _SPEC.validate_python(item)
            except ValidationError as one:
                kind = item.get("kind") if isinstance(item, dict) else None
                model = _MODEL_OF.get(kind) if isinstance(kind, str) else None
                raise ValueError(describe(one, f"{prefix}.{i}", model=model, data=item)) from None
        raise ValueError(describe(exc, prefix, data=data)) from None


# -- the CLI form --------------------------------------------------------------------------
_SHORTHAND = {
    "dropout": "sensor_dropout",
    "frozen": "frozen_sensor",
    "spike": "spike",
    "broken_wire": "broken_wire",
    "noise_burst": "noise_burst",
}
_FORM = "KIND@T_S[:key=value,...], e.g. lvdt_dropout@2.0 or frame_loss@1.5:p=0.2,sensor=lvdt"


def _kinds_hint() -> str:
    return (
        f"kinds: {', '.join(FAULT_KINDS)}; or SENSOR_{{{'|'.join(_SHORTHAND)}}} with SENSOR "
        f"one of {', '.join(SENSOR_NAMES)}"
    )


def parse_inject(text: str) -> FaultSpec:
    """A fault from the CLI form KIND@T_S[:key=value,...].

    KIND is a fault kind, or a shorthand SENSOR_dropout / SENSOR_frozen / SENSOR_spike /
    SENSOR_broken_wire / SENSOR_noise_burst that sets `sensor`; T_S is at_s in seconds. Values
    are read as `--set` reads them (ehs_bench.core.values: YAML 1.2). Errors are ValueError
    with one line that starts with `--inject TEXT:` and names the bad part.
    """
    where = f"--inject {text}"
    head, at, rest = text.strip().partition("@")
    kind_text = head.strip()
    if not at or not kind_text:
        raise ValueError(f"{where}: expected {_FORM}; {_kinds_hint()}")
    data: dict[str, Any] = {}
    if kind_text in _MODEL_OF:
        data["kind"] = kind_text
    else:
        for suffix, kind in _SHORTHAND.items():
            sensor = kind_text.removesuffix(f"_{suffix}")
            if sensor != kind_text and sensor in SENSOR_NAMES:
                data["kind"], data["sensor"] = kind, sensor
                break
        else:
            raise ValueError(f"{where}: unknown fault kind {kind_text!r}; {_kinds_hint()}")
    time_text, colon, params = rest.partition(":")
    try:
        at_s = float(time_text)
    except ValueError:
        raise ValueError(
            f"{where}: start time {time_text.strip()!r} is not a number of seconds; "
            f"expected {_FORM}"
        ) from None
    if not math.isfinite(at_s):
        raise ValueError(f"{where}: start time {time_text.strip()!r} is not finite")
    data["at_s"] = at_s
    if colon:
        for item in params.split(","):
            key, eq, value = item.partition("=")
            key = key.strip()
            if not eq or not key:
                raise ValueError(f"{where}: parameter {item.strip()!r} is not key=value")
            if key in ("kind", "at_s"):
                raise ValueError(f"{where}: {key} is set by KIND@T_S, not as a parameter")
            if key in data:
                raise ValueError(f"{where}: {key} is given twice")
            try:
                data[key] = read_value(value, where, key)
            except ConfigError as exc:
                raise ValueError(str(exc)) from None
    try:
        return _SPEC.validate_python(data)
    except ValidationError as exc:
        model = _MODEL_OF[data["kind"]]
        raise ValueError(f"{where}: {describe(exc, model=model, data=data)}") from None


# -- checks against the rig ----------------------------------------------------------------
def _length_of(name: str) -> int:
    """The correct length of a device's TPDO [bytes]."""
    return VALVE_STATUS_PDO.size if name == "valve" else SENSOR_PDO.size


def check_faults(
    specs: Sequence[Any],
    devices: DevicesConfig,
    params: PlantParams | None = None,
    labels: Sequence[str] | None = None,
) -> None:
    """What the rig cannot take, as ValueError 'faults.I.KEY: message', or with `labels`
    (e.g. ["--inject lvdt_dropout@2.0"]) 'LABEL: KEY: message'.

    A sensor the rig does not have; an obstacle outside the stroke (with `params`); a
    corrupted length that is the frame's correct one.
    """
    present = devices.sensors.present()
    for i, spec in enumerate(specs):
        where = f"{labels[i]}: " if labels is not None else f"faults.{i}."
        name = getattr(spec, "sensor", None)
        if name is not None and name != "valve" and name not in present:
            raise ValueError(
                f"{where}sensor: {name!r} is not on this rig (it has {', '.join(present)})"
            )
        if isinstance(spec, CorruptedFrameFault) and spec.mode == "length" and spec.dlc is not None:
            names = [name] if name is not None else [*present, "valve"]
            for n in names:
                if spec.dlc == _length_of(n):
                    raise ValueError(
                        f"{where}dlc: {spec.dlc} bytes is the correct length of {n}'s frame"
                    )
        if isinstance(spec, EndStopContactFault) and params is not None:
            if not params.stroke_min_m < spec.position_m < params.stroke_max_m:
                raise ValueError(
                    f"{where}position_m: {spec.position_m:g} m is not inside the stroke "
                    f"({params.stroke_min_m:g}, {params.stroke_max_m:g})"
                )


# -- the injector --------------------------------------------------------------------------
class _FaultLoad:
    """The configured load plus the `load_step` forces active at t (a LoadForce)."""

    __slots__ = ("base", "steps")

    def __init__(self, base: LoadForce | None, steps: list[tuple[float, float, float]]) -> None:
        self.base = base
        self.steps = steps  # (start, end, force) with the ends already shifted by EPS_S

    def force(self, t: float, x1: float, x2: float) -> float:
        f = 0.0 if self.base is None else float(self.base.force(t, x1, x2))
        for start, end, extra in self.steps:
            if start <= t < end:
                f += extra
        return f


def _restamp(
    frame: can.Message, stamp: float, data: bytes | bytearray | None = None
) -> can.Message:
    return can.Message(
        timestamp=stamp,
        arbitration_id=frame.arbitration_id,
        data=frame.data if data is None else data,
        is_extended_id=frame.is_extended_id,
    )


_PENDING, _ACTIVE, _ENDED = 0, 1, 2
_ONE_SHOT = (SpikeFault, ValveFaultFault)


class FaultInjector:
    """Applies a list of faults to one simulated rig through the SimTarget's hooks.

    `devices` maps frames to devices (COB-ids) and gives the ADC scales (rails, default
    amplitudes); `params` (optional) lets obstacle positions be checked up front. Raises
    ValueError (see `check_faults`) for faults this rig cannot take. `affected[i]` counts what
    fault i has touched: samples, frames, or the plant hooks' calls in which it acted.
    """

    def __init__(
        self,
        specs: Sequence[Any],
        seed: int,
        devices: DevicesConfig,
        params: PlantParams | None = None,
    ) -> None:
        self.specs = list(specs)
        self.seed = seed
        check_faults(self.specs, devices, params)
        present = devices.sensors.present()
        self._scales = {
            n: LinearScale(c.range_min, c.range_max, c.bits) for n, c in present.items()
        }
        # TPDO COB-id -> device (corrupted_frame acts on these only), and every COB-id a
        # device sends on (TPDO, EMCY, heartbeat) -> device, for the bus faults' filters
        nodes = {n: c.node_id for n, c in present.items()} | {"valve": devices.valve.node_id}
        self._tpdo_of = {c.tpdo_cob_id: n for n, c in present.items()}
        self._tpdo_of[devices.valve.tpdo_cob_id] = "valve"
        self._device_of = dict(self._tpdo_of)
        for n, node in nodes.items():
            self._device_of[_EMCY_BASE + node] = n
            self._device_of[_HEARTBEAT_BASE + node] = n
        n = len(self.specs)
        self._start = [s.at_s - EPS_S for s in self.specs]
        self._end = [
            math.inf if getattr(s, "duration_s", None) is None else s.at_s + s.duration_s - EPS_S
            for s in self.specs
        ]
        self._size: list[float] = [0.0] * n  # spike amplitude / burst std, defaults resolved
        by_kind: dict[type, list[int]] = {}
        self._value_faults: dict[str, list[int]] = {}
        self._frame_faults: dict[str, list[int]] = {}
        for i, s in enumerate(self.specs):
            by_kind.setdefault(type(s), []).append(i)
            if isinstance(s, (SpikeFault, NoiseBurstFault)):
                self._value_faults.setdefault(s.sensor, []).append(i)
                span = self._scales[s.sensor].hi - self._scales[s.sensor].lo
                if isinstance(s, SpikeFault):
                    self._size[i] = (
                        s.amplitude if s.amplitude is not None else SPIKE_DEFAULT_FRACTION * span
                    )
                else:
                    self._size[i] = s.std if s.std is not None else NOISE_DEFAULT_FRACTION * span
            elif isinstance(s, (SensorDropoutFault, FrozenSensorFault, BrokenWireFault)):
                self._frame_faults.setdefault(s.sensor, []).append(i)
        self._frozen_sensors = {s.sensor for s in self.specs if isinstance(s, FrozenSensorFault)}
        self._bus = sorted(
            by_kind.get(CorruptedFrameFault, [])
            + by_kind.get(FrameLossFault, [])
            + by_kind.get(FrameDelayFault, [])
            + by_kind.get(BusSilenceFault, [])
        )
        self._supply = by_kind.get(SupplyLossFault, [])
        self._stops = by_kind.get(EndStopContactFault, [])
        self._stuck = by_kind.get(StuckSpoolFault, [])
        self._loads = by_kind.get(LoadStepFault, [])
        self._valves = by_kind.get(ValveFaultFault, [])
        self.reset()

    def reset(self) -> None:
        """Back to before the run: nothing started, nothing held, the random streams rewound."""
        n = len(self.specs)
        self._phase = [_PENDING] * n
        self._open = list(range(n))  # faults not ended yet, for begin()
        self._fired = [False] * n  # one-shots done
        self._latched: list[Any] = [None] * n  # frozen frame, stuck spool x4, obstacle limits
        self._last_frame: dict[str, can.Message] = {}
        self._held: list[tuple[int, can.Message]] = []  # (release cycle, frame)
        self._cycle = 0
        self._rng = [
            np.random.default_rng(np.random.SeedSequence(self.seed, spawn_key=(_SEED_TAG, i)))
            for i in range(n)
        ]
        self._pcache: tuple[Any, tuple[float, float, float], PlantParams] | None = None
        self.affected = [0] * n

    def _active(self, i: int, t: float) -> bool:
        return self._start[i] <= t < self._end[i]

    # -- the log ---------------------------------------------------------------------------
    def _event(self, i: int, t: float, what: str) -> dict[str, Any]:
        spec = self.specs[i]
        params = spec.model_dump(mode="json", exclude={"kind"})
        where = f" on {spec.sensor}" if getattr(spec, "sensor", None) else ""
        verb = {"start": "started", "end": "ended"}[what]
        return {
            "kind": spec.kind,
            "params": params,
            "t": t,
            "what": what,
            "index": i,
            "message": f"fault {spec.kind}{where} {verb} at t = {t:.6g} s",
        }

    def begin(self, t: float) -> list[dict[str, Any]]:
        """At a SYNC (plant advanced to t): the faults that started or ended, as events
        {kind, params, t, what: start|end, index, message}; one-shots only start."""
        events: list[dict[str, Any]] = []
        still: list[int] = []
        for i in self._open:
            if self._phase[i] == _PENDING and t >= self._start[i]:
                self._phase[i] = _ENDED if isinstance(self.specs[i], _ONE_SHOT) else _ACTIVE
                events.append(self._event(i, t, "start"))
            if self._phase[i] == _ACTIVE and t >= self._end[i]:
                self._phase[i] = _ENDED
                events.append(self._event(i, t, "end"))
            if self._phase[i] != _ENDED:
                still.append(i)
        self._open = still
        return events

    # -- the plant -------------------------------------------------------------------------
    def load(self, base: LoadForce | None) -> LoadForce | None:
        """The plant's load with the load steps added (`base` itself if there are none)."""
        if not self._loads:
            return base
        steps = [(self._start[i], self._end[i], self.specs[i].force_N) for i in self._loads]
        return _FaultLoad(base, steps)

    def _supply_factor(self, i: int, t: float) -> float:
        """Ps / nominal at t: a linear drop over ramp_s from at_s, held, and a linear
        recovery over ramp_s from the end of the window (from the depth it had reached)."""
        spec: SupplyLossFault = self.specs[i]
        if t < self._start[i]:
            return 1.0
        at, ramp = spec.at_s, spec.ramp_s

        def depth(tt: float) -> float:
            return 1.0 if ramp == 0 else min(1.0, max(0.0, (tt - at) / ramp))

        if t < self._end[i]:
            d = depth(t)
        else:
            end = at + spec.duration_s  # a window that ended has a duration
            d = depth(end) * (0.0 if ramp == 0 else min(1.0, max(0.0, 1.0 - (t - end) / ramp)))
        return 1.0 - (1.0 - spec.fraction) * d

    def plant_params(self, t: float, base: PlantParams, x: State) -> PlantParams:
        """`base` with supply_loss (Ps) and end_stop_contact (a stroke limit at the obstacle)
        applied at t; `base` itself when none acts, the previous object while nothing changed.
        """
        if not self._supply and not self._stops:
            return base
        factor = 1.0
        for i in self._supply:
            f = self._supply_factor(i, t)
            if f < 1.0:
                self.affected[i] += 1
                factor = min(factor, f)
        lo, hi = base.stroke_min_m, base.stroke_max_m
        for i in self._stops:
            if not self._active(i, t):
                continue
            pos = self.specs[i].position_m
            if not base.stroke_min_m < pos < base.stroke_max_m:
                raise ValueError(
                    f"end_stop_contact: position_m {pos:g} m is not inside the stroke "
                    f"({base.stroke_min_m:g}, {base.stroke_max_m:g})"
                )
            if self._latched[i] is None:  # which side: where the piston is when it appears
                self._latched[i] = "extend" if x[0] <= pos else "retract"
            self.affected[i] += 1
            if self._latched[i] == "extend":
                hi = min(hi, pos)
            else:
                lo = max(lo, pos)
        key = (factor, lo, hi)
        if key == (1.0, base.stroke_min_m, base.stroke_max_m):
            return base
        cached = self._pcache
        if cached is not None and cached[0] is base and cached[1] == key:
            return cached[2]
        params = replace(base, Ps=base.Ps * factor, stroke_min_m=lo, stroke_max_m=hi)
        self._pcache = (base, key, params)
        return params

    def plant_input(
        self, t: float, u_ma: float, x: State, params: PlantParams
    ) -> tuple[float, State]:
        """The current and state to integrate the period from t with: a stuck spool stays at
        its position x4 at the fault (x5 = 0, and the current that holds it there, x4/kv)."""
        for i in self._stuck:
            if self._active(i, t):
                if self._latched[i] is None:
                    self._latched[i] = x[3]
                x4 = self._latched[i]
                self.affected[i] += 1
                return x4 / params.kv, (x[0], x[1], x[2], x4, 0.0)
        return u_ma, x

    def valve(self, t: float, twin: Any) -> list[can.Message]:
        """valve_fault: calls `twin.inject_fault(code, reason)` once, at the first SYNC at or
        after at_s; whatever frames it returns (a can.Message or a list) are for the target
        to send. A twin without inject_fault is an error (AttributeError), not a no-op."""
        out: list[can.Message] = []
        for i in self._valves:
            if self._fired[i] or t < self._start[i]:
                continue
            self._fired[i] = True
            inject = getattr(twin, "inject_fault", None)
            if inject is None:
                raise AttributeError(
                    f"valve_fault: {type(twin).__name__} has no inject_fault(code, reason)"
                )
            spec: ValveFaultFault = self.specs[i]
            frames = inject(spec.code, spec.reason)
            if isinstance(frames, can.Message):
                out.append(frames)
            elif frames:
                out.extend(frames)
            self.affected[i] += 1
        return out

    # -- the transducers -------------------------------------------------------------------
    def sensor_value(self, name: str, t: float, value: float) -> float:
        """The true value the transducer samples at t: with a spike or a noise burst added."""
        ids = self._value_faults.get(name)
        if not ids:
            return value
        for i in ids:
            if isinstance(self.specs[i], SpikeFault):
                if not self._fired[i] and t >= self._start[i]:
                    self._fired[i] = True
                    self.affected[i] += 1
                    value += self._size[i]
            elif self._active(i, t):
                self.affected[i] += 1
                value += self._size[i] * float(self._rng[i].standard_normal())
        return value

    def sensor_frame(self, name: str, t: float, frame: can.Message) -> can.Message | None:
        """The transducer's TPDO at t as it leaves the device: None (dropout), the frame
        before the fault again (frozen), the rail value (broken wire), or `frame` itself.

        Precedence: dropout, then frozen, then broken wire."""
        ids = self._frame_faults.get(name)
        if not ids:
            return frame
        out = frame
        frozen = False
        for i in ids:
            if not self._active(i, t):
                continue
            spec = self.specs[i]
            if isinstance(spec, SensorDropoutFault):
                self.affected[i] += 1
                return None
            if isinstance(spec, FrozenSensorFault) and not frozen:
                if self._latched[i] is None:
                    self._latched[i] = self._last_frame.get(name, frame)
                held = self._latched[i].data
                data = held if spec.freeze_counter else bytes(held[:-1]) + bytes(frame.data[-1:])
                out = _restamp(frame, frame.timestamp, data)
                frozen = True
                self.affected[i] += 1
        if not frozen:
            for i in ids:
                spec = self.specs[i]
                if isinstance(spec, BrokenWireFault) and self._active(i, t):
                    high = spec.rail == "high"
                    raw = self._scales[name].max_count if high else 0
                    status = SensorStatus.OVER_RANGE if high else SensorStatus.UNDER_RANGE
                    out = _restamp(out, out.timestamp, SENSOR_PDO.pack(raw, status, out.data[-1]))
                    self.affected[i] += 1
                    break
            if name in self._frozen_sensors:
                self._last_frame[name] = out
        return out

    # -- the bus ---------------------------------------------------------------------------
    def _matches(self, i: int, device: str | None) -> bool:
        name = self.specs[i].sensor
        return name is None or name == device

    def outgoing(
        self, t: float, frames: list[can.Message], stamp: float | None = None
    ) -> list[can.Message]:
        """What the target actually sends as its answer to the SYNC at t, in order: frames
        held by frame_delay that are due now (restamped `stamp`, default t), then `frames`
        after corrupted_frame, frame_loss and frame_delay; nothing during bus_silence (due
        held frames are lost). Call it once per SYNC (even with no frames): frame_delay
        counts these calls."""
        if not self._bus:
            return frames
        self._cycle += 1
        cycle = self._cycle
        due: list[can.Message] = []
        if self._held:
            keep: list[tuple[int, can.Message]] = []
            for release, f in self._held:
                (due if release <= cycle else keep).append((release, f))
            self._held = keep
            now = t if stamp is None else stamp
            due = [_restamp(f, now) for _, f in due]
        active = [i for i in self._bus if self._active(i, t)]
        if not active:
            return due + frames if due else frames
        for i in active:
            if isinstance(self.specs[i], BusSilenceFault):
                self.affected[i] += len(frames) + len(due)
                return []
        out = due
        for f in frames:
            g = self._through(active, f)
            if g is not None:
                out.append(g)
        return out

    def transmit(self, t: float, frame: can.Message) -> can.Message | None:
        """A frame the target sends outside its answer to a SYNC (boot-up, heartbeat, an
        EMCY raised by a setpoint): None if bus_silence or frame_loss takes it (or
        frame_delay holds it: it goes out ahead of the answer `cycles` SYNCs later)."""
        if not self._bus:
            return frame
        active = [i for i in self._bus if self._active(i, t)]
        if not active:
            return frame
        for i in active:
            if isinstance(self.specs[i], BusSilenceFault):
                self.affected[i] += 1
                return None
        return self._through(active, frame)

    def _through(self, active: list[int], f: can.Message) -> can.Message | None:
        """One frame through the active corrupted_frame, frame_loss and frame_delay faults:
        the frame to send now, or None (lost, or held for later)."""
        specs = self.specs
        device = self._device_of.get(f.arbitration_id)
        tpdo = f.arbitration_id in self._tpdo_of
        lost = False
        for i in active:
            spec = specs[i]
            if not self._matches(i, device):
                continue
            if isinstance(spec, CorruptedFrameFault):
                if tpdo:  # process data only: heartbeats and EMCY carry no counter
                    f = self._corrupt(spec, f)
                    self.affected[i] += 1
            elif isinstance(spec, FrameLossFault):
                # every loss fault draws for every frame it sees, lost or not: the pattern
                # depends only on the seed and the frames, not on the other faults
                if float(self._rng[i].random()) < spec.p:
                    lost = True
                    self.affected[i] += 1
        if lost:
            return None
        for i in active:
            spec = specs[i]
            if isinstance(spec, FrameDelayFault) and self._matches(i, device):
                self._held.append((self._cycle + spec.cycles, f))
                self.affected[i] += 1
                return None
        return f

    @staticmethod
    def _corrupt(spec: CorruptedFrameFault, f: can.Message) -> can.Message:
        data = bytes(f.data)
        if spec.mode == "counter":
            if not data:
                return f
            data = data[:-1] + bytes(((data[-1] + spec.jump) & 0xFF,))
        else:
            n = len(data) - 1 if spec.dlc is None else spec.dlc
            data = data[: max(n, 0)].ljust(max(n, 0), b"\0")
        return _restamp(f, f.timestamp, data)

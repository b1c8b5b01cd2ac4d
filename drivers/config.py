"""Typed description of the rig's CAN devices, read from the rig YAML by drivers and twins alike."""

from __future__ import annotations

import ast
import contextlib
import difflib
import functools
import importlib
import inspect
import linecache
import logging
import typing
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass, replace
from types import CodeType, UnionType
from typing import Any

import can
import can.interfaces
import can.util
from can.typechecking import BitTimingDict, BitTimingFdDict
from pydantic import Field, field_validator, model_validator

from drivers.description import (
    Description,
    Identity,
    describe_sensor,
    describe_valve,
    find_description,
)
from drivers.mapping import DescriptionError, parse_ref
from drivers.protocol import (
    EMCY_BASE,
    HEARTBEAT_BASE,
    NMT_COB_ID,
    SYNC_COB_ID,
)
from drivers.schema import Strict

NodeId = Field(ge=1, le=127, description="CANopen node id (1..127)")


def _heartbeat_ms():
    return Field(
        default=100,
        ge=0,
        le=65535,
        description="heartbeat producer period [ms] (NMT state on 0x700 + node); 0 = none",
    )


BusOption = str | int | float | bool

# -- the bus block checked against python-can ------------------------------------------------
# Keywords can.Bus takes for itself (whatever the bus class), and the bit-timing keys its
# config loader turns into a `timing` argument (can.util.load_config) for a class that takes one.
_CAN_BUS_KEYWORDS = frozenset({"config_context", "ignore_config"})
_TIMING_KEYS = frozenset(BitTimingDict.__annotations__) | frozenset(BitTimingFdDict.__annotations__)
_TOP_LEVEL_KEYS = ("interface", "channel", "bitrate")  # bus keys of their own, not options


def _alias_wrapper_code() -> CodeType | None:
    """The code of python-can's deprecated_args_alias wrapper: a bus __init__ wrapped in it
    also takes the deprecated names (renamed on the way in)."""
    deco = getattr(can.util, "deprecated_args_alias", None)
    if deco is None:
        return None
    wrapped: Any = deco("0")(lambda: None)
    return getattr(wrapped, "__code__", None)


_ALIAS_WRAPPER = _alias_wrapper_code()


@dataclass(frozen=True)
class BusKeywords:
    """The keywords a python-can bus class takes, found from its constructor.

    `names` is None when the class reads its **kwargs itself (kvaser, pcan, remote, ...): then
    any option may be meant for it. `types` holds the parameters whose annotation is a plain
    bool, int, float or str (or an optional one), for a value check. `import_notes`: what its
    module logged on import ("Kvaser canlib is unavailable."), held back from the load's output
    for whoever opens the bus and has to say why it failed."""

    class_name: str
    names: frozenset[str] | None
    types: Mapping[str, tuple[type, ...]]
    import_notes: tuple[str, ...] = ()


def _indent(line: str) -> int:
    return len(line) - len(line.lstrip())


def _block_lines(lines: list[str], start: int) -> list[str]:
    """The lines of the definition starting at `start` (decorators, signature, body), cut by
    indentation: the header ends at the `:` outside brackets, the body is what follows indented
    deeper than the `def`. Brackets are counted naively (one in a string default miscounts:
    the lines then do not parse, and the caller falls back on inspect)."""
    base = _indent(lines[start])
    out: list[str] = []
    depth, header = 0, True
    for i, line in enumerate(lines[start:]):
        if i and line.strip() and (_indent(line) < base or (_indent(line) == base and not header)):
            break
        out.append(line)
        if header:
            code = line.split("#", 1)[0].rstrip()
            depth += sum(code.count(c) for c in "([{") - sum(code.count(c) for c in ")]}")
            header = not (depth == 0 and code.endswith(":") and not code.lstrip().startswith("@"))
    return out


def _parsed_def(text: str, name: str) -> ast.AST | None:
    """The definition `name` that `text` starts with, parsed where it stands (an indented one
    under an `if 1:`, not dedented: a string's line at column 0 would stop a dedent)."""
    indented = text[:1].isspace()
    try:
        tree = ast.parse(f"if 1:\n{text}" if indented else text)
    except (SyntaxError, ValueError):
        return None
    body = tree.body[0].body if indented and isinstance(tree.body[0], ast.If) else tree.body
    first = body[0] if body else None
    ok = isinstance(first, (ast.FunctionDef, ast.AsyncFunctionDef)) and first.name == name
    return first if ok else None


def _function_ast(fn: Callable[..., Any]) -> ast.AST | None:
    """The syntax tree of `fn`: its lines taken from the cached source file by its first line
    number and indentation (inspect.getsource costs tens of ms the first time: it maps every
    loaded module to its file, and tokenizes), else inspect's way; None without a source."""
    code = getattr(fn, "__code__", None)
    if code is None:
        return None
    lines = linecache.getlines(code.co_filename)
    start = code.co_firstlineno - 1
    if 0 <= start < len(lines):
        tree = _parsed_def("".join(_block_lines(lines, start)), fn.__name__)
        if tree is not None:
            return tree
    try:
        return _parsed_def(inspect.getsource(fn), fn.__name__)
    except (OSError, TypeError):
        return None


def _forwards_only(init: Callable[..., Any], var: str) -> bool:
    """Whether `init` uses its `**var` only to pass it on to a base __init__ (after setting
    keys in it): then the keywords it takes are its named ones and its base's. A source that
    cannot be read counts as reading `var`."""
    tree = _function_ast(init)
    if tree is None:
        return False
    passed: set[int] = set()
    uses: list[ast.Name] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Name) and node.id == var:
            uses.append(node)
        elif isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
            if node.func.attr == "__init__":  # super().__init__(..., **kwargs)
                passed.update(
                    id(k.value)
                    for k in node.keywords
                    if k.arg is None and isinstance(k.value, ast.Name) and k.value.id == var
                )
            elif node.func.attr == "update" and isinstance(node.func.value, ast.Name):
                passed.add(id(node.func.value))  # kwargs.update(...): keys set, none read
        elif isinstance(node, ast.Subscript) and isinstance(node.ctx, ast.Store):
            passed.add(id(node.value))  # kwargs["x"] = ...
    return all(id(n) in passed for n in uses)


def _simple_types(annotation: Any) -> tuple[type, ...] | None:
    """bool, int, float, str, or a union of them (None dropped); None for anything else."""
    if isinstance(annotation, str):  # an annotation that did not evaluate
        annotation = {"bool": bool, "int": int, "float": float, "str": str}.get(annotation)
    if annotation in (bool, int, float, str):
        return (annotation,)
    if typing.get_origin(annotation) in (typing.Union, UnionType):
        members = [a for a in typing.get_args(annotation) if a is not type(None)]
        kinds = [_simple_types(a) for a in members]
        if members and all(kinds):
            return tuple(t for k in kinds if k for t in k)
    return None


def _keywords_of(cls: type) -> BusKeywords:
    """Walk the constructors up the class's bases while each only passes its **kwargs on."""
    names: set[str] = set()
    types: dict[str, tuple[type, ...]] = {}
    for klass in cls.__mro__:
        init = vars(klass).get("__init__")
        if init is None or klass is object:
            continue
        while hasattr(init, "__wrapped__"):
            if _ALIAS_WRAPPER is None or getattr(init, "__code__", None) is not _ALIAS_WRAPPER:
                return BusKeywords(cls.__name__, None, types)  # a wrapper we cannot read
            aliases = inspect.getclosurevars(init).nonlocals.get("aliases", {})
            names.update(aliases)
            init = init.__wrapped__
        try:
            params = list(inspect.signature(init).parameters.values())[1:]  # past self
        except (TypeError, ValueError):
            return BusKeywords(cls.__name__, None, types)
        try:
            hints = inspect.get_annotations(init, eval_str=True)
        except Exception:  # noqa: BLE001 - a name only a type checker sees: the raw strings
            hints = {}
        var = None
        for p in params:
            if p.kind is p.VAR_KEYWORD:
                var = p.name
            elif p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY) and p.name not in names:
                names.add(p.name)
                kinds = _simple_types(hints.get(p.name, p.annotation))
                if kinds is not None:
                    types[p.name] = kinds
        if var is None or klass is can.BusABC:  # BusABC ignores what it is given beyond
            break
        if not _forwards_only(init, var):
            return BusKeywords(cls.__name__, None, types)
    return BusKeywords(cls.__name__, frozenset(names), types)


class _Notes(logging.Handler):
    """Collects the warnings logged while an interface module imports."""

    def __init__(self) -> None:
        super().__init__(logging.WARNING)
        self.notes: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.notes.append(record.getMessage())


@contextlib.contextmanager
def _held_notes() -> Iterator[list[str]]:
    """The interface modules' import-time warnings ("Kvaser canlib is unavailable", "uptime
    library not available", on loggers of their own) held back from a config load's output:
    with a handler on the root logger, logging's last-resort print to stderr stays silent
    (handlers an application configured still get them)."""
    handler = _Notes()
    root = logging.getLogger()
    root.addHandler(handler)
    try:
        yield handler.notes
    finally:
        root.removeHandler(handler)


@functools.cache
def _keywords_in(module: str, class_name: str) -> BusKeywords | None:
    try:
        with _held_notes() as notes:
            cls = getattr(importlib.import_module(module), class_name)
    except Exception:  # noqa: BLE001 - a vendor wrapper may fail any way (DLL, platform)
        return None
    if not isinstance(cls, type):
        return None
    return replace(_keywords_of(cls), import_notes=tuple(notes))


def bus_keywords(interface: str) -> BusKeywords | None:
    """What `interface`'s bus class takes; None when its module does not import here (its
    vendor library is missing: the options are then taken on trust, as the bus will tell)."""
    module, class_name = can.interfaces.BACKENDS[interface]
    return _keywords_in(module, class_name)


def _did_you_mean(word: str, choices: typing.Iterable[str]) -> str:
    close = difflib.get_close_matches(word, sorted(choices), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


def _kinds(kinds: tuple[type, ...]) -> str:
    words = {bool: "true or false", int: "an integer", float: "a number", str: "a string"}
    return " or ".join(dict.fromkeys(words[k] for k in kinds))


def _fits(value: BusOption, kinds: tuple[type, ...]) -> bool:
    """Whether `value` suits a parameter of these types: an int for a float, not a bool for an
    int; a string as python-can's config loader casts it ('500000' -> 500000)."""
    if isinstance(value, str) and str not in kinds:
        value = can.util.cast_from_string(value)
    if isinstance(value, bool):
        return bool in kinds
    if isinstance(value, int):
        return int in kinds or float in kinds
    if isinstance(value, float):
        return float in kinds
    return str in kinds


def check_bus(
    interface: str, channel: str, bitrate: int | None, options: Mapping[str, BusOption]
) -> None:
    """A ValueError naming the key when python-can would not take this interface, or its bus
    class would not take the option (or the bitrate) or a value of its type. Options of a class
    that reads its own **kwargs, or whose module does not import here, are taken on trust."""
    if interface not in can.interfaces.VALID_INTERFACES:
        raise ValueError(
            f"interface: {interface!r} is not a python-can interface; expected one of "
            f"{', '.join(sorted(can.interfaces.VALID_INTERFACES))}"
            f"{_did_you_mean(interface, can.interfaces.VALID_INTERFACES)}"
        )
    for key in _TOP_LEVEL_KEYS:
        if key in options:
            raise ValueError(f"options.{key}: set bus.{key}, not an option")
    keywords = bus_keywords(interface) if interface in can.interfaces.BACKENDS else None
    if keywords is None:
        return
    for key, value in options.items():
        kinds = keywords.types.get(key)
        if kinds is not None and not _fits(value, kinds):
            raise ValueError(
                f"options.{key}: expected {_kinds(kinds)} ({keywords.class_name}'s {key}), "
                f"got {value!r}"
            )
    if keywords.names is None:
        return
    what = f"python-can's {interface} bus ({keywords.class_name})"
    if bitrate is not None and "bitrate" not in keywords.names:
        link = (
            f": the link sets it (sudo ip link set {channel} up type can bitrate {bitrate})"
            if interface == "socketcan"
            else ""
        )
        raise ValueError(f"bitrate: {what} takes no bitrate{link}; remove bus.bitrate")
    timing = _TIMING_KEYS if "timing" in keywords.names else frozenset()
    known = (keywords.names | timing | _CAN_BUS_KEYWORDS) - set(_TOP_LEVEL_KEYS)
    for key in options:
        if key not in known:
            listed = ", ".join(sorted(keywords.names - set(_TOP_LEVEL_KEYS)))
            raise ValueError(
                f"options.{key}: {what} takes no option {key!r}; expected one of: {listed}"
                f"{_did_you_mean(key, known)}"
            )


ETHERCAT = "ethercat"  # bus.interface of an EtherCAT segment (pysoem), not a python-can bus


class SlaveConfig(Strict):
    """One slave of an EtherCAT segment, in segment order: the device it carries and its ESI."""

    device: str = Field(
        description="the device of `devices` whose process data this slave carries: valve, "
        "lvdt, pressure_a, pressure_b, pressure_supply or load_cell"
    )
    esi: str = Field(
        description="its ESI file (EtherCAT Slave Information XML): beside the rig file, or "
        "shipped in configs/devices; the identity the slave must report, its PDOs"
    )
    type: str | None = Field(
        default=None, description="the ESI's <Device><Type> when the file describes several"
    )


class BusConfig(Strict):
    """Which link the bench opens: a python-can bus, or an EtherCAT segment (`ethercat`);
    drivers and twins are handed it, never open one."""

    interface: str = Field(
        default="ehs_loopback",
        description="python-can interface: ehs_loopback or virtual (simulated rig, one process), "
        "remote (python-can-remote), socketcan, pcan, kvaser, ...; or ethercat (an EtherCAT "
        "segment on the network interface `ifname`, through pysoem)",
    )
    ifname: str | None = Field(
        default=None,
        description="ethercat: the network interface the segment hangs on, e.g. eth1",
    )
    slaves: list[SlaveConfig] | None = Field(
        default=None,
        description="ethercat: the slaves in segment order, each carrying one device; the "
        "bench refuses a segment whose slaves' identities differ",
    )
    receive_timeout_us: int = Field(
        default=0,
        ge=0,
        le=1_000_000,
        description="ethercat, realtime: how long a cycle waits for its frame [us]; 0 = half "
        "the control period",
    )
    channel: str = Field(default="ehs-sim", description="python-can channel, e.g. can0")
    bitrate: int | None = Field(default=None, gt=0, description="bit/s, for interfaces that set it")
    options: dict[str, BusOption] = Field(
        default_factory=dict, description="extra keyword arguments passed to can.Bus"
    )

    @model_validator(mode="after")
    def _python_can_takes_it(self) -> BusConfig:
        if self.interface == ETHERCAT:
            if not self.ifname:
                raise ValueError("ifname: an ethercat bus needs the network interface, e.g. eth1")
            if not self.slaves:
                raise ValueError("slaves: an ethercat bus lists its slaves in segment order")
            if self.bitrate is not None or self.options:
                raise ValueError(
                    "bitrate/options: are python-can keys; an ethercat bus takes ifname, "
                    "slaves and receive_timeout_us"
                )
            return self
        for key in ("ifname", "slaves"):
            if getattr(self, key) is not None:
                raise ValueError(
                    f"{key}: only for interface: ethercat (this bus is {self.interface})"
                )
        check_bus(self.interface, self.channel, self.bitrate, self.options)
        return self

    @property
    def is_ethercat(self) -> bool:
        return self.interface == ETHERCAT

    @model_validator(mode="after")
    def _not_own(self) -> BusConfig:
        if self.options.get("receive_own_messages"):
            raise ValueError(
                "options.receive_own_messages: expected false (or absent): the bench would "
                "take its own frames for a second master's (safety.foreign_master)"
            )
        return self


class IdentityConfig(Strict):
    """What a device must identify as (CiA 301 0x1018:1..3); a key left out takes the EDS's
    [DeviceInfo] value, and one the EDS lacks is not compared."""

    vendor_id: int | None = Field(default=None, ge=0, le=0xFFFFFFFF, description="0x1018:1")
    product_code: int | None = Field(default=None, ge=0, le=0xFFFFFFFF, description="0x1018:2")
    revision: int | None = Field(default=None, ge=0, le=0xFFFFFFFF, description="0x1018:3")

    def identity(self) -> Identity:
        return Identity(self.vendor_id, self.product_code, self.revision)


Parameter = int | float


def _objects() -> object:
    return Field(
        default=None,
        description="the objects mapped into the PDO, in order (e.g. ['0x7130:1']); absent: "
        "the EDS's default mapping",
    )


class _Device(Strict):
    """What every device entry has: its description file, node id, heartbeat, parameters."""

    eds: str = Field(
        description="its EDS or DCF: a path relative to the rig file, or the name of a "
        "description shipped in configs/devices"
    )
    node_id: int = NodeId
    parameters: dict[str, Parameter] = Field(
        default_factory=dict,
        description="object ('0xIIII:S') -> value, written by SDO at bring-up over the EDS "
        "default (as a DCF would set it)",
    )
    identity: IdentityConfig | None = Field(
        default=None, description="the identity it must report; absent: the EDS's [DeviceInfo]"
    )
    heartbeat_ms: int = _heartbeat_ms()

    @field_validator("parameters")
    @classmethod
    def _refs(cls, v: dict[str, Parameter]) -> dict[str, Parameter]:
        for key in v:
            parse_ref(key)
        return v

    @staticmethod
    def _refs_of(objects: list[str] | None) -> list[tuple[int, int]] | None:
        return None if objects is None else [parse_ref(o) for o in objects]


class SensorConfig(_Device):
    """A transducer that answers SYNC with one TPDO of its process value."""

    eds: str = Field(
        default="ehs_sensor.eds",
        description="its EDS or DCF (a path relative to the rig file, or a shipped name: "
        "ehs_sensor.eds, the bench's own ADC layout; cia404_lvdt.eds, cia404_pressure.eds, "
        "cia404_load_cell.eds)",
    )
    cob_id: int | None = Field(
        default=None, ge=1, le=0x7FF, description="its TPDO's COB-id; absent: the EDS's (0x1800:1)"
    )
    pdo: list[str] | None = _objects()  # type: ignore[assignment]
    range_min: float | None = Field(
        default=None, description="ehs_sensor.eds: SI value at count 0 (m, Pa or N; 0x2110)"
    )
    range_max: float | None = Field(
        default=None, description="ehs_sensor.eds: SI value at the top count (0x2111)"
    )
    bits: int | None = Field(
        default=None, ge=1, le=32, description="ehs_sensor.eds: ADC resolution in bits (0x2112)"
    )

    @model_validator(mode="after")
    def _range(self) -> SensorConfig:
        given = [k for k in ("range_min", "range_max", "bits") if getattr(self, k) is not None]
        if given and len(given) < 3:
            missing = [k for k in ("range_min", "range_max", "bits") if k not in given]
            raise ValueError(f"{missing[0]}: needed with {', '.join(given)}")
        if (
            self.range_min is not None
            and self.range_max is not None
            and not self.range_max > self.range_min
        ):
            raise ValueError(
                f"range_max: must be greater than range_min (got range_min {self.range_min:g}, "
                f"range_max {self.range_max:g})"
            )
        return self

    def describe(self, name: str) -> Description:
        adc = None
        if self.range_min is not None and self.range_max is not None and self.bits is not None:
            adc = (self.range_min, self.range_max, self.bits)
        return describe_sensor(
            name,
            self.eds,
            self.node_id,
            self.cob_id,
            self._refs_of(self.pdo),
            self.parameters,
            adc,
            None if self.identity is None else self.identity.identity(),
            self.heartbeat_ms,
        )


class SensorsConfig(Strict):
    """The rig's transducers; supply pressure and load cell are optional."""

    lvdt: SensorConfig = Field(description="piston position [m]")
    pressure_a: SensorConfig = Field(description="chamber A pressure [Pa]")
    pressure_b: SensorConfig = Field(description="chamber B pressure [Pa]")
    pressure_supply: SensorConfig | None = Field(default=None, description="supply pressure [Pa]")
    load_cell: SensorConfig | None = Field(default=None, description="rod force [N]")

    def present(self) -> dict[str, SensorConfig]:
        """The configured sensors by name, in a fixed order."""
        out = {"lvdt": self.lvdt, "pressure_a": self.pressure_a, "pressure_b": self.pressure_b}
        if self.pressure_supply is not None:
            out["pressure_supply"] = self.pressure_supply
        if self.load_cell is not None:
            out["load_cell"] = self.load_cell
        return out


class ValveConfig(_Device):
    """The servo-valve amplifier: set-point RPDO in, status TPDO out (CiA 408)."""

    eds: str = Field(
        default="ehs_valve.eds",
        description="its EDS or DCF (a path relative to the rig file, or a shipped name: "
        "ehs_valve.eds, the bench's own status word; cia408_valve.eds)",
    )
    setpoint_cob_id: int | None = Field(
        default=None,
        ge=1,
        le=0x7FF,
        description="its set-point RPDO's COB-id; absent: the EDS's (0x1400:1)",
    )
    status_cob_id: int | None = Field(
        default=None,
        ge=1,
        le=0x7FF,
        description="its status TPDO's COB-id; absent: the EDS's (0x1800:1)",
    )
    rpdo: list[str] | None = Field(
        default=None,
        description="the objects of its set-point RPDO, in order (control word 0x6040, "
        "set-point 0x6300:1, ...); absent: the EDS's default (0x1600)",
    )
    pdo: list[str] | None = Field(
        default=None,
        description="the objects of its status TPDO, in order (status word 0x6041 or 0x2041, "
        "actual value 0x6301:1, ...); absent: the EDS's default (0x1A00)",
    )
    rated_current_ma: float = Field(gt=0, description="current at setpoint 16384 [mA]")
    current_limit_ma: float = Field(
        gt=0, description="saturation applied after the controller [mA]"
    )
    heartbeat_consumer_ms: int = Field(
        default=300,
        ge=0,
        le=65535,
        description="consumer heartbeat time [ms] (CiA 301 0x1016) the amplifier watches the "
        "master's heartbeat with: none for this long and, with its output enabled, it faults "
        "(EMCY 0x8130, 0 mA); 0 = off",
    )

    @model_validator(mode="after")
    def _limit(self) -> ValveConfig:
        if self.current_limit_ma > self.rated_current_ma:
            raise ValueError(
                f"current_limit_ma: {self.current_limit_ma:g} mA exceeds rated_current_ma "
                f"{self.rated_current_ma:g} mA: the amplifier's output saturates at its rated "
                "current, so the bench would log currents the valve never gets"
            )
        return self

    def describe(self, master_node_id: int) -> Description:
        consumer = (
            (master_node_id, self.heartbeat_consumer_ms) if self.heartbeat_consumer_ms else None
        )
        return describe_valve(
            self.eds,
            self.node_id,
            self.setpoint_cob_id,
            self.status_cob_id,
            self._refs_of(self.rpdo),
            self._refs_of(self.pdo),
            self.parameters,
            None if self.identity is None else self.identity.identity(),
            self.rated_current_ma,
            self.heartbeat_ms,
            consumer,
        )


class MasterConfig(Strict):
    """The bench as NMT master: its node id and the heartbeat it produces, which the valve
    amplifier consumes (a bench that dies goes silent, and the amplifier takes its output off)."""

    node_id: int = Field(
        default=127, ge=1, le=127, description="the bench's node id (heartbeat on 0x700 + node)"
    )
    heartbeat_ms: int = Field(
        default=100,
        ge=0,
        le=65535,
        description="heartbeat producer period [ms], on the frames' clock (simulated time in "
        "lockstep); 0 = none",
    )


class DevicesConfig(Strict):
    """Everything on the bus: what both the drivers and the simulated twins are built from."""

    sync_cob_id: int = Field(default=SYNC_COB_ID, ge=1, le=0x7FF, description="SYNC COB-id")
    master: MasterConfig = Field(
        default_factory=MasterConfig, description="the bench's own node: id, heartbeat"
    )
    valve: ValveConfig
    sensors: SensorsConfig

    def descriptions(self) -> dict[str, Description]:
        """Every device as its description and entry describe it (sensors in config order,
        then "valve"), compiled once per configuration."""
        key = self.model_dump_json() + repr([_stamp(d.eds) for d in self._entries()])
        hit = _DESCRIBED.get(key)
        if hit is None:
            hit = {n: s.describe(n) for n, s in self.sensors.present().items()}
            hit["valve"] = self.valve.describe(self.master.node_id)
            if len(_DESCRIBED) >= _DESCRIBED_MAX:
                _DESCRIBED.clear()
            _DESCRIBED[key] = hit
        return dict(hit)

    def _entries(self) -> list[_Device]:
        return [self.valve, *self.sensors.present().values()]

    @model_validator(mode="after")
    def _unique_ids(self) -> DevicesConfig:
        consumer, producer = self.valve.heartbeat_consumer_ms, self.master.heartbeat_ms
        if consumer and (not producer or consumer <= producer):
            raise ValueError(
                f"valve.heartbeat_consumer_ms: {consumer} ms must exceed the master's heartbeat "
                f"period (master.heartbeat_ms {producer} ms"
                f"{': none is produced' if not producer else ''}), or be 0 (off)"
            )
        present = self.sensors.present()
        nodes: dict[int, str] = {
            self.master.node_id: "master.node_id",
            self.valve.node_id: "valve.node_id",
        }
        if self.valve.node_id == self.master.node_id:
            raise ValueError(
                f"valve.node_id: node id {self.valve.node_id} is already used by master.node_id"
            )
        for n, s in present.items():
            key = f"sensors.{n}.node_id"
            if s.node_id in nodes:
                raise ValueError(
                    f"{key}: node id {s.node_id} is already used by {nodes[s.node_id]}"
                )
            nodes[s.node_id] = key
        ids: dict[int, str] = {NMT_COB_ID: "NMT", self.sync_cob_id: "sync_cob_id"}
        try:
            descs = self.descriptions()
        except DescriptionError as exc:
            raise ValueError(str(exc)) from None
        valve = descs["valve"]
        assert valve.rpdo is not None
        pairs = [
            ("valve.setpoint_cob_id", "", valve.rpdo.cob_id),
            ("valve.status_cob_id", "", valve.tpdo.cob_id),
        ]
        pairs += [(f"sensors.{n}.cob_id", "", descs[n].tpdo.cob_id) for n in present]
        # every node's EMCY and heartbeat COB-ids follow from its node id
        for node, key in nodes.items():
            pairs.append((key, "its EMCY ", EMCY_BASE + node))
            pairs.append((key, "its heartbeat ", HEARTBEAT_BASE + node))
        for key, what, cob in pairs:
            if cob in ids:
                raise ValueError(f"{key}: {what}COB-id 0x{cob:03X} is already used by {ids[cob]}")
            ids[cob] = f"{key} ({what.strip()})" if what else key
        return self


def _stamp(eds: str) -> int:
    """The modification time of the description a device names (-1: none found; describing
    it then says why), so that an edited EDS is compiled again."""
    try:
        return find_description(eds).stat().st_mtime_ns
    except (DescriptionError, OSError):
        return -1


_DESCRIBED: dict[str, dict[str, Description]] = {}  # by the devices' JSON: compiled once
_DESCRIBED_MAX = 64

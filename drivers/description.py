"""A device as its description (EDS/DCF) and the rig file's entry describe it, compiled once.

The object dictionary comes from the canopen library (`import_od`). What the bench makes of
it lives here, one table per profile: which mapped objects are a transducer's process value
(CiA 404 0x6130 / 0x7130 / 0x9130, or the bench's own ADC counts 0x2100), its status and
rolling counter, the valve's control word, set-point, status word and actual value (CiA 408
0x6040 / 0x6300:1 / 0x6041 / 0x6301:1, or the bench's own status word 0x2041), and how a raw
value becomes SI (CiA 404: the physical unit 0x6131, CiA 303-2 coding, and the decimal digits
0x6132; the bench's sensor: range 0x2110..0x2111 over 2**bits counts 0x2112). The codecs of
`drivers.codec` are built from a `Description`, and so are the bring-up's SDO writes.
"""

from __future__ import annotations

import copy
import math
import struct
from dataclasses import dataclass, replace
from functools import lru_cache
from importlib.resources import files
from pathlib import Path

from canopen.objectdictionary import ObjectDictionary, import_od

from drivers.mapping import (
    COB_ID_INVALID,
    DATA_TYPES,
    FLOAT_TYPES,
    RPDO_COMM,
    RPDO_MAP,
    TPDO_COMM,
    TPDO_MAP,
    DescriptionError,
    MappedObject,
    default_mapping,
    mapping_entry,
    object_name,
    parse_ref,
    ref_text,
    resolve,
    struct_format,
    value_of,
    variable,
)
from drivers.scaling import CurrentScale, LinearScale

# configs/devices, installed as the package drivers.descriptions (pyproject package-dir)
SHIPPED_DIR = Path(str(files("drivers.descriptions")))

DEVICE_TYPE, IDENTITY, HEARTBEAT_CONSUMER, HEARTBEAT_PRODUCER = 0x1000, 0x1018, 0x1016, 0x1017
PDO_OBJECTS_END = 0x1C00  # 0x1400..0x1BFF: PDO communication and mapping (CiA 301)
# the bench's own transducer (ehs_sensor.eds)
EHS_COUNTS, EHS_STATUS, EHS_COUNTER = 0x2100, 0x2101, 0x2102
EHS_RANGE_MIN, EHS_RANGE_MAX, EHS_BITS = 0x2110, 0x2111, 0x2112
# CiA 404 analog input, per channel (sub-index = channel): process value in three resolutions
AI_PV_REAL32, AI_PV_INT16, AI_PV_INT32 = 0x6130, 0x7130, 0x9130
AI_UNIT, AI_DECIMALS = 0x6131, 0x6132
AI_PV = (AI_PV_REAL32, AI_PV_INT16, AI_PV_INT32)
# CiA 408 device control and the spool's set-point / actual value
CONTROL_WORD, STATUS_WORD, DEVICE_MODE = 0x6040, 0x6041, 0x6042
EHS_STATUS_WORD = 0x2041  # the bench's own status word (state code in bits 8..11)
SETPOINT, ACTUAL = (0x6300, 1), (0x6301, 1)
DEVICE_MODE_BUS = 1  # 0x6042 = 1: set-point via the bus (Moog ACV p.60)
LOCAL = 0x604F  # 0 = control word from the bus, 1 = local (Moog RKP-D p.28)
HOLD_SETPOINT = (0x6314, 1)  # the output in HOLD and FAULT_HOLD (Moog ACV p.60)
REFERENCE_VALUE = (0x6311, 1)  # 16384 = 100 % (Moog ACV p.137)
FULL_SCALE = 16384
PDO_OBJECTS = range(0x1400, 0x1C00)  # PDO communication and mapping parameters

# CiA 303-2 physical unit codes (byte 2 of a unit object; byte 3 is a signed power of ten;
# CiA DR-303-2 v1.1 and Moog ACV p.12, configs/devices/SOURCES.md): the units each sensor's
# quantity may come in, with their SI value (bar is a unit of its own, 0x4E = 1e5 Pa)
UNIT_METRE, UNIT_NEWTON, UNIT_PASCAL, UNIT_BAR = 0x01, 0x21, 0x22, 0x4E
UNIT_NAMES = {UNIT_METRE: "m", UNIT_NEWTON: "N", UNIT_PASCAL: "Pa", UNIT_BAR: "bar"}
_LENGTH, _FORCE, _PRESSURE = (
    {UNIT_METRE: 1.0},
    {UNIT_NEWTON: 1.0},
    {UNIT_PASCAL: 1.0, UNIT_BAR: 1e5},
)
SENSOR_UNITS: dict[str, tuple[str, dict[int, float]]] = {
    "lvdt": ("m", _LENGTH),
    "pressure_a": ("Pa", _PRESSURE),
    "pressure_b": ("Pa", _PRESSURE),
    "pressure_supply": ("Pa", _PRESSURE),
    "load_cell": ("N", _FORCE),
}

Value = int | float


def find_description(name: str, base_dir: Path | None = None, key: str = "eds") -> Path:
    """The EDS/DCF file `name` names: an absolute path as is; else beside the rig file
    (`base_dir`), else a shipped description (configs/devices). `key` names the entry in
    the error."""
    path = Path(name)
    tried = []
    if path.is_absolute():
        tried.append(path)
    else:
        if base_dir is not None:
            tried.append(base_dir / path)
        tried.append(SHIPPED_DIR / path)
    for p in tried:
        if p.is_file():
            return p.resolve()
    where = ", ".join(str(p) for p in tried)
    if not path.is_absolute() and base_dir is None:
        where = f"beside the rig file, and for {where}"
    raise DescriptionError(f"{key}: {name}: no such device description (looked {where})")


@lru_cache(maxsize=64)
def _parsed(path: str, mtime_ns: int, node_id: int) -> ObjectDictionary:
    try:
        return import_od(path, node_id)
    except Exception as exc:  # noqa: BLE001 - configparser/ValueError/KeyError from the parser
        raise DescriptionError(
            f"{path}: not a device description canopen can read ({type(exc).__name__}: {exc})"
        ) from None


def _shared_od(path: Path | str, node_id: int) -> ObjectDictionary:
    """The cached parse itself: for reading only."""
    p = Path(path)
    try:
        mtime = p.stat().st_mtime_ns
    except OSError as exc:
        raise DescriptionError(f"{p}: cannot read ({exc.strerror})") from None
    return _parsed(str(p), mtime, node_id)


def _keyed_od(path: Path, node_id: int, key: str) -> ObjectDictionary:
    """`_shared_od`, its error prefixed with the rig key that named the file."""
    try:
        return _shared_od(path, node_id)
    except DescriptionError as exc:
        raise DescriptionError(f"{key}.eds: {exc}") from None


def load_od(path: Path | str, node_id: int) -> ObjectDictionary:
    """The object dictionary of an EDS/DCF with $NODEID as `node_id`: a fresh object each
    call (a node's SDO server keeps its own values; the parse is cached)."""
    return copy.deepcopy(_shared_od(path, node_id))


@dataclass(frozen=True, slots=True)
class Identity:
    """What 0x1018:1..3 must read; None: not compared."""

    vendor_id: int | None
    product_code: int | None
    revision: int | None


@dataclass(frozen=True, slots=True)
class Write:
    """One SDO download of a device's bring-up (or, in `expects`, one upload to compare)."""

    index: int
    sub: int
    value: Value
    name: str

    @property
    def ref(self) -> str:
        return ref_text(self.index, self.sub)


@dataclass(frozen=True, slots=True)
class PdoLayout:
    """One PDO as mapped: its objects in order, its struct format, COB-id, and the slots of
    the objects the bench reads or writes (-1: not mapped); `constants` holds the value sent
    for each slot (an object the bench does not drive goes out at its configured value)."""

    objects: tuple[MappedObject, ...]
    format: str
    cob_id: int
    slots: dict[str, int]
    constants: tuple[Value, ...]

    @property
    def size(self) -> int:
        return sum(o.bits for o in self.objects) // 8

    def slot(self, role: str) -> int:
        return self.slots.get(role, -1)

    def offset(self, role: str) -> int:
        """The byte offset of a role's object in the payload (-1: not mapped)."""
        slot = self.slot(role)
        if slot < 0:
            return -1
        return sum(o.bits for o in self.objects[:slot]) // 8


@dataclass(frozen=True)
class Description:
    """One device of the rig: its description file, what it must identify as, the PDOs it
    speaks, how their values become SI, and the SDO writes that configure it."""

    name: str
    path: Path
    node_id: int
    device_type: int | None
    identity: Identity
    tpdo: PdoLayout  # device -> bench (sensor process data, valve status)
    rpdo: PdoLayout | None  # bench -> device (the valve's set-point)
    scale: LinearScale | None  # a sensor's process value
    current: CurrentScale | None  # the valve's +-16384 = +-rated current
    status_coding: str  # the valve's status word: "cia408" (0x6041) or "ehs" (0x2041)
    writes: tuple[Write, ...]
    expects: tuple[Write, ...]
    values: tuple[tuple[tuple[int, int], Value], ...]  # configured value of every object set
    guarded: frozenset[tuple[int, int]]  # objects no tool may write: they arm or steer it

    def od(self) -> ObjectDictionary:
        return load_od(self.path, self.node_id)

    def shared_od(self) -> ObjectDictionary:
        """The cached parse `od` copies: for reading its shape (which objects exist) only."""
        return _shared_od(self.path, self.node_id)

    def is_guarded(self, index: int, sub: int) -> bool:
        """An object no tool may write outside a run: one that arms or steers the device (the
        valve's control word, set-point, device mode, local, hold set-point, its RPDOs)."""
        return (index, sub) in self.guarded or (
            self.rpdo is not None and RPDO_COMM <= index < TPDO_COMM
        )

    def over_ethercat(self) -> Description:
        """The device as its EtherCAT slave carries it: its process data is the slave's fixed
        PDOs (its ESI, checked by drivers.ethercat.map_slaves), so the CAN PDO communication
        and mapping objects (0x1400..0x1BFF) are neither written nor read back by the
        bring-up; every other setting is, over CoE."""

        def kept(index: int) -> bool:
            return not RPDO_COMM <= index < PDO_OBJECTS_END

        return replace(
            self,
            writes=tuple(w for w in self.writes if kept(w.index)),
            expects=tuple(w for w in self.expects if kept(w.index)),
            values=tuple((k, v) for k, v in self.values if kept(k[0])),
        )

    def final_values(self) -> dict[tuple[int, int], Value]:
        """What each object the bench writes or relies on must read after bring-up."""
        out = dict(self.values)
        for w in (*self.writes, *self.expects):
            out[(w.index, w.sub)] = w.value
        return out


class _Values:
    """An object dictionary's configured values with the rig file's overrides on top."""

    def __init__(
        self, od: ObjectDictionary, path: Path, key: str, overrides: dict[tuple[int, int], Value]
    ):
        self.od, self.path, self.key, self.overrides = od, path, key, overrides

    def has(self, index: int, sub: int = 0) -> bool:
        return variable(self.od, index, sub) is not None

    def get(self, index: int, sub: int = 0) -> Value:
        if (index, sub) in self.overrides:
            return self.overrides[(index, sub)]
        var = variable(self.od, index, sub)
        if var is None:
            raise DescriptionError(
                f"{self.key}: {ref_text(index, sub)} is not an object of {self.path}"
            )
        value = value_of(var)
        if not isinstance(value, int | float) or isinstance(value, bool):
            raise DescriptionError(
                f"{self.key}: {ref_text(index, sub)} ({var.name}) in {self.path} has no value"
            )
        return value

    def writable(self, index: int, sub: int = 0) -> bool:
        var = variable(self.od, index, sub)
        return var is not None and var.writable

    def check_value(self, index: int, sub: int, value: Value) -> None:
        """A rig-file value the object's data type can hold (as canopen encodes it)."""
        var = variable(self.od, index, sub)
        if var is None:
            return
        label = f"{self.key}.parameters: {ref_text(index, sub)} ({var.name}) in {self.path}"
        code = var.data_type or 0
        name = DATA_TYPES[code][0] if code in DATA_TYPES else f"data type 0x{code:04X}"
        if var.data_type not in FLOAT_TYPES and not isinstance(value, int):
            raise DescriptionError(f"{label}: {value!r} is not an integer, and it is {name}")
        try:
            var.encode_raw(value)
        except (struct.error, ValueError, TypeError, OverflowError):
            raise DescriptionError(f"{label}: {value!r} does not fit {name}") from None


def _identity(od: ObjectDictionary, given: Identity | None) -> Identity:
    info = od.device_information

    def nz(v: object) -> int | None:
        return v if isinstance(v, int) and v else None

    eds = Identity(nz(info.vendor_number), nz(info.product_number), nz(info.revision_number))
    if given is None:
        return eds
    return Identity(
        given.vendor_id if given.vendor_id is not None else eds.vendor_id,
        given.product_code if given.product_code is not None else eds.product_code,
        given.revision if given.revision is not None else eds.revision,
    )


def _pdo(
    vals: _Values,
    refs: list[tuple[int, int]] | None,
    comm: int,
    mapping: int,
    cob_id: int | None,
    roles: dict[tuple[int, int], str],
    what: str,
) -> PdoLayout:
    od, path = vals.od, vals.path
    if refs is None:
        refs = default_mapping(od, mapping, path, what)
    objects = resolve(od, refs, path, what)
    if cob_id is None:
        cob = vals.get(comm, 1)
        if not isinstance(cob, int):
            raise DescriptionError(f"{what}: {ref_text(comm, 1)} in {path}: no COB-id")
        cob_id = cob & 0x7FF
    slots: dict[str, int] = {}
    for i, o in enumerate(objects):
        role = roles.get((o.index, o.sub)) or roles.get((o.index, -1))
        if role is None:
            continue
        if role in slots:
            raise DescriptionError(
                f"{what}: {o.ref} and {objects[slots[role]].ref} are both the {role} ({path})"
            )
        slots[role] = i
    constants = tuple(
        0
        if (o.index, o.sub) in roles or (o.index, -1) in roles
        else (float(vals.get(o.index, o.sub)) if o.is_float else int(vals.get(o.index, o.sub)))
        for o in objects
    )
    return PdoLayout(objects, struct_format(objects), cob_id, slots, constants)


def _pdo_writes(
    vals: _Values, pdo: PdoLayout, comm: int, mapping: int, kind: str, transmission: int
) -> list[Write]:
    """CiA 301's order for remapping a PDO: COB-id invalid, mapping cleared, entries, count,
    transmission type, COB-id valid."""
    cob = pdo.cob_id
    out = [Write(comm, 1, cob | COB_ID_INVALID, f"{kind} COB-id (invalid while mapping)")]
    out.append(Write(mapping, 0, 0, f"{kind} mapping: number of entries (cleared)"))
    for i, o in enumerate(pdo.objects, 1):
        out.append(Write(mapping, i, mapping_entry(o), f"{kind} mapping entry {i}: {o.ref}"))
    out.append(Write(mapping, 0, len(pdo.objects), f"{kind} mapping: number of entries"))
    if vals.has(comm, 2):
        out.append(Write(comm, 2, transmission, f"{kind} transmission type"))
    out.append(Write(comm, 1, cob, f"{kind} COB-id"))
    return out


def _parameters(given: dict[str, Value], key: str) -> dict[tuple[int, int], Value]:
    out: dict[tuple[int, int], Value] = {}
    spelled: dict[tuple[int, int], str] = {}
    for text, value in given.items():
        try:
            ref = parse_ref(text)
        except ValueError as exc:
            raise DescriptionError(f"{key}.parameters: {exc}") from None
        if ref in out:
            raise DescriptionError(
                f"{key}.parameters: {text!r} and {spelled[ref]!r} are the same object "
                f"{ref_text(*ref)}"
            )
        out[ref], spelled[ref] = value, text
    return out


_COMMON_OWNED = {
    DEVICE_TYPE: "0x1000 is read and compared, not written",
    IDENTITY: "the identity is the entry's `identity` key (read and compared)",
    HEARTBEAT_PRODUCER: "the producer heartbeat time is the entry's heartbeat_ms",
    HEARTBEAT_CONSUMER: "the consumer heartbeat time is the valve's heartbeat_consumer_ms",
}


def _other_pdos_off(vals: _Values) -> list[Write]:
    """PDOs 2..4 the EDS has switched off (COB-id bit 31), so that no frame the bench did not
    configure (the Moog RPDO4 at 0x500 + node, which carries the control word) is taken or
    sent."""
    out = []
    for comm, kind in ((RPDO_COMM, "RPDO"), (TPDO_COMM, "TPDO")):
        for n in range(1, 4):
            if vals.has(comm + n, 1):
                cob = vals.get(comm + n, 1)
                if isinstance(cob, int) and not cob & COB_ID_INVALID:
                    out.append(
                        Write(comm + n, 1, cob | COB_ID_INVALID, f"{kind}{n + 1} COB-id: off")
                    )
    return out


def _setting(vals: _Values, index: int, sub: int, value: Value, name: str) -> tuple[Write, bool]:
    """A value the bench relies on: written if the object is writable, else read and compared
    (True: a write)."""
    return Write(index, sub, value, name), vals.writable(index, sub)


def _ai_scale(vals: _Values, obj: MappedObject, sensor: str) -> tuple[LinearScale, list[Write]]:
    """CiA 404: SI per raw value from the channel's unit (CiA 303-2) and decimal digits."""
    ch, where = obj.sub, f"{vals.key}: {obj.ref} ({obj.name}) in {vals.path}"
    unit = int(vals.get(AI_UNIT, ch))
    prefix = (unit >> 24) & 0xFF
    prefix = prefix - 256 if prefix > 127 else prefix
    code = (unit >> 16) & 0xFF
    si, units = SENSOR_UNITS[sensor]
    if code not in units or unit & 0xFFFF:
        accepted = ", ".join(f"0x{c:02X} ({UNIT_NAMES[c]})" for c in units)
        raise DescriptionError(
            f"{where}: unit {ref_text(AI_UNIT, ch)} = 0x{unit:08X} (CiA 303-2 unit code "
            f"0x{code:02X}) cannot be turned into {si} for {sensor}: expected unit code "
            f"{accepted} in byte 2, a power-of-ten prefix in byte 3, bytes 0..1 zero"
        )
    settings = [(AI_UNIT, ch, unit, "AI physical unit PV")]
    decimals = 0
    if not obj.is_float:
        decimals = int(vals.get(AI_DECIMALS, ch))
        if not 0 <= decimals <= 9:
            raise DescriptionError(f"{where}: decimal digits {decimals}, expected 0..9")
        settings.append((AI_DECIMALS, ch, decimals, "AI decimal digits PV"))
    exponent, factor = prefix - decimals, units[code]
    per_raw, raw_per = factor * 10.0**exponent, 10.0**-exponent / factor
    if obj.is_float:
        scale = LinearScale.real(per_raw, raw_per)
    else:
        lo, hi = obj.limits()
        scale = LinearScale.integer(per_raw, raw_per, lo, hi, obj.bits)
    return scale, [Write(i, s, v, n) for i, s, v, n in settings]


def describe_sensor(
    name: str,
    eds: str,
    node_id: int,
    cob_id: int | None,
    pdo: list[tuple[int, int]] | None,
    parameters: dict[str, Value],
    adc: tuple[float, float, int] | None,
    identity: Identity | None,
    heartbeat_ms: int,
) -> Description:
    """A transducer's description; `adc` = the rig file's (range_min, range_max, bits)."""
    key = f"sensors.{name}"
    path = find_description(eds, key=f"{key}.eds")
    od = _keyed_od(path, node_id, key)
    overrides = _parameters(parameters, key)
    vals = _Values(od, path, key, overrides)
    roles = {(EHS_COUNTS, 0): "value", (EHS_STATUS, 0): "status", (EHS_COUNTER, 0): "counter"}
    roles.update({(i, -1): "value" for i in AI_PV})
    tpdo = _pdo(vals, pdo, TPDO_COMM, TPDO_MAP, cob_id, roles, f"{key}.pdo")
    if tpdo.slot("value") < 0:
        raise DescriptionError(
            f"{key}.pdo: the mapping has no process value (one of "
            f"{ref_text(EHS_COUNTS, 0)}, {', '.join(f'0x{i:04X}:N' for i in AI_PV)}) ({path})"
        )
    value_obj = tpdo.objects[tpdo.slot("value")]
    settings: list[Write]
    if value_obj.index == EHS_COUNTS:
        if adc is not None:
            for index, v in zip((EHS_RANGE_MIN, EHS_RANGE_MAX, EHS_BITS), adc, strict=True):
                if (index, 0) in overrides:
                    raise DescriptionError(
                        f"{key}: give range_min/range_max/bits or parameters "
                        f"{ref_text(index, 0)}, not both"
                    )
                overrides[(index, 0)] = v
        lo, hi = float(vals.get(EHS_RANGE_MIN)), float(vals.get(EHS_RANGE_MAX))
        bits = int(vals.get(EHS_BITS))
        if not hi > lo or not math.isfinite(lo) or not math.isfinite(hi):
            raise DescriptionError(
                f"{key}: the range {ref_text(EHS_RANGE_MIN, 0)} .. {ref_text(EHS_RANGE_MAX, 0)} "
                f"of {path} is [{lo:g}, {hi:g}]: range_max must be greater than range_min"
            )
        if not 1 <= bits <= value_obj.bits:
            raise DescriptionError(
                f"{key}: bits {ref_text(EHS_BITS, 0)} = {bits}, expected 1..{value_obj.bits} "
                f"({value_obj.ref} is {value_obj.type_name} in {path})"
            )
        scale = LinearScale.adc(lo, hi, bits)
        settings = [
            Write(EHS_RANGE_MIN, 0, lo, "range min"),
            Write(EHS_RANGE_MAX, 0, hi, "range max"),
            Write(EHS_BITS, 0, bits, "ADC bits"),
        ]
    else:
        if adc is not None:
            raise DescriptionError(
                f"{key}: range_min/range_max/bits are for the bench's own ADC layout "
                f"(ehs_sensor.eds); {value_obj.ref} ({value_obj.name}) is scaled by its unit "
                f"and decimal-digit objects ({path})"
            )
        scale, settings = _ai_scale(vals, value_obj, name)
    return _finish(
        name,
        path,
        node_id,
        vals,
        identity,
        tpdo,
        None,
        scale,
        None,
        "",
        heartbeat_ms,
        [*_pdo_writes(vals, tpdo, TPDO_COMM, TPDO_MAP, "TPDO1", 1)],
        settings,
        {},
    )


def describe_valve(
    eds: str,
    node_id: int,
    setpoint_cob_id: int | None,
    status_cob_id: int | None,
    rpdo: list[tuple[int, int]] | None,
    pdo: list[tuple[int, int]] | None,
    parameters: dict[str, Value],
    identity: Identity | None,
    rated_current_ma: float,
    heartbeat_ms: int,
    consumer: tuple[int, int] | None,
) -> Description:
    """The servo-valve amplifier's description; `consumer` = (master node, consumer time ms)."""
    key = "valve"
    path = find_description(eds, key=f"{key}.eds")
    od = _keyed_od(path, node_id, key)
    vals = _Values(od, path, key, _parameters(parameters, key))
    rx = _pdo(
        vals,
        rpdo,
        RPDO_COMM,
        RPDO_MAP,
        setpoint_cob_id,
        {(CONTROL_WORD, 0): "control", SETPOINT: "setpoint"},
        f"{key}.rpdo",
    )
    tx = _pdo(
        vals,
        pdo,
        TPDO_COMM,
        TPDO_MAP,
        status_cob_id,
        {
            (STATUS_WORD, 0): "status",
            (EHS_STATUS_WORD, 0): "status",
            ACTUAL: "actual",
            (EHS_COUNTER, 0): "counter",
        },
        f"{key}.pdo",
    )
    for layout, role, obj in (
        (rx, "control", f"{ref_text(CONTROL_WORD, 0)} (control word)"),
        (rx, "setpoint", f"{ref_text(*SETPOINT)} (set-point)"),
        (
            tx,
            "status",
            f"{ref_text(STATUS_WORD, 0)} or {ref_text(EHS_STATUS_WORD, 0)} (status word)",
        ),
    ):
        if layout.slot(role) < 0:
            which = "rpdo" if layout is rx else "pdo"
            raise DescriptionError(f"{key}.{which}: the mapping has no {obj} ({path})")
    for layout, role in ((rx, "setpoint"), (tx, "actual")):
        slot = layout.slot(role)
        if slot >= 0 and layout.objects[slot].type_name != "INTEGER16":
            o = layout.objects[slot]
            raise DescriptionError(
                f"{key}: {o.ref} ({o.name}) is {o.type_name}; the bench drives it as CiA 408's "
                f"INTEGER16 (+-16384 = +-100 % = rated current) ({path})"
            )
    status_obj = tx.objects[tx.slot("status")]
    coding = "ehs" if status_obj.index == EHS_STATUS_WORD else "cia408"
    settings: list[Write] = []
    if vals.has(DEVICE_MODE):
        settings.append(Write(DEVICE_MODE, 0, DEVICE_MODE_BUS, "device mode: set-point via bus"))
    if vals.has(LOCAL):
        settings.append(Write(LOCAL, 0, 0, "local: control word from the bus"))
    if vals.has(*HOLD_SETPOINT):  # HOLD and FAULT_HOLD drive the null: the spool centred
        settings.append(Write(*HOLD_SETPOINT, 0, "hold set-point: the null"))
    if vals.has(*REFERENCE_VALUE):  # the set-point's 100 %, which the bench takes as rated
        settings.append(Write(*REFERENCE_VALUE, FULL_SCALE, "reference value: 16384 = 100 %"))
    if consumer is not None:
        master, ms = consumer
        if not vals.has(HEARTBEAT_CONSUMER, 1):
            raise DescriptionError(
                f"{key}.heartbeat_consumer_ms: {path} has no consumer heartbeat time "
                f"{ref_text(HEARTBEAT_CONSUMER, 1)}"
            )
        settings.append(
            Write(HEARTBEAT_CONSUMER, 1, master << 16 | ms, "consumer heartbeat time (master)")
        )
    writes = [
        *_pdo_writes(vals, rx, RPDO_COMM, RPDO_MAP, "RPDO1", 0xFF),
        *_pdo_writes(vals, tx, TPDO_COMM, TPDO_MAP, "TPDO1", 1),
        *_other_pdos_off(vals),
    ]
    owned = {
        **{
            (o.index, o.sub): "the set-point RPDO carries it: the run drives it" for o in rx.objects
        },
        (CONTROL_WORD, 0): "the control word is the run's: the supervisor arms the valve",
        (DEVICE_MODE, 0): "the bench sets the device mode to 1 (set-point via bus)",
        (LOCAL, 0): "the bench sets 0x604F to 0 (control word from the bus)",
        HOLD_SETPOINT: "HOLD is the null (0); correct a null offset with 0x6324:1",
    }
    return _finish(
        key,
        path,
        node_id,
        vals,
        identity,
        tx,
        rx,
        None,
        CurrentScale(rated_current_ma),
        coding,
        heartbeat_ms,
        writes,
        settings,
        owned,
    )


def _finish(
    name: str,
    path: Path,
    node_id: int,
    vals: _Values,
    identity: Identity | None,
    tpdo: PdoLayout,
    rpdo: PdoLayout | None,
    scale: LinearScale | None,
    current: CurrentScale | None,
    coding: str,
    heartbeat_ms: int,
    writes: list[Write],
    settings: list[Write],
    owned: dict[tuple[int, int], str],
) -> Description:
    """The description, once the rig file's `parameters` are checked: none may name an object
    the bench sets from another key or that arms or steers the device (`owned`), and each value
    must fit its object's data type."""
    for (index, sub), value in vals.overrides.items():
        why = owned.get((index, sub)) or _COMMON_OWNED.get(index)
        if why is None and index in PDO_OBJECTS:
            why = "the PDOs are the entry's pdo / rpdo and COB-id keys"
        if why is not None:
            raise DescriptionError(
                f"{vals.key}.parameters: {ref_text(index, sub)} cannot be set here: {why}"
            )
        vals.check_value(index, sub, value)
    if not vals.has(HEARTBEAT_PRODUCER):
        raise DescriptionError(
            f"{vals.key}: {path} has no producer heartbeat time {ref_text(HEARTBEAT_PRODUCER, 0)}"
        )
    settings = [Write(HEARTBEAT_PRODUCER, 0, heartbeat_ms, "producer heartbeat time"), *settings]
    seen = {(s.index, s.sub) for s in settings}
    for (index, sub), value in vals.overrides.items():
        if (index, sub) not in seen and variable(vals.od, index, sub) is None:
            raise DescriptionError(
                f"{vals.key}.parameters: {ref_text(index, sub)} is not an object of {path}"
            )
        if (index, sub) not in seen:
            settings.append(Write(index, sub, value, object_name(vals.od, index, sub)))
    writes += [s for s in settings if vals.writable(s.index, s.sub)]
    expects = tuple(s for s in settings if not vals.writable(s.index, s.sub))
    for e in expects:  # a read-only object must already hold what the bench relies on
        var = variable(vals.od, e.index, e.sub)
        if var is not None and (e.index, e.sub) in vals.overrides:
            raise DescriptionError(
                f"{vals.key}.parameters: {e.ref} ({var.name}) is read-only in {path}; "
                "the bench cannot set it"
            )
    type_var = variable(vals.od, DEVICE_TYPE, 0)
    device_type = value_of(type_var) if type_var is not None else None
    values = tuple(((w.index, w.sub), w.value) for w in (*writes, *expects))
    guarded = frozenset(owned)
    return Description(
        name,
        path,
        node_id,
        device_type if isinstance(device_type, int) else None,
        _identity(vals.od, identity),
        tpdo,
        rpdo,
        scale,
        current,
        coding,
        tuple(writes),
        expects,
        values,
        guarded,
    )

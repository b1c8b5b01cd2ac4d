"""The twins' object dictionaries, served by SDO: one `canopen.LocalNode` per device twin.

Each twin of sim_target.twins gets a node (`SensorNode`, `ValveNode`) built from its device
description (the EDS): the objects start at the EDS defaults overridden by the values the rig
file configures (`Description.final_values()`: the device powers up as if its DCF had been
applied, so a correct bring-up's writes change nothing and its read-backs match). canopen's
SdoServer answers expedited and segmented uploads and downloads; the target (SimTarget) hands it
the requests (0x600 + node, `SimNetwork.notify`) and the answers (0x580 + node) go out through
the target's own send path, so fault injection and the bench's log see them.

canopen runs nothing of its own here: no notifier thread, no timer, no NMT. The LocalNode's
NmtSlave is not subscribed (NMT is the twins' `NmtSlave`, on the target's clock) and its 0x1017
write callback, which would start a wall-clock heartbeat thread, is removed; `SimNetwork` refuses
periodic tasks outright.

What the objects do (SDO abort codes as canopen's SdoAbortedError has them):

- read-only, missing object or sub-index, wrong length: canopen's own checks (0x06010002,
  0x06020000, 0x06090011, 0x06070010); an EDS LowLimit / HighLimit: 0x06090032 / 0x06090031.
- dynamic objects are read live from the twin (read callbacks): the valve's control word
  0x6040, status words 0x6041 (CiA 408) and 0x2041 (the bench's), set-point 0x6300:1, actual
  value 0x6301:1, frame counter 0x2102, error register 0x1001; a sensor's mapped process data
  (0x2100..0x2102, 0x6130 / 0x7130 / 0x9130, ...) as its last frame carried it, and a CiA 404
  process value that is not mapped as the last frame's sample in that object's resolution.
- 0x1017 producer heartbeat time: the twin's heartbeat period; the next heartbeat is one new
  period after the write (on the target's clock; 0 = none). A write of the value held changes
  nothing.
- 0x1016:1 consumer heartbeat time (valve): node (bits 16..23) and time (bits 0..15) the
  amplifier watches; reserved bits 24..31 or a node beyond 127: 0x06090030. Sensors consume no
  heartbeat: a non-zero entry aborts 0x06090030.
- PDO communication (0x14xx / 0x18xx): COB-id bits 0..10 (11-bit ids only: bit 29 set aborts,
  as does an id CiA 301 restricts), bit 31 PDO not valid (the twin sends / takes no PDO then);
  the id cannot change while the PDO exists (0x06090030, as the P+F PGV manual puts it: "Cannot
  be changed when PDO is currently present"). Transmission type: a TPDO goes out on every SYNC
  (1 only); an RPDO acts when it comes (0..240, 254, 255). Only PDO1 is the twin's: making
  another PDO valid aborts 0x06090030.
- PDO mapping (0x16xx / 0x1Axx), the CiA 301 procedure (PDO not valid, sub 0 = 0, entries,
  sub 0 = n, PDO valid): a change while the PDO exists, or an entry written while sub 0 is not
  0, aborts 0x08000022 (device state; Turck BL20 manual, "Write access to Sub-indices 1 to 64 is
  only possible if sub-index 0 is written with value 0"); an entry naming no object 0x06020000,
  an object that is not PDO-mappable (or not readable for a TPDO, not writable for an RPDO) or
  a bit length that is not its data type's 0x06040041; sub 0 = n whose entries exceed 8 bytes
  0x06040042, beyond the entries there are 0x06090030. At sub 0 = n the new mapping is compiled
  by the bench's own description compiler (drivers.description, as a rig file naming that
  mapping would be) and the twin's frames follow it; a mapping the device cannot run on (no
  process value, no status word, ...) aborts 0x06040043.
- scaling objects (ehs sensor 0x2110..0x2112, CiA 404 unit 0x6131 and decimal digits 0x6132):
  the twin's codec is compiled again with them; a range with max <= min 0x06090036, anything
  else the compiler refuses (ADC bits, a unit that is not the quantity's) 0x06090030.
- valve 0x6042 device mode: 1 (set-point via bus) only, 0x06090030 otherwise. Writes of 0x6040
  and 0x6300:1 act as the RPDO would, in NMT OPERATIONAL only (0x08000022 otherwise: the twin
  is DISABLED outside OPERATIONAL).
- the target's `refuse` knob: writes to one object of a device abort 0x08000020 (data cannot
  be transferred or stored to the application), for the bench's "a device that does not accept
  a configured parameter refuses the run".

NMT reset communication sets 0x1000..0x1FFF back to their power-up values, reset node every
object, and the twin's state follows them again (`reset`).
"""

from __future__ import annotations

import struct
from collections.abc import Callable, Mapping, Sequence
from functools import partial
from typing import Any

import canopen
from canopen.objectdictionary import ObjectDictionary, ODVariable

from drivers.codec import SensorCodec, ValveCodec
from drivers.description import (
    ACTUAL,
    AI_DECIMALS,
    AI_PV,
    AI_UNIT,
    CONTROL_WORD,
    DEVICE_MODE,
    DEVICE_MODE_BUS,
    EHS_BITS,
    EHS_COUNTER,
    EHS_RANGE_MAX,
    EHS_RANGE_MIN,
    EHS_STATUS_WORD,
    SETPOINT,
    STATUS_WORD,
    Description,
    describe_sensor,
    describe_valve,
)
from drivers.mapping import DescriptionError
from drivers.protocol import (
    STATUS_CODINGS,
    ControlWord,
    NmtState,
    error_register,
)
from drivers.scaling import LinearScale
from sim_target.twins import NmtSlave, SensorTwin, ValveAmplifierTwin

Value = int | float | str | bytes
Key = tuple[int, int]


# SDO abort codes (CiA 301) the twins raise themselves
ABORT_NO_OBJECT = 0x06020000
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_LENGTH = 0x06040042
ABORT_INCOMPATIBLE = 0x06040043
ABORT_RANGE = 0x06090030
ABORT_TOO_HIGH = 0x06090031
ABORT_TOO_LOW = 0x06090032
ABORT_MAX_BELOW_MIN = 0x06090036
ABORT_REFUSED = 0x08000020
ABORT_DEVICE_STATE = 0x08000022

RPDO_COMM, RPDO_MAP, TPDO_COMM, TPDO_MAP = 0x1400, 0x1600, 0x1800, 0x1A00
PDO_COUNT = 0x200  # CiA 301: 512 PDOs of each direction
PDO_MAX_BITS = 64
COB_INVALID = 0x8000_0000  # PDO COB-id bit 31: the PDO does not exist
COB_EXTENDED = 0x2000_0000  # bit 29: a 29-bit CAN-id
COB_ID_MASK = 0x1FFF_FFFF
# CiA 301 restricted CAN-ids (NMT, SYNC/EMCY, TIME, SDO, heartbeat, LSS, ...): no PDO on these.
# As CiA 301 v4.2 lists them (the spec text is not in the corpus here; vendor tables agree on
# SDO 0x580..0x67F, heartbeat 0x700..0x77F and LSS 0x7E4/0x7E5, e.g. the CSM FAQ 0237).
_RESTRICTED = (
    (0x000, 0x000),
    (0x001, 0x07F),
    (0x101, 0x180),
    (0x581, 0x5FF),
    (0x601, 0x67F),
    (0x6E0, 0x6FF),
    (0x701, 0x77F),
    (0x780, 0x7FF),
)
TPDO_EVERY_SYNC = 1
RPDO_TYPES = frozenset((*range(0, 241), 254, 255))

_R = int(ControlWord.RESET)
_STRUCTS = canopen.objectdictionary.ODVariable.STRUCT_TYPES


def abort(code: int) -> canopen.SdoAbortedError:
    return canopen.SdoAbortedError(code)


class SimNetwork(canopen.Network):
    """canopen's view of the simulated bus: the target feeds it the SDO requests (`notify`), and
    what the servers answer goes to `send(cob_id, payload)`, the target's send path. No bus, no
    notifier thread, no periodic tasks."""

    def __init__(self, send: Callable[[int, bytes], None]) -> None:
        super().__init__(None)
        self._send = send

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        self._send(can_id, bytes(data))

    def send_periodic(
        self, can_id: int, data: bytes, period: float, remote: bool = False
    ) -> canopen.network.PeriodicMessageTask:
        raise RuntimeError(
            "the simulated nodes send nothing on the wall clock (heartbeats are the twins')"
        )

    def serve(self, node: canopen.LocalNode) -> None:
        """Answer SDO requests to `node` (only that: no NMT subscription)."""
        node.sdo.network = self
        self.subscribe(node.sdo.rx_cobid, node.sdo.on_request)


class _LocalNode(canopen.LocalNode):
    """A LocalNode without canopen's NMT write hook (0x1017 would start a heartbeat thread)."""

    def __init__(self, node_id: int, od: ObjectDictionary) -> None:
        super().__init__(node_id, od)
        self._write_callbacks.clear()


def _restricted(can_id: int) -> bool:
    return any(lo <= can_id <= hi for lo, hi in _RESTRICTED)


# Which objects an object dictionary has never changes with a node's SDO traffic, so a twin's
# probes (every PDO record, every sub of an array) are answered once per parse of its EDS: by
# the id of the cached parse (`shape`), kept referenced here so that the id is not reused.
_PRESENT: dict[int, tuple[ObjectDictionary, dict[Key, bool]]] = {}


def _present_of(shape: ObjectDictionary | None) -> dict[Key, bool]:
    """The probe answers shared by every twin of the parse `shape` (none given: its own)."""
    if shape is None:
        return {}
    entry = _PRESENT.get(id(shape))
    if entry is None or entry[0] is not shape:
        if len(_PRESENT) >= 256:  # EDS files edited again and again in one process
            _PRESENT.clear()
        entry = _PRESENT[id(shape)] = (shape, {})
    return entry[1]


class TwinNode:
    """A twin's object dictionary as an SDO server, and what its objects mean to the twin.

    `readers` give dynamic objects their live value; `writers` check a written value against
    what the device can take (raising SdoAbortedError) and apply it. A writer sees the new value
    stored already (so it can read its siblings as they will be) and gets (new, old); an abort
    puts the old value back. `clock` is the target's clock (ns), `changed` tells the target to
    re-read what it caches of the twins (heartbeat instants, PDO routing).
    """

    def __init__(
        self,
        name: str,
        nmt: NmtSlave,
        od: ObjectDictionary,
        values: Mapping[Key, Value],
        network: SimNetwork,
        clock: Callable[[], int],
        changed: Callable[[], None],
        refuse: Key | None = None,
        shape: ObjectDictionary | None = None,
    ) -> None:
        self.name = name
        self.nmt = nmt
        self._present = _present_of(shape)
        self.node_id = nmt.node_id
        self.od = od
        self.clock = clock
        self.changed = changed
        self.refuse = refuse
        self.local = local = _LocalNode(nmt.node_id, od)
        self.store = local.data_store
        self.readers: dict[Key, Callable[[], Value | None]] = {}
        self.writers: dict[Key, Callable[[Any, Any], None]] = {}
        for (index, sub), value in values.items():
            self.store.setdefault(index, {})[sub] = self.var(index, sub).encode_raw(value)
        self._power_up = {index: dict(subs) for index, subs in self.store.items()}
        local.add_read_callback(self._on_read)
        local.add_write_callback(self._on_write)
        network.serve(local)
        self.tpdo_valid = self.rpdo_valid = False
        self.tpdo_cob_id = self.rpdo_cob_id = -1
        self.writers[(0x1017, 0)] = self._write_heartbeat_time
        if self.has(0x1016, 1):
            self.writers[(0x1016, 1)] = self._write_consumer
        self._pdo_objects()

    # -- the object dictionary ------------------------------------------------------------
    def find(self, index: int, sub: int = 0) -> ODVariable | None:
        """The object at index:sub (a VAR at sub 0, or a record's / array's entry), if any."""
        try:
            return self.od.get_variable(index, sub)
        except (KeyError, TypeError):
            return None

    def var(self, index: int, sub: int) -> ODVariable:
        """The object at index:sub; KeyError naming it and the device if the EDS lacks it."""
        var = self.find(index, sub)
        if var is None:
            raise KeyError(f"{self.name} (node {self.node_id}): no object 0x{index:04X}:{sub}")
        return var

    def has(self, index: int, sub: int = 0) -> bool:
        key = (index, sub)
        hit = self._present.get(key)
        if hit is None:
            hit = self._present[key] = self.find(index, sub) is not None
        return hit

    def stored(self, index: int, sub: int = 0) -> Any:
        """An object's held value (as written, else the EDS default), readers not asked."""
        var = self.var(index, sub)
        data = self.store.get(index, {}).get(sub)
        if data is not None:
            return var.decode_raw(data)
        return var.value if var.value is not None else var.default

    def value(self, index: int, sub: int = 0) -> Any:
        """What an SDO upload of index:sub reads now (dynamic objects included)."""
        return self.var(index, sub).decode_raw(self.local.get_data(index, sub))

    def _on_read(self, index: int, subindex: int, od: ODVariable, **_: Any) -> Value | None:
        reader = self.readers.get((index, subindex))
        return reader() if reader is not None else None

    def _on_write(self, index: int, subindex: int, od: ODVariable, data: bytes, **_: Any) -> None:
        key = (index, subindex)
        if key == self.refuse:
            raise abort(ABORT_REFUSED)
        new = od.decode_raw(data)
        if isinstance(new, int | float):
            if od.min is not None and new < od.min:
                raise abort(ABORT_TOO_LOW)
            if od.max is not None and new > od.max:
                raise abort(ABORT_TOO_HIGH)
        writer = self.writers.get(key)
        if writer is None:
            return  # a parameter the twin has no use for: stored by canopen, no effect
        old = self.stored(index, subindex)
        subs = self.store.setdefault(index, {})
        before = subs.get(subindex)
        subs[subindex] = bytes(data)
        try:
            writer(new, old)
        except canopen.SdoAbortedError:
            if before is None:
                del subs[subindex]
            else:
                subs[subindex] = before
            raise

    # -- NMT reset --------------------------------------------------------------------------
    def reset(self, application: bool) -> None:
        """NMT reset: communication objects (0x1000..0x1FFF), and with `application` (reset
        node) all objects, back to their power-up values; the twin follows them."""
        lo, hi = (0, 0xFFFF) if application else (0x1000, 0x1FFF)
        for index in [i for i in self.store if lo <= i <= hi]:
            del self.store[index]
        for index, subs in self._power_up.items():
            if lo <= index <= hi:
                self.store[index] = dict(subs)
        self.follow()
        self.changed()

    def follow(self) -> None:
        """Set the twin's state from the objects (at construction and after a reset; the
        caller tells the target)."""
        self.nmt.period_ns = int(self.stored(0x1017)) * 1_000_000
        for comm in self._pdos:
            self._follow_pdo(comm)

    # -- heartbeat ----------------------------------------------------------------------------
    def _write_heartbeat_time(self, new: int, old: int) -> None:
        period_ns = new * 1_000_000
        if period_ns != self.nmt.period_ns:
            self.nmt.set_period(new, self.clock())
            self.changed()

    def _write_consumer(self, new: int, old: int) -> None:
        if new:
            raise abort(ABORT_RANGE)  # this device watches no heartbeat

    # -- PDOs -------------------------------------------------------------------------------
    def _pdo_objects(self) -> None:
        """Writers for every PDO communication and mapping record in the EDS."""
        self._pdos: list[int] = []
        for comm_base, map_base in ((RPDO_COMM, RPDO_MAP), (TPDO_COMM, TPDO_MAP)):
            for n in range(PDO_COUNT):
                comm, mapping = comm_base + n, map_base + n
                if not self.has(comm, 1):
                    continue
                self._pdos.append(comm)
                self.writers[(comm, 1)] = self._cob_writer(comm, mapping)
                if self.has(comm, 2):
                    self.writers[(comm, 2)] = self._type_writer(comm)
                if self.has(mapping, 0):
                    self.writers[(mapping, 0)] = self._count_writer(comm, mapping)
                    for sub in range(1, 9):
                        if self.has(mapping, sub):
                            self.writers[(mapping, sub)] = self._entry_writer(comm, mapping)

    @staticmethod
    def _transmit(comm: int) -> bool:
        return comm >= TPDO_COMM

    own_pdos: frozenset[int] = frozenset((TPDO_COMM,))  # the PDOs the twin has (PDO1)

    def _own(self, comm: int) -> bool:
        return comm in self.own_pdos

    def _pdo_exists(self, comm: int) -> bool:
        return not int(self.stored(comm, 1)) & COB_INVALID

    def _cob_writer(self, comm: int, mapping: int) -> Callable[[int, int], None]:
        def write(new: int, old: int) -> None:
            valid = not new & COB_INVALID
            if valid:
                can_id = new & COB_ID_MASK
                if new & COB_EXTENDED or can_id > 0x7FF or _restricted(can_id):
                    raise abort(ABORT_RANGE)
                if not old & COB_INVALID and (old & COB_ID_MASK) != can_id:
                    raise abort(ABORT_RANGE)  # cannot change while the PDO exists
                if not self._own(comm):
                    raise abort(ABORT_RANGE)  # a PDO the twin does not have
            self._follow_pdo(comm)
            self.changed()

        return write

    def _type_writer(self, comm: int) -> Callable[[int, int], None]:
        def write(new: int, old: int) -> None:
            ok = new == TPDO_EVERY_SYNC if self._transmit(comm) else new in RPDO_TYPES
            if not ok:
                raise abort(ABORT_RANGE)

        return write

    def _count_writer(self, comm: int, mapping: int) -> Callable[[int, int], None]:
        def write(new: int, old: int) -> None:
            if self._pdo_exists(comm):
                raise abort(ABORT_DEVICE_STATE)
            if new > 8 or not all(self.has(mapping, s) for s in range(1, new + 1)):
                raise abort(ABORT_RANGE)
            if new:
                objs = [self._mapped(comm, int(self.stored(mapping, s))) for s in range(1, new + 1)]
                if sum(len(v) for v in objs) > PDO_MAX_BITS:
                    raise abort(ABORT_PDO_LENGTH)
                if self._own(comm):
                    self.take_mapping(comm, objs)

        return write

    def _entry_writer(self, comm: int, mapping: int) -> Callable[[int, int], None]:
        def write(new: int, old: int) -> None:
            if self._pdo_exists(comm) or self.stored(mapping, 0):
                raise abort(ABORT_DEVICE_STATE)
            if new:
                self._mapped(comm, new)

        return write

    def _mapped(self, comm: int, entry: int) -> ODVariable:
        """The object a mapping entry names, checked as CiA 301 has it."""
        index, sub, bits = entry >> 16, (entry >> 8) & 0xFF, entry & 0xFF
        var = self.find(index, sub)
        if var is None:
            raise abort(ABORT_NO_OBJECT if entry else ABORT_NOT_MAPPABLE)
        usable = var.readable if self._transmit(comm) else var.writable
        if not var.pdo_mappable or not usable or var.data_type not in _STRUCTS:
            raise abort(ABORT_NOT_MAPPABLE)
        if bits != len(var):
            raise abort(ABORT_NOT_MAPPABLE)
        return var

    def _follow_pdo(self, comm: int) -> None:
        """The twin's PDO routing from the communication object (own PDOs only)."""
        if not self._own(comm):
            return
        cob = int(self.stored(comm, 1))
        valid, can_id = not cob & COB_INVALID, cob & COB_ID_MASK
        if self._transmit(comm):
            self.tpdo_valid, self.tpdo_cob_id = valid, can_id
        else:
            self.rpdo_valid, self.rpdo_cob_id = valid, can_id
        self.route(comm)

    def route(self, comm: int) -> None:
        """Give the twin the PDO's COB-id (subclasses: the twin's attributes)."""

    def take_mapping(self, comm: int, objs: list[ODVariable]) -> None:
        """A new mapping for an own PDO: the twin's frames follow it, or it aborts."""
        raise abort(ABORT_RANGE)


def _field_readers(
    objs: list[tuple[int, int, int]], last: Callable[[], bytes | bytearray | None]
) -> dict[Key, Callable[[], Value | None]]:
    """Readers of each mapped object's field (index, sub, data type) in the last frame (None
    before the first: the object's held value is read then)."""
    out: dict[Key, Callable[[], Value | None]] = {}
    offset = 0
    for index, sub, data_type in objs:
        st = _STRUCTS[data_type]

        def read(st: struct.Struct = st, offset: int = offset) -> Value | None:
            data = last()
            return st.unpack_from(data, offset)[0] if data is not None else None

        out[(index, sub)] = read
        offset += st.size
    return out


def _refs(objs: Sequence[ODVariable]) -> list[Key]:
    return [(o.index, o.subindex) for o in objs]


class _Described(TwinNode):
    """A twin whose frames are compiled from its description (drivers.description): a new
    mapping or scaling is compiled again, by the bench's own description compiler, from the
    node's objects; what that refuses, the device refuses (`abort_code`)."""

    def __init__(
        self,
        desc: Description,
        nmt: NmtSlave,
        network: SimNetwork,
        clock: Callable[[], int],
        changed: Callable[[], None],
        refuse: Key | None,
    ) -> None:
        super().__init__(
            desc.name,
            nmt,
            desc.od(),
            desc.final_values(),
            network,
            clock,
            changed,
            refuse,
            desc.shared_od(),
        )
        self.desc = self._desc0 = desc
        self._dynamic: frozenset[Key] = frozenset()

    def parameters(self) -> dict[str, int | float]:
        """The node's own writable numeric parameters (index >= 0x2000, process data not) as
        the rig file's `parameters` would give them, for the description compiler."""
        out: dict[str, int | float] = {}
        for index, subs in self.store.items():
            for sub in subs:
                var = self.find(index, sub)
                if index < 0x2000 or var is None or not var.writable:
                    continue
                value = self.stored(index, sub)
                if (index, sub) not in self._dynamic and isinstance(value, int | float):
                    out[f"0x{index:04X}:{sub}"] = value
        return out

    def compile(self, build: Callable[[], Description], code: int) -> Description:
        try:
            return build()
        except DescriptionError:
            raise abort(code) from None

    def follow(self) -> None:
        super().follow()
        if self.desc is not self._desc0:  # a reset: back to the power-up description
            self.take(self._desc0)

    def take(self, desc: Description) -> None:
        """Make `desc` the twin's (codec, readers)."""
        self.desc = desc


class SensorNode(_Described):
    """A transducer's objects: its mapped process data read from its last frame; a new
    TPDO mapping or a scaling write (ehs sensor 0x2110..0x2112, CiA 404 unit 0x6131 and
    decimal digits 0x6132) recompiles its codec."""

    own_pdos = frozenset((TPDO_COMM,))

    def __init__(
        self,
        twin: SensorTwin,
        desc: Description,
        network: SimNetwork,
        clock: Callable[[], int],
        changed: Callable[[], None],
        refuse: Key | None = None,
    ) -> None:
        self.twin = twin
        super().__init__(desc, twin.nmt, network, clock, changed, refuse)
        self._fields: dict[Key, Callable[[], Value | None]] = {}
        self.readers[(0x1001, 0)] = lambda: 0
        scaling = [(i, 0) for i in (EHS_RANGE_MIN, EHS_RANGE_MAX, EHS_BITS)]
        for index in (AI_UNIT, AI_DECIMALS):
            scaling += [(index, s) for s in range(1, 255) if self.has(index, s)]
        for key in scaling:
            if self.has(*key):
                self.writers[key] = self._write_scaling
        # CiA 404 process values in every resolution the EDS has, mapped or not
        self._pvs = [(i, s) for i in AI_PV for s in range(1, 255) if self.has(i, s)]
        self._pv_scales: dict[Key, LinearScale | None] = {}
        self._set_fields(desc)
        self.follow()

    def _set_fields(self, desc: Description) -> None:
        for key in (*self._fields, *self._pvs):
            self.readers.pop(key, None)
        objs = [(o.index, o.sub, o.data_type) for o in desc.tpdo.objects]
        self._fields = _field_readers(objs, lambda: self.twin.last)
        self._pv_scales.clear()
        for key in self._pvs:
            if key not in self._fields:
                self.readers[key] = partial(self._pv, key)
        self.readers.update(self._fields)
        self._dynamic = frozenset((*self._fields, *self._pvs))

    def _pv(self, key: Key) -> Value | None:
        """An unmapped process value object: the value the last frame carried, in this
        object's resolution and scaling (as if it were the one mapped)."""
        data = self.twin.last
        decoded = self.twin.codec.decode(data) if data is not None else None
        if decoded is None:
            return None
        if key not in self._pv_scales:
            try:
                self._pv_scales[key] = self._describe([key]).scale
            except DescriptionError:
                self._pv_scales[key] = None
        sc = self._pv_scales[key]
        if sc is None:
            return None
        raw = (decoded[2] - sc.offset) * sc.counts_per_unit
        if sc.is_float:
            return raw
        return int(min(max(round(raw), sc.min_count), sc.max_count))

    def take(self, desc: Description) -> None:
        super().take(desc)
        self.twin.set_codec(SensorCodec.of(desc))
        self._set_fields(desc)

    def route(self, comm: int) -> None:
        self.twin.cob_id = self.tpdo_cob_id

    def _describe(self, refs: list[Key] | None = None) -> Description:
        d = self.desc
        return describe_sensor(
            d.name,
            str(d.path),
            self.node_id,
            int(self.stored(TPDO_COMM, 1)) & 0x7FF,
            refs if refs is not None else [(o.index, o.sub) for o in d.tpdo.objects],
            self.parameters(),
            None,
            None,
            int(self.stored(0x1017)),
        )

    def _write_scaling(self, new: Value, old: Value) -> None:
        if self.has(EHS_RANGE_MIN) and self.has(EHS_BITS):
            lo, hi, bits = (self.stored(i) for i in (EHS_RANGE_MIN, EHS_RANGE_MAX, EHS_BITS))
            if not hi > lo:
                raise abort(ABORT_MAX_BELOW_MIN)
        self.take(self.compile(self._describe, ABORT_RANGE))

    def take_mapping(self, comm: int, objs: list[ODVariable]) -> None:
        refs = _refs(objs)
        if refs != [(o.index, o.sub) for o in self.desc.tpdo.objects]:
            self.take(self.compile(lambda: self._describe(refs), ABORT_INCOMPATIBLE))


class ValveNode(_Described):
    """The amplifier's objects: control and status words, set-point and actual value live from
    the twin; 0x1016:1 its heartbeat consumer; 0x6042 device mode 1 only; a new RPDO or TPDO
    mapping recompiles its codec."""

    own_pdos = frozenset((TPDO_COMM, RPDO_COMM))

    def __init__(
        self,
        twin: ValveAmplifierTwin,
        desc: Description,
        network: SimNetwork,
        clock: Callable[[], int],
        changed: Callable[[], None],
        refuse: Key | None = None,
    ) -> None:
        self.twin = v = twin
        super().__init__(desc, twin.nmt, network, clock, changed, refuse)
        ehs, cia408 = STATUS_CODINGS["ehs"], STATUS_CODINGS["cia408"]
        live: dict[Key, Callable[[], Value]] = {
            (0x1001, 0): lambda: error_register(v.error_code) if v.faulted else 0,
            (CONTROL_WORD, 0): lambda: v.control_word,
            (STATUS_WORD, 0): lambda: cia408.words[v.state],
            (EHS_STATUS_WORD, 0): lambda: ehs.words[v.state] | (v.control_word & _R),
            SETPOINT: lambda: v.setpoint_raw,
            ACTUAL: lambda: v.scale.to_raw(v.current_ma),
            (EHS_COUNTER, 0): lambda: v.counter,
        }
        self.readers.update({k: f for k, f in live.items() if self.has(*k)})
        self._dynamic = frozenset(self.readers)
        if self.has(DEVICE_MODE):
            self.writers[(DEVICE_MODE, 0)] = self._write_device_mode
        if self.has(CONTROL_WORD):
            self.writers[(CONTROL_WORD, 0)] = self._write_control_word
        if self.has(*SETPOINT):
            self.writers[SETPOINT] = self._write_setpoint
        self.follow()

    def follow(self) -> None:
        if self.has(0x1016, 1):
            self._consume(int(self.stored(0x1016, 1)))
        super().follow()

    def take(self, desc: Description) -> None:
        super().take(desc)
        self.twin.set_codec(ValveCodec.of(desc))

    def route(self, comm: int) -> None:
        v = self.twin
        if comm == TPDO_COMM:
            v.cob_id = self.tpdo_cob_id
        else:
            v.rpdo_cob_id = self.rpdo_cob_id if self.rpdo_valid else -1

    def _consume(self, entry: int) -> None:
        """The twin's consumer from a 0x1016:1 value; kept (monitoring and counts) if the same."""
        node, ms = (entry >> 16) & 0xFF, entry & 0xFFFF
        consumer = self.twin.consumer
        held = (consumer.node_id, consumer.time_ns // 1_000_000) if consumer else None
        want = (node, ms) if node and ms else None
        if want != held:
            self.twin.set_consumer(node, ms)

    def _write_consumer(self, new: int, old: int) -> None:
        if new >> 24 or (new >> 16) & 0xFF > 127:
            raise abort(ABORT_RANGE)
        self._consume(new)
        self.changed()

    def _write_device_mode(self, new: int, old: int) -> None:
        if new != DEVICE_MODE_BUS:
            raise abort(ABORT_RANGE)  # the twin takes its set-point from the bus only

    def _operational(self) -> None:
        if self.twin.nmt.state is not NmtState.OPERATIONAL:
            raise abort(ABORT_DEVICE_STATE)

    def _write_control_word(self, new: int, old: int) -> None:
        self._operational()
        v = self.twin
        v.command(new, v.setpoint_raw, v.scale.to_ma(v.setpoint_raw))

    def _write_setpoint(self, new: int, old: int) -> None:
        self._operational()
        v = self.twin
        v.command(v.control_word, new, v.scale.to_ma(new))

    def _describe(self, rpdo: list[Key], tpdo: list[Key]) -> Description:
        d = self.desc
        assert d.current is not None
        entry = int(self.stored(0x1016, 1)) if self.has(0x1016, 1) else 0
        node, ms = (entry >> 16) & 0xFF, entry & 0xFFFF
        return describe_valve(
            str(d.path),
            self.node_id,
            int(self.stored(RPDO_COMM, 1)) & 0x7FF,
            int(self.stored(TPDO_COMM, 1)) & 0x7FF,
            rpdo,
            tpdo,
            self.parameters(),
            None,
            d.current.rated_ma,
            int(self.stored(0x1017)),
            (node, ms) if node and ms else None,
        )

    def take_mapping(self, comm: int, objs: list[ODVariable]) -> None:
        d = self.desc
        assert d.rpdo is not None
        rpdo = [(o.index, o.sub) for o in d.rpdo.objects]
        tpdo = [(o.index, o.sub) for o in d.tpdo.objects]
        if comm == TPDO_COMM:
            tpdo = _refs(objs)
        else:
            rpdo = _refs(objs)
        if (rpdo, tpdo) != (
            [(o.index, o.sub) for o in d.rpdo.objects],
            [(o.index, o.sub) for o in d.tpdo.objects],
        ):
            self.take(self.compile(lambda: self._describe(rpdo, tpdo), ABORT_INCOMPATIBLE))

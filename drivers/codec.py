"""Per-device codecs: a device's process-data payloads <-> SI values, compiled once from its
description (`drivers.description.Description`: the PDO mapping, data types and scaling).

The one place where a sensor's raw values or the valve's INT16 set-point meet the wire: the
device twins encode and decode with these, and so do the drivers' clients, so the two ends run
the same code whatever mapping the EDS and the rig file choose. Each codec binds its struct's
pack/unpack and its scale's constants in the constructor; the bench's own layouts (the EDS
defaults of ehs_sensor.eds / ehs_valve.eds) get packers that take the fields in wire order
with no reordering (hot path: about twelve frames a cycle).

Malformed payloads: `decode` methods return None for a payload the layout does not fit
(`ValveCodec.decode_setpoint`, whose caller checks nothing) or whose values no device sends
(counts beyond the ADC, an unknown state code). The clients check the length themselves
(`drivers.pdo.TpdoClient.handle`) before they decode.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable
from operator import itemgetter

from drivers.description import Description, PdoLayout
from drivers.protocol import STATUS_CODINGS, ControlWord, SensorStatus, ValveState
from drivers.scaling import FLT_MAX, CurrentScale, LinearScale

# plain ints on the hot path: IntFlag arithmetic costs a Python call per operation
_FAULT = int(SensorStatus.FAULT)
_OVER = int(SensorStatus.OVER_RANGE)
_UNDER = int(SensorStatus.UNDER_RANGE)
_R = int(ControlWord.RESET)

Packer = Callable[..., bytes]


def _packer(layout: PdoLayout, roles: tuple[str, ...]) -> Packer:
    """pack(*values of `roles`, in that order) -> payload: the struct's own pack when the
    roles are the mapping in wire order, else one that places them among the constants (the
    values of the objects the bench does not drive) with one C-level pick."""
    st = struct.Struct(layout.format)
    slots = tuple(layout.slot(r) for r in roles)
    if slots == tuple(range(len(layout.objects))):
        return st.pack
    n, consts, pack = len(roles), tuple(layout.constants), st.pack
    # for each field of the frame: its role's position among the values, else its constant's
    where = {s: i for i, s in enumerate(slots) if s >= 0}
    pick = itemgetter(*(where.get(f, n + f) for f in range(len(layout.objects))))
    if len(layout.objects) == 1:
        return lambda *values: pack(pick(values + consts))
    return lambda *values: pack(*pick(values + consts))


def _unpacker(layout: PdoLayout, roles: tuple[str, ...]) -> Callable[[bytes | bytearray], tuple]:
    """unpack(payload) -> the values of `roles` in that order (0 for a role not mapped)."""
    st = struct.Struct(layout.format)
    slots = tuple(layout.slot(r) for r in roles)
    if slots == tuple(range(len(layout.objects))):
        return st.unpack
    n, unpack, zero = len(layout.objects), st.unpack, (0,)
    pick = itemgetter(*(s if s >= 0 else n for s in slots))
    return lambda data: pick(unpack(data) + zero)


class SensorCodec:
    """A transducer's TPDO <-> SI value: the process value by its scale, the status byte and
    rolling counter where the mapping has them.

    Without a status object (a CiA 404 device) the status is what the value says: the data
    type's lowest / highest value is under / over range, a REAL32 NaN a fault."""

    __slots__ = ("scale", "size", "counter_offset", "has_status", "_pack", "encode", "decode")

    encode: Callable[[float, int], bytes]
    decode: Callable[[bytes | bytearray], tuple[int | float, int, float] | None]

    def __init__(self, layout: PdoLayout, scale: LinearScale) -> None:
        self.scale = scale
        self.size = layout.size
        self.counter_offset = layout.offset("counter")
        self.has_status = layout.slot("status") >= 0
        self._pack = pack = _packer(layout, ("value", "status", "counter"))
        unpack = _unpacker(layout, ("value", "status", "counter"))
        if scale.is_float:
            self.encode, self.decode = _real_encoder(scale, pack), _real_decoder(scale, unpack)
        else:
            self.encode = _count_encoder(scale, pack)
            self.decode = _count_decoder(scale, unpack, self.has_status)

    @classmethod
    def of(cls, desc: Description) -> SensorCodec:
        assert desc.scale is not None, f"{desc.name} is not a sensor"
        return cls(desc.tpdo, desc.scale)

    def encode_counts(self, raw: int | float, status: int, counter: int) -> bytes:
        """A payload of given raw value and status (fault injection: a rail, a stuck value)."""
        return self._pack(raw, status, counter)

    def counter_of(self, data: bytes | bytearray) -> int:
        """The rolling counter a payload carries (-1: the mapping has none)."""
        at = self.counter_offset
        return data[at] if at >= 0 else -1


class ValveCodec:
    """The servo-valve amplifier's two PDOs for its rated current: the set-point RPDO (control
    word, INT16 set-point, +-16384 = +-rated) and the status TPDO (status word in its coding,
    INT16 actual value, the counter where mapped)."""

    __slots__ = (
        "scale",
        "coding",
        "setpoint_size",
        "status_size",
        "counter_offset",
        "fault_bit",
        "local_bit",
        "_words",
        "_echo_r",
        "_mask",
        "_shift",
        "_by_code",
        "_to_raw",
        "_to_ma",
        "_pack_setpoint",
        "_unpack_setpoint",
        "_pack_status",
        "_unpack_status",
    )

    def __init__(self, rpdo: PdoLayout, tpdo: PdoLayout, scale: CurrentScale, coding: str) -> None:
        self.scale = scale
        self.coding = c = STATUS_CODINGS[coding]
        self.setpoint_size, self.status_size = rpdo.size, tpdo.size
        self.counter_offset = tpdo.offset("counter")
        self.fault_bit, self.local_bit = c.fault_bit, c.local_bit
        self._words, self._echo_r = c.words, _R if c.echoes_reset else 0
        self._mask, self._shift, self._by_code = c.mask, c.shift, c.by_code
        self._to_raw, self._to_ma = scale.to_raw, scale.to_ma
        self._pack_setpoint = _packer(rpdo, ("control", "setpoint"))
        self._unpack_setpoint = _unpacker(rpdo, ("control", "setpoint"))
        self._pack_status = _packer(tpdo, ("status", "actual", "counter"))
        self._unpack_status = _unpacker(tpdo, ("status", "actual", "counter"))

    @classmethod
    def of(cls, desc: Description) -> ValveCodec:
        assert desc.rpdo is not None and desc.current is not None, f"{desc.name} is no valve"
        return cls(desc.rpdo, desc.tpdo, desc.current, desc.status_coding)

    def encode_setpoint(self, control_word: int, current_ma: float) -> tuple[bytes, float]:
        """(payload, the current it carries [mA]: `current_ma` to the nearest count, clamped
        to INT16, i.e. what the amplifier receives)."""
        raw = self._to_raw(current_ma)
        return self._pack_setpoint(control_word, raw), self._to_ma(raw)

    def decode_setpoint(self, data: bytes | bytearray) -> tuple[int, int, float] | None:
        """(control word, setpoint counts, setpoint [mA]); None for a payload of the wrong
        length."""
        try:
            control_word, raw = self._unpack_setpoint(data)
        except struct.error:
            return None
        return control_word, raw, self._to_ma(raw)

    def status_word(self, state: ValveState, control_word: int) -> int:
        """The status word a device in `state` sends (with R echoed where the coding does)."""
        return self._words[state] | (control_word & self._echo_r)

    def encode_status(self, status_word: int, current_ma: float, counter: int) -> bytes:
        """The status payload reporting `current_ma` (to the nearest count, clamped to INT16)."""
        return self._pack_status(status_word, self._to_raw(current_ma), counter)

    def decode_status(self, data: bytes | bytearray) -> tuple[int, ValveState, float] | None:
        """(status word, the state it reports, actual current [mA]) of a payload of
        `status_size` bytes; None for a state code no state has."""
        status_word, actual, _ = self._unpack_status(data)
        state = self._by_code[(status_word & self._mask) >> self._shift]
        if state is None:
            return None
        return status_word, state, self._to_ma(actual)

    def counter_of(self, data: bytes | bytearray) -> int:
        at = self.counter_offset
        return data[at] if at >= 0 else -1


# The sensor codec's encode / decode, compiled per kind of scale (ADC or integer counts, REAL32)
# with the scale's constants as closure cells: the hot path (five frames each way a cycle)
# reads no attribute and tests no kind.
def _count_encoder(scale: LinearScale, pack: Packer) -> Callable[[float, int], bytes]:
    lo, cpu, bottom, top = scale.offset, scale.counts_per_unit, scale.min_count, scale.max_count

    def encode(value: float, counter: int) -> bytes:
        """The payload a transducer sends for `value` [SI]: the nearest count (round half to
        even), clipped at the rails with OVER_RANGE / UNDER_RANGE set; NaN (a broken
        transducer) is the lowest count with FAULT set."""
        if value != value:
            return pack(bottom, _FAULT, counter)
        raw = round((value - lo) * cpu)
        if raw < bottom:
            return pack(bottom, _UNDER, counter)
        if raw > top:
            return pack(top, _OVER, counter)
        return pack(raw, 0, counter)

    return encode


def _real_encoder(scale: LinearScale, pack: Packer) -> Callable[[float, int], bytes]:
    lo, cpu = scale.offset, scale.counts_per_unit

    def encode(value: float, counter: int) -> bytes:
        """The payload a REAL32 transducer sends for `value` [SI]: NaN with FAULT set, values
        beyond the largest REAL32 at it with OVER_RANGE / UNDER_RANGE."""
        if value != value:
            return pack(math.nan, _FAULT, counter)
        raw = (value - lo) * cpu
        if raw > FLT_MAX:
            return pack(FLT_MAX, _OVER, counter)
        if raw < -FLT_MAX:
            return pack(-FLT_MAX, _UNDER, counter)
        return pack(raw, 0, counter)

    return encode


def _count_decoder(
    scale: LinearScale, unpack: Callable[[bytes | bytearray], tuple], has_status: bool
) -> Callable[[bytes | bytearray], tuple[int | float, int, float] | None]:
    lo, upc, bottom, top = scale.offset, scale.units_per_count, scale.min_count, scale.max_count

    def decode(data: bytes | bytearray) -> tuple[int | float, int, float] | None:
        """(raw count, status byte, value [SI]) of a payload of `size` bytes; None for counts
        beyond the ADC's range (no transducer sends those)."""
        raw, status, _ = unpack(data)
        if raw > top or raw < bottom:
            return None
        return raw, status, lo + raw * upc

    def decode_no_status(data: bytes | bytearray) -> tuple[int | float, int, float] | None:
        """As `decode`, for a mapping without a status object (CiA 404): the data type's
        lowest / highest count is under / over range."""
        raw, status, _ = unpack(data)
        if raw > top or raw < bottom:
            return None
        if raw == bottom:
            status = _UNDER
        elif raw == top:
            status = _OVER
        return raw, status, lo + raw * upc

    return decode if has_status else decode_no_status


def _real_decoder(
    scale: LinearScale, unpack: Callable[[bytes | bytearray], tuple]
) -> Callable[[bytes | bytearray], tuple[int | float, int, float] | None]:
    lo, upc, bottom, top = scale.offset, scale.units_per_count, scale.min_count, scale.max_count

    def decode(data: bytes | bytearray) -> tuple[int | float, int, float] | None:
        """(raw value, status byte, value [SI]) of a REAL32 payload: a NaN is a fault, an
        infinity the rail it lies beyond."""
        raw, status, _ = unpack(data)
        if raw != raw:  # the device says the sample is not valid
            return raw, status | _FAULT, raw
        if raw >= top:
            raw, status = top, status | _OVER
        elif raw <= bottom:
            raw, status = bottom, status | _UNDER
        return raw, status, lo + raw * upc

    return decode

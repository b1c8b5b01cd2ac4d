"""Per-device codecs: a device's process-data payloads <-> SI values, built once from its config.

The one place where a sensor's ADC counts or the valve's INT16 current meet the frame layouts
of `drivers.protocol`: the device twins encode and decode with these, and so do the drivers'
clients, so the two ends run the same code. Each codec binds its layouts' pack/unpack and its
scale's constants in the constructor, so a frame costs one Python call here (hot path: about
twelve frames a cycle).

Malformed payloads: `decode` methods return None for a payload the frame layout does not fit
(`ValveCodec.decode_setpoint`, whose caller checks nothing) or whose values no device sends
(counts beyond the ADC, an unknown state code). The clients check the length themselves
(`drivers.pdo.TpdoClient.handle`) before they decode.
"""

from __future__ import annotations

import struct

from drivers.config import SensorConfig, ValveConfig
from drivers.protocol import (
    SENSOR_PDO,
    STATUS_STATE_MASK,
    STATUS_STATE_SHIFT,
    VALVE_SETPOINT_PDO,
    VALVE_STATE_BY_CODE,
    VALVE_STATUS_PDO,
    SensorStatus,
    ValveState,
    encode_sensor,
    encode_setpoint,
    encode_valve_status,
)
from drivers.scaling import CurrentScale, LinearScale

# plain ints on the hot path: IntFlag arithmetic costs a Python call per operation
_FAULT = int(SensorStatus.FAULT)
_OVER = int(SensorStatus.OVER_RANGE)
_UNDER = int(SensorStatus.UNDER_RANGE)


class SensorCodec:
    """A transducer's TPDO (`SENSOR_PDO`: UINT32 counts, status byte, counter) <-> SI value,
    for the ADC channel `scale` (counts 0..max_count span [lo, hi] linearly)."""

    __slots__ = ("scale", "size", "_lo", "_cpu", "_upc", "_top", "_unpack")

    def __init__(self, scale: LinearScale) -> None:
        self.scale = scale
        self.size = SENSOR_PDO.size
        self._lo, self._top = scale.lo, scale.max_count
        self._cpu, self._upc = scale.counts_per_unit, scale.units_per_count
        self._unpack = SENSOR_PDO.unpack

    @classmethod
    def of(cls, cfg: SensorConfig) -> SensorCodec:
        return cls(LinearScale(cfg.range_min, cfg.range_max, cfg.bits))

    def encode(self, value: float, counter: int) -> bytes:
        """The payload a transducer sends for `value` [SI]: the nearest count (round half to
        even), clipped at the rails with OVER_RANGE / UNDER_RANGE set; NaN (a broken
        transducer) is count 0 with FAULT set."""
        if value != value:
            return encode_sensor(0, _FAULT, counter)
        raw = round((value - self._lo) * self._cpu)
        if raw < 0:
            return encode_sensor(0, _UNDER, counter)
        if raw > self._top:
            return encode_sensor(self._top, _OVER, counter)
        return encode_sensor(raw, 0, counter)

    def decode(self, data: bytes | bytearray) -> tuple[int, int, float] | None:
        """(counts, status byte, value [SI]) of a payload of `size` bytes; None for counts
        beyond the ADC's range (no transducer sends those)."""
        raw, status, _ = self._unpack(data)
        if raw > self._top:
            return None
        return raw, status, self._lo + raw * self._upc


class ValveCodec:
    """The servo-valve amplifier's two PDOs for its rated current (`scale`): the setpoint RPDO
    (`VALVE_SETPOINT_PDO`: control word, INT16 setpoint) and the status TPDO
    (`VALVE_STATUS_PDO`: status word, INT16 actual current, counter); +-16384 = +-rated."""

    __slots__ = (
        "scale",
        "setpoint_size",
        "status_size",
        "_to_raw",
        "_to_ma",
        "_unpack_setpoint",
        "_unpack_status",
    )

    def __init__(self, scale: CurrentScale) -> None:
        self.scale = scale
        self.setpoint_size = VALVE_SETPOINT_PDO.size
        self.status_size = VALVE_STATUS_PDO.size
        self._to_raw, self._to_ma = scale.to_raw, scale.to_ma
        self._unpack_setpoint = VALVE_SETPOINT_PDO.unpack
        self._unpack_status = VALVE_STATUS_PDO.unpack

    @classmethod
    def of(cls, cfg: ValveConfig) -> ValveCodec:
        return cls(CurrentScale(cfg.rated_current_ma))

    def encode_setpoint(self, control_word: int, current_ma: float) -> tuple[bytes, float]:
        """(payload, the current it carries [mA]: `current_ma` to the nearest count, clamped
        to INT16, i.e. what the amplifier receives)."""
        raw = self._to_raw(current_ma)
        return encode_setpoint(control_word, raw), self._to_ma(raw)

    def decode_setpoint(self, data: bytes | bytearray) -> tuple[int, int, float] | None:
        """(control word, setpoint counts, setpoint [mA]); None for a payload of the wrong
        length."""
        try:
            control_word, raw = self._unpack_setpoint(data)
        except struct.error:
            return None
        return control_word, raw, self._to_ma(raw)

    def encode_status(self, status_word: int, current_ma: float, counter: int) -> bytes:
        """The status payload reporting `current_ma` (to the nearest count, clamped to INT16)."""
        return encode_valve_status(status_word, self._to_raw(current_ma), counter)

    def decode_status(self, data: bytes | bytearray) -> tuple[int, ValveState, float] | None:
        """(status word, the state it reports, actual current [mA]) of a payload of
        `status_size` bytes; None for a state code no state has."""
        status_word, actual, _ = self._unpack_status(data)
        state = VALVE_STATE_BY_CODE[(status_word & STATUS_STATE_MASK) >> STATUS_STATE_SHIFT]
        if state is None:
            return None
        return status_word, state, self._to_ma(actual)

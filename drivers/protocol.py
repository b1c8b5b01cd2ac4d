"""The bench's CANopen-shaped wire format: COB-ids, PDO layouts and the valve control word.

Shared by the drivers and the simulated device twins, so the two ends cannot drift apart.
All multi-byte fields are little-endian, as in CANopen.
"""

from __future__ import annotations

import struct
from enum import IntFlag

SYNC_COB_ID = 0x080
TPDO1_BASE = 0x180  # device -> bench process data (pre-defined connection set)
RPDO1_BASE = 0x200  # bench -> device process data

# SYNC: one byte, the CANopen sync counter 1..240.
SYNC_COUNTER_MAX = 240

# Sensor TPDO: raw ADC counts (UINT32), status byte, rolling counter (0..255).
SENSOR_PDO = struct.Struct("<IBB")
# Valve amplifier RPDO: control word (UINT16), current setpoint (INT16, +-16384 = +-rated).
VALVE_SETPOINT_PDO = struct.Struct("<Hh")
# Valve amplifier TPDO: status word (UINT16), actual current (INT16, same scale), rolling counter.
VALVE_STATUS_PDO = struct.Struct("<HhB")


class SensorStatus(IntFlag):
    """Status byte of a sensor's process data frame; 0 means a valid in-range sample."""

    OVER_RANGE = 0x01
    UNDER_RANGE = 0x02
    FAULT = 0x80


class ControlWord(IntFlag):
    """CiA 408-style device control word bits; the status word echoes them in its low bits."""

    DISABLED = 0x1  # D: amplifier powered, output off
    HOLD = 0x2  # H: output at the hold setpoint (null current)
    ACTIVE = 0x4  # A: setpoint honoured
    RESET = 0x8  # R: fault reset on a rising edge


CW_DISABLED = ControlWord.DISABLED
CW_HOLD = ControlWord.DISABLED | ControlWord.HOLD
CW_ACTIVE = ControlWord.DISABLED | ControlWord.HOLD | ControlWord.ACTIVE
STATUS_FAULT = 0x0080  # status word bit: amplifier in a fault state


def next_counter(counter: int) -> int:
    """The rolling 8-bit frame counter after `counter`."""
    return (counter + 1) & 0xFF


def next_sync(counter: int) -> int:
    """The CANopen sync counter after `counter` (1..240)."""
    return 1 if counter >= SYNC_COUNTER_MAX else counter + 1


def encode_sync(counter: int) -> bytes:
    return bytes((counter,))


def decode_sync(data: bytes | bytearray) -> int | None:
    """Sync counter, 0 for a counter-less SYNC, None for a malformed frame."""
    n = len(data)
    if n == 0:
        return 0
    if n == 1 and 1 <= data[0] <= SYNC_COUNTER_MAX:
        return data[0]
    return None


def encode_sensor(raw: int, status: int, counter: int) -> bytes:
    return SENSOR_PDO.pack(raw, status, counter)


def decode_sensor(data: bytes | bytearray) -> tuple[int, int, int] | None:
    """(raw, status, counter), or None if the frame has the wrong length."""
    if len(data) != SENSOR_PDO.size:
        return None
    return SENSOR_PDO.unpack(data)


def encode_setpoint(control_word: int, setpoint: int) -> bytes:
    return VALVE_SETPOINT_PDO.pack(control_word, setpoint)


def decode_setpoint(data: bytes | bytearray) -> tuple[int, int] | None:
    """(control word, setpoint counts), or None if the frame has the wrong length."""
    if len(data) != VALVE_SETPOINT_PDO.size:
        return None
    return VALVE_SETPOINT_PDO.unpack(data)


def encode_valve_status(status_word: int, actual: int, counter: int) -> bytes:
    return VALVE_STATUS_PDO.pack(status_word, actual, counter)


def decode_valve_status(data: bytes | bytearray) -> tuple[int, int, int] | None:
    """(status word, actual current counts, counter), or None if the frame has the wrong length."""
    if len(data) != VALVE_STATUS_PDO.size:
        return None
    return VALVE_STATUS_PDO.unpack(data)

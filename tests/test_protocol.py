"""Frame codecs and raw <-> SI scaling: round trips over the full raw range."""

from __future__ import annotations

import struct

import numpy as np
import pytest

from drivers import protocol as p
from drivers.scaling import SETPOINT_FULL_SCALE, CurrentScale, LinearScale


def test_sensor_pdo_round_trip_full_16bit_range_and_32bit_edges():
    raws = list(range(1 << 16)) + [(1 << 32) - 1, (1 << 31), (1 << 24) + 7]
    for raw in raws:
        status, counter = raw % 3, raw & 0xFF
        data = p.encode_sensor(raw, status, counter)
        assert len(data) == 6
        assert p.decode_sensor(data) == (raw, status, counter)


def test_sensor_pdo_layout_is_little_endian_uint32_status_counter():
    # independent of the codec: bytes written by hand
    assert p.encode_sensor(0x01020304, 0x80, 0x7F) == bytes([4, 3, 2, 1, 0x80, 0x7F])


@pytest.mark.parametrize(
    "decode,length",
    [(p.decode_sensor, 6), (p.decode_setpoint, 4), (p.decode_valve_status, 5)],
)
def test_decoders_accept_only_their_length(decode, length):
    for n in range(9):
        assert (decode(bytes(range(n))) is None) == (n != length)


def test_setpoint_round_trip_full_int16_range():
    for sp in range(-32768, 32768):
        cw = sp & 0x0F
        assert p.decode_setpoint(p.encode_setpoint(cw, sp)) == (cw, sp)


def test_valve_status_round_trip_full_int16_range():
    for actual in range(-32768, 32768, 7):
        assert p.decode_valve_status(p.encode_valve_status(0x0087, actual, actual & 0xFF)) == (
            0x0087,
            actual,
            actual & 0xFF,
        )
    assert p.encode_valve_status(0x0007, -1, 3) == struct.pack("<HhB", 7, -1, 3)


def test_sync_counter_cycles_1_to_240_and_decodes():
    c, seen = 0, []
    for _ in range(500):
        c = p.next_sync(c)
        seen.append(c)
        assert p.decode_sync(p.encode_sync(c)) == c
    assert min(seen) == 1 and max(seen) == 240 and seen[240] == 1
    assert p.decode_sync(b"") == 0
    assert p.decode_sync(b"\x00") is None and p.decode_sync(b"\xf1") is None
    assert p.decode_sync(b"\x01\x02") is None


def test_rolling_counter_wraps_at_255():
    assert p.next_counter(254) == 255 and p.next_counter(255) == 0


def test_control_words_follow_cia408_bit_order():
    assert int(p.CW_DISABLED) == 0b0001
    assert int(p.CW_HOLD) == 0b0011
    assert int(p.CW_ACTIVE) == 0b0111


@pytest.mark.parametrize("bits", [12, 16])
def test_linear_scale_round_trips_every_count(bits):
    s = LinearScale(-0.03, 0.03, bits)
    for c in range(1 << bits):
        raw, clip = s.to_raw(s.to_si(c))
        assert (raw, clip) == (c, 0)


def test_linear_scale_quantisation_error_is_at_most_half_a_count():
    s = LinearScale(0.0, 2.5e7, 16)
    lsb = 2.5e7 / 65535
    assert s.resolution == pytest.approx(lsb)
    for v in np.random.default_rng(1).uniform(0.0, 2.5e7, 5000):
        raw, clip = s.to_raw(float(v))
        assert clip == 0
        assert abs(s.to_si(raw) - v) <= 0.5 * lsb * (1 + 1e-9)


def test_linear_scale_clips_and_flags_out_of_range():
    s = LinearScale(-1.0, 1.0, 12)
    assert s.to_raw(-1.5) == (0, -1)
    assert s.to_raw(1.5) == (4095, 1)
    assert s.to_si(0) == -1.0 and s.to_si(4095) == 1.0


def test_linear_scale_rejects_bad_ranges():
    with pytest.raises(ValueError):
        LinearScale(1.0, 1.0, 16)
    with pytest.raises(ValueError):
        LinearScale(0.0, 1.0, 33)


def test_current_scale_full_scale_is_rated_current():
    s = CurrentScale(20.0)
    assert s.to_raw(20.0) == SETPOINT_FULL_SCALE == 16384
    assert s.to_raw(-20.0) == -16384
    assert s.to_ma(16384) == 20.0
    assert s.to_raw(1e6) == 32767 and s.to_raw(-1e6) == -32768  # clamped, never wraps
    for raw in range(-32768, 32768):
        assert s.to_raw(s.to_ma(raw)) == raw
    assert s.resolution_ma == pytest.approx(20.0 / 16384)

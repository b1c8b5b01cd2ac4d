"""The lockstep hot path's shortcuts do exactly what the code they replace did.

Frames built by `drivers.protocol.data_frame` instead of can.Message's constructor, block noise
drawn through C iterators, the loopback bus's precomputed receivers, RigDrivers.drain's routing
and the supervisor's inlined persistence counts: each is checked here against the original
form (the constructor, a reference noise generator, dispatch, ...); the twins and clients,
which speak through `drivers.codec`, against the nearest count and CurrentScale. The plant's
inlined stepper is checked in tests/test_plant.py.
"""

from __future__ import annotations

import math

import can
import numpy as np
import pytest

from drivers.config import DevicesConfig
from drivers.pdo import TpdoClient
from drivers.protocol import (
    CW_ACTIVE,
    CW_HOLD,
    SENSOR_PDO,
    VALVE_SETPOINT_PDO,
    VALVE_STATUS_PDO,
    data_frame,
    encode_emcy,
    encode_heartbeat,
    encode_sensor,
)
from drivers.rig import RigDrivers
from drivers.scaling import CurrentScale
from drivers.sensor import SensorClient
from drivers.valve import ValveAmplifierClient
from ehs_bench.config import load_rig
from ehs_bench.controllers import Measurement
from ehs_bench.safety import SafetyConfig, Supervisor
from sim_target.loopback import LoopbackBus
from sim_target.twins import NoiseSource, SensorTwin, ValveAmplifierTwin

from .conftest import RIG_A


@pytest.fixture
def devices() -> DevicesConfig:
    return load_rig(RIG_A).config.devices


def _slots() -> list[str]:
    """Every slot a can.Message has (through its bases), so a new one in python-can shows."""
    names: list[str] = []
    for cls in can.Message.__mro__:
        names += [n for n in getattr(cls, "__slots__", ()) if n != "__weakref__"]
    return names


def _state(msg: can.Message) -> dict[str, object]:
    return {n: getattr(msg, n) for n in _slots()}


def _constructed(msg: can.Message) -> can.Message:
    """The same frame through can.Message's constructor."""
    return can.Message(
        timestamp=msg.timestamp,
        arbitration_id=msg.arbitration_id,
        data=bytes(msg.data),
        is_extended_id=False,
    )


# -- frames ---------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "cob, data, stamp",
    [(0x080, b"\x01", 0.0), (0x182, SENSOR_PDO.pack(65535, 1, 255), 1.5), (0x000, b"", -2.0)],
)
def test_data_frame_is_the_constructors_message(cob: int, data: bytes, stamp: float) -> None:
    fast = data_frame(cob, data, stamp)
    slow = can.Message(timestamp=stamp, arbitration_id=cob, data=data, is_extended_id=False)
    assert type(fast) is can.Message
    assert _state(fast) == _state(slow)
    assert type(fast.data) is bytearray and fast.dlc == len(data)
    assert fast.equals(slow) and repr(fast) == repr(slow)
    fast.is_rx = False  # an ordinary, mutable message
    assert not fast.is_rx


@pytest.mark.parametrize("interface", ["virtual", "ehs_loopback"])
def test_data_frames_cross_both_in_process_buses_intact(interface: str) -> None:
    kw = {"preserve_timestamps": True} if interface == "virtual" else {}
    a = can.Bus(interface=interface, channel=f"perf-{interface}", **kw)
    b = can.Bus(interface=interface, channel=f"perf-{interface}", **kw)
    try:
        sent = data_frame(0x183, SENSOR_PDO.pack(1234, 0, 7), 0.25)
        a.send(sent)
        got = b.recv(1.0)
        assert got is not None
        want = _state(sent)
        if interface == "virtual":  # a deep copy, stamped with the channel and direction
            want |= {"channel": got.channel}
        assert _state(got) == want
    finally:
        a.shutdown()
        b.shutdown()


def _twins(devices: DevicesConfig, level: float = 0.0) -> tuple[list, ValveAmplifierTwin]:
    noise = NoiseSource(level, "gaussian", np.random.default_rng(3))
    sensors = [
        SensorTwin(n, c, devices.descriptions()[n], noise)
        for n, c in devices.sensors.present().items()
    ]
    return sensors, ValveAmplifierTwin(devices.valve, devices.descriptions()["valve"], noise)


def test_drivers_decode_data_frames_exactly_like_constructed_frames(devices) -> None:
    """The same twin answers (valid, clipped, NaN-faulted, a valve status) to two drivers: one
    gets the twins' data_frame messages, the other the constructor's; every count and value
    agrees."""

    class Bus(can.BusABC):
        def __init__(self) -> None:
            super().__init__(channel="list")
            self.queue: list[can.Message] = []

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            pass

        def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
            return (self.queue.pop(0) if self.queue else None), False

    sensors, valve = _twins(devices, level=1e-6)
    valve.on_setpoint(VALVE_SETPOINT_PDO.pack(int(CW_HOLD), 0))
    valve.on_setpoint(VALVE_SETPOINT_PDO.pack(int(CW_ACTIVE), 4321))
    fast_bus, slow_bus = Bus(), Bus()
    fast, slow = RigDrivers(fast_bus, devices), RigDrivers(slow_bus, devices)
    rng = np.random.default_rng(1)
    for k in range(200):
        for drv in (fast, slow):
            drv.begin_cycle(k * 1e-3)
        frames = []
        for twin in sensors:
            lo, hi = twin.scale.lo, twin.scale.hi
            value = math.nan if k % 37 == 5 else float(rng.uniform(lo, hi) * 1.1)
            frames.append(twin.frame(value, k * 1e-3))
        frames.append(valve.status_frame(k * 1e-3))
        fast_bus.queue += frames
        slow_bus.queue += [_constructed(f) for f in frames]
        for drv in (fast, slow):
            drv.drain()
            drv.end_cycle()
    assert fast.counters() == slow.counters()
    for name, c in fast.sensors.items():
        other = slow.sensors[name]
        assert (c.value, c.raw, c.status, c.counter) == (
            other.value,
            other.raw,
            other.status,
            other.counter,
        )
    assert fast.counters()["lvdt"]["faults"] > 0 and fast.counters()["lvdt"]["out_of_range"] > 0
    assert fast.valve.actual_ma == slow.valve.actual_ma == CurrentScale(20.0).to_ma(4321)
    fast_bus.shutdown()
    slow_bus.shutdown()


# -- the twins and clients, through their codecs -------------------------------------------
def test_sensor_twin_sends_the_nearest_count_and_flags_the_rails(devices) -> None:
    sensors, _ = _twins(devices)
    for twin in sensors:
        lo, hi, top = twin.scale.lo, twin.scale.hi, (1 << twin.scale.bits) - 1
        span = hi - lo
        for value in np.linspace(lo - 0.1 * span, hi + 0.1 * span, 997):
            raw, status, _ = SENSOR_PDO.unpack(twin.frame(float(value), 0.0).data)
            exact = (float(value) - lo) * top / span  # in counts, unrounded
            if exact < -0.5:
                assert (raw, status) == (0, 0x02)
            elif exact > top + 0.5:
                assert (raw, status) == (top, 0x01)
            else:
                assert abs(raw - exact) <= 0.5 + 1e-9 and status == 0
        raw, status, _ = SENSOR_PDO.unpack(twin.frame(math.nan, 0.0).data)
        assert (raw, status) == (0, 0x80)


def test_valve_twin_and_client_convert_as_current_scale_does(devices) -> None:
    _, twin = _twins(devices)
    drv = RigDrivers(LoopbackBus(channel="perf-valve"), devices)
    scale = CurrentScale(devices.valve.rated_current_ma)
    twin.on_setpoint(VALVE_SETPOINT_PDO.pack(int(CW_HOLD), 0))
    for ma in np.linspace(-45.0, 45.0, 911):
        frame = drv.valve.setpoint_frame(float(ma), int(CW_ACTIVE), 0.0)
        raw = scale.to_raw(float(ma))
        assert bytes(frame.data) == VALVE_SETPOINT_PDO.pack(int(CW_ACTIVE), raw)
        assert drv.valve.last_setpoint_ma == scale.to_ma(raw)
        twin.on_setpoint(frame.data)
        rated = scale.rated_ma  # the amplifier's output saturates at its rated current
        assert twin.current_ma == max(-rated, min(rated, scale.to_ma(raw)))
        status = twin.status_frame(0.0)
        assert VALVE_STATUS_PDO.unpack(status.data)[1] == scale.to_raw(twin.current_ma)
        drv.valve.begin_cycle()
        drv.valve.handle(status)
        assert drv.valve.actual_ma == scale.to_ma(scale.to_raw(twin.current_ma))
    drv.bus.shutdown()


def test_each_client_class_runs_the_one_handle_as_a_code_object_of_its_own() -> None:
    """TpdoClient.__init_subclass__: the same code (bytes, constants, names), not the same code
    object, so that each class's attribute accesses specialize for that class alone."""
    base = TpdoClient.handle.__code__
    codes = [SensorClient.handle.__code__, ValveAmplifierClient.handle.__code__]
    for code in codes:
        assert code is not base
        assert (code.co_code, code.co_consts, code.co_names) == (
            base.co_code,
            base.co_consts,
            base.co_names,
        )
    assert codes[0] is not codes[1]
    assert SensorClient.handle.__doc__ == TpdoClient.handle.__doc__


# -- noise -----------------------------------------------------------------------------------
def _reference_noise(level: float, uniform: bool, seed: int, n: int) -> list[float]:
    """The original per-call algorithm: a block of 4096 drawn when the last is used up."""
    rng = np.random.default_rng(seed)
    out: list[float] = []
    while len(out) < n:
        raw = rng.uniform(-1.0, 1.0, 4096) if uniform else rng.standard_normal(4096)
        out += (level * raw).tolist()
    return out[:n]


@pytest.mark.parametrize("distribution", ["gaussian", "uniform"])
def test_noise_source_draws_the_reference_sequence(distribution: str) -> None:
    src = NoiseSource(2.5e-3, distribution, np.random.default_rng(11))
    got = [src() if i % 2 else src.draw() for i in range(10000)]  # across two block edges
    assert got == _reference_noise(2.5e-3, distribution == "uniform", 11, 10000)


def test_zero_noise_is_zero_and_draws_nothing() -> None:
    rng = np.random.default_rng(5)
    src = NoiseSource(0.0, "gaussian", rng)
    assert [src() for _ in range(5000)] == [0.0] * 5000
    assert rng.standard_normal() == np.random.default_rng(5).standard_normal()


# -- the loopback bus's receivers ------------------------------------------------------------
def test_loopback_receivers_follow_joins_leaves_and_own_messages() -> None:
    a = LoopbackBus(channel="perf-peers")
    b = LoopbackBus(channel="perf-peers", receive_own_messages=True)
    a.send(data_frame(1, b"a", 0.0))
    assert b.recv(0) is not None and a.recv(0) is None
    b.send(data_frame(2, b"b", 0.0))
    assert a.recv(0).arbitration_id == 2 and b.recv(0).arbitration_id == 2  # its own, too
    c = LoopbackBus(channel="perf-peers")  # joins late: from now on it hears everything
    a.send(data_frame(3, b"c", 0.0))
    assert b.recv(0).arbitration_id == 3 and c.recv(0).arbitration_id == 3
    b.shutdown()
    a.send(data_frame(4, b"d", 0.0))
    assert c.recv(0).arbitration_id == 4 and b.recv(0) is None  # b left
    with pytest.raises(can.CanOperationError):
        b.send(data_frame(5, b"e", 0.0))
    a.shutdown()
    c.shutdown()


# -- RigDrivers.drain and the recorder's frame record ----------------------------------------
def test_drain_routes_every_kind_of_frame_as_dispatch_does(devices) -> None:
    bench, sim = LoopbackBus(channel="perf-drain"), LoopbackBus(channel="perf-drain")
    seen: list[tuple[int, bool]] = []
    drv = RigDrivers(bench, devices, tap=lambda m, tx: seen.append((m.arbitration_id, tx)))
    drv.begin_cycle(0.0)
    lvdt = devices.descriptions()["lvdt"].tpdo.cob_id
    node = devices.sensors.lvdt.node_id
    frames = [
        data_frame(lvdt, encode_sensor(100, 0, 0), 0.0),
        data_frame(0x700 + node, encode_heartbeat(0x05), 0.0),
        data_frame(0x080 + node, encode_emcy(0x5000), 0.0),
        data_frame(0x555, b"\x00", 0.0),  # nobody's
        can.Message(arbitration_id=lvdt, data=encode_sensor(1, 0, 1), is_extended_id=True),
        can.Message(arbitration_id=lvdt, is_error_frame=True, is_extended_id=False),
        data_frame(lvdt, encode_sensor(100, 0, 1), 0.0),  # a second one: a duplicate
    ]
    for f in frames:
        sim.send(f)
    drv.drain()
    # after the master heartbeat and the SYNC (tx)
    assert seen[2:] == [(f.arbitration_id, False) for f in frames]
    assert drv.unexpected_frames == 3 and drv.late_frames == 0
    assert drv.nodes["lvdt"].heartbeats == 1 and drv.nodes["lvdt"].emcy_count == 1
    assert drv.sensors["lvdt"].frames == 2 and drv.sensors["lvdt"].duplicates == 1
    bench.shutdown()
    sim.shutdown()


# -- the supervisor's inlined persistence counts ---------------------------------------------
def _drivers() -> object:
    from types import SimpleNamespace

    def sensor(counter: int) -> SimpleNamespace:
        return SimpleNamespace(
            fresh=True,
            counter=counter,
            raw=30000,
            status=0,
            faults=0,
            stale_cycles=0,
            scale=SimpleNamespace(max_count=65535),
        )

    valve = SimpleNamespace(
        fresh=True, faulted=False, local=False, status_word=0x7, stale_cycles=0, emcy_count=0
    )
    no_master = {"foreign_frames": 0, "foreign_by_id": {}, "foreign_summary": str}
    return lambda k: SimpleNamespace(sensors={"lvdt": sensor(k & 0xFF)}, valve=valve, **no_master)


def _meas(x: float = 0.0, pa: float = 1e7, force: float = 0.0) -> Measurement:
    return Measurement(x, pa, 1e7, pa - 1e7, 2.1e7, force, 0.0)


@pytest.mark.parametrize(
    "pressures, trips_at",
    [
        ([3e7, math.nan, 3e7], 2),  # NaN neither counts nor resets: over, (NaN), over
        ([3e7, 1e7, 3e7], None),  # a sample below the limit resets the count
        ([3e7, 3e7], 1),
    ],
)
def test_a_limit_counts_consecutive_finite_samples(pressures, trips_at) -> None:
    sup = Supervisor(
        SafetyConfig(pressure_max_pa={"max": 2.3e7, "cycles": 2}), 1e-3, 20.0, ("lvdt",)
    )
    drivers = _drivers()
    ends = [
        sup.step(k, k * 1e-3, _meas(pa=p), 0.0, 1.0, drivers(k), False, 0.0).end_run
        for k, p in enumerate(pressures)
    ]
    assert ends.index(True) == trips_at if trips_at is not None else not any(ends)


def test_trips_of_one_cycle_are_reported_in_rule_order() -> None:
    cfg = SafetyConfig(
        stroke={"min_m": -0.02, "max_m": 0.02, "action": "warn"},
        force_max_n={"max": 10.0, "action": "warn"},
        tracking_error_max_m={"max": 0.001, "action": "warn"},
        overruns={"cycles": 1, "action": "warn"},
    )
    sup = Supervisor(cfg, 1e-3, 20.0, ("lvdt",))
    v = sup.step(0, 0.0, _meas(x=0.03, force=50.0), 0.0, math.inf, _drivers()(0), True, 0.0)
    assert [t.limit for t in v.new] == [
        "controller_output",
        "stroke",
        "force",
        "tracking_error",
        "overruns",
    ]
    assert v.end_run and v.new[2].values == {"value": 50.0}
    assert v.new[0].values == {"requested_ma": "inf"}

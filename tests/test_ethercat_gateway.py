"""The simulated rig behind the emulated EtherCAT segment (issue 15): SimSegment bridges the CAN
twins to the ESCs, in process, frames built by hand.

Expected values come from elsewhere than the gateway: the drivers' codecs (what the bench
decodes), the same SimTarget driven over CAN in the order the gateway promises (the plant and
the noise must then agree bit for bit), the ETG working-counter rules (inputs +1, outputs +2 on
an LRW) and the valve's configured heartbeat consumer time (sim_rig_a.yaml: 300 ms)."""

from __future__ import annotations

import math
import struct
import time
from pathlib import Path

import pytest

from drivers.codec import SensorCodec, ValveCodec
from drivers.ethercat import SlaveMap, map_slaves
from drivers.protocol import (
    CW_ACTIVE,
    CW_DISABLED,
    NMT_COB_ID,
    NmtCommand,
    NmtState,
    ValveState,
    data_frame,
    encode_heartbeat,
    encode_nmt,
    encode_sync,
    heartbeat_cob_id,
)
from drivers.valve import ValveAmplifierClient
from ehs_bench import cli
from ehs_bench.cli.common import EXIT_CONFIG
from ehs_bench.config import Rig, load_rig
from ehs_bench.core.errors import ConfigError
from sim_target.config import SensorNoise
from sim_target.ethercat import esc
from sim_target.ethercat.gateway import SimSegment
from sim_target.loopback import LoopbackBus
from sim_target.target import SimTarget

from .ethercat_helpers import datagrams, frame, in_netns

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "configs/rigs/sim_rig_a_ethercat.yaml"
PERIOD = 1e-3
CONSUMER_S = 0.300  # sim_rig_a.yaml: valve.heartbeat_consumer_ms


@pytest.fixture(scope="module")
def rig() -> Rig:
    return load_rig(RIG)


@pytest.fixture(scope="module")
def maps(rig: Rig) -> tuple[SlaveMap, ...]:
    assert rig.config.bus.slaves is not None
    return map_slaves(rig.config.bus.slaves, rig.config.devices)


class Master:
    """What SOEM's config_map and cycle do, by hand: station addresses by position, each
    slave's SyncManagers as its SII has them, FMMUs into one image (every slave's outputs,
    then every slave's inputs), the AL ladder by broadcast, one LRW per cycle."""

    def __init__(self, seg: SimSegment, maps: tuple[SlaveMap, ...]) -> None:
        self.seg, self.maps = seg, maps
        self.outputs: dict[str, tuple[int, int]] = {}
        self.inputs: dict[str, tuple[int, int]] = {}
        at = 0
        for m in maps:
            if m.output_size:
                self.outputs[m.device] = (at, m.output_size)
                at += m.output_size
        for m in maps:
            if m.input_size:
                self.inputs[m.device] = (at, m.input_size)
                at += m.input_size
        self.size = at
        self.expected_wkc = 2 * len(self.outputs) + len(self.inputs)  # SOEM's expected_wkc

    def one(self, cmd: int, adp: int, ado: int, data: bytes) -> tuple[bytes, int] | None:
        out = self.seg.process(frame((cmd, adp, ado, data)))
        if out is None:
            return None
        _, _, got, wkc = datagrams(out)[0]
        return got, wkc

    def configure(self) -> None:
        for pos in range(len(self.maps)):
            self.one(esc.APWR, (-pos) & 0xFFFF, 0x0010, struct.pack("<H", 0x1001 + pos))
        for i, (m, slave) in enumerate(zip(self.maps, self.seg.segment.slaves, strict=True)):
            station = 0x1001 + i
            fmmus = 0
            for k, sm in enumerate(slave.sii.sms):
                on = 1 if sm.length else 0  # SOEM: an SM of length 0 is programmed off
                reg = struct.pack("<HHBBBB", sm.start, sm.length, sm.control, 0, on, 0)
                self.one(esc.FPWR, station, 0x0800 + 8 * k, reg)
                if sm.kind not in (3, 4) or not sm.length:  # a mailbox, or no process data
                    continue
                start, n = (self.outputs if sm.kind == 3 else self.inputs)[m.device]
                fmmu = struct.pack(
                    "<IHBBHBBB3x", start, n, 0, 7, sm.start, 0, 2 if sm.kind == 3 else 1, 1
                )
                self.one(esc.FPWR, station, 0x0600 + 16 * fmmus, fmmu)
                fmmus += 1

    def state(self, state: int) -> None:
        self.one(esc.BWR, 0, 0x0120, struct.pack("<H", state))

    def to_op(self) -> None:
        self.configure()
        for st in (esc.PREOP, esc.SAFEOP, esc.OP):
            self.state(st)

    def image(self, valve_out: bytes) -> bytes:
        img = bytearray(self.size)
        at, n = self.outputs["valve"]
        img[at : at + n] = valve_out
        return bytes(img)

    def cycle(
        self, valve_out: bytes, stamp: float | None = None
    ) -> tuple[dict[str, bytes], int] | None:
        """One LRW with the valve's outputs; the inputs by device and the WKC (None: lost)."""
        got = self.one(esc.LRW, 0, 0, self.image(valve_out))
        if got is None:
            return None
        data, wkc = got
        return {d: data[a : a + n] for d, (a, n) in self.inputs.items()}, wkc


def setpoint(rig: Rig, current_ma: float, cw: int = int(CW_ACTIVE)) -> bytes:
    """The valve's outputs as the bench writes them (drivers.valve)."""
    client = ValveAmplifierClient(rig.config.devices.descriptions()["valve"])
    return client.setpoint_payload(current_ma, cw)


def quiet(rig: Rig):
    """Rig A's simulation without sensor noise (decoded values are then the true ones)."""
    assert rig.simulation is not None
    return rig.simulation.model_copy(update={"noise": SensorNoise()})


def segment(rig: Rig, maps, sim=None, realtime: bool = False, seed: int = 0) -> SimSegment:
    assert rig.simulation is not None
    return SimSegment(
        rig.config.devices, maps, sim or rig.simulation, PERIOD, seed, realtime=realtime
    )


# -- bring-up: AL states are NMT states --------------------------------------------------
def test_the_twins_stay_pre_operational_until_their_slaves_reach_op(rig: Rig, maps) -> None:
    seg = segment(rig, maps)
    m = Master(seg, maps)
    m.configure()
    m.state(esc.PREOP)
    m.state(esc.SAFEOP)
    got = m.cycle(setpoint(rig, 5.0))
    assert got is not None
    inputs, wkc = got
    # SAFE-OP: the inputs count (one per slave), the outputs do not; the twins are
    # PRE-OPERATIONAL, so they answer the SYNC with nothing and the inputs stay zero
    assert wkc == len(maps)
    assert all(v == bytes(len(v)) for v in inputs.values())
    assert seg.target.syncs == 1 and seg.target.valve.state is ValveState.DISABLED
    assert all(t.nmt.state is NmtState.PRE_OPERATIONAL for t in seg.target.twins)
    m.state(esc.OP)
    assert all(t.nmt.state is NmtState.OPERATIONAL for t in seg.target.twins)
    assert seg.nmt_sent == len(maps)
    assert seg.dropped["heartbeat"] == len(maps)  # the boot-ups, read and dropped
    seg.close()


def test_a_valve_slave_leaving_op_disables_the_valve(rig: Rig, maps) -> None:
    seg = segment(rig, maps)
    m = Master(seg, maps)
    m.to_op()
    for _ in range(3):
        m.cycle(setpoint(rig, 4.0))
    assert seg.target.valve.state is ValveState.ACTIVE and seg.target.valve.current_ma > 0
    station = 0x1001 + [mp.device for mp in maps].index("valve")
    m.one(esc.FPWR, station, 0x0120, struct.pack("<H", esc.SAFEOP))
    assert seg.target.valve.nmt.state is NmtState.PRE_OPERATIONAL
    assert seg.target.valve.state is ValveState.DISABLED and seg.target.valve.current_ma == 0.0
    got = m.cycle(setpoint(rig, 4.0))
    assert got is not None and got[1] == m.expected_wkc - 2  # its outputs no longer count
    assert seg.target.valve.current_ma == 0.0  # and reach no device
    seg.close()


# -- the cycle ---------------------------------------------------------------------------
def test_inputs_decode_with_the_drivers_codecs_to_the_twins_values(rig: Rig, maps) -> None:
    seg = segment(rig, maps, quiet(rig))
    m = Master(seg, maps)
    m.to_op()
    descs = rig.config.devices.descriptions()
    for k in range(40):
        got = m.cycle(setpoint(rig, 3.0))
        assert got is not None
        inputs, wkc = got
        assert wkc == m.expected_wkc == 2 * 1 + 6
        truth = seg.target.sensor_values()  # the plant as sampled for this frame
        for name, value in truth.items():
            codec = SensorCodec.of(descs[name])
            decoded = codec.decode(inputs[name])
            assert decoded is not None
            lsb = (codec.scale.hi - codec.scale.lo) / 2**16  # 16-bit transducers
            assert abs(decoded[2] - value) <= lsb, (name, k)
            assert codec.counter_of(inputs[name]) == k % 256  # the twin's rolling counter
    status = ValveCodec.of(descs["valve"]).decode_status(inputs["valve"])
    assert status is not None and status[1] is ValveState.ACTIVE
    assert status[2] == pytest.approx(3.0, abs=20.0 / 16384)
    assert seg.target.x[0] > 1e-5  # 3 mA for 40 ms moved the piston
    seg.close()


def test_a_setpoint_in_frame_n_reaches_the_valve_after_frame_n(rig: Rig, maps) -> None:
    seg = segment(rig, maps, quiet(rig))
    m = Master(seg, maps)
    m.to_op()
    m.cycle(setpoint(rig, 0.0))
    assert seg.target.valve.state is ValveState.ACTIVE and seg.target.valve.current_ma == 0.0
    valve_codec = ValveCodec.of(rig.config.devices.descriptions()["valve"])
    _, applied = valve_codec.encode_setpoint(int(CW_ACTIVE), 7.5)
    got = m.cycle(setpoint(rig, 7.5))
    assert got is not None
    status = valve_codec.decode_status(got[0]["valve"])
    assert status is not None and status[2] == 0.0  # sampled as the frame passed: still 0
    assert seg.target.valve.current_ma == applied  # ... and applied after it
    got = m.cycle(setpoint(rig, 7.5))
    assert got is not None
    status = valve_codec.decode_status(got[0]["valve"])
    assert status is not None and status[2] == applied  # the next frame reports it
    seg.close()


def can_reference(rig: Rig, maps, seed: int) -> tuple[SimTarget, LoopbackBus, LoopbackBus]:
    """The same twins over CAN (their own loopback channel), started as the gateway starts
    them: NMT START for each slave's node, in segment order."""
    assert rig.simulation is not None
    channel = f"test-gateway-reference-{seed}"
    tbus, bench = LoopbackBus(channel), LoopbackBus(channel)
    target = SimTarget(tbus, rig.config.devices, rig.simulation, PERIOD, seed)
    descs = rig.config.devices.descriptions()
    for mp in maps:
        start = encode_nmt(NmtCommand.START, descs[mp.device].node_id)
        bench.send(data_frame(NMT_COB_ID, start, 0.0))
    target.poll()
    while bench.recv(0.0) is not None:
        pass
    return target, tbus, bench


def test_the_plant_steps_one_period_per_frame_as_the_same_twins_over_can(rig: Rig, maps) -> None:
    """Cycle n over CAN in the gateway's order: master heartbeat and SYNC at t_n, the TPDOs,
    then the set-point the cycle's frame carried (the bench's u(n-1)). With the same seed the
    noisy inputs and the plant's state must be equal bit for bit, frame by frame; a frame
    without process data between two cycles moves nothing."""
    seed = 7
    seg = segment(rig, maps, seed=seed)
    m = Master(seg, maps)
    m.to_op()
    ref, tbus, bench = can_reference(rig, maps, seed)
    descs = rig.config.devices.descriptions()
    cob_of = {d: descs[d].tpdo.cob_id for d in m.inputs}
    rpdo = descs["valve"].rpdo
    assert rpdo is not None
    hb = heartbeat_cob_id(rig.config.devices.master.node_id)
    u_prev = setpoint(rig, 0.0, int(CW_DISABLED))
    moved, t_prev = 0.0, 0.0
    for n in range(300):
        stamp = n * PERIOD
        got = m.cycle(u_prev, stamp)
        assert got is not None
        inputs, wkc = got
        bench.send(data_frame(hb, encode_heartbeat(NmtState.OPERATIONAL), stamp))
        bench.send(data_frame(rig.config.devices.sync_cob_id, encode_sync(n % 240 + 1), stamp))
        ref.poll()
        frames = {}
        msg = bench.recv(0.0)
        while msg is not None:
            frames[msg.arbitration_id] = bytes(msg.data)
            msg = bench.recv(0.0)
        bench.send(data_frame(rpdo.cob_id, u_prev, stamp))
        ref.poll()
        assert {d: frames[cob] for d, cob in cob_of.items()} == inputs, n
        assert seg.target.x == ref.x and seg.target.t == ref.t, n
        if n > 3:
            assert seg.target.t - t_prev == pytest.approx(PERIOD, rel=1e-9)
        t_prev = seg.target.t
        # the bench's next set-point from these inputs: a slow sine, ACTIVE from cycle 1
        u_prev = setpoint(rig, 4.0 * math.sin(2 * math.pi * 20.0 * stamp))
        x_before = seg.target.x
        m.one(esc.BRD, 0, 0x0130, b"\0\0")  # SOEM's state read: no process data
        assert seg.target.x == x_before
        moved = max(moved, abs(seg.target.x[0]))
    assert seg.target.syncs == 300 == seg.cycles
    assert moved > 1e-4  # the sine moved the piston (the comparison compared motion)
    seg.close()
    tbus.shutdown()
    bench.shutdown()


# -- mutes ---------------------------------------------------------------------------------
def test_a_muted_slave_lowers_the_wkc_by_its_count(rig: Rig, maps) -> None:
    seg = segment(rig, maps)
    m = Master(seg, maps)
    m.to_op()
    got = m.cycle(setpoint(rig, 2.0))
    assert got is not None and got[1] == m.expected_wkc
    seg.esc("lvdt").muted = True
    got = m.cycle(setpoint(rig, 2.0))
    assert got is not None
    assert got[1] == m.expected_wkc - 1  # an input slave: 1
    assert got[0]["lvdt"] == bytes(6)  # passed on untouched: what the master sent
    seg.esc("lvdt").muted = False
    current = seg.target.valve.current_ma
    seg.esc("valve").muted = True
    got = m.cycle(setpoint(rig, 6.0))
    assert got is not None
    assert got[1] == m.expected_wkc - 3  # the valve's inputs 1 and outputs 2
    assert seg.target.valve.current_ma == current  # its set-point reached no device
    seg.esc("valve").muted = False
    seg.mute()
    before = seg.frames
    assert m.cycle(setpoint(rig, 2.0)) is None and seg.frames == before
    assert m.one(esc.BRD, 0, 0x0000, b"\0\0") is None  # bring-up frames are lost too
    assert seg.lost == 1
    seg.mute(False)
    got = m.cycle(setpoint(rig, 2.0))
    assert got is not None and got[1] == m.expected_wkc
    seg.close()


# -- the master's heartbeat as the valve slave's watchdog -----------------------------------
def test_lockstep_the_valve_faults_a_consumer_time_after_the_frames_stop(rig: Rig, maps) -> None:
    seg = segment(rig, maps)
    m = Master(seg, maps)
    m.to_op()
    n_frames = 500  # 0.5 s of frames: longer than the consumer time, and no fault
    for n in range(n_frames):
        m.cycle(setpoint(rig, 2.0), n * PERIOD)
    valve = seg.target.valve
    assert valve.state is ValveState.ACTIVE
    last = (n_frames - 1) * PERIOD  # the last master heartbeat's stamp
    seg.service(last + CONSUMER_S - PERIOD)
    assert valve.state is ValveState.ACTIVE
    seg.service(last + CONSUMER_S)
    assert valve.faulted and valve.current_ma == 0.0
    assert seg.dropped["emcy"] == 1  # its EMCY 0x8130, read off the bridge and dropped
    seg.close()


def test_lockstep_a_muted_segment_faults_the_valve_while_the_bench_goes_on(rig: Rig, maps) -> None:
    """The bench keeps sending (lost frames); the devices see none, their time runs on the
    frames' stamps."""
    seg = segment(rig, maps)
    m = Master(seg, maps)
    m.to_op()
    for n in range(100):
        m.cycle(setpoint(rig, 2.0), n * PERIOD)
    seg.mute()
    valve = seg.target.valve
    lost_at = None
    for n in range(100, 600):
        assert m.cycle(setpoint(rig, 2.0), n * PERIOD) is None
        if lost_at is None and valve.faulted:
            lost_at = n
    assert lost_at == 99 + round(CONSUMER_S / PERIOD)  # the last heartbeat's + 300 ms
    assert valve.current_ma == 0.0 and seg.lost == 500
    seg.close()


@pytest.mark.realtime
def test_realtime_the_valve_faults_a_consumer_time_after_the_frames_stop(rig: Rig, maps) -> None:
    seg = segment(rig, maps, realtime=True)
    m = Master(seg, maps)
    m.to_op()
    for _ in range(20):
        m.cycle(setpoint(rig, 2.0))
        time.sleep(PERIOD)
    valve = seg.target.valve
    stopped = time.perf_counter()
    wait = seg.service()
    assert valve.state is ValveState.ACTIVE
    assert wait is not None and 0.0 < wait <= 0.05  # the socket loop's select timeout
    while not valve.faulted and time.perf_counter() - stopped < 2 * CONSUMER_S:
        time.sleep(min(seg.service() or 0.01, 0.01))
    waited = time.perf_counter() - stopped
    assert valve.faulted and valve.current_ma == 0.0
    assert CONSUMER_S - 0.01 < waited < CONSUMER_S + 0.2  # the last frame's beat + 300 ms
    seg.close()


# -- configuration and the command line ---------------------------------------------------
def test_segment_ifname_is_for_ethercat_rigs_and_not_the_bench_s_interface(
    tmp_path: Path,
) -> None:
    can_rig = tmp_path / "can.yaml"
    can_rig.write_text(
        f"extends: {ROOT / 'configs/rigs/sim_rig_a.yaml'}\nsimulation: {{segment_ifname: veth1}}\n"
    )
    with pytest.raises(ConfigError, match="segment_ifname: only for an ethercat bus"):
        load_rig(can_rig)
    same = tmp_path / "same.yaml"
    same.write_text(f"extends: {RIG}\nsimulation: {{segment_ifname: veth0}}\n")
    with pytest.raises(ConfigError, match="veth0 is bus.ifname"):
        load_rig(same)


def test_sim_serve_refuses_an_interface_it_cannot_serve(
    capsys: pytest.CaptureFixture[str],
) -> None:
    argv = ["sim-serve", str(RIG)]
    assert cli.main([*argv, "--ifname", "veth0"]) == EXIT_CONFIG  # the bench's side
    assert "--ifname: veth0 is bus.ifname" in capsys.readouterr().err
    assert cli.main([*argv, "--ifname", "no-such-if0"]) == EXIT_CONFIG
    assert "--ifname: cannot answer on no-such-if0" in capsys.readouterr().err
    can_rig = str(ROOT / "configs/rigs/sim_rig_a.yaml")
    assert cli.main(["sim-serve", can_rig, "--ifname", "veth1"]) == EXIT_CONFIG
    assert "--ifname: only for a rig whose bus is ethercat" in capsys.readouterr().err


# -- end to end: the bench's drivers over pysoem, the simulated rig on a veth pair ------------
def _check_rig_run(got: dict, rig: Rig) -> None:
    assert got["bring_up"] == "" and got["op"] == esc.OP
    assert got["expected_wkc"] == 2 * 1 + 6  # the valve's outputs, six slaves' inputs
    c = got["counters"]
    assert c["lost_frames"] == 0 and c["exchanges"] == 401
    # at most the exchange nmt(START) makes in SAFE-OP (the outputs not counted yet)
    assert c["wkc_errors"] <= 1
    assert rig.simulation is not None
    ps = rig.simulation.plant.Ps
    assert abs(got["supply_pa"] - ps) < 5e4  # the rig file's Ps through noise of 1e4 Pa
    assert got["valve"][0] == "ACTIVE" and got["valve"][1] == pytest.approx(-3.0, abs=1e-3)
    lo, hi = got["lvdt_range"]
    # +-3 mA, 100 cycles each way, twice: the piston went out and came back (by how much on
    # the wall clock depends on how many periods the plant got: not asserted beyond that)
    assert hi > 1e-3 and got["lvdt_last"] < hi - 5e-4 and lo <= got["lvdt_last"]


def test_pysoem_runs_the_bench_s_drivers_against_a_spawned_lockstep_segment(
    rig: Rig, capsys: pytest.CaptureFixture
) -> None:
    got = in_netns("rig", "spawn")
    with capsys.disabled():
        print(f"\nethercat rig e2e (spawn, lockstep) RAN: {got['counters']}")
    _check_rig_run(got, rig)
    for measured, true in got["truth"]:  # the LVDT reads the plant's x1 (noise 1.05e-5 m)
        assert abs(measured - true) < 6e-5
    assert got["valve_twin"] == [int(ValveState.ACTIVE), got["valve"][1]]
    seg = got["segment"]
    assert seg["cycles"] == seg["syncs"] == 401 and seg["nmt_sent"] == len(rig.config.bus.slaves)
    assert got["exitcode"] == 0


@pytest.mark.realtime
def test_pysoem_runs_the_bench_s_drivers_against_sim_serve(
    rig: Rig, capsys: pytest.CaptureFixture
) -> None:
    """`ehs-bench sim-serve` on the rig's segment_ifname, realtime; frames stopped for 0.4 s
    fault the valve (its heartbeat consumer, 300 ms), which the next frame reports."""
    got = in_netns("rig", "sim-serve", timeout=90)
    with capsys.disabled():
        print(f"\nethercat rig e2e (sim-serve, realtime) RAN: {got['counters']}")
    _check_rig_run(got, rig)
    assert got["valve_after_silence"] == ["FAULT_REACTION", True]
    assert got["exitcode"] == 0

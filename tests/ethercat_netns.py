"""Run inside a private network namespace (`unshare -n`, by tests/test_ethercat_segment.py and
tests/test_ethercat_gateway.py): a veth pair, a simulated segment's server process on veth1,
pysoem on veth0. Prints one JSON line with what the master saw; exits 77 with a reason when
this OS refuses the setup.

`ethercat_netns.py`: the bare segment (two ESCs, inputs set through the control pipe).
`ethercat_netns.py rig spawn|sim-serve`: simulated rig A (sim_rig_a_ethercat.yaml) behind the
segment, from `spawn_segment` (lockstep) or `ehs-bench sim-serve` (realtime), driven by the
bench's EthercatRigDrivers.
`ethercat_netns.py coe`: rig A's segment from `spawn_segment`, pysoem's CoE SDO access to every
slave (PRE-OP), then OP and cycles with an SDO between them."""

from __future__ import annotations

import json
import multiprocessing as mp
import os
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from drivers.ethercat import EthercatRigDrivers, map_slaves  # noqa: E402
from drivers.protocol import CW_ACTIVE, CW_DISABLED, NmtCommand  # noqa: E402
from ehs_bench.config import load_rig  # noqa: E402
from sim_target.ethercat.esc import Segment  # noqa: E402
from sim_target.ethercat.gateway import spawn_segment  # noqa: E402
from sim_target.ethercat.sii import load_esi  # noqa: E402
from sim_target.ethercat.wire import serve  # noqa: E402

SKIP = 77
# a frame's answer is waited for this long [us]: these runs check what comes back, not when
# (a 2-core machine running the suite can hold the segment's process off the CPU for ms)
RECEIVE_US = 50_000


def skip(reason: str) -> None:
    print(json.dumps({"skip": reason}))
    sys.exit(SKIP)


def prepare() -> Any:
    """pysoem, after the veth pair is up and raw sockets are allowed (else exit 77)."""
    try:
        import pysoem
    except ImportError:
        skip("pysoem is not installed (pip install -e '.[ethercat]')")
    for cmd in (
        ["ip", "link", "add", "veth0", "type", "veth", "peer", "name", "veth1"],
        ["ip", "link", "set", "veth0", "up"],
        ["ip", "link", "set", "veth1", "up"],
    ):
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode:
            skip(f"{' '.join(cmd)} refused: {r.stderr.strip()}")
    try:
        import socket

        socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(0x88A4)).close()
    except PermissionError as e:
        skip(f"raw AF_PACKET sockets not permitted: {e}")
    return pysoem


def bare_segment(pysoem: Any) -> None:
    esis = [ROOT / "configs/devices/ehs_sim_ai4.xml", ROOT / "configs/devices/ehs_sim_ao1.xml"]
    siis = [load_esi(p, serial=i + 1) for i, p in enumerate(esis)]
    ctx = mp.get_context("fork")
    ours, theirs = ctx.Pipe()
    proc = ctx.Process(target=serve, args=("veth1", Segment(siis), theirs), daemon=True)
    proc.start()

    def ask(*msg: object) -> object:
        ours.send(msg)
        if not ours.poll(5):
            raise RuntimeError(
                f"the segment server did not answer {msg[0]!r} (alive: {proc.is_alive()})"
            )
        return ours.recv()

    ask("frames")  # the server is up and listening
    out: dict[str, object] = {}
    m = pysoem.Master()
    m.open("veth0")
    try:
        out["n"] = m.config_init()
        out["slaves"] = [[s.name, s.man, s.id, s.rev] for s in m.slaves]
        out["iomap"] = m.config_map()
        out["expected_wkc"] = m.expected_wkc
        out["safeop"] = m.state_check(pysoem.SAFEOP_STATE, 50_000)
        out["states_safeop"] = [ask("state", i) for i in range(len(siis))]
        inputs = struct.pack("<iiii", 12345, -2_000_000, 3_000_000, 21_000_000)
        ask("inputs", 0, inputs)
        m.send_processdata()
        out["wkc_safeop"] = m.receive_processdata(RECEIVE_US)
        m.state = pysoem.OP_STATE
        m.write_state()
        out["op"] = m.state_check(pysoem.OP_STATE, 50_000)
        wkcs, seen, echoed = [], [], []
        for k in range(200):
            cmd = (k * 97 - 9000) & 0xFFFF
            m.slaves[1].output = struct.pack("<H", cmd)
            m.send_processdata()
            wkcs.append(m.receive_processdata(RECEIVE_US))
            if k % 50 == 0:
                echoed.append([cmd, struct.unpack("<H", ask("outputs", 1))[0]])
                ask("inputs", 0, struct.pack("<iiii", k, -k, 2 * k, 3 * k))
                m.send_processdata()
                wkcs.append(m.receive_processdata(RECEIVE_US))
                seen.append([k, list(struct.unpack("<iiii", m.slaves[0].input))])
        out["wkcs"] = sorted(set(wkcs))
        out["cycles"] = len(wkcs)
        out["outputs"] = echoed
        out["inputs"] = seen
        m.state = pysoem.INIT_STATE
        m.write_state()
    finally:
        m.close()
        ask("stop")
        proc.join(2)
    print(json.dumps(out))


RIG = ROOT / "configs/rigs/sim_rig_a_ethercat.yaml"
PERIOD = 1e-3


def simulated_rig(pysoem: Any, served_by: str) -> None:
    """Rig A's devices through the bench's drivers: bring-up, OP, 400 cycles of a sine
    set-point; lockstep (spawn) or realtime at 1 kHz (sim-serve). Realtime also stops the
    frames for 0.4 s (longer than the valve's 300 ms heartbeat consumer) and reads the
    valve's status after."""
    rig = load_rig(RIG)
    assert rig.simulation is not None and rig.config.bus.slaves is not None
    maps = map_slaves(rig.config.bus.slaves, rig.config.devices)
    ifname = rig.simulation.segment_ifname
    assert ifname == "veth1" and rig.config.bus.ifname == "veth0"
    control = None
    if served_by == "spawn":
        proc, control = spawn_segment(
            ifname, rig.config.devices, maps, rig.simulation, PERIOD, seed=3
        )
    else:
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        server = subprocess.Popen(
            [sys.executable, "-m", "ehs_bench.cli", "sim-serve", str(RIG), "--rate", "1000"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        assert server.stdout is not None
        for line in server.stdout:
            if line.startswith("serving"):
                break
        else:
            raise RuntimeError(f"sim-serve did not start: {server.wait()} {server.stderr}")
    out: dict[str, Any] = {}
    m = pysoem.Master()
    m.open(rig.config.bus.ifname)
    drv = EthercatRigDrivers(m, rig.config.devices, maps, rig.config.bus.ifname)
    try:
        out["bring_up"] = drv.bring_up()
        out["expected_wkc"] = drv.expected_wkc
        drv.nmt(int(NmtCommand.START))
        out["op"] = m.state_check(pysoem.OP_STATE, 200_000)
        lvdt, truth = [], []
        for k in range(400):
            stamp = k * PERIOD
            drv.begin_cycle(stamp)
            drv.drain()
            drv.end_cycle()
            if control is not None and k % 50 == 49:
                control.send(("truth",))
                truth.append([drv.sensors["lvdt"].value, control.recv()[0]])
            lvdt.append(drv.sensors["lvdt"].value)
            drv.write(3.0 * (1 if (k // 100) % 2 == 0 else -1), int(CW_ACTIVE), stamp)
            if served_by != "spawn":
                time.sleep(PERIOD)
        out["lvdt_range"] = [min(lvdt), max(lvdt)]
        out["lvdt_last"] = lvdt[-1]
        out["truth"] = truth
        out["supply_pa"] = drv.sensors["pressure_supply"].value
        out["valve"] = [drv.valve.state.name, drv.valve.actual_ma]
        out["counters"] = drv.counters()["ethercat"]
        out["link_problem"] = drv.link_problem()
        if control is not None:
            control.send(("valve",))
            out["valve_twin"] = control.recv()
            control.send(("counters",))
            out["segment"] = control.recv()
        else:
            # the bench "died": no frames, no master heartbeat, for longer than the valve's
            # consumer time (300 ms), shorter than sim-serve's --reset-after (0.5 s: a new run)
            time.sleep(0.4)
            drv.begin_cycle(0.0)
            drv.drain()
            drv.end_cycle()
            out["valve_after_silence"] = [drv.valve.state.name, drv.valve.faulted]
        drv.disable(0.0)
        drv.write(0.0, int(CW_DISABLED), 0.0)
        m.state = pysoem.INIT_STATE
        m.write_state()
    finally:
        m.close()
        if control is not None:
            control.send(("stop",))
            control.recv()
            proc.join(5)
            out["exitcode"] = proc.exitcode
        else:
            server.send_signal(signal.SIGTERM)
            out["exitcode"] = server.wait(5)
    print(json.dumps(out))


def coe(pysoem: Any) -> None:
    """pysoem's sdo_read / sdo_write on each slave of rig A's spawned segment: identity
    0x1018:1..3, name 0x1008 (segmented), 0x1017 written, read back and restored, a missing
    object's and a read-only object's abort; then SAFE-OP, OP and 100 cycles, each followed by
    an SDO upload of 0x1018:1 from one slave."""
    rig = load_rig(RIG)
    assert rig.simulation is not None and rig.config.bus.slaves is not None
    maps = map_slaves(rig.config.bus.slaves, rig.config.devices)
    ifname = rig.simulation.segment_ifname
    assert ifname is not None
    proc, control = spawn_segment(ifname, rig.config.devices, maps, rig.simulation, PERIOD, seed=3)
    out: dict[str, Any] = {}
    m = pysoem.Master()
    m.open(rig.config.bus.ifname)
    try:
        out["n"] = m.config_init()
        out["iomap"] = m.config_map()
        out["expected_wkc"] = m.expected_wkc
        slaves = []
        for mp_, s in zip(maps, m.slaves, strict=True):
            got: dict[str, Any] = {"device": mp_.device}
            got["identity"] = [struct.unpack("<I", s.sdo_read(0x1018, k))[0] for k in (1, 2, 3)]
            got["name"] = s.sdo_read(0x1008, 0).decode()
            before = struct.unpack("<H", s.sdo_read(0x1017, 0))[0]
            s.sdo_write(0x1017, 0, struct.pack("<H", 250))
            got["written"] = [250, struct.unpack("<H", s.sdo_read(0x1017, 0))[0]]
            s.sdo_write(0x1017, 0, struct.pack("<H", before))
            got["restored"] = struct.unpack("<H", s.sdo_read(0x1017, 0))[0]
            try:
                s.sdo_read(0x1234, 0)
                got["missing"] = None
            except pysoem.SdoError as e:
                got["missing"] = [e.index, e.subindex, e.abort_code]
            try:
                s.sdo_write(0x1008, 0, b"a new name, longer than a CAN segment")
                got["read_only"] = None
            except pysoem.SdoError as e:
                got["read_only"] = e.abort_code
            slaves.append(got)
        out["slaves"] = slaves
        m.state = pysoem.SAFEOP_STATE
        m.write_state()
        out["safeop"] = m.state_check(pysoem.SAFEOP_STATE, 200_000)
        m.state = pysoem.OP_STATE
        m.write_state()
        m.send_processdata()  # the arming exchange (SAFE-OP -> OP under way)
        m.receive_processdata(RECEIVE_US)
        out["op"] = m.state_check(pysoem.OP_STATE, 200_000)
        wkcs, op_sdo = [], []
        for k in range(100):
            m.send_processdata()
            wkcs.append(m.receive_processdata(RECEIVE_US))
            s = m.slaves[k % len(maps)]
            vendor = struct.unpack("<I", s.sdo_read(0x1018, 1))[0]
            if k < len(maps):
                op_sdo.append(vendor)
        out["wkcs"] = sorted(set(wkcs))
        out["op_sdo"] = op_sdo
        m.state = pysoem.INIT_STATE
        m.write_state()
    finally:
        m.close()
        control.send(("stop",))
        control.recv()
        proc.join(5)
    print(json.dumps(out))


def main() -> None:
    pysoem = prepare()
    if sys.argv[1:2] == ["coe"]:
        coe(pysoem)
    elif sys.argv[1:2] == ["rig"]:
        simulated_rig(pysoem, sys.argv[2])
    else:
        bare_segment(pysoem)


if __name__ == "__main__":
    main()

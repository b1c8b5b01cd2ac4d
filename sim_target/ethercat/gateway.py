"""The simulated rig behind an emulated EtherCAT segment: the CAN twins bridged to the ESCs.

Each device is one slave whose inputs are byte for byte the device's TPDO payload and whose
outputs (the valve's) are its RPDO payload (drivers.ethercat.map_slaves checks that the ESI's
PDOs are the description's). So the twins are unchanged: a SimTarget serves them on an
in-process `ehs_loopback` channel of its own, and `SimSegment` stands on that channel as the
slaves' microcontrollers, translating between the ESCs' process RAM and the CAN frames.

One frame with process data (LRW, LRD or LWR), in the order an EtherCAT slave runs it:

a. the cycle's start for the devices: the master's heartbeat (0x700 + master node, OPERATIONAL)
   and SYNC go to the twins; the plant advances one period (lockstep; realtime: the wall-clock
   periods since the last SYNC) with the valve's current held, the sensors are sampled, and
   each TPDO the twins answer with is copied into its slave's inputs (`Esc.set_inputs`);
b. the frame passes the ESCs (`Segment.process`): it takes the inputs of (a) and leaves the
   outputs it carries in the valve slave's buffer;
c. the valve slave's outputs go to the valve twin as its RPDO (control word, set-point).

So frame n carries u(n-1), computed by the bench from frame n-1's inputs; the plant has moved
over the period before t_n with u(n-2) (zero-order hold), and the inputs frame n brings back are
sampled at t_n: the physical EtherCAT ordering (inputs latched as the frame passes, outputs
applied after it). Over CAN the set-point computed in cycle n drives the plant from t_n; over
EtherCAT from t_(n+1): one period more, as drivers.ethercat says.

A frame without process data (the bring-up's register and EEPROM datagrams) only passes the
ESCs. AL states are NMT states (drivers.ethercat.NMT_TO_AL): a slave entering OP sends NMT
START for its device's node, a slave leaving OP NMT ENTER PRE-OPERATIONAL; so the twins, which
boot PRE-OPERATIONAL, answer no SYNC and take no set-point before the master asks for OP.

The master's heartbeat per process-data frame stands in for the valve slave's SyncManager
watchdog: when the frames stop (the bench died), the valve twin's heartbeat consumer
(valve.heartbeat_consumer_ms) faults it to 0 mA within the consumer time. Lockstep: on the
frames' stamps (`process(frame, stamp)`, by default n x period for the n-th such frame, and
`service(stamp)` for time that passes without frames); realtime: on the wall clock, the socket
loop calling `service()` when no frame came.

A slave with a CoE mailbox (its ESI's <Mailbox><CoE/>) serves SDOs through its device's twin
(sim_target.ethercat.coe): a request in its mailbox goes to the twin as a CAN SDO request
(0x600 + node, stamped with the last frame's time), the twin answers within the same call
(`SimTarget.poll`, in lockstep and realtime alike: the gateway drives the target), and its
answer (0x580 + node) becomes the mailbox's answer, which the master fetches with its next
read. The twins' other frames (heartbeats, EMCY, SDO answers nobody waits for) have no way
onto the segment: they are read and dropped, by kind (`dropped`). For tests a slave or the
whole segment can be muted (sim_target.ethercat.esc). `serve_segment` serves a segment on a
network interface (wire.serve); `spawn_segment` starts that in a process of its own (pysoem
holds the GIL while it waits for a frame) with a control pipe.
"""

from __future__ import annotations

import itertools
import multiprocessing as mp
import signal
import time
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import Any

import can

from drivers.config import DevicesConfig
from drivers.ethercat import SlaveMap
from drivers.protocol import (
    EMCY_BASE,
    HEARTBEAT_BASE,
    NMT_COB_ID,
    SDO_REQUEST_BASE,
    SDO_RESPONSE_BASE,
    NmtCommand,
    NmtState,
    data_frame,
    encode_heartbeat,
    encode_nmt,
    encode_sync,
    heartbeat_cob_id,
    next_sync,
)
from sim_target.config import SimulationConfig
from sim_target.ethercat.coe import CoeSlave
from sim_target.ethercat.esc import INIT, OP, Esc, Segment, is_logical
from sim_target.ethercat.sii import build_sii
from sim_target.ethercat.wire import segment_request, serve
from sim_target.faults import FaultSpec
from sim_target.loopback import LoopbackBus
from sim_target.target import SimTarget

_channels = itertools.count()
SPAWN_TIMEOUT_S = 30.0  # a spawned segment's process: imports, the plant, the socket


def _kind(cob: int) -> str:
    """What a twin's frame that has no slave buffer to go to is (for `dropped`)."""
    if HEARTBEAT_BASE < cob <= HEARTBEAT_BASE + 0x7F:
        return "heartbeat"
    if EMCY_BASE < cob <= EMCY_BASE + 0x7F:
        return "emcy"
    if SDO_RESPONSE_BASE < cob <= SDO_RESPONSE_BASE + 0x7F:
        return "sdo"
    return "other"


class SimSegment:
    """The rig's devices as the slaves of `slaves` (map_slaves' order), their twins in front of
    `simulation`'s plant: `process(frame)` answers one EtherCAT frame (module docstring).

    `period_s`, `seed`, `realtime`, `faults` and `reset_after_s` are SimTarget's. The twins are
    powered up when the segment is built.
    """

    def __init__(
        self,
        devices: DevicesConfig,
        slaves: Sequence[SlaveMap],
        simulation: SimulationConfig,
        period_s: float,
        seed: int,
        realtime: bool = False,
        faults: Sequence[FaultSpec] = (),
        *,
        reset_after_s: float | None = None,
    ) -> None:
        self.maps = tuple(slaves)
        self.period_s = period_s
        self.realtime = realtime
        self.segment = Segment([build_sii(m.esi, serial=m.position) for m in self.maps])
        self.channel = f"ehs-ethercat-segment-{next(_channels)}"
        self._target_bus = LoopbackBus(self.channel)
        self.bus = LoopbackBus(self.channel)  # the slaves' side of the twins' bus
        self.target = SimTarget(
            self._target_bus,
            devices,
            simulation,
            period_s,
            seed,
            realtime=realtime,
            reset_after_s=reset_after_s,
            faults=faults,
        )
        descs = devices.descriptions()
        escs = self.segment.slaves
        self._by_device = {m.device: e for m, e in zip(self.maps, escs, strict=True)}
        self._inputs = {descs[d].tpdo.cob_id: e for d, e in self._by_device.items()}
        self._nodes = [descs[m.device].node_id for m in self.maps]
        self._states = [e.al_state for e in escs]
        self._valve = self._by_device["valve"]
        rpdo = descs["valve"].rpdo
        assert rpdo is not None  # a valve's description has its set-point RPDO
        self._rpdo_cob = rpdo.cob_id
        self._sync_cob = devices.sync_cob_id
        self._hb_cob = heartbeat_cob_id(devices.master.node_id)
        self._hb_data = encode_heartbeat(NmtState.OPERATIONAL)
        self._sync_counter = 0
        self.cycles = 0  # frames with process data that reached the segment or would have
        self.lost = 0  # of those, the ones a muted segment did not answer
        self.nmt_sent = 0
        self.bad_inputs = 0  # TPDOs whose length is not the slave's inputs' (kept the last)
        self.dropped = {"heartbeat": 0, "emcy": 0, "sdo": 0, "other": 0}
        self.sdo_exchanges = 0  # CoE SDO requests passed to a twin
        self._stamp = 0.0  # the last frame's time: the SDO requests' stamp (lockstep)
        self._sdo_wanted: int | None = None  # the SDO answer's COB-ID being waited for
        self._sdo_answer: bytes | None = None
        for esc, node in zip(escs, self._nodes, strict=True):
            if esc.sii.mailbox is not None and esc.sii.mailbox.coe:
                esc.mailbox = CoeSlave(esc.sii, self._sdo_exchange(node))
        if realtime:  # lockstep: SimTarget powered up when built
            self.target.power_up()
        self._take()  # the boot-up heartbeats

    # -- the frame --------------------------------------------------------------------------
    def process(self, frame: bytes, stamp: float | None = None) -> bytes | None:
        """Answer one EtherCAT frame (None: no answer). `stamp`: lockstep, the bench's time
        of a frame with process data (default n x period_s for the n-th); realtime: unused."""
        logical = is_logical(frame)
        if stamp is None:
            stamp = time.time() if self.realtime else self.cycles * self.period_s
        self._stamp = stamp
        if logical:
            self.cycles += 1
            if self.segment.muted:  # lost before any device saw it; the devices' time runs
                self.lost += 1
                self.service(stamp)
                return None
            self._cycle_start(stamp)
        writes = self._valve.output_writes
        out = self.segment.process(frame)
        if out is not None:
            self._al_to_nmt(stamp)
            valve = self._valve
            if valve.output_writes != writes and valve.al_state == OP:
                self._send(self._rpdo_cob, valve.outputs(), stamp)
                self._take()
        return out

    def _cycle_start(self, stamp: float) -> None:
        """(a): the master's heartbeat (unless the valve's slave is muted: its watchdog's
        stand-in) and SYNC to the twins, their TPDOs into the slaves' inputs."""
        if not self._valve.muted:
            self._send(self._hb_cob, self._hb_data, stamp)
        self._sync_counter = counter = next_sync(self._sync_counter)
        self._send(self._sync_cob, encode_sync(counter), stamp)
        self._take()

    def _send(self, cob: int, data: bytes, stamp: float) -> None:
        self.bus.send(data_frame(cob, data, stamp))

    def _take(self) -> None:
        """The twins take what was sent to them; what they answer goes to the slaves' inputs
        (a TPDO) or is dropped and counted."""
        self.target.poll()
        recv, inputs = self.bus.recv, self._inputs
        msg: can.Message | None = recv(0.0)
        while msg is not None:
            esc = inputs.get(msg.arbitration_id)
            if msg.arbitration_id == self._sdo_wanted and not msg.is_remote_frame:
                self._sdo_answer = bytes(msg.data)
            elif esc is None or msg.is_remote_frame:
                self.dropped[_kind(msg.arbitration_id)] += 1
            else:
                try:
                    esc.set_inputs(bytes(msg.data))
                except ValueError:  # not the length of the slave's inputs: the last kept
                    self.bad_inputs += 1
            msg = recv(0.0)

    def _sdo_exchange(self, node: int) -> Callable[[bytes], bytes | None]:
        """A slave's CoE `exchange`: one SDO request to the twin of `node`, its answer."""

        def exchange(sdo: bytes) -> bytes | None:
            self.sdo_exchanges += 1
            self._sdo_wanted, self._sdo_answer = SDO_RESPONSE_BASE + node, None
            try:
                self._send(SDO_REQUEST_BASE + node, sdo, self._stamp)
                self._take()
                return self._sdo_answer
            finally:
                self._sdo_wanted = None

        return exchange

    def _al_to_nmt(self, stamp: float) -> None:
        """A slave that entered OP starts its device's node; one that left OP sends it to
        PRE-OPERATIONAL; one that left INIT starts its mailbox anew (CoeSlave.reset)."""
        changed = False
        for i, esc in enumerate(self.segment.slaves):
            now, before = esc.al_state, self._states[i]
            if now == before:
                continue
            self._states[i] = now
            if before == INIT and isinstance(esc.mailbox, CoeSlave):
                esc.mailbox.reset()
            if now == OP or before == OP:
                cmd = NmtCommand.START if now == OP else NmtCommand.ENTER_PRE_OPERATIONAL
                self._send(NMT_COB_ID, encode_nmt(int(cmd), self._nodes[i]), stamp)
                self.nmt_sent += 1
                changed = True
        if changed:
            self._take()

    # -- between frames ---------------------------------------------------------------------
    def service(self, stamp: float | None = None) -> float | None:
        """What comes due without a frame (the twins' heartbeats, the valve's consumer), at
        `stamp` in lockstep, on the wall clock in realtime; then the seconds until this should
        run again (realtime), None (lockstep: nothing happens between the bench's frames)."""
        wait = self.target.service(stamp)
        self._take()
        return wait if self.realtime else None

    # -- for tests and the control pipe -----------------------------------------------------
    @property
    def frames(self) -> int:
        """Frames answered."""
        return self.segment.frames

    def esc(self, device: str) -> Esc:
        """The slave that carries `device`."""
        return self._by_device[device]

    def mute(self, on: bool = True) -> None:
        """The whole segment answers nothing (every frame lost)."""
        self.segment.muted = on

    def counters(self) -> dict[str, Any]:
        return {
            "frames": self.frames,
            "cycles": self.cycles,
            "lost": self.lost,
            "nmt_sent": self.nmt_sent,
            "bad_inputs": self.bad_inputs,
            "dropped": dict(self.dropped),
            "sdo_exchanges": self.sdo_exchanges,
            "syncs": self.target.syncs,
        }

    def request(self, msg: tuple[Any, ...]) -> object:
        """A control request (wire.serve): ("valve",) -> (valve state, current [mA]),
        ("truth",) -> the plant's `truth()`, ("truth_keys",) -> their names, ("events",) ->
        the injected faults' events since the last ask, ("counters",) -> `counters()`, else the
        segment's own (wire.segment_request)."""
        if msg[0] == "valve":
            return int(self.target.valve.state), self.target.valve.current_ma
        if msg[0] == "truth":
            return self.target.truth()
        if msg[0] == "truth_keys":
            return self.target.truth_keys
        if msg[0] == "events":
            return self.target.take_events()
        if msg[0] == "counters":
            return self.counters()
        return segment_request(self.segment, msg)

    def close(self) -> None:
        self.target.stop()
        self.bus.shutdown()
        self._target_bus.shutdown()


def serve_segment(
    ifname: str,
    segment: SimSegment,
    control: Connection | None = None,
    ready: Callable[[], None] | None = None,
) -> None:
    """Serve `segment` on `ifname` (wire.serve) until `control` says stop or closes (without
    one: until interrupted); its buses are shut down after."""
    try:
        serve(ifname, segment, control, ready)
    finally:
        segment.close()


def _segment_process(ifname: str, control: Connection, args: tuple, kwargs: dict) -> None:
    """A spawned segment's process: build it, serve it; a failure goes to the pipe as the
    answer to the request waiting there. Ctrl-C at the terminal (SIGINT to the whole process
    group) and SIGTERM are the bench's to handle: it ramps the valve down through this
    segment, then stops it over the pipe (a dead bench closes the pipe, which ends it too)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    try:
        serve_segment(ifname, SimSegment(*args, **kwargs), control)
    except Exception as exc:  # noqa: BLE001 - the parent is told why, then the process ends
        try:
            control.send(exc)
        except (OSError, ValueError):
            pass
        raise SystemExit(1) from None  # said through the pipe: no traceback on the terminal


def spawn_segment(
    ifname: str,
    devices: DevicesConfig,
    slaves: Sequence[SlaveMap],
    simulation: SimulationConfig,
    period_s: float,
    seed: int,
    realtime: bool = False,
    faults: Sequence[FaultSpec] = (),
    *,
    reset_after_s: float | None = None,
    timeout_s: float = SPAWN_TIMEOUT_S,
) -> tuple[BaseProcess, Connection]:
    """A simulated segment serving `ifname` in a started process of its own (a daemon), and
    the control pipe's end (wire.serve's requests and SimSegment.request's; ("stop",) ends
    it). Returns once the segment listens; raises what kept it from doing so (a missing
    interface, no CAP_NET_RAW) or RuntimeError when it did not answer within `timeout_s`."""
    ctx = mp.get_context("spawn")
    ours, theirs = ctx.Pipe()
    args = (devices, tuple(slaves), simulation, period_s, seed, realtime, tuple(faults))
    proc = ctx.Process(
        target=_segment_process,
        args=(ifname, theirs, args, {"reset_after_s": reset_after_s}),
        name=f"ehs-ethercat-segment-{ifname}",
        daemon=True,
    )
    proc.start()
    theirs.close()
    ours.send(("frames",))
    try:
        if not ours.poll(timeout_s):
            raise RuntimeError(
                f"the simulated segment on {ifname} did not answer within {timeout_s:g} s"
            )
        reply = ours.recv()
    except (EOFError, OSError, RuntimeError) as exc:
        proc.kill()
        proc.join(2.0)
        ours.close()
        if isinstance(exc, RuntimeError):
            raise
        raise RuntimeError(
            f"the simulated segment on {ifname} ended before it listened (exit code "
            f"{proc.exitcode})"
        ) from None
    if isinstance(reply, BaseException):
        proc.join(2.0)
        ours.close()
        if isinstance(reply, PermissionError):
            raise PermissionError(f"{reply} (a raw socket needs CAP_NET_RAW)") from None
        raise reply
    return proc, ours


class SegmentProxy:
    """A spawned segment as the runner's simulated target in lockstep (ehs_bench.loop.Target):
    the plant's state and the injected faults' events asked over its control pipe once a
    cycle; `poll` is nothing (the segment steps its plant per frame)."""

    def __init__(self, control: Connection, truth_keys: tuple[str, ...]) -> None:
        self._control = control
        self.truth_keys = truth_keys

    def _ask(self, *msg: object) -> Any:
        self._control.send(msg)
        if not self._control.poll(SPAWN_TIMEOUT_S):
            raise RuntimeError(f"the simulated segment did not answer {msg[0]!r}")
        return self._control.recv()

    def poll(self) -> None:
        pass

    def truth(self) -> tuple[float, ...]:
        return tuple(self._ask("truth"))

    def take_events(self) -> list[dict[str, Any]]:
        return list(self._ask("events"))

"""All device clients of one rig over one bus: SYNC out, process data in, setpoint out."""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from functools import partial

import can

from drivers.config import DevicesConfig, SensorConfig, ValveConfig
from drivers.pdo import (
    NodeMonitor,
    TpdoClient,
    begin_cycle_of,
    end_cycle_of,
    quiet_of,
    silent_of,
)
from drivers.protocol import (
    CW_DISABLED,
    NMT_COB_ID,
    SDO_REQUEST_BASE,
    ControlWord,
    NmtCommand,
    NmtState,
    data_frame,
    encode_heartbeat,
    encode_nmt,
    encode_sync,
    heartbeat_cob_id,
    next_sync,
)
from drivers.sensor import SensorClient
from drivers.valve import ValveAmplifierClient

FrameTap = Callable[[can.Message, bool], None]  # (frame, sent_by_bench)


class RigDrivers:
    """Drives one rig's devices over a bus it is handed (it never opens or closes one).

    `tap` sees every frame sent and received, for the log. Bus errors on the hot path are
    counted, not raised.

    It is the NMT master: `nmt()` sends NMT commands. With `auto_start` (the default) it
    starts the nodes it hears booting: a device whose heartbeat reports BOOT_UP or
    PRE_OPERATIONAL gets an NMT start from the next `begin_cycle`, before its SYNC (one frame
    for all nodes when every device asks, else one per device), until the first call of
    `nmt()`, after which NMT is the caller's alone. Each device's heartbeats (0x700 + node) and
    EMCY frames (0x080 + node) go to its `NodeMonitor` in `nodes` (the valve's EMCY also to the
    valve client), not to `unexpected_frames`, and never count as late frames.

    It is also a heartbeat producer (`devices.master`): `begin_cycle` sends the master's
    heartbeat (0x700 + master node id, state 0x05) when one is due on its schedule's clock
    (the cycle stamps, i.e. simulated time in lockstep; `heartbeat_clock`, a monotonic clock,
    in realtime), the first at the first cycle (pre-flight's), then on the grid first + n x
    period (a late cycle sends the one it missed, a skipped one is not sent twice). The valve
    amplifier consumes it.

    A frame received on an id the bench itself transmits (the valve's setpoint RPDO, SYNC, NMT,
    its own heartbeat) was sent by another node: the buses here do not echo the bench's own
    frames (python-can `virtual`, `ehs_loopback` and python-can-remote deliver a frame to the
    other buses of the channel only; the rig file may not set `receive_own_messages`), so
    it is a second master on the bus. Counted in `foreign_frames` (and by id in
    `foreign_by_id`); the supervisor's `foreign_master` rule acts on it.
    """

    def __init__(
        self,
        bus: can.BusABC,
        devices: DevicesConfig,
        tap: FrameTap | None = None,
        *,
        auto_start: bool = True,
        heartbeat_clock: Callable[[], float] | None = None,
    ) -> None:
        self.bus = bus
        self._recv_now = partial(bus.recv, 0.0)  # what is waiting, without waiting
        self.tap = tap
        # the master heartbeat's schedule: the frames' stamps (simulated time in lockstep), or
        # this monotonic clock (realtime: a wall-clock step back must not delay a heartbeat)
        self._hb_clock = heartbeat_clock
        self.sync_cob_id = devices.sync_cob_id
        descs = devices.descriptions()
        self.sensors = {name: SensorClient(name, descs[name]) for name in devices.sensors.present()}
        self.valve = ValveAmplifierClient(descs["valve"])
        self.clients: list[TpdoClient] = [*self.sensors.values(), self.valve]
        self._names = [*self.sensors, "valve"]  # the clients' device names, in order
        # each client's frame handler by COB-id (bound once: the route calls it, looking up no
        # method on clients of two classes)
        self._handlers: dict[int, Callable[[can.Message], None]] = {
            c.cob_id: c.handle for c in self.clients
        }
        node_cfgs: list[tuple[str, SensorConfig | ValveConfig]] = [
            *devices.sensors.present().items(),
            ("valve", devices.valve),
        ]
        self.nodes: dict[str, NodeMonitor] = {
            name: NodeMonitor(name, cfg.node_id, cfg.heartbeat_ms) for name, cfg in node_cfgs
        }
        self.nodes["valve"].on_emcy = self.valve.on_emcy
        self._node_by_id = {n.node_id: n for n in self.nodes.values()}
        self._node_frames: dict[int, Callable[[can.Message], None]] = {}
        self._auto_start = auto_start
        self._to_start: list[NodeMonitor] = []  # auto_start: heard booting, not started yet
        for n in self.nodes.values():
            self._node_frames[n.heartbeat_cob_id] = self._heartbeat_handler(n)
            self._node_frames[n.emcy_cob_id] = n.handle_emcy
        master = devices.master
        self.heartbeat_cob_id = heartbeat_cob_id(master.node_id)
        self._hb_period = master.heartbeat_ms * 1e-3
        self._hb_data = encode_heartbeat(NmtState.OPERATIONAL)
        self._hb_first: float | None = None  # the first heartbeat's time (the grid's 0)
        self._hb_due = -math.inf if self._hb_period > 0 else math.inf  # the next one's time
        self.heartbeats_sent = 0
        # the ids only the bench sends, and what they are, for the foreign-producer count
        self.own_ids = {
            self.valve.rpdo_cob_id: "valve setpoint",
            devices.sync_cob_id: "SYNC",
            NMT_COB_ID: "NMT",
            self.heartbeat_cob_id: "master heartbeat",
            # the bench is the SDO client of its devices: another client could reconfigure
            # them (or, by SDO, write the valve's control word) under the run
            **{
                SDO_REQUEST_BASE + n.node_id: f"SDO request to {n.name}"
                for n in self.nodes.values()
            },
        }
        for cob in self.own_ids:
            self._node_frames[cob] = self._on_foreign
        self.foreign_frames = 0  # frames received on the bench's own ids: a second master
        self.foreign_by_id: dict[int, int] = {}
        self._stamp = 0.0  # the last cycle's stamp
        self._sync_counter = 0
        self.unexpected_frames = 0  # ids no client listens to, error frames
        self.late_frames = 0  # arrived after their cycle's read had ended
        self.tx_errors = 0
        self.rx_errors = 0

    def send(self, msg: can.Message) -> bool:
        try:
            self.bus.send(msg)
        except Exception:  # noqa: BLE001 - CanError, or OSError from a network-backed bus
            self.tx_errors += 1
            return False
        if self.tap is not None:
            self.tap(msg, True)
        return True

    def begin_cycle(self, stamp: float) -> None:
        """Start a cycle: take frames that arrived after the last cycle's read (late answers:
        their values are kept, but they do not make this cycle fresh), clear the fresh flags,
        (NMT start for nodes heard booting,) the master heartbeat if it is due, then SYNC."""
        self.late_frames += self._drain()
        begin_cycle_of(self.clients)
        self._stamp = stamp
        if self._to_start:
            self._start_booted(stamp)
        now = stamp if self._hb_clock is None else self._hb_clock()
        if now >= self._hb_due:
            self._heartbeat(now, stamp)
        self._sync_counter = counter = next_sync(self._sync_counter)
        self.send(data_frame(self.sync_cob_id, encode_sync(counter), stamp))

    def _heartbeat(self, now: float, stamp: float) -> None:
        """Send the master heartbeat (timestamped `stamp`); the next is due at the first grid
        instant after `now` on the schedule's clock (less a millionth of a period, so that a
        time k x dt that rounds a hair below the instant n x period still counts as reaching
        it)."""
        period = self._hb_period
        if self._hb_first is None:
            self._hb_first = now
        first = self._hb_first
        n = math.floor((now - first) / period + 1e-6) + 1
        self._hb_due = first + (n - 1e-6) * period
        if self.send(data_frame(self.heartbeat_cob_id, self._hb_data, stamp)):
            self.heartbeats_sent += 1

    def _on_foreign(self, msg: can.Message) -> None:
        cob = msg.arbitration_id
        self.foreign_frames += 1
        self.foreign_by_id[cob] = self.foreign_by_id.get(cob, 0) + 1

    def foreign_summary(self) -> str:
        """The foreign frames received, by id: '2 frames on 0x201 (valve setpoint)'."""
        return ", ".join(
            f"{n} frame{'s' if n > 1 else ''} on 0x{cob:03X} ({self.own_ids[cob]})"
            for cob, n in self.foreign_by_id.items()
        )

    def dispatch(self, msg: can.Message) -> bool:
        """Hand a received frame to its client; False for a node's heartbeat or EMCY (which
        is not an answer to a SYNC) and for a frame on one of the bench's own ids (counted in
        `foreign_frames`), True for anything else."""
        return self._route(iter((msg, None)).__next__) == 1

    def _route(self, take: Callable[[], can.Message | None]) -> int:
        """The one dispatch loop (`dispatch`, `drain`): route each frame `take()` returns
        until it returns None or raises (a receive error, counted); returns how many frames
        were answers (neither a node's heartbeat or EMCY nor on one of the bench's own ids).

        Each frame goes to the tap, then: an error or extended-id frame is unexpected, a
        process-data frame goes to its client, a node's frame to its handler, anything else
        is unexpected. The frame source is a parameter so that a frame costs no call here."""
        tap, handlers, node_frames = self.tap, self._handlers, self._node_frames
        answers = 0
        while True:
            try:
                msg = take()
            except Exception:  # noqa: BLE001 - CanError, or OSError from a network-backed bus
                self.rx_errors += 1
                return answers
            if msg is None:
                return answers
            if tap is not None:
                tap(msg, False)
            if msg.is_error_frame or msg.is_extended_id:
                self.unexpected_frames += 1
                answers += 1
                continue
            cob = msg.arbitration_id
            handle = handlers.get(cob)
            if handle is not None:
                handle(msg)
                answers += 1
                continue
            node = node_frames.get(cob)
            if node is not None:
                node(msg)
                continue
            self.unexpected_frames += 1
            answers += 1

    def _recv(self, timeout: float) -> can.Message | None:
        try:
            return self.bus.recv(timeout)
        except Exception:  # noqa: BLE001 - CanError, or OSError from a network-backed bus
            self.rx_errors += 1
            if timeout:
                time.sleep(min(timeout, 1e-3))  # a dead link must not become a busy loop
            return None

    def drain(self) -> int:
        """Take every frame already waiting (lockstep: the twins have answered synchronously)
        and route it as `dispatch` does; returns how many were answers (`begin_cycle` counts
        those as late). A receive error ends the taking."""
        return self._route(self._recv_now)

    _drain = drain  # begin_cycle's: a wrapper set on an instance's `drain` does not see it

    def collect(self, deadline_ns: int) -> None:
        """Take frames until every device has answered this cycle or the deadline passes."""
        clients = self.clients
        while True:
            remaining = deadline_ns - time.perf_counter_ns()
            if remaining <= 0:
                break
            msg = self._recv(remaining * 1e-9)
            if msg is None:
                break
            self.dispatch(msg)
            if all(c.fresh for c in clients):
                break
        self.drain()

    def quiet(self) -> dict[str, int]:
        """Devices without a valid frame in the last cycle, with how many cycles each has gone
        without one (sensors in config order, then the valve)."""
        return quiet_of(self._names, self.clients)

    def silent(self) -> list[str]:
        """Devices that have not sent one valid frame yet."""
        return silent_of(self._names, self.clients)

    # -- NMT master and heartbeat consumer -------------------------------------------------
    def _heartbeat_handler(self, node: NodeMonitor) -> Callable[[can.Message], None]:
        handle = node.handle_heartbeat
        booting = (NmtState.BOOT_UP, NmtState.PRE_OPERATIONAL)

        def on_heartbeat(msg: can.Message) -> None:
            handle(msg)
            if self._auto_start and node.state in booting and node not in self._to_start:
                self._to_start.append(node)

        return on_heartbeat

    def _start_booted(self, stamp: float) -> None:
        pending, self._to_start = self._to_start, []
        if len(pending) == len(self.nodes):
            self._send_nmt(NmtCommand.START, 0, stamp)
        else:
            for n in pending:
                self._send_nmt(NmtCommand.START, n.node_id, stamp)

    def nmt(self, command: int, node: int = 0, *, stamp: float | None = None) -> bool:
        """Send an NMT command (NmtCommand) to `node` (0 = all) through `send`, so it is
        logged; `stamp` defaults to the last cycle's (0.0 before the first). The first call
        ends the automatic start. False if the send failed (counted in tx_errors)."""
        self._auto_start = False
        self._to_start = []
        return self._send_nmt(command, node, self._stamp if stamp is None else stamp)

    def _send_nmt(self, command: int, node: int, stamp: float) -> bool:
        return self.send(data_frame(NMT_COB_ID, encode_nmt(int(command), node), stamp))

    def node(self, node_or_name: int | str) -> NodeMonitor:
        """A device's NodeMonitor by node id or device name; KeyError if none."""
        if isinstance(node_or_name, str):
            return self.nodes[node_or_name]
        return self._node_by_id[node_or_name]

    def heartbeat_age(self, node_or_name: int | str, now: float) -> float:
        """Seconds from the device's last heartbeat (or boot-up) to `now`, on the frames' clock
        (their timestamps: simulated time in lockstep); inf if none came yet."""
        return self.node(node_or_name).age(now)

    def nodes_missing(self, now: float, timeout_s: float) -> list[str]:
        """Devices whose last heartbeat is older than `timeout_s` at `now` (or that never sent
        one), in config order; devices configured with heartbeat_ms 0 are not supervised."""
        nodes = self.nodes.values()
        for n in nodes:  # every cycle: find out first whether there is anything to list
            if n.heartbeat_ms > 0 and now - n.last_heartbeat > timeout_s:
                break
        else:
            return []
        return [n.name for n in nodes if n.heartbeat_ms > 0 and now - n.last_heartbeat > timeout_s]

    def nodes_not_in(self, state: NmtState = NmtState.OPERATIONAL) -> list[str]:
        """Devices whose last heartbeat did not report `state` (or that sent none)."""
        return [n.name for n in self.nodes.values() if n.state is not state]

    def reset_fault(self, stamp: float) -> None:
        """Send a rising edge of R with the valve DISABLED at 0 mA (two frames if the last
        control word sent already held R). The amplifier then reports DISABLED; re-arm with
        write(0, CW_HOLD) and write(u, CW_ACTIVE)."""
        r = int(ControlWord.RESET)
        if self.valve.control_word & r:
            self.write(0.0, int(CW_DISABLED), stamp)
        self.write(0.0, int(CW_DISABLED) | r, stamp)

    def end_cycle(self) -> None:
        """End the cycle's read: the clients without a valid frame in it age (`stale_cycles`)."""
        end_cycle_of(self.clients)

    def write(self, current_ma: float, control_word: int, stamp: float) -> None:
        self.send(self.valve.setpoint_frame(current_ma, control_word, stamp))

    def disable(self, stamp: float) -> None:
        """Command the amplifier to DISABLED with zero setpoint."""
        self.write(0.0, int(CW_DISABLED), stamp)

    def counters(self) -> dict[str, dict[str, int] | int]:
        nodes = self.nodes
        out: dict[str, dict[str, int] | int] = {
            name: c.counters() | nodes[name].counters() for name, c in self.sensors.items()
        }
        out["valve"] = self.valve.counters() | nodes["valve"].counters()
        out["heartbeats_sent"] = self.heartbeats_sent
        out["foreign_frames"] = self.foreign_frames
        out["unexpected_frames"] = self.unexpected_frames
        out["late_frames"] = self.late_frames
        out["tx_errors"] = self.tx_errors
        out["rx_errors"] = self.rx_errors
        return out

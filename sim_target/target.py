"""The simulated rig on the bus: the plant behind device twins that only speak the wire protocol."""

from __future__ import annotations

import sys
import threading
import time
from collections import deque
from collections.abc import Mapping, Sequence
from typing import Any

import can
import numpy as np

from drivers.config import DevicesConfig
from drivers.protocol import (
    EMCY_DEVICE_HARDWARE,
    NMT_COB_ID,
    SDO_REQUEST_BASE,
    FaultReason,
    NmtCommand,
    ValveState,
    decode_nmt,
    encode_heartbeat,
)
from sim_target.chambers import TwoChamberPlant
from sim_target.config import SimulationConfig, build_load
from sim_target.faults import FaultInjector, FaultSpec
from sim_target.nodes import SensorNode, SimNetwork, TwinNode, ValveNode
from sim_target.plant import LoadForce, Plant, PlantParams
from sim_target.twins import NoiseSource, SensorTwin, ValveAmplifierTwin

TRUTH_KEYS = ("x1", "x2", "x3", "x4", "x5", "f_l", "f_f", "u_ma")  # F_L, F_F of (2.39)
CHAMBER_TRUTH_KEYS = (*TRUTH_KEYS, "p_a", "p_b")  # the two-chamber plant adds PA, PB [Pa]
SENSOR_KEYS = ("lvdt", "pressure_a", "pressure_b", "pressure_supply", "load_cell")
MAX_CATCH_UP_PERIODS = 50  # realtime: a longer gap between SYNCs is not simulated in full
_ARMED = (ValveState.HOLD, ValveState.ACTIVE)  # the plant's clock starts in these states
_NEVER = sys.maxsize  # no heartbeat due
_SERVE_POLL_S = 0.05  # realtime: longest wait for a frame before the clock is looked at
_NMT_COMMANDS = frozenset(int(c) for c in NmtCommand)


class SimTarget:
    """Answers SYNC with sensor frames sampled from the plant; applies the received setpoint.

    Each SYNC after the first advances the plant by one control period (lockstep) or by the
    whole periods elapsed on the wall clock since the previous SYNC (realtime), with the valve
    current held from the last setpoint (zero-order hold), and then samples the sensors.

    Every twin is an NMT slave. The twins power up when the target is built (lockstep) or
    started (realtime): each sends its boot-up heartbeat and is PRE-OPERATIONAL, answering no
    SYNC and ignoring RPDOs, until an NMT start for its node or for all; the plant advances on
    every SYNC regardless. Heartbeats (every `heartbeat_ms` of the device's config, in every NMT
    state) follow simulated time in lockstep (sent after a SYNC's process data, once the SYNC's
    time t = k x period has reached the next heartbeat instant; the instants are boot time +
    n x heartbeat_ms, so a run is reproducible) and the wall clock in realtime (from the serving
    thread). Frame timestamps: simulated time in lockstep, time.time() in realtime.

    The valve twin consumes the master's heartbeat (devices.master.node_id, the valve's
    heartbeat_consumer_ms): a heartbeat's arrival counts at its timestamp in lockstep (the
    bench's cycle time) and on the wall clock in realtime; the consumer time is checked with
    the heartbeats (after a SYNC's answer in lockstep; in realtime the serving thread wakes for
    it, frames or not), so a bench that goes silent with the valve enabled faults it
    (ValveAmplifierTwin.check_master) within the consumer time.

    Every twin is an SDO server too (sim_target.nodes: a canopen LocalNode built from the
    device's description, configured as the rig file says): a request (0x600 + node) is
    answered at once, so in lockstep the answer is on the bus when poll() returns, in realtime
    the serving thread answers. Answers go out as the twins' other frames do (fault injection
    sees them). `refuse` (device name -> (index, sub)): that device aborts SDO writes to that
    object (0x08000020), for tests of a bring-up that a device refuses.
    """

    truth_keys: tuple[str, ...] = TRUTH_KEYS  # the names of truth()'s values (log: plant group)

    def __init__(
        self,
        bus: can.BusABC,
        devices: DevicesConfig,
        sim: SimulationConfig,
        period_s: float,
        seed: int,
        realtime: bool = False,
        reset_after_s: float | None = None,
        faults: Sequence[FaultSpec] = (),
        refuse: Mapping[str, tuple[int, int]] | None = None,
    ) -> None:
        self.bus = bus
        self.period_s = period_s
        self.realtime = realtime
        self.substeps = sim.substeps(period_s)
        self.params = self._params0 = sim.true_params()
        self.faults = FaultInjector(faults, seed, devices, self.params) if faults else None
        self._load: LoadForce | None = build_load(sim.load)
        if self.faults is not None:
            self._load = self.faults.load(self._load)
        self.fault_events: deque[dict[str, Any]] = deque()  # begin()'s, for the runner to log
        self.integrator = sim.integrator
        self._chambers = sim.chamber_params()  # None: (2.39)
        if self._chambers is not None:
            self.truth_keys = CHAMBER_TRUTH_KEYS
        self.plant = self._new_plant(self.params)
        # State (2.39) or ChamberState (two chambers), as self.plant's; the faults see either
        self.x: Any = self.plant.initial_state(sim.initial_position_m)
        self.t = 0.0
        self._k = 0  # periods simulated
        self.reset_after_s = reset_after_s  # realtime: a SYNC after this much silence = new run
        self._x0 = self.x
        self.sync_cob_id = devices.sync_cob_id
        present = devices.sensors.present()
        # one independent stream per sensor (and one for the valve current), all from `seed`
        streams = np.random.SeedSequence(seed).spawn(len(present) + 1)
        noise = sim.noise

        def source(level: float, ss: np.random.SeedSequence) -> NoiseSource:
            return NoiseSource(level, noise.distribution, np.random.default_rng(ss))

        descs = devices.descriptions()
        self.sensors = {
            name: SensorTwin(name, cfg, descs[name], source(getattr(noise, name), ss))
            for (name, cfg), ss in zip(present.items(), streams[:-1], strict=True)
        }
        self.valve = ValveAmplifierTwin(
            devices.valve,
            descs["valve"],
            source(noise.valve_current, streams[-1]),
            devices.master.node_id,
        )
        consumer = self.valve.consumer
        self._master_hb_cob = consumer.cob_id if consumer is not None else -1
        self.twins: list[SensorTwin | ValveAmplifierTwin] = [*self.sensors.values(), self.valve]
        self._pdo_sensors: list[tuple[str, SensorTwin]] = []  # the operational sensors
        self._pdo_slots: list[tuple[int, SensorTwin]] = []  # the same, by SENSOR_KEYS index
        self._valve_pdo = False  # the valve is operational
        self._hb_due_ns = _NEVER  # the earliest heartbeat instant of any twin
        self._due_ns = _NEVER  # the earliest of that and the heartbeat consumer's deadline
        self._sync_stamp = 0.0
        self._pending_faults: deque[tuple[int, int]] = deque()  # realtime: injected, not applied
        self._synced = False
        self._last_sync_ns = 0
        self.syncs = 0
        self.ignored_frames = 0
        self.ignored_rpdos = 0  # setpoints that came while the valve was not operational
        self.nmt_commands = 0
        self.error = ""  # realtime: why the serving thread stopped, if it did
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._t0_ns = 0  # realtime: perf_counter_ns at power-up (the heartbeat clock's zero)
        self.sdo_requests = 0
        self.sdo_errors = 0  # requests canopen's SDO server could not take
        self.network = network = SimNetwork(self._send_sdo)
        refuse = dict(refuse or {})
        unknown = set(refuse) - set(descs)
        if unknown:
            raise ValueError(
                f"refuse: no device {', '.join(sorted(unknown))}; the rig has " + ", ".join(descs)
            )
        self.nodes: dict[str, TwinNode] = {}
        clock, changed = self._now_ns, self._nodes_changed
        for name, twin in self.sensors.items():
            self.nodes[name] = SensorNode(
                twin, descs[name], network, clock, changed, refuse.get(name)
            )
        self.valve_node = ValveNode(
            self.valve, descs["valve"], network, clock, changed, refuse.get("valve")
        )
        self.nodes["valve"] = self.valve_node
        self._twin_nodes: list[tuple[SensorTwin | ValveAmplifierTwin, TwinNode]] = [
            *((t, self.nodes[n]) for n, t in self.sensors.items()),
            (self.valve, self.valve_node),
        ]
        self._sdo_cobs = frozenset(SDO_REQUEST_BASE + n.node_id for n in self.nodes.values())
        self._nodes_changed()
        if not realtime:
            self.power_up()

    def _new_plant(self, params: PlantParams) -> Plant | TwoChamberPlant:
        """The configured plant on `params`: (2.39), or the two-chamber plant."""
        if self._chambers is not None:
            return TwoChamberPlant(params, self._chambers, self._load)
        return Plant(params, self._load, self.integrator)

    # -- what the sensors see -------------------------------------------------------------
    def sensor_values(self) -> dict[str, float]:
        """True physical values at the transducers for the current state.

        The three-state model carries only PL = PA - PB; the chambers are split symmetrically
        about half the supply pressure (PA = (Ps + PL)/2, PB = (Ps - PL)/2), as for a matched,
        critically centred valve on a symmetric cylinder. The two-chamber plant has its own PA
        and PB (never below its cavitation floor). The load cell sits between rod and
        load and reads the force the rod transmits: k x1 + b x2 + FL.
        """
        return dict(zip(SENSOR_KEYS, self._true_values(), strict=True))

    def _true_values(self) -> tuple[float, float, float, float, float]:
        """sensor_values() as a tuple in the order of SENSOR_KEYS (the hot path's form)."""
        x = self.x
        x1, x3 = x[0], x[2]
        p = self.params
        ps = p.Ps
        plant = self.plant
        if type(plant) is TwoChamberPlant:
            pa, pb = plant.pressures(x)
            return (x1, pa, pb, ps, p.k * x1 + p.b * x[1] + plant.load_force(self.t, x1, x[1]))
        return (
            x1,
            0.5 * (ps + x3),
            0.5 * (ps - x3),
            ps,
            p.k * x1 + p.b * x[1] + self.plant.load_force(self.t, x1, x[1]),
        )

    def truth(self) -> tuple[float, ...]:
        """Plant state and forces for the log, in the order of `truth_keys` (the two-chamber
        plant: x3 = PL = PA - PB, and PA, PB at the end)."""
        x = self.x
        plant = self.plant
        if type(plant) is TwoChamberPlant:
            return (
                *plant.truth_state(x),
                plant.load_force(self.t, x[0], x[1]),
                plant.friction(x[1]),
                self.valve.current_ma,
                *plant.pressures(x),
            )
        return (
            *x,
            self.plant.load_force(self.t, x[0], x[1]),
            self.plant.friction(x[1]),
            self.valve.current_ma,
        )

    # -- the wire -------------------------------------------------------------------------
    def handle(self, msg: can.Message) -> None:
        cob = msg.arbitration_id
        valve = self.valve
        if msg.is_extended_id or msg.is_remote_frame or msg.is_error_frame:
            self.ignored_frames += 1
        elif cob == self.sync_cob_id:
            self._sync_stamp = msg.timestamp  # lockstep: the bench's clock for this cycle
            self._on_sync()
        elif cob == valve.rpdo_cob_id:
            if self._valve_pdo:
                valve.on_setpoint(msg.data)
            else:
                self.ignored_rpdos += 1
        elif cob == NMT_COB_ID:
            self._on_nmt(msg.data)
        elif cob == self._master_hb_cob:
            now_ns = self._now_ns() if self.realtime else round(msg.timestamp * 1e9)
            valve.on_master_heartbeat(msg.data, now_ns)
            self._update_due()
        elif cob in self._sdo_cobs:
            self._on_sdo(cob, msg)
        else:
            self.ignored_frames += 1
        if valve.outbox:
            self._flush()

    def _on_sdo(self, cob: int, msg: can.Message) -> None:
        """An SDO request to a twin. CiA 301 SDO frames are 8 bytes: a shorter one is ignored,
        as a device's CAN controller would pass it to no SDO server; whatever else canopen's
        server cannot take (an unknown command) must not take the simulated rig down, so it
        is counted and dropped."""
        if len(msg.data) != 8:
            self.ignored_frames += 1
            return
        self.sdo_requests += 1
        try:
            self.network.notify(cob, msg.data, msg.timestamp)
        except Exception:  # noqa: BLE001 - a bus frame must never stop the target
            self.sdo_errors += 1

    def _on_sync(self) -> None:
        periods = 1
        if self.realtime:
            now = time.perf_counter_ns()
            gap_s = (now - self._last_sync_ns) * 1e-9
            if self._synced and self.reset_after_s is not None and gap_s > self.reset_after_s:
                self.reset()
            if self._synced:
                periods = min(max(round(gap_s / self.period_s), 1), MAX_CATCH_UP_PERIODS)
            self._last_sync_ns = now
        faults = self.faults
        if self._synced:
            dt, u = self.period_s, self.valve.current_ma
            for _ in range(periods):
                if faults is not None:
                    self._fault_plant(faults)
                    u, self.x = faults.plant_input(
                        self.t, self.valve.current_ma, self.x, self.params
                    )
                self.x = self.plant.advance(self.x, u, self.t, dt, self.substeps)
                self._k += 1
                self.t = self._k * dt  # k x period: no drift from summing dt
        # The plant's clock starts at the first SYNC that finds the valve armed (HOLD/ACTIVE):
        # the bench's pre-flight SYNCs are answered from the initial state, so the run's
        # cycle 0 sees the plant at t = 0 whatever the pre-flight took.
        if not self._synced and self.valve.state in _ARMED:
            self._synced = True
        self.syncs += 1
        stamp = self._stamp()
        valve = self.valve
        if faults is not None:
            self._faulty_answer(faults, stamp)
        else:
            send = self.bus.send
            if self._pdo_slots:
                values = self._true_values()
                for i, twin in self._pdo_slots:
                    send(twin.frame(values[i], stamp))
            if self._valve_pdo:
                send(valve.status_frame(stamp))
        valve.tick()
        if not self.realtime:
            now_ns = self._now_ns()
            if now_ns >= self._due_ns:
                self._timers(now_ns, stamp)

    def take_events(self) -> list[dict[str, Any]]:
        """Injected faults that started or ended since the last call, for the run's log."""
        out = []
        while self.fault_events:
            out.append(self.fault_events.popleft())
        return out

    def _fault_plant(self, faults: FaultInjector) -> None:
        """The plant's parameters under the faults at self.t (supply loss, obstacle)."""
        p = faults.plant_params(self.t, self._params0, self.x)
        if p is not self.params:
            self.params, self.plant = p, self._new_plant(p)

    def _faulty_answer(self, faults: FaultInjector, stamp: float) -> None:
        """The answer to a SYNC with faults: events, plant, valve, sensors, then the bus."""
        t = self.t
        self.fault_events.extend(faults.begin(t))
        self._fault_plant(faults)  # the supply transducer sees the faulted Ps
        frames = faults.valve(t, self.valve)  # its EMCY goes out through valve.outbox
        if self._pdo_sensors:
            values = self.sensor_values()
            for name, twin in self._pdo_sensors:
                sent = faults.sensor_frame(
                    name, t, twin.frame(faults.sensor_value(name, t, values[name]), stamp)
                )
                if sent is not None:
                    frames.append(sent)
        if self._valve_pdo:
            frames.append(self.valve.status_frame(stamp))
        for frame in faults.outgoing(t, frames, stamp):
            self.bus.send(frame)

    # -- NMT, heartbeats, EMCY -----------------------------------------------------------
    def _now_ns(self) -> int:
        """The nodes' clock: simulated time in lockstep, the wall clock since power-up in
        realtime."""
        if self.realtime:
            return time.perf_counter_ns() - self._t0_ns
        return round(self._sync_stamp * 1e9)

    def _stamp(self) -> float:
        """Frame timestamps: the wall clock in realtime; in lockstep the last SYNC's own
        timestamp, i.e. the bench's time for the cycle (also during pre-flight, before the
        plant's clock starts)."""
        return time.time() if self.realtime else self._sync_stamp

    def _send(self, cob: int, data: bytes, stamp: float) -> None:
        msg = can.Message(timestamp=stamp, arbitration_id=cob, data=data, is_extended_id=False)
        sent = msg if self.faults is None else self.faults.transmit(self.t, msg)
        if sent is not None:
            self.bus.send(sent)

    def _send_sdo(self, cob: int, data: bytes) -> None:
        """An SDO server's answer, stamped as the twins' other frames."""
        self._send(cob, data, self._stamp())

    def power_up(self) -> None:
        """Power the devices up: each boots (boot-up heartbeat) into PRE-OPERATIONAL.

        Called by the constructor in lockstep and by start() in realtime."""
        if self.realtime:
            self._t0_ns = time.perf_counter_ns()
        now_ns, stamp = self._now_ns(), self._stamp()
        for twin in self.twins:
            self._boot(twin, now_ns, stamp)
        self._nmt_changed()

    def _boot(self, twin: SensorTwin | ValveAmplifierTwin, now_ns: int, stamp: float) -> None:
        twin.nmt.boot(now_ns)
        self._send(twin.nmt.heartbeat_cob_id, encode_heartbeat(0x00), stamp)

    def _on_nmt(self, data: bytes | bytearray) -> None:
        decoded = decode_nmt(data)
        if decoded is None:
            self.ignored_frames += 1
            return
        command, node = decoded
        if command not in _NMT_COMMANDS:
            self.ignored_frames += 1  # a command specifier no node knows
            return
        self.nmt_commands += 1
        reset = command in (NmtCommand.RESET_NODE, NmtCommand.RESET_COMMUNICATION)
        now_ns, stamp = (self._now_ns(), self._stamp()) if reset else (0, 0.0)
        for twin, twin_node in self._twin_nodes:
            if node and node != twin.nmt.node_id:
                continue
            if reset:
                application = command == NmtCommand.RESET_NODE
                if application and twin is self.valve:
                    self.valve.power_on()  # the application restarts too
                twin_node.reset(application)
                twin.reset_communication()
                self._boot(twin, now_ns, stamp)
            else:
                twin.nmt.command(command)
        if not self.valve.nmt.operational:
            self.valve.leave_operational()
        self._nmt_changed()

    def _nodes_changed(self) -> None:
        """An object changed what the target caches (SDO write, NMT reset): the heartbeat
        consumer's COB-id, the PDO routing, the heartbeat instants."""
        consumer = self.valve.consumer
        self._master_hb_cob = consumer.cob_id if consumer is not None else -1
        self._nmt_changed()

    def _nmt_changed(self) -> None:
        nodes = self.nodes
        self._pdo_sensors = [
            (n, t) for n, t in self.sensors.items() if t.nmt.operational and nodes[n].tpdo_valid
        ]
        self._pdo_slots = [(SENSOR_KEYS.index(n), t) for n, t in self._pdo_sensors]
        self._valve_pdo = self.valve.nmt.operational and self.valve_node.tpdo_valid
        self._hb_due_ns = min(
            (t.nmt.next_heartbeat_ns for t in self.twins if t.nmt.next_heartbeat_ns >= 0),
            default=_NEVER,
        )
        self._update_due()

    def _update_due(self) -> None:
        consumer = self.valve.consumer
        deadline = consumer.deadline_ns if consumer is not None else -1
        hb = self._hb_due_ns
        self._due_ns = deadline if 0 <= deadline < hb else hb

    def _timers(self, now_ns: int, stamp: float) -> None:
        """What is due at `now_ns`: the twins' heartbeats, the master's heartbeat consumer."""
        if now_ns >= self._hb_due_ns:
            self._heartbeats(now_ns, stamp)
        valve = self.valve
        if valve.consumer is not None:
            valve.check_master(now_ns)
            if valve.outbox:
                self._flush()
        self._update_due()

    def _heartbeats(self, now_ns: int, stamp: float) -> None:
        due = _NEVER
        for twin in self.twins:
            nmt = twin.nmt
            if nmt.heartbeat_due(now_ns):
                self._send(nmt.heartbeat_cob_id, encode_heartbeat(nmt.state), stamp)
            if 0 <= nmt.next_heartbeat_ns < due:
                due = nmt.next_heartbeat_ns
        self._hb_due_ns = due

    def _flush(self) -> None:
        """Send the frames the valve twin raised itself (EMCY)."""
        stamp = self._stamp()
        out = self.valve.outbox
        for cob, data in out:
            self._send(cob, data, stamp)
        out.clear()

    def inject_fault(
        self, code: int = EMCY_DEVICE_HARDWARE, reason: int = FaultReason.INJECTED
    ) -> None:
        """A valve amplifier fault (ValveAmplifierTwin.inject_fault), its EMCY on the bus.

        Lockstep: at once (call it between cycles; the EMCY's timestamp is the last SYNC's
        time). Realtime: safe from any thread; the serving thread applies it within
        `_SERVE_POLL_S` (at the next frame it takes, i.e. within a control period)."""
        if self.realtime and self._thread is not None:
            self._pending_faults.append((code, int(reason)))
            return
        self.valve.inject_fault(code, reason)
        self._flush()

    def reset(self) -> None:
        """Back to the initial state (plant at rest, valve powered up afresh: DISABLED, output
        off, no fault, a heartbeat-loss fault included), as a fresh rig. The NMT states and
        the valve's heartbeat monitoring are kept: the bench that caused the reset by a SYNC
        after a silence has sent its NMT start and its first heartbeat already."""
        self.x, self.t, self._k, self._synced = self._x0, 0.0, 0, False
        self.valve.power_on()
        if self.faults is not None:
            self.faults.reset()
            self.params, self.plant = self._params0, self._new_plant(self._params0)

    def poll(self) -> None:
        """Process every frame waiting on the bus (lockstep: called by the runner each cycle)."""
        recv, handle = self.bus.recv, self.handle
        msg = recv(0.0)
        while msg is not None:
            handle(msg)
            msg = recv(0.0)

    # -- realtime: serve from a thread ----------------------------------------------------
    def start(self) -> None:
        """Power the devices up and serve the bus from a daemon thread until stop()."""
        self.power_up()
        self._thread = threading.Thread(target=self._serve, name="sim-target", daemon=True)
        self._thread.start()

    def service(self, stamp: float | None = None) -> float:
        """What is due between frames: the twins' heartbeats, the master's heartbeat consumer,
        faults injected from another thread; the seconds until the next is due (at most
        `_SERVE_POLL_S`, the longest a caller should wait for a frame before calling again).

        Realtime: on the wall clock; the serving thread calls it, and so does a caller that
        drives the target synchronously instead (the EtherCAT gateway's socket loop). Lockstep:
        at `stamp`, the bench's time when no frame came (default: the last SYNC's), e.g. for
        frames lost before they reached the devices."""
        if self.realtime:
            now_ns, stamp = time.perf_counter_ns() - self._t0_ns, time.time()
        else:
            stamp = self._sync_stamp if stamp is None else stamp
            now_ns = round(stamp * 1e9)
        if now_ns >= self._due_ns:
            self._timers(now_ns, stamp)
        faults = self._pending_faults
        while faults:
            self.valve.inject_fault(*faults.popleft())
            self._flush()
        return min(_SERVE_POLL_S, max(0.0, (self._due_ns - now_ns) * 1e-9))

    def _serve(self) -> None:
        recv, handle, service = self.bus.recv, self.handle, self.service
        while not self._stop.is_set():
            try:
                wait = service()
                try:
                    msg = recv(wait)
                except can.CanError:
                    continue
                if msg is not None:
                    handle(msg)
            except Exception as exc:  # noqa: BLE001 - a broken simulation goes silent
                self.error = f"{type(exc).__name__}: {exc}"
                return

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

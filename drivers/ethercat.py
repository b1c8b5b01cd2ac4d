"""The rig's devices over an EtherCAT segment (pysoem, i.e. SOEM): the same device clients and
codecs as over CAN, on the process image instead of PDO frames.

A device is described once: by its EDS (objects, scaling) and the rig file's entry; over
EtherCAT its process data is the PDOs of its slave, whose ESI (drivers.esi) lists the same
objects. `map_slaves` checks that, once, when the rig file is loaded; the device clients then
decode the slave's input bytes with the codec compiled from the description, exactly as they
decode a CAN frame's payload.

One cycle is one logical read-write datagram (LRW) over the whole image, as TwinCAT and the
SOEM examples run it: the frame sent at the start of cycle n carries the outputs written in
cycle n-1 and brings back the inputs of cycle n (so a set-point reaches the valve one period
after it was computed, not a fraction of one as over CAN). Its working counter is checked
every cycle: only a frame back with the expected count makes the devices' values fresh; a lost
frame (no answer within the cycle's read budget) and a wrong count are counted, and a wrong
count reads the slaves' AL states, so that a slave which left OP is named (`link_problem`,
the supervisor's `ethercat` rule).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from canopen.objectdictionary import ObjectDictionary
from canopen.sdo import SdoAbortedError, SdoCommunicationError

from drivers.bringup import Exchange, bring_up
from drivers.config import DevicesConfig, SlaveConfig
from drivers.description import Description, PdoLayout, find_description
from drivers.esi import EsiDevice, EsiError, Pdo, read_esi
from drivers.mapping import DescriptionError
from drivers.pdo import begin_cycle_of, end_cycle_of, quiet_of, silent_of
from drivers.protocol import CW_DISABLED, NmtCommand
from drivers.sensor import SensorClient
from drivers.valve import ValveAmplifierClient

# AL states (ETG.1000.6 table 9), as SOEM numbers them
INIT, PREOP, SAFEOP, OP = 0x1, 0x2, 0x4, 0x8
STATE_NAMES = {INIT: "INIT", PREOP: "PRE-OP", 0x3: "BOOT", SAFEOP: "SAFE-OP", OP: "OP"}
# NMT commands and the AL state each asks for: CoE devices follow the CANopen state model
# (ETG.1000.6 5.3: INIT ~ reset, PRE-OP ~ pre-operational, SAFE-OP ~ stopped, OP ~ operational)
NMT_TO_AL = {
    int(NmtCommand.START): OP,
    int(NmtCommand.ENTER_PRE_OPERATIONAL): PREOP,
    int(NmtCommand.STOP): SAFEOP,
    int(NmtCommand.RESET_NODE): INIT,
    int(NmtCommand.RESET_COMMUNICATION): INIT,
}
STATE_TIMEOUT_US = 3_000_000  # a state change the bench waits for (SOEM's examples: 8 s)
OP_POLL_US = 10_000  # while waiting for OP: a state check, then a frame of process data
LOCKSTEP_TIMEOUT_US = 1_000_000  # lockstep: the segment steps its plant, then answers
FLUSH_TIMEOUT_US = 2_000  # an exchange outside the cycle (the valve's final DISABLED)

Exchanged = Callable[[float, bytes, bytes, int, int], None]  # (stamp, out, in, wkc, expected)


def state_name(state: int) -> str:
    base = STATE_NAMES.get(state & 0x0F, f"0x{state & 0x0F:X}")
    return f"{base}+ERROR" if state & 0x10 else base


@dataclass(frozen=True)
class SlaveMap:
    """One slave as the rig file places it: segment position (1-based), the device it
    carries, the ESI it must match, and where the device's PDOs sit in its process data."""

    position: int
    device: str
    esi: EsiDevice
    key: str  # bus.slaves[i], for messages
    input_size: int  # bytes of the slave's inputs (its TxPDOs)
    output_size: int  # bytes of its outputs (RxPDOs)

    def label(self) -> str:
        return f"slave {self.position} ({self.esi.name}, {self.device})"


def _entries(pdos: tuple[Pdo, ...]) -> list[tuple[int, int, int]]:
    return [(e.index, e.subindex, e.bitlen) for p in pdos for e in p.entries]


def _objects(layout: PdoLayout) -> list[tuple[int, int, int]]:
    return [(o.index, o.sub, o.bits) for o in layout.objects]


def _show(entries: list[tuple[int, int, int]]) -> str:
    return ", ".join(f"0x{i:04X}:{s} ({b} bit)" for i, s, b in entries) or "nothing"


def _same_objects(
    key: str, what: str, esi: EsiDevice, pdos: tuple[Pdo, ...], desc: Description, layout
) -> None:
    got, want = _entries(pdos), (_objects(layout) if layout is not None else [])
    if got != want:
        raise DescriptionError(
            f"{key}: the {what} of {esi.name} ({esi.source}) map {_show(got)}; device "
            f"{desc.name}'s description ({desc.path.name}) maps {_show(want)}: a device is "
            "described once, so its slave's PDOs must be its own objects, in order"
        )


def map_slaves(
    slaves: list[SlaveConfig], devices: DevicesConfig, base_dir: Path | None = None
) -> tuple[SlaveMap, ...]:
    """The rig file's slave list checked against its devices: every device carried by one
    slave, each slave's ESI readable, its TxPDOs the device's TPDO objects and its RxPDOs its
    RPDO objects (the valve's set-point). DescriptionError naming the key otherwise."""
    descs = devices.descriptions()
    out: list[SlaveMap] = []
    seen: dict[str, str] = {}
    for i, s in enumerate(slaves):
        key = f"bus.slaves[{i}]"
        if s.device not in descs:
            raise DescriptionError(
                f"{key}.device: {s.device!r} is not a device of this rig; expected one of "
                + ", ".join(descs)
            )
        if s.device in seen:
            raise DescriptionError(f"{key}.device: {s.device} is carried by {seen[s.device]} too")
        seen[s.device] = key
        try:
            path = find_description(s.esi, base_dir, key=f"{key}.esi")
            esi = read_esi(path, s.type)
        except EsiError as exc:
            raise DescriptionError(f"{key}.esi: {exc}") from None
        desc = descs[s.device]
        _same_objects(key, "TxPDOs (inputs)", esi, esi.txpdos, desc, desc.tpdo)
        _same_objects(key, "RxPDOs (outputs)", esi, esi.rxpdos, desc, desc.rpdo)
        in_bits = sum(p.bitlen for p in esi.txpdos)
        out_bits = sum(p.bitlen for p in esi.rxpdos)
        out.append(SlaveMap(i + 1, s.device, esi, key, (in_bits + 7) // 8, (out_bits + 7) // 8))
    missing = [n for n in descs if n not in seen]
    if missing:
        raise DescriptionError(
            f"bus.slaves: no slave carries {', '.join(missing)}; every device of the rig is "
            "one slave of the segment"
        )
    return tuple(out)


class CoeSdo:
    """One slave's SDO over its CoE mailbox (pysoem's sdo_read / sdo_write), with the face of
    canopen's SdoClient that drivers.bringup and the `sdo` command use (`od`, `upload`,
    `download`): an abort is canopen's SdoAbortedError with its code, any other failure
    (no mailbox answer, a wrong working counter) its SdoCommunicationError."""

    def __init__(self, slave: Any, od: ObjectDictionary, label: str) -> None:
        self._slave = slave
        self.od = od
        self.label = label
        self.network = None  # no canopen network behind it (drivers.sdo.error_text)

    def _call(self, what: str, fn: Callable[[], Any]) -> Any:
        try:
            return fn()
        except Exception as exc:  # noqa: BLE001 - pysoem.SdoError, MailboxError, WkcError
            code = getattr(exc, "abort_code", None)
            if isinstance(code, int) and code:
                raise SdoAbortedError(code) from None
            raise SdoCommunicationError(f"CoE {what} of {self.label}: {exc}") from None

    def upload(self, index: int, sub: int) -> bytes:
        return bytes(self._call("read", lambda: self._slave.sdo_read(index, sub)))

    def download(self, index: int, sub: int, data: bytes, force_segment: bool = False) -> None:
        self._call("write", lambda: self._slave.sdo_write(index, sub, bytes(data)))


class EthercatRigDrivers:
    """Drives one rig's devices over an EtherCAT segment through a pysoem `Master` it is
    handed, opened on the segment's interface (it never opens or closes one).

    The runner's cycle calls the same steps as on `drivers.rig.RigDrivers`: `begin_cycle`
    sends the frame, `collect` (realtime, until the read budget's deadline) or `drain`
    (lockstep: the simulated segment answers once its plant has stepped) takes its answer,
    `end_cycle` ages the devices that got nothing, `write` puts the valve's set-point into the
    outputs the next frame carries. `nmt` asks the slaves for the AL state that is the NMT
    command's counterpart (NMT_TO_AL). `bring_up` scans and checks the segment.

    `exchanged`, if set, sees every process-data exchange (for the log): the stamp, the
    output image sent, the input image received (empty for a lost frame), the working counter
    (-1: lost) and the expected one.
    """

    def __init__(
        self,
        master: Any,
        devices: DevicesConfig,
        slaves: tuple[SlaveMap, ...],
        ifname: str,
        *,
        receive_timeout_us: int = 0,
        lockstep: bool = False,
        exchanged: Exchanged | None = None,
    ) -> None:
        self.master = master
        self.ifname = ifname
        self.maps = slaves
        self.exchanged = exchanged
        descs = self._descriptions = devices.descriptions()
        self.sensors = {name: SensorClient(name, descs[name]) for name in devices.sensors.present()}
        self.valve = ValveAmplifierClient(descs["valve"])
        self.clients = [*self.sensors.values(), self.valve]
        self._names = [*self.sensors, "valve"]
        self._by_device = {"valve": self.valve, **self.sensors}
        self.receive_timeout_us = receive_timeout_us
        self.lockstep = lockstep  # the simulated segment steps its plant per frame
        self._flush_us = LOCKSTEP_TIMEOUT_US if lockstep else FLUSH_TIMEOUT_US
        self._safeop_wkc = 0
        self._operational = False  # in OP: out-of-cycle frames expect the full count
        self._op_refused = ""  # the slaves that did not reach OP when it was asked for
        self.expected_wkc = 0
        # (client.take, slave, client) of every slave with inputs
        self._inputs: list[tuple[Callable[[bytes], None], Any, Any]] = []
        self._valve_slave: Any = None
        self._outputs = b""  # the valve's set-point payload staged for the next frame
        self._sent = b""
        self._in_cycle = False
        self._stamp = 0.0
        self.configured = False
        self.exchanges = 0
        self.lost_frames = 0
        self.lost_in_row = 0
        self.longest_loss = 0  # the most frames lost in a row
        self.wkc_errors = 0
        self.tx_errors = 0
        self.rx_errors = 0
        self.state_reads = 0
        self.not_operational: list[str] = []  # slaves found outside OP (a wrong WKC's check)
        # what RigDrivers has and a second master on CAN means: on EtherCAT the master owns
        # the frame, so there is none to count
        self.foreign_frames = 0
        self.foreign_by_id: dict[int, int] = {}

    # -- bring-up -------------------------------------------------------------------------
    def bring_up(
        self,
        log: Callable[[str, dict[str, Any]], None] | None = None,
        on_exchange: Callable[[Exchange], None] | None = None,
    ) -> str:
        """Scan the segment, compare every slave's identity (its SII: vendor id, product code,
        revision) with its ESI; in PRE-OP, the devices whose slaves speak CoE checked and
        configured by SDO over their mailboxes as over CAN (drivers.bringup: identity 0x1018,
        the rig file's parameters written and read back; each exchange to `on_exchange`); map
        the process image, go to SAFE-OP and check the working counter the image needs. ''
        when the segment is the rig file's, else why not. OP is asked for by `nmt(START)`, as
        the CAN nodes are started."""
        failed = self.scan(log)
        if failed:
            return failed
        m = self.master
        n = len(m.slaves)
        failed = self._coe_bring_up(on_exchange)
        if failed:
            return failed
        size = m.config_map()
        for s, mp in zip(m.slaves, self.maps, strict=True):
            if len(s.input) != mp.input_size or len(s.output) != mp.output_size:
                return (
                    f"ethercat: {mp.label()} maps {len(s.input)} input and {len(s.output)} "
                    f"output bytes; its ESI's PDOs hold {mp.input_size} and {mp.output_size}"
                )
        if m.state_check(SAFEOP, STATE_TIMEOUT_US) != SAFEOP:
            m.read_state()
            return "ethercat: the segment did not reach SAFE-OP: " + self._states_text(SAFEOP)
        self.expected_wkc = m.expected_wkc
        self._inputs = [
            (self._by_device[mp.device].take, s, self._by_device[mp.device])
            for s, mp in zip(m.slaves, self.maps, strict=True)
            if mp.input_size
        ]
        self._safeop_wkc = len(self._inputs)  # SAFE-OP: inputs count, outputs do not
        self._valve_slave = next(
            s for s, mp in zip(m.slaves, self.maps, strict=True) if mp.device == "valve"
        )
        self.configured = True
        self.write(0.0, int(CW_DISABLED), 0.0)
        if log is not None:
            log(
                f"ethercat: {n} slaves identified, image {size} bytes, SAFE-OP, expected "
                f"working counter {self.expected_wkc}",
                {
                    "slaves": [
                        {"position": mp.position, "name": s.name, "device": mp.device}
                        for s, mp in zip(m.slaves, self.maps, strict=True)
                    ],
                    "image_bytes": size,
                    "expected_wkc": self.expected_wkc,
                },
            )
        return ""

    def scan(self, log: Callable[[str, dict[str, Any]], None] | None = None) -> str:
        """`config_init` (the slaves to PRE-OP) and every slave's identity (its SII) compared
        with its ESI; '' when the segment is the rig file's, else why not."""
        m = self.master
        self.configured = False
        n = m.config_init()
        if log is not None:
            log(f"ethercat: config_init on {self.ifname}: {n} slaves", {"slaves": n})
        if n is None or n <= 0:
            return (
                f"ethercat: no slave answered on {self.ifname} (is the segment powered and "
                "cabled to this interface?)"
            )
        if n != len(self.maps):
            found = ", ".join(f"{i + 1}: {s.name}" for i, s in enumerate(m.slaves))
            return (
                f"ethercat: {n} slaves on {self.ifname} ({found}); the rig file's bus.slaves "
                f"lists {len(self.maps)}"
            )
        for s, mp in zip(m.slaves, self.maps, strict=True):
            got = (s.man, s.id, s.rev)
            if got != mp.esi.identity():
                want = mp.esi.identity()
                return (
                    f"ethercat: {mp.key}: slave {mp.position} is {s.name} (vendor 0x{got[0]:08X}, "
                    f"product 0x{got[1]:08X}, revision 0x{got[2]:08X}); {mp.esi.source} says "
                    f"{mp.esi.name} (vendor 0x{want[0]:08X}, product 0x{want[1]:08X}, "
                    f"revision 0x{want[2]:08X})"
                )
        return ""

    def node_of(self, device: str) -> int:
        return self._descriptions[device].node_id

    def coe_clients(self) -> dict[str, CoeSdo]:
        """The SDO client of every device whose slave has a CoE mailbox (its ESI says so), by
        device name; after `config_init`."""
        descs = self._descriptions
        return {
            mp.device: CoeSdo(s, descs[mp.device].od(), mp.label())
            for s, mp in zip(self.master.slaves, self.maps, strict=True)
            if mp.esi.coe
        }

    def _coe_bring_up(self, on_exchange: Callable[[Exchange], None] | None) -> str:
        clients = self.coe_clients()
        if not clients:
            return ""
        descs = [self._descriptions[name].over_ethercat() for name in clients]
        failed = bring_up(descs, clients, on_exchange)
        return f"ethercat: {failed}" if failed else ""

    def _states_text(self, want: int) -> str:
        """The slaves not in `want`, with their AL state and status code (after read_state)."""
        out = []
        for s, mp in zip(self.master.slaves, self.maps, strict=True):
            if s.state != want:
                out.append(
                    f"{mp.label()} in {state_name(s.state)} (AL status code 0x{s.al_status:04X})"
                )
        return "; ".join(out) or "every slave reports it"

    def nmt(self, command: int, node: int = 0, *, stamp: float | None = None) -> bool:
        """Ask every slave for the AL state of an NMT command (NMT_TO_AL; `node` is ignored:
        the segment's slaves move together). OP is waited for, with process data flowing as
        the slaves need (ETG: outputs valid before OP); a slave that does not get there is
        named by `link_problem`. False when the segment is not configured or it failed."""
        state = NMT_TO_AL.get(int(command))
        if state is None or not self.configured:
            return False
        m = self.master
        if state == OP:
            self._exchange()
        m.state = state
        m.write_state()
        self._operational = False
        if state != OP:
            return True
        deadline = time.perf_counter_ns() + STATE_TIMEOUT_US * 1000
        while m.state_check(OP, OP_POLL_US) != OP:
            if time.perf_counter_ns() > deadline:
                m.read_state()
                self._op_refused = self._states_text(OP)
                return False
            self._exchange()
        self._operational, self._op_refused = True, ""
        return True

    # -- the cycle ------------------------------------------------------------------------
    def begin_cycle(self, stamp: float) -> None:
        """The cycle's frame out: the outputs written last cycle, the inputs to come back."""
        begin_cycle_of(self.clients)
        self._stamp = stamp
        self._send()

    def _send(self) -> None:
        valve = self._valve_slave
        if valve is not None:
            valve.output = self._outputs
        self._sent = self._outputs
        try:
            self.master.send_processdata()
        except Exception:  # noqa: BLE001 - a dead interface must not raise in the cycle
            self.tx_errors += 1
        self._in_cycle = True

    def collect(self, deadline_ns: int) -> None:
        """Wait for the frame until the deadline (or `receive_timeout_us`) and take it."""
        timeout = LOCKSTEP_TIMEOUT_US if self.lockstep else self.receive_timeout_us
        if not timeout:
            timeout = max(1, (deadline_ns - time.perf_counter_ns()) // 1000)
        self._receive(timeout)

    def drain(self) -> int:
        """Lockstep: wait for the frame (the simulated segment steps its plant first)."""
        if self._in_cycle:
            self._receive(LOCKSTEP_TIMEOUT_US)
        return 0

    _drain = drain

    def _receive(self, timeout_us: int, cycle: bool = True) -> None:
        """The answer to the frame sent: in a cycle, the devices' values taken (when the
        working counter is the expected one), losses and wrong counts counted; outside one
        (arming, the final DISABLED), only logged."""
        self._in_cycle = False
        try:
            wkc = self.master.receive_processdata(timeout_us)
        except Exception:  # noqa: BLE001 - counted, the devices go stale
            self.rx_errors += 1
            wkc = -1
        self.exchanges += 1
        got = b""
        expected = self.expected_wkc if cycle or self._operational else self._safeop_wkc
        if not cycle:
            pass
        elif wkc == expected:
            self.lost_in_row = 0
            self.not_operational = []  # every slave counted: all are in OP again
            images = []
            for take, slave, client in self._inputs:
                last = client.counter
                data = slave.input  # (pysoem copies the slave's part of the image)
                take(data)
                if client.counter == last and client.counter_at >= 0:
                    client.fresh = False  # the slave's inputs, not updated by its device
                images.append(data)
            if self.exchanged is not None:
                got = b"".join(images)
        elif wkc < 0:
            self.lost_frames += 1
            self.lost_in_row += 1
            self.longest_loss = max(self.longest_loss, self.lost_in_row)
        else:
            self.wkc_errors += 1
            self.lost_in_row = 0
            self._check_states()
        if self.exchanged is not None:
            self.exchanged(self._stamp, self._sent, got, wkc, expected)

    def _check_states(self) -> None:
        """A wrong working counter: which slaves are not in OP (one more frame, only now)."""
        self.state_reads += 1
        try:
            self.master.read_state()
        except Exception:  # noqa: BLE001 - the next cycle tries again
            return
        self.not_operational = [
            mp.label() + (f" in {state_name(s.state)}" if s.state else " not answering")
            for s, mp in zip(self.master.slaves, self.maps, strict=True)
            if s.state != OP
        ]

    def _exchange(self) -> None:
        """One exchange outside the cycle (arming, the final DISABLED): a cycle's frame still
        unanswered is taken first."""
        if self._in_cycle:
            self._receive(self._flush_us)
        self._send()
        self._receive(self._flush_us, cycle=False)

    def end_cycle(self) -> None:
        end_cycle_of(self.clients)

    def write(self, current_ma: float, control_word: int, stamp: float) -> None:
        """The valve's set-point into the outputs the next frame carries."""
        self._outputs = self.valve.setpoint_payload(current_ma, control_word)

    def disable(self, stamp: float) -> None:
        """DISABLED at zero set-point, out at once in a frame of its own (inside a cycle after
        that cycle's answer), so that it is on the wire whatever ends the run."""
        self.write(0.0, int(CW_DISABLED), stamp)
        if self.configured:
            self._stamp = stamp
            self._exchange()

    # -- what the supervisor and the summary read -----------------------------------------
    def link_problem(self) -> str:
        """'' while the segment works; else what is wrong with it: slaves out of OP (found
        after a wrong working counter)."""
        if self._op_refused:
            return "EtherCAT: the segment did not reach OP: " + self._op_refused
        if self.not_operational:
            return "EtherCAT slave left OP: " + "; ".join(self.not_operational)
        return ""

    def quiet(self) -> dict[str, int]:
        return quiet_of(self._names, self.clients)

    def silent(self) -> list[str]:
        return silent_of(self._names, self.clients)

    def nodes_missing(self, now: float, timeout_s: float) -> list[str]:
        """No heartbeats on EtherCAT: the working counter of every frame stands for them."""
        return []

    def foreign_summary(self) -> str:
        return ""

    def counters(self) -> dict[str, dict[str, int] | int]:
        out: dict[str, dict[str, int] | int] = {
            name: c.counters() for name, c in self.sensors.items()
        }
        out["valve"] = self.valve.counters()
        out["ethercat"] = {
            "exchanges": self.exchanges,
            "lost_frames": self.lost_frames,
            "longest_loss": self.longest_loss,
            "wkc_errors": self.wkc_errors,
            "expected_wkc": self.expected_wkc,
            "state_reads": self.state_reads,
        }
        out["tx_errors"] = self.tx_errors
        out["rx_errors"] = self.rx_errors
        return out

"""The bench's SDO client: canopen's `SdoClient` over the bus `RigDrivers` owns.

The bench reads its bus itself (RigDrivers, each cycle), so canopen gets no notifier thread of
its own here. `BusNetwork` is a `canopen.Network` whose `send_message` sends through
`RigDrivers.send` (the frame tap logs it) and then pumps the bus until the answer came: on a
simulated rig in lockstep it first lets the target process the request (`poll`, so the twin
answers within the call); on a real rig (or a realtime simulation) it waits on `bus.recv` up
to `timeout_s`. The SDO response (0x580 + node) goes to `Network.notify`, where canopen's
`SdoClient` finds it; every other frame to `RigDrivers.dispatch`, so heartbeats, boot-ups,
EMCY frames and a second master's frames reach the drivers as in a cycle.

canopen 2.4.1's SdoClient sends a request (`send_request` -> `network.send_message`) and
then takes the answer from its queue (`read_response`, waiting up to `RESPONSE_TIMEOUT`, 0.3
s by default), with `MAX_RETRIES` 1 (no second attempt: after a timeout it sends an abort,
0x05040000, and raises SdoCommunicationError). Here the waiting is the pump's, done inside
`send_message`, so by the time `read_response` looks the answer is in the queue or will not
come: the clients get `RESPONSE_TIMEOUT` 0 (no second wait of 0.3 s per missing answer).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Protocol

import can
import canopen
from canopen.objectdictionary import ObjectDictionary, ODArray, ODRecord, ODVariable, datatypes
from canopen.sdo import SdoAbortedError, SdoClient, SdoCommunicationError

from drivers.protocol import HEARTBEAT_BASE, SDO_REQUEST_BASE, SDO_RESPONSE_BASE
from drivers.rig import RigDrivers

CLIENT_ABORT = 0x80  # command specifier of an abort: the server does not answer it
DEFAULT_TIMEOUT_S = 0.5  # how long a real device gets to answer one SDO request


# CiA 301 data type names by code (canopen.objectdictionary.datatypes), e.g. 7 -> UNSIGNED32
TYPE_NAMES: dict[int, str] = {
    code: name
    for name, code in vars(datatypes).items()
    if name.isupper() and isinstance(code, int) and code < datatypes.PDO_COMMUNICATION_PARAMETER
}
TYPE_CODES = {name: code for code, name in TYPE_NAMES.items()}

# canopen logs a client's abort and a retry at ERROR/WARNING; the bench names the failure in
# its own one line (and the log's event), so that text is not also printed to stderr
logging.getLogger("canopen.sdo.client").addHandler(logging.NullHandler())


def object_text(index: int, sub: int, od: ObjectDictionary | None = None) -> str:
    """'0x1017' for a plain variable (sub 0 of an object the EDS has as a VAR, or does not
    have), else '0x1018:2'."""
    if sub == 0 and (od is None or not isinstance(od.get(index), (ODRecord, ODArray))):
        return f"0x{index:04X}"
    return f"0x{index:04X}:{sub}"


def variable_name(var: ODVariable) -> str:
    """The EDS's name of a variable, its record's or array's first: 'Identity.Vendor-ID'."""
    parent = var.parent
    if isinstance(parent, (ODRecord, ODArray)):
        return f"{parent.name}.{var.name}"
    return var.name


def format_value(value: object, data_type: int | None) -> str:
    """A value as an operator reads it: unsigned in hex (8 digits for 32 bit; 8 and 16 bit
    also in decimal), signed in decimal, reals with their full precision (repr)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return repr(value) if isinstance(value, str) else str(value)
    if isinstance(value, float):
        return repr(value)
    if data_type in datatypes.UNSIGNED_TYPES:
        size = ODVariable.STRUCT_TYPES[data_type].size
        hexed = f"0x{value:0{2 * size}X}"
        return hexed if size >= 4 else f"{value} ({hexed})"
    return str(value)


class SdoLink(Protocol):
    """What the bring-up and the `sdo` command use of an SDO client: canopen's SdoClient over
    CAN, drivers.ethercat.CoeSdo over an EtherCAT slave's mailbox."""

    od: ObjectDictionary

    def upload(self, index: int, subindex: int) -> bytes: ...
    def download(
        self, index: int, subindex: int, data: bytes, force_segment: bool = False
    ) -> None: ...


def error_text(exc: Exception, sdo: SdoLink | None = None) -> str:
    """What went wrong with one SDO exchange, for a one-line message: 'SDO abort 0x06010002
    (Attempt to write a read only object)', 'no SDO response within 0.5 s' (the timeout
    named when `sdo` is on a BusNetwork), or the error itself."""
    if isinstance(exc, SdoAbortedError):
        text = SdoAbortedError.CODES.get(exc.code, "an abort code canopen does not know")
        return f"SDO abort 0x{exc.code:08X} ({text})"
    if isinstance(exc, SdoCommunicationError):
        if "No SDO response" not in str(exc):
            return f"SDO error: {exc}"
        network = getattr(sdo, "network", None)
        if not isinstance(network, BusNetwork):
            return "no SDO response"
        if network.poll is not None:  # lockstep: the twins answer within the poll, or never
            return "no SDO response (the simulated rig did not answer)"
        return f"no SDO response within {network.timeout_s:g} s"
    return f"{type(exc).__name__}: {exc}"


def is_sdo_response(msg: can.Message) -> bool:
    cob = msg.arbitration_id
    return (
        SDO_RESPONSE_BASE < cob <= SDO_RESPONSE_BASE + 127
        and not msg.is_extended_id
        and not msg.is_error_frame
        and not msg.is_remote_frame
    )


class BusNetwork(canopen.Network):
    """canopen's Network over the drivers' bus, pumped by the requests themselves.

    `poll` (lockstep) is the simulated target's: called after each request is sent, so the
    twins answer before the bus is read; None on a real rig or a realtime simulation, where the
    pump waits on `bus.recv` up to `timeout_s`. `stamp()` timestamps the frames sent (the
    cycle clock: 0.0 before the first cycle in lockstep). `observe`, if set, sees every frame
    the pump takes (the `devices` scan reads the nodes' heartbeats there).
    """

    def __init__(
        self,
        drivers: RigDrivers,
        *,
        poll: Callable[[], None] | None = None,
        timeout_s: float = DEFAULT_TIMEOUT_S,
        stamp: Callable[[], float] | None = None,
        observe: Callable[[can.Message], None] | None = None,
    ) -> None:
        super().__init__(drivers.bus)  # no connect(): no notifier thread reads this bus
        self.drivers = drivers
        self.poll = poll
        self.timeout_s = timeout_s
        self._stamp = stamp if stamp is not None else time.time
        self.observe = observe
        self._wait = True  # send_message waits for the SDO answer of a request
        self.exchanges = 0  # SDO requests sent (the round trips)
        self.pump_s = 0.0  # wall time spent sending requests and waiting for their answers

    def client(self, node_id: int, od: ObjectDictionary | None = None) -> SdoClient:
        """The SDO client of `node_id` (a RemoteNode on this network; one per node, the first
        call's object dictionary kept; an empty one if None)."""
        node = self.nodes.get(node_id)
        if node is None:
            node = self.add_node(canopen.RemoteNode(node_id, od or ObjectDictionary()))
        assert isinstance(node, canopen.RemoteNode)  # the bench adds no LocalNode here
        sdo = node.sdo
        sdo.RESPONSE_TIMEOUT = 0.0  # the pump has waited already (module docstring)
        return sdo

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        """Send through the drivers (so the tap logs the frame), then pump: until the SDO
        answer of a request came or `timeout_s` passed; for any other frame (an abort, an
        NMT command), or with `waiting` off, only what is waiting already."""
        msg = can.Message(
            timestamp=self._stamp(),
            arbitration_id=can_id,
            data=bytes(data),
            is_extended_id=can_id > 0x7FF,
            is_remote_frame=remote,
        )
        t0 = time.perf_counter()
        if not self.drivers.send(msg):
            raise can.CanOperationError(f"cannot send 0x{can_id:03X} on the bus")
        node = can_id - SDO_REQUEST_BASE
        request = 1 <= node <= 127 and len(data) > 0 and data[0] != CLIENT_ABORT and not remote
        self.pump(SDO_RESPONSE_BASE + node if request and self._wait else None)
        if request:
            self.exchanges += 1
            self.pump_s += time.perf_counter() - t0

    def pump(self, expect: int | None = None, listen_s: float = 0.0) -> bool:
        """Let the target answer (lockstep) and take frames from the bus: every SDO response
        to `notify`, every other frame to the drivers (and `observe`). With `expect` (a
        response id) until that response came or `timeout_s` passed (True if it came);
        else what is waiting, and on a bus without `poll` what comes within `listen_s`."""
        poll = self.poll
        if poll is not None:
            poll()
        bus, drivers, observe, notify = self.bus, self.drivers, self.observe, self.notify
        assert bus is not None
        wait_s = self.timeout_s if expect is not None else listen_s
        deadline = time.monotonic() + wait_s
        while True:
            remaining = 0.0 if poll is not None else max(0.0, deadline - time.monotonic())
            try:
                msg = bus.recv(remaining)
            except Exception:  # noqa: BLE001 - CanError, or OSError from a network-backed bus
                drivers.rx_errors += 1
                return False
            if msg is None:
                if poll is not None or time.monotonic() >= deadline:
                    return False
                continue
            if observe is not None:
                observe(msg)
            if is_sdo_response(msg):
                if drivers.tap is not None:
                    drivers.tap(msg, False)
                notify(msg.arbitration_id, msg.data, msg.timestamp)
                if msg.arbitration_id == expect:
                    return True
            else:
                drivers.dispatch(msg)

    @contextmanager
    def waiting(self, wait: bool) -> Iterator[None]:
        """Requests sent inside wait (default) or not for their answers: a scan sends all its
        requests first and then listens once (`pump(listen_s=...)`)."""
        was, self._wait = self._wait, wait
        try:
            yield
        finally:
            self._wait = was


def read(sdo: SdoLink, index: int, sub: int, var: ODVariable | None = None) -> object:
    """One object read by SDO, decoded by `var` (default: the client's object dictionary's);
    raw bytes if neither knows it. Raises canopen's SdoError or can.CanError."""
    var = var if var is not None else sdo.od.get_variable(index, sub)
    data = sdo.upload(index, sub)
    if var is None or var.data_type is None:
        return data
    if var.fixed_size:
        data = data[: len(var) // 8]
    return var.decode_raw(data)


@dataclass
class NodeSeen:
    """One node a scan found: whether it answered the SDO scan, and its last heartbeat's NMT
    state byte (None: none heard)."""

    node_id: int
    answered_sdo: bool = False
    nmt_state: int | None = None


def scan(network: BusNetwork, listen_s: float) -> dict[int, NodeSeen]:
    """The nodes on the bus: canopen's scanner (an SDO read of 0x1000 sent to every node
    1..127, all at once) and every heartbeat or boot-up heard meanwhile (what was waiting
    already, and `listen_s` of listening on a bus without `poll`). By node id, ascending."""
    states: dict[int, int] = {}
    observed = network.observe

    def heartbeat(msg: can.Message) -> None:
        cob = msg.arbitration_id
        if HEARTBEAT_BASE < cob <= HEARTBEAT_BASE + 127 and msg.data and not msg.is_remote_frame:
            states[cob - HEARTBEAT_BASE] = msg.data[0]
        if observed is not None:
            observed(msg)

    network.observe = heartbeat
    try:
        network.pump()  # the boot-ups already waiting
        network.scanner.reset()
        with network.waiting(False):
            network.scanner.search()
        network.pump(listen_s=listen_s)
    finally:
        network.observe = observed
    answered = set(network.scanner.nodes)
    return {n: NodeSeen(n, n in answered, states.get(n)) for n in sorted(answered | set(states))}

"""CoE SDO (CANopen over EtherCAT, ETG.1000.6 5.6) of a simulated slave, served by its device's
CANopen twin: the handler of an ESC's mailbox (`Esc.mailbox`).

A mailbox is a 6-byte header {length u16, address u16, channel/priority u8, type u8: low
nibble the protocol (3 = CoE, 0 = mailbox error), high nibble the counter 1..7} and `length`
bytes; a CoE one starts with the CoE header u16 {number:9, reserved:3, service:4 (2 = SDO
request, 3 = SDO response)}, then the SDO: command byte, index u16, sub-index u8 and data, as
over CAN (CiA 301). So most requests pass through: their first 8 bytes are the CAN SDO request
to the twin (`exchange`: 0x600 + node in, 0x580 + node out) and its 8-byte answer is the CoE
response (mailbox length 10): expedited up- and download, the initiate-upload answer that
carries only the size (the master then asks for 7-byte segments, as SOEM's ecx_SDOread does
whenever the answer's length is 10), the upload segments. An abort goes back as an SDO
*request* service (2), as ETG.1000.6 has it (SOEM checks an answer with the response service
for its index and would take an abort for data).

Translated: a normal (non-expedited) download carries up to mailbox size - 16 bytes in its
initiate request and then CoE segments of up to mailbox size - 9 (SOEM's ecx_SDOwrite); they go
to the twin as one CAN initiate (the size) and 7-byte CAN segments with their own toggle bit,
and the master gets the twin's initiate answer, or its abort at whichever segment it came.

Served by the slave itself: the EtherCAT-only objects a CoE slave has and a CANopen device has
not, from the ESI (read-only, fixed process data): 0x1C00 SyncManager communication types,
0x1C12 / 0x1C13 (0x1C10 + SM) PDO assignment, and the assigned PDOs' mapping objects
(0x16xx / 0x1Axx, the ESI's entries: the same as the twin's own CAN PDO mapping, which
drivers.ethercat.map_slaves checks). SOEM's config_map reads these whenever the SII says CoE
(ethercatconfig.c ecx_map_coe_soe -> ecx_readPDOmap, whatever the CoE details say), and pysoem
raises ConfigMapError for an abort there; so the process image comes from the same PDOs as
from the SII.

Not served: SDO information, complete access (abort 0x06010000), block transfer, other mailbox
protocols (mailbox error "protocol not supported"), other CoE services (mailbox error "service
not supported"), emergencies (the twins' EMCY stay on the bridge bus). A request with the
counter of the one before is a repeat and is dropped (ETG.1000.6 5.6.1), until the mailbox
starts again (`CoeSlave.reset`, when the slave leaves INIT: the counters begin anew, as a new
master session's do).
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from dataclasses import dataclass

from sim_target.ethercat.sii import Sii

MBX_HEADER = struct.Struct("<HHBB")  # length, address, channel/priority, type | counter << 4
MBX_ERR, MBX_COE = 0x0, 0x3
COE_SDO_REQUEST, COE_SDO_RESPONSE = 2, 3
# mailbox error details (ETG.1000.6 table 30)
MBXERR_UNSUPPORTED_PROTOCOL, MBXERR_SERVICE_NOT_SUPPORTED, MBXERR_SIZE_TOO_SHORT = 0x2, 0x4, 0x6
# SDO command bytes and abort codes (CiA 301 7.2.4.3, ETG.1000.6 table 41)
SDO_ABORT = 0x80
ABORT_TIMEOUT = 0x05040000
ABORT_COMMAND = 0x05040001
ABORT_UNSUPPORTED_ACCESS = 0x06010000
ABORT_READ_ONLY = 0x06010002
ABORT_NO_OBJECT = 0x06020000
ABORT_LENGTH = 0x06070010
ABORT_NO_SUB = 0x06090011
ABORT_GENERAL = 0x08000000
SDO_SIZE = 8  # a CAN SDO's payload, and a CoE SDO's command..data without segments
SM_COMM_TYPE, PDO_ASSIGN = 0x1C00, 0x1C10  # + SM index
SM_USED = (3, 4)  # SM_TYPE outputs, inputs: the SyncManagers with PDOs


def mailbox(mtype: int, counter: int, body: bytes, address: int = 0) -> bytes:
    """A mailbox: its header and `body`."""
    return MBX_HEADER.pack(len(body), address, 0, mtype | (counter & 0x7) << 4) + body


def coe(service: int, sdo: bytes) -> bytes:
    """A CoE body: the CoE header (number 0) and the SDO bytes."""
    return struct.pack("<H", service << 12) + sdo


def abort(index: int, sub: int, code: int) -> bytes:
    """An SDO abort (CiA 301 / ETG.1000.6: command 0x80, index, sub-index, code u32)."""
    return struct.pack("<BHBI", SDO_ABORT, index, sub, code)


def slave_objects(sii: Sii) -> dict[tuple[int, int], bytes]:
    """The slave's own CoE objects (module docstring), (index, sub) -> value bytes."""
    out: dict[tuple[int, int], bytes] = {(SM_COMM_TYPE, 0): bytes([len(sii.sms)])}
    for i, sm in enumerate(sii.sms):
        out[(SM_COMM_TYPE, i + 1)] = bytes([sm.kind])
        if sm.kind not in SM_USED:
            continue
        pdos = [q for q in sii.rxpdos + sii.txpdos if q.sm == i]
        out[(PDO_ASSIGN + i, 0)] = bytes([len(pdos)])
        for k, q in enumerate(pdos, 1):
            out[(PDO_ASSIGN + i, k)] = struct.pack("<H", q.index)
            out[(q.index, 0)] = bytes([len(q.entries)])
            for j, e in enumerate(q.entries, 1):
                out[(q.index, j)] = struct.pack("<I", e.index << 16 | e.subindex << 8 | e.bitlen)
    return out


@dataclass
class _Download:
    """A normal download under way: what the master has still to send and what waits for a
    whole CAN segment."""

    index: int
    sub: int
    left: int
    pending: bytes = b""
    toggle: int = 0


class CoeSlave:
    """One slave's mailbox handler: `__call__(request) -> answer` for `Esc.mailbox`.

    `exchange(sdo)`: an 8-byte CAN SDO request to the device's twin -> the twin's 8-byte answer
    (None: none came). Answers carry address 0 (SOEM reads none). `reset()` when the mailbox
    starts again (the slave left INIT): a master's session counts from 1 anew."""

    def __init__(self, sii: Sii, exchange: Callable[[bytes], bytes | None]) -> None:
        self.exchange = exchange
        self.objects = slave_objects(sii)
        self._indices = {i for i, _ in self.objects}
        self._counter = 0  # the last answer's
        self._last_request = -1  # the last request's counter
        self._down: _Download | None = None
        self.requests = self.repeats = 0

    def reset(self) -> None:
        """The mailbox starts (INIT -> PRE-OP): no repeat to detect, no transfer under way."""
        self._counter, self._last_request, self._down = 0, -1, None

    def __call__(self, request: bytes) -> bytes | None:
        if len(request) < MBX_HEADER.size:
            return self._error(MBXERR_SIZE_TOO_SHORT)
        length, _address, _channel, mtype = MBX_HEADER.unpack_from(request)
        counter = mtype >> 4
        if counter and counter == self._last_request:
            self.repeats += 1
            return None
        self._last_request = counter
        body = request[MBX_HEADER.size : MBX_HEADER.size + length]
        if mtype & 0xF != MBX_COE:
            return self._error(MBXERR_UNSUPPORTED_PROTOCOL)
        if len(body) < 2 + SDO_SIZE or length < 2 + SDO_SIZE:
            return self._error(MBXERR_SIZE_TOO_SHORT)
        if struct.unpack_from("<H", body)[0] >> 12 != COE_SDO_REQUEST:
            return self._error(MBXERR_SERVICE_NOT_SUPPORTED)
        self.requests += 1
        sdo = self._sdo(body[2:])
        if sdo is None:
            return None
        service = COE_SDO_REQUEST if sdo[0] == SDO_ABORT else COE_SDO_RESPONSE
        return self._answer(MBX_COE, coe(service, sdo))

    def _answer(self, mtype: int, body: bytes) -> bytes:
        self._counter = self._counter % 7 + 1
        return mailbox(mtype, self._counter, body)

    def _error(self, detail: int) -> bytes:
        """A mailbox error (type 0: {type u16 = 1, detail u16})."""
        return self._answer(MBX_ERR, struct.pack("<HH", 1, detail))

    # -- SDO --------------------------------------------------------------------------------
    def _sdo(self, p: bytes) -> bytes | None:
        """One CoE SDO request (command byte on, as long as the mailbox says) -> the SDO bytes
        of the answer; None for an abort from the master (it expects none)."""
        cmd = p[0]
        ccs = cmd >> 5
        index, sub = struct.unpack_from("<HB", p, 1)
        if ccs == 4:  # the master aborts: the twin is told, nothing comes back
            self._down = None
            self.exchange(p[:SDO_SIZE])
            return None
        if ccs in (1, 2):  # a new transfer: one left unfinished is dropped
            self._down = None
            if cmd & 0x10:  # CoE's complete-access bit
                return abort(index, sub, ABORT_UNSUPPORTED_ACCESS)
            if index in self._indices:
                return self._own(ccs, index, sub)
        if ccs == 1 and not cmd & 0x02:
            return self._initiate_download(p)
        if ccs == 0:
            return self._download_segment(p)
        if ccs in (1, 2, 3):  # expedited download, upload initiate, upload segment
            return self._ask(p[:SDO_SIZE], index, sub)
        return abort(index, sub, ABORT_COMMAND)

    def _ask(self, sdo: bytes, index: int, sub: int) -> bytes:
        answer = self.exchange(sdo)
        if answer is None or len(answer) != SDO_SIZE:
            return abort(index, sub, ABORT_TIMEOUT)
        return answer

    def _own(self, ccs: int, index: int, sub: int) -> bytes:
        """The slave's own objects: expedited uploads, no download (fixed process data)."""
        value = self.objects.get((index, sub))
        if value is None:
            return abort(index, sub, ABORT_NO_SUB)
        if ccs == 1:
            return abort(index, sub, ABORT_READ_ONLY)
        return struct.pack("<BHB", 0x43 | (4 - len(value)) << 2, index, sub) + value.ljust(4, b"\0")

    def _initiate_download(self, p: bytes) -> bytes:
        """CoE normal download (size u32, then the first data) -> a CAN initiate with the size
        and the data in CAN segments; the twin's initiate answer, or its abort."""
        cmd, index, sub, size = struct.unpack_from("<BHBI", p)
        data = p[SDO_SIZE:]
        if not cmd & 0x01 or len(data) > size:  # no size, or more data than it says
            return abort(index, sub, ABORT_LENGTH)
        answer = self._ask(struct.pack("<BHBI", 0x21, index, sub, size), index, sub)
        if answer[0] != 0x60:
            return answer  # the twin's abort (or what else it said)
        self._down = _Download(index, sub, size)
        return self._push(data) or answer

    def _download_segment(self, p: bytes) -> bytes:
        """A CoE download segment: its data (the mailbox's length, or with length 10 seven
        bytes less the unused ones the command says) on to the twin; the segment answer with
        the master's toggle bit."""
        cmd = p[0]
        d = self._down
        if d is None:
            return abort(0, 0, ABORT_COMMAND)
        data = p[1 : SDO_SIZE - ((cmd >> 1) & 0x7)] if len(p) == SDO_SIZE else p[1:]
        if bool(cmd & 0x01) != (len(data) == d.left):  # "last" must end the announced size
            self._down = None
            return abort(d.index, d.sub, ABORT_LENGTH)
        return self._push(data) or bytes([0x20 | (cmd & 0x10)]) + bytes(7)

    def _push(self, data: bytes) -> bytes | None:
        """Data of the download under way to the twin in whole 7-byte CAN segments (the rest
        waits), the last one once the announced size is in; an abort, or None."""
        d = self._down
        assert d is not None
        if len(data) > d.left:
            self._down = None
            return abort(d.index, d.sub, ABORT_LENGTH)
        d.left -= len(data)
        d.pending += data
        while len(d.pending) > 7 or d.left == 0:
            chunk, d.pending = d.pending[:7], d.pending[7:]
            last = d.left == 0 and not d.pending
            cmd = d.toggle | (7 - len(chunk)) << 1 | last
            answer = self._ask(bytes([cmd]) + chunk.ljust(7, b"\0"), d.index, d.sub)
            if answer[0] != 0x20 | d.toggle:
                self._down = None
                return answer if answer[0] == SDO_ABORT else abort(d.index, d.sub, ABORT_GENERAL)
            d.toggle ^= 0x10
            if last:
                self._down = None
                break
        return None

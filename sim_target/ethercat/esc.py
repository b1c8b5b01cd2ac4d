"""A pure EtherCAT slave controller (ESC) model and a segment of them (no sockets).

What SOEM's bring-up and cycle use (ETG.1000.3/.4/.6): the register memory, the datagram
commands with auto-increment, configured-address, broadcast and logical addressing and their
working-counter rules, the EEPROM interface at 0x0500..0x050F reading the SII, the AL state
machine (AL control 0x0120 -> AL status 0x0130/0x0134, errors held until acknowledged) and the
FMMUs mapping the logical process image onto the SyncManager buffers. Process data counts only
in the AL states where a slave stack serves it: outputs in OP, inputs in SAFE-OP and OP.

A slave with a mailbox (its SII's words 0x18..0x1B) has the mailbox SyncManagers' handshake
(ETG.1000.4 6.7.2, ETG.1000.6 5.6), in PRE-OP and above and while the master has them
activated: a write reaching the last byte of the MBoxOut area marks it full (SM status bit 3)
and hands the bytes to `Esc.mailbox`, the slave's handler (its owner sets it), which takes
them at once (the area is empty again); the answer it returns goes into the MBoxIn area,
marked full, and a read reaching that area's last byte empties it (the next queued answer
follows). SOEM's repeat request (a toggle of the MBoxIn SM's activate bit 1) puts the last
answer in again and is acknowledged in its PDI control bit 1. The status and PDI control
bytes of every SyncManager are the ESC's (a master's write leaves them). INIT -> PRE-OP
needs the mailbox SyncManagers on with the SII's start and size (else AL status code 0x0016).
Not emulated: distributed clocks (their registers are plain memory), the working counter of a
mailbox access (an ESC does not count a write to a full or a read of an empty mailbox;
here both count), the process-data SyncManagers' buffer handshake (3-buffer mode), bit-granular
FMMUs, watchdogs, frame forwarding delays.

For tests a slave can be muted (`Esc.muted`: it passes frames on untouched, no data, no working
counter, no address increment, as if cut out of the ring) and so can the segment
(`Segment.muted`: no frame comes back, a lost frame).
"""

from __future__ import annotations

import struct
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

from sim_target.ethercat.sii import Sii

ETHERTYPE = 0x88A4
MEMORY = 0x2000  # registers 0x0000..0x0FFF, process RAM 0x1000..0x1FFF
# datagram commands (ETG.1000.4 table 12): name, addressing, read?, write?
NOP, APRD, APWR, APRW, FPRD, FPWR, FPRW, BRD, BWR, BRW, LRD, LWR, LRW, ARMW, FRMW = range(15)
_AUTO, _FIXED, _BCAST, _LOGICAL = "auto", "fixed", "broadcast", "logical"
COMMANDS = {
    APRD: (_AUTO, True, False),
    APWR: (_AUTO, False, True),
    APRW: (_AUTO, True, True),
    FPRD: (_FIXED, True, False),
    FPWR: (_FIXED, False, True),
    FPRW: (_FIXED, True, True),
    BRD: (_BCAST, True, False),
    BWR: (_BCAST, False, True),
    BRW: (_BCAST, True, True),
    LRD: (_LOGICAL, True, False),
    LWR: (_LOGICAL, False, True),
    LRW: (_LOGICAL, True, True),
    ARMW: (_AUTO, True, True),
    FRMW: (_FIXED, True, True),
}
# AL states (ETG.1000.6 table 9) and status codes (table 11)
INIT, PREOP, BOOT, SAFEOP, OP = 0x1, 0x2, 0x3, 0x4, 0x8
AL_ERROR = 0x10  # in AL status: error indication; in AL control: acknowledge
AL_INVALID_STATE_CHANGE, AL_UNKNOWN_STATE = 0x0011, 0x0012
AL_INVALID_MAILBOX_CONFIG = 0x0016
AL_INVALID_OUTPUT_CONFIG, AL_INVALID_INPUT_CONFIG = 0x001D, 0x001E
# state changes a slave accepts, up the ladder one step or down any number
_ALLOWED = {
    INIT: {INIT, PREOP, BOOT},
    PREOP: {INIT, PREOP, SAFEOP},
    BOOT: {INIT, BOOT},
    SAFEOP: {INIT, PREOP, SAFEOP, OP},
    OP: {INIT, PREOP, SAFEOP, OP},
}
# registers
REG_TYPE, REG_STATION, REG_ALIAS, REG_DL_STATUS = 0x0000, 0x0010, 0x0012, 0x0110
REG_AL_CONTROL, REG_AL_STATUS, REG_AL_CODE, REG_PDI_CONTROL = 0x0120, 0x0130, 0x0134, 0x0140
REG_EEP_CONTROL, REG_EEP_ADDRESS, REG_EEP_DATA = 0x0502, 0x0504, 0x0508
REG_FMMU, REG_SM = 0x0600, 0x0800
N_FMMU = N_SM = 8  # as the ESC reports them at 0x0004 / 0x0005
# a SyncManager's 8 registers (ETG.1000.4 table 58): start u16, length u16, control, status,
# activate, PDI control; status bit 3 = mailbox full; activate bit 0 = on, bit 1 = repeat
# request; PDI control bit 1 = repeat acknowledge
SM_STATUS, SM_ACTIVATE, SM_PDI = 5, 6, 7
SM_FULL, SM_ON, SM_REPEAT = 0x08, 0x01, 0x02
MBX_OUT, MBX_IN = 1, 2  # SM_TYPE of the mailbox SyncManagers
EEP_READ, EEP_WRITE, EEP_RELOAD = 0x0100, 0x0200, 0x0400
EEP_WRITE_ENABLE, EEP_READ8, EEP_ERROR_CMD, EEP_BUSY = 0x0001, 0x0040, 0x2000, 0x8000
# only the ESC sets these (writes from the master are dropped, the WKC still counts them)
_READ_ONLY = [
    (0x0000, 0x0010),
    (REG_DL_STATUS, 0x0112),
    (REG_AL_STATUS, 0x0136),
    (REG_PDI_CONTROL, 0x0142),
] + [(REG_SM + 8 * i + r, REG_SM + 8 * i + r + 1) for i in range(N_SM) for r in (SM_STATUS, SM_PDI)]


@dataclass
class Esc:
    """One slave: 8 KiB of ESC memory, its SII, its AL state. `last` = nothing behind port 1."""

    sii: Sii
    last: bool = True
    mem: bytearray = field(default_factory=lambda: bytearray(MEMORY))
    muted: bool = False  # passes every frame on untouched (tests: a slave gone silent)
    # the slave's mailbox handler: a request's bytes (the whole MBoxOut area) -> the answer for
    # the MBoxIn area (None: no answer)
    mailbox: Callable[[bytes], bytes | None] | None = None

    def __post_init__(self) -> None:
        for sm in self.sii.sms:
            if not (0x1000 <= sm.start and sm.start + sm.length <= MEMORY):
                raise ValueError(
                    f"{self.sii.source}: SyncManager at 0x{sm.start:04X} (+{sm.length}) is "
                    f"outside the ESC's process RAM 0x1000..0x{MEMORY - 1:04X}"
                )
        m = self.mem
        m[REG_TYPE], m[0x0001], m[0x0004], m[0x0005], m[0x0006] = 0x11, 1, N_FMMU, N_SM, 4
        m[0x0007] = 0x0F  # port descriptor: 4 ports, EBUS/MII bits don't matter to SOEM
        # DL status: PDI operational, link and communication on port 0 (+ port 1 mid-segment)
        dl = 0x0211 if self.last else 0x0A31
        struct.pack_into("<H", m, REG_DL_STATUS, dl)
        # the ESC loads words 0..6 of the SII at power-up: PDI control and the station alias
        m[REG_PDI_CONTROL : REG_PDI_CONTROL + 2] = self.sii.image[0:2]
        m[REG_ALIAS : REG_ALIAS + 2] = self.sii.image[8:10]
        struct.pack_into("<H", m, REG_EEP_CONTROL, EEP_READ8)
        self.sii_ram = bytearray(self.sii.image)
        self.output_writes = 0  # logical datagrams that wrote the outputs (the device's cue)
        m[REG_AL_STATUS] = INIT
        kinds = [sm.kind for sm in self.sii.sms]
        self._mbx = (
            (kinds.index(MBX_OUT), kinds.index(MBX_IN))
            if self.sii.mailbox is not None and MBX_OUT in kinds and MBX_IN in kinds
            else None
        )
        # the process-data buffers the device side reads and writes (found once)
        self._in_sm, self._out_sm = self.sii.sm_of(4), self.sii.sm_of(3)
        self._answers: deque[bytes] = deque()  # answers waiting for the MBoxIn area
        self._last_answer = b""  # for a repeat request
        self.mailbox_requests = 0

    # --- registers -----------------------------------------------------------------------
    @property
    def station(self) -> int:
        return int.from_bytes(self.mem[REG_STATION : REG_STATION + 2], "little")

    @property
    def al_state(self) -> int:
        return self.mem[REG_AL_STATUS] & 0x0F

    @property
    def al_code(self) -> int:
        return int.from_bytes(self.mem[REG_AL_CODE : REG_AL_CODE + 2], "little")

    def read(self, ado: int, n: int) -> bytes:
        """A master's read of register/RAM bytes (past the memory read as 0, as an ESC
        answers unused space); one reaching the last byte of a full MBoxIn area empties it."""
        data = bytes(self.mem[ado : ado + n]).ljust(n, b"\0")
        if self._mbx is not None:
            box = self._mailbox_sm(self._mbx[1])
            if box is not None and ado <= box[0] + box[1] - 1 < ado + n:
                self._mailbox_fetched()
        return data

    def write(self, ado: int, data: bytes) -> None:
        """A master's write: read-only registers are kept, then the written registers act."""
        end = min(ado + len(data), MEMORY)
        if end <= ado:  # past the memory: nothing to write (never grow the bytearray)
            return
        keep = [(a, b, bytes(self.mem[a:b])) for a, b in _READ_ONLY if a < end and ado < b]
        self.mem[ado:end] = data[: end - ado]
        for a, b, old in keep:
            self.mem[a:b] = old
        if ado <= REG_AL_CONTROL < end:
            self._al_control(self.mem[REG_AL_CONTROL])
        if ado <= REG_EEP_CONTROL + 1 < end:
            self._eeprom_command()
        if self._mbx is not None:
            self._mailbox_write(ado, end)

    def _al_control(self, ctl: int) -> None:
        """AL control -> AL status (ETG.1000.6 6.4.1): an error stays until acknowledged."""
        status = self.mem[REG_AL_STATUS]
        if status & AL_ERROR and not ctl & AL_ERROR:
            return
        req, now = ctl & 0x0F, status & 0x0F
        code = 0
        if req not in _ALLOWED:
            code = AL_UNKNOWN_STATE
        elif req not in _ALLOWED[now]:
            code = AL_INVALID_STATE_CHANGE
        elif req in (SAFEOP, OP) and now in (PREOP, INIT):
            code = self._process_data_config_error()
        elif req == PREOP and now == INIT:
            code = self._mailbox_config_error()
        if code:
            self.mem[REG_AL_STATUS] = now | AL_ERROR
        else:
            self.mem[REG_AL_STATUS] = req
            if req == INIT:
                self._mailbox_clear()
        struct.pack_into("<H", self.mem, REG_AL_CODE, code)

    def _mailbox_config_error(self) -> int:
        """INIT -> PRE-OP: the mailbox SyncManagers must be on with the SII's start and size."""
        if self._mbx is None:
            return 0
        for i in self._mbx:
            sm = self.sii.sms[i]
            start, length, _, _, active = struct.unpack_from("<HHBBB", self.mem, REG_SM + 8 * i)
            if not active & SM_ON or start != sm.start or length != sm.length:
                return AL_INVALID_MAILBOX_CONFIG
        return 0

    def _process_data_config_error(self) -> int:
        """PRE-OP -> SAFE-OP: the process-data SyncManagers must be on with the SII's lengths."""
        for kind, code in ((3, AL_INVALID_OUTPUT_CONFIG), (4, AL_INVALID_INPUT_CONFIG)):
            for i, sm in enumerate(self.sii.sms):
                if sm.kind != kind or sm.length == 0:
                    continue
                start, length, _, _, active = struct.unpack_from("<HHBBB", self.mem, REG_SM + 8 * i)
                if not active & 1 or start != sm.start or length != sm.length:
                    return code
        return 0

    def _eeprom_command(self) -> None:
        """The EEPROM interface: a read fills 8 bytes at 0x0508 at once (never busy)."""
        ctl = int.from_bytes(self.mem[REG_EEP_CONTROL : REG_EEP_CONTROL + 2], "little")
        addr = int.from_bytes(self.mem[REG_EEP_ADDRESS : REG_EEP_ADDRESS + 4], "little")
        cmd, status = ctl & 0x0700, EEP_READ8
        byte = addr * 2
        if cmd == EEP_READ:
            if byte < len(self.sii_ram):
                self.mem[REG_EEP_DATA : REG_EEP_DATA + 8] = self.sii_ram[byte : byte + 8].ljust(
                    8, b"\xff"
                )
            else:
                status |= EEP_ERROR_CMD
        elif cmd == EEP_WRITE:
            if ctl & EEP_WRITE_ENABLE and byte + 2 <= len(self.sii_ram):
                self.sii_ram[byte : byte + 2] = self.mem[REG_EEP_DATA : REG_EEP_DATA + 2]
            else:
                status |= EEP_ERROR_CMD
        elif cmd not in (0, EEP_RELOAD):
            status |= EEP_ERROR_CMD
        struct.pack_into("<H", self.mem, REG_EEP_CONTROL, status)

    # --- mailbox -------------------------------------------------------------------------
    def _mailbox_sm(self, i: int) -> tuple[int, int] | None:
        """(start, length) of mailbox SyncManager `i` while it works: activated by the master,
        the slave in PRE-OP or above; else None."""
        start, length, _, _, active = struct.unpack_from("<HHBBB", self.mem, REG_SM + 8 * i)
        if not active & SM_ON or not length or self.al_state not in (PREOP, SAFEOP, OP):
            return None
        if start + length > MEMORY:
            return None
        return start, length

    def _mailbox_write(self, ado: int, end: int) -> None:
        """A master's write [ado, end): a request completed in MBoxOut, a repeat request."""
        assert self._mbx is not None
        out_i, in_i = self._mbx
        act = REG_SM + 8 * in_i + SM_ACTIVATE
        if ado <= act < end:
            pdi = REG_SM + 8 * in_i + SM_PDI
            want = self.mem[act] & SM_REPEAT
            if want != self.mem[pdi] & SM_REPEAT:
                if self._last_answer and self._mailbox_sm(in_i) is not None:
                    self._answers.appendleft(self._last_answer)
                    self._mailbox_clear_full(in_i)
                    self._mailbox_next()
                self.mem[pdi] = (self.mem[pdi] & ~SM_REPEAT) | want
        box = self._mailbox_sm(out_i)
        if box is None or not ado <= box[0] + box[1] - 1 < end:
            return
        status = REG_SM + 8 * out_i + SM_STATUS
        self.mem[status] |= SM_FULL
        if self.mailbox is None:  # no firmware takes it: it stays full
            return
        request = bytes(self.mem[box[0] : box[0] + box[1]])
        self.mem[status] &= ~SM_FULL  # the slave has read it
        self.mailbox_requests += 1
        answer = self.mailbox(request)
        if answer is not None:
            self._answers.append(answer)
            self._mailbox_next()

    def _mailbox_next(self) -> None:
        """The next waiting answer into an empty MBoxIn area, marked full."""
        assert self._mbx is not None
        in_i = self._mbx[1]
        box = self._mailbox_sm(in_i)
        status = REG_SM + 8 * in_i + SM_STATUS
        if box is None or self.mem[status] & SM_FULL or not self._answers:
            return
        answer = self._answers.popleft()[: box[1]]
        self.mem[box[0] : box[0] + box[1]] = answer.ljust(box[1], b"\0")
        self._last_answer = answer
        self.mem[status] |= SM_FULL

    def _mailbox_fetched(self) -> None:
        assert self._mbx is not None
        status = REG_SM + 8 * self._mbx[1] + SM_STATUS
        if self.mem[status] & SM_FULL:
            self.mem[status] &= ~SM_FULL
            self._mailbox_next()

    def _mailbox_clear_full(self, i: int) -> None:
        self.mem[REG_SM + 8 * i + SM_STATUS] &= ~SM_FULL

    def _mailbox_clear(self) -> None:
        """INIT: the mailboxes are off, what was in them is gone."""
        if self._mbx is None:
            return
        for i in self._mbx:
            self._mailbox_clear_full(i)
        self._answers.clear()
        self._last_answer = b""

    # --- process data --------------------------------------------------------------------
    def fmmus(self) -> list[tuple[int, int, int, int]]:
        """The active FMMUs: (logical start, length, physical start, type 1 read / 2 write)."""
        out = []
        for i in range(self.mem[0x0004]):
            ls, ln, _, _, ps, _, typ, act = struct.unpack_from(
                "<IHBBHBBB", self.mem, REG_FMMU + 16 * i
            )
            if act & 1 and ln and ps + ln <= MEMORY:  # one reaching past the RAM: unmapped
                out.append((ls, ln, ps, typ))
        return out

    def logical(self, la: int, data: bytearray, rd: bool, wr: bool) -> int:
        """LRD/LWR/LRW over this slave's FMMUs; the WKC it adds (read +1, write +2 on LRW, +1
        on LWR), counted once per datagram and only in the states that serve the data."""
        did_read = did_write = False
        state = self.al_state
        for ls, ln, ps, typ in self.fmmus():
            lo, hi = max(la, ls), min(la + len(data), ls + ln)
            if lo >= hi:
                continue
            if typ & 2 and wr and state == OP:  # outputs: frame -> ESC
                self.mem[ps + lo - ls : ps + hi - ls] = data[lo - la : hi - la]
                did_write = True
            if typ & 1 and rd and state in (SAFEOP, OP):  # inputs: ESC -> frame
                data[lo - la : hi - la] = self.mem[ps + lo - ls : ps + hi - ls]
                did_read = True
        self.output_writes += did_write
        return did_read + (2 if rd and wr else 1) * did_write

    def set_inputs(self, data: bytes) -> None:
        """The device's side: its input values into the inputs SyncManager's buffer."""
        sm = self._in_sm
        if sm is None or len(data) != sm.length:
            raise ValueError(
                f"{self.sii.name}: inputs are {sm and sm.length} bytes, not {len(data)}"
            )
        self.mem[sm.start : sm.start + sm.length] = data

    def outputs(self) -> bytes:
        """The device's side: the outputs SyncManager's buffer (as the master last wrote it)."""
        sm = self._out_sm
        return b"" if sm is None else bytes(self.mem[sm.start : sm.start + sm.length])


def datagrams(frame: bytes) -> list[tuple[int, int, int, int, int]] | None:
    """The datagrams of a whole EtherCAT frame (type 1) as (offset, command, ADP, ADO, data
    length); None for what an ESC would not return whole (not ours, truncated)."""
    if len(frame) < 16 or frame[12:14] != ETHERTYPE.to_bytes(2, "big"):
        return None
    hdr = int.from_bytes(frame[14:16], "little")
    length, ftype = hdr & 0x07FF, hdr >> 12
    if ftype != 1 or 16 + length > len(frame):
        return None
    out = []
    off, end = 16, 16 + length
    while True:
        if off + 12 > end:
            return None
        cmd, _idx, adp, ado, lf = struct.unpack_from("<BBHHH", frame, off)
        n = lf & 0x07FF
        if off + 12 + n > end:
            return None
        out.append((off, cmd, adp, ado, n))
        off += 12 + n
        if not lf & 0x8000:  # no more datagrams follow
            return out


def is_logical(frame: bytes) -> bool:
    """Does the frame carry process data (an LRD, LWR or LRW datagram)?"""
    return any(d[1] in (LRD, LWR, LRW) for d in datagrams(frame) or ())


class Segment:
    """Slaves in the order they sit on the cable; a frame passes each in turn."""

    def __init__(self, siis: list[Sii]) -> None:
        self.slaves = [Esc(s, last=i == len(siis) - 1) for i, s in enumerate(siis)]
        self.frames = 0  # frames answered
        self.muted = False  # answers nothing (tests: the cable cut, every frame lost)

    def process(self, frame: bytes) -> bytes | None:
        """One Ethernet frame in (EtherCAT type 1), the frame as it returns to the master
        out; None for what an ESC would not return whole (not ours, truncated) and while
        the segment is muted."""
        layout = datagrams(frame)
        if layout is None or self.muted:
            return None
        f = bytearray(frame)
        for off, cmd, adp, ado, n in layout:
            data = bytearray(f[off + 10 : off + 10 + n])
            wkc = int.from_bytes(f[off + 10 + n : off + 12 + n], "little")
            adp, wkc = self._datagram(cmd, adp, ado, data, wkc)
            struct.pack_into("<H", f, off + 2, adp)
            f[off + 10 : off + 10 + n] = data
            struct.pack_into("<H", f, off + 10 + n, wkc & 0xFFFF)
        f[6] |= 0x02  # the first ESC sets the locally administered bit of the source MAC
        self.frames += 1
        return bytes(f)

    def _datagram(self, cmd: int, adp: int, ado: int, data: bytearray, wkc: int) -> tuple[int, int]:
        """One datagram through every slave: the ADP as it returns and the WKC."""
        if cmd not in COMMANDS:
            return adp, wkc
        mode, rd, wr = COMMANDS[cmd]
        n = len(data)
        if mode == _LOGICAL:
            la = adp | ado << 16
            for s in self.slaves:
                if not s.muted:
                    wkc += s.logical(la, data, rd, wr)
            return adp, wkc
        for s in self.slaves:
            if s.muted:
                continue
            if mode == _BCAST:
                if rd:  # a broadcast read ORs every slave's bytes
                    old = s.read(ado, n)
                    got = bytes(a | b for a, b in zip(data, old, strict=True))
                if wr:
                    s.write(ado, bytes(data))
                if rd:
                    data[:] = got
                wkc += rd + 2 * wr if rd and wr else 1
            else:
                hit = adp == 0 if mode == _AUTO else adp == s.station
                if hit:
                    if cmd in (ARMW, FRMW):  # this slave reads, those behind it write
                        data[:] = s.read(ado, n)
                        wkc += 1
                    else:
                        old = s.read(ado, n)
                        if wr:
                            s.write(ado, bytes(data))
                        if rd:
                            data[:] = old
                        wkc += rd + 2 * wr if rd and wr else 1
                elif cmd in (ARMW, FRMW) and self._behind_reader(cmd, adp, s):
                    s.write(ado, bytes(data))
                    wkc += 1
            if mode in (_AUTO, _BCAST):
                adp = (adp + 1) & 0xFFFF
        return adp, wkc

    def _behind_reader(self, cmd: int, adp: int, s: Esc) -> bool:
        """ARMW/FRMW: has the addressed slave already been passed on this frame?"""
        if cmd == ARMW:  # the ADP counts up from 0 at the reader
            return 0 < adp < 0x8000
        i = self.slaves.index(s)
        return any(t.station == adp and not t.muted for t in self.slaves[:i])

"""The SII EEPROM image of a simulated EtherCAT slave, generated from its ESI XML file.

The master (SOEM) takes each slave's identity and process-data layout from the SII, not from
the ESI: vendor id, product code and revision at words 0x08/0x0A/0x0C, its name as string 1,
and the SyncM/FMMU/TxPdo/RxPdo categories from word 0x40 (ETG.1000.6 table 17, ETG.2010).
A slave with a mailbox has its SyncManagers at words 0x18..0x1B (receive = MBoxOut, send =
MBoxIn: offset, size), its protocols at word 0x1C and, for CoE, "SDO" as the only CoE detail
of the General category: no SDO information, no PDO assignment or configuration, no complete
access (drivers.esi refuses an ESI that asks for them).
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

from drivers.esi import EsiDevice, EsiError, Mailbox, Pdo, SyncManager, read_esi

__all__ = ["EsiError", "Sii", "build_sii", "crc8", "load_esi"]

# SII category types (ETG.2010 table 2)
CAT_STRINGS, CAT_GENERAL, CAT_FMMU, CAT_SYNCM, CAT_TXPDO, CAT_RXPDO, CAT_END = (
    10,
    30,
    40,
    41,
    50,
    51,
    0xFFFF,
)
CATEGORIES_WORD = 0x40  # the first category header sits at word 0x40
MAILBOX_WORD = 0x18  # receive offset, receive size, send offset, send size, protocols
COE_DETAIL_SDO = 0x01  # General category byte 5, bit 0: SDO up-/download (ETG.2010 table 6)


@dataclass(frozen=True)
class Sii:
    """One slave's EEPROM image with the ESI facts it was made from."""

    image: bytes
    vendor_id: int
    product_code: int
    revision: int
    serial: int
    name: str  # the ESI's <Type> text: SII string 1, which SOEM reports as the slave's name
    sms: tuple[SyncManager, ...]
    fmmus: tuple[int, ...]
    txpdos: tuple[Pdo, ...]  # inputs (slave -> master)
    rxpdos: tuple[Pdo, ...]  # outputs (master -> slave)
    source: str
    mailbox: Mailbox | None = None

    def sm_of(self, kind: int) -> SyncManager | None:
        """The first SyncManager of a type (SM_TYPE), None when the slave has none."""
        return next((s for s in self.sms if s.kind == kind), None)


def crc8(data: bytes) -> int:
    """The SII checksum over words 0..6 (ETG.1000.6: x^8 + x^2 + x + 1, start 0xFF)."""
    c = 0xFF
    for b in data:
        c ^= b
        for _ in range(8):
            c = ((c << 1) ^ 0x07) & 0xFF if c & 0x80 else (c << 1) & 0xFF
    return c


def _category(ctype: int, payload: bytes) -> bytes:
    if len(payload) % 2:
        payload += b"\0"
    return struct.pack("<HH", ctype, len(payload) // 2) + payload


class _Strings:
    """The Strings category: index 1.. (0 = no string), each at most 255 bytes."""

    def __init__(self, path: str) -> None:
        self.items: list[bytes] = []
        self.path = path

    def index(self, s: str) -> int:
        if not s:
            return 0
        b = s.encode("ascii", "replace")
        if len(b) > 255 or len(self.items) >= 255:
            raise EsiError(f"{self.path}: string {s!r} too long or too many strings for the SII")
        if b not in self.items:
            self.items.append(b)
        return self.items.index(b) + 1

    def category(self) -> bytes:
        body = bytes([len(self.items)]) + b"".join(bytes([len(x)]) + x for x in self.items)
        return _category(CAT_STRINGS, body)


def build_sii(dev: EsiDevice, serial: int = 0) -> Sii:
    """The SII image of `dev`, with `serial` at words 0x0E/0x0F."""
    p, vendor, product, revision = dev.source, dev.vendor_id, dev.product_code, dev.revision
    name, sms, fmmus, txpdos, rxpdos = dev.name, dev.sms, dev.fmmus, dev.txpdos, dev.rxpdos
    config, byte_size = dev.config, dev.byte_size
    head = bytearray(CATEGORIES_WORD * 2)
    head[0:14] = config
    head[14] = crc8(bytes(head[0:14]))  # word 7 low byte; high byte reserved
    struct.pack_into("<IIII", head, 0x10, vendor, product, revision, serial)  # words 0x08..0x0F
    struct.pack_into("<H", head, 0x7C, max(byte_size * 8 // 1024 - 1, 0))  # word 0x3E: Kbit-1
    struct.pack_into("<H", head, 0x7E, 1)  # word 0x3F: version
    mbx = dev.mailbox
    if mbx is not None:
        struct.pack_into(
            "<HHHHH",
            head,
            MAILBOX_WORD * 2,
            mbx.out_start,
            mbx.out_size,
            mbx.in_start,
            mbx.in_size,
            mbx.protocols,
        )

    strings = _Strings(p)
    name_idx = strings.index(name)  # string 1: SOEM's slave name
    group_idx = strings.index(dev.group)
    long_idx = strings.index(dev.long_name)
    general = bytearray(32)
    general[0], general[2], general[3] = group_idx, name_idx, long_idx  # group, order, name
    if mbx is not None and mbx.coe:
        general[5] = COE_DETAIL_SDO
    pdo_bytes = {}
    for ctype, pdos in ((CAT_TXPDO, txpdos), (CAT_RXPDO, rxpdos)):
        b = b""
        for q in pdos:
            b += struct.pack("<HBBBBH", q.index, len(q.entries), q.sm, 0, strings.index(q.name), 0)
            for ent in q.entries:
                name_i = strings.index(ent.name)
                b += struct.pack(
                    "<HBBBBH", ent.index, ent.subindex, name_i, ent.data_type, ent.bitlen, 0
                )
        pdo_bytes[ctype] = b
    body = strings.category() + _category(CAT_GENERAL, bytes(general))
    if fmmus:
        body += _category(CAT_FMMU, bytes(fmmus) + b"\xff" * (len(fmmus) % 2))
    if sms:
        body += _category(
            CAT_SYNCM,
            b"".join(
                struct.pack("<HHBBBB", s.start, s.length, s.control, 0, s.enable, s.kind)
                for s in sms
            ),
        )
    for ctype in (CAT_TXPDO, CAT_RXPDO):
        if pdo_bytes[ctype]:
            body += _category(ctype, pdo_bytes[ctype])
    image = bytes(head) + body + struct.pack("<H", CAT_END)
    if len(image) > byte_size:
        raise EsiError(f"{p}: <Eeprom/ByteSize>: {byte_size} < the image's {len(image)}")
    return Sii(
        image.ljust(byte_size, b"\xff"),
        vendor,
        product,
        revision,
        serial,
        name,
        tuple(sms),
        tuple(fmmus),
        txpdos,
        rxpdos,
        p,
        mbx,
    )


def load_esi(path: str | Path, device: str | None = None, serial: int = 0) -> Sii:
    """The SII of one <Device> in an ESI file (drivers.esi.read_esi), with `serial`."""
    return build_sii(read_esi(path, device), serial)

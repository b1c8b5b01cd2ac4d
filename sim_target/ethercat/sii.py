"""The SII EEPROM image of a simulated EtherCAT slave, generated from its ESI XML file.

The master (SOEM) takes each slave's identity and process-data layout from the SII, not from
the ESI: vendor id, product code and revision at words 0x08/0x0A/0x0C, its name as string 1,
and the SyncM/FMMU/TxPdo/RxPdo categories from word 0x40 (ETG.1000.6 table 17, ETG.2010).
Only what a mailbox-less slave needs is generated; an ESI with a <Mailbox> is refused, since
the emulator has no mailbox (CoE is the next slice).
"""

from __future__ import annotations

import struct
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

# ETG.1000.6 base data types (the SII entry's data-type byte)
DATA_TYPES = {
    "BOOL": 0x01,
    "SINT": 0x02,
    "INT": 0x03,
    "DINT": 0x04,
    "USINT": 0x05,
    "UINT": 0x06,
    "UDINT": 0x07,
    "REAL": 0x08,
    "LREAL": 0x11,
    "LINT": 0x15,
    "ULINT": 0x1B,
}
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
FMMU_USAGE = {"Outputs": 1, "Inputs": 2, "MBoxState": 3}
# SyncManager type in the SyncM category: 1 mailbox out, 2 mailbox in, 3 outputs, 4 inputs
SM_TYPE = {"MBoxOut": 1, "MBoxIn": 2, "Outputs": 3, "Inputs": 4}
CATEGORIES_WORD = 0x40  # the first category header sits at word 0x40


class EsiError(ValueError):
    """An ESI file the generator cannot turn into an SII: names the file and the element."""


@dataclass(frozen=True)
class SyncManager:
    start: int  # physical start address in the ESC's memory
    length: int  # bytes (DefaultSize, else the assigned PDOs' bits rounded up)
    control: int
    enable: int
    kind: int  # SM_TYPE


@dataclass(frozen=True)
class PdoEntry:
    index: int
    subindex: int
    bitlen: int
    data_type: int  # DATA_TYPES value, 0 for padding
    name: str


@dataclass(frozen=True)
class Pdo:
    index: int
    sm: int
    name: str
    entries: tuple[PdoEntry, ...]

    @property
    def bitlen(self) -> int:
        return sum(e.bitlen for e in self.entries)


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


def _where(path: str, el: str) -> str:
    return f"{path}: <{el}>"


def _number(text: str | None, path: str, el: str) -> int:
    """An ESI number: `#x` hex or decimal."""
    if text is None or not text.strip():
        raise EsiError(f"{_where(path, el)}: missing number")
    t = text.strip()
    try:
        return int(t[2:], 16) if t.lower().startswith("#x") else int(t, 10)
    except ValueError:
        raise EsiError(f"{_where(path, el)}: {t!r} is not a number (#x hex or decimal)") from None


def _need(parent: ET.Element, tag: str, path: str, where: str) -> ET.Element:
    el = parent.find(tag)
    if el is None:
        raise EsiError(f"{_where(path, where)}: has no <{tag}>")
    return el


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


def _pdos(dev: ET.Element, tag: str, path: str) -> tuple[Pdo, ...]:
    out = []
    for i, p in enumerate(dev.findall(tag)):
        where = f"{tag}[{i}]"
        sm = p.get("Sm")
        if sm is None:
            raise EsiError(f"{_where(path, where)}: no Sm attribute (unassigned PDOs unsupported)")
        entries = []
        for j, e in enumerate(p.findall("Entry")):
            ew = f"{where}/Entry[{j}]"
            index = _number(_need(e, "Index", path, ew).text, path, ew + "/Index")
            bitlen = _number(_need(e, "BitLen", path, ew).text, path, ew + "/BitLen")
            dt_el = e.find("DataType")
            if index == 0:  # padding
                dt, sub = 0, 0
            else:
                if dt_el is None or (dt_el.text or "").strip() not in DATA_TYPES:
                    got = None if dt_el is None else dt_el.text
                    raise EsiError(
                        f"{_where(path, ew + '/DataType')}: {got!r} is not one of "
                        f"{sorted(DATA_TYPES)}"
                    )
                dt = DATA_TYPES[(dt_el.text or "").strip()]
                sub = _number(_need(e, "SubIndex", path, ew).text, path, ew + "/SubIndex")
            entries.append(PdoEntry(index, sub, bitlen, dt, (e.findtext("Name") or "").strip()))
        index = _number(_need(p, "Index", path, where).text, path, where + "/Index")
        name = (p.findtext("Name") or "").strip()
        out.append(Pdo(index, _number(sm, path, where + "@Sm"), name, tuple(entries)))
    return tuple(out)


def load_esi(path: str | Path, device: str | None = None, serial: int = 0) -> Sii:
    """The SII of one <Device> in an ESI file (the one whose <Type> text is `device`, or the
    only one), with `serial` at words 0x0E/0x0F."""
    p = str(path)
    try:
        root = ET.parse(p).getroot()
    except (OSError, ET.ParseError) as e:
        raise EsiError(f"{p}: cannot read the ESI: {e}") from None
    if root.tag != "EtherCATInfo":
        raise EsiError(f"{p}: root element is <{root.tag}>, not <EtherCATInfo>")
    vendor = _number(_need(root, "Vendor/Id", p, "EtherCATInfo").text, p, "Vendor/Id")
    devices = root.findall("Descriptions/Devices/Device")
    if device is not None:
        devices = [d for d in devices if (d.findtext("Type") or "").strip() == device]
    if len(devices) != 1:
        what = f"<Device> with <Type> {device!r}" if device else "one <Device>"
        raise EsiError(f"{p}: expected {what}, found {len(devices)}")
    dev = devices[0]
    if dev.find("Mailbox") is not None:
        raise EsiError(f"{_where(p, 'Device/Mailbox')}: mailbox slaves are not emulated yet")
    type_el = _need(dev, "Type", p, "Device")
    name = (type_el.text or "").strip()
    if not name:
        raise EsiError(f"{_where(p, 'Device/Type')}: empty")
    product = _number(type_el.get("ProductCode"), p, "Device/Type@ProductCode")
    revision = _number(type_el.get("RevisionNo"), p, "Device/Type@RevisionNo")

    txpdos = _pdos(dev, "TxPdo", p)
    rxpdos = _pdos(dev, "RxPdo", p)
    sms = []
    for i, s in enumerate(dev.findall("Sm")):
        where = f"Device/Sm[{i}]"
        kind = SM_TYPE.get((s.text or "").strip())
        if kind is None:
            raise EsiError(f"{_where(p, where)}: {s.text!r} is not one of {sorted(SM_TYPE)}")
        bits = sum(q.bitlen for q in txpdos + rxpdos if q.sm == i)
        size = s.get("DefaultSize")
        length = _number(size, p, where + "@DefaultSize") if size else (bits + 7) // 8
        if kind in (3, 4) and length != (bits + 7) // 8:
            raise EsiError(
                f"{_where(p, where)}: DefaultSize {length} bytes, but its PDOs hold {bits} bits"
            )
        sms.append(
            SyncManager(
                _number(s.get("StartAddress"), p, where + "@StartAddress"),
                length,
                _number(s.get("ControlByte"), p, where + "@ControlByte"),
                _number(s.get("Enable", "1"), p, where + "@Enable"),
                kind,
            )
        )
    for q in txpdos + rxpdos:
        if not 0 <= q.sm < len(sms):
            raise EsiError(f"{p}: PDO #x{q.index:04X} names Sm {q.sm}, there are {len(sms)}")
    fmmus = []
    for i, f in enumerate(dev.findall("Fmmu")):
        usage = FMMU_USAGE.get((f.text or "").strip())
        if usage is None:
            raise EsiError(
                f"{_where(p, f'Device/Fmmu[{i}]')}: {f.text!r} is not one of {sorted(FMMU_USAGE)}"
            )
        fmmus.append(usage)

    eeprom = dev.find("Eeprom")
    byte_size = 2048
    config = bytes(14)
    if eeprom is not None:
        if eeprom.findtext("ByteSize"):
            byte_size = _number(eeprom.findtext("ByteSize"), p, "Eeprom/ByteSize")
        if eeprom.find("Data") is not None:
            raise EsiError(
                f"{_where(p, 'Eeprom/Data')}: a stored EEPROM image is not used; remove it and "
                "the image is generated from the description"
            )
        hexcfg = (eeprom.findtext("ConfigData") or "").strip()
        try:
            config = bytes.fromhex(hexcfg).ljust(14, b"\0")
        except ValueError:
            raise EsiError(f"{_where(p, 'Eeprom/ConfigData')}: not hex: {hexcfg!r}") from None
        if len(config) > 14:
            raise EsiError(f"{_where(p, 'Eeprom/ConfigData')}: more than 14 bytes (words 0..6)")

    head = bytearray(CATEGORIES_WORD * 2)
    head[0:14] = config
    head[14] = crc8(bytes(head[0:14]))  # word 7 low byte; high byte reserved
    struct.pack_into("<IIII", head, 0x10, vendor, product, revision, serial)  # words 0x08..0x0F
    struct.pack_into("<H", head, 0x7C, max(byte_size * 8 // 1024 - 1, 0))  # word 0x3E: Kbit-1
    struct.pack_into("<H", head, 0x7E, 1)  # word 0x3F: version

    strings = _Strings(p)
    name_idx = strings.index(name)  # string 1: SOEM's slave name
    group_idx = strings.index((dev.findtext("GroupType") or "").strip())
    long_idx = strings.index((dev.findtext("Name") or "").strip())
    general = bytearray(32)
    general[0], general[2], general[3] = group_idx, name_idx, long_idx  # group, order, name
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
        raise EsiError(f"{_where(p, 'Eeprom/ByteSize')}: {byte_size} < the image's {len(image)}")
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
    )

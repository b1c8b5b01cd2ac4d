"""ESI files (EtherCAT Slave Information, ETG.2000): a slave's identity and process data.

The EtherCAT counterpart of an EDS: the rig file names each slave's ESI, the master compares the
identity a slave reports (its SII words 0x08/0x0A/0x0C) with it, and each device's process data
is a PDO of its slave, whose entries are the device's own objects (its EDS: the same CoE object
model as over CAN). The simulated segment builds its slaves' SII images from the same files
(sim_target.ethercat.sii). A <Mailbox> may carry <CoE> with SDO up- and download only (what
the emulated segment serves); another protocol or CoE service is refused. Parsed with
xml.etree; an `EsiError` names the file and the element.
"""

from __future__ import annotations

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
FMMU_USAGE = {"Outputs": 1, "Inputs": 2, "MBoxState": 3}
# SII word 0x1C, the mailbox protocols (ETG.1000.6 table 18); only CoE is emulated
MBX_PROTO_COE = 0x0004
# <Mailbox> children naming a protocol this project does not emulate
_OTHER_PROTOCOLS = ("AoE", "EoE", "FoE", "SoE", "VoE")
# <CoE> attributes that promise more than SDO up/download (SII General "CoE details" bits 1..5)
_COE_SERVICES = ("SdoInfo", "PdoAssign", "PdoConfig", "PdoUpload", "CompleteAccess")
# SyncManager type in the SyncM category: 1 mailbox out, 2 mailbox in, 3 outputs, 4 inputs
SM_TYPE = {"MBoxOut": 1, "MBoxIn": 2, "Outputs": 3, "Inputs": 4}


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
class Mailbox:
    """A slave's mailbox (ETG.1000.6 5.6): the SyncManagers MBoxOut (master -> slave, the SII's
    "receive mailbox") and MBoxIn (slave -> master), and the protocols it speaks."""

    out_start: int
    out_size: int
    in_start: int
    in_size: int
    protocols: int  # SII word 0x1C: MBX_PROTO_COE

    @property
    def coe(self) -> bool:
        return bool(self.protocols & MBX_PROTO_COE)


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
class EsiDevice:
    """One <Device> of an ESI file: identity, SyncManagers, FMMUs, PDOs, EEPROM settings."""

    vendor_id: int
    product_code: int
    revision: int
    name: str  # the <Type> text: SII string 1, which a master reports as the slave's name
    group: str  # <GroupType>
    long_name: str  # <Name>
    sms: tuple[SyncManager, ...]
    fmmus: tuple[int, ...]
    txpdos: tuple[Pdo, ...]  # inputs (slave -> master)
    rxpdos: tuple[Pdo, ...]  # outputs (master -> slave)
    byte_size: int  # the EEPROM's size [bytes]
    config: bytes  # <Eeprom><ConfigData>: SII words 0..6
    source: str
    mailbox: Mailbox | None = None  # None: no <Mailbox>, no mailbox SyncManagers

    def sm_of(self, kind: int) -> SyncManager | None:
        """The first SyncManager of a type (SM_TYPE), None when the slave has none."""
        return next((s for s in self.sms if s.kind == kind), None)

    def identity(self) -> tuple[int, int, int]:
        return self.vendor_id, self.product_code, self.revision

    @property
    def coe(self) -> bool:
        """A CoE mailbox: SDO to the device's objects."""
        return self.mailbox is not None and self.mailbox.coe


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


def read_esi(path: str | Path, device: str | None = None) -> EsiDevice:
    """One <Device> of an ESI file: the one whose <Type> text is `device`, or the only one."""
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
    mailbox = _mailbox(dev, sms, p)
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
    return EsiDevice(
        vendor,
        product,
        revision,
        name,
        (dev.findtext("GroupType") or "").strip(),
        (dev.findtext("Name") or "").strip(),
        tuple(sms),
        tuple(fmmus),
        txpdos,
        rxpdos,
        byte_size,
        config,
        p,
        mailbox,
    )


MAILBOX_MIN = 16  # bytes: mailbox header 6 + CoE header 2 + an SDO's 8 (ETG.1000.6 5.6.2)


def _mailbox(dev: ET.Element, sms: list[SyncManager], path: str) -> Mailbox | None:
    """The <Mailbox> with its two SyncManagers; refuses a protocol or CoE service that the
    emulator does not serve, naming the element."""
    el = dev.find("Mailbox")
    boxes = {k: next((s for s in sms if s.kind == k), None) for k in (1, 2)}
    if el is None:
        if any(boxes.values()):
            raise EsiError(f"{_where(path, 'Device/Sm')}: MBoxOut/MBoxIn without a <Mailbox>")
        return None
    for tag in _OTHER_PROTOCOLS:
        if el.find(tag) is not None:
            raise EsiError(f"{_where(path, f'Device/Mailbox/{tag}')}: not emulated (only <CoE> is)")
    coe = el.find("CoE")
    protocols = 0
    if coe is not None:
        protocols |= MBX_PROTO_COE
        for attr in _COE_SERVICES:
            if (coe.get(attr) or "false").strip().lower() in ("true", "1"):
                raise EsiError(
                    f"{_where(path, f'Device/Mailbox/CoE@{attr}')}: not emulated (SDO up- "
                    "and download only)"
                )
    out, inp = boxes[1], boxes[2]
    if out is None or inp is None:
        raise EsiError(f"{_where(path, 'Device/Mailbox')}: needs an Sm MBoxOut and an Sm MBoxIn")
    for sm in (out, inp):
        if sm.length < MAILBOX_MIN:
            raise EsiError(
                f"{_where(path, 'Device/Sm')}: mailbox at #x{sm.start:04X} has {sm.length} "
                f"bytes, fewer than a CoE SDO's {MAILBOX_MIN}"
            )
    return Mailbox(out.start, out.length, inp.start, inp.length, protocols)

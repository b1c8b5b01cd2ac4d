"""The simulated EtherCAT segment (issue 15): the SII made from the ESI files, the slave
controller's registers, EEPROM, AL state machine and working counters frame by frame, and
SOEM's master (pysoem) bringing the segment up over a veth pair in a private namespace.

Expected values come from the ESI files in configs/devices/ (identity, layout) and from the
EtherCAT rules (ETG.1000.4 working counters: read +1, write +1, read-write +3; logical
read-write +1 for inputs, +2 for outputs; SOEM expects outputs x 2 + inputs)."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest

from sim_target.ethercat import esc
from sim_target.ethercat.esc import Segment
from sim_target.ethercat.sii import EsiError, crc8, load_esi

from .ethercat_helpers import datagrams, frame, in_netns

ROOT = Path(__file__).resolve().parents[1]
AI4 = ROOT / "configs/devices/ehs_sim_ai4.xml"
AO1 = ROOT / "configs/devices/ehs_sim_ao1.xml"
VENDOR = 0x00EB5000  # both ESI files: <Vendor><Id>
AI4_ID, AO1_ID, REV = 0x00000A14, 0x00000A01, 0x00010000


def one(seg: Segment, cmd: int, adp: int, ado: int, data: bytes) -> tuple[int, bytes, int]:
    """Send one datagram; (returned adp, data, wkc)."""
    out = seg.process(frame((cmd, adp, ado, data)))
    assert out is not None
    c, a, d, w = datagrams(out)[0]
    return a, d, w


@pytest.fixture
def seg() -> Segment:
    """AI4 then AO1, station addresses 0x1001/0x1002 set the way SOEM sets them (APWR)."""
    s = Segment([load_esi(AI4, serial=1), load_esi(AO1, serial=2)])
    for pos in range(2):
        one(s, esc.APWR, (-pos) & 0xFFFF, 0x0010, struct.pack("<H", 0x1001 + pos))
    return s


# --- SII --------------------------------------------------------------------------------
def categories(image: bytes) -> dict[int, bytes]:
    """Walk the SII categories from word 0x40 (type u16, length in words u16, data)."""
    out, off = {}, 0x80
    while True:
        ctype, words = struct.unpack_from("<HH", image, off)
        if ctype == 0xFFFF:
            return out
        out[ctype] = image[off + 4 : off + 4 + 2 * words]
        off += 4 + 2 * words


def test_sii_identity_words_are_the_esi_s() -> None:
    for path, product in ((AI4, AI4_ID), (AO1, AO1_ID)):
        image = load_esi(path, serial=7).image
        assert struct.unpack_from("<IIII", image, 0x08 * 2) == (VENDOR, product, REV, 7)
        assert crc8(image[0:14] + image[14:15]) == 0  # word 7 is the CRC of words 0..6
        assert image[0] == 0x05  # <ConfigData> 05...: PDI control in word 0


def test_sii_categories_hold_name_sms_fmmus_and_pdos() -> None:
    cats = categories(load_esi(AI4).image)
    strings = cats[10]
    assert strings[1 : 1 + strings[1] + 1][1:] == b"EHS-SIM-AI4"  # string 1: SOEM's name
    assert cats[40][:1] == b"\x02"  # one FMMU, inputs
    assert struct.unpack("<HHBBBB", cats[41]) == (0x1100, 16, 0x20, 0, 1, 4)
    tx = cats[50]
    pdos, off = [], 0
    while off < len(tx):
        index, n, sm = struct.unpack_from("<HBB", tx, off)
        entries = [struct.unpack_from("<HBBBB", tx, off + 8 + 8 * k) for k in range(n)]
        pdos.append((index, sm, [(e[0], e[1], e[3], e[4]) for e in entries]))
        off += 8 + 8 * n
    # four TxPDOs 0x1A00..0x1A03 on SM0, each one DINT (type 4) of 32 bits at 0x6000+0x10*k:17
    assert pdos == [(0x1A00 + k, 0, [(0x6000 + 0x10 * k, 17, 4, 32)]) for k in range(4)]
    assert 51 not in cats and 51 in categories(load_esi(AO1).image)


@pytest.mark.parametrize(
    "edit, element",
    [
        (lambda t: t.replace(' ProductCode="#x00000A14"', ""), "Device/Type@ProductCode"),
        (
            lambda t: t.replace("<DataType>DINT</DataType>", "<DataType>FLOAT9</DataType>", 1),
            "TxPdo[0]/Entry[0]/DataType",
        ),
        (lambda t: t.replace('DefaultSize="16"', 'DefaultSize="12"'), "Device/Sm[0]"),
        (
            lambda t: t.replace("<Fmmu>Inputs</Fmmu>", "<Fmmu>Inputs</Fmmu><Mailbox/>"),
            "Device/Mailbox",
        ),
        (lambda t: t.replace("<Id>#x00EB5000</Id>", "<Id>#xEBZZ</Id>"), "Vendor/Id"),
        (lambda t: t.replace("<ByteSize>", "<Data>00</Data><ByteSize>"), "Eeprom/Data"),
    ],
)
def test_a_bad_esi_is_refused_naming_file_and_element(tmp_path: Path, edit, element) -> None:
    bad = tmp_path / "bad.xml"
    bad.write_text(edit(AI4.read_text()))
    with pytest.raises(EsiError) as e:
        load_esi(bad)
    assert str(bad) in str(e.value) and element in str(e.value)


def test_a_sync_manager_outside_the_process_ram_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "far.xml"
    bad.write_text(AI4.read_text().replace('StartAddress="#x1100"', 'StartAddress="#x1FF8"'))
    with pytest.raises(ValueError, match="far.xml: SyncManager at 0x1FF8"):
        Segment([load_esi(bad)])
    Segment([load_esi(AI4)])  # 0x1100 + 16: inside


def test_an_unreadable_esi_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "cut.xml"
    bad.write_text(AI4.read_text()[:300])
    with pytest.raises(EsiError, match="cut.xml: cannot read"):
        load_esi(bad)


# --- the ESC and the segment ------------------------------------------------------------
def test_brd_counts_the_slaves_and_advances_the_adp() -> None:
    s = Segment([load_esi(AI4), load_esi(AO1), load_esi(AI4)])
    adp, data, wkc = one(s, esc.BRD, 0, 0x0000, b"\0\0")
    assert (adp, wkc, data[0]) == (3, 3, 0x11)  # ESC type 0x11 ORed over the slaves


def test_apwr_sets_station_addresses_by_position(seg: Segment) -> None:
    assert [s.station for s in seg.slaves] == [0x1001, 0x1002]
    adp, _, wkc = one(seg, esc.APWR, 0xFFFF, 0x0010, b"\x34\x12")  # position 1 only
    assert (adp, wkc, seg.slaves[1].station, seg.slaves[0].station) == (1, 1, 0x1234, 0x1001)
    assert one(seg, esc.FPRD, 0x1234, 0x0010, b"\0\0")[1:] == (b"\x34\x12", 1)
    assert one(seg, esc.FPRD, 0x0777, 0x0010, b"\0\0")[2] == 0  # nobody at that address
    assert one(seg, esc.FPRW, 0x1001, 0x0010, b"\x01\x10")[2] == 3  # read-write counts 3


def test_read_only_registers_keep_their_value(seg: Segment) -> None:
    _, _, wkc = one(seg, esc.BWR, 0, 0x0130, b"\x08\x00")  # AL status: only the ESC sets it
    assert wkc == 2 and all(s.al_state == esc.INIT for s in seg.slaves)


def eeprom_word(seg: Segment, station: int, word: int) -> bytes:
    """SOEM's EEPROM read: command + address at 0x0502, poll status, 8 bytes at 0x0508."""
    _, _, wkc = one(seg, esc.FPWR, station, 0x0502, struct.pack("<HI", 0x0100, word))
    assert wkc == 1
    _, status, _ = one(seg, esc.FPRD, station, 0x0502, b"\0\0")
    st = struct.unpack("<H", status)[0]
    assert not st & 0x8000 and not st & 0x7800 and st & 0x0040  # done, no error, 8-byte reads
    return one(seg, esc.FPRD, station, 0x0508, bytes(8))[1]


def test_eeprom_reads_the_identity_words(seg: Segment) -> None:
    assert struct.unpack("<II", eeprom_word(seg, 0x1001, 0x08)) == (VENDOR, AI4_ID)
    assert struct.unpack("<II", eeprom_word(seg, 0x1002, 0x0A)) == (AO1_ID, REV)
    one(seg, esc.FPWR, 0x1001, 0x0502, struct.pack("<HI", 0x0100, 5000))  # past the 2 KiB
    assert struct.unpack("<H", one(seg, esc.FPRD, 0x1001, 0x0502, b"\0\0")[1])[0] & 0x2000


def al(seg: Segment, station: int, ctl: int) -> tuple[int, int]:
    """FPWR AL control, then FPRD AL status + code (6 bytes at 0x0130, as SOEM reads them)."""
    one(seg, esc.FPWR, station, 0x0120, struct.pack("<H", ctl))
    st, _, code = struct.unpack("<HHH", one(seg, esc.FPRD, station, 0x0130, bytes(6))[1])
    return st, code


def configure_sms_and_fmmus(seg: Segment) -> None:
    """What config_map writes: SMs with the SII lengths, FMMUs in a shared 18-byte image
    (AI4's 16 input bytes at logical 0, AO1's 2 output bytes at logical 16)."""
    one(seg, esc.FPWR, 0x1001, 0x0800, struct.pack("<HHBBBB", 0x1100, 16, 0x20, 0, 1, 0))
    one(seg, esc.FPWR, 0x1002, 0x0800, struct.pack("<HHBBBB", 0x1000, 2, 0x64, 0, 1, 0))
    fm = "<IHBBHBBB3x"
    one(seg, esc.FPWR, 0x1001, 0x0600, struct.pack(fm, 0, 16, 0, 7, 0x1100, 0, 1, 1))
    one(seg, esc.FPWR, 0x1002, 0x0600, struct.pack(fm, 16, 2, 0, 7, 0x1000, 0, 2, 1))


def test_al_state_machine_init_preop_safeop_op(seg: Segment) -> None:
    assert al(seg, 0x1001, esc.PREOP) == (esc.PREOP, 0)
    assert al(seg, 0x1001, esc.OP) == (esc.PREOP | 0x10, 0x0011)  # skips SAFE-OP: refused
    assert al(seg, 0x1001, esc.SAFEOP) == (esc.PREOP | 0x10, 0x0011)  # held until acked
    assert al(seg, 0x1001, esc.SAFEOP | 0x10) == (esc.PREOP | 0x10, 0x001E)  # no input SM
    configure_sms_and_fmmus(seg)
    assert al(seg, 0x1001, esc.SAFEOP | 0x10) == (esc.SAFEOP, 0)
    assert al(seg, 0x1001, esc.OP) == (esc.OP, 0)
    assert al(seg, 0x1001, esc.INIT) == (esc.INIT, 0)  # down any number of steps
    # BRD of the AL status ORs every slave's: one in INIT, one in PRE-OP
    al(seg, 0x1002, esc.PREOP)
    assert one(seg, esc.BRD, 0, 0x0130, b"\0\0")[1:] == (b"\x03\x00", 2)


def test_lrw_moves_inputs_out_and_outputs_in_with_the_wkc(seg: Segment) -> None:
    configure_sms_and_fmmus(seg)
    for st in (esc.PREOP, esc.SAFEOP, esc.OP):
        one(seg, esc.BWR, 0, 0x0120, struct.pack("<H", st))
    values = struct.pack("<iiii", 1, -2, 300_000, -4_000_000)
    seg.slaves[0].set_inputs(values)
    _, data, wkc = one(seg, esc.LRW, 0, 0, bytes(16) + b"\x39\x30")
    assert (data[:16], wkc, seg.slaves[1].outputs()) == (values, 3, b"\x39\x30")
    assert one(seg, esc.LRD, 0, 0, bytes(18))[2] == 1  # the input slave only
    assert one(seg, esc.LWR, 0, 0, bytes(18))[2] == 1  # the output slave only
    # a logical address outside every FMMU: nobody counts
    assert one(seg, esc.LRW, 0x0100, 0, bytes(4))[2] == 0


def test_wkc_drops_when_a_slave_leaves_op(seg: Segment) -> None:
    configure_sms_and_fmmus(seg)
    for st in (esc.PREOP, esc.SAFEOP, esc.OP):
        one(seg, esc.BWR, 0, 0x0120, struct.pack("<H", st))
    one(seg, esc.LRW, 0, 0, bytes(16) + b"\x11\x22")
    al(seg, 0x1002, esc.SAFEOP)  # the output slave: SAFE-OP keeps its outputs safe
    _, _, wkc = one(seg, esc.LRW, 0, 0, bytes(16) + b"\x99\x99")
    assert wkc == 1 and seg.slaves[1].outputs() == b"\x11\x22"
    al(seg, 0x1001, esc.PREOP)  # the input slave: no inputs below SAFE-OP
    assert one(seg, esc.LRW, 0, 0, bytes(18))[2] == 0


def test_writes_past_the_memory_change_nothing(seg: Segment) -> None:
    one(seg, esc.FPWR, 0x1001, 0x1FFE, b"\xaa" * 4)  # half inside, half past the 8 KiB
    fm = struct.pack("<IHBBHBBB3x", 0, 4, 0, 7, 0x1FFE, 0, 2, 1)  # an FMMU reaching past it
    one(seg, esc.FPWR, 0x1001, 0x0600, fm)
    assert [len(s.mem) for s in seg.slaves] == [esc.MEMORY] * 2
    assert seg.slaves[0].mem[0x1FFE:] == b"\xaa\xaa" and seg.slaves[0].fmmus() == []


def test_frames_that_are_not_whole_ecat_frames_are_not_answered(seg: Segment) -> None:
    good = frame((esc.BRD, 0, 0, b"\0\0"), (esc.FPRD, 0x1002, 0x0010, b"\0\0"))
    out = seg.process(good)
    assert out is not None and out[6] & 0x02  # the source MAC marked as passed
    assert [(d[0], d[3]) for d in datagrams(out)] == [(esc.BRD, 2), (esc.FPRD, 1)]
    assert seg.process(good[:-3]) is None  # truncated
    assert seg.process(good[:12] + b"\x08\x00" + good[14:]) is None  # IPv4, not EtherCAT
    assert len(good) < 60  # SOEM's frames are short, unpadded: accepted above


# --- end to end: pysoem against the segment server in a private network namespace ---------
@pytest.mark.realtime  # wall-clock frames: one such test at a time
def test_pysoem_brings_the_segment_up_over_a_veth_pair(capsys: pytest.CaptureFixture) -> None:
    """config_init finds both slaves with their ESI identities, config_map, SAFE-OP, OP and
    200 cycles with the expected WKC, values both ways. Skips (saying why) only where the OS
    refuses the namespace or raw sockets or pysoem is missing."""
    got = in_netns(timeout=30)
    with capsys.disabled():
        print(f"\nethercat e2e RAN: {got['n']} slaves, {got['cycles']} cycles, wkc {got['wkcs']}")
    assert got["n"] == 2
    assert got["slaves"] == [
        ["EHS-SIM-AI4", VENDOR, AI4_ID, REV],
        ["EHS-SIM-AO1", VENDOR, AO1_ID, REV],
    ]
    assert got["iomap"] == 18 and got["expected_wkc"] == 3  # 16 + 2 bytes; 1 input + 2 x 1 output
    assert got["safeop"] == 4 and got["states_safeop"] == [[4, 0], [4, 0]]
    assert got["wkc_safeop"] == 1  # inputs only before OP
    assert got["op"] == 8 and got["wkcs"] == [3] and got["cycles"] >= 200
    assert all(sent == at_slave for sent, at_slave in got["outputs"])
    assert got["inputs"] == [[k, [k, -k, 2 * k, 3 * k]] for k in (0, 50, 100, 150)]

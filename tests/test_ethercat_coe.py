"""CoE SDO on the simulated EtherCAT segment (issue 15): the SII's mailbox words, the ESC's
mailbox SyncManagers frame by frame, CoE SDOs through SimSegment to the device twins, and
pysoem's sdo_read / sdo_write against a spawned segment in a private namespace.

Expected values come from elsewhere than the code under test: the ESI files' text (mailbox
0x1000 / 0x1080, 128 bytes; process data on SM2 / SM3), ETG.1000.4/.6 (SM status bit 3 =
mailbox full, SII words 0x18..0x1C, CoE protocol bit 0x0004, mailbox header, CoE service 2/3,
an abort is an SDO request service), CiA 301 (SDO command bytes, abort codes) and the devices'
EDS files read by canopen (identity 0x1018, name 0x1008)."""

from __future__ import annotations

import struct
from pathlib import Path

import pytest
from canopen.objectdictionary import import_od

from drivers.ethercat import SlaveMap, map_slaves
from ehs_bench.config import Rig, load_rig
from sim_target.ethercat import esc
from sim_target.ethercat.esc import Segment
from sim_target.ethercat.gateway import SimSegment
from sim_target.ethercat.sii import EsiError, load_esi

from .ethercat_helpers import datagrams, frame, in_netns
from .test_ethercat_gateway import RIG, Master, segment

ROOT = Path(__file__).resolve().parents[1]
DEVICES = ROOT / "configs/devices"
SENSOR, VALVE = DEVICES / "ehs_sim_sensor.xml", DEVICES / "ehs_sim_valve.xml"
MBX_OUT, MBX_IN, MBX_SIZE = 0x1000, 0x1080, 128  # both ESIs' <Sm> MBoxOut / MBoxIn
SM0_STATUS, SM1_STATUS, SM1_ACTIVATE, SM1_PDI = 0x0805, 0x080D, 0x080E, 0x080F
FULL = 0x08
STATION = 0x1001


@pytest.fixture(scope="module")
def rig() -> Rig:
    return load_rig(RIG)


@pytest.fixture(scope="module")
def maps(rig: Rig) -> tuple[SlaveMap, ...]:
    assert rig.config.bus.slaves is not None
    return map_slaves(rig.config.bus.slaves, rig.config.devices)


def one(seg: Segment | SimSegment, cmd: int, adp: int, ado: int, data: bytes):
    out = seg.process(frame((cmd, adp, ado, data)))
    assert out is not None
    _, _, got, wkc = datagrams(out)[0]
    return got, wkc


def request(counter: int, sdo: bytes, mtype: int = 3, service: int = 2) -> bytes:
    """A CoE mailbox written as SOEM writes it: header, CoE header, SDO, padded to the SM."""
    body = struct.pack("<H", service << 12) + sdo
    return (struct.pack("<HHBB", len(body), 0, 0, mtype | counter << 4) + body).ljust(
        MBX_SIZE, b"\0"
    )


def answer(raw: bytes) -> tuple[int, int, int, bytes]:
    """(mailbox type, counter, CoE service, body after the CoE header) of an answer."""
    length, _, _, mtype = struct.unpack_from("<HHBB", raw)
    body = raw[6 : 6 + length]
    return mtype & 0xF, mtype >> 4, struct.unpack_from("<H", body)[0] >> 12, body[2:]


# --- SII -----------------------------------------------------------------------------------
@pytest.mark.parametrize("path", [SENSOR, VALVE], ids=["sensor", "valve"])
def test_sii_has_the_mailbox_words_and_coe_sdo_only(path: Path) -> None:
    image = load_esi(path).image
    # words 0x18..0x1C: receive (MBoxOut) offset/size, send (MBoxIn) offset/size, protocols
    assert struct.unpack_from("<HHHHH", image, 0x18 * 2) == (
        MBX_OUT,
        MBX_SIZE,
        MBX_IN,
        MBX_SIZE,
        0x0004,
    )
    off = 0x80
    while True:  # the General category (30): byte 5 CoE details, bit 0 = SDO, nothing more
        ctype, words = struct.unpack_from("<HH", image, off)
        assert ctype != 0xFFFF, "no General category"
        if ctype == 30:
            assert image[off + 4 + 5] == 0x01
            break
        off += 4 + 2 * words


@pytest.mark.parametrize(
    "edit, element",
    [
        (lambda t: t.replace("<CoE ", "<EoE/><CoE "), "Device/Mailbox/EoE"),
        (lambda t: t.replace('SdoInfo="false"', 'SdoInfo="true"'), "Device/Mailbox/CoE@SdoInfo"),
        (
            lambda t: t.replace('CompleteAccess="false"', 'CompleteAccess="true"'),
            "Device/Mailbox/CoE@CompleteAccess",
        ),
        (lambda t: t.replace('DefaultSize="128"', 'DefaultSize="8"', 1), "Device/Sm"),
        (
            lambda t: t[: t.index("<Mailbox")] + t[t.index("</Mailbox>") + 10 :],
            "MBoxOut/MBoxIn without a <Mailbox>",
        ),
    ],
)
def test_a_mailbox_the_emulator_does_not_serve_is_refused(tmp_path: Path, edit, element) -> None:
    bad = tmp_path / "bad.xml"
    bad.write_text(edit(SENSOR.read_text()))
    with pytest.raises(EsiError) as e:
        load_esi(bad)
    assert str(bad) in str(e.value) and element in str(e.value)


# --- the ESC's mailbox SyncManagers --------------------------------------------------------
def _mailbox_slave(handler=None, sms: bool = True) -> Segment:
    """One sensor slave at STATION, its mailbox SyncManagers programmed as SOEM does (one
    FPWR of SM0 and SM1 with the SII's values), PRE-OP requested."""
    s = Segment([load_esi(SENSOR)])
    s.slaves[0].mailbox = handler
    one(s, esc.APWR, 0, 0x0010, struct.pack("<H", STATION))
    if sms:
        regs = struct.pack(
            "<HHBBBBHHBBBB", MBX_OUT, MBX_SIZE, 0x26, 0, 1, 0, MBX_IN, MBX_SIZE, 0x22, 0, 1, 0
        )
        one(s, esc.FPWR, STATION, 0x0800, regs)
    one(s, esc.FPWR, STATION, 0x0120, struct.pack("<H", esc.PREOP))
    return s


def test_a_write_reaching_the_last_byte_hands_the_request_over_and_the_answer_is_fetched_once() -> (
    None
):
    got: list[bytes] = []

    def handler(req: bytes) -> bytes:
        got.append(req)
        return b"ANSWER" + req[:2]

    s = _mailbox_slave(handler)
    assert s.slaves[0].al_state == esc.PREOP
    one(s, esc.FPWR, STATION, MBX_OUT, b"\x01" * 64)  # not up to the last byte: nothing yet
    assert got == [] and one(s, esc.FPRD, STATION, SM1_STATUS, b"\0")[0][0] & FULL == 0
    req = bytes(range(MBX_SIZE))
    one(s, esc.FPWR, STATION, MBX_OUT, req)
    assert got == [req]
    assert one(s, esc.FPRD, STATION, SM0_STATUS, b"\0")[0][0] & FULL == 0  # the slave took it
    assert one(s, esc.FPRD, STATION, SM1_STATUS, b"\0")[0][0] & FULL
    data, wkc = one(s, esc.FPRD, STATION, MBX_IN, bytes(MBX_SIZE))
    assert wkc == 1 and data == (b"ANSWER" + req[:2]).ljust(MBX_SIZE, b"\0")
    assert one(s, esc.FPRD, STATION, SM1_STATUS, b"\0")[0][0] & FULL == 0  # read: empty


def test_a_repeat_request_puts_the_last_answer_in_again_and_is_acknowledged() -> None:
    s = _mailbox_slave(lambda req: b"once")
    one(s, esc.FPWR, STATION, MBX_OUT, bytes(MBX_SIZE))
    one(s, esc.FPRD, STATION, MBX_IN, bytes(MBX_SIZE))  # "lost" on its way back
    # SOEM: SM1 status word (0x080D/0x080E) written with activate bit 1 toggled ...
    status = one(s, esc.FPRD, STATION, SM1_STATUS, b"\0\0")[0]
    one(s, esc.FPWR, STATION, SM1_STATUS, bytes([status[0], status[1] ^ 0x02]))
    # ... then waits for PDI control bit 1 to follow and the mailbox to be full again
    assert one(s, esc.FPRD, STATION, SM1_PDI, b"\0")[0][0] & 0x02 == 0x02
    assert one(s, esc.FPRD, STATION, SM1_STATUS, b"\0")[0][0] & FULL
    assert one(s, esc.FPRD, STATION, MBX_IN, bytes(4))[0] == b"once"
    assert one(s, esc.FPRD, STATION, SM1_ACTIVATE, b"\0")[0][0] & 0x01  # still on


def test_no_mailbox_in_init_nor_without_a_handler_and_pre_op_needs_the_mailbox_sms() -> None:
    called: list[bytes] = []
    s = _mailbox_slave(called.append)
    one(s, esc.FPWR, STATION, 0x0120, struct.pack("<H", esc.INIT))
    one(s, esc.FPWR, STATION, MBX_OUT, bytes(MBX_SIZE))
    assert called == [] and one(s, esc.FPRD, STATION, SM0_STATUS, b"\0")[0][0] & FULL == 0
    s = _mailbox_slave(None)  # no firmware takes it: the mailbox stays full
    one(s, esc.FPWR, STATION, MBX_OUT, bytes(MBX_SIZE))
    assert one(s, esc.FPRD, STATION, SM0_STATUS, b"\0")[0][0] & FULL
    s = _mailbox_slave(called.append, sms=False)
    slave = s.slaves[0]
    assert (slave.al_state, slave.al_code) == (esc.INIT, 0x0016)  # invalid mailbox config
    assert s.slaves[0].read(0x0130, 1)[0] & esc.AL_ERROR


def test_the_sm_status_bytes_are_the_esc_s() -> None:
    s = _mailbox_slave(lambda req: b"x")
    one(s, esc.FPWR, STATION, MBX_OUT, bytes(MBX_SIZE))
    one(s, esc.FPWR, STATION, 0x0808, struct.pack("<HHBBBB", MBX_IN, MBX_SIZE, 0x22, 0, 1, 0))
    assert one(s, esc.FPRD, STATION, SM1_STATUS, b"\0")[0][0] & FULL  # the write kept it


# --- CoE SDO through SimSegment to the twins ------------------------------------------------
class Mbx:
    """The master's side of the mailboxes, by hand: SOEM's mailbox write and read."""

    def __init__(self, rig: Rig, maps, realtime: bool = False) -> None:
        self.seg = segment(rig, maps, realtime=realtime)
        self.m = Master(self.seg, maps)
        self.m.configure()
        self.m.state(esc.PREOP)
        self.counter = 0

    def sdo(self, pos: int, sdo: bytes, **kw) -> tuple[int, int, int, bytes]:
        self.counter = self.counter % 7 + 1
        station = 0x1001 + pos
        self.m.one(esc.FPWR, station, MBX_OUT, request(self.counter, sdo, **kw))
        got = self.m.one(esc.FPRD, station, SM1_STATUS, b"\0")
        assert got is not None and got[0][0] & FULL, "no answer"
        got = self.m.one(esc.FPRD, station, MBX_IN, bytes(MBX_SIZE))
        assert got is not None
        return answer(got[0])

    def upload(self, pos: int, index: int, sub: int) -> bytes:
        """A whole upload, expedited or segmented (as SOEM's ecx_SDOread)."""
        mt, _, service, body = self.sdo(pos, struct.pack("<BHBI", 0x40, index, sub, 0))
        assert (mt, service) == (3, 3), body.hex()
        if body[0] & 0x02:
            return body[4 : 8 - (body[0] >> 2 & 3)]
        size, data, toggle = struct.unpack_from("<I", body, 4)[0], b"", 0
        while True:
            _, _, service, seg = self.sdo(pos, bytes([0x60 | toggle]) + bytes(7))
            assert service == 3 and seg[0] & 0xE0 == 0 and seg[0] & 0x10 == toggle
            data += seg[1 : 8 - (seg[0] >> 1 & 7)]
            toggle ^= 0x10
            if seg[0] & 1:
                assert len(data) == size
                return data

    def close(self) -> None:
        self.seg.close()


@pytest.fixture
def mbx(rig: Rig, maps):
    box = Mbx(rig, maps)
    yield box
    box.close()


def _od(rig: Rig, device: str):
    desc = rig.config.devices.descriptions()[device]
    return import_od(str(desc.path), node_id=desc.node_id)


def test_every_slave_answers_its_device_s_identity_and_name(mbx: Mbx, rig: Rig, maps) -> None:
    for pos, m in enumerate(maps):
        od = _od(rig, m.device)
        for sub in (1, 2, 3):
            got = mbx.upload(pos, 0x1018, sub)
            assert got == od[0x1018][sub].encode_raw(od[0x1018][sub].default)
        name = od[0x1008].default
        assert len(name) > 4  # a segmented upload
        assert mbx.upload(pos, 0x1008, 0).decode() == name


def test_realtime_the_twin_answers_within_the_same_frame(rig: Rig, maps) -> None:
    box = Mbx(rig, maps, realtime=True)
    try:
        od = _od(rig, "valve")
        assert box.upload(len(maps) - 1, 0x1008, 0).decode() == od[0x1008].default
    finally:
        box.close()


def test_an_answer_is_a_coe_sdo_response_of_length_10_with_a_running_counter(mbx: Mbx) -> None:
    raw_counters = []
    for _ in range(9):
        mt, counter, service, body = mbx.sdo(0, struct.pack("<BHBI", 0x40, 0x1018, 1, 0))
        assert (mt, service, len(body)) == (3, 3, 8) and body[0] == 0x43
        raw_counters.append(counter)
    assert raw_counters == [1, 2, 3, 4, 5, 6, 7, 1, 2]  # 1..7, 0 is reserved


def test_a_repeated_counter_is_dropped_until_the_mailbox_starts_again(mbx: Mbx) -> None:
    identity = struct.pack("<BHBI", 0x40, 0x1018, 1, 0)
    mbx.counter = 0
    assert mbx.sdo(0, identity)[2] == 3  # counter 1
    mbx.m.one(esc.FPWR, 0x1001, MBX_OUT, request(1, identity))  # counter 1 again: a repeat
    got = mbx.m.one(esc.FPRD, 0x1001, SM1_STATUS, b"\0")
    assert got is not None and got[0][0] & FULL == 0
    # a new master session: INIT, PRE-OP, and its first request has counter 1 again
    mbx.m.state(esc.INIT)
    mbx.m.state(esc.PREOP)
    mbx.counter = 0
    assert mbx.sdo(0, identity)[2] == 3


def test_an_expedited_and_a_normal_download_are_read_back(mbx: Mbx) -> None:
    valve = len(mbx.m.maps) - 1
    mt, _, service, body = mbx.sdo(valve, struct.pack("<BHBH2x", 0x2B, 0x1017, 0, 250))
    assert (mt, service, body[:4]) == (3, 3, struct.pack("<BHB", 0x60, 0x1017, 0))
    assert mbx.upload(valve, 0x1017, 0) == struct.pack("<H", 250)
    # normal download: size 2 in the initiate, the data after it (mailbox length 12)
    mt, _, service, body = mbx.sdo(valve, struct.pack("<BHBIH", 0x21, 0x1017, 0, 2, 321))
    assert (mt, service, body[0]) == (3, 3, 0x60)
    assert mbx.upload(valve, 0x1017, 0) == struct.pack("<H", 321)


def test_a_segmented_download_s_abort_from_the_twin_is_the_master_s(mbx: Mbx) -> None:
    text = b"a name much longer than one CAN segment"
    # SOEM: the whole text in the initiate (it fits the mailbox); 0x1008 is const
    init = struct.pack("<BHBI", 0x21, 0x1008, 0, len(text)) + text
    mt, _, service, body = mbx.sdo(0, init)
    assert (mt, service) == (3, 2)  # an abort travels as an SDO request
    assert body[0] == 0x80 and struct.unpack_from("<I", body, 4)[0] == 0x06010002
    # a normal download in CoE segments: the initiate announces 2 bytes and carries none,
    # the last segment carries them (length 10, 7 - 2 bytes unused: SOEM's layout)
    valve = len(mbx.m.maps) - 1
    assert mbx.sdo(valve, struct.pack("<BHBI", 0x21, 0x1017, 0, 2))[3][0] == 0x60
    mt, _, service, body = mbx.sdo(valve, bytes([0x01 | (7 - 2) << 1]) + b"\x2c\x01" + bytes(5))
    assert (mt, service, body[0]) == (3, 3, 0x20)  # download segment answer, toggle 0
    assert mbx.upload(valve, 0x1017, 0) == struct.pack("<H", 300)


def test_a_missing_object_aborts_0x06020000_and_complete_access_0x06010000(mbx: Mbx) -> None:
    mt, _, service, body = mbx.sdo(0, struct.pack("<BHBI", 0x40, 0x1234, 0, 0))
    assert (mt, service, body[0]) == (3, 2, 0x80)
    assert struct.unpack_from("<HBI", body, 1) == (0x1234, 0, 0x06020000)
    _, _, service, body = mbx.sdo(0, struct.pack("<BHBI", 0x50, 0x1018, 1, 0))
    assert (service, struct.unpack_from("<I", body, 4)[0]) == (2, 0x06010000)


def test_other_protocols_and_services_get_a_mailbox_error(mbx: Mbx) -> None:
    # a mailbox error: type 0, {type u16 = 1, detail u16} (ETG.1000.6 table 30)
    mt, _, _, detail = mbx.sdo(0, bytes(8), mtype=0x4)  # FoE
    assert (mt, detail[:2]) == (0, b"\x02\x00")  # protocol not supported
    mt, _, _, detail = mbx.sdo(0, bytes(8), service=8)  # CoE SDO information
    assert (mt, detail[:2]) == (0, b"\x04\x00")  # service not supported


def test_the_slave_s_own_objects_give_the_process_image_soem_reads(mbx: Mbx, maps) -> None:
    # ecx_readPDOmap: 0x1C00 (SM types), 0x1C12/0x1C13 assignment, each PDO's entries
    for pos, m in enumerate(maps):
        assert mbx.upload(pos, 0x1C00, 0) == b"\x04"
        assert [mbx.upload(pos, 0x1C00, k)[0] for k in (1, 2, 3, 4)] == [1, 2, 3, 4]
        bits = {}
        for sm in (2, 3):
            n = mbx.upload(pos, 0x1C10 + sm, 0)[0]
            total = 0
            for k in range(1, n + 1):
                (pdo,) = struct.unpack("<H", mbx.upload(pos, 0x1C10 + sm, k))
                for j in range(1, mbx.upload(pos, pdo, 0)[0] + 1):
                    total += mbx.upload(pos, pdo, j)[0]  # low byte: the bit length
            bits[sm] = total
        assert (bits[2], bits[3]) == (8 * m.output_size, 8 * m.input_size)
    _, _, service, body = mbx.sdo(0, struct.pack("<BHBI", 0x2F, 0x1C00, 1, 9))
    assert service == 2 and struct.unpack_from("<I", body, 4)[0] == 0x06010002


def test_sdo_does_not_disturb_the_process_data(rig: Rig, maps) -> None:
    """SDOs between cycles (PRE-OP and OP): the cycles' WKC is SOEM's expected one."""
    box = Mbx(rig, maps)
    try:
        box.upload(0, 0x1008, 0)
        for st in (esc.SAFEOP, esc.OP):
            box.m.state(st)
        wkcs = []
        for k in range(20):
            got = box.m.cycle(bytes(4))
            assert got is not None
            wkcs.append(got[1])
            assert box.upload(k % len(maps), 0x1018, 1)
        assert set(wkcs) == {box.m.expected_wkc}
        assert box.seg.counters()["sdo_exchanges"] > 20
    finally:
        box.close()


# --- pysoem against a spawned segment ------------------------------------------------------
@pytest.mark.realtime  # wall-clock frames: one such test at a time
def test_pysoem_sdo_read_and_write_on_every_slave(rig: Rig, capsys: pytest.CaptureFixture) -> None:
    got = in_netns("coe")
    with capsys.disabled():
        print(f"\nethercat CoE e2e RAN: {len(got['slaves'])} slaves, wkc {got['wkcs']}")
    assert rig.config.bus.slaves is not None
    devices = [s.device for s in rig.config.bus.slaves]
    assert [s["device"] for s in got["slaves"]] == devices
    for s in got["slaves"]:
        od = _od(rig, s["device"])
        want = [od[0x1018][k].default for k in (1, 2, 3)]
        assert s["identity"] == want
        assert s["name"] == od[0x1008].default
        assert s["written"] == [250, 250] and s["restored"] == od[0x1017].default
        assert s["missing"] == [0x1234, 0, 0x06020000]
        assert s["read_only"] == 0x06010002
    assert got["expected_wkc"] == 2 * 1 + 6 and got["op"] == esc.OP
    assert got["wkcs"] == [got["expected_wkc"]]
    assert got["op_sdo"] == [od_vendor(rig, d) for d in devices]


def od_vendor(rig: Rig, device: str) -> int:
    return _od(rig, device)[0x1018][1].default

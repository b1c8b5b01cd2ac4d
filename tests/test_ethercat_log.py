"""The EtherCAT link's traffic in the log (/ethercat/frames, issue 15): a Recorder driven with
synthetic exchanges, read back with the mcap library and its ROS 2 decoder (independent of
ours) and with logformat's decoder; exported to pcap and CSV and read back with readers of
their own (the pcap with the stdlib from the formats' specifications, and with scapy's
EtherCAT dissector where scapy is importable)."""

from __future__ import annotations

import csv
import json
import struct
from pathlib import Path

import can
import numpy as np
import pytest
from mcap.reader import make_reader

from ehs_bench import cli
from ehs_bench.core.errors import ConfigError
from ehs_bench.export import export, export_ethercat, iter_exchanges, link_of
from ehs_bench.logformat import (
    CDR_HEADER,
    TOPIC_ETHERCAT,
    decode_exchange,
    exchange_body,
    exchange_heads,
)
from ehs_bench.logread import LogError, read_log
from ehs_bench.recorder import CycleLayout, Recorder
from ehs_bench.replay import human, summarize

from .ethercat_helpers import FakeMaster
from .logutil import decoded, messages, summary_and_metadata

T0 = 1765500000.123456  # a realtime run's stamps (time.time())
EXPECTED = 3  # working counter of a frame all three slaves processed (two inputs, one LRW)
# the fields replay's summary needs, so a synthetic log replays
LAYOUT = CycleLayout(
    (
        ("reference", (("x", "number"),)),
        ("measurement", (("position_m", "number"),)),
        ("current", (("applied_ma", "number"), ("saturated", "boolean"))),
    )
)
META = {"run": {"controller": "pi_ff", "rig": "synthetic", "mode": "realtime", "rate_hz": "1000.0"}}
SENT = b"\x0f\x00\x34\x12"  # the valve's control word and set-point
INPUTS = bytes(range(1, 13))  # two sensors' inputs, 12 bytes

# (stamp, sent, received, wkc): one before the cycles (arming), then one a cycle
EXCHANGES = [
    (T0 - 0.0005, b"\x06\x00\x00\x00", INPUTS, EXPECTED),
    (T0, SENT, INPUTS, EXPECTED),
    (T0 + 0.001, SENT, bytes(range(20, 32)), EXPECTED),
    (T0 + 0.002, SENT, b"", -1),  # lost: nothing came back
    (T0 + 0.003, SENT, b"", 2),  # a slave left OP: a wrong working counter, no inputs taken
    (T0 + 0.004, b"\x00\x00\x00\x00", INPUTS, EXPECTED),
]


def _cycle(rec: Recorder, i: int, t: float) -> None:
    rec.cycle(round(t * 1e9), (t, i, 0.01, 0.0101, 5.0, False))
    rec.timing(round(t * 1e9), (t, i, 50.0, 3.0, 0, 0))


def _ethercat_log(path: Path, exchanges=EXCHANGES, **options) -> Path:
    """A log of these exchanges: the first before the cycles, then one a cycle."""
    rec = Recorder(path, LAYOUT, META, link="ethercat", **options)
    try:
        stamp, sent, got, wkc = exchanges[0]
        rec.exchange(stamp, sent, got, wkc, EXPECTED)
        for i, (stamp, sent, got, wkc) in enumerate(exchanges[1:]):
            rec.exchange(stamp, sent, got, wkc, EXPECTED)
            _cycle(rec, i, stamp - T0)
        n = len(exchanges) - 1
        data = {"status": "ok", "cycles": n}
        rec.event(round(stamp * 1e9), n * 1e-3, n - 1, "stop", "run ended: ok", data)
    finally:
        rec.close()
    assert not rec.failed, rec.failed
    return path


@pytest.fixture(scope="module")
def ecat_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return _ethercat_log(tmp_path_factory.mktemp("ecat") / "ecat.mcap")


# -- the topic ---------------------------------------------------------------------------
def test_the_exchanges_read_back_with_the_mcap_library_and_our_decoder(ecat_log: Path) -> None:
    summary, _ = summary_and_metadata(ecat_log)
    topics = {ch.topic for ch in summary.channels.values()}
    assert TOPIC_ETHERCAT in topics and "/can/frames" not in topics
    (ch,) = [ch for ch in summary.channels.values() if ch.topic == TOPIC_ETHERCAT]
    schema = summary.schemas[ch.schema_id]
    assert (ch.message_encoding, schema.encoding) == ("cdr", "ros2msg")
    want = [
        {"timestamp": t, "wkc": w, "expected_wkc": EXPECTED, "sent": list(s), "received": list(r)}
        for t, s, r, w in EXCHANGES
    ]
    assert decoded(ecat_log, TOPIC_ETHERCAT) == want  # mcap_ros2 reads our schema
    payloads = messages(ecat_log, TOPIC_ETHERCAT)
    assert [decode_exchange(p) for p in payloads] == [
        (t, w, EXPECTED, s, r) for t, s, r, w in EXCHANGES
    ]
    heads = exchange_heads(payloads)
    assert heads["timestamp"].tolist() == [e[0] for e in EXCHANGES]
    assert heads["wkc"].tolist() == [e[3] for e in EXCHANGES]
    assert (heads["expected_wkc"] == EXPECTED).all()
    # each message at its exchange's bus time
    with open(ecat_log, "rb") as f:
        times = [m.log_time for _, _, m in make_reader(f).iter_messages(topics=[TOPIC_ETHERCAT])]
    assert times == [int(e[0] * 1e9) for e in EXCHANGES]
    assert len(decoded(ecat_log, "/bench/cycle")) == len(EXCHANGES) - 1


def test_a_malformed_exchange_is_refused() -> None:
    good = CDR_HEADER + exchange_body(1.5, b"\x01\x02\x03", b"\x04\x05", 3, 3)
    assert decode_exchange(good) == (1.5, 3, 3, b"\x01\x02\x03", b"\x04\x05")
    for bad in (good[:-1], good + b"\0", b"\0\0\0\0" + good[4:], good[:12]):
        with pytest.raises(ValueError):
            decode_exchange(bad)


def test_frames_none_writes_no_ethercat_topic(tmp_path: Path) -> None:
    log = _ethercat_log(tmp_path / "none.mcap", frames="none")
    summary, _ = summary_and_metadata(log)
    topics = {ch.topic for ch in summary.channels.values()}
    assert TOPIC_ETHERCAT not in topics and "/can/frames" not in topics
    assert len(decoded(log, "/bench/cycle")) == len(EXCHANGES) - 1
    with pytest.raises(LogError, match=f"no frames on {TOPIC_ETHERCAT}"):
        list(iter_exchanges(log))


def test_a_can_recorder_takes_no_exchange_and_logs_no_ethercat_topic(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "can.mcap", LAYOUT, META)
    try:
        with pytest.raises(ValueError, match="CAN log"):
            rec.exchange(T0, SENT, INPUTS, EXPECTED, EXPECTED)
        rec.frame(can.Message(timestamp=T0, arbitration_id=0x80, data=b""), True)
        _cycle(rec, 0, 0.0)
    finally:
        rec.close()
    summary, _ = summary_and_metadata(tmp_path / "can.mcap")
    assert {ch.topic for ch in summary.channels.values()} == {
        "/can/frames",
        "/bench/cycle",
        "/bench/timing",
    }
    assert link_of(tmp_path / "can.mcap") == "can"
    with pytest.raises(ValueError, match="link"):
        Recorder(tmp_path / "x.mcap", LAYOUT, META, link="profinet")


def _around_trips(path: Path, link: str) -> list[float]:
    """300 cycles 1 ms apart, one exchange (EtherCAT) or one frame (CAN) in each, a trip
    in cycle 150, a 50 ms window, batches of 10 cycles: the stamps logged."""
    rec = Recorder(
        path,
        LAYOUT,
        META,
        link=link,
        frames="around_trips",
        frames_window_s=0.05,
        flush_every=10,
    )
    try:
        for i in range(300):
            t = T0 + i * 1e-3
            if link == "ethercat":
                rec.exchange(t, SENT, INPUTS, EXPECTED, EXPECTED)
            else:
                rec.frame(can.Message(timestamp=t, arbitration_id=0x181, data=INPUTS[:8]), False)
            _cycle(rec, i, t - T0)
            if i == 150:
                rec.event(round(t * 1e9), t - T0, i, "trip", "a rule fired")
    finally:
        rec.close()
    topic = TOPIC_ETHERCAT if link == "ethercat" else "/can/frames"
    return [d["timestamp"] for d in decoded(path, topic)]


def test_around_trips_keeps_the_window_before_and_after_a_trip(tmp_path: Path) -> None:
    stamps = _around_trips(tmp_path / "e.mcap", "ethercat")
    t_trip, window, batch = T0 + 0.150, 0.05, 0.010
    # the ring holds whole batches of 10 cycles: the window's start up to a batch earlier,
    # its end up to a batch later; every exchange in between, none outside
    assert t_trip - window - batch - 1e-9 <= stamps[0] <= t_trip - window + 1e-9
    assert t_trip + window - 1e-9 <= stamps[-1] <= t_trip + window + batch + 1e-9
    assert np.allclose(np.diff(stamps), 1e-3, rtol=0, atol=1e-6)  # stamps near 1.8e9 s
    # the same machinery as the CAN frames': the same cycles kept
    assert stamps == _around_trips(tmp_path / "c.mcap", "can")


# -- replay and the log reader ---------------------------------------------------------------
def test_replay_counts_the_exchanges(ecat_log: Path) -> None:
    log = read_log(ecat_log)
    assert log.exchanges == {"logged": 6, "lost": 1, "wrong_wkc": 1}
    s = summarize(log)
    assert s["ethercat"] == log.exchanges and s["n_cycles"] == len(EXCHANGES) - 1
    assert s["status"] == "ok" and s["timing"]["skipped_cycles"] == 0
    line = "  EtherCAT exchanges logged  6: 1 lost, 1 with a wrong working counter"
    assert line in human(s).splitlines()


def test_a_can_log_reads_as_before(tmp_path: Path) -> None:
    rec = Recorder(tmp_path / "can.mcap", LAYOUT, META)
    try:
        _cycle(rec, 0, 0.0)
    finally:
        rec.close()
    log = read_log(tmp_path / "can.mcap")
    assert log.exchanges is None and "ethercat" not in summarize(log)


# -- export: pcap ---------------------------------------------------------------------------
# from the specifications, not from ehs_bench.export: libpcap's file format, Ethernet II,
# and the EtherCAT frame of ETG.1000.4 (header: 11-bit length, type 4 bits at bit 12;
# datagram: cmd, idx, 32-bit address, 11-bit length + flags, IRQ, data, working counter)
PCAP_GLOBAL = struct.Struct("<IHHiIII")
PCAP_RECORD = struct.Struct("<IIII")


def _read_pcap(path: Path) -> list[tuple[float, bytes]]:
    raw = path.read_bytes()
    magic, major, minor, _, _, snaplen, linktype = PCAP_GLOBAL.unpack_from(raw)
    assert (magic, major, minor, linktype) == (0xA1B2C3D4, 2, 4, 1)  # us stamps, Ethernet
    out, pos = [], PCAP_GLOBAL.size
    while pos < len(raw):
        sec, usec, incl, orig = PCAP_RECORD.unpack_from(raw, pos)
        assert incl == orig <= snaplen and usec < 1_000_000
        pos += PCAP_RECORD.size
        out.append((sec + usec * 1e-6, raw[pos : pos + incl]))
        pos += incl
    assert pos == len(raw)
    return out


def _parse_ethercat(frame: bytes) -> dict:
    dst, src, ethertype = struct.unpack_from("!6s6sH", frame)
    (head,) = struct.unpack_from("<H", frame, 14)
    cmd, idx, address, len_flags, irq = struct.unpack_from("<BBIHH", frame, 16)
    n = len_flags & 0x7FF
    (wkc,) = struct.unpack_from("<H", frame, 26 + n)
    return {
        "dst": dst.hex(":"),
        "src": src.hex(":"),
        "ethertype": ethertype,
        "ecat_length": head & 0x7FF,
        "ecat_type": head >> 12,
        "cmd": cmd,
        "idx": idx,
        "address": address,
        "more": bool(len_flags & 0x8000),
        "irq": irq,
        "data": frame[26 : 26 + n],
        "wkc": wkc,
        "size": len(frame),
        "padding": frame[28 + n :],
    }


def test_pcap_holds_the_frames_the_master_sent_and_got(ecat_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "ecat.pcap"
    result = export_ethercat(ecat_log, "pcap", out)
    assert (result.exchanges, result.lost, result.wrong_wkc) == (6, 1, 1)
    packets = _read_pcap(out)
    assert result.packets == len(packets) == 2 * len(EXCHANGES) - 1  # no reply to the lost one
    it = iter(packets)
    for stamp, sent, got, wkc in EXCHANGES:
        image = len(sent) + len(INPUTS)  # outputs, then inputs, one LRW over both
        replies = [False] if wkc < 0 else [False, True]
        for reply in replies:
            t, frame = next(it)
            assert t == pytest.approx(stamp, abs=0.5e-6)
            f = _parse_ethercat(frame)
            assert f["dst"] == "ff:ff:ff:ff:ff:ff" and f["ethertype"] == 0x88A4
            assert f["src"] == ("03:01:01:01:01:01" if reply else "01:01:01:01:01:01")
            assert (f["ecat_type"], f["ecat_length"]) == (1, 10 + image + 2)
            assert (f["cmd"], f["idx"], f["address"], f["more"], f["irq"]) == (0x0C, 0, 0, False, 0)
            inputs = (got or bytes(len(INPUTS))) if reply else bytes(len(INPUTS))
            assert f["data"] == sent + inputs
            assert f["wkc"] == (wkc if reply else 0)
            assert f["size"] == max(60, 14 + 2 + 10 + image + 2)
            assert f["padding"] == bytes(len(f["padding"]))
    assert next(it, None) is None


def test_pcap_reads_with_scapys_ethercat_dissector(ecat_log: Path, tmp_path: Path) -> None:
    """scapy (a test-only reader, not a dependency: skipped without it) dissects every frame
    as EtherCAT and builds the same bytes from the same fields."""
    pytest.importorskip("scapy", reason="scapy is not installed (a test-only reader)")
    from scapy.contrib.ethercat import EtherCat, EtherCatLRW
    from scapy.layers.l2 import Ether
    from scapy.utils import rdpcap

    out = tmp_path / "ecat.pcap"
    export_ethercat(ecat_log, "pcap", out)
    pkts = list(rdpcap(str(out)))
    expected = []
    for stamp, sent, got, wkc in EXCHANGES:
        expected.append((stamp, "01:01:01:01:01:01", sent + bytes(len(INPUTS)), 0))
        if wkc >= 0:
            expected.append((stamp, "03:01:01:01:01:01", sent + (got or bytes(len(INPUTS))), wkc))
    assert len(pkts) == len(expected)
    for p, (stamp, src, data, wkc) in zip(pkts, expected, strict=True):
        assert p.haslayer(EtherCat) and p.haslayer(EtherCatLRW)
        lrw = p[EtherCatLRW]
        assert (p[Ether].src, p[Ether].dst, p[EtherCat].type) == (src, "ff:ff:ff:ff:ff:ff", 1)
        assert (lrw.idx, lrw.adr, lrw.len, bytes(lrw.data), lrw.wkc) == (0, 0, len(data), data, wkc)
        assert float(p.time) == pytest.approx(stamp, abs=0.5e-6)
        built = (
            Ether(dst="ff:ff:ff:ff:ff:ff", src=src)
            / EtherCat(type=1)
            / EtherCatLRW(idx=0, adr=0, data=list(data), wkc=wkc)
        )
        assert bytes(p) == bytes(built)


# -- export: CSV, the CLI and its refusals --------------------------------------------------
def test_csv_has_a_row_per_exchange(ecat_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "ecat.csv"
    export_ethercat(ecat_log, "csv", out)
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == ["t", "wkc", "expected", "sent", "received"]
    assert [
        (float(r["t"]), int(r["wkc"]), int(r["expected"]), r["sent"], r["received"]) for r in rows
    ] == [(t, w, EXPECTED, s.hex(), r.hex()) for t, s, r, w in EXCHANGES]


def _cli(capsys: pytest.CaptureFixture[str], *args: object) -> tuple[int, str, str]:
    code = cli.main([str(a) for a in args])
    out, err = capsys.readouterr()
    return code, out, err


def test_the_cli_exports_by_suffix_and_refuses_a_format_of_the_other_link(
    ecat_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, out, err = _cli(capsys, "export", ecat_log, tmp_path / "a.pcap")
    assert code == cli.EXIT_OK, err
    assert out.startswith("wrote 6 exchanges (1 lost, 1 with a wrong working counter)")
    assert "as 11 frames" in out
    code, out, err = _cli(capsys, "export", ecat_log, tmp_path / "a.csv")
    assert code == cli.EXIT_OK and (tmp_path / "a.csv").read_text().startswith("t,wkc,")
    for args, words in (
        (["--format", "asc", tmp_path / "x.asc"], ("--format asc", "EtherCAT", "pcap or csv")),
        ([tmp_path / "x.blf"], ("--format blf", "EtherCAT")),
        ([tmp_path / "x.csv", "--dbc", tmp_path / "r.dbc"], ("--dbc", "no CAN frames")),
        ([tmp_path / "x.txt"], ("--format", "x.txt", "no known suffix")),
    ):
        code, out, err = _cli(capsys, "export", ecat_log, *args)
        assert code == cli.EXIT_CONFIG and out == "" and len(err.splitlines()) == 1, err
        assert all(w in err for w in words), err
    # pcap of a CAN log
    can_log = tmp_path / "can.mcap"
    rec = Recorder(can_log, LAYOUT, META)
    rec.frame(can.Message(timestamp=T0, arbitration_id=0x80, data=b""), True)
    rec.close()
    code, out, err = _cli(capsys, "export", can_log, tmp_path / "y.pcap")
    assert code == cli.EXIT_CONFIG and out == "" and len(err.splitlines()) == 1
    assert "--format pcap" in err and str(can_log) in err and "CAN" in err
    with pytest.raises(ConfigError, match="EtherCAT"):
        export(ecat_log, "csv", tmp_path / "z.csv")
    code, out, err = _cli(capsys, "replay", ecat_log, "--to-bus", "virtual:elog")
    assert code == cli.EXIT_CONFIG and len(err.splitlines()) == 1
    assert "EtherCAT run: no CAN frames" in err
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(("x.", "y.", "z.", "."))]


def test_an_ethercat_log_without_exchanges_is_still_ethercat(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """log.frames none: no /ethercat/frames channel; the rig's bus.interface says EtherCAT."""
    meta = {**META, "config": {"rig": json.dumps({"bus": {"interface": "ethercat"}})}}
    path = tmp_path / "none.mcap"
    rec = Recorder(path, LAYOUT, meta, link="ethercat", frames="none")
    rec.exchange(T0, SENT, INPUTS, EXPECTED, EXPECTED)
    _cycle(rec, 0, 0.0)
    rec.close()
    assert link_of(path) == "ethercat"
    code, out, err = _cli(capsys, "export", path, tmp_path / "n.pcap")
    assert code == cli.EXIT_CONFIG and "was the run's log.frames none" in err


# -- the drivers' side: EthercatRigDrivers' `exchanged` is Recorder.exchange -------------------
def test_the_drivers_exchanges_land_in_the_log_and_the_pcap(tmp_path: Path) -> None:
    from drivers.ethercat import EthercatRigDrivers, map_slaves
    from drivers.protocol import CW_DISABLED, NmtCommand
    from ehs_bench.config import load_rig

    rig = load_rig(Path(__file__).resolve().parents[1] / "configs/rigs/ethercat_rig_a.yaml")
    maps = map_slaves(rig.config.bus.slaves, rig.config.devices, rig.path.parent)
    n_in = sum(m.input_size for m in maps)
    master = FakeMaster(
        maps, [6, 8, 8, -1, 5], rig.config.devices
    )  # arming (SAFE-OP: inputs only), four cycles
    assert master.expected_wkc == 8  # six slaves with inputs, one with outputs
    path = tmp_path / "drv.mcap"
    rec = Recorder(path, LAYOUT, META, link="ethercat")
    try:
        drv = EthercatRigDrivers(master, rig.config.devices, maps, "veth0", exchanged=rec.exchange)
        assert drv.bring_up() == ""
        drv.nmt(int(NmtCommand.START))  # outputs valid before OP: one exchange of its own
        for i in range(4):
            t = T0 + i * 1e-3
            drv.begin_cycle(t)
            drv.drain()
            drv.end_cycle()
            drv.write(1.0 + i, int(CW_DISABLED), t)
            _cycle(rec, i, t - T0)
    finally:
        rec.close()
    got = [decode_exchange(p) for p in messages(path, TOPIC_ETHERCAT)]
    assert [g[1] for g in got] == [6, 8, 8, -1, 5]
    assert [g[2] for g in got] == [6, 8, 8, 8, 8]  # arming: the count SAFE-OP expects
    assert [g[3] for g in got] == master.sent  # the valve's outputs as sent
    # a cycle's full count: the inputs of every slave in segment order (the k-th exchange's
    # bytes); the arming exchange's are not taken; lost or wrong: none
    assert [g[4] for g in got] == [b""] + [bytes([k]) * n_in for k in (2, 3)] + [b"", b""]
    out = tmp_path / "drv.pcap"
    export_ethercat(path, "pcap", out)
    frames = [_parse_ethercat(f) for _, f in _read_pcap(out)]
    assert len(frames) == 2 * len(got) - 1
    assert {f["ecat_length"] - 12 for f in frames} == {len(master.sent[0]) + n_in}

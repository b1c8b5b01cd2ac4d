"""ehs_bench.logread on small files the mcap library writes: the indexed and the stream read
agree with each other and with the library's own message iterator, whatever the compression
and indexes; what each hand-written part decides (damage, positions, metadata when
salvaging) on files made to hit it."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import CompressionType, IndexType, Writer

from ehs_bench.logread import MAGIC, LogError, read_log
from ehs_bench.recorder import TOPIC_CYCLE, TOPIC_EVENTS, TOPIC_FRAMES, TOPIC_TIMING

from .logutil import decoded

N = 600  # cycles: a few dozen chunks of 4 KiB


def _write(
    path: Path,
    *,
    compression: CompressionType = CompressionType.ZSTD,
    index_types: IndexType = IndexType.ALL,
    encoding: str = "json",
) -> Path:
    """An ehs-bench-shaped log: cycles with a group, timings, frames between them, a start
    and a stop event, `run` metadata first and `summary` metadata last."""
    with open(path, "wb") as f:
        w = Writer(f, chunk_size=4096, compression=compression, index_types=index_types)
        w.start(profile="", library="test")
        sid = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
        ch = {t: w.register_channel(t, "json", sid) for t in (TOPIC_FRAMES, TOPIC_TIMING)}
        ch[TOPIC_CYCLE] = w.register_channel(TOPIC_CYCLE, encoding, sid)
        ch[TOPIC_EVENTS] = w.register_channel(TOPIC_EVENTS, "json", sid)
        w.add_metadata("run", {"rate_hz": "1000.0"})

        def add(topic: str, i: int, msg: dict) -> None:
            w.add_message(ch[topic], i, json.dumps(msg).encode(), i)

        add(TOPIC_EVENTS, 0, {"kind": "start", "t": 0.0})
        for i in range(N):
            t = i * 1e-3
            for k in range(3):
                add(TOPIC_FRAMES, i, {"id": k, "data": "00" * 8})
            add(TOPIC_CYCLE, i, {"t": t, "cycle": i, "g": {"a": np.sin(i), "b": i % 7}})
            add(TOPIC_TIMING, i, {"t": t, "cycle": i, "compute_us": 100.0 + i % 13})
        add(TOPIC_EVENTS, N, {"kind": "stop", "t": N * 1e-3})
        w.add_metadata("summary", {"json": "{}"})
        w.finish()
    return path


def _records(data: bytes) -> list[tuple[int, int, int]]:
    """(opcode, start, end) of the records up to and with the data-end record."""
    out, pos = [], len(MAGIC)
    while pos + 9 <= len(data):
        op, n = struct.unpack_from("<BQ", data, pos)
        out.append((op, pos, pos + 9 + n))
        if op == 0x0F:
            break
        pos += 9 + n
    return out


def _data_whole(data: bytes) -> bytes:
    """The file up to and with its data-end record: no summary section."""
    return data[: _records(data)[-1][2]]


def _same(a, b) -> None:
    assert set(a.cycles) == set(b.cycles) and set(a.timing) == set(b.timing)
    for k in a.cycles:
        assert a.cycles[k].dtype == b.cycles[k].dtype and np.array_equal(a.cycles[k], b.cycles[k])
    for k in a.timing:
        assert np.array_equal(a.timing[k], b.timing[k])
    assert a.events == b.events and a.metadata == b.metadata


@pytest.mark.parametrize(
    "compression", [CompressionType.ZSTD, CompressionType.LZ4, CompressionType.NONE]
)
@pytest.mark.parametrize("index_types", [IndexType.ALL, IndexType.ALL & ~IndexType.MESSAGE])
def test_indexed_and_stream_reads_agree_with_the_library(tmp_path, compression, index_types):
    """Without message indexes every chunk goes through the library's record walk."""
    path = _write(tmp_path / "a.mcap", compression=compression, index_types=index_types)
    log = read_log(path)
    assert log.integrity.complete and log.integrity.note == "" and log.integrity.chunks > 10
    cycles = decoded(path, TOPIC_CYCLE)
    assert len(log.cycles["cycle"]) == N and log.cycles["g.b"].dtype == np.int64
    assert np.array_equal(log.cycles["g.a"], [c["g"]["a"] for c in cycles])
    assert np.array_equal(
        log.timing["compute_us"], [c["compute_us"] for c in decoded(path, TOPIC_TIMING)]
    )
    assert [e["kind"] for e in log.events] == ["start", "stop"]
    assert set(log.metadata) == {"run", "summary"}
    bare = tmp_path / "bare.mcap"
    bare.write_bytes(_data_whole(path.read_bytes()))
    streamed = read_log(bare)
    _same(log, streamed)
    assert not streamed.integrity.complete and not streamed.integrity.summary_section
    assert "the data section is whole" in streamed.integrity.note
    assert streamed.integrity.chunks == log.integrity.chunks


def test_a_time_range_and_signals_read_the_same_either_way(tmp_path):
    path = _write(tmp_path / "a.mcap")
    bare = tmp_path / "bare.mcap"
    bare.write_bytes(_data_whole(path.read_bytes()))
    part, streamed = (read_log(p, (0.1, 0.2), signals=["g"]) for p in (path, bare))
    _same(part, streamed)
    assert set(part.cycles) == {"t", "g.a", "g.b"}
    assert np.array_equal(part.cycles["t"], np.arange(100, 201) * 1e-3)


def test_a_salvaged_finished_log_keeps_the_metadata_before_the_damage(tmp_path):
    """The indexed read knows all metadata from the summary; salvaging, it keeps only what
    precedes the damage, as a read in file order (the stream read) does."""
    path = _write(tmp_path / "a.mcap")
    data = bytearray(path.read_bytes())
    chunks = [(p, e) for op, p, e in _records(bytes(data)) if op == 6]
    p, e = chunks[3]
    data[e - 40 : e - 8] = bytes(32)  # inside the fourth chunk's compressed data
    path.write_bytes(bytes(data))
    with pytest.raises(LogError) as err:
        read_log(path)
    msg = str(err.value)
    assert msg.startswith(f"{path}: the chunk at byte {p} ")
    assert "the 3 complete chunks before it" in msg and "--salvage" in msg
    log = read_log(path, salvage=True)
    assert set(log.metadata) == {"run"} and log.integrity.summary_section
    assert log.integrity.chunks == 3 and log.integrity.skipped_bytes == len(data) - p
    assert "the summary section was there but the data section is incomplete" in (
        log.integrity.note
    )
    bare = tmp_path / "bare.mcap"
    bare.write_bytes(_data_whole(bytes(data)))
    streamed = read_log(bare, salvage=True)
    _same(log, streamed)


def test_a_record_of_an_unknown_opcode_is_skipped_and_positions_stay_true(tmp_path):
    """The library skips it unseen; the positions the reader reports count it."""
    data = _data_whole(_write(tmp_path / "a.mcap").read_bytes())
    chunks = [p for op, p, _ in _records(data) if op == 6]
    at = chunks[2]
    odd = struct.pack("<BQ", 0x80, 5) + b"extra"
    data = data[:at] + odd + data[at:]
    whole = tmp_path / "odd.mcap"
    whole.write_bytes(data)
    assert len(read_log(whole).cycles["cycle"]) == N
    cut_at = chunks[4] + len(odd)  # the fifth chunk, moved by the odd record
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: cut_at + 100])
    with pytest.raises(LogError, match=rf"inside a chunk at byte {cut_at} \(91 of its"):
        read_log(cut)
    bad = bytearray(data)
    moved = at + len(odd)  # the third chunk: right after the odd record
    bad[moved + 60 : moved + 80] = bytes(20)
    bad_path = tmp_path / "bad.mcap"
    bad_path.write_bytes(bytes(bad))
    with pytest.raises(LogError, match=rf"the chunk at byte {moved} "):
        read_log(bad_path)


def test_an_unknown_compression_and_a_foreign_encoding_are_one_line(tmp_path):
    path = _write(tmp_path / "a.mcap", compression=CompressionType.LZ4)
    data = path.read_bytes()
    assert data.count(b"\x03\x00\x00\x00lz4") > 0
    odd = tmp_path / "odd.mcap"
    odd.write_bytes(data.replace(b"\x03\x00\x00\x00lz4", b"\x03\x00\x00\x00lzx"))
    with pytest.raises(LogError, match=rf"^{odd}: chunk compression 'lzx' is not supported$"):
        read_log(odd)
    cbor = _write(tmp_path / "cbor.mcap", encoding="cbor")
    bare = tmp_path / "bare.mcap"
    bare.write_bytes(_data_whole(cbor.read_bytes()))
    for p in (cbor, bare):  # the summary's channel, and the one in the first chunk
        with pytest.raises(
            LogError, match=rf"^{p}: /bench/cycle is 'cbor' .*not an ehs-bench log$"
        ):
            read_log(p)


def test_a_wrong_message_index_is_damage_naming_the_chunk(tmp_path):
    path = _write(tmp_path / "a.mcap")
    data = bytearray(path.read_bytes())
    recs = _records(bytes(data))
    chunk = next(p for op, p, _ in recs if op == 6)
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    cid = next(c for c, ch in summary.channels.items() if ch.topic == TOPIC_CYCLE)
    first = min(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    index_at = first.message_index_offsets[cid]
    data[index_at + 9 + 6 + 8 : index_at + 9 + 6 + 16] = struct.pack("<Q", 3)  # a bad offset
    path.write_bytes(bytes(data))
    with pytest.raises(LogError, match=rf"the message index of the chunk at byte {chunk} is wrong"):
        read_log(path)

"""The two ways through a log file, both on the mcap library, and what it cannot tell.

`read_indexed`: a finished file. The library's summary (`SeekingReader.get_summary`) lists
the channels, the chunks and, per chunk, where each channel's message index is; its
metadata indexes give the metadata (`iter_metadata`); each chunk is read (`Chunk.read`) and
decompressed (`get_chunk_data_stream`, CRC checked) by the library.

`read_stream`: a file without a summary (a writer that never finished it). The library's
`StreamReader` walks the records in order; a chunk's message index records follow it.

Ours, with the reason:

- Picking the wanted messages out of a decompressed chunk by its message index
  (`Sink.chunk`, numpy over the offsets): the library's only way to a chunk's messages
  (`breakup_chunk`, under `iter_messages`) makes a `Message` of every record in it, /can/frames
  (8 a cycle) too: 14 s against 1 s for a 2-minute quickstart log. The library still does it
  for a chunk that declares channels (the first) or has no index.
- Reading a finished chunk's message index entries with numpy (`_index_offsets`): the
  library's `MessageIndex.read` unpacks them one at a time (0.75 s against 0.01 s for that
  log, 8 % of the whole read). The stream reader parses every chunk's index that way, the
  /can/frames ones too, and offers no other: 2.8 s of records for that log without its
  summary, against 0.05 s for the hand-written walk this module replaced.
- Saying where and why a file without a summary ends (`_ending`): the library raises
  `EndOfFile`, `RecordLengthLimitExceeded` or `struct.error` with no position, so it cannot
  tell a writer that stopped in its open chunk or between two records from a copy cut
  inside a record, nor read on to what precedes damage (`--salvage`).
"""

from __future__ import annotations

import json
import os
import struct
from collections.abc import Collection, Iterable
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.exceptions import McapError, UnsupportedCompressionError
from mcap.reader import SeekingReader
from mcap.records import (
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Message,
    MessageIndex,
    Metadata,
    Schema,
)
from mcap.stream_reader import (
    CRCValidationError,
    StreamReader,
    breakup_chunk,
    get_chunk_data_stream,
)
from mcap.summary import Summary

from ehs_bench.logformat import (
    CDR_HEADER,
    ETHERCAT_SCHEMA_NAME,
    EVENT_SCHEMA_NAME,
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    TOPIC_CYCLE,
    TOPIC_ETHERCAT,
    TOPIC_EVENTS,
    TOPIC_TIMING,
    FixedLayout,
    SchemaError,
    decode_event,
    exchange_heads,
)
from ehs_bench.logread.runlog import LogError
from ehs_bench.logread.table import Table

MAGIC = b"\x89MCAP0\r\n"
# record opcodes (MCAP specification), for a record the library could not read
_HEADER, _CHUNK, _MESSAGE, _MESSAGE_INDEX, _DATA_END = 1, 6, 5, 7, 0x0F
_KNOWN_OPS = frozenset(range(1, 0x10))
_OP_NAMES = {
    1: "header",
    3: "schema",
    4: "channel",
    _MESSAGE: "message",
    _CHUNK: "chunk",
    _MESSAGE_INDEX: "message index",
    0x0C: "metadata",
}
_OPCODE: dict[type[McapRecord], int] = {
    Header: 1,
    Schema: 3,
    Channel: 4,
    Message: _MESSAGE,
    Chunk: _CHUNK,
    MessageIndex: _MESSAGE_INDEX,
    Metadata: 0x0C,
}
_UNFINISHED = (1 << 64) - 1  # the length a streaming writer leaves in a chunk it never closed
_MESSAGE_HEAD = 22  # channel id u16, sequence u32, log time u64, publish time u64
# /ethercat/frames: only its working counters are read (counted), never its images
_WANTED = (TOPIC_CYCLE, TOPIC_TIMING, TOPIC_EVENTS, TOPIC_ETHERCAT)
_COMPRESSIONS = ("", "zstd", "lz4")
_U8 = struct.Struct("<BQ")
_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, length, channel id, length of the entries
# what the library raises on a record it cannot read (struct.error: a short read of a field;
# OverflowError: a read of the length an open chunk's data still holds, _UNFINISHED, which
# the library hands to read() as it is)
_UNREADABLE = (McapError, struct.error, UnicodeDecodeError, IndexError, KeyError, OverflowError)

Payload = bytes | memoryview


class Damaged(Exception):
    """Raised inside a read; becomes a LogError (or, salvaging, the end of the read)."""


def op_name(op: int) -> str:
    return _OP_NAMES.get(op, "record")


class Sink:
    """What the reads fill: the tables, events, metadata and the channels' topics; how far
    the file has been read (whole records) and how many chunks."""

    def __init__(
        self,
        path: Path,
        counts: dict[str, int],
        t_range: tuple[float, float] | None,
        signals: Collection[str] | None,
    ) -> None:
        self.path, self.t_range = path, t_range
        exact = t_range is None
        self.tables = {
            TOPIC_CYCLE: Table(counts.get(TOPIC_CYCLE) if exact else None, signals),
            TOPIC_TIMING: Table(counts.get(TOPIC_TIMING) if exact else None, None),
        }
        self.events: list[dict[str, Any]] = []
        # an EtherCAT log: its exchanges counted (logged, lost, wrong_wkc); None: no such topic
        self.exchanges: dict[str, int] | None = None
        self.metadata: dict[str, dict[str, str]] = {}
        self.topics: dict[int, str] = {}  # channel id -> topic
        self.schemas: dict[int, Schema] = {}
        self.fixed: dict[str, FixedLayout] = {}  # CDR topics of a fixed layout
        self.cdr_events = False
        self.chunks = 0
        self.read_to = len(MAGIC)  # the file is read up to here (complete records)
        self.last_op = _HEADER  # the last whole record read (its opcode)

    def schema(self, sc: Schema) -> None:
        self.schemas[sc.id] = sc

    def channel(self, ch: Channel) -> None:
        """A channel; the wanted topics are JSON (the logs written before CDR: still read)
        or CDR with our ros2msg schemas, the cycle's and timing's as fixed layouts."""
        self.topics[ch.id] = ch.topic
        if ch.topic not in _WANTED:
            return
        enc = ch.message_encoding
        sc = self.schemas.get(ch.schema_id)
        if ch.topic == TOPIC_ETHERCAT:
            if enc != MESSAGE_ENCODING or sc is None or sc.name != ETHERCAT_SCHEMA_NAME:
                raise LogError(
                    f"{self.path}: {ch.topic} is {enc!r} with schema "
                    f"{sc.name if sc is not None else 'none'!r}, not an EtherCAT exchange"
                )
            self.exchanges = self.exchanges or {"logged": 0, "lost": 0, "wrong_wkc": 0}
            return
        if enc == "json":
            return
        if enc != MESSAGE_ENCODING or sc is None or sc.encoding != SCHEMA_ENCODING:
            raise LogError(
                f"{self.path}: {ch.topic} is {enc!r} "
                f"({sc.encoding if sc is not None else 'no'} schema), not the bench's CDR "
                "with a ros2msg schema, nor JSON: not an ehs-bench log"
            )
        if ch.topic == TOPIC_EVENTS:
            if sc.name != EVENT_SCHEMA_NAME:
                raise LogError(f"{self.path}: {ch.topic} has schema {sc.name!r}, not an event")
            self.cdr_events = True
            return
        try:
            layout = FixedLayout.from_schema(sc.name, sc.data.decode())
            if [n for n, _ in layout.top[:2]] != ["t", "cycle"]:
                raise SchemaError("it does not start with t and cycle")
            layout.dtype  # noqa: B018 - compiled here, so a bad one is refused here
            self.fixed[ch.topic] = layout
        except (SchemaError, ValueError, UnicodeDecodeError) as exc:
            raise LogError(
                f"{self.path}: {ch.topic}: its schema is not a fixed layout ({exc})"
            ) from None

    def chunk(self, raw: bytes, indexes: dict[int, np.ndarray] | None, pos: int) -> None:
        """The wanted messages of one decompressed chunk: through its message index (the
        message offsets per channel id, of known channels) or, None, the library's walk over
        its records (channel records too). A fixed layout's messages come out as one numpy
        record array (one fancy-index over the chunk's bytes)."""
        payloads: dict[str, list[Payload]] = {t: [] for t in _WANTED}
        blocks: dict[str, np.ndarray] = {}
        if indexes is not None:
            mv, u8 = memoryview(raw), np.frombuffer(raw, np.uint8)
            for cid, offs in indexes.items():
                topic = self.topics[cid]
                if topic in payloads and len(offs):
                    layout = self.fixed.get(topic)
                    if layout is not None:
                        blocks[topic] = _records(u8, np.sort(offs), layout, pos)
                    else:
                        payloads[topic] += _slices(raw, mv, u8, np.sort(offs), pos)
        else:
            plain = Chunk(
                compression="",
                data=raw,
                message_end_time=0,
                message_start_time=0,
                uncompressed_crc=0,
                uncompressed_size=len(raw),
            )
            try:
                self.records(breakup_chunk(plain), payloads)
            except _UNREADABLE:
                raise Damaged(f"the chunk at byte {pos} ends inside a record") from None
        self.add(payloads, blocks, pos)
        self.chunks += 1

    def add(
        self, payloads: dict[str, list[Payload]], blocks: dict[str, np.ndarray], pos: int
    ) -> None:
        """Decoded messages into the events, the tables and the exchange counts."""
        for data in payloads[TOPIC_EVENTS]:
            self.events.append(self.event(data, pos))
        if payloads[TOPIC_ETHERCAT] and self.exchanges is not None:
            try:
                heads = exchange_heads(payloads[TOPIC_ETHERCAT])
            except ValueError as exc:
                raise Damaged(
                    f"an exchange in the chunk at byte {pos} is malformed ({exc})"
                ) from None
            wkc = heads["wkc"]
            self.exchanges["logged"] += len(heads)
            self.exchanges["lost"] += int(np.count_nonzero(wkc < 0))
            self.exchanges["wrong_wkc"] += int(
                np.count_nonzero((wkc >= 0) & (wkc != heads["expected_wkc"]))
            )
        for topic in (TOPIC_CYCLE, TOPIC_TIMING):
            msgs = payloads[topic]
            layout = self.fixed.get(topic)
            if layout is not None:
                block = blocks.get(topic)
                if block is None and msgs:
                    block = _joined(msgs, layout, pos)
                if block is not None and len(block):
                    self.tables[topic].add_records(block, self.t_range)
                continue
            if msgs and self.t_range is not None:
                t0, t1 = self.t_range
                first, last = self.decode([msgs[0], msgs[-1]], pos)
                if last.get("t", t0) < t0 or first.get("t", t1) > t1:
                    continue  # t rises through a chunk: nothing of it is in range
            if msgs:
                self.tables[topic].add(self.decode(msgs, pos), self.t_range)

    def records(self, records: Iterable[McapRecord], payloads: dict[str, list[Payload]]) -> None:
        for r in records:
            if isinstance(r, Message):
                topic = self.topics.get(r.channel_id)
                if topic in payloads:
                    payloads[topic].append(r.data)
            elif isinstance(r, Schema):
                self.schema(r)
            elif isinstance(r, Channel):
                self.channel(r)

    def loose(self, msg: Message, pos: int) -> None:
        """A message record outside any chunk (our writer never writes one)."""
        topic = self.topics.get(msg.channel_id)
        if topic in _WANTED:
            payloads: dict[str, list[Payload]] = {t: [] for t in _WANTED}
            payloads[topic].append(msg.data)
            self.add(payloads, {}, pos)

    def event(self, data: Payload, pos: int) -> dict[str, Any]:
        if not self.cdr_events:
            return self.decode([data], pos)[0]
        try:
            return decode_event(data)
        except (ValueError, struct.error, UnicodeDecodeError) as exc:
            raise Damaged(f"an event in the chunk at byte {pos} is malformed ({exc})") from None

    def decode(self, msgs: list[Payload], pos: int) -> list[dict[str, Any]]:
        """JSON messages (a log written before CDR)."""
        try:
            return json.loads(b"[" + b",".join(msgs) + b"]")
        except ValueError as exc:
            raise Damaged(f"a message in the chunk at byte {pos} is not JSON ({exc})") from None


def _windows(u8: np.ndarray, width: int) -> np.ndarray:
    """Every `width`-byte window of a chunk, as rows of a read-only view (no copy): indexing
    it with offsets gathers their records in one call."""
    n = len(u8) - width + 1
    return np.lib.stride_tricks.as_strided(u8, (max(n, 0), width), (1, 1), writeable=False)


def _records(u8: np.ndarray, offs: np.ndarray, layout: FixedLayout, pos: int) -> np.ndarray:
    """The fixed-layout messages at `offs` (sorted) of a decompressed chunk, as records."""
    size = layout.size
    head = 9 + _MESSAGE_HEAD
    if offs[-1] + head + size > len(u8) or np.any(u8[offs] != _MESSAGE):
        raise Damaged(f"the message index of the chunk at byte {pos} is wrong")
    lens = _windows(u8, 9)[offs][:, 1:].copy().view("<u8").ravel()
    if np.any(lens != _MESSAGE_HEAD + size):
        raise Damaged(f"a {layout.name} message in the chunk at byte {pos} is not {size} bytes")
    return _viewed(_windows(u8, size)[offs + head], layout, pos)


def _joined(msgs: list[Payload], layout: FixedLayout, pos: int) -> np.ndarray:
    """Fixed-layout payloads (the library's walk) as records."""
    if any(len(m) != layout.size for m in msgs):
        raise Damaged(
            f"a {layout.name} message in the chunk at byte {pos} is not {layout.size} bytes"
        )
    rows = np.frombuffer(b"".join(msgs), np.uint8).reshape(len(msgs), layout.size)
    return _viewed(rows, layout, pos)


_CDR_HEADER_U8 = np.frombuffer(CDR_HEADER, np.uint8)


def _viewed(rows: np.ndarray, layout: FixedLayout, pos: int) -> np.ndarray:
    """Whole payloads, a row each, as the layout's records; Damaged if one is not CDR."""
    if np.any(rows[:, :4] != _CDR_HEADER_U8):
        raise Damaged(f"a {layout.name} message in the chunk at byte {pos} is not CDR")
    return rows.view(layout.dtype).ravel()


def _slices(
    raw: bytes, mv: memoryview, u8: np.ndarray, offs: np.ndarray, pos: int
) -> list[Payload]:
    """The payloads of the message records at `offs` (sorted) in a decompressed chunk."""
    if offs[-1] + 9 + _MESSAGE_HEAD > len(raw) or np.any(u8[offs] != _MESSAGE):
        raise Damaged(f"the message index of the chunk at byte {pos} is wrong")
    lens = u8[offs[:, None] + np.arange(1, 9)].copy().view("<u8").ravel()
    starts = offs + 9 + _MESSAGE_HEAD
    ends = offs + 9 + lens.astype(np.int64)
    if ends[-1] > len(raw) or np.any(ends < starts):
        raise Damaged(f"the message index of the chunk at byte {pos} is wrong")
    return [mv[s:e] for s, e in zip(starts.tolist(), ends.tolist(), strict=True)]


def decompress(path: Path, chunk: Chunk, pos: int) -> bytes:
    """The chunk's records, decompressed and CRC-checked by the library."""
    if chunk.compression not in _COMPRESSIONS:
        raise LogError(f"{path}: chunk compression {chunk.compression!r} is not supported")
    try:
        stream, n = get_chunk_data_stream(chunk, validate_crc=True)
        raw = stream.read(n)
    except UnsupportedCompressionError:
        raise LogError(
            f"{path}: chunk compression {chunk.compression!r} is not supported"
        ) from None
    except CRCValidationError:
        raise Damaged(f"the chunk at byte {pos} fails its CRC check") from None
    except Exception as exc:  # noqa: BLE001 - zstandard and lz4 raise their own kinds
        raise Damaged(f"the chunk at byte {pos} does not decompress ({exc})") from None
    if len(raw) != chunk.uncompressed_size:
        raise Damaged(f"the chunk at byte {pos} fails its CRC check")
    return raw


# -- a finished file: the summary's indexes ---------------------------------------------------
def read_summary(f: BinaryIO, size: int) -> tuple[SeekingReader | None, Summary | None, str]:
    """The library's seeking reader and the file's summary, if it has one (else None, and
    why in words if its summary section is there but unreadable)."""
    if size < 2 * len(MAGIC) + 29:
        return None, None, ""
    f.seek(size - len(MAGIC))
    if f.read(len(MAGIC)) != MAGIC:
        return None, None, ""
    try:
        f.seek(0)
        reader = SeekingReader(f)
        summary = reader.get_summary()
    except Exception as exc:  # noqa: BLE001 - the mcap reader raises many kinds
        return None, None, f"its summary section is unreadable ({type(exc).__name__}: {exc})"
    return reader, summary, ""


def _index_offsets(f: BinaryIO, at: int, pos: int) -> np.ndarray:
    """The message offsets in a chunk's message index record at `at` (chunk at `pos`)."""
    f.seek(at)
    head = f.read(_INDEX_HEAD.size)
    if len(head) < _INDEX_HEAD.size or head[0] != _MESSAGE_INDEX:
        raise Damaged(f"the message index of the chunk at byte {pos} is wrong")
    _, _, _, n = _INDEX_HEAD.unpack(head)
    entries = f.read(n)
    if len(entries) != n or n % 16:
        raise Damaged(f"the message index of the chunk at byte {pos} is wrong")
    return np.frombuffer(entries, "<u8").reshape(-1, 2)[:, 1].astype(np.int64)


def read_indexed(
    f: BinaryIO, reader: SeekingReader, summary: Summary, sink: Sink, salvage: bool
) -> tuple[str, str]:
    """Every chunk the summary lists, in file order; ('complete', '') or, salvaging,
    ('damaged', the damage in words). Salvaging, the metadata is what precedes the damage,
    as a read in file order finds it."""
    for sc in summary.schemas.values():
        sink.schema(sc)
    for ch in summary.channels.values():
        sink.channel(ch)
    cids = {cid for cid, topic in sink.topics.items() if topic in _WANTED}
    written: list[tuple[int, Metadata]] = []
    pos = len(MAGIC)
    try:
        try:  # the library yields one record per index entry, in the index's order
            pairs = zip(summary.metadata_indexes, reader.iter_metadata(), strict=True)
            written = [(mi.offset, m) for mi, m in pairs]
        except (*_UNREADABLE, ValueError) as exc:
            raise Damaged(f"corrupted: a metadata record is malformed ({exc})") from None
        ci: ChunkIndex
        for ci in sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset):
            pos = ci.chunk_start_offset
            try:
                f.seek(pos + 9)
                chunk = Chunk.read(ReadDataStream(f))
            except _UNREADABLE as exc:
                raise Damaged(f"corrupted: a malformed record at byte {pos} ({exc})") from None
            raw = decompress(sink.path, chunk, pos)
            offsets = ci.message_index_offsets
            indexes = {c: _index_offsets(f, offsets[c], pos) for c in offsets if c in cids}
            sink.chunk(raw, indexes if offsets else None, pos)
            sink.read_to = pos + ci.chunk_length + ci.message_index_length
    except Damaged as exc:
        if not salvage:
            raise LogError(f"{sink.path}: {exc}{before(sink)}") from None
        _metadata(sink, written, pos)
        return "damaged", str(exc)
    _metadata(sink, written, None)
    return "complete", ""


def _metadata(sink: Sink, written: list[tuple[int, Metadata]], before: int | None) -> None:
    for offset, m in sorted(written, key=lambda w: w[0]):
        if before is None or offset < before:
            sink.metadata[m.name] = m.metadata


# -- a file without a summary: the stream reader ----------------------------------------------
class _Pending:
    """The last chunk read, until the records after it show its message index is whole."""

    def __init__(self, sink: Sink, raw: bytes, pos: int, end: int) -> None:
        self.sink, self.raw, self.pos, self.end = sink, raw, pos, end
        self.indexes: dict[int, np.ndarray] = {}

    def index(self, mi: MessageIndex, end: int) -> None:
        offs = [off for _, off in mi.records]
        self.indexes[mi.channel_id] = np.array(offs, np.int64)
        self.end = end

    def flush(self) -> None:
        """The chunk's messages, through its index if that names only known channels."""
        indexes: dict[int, np.ndarray] | None = self.indexes
        if not self.indexes or any(cid not in self.sink.topics for cid in self.indexes):
            indexes = None
        self.sink.chunk(self.raw, indexes, self.pos)
        self.sink.read_to = self.end


def read_stream(f: BinaryIO, size: int, sink: Sink, salvage: bool) -> tuple[str, str]:
    """Walk the data section once with the library's stream reader (`f` just past the
    magic). Returns (how it ended, damage): see `_ending`."""
    pos = len(MAGIC)
    pending: _Pending | None = None
    end = "boundary"
    try:
        try:
            for record in StreamReader(f, skip_magic=True, emit_chunks=True).records:
                after = f.tell()
                pos = _known(f, pos, size)
                if pos == len(MAGIC) and not isinstance(record, Header):
                    raise LogError(
                        f"{sink.path}: not an MCAP log (no header record after the magic)"
                    )
                if isinstance(record, MessageIndex):
                    if pending is not None:
                        pending.index(record, after)
                    pos, sink.last_op = after, _MESSAGE_INDEX
                    continue
                if pending is not None:
                    last, pending = pending, None
                    last.flush()
                if isinstance(record, (DataEnd, Footer)):
                    end = "complete"
                    break
                if isinstance(record, Chunk):
                    pending = _Pending(sink, decompress(sink.path, record, pos), pos, after)
                elif isinstance(record, Schema):
                    sink.schema(record)
                elif isinstance(record, Channel):
                    sink.channel(record)
                elif isinstance(record, Metadata):
                    sink.metadata[record.name] = record.metadata
                elif isinstance(record, Message):  # a message outside any chunk
                    sink.loose(record, pos)
                pos, sink.last_op = after, _OPCODE.get(type(record), 0)
                if pending is None:
                    sink.read_to = pos
        except _UNREADABLE as exc:
            end = _ending(f, pos, size, exc, sink.path)
        if pending is not None:
            last, pending = pending, None
            last.flush()  # the last chunk, read before the end
    except Damaged as exc:
        if pending is not None:
            try:
                pending.flush()  # the chunk read before the damage still counts
            except Damaged:
                pass
        if not salvage:
            raise LogError(f"{sink.path}: {exc}{before(sink)}") from None
        return "damaged", str(exc)
    return end, ""


def _known(f: BinaryIO, pos: int, size: int) -> int:
    """Where the first record at or after `pos` of a known opcode starts: the library skips
    the others unseen (the MCAP specification lets a writer add them; none of ours does).
    Read past the file's position, which the stream reader owns."""
    while True:
        head = os.pread(f.fileno(), 9, pos)
        if len(head) < 9:
            return pos
        op, length = _U8.unpack(head)
        if op in _KNOWN_OPS or pos + 9 + length > size:
            return pos
        pos += 9 + length


def _ending(f: BinaryIO, pos: int, size: int, exc: Exception, path: Path) -> str:
    """How a data section ends whose record at `pos` the library could not read:

    complete    the file ends inside the data-end record: the data section is whole
    open        it ends in a chunk whose length (or, the writer killed as it closed it, whose
                size) was never written: a writer that never finished (a finished file has
                no such chunk, so a cut copy never looks so)
    boundary    the file ends between two records: a writer stopped there (ours reaches the
                disk a record at a time), or a cut that fell exactly there

    Else `Damaged`: the file ends inside a record (a finished chunk, or any other: only a cut
    does that, since the writer writes a chunk's length after its bytes and every other
    record whole), or a record is corrupted.
    """
    pos = _known(f, pos, size)
    head = os.pread(f.fileno(), 9, pos)
    if not head:
        return "boundary"
    if len(head) < 9:
        if head[0] == _DATA_END:
            return "complete"
        raise Damaged(_cut(head[0], pos))
    op, length = _U8.unpack(head)
    if pos == len(MAGIC) and op != _HEADER:
        raise LogError(f"{path}: not an MCAP log (no header record after the magic)")
    if op == _CHUNK and (length == _UNFINISHED or _closing(f, pos)):
        return "open"
    if pos + 9 + length > size:
        if op == _CHUNK:
            raise Damaged(
                f"truncated: the file ends inside a chunk at byte {pos} "
                f"({size - pos - 9} of its {length} bytes are there): it was cut "
                "short after it was written"
            )
        if op not in _KNOWN_OPS:
            raise Damaged(f"corrupted: an unknown record (opcode {op:#x}) at byte {pos}")
        if op == _DATA_END:
            return "complete"
        raise Damaged(_cut(op, pos))
    raise Damaged(f"corrupted: a malformed record at byte {pos} ({exc})")


_CHUNK_SIZES = struct.Struct("<QQQ")  # a chunk's start and end time, uncompressed size


def _closing(f: BinaryIO, pos: int) -> bool:
    """The chunk at `pos` has its length but not yet its uncompressed size: the writer was
    killed while it wrote the chunk's header over the open one (its length goes first), so
    the chunk was never finished (a finished chunk never holds _UNFINISHED there)."""
    fields = os.pread(f.fileno(), _CHUNK_SIZES.size, pos + 9)
    return len(fields) == _CHUNK_SIZES.size and _CHUNK_SIZES.unpack(fields)[2] == _UNFINISHED


def _cut(op: int, pos: int) -> str:
    return (
        f"truncated: the file ends inside a {op_name(op)} record at byte {pos}: "
        "it was cut short after it was written (the writer puts every record but an open "
        "chunk on the disk whole)"
    )


def before(sink: Sink) -> str:
    """What `--salvage` would read of a file refused for damage."""
    if not sink.chunks:
        return ""
    n = sink.tables[TOPIC_CYCLE].n
    return (
        f"; the {sink.chunks} complete chunks before it ({n} cycles) can be read with "
        "`ehs-bench replay --salvage`"
    )

"""Reading a run's MCAP log back: per-signal numpy arrays, metadata, events.

`read_log` walks the file's records once, a chunk at a time: each chunk is decompressed, the
/bench/cycle and /bench/timing messages in it are found through the chunk's message index and
decoded as one JSON array, and their values go straight into per-signal arrays (preallocated
from the summary's message counts when the file has them, grown by doubling when not). So a
long log is held once, as arrays, and one chunk's JSON at a time; /can/frames is skipped
without being parsed.

The same walk reads a log whose writer never finished it (the whole bench killed: no summary
section; the file ends in the chunk the writer had open, or between two records): every
complete chunk is read and `RunLog.integrity` says what was missing. The writer puts every
record but its open chunk on the disk whole (ehs_bench.logfile.LogFile), so a file that ends
inside any other record before the data-end record was cut short after it was written; that,
a corrupted chunk (bad compression or CRC) or a file that is not MCAP raises `LogError` with
one line naming the file, unless `salvage=True` asks for what precedes the damage.
"""

from __future__ import annotations

import json
import math
import os
import struct
import zlib
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np

from ehs_bench.recorder import TOPIC_CYCLE, TOPIC_EVENTS, TOPIC_TIMING

MAGIC = b"\x89MCAP0\r\n"
# record opcodes (MCAP specification)
_HEADER, _FOOTER, _SCHEMA, _CHANNEL, _MESSAGE, _CHUNK, _MESSAGE_INDEX = 1, 2, 3, 4, 5, 6, 7
_METADATA, _DATA_END = 0x0C, 0x0F
_KNOWN_OPS = frozenset(range(1, 0x10))
_OP_NAMES = {
    _HEADER: "header",
    _SCHEMA: "schema",
    _CHANNEL: "channel",
    _MESSAGE: "message",
    _CHUNK: "chunk",
    _MESSAGE_INDEX: "message index",
    _METADATA: "metadata",
}
_UNFINISHED = (1 << 64) - 1  # the length a streaming writer leaves in a chunk it never closed
_MESSAGE_HEAD = 22  # channel id u16, sequence u32, log time u64, publish time u64
_WANTED = (TOPIC_CYCLE, TOPIC_TIMING, TOPIC_EVENTS)
_U8 = struct.Struct("<BQ")


class LogError(Exception):
    """A log that cannot be read, phrased for the user (one line, names the file)."""


@dataclass
class LogIntegrity:
    """How much of the file was read, and what was missing."""

    complete: bool  # the data section ended properly and the summary section was there
    summary_section: bool
    chunks: int  # chunks read
    file_bytes: int
    skipped_bytes: int = 0  # an unfinished (or, salvaging, damaged) tail that was not read
    note: str = ""  # '' when complete, else one sentence saying what was missing


@dataclass
class RunLog:
    """A run's log in arrays: `cycles["measurement.position_m"]`, `timing["compute_us"]`.

    `cycles` and `timing` hold one array per flattened field (`group.field`), float64 except
    integer fields (int64: `cycle`, `status.*`, `overruns`, ...) and booleans (`stale.*`,
    `current.saturated`); JSON null is NaN. `events` are all of the log's events, whatever
    the time range.
    """

    path: Path
    metadata: dict[str, dict[str, str]]
    cycles: dict[str, np.ndarray] = field(default_factory=dict)
    timing: dict[str, np.ndarray] = field(default_factory=dict)
    events: list[dict[str, Any]] = field(default_factory=list)
    integrity: LogIntegrity | None = None

    def _config(self, key: str) -> dict[str, Any]:
        try:
            return json.loads(self.metadata["config"][key])
        except (KeyError, ValueError):
            raise LogError(
                f"{self.path}: no `config` metadata with the {key} (not an ehs-bench log?)"
            ) from None

    @property
    def experiment(self) -> dict[str, Any]:
        """The resolved experiment (every gain, the faults, seed, duration, mode)."""
        return self._config("experiment")

    @property
    def rig(self) -> dict[str, Any]:
        """The resolved rig (devices, safety limits, and `simulation` on a simulated rig)."""
        return self._config("rig")

    @property
    def run(self) -> dict[str, str]:
        """The `run` metadata record: controller, rig, mode, rate_hz, seed, duration_s."""
        try:
            return self.metadata["run"]
        except KeyError:
            raise LogError(f"{self.path}: no `run` metadata (not an ehs-bench log?)") from None

    def run_number(self, key: str, kind: type = float) -> Any:
        """A field of the `run` metadata as a number (`kind`); LogError naming the field and
        the file if it is missing or not a number (a foreign MCAP file)."""
        run = self.run
        if key not in run:
            raise LogError(f"{self.path}: the `run` metadata has no {key} (not an ehs-bench log?)")
        try:
            value = kind(run[key])
        except (TypeError, ValueError):
            raise LogError(
                f"{self.path}: the `run` metadata's {key} is {run[key]!r}, expected a number"
            ) from None
        return value

    @property
    def rate_hz(self) -> float:
        """The run's control rate; LogError unless the `run` metadata gives a positive one."""
        rate = self.run_number("rate_hz")
        if not (rate > 0 and math.isfinite(rate)):
            raise LogError(
                f"{self.path}: the `run` metadata's rate_hz is {rate:g}, expected a positive rate"
            )
        return rate

    @property
    def summary(self) -> dict[str, Any] | None:
        """The summary the run logged at its end (None if it never got there)."""
        s = self.metadata.get("summary")
        return json.loads(s["json"]) if s else None

    @property
    def stop(self) -> dict[str, Any] | None:
        """The run's stop event (None if the bench died before it)."""
        return next((e for e in reversed(self.events) if e.get("kind") == "stop"), None)

    @property
    def trips(self) -> list[dict[str, Any]]:
        """The safety trips (warnings excluded), as the run's summary lists them."""
        return [e.get("data", {}) for e in self.events if e.get("kind") == "trip"]

    @property
    def faults(self) -> list[dict[str, Any]]:
        """Injected faults starting and ending: {kind, params, t, what, index, message}."""
        return [e.get("data", {}) for e in self.events if e.get("kind") == "fault"]

    def signal(self, name: str) -> np.ndarray:
        try:
            return self.cycles[name]
        except KeyError:
            raise KeyError(
                f"{self.path}: no signal {name!r} in /bench/cycle; have: "
                f"{', '.join(sorted(self.cycles))}"
            ) from None


# -- per-signal arrays -----------------------------------------------------------------------
def _row(msg: dict[str, Any]) -> list[Any]:
    out: list[Any] = []
    for v in msg.values():
        if v.__class__ is dict:
            out.extend(v.values())
        else:
            out.append(v)
    return out


def _names(msg: dict[str, Any]) -> list[str]:
    out: list[str] = []
    for k, v in msg.items():
        if isinstance(v, dict):
            out.extend(f"{k}.{sub}" for sub in v)
        else:
            out.append(k)
    return out


def _kind(value: Any) -> type:
    if isinstance(value, bool):
        return bool
    return np.int64 if isinstance(value, int) else np.float64


class _Table:
    """Columns filled a block (one chunk's messages) at a time."""

    def __init__(self, capacity: int | None, keep: Collection[str] | None) -> None:
        self.capacity = capacity  # exact, when the summary gives the count
        self.keep = keep
        self.names: list[str] | None = None  # every field of a message, flattened
        self.kept: list[str] = []  # the fields kept, in the order of a block's columns
        self.picks: list[tuple[str, str | None]] = []  # (key, sub-key) of each kept field
        self.cols: dict[str, np.ndarray] = {}
        self.n = 0

    def _start(self, first: dict[str, Any]) -> None:
        self.names = _names(first)
        kinds = dict(zip(self.names, map(_kind, _row(first)), strict=True))
        for name in self.names:
            group, _, sub = name.partition(".")
            if self.keep is None or name in self.keep or group in self.keep or name == "t":
                self.kept.append(name)
                self.picks.append((group, sub or None))
                self.cols[name] = np.empty(self.capacity or 1024, kinds[name])

    def _block(self, msgs: list[dict[str, Any]]) -> np.ndarray | None:
        """The kept fields of every message as a float array, or None if the messages are
        not all of the first one's layout."""
        if _names(msgs[0]) != self.names:
            return None
        try:
            if len(self.kept) == len(self.names):
                rows = [_row(m) for m in msgs]
            else:  # a few fields: pick them, do not flatten the rest
                picks = self.picks
                rows = [[m[g] if k is None else m[g][k] for g, k in picks] for m in msgs]
            block = np.array(rows, dtype=float)
        except (ValueError, TypeError, KeyError):  # ragged: a message with other fields
            return None
        return block if block.ndim == 2 and block.shape[1] == len(self.kept) else None

    def add(self, msgs: list[dict[str, Any]], t_range: tuple[float, float] | None) -> None:
        if not msgs:
            return
        if self.names is None:
            self._start(msgs[0])
        block = self._block(msgs)
        if block is None:  # not one layout: field by field, by name (slow, never for ours)
            block = np.array(
                [[_flat(m).get(name, np.nan) for name in self.kept] for m in msgs], dtype=float
            )
        if t_range is not None:
            t = block[:, self.kept.index("t")]
            block = block[(t >= t_range[0]) & (t <= t_range[1])]
        k = len(block)
        if not k:
            return
        rows = block.T.copy()  # one copy, then a contiguous row per column
        need = self.n + k
        for j, name in enumerate(self.kept):
            col = self.cols[name]
            if need > len(col):
                col = self.cols[name] = np.resize(col, max(need, 2 * len(col)))
            col[self.n : need] = rows[j]
        self.n = need

    def arrays(self) -> dict[str, np.ndarray]:
        out = {}
        for name, col in self.cols.items():
            out[name] = col if len(col) == self.n else col[: self.n].copy()
            self.cols[name] = out[name]  # drop the larger buffer before the next copy
        return out


def _flat(msg: dict[str, Any]) -> dict[str, Any]:
    return dict(zip(_names(msg), _row(msg), strict=True))


# -- MCAP records ----------------------------------------------------------------------------
def _string(buf: bytes | memoryview, pos: int) -> tuple[str, int]:
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    return bytes(buf[pos : pos + n]).decode(), pos + n


def _string_map(buf: bytes | memoryview, pos: int) -> dict[str, str]:
    (n,) = struct.unpack_from("<I", buf, pos)
    pos += 4
    end = pos + n
    out = {}
    while pos < end:
        k, pos = _string(buf, pos)
        v, pos = _string(buf, pos)
        out[k] = v
    return out


class _Damaged(Exception):
    """Raised inside the walk; becomes a LogError (or, salvaging, the end of the walk)."""


class _Walk:
    """One pass over the file's records."""

    def __init__(
        self,
        path: Path,
        f: BinaryIO,
        size: int,
        counts: dict[str, int],
        t_range: tuple[float, float] | None,
        signals: Collection[str] | None,
    ) -> None:
        self.path, self.f, self.size, self.t_range = path, f, size, t_range
        exact = t_range is None
        self.tables = {
            TOPIC_CYCLE: _Table(counts.get(TOPIC_CYCLE) if exact else None, signals),
            TOPIC_TIMING: _Table(counts.get(TOPIC_TIMING) if exact else None, None),
        }
        self.events: list[dict[str, Any]] = []
        self.metadata: dict[str, dict[str, str]] = {}
        self.topics: dict[int, str] = {}  # channel id -> topic
        self.chunks = 0
        self.read_to = len(MAGIC)  # the file is read up to here (complete records)
        self.last_op = _HEADER  # the last whole record read (its opcode)
        self._zstd = None

    # records
    def channel(self, body: bytes | memoryview) -> None:
        (cid,) = struct.unpack_from("<H", body, 0)
        topic, pos = _string(body, 4)
        encoding, _ = _string(body, pos)
        if topic in _WANTED and encoding != "json":
            raise LogError(f"{self.path}: {topic} is {encoding!r}, not JSON: not an ehs-bench log")
        self.topics[cid] = topic

    def decompress(self, body: bytes, pos: int) -> bytes:
        _, _, usize, crc = struct.unpack_from("<QQQI", body, 0)
        compression, p = _string(body, 28)
        (clen,) = struct.unpack_from("<Q", body, p)
        data = body[p + 8 : p + 8 + clen]
        if len(data) != clen:
            raise _Damaged(f"a chunk at byte {pos} is shorter than it says")
        try:
            if compression == "zstd":
                if self._zstd is None:
                    import zstandard

                    self._zstd = zstandard.ZstdDecompressor()
                raw = self._zstd.decompress(data, max_output_size=usize)
            elif compression == "lz4":
                import lz4.frame

                raw = lz4.frame.decompress(data)
            elif compression == "":
                raw = data
            else:
                raise LogError(f"{self.path}: chunk compression {compression!r} is not supported")
        except LogError:
            raise
        except Exception as exc:  # noqa: BLE001 - zstandard and lz4 raise their own kinds
            raise _Damaged(f"the chunk at byte {pos} does not decompress ({exc})") from None
        if len(raw) != usize or (crc and zlib.crc32(raw) != crc):
            raise _Damaged(f"the chunk at byte {pos} fails its CRC check")
        return raw

    def chunk(self, raw: bytes, indexes: dict[int, bytes], pos: int) -> None:
        """The wanted messages of one decompressed chunk, through its message index if the
        index is complete and names only known channels, else by walking its records."""
        mv = memoryview(raw)
        payloads: dict[str, list[memoryview]] = {t: [] for t in _WANTED}
        known = indexes and all(cid in self.topics for cid in indexes)
        if known:
            u8 = np.frombuffer(raw, np.uint8)
            for cid, entries in indexes.items():
                topic = self.topics[cid]
                if topic not in payloads:
                    continue
                offs = np.sort(np.frombuffer(entries, "<u8").reshape(-1, 2)[:, 1]).astype(np.int64)
                if not len(offs):
                    continue
                if offs[-1] + 9 + _MESSAGE_HEAD > len(raw) or np.any(u8[offs] != _MESSAGE):
                    raise _Damaged(f"the message index of the chunk at byte {pos} is wrong")
                lens = u8[offs[:, None] + np.arange(1, 9)].copy().view("<u8").ravel()
                starts = offs + 9 + _MESSAGE_HEAD
                ends = offs + 9 + lens.astype(np.int64)
                if ends[-1] > len(raw) or np.any(ends < starts):
                    raise _Damaged(f"the message index of the chunk at byte {pos} is wrong")
                payloads[topic] = [
                    mv[s:e] for s, e in zip(starts.tolist(), ends.tolist(), strict=True)
                ]
        else:
            p, n = 0, len(raw)
            unpack = _U8.unpack_from
            topics = self.topics
            while p < n:
                if p + 9 > n:
                    raise _Damaged(f"the chunk at byte {pos} ends inside a record")
                op, length = unpack(raw, p)
                start, end = p + 9, p + 9 + length
                if end > n:
                    raise _Damaged(f"the chunk at byte {pos} ends inside a record")
                if op == _MESSAGE:
                    topic = topics.get(struct.unpack_from("<H", raw, start)[0])
                    if topic in payloads:
                        payloads[topic].append(mv[start + _MESSAGE_HEAD : end])
                elif op == _CHANNEL:
                    self.channel(mv[start:end])
                p = end
        for data in payloads[TOPIC_EVENTS]:
            self.events.append(self.decode([data], pos)[0])
        for topic in (TOPIC_CYCLE, TOPIC_TIMING):
            msgs = payloads[topic]
            if msgs and self.t_range is not None:
                t0, t1 = self.t_range
                first, last = self.decode([msgs[0], msgs[-1]], pos)
                if last.get("t", t0) < t0 or first.get("t", t1) > t1:
                    continue  # t rises through a chunk: nothing of it is in range
            if msgs:
                self.tables[topic].add(self.decode(msgs, pos), self.t_range)
        self.chunks += 1

    def loose(self, body: bytes, pos: int) -> None:
        """A message record outside any chunk (our writer never writes one)."""
        topic = self.topics.get(struct.unpack_from("<H", body, 0)[0])
        data = [memoryview(body)[_MESSAGE_HEAD:]]
        if topic == TOPIC_EVENTS:
            self.events.extend(self.decode(data, pos))
        elif topic in self.tables:
            self.tables[topic].add(self.decode(data, pos), self.t_range)

    def decode(self, msgs: list[memoryview], pos: int) -> list[dict[str, Any]]:
        try:
            return json.loads(b"[" + b",".join(msgs) + b"]")
        except ValueError as exc:
            raise _Damaged(f"a message in the chunk at byte {pos} is not JSON ({exc})") from None


def _summary_counts(f: BinaryIO, size: int) -> tuple[dict[str, int] | None, str]:
    """Per-topic message counts from the summary section; None if the file has none."""
    if size < 2 * len(MAGIC) + 29:
        return None, ""
    f.seek(size - len(MAGIC))
    if f.read(len(MAGIC)) != MAGIC:
        return None, ""
    from mcap.reader import make_reader

    try:
        f.seek(0)
        summary = make_reader(f).get_summary()
    except Exception as exc:  # noqa: BLE001 - the mcap reader raises many kinds
        return None, f"its summary section is unreadable ({type(exc).__name__}: {exc})"
    if summary is None or summary.statistics is None:
        return None, ""
    counts: dict[str, int] = {}
    for cid, n in summary.statistics.channel_message_counts.items():
        ch = summary.channels.get(cid)
        if ch is not None:
            counts[ch.topic] = counts.get(ch.topic, 0) + n
    return counts, ""


def _walk(w: _Walk, salvage: bool) -> tuple[str, str]:
    """Walk the data section once. Returns (how it ended, damage):

    complete    the data-end record (or the footer) was reached, or the file ends inside the
                data-end record: the data section is whole
    open        it ends in a chunk whose length was never written: a writer that never
                finished (a finished file has no such chunk, so a cut copy never looks so)
    boundary    the file ends between two records: a writer stopped there (ours reaches the
                disk a record at a time), or a cut that fell exactly there
    damaged     (salvage only) the file ends inside a record (a finished chunk, or any other:
                only a cut does that, since the writer writes a chunk's length after its
                bytes and every other record whole), a corrupted chunk or record; the
                damage in words
    """
    f, size, path = w.f, w.size, w.path
    pos = len(MAGIC)
    pending: tuple[bytes, int] | None = None  # the last chunk, until its message index is read
    indexes: dict[int, bytes] = {}

    def flush() -> None:
        nonlocal pending, indexes
        if pending is not None:
            raw, at = pending
            pending = None
            w.chunk(raw, indexes, at)
            w.read_to = at_end[at]
        indexes = {}

    at_end: dict[int, int] = {}  # chunk position -> position after its record
    end = "boundary"
    try:
        try:
            while True:
                head = f.read(9)
                if not head:
                    break
                if len(head) < 9:
                    if head[0] == _DATA_END:
                        end = "complete"
                        break
                    raise _Damaged(_cut(head[0], pos))
                op, length = _U8.unpack(head)
                if pos == len(MAGIC) and op != _HEADER:
                    raise LogError(f"{path}: not an MCAP log (no header record after the magic)")
                if op == _CHUNK and length == _UNFINISHED:
                    end = "open"
                    break
                if pos + 9 + length > size:
                    if op == _CHUNK:
                        raise _Damaged(
                            f"truncated: the file ends inside a chunk at byte {pos} "
                            f"({size - pos - 9} of its {length} bytes are there): it was cut "
                            "short after it was written"
                        )
                    if op not in _KNOWN_OPS:
                        raise _Damaged(
                            f"corrupted: an unknown record (opcode {op:#x}) at byte {pos}"
                        )
                    if op == _DATA_END:
                        end = "complete"
                        break
                    raise _Damaged(_cut(op, pos))
                if op == _MESSAGE_INDEX:
                    body = f.read(length)
                    if pending is not None:
                        cid, n = struct.unpack_from("<HI", body, 0)
                        indexes[cid] = body[6 : 6 + n]
                        at_end[pending[1]] = pos + 9 + length
                    pos += 9 + length
                    w.last_op = op
                    continue
                flush()
                if op == _CHUNK:
                    pending = (w.decompress(f.read(length), pos), pos)
                    at_end[pos] = pos + 9 + length
                elif op == _CHANNEL:
                    w.channel(f.read(length))
                elif op == _METADATA:
                    body = f.read(length)
                    name, p = _string(body, 0)
                    w.metadata[name] = _string_map(body, p)
                elif op == _MESSAGE:  # a message outside any chunk
                    w.loose(f.read(length), pos)
                elif op in (_DATA_END, _FOOTER):
                    end = "complete"
                    break
                else:
                    f.seek(length, os.SEEK_CUR)
                pos += 9 + length
                w.last_op = op
                if pending is None:
                    w.read_to = pos
        except (struct.error, UnicodeDecodeError, IndexError, KeyError) as exc:
            raise _Damaged(f"corrupted: a malformed record at byte {pos} ({exc})") from None
        flush()  # the last chunk, read before the end
    except _Damaged as exc:
        try:
            flush()  # the chunk read before the damage still counts
        except _Damaged:
            pass
        if not salvage:
            raise LogError(f"{path}: {exc}{_before(w)}") from None
        return "damaged", str(exc)
    return end, ""


def _cut(op: int, pos: int) -> str:
    return (
        f"truncated: the file ends inside a {_OP_NAMES.get(op, 'record')} record at byte {pos}: "
        "it was cut short after it was written (the writer puts every record but an open "
        "chunk on the disk whole)"
    )


def _before(w: _Walk) -> str:
    if not w.chunks:
        return ""
    n = w.tables[TOPIC_CYCLE].n
    return (
        f"; the {w.chunks} complete chunks before it ({n} cycles) can be read with "
        "`ehs-bench replay --salvage`"
    )


def read_log(
    path: Path | str,
    t_range: tuple[float, float] | None = None,
    *,
    signals: Collection[str] | None = None,
    salvage: bool = False,
) -> RunLog:
    """Load /bench/cycle and /bench/timing into arrays, with the metadata and events.

    t_range: keep only messages with t in [t0, t1] (control time, s); chunks wholly outside
    are not decoded. signals: keep only these /bench/cycle fields (`measurement.position_m`)
    or groups (`plant`), and `t`; the default keeps every field. salvage: on a file cut short
    or corrupted, return what precedes the damage instead of raising LogError.
    """
    path = Path(path)
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise LogError(f"{path}: cannot open: {exc.strerror}") from None
    with f:
        size = os.fstat(f.fileno()).st_size
        head = f.read(len(MAGIC))
        if head != MAGIC:
            what = "it is empty" if not head else "it does not start with the MCAP magic"
            raise LogError(f"{path}: not an MCAP log ({what})")
        counts, summary_note = _summary_counts(f, size)
        f.seek(len(MAGIC))
        walk = _Walk(path, f, size, counts or {}, t_range, signals)
        end, damage = _walk(walk, salvage)
    log = RunLog(
        path,
        walk.metadata,
        walk.tables[TOPIC_CYCLE].arrays(),
        walk.tables[TOPIC_TIMING].arrays(),
        walk.events,
    )
    complete = end == "complete" and counts is not None
    data_whole = end == "complete"
    if complete and t_range is None:
        for topic, table in walk.tables.items():
            if table.n != counts.get(topic, 0):
                raise LogError(
                    f"{path}: corrupted: {table.n} {topic} messages read, its summary says "
                    f"{counts.get(topic, 0)}"
                )
    skipped = 0 if complete or data_whole else size - walk.read_to
    notes = []
    if not complete:
        error = walk.metadata.get("log_error", {}).get("error")
        if error:  # the writer's own record of why it stopped (a full disk, an I/O error)
            notes.append(f"the log writer failed ({error}) and ended the file early")
        if damage:
            notes.append(f"{damage}; read what precedes it")
        elif data_whole and not error:
            notes.append("the data section is whole")
        elif end == "open":
            notes.append(
                "the writer did not finish the file: it ends in the chunk the writer had open "
                "(was the run killed?)"
            )
        elif not error:
            notes.append(
                f"the file ends after a {_OP_NAMES.get(walk.last_op, 'record')} record, before "
                "its data-end record: its writer stopped between two records (was the run "
                "killed?), or a cut fell exactly there"
            )
        notes.append(
            "the summary section was missing"
            if counts is None
            else "the summary section was there but the data section is incomplete"
        )
        if summary_note:
            notes.append(summary_note)
        n = len(next(iter(log.cycles.values()), ()))
        notes.append(
            f"recovered {n} cycles from {walk.chunks} complete chunks"
            + (f"; the last {skipped} bytes were not read" if skipped else "")
        )
    log.integrity = LogIntegrity(
        complete=complete,
        summary_section=counts is not None,
        chunks=walk.chunks,
        file_bytes=size,
        skipped_bytes=skipped,
        note="; ".join(notes),
    )
    return log

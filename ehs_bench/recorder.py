"""The MCAP log of a run, written by a separate process so the loop never waits on the disk.

The loop side (`Recorder`) only appends tuples to lists and ships them in batches over a pipe;
the writer process (`_writer_main`) encodes JSON and writes a chunked, compressed, indexed MCAP
file with a JSON Schema for every channel, so Foxglove and the mcap readers open it. A separate
process rather than a thread keeps JSON encoding and compression off the loop's GIL (a writer
thread can delay a 1 kHz cycle by a whole interpreter switch interval). If the loop's process
dies, the writer sees the pipe close and still finalises the file.
"""

from __future__ import annotations

import errno
import fcntl
import json
import logging
import math
import multiprocessing as mp
import os
import select
import signal
import struct
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from multiprocessing.reduction import ForkingPickler
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    import can

TOPIC_FRAMES = "/can/frames"
TOPIC_CYCLE = "/bench/cycle"
TOPIC_TIMING = "/bench/timing"
TOPIC_EVENTS = "/bench/events"

FLUSH_EVERY = 100  # cycles per batch shipped to the writer (lockstep: fewer, larger sends)
FLUSH_EVERY_REALTIME = 10  # small batches: pickling one costs the loop ~50 us, not ~0.5 ms
_PIPE_BYTES = 1 << 20  # room for many batches, so a realtime loop rarely waits on the writer

READY_TIMEOUT_S = 30.0
_FRAME = struct.Struct("!i")  # multiprocessing.Connection's length header (messages < 2 GiB)
MAX_BACKLOG_BYTES = 64 << 20  # realtime: batches queued for a stalled writer (~1 min at 1 kHz)
STUCK_WRITER_S = 10.0  # a writer that takes no batch for this long is given up on (the loop
# never waits on it longer; the run stops as on a write error)
_F_SETPIPE_SZ = 1031  # fcntl, Linux only
# A test hook: the writer treats its file as on a full disk beyond this many bytes (None: off).
LOG_BYTES_LIMIT: int | None = None


class RecorderError(RuntimeError):
    """The log could not be written."""


TIMING_FIELDS = ("t", "cycle", "compute_us", "lateness_us", "overruns", "skipped_cycles")


@dataclass(frozen=True)
class CycleLayout:
    """The fields of a /bench/cycle message: named groups of (field, kind), flattened in order.

    kind is "number", "integer" or "boolean". The flat values always start with t and cycle.
    """

    groups: tuple[tuple[str, tuple[tuple[str, str], ...]], ...]

    def names(self) -> list[str]:
        return ["t", "cycle"] + [f"{g}.{n}" for g, fields in self.groups for n, _ in fields]

    def json_schema(self) -> dict[str, Any]:
        kinds = {"number": ["number", "null"], "integer": "integer", "boolean": "boolean"}
        props: dict[str, Any] = {
            "t": {"type": "number", "description": "control time [s] (cycle / rate)"},
            "cycle": {"type": "integer"},
        }
        for g, fields in self.groups:
            props[g] = {
                "type": "object",
                "properties": {n: {"type": kinds[k]} for n, k in fields},
                "required": [n for n, _ in fields],
            }
        return {
            "title": "ehs_bench.Cycle",
            "type": "object",
            "properties": props,
            "required": list(props),
        }

    def nest(self, values: tuple) -> dict[str, Any]:
        """The message as a dict, non-finite numbers as null (JSON cannot carry NaN)."""
        it = iter(values)
        out: dict[str, Any] = {"t": _finite(next(it)), "cycle": next(it)}
        for g, fields in self.groups:
            out[g] = {n: _finite(next(it)) if k == "number" else next(it) for n, k in fields}
        return out

    def template(self) -> tuple[str, list[int]]:
        """A %-format string giving the message's JSON, and the indices of the booleans."""
        fmt = {"number": "%r", "integer": "%d", "boolean": "%s"}
        parts = ['{"t":%r,"cycle":%d']
        bools: list[int] = []
        i = 2
        for g, fields in self.groups:
            inner = ",".join(f'"{n}":{fmt[k]}' for n, k in fields)
            parts.append(f',"{g}":{{{inner}}}')
            bools.extend(i + j for j, (_, k) in enumerate(fields) if k == "boolean")
            i += len(fields)
        parts.append("}")
        return "".join(parts), bools


def _finite(v: float) -> float | None:
    return v if math.isfinite(v) else None


FRAME_SCHEMA = {
    "title": "ehs_bench.CanFrame",
    "type": "object",
    "properties": {
        "timestamp": {"type": "number", "description": "bus timestamp [s]"},
        "id": {"type": "integer", "description": "arbitration id"},
        "direction": {
            "type": "string",
            "enum": ["tx", "rx"],
            "description": "as seen by the bench",
        },
        "dlc": {"type": "integer"},
        "data": {"type": "string", "description": "payload bytes, hex"},
        "extended": {"type": "boolean"},
        "remote": {"type": "boolean"},
        "error": {"type": "boolean"},
    },
    "required": ["timestamp", "id", "direction", "dlc", "data"],
}
TIMING_SCHEMA = {
    "title": "ehs_bench.Timing",
    "type": "object",
    "properties": {
        "t": {"type": "number", "description": "control time [s]"},
        "cycle": {"type": "integer"},
        "compute_us": {"type": "number", "description": "SYNC sent to setpoint sent [us]"},
        "lateness_us": {"type": "number", "description": "cycle start after its slot [us]"},
        "overruns": {"type": "integer", "description": "cycles so far that missed their deadline"},
        "skipped_cycles": {"type": "integer", "description": "slots skipped so far"},
    },
    "required": list(TIMING_FIELDS),
}
EVENT_SCHEMA = {
    "title": "ehs_bench.Event",
    "type": "object",
    "properties": {
        "t": {"type": "number"},
        "cycle": {"type": "integer"},
        "kind": {"type": "string", "description": "start, stop, warning, trip, ..."},
        "message": {"type": "string"},
        "data": {"type": "object"},
    },
    "required": ["t", "cycle", "kind", "message"],
}


def frame_record(msg: can.Message, is_tx: bool) -> tuple:
    """What the log keeps of a frame, in the order the writer's frame encoder takes it."""
    return (
        msg.timestamp,
        msg.arbitration_id,
        is_tx,
        msg.dlc,
        bytes(msg.data),
        msg.is_extended_id,
        msg.is_remote_frame,
        msg.is_error_frame,
    )


def _payloads(layout: CycleLayout) -> dict[str, Any]:
    """Encoders from the loop's tuples to JSON bytes, as %-templates (a third of json.dumps)."""
    template, bool_idx = layout.template()
    timing_t = (
        '{"t":%r,"cycle":%d,"compute_us":%r,"lateness_us":%r,"overruns":%d,"skipped_cycles":%d}'
    )
    frame_t = (
        '{"timestamp":%r,"id":%d,"direction":"%s","dlc":%d,"data":"%s",'
        '"extended":%s,"remote":%s,"error":%s}'
    )
    b = {True: "true", False: "false"}

    def frame(
        ts: float, cob: int, tx: bool, dlc: int, data: bytes, ext: bool, rtr: bool, err: bool
    ) -> bytes:
        return (
            frame_t % (ts, cob, "tx" if tx else "rx", dlc, data.hex(), b[ext], b[rtr], b[err])
        ).encode()

    def cycle(values: tuple) -> bytes:
        if math.isfinite(sum(values)):  # fast path; NaN/inf go through json as null
            vals = list(values)
            for i in bool_idx:
                vals[i] = b[vals[i]]
            return (template % tuple(vals)).encode()
        return json.dumps(layout.nest(values), separators=(",", ":")).encode()

    def timing(values: tuple) -> bytes:
        return (timing_t % values).encode()

    def event(ev: dict) -> bytes:
        return json.dumps(ev, separators=(",", ":"), default=str).encode()

    return {"frame": frame, "cycle": cycle, "timing": timing, "event": event}


_MAGIC = b"\x89MCAP0\r\n"
_OP_FOOTER, _OP_CHUNK, _OP_METADATA, _OP_DATA_END = 0x02, 0x06, 0x0C, 0x0F
_OPEN_CHUNK = (1 << 64) - 1  # the length of a chunk the writer has not closed yet


class _LogFile:
    """The MCAP writer's file: it reaches the disk a whole record at a time, and the first
    write error (ENOSPC, EIO, ...) is kept.

    Whole records: bytes appended at the end are held here until the record they belong to
    is complete, except a chunk's, which stream to the disk while it is open (its length is
    written last, over its header). So a writer killed at any moment leaves a file that ends
    between two records or in its open chunk, never inside any other record: a file that
    ends inside a record was cut short after it was written (ehs_bench.logread tells them
    apart). The first error: the MCAP writer only logs one and fails every later write, so
    the writer process reads it here, reports it once and ends the file itself.
    """

    def __init__(self, path: str, limit: int | None = None) -> None:
        # the loop side created the file (exclusively, empty); a direct Recorder may not have
        self.fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        if os.fstat(self.fd).st_size:
            os.close(self.fd)
            raise FileExistsError(errno.EEXIST, "the file exists and is not empty", path)
        self.pos = 0  # where the next write goes, in the file as the MCAP writer sees it
        self.disk = 0  # the bytes on the disk; `pending` follows them
        self.pending = bytearray()
        self.record: int | None = len(_MAGIC)  # where the next appended record starts
        self.chunk: int | None = None  # the open chunk's start, while one is open
        self.limit = limit
        self.error: OSError | None = None

    def write(self, data: bytes) -> int:
        if self.error is not None:
            raise self.error
        try:
            n = len(data)
            pos, view = self.pos, memoryview(data)
            if pos < self.disk:  # over what is on the disk: a chunk's header, once closed
                k = min(n, self.disk - pos)
                self._pwrite(view[:k], pos)
                if pos == self.chunk and k >= 9:
                    op, length = struct.unpack_from("<BQ", data, 0)
                    if op == _OP_CHUNK and length != _OPEN_CHUNK:
                        self.record, self.chunk = pos + 9 + length, None
                pos, view = pos + k, view[k:]
            if view:
                at = pos - self.disk
                if at > len(self.pending):
                    self.pending.extend(bytes(at - len(self.pending)))
                self.pending[at : at + len(view)] = view
            self.pos += n
            self._drain()
        except OSError as exc:
            self.error = exc
            # the MCAP writer logs every later message's failure; the loop is told once
            logging.disable(logging.ERROR)
            raise
        return n

    def _drain(self) -> None:
        """Write the pending bytes that are whole records (or the open chunk's) to the disk."""
        buf = self.pending
        while self.chunk is None and self.record is not None:
            at = self.record - self.disk
            if len(buf) - at < 9:
                break
            op, length = struct.unpack_from("<BQ", buf, at)
            if op == _OP_CHUNK and length == _OPEN_CHUNK:
                self.chunk, self.record = self.record, None
            elif len(buf) - at >= 9 + length:
                self.record += 9 + length
                if op == _OP_FOOTER:
                    self.record = None  # the closing magic follows: all of it goes out
            else:
                break
        if self.chunk is not None or self.record is None:
            cut = len(buf)
        else:
            cut = self.record - self.disk
        if cut > 0:
            self._pwrite(memoryview(buf)[:cut], self.disk)
            self.disk += cut
            del buf[:cut]

    def _pwrite(self, view: memoryview, pos: int) -> None:
        while view:
            n = len(view)
            if self.limit is not None and pos + n > self.limit:  # the test hook: a full disk
                n = max(0, self.limit - pos)
                if not n:
                    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
            written = os.pwrite(self.fd, view[:n], pos)
            pos += written
            view = view[written:]

    def finish(self) -> None:
        """Write whatever is still pending (the MCAP writer has closed the file)."""
        if self.pending and self.error is None:
            self._pwrite(memoryview(self.pending), self.disk)
            self.disk += len(self.pending)
            self.pending.clear()

    def seek(self, offset: int, whence: int = os.SEEK_SET) -> int:
        if whence == os.SEEK_SET:
            self.pos = offset
        elif whence == os.SEEK_CUR:
            self.pos += offset
        else:
            self.pos = self.disk + len(self.pending) + offset
        return self.pos

    def tell(self) -> int:
        return self.pos

    def flush(self) -> None:
        pass  # only whole records reach the disk (see _drain)

    def reason(self, path: str) -> str:
        exc = self.error
        return f"cannot write {path}: {exc.strerror or exc}" if exc is not None else ""


def _complete_prefix(fd: int) -> int:
    """The length of the file's part that is whole records (an open or cut chunk, or a record
    cut short, ends it), stopping before a data-end record."""
    size = os.fstat(fd).st_size
    pos = len(_MAGIC)
    if os.pread(fd, pos, 0) != _MAGIC:
        return 0
    while pos + 9 <= size:
        op, length = struct.unpack("<BQ", os.pread(fd, 9, pos))
        if op == _OP_DATA_END or (op == _OP_CHUNK and length == _OPEN_CHUNK):
            break
        if pos + 9 + length > size:
            break
        pos += 9 + length
    return pos


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def _end_damaged(out: _LogFile, reason: str) -> None:
    """After a write error: cut the file back to its last whole record and end it there with
    the error as a `log_error` metadata record, a data-end record and a footer without a
    summary section, so the readers (and `ehs-bench replay`) open what was written. If even
    that does not fit, the file ends at the last whole record (read as an unfinished log)."""
    fd = out.fd
    good = _complete_prefix(fd)
    if good < len(_MAGIC):
        return  # not even the header was written: nothing to keep
    os.ftruncate(fd, good)
    key, value = b"error", reason.encode()
    pairs = struct.pack("<I", len(key)) + key + struct.pack("<I", len(value)) + value
    name = b"log_error"
    meta = struct.pack("<I", len(name)) + name + struct.pack("<I", len(pairs)) + pairs
    tail = (
        _record(_OP_METADATA, meta)
        + _record(_OP_DATA_END, struct.pack("<I", 0))  # 0: no CRC
        + _record(_OP_FOOTER, struct.pack("<QQI", 0, 0, 0))  # no summary section
        + _MAGIC
    )
    try:
        if os.pwrite(fd, tail, good) != len(tail):
            raise OSError(errno.ENOSPC, "short write")
        os.fsync(fd)
    except OSError:
        os.ftruncate(fd, good)


def _writer_main(
    path: str,
    layout: CycleLayout,
    metadata: dict,
    compression: str,
    chunk_size: int,
    inbox: Any,
    outbox: Any,
    limit: int | None = None,
) -> None:
    """The writer process: receive batches until 'close' or the pipe closes, then finalise.

    A write error (a full disk, an I/O error) is sent to the loop once as ("failed", reason);
    the writer then writes nothing more but keeps reading the pipe (so the loop never waits
    on it), and at the end keeps what was written readable (`_end_damaged`).

    Writes through the Foxglove SDK's MCAP writer (Rust): about 1 us a message against 3.4 us
    for the pure-Python mcap writer, which made the log the bench's bottleneck
    (benchmarks/bench_run.py measures both).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the loop handles Ctrl-C and closes us
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    import foxglove
    from foxglove.mcap import MCAPCompression, MCAPWriteOptions

    import ehs_bench

    ctx = foxglove.Context()
    options = MCAPWriteOptions(
        compression={"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, "none": None}[
            compression
        ],
        chunk_size=chunk_size,
        profile="ehs-bench",
    )
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a file size limit: an error, not death
    try:
        out = _LogFile(path, limit)
    except OSError as exc:
        outbox.send(("error", f"cannot create {path}: {exc.strerror or exc}"))
        return
    try:
        writer = foxglove.open_mcap(out, context=ctx, writer_options=options)
    except Exception as exc:  # noqa: BLE001 - reported to the loop, which names the path
        outbox.send(("error", out.reason(path) or f"cannot create {path}: {exc}"))
        os.close(out.fd)
        return

    def channel(topic: str, schema: dict) -> Any:
        ch = foxglove.Channel(
            topic,
            schema=foxglove.Schema(
                name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()
            ),
            message_encoding="json",
            context=ctx,
        )
        # Channel.log type-checks every message in Python; its native `base.log` takes bytes
        # as they are and is twice as fast. Fall back to the public method if that changes.
        base = getattr(ch, "base", None)
        if base is not None and hasattr(base, "log"):
            return lambda data, log_time: base.log(data, log_time, None)
        return lambda data, log_time: ch.log(data, log_time=log_time)

    frames_ch = channel(TOPIC_FRAMES, FRAME_SCHEMA)
    cycle_ch = channel(TOPIC_CYCLE, layout.json_schema())
    timing_ch = channel(TOPIC_TIMING, TIMING_SCHEMA)
    events_ch = channel(TOPIC_EVENTS, EVENT_SCHEMA)
    try:
        writer.write_metadata("writer", {"library": f"ehs-bench {ehs_bench.__version__}"})
        for name, data in metadata.items():
            writer.write_metadata(name, data)
    except Exception as exc:  # noqa: BLE001 - a full disk from the start: nothing is run
        outbox.send(("error", out.reason(path) or f"cannot write {path}: {exc}"))
        _end_damaged(out, out.reason(path) or str(exc))
        os.close(out.fd)
        return
    enc = _payloads(layout)
    counts = dict.fromkeys((TOPIC_FRAMES, TOPIC_CYCLE, TOPIC_TIMING, TOPIC_EVENTS), 0)

    def write_batch(frames: list, cycles: list, timings: list, events: list) -> None:
        frame, cycle, timing, event = enc["frame"], enc["cycle"], enc["timing"], enc["event"]
        for f in frames:
            frames_ch(frame(*f), int(f[0] * 1e9))
        for ns, values in cycles:
            cycle_ch(cycle(values), ns)
        for ns, values in timings:
            timing_ch(timing(values), ns)
        for ns, ev in events:
            events_ch(event(ev), ns)
        counts[TOPIC_FRAMES] += len(frames)
        counts[TOPIC_CYCLE] += len(cycles)
        counts[TOPIC_TIMING] += len(timings)
        counts[TOPIC_EVENTS] += len(events)

    reported = False

    def report() -> None:  # the first write error, once
        nonlocal reported
        if out.error is not None and not reported:
            reported = True
            try:
                outbox.send(("failed", out.reason(path)))
            except OSError:
                pass

    outbox.send(("ready",))
    try:
        while True:
            try:
                msg = inbox.recv()
            except (EOFError, OSError):
                break  # the loop's process is gone: finalise what we have
            if msg[0] == "close":
                break
            if reported:
                continue  # keep draining the pipe, write nothing
            try:
                if msg[0] == "batch":
                    write_batch(*msg[1:])
                elif msg[0] == "metadata":
                    writer.write_metadata(msg[1], msg[2])
            except Exception:
                if out.error is None:
                    raise
            report()
    finally:
        try:
            writer.close()
            out.finish()
        except Exception:
            if out.error is None:
                raise
        report()
        if out.error is not None:
            _end_damaged(out, out.reason(path))
        os.close(out.fd)
    try:
        outbox.send(("done", counts))
    except OSError:
        pass


@dataclass
class Recorder:
    """The loop's handle on the log: cheap appends, batches shipped every FLUSH_EVERY cycles.

    A write error in the writer, a writer that died or one that takes nothing for
    STUCK_WRITER_S is seen at a batch hand-off: `failed` says why (one line, naming the file),
    `on_failure` (the runner's stop request) is called once, and nothing more is shipped.
    """

    path: Path
    layout: CycleLayout
    metadata: dict[str, dict[str, str]]
    compression: str = "zstd"
    chunk_size: int = 1 << 20
    record_frames: bool = True
    flush_every: int = FLUSH_EVERY
    on_failure: Callable[[str], None] | None = None
    # lockstep: wait for room in the pipe (the writer paces a loop faster than it); realtime:
    # never wait: batches that do not fit queue in memory (at most MAX_BACKLOG_BYTES) and go
    # at the next hand-offs, so a writer stalled by the disk never holds up a cycle
    wait_for_writer: bool = True
    _frames: list = field(default_factory=list)
    _cycles: list = field(default_factory=list)
    _timings: list = field(default_factory=list)
    _events: list = field(default_factory=list)

    def __post_init__(self) -> None:
        ctx = mp.get_context("spawn")
        # two one-way OS pipes: batches out (enlarged, so a realtime loop rarely waits on it),
        # replies back (ready, failed, done, errors)
        inbox, self._conn = ctx.Pipe(duplex=False)
        self._replies, outbox = ctx.Pipe(duplex=False)
        self.failed = ""
        try:
            fcntl.fcntl(self._conn.fileno(), _F_SETPIPE_SZ, _PIPE_BYTES)
        except OSError:
            pass
        # the loop writes the pipe itself, non-blocking: it decides when to wait (see _write)
        os.set_blocking(self._conn.fileno(), False)
        self._proc = ctx.Process(
            target=_writer_main,
            args=(
                str(self.path),
                self.layout,
                self.metadata,
                self.compression,
                self.chunk_size,
                inbox,
                outbox,
                LOG_BYTES_LIMIT,
            ),
            name="ehs-bench-log-writer",
            daemon=False,
        )
        self._proc.start()
        inbox.close()
        outbox.close()
        self._closed = False
        self.written: dict[str, int] = {}
        self._out: deque[bytes] = deque()  # framed messages not yet in the pipe
        self._out_bytes = 0
        self._stalled_since = 0.0  # when the pipe last refused bytes with some waiting
        try:
            replies = self._replies
            reply = replies.recv() if replies.poll(READY_TIMEOUT_S) else ("error", "no answer")
        except (EOFError, OSError):
            self._proc.join(5)
            reply = (
                "error",
                f"it exited with code {self._proc.exitcode} (a script that starts "
                "runs needs an `if __name__ == '__main__':` guard: the writer process "
                "re-imports it)",
            )
        if reply[0] != "ready":
            self._conn.close()
            self._replies.close()
            self._proc.join(5)
            raise RecorderError(f"log writer did not start: {reply[1]}")

    def frame(self, msg: can.Message, is_tx: bool) -> None:  # the drivers' FrameTap
        if self.record_frames:
            self._frames.append(frame_record(msg, is_tx))

    def cycle(self, log_time_ns: int, values: tuple) -> None:
        self._cycles.append((log_time_ns, values))

    def timing(self, log_time_ns: int, values: tuple) -> None:
        self._timings.append((log_time_ns, values))
        if len(self._timings) >= self.flush_every:
            self.flush()

    def event(
        self,
        log_time_ns: int,
        t: float,
        cycle: int,
        kind: str,
        message: str,
        data: dict | None = None,
    ) -> None:
        ev: dict[str, Any] = {"t": t, "cycle": cycle, "kind": kind, "message": message}
        if data is not None:
            ev["data"] = data
        self._events.append((log_time_ns, ev))

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self.flush()
        self._send(("metadata", name, data))

    def flush(self) -> None:
        if self._frames or self._cycles or self._timings or self._events:
            batch = ("batch", self._frames, self._cycles, self._timings, self._events)
            self._frames, self._cycles, self._timings, self._events = [], [], [], []
            self._send(batch)

    def _fail(self, reason: str) -> None:
        if not self.failed:
            self.failed = f"log: {reason}"
            if self.on_failure is not None:
                self.on_failure(self.failed)

    def _reply(self) -> tuple | None:
        """The writer's next reply if one is waiting; a failure it reports is taken here."""
        try:
            if not self._replies.poll():
                return None
            reply = self._replies.recv()
        except (EOFError, OSError):
            self._proc.join(1)
            self._fail(f"the writer of {self.path} exited (code {self._proc.exitcode})")
            return None
        if reply[0] == "failed":
            self._fail(reply[1])
        return reply

    def _send(self, msg: tuple) -> None:
        """Ship to the writer, unless it has failed; never wait on it beyond STUCK_WRITER_S."""
        self._reply()
        if self.failed:
            return
        self._queue(msg)
        self._write(wait=self.wait_for_writer)

    def _queue(self, msg: tuple) -> None:
        """`msg` framed as multiprocessing's Connection frames it (the writer reads with
        recv), queued for `_write`."""
        buf = ForkingPickler.dumps(msg)
        self._out.append(_FRAME.pack(len(buf)) + buf)
        self._out_bytes += len(self._out[-1])

    def _write(self, wait: bool) -> bool:
        """Put queued bytes into the pipe (non-blocking writes). wait=False (realtime): only
        what the pipe takes now; the rest waits for the next hand-off, at most
        MAX_BACKLOG_BYTES of it. wait=True: until all is in, sleeping while the pipe is full.
        Either way a writer that took nothing for STUCK_WRITER_S while bytes waited, or one
        that died, is a failure (False)."""
        out, fd = self._out, self._conn.fileno()
        while out:
            head = out[0]
            try:
                k = os.write(fd, head)
            except BlockingIOError:
                k = 0
            except OSError:  # EPIPE: the writer is gone
                return self._gone()
            if k:
                self._out_bytes -= k
                if k == len(head):
                    out.popleft()
                else:
                    out[0] = head[k:]
                self._stalled_since = 0.0
                continue
            now = time.monotonic()
            if not self._proc.is_alive():
                return self._gone()
            if not self._stalled_since:
                self._stalled_since = now
            elif now - self._stalled_since > STUCK_WRITER_S:
                out.clear()
                self._fail(f"the writer of {self.path} took nothing for {STUCK_WRITER_S:g} s")
                return False
            if not wait:
                if self._out_bytes > MAX_BACKLOG_BYTES:
                    out.clear()
                    self._fail(
                        f"the writer of {self.path} fell more than "
                        f"{MAX_BACKLOG_BYTES >> 20} MiB behind"
                    )
                    return False
                return True
            select.select([], [fd], [], 0.05)  # wait for room
        return True

    def _gone(self) -> bool:
        self._out.clear()
        self._proc.join(1)
        self._fail(f"the writer of {self.path} exited (code {self._proc.exitcode})")
        return False

    def close(self, timeout: float = 120.0) -> None:
        """Ship what is left, have the writer finalise the file, wait for it. A writer that
        failed or died is not raised here: `failed` says so (the run's `log_error`)."""
        if self._closed:
            return
        self._closed = True
        try:
            self.flush()
            self._write(wait=True)  # what a realtime run left queued
            stuck = self.failed.endswith(f"took nothing for {STUCK_WRITER_S:g} s")
            if not stuck and self._proc.is_alive():
                self._queue(("close",))
                self._write(wait=True)
                deadline = time.monotonic() + timeout
                while self._replies.poll(max(0.0, deadline - time.monotonic())):
                    reply = self._reply()
                    if reply is None or reply[0] == "done":
                        self.written = reply[1] if reply is not None else {}
                        break
        except (OSError, EOFError):
            pass
        finally:
            self._conn.close()
            self._replies.close()
        self._proc.join(5 if self.failed else timeout)
        if self._proc.is_alive():  # hung: the writer ignores SIGTERM (the loop's signals)
            self._proc.kill()
            self._proc.join(5)
        if self._proc.exitcode != 0:  # e.g. killed: the file ends where it stopped
            self._fail(f"the writer of {self.path} exited (code {self._proc.exitcode})")

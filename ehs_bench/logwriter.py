"""The log writer process: batches from the loop in, a chunked, compressed, indexed MCAP out.

Writes through the Foxglove SDK's MCAP writer (Rust): about 1 us a message against 3.4 us for
the pure-Python mcap writer, which made the log the bench's bottleneck (benchmarks/bench_run.py
measures both). foxglove is imported in the writer process only (`writer_main`): the loop's
process never loads it.

A live view (`ehs-bench run --live`) is the SDK's Foxglove WebSocket server on the same
`foxglove.Context` as the MCAP writer: every message the writer logs also goes to the
connected clients, from this process, so the loop pays nothing for it.
"""

from __future__ import annotations

import os
import signal
import time
from collections.abc import Callable
from typing import Any, Protocol, cast

from ehs_bench import __version__
from ehs_bench.logfile import LogFile, end_damaged
from ehs_bench.logformat import (
    CDR_HEADER,
    ETHERCAT_SCHEMA,
    ETHERCAT_SCHEMA_NAME,
    EVENT_SCHEMA,
    EVENT_SCHEMA_NAME,
    FRAME_ENTRY,
    FRAME_STAMP,
    FRAME_TAIL,
    FRAMES_SCHEMA,
    FRAMES_SCHEMA_NAME,
    MESSAGE_ENCODING,
    SCHEMA_ENCODING,
    TIMING,
    TOPIC_CYCLE,
    TOPIC_ETHERCAT,
    TOPIC_EVENTS,
    TOPIC_FRAMES,
    TOPIC_TIMING,
    CycleLayout,
    encode_event,
    frames_head,
)

Log = Callable[[bytes, int, None], None]  # a channel's log(data, log_time_ns, None)
LIVE_DRAIN_S = 0.5  # --live: what the server is given at the end to send its last messages


class Connection(Protocol):
    """One end of a multiprocessing pipe, as the writer uses it."""

    def recv(self) -> Any: ...
    def send(self, obj: Any) -> None: ...


def _channel(foxglove: Any, ctx: Any, topic: str, name: str, schema: str) -> Log:
    """A CDR channel with its ros2msg schema; returns its fastest log function, called as
    log(data, log_time_ns, None)."""
    ch = foxglove.Channel(
        topic,
        schema=foxglove.Schema(name=name, encoding=SCHEMA_ENCODING, data=schema.encode()),
        message_encoding=MESSAGE_ENCODING,
        context=ctx,
    )
    # Channel.log type-checks every message in Python; its native `base.log` takes bytes
    # as they are and is twice as fast. Fall back to the public method if that changes.
    base = getattr(ch, "base", None)
    if base is not None and hasattr(base, "log"):
        return cast(Log, base.log)
    return lambda data, log_time, _: ch.log(data, log_time=log_time)


class _Session:
    """An open log: its channels, encoders, message counts and the first write error."""

    def __init__(
        self,
        foxglove: Any,
        ctx: Any,
        writer: Any,
        out: LogFile,
        path: str,
        layout: CycleLayout,
        link: str = "can",
    ) -> None:
        self.writer, self.out, self.path = writer, out, path
        # the link's traffic: /can/frames, or (EtherCAT) /ethercat/frames instead
        self.ethercat = link == "ethercat"
        if self.ethercat:
            self.link_topic = TOPIC_ETHERCAT
            self.frames = _channel(
                foxglove, ctx, TOPIC_ETHERCAT, ETHERCAT_SCHEMA_NAME, ETHERCAT_SCHEMA
            )
        else:
            self.link_topic = TOPIC_FRAMES
            self.frames = _channel(foxglove, ctx, TOPIC_FRAMES, FRAMES_SCHEMA_NAME, FRAMES_SCHEMA)
        self.cycles = _channel(foxglove, ctx, TOPIC_CYCLE, layout.name, layout.schema())
        self.timings = _channel(foxglove, ctx, TOPIC_TIMING, TIMING.name, TIMING.schema())
        self.events = _channel(foxglove, ctx, TOPIC_EVENTS, EVENT_SCHEMA_NAME, EVENT_SCHEMA)
        self.cycle_size = layout.body.size
        self.heads: dict[int, bytes] = {}  # frames_head by frame count
        self.counts = dict.fromkeys((self.link_topic, TOPIC_CYCLE, TOPIC_TIMING, TOPIC_EVENTS), 0)
        self.reported = False

    def write_batch(
        self,
        frames: bytes,
        groups: list[int],
        cycle_ns: list[int],
        cycles: bytes,
        timing_ns: list[int],
        timings: bytes,
        events: list,
    ) -> None:
        """A batch from the Recorder: packed bodies, sliced into messages here (`groups`: per
        message its frame entries, or on EtherCAT its exchange's bytes)."""
        frames_ch, heads, entry = self.frames, self.heads, FRAME_ENTRY.size
        stamp, mv = FRAME_STAMP.unpack_from, memoryview(frames)
        hdr = CDR_HEADER
        off = 0
        if self.ethercat:
            for k in groups:
                end = off + k
                frames_ch(hdr + mv[off:end], int(stamp(frames, off)[0] * 1e9), None)
                off = end
            link_messages = len(groups)
        else:
            for k in groups:
                end = off + k * entry
                head = heads.get(k)
                if head is None:
                    head = heads[k] = frames_head(k)
                # CDR ends at the last entry's data: its padding is left off
                frames_ch(head + mv[off : end - FRAME_TAIL], int(stamp(frames, off)[0] * 1e9), None)
                off = end
            link_messages = off // entry
        for ch, stamps, bodies, size in (
            (self.cycles, cycle_ns, cycles, self.cycle_size),
            (self.timings, timing_ns, timings, TIMING.body.size),
        ):
            mv = memoryview(bodies)
            for ns, a in zip(stamps, range(0, len(bodies), size), strict=True):
                ch(hdr + mv[a : a + size], ns, None)
        for ns, ev in events:
            self.events(encode_event(ev), ns, None)
        counts = self.counts
        counts[self.link_topic] += link_messages
        counts[TOPIC_CYCLE] += len(cycle_ns)
        counts[TOPIC_TIMING] += len(timing_ns)
        counts[TOPIC_EVENTS] += len(events)

    def report(self, outbox: Connection) -> None:
        """Tell the loop the first write error, once."""
        if self.out.error is not None and not self.reported:
            self.reported = True
            try:
                outbox.send(("failed", self.out.reason(self.path)))
            except OSError:
                pass

    def serve(self, inbox: Connection, outbox: Connection) -> None:
        """Write batches until 'close' or the pipe closes; after a write error, keep reading
        the pipe (so the loop never waits on it) but write nothing."""
        while True:
            try:
                msg = inbox.recv()
            except (EOFError, OSError):
                break  # the loop's process is gone: finalise what we have
            if msg[0] == "close":
                break
            if self.reported:
                continue  # keep draining the pipe, write nothing
            try:
                if msg[0] == "batch":
                    self.write_batch(*msg[1:])
                elif msg[0] == "metadata":
                    self.writer.write_metadata(msg[1], msg[2])
            except Exception:
                if self.out.error is None:
                    raise
            self.report(outbox)

    def finish(self, outbox: Connection) -> None:
        """Finalise the file; a damaged one is ended at its last whole record."""
        out = self.out
        try:
            self.writer.close()
            out.finish()
        except Exception:
            if out.error is None:
                raise
        self.report(outbox)
        if out.error is not None:
            end_damaged(out, out.reason(self.path))
        os.close(out.fd)


def writer_main(
    path: str,
    layout: CycleLayout,
    metadata: dict,
    compression: str,
    chunk_size: int,
    inbox: Connection,
    outbox: Connection,
    limit: int | None = None,
    live: tuple[str, int] | None = None,
    level: int = 0,
    link: str = "can",
) -> None:
    """The writer process: receive batches until 'close' or the pipe closes, then finalise.

    `link`: "can" logs the frames on /can/frames, "ethercat" the exchanges on /ethercat/frames.

    `live` (host, port): also serve the log's channels over the Foxglove WebSocket protocol
    until the file is finalised; the ready reply carries the port bound (port 0: any free).

    A write error (a full disk, an I/O error) is sent to the loop once as ("failed", reason);
    the writer then writes nothing more but keeps reading the pipe (so the loop never waits
    on it), and at the end keeps what was written readable (`end_damaged`).
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the loop handles Ctrl-C and closes us
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    import foxglove  # here, not at the top: the loop's process never loads it
    from foxglove.mcap import MCAPCompression, MCAPWriteOptions

    ctx = foxglove.Context()
    options = MCAPWriteOptions(
        compression={"zstd": MCAPCompression.Zstd, "lz4": MCAPCompression.Lz4, "none": None}[
            compression
        ],
        chunk_size=chunk_size,
        profile="ehs-bench",
        # one thread: the loop has the other core (zstd's own threads would take it)
        compression_threads=0,
        compression_level=level,  # zstd's; 0: its default (3)
    )
    signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # a file size limit: an error, not death
    try:
        out = LogFile(path, limit)
    except OSError as exc:
        outbox.send(("error", f"cannot create {path}: {exc.strerror or exc}"))
        return
    try:
        writer = foxglove.open_mcap(out, context=ctx, writer_options=options)
    except Exception as exc:  # noqa: BLE001 - reported to the loop, which names the path
        outbox.send(("error", out.reason(path) or f"cannot create {path}: {exc}"))
        os.close(out.fd)
        return
    session = _Session(foxglove, ctx, writer, out, path, layout, link)
    try:
        writer.write_metadata("writer", {"library": f"ehs-bench {__version__}"})
        for name, data in metadata.items():
            writer.write_metadata(name, data)
    except Exception as exc:  # noqa: BLE001 - a full disk from the start: nothing is run
        outbox.send(("error", out.reason(path) or f"cannot write {path}: {exc}"))
        end_damaged(out, out.reason(path) or str(exc))
        os.close(out.fd)
        return
    server = None
    if live is not None:
        try:
            server = foxglove.start_server(
                name=f"ehs-bench {__version__}", host=live[0], port=live[1], context=ctx
            )
        except Exception as exc:  # noqa: BLE001 - reported to the loop: nothing is run
            outbox.send(("error", f"--live {live[0]}:{live[1]}: cannot serve there: {exc}"))
            writer.close()
            os.close(out.fd)
            return
    outbox.send(("ready", server.port if server is not None else None))
    try:
        session.serve(inbox, outbox)
    finally:
        session.finish(outbox)
        if server is not None:
            # the server sends to its clients from its own threads: a moment for the last
            # messages to leave before it closes the connections (the SDK has no flush)
            time.sleep(LIVE_DRAIN_S)
            server.stop()
    try:
        outbox.send(("done", session.counts))
    except OSError:
        pass

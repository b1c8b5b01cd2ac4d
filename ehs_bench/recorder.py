"""The loop's side of the MCAP log of a run, written by a separate process so the loop never
waits on the disk.

The loop side (`Recorder`) packs each cycle, its timing and every frame into CDR bodies with
structs compiled once from the layouts (`ehs_bench.logformat`), and ships them in batches over a
pipe as a few byte strings: cheaper for the loop than building tuples and pickling them, and
the writer process (`ehs_bench.logwriter.writer_main`) only slices and logs them into a
chunked, compressed, indexed MCAP file with a ros2msg schema for every channel, so Foxglove and
the mcap readers open it. A separate process rather than a thread keeps compression off the
loop's GIL (a writer thread can delay a 1 kHz cycle by a whole interpreter switch interval). If
the loop's process dies, the writer sees the pipe close and still finalises the file
(`ehs_bench.logfile`).

What it keeps: every cycle, or every `cycle_every`-th (`log.cycle_every`); every frame
(`frames="all"`), none, or (`"around_trips"`) a ring of the last `frames_window_s` of frames
that is written when a safety rule fires, with the frames of the window after it.

The link's traffic: over CAN (`link="can"`) the frames of a cycle, one /can/frames message;
over EtherCAT (`link="ethercat"`) every process-data exchange, one /ethercat/frames message
each (`Recorder.exchange`), and no /can/frames channel. Both go through the same `frames`
modes and the same around_trips ring: a packed frame entry and a packed exchange both start
with their bus stamp.
"""

from __future__ import annotations

import fcntl
import math
import multiprocessing as mp
import os
import select
import struct
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from multiprocessing.reduction import ForkingPickler
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ehs_bench.logformat import (
    FRAME_ENTRY,
    FRAME_STAMP,
    TIMING,
    TIMING_FIELDS,
    TOPIC_CYCLE,
    TOPIC_ETHERCAT,
    TOPIC_EVENTS,
    TOPIC_FRAMES,
    TOPIC_TIMING,
    CycleLayout,
    exchange_body,
)
from ehs_bench.logwriter import writer_main

if TYPE_CHECKING:
    import can

__all__ = [
    "TIMING_FIELDS",
    "TOPIC_CYCLE",
    "TOPIC_ETHERCAT",
    "TOPIC_EVENTS",
    "TOPIC_FRAMES",
    "TOPIC_TIMING",
    "CycleLayout",
    "Recorder",
    "RecorderError",
]
FRAMES_MODES = ("all", "none", "around_trips")
LINKS = ("can", "ethercat")  # the link's traffic: /can/frames or /ethercat/frames
_RULE_EVENTS = frozenset(("trip", "warning"))  # a safety rule fired: around_trips writes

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


def _stamp(record: bytes) -> float:
    """The bus timestamp a packed frame entry or exchange starts with."""
    return float(FRAME_STAMP.unpack_from(record)[0])


def _writer_context() -> mp.context.SpawnContext | mp.context.ForkServerContext:
    """Where writer processes come from: a fork server (started once per bench process, the
    writer's modules preloaded in it) forks each in about 10 ms, where spawning one re-imports
    Python, numpy and the MCAP writer (0.2-0.5 s a run: most of a short run's wall time, and of
    a sweep's). Like spawn, nothing of the bench's own state is inherited; a writer forked
    from it outlives the bench (it finalises the log when the bench dies). Spawn where the
    platform has no fork server."""
    if "forkserver" not in mp.get_all_start_methods():
        return mp.get_context("spawn")
    ctx = mp.get_context("forkserver")
    ctx.set_forkserver_preload(["ehs_bench.logwriter", "foxglove"])
    return ctx


class Batcher:
    """The loop side of the log: a cycle, its timing and every frame (or EtherCAT exchange)
    packed into CDR bodies as they come (structs compiled once from the layouts), shipped as
    batches of a few byte strings every `flush_every` cycles through `_send` (the Recorder's
    pipe)."""

    layout: CycleLayout
    link: str  # LINKS
    frames: str  # FRAMES_MODES
    frames_window_s: float  # around_trips: the frames kept before and after a rule fires
    cycle_every: int  # keep every Nth cycle on /bench/cycle and /bench/timing
    flush_every: int

    def _init_batches(self) -> None:
        if self.frames not in FRAMES_MODES:
            raise ValueError(
                f"frames must be one of {', '.join(FRAMES_MODES)}, not {self.frames!r}"
            )
        if self.link not in LINKS:
            raise ValueError(f"link must be one of {', '.join(LINKS)}, not {self.link!r}")
        if self.cycle_every < 1:
            raise ValueError(f"cycle_every must be >= 1, not {self.cycle_every}")
        self._pack_cycle = self.layout.body.pack
        self._pack_timing = TIMING.body.pack
        self._pack_frame = FRAME_ENTRY.pack
        # CAN frames on a CAN link only, exchanges on an EtherCAT link only
        self._record_frames = self.frames != "none" and self.link == "can"
        self._record_exchanges = self.frames != "none" and self.link == "ethercat"
        # packed records, each starting with its bus stamp: FRAME_ENTRY entries (can) or
        # exchange bodies (ethercat)
        self._frames: list[bytes] = []
        # per message: how many entries (a /can/frames message) or bytes (an exchange's)
        self._groups: list[int] = []
        self._cut_at = 0  # frames before this index are in a group already
        self._cycle_ns: list[int] = []
        self._cycles: list[bytes] = []  # packed cycle bodies
        self._timing_ns: list[int] = []
        self._timings: list[bytes] = []
        self._events: list[tuple[int, dict[str, Any]]] = []
        self._since_flush = 0  # cycles since the last batch
        # cycle_every: the cycle of the last event (kept whatever its number), and the last
        # cycle not kept with its timing, [ns, body, ns, body] (the stop event brings it in)
        self._event_cycle = -1
        self._held: list[Any] = []
        # around_trips: batches of records (last timestamp, records, groups), the newest last;
        # the bus time until which frames are written (a rule fired); the ring's batches of
        # the window before a rule fired, to go out with the next batch
        self._ring: deque[tuple[float, bytes, list[int]]] = deque()
        self._open_until = -math.inf
        self._release: list[tuple[bytes, list[int]]] = []

    def _send(self, msg: tuple) -> None:
        raise NotImplementedError

    def frame(self, msg: can.Message, is_tx: bool) -> None:  # the drivers' FrameTap
        if self._record_frames:
            self._frames.append(
                self._pack_frame(
                    msg.timestamp,
                    msg.arbitration_id,
                    msg.dlc & 0xFF,  # a valid one is at most 64: never a struct error here
                    is_tx,
                    msg.is_extended_id,
                    msg.is_remote_frame,
                    msg.is_error_frame,
                    msg.data,  # CAN FD: its first 8 bytes (the bench's links are classic CAN)
                )
            )

    def exchange(self, stamp: float, sent: bytes, received: bytes, wkc: int, expected: int) -> None:
        """One EtherCAT process-data exchange (the drivers' `exchanged`): the bus stamp [s],
        the output image sent, the input image received (empty: none), the working counter
        (negative: the frame was lost) and the expected one; a /ethercat/frames message of
        its own, kept as `frames` keeps frames."""
        if self._record_exchanges:
            body = exchange_body(stamp, sent, received, wkc, expected)
            self._frames.append(body)
            self._groups.append(len(body))
            self._cut_at += 1  # a message already: `_cut` has nothing to group
        elif self.link != "ethercat":
            raise ValueError("an EtherCAT exchange given to the recorder of a CAN log")

    def _cut(self) -> None:
        """The frames since the last cut become one /can/frames message."""
        n = len(self._frames)
        if n != self._cut_at:
            self._groups.append(n - self._cut_at)
            self._cut_at = n

    def _kept(self, n: int) -> bool:
        """cycle_every: every Nth cycle, and the one an event was logged in (a trip, a fault)."""
        return self.cycle_every == 1 or n % self.cycle_every == 0 or n == self._event_cycle

    def cycle(self, log_time_ns: int, values: tuple) -> None:
        """A cycle's values in the layout's order; the frames since the last cycle are its
        frames (SYNC, the answers, the setpoint)."""
        self._cut()
        self._since_flush += 1
        body = self._pack_cycle(*values)  # first: a value it refuses leaves the batch whole
        if self._kept(values[1]):
            self._cycle_ns.append(log_time_ns)
            self._cycles.append(body)
            self._held = []
        else:
            self._held = [log_time_ns, body]

    def timing(self, log_time_ns: int, values: tuple) -> None:
        body = self._pack_timing(*values)
        if self._kept(values[1]):
            self._timing_ns.append(log_time_ns)
            self._timings.append(body)
        elif len(self._held) == 2:
            self._held += [log_time_ns, body]
        if self._since_flush >= self.flush_every:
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
        if kind == "stop" and len(self._held) == 4:  # cycle_every: the run's last cycle
            c_ns, c_body, t_ns, t_body = self._held
            self._cycle_ns.append(c_ns)
            self._cycles.append(c_body)
            self._timing_ns.append(t_ns)
            self._timings.append(t_body)
            self._held = []
        self._events.append((log_time_ns, ev))
        self._event_cycle = cycle
        if kind in _RULE_EVENTS and self.frames == "around_trips":
            self._fired()

    def _fired(self) -> None:
        """A rule fired: the ring's frames of the window before it go out with the next batch
        (not from here: the loop is between the verdict and the setpoint that carries it),
        and the frames of the window after it."""
        if self._frames:
            last = _stamp(self._frames[-1])
        else:
            last = self._ring[-1][0] if self._ring else -math.inf
        was_open = self._open_until >= last
        self._open_until = last + self.frames_window_s
        if not was_open:
            since = last - self.frames_window_s
            self._release += [(e, g) for newest, e, g in self._ring if newest >= since]
            self._ring.clear()

    def flush(self) -> None:
        self._cut()
        self._since_flush = 0
        frames, groups = b"".join(self._frames), self._groups
        if self._frames:
            last = _stamp(self._frames[-1])
            self._frames, self._groups, self._cut_at = [], [], 0
            if self.frames == "around_trips" and not self._keep(frames, groups, last):
                frames, groups = b"", []
        if self._release:  # around_trips: the window before a rule fired, before these
            frames = b"".join([*(e for e, _ in self._release), frames])
            groups = [k for _, g in self._release for k in g] + groups
            self._release = []
        if groups or self._cycles or self._timings or self._events:
            batch = (
                "batch",
                frames,
                groups,
                self._cycle_ns,
                b"".join(self._cycles),
                self._timing_ns,
                b"".join(self._timings),
                self._events,
            )
            self._cycle_ns, self._cycles, self._timing_ns, self._timings = [], [], [], []
            self._events = []
            self._send(batch)

    def _keep(self, frames: bytes, groups: list[int], last: float) -> bool:
        """around_trips: whether these records (the last stamped `last`) go out now (a rule
        fired within the window before them); if not, they join the ring, which keeps the
        last frames_window_s."""
        if self._open_until >= _stamp(frames):  # the window covers some
            return True
        ring = self._ring
        ring.append((last, frames, groups))
        while ring and ring[0][0] < last - self.frames_window_s:
            ring.popleft()
        return False


@dataclass
class Recorder(Batcher):
    """The loop's handle on the log: cheap appends, batches shipped every FLUSH_EVERY cycles.

    A write error in the writer, a writer that died or one that takes nothing for
    STUCK_WRITER_S is seen at a batch hand-off: `failed` says why (one line, naming the file),
    `on_failure` (the runner's stop request) is called once, and nothing more is shipped.
    """

    path: Path
    layout: CycleLayout
    metadata: dict[str, dict[str, str]]
    compression: str = "zstd"
    compression_level: int = 0  # zstd's level (0: its default, 3)
    chunk_size: int = 1 << 20
    frames: str = "all"  # FRAMES_MODES
    frames_window_s: float = 5.0  # around_trips: the frames kept before and after a rule fires
    cycle_every: int = 1  # keep every Nth cycle on /bench/cycle and /bench/timing
    flush_every: int = FLUSH_EVERY
    on_failure: Callable[[str], None] | None = None
    # lockstep: wait for room in the pipe (the writer paces a loop faster than it); realtime:
    # never wait: batches that do not fit queue in memory (at most MAX_BACKLOG_BYTES) and go
    # at the next hand-offs, so a writer stalled by the disk never holds up a cycle
    wait_for_writer: bool = True
    # (host, port): the writer also serves the log's channels to Foxglove clients (--live);
    # `live_port` is the port it bound (port 0: any free one)
    live: tuple[str, int] | None = None
    # the link whose traffic is logged (LINKS): CAN frames through `frame` on /can/frames, or
    # EtherCAT exchanges through `exchange` on /ethercat/frames (no /can/frames channel then)
    link: str = "can"

    def __post_init__(self) -> None:
        self._init_batches()
        ctx = _writer_context()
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
            target=writer_main,
            args=(
                str(self.path),
                self.layout,
                self.metadata,
                self.compression,
                self.chunk_size,
                inbox,
                outbox,
                LOG_BYTES_LIMIT,
                self.live,
                self.compression_level,
                self.link,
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
            reply: tuple[Any, ...] = (
                replies.recv() if replies.poll(READY_TIMEOUT_S) else ("error", "no answer")
            )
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
        self.live_port: int | None = reply[1] if len(reply) > 1 else None

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        self.flush()
        self._send(("metadata", name, data))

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

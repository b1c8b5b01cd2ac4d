"""Reading a run's MCAP log back: per-signal numpy arrays, metadata, events.

One reader, the `mcap` library's, in two ways (ehs_bench.logread.mcapfile): a finished file
through its summary's indexes (`SeekingReader`), a file without a summary (a writer that
never finished it) with the library's `StreamReader`. Chunks are read, decompressed and
CRC-checked by the library; from each, the /bench/cycle and /bench/timing messages are found
through the chunk's message index and decoded as one JSON array, and their values go
straight into per-signal arrays (ehs_bench.logread.table; preallocated from the summary's
message counts when the file has them, grown by doubling when not). So a long log is held
once, as arrays, and one chunk's JSON at a time; /can/frames is skipped without being parsed,
and of /ethercat/frames (an EtherCAT run) only the working counters are read, to count the
exchanges lost and those with a wrong count (`RunLog.exchanges`).

Hand-written, because the library cannot do it (or not at a usable speed; the reasons and
figures are in mcapfile's docstring): picking a chunk's wanted messages by its message index,
and saying where and why a file without a summary ends. A file whose writer never finished
it (the whole bench killed) ends in the chunk the writer had open, or between two records:
every complete chunk is read and `RunLog.integrity` says what was missing. The writer puts
every record but its open chunk on the disk whole (ehs_bench.logfile.LogFile), so a file
that ends inside any other record before the data-end record was cut short after it was
written; that, a corrupted chunk (bad compression or CRC) or a file that is not MCAP raises
`LogError` with one line naming the file, unless `salvage=True` asks for what precedes the
damage.
"""

from __future__ import annotations

import os
from collections.abc import Collection
from pathlib import Path

from ehs_bench.logformat import TOPIC_CYCLE, TOPIC_ETHERCAT, TOPIC_TIMING
from ehs_bench.logread.mcapfile import (
    MAGIC,
    Sink,
    op_name,
    read_indexed,
    read_stream,
    read_summary,
)
from ehs_bench.logread.runlog import LogError, LogIntegrity, RunLog

__all__ = ["MAGIC", "LogError", "LogIntegrity", "RunLog", "read_log"]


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
        reader, summary, summary_note = read_summary(f, size)
        counts: dict[str, int] | None = None
        if summary is not None and summary.statistics is not None:
            counts = {}
            for cid, n in summary.statistics.channel_message_counts.items():
                ch = summary.channels.get(cid)
                if ch is not None:
                    counts[ch.topic] = counts.get(ch.topic, 0) + n
        sink = Sink(path, counts or {}, t_range, signals)
        if (
            reader is not None
            and summary is not None
            and counts is not None
            and summary.chunk_indexes
        ):
            end, damage = read_indexed(f, reader, summary, sink, salvage)
        else:
            f.seek(len(MAGIC))
            end, damage = read_stream(f, size, sink, salvage)
    log = RunLog(
        path,
        sink.metadata,
        sink.tables[TOPIC_CYCLE].arrays(),
        sink.tables[TOPIC_TIMING].arrays(),
        sink.events,
        exchanges=sink.exchanges,
    )
    if end == "complete" and counts is not None and t_range is None:
        read = {topic: table.n for topic, table in sink.tables.items()}
        if sink.exchanges is not None:
            read[TOPIC_ETHERCAT] = sink.exchanges["logged"]
        for topic, n in read.items():
            if n != counts.get(topic, 0):
                raise LogError(
                    f"{path}: corrupted: {n} {topic} messages read, its summary says "
                    f"{counts.get(topic, 0)}"
                )
    log.integrity = _integrity(log, sink, size, counts is not None, end, damage, summary_note)
    return log


def _integrity(
    log: RunLog, sink: Sink, size: int, summary: bool, end: str, damage: str, summary_note: str
) -> LogIntegrity:
    """How much of the file was read and, unless all of it, one sentence saying what was
    missing (`end`: how the data section ended, see mcapfile.read_stream)."""
    complete = end == "complete" and summary
    data_whole = end == "complete"
    skipped = 0 if complete or data_whole else size - sink.read_to
    notes = []
    if not complete:
        error = sink.metadata.get("log_error", {}).get("error")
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
                f"the file ends after a {op_name(sink.last_op)} record, before its data-end "
                "record: its writer stopped between two records (was the run killed?), or a "
                "cut fell exactly there"
            )
        notes.append(
            "the summary section was missing"
            if not summary
            else "the summary section was there but the data section is incomplete"
        )
        if summary_note:
            notes.append(summary_note)
        n = len(next(iter(log.cycles.values()), ()))
        notes.append(
            f"recovered {n} cycles from {sink.chunks} complete chunks"
            + (f"; the last {skipped} bytes were not read" if skipped else "")
        )
    return LogIntegrity(
        complete=complete,
        summary_section=summary,
        chunks=sink.chunks,
        file_bytes=size,
        skipped_bytes=skipped,
        note="; ".join(notes),
    )

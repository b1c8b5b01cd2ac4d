"""A run's raw link traffic out of its MCAP log: the CAN frames (/can/frames) to Vector ASC or
BLF or python-can CSV files with python-can's own writers, or played back onto a python-can bus;
an EtherCAT run's process-data exchanges (/ethercat/frames) to pcap or CSV (`export_ethercat`).

Each logged frame becomes a `can.Message` with its bus timestamp, id, extended/remote/error
flags, dlc, data, and `is_rx` from the logged direction (`rx`: the bench received it, i.e. the
rig sent it; `tx`: the bench sent it). Frames are streamed in the order they were logged, so a
long log is never held in memory.

What each format keeps (python-can 4.6):

- ASC: timestamps relative to the first frame, rounded to 1 us (the header's date gives the
  absolute start to the millisecond; ASCReader(relative_timestamp=False) adds it back), id,
  extended and remote flags, dlc, data, direction (Rx/Tx). An error frame is written as an
  `ErrorFrame` event: only its time is kept (id, dlc, data, direction are not).
- BLF: absolute timestamps to 1 ns (the start truncated to the millisecond in the header
  plus a nanosecond offset), id, flags, dlc, data, direction; an error frame keeps its id,
  extended flag, dlc and data, but not its direction.
- CSV: exact timestamps (repr), id, flags, dlc, data; no direction (the format has no column).
- CSV through a DBC (`dbc=`, e.g. one `ehs-bench export-dbc` wrote): one row per frame with
  its exact timestamp, id, flags, direction, data in hex, the DBC message's name and one
  column per signal (`MESSAGE.SIGNAL`, in the DBC's order): values scaled to their units,
  value-table entries by name, blank for the other messages' signals. A frame the DBC has no
  message for (or a payload of another length than its message's) keeps only its raw hex.

A remote frame carries its dlc and no data in every format (python-can's Message drops data
on remote frames).

An EtherCAT log has no CAN frames: its exchanges go to

- pcap (classic libpcap, microsecond stamps, LINKTYPE_ETHERNET), which Wireshark dissects as
  EtherCAT: per exchange the frame the master sent and, unless it was lost, the one that came
  back. The frames are rebuilt from the logged process image, not captured: the log holds the
  output and input images and the working counters, so each frame is the one SOEM sends for
  the bench's single-group image (`ethercat_frame`): broadcast destination, source
  01:01:01:01:01:01 (the reply's with the locally administered bit set, 03:..., as the first
  ESC returns it), EtherType 0x88A4, one LRW datagram at logical address 0 over outputs then
  inputs, index 0, working counter 0 out and the logged one back. Not recorded, so not
  rebuilt: the datagram index SOEM used, the input bytes the outgoing frame carried (SOEM
  sends the inputs it last received, which the slaves overwrite: written as zeros), the input
  bytes of a reply with a wrong working counter (the drivers log none: zeros), the reply's own
  arrival time (it gets the exchange's stamp) and the padding of a frame shorter than
  Ethernet's 60 bytes (zeros). The drivers configure no distributed
  clocks (no config_dc; the ESIs declare none), so SOEM's frame holds no second datagram (the
  FRMW of the reference clock's time) and none is rebuilt.
- CSV: one row per exchange, t (repr), wkc, expected, sent and received in hex.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import gc
import json
import math
import os
import struct
import tempfile
import time
from array import array
from collections.abc import Iterator
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any, Literal

import can
import numpy as np
from mcap.reader import make_reader

from drivers.dbc import DbcError, FrameDecoder, load_dbc
from ehs_bench.bench import close_bus
from ehs_bench.core.loading import ConfigError
from ehs_bench.logformat import TOPIC_ETHERCAT, TOPIC_FRAMES, decode_exchange, decode_frames
from ehs_bench.logread import LogError

__all__ = [
    "FORMATS",
    "ExportResult",
    "PlaybackResult",
    "count_frames",
    "ethercat_frame",
    "export",
    "export_ethercat",
    "iter_exchanges",
    "iter_frames",
    "parse_bus",
    "to_bus",
]

Format = Literal["asc", "blf", "csv"]
FORMATS: dict[str, type[can.io.generic.MessageWriter]] = {
    "asc": can.ASCWriter,
    "blf": can.BLFWriter,
    "csv": can.CSVWriter,
}
SPIN_S = 300e-6  # to_bus: sleep until this long before a frame's time, then spin (as pacing)


# -- reading /can/frames -------------------------------------------------------------------
_U32 = struct.Struct("<I")  # a CDR /can/frames message's frame count, after its header


def _open(path: Path) -> Any:
    try:
        return open(path, "rb")  # noqa: SIM115 - the callers close it
    except OSError as exc:
        raise LogError(f"{path}: cannot open: {exc.strerror}") from None


def _summary(path: Path) -> Any:
    """A finished log's summary; LogError if it is not a finished MCAP log."""
    with _open(path) as f:
        try:
            summary = make_reader(f).get_summary()
        except Exception as exc:  # noqa: BLE001 - the mcap reader raises many kinds
            raise LogError(
                f"{path}: not a readable MCAP log ({type(exc).__name__}: {exc})"
            ) from None
    if summary is None or summary.statistics is None:
        raise LogError(f"{path}: the log has no summary section (was the run killed?)")
    return summary


def _frames_summary(path: Path, topic: str = TOPIC_FRAMES) -> tuple[list[int], str, int]:
    """The channel ids of `topic` (/can/frames) in a finished log, their encoding, their
    message count; LogError if there are none, or if it is not a finished MCAP log."""
    summary = _summary(path)
    ids = [c for c, ch in summary.channels.items() if ch.topic == topic]
    n = sum(summary.statistics.channel_message_counts.get(c, 0) for c in ids)
    if n == 0 and topic == TOPIC_FRAMES:
        if any(ch.topic == TOPIC_ETHERCAT for ch in summary.channels.values()):
            raise LogError(
                f"{path}: is the log of an EtherCAT run: no CAN frames, its exchanges are on "
                f"{TOPIC_ETHERCAT} (`ehs-bench export LOG OUT.pcap` writes them)"
            )
    if n == 0:
        raise LogError(f"{path}: no frames on {topic} (was the run's log.frames none?)")
    return ids, summary.channels[ids[0]].message_encoding, n


def link_of(log_path: Path | str) -> str:
    """ "ethercat" for the log of a run over EtherCAT (its /ethercat/frames channel, or, with
    log.frames none, its rig's bus.interface), else "can"; LogError if it is not a finished
    MCAP log."""
    path = Path(log_path)
    summary = _summary(path)
    if any(ch.topic == TOPIC_ETHERCAT for ch in summary.channels.values()):
        return "ethercat"
    if any(ch.topic == TOPIC_FRAMES for ch in summary.channels.values()):
        return "can"
    with _open(path) as f:
        try:
            for m in make_reader(f).iter_metadata():
                if m.name == "config" and "rig" in m.metadata:
                    bus = json.loads(m.metadata["rig"]).get("bus", {})
                    return "ethercat" if bus.get("interface") == "ethercat" else "can"
        except Exception:  # noqa: BLE001 - no readable config: taken as CAN, as before
            pass
    return "can"


def count_frames(log_path: Path | str) -> int:
    """How many frames the log recorded; LogError if none, or if it is not a finished log."""
    path = Path(log_path)
    _, encoding, n = _frames_summary(path)
    if encoding == "json":  # a log written before CDR: a message a frame
        return n
    return sum(_U32.unpack_from(data, 4)[0] for data in _frame_messages(path))


def _frame_messages(path: Path, topic: str = TOPIC_FRAMES) -> Iterator[bytes]:
    """The payloads on `topic` (/can/frames) in file order; LogError (one line) if the library
    cannot read the file through (a corrupted chunk)."""
    with _open(path) as f:
        reader = make_reader(f)
        try:
            for _, _, message in reader.iter_messages(topics=[topic], log_time_order=False):
                yield message.data
        except Exception as exc:  # noqa: BLE001 - the mcap reader raises many kinds
            raise LogError(
                f"{path}: cannot read {topic} through ({type(exc).__name__}: {exc}); "
                "`ehs-bench replay --salvage` reads what precedes the damage"
            ) from None


def _message(d: dict[str, Any]) -> can.Message:
    return can.Message(
        timestamp=d["timestamp"],
        arbitration_id=d["id"],
        is_extended_id=bool(d.get("extended", False)),
        is_remote_frame=bool(d.get("remote", False)),
        is_error_frame=bool(d.get("error", False)),
        dlc=d["dlc"],
        data=bytes.fromhex(d["data"]),
        is_rx=d["direction"] == "rx",
    )


def _cdr_messages(data: bytes, only_rx: bool) -> Iterator[can.Message]:
    """The frames of one CDR /can/frames message (FRAME_ENTRY entries)."""
    for e in decode_frames(data).tolist():
        ts, cob, dlc, tx, ext, rtr, err, payload = e
        if only_rx and tx:
            continue
        yield can.Message(
            timestamp=ts,
            arbitration_id=cob,
            is_extended_id=ext,
            is_remote_frame=rtr,
            is_error_frame=err,
            dlc=dlc,
            data=b"" if rtr else bytes(payload[: min(dlc, 8)]),
            is_rx=not tx,
        )


def iter_frames(log_path: Path | str, *, only_rx: bool = False) -> Iterator[can.Message]:
    """The logged frames as `can.Message`s, in the order they were logged (`is_rx`: the bench
    received the frame, i.e. the rig sent it). `only_rx`: only those."""
    path = Path(log_path)
    _, encoding, _ = _frames_summary(path)  # the channel exists, and the log is finished
    for data in _frame_messages(path):
        try:
            if encoding != "json":
                yield from _cdr_messages(data, only_rx)
                continue
            d = json.loads(data)
            if only_rx and d["direction"] != "rx":
                continue
            yield _message(d)
        except (KeyError, TypeError, ValueError) as exc:
            raise LogError(
                f"{path}: a {TOPIC_FRAMES} message is not a frame ({type(exc).__name__}: {exc})"
            ) from None


class _Frames:
    """Frames held compactly (about 30 bytes each, against some 500 as can.Message objects):
    the export needs the earliest time before it writes the first frame, and a playback that
    has decoded everything beforehand times its sends on the bus's send cost alone."""

    def __init__(self) -> None:
        self.t = array("d")
        self.id = array("L")
        self.flags = array("B")  # 1 extended, 2 remote, 4 error, 8 received by the bench
        self.dlc = array("H")
        self.size = array("B")
        self.data = bytearray()

    def add(self, m: can.Message) -> None:
        self.t.append(m.timestamp)
        self.id.append(m.arbitration_id)
        self.flags.append(
            m.is_extended_id | m.is_remote_frame << 1 | m.is_error_frame << 2 | m.is_rx << 3
        )
        self.dlc.append(m.dlc)
        data = bytes(m.data)[:8]
        self.size.append(len(data))
        self.data += data.ljust(8, b"\0")

    def __len__(self) -> int:
        return len(self.t)

    def message(self, i: int) -> can.Message:
        f = self.flags[i]
        return can.Message(
            timestamp=self.t[i],
            arbitration_id=self.id[i],
            is_extended_id=bool(f & 1),
            is_remote_frame=bool(f & 2),
            is_error_frame=bool(f & 4),
            dlc=self.dlc[i],
            data=self.data[8 * i : 8 * i + self.size[i]],
            is_rx=bool(f & 8),
        )


def _load(log_path: Path | str, only_rx: bool) -> _Frames:
    frames = _Frames()
    for msg in iter_frames(log_path, only_rx=only_rx):
        frames.add(msg)
    return frames


# -- files ---------------------------------------------------------------------------------
def _json_fields(result: Any) -> dict[str, Any]:
    """An export's result as JSON: its fields in order, the path as text."""
    return {**dataclasses.asdict(result), "path": str(result.path)}


@dataclass(frozen=True)
class ExportResult:
    path: Path
    format: str
    frames: int  # frames written
    rx: int  # of which the bench received (the rig sent)
    tx: int  # of which the bench sent
    error_frames: int
    start_timestamp: float | None  # the earliest frame's (where an ASC/BLF measurement starts)
    end_timestamp: float | None  # the latest frame's
    out_of_order: int  # frames stamped earlier than the one logged before them (realtime: the
    # bench stamps its own frames at the cycle's start, the devices' when they are received)
    decoded: int | None = None  # through a DBC: frames it had a message for (None: no DBC)

    def as_dict(self) -> dict[str, Any]:
        return _json_fields(self)


def _start_measurement(writer: Any, fmt: str, t0: float) -> None:
    """Start an ASC or BLF measurement at `t0`, the earliest frame, rather than at the first
    frame written: the writers take the first frame's time as the start and cannot write a
    frame before it (BLF clamps it to the start, ASC writes it as an absolute time)."""
    if fmt == "blf":
        writer.start_timestamp = int(t0 * 1000) / 1000  # as BLFWriter truncates it
    elif fmt == "asc":
        if hasattr(writer, "_format_header_datetime") and writer.header_written is False:
            # what ASCWriter.log_event does for its first event, at t0
            writer.started = writer.last_timestamp = t0
            start = writer._format_header_datetime(datetime.fromtimestamp(t0))
            writer.file.write(f"Begin Triggerblock {start}\n")
            writer.header_written = True
            writer.log_event("Start of measurement")
        else:  # the public way, which repeats the "Start of measurement" line
            writer.log_event("Start of measurement", t0)


_CSV_HEADER = b"timestamp,arbitration_id,extended,remote,error,dlc,data"
_DECODED_COLUMNS = ("timestamp", "arbitration_id", "extended", "remote", "error", "direction")
_DECODED_HEADER = ",".join(_DECODED_COLUMNS).encode()


class _DecodedCsvWriter:
    """The CSV of frames decoded through a DBC (python-can's writer interface: one
    `on_message_received` per frame, then `stop`)."""

    def __init__(self, path: Path, decoder: FrameDecoder) -> None:
        self.file = open(path, "w", newline="", encoding="utf-8")  # noqa: SIM115 - stop()
        self.decoder, self.decoded = decoder, 0
        self.index = {c: i for i, c in enumerate(decoder.columns)}
        self.csv = csv.writer(self.file, lineterminator="\n")
        self.csv.writerow([*_DECODED_COLUMNS, "data", "message", *decoder.columns])

    def on_message_received(self, msg: can.Message) -> None:
        data = bytes(msg.data)
        row = [
            repr(msg.timestamp),
            hex(msg.arbitration_id),
            "1" if msg.is_extended_id else "0",
            "1" if msg.is_remote_frame else "0",
            "1" if msg.is_error_frame else "0",
            "rx" if msg.is_rx else "tx",
            data.hex(),
        ]
        cells = [""] * len(self.index)
        got = None
        if not msg.is_error_frame and not msg.is_remote_frame:
            got = self.decoder.decode(msg.arbitration_id, msg.is_extended_id, data)
        if got is not None:
            self.decoded += 1
            name, values = got
            for column, v in values.items():
                cells[self.index[column]] = repr(v) if isinstance(v, float) else str(v)
        row.append("" if got is None else got[0])
        self.csv.writerow(row + cells)

    def stop(self) -> None:
        self.file.close()


def _is_kind(path: Path, key: str) -> bool:
    """Whether `path` is empty or, by its first bytes, a file of this format (as python-can's
    writers and the Vector tools write them): an output that may be replaced."""
    with open(path, "rb") as f:
        head = f.read(64)
    if not head:
        return True
    if key == "blf":
        return head.startswith(b"LOGG")
    if key == "csv":
        return head.startswith((_CSV_HEADER, _DECODED_HEADER, _ETHERCAT_CSV_HEADER))
    if key == "pcap":
        return head[:4] in _PCAP_MAGICS
    first = head.lstrip().split(b"\n", 1)[0]  # asc: a text header
    return first.startswith((b"date ", b"base ", b"//"))


@contextlib.contextmanager
def _whole_file(out: Path) -> Iterator[Path]:
    """A temporary file beside `out` to write an export into, put in `out`'s place once the
    block ends without an error (a failed export leaves nothing behind); ConfigError naming
    `out` when it cannot be written."""
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp_name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
        os.close(fd)
    except OSError as exc:
        raise ConfigError(f"{out}: cannot write: {exc.strerror or exc}") from None
    tmp = Path(tmp_name)
    try:
        try:
            yield tmp
            os.chmod(tmp, 0o666 & ~_umask())
            os.replace(tmp, out)
        except OSError as exc:
            raise ConfigError(f"{out}: cannot write: {exc.strerror or exc}") from None
    finally:
        tmp.unlink(missing_ok=True)


def _check_out(log: Path, out: Path, key: str, force: bool) -> None:
    """Refuse an output that is the log itself (however linked), a folder, or an existing
    file that is not of the export's kind unless `force`."""
    if out.is_dir():
        raise ConfigError(f"{out}: is a folder; expected the file to write")
    same = out.resolve() == log.resolve()
    if not same and out.exists():
        with contextlib.suppress(OSError):
            same = os.path.samefile(out, log)
    if same:
        raise ConfigError(f"{out}: is the log being exported ({log}); expected another file")
    if out.exists() and not force and not _is_kind(out, key):
        raise ConfigError(
            f"{out}: exists and is not a {key.upper()} file; not overwritten (use --force to "
            "replace it)"
        )


def export(
    log_path: Path | str,
    fmt: Format | str,
    out_path: Path | str,
    *,
    only_rx: bool = False,
    force: bool = False,
    dbc: Path | str | None = None,
) -> ExportResult:
    """Write the log's /can/frames to `out_path` as ASC, BLF or CSV with python-can's writers,
    in the order they were logged, every timestamp as logged (within the format's resolution).

    The file is written beside `out_path` under a temporary name and renamed over it when
    complete, so a failed export leaves no half file and the old file as it was. `only_rx`:
    only the frames the rig sent. ConfigError for an unknown format, an output that is the
    log, a folder, an existing file of another kind (unless `force`) or one that cannot be
    written; LogError for a log without frames (nothing is written then). `dbc`: a DBC file
    to decode the frames through (CSV only; ConfigError naming it if it cannot be read).
    """
    key = str(fmt).lower().lstrip(".")
    writer_cls = FORMATS.get(key)
    if writer_cls is None and key not in ETHERCAT_FORMATS:
        raise ConfigError(f"--format: unknown format {fmt!r}; expected one of: asc, blf, csv, pcap")
    if link_of(log_path) == "ethercat":
        raise ConfigError(
            f"{log_path}: is the log of an EtherCAT run ({TOPIC_ETHERCAT}, no CAN frames); "
            "export_ethercat writes it (as `ehs-bench export` does)"
        )
    if writer_cls is None:
        raise ConfigError(
            f"--format {key}: {log_path} is the log of a CAN run ({TOPIC_FRAMES}); {key} is "
            "written of an EtherCAT run's frames: use asc, blf or csv"
        )
    out = Path(out_path)
    decoder = None
    if dbc is not None:
        if key != "csv":
            raise ConfigError(f"--dbc {dbc}: decodes into CSV only; use --format csv")
        try:
            decoder = FrameDecoder(load_dbc(dbc))
        except DbcError as exc:
            raise ConfigError(f"--dbc: {exc}") from None
    _check_out(Path(log_path), out, key, force)
    frames = _load(log_path, only_rx)
    n = len(frames)
    t = np.frombuffer(frames.t, dtype=np.float64) if n else np.zeros(0)
    rx = errors = 0
    with _whole_file(out) as tmp:
        writer: Any = writer_cls(tmp) if decoder is None else _DecodedCsvWriter(tmp, decoder)
        try:
            if n:
                _start_measurement(writer, key, float(t.min()))
            for i in range(n):
                msg = frames.message(i)
                writer.on_message_received(msg)
                rx += msg.is_rx
                errors += msg.is_error_frame
        finally:
            writer.stop()
    return ExportResult(
        path=out,
        format=key,
        frames=n,
        rx=rx,
        tx=n - rx,
        error_frames=errors,
        start_timestamp=float(t.min()) if n else None,
        end_timestamp=float(t.max()) if n else None,
        out_of_order=int(np.count_nonzero(np.diff(t) < 0)),
        decoded=None if decoder is None else writer.decoded,
    )


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


# -- EtherCAT: /ethercat/frames to pcap or CSV ---------------------------------------------
ETHERCAT_FORMATS = ("pcap", "csv")
MASTER_MAC = b"\x01" * 6  # the source address SOEM sends from (its primary port)
_BROADCAST = b"\xff" * 6
ETHERTYPE_ETHERCAT = 0x88A4
LRW = 0x0C  # logical read-write (ETG.1000.4 table 13)
_ETHERCAT_TYPE_COMMANDS = 1  # the EtherCAT header's type: EtherCAT commands (DLPDU)
_ETH_HEAD = struct.Struct("!6s6sH")  # destination, source, EtherType (network order)
_ECAT_HEAD = struct.Struct("<H")  # length (11 bits), reserved, type (4 bits)
_DATAGRAM_HEAD = struct.Struct("<BBIHH")  # cmd, idx, logical address, length/flags, IRQ
_WKC = struct.Struct("<H")
ETH_MIN_FRAME = 60  # Ethernet's minimum frame without its FCS: shorter ones are padded
MAX_IMAGE = 1500 - _ECAT_HEAD.size - _DATAGRAM_HEAD.size - _WKC.size  # one datagram, one frame
LINKTYPE_ETHERNET = 1
_PCAP_HEADER = struct.Struct("<IHHiIII")  # magic, version 2.4, zone, sigfigs, snaplen, link
_PCAP_RECORD = struct.Struct("<IIII")  # seconds, microseconds, captured and original length
_PCAP_MAGIC = 0xA1B2C3D4  # microsecond stamps
_PCAP_MAGICS = {  # either byte order, micro- or nanosecond: a pcap file an export may replace
    struct.pack(order + "I", m) for order in "<>" for m in (_PCAP_MAGIC, 0xA1B23C4D)
}
_ETHERCAT_CSV_HEADER = b"t,wkc,expected,sent,received"


def ethercat_frame(data: bytes, wkc: int, reply: bool) -> bytes:
    """The Ethernet frame (no FCS) of one LRW datagram over the image `data` (outputs, then
    inputs) at logical address 0, as SOEM sends it for a one-group image: to broadcast from
    MASTER_MAC, or (`reply`) as the first ESC returns it, with the locally administered bit
    (0x02) of the source's first byte set; working counter `wkc`; padded to 60 bytes."""
    if len(data) > MAX_IMAGE:
        raise ValueError(
            f"a process image of {len(data)} bytes: one datagram in one frame holds at most "
            f"{MAX_IMAGE} (SOEM would split it)"
        )
    src = bytes([MASTER_MAC[0] | 0x02]) + MASTER_MAC[1:] if reply else MASTER_MAC
    datagram = b"".join(
        (_DATAGRAM_HEAD.pack(LRW, 0, 0, len(data), 0), data, _WKC.pack(wkc & 0xFFFF))
    )
    frame = b"".join(
        (
            _ETH_HEAD.pack(_BROADCAST, src, ETHERTYPE_ETHERCAT),
            _ECAT_HEAD.pack(len(datagram) | _ETHERCAT_TYPE_COMMANDS << 12),
            datagram,
        )
    )
    return frame.ljust(ETH_MIN_FRAME, b"\0")


Exchange = tuple[float, int, int, bytes, bytes]  # t, wkc, expected, sent, received


def iter_exchanges(log_path: Path | str) -> Iterator[Exchange]:
    """The logged EtherCAT exchanges in the order they were logged: (t [s], wkc (negative:
    lost), expected wkc, output image sent, input image received)."""
    path = Path(log_path)
    _frames_summary(path, TOPIC_ETHERCAT)  # the channel has messages, the log is finished
    for data in _frame_messages(path, TOPIC_ETHERCAT):
        try:
            yield decode_exchange(data)
        except ValueError as exc:
            raise LogError(
                f"{path}: a {TOPIC_ETHERCAT} message is not an exchange ({exc})"
            ) from None


@dataclass(frozen=True)
class EthercatExportResult:
    path: Path
    format: str
    exchanges: int  # exchanges written
    lost: int  # of which no frame came back (pcap: no reply written)
    wrong_wkc: int  # of which the reply's working counter was not the expected one
    packets: int  # pcap: frames written (sent and replies); csv: rows
    start_timestamp: float | None
    end_timestamp: float | None

    def as_dict(self) -> dict[str, Any]:
        return _json_fields(self)


def _input_size(path: Path) -> int:
    """The bytes of the input image: those of the first exchange that brought inputs back (the
    image is the same all run); 0 if none did."""
    return next((len(x[4]) for x in iter_exchanges(path) if x[4]), 0)


def _pcap_record(stamp: float, frame: bytes) -> bytes:
    sec, usec = divmod(round(stamp * 1e6), 1_000_000)
    return _PCAP_RECORD.pack(sec, usec, len(frame), len(frame)) + frame


def export_ethercat(
    log_path: Path | str,
    fmt: str,
    out_path: Path | str,
    *,
    force: bool = False,
    dbc: Path | str | None = None,
) -> EthercatExportResult:
    """Write an EtherCAT run's /ethercat/frames to `out_path` as pcap (the frames rebuilt from
    the logged process images: see the module's docstring for what is and is not recorded) or
    CSV, in the order they were logged.

    Written under a temporary name and renamed over `out_path` when complete, as `export`.
    ConfigError for a CAN-only format (asc, blf) or `dbc` (this log has no CAN frames), an
    unknown format or an output `export` would refuse too; LogError for a log without
    exchanges (log.frames none) or without the topic (a CAN log)."""
    key = str(fmt).lower().lstrip(".")
    log = Path(log_path)
    if key in FORMATS and key not in ETHERCAT_FORMATS:
        raise ConfigError(
            f"--format {key}: {log} is the log of an EtherCAT run ({TOPIC_ETHERCAT}, no CAN "
            "frames); it exports to pcap or csv"
        )
    if key not in ETHERCAT_FORMATS:
        raise ConfigError(f"--format: unknown format {fmt!r}; expected one of: pcap, csv")
    if dbc is not None:
        raise ConfigError(
            f"--dbc {dbc}: {log} is the log of an EtherCAT run: it has no CAN frames to decode"
        )
    out = Path(out_path)
    _check_out(log, out, key, force)
    n_in = _input_size(log) if key == "pcap" else 0
    n = lost = wrong = packets = 0
    t0 = t1 = None
    with _whole_file(out) as tmp:
        with open(tmp, "wb") as f:
            if key == "pcap":
                f.write(_PCAP_HEADER.pack(_PCAP_MAGIC, 2, 4, 0, 0, 65535, LINKTYPE_ETHERNET))
            else:
                f.write(_ETHERCAT_CSV_HEADER + b"\n")
            for t, wkc, expected, sent, received in iter_exchanges(log):
                n += 1
                lost += wkc < 0
                wrong += wkc >= 0 and wkc != expected
                t0 = t if t0 is None else min(t0, t)
                t1 = t if t1 is None else max(t1, t)
                if key == "csv":
                    f.write(f"{t!r},{wkc},{expected},{sent.hex()},{received.hex()}\n".encode())
                    packets += 1
                    continue
                try:
                    f.write(_pcap_record(t, ethercat_frame(sent + bytes(n_in), 0, False)))
                    packets += 1
                    if wkc >= 0:
                        inputs = received or bytes(n_in)
                        f.write(_pcap_record(t, ethercat_frame(sent + inputs, wkc, True)))
                        packets += 1
                except ValueError as exc:
                    raise LogError(f"{log}: exchange at t={t!r}: {exc}") from None
    return EthercatExportResult(out, key, n, lost, wrong, packets, t0, t1)


# -- playback onto a bus -------------------------------------------------------------------
def parse_bus(spec: str) -> tuple[str, str]:
    """`INTERFACE:CHANNEL` (e.g. `virtual:replay`, `socketcan:vcan0`, `remote:ws://host:1/`)
    into its interface and channel; ConfigError for an unknown interface."""
    from can.interfaces import VALID_INTERFACES

    interface, sep, channel = spec.partition(":")
    if not sep or not interface or not channel:
        raise ConfigError(
            f"--to-bus {spec}: expected INTERFACE:CHANNEL, e.g. virtual:replay or socketcan:vcan0"
        )
    if interface not in VALID_INTERFACES:
        raise ConfigError(
            f"--to-bus {spec}: unknown python-can interface {interface!r}; known: "
            f"{', '.join(sorted(VALID_INTERFACES))}"
        )
    return interface, channel


@dataclass
class PlaybackResult:
    """What `to_bus` sent and how well it kept the log's timing."""

    interface: str
    channel: str
    speed: float
    frames: int  # frames in the log that were selected (only_rx or all)
    sent: int
    skipped_error_frames: int  # error frames are not sent (a controller cannot send one)
    send_errors: int
    span_s: float  # the selected frames' time span in the log [s]
    wall_s: float  # from the first send to the last [s]
    # per sent frame: actual send time - scheduled time [us] (sleep, then spin)
    lateness_us: dict[str, float] = field(default_factory=dict)
    first_error: str = ""

    def as_dict(self) -> dict[str, Any]:
        def num(v: float) -> float | None:
            return v if math.isfinite(v) else None

        return {
            "interface": self.interface,
            "channel": self.channel,
            "speed": num(self.speed),
            "frames": self.frames,
            "sent": self.sent,
            "skipped_error_frames": self.skipped_error_frames,
            "send_errors": self.send_errors,
            "span_s": self.span_s,
            "wall_s": self.wall_s,
            "lateness_us": {k: num(v) for k, v in self.lateness_us.items()},
            "first_error": self.first_error,
        }

    def report(self) -> str:
        late = self.lateness_us
        lines = [
            f"played {self.sent} of {self.frames} frames onto {self.interface}:{self.channel} at "
            f"{self.speed:g}x: {self.span_s:.6g} s of log in {self.wall_s:.6g} s wall",
        ]
        if late:
            lines.append(
                f"  timing error (sent - scheduled): p50 {late['p50']:.1f} us, p99 "
                f"{late['p99']:.1f} us, max {late['max']:.1f} us"
            )
        if self.skipped_error_frames:
            lines.append(f"  skipped {self.skipped_error_frames} error frames")
        if self.send_errors:
            lines.append(f"  send errors: {self.send_errors} (first: {self.first_error})")
        return "\n".join(lines)


def _open_bus(interface: str, channel: str, kwargs: dict[str, Any] | None) -> can.BusABC:
    try:
        return can.Bus(interface=interface, channel=channel, **(kwargs or {}))
    except (can.CanError, ImportError, OSError, ValueError, TypeError) as exc:
        raise ConfigError(f"--to-bus: cannot open {interface}:{channel}: {exc}") from None


def _lateness_us(late_ns: list[int]) -> dict[str, float]:
    """How late the frames were sent [us]: p50, p99, max, mean (empty: none sent)."""
    if not late_ns:
        return {}
    us = np.asarray(late_ns, dtype=np.float64) * 1e-3
    p50, p99 = np.percentile(us, [50, 99])
    return {"p50": float(p50), "p99": float(p99), "max": float(us.max()), "mean": float(us.mean())}


def to_bus(
    log_path: Path | str,
    interface: str,
    channel: str,
    speed: float = 1.0,
    *,
    only_rx: bool = False,
    bus: can.BusABC | None = None,
    bus_kwargs: dict[str, Any] | None = None,
    send_timeout_s: float = 0.1,
) -> PlaybackResult:
    """Send the logged frames onto a python-can bus with their logged spacing divided by
    `speed` (math.inf: as fast as possible): sleep until shortly before each frame's time,
    then spin on perf_counter_ns. A frame due in the past is sent at once (late frames are
    not skipped). `only_rx`: only the frames the rig sent. Error frames are counted, not sent.
    `bus`: an open bus to use (left open); otherwise `can.Bus(interface=, channel=,
    **bus_kwargs)` is opened and shut down. The frames are read (and decoded) before the
    first is sent. ConfigError for a bad speed or a bus that cannot be opened.
    """
    if not (speed > 0):  # also NaN
        raise ConfigError(f"--speed: expected a positive factor, got {speed}")
    frames = _load(log_path, only_rx)
    own = bus is None
    if bus is None:
        bus = _open_bus(interface, channel, bus_kwargs)
    n = len(frames)
    late_ns: list[int] = []
    sent = skipped = send_errors = 0
    first_error = ""
    first_send = last_send = 0
    scale = 0.0 if math.isinf(speed) else 1e9 / speed
    spin_ns = round(SPIN_S * 1e9)
    perf, sleep = time.perf_counter_ns, time.sleep
    t = frames.t
    t_first = t[0] if n else 0.0
    # as the bench's loop: a send allocates only acyclic objects, which reference counting
    # frees; the cyclic collector would only add pauses (milliseconds) to the timing
    gc.collect()
    gc_was_enabled = gc.isenabled()
    gc.disable()
    try:
        start_ns = perf()
        for i in range(n):
            msg = frames.message(i)
            if msg.is_error_frame:
                skipped += 1
                continue
            msg.is_rx = False  # it is sent now
            due = start_ns + round((t[i] - t_first) * scale)
            rest = due - perf()
            if rest > spin_ns:
                sleep((rest - spin_ns) * 1e-9)
            while perf() < due:
                pass
            try:
                bus.send(msg, timeout=send_timeout_s)
            except can.CanError as exc:
                send_errors += 1
                first_error = first_error or f"{type(exc).__name__}: {exc}"
                continue
            done = perf()
            late_ns.append(done - due)
            if sent == 0:
                first_send = done
            last_send = done
            sent += 1
    finally:
        if gc_was_enabled:
            gc.enable()
        if own:
            close_bus(bus)
    return PlaybackResult(
        interface=interface,
        channel=channel,
        speed=speed,
        frames=n,
        sent=sent,
        skipped_error_frames=skipped,
        send_errors=send_errors,
        span_s=(t[-1] - t_first) if n else 0.0,
        wall_s=(last_send - first_send) * 1e-9,
        lateness_us=_lateness_us(late_ns),
        first_error=first_error,
    )

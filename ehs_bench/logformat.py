"""What the log holds: its topics, and every channel's CDR layout and ros2msg schema.

Every topic is CDR (XCDR1 little-endian behind the 4-byte encapsulation header 00 01 00 00,
as ROS 2 writes it) with a ros2msg schema in the file, which Foxglove decodes natively
(benchmarks/bench_encoding.py measured it against JSON, protobuf and flatbuffers):

- /bench/cycle and /bench/timing are fixed layouts (`FixedLayout`): every field a primitive at
  a fixed offset, CDR's alignment padding included. The loop packs a cycle with one struct
  compiled once from the layout; a reader views a chunk's messages as one numpy record array
  with the dtype compiled from the same layout.
- /can/frames carries the frames of one cycle as a sequence of fixed 32-byte entries
  (`FRAME_ENTRY`): one message a cycle rather than one a frame, since MCAP's per-message
  overhead (a 31-byte record, a 16-byte index entry) would be larger than the frame.
- /ethercat/frames (a run on EtherCAT, instead of /can/frames) carries one process-data
  exchange a message: its stamp, working counter and the output and input images as byte
  sequences (`exchange_body`, `decode_exchange`). One exchange a cycle, so a message an
  exchange is as many messages as one a cycle would be, and the flat schema lets Foxglove
  plot the working counter directly.
- /bench/events (a few a run) carries strings: the kind, the message, the data as JSON text.
"""

from __future__ import annotations

import json
import re
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

TOPIC_FRAMES = "/can/frames"
TOPIC_ETHERCAT = "/ethercat/frames"
TOPIC_CYCLE = "/bench/cycle"
TOPIC_TIMING = "/bench/timing"
TOPIC_EVENTS = "/bench/events"

SCHEMA_ENCODING = "ros2msg"
MESSAGE_ENCODING = "cdr"
CDR_HEADER = b"\x00\x01\x00\x00"  # CDR_LE encapsulation (representation id 0x0001)
_U32 = struct.Struct("<I")  # a CDR sequence's or string's length
_SEPARATOR = "=" * 80
# ros2msg field names (rosidl): lowercase, digits and single underscores, starting with a letter
_FIELD_NAME = re.compile(r"^(?!.*__)(?!.*_$)[a-z][a-z0-9_]*$")

# kind -> (ros2msg type, struct code, numpy type, size = CDR alignment)
_KINDS = {
    "number": ("float64", "d", "<f8", 8),
    "integer": ("int64", "q", "<i8", 8),
    "boolean": ("bool", "?", "?", 1),
}
_KIND_OF_TYPE = {t: k for k, (t, _, _, _) in _KINDS.items()}

Fields = tuple[tuple[str, str], ...]  # (name, kind)


class SchemaError(ValueError):
    """A schema this reader cannot take as a fixed layout."""


@dataclass(frozen=True)
class FixedLayout:
    """A message of primitives in named groups, at fixed CDR offsets: its ros2msg schema, the
    struct that packs its body and the numpy dtype that reads whole payloads.

    `top` fields come first, then each group as a nested message (path `group.field`).
    kind is "number" (float64), "integer" (int64) or "boolean".
    """

    name: str  # the ros2msg type, e.g. ehs_bench/Cycle
    top: Fields
    groups: tuple[tuple[str, Fields], ...]

    def __post_init__(self) -> None:
        names = self.names()
        if len(set(names)) != len(names):
            raise ValueError(f"{self.name}: a field is named twice")
        for n in names:
            for part in n.split("."):
                if not _FIELD_NAME.match(part):
                    raise ValueError(
                        f"{self.name}: field {n!r}: a ros2msg field name is lowercase letters, "
                        "digits and single underscores, starting with a letter"
                    )

    def flat(self) -> list[tuple[str, str]]:
        """(flat name, kind) of every field in payload order."""
        return [*self.top, *((f"{g}.{n}", k) for g, fields in self.groups for n, k in fields)]

    def names(self) -> list[str]:
        return [n for n, _ in self.flat()]

    def schema(self) -> str:
        """The ros2msg definition, nested groups as their own messages after separators."""
        pkg, _, base = self.name.partition("/")

        def lines(fields: Fields) -> list[str]:
            return [f"{_KINDS[k][0]} {n}" for n, k in fields]

        main = lines(self.top)
        subs: list[str] = []
        for g, fields in self.groups:
            if not fields:  # nothing to carry (ROS 2 would pad an empty message to a byte)
                continue
            sub = f"{pkg}/{base}{g.title().replace('_', '')}"
            main.append(f"{sub} {g}")
            subs += [_SEPARATOR, f"MSG: {sub}", *lines(fields)]
        return "\n".join([*main, *subs]) + "\n"

    @cached_property
    def _compiled(self) -> tuple[struct.Struct, np.dtype]:
        fmt, names, formats, offsets = ["<"], [], [], []
        off = 0
        for n, k in self.flat():
            _, code, np_type, size = _KINDS[k]
            pad = -off % size  # CDR aligns a primitive to its size, from the body's start
            if pad:
                fmt.append(f"{pad}x")
            off += pad
            fmt.append(code)
            names.append(n)
            formats.append(np_type)
            offsets.append(len(CDR_HEADER) + off)
            off += size
        body = struct.Struct("".join(fmt))
        dtype = np.dtype(
            {
                "names": names,
                "formats": formats,
                "offsets": offsets,
                "itemsize": len(CDR_HEADER) + body.size,
            }
        )
        return body, dtype

    @property
    def body(self) -> struct.Struct:
        """Packs a message's values (in `flat` order) into its body, the header left off."""
        return self._compiled[0]

    @property
    def dtype(self) -> np.dtype:
        """A whole payload (header included) as one numpy record."""
        return self._compiled[1]

    @property
    def size(self) -> int:
        """Bytes of every payload, header included."""
        return self.dtype.itemsize

    def encode(self, values: tuple) -> bytes:
        return CDR_HEADER + self.body.pack(*values)

    def decode(self, payload: bytes) -> dict[str, Any]:
        """One payload as the nested dict Foxglove shows (tests and tools; readers use dtype)."""
        if len(payload) != self.size or payload[:4] != CDR_HEADER:
            raise ValueError(f"not a {self.name} payload ({len(payload)} bytes)")
        out: dict[str, Any] = {}
        for (n, _), v in zip(self.flat(), self.body.unpack_from(payload, 4), strict=True):
            g, dot, sub = n.partition(".")
            if dot:
                out.setdefault(g, {})[sub] = v
            else:
                out[n] = v
        return out

    @classmethod
    def from_schema(cls, name: str, text: str) -> FixedLayout:
        """The layout a ros2msg schema of this form describes (one level of nested groups, the
        kinds above); SchemaError if it is not one."""
        sections = [s.strip() for s in text.split(_SEPARATOR)]
        subs: dict[str, Fields] = {}
        for sec in sections[1:]:
            head, _, rest = sec.partition("\n")
            if not head.startswith("MSG: "):
                raise SchemaError(f"{name}: a nested definition without its MSG: line")
            subs[head[5:].strip()] = _fields(name, rest)
        top: list[tuple[str, str]] = []
        groups: list[tuple[str, Fields]] = []
        for t, n in _pairs(name, sections[0]):
            if t in _KIND_OF_TYPE:
                if groups:
                    raise SchemaError(f"{name}: field {n!r} after the groups")
                top.append((n, _KIND_OF_TYPE[t]))
            elif t in subs:
                groups.append((n, subs[t]))
            else:
                raise SchemaError(f"{name}: field {n!r} has type {t!r}, not a fixed one")
        return cls(name, tuple(top), tuple(groups))


def _pairs(name: str, text: str) -> list[tuple[str, str]]:
    out = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split()
        if len(parts) != 2:
            raise SchemaError(f"{name}: cannot read the schema line {line!r}")
        out.append((parts[0], parts[1]))
    return out


def _fields(name: str, text: str) -> Fields:
    fields = []
    for t, n in _pairs(name, text):
        if t not in _KIND_OF_TYPE:
            raise SchemaError(f"{name}: field {n!r} has type {t!r}, not a fixed one")
        fields.append((n, _KIND_OF_TYPE[t]))
    return tuple(fields)


_CYCLE_TOP: Fields = (("t", "number"), ("cycle", "integer"))


class CycleLayout(FixedLayout):
    """The fields of a /bench/cycle message: t [s] (cycle / rate) and cycle, then named groups
    of (field, kind)."""

    def __init__(self, groups: tuple[tuple[str, Fields], ...]) -> None:
        super().__init__("ehs_bench/Cycle", _CYCLE_TOP, groups)

    def __reduce__(self) -> tuple[Any, ...]:  # pickled to the writer process
        return (CycleLayout, (self.groups,))


TIMING_FIELDS = ("t", "cycle", "compute_us", "lateness_us", "overruns", "skipped_cycles")
TIMING = FixedLayout(
    "ehs_bench/Timing",
    (
        ("t", "number"),  # control time [s]
        ("cycle", "integer"),
        ("compute_us", "number"),  # SYNC sent to setpoint sent [us]
        ("lateness_us", "number"),  # cycle start after its slot [us]
        ("overruns", "integer"),  # cycles so far that missed their deadline
        ("skipped_cycles", "integer"),  # slots skipped so far
    ),
    (),
)

# -- /can/frames: one cycle's frames ----------------------------------------------------------
FRAMES_SCHEMA_NAME = "ehs_bench/CanFrames"
FRAMES_SCHEMA = f"""\
# the CAN frames of one cycle (or of a pre-flight), in bus order, as the bench saw them
ehs_bench/CanFrame[] frames
{_SEPARATOR}
MSG: ehs_bench/CanFrame
float64 timestamp  # bus timestamp [s]
uint32 id  # arbitration id
uint8 dlc
bool tx  # sent by the bench (else received)
bool extended
bool remote
bool error
uint8[8] data  # the first dlc bytes are the payload (CAN FD: the first 8 of them)
"""
# one entry: CDR-aligned from an 8-aligned start (timestamp), 7 bytes of padding to the next
FRAME_ENTRY = struct.Struct("<dIB????8s7x")
FRAME_DTYPE = np.dtype(
    {
        "names": ["timestamp", "id", "dlc", "tx", "extended", "remote", "error", "data"],
        "formats": ["<f8", "<u4", "u1", "?", "?", "?", "?", ("u1", 8)],
        "offsets": [0, 8, 12, 13, 14, 15, 16, 17],
        "itemsize": FRAME_ENTRY.size,
    }
)
FRAME_STAMP = struct.Struct("<d")  # an entry starts with its bus timestamp [s]
FRAME_TAIL = 7  # an entry's padding after its data, which a message's last entry goes without
_FRAMES_HEAD = struct.Struct("<4sI4x")  # header, sequence length, padding to the first entry


def frames_head(n: int) -> bytes:
    """What precedes `n` packed FRAME_ENTRY entries in a /can/frames payload."""
    return _FRAMES_HEAD.pack(CDR_HEADER, n)


def decode_frames(payload: bytes | memoryview) -> np.ndarray:
    """A /can/frames payload as a FRAME_DTYPE record array."""
    if len(payload) < _FRAMES_HEAD.size or bytes(payload[:4]) != CDR_HEADER:
        raise ValueError("not a CDR frames message")
    (n,) = struct.unpack_from("<I", payload, 4)
    if len(payload) != frames_size(n):
        raise ValueError(f"a frames message of {n} frames has {len(payload)} bytes")
    if not n:
        return np.zeros(0, FRAME_DTYPE)
    # the last entry ends at its data (CDR has no trailing padding): pad it back to a stride
    padded = bytes(payload) + bytes(FRAME_TAIL)
    return np.frombuffer(padded, FRAME_DTYPE, n, _FRAMES_HEAD.size)


def frames_size(n: int) -> int:
    """Bytes of a /can/frames payload of `n` frames."""
    return _FRAMES_HEAD.size + n * FRAME_ENTRY.size - (FRAME_TAIL if n else 0)


# -- /ethercat/frames: one process-data exchange --------------------------------------------
ETHERCAT_SCHEMA_NAME = "ehs_bench/EthercatExchange"
ETHERCAT_SCHEMA = """\
# one process-data exchange: a logical read-write datagram (LRW) over the whole process image
float64 timestamp  # bus clock when the frame was sent [s] (lockstep: simulated time)
int16 wkc  # working counter that came back; negative: no frame back (-1: lost)
int16 expected_wkc  # what a frame every slave processed brings back
uint8[] sent  # the output image the frame carried
uint8[] received  # the input image that came back (empty: lost, or a wrong working counter)
"""
# the body up to the first sequence's bytes: timestamp (8-aligned at 0), wkc, expected_wkc,
# the length of `sent`; `received`'s length follows `sent`, 4-aligned from the body's start
_EXCHANGE_HEAD = struct.Struct("<dhhI")
EXCHANGE_HEAD_DTYPE = np.dtype(
    {
        "names": ["timestamp", "wkc", "expected_wkc"],
        "formats": ["<f8", "<i2", "<i2"],
        "offsets": [4, 12, 14],  # in the payload, after the CDR header
        "itemsize": 16,
    }
)


def exchange_body(stamp: float, sent: bytes, received: bytes, wkc: int, expected: int) -> bytes:
    """A /ethercat/frames payload without its CDR header: it starts with the stamp, as a
    FRAME_ENTRY does, so the recorder's around_trips ring reads both alike (FRAME_STAMP)."""
    pad = b"\0" * (-len(sent) % 4)
    return b"".join(
        (
            _EXCHANGE_HEAD.pack(stamp, wkc, expected, len(sent)),
            sent,
            pad,
            _U32.pack(len(received)),
            received,
        )
    )


def decode_exchange(payload: bytes | memoryview) -> tuple[float, int, int, bytes, bytes]:
    """A /ethercat/frames payload: (timestamp, wkc, expected_wkc, sent, received)."""
    buf = bytes(payload)
    if len(buf) < 4 + _EXCHANGE_HEAD.size + 4 or buf[:4] != CDR_HEADER:
        raise ValueError("not a CDR EtherCAT exchange")
    stamp, wkc, expected, n_out = _EXCHANGE_HEAD.unpack_from(buf, 4)
    pos = 4 + _EXCHANGE_HEAD.size
    sent = buf[pos : pos + n_out]
    pos += n_out + (-n_out % 4)
    if pos + 4 > len(buf):
        raise ValueError("an EtherCAT exchange's output image runs past its end")
    (n_in,) = _U32.unpack_from(buf, pos)
    if pos + 4 + n_in != len(buf):
        raise ValueError(f"an EtherCAT exchange of {len(buf)} bytes does not end at its inputs")
    return stamp, wkc, expected, sent, buf[pos + 4 :]


def exchange_heads(payloads: Sequence[bytes | memoryview]) -> np.ndarray:
    """The timestamp, wkc and expected_wkc of many /ethercat/frames payloads as one
    EXCHANGE_HEAD_DTYPE record array (the images left out: they vary in length)."""
    size = EXCHANGE_HEAD_DTYPE.itemsize
    if any(len(p) < size + 4 or bytes(p[:4]) != CDR_HEADER for p in payloads):
        raise ValueError("not a CDR EtherCAT exchange")
    return np.frombuffer(b"".join(bytes(p[:size]) for p in payloads), EXCHANGE_HEAD_DTYPE)


# -- /bench/events ----------------------------------------------------------------------------
EVENT_SCHEMA_NAME = "ehs_bench/Event"
EVENT_SCHEMA = """\
float64 t  # control time [s]
int64 cycle
string kind  # start, stop, warning, trip, fault, sdo, ...
string message
string data  # a JSON object ("" when the event has none)
"""
_EVENT_HEAD = struct.Struct("<4sdq")


def _cdr_string(s: str, off: int) -> bytes:
    """A CDR string at body offset `off`: aligned length (with its NUL), bytes, NUL."""
    raw = s.encode()
    return b"\0" * (-off % 4) + _U32.pack(len(raw) + 1) + raw + b"\0"


def encode_event(ev: dict[str, Any]) -> bytes:
    data = ev.get("data")
    out = [_EVENT_HEAD.pack(CDR_HEADER, ev["t"], ev["cycle"])]
    off = _EVENT_HEAD.size - len(CDR_HEADER)
    for s in (
        str(ev["kind"]),
        str(ev["message"]),
        "" if data is None else json.dumps(data, separators=(",", ":"), default=str),
    ):
        out.append(_cdr_string(s, off))
        off += len(out[-1])
    return b"".join(out)


def decode_event(payload: bytes | memoryview) -> dict[str, Any]:
    """An event payload as the dict the loop logged (data parsed back from its JSON)."""
    buf = bytes(payload)
    if buf[:4] != CDR_HEADER:
        raise ValueError("not a CDR event")
    _, t, cycle = _EVENT_HEAD.unpack_from(buf)
    pos = _EVENT_HEAD.size
    strings = []
    for _ in range(3):
        pos += -(pos - 4) % 4
        (n,) = _U32.unpack_from(buf, pos)
        if n < 1 or pos + 4 + n > len(buf):
            raise ValueError("an event's string runs past its end")
        strings.append(buf[pos + 4 : pos + 3 + n].decode())
        pos += 4 + n
    ev: dict[str, Any] = {"t": t, "cycle": cycle, "kind": strings[0], "message": strings[1]}
    if strings[2]:
        ev["data"] = json.loads(strings[2])
    return ev

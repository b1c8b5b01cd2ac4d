"""Which binary encoding for the log: encode cost, decode cost and size, measured (issue 12).

Run: PYTHONPATH=CHECKOUT .venv/bin/python benchmarks/bench_encoding.py [--log RUN.mcap]
     [--rounds N] [--cycles N]   (needs the `bench` extra: protobuf, flatbuffers, mcap-ros2-support)

CHECKOUT must have the CDR log format (`FixedLayout` in ehs_bench/logformat.py): the cdr
candidate is that module's encoder and decoder, not a copy. The values are a real run's:
without --log the script runs the quickstart (lockstep, seeded) into a temporary directory and
reads its log back in file order, so the mix is interleaved as the writer wrote it. A log
written before CDR (JSON) reads as well; its frames are grouped into cycles by their bus
timestamp, as the CDR writer groups them (the frames since the last cycle).

Message kinds: /bench/cycle, /bench/timing, /can/frames (one cycle's frames: one message for
each binary candidate, one message a frame for the old JSON writer), /bench/events.
Candidates:
  json           the old writer (`encoders` at JSON_COMMIT, loaded from git): %-templates,
                 one message a frame; decoded with json.loads
  json-dumps     json.dumps(separators=(",", ":")) of the dicts (the old writer's slow path)
  json-batched   the templates with a cycle's frames in one message ({"frames": [...]}): what
                 batching alone does to JSON
  cdr            ehs_bench.logformat (XCDR1 LE, ros2msg schemas): its encoders and decoders
  cdr-unpack     the same, a cycle and a timing decoded to a dict by the body's unpack_from,
                 the frames to dicts (cdr's decode_frames gives a numpy record array)
  cdr-mcap_ros2  the same schemas through mcap_ros2's pure-Python encoder and decoder: what a
                 user's `mcap_ros2.reader` costs, and a check that cdr's bytes are CDR
  protobuf       proto3 messages, a FileDescriptorSet built at run time with descriptor_pb2
                 (no protoc), the upb runtime; frames as a repeated message
  flatbuffers    builder calls written out as flatc's Python output makes them (no flatc on
                 this machine, so no generated code and no .bfbs schema); the cycle one struct
                 of nested structs in a table, the frames a vector of structs
  flatbuffers-raw the same buffers with the structs packed by struct.Struct into the builder

Per kind and candidate: encode [us/message] from the loop's values (a tuple; a list of frame
tuples; a dict for events), decode [us/message] to dicts (cdr: logformat's own decoders, whose
frames come as a numpy record array), a chunk's /bench/cycle messages (--cycles) to numpy
columns, raw bytes per message, and per cycle after zstd 1/3/6 over 1 MiB chunks of the
interleaved mix with MCAP's 31-byte message record header (compressed with the data) and the
16-byte message index entry a message (not compressed). Times are the thread's CPU time
(time.thread_time, GC off as in timeit: on a shared machine wall time counts other processes'
turns), the best of --rounds rounds, candidates alternating within each round; x is the ratio
to json measured in the same run.

Before anything is timed, every candidate's decode is checked against the values it encoded,
and cdr's bytes against mcap_ros2's encoder's for every message of the run.
"""

from __future__ import annotations

import argparse
import gc
import json
import math
import re
import struct
import subprocess
import sys
import tempfile
import time
import types
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import zstandard
from mcap.reader import make_reader

ROOT = Path(__file__).resolve().parent.parent
JSON_COMMIT = "863b4f6"  # the last writer that logged JSON: its `encoders` are the baseline
CYCLE, TIMING, FRAMES, EVENTS = "/bench/cycle", "/bench/timing", "/can/frames", "/bench/events"
TOPICS = (CYCLE, TIMING, FRAMES, EVENTS)
TIMING_KEYS = ("t", "cycle", "compute_us", "lateness_us", "overruns", "skipped_cycles")
CHUNK_SIZE = 1 << 20  # the writer's: a chunk closes once it holds 1 MiB
MSG_RECORD = struct.Struct("<BQHIQQ")  # MCAP Message: opcode, length, channel, seq, 2 times
INDEX_ENTRY = 16  # a MessageIndex entry (log_time, offset), outside the compressed chunk

Frame = tuple  # (timestamp, id, tx, dlc, data, extended, remote, error): frame_record's order


# --- the run's values ---------------------------------------------------------------------


def ros_name(n: str) -> str:
    """A field name as ros2msg allows it (lowercase, digits, single underscores): the old
    plant's FL and FF become f_l and f_f, as the CDR writer names them."""
    return re.sub(r"(?<=[A-Za-z0-9])([A-Z])", r"_\1", n).lower()


@dataclass
class Sample:
    """A run's messages in file order as the loop's values, and the cycle layout's groups."""

    groups: tuple[tuple[str, tuple[tuple[str, str], ...]], ...]  # (group, ((name, kind), ...))
    # (topic, log_time_ns, values); a /can/frames entry holds one cycle's frames
    order: list[tuple[str, int, Any]] = field(default_factory=list)

    def values(self, topic: str) -> list[Any]:
        return [v for t, _, v in self.order if t == topic]


def load(path: Path, lf: types.ModuleType) -> Sample:
    """A run's log, JSON (before CDR) or CDR (read with logformat's own decoders)."""
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
        assert summary is not None
        cyc = next(c for c in summary.channels.values() if c.topic == CYCLE)
        schema = summary.schemas[cyc.schema_id]
        if cyc.message_encoding == "json":
            props = json.loads(schema.data)["properties"]
            groups = tuple(
                (g, tuple((ros_name(n), _json_kind(q["type"])) for n, q in p["properties"].items()))
                for g, p in props.items()
                if p.get("type") == "object"
            )
        else:
            groups = lf.FixedLayout.from_schema(schema.name, schema.data.decode()).groups
        sample = Sample(groups)
        layout = lf.CycleLayout(groups)
        f.seek(0)
        pending: list[Frame] = []  # JSON: frames of one bus timestamp, one cycle's
        for _, channel, m in make_reader(f).iter_messages(log_time_order=False):
            topic = channel.topic
            if topic not in TOPICS:
                continue
            if channel.message_encoding == "json":
                d = json.loads(m.data)
                if topic == FRAMES:
                    fr = (
                        d["timestamp"],
                        d["id"],
                        d["direction"] == "tx",
                        d["dlc"],
                        bytes.fromhex(d["data"]),
                        d["extended"],
                        d["remote"],
                        d["error"],
                    )
                    if pending and pending[0][0] != fr[0]:
                        sample.order.append((FRAMES, int(pending[0][0] * 1e9), pending))
                        pending = []
                    pending.append(fr)
                    continue
                v: Any = d if topic == EVENTS else _json_values(topic, d, groups)
            elif topic == CYCLE:
                v = np.frombuffer(m.data, layout.dtype)[0].tolist()
            elif topic == TIMING:
                v = np.frombuffer(m.data, lf.TIMING.dtype)[0].tolist()
            elif topic == FRAMES:
                v = [
                    (
                        r["timestamp"],
                        r["id"],
                        r["tx"],
                        r["dlc"],
                        bytes(r["data"][: 0 if r["remote"] else min(r["dlc"], 8)]),
                        r["extended"],
                        r["remote"],
                        r["error"],
                    )
                    for r in (
                        dict(zip(row.dtype.names, row.tolist(), strict=True))
                        for row in lf.decode_frames(m.data)
                    )
                ]
            else:
                v = lf.decode_event(m.data)
            if pending:
                sample.order.append((FRAMES, int(pending[0][0] * 1e9), pending))
                pending = []
            sample.order.append((topic, m.log_time, tuple(v) if topic != EVENTS else v))
        if pending:
            sample.order.append((FRAMES, int(pending[0][0] * 1e9), pending))
    return sample


def _json_kind(t: Any) -> str:
    return t[0] if isinstance(t, list) else t  # ["number", "null"]: a number


def _json_values(topic: str, d: dict, groups: tuple) -> tuple:
    """The tuple the loop shipped for a JSON message (null back to NaN)."""
    if topic == TIMING:
        return tuple(d[k] for k in TIMING_KEYS)
    flat = [d["t"], d["cycle"]]
    for g, fields in groups:
        src = {ros_name(k): v for k, v in d[g].items()}
        flat += [src[n] for n, _ in fields]
    return tuple(math.nan if v is None else v for v in flat)


def run_quickstart(out: Path) -> Path:
    cmd = [
        sys.executable,
        "-m",
        "ehs_bench.cli",
        "run",
        "configs/experiments/quickstart.yaml",
        "--out",
        str(out),
        "--json",
    ]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=False)
    if proc.returncode not in (0, 3):
        raise SystemExit(f"quickstart: exit {proc.returncode}: {proc.stderr[-400:]}")
    return Path(json.loads(proc.stdout)["log"])


# --- shared pieces ------------------------------------------------------------------------

CODE = {"number": "d", "integer": "q", "boolean": "?"}  # as logformat: float64, int64, bool
NP = {"d": "<f8", "q": "<i8", "?": "?"}
SIZE = {"d": 8, "q": 8, "?": 1}


def flat_fields(groups: tuple) -> list[tuple[str | None, str, str]]:
    """(group, name, struct code) of every cycle field in the loop's order."""
    return [(None, "t", "d"), (None, "cycle", "q")] + [
        (g, n, CODE[k]) for g, fields in groups for n, k in fields
    ]


def packed_dtype(groups: tuple) -> np.dtype:
    return np.dtype([(n if g is None else f"{g}.{n}", NP[c]) for g, n, c in flat_fields(groups)])


def nester(groups: tuple) -> Callable[[tuple], dict]:
    """Flat cycle values -> the nested dict."""
    spans, i = [], 2
    for g, fields in groups:
        spans.append((g, tuple(n for n, _ in fields), i, i + len(fields)))
        i += len(fields)

    def nest(v: tuple) -> dict:
        out = {"t": v[0], "cycle": v[1]}
        for g, names, a, b in spans:
            out[g] = dict(zip(names, v[a:b], strict=True))
        return out

    return nest


def _compile(src: str, name: str, env: dict) -> Callable:
    ns: dict[str, Any] = {}
    exec(compile(src, f"<{name}>", "exec"), env, ns)  # noqa: S102 - our own generated source
    return ns[name]


def _event_json(ev: dict) -> str:
    """An event's data as JSON text ("" without one), as logformat's encode_event does."""
    data = ev.get("data")
    return "" if data is None else json.dumps(data, separators=(",", ":"), default=str)


# --- JSON ---------------------------------------------------------------------------------


def old_logformat() -> types.ModuleType:
    """ehs_bench.logformat as the JSON writer had it (JSON_COMMIT), from git."""
    src = subprocess.run(
        ["git", "-C", str(ROOT), "show", f"{JSON_COMMIT}:ehs_bench/logformat.py"],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    mod = types.ModuleType("logformat_json")
    sys.modules["logformat_json"] = mod  # dataclasses looks its module up
    exec(compile(src, f"logformat@{JSON_COMMIT}", "exec"), mod.__dict__)  # noqa: S102
    return mod


class Json:
    """The old writer: its %-template encoders, a frame a message; json.loads."""

    name = "json"
    per_frame = True  # /can/frames: one message a frame

    def __init__(self, groups: tuple, old: types.ModuleType) -> None:
        self.groups, self.layout = groups, old.CycleLayout(groups)
        self.enc = old.encoders(self.layout)
        self.dtype = packed_dtype(groups)
        cols = ['d["t"]', 'd["cycle"]'] + [
            f'd["{g}"]["{n}"]' for g, n, _ in flat_fields(groups)[2:]
        ]
        self.row = _compile(
            f"def row(b):\n    d = loads(b)\n    return ({', '.join(cols)},)\n",
            "row",
            {"loads": json.loads},
        )
        self.schemas = {
            CYCLE: json.dumps(self.layout.json_schema()).encode(),
            TIMING: json.dumps(old.TIMING_SCHEMA).encode(),
            FRAMES: json.dumps(old.FRAME_SCHEMA).encode(),
            EVENTS: json.dumps(old.EVENT_SCHEMA).encode(),
        }

    def encoders(self) -> dict[str, Callable]:
        frame = self.enc.frame
        return {
            CYCLE: self.enc.cycle,
            TIMING: self.enc.timing,
            FRAMES: lambda frames: [frame(*f) for f in frames],
            EVENTS: self.enc.event,
        }

    def decoders(self) -> dict[str, Callable]:
        loads = json.loads
        return {
            CYCLE: loads,
            TIMING: loads,
            FRAMES: lambda msgs: [loads(m) for m in msgs],
            EVENTS: loads,
        }

    def columns(self, payloads: list[bytes]) -> np.ndarray:
        """json.loads each message, its fields as a row (null as NaN), one np.array."""
        rows = [self.row(b) for b in payloads]
        try:
            return np.array(rows, dtype=self.dtype)
        except TypeError:  # a null (NaN) somewhere
            return np.array(
                [tuple(math.nan if x is None else x for x in r) for r in rows], dtype=self.dtype
            )


class JsonDumps(Json):
    name = "json-dumps"

    def encoders(self) -> dict[str, Callable]:
        nest, dumps = self.layout.nest, json.dumps

        def frames(fs: list[Frame]) -> list[bytes]:
            return [
                dumps(
                    {
                        "timestamp": ts,
                        "id": cob,
                        "direction": "tx" if tx else "rx",
                        "dlc": dlc,
                        "data": data.hex(),
                        "extended": ext,
                        "remote": rtr,
                        "error": err,
                    },
                    separators=(",", ":"),
                ).encode()
                for ts, cob, tx, dlc, data, ext, rtr, err in fs
            ]

        return {
            CYCLE: lambda v: dumps(nest(v), separators=(",", ":")).encode(),
            TIMING: lambda v: dumps(
                dict(zip(TIMING_KEYS, v, strict=True)), separators=(",", ":")
            ).encode(),
            FRAMES: frames,
            EVENTS: self.enc.event,
        }


class JsonBatched(Json):
    name = "json-batched"
    per_frame = False

    def encoders(self) -> dict[str, Callable]:
        enc, frame = super().encoders(), self.enc.frame
        enc[FRAMES] = lambda fs: b'{"frames":[' + b",".join([frame(*f) for f in fs]) + b"]}"
        return enc

    def decoders(self) -> dict[str, Callable]:
        dec = super().decoders()
        dec[FRAMES] = lambda b: json.loads(b)["frames"]
        return dec


# --- CDR: ehs_bench.logformat -------------------------------------------------------------


class Cdr:
    """The log's own CDR: logformat's layouts, FRAME_ENTRY, encode_event and decoders."""

    name = "cdr"
    per_frame = False

    def __init__(self, groups: tuple, lf: types.ModuleType) -> None:
        self.lf, self.groups = lf, groups
        self.layout = lf.CycleLayout(groups)
        self.schemas = {
            CYCLE: self.layout.schema().encode(),
            TIMING: lf.TIMING.schema().encode(),
            FRAMES: lf.FRAMES_SCHEMA.encode(),
            EVENTS: lf.EVENT_SCHEMA.encode(),
        }
        self.schema_names = {
            CYCLE: self.layout.name,
            TIMING: lf.TIMING.name,
            FRAMES: lf.FRAMES_SCHEMA_NAME,
            EVENTS: lf.EVENT_SCHEMA_NAME,
        }

    def encoders(self) -> dict[str, Callable]:
        lf = self.lf
        pack, head = lf.FRAME_ENTRY.pack, lf.frames_head

        def frames(fs: list[Frame]) -> bytes:  # the Recorder's packing, the writer's head
            return head(len(fs)) + b"".join(
                [
                    pack(ts, cob, dlc, tx, ext, rtr, err, data)
                    for ts, cob, tx, dlc, data, ext, rtr, err in fs
                ]
            )

        return {
            CYCLE: self.layout.encode,
            TIMING: lf.TIMING.encode,
            FRAMES: frames,
            EVENTS: lf.encode_event,
        }

    def decoders(self) -> dict[str, Callable]:
        lf = self.lf
        return {
            CYCLE: self.layout.decode,
            TIMING: lf.TIMING.decode,
            FRAMES: lf.decode_frames,
            EVENTS: lf.decode_event,
        }

    def columns(self, payloads: list[bytes]) -> np.ndarray:
        """One frombuffer over the joined fixed-size payloads, with the layout's dtype."""
        return np.frombuffer(b"".join(payloads), self.layout.dtype)


class CdrUnpack(Cdr):
    """cdr, but a fixed layout decoded to a dict by its body struct's unpack_from (the
    layout's own decode goes through numpy, for tools), and a cycle's frames to a list of
    dicts (from decode_frames' records): what a reader of dicts costs."""

    name = "cdr-unpack"

    def decoders(self) -> dict[str, Callable]:
        dec = super().decoders()
        cycle, timing, nest = (
            self.layout.body.unpack_from,
            self.lf.TIMING.body.unpack_from,
            nester(self.groups),
        )
        dec[CYCLE] = lambda b: nest(cycle(b, 4))
        dec[TIMING] = lambda b: dict(zip(TIMING_KEYS, timing(b, 4), strict=True))
        frames, names = self.lf.decode_frames, self.lf.FRAME_DTYPE.names
        dec[FRAMES] = lambda b: [dict(zip(names, r, strict=True)) for r in frames(b).tolist()]
        return dec


class CdrMcapRos2(Cdr):
    """The same schemas through mcap_ros2 (pure Python): what its reader costs a user."""

    name = "cdr-mcap_ros2"

    def __init__(self, groups: tuple, lf: types.ModuleType) -> None:
        super().__init__(groups, lf)
        from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic  # noqa: PLC0415

        self.enc = {
            t: serialize_dynamic(n, self.schemas[t].decode())[n]
            for t, n in self.schema_names.items()
        }
        self.dec = {
            t: generate_dynamic(n, self.schemas[t].decode())[n]
            for t, n in self.schema_names.items()
        }
        self.nest = nester(groups)

    def encoders(self) -> dict[str, Callable]:
        ec, et, ef, ee = (self.enc[t] for t in TOPICS)
        nest = self.nest

        def frames(fs: list[Frame]) -> bytes:
            return ef(
                {
                    "frames": [
                        {
                            "timestamp": ts,
                            "id": cob,
                            "dlc": dlc,
                            "tx": tx,
                            "extended": ext,
                            "remote": rtr,
                            "error": err,
                            "data": data.ljust(8, b"\0"),
                        }
                        for ts, cob, tx, dlc, data, ext, rtr, err in fs
                    ]
                }
            )

        def event(ev: dict) -> bytes:
            return ee(
                {
                    "t": ev["t"],
                    "cycle": ev["cycle"],
                    "kind": ev["kind"],
                    "message": ev["message"],
                    "data": _event_json(ev),
                }
            )

        return {
            CYCLE: lambda v: ec(nest(v)),
            TIMING: lambda v: et(dict(zip(TIMING_KEYS, v, strict=True))),
            FRAMES: frames,
            EVENTS: event,
        }

    def decoders(self) -> dict[str, Callable]:
        """mcap_ros2's decoders, as its reader calls them: objects with attributes."""
        return dict(self.dec)

    def columns(self, payloads: list[bytes]) -> np.ndarray:
        dec, names = self.dec[CYCLE], [(g, n) for g, n, _ in flat_fields(self.groups)]
        rows = []
        for b in payloads:
            m = dec(b)
            rows.append(
                tuple(getattr(m, n) if g is None else getattr(getattr(m, g), n) for g, n in names)
            )
        return np.array(rows, dtype=packed_dtype(self.groups))


# --- protobuf (proto3, descriptors built at run time) -------------------------------------

FRAME_FIELDS = [
    ("timestamp", "double"),
    ("id", "uint32"),
    ("dlc", "uint32"),
    ("tx", "bool"),
    ("extended", "bool"),
    ("remote", "bool"),
    ("error", "bool"),
    ("data", "bytes"),
]


class Protobuf:
    name = "protobuf"
    per_frame = False

    def __init__(self, groups: tuple) -> None:
        from google.protobuf import descriptor_pb2, descriptor_pool  # noqa: PLC0415
        from google.protobuf.message_factory import GetMessageClass  # noqa: PLC0415

        F = descriptor_pb2.FieldDescriptorProto
        scalar = {
            "double": F.TYPE_DOUBLE,
            "int64": F.TYPE_INT64,
            "uint32": F.TYPE_UINT32,
            "bool": F.TYPE_BOOL,
            "string": F.TYPE_STRING,
            "bytes": F.TYPE_BYTES,
        }
        fd = descriptor_pb2.FileDescriptorProto(
            name="ehs_bench.proto", package="ehs_bench", syntax="proto3"
        )

        def message(name: str, fields: list[tuple[str, str]]) -> None:
            m = fd.message_type.add(name=name)
            for i, (n, t) in enumerate(fields, 1):
                repeated = t.startswith("repeated ")
                t = t.removeprefix("repeated ")
                f = m.field.add(
                    name=n, number=i, label=F.LABEL_REPEATED if repeated else F.LABEL_OPTIONAL
                )
                if t in scalar:
                    f.type = scalar[t]
                else:
                    f.type, f.type_name = F.TYPE_MESSAGE, f".ehs_bench.{t}"

        proto = {"number": "double", "integer": "int64", "boolean": "bool"}
        cap = {g: "Cycle" + g.title().replace("_", "") for g, _ in groups}
        for g, fields in groups:
            message(cap[g], [(n, proto[k]) for n, k in fields])
        message("Cycle", [("t", "double"), ("cycle", "int64"), *((g, cap[g]) for g, _ in groups)])
        message(
            "Timing",
            [
                ("t", "double"),
                ("cycle", "int64"),
                ("compute_us", "double"),
                ("lateness_us", "double"),
                ("overruns", "int64"),
                ("skipped_cycles", "int64"),
            ],
        )
        message("CanFrame", FRAME_FIELDS)
        message("CanFrames", [("frames", "repeated CanFrame")])
        message(
            "Event",
            [
                ("t", "double"),
                ("cycle", "int64"),
                ("kind", "string"),
                ("message", "string"),
                ("data", "string"),
            ],
        )
        pool = descriptor_pool.DescriptorPool()
        pool.Add(fd)
        cls = {
            n: GetMessageClass(pool.FindMessageTypeByName(f"ehs_bench.{n}"))
            for n in ("Cycle", "Timing", "CanFrame", "CanFrames", "Event", *cap.values())
        }
        self.cls = cls
        # a Foxglove protobuf channel's schema: the FileDescriptorSet, serialised
        fds = descriptor_pb2.FileDescriptorSet(file=[fd]).SerializeToString()
        self.schemas = dict.fromkeys(TOPICS, fds)
        # the cycle, generated once from the layout: built with keyword arguments (with upb,
        # faster than setting the fields of a reused message one by one)
        args, parts, row, i = (
            ["t=v[0]", "cycle=v[1]"],
            ['"t": m.t', '"cycle": m.cycle'],
            ["m.t", "m.cycle"],
            2,
        )
        for g, fields in groups:
            args.append(
                f"{g}={cap[g]}("
                + ", ".join(f"{n}=v[{i + j}]" for j, (n, _) in enumerate(fields))
                + ")"
            )
            parts.append(f'"{g}": {{' + ", ".join(f'"{n}": m.{g}.{n}' for n, _ in fields) + "}")
            row += [f"m.{g}.{n}" for n, _ in fields]
            i += len(fields)
        self.enc_cycle = _compile(
            f"def enc(v):\n    return Cycle({', '.join(args)}).SerializeToString()\n", "enc", cls
        )
        self.dec_cycle = _compile(
            f"def dec(b):\n    m = Cycle.FromString(b)\n    return {{{', '.join(parts)}}}\n",
            "dec",
            cls,
        )
        self.row = _compile(
            f"def row(b):\n    m = Cycle.FromString(b)\n    return ({', '.join(row)},)\n",
            "row",
            cls,
        )
        self.dtype = packed_dtype(groups)

    def encoders(self) -> dict[str, Callable]:
        Timing, Frame, Frames, Event = (
            self.cls[n] for n in ("Timing", "CanFrame", "CanFrames", "Event")
        )

        def timing(v: tuple) -> bytes:
            return Timing(
                t=v[0],
                cycle=v[1],
                compute_us=v[2],
                lateness_us=v[3],
                overruns=v[4],
                skipped_cycles=v[5],
            ).SerializeToString()

        def frames(fs: list[Frame]) -> bytes:
            return Frames(
                frames=[
                    Frame(
                        timestamp=ts,
                        id=cob,
                        dlc=dlc,
                        tx=tx,
                        extended=ext,
                        remote=rtr,
                        error=err,
                        data=data,
                    )
                    for ts, cob, tx, dlc, data, ext, rtr, err in fs
                ]
            ).SerializeToString()

        def event(ev: dict) -> bytes:
            return Event(
                t=ev["t"],
                cycle=ev["cycle"],
                kind=ev["kind"],
                message=ev["message"],
                data=_event_json(ev),
            ).SerializeToString()

        return {CYCLE: self.enc_cycle, TIMING: timing, FRAMES: frames, EVENTS: event}

    def decoders(self) -> dict[str, Callable]:
        Timing, Frames, Event = (self.cls[n] for n in ("Timing", "CanFrames", "Event"))
        fnames = [n for n, _ in FRAME_FIELDS]

        def timing(b: bytes) -> dict:
            m = Timing.FromString(b)
            return {
                "t": m.t,
                "cycle": m.cycle,
                "compute_us": m.compute_us,
                "lateness_us": m.lateness_us,
                "overruns": m.overruns,
                "skipped_cycles": m.skipped_cycles,
            }

        def frames(b: bytes) -> list[dict]:
            return [{n: getattr(f, n) for n in fnames} for f in Frames.FromString(b).frames]

        def event(b: bytes) -> dict:
            m = Event.FromString(b)
            ev = {"t": m.t, "cycle": m.cycle, "kind": m.kind, "message": m.message}
            if m.data:
                ev["data"] = json.loads(m.data)
            return ev

        return {CYCLE: self.dec_cycle, TIMING: timing, FRAMES: frames, EVENTS: event}

    def columns(self, payloads: list[bytes]) -> np.ndarray:
        """Parse each message, its fields as a row, one np.array over the rows."""
        row = self.row
        return np.array([row(b) for b in payloads], dtype=self.dtype)


# --- flatbuffers (flatc-style code, written out here: no flatc on this machine) -----------

FB_SLOT = {
    "d": ("PrependFloat64Slot", "Float64Flags", "double"),
    "q": ("PrependInt64Slot", "Int64Flags", "long"),
    "?": ("PrependBoolSlot", "BoolFlags", "bool"),
    "I": ("PrependUint32Slot", "Uint32Flags", "uint"),
    "B": ("PrependUint8Slot", "Uint8Flags", "ubyte"),
}
FB_PREPEND = {
    "d": "PrependFloat64",
    "q": "PrependInt64",
    "?": "PrependBool",
    "I": "PrependUint32",
    "B": "PrependUint8",
}
FB_SIZE = {"d": 8, "q": 8, "?": 1, "I": 4, "B": 1}
# a frame as a struct: C layout (each field aligned to its size), 32 bytes
FB_FRAME = [
    ("timestamp", "d"),
    ("id", "I"),
    ("dlc", "B"),
    ("tx", "?"),
    ("extended", "?"),
    ("remote", "?"),
    ("error", "?"),
] + [(f"data{i}", "B") for i in range(8)]


def fb_struct(members: list[tuple[str, list[str]]]) -> tuple[str, list[int], int]:
    """A struct of nested structs (or plain fields, as one-field members), C layout as flatc
    lays them out: each field aligned to its size, each struct to its largest field and
    padded to a multiple of it. Returns the struct format, every field's offset, the size."""
    offsets, pos, top_align = [], 0, 1
    for _, codes in members:
        align = max(FB_SIZE[c] for c in codes)
        top_align = max(top_align, align)
        pos += -pos % align
        start = pos
        for c in codes:
            pos += -pos % FB_SIZE[c]
            offsets.append(pos)
            pos += FB_SIZE[c]
        if len(codes) > 1:
            pos += -(pos - start) % align
    size = pos + (-pos % top_align)
    flat = [c for _, codes in members for c in codes]
    fmt, cur = ["<"], 0
    for o, c in zip(offsets, flat, strict=True):
        if o > cur:
            fmt.append(f"{o - cur}x")
        fmt.append(c)
        cur = o + FB_SIZE[c]
    if size > cur:
        fmt.append(f"{size - cur}x")
    return "".join(fmt), offsets, size


def fb_create(name: str, codes: list[str], offsets: list[int], size: int, align: int) -> str:
    """A flatc-style CreateX(builder, *fields): Prep, then each field backwards with pads."""
    n = len(codes)
    lines = [
        f"def {name}(b, {', '.join(f'v{i}' for i in range(n))}):",
        f"    b.Prep({align}, {size})",
    ]
    cur = size
    for i in reversed(range(n)):
        gap = cur - (offsets[i] + FB_SIZE[codes[i]])
        if gap:
            lines.append(f"    b.Pad({gap})")
        lines.append(f"    b.{FB_PREPEND[codes[i]]}(v{i})")
        cur = offsets[i]
    lines.append("    return b.Offset()")
    return "\n".join(lines) + "\n"


def fb_table(name: str, fields: list[tuple[str, str]]) -> tuple[str, str]:
    """Encoder and decoder source for a table of scalars and strings, as flatc's Python
    output does it: strings first, then a Prepend*Slot a field (defaults left out)."""
    pre, slots, get = [], [], []
    for i, (n, c) in enumerate(fields):
        vo = 4 + 2 * i
        if c == "str":
            pre.append(f"    o_{n} = _b.CreateString({n})")
            slots.append(f"    _b.PrependUOffsetTRelativeSlot({i}, o_{n}, 0)")
            get.append(
                f"    o = _t.Offset({vo})\n    {n} = _t.String(o + _t.Pos).decode() if o else ''"
            )
        else:
            slots.append(f"    _b.{FB_SLOT[c][0]}({i}, {n}, 0)")
            default = {"?": "False", "d": "0.0"}.get(c, "0")
            get.append(
                f"    o = _t.Offset({vo})\n"
                f"    {n} = _t.Get(N.{FB_SLOT[c][1]}, o + _t.Pos) if o else {default}"
            )
    args = ", ".join(n for n, _ in fields)
    enc = (
        f"def enc(_b, {args}):\n    _b.Clear()\n"
        + "".join(p + "\n" for p in pre)
        + f"    _b.StartObject({len(fields)})\n"
        + "\n".join(slots)
        + "\n    _b.Finish(_b.EndObject())\n    return bytes(_b.Output())\n"
    )
    dec = (
        "def dec(buf):\n    _t = Table(buf, U(buf, 0)[0])\n"
        + "\n".join(get)
        + "\n    return {"
        + ", ".join(f'"{n}": {n}' for n, _ in fields)
        + "}\n"
    )
    return enc, dec


class Flatbuffers:
    name = "flatbuffers"
    per_frame = False
    raw = False  # flatbuffers-raw: structs packed by struct.Struct into the builder

    def __init__(self, groups: tuple) -> None:
        import flatbuffers  # noqa: PLC0415
        from flatbuffers import number_types  # noqa: PLC0415
        from flatbuffers.table import Table  # noqa: PLC0415

        self.groups, self.nest, self.Table = groups, nester(groups), Table
        # flatbuffers has no empty structs: an empty group is left out
        members = [("t", ["d"]), ("cycle", ["q"])] + [
            (g, [CODE[k] for _, k in fields]) for g, fields in groups if fields
        ]
        fmt, offsets, self.size = fb_struct(members)
        self.cycle_struct = struct.Struct(fmt)
        codes = [c for _, _, c in flat_fields(groups)]
        names = [n if g is None else f"{g}.{n}" for g, n, _ in flat_fields(groups)]
        self.dtype = np.dtype(
            {
                "names": names,
                "formats": [NP[c] for c in codes],
                "offsets": offsets,
                "itemsize": self.size,
            }
        )
        ffmt, foffs, self.frame_size = fb_struct([(n, [c]) for n, c in FB_FRAME])
        self.frame_struct = struct.Struct(ffmt)
        env: dict[str, Any] = {
            "N": number_types,
            "Table": Table,
            "U": struct.Struct("<I").unpack_from,
        }
        self.create_cycle = _compile(
            fb_create("create", codes, offsets, self.size, 8), "create", env
        )
        self.create_frame = _compile(
            fb_create("create", [c for _, c in FB_FRAME], foffs, self.frame_size, 8), "create", env
        )
        self.tables = {
            TIMING: [
                ("t", "d"),
                ("cycle", "q"),
                ("compute_us", "d"),
                ("lateness_us", "d"),
                ("overruns", "q"),
                ("skipped_cycles", "q"),
            ],
            EVENTS: [
                ("t", "d"),
                ("cycle", "q"),
                ("kind", "str"),
                ("message", "str"),
                ("data", "str"),
            ],
        }
        self.fns = {
            t: tuple(
                _compile(src, fn, env)
                for src, fn in zip(fb_table(t, f), ("enc", "dec"), strict=True)
            )
            for t, f in self.tables.items()
        }
        self.builders = {t: flatbuffers.Builder(1024) for t in TOPICS}
        self.schemas = dict.fromkeys(TOPICS, self.fbs().encode())  # text: .bfbs needs flatc

    def fbs(self) -> str:
        """The schema as .fbs text (flatc would compile it to the .bfbs Foxglove wants)."""
        out = [
            f"struct Cycle{g.title()} {{ "
            + " ".join(f"{n}:{FB_SLOT[CODE[k]][2]};" for n, k in fields)
            + " }"
            for g, fields in self.groups
            if fields
        ]
        out.append(
            "struct CycleData { t:double; cycle:long; "
            + " ".join(f"{g}:Cycle{g.title()};" for g, f in self.groups if f)
            + " }"
        )
        out.append("table Cycle { data:CycleData; }")
        out.append(
            "struct CanFrame { timestamp:double; id:uint; dlc:ubyte; tx:bool; "
            "extended:bool; remote:bool; error:bool; data:[ubyte:8]; }"
        )
        out.append("table CanFrames { frames:[CanFrame]; }")
        for t, fields in self.tables.items():
            out.append(
                f"table {t.rsplit('/', 1)[1].title()} {{ "
                + " ".join(f"{n}:{'string' if c == 'str' else FB_SLOT[c][2]};" for n, c in fields)
                + " }"
            )
        return "\n".join(out) + "\n"

    def encoders(self) -> dict[str, Callable]:
        bc, bt, bf, be = (self.builders[t] for t in TOPICS)
        create_c, create_f, raw = self.create_cycle, self.create_frame, self.raw
        size, fsize = self.size, self.frame_size
        pack_c, pack_f = self.cycle_struct.pack, self.frame_struct.pack
        enc_t, enc_e = self.fns[TIMING][0], self.fns[EVENTS][0]

        def put(b: Any, data: bytes) -> None:  # raw: bytes where the Prepends would go
            b.head -= len(data)
            b.Bytes[b.head : b.head + len(data)] = data

        def cycle(v: tuple) -> bytes:
            bc.Clear()
            bc.StartObject(1)
            if raw:
                bc.Prep(8, size)
                put(bc, pack_c(*v))
                off = bc.Offset()
            else:
                off = create_c(bc, *v)
            bc.PrependStructSlot(0, off, 0)
            bc.Finish(bc.EndObject())
            return bytes(bc.Output())

        def frames(fs: list[Frame]) -> bytes:
            bf.Clear()
            bf.StartVector(fsize, len(fs), 8)
            if raw:
                put(
                    bf,
                    b"".join(
                        [
                            pack_f(ts, cob, dlc, tx, ext, rtr, err, *data.ljust(8, b"\0"))
                            for ts, cob, tx, dlc, data, ext, rtr, err in fs
                        ]
                    ),
                )
            else:
                for ts, cob, tx, dlc, data, ext, rtr, err in reversed(fs):
                    create_f(bf, ts, cob, dlc, tx, ext, rtr, err, *data.ljust(8, b"\0"))
            vec = bf.EndVector()
            bf.StartObject(1)
            bf.PrependUOffsetTRelativeSlot(0, vec, 0)
            bf.Finish(bf.EndObject())
            return bytes(bf.Output())

        def event(ev: dict) -> bytes:
            return enc_e(be, ev["t"], ev["cycle"], ev["kind"], ev["message"], _event_json(ev))

        return {CYCLE: cycle, TIMING: lambda v: enc_t(bt, *v), FRAMES: frames, EVENTS: event}

    def _struct_at(self) -> Callable[[bytes], int]:
        """Where a buffer's first field (an inline struct, or a vector) is, via its vtable."""
        Table, U = self.Table, struct.Struct("<I").unpack_from

        def at(buf: bytes) -> int:
            t = Table(buf, U(buf, 0)[0])
            return t.Offset(4) + t.Pos

        return at

    def decoders(self) -> dict[str, Callable]:
        at, unpack, nest = self._struct_at(), self.cycle_struct.unpack_from, self.nest
        frame, fsize, U = self.frame_struct.unpack_from, self.frame_size, struct.Struct("<I")
        dec_e = self.fns[EVENTS][1]
        names = [n for n, _ in FB_FRAME[:7]]

        def frames(buf: bytes) -> list[dict]:
            p = at(buf)
            p += U.unpack_from(buf, p)[0]  # the vector: its length, then the structs
            (n,) = U.unpack_from(buf, p)
            out = []
            for i in range(n):
                v = frame(buf, p + 4 + i * fsize)
                d = dict(zip(names, v[:7], strict=True))
                d["data"] = bytes(v[7:])
                out.append(d)
            return out

        def event(b: bytes) -> dict:
            ev = dec_e(b)
            data = ev.pop("data")
            if data:
                ev["data"] = json.loads(data)
            return ev

        return {
            CYCLE: lambda b: nest(unpack(b, at(b))),
            TIMING: self.fns[TIMING][1],
            FRAMES: frames,
            EVENTS: event,
        }

    def columns(self, payloads: list[bytes]) -> np.ndarray:
        """Each buffer's struct found through its vtable, the structs joined, one frombuffer."""
        at, n = self._struct_at(), self.size
        return np.frombuffer(b"".join([b[(p := at(b)) : p + n] for b in payloads]), self.dtype)


class FlatbuffersRaw(Flatbuffers):
    name = "flatbuffers-raw"
    raw = True


# --- checks -------------------------------------------------------------------------------


def _get(d: Any, k: str) -> Any:
    return d[k] if isinstance(d, dict) or hasattr(d, "dtype") else getattr(d, k)


def _frame_values(d: Any) -> tuple:
    """A decoded frame (JSON dict, dict, numpy record, mcap_ros2 object) as a Frame."""
    data = _get(d, "data")
    if isinstance(data, str):
        data = bytes.fromhex(data)
    dlc, remote = int(_get(d, "dlc")), bool(_get(d, "remote"))
    data = bytes(bytearray(data))[: 0 if remote else min(dlc, 8)]  # fixed 8: first dlc
    tx = _get(d, "direction") == "tx" if "direction" in _keys(d) else bool(_get(d, "tx"))
    return (
        float(_get(d, "timestamp")),
        int(_get(d, "id")),
        tx,
        dlc,
        data,
        bool(_get(d, "extended")),
        remote,
        bool(_get(d, "error")),
    )


def _keys(d: Any) -> Any:
    if isinstance(d, dict):
        return d
    if hasattr(d, "dtype"):
        return d.dtype.names
    return dir(d)


def canon(topic: str, d: Any, groups: tuple) -> tuple:
    """A decoded message as comparable loop values."""
    if topic == CYCLE:
        v: list[Any] = [_get(d, "t"), _get(d, "cycle")]
        v += [_get(_get(d, g), n) for g, fields in groups for n, _ in fields]
    elif topic == TIMING:
        v = [_get(d, k) for k in TIMING_KEYS]
    elif topic == FRAMES:
        frames = d if isinstance(d, list) or hasattr(d, "dtype") else d.frames
        return tuple(_frame_values(f) for f in frames)
    else:
        data = d.get("data") if isinstance(d, dict) else (json.loads(d.data) if d.data else None)
        v = [_get(d, "t"), _get(d, "cycle"), _get(d, "kind"), _get(d, "message"), data or None]
    return _exact(v)


def _exact(v: Any) -> tuple:
    """Floats by repr (NaN equal to NaN, -0.0 apart from 0.0); None (JSON's NaN) as NaN."""
    return tuple("nan" if x is None else repr(x) if isinstance(x, float) else x for x in v)


def _want(topic: str, v: Any, groups: tuple) -> tuple:
    if topic == FRAMES:
        return tuple(v)
    if topic == EVENTS:
        return canon(EVENTS, v, groups)
    return _exact(v)


def check(cands: list[Any], sample: Sample) -> dict[str, int]:
    """Every candidate gives back what it was given; cdr's bytes are mcap_ros2's, but for
    zero bytes after CDR's end (the count of such messages by topic is returned)."""
    cyc = sample.values(CYCLE)
    for c in cands:
        enc, dec = c.encoders(), c.decoders()
        for topic in TOPICS:
            for v in sample.values(topic):
                data = enc[topic](v)
                got = canon(topic, dec[topic](data), sample.groups)
                if got != _want(topic, v, sample.groups):
                    raise AssertionError(f"{c.name} {topic}: {v!r} came back as {got!r}")
        cols = c.columns([enc[CYCLE](v) for v in cyc])
        for i, name in enumerate(cols.dtype.names):
            want = np.array([v[i] for v in cyc], dtype=cols.dtype[name])
            if not np.array_equal(cols[name], want, equal_nan=cols.dtype[name].kind == "f"):
                raise AssertionError(f"{c.name} columns: {name} differs")
    by = {c.name: c.encoders() for c in cands}
    trailing = dict.fromkeys(TOPICS, 0)
    for topic in TOPICS:
        for v in sample.values(topic):
            a, b = by["cdr"][topic](v), by["cdr-mcap_ros2"][topic](v)
            if a[: len(b)] != b or a[len(b) :].strip(b"\0"):
                raise AssertionError(
                    f"cdr {topic}: {a[:64].hex()}... but mcap_ros2 gives {b[:64].hex()}..."
                )
            trailing[topic] += len(a) > len(b)
    return {t: n for t, n in trailing.items() if n}


# --- measuring ----------------------------------------------------------------------------


def _time(fn: Callable, items: list) -> float:
    """Seconds a call of fn over items (a real run's values, not one value repeated)."""
    gc.disable()  # as timeit does: a collection lands on whichever call is running
    try:
        t0 = time.thread_time()  # CPU time: the machine is shared, waits are not ours
        for x in items:
            fn(x)
        return (time.thread_time() - t0) / len(items)
    finally:
        gc.enable()


def timings(cands: list[Any], sample: Sample, n_cycles: int, rounds: int) -> dict:
    """Best of rounds [s]: (candidate, topic, "enc"/"dec") a message, (candidate, "cols") a
    chunk of n_cycles cycle messages. The cycles are a chunk's worth from the run's middle,
    with their timings and frames; the events are all the run's."""
    cyc = sample.values(CYCLE)
    mid = len(cyc) // 2 - n_cycles // 2
    lo, hi = cyc[mid][0], cyc[mid + n_cycles - 1][0]
    items = {
        CYCLE: cyc[mid : mid + n_cycles],
        TIMING: [v for v in sample.values(TIMING) if lo <= v[0] <= hi],
        FRAMES: [v for v in sample.values(FRAMES) if lo <= v[0][0] <= hi],
        EVENTS: sample.values(EVENTS),
    }
    prepared = []
    for c in cands:
        enc, dec = c.encoders(), c.decoders()
        prepared.append((c, enc, dec, {t: [enc[t](v) for v in items[t]] for t in TOPICS}))
    best: dict = {}
    for _ in range(rounds):
        for c, enc, dec, pay in prepared:
            for t in TOPICS:
                for key, fn, xs in (("enc", enc[t], items[t]), ("dec", dec[t], pay[t])):
                    s = _time(fn, xs)
                    best[(c.name, t, key)] = min(best.get((c.name, t, key), s), s)
            s = _time(c.columns, [pay[CYCLE]])
            best[(c.name, "cols")] = min(best.get((c.name, "cols"), s), s)
    return best


def sizes(c: Any, sample: Sample, levels: tuple[int, ...]) -> dict:
    """The whole run encoded: payload bytes and messages per topic, the MCAP message records
    and index entries, and the compressed chunks at each zstd level (1 MiB chunks of the
    file-order mix)."""
    enc = c.encoders()
    chan = {t: i for i, t in enumerate(TOPICS, 1)}
    seq = dict.fromkeys(TOPICS, 0)
    raw, msgs = dict.fromkeys(TOPICS, 0), dict.fromkeys(TOPICS, 0)
    chunks, cur = [], bytearray()
    for topic, log_time, v in sample.order:
        data = enc[topic](v)
        if isinstance(data, list):  # one message a frame
            records = [(d, int(f[0] * 1e9)) for d, f in zip(data, v, strict=True)]
        else:
            records = [(data, log_time)]
        for d, ns in records:
            seq[topic] += 1
            raw[topic] += len(d)
            msgs[topic] += 1
            cur += MSG_RECORD.pack(0x05, 22 + len(d), chan[topic], seq[topic], ns, ns)
            cur += d
            if len(cur) >= CHUNK_SIZE:
                chunks.append(bytes(cur))
                cur = bytearray()
    if cur:
        chunks.append(bytes(cur))
    n = sum(msgs.values())
    out: dict = {
        "raw": raw,
        "msgs": msgs,
        "records": sum(map(len, chunks)),
        "index": INDEX_ENTRY * n,
    }
    for level in levels:
        z = zstandard.ZstdCompressor(level=level)
        out[level] = sum(len(z.compress(ch)) for ch in chunks)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--log", type=Path, help="a run's log (default: run the quickstart)")
    ap.add_argument("--rounds", type=int, default=7)
    ap.add_argument("--cycles", type=int, default=1000, help="cycle messages a chunk decode")
    args = ap.parse_args()
    from ehs_bench import logformat as lf  # noqa: PLC0415 - the checkout's, on PYTHONPATH

    if not hasattr(lf, "FixedLayout"):
        raise SystemExit("this checkout's ehs_bench.logformat has no CDR (FixedLayout)")
    with tempfile.TemporaryDirectory() as tmp:
        log = args.log or run_quickstart(Path(tmp))
        sample = load(log, lf)
        with log.open("rb") as f:
            summary = make_reader(f).get_summary()
    assert summary is not None
    old, g = old_logformat(), sample.groups
    cands: list[Any] = [
        Json(g, old),
        JsonDumps(g, old),
        JsonBatched(g, old),
        Cdr(g, lf),
        CdrUnpack(g, lf),
        CdrMcapRos2(g, lf),
        Protobuf(g),
        Flatbuffers(g),
        FlatbuffersRaw(g),
    ]
    trailing = check(cands, sample)
    n_cyc = len(sample.values(CYCLE))
    per_cycle = {t: len(sample.values(t)) / n_cyc for t in TOPICS}
    codes = [c for _, _, c in flat_fields(g)]
    n_frames = sum(map(len, sample.values(FRAMES)))
    print(
        f"values: {log.name}: {n_cyc} cycles, {n_frames} frames "
        f"({n_frames / len(sample.values(FRAMES)):.2f} a /can/frames message), "
        f"{len(sample.values(EVENTS))} events"
    )
    print(
        f"/bench/cycle: {len(codes)} fields: {codes.count('d')} float64, "
        f"{codes.count('q')} int64 (cycle and statuses), {codes.count('?')} bool, "
        f"{len(g)} groups"
    )
    print(
        f"checked: all {len(cands)} candidates decode what they encoded, messages and "
        "columns; cdr's bytes are mcap_ros2's for every message"
        + "".join(
            f"; but {n} {t} messages end in zero bytes past CDR's end" for t, n in trailing.items()
        )
    )
    best = timings(cands, sample, args.cycles, args.rounds)
    sz = {c.name: sizes(c, sample, (1, 3, 6)) for c in cands}
    base = "json"
    print(
        f"\nper message [us], best of {args.rounds} rounds; x = / {base} in this run; "
        f"/can/frames = one cycle's frames ({base}, json-dumps: one message a frame)"
    )
    print(
        f"{'topic':14s} {'candidate':16s} {'encode':>8s} {'x':>6s} {'decode':>8s} {'x':>6s}"
        f" {'bytes':>7s} {'x':>6s}"
    )
    for t in TOPICS:
        n_t = len(sample.values(t))
        for c in cands:
            e, d = best[(c.name, t, "enc")] * 1e6, best[(c.name, t, "dec")] * 1e6
            eb, db = best[(base, t, "enc")] * 1e6, best[(base, t, "dec")] * 1e6
            b, bb = sz[c.name]["raw"][t] / n_t, sz[base]["raw"][t] / n_t
            print(
                f"{t:14s} {c.name:16s} {e:8.2f} {e / eb:6.2f} {d:8.2f} {d / db:6.2f}"
                f" {b:7.1f} {b / bb:6.2f}"
            )

    def mix(name: str, key: str) -> float:
        return sum(best[(name, t, key)] * per_cycle[t] for t in TOPICS) * 1e6

    print(
        f"\na cycle's messages [us] (the run's mix), and a chunk's {args.cycles} "
        "/bench/cycle messages to numpy columns"
    )
    print(
        f"{'candidate':16s} {'encode':>8s} {'x':>6s} {'decode':>8s} {'x':>6s}"
        f" {'columns':>9s} {'x':>6s} {'us/msg':>7s}"
    )
    for c in cands:
        col, colb = best[(c.name, "cols")] * 1e3, best[(base, "cols")] * 1e3
        em, dm = mix(c.name, "enc"), mix(c.name, "dec")
        print(
            f"{c.name:16s} {em:8.2f} {em / mix(base, 'enc'):6.2f} {dm:8.2f}"
            f" {dm / mix(base, 'dec'):6.2f} {col:7.2f}ms {col / colb:6.2f}"
            f" {col * 1e3 / args.cycles:7.3f}"
        )
    print(
        "\nlog bytes a cycle: payloads; MCAP message records (header + payload) and index "
        "entries; zstd-compressed chunks + the index entries, at levels 1, 3, 6"
    )
    print(
        f"{'candidate':16s} {'msgs':>5s} {'payload':>8s} {'records':>8s} {'index':>6s}"
        + "".join(f" {'zstd' + str(lv):>7s} {'x':>5s}" for lv in (1, 3, 6))
    )
    for c in cands:
        s, sb = sz[c.name], sz[base]
        line = (
            f"{c.name:16s} {sum(s['msgs'].values()) / n_cyc:5.2f}"
            f" {sum(s['raw'].values()) / n_cyc:8.1f} {s['records'] / n_cyc:8.1f}"
            f" {s['index'] / n_cyc:6.1f}"
        )
        for lv in (1, 3, 6):
            tot, totb = s[lv] + s["index"], sb[lv] + sb["index"]
            line += f" {tot / n_cyc:7.1f} {tot / totb:5.2f}"
        print(line)
    written = sum(ci.compressed_size for ci in summary.chunk_indexes)
    raw_written = sum(ci.uncompressed_size for ci in summary.chunk_indexes)
    print(
        f"(the run's own log ({next(iter(summary.channels.values())).message_encoding}): "
        f"chunks {written / n_cyc:.1f} B a cycle compressed, {raw_written / n_cyc:.1f} "
        "uncompressed, index entries not counted)"
    )
    print("\nthe schema a channel carries [bytes]: " + ", ".join(TOPICS))
    for c in cands:
        print(f"{c.name:16s} " + ", ".join(str(len(c.schemas[t])) for t in TOPICS))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

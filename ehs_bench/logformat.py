"""What the log holds: its topics, the JSON Schema of every channel, and the encoders from the
loop's tuples to the JSON bytes the writer process logs.

The loop side ships tuples (cheap to build and to pickle); the writer turns them into JSON
with %-templates compiled once from the layout (a third of json.dumps' cost).
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, NamedTuple

if TYPE_CHECKING:
    import can

TOPIC_FRAMES = "/can/frames"
TOPIC_CYCLE = "/bench/cycle"
TOPIC_TIMING = "/bench/timing"
TOPIC_EVENTS = "/bench/events"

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


class Encoders(NamedTuple):
    """The writer's encoders, one per topic, each giving a message's JSON bytes."""

    frame: Callable[..., bytes]  # frame_record's fields, in its order
    cycle: Callable[[tuple], bytes]
    timing: Callable[[tuple], bytes]
    event: Callable[[dict], bytes]


def encoders(layout: CycleLayout) -> Encoders:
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

    return Encoders(frame, cycle, timing, event)

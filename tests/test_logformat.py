"""The log's CDR layouts against an independent implementation: mcap_ros2's encoder and
decoder, built from the same ros2msg schema text the log carries."""

from __future__ import annotations

import math

import numpy as np
import pytest
from mcap_ros2._dynamic import generate_dynamic, serialize_dynamic

from ehs_bench.logformat import (
    EVENT_SCHEMA,
    EVENT_SCHEMA_NAME,
    FRAME_ENTRY,
    FRAMES_SCHEMA,
    FRAMES_SCHEMA_NAME,
    TIMING,
    CycleLayout,
    FixedLayout,
    decode_event,
    decode_frames,
    encode_event,
    frames_head,
)

# every kind, and a bool before a float64 and an int64 (CDR pads to their alignment)
LAYOUT = CycleLayout(
    (
        ("reference", (("x", "number"), ("v", "number"))),
        ("stale", (("lvdt", "boolean"), ("valve", "boolean"), ("load_cell", "boolean"))),
        ("status", (("lvdt", "integer"), ("valve", "integer"))),
        ("current", (("requested_ma", "number"), ("saturated", "boolean"))),
        ("plant", (("x1", "number"), ("f_l", "number"))),
    )
)
VALUES = (0.125, 7, 1.5, -2.25e-3, True, False, True, 3, 1031, -9.75, True, 1e7, math.nan)


def _nested(layout: FixedLayout, values: tuple) -> dict:
    out: dict = {}
    for (name, _), v in zip(layout.flat(), values, strict=True):
        group, dot, sub = name.partition(".")
        if dot:
            out.setdefault(group, {})[sub] = v
        else:
            out[name] = v
    return out


def _plain(obj):
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, bytes):
        return list(obj)
    if hasattr(obj, "__slots__"):
        return {k: _plain(getattr(obj, k)) for k in obj.__slots__}
    return obj


def _same(a, b) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


@pytest.mark.parametrize(
    "layout, values", [(LAYOUT, VALUES), (TIMING, (0.5, 500, 12.5, 0.0, 1, 0))]
)
def test_a_fixed_layout_is_the_bytes_mcap_ros2_makes_of_its_schema(layout, values):
    schema = layout.schema()
    encode = serialize_dynamic(layout.name, schema)[layout.name]
    decode = generate_dynamic(layout.name, schema)[layout.name]
    ours = layout.encode(values)
    assert len(ours) == layout.size
    assert ours == encode(_nested(layout, values))
    assert _same(_plain(decode(ours)), _nested(layout, values))
    assert _same(layout.decode(ours), _nested(layout, values))
    rec = np.frombuffer(ours * 3, layout.dtype)  # three messages: one numpy view
    for (name, _), v in zip(layout.flat(), values, strict=True):
        assert _same(rec[name][2].item(), v), name
    assert FixedLayout.from_schema(layout.name, schema) == FixedLayout(
        layout.name, layout.top, layout.groups
    )


def test_frames_and_events_are_the_bytes_mcap_ros2_makes():
    frames = [
        (0.001, 0x80, 0, True, False, False, False, b""),
        (0.001, 0x181, 6, False, False, False, False, bytes(range(6))),
        (0.0015, 0x1ABCDEF, 8, False, True, True, False, bytes(range(8, 16))),
    ]
    ours = frames_head(3) + b"".join(FRAME_ENTRY.pack(*f) for f in frames)[:-7]
    msg = {
        "frames": [
            dict(
                zip(
                    ("timestamp", "id", "dlc", "tx", "extended", "remote", "error", "data"),
                    (*f[:7], list(f[7].ljust(8, b"\0"))),
                    strict=True,
                )
            )
            for f in frames
        ]
    }
    assert ours == serialize_dynamic(FRAMES_SCHEMA_NAME, FRAMES_SCHEMA)[FRAMES_SCHEMA_NAME](msg)
    rec = decode_frames(ours)
    assert rec["id"].tolist() == [f[1] for f in frames]
    assert bytes(rec["data"][1][:6]) == bytes(range(6)) and rec["extended"].tolist()[2]
    ev = {"t": 1.25, "cycle": 1250, "kind": "trip", "message": "lvdt: stale ü", "data": {"a": [1]}}
    cdr = encode_event(ev)
    enc = serialize_dynamic(EVENT_SCHEMA_NAME, EVENT_SCHEMA)[EVENT_SCHEMA_NAME]
    assert cdr == enc({**ev, "data": '{"a":[1]}'})
    assert decode_event(cdr) == ev
    bare = {"t": 0.0, "cycle": 0, "kind": "start", "message": "run started"}
    assert decode_event(encode_event(bare)) == bare


def test_a_field_name_ros2msg_cannot_carry_is_refused():
    with pytest.raises(ValueError, match="'plant.FL'.*lowercase"):
        CycleLayout((("plant", (("FL", "number"),)),))


def test_an_empty_group_is_left_out_of_the_schema():
    """A controller with no internals on a real rig (no plant group after it): ROS 2 pads an
    empty message to one byte, so the group is not in the schema at all; the bytes are still
    what mcap_ros2 makes of it."""
    layout = CycleLayout((("current", (("applied_ma", "number"),)), ("controller", ())))
    assert "controller" not in layout.schema()
    encode = serialize_dynamic(layout.name, layout.schema())[layout.name]
    assert layout.encode((0.5, 3, 1.25)) == encode(
        {"t": 0.5, "cycle": 3, "current": {"applied_ma": 1.25}}
    )


def test_a_field_named_twice_is_refused():
    with pytest.raises(ValueError, match="named twice"):
        FixedLayout("a/B", (("t", "number"), ("t", "number")), ())

"""Reading a run's MCAP log back in tests, with the mcap library's own reader and, for the CDR
messages, its ROS 2 decoder (mcap_ros2: an independent reading of our ros2msg schemas)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def messages(path: Path, topic: str) -> list[bytes]:
    with open(path, "rb") as f:
        return [m.data for _, _, m in make_reader(f).iter_messages(topics=[topic])]


def _plain(obj: Any) -> Any:
    """A decoded ROS 2 message as plain dicts, lists and numbers."""
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, bytes | bytearray):
        return list(obj)
    slots = getattr(obj, "__slots__", None)
    if slots is not None:
        return {k: _plain(getattr(obj, k)) for k in slots}
    return obj


def _frame(f: dict[str, Any]) -> dict[str, Any]:
    """A CDR frame entry as the JSON log wrote a frame."""
    return {
        "timestamp": f["timestamp"],
        "id": f["id"],
        "direction": "tx" if f["tx"] else "rx",
        "dlc": f["dlc"],
        "data": bytes(f["data"][: 0 if f["remote"] else min(f["dlc"], 8)]).hex(),
        "extended": f["extended"],
        "remote": f["remote"],
        "error": f["error"],
    }


def decoded(path: Path, topic: str) -> list[dict[str, Any]]:
    """The topic's messages as dicts; /can/frames as one dict a frame (its messages carry a
    cycle's frames each); an event's data parsed from its JSON text."""
    out: list[dict[str, Any]] = []
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for _, channel, message in reader.iter_messages(topics=[topic]):
            if channel.message_encoding == "json":
                out.append(json.loads(message.data))
                continue
            reader_decoder = _decoder(reader, channel)
            d = _plain(reader_decoder(message.data))
            if topic == "/can/frames":
                out.extend(_frame(fr) for fr in d["frames"])
            elif topic == "/bench/events":
                ev = {k: d[k] for k in ("t", "cycle", "kind", "message")}
                if d["data"]:
                    ev["data"] = json.loads(d["data"])
                out.append(ev)
            else:
                out.append(d)
    return out


_DECODERS: dict[tuple[str, str], Any] = {}


def _decoder(reader: Any, channel: Any) -> Any:
    schema = reader.get_summary().schemas[channel.schema_id]
    key = (schema.name, schema.data.decode())
    if key not in _DECODERS:
        _DECODERS[key] = DecoderFactory().decoder_for(channel.message_encoding, schema)
    return _DECODERS[key]


def summary_and_metadata(path: Path):
    with open(path, "rb") as f:
        r = make_reader(f)
        return r.get_summary(), {m.name: m.metadata for m in r.iter_metadata()}

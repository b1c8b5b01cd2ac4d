"""Reading a run's MCAP log back in tests, with the mcap library's own reader."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from mcap.reader import make_reader


def messages(path: Path, topic: str) -> list[bytes]:
    with open(path, "rb") as f:
        return [m.data for _, _, m in make_reader(f).iter_messages(topics=[topic])]


def decoded(path: Path, topic: str) -> list[dict[str, Any]]:
    return [json.loads(d) for d in messages(path, topic)]


def summary_and_metadata(path: Path):
    with open(path, "rb") as f:
        r = make_reader(f)
        return r.get_summary(), {m.name: m.metadata for m in r.iter_metadata()}

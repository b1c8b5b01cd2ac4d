"""Reading a run's MCAP log back: per-signal numpy arrays, metadata, events.

Arrays are preallocated from the log's message counts and filled while the messages stream
past, so a long log is held once (as arrays), never as a list of decoded messages.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from mcap.reader import make_reader

from ehs_bench.recorder import TOPIC_CYCLE, TOPIC_EVENTS, TOPIC_TIMING


class LogError(Exception):
    """A log that cannot be read, phrased for the user (names the file)."""


@dataclass
class RunLog:
    """A run's log in arrays: `cycles["measurement.position_m"]`, `timing["compute_us"]`."""

    path: Path
    metadata: dict[str, dict[str, str]]
    cycles: dict[str, np.ndarray] = field(default_factory=dict)
    timing: dict[str, np.ndarray] = field(default_factory=dict)
    events: list[dict[str, Any]] = field(default_factory=list)

    @property
    def experiment(self) -> dict[str, Any]:
        return json.loads(self.metadata["config"]["experiment"])

    @property
    def rig(self) -> dict[str, Any]:
        return json.loads(self.metadata["config"]["rig"])

    @property
    def summary(self) -> dict[str, Any] | None:
        s = self.metadata.get("summary")
        return json.loads(s["json"]) if s else None

    def signal(self, name: str) -> np.ndarray:
        try:
            return self.cycles[name]
        except KeyError:
            raise KeyError(
                f"{self.path}: no signal {name!r} in /bench/cycle; have: "
                f"{', '.join(sorted(self.cycles))}"
            ) from None


def _flatten(msg: dict[str, Any]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in msg.items():
        if isinstance(value, dict):
            for sub, v in value.items():
                out[f"{key}.{sub}"] = v
        else:
            out[key] = value
    return out


def _fill(arrays: dict[str, np.ndarray], i: int, flat: dict[str, Any], n: int) -> None:
    for key, value in flat.items():
        a = arrays.get(key)
        if a is None:
            dtype = bool if isinstance(value, bool) else float
            a = arrays[key] = np.full(n, np.nan) if dtype is float else np.zeros(n, bool)
        a[i] = np.nan if value is None else value


def read_log(path: Path | str, t_range: tuple[float, float] | None = None) -> RunLog:
    """Load /bench/cycle and /bench/timing into arrays (optionally only t in [t0, t1])."""
    path = Path(path)
    try:
        f = open(path, "rb")  # noqa: SIM115 - closed below
    except OSError as exc:
        raise LogError(f"{path}: cannot open: {exc.strerror}") from None
    with f:
        try:
            reader = make_reader(f)
            summary = reader.get_summary()
            metadata = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        except Exception as exc:  # noqa: BLE001 - the mcap reader raises many kinds
            raise LogError(
                f"{path}: not a readable MCAP log ({type(exc).__name__}: {exc})"
            ) from None
        if summary is None or summary.statistics is None:
            raise LogError(f"{path}: the log has no summary section (was the run killed?)")
        counts = {
            summary.channels[c].topic: n
            for c, n in summary.statistics.channel_message_counts.items()
        }
        log = RunLog(path, metadata)
        sizes = {TOPIC_CYCLE: counts.get(TOPIC_CYCLE, 0), TOPIC_TIMING: counts.get(TOPIC_TIMING, 0)}
        idx = {TOPIC_CYCLE: 0, TOPIC_TIMING: 0}
        for _, channel, message in reader.iter_messages(
            topics=[TOPIC_CYCLE, TOPIC_TIMING, TOPIC_EVENTS], log_time_order=False
        ):
            msg = json.loads(message.data)
            topic = channel.topic
            if topic == TOPIC_EVENTS:
                log.events.append(msg)
                continue
            t = msg.get("t")
            if t_range is not None and t is not None and not t_range[0] <= t <= t_range[1]:
                continue
            target = log.cycles if topic == TOPIC_CYCLE else log.timing
            _fill(target, idx[topic], _flatten(msg), sizes[topic])
            idx[topic] += 1
    log.cycles = {k: v[: idx[TOPIC_CYCLE]] for k, v in log.cycles.items()}
    log.timing = {k: v[: idx[TOPIC_TIMING]] for k, v in log.timing.items()}
    return log

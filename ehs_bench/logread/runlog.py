"""What a read log is: `RunLog` (per-signal arrays, metadata, events), `LogIntegrity` (how
much of the file was read) and `LogError` (a log that cannot be read, said in one line)."""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np


class LogError(Exception):
    """A log that cannot be read, phrased for the user (one line, names the file)."""


@dataclass
class LogIntegrity:
    """How much of the file was read, and what was missing."""

    complete: bool  # the data section ended properly and the summary section was there
    summary_section: bool
    chunks: int  # chunks read
    file_bytes: int
    skipped_bytes: int = 0  # an unfinished (or, salvaging, damaged) tail that was not read
    note: str = ""  # '' when complete, else one sentence saying what was missing


@dataclass
class RunLog:
    """A run's log in arrays: `cycles["measurement.position_m"]`, `timing["compute_us"]`.

    `cycles` and `timing` hold one array per flattened field (`group.field`), float64 except
    integer fields (int64: `cycle`, `status.*`, `overruns`, ...) and booleans (`stale.*`,
    `current.saturated`); JSON null is NaN. `events` are all of the log's events, whatever
    the time range. `exchanges`, for the log of an EtherCAT run: its /ethercat/frames
    counted, {"logged", "lost", "wrong_wkc"} (whatever the time range; None: not EtherCAT).
    """

    path: Path
    metadata: dict[str, dict[str, str]]
    cycles: dict[str, np.ndarray] = field(default_factory=dict)
    timing: dict[str, np.ndarray] = field(default_factory=dict)
    events: list[dict[str, Any]] = field(default_factory=list)
    exchanges: dict[str, int] | None = None
    integrity: LogIntegrity | None = None

    def _config(self, key: str) -> dict[str, Any]:
        try:
            return json.loads(self.metadata["config"][key])
        except (KeyError, ValueError):
            raise LogError(
                f"{self.path}: no `config` metadata with the {key} (not an ehs-bench log?)"
            ) from None

    @property
    def experiment(self) -> dict[str, Any]:
        """The resolved experiment (every gain, the faults, seed, duration, mode)."""
        return self._config("experiment")

    @property
    def rig(self) -> dict[str, Any]:
        """The resolved rig (devices, safety limits, and `simulation` on a simulated rig)."""
        return self._config("rig")

    @property
    def run(self) -> dict[str, str]:
        """The `run` metadata record: controller, rig, mode, rate_hz, seed, duration_s."""
        try:
            return self.metadata["run"]
        except KeyError:
            raise LogError(f"{self.path}: no `run` metadata (not an ehs-bench log?)") from None

    def run_number(self, key: str, kind: type = float) -> Any:
        """A field of the `run` metadata as a number (`kind`); LogError naming the field and
        the file if it is missing or not a number (a foreign MCAP file)."""
        run = self.run
        if key not in run:
            raise LogError(f"{self.path}: the `run` metadata has no {key} (not an ehs-bench log?)")
        try:
            value = kind(run[key])
        except (TypeError, ValueError):
            raise LogError(
                f"{self.path}: the `run` metadata's {key} is {run[key]!r}, expected a number"
            ) from None
        return value

    @property
    def rate_hz(self) -> float:
        """The run's control rate; LogError unless the `run` metadata gives a positive one."""
        rate = self.run_number("rate_hz")
        if not (rate > 0 and math.isfinite(rate)):
            raise LogError(
                f"{self.path}: the `run` metadata's rate_hz is {rate:g}, expected a positive rate"
            )
        return rate

    @property
    def summary(self) -> dict[str, Any] | None:
        """The summary the run logged at its end (None if it never got there)."""
        s = self.metadata.get("summary")
        return json.loads(s["json"]) if s else None

    @property
    def stop(self) -> dict[str, Any] | None:
        """The run's stop event (None if the bench died before it)."""
        return next((e for e in reversed(self.events) if e.get("kind") == "stop"), None)

    @property
    def trips(self) -> list[dict[str, Any]]:
        """The safety trips (warnings excluded), as the run's summary lists them."""
        return [e.get("data", {}) for e in self.events if e.get("kind") == "trip"]

    @property
    def faults(self) -> list[dict[str, Any]]:
        """Injected faults starting and ending: {kind, params, t, what, index, message}."""
        return [e.get("data", {}) for e in self.events if e.get("kind") == "fault"]

    def signal(self, name: str) -> np.ndarray:
        try:
            return self.cycles[name]
        except KeyError:
            raise KeyError(
                f"{self.path}: no signal {name!r} in /bench/cycle; have: "
                f"{', '.join(sorted(self.cycles))}"
            ) from None

"""A study's folder as data: `results.jsonl` (one line per finished point, appended and
flushed as it finishes, so an interrupted study keeps what ran), `points.csv` (the table,
one row per point, rewritten at the end) beside the study's report.

A rerun into the same folder resumes: a point whose inputs (`fingerprint`: the experiment, rig,
controller, gains, seed and length it runs with, and the bench's version) match a line whose
run completed or tripped is not run again; with `--log all` its log must still be there. An
aborted, failed or not-run point runs again."""

from __future__ import annotations

import csv
import hashlib
import json
import os
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

from ehs_bench import __version__
from ehs_bench.core.loading import ConfigError
from ehs_bench.sweep.grid import Point
from ehs_bench.sweep.pool import Outcome

RESULTS = "results.jsonl"
TABLE = "points.csv"
FINAL = ("completed", "tripped")  # the statuses a resumed study keeps
# the summary's figures a row carries: metrics_true (the plant's true position) first
TRUE_KEYS = ("rms_error_m", "max_abs_error_m", "mean_abs_error_m")
MEASURED_KEYS = (
    "rms_error_m",
    "max_abs_error_m",
    "mean_abs_error_m",
    "max_abs_current_ma",
    "saturated_fraction",
)


def fingerprint(point: Point) -> str:
    """What a point's result depends on, hashed: equal inputs, equal (lockstep) result."""
    plan = point.plan
    data = {
        "experiment": plan.experiment.model_dump(mode="json"),
        "rig": plan.rig.config.model_dump(mode="json"),
        "controller": plan.controller_cls.name,
        "gains": plan.gains.model_dump(mode="json"),
        "seed": point.seed,
        "duration_s": point.duration_s,
        "faults": [f.model_dump(mode="json") for f in plan.faults],
        "version": __version__,
    }
    text = json.dumps(data, sort_keys=True, allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()[:32]


class Store:
    """The folder's results file: what earlier runs of the study finished, and the appends of
    this one."""

    def __init__(self, out_dir: Path) -> None:
        self.out_dir = out_dir
        self.path = out_dir / RESULTS
        self._file: Any = None
        self.other_inputs = 0  # finished lines in the file for inputs this study does not run

    def finished(self, points: Sequence[Point], log: bool) -> dict[int, Outcome]:
        """The points (by index) an earlier run of this study in the folder completed or
        tripped, with the same inputs (and, when `log`, a log that is still there)."""
        if not self.path.exists():
            return {}
        by_print: dict[str, dict[str, Any]] = {}
        try:
            lines = self.path.read_text(encoding="utf-8").splitlines()
        except (OSError, UnicodeDecodeError) as exc:
            raise ConfigError(f"{self.path}: cannot read the study's results: {exc}") from None
        for line in lines:
            try:
                row = json.loads(line)
            except json.JSONDecodeError:  # a line cut short by a kill: that point reruns
                continue
            if isinstance(row, dict) and row.get("status") in FINAL and row.get("fingerprint"):
                by_print[row["fingerprint"]] = row
        out: dict[int, Outcome] = {}
        prints = [(fingerprint(p), p) for p in points]  # equal inputs: one row serves both
        mine = {f for f, _ in prints}
        self.other_inputs = sum(f not in mine for f in by_print)
        for f, p in prints:
            row = by_print.get(f)
            if row is None:
                continue
            s = row.get("summary")
            if not isinstance(s, dict):
                continue
            if log and not (s.get("log") and Path(s["log"]).exists()):
                continue
            out[p.index] = Outcome(p, row["status"], s)
        return out

    def resume_text(self, n_done: int, n_points: int) -> str | None:
        """What `finished` found, as a line for stderr (None: nothing to say)."""
        if not n_done and not self.other_inputs:
            return None
        text = f"resuming: {n_done} of {n_points} points complete in {self.path}"
        if self.other_inputs:
            text += (
                f" ({self.other_inputs} finished results there are for other inputs: kept in "
                "the file, not used)"
            )
        return text

    def append(self, outcome: Outcome) -> None:
        """One finished point, as one line, on disk before the next point is heard."""
        if self._file is None:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            self._file = self.path.open("a", encoding="utf-8")
            if self._file.tell() and not self.path.read_bytes().endswith(b"\n"):
                self._file.write("\n")  # a line torn by a kill stays alone (and is skipped)
        row = outcome.as_dict() | {"fingerprint": fingerprint(outcome.point)}
        if outcome.point.sample is not None:
            row["sample"] = outcome.point.sample
        row["controller"] = outcome.point.plan.controller_cls.name
        self._file.write(json.dumps(row, allow_nan=False) + "\n")
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def _number(value: Any) -> str:
    """A CSV cell that reads back to the same float (repr), or empty for none."""
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return repr(value)
    return "" if value is None else str(value)


def rows(
    outcomes: Iterable[Outcome], keys: Sequence[str], extra: Mapping[int, Mapping[str, Any]]
) -> tuple[list[str], list[list[str]]]:
    """The table's header and rows: the point, its varied `keys`' values, its status and
    figures, and per point any `extra` columns (by index)."""
    extra_keys: list[str] = []
    for e in extra.values():
        extra_keys += [k for k in e if k not in extra_keys]
    head = [
        "index",
        "sample",
        "controller",
        *keys,
        "seed",
        "status",
        *(f"true.{k}" for k in TRUE_KEYS),
        *(f"measured.{k}" for k in MEASURED_KEYS),
        *extra_keys,
        "n_cycles",
        "trip",
        "wall_s",
        "log",
        "error",
    ]
    out: list[list[str]] = []
    for o in outcomes:
        s = o.summary or {}
        mt = s.get("metrics_true") or {}
        m = s.get("metrics") or {}
        trips = s.get("trips") or []
        first = trips[0] if trips and isinstance(trips[0], dict) else {}
        e = extra.get(o.point.index, {})
        out.append(
            [
                str(o.point.index),
                _number(o.point.sample),
                o.point.plan.controller_cls.name,
                *(_number(o.point.values.get(k)) for k in keys),
                str(o.point.seed),
                o.status,
                *(_number(mt.get(k)) for k in TRUE_KEYS),
                *(_number(m.get(k)) for k in MEASURED_KEYS),
                *(_number(e.get(k)) for k in extra_keys),
                _number(s.get("n_cycles")),
                str(first.get("limit", "")),
                _number(s.get("wall_s")),
                _number(s.get("log")),
                o.error,
            ]
        )
    return head, out


def write_table(
    out_dir: Path,
    outcomes: Iterable[Outcome],
    keys: Sequence[str],
    extra: Mapping[int, Mapping[str, Any]] | None = None,
) -> Path:
    """points.csv: one row per point (floats as repr: they read back exactly)."""
    head, body = rows(outcomes, keys, extra or {})
    path = out_dir / TABLE
    tmp = path.with_suffix(".csv.tmp")
    with tmp.open("w", encoding="utf-8", newline="") as f:
        w = csv.writer(f)
        w.writerow(head)
        w.writerows(body)
    tmp.replace(path)
    return path

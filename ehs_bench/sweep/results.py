"""A sweep's results: its outcomes sorted by a metric, best first, as a table, and as one
strict-JSON report (`--json`, sweep.json)."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ehs_bench.bench import finite
from ehs_bench.core.loading import ConfigError
from ehs_bench.core.values import number_text
from ehs_bench.metrics import tracking_metrics
from ehs_bench.sweep.grid import Sweep, run_command, short_value
from ehs_bench.sweep.pool import Outcome

METRICS = tuple(tracking_metrics(np.zeros(0), np.zeros(0), np.zeros(0)))  # the summary's keys
_STATUS_RANK = {"completed": 0, "tripped": 1, "aborted": 2, "error": 3, "not run": 4}


# -- the results ---------------------------------------------------------------------------
def resolve_metric(spec: str) -> tuple[str, str]:
    """`--sort`: a metrics key (of metrics_true, the plant's true position), or
    `metrics.KEY` (measured by the LVDT) / `metrics_true.KEY`; -> (block, key)."""
    block, dot, key = spec.rpartition(".")
    if not dot:
        block = "metrics_true"
    if block in ("metrics", "metrics_true") and key in METRICS:
        return block, key
    raise ConfigError(
        f"--sort: unknown metric {spec!r}; expected one of {', '.join(METRICS)} "
        "(of metrics_true), or metrics.KEY for the measured position"
    )


def _metric(outcome: Outcome, block: str, key: str) -> float | None:
    s = outcome.summary
    if s is None:
        return None
    value = (s.get(block) or s.get("metrics") or {}).get(key)
    return value if isinstance(value, (int, float)) and math.isfinite(value) else None


def sort_outcomes(outcomes: Sequence[Outcome], sort: str) -> list[Outcome]:
    """Best first: completed before tripped before the rest, then by the metric, smallest
    first (every metric is an error, a current or a share of saturated cycles)."""
    block, key = resolve_metric(sort)

    def rank(o: Outcome) -> tuple[int, int, float, int]:
        v = _metric(o, block, key)
        return (_STATUS_RANK.get(o.status, 9), v is None, v or 0.0, o.point.index)

    return sorted(outcomes, key=rank)


def best(outcomes_sorted: Sequence[Outcome]) -> Outcome | None:
    """The first completed point of a sorted list (a tripped run is no candidate)."""
    return next((o for o in outcomes_sorted if o.status == "completed"), None)


def sweep_status(outcomes: Sequence[Outcome], stop_reason: str) -> str:
    """completed (every point completed or tripped), interrupted, or incomplete."""
    if stop_reason:
        return "interrupted"
    if all(o.status in ("completed", "tripped") for o in outcomes):
        return "completed"
    return "incomplete"


def report(
    sweep: Sweep,
    outcomes: Sequence[Outcome],
    *,
    sort: str,
    jobs: int,
    wall_s: float,
    stop_reason: str = "",
) -> dict[str, Any]:
    """The sweep as one strict-JSON object (`--json`, and sweep.json): points best first."""
    ordered = sort_outcomes(outcomes, sort)
    top = best(ordered)
    out: dict[str, Any] = {
        "status": sweep_status(outcomes, stop_reason),
        "experiment": str(sweep.experiment_path),
        "controller": sweep.controller,
        "rig": sweep.rig,
        "grid": {k: finite(list(v)) for k, v in sweep.grid.items()},
        "n_points": len(sweep.points),
        "sort": ".".join(resolve_metric(sort)),
        "jobs": jobs,
        "wall_s": round(wall_s, 3),
        "out": str(sweep.out_dir),
        "points": [o.as_dict() for o in ordered],
        "best": None
        if top is None
        else {
            "index": top.point.index,
            "values": finite(top.point.values),
            "command": run_command(sweep.base_args, top.point),
        },
    }
    if stop_reason:
        out["stop_reason"] = stop_reason
    return out


def write_report(sweep: Sweep, data: Mapping[str, Any]) -> Path:
    """sweep.json in the sweep's folder, next to its logs."""
    path = sweep.out_dir / "sweep.json"
    path.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path


def table(sweep: Sweep, outcomes: Sequence[Outcome], sort: str) -> str:
    """One row per point, best first: the grid's values, status, errors from the plant's true
    position [mm], max |u| [mA], saturated share [%], the gain conditions that fail."""
    keys = list(sweep.grid)
    head = ["#", *keys, "status", "rms|e| mm", "max|e| mm", "mean|e| mm", "max|u| mA", "sat %"]
    rows: list[list[str]] = []
    for o in sort_outcomes(outcomes, sort):
        s = o.summary or {}
        mt = s.get("metrics_true") or s.get("metrics") or {}
        m = s.get("metrics") or {}

        def get(d: dict[str, Any], k: str) -> float | None:
            v = d.get(k)
            return v if isinstance(v, (int, float)) else None

        rows.append(
            [
                str(o.point.index),
                *(short_value(o.point.values[k]) for k in keys),
                o.status,
                number_text(get(mt, "rms_error_m"), ".4f", 1e3),
                number_text(get(mt, "max_abs_error_m"), ".4f", 1e3),
                number_text(get(mt, "mean_abs_error_m"), ".4f", 1e3),
                number_text(get(m, "max_abs_current_ma"), ".3f"),
                number_text(get(m, "saturated_fraction"), ".2f", 100.0),
                "; ".join(o.point.failed_checks) or ("" if not o.error else o.error),
            ]
        )
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(head)]
    n_left = 1 + len(keys) + 1  # the values and status left-aligned; index, numbers right

    def line(cells: Sequence[str]) -> str:
        parts = [
            c.ljust(w) if 0 < i < n_left else c.rjust(w)
            for i, (c, w) in enumerate(zip(cells, widths, strict=False))
        ]
        return "  ".join(parts).rstrip()

    header = line(head) + (
        "  failed gain checks" if any(p.failed_checks for p in sweep.points) else ""
    )
    out = [header, "-" * len(header)]
    for r in rows:
        extra = f"  {r[-1]}" if r[-1] else ""
        out.append(line(r[:-1]) + extra)
    return "\n".join(out)

"""A Monte Carlo study's statistics, per controller and side by side: the share of runs that
tripped and that broke |z1| < kb, percentiles of the errors, the worst point and the `run`
command that reproduces it; study.json; the figures.

Errors are of the plant's true position (`metrics_true`: z1 = x1 - yd of chapter 5), the
percentiles over the runs that completed (a tripped run's figures stop at its trip), the
shares over the runs that ran (completed or tripped)."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ehs_bench.bench import finite
from ehs_bench.core.values import number_text
from ehs_bench.sweep.grid import run_command, short_value
from ehs_bench.sweep.montecarlo import MonteCarlo, judged_kb, point_kb, point_label
from ehs_bench.sweep.pool import Outcome

PERCENTILES = (50, 90, 95, 99)
# (block, key, label, scale to the table's unit, unit)
FIGURES = (
    ("metrics_true", "rms_error_m", "rms|e|", 1e3, "mm"),
    ("metrics_true", "max_abs_error_m", "max|e|", 1e3, "mm"),
    ("metrics", "max_abs_current_ma", "max|u|", 1.0, "mA"),
)
RAN = ("completed", "tripped")


def _value(o: Outcome, block: str, key: str) -> float | None:
    v = ((o.summary or {}).get(block) or {}).get(key)
    return float(v) if isinstance(v, (int, float)) and math.isfinite(v) else None


def _percentiles(values: Sequence[float]) -> dict[str, float | None]:
    if not values:
        return dict.fromkeys([*(f"p{q}" for q in PERCENTILES), "max"])
    a = np.asarray(values, dtype=float)
    out: dict[str, float | None] = {f"p{q}": float(np.percentile(a, q)) for q in PERCENTILES}
    return out | {"max": float(a.max())}


def broke_kb(study: MonteCarlo, o: Outcome) -> bool | None:
    """Whether a run's true |z1| reached its kb (`point_kb`; None: no bound, or the run did
    not run)."""
    kb = point_kb(study, o.point)
    e = _value(o, "metrics_true", "max_abs_error_m")
    if kb is None or o.status not in RAN or e is None:
        return None
    return e >= kb


def worst(outcomes: Sequence[Outcome]) -> Outcome | None:
    """The worst run that ran: a tripped one before any completed, then the largest true
    max |e|."""
    ran = [o for o in outcomes if o.status in RAN]
    if not ran:
        return None
    return max(
        ran,
        key=lambda o: (
            o.status == "tripped",
            _value(o, "metrics_true", "max_abs_error_m") or math.inf,  # none: it failed
            -o.point.index,
        ),
    )


def controller_stats(
    study: MonteCarlo, name: str, outcomes: Sequence[Outcome], kb: float | None
) -> dict[str, Any]:
    """(`kb`: the study's bound, reported; each point is judged by `point_kb`.)"""
    """One controller's figures over its points."""
    mine = [o for o in outcomes if o.point.plan.controller_cls.name == name]
    ran = [o for o in mine if o.status in RAN]
    completed = [o for o in mine if o.status == "completed"]
    statuses = {
        s: sum(o.status == s for o in mine)
        for s in ("completed", "tripped", "aborted", "error", "not run")
    }
    broke = [b for o in ran if (b := broke_kb(study, o)) is not None]
    out: dict[str, Any] = {
        "controller": name,
        "runs": len(mine),
        "ran": len(ran),
        **statuses,
        "tripped_share": statuses["tripped"] / len(ran) if ran else None,
        "kb_m": kb,
        "kb_own": (study.kb_m or {}).get(name) is not None,
        "broke_kb_share": (sum(broke) / len(broke)) if broke else None,
    }
    for block, key, *_ in FIGURES:
        out[f"{block}.{key}"] = _percentiles(
            [v for o in completed if (v := _value(o, block, key)) is not None]
        )
    w = worst(mine)
    out["worst"] = None
    if w is not None:
        out["worst"] = {
            "index": w.point.index,
            "sample": w.point.sample,
            "values": finite(w.point.values),
            "status": w.status,
            "max_abs_error_m": _value(w, "metrics_true", "max_abs_error_m"),
            "command": run_command((*study.base_args, "--controller", name), w.point),
        }
    return out


def study_report(
    study: MonteCarlo,
    outcomes: Sequence[Outcome],
    *,
    engine: str,
    workers: int,
    wall_s: float,
    log: str,
    resumed: int = 0,
    stop_reason: str = "",
) -> dict[str, Any]:
    """study.json: the study's definition, each controller's statistics, and where the
    per-point table is."""
    kb = judged_kb(study)
    ran = sum(o.status != "not run" for o in outcomes) - resumed
    status = (
        "interrupted"
        if stop_reason
        else "completed"
        if all(o.status in RAN for o in outcomes)
        else "incomplete"
    )
    out: dict[str, Any] = {
        "status": status,
        "experiment": str(study.experiment_path),
        "rig": study.rig,
        "controllers": list(study.controllers),
        "vary": {k: d.text() for k, d in study.vary.items()},
        "samples": study.n_samples,
        "sampler": study.sampler,
        "study_seed": study.study_seed,
        "n_points": len(study.points),
        "log": log,
        "engine": engine,
        "workers": workers,
        "wall_s": round(wall_s, 3),
        "points_run": ran,
        "points_resumed": resumed,
        "points_per_s": round(ran / wall_s, 3) if wall_s > 0 else None,
        "kb_m": kb,
        "out": str(study.out_dir),
        "table": str(study.out_dir / "points.csv"),
        "results": str(study.out_dir / "results.jsonl"),
        "per_controller": [controller_stats(study, c, outcomes, kb) for c in study.controllers],
    }
    if stop_reason:
        out["stop_reason"] = stop_reason
    return finite(out)


def write_report(study: MonteCarlo, data: Mapping[str, Any]) -> Path:
    path = study.out_dir / "study.json"
    path.write_text(json.dumps(data, indent=2, allow_nan=False) + "\n", encoding="utf-8")
    return path


def _pct(v: float | None) -> str:
    return number_text(v, ".1f", 100.0) + (" %" if v is not None else "")


def side_by_side(report: Mapping[str, Any]) -> str:
    """The controllers in columns, the study's figures in rows."""
    stats = report["per_controller"]
    kb = report["kb_m"]
    kb_text = f"|z1| >= kb ({kb * 1e3:g} mm)" if kb is not None else "|z1| >= its kb"
    rows: list[tuple[str, list[str]]] = [
        ("runs (ran)", [f"{s['runs']} ({s['ran']})" for s in stats]),
        ("tripped", [_pct(s["tripped_share"]) for s in stats]),
        (kb_text, [_pct(s["broke_kb_share"]) for s in stats]),
    ]
    for block, key, label, scale, unit in FIGURES:
        for q in ("p50", "p95", "max"):
            rows.append(
                (
                    f"{label} {q} {unit}",
                    [
                        number_text(s[f"{block}.{key}"][q], ".4f" if unit == "mm" else ".3f", scale)
                        for s in stats
                    ],
                )
            )
    rows.append(
        (
            "worst sample",
            [
                "-" if s["worst"] is None else f"#{s['worst']['sample']} ({s['worst']['status']})"
                for s in stats
            ],
        )
    )
    head = ["", *(s["controller"] for s in stats)]
    width0 = max(len(r[0]) for r in rows)
    widths = [max(len(h), *(len(r[1][i]) for r in rows)) for i, h in enumerate(head[1:])]
    lines = [
        "  ".join([" " * width0, *(h.rjust(w) for h, w in zip(head[1:], widths, strict=True))])
    ]
    lines.append("-" * len(lines[0]))
    for label, cells in rows:
        lines.append(
            "  ".join(
                [label.ljust(width0), *(c.rjust(w) for c, w in zip(cells, widths, strict=True))]
            )
        )
    return "\n".join(lines)


def worst_lines(study: MonteCarlo, report: Mapping[str, Any]) -> list[str]:
    """Each controller's worst point: its values and the command that reproduces it."""
    out = []
    for s in report["per_controller"]:
        w = s["worst"]
        if w is None:
            continue
        values = ", ".join(f"{k}={short_value(v)}" for k, v in w["values"].items())
        out.append(
            f"worst {s['controller']}: sample {w['sample']} ({values}), {w['status']}: "
            + w["command"]
        )
    return out


def extra_columns(study: MonteCarlo, outcomes: Sequence[Outcome]) -> dict[int, dict[str, Any]]:
    """points.csv's study columns: whether each run broke the judged kb."""
    judged = [broke_kb(study, o) for o in outcomes]
    if all(b is None for b in judged):
        return {}
    return {o.point.index: {"broke_kb": b} for o, b in zip(outcomes, judged, strict=True)}


def point_text(o: Outcome) -> str:
    name = o.point.plan.controller_cls.name
    return f"#{o.point.index} {name} sample {o.point.sample} ({point_label(o.point)})"

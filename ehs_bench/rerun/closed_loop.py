"""The closed-loop rerun: a simulated-rig log's experiment run again, lockstep, on its rig, with
the controller or gains replaced, its summary beside the logged one."""

from __future__ import annotations

import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ehs_bench.bench import execute, summary
from ehs_bench.core.loading import ConfigError
from ehs_bench.logread import read_log
from ehs_bench.plan import plan_run
from ehs_bench.rerun.compare import Comparison, compare, label, six_digits
from ehs_bench.rerun.fromlog import (
    REQUESTED,
    config_json,
    experiment_from_log,
    resolve_gains,
    rig_from_log,
)

# -- closed-loop rerun ---------------------------------------------------------------------
_SUMMARY_KEYS = ("status", "n_cycles", "duration_s", "trips", "counters")


@dataclass
class ClosedLoopResult:
    """The logged run's closed loop re-run on its simulated rig, lockstep, with the given
    controller/gains; its summary beside the logged one."""

    log_path: Path
    rerun_log_path: Path
    logged_controller: str
    logged_gains: dict[str, Any]
    controller: str
    gains: dict[str, Any]
    same_config: bool
    logged_summary: dict[str, Any]
    rerun_summary: dict[str, Any]
    metrics: dict[str, dict[str, dict[str, float | None]]]  # group -> metric -> logged/rerun/diff
    commands: Comparison  # the new run's requested current against the logged one
    notes: list[str] = field(default_factory=list)

    @property
    def metrics_equal(self) -> bool:
        """Every metric (metrics and metrics_true) and the status, cycle count, trips and
        counters as logged."""
        same_metrics = all(
            m["logged"] == m["rerun"] for group in self.metrics.values() for m in group.values()
        )
        return same_metrics and all(
            self.logged_summary.get(k) == self.rerun_summary.get(k) for k in _SUMMARY_KEYS
        )

    @property
    def reproduced(self) -> bool:
        """Same config, and the run came out exactly as logged."""
        return self.same_config and self.metrics_equal and self.commands.exact

    def as_dict(self) -> dict[str, Any]:
        return {
            "log": str(self.log_path),
            "rerun_log": str(self.rerun_log_path),
            "logged": {"controller": self.logged_controller, "gains": self.logged_gains},
            "rerun": {"controller": self.controller, "gains": self.gains},
            "same_config": self.same_config,
            "reproduced": self.reproduced,
            "metrics": self.metrics,
            "commands": self.commands.as_dict(),
            "logged_summary": self.logged_summary,
            "rerun_summary": self.rerun_summary,
            "notes": list(self.notes),
        }

    def report(self) -> str:
        ls, rs = self.logged_summary, self.rerun_summary
        what = label(self.controller, self.gains, self.logged_controller, self.logged_gains)
        lines = [
            f"closed-loop rerun of {self.log_path}: {what} (logged: {self.logged_controller}); "
            f"new log {self.rerun_log_path}",
            f"  status: logged {ls.get('status')} ({ls.get('n_cycles')} cycles), rerun "
            f"{rs.get('status')} ({rs.get('n_cycles')} cycles)",
        ]
        for group, ms in self.metrics.items():
            for name, m in ms.items():
                lines.append(
                    f"  {group}.{name}: logged {six_digits(_num(m['logged']))}, rerun "
                    f"{six_digits(_num(m['rerun']))}, difference {six_digits(_num(m['diff']))}"
                )
        c = self.commands
        lines.append(
            f"  commands: {c.n_equal} of {c.n} cycles equal to the log"
            + ("" if c.exact else f", rms difference {six_digits(c.rms_diff_ma)} mA")
        )
        if self.reproduced:
            lines.append("  reproduced: the rerun is the logged run, bit for bit")
        for note in self.notes:
            lines.append(f"  note: {note}")
        return "\n".join(lines)


def _num(v: Any) -> float:
    return float(v) if isinstance(v, (int, float)) and not isinstance(v, bool) else math.nan


def _metric_table(logged: dict[str, Any], new: dict[str, Any]) -> dict[str, dict[str, Any]]:
    out: dict[str, dict[str, Any]] = {}
    for group in ("metrics", "metrics_true"):
        a, b = logged.get(group) or {}, new.get(group) or {}
        if not a and not b:
            continue
        rows: dict[str, Any] = {}
        for key in dict.fromkeys([*a, *b]):
            va, vb = a.get(key), b.get(key)
            d = _num(vb) - _num(va)
            rows[key] = {"logged": va, "rerun": vb, "diff": d if math.isfinite(d) else None}
        out[group] = rows
    return out


def rerun_closed_loop(
    log_path: Path | str,
    controller: str | None = None,
    overrides: Mapping[str, Any] | None = None,
    out_dir: Path | str | None = None,
    *,
    force_gains: bool | None = None,
    progress: Callable[[int, int], None] | None = None,
    on_runner: Callable[[Any], None] | None = None,
) -> ClosedLoopResult:
    """Run the logged experiment again, in lockstep on the logged simulated rig, with the
    controller and gains replaced; write its log under `out_dir` (default: beside the logged
    one, named `<name>-rerun-<controller>-...`) and return both summaries.

    `force_gains`: run although a necessary gain condition fails; default: only when the
    controller and gains are the logged ones (that run already ran with them). `progress` and
    `on_runner` are passed to `bench.execute` (a progress bar; a signal handler's stop).
    ConfigError for a log that is not from a simulated rig, or a bad controller or gain.
    """
    log = read_log(log_path)
    rig = rig_from_log(log)
    if not rig.simulated:
        raise ConfigError(
            f"{log.path}: config.rig: the closed-loop rerun needs a simulated rig; "
            f"{rig.config.name} has no `simulation` block (use the offline rerun)"
        )
    cls, gains, logged_gains, logged_name = resolve_gains(log, controller, overrides)
    same = cls.name == logged_name and logged_gains is not None and gains == logged_gains
    logged_exp = config_json(log, "experiment")
    stem = Path(log.metadata["config"].get("experiment_path") or "run").stem
    base_name = re.sub(r"[^A-Za-z0-9_.-]", "_", logged_exp.get("name") or stem).lstrip("_.-")
    out = Path(out_dir) if out_dir is not None else log.path.parent
    exp, exp_path = experiment_from_log(
        log,
        {
            "controller": {"name": cls.name, "gains": gains.model_dump(mode="json")},
            "mode": "lockstep",
            "name": f"{base_name or 'run'}-rerun",
            "log": (logged_exp.get("log") or {}) | {"dir": str(out)},
        },
    )
    plan = plan_run(
        exp,
        exp_path,
        rig,
        out_dir=out,
        force_gains=same if force_gains is None else force_gains,
    )
    out.mkdir(parents=True, exist_ok=True)
    result, new_path = execute(
        plan, seed=exp.seed, duration_s=exp.duration_s, progress=progress, on_runner=on_runner
    )
    new_summary = summary(plan, result, new_path)
    logged_summary = log.summary or {}
    new_log = read_log(new_path)
    a = log.cycles.get(REQUESTED, np.zeros(0))
    b = new_log.cycles.get(REQUESTED, np.zeros(0))
    m = min(a.size, b.size)
    commands = compare(a[:m], b[:m])
    notes: list[str] = []
    if a.size != b.size:
        notes.append(f"cycles: logged {a.size}, rerun {b.size} (compared the first {m})")
    if log.metadata.get("run", {}).get("mode") == "realtime":
        notes.append("the logged run was paced in realtime; the rerun is lockstep")
    return ClosedLoopResult(
        log_path=log.path,
        rerun_log_path=new_path,
        logged_controller=logged_name,
        logged_gains=logged_gains.model_dump(mode="json") if logged_gains is not None else {},
        controller=cls.name,
        gains=gains.model_dump(mode="json"),
        same_config=same,
        logged_summary=logged_summary,
        rerun_summary=new_summary,
        metrics=_metric_table(logged_summary, new_summary),
        commands=commands,
        notes=notes,
    )

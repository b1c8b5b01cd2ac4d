"""Re-running a logged run's controller offline, or its whole closed loop on the simulated rig.

Offline (`rerun`): the logged measurements, stale flags, references and times are fed, cycle by
cycle, through a controller rebuilt from the log's metadata alone (controller name and resolved
gains from `config.experiment`; period, current limit and nominal model from `config.rig`,
validated through the same models and code paths a run uses). The log's floats are Python
reprs, so they come back bit for bit: with the logged controller and gains, every command
equals the logged `current.requested_ma` exactly. With another controller or other gains the
result holds both command series and how they differ. The controller only ever sees what the
runner gave it (the Measurement and the RefSample); the state it keeps from its own output
(e.g. the previous command clamped to the current limit, which the chapter 3 and chapter 5
observers are fed) it rebuilds itself. What the rerun cannot reproduce is the loop: the
logged measurements are the ones the logged commands produced.

Closed loop (`rerun_closed_loop`): a simulated-rig log's rig and experiment, rebuilt from the
log, with the controller or gains replaced, run again through `bench.plan_run` + `execute` in
lockstep (deterministic: the same config and seed give the same cycles), next to the logged
summary.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from pydantic import ValidationError

from drivers.schema import Strict
from ehs_bench.bench import Plan, execute, plan_run, summary
from ehs_bench.config import ExperimentConfig, Rig, RigConfig, _check_simulation
from ehs_bench.controllers import Controller, Measurement, lookup
from ehs_bench.core.loading import ConfigError, validate
from ehs_bench.gains import merge_gains
from ehs_bench.logread import LogError, RunLog, read_log
from ehs_bench.references import RefSample

__all__ = [
    "ClosedLoopResult",
    "Comparison",
    "RerunResult",
    "compare",
    "controller_from_log",
    "experiment_from_log",
    "rerun",
    "rerun_closed_loop",
    "rig_from_log",
]

REQUESTED = "current.requested_ma"


# -- the run's pieces, from the log's metadata ---------------------------------------------
def _config_json(log: RunLog, name: str) -> dict[str, Any]:
    try:
        return json.loads(log.metadata["config"][name])
    except KeyError:
        raise LogError(f"{log.path}: no config.{name} in the log's metadata") from None
    except json.JSONDecodeError as exc:
        raise LogError(f"{log.path}: config.{name} is not JSON: {exc}") from None


def rig_from_log(log: RunLog) -> Rig:
    """The logged rig, validated as `config.load_rig` validates a rig file (RigConfig, then
    SimulationConfig and its load-time checks for a simulated rig), without any file: the
    logged JSON already has its `extends` chain resolved."""
    data = _config_json(log, "rig")
    where = f"{log.path}: config.rig"
    cfg: RigConfig = validate(RigConfig, data, where)
    if cfg.simulation is not None:
        _check_simulation(cfg.simulation, Path(where), None)
    return Rig(cfg, Path(log.metadata["config"].get("rig_path") or where))


def experiment_from_log(
    log: RunLog, changes: Mapping[str, Any] | None = None
) -> tuple[ExperimentConfig, Path]:
    """The logged (resolved) experiment, with top-level `changes` applied, validated; and the
    path it was loaded from (for names and messages)."""
    data = _config_json(log, "experiment") | dict(changes or {})
    exp: ExperimentConfig = validate(ExperimentConfig, data, f"{log.path}: config.experiment")
    path = Path(log.metadata["config"].get("experiment_path") or log.path)
    return exp, path


def _gains(
    log: RunLog, controller: str | None, overrides: Mapping[str, Any] | None
) -> tuple[type[Controller], Strict, Strict | None, str]:
    """(class, gains, logged gains or None, logged name) for the rerun (`gains.merge_gains`)."""
    exp = _config_json(log, "experiment")
    choice = exp.get("controller") or {}
    logged_name = choice.get("name", "pi_ff")
    logged_raw = choice.get("gains", {})
    name = controller or logged_name
    try:
        cls = lookup(name)
    except KeyError as exc:
        where = "--controller" if controller else f"{log.path}: config.experiment.controller"
        raise ConfigError(f"{where}: {exc.args[0]}") from None
    logged_cls = None
    try:
        logged_cls = lookup(logged_name)
    except KeyError:
        pass
    logged = None
    if logged_cls is not None:
        try:  # None if they no longer validate (a log from another version): not the same
            logged = logged_cls.Gains.model_validate(logged_raw)
        except ValidationError:
            pass
    # as `run --controller`: gains written for another controller do not carry over
    base = dict(logged_raw) if name == logged_name else {}
    gains, _ = merge_gains(cls, base, overrides or {}, where=f"{log.path}: config.experiment")
    return cls, gains, logged, logged_name


def controller_from_log(
    log: RunLog, controller: str | None = None, overrides: Mapping[str, Any] | None = None
) -> Controller:
    """The controller a run of this log would build (`bench.Plan.context()`: period 1/rate_hz,
    the valve's current limit, the rig's nominal model), with `controller`/`overrides`."""
    cls, gains, _, _ = _gains(log, controller, overrides)
    return _build(log, cls, gains)[0]


def _build(log: RunLog, cls: type[Controller], gains: Strict) -> tuple[Controller, Rig]:
    rig = rig_from_log(log)
    exp, exp_path = experiment_from_log(log)
    if cls.needs_model and rig.model is None:
        raise ConfigError(
            f"{log.path}: config.rig: model: {cls.name} is model-based and the logged rig gives "
            "no nominal model (a `model` block, or a `simulation` block whose plant serves as one)"
        )
    # a Plan only for its context(): the very expression a run hands its controller
    plan = Plan(exp, exp_path, rig, cls, gains, exp.mode, log.path.parent, "rerun")
    try:
        return cls(gains, plan.context()), rig
    except ValueError as exc:
        raise ConfigError(f"{cls.name} on the logged rig {rig.config.name}: {exc}") from None


# -- comparing two command series ----------------------------------------------------------
def _canonical(a: np.ndarray) -> np.ndarray:
    """As the log stores a number: non-finite values (null in the JSON) as NaN."""
    out = np.array(a, dtype=np.float64)
    out[~np.isfinite(out)] = np.nan
    return out


def _bits_equal(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per element: the same float64 bits (NaN equal to NaN; -0.0 not equal to 0.0)."""
    a, b = _canonical(a), _canonical(b)
    return (a.view(np.uint64) == b.view(np.uint64)) | (np.isnan(a) & np.isnan(b))


@dataclass(frozen=True)
class Comparison:
    """Two series of commands [mA], cycle by cycle: `b` (the rerun) against `a` (the log)."""

    n: int  # cycles compared
    n_equal: int  # bit for bit (NaN == NaN)
    first_difference: int | None  # index of the first cycle that differs
    n_finite: int  # cycles where both are finite (the statistics below use only these)
    rms_diff_ma: float  # RMS of b - a
    max_abs_diff_ma: float  # max |b - a|
    correlation: float  # Pearson's r of a and b; NaN if either is constant
    rms_a_ma: float
    rms_b_ma: float

    @property
    def exact(self) -> bool:
        return self.n_equal == self.n

    def as_dict(self) -> dict[str, Any]:
        def num(v: float) -> float | None:
            return v if math.isfinite(v) else None

        return {
            "n": self.n,
            "n_equal": self.n_equal,
            "exact": self.exact,
            "first_difference": self.first_difference,
            "n_finite": self.n_finite,
            "rms_diff_ma": num(self.rms_diff_ma),
            "max_abs_diff_ma": num(self.max_abs_diff_ma),
            "correlation": num(self.correlation),
            "rms_logged_ma": num(self.rms_a_ma),
            "rms_rerun_ma": num(self.rms_b_ma),
        }


def compare(a: np.ndarray, b: np.ndarray) -> Comparison:
    """How series `b` differs from `a` (same length)."""
    a, b = _canonical(a), _canonical(b)
    if a.shape != b.shape:
        raise ValueError(f"cannot compare {a.shape[0]} cycles with {b.shape[0]}")
    eq = _bits_equal(a, b)
    diff_idx = np.flatnonzero(~eq)
    fin = np.isfinite(a) & np.isfinite(b)
    nan = float("nan")
    if fin.any():
        af, bf = a[fin], b[fin]
        d = bf - af
        rms_d, max_d = float(np.sqrt(np.mean(d * d))), float(np.max(np.abs(d)))
        rms_a, rms_b = float(np.sqrt(np.mean(af * af))), float(np.sqrt(np.mean(bf * bf)))
        sa, sb = float(np.std(af)), float(np.std(bf))
        r = float(np.corrcoef(af, bf)[0, 1]) if sa > 0 and sb > 0 else nan
    else:
        rms_d = max_d = rms_a = rms_b = r = nan
    return Comparison(
        n=int(a.size),
        n_equal=int(np.count_nonzero(eq)),
        first_difference=int(diff_idx[0]) if diff_idx.size else None,
        n_finite=int(np.count_nonzero(fin)),
        rms_diff_ma=rms_d,
        max_abs_diff_ma=max_d,
        correlation=r,
        rms_a_ma=rms_a,
        rms_b_ma=rms_b,
    )


# -- offline rerun -------------------------------------------------------------------------
@dataclass
class RerunResult:
    """A controller run offline over a log's cycles, next to what the log recorded."""

    log_path: Path
    logged_controller: str
    logged_gains: dict[str, Any]  # as resolved in the log
    controller: str  # the rerun's
    gains: dict[str, Any]  # the rerun's, resolved (JSON-able)
    same_config: bool  # the logged controller with the logged gains
    t: np.ndarray  # the logged t of each cycle [s]
    cycle: np.ndarray  # the logged cycle numbers
    logged_ma: np.ndarray  # current.requested_ma from the log (null as NaN)
    rerun_ma: np.ndarray  # the rerun's requested current, as the log would store it
    internals: dict[str, np.ndarray]  # the rerun controller's internals, by name
    comparison: Comparison
    internals_differ: tuple[str, ...] | None = None  # same config only: internals != log
    notes: list[str] = field(default_factory=list)

    @property
    def exact(self) -> bool:
        """Every command equal to the logged one, bit for bit."""
        return self.comparison.exact

    def as_dict(self) -> dict[str, Any]:
        """JSON-able summary (no per-cycle arrays)."""
        return {
            "log": str(self.log_path),
            "logged": {"controller": self.logged_controller, "gains": self.logged_gains},
            "rerun": {"controller": self.controller, "gains": self.gains},
            "same_config": self.same_config,
            "n_cycles": int(self.t.size),
            "exact": self.exact,
            "comparison": self.comparison.as_dict(),
            "internals_differ": (
                list(self.internals_differ) if self.internals_differ is not None else None
            ),
            "notes": list(self.notes),
        }

    def report(self) -> str:
        """A few lines for a terminal."""
        c = self.comparison
        what = _label(self.controller, self.gains, self.logged_controller, self.logged_gains)
        lines = [
            f"rerun of {self.log_path}: {what} over {c.n} logged cycles "
            f"(logged: {self.logged_controller})"
        ]
        if c.exact:
            lines.append(f"  commands: all {c.n} equal to the logged request, bit for bit")
        else:
            lines.append(
                f"  commands: {c.n - c.n_equal} of {c.n} differ from the log (first at index "
                f"{c.first_difference}); rms difference {_fmt(c.rms_diff_ma)} mA, max "
                f"{_fmt(c.max_abs_diff_ma)} mA, correlation {_fmt(c.correlation)}"
            )
            lines.append(
                f"  rms command: logged {_fmt(c.rms_a_ma)} mA, rerun {_fmt(c.rms_b_ma)} mA"
            )
        if self.internals_differ:
            lines.append(f"  internals that differ: {', '.join(self.internals_differ)}")
        for note in self.notes:
            lines.append(f"  note: {note}")
        return "\n".join(lines)


def _label(name: str, gains: dict[str, Any], logged_name: str, logged: dict[str, Any]) -> str:
    """The controller, with the gains that differ from the logged ones."""
    changed = {k: v for k, v in gains.items() if logged.get(k) != v}
    if name != logged_name or not changed:
        return name
    return f"{name} ({', '.join(f'{k}={v}' for k, v in changed.items())})"


def _fmt(v: float, spec: str = ".6g") -> str:
    return "n/a" if not math.isfinite(v) else format(v, spec)


def _column(log: RunLog, name: str, n: int) -> list[Any]:
    a = log.cycles.get(name)
    if a is None and n == 0:
        return []  # a run that ended before its first cycle logs no signals at all
    if a is None:
        raise LogError(f"{log.path}: no signal {name!r} in /bench/cycle")
    if len(a) != n:
        raise LogError(f"{log.path}: signal {name!r} has {len(a)} values for {n} cycles")
    return a.tolist()  # numpy float64 -> Python float, exactly


def rerun(
    log_path: Path | str | RunLog,
    controller: str | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> RerunResult:
    """Feed the logged measurements and references through a controller, cycle by cycle.

    `controller` names another controller (its default gains, as `run --controller`);
    `overrides` replaces gains (e.g. {"kp": 2000}, from `parse_sets`). ConfigError (naming the
    key) for a bad name or gain; LogError for a log that lacks what a rerun needs.
    """
    log = log_path if isinstance(log_path, RunLog) else read_log(log_path)
    cls, gains, logged_gains, logged_name = _gains(log, controller, overrides)
    ctl, rig = _build(log, cls, gains)
    same = cls.name == logged_name and logged_gains is not None and gains == logged_gains
    sensors = list(rig.config.devices.sensors.present())

    n = len(log.cycles.get("t", ()))
    t = _column(log, "t", n)
    cyc = log.cycles["cycle"].astype(np.int64) if n else np.zeros(0, np.int64)
    meas_cols = [_column(log, f"measurement.{f}", n) for f in Measurement.FIELDS]
    ref_cols = [_column(log, f"reference.{f}", n) for f in ("x", "v", "a", "j")]
    stale_cols = [(s, _column(log, f"stale.{s}", n)) for s in sensors]
    logged = np.asarray(_column(log, REQUESTED, n), dtype=np.float64)

    names = cls.internal_names
    u_out = np.empty(n)
    internals = np.full((len(names), n), np.nan)
    ctl.reset()  # as the runner does before its first cycle
    step = ctl.step
    for i in range(n):
        stale = tuple(s for s, col in stale_cols if col[i])
        meas = Measurement(*(col[i] for col in meas_cols), stale)
        ref = RefSample(*(col[i] for col in ref_cols))
        cmd = step(t[i], meas, ref)
        u_out[i] = float(cmd.current_ma)
        if names:
            internals[:, i] = [float(v) for v in cmd.internals]
    u_out = _canonical(u_out)
    internals = _canonical(internals)
    cmp = compare(logged, u_out)

    differ: tuple[str, ...] | None = None
    notes: list[str] = []
    if same:
        differ = tuple(
            name
            for j, name in enumerate(names)
            if f"controller.{name}" in log.cycles
            and not bool(np.all(_bits_equal(log.cycles[f"controller.{name}"], internals[j])))
        )
    if same and not cmp.exact:
        notes.append(
            "the logged controller and gains did not reproduce the log: the log comes from "
            "another version of the controller, or it reads something the log does not hold"
        )
    if n > 1:
        slots = round((t[-1] - t[0]) / ctl.ctx.dt_s) + 1
        if slots > n:  # realtime: late cycles skip ahead, and t with them
            notes.append(
                f"the logged run skipped {slots - n} control slots (t jumps there); the "
                "controller is stepped at the logged cycles only, as it was in the run"
            )
    return RerunResult(
        log_path=log.path,
        logged_controller=logged_name,
        logged_gains=logged_gains.model_dump(mode="json") if logged_gains is not None else {},
        controller=cls.name,
        gains=gains.model_dump(mode="json"),
        same_config=same,
        t=np.asarray(t, dtype=np.float64),
        cycle=cyc,
        logged_ma=logged,
        rerun_ma=u_out,
        internals={name: internals[j] for j, name in enumerate(names)},
        comparison=cmp,
        internals_differ=differ,
        notes=notes,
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
        what = _label(self.controller, self.gains, self.logged_controller, self.logged_gains)
        lines = [
            f"closed-loop rerun of {self.log_path}: {what} (logged: {self.logged_controller}); "
            f"new log {self.rerun_log_path}",
            f"  status: logged {ls.get('status')} ({ls.get('n_cycles')} cycles), rerun "
            f"{rs.get('status')} ({rs.get('n_cycles')} cycles)",
        ]
        for group, ms in self.metrics.items():
            for name, m in ms.items():
                lines.append(
                    f"  {group}.{name}: logged {_fmt(_num(m['logged']))}, rerun "
                    f"{_fmt(_num(m['rerun']))}, difference {_fmt(_num(m['diff']))}"
                )
        c = self.commands
        lines.append(
            f"  commands: {c.n_equal} of {c.n} cycles equal to the log"
            + ("" if c.exact else f", rms difference {_fmt(c.rms_diff_ma)} mA")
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
    cls, gains, logged_gains, logged_name = _gains(log, controller, overrides)
    same = cls.name == logged_name and logged_gains is not None and gains == logged_gains
    logged_exp = _config_json(log, "experiment")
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

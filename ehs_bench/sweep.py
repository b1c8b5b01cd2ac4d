"""`ehs-bench sweep`: a grid of gains (and rates, seeds) run in parallel on the simulated rig.

A sweep is the cartesian product of its `--grid KEY=V1,V2,...` axes. Every point is planned and
validated before anything starts (`plan_sweep`: the grid's values against the controller's
Gains, the rates against the rig and the run length, the dissertation's gain conditions), so a
bad point refuses the whole sweep: never a half-run grid. The points then run as ordinary bench
runs (`bench.execute`, one MCAP log each, exactly as `ehs-bench run` writes it) on a pool of
worker processes (`SweepRunner`); each worker's run starts its own log writer process, so the
pool uses the "spawn" start method like the recorder does. Lockstep runs are deterministic for
a seed, so a point's metrics equal those of `ehs-bench run` with the same `--set` flags.

Sweeps run on a simulated rig only, in lockstep: sweeping gains unattended on hydraulics is
unsafe, and a realtime run is paced by the wall clock, which parallel runs would share.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import multiprocessing as mp
import os
import shlex
import signal
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ehs_bench.bench import Plan, check_length, execute, finite, plan_run, summary
from ehs_bench.config import ExperimentConfig, Rig
from ehs_bench.core.loading import ConfigError
from ehs_bench.core.values import read_values, split_assignment, value_text
from ehs_bench.gains import merge_gains
from ehs_bench.metrics import tracking_metrics

__all__ = [
    "MAX_POINTS",
    "METRICS",
    "Outcome",
    "Point",
    "Sweep",
    "SweepRunner",
    "parse_grid",
    "plan_sweep",
    "report",
    "resolve_metric",
    "run_command",
    "sort_outcomes",
    "table",
]

MAX_POINTS = 500  # a bigger grid is almost surely a typo (and hours of runs)
SPECIAL = ("rate_hz", "seed")  # grid axes that are not controller gains
METRICS = tuple(tracking_metrics(np.zeros(0), np.zeros(0), np.zeros(0)))  # the summary's keys
IN_PROCESS_BUSES = ("ehs_loopback", "virtual")  # one bus per process: parallel runs never meet
_STATUS_RANK = {"completed": 0, "tripped": 1, "aborted": 2, "error": 3, "not run": 4}


# -- the grid ------------------------------------------------------------------------------
def parse_grid(texts: Sequence[str] | None) -> dict[str, tuple[Any, ...]]:
    """`--grid KEY=V1,V2,...` flags into {key: values}, in the order given.

    The values are read as one YAML 1.2 flow sequence, so each is read like a `--set` value
    (2e3 a float, 20 an int, null, true) and a list value is written in brackets
    (`--grid alpha=[1,2],[3,4]`). Only the form is checked here; `plan_sweep` checks the keys
    and values against the controller.
    """
    out: dict[str, tuple[Any, ...]] = {}
    for text in texts or ():
        key, raw = split_assignment(text, "--grid", "KEY=V1,V2,..., e.g. --grid kp=1500,3000")
        if key in out:
            raise ConfigError(f"--grid {key}: given twice")
        values = read_values(raw, "--grid", key)
        seen: set[str] = set()
        for v in values:
            number = isinstance(v, (int, float)) and not isinstance(v, bool)
            tag = f"number:{float(v)!r}" if number else f"{type(v).__name__}:{v!r}"  # 1 == 1.0
            if tag in seen:
                raise ConfigError(f"--grid {key}: value {value_text(v)} given twice")
            seen.add(tag)
        out[key] = tuple(values)
    return out


def _short(value: Any) -> str:
    """A value for the table: 1500 rather than 1500.0, unless that would hide a digit."""
    if isinstance(value, float) and math.isfinite(value):
        text = format(value, "g")
        return text if float(text) == value else repr(value)
    return value_text(value)


@dataclass(frozen=True)
class Point:
    """One validated point of the grid: its values, and the run that realises them."""

    index: int  # position in the grid's product, in the order the axes were given
    values: dict[str, Any]  # grid key -> this point's value, as given on the command line
    plan: Plan
    seed: int
    duration_s: float
    failed_checks: tuple[str, ...] = ()  # necessary gain conditions that fail (--force-gains)

    def label(self) -> str:
        """`kp=1500, ki=200`: the point as the table and messages name it."""
        return _label(self.values)


@dataclass(frozen=True)
class Sweep:
    """A validated sweep, ready to run: nothing has been opened or written yet."""

    experiment_path: Path
    name: str
    controller: str
    rig: str
    grid: dict[str, tuple[Any, ...]]
    points: tuple[Point, ...]
    out_dir: Path
    base_args: tuple[str, ...] = ()  # `ehs-bench run` flags every point shares (see run_command)


def _label(values: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={_short(v)}" for k, v in values.items())


def _check_special(key: str, values: tuple[Any, ...], rig: Rig) -> None:
    """The special axes' values: seeds non-negative ints, rates positive Hz the rig allows."""
    for v in values:
        if key == "seed" and (not isinstance(v, int) or isinstance(v, bool) or v < 0):
            raise ConfigError(f"--grid seed: expected non-negative integers, got {value_text(v)}")
        if key == "rate_hz":
            number = isinstance(v, (int, float)) and not isinstance(v, bool)
            if not (number and math.isfinite(v) and v > 0):
                raise ConfigError(
                    f"--grid rate_hz: expected positive rates in Hz, got {value_text(v)}"
                )
            if v > rig.config.max_rate_hz:
                raise ConfigError(
                    f"--grid rate_hz={_short(v)}: exceeds the rig's max_rate_hz "
                    f"{rig.config.max_rate_hz:g} ({rig.path})"
                )


def plan_sweep(
    experiment: ExperimentConfig,
    experiment_path: Path,
    rig: Rig,
    grid: Mapping[str, Sequence[Any]],
    *,
    controller: str | None = None,
    sets: Mapping[str, Any] | None = None,
    rate_flag: bool = False,
    duration_s: float | None = None,
    seed: int | None = None,
    out_dir: Path,
    force_gains: bool = False,
    base_args: Sequence[str] = (),
) -> Sweep:
    """Every point of the grid planned as `ehs-bench run` would plan it; ConfigError (naming
    `--grid KEY`, or the point) for the first that cannot run, before anything starts.

    `experiment` has `--rate` applied already (`rate_flag` says it was given); `sets` are the
    `--set` gains every point shares; `base_args` the `run` flags that reproduce them.
    """
    if not rig.simulated:
        raise ConfigError(
            f"{rig.path}: no `simulation` block: a sweep runs only on a simulated rig, in "
            "lockstep (sweeping gains unattended on hydraulics is unsafe); "
            "run each point with `ehs-bench run` instead"
        )
    if experiment.mode == "realtime":
        raise ConfigError(
            f"{experiment_path}: mode: a sweep runs in lockstep only; the file asks for realtime"
        )
    sets = dict(sets or {})
    grid = {k: tuple(v) for k, v in grid.items()}
    if not grid:
        raise ConfigError("--grid: expected at least one, e.g. --grid kp=1500,3000")
    for key, flag, given in (
        ("rate_hz", "--rate", rate_flag),
        ("seed", "--seed", seed is not None),
    ):
        if key in grid and given:
            raise ConfigError(f"--grid {key}: also given with {flag}; a key is fixed or swept")
    for key in grid:
        if key in sets:
            raise ConfigError(f"--grid {key}: also given with --set; a key is fixed or swept")
    n_points = math.prod(len(v) for v in grid.values())
    if n_points > MAX_POINTS:
        sizes = " x ".join(str(len(v)) for v in grid.values())
        raise ConfigError(f"--grid: {sizes} = {n_points} points; a sweep runs at most {MAX_POINTS}")
    duration = experiment.duration_s if duration_s is None else duration_s
    if not (duration > 0 and math.isfinite(duration)):
        raise ConfigError(f"--duration: expected a positive number of seconds, got {duration}")
    if seed is not None and seed < 0:
        raise ConfigError(f"--seed: expected a non-negative integer, got {seed}")
    experiment = experiment.model_copy(update={"mode": "lockstep"})
    for key in SPECIAL:
        if key in grid:
            _check_special(key, tuple(grid[key]), rig)
    if "rate_hz" in grid:  # the file's rate is not run: plan the shared part at a swept one
        experiment = experiment.model_copy(update={"rate_hz": float(grid["rate_hz"][0])})

    # the shared part: controller, --set, the rig's model and max rate, faults
    base = plan_run(
        experiment,
        experiment_path,
        rig,
        controller=controller,
        out_dir=out_dir,
        rate_flag=rate_flag,
        force_gains=True,
        gain_overrides=sets or None,
        rate_where=f"--grid rate_hz={_short(grid['rate_hz'][0])}" if "rate_hz" in grid else None,
    )
    cls = base.controller_cls
    ctl = cls.name
    choice = base.experiment.controller
    raw_gains = dict(choice.gains) if choice.name == ctl else {}
    for key, values in grid.items():
        if key in SPECIAL:
            continue  # checked above
        for v in values:  # each value on its own: the message names the key
            merge_gains(cls, raw_gains, {key: v}, flag="--grid")
    where_duration = "--duration" if duration_s is not None else f"{experiment_path}: duration_s"
    for rate in grid.get("rate_hz", (experiment.rate_hz,)):
        if "rate_hz" in grid:
            where = f"--grid rate_hz={_short(rate)} with {where_duration}"
        else:
            flags = [f for f, v in (("--duration", duration_s), ("--rate", rate_flag)) if v]
            where = " with ".join(flags) or where_duration
        check_length(duration, rate, where, base.faults, base.fault_labels)

    points: list[Point] = []
    keys = list(grid)
    for index, combo in enumerate(itertools.product(*grid.values())):
        values = dict(zip(keys, combo, strict=True))
        gains = {k: v for k, v in values.items() if k not in SPECIAL}
        exp = experiment
        if "rate_hz" in values:
            exp = exp.model_copy(update={"rate_hz": float(values["rate_hz"])})
        label = _label(values)
        rate_where = f"--grid rate_hz={_short(values['rate_hz'])}" if "rate_hz" in values else None
        if gains:  # the combination, in case the Gains check keys against each other
            merge_gains(cls, raw_gains, gains, flag=f"--grid {label}:")
        try:
            plan = plan_run(
                exp,
                experiment_path,
                rig,
                controller=controller,
                out_dir=out_dir,
                rate_flag=rate_flag,
                force_gains=True,
                gain_overrides=(sets | gains) or None,
                rate_where=rate_where,
            )
        except ConfigError as exc:
            text = str(exc)  # a message about the swept rate names its point already
            raise ConfigError(
                text if text.startswith("--grid ") else f"--grid {label}: {text}"
            ) from None
        failed = tuple(c.name for c in plan.failed_checks())
        # one log name per point: parallel runs never race for the same file name
        plan = dataclasses.replace(plan, name=f"{plan.name}-p{index:03d}", force_gains=force_gains)
        point_seed = values.get("seed", experiment.seed if seed is None else seed)
        points.append(Point(index, values, plan, int(point_seed), duration, failed))
    failing = [p for p in points if p.failed_checks]
    if failing and not force_gains:
        first = failing[0]
        check = next(c for c in first.plan.failed_checks())
        more = f" (and {len(failing) - 1} more points)" if len(failing) > 1 else ""
        raise ConfigError(
            f"--grid {first.label()}: {check.name} fails: {check.detail}{more}; "
            "see `ehs-bench check`, or sweep with --force-gains"
        )
    return Sweep(
        experiment_path,
        base.name,
        ctl,
        rig.config.name,
        grid,
        tuple(points),
        out_dir,
        tuple(base_args),
    )


def default_out_dir(experiment: ExperimentConfig, experiment_path: Path) -> Path:
    """`<log.dir>/sweep/<name>-<time>/`, a folder no earlier sweep has used."""
    name = experiment.name or experiment_path.stem
    base = Path(experiment.log.dir) / "sweep" / f"{name}-{time.strftime('%Y%m%d-%H%M%S')}"
    out, i = base, 1
    while out.exists():
        out = base.with_name(f"{base.name}-{i}")
        i += 1
    return out


def default_jobs(sweep: Sweep, jobs: int | None, rig: Rig) -> int:
    """Worker processes: --jobs, else one per CPU; never more than there are points.

    Parallel runs are only safe on a bus each process has to itself (`ehs_loopback`,
    `virtual`); a simulated rig behind e.g. SocketCAN's vcan0 runs its points one at a time.
    """
    n = len(sweep.points)
    shared = rig.config.bus.interface not in IN_PROCESS_BUSES
    if jobs is not None:
        if jobs < 1:
            raise ConfigError(f"--jobs: expected a positive number of processes, got {jobs}")
        if jobs > 1 and shared:
            bus = f"{rig.config.bus.interface}:{rig.config.bus.channel}"
            raise ConfigError(
                f"--jobs: {jobs} parallel runs would share the bus {bus} ({rig.path}); "
                "use --jobs 1, or an in-process bus (ehs_loopback, virtual)"
            )
        return min(jobs, n)
    if shared:
        return 1
    return max(1, min(os.cpu_count() or 1, n))


# -- running -------------------------------------------------------------------------------
@dataclass
class Outcome:
    """What became of one point: its run's summary (as `run --json` prints it), or why not."""

    point: Point
    status: str  # completed | tripped | aborted | error | not run
    summary: dict[str, Any] | None = None
    error: str = ""

    @property
    def log(self) -> str | None:
        return None if self.summary is None else self.summary.get("log")

    def as_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "index": self.point.index,
            "values": finite(self.point.values),
            "status": self.status,
            "failed_checks": list(self.point.failed_checks),
            "summary": self.summary,
            "log": self.log,
        }
        if self.error:
            out["error"] = self.error
        return out


# the worker process's side: the pool's stop event, the run in progress, why it should stop
_worker: dict[str, Any] = {"event": None, "why": None, "runner": None, "reason": ""}


def _worker_stop(reason: str) -> None:
    _worker["reason"] = _worker["reason"] or reason
    runner = _worker["runner"]
    if runner is not None:
        runner.request_stop(_worker["reason"])


def _init_worker(event: Any, why: Any) -> None:
    """In each worker: a stop from the sweep (its event) or a signal ends the current run
    as `aborted` (the valve disabled, the log finalised) and skips any point after it."""
    _worker["event"], _worker["why"] = event, why

    def on_signal(signum: int, _frame: Any) -> None:
        _worker_stop(f"operator stop ({signal.Signals(signum).name})")

    for s in (signal.SIGINT, signal.SIGTERM):  # Ctrl-C reaches the whole process group
        signal.signal(s, on_signal)

    def watch() -> None:
        event.wait()
        _worker_stop(why.value.decode(errors="replace") or "operator stop")

    threading.Thread(target=watch, name="ehs-bench-sweep-stop", daemon=True).start()


def _run_point(plan: Plan, seed: int, duration_s: float) -> dict[str, Any] | None:
    """One point's run, in a worker: its summary, or None when the sweep stopped first."""
    event = _worker["event"]
    if _worker["reason"] or (event is not None and event.is_set()):
        return None

    def on_runner(runner: Any) -> None:
        _worker["runner"] = runner
        if _worker["reason"]:
            runner.request_stop(_worker["reason"])

    try:
        result, path = execute(plan, seed=seed, duration_s=duration_s, on_runner=on_runner)
    finally:
        _worker["runner"] = None
    return summary(plan, result, path)


@dataclass
class SweepRunner:
    """Runs a sweep's points on `jobs` worker processes; `request_stop` (e.g. from a signal
    handler) launches no further point and ends the running ones as `aborted`."""

    sweep: Sweep
    jobs: int
    on_done: Callable[[Outcome, int, int], None] | None = None  # outcome, done, total
    stop_reason: str = ""
    wall_s: float = 0.0
    _outcomes: dict[int, Outcome] = field(default_factory=dict)

    def request_stop(self, reason: str) -> None:
        """Safe in a signal handler: it only sets a string the pool loop polls."""
        self.stop_reason = self.stop_reason or reason

    def _done(self, point: Point, future: Future) -> None:
        try:
            s = future.result()
        except BrokenProcessPool as exc:
            outcome = Outcome(
                point,
                "error",
                error=f"the worker pool broke (a worker process died; the pool ends every run "
                f"in it, so this point's log may be unfinished: `replay --salvage`): {exc}",
            )
        except Exception as exc:  # noqa: BLE001 - one point's failure is that point's row
            outcome = Outcome(point, "error", error=f"{type(exc).__name__}: {exc}")
        else:
            if s is None or s["n_cycles"] == 0:  # stopped before its first cycle
                outcome = Outcome(point, "not run", s)
            else:
                outcome = Outcome(point, s["status"], s)
        self._outcomes[point.index] = outcome
        if self.on_done is not None:
            self.on_done(outcome, len(self._outcomes), len(self.sweep.points))

    def run(self) -> list[Outcome]:
        """Every point's outcome, in grid order; the pool's processes have all exited."""
        t0 = time.perf_counter()
        self.sweep.out_dir.mkdir(parents=True, exist_ok=True)
        ctx = mp.get_context("spawn")  # each run starts a log writer: no forking a pool
        event, why = ctx.Event(), ctx.Array("c", 256)
        todo = list(self.sweep.points)
        todo.reverse()
        running: dict[Future, Point] = {}
        signalled = broken = False
        with ProcessPoolExecutor(
            self.jobs, mp_context=ctx, initializer=_init_worker, initargs=(event, why)
        ) as pool:
            try:
                while todo or running:
                    if self.stop_reason and not signalled:
                        why.value = self.stop_reason.encode()[:255]
                        event.set()
                        signalled = True
                    # at most one point per worker in flight: a stop leaves nothing queued
                    while todo and len(running) < self.jobs and not (self.stop_reason or broken):
                        p = todo.pop()
                        try:
                            running[pool.submit(_run_point, p.plan, p.seed, p.duration_s)] = p
                        except BrokenProcessPool:  # a worker died: its points are errors
                            todo.append(p)
                            broken = True
                    if (self.stop_reason or broken) and not running:
                        break
                    done, _ = wait(running, timeout=0.2, return_when=FIRST_COMPLETED)
                    for f in done:
                        self._done(running.pop(f), f)
            finally:
                if running:  # an exception in this loop: let the pool's runs end first
                    event.set()
        for p in todo:
            self._outcomes.setdefault(p.index, Outcome(p, "not run"))
        self.wall_s = time.perf_counter() - t0
        return [self._outcomes[p.index] for p in self.sweep.points]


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


def run_command(sweep: Sweep, point: Point) -> str:
    """The `ehs-bench run` command that reruns one point on its own."""
    argv = ["ehs-bench", "run", *sweep.base_args]
    for k, v in point.values.items():
        if k == "rate_hz":
            argv += ["--rate", value_text(float(v))]
        elif k == "seed":
            argv += ["--seed", str(v)]
        else:
            argv += ["--set", f"{k}={value_text(v)}"]
    if point.failed_checks:
        argv.append("--force-gains")
    return shlex.join(argv)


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
            "command": run_command(sweep, top.point),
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


def _cell(value: float | None, scale: float, fmt: str) -> str:
    return "n/a" if value is None else format(value * scale, fmt)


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
                *(_short(o.point.values[k]) for k in keys),
                o.status,
                _cell(get(mt, "rms_error_m"), 1e3, ".4f"),
                _cell(get(mt, "max_abs_error_m"), 1e3, ".4f"),
                _cell(get(mt, "mean_abs_error_m"), 1e3, ".4f"),
                _cell(get(m, "max_abs_current_ma"), 1.0, ".3f"),
                _cell(get(m, "saturated_fraction"), 100.0, ".2f"),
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

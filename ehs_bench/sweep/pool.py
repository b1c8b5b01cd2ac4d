"""Runs on a pool of worker processes: a sweep's points (`SweepRunner`), reproduce's cases
(`ehs_bench.reproduce`), each an ordinary bench run. The pool uses "spawn" (each run starts
its own log writer process: no forking a pool); a stop from the parent or a signal ends the
running runs as `aborted` and launches no further one; a worker that dies makes its run an
error and the pool's remaining runs errors or not run, never a hang."""

from __future__ import annotations

import multiprocessing as mp
import signal
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from multiprocessing.sharedctypes import SynchronizedString
from pathlib import Path
from typing import Any, Protocol, cast

from ehs_bench.bench import execute, execute_unlogged, finite, summary
from ehs_bench.plan import Plan
from ehs_bench.sweep.grid import Point

# A task: a module-level function (pickled by name into a spawned worker) and its arguments;
# the worker calls fn(*args, on_runner=...) so that a stop reaches the run in progress.
Task = tuple[Callable[..., Any], tuple[Any, ...]]
# on_done(task index, the task's result or None if the pool stopped before it, error text)
OnDone = Callable[[int, Any, str], None]


# -- the worker process's side ---------------------------------------------------------------
# the pool's stop event, the run in progress, why it should stop
_worker: dict[str, Any] = {"event": None, "why": None, "runner": None, "reason": ""}


def _worker_stop(reason: str) -> None:
    _worker["reason"] = _worker["reason"] or reason
    runner = _worker["runner"]
    if runner is not None:
        runner.request_stop(_worker["reason"])


def _init_worker(event: Any, why: Any) -> None:
    """In each worker: a stop from the parent (its event) or a signal ends the current run
    as `aborted` (the valve disabled, the log finalised) and skips any task after it."""
    _worker["event"], _worker["why"] = event, why

    def on_signal(signum: int, _frame: Any) -> None:
        _worker_stop(f"operator stop ({signal.Signals(signum).name})")

    for s in (signal.SIGINT, signal.SIGTERM):  # Ctrl-C reaches the whole process group
        signal.signal(s, on_signal)

    def watch() -> None:
        event.wait()
        _worker_stop(why.value.decode(errors="replace") or "operator stop")

    threading.Thread(target=watch, name="ehs-bench-pool-stop", daemon=True).start()


def _call(fn: Callable[..., Any], args: tuple[Any, ...]) -> Any:
    """One task, in a worker: fn's result, or None when the pool stopped before it began."""
    event = _worker["event"]
    if _worker["reason"] or (event is not None and event.is_set()):
        return None

    def on_runner(runner: Any) -> None:
        _worker["runner"] = runner
        if _worker["reason"]:
            runner.request_stop(_worker["reason"])

    try:
        return fn(*args, on_runner=on_runner)
    finally:
        _worker["runner"] = None


# -- the parent's side -----------------------------------------------------------------------
class Engine(Protocol):
    """What runs a study's tasks: `WorkerPool` here, or `cluster.DaskPool` on dask.distributed."""

    stop_reason: str
    wall_s: float

    def request_stop(self, reason: str) -> None: ...

    def run(self, tasks: Sequence[Task], on_done: OnDone) -> list[int]: ...


@dataclass
class WorkerPool:
    """Runs tasks on `jobs` spawned worker processes, at most one per worker in flight (a stop
    leaves nothing queued); `request_stop` (e.g. from a signal handler) launches no further
    task and ends the running ones."""

    jobs: int
    stop_reason: str = ""
    wall_s: float = 0.0

    def request_stop(self, reason: str) -> None:
        """Safe in a signal handler: it only sets a string the pool loop polls."""
        self.stop_reason = self.stop_reason or reason

    def run(self, tasks: Sequence[Task], on_done: OnDone) -> list[int]:
        """Every task run (on_done called for each as it finishes, in completion order) until
        a stop; the indices of the tasks never launched, in order. A worker that dies breaks
        its pool, which ends every run in it (each an error); the tasks not yet launched go on
        in a fresh pool. The pools' processes have all exited when this returns."""
        t0 = time.perf_counter()
        todo = list(range(len(tasks)))
        todo.reverse()
        while todo and not self.stop_reason:
            self._one_pool(tasks, todo, on_done)
        self.wall_s = time.perf_counter() - t0
        todo.reverse()
        return todo

    def _one_pool(self, tasks: Sequence[Task], todo: list[int], on_done: OnDone) -> None:
        """Tasks popped from `todo` on one pool, until it is empty, a stop, or a broken pool."""
        ctx = mp.get_context("spawn")  # each run starts a log writer: no forking a pool
        event = ctx.Event()
        why = cast(SynchronizedString, ctx.Array("c", 256))  # a "c" array: .value is bytes
        running: dict[Future, int] = {}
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
                    while todo and len(running) < self.jobs and not (self.stop_reason or broken):
                        i = todo.pop()
                        fn, args = tasks[i]
                        try:
                            running[pool.submit(_call, fn, args)] = i
                        except BrokenProcessPool:  # a worker died: a fresh pool runs it
                            todo.append(i)
                            broken = True
                    if (self.stop_reason or broken) and not running:
                        break
                    done, _ = wait(running, timeout=0.2, return_when=FIRST_COMPLETED)
                    for f in done:
                        i = running.pop(f)
                        try:
                            result = f.result()
                        except BrokenProcessPool as exc:
                            broken = True
                            on_done(
                                i,
                                None,
                                "the worker pool broke (a worker process died; the pool ends "
                                "every run in it, so this run's log may be unfinished: "
                                f"`replay --salvage`): {exc}",
                            )
                        except Exception as exc:  # noqa: BLE001 - one task's failure is its own
                            on_done(i, None, f"{type(exc).__name__}: {exc}")
                        else:
                            on_done(i, result, "")
            finally:
                if running:  # an exception in this loop: let the pool's runs end first
                    event.set()


# -- a sweep's points ------------------------------------------------------------------------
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


def _run_point(
    plan: Plan, seed: int, duration_s: float, log: bool, on_runner: Callable[[Any], None]
) -> dict[str, Any]:
    """One point's run, in a worker: its summary (`log` False: no log, `--log summary`)."""
    if not log:
        result = execute_unlogged(plan, seed=seed, duration_s=duration_s, on_runner=on_runner)
        return summary(plan, result, None)
    result, path = execute(plan, seed=seed, duration_s=duration_s, on_runner=on_runner)
    return summary(plan, result, path)


class Study(Protocol):
    """What `SweepRunner` runs: a sweep (`grid.Sweep`) or a Monte Carlo study."""

    @property
    def points(self) -> Sequence[Point]: ...

    @property
    def out_dir(self) -> Path: ...


@dataclass
class SweepRunner:
    """Runs a study's points on `jobs` worker processes, or on `engine` (e.g. a `DaskPool`)
    when given; `request_stop` (e.g. from a signal handler) launches no further point and ends
    the running ones as `aborted`. `log` False: the runs write no log (`--log summary`).
    `done` (index -> outcome): points already complete (a resumed study), not run again;
    `on_done` hears every other point as it finishes, with how many of all are done."""

    sweep: Study
    jobs: int
    on_done: Callable[[Outcome, int, int], None] | None = None  # outcome, done, total
    engine: Engine | None = None
    log: bool = True
    done: Mapping[int, Outcome] = field(default_factory=dict)
    _pool: Engine = field(init=False)
    _outcomes: dict[int, Outcome] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._pool = self.engine if self.engine is not None else WorkerPool(self.jobs)

    @property
    def stop_reason(self) -> str:
        return self._pool.stop_reason

    @property
    def wall_s(self) -> float:
        return self._pool.wall_s

    def request_stop(self, reason: str) -> None:
        """Safe in a signal handler: it only sets a string the pool loop polls."""
        self._pool.request_stop(reason)

    def _done(self, point: Point, s: dict[str, Any] | None, error: str) -> None:
        if error:
            outcome = Outcome(point, "error", error=error)
        elif s is None or s["n_cycles"] == 0:  # stopped before its first cycle
            outcome = Outcome(point, "not run", s)
        else:
            outcome = Outcome(point, s["status"], s)
        self._outcomes[point.index] = outcome
        if self.on_done is not None:
            self.on_done(outcome, len(self._outcomes), len(self.sweep.points))

    def run(self) -> list[Outcome]:
        """Every point's outcome, in the study's order; the pool's processes have all exited."""
        self.sweep.out_dir.mkdir(parents=True, exist_ok=True)
        self._outcomes.update(self.done)
        todo = [p for p in self.sweep.points if p.index not in self.done]
        tasks: list[Task] = [(_run_point, (p.plan, p.seed, p.duration_s, self.log)) for p in todo]

        def done(i: int, s: dict[str, Any] | None, error: str) -> None:
            self._done(todo[i], s, error)

        for i in self._pool.run(tasks, done) if tasks else ():
            self._outcomes.setdefault(todo[i].index, Outcome(todo[i], "not run"))
        return [self._outcomes[p.index] for p in self.sweep.points]

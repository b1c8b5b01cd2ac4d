"""Running a planned sweep: its points as ordinary bench runs (`bench.execute`) on a pool of
worker processes ("spawn": each run starts its own log writer process); a stop from the sweep
or a signal ends the running points as `aborted` and launches no further one."""

from __future__ import annotations

import multiprocessing as mp
import signal
import threading
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from multiprocessing.sharedctypes import SynchronizedString
from typing import Any, cast

from ehs_bench.bench import execute, finite, summary
from ehs_bench.plan import Plan
from ehs_bench.sweep.grid import Point, Sweep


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
        event = ctx.Event()
        why = cast(SynchronizedString, ctx.Array("c", 256))  # a "c" array: .value is bytes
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

"""`ehs-bench reproduce`: every case of the dissertation through the whole simulated bench.

Each case is an experiment file under configs/cases/chN/ (rig variant, reference, load,
uncertainty, noise); each compared controller runs it over the bus, logged to MCAP, in
lockstep at the requested control rate. The table gives the figures of merit per run; the
claims the dissertation makes about each case are then evaluated on those figures, with the
numbers that decide them. Nothing here retunes a gain: the printed gains are the defaults.

The runs are independent (each its own lockstep, seeded run and log), so a `Study` runs them
on the sweep's pool of worker processes (`--jobs`); the rows come back in the serial order and
equal a serial run's. With one job they run one after another in this process.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ehs_bench.reproduce.cases import (
    CASES,
    CASES_DIR,
    CHAPTER_NOTES,
    CHAPTERS,
    DOB_TUSTIN_318,
    DOB_TUSTIN_1000,
    OURS_ALPHA,
    RIPPLE_MARGIN,
    RIPPLE_WINDOW_S,
    VARIANTS,
    Case,
    Row,
    run_case,
)
from ehs_bench.reproduce.claims import (
    CLAIMS,
    Claim,
    ClaimsByRate,
    claims_ch3,
    claims_ch4,
    claims_ch5,
)
from ehs_bench.reproduce.figures import figures
from ehs_bench.reproduce.text import claims_text, estimates_text, table
from ehs_bench.sweep.pool import Engine, Task, WorkerPool

__all__ = [
    "CASES",
    "CASES_DIR",
    "CHAPTERS",
    "CHAPTER_NOTES",
    "CLAIMS",
    "DOB_TUSTIN_1000",
    "DOB_TUSTIN_318",
    "OURS_ALPHA",
    "RIPPLE_MARGIN",
    "RIPPLE_WINDOW_S",
    "VARIANTS",
    "Case",
    "CaseRun",
    "Claim",
    "ClaimsByRate",
    "Row",
    "Study",
    "claims_ch3",
    "claims_ch4",
    "claims_ch5",
    "claims_text",
    "estimates_text",
    "figures",
    "reproduce",
    "case_runs",
    "run_case",
    "table",
]


@dataclass(frozen=True)
class CaseRun:
    """One run of a study: a case with one of its controllers at one rate, logged in out_dir."""

    case: Case
    controller: str
    rate_hz: float
    out_dir: Path

    def label(self) -> str:
        return f"{self.case.id} {self.controller} at {self.rate_hz:g} Hz"


def case_runs(
    chapter: str, rate_hz: float, out_dir: Path, only: set[str] | None = None
) -> list[CaseRun]:
    """The chapter's runs at one rate (of the case ids in `only`), in the serial order: case
    by case, each case's controllers in turn; logs in out_dir/chapter."""
    return [
        CaseRun(case, controller, rate_hz, out_dir / chapter)
        for case in CASES[chapter]
        if only is None or case.id in only
        for controller in case.controllers
    ]


def _run_in_worker(run: CaseRun, duration_s: float | None, on_runner: Callable[[Any], None]) -> Row:
    """A pool task (pickled by name into a spawned worker): the run through `run_case`."""
    return run_case(run.case, run.controller, run.rate_hz, run.out_dir, duration_s, on_runner)


@dataclass
class Study:
    """Runs reproduce's runs, `jobs` at a time on worker processes (1: one after another in
    this process, through this module's `run_case`, which a test may stand in for; spawned
    workers import the real one), or on `engine` when given (e.g. a `DaskPool`, whatever
    `jobs`). `request_stop` (from a signal handler) ends the running runs as `aborted` and
    starts no other; a run that raises, or whose worker dies (on the pool), is an error row.
    """

    runs: Sequence[CaseRun]
    jobs: int = 1
    duration_s: float | None = None  # each case's own when None; shorter in tests
    on_done: Callable[[int, Row], None] | None = None  # run index, its row, as runs finish
    engine: Engine | None = None
    _pool: Engine = field(init=False)
    _rows: list[Row | None] = field(init=False)
    _runner: Any = field(default=None, init=False)  # the serial run in progress

    def __post_init__(self) -> None:
        self._pool = self.engine if self.engine is not None else WorkerPool(self.jobs)
        self._rows = [None] * len(self.runs)

    @property
    def stop_reason(self) -> str:
        return self._pool.stop_reason

    @property
    def wall_s(self) -> float:
        return self._pool.wall_s

    def request_stop(self, reason: str) -> None:
        """Safe in a signal handler: it only sets a string the runs poll."""
        self._pool.request_stop(reason)
        runner = self._runner
        if runner is not None:
            runner.request_stop(self.stop_reason)

    def _done(self, i: int, row: Row | None, error: str) -> None:
        run = self.runs[i]
        if error:
            row = Row.failed(run.case, run.controller, run.rate_hz, error)
        if row is None:  # the pool stopped before it began
            return
        self._rows[i] = row
        if self.on_done is not None:
            self.on_done(i, row)

    def _serial(self) -> None:
        def on_runner(runner: Any) -> None:
            self._runner = runner
            if self.stop_reason:
                runner.request_stop(self.stop_reason)

        for i, run in enumerate(self.runs):
            if self.stop_reason:
                return
            try:
                row = run_case(
                    run.case,
                    run.controller,
                    run.rate_hz,
                    run.out_dir,
                    self.duration_s,
                    on_runner=on_runner,
                )
            except Exception as exc:  # noqa: BLE001 - one run's failure is that run's row
                self._done(i, None, f"{type(exc).__name__}: {exc}")
            else:
                self._done(i, row, "")
            finally:
                self._runner = None

    def run(self) -> list[Row | None]:
        """Every run's row, in the runs' order; None for a run a stop kept from starting."""
        if self.jobs == 1 and self.engine is None:
            t0 = time.perf_counter()
            self._serial()
            self._pool.wall_s = time.perf_counter() - t0
        else:
            tasks: list[Task] = [(_run_in_worker, (r, self.duration_s)) for r in self.runs]
            self._pool.run(tasks, self._done)
        return list(self._rows)


def reproduce(
    chapter: str,
    rate_hz: float,
    out_dir: Path,
    progress: Callable[[str], None] | None = None,
    only: set[str] | None = None,
    duration_s: float | None = None,
    jobs: int = 1,
) -> tuple[list[Row], list[Claim]]:
    """Run the chapter's cases (or the case ids in `only`) on `jobs` processes and evaluate
    its claims; `progress` hears of each run as it finishes."""
    runs = case_runs(chapter, rate_hz, out_dir, only)

    def on_done(i: int, row: Row) -> None:
        if progress is not None:
            progress(f"{runs[i].label()}: {row.status}" + (f": {row.error}" if row.error else ""))

    rows = [r for r in Study(runs, jobs, duration_s, on_done).run() if r is not None]
    return rows, CLAIMS[chapter](rows)

"""`ehs-bench reproduce`: the dissertation's cases at one or more rates, its claims checked."""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import textwrap
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ehs_bench import sweep as sw
from ehs_bench.cli.common import (
    EXIT_INTERNAL,
    EXIT_OK,
    EXIT_TRIPPED,
    check_out_dir,
    fail,
    stopped_by_signals,
)
from ehs_bench.config import cycle_count, load_experiment, load_rig
from ehs_bench.core.errors import ConfigError
from ehs_bench.references import rate_problem
from ehs_bench.reproduce import (
    CASES,
    CASES_DIR,
    CHAPTER_NOTES,
    CHAPTERS,
    CLAIMS,
    CaseRun,
    Claim,
    ClaimsByRate,
    Row,
    Study,
    case_runs,
    claims_text,
    estimates_text,
    figures,
    table,
)


def _check_reproduce(rates: list[float], chapters: tuple[str, ...]) -> str | None:
    """Refuse, before any case runs, a rate too slow for a case's reference (the rule that
    `plan_run` applies to each run: `references.rate_problem`) or that gives no whole number
    of cycles in a case's length; the first case rig's bus that parallel runs would share."""
    shared = None
    for ch in chapters:
        for case in CASES[ch]:
            exp, rig_path = load_experiment(CASES_DIR / case.file)
            for rate in rates:
                problem = rate_problem(exp.reference, rate)
                if problem is not None and problem[0] == "refuse":
                    raise ConfigError(f"--rate: {problem[1]} ({case.id}, {case.file})")
                if cycle_count(exp.duration_s, rate) is None:
                    raise ConfigError(
                        f"--rate: {rate:g} Hz gives no whole number of cycles in "
                        f"{exp.duration_s:g} s ({case.id}, {case.file})"
                    )
            shared = shared or sw.shared_bus(load_rig(rig_path))
    return shared


def _print_chapter(ch: str, rate: float, out: Path, rows: list[Row], claims: list[Claim]) -> None:
    print(f"\n{ch} at {rate:g} Hz (true position; logs and figures in {out / ch})")
    print(table(rows))
    if estimates_text(rows):
        print("observers (against the plant's truth):")
        print(estimates_text(rows))
    for r in rows:
        for f in r.failed_checks:
            print(f"  note: {r.case} {r.controller}: gain condition fails: {f}")
    print("claims:")
    print(claims_text(claims))
    if ch in CHAPTER_NOTES:
        print(textwrap.fill(CHAPTER_NOTES[ch], 94, initial_indent="note: ", subsequent_indent="  "))


@dataclass
class _Block:
    """One chapter at one rate: its runs' indices in the study, reported once all are done."""

    chapter: str
    rate_hz: float
    out: Path  # the rate's folder (the chapter's logs and figures are in out/chapter)
    runs: range


def main(args: argparse.Namespace) -> int:
    try:
        rates = [float(r) for r in args.rate.split(",")]
    except ValueError:
        raise ConfigError(
            f"--rate: expected Hz values separated by commas, got {args.rate!r}"
        ) from None
    if not all(r > 0 and math.isfinite(r) for r in rates):
        raise ConfigError(f"--rate: rates must be positive, got {args.rate!r}")
    if args.jobs is not None and args.jobs < 1:  # before the cases are read
        raise ConfigError(f"--jobs: expected a positive number of processes, got {args.jobs}")
    check_out_dir(args.out, "--out")
    chapters = CHAPTERS if args.chapter == "all" else (args.chapter,)
    shared = _check_reproduce(rates, chapters)
    engine = sw.dask_engine(
        jobs=args.jobs,
        workers=args.workers,
        scheduler=args.scheduler,
        shared_bus=shared,
        on_start=None if args.json else lambda line: print(f"reproduce: {line}", file=sys.stderr),
        default_workers=os.cpu_count() or 1,
    )
    # a Dask worker (perhaps elsewhere) writes the logs where this path points
    base_out = args.out.absolute() if engine is not None else args.out
    runs: list[CaseRun] = []
    blocks: list[_Block] = []
    for rate in rates:
        for ch in chapters:
            out = base_out / f"{rate:g}Hz"
            more = case_runs(ch, rate, out)
            blocks.append(_Block(ch, rate, out, range(len(runs), len(runs) + len(more))))
            runs += more
    jobs = sw.pool_jobs(args.jobs, len(runs), shared) if engine is None else 0
    report: dict[str, Any] = {"rates_hz": rates, "results": []}
    by_rate = ClaimsByRate()
    done: set[int] = set()
    reported = 0  # blocks reported so far, in order

    def emit(block: _Block, rows: list[Row], figures_too: bool) -> None:
        claims = CLAIMS[block.chapter](rows)
        pngs = (
            [] if args.no_figures or not figures_too else figures(rows, block.out / block.chapter)
        )
        by_rate.add(block.rate_hz, claims)
        report["results"].append(
            {
                "chapter": block.chapter,
                "rate_hz": block.rate_hz,
                "rows": [r.as_dict() for r in rows],
                "claims": [c.as_dict() for c in claims],
                "notes": CHAPTER_NOTES.get(block.chapter, ""),
                "figures": [str(p) for p in pngs],
            }
        )
        if not args.json:
            _print_chapter(block.chapter, block.rate_hz, block.out, rows, claims)

    def on_done(i: int, row: Row) -> None:
        nonlocal reported
        done.add(i)
        if not args.json:
            what = row.status + (f": {row.error}" if row.error else "")
            print(f"  [{len(done)}/{len(runs)}] {runs[i].label()}: {what}", file=sys.stderr)
        # the chapters in order, each as soon as it and the ones before it are complete
        while reported < len(blocks) and all(j in done for j in blocks[reported].runs):
            b = blocks[reported]
            emit(b, [r for r in (rows_so_far[j] for j in b.runs) if r is not None], True)
            reported += 1

    rows_so_far: list[Row | None] = [None] * len(runs)

    def keep(i: int, row: Row) -> None:
        rows_so_far[i] = row
        on_done(i, row)

    if not args.json:
        where = f"{jobs} process{'es' if jobs > 1 else ''}" if engine is None else "Dask"
        print(
            f"reproduce: {len(runs)} run{'s' if len(runs) > 1 else ''} on {where}; "
            f"logs in {args.out}",
            file=sys.stderr,
        )
    study = Study(runs, jobs, on_done=keep, engine=engine)
    with stopped_by_signals(study.request_stop):
        study.run()
    for b in blocks[reported:]:  # interrupted: what ran of the rest, without figures
        rows = [r for r in (rows_so_far[j] for j in b.runs) if r is not None]
        if rows:
            emit(b, rows, False)
    report["claims_by_rate"] = by_rate.as_list()
    ran = sum(r is not None for r in rows_so_far)
    if study.stop_reason:
        report["stop_reason"] = study.stop_reason
    if args.json:
        print(json.dumps(report, allow_nan=False))
    elif len(rates) > 1:
        print("\n" + by_rate.text(rates))
    if study.stop_reason:
        return fail(
            EXIT_TRIPPED, f"interrupted ({study.stop_reason}): {ran} of {len(runs)} runs ran"
        )
    errors = [(runs[i], r) for i, r in enumerate(rows_so_far) if r is not None and r.error]
    if errors:
        return fail(
            EXIT_INTERNAL,
            f"{len(errors)} of {len(runs)} runs failed: {errors[0][0].label()}: "
            f"{errors[0][1].error}",
        )
    return EXIT_OK

"""`ehs-bench sweep`: every point of a grid validated first, then run in parallel."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

from ehs_bench import sweep as sw
from ehs_bench.cli.common import (
    EXIT_INTERNAL,
    EXIT_OK,
    EXIT_TRIPPED,
    fail,
    stopped_by_signals,
    warn,
    workers_text,
)
from ehs_bench.cli.planning import study_inputs
from ehs_bench.progress import StudyProgress
from ehs_bench.sweep import store


def _plan(args: argparse.Namespace) -> tuple[sw.Sweep, Path, int, sw.DaskPool | None]:
    """Every point planned and validated before any runs; the sweep's folder, its pool's
    workers and the Dask engine (None: the process pool)."""
    grid = sw.parse_grid(args.grid)
    sw.resolve_metric(args.sort)
    inputs = study_inputs(args, grid, "--grid", args.controller)
    exp, rig, out, engine = inputs.experiment, inputs.rig, inputs.out, inputs.engine
    sweep = sw.plan_sweep(
        exp,
        args.experiment,
        rig,
        grid,
        controller=args.controller,
        sets=inputs.gains,
        rate_flag=args.rate is not None,
        duration_s=args.duration,
        seed=args.seed,
        out_dir=out,
        force_gains=args.force_gains,
        base_args=inputs.base_args,
    )
    if engine is not None:
        return sweep, out, 0, engine
    return sweep, out, sw.default_jobs(sweep, args.jobs, rig), None


def _run(
    sweep: sw.Sweep, jobs: int, quiet: bool, engine: sw.DaskPool | None, log: bool
) -> tuple[sw.SweepRunner, list[sw.Outcome], int]:
    """The points on `jobs` worker processes (or on Dask), but those an earlier run into the
    same folder completed; SIGINT/SIGTERM stop it (what ran is kept, in results.jsonl). The
    runner, every point's outcome, and how many were resumed."""
    results = store.Store(sweep.out_dir)
    done = results.finished(sweep.points, log)
    resume = results.resume_text(len(done), len(sweep.points))
    if resume and not quiet:
        print(f"sweep: {resume}", file=sys.stderr)
    progress = StudyProgress("sweep", len(sweep.points), resumed=len(done))

    def on_done(o: sw.Outcome, n_done: int, total: int) -> None:
        if o.status in store.FINAL:
            results.append(o)
        if quiet:
            return
        s = o.summary or {}
        rms = (s.get("metrics_true") or s.get("metrics") or {}).get("rms_error_m")
        what = o.status + (f", rms |e| {rms * 1e3:.4f} mm" if rms is not None else "")
        what += f": {o.error}" if o.error else ""
        progress.point(o.status, f"  [{n_done}/{total}] #{o.point.index} {o.point.label()}: {what}")

    runner = sw.SweepRunner(sweep, jobs, on_done=on_done, engine=engine, log=log, done=done)
    try:
        with stopped_by_signals(runner.request_stop):
            outcomes = runner.run()
    finally:
        results.close()
        progress.close()
    return runner, outcomes, len(done)


def _print(
    sweep: sw.Sweep,
    outcomes: list[sw.Outcome],
    report: dict[str, Any],
    runner: sw.SweepRunner,
    out: Path,
    jobs: int,
    sort: str,
) -> None:
    n = len(sweep.points)
    dims = " x ".join(sweep.grid)
    each = sweep.points[0].duration_s
    print(
        f"sweep {sweep.name}: {sweep.controller} on {sweep.rig}, {n} point"
        f"{'s' if n > 1 else ''} ({dims}), "
        f"{each:g} s each; sorted by {report['sort']}, best first"
    )
    print(sw.table(sweep, outcomes, sort))
    if report["best"] is not None:
        b = report["best"]
        label = next(o.point.label() for o in outcomes if o.point.index == b["index"])
        print(f"best: #{b['index']} {label}: {b['command']}")
    else:
        print("best: none (no point completed)")
    ran = sum(o.status != "not run" for o in outcomes)
    if runner.stop_reason:
        print(f"interrupted ({runner.stop_reason}): {ran} of {n} points ran")
    print(
        f"{'logs, ' if report['log'] == 'all' else ''}points.csv and sweep.json in {out} "
        f"({ran} runs in {runner.wall_s:.1f} s on "
        f"{workers_text(jobs, report['engine'] == 'dask')})"
    )


def main(args: argparse.Namespace) -> int:
    """`sweep`: every point validated first, then run in parallel; a table or one JSON."""
    sweep, out, jobs, engine = _plan(args)
    n = len(sweep.points)
    warn(w for p in sweep.points for w in p.plan.warnings)
    if not args.json:
        where = f"{jobs} worker process{'es' if jobs > 1 else ''}" if engine is None else "on Dask"
        print(
            f"sweep: {n} point{'s' if n > 1 else ''} of {sweep.controller} on {sweep.rig}, "
            f"{where}; logs in {out}",
            file=sys.stderr,
        )
    runner, outcomes, resumed = _run(sweep, jobs, args.json, engine, args.log == "all")
    if engine is not None:  # the cluster's size, known once it answers
        jobs = engine.n_workers
    report = sw.report(
        sweep,
        outcomes,
        sort=args.sort,
        jobs=jobs,
        wall_s=runner.wall_s,
        stop_reason=runner.stop_reason,
    )
    report["log"], report["points_resumed"] = args.log, resumed
    report["engine"] = "processes" if engine is None else "dask"
    if engine is not None and engine.cluster:
        report["cluster"] = engine.cluster
    sw.write_report(sweep, report)
    store.write_table(sweep.out_dir, sw.sort_outcomes(outcomes, args.sort), list(sweep.grid))
    if args.json:
        print(json.dumps(report, allow_nan=False))
    else:
        _print(sweep, outcomes, report, runner, out, jobs, args.sort)
    errors = [o for o in outcomes if o.status == "error"]
    if report["status"] == "completed":
        return EXIT_OK
    if errors and not runner.stop_reason:
        return fail(
            EXIT_INTERNAL,
            f"{len(errors)} of {n} points failed: #{errors[0].point.index}: {errors[0].error}",
        )
    return EXIT_TRIPPED

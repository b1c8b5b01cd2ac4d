"""`ehs-bench montecarlo`: a sample plan validated whole, run for each controller on Dask (or
a process pool), its statistics side by side; rerun into the same folder to resume."""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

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
from ehs_bench.core.errors import ConfigError
from ehs_bench.progress import StudyProgress
from ehs_bench.sweep import cluster, grid, mcreport, montecarlo, store
from ehs_bench.sweep.mcfigures import write_figures
from ehs_bench.sweep.pool import Outcome, SweepRunner


def _controllers(text: str | None) -> list[str | None]:
    if text is None:
        return [None]
    names = [n.strip() for n in text.split(",")]
    if not all(names):
        raise ConfigError(f"--controller {text}: expected NAME[,NAME...], e.g. clf,blf,blf_hgdob")
    return list(names)


def _plan(args: argparse.Namespace) -> tuple[montecarlo.MonteCarlo, cluster.DaskPool | None, int]:
    """The study planned and validated whole; its engine (None: the process pool) and the
    pool's processes."""
    vary = montecarlo.parse_vary(args.vary)
    inputs = study_inputs(args, vary, "--vary", None)
    exp, rig, engine = inputs.experiment, inputs.rig, inputs.engine
    study = montecarlo.plan_montecarlo(
        exp,
        args.experiment,
        rig,
        vary,
        n_samples=args.samples,
        controllers=_controllers(args.controller),
        sampler=args.sampler,
        study_seed=args.study_seed,
        sets=inputs.gains,
        rate_flag=args.rate is not None,
        duration_s=args.duration,
        seed=args.seed,
        out_dir=inputs.out,
        force_gains=args.force_gains,
        base_args=inputs.base_args,
    )
    jobs = grid.pool_jobs(args.jobs, len(study.points), grid.shared_bus(rig))
    return study, engine, jobs


def main(args: argparse.Namespace) -> int:
    """`montecarlo`: every point validated first, then run; the study side by side."""
    t_plan = time.perf_counter()
    study, engine, jobs = _plan(args)
    warn(w for p in study.points for w in p.plan.warnings)  # each text once
    log = args.log == "all"
    results = store.Store(study.out_dir)
    done = results.finished(study.points, log)
    n = len(study.points)
    if not args.json:
        what = f"{jobs} process{'es' if jobs > 1 else ''}" if engine is None else "Dask"
        print(
            f"montecarlo: {study.n_samples} samples x {len(study.controllers)} controller"
            f"{'s' if len(study.controllers) > 1 else ''} ({', '.join(study.controllers)}) = "
            f"{n} runs on {study.rig}, planned in {time.perf_counter() - t_plan:.1f} s; "
            f"{what}; in {study.out_dir}",
            file=sys.stderr,
        )
        resume = results.resume_text(len(done), n)
        if resume:
            print(f"montecarlo: {resume}", file=sys.stderr)
    progress = StudyProgress("montecarlo", n, resumed=len(done))

    def on_done(o: Outcome, _done: int, _total: int) -> None:
        if o.status in store.FINAL:
            results.append(o)
        line = None
        if o.status == "error":
            line = f"  {mcreport.point_text(o)}: error: {o.error}"
        if not args.json:
            progress.point(o.status, line)

    runner = SweepRunner(study, jobs, on_done=on_done, engine=engine, log=log, done=done)
    try:
        with stopped_by_signals(runner.request_stop):
            outcomes = runner.run()
    finally:
        results.close()
        progress.close()
    workers = engine.n_workers if engine is not None else jobs
    report = mcreport.study_report(
        study,
        outcomes,
        engine="dask" if engine is not None else "processes",
        workers=workers,
        wall_s=runner.wall_s,
        log=args.log,
        resumed=len(done),
        stop_reason=runner.stop_reason,
    )
    if engine is not None and engine.cluster:
        report["cluster"] = engine.cluster
    store.write_table(
        study.out_dir, outcomes, list(study.vary), mcreport.extra_columns(study, outcomes)
    )
    mcreport.write_report(study, report)
    figures = [] if args.no_figures else write_figures(study, outcomes)
    if args.json:
        print(json.dumps(report, allow_nan=False))
    else:
        _print(study, report, figures)
    errors = [o for o in outcomes if o.status == "error"]
    if report["status"] == "completed":
        return EXIT_OK
    if errors and not runner.stop_reason:
        first = errors[0]
        return fail(
            EXIT_INTERNAL,
            f"{len(errors)} of {n} points failed: {mcreport.point_text(first)}: {first.error}",
        )
    return EXIT_TRIPPED


def _print(study: montecarlo.MonteCarlo, report: dict, figures: list[Path]) -> None:
    vary = ", ".join(f"{k}={d.text()}" for k, d in study.vary.items())
    print(
        f"montecarlo {study.name}: {study.n_samples} samples ({study.sampler}, study seed "
        f"{study.study_seed}) of {vary} on {study.rig}"
    )
    print(mcreport.side_by_side(report))
    for line in mcreport.worst_lines(study, report):
        print(line)
    if report.get("stop_reason"):
        print(f"interrupted ({report['stop_reason']})")
    rate, resumed = report["points_per_s"], report["points_resumed"]
    if report["points_run"] == 0:
        print(f"nothing to run: {resumed} points resumed, every one complete")
    else:
        print(
            f"{report['points_run']} runs in {report['wall_s']:.1f} s"
            + (f" ({rate:.2f} points/s)" if rate else "")
            + f" on {workers_text(report['workers'], report['engine'] == 'dask')}"
            + (f", {resumed} resumed" if resumed else "")
        )
    shown = ", ".join(p.name for p in figures)
    print(f"points.csv, study.json{', ' + shown if shown else ''} in {study.out_dir}")

"""How much a parallel `ehs-bench sweep` gains over running its points one after another.

Run: .venv/bin/python benchmarks/bench_sweep.py [--points N] [--duration S] [--jobs J] [--repeat R]
     [--dask]

Runs the same N-point kp sweep of the quickstart (rig A, PI+FF, lockstep, logging on) three ways
in this one process and prints each one's wall time:
  serial    the points' bench.execute one after another in this process (no pool): what a shell
            loop of `ehs-bench run` costs, minus the interpreter start-ups
  jobs=1    SweepRunner on one worker process (the pool's own overhead)
  jobs=J    SweepRunner on J worker processes (default: the CPU count)
  dask=1, dask=J (with --dask) SweepRunner on a Dask LocalCluster of 1 and of J workers
            (`--workers`), the cluster's start and close included
and the speed-up of jobs=J over jobs=1 and over serial; best of R repeats, the three ways taken
in turn within each repeat (the machine is noisy). Each run also starts its own MCAP writer
process, so a short run is dominated by process start-up; longer points show the loop's share.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

EXP = ROOT / "configs" / "experiments" / "quickstart.yaml"
# The heavy imports stay inside the functions: every worker and every log writer process
# re-imports this file (spawn), as they re-import the `ehs-bench` script, which imports little.


def make_sweep(out: Path, points: int, duration_s: float) -> Any:
    """A kp grid of `points` values on the quickstart, logged under `out`."""
    from ehs_bench.config import load_experiment, load_rig
    from ehs_bench.sweep import plan_sweep

    exp, rig_path = load_experiment(EXP)
    rig = load_rig(rig_path)
    kps = tuple(1000.0 + 250.0 * i for i in range(points))
    return plan_sweep(exp, EXP, rig, {"kp": kps}, duration_s=duration_s, out_dir=out)


def serial(sweep: Any) -> float:
    from ehs_bench.bench import execute

    t0 = time.perf_counter()
    for p in sweep.points:
        execute(p.plan, seed=p.seed, duration_s=p.duration_s)
    return time.perf_counter() - t0


def pooled(sweep: Any, jobs: int, engine: Any = None) -> float:
    from ehs_bench.sweep import SweepRunner

    t0 = time.perf_counter()
    outcomes = SweepRunner(sweep, jobs, engine=engine).run()
    wall = time.perf_counter() - t0
    bad = [o for o in outcomes if o.status != "completed"]
    if bad:
        raise SystemExit(f"point #{bad[0].point.index}: {bad[0].status} {bad[0].error}")
    return wall


def on_dask(sweep: Any, workers: int) -> float:
    from ehs_bench.sweep import DaskPool

    return pooled(sweep, workers, DaskPool(workers=workers))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=8, help="grid size (default 8)")
    ap.add_argument("--duration", type=float, default=2.0, help="seconds per point (default 2)")
    ap.add_argument("--jobs", type=int, default=os.cpu_count() or 2, help="parallel workers")
    ap.add_argument("--repeat", type=int, default=3, help="best of N (default 3)")
    ap.add_argument("--dask", action="store_true", help="also on a Dask LocalCluster")
    args = ap.parse_args()
    jobs = max(2, args.jobs)
    walls: dict[str, float] = {}
    for _ in range(max(1, args.repeat)):
        with tempfile.TemporaryDirectory() as tmp:
            base = Path(tmp)
            this = {
                "serial": serial(make_sweep(base / "serial", args.points, args.duration)),
                "jobs=1": pooled(make_sweep(base / "j1", args.points, args.duration), 1),
                f"jobs={jobs}": pooled(make_sweep(base / "jn", args.points, args.duration), jobs),
            }
            if args.dask:
                this["dask=1"] = on_dask(make_sweep(base / "d1", args.points, args.duration), 1)
                this[f"dask={jobs}"] = on_dask(
                    make_sweep(base / "dn", args.points, args.duration), jobs
                )
        walls = {k: min(v, walls.get(k, math.inf)) for k, v in this.items()}
    sim_s = args.points * args.duration
    print(
        f"sweep of {args.points} points x {args.duration:g} s (quickstart, lockstep, logged) "
        f"on {os.cpu_count()} CPUs, best of {max(1, args.repeat)}"
    )
    for name, wall in walls.items():
        print(f"  {name:8s} {wall:7.2f} s wall   {sim_s / wall:6.1f} simulated s per wall s")
    par = walls[f"jobs={jobs}"]
    print(f"  speed-up jobs={jobs} / jobs=1: {walls['jobs=1'] / par:.2f}x")
    print(f"  speed-up jobs={jobs} / serial: {walls['serial'] / par:.2f}x")
    if args.dask:
        dn = walls[f"dask={jobs}"]
        print(f"  speed-up dask={jobs} / dask=1: {walls['dask=1'] / dn:.2f}x")
        print(f"  dask={jobs} / jobs={jobs} wall: {dn / par:.2f}")


if __name__ == "__main__":  # the workers and log writers re-import this file (spawn)
    main()

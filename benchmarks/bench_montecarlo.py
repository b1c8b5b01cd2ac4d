"""A big Monte Carlo study on this machine: N chapter-5 points of 8 s each, summaries only.

Run: .venv/bin/python benchmarks/bench_montecarlo.py [--samples N] [--workers W[,W...]]
     [--controller NAME[,NAME...]] [--duration S]

Runs `ehs-bench montecarlo configs/cases/ch5/case3.yaml --samples N --vary
plant_scale.h1=uniform(0.6,1.4) --vary plant_scale.h2=uniform(0.6,1.4) --log summary --json`
as a user would (one command each, its own interpreter), once per worker count (default 2 and
1, a Dask LocalCluster of that many workers), in one session, and prints for each: the whole
command's wall time (interpreter, planning, cluster start and close included), the study's own
wall time and points per second, the runs' loop time (the summaries' wall_s) summed, and the
speed-up of each worker count over the first one measured with 1 worker. Default N = 1000
samples of blf_hgdob (issue 13's figure: 1000 points, goal <= 10 minutes on 2 cores).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CASE3 = ROOT / "configs" / "cases" / "ch5" / "case3.yaml"
VARY = ("--vary", "plant_scale.h1=uniform(0.6,1.4)", "--vary", "plant_scale.h2=uniform(0.6,1.4)")


def study(out: Path, samples: int, workers: int, controller: str, duration: float | None) -> dict:
    argv = [sys.executable, "-m", "ehs_bench.cli", "montecarlo", str(CASE3), *VARY]
    argv += ["--samples", str(samples), "--controller", controller, "--workers", str(workers)]
    argv += ["--log", "summary", "--no-figures", "--json", "--out", str(out)]
    if duration is not None:
        argv += ["--duration", str(duration)]
    env = os.environ | {"PYTHONPATH": str(ROOT)}
    t0 = time.perf_counter()
    proc = subprocess.run(argv, capture_output=True, text=True, env=env, check=False)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"montecarlo failed ({proc.returncode}): {proc.stderr[-2000:]}")
    report = json.loads(proc.stdout)
    lines = (out / "results.jsonl").read_text().splitlines()
    loops = [json.loads(line)["summary"]["wall_s"] for line in lines]
    return {"command_s": wall, "report": report, "loop_s": sum(loops), "n": len(loops)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=1000)
    ap.add_argument("--workers", default="2,1", help="worker counts, in the order run")
    ap.add_argument("--controller", default="blf_hgdob")
    ap.add_argument("--duration", type=float, help="seconds a point (default: the case's 8 s)")
    args = ap.parse_args()
    counts = [int(w) for w in args.workers.split(",")]
    print(
        f"{args.samples} samples x {args.controller} of ch5 case 3, --log summary, "
        f"{os.cpu_count()} CPUs"
    )
    got: dict[int, dict] = {}
    with tempfile.TemporaryDirectory(prefix="bench-mc-") as tmp:
        for w in counts:
            got[w] = study(Path(tmp) / f"w{w}", args.samples, w, args.controller, args.duration)
            r = got[w]["report"]
            print(
                f"workers={w}: command {got[w]['command_s']:.1f} s, study {r['wall_s']:.1f} s, "
                f"{r['points_per_s']:.2f} points/s, runs' loops {got[w]['loop_s']:.1f} s "
                f"({got[w]['loop_s'] / got[w]['n'] * 1e3:.0f} ms a point), "
                f"{got[w]['n']} points, status {r['status']}"
            )
    if 1 in got:
        base = got[1]["report"]["wall_s"]
        for w in counts:
            if w != 1:
                print(f"speed-up of {w} workers over 1: {base / got[w]['report']['wall_s']:.2f}x")
    # the studies are the same points: their statistics must agree to the bit
    stats = {w: json.dumps(g["report"]["per_controller"], sort_keys=True) for w, g in got.items()}
    print("statistics equal across worker counts:", len(set(stats.values())) == 1)


if __name__ == "__main__":
    main()

"""Soak: a long lockstep run through the CLI's path, with the RSS of the loop's process and of
the log's writer process at the start, the middle and the end (memory must stay flat).

Run: .venv/bin/python benchmarks/bench_soak.py [--hours 1] [--frames] [--out DIR]

The quickstart (rig A, PI+FF, 1 kHz) for --hours of simulated time, logged to MCAP (cycles,
timing, events; every CAN frame too with --frames: about 30 MB per simulated minute instead of
about 10). Prints one line per tenth of the run (simulated time, wall time, both RSS) and the
growth from the first tenth (after the warm-up) to the end. The log is deleted
afterwards unless --keep.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import ehs_bench.recorder as recorder_mod  # noqa: E402
from ehs_bench.bench import execute  # noqa: E402
from ehs_bench.config import load_experiment, load_rig  # noqa: E402
from ehs_bench.plan import plan_run  # noqa: E402

EXP = ROOT / "configs" / "experiments" / "quickstart.yaml"


def rss_mib(pid: int | str = "self") -> float:
    """Resident set size from /proc [MiB] (NaN when the process is gone)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return float("nan")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--hours", type=float, default=1.0, help="simulated hours (default 1)")
    ap.add_argument("--frames", action="store_true", help="log every CAN frame too")
    ap.add_argument("--out", type=Path, default=None, help="log folder (default: a temp one)")
    ap.add_argument("--keep", action="store_true", help="keep the log")
    args = ap.parse_args()

    exp, rig_path = load_experiment(EXP)
    duration = round(args.hours * 3600.0, 3)
    log_cfg = exp.log.model_copy(update={"frames": args.frames})
    exp = exp.model_copy(update={"duration_s": duration, "log": log_cfg})
    out = args.out or Path(tempfile.mkdtemp(prefix="ehs-soak-"))
    plan = plan_run(exp, EXP, load_rig(rig_path), out_dir=out)

    writers: list[int] = []  # the writer process's pid, taken when the recorder starts it
    init = recorder_mod.Recorder.__post_init__

    def post_init(self) -> None:
        init(self)
        writers.append(self._proc.pid)

    recorder_mod.Recorder.__post_init__ = post_init  # type: ignore[method-assign]
    total = round(duration * exp.rate_hz)
    marks = {round(total * k / 10) // 250 * 250 for k in range(1, 10)} | {250}
    rows: list[tuple[float, float, float, float]] = []
    t0 = time.perf_counter()

    def progress(done: int, _total: int) -> None:
        if done in marks:
            row = (done / exp.rate_hz, time.perf_counter() - t0, rss_mib(), rss_mib(writers[0]))
            rows.append(row)
            print(
                f"  t = {row[0]:8.0f} s sim  {row[1]:7.1f} s wall  loop RSS {row[2]:7.1f} MiB"
                f"  writer RSS {row[3]:7.1f} MiB",
                flush=True,
            )

    print(
        f"soak: quickstart, {args.hours:g} h simulated at {exp.rate_hz:g} Hz, lockstep, "
        f"logged{' with frames' if args.frames else ''} to {out}"
    )
    result, path = execute(plan, seed=0, duration_s=duration, progress=progress)
    wall = time.perf_counter() - t0
    end = (result.duration_s, wall, rss_mib(), float("nan"))  # the writer has exited by now
    size = path.stat().st_size / 2**20
    first, last = rows[1] if len(rows) > 2 else rows[0], rows[-1]  # after the warm-up
    print(
        f"{result.status}: {result.n_cycles} cycles in {wall:.0f} s wall "
        f"({result.duration_s / wall:.1f} simulated s per wall s), log {size:.0f} MiB"
    )
    print(
        f"RSS start/middle/end: loop {rows[0][2]:.1f} / {rows[len(rows) // 2][2]:.1f} / "
        f"{last[2]:.1f} MiB (after the run {end[2]:.1f}), writer {rows[0][3]:.1f} / "
        f"{rows[len(rows) // 2][3]:.1f} / {last[3]:.1f} MiB"
    )
    cycles = (last[0] - first[0]) * exp.rate_hz
    print(
        f"growth from t = {first[0]:g} s to {last[0]:g} s: loop "
        f"{(last[2] - first[2]) * 2**20 / cycles:.2f} B/cycle, writer "
        f"{(last[3] - first[3]) * 2**20 / cycles:.2f} B/cycle"
    )
    if not args.keep:
        path.unlink(missing_ok=True)
        if args.out is None:
            shutil.rmtree(out, ignore_errors=True)


if __name__ == "__main__":
    main()

"""Same bits: sha256 of every topic's message payloads for four reference runs.

Refactors that must not change behaviour are checked by running this before and after (on two
checkouts: `PYTHONPATH=CHECKOUT python benchmarks/same_bits.py`) and comparing the lines. The
runs: the quickstart, an injected-fault run, chapter 5 case 6 at 5 kHz, chapter 4 case 4.
`/bench/meta` (wall-clock start, version, paths) and the log's header are left out: they name
the run, not its behaviour.
"""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from mcap.reader import make_reader

ROOT = Path(__file__).resolve().parent.parent
RUNS = {
    "quickstart": ["configs/experiments/quickstart.yaml"],
    "injected": [
        "configs/experiments/quickstart.yaml",
        "--inject",
        "frame_loss@1.0:p=0.2,sensor=pressure_a,duration_s=1.0",
        "--inject",
        "load_step@3.0:force_N=500",
        "--inject",
        "lvdt_spike@4.0",
    ],
    "ch5_case6_5k": ["configs/cases/ch5/case6.yaml", "--rate", "5000"],
    "ch4_case4": ["configs/cases/ch4/case4.yaml"],
}
SKIP = {"/bench/meta", "/bench/timing"}  # timing: wall-clock compute times


def digests(log: Path) -> dict[str, str]:
    hashes: dict[str, hashlib._Hash] = {}
    with log.open("rb") as f:
        for _schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            if channel.topic in SKIP:
                continue
            h = hashes.setdefault(channel.topic, hashlib.sha256())
            h.update(message.data)
    return {topic: h.hexdigest() for topic, h in sorted(hashes.items())}


def main() -> int:
    for name, args in RUNS.items():
        with tempfile.TemporaryDirectory() as out:
            cmd = [sys.executable, "-m", "ehs_bench.cli", "run", *args, "--out", out, "--json"]
            proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
            if proc.returncode not in (0, 3):
                print(f"{name}: exit {proc.returncode}: {proc.stderr.strip()[-400:]}")
                return 1
            summary = json.loads(proc.stdout)
            for topic, digest in digests(Path(summary["log"])).items():
                print(f"{name:14s} {topic:16s} {digest[:32]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

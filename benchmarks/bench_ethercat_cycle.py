"""The cycle's cost over EtherCAT against CAN, measured in one run (issue 15).

The quickstart in realtime at 1 kHz, alternately over CAN (simulated rig A, its twin in the
bench's process) and over EtherCAT (the same rig behind the simulated segment, pysoem on one
end of a veth pair, the segment's process on the other), ROUNDS times each, through the CLI.
Prints each run's cycle cost (the summary's compute_us: read, i.e. waiting for the devices,
update and write; p50 / p99) and the ratio of the medians of EtherCAT's to CAN's.

Needs root for the veth pair: it re-runs itself in a private network namespace (`unshare -n`),
so no traffic leaves the machine. `--priority N` runs everything at SCHED_FIFO N.

    python benchmarks/bench_ethercat_cycle.py [--rounds 3] [--duration 2] [--priority 50]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
QUICKSTART = ROOT / "configs/experiments/quickstart.yaml"
LINKS = {
    "can": ROOT / "configs/rigs/sim_rig_a.yaml",
    "ethercat": ROOT / "configs/rigs/sim_rig_a_ethercat.yaml",
}


def run(rig: Path, duration: float, out: Path) -> dict:
    r = subprocess.run(
        [sys.executable, "-m", "ehs_bench.cli", "run", str(QUICKSTART), "--rig", str(rig)]
        + ["--mode", "realtime", "--duration", str(duration), "--out", str(out), "--json"],
        capture_output=True,
        text=True,
        env=dict(os.environ, PYTHONPATH=str(ROOT)),
        timeout=300,
    )
    if not r.stdout.strip():
        raise SystemExit(f"run on {rig.name} failed: {r.stderr[-1000:]}")
    return json.loads(r.stdout)


def inside(args: argparse.Namespace) -> None:
    for cmd in ("ip link add veth0 type veth peer name veth1", "ip link set veth0 up"):
        subprocess.run(cmd.split(), check=True)
    subprocess.run("ip link set veth1 up".split(), check=True)
    if args.priority:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(args.priority))
    cost: dict[str, list[tuple[float, float]]] = {k: [] for k in LINKS}
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.rounds):
            for link, rig in LINKS.items():
                s = run(rig, args.duration, Path(tmp))
                c = s["timing"]["compute_us"]
                cost[link].append((c["p50"], c["p99"]))
                extra = (
                    f", lost frames {s['counters']['ethercat']['lost_frames']}"
                    if link == "ethercat"
                    else ""
                )
                print(
                    f"round {i + 1} {link:8}: {s['status']}, {s['n_cycles']} cycles, cycle "
                    f"p50 {c['p50']:.0f} us, p99 {c['p99']:.0f} us, skipped "
                    f"{s['timing']['skipped_cycles']}{extra}",
                    flush=True,
                )
    p50 = {k: statistics.median(v[0] for v in cost[k]) for k in LINKS}
    p99 = {k: statistics.median(v[1] for v in cost[k]) for k in LINKS}
    print(
        f"median over {args.rounds} rounds: EtherCAT p50 {p50['ethercat']:.0f} us, p99 "
        f"{p99['ethercat']:.0f} us; CAN p50 {p50['can']:.0f} us, p99 {p99['can']:.0f} us; "
        f"EtherCAT / CAN: p50 x{p50['ethercat'] / p50['can']:.2f}, "
        f"p99 x{p99['ethercat'] / p99['can']:.2f}"
        + (f" (SCHED_FIFO {args.priority})" if args.priority else " (default priority)")
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--duration", type=float, default=2.0)
    ap.add_argument("--priority", type=int, default=0, help="SCHED_FIFO priority (0: none)")
    ap.add_argument("--inside", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.inside:
        inside(args)
        return
    argv = [a for a in sys.argv[1:]]
    r = subprocess.run(["unshare", "-n", sys.executable, __file__, "--inside", *argv])
    sys.exit(r.returncode)


if __name__ == "__main__":
    main()

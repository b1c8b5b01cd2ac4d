"""Realtime runs on a loaded machine, with and without the rig's `realtime` hygiene.

Run: .venv/bin/python benchmarks/bench_realtime_stress.py [--runs 3] [--duration 5]
     [--busy 2] [--priority 50] [--cpus 1] [--paths inproc,serve1000,serve250]

Starts --busy busy-loop processes, then for each path runs the quickstart `--runs` times in
`--mode realtime` through the CLI with the stock safety limits, once without hygiene (the
default rig) and once with `realtime: {priority, lock_memory: true[, cpus]}`, interleaved so
both see the same load. Paths: `inproc` is the simulated rig in the bench's process (1 kHz);
`serveN` is `ehs-bench sim-serve --rate N` in a process of its own, reached over
python-can-remote on 127.0.0.1 (the README's sim-serve run); with hygiene, the server's rig
file has the same `realtime` block, on the other CPU when --cpus pins the bench.
Prints per path and setting: completed/tripped runs, the trips, overruns, lateness p99 and
max, the longest stall (max gap between cycle starts), what the OS granted.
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
EXP = ROOT / "configs" / "experiments" / "quickstart.yaml"
RIGS = ROOT / "configs" / "rigs"
PY = sys.executable


def _rig(folder: Path, name: str, base: str, hygiene: dict | None, port: int | None) -> Path:
    lines = [f"extends: {RIGS / base}", f"name: {name}"]
    if port is not None:
        lines += ["bus:", "  interface: remote", f"  channel: ws://127.0.0.1:{port}/"]
    if hygiene:
        lines.append(f"realtime: {json.dumps(hygiene)}")
    path = folder / f"{name}.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


def _run(rig: Path, rate: float, duration: float, out: Path) -> dict:
    cmd = [PY, "-m", "ehs_bench.cli", "run", str(EXP), "--rig", str(rig), "--mode", "realtime"]
    cmd += ["--rate", f"{rate:g}", "--duration", f"{duration:g}", "--json", "--out", str(out)]
    proc = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=300)
    try:
        return json.loads(proc.stdout)
    except json.JSONDecodeError:
        return {"status": f"error ({proc.returncode}): {proc.stderr.strip()[-200:]}"}


def _fmt(rows: list[dict]) -> str:
    done = sum(r["status"] == "completed" for r in rows)
    tripped = [r for r in rows if r["status"] != "completed"]
    tm = [r["timing"] for r in rows if "timing" in r]
    over = [t["overruns"] for t in tm]
    p99 = [t.get("lateness_us", {}).get("p99") or 0.0 for t in tm]
    lmax = [t.get("lateness_us", {}).get("max") or 0.0 for t in tm]
    stall = [t.get("longest_stall_us") or 0.0 for t in tm]
    why = sorted({t["limit"] for r in tripped for t in r.get("trips", [])[:1]}) or [
        r["status"] for r in tripped
    ]
    return (
        f"completed {done}/{len(rows)}"
        + (f" (tripped: {', '.join(why)})" if tripped else "")
        + f"; overruns {over}; lateness p99 {[round(v) for v in p99]} us, max "
        f"{[round(v) for v in lmax]} us; longest stall {[round(v / 1e3, 1) for v in stall]} ms"
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--busy", type=int, default=2, help="busy-loop processes (default 2)")
    ap.add_argument("--priority", type=int, default=50)
    ap.add_argument("--cpus", default="", help="e.g. 1: pin the loop to CPU 1 (default: none)")
    ap.add_argument("--paths", default="inproc,serve1000,serve250")
    args = ap.parse_args()
    hygiene = {"priority": args.priority, "lock_memory": True}
    if args.cpus:
        hygiene["cpus"] = [int(c) for c in args.cpus.split(",")]
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    busy = [subprocess.Popen([PY, "-c", "while True: pass"]) for _ in range(args.busy)]
    print(
        f"{os.cpu_count()} CPUs, {args.busy} busy loops, {args.runs} runs of {args.duration:g} s "
        f"per setting; hygiene = {hygiene}; load average {os.getloadavg()[0]:.1f}",
        flush=True,
    )
    try:
        with tempfile.TemporaryDirectory(prefix="ehs-rt-") as tmp:
            folder = Path(tmp)
            for i, path in enumerate(p for p in args.paths.split(",") if p):
                servers: list[subprocess.Popen] = []
                base = "sim_rig_a.yaml"
                if path == "inproc":
                    rate, ports = 1000.0, {"without": None, "with": None}
                else:  # one server per setting: the hygienic bench's server has hygiene too
                    rate = float(path.removeprefix("serve"))
                    ports = {"without": 54800 + 2 * i, "with": 54801 + 2 * i}
                    for key, port in ports.items():
                        served = RIGS / base
                        if key == "with":  # the other CPU, if the bench is pinned
                            own = dict(hygiene)
                            if "cpus" in own:
                                own["cpus"] = [
                                    c for c in range(os.cpu_count() or 1) if c not in own["cpus"]
                                ] or own["cpus"]
                            served = _rig(folder, f"{path}-served-rt", base, own, None)
                        servers.append(
                            subprocess.Popen(
                                [PY, "-m", "ehs_bench.cli", "sim-serve", str(served)]
                                + [
                                    "--port",
                                    str(port),
                                    "--rate",
                                    f"{rate:g}",
                                    "--reset-after",
                                    "0.5",
                                ],
                                cwd=ROOT,
                                env=env,
                                stdout=subprocess.DEVNULL,
                                stderr=subprocess.DEVNULL,
                            )
                        )
                    time.sleep(3.0)  # the servers up and listening
                rigs = {
                    "without": _rig(folder, f"{path}-plain", base, None, ports["without"]),
                    "with": _rig(folder, f"{path}-rt", base, hygiene, ports["with"]),
                }
                if path != "inproc":  # a rig behind a real bus: no simulation block
                    for p in rigs.values():
                        p.write_text(p.read_text() + "simulation: null\n")
                results: dict[str, list[dict]] = {"without": [], "with": []}
                for _ in range(args.runs):
                    for key, rig in rigs.items():
                        results[key].append(_run(rig, rate, args.duration, folder / "logs"))
                        time.sleep(0.7)  # the server's --reset-after: a new run from rest
                for serve in servers:
                    serve.terminate()
                    serve.wait(10)
                print(f"{path} ({rate:g} Hz):", flush=True)
                for key, rows in results.items():
                    granted = next((r["realtime"] for r in rows if r.get("realtime")), {})
                    refused = [k for k, v in granted.items() if v.startswith("refused")]
                    note = f" [refused: {', '.join(refused)}]" if refused else ""
                    print(f"  {key:7s} hygiene: {_fmt(rows)}{note}", flush=True)
    finally:
        for p in busy:
            p.kill()


if __name__ == "__main__":
    main()

"""How fast the bench runs in lockstep, and where a cycle's time goes.

Run: .venv/bin/python benchmarks/bench_run.py [--repeat N] [--parts]
     .venv/bin/python benchmarks/bench_run.py --compare OTHER_CHECKOUT [--rounds N]
     .venv/bin/python benchmarks/bench_run.py --live [--rounds N]

Prints, for the quickstart (rig A, PI+FF, 5 s at 1 kHz), simulated seconds per wall second:
  full      the CLI's path: ehs_loopback bus, MCAP writer process, every frame logged
  no-log    the same loop without a recorder (baseline: the loop's own cost)
  virtual   no-log over python-can's `virtual` bus instead of ehs_loopback
  writer    the writer process's encoding + MCAP writing alone, fed recorded batches
and the ratios between them. Best of N repeats (the machine is noisy).

With --parts it also breaks the no-log cycle down by part (plant, the twins' answer, the
drivers' decoding, the supervisor, ...), from timers wrapped around one run's objects: each
timer adds about a quarter of a microsecond to its part, so the parts sum to a little more
than the plain no-log figure.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ehs_bench.bench import execute  # noqa: E402
from ehs_bench.benchmark import (  # noqa: E402  # the measurements, shared with `ehs-bench benchmark`
    PARTS,
    Capture,
    layout_of,
    loop_only,
    loop_parts,
    writer_only,
)
from ehs_bench.config import load_experiment, load_rig  # noqa: E402
from ehs_bench.plan import plan_run  # noqa: E402

EXP = ROOT / "configs" / "experiments" / "quickstart.yaml"


def _loop_of(checkout: Path, repeat: int) -> float:
    """Best-of-`repeat` no-log loop time [s] of the quickstart on `checkout`, in a process of
    its own (its bench_run.py's `loop_only`: the same measurement on both trees)."""
    code = (
        "import importlib.util, sys, tempfile\n"
        "from pathlib import Path\n"
        "root = Path(sys.argv[1])\n"
        "spec = importlib.util.spec_from_file_location('b', root / 'benchmarks' / 'bench_run.py')\n"
        "m = importlib.util.module_from_spec(spec); spec.loader.exec_module(m)\n"
        "exp, rig_path = m.load_experiment(m.EXP)\n"
        "with tempfile.TemporaryDirectory() as tmp:\n"
        "    plan = m.plan_run(exp, m.EXP, m.load_rig(rig_path), out_dir=Path(tmp))\n"
        "    print(min(m.loop_only(plan, 'ehs_loopback') for _ in range(int(sys.argv[2]))))\n"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, str(checkout), str(repeat)],
        capture_output=True,
        text=True,
        check=True,
    )
    return float(out.stdout.split()[-1])


def compare(other: Path, rounds: int, repeat: int) -> None:
    """The no-log loop on this tree and on `other`, alternating, `rounds` times."""
    print(f"no-log quickstart loop [s], best of {repeat} per round; this / {other}")
    best = {"this": float("inf"), "other": float("inf")}
    for r in range(rounds):
        o, t = _loop_of(other, repeat), _loop_of(ROOT, repeat)
        best["other"], best["this"] = min(best["other"], o), min(best["this"], t)
        print(f"round {r + 1}: this {t:.3f}  other {o:.3f}  ratio {t / o:.3f}")
    print(
        f"best: this {best['this']:.3f}  other {best['other']:.3f}  "
        f"ratio {best['this'] / best['other']:.3f}"
    )


_SPAWN = mp.get_context("spawn")


def _subscriber(port: int, stop: Any) -> None:
    """A Foxglove client on the live view: subscribes to every channel, reads all it gets."""
    from websockets.sync.client import connect

    protocols: Any = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
    with connect(f"ws://127.0.0.1:{port}", subprotocols=protocols) as ws:
        subscribed = 0
        while not stop.is_set():
            try:
                frame = ws.recv(timeout=0.5)
            except TimeoutError:
                continue
            except Exception:  # noqa: BLE001 - the run ended, the server closed
                return
            if isinstance(frame, str) and '"advertise"' in frame:
                chans = json.loads(frame)["channels"]
                subs = [{"id": subscribed + i, "channelId": c["id"]} for i, c in enumerate(chans)]
                subscribed += len(chans)
                ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))


def live_cost(rounds: int) -> None:
    """The lockstep quickstart's loop (result.wall_s) with the log only, with --live and no
    client, and with --live and a client subscribed to every channel, alternating per round."""
    exp, rig_path = load_experiment(EXP)
    sim_s = exp.duration_s
    walls: dict[str, list[float]] = {"log": [], "live": [], "live+client": []}
    with tempfile.TemporaryDirectory() as tmp:
        plan = plan_run(exp, EXP, load_rig(rig_path), out_dir=Path(tmp))
        for r in range(rounds):
            result, _ = execute(plan, seed=0, duration_s=sim_s)
            walls["log"].append(result.wall_s)
            result, _ = execute(plan, seed=0, duration_s=sim_s, live=("127.0.0.1", 0))
            walls["live"].append(result.wall_s)
            # the client in a process of its own, as a Foxglove app is: what the bench pays
            # is its server's work and the CPU they share, not the client's GIL
            stop = _SPAWN.Event()
            clients: list[Any] = []

            def on_live(port: int, stop: Any = stop, clients: list = clients) -> None:
                clients.append(_SPAWN.Process(target=_subscriber, args=(port, stop)))
                clients[-1].start()
                time.sleep(1.0)  # started, connected and subscribed before the first cycle

            result, _ = execute(
                plan, seed=0, duration_s=sim_s, live=("127.0.0.1", 0), on_live=on_live
            )
            stop.set()
            for client in clients:
                client.join(10)
            walls["live+client"].append(result.wall_s)
            print(
                f"round {r}: "
                + "  ".join(f"{k} {v[-1]:.3f} s" for k, v in walls.items())
                + f"  live/log {walls['live'][-1] / walls['log'][-1]:.3f}"
                + f"  live+client/log {walls['live+client'][-1] / walls['log'][-1]:.3f}"
            )
    best = {k: min(v) for k, v in walls.items()}
    med = {k: statistics.median(v) for k, v in walls.items()}
    print(f"quickstart lockstep, {sim_s:g} s simulated, {rounds} rounds (loop wall time)")
    for k in walls:
        print(
            f"{k:12s} best {best[k]:.3f} s ({sim_s / best[k]:.1f} sim s/s)  median {med[k]:.3f} s"
            f"  best ratio {best[k] / best['log']:.3f}  median ratio {med[k] / med['log']:.3f}"
        )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--parts", action="store_true", help="also time the cycle's parts")
    ap.add_argument(
        "--compare",
        type=Path,
        metavar="CHECKOUT",
        help="only the no-log loop, here and on another checkout, alternating (--rounds)",
    )
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument(
        "--live",
        action="store_true",
        help="only the logged loop with and without --live (and a client), alternating",
    )
    args = ap.parse_args()
    if args.live:
        live_cost(args.rounds)
        return
    if args.compare is not None:
        compare(args.compare.resolve(), args.rounds, args.repeat)
        return
    exp, rig_path = load_experiment(EXP)
    plan = plan_run(exp, EXP, load_rig(rig_path))
    sim_s = exp.duration_s
    best: dict[str, float] = {}

    def keep(name: str, wall: float) -> None:
        best[name] = min(best.get(name, float("inf")), wall)

    with tempfile.TemporaryDirectory() as tmp:
        plan = plan_run(exp, EXP, load_rig(rig_path), out_dir=Path(tmp))
        for _ in range(args.repeat):
            t = time.perf_counter()
            result, _ = execute(plan, seed=0, duration_s=sim_s)
            keep("full (process)", time.perf_counter() - t)
            keep("full", result.wall_s)
            keep("no-log", loop_only(plan, "ehs_loopback"))
            keep("virtual", loop_only(plan, "virtual"))
            cap = Capture(layout_of(plan))
            keep("no-log+tap", loop_only(plan, "ehs_loopback", cap))
            keep("writer", writer_only(plan, cap, Path(tmp) / "w.mcap"))
    print(f"quickstart: {exp.n_cycles} cycles, {sim_s:g} s simulated; best of {args.repeat}")
    print(f"{'path':16s} {'wall s':>8s} {'sim s/wall s':>13s} {'us/cycle':>9s}")
    for name, wall in best.items():
        print(f"{name:16s} {wall:8.3f} {sim_s / wall:13.1f} {wall / exp.n_cycles * 1e6:9.1f}")
    print(f"ehs_loopback vs virtual (no-log): {best['virtual'] / best['no-log']:.2f}x faster")
    print(f"full loop vs no-log loop: {best['full'] / best['no-log']:.2f}x the time")
    print("full (process) includes starting and finalising the writer process; full is the loop")
    if args.parts:
        runs = [loop_parts(plan) for _ in range(args.repeat)]
        wall, parts = min(runs, key=lambda r: r[0])
        n = exp.n_cycles
        per = wall / n * 1e6
        print(f"\nno-log cycle by part (best of {args.repeat}, with timers: {per:.1f} us/cycle)")
        for key, what in PARTS:
            print(f"  {what:46s} {parts[key] / n * 1e6:6.1f} us")


if __name__ == "__main__":
    main()

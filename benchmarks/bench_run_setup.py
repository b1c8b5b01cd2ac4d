"""What setting a run up costs: a 10-cycle lockstep run of chapter 5 case 3 (summary only, no
log), whole, with the twins' object-dictionary probes answered once per parse of each EDS
(`sim_target.nodes._present_of`) against every twin probing its own copy again.

Run: .venv/bin/python benchmarks/bench_run_setup.py [--repeat N]

The two ways alternate in one process (the machine is noisy); min and median of N each, and
the ratio of the minima. A study of many short points pays this per point.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=12)
    args = ap.parse_args()
    import sim_target.nodes as nodes
    from ehs_bench.bench import execute_unlogged
    from ehs_bench.config import load_experiment, load_rig
    from ehs_bench.plan import plan_run

    path = ROOT / "configs" / "cases" / "ch5" / "case3.yaml"
    exp, rig_path = load_experiment(path)
    plan = plan_run(exp, path, load_rig(rig_path))
    shared = nodes.TwinNode.has

    def own_copy(self: nodes.TwinNode, index: int, sub: int = 0) -> bool:
        return self.find(index, sub) is not None  # every twin probes its own copy

    times: dict[str, list[float]] = {"probed once per parse": [], "probed per twin": []}
    execute_unlogged(plan, seed=0, duration_s=0.01)  # imports, caches
    for _ in range(args.repeat):
        for name, has in zip(times, (shared, own_copy), strict=True):
            nodes.TwinNode.has = has  # type: ignore[method-assign]
            t0 = time.perf_counter()
            execute_unlogged(plan, seed=0, duration_s=0.01)
            times[name].append(time.perf_counter() - t0)
    nodes.TwinNode.has = shared  # type: ignore[method-assign]
    for name, ts in times.items():
        ts.sort()
        print(
            f"{name:>22}: min {ts[0] * 1e3:6.1f} ms, median {ts[len(ts) // 2] * 1e3:6.1f} ms a run"
        )
    a, b = (min(ts) for ts in times.values())
    print(f"probed per twin / once per parse: {b / a:.2f}x")


if __name__ == "__main__":
    main()

"""A run's statistics: incremental (memory flat over any run length), exact sums, bounded
histogram percentiles, and replay's figures equal to the run's across block boundaries."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ehs_bench import cli
from ehs_bench.bench import open_bus
from ehs_bench.config import load_experiment, load_rig
from ehs_bench.controllers import ControlContext
from ehs_bench.loop import Runner
from ehs_bench.metrics import BLOCK, Histogram, TimingStats, TrackingStats, tracking_metrics
from ehs_bench.pacing import LockstepPacer
from ehs_bench.plan import plan_run
from ehs_bench.references import build_reference

from .conftest import LENIENT_STALE, QUICKSTART, ROOT


def test_tracking_metrics_equal_the_textbook_formulas():
    """Independent reference: numpy over the whole array (exact to rounding)."""
    rng = np.random.default_rng(1)
    e = rng.normal(0, 1e-3, 5 * BLOCK + 17)
    u = rng.normal(0, 8, len(e))
    sat = rng.random(len(e)) < 0.1
    m = tracking_metrics(e, u, sat)
    assert m["rms_error_m"] == pytest.approx(np.sqrt(np.mean(e**2)), rel=1e-13)
    assert m["mean_abs_error_m"] == pytest.approx(np.mean(np.abs(e)), rel=1e-13)
    assert m["max_abs_error_m"] == np.max(np.abs(e))
    assert m["max_abs_current_ma"] == np.max(np.abs(u))
    assert m["saturated_fraction"] == np.count_nonzero(sat) / len(e)


def test_tracking_sums_are_exact_per_block():
    """1e8 ones and tiny values: a naive running sum loses the small ones, fsum does not."""
    stats = TrackingStats()
    stats.add([1.0] + [1e-9] * 1000, [0.0] * 1001, [False] * 1001)
    assert stats.sum_abs == 1.0 + 1000 * 1e-9  # the exact value, correctly rounded
    assert stats.sum_abs == math.fsum([1.0] + [1e-9] * 1000)


def test_histogram_percentiles_within_their_resolution():
    """Nearest-rank percentiles from the bins: never below the true order statistic, at most
    1/128 above it, never above the maximum; independent of how the values were split."""
    rng = np.random.default_rng(2)
    v = np.concatenate([rng.lognormal(4, 0.3, 20000), [0.0, 1e-3, 5e4]])  # us
    h = Histogram()
    for i in range(0, len(v), 777):
        h.add(v[i : i + 777])
    s = np.sort(v)
    for q in (1, 50, 90, 99, 99.9):
        true = s[math.ceil(q / 100 * len(s)) - 1]  # nearest rank
        got = h.percentile(q)
        assert true <= got <= true * (1 + 1 / 128) + 1e-12, q
    assert h.summary()["max"] == 5e4 and h.percentile(100) == 5e4
    zeros = Histogram()
    zeros.add([0.0] * 10)
    assert zeros.summary() == {"p50": 0.0, "p99": 0.0, "max": 0.0}
    assert math.isnan(Histogram().summary()["p50"])


def test_longest_stall_spans_blocks():
    """The gap between the last cycle of one block and the first of the next counts."""
    t = TimingStats()
    t.add([1.0] * 3, [0.0] * 3, [0, 1_000_000, 2_000_000])
    t.add([1.0] * 2, [0.0] * 2, [9_500_000, 10_500_000])
    assert t.result(0, 7, realtime=True)["longest_stall_us"] == 7500.0
    assert "longest_stall_us" not in t.result(0, 0, realtime=False)


def _runner(n_cycles: int, progress) -> tuple[Runner, list]:
    from drivers.rig import RigDrivers
    from sim_target.target import SimTarget

    exp, rig_path = load_experiment(QUICKSTART)
    exp = exp.model_copy(update={"duration_s": n_cycles / exp.rate_hz})
    plan = plan_run(exp, QUICKSTART, load_rig(rig_path))
    rig = plan.rig
    buses = [open_bus(rig, "lockstep"), open_bus(rig, "lockstep")]
    limit = rig.config.devices.valve.current_limit_ma
    runner = Runner(
        RigDrivers(buses[0], rig.config.devices),
        plan.controller_cls(plan.gains, ControlContext(plan.period_s, limit)),
        build_reference(exp.reference),
        period_s=plan.period_s,
        n_slots=n_cycles,
        current_limit_ma=limit,
        pacer=LockstepPacer(),
        target=SimTarget(buses[1], rig.config.devices, rig.simulation, plan.period_s, 0),
        progress=progress,
    )
    return runner, buses


@pytest.mark.slow  # 40 000 cycles; benchmarks/bench_soak.py measures an hour
def test_runner_memory_does_not_grow_with_the_number_of_cycles():
    """A lockstep run without a log: the Python objects alive at cycle 10 000 and at cycle
    40 000 are as many (per-cycle lists would hold ~4 floats per cycle: ~120 000 more)."""
    blocks: dict[int, int] = {}

    def progress(done: int, _total: int) -> None:
        if done in (10_000, 40_000):
            blocks[done] = sys.getallocatedblocks()

    runner, buses = _runner(40_000, progress)
    try:
        result = runner.run()
    finally:
        for b in buses:
            b.shutdown()
    assert result.status == "completed" and result.n_cycles == 40_000
    grown = blocks[40_000] - blocks[10_000]
    assert grown < 2_000, f"{grown} objects more after 30 000 more cycles"


def _run_json(exp: Path, out: Path, *extra: str) -> dict:
    proc = subprocess.run(
        [sys.executable, "-m", "ehs_bench.cli", "run", str(exp), "--json"]
        + ["--out", str(out), *extra],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=180,
    )
    assert proc.returncode in (cli.EXIT_OK, cli.EXIT_TRIPPED), proc.stderr
    return json.loads(proc.stdout)


def _replay_json(log: str, capsys) -> dict:
    assert cli.main(["replay", log, "--json"]) == cli.EXIT_OK
    return json.loads(capsys.readouterr().out)


def test_replay_equals_run_over_several_blocks(tmp_path, capsys):
    """2.6 s at 1 kHz: two full blocks and a partial one; replay gives the very same figures."""
    s = _run_json(QUICKSTART, tmp_path, "--duration", "2.6")
    assert s["n_cycles"] == 2600 > 2 * BLOCK
    r = _replay_json(s["log"], capsys)
    for key in ("metrics", "metrics_true", "timing"):
        assert r[key] == s[key], key
    assert "lateness_us" not in s["timing"]  # lockstep: no wall clock to be late on


@pytest.mark.realtime
def test_realtime_summary_says_how_close_the_deadline_came(write_rig, write_experiment, capsys):
    """Realtime (wall clock: this checks the path and the bookkeeping, not the figures):
    lateness percentiles and the longest stall, and replay agrees with them."""
    rig = write_rig(LENIENT_STALE)
    exp = write_experiment(rig, {"mode": "realtime", "duration_s": 1.2})
    s = _run_json(exp, exp.parent / "logs")
    tm = s["timing"]
    period_us = 1e6 / s["rate_hz"]
    assert set(tm["lateness_us"]) == {"p50", "p99", "max"}
    assert 0 <= tm["lateness_us"]["p50"] <= tm["lateness_us"]["p99"] <= tm["lateness_us"]["max"]
    # the longest gap between cycle starts is at least a period, and covers the skipped slots
    assert tm["longest_stall_us"] >= period_us * (1 - 1e-9)
    if tm["skipped_cycles"]:
        assert tm["longest_stall_us"] >= 2 * period_us
    assert s["realtime"]["freeze_gc"].startswith("granted")  # the default hygiene, reported
    r = _replay_json(s["log"], capsys)
    assert r["timing"] == tm

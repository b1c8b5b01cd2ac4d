"""Whole runs: the bench over a bus against the simulated rig, logged to MCAP."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from ehs_bench.bench import execute, summary
from ehs_bench.config import load_experiment, load_rig
from ehs_bench.controllers import ControlContext, Measurement, build
from ehs_bench.controllers.pi_ff import PIFFGains
from ehs_bench.plan import plan_run
from ehs_bench.references import Sine
from sim_target.plant import Plant

from .conftest import LENIENT_STALE, QUICKSTART
from .logutil import decoded, messages, summary_and_metadata


def run(
    exp_path: Path,
    rig_path: Path | None = None,
    *,
    seed: int = 0,
    duration: float | None = None,
    mode: str | None = None,
    out: Path | None = None,
):
    exp, rp = load_experiment(exp_path)
    if mode:
        exp = exp.model_copy(update={"mode": mode})
    plan = plan_run(exp, exp_path, load_rig(rig_path or rp), out_dir=out)
    result, path = execute(plan, seed=seed, duration_s=duration or exp.duration_s)
    return summary(plan, result, path), path


def sdo_requests(path: Path) -> int:
    """The SDO requests the bring-up logged in `path` made: one for each exchange of up to 4
    bytes (expedited), 1 + ceil(n / 7) for n bytes (segmented)."""
    rig = load_rig(summary_and_metadata(path)[1]["config"]["rig_path"])
    ods = {d.name: d.od() for d in rig.config.devices.descriptions().values()}
    n = 0
    for e in decoded(path, "/bench/events"):
        if e["kind"] == "sdo":
            d = e["data"]
            size = len(ods[d["device"]].get_variable(d["index"], d["sub"])) // 8
            n += 1 if size <= 4 else 1 + -(-size // 7)
    return n


def test_quickstart_log_has_every_cycle_frames_schemas_and_metadata(tmp_path):
    s, path = run(QUICKSTART, out=tmp_path)
    assert s["status"] == "completed" and s["n_cycles"] == 5000 and s["mode"] == "lockstep"
    mcap_summary, meta = summary_and_metadata(path)
    counts = {
        mcap_summary.channels[cid].topic: n
        for cid, n in mcap_summary.statistics.channel_message_counts.items()
    }
    assert counts["/bench/cycle"] == 5000
    assert counts["/bench/timing"] == 5000
    # SYNC + 5 sensor TPDOs + valve status + setpoint each cycle, and the final DISABLED frame;
    # and the NMT frames: the 6 nodes' boot-ups (taken before the first SYNC), the bench's one
    # NMT start for all of them, and a heartbeat from each node every 100 ms of simulated time
    # at the SYNCs of t = 0.1 .. 4.9 s (49 each; no SYNC at t = 5.0 s); and the pre-flight
    # cycle that arms the valve: its SYNC, the 6 answers, and the HOLD setpoint; and the
    # bench's own heartbeat every 100 ms, from the pre-flight's first SYNC (t = 0) to t = 4.9 s;
    # and bring-up: the NMT pre-operational, then each SDO request and its answer (a transfer
    # of more than 4 bytes, the sensors' REAL64 ranges, takes one request per 7-byte segment)
    frames = decoded(path, "/can/frames")
    assert len(frames) == 8 * 5000 + 1 + 6 + 1 + 6 * 49 + 8 + 50 + 1 + 2 * sdo_requests(path)
    # a /can/frames message a cycle (from after the last cycle's record to its own: its SYNC
    # to its setpoint; the first one's also holds the bring-up and the pre-flight), and one for
    # the frames after the last (DISABLED)
    assert counts["/can/frames"] == 5000 + 1
    assert counts["/bench/events"] >= 2
    for ch in mcap_summary.channels.values():
        schema = mcap_summary.schemas[ch.schema_id]
        assert ch.message_encoding == "cdr" and schema.encoding == "ros2msg"
        assert schema.name.startswith("ehs_bench/")
    assert mcap_summary.chunk_indexes and all(
        ci.compression == "zstd" for ci in mcap_summary.chunk_indexes
    )
    assert json.loads(meta["config"]["experiment"])["controller"]["name"] == "pi_ff"
    assert "simulation" in json.loads(meta["config"]["rig"])
    assert meta["versions"]["python-can"] and meta["versions"]["git_revision"]
    assert json.loads(meta["summary"]["json"])["metrics"] == s["metrics"]
    cycles = decoded(path, "/bench/cycle")
    assert [c["cycle"] for c in cycles] == list(range(5000))
    c = cycles[1234]
    assert c["t"] == pytest.approx(1.234)
    # error = measured - reference, as the summary's metrics define it
    errs = [c["measurement"]["position_m"] - c["reference"]["x"] for c in cycles]
    assert max(map(abs, errs)) == pytest.approx(s["metrics"]["max_abs_error_m"], rel=1e-12)
    assert set(c["plant"]) >= {"x1", "x2", "x3", "x4", "x5"}
    assert {f["direction"] for f in frames} == {"tx", "rx"}
    assert frames[-1]["id"] == 0x201 and frames[-1]["data"][:4] == "0100"  # DISABLED, 0 mA


def test_two_lockstep_runs_with_one_seed_are_byte_identical(tmp_path, write_experiment):
    exp = write_experiment(changes={"duration_s": 1.0})
    _, a = run(exp, out=tmp_path / "a", seed=7)
    _, b = run(exp, out=tmp_path / "b", seed=7)
    _, c = run(exp, out=tmp_path / "c", seed=8)
    assert messages(a, "/bench/cycle") == messages(b, "/bench/cycle")
    assert messages(a, "/can/frames") == messages(b, "/can/frames")
    assert messages(a, "/bench/cycle") != messages(c, "/bench/cycle")  # the noise differs


def test_bench_over_virtual_bus_equals_the_ideal_sampled_loop(
    tmp_path, write_rig, write_experiment
):
    """The whole bus path (SYNC, TPDOs, scaling, RPDO, twins) adds no delay and no gain error.

    The ideal loop below samples the true position, runs the same controller and applies its
    saturated output over the next period, with no bus at all. Noise is off and the LVDT has
    a 32-bit ADC, so the only differences left are the INT16 current setpoint (1.2e-3 mA
    steps, about 1.6e-8 m of travel per cycle at rig A's 0.0135 m/s per mA) and 16-bit pressure
    counts, which PI does not read. A one-cycle delay anywhere in the path would show up as
    v*dt = 94 um at the sine's peak velocity, four orders above the 1 um bound.
    """
    rig = write_rig(
        {
            "bus": {"interface": "virtual"},
            "simulation": {
                "noise": {
                    "lvdt": 0.0,
                    "pressure_a": 0.0,
                    "pressure_b": 0.0,
                    "pressure_supply": 0.0,
                    "load_cell": 0.0,
                }
            },
            "devices": {"sensors": {"lvdt": {"bits": 32}}},
        }
    )
    exp = write_experiment(rig, {"duration_s": 2.0})
    s, path = run(exp, out=tmp_path)
    assert s["status"] == "completed"
    bench_x = [c["measurement"]["position_m"] for c in decoded(path, "/bench/cycle")]

    r = load_rig(rig)
    plant = Plant(r.simulation.plant.params())
    limit = r.config.devices.valve.current_limit_ma
    gains = PIFFGains(**load_experiment(exp)[0].controller.gains)
    ctl = build("pi_ff", gains, ControlContext(1e-3, limit))
    ref = Sine(0.015, 1.0)
    x = plant.initial_state(0.0)
    ideal_x = []
    for k in range(2000):
        t = k * 1e-3
        ideal_x.append(x[0])
        cmd = ctl.step(t, Measurement(x[0], 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), ref.sample(t))
        u = max(-limit, min(limit, cmd.current_ma))
        x = plant.advance(x, u, t, 1e-3, r.simulation.substeps(1e-3))
    worst = max(abs(a - b) for a, b in zip(bench_x, ideal_x, strict=True))
    print(f"bench vs ideal loop: worst |dx| = {worst:.3e} m")
    assert worst < 1e-6, worst


@pytest.mark.realtime
def test_realtime_run_over_virtual_bus_counts_every_cycle(tmp_path, write_rig, write_experiment):
    """Wall clock: only that the realtime path works and accounts for every slot."""
    rig = write_rig({"bus": {"interface": "virtual"}, **LENIENT_STALE})
    exp = write_experiment(rig, {"duration_s": 0.5, "mode": "realtime"})
    s, path = run(exp, out=tmp_path)
    assert s["status"] == "completed" and s["mode"] == "realtime"
    assert s["n_cycles"] + s["timing"]["skipped_cycles"] == 500
    cycles = decoded(path, "/bench/cycle")
    timing = decoded(path, "/bench/timing")
    assert len(cycles) == len(timing) == s["n_cycles"]
    assert timing[-1]["overruns"] == s["timing"]["overruns"]
    # the twins answered: most cycles saw a fresh LVDT frame (a stalled VM may miss a few)
    fresh = sum(not c["stale"]["lvdt"] for c in cycles)
    assert fresh >= 0.5 * s["n_cycles"]
    assert s["counters"]["lvdt"]["frames"] >= fresh
    assert s["counters"]["lvdt"]["malformed"] == 0

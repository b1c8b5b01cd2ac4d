"""`ehs-bench benchmark`: how fast the bench runs on this machine (the quickstart in lockstep,
its cycle by part, the writer, the log's size, replay), each figure beside a bare loop of the
same plant and controller measured in the same run: what the bench's fidelity costs."""

from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
from pathlib import Path
from typing import Any

from ehs_bench import replay
from ehs_bench.benchmark import PARTS, figures_dict, measure, quickstart_plan
from ehs_bench.cli.common import EXIT_OK
from ehs_bench.core.errors import ConfigError
from ehs_bench.plan import Plan, whole_cycles


def _replay_json(path: Path) -> str:
    """What `ehs-bench replay LOG --json` does with a log (interpreter start aside)."""
    return json.dumps(replay.summarize(replay.load(path)), allow_nan=False)


def main(args: argparse.Namespace) -> int:
    if args.repeat < 1:
        raise ConfigError(f"--repeat: expected a whole number of at least 1, got {args.repeat}")
    with tempfile.TemporaryDirectory(prefix="ehs-bench-benchmark-") as tmp:
        plan = quickstart_plan(Path(tmp))
        duration = plan.experiment.duration_s if args.duration is None else args.duration
        if not (duration > 0 and math.isfinite(duration)):
            raise ConfigError(f"--duration: expected a positive number of seconds, got {duration}")
        whole_cycles(duration, plan.experiment.rate_hz, "--duration")

        def progress(text: str) -> None:
            if not args.json:
                print(f"ehs-bench benchmark: {text}", file=sys.stderr, flush=True)

        fig = measure(
            plan, duration_s=duration, repeat=args.repeat, replay=_replay_json, progress=progress
        )
    out = figures_dict(fig)
    out["experiment"] = _experiment(plan)
    if args.json:
        print(json.dumps(out, allow_nan=False))
    else:
        print(table(out))
    return EXIT_OK


def _experiment(plan: Plan) -> dict[str, Any]:
    sim = plan.rig.simulation
    return {
        "name": plan.name,
        "rig": plan.rig.config.name,
        "controller": plan.controller_cls.name,
        "rate_hz": plan.experiment.rate_hz,
        # the plant part's scheme: simulation.integrator, steps of it a control period
        "plant_integrator": None if sim is None else sim.integrator,
        "plant_steps_per_cycle": None if sim is None else sim.substeps(plan.period_s),
    }


def _x(ratio: float, what: str) -> str:
    return f"{ratio:.0f}x the {what}" if ratio >= 100 else f"{ratio:.3g}x the {what}"


def table(f: dict[str, Any]) -> str:
    """The figures as the issue's table, for a terminal."""
    e, bare, cyc = f["experiment"], f["bare_loop"], f["lockstep_logging_cycles"]
    khz = e["rate_hz"] / 1000.0
    rows = [
        ("figure", "bench", "bare loop", "bench vs bare"),
        (
            "lockstep quickstart, logging on (4)",
            f"{f['lockstep_logging']['sim_s_per_wall_s']:.1f} sim s/s",
            f"{bare['sim_s_per_wall_s']:.1f} sim s/s",
            _x(f["lockstep_logging"]["x_bare_time"], "time"),
        ),
        (
            "  its cycles alone (3)",
            f"{cyc['sim_s_per_wall_s']:.1f} sim s/s",
            f"{bare['sim_s_per_wall_s']:.1f} sim s/s",
            _x(cyc["x_bare_time"], "time"),
        ),
        ("  a cycle", f"{cyc['us_per_cycle']:.1f} us", f"{bare['us_per_cycle']:.1f} us", ""),
        (
            "lockstep quickstart, no log",
            f"{f['lockstep_no_log']['sim_s_per_wall_s']:.1f} sim s/s",
            f"{bare['sim_s_per_wall_s']:.1f} sim s/s",
            _x(f["lockstep_no_log"]["x_bare_time"], "time"),
        ),
        (
            "writer alone, the quickstart's mix",
            f"{f['writer']['sim_s_per_wall_s']:.1f} sim s/s",
            f"{f['writer']['bare_sim_s_per_wall_s']:.0f} sim s/s (1)",
            _x(f["writer"]["x_bare_time"], "time"),
        ),
        (
            f"log size at {khz:g} kHz (5)",
            f"{f['log']['mb_per_minute']:.1f} MB/min",
            f"{f['log']['bare_mb_per_minute']:.2f} MB/min (1)",
            _x(f["log"]["x_bare_size"], "size"),
        ),
        (
            "replay --json of that log",
            f"{f['replay']['sim_s_per_wall_s']:.1f} sim s/s",
            f"{f['replay']['bare_sim_s_per_wall_s']:.0f} sim s/s (2)",
            _x(f["replay"]["x_bare_time"], "time"),
        ),
    ]
    widths = [max(len(r[i]) for r in rows) for i in range(4)]

    def line(r: tuple[str, ...]) -> str:
        return f"{r[0]:<{widths[0]}}  {r[1]:>{widths[1]}}  {r[2]:>{widths[2]}}  {r[3]}".rstrip()

    p = f["parts_us_per_cycle"]
    out = [
        f"ehs-bench benchmark: {e['name']} (rig {e['rig']}, {e['controller']}, "
        f"{e['rate_hz']:g} Hz), {f['simulated_s']:g} s simulated a run, best of {f['repeat']}",
        "bare loop: the same plant, controller, gains and reference in a plain loop, the true "
        "state as measurement; no bus, twins, supervisor or log",
        "",
        *map(line, rows),
        "(1) the bare loop's trajectory (t, x1..x5, u, xd as float64) saved as one .npy file",
        "(2) that .npy read back and its rms and max tracking error computed",
        f"(3) without the run's start and end (bring-up by SDO, pre-flight, the log closed): "
        f"{cyc['start_and_end_ms']:.0f} ms",
        "(4) the run's wall time as `run` reports it (wall_s); no log: the same loop without a "
        "recorder (nor bring-up)",
        f"(5) {f['log']['bytes_per_cycle']:.0f} bytes a cycle on disk, compressed and indexed; "
        f"before compression a /bench/cycle message is {f['log']['cycle_message_bytes']} bytes, "
        f"a frame {f['log']['frame_bytes']} bytes in its cycle's /can/frames message",
        "",
        f"no-log cycle by part (with timers: {p['with_timers']:.1f} us a cycle; "
        f"bare loop: {bare['us_per_cycle']:.1f} us)",
    ]
    bare_x = f["parts_x_bare_cycle"]
    for key, what in PARTS:
        if key == "plant":  # name the scheme
            what = f"{what}: {e['plant_integrator']} x{e['plant_steps_per_cycle']}"
        out.append(f"  {what:46s} {p[key]:7.1f} us  {bare_x[key]:6.2f}x the bare cycle")
    return "\n".join(out)

"""`ehs-bench benchmark`: every figure printed (positive, finite, with its ratio to the bare
loop), and the bare loop is a real closed loop of the quickstart's plant and controller (it
tracks the reference, and its trajectory is the bench's true one up to what the sensors add).
No figure is compared with a wall-clock bound: only the bare loop against the full one, which
does all the bare loop does and much more."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from ehs_bench import cli
from ehs_bench.bench import execute
from ehs_bench.benchmark import BARE_COLUMNS, PARTS, bare_loop, quickstart_plan
from ehs_bench.logread import read_log

DURATION = "0.2"  # s a run: 200 cycles at 1 kHz
ROWS = (
    "lockstep quickstart, logging on",
    "its cycles alone",
    "lockstep quickstart, no log",
    "writer alone, the quickstart's mix",
    "log size at 1 kHz",
    "replay --json of that log",
)


def _numbers(tree: Any) -> list[float]:
    if isinstance(tree, dict):
        return [v for value in tree.values() for v in _numbers(value)]
    return [float(tree)] if isinstance(tree, (int, float)) and not isinstance(tree, bool) else []


def test_json_has_every_figure_positive_and_finite(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["benchmark", "--duration", DURATION, "--repeat", "1", "--json"]) == 0
    out, err = capsys.readouterr()
    assert err == ""  # --json: no progress lines
    f = json.loads(out)
    assert f["cycles"] == 200 and f["simulated_s"] == pytest.approx(0.2)
    assert f["experiment"] == {
        "name": "quickstart",
        "rig": "sim_rig_a",
        "controller": "pi_ff",
        "rate_hz": 1000.0,
        "plant_integrator": "etdrk4",  # sim_rig_a.yaml
        "plant_steps_per_cycle": 2,  # its max_step_s 5e-4 at 1 kHz
    }
    for key in ("lockstep_logging", "lockstep_logging_cycles", "lockstep_no_log"):
        assert set(f[key]) >= {"sim_s_per_wall_s", "us_per_cycle", "x_bare_time"}
    for key in ("writer", "replay"):
        assert set(f[key]) == {"sim_s_per_wall_s", "bare_sim_s_per_wall_s", "x_bare_time"}
    assert set(f["log"]) == {
        "mb_per_minute",
        "bare_mb_per_minute",
        "x_bare_size",
        "bytes_per_cycle",
        "cycle_message_bytes",
        "frame_bytes",
    }
    # a CDR frame entry: f64 timestamp, u32 id, u8 dlc, 4 bools, 8 data bytes, padded to 8
    assert f["log"]["frame_bytes"] == 32
    parts = [key for key, _ in PARTS]
    assert set(f["parts_us_per_cycle"]) == {"with_timers", *parts}
    assert set(f["parts_x_bare_cycle"]) == set(parts)
    numbers = _numbers(f)
    assert len(numbers) > 40
    assert all(math.isfinite(v) and v > 0 for v in numbers), f
    # the bench does what the bare loop does and more: bus, twins, supervisor, log
    assert f["lockstep_logging"]["x_bare_time"] > 1
    assert f["bare_loop"]["sim_s_per_wall_s"] > f["lockstep_logging"]["sim_s_per_wall_s"]
    # the bare loop's file: 8 float64 columns a cycle, plus the .npy header
    bare_bytes = f["log"]["bare_mb_per_minute"] * 1e6 * f["simulated_s"] / 60
    assert 200 * 8 * 8 < bare_bytes < 200 * 8 * 8 + 1024


def test_table_prints_every_row_and_ratio(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["benchmark", "--duration", DURATION, "--repeat", "1"]) == 0
    out, err = capsys.readouterr()
    assert "round 1 of 1" in err
    lines = out.splitlines()
    assert lines[0].startswith("ehs-bench benchmark: quickstart (rig sim_rig_a, pi_ff, 1000 Hz)")
    for row in ROWS:
        line = next((x for x in lines if x.strip().startswith(row)), None)
        assert line is not None, f"no row {row!r} in\n{out}"
        what = "size" if row.startswith("log size") else "time"
        assert f"x the {what}" in line, line
    for _, what in PARTS:
        line = next((x for x in lines if x.strip().startswith(what)), None)
        assert line is not None and line.endswith("x the bare cycle"), f"no part {what!r}"


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["--repeat", "0"], "--repeat: expected a whole number of at least 1, got 0"),
        (["--duration", "0"], "--duration: expected a positive number of seconds, got 0.0"),
        (["--duration", "0.0005"], "--duration: 0.0005 s is 0.5 cycles at 1000 Hz"),
    ],
)
def test_bad_arguments_are_one_line_exit_2(
    argv: list[str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    assert cli.main(["benchmark", *argv]) == 2
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and message in err, err


def test_the_bare_loop_is_the_quickstarts_closed_loop(tmp_path: Path) -> None:
    """Not an empty loop: the bare loop integrates rig A's plant under PI+FF, tracks the 15 mm
    sine within the quickstart's 10 mm bound (test_cli's), and follows the bench's own true
    trajectory (the log's plant.x1) within the LVDT noise's half-width, 18.2 um (sim_rig_a:
    the bench's controller sees the position through that noise and 16-bit counts, the bare
    one sees the true state)."""
    plan = quickstart_plan(tmp_path)
    _, c = bare_loop(plan, 2000)
    col = {name: c[:, i] for i, name in enumerate(BARE_COLUMNS)}
    assert c.shape == (2000, len(BARE_COLUMNS))
    assert np.array_equal(col["t"], np.arange(2000) * 1e-3)
    x1, xd = col["x1"], col["xd"]
    assert np.max(np.abs(x1 - xd)) < 0.01
    assert x1.max() > 0.012 and x1.min() < -0.012  # it moved: most of the +-15 mm stroke
    assert np.max(np.abs(col["u_ma"])) > 0
    _, log = execute(plan, seed=0, duration_s=2.0)
    bench = read_log(log).cycles
    assert np.array_equal(np.asarray(bench["t"]), col["t"])
    assert np.array_equal(np.asarray(bench["reference.x"]), xd)
    assert np.max(np.abs(np.asarray(bench["plant.x1"]) - x1)) < 18.2e-6

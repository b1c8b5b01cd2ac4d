"""Every way a run can end leaves a finalised log and a DISABLED valve."""

from __future__ import annotations

import json
import math
import signal
import subprocess
import sys
import time

import pytest
from mcap.reader import make_reader

from ehs_bench import cli
from ehs_bench.controllers import pi_ff

from .conftest import LENIENT_STALE
from .logutil import decoded, summary_and_metadata


@pytest.mark.realtime
def test_sigterm_in_realtime_finalises_the_log_and_disables_the_valve(
    tmp_path, write_rig, write_experiment
):
    rig = write_rig({"bus": {"interface": "virtual"}, **LENIENT_STALE})
    exp = write_experiment(rig, {"mode": "realtime", "duration_s": 60.0})
    proc = subprocess.Popen(
        [sys.executable, "-m", "ehs_bench.cli", "run", str(exp), "--json"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + 60.0  # the run has started once its log exists
    while not list((tmp_path / "logs").glob("*.mcap")) and time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()
        time.sleep(0.05)
    time.sleep(2.0)  # cycles in (a wall-clock wait: this is a realtime test)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=60)
    assert proc.returncode == cli.EXIT_TRIPPED, err
    s = json.loads(out)
    assert s["status"] == "aborted" and "SIGTERM" in s["stop_reason"], s["trips"]
    assert 0 < s["n_cycles"] < 60000
    mcap_summary, meta = summary_and_metadata(s["log"])  # readable: summary section written
    counts = {
        mcap_summary.channels[c].topic: n
        for c, n in mcap_summary.statistics.channel_message_counts.items()
    }
    assert counts["/bench/cycle"] == s["n_cycles"]
    assert json.loads(meta["summary"]["json"])["status"] == "aborted"
    frames = decoded(s["log"], "/can/frames")
    setpoints = [f for f in frames if f["id"] == 0x201]
    assert setpoints[-1]["data"] == "01000000"  # control word DISABLED, 0 mA
    events = decoded(s["log"], "/bench/events")
    assert events[-1]["kind"] == "stop" and events[-1]["data"]["status"] == "aborted"


def test_controller_exception_mid_run_still_finalises_the_log(
    tmp_path, monkeypatch, capsys, write_experiment
):
    real_step = pi_ff.PIFF.step

    def step(self, t, meas, ref):
        if t >= 0.1:
            raise ZeroDivisionError("controller bug")
        return real_step(self, t, meas, ref)

    monkeypatch.setattr(pi_ff.PIFF, "step", step)
    exp = write_experiment(changes={"duration_s": 1.0})
    out_dir = tmp_path / "logs"
    code = cli.main(["run", str(exp), "--out", str(out_dir)])
    err = capsys.readouterr().err
    assert code == cli.EXIT_INTERNAL and "ZeroDivisionError" in err
    (log,) = out_dir.glob("*.mcap")
    with open(log, "rb") as f:
        assert make_reader(f).get_summary() is not None  # finalised, indexed
    cycles = decoded(log, "/bench/cycle")
    assert len(cycles) == 100  # cycles 0..99 ran; cycle 100 raised
    frames = decoded(log, "/can/frames")
    assert [f for f in frames if f["id"] == 0x201][-1]["data"] == "01000000"
    stop = decoded(log, "/bench/events")[-1]
    assert stop["message"] == "run ended: error" and "controller bug" in stop["data"]["error"]


def test_nan_request_trips_in_the_same_cycle_and_never_reaches_the_valve(
    tmp_path, monkeypatch, capsys, write_experiment
):
    def step(self, t, meas, ref):
        from ehs_bench.controllers import Command

        if t < 0.02:
            return Command(0.5, (0.0,) * len(self.internal_names))
        return Command(float("nan"), (0.0,) * len(self.internal_names))

    monkeypatch.setattr(pi_ff.PIFF, "step", step)
    exp = write_experiment(changes={"duration_s": 0.1})
    code = cli.main(["run", str(exp), "--out", str(tmp_path / "logs"), "--json"])
    assert code == cli.EXIT_TRIPPED
    s = json.loads(capsys.readouterr().out)
    (trip,) = s["trips"]
    assert trip["limit"] == "controller_output" and trip["cycle"] == 20 and trip["action"] == "stop"
    cycles = decoded(s["log"], "/bench/cycle")
    assert len(cycles) == 21  # the tripping cycle is logged, and the run ends with it
    assert math.isnan(cycles[-1]["current"]["requested_ma"])  # NaN is logged as it is
    assert cycles[-1]["current"]["applied_ma"] == 0.0
    frames = decoded(s["log"], "/can/frames")
    setpoints = [f for f in frames if f["id"] == 0x201]
    assert setpoints[0]["data"] == "03000000"  # pre-flight arms the valve: HOLD, 0 mA
    assert setpoints[21]["data"] == "01000000"  # cycle 20's own setpoint: DISABLED, 0 mA


def test_a_stop_file_ramps_down_and_aborts(tmp_path, capsys, write_experiment):
    """Lockstep: the file exists from the start; the runner looks every 50 cycles, so the
    first look (after cycle 49) stops the run and the 50 ms ramp follows."""
    stop = tmp_path / "STOP"
    stop.write_text("")
    exp = write_experiment(changes={"duration_s": 1.0})
    code = cli.main(
        ["run", str(exp), "--stop-file", str(stop), "--json", "--out", str(tmp_path / "logs")]
    )
    assert code == cli.EXIT_TRIPPED
    s = json.loads(capsys.readouterr().out)
    assert s["status"] == "aborted" and str(stop) in s["stop_reason"]
    setpoints = [f for f in decoded(s["log"], "/can/frames") if f["id"] == 0x201]
    # the ramp: 50 ms at 1 kHz, then HOLD, then DISABLED
    assert s["n_cycles"] == 50 + 50
    assert setpoints[-2]["data"] == "03000000" and setpoints[-1]["data"] == "01000000"
    currents = [
        int.from_bytes(bytes.fromhex(f["data"])[2:4], "little", signed=True)
        for f in setpoints[-51:-1]  # cycles 50..99: the ramp, ending in HOLD
    ]
    assert all(abs(b) <= abs(a) for a, b in zip(currents, currents[1:], strict=False))
    assert currents[0] != 0 and currents[-1] == 0

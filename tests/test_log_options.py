"""The log's options for long runs: log.frames (all, none, around_trips) and log.cycle_every."""

from __future__ import annotations

import json

import pytest

from ehs_bench import cli
from ehs_bench.config import load_experiment
from ehs_bench.core.loading import ConfigError

from .logutil import decoded, messages


def _run(capsys, exp) -> tuple[int, dict]:
    code = cli.main(["run", str(exp), "--json"])
    return code, json.loads(capsys.readouterr().out)


def test_frames_none_logs_no_frame_and_every_cycle(capsys, write_experiment):
    exp = write_experiment(changes={"duration_s": 0.5, "log": {"frames": "none"}})
    code, s = _run(capsys, exp)
    assert code == cli.EXIT_OK and s["n_cycles"] == 500
    assert messages(s["log"], "/can/frames") == []
    assert len(decoded(s["log"], "/bench/cycle")) == 500


def test_frames_true_and_false_still_mean_all_and_none(write_experiment):
    for value, mode in ((True, "all"), (False, "none")):
        exp, _ = load_experiment(write_experiment(changes={"log": {"frames": value}}))
        assert exp.log.frames == mode


def test_a_wrong_frames_mode_is_one_line_naming_the_key(write_experiment):
    path = write_experiment(changes={"log": {"frames": "some"}})
    with pytest.raises(ConfigError) as err:
        load_experiment(path)
    text = str(err.value)
    assert str(path) in text and "frames" in text and "around_trips" in text
    assert len(text.splitlines()) == 1


def test_cycle_every_keeps_every_nth_cycle_and_the_summary_of_all(capsys, write_experiment):
    every = write_experiment(changes={"duration_s": 1.0, "log": {"cycle_every": 10}}, name="e")
    full = write_experiment(changes={"duration_s": 1.0}, name="f")
    code, s = _run(capsys, every)
    assert code == cli.EXIT_OK
    _, s_full = _run(capsys, full)
    kept = [*range(0, 1000, 10), 999]  # every 10th, and the run's last
    cycles = decoded(s["log"], "/bench/cycle")
    assert [c["cycle"] for c in cycles] == kept
    assert [c["cycle"] for c in decoded(s["log"], "/bench/timing")] == kept
    # the run's own summary is of every cycle, as without decimation (same seed, same run)
    assert s["metrics"] == s_full["metrics"] and s["n_cycles"] == 1000
    # the kept cycles are the full run's, bit for bit; the frames all there
    whole = messages(s_full["log"], "/bench/cycle")
    assert messages(s["log"], "/bench/cycle") == [whole[i] for i in kept]
    assert messages(s["log"], "/can/frames") == messages(s_full["log"], "/can/frames")
    # replay says what it computed its figures from, and does not call the log inconsistent
    assert cli.main(["replay", s["log"], "--json"]) == cli.EXIT_OK
    r = json.loads(capsys.readouterr().out)
    assert r["n_cycles"] == 1000 and r["cycles_logged"] == 101 and r["cycle_every"] == 10
    assert r["logged_summary_agrees"] is None
    assert r["metrics"]["rms_error_m"] == pytest.approx(s["metrics"]["rms_error_m"], rel=0.1)


def test_cycle_every_keeps_the_cycle_of_a_trip(capsys, write_experiment):
    exp = write_experiment(
        changes={
            "duration_s": 3.0,
            "log": {"cycle_every": 10},
            "faults": [{"kind": "sensor_dropout", "at_s": 2.0, "sensor": "lvdt"}],
        }
    )
    code, s = _run(capsys, exp)
    assert code == cli.EXIT_TRIPPED
    (trip,) = s["trips"]
    numbers = [c["cycle"] for c in decoded(s["log"], "/bench/cycle")]
    assert trip["cycle"] in numbers and numbers[-1] == s["n_cycles"] - 1
    assert trip["cycle"] % 10 != 0  # kept for the trip, not by its number


def test_around_trips_keeps_the_window_before_a_trip_and_after_it(capsys, write_experiment):
    """An LVDT dropout at 2.0 s trips the run (stale LVDT) three cycles later; with a 0.5 s
    window the log keeps the frames from about 1.5 s on (the ring holds whole batches of 100
    cycles, so up to 0.1 s more) to the end, and every cycle."""
    exp = write_experiment(
        changes={
            "duration_s": 3.0,
            "log": {"frames": "around_trips", "frames_window_s": 0.5},
            "faults": [{"kind": "sensor_dropout", "at_s": 2.0, "sensor": "lvdt"}],
        }
    )
    code, s = _run(capsys, exp)
    assert code == cli.EXIT_TRIPPED, s
    (trip,) = s["trips"]
    t_trip = trip["t"]
    frames = decoded(s["log"], "/can/frames")
    stamps = [f["timestamp"] for f in frames]
    assert t_trip - 0.5 - 0.1 - 1e-9 <= min(stamps) <= t_trip - 0.5 + 1e-9
    assert max(stamps) >= t_trip
    assert frames[-1]["id"] == 0x201 and frames[-1]["data"][:4] == "0100"  # DISABLED at the end
    # no frame of the quiet first 1.4 s, all of the cycles
    assert not [t for t in stamps if t < 1.4]
    assert len(decoded(s["log"], "/bench/cycle")) == s["n_cycles"]


def test_around_trips_without_a_trip_logs_no_frame(capsys, write_experiment):
    exp = write_experiment(changes={"duration_s": 0.5, "log": {"frames": "around_trips"}})
    code, s = _run(capsys, exp)
    assert code == cli.EXIT_OK
    assert messages(s["log"], "/can/frames") == []

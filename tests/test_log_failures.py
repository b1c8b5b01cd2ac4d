"""A log that cannot be written stops the run (issue 9 item 6), and log names are picked
atomically (item 8)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader

from ehs_bench import cli, recorder
from ehs_bench.bench import log_path
from ehs_bench.config import load_experiment, load_rig
from ehs_bench.logread import read_log
from ehs_bench.plan import plan_run
from ehs_bench.recorder import TOPIC_CYCLE, CycleLayout, Recorder

from .conftest import LENIENT_STALE, QUICKSTART, ROOT
from .logutil import decoded

# bytes: the quickstart's first chunk (1 MiB raw, ~1640 cycles of CDR) fits, what follows it
# does not. That chunk compresses to ~325 kB (the measured compute_us/lateness_us differ run to
# run), its message index is ~70 kB, after a 4.7 kB header; the second ends near 810 kB
LIMIT = 550_000


def _run_out_of_space(capsys, monkeypatch, exp: Path, out: Path) -> tuple[int, dict, str]:
    monkeypatch.setattr(recorder, "LOG_BYTES_LIMIT", LIMIT)
    code = cli.main(["run", str(exp), "--json", "--out", str(out)])
    captured = capsys.readouterr()
    return code, json.loads(captured.out), captured.err


def _check_stopped_for_the_log(code: int, s: dict, err: str, out: Path) -> None:
    (log,) = out.glob("*.mcap")
    assert code == cli.EXIT_TRIPPED
    assert s["status"] == "aborted" and s["log"] == str(log)
    reason = f"log: cannot write {log}: No space left on device"
    assert s["stop_reason"] == reason and s["log_error"] == reason
    assert err.splitlines() == [f"ehs-bench: error: {reason} (what was written is kept readable)"]
    # the data ends within the "disk"; the closing records (log_error metadata, data end,
    # footer, magic: 120 bytes and the reason) go where the cut-off partial record was freed
    assert log.stat().st_size <= LIMIT + 120 + len(reason)
    # what was written reads back with a plain replay: whole chunks, cycles from 0, and the
    # reason the log ends there
    replayed = read_log(log)
    n = len(replayed.cycles["cycle"])
    assert n > 0 and np.array_equal(replayed.cycles["cycle"], np.arange(n))
    assert replayed.metadata["log_error"] == {"error": reason.removeprefix("log: ")}
    assert "No space left on device" in replayed.integrity.note


def test_a_full_disk_in_lockstep_ramps_down_and_aborts(
    tmp_path, monkeypatch, capsys, write_experiment
):
    exp = write_experiment(changes={"duration_s": 30.0})
    out = tmp_path / "logs"
    code, s, err = _run_out_of_space(capsys, monkeypatch, exp, out)
    _check_stopped_for_the_log(code, s, err, out)
    # the writer's failure is seen at a batch hand-off (100 cycles in lockstep) a few batches
    # after it happened; then the operator-stop ramp (50 ms) runs: far short of 30 s
    assert 100 < s["n_cycles"] < 10_000
    assert s["n_cycles"] % 100 == 50  # a hand-off, then the 50-cycle ramp


@pytest.mark.realtime
def test_a_full_disk_in_realtime_ramps_down_and_aborts(
    tmp_path, monkeypatch, capsys, write_rig, write_experiment
):
    rig = write_rig({"bus": {"interface": "virtual"}, **LENIENT_STALE})
    # 64 KiB chunks: realtime data compresses less, and a 1 MiB chunk would not fit at all
    exp = write_experiment(rig, {"mode": "realtime", "duration_s": 8.0, "log": {"chunk_kib": 64}})
    out = tmp_path / "logs"
    t0 = time.monotonic()
    code, s, err = _run_out_of_space(capsys, monkeypatch, exp, out)
    _check_stopped_for_the_log(code, s, err, out)
    assert s["n_cycles"] < 8000 and time.monotonic() - t0 < 8.0


def test_a_writer_that_dies_stops_the_run_and_never_blocks_the_loop(tmp_path):
    """The writer killed mid-run: the next hand-off says so once, nothing more is sent, and
    close() does not raise (the failure is the run's `log_error`)."""
    stops: list[str] = []
    rec = Recorder(tmp_path / "x.mcap", CycleLayout(()), {}, on_failure=stops.append)
    rec._proc.kill()
    rec._proc.join(5)
    for i in range(20_000):  # far more than the pipe holds: a blocking send would hang here
        rec.cycle(i, (0.0, i))
        rec.timing(i, (0.0, i, 1.0, 0.0, 0, 0))
    rec.close()
    assert len(stops) == 1 and stops[0].startswith("log: the writer of") and "exited" in stops[0]
    assert rec.failed == stops[0]


def test_a_stuck_writer_is_given_up_on(tmp_path, monkeypatch):
    monkeypatch.setattr(recorder, "STUCK_WRITER_S", 0.5)
    stops: list[str] = []
    rec = Recorder(tmp_path / "x.mcap", CycleLayout(()), {}, on_failure=stops.append)
    os.kill(rec._proc.pid, 19)  # SIGSTOP: alive, reading nothing
    try:
        t0 = time.monotonic()
        for i in range(50_000):
            rec.cycle(i, (0.0, i))
            rec.timing(i, (0.0, i, 1.0, 0.0, 0, 0))
        assert time.monotonic() - t0 < 10
        assert stops == [f"log: the writer of {rec.path} took nothing for 0.5 s"]
    finally:
        os.kill(rec._proc.pid, 18)  # SIGCONT
        rec.close()


def test_log_names_are_created_exclusively(tmp_path, monkeypatch):
    """Many runs of one plan, seed and second pick distinct files, each created empty."""
    exp, rig_path = load_experiment(QUICKSTART)
    plan = plan_run(exp, QUICKSTART, load_rig(rig_path), out_dir=tmp_path)
    monkeypatch.setattr(time, "strftime", lambda fmt: "20260101-000000")
    picked: list[Path] = []
    barrier = threading.Barrier(8)

    def pick() -> None:
        barrier.wait()
        for _ in range(5):
            picked.append(log_path(plan, 0))

    threads = [threading.Thread(target=pick) for _ in range(8)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(set(picked)) == 40 and all(p.exists() for p in picked)
    assert tmp_path / "quickstart-pi_ff-20260101-000000-s0.mcap" in picked
    assert tmp_path / "quickstart-pi_ff-20260101-000000-s0-39.mcap" in picked


@pytest.mark.slow  # four CLI processes; the naming itself: test_log_names_are_created_exclusively
def test_two_runs_started_together_both_log(tmp_path):
    out = tmp_path / "logs"
    args = [sys.executable, "-m", "ehs_bench.cli", "run", str(QUICKSTART), "--duration", "0.5"]
    args += ["--seed", "3", "--out", str(out), "--json"]
    env = os.environ | {"PYTHONPATH": str(ROOT)}
    for _ in range(2):
        procs = [
            subprocess.Popen(args, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
            for _ in range(2)
        ]
        results = [p.communicate(timeout=120) for p in procs]
        for p, (_, err) in zip(procs, results, strict=True):
            assert p.returncode == cli.EXIT_OK, err
        logs = {json.loads(o)["log"] for o, _ in results}
        assert len(logs) == 2
        for log in logs:
            assert len(decoded(Path(log), "/bench/cycle")) == 500


def test_a_direct_recorder_refuses_a_file_that_is_not_empty(tmp_path):
    path = tmp_path / "old.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(recorder.RecorderError, match="exists"):
        Recorder(path, CycleLayout(()), {})
    assert path.read_bytes() == b"precious"


def test_a_disk_full_before_the_run_starts_is_one_line_and_runs_nothing(
    tmp_path, monkeypatch, capsys, write_experiment
):
    monkeypatch.setattr(recorder, "LOG_BYTES_LIMIT", 200)  # the header fits, the config not
    out = tmp_path / "logs"
    code = cli.main(["run", str(write_experiment()), "--json", "--out", str(out)])
    captured = capsys.readouterr()
    assert code == cli.EXIT_CONFIG and captured.out == ""
    (line,) = captured.err.splitlines()
    assert "log writer did not start: cannot write" in line and "No space left on device" in line
    assert list(out.iterdir()) == []


def test_realtime_hand_offs_never_wait_on_a_stalled_writer_and_lose_nothing(tmp_path):
    """Realtime: with the writer stopped (SIGSTOP: alive, reading nothing) the batches that no
    longer fit in the pipe queue in memory and every hand-off returns at once; once the writer
    runs again they all reach the file, in order."""
    n = 30_000  # far more than the pipe holds: a waiting hand-off would block here
    rec = Recorder(tmp_path / "x.mcap", CycleLayout(()), {}, flush_every=10, wait_for_writer=False)
    os.kill(rec._proc.pid, 19)  # SIGSTOP
    try:
        for i in range(n):
            rec.cycle(i, (i * 1e-3, i))
            rec.timing(i, (i * 1e-3, i, 1.0, 0.0, 0, 0))
        assert rec._out, "nothing queued: the pipe held it all (raise n)"
        assert not rec.failed
    finally:
        os.kill(rec._proc.pid, 18)  # SIGCONT
    rec.close()
    assert not rec.failed
    with open(rec.path, "rb") as f:
        cycles = [
            m.log_time for _, c, m in make_reader(f).iter_messages() if c.topic == TOPIC_CYCLE
        ]
    assert cycles == list(range(n))


def test_a_realtime_writer_stalled_past_the_limit_stops_the_run(tmp_path, monkeypatch):
    monkeypatch.setattr(recorder, "STUCK_WRITER_S", 0.3)
    stops: list[str] = []
    rec = Recorder(
        tmp_path / "x.mcap",
        CycleLayout(()),
        {},
        flush_every=10,
        on_failure=stops.append,
        wait_for_writer=False,
    )
    os.kill(rec._proc.pid, 19)
    try:
        i = 0
        deadline = time.monotonic() + 30
        while not stops and time.monotonic() < deadline:  # hand-offs go on: none waits
            rec.cycle(i, (0.0, i))
            rec.timing(i, (0.0, i, 1.0, 0.0, 0, 0))
            i += 1
        assert stops == [f"log: the writer of {rec.path} took nothing for 0.3 s"]
    finally:
        os.kill(rec._proc.pid, 18)
        rec.close()

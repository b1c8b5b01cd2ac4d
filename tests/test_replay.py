"""Replay and analysis: a run's summary recomputed from its log alone, figures, comparisons,
damaged logs (a killed run's, a truncated or corrupted file)."""

from __future__ import annotations

import json
import os
import signal
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.stream_reader import StreamReader

from ehs_bench import cli, replay
from ehs_bench.logread import MAGIC, LogError, read_log

from .conftest import LENIENT_STALE, QUICKSTART, ROOT
from .logutil import decoded

PNG = b"\x89PNG\r\n\x1a\n"
SAME = ("status", "controller", "rig", "mode", "rate_hz", "n_cycles", "duration_s")


def _main(capsys, *args: str) -> tuple[int, str, str]:
    code = cli.main([*map(str, args)])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def runs(tmp_path_factory) -> dict[str, tuple[dict, Path]]:
    """`run --json` and its log: the quickstart (3 s: more than one chunk) and the quickstart
    with an LVDT dropout at 0.5 s, which trips (stale LVDT, stop)."""
    out = tmp_path_factory.mktemp("runs")
    made = {}
    for name, extra in (("quickstart", []), ("tripped", ["--inject", "lvdt_dropout@0.5"])):
        duration = "1" if extra else "3"
        args = ["run", str(QUICKSTART), "--duration", duration, "--json", "--out", str(out / name)]
        proc = subprocess.run(
            [sys.executable, "-m", "ehs_bench.cli", *args, *extra],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=120,
        )
        assert proc.returncode == (cli.EXIT_TRIPPED if extra else cli.EXIT_OK), proc.stderr
        s = json.loads(proc.stdout)
        made[name] = (s, Path(s["log"]))
    return made


@pytest.mark.parametrize("name", ["quickstart", "tripped"])
def test_replay_json_equals_what_the_run_printed(runs, name, capsys):
    run_s, log = runs[name]
    code, out, err = _main(capsys, "replay", log, "--json")
    assert code == cli.EXIT_OK, err
    s = json.loads(out)
    for group in ("metrics", "metrics_true"):
        assert s[group] == pytest.approx(run_s[group], rel=1e-12), group
    assert s["timing"]["overruns"] == run_s["timing"]["overruns"]
    assert s["timing"]["skipped_cycles"] == run_s["timing"]["skipped_cycles"]
    assert s["timing"]["compute_us"] == pytest.approx(run_s["timing"]["compute_us"], rel=1e-12)
    assert s["trips"] == run_s["trips"]
    assert {k: s[k] for k in SAME} == {k: run_s[k] for k in SAME}
    assert s["log_complete"] and s["logged_summary_agrees"] is True
    if name == "tripped":
        assert s["status"] == "tripped" and [t["limit"] for t in s["trips"]] == ["stale:lvdt"]
        assert s["faults"][0]["kind"] == "sensor_dropout" and s["faults"][0]["t"] == 0.5
    else:
        assert s["trips"] == [] and "faults" not in s


def test_replay_table_says_what_the_log_says_about_the_run(runs, capsys):
    run_s, log = runs["tripped"]
    code, out, _ = _main(capsys, "replay", log)
    assert code == cli.EXIT_OK
    first = out.splitlines()[0]
    assert first.startswith("pi_ff on sim_rig_a (lockstep, 1000 Hz, seed 0): tripped")
    assert f"{run_s['n_cycles']} cycles" in first
    assert f"{run_s['metrics']['rms_error_m'] * 1e3:.4f}" in out
    assert "STOP at cycle 502 (t = 0.502 s): lvdt: no valid frame for 3 cycles" in out
    assert "fault: t = 0.5 s" in out and "logged summary agrees" in out


def test_read_log_arrays_match_the_mcap_reader_and_select_by_time(runs):
    _, path = runs["quickstart"]
    log = read_log(path)
    cycles = decoded(path, "/bench/cycle")
    assert len(log.cycles["t"]) == len(cycles) == 3000
    for name, arr in log.cycles.items():
        group, _, key = name.partition(".")
        want = np.array([c[group][key] if key else c[group] for c in cycles], dtype=arr.dtype)
        assert np.array_equal(arr, want, equal_nan=arr.dtype == np.float64), name
    assert log.cycles["cycle"].dtype == np.int64 and log.cycles["stale.lvdt"].dtype == bool
    assert log.timing["compute_us"].dtype == np.float64 and len(log.timing["t"]) == 3000
    assert log.integrity.complete and log.integrity.note == ""
    assert log.experiment["controller"]["name"] == "pi_ff" and "simulation" in log.rig
    part = read_log(path, (0.25, 0.5), signals=["plant"])
    t = log.cycles["t"]
    inside = (t >= 0.25) & (t <= 0.5)
    assert np.array_equal(part.cycles["t"], t[inside]) and 250 <= inside.sum() <= 251
    assert np.array_equal(part.cycles["plant.x1"], log.cycles["plant.x1"][inside])
    assert np.array_equal(part.timing["compute_us"], log.timing["compute_us"][inside])
    assert set(part.cycles) == {"t"} | {k for k in log.cycles if k.startswith("plant.")}
    assert len(part.events) == len(log.events)  # events: all of them, whatever the range


def test_plot_and_report_write_pngs_with_a_panel_per_quantity(runs, tmp_path, capsys):
    _, path = runs["tripped"]
    out = tmp_path / "fig" / "run.png"
    code, text, err = _main(
        capsys, "replay", path, "--json", "--plot", out, "--report", tmp_path / "rep"
    )
    assert code == cli.EXIT_OK, err
    s = json.loads(text)
    assert s["figures"][0] == str(out) and out.read_bytes()[:8] == PNG
    assert out.stat().st_size > 20_000
    names = ["position", "error", "current", "pressure"]  # pi_ff estimates nothing
    assert [Path(f).stem for f in s["figures"][1:]] == names
    for f in s["figures"]:
        assert Path(f).read_bytes()[:8] == PNG
    fig = replay.plot(read_log(path), tmp_path / "again.png")
    assert len(fig.axes) == 4
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert all("[" in lbl and "]" in lbl for lbl in labels), labels  # units on every axis
    assert fig.axes[-1].get_xlabel() == "t [s]"
    legend = [t.get_text() for t in fig.axes[1].get_legend().get_texts()]
    assert "trip" in legend and "fault start" in legend
    assert any("tracking_error_max_m" in t for t in legend)  # rig A's +-10 mm band


def test_observer_estimates_are_drawn_against_the_plant(tmp_path, capsys):
    exp = ROOT / "configs" / "cases" / "ch4" / "case2.yaml"
    code, out, err = _main(
        capsys,
        "run",
        exp,
        "--controller",
        "flatness_dob",
        "--duration",
        "0.2",
        "--json",
        "--out",
        tmp_path,
    )
    assert code == cli.EXIT_OK, err
    log = read_log(json.loads(out)["log"])
    assert replay.panels(log)[4:] == ["x2_hat", "d_hat"]
    fig = replay.plot(log, tmp_path / "obs.png")
    assert len(fig.axes) == 6
    assert fig.axes[5].get_ylabel() == "load force [N]"
    assert {t.get_text() for t in fig.axes[5].get_legend().get_texts()} >= {
        "d_hat (controller)",
        "load force FL (plant)",
    }


def test_compare_gives_one_entry_per_log_and_overlays_the_errors(runs, tmp_path, capsys):
    logs = [runs["quickstart"][1], runs["tripped"][1], runs["quickstart"][1]]
    out = tmp_path / "cmp.png"
    code, text, err = _main(capsys, "compare", *logs, "--json", "--plot", out)
    assert code == cli.EXIT_OK, err
    c = json.loads(text)
    assert len(c["runs"]) == 3 and [r["log"] for r in c["runs"]] == list(map(str, logs))
    assert c["runs"][1]["metrics"] == pytest.approx(runs["tripped"][0]["metrics"], rel=1e-12)
    assert out.read_bytes()[:8] == PNG
    code, text, _ = _main(capsys, "compare", *logs[:2])
    assert code == cli.EXIT_OK
    assert "1: pi_ff" in text and "2: pi_ff" in text and "tripped" in text
    code, _, err = _main(capsys, "compare", logs[0])
    assert code == cli.EXIT_CONFIG and "two or more" in err


# -- damaged logs --------------------------------------------------------------------------
def _records(data: bytes):
    """(opcode, position, length) of each top-level MCAP record."""
    pos = len(MAGIC)
    while pos + 9 <= len(data):
        op, length = struct.unpack_from("<BQ", data, pos)
        yield op, pos, length
        pos += 9 + length


def test_truncated_garbage_and_corrupted_files_give_one_line_and_exit_2(runs, tmp_path, capsys):
    _, path = runs["quickstart"]
    data = path.read_bytes()
    cut = tmp_path / "cut.mcap"
    chunks = [pos for op, pos, _ in _records(data) if op == 6]
    assert len(chunks) >= 2
    cut.write_bytes(data[: chunks[1] + 1000])  # inside the second chunk: the first is whole
    garbage = tmp_path / "garbage.mcap"
    garbage.write_bytes(os.urandom(50_000))
    # zero bytes inside the first chunk's compressed data (past its header)
    first_chunk = next(pos for op, pos, _ in _records(data) if op == 6)
    bad = bytearray(data)
    bad[first_chunk + 1000 : first_chunk + 1064] = bytes(64)
    corrupted = tmp_path / "corrupted.mcap"
    corrupted.write_bytes(bytes(bad))
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    cases = {
        cut: "truncated",
        garbage: "not an MCAP log",
        corrupted: "chunk at byte",
        empty: "not an MCAP log",
        tmp_path / "missing.mcap": "cannot open",
    }
    for f, what in cases.items():
        code, out, err = _main(capsys, "replay", f, "--json")
        assert code == cli.EXIT_CONFIG, (f, err)
        assert out == "" and len(err.splitlines()) == 1 and str(f) in err and what in err, err
    # the same from a real process: no traceback, one line
    proc = subprocess.run(
        [sys.executable, "-m", "ehs_bench.cli", "replay", str(cut)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=60,
    )
    assert proc.returncode == cli.EXIT_CONFIG and proc.stdout == ""
    assert len(proc.stderr.splitlines()) == 1 and "Traceback" not in proc.stderr
    assert "--salvage" in proc.stderr  # it says how to read the complete chunks before the cut
    # --salvage reads the complete chunks before the cut, and says so
    code, out, _ = _main(capsys, "replay", cut, "--json", "--salvage")
    assert code == cli.EXIT_OK
    s = json.loads(out)
    assert not s["log_complete"] and 0 < s["recovered"]["cycles"] < 3000  # of 3000
    assert "truncated" in s["recovered"]["note"] and s["status"] == "unfinished"
    with pytest.raises(LogError):
        read_log(corrupted)


_DRIVER = """
    import sys
    from pathlib import Path

    if __name__ == "__main__":  # the log writer process re-imports this script
        from ehs_bench import recorder
        from ehs_bench.bench import execute
        from ehs_bench.plan import plan_run
        from ehs_bench.config import load_experiment, load_rig

        exp_path, progress = Path(sys.argv[1]), Path(sys.argv[2])
        shipped = [0]
        flush = recorder.Recorder.flush

        def counting_flush(self):  # how many cycles have gone to the writer process
            n = len(self._timings)
            flush(self)
            shipped[0] += n
            if n and shipped[0] % 100 < n:
                progress.write_text(str(shipped[0]))

        recorder.Recorder.flush = counting_flush
        exp, rig_path = load_experiment(exp_path)
        plan = plan_run(exp, exp_path, load_rig(rig_path))
        execute(plan, seed=0, duration_s=exp.duration_s)
"""


def _killed_run(tmp_path, write_rig, write_experiment, group: bool) -> tuple[Path, int]:
    """A realtime run killed with SIGKILL once 2000 cycles have gone to the writer: the whole
    process group (bench and writer), or the bench process only. Returns the log and the
    number of cycles shipped to the writer before the kill (at least)."""
    rig = write_rig({"bus": {"interface": "virtual"}, **LENIENT_STALE})
    exp = write_experiment(rig, {"mode": "realtime", "duration_s": 30.0, "log": {"chunk_kib": 64}})
    driver = tmp_path / "driver.py"
    driver.write_text(textwrap.dedent(_DRIVER))
    progress = tmp_path / "shipped"
    env = os.environ | {"PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, str(driver), str(exp), str(progress)],
        env=env,
        cwd=tmp_path,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        start_new_session=True,  # its own process group: the bench and its log writer
    )
    try:
        deadline = time.monotonic() + 60
        shipped = 0
        while shipped < 2000:
            assert proc.poll() is None, proc.stderr.read().decode()
            assert time.monotonic() < deadline, "the run did not get going"
            time.sleep(0.01)
            text = progress.read_text() if progress.exists() else ""
            shipped = int(text) if text else 0
        if group:
            os.killpg(proc.pid, signal.SIGKILL)
        else:
            proc.send_signal(signal.SIGKILL)
        proc.wait(10)
        logs = list((tmp_path / "logs").glob("*.mcap"))
        assert len(logs) == 1
        if not group:  # the writer sees the pipe close and finalises the file
            deadline = time.monotonic() + 30
            while logs[0].read_bytes()[-8:] != MAGIC:
                assert time.monotonic() < deadline, "the writer did not finalise the log"
                time.sleep(0.05)
    finally:
        try:
            os.killpg(proc.pid, signal.SIGKILL)  # whatever is left of that group
        except ProcessLookupError:
            pass
        proc.stderr.close()
    return logs[0], shipped


def _stream_reader_cycles(path: Path) -> int:
    """Cycle messages mcap's own stream reader gets out of a file without a summary."""
    n = 0
    topics: dict[int, str] = {}
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f).records:
                if type(record).__name__ == "Channel":
                    topics[record.id] = record.topic
                elif type(record).__name__ == "Message":
                    n += topics.get(record.channel_id) == "/bench/cycle"
        except Exception:  # noqa: BLE001 - it stops at the unfinished chunk
            pass
    return n


@pytest.mark.realtime  # a realtime run, killed
def test_whole_bench_killed_replay_recovers_the_complete_chunks(
    tmp_path, write_rig, write_experiment, capsys
):
    path, shipped = _killed_run(tmp_path, write_rig, write_experiment, group=True)
    code, out, err = _main(capsys, "replay", path, "--json")
    assert code == cli.EXIT_OK, err
    s = json.loads(out)
    rec = s["recovered"]
    assert not s["log_complete"] and not rec["summary_section"] and s["status"] == "unfinished"
    n = rec["cycles"]
    log = read_log(path)
    assert np.array_equal(log.cycles["cycle"], np.arange(n))  # contiguous from cycle 0
    timed = len(log.timing["cycle"])  # a chunk may end between a batch's cycles and timings
    assert np.array_equal(log.timing["cycle"], np.arange(timed)) and n - 10 <= timed <= n
    assert n == _stream_reader_cycles(path)  # every complete chunk, as mcap's reader sees them
    # all but the writer's open chunk (64 KiB: some 25 cycles) and a batch or two in the pipe
    assert shipped - 100 <= n, (shipped, n)
    code, out, _ = _main(capsys, "replay", path)
    assert f"recovered {n} cycles" in out and "summary section was missing" in out


@pytest.mark.realtime  # a realtime run, killed
def test_bench_process_killed_the_writer_still_finalises_the_log(
    tmp_path, write_rig, write_experiment, capsys
):
    path, shipped = _killed_run(tmp_path, write_rig, write_experiment, group=False)
    code, out, err = _main(capsys, "replay", path, "--json")
    assert code == cli.EXIT_OK, err
    s = json.loads(out)
    assert s["log_complete"] and "recovered" not in s  # summary section written
    assert s["status"] == "unfinished" and "no stop event" in s["note"]
    assert s["logged_summary_agrees"] is None  # the bench died before logging its summary
    assert s["n_cycles"] >= shipped  # every batch that reached the pipe is in the log
    log = read_log(path)
    assert np.array_equal(log.timing["cycle"], np.arange(s["n_cycles"]))
    assert s["timing"]["overruns"] == int(log.timing["overruns"][-1])


def test_cli_rerun_export_and_to_bus_on_a_quickstart_log(tmp_path, capsys):
    """The CLI wiring of the rerun and raw-traffic functions (their own tests go deeper)."""
    from ehs_bench import cli

    from .conftest import QUICKSTART

    assert (
        cli.main(["run", str(QUICKSTART), "--duration", "0.3", "--json", "--out", str(tmp_path)])
        == 0
    )
    log = json.loads(capsys.readouterr().out)["log"]
    assert cli.main(["replay", log, "--rerun", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["exact"] is True
    assert cli.main(["replay", log, "--rerun", "--set", "kp=2500", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["exact"] is False
    assert cli.main(["replay", log, "--rerun", "--set", "kq=1"]) == 2
    assert "kq" in capsys.readouterr().err
    assert cli.main(["replay", log, "--set", "kp=1"]) == 2  # --set needs --rerun
    capsys.readouterr()
    out = tmp_path / "frames.asc"
    assert cli.main(["export", log, "--format", "asc", str(out)]) == 0
    assert out.stat().st_size > 0 and "wrote" in capsys.readouterr().out
    assert (
        cli.main(["replay", log, "--to-bus", "virtual:cli-replay", "--speed", "50", "--json"]) == 0
    )
    played = json.loads(capsys.readouterr().out)
    assert played["sent"] == played["frames"] > 0


def _layout(data: bytes) -> tuple[list[tuple[int, int, int]], int]:
    """The records of a finished log up to its data-end record, and where that starts."""
    recs = []
    for op, pos, length in _records(data):
        if op == 0x0F:
            return recs, pos
        recs.append((op, pos, pos + 9 + length))
    raise AssertionError("no data-end record")


@pytest.mark.slow  # 150 cuts; test_truncated_garbage_and_corrupted_files has each kind once
def test_random_cuts_of_a_finished_log_are_told_from_an_unfinished_writer(runs, tmp_path):
    """150 seeded cuts of a finished log. Inside any record of the data section: refused as
    cut short (--salvage reads the chunks before it); exactly between two records: read, the
    note saying the writer stopped there or a cut fell there; in the data-end record or the
    summary section: every cycle read. Never 'unfinished' for a cut inside a record."""
    _, path = runs["quickstart"]
    data = path.read_bytes()
    recs, data_end = _layout(data)
    starts = {pos for _, pos, _ in recs}
    rng = np.random.default_rng(17)
    cuts = sorted(set(rng.integers(len(MAGIC), len(data), 150).tolist()))
    cuts += [pos for op, pos, _ in recs if op == 6][1:3]  # two cuts exactly at a boundary
    seen = set()
    f = tmp_path / "cut.mcap"
    for c in cuts:
        f.write_bytes(data[:c])
        if c >= data_end:
            log = read_log(f)
            seen.add("data whole")
            assert len(log.cycles["cycle"]) == 3000 and log.stop["data"]["status"] == "completed"
            assert "the data section is whole" in log.integrity.note, c
        elif c in starts:
            log = read_log(f)
            seen.add("boundary")
            assert "stopped between two records" in log.integrity.note, c
            assert "or a cut fell exactly there" in log.integrity.note
        else:
            op, pos, _ = next(r for r in recs if r[1] < c < r[2])
            seen.add(op)
            with pytest.raises(LogError, match=rf"truncated: .* at byte {pos}.* cut short"):
                read_log(f)
            salvaged = read_log(f, salvage=True)
            assert "truncated" in salvaged.integrity.note
            assert "was the run killed" not in salvaged.integrity.note
    assert {"data whole", "boundary", 6, 7} <= seen  # chunks and their message indexes


def test_a_writer_killed_while_it_closes_a_chunk_is_read_as_unfinished(tmp_path):
    """The writer closes a chunk by writing its header over the open one, the length first:
    killed between the two, the chunk has its length but still the open chunk's sizes
    (2**64 - 1). That is a writer that never finished (read back to the chunk before), not a
    cut file. Built here from a finished log: its first chunks kept, the next one's header as
    the writer leaves it in between, nothing after."""
    from ehs_bench.recorder import CycleLayout, Recorder

    layout = CycleLayout((("g", (("a", "number"), ("b", "integer"))),))
    path = tmp_path / "whole.mcap"
    rec = Recorder(path, layout, {"run": {"rate_hz": "1000.0"}}, chunk_size=4 << 10)
    for i in range(2000):
        rec.cycle(i, (i * 1e-3, i, 0.5, i))
        rec.timing(i, (i * 1e-3, i, 1.0, 0.0, 0, 0))
    rec.close()
    data = path.read_bytes()
    chunks, pos = [], len(MAGIC)
    while pos + 9 <= len(data):  # the records in file order (op, length)
        op, length = struct.unpack_from("<BQ", data, pos)
        if op == 0x06:
            chunks.append((pos, length))
        if op == 0x0F:  # data end
            break
        pos += 9 + length
    assert len(chunks) >= 3
    at, length = chunks[2]
    open_ = (1 << 64) - 1
    head = struct.pack("<BQQQQI", 0x06, length, 0, 0, open_, 0xFFFFFFFF)
    head += struct.pack("<I", 4) + b"zstd" + struct.pack("<Q", open_)
    cut = tmp_path / "closing.mcap"
    cut.write_bytes(data[:at] + head + data[at + len(head) : at + 9 + length])
    log = read_log(cut)  # never LogError
    assert log.integrity is not None and not log.integrity.complete
    assert "did not finish the file: it ends in the chunk the writer had open" in (
        log.integrity.note
    )
    assert log.integrity.chunks == 2


@pytest.mark.slow  # many kills; test_whole_bench_killed_replay covers one
def test_a_writer_killed_at_any_moment_is_read_as_unfinished_never_as_cut(tmp_path):
    """The writer process SIGKILLed at seeded random moments while batches stream in (16 KiB
    chunks, so it is often between a chunk and its message indexes): every file reads, as a
    writer that stopped in its open chunk or between two records."""
    from ehs_bench.recorder import CycleLayout, Recorder

    rng = np.random.default_rng(5)
    layout = CycleLayout((("g", (("a", "number"), ("b", "integer"))),))
    verdicts = set()
    for k in range(8):
        path = tmp_path / f"k{k}.mcap"
        rec = Recorder(path, layout, {"run": {"rate_hz": "1000.0"}}, chunk_size=16 << 10)
        deadline = time.monotonic() + float(rng.uniform(0.2, 1.0))
        i = 0
        while time.monotonic() < deadline:
            for _ in range(100):
                rec.cycle(i, (i * 1e-3, i, 0.5, i))
                rec.timing(i, (i * 1e-3, i, 1.0, 0.0, 0, 0))
                i += 1
        rec._proc.kill()
        rec._proc.join(5)
        rec.close()
        log = read_log(path)  # never LogError
        n = len(log.cycles["cycle"])
        assert np.array_equal(log.cycles["cycle"], np.arange(n))
        note = log.integrity.note
        assert "the chunk the writer had open" in note or "between two records" in note, note
        verdicts.add("open" if "had open" in note else "boundary")
    assert "open" in verdicts


def test_the_log_file_reaches_the_disk_a_whole_record_at_a_time(runs, tmp_path):
    """The writer's file object fed a finished log's bytes as a streaming MCAP writer writes
    them (a chunk's header with no length, its bytes, the header again over it, then the
    message indexes; every write cut in random pieces): after every write, the disk holds
    whole records, or ends in the open chunk. So a writer killed at any moment never leaves a
    file the reader takes for a cut copy."""
    from ehs_bench.logfile import LogFile

    _, path = runs["quickstart"]
    data = path.read_bytes()
    rng = np.random.default_rng(3)
    out = LogFile(str(tmp_path / "x.mcap"))
    ends = {len(MAGIC)} | {pos + 9 + length for _, pos, length in _records(data)}

    def write(b: bytes) -> None:
        while b:
            k = int(rng.integers(1, 5000))
            out.write(b[:k])
            b = b[k:]
            disk = bytearray(os.pread(out.fd, out.disk + 1, 0))
            assert len(disk) == out.disk
            open_chunk = out.chunk is not None and out.disk > out.chunk
            if open_chunk:  # its length is not written yet
                assert disk[out.chunk + 1 : out.chunk + 9] == b"\xff" * 8
                disk[out.chunk + 1 : out.chunk + 9] = data[out.chunk + 1 : out.chunk + 9]
            assert disk == data[: len(disk)]
            closing = out.disk >= len(data) - len(MAGIC)  # the magic after the footer
            assert out.disk in ends or open_chunk or closing, out.disk

    write(data[: len(MAGIC)])
    for op, pos, length in _records(data):
        record = data[pos : pos + 9 + length]
        if op == 6:
            write(record[:1] + struct.pack("<Q", (1 << 64) - 1) + record[9:])
            out.seek(pos)
            write(record[:9])
            out.seek(0, os.SEEK_END)
        else:
            write(record)
    write(data[len(data) - len(MAGIC) :])
    out.finish()
    assert os.pread(out.fd, len(data) + 1, 0) == data


# -- user errors, not internal ones (issue 9 item 11) -------------------------------------
@pytest.mark.parametrize(
    "args, shown",
    [
        (["run", QUICKSTART, "--out", "/proc/nope/logs"], "--out: /proc/nope/logs"),
        (["sweep", QUICKSTART, "--grid", "kp=1", "--out", "/proc/nope/s"], "--out: /proc/nope/s"),
        (["reproduce", "ch3", "--out", "/proc/nope/r"], "--out: /proc/nope/r"),
        (["replay", "LOG", "--plot", "/proc/nope/x.png"], "--plot /proc/nope/x.png: /proc/nope"),
        (["replay", "LOG", "--report", "/proc/nope/rep"], "--report: /proc/nope/rep"),
        (["compare", "LOG", "LOG", "--plot", "/proc/nope/x.png"], "--plot /proc/nope/x.png"),
    ],
)
def test_an_output_folder_that_cannot_be_made_is_one_line_naming_the_flag(
    runs, capsys, args, shown
):
    """Under /proc nothing can be made, though root passes os.access; nothing is started."""
    _, log = runs["quickstart"]
    code, out, err = _main(capsys, *[log if a == "LOG" else a for a in args])
    assert code == cli.EXIT_CONFIG and out == "", err
    assert len(err.splitlines()) == 1 and "internal error" not in err
    assert shown in err and "cannot make the folder" in err


def _foreign(path: Path, run: dict | None, topics=("/bench/cycle",), fields=None) -> Path:
    """An MCAP file written with the mcap library, not by ehs-bench."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="other")
        sid = w.register_schema(name="s", encoding="jsonschema", data=b"{}")
        chans = [w.register_channel(t, "json", sid) for t in topics]
        if run is not None:
            w.add_metadata("run", run)
        for i in range(5):
            msg = {"t": i * 1e-3, "cycle": i} | (fields or {})
            for c in chans:
                w.add_message(c, i, json.dumps(msg).encode(), i)
        w.finish()
    return path


def test_foreign_mcap_files_are_one_line_naming_the_file_and_the_field(runs, tmp_path, capsys):
    _, good = runs["quickstart"]
    ok_cycle = {"reference": {"x": 0.0}, "measurement": {"position_m": 0.0}}
    ok_cycle |= {"current": {"applied_ma": 0.0, "saturated": False}}
    cases = {
        _foreign(tmp_path / "no_rate.mcap", {"controller": "pi_ff"}): "the `run` metadata has no "
        "rate_hz",
        _foreign(tmp_path / "bad_rate.mcap", {"rate_hz": "fast"}): "rate_hz is 'fast', expected "
        "a number",
        _foreign(tmp_path / "zero_rate.mcap", {"rate_hz": "0"}): "rate_hz is 0, expected a "
        "positive rate",
        _foreign(tmp_path / "bad_seed.mcap", {"rate_hz": "1e3", "seed": "x"}, fields=ok_cycle): (
            "the `run` metadata's seed is 'x', expected a number"
        ),
        _foreign(tmp_path / "no_run.mcap", None): "no `run` metadata",
        _foreign(tmp_path / "other.mcap", None, topics=("/foo", "/bar")): "no `run` metadata",
        _foreign(tmp_path / "fields.mcap", {"rate_hz": "1000.0"}): "/bench/cycle has no "
        "reference.x, measurement.position_m, current.applied_ma, current.saturated",
    }
    for f, what in cases.items():
        for extra in ([], ["--salvage"], ["--plot", tmp_path / "p.png"], ["--json"]):
            code, out, err = _main(capsys, "replay", f, *extra)
            assert code == cli.EXIT_CONFIG and out == "", (f, extra, err)
            assert len(err.splitlines()) == 1 and f"{f}: " in err and what in err, err
        code, out, err = _main(capsys, "compare", good, f)
        assert code == cli.EXIT_CONFIG and f"{f}: " in err and what in err, err


LEGACY = ROOT / "tests" / "data" / "legacy_json_quickstart.mcap"


def test_a_json_log_from_before_cdr_still_replays_and_exports(capsys, tmp_path):
    """tests/data holds a 0.2 s quickstart log (an LVDT spike at 0.1 s) written by the bench
    before its logs were CDR (JSON with JSON Schemas, commit 863b4f6), and what that run printed
    (`run --json`, its log path and wall time left out): the encoding is told from the file, the
    replay gives what the run printed, and the old signal names read as today's."""
    run_s = json.loads((ROOT / "tests" / "data" / "legacy_json_quickstart.run.json").read_text())
    code, out, err = _main(capsys, "replay", LEGACY, "--json")
    assert code == cli.EXIT_OK, err
    s = json.loads(out)
    for group in ("metrics", "metrics_true"):
        assert s[group] == pytest.approx(run_s[group], rel=1e-12), group
    assert {k: s[k] for k in SAME} == {k: run_s[k] for k in SAME}
    assert s["log_complete"] and s["logged_summary_agrees"] is True
    log = read_log(LEGACY)
    assert len(log.cycles["t"]) == run_s["n_cycles"] == 200
    assert "plant.f_l" in log.cycles and "plant.FL" not in log.cycles  # renamed since
    assert any(e["kind"] == "fault" for e in log.events)
    out_csv = tmp_path / "frames.csv"
    code, _, err = _main(capsys, "export", LEGACY, out_csv, "--format", "csv")
    assert code == cli.EXIT_OK, err
    rows = out_csv.read_text().splitlines()
    assert len(rows) > 8 * 200  # a header and every frame: 8 a cycle and the bring-up's

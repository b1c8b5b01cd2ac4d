"""How fast a log is read back and replayed, against baselines measured in the same run.

Run: .venv/bin/python benchmarks/bench_replay.py [LOG.mcap] [--duration S] [--repeat N]

Without LOG it first makes one: the quickstart (rig A, PI+FF, 1 kHz, every frame logged) for
--duration seconds (default 600, a 10-minute log; about a minute to make). Prints, in
simulated seconds per wall second (the log's duration over the wall time):
  decompress   read and decompress every chunk, nothing parsed (the floor of any reader)
  mcap-iter    the mcap library's reader iterating /bench/cycle, /bench/timing and
               /bench/events, no JSON decoding (the baseline: any reader built on it)
  mcap+decode  the same, every message decoded by the library's decoder (mcap_ros2 for CDR,
               json.loads for a JSON log): what a user's own script on the mcap libraries does
  read_log     ehs_bench.logread.read_log, every signal decoded into arrays (the library's
               indexed reader finds the chunks)
  unfinished   read_log of the same log without its summary section, as a killed run leaves
               it (the library's stream reader walks the records)
  summary      read_log of the summary's signals + replay.summarize, in this process
  replay-cli   `ehs-bench replay LOG --json` as a command (interpreter start included)
and the log's size per minute of run. Best of N repeats (the machine is noisy).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from ehs_bench import replay  # noqa: E402
from ehs_bench.logread import read_log  # noqa: E402

EXP = ROOT / "configs" / "experiments" / "quickstart.yaml"
CLI = [sys.executable, "-m", "ehs_bench.cli"]


def cycles_and_duration(path: Path) -> tuple[int, float]:
    """From the summary section and the run metadata: no need to read the messages."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        run = next(m.metadata for m in reader.iter_metadata() if m.name == "run")
    n = sum(
        count
        for cid, count in summary.statistics.channel_message_counts.items()
        if summary.channels[cid].topic == "/bench/cycle"
    )
    return n, n / float(run["rate_hz"])


def make_log(duration: float, out: Path) -> Path:
    t0 = time.perf_counter()
    proc = subprocess.run(
        [*CLI, "run", str(EXP), "--duration", f"{duration:g}", "--json", "--out", str(out)],
        capture_output=True,
        text=True,
        cwd=ROOT,
        check=True,
    )
    print(f"made a {duration:g} s log in {time.perf_counter() - t0:.1f} s")
    return Path(json.loads(proc.stdout)["log"])


def decompress_only(path: Path) -> int:
    import zstandard
    from mcap.data_stream import ReadDataStream
    from mcap.reader import make_reader
    from mcap.records import Chunk

    dctx = zstandard.ZstdDecompressor()
    n = 0
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        for ci in summary.chunk_indexes:
            f.seek(ci.chunk_start_offset + 9)
            chunk = Chunk.read(ReadDataStream(f))
            n += len(dctx.decompress(chunk.data, max_output_size=chunk.uncompressed_size))
    return n


def mcap_iter(path: Path) -> int:
    from mcap.reader import make_reader

    topics = ["/bench/cycle", "/bench/timing", "/bench/events"]
    with open(path, "rb") as f:
        return sum(1 for _ in make_reader(f).iter_messages(topics=topics, log_time_order=False))


def mcap_decode(path: Path) -> int:
    """The mcap reader with its decoders: mcap_ros2's for CDR, json.loads for a JSON log."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    topics = ["/bench/cycle", "/bench/timing", "/bench/events"]
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        if summary is not None and all(
            c.message_encoding == "json" for c in summary.channels.values()
        ):
            its = reader.iter_messages(topics=topics, log_time_order=False)
            return sum(len(json.loads(m.data)) for _, _, m in its)
        its = reader.iter_decoded_messages(topics=topics, log_time_order=False)
        return sum(1 for _ in its)


def without_summary(path: Path, out: Path) -> Path:
    """The log up to its data-end record: its data section whole, no summary (a writer that
    stopped between two records)."""
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
        ends = [
            c.chunk_start_offset + c.chunk_length + c.message_index_length
            for c in summary.chunk_indexes
        ] + [m.offset + m.length for m in summary.metadata_indexes]
        f.seek(0)
        out.write_bytes(f.read(max(ends)))
    return out


def summary_in_process(path: Path) -> dict:
    return replay.summarize(replay.load(path))


def replay_cli(path: Path) -> dict:
    proc = subprocess.run(
        [*CLI, "replay", str(path), "--json"], capture_output=True, text=True, cwd=ROOT, check=True
    )
    return json.loads(proc.stdout)


def best(fn, path: Path, repeat: int) -> float:
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn(path)
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("log", nargs="?", type=Path, help="an existing log (default: make one)")
    ap.add_argument("--duration", type=float, default=600.0, help="the log to make [s]")
    ap.add_argument("--repeat", type=int, default=1, help="best of N (default 1)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        path = args.log or make_log(args.duration, Path(tmp))
        n, sim_s = cycles_and_duration(path)
        size = path.stat().st_size
        print(f"log: {path.name}: {n} cycles, {sim_s:g} s simulated, {size / 1e6:.1f} MB")
        print(f"size: {size / 1e6 / (sim_s / 60):.1f} MB per minute of run")
        unfinished = without_summary(path, Path(tmp) / "unfinished.mcap")
        results = {}
        for name, fn, on in (
            ("decompress", decompress_only, path),
            ("mcap-iter", mcap_iter, path),
            ("mcap+decode", mcap_decode, path),
            ("read_log", read_log, path),
            ("unfinished", read_log, unfinished),
            ("summary", summary_in_process, path),
            ("replay-cli", replay_cli, path),
        ):
            wall = best(fn, on, args.repeat)
            results[name] = wall
            us = wall / n * 1e6
            print(
                f"{name:11s} {wall:8.2f} s wall  {sim_s / wall:8.1f} sim-s/wall-s  "
                f"{us:6.1f} us per cycle"
            )
        print(
            f"replay-cli is {results['mcap-iter'] / results['replay-cli']:.1f}x as fast as "
            "iterating the messages with the mcap reader (without decoding them)"
        )


if __name__ == "__main__":
    main()

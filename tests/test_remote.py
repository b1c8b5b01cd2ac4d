"""The hardware path: a rig with no `simulation` block, realtime, drivers only.

The simulated rig runs in another process (`ehs-bench sim-serve`) behind python-can-remote on
127.0.0.1, so the bench process sees it exactly as it would see hardware. Wall-clock tests:
they check that the path works and counts what it must, not how fast it is.
"""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
import yaml

from .conftest import LENIENT_STALE, QUICKSTART, RIG_A

RATE = 250.0  # Hz: slow enough for three processes on a small, noisy machine
BENCH = (
    "import json, sys\n"
    "from ehs_bench.cli import main\n"
    "rc = main(sys.argv[1:])\n"
    "print(json.dumps({'sim_target_imported': any(m == 'sim_target' or "
    "m.startswith('sim_target.') for m in sys.modules)}), file=sys.stderr)\n"
    "sys.exit(rc)\n"
)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def write(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture
def sim_server(tmp_path):
    """Start `ehs-bench sim-serve` for a rig variant; yields its port."""
    procs = []

    def start(changes: dict | None = None) -> int:
        port = free_port()
        rig = write(
            tmp_path / f"served-{port}.yaml",
            {"extends": str(RIG_A), "name": "served", **(changes or {})},
        )
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "ehs_bench.cli",
                "sim-serve",
                str(rig),
                "--port",
                str(port),
                "--rate",
                str(RATE),
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        procs.append(proc)
        deadline = time.monotonic() + 20
        while time.monotonic() < deadline:
            try:
                socket.create_connection(("127.0.0.1", port), timeout=0.2).close()
                return port
            except OSError:
                assert proc.poll() is None, proc.stderr.read()
                time.sleep(0.1)
        raise AssertionError("sim-serve did not start listening")

    yield start
    for proc in procs:
        proc.terminate()
        proc.wait(10)


def bench_rig(tmp_path: Path, port: int) -> Path:
    return write(
        tmp_path / "remote-rig.yaml",
        {
            "extends": str(RIG_A),
            "name": "remote",
            "bus": {"interface": "remote", "channel": f"ws://127.0.0.1:{port}/"},
            "simulation": None,
            **LENIENT_STALE,
        },
    )


def run_bench(tmp_path: Path, rig: Path, duration: float = 1.0):
    exp = write(
        tmp_path / "exp.yaml",
        {**yaml.safe_load(QUICKSTART.read_text()), "rig": str(rig), "rate_hz": RATE},
    )
    proc = subprocess.run(
        [
            sys.executable,
            "-c",
            BENCH,
            "run",
            str(exp),
            "--duration",
            str(duration),
            "--out",
            str(tmp_path / "logs"),
            "--json",
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    imported = json.loads(proc.stderr.strip().splitlines()[-1])["sim_target_imported"]
    return proc, imported


def test_a_rig_without_simulation_runs_realtime_with_drivers_only(tmp_path, sim_server):
    port = sim_server()
    proc, imported = run_bench(tmp_path, bench_rig(tmp_path, port))
    assert proc.returncode == 0, proc.stdout
    assert not imported
    s = json.loads(proc.stdout)
    assert s["status"] == "completed" and s["mode"] == "realtime" and s["rig"] == "remote"
    assert "metrics_true" not in s  # no plant truth on hardware
    assert s["n_cycles"] + s["timing"]["skipped_cycles"] == int(RATE * 1.0)
    lvdt = s["counters"]["lvdt"]
    assert lvdt["malformed"] == 0 and lvdt["frames"] >= 0.5 * s["n_cycles"]
    # the plant moved: the LVDT saw the piston follow the 15 mm sine (error far below 15 mm)
    assert s["metrics"]["max_abs_error_m"] < 0.015


def test_preflight_names_the_device_that_never_answers(tmp_path, sim_server):
    # the served rig has no load cell (nor the limit on it); the bench's rig expects one
    port = sim_server(
        {
            "devices": {"sensors": {"load_cell": None}},
            "simulation": {"noise": {"load_cell": None}},
            "safety": {"force_max_n": None},
        }
    )
    proc, _ = run_bench(tmp_path, bench_rig(tmp_path, port), duration=0.5)
    assert proc.returncode == 3, proc.stderr
    s = json.loads(proc.stdout)
    assert s["status"] == "aborted" and s["n_cycles"] == 0
    assert "load_cell" in s["stop_reason"] and "pressure_a" not in s["stop_reason"]


def test_socketcan_rig_fails_cleanly_without_the_interface(tmp_path):
    rig = write(
        tmp_path / "hw.yaml",
        {
            "extends": str(RIG_A),
            "name": "hw",
            "bus": {"interface": "socketcan", "channel": "ehsnope0"},
            "simulation": None,
        },
    )
    proc, imported = run_bench(tmp_path, rig, duration=0.1)
    assert proc.returncode == 2
    err = [line for line in proc.stderr.splitlines() if "error" in line]
    assert len(err) == 1 and str(rig) in err[0] and "bus" in err[0]
    assert not imported
    assert not (tmp_path / "logs").exists()  # nothing started

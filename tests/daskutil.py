"""Shared by the studies' Dask tests (sweep, montecarlo): the command line in-process, a
`dask scheduler` with two `dask worker` processes on 127.0.0.1, the worker running a point, and
what a point's run measured."""

from __future__ import annotations

import contextlib
import io
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any

from ehs_bench import cli

ROOT = Path(__file__).resolve().parent.parent
# what a lockstep run measured: a pure function of its inputs, equal on any engine
KEYS = ("status", "n_cycles", "metrics", "metrics_true", "counters", "trips")


def main(*argv: str) -> tuple[int, str, str]:
    """`ehs-bench ARGV` in this process: its exit code, stdout and stderr."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(list(argv))
    return code, out.getvalue(), err.getvalue()


def measured(summary: Mapping[str, Any]) -> dict[str, Any]:
    """A run summary's figures that depend only on the point (JSON floats: equal text is
    equal bits); not its wall time or log path."""
    return {k: summary[k] for k in KEYS}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@contextlib.contextmanager
def running_cluster(logs: Path) -> Iterator[str]:
    """A `dask scheduler` and two `dask worker` processes (each with its nanny, which restarts
    a killed worker) on 127.0.0.1, their output in `logs`: the scheduler's address."""
    import distributed

    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = os.environ | {"PYTHONPATH": str(ROOT), "DASK_DISTRIBUTED__WORKER__DAEMON": "False"}
    dask_cli = [sys.executable, "-m", "dask"]
    local = ("--host", "127.0.0.1", "--dashboard-address", "127.0.0.1:0")  # never 0.0.0.0
    argvs = [[*dask_cli, "scheduler", *local, "--port", str(port)]]
    argvs += [[*dask_cli, "worker", address, *local, "--nthreads", "1"]] * 2
    procs: list[subprocess.Popen] = []
    try:
        for i, argv in enumerate(argvs):
            with open(logs / f"{i}.log", "w") as log:
                procs.append(
                    subprocess.Popen(argv, env=env, stdout=log, stderr=log, start_new_session=True)
                )
            if i == 0:  # the workers find the scheduler listening
                deadline = time.monotonic() + 30
                while time.monotonic() < deadline:
                    with (
                        contextlib.suppress(OSError),
                        socket.create_connection(("127.0.0.1", port)),
                    ):
                        break
                    time.sleep(0.1)
        with distributed.Client(address, timeout=30) as client:
            client.wait_for_workers(2, timeout=60)
        yield address
    finally:
        for p in reversed(procs):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait()


def busy_worker(client: Any) -> int | None:
    """The pid of a worker process that is running a point, if any."""
    pids = client.run(os.getpid)
    for address, keys in client.processing().items():
        if keys and address in pids:
            return int(pids[address])
    return None


def study_with_a_killed_worker(
    argv: list[str], address: str, out: Path, poll_s: float = 0.05
) -> subprocess.CompletedProcess[str]:
    """`ehs-bench ARGV` (a study reaching the cluster at `address`, logging into `out`) as a
    process of its own; once both workers have begun a run (each has created its point's
    log), the worker running a point is SIGKILLed. The study's exit, stdout and stderr."""
    import distributed

    cmd = [sys.executable, "-m", "ehs_bench.cli", *argv]
    env = os.environ | {"PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        with distributed.Client(address, timeout=30) as client:
            deadline = time.monotonic() + 60
            while len(list(out.glob("*.mcap"))) < 2 and time.monotonic() < deadline:
                time.sleep(poll_s)
            pid = busy_worker(client)
            assert pid is not None and proc.poll() is None  # mid-study
            os.kill(pid, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    return subprocess.CompletedProcess(cmd, proc.returncode, stdout, stderr)

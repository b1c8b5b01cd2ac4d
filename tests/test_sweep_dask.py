"""`sweep` on dask.distributed: a LocalCluster, a running cluster reached by address, a worker
killed mid-study. Lockstep runs are pure functions of their inputs, so each point's metrics
equal those of a serial run (`--jobs 1`, one point after another) bit for bit."""

from __future__ import annotations

import contextlib
import json
import multiprocessing
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from ehs_bench import cli
from ehs_bench.core.loading import ConfigError
from ehs_bench.logread import read_log
from ehs_bench.reproduce import Study, case_runs
from ehs_bench.sweep import DaskPool, dask_engine
from ehs_bench.sweep.cluster import DAEMON_ADVICE

from .daskutil import ROOT, main, measured, study_with_a_killed_worker

distributed = pytest.importorskip("distributed")
dask = pytest.importorskip("dask")

QUICKSTART = ROOT / "configs" / "experiments" / "quickstart.yaml"
GRID = ("--grid", "kp=1000,2000,3000", "--grid", "seed=0,1")  # 6 points
SHORT = ("--duration", "0.2")

pytestmark = pytest.mark.xdist_group("dask")  # one cluster at a time on a small machine


def _sweep(*argv: str, code: int = cli.EXIT_OK) -> tuple[dict, str]:
    got, out, err = main("sweep", str(QUICKSTART), *argv, "--json")
    assert got == code, err
    return json.loads(out), err


def _metrics(report: dict) -> dict[int, dict]:
    """Per point index: what its run measured."""
    assert report["status"] == "completed", report
    return {p["index"]: measured(p["summary"]) for p in report["points"]}


@pytest.fixture(scope="module")
def serial(tmp_path_factory: pytest.TempPathFactory) -> dict[int, dict]:
    report, _ = _sweep(*GRID, *SHORT, "--jobs", "1", "--out", str(tmp_path_factory.mktemp("s")))
    assert report["jobs"] == 1
    return _metrics(report)


def test_local_cluster_equals_a_serial_run(serial: dict[int, dict], tmp_path: Path) -> None:
    report, err = _sweep(*GRID, *SHORT, "--workers", "2", "--out", str(tmp_path))
    assert report["jobs"] == 2 and _metrics(report) == serial
    assert report["cluster"].startswith("Dask LocalCluster tcp://127.0.0.1:")
    assert ", dashboard http://127.0.0.1:" in report["cluster"]  # bound to this machine only
    assert err == ""  # --json: stdout is the report, stderr quiet
    assert len(list(tmp_path.glob("*.mcap"))) == len(serial)  # each point's log, once
    assert not multiprocessing.active_children()  # the cluster's processes have exited


def test_running_cluster_by_address_equals_a_serial_run(
    serial: dict[int, dict], cluster: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    report, err = _sweep(*GRID, *SHORT, "--scheduler", cluster, "--out", str(tmp_path / "flag"))
    assert report["jobs"] == 2 and _metrics(report) == serial
    assert report["cluster"] == f"Dask scheduler {cluster}, 2 workers"
    # Dask's convention: the address in the environment, when no flag chooses the engine
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", cluster)
    report, _ = _sweep(*GRID, *SHORT, "--out", str(tmp_path / "env"))
    assert report["jobs"] == 2 and _metrics(report) == serial


def test_reproduce_on_a_running_cluster_equals_a_serial_run(cluster: str, tmp_path: Path) -> None:
    # C5-2 and its 3 controllers, 0.4 s each: rows (metrics, observer figures) exactly equal
    runs = case_runs("ch5", 1000.0, tmp_path / "d", only={"C5-2"})
    on_dask = Study(runs, duration_s=0.4, engine=DaskPool(scheduler=cluster)).run()
    serial = Study(case_runs("ch5", 1000.0, tmp_path / "s", only={"C5-2"}), 1, 0.4).run()
    assert len(on_dask) == 3 and all(r is not None and r.status == "completed" for r in on_dask)

    def without_log(rows: list) -> list[dict]:
        return [{k: v for k, v in r.as_dict().items() if k != "log"} for r in rows]

    assert without_log(on_dask) == without_log(serial)


def test_a_worker_of_two_threads_runs_one_point_at_a_time(
    serial: dict[int, dict], tmp_path: Path
) -> None:
    # two runs in one process would meet on its in-process bus: the worker runs them in turn
    with (
        dask.config.set({"distributed.worker.daemon": False}),
        distributed.LocalCluster(
            n_workers=1, threads_per_worker=2, host="127.0.0.1", dashboard_address="127.0.0.1:0"
        ) as local,
    ):
        report, _ = _sweep(*GRID, *SHORT, "--scheduler", local.scheduler_address,
                           "--out", str(tmp_path))  # fmt: skip
    assert _metrics(report) == serial


def test_a_daemonic_worker_refuses_with_the_fix(tmp_path: Path) -> None:
    # Dask's default: daemonic worker processes, which cannot start a run's log writer
    with distributed.LocalCluster(
        n_workers=1, threads_per_worker=1, host="127.0.0.1", dashboard_address="127.0.0.1:0"
    ) as local:
        report, _ = _sweep("--grid", "kp=1000", *SHORT, "--scheduler", local.scheduler_address,
                           "--out", str(tmp_path), code=cli.EXIT_INTERNAL)  # fmt: skip
    (point,) = report["points"]
    assert point["status"] == "error" and DAEMON_ADVICE in point["error"]
    assert "DASK_DISTRIBUTED__WORKER__DAEMON=False" in DAEMON_ADVICE


def _square(x: int, on_runner: object) -> int:
    return x * x


def test_a_stop_on_a_cluster_without_workers_returns_after_the_grace() -> None:
    # nothing can run (no worker): a stop gives up waiting and names every task not run
    with distributed.LocalCluster(
        n_workers=0, host="127.0.0.1", dashboard_address="127.0.0.1:0"
    ) as local:
        pool = DaskPool(scheduler=local.scheduler_address, stop_grace_s=0.5)
        done: list[int] = []
        timer = threading.Timer(0.5, pool.request_stop, ("operator stop (test)",))
        timer.start()
        t0 = time.monotonic()
        not_run = pool.run([(_square, (i,)) for i in range(3)], lambda i, *_: done.append(i))
        timer.join()
    assert not_run == [0, 1, 2] and done == []
    assert time.monotonic() - t0 < 10


def test_a_killed_worker_has_its_point_rerun(cluster: str, tmp_path: Path) -> None:
    out = tmp_path / "out"
    grid = ("--grid", "kp=1000,1500,2000,2500", "--duration", "4.0")
    argv = ["sweep", str(QUICKSTART), *grid, "--scheduler", cluster, "--json", "--out", str(out)]
    proc = study_with_a_killed_worker(argv, cluster, out)
    stdout, stderr = proc.stdout, proc.stderr
    assert proc.returncode == cli.EXIT_OK, stderr
    report = json.loads(stdout)
    assert report["status"] == "completed"
    assert sorted(p["index"] for p in report["points"]) == [0, 1, 2, 3]
    for p in report["points"]:
        assert p["status"] == "completed" and p["summary"]["n_cycles"] == 4000
    # the killed run's log stays (unfinished) beside the rerun's: one more than the points
    assert len(list(out.glob("*.mcap"))) == 5


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        ({"jobs": 2, "workers": 2}, "--jobs, --workers"),
        ({"jobs": 2, "scheduler": "tcp://127.0.0.1:1"}, "--jobs, --scheduler"),
        ({"workers": 2, "scheduler": "tcp://127.0.0.1:1"}, "--workers, --scheduler"),
        ({"workers": 0}, "--workers: expected a positive number"),
        ({"workers": 2, "shared": "socketcan:vcan0 (rig.yaml)"}, "would share the bus"),
    ],
)
def test_engine_flags_that_contradict_are_refused(flags: dict, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        dask_engine(
            jobs=flags.get("jobs"),
            workers=flags.get("workers"),
            scheduler=flags.get("scheduler"),
            shared_bus=flags.get("shared"),
            env={},
        )


def test_engine_choice() -> None:
    env = {"DASK_SCHEDULER_ADDRESS": "tcp://10.0.0.1:8786"}
    assert dask_engine(jobs=None, workers=None, scheduler=None, env={}) is None
    assert dask_engine(jobs=2, workers=None, scheduler=None, env=env) is None  # --jobs
    by_env = dask_engine(jobs=None, workers=None, scheduler=None, env=env)
    assert by_env is not None and by_env.scheduler == "tcp://10.0.0.1:8786"
    local = dask_engine(jobs=None, workers=8, scheduler=None, env=env)
    assert local is not None and (local.workers, local.scheduler) == (8, None)


@pytest.mark.realtime  # the stop lands at a wall-clock moment of the sweep
def test_ctrl_c_ends_the_running_points_aborted(tmp_path: Path) -> None:
    # SIGINT to the whole process group, as Ctrl-C: the local cluster's workers ignore it, and
    # the study's stop reaches their runs (aborted, logs finalised); the rest are not run
    out = tmp_path / "out"
    argv = [sys.executable, "-m", "ehs_bench.cli", "sweep", str(QUICKSTART)]
    argv += ["--grid", "kp=1000,1500,2000,2500,3000", "--duration", "60", "--workers", "2"]
    proc = subprocess.Popen(
        [*argv, "--json", "--out", str(out)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=os.environ | {"PYTHONPATH": str(ROOT)},
        start_new_session=True,
    )
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:  # both workers are in a run's cycles
            with contextlib.suppress(FileNotFoundError):
                if sum(p.stat().st_size > 0 for p in out.glob("*.mcap")) >= 2:
                    break
            time.sleep(0.05)
        time.sleep(1.0)
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == cli.EXIT_TRIPPED, stderr
    report = json.loads(stdout)
    assert report["status"] == "interrupted" and report["stop_reason"] == "operator stop (SIGINT)"
    # (a point the stop caught in its bring-up, before its first cycle, on a loaded machine, is
    # "not run": it ran no cycle; the pool's test says the same)
    statuses = [p["status"] for p in report["points"]]
    assert set(statuses) == {"aborted", "not run"} and statuses.count("aborted") <= 2, statuses
    for p in report["points"]:
        if p["status"] == "aborted":
            assert 0 < p["summary"]["n_cycles"] < 60_000
            assert read_log(p["log"]).summary["status"] == "aborted"  # the log was finalised
        elif p["summary"] is not None:
            assert p["summary"]["n_cycles"] == 0
    assert len(list(out.glob("*.mcap"))) == 2  # the two begun; none after the stop

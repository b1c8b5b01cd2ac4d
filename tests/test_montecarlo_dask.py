"""`montecarlo` on dask.distributed (issue 13's acceptance): a LocalCluster of 2 workers, a
running cluster reached by address (flag and environment), a worker killed mid-study, a resume.
Lockstep runs are pure functions of their inputs, so every point's figures, and the statistics
computed from them, equal those of a serial run (`--jobs 1`) bit for bit."""

from __future__ import annotations

import csv
import json
import multiprocessing
from pathlib import Path
from typing import Any

import pytest

from ehs_bench import cli

from .daskutil import ROOT, main, measured, study_with_a_killed_worker

distributed = pytest.importorskip("distributed")

CASE3 = ROOT / "configs" / "cases" / "ch5" / "case3.yaml"
# 3 samples x 2 controllers = 6 points, sample-major; 2 s of lockstep is ~0.2 s of a worker's
# time, long enough to kill a worker while it runs one
STUDY = (
    "--samples", "3",
    "--vary", "plant_scale.h1=uniform(0.6,1.4)",
    "--vary", "plant_scale.h2=uniform(0.6,1.4)",
    "--controller", "clf,blf_hgdob",
    "--duration", "2.0",
    "--no-figures",
)  # fmt: skip
N_POINTS = 6

pytestmark = pytest.mark.xdist_group("dask")  # one cluster at a time on a small machine


def _montecarlo(out: Path, *argv: str) -> tuple[dict[str, Any], str]:
    """The study in-process into `out`: its study.json and stderr."""
    code, _, err = main("montecarlo", str(CASE3), *STUDY, *argv, "--json", "--out", str(out))
    assert code == cli.EXIT_OK, err
    return json.loads((out / "study.json").read_text()), err


def _measured(out: Path) -> dict[str, Any]:
    """What the completed study in `out` measured: per point (results.jsonl, each point on one
    line), the table without its wall times and log paths (points.csv), the statistics
    (study.json). JSON and repr floats: equal text is equal bits."""
    report = json.loads((out / "study.json").read_text())
    assert report["status"] == "completed" and report["n_points"] == N_POINTS, report
    rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    assert sorted(r["index"] for r in rows) == list(range(N_POINTS))
    with (out / "points.csv").open(newline="") as f:
        table = [
            {k: v for k, v in r.items() if k not in ("wall_s", "log")} for r in csv.DictReader(f)
        ]
    return {
        "points": {r["index"]: {"status": r["status"], **measured(r["summary"])} for r in rows},
        "table": table,
        "per_controller": report["per_controller"],
    }


@pytest.fixture(scope="module")
def serial(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    out = tmp_path_factory.mktemp("serial")
    report, _ = _montecarlo(out, "--jobs", "1", "--log", "summary")
    assert (report["engine"], report["workers"]) == ("processes", 1)
    got = _measured(out)
    # a study that varies the plant: its points differ (the comparison below is not vacuous)
    assert len({json.dumps(p["metrics_true"]) for p in got["points"].values()}) == N_POINTS
    return got


def test_local_cluster_equals_a_serial_run(serial: dict[str, Any], tmp_path: Path) -> None:
    report, err = _montecarlo(tmp_path, "--workers", "2", "--log", "summary")
    assert (report["engine"], report["workers"], report["points_run"]) == ("dask", 2, N_POINTS)
    assert _measured(tmp_path) == serial
    assert report["cluster"].startswith("Dask LocalCluster tcp://127.0.0.1:")
    assert ", dashboard http://127.0.0.1:" in report["cluster"]  # bound to this machine only
    assert err == ""  # --json: stdout is the report, stderr quiet
    assert not list(tmp_path.glob("*.mcap"))  # --log summary: no run's log, on any worker
    assert not multiprocessing.active_children()  # the cluster's processes have exited


def test_running_cluster_by_address_equals_a_serial_run(
    serial: dict[str, Any], cluster: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    report, err = _montecarlo(tmp_path / "flag", "--scheduler", cluster, "--log", "summary")
    assert (report["engine"], report["workers"]) == ("dask", 2)
    assert _measured(tmp_path / "flag") == serial
    assert report["cluster"] == f"Dask scheduler {cluster}, 2 workers"
    # Dask's convention: the address in the environment, when no flag chooses the engine
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", cluster)
    report, err = _montecarlo(tmp_path / "env", "--log", "summary")
    assert (report["engine"], report["workers"]) == ("dask", 2)
    assert _measured(tmp_path / "env") == serial
    assert report["cluster"] == f"Dask scheduler {cluster}, 2 workers"


def test_a_rerun_on_dask_resumes_every_point(
    serial: dict[str, Any], cluster: str, tmp_path: Path
) -> None:
    first, _ = _montecarlo(tmp_path, "--scheduler", cluster, "--log", "summary")
    table = (tmp_path / "points.csv").read_text()
    again, _ = _montecarlo(tmp_path, "--scheduler", cluster, "--log", "summary")
    assert (first["points_run"], first["points_resumed"]) == (N_POINTS, 0)
    assert (again["points_run"], again["points_resumed"]) == (0, N_POINTS)
    assert again["per_controller"] == first["per_controller"]
    assert (tmp_path / "points.csv").read_text() == table  # the stored runs, wall times too
    assert _measured(tmp_path) == serial  # results.jsonl: no point appended twice


def test_a_killed_worker_has_its_point_rerun(
    serial: dict[str, Any], cluster: str, tmp_path: Path
) -> None:
    # last in this module: the killed worker's nanny starts a new one, which may still be
    # joining when this test ends
    out = tmp_path / "out"
    argv = ["montecarlo", str(CASE3), *STUDY, "--scheduler", cluster, "--log", "all"]
    proc = study_with_a_killed_worker([*argv, "--json", "--out", str(out)], cluster, out, 0.02)
    stderr = proc.stderr
    assert proc.returncode == cli.EXIT_OK, stderr
    report = json.loads((out / "study.json").read_text())
    assert (report["points_run"], report["points_resumed"]) == (N_POINTS, 0)
    assert _measured(out) == serial  # every point, as a serial run measured it
    rows = [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]
    logs = {r["summary"]["log"] for r in rows}
    assert len(logs) == N_POINTS and all(Path(p).is_file() for p in logs)  # each its own log

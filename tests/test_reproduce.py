"""`ehs-bench reproduce`: the claims' logic on known rows, and one short case end to end."""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from ehs_bench import cli
from ehs_bench.reproduce import (
    CASES,
    CASES_DIR,
    CaseRun,
    Row,
    Study,
    case_runs,
    claims_ch5,
    reproduce,
)
from ehs_bench.sweep import WorkerPool

ROOT = Path(__file__).resolve().parent.parent


def row(
    case: str, controller: str, max_e: float, rms: float, kb: float | None = 1e-3, **extra: float
) -> Row:
    m = {
        "max_abs_error_m": max_e,
        "rms_error_m": rms,
        "mean_abs_error_m": rms,
        "max_abs_current_ma": 5.0,
        "saturated_fraction": 0.0,
    }
    held = None if kb is None else max_e < kb
    return Row(case, controller, 1000.0, "completed", m, m, kb, held, dict(extra))


def test_every_case_file_exists_and_names_its_compared_controllers():
    from ehs_bench.controllers import REGISTRY
    from ehs_bench.reproduce import VARIANTS

    for cases in CASES.values():
        for case in cases:
            assert (CASES_DIR / case.file).is_file(), case.file
            names = {VARIANTS[c][0] if c in VARIANTS else c for c in case.controllers}
            assert names <= set(REGISTRY), case.controllers


def test_chapter5_claims_decide_on_the_numbers():
    rows = [
        row("C5-1", "clf", 18e-3, 10e-3, kb=None),
        row("C5-1", "blf", 0.5e-3, 0.25e-3),
        row("C5-1", "blf_hgdob", 0.1e-3, 0.01e-3),
        # case 3: the HGDOB variant breaks the constraint and is not the best
        row("C5-3", "clf", 0.5e-3, 0.3e-3, kb=None),
        row("C5-3", "blf", 0.4e-3, 0.1e-3),
        row("C5-3", "blf_hgdob", 1.2e-3, 0.2e-3),
    ]
    verdict = {(c.case, c.text): c.holds for c in claims_ch5(rows)}
    assert verdict[("C5-1", "BLF w/ HGDOB keeps |z1| < kb")] is True
    assert verdict[("C5-1", "CLF violates |z1| < kb")] is True
    assert verdict[("C5-3", "BLF w/ HGDOB keeps |z1| < kb")] is False
    assert (
        verdict[("C5-3", "BLF w/ HGDOB has the lowest RMS error of CLF, BLF, BLF w/ HGDOB")]
        is False
    )
    assert verdict[("C5-3", "CLF violates |z1| < kb")] is False  # 0.5 mm < kb
    # cases with no runs are undecided, not passed
    assert verdict[("C5-2", "BLF w/ HGDOB keeps |z1| < kb")] is None


def test_dob_ripple_claims_keep_the_printed_and_the_sensitivity_rows_apart():
    from ehs_bench.reproduce import DOB_TUSTIN_318, DOB_TUSTIN_1000

    tripped = row("C5-6", DOB_TUSTIN_318, 2e-3, 1e-3)
    tripped.status = "tripped"
    rows = [
        row("C5-6", "blf_dob", 0.1e-3, 0.03e-3, ripple_d2_hat=47.7),
        row("C5-6", "blf_hgdob", 0.1e-3, 0.03e-3, ripple_d2_hat=55.3),
        row("C5-6", DOB_TUSTIN_1000, 0.5e-3, 0.07e-3, ripple_d2_hat=123.9),
        tripped,
    ]
    got = {c.text: c for c in claims_ch5(rows) if c.case == "C5-6"}
    base = "the DOB (5.8) amplifies the noise: its d2_hat ripple exceeds the HGDOB's"
    assert got[base].holds is False and "47.7 vs 55.3, x0.86" in got[base].detail
    assert got[base + " (sensitivity: DOB d/dt Tustin 1000 Hz)"].holds is True
    t318 = got[base + " (sensitivity: DOB d/dt Tustin 318 Hz)"]
    assert t318.holds is None and f"{DOB_TUSTIN_318}: tripped" in t318.detail
    assert got[base + " (ours: filtered alpha dot)"].holds is None  # not run


def test_a_ripple_tie_is_not_a_larger_ripple():
    verdict = {
        c.text: c.holds
        for c in claims_ch5(
            [
                row("C5-5", "blf_dob", 0.1e-3, 0.01e-3, ripple_d2_hat=10.4),
                row("C5-5", "blf_hgdob", 0.1e-3, 0.01e-3, ripple_d2_hat=10.0),
            ]
        )
    }
    text = "the DOB (5.8) ripples at start and friction reversals: its d2_hat ripple exceeds"
    assert verdict[text + " the HGDOB's"] is False  # 4 % is a tie (RIPPLE_MARGIN)


def test_one_case_through_the_whole_bench(tmp_path):
    rows, claims = reproduce("ch5", 1000.0, tmp_path, only={"C5-3"}, duration_s=1.0)
    assert [r.controller for r in rows] == ["clf", "blf", "blf_hgdob"]
    assert all(r.status == "completed" and r.log for r in rows)
    by = {r.controller: r for r in rows}
    # the barrier keeps the error inside kb where the plain CLF does not (-30 % uncertainty)
    assert by["blf_hgdob"].constraint_held and by["blf"].constraint_held
    assert by["clf"].metrics_true["max_abs_error_m"] > 1e-3
    c53 = {c.text: c.holds for c in claims if c.case == "C5-3"}
    assert c53["CLF violates |z1| < kb"] is True
    assert c53["BLF w/ HGDOB keeps |z1| < kb"] is True


def test_cli_json_and_bad_rate(tmp_path, capsys):
    assert cli.main(["reproduce", "ch5", "--rate", "fast", "--out", str(tmp_path)]) == 2
    assert "--rate" in capsys.readouterr().err
    assert cli.main(["reproduce", "ch9"]) == 2


def test_json_report_shape(tmp_path, monkeypatch, capsys):
    import ehs_bench.reproduce as rp

    monkeypatch.setitem(rp.CASES, "ch5", [c for c in rp.CASES["ch5"] if c.id == "C5-2"])
    real = rp.run_case
    monkeypatch.setattr(rp, "run_case", lambda *a, **k: real(*a[:4], duration_s=0.5))
    # one job: the runs in this process, through the patched run_case (spawned workers would
    # import the real one)
    argv = ["reproduce", "ch5", "--out", str(tmp_path), "--json", "--no-figures", "--jobs", "1"]
    assert cli.main(argv) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["rates_hz"] == [1000.0]
    (res,) = report["results"]
    assert res["chapter"] == "ch5" and len(res["rows"]) == 3 and res["claims"]
    assert all(set(c) == {"case", "text", "holds", "detail"} for c in res["claims"])
    assert report["claims_by_rate"][0]["holds"].keys() == {"1000"}


@pytest.mark.slow  # renders a chapter's figures; test_replay covers the plotting code
def test_figures_give_each_estimating_run_its_own_panel(tmp_path):
    import matplotlib.image

    from ehs_bench.reproduce import figures

    rows, _ = reproduce("ch5", 1000.0, tmp_path, only={"C5-2", "C5-5"}, duration_s=0.3)
    pngs = {p.name: matplotlib.image.imread(p) for p in figures(rows, tmp_path)}
    assert set(pngs) == {"C5-2-1000Hz.png", "C5-5-1000Hz.png"}
    # 110 dpi; 2.4 in per panel for the first five, 1.6 in for each further one.
    # C5-2: tracking, error, current + blf_hgdob's d2_hat (clf and blf estimate nothing)
    assert pngs["C5-2-1000Hz.png"].shape[0] == round(110 * 2.4 * 4)
    # C5-5: the three + one d2_hat panel for each of its six observer runs
    assert pngs["C5-5-1000Hz.png"].shape[0] == round(110 * (2.4 * 5 + 1.6 * 4))


def test_claims_by_rate_table_and_json():
    from ehs_bench.reproduce import Claim, ClaimsByRate

    by_rate = ClaimsByRate()
    by_rate.add(1000.0, [Claim("C5-1", "a", True, ""), Claim("C5-2", "b", None, "")])
    by_rate.add(5000.0, [Claim("C5-1", "a", False, "")])
    assert by_rate.as_list() == [
        {"case": "C5-1", "claim": "a", "holds": {"1000": True, "5000": False}},
        {"case": "C5-2", "claim": "b", "holds": {"1000": None}},
    ]
    assert by_rate.text([1000.0, 5000.0]).splitlines() == [
        "claims by control rate:",
        "     1000    5000  Hz",
        "    holds      no  C5-1: a",
        "        ?       ?  C5-2: b",
    ]


# -- parallel runs -----------------------------------------------------------------------------
def _rows_without_logs(rows: list[Row]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.as_dict().items() if k != "log"} for r in rows]


def test_parallel_rows_equal_serial_ones_in_serial_order(tmp_path):
    # two cases (3 and 6 controllers), 0.4 s each: 9 runs, on two workers and in this process
    only = {"C5-2", "C5-5"}
    par, par_claims = reproduce("ch5", 1000.0, tmp_path / "p", only=only, duration_s=0.4, jobs=2)
    ser, ser_claims = reproduce("ch5", 1000.0, tmp_path / "s", only=only, duration_s=0.4, jobs=1)
    assert not multiprocessing.active_children()  # the workers (and their writers) exited
    order = [(c.id, k) for c in CASES["ch5"] if c.id in only for k in c.controllers]
    assert [(r.case, r.controller) for r in par] == order
    assert all(r.status == "completed" for r in par)
    assert _rows_without_logs(par) == _rows_without_logs(ser)  # metrics, extras: exactly
    assert [c.as_dict() for c in par_claims] == [c.as_dict() for c in ser_claims]
    assert {Path(r.log).parent for r in par} == {tmp_path / "p" / "ch5"}


def test_a_failing_run_is_an_error_row_and_the_others_complete(tmp_path):
    (case,) = [c for c in CASES["ch5"] if c.id == "C5-2"]
    bogus = dataclasses.replace(case, controllers=("no_such_controller",))
    runs = [
        *case_runs("ch5", 1000.0, tmp_path)[:1],
        CaseRun(bogus, "no_such_controller", 1000.0, tmp_path / "ch5"),
        *case_runs("ch5", 1000.0, tmp_path)[1:2],
    ]
    rows = Study(runs, jobs=2, duration_s=0.2).run()
    assert [r.status if r else None for r in rows] == ["completed", "error", "completed"]
    assert "no_such_controller" in rows[1].error and rows[1].as_dict()["error"] == rows[1].error
    assert "error" not in rows[0].as_dict()


def _square(x: int, on_runner: Any) -> int:
    return x * x


def _die(on_runner: Any) -> None:
    os.kill(os.getpid(), signal.SIGKILL)  # a worker process dying (the OOM killer, a segfault)


def test_a_dead_worker_is_its_tasks_error_and_a_fresh_pool_runs_the_rest():
    done: dict[int, tuple[Any, str]] = {}
    pool = WorkerPool(1)
    tasks = [(_square, (2,)), (_die, ()), (_square, (3,)), (_square, (4,))]
    not_run = pool.run(tasks, lambda i, result, error: done.__setitem__(i, (result, error)))
    assert not_run == [] and sorted(done) == [0, 1, 2, 3]
    assert done[0] == (4, "") and done[2] == (9, "") and done[3] == (16, "")
    assert done[1][0] is None and "the worker pool broke" in done[1][1]
    assert not multiprocessing.active_children()


@pytest.mark.parametrize("jobs", ["0", "-2"])
def test_jobs_must_be_positive(tmp_path, capsys, jobs):
    code = cli.main(["reproduce", "ch5", "--jobs", jobs, "--out", str(tmp_path / "r")])
    assert code == cli.EXIT_CONFIG
    err = capsys.readouterr().err
    assert "--jobs" in err and jobs in err and len(err.splitlines()) == 1
    assert not (tmp_path / "r").exists()  # refused before anything ran


def _live_in_group(pgid: int) -> list[int]:
    live = []
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                fields = (d / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[2]) == pgid and fields[0] != "Z":
                live.append(int(d.name))
    return live


@pytest.mark.realtime  # the stop lands at a wall-clock moment of the study
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
def test_interrupted_parallel_reproduce_exits_3_and_reports_what_ran(tmp_path):
    out = tmp_path / "out"
    argv = ["reproduce", "ch5", "--jobs", "2", "--json", "--no-figures", "--out", str(out)]
    proc = subprocess.Popen(
        [sys.executable, "-m", "ehs_bench.cli", *argv],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=tmp_path,
        env=os.environ | {"PYTHONPATH": str(ROOT)},
        start_new_session=True,  # its own process group: the workers and writers are in it
    )
    try:
        deadline = time.monotonic() + 60
        while len(list(out.glob("1000Hz/ch5/*.mcap"))) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == cli.EXIT_TRIPPED, stderr
    assert "interrupted (operator stop (SIGTERM))" in stderr
    report = json.loads(stdout)
    assert report["stop_reason"] == "operator stop (SIGTERM)"
    (res,) = report["results"]
    statuses = [r["status"] for r in res["rows"]]
    assert 0 < len(statuses) < 24 and "aborted" in statuses
    # a run the stop lands in ramps its valve down; a chapter 5 rig may cross a stop limit
    # during that ramp (the supervisor acting: CI met one), and that run reports "tripped"
    assert set(statuses) <= {"completed", "aborted", "tripped"}
    assert all(Path(r["log"]).is_file() for r in res["rows"])
    deadline = time.monotonic() + 5
    while _live_in_group(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _live_in_group(proc.pid) == []  # no orphaned worker or log writer

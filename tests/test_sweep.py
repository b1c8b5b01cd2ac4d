"""`ehs-bench sweep`: a grid run in parallel on the simulated rig, checked against plain runs."""

from __future__ import annotations

import contextlib
import io
import json
import math
import multiprocessing
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ehs_bench import cli
from ehs_bench.core.values import read_assignments, value_text
from ehs_bench.logread import read_log
from ehs_bench.sweep import parse_grid

ROOT = Path(__file__).resolve().parent.parent
QUICKSTART = ROOT / "configs" / "experiments" / "quickstart.yaml"
RIGS = ROOT / "configs" / "rigs"
CH5_CASE1 = ROOT / "configs" / "cases" / "ch5" / "case1.yaml"
KP_25, KI_21 = ",".join(map(str, range(1, 26))), ",".join(map(str, range(1, 22)))


def _strict_json(text: str) -> dict:
    def no_constant(name: str) -> None:
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=no_constant)


def _main(*argv: str) -> tuple[int, str, str]:
    """cli.main in this process, its stdout and stderr captured (fixtures of any scope)."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(list(argv))
    return code, out.getvalue(), err.getvalue()


def _sweep_json(*argv: str) -> dict:
    code, out, err = _main("sweep", *argv, "--json")
    assert code == cli.EXIT_OK, err
    assert len(out.splitlines()) == 1 and err == ""  # one JSON object, nothing else
    assert not multiprocessing.active_children()  # every worker (and writer) has exited
    return _strict_json(out)


def _by_values(report: dict) -> dict[tuple, dict]:
    return {tuple(p["values"].values()): p for p in report["points"]}


# -- a 2 x 2 grid of PI+FF gains on rig A, 1 s per point ---------------------------------------
@pytest.fixture(scope="module")
def kp_ki(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Path]:
    out = tmp_path_factory.mktemp("sweep") / "kp_ki"
    report = _sweep_json(
        str(QUICKSTART),
        *("--grid", "kp=1500,3000", "--grid", "ki=100,200"),
        *("--duration", "1.0", "--jobs", "2", "--out", str(out)),
    )
    return report, out


def test_grid_is_the_product_one_log_per_point(kp_ki: tuple[dict, Path]) -> None:
    report, out = kp_ki
    assert report["status"] == "completed" and report["n_points"] == 4
    assert report["grid"] == {"kp": [1500, 3000], "ki": [100, 200]}
    assert set(_by_values(report)) == {(1500, 100), (1500, 200), (3000, 100), (3000, 200)}
    logs = sorted(out.glob("*.mcap"))
    assert len(logs) == 4
    assert sorted(Path(p["log"]) for p in report["points"]) == logs
    for p in report["points"]:
        assert p["status"] == "completed" and p["failed_checks"] == []
        s = p["summary"]
        assert s["log"] == p["log"] and s["n_cycles"] == 1000 and s["mode"] == "lockstep"
        gains = read_log(p["log"]).experiment["controller"]["gains"]
        # the point's gains, and the file's for the key the grid leaves alone
        assert (gains["kp"], gains["ki"], gains["kff"]) == (*p["values"].values(), 100.0)
    assert _strict_json((out / "sweep.json").read_text()) == report


def test_points_sorted_best_first(kp_ki: tuple[dict, Path]) -> None:
    report, _ = kp_ki
    assert report["sort"] == "metrics_true.rms_error_m"
    rms = [p["summary"]["metrics_true"]["rms_error_m"] for p in report["points"]]
    assert rms == sorted(rms) and len(set(rms)) == 4
    first = report["points"][0]
    assert report["best"]["index"] == first["index"]
    assert report["best"]["values"] == first["values"]
    argv = shlex.split(report["best"]["command"])
    assert argv[:3] == ["ehs-bench", "run", str(QUICKSTART)]
    sets = read_assignments([argv[i + 1] for i, a in enumerate(argv) if a == "--set"])
    assert sets == first["values"]


def test_higher_kp_tracks_better(kp_ki: tuple[dict, Path]) -> None:
    # PI+FF on rig A is far from its stability limit at kp = 3000: doubling kp cuts the error
    points = _by_values(kp_ki[0])
    for ki in (100, 200):
        soft = points[(1500, ki)]["summary"]["metrics_true"]["rms_error_m"]
        stiff = points[(3000, ki)]["summary"]["metrics_true"]["rms_error_m"]
        assert 0.8e-3 < soft < 1.1e-3  # about 1 mm over 1 s at kp = 1500
        assert stiff < 0.8 * soft and stiff < 0.7e-3


def test_each_point_equals_a_plain_run(kp_ki: tuple[dict, Path], tmp_path: Path) -> None:
    # lockstep runs are deterministic for a seed: a point is exactly `ehs-bench run --set`
    report, _ = kp_ki
    best = report["points"][0]
    for p in report["points"]:
        if p is best:  # the best line's own command, as printed
            argv = shlex.split(report["best"]["command"])[1:]
        else:
            sets = [a for k, v in p["values"].items() for a in ("--set", f"{k}={v}")]
            argv = ["run", str(QUICKSTART), "--duration", "1.0", *sets]
        code, out, err = _main(*argv, "--json", "--out", str(tmp_path / str(p["index"])))
        assert code == cli.EXIT_OK, err
        plain = _strict_json(out)
        for key in ("status", "n_cycles", "metrics", "metrics_true", "counters", "trips"):
            assert plain[key] == p["summary"][key], key
        a, b = read_log(plain["log"]), read_log(p["log"])
        for name in ("measurement.position_m", "current.applied_ma", "plant.x1"):
            assert np.array_equal(a.signal(name), b.signal(name)), name


# -- the table, other axes, other sorts ---------------------------------------------------------
def test_table_sorted_by_another_metric(tmp_path: Path) -> None:
    out = tmp_path / "table"
    code, stdout, err = _main(
        "sweep",
        str(QUICKSTART),
        *("--grid", "kp=1000,3000", "--grid", "seed=0,1", "--duration", "0.1"),
        *("--sort", "metrics.max_abs_current_ma", "--out", str(out)),
    )
    assert code == cli.EXIT_OK, err
    assert not multiprocessing.active_children()
    lines = stdout.splitlines()
    assert lines[0].startswith("sweep quickstart: pi_ff on sim_rig_a, 4 points (kp x seed)")
    assert "sorted by metrics.max_abs_current_ma" in lines[0]
    head = lines[1].split()
    assert head[:4] == ["#", "kp", "seed", "status"]
    assert set(lines[2]) == {"-"}
    rows = [line.split() for line in lines[3:7]]
    assert all(r[3] == "completed" for r in rows)
    assert re.split(r"\s{2,}", lines[1])[7:9] == ["max|u| mA", "sat %"]  # 2 spaces apart
    u = [float(r[7]) for r in rows]
    assert u == sorted(u)
    assert lines[7].startswith(f"best: #{rows[0][0]} kp={rows[0][1]}, seed={rows[0][2]}: ")
    assert f"--set kp={rows[0][1]} --seed {rows[0][2]}" in lines[7]  # the values as given
    assert lines[8].startswith(f"logs, points.csv and sweep.json in {out} (4 runs in ")
    report = _strict_json((out / "sweep.json").read_text())
    assert [str(p["index"]) for p in report["points"]] == [r[0] for r in rows]
    for p in report["points"]:  # the seed axis reaches the run and its log
        assert read_log(p["log"]).experiment["seed"] == p["values"]["seed"]
    # different noise seeds give different measured errors; the kp effect dominates
    assert len({p["summary"]["metrics"]["rms_error_m"] for p in report["points"]}) == 4
    assert "[4/4] #" in err  # progress on stderr, one line per point


def test_rate_axis_and_default_folder(write_experiment, tmp_path: Path) -> None:
    exp = write_experiment(changes={"name": "rates"})
    report = _sweep_json(str(exp), "--grid", "rate_hz=1000,2000", "--duration", "0.1")
    (folder,) = (tmp_path / "logs" / "sweep").iterdir()  # <log.dir>/sweep/<name>-<time>/
    assert re.fullmatch(r"rates-\d{8}-\d{6}", folder.name), folder.name
    assert report["out"] == str(folder) and (folder / "sweep.json").is_file()
    cycles = {p["values"]["rate_hz"]: p["summary"]["n_cycles"] for p in report["points"]}
    assert cycles == {1000: 100, 2000: 200}
    for p in report["points"]:
        assert p["summary"]["rate_hz"] == p["values"]["rate_hz"]
        assert Path(p["log"]).parent == folder
    assert (
        "--rate 2000.0" in report["best"]["command"]
        or "--rate 1000.0" in (report["best"]["command"])
    )


def test_force_gains_runs_and_marks_failing_points(tmp_path: Path) -> None:
    # Theorem 5.2 needs eps2 < 4 k2 = 2800 with the printed k2 = 700
    report = _sweep_json(
        str(CH5_CASE1),
        *("--grid", "eps2=0.00067,2800", "--duration", "0.02", "--force-gains"),
        *("--out", str(tmp_path)),
    )
    failed = {p["values"]["eps2"]: p["failed_checks"] for p in report["points"]}
    assert failed == {0.00067: [], 2800: ["Theorem 5.2: eps2 < 4 k2"]}
    for p in report["points"]:
        assert p["status"] in ("completed", "tripped")
        warnings = [e for e in read_log(p["log"]).events if e.get("kind") == "warning"]
        assert bool(warnings) == bool(p["failed_checks"])
    code, stdout, _ = _main(
        "sweep", str(CH5_CASE1), "--grid", "eps2=2800", "--duration", "0.02", "--force-gains",
        "--out", str(tmp_path / "human"),
    )  # fmt: skip
    assert code == cli.EXIT_OK
    (row,) = [line for line in stdout.splitlines() if line.startswith("0 ")]
    assert row.endswith("Theorem 5.2: eps2 < 4 k2")
    assert "--set eps2=2800 --force-gains" in stdout  # the best line reruns it as it ran


# -- bad input: one line on stderr, exit 2, nothing run or written --------------------------------
def _assert_refused(tmp_path: Path, argv: list[str], *needles: str) -> None:
    out = tmp_path / "out"
    code, stdout, err = _main(*argv, "--out", str(out))
    assert code == cli.EXIT_CONFIG, err
    assert stdout == ""
    assert err.endswith("\n") and err.count("\n") == 1, err  # exactly one line
    assert re.match(r"ehs-bench( sweep)?: error: ", err) and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, (needle, err)
    assert not out.exists()  # no folder, no log, no sweep.json
    assert not multiprocessing.active_children()  # no worker, no log writer


@pytest.mark.parametrize(
    ("extra", "needles"),
    [
        (["--grid", "kpp=1,2"], ["--grid kpp: unknown key", "'kp'", "pi_ff gains"]),
        (["--grid", "kp=1500,fast"], ["--grid kp: ", "valid number", "'fast'"]),
        (["--grid", "kp=null"], ["--grid kp: ", "valid number"]),
        (["--grid", "kp"], ["--grid kp: expected KEY=V1,V2"]),
        (["--grid", "kp="], ["--grid kp: expected at least one value"]),
        (["--grid", "kp=[1,2"], ["--grid kp: cannot read"]),
        (["--grid", "kp={a: 1}"], ["--grid kp: expected numbers"]),
        (["--grid", "kp=1500,1500"], ["--grid kp: value 1500 given twice"]),
        (["--grid", "kp=1500,1500.0"], ["--grid kp: value 1500.0 given twice"]),  # 1500 == 1500.0
        (["--grid", "kp=1", "--rate", "20000"], ["--rate: 20000 Hz exceeds", "max_rate_hz"]),
        (["--grid", "kp=1", "--grid", "kp=2"], ["--grid kp: given twice"]),
        (["--grid", "kp=1,2", "--set", "kp=3"], ["--grid kp: also given with --set"]),
        (["--grid", "kp=1", "--set", "kq=3"], ["--set kq: unknown key"]),
        (["--grid", "seed=0,-1"], ["--grid seed: expected non-negative integers, got -1"]),
        (["--grid", "seed=1.5"], ["--grid seed: expected non-negative integers"]),
        (["--grid", "seed=0,1", "--seed", "2"], ["--grid seed: also given with --seed"]),
        (["--grid", "rate_hz=1000,0"], ["--grid rate_hz: expected positive rates"]),
        (["--grid", "rate_hz=true"], ["--grid rate_hz: expected positive rates"]),
        (["--grid", "rate_hz=1000", "--rate", "2000"], ["--grid rate_hz: also given with --rate"]),
        (
            ["--grid", "rate_hz=1000,333"],
            ["--grid rate_hz=333 with --duration: 0.2 s is 66.6 cycles at 333 Hz"],
        ),
        (["--grid", "rate_hz=20000"], ["--grid rate_hz=20000: exceeds", "max_rate_hz 10000"]),
        (["--grid", "kp=1", "--rate", "333"], ["--duration with --rate: 0.2 s is 66.6 cycles"]),
        (["--grid", f"kp={KP_25}", "--grid", f"ki={KI_21}"], ["25 x 21 = 525 points", "500"]),
        (["--grid", "kp=1", "--sort", "rms"], ["--sort: unknown metric 'rms'", "rms_error_m"]),
        (["--grid", "kp=1", "--sort", "timing.p50"], ["--sort: unknown metric"]),
        (["--grid", "kp=1", "--jobs", "0"], ["--jobs: expected a positive number"]),
        (["--grid", "kp=1", "--duration", "-1"], ["--duration: expected a positive number"]),
        (["--grid", "kp=1", "--seed", "-1"], ["--seed: expected a non-negative integer"]),
        (["--grid", "kp=1", "--controller", "lqr"], ["--controller: ", "'lqr'"]),
        (
            ["--grid", "kp=1", "--rig", str(RIGS / "rig_a_socketcan.yaml")],
            ["rig_a_socketcan.yaml: no `simulation` block", "simulated rig", "unsafe"],
        ),
        (
            ["--grid", "kp=1", "--rig", str(RIGS / "remote_sim_rig_a.yaml")],
            ["remote_sim_rig_a.yaml: no `simulation` block"],
        ),
        (["--grid", "kp=1", "--frobnicate"], ["ehs-bench"]),
        ([], ["--grid"]),  # the grid is required
    ],
)
def test_bad_sweep_input_is_one_line_and_runs_nothing(
    tmp_path: Path, extra: list[str], needles: list[str]
) -> None:
    _assert_refused(tmp_path, ["sweep", str(QUICKSTART), "--duration", "0.2", *extra], *needles)


def test_failing_gain_condition_refuses_the_whole_sweep(tmp_path: Path) -> None:
    argv = ["sweep", str(CH5_CASE1), "--grid", "eps2=0.00067,2800,3000", "--grid", "k1=100,130"]
    _assert_refused(
        tmp_path,
        argv,
        "--grid eps2=2800, k1=100: Theorem 5.2: eps2 < 4 k2 fails",
        "(and 3 more points)",
        "--force-gains",
    )


def test_realtime_experiment_is_refused(write_experiment, tmp_path: Path) -> None:
    exp = write_experiment(changes={"mode": "realtime"})
    _assert_refused(tmp_path, ["sweep", str(exp), "--grid", "kp=1"], "mode: ", "lockstep")


def test_parallel_runs_on_a_shared_bus_are_refused(write_rig, tmp_path: Path) -> None:
    rig = write_rig({"bus": {"interface": "socketcan"}})
    argv = ["sweep", str(QUICKSTART), "--rig", str(rig), "--grid", "kp=1,2", "--jobs", "2"]
    _assert_refused(tmp_path, argv, "--jobs: 2 parallel runs would share the bus socketcan:")


# -- the grid's values read like --set's --------------------------------------------------------
def test_grid_values_are_yaml_scalars() -> None:
    grid = parse_grid(["kp=2e3, 1500 ,null", "alpha=[1, 2],[3, 4]", "anti_windup=true,false"])
    assert grid == {
        "kp": (2000.0, 1500, None),
        "alpha": ([1, 2], [3, 4]),
        "anti_windup": (True, False),
    }
    assert isinstance(grid["kp"][0], float) and isinstance(grid["kp"][1], int)


@pytest.mark.parametrize(
    "value", [1500.0, 1500, 1e-05, 6.7e-4, -0.0, math.inf, None, True, False, [1.5, 2], 0.1 + 0.2]
)
def test_best_line_values_read_back_exactly(value: object) -> None:
    key, back = next(iter(read_assignments([f"k={value_text(value)}"]).items()))
    assert key == "k" and back == value and type(back) is type(value)


# -- an operator stop: the running points end as aborted, the rest never start ---------------------
def _live_in_group(pgid: int) -> list[str]:
    """The processes of a process group that have not exited (zombies excluded)."""
    live = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            text = stat.read_text()
        except OSError:
            continue
        fields = text.rsplit(")", 1)[1].split()  # after "pid (comm)": state, ppid, pgrp, ...
        if int(fields[2]) == pgid and fields[0] != "Z":
            live.append(text.split(")", 1)[0] + ")")
    return live


def _written(out: Path) -> int:
    n = 0
    for p in out.glob("*.mcap"):
        try:
            n += p.stat().st_size > 0
        except FileNotFoundError:
            pass
    return n


@pytest.mark.realtime  # the stop lands at a wall-clock moment of the sweep
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs /proc")
@pytest.mark.parametrize("how", ["SIGTERM to the bench", "SIGINT to the process group"])
def test_interrupted_sweep_exits_3_and_reports_what_ran(tmp_path: Path, how: str) -> None:
    out = tmp_path / "out"
    argv = ["sweep", str(QUICKSTART), "--grid", "kp=1000,1500,2000,2500,3000"]
    argv += ["--duration", "60", "--jobs", "2", "--json", "--out", str(out)]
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
        # both workers are running a point (60 s each: minutes of wall): their writers have
        # written into the logs (a run creates its log, empty, before it starts the writer)
        while _written(out) < 2 and time.monotonic() < deadline:
            time.sleep(0.05)
        time.sleep(1.0)  # into their cycles (bring-up and pre-flight come first)
        if how.startswith("SIGTERM"):
            proc.send_signal(signal.SIGTERM)
        else:
            os.killpg(proc.pid, signal.SIGINT)  # what Ctrl-C in a terminal does
        stdout, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
            proc.wait()
    assert proc.returncode == cli.EXIT_TRIPPED, stderr
    report = _strict_json(stdout)
    assert report["status"] == "interrupted"
    assert report["stop_reason"].startswith("operator stop (SIG")
    # the two points the workers ran end aborted (a point the stop caught in its bring-up or
    # pre-flight, before its first cycle, on a loaded machine, is "not run": it ran no cycle);
    # the three never launched are "not run"
    statuses = [p["status"] for p in report["points"]]
    assert set(statuses[:2]) <= {"aborted", "not run"} and "aborted" in statuses[:2], statuses
    assert statuses[2:] == ["not run"] * 3, statuses
    for p in report["points"]:
        if p["status"] == "aborted":
            assert p["summary"]["n_cycles"] < 60_000
            assert read_log(p["log"]).summary["status"] == "aborted"  # the log was finalised
        elif p["summary"] is not None:  # a running point stopped before its first cycle
            assert p["summary"]["n_cycles"] == 0
        else:
            assert p["log"] is None
    assert report["best"] is None
    assert _strict_json((out / "sweep.json").read_text()) == report
    assert len(list(out.glob("*.mcap"))) == 2
    deadline = time.monotonic() + 5
    while _live_in_group(proc.pid) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _live_in_group(proc.pid) == []  # no orphaned worker or log writer


def test_a_swept_rate_replaces_the_files_rate(tmp_path: Path) -> None:
    # the file's 20 kHz exceeds rig A's max_rate_hz (10 kHz) but is never run: the grid's are
    exp = tmp_path / "fast.yaml"
    text = QUICKSTART.read_text().replace("rate_hz: 1000.0", "rate_hz: 20000.0")
    exp.write_text(text.replace("../rigs/sim_rig_a.yaml", str(RIGS / "sim_rig_a.yaml")))
    report = _sweep_json(
        str(exp), "--grid", "rate_hz=1000,2000", "--duration", "0.1", "--out", str(tmp_path / "out")
    )
    got = sorted((p["values"]["rate_hz"], p["summary"]["n_cycles"]) for p in report["points"])
    assert got == [(1000, 100), (2000, 200)]


def test_run_flags_are_the_run_command_line_every_point_shares() -> None:
    from ehs_bench.sweep import run_flags

    assert run_flags(QUICKSTART) == (str(QUICKSTART),)
    flags = run_flags(
        Path("e.yaml"),
        rig_path=Path("r.yaml"),
        controller="blf",
        sets=["kp=2e3", "ki=1"],
        rate_hz=500.0,
        duration_s=0.2,
        seed=3,
    )
    assert flags == (
        "e.yaml", "--rig", "r.yaml", "--controller", "blf", "--set", "kp=2e3", "--set", "ki=1",
        "--rate", "500.0", "--duration", "0.2", "--seed", "3",
    )  # fmt: skip
    assert float(flags[flags.index("--duration") + 1]) == 0.2  # read back to the same value

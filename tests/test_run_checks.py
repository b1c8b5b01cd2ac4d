"""Issue 9's validation items end to end through the CLI: what `run`, `check` and `sweep` refuse
(exit 2, one line, nothing written) or run and report."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from ehs_bench import cli

from .conftest import QUICKSTART
from .logutil import decoded


def _refused(capsys: pytest.CaptureFixture[str], out: Path, argv: list[str], *needles: str):
    code = cli.main([*argv, "--out", str(out)])
    captured = capsys.readouterr()
    err = captured.err
    assert code == cli.EXIT_CONFIG, err
    assert captured.out == ""
    assert err.endswith("\n") and err.count("\n") == 1, err  # exactly one line
    assert re.match(r"ehs-bench: error: ", err) and "Traceback" not in err, err
    for needle in needles:
        assert needle in err, (needle, err)
    assert not out.exists()  # no folder, no log


# -- item 2: the silent supply transducer, in lockstep -----------------------------------
def test_a_silent_supply_transducer_trips_the_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The issue's exact injection on the quickstart (a position-only controller): before, the
    run completed (exit 0, 13 mm error) on the held 21 MPa while the supply fell to 2.1 MPa."""
    argv = ["run", str(QUICKSTART), "--json", "--out", str(tmp_path)]
    argv += ["--inject", "pressure_supply_dropout@2.0", "--inject", "supply_loss@2.5:fraction=0.1"]
    code = cli.main(argv)
    s = json.loads(capsys.readouterr().out)
    assert code == cli.EXIT_TRIPPED
    assert s["status"] == "tripped"
    (trip,) = s["trips"]  # the supply limit's stop is no stronger than the stale rule's
    assert trip["limit"] == "stale:pressure_supply" and trip["action"] == "stop"
    assert 2000 <= trip["cycle"] <= 2003  # the dropout at cycle 2000, stale after 3 cycles
    assert "pressure_supply" in trip["reason"]
    trips = [e for e in decoded(s["log"], "/bench/events") if e["kind"] == "trip"]
    assert trips and trips[0]["data"]["limit"] == "stale:pressure_supply"


def test_a_supply_limit_stops_on_a_stale_input_when_stale_only_warns(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], write_rig, write_experiment
) -> None:
    """With the stale rule only a warning, the supply limit (stop) fires its own action on its
    stale input, with a reason naming it."""
    rig = write_rig({"safety": {"stale": {"cycles": 3, "action": "warn"}}})
    exp = write_experiment(rig, {"duration_s": 3.0})
    argv = ["run", str(exp), "--json", "--out", str(tmp_path)]
    code = cli.main([*argv, "--inject", "pressure_supply_dropout@2.0"])
    s = json.loads(capsys.readouterr().out)
    assert code == cli.EXIT_TRIPPED
    (trip,) = s["trips"]
    assert trip["limit"] == "supply" and trip["action"] == "stop"
    assert "its input pressure_supply is stale" in trip["reason"]
    events = decoded(s["log"], "/bench/events")
    warned = [e for e in events if e["kind"] == "warning" and "limit" in e["data"]]
    assert [e["data"]["limit"] for e in warned] == ["stale:pressure_supply"]


# -- item 4: inverted soft limits are refused on load, not in pre-flight -------------------------
def test_inverted_soft_stroke_limits_exit_2_without_a_log(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], write_rig, write_experiment
) -> None:
    rig = write_rig({"safety": {"stroke": {"min_m": 0.024, "max_m": -0.024}}})
    exp = write_experiment(rig)
    out = tmp_path / "out"
    _refused(capsys, out, ["run", str(exp)], f"{rig}: safety.stroke.max_m: must be greater")


# -- item 5: a fault that would never happen -------------------------------------------------
@pytest.mark.parametrize(
    ("extra", "needles"),
    [
        (
            ["--inject", "lvdt_dropout@6"],
            ["--inject lvdt_dropout@6: at_s: 6 s", "quickstart.yaml: duration_s", "5 s"],
        ),
        # after the last cycle (t = 4.999 s) but before 5 s: still never
        (["--inject", "lvdt_dropout@4.9995"], ["--inject lvdt_dropout@4.9995: at_s"]),
        (
            ["--inject", "supply_loss@1.0", "--duration", "0.5"],
            ["--inject supply_loss@1.0: at_s: 1 s", "--duration makes it 0.5 s"],
        ),
        (
            ["--inject", "lvdt_dropout@1.0", "--duration", "1", "--rate", "100"],
            ["--duration with --rate makes it 1 s (100 cycles at 100 Hz, the last at t = 0.99 s)"],
        ),
    ],
)
def test_a_fault_past_the_end_of_the_run_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], extra: list[str], needles: list[str]
) -> None:
    _refused(capsys, tmp_path / "out", ["run", str(QUICKSTART), *extra], *needles)


def test_a_fault_in_the_file_past_the_end_is_refused_by_run_check_and_sweep(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], write_experiment
) -> None:
    exp = write_experiment(
        changes={"duration_s": 1.0, "faults": [{"kind": "bus_silence", "at_s": 0.5}]}
    )
    text = exp.read_text().replace("at_s: 0.5", "at_s: 1.0")
    exp.write_text(text)
    needles = [f"{exp}: faults.0: at_s: 1 s is not inside the run", "1 s (1000 cycles"]
    out = tmp_path / "out"
    _refused(capsys, out, ["run", str(exp)], *needles)
    _refused(capsys, out, ["sweep", str(exp), "--grid", "kp=1000,2000"], *needles)
    code = cli.main(["check", str(exp)])
    err = capsys.readouterr().err
    assert code == cli.EXIT_CONFIG and all(n in err for n in needles), err
    # a shorter --duration puts a fault that fits the file's length outside the run
    exp.write_text(text.replace("at_s: 1.0", "at_s: 0.5"))
    _refused(capsys, out, ["run", str(exp), "--duration", "0.5"], "faults.0: at_s: 0.5 s")
    sweep = ["sweep", str(exp), "--grid", "kp=1000,2000", "--duration", "0.5"]
    _refused(capsys, out, sweep, "faults.0: at_s: 0.5 s", "--duration makes it 0.5 s")


def test_a_fault_at_the_last_cycle_runs_and_one_outlasting_the_run_is_fine(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["run", str(QUICKSTART), "--duration", "0.2", "--json", "--out", str(tmp_path)]
    code = cli.main([*argv, "--inject", "load_step@0.199:force_N=10,duration_s=5"])
    s = json.loads(capsys.readouterr().out)
    assert code == cli.EXIT_OK, s
    faults = [e for e in decoded(s["log"], "/bench/events") if e["kind"] == "fault"]
    assert faults and faults[0]["cycle"] == 199


# -- item 16: the control rate against the reference -------------------------------------------
def test_a_rate_that_cannot_represent_the_reference_is_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The issue's case: --rate 1 on the quickstart's 1 Hz sine ran it sampled as zero."""
    needles = ["--rate: 1 Hz is not above 2 x the reference's bandwidth (1 Hz", "Nyquist"]
    _refused(capsys, tmp_path / "out", ["run", str(QUICKSTART), "--rate", "1"], *needles)
    code = cli.main(["check", str(QUICKSTART), "--rate", "1"])
    assert code == cli.EXIT_CONFIG and needles[0] in capsys.readouterr().err
    sweep = ["sweep", str(QUICKSTART), "--grid", "rate_hz=100,2", "--duration", "0.5"]
    _refused(capsys, tmp_path / "out", sweep, "--grid rate_hz=2: 2 Hz is not above 2 x")


def test_a_slow_rate_is_warned_on_stderr_in_the_log_and_in_the_summary(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = ["run", str(QUICKSTART), "--rate", "10", "--duration", "1", "--json"]
    code = cli.main([*argv, "--out", str(tmp_path)])
    captured = capsys.readouterr()
    assert code == cli.EXIT_OK, captured.err
    (line,) = captured.err.splitlines()
    assert line.startswith("ehs-bench: warning: --rate: 10 Hz is below 20 x the reference's")
    s = json.loads(captured.out)
    assert s["warnings"] == [line.removeprefix("ehs-bench: warning: ")]
    events = [e for e in decoded(s["log"], "/bench/events") if e["kind"] == "warning"]
    assert [e["message"] for e in events] == s["warnings"]
    assert cli.main(["check", str(QUICKSTART), "--rate", "10", "--json"]) == cli.EXIT_OK
    captured = capsys.readouterr()
    assert json.loads(captured.out)["warnings"] == s["warnings"]
    assert captured.err.startswith("ehs-bench: warning: --rate: 10 Hz")
    # at the file's 1 kHz: nothing to say
    assert cli.main(["check", str(QUICKSTART), "--json"]) == cli.EXIT_OK
    captured = capsys.readouterr()
    assert json.loads(captured.out)["warnings"] == [] and captured.err == ""


def test_the_rig_integrates_in_steps_no_longer_than_the_period_or_max_step():
    """The rule for the rig's integration step: each period is split into ceil(period /
    max_step_s) RK4 steps, so the step never exceeds the period (nor max_step_s, which the
    rig's load checks for RK4 stability): no rate needs a warning for it."""
    from ehs_bench.config import load_rig

    from .conftest import RIG_A, RIG_B

    for path in (RIG_A, RIG_B):
        sim = load_rig(path).simulation
        for rate in (1.0, 7.0, 333.3, 1000.0, 3000.0, 4000.0, 7000.0, 10000.0):
            period = 1.0 / rate
            h = period / sim.substeps(period)
            assert h <= period and h <= sim.max_step_s * (1 + 1e-8), (path, rate, h)


def test_the_dissertations_cases_and_the_quickstart_plan_without_warnings():
    """The rate rule is quiet on the shipped experiments at reproduce's rates (their references
    are at most 3 Hz, or transitions of 0.5 s: 300 samples and more per bandwidth period)."""
    from ehs_bench.config import load_experiment, load_rig
    from ehs_bench.plan import plan_run

    from .conftest import CONFIGS

    files = [*sorted((CONFIGS / "cases").glob("ch*/case*.yaml")), QUICKSTART]
    assert len(files) == 15
    for path in files:
        exp, rig_path = load_experiment(path)
        rig = load_rig(rig_path)
        for rate in (1000.0, 2000.0, 5000.0):
            plan = plan_run(exp.model_copy(update={"rate_hz": rate}), path, rig, force_gains=True)
            assert plan.warnings == (), (path, rate, plan.warnings)


def test_reproduce_at_a_rate_below_nyquist_names_the_flag(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = cli.main(["reproduce", "ch3", "--rate", "4", "--no-figures", "--out", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == cli.EXIT_CONFIG and err.count("\n") == 1, err
    assert "--rate: 4 Hz is not above 2 x the reference's bandwidth (3 Hz" in err, err

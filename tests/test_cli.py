"""The `ehs-bench` command-line contract: --json output, exit codes, one-line config errors."""

from __future__ import annotations

import json
import math
import multiprocessing
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from ehs_bench import cli

ROOT = Path(__file__).resolve().parent.parent
QUICKSTART = ROOT / "configs" / "experiments" / "quickstart.yaml"
RIG_A = ROOT / "configs" / "rigs" / "sim_rig_a.yaml"
EXP_NAME = "exp_under_test.yaml"
RIG_NAME = "rig_under_test.yaml"
METRIC_KEYS = {
    "rms_error_m",
    "max_abs_error_m",
    "mean_abs_error_m",
    "max_abs_current_ma",
    "saturated_fraction",
}


def _cli(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    env = os.environ | {"PYTHONPATH": str(ROOT)}
    return subprocess.run(
        [sys.executable, "-m", "ehs_bench.cli", *args],
        capture_output=True,
        text=True,
        cwd=cwd,
        env=env,
        timeout=120,
    )


def _strict_json(text: str) -> dict:
    def no_constant(name: str) -> None:
        raise ValueError(f"not strict JSON: {name}")

    return json.loads(text, parse_constant=no_constant)


def _is_number(value: object) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


# -- end to end ----------------------------------------------------------------------------
def test_run_json_contract(tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = _cli(
        "run", str(QUICKSTART), "--json", "--duration", "0.2", "--out", str(out), cwd=tmp_path
    )
    assert proc.returncode == cli.EXIT_OK, proc.stderr
    assert len(proc.stdout.splitlines()) == 1  # exactly one JSON object, nothing else
    s = _strict_json(proc.stdout)
    assert isinstance(s, dict)

    assert s["status"] == "completed"
    assert s["controller"] == "pi_ff"
    assert s["rig"] == "sim_rig_a"
    assert s["mode"] == "lockstep"
    assert s["rate_hz"] == 1000.0
    assert s["n_cycles"] == 200 and isinstance(s["n_cycles"], int)
    assert s["duration_s"] == pytest.approx(0.2)
    assert _is_number(s["wall_s"]) and s["wall_s"] > 0
    for block in ("metrics", "metrics_true"):  # metrics_true: the rig is simulated
        assert set(s[block]) >= METRIC_KEYS
        assert all(_is_number(s[block][k]) for k in METRIC_KEYS)
    m = s["metrics"]
    assert 0 <= m["mean_abs_error_m"] <= m["rms_error_m"] <= m["max_abs_error_m"] < 0.01
    assert 0 <= m["saturated_fraction"] <= 1
    assert isinstance(s["timing"]["overruns"], int)
    assert set(s["timing"]["compute_us"]) >= {"p50", "p99", "max"}
    assert all(_is_number(v) for v in s["timing"]["compute_us"].values())
    assert s["trips"] == []
    log = Path(s["log"])
    assert log.suffix == ".mcap" and log.is_file() and log.parent == out
    assert list(out.glob("*.mcap")) == [log]


def test_run_human_output_names_the_log(tmp_path: Path) -> None:
    out = tmp_path / "out"
    proc = _cli("run", str(QUICKSTART), "--duration", "0.2", "--out", str(out), cwd=tmp_path)
    assert proc.returncode == cli.EXIT_OK, proc.stderr
    assert proc.stdout.startswith("completed: pi_ff on sim_rig_a")
    (log,) = out.glob("*.mcap")
    assert f"log: {log}" in proc.stdout


def test_config_error_from_a_real_process(tmp_path: Path) -> None:
    out = tmp_path / "out"
    exp = tmp_path / EXP_NAME
    text = QUICKSTART.read_text().replace("kff: 100.0", "kq: 1.0")
    exp.write_text(text.replace("rig: ../rigs/sim_rig_a.yaml", f"rig: {RIG_A}"))
    proc = _cli("run", str(exp), "--json", "--out", str(out), cwd=tmp_path)
    assert proc.returncode == cli.EXIT_CONFIG
    assert proc.stdout == ""
    assert proc.stderr.count("\n") == 1
    assert EXP_NAME in proc.stderr and "controller.gains.kq" in proc.stderr
    assert not out.exists()


def test_controllers_lists_the_registry(tmp_path: Path) -> None:
    script = Path(sys.executable).with_name("ehs-bench")
    if script.exists():  # the installed console script
        proc = subprocess.run([str(script), "controllers"], capture_output=True, text=True)
    else:
        proc = _cli("controllers", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    from ehs_bench.controllers import REGISTRY

    listed = [line.split()[0] for line in proc.stdout.splitlines() if line and line[0] != " "]
    assert listed == sorted(REGISTRY) and "pi_ff" in listed
    assert "kp=" in proc.stdout


def test_controllers_in_process(capsys: pytest.CaptureFixture[str]) -> None:
    from ehs_bench.controllers import REGISTRY

    assert cli.main(["controllers"]) == cli.EXIT_OK
    listed = capsys.readouterr().out
    for name in REGISTRY:
        assert f"{name} " in listed


# -- bad input: exit 2, one line naming the file and key, nothing started ----------------------
class Case:
    """A copy of quickstart and rig A in tmp_path, edited as text, run through main()."""

    def __init__(self, tmp_path: Path) -> None:
        self.dir = tmp_path
        self.exp = tmp_path / "experiments" / EXP_NAME
        self.rig = tmp_path / "rigs" / RIG_NAME
        self.out = tmp_path / "out"
        self.exp.parent.mkdir()
        self.rig.parent.mkdir()
        self.exp_text = QUICKSTART.read_text().replace("sim_rig_a.yaml", RIG_NAME)
        self.rig_text = RIG_A.read_text()

    def edit_exp(self, old: str, new: str) -> Case:
        assert old in self.exp_text, old
        self.exp_text = self.exp_text.replace(old, new, 1)
        return self

    def edit_rig(self, old: str, new: str) -> Case:
        assert old in self.rig_text, old
        self.rig_text = self.rig_text.replace(old, new, 1)
        return self

    def run(self, capsys: pytest.CaptureFixture[str], *extra: str) -> tuple[int, str]:
        self.exp.write_text(self.exp_text)
        self.rig.write_text(self.rig_text)
        argv = ["run", str(self.exp), "--json", "--duration", "0.2", "--out", str(self.out)]
        code = cli.main([*argv, *extra])
        captured = capsys.readouterr()
        assert captured.out == ""
        assert not self.out.exists() or not list(self.out.rglob("*.mcap"))
        assert not multiprocessing.active_children()  # no log writer was started
        return code, captured.err


def _assert_config_error(code: int, err: str, *needles: str) -> None:
    assert code == cli.EXIT_CONFIG, err
    assert err.endswith("\n") and err.count("\n") == 1, err  # exactly one line
    assert re.match(r"ehs-bench( run)?: error: ", err), err
    assert "Traceback" not in err
    for needle in needles:
        assert needle in err, (needle, err)


@pytest.fixture
def case(tmp_path: Path) -> Case:
    return Case(tmp_path)


def test_case_baseline_runs(case: Case, capsys: pytest.CaptureFixture[str]) -> None:
    # the unedited copies are valid: every failure below is the edit's doing
    case.exp.write_text(case.exp_text)
    case.rig.write_text(case.rig_text)
    argv = ["run", str(case.exp), "--json", "--duration", "0.01", "--out", str(case.out)]
    assert cli.main(argv) == cli.EXIT_OK
    assert _strict_json(capsys.readouterr().out)["n_cycles"] == 10
    assert len(list(case.out.glob("*.mcap"))) == 1


@pytest.mark.parametrize(
    ("target", "old", "new", "key"),
    [
        # unknown keys
        ("exp", "seed: 0", "seed: 0\nsede: 1", "sede"),
        ("rig", "bits: 16}", "bits: 16, foo: 1}", "devices.sensors.lvdt.foo"),
        (
            "rig",
            "  max_step_s: 5.0e-4",
            "  max_step_s: 5.0e-4\n  max_step: 2",
            "simulation.max_step",
        ),
        ("exp", "kff: 100.0", "kq: 1.0", "controller.gains.kq"),
        ("exp", "kind: sine,", "kind: sine, periode_s: 1,", "reference.periode_s"),
        # wrong types
        ("exp", "duration_s: 5.0", 'duration_s: "five"', "duration_s"),
        ("rig", "bits: 16}", "bits: 16.5}", "devices.sensors.lvdt.bits"),
        ("exp", "log: {dir: logs}", "log: [logs]", "log"),
        (
            "exp",
            "gains: {kp: 1500.0, ki: 200.0, kff: 100.0}",
            "gains: [1500.0]",
            "controller.gains",
        ),
        ("rig", "  load: {kind: constant, force_N: 0.0}", "  load: [0.0]", "simulation.load"),
        ("exp", "kp: 1500.0", "kp: fast", "controller.gains.kp"),
        ("exp", "seed: 0", "seed: 1.5", "seed"),
        ("exp", "seed: 0", "seed: -1", "seed"),
        ("rig", "valve_dynamics: true", "valve_dynamics: yes", "simulation.plant.valve_dynamics"),
        ("exp", "rate_hz: 1000.0", "rate_hz: .inf", "rate_hz"),
        ("exp", "duration_s: 5.0", "duration_s: 0.0005", "duration_s"),
        # values that do not exist
        ("exp", "name: pi_ff", "name: lqr", "controller.name"),
        ("exp", "kind: sine", "kind: ramp", "reference.kind"),
        ("exp", "mode: auto", "mode: turbo", "mode"),
        ("rig", "interface: ehs_loopback", "interface: nosuchbus", "bus.interface"),
        (
            "rig",
            "initial_position_m: 0.0",
            "initial_position_m: 0.5",
            "simulation.initial_position_m",
        ),
        ("exp", "rate_hz: 1000.0", "rate_hz: 20000.0", "rate_hz"),
    ],
)
def test_bad_value_names_file_and_key(
    case: Case,
    capsys: pytest.CaptureFixture[str],
    target: str,
    old: str,
    new: str,
    key: str,
) -> None:
    (case.edit_exp if target == "exp" else case.edit_rig)(old, new)
    code, err = case.run(capsys)
    name = EXP_NAME if target == "exp" else RIG_NAME
    _assert_config_error(code, err, f"{name}: {key}: ")


def test_missing_experiment_file(case: Case, capsys: pytest.CaptureFixture[str]) -> None:
    code = cli.main(["run", str(case.dir / "nope.yaml"), "--out", str(case.out)])
    _assert_config_error(code, capsys.readouterr().err, "nope.yaml", "file not found")
    assert not case.out.exists()


def test_missing_rig_file_names_the_experiment_key(
    case: Case, capsys: pytest.CaptureFixture[str]
) -> None:
    case.edit_exp(RIG_NAME, "no_such_rig.yaml")
    code, err = case.run(capsys)
    _assert_config_error(code, err, f"{EXP_NAME}: rig: ", "no_such_rig.yaml", "file not found")


def test_rig_flag_missing_file(case: Case, capsys: pytest.CaptureFixture[str]) -> None:
    code, err = case.run(capsys, "--rig", str(case.dir / "gone.yaml"))
    _assert_config_error(code, err, "--rig: ", "gone.yaml", "file not found")


def test_rig_flag_overrides_experiment_rig(case: Case, capsys: pytest.CaptureFixture[str]) -> None:
    # a broken rig given by --rig is the one reported, and by its own file name
    bad = case.dir / "other_rig.yaml"
    bad.write_text(case.rig_text.replace("bits: 16}", "bits: sixteen}", 1))
    code, err = case.run(capsys, "--rig", str(bad))
    _assert_config_error(code, err, "other_rig.yaml: devices.sensors.lvdt.bits: ")


def test_unknown_controller_flag(case: Case, capsys: pytest.CaptureFixture[str]) -> None:
    code, err = case.run(capsys, "--controller", "lqr")
    _assert_config_error(code, err, "--controller: ", "'lqr'", "pi_ff")


def test_invalid_yaml_names_file_and_line(case: Case, capsys: pytest.CaptureFixture[str]) -> None:
    case.edit_exp("seed: 0", "\tseed: 0")
    line = case.exp_text.splitlines().index("\tseed: 0") + 1
    code, err = case.run(capsys)
    _assert_config_error(code, err, f"{EXP_NAME}: line {line}, ", "invalid YAML")


def test_unclosed_bracket_in_rig(case: Case, capsys: pytest.CaptureFixture[str]) -> None:
    case.edit_rig("bits: 16}", "bits: 16")
    code, err = case.run(capsys)
    _assert_config_error(code, err, f"{RIG_NAME}: line ", "invalid YAML")


def test_duplicate_key_names_file_and_line(case: Case, capsys: pytest.CaptureFixture[str]) -> None:
    case.edit_exp("seed: 0", "seed: 0\nseed: 1")
    line = case.exp_text.splitlines().index("seed: 1") + 1
    code, err = case.run(capsys)
    _assert_config_error(code, err, f"{EXP_NAME}: line {line}, ", "duplicate key 'seed'")


def test_nested_duplicate_key(case: Case, capsys: pytest.CaptureFixture[str]) -> None:
    case.edit_rig("    m: 0.5 ", "    m: 0.5\n    m: 0.6 ")
    code, err = case.run(capsys)
    _assert_config_error(code, err, f"{RIG_NAME}: line ", "duplicate key 'm'")


def _without_simulation(text: str, interface: str) -> str:
    return text.split("simulation:")[0].replace("ehs_loopback", interface)


def test_lockstep_needs_a_simulated_rig(case: Case, capsys: pytest.CaptureFixture[str]) -> None:
    case.rig_text = _without_simulation(case.rig_text, "socketcan")
    case.edit_exp("mode: auto", "mode: lockstep")
    code, err = case.run(capsys)
    _assert_config_error(code, err, f"{EXP_NAME}: mode: ", "lockstep", RIG_NAME)


def test_lockstep_flag_needs_a_simulated_rig(
    case: Case, capsys: pytest.CaptureFixture[str]
) -> None:
    case.rig_text = _without_simulation(case.rig_text, "socketcan")
    code, err = case.run(capsys, "--mode", "lockstep")
    _assert_config_error(code, err, "mode: ", "lockstep")


@pytest.mark.parametrize("interface", ["virtual", "ehs_loopback"])
def test_in_process_bus_without_simulation(
    case: Case, capsys: pytest.CaptureFixture[str], interface: str
) -> None:
    case.rig_text = _without_simulation(case.rig_text, interface)
    code, err = case.run(capsys)
    _assert_config_error(code, err, f"{RIG_NAME}: bus.interface: ", "simulation")


@pytest.mark.parametrize("value", ["-1", "0", "nan", "inf", "0.0005", "1e-9"])
def test_bad_duration_flag(case: Case, capsys: pytest.CaptureFixture[str], value: str) -> None:
    case.exp.write_text(case.exp_text)
    case.rig.write_text(case.rig_text)
    code = cli.main(["run", str(case.exp), "--duration", value, "--out", str(case.out)])
    _assert_config_error(code, capsys.readouterr().err, "--duration: ")
    assert not case.out.exists()


def test_negative_seed_flag(case: Case, capsys: pytest.CaptureFixture[str]) -> None:
    code, err = case.run(capsys, "--seed", "-3")
    _assert_config_error(code, err, "--seed: ")


def test_out_is_a_file(case: Case, capsys: pytest.CaptureFixture[str]) -> None:
    case.out.write_text("not a folder")
    code, err = case.run(capsys)
    _assert_config_error(code, err, "--out: ", "not a folder")


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "x.yaml", "--frobnicate"],
        ["run", "x.yaml", "--duration", "five"],
        ["run", "x.yaml", "--seed", "1.5"],
        ["run", "x.yaml", "--mode", "turbo"],
        ["run"],
        ["fly"],
        [],
    ],
)
def test_usage_error_exits_2_with_one_line(
    argv: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    code = cli.main(argv)
    _assert_config_error(code, capsys.readouterr().err, "ehs-bench")


def test_help_exits_0(capsys: pytest.CaptureFixture[str]) -> None:
    assert cli.main(["run", "--help"]) == cli.EXIT_OK
    assert "--duration" in capsys.readouterr().out


def test_unexpected_exception_is_exit_1_one_line(
    case: Case, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    import ehs_bench.bench

    def boom(*args: object, **kwargs: object) -> None:
        raise RuntimeError("boom\nsecond line")

    monkeypatch.delenv("EHS_BENCH_DEBUG", raising=False)
    monkeypatch.setattr(ehs_bench.cli.run, "execute", boom)
    case.exp.write_text(case.exp_text)
    case.rig.write_text(case.rig_text)
    code = cli.main(["run", str(case.exp), "--out", str(case.out)])
    err = capsys.readouterr().err
    assert code == cli.EXIT_INTERNAL
    assert err.count("\n") == 1 and "Traceback" not in err
    assert "internal error: RuntimeError: boom second line" in err


def test_json_has_no_nan() -> None:
    from ehs_bench.bench import finite

    assert finite({"a": float("nan"), "b": [1.0, float("inf")], "c": "x"}) == {
        "a": None,
        "b": [1.0, None],
        "c": "x",
    }


def test_aborted_run_exits_3_with_strict_json(
    case: Case, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    # an operator stop before the first cycle: status aborted, exit 3, and the empty metrics
    # (NaN inside) still print as strict JSON
    import ehs_bench.bench

    real_execute = ehs_bench.bench.execute

    def stop_at_once(*args: object, on_runner=None, **kwargs: object):
        def hook(runner) -> None:
            runner.request_stop("test stop")
            if on_runner is not None:
                on_runner(runner)

        return real_execute(*args, on_runner=hook, **kwargs)

    monkeypatch.setattr(ehs_bench.cli.run, "execute", stop_at_once)
    case.exp.write_text(case.exp_text)
    case.rig.write_text(case.rig_text)
    code = cli.main(["run", str(case.exp), "--json", "--duration", "0.2", "--out", str(case.out)])
    captured = capsys.readouterr()
    assert code == cli.EXIT_TRIPPED, captured.err
    s = _strict_json(captured.out)
    assert s["status"] == "aborted"
    assert s["n_cycles"] == 0
    assert Path(s["log"]).is_file()


# -- --set and --rate: tuning from the command line --------------------------------------------
def _run_json(capsys: pytest.CaptureFixture[str], tmp_path: Path, *extra: str) -> dict:
    argv = ["run", str(QUICKSTART), "--json", "--duration", "0.5", "--out", str(tmp_path)]
    assert cli.main([*argv, *extra]) == cli.EXIT_OK
    return _strict_json(capsys.readouterr().out)


def test_set_overrides_a_gain_for_the_run_and_its_log(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from ehs_bench.logread import read_log

    base = _run_json(capsys, tmp_path / "a")
    stiff = _run_json(capsys, tmp_path / "b", "--set", "kp=3000", "--set", "kff=100")
    # a stiffer proportional gain on the same plant and reference tracks more closely (PI+FF
    # on rig A is far from its stability limit at kp = 3000: 1 s runs gave 0.97 and 0.54 mm)
    assert stiff["metrics"]["rms_error_m"] < 0.8 * base["metrics"]["rms_error_m"]
    log = read_log(stiff["log"])
    gains = log.experiment["controller"]["gains"]
    assert (gains["kp"], gains["ki"], gains["kff"]) == (3000.0, 200.0, 100.0)


def test_rate_flag_sets_the_control_rate(tmp_path: Path, capsys: pytest.CaptureFixture[str]):
    s = _run_json(capsys, tmp_path, "--rate", "2000")
    assert s["rate_hz"] == 2000.0 and s["n_cycles"] == 1000


@pytest.mark.parametrize(
    ("extra", "needles"),
    [
        (["--set", "kpp=1"], ["--set kpp: unknown key", "'kp'", "pi_ff gains"]),
        (["--set", "kp=fast"], ["--set kp: ", "valid number"]),
        (["--set", "kp"], ["--set kp: expected key=value"]),
        (["--set", "kp=1", "--set", "kp=2"], ["--set kp: given twice"]),
        (["--set", "kp={a: 1}"], ["--set kp: expected a number"]),
        (["--rate", "0"], ["--rate: expected a positive rate"]),
        (["--rate", "nan"], ["--rate: expected a positive rate"]),
        (["--rate", "333"], ["--duration with --rate: 0.2 s is 66.6 cycles at 333 Hz"]),
        (["--rate", "20000"], ["--rate: 20000 Hz exceeds the rig's max_rate_hz"]),
    ],
)
def test_bad_set_or_rate_is_one_line_and_runs_nothing(
    case: Case, capsys: pytest.CaptureFixture[str], extra: list[str], needles: list[str]
) -> None:
    case.exp_text = case.exp_text.replace("duration_s: 5.0", "duration_s: 0.2")
    code, err = case.run(capsys, *extra)
    _assert_config_error(code, err, *needles)


def test_check_with_set_rejects_eps2_at_4_k2(capsys: pytest.CaptureFixture[str]) -> None:
    case1 = ROOT / "configs" / "cases" / "ch5" / "case1.yaml"
    assert cli.main(["check", str(case1), "--json"]) == cli.EXIT_OK
    capsys.readouterr()
    # Theorem 5.2 needs eps2 < 4 k2 = 2800 with the printed k2 = 700
    assert cli.main(["check", str(case1), "--json", "--set", "eps2=2800"]) == cli.EXIT_CONFIG
    report = _strict_json(capsys.readouterr().out)
    failing = [c["name"] for c in report["checks"] if not c["holds"]]
    assert failing == ["Theorem 5.2: eps2 < 4 k2"]


def test_rate_against_the_files_duration_names_both(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code = cli.main(["run", str(QUICKSTART), "--rate", "333.3", "--out", str(tmp_path)])
    _assert_config_error(
        code,
        capsys.readouterr().err,
        "--rate with ",
        "quickstart.yaml: duration_s: 5 s is 1666.5 cycles",
    )
    assert not list(tmp_path.glob("*.mcap"))


def test_metrics_of_no_cycle_are_not_a_number() -> None:
    import numpy as np

    from ehs_bench.metrics import tracking_metrics

    empty = np.array([])
    m = tracking_metrics(empty, empty, empty.astype(bool))
    assert set(m) == METRIC_KEYS and all(math.isnan(v) for v in m.values())

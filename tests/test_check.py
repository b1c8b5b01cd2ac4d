"""`ehs-bench check` and the gain gate on `run`."""

from __future__ import annotations

import json

from ehs_bench import cli
from ehs_bench.core.loading import read_yaml

from .conftest import CONFIGS


def case_with_gains(tmp_path, gains: dict) -> str:
    import yaml

    src = CONFIGS / "cases" / "ch5" / "case1.yaml"
    data = read_yaml(src)
    data["rig"] = str((src.parent / data["rig"]).resolve())
    data["controller"] = {"name": "blf_hgdob", "gains": gains}
    data["log"] = {"dir": str(tmp_path / "logs")}
    path = tmp_path / "case.yaml"
    path.write_text(yaml.safe_dump(data))
    return str(path)


def test_printed_chapter5_gains_pass(tmp_path, capsys):
    exp = case_with_gains(tmp_path, {})
    assert cli.main(["check", exp, "--json"]) == cli.EXIT_OK
    report = json.loads(capsys.readouterr().out)
    assert report["ok"] and report["controller"] == "blf_hgdob"
    names = " ".join(c["name"] for c in report["checks"])
    assert "kb" in names and "eps2" in names and "eps3" in names


def test_eps2_at_or_above_4_k2_is_rejected_by_check_and_run(tmp_path, capsys):
    exp = case_with_gains(tmp_path, {"k2": 700.0, "eps2": 2800.0})  # eps2 = 4 k2 exactly
    assert cli.main(["check", exp]) == cli.EXIT_CONFIG
    out = capsys.readouterr().out
    assert "FAILS" in out and "eps2" in out
    assert cli.main(["run", exp, "--duration", "0.01"]) == cli.EXIT_CONFIG
    err = capsys.readouterr().err
    assert "eps2" in err and "--force-gains" in err and err.count("\n") == 1
    assert not (tmp_path / "logs").exists()  # refused before anything started


def test_force_gains_runs_and_logs_the_override(tmp_path, capsys):
    from .logutil import decoded

    exp = case_with_gains(tmp_path, {"k2": 700.0, "eps2": 2800.0})
    code = cli.main(["run", exp, "--duration", "0.01", "--force-gains", "--json"])
    assert code == cli.EXIT_OK
    log = json.loads(capsys.readouterr().out)["log"]
    warnings = [e for e in decoded(log, "/bench/events") if e["kind"] == "warning"]
    assert any("eps2" in e["message"] and "overridden" in e["message"] for e in warnings)


def test_z1_outside_kb_at_start_is_rejected(tmp_path, capsys):
    exp = case_with_gains(tmp_path, {"kb": 1e-6})
    import yaml

    data = yaml.safe_load(open(exp))
    data["reference"] = {
        "kind": "sine",
        "amplitude_m": 0.02,
        "frequency_hz": 0.5,
        "offset_m": 0.001,
    }  # xd(0) = 1 mm, the piston at 0: |z1(0)| = 1 mm
    open(exp, "w").write(yaml.safe_dump(data))
    assert cli.main(["check", exp]) == cli.EXIT_CONFIG
    assert "z1" in capsys.readouterr().out

"""`ehs-bench montecarlo`: the sample plan, the study's statistics from its own table, resume,
the worst point's `run` command, and the dotted `--set` keys it is built on."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import shlex
from pathlib import Path

import numpy as np
import pytest
import yaml

from ehs_bench import cli
from ehs_bench.core.loading import ConfigError
from ehs_bench.sweep.montecarlo import Dist, parse_dist, parse_vary, samples, unit_plan

ROOT = Path(__file__).resolve().parent.parent
CASE3 = ROOT / "configs" / "cases" / "ch5" / "case3.yaml"
RIGS = ROOT / "configs" / "rigs"
VARY = ("--vary", "plant_scale.h1=uniform(0.6,1.4)", "--vary", "plant_scale.h2=uniform(0.6,1.4)")
SHORT = ("--duration", "0.5")
SAMPLES = 3


def _main(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(list(argv))
    return code, out.getvalue(), err.getvalue()


def _study(out: Path, *extra: str, code: int = cli.EXIT_OK) -> dict:
    argv = ["montecarlo", str(CASE3), *VARY, "--samples", str(SAMPLES), *SHORT]
    got, stdout, err = _main(
        *argv, "--controller", "clf,blf_hgdob", "--jobs", "2", *extra, "--out", str(out), "--json"
    )
    assert got == code, err
    return json.loads(stdout)


def _lines(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "results.jsonl").read_text().splitlines()]


@pytest.fixture(scope="module")
def study(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("mc") / "study"
    return out, _study(out)


# -- the sample plan -------------------------------------------------------------------------
@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("uniform(1)", "uniform takes 2 numbers, got 1"),
        ("uniform(2,1)", "needs a < b"),
        ("normal(1,0)", "sigma > 0"),
        ("normal(a,1)", "takes finite numbers"),
        ("randint(0.5,3)", "integers a <= b"),
        ("choice()", "at least one value"),
        ("gauss(0,1)", "expected uniform(a,b), normal(mu,sigma)"),
        ("0.7", "expected uniform(a,b)"),
    ],
)
def test_a_bad_distribution_names_the_key_and_the_form(text: str, needle: str) -> None:
    with pytest.raises(ConfigError, match=r"^--vary plant_scale\.h1=") as exc:
        parse_dist("plant_scale.h1", text)
    assert needle in str(exc.value)


def test_vary_flags_are_read_in_order_and_once() -> None:
    vary = parse_vary(["b=uniform(0,1)", "a=choice(1,2)"])
    assert list(vary) == ["b", "a"] and vary["a"] == Dist("choice", (1, 2))
    with pytest.raises(ConfigError, match="--vary b: given twice"):
        parse_vary(["b=uniform(0,1)", "b=uniform(0,2)"])
    with pytest.raises(ConfigError, match="--vary: expected at least one"):
        parse_vary([])


def test_latin_hypercube_puts_one_sample_in_each_stratum_of_every_axis() -> None:
    n = 50
    u = unit_plan(n, 3, "lhs", seed=7)
    for axis in u.T:  # the definition of a Latin hypercube
        assert sorted(np.floor(axis * n).astype(int)) == list(range(n))
    assert np.array_equal(u, unit_plan(n, 3, "lhs", seed=7))  # one study seed, one plan
    assert not np.array_equal(u, unit_plan(n, 3, "lhs", seed=8))


@pytest.mark.parametrize("sampler", ["sobol", "random"])
def test_sobol_and_random_plans_grow_without_changing_their_first_samples(sampler: str) -> None:
    small, big = unit_plan(16, 2, sampler, 3), unit_plan(64, 2, sampler, 3)  # type: ignore[arg-type]
    assert np.array_equal(small, big[:16])
    assert ((big > 0) & (big < 1)).all()


def test_each_distribution_is_its_inverse_cdf() -> None:
    assert Dist("uniform", (0.6, 1.4)).value(0.25) == pytest.approx(0.8)
    # Phi(1) = 0.8413447460685429: one sigma above the mean (a table value)
    assert Dist("normal", (2.0, 0.5)).value(0.8413447460685429) == pytest.approx(2.5, abs=1e-12)
    assert Dist("normal", (2.0, 0.5)).value(0.5) == pytest.approx(2.0, abs=1e-15)
    assert [Dist("choice", ("a", "b", "c")).value(u) for u in (0.0, 0.34, 0.99)] == ["a", "b", "c"]
    got = [Dist("randint", (3, 5)).value(u) for u in (0.01, 0.5, 0.999)]
    assert got == [3, 4, 5] and all(isinstance(v, int) for v in got)


def test_a_normal_plan_has_the_mean_and_spread_it_asks_for() -> None:
    vary = {"x": Dist("normal", (1.0, 0.1)), "s": Dist("randint", (0, 9))}
    drawn = samples(vary, 4000, "lhs", 0)
    x = np.array([d["x"] for d in drawn])
    assert abs(x.mean() - 1.0) < 0.002 and abs(x.std() - 0.1) < 0.002
    counts = np.bincount([d["s"] for d in drawn], minlength=10)
    assert (counts == 400).all()  # stratified: every seed exactly as often


# -- refusals: before anything runs ----------------------------------------------------------
@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--vary", "foo.bar=uniform(0,1)"], "--vary foo.bar: not a key this flag sets"),
        (["--vary", "plant.zzz=uniform(0,1)"], "--vary plant.zzz: plant has no key 'zzz'"),
        (["--vary", "plant_scale.k=uniform(-1,1)"], "plant_scale.k: expected a positive factor"),
        (["--vary", "rate_hz=uniform(1000,2000)"], "rate_hz=choice(1000,2000,5000)"),
        (["--vary", "seed=uniform(0,5)"], "seeds are integers"),
        (["--vary", "seed=randint(0,3)", "--seed", "1"], "--vary seed: also given with --seed"),
        (["--set", "plant_scale.h1=0.9"], "--vary plant_scale.h1: also given with --set"),
        (["--controller", "clf,clf"], "--controller: clf given twice"),
        (["--controller", "clf,"], "expected NAME[,NAME...]"),
        (["--samples", "0"], "--samples: 0 samples"),
    ],
)
def test_a_bad_study_is_refused_naming_the_flag(
    tmp_path: Path, extra: list[str], needle: str
) -> None:
    argv = ["montecarlo", str(CASE3), *VARY, *SHORT, "--out", str(tmp_path / "o")]
    if "--samples" not in extra:
        argv += ["--samples", "2"]
    code, out, err = _main(*argv, "--jobs", "1", *extra)
    assert code == cli.EXIT_CONFIG, err
    assert needle in err and err.count("\n") == 1 and out == ""
    assert not (tmp_path / "o").exists()  # nothing ran, nothing written


def test_a_real_rig_is_refused(tmp_path: Path) -> None:
    argv = ["montecarlo", str(CASE3), "--rig", str(RIGS / "rig_a_socketcan.yaml"), *VARY]
    code, _, err = _main(*argv, "--samples", "2", "--jobs", "1", "--out", str(tmp_path / "o"))
    assert code == cli.EXIT_CONFIG and "no `simulation` block: a Monte Carlo study" in err


# -- a study: its table, its statistics, its worst point -----------------------------------
def _table(out: Path) -> list[dict[str, str]]:
    with (out / "points.csv").open(newline="") as f:
        return list(csv.DictReader(f))


def test_the_table_holds_every_point_exactly(study: tuple[Path, dict]) -> None:
    out, report = study
    rows, lines = _table(out), {d["index"]: d for d in _lines(out)}
    assert report["status"] == "completed" and report["n_points"] == 2 * SAMPLES == len(rows)
    assert report["log"] == "summary" and all(d["summary"]["log"] is None for d in lines.values())
    for row in rows:
        d = lines[int(row["index"])]
        assert row["controller"] == d["controller"] and int(row["sample"]) == d["sample"]
        assert float(row["plant_scale.h1"]) == d["values"]["plant_scale.h1"]  # repr: exact
        mt = d["summary"]["metrics_true"]
        assert float(row["true.max_abs_error_m"]) == mt["max_abs_error_m"]
        assert int(row["n_cycles"]) == 500
    # paired: every controller ran every sample with the same values
    by_sample: dict[str, set] = {}
    for row in rows:
        by_sample.setdefault(row["sample"], set()).add(
            (row["plant_scale.h1"], row["plant_scale.h2"])
        )
    assert len(by_sample) == SAMPLES and all(len(v) == 1 for v in by_sample.values())


def test_the_statistics_are_the_tables(study: tuple[Path, dict]) -> None:
    """Every figure of study.json recomputed with numpy from points.csv."""
    out, report = study
    rows = _table(out)
    kb = report["kb_m"]
    assert kb == 1e-3  # blf_hgdob's kb of chapter 5 (section 5.5): CLF is judged by it too
    assert json.loads((out / "study.json").read_text()) == report
    for stats in report["per_controller"]:
        mine = [r for r in rows if r["controller"] == stats["controller"]]
        done = [r for r in mine if r["status"] == "completed"]
        ran = [r for r in mine if r["status"] in ("completed", "tripped")]
        assert stats["runs"] == len(mine) and stats["completed"] == len(done)
        broke = [float(r["true.max_abs_error_m"]) >= kb for r in ran]
        assert stats["broke_kb_share"] == pytest.approx(sum(broke) / len(broke), abs=0)
        for key in ("rms_error_m", "max_abs_error_m"):
            values = np.array([float(r[f"true.{key}"]) for r in done])
            got = stats[f"metrics_true.{key}"]
            for q in (50, 90, 95, 99):
                assert got[f"p{q}"] == pytest.approx(np.percentile(values, q), rel=1e-12)
            assert got["max"] == values.max()
    clf, hgdob = report["per_controller"]
    assert clf["broke_kb_share"] == 1.0 and hgdob["broke_kb_share"] == 0.0  # chapter 5's point


def test_the_worst_points_command_reproduces_it(study: tuple[Path, dict], tmp_path: Path) -> None:
    _, report = study
    for stats in report["per_controller"]:
        w = stats["worst"]
        argv = shlex.split(w["command"])
        assert argv[:2] == ["ehs-bench", "run"]
        code, out, err = _main(*argv[1:], "--out", str(tmp_path), "--json")
        assert code == cli.EXIT_OK, err
        assert json.loads(out)["metrics_true"]["max_abs_error_m"] == w["max_abs_error_m"]


def test_a_rerun_into_the_folder_resumes(study: tuple[Path, dict], tmp_path: Path) -> None:
    out, first = study
    copy = tmp_path / "again"
    copy.mkdir()
    lines = (out / "results.jsonl").read_text().splitlines()
    # a study killed while writing its third line: the first two are kept, the rest reruns
    (copy / "results.jsonl").write_text("\n".join(lines[:2]) + "\n" + lines[2][:40])
    again = _study(copy)
    assert again["points_resumed"] == 2 and again["points_run"] == 2 * SAMPLES - 2
    for a, b in zip(first["per_controller"], again["per_controller"], strict=True):
        assert {k: v for k, v in a.items() if k != "worst"} == {
            k: v for k, v in b.items() if k != "worst"
        }
        assert a["worst"]["max_abs_error_m"] == b["worst"]["max_abs_error_m"]
    third = _study(copy)
    assert third["points_run"] == 0 and third["points_resumed"] == 2 * SAMPLES


def test_a_changed_input_is_run_again(study: tuple[Path, dict], tmp_path: Path) -> None:
    out, _ = study
    copy = tmp_path / "changed"
    copy.mkdir()
    (copy / "results.jsonl").write_text((out / "results.jsonl").read_text())
    again = _study(copy, "--set", "load.force_N=-300")  # another plant: nothing carries over
    assert again["points_resumed"] == 0 and again["points_run"] == 2 * SAMPLES
    # said on stderr (without --json): the earlier results are kept, not used
    argv = ["montecarlo", str(CASE3), *VARY, "--samples", str(SAMPLES), *SHORT, "--jobs", "2"]
    code, _, err = _main(*argv, "--controller", "clf,blf_hgdob", "--out", str(copy))
    assert code == cli.EXIT_OK, err
    assert f"resuming: {2 * SAMPLES} of {2 * SAMPLES} points complete" in err  # the first inputs
    assert f"({2 * SAMPLES} finished results there are for other inputs" in err


def test_log_all_writes_one_log_a_point_and_resume_needs_it(tmp_path: Path) -> None:
    out = tmp_path / "logs"
    argv = ["montecarlo", str(CASE3), "--vary", "plant_scale.h1=uniform(0.6,1.4)", "--samples"]
    argv += ["2", "--duration", "0.2", "--jobs", "1", "--log", "all", "--out", str(out), "--json"]
    code, stdout, err = _main(*argv)
    assert code == cli.EXIT_OK, err
    logs = sorted(out.glob("*.mcap"))
    assert len(logs) == 2 and all("-s0000" in p.name for p in logs)
    logs[0].unlink()
    code, stdout, err = _main(*argv)
    assert json.loads(stdout)["points_run"] == 1  # the point whose log is gone


def test_the_figures_are_written(study: tuple[Path, dict]) -> None:
    out, _ = study
    for name in ("histograms.png", "scatter.png"):
        assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# -- the dotted --set keys -------------------------------------------------------------------
def _run(*argv: str) -> dict:
    code, out, err = _main("run", *argv, "--json")
    assert code == cli.EXIT_OK, err
    return json.loads(out)


def test_a_dotted_set_equals_the_same_value_in_the_rig_file(tmp_path: Path) -> None:
    """--set plant_scale.h1=0.9 --set load.force_N=-300 against a rig file that says it."""
    rig = tmp_path / "rig.yaml"
    rig.write_text(
        yaml.safe_dump(
            {
                "extends": str(RIGS / "sim_rig_b_c5_combined.yaml"),
                "name": "sim_rig_b_c5_combined",
                "simulation": {
                    "plant_scale": {"k": 0.7, "b": 0.7, "h1": 0.9, "h2": 0.7},
                    "load": {"kind": "constant", "force_N": -300.0},
                },
            }
        )
    )
    common = (str(CASE3), "--duration", "0.3", "--out", str(tmp_path))
    by_file = _run(*common, "--rig", str(rig))
    by_flag = _run(*common, "--set", "plant_scale.h1=0.9", "--set", "load.force_N=-300")
    assert by_flag["metrics_true"] == by_file["metrics_true"]
    assert by_flag["metrics"] == by_file["metrics"]
    assert by_flag["metrics_true"] != _run(*common)["metrics_true"]


def test_a_plant_value_changes_the_plant_not_the_controllers_model(tmp_path: Path) -> None:
    """plant.h... on the simulated plant only: the same as a rig whose `model` keeps the file's
    nominal plant and whose simulation.plant says the new value."""
    base = yaml.safe_load((RIGS / "sim_rig_b.yaml").read_text())
    plant = base["simulation"]["plant"]
    rig = tmp_path / "rig.yaml"
    rig.write_text(
        yaml.safe_dump(
            {
                "extends": str(RIGS / "sim_rig_b_c5_combined.yaml"),
                "name": "sim_rig_b_c5_combined",
                "model": plant | {"coulomb_N": 1.0},  # what the controllers knew
                "simulation": {"plant": {"k": 80.0}},  # the plant that differs
            }
        )
    )
    common = (str(CASE3), "--duration", "0.3", "--out", str(tmp_path))
    by_file = _run(*common, "--rig", str(rig))
    by_flag = _run(*common, "--set", "plant.k=80.0")
    assert by_flag["metrics_true"] == by_file["metrics_true"]


@pytest.mark.parametrize(
    ("setting", "needle"),
    [
        ("plant_scale.foo=1", "plant_scale.foo: not a plant parameter"),
        ("noise.lvdt=-1", "simulation.noise.lvdt: Input should be greater than or equal to 0"),
        ("reference.speed=1", "reference has no key 'speed'"),
        ("safety.stroke.max_m=1", "--set safety.stroke.max_m: not a key this flag sets"),
    ],
)
def test_a_bad_dotted_set_is_one_line_naming_it(tmp_path: Path, setting: str, needle: str) -> None:
    code, _, err = _main("run", str(CASE3), "--set", setting, "--out", str(tmp_path))
    assert code == cli.EXIT_CONFIG and needle in err and err.count("\n") == 1
    assert err.startswith("ehs-bench: error: --set ")
    assert not list(tmp_path.glob("*.mcap"))


def test_a_sweep_grid_takes_a_dotted_key(tmp_path: Path) -> None:
    argv = ["sweep", str(CASE3), "--grid", "plant_scale.h1=0.6,1.4", "--duration", "0.3"]
    code, out, err = _main(
        *argv, "--jobs", "1", "--log", "summary", "--out", str(tmp_path), "--json"
    )
    assert code == cli.EXIT_OK, err
    points = {p["values"]["plant_scale.h1"]: p["summary"] for p in json.loads(out)["points"]}
    alone = _run(
        str(CASE3), "--duration", "0.3", "--set", "plant_scale.h1=1.4", "--out", str(tmp_path)
    )
    assert points[1.4]["metrics_true"] == alone["metrics_true"]
    assert points[1.4]["log"] is None and not list(tmp_path.glob("*p00*.mcap"))
    assert math.isfinite(points[0.6]["metrics_true"]["rms_error_m"])


def test_a_varied_kb_judges_each_point_by_its_own(tmp_path: Path) -> None:
    """kb itself varied: a point is judged by the kb it ran with, not the file's 1 mm."""
    argv = ["montecarlo", str(CASE3), "--vary", "kb=choice(0.0001,0.01)", "--samples", "2"]
    argv += ["--controller", "blf_hgdob", *SHORT, "--jobs", "1", "--out", str(tmp_path), "--json"]
    code, out, err = _main(*argv)
    assert code == cli.EXIT_OK, err
    report = json.loads(out)
    assert report["kb_m"] is None  # no one bound for the study
    for row in _table(tmp_path):
        kb, e = float(row["kb"]), float(row["true.max_abs_error_m"])
        assert 1e-4 < e < 1e-2  # the case: about 0.1-0.6 mm, between the two bounds
        assert row["broke_kb"] == ("true" if e >= kb else "false")
    (stats,) = report["per_controller"]
    assert stats["broke_kb_share"] == 0.5


def test_a_nested_key_under_a_missing_factor_is_one_line(tmp_path: Path) -> None:
    code, _, err = _main("run", str(CASE3), "--set", "plant_scale.m.x=1", "--out", str(tmp_path))
    assert code == cli.EXIT_CONFIG and err.startswith("ehs-bench: error: --set plant_scale.m.x:")
    assert err.count("\n") == 1

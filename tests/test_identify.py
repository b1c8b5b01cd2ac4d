"""`ehs-bench identify` (issue 14's acceptance): a simulated rig B whose parameters differ from
the nominal by up to +-30 % (drawn here), case 6's sensor noise (|x1n| < 50 um, |PA|, |PB|
noise < 2.5e4 Pa), a 20 s multisine under the chapter 5 controller; the fit starts from the
nominal rig, and the fitted rig is checked on a second log of another excitation."""

from __future__ import annotations

import contextlib
import io
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from ehs_bench import cli
from ehs_bench.config import load_rig

ROOT = Path(__file__).resolve().parent.parent
NOMINAL = ROOT / "configs" / "rigs" / "sim_rig_b_c5_noise.yaml"
NAMES = ("h1", "h2", "h3", "b", "coulomb_N")
# Excitation: 14 log-spaced cosines 0.1-10 Hz (Schroeder phases) of 10 mm peak over one 20 s
# period: the low lines move the piston through the stroke at a range of speeds (b against the
# Coulomb friction, h2's leakage in the slow pressure), the high ones the oil column and the
# valve's flow gain (h1, h3) -- all inside rig B's hydraulic mode (261 Hz) and its controller.
ESTIMATION = {
    "kind": "multisine",
    "amplitude_m": 0.01,
    "period_s": 20.0,
    "f_min_hz": 0.1,
    "f_max_hz": 10.0,
    "grid": "log",
    "n_freqs": 14,
}
VALIDATION = {
    "kind": "random_phase",
    "amplitude_m": 0.004,
    "period_s": 8.0,
    "f_min_hz": 0.25,
    "f_max_hz": 15.0,
    "grid": "log",
    "n_freqs": 12,
    "seed": 7,
}


def _main(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(list(argv))
    return code, out.getvalue(), err.getvalue()


def _log(tmp: Path, rig: Path, name: str, reference: dict, duration: float, seed: int) -> str:
    exp = tmp / f"{name}.yaml"
    exp.write_text(
        yaml.safe_dump(
            {
                "name": name,
                "rig": str(rig),
                "controller": {"name": "blf_hgdob"},
                "reference": reference,
                "duration_s": duration,
                "rate_hz": 1000.0,
                "seed": seed,
            }
        )
    )
    code, out, err = _main("run", str(exp), "--out", str(tmp / name), "--json")
    assert code == cli.EXIT_OK, err
    return str(json.loads(out)["log"])


@pytest.fixture(scope="module")
def fitted(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, dict, dict]:
    tmp = tmp_path_factory.mktemp("identify")
    factors = dict(zip(NAMES, np.random.default_rng(14).uniform(0.7, 1.3, len(NAMES)), strict=True))
    scale = dict(load_rig(NOMINAL).config.simulation.plant_scale)  # type: ignore[union-attr]
    for n, f in factors.items():
        scale[n] = scale.get(n, 1.0) * float(f)
    true_rig = tmp / "true_rig.yaml"
    true_rig.write_text(
        yaml.safe_dump(
            {"extends": str(NOMINAL), "name": "rig_b_true", "simulation": {"plant_scale": scale}}
        )
    )
    est = _log(tmp, true_rig, "estimation", ESTIMATION, 20.0, 0)
    val = _log(tmp, true_rig, "validation", VALIDATION, 16.0, 3)
    out = tmp / "fitted.yaml"
    argv = ["identify", est, "--rig", str(NOMINAL), "--validate", val, "--out", str(out)]
    code, stdout, err = _main(*argv, "--plot", str(tmp / "fit.png"), "--json")
    assert code == cli.EXIT_OK, err
    report = json.loads(stdout)
    true = load_rig(true_rig).simulation.true_params()  # type: ignore[union-attr]
    got = load_rig(out).simulation.true_params()  # type: ignore[union-attr]
    errors = {n: getattr(got, n) / getattr(true, n) - 1.0 for n in NAMES}
    assert (tmp / "fit.png").read_bytes()[:4] == b"\x89PNG"
    return report, errors, factors


def test_the_hydraulic_and_viscous_parameters_are_recovered_within_5_percent(
    fitted: tuple[dict, dict, dict],
) -> None:
    report, errors, factors = fitted
    assert max(abs(f - 1) for f in factors.values()) > 0.1  # the draw moved them
    for n in ("h1", "h2", "h3", "b"):
        assert abs(errors[n]) < 0.05, (n, errors[n], report["params"][n])


def test_coulomb_friction_is_recovered_within_its_standard_error(
    fitted: tuple[dict, dict, dict],
) -> None:
    """Rig B's 1 N of Coulomb friction (x the draw) against case 6's pressure noise is at the
    edge of what 20 s of data hold: Fc enters the pressures as Fc sign(v)/Ap, a regressor of
    size at most 1, so from the pressures no least-squares fit of N samples does better than
    sigma_F/sqrt(N), sigma_F = Ap sigma(PA - PB) = 4.812e-4 m^2 x 2.04e4 Pa = 9.8 N: 6.4 % of
    the drawn 1.085 N for 20 000 samples; the fit's own standard error (pressures and position)
    is about 6 %. So the 5 % the issue asks cannot be promised for a 20 s log (README,
    "Calibrating the twin": about 300 s); within 3 standard errors (and within 20 %) it must."""
    report, errors, _ = fitted
    std = report["params"]["coulomb_N"]["std_rel"]
    assert 0.005 < std < 0.15
    assert abs(errors["coulomb_N"]) < min(0.2, 3 * std), (errors["coulomb_N"], std)


def test_the_fitted_rig_follows_a_second_log_within_2_percent(
    fitted: tuple[dict, dict, dict],
) -> None:
    report, _, _ = fitted
    assert report["validation_nrmse"]["x1"] < 0.02 and report["validation_nrmse"]["x3"] < 0.02
    assert report["nrmse"]["x1"] < 0.02 and report["nrmse"]["x3"] < 0.02
    corr = np.array(report["correlation"])
    assert corr.shape == (5, 5) and np.allclose(np.diag(corr), 1.0)


def test_bad_inputs_are_one_line(tmp_path: Path) -> None:
    some = tmp_path / "x.mcap"
    some.write_bytes(b"not a log")
    rig_a = ROOT / "configs" / "rigs" / "sim_rig_a.yaml"
    for argv, needle in (
        (["--params", "h1,zz"], "--params h1,zz: expected distinct names"),
        (["--params", "wn"], "--params wn: " + str(NOMINAL) + " simulates no valve dynamics"),
        (["--params", "h3,kv"], "they enter (2.39) only as their product"),
        (["--rig", str(rig_a), "--params", "coulomb_N"], "simulation.plant.coulomb_N = 0"),
        (["--out", str(tmp_path / "f.txt")], "expected a .yaml file"),
        (["--out", str(NOMINAL)], "is the input rig"),
        (["--plot", "/proc/nope/p.png"], "--plot /proc/nope/p.png"),
        ([], "not an MCAP log"),
    ):
        full = ["identify", str(some), "--rig", str(NOMINAL), "--out", str(tmp_path / "f.yaml")]
        code, _, err = _main(*full, *argv)
        assert code == cli.EXIT_CONFIG and needle in err and err.count("\n") == 1, (argv, err)
        assert not (tmp_path / "f.yaml").exists()  # refused before any fit or write
    # a missing validation log is found before the (long) fit of a good one
    case3 = ROOT / "configs" / "cases" / "ch5" / "case3.yaml"
    code, out, err = _main("run", str(case3), "--duration", "0.3", "--out", str(tmp_path), "--json")
    assert code == cli.EXIT_OK, err
    full = [
        "identify",
        json.loads(out)["log"],
        "--rig",
        str(NOMINAL),
        "--out",
        str(tmp_path / "f.yaml"),
    ]
    code, _, err = _main(*full, "--validate", str(tmp_path / "missing.mcap"))
    assert code == cli.EXIT_CONFIG and err.startswith("ehs-bench: error: --validate: ")
    assert not (tmp_path / "f.yaml").exists()


def test_compare_gives_the_rms_difference_to_the_first_run(tmp_path: Path) -> None:
    """The twin against the rig: each run's measured position and pressures minus the first
    run's, cycle by cycle (here two noise seeds of one experiment), recomputed from the logs."""
    from ehs_bench.logread import read_log

    quick = ROOT / "configs" / "experiments" / "quickstart.yaml"
    logs = []
    for seed in ("0", "1"):
        argv = ["run", str(quick), "--duration", "0.3", "--seed", seed, "--out", str(tmp_path)]
        code, out, err = _main(*argv, "--json")
        assert code == cli.EXIT_OK, err
        logs.append(json.loads(out)["log"])
    code, out, err = _main("compare", *logs, logs[0], "--json")
    assert code == cli.EXIT_OK, err
    first, second, same = json.loads(out)["runs"]
    assert "rms_difference_to_first" not in first
    a, b = read_log(logs[0]).cycles, read_log(logs[1]).cycles
    for key in ("position_m", "pressure_a_pa", "pressure_b_pa"):
        d = b[f"measurement.{key}"] - a[f"measurement.{key}"]
        assert second["rms_difference_to_first"][key] == float(np.sqrt(np.mean(d * d))) > 0
        assert same["rms_difference_to_first"][key] == 0.0

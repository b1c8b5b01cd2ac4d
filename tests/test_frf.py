"""`ehs-bench frf`: the single-bin estimate, the linearised model against independent
derivations (a numerical Jacobian of the plant, scipy's own ZOH discretisation), and the
measured responses of simulated rig A against the model (issue 14's acceptance)."""

from __future__ import annotations

import contextlib
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.signal import cont2discrete

from ehs_bench import cli, frf
from ehs_bench.core.model import PlantParams
from sim_target.plant import ConstantLoad, Plant, rig_a_params, rig_b_params

ROOT = Path(__file__).resolve().parent.parent
QUICKSTART = ROOT / "configs" / "experiments" / "quickstart.yaml"


def _main(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = cli.main(list(argv))
    return code, out.getvalue(), err.getvalue()


# -- the estimate ----------------------------------------------------------------------------
def test_a_snapped_frequency_fits_whole_periods_in_whole_cycles() -> None:
    f, n = frf.snapped_frequency(73.0, 1000.0, 10, 5)
    assert n == 5 * 27 and f * n / 1000.0 == pytest.approx(10.0, abs=1e-12)  # 2 periods a part


def test_single_bin_reads_gain_and_phase_exactly_and_noise_lowers_coherence() -> None:
    rate, f = 1000.0, 12.5
    t = np.arange(800) / rate  # 10 periods
    x = np.sin(2 * math.pi * f * t) + 0.3  # an offset: a whole-period DFT ignores it
    y = 0.25 * np.sin(2 * math.pi * f * t - 0.7) - 1.0
    h, coh = frf.single_bin(x, y, f, rate, 5)
    assert abs(h) == pytest.approx(0.25, rel=1e-12)
    assert np.angle(h) == pytest.approx(-0.7, abs=1e-12)
    assert coh == pytest.approx(1.0, abs=1e-12)
    noisy = y + np.random.default_rng(0).normal(0, 0.5, len(t))
    h, coh = frf.single_bin(x, noisy, f, rate, 5)
    assert coh < 0.99 and abs(h) == pytest.approx(0.25, rel=0.2)  # H1: noise on y unbiased


# -- the model -------------------------------------------------------------------------------
def _numeric_jacobian(plant: Plant, x0: tuple, u0: float) -> tuple[np.ndarray, np.ndarray]:
    p = plant.params
    n = 5 if p.valve_dynamics else 3
    f0 = np.array(plant.derivatives(0.0, x0, u0))[:n]
    a = np.zeros((n, n))
    for j in range(n):
        h = 1e-7 * max(1.0, abs(x0[j]))
        xp, xm = list(x0), list(x0)
        xp[j] += h
        xm[j] -= h
        a[:, j] = (
            np.array(plant.derivatives(0.0, tuple(xp), u0))[:n]
            - np.array(plant.derivatives(0.0, tuple(xm), u0))[:n]
        ) / (2 * h)
    du = 1e-6
    b = (np.array(plant.derivatives(0.0, x0, u0 + du))[:n] - f0) / du
    return a, b


@pytest.mark.parametrize("params", [rig_a_params(), rig_b_params()], ids=["rig A", "rig B"])
def test_the_linearisation_is_the_plants_jacobian(params: PlantParams) -> None:
    """At a loaded operating point (PL != 0, the spool open): the hand-written partial
    derivatives of (2.39) against central differences of the plant's own right-hand side."""
    x1_0, load = 0.004, -300.0
    lin = frf.linearise(params, x1_0, load)
    if params.valve_dynamics:
        u0 = lin.x4_0 / params.kv
        x0 = (x1_0, 0.0, lin.x3_0, lin.x4_0, 0.0)
    else:
        u0 = lin.x4_0 / params.kv
        x0 = (x1_0, 0.0, lin.x3_0, 0.0, 0.0)
    plant = Plant(params, ConstantLoad(load))
    rhs = plant.derivatives(0.0, x0, u0)
    assert abs(rhs[2]) < 1e-6 * abs(params.h1) and abs(rhs[1]) < 1e-9  # at rest there
    a, b = _numeric_jacobian(plant, x0, u0)
    n = a.shape[0]
    scale = np.abs(lin.A).max(axis=1, keepdims=True) + 1e-300
    assert np.allclose(lin.A[:n, :n] / scale, a / scale, atol=1e-6)
    assert np.allclose(lin.B, b, rtol=1e-5, atol=1e-12 * np.abs(lin.B).max())


def test_the_zoh_model_is_scipys() -> None:
    lin = frf.linearise(rig_a_params())
    ad, bd = frf.zoh(lin, 1e-3)
    n = lin.A.shape[0]
    c = np.eye(n)
    ad2, bd2, *_ = cont2discrete((lin.A, lin.B.reshape(n, 1), c, np.zeros((n, 1))), 1e-3, "zoh")
    assert np.allclose(ad, ad2, rtol=1e-9, atol=1e-12)
    assert np.allclose(bd, bd2[:, 0], rtol=1e-9, atol=1e-18)


def test_a_slow_sine_sees_the_static_gain() -> None:
    """Far below every mode, x1/u is the spring's static gain: with x3' = 0 and x2 = 0,
    Ap PL = k x1 and h2 PL = h3 sqrt(Ps) x4 -> x1/u = Ap h3 sqrt(Ps) kv / (k h2)."""
    p = rig_a_params()
    g = frf.plant_response(frf.linearise(p), 1e-3, [1e-4], 0)[0]
    static = p.Ap * p.h3 * math.sqrt(p.Ps) * p.kv / (p.k * p.h2)
    assert abs(g) == pytest.approx(static, rel=1e-4)


# -- measured against the model --------------------------------------------------------------
def test_rig_a_matches_the_linearised_model_within_1_db_and_5_deg(tmp_path: Path) -> None:
    """Issue 14's acceptance: 1 to 100 Hz on simulated rig A (PI+FF at 1 kHz). Small signal
    (20 um): rig A's oil column (929 Hz) aliases to 71 Hz at 1 kHz and is damped there by the
    orifice's flow-pressure term, which the linearisation at rest (spool closed) lacks; at
    0.1 mm the point at 74.1 Hz is 1.2 dB / 5.2 deg off, at 20 um 0.2 dB / 2.4 deg."""
    argv = ["frf", str(QUICKSTART), "--points", "16", "--to", "100", "--amplitude", "2e-5"]
    code, out, err = _main(*argv, "--jobs", "2", "--out", str(tmp_path), "--json")
    assert code == cli.EXIT_OK, err
    report = json.loads(out)
    for key in ("closed_loop", "plant"):
        fig = report[key]
        assert fig["points_used"] == 16  # every point coherent, none saturated
        assert fig["max_model_error_db"] < 1.0 and fig["max_model_error_deg"] < 5.0
    assert (tmp_path / "bode.png").read_bytes()[:4] == b"\x89PNG"
    rows = (tmp_path / "frf.csv").read_text().splitlines()
    assert len(rows) == 17 and rows[0].startswith("frequency_hz,")


@pytest.mark.parametrize(
    ("extra", "needle"),
    [
        (["--to", "300"], "--to 300: at 1000 Hz a response is measured up to a quarter"),
        (["--from", "50", "--to", "10"], "expected 0 < FROM < TO"),
        (["--periods", "7"], "--periods: expected a multiple of 5"),
        (["--points", "1"], "--points: expected at least 2"),
    ],
)
def test_bad_flags_are_one_line(tmp_path: Path, extra: list[str], needle: str) -> None:
    code, _, err = _main("frf", str(QUICKSTART), *extra, "--out", str(tmp_path / "o"))
    assert code == cli.EXIT_CONFIG and needle in err and err.count("\n") == 1

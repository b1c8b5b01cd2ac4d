"""Tests for the identification references (issue 14): chirp, multisine, random-phase multisine,
smoothed PRBS, a reference read from a CSV file; their derivatives, spectra and crest factors;
the pre-arming check of a reference against the rig's stroke and speed limits; one run of each."""

from __future__ import annotations

import cmath
import json
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from numpy.polynomial import Polynomial
from pydantic import TypeAdapter, ValidationError

from ehs_bench import cli
from ehs_bench.config import load_experiment
from ehs_bench.core.loading import read_yaml
from ehs_bench.references import (
    Chirp,
    FileReference,
    Multisine,
    Prbs,
    ReferenceConfig,
    RefSample,
    build_reference,
    multisine_harmonics,
    random_phases,
    schroeder_phases,
)

from .conftest import QUICKSTART, RIG_A

ADAPTER = TypeAdapter(ReferenceConfig)
TWO_PI = 2.0 * math.pi


def _comp(s: RefSample, n: int) -> float:
    return (s.x, s.v, s.a, s.j)[n]


# --------------------------------------------------------------------------------------------
# Two independent derivative checks
#
# 1. An 8th-order central difference of component n-1 (x, v, a) against component n: its
#    truncation error is h^8 |f^(9)| / 630, so with h = 0.1 / omega (omega the highest angular
#    frequency) it is ~1e-11 of the component's scale A omega^n; rounding adds ~eps / (h omega).
# 2. The Lyness-Moler (1967) complex-step generalisation: for f analytic in a disc of radius r
#    about t, f^(n)(t) = n! / (M r^n) sum_m f(t + r e^(i theta_m)) e^(-i n theta_m) (the
#    trapezoidal Cauchy integral, exact up to Taylor terms of order n + M). f is a formula
#    written here from the definitions with cmath, independently of the module's hand-expanded
#    product and chain rules (sympy and mpmath are not installed in the venv).

FD8 = (1 / 280, -4 / 105, 1 / 5, -4 / 5, 0.0, 4 / 5, -1 / 5, 4 / 105, -1 / 280)


def _fd8(f, t: float, h: float) -> float:
    return sum(c * f(t + (i - 4) * h) for i, c in enumerate(FD8) if c) / h


def _cauchy(f, t: float, r: float, n_max: int = 3, m: int = 64) -> list[float]:
    """f^(n)(t), n = 0..n_max, by the trapezoidal Cauchy integral on the circle |z - t| = r."""
    vals = [f(t + r * cmath.exp(2j * math.pi * k / m)) for k in range(m)]
    out = []
    for n in range(n_max + 1):
        acc = sum(v * cmath.exp(-2j * math.pi * n * k / m) for k, v in enumerate(vals))
        out.append((math.factorial(n) * acc / (m * r**n)).real)
    return out


def _check_fd(ref, ts, h: float, scales: list[float], breaks: list[float], rel: float = 1e-7):
    checked = 0
    for t in ts:
        if any(abs(t - b) <= 4.5 * h for b in breaks):
            continue  # the stencil straddles a point where a higher derivative jumps
        for n in (1, 2, 3):
            fd = _fd8(lambda s, n=n: _comp(ref.sample(s), n - 1), t, h)
            got = _comp(ref.sample(t), n)
            assert abs(got - fd) <= rel * scales[n], (n, t, got, fd)
        checked += 1
    assert checked >= len(ts) // 2  # most points were tested


def _s7(u):
    """The septic smoothstep from its coefficients, for real or complex u."""
    return u**4 * (35 - 84 * u + 70 * u**2 - 20 * u**3)


# --------------------------------------------------------------------------------------------
# Chirp

CHIRPS = [
    # amplitude, f0, f1, T, taper, sweep, v_max, offset
    (0.004, 0.5, 20.0, 4.0, 0.5, "linear", None, 0.002),
    (0.004, 0.5, 20.0, 4.0, 0.5, "log", None, -0.001),
    (0.01, 1.0, 40.0, 3.0, 0.4, "linear", 0.3, 0.0),
    (0.01, 1.0, 40.0, 3.0, 0.4, "log", 0.3, 0.0),
    (0.006, 30.0, 2.0, 2.0, 0.3, "log", 0.5, 0.001),  # a downward sweep
]


def _chirp_z(z: complex, amp, f0, f1, T, tau, sweep, vmax, off) -> complex:
    """x(z) of a chirp from its definition, analytic in z (taper piece chosen by Re z)."""
    if sweep == "linear":
        k = (f1 - f0) / T
        f = f0 + k * z
        phi = TWO_PI * (f0 * z + k * z * z / 2)
    else:
        b = math.log(f1 / f0) / T
        f = f0 * cmath.exp(b * z)
        phi = TWO_PI * f0 * (cmath.exp(b * z) - 1) / b
    a = amp if vmax is None else amp / cmath.sqrt(1 + (TWO_PI * f * amp / vmax) ** 2)
    t = z.real
    w = _s7(z / tau) if t < tau else _s7((T - z) / tau) if t > T - tau else 1.0
    return off + a * w * cmath.sin(phi)


@pytest.mark.parametrize("params", CHIRPS)
def test_chirp_derivatives_match_an_8th_order_finite_difference(params):
    amp, f0, f1, T, tau, *_ = params
    ref = Chirp(*params)
    om = TWO_PI * max(f0, f1)
    scales = [amp * om**n for n in range(4)]
    ts = np.random.default_rng(1).uniform(0.0, T, 120)
    _check_fd(ref, ts, 0.1 / om, scales, breaks=[0.0, tau, T - tau, T])


@pytest.mark.parametrize("params", CHIRPS)
def test_chirp_derivatives_match_the_cauchy_integral_of_its_definition(params):
    amp, f0, f1, T, tau, *_ = params
    ref = Chirp(*params)
    om = TWO_PI * max(f0, f1)
    r = 0.5 / om  # |Im phi| <= omega r on the circle: sin stays O(1)
    ts = np.random.default_rng(2).uniform(0.0, T, 60)
    checked = 0
    for t in ts:
        if min(abs(t - b) for b in (0.0, tau, T - tau, T)) <= 2 * r:
            continue
        want = _cauchy(lambda z: _chirp_z(z, *params), float(t), r)
        got = ref.sample(float(t))
        for n in range(4):
            assert _comp(got, n) == pytest.approx(want[n], abs=1e-9 * amp * om**n), (n, t)
        checked += 1
    assert checked > 30


def test_chirp_frequency_follows_the_sweep_law():
    # zero crossings of x - offset are half periods apart: 1 / (2 f) at the local frequency
    for sweep, f_at in (
        ("linear", lambda t: 1.0 + (9.0 / 6.0) * t),
        ("log", lambda t: 1.0 * 10.0 ** (t / 6.0)),
    ):
        ref = Chirp(0.01, 1.0, 10.0, 6.0, 0.5, sweep)
        t = np.linspace(1.0, 5.0, 400_001)
        x = np.array([ref.sample(float(s)).x for s in t])
        i = np.nonzero(np.signbit(x[1:]) != np.signbit(x[:-1]))[0]
        tz = t[i] - x[i] * (t[i + 1] - t[i]) / (x[i + 1] - x[i])
        mid = (tz[1:] + tz[:-1]) / 2
        f_est = 1.0 / (2.0 * np.diff(tz))
        assert np.max(np.abs(f_est / f_at(mid) - 1)) < 2e-3, sweep


def test_chirp_starts_and_ends_at_rest_at_offset_and_holds():
    ref = Chirp(0.01, 2.0, 20.0, 3.0, 0.5, "log", 0.2, 0.003)
    for t in (-1.0, 0.0, 3.0, 3.5, 100.0):
        assert ref.sample(t) == RefSample(0.003, 0.0, 0.0, 0.0)
    # continuous through j at both ends: the taper s7 and its first three derivatives vanish
    # there, so 1 us inside x - offset, v, a, j are all tiny against A omega^n (j: ~3e4 m/s^3)
    for t in (1e-6, 3.0 - 1e-6):
        s = ref.sample(t)
        assert abs(s.x - 0.003) < 1e-15 and abs(s.v) < 1e-12 and abs(s.a) < 1e-8
        assert abs(s.j) < 1e-4


def test_a_velocity_limited_chirp_stays_below_its_limit_where_it_bites():
    vmax = 0.2
    ref = Chirp(0.01, 1.0, 50.0, 10.0, 1.0, "log", vmax)
    ext = ref.extremes(20.0)
    # the unlimited sine would reach A 2 pi 50 = 3.1 m/s; the law keeps 2 pi f A(f) < vmax,
    # and the taper's and the amplitude's slow changes add well under a per cent
    assert vmax * 0.95 < ext.v_max < vmax * 1.01
    # unlimited: 2 pi f A at the fade-out's start (f = 50^0.9 Hz = 34 Hz) is 2.1 m/s
    unlimited = Chirp(0.01, 1.0, 50.0, 10.0, 1.0, "log").extremes(20.0)
    assert unlimited.v_max > 2.1


def test_chirp_extremes_bound_a_dense_sampling():
    params = CHIRPS[0]
    ref = Chirp(*params)
    ext = ref.extremes(10.0)
    t = np.linspace(0, params[3], 400_001)
    s = np.array([ref.sample(float(u)) for u in t])
    assert ext.x_min <= s[:, 0].min() and ext.x_max >= s[:, 0].max()
    assert ext.v_max >= np.abs(s[:, 1]).max()
    # and not loosely: the grid's widening is a few per mille of the amplitude
    assert ext.x_max - s[:, 0].max() < 0.01 * params[0]
    assert ext.v_max - np.abs(s[:, 1]).max() < 0.01 * params[0] * TWO_PI * params[2]


def test_chirp_config_and_bandwidth():
    cfg = ADAPTER.validate_python(
        {"kind": "chirp", "amplitude_m": 0.01, "f0_hz": 1, "f1_hz": 50, "sweep_s": 10,
         "taper_s": 1, "sweep": "log"}
    )  # fmt: skip
    assert cfg.bandwidth()[0] == 50.0
    assert isinstance(build_reference(cfg), Chirp)
    with pytest.raises(ValidationError, match="taper_s must be <= sweep_s / 2"):
        ADAPTER.validate_python(
            {"kind": "chirp", "amplitude_m": 0.01, "f0_hz": 1, "f1_hz": 5, "sweep_s": 1,
             "taper_s": 0.6}
        )  # fmt: skip
    with pytest.raises(ValidationError):
        ADAPTER.validate_python(
            {"kind": "chirp", "amplitude_m": 0.01, "f0_hz": 1, "f1_hz": 5, "sweep_s": 1,
             "taper_s": 0.2, "sweep": "quadratic"}
        )  # fmt: skip


# --------------------------------------------------------------------------------------------
# Multisine


def test_schroeder_phases_formula():
    assert schroeder_phases(4) == pytest.approx([0.0, -math.pi / 2, -3 * math.pi / 2, -3 * math.pi])


def _period_samples(ref: Multisine, m: int, periods: int = 1, start: float = 0.0):
    t = start + np.arange(m * periods) * (ref.period_s / m)
    return np.array([ref.sample(float(s)).x for s in t]) - ref.offset_m


def test_schroeder_crest_factor_is_far_below_zero_phases():
    n = 64
    ks = tuple(range(1, n + 1))
    cf = {}
    for name, phases in (("schroeder", schroeder_phases(n)), ("zero", (0.0,) * n)):
        ref = Multisine(1.0, 1.0, ks, phases)
        x = _period_samples(ref, 8192)  # > 2 x 64 points: mean of squares over a period exact
        cf[name] = np.max(np.abs(x)) / np.sqrt(np.mean(x**2))
    # zero-phase cosines all peak at t = 0: crest factor sqrt(2 N) exactly
    assert cf["zero"] == pytest.approx(math.sqrt(2 * n), rel=1e-9)
    # Schroeder (1970) / Pintelon & Schoukens (System Identification, 2012, sec. 5.2): ~1.7
    assert 1.4 < cf["schroeder"] < 1.8
    assert cf["zero"] / cf["schroeder"] > 6


@pytest.mark.parametrize(
    "grid, n, period", [("harmonics", None, 2.0), ("linear", 12, 2.0), ("log", 15, 10.0)]
)
def test_multisine_spectrum_is_flat_and_only_on_the_grid(grid, n, period):
    fs, periods = 500.0, 3
    ks = multisine_harmonics(period, 0.5, 40.0, grid, n)
    ref = Multisine(0.01, period, ks, schroeder_phases(len(ks)), fade_in_s=0.0, offset_m=0.002)
    x = _period_samples(ref, round(period * fs), periods, start=5 * period)
    spec = np.abs(np.fft.rfft(x)) * 2 / len(x)
    on = np.array(ks) * periods  # harmonic k of 1/P is bin k P_total / P
    off = np.delete(spec, on)
    assert np.sum(off**2) < 1e-24 * np.sum(spec[on] ** 2)
    assert np.ptp(spec[on]) < 1e-9 * spec[on].max()  # equal amplitudes
    freqs = np.array(ks) / period
    assert freqs.min() >= 0.5 and freqs.max() <= 40.0
    if grid == "log":  # log spacing: successive ratios roughly constant
        ratios = freqs[1:] / freqs[:-1]
        assert np.all(np.abs(ratios / (40 / 0.5) ** (1 / 14) - 1) < 0.3)


def test_multisine_is_scaled_to_its_peak():
    ks = multisine_harmonics(1.0, 1.0, 30.0)
    for phases in (schroeder_phases(len(ks)), random_phases(len(ks), 3)):
        ref = Multisine(0.012, 1.0, ks, phases, fade_in_s=0.0)
        x = _period_samples(ref, 100_000)  # spacing 1e-5 s: misses the peak by < 5e-7
        assert np.max(np.abs(x)) == pytest.approx(0.012, rel=1e-7)
        assert np.max(np.abs(x)) <= 0.012 * (1 + 1e-12)


def test_multisine_derivatives_with_and_without_fade():
    ks = multisine_harmonics(8.0, 0.5, 20.0, "log", 10)
    om = TWO_PI * max(ks) / 8.0
    for fade in (0.0, 1.5):
        ref = Multisine(0.01, 8.0, ks, schroeder_phases(len(ks)), fade, 0.001)
        # the sum of 10 components of amplitude c < A: |x^(n)| <= 10 A omega^n
        scales = [10 * 0.01 * om**n for n in range(4)]
        ts = np.random.default_rng(4).uniform(0.0, 6.0, 100)
        _check_fd(ref, ts, 0.1 / om, scales, breaks=[0.0, fade])
    faded = Multisine(0.01, 8.0, ks, schroeder_phases(len(ks)), 1.5, 0.001)
    assert faded.sample(0.0) == RefSample(0.001, 0.0, 0.0, 0.0)
    # after the fade it is periodic
    for t in (1.7, 2.3, 3.9):
        a, b = faded.sample(t), faded.sample(t + 8.0)
        assert a.x == pytest.approx(b.x, abs=1e-15) and a.j == pytest.approx(b.j, rel=1e-9)


def test_random_phase_multisine_phases_come_from_the_seed():
    ks = multisine_harmonics(4.0, 0.25, 10.0)
    p1, p2 = random_phases(len(ks), 7), random_phases(len(ks), 8)
    assert p1 == random_phases(len(ks), 7) and p1 != p2
    assert all(0.0 <= p < TWO_PI for p in p1)
    # the DFT's phase at each harmonic is the component's phase (cosines)
    ref = Multisine(0.01, 4.0, ks, p1, fade_in_s=0.0)
    x = _period_samples(ref, 4000, 1, start=4.0)
    spec = np.fft.rfft(x)
    got = np.angle(spec[list(ks)])
    assert np.allclose(np.angle(np.exp(1j * (got - np.array(p1)))), 0.0, atol=1e-9)


def test_multisine_configs():
    base = {"amplitude_m": 0.01, "period_s": 2.0, "f_min_hz": 0.5, "f_max_hz": 20.0}
    ms = ADAPTER.validate_python({"kind": "multisine", **base})
    rp = ADAPTER.validate_python({"kind": "random_phase", "seed": 5, **base})
    assert ms.bandwidth()[0] == 20.0 and rp.bandwidth()[0] == 20.0
    a, b = build_reference(ms), build_reference(rp)
    assert isinstance(a, Multisine) and isinstance(b, Multisine)
    assert a.harmonics == b.harmonics == tuple(range(1, 41))
    assert a.phases_rad == schroeder_phases(40) and b.phases_rad == random_phases(40, 5)
    assert a.fade_in_s == 2.0  # null: one period
    with pytest.raises(ValidationError, match="distinct harmonics"):
        ADAPTER.validate_python(
            {"kind": "multisine", **base, "grid": "log", "n_freqs": 60}
        )  # 60 log-spaced in 0.5..20 Hz cannot all be distinct multiples of 0.5 Hz
    with pytest.raises(ValidationError, match="n_freqs is for a linear or log grid"):
        ADAPTER.validate_python({"kind": "multisine", **base, "n_freqs": 3})
    with pytest.raises(ValidationError, match="no harmonic"):
        ADAPTER.validate_python({"kind": "multisine", **base, "f_min_hz": 0.6, "f_max_hz": 0.9})


# --------------------------------------------------------------------------------------------
# Smoothed PRBS


def test_prbs_levels_are_a_maximum_length_sequence():
    order, bit = 7, 0.05
    ref = Prbs(0.004, order, bit, 0.02, 0.001)
    n = 2**order - 1
    mid = [(i + 0.75) * bit for i in range(2 * n)]  # on each bit's plateau
    lv = np.array([ref.sample(t).x - 0.001 for t in mid])
    assert set(np.round(lv, 12)) == {0.004, -0.004}
    b = np.sign(lv[:n])
    assert np.array_equal(b, np.sign(lv[n:]))  # repeats every 2^n - 1 bits
    assert np.sum(b > 0) == 2 ** (order - 1)  # one more 1 than 0
    # the m-sequence's two-valued periodic autocorrelation: N at lag 0, -1 at every other lag
    ac = [int(np.dot(b, np.roll(b, k))) for k in range(n)]
    assert ac[0] == n and set(ac[1:]) == {-1}


def test_prbs_derivatives_and_start():
    ref = Prbs(0.004, 5, 0.04, 0.03)
    assert ref.sample(0.0) == RefSample(0.0, 0.0, 0.0, 0.0)
    om = 1 / 0.03  # 1 / transition: the derivative scale of a smoothstep move
    scales = [0.008 * 60 * om**n for n in range(4)]
    breaks = [k * 0.04 + d for k in range(40) for d in (0.0, 0.03)]
    ts = np.random.default_rng(5).uniform(0.0, 1.5, 150)
    _check_fd(ref, ts, 0.03 / 200, scales, breaks, rel=1e-7)
    ext = ref.extremes(1.0)
    assert ext.v_max == pytest.approx(2 * 0.004 * (140 / 64) / 0.03)


# --------------------------------------------------------------------------------------------
# A reference from a CSV file


def _write_csv(path: Path, t, x, header: str | None = "t,x") -> Path:
    lines = ([header] if header else []) + [
        f"{float(a)!r},{float(b)!r}" for a, b in zip(t, x, strict=True)
    ]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_a_quintic_is_reproduced_exactly_by_the_interpolating_spline(tmp_path):
    p = Polynomial([0.001, 0.01, -0.02, 0.005, 0.003, -0.0007])  # degree 5, in t [s]
    t = np.sort(np.random.default_rng(6).uniform(0.0, 3.0, 30))
    ref = FileReference(str(_write_csv(tmp_path / "q.csv", t, p(t))))
    for u in np.linspace(t[0], t[-1], 97)[1:-1]:  # the ends themselves are held
        s = ref.sample(float(u))
        for n in range(4):
            assert _comp(s, n) == pytest.approx(p.deriv(n)(u), abs=1e-9), (n, u)


def test_a_smoothing_spline_keeps_its_rms_deviation_and_a_continuous_jerk(tmp_path):
    rng = np.random.default_rng(7)
    t = np.linspace(0.0, 4.0, 401)
    clean = 0.01 * np.sin(TWO_PI * 0.5 * t)
    sigma = 1e-4
    x = clean + rng.normal(0.0, sigma, t.size)
    path = _write_csv(tmp_path / "noisy.csv", t, x)
    ref = FileReference(str(path), smoothing_m=sigma)
    fit = np.array([ref.sample(float(u)).x for u in t[1:-1]])
    rms = np.sqrt(np.mean((fit - x[1:-1]) ** 2))
    assert rms <= sigma * 1.01  # FITPACK: sum of squares <= s = n sigma^2
    assert np.sqrt(np.mean((fit - clean[1:-1]) ** 2)) < sigma  # and nearer the truth
    # quintic: x''' is continuous at every knot (a cubic's jumps)
    jmax = max(abs(ref.sample(float(u)).j) for u in t)
    for b in ref._breaks[1:-1]:
        lo, hi = ref.sample(b - 1e-9).j, ref.sample(b + 1e-9).j
        assert abs(hi - lo) < 1e-5 * jmax


def test_a_file_reference_holds_its_ends_and_its_extremes_are_exact(tmp_path):
    t = np.linspace(1.0, 3.0, 41)
    x = 0.01 * np.sin(np.pi * (t - 1.0)) ** 2 - 0.002
    ref = FileReference(str(_write_csv(tmp_path / "r.csv", t, x, header=None)))
    assert ref.sample(0.0) == RefSample(pytest.approx(-0.002, abs=1e-12), 0.0, 0.0, 0.0)
    assert ref.sample(5.0) == RefSample(pytest.approx(-0.002, abs=1e-12), 0.0, 0.0, 0.0)
    dense = np.array([ref.sample(float(u)) for u in np.linspace(1.0, 3.0, 200_001)])
    ext = ref.extremes(10.0)
    assert ext.x_max == pytest.approx(dense[:, 0].max(), abs=1e-12)
    assert ext.x_min == pytest.approx(dense[:, 0].min(), abs=1e-12)
    assert ext.v_max == pytest.approx(np.abs(dense[:, 1]).max(), rel=1e-9)
    assert ext.x_max == pytest.approx(0.008, abs=1e-6)  # the sampled function's own peak


@pytest.mark.parametrize(
    ("text", "needle"),
    [
        ("t,x\n0,0\n0.1,abc\n", ":3: expected two finite numbers t [s], x [m]; got '0.1,abc'"),
        ("0,0\n0.1,0.2,0.3\n", ":2: expected two finite numbers"),
        ("t,x\n0,0\n0.1,nan\n", ":3: expected two finite numbers"),
        ("t,x\n# a comment\n0,0\n0.2,0\n0.2,1\n", ":5: t = 0.2 s does not increase"),
        ("0,0\n0.2,0\n0.1,1\n", ":3: t = 0.1 s does not increase (the row before has t = 0.2"),
        ("t,x\n0,0\n1,0\n2,0\n", ": 3 data rows; the quintic spline through them needs at least 6"),
        ("t,x\nfoo,bar\n", ":2: expected two finite numbers"),
    ],
)
def test_bad_csv_files_are_named_with_their_line(tmp_path, text, needle):
    path = tmp_path / "bad.csv"
    path.write_text(text)
    with pytest.raises(ValueError) as exc:
        FileReference(str(path))
    assert str(exc.value).startswith(str(path)), exc.value
    assert needle in str(exc.value), exc.value


def test_a_missing_file_is_named(tmp_path):
    with pytest.raises(ValueError, match="missing.csv: cannot read the reference file"):
        FileReference(str(tmp_path / "missing.csv"))


def test_a_csv_may_be_whitespace_separated_with_comments(tmp_path):
    path = tmp_path / "ws.dat"
    t = np.linspace(0, 1, 11)
    path.write_text("# t x\n" + "\n".join(f"{a}   {0.001 * a}" for a in t) + "\n\n")
    ref = FileReference(str(path))
    assert ref.sample(0.55).x == pytest.approx(0.00055, abs=1e-12)
    assert ref.sample(0.55).v == pytest.approx(0.001, abs=1e-9)


def test_a_file_path_is_relative_to_the_experiment(tmp_path):
    sub = tmp_path / "data"
    sub.mkdir()
    _write_csv(sub / "traj.csv", np.linspace(0, 1, 11), np.zeros(11))
    exp = _experiment(tmp_path, {"kind": "file", "path": "data/traj.csv"})
    loaded, _ = load_experiment(exp)
    assert loaded.reference.path == str((sub / "traj.csv").resolve())


# --------------------------------------------------------------------------------------------
# The pre-arming check against the rig's stroke and speed (sim_rig_a: +-24 mm, 0.6 m/s)


def _experiment(tmp_path: Path, reference: dict, duration_s: float = 5.0) -> Path:
    """The quickstart on rig A with this reference (the whole block replaced) and length."""
    data = read_yaml(QUICKSTART)
    data.update(rig=str(RIG_A), reference=reference, duration_s=duration_s)
    data["log"] = {"dir": str(tmp_path / "logs")}
    path = tmp_path / "exp.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _check(capsys, exp: Path) -> tuple[int, str]:
    code = cli.main(["check", str(exp)])
    return code, capsys.readouterr().err


CHIRP = {"kind": "chirp", "f0_hz": 0.5, "f1_hz": 5.0, "sweep_s": 4.0, "taper_s": 0.5}


@pytest.mark.parametrize(
    ("reference", "needles"),
    [
        (
            {**CHIRP, "amplitude_m": 0.03},
            ["reference: the chirp reference goes from", "safety.stroke [-0.024, 0.024] m"],
        ),
        (
            {**CHIRP, "amplitude_m": 0.01, "offset_m": 0.02},
            ["reference: the chirp reference goes from", "outside the rig's safety.stroke"],
        ),
        (
            {"kind": "multisine", "amplitude_m": 0.01, "period_s": 1.0, "f_min_hz": 1.0,
             "f_max_hz": 30.0},
            ["reference: the multisine reference's peak speed", "safety.velocity_max_mps 0.6"],
        ),
        (  # an old kind is held to the same limits
            {"kind": "sine", "amplitude_m": 0.025, "frequency_hz": 1.0},
            ["reference: the sine reference goes from -0.025 to 0.025 m"],
        ),
    ],
)  # fmt: skip
def test_a_reference_beyond_the_rigs_limits_is_refused(tmp_path, capsys, reference, needles):
    exp = _experiment(tmp_path, reference)
    code, err = _check(capsys, exp)
    assert code == cli.EXIT_CONFIG, err
    assert err.count("\n") == 1 and f"{exp}: reference: " in err
    for needle in needles:
        assert needle in err, (needle, err)


def test_the_velocity_limit_law_makes_a_fast_chirp_acceptable(tmp_path, capsys):
    fast = {**CHIRP, "amplitude_m": 0.01, "f1_hz": 30.0}
    exp = _experiment(tmp_path, fast)
    assert _check(capsys, exp)[0] == cli.EXIT_CONFIG  # 2 pi 30 x 10 mm = 1.9 m/s
    exp = _experiment(tmp_path, {**fast, "velocity_limit_mps": 0.4})
    code, err = _check(capsys, exp)
    assert code == cli.EXIT_OK, err


def test_a_bad_reference_file_is_refused_before_arming(tmp_path, capsys):
    (tmp_path / "bad.csv").write_text("t,x\n0,0\n0.1,0\n0.1,0.001\n")
    exp = _experiment(tmp_path, {"kind": "file", "path": "bad.csv"})
    code, err = _check(capsys, exp)
    assert code == cli.EXIT_CONFIG
    assert f"{exp}: reference: {tmp_path / 'bad.csv'}:4: t = 0.1 s does not increase" in err


# --------------------------------------------------------------------------------------------
# One short run of each new kind on simulated rig A


def _csv_reference(tmp_path: Path) -> dict:
    t = np.linspace(0.0, 0.6, 61)
    x = 0.003 * np.sin(np.pi * t / 0.6) ** 2
    _write_csv(tmp_path / "traj.csv", t, x)
    return {"kind": "file", "path": "traj.csv", "smoothing_m": 1e-6}


RUNS = {
    "chirp": {**CHIRP, "amplitude_m": 0.003, "f0_hz": 1.0, "sweep_s": 0.5, "taper_s": 0.1},
    "chirp_log": {**CHIRP, "amplitude_m": 0.003, "sweep": "log", "sweep_s": 0.5,
                  "taper_s": 0.1, "velocity_limit_mps": 0.05},
    "multisine": {"kind": "multisine", "amplitude_m": 0.003, "period_s": 0.25,
                  "f_min_hz": 4.0, "f_max_hz": 20.0},
    "random_phase": {"kind": "random_phase", "amplitude_m": 0.003, "period_s": 0.25,
                     "f_min_hz": 4.0, "f_max_hz": 20.0, "seed": 3},
    "prbs": {"kind": "prbs", "amplitude_m": 0.002, "order": 5, "bit_s": 0.05,
             "transition_s": 0.03},
    "file": None,
}  # fmt: skip


@pytest.mark.parametrize("kind", sorted(RUNS))
def test_each_new_reference_runs_on_the_simulated_rig(tmp_path, capsys, kind):
    reference = RUNS[kind] or _csv_reference(tmp_path)
    exp = _experiment(tmp_path, reference, 0.5)
    code = cli.main(["run", str(exp), "--json", "--out", str(tmp_path / "out")])
    captured = capsys.readouterr()
    assert code == cli.EXIT_OK, captured.err
    summary = json.loads(captured.out)
    assert summary["trips"] == []
    assert Path(summary["log"]).is_file()

"""Chapter 5: HGDOB (5.10)-(5.11), DOB (5.8), BLF (5.17) and CLF (5.35) backstepping on rig B.

Observers against signals with a known answer; each law closing the loop on rig B's nominal
plant with bounds derived from a linearised loop; the case claims of section 5.5.1 that a
short run can show; Theorem 5.2's conditions; the case files.
"""

from __future__ import annotations

import math
import random
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from ehs_bench.config import load_experiment, load_rig
from ehs_bench.controllers.base import ControlContext, Measurement
from ehs_bench.controllers.ch5 import (
    BLF,
    BLFDOB,
    BLFHGDOB,
    CLF,
    EULER_1KHZ_HZ,
    BLFDOBGains,
    BLFGains,
    BLFHGDOBGains,
    CLFGains,
)
from ehs_bench.core.model import PlantParams
from ehs_bench.observers.ch5 import DifferentiatingDOB, HighGainDOB, lag_coefficients
from ehs_bench.references import RefSample, Sine
from sim_target.plant import ConstantLoad, Plant, rig_b_params

ROOT = Path(__file__).resolve().parent.parent
CASES = ROOT / "configs" / "cases" / "ch5"
NOMINAL = rig_b_params()
EPS2, EPS3 = 6.7e-4, 1.0e-3  # printed (section 5.5)
LIMIT = 20.0  # sim_rig_b current limit [mA]
UNCERTAIN = {"k": 0.7, "b": 0.7, "h1": 0.7, "h2": 0.7}  # delta f_i = -0.3 f_i, (5.4)-(5.5)
G2 = NOMINAL.Ap / NOMINAL.m
H3KV = NOMINAL.h3 * NOMINAL.kv


# -- observers ---------------------------------------------------------------------------------
def test_lag_coefficients_integrate_a_ramp_exactly():
    # y' = (r - y)/eps with r = t from y(0) = 0: y(T) = T - eps (1 - exp(-T/eps)); the FOH
    # update gives (1 - a) r_0 + c (r_1 - r_0) = c T
    T, eps = 1e-3, 6.7e-4
    a, b, c = lag_coefficients(T, eps)
    assert a == pytest.approx(math.exp(-T / eps)) and b == pytest.approx(1 - a)
    assert c * T == pytest.approx(T - eps * (1 - math.exp(-T / eps)))


def _feed(obs, n: int, dt: float, x1, x2, x3, u) -> tuple[np.ndarray, np.ndarray]:
    d2, d3 = np.empty(n), np.empty(n)
    for k in range(n):
        t = k * dt
        d2[k], d3[k] = obs.step(x1(t), x2(t), x3(t), u(t))
    return d2, d3


@pytest.mark.parametrize("dt", [1e-3, 2e-4])
def test_hgdob_constant_disturbance_is_the_continuous_first_order_answer(dt):
    # d2 = x2' - (-k x1 - b x2 + Ap x3)/m (5.6); with k = b = 0, x2 = a t and x3 = P0 it is the
    # constant D2 = a - g2 P0, and (5.15) gives d2_hat = D2 (1 - exp(-t/eps2)) from d2_hat(0) = 0.
    # With the states' first-order hold the sampled observer hits it exactly at every sample
    # (a zero-order hold on x2/eps2^2 would converge to 1.93 D2 at 1 kHz instead).
    model = replace(NOMINAL, k=0.0, b=0.0, h2=0.0)
    a, P0, n = 3.0, 2.0e6, round(0.02 / dt)
    d2, _ = _feed(
        HighGainDOB(model, dt, EPS2, EPS3), n, dt, lambda t: 0.5 * a * t * t,
        lambda t: a * t, lambda t: P0, lambda t: 0.0,
    )  # fmt: skip
    D2 = a - G2 * P0
    t = np.arange(n) * dt
    np.testing.assert_allclose(d2, D2 * (1 - np.exp(-t / EPS2)), rtol=1e-9, atol=1e-9)
    # within 1 % of D2 from eps2 ln(100) = 3.1 ms on
    assert np.all(np.abs(d2[t >= EPS2 * math.log(100.0)] - D2) <= 0.01 * abs(D2))


def test_hgdob_d3_constant_from_pressure_ramp_and_from_held_flow():
    dt = 1e-3
    t = np.arange(20) * dt
    # (a) x3 = c t, x2 = 0, u = 0, h2 = 0: d3 = x3' = c
    c = 4.0e8
    model = replace(NOMINAL, h2=0.0)
    obs = HighGainDOB(model, dt, EPS2, EPS3)
    _, d3 = _feed(obs, 20, dt, lambda t: 0.0, lambda t: 0.0, lambda t: c * t, lambda t: 0.0)
    np.testing.assert_allclose(d3, c * (1 - np.exp(-t / EPS3)), rtol=1e-9)
    # (b) x3 = P0, u = u0 held: d3 = h2 P0 - h3 kv sqrt(Ps - P0) u0 (5.6), constant
    P0, u0 = 3.0e6, 2.5
    D3 = NOMINAL.h2 * P0 - H3KV * math.sqrt(NOMINAL.Ps - P0) * u0
    _, d3 = _feed(
        HighGainDOB(NOMINAL, dt, EPS2, EPS3), 20, dt, lambda t: 0.0, lambda t: 0.0,
        lambda t: P0, lambda t: u0,
    )  # fmt: skip
    np.testing.assert_allclose(d3, D3 * (1 - np.exp(-t / EPS3)), rtol=1e-9)


def _fit(y: np.ndarray, t: np.ndarray, w: float) -> tuple[float, float]:
    """Amplitude and phase of y ~ A sin(w t + phi) by least squares."""
    basis = np.column_stack([np.sin(w * t), np.cos(w * t)])
    (s, c), *_ = np.linalg.lstsq(basis, y, rcond=None)
    return math.hypot(s, c), math.atan2(c, s)


@pytest.mark.parametrize("f_hz", [20.0, 80.0])
def test_hgdob_sine_has_the_amplitude_and_phase_of_its_transfer_function(f_hz):
    # x2 = V sin(w t), x1 = x3 = 0, u = 0: d2 = x2' + (b/m) x2 (5.6) and, by (5.15),
    # d2_hat = d2 / (eps2 s + 1): amplitude V |jw + b/m| / |1 + jw eps2|, phase angle(jw + b/m)
    # - atan(w eps2). The sampled observer is, by its documented update, the discrete filter
    # H(z) = [(1 - a)(1 - z^-1)/T + (b/m)((1 - a - c) z^-1 + c)] / (1 - a z^-1), which it must
    # match exactly; H departs from the continuous answer at second order in w (terms
    # w^2 eps T / 2 and (w T)^2), allowed as (w T)^2 in amplitude (relative) and phase (rad).
    dt, V = 1e-3, 0.05
    w = 2 * math.pi * f_hz
    n = round(1.0 / dt)
    d2, _ = _feed(
        HighGainDOB(NOMINAL, dt, EPS2, EPS3), n, dt, lambda t: 0.0,
        lambda t: V * math.sin(w * t), lambda t: 0.0, lambda t: 0.0,
    )  # fmt: skip
    t = np.arange(n) * dt
    keep = t >= 30 * EPS2  # transient a^k below 1e-10
    amp, phase = _fit(d2[keep], t[keep], w)
    bm = NOMINAL.b / NOMINAL.m
    a, _, c = lag_coefficients(dt, EPS2)
    zi = complex(math.cos(w * dt), -math.sin(w * dt))
    H = ((1 - a) * (1 - zi) / dt + bm * ((1 - a - c) * zi + c)) / (1 - a * zi)
    assert amp == pytest.approx(V * abs(H), rel=1e-7)
    assert phase == pytest.approx(math.atan2(H.imag, H.real), abs=1e-7)
    amp_c = V * math.hypot(w, bm) / math.hypot(1.0, w * EPS2)
    phase_c = math.atan2(w, bm) - math.atan(w * EPS2)
    tol = (w * dt) ** 2
    assert amp == pytest.approx(amp_c, rel=tol)
    assert phase == pytest.approx(phase_c, abs=tol)


def test_dob_constant_disturbance_settles_within_its_two_lags():
    # (5.8) fed by a Tustin derivative with tau = 1/(2 pi fc): for a constant disturbance the
    # error decays like the cascade of the differentiator's lag tau and the observer's eps;
    # for tau < eps it is within 1 % after ln(100) (eps + tau), and exact in the limit.
    dt, fc = 1e-3, 1000.0
    tau = 1 / (2 * math.pi * fc)
    model = replace(NOMINAL, k=0.0, b=0.0, h2=0.0)
    a, P0, n = 3.0, 2.0e6, 60
    d2, _ = _feed(
        DifferentiatingDOB(model, dt, EPS2, EPS3, fc), n, dt, lambda t: 0.5 * a * t * t,
        lambda t: a * t, lambda t: P0, lambda t: 0.0,
    )  # fmt: skip
    D2 = a - G2 * P0
    t = np.arange(n) * dt
    settled = t >= math.log(100.0) * (EPS2 + tau) + dt  # + one sample: the first has no slope
    assert np.all(np.abs(d2[settled] - D2) <= 0.01 * abs(D2))
    assert d2[-1] == pytest.approx(D2, rel=1e-9)


def test_dob_with_backward_differences_is_the_hgdob():
    # In a sampled loop the two observers are the same filter when the DOB's derivative is the
    # backward difference (Tustin with tau = T/2) and phi is constant: the HGDOB's advantage in
    # Remark 5.1 is then entirely in which differentiator the DOB is given.
    dt = 1e-3
    rng = random.Random(1)
    x2s = [rng.uniform(-0.1, 0.1) for _ in range(300)]
    x3s = [rng.uniform(-1e6, 1e6) for _ in range(300)]
    model = replace(NOMINAL, k=0.0, b=0.0, h2=0.0)
    euler = 1 / (math.pi * dt)
    for x2f, x3f, col in (
        (lambda k: x2s[k], lambda k: 1.0e6, 0),  # phi2 = g2 x3 constant
        (lambda k: 0.0, lambda k: x3s[k], 1),  # phi3 = -h1 x2 - h2 x3 = 0, u = 0
    ):
        hg, dob = (
            HighGainDOB(model, dt, EPS2, EPS3),
            DifferentiatingDOB(model, dt, EPS2, EPS3, euler),
        )
        for k in range(300):
            a = hg.step(0.0, x2f(k), x3f(k), 0.0)[col]
            b = dob.step(0.0, x2f(k), x3f(k), 0.0)[col]
            assert b == pytest.approx(a, rel=1e-9, abs=1e-9 * (1 + abs(a)))


def _h2_sum(pole_num: float, lag: float, n: int = 2000) -> float:
    """sum of g_k^2 for g = impulse response of (1 - z^-1) / ((1 + pole_num z^-1)(1 - lag z^-1))."""
    y1 = y2 = 0.0
    x1 = 0.0
    total = 0.0
    for k in range(n):
        x = 1.0 if k == 0 else 0.0
        v = x - x1  # (1 - z^-1)
        # (1 + p z^-1)(1 - l z^-1) = 1 + (p - l) z^-1 - p l z^-2
        y = v - (pole_num - lag) * y1 + pole_num * lag * y2
        total += y * y
        x1, y2, y1 = x, y1, y
    return total


def test_pressure_noise_through_each_observer_matches_its_transfer_function():
    # White noise of std sigma on x3 (x2 = 0, u = 0, h2 = 0 so phi3 = 0). HGDOB: d3_hat =
    # (1 - a)/T (1 - z^-1)/(1 - a z^-1) x3, std sigma (1 - a)/T sqrt(2/(1 + a)). DOB: the Tustin
    # differentiator b (1 - z^-1)/(1 + p z^-1), p = (T - 2 tau)/(T + 2 tau), then (1 - a)/(1 -
    # a z^-1): std sigma b (1 - a) sqrt(sum g_k^2). The DOB's sharper derivative amplifies more.
    dt, sigma, n, fc = 1e-3, 2.0e4, 40000, 1000.0
    rng = np.random.default_rng(0)
    noise = rng.uniform(-1, 1, n) * sigma * math.sqrt(3.0)
    model = replace(NOMINAL, h2=0.0)
    hg, dob = HighGainDOB(model, dt, EPS2, EPS3), DifferentiatingDOB(model, dt, EPS2, EPS3, fc)
    out_h = np.array([hg.step(0.0, 0.0, float(v), 0.0)[1] for v in noise])[100:]
    out_d = np.array([dob.step(0.0, 0.0, float(v), 0.0)[1] for v in noise])[100:]
    a = math.exp(-dt / EPS3)
    std_h = sigma * (1 - a) / dt * math.sqrt(2 / (1 + a))
    tau = 1 / (2 * math.pi * fc)
    b, p = 2 / (dt + 2 * tau), (dt - 2 * tau) / (dt + 2 * tau)
    std_d = sigma * b * (1 - a) * math.sqrt(_h2_sum(p, a))
    assert out_h.std() == pytest.approx(std_h, rel=0.03)  # 3 %: sampling error of a std
    assert out_d.std() == pytest.approx(std_d, rel=0.03)
    assert std_d > 1.5 * std_h


# -- the laws on rig B -------------------------------------------------------------------------
A_REF, W_REF = 0.02, math.pi
SINE_REF = Sine(A_REF, W_REF / (2 * math.pi))  # yd = 20 sin(pi t) mm (Fig. 5.3)


def closed_loop(
    cls,
    gains,
    *,
    dt: float,
    duration: float,
    true: PlantParams = NOMINAL,
    load: float = 0.0,
    reference: Sine | None = None,
) -> dict[str, np.ndarray]:
    """Measure true x1 and PL (noise-free), step the controller, saturate, advance one period."""
    reference = reference or SINE_REF
    plant = Plant(true, ConstantLoad(load) if load else None)
    ctl = cls(gains, ControlContext(dt, LIMIT, NOMINAL))
    x = plant.initial_state(0.0)
    substeps = max(1, math.ceil(dt / 2.5e-4 - 1e-9))
    n = round(duration / dt)
    e, u_out = np.empty(n), np.empty(n)
    ints = np.empty((n, len(cls.internal_names)))
    half = 0.5 * true.Ps
    for k in range(n):
        t = k * dt
        r = reference.sample(t)
        pa, pb = half + 0.5 * x[2], half - 0.5 * x[2]
        cmd = ctl.step(t, Measurement(x[0], pa, pb, pa - pb, math.nan, math.nan, 0.0), r)
        u = max(-LIMIT, min(LIMIT, cmd.current_ma))
        e[k], u_out[k], ints[k] = x[0] - r.x, cmd.current_ma, cmd.internals
        x = plant.advance(x, u, t, dt, substeps)
    return {"t": np.arange(n) * dt, "e": e, "u": u_out, "internals": ints}


def steady_amplitude(barrier: bool, dt: float, g: CLFGains) -> float:
    """Linearised estimate of the steady tracking error amplitude on the nominal plant.

    The law cancels h1 x2 with the estimated velocity, which lags by tau (the differentiator)
    plus T/2 (the held command): an error h1 tau_eff x2' acting like d3. It passes z3' = -k3 z3
    + ..., enters z2' through g2 z3 and is balanced by the z1 stiffness, 1/kb^2 (BLF) or
    k1 k2 + 1 (CLF): |z1| = g2 h1 tau_eff A w^2 / (k3 K).
    """
    tau_eff = 1 / (2 * math.pi * g.velocity_cutoff_hz) + dt / 2
    stiffness = 1 / g.kb**2 if barrier else g.k1 * g.k2 + 1.0
    return G2 * NOMINAL.h1 * tau_eff * A_REF * W_REF**2 / (g.k3 * stiffness)


LAWS = [(CLF, CLFGains()), (BLF, BLFGains()), (BLFHGDOB, BLFHGDOBGains()), (BLFDOB, BLFDOBGains())]


@pytest.mark.parametrize(
    ("cls", "gains", "dt"),
    [(c, g, 1e-3) for c, g in LAWS] + [(BLFHGDOB, BLFHGDOBGains(), 2e-4)],
    ids=[c.name for c, _ in LAWS] + ["blf_hgdob-5kHz"],
)
def test_closed_loop_on_the_nominal_plant(cls, gains, dt):
    run = closed_loop(cls, gains, dt=dt, duration=2.0)
    t, e = run["t"], run["e"]
    steady = t >= 0.5  # start transient (z2(0) = -yd'(0) = -62.8 mm/s) decays in < 0.1 s
    rms = float(np.sqrt(np.mean(e[steady] ** 2)))
    amp = steady_amplitude(cls is not CLF, dt, BLFGains() if cls is not CLF else gains)
    # the linearised amplitude, +50 %; the observers can only remove part of this error
    assert rms <= 1.5 * amp / math.sqrt(2), (rms, amp)
    if cls is not CLF:
        assert np.max(np.abs(e)) < gains.kb  # Theorem 5.2: d2 = d3 = 0 on the nominal plant
    # the feedforward h1 yd'/g3 is 6.1 mA at the peak speed: no saturation needed
    assert np.max(np.abs(run["u"])) < LIMIT
    assert run["internals"].shape[1] == len(cls.internal_names)
    assert np.all(np.isfinite(run["internals"]))


def test_case3_claims_at_1khz():
    # C5-3 (Fig. 5.6): delta f_i = -0.3 f_i, FL = -600 N, FF = sgn(x2) N.
    true = replace(NOMINAL.scaled(UNCERTAIN), coulomb_N=1.0)
    runs = {
        c.name: closed_loop(c, g, dt=1e-3, duration=2.0, true=true, load=-600.0)
        for c, g in LAWS[:3]
    }
    peak = {k: float(np.max(np.abs(r["e"]))) for k, r in runs.items()}
    rms = {k: float(np.sqrt(np.mean(r["e"][r["t"] >= 0.5] ** 2))) for k, r in runs.items()}
    kb = BLFGains().kb
    # CLF: with h1 at 0.7 the z-dynamics of (5.35) are unstable (linearised eigenvalues about
    # +430 and +20 1/s), so it leaves the 1 mm band; both BLF laws stay inside it.
    assert peak["clf"] > kb
    assert peak["blf"] < kb and peak["blf_hgdob"] < kb
    # BLF w/o observer, linearised: d3 = 0.3 h1 x2 gives z1 = g2 (d3/k3) kb^2 in phase with the
    # velocity (amplitude 0.39 mm), d2 = 60 m/s^2 an offset d2 kb^2 = 0.06 mm: rms 0.28 mm.
    d3_amp = 0.3 * NOMINAL.h1 * A_REF * W_REF
    amp, offset = G2 * d3_amp / BLFGains().k3 * kb**2, 60.0 * kb**2
    predicted = math.sqrt(amp**2 / 2 + offset**2)
    assert 0.7 * predicted < rms["blf"] < 1.3 * predicted
    # the HGDOB removes the lumped disturbance (Fig. 5.6c): at least 10x smaller rms
    assert rms["blf_hgdob"] < 0.1 * rms["blf"]


def test_the_barrier_clamps_a_sample_beyond_kb():
    ctl = BLF(BLFGains(), ControlContext(1e-3, LIMIT, NOMINAL))
    m = Measurement(0.002, 6e6, 6e6, 0.0, math.nan, math.nan, 0.0)
    cmd = ctl.step(0.0, m, RefSample(0.0, 0.0, 0.0, 0.0))
    named = dict(zip(BLF.internal_names, cmd.internals, strict=True))
    assert named["barrier_clamped"] == 1.0 and math.isfinite(cmd.current_ma)
    assert cmd.current_ma < -LIMIT  # far behind the barrier: full effort back


def test_reset_makes_runs_repeat():
    ctl = BLFHGDOB(BLFHGDOBGains(), ControlContext(1e-3, LIMIT, NOMINAL))
    ref = Sine(0.02, 0.5)

    def go() -> list[float]:
        ctl.reset()
        out = []
        for k in range(50):
            m = Measurement(1e-4 * k, 6e6, 6e6, 1e3 * k, math.nan, math.nan, 0.0)
            out.append(ctl.step(k * 1e-3, m, ref.sample(k * 1e-3)).current_ma)
        return out

    assert go() == go()


def test_default_velocity_filter_is_the_dissertations_euler_difference_at_1khz():
    assert EULER_1KHZ_HZ == pytest.approx(1000 / math.pi)
    a = BLF(BLFGains(), ControlContext(1e-3, LIMIT, NOMINAL))
    b = BLF(BLFGains(velocity_cutoff_hz=None), ControlContext(1e-3, LIMIT, NOMINAL))
    ref = Sine(0.02, 0.5)
    for k in range(20):
        m = Measurement(3e-5 * k * k, 6e6, 6e6, 0.0, math.nan, math.nan, 0.0)
        ca, cb = a.step(k * 1e-3, m, ref.sample(k * 1e-3)), b.step(k * 1e-3, m, ref.sample(0))
        assert ca.internals[0] == pytest.approx(cb.internals[0], rel=1e-9, abs=1e-12)
        if k:
            assert ca.internals[0] == pytest.approx(3e-5 * (2 * k - 1) / 1e-3)  # (x_k - x_k-1)/T


@pytest.mark.parametrize("dt", [1e-3, 2e-4])
def test_default_dob_derivative_is_the_backward_difference_at_the_running_rate(dt):
    # Section 5.5.2: derivatives "using the forward Euler method". The DOB inside blf_dob,
    # fed a pressure parabola, forms (x3_k - x3_k-1)/T at 1 and at 5 kHz.
    ctl = BLFDOB(BLFDOBGains(), ControlContext(dt, LIMIT, NOMINAL))
    obs = ctl._obs
    x3 = [2e5 * k * k for k in range(12)]
    for k, v in enumerate(x3):
        obs.step(0.0, 0.0, v, 0.0)
        if k:
            assert obs.x3_dot == pytest.approx((v - x3[k - 1]) / dt, rel=1e-9)


# -- Theorem 5.2 -------------------------------------------------------------------------------
CTX = ControlContext(1e-3, LIMIT, NOMINAL)


@pytest.mark.parametrize("cls", [CLF, BLF, BLFHGDOB, BLFDOB])
def test_printed_gains_meet_the_conditions(cls):
    checks = cls.checks(cls.Gains(), CTX, 0.0, 0.0)
    assert checks and all(c.holds for c in checks), checks


def test_checks_evaluate_theorem_5_2():
    names = {c.name for c in BLFHGDOB.checks(BLFHGDOBGains(), CTX, 0.0, 0.0)}
    assert {"Theorem 5.2: |z1(0)| < kb", "Theorem 5.2: eps2 < 4 k2"} <= names
    assert "Theorem 5.2: eps3 < 4 k3" in names
    assert not any("eps" in c.name for c in BLF.checks(BLFGains(), CTX, 0.0, 0.0))
    assert not any("kb" in c.name or "eps" in c.name for c in CLF.checks(CLFGains(), CTX, 0, 0))


@pytest.mark.parametrize(
    ("cls", "gains", "x1_0", "failing"),
    [
        (BLFHGDOB, BLFHGDOBGains(k2=1e-4), 0.0, "Theorem 5.2: eps2 < 4 k2"),  # 6.7e-4 >= 4e-4
        (BLFDOB, BLFDOBGains(eps3=1.0, k3=0.2), 0.0, "Theorem 5.2: eps3 < 4 k3"),  # 1 >= 0.8
        (BLF, BLFGains(), 0.0015, "Theorem 5.2: |z1(0)| < kb"),
        (BLFHGDOB, BLFHGDOBGains(kb=5e-4), -0.0005, "Theorem 5.2: |z1(0)| < kb"),  # = kb
        (CLF, CLFGains.model_construct(k1=-1.0, k2=700.0, k3=130.0), 0.0, "Theorem 5.2: k1 > 0"),
    ],
)
def test_checks_reject_violating_gains(cls, gains, x1_0, failing):
    checks = {c.name: c for c in cls.checks(gains, CTX, x1_0, 0.0)}
    assert not checks[failing].holds and checks[failing].necessary
    assert all(c.holds for n, c in checks.items() if n != failing)


# -- case files --------------------------------------------------------------------------------
@pytest.mark.parametrize("n", range(1, 7))
def test_case_files_load_and_match_section_5_5(n):
    exp, rig_path = load_experiment(CASES / f"case{n}.yaml")
    rig = load_rig(rig_path)
    sim = rig.simulation
    assert exp.controller.name == "blf_hgdob" and exp.duration_s == 8.0
    used = ("m", "Ap", "k", "b", "h1", "h2", "h3", "kv", "Ps")  # what (5.5) needs; no friction
    assert [getattr(rig.model, f) for f in used] == [getattr(NOMINAL, f) for f in used]
    uncertain = n != 2
    assert sim.plant_scale == (UNCERTAIN if uncertain else {})
    assert (sim.load.force_N, sim.plant.coulomb_N) == ((0.0, 0.0) if n == 1 else (-600.0, 1.0))
    if n <= 3:
        assert (exp.reference.kind, exp.reference.amplitude_m) == ("sine", 0.02)
        assert exp.reference.frequency_hz == 0.5
    else:
        assert (exp.reference.kind, exp.reference.amplitude_m) == ("near_rectangular", 0.01)
    noise = sim.noise
    if n == 6:
        assert noise.distribution == "uniform" and noise.lvdt == 5.0e-5
        assert noise.pressure_a + noise.pressure_b == 5.0e4  # |x3n| = |nA - nB| < 5e4 Pa
    else:
        assert (noise.lvdt, noise.pressure_a, noise.pressure_b) == (0.0, 0.0, 0.0)
    xd0 = 0.0  # both references start at 0
    assert all(c.holds for c in BLFHGDOB.checks(BLFHGDOBGains(), CTX, sim.initial_position_m, xd0))

"""Chapter 4: the rotational load, the DOB (4.6)-(4.7), Friedland's (4.34) and the three
flatness-based controllers (4.26)/(4.27)/(4.35) on the chapter's nominal plant.

Closed-loop bounds are derived from the case, not read off a run. The main one: the h1 x2
term of (4.27) cancels the piston's flow only as well as the Tustin velocity matches the
velocity over the coming hold period. Its lag (tau = 1/(2 pi fc), plus T/2 for the hold) times
the acceleration leaves a flow error h1 (tau + T/2) xd'' that the pressure loop k3 turns into a
force error Ap h1 (tau + T/2) xd''/k3; the error loop (4.29) turns a force f into
e1 = (f/m) s/det(sI - Am), which at 1 Hz is f/(m (k1 + k1v k2)) within 0.5 %. Disturbance
residuals (d itself without a DOB, d~ = H d with it) enter the same way.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm

from ehs_bench.config import load_experiment, load_rig
from ehs_bench.controllers.base import ControlContext, Measurement
from ehs_bench.controllers.ch4 import (
    Flatness,
    FlatnessDOB,
    FlatnessDOBGains,
    FlatnessFriedland,
    FlatnessGains,
    error_matrix,
    vsc_surface,
)
from ehs_bench.observers.ch4 import (
    DisturbanceObserver,
    FriedlandObserver,
    dob_cutoff_rad_s,
    dob_error_gain,
)
from ehs_bench.references import RefSample, Sine
from sim_target.config import RotationalLoadConfig, build_load
from sim_target.plant import Plant, RotationalLoad, rig_a_params

from .conftest import CONFIGS

P = rig_a_params(k=0.0, valve_dynamics=False)  # chapter 4's nominal plant (4.5)
LOAD = RotationalLoad(294.0, 62.83, 20.0, 1e-3)  # section 4.6.1
A_REF, W_REF = 0.008, 2.0 * math.pi  # xd = 0.008 sin(2 pi t)
LIMIT = 20.0  # rig A's current limit [mA]
FINE_STEP = 2.5e-5  # RK4 step of the chapter 4 rigs (configs/rigs/sim_rig_a_ch4.yaml)
LSB_X = 0.06 / 2**16  # rig A LVDT: +-30 mm, 16 bits
LSB_P = 2.5e7 / 2**16  # rig A pressure transducers: 0..25 MPa, 16 bits


# --------------------------------------------------------------------------- the load


def test_rotational_load_is_d_of_4_4_entering_as_4_3_says() -> None:
    """FL = d = mL sin(r x1) + a tanh(x2/v_s), and x2' = (-k x1 - b x2 + Ap x3 - d)/m (4.3)."""
    plant = Plant(P, LOAD)
    rng = np.random.default_rng(4)
    for _ in range(50):
        x1, x2, x3 = rng.uniform(-0.02, 0.02), rng.uniform(-0.1, 0.1), rng.uniform(-3e6, 3e6)
        d = 294.0 * math.sin(62.83 * x1) + 20.0 * math.tanh(x2 / 1e-3)
        assert LOAD.force(0.0, x1, x2) == pytest.approx(d, rel=1e-14, abs=1e-12)
        dx = plant.derivatives(0.0, (x1, x2, x3, 0.0, 0.0), 2.0)
        assert dx[1] == pytest.approx((P.Ap * x3 - d) / P.m, rel=1e-12)  # (4.3), k = b = 0
    # positive d opposes extension: pushing out at x1 > 0 meets a positive load
    assert LOAD.force(0.0, 0.008, 0.05) > 0 and LOAD.force(0.0, -0.008, -0.05) < 0


def test_rotational_load_integrates_like_a_reference_solver() -> None:
    """The stepper's time-varying load path against scipy (DOP853, rtol 1e-11; Radau agrees
    with it to 1e-5 Pa here but takes 10 s) on (4.3)-(4.5) written from the equations: +3 mA
    for 25 ms, then -3 mA. Open loop, each current step sets the undamped oil column (914
    Hz) ringing with ~35 mm/s, through the friction's tanh at every swing, a harsh case for
    RK4's phase error: at the rigs' 2.5e-5 s step the error is about 1.6 kPa of the ~2e5 Pa
    ringing; at 6.25e-6 s (used here) it is fourth-order small, and the bound is a tenth of
    a 16-bit LSB (LVDT 0.92 um, pressure 381 Pa). (In closed loop, where the ringing is
    small, 2.5e-5 s and 6.25e-6 s give the same case figures.)"""
    plant = Plant(P, LOAD)

    def rhs(t: float, y: np.ndarray, u: float) -> list[float]:
        x1, x2, x3 = y
        xv = P.kv * u  # (4.1)
        d = 294.0 * math.sin(62.83 * x1) + 20.0 * math.tanh(x2 / 1e-3)  # (4.4)
        dp = P.Ps - math.copysign(1.0, xv) * x3
        return [x2, (P.Ap * x3 - d) / P.m, -P.h1 * x2 - P.h2 * x3 + P.h3 * math.sqrt(dp) * xv]

    x = plant.initial_state()
    y = np.zeros(3)
    dt = 1e-3
    v_seen = []
    for k in range(50):
        u = 3.0 if k < 25 else -3.0  # reverse half way: the friction term switches
        sol = solve_ivp(rhs, (k * dt, (k + 1) * dt), y, args=(u,), method="DOP853",
                        rtol=1e-11, atol=[1e-15, 1e-13, 1e-5])  # fmt: skip
        y = sol.y[:, -1]
        x = plant.advance(x, u, k * dt, dt, round(dt / 6.25e-6))
        assert abs(x[0] - y[0]) < 0.1 * LSB_X and abs(x[2] - y[2]) < 0.1 * LSB_P
        v_seen.append(x[1])
    assert min(v_seen) < -1e-3 < 1e-3 < max(v_seen)  # the run did reverse through the tanh


def test_rotational_load_config() -> None:
    rig = load_rig(CONFIGS / "rigs" / "sim_rig_a_ch4_load.yaml")
    load = build_load(rig.simulation.load)
    assert load == LOAD
    assert rig.model.k == 0.0 and not rig.model.valve_dynamics  # nominal model (4.5)
    assert rig.simulation.max_step_s * 20.0 / (1e-3 * rig.model.m) <= 2.0  # friction resolved
    with pytest.raises(ValueError):
        RotationalLoadConfig(kind="rotational", smoothing_mps=0.0)
    with pytest.raises(ValueError):
        RotationalLoadConfig(kind="rotational", coulomb_N=-1.0)


def test_case_files_name_their_controllers_and_rigs() -> None:
    want = {1: ("flatness", "sim_rig_a_ch4"), 2: ("flatness", "sim_rig_a_ch4_load")}
    want |= {3: ("flatness_friedland", "sim_rig_a_ch4_load")}
    want |= {4: ("flatness_dob", "sim_rig_a_ch4_load")}
    classes = {c.name: c for c in (Flatness, FlatnessFriedland, FlatnessDOB)}
    for i, (ctl, rig_name) in want.items():
        exp, rig_path = load_experiment(CONFIGS / "cases" / "ch4" / f"case{i}.yaml")
        assert exp.controller.name == ctl
        assert load_rig(rig_path).config.name == rig_name
        gains = classes[ctl].Gains.model_validate(exp.controller.gains)
        assert gains == classes[ctl].Gains()  # the files restate the defaults = printed values
        assert (exp.reference.amplitude_m, exp.reference.frequency_hz) == (A_REF, 1.0)


# --------------------------------------------------------------------------- observers


def test_dob_constant_disturbance_is_exact_at_the_samples() -> None:
    """A constant d0 on a piston held still (x2 = 0, F = d0): the inputs are constant, so the
    exactly discretised DOB must reproduce the continuous step response of H (4.8) at every sample:
    d~(t)/d0 = e^(-zeta wn t) (cos wd t - (zeta wn/wd) sin wd t). zeta wn = kP/2 = 15.7 1/s,
    wd = sqrt(kI - kP^2/4) = 10.4 rad/s; the envelope sqrt(1 + (zeta wn/wd)^2) e^(-kP t/2)
    falls below 2 % at t = 2 ln(50 sqrt(1 + (kP/(2 wd))^2))/kP = 0.287 s."""
    kP, kI, m, T = 10.0 * math.pi, (6.0 * math.pi) ** 2, P.m, 1e-3
    dob = DisturbanceObserver(m, kP, kI, T)
    d0 = 150.0
    sig, wd = kP / 2.0, math.sqrt(kI - kP * kP / 4.0)
    t_settle = 2.0 * math.log(50.0 * math.sqrt(1.0 + (sig / wd) ** 2)) / kP
    assert t_settle == pytest.approx(0.287, abs=1e-3)
    for k in range(600):
        t = k * T
        d_hat = dob.step(d0, 0.0)
        d_err = d0 * math.exp(-sig * t) * (math.cos(wd * t) - sig / wd * math.sin(wd * t))
        assert d0 - d_hat == pytest.approx(d_err, abs=1e-9 * d0)
        if t >= t_settle:
            assert abs(d0 - d_hat) < 0.02 * d0
    dob.reset()
    assert (dob.x2_hat, dob.sigma, dob.step(d0, 0.0)) == (0.0, 0.0, 0.0)  # d_hat(0) = 0


@pytest.mark.parametrize("w", [2.0 * math.pi, 8.0 * math.pi])
def test_dob_tracks_a_sine_with_the_error_h_predicts(w: float) -> None:
    """d = D sin(w t) on a free mass (F = 0): x2 = (D/(m w))(cos w t - 1), sampled exactly.
    The steady error phasor must be H(jw) D (4.8): |H| = 0.106 at 1 Hz, 0.83 at 4 Hz (near
    the cut-off). The DOB interpolates x2 linearly between samples, which misses a sine by
    up to (w T)^2/8 of its amplitude, and x2 reaches d_hat through m (kP + s), so the
    phasor may differ by about D ((kP + w) T)^2/8; allowed: 4x that (0.14 N of D = 100 N at
    4 Hz, 1 kHz). A zero-order hold of x2 would err by ~kP T/2 D = 1.6 N instead."""
    kP, kI, m, T = 10.0 * math.pi, (6.0 * math.pi) ** 2, P.m, 1e-3
    dob = DisturbanceObserver(m, kP, kI, T)
    D = 100.0
    period = round(2.0 * math.pi / w / T)  # whole samples per period (1000, 250)
    n0, n1 = round(2.0 / T), round(2.0 / T) + 2 * period  # 2 s to settle, then 2 periods
    c = s = 0.0
    for k in range(n1):
        t = k * T
        x2 = D / (m * w) * (math.cos(w * t) - 1.0)
        d_err = D * math.sin(w * t) - dob.step(0.0, x2)
        if k >= n0:  # project on sin and cos over whole periods
            s += d_err * math.sin(w * t)
            c += d_err * math.cos(w * t)
    n = n1 - n0
    phasor = complex(2.0 * s / n, 2.0 * c / n)  # d~ = Re(p) sin(w t) + Im(p) cos(w t)
    H = (1j * w) ** 2 / ((1j * w) ** 2 + kP * 1j * w + kI)
    assert abs(H) == pytest.approx(dob_error_gain(kP, kI, w), rel=1e-12)
    assert abs(phasor - H * D) <= 4.0 * D * ((kP + w) * T) ** 2 / 8.0


def test_dob_discretisation_is_the_ramp_invariant_one() -> None:
    """Phi, Gamma0, Gamma1 of DisturbanceObserver against quadrature of e^(A s) B."""
    from scipy.integrate import quad_vec

    kP, kI, m, T = 10.0 * math.pi, (6.0 * math.pi) ** 2, P.m, 1e-3
    dob = DisturbanceObserver(m, kP, kI, T)
    A = np.array([[-kP, kI], [-1.0, 0.0]])
    B = np.array([[1.0 / m, kP], [0.0, 1.0]])
    g0 = quad_vec(lambda x: expm(A * x) @ B, 0.0, T, epsabs=1e-16)[0]
    g1 = quad_vec(lambda x: expm(A * (T - x)) @ B * (x / T), 0.0, T, epsabs=1e-16)[0]
    np.testing.assert_allclose([[dob._p11, dob._p12], [dob._p21, dob._p22]], expm(A * T))
    np.testing.assert_allclose([[dob._a11, dob._a12], [dob._a21, dob._a22]], g0, atol=1e-15)
    np.testing.assert_allclose([[dob._b11, dob._b12], [dob._b21, dob._b22]], g1, atol=1e-15)


def test_dob_cutoff_is_the_minus_3_db_point() -> None:
    kP, kI = 10.0 * math.pi, (6.0 * math.pi) ** 2
    wc = dob_cutoff_rad_s(kP, kI)
    assert dob_error_gain(kP, kI, wc) == pytest.approx(math.sqrt(0.5), rel=1e-12)
    assert wc == pytest.approx(22.79, abs=0.01)


@pytest.mark.parametrize("mu", [1.0, 2.0])
def test_friedland_converges_to_the_coulomb_level_at_its_rate(mu: float) -> None:
    """m x2' = F - a sgn(x2) at constant x2 = v > 0 needs F = a: then (4.34) gives
    a_hat' = (ka mu/m) v^(mu-1) s^2 (F/s - a_hat), s = tanh(v/v_s), whose exact solution the
    exponential update reproduces at every sample; a_hat -> F/s ~ a within 1/alpha."""
    m, ka, T, vs, v, a = P.m, 10.0, 1e-3, 1e-3, 0.03, 20.0
    obs = FriedlandObserver(m, ka, mu, T, vs)
    s = math.tanh(v / vs)
    alpha = ka * mu * v ** (mu - 1.0) * s * s / m
    a_eq = a / s
    a0 = -ka * v**mu  # z(0) = 0
    for k in range(round(5.0 / alpha / T)):
        d_hat = obs.step(a, v)
        a_hat = a_eq - (a_eq - a0) * math.exp(-alpha * k * T)
        assert obs.a_hat == pytest.approx(a_hat, abs=1e-9 * a)
        assert d_hat == pytest.approx(a_hat * s, abs=1e-9 * a)
    assert abs(obs.a_hat - a) < 0.01 * (a - a0)  # e^-5 of the initial error


def test_friedland_stops_adapting_at_zero_velocity() -> None:
    """z' = 0 at x2 = 0 (the text under Case 3): whatever F, the estimate holds."""
    obs = FriedlandObserver(P.m, 10.0, 1.0, 1e-3, 1e-3)
    for _ in range(100):
        obs.step(20.0, 0.03)
    z = obs.z
    for _ in range(100):
        assert obs.step(500.0, 0.0) == 0.0  # d_hat = a_hat sgn(0) = 0
    assert obs.z == z


# --------------------------------------------------------------------------- closed loop


def closed_loop(cls, rate: float, load=None, t_end: float = 2.0) -> dict[str, np.ndarray]:
    """The controller on the nominal plant (4.5): true x1 and PA, PB quantised like rig A's
    16-bit ADC, saturation at the limit, the plant advanced one period (RK4, 2.5e-5 s)."""
    dt = 1.0 / rate
    ctl = cls(cls.Gains(), ControlContext(dt, LIMIT, P))
    plant = Plant(P, load)
    x = plant.initial_state()
    ref = Sine(A_REF, 1.0)
    sub = max(1, math.ceil(dt / FINE_STEP - 1e-9))
    names = ctl.internal_names
    i_d = names.index("d_hat") if "d_hat" in names else None
    rows = []
    for k in range(round(t_end * rate)):
        t = k * dt
        r = ref.sample(t)
        pa = round(0.5 * (P.Ps + x[2]) / LSB_P) * LSB_P
        pb = round(0.5 * (P.Ps - x[2]) / LSB_P) * LSB_P
        meas = Measurement(round(x[0] / LSB_X) * LSB_X, pa, pb, pa - pb, P.Ps, math.nan, 0.0)
        cmd = ctl.step(t, meas, r)
        assert len(cmd.internals) == len(names)
        u = max(-LIMIT, min(LIMIT, cmd.current_ma))
        d = plant.load_force(t, x[0], x[1])
        rows.append((t, x[0] - r.x, u, d, cmd.internals[i_d] if i_d is not None else 0.0, r.v))
        x = plant.advance(x, u, t, dt, sub)
    a = np.array(rows)
    return {k: a[:, i] for i, k in enumerate(("t", "e", "u", "d", "d_hat", "v"))}


def loop_gain(g: FlatnessGains) -> float:
    """k1 + k1v k2: e1 = f/(m (k1 + k1v k2)) for a 1 Hz force f (see the module docstring)."""
    return g.k1 + g.k1v * g.k2


def lag_error(g: FlatnessGains, rate: float) -> float:
    """Peak e1 from the velocity lag in the h1 x2 cancellation (module docstring)."""
    lag = 1.0 / (2.0 * math.pi * g.velocity_cutoff_hz) + 0.5 / rate
    f = P.Ap * P.h1 * lag * A_REF * W_REF**2 / g.k3
    return f / (P.m * loop_gain(g))


RATE = 5000.0  # where the sampled loop is stable (see test_sampled_loop_stability_by_rate)


@pytest.fixture(scope="module")
def runs() -> dict[int, dict[str, np.ndarray]]:
    return {
        1: closed_loop(Flatness, RATE),
        2: closed_loop(Flatness, RATE, LOAD),
        3: closed_loop(FlatnessFriedland, RATE, LOAD),
        4: closed_loop(FlatnessDOB, RATE, LOAD),
    }


def after(run: dict[str, np.ndarray], key: str, t0: float = 1.0) -> np.ndarray:
    return run[key][run["t"] >= t0]  # the second period: the start-up transient is over


def rms(v: np.ndarray) -> float:
    return float(np.sqrt(np.mean(v * v)))


def test_case1_error_is_the_velocity_lag_estimate(runs) -> None:
    """No load: max|e| within 30 % of the lag estimate (65 um at 5 kHz, fc = 100 Hz): the lag
    explains the error. u is the flow feedforward (h1/(h3 kv sqrt(Ps))) max|xd'| = 3.74 mA
    plus at most 20 %."""
    g = FlatnessGains()
    e, u = after(runs[1], "e"), after(runs[1], "u")
    assert 0.7 < np.abs(e).max() / lag_error(g, RATE) < 1.3
    u_ff = P.h1 / (P.h3 * P.kv * math.sqrt(P.Ps)) * A_REF * W_REF
    assert np.abs(u).max() < 1.2 * u_ff


def test_case2_without_dob_the_load_sets_the_error(runs) -> None:
    """Under d, (4.35) sees the whole load: e1 <= (D1 + a)/(m (k1 + k1v k2)) + the lag term,
    D1 = 2 J1(r A) mL = 142.5 N the fundamental of 294 sin(62.83 x1) at x1 = A sin(wt).
    Claim (Figure 4.5): worse than case 1 (asserted: rms more than 3x)."""
    g = FlatnessGains()
    D1 = 2.0 * 294.0 * _bessel_j1(62.83 * A_REF)
    bound = (D1 + 20.0) / (P.m * loop_gain(g)) + lag_error(g, RATE)
    e = after(runs[2], "e")
    assert np.abs(e).max() < bound
    assert rms(e) > 3.0 * rms(after(runs[1], "e"))


def test_case3_friedland_error_peaks_after_reversals(runs) -> None:
    """a_hat follows d sgn(x2), which jumps by 2 (mL sin(r A) + a) = 323 N at a reversal and is
    recovered at ka mu/m = 20 1/s: e1 <= that jump/(m (k1 + k1v k2)) + the lag term, and each
    half period's peak comes within 0.1 s after the reversal (Figure 4.6)."""
    g = FlatnessGains()
    jump = 2.0 * (294.0 * math.sin(62.83 * A_REF) + 20.0)
    e, t = after(runs[3], "e"), after(runs[3], "t")
    assert np.abs(e).max() < jump / (P.m * loop_gain(g)) + lag_error(g, RATE)
    for k in range(2):  # reversals of xd at t = 1.25 and 1.75 s
        window = (t >= 1.0 + 0.5 * k) & (t < 1.5 + 0.5 * k)
        t_peak = t[window][np.argmax(np.abs(e[window]))]
        assert 0.0 <= t_peak - (1.25 + 0.5 * k) < 0.1


def test_case4_dob_recovers_accuracy_and_d_hat_tracks_d(runs) -> None:
    """d~ = H d: the fundamental leaves |H(jw)| D1 = 15 N, each Coulomb reversal a 2a = 40 N
    step of H's step response; with the VSC's d~max, e1 <= (2a + |H| D1 + d~max)/(m (k1 +
    k1v k2)) + the lag term. d~ rms within 30 % of sqrt((|H| D1)^2/2 + E/0.5 s), E the energy
    of the 40 N step response. Claims (Figure 4.7): rms e below cases 2 and 3; d_hat ~ d."""
    g = FlatnessDOBGains()
    D1 = 2.0 * 294.0 * _bessel_j1(62.83 * A_REF)
    H1 = dob_error_gain(g.kP, g.kI, W_REF)
    run = runs[4]
    e = after(run, "e")
    bound = (40.0 + H1 * D1 + g.d_tilde_max) / (P.m * loop_gain(g)) + lag_error(g, RATE)
    assert np.abs(e).max() < bound
    assert rms(e) < min(rms(after(runs[2], "e")), rms(after(runs[3], "e")))
    sig, wd = g.kP / 2.0, math.sqrt(g.kI - g.kP**2 / 4.0)
    ts = np.arange(0.0, 0.5, 1e-4)
    step = 40.0 * np.exp(-sig * ts) * (np.cos(wd * ts) - sig / wd * np.sin(wd * ts))
    predicted = math.sqrt((H1 * D1) ** 2 / 2.0 + float(np.sum(step**2)) * 1e-4 / 0.5)
    d_err = after(run, "d") - after(run, "d_hat")
    assert rms(d_err) < 1.3 * predicted
    assert rms(d_err) < 0.2 * rms(after(run, "d"))


def _bessel_j1(x: float) -> float:
    """J1(x) by its series (x < 1 here)."""
    total = 0.0
    for k in range(12):
        total += (-1) ** k * (x / 2.0) ** (2 * k + 1) / (math.factorial(k) * math.factorial(k + 1))
    return total


@pytest.mark.parametrize(("rate", "grows"), [(1000.0, True), (2000.0, True), (5000.0, False)])
def test_sampled_loop_stability_by_rate(rate: float, grows: bool) -> None:
    """The printed gains on the algebraic-spool plant: at rest (xd = 0), a 1 Pa kick of x3
    rings in the oil column (914 Hz); the sampled loop amplifies it at 1 and 2 kHz (linearised
    spectral radius 1.035 and 1.13) and damps it at 5 kHz. Measured as the sample-to-sample
    change of u, first tenth of the run against the last (the slow e0 mode does not reach
    it): growth above 100x, or decay below 1/100. The plant is integrated finely, so RK4
    adds no damping of its own."""
    dt = 1.0 / rate
    ctl = Flatness(FlatnessGains(), ControlContext(dt, LIMIT, P))
    plant = Plant(P)
    x = (0.0, 0.0, 1.0, 0.0, 0.0)
    rest = RefSample(0.0, 0.0, 0.0, 0.0)
    sub = max(1, math.ceil(dt / FINE_STEP - 1e-9))
    us = []
    for k in range(round(0.3 * rate)):
        meas = Measurement(x[0], 0.0, 0.0, x[2], P.Ps, math.nan, 0.0)
        u = ctl.step(k * dt, meas, rest).current_ma
        us.append(u)
        x = plant.advance(x, u, k * dt, dt, sub)
    du = np.abs(np.diff(us))
    n = len(du)
    early, late = du[: n // 10].max(), du[-n // 10 :].max()
    assert (late > 100.0 * early) if grows else (late < 0.01 * early)


# --------------------------------------------------------------------------- gain checks


def ctx(rate: float = 1000.0) -> ControlContext:
    return ControlContext(1.0 / rate, LIMIT, P)


@pytest.mark.parametrize("cls", [Flatness, FlatnessFriedland, FlatnessDOB])
def test_checks_accept_the_printed_gains(cls) -> None:
    checks = cls.checks(cls.Gains(), ctx(), 0.0, 0.0)
    assert checks and all(c.holds for c in checks if c.necessary), checks
    names = " ".join(c.name for c in checks)
    assert "Am Hurwitz" in names and "k3 > 0" in names


def test_dob_checks_numbers() -> None:
    checks = {c.name: c for c in FlatnessDOB.checks(FlatnessDOBGains(), ctx(), 0.0, 0.0)}
    cut = checks["Theorems 4.1, 4.2: DOB cut-off above the disturbance frequency"]
    assert cut.holds and "22.79" in cut.detail and "3.158" in cut.detail
    # (4.9) with the printed numbers: |H(j 3.16)| 294 = 8.16 N > d~max = 5 N (informational)
    bound = checks["(4.9): d~max covers the DOB error at wd"]
    g = FlatnessDOBGains()
    level = dob_error_gain(g.kP, g.kI, g.disturbance_freq_rad_s) * 294.0
    assert level == pytest.approx(8.16, abs=0.01)
    assert not bound.holds and not bound.necessary and f"{level:.4g} N" in bound.detail


@pytest.mark.parametrize(
    ("changes", "failing"),
    [
        ({"k3": -1.0}, "k3 > 0"),
        ({"k0": 2.0e9}, "Am Hurwitz"),  # a2 a1 = 2600 * 450000 = 1.17e9 < a0
        ({"kP": 1.0, "kI": 1.0}, "DOB cut-off"),  # wc = 1.27 rad/s < 3.16 rad/s
    ],
)
def test_dob_checks_reject_violating_gains(changes: dict, failing: str) -> None:
    checks = FlatnessDOB.checks(FlatnessDOBGains(**changes), ctx(), 0.0, 0.0)
    bad = [c.name for c in checks if c.necessary and not c.holds]
    assert any(failing in name for name in bad), bad
    if failing == "Am Hurwitz":  # no Pm > 0 solves the Lyapunov equation then
        assert sorted(bad) == sorted(["Theorem 4.2: Am Hurwitz ((4.26))",
                                      "Theorem 4.2: Pm > 0 (VSC surface p0, p1, p2)"])  # fmt: skip
    else:
        assert len(bad) == 1, bad


def test_flatness_checks_reject_violating_gains() -> None:
    # (4.35): s^3 + k2 s^2 + (k1 + k1v k2) s + k0: k0 > k2 (k1 + k1v k2) breaks Routh
    g = FlatnessGains(k0=2500.0 * 450000.0 * 1.01)
    bad = [c for c in Flatness.checks(g, ctx(), 0.0, 0.0) if not c.holds]
    assert [c.name for c in bad] == ["Theorem 4.2: Am Hurwitz ((4.35))"]
    assert not all(c.holds for c in FlatnessFriedland.checks(FlatnessGains(k3=0.0), ctx(), 0, 0))


def test_error_matrices_and_vsc_surface() -> None:
    g = FlatnessDOBGains()
    np.testing.assert_allclose(np.poly(error_matrix(g, "4.26"))[1:], [2600.0, 450000.0, 1000.0])
    np.testing.assert_allclose(np.poly(error_matrix(g, "4.35"))[1:], [2500.0, 450000.0, 1000.0])
    am = error_matrix(g, "4.26")
    pm, (p0, p1, p2) = vsc_surface(g)
    np.testing.assert_allclose(am.T @ pm + pm @ am, -np.diag([1.0, 1e4, 1.0]), atol=1e-9)
    assert np.linalg.eigvalsh(pm).min() > 0 and p2 == 1.0 and p0 > 0 and p1 > 0


def test_reset_and_determinism() -> None:
    c = FlatnessDOB(FlatnessDOBGains(), ctx())
    meas = Measurement(0.001, 1.1e7, 1.0e7, 1.0e6, P.Ps, math.nan, 0.0)
    r = RefSample(0.0, 0.05, 0.0, -2.0)
    first = [c.step(k * 1e-3, meas, r) for k in range(5)]
    c.reset()
    again = [c.step(k * 1e-3, meas, r) for k in range(5)]
    assert first == again
    with pytest.raises(ValueError):
        Flatness(FlatnessGains(), ControlContext(1e-3, LIMIT, None))


def test_case_files_exist() -> None:
    assert sorted(p.name for p in (CONFIGS / "cases" / "ch4").glob("*.yaml")) == [
        f"case{i}.yaml" for i in range(1, 5)
    ]
    assert Path(CONFIGS / "rigs" / "sim_rig_a_ch4.yaml").exists()

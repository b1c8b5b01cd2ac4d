"""Chapter 3: the high-gain observer (3.6) against known answers, the passivity-based (3.35) and
backstepping (3.30) output-feedback laws in a closed loop on rig A's nominal plant, and the gain
checks (Lemma 3.1, (3.10)/(3.11), Theorem 3.3)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg

from ehs_bench.controllers.base import ControlContext, Measurement
from ehs_bench.controllers.ch3 import (
    BacksteppingHGO,
    BacksteppingHGOGains,
    PassivityHGO,
    PassivityHGOGains,
)
from ehs_bench.controllers.pi_ff import PIFF, PIFFGains
from ehs_bench.observers.ch3 import (
    BUTTERWORTH5,
    PRINTED_L,
    HighGainObserver,
    observer_gain,
    printed_gain_fit,
)
from ehs_bench.references import Sine, Step
from sim_target.plant import Plant, rig_a_params

P = rig_a_params()  # chapter 3: valve dynamics on, k = 5.561e5
EPS = 1.0 / 258.87
LIMIT = 20.0  # rig A's current limit [mA]
LVDT = (-0.030, 0.030, 16)  # rig A's LVDT ADC (configs/rigs/sim_rig_a.yaml)


def adc(x: float) -> float:
    lo, hi, bits = LVDT
    n = (1 << bits) - 1
    return lo + round((x - lo) / (hi - lo) * n) * (hi - lo) / n


def closed_loop(controller, ref, duration_s: float, dt: float = 1e-3):
    """The direct loop of the brief: true x1 through the ADC, controller, saturation, one
    period of the nominal plant (RK4 at <= 0.25 ms).

    Returns t, e = x1 - xd, the applied u, the states and the internals."""
    plant = Plant(P)
    x = plant.initial_state(0.0)
    sub = max(1, math.ceil(dt / 2.5e-4 - 1e-9))
    n = round(duration_s / dt)
    e, u_app, xs, internals = np.empty(n), np.empty(n), np.empty((n, 5)), []
    for k in range(n):
        t = k * dt
        r = ref.sample(t)
        cmd = controller.step(t, Measurement(adc(x[0]), 0.0, 0.0, x[2], math.nan, math.nan, 0.0), r)
        u = min(max(cmd.current_ma, -LIMIT), LIMIT)
        e[k], u_app[k], xs[k] = x[0] - r.x, u, x
        internals.append(cmd.internals)
        x = plant.advance(x, u, t, dt, sub)
    return np.arange(n) * dt, e, u_app, xs, np.array(internals)


# ----------------------------------------------------------------------------------- observer


def test_printed_l1_l2_are_butterworth_at_258_87_rad_s():
    fit = printed_gain_fit(P)
    assert fit["w_l1"] == pytest.approx(258.87, rel=1e-4)
    assert fit["w_l2"] == pytest.approx(258.87, rel=1e-4)
    assert fit["w_l3"] == pytest.approx(254.3, rel=1e-3)  # l3: 5 % below the pattern
    L = observer_gain(P, EPS, BUTTERWORTH5)
    assert L[0] == pytest.approx(PRINTED_L[0], rel=1e-4)
    assert L[1] == pytest.approx(PRINTED_L[1], rel=1e-4)


def test_a_minus_lc_poles_are_the_alpha_roots_over_eps():
    """(3.10): with the chain entries absorbed in alpha_i, the poles of A - L C (phi left out)
    are the roots of s^5 + alpha_1 s^4 + ... divided by eps."""
    L = np.array(observer_gain(P, EPS, BUTTERWORTH5))
    A = np.zeros((5, 5))
    A[0, 1], A[1, 2], A[2, 3], A[3, 4] = 1.0, P.Ap / P.m, P.h3 * math.sqrt(P.Ps), 1.0
    A[:, 0] -= L
    # balance before eig: the entries span 1e-3 .. 1e13
    got = np.sort_complex(np.linalg.eigvals(scipy.linalg.matrix_balance(A)[0]))
    want = np.sort_complex(np.roots(np.r_[1.0, BUTTERWORTH5]) / EPS)
    assert np.allclose(got, want, rtol=1e-6)


@pytest.mark.parametrize("dt", [1e-3, 2e-4])
def test_exact_discretisation_is_stable_where_rk4_is_not(dt):
    """The linear part has the oil column at ~5864 rad/s: 5.9 rad per 1 ms sample, beyond RK4's
    2.8. The exponential is stable at any period, with spectral radius exp(max Re * dt)."""
    ob = HighGainObserver(P, dt, EPS)
    ev = np.linalg.eigvals(ob.error_matrix())
    assert np.max(np.abs(ev)) * 1e-3 > 2.8  # an explicit integrator would diverge at 1 kHz
    assert ob.spectral_radius() == pytest.approx(math.exp(ev.real.max() * dt), rel=1e-9)
    assert ob.spectral_radius() < 1.0


@pytest.mark.parametrize("dt", [1e-3, 2e-4])
@pytest.mark.parametrize("f_hz", [20.0, 100.0])
def test_sine_response_is_the_exact_answer_for_a_piecewise_linear_position(dt, f_hz):
    """Driven by samples of y = A sin(w t) with u = 0, the observer is the linear filter
    H(s) = (sI - (F - L C))^-1 L (psi3 is cubic in this micrometre signal) acting on the
    piecewise-linear interpolant of the samples (first-order hold). That interpolant's spectrum
    is the sine's lines at w + m ws weighted by sinc^2((w + m ws) T / 2), so each estimate's
    steady-state complex gain at the samples is sum_m H(j(w + m ws)) sinc^2(...): the exact
    discretisation must reproduce it to rounding. It tends to H(j w) as w T -> 0."""
    A, w = 1e-6, 2 * math.pi * f_hz
    ob = HighGainObserver(P, dt, EPS)
    Ao, L = ob.error_matrix(), np.asarray(ob.L)
    ws = 2 * math.pi / dt
    want = np.zeros(5, complex)
    for m in range(-200, 201):
        W = w + m * ws
        want += np.linalg.solve(1j * W * np.eye(5) - Ao, L) * np.sinc(W * dt / (2 * math.pi)) ** 2
    n_settle = round(1.0 / dt)  # slowest error pole 17.2 1/s: exp(-17.2) after 1 s
    rows = []
    for k in range(n_settle + round(0.5 / dt)):
        xh = ob.update(A * math.sin(w * k * dt), 0.0)
        if k >= n_settle:
            rows.append((k * dt, *xh))
    t, X = np.array(rows)[:, 0], np.array(rows)[:, 1:]
    coef = np.linalg.lstsq(np.c_[np.sin(w * t), np.cos(w * t)], X, rcond=None)[0]
    got = (coef[0] + 1j * coef[1]) / A  # a sin + b cos = Im((a + j b) e^{j w t})
    assert np.all(np.abs(got - want) < 1e-7 * np.abs(want)), np.abs(got - want) / np.abs(want)
    if dt == 2e-4 and f_hz == 20.0:  # w T = 0.025: within (w T)^2 / 12 of the continuous H
        H = np.linalg.solve(1j * w * np.eye(5) - Ao, L)
        assert np.all(np.abs(got - H) < 1e-4 * np.abs(H))


def test_observer_tracks_all_five_states_of_the_nominal_plant():
    """C3-1's claim on the noise-free nominal plant under PI+FF, 0.015 sin(2 pi t): each state's
    RMS estimation error below 1 % of its peak (Fig. 3.3 shows estimate and state as one line;
    1 % is about a line width on its axes)."""
    dt = 1e-3
    plant, ctl = Plant(P), PIFF(PIFFGains(ki=20.0), ControlContext(dt, LIMIT, P))
    ob = HighGainObserver(P, dt, EPS)
    ref, x, u_prev = Sine(0.015, 1.0), plant.initial_state(0.0), 0.0
    err, xs = [], []
    for k in range(2000):
        t = k * dt
        y = adc(x[0])
        xh = ob.update(y, u_prev)
        if t >= 0.5:  # after the start-up transient (slowest pole 17 1/s)
            err.append(np.subtract(x, xh))
            xs.append(x)
        u = ctl.step(t, Measurement(y, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0), ref.sample(t)).current_ma
        u_prev = min(max(u, -LIMIT), LIMIT)
        x = plant.advance(x, u_prev, t, dt, 4)
    rms = np.sqrt(np.mean(np.square(err), axis=0))
    peak = np.max(np.abs(xs), axis=0)
    assert np.all(rms < 0.01 * peak), (rms / peak).tolist()


def test_observer_reset_and_first_sample():
    ob = HighGainObserver(P, 1e-3, EPS)
    assert ob.update(0.004, 0.0) == (0.004, 0.0, 0.0, 0.0, 0.0)  # starts at rest at y
    ob.update(0.004, 5.0)
    ob.reset()
    assert ob.update(-0.002, 0.0) == (-0.002, 0.0, 0.0, 0.0, 0.0)


# -------------------------------------------------------------------------------- closed loop


def _pass(**gains):
    return PassivityHGO(PassivityHGOGains(**gains), ControlContext(1e-3, LIMIT, P))


def _piff():
    return PIFF(PIFFGains(kp=1500.0, ki=20.0, kff=100.0), ControlContext(1e-3, LIMIT, P))


def test_passivity_hgo_tracks_the_1hz_sine_within_40_percent_of_pi_ff():
    """C3-3's claim (error < 40 % of PI+FF's, similar current) on the nominal plant at the
    dissertation's 1 kHz, both controllers in the same loop; after the first 0.2 s, since the
    reference starts at 94 mm/s with the piston at rest. Absolute bound: Fig. 3.2(b)'s +-2 mm."""
    ref = Sine(0.015, 1.0)
    t, e, u, xs, internals = closed_loop(_pass(), ref, 2.0)
    _, e_pi, u_pi, _, _ = closed_loop(_piff(), ref, 2.0)
    m = t >= 0.2
    assert np.max(np.abs(e[m])) < 0.4 * np.max(np.abs(e_pi[m]))
    assert np.sqrt(np.mean(e[m] ** 2)) < 0.4 * np.sqrt(np.mean(e_pi[m] ** 2))
    assert np.max(np.abs(e)) < 2e-3
    assert np.max(np.abs(u)) < LIMIT  # never saturates, as in Fig. 3.2(c)
    assert PassivityHGO.internal_names[:5] == ("x1_hat", "x2_hat", "x3_hat", "x4_hat", "x5_hat")
    assert np.all(np.isfinite(internals))
    # x3_hat, the estimate the law leans on most (h1, h2 terms): within 1 % of the peak pressure
    x3_err = internals[m, 2] - xs[m, 2]
    assert np.sqrt(np.mean(x3_err**2)) < 0.01 * np.max(np.abs(xs[:, 2]))


def _step_figures(e: np.ndarray, t: np.ndarray, height: float) -> tuple[float, float]:
    x1 = e + height
    overshoot = float(np.max(x1) - height)
    outside = np.nonzero(np.abs(e) > 0.02 * height)[0]
    return overshoot, float(t[outside[-1] + 1]) if outside.size else 0.0


def test_passivity_hgo_step_settles_faster_than_pi_ff_with_a_small_overshoot():
    """C3-2 (Figs. 3.4-3.5): a 5 mm step. 'Improved transient, small overshoot': 2 % settling
    faster than PI+FF's, overshoot below 10 % (Fig. 3.5's overshoot is small on a 6 mm axis)."""
    ref = Step(final_m=0.005, t_step_s=0.0)
    t, e, u, _, _ = closed_loop(_pass(), ref, 1.0)
    _, e_pi, _, _, _ = closed_loop(_piff(), ref, 1.0)
    os_p, ts_p = _step_figures(e, t, 0.005)
    _, ts_pi = _step_figures(e_pi, t, 0.005)
    assert 0.0 < os_p < 0.1 * 0.005
    assert ts_p < ts_pi


def test_backstepping_as_printed_is_not_realisable_and_without_g3_e3_it_is_the_passivity_law():
    """(3.30)/(3.31) in SI units: the skew-symmetric pair -g3 e3 / +g3 e4 couples e3 [Pa] and
    e4 [m] at |g3| ~ 3.3e13 rad/s, which no sampled loop can realise; the sampled-loop check
    says so. With that one term weighted out, the other couplings (g1 = 1, g2 = 1e-3, g4 = 1
    1/s) are negligible beside k_i >= 50 and the loop tracks like the passivity law."""
    ctx = ControlContext(1e-3, LIMIT, P)
    sampled = {c.name: c for c in BacksteppingHGO.checks(BacksteppingHGOGains(), ctx, 0.0, 0.0)}
    loop = next(c for n, c in sampled.items() if n.startswith("sampled closed loop"))
    assert not loop.holds and not loop.necessary
    ref = Sine(0.015, 1.0)
    gains = BacksteppingHGOGains(coupling_weights=[1.0, 1.0, 0.0, 1.0])
    t, e, _, _, _ = closed_loop(BacksteppingHGO(gains, ctx), ref, 2.0)
    _, e_pi, _, _, _ = closed_loop(_piff(), ref, 2.0)
    m = t >= 0.2
    assert np.max(np.abs(e[m])) < 0.4 * np.max(np.abs(e_pi[m]))


def test_controller_is_rate_independent_in_its_configuration():
    """Nothing assumes 1 kHz: at 5 kHz the observer and the derivative filters are rebuilt for
    the period and the first cycle is the same at rest."""
    for dt in (1e-3, 2e-4):
        c = PassivityHGO(PassivityHGOGains(), ControlContext(dt, LIMIT, P))
        assert c.observer.dt_s == dt
        cmd = c.step(
            0.0, Measurement(0.0, 0.0, 0.0, 0.0, math.nan, math.nan, 0.0), Sine(0, 1).sample(0)
        )
        assert cmd.current_ma == 0.0 and len(cmd.internals) == len(c.internal_names)


# ------------------------------------------------------------------------------------- checks


@pytest.mark.parametrize(
    "cls,gains", [(PassivityHGO, PassivityHGOGains), (BacksteppingHGO, BacksteppingHGOGains)]
)
def test_checks_accept_the_printed_gains(cls, gains):
    checks = cls.checks(gains(), ControlContext(1e-3, LIMIT, P), 0.0, 0.0)
    names = [c.name for c in checks]
    assert any(n.startswith("Lemma 3.1") for n in names)
    assert any(n.startswith("Theorem 3.1 (3.11)") for n in names)
    assert any(n.startswith("Theorem 3.3 (3.41)") for n in names)
    assert all(c.holds for c in checks if c.necessary), [c for c in checks if not c.holds]


def test_checks_reject_violating_gains():
    ctx = ControlContext(1e-3, LIMIT, P)

    def failed(**g):
        return [
            c.name
            for c in PassivityHGO.checks(PassivityHGOGains(**g), ctx, 0.0, 0.0)
            if c.necessary and not c.holds
        ]

    assert failed(k4=-50.0) == ["Lemma 3.1: gamma < 1/(2 lambda_max(Pe))"]  # A_e not Hurwitz
    # s^5 + s^4 + s^3 + s^2 + s + 1 = (s + 1)(s^4 + s^2 + 1): roots on the imaginary axis
    assert failed(alpha=[1.0, 1.0, 1.0, 1.0, 1.0]) == ["(3.10): A_eta Hurwitz"]


def test_the_sufficient_conditions_are_reported_with_their_numbers():
    """(3.11) and (3.41) are sufficient-only and, evaluated honestly, fail for the printed
    design: informational, with the numbers in the detail."""
    checks = {
        c.name: c
        for c in PassivityHGO.checks(PassivityHGOGains(), ControlContext(1e-3, LIMIT, P), 0.0, 0.0)
    }
    thm31 = next(c for n, c in checks.items() if n.startswith("Theorem 3.1"))
    assert not thm31.necessary and not thm31.holds and "lambda_max(P_eta) =" in thm31.detail
    loop = next(c for n, c in checks.items() if n.startswith("sampled closed loop"))
    assert loop.holds  # the printed design at 1 kHz, linearised at rest

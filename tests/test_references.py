"""Tests for ehs_bench.references: analytic derivatives, known values, config loading."""

from __future__ import annotations

import functools
import math
import sys

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from numpy.polynomial import Polynomial
from pydantic import TypeAdapter, ValidationError

from ehs_bench.references import (
    NearRectangular,
    NearRectangularConfig,
    ReferenceConfig,
    RefSample,
    Sine,
    SineConfig,
    Step,
    StepConfig,
    build_reference,
)

EPS = sys.float_info.epsilon
ADAPTER = TypeAdapter(ReferenceConfig)

# The septic smoothstep, written from its coefficients only; its derivatives and their maxima
# are taken with numpy's polynomial algebra, independently of the hand-expanded Horner forms in
# the module under test.
S7 = Polynomial([0, 0, 0, 0, 35, -84, 70, -20])
TAU = np.linspace(0.0, 1.0, 200_001)  # includes 0, 1/2 and 1 exactly


@functools.cache
def _s7_max_abs(n: int) -> float:
    """max over [0, 1] of |s^(n)|, on a dense grid that contains the extremal points."""
    return float(np.max(np.abs(S7.deriv(n)(TAU)))) if n else 1.0


# --------------------------------------------------------------------------------------------
# Finite-difference check of the analytic derivatives
#
# For f in C^3 on [t-h, t+h], the central difference (f(t+h) - f(t-h)) / 2h differs from f'(t)
# by h^2/12 (f'''(xi1) + f'''(xi2)), i.e. at most h^2/6 * max|f'''| (Lagrange remainder).
# Comparing component n (v, a, j) with the central difference of component n-1 therefore needs
# the bound M_{n+2} = max |x^(n+2)|. Rounding adds at most ~C eps (M_{n-1} + |t| M_n) / h: each
# evaluation of f is off by a few ulps of its size, plus the ulp of t times the slope. h is
# chosen to balance the two terms, and the resulting tolerance is asserted to be a tiny
# fraction of M_n so the check keeps its teeth.

ROUND_C = 16.0


def _fd_check(ref, t: float, m: list[float], breaks: list[float], h_max: float = math.inf) -> None:
    """Compare v, a, j of ``ref`` at t with central differences of x, v, a."""
    here = ref.sample(t)
    for n in (1, 2, 3):
        noise = ROUND_C * EPS * (m[n - 1] + abs(t) * m[n])
        h = min(h_max, (3.0 * noise / m[n + 2]) ** (1 / 3) if m[n + 2] > 0 else h_max)
        if any(abs(t - b) <= 2.0 * h for b in breaks):
            continue  # the window straddles a point where x^(n+2) is not bounded
        tp, tm = t + h, t - h
        lo, hi = ref.sample(tm), ref.sample(tp)
        fd = (_comp(hi, n - 1) - _comp(lo, n - 1)) / (tp - tm)
        tol = h * h / 6.0 * m[n + 2] + noise / h
        if m[n] > 0:
            assert tol <= 1e-6 * m[n], "tolerance would be too loose to test anything"
        assert abs(_comp(here, n) - fd) <= tol, (n, t, _comp(here, n), fd, tol)


def _comp(s: RefSample, n: int) -> float:
    return (s.x, s.v, s.a, s.j)[n]


@settings(max_examples=400, deadline=None)
@given(
    amp=st.floats(1e-4, 0.1),
    freq=st.floats(0.05, 50.0),
    offset=st.floats(-0.2, 0.2),
    phase=st.floats(-math.pi, math.pi),
    t=st.floats(0.0, 20.0),
)
def test_sine_derivatives_match_finite_differences(amp, freq, offset, phase, t):
    w = 2 * math.pi * freq
    m = [abs(offset) + amp] + [amp * w**n for n in range(1, 6)]
    _fd_check(Sine(amp, freq, offset, phase), t, m, breaks=[])


@st.composite
def _ramps(draw):
    initial = draw(st.floats(-0.2, 0.2))
    final = draw(st.floats(-0.2, 0.2))
    rate = draw(st.floats(1e-3, 1.0))
    t_step = draw(st.floats(0.0, 5.0))
    u = draw(st.floats(-0.3, 1.3))  # position along the ramp, with some margin either side
    return initial, final, rate, t_step, u


@settings(max_examples=400, deadline=None)
@given(_ramps())
def test_step_derivatives_match_finite_differences(ramp):
    initial, final, rate, t_step, u = ramp
    duration = abs(final - initial) / rate
    assume(duration > 1e-3)
    t = max(0.0, t_step + u * duration)
    ref = Step(final, t_step, initial, rate)
    # x is piecewise linear: x''' and higher vanish away from the corners, so only rounding
    # remains; h just has to be small enough to fit between the corners.
    m = [max(abs(initial), abs(final)), rate, 0.0, 0.0, 0.0, 0.0]
    _fd_check(ref, t, m, breaks=[t_step, t_step + duration], h_max=duration / 100)


@settings(max_examples=100, deadline=None)
@given(final=st.floats(-0.2, 0.2), t_step=st.floats(0.0, 5.0), t=st.floats(0.0, 10.0))
def test_step_without_rate_limit_has_zero_derivatives(final, t_step, t):
    s = Step(final, t_step).sample(t)
    assert (s.v, s.a, s.j) == (0.0, 0.0, 0.0)
    assert s.x == (final if t >= t_step else 0.0)


@st.composite
def _near_rects(draw):
    amp = draw(st.floats(1e-4, 0.05)) * draw(st.sampled_from([1.0, -1.0]))
    period = draw(st.floats(0.2, 20.0))
    frac = draw(st.floats(0.01, 1.0))
    offset = draw(st.floats(-0.1, 0.1))
    t = draw(st.floats(0.0, 10.0)) * period
    return amp, period, frac * period / 2, offset, t


@settings(max_examples=600, deadline=None)
@given(_near_rects())
def test_near_rectangular_derivatives_match_finite_differences(params):
    amp, period, trans, offset, t = params
    ref = NearRectangular(amp, period, trans, offset)
    # A full transition moves 2|A|, so |x^(n)| <= 2|A| max|s^(n)| / T^n.
    m = [abs(offset) + abs(amp)] + [2 * abs(amp) * _s7_max_abs(n) / trans**n for n in range(1, 6)]
    n_half = int(t / (period / 2)) + 2
    breaks = [k * period / 2 + d for k in range(n_half + 1) for d in (0.0, trans)]
    _fd_check(ref, t, m, breaks)


# --------------------------------------------------------------------------------------------
# Sine


def test_sine_known_points():
    amp, freq, offset = 0.01, 2.0, 0.1
    w = 2 * math.pi * freq
    ref = Sine(amp, freq, offset)
    s0 = ref.sample(0.0)  # sin 0 = 0, cos 0 = 1
    assert s0.x == offset
    assert s0.v == pytest.approx(amp * w, rel=1e-15)
    assert s0.a == 0.0
    assert s0.j == pytest.approx(-amp * w**3, rel=1e-15)
    sq = ref.sample(1 / (4 * freq))  # quarter period: sin = 1, cos = 0
    assert sq.x == pytest.approx(offset + amp, abs=1e-15)
    assert sq.v == pytest.approx(0.0, abs=1e-15 * amp * w)
    assert sq.a == pytest.approx(-amp * w**2, rel=1e-15)
    assert sq.j == pytest.approx(0.0, abs=1e-15 * amp * w**3)
    # phase pi/2 turns it into a cosine: starts at the top
    assert Sine(amp, freq, offset, math.pi / 2).sample(0.0).x == pytest.approx(offset + amp)


# --------------------------------------------------------------------------------------------
# Step


@pytest.mark.parametrize("initial, final", [(-0.01, 0.05), (0.05, -0.01)])
def test_step_rate_limited_ramp(initial, final):
    rate, t_step = 0.02, 1.0
    t_end = t_step + abs(final - initial) / rate  # 0.06 m at 0.02 m/s: 3 s, so t_end = 4 s
    assert t_end == pytest.approx(4.0)
    ref = Step(final, t_step, initial, rate)
    sign = 1.0 if final > initial else -1.0
    assert ref.sample(0.0) == RefSample(initial, 0.0, 0.0, 0.0)
    assert ref.sample(math.nextafter(t_step, 0.0)) == RefSample(initial, 0.0, 0.0, 0.0)
    for t in np.linspace(t_step, t_end, 301)[:-1]:
        s = ref.sample(float(t))
        assert s.v == sign * rate
        assert (s.a, s.j) == (0.0, 0.0)  # impulses at the corners are reported as 0
        assert s.x == pytest.approx(initial + sign * rate * (t - t_step), abs=1e-15)
        assert min(initial, final) <= s.x <= max(initial, final)
    assert ref.sample(2.5).x == pytest.approx(initial + sign * 0.03)  # half way: 1.5 s in
    assert ref.sample(t_end) == RefSample(final, 0.0, 0.0, 0.0)  # exactly final, at rest
    assert ref.sample(t_end + 100.0) == RefSample(final, 0.0, 0.0, 0.0)
    just_before = ref.sample(math.nextafter(t_end, 0.0))
    assert just_before.x == pytest.approx(final, abs=1e-14)
    assert just_before.v == sign * rate


def test_step_without_rate_limit_jumps_at_t_step():
    ref = Step(0.03, t_step_s=2.0, initial_m=-0.01)
    assert ref.sample(math.nextafter(2.0, 0.0)).x == -0.01
    assert ref.sample(2.0) == RefSample(0.03, 0.0, 0.0, 0.0)  # right-continuous


def test_step_with_zero_distance_rests():
    ref = Step(0.02, 1.0, 0.02, rate_limit_mps=0.1)
    for t in (0.0, 1.0, 1.5):
        assert ref.sample(t) == RefSample(0.02, 0.0, 0.0, 0.0)


# --------------------------------------------------------------------------------------------
# NearRectangular

A, P, T, OFF = 0.01, 8.0, 0.5, 0.002  # chapter 5 case 4 scale: +-10 mm over 8 s


def test_septic_smoothstep_bounds():
    # End conditions that make the transitions join plateaus smoothly.
    assert S7(0.0) == 0.0 and S7(1.0) == 1.0
    for n in (1, 2, 3):
        assert S7.deriv(n)(0.0) == 0.0 and S7.deriv(n)(1.0) == 0.0
    # Analytic: with u = tau(1 - tau), s''' = 840 u (1 - 5u); on u in [0, 1/4] its extremes are
    # +42 at u = 1/10 and -52.5 at u = 1/4 (tau = 1/2). The brief's 7.5 is max |s''|
    # = 420 u^2 (1 - 2 tau) at u = 1/5, i.e. 16.8 / sqrt(5) = 7.513.
    assert _s7_max_abs(3) == pytest.approx(52.5, rel=1e-12)
    assert S7.deriv(3)(0.5) == pytest.approx(-52.5, rel=1e-15)
    assert _s7_max_abs(2) == pytest.approx(16.8 / math.sqrt(5), rel=1e-8)
    assert _s7_max_abs(1) == pytest.approx(140 / 64, rel=1e-12)  # s' = 140 u^3, u <= 1/4


def test_near_rectangular_start_and_levels():
    ref = NearRectangular(A, P, T, OFF)
    assert ref.sample(0.0) == RefSample(OFF, 0.0, 0.0, 0.0)
    assert ref.sample(-1.0) == RefSample(OFF, 0.0, 0.0, 0.0)
    s = ref.sample(1e-9)  # just after start, still essentially at rest
    assert s.x == pytest.approx(OFF, abs=1e-15) and abs(s.v) < 1e-20 and abs(s.a) < 1e-12
    # s(1/2) = 1/2 by the symmetry s(1 - tau) = 1 - s(tau): the first move is half done
    assert ref.sample(T / 2).x == pytest.approx(OFF + A / 2, abs=1e-15)
    assert ref.sample(T / 2).v == pytest.approx(A / T * 140 / 64, rel=1e-12)
    for t, level in [
        (T, OFF + A),  # end of the first transition
        (P / 4, OFF + A),  # holds
        (P / 2, OFF + A),  # still there when the next transition starts
        (P / 2 + T, OFF - A),
        (3 * P / 4, OFF - A),
        (P + T, OFF + A),
        (1.5 * P + T, OFF - A),
        (10 * P + T, OFF + A),
    ]:
        s = ref.sample(t)
        assert s.x == pytest.approx(level, abs=1e-15), t
        assert (s.v, s.a, s.j) == pytest.approx((0.0, 0.0, 0.0), abs=1e-15), t


def test_near_rectangular_negative_amplitude_moves_down_first():
    ref = NearRectangular(-A, P, T)
    assert ref.sample(T).x == pytest.approx(-A, abs=1e-15)
    assert ref.sample(P / 2 + T).x == pytest.approx(A, abs=1e-15)


def test_near_rectangular_peak_jerk():
    ref = NearRectangular(A, P, T, OFF)
    # Two periods on a grid of step T / 4096 = 2**-13 s, which holds every transition midpoint
    # (where |s'''| peaks) exactly.
    dt = T / 4096
    ts = np.arange(0, round(2 * P / dt) + 1) * dt
    jerks = np.array([ref.sample(float(t)).j for t in ts])
    first = np.array([ref.sample(float(t)).j for t in ts if t <= T])
    full_bound = 52.5 * (2 * A) / T**3  # the +A <-> -A transitions move 2A
    assert np.max(np.abs(jerks)) == pytest.approx(full_bound, rel=1e-12)
    assert np.max(np.abs(first)) == pytest.approx(52.5 * A / T**3, rel=1e-12)  # moves A
    assert ref.sample(P / 2 + T / 2).j == pytest.approx(full_bound, rel=1e-12)  # -2A * -52.5


@pytest.mark.parametrize("trans", [T, P / 2])  # P/2: transitions back to back, no plateau
def test_near_rectangular_continuity_at_transition_ends(trans):
    ref = NearRectangular(A, P, trans, OFF)
    # Component n changes by at most 2 delta max|x^(n+1)| over [b - delta, b + delta] if it is
    # continuous at b; a jump would be of order max|x^(n)|, far larger.
    m = [2 * A * _s7_max_abs(n) / trans**n for n in range(5)]
    delta = 1e-9 * trans
    for b in [0.0, trans, P / 2, P / 2 + trans, P, P + trans, 5 * P / 2 + trans]:
        lo, hi, at = ref.sample(b - delta), ref.sample(b + delta), ref.sample(b)
        for n in range(4):
            allowed = 2 * delta * m[n + 1] * (1 + 1e-6) + 64 * EPS * (abs(OFF) + A) / trans**n
            assert abs(_comp(hi, n) - _comp(lo, n)) <= allowed, (b, n)
            assert allowed < 1e-6 * m[max(n, 1)]
        assert (at.v, at.a, at.j) == pytest.approx((0.0, 0.0, 0.0), abs=1e-12)


# --------------------------------------------------------------------------------------------
# Validation and config


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: Sine(0.01, 0.0), "frequency_hz"),
        (lambda: Sine(0.01, -1.0), "frequency_hz"),
        (lambda: Sine(-0.01, 1.0), "amplitude_m"),
        (lambda: Sine(0.01, 1.0, offset_m=math.nan), "offset_m"),
        (lambda: Sine(0.01, 1.0, phase_rad=math.inf), "phase_rad"),
        (lambda: Step(math.nan), "final_m"),
        (lambda: Step(0.1, t_step_s=-1.0), "t_step_s"),
        (lambda: Step(0.1, rate_limit_mps=0.0), "rate_limit_mps"),
        (lambda: Step(0.1, rate_limit_mps=-0.1), "rate_limit_mps"),
        (lambda: Step(0.1, initial_m="0"), "initial_m"),
        (lambda: NearRectangular(0.01, 0.0, 0.1), "period_s"),
        (lambda: NearRectangular(0.01, 8.0, 0.0), "transition_s"),
        (lambda: NearRectangular(0.01, 8.0, 4.0 + 1e-9), "transition_s"),
        (lambda: NearRectangular(math.inf, 8.0, 0.5), "amplitude_m"),
    ],
)
def test_invalid_parameters_name_the_field(make, field):
    with pytest.raises(ValueError, match=field):
        make()


def test_transition_of_half_period_is_allowed():
    NearRectangular(0.01, 8.0, 4.0)


@pytest.mark.parametrize(
    "data, expected",
    [
        (
            {"kind": "sine", "amplitude_m": 0.01, "frequency_hz": 1},
            Sine(0.01, 1.0),
        ),
        (
            {
                "kind": "sine",
                "amplitude_m": 0.01,
                "frequency_hz": 0.5,
                "offset_m": 0.1,
                "phase_rad": 1.0,
            },
            Sine(0.01, 0.5, 0.1, 1.0),
        ),
        ({"kind": "step", "final_m": 0.02}, Step(0.02)),
        (
            {
                "kind": "step",
                "final_m": 0.02,
                "t_step_s": 1.0,
                "initial_m": -0.01,
                "rate_limit_mps": 0.05,
            },
            Step(0.02, 1.0, -0.01, 0.05),
        ),
        (
            {"kind": "near_rectangular", "amplitude_m": 0.01, "period_s": 8, "transition_s": 0.5},
            NearRectangular(0.01, 8.0, 0.5),
        ),
        (
            {
                "kind": "near_rectangular",
                "amplitude_m": 0.01,
                "period_s": 8.0,
                "transition_s": 0.5,
                "offset_m": 0.05,
            },
            NearRectangular(0.01, 8.0, 0.5, 0.05),
        ),
    ],
)
def test_build_reference_from_dict(data, expected):
    ref = build_reference(ADAPTER.validate_python(data))
    assert type(ref) is type(expected)
    assert ref == expected
    s = ref.sample(0.3)
    assert all(type(c) is float for c in (s.x, s.v, s.a, s.j))  # plain floats, even from ints


@pytest.mark.parametrize(
    "data",
    [
        {"kind": "sine", "amplitude_m": 0.01, "frequency_hz": 1.0, "amplitude": 0.01},  # unknown
        {"kind": "square", "amplitude_m": 0.01, "period_s": 8.0},  # unknown kind
        {"amplitude_m": 0.01, "frequency_hz": 1.0},  # no kind
        {"kind": "step", "final_m": 0.02, "amplitude_m": 0.01},  # key of another kind
        {"kind": "sine", "amplitude_m": 0.01, "frequency_hz": 0.0},
        {"kind": "sine", "amplitude_m": -0.01, "frequency_hz": 1.0},
        {"kind": "sine", "amplitude_m": 0.01, "frequency_hz": math.inf},
        {"kind": "sine", "amplitude_m": "0.01", "frequency_hz": 1.0},  # strict: no str -> float
        {"kind": "step", "final_m": 0.02, "rate_limit_mps": 0.0},
        {"kind": "step", "final_m": 0.02, "t_step_s": -1.0},
        {"kind": "step", "final_m": math.nan},
        {"kind": "near_rectangular", "amplitude_m": 0.01, "period_s": 8.0, "transition_s": 0.0},
        {"kind": "near_rectangular", "amplitude_m": 0.01, "period_s": 0.0, "transition_s": 0.5},
        {"kind": "near_rectangular", "amplitude_m": 0.01, "period_s": 8.0, "transition_s": 4.5},
    ],
)
def test_bad_config_raises_validation_error(data):
    with pytest.raises(ValidationError):
        ADAPTER.validate_python(data)


@pytest.mark.parametrize("model", [SineConfig, StepConfig, NearRectangularConfig])
def test_every_config_field_is_described(model):
    for name, info in model.model_fields.items():
        assert info.description, f"{model.__name__}.{name} has no description"


@settings(max_examples=500, deadline=None)
@given(_ramps())
def test_step_ramp_never_passes_final(ramp):
    initial, final, rate, t_step, _ = ramp
    ref = Step(final, t_step, initial, rate)
    t_end = t_step + abs(final - initial) / rate
    for t in (math.nextafter(t_end, 0.0), math.nextafter(math.nextafter(t_end, 0.0), 0.0)):
        assert min(initial, final) <= ref.sample(t).x <= max(initial, final)


# -- bandwidth and the rate rule (issue 9, item 16) -------------------------------------------
def _rise_10_90(x: np.ndarray, t: np.ndarray) -> float:
    """The 10-90 % rise time of a monotone move from x[0] to x[-1], by interpolation."""
    lo, hi = x[0] + 0.1 * (x[-1] - x[0]), x[0] + 0.9 * (x[-1] - x[0])
    return float(np.interp(hi, x, t) - np.interp(lo, x, t))


def test_bandwidth_of_each_reference_kind():
    from ehs_bench.references import RISE_TIME_BANDWIDTH

    adapter = TypeAdapter(ReferenceConfig)
    sine = adapter.validate_python({"kind": "sine", "amplitude_m": 0.01, "frequency_hz": 3.0})
    assert sine.bandwidth()[0] == 3.0
    assert adapter.validate_python({"kind": "step", "final_m": 0.005}).bandwidth() is None
    # the ramp's and the smooth transition's corners from their 10-90 % rise, measured here
    t = np.linspace(0.0, 1.0, 20001)
    ramp_cfg = {"kind": "step", "final_m": 0.005, "t_step_s": 0.2, "rate_limit_mps": 0.01}
    ramp = adapter.validate_python(ramp_cfg)
    x = np.array([build_reference(ramp).sample(ti).x for ti in t])
    assert ramp.bandwidth()[0] == pytest.approx(RISE_TIME_BANDWIDTH / _rise_10_90(x, t), rel=1e-4)
    rect_cfg = {"kind": "near_rectangular", "amplitude_m": 0.01, "period_s": 4.0}
    rect = adapter.validate_python(rect_cfg | {"transition_s": 0.5})
    t = np.linspace(0.0, 0.5, 20001)
    x = np.array([build_reference(rect).sample(ti).x for ti in t])
    assert rect.bandwidth()[0] == pytest.approx(RISE_TIME_BANDWIDTH / _rise_10_90(x, t), rel=1e-4)


def test_rate_rule_refuses_at_nyquist_and_warns_below_twenty_samples():
    from ehs_bench.references import rate_problem

    sine = SineConfig(kind="sine", amplitude_m=0.01, frequency_hz=1.0)
    # at 2 Hz a 1 Hz sine from phase 0 is sampled as zeros: sin(pi k) = 0
    assert all(abs(Sine(0.01, 1.0).sample(k / 2.0).x) < 1e-15 for k in range(10))
    assert rate_problem(sine, 1.0)[0] == "refuse"
    assert rate_problem(sine, 2.0)[0] == "refuse"
    kind, why = rate_problem(sine, 10.0)
    assert kind == "warn" and "18 deg" in why  # ZOH: 180 f / rate
    assert rate_problem(sine, 20.0) is None
    assert rate_problem(StepConfig(kind="step", final_m=0.01), 0.5) is None  # a step: no rule

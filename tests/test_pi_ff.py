"""PI with velocity feedforward (4.36) against hand-computed answers."""

from __future__ import annotations

import pytest

from ehs_bench.controllers import ControlContext, Measurement, build
from ehs_bench.controllers.pi_ff import PIFFGains
from ehs_bench.references import RefSample

DT = 1e-3


def meas(x: float) -> Measurement:
    return Measurement(x, 0.0, 0.0, 0.0, float("nan"), float("nan"), 0.0)


def ctl(limit: float = 20.0, **gains):
    return build("pi_ff", PIFFGains(**gains), ControlContext(DT, limit))


def test_constant_error_gives_proportional_plus_linear_integral():
    c = ctl(kp=1500.0, ki=200.0, kff=100.0)
    e0 = 1e-3
    for k in range(1, 101):
        cmd = c.step((k - 1) * DT, meas(0.0), RefSample(e0, 0.0, 0.0, 0.0))
        # integral of a constant e0 over k samples (backward rectangle) is e0 k dt
        assert cmd.current_ma == pytest.approx(1500 * e0 + 200 * e0 * k * DT, rel=1e-12)
    assert dict(zip(c.internal_names, cmd.internals, strict=True))["e"] == e0


def test_feedforward_alone_when_on_track():
    c = ctl(kff=100.0)
    cmd = c.step(0.0, meas(0.005), RefSample(0.005, 0.05, 0.0, 0.0))
    assert cmd.current_ma == pytest.approx(100.0 * 0.05)


def test_error_sign_is_reference_minus_position():
    c = ctl(ki=0.0, kff=0.0)
    assert c.step(0.0, meas(0.002), RefSample(0.0, 0.0, 0.0, 0.0)).current_ma == pytest.approx(-3.0)


def test_anti_windup_holds_the_integral_while_saturated_outward():
    limit = 10.0
    held, free = ctl(limit, anti_windup=True), ctl(limit, anti_windup=False)
    big = RefSample(0.02, 0.0, 0.0, 0.0)  # kp*e = 30 mA > limit
    for k in range(500):
        held.step(k * DT, meas(0.0), big)
        free.step(k * DT, meas(0.0), big)
    assert held.integral == 0.0  # saturated from the first sample: never integrated
    assert free.integral == pytest.approx(0.02 * 500 * DT)
    # error reverses: the held controller leaves saturation at once, the wound-up one does not
    back = RefSample(-0.001, 0.0, 0.0, 0.0)
    assert held.step(0.5, meas(0.0), back).current_ma < 0
    assert free.step(0.5, meas(0.0), back).current_ma > 0


def test_reset_clears_state():
    c = ctl()
    c.step(0.0, meas(0.0), RefSample(0.01, 0.0, 0.0, 0.0))
    c.reset()
    assert c.integral == 0.0

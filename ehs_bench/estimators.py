"""Signal blocks the controllers share: pure, explicit state, stepped once per cycle."""

from __future__ import annotations

import math


def tustin_coefficients(dt_s: float, cutoff_hz: float) -> tuple[float, float]:
    """(a, b) of the filtered Tustin derivative y_k = b (x_k - x_{k-1}) - a y_{k-1}, i.e.
    s / (tau s + 1), tau = 1 / (2 pi cutoff_hz), under s = (2/T)(z - 1)/(z + 1):
    a = (T - 2 tau)/(T + 2 tau), b = 2/(T + 2 tau)."""
    if not (dt_s > 0 and cutoff_hz > 0):
        raise ValueError("differentiator needs dt_s > 0 and cutoff_hz > 0")
    tau = 1.0 / (2.0 * math.pi * cutoff_hz)
    return (dt_s - 2.0 * tau) / (dt_s + 2.0 * tau), 2.0 / (dt_s + 2.0 * tau)


class TustinDifferentiator:
    """Velocity from sampled position: s / (tau s + 1) discretised with Tustin's rule.

    y_k = (2 (x_k - x_{k-1}) - (T - 2 tau) y_{k-1}) / (T + 2 tau). The first-order roll-off
    at f_c = 1 / (2 pi tau) keeps the quantisation and noise of the LVDT from being amplified
    without bound; tau = 0 would be the raw Tustin derivative, which rings at Nyquist. The
    estimate lags the true derivative by about tau (plus half a sample).
    """

    def __init__(self, dt_s: float, cutoff_hz: float) -> None:
        self._a, self._b = tustin_coefficients(dt_s, cutoff_hz)
        self.dt_s = dt_s
        self.tau = 1.0 / (2.0 * math.pi * cutoff_hz)
        self.reset()

    def reset(self, x0: float | None = None) -> None:
        self._x: float | None = x0
        self.y = 0.0

    def step(self, x: float) -> float:
        """The derivative estimate after sample x."""
        if self._x is None:  # first sample: no difference yet, start at rest
            self._x = x
            return self.y
        self.y = self._b * (x - self._x) - self._a * self.y
        self._x = x
        return self.y

"""Signal blocks the controllers share: pure, explicit state, stepped once per cycle."""

from __future__ import annotations

import math


class TustinDifferentiator:
    """Velocity from sampled position: s / (tau s + 1) discretised with Tustin's rule.

    y_k = (2 (x_k - x_{k-1}) - (T - 2 tau) y_{k-1}) / (T + 2 tau). The first-order roll-off
    at f_c = 1 / (2 pi tau) keeps the quantisation and noise of the LVDT from being amplified
    without bound; tau = 0 would be the raw Tustin derivative, which rings at Nyquist. The
    estimate lags the true derivative by about tau (plus half a sample).
    """

    def __init__(self, dt_s: float, cutoff_hz: float) -> None:
        if not (dt_s > 0 and cutoff_hz > 0):
            raise ValueError("differentiator needs dt_s > 0 and cutoff_hz > 0")
        self.dt_s = dt_s
        self.tau = 1.0 / (2.0 * math.pi * cutoff_hz)
        self._a = (dt_s - 2.0 * self.tau) / (dt_s + 2.0 * self.tau)
        self._b = 2.0 / (dt_s + 2.0 * self.tau)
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

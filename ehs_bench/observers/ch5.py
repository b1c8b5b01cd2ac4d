"""Chapter 5 disturbance observers for the three-state model (5.5): the high-gain DOB with
auxiliary states (5.10)-(5.11) and the plain DOB (5.8) that differentiates the states.

Both estimate the lumped disturbances of (5.5),

    d2 = x2' - phi2,   phi2 = f2 + g2 x3 = (-k x1 - b x2 + Ap x3) / m            (5.6)
    d3 = x3' - phi3,   phi3 = f3 + g3 u = -h1 x2 - h2 x3 + h3 kv sqrt(Ps - sgn(u) x3) u   (5.6)

with the nominal model, through the first-order filter d_hat_i = d_i / (eps_i s + 1), so
d~_i' = -d~_i / eps_i + d_i' (5.15). In continuous time the two observers are the same
filter; they differ in how the state derivative enters a sampled implementation, which is the
point of the dissertation's comparison (Remark 5.1, cases 5 and 6).

Timing convention (both classes): `step` is called at sample k with the measured states x_k
and the valve current u_{k-1} that was held over [t_{k-1}, t_k] (the previous command after
saturation), and returns d_hat at t_k. The flow term g3 u is averaged over the interval by the
trapezoid rule in x3 (u is held, so only sqrt(Ps - sgn(u) x3) varies). h3 here is per metre of
spool (ehs_bench.core.model.PlantParams), so g3 carries kv (PAPER_NOTES, trap 1).

Pure blocks: explicit state, plain floats and `math`, no clock.
"""

from __future__ import annotations

import math

from ehs_bench.core.model import PlantParams
from ehs_bench.estimators import TustinDifferentiator

__all__ = ["DifferentiatingDOB", "HighGainDOB", "lag_coefficients"]


def lag_coefficients(dt_s: float, eps: float) -> tuple[float, float, float]:
    """(a, 1 - a, c) for the exact discretisation of y' = (r - y) / eps over one period T.

    a = exp(-T/eps). A held input r contributes (1 - a) r; an input that moves linearly from
    r_{k-1} to r_k (first-order hold) contributes (1 - a) r_{k-1} + c (r_k - r_{k-1}) with
    c = 1 - eps (1 - a) / T (the integral of exp(-(T - s)/eps) s / T over the period, / eps).
    """
    if not (dt_s > 0.0 and eps > 0.0):
        raise ValueError(f"need dt_s > 0 and eps > 0, got dt_s={dt_s}, eps={eps}")
    a = math.exp(-dt_s / eps)
    one_minus_a = -math.expm1(-dt_s / eps)  # accurate when T << eps
    c = 1.0 - eps * one_minus_a / dt_s
    return a, one_minus_a, c


def _flow(h3kv: float, Ps: float, x3: float, u_ma: float, floor: float) -> float:
    """g3 u = h3 kv sqrt(Ps - sgn(u) x3) u of (5.5); the root's argument floored at `floor`."""
    if u_ma == 0.0:
        return 0.0
    dp = Ps - x3 if u_ma > 0.0 else Ps + x3  # (5.5) Ps - sgn(u) x3
    return h3kv * math.sqrt(dp if dp > floor else floor) * u_ma


class _DOB:
    """What both chapter 5 observers hold: the nominal model's terms, the two observer time
    constants, and the estimates (d2_hat, d3_hat)."""

    __slots__ = (
        "eps2",
        "eps3",
        "dt_s",
        "pressure_floor_pa",
        "_p",
        "_m_inv",
        "_h3kv",
        "_a2",
        "_b2",
        "_c2",
        "_a3",
        "_b3",
        "_c3",
        "d2_hat",
        "d3_hat",
    )

    def __init__(
        self, model: PlantParams, dt_s: float, eps2: float, eps3: float, pressure_floor_pa: float
    ) -> None:
        self._p = model
        self.dt_s = dt_s
        self.eps2 = eps2
        self.eps3 = eps3
        self.pressure_floor_pa = pressure_floor_pa
        self._m_inv = 1.0 / model.m
        self._h3kv = model.h3 * model.kv  # h3 of (5.5), per mA
        self._a2, self._b2, self._c2 = lag_coefficients(dt_s, eps2)  # the exact lag over T
        self._a3, self._b3, self._c3 = lag_coefficients(dt_s, eps3)

    def _held_flow(self, x3_prev: float, x3: float, u_ma: float) -> float:
        """g3 u of (5.5) averaged over the period u was held: the trapezoid in x3."""
        h3kv, Ps, floor = self._h3kv, self._p.Ps, self.pressure_floor_pa
        return 0.5 * (_flow(h3kv, Ps, x3_prev, u_ma, floor) + _flow(h3kv, Ps, x3, u_ma, floor))


class HighGainDOB(_DOB):
    """HGDOB (5.10)-(5.11): d_hat_i = xi_i + x_i / eps_i with auxiliary states

        xi_i' = -xi_i / eps_i + w_i,   w_i = -(x_i / eps_i + phi_i) / eps_i,   i = 2, 3   (5.11)

    so no derivative of a measurement is formed (Remark 5.1).

    Discretisation (exact in the linear part): the homogeneous part by exp(-T/eps_i); the part
    of w_i that is linear in the measured states (x_i / eps_i^2 and the linear terms of phi_i)
    by first-order hold, i.e. the states are taken to move linearly between samples, which is
    exact for a ramp; the nonlinear flow g3 u by its interval average (u is zero-order held by
    the DAC). A zero-order hold on the x_i / eps_i^2 term would be wrong here: it turns the
    filtered derivative into (x_k - x_{k-1}) / (eps (1 - exp(-T/eps))), a gain error of
    T / (eps (1 - exp(-T/eps))) = 1.93 at T = 1 ms, eps2 = 0.67 ms. With FOH the update is
    equivalent to d_hat_k = a d_hat_{k-1} + (1 - a) (x_k - x_{k-1}) / T - (FOH-weighted phi),
    so a state ramp x' = v with constant phi gives d_hat -> v - phi exactly.

    Start: d_hat = 0 (xi_i(0) = -x_i(0) / eps_i) on the first sample; the disturbance then
    converges as exp(-t / eps_i) (Theorem 5.1).
    """

    __slots__ = (
        "_started",
        "xi2",
        "xi3",
        "_w2",
        "_w3",
        "_x3",
    )

    def __init__(
        self,
        model: PlantParams,
        dt_s: float,
        eps2: float,
        eps3: float,
        pressure_floor_pa: float = 1.0e5,
    ) -> None:
        super().__init__(model, dt_s, eps2, eps3, pressure_floor_pa)
        self.reset()

    def reset(self) -> None:
        """Forget the past: the next sample starts the observer with d_hat = 0."""
        self._started = False
        self.xi2 = self.xi3 = 0.0
        self._w2 = self._w3 = self._x3 = 0.0
        self.d2_hat = self.d3_hat = 0.0

    def step(self, x1: float, x2: float, x3: float, u_prev_ma: float) -> tuple[float, float]:
        """(d2_hat, d3_hat) at this sample; u_prev_ma: the current held since the last one."""
        p = self._p
        eps2, eps3 = self.eps2, self.eps3
        # linear parts of w_i in (5.11): w2 = -(x2/eps2 + phi2)/eps2, w3 = -(x3/eps3 + f3)/eps3
        w2 = -(x2 / eps2 + (-p.k * x1 - p.b * x2 + p.Ap * x3) * self._m_inv) / eps2  # (5.11)
        w3 = -(x3 / eps3 - p.h1 * x2 - p.h2 * x3) / eps3  # (5.11), f3 = -h1 x2 - h2 x3
        if not self._started:
            self._started = True
            self.xi2 = -x2 / eps2  # (5.10) with d2_hat(0) = 0
            self.xi3 = -x3 / eps3  # (5.10) with d3_hat(0) = 0
        else:
            q = self._held_flow(self._x3, x3, u_prev_ma)  # g3 u of (5.11) over the period
            # (5.11) exactly: xi_k = a xi_{k-1} + eps [(1-a) w_{k-1} + c (w_k - w_{k-1})] (FOH)
            self.xi2 = self._a2 * self.xi2 + eps2 * (
                self._b2 * self._w2 + self._c2 * (w2 - self._w2)
            )
            self.xi3 = (
                self._a3 * self.xi3
                + eps3 * (self._b3 * self._w3 + self._c3 * (w3 - self._w3))
                - self._b3 * q  # held flow: eps3 (1 - a3) (-q / eps3)
            )
        self._w2, self._w3, self._x3 = w2, w3, x3
        self.d2_hat = self.xi2 + x2 / eps2  # (5.10)
        self.d3_hat = self.xi3 + x3 / eps3  # (5.10)
        return self.d2_hat, self.d3_hat


class DifferentiatingDOB(_DOB):
    """The plain DOB (5.8): d_hat_i' = (x_i' - phi_i - d_hat_i) / eps_i, i = 2, 3, fed with
    derivatives of the measured states.

    x2' and x3' are formed by differentiating the measured x2 (itself the derivative of the
    LVDT position, so x2' is a second derivative of position) and x3 = PL, each with a filtered
    Tustin differentiator s / (tau s + 1), tau = 1 / (2 pi cutoff_hz) (ehs_bench.estimators).
    The dissertation gives no filter for (5.8); the cutoff is a gain. A differentiator is what
    makes this observer amplify measurement noise and ring at kinks of the state trajectory
    (start of motion, friction reversals), the behaviour cases 5 and 6 compare against the
    HGDOB; with tau = T/2 the Tustin rule reduces to the backward difference, for which this
    observer coincides with `HighGainDOB` up to the hold of phi.

    Discretisation: the differentiator output at sample k is the slope over [t_{k-1}, t_k];
    the input r_i = x_i' - phi_i, with phi_i averaged over the same interval (trapezoid), is
    held over it and the lag is integrated exactly: d_hat_k = a d_hat_{k-1} + (1 - a) r_i,
    a = exp(-T / eps_i). Start: d_hat = 0 and the differentiators at rest.
    """

    __slots__ = (
        "_dx2",
        "_dx3",
        "_started",
        "_phi2",
        "_f3",
        "_x3",
        "x2_dot",
        "x3_dot",
    )

    def __init__(
        self,
        model: PlantParams,
        dt_s: float,
        eps2: float,
        eps3: float,
        cutoff_hz: float,
        pressure_floor_pa: float = 1.0e5,
    ) -> None:
        super().__init__(model, dt_s, eps2, eps3, pressure_floor_pa)
        self._dx2 = TustinDifferentiator(dt_s, cutoff_hz)
        self._dx3 = TustinDifferentiator(dt_s, cutoff_hz)
        self.reset()

    def reset(self) -> None:
        """Forget the past: d_hat = 0, differentiators at rest."""
        self._dx2.reset()
        self._dx3.reset()
        self._started = False
        self._phi2 = self._f3 = self._x3 = 0.0
        self.x2_dot = self.x3_dot = 0.0
        self.d2_hat = self.d3_hat = 0.0

    def step(self, x1: float, x2: float, x3: float, u_prev_ma: float) -> tuple[float, float]:
        """(d2_hat, d3_hat) at this sample; u_prev_ma: the current held since the last one."""
        p = self._p
        self.x2_dot = x2_dot = self._dx2.step(x2)  # x2' for (5.8)
        self.x3_dot = x3_dot = self._dx3.step(x3)  # x3' for (5.8)
        phi2 = (-p.k * x1 - p.b * x2 + p.Ap * x3) * self._m_inv  # f2 + g2 x3 of (5.5)
        f3 = -p.h1 * x2 - p.h2 * x3  # f3 of (5.5)
        if not self._started:
            self._started = True
        else:
            q = self._held_flow(self._x3, x3, u_prev_ma)  # g3 u over the period
            r2 = x2_dot - 0.5 * (phi2 + self._phi2)  # x2' + (k x1 + b x2 - Ap x3)/m of (5.8)
            r3 = x3_dot - 0.5 * (f3 + self._f3) - q  # x3' + h1 x2 + h2 x3 - g3 u of (5.8)
            self.d2_hat = self._a2 * self.d2_hat + self._b2 * r2  # (5.8), exact for held r2
            self.d3_hat = self._a3 * self.d3_hat + self._b3 * r3  # (5.8), exact for held r3
        self._phi2, self._f3, self._x3 = phi2, f3, x3
        return self.d2_hat, self.d3_hat

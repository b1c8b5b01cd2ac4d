"""Chapter 4: flatness-based tracking on the three-state model (4.5), full state measured.

Three controllers share one law, the load-pressure inner loop (4.25)/(4.27) around the
flatness-based desired pressure, and differ in how they treat the disturbance d of (4.3):

- `flatness` (4.35): no estimate of d (cases 1 and 2);
- `flatness_friedland`: (4.35) plus Friedland's estimate (4.34), d_hat/Ap added to x3* as in
  (4.26) (case 3);
- `flatness_dob` (4.26): the DOB (4.6)-(4.7) and the VSC term of (4.26) with tanh (Remark
  4.6) (case 4, the proposed method).

Common to all, per sample (e = x - xd throughout, as (4.24)):
    x2 from the position by a filtered Tustin differentiator (section 4.6.2: "the velocity
      was obtained by differentiating the position ... by Tustin method"), cut-off a gain;
    e0 = int e1 dt (trapezoidal rule, the integral counterpart of Tustin), e1 = x1 - xd,
    x2* = xd' - k1v e1, e2 = x2 - x2* (4.24),
    xd3 = (m xd'' + b xd' + k xd)/Ap (4.23), x3* from (4.35) or (4.26),
    x3*' by the same kind of filtered Tustin differentiator, applied to x3* (section 4.6.2:
      "the derivatives in the control law formulation are calculated by Tustin method"),
    e3 = x3 - x3*, ub = h1 x2 + h2 x3 - k3 e3 + x3*' and u = ub/(h3 kv sqrt(Ps - sgn(ub) x3))
      (4.27: sgn(u) resolved by ub, Remark 4.5), Ps - sgn(ub) x3 floored at dp_min (Remark 4.4).
x3 is PL = PA - PB from the two transducers; Ps, m, Ap, k, b, h1..h3, kv are the nominal model
(ctx.model; h3 per metre of spool, so h3 kv is chapter 4's h3, PAPER_NOTES section 5).

What the velocity cut-off does: the flow term h1 x2 of (4.27) cancels the piston's flow -h1 x2
only as well as the estimated x2 matches the velocity over the coming hold period; the lag
(1/(2 pi fc) + T/2) times the acceleration leaves a flow error h1 (lag) xd'' that the pressure
loop k3 turns into a force error Ap h1 (lag) xd''/k3 and the position loop into
e1 ~ Ap h1 (lag) xd''/(k3 m (k1 + k1v k2)): 65 um at 5 kHz (81 um at 1 kHz) for the case's
8 mm at 1 Hz with fc = 100 Hz.

Sampling (the text ignores it): the nominal plant's oil column sqrt(h1 Ap/m) = 5740 rad/s
(914 Hz) has almost no damping (h2/2 = 1 1/s). Cancelling h1 x2 and feeding back x3 with gain
k3 through a sample-and-hold at 1 kHz or 2 kHz destabilises it (this law linearised at rest on
an exact-ZOH plant: spectral radius 1.035 at 1 kHz, the mode aliased to 81 Hz, and 1.13 at
2 kHz, at Nyquist, for the printed gains and fc = 100 Hz); from 2.5 kHz up it is stable. The
orifice's flow-pressure coefficient (about 10 1/s per mA of |u|) and the load's friction damp
that mode a little while the valve is open, so at 1 kHz the loaded cases 2-4 hold while the
unloaded case 1 settles into a limit cycle (~0.5 mm). A plant integrated with coarse RK4 steps
hides all this at 1 kHz (RK4 at 0.25 ms damps that mode by ~190 1/s), which is why the chapter
4 rigs integrate finely (configs/rigs/sim_rig_a_ch4.yaml). With the valve dynamics on
(950 rad/s), which the law ignores, the valve filters the mode and 1 kHz is stable.
"""

from __future__ import annotations

import math
from typing import TypeVar

import numpy as np
from pydantic import Field

from drivers.schema import Strict
from ehs_bench.controllers.base import Check, Command, ControlContext, Controller, Measurement
from ehs_bench.core.numerics import lyapunov
from ehs_bench.estimators import TustinDifferentiator
from ehs_bench.observers.ch4 import (
    DisturbanceObserver,
    FriedlandObserver,
    dob_cutoff_rad_s,
    dob_error_gain,
)
from ehs_bench.references import RefSample

__all__ = [
    "Flatness",
    "FlatnessDOB",
    "FlatnessDOBGains",
    "FlatnessFriedland",
    "FlatnessFriedlandGains",
    "FlatnessGains",
    "error_matrix",
    "vsc_surface",
]


class FlatnessGains(Strict):
    """Gains of the flatness-based law (4.24)-(4.27), (4.35); defaults as printed in 4.6.1."""

    k0: float = Field(default=1000.0, gt=0, description="integral gain on e0 = int e1 [1/s^3]")
    k1: float = Field(default=200000.0, gt=0, description="position gain on e1 [1/s^2]")
    k2: float = Field(default=2500.0, gt=0, description="velocity gain on e2 [1/s]")
    k3: float = Field(default=600.0, description="load-pressure gain on e3 (4.25) [1/s]")
    k1v: float = Field(
        default=100.0, gt=0, description="backstepping gain of x2* = xd' - k1v e1 (4.24) [1/s]"
    )
    velocity_cutoff_hz: float = Field(
        default=100.0,
        gt=0,
        description="cut-off of the filtered Tustin differentiator giving x2 from the "
        "position [Hz]; its lag (1/(2 pi fc)) sets the case-1 tracking error",
    )
    x3_star_dot_cutoff_hz: float = Field(
        default=100.0,
        gt=0,
        description="cut-off of the filtered Tustin differentiator giving x3*' (4.25) [Hz]",
    )
    dp_min_pa: float = Field(
        default=1.0e5,
        gt=0,
        description="floor on Ps - sgn(ub) x3 under the square root (Remark 4.4) [Pa]",
    )


class FlatnessFriedlandGains(FlatnessGains):
    """(4.35) with Friedland's adaptation (4.34); ka and mu are not printed (chosen here)."""

    ka: float = Field(
        default=10.0,
        gt=0,
        description="Friedland gain ka of (4.34) [N/(m/s)^mu]; with mu = 1 the estimate "
        "converges at ka mu/m = 20 1/s, close to the DOB's sqrt(kI) = 18.8 rad/s",
    )
    mu: float = Field(
        default=1.0,
        ge=1.0,
        description="Friedland exponent mu of (4.34) [-]; >= 1 keeps |x2|^(mu-1) bounded",
    )
    sgn_width_mps: float = Field(
        default=1.0e-3,
        ge=0,
        description="sgn(x2) in (4.34) as tanh(x2/v_s): v_s [m/s]; 0 = exact sign",
    )


class FlatnessDOBGains(FlatnessGains):
    """(4.26), (4.27) with the DOB (4.6)-(4.7) and the VSC term (Remark 4.6)."""

    kP: float = Field(default=10.0 * math.pi, gt=0, description="DOB gain kP of (4.7), (4.8) [1/s]")
    kI: float = Field(
        default=(6.0 * math.pi) ** 2, gt=0, description="DOB gain kI of (4.7), (4.8) [1/s^2]"
    )
    d_tilde_max: float = Field(
        default=5.0,
        ge=0,
        description="VSC bound on the DOB error d~max of (4.26) (printed 'dLmax') [N]",
    )
    vsc_h: float = Field(
        default=1000.0,
        gt=0,
        description="h of tanh(h s) replacing sgn(s) in (4.26) (Remark 4.6), with "
        "s = p0 e0 + p1 e1 + p2 e2 scaled to p2 = 1, so s is in m/s [s/m]",
    )
    qm0: float = Field(
        default=1.0, gt=0, description="weight on e0 in -Qm = diag(qm0, qm1, qm2) [-]"
    )
    qm1: float = Field(
        default=1.0e4,
        gt=0,
        description="weight on e1 in -Qm; Pm solves Am^T Pm + Pm Am = Qm and its last row "
        "gives p0, p1, p2 of the VSC surface (Theorem 4.2) [-]",
    )
    qm2: float = Field(
        default=1.0, gt=0, description="weight on e2 in -Qm = diag(qm0, qm1, qm2) [-]"
    )
    disturbance_freq_rad_s: float = Field(
        default=62.83 * 0.008 * 2.0 * math.pi,
        gt=0,
        description="upper bound of the disturbance frequency (known, section 4.2), for "
        "the cut-off check only: r max|xd'| = 62.83 * 0.0503 = 3.16 rad/s for the case "
        "[rad/s]",
    )
    mL_max_N: float = Field(
        default=294.0,
        ge=0,
        description="known bound mLmax on the load amplitude (4.4), for the (4.9) check only [N]",
    )


def error_matrix(g: FlatnessGains, form: str, m: float = 1.0, b: float = 0.0) -> np.ndarray:
    """Am of the tracking-error dynamics (e0, e1, e2)' = Am (e0, e1, e2) (4.29).

    form "4.26": [[0, 1, 0], [0, -k1v, 1], [-k0, -k1, -k2]] as printed in (4.29).
    form "4.35": (4.35) as printed drops the k1v terms of (4.26) but keeps e2 = x2 - x2*
    (4.24); substituting gives the last row [-k0, -(k1 + k1v^2 - b k1v/m), -(k2 - k1v)], i.e.
    det(sI - Am) = s^3 + k2 s^2 + (k1 + k1v k2 - b k1v/m) s + k0 instead of (4.26)'s
    s^3 + (k1v + k2) s^2 + (k1 + k1v k2) s + k0.
    """
    if form == "4.26":
        row = [-g.k0, -g.k1, -g.k2]
    elif form == "4.35":
        row = [-g.k0, -(g.k1 + g.k1v**2 - b * g.k1v / m), -(g.k2 - g.k1v)]
    else:
        raise ValueError(f"form must be '4.26' or '4.35', got {form!r}")
    return np.array([[0.0, 1.0, 0.0], [0.0, -g.k1v, 1.0], row])


def vsc_surface(g: FlatnessDOBGains) -> tuple[np.ndarray, tuple[float, float, float]]:
    """Pm of Theorem 4.2 from Qm = -diag(qm0, qm1, qm2), and its last row scaled to p2 = 1.

    The dissertation prints no p0, p1, p2 (nor Qm). Any Pm > 0 with Am^T Pm + Pm Am < 0 makes
    e_m^T Pm Ad <= 0 in the proof once d~max >= |d~|; Pm is solved here for a diagonal Qm.
    Qm = -I gives p1/p2 = -43 (a surface pushing against the position error); weighting e1
    by k1v^2 = 1e4 (so e1 counts like the velocity error k1v e1 it causes) gives
    s = 2.49 e0 + 10.65 e1 + e2, the default. Scaling by p2 > 0 leaves sgn(s) unchanged.
    """
    am = error_matrix(g, "4.26")
    pm = lyapunov(am, np.diag([g.qm0, g.qm1, g.qm2]))  # Am^T Pm + Pm Am = -Qm
    p2 = pm[2, 2]
    return pm, (float(pm[2, 0] / p2), float(pm[2, 1] / p2), 1.0)


def _hurwitz_check(am: np.ndarray, label: str) -> Check:
    """Routh-Hurwitz for det(sI - Am) = s^3 + a2 s^2 + a1 s + a0, with the roots shown."""
    a2, a1, a0 = (float(v) for v in np.poly(am)[1:])
    holds = a2 > 0 and a1 > 0 and a0 > 0 and a2 * a1 > a0
    roots = ", ".join(
        f"{complex(r).real:.4g}{complex(r).imag:+.4g}j" for r in np.roots([1, a2, a1, a0])
    )
    return Check(
        f"Theorem 4.2: Am Hurwitz ({label})",
        bool(holds),
        f"det(sI - Am) = s^3 + {a2:.6g} s^2 + {a1:.6g} s + {a0:.6g}; Routh: a2 a1 = "
        f"{a2 * a1:.4g} {'>' if a2 * a1 > a0 else '<='} a0 = {a0:.4g}; roots {roots}",
    )


def _k3_check(g: FlatnessGains) -> Check:
    return Check("Theorem 4.2: k3 > 0", g.k3 > 0, f"k3 = {g.k3:g} (e3' = -k3 e3, (4.29))")


FG = TypeVar("FG", bound=FlatnessGains)


class _FlatnessBase(Controller[FG]):
    """The shared law; subclasses choose the x3* form and the disturbance estimate."""

    needs = ("position_m", "load_pressure_pa")
    needs_model = True
    form = "4.35"
    _common_internals = (
        "x2",
        "e0",
        "e1",
        "e2",
        "e3",
        "x2_star",
        "xd3",
        "x3_star",
        "x3_star_dot",
        "ub",
    )

    def __init__(self, gains: FG, ctx: ControlContext) -> None:
        p = ctx.model
        if p is None:
            raise ValueError(f"{self.name} needs the nominal model (ctx.model)")
        g = gains
        self.gains, self.ctx = gains, ctx
        dt = ctx.dt_s
        m, Ap, k, b = p.m, p.Ap, p.k, p.b
        self._dt = dt
        self._m, self._Ap, self._k, self._b = m, Ap, k, b
        self._h1, self._h2, self._h3kv, self._Ps = p.h1, p.h2, p.h3 * p.kv, p.Ps
        self._k3 = g.k3
        self._k1v = g.k1v
        self._dp_min = g.dp_min_pa
        self._mk0_Ap = m * g.k0 / Ap
        if self.form == "4.26":  # (4.26): (k - b k1v + m k1v^2 - m k1) e1 + (b - m k1v - m k2) e2
            self._c1 = (k - b * g.k1v + m * g.k1v**2 - m * g.k1) / Ap
            self._c2 = (b - m * g.k1v - m * g.k2) / Ap
        else:  # (4.35): (k - m k1) e1 + (b - m k2) e2
            self._c1 = (k - m * g.k1) / Ap
            self._c2 = (b - m * g.k2) / Ap
        self._vel = TustinDifferentiator(dt, g.velocity_cutoff_hz)
        self._dx3s = TustinDifferentiator(dt, g.x3_star_dot_cutoff_hz)
        super().__init__(gains, ctx)

    def reset(self) -> None:
        self._vel.reset()
        self._dx3s.reset()
        self.e0 = 0.0
        self._e1_prev: float | None = None
        self._reset_estimator()

    def _reset_estimator(self) -> None:
        pass

    def _disturbance(self, F: float, x2: float, e0: float, e1: float, e2: float) -> float:
        """The force added to Ap x3* besides the feedback terms; 0 without an estimate."""
        return 0.0

    def _extra(self) -> tuple[float, ...]:
        return ()

    def step(self, t: float, meas: Measurement, ref: RefSample) -> Command:
        x1 = meas.position_m
        x3 = meas.load_pressure_pa  # PL = PA - PB
        Ap = self._Ap
        x2 = self._vel.step(x1)  # filtered Tustin derivative of the position
        e1 = x1 - ref.x  # (4.24)
        e1_prev = self._e1_prev
        if e1_prev is not None:
            self.e0 += 0.5 * self._dt * (e1 + e1_prev)  # (4.24) e0 = int e1 dt, trapezoidal
        self._e1_prev = e1
        e0 = self.e0
        x2_star = ref.v - self._k1v * e1  # (4.24)
        e2 = x2 - x2_star  # (4.24)
        xd3 = (self._m * ref.a + self._b * ref.v + self._k * ref.x) / Ap  # (4.23)
        F = -self._k * x1 - self._b * x2 + Ap * x3  # known force of (4.5) for the estimators
        d_term = self._disturbance(F, x2, e0, e1, e2)  # d_hat (- VSC) of (4.26); 0 in (4.35)
        c0e0 = self._mk0_Ap * e0
        x3_star = xd3 - c0e0 + self._c1 * e1 + self._c2 * e2 + d_term / Ap  # (4.26) / (4.35)
        x3_star_dot = self._dx3s.step(x3_star)  # Tustin derivative of x3* (section 4.6.2)
        e3 = x3 - x3_star  # (4.24)
        ub = self._h1 * x2 + self._h2 * x3 - self._k3 * e3 + x3_star_dot  # (4.27) ub
        dp = self._Ps - x3 if ub > 0.0 else (self._Ps + x3 if ub < 0.0 else self._Ps)
        if dp < self._dp_min:
            dp = self._dp_min  # Remark 4.4
        u = ub / (self._h3kv * math.sqrt(dp))  # (4.27)
        return Command(
            u,
            (x2, e0, e1, e2, e3, x2_star, xd3, x3_star, x3_star_dot, ub, *self._extra()),
        )


class Flatness(_FlatnessBase[FlatnessGains]):
    """Flatness-based tracking without disturbance compensation, (4.35) with (4.27).

    x3* = xd3 + [-m k0 e0 + (k - m k1) e1 + (b - m k2) e2]/Ap as printed in (4.35), with
    e2 = x2 - x2* of (4.24) (k1v inside x2*); its error polynomial is s^3 + k2 s^2 +
    (k1 + k1v k2 - b k1v/m) s + k0 (see `error_matrix`). u from (4.27), as the text's case 1
    uses (4.35) whose sgn(u) can only be implemented that way (Remark 4.5).
    """

    name = "flatness"
    summary = "flatness-based load-pressure/position tracking, no disturbance compensation"
    equations = "(4.23), (4.24), (4.35), (4.27); Remarks 4.4, 4.5"
    Gains = FlatnessGains
    form = "4.35"
    internal_names = _FlatnessBase._common_internals

    @classmethod
    def checks(
        cls, gains: FlatnessGains, ctx: ControlContext, x1_0: float, xd_0: float
    ) -> list[Check]:
        """Theorem 4.2's conditions that apply without a DOB: Am of (4.35) Hurwitz, k3 > 0."""
        p = ctx.model
        m, b = (p.m, p.b) if p is not None else (1.0, 0.0)
        return [_hurwitz_check(error_matrix(gains, "4.35", m, b), "(4.35)"), _k3_check(gains)]


class FlatnessFriedland(_FlatnessBase[FlatnessFriedlandGains]):
    """(4.35) plus Friedland's adaptive estimate (4.34): x3* gains + d_hat/Ap, as (4.26) adds
    d_hat; no VSC (the text's case 3 compares the estimators). Observer: `FriedlandObserver`
    (exact exponential update with x2 and F held; see there). ka, mu not printed: ka = 10,
    mu = 1 make a_hat' = (ka mu/m)(a - a_hat) = 20 (a - a_hat) 1/s whenever x2 != 0, a
    bandwidth close to the DOB's sqrt(kI) = 18.8 rad/s, so case 3 against case 4 compares
    the estimators' structure rather than their speed."""

    name = "flatness_friedland"
    summary = "flatness-based tracking with Friedland friction adaptation (comparison)"
    equations = "(4.23), (4.24), (4.35) + d_hat, (4.34), (4.27)"
    Gains = FlatnessFriedlandGains
    form = "4.35"
    internal_names = (*_FlatnessBase._common_internals, "d_hat", "a_hat")

    def __init__(self, gains: FlatnessFriedlandGains, ctx: ControlContext) -> None:
        if ctx.model is None:
            raise ValueError(f"{self.name} needs the nominal model (ctx.model)")
        self.observer = FriedlandObserver(
            ctx.model.m, gains.ka, gains.mu, ctx.dt_s, gains.sgn_width_mps
        )
        super().__init__(gains, ctx)

    def _reset_estimator(self) -> None:
        self.observer.reset()

    def _disturbance(self, F: float, x2: float, e0: float, e1: float, e2: float) -> float:
        return self.observer.step(F, x2)  # (4.34) d_hat = a_hat sgn(x2)

    def _extra(self) -> tuple[float, ...]:
        return (self.observer.d_hat, self.observer.a_hat)

    @classmethod
    def checks(
        cls, gains: FlatnessFriedlandGains, ctx: ControlContext, x1_0: float, xd_0: float
    ) -> list[Check]:
        """As `flatness`: Am of (4.35) Hurwitz and k3 > 0 (the text states none for (4.34))."""
        return Flatness.checks(gains, ctx, x1_0, xd_0)


class FlatnessDOB(_FlatnessBase[FlatnessDOBGains]):
    """The proposed method: DOB (4.6)-(4.7) and flatness-based tracking (4.26), (4.27).

    x3* = xd3 + [-m k0 e0 + (k - b k1v + m k1v^2 - m k1) e1 + (b - m k1v - m k2) e2 + d_hat
    - d~max tanh(h s)]/Ap, s = p0 e0 + p1 e1 + p2 e2 (4.26, Remark 4.6). The text prints no
    p0..p2 and no h: p from Pm of Theorem 4.2 for a chosen Qm (see `vsc_surface`), scaled to
    p2 = 1; h = 1000 s/m saturates the tanh at |s| ~ 2 mm/s, a few times the velocity
    estimate's 16-bit quantisation step, so the VSC term does not chatter on it. The DOB is
    `DisturbanceObserver` (exact, ramp-invariant), fed F = -k x1 - b x2 + Ap x3 and the
    Tustin x2.
    """

    name = "flatness_dob"
    summary = "flatness-based tracking with the second-order DOB and VSC (proposed, ch. 4)"
    equations = "(4.6), (4.7), (4.23), (4.24), (4.26), (4.27); Remarks 4.4-4.6"
    Gains = FlatnessDOBGains
    form = "4.26"
    internal_names = (*_FlatnessBase._common_internals, "d_hat", "x2_hat", "s_vsc", "vsc")

    def __init__(self, gains: FlatnessDOBGains, ctx: ControlContext) -> None:
        if ctx.model is None:
            raise ValueError(f"{self.name} needs the nominal model (ctx.model)")
        self.observer = DisturbanceObserver(ctx.model.m, gains.kP, gains.kI, ctx.dt_s)
        _, (self._p0, self._p1, _) = vsc_surface(gains)
        self._dmax = gains.d_tilde_max
        self._h = gains.vsc_h
        self._s = 0.0
        self._vsc = 0.0
        super().__init__(gains, ctx)

    def _reset_estimator(self) -> None:
        self.observer.reset()
        self._s = 0.0
        self._vsc = 0.0

    def _disturbance(self, F: float, x2: float, e0: float, e1: float, e2: float) -> float:
        d_hat = self.observer.step(F, x2)  # (4.6), (4.7)
        s = self._p0 * e0 + self._p1 * e1 + e2  # p0 e0 + p1 e1 + p2 e2, p2 = 1 (4.26)
        vsc = self._dmax * math.tanh(self._h * s)  # d~max sgn(s) -> tanh (Remark 4.6)
        self._s, self._vsc = s, vsc
        return d_hat - vsc  # (4.26)

    def _extra(self) -> tuple[float, ...]:
        return (self.observer.d_hat, self.observer.x2_hat, self._s, self._vsc)

    @classmethod
    def checks(
        cls, gains: FlatnessDOBGains, ctx: ControlContext, x1_0: float, xd_0: float
    ) -> list[Check]:
        """Theorem 4.2 (Am Hurwitz, k3 > 0, Pm > 0, DOB cut-off above the disturbance
        frequency) and, informative only, (4.9)'s bound d~max >= |H(j wd)| mLmax."""
        g = gains
        out = [_hurwitz_check(error_matrix(g, "4.26"), "(4.26)"), _k3_check(g)]
        try:
            pm, (p0, p1, _) = vsc_surface(g)
            eig = np.linalg.eigvalsh(pm)
            pd = bool(eig.min() > 0)
            detail = (
                f"Qm = -diag({g.qm0:g}, {g.qm1:g}, {g.qm2:g}): eig(Pm) = "
                f"{', '.join(f'{v:.3g}' for v in eig)}; s = {p0:.4g} e0 + {p1:.4g} e1 + e2"
            )
        except np.linalg.LinAlgError as exc:
            pd, detail = False, f"Lyapunov equation singular: {exc}"
        out.append(Check("Theorem 4.2: Pm > 0 (VSC surface p0, p1, p2)", pd, detail))
        h_ok = g.kP > 0 and g.kI > 0
        wc = dob_cutoff_rad_s(g.kP, g.kI)
        wd = g.disturbance_freq_rad_s
        out.append(
            Check(
                "Theorems 4.1, 4.2: DOB cut-off above the disturbance frequency",
                bool(h_ok and wc > wd),
                f"-3 dB cut-off of H(s) = s^2/(s^2 + {g.kP:.4g} s + {g.kI:.4g}): wc = "
                f"{wc:.4g} rad/s (sqrt(kI) = {math.sqrt(g.kI):.4g}) "
                f"{'>' if wc > wd else '<='} wd = {wd:.4g} rad/s (disturbance_freq_rad_s)",
            )
        )
        bound = dob_error_gain(g.kP, g.kI, wd) * g.mL_max_N
        out.append(
            Check(
                "(4.9): d~max covers the DOB error at wd",
                g.d_tilde_max >= bound,
                f"d~max = {g.d_tilde_max:g} N vs |H(j wd)| mLmax = "
                f"{dob_error_gain(g.kP, g.kI, wd):.4g} x {g.mL_max_N:g} = {bound:.4g} N "
                "(where it fails, V' <= 0 of (4.32) is not guaranteed; e stays bounded)",
                necessary=False,
            )
        )
        return out

"""Chapter 3: passivity-based output feedback (3.28)/(3.35) and its backstepping variant (3.30),
both on the high-gain observer (3.6), position measured only (rig A, valve dynamics on).

The gains and the dissertation's conditions on them are in ehs_bench.controllers.ch3_gains."""

from __future__ import annotations

import math
from typing import ClassVar, TypeVar

import numpy as np

from ehs_bench.controllers.base import Check, Command, ControlContext, Controller, Measurement
from ehs_bench.controllers.ch3_gains import (
    BacksteppingHGOGains,
    HGOGains,
    PassivityHGOGains,
    hgo_checks,
)
from ehs_bench.core.model import PlantParams
from ehs_bench.core.numerics import expm
from ehs_bench.estimators import tustin_coefficients
from ehs_bench.observers.ch3 import HighGainObserver, linear_part
from ehs_bench.references import RefSample

__all__ = [
    "BacksteppingHGO",
    "BacksteppingHGOGains",
    "PassivityHGO",
    "PassivityHGOGains",
    "closed_loop_matrix",
]

HG = TypeVar("HG", bound=HGOGains)

_INTERNALS = (
    "x1_hat",
    "x2_hat",
    "x3_hat",
    "x4_hat",
    "x5_hat",
    "e1",
    "xd2",
    "e2_hat",
    "xd3_hat",
    "e3_hat",
    "xd4_hat",
    "e4_hat",
    "xd5_hat",
    "e5_hat",
    "xd2_dot",
    "xd3_hat_dot",
    "xd4_hat_dot",
    "xd5_hat_dot",
    "g3_hat",
)


class _HGOController(Controller[HG]):
    """Common body of (3.35) and its backstepping form; `_backstepping` adds g_(i-1) e_(i-1).

    Law, in the dissertation's symbols, with x1 measured (Remark 3.5) and x2..x5 estimated:
      e1 = x1 - xd1, xd2 = xd1' - k1 e1, e2 = x2_hat - xd2                          (3.35)
      xd3 = (m/Ap)((k x1 + b x2_hat)/m + xd2' - k2 e2), e3 = x3_hat - xd3              (3.35)
      xd4 = (h1 x2_hat + h2 x3_hat + xd3' - k3 e3) / g3_hat, e4 = x4_hat - xd4          (3.35)
      xd5 = xd4' - k4 e4, e5 = x5_hat - xd5                                      (3.22)
      u = (wn^2 x4_hat + 2 zeta wn x5_hat + xd5' - k5 e5) / (wn^2 kv)               (3.35)
    with g3_hat = h3 sqrt(Ps - tanh(r x4_hat) x3_hat) (3.2, Remark 3.1), the root's argument
    floored at g3_floor_frac Ps (Remark 3.2). h3 is per metre of spool, so g5 = wn^2 kv carries
    kv and u is in mA.

    Derivatives: xd1' is the reference's, analytic. xd2', xd3', xd4', xd5' are filtered Tustin
    derivatives of the sampled virtual controls (section 3.7.2: "the derivatives in the control
    law (3.35) are calculated by Tustin method"), s / (tau s + 1), tau = 1 / (2 pi
    deriv_cutoff_hz), each from this cycle's value and the last one's, in the order xd2, xd3,
    xd4, xd5 (no algebraic loop). The cutoff is not printed. A plain Tustin derivative (no
    roll-off) makes the sampled loop unstable at 1 kHz (spectral radius ~1.97); on the nominal
    plant the printed gains close the loop at 1 kHz for cutoffs of about 150-400 Hz, and the
    default 250 Hz is the middle of that band (half the 1 kHz Nyquist frequency).

    Order within a cycle: the observer advances to this sample with the current applied over
    the last period (the previous command, saturated at the current limit as the runner does)
    and this position sample; then the law above. The position is the only measurement used.

    Sampling (what the dissertation's continuous-time analysis leaves out): rig A's oil column,
    sqrt((h1 Ap + k)/m) = 5836 rad/s (929 Hz), is almost undamped (b = 0, h2 = 2.1) and lies
    above the 1 kHz Nyquist frequency. Linearised at rest on the nominal plant, the sampled
    loop with the printed gains has spectral radius 0.99906 at 1 kHz, but 1.039 at 2 kHz and
    1.009 at 5 kHz (that mode grows at 76 and 46 1/s); other (eps, deriv_cutoff_hz) pairs give
    narrow, fragile stable pockets at those rates. Even the ideal law (true states, exact
    derivatives) is unstable under ZOH at 1 and 2 kHz and stable from 5 kHz. The defaults are
    not retuned per rate; the check "sampled closed loop" reports the figure for the run's rate.
    """

    _backstepping: ClassVar[bool] = False
    needs = ("position_m",)
    needs_model = True
    internal_names = _INTERNALS

    def __init__(self, gains: HG, ctx: ControlContext) -> None:
        if ctx.model is None:
            raise ValueError(f"{self.name} needs the nominal model (ctx.model)")
        p = ctx.model
        if not p.valve_dynamics:
            raise ValueError(
                f"{self.name} is designed on the five-state model (3.4): valve dynamics"
            )
        self._p: PlantParams = p
        super().__init__(gains, ctx)

    def reset(self) -> None:
        g, p = self.gains, self._p
        self.observer = HighGainObserver(
            p, self.ctx.dt_s, g.eps_s, g.alpha, g.r, g.observer_substeps
        )
        # filtered Tustin y = db (x - x_prev) - da y_prev, as ehs_bench.estimators
        self._da, self._db = tustin_coefficients(self.ctx.dt_s, g.deriv_cutoff_hz)
        self._prev: tuple[float, float, float, float] | None = None  # xd2, xd3, xd4, xd5 at k-1
        self._dots = (0.0, 0.0, 0.0, 0.0)
        self.u_prev = 0.0  # applied (saturated) current over the last period [mA]
        weights = g.coupling_weights if isinstance(g, BacksteppingHGOGains) else [0.0] * 4
        self._w = tuple(weights)
        self._x5d_printed = isinstance(g, PassivityHGOGains) and g.x5d_as_printed

    def step(self, t: float, meas: Measurement, ref: RefSample) -> Command:
        g = self.gains
        p = self._p
        bs = self._backstepping
        y = meas.position_m
        x1h, x2h, x3h, x4h, x5h = self.observer.update(y, self.u_prev)  # (3.6)
        da, db = self._da, self._db
        prev = self._prev
        d2p, d3p, d4p, d5p = self._dots
        x1 = y  # Remark 3.5: x1 measured, not estimated
        e1 = x1 - ref.x  # (3.19)
        xd2 = ref.v - g.k1 * e1  # (3.35) xd2 = xd1' - k1 e1
        xd2_dot = 0.0 if prev is None else db * (xd2 - prev[0]) - da * d2p  # Tustin
        e2 = x2h - xd2  # (3.35) e2_hat = x2_hat - xd2
        # (3.35) xd3_hat = (m/Ap)(k/m x1 + b/m x2_hat + xd2' - k2 e2_hat); (3.30) adds -g1 e1
        v3 = (p.k * x1 + p.b * x2h) / p.m + xd2_dot - g.k2 * e2
        if bs:
            v3 -= self._w[0] * e1  # (3.30) -g1 e1, g1 = 1
        xd3 = v3 * p.m / p.Ap
        xd3_dot = 0.0 if prev is None else db * (xd3 - prev[1]) - da * d3p
        e3 = x3h - xd3  # (3.35)
        dp = p.Ps - math.tanh(g.r * x4h) * x3h  # (3.2), Remark 3.1
        floor = g.g3_floor_frac * p.Ps  # Remark 3.2: g3 >= g3min
        g3 = p.h3 * math.sqrt(dp if dp > floor else floor)  # (3.18) g3
        # (3.35) xd4_hat = (h1 x2_hat + h2 x3_hat + xd3_hat' - k3 e3_hat) / g3_hat; (3.30): -g2 e2
        v4 = p.h1 * x2h + p.h2 * x3h + xd3_dot - g.k3 * e3
        if bs:
            v4 -= self._w[1] * p.Ap / p.m * e2  # (3.30) -g2 e2, g2 = Ap/m
        xd4 = v4 / g3
        xd4_dot = 0.0 if prev is None else db * (xd4 - prev[2]) - da * d4p
        e4 = x4h - xd4  # (3.35)
        xd5 = xd4_dot - g.k4 * e4  # (3.22) with f4 = 0, g4 = 1
        if bs:
            xd5 -= self._w[2] * g3 * e3  # (3.30) -g3 e3
        elif self._x5d_printed:
            xd5 += x5h  # (3.28)/(3.35) as printed: xd5 = x5 + xd4' - k4 e4
        xd5_dot = 0.0 if prev is None else db * (xd5 - prev[3]) - da * d5p
        e5 = x5h - xd5  # (3.35)
        wn = p.wn
        v5 = wn * wn * x4h + 2.0 * p.zeta * wn * x5h + xd5_dot - g.k5 * e5  # (3.35) u_hat
        if bs:
            v5 -= self._w[3] * e4  # (3.31) last row -g4 e4, g4 = 1 (absent from (3.30)'s u)
        u = v5 / (wn * wn * p.kv)  # (3.35) / g5, g5 = wn^2 kv
        self._prev = (xd2, xd3, xd4, xd5)
        self._dots = (xd2_dot, xd3_dot, xd4_dot, xd5_dot)
        lim = self.ctx.current_limit_ma
        self.u_prev = 0.0 if u != u else (lim if u > lim else -lim if u < -lim else u)
        return Command(
            u,
            (
                x1h,
                x2h,
                x3h,
                x4h,
                x5h,
                e1,
                xd2,
                e2,
                xd3,
                e3,
                xd4,
                e4,
                xd5,
                e5,
                xd2_dot,
                xd3_dot,
                xd4_dot,
                xd5_dot,
                g3,
            ),
        )

    @classmethod
    def checks(cls, gains: HG, ctx: ControlContext, x1_0: float, xd_0: float) -> list[Check]:
        """Lemma 3.1, (3.10), Theorems 3.1 and 3.3, and the sampled loop (ch3_gains)."""
        return hgo_checks(gains, ctx, lambda: closed_loop_matrix(cls, gains, ctx))


class PassivityHGO(_HGOController[PassivityHGOGains]):
    """Passivity-based output feedback (3.28) implemented with the estimates as (3.35), on the
    high-gain observer (3.6). The virtual controls cancel each subsystem's f_i and set
    e_i' = -k_i e_i + g_i e_(i+1) (3.23): a cascade of output-strictly-passive blocks.

    (3.28) and (3.35) print xd5 = x5 + xd4' - k4 e4 (and (3.48) repeats it), but the general law
    (3.22) with f4 = 0, g4 = 1 gives xd5 = xd4' - k4 e4, and only that yields e4' = -k4 e4 + e5 of
    (3.23) and A_e of (3.29): the default follows (3.22); `x5d_as_printed` selects the printed
    form (its sampled loop is unstable at 1 kHz: spectral radius 1.038).
    """

    name = "passivity_hgo"
    summary = "passivity-based output feedback on a high-gain observer (rig A, position only)"
    equations = "(3.6), (3.10) observer; (3.28) as (3.35); Lemma 3.1, (3.11), (3.41) checks"
    Gains = PassivityHGOGains
    _backstepping = False


class BacksteppingHGO(_HGOController[BacksteppingHGOGains]):
    """Backstepping output feedback (3.30) with the same observer and implementation as
    PassivityHGO: each virtual control also cancels the coupling, xd_(i+1) gets
    -g_(i-1) e_(i-1), so the error dynamics is (3.31), A_back = diagonal + skew-symmetric part
    (Remark 3.4). (3.30) prints u without -g4 e4, while the last row of A_back in (3.31) needs
    it; the default follows (3.31) (coupling_weights[3] = 0 gives the printed u).

    As printed, in SI units, this law cannot be sampled: the pair -g3 e3 (in xd5) / +g3 e4 couples
    e3 [Pa] and e4 [m] through g3 = h3 sqrt(Ps - tanh(r x4) x3) ~ 3.3e13 1/s, a skew mode at
    ~3.3e13 rad/s (V = sum e_i^2 / 2 adds m^2 to Pa^2). The sampled loop diverges at any rate
    (spectral radius ~1e19 at 1 kHz). `coupling_weights` scales the four terms; with the g3 term
    at 0 the rest (g1 = 1, g2 = Ap/m, g4 = 1) are negligible beside the k_i and the law reduces
    numerically to PassivityHGO. The default stays as printed: no weight is given.
    """

    name = "backstepping_hgo"
    summary = "backstepping output feedback on a high-gain observer (rig A, position only)"
    equations = "(3.6), (3.10) observer; (3.30) with estimates as (3.35); (3.31)"
    Gains = BacksteppingHGOGains
    _backstepping = True


def closed_loop_matrix(cls: type[_HGOController[HG]], gains: HG, ctx: ControlContext) -> np.ndarray:
    """The sampled loop (nominal plant under ZOH, observer, Tustin derivatives, control law)
    linearised at rest, from finite differences of the controller's own step()."""
    p = ctx.model
    assert p is not None
    dt = ctx.dt_s
    M = np.zeros((6, 6))
    M[:5, :5] = linear_part(p)
    M[4, 5] = p.wn**2 * p.kv
    E = expm(M * dt)
    Ad, Bd = E[:5, :5], E[:5, 5]
    X4 = p.kv * ctx.current_limit_ma
    V4 = X4 * p.wn
    # state: plant x (5), observer x_hat (5), y_prev, u_prev, xd2..xd5 at k-1, their derivatives
    scale = (
        np.array(
            [1e-3, 1e-2, 1e5, X4, V4]
            + [1e-3, 1e-2, 1e5, X4, V4]
            + [1e-3, 1.0]
            + [1e-2, 1e5, X4, V4]
            + [1e1, 1e8, X4 * 1e3, V4 * 1e3]
        )
        * 1e-6
    )
    ctl = cls(gains, ControlContext(dt, math.inf, p))
    zero = RefSample(0.0, 0.0, 0.0, 0.0)
    n = scale.size
    T = np.zeros((n, n))
    for j in range(n):
        s = np.zeros(n)
        s[j] = scale[j]
        x = s[:5]
        ob = ctl.observer
        ob.x1, ob.x2, ob.x3, ob.x4, ob.x5 = (float(v) for v in s[5:10])
        ob._y_prev = float(s[10])
        ctl.u_prev = float(s[11])
        a2, a3, a4, a5, b2, b3, b4, b5 = (float(v) for v in s[12:20])
        ctl._prev, ctl._dots = (a2, a3, a4, a5), (b2, b3, b4, b5)
        meas = Measurement(float(x[0]), 0.0, 0.0, float(x[2]), math.nan, math.nan, 0.0)
        cmd = ctl.step(0.0, meas, zero)
        xn = Ad @ x + Bd * cmd.current_ma
        out = np.r_[
            xn, ob.x1, ob.x2, ob.x3, ob.x4, ob.x5, x[0], cmd.current_ma, ctl._prev, ctl._dots
        ]
        T[:, j] = out / scale[j]
    return T

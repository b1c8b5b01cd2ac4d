"""Chapter 3: passivity-based output feedback (3.28)/(3.35) and its backstepping variant (3.30),
both on the high-gain observer (3.6), position measured only (rig A, valve dynamics on)."""

from __future__ import annotations

import math
from typing import Any, ClassVar

import numpy as np
from pydantic import Field

from drivers.schema import Strict
from ehs_bench.controllers.base import Check, Command, ControlContext, Controller, Measurement
from ehs_bench.core.model import PlantParams
from ehs_bench.observers.ch3 import (
    BUTTERWORTH5,
    HighGainObserver,
    chain_coefficients,
    expm,
    linear_part,
    lyapunov,
    observer_gain,
    printed_gain_fit,
)
from ehs_bench.references import RefSample

__all__ = ["BacksteppingHGO", "BacksteppingHGOGains", "PassivityHGO", "PassivityHGOGains"]

_EPS_PRINTED = 1.0 / 258.87  # 1/eps from the printed l1 and l2 (Butterworth pattern), [s]


class _HGOGains(Strict):
    k1: float = Field(default=3000.0, description="e1 gain k1 (3.28) [1/s]; k_i > 0 (Lemma 3.1)")
    k2: float = Field(default=2500.0, description="e2 gain k2 (3.28) [1/s]; k_i > 0 (Lemma 3.1)")
    k3: float = Field(default=2300.0, description="e3 gain k3 (3.28) [1/s]; k_i > 0 (Lemma 3.1)")
    k4: float = Field(default=50.0, description="e4 gain k4 (3.28) [1/s]; k_i > 0 (Lemma 3.1)")
    k5: float = Field(default=100.0, description="e5 gain k5 (3.28) [1/s]; k_i > 0 (Lemma 3.1)")
    eps_s: float = Field(
        default=_EPS_PRINTED,
        gt=0,
        description="high-gain observer eps (3.9)-(3.10) [s]; default 1/258.87 s reproduces "
        "the printed l1, l2 with the Butterworth alpha",
    )
    alpha: list[float] = Field(
        default_factory=lambda: list(BUTTERWORTH5),
        min_length=5,
        max_length=5,
        description="observer polynomial det(sI - A_eta) = s^5 + alpha1 s^4 + ... + alpha5 "
        "(3.10), normalised by the chain entries (1, Ap/m, h3 sqrt(Ps), 1) [-]; default: "
        "5th-order Butterworth",
    )
    r: float = Field(
        default=1.0e6, gt=0, description="tanh(r x4) in place of sgn(x4) (3.2, Remark 3.1) [1/m]"
    )
    observer_substeps: int = Field(
        default=4,
        ge=1,
        le=50,
        description="observer substeps per control period: psi3 is re-evaluated and y "
        "interpolated at each [-]",
    )
    deriv_cutoff_hz: float = Field(
        default=250.0,
        gt=0,
        description="roll-off of the filtered Tustin derivatives of the virtual controls "
        "xd2, xd3, xd4, xd5 (section 3.7.2: Tustin) [Hz]",
    )
    g3_floor_frac: float = Field(
        default=0.05,
        gt=0,
        lt=1,
        description="Remark 3.2: Ps - tanh(r x4) x3 is floored at this fraction of Ps in g3, "
        "so g3 >= g3min = h3 sqrt(frac Ps); the checks use |x3| <= (1 - frac) Ps [-]",
    )


class PassivityHGOGains(_HGOGains):
    x5d_as_printed: bool = Field(
        default=False,
        description="xd5 = x5 + xd4' - k4 e4 as printed in (3.28)/(3.35); false: "
        "xd5 = xd4' - k4 e4 from the general law (3.22), which (3.23) and (3.29) need",
    )


class BacksteppingHGOGains(_HGOGains):
    coupling_weights: list[float] = Field(
        default_factory=lambda: [1.0, 1.0, 1.0, 1.0],
        min_length=4,
        max_length=4,
        description="weights rho on the backstepping terms -rho g1 e1 (xd3), -rho g2 e2 (xd4), "
        "-rho g3 e3 (xd5), -rho g4 e4 (u) of (3.30)/(3.31) [SI unit ratios]; 1 = as in (3.31), "
        "the printed u of (3.30) has the last at 0",
    )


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


class _HGOController(Controller):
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

    def __init__(self, gains: Any, ctx: ControlContext) -> None:
        if ctx.model is None:
            raise ValueError(f"{self.name} needs the nominal model (ctx.model)")
        p = ctx.model
        if not p.valve_dynamics:
            raise ValueError(
                f"{self.name} is designed on the five-state model (3.4): valve dynamics"
            )
        super().__init__(gains, ctx)

    def reset(self) -> None:
        g, p = self.gains, self.ctx.model
        assert p is not None
        self.observer = HighGainObserver(
            p, self.ctx.dt_s, g.eps_s, g.alpha, g.r, g.observer_substeps
        )
        T = self.ctx.dt_s
        tau = 1.0 / (2.0 * math.pi * g.deriv_cutoff_hz)
        self._da = (T - 2.0 * tau) / (T + 2.0 * tau)  # filtered Tustin, as estimators.py
        self._db = 2.0 / (T + 2.0 * tau)
        self._prev: tuple[float, float, float, float] | None = None  # xd2, xd3, xd4, xd5 at k-1
        self._dots = (0.0, 0.0, 0.0, 0.0)
        self.u_prev = 0.0  # applied (saturated) current over the last period [mA]
        self._w = tuple(getattr(g, "coupling_weights", (0.0, 0.0, 0.0, 0.0)))

    def step(self, t: float, meas: Measurement, ref: RefSample) -> Command:
        g = self.gains
        p = self.ctx.model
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
        elif g.x5d_as_printed:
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
    def checks(cls, gains: Any, ctx: ControlContext, x1_0: float, xd_0: float) -> list[Check]:
        return _checks(cls, gains, ctx)


class PassivityHGO(_HGOController):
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


class BacksteppingHGO(_HGOController):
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


# ------------------------------------------------------------------------------- checks
# The conditions of Lemma 3.1, Theorem 3.1 (3.11) and Theorem 3.3 (3.41) are quadratic-Lyapunov
# bounds whose numbers depend on the coordinates: in the dissertation's SI coordinates the
# chain entries of A_e's coupling and of A_eta span 1e-3 .. 3e13, so they are evaluated in
# stated scaled coordinates (and the SI figure is quoted). The compact set of Assumption 3.1 is
# |x3| <= (1 - g3_floor_frac) Ps (where the g3 floor of Remark 3.2 starts) and |x4| <= the spool
# travel at the current limit with the valve's step overshoot.

_X4T_MAX = 0.4477  # max over u of u sech(u)^2: bounds x4 d/dx4 tanh(r x4), independent of r


def _compact_set(p: PlantParams, gains: Any, limit_ma: float) -> tuple[float, float]:
    """(X3, X4): bounds on |x3| [Pa] and |x4| [m] (Assumption 3.1)."""
    X3 = (1.0 - gains.g3_floor_frac) * p.Ps
    overshoot = math.exp(-math.pi * p.zeta / math.sqrt(1.0 - p.zeta**2)) if p.zeta < 1 else 0.0
    return X3, p.kv * limit_ma * (1.0 + overshoot)


def _psi3_lipschitz(p: PlantParams, X3: float, X4: float) -> tuple[float, float]:
    """Bounds on |d psi3/d x3| and |d psi3/d x4| over the compact set (psi3 of (3.5))."""
    sPs, lo = math.sqrt(p.Ps), math.sqrt(p.Ps - X3)
    d3 = p.h3 * X4 / (2.0 * lo)
    d4 = p.h3 * max(sPs - lo, math.sqrt(p.Ps + X3) - sPs) + p.h3 * _X4T_MAX * X3 / (2.0 * lo)
    return d3, d4


def _gamma_delta(p: PlantParams, eps: float, d3: float, d4: float) -> float:
    """gamma_Delta(eps) of (3.15) in the balanced coordinates eta_bar = D^-1 eta, in which A_eta
    is the companion matrix of alpha: || |D^-1 M(eps) D| ||_2 with eps eta' = A_eta eta + M eta.

    With eta_i = x~_i / eps^(5-i) (3.9), Delta_i = eps^(i-4) delta_i: the printed Delta of
    (3.10) has these powers garbled; this is the scaling (3.9) gives.
    """
    c = chain_coefficients(p)
    d = np.array([1.0, 1 / c[0], 1 / (c[0] * c[1]), 1 / (c[0] * c[1] * c[2]), 1 / np.prod(c)])
    M = np.zeros((5, 5))
    M[1, 0], M[1, 1] = p.k / p.m * eps**2, p.b / p.m * eps  # delta2 = -(k x~1 + b x~2)/m
    M[2, 1], M[2, 2] = p.h1 * eps**2, (p.h2 + d3) * eps  # delta3, linear part and psi3 in x3
    M[2, 3] = d4  # psi3 in x4: eps^-1 delta3 with x~4 = eps eta4 is O(1), not O(eps)
    M[4, 3], M[4, 4] = p.wn**2 * eps**2, 2.0 * p.zeta * p.wn * eps  # delta5
    Mb = M / d[:, None] * d[None, :]
    return float(np.linalg.norm(Mb, 2))


def _eps_star(p: PlantParams, lam: float, d3: float, d4: float) -> float:
    """Largest eps with 2 lam gamma_Delta(eps) < 1 (0 if none): gamma_Delta grows with eps."""
    if 2.0 * lam * _gamma_delta(p, 1e-12, d3, d4) >= 1.0:
        return 0.0
    lo, hi = 1e-12, 1.0
    for _ in range(200):
        mid = math.sqrt(lo * hi)
        lo, hi = (mid, hi) if 2.0 * lam * _gamma_delta(p, mid, d3, d4) < 1.0 else (lo, mid)
    return lo


def _companion(alpha: Any) -> np.ndarray:
    A = np.zeros((5, 5))
    A[:, 0] = -np.asarray(alpha, dtype=float)
    A[:4, 1:] = np.eye(4)
    return A


def closed_loop_matrix(cls: type[_HGOController], gains: Any, ctx: ControlContext) -> np.ndarray:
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
        ctl._prev = tuple(float(v) for v in s[12:16])
        ctl._dots = tuple(float(v) for v in s[16:20])
        meas = Measurement(float(x[0]), 0.0, 0.0, float(x[2]), math.nan, math.nan, 0.0)
        cmd = ctl.step(0.0, meas, zero)
        xn = Ad @ x + Bd * cmd.current_ma
        out = np.r_[
            xn, ob.x1, ob.x2, ob.x3, ob.x4, ob.x5, x[0], cmd.current_ma, ctl._prev, ctl._dots
        ]
        T[:, j] = out / scale[j]
    return T


def _checks(cls: type[_HGOController], gains: Any, ctx: ControlContext) -> list[Check]:
    p = ctx.model
    if p is None or not p.valve_dynamics:
        return [Check("model", False, "needs the nominal five-state model (3.4)", True)]
    out: list[Check] = []
    X3, X4 = _compact_set(p, gains, ctx.current_limit_ma)
    c = chain_coefficients(p)
    ks = np.array([gains.k1, gains.k2, gains.k3, gains.k4, gains.k5])

    # Lemma 3.1: Pe Ae + Ae^T Pe = -I (3.33), ||Be|| <= gamma ||e|| (3.29), gamma < 1/(2 lmax)
    g3_max = p.h3 * math.sqrt(p.Ps + X3)
    g = np.array([c[0], c[1], g3_max, c[3]])  # g1, g2, g3 (bounded, Remark 3.2), g4 of (3.18)
    if np.all(ks > 0):
        lam_e = float(np.max(np.linalg.eigvalsh(lyapunov(np.diag(-ks)))))  # = 1/(2 min k)
        bound = 1.0 / (2.0 * lam_e)
        # scaled errors e_bar_i = e_i / s_i, s_(i+1)/s_i = min(k) / (2 g_i): gamma_s = min(k)/2
        ratios = ks.min() / (2.0 * g)
        gamma_s = float(np.max(g * ratios))
        out.append(
            Check(
                "Lemma 3.1: gamma < 1/(2 lambda_max(Pe))",
                gamma_s < bound,
                f"Pe = diag(1/(2 k_i)), 1/(2 lambda_max) = min k = {bound:g}; in SI units gamma = "
                f"max g_i = g3max = {float(np.max(g)):.3g} (fails by {float(np.max(g)) / bound:.1g}"
                f"x); the cascade (3.29) is triangular, so with e_bar_i = e_i/s_i, s_(i+1)/s_i = "
                f"{', '.join(f'{v:.3g}' for v in ratios)}, gamma = {gamma_s:g} < {bound:g}",
                True,
            )
        )
    else:
        out.append(
            Check(
                "Lemma 3.1: gamma < 1/(2 lambda_max(Pe))",
                False,
                f"A_e = diag(-k) is not Hurwitz: k = {ks.tolist()}; (3.33) has no Pe > 0",
                True,
            )
        )

    # A_eta Hurwitz (3.10): the observer design itself
    alpha = np.asarray(gains.alpha, dtype=float)
    roots = np.roots(np.r_[1.0, alpha])
    L = observer_gain(p, gains.eps_s, alpha)
    fit = printed_gain_fit(p)
    hurwitz = bool(np.all(roots.real < 0))
    out.append(
        Check(
            "(3.10): A_eta Hurwitz",
            hurwitz,
            f"roots of s^5 + alpha: max Re = {roots.real.max():.3g}; L = "
            f"[{', '.join(f'{v:.5g}' for v in L)}] at eps = {gains.eps_s:.4g} s (printed l1..l4 "
            f"= 837.7153, 3.5088e5, 8.5148e10, 0.3188: Butterworth 1/eps = "
            f"{', '.join(f'{v:.1f}' for v in fit.values())} rad/s)",
            True,
        )
    )
    if not hurwitz:
        return out

    # The observer as implemented: F - L C Hurwitz and its exact discretisation stable at dt
    obs = HighGainObserver(p, ctx.dt_s, gains.eps_s, alpha, gains.r, gains.observer_substeps)
    ev = np.linalg.eigvals(obs.error_matrix())
    rho_obs = obs.spectral_radius()
    d3, d4 = _psi3_lipschitz(p, X3, X4)
    worst = -math.inf
    for x3 in (-X3, 0.0, X3):
        for x4 in (-X4, -1.0 / gains.r, 0.0, 1.0 / gains.r, X4):
            J = obs.error_matrix()
            t = math.tanh(gains.r * x4)
            dp = p.Ps - t * x3
            sq = math.sqrt(dp)
            dt_dx4 = gains.r / math.cosh(gains.r * x4) ** 2
            J[2, 2] += -p.h3 * t * x4 / (2 * sq)  # d psi3 / d x3
            J[2, 3] += p.h3 * (sq - math.sqrt(p.Ps)) - p.h3 * x4 * dt_dx4 * x3 / (2 * sq)
            worst = max(worst, float(np.max(np.linalg.eigvals(J).real)))
    out.append(
        Check(
            "observer (3.6) stable: F - L C Hurwitz, discrete at dt",
            bool(np.all(ev.real < 0) and rho_obs < 1.0),
            f"F - L C (linear part of (3.8) with k, b, h1, h2, wn, zeta): max Re = "
            f"{ev.real.max():.4g} 1/s, slowest |Re| {np.min(np.abs(ev.real)):.4g} 1/s at "
            f"{abs(ev[np.argmin(np.abs(ev.real))].imag):.0f} rad/s (the oil column); exact "
            f"discretisation at dt = {ctx.dt_s:g} s: spectral radius {rho_obs:.6f}; with psi3 "
            f"linearised over |x3| <= {X3:.3g}, |x4| <= {X4:.3g}: max Re = {worst:.4g} 1/s",
            True,
        )
    )

    # Theorem 3.1 (3.11), balanced coordinates
    lam_eta = float(np.max(np.linalg.eigvalsh(lyapunov(_companion(alpha)))))
    gam = _gamma_delta(p, gains.eps_s, d3, d4)
    eps_star = _eps_star(p, lam_eta, d3, d4)
    out.append(
        Check(
            "Theorem 3.1 (3.11): eps < 1/(2 lambda_max(P_eta) gamma_Delta)",
            2.0 * lam_eta * gam < 1.0,
            f"in the SI coordinates of (3.9) P_eta is too ill-conditioned to mean anything; in "
            f"balanced ones (A_eta = companion of alpha) lambda_max(P_eta) = {lam_eta:.4g}, "
            f"gamma_Delta(eps = {gains.eps_s:.4g}) = {gam:.4g}, 2 lambda gamma = "
            f"{2 * lam_eta * gam:.4g} (< 1 needed); "
            + (
                f"holds for eps < {eps_star:.3g} s"
                if eps_star > 0.0
                else f"no eps satisfies it: the x4-dependence of psi3, |d psi3/dx4| / "
                f"(h3 sqrt(Ps)) <= {d4 / c[2]:.3g} over the compact set, is O(1) in eps"
            )
            + "; sufficient only",
            False,
        )
    )

    # Theorem 3.3 (3.41): eps_bar = min(T1/(2 T1 T3 + T2^2), 1/(2 T3))
    T3 = lam_eta * gam / gains.eps_s
    out.append(
        Check(
            "Theorem 3.3 (3.41): eps < eps_bar",
            False,
            f"T1 = 1 - 2 lambda_max(Pe) gamma -> 1 in the scaled coordinates of Lemma 3.1; T3 = "
            f"lambda_max(P_eta) gamma_Delta / eps = {T3:.4g} 1/s; T2 = 2 ||Pe|| gamma_xi needs "
            f"gamma_xi of (3.50), which the text shows only to exist, so eps_bar <= 1/(2 T3) = "
            f"{1 / (2 * T3):.3g} s vs eps = {gains.eps_s:.4g} s: "
            + (
                "not established"
                if gains.eps_s < 1 / (2 * T3)
                else "the bound already excludes eps"
            )
            + " (existence-only; sufficient only)",
            False,
        )
    )

    # the sampled loop, linearised at rest on the nominal plant
    ev_cl = np.linalg.eigvals(closed_loop_matrix(cls, gains, ctx))
    i = int(np.argmax(np.abs(ev_cl)))
    rho_cl = float(abs(ev_cl[i]))
    s_cl = complex(np.log(complex(ev_cl[i]))) / ctx.dt_s
    out.append(
        Check(
            "sampled closed loop at dt, linearised at rest: spectral radius < 1",
            rho_cl < 1.0,
            f"nominal plant (ZOH) + observer + Tustin derivatives + control law at dt = "
            f"{ctx.dt_s:g} s: spectral radius {rho_cl:.6g} (mode at {abs(s_cl.imag):.0f} rad/s "
            f"as sampled, growth {s_cl.real:.3g} 1/s); not a condition of the dissertation, whose "
            f"analysis ignores sampling",
            False,
        )
    )
    return out

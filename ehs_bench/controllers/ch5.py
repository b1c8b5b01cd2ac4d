"""Chapter 5: backstepping on the three-state model (5.5), with a barrier Lyapunov function
(BLF, Theorem 5.2, (5.17)) or a control Lyapunov function (CLF, (5.35)), without a
disturbance observer, with the HGDOB (5.10)-(5.11), or with the plain DOB (5.8).

Full state feedback as on rig B: x1 from the LVDT, x2 by differentiating x1, x3 = PL = PA - PB
from the two pressure transducers.

Implementation choices common to all four (the dissertation is continuous-time):

- x2: the dissertation differentiates the position "using the forward Euler method" at 1 kHz
  (section 5.5.2), i.e. (x1_k - x1_k-1)/T. That is the Tustin rule s/(tau s + 1) with
  tau = T/2, so the default `velocity_cutoff_hz` = 1000/pi = 318.3 Hz reproduces it exactly
  at 1 kHz and keeps the same filter at 2 and 5 kHz, so that a rate study changes only the
  sampling. null gives the Euler difference at the running rate instead (at 5 kHz with the
  12-bit LVDT its quantisation noise saturates the valve).
- alpha1' and alpha2' are backward differences of the virtual controls over one control
  period (Remark 5.3: "forward Euler"); 0 on the first sample. `alpha_dot_cutoff_hz` swaps
  them for filtered Tustin derivatives (not the dissertation's; useful at high rates with
  noise, where a one-period difference of alpha2 multiplies the noise by 1/T). yd and its
  derivatives are analytic (RefSample).
- z3 and alpha2 are implemented as printed: alpha2 contains -(g2 - 1) yd''/g2 and
  z3 = x3 - yd'' - alpha2 subtracts an acceleration from a pressure. This is the same as the
  dimensionally clean form with the desired load pressure P_d = alpha2 + yd''
  = (-f2 - k2 z2 + yd'' + alpha1' - [barrier term] - d2_hat)/g2 and z3 = x3 - P_d, because
  u uses yd''' + alpha2' = P_d' (the yd'' terms cancel in z2', PAPER_NOTES trap 3). P_d is
  logged as `p_des`.
- sgn(u) inside g3 = h3 kv sqrt(Ps - sgn(u) x3) (5.5) is resolved exactly: g3 > 0, so
  sgn(u) = sgn(N) for u = N / g3, N the bracket of (5.17)/(5.35). The root's argument is
  floored at `pressure_floor_pa` so that g3 never vanishes when |x3| reaches Ps.
- BLF only: the barrier is undefined for |z1| >= kb. A sampled loop can step over it, so
  z1 in alpha1 and in z1/(kb^2 - z1^2) is clamped to +-(1 - barrier_margin) kb there
  (internal `barrier_clamped` = 1 on such a cycle). The theorem's guarantee is void then.
- The observers are fed the previous command clamped to the current limit, i.e. the current
  the valve actually held over the last period (the runner saturates after the controller).
"""

from __future__ import annotations

import math
from typing import ClassVar, Protocol, TypeVar

from pydantic import Field

from drivers.schema import Strict
from ehs_bench.controllers.base import Check, Command, ControlContext, Controller, Measurement
from ehs_bench.core.model import PlantParams
from ehs_bench.estimators import TustinDifferentiator
from ehs_bench.observers.ch5 import DifferentiatingDOB, HighGainDOB
from ehs_bench.references import RefSample

__all__ = [
    "BLF",
    "BLFDOB",
    "BLFDOBGains",
    "BLFGains",
    "BLFHGDOB",
    "BLFHGDOBGains",
    "CLF",
    "CLFGains",
]


EULER_1KHZ_HZ = 1000.0 / math.pi
"""Tustin s/(tau s + 1) with tau = T/2 is the backward difference (x_k - x_k-1)/T; at the
dissertation's 1 kHz that is a cutoff of 1/(pi T) = 318.3 Hz."""


# -- gains ------------------------------------------------------------------------------------
class CLFGains(Strict):
    """Gains of the CLF backstepping law (5.35); k1..k3 as printed in section 5.5."""

    k1: float = Field(default=130.0, gt=0, description="z1 gain [1/s]: alpha1 = -k1 z1 in (5.35)")
    k2: float = Field(default=700.0, gt=0, description="z2 gain [1/s] (5.35)")
    k3: float = Field(default=130.0, gt=0, description="z3 gain [1/s] (5.35)")
    velocity_cutoff_hz: float | None = Field(
        default=EULER_1KHZ_HZ,
        gt=0,
        description="roll-off of the filtered Tustin derivative that gives x2 from the LVDT "
        "[Hz]; the default 1000/pi is the dissertation's forward-Euler difference at its "
        "1 kHz, held at other rates; null: the Euler difference at the running rate",
    )
    alpha_dot_cutoff_hz: float | None = Field(
        default=None,
        gt=0,
        description="null: alpha1', alpha2' as backward differences over one period "
        "(Remark 5.3); a value: filtered Tustin derivatives with this roll-off [Hz] instead",
    )
    pressure_floor_pa: float = Field(
        default=1.0e5,
        gt=0,
        description="floor on Ps - sgn(u) x3 under the root of g3 [Pa] (keeps g3 > 0)",
    )


class BLFGains(CLFGains):
    """Gains of the BLF backstepping law (5.17), Theorem 5.2; printed values of section 5.5."""

    k1: float = Field(
        default=130.0,
        gt=0,
        description="z1 gain [1/(m^2 s)]: alpha1 = -(kb^2 - z1^2) k1 z1 in (5.17)",
    )
    k2: float = Field(default=700.0, gt=0, description="z2 gain [1/s] (5.17)")
    k3: float = Field(default=130.0, gt=0, description="z3 gain [1/s] (5.17)")
    kb: float = Field(
        default=1.0e-3, gt=0, description="tracking error bound |z1| < kb of the barrier [m]"
    )
    barrier_margin: float = Field(
        default=1.0e-3,
        gt=0,
        lt=1,
        description="if a sample lands at |z1| >= kb, z1 is clamped to (1 - margin) kb in "
        "the barrier terms [-]",
    )


class _DOBGains(BLFGains):
    """(5.17) with a disturbance observer: its time constants (each subclass says which)."""

    eps2: float = Field(default=6.7e-4, gt=0, description="observer time constant for d2 [s]")
    eps3: float = Field(default=1.0e-3, gt=0, description="observer time constant for d3 [s]")


class BLFHGDOBGains(_DOBGains):
    """(5.17) with the HGDOB (5.10)-(5.11); observer gains as printed in section 5.5."""

    eps2: float = Field(default=6.7e-4, gt=0, description="HGDOB time constant for d2 [s] (5.11)")
    eps3: float = Field(default=1.0e-3, gt=0, description="HGDOB time constant for d3 [s] (5.11)")


class BLFDOBGains(_DOBGains):
    """(5.17) with the plain DOB (5.8); eps as for the HGDOB (section 5.5, cases 5-6)."""

    eps2: float = Field(default=6.7e-4, gt=0, description="DOB time constant for d2 [s] (5.8)")
    eps3: float = Field(default=1.0e-3, gt=0, description="DOB time constant for d3 [s] (5.8)")
    dob_cutoff_hz: float | None = Field(
        default=None,
        gt=0,
        description="how the DOB gets x2' and x3': null, the backward difference over one "
        "period (the dissertation's forward-Euler derivative, section 5.5.2); a value, a "
        "filtered Tustin derivative with this roll-off [Hz] (not the dissertation's)",
    )


def _cutoff(cutoff_hz: float | None, dt_s: float) -> float:
    """A differentiator cutoff; None: tau = T/2, for which Tustin is the backward difference."""
    return 1.0 / (math.pi * dt_s) if cutoff_hz is None else cutoff_hz


# -- the laws ---------------------------------------------------------------------------------
_INTERNALS = (
    "x2_hat",  # velocity estimate [m/s]
    "z1",  # x1 - yd [m]
    "z2",  # [m/s]
    "z3",  # [Pa] (as printed: x3 - yd'' - alpha2)
    "alpha1",  # [m/s]
    "alpha2",  # as printed in (5.17)/(5.35)
    "alpha1_dot",  # backward difference [m/s^2]
    "alpha2_dot",  # backward difference
    "p_des",  # alpha2 + yd'': desired load pressure [Pa]
    "d2_hat",  # [m/s^2]
    "d3_hat",  # [Pa/s]
    "g3",  # h3 kv sqrt(Ps - sgn(u) x3) [Pa/(s mA)]
    "barrier_clamped",  # 1 when |z1| >= kb was clamped (BLF only)
)


class _Observer(Protocol):
    """What the law needs of a disturbance observer (HighGainDOB, DifferentiatingDOB)."""

    def reset(self) -> None: ...

    def step(self, x1: float, x2: float, x3: float, u_ma: float) -> tuple[float, float]: ...


BG = TypeVar("BG", bound=CLFGains)
DG = TypeVar("DG", bound=_DOBGains)


class _Backstepping(Controller[BG]):
    """The shared sequence of (5.17)/(5.35); subclasses pick the barrier and the observer."""

    barrier: ClassVar[bool] = True
    needs = ("position_m", "load_pressure_pa")
    internal_names = _INTERNALS
    needs_model = True

    def __init__(self, gains: BG, ctx: ControlContext) -> None:
        if ctx.model is None:
            raise ValueError(f"{self.name} is model-based: the context has no model")
        self._vel = TustinDifferentiator(ctx.dt_s, _cutoff(gains.velocity_cutoff_hz, ctx.dt_s))
        self._obs = self._make_observer(gains, ctx.dt_s, ctx.model)
        fc = gains.alpha_dot_cutoff_hz
        self._da1 = None if fc is None else TustinDifferentiator(ctx.dt_s, fc)
        self._da2 = None if fc is None else TustinDifferentiator(ctx.dt_s, fc)
        super().__init__(gains, ctx)
        p = ctx.model
        g = gains
        # constants of (5.5) from the nominal model
        self._k_m, self._b_m, self._g2 = p.k / p.m, p.b / p.m, p.Ap / p.m
        self._h1, self._h2, self._h3kv, self._Ps = p.h1, p.h2, p.h3 * p.kv, p.Ps
        self._inv_dt = 1.0 / ctx.dt_s
        self._limit = ctx.current_limit_ma
        self._k1, self._k2, self._k3 = g.k1, g.k2, g.k3
        self._floor = g.pressure_floor_pa
        if self.barrier:
            assert isinstance(g, BLFGains), "a barrier law takes BLFGains (kb)"
            self._kb2 = g.kb * g.kb
            self._z1_max = (1.0 - g.barrier_margin) * g.kb

    def _make_observer(self, gains: BG, dt_s: float, model: PlantParams) -> _Observer | None:
        return None

    def _rate(self, filtered: TustinDifferentiator | None, value: float, last: float) -> float:
        """alpha_i' of a virtual control: Remark 5.3's backward difference over one period (0
        on the first sample), or the filtered derivative when `alpha_dot_cutoff_hz` is set."""
        if filtered is not None:
            return filtered.step(value)
        return 0.0 if self._first else (value - last) * self._inv_dt

    def reset(self) -> None:
        self._vel.reset()
        if self._obs is not None:
            self._obs.reset()
        for d in (self._da1, self._da2):
            if d is not None:
                d.reset()
        self._first = True
        self._alpha1 = 0.0
        self._alpha2 = 0.0
        self._u = 0.0  # last command as sent (before saturation)

    def step(self, t: float, meas: Measurement, ref: RefSample) -> Command:
        x1 = meas.position_m
        x3 = meas.load_pressure_pa  # PL = PA - PB
        x2 = self._vel.step(x1)  # velocity by differentiating position
        limit = self._limit
        u_prev = self._u
        u_prev = limit if u_prev > limit else -limit if u_prev < -limit else u_prev
        obs = self._obs
        if obs is not None:
            d2_hat, d3_hat = obs.step(x1, x2, x3, u_prev)  # (5.10)-(5.11) or (5.8)
        else:
            d2_hat = d3_hat = 0.0  # w/o observer
        yd, yd1, yd2, yd3 = ref.x, ref.v, ref.a, ref.j
        g2 = self._g2
        k1 = self._k1
        z1 = x1 - yd  # (5.17) z1 = x1 - yd
        clamped = 0.0
        if self.barrier:
            z1b = z1
            if z1b > self._z1_max:
                z1b, clamped = self._z1_max, 1.0
            elif z1b < -self._z1_max:
                z1b, clamped = -self._z1_max, 1.0
            den = self._kb2 - z1b * z1b
            alpha1 = -den * k1 * z1b  # (5.17) alpha1 = -(kb^2 - z1^2) k1 z1
            bar = z1b / den  # (5.17) z1 / (kb^2 - z1^2)
        else:
            alpha1 = -k1 * z1  # (5.35) alpha1 = -k1 z1
            bar = z1  # (5.35) the CLF cross term z1
        alpha1_dot = self._rate(self._da1, alpha1, self._alpha1)
        z2 = x2 - yd1 - alpha1  # (5.17) z2 = x2 - yd' - alpha1
        f2 = -self._k_m * x1 - self._b_m * x2  # (5.5) f2 = -(k x1 + b x2)/m
        alpha2 = (
            -f2 - self._k2 * z2 - (g2 - 1.0) * yd2 + alpha1_dot - bar - d2_hat
        ) / g2  # (5.17) / (5.35) with d2_hat = 0
        alpha2_dot = self._rate(self._da2, alpha2, self._alpha2)
        z3 = x3 - yd2 - alpha2  # (5.17) z3 = x3 - yd'' - alpha2
        f3 = -self._h1 * x2 - self._h2 * x3  # (5.5) f3 = -h1 x2 - h2 x3
        num = -f3 - d3_hat + yd3 + alpha2_dot - self._k3 * z3 - g2 * z2  # (5.17) bracket of u
        dp = self._Ps - x3 if num >= 0.0 else self._Ps + x3  # Ps - sgn(u) x3, sgn(u) = sgn(num)
        g3 = self._h3kv * math.sqrt(dp if dp > self._floor else self._floor)  # (5.5) g3
        u = num / g3  # (5.17) / (5.35) u = bracket / g3
        self._first = False
        self._alpha1, self._alpha2, self._u = alpha1, alpha2, u
        return Command(
            u,
            (
                x2,
                z1,
                z2,
                z3,
                alpha1,
                alpha2,
                alpha1_dot,
                alpha2_dot,
                alpha2 + yd2,
                d2_hat,
                d3_hat,
                g3,
                clamped,
            ),
        )

    # -- conditions ---------------------------------------------------------------------------
    @classmethod
    def _positive(cls, gains: CLFGains) -> list[Check]:
        return [
            Check(
                f"Theorem 5.2: k{i} > 0",
                getattr(gains, f"k{i}") > 0,
                f"k{i} = {getattr(gains, f'k{i}'):g}",
            )
            for i in (1, 2, 3)
        ]

    @classmethod
    def _barrier_start(cls, gains: BLFGains, x1_0: float, xd_0: float) -> Check:
        z1_0 = x1_0 - xd_0
        return Check(
            "Theorem 5.2: |z1(0)| < kb",
            abs(z1_0) < gains.kb,
            f"|z1(0)| = |{x1_0:g} - {xd_0:g}| m = {abs(z1_0):.4g} m "
            f"{'<' if abs(z1_0) < gains.kb else '>='} kb = {gains.kb:g} m",
        )

    @classmethod
    def _observer_gains(cls, gains: _DOBGains) -> list[Check]:
        out = []
        for i in (2, 3):
            eps, k = getattr(gains, f"eps{i}"), getattr(gains, f"k{i}")
            lam = 1.0 / eps - 1.0 / (4.0 * k)
            out.append(
                Check(
                    f"Theorem 5.2: eps{i} < 4 k{i}",
                    eps < 4.0 * k,
                    f"eps{i} = {eps:.4g} {'<' if eps < 4 * k else '>='} 4 k{i} = {4 * k:.4g} "
                    f"(lambda{i} = 1/eps{i} - 1/(4 k{i}) = {lam:.4g} must be > 0)",
                )
            )
        return out


class CLF(_Backstepping[CLFGains]):
    """CLF backstepping without observer, (5.35): the dissertation's first comparison law.

    alpha1 = -k1 z1, alpha2 = (-f2 - k2 z2 - z1 - (g2 - 1) yd'' + alpha1')/g2,
    u = (-f3 - k3 z3 - g2 z2 + yd''' + alpha2')/g3. k1 is a plain gain here, unlike (5.17).
    """

    name = "clf"
    summary = "CLF backstepping without disturbance observer (ch. 5 comparison)"
    equations = "(5.35); model (5.5); Remark 5.3 for alpha1', alpha2'"
    Gains = CLFGains
    barrier = False

    @classmethod
    def checks(cls, gains: CLFGains, ctx: ControlContext, x1_0: float, xd_0: float) -> list[Check]:
        """Only the positivity of k1..k3 applies: (5.35) has no barrier and no observer."""
        return cls._positive(gains)


class BLF(_Backstepping[BLFGains]):
    """BLF backstepping (5.17) without observer: d2_hat = d3_hat = 0."""

    name = "blf"
    summary = "BLF backstepping (Theorem 5.2) without disturbance observer"
    equations = "(5.17) with d2_hat = d3_hat = 0; model (5.5); Remark 5.3"
    Gains = BLFGains

    @classmethod
    def checks(cls, gains: BLFGains, ctx: ControlContext, x1_0: float, xd_0: float) -> list[Check]:
        """|z1(0)| < kb and k1..k3 > 0; the eps conditions concern the observer it lacks."""
        return [cls._barrier_start(gains, x1_0, xd_0), *cls._positive(gains)]


class _ObservedBLF(_Backstepping[DG]):
    """(5.17) with a disturbance observer; the conditions of Theorem 5.2 on its gains."""

    @classmethod
    def checks(cls, gains: DG, ctx: ControlContext, x1_0: float, xd_0: float) -> list[Check]:
        """Theorem 5.2: |z1(0)| < kb, eps_i < 4 k_i (i = 2, 3), and k1..k3 > 0."""
        return [
            cls._barrier_start(gains, x1_0, xd_0),
            *cls._observer_gains(gains),
            *cls._positive(gains),
        ]


class BLFHGDOB(_ObservedBLF[BLFHGDOBGains]):
    """The proposed law: BLF backstepping (5.17) with the HGDOB (5.10)-(5.11)."""

    name = "blf_hgdob"
    summary = "BLF backstepping with the high-gain disturbance observer (proposed, ch. 5)"
    equations = "(5.17) with HGDOB (5.10)-(5.11); Theorem 5.2; Remark 5.3"
    Gains = BLFHGDOBGains

    def _make_observer(self, gains: BLFHGDOBGains, dt_s: float, model: PlantParams) -> HighGainDOB:
        return HighGainDOB(model, dt_s, gains.eps2, gains.eps3, gains.pressure_floor_pa)


class BLFDOB(_ObservedBLF[BLFDOBGains]):
    """BLF backstepping (5.17) with the plain DOB (5.8), which differentiates the states.

    The DOB's derivatives of x2 and x3 are, by default, backward differences over one control
    period: the text forms its derivatives "using the forward Euler method" (section 5.5.2).
    Sampled that way, (5.8) is the HGDOB's filter (ehs_bench.observers.ch5; only the hold of
    phi differs), so the ripple claims of cases 5-6 rest on the differentiator alone.
    `dob_cutoff_hz` puts a filtered Tustin derivative in its place; `reproduce` runs two such
    variants as sensitivity rows. (A 1000 Hz roll-off at a 1 kHz rate lies above Nyquist: its
    pole at z = -0.52 rings, 2.2x the backward difference's noise; at 5 kHz it smooths.)
    """

    name = "blf_dob"
    summary = "BLF backstepping with the differentiating DOB (5.8) (ch. 5 cases 5-6)"
    equations = "(5.17) with DOB (5.8); Theorem 5.2 conditions as for the HGDOB; Remark 5.3"
    Gains = BLFDOBGains

    def _make_observer(
        self, gains: BLFDOBGains, dt_s: float, model: PlantParams
    ) -> DifferentiatingDOB:
        return DifferentiatingDOB(
            model,
            dt_s,
            gains.eps2,
            gains.eps3,
            _cutoff(gains.dob_cutoff_hz, dt_s),
            gains.pressure_floor_pa,
        )

"""The two-chamber plant of Won (2015), (2.19)-(2.22), (2.26), as a pure block beside (2.39).

Chamber pressures PA and PB with position-dependent volumes (2.19) VA = VA0 + AA x1 and
VB = VB0 - AB x1 (AA = Ap; AB = area_ratio x AA, 1 for the dissertation's double-rod cylinder),
the metering-edge flows of (2.6)/(2.7) from Ps and Pr by the spool's sign, internal leakage
Cil (PA - PB) and external leakage Cel (P - Pr) from each chamber to return (2.18), and the
continuity equations (2.21):

    PA' = beta_e/VA (QA - AA x2 - Cil (PA - PB) - Cel (PA - Pr))
    PB' = beta_e/VB (-QB + AB x2 + Cil (PA - PB) - Cel (PB - Pr))
    m x2' = -k x1 - b x2 + AA PA - AB PB - FF - FL                        (2.28)

with QA the flow into A and QB the flow out of B (2.7): for x4 > 0 (P->A, B->T)
QA = Kq x4 ssqrt(Ps - PA), QB = Kq x4 ssqrt(PB - Pr); for x4 < 0 (A->T, P->B)
QA = Kq x4 ssqrt(PA - Pr), QB = Kq x4 ssqrt(Ps - PB); Kq = Cd w sqrt(2/rho) and
ssqrt(d) = sgn(d) sqrt(|d|) (a reversed drop reverses the flow). (2.7)'s "sgn(x4)" before
each root is read as the unit step (1 for x4 > 0, else 0): with (2.8)'s -1 the x4 < 0 branch
would subtract the supply edge's flow, which no valve does.

The hydraulic constants come from the (possibly `plant_scale`d) lumped PlantParams, so a
scaled h1, h2 or h3 scales this plant as it scales (2.39): beta_e = h1 Vt/(4 Ap), the total
leakage Ctl = Cil + Cel/2 = h2 Ap/h1 split as the physical block splits it, Cd w/sqrt(rho) =
h3 Ap/h1. With VA0 = VB0 = Vt/2 and AB = AA, at centre and with PA + PB = Ps + Pt (Pt the
return the edges see, `ChamberParams.return_pa`: (2.10) with the return's pressure),
PA' - PB' is (2.39)'s x3' exactly, with (2.39)'s Ps read as Ps - Pt (the dissertation's
Ps = Ppump - Pr under (2.8)); away from the centre the volumes differ and the two models part
(tests/test_plant_two_chamber.py).

Cavitation: a chamber's state is its fluid content expressed as a pressure, pA (pB); the
pressure it exerts is PA = g(pA), with g(p) = p above floor + band and
g(p) = floor + band exp((p - floor - band)/band) below (C1 at the join). So PA > floor always
(the exponential reaches the floor only as the content goes to minus infinity, i.e. a chamber
that keeps expanding with no inflow fills with vapour at the floor pressure), and a state
below the knee carries the vapour volume, VA (PA - pA)/beta_e, which an inflow must refill
before the pressure rises again: mass is kept, not clamped. It is the
bulk modulus falling linearly to zero over the band, beta(P) = beta_e (P - floor)/band, as
entrained air and vapour make it. A sealed chamber's content is then a function of x1 alone,
so is its force: the chamber is a conservative spring, and no cycle of motion gains energy
(a clamp of P after each step would forget the vapour and make the force history-dependent).
Integrated in the content, the band adds no stiffness (dP/dp = g' <= 1), where beta(P) as a
state equation would be stiff near the floor.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from ehs_bench.core.model import PlantParams
from sim_target.plant import ConstantLoad, LoadForce, _no_load, friction_force, load_at

__all__ = [
    "ChamberHydraulics",
    "ChamberParams",
    "ChamberState",
    "TwoChamberPlant",
    "cavitation_pressure",
]

ChamberState = tuple[float, float, float, float, float, float]
"""(x1 [m], x2 [m/s], pA [Pa], pB [Pa], x4 spool [m], x5 spool velocity [m/s]); pA, pB are the
chambers' content states (`TwoChamberPlant.pressures` gives the pressures)."""


@dataclass(frozen=True, slots=True)
class ChamberParams:
    """The two-chamber model's data beyond PlantParams (SI units)."""

    Vt: float  # total trapped volume of (2.39) [m^3] (beta_e = h1 Vt/(4 Ap))
    VA0: float  # chamber A volume at x1 = 0 [m^3] (2.19)
    VB0: float  # chamber B volume at x1 = 0 [m^3] (2.19)
    area_ratio: float = 1.0  # AB/AA; AA = Ap
    Pr: float = 0.0  # return pressure [Pa]
    external_share: float = 0.0  # (Cel/2)/Ctl of the physical data: how Ctl splits
    floor_pa: float = 1.0e4  # cavitation floor [Pa]
    band_pa: float = 1.0e5  # width over which beta falls to 0 at the floor [Pa]

    def __post_init__(self) -> None:
        for name in ("Vt", "VA0", "VB0", "area_ratio", "band_pa"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"chambers.{name} must be > 0, got {getattr(self, name)}")
        if not 0.0 <= self.external_share <= 1.0:
            raise ValueError(f"external_share must be in [0, 1], got {self.external_share}")
        if not (self.floor_pa >= 0.0 and self.Pr >= 0.0):
            raise ValueError(
                f"chambers: floor_pa and Pr must be >= 0, got {self.floor_pa}, {self.Pr}"
            )

    def return_pa(self) -> float:
        """The return pressure the edges and the external leakage see: max(Pr, floor). A
        return line below the cavitation floor would cavitate as a chamber does; without this
        a chamber vented to Pr = 0 would keep draining through sqrt(PA - Pr) at PA = floor,
        its content (the vapour volume) growing while the piston stands still."""
        return max(self.Pr, self.floor_pa)

    def check_supply(self, p: PlantParams) -> None:
        """The configured supply above the cavitation floor (checked on the rig file only: a
        supply-loss fault may take Ps below it, and the edges' flow then reverses)."""
        if not self.floor_pa < p.Ps:
            raise ValueError(f"chambers: the cavitation floor {self.floor_pa} is not below Ps")

    def check_stroke(self, p: PlantParams) -> None:
        """Both volumes positive over the whole stroke [stroke_min_m, stroke_max_m]."""
        AA, AB = p.Ap, self.area_ratio * p.Ap
        va = self.VA0 + AA * p.stroke_min_m
        vb = self.VB0 - AB * p.stroke_max_m
        if not va > 0.0:
            raise ValueError(
                f"chambers.VA0: chamber A is empty before the retracted stop: VA0 + AA x1 = "
                f"{va:.3g} m^3 at x1 = {p.stroke_min_m} m"
            )
        if not vb > 0.0:
            raise ValueError(
                f"chambers.VB0: chamber B is empty before the extended stop: VB0 - AB x1 = "
                f"{vb:.3g} m^3 at x1 = {p.stroke_max_m} m"
            )


@dataclass(frozen=True, slots=True)
class ChamberHydraulics:
    """The constants the right-hand side uses, from PlantParams and ChamberParams."""

    beta_e: float
    AA: float
    AB: float
    Cil: float
    Cel: float
    Kq: float  # Cd w sqrt(2/rho) [m^2 sqrt(m^3/kg)]

    @classmethod
    def of(cls, p: PlantParams, c: ChamberParams) -> ChamberHydraulics:
        beta_e = p.h1 * c.Vt / (4.0 * p.Ap)  # h1 = 4 beta_e Ap/Vt
        Ctl = p.h2 * p.Ap / p.h1  # h2 = 4 beta_e Ctl/Vt, Ctl = Cil + Cel/2 (2.27)
        cd_w_rho = p.h3 * p.Ap / p.h1  # h3 = 4 beta_e Cd w/(Vt sqrt(rho))
        return cls(
            beta_e=beta_e,
            AA=p.Ap,
            AB=c.area_ratio * p.Ap,
            Cil=(1.0 - c.external_share) * Ctl,
            Cel=2.0 * c.external_share * Ctl,
            Kq=math.sqrt(2.0) * cd_w_rho,
        )


def cavitation_pressure(content: float, floor: float, band: float) -> float:
    """g(p): the content state itself above floor + band, below it floor + band
    exp((p - floor - band)/band) (module docstring) [Pa]."""
    knee = floor + band
    if content >= knee:
        return content
    return floor + band * math.exp((content - knee) / band)


_Stepper = Callable[[ChamberState, float, float, float, int], ChamberState]


class TwoChamberPlant:
    """(2.19)-(2.22), (2.26) with (2.28), smoothed Coulomb friction, a load and hard end
    stops, stepped by classical RK4 (`advance`). The same interface as `Plant`, with the
    6-tuple `ChamberState`; `truth_state` maps it to (2.39)'s (x1, x2, PL, x4, x5)."""

    __slots__ = ("params", "chambers", "load", "integrator", "_h", "_rhs", "_step")

    def __init__(
        self, params: PlantParams, chambers: ChamberParams, load: LoadForce | None = None
    ) -> None:
        chambers.check_stroke(params)
        self.params = params
        self.chambers = chambers
        self.load = load
        self.integrator = "rk4"
        self._h = ChamberHydraulics.of(params, chambers)
        self._rhs, self._step = _make_rk4(params, chambers, self._h, load)

    def initial_state(self, x1: float = 0.0) -> ChamberState:
        """At rest at x1 with both chambers at Ps/2 (PL = 0, as `Plant` starts) and the spool
        centred."""
        p = self.params
        if not p.stroke_min_m <= x1 <= p.stroke_max_m:
            raise ValueError(f"x1={x1} outside the stroke [{p.stroke_min_m}, {p.stroke_max_m}]")
        half = 0.5 * p.Ps
        return (float(x1), 0.0, half, half, 0.0, 0.0)

    def pressure(self, content: float) -> float:
        """The pressure g(p) a chamber of content state p exerts (module docstring) [Pa]."""
        c = self.chambers
        return cavitation_pressure(content, c.floor_pa, c.band_pa)

    def pressures(self, x: ChamberState) -> tuple[float, float]:
        """(PA, PB) [Pa] at the state: what the A and B transducers see."""
        return self.pressure(x[2]), self.pressure(x[3])

    def truth_state(self, x: ChamberState) -> tuple[float, float, float, float, float]:
        """(x1, x2, x3 = PL = PA - PB, x4, x5): the state as (2.39) names it."""
        pa, pb = self.pressures(x)
        return (x[0], x[1], pa - pb, x[4], x[5])

    def friction(self, x2: float) -> float:
        """FF, as (2.39)'s plant has it (`plant.friction_force`)."""
        return friction_force(self.params, x2)

    def load_force(self, t: float, x1: float, x2: float) -> float:
        """FL [N], as (2.39)'s plant has it (`plant.load_at`)."""
        return load_at(self.load, t, x1, x2)

    def derivatives(self, t: float, x: ChamberState, u_ma: float) -> ChamberState:
        """The right-hand side `advance` integrates (with valve dynamics off x4 = kv u and the
        returned x4', x5' are 0; pinned on an end stop x2' = 0, as `Plant.derivatives`)."""
        vals = [float(v) for v in x]  # accepts numpy arrays too
        x1, x2, pa, pb, x4, x5 = vals
        u_ma = float(u_ma)
        if not self.params.valve_dynamics:
            x4, x5 = self.params.kv * u_ma, 0.0
        return self._rhs(t, x1, x2, pa, pb, x4, x5, u_ma)

    def advance(
        self, x: ChamberState, u_ma: float, t: float, dt: float, substeps: int
    ) -> ChamberState:
        """State after dt with u held constant (ZOH): `substeps` classical RK4 steps; after
        each a piston beyond a stroke limit is clamped to it and an outward velocity zeroed
        (inelastic stop), as `Plant` does. With valve dynamics off x4 = kv u and x5 = 0."""
        return self._step(x, u_ma, t, dt, substeps)


def _make_rk4(
    p: PlantParams, c: ChamberParams, hy: ChamberHydraulics, load: LoadForce | None
) -> tuple[Callable[..., ChamberState], _Stepper]:
    """The right-hand side and the RK4 stepper as closures over local constants."""
    sqrt, tanh, copysign = math.sqrt, math.tanh, math.copysign
    g = cavitation_pressure
    m_inv = 1.0 / p.m
    k, b = p.k, p.b
    kv, Ps = p.kv, p.Ps
    Fc, inv_vs = p.coulomb_N, 1.0 / p.friction_smoothing_mps
    x_min, x_max = p.stroke_min_m, p.stroke_max_m
    beta, AA, AB, Cil, Cel, Kq = hy.beta_e, hy.AA, hy.AB, hy.Cil, hy.Cel, hy.Kq
    VA0, VB0 = c.VA0, c.VB0
    Pr = c.return_pa()  # the return line cannot be below the floor either
    floor, band = c.floor_pa, c.band_pa
    valve = p.valve_dynamics
    wn2, c5 = p.wn * p.wn, 2.0 * p.zeta * p.wn
    if load is None:
        const_load, FL0, load_fn = True, 0.0, _no_load
    elif type(load) is ConstantLoad:  # exact type: a subclass may override force()
        const_load, FL0, load_fn = True, float(load.force_N), _no_load
    else:
        const_load, FL0, load_fn = False, 0.0, load.force

    def rhs(
        t: float, x1: float, x2: float, qa: float, qb: float, x4: float, x5: float, u: float
    ) -> ChamberState:
        PA = g(qa, floor, band)  # the chambers' pressures (cavitation)
        PB = g(qb, floor, band)
        if x4 > 0.0:  # P -> A, B -> T (2.7)
            d = Ps - PA
            QA = Kq * x4 * copysign(sqrt(abs(d)), d)
            d = PB - Pr
            QB = Kq * x4 * copysign(sqrt(abs(d)), d)
        elif x4 < 0.0:  # A -> T, P -> B (2.7)
            d = PA - Pr
            QA = Kq * x4 * copysign(sqrt(abs(d)), d)
            d = Ps - PB
            QB = Kq * x4 * copysign(sqrt(abs(d)), d)
        else:
            QA = QB = 0.0
        leak = Cil * (PA - PB)
        dqa = beta / (VA0 + AA * x1) * (QA - AA * x2 - leak - Cel * (PA - Pr))  # (2.21)
        dqb = beta / (VB0 - AB * x1) * (-QB + AB * x2 + leak - Cel * (PB - Pr))  # (2.21)
        FF = Fc * tanh(x2 * inv_vs)
        FL = FL0 if const_load else load_fn(t, x1, x2)
        a = (-k * x1 - b * x2 + AA * PA - AB * PB - FF - FL) * m_inv  # (2.28)
        if x1 >= x_max:
            if a > 0.0 and x2 >= 0.0:
                a = 0.0  # pinned: the stop's contact force balances the push
        elif x1 <= x_min and a < 0.0 and x2 <= 0.0:
            a = 0.0
        if not valve:
            return (x2, a, dqa, dqb, 0.0, 0.0)
        return (x2, a, dqa, dqb, x5, wn2 * (kv * u - x4) - c5 * x5)  # (2.39) spool

    def step(x: ChamberState, u: float, t: float, dt: float, substeps: int) -> ChamberState:
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}")
        x1, x2, qa, qb, x4, x5 = x
        if not valve:
            x4, x5 = kv * u, 0.0  # (4.1)/(5.1)
        h = dt / substeps
        hh, h6 = 0.5 * h, h / 6.0
        for i in range(substeps):
            ti = t + i * h
            k1 = rhs(ti, x1, x2, qa, qb, x4, x5, u)
            k2 = rhs(
                ti + hh,
                x1 + hh * k1[0],
                x2 + hh * k1[1],
                qa + hh * k1[2],
                qb + hh * k1[3],
                x4 + hh * k1[4],
                x5 + hh * k1[5],
                u,
            )
            k3 = rhs(
                ti + hh,
                x1 + hh * k2[0],
                x2 + hh * k2[1],
                qa + hh * k2[2],
                qb + hh * k2[3],
                x4 + hh * k2[4],
                x5 + hh * k2[5],
                u,
            )
            k4 = rhs(
                ti + h,
                x1 + h * k3[0],
                x2 + h * k3[1],
                qa + h * k3[2],
                qb + h * k3[3],
                x4 + h * k3[4],
                x5 + h * k3[5],
                u,
            )
            x1 += h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0])
            x2 += h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1])
            qa += h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2])
            qb += h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3])
            if valve:
                x4 += h6 * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4])
                x5 += h6 * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5])
            if x1 > x_max:  # hard end stops (inelastic), as Plant
                x1 = x_max
                if x2 > 0.0:
                    x2 = 0.0
            elif x1 < x_min:
                x1 = x_min
                if x2 < 0.0:
                    x2 = 0.0
        return (x1, x2, qa, qb, x4, x5)

    return rhs, step

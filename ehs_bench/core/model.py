"""The actuator's parameters, (2.39) in the dissertation's symbols: one type for the simulated
plant (sim_target) and for the nominal model that model-based controllers are designed on.

A simulated rig's true plant and the controller's model are two instances of the same thing;
parameter uncertainty is the difference between them (`simulation.plant_scale`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

from pydantic import Field, model_validator

from drivers.schema import Strict


@dataclass(frozen=True, slots=True)
class PlantParams:
    """Lumped parameters of (2.39). h1, h2, h3 as defined under (2.39); h3 excludes kv."""

    m: float  # kg, moving mass
    Ap: float  # m^2, piston area
    k: float  # N/m, load spring
    b: float  # N*s/m, viscous damping
    h1: float  # 4*beta_e*Ap/Vt   [Pa/m]
    h2: float  # 4*beta_e*Ctl/Vt  [1/s]
    h3: float  # 4*beta_e*Cd*w/(Vt*sqrt(rho)), per metre of spool (kv not included)
    kv: float  # m/mA, spool position per valve current
    Ps: float  # Pa, supply pressure
    wn: float  # rad/s, valve natural frequency
    zeta: float  # valve damping ratio
    valve_dynamics: bool  # False -> x4 = kv*u algebraically, x5 = 0 (eq. 4.1 / 5.1)
    stroke_min_m: float
    stroke_max_m: float
    coulomb_N: float = 0.0  # Coulomb friction amplitude Fc
    friction_smoothing_mps: float = 1e-3  # FF = Fc*tanh(x2/v_s) (Remark 3.1 style)

    def __post_init__(self) -> None:
        for name in ("m", "Ap", "h1", "kv", "Ps"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"PlantParams.{name} must be > 0, got {getattr(self, name)}")
        for name in ("k", "b", "h2", "h3", "coulomb_N"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"PlantParams.{name} must be >= 0, got {getattr(self, name)}")
        if self.valve_dynamics and not (self.wn > 0.0 and self.zeta >= 0.0):
            raise ValueError(
                f"valve dynamics need wn > 0 and zeta >= 0, got wn={self.wn}, zeta={self.zeta}"
            )
        if not self.stroke_max_m > self.stroke_min_m:
            raise ValueError(
                f"stroke_max_m must exceed stroke_min_m, got [{self.stroke_min_m}, "
                f"{self.stroke_max_m}]"
            )
        if not self.friction_smoothing_mps > 0.0:
            raise ValueError(
                f"friction_smoothing_mps must be > 0, got {self.friction_smoothing_mps}"
            )

    @classmethod
    def from_physical(
        cls,
        *,
        m: float,
        Ap: float,
        k: float,
        b: float,
        beta_e: float,
        Vt: float,
        Cd: float,
        w: float,
        rho: float,
        Cil: float,
        Cel: float,
        kv: float,
        Ps: float,
        wn: float,
        zeta: float,
        valve_dynamics: bool,
        stroke_min_m: float,
        stroke_max_m: float,
        coulomb_N: float = 0.0,
        friction_smoothing_mps: float = 1e-3,
    ) -> PlantParams:
        """Build from physical data: h1 = 4 beta_e Ap/Vt, h2 = 4 beta_e Ctl/Vt with
        Ctl = Cil + Cel/2 (2.27), h3 = 4 beta_e Cd w/(Vt sqrt(rho)) (under (2.39))."""
        Ctl = Cil + 0.5 * Cel
        return cls(
            m=m,
            Ap=Ap,
            k=k,
            b=b,
            h1=4.0 * beta_e * Ap / Vt,
            h2=4.0 * beta_e * Ctl / Vt,
            h3=4.0 * beta_e * Cd * w / (Vt * math.sqrt(rho)),
            kv=kv,
            Ps=Ps,
            wn=wn,
            zeta=zeta,
            valve_dynamics=valve_dynamics,
            stroke_min_m=stroke_min_m,
            stroke_max_m=stroke_max_m,
            coulomb_N=coulomb_N,
            friction_smoothing_mps=friction_smoothing_mps,
        )

    def scaled(self, factors: dict[str, float]) -> PlantParams:
        """These parameters with some multiplied, e.g. {"h1": 0.7} (uncertainty cases)."""
        return replace(self, **{k: getattr(self, k) * v for k, v in factors.items()})


class PhysicalHydraulics(Strict):
    """Fluid and valve data from which h1, h2, h3 are derived (under (2.39))."""

    beta_e: float = Field(gt=0, description="effective bulk modulus [Pa]")
    Vt: float = Field(gt=0, description="total trapped volume [m^3]")
    Cd: float = Field(gt=0, description="orifice discharge coefficient [-]")
    w: float = Field(gt=0, description="spool area gradient [m]")
    rho: float = Field(gt=0, description="oil density [kg/m^3]")
    Cil: float = Field(ge=0, description="internal leakage coefficient [m^3/(s Pa)]")
    Cel: float = Field(ge=0, description="external leakage coefficient [m^3/(s Pa)]")


class PlantConfig(Strict):
    """Parameters of the plant (2.39), in the dissertation's symbols and SI units."""

    m: float = Field(gt=0, description="moving mass [kg]")
    Ap: float = Field(gt=0, description="piston area [m^2]")
    k: float = Field(ge=0, description="load spring stiffness [N/m]")
    b: float = Field(ge=0, description="viscous damping [N s/m]")
    h1: float | None = Field(default=None, gt=0, description="4 beta_e Ap/Vt [Pa/m]")
    h2: float | None = Field(default=None, ge=0, description="4 beta_e Ctl/Vt [1/s]")
    h3: float | None = Field(
        default=None, ge=0, description="4 beta_e Cd w/(Vt sqrt(rho)), per metre of spool"
    )
    physical: PhysicalHydraulics | None = Field(
        default=None, description="give this instead of h1, h2, h3"
    )
    kv: float = Field(gt=0, description="spool position per valve current [m/mA]")
    Ps: float = Field(gt=0, description="supply pressure [Pa]")
    valve_dynamics: bool = Field(
        default=True, description="second-order spool dynamics; false: x4 = kv u (4.1, 5.1)"
    )
    wn: float = Field(default=950.0, gt=0, description="valve natural frequency [rad/s]")
    zeta: float = Field(default=0.5, ge=0, description="valve damping ratio [-]")
    stroke_min_m: float = Field(description="end stop, retracted [m]")
    stroke_max_m: float = Field(description="end stop, extended [m]")
    coulomb_N: float = Field(default=0.0, ge=0, description="Coulomb friction Fc [N]")
    friction_smoothing_mps: float = Field(
        default=1e-3, gt=0, description="FF = Fc tanh(x2/v_s): v_s [m/s]"
    )

    @model_validator(mode="after")
    def _hydraulics(self) -> PlantConfig:
        direct = [self.h1, self.h2, self.h3]
        if self.physical is None and None in direct:
            raise ValueError("h1: give h1, h2 and h3, or a `physical` block")
        if self.physical is not None and any(v is not None for v in direct):
            raise ValueError("physical: give either h1/h2/h3 or `physical`, not both")
        if not self.stroke_max_m > self.stroke_min_m:
            raise ValueError("stroke_max_m: must be greater than stroke_min_m")
        return self

    def params(self) -> PlantParams:
        common: dict[str, Any] = dict(
            m=self.m,
            Ap=self.Ap,
            k=self.k,
            b=self.b,
            kv=self.kv,
            Ps=self.Ps,
            wn=self.wn,
            zeta=self.zeta,
            valve_dynamics=self.valve_dynamics,
            stroke_min_m=self.stroke_min_m,
            stroke_max_m=self.stroke_max_m,
            coulomb_N=self.coulomb_N,
            friction_smoothing_mps=self.friction_smoothing_mps,
        )
        if self.physical is not None:
            return PlantParams.from_physical(**common, **self.physical.model_dump())
        assert self.h1 is not None and self.h2 is not None and self.h3 is not None  # validated
        return PlantParams(h1=self.h1, h2=self.h2, h3=self.h3, **common)

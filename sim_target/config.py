"""Typed `simulation:` block of a rig YAML: the plant, its load, sensor noise, integration."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import Field, model_validator

from ehs_bench.schema import Strict
from sim_target.plant import ConstantLoad, LoadForce, PlantParams, ScheduledLoad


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
        common = dict(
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
        return PlantParams(h1=self.h1, h2=self.h2, h3=self.h3, **common)


class ConstantLoadConfig(Strict):
    kind: Literal["constant"] = "constant"
    force_N: float = Field(default=0.0, description="FL [N]; positive opposes extension")


class ScheduledLoadConfig(Strict):
    kind: Literal["schedule"]
    times_s: list[float] = Field(min_length=1, description="breakpoint times [s], increasing")
    forces_N: list[float] = Field(min_length=1, description="FL at each breakpoint [N]")
    interpolation: Literal["step", "linear"] = "step"

    @model_validator(mode="after")
    def _shape(self) -> ScheduledLoadConfig:
        if len(self.times_s) != len(self.forces_N):
            raise ValueError("forces_N: must have as many entries as times_s")
        if any(b <= a for a, b in zip(self.times_s[:-1], self.times_s[1:], strict=True)):
            raise ValueError("times_s: must be strictly increasing")
        return self


LoadConfig = Annotated[ConstantLoadConfig | ScheduledLoadConfig, Field(discriminator="kind")]


def build_load(cfg: ConstantLoadConfig | ScheduledLoadConfig) -> LoadForce:
    if isinstance(cfg, ScheduledLoadConfig):
        return ScheduledLoad(tuple(cfg.times_s), tuple(cfg.forces_N), cfg.interpolation)
    return ConstantLoad(cfg.force_N)


class SensorNoise(Strict):
    """Standard deviation of white Gaussian noise added before ADC quantisation, SI units."""

    lvdt: float = Field(default=0.0, ge=0, description="[m]")
    pressure_a: float = Field(default=0.0, ge=0, description="[Pa]")
    pressure_b: float = Field(default=0.0, ge=0, description="[Pa]")
    pressure_supply: float = Field(default=0.0, ge=0, description="[Pa]")
    load_cell: float = Field(default=0.0, ge=0, description="[N]")


class SimulationConfig(Strict):
    """Present in a rig YAML when the rig is simulated: what the device twins stand in front of."""

    plant: PlantConfig
    load: LoadConfig = Field(default_factory=ConstantLoadConfig)
    noise: SensorNoise = Field(default_factory=SensorNoise)
    max_step_s: float = Field(
        default=2.5e-4,
        gt=0,
        allow_inf_nan=False,
        description="longest RK4 step [s]: each control period is split into "
        "ceil(period / max_step_s) equal steps, so any control rate integrates stably",
    )
    initial_position_m: float = Field(default=0.0, description="x1 at t = 0 [m]")

    def substeps(self, period_s: float) -> int:
        """RK4 steps per control period of `period_s`."""
        return max(1, math.ceil(period_s / self.max_step_s - 1e-9))

    def fastest_rate(self) -> float:
        """The plant's fastest linearised mode [1/s]: the oil column sqrt((h1 Ap + k)/m), the
        valve's wn, or friction's stiffness near zero velocity; RK4 needs rate x step < 2.78."""
        p = self.plant.params()
        oil = math.sqrt((p.h1 * p.Ap + p.k) / p.m)
        friction = (p.b + p.coulomb_N / p.friction_smoothing_mps) / p.m
        valve = p.wn if p.valve_dynamics else 0.0
        return max(oil, friction, valve)

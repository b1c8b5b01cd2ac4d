"""Typed `simulation:` block of a rig YAML: the plant, its load, sensor noise, integration."""

from __future__ import annotations

import math
from typing import Annotated, Literal

from pydantic import Field, model_validator

from drivers.schema import Strict
from ehs_bench.core.model import PlantConfig, PlantParams
from sim_target.chambers import ChamberHydraulics, ChamberParams
from sim_target.plant import (
    ConstantLoad,
    Integrator,
    LoadForce,
    RotationalLoad,
    ScheduledLoad,
)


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


class RotationalLoadConfig(Strict):
    """Chapter 4's rotational joint: FL = d = mL sin(r x1) + a tanh(x2/v_s) (4.4), (4.3).

    Positive d opposes extension, as (4.3) subtracts it; the defaults are section 4.6.1's
    values. The tanh is a viscous stiffness a/(v_s m) near zero velocity that the integrator's
    step (simulation.max_step_s) must resolve, with either integrator (both treat it
    explicitly): keep max_step_s * a/(v_s m) below about 2."""

    kind: Literal["rotational"]
    amplitude_N: float = Field(default=294.0, description="mL: amplitude of mL sin(r x1) [N]")
    spatial_rad_per_m: float = Field(
        default=62.83, description="r: joint angle per piston travel in sin(r x1) [rad/m]"
    )
    coulomb_N: float = Field(default=20.0, ge=0, description="a: Coulomb friction a sgn(x2) [N]")
    smoothing_mps: float = Field(
        default=1e-3, gt=0, description="v_s of sgn(x2) ~ tanh(x2/v_s) [m/s]"
    )


LoadConfig = Annotated[
    ConstantLoadConfig | ScheduledLoadConfig | RotationalLoadConfig, Field(discriminator="kind")
]


def build_load(cfg: ConstantLoadConfig | ScheduledLoadConfig | RotationalLoadConfig) -> LoadForce:
    if isinstance(cfg, ScheduledLoadConfig):
        return ScheduledLoad(tuple(cfg.times_s), tuple(cfg.forces_N), cfg.interpolation)
    if isinstance(cfg, RotationalLoadConfig):
        return RotationalLoad(
            cfg.amplitude_N, cfg.spatial_rad_per_m, cfg.coulomb_N, cfg.smoothing_mps
        )
    return ConstantLoad(cfg.force_N)


class SensorNoise(Strict):
    """White measurement noise added before ADC quantisation, SI units: the standard deviation
    (gaussian) or the bound |n| < value (uniform, as chapter 5 states its noise)."""

    distribution: Literal["gaussian", "uniform"] = Field(
        default="gaussian", description="gaussian: values are std devs; uniform: half-widths"
    )
    lvdt: float = Field(default=0.0, ge=0, description="[m]")
    pressure_a: float = Field(default=0.0, ge=0, description="[Pa]")
    pressure_b: float = Field(default=0.0, ge=0, description="[Pa]")
    pressure_supply: float = Field(default=0.0, ge=0, description="[Pa]")
    load_cell: float = Field(default=0.0, ge=0, description="[N]")
    valve_current: float = Field(
        default=0.0, ge=0, description="[mA] on the current the torque motor receives (input noise)"
    )


class ChambersConfig(Strict):
    """The two-chamber plant (2.19)-(2.22), (2.26) instead of (2.39), stepped by RK4.

    PA and PB with position-dependent volumes, metering edges from Ps and Pr, a cavitation
    floor (sim_target/chambers.py)."""

    VA0: float | None = Field(
        default=None, gt=0, description="chamber A volume at x1 = 0 [m^3]; null: physical.Vt/2"
    )
    VB0: float | None = Field(
        default=None, gt=0, description="chamber B volume at x1 = 0 [m^3]; null: physical.Vt/2"
    )
    area_ratio: float = Field(
        default=1.0,
        gt=0,
        description="AB/AA, B side over A side (AA = plant.Ap); 1: symmetric (double rod)",
    )
    Pr: float = Field(default=0.0, ge=0, description="return (tank) pressure [Pa]")
    cavitation_floor_pa: float = Field(
        default=1.0e4,
        ge=0,
        description="lowest pressure a chamber reaches (vapour pressure of the oil and its "
        "dissolved air, absolute, on the scale of Ps and Pr) [Pa]",
    )
    cavitation_band_pa: float = Field(
        default=1.0e5,
        gt=0,
        description="over this much above the floor the bulk modulus falls linearly to 0 at "
        "the floor (entrained air, vapour) [Pa]",
    )

    def params(self, plant: PlantConfig) -> ChamberParams:
        """The chambers' data; Vt and the internal/external leakage split from
        `plant.physical` (which the two-chamber plant needs)."""
        phys = plant.physical
        if phys is None:
            raise ValueError(
                "chambers: the two-chamber plant needs simulation.plant.physical (Vt and the "
                "leakage split), not h1/h2/h3 alone"
            )
        Ctl = phys.Cil + 0.5 * phys.Cel
        return ChamberParams(
            Vt=phys.Vt,
            VA0=0.5 * phys.Vt if self.VA0 is None else self.VA0,
            VB0=0.5 * phys.Vt if self.VB0 is None else self.VB0,
            area_ratio=self.area_ratio,
            Pr=self.Pr,
            external_share=0.5 * phys.Cel / Ctl if Ctl > 0.0 else 0.0,
            floor_pa=self.cavitation_floor_pa,
            band_pa=self.cavitation_band_pa,
        )


class SimulationConfig(Strict):
    """Present in a rig YAML when the rig is simulated: what the device twins stand in front of."""

    plant: PlantConfig = Field(description="the simulated actuator (2.39)")
    plant_scale: dict[str, float] = Field(
        default_factory=dict,
        description="factors on plant parameters that make the true plant differ from the "
        "nominal one the controllers use, e.g. {k: 0.7, b: 0.7, h1: 0.7, h2: 0.7} for "
        "chapter 5's delta f_i = -0.3 f_i",
    )
    load: LoadConfig = Field(default_factory=ConstantLoadConfig)
    noise: SensorNoise = Field(default_factory=SensorNoise)
    integrator: Integrator = Field(
        default="etdrk4",
        description="how the plant is stepped. etdrk4: the linear part of (2.39) (piston, oil "
        "column, spool) exactly, the orifice flow, friction and load by fourth-order "
        "exponential Runge-Kutta (Cox & Matthews 2002); rk4: classical RK4 on all of it",
    )
    max_step_s: float = Field(
        default=2.5e-4,
        gt=0,
        allow_inf_nan=False,
        description="longest integrator step [s]: each control period is split into "
        "ceil(period / max_step_s) equal steps. rk4 must resolve every mode (stable while "
        "fastest mode x step < 2.5; well below 1 where its numerical damping of the oil column "
        "would matter); etdrk4 only the friction and load terms (the rest is exact), so its "
        "step is set by accuracy: 5e-4 on rigs A and B matches rk4 at 1e-4 / 2.5e-4 "
        "(tests/test_plant.py)",
    )
    initial_position_m: float = Field(default=0.0, description="x1 at t = 0 [m]")
    chambers: ChambersConfig | None = Field(
        default=None,
        description="the two-chamber plant (PA, PB, position-dependent volumes, cavitation "
        "floor) instead of (2.39); needs plant.physical and integrator rk4. Absent: (2.39)",
    )
    segment_ifname: str | None = Field(
        default=None,
        min_length=1,
        description="ethercat rigs only: the network interface the simulated segment answers "
        "on (`ehs-bench sim-serve`), the other end of a veth pair from bus.ifname, e.g. veth1",
    )

    @model_validator(mode="after")
    def _scale_keys(self) -> SimulationConfig:
        allowed = {"m", "Ap", "k", "b", "h1", "h2", "h3", "kv", "Ps", "wn", "zeta", "coulomb_N"}
        for key, factor in self.plant_scale.items():
            if key not in allowed:
                raise ValueError(
                    f"plant_scale.{key}: not a plant parameter; one of {', '.join(sorted(allowed))}"
                )
            if not (factor > 0 and math.isfinite(factor)):
                raise ValueError(f"plant_scale.{key}: expected a positive factor, got {factor}")
        if self.chambers is not None:
            if self.integrator != "rk4":
                raise ValueError(
                    "chambers: the two-chamber plant is stepped by classical RK4; set "
                    f"simulation.integrator: rk4 (got {self.integrator})"
                )
            chambers = self.chambers.params(self.plant)
            chambers.check_stroke(self.true_params())
            chambers.check_supply(self.true_params())
        return self

    def chamber_params(self) -> ChamberParams | None:
        """The two-chamber plant's data, or None for (2.39)."""
        return None if self.chambers is None else self.chambers.params(self.plant)

    def true_params(self) -> PlantParams:
        """The simulated plant: the configured parameters times `plant_scale`."""
        return self.plant.params().scaled(self.plant_scale)

    def substeps(self, period_s: float) -> int:
        """RK4 steps per control period of `period_s`."""
        return max(1, math.ceil(period_s / self.max_step_s - 1e-9))

    def fastest_rate(self) -> float:
        """The plant's fastest linearised mode [1/s]: the oil column sqrt((h1 Ap + k)/m), the
        valve's wn, or friction's stiffness near zero velocity; RK4 needs rate x step < 2.78."""
        p = self.true_params()
        oil = math.sqrt((p.h1 * p.Ap + p.k) / p.m)
        c = self.chamber_params()
        if c is not None:  # the stiffest oil column over the stroke: beta (AA^2/VA + AB^2/VB)
            hy = ChamberHydraulics.of(p, c)
            beta, AA, AB = hy.beta_e, hy.AA, hy.AB
            oil = max(
                math.sqrt(
                    (beta * (AA * AA / (c.VA0 + AA * x) + AB * AB / (c.VB0 - AB * x)) + p.k) / p.m
                )
                for x in (p.stroke_min_m, 0.0, p.stroke_max_m)
            )
        friction = p.b / p.m + self._tanh_rate()
        if isinstance(self.load, RotationalLoadConfig):  # its sine
            oil = math.sqrt(oil**2 + self.load.amplitude_N * self.load.spatial_rad_per_m / p.m)
        valve = p.wn if p.valve_dynamics else 0.0
        return max(oil, friction, valve)

    def step_limit_rate(self) -> float:
        """The fastest mode [1/s] the configured integrator treats explicitly, whose rate x step
        must stay below RK4's 2.78 (ETDRK4 is RK4 where its linear part is small). rk4: all
        of them (`fastest_rate`). etdrk4: the oil column, spool, k and b are its exact linear
        part, so only the tanh friction (plant's and rotational load's) and the load's sine
        stiffness sqrt(mL r/m) are left."""
        if self.integrator == "rk4":
            return self.fastest_rate()
        sine = 0.0
        if isinstance(self.load, RotationalLoadConfig):
            m = self.true_params().m
            sine = math.sqrt(self.load.amplitude_N * self.load.spatial_rad_per_m / m)
        return max(self._tanh_rate(), sine)

    def _tanh_rate(self) -> float:
        """Friction's stiffness at zero velocity [1/s]: Fc/(v_s m), plus the rotational load's
        a/(v_s m)."""
        p = self.true_params()
        rate = p.coulomb_N / p.friction_smoothing_mps / p.m
        if isinstance(self.load, RotationalLoadConfig):
            rate += self.load.coulomb_N / (self.load.smoothing_mps * p.m)
        return rate

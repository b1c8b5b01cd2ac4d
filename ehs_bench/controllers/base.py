"""What every controller is: a pure block with explicit state, gains, needs and internals."""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import ClassVar, Generic, NamedTuple, TypeVar

from drivers.schema import Strict
from ehs_bench.core.model import PlantParams
from ehs_bench.references import RefSample


@dataclass(slots=True)
class Measurement:
    """One cycle's measurements in SI units; a stale sensor holds its last good value."""

    position_m: float
    pressure_a_pa: float
    pressure_b_pa: float
    load_pressure_pa: float  # PL = PA - PB from the two transducers
    supply_pressure_pa: float  # nan without a supply transducer
    force_n: float  # nan without a load cell
    valve_current_ma: float  # the amplifier's reported actual current
    stale: tuple[str, ...] = ()  # sensors with no fresh frame this cycle

    FIELDS: ClassVar[tuple[str, ...]] = (
        "position_m",
        "pressure_a_pa",
        "pressure_b_pa",
        "load_pressure_pa",
        "supply_pressure_pa",
        "force_n",
        "valve_current_ma",
    )


@dataclass(frozen=True, slots=True)
class ControlContext:
    """What the runner tells a controller about the loop it runs in and the actuator."""

    dt_s: float  # control period
    current_limit_ma: float  # the saturation applied after the controller
    model: PlantParams | None = None  # nominal actuator model (rig `model`), for model-based laws


@dataclass(frozen=True, slots=True)
class Check:
    """One gain condition the dissertation states, evaluated with its numbers."""

    name: str  # e.g. "Theorem 5.2: eps2 < 4 k2"
    holds: bool
    detail: str  # the numbers, e.g. "eps2 = 6.7e-04 < 4 k2 = 2800"
    necessary: bool = True  # a failed necessary condition stops `run` (unless overridden)


class Command(NamedTuple):
    """A controller's output: the requested valve current and its internals, in declared order.

    Immutable; a NamedTuple for the reason RefSample is one (built every cycle)."""

    current_ma: float
    internals: tuple[float, ...] = ()


G = TypeVar("G", bound=Strict)


class Controller(ABC, Generic[G]):
    """A position controller: no I/O, no clock; the runner calls step() once per cycle.

    Generic in its gains: `Gains` is the class that validates them (a `Strict` model), and
    `__init__`/`checks` take an instance of it, so each law reads its own typed fields."""

    name: ClassVar[str]
    summary: ClassVar[str]
    equations: ClassVar[str]  # where it is in the dissertation
    Gains: type[G]  # set by each subclass (a ClassVar cannot hold a type variable)
    needs: ClassVar[tuple[str, ...]]  # Measurement fields it reads
    internal_names: ClassVar[tuple[str, ...]] = ()

    needs_model: ClassVar[bool] = False  # uses ctx.model (the nominal actuator model)

    def __init__(self, gains: G, ctx: ControlContext) -> None:
        self.gains: G = gains
        self.ctx = ctx
        self.reset()

    @classmethod
    def checks(cls, gains: G, ctx: ControlContext, x1_0: float, xd_0: float) -> list[Check]:
        """The dissertation's conditions on these gains (x1_0, xd_0: initial position and
        reference). None by default."""
        return []

    @abstractmethod
    def reset(self) -> None:
        """Return to the initial state."""

    @abstractmethod
    def step(self, t: float, meas: Measurement, ref: RefSample) -> Command:
        """One control update from this cycle's measurement and reference."""

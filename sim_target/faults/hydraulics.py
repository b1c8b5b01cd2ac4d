"""Valve and plant faults: the amplifier's fault state, a stuck spool, a loss of supply
pressure, a load step and an obstacle in the stroke. Plant faults act over the periods that
start inside their window (zero-order hold, as the valve current); a load step at the RK4
substeps' own times."""

from __future__ import annotations

from typing import ClassVar, Literal

import can
from pydantic import Field

from ehs_bench.core.model import PlantParams
from sim_target.faults.base import (
    Fault,
    FaultState,
    LastingFault,
    PlantEdit,
    RigMismatch,
    RigView,
    register,
)
from sim_target.plant import LoadForce, State


def _outside_stroke(position_m: float, p: PlantParams) -> str | None:
    if p.stroke_min_m < position_m < p.stroke_max_m:
        return None
    return f"{position_m:g} m is not inside the stroke ({p.stroke_min_m:g}, {p.stroke_max_m:g})"


@register
class ValveFaultFault(Fault):
    """The amplifier enters its fault state and sends EMCY (once, latched until it is reset)."""

    one_shot: ClassVar[bool] = True

    kind: Literal["valve_fault"] = Field(description="selects an amplifier fault")
    code: int = Field(
        default=0x2310,
        ge=0,
        le=0xFFFF,
        description="EMCY error code (CiA 301); default 0x2310: continuous over-current at "
        "the output",
    )
    reason: int = Field(
        default=0x01,
        ge=0,
        le=0xFF,
        description="reason code, the EMCY's manufacturer byte 0 (drivers.protocol.FaultReason): "
        "0x01 injected by a test; 0x10..0xFF free for injectors' own causes",
    )

    def valve(self, st: FaultState, t: float, twin: object, out: list[can.Message]) -> None:
        """Calls `twin.inject_fault(code, reason)` once, at the first SYNC at or after at_s;
        the frames it returns (a can.Message or a list), if any, go to `out`. A twin without
        inject_fault is an error (AttributeError), not a no-op."""
        if st.fired or t < st.start:
            return
        st.fired = True
        inject = getattr(twin, "inject_fault", None)
        if inject is None:
            raise AttributeError(
                f"valve_fault: {type(twin).__name__} has no inject_fault(code, reason)"
            )
        frames = inject(self.code, self.reason)
        if isinstance(frames, can.Message):
            out.append(frames)
        elif frames:
            out.extend(frames)
        st.affected += 1


@register
class StuckSpoolFault(LastingFault):
    """The spool sticks where it is: it no longer follows the torque-motor current."""

    kind: Literal["stuck_spool"] = Field(description="selects a stuck spool")

    def plant_input(
        self, st: FaultState, t: float, u_ma: float, x: State, params: PlantParams
    ) -> tuple[float, State] | None:
        """The spool stays at its position x4 at the fault: x5 = 0, and the current that
        holds it there, x4 / kv. x4, x5 are the state's last two (either plant's layout)."""
        if not st.start <= t < st.end:
            return None
        if st.latched is None:
            st.latched = x[-2]
        x4: float = st.latched
        st.affected += 1
        return x4 / params.kv, (*x[:-2], x4, 0.0)


@register
class SupplyLossFault(LastingFault):
    """Supply pressure Ps drops to `fraction` over `ramp_s` (plant and supply transducer)."""

    kind: Literal["supply_loss"] = Field(description="selects a loss of supply pressure")
    fraction: float = Field(
        default=0.5, gt=0, le=1, description="Ps after the drop, as a fraction of nominal [-]"
    )
    ramp_s: float = Field(
        default=0.05,
        ge=0,
        description="time of the linear drop, and of the recovery after duration_s [s]; 0: a step",
    )

    def _depth(self, t: float) -> float:
        ramp = self.ramp_s
        return 1.0 if ramp == 0 else min(1.0, max(0.0, (t - self.at_s) / ramp))

    def factor(self, st: FaultState, t: float) -> float:
        """Ps / nominal at t: a linear drop over ramp_s from at_s, held, and a linear
        recovery over ramp_s from the end of the window (from the depth it had reached)."""
        if t < st.start:
            return 1.0
        if t < st.end:
            d = self._depth(t)
        else:
            assert self.duration_s is not None  # a window that ended has a duration
            end, ramp = self.at_s + self.duration_s, self.ramp_s
            d = self._depth(end) * (
                0.0 if ramp == 0 else min(1.0, max(0.0, 1.0 - (t - end) / ramp))
            )
        return 1.0 - (1.0 - self.fraction) * d

    def plant_params(
        self, st: FaultState, t: float, base: PlantParams, x: State, edit: PlantEdit
    ) -> None:
        f = self.factor(st, t)
        if f < 1.0:
            st.affected += 1
            edit.ps_factor = min(edit.ps_factor, f)


class _StepLoad:
    """A load plus a constant force while start <= t < end (a LoadForce)."""

    __slots__ = ("base", "end", "extra", "start")

    def __init__(self, base: LoadForce | None, start: float, end: float, extra: float) -> None:
        self.base, self.start, self.end, self.extra = base, start, end, extra

    def force(self, t: float, x1: float, x2: float) -> float:
        f = 0.0 if self.base is None else float(self.base.force(t, x1, x2))
        if self.start <= t < self.end:
            f += self.extra
        return f


@register
class LoadStepFault(LastingFault):
    """An extra external load force, added to the configured load FL."""

    kind: Literal["load_step"] = Field(description="selects a load step")
    force_N: float = Field(default=1000.0, description="extra FL [N]; positive opposes extension")

    def load(self, st: FaultState, base: LoadForce | None) -> LoadForce | None:
        """`base` plus force_N in the window, exact in time inside RK4 (the loads of several
        steps nest, in list order: the sum is formed in that order)."""
        return _StepLoad(base, st.start, st.end, self.force_N)


@register
class EndStopContactFault(LastingFault):
    """An obstacle: a hard stop at position_m, on the side of it away from the piston at at_s."""

    kind: Literal["end_stop_contact"] = Field(description="selects an obstacle in the stroke")
    position_m: float = Field(
        default=0.0,
        description="where the obstacle is, strictly inside the stroke [m]: it becomes the "
        "extended end stop if the piston is at or below it at at_s, else the retracted one",
    )

    def check(self, rig: RigView, params: PlantParams | None) -> None:
        problem = None if params is None else _outside_stroke(self.position_m, params)
        if problem is not None:
            raise RigMismatch(f"position_m: {problem}")

    def plant_params(
        self, st: FaultState, t: float, base: PlantParams, x: State, edit: PlantEdit
    ) -> None:
        """A stroke limit at the obstacle, on the side fixed where the piston was when it
        appeared."""
        if not st.start <= t < st.end:
            return
        pos = self.position_m
        problem = _outside_stroke(pos, base)
        if problem is not None:
            raise ValueError(f"end_stop_contact: position_m {problem}")
        if st.latched is None:
            st.latched = "extend" if x[0] <= pos else "retract"
        st.affected += 1
        if st.latched == "extend":
            edit.stroke_max_m = min(edit.stroke_max_m, pos)
        else:
            edit.stroke_min_m = max(edit.stroke_min_m, pos)

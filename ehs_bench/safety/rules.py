"""The supervisor's rules: one small class each, with its config and its state.

A rule is built from the rig's safety config, bound once to the drivers it watches (`bind`
says whether it applies to this rig: a sensor the rig lacks is not watched) and checked every
cycle (`check`) over the cycle's typed inputs (`CycleInput`). A rule that fires appends
(name, reason, action, values) to the cycle's list; the supervisor turns the first firing of
each name into a trip and applies the strongest action. A persistence count `n` is the number
of consecutive cycles a rule's condition has held; the rule fires once n reaches its
`cycles`. A limit on a non-finite value neither counts nor resets (the supply minimum is the
exception it always was: a NaN supply is not below the minimum, so it resets).

`build_rules` gives them in the fixed order they are checked in, which is the order in which
trips of one cycle are reported.
"""

from __future__ import annotations

from math import inf, isfinite, nan

from ehs_bench.estimators import TustinDifferentiator
from ehs_bench.safety.base import CycleInput, Rule, SupervisedRig
from ehs_bench.safety.config import (
    Action,
    CountLimit,
    Limit,
    MinLimit,
    SafetyConfig,
    StrokeLimit,
)
from ehs_bench.safety.sensor_rules import Blind, BrokenWire, FrozenCounter, StaleSensor

__all__ = [
    "Blind",
    "BrokenWire",
    "ControllerOutput",
    "Force",
    "ForeignMaster",
    "FrozenCounter",
    "Heartbeat",
    "Jump",
    "LoadPressure",
    "Overruns",
    "Pressure",
    "StaleSensor",
    "StaleValve",
    "Stroke",
    "Supply",
    "TrackingError",
    "ValveFault",
    "Velocity",
    "build_rules",
]


class _ValveRule(Rule):
    __slots__ = ("lim", "cycles", "n", "valve")

    def __init__(self, lim: CountLimit) -> None:
        self.lim = lim
        self.cycles = lim.cycles
        self.n = 0

    def bind(self, rig: SupervisedRig) -> bool:
        self.valve = rig.valve
        return True


class StaleValve(_ValveRule):
    """The valve amplifier without a status frame `stale.cycles` consecutive cycles."""

    __slots__ = ()

    def check(self, cy: CycleInput) -> None:
        valve = self.valve
        n = self.n = 0 if valve.fresh else self.n + 1
        if n >= self.cycles:
            cy.fire(
                (
                    "stale:valve",
                    f"valve amplifier: no status frame for {valve.stale_cycles} cycles",
                    self.lim.action,
                    {"stale_cycles": valve.stale_cycles},
                )
            )


class ValveFault(_ValveRule):
    """The amplifier reports a fault (status word fault bit or EMCY)."""

    __slots__ = ()

    def check(self, cy: CycleInput) -> None:
        valve = self.valve
        n = self.n = self.n + 1 if valve.faulted else 0
        if n >= self.cycles:
            cy.fire(
                (
                    "valve_fault",
                    f"valve amplifier fault (status word 0x{valve.status_word:04X}"
                    f"{', EMCY' if valve.emcy_count else ''})",
                    self.lim.action,
                    {"status_word": valve.status_word},
                )
            )


class ForeignMaster(Rule):
    """Frames on the ids only the bench sends (RigDrivers.foreign_frames) in `cycles`
    consecutive cycles: a second master on the bus."""

    __slots__ = ("lim", "cycles", "seen", "n", "rig")

    def __init__(self, lim: CountLimit) -> None:
        self.lim = lim
        self.cycles = lim.cycles
        self.seen = 0  # the drivers' foreign_frames at the last cycle
        self.n = 0  # consecutive cycles in which foreign frames came

    def bind(self, rig: SupervisedRig) -> bool:
        self.rig = rig
        return True

    def check(self, cy: CycleInput) -> None:
        rig = self.rig
        foreign = rig.foreign_frames
        if foreign != self.seen:
            self.seen = foreign
            self.n += 1
        elif self.n:
            self.n = 0
        if self.n >= self.cycles:
            cy.fire(
                (
                    "foreign_master",
                    f"a second master on the bus: {rig.foreign_summary()} the bench did not send",
                    self.lim.action,
                    {
                        "foreign_frames": foreign,
                        "by_id": {f"0x{cob:03X}": n for cob, n in rig.foreign_by_id.items()},
                    },
                )
            )


class EthercatState(Rule):
    """An EtherCAT slave outside OP (`link_problem` of drivers.ethercat.EthercatRigDrivers),
    `cycles` consecutive cycles; applies to a rig on EtherCAT only."""

    __slots__ = ("lim", "cycles", "n", "problem")

    def __init__(self, lim: CountLimit) -> None:
        self.lim = lim
        self.cycles = lim.cycles
        self.n = 0

    def bind(self, rig: SupervisedRig) -> bool:
        problem = getattr(rig, "link_problem", None)
        if problem is None:
            return False
        self.problem = problem
        return True

    def check(self, cy: CycleInput) -> None:
        text = self.problem()
        n = self.n = self.n + 1 if text else 0
        if n >= self.cycles:
            cy.fire(("ethercat_state", text, self.lim.action, {}))


class Heartbeat(Rule):
    """A device's heartbeat older than `heartbeat_timeout_s` on the bus clock."""

    __slots__ = ("timeout", "action", "rig")

    def __init__(self, timeout_s: float, action: Action) -> None:
        self.timeout = timeout_s
        self.action = action

    def bind(self, rig: SupervisedRig) -> bool:
        self.rig = rig
        return True

    def check(self, cy: CycleInput) -> None:
        missing = self.rig.nodes_missing(cy.bus_now, self.timeout)
        if missing:
            cy.fire(
                (
                    "heartbeat",
                    f"no heartbeat within {self.timeout:g} s from {', '.join(missing)}",
                    self.action,
                    {"missing": missing},
                )
            )


class ControllerOutput(Rule):
    """NaN or infinity in the controller's request, `cycles` consecutive cycles."""

    __slots__ = ("lim", "cycles", "n")

    def __init__(self, lim: CountLimit) -> None:
        self.lim = lim
        self.cycles = lim.cycles
        self.n = 0

    def check(self, cy: CycleInput) -> None:
        u_req = cy.u_req
        n = self.n = self.n + 1 if not isfinite(u_req) else 0
        if n >= self.cycles:
            cy.fire(
                (
                    "controller_output",
                    f"controller requested {u_req} mA",
                    self.lim.action,
                    {"requested_ma": repr(u_req)},
                )
            )


class Jump(Rule):
    """An LVDT step per cycle faster than `jump_max_mps` (a spike) is implausible: it fires
    after `cycles` such steps and the sample is kept out of the velocity estimate, which this
    rule keeps (the differentiated LVDT, for the velocity limit). Without the limit it only
    keeps the estimate."""

    __slots__ = ("lim", "step_max", "n", "x_last", "diff")

    def __init__(self, lim: Limit | None, dt_s: float, cutoff_hz: float) -> None:
        self.lim = lim
        self.step_max = lim.max * dt_s if lim is not None else inf
        self.n = 0
        self.x_last = nan
        self.diff = TustinDifferentiator(dt_s, cutoff_hz)

    def check(self, cy: CycleInput) -> None:
        x = cy.x
        x_ok = isfinite(x)
        dx = abs(x - self.x_last) if x_ok and isfinite(self.x_last) else 0.0
        spike = dx > self.step_max
        if spike:
            n = self.n = self.n + 1
            lim = self.lim
            assert lim is not None  # a finite step_max
            if n >= lim.cycles:
                cy.fire(
                    (
                        "jump",
                        f"LVDT jumped {dx * 1e3:.3f} mm in one cycle (faster than "
                        f"{lim.max:g} m/s): implausible",
                        lim.action,
                        {"jump_m": dx},
                    )
                )
            self.x_last = x  # the next sample's jump is measured from here
        else:
            self.n = 0
            if x_ok:
                cy.velocity = self.diff.step(x)
                self.x_last = x


class Stroke(Rule):
    """The piston outside the soft stroke limits."""

    __slots__ = ("lim",)

    def __init__(self, lim: StrokeLimit) -> None:
        self.lim = lim

    def check(self, cy: CycleInput) -> None:
        x, s = cy.x, self.lim
        if x < s.min_m or x > s.max_m:
            cy.fire(
                (
                    "stroke",
                    f"position {x * 1e3:.3f} mm outside the soft limits "
                    f"[{s.min_m * 1e3:g}, {s.max_m * 1e3:g}] mm",
                    s.action,
                    {"position_m": x},
                )
            )


class UpperLimit(Rule):
    """A finite `value` above `lim.max` for `lim.cycles` consecutive finite samples; a
    subclass says which value, and how the reason names it."""

    __slots__ = ("lim", "max", "cycles", "n")
    name = ""
    what = ""
    unit = ""

    def __init__(self, lim: Limit) -> None:
        self.lim = lim
        self.max = lim.max
        self.cycles = lim.cycles
        self.n = 0

    def fire(self, value: float, cy: CycleInput) -> None:
        lim, unit = self.lim, self.unit
        cy.fire(
            (
                self.name,
                f"{self.what} {value:.4g} {unit} above {lim.max:.4g} {unit}",
                lim.action,
                {"value": value},
            )
        )


class Pressure(UpperLimit):
    __slots__ = ()
    name, what, unit = "pressure", "chamber pressure", "Pa"

    def check(self, cy: CycleInput) -> None:
        value = max(cy.meas.pressure_a_pa, cy.meas.pressure_b_pa)
        if isfinite(value):  # the count inline: the hot path
            n = self.n = self.n + 1 if value > self.max else 0
            if n >= self.cycles:
                self.fire(value, cy)


class LoadPressure(UpperLimit):
    __slots__ = ()
    name, what, unit = "load_pressure", "|load pressure|", "Pa"

    def check(self, cy: CycleInput) -> None:
        value = abs(cy.meas.load_pressure_pa)
        if isfinite(value):  # the count inline: the hot path
            n = self.n = self.n + 1 if value > self.max else 0
            if n >= self.cycles:
                self.fire(value, cy)


class Force(UpperLimit):
    __slots__ = ()
    name, what, unit = "force", "|rod force|", "N"

    def check(self, cy: CycleInput) -> None:
        value = abs(cy.meas.force_n)
        if isfinite(value):  # the count inline: the hot path
            n = self.n = self.n + 1 if value > self.max else 0
            if n >= self.cycles:
                self.fire(value, cy)


class Velocity(UpperLimit):
    __slots__ = ()
    name, what, unit = "velocity", "|velocity|", "m/s"

    def check(self, cy: CycleInput) -> None:
        value = abs(cy.velocity)
        if isfinite(value):  # the count inline: the hot path
            n = self.n = self.n + 1 if value > self.max else 0
            if n >= self.cycles:
                self.fire(value, cy)


class TrackingError(UpperLimit):
    __slots__ = ()
    name, what, unit = "tracking_error", "|tracking error|", "m"

    def check(self, cy: CycleInput) -> None:
        value = abs(cy.x - cy.ref_x)
        if isfinite(value):  # the count inline: the hot path
            n = self.n = self.n + 1 if value > self.max else 0
            if n >= self.cycles:
                self.fire(value, cy)


class Supply(Rule):
    """Supply pressure below `min` for `cycles` consecutive cycles."""

    __slots__ = ("lim", "min", "cycles", "n")

    def __init__(self, lim: MinLimit) -> None:
        self.lim = lim
        self.min = lim.min
        self.cycles = lim.cycles
        self.n = 0

    def check(self, cy: CycleInput) -> None:
        ps = cy.meas.supply_pressure_pa
        n = self.n = self.n + 1 if ps < self.min else 0
        if n >= self.cycles:
            cy.fire(
                (
                    "supply",
                    f"supply pressure {ps:.4g} Pa below {self.min:.4g} Pa",
                    self.lim.action,
                    {"supply_pressure_pa": ps},
                )
            )


class Overruns(Rule):
    """`cycles` consecutive realtime cycles that missed their deadline."""

    __slots__ = ("lim", "cycles", "n")

    def __init__(self, lim: CountLimit) -> None:
        self.lim = lim
        self.cycles = lim.cycles
        self.n = 0

    def check(self, cy: CycleInput) -> None:
        n = self.n = self.n + 1 if cy.overran else 0
        if n >= self.cycles:
            cy.fire(("overruns", f"{self.lim.cycles} consecutive overruns", self.lim.action, {}))


def build_rules(cfg: SafetyConfig, needs: tuple[str, ...], dt_s: float) -> list[Rule]:
    """The rules `cfg` configures, with fresh state, in the order they are checked: each
    needed sensor's stale, frozen and broken-wire rules, the limits blind to an invalid input,
    the valve, a second master, heartbeats, the controller's request, the actuator's state
    (jump, stroke, pressures, force, velocity, tracking error), overruns."""
    rules: list[Rule] = []
    for name in needs:
        rules += [
            StaleSensor(name, cfg.stale),
            FrozenCounter(name, cfg.frozen),
            BrokenWire(name, cfg.broken_wire),
        ]
    rules += [Blind(cfg), StaleValve(cfg.stale), ValveFault(cfg.valve_fault)]
    rules += [ForeignMaster(cfg.foreign_master), EthercatState(cfg.ethercat_state)]
    if cfg.heartbeat_timeout_s is not None:
        rules.append(Heartbeat(cfg.heartbeat_timeout_s, cfg.heartbeat_action))
    rules += [
        ControllerOutput(cfg.controller_output),
        Jump(cfg.jump_max_mps, dt_s, cfg.velocity_cutoff_hz),
    ]
    if cfg.stroke is not None:
        rules.append(Stroke(cfg.stroke))
    if cfg.pressure_max_pa is not None:
        rules.append(Pressure(cfg.pressure_max_pa))
    if cfg.load_pressure_max_pa is not None:
        rules.append(LoadPressure(cfg.load_pressure_max_pa))
    if cfg.supply_min_pa is not None:
        rules.append(Supply(cfg.supply_min_pa))
    if cfg.force_max_n is not None:
        rules.append(Force(cfg.force_max_n))
    if cfg.velocity_max_mps is not None:
        rules.append(Velocity(cfg.velocity_max_mps))
    if cfg.tracking_error_max_m is not None:
        rules.append(TrackingError(cfg.tracking_error_max_m))
    rules.append(Overruns(cfg.overruns))
    return rules

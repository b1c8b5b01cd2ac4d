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

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from enum import IntEnum
from math import inf, isfinite, nan
from typing import Any, Protocol

from ehs_bench.controllers import Measurement
from ehs_bench.estimators import TustinDifferentiator
from ehs_bench.safety.config import (
    RULE_SENSORS,
    VENTED_ZERO,
    Action,
    CountLimit,
    Limit,
    MinLimit,
    SafetyConfig,
    StrokeLimit,
)


class Mode(IntEnum):
    """The supervisor's latched state; its value is its rank (a stronger action wins)."""

    ACTIVE = 0
    HOLD = 1
    STOPPED = 2


# the one rank table: the mode each action tier leads to (a warning leaves the valve active)
MODE_OF: dict[str, Mode] = {"warn": Mode.ACTIVE, "hold": Mode.HOLD, "stop": Mode.STOPPED}

Fired = tuple[str, str, Action, dict[str, Any]]  # name, reason, action, values


class Scale(Protocol):
    @property
    def max_count(self) -> int: ...
    @property
    def lo(self) -> float: ...


class SensorView(Protocol):
    """What the rules read of a sensor client (drivers.sensor.SensorClient)."""

    @property
    def fresh(self) -> bool: ...
    @property
    def counter(self) -> int: ...
    @property
    def stale_cycles(self) -> int: ...
    @property
    def faults(self) -> int: ...
    @property
    def raw(self) -> int: ...
    @property
    def status(self) -> int: ...
    @property
    def value(self) -> float: ...
    @property
    def scale(self) -> Scale: ...


class ValveView(Protocol):
    """What the rules read of the valve amplifier's client (drivers.valve)."""

    @property
    def fresh(self) -> bool: ...
    @property
    def faulted(self) -> bool: ...
    @property
    def status_word(self) -> int: ...
    @property
    def stale_cycles(self) -> int: ...
    @property
    def emcy_count(self) -> int: ...


class SupervisedRig(Protocol):
    """What the supervisor reads of the drivers (drivers.rig.RigDrivers)."""

    @property
    def sensors(self) -> Mapping[str, SensorView]: ...
    @property
    def valve(self) -> ValveView: ...
    @property
    def foreign_frames(self) -> int: ...
    @property
    def foreign_by_id(self) -> Mapping[int, int]: ...
    def foreign_summary(self) -> str: ...
    def nodes_missing(self, now: float, timeout_s: float) -> list[str]: ...
    def silent(self) -> list[str]: ...


@dataclass(slots=True)
class CycleInput:
    """One cycle's inputs to the rules (one object per supervisor, refilled every cycle), and
    what the rules leave for the later ones: the invalid sensors, the velocity estimate."""

    fire: Callable[[Fired], None]
    meas: Measurement = field(
        default_factory=lambda: Measurement(nan, nan, nan, nan, nan, nan, nan)
    )
    x: float = nan  # meas.position_m
    ref_x: float = nan
    u_req: float = 0.0
    overran: bool = False  # the previous cycle missed its deadline
    bus_now: float = 0.0  # the bus clock, for heartbeat ages
    velocity: float = 0.0  # the differentiated LVDT (set by `Jump`)
    # sensors whose reading cannot be trusted this cycle: (what is wrong, the action taken)
    invalid: dict[str, tuple[str, Action]] = field(default_factory=dict)


class Rule:
    """A rule: `bind` to the rig (False: it does not apply), then `check` every cycle."""

    __slots__ = ()

    def bind(self, rig: SupervisedRig) -> bool:
        return True

    def check(self, cy: CycleInput) -> None:
        raise NotImplementedError


class _SensorRule(Rule):
    """A rule on one needed sensor; it applies only if the rig has that sensor."""

    __slots__ = ("sensor", "lim", "cycles", "c")

    def __init__(self, sensor: str, lim: CountLimit) -> None:
        self.sensor = sensor
        self.lim = lim
        self.cycles = lim.cycles
        self.c: SensorView | None = None

    def bind(self, rig: SupervisedRig) -> bool:
        self.c = rig.sensors.get(self.sensor)
        return self.c is not None


class StaleSensor(_SensorRule):
    """A needed sensor without a valid frame `stale.cycles` consecutive cycles."""

    __slots__ = ("key", "n")

    def __init__(self, sensor: str, lim: CountLimit) -> None:
        super().__init__(sensor, lim)
        self.key = f"stale:{sensor}"
        self.n = 0

    def check(self, cy: CycleInput) -> None:
        c = self.c
        assert c is not None  # bound
        if c.fresh:
            self.n = 0
            return
        n = self.n = self.n + 1
        if n >= self.cycles:
            lim = self.lim
            cy.invalid[self.sensor] = (f"stale for {n} cycles", lim.action)
            cy.fire(
                (
                    self.key,
                    f"{self.sensor}: no valid frame for {c.stale_cycles} cycles "
                    f"(limit {lim.cycles})",
                    lim.action,
                    {"stale_cycles": c.stale_cycles, "faults": c.faults},
                )
            )


class FrozenCounter(_SensorRule):
    """A needed sensor's rolling counter unchanged `frozen.cycles` consecutive fresh cycles."""

    __slots__ = ("key", "last", "same")

    def __init__(self, sensor: str, lim: CountLimit) -> None:
        super().__init__(sensor, lim)
        self.key = f"frozen:{sensor}"
        self.last = -1  # the last rolling counter (-1: none yet)
        self.same = 0  # cycles it has been unchanged

    def check(self, cy: CycleInput) -> None:
        c = self.c
        assert c is not None  # bound
        counter = c.counter
        if not c.fresh or counter != self.last:
            self.last = counter
            self.same = 0
            return
        same = self.same = self.same + 1
        if same >= self.cycles:
            action = self.lim.action
            cy.invalid[self.sensor] = (f"frozen for {same} cycles", action)
            cy.fire(
                (
                    self.key,
                    f"{self.sensor}: rolling counter frozen at {counter} for {same} cycles",
                    action,
                    {"counter": counter},
                )
            )


class BrokenWire(_SensorRule):
    """A needed sensor at its ADC rail, flagged out of range, `broken_wire.cycles` fresh
    cycles; a chamber transducer's count 0 is one only with a live zero (range_min < 0 Pa)."""

    __slots__ = ("key", "vented", "n")

    def __init__(self, sensor: str, lim: CountLimit) -> None:
        super().__init__(sensor, lim)
        self.key = f"broken_wire:{sensor}"
        self.vented = sensor in VENTED_ZERO
        self.n = 0

    def check(self, cy: CycleInput) -> None:
        c = self.c
        assert c is not None  # bound
        if not c.fresh:
            self.n = 0
            return
        raw = c.raw
        if c.status & 0x03 and (
            raw == c.scale.max_count or (raw == 0 and not (self.vented and c.scale.lo >= 0))
        ):
            n = self.n = self.n + 1
            if n >= self.cycles:
                action = self.lim.action
                cy.invalid.setdefault(self.sensor, (f"at its ADC rail (raw {raw})", action))
                cy.fire(
                    (
                        self.key,
                        f"{self.sensor}: reads its ADC rail (raw {raw}, "
                        f"status 0x{c.status:02X}): broken wire or sensor out of range",
                        action,
                        {"raw": raw, "status": c.status},
                    )
                )
        else:
            self.n = 0


class Blind(Rule):
    """The limits whose input sensor is invalid this cycle (stale, frozen or at its rail, as
    those rules count it) cannot be checked on the held value: each fires its own action,
    unless the invalid input's own rule already took one at least as strong (then nothing
    passes unchecked: the valve is already as safe as the limit would make it)."""

    __slots__ = ("limits",)

    def __init__(self, cfg: SafetyConfig) -> None:
        # (trip name, its mode, action, sensors, config key) of each configured limit
        self.limits = tuple(
            (name, MODE_OF[lim.action], lim.action, sensors, key)
            for key, name, sensors in RULE_SENSORS
            if (lim := getattr(cfg, key)) is not None
        )

    def check(self, cy: CycleInput) -> None:
        invalid = cy.invalid
        if not invalid:
            return
        for name, mode, action, inputs, key in self.limits:
            for sensor in inputs:
                bad = invalid.get(sensor)
                if bad is not None and mode > MODE_OF[bad[1]]:
                    cy.fire(
                        (
                            name,
                            f"{key}: cannot be checked: its input {sensor} is {bad[0]}",
                            action,
                            {"input": sensor, "invalid": bad[0]},
                        )
                    )
                    break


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

    __slots__ = ("lim", "seen", "n", "rig")

    def __init__(self, lim: CountLimit) -> None:
        self.lim = lim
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
        if self.n >= self.lim.cycles:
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

    __slots__ = ("lim", "n")

    def __init__(self, lim: CountLimit) -> None:
        self.lim = lim
        self.n = 0

    def check(self, cy: CycleInput) -> None:
        u_req = cy.u_req
        n = self.n = self.n + 1 if not isfinite(u_req) else 0
        if n >= self.lim.cycles:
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

    __slots__ = ("lim", "max", "n")
    name = ""
    what = ""
    unit = ""

    def __init__(self, lim: Limit) -> None:
        self.lim = lim
        self.max = lim.max
        self.n = 0

    def value(self, cy: CycleInput) -> float:
        raise NotImplementedError

    def check(self, cy: CycleInput) -> None:
        value = self.value(cy)
        if isfinite(value):
            n = self.n = self.n + 1 if value > self.max else 0
            lim = self.lim
            if n >= lim.cycles:
                unit = self.unit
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

    def value(self, cy: CycleInput) -> float:
        return max(cy.meas.pressure_a_pa, cy.meas.pressure_b_pa)


class LoadPressure(UpperLimit):
    __slots__ = ()
    name, what, unit = "load_pressure", "|load pressure|", "Pa"

    def value(self, cy: CycleInput) -> float:
        return abs(cy.meas.load_pressure_pa)


class Force(UpperLimit):
    __slots__ = ()
    name, what, unit = "force", "|rod force|", "N"

    def value(self, cy: CycleInput) -> float:
        return abs(cy.meas.force_n)


class Velocity(UpperLimit):
    __slots__ = ()
    name, what, unit = "velocity", "|velocity|", "m/s"

    def value(self, cy: CycleInput) -> float:
        return abs(cy.velocity)


class TrackingError(UpperLimit):
    __slots__ = ()
    name, what, unit = "tracking_error", "|tracking error|", "m"

    def value(self, cy: CycleInput) -> float:
        return abs(cy.x - cy.ref_x)


class Supply(Rule):
    """Supply pressure below `min` for `cycles` consecutive cycles."""

    __slots__ = ("lim", "min", "n")

    def __init__(self, lim: MinLimit) -> None:
        self.lim = lim
        self.min = lim.min
        self.n = 0

    def check(self, cy: CycleInput) -> None:
        ps = cy.meas.supply_pressure_pa
        n = self.n = self.n + 1 if ps < self.min else 0
        if n >= self.lim.cycles:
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

    __slots__ = ("lim", "n")

    def __init__(self, lim: CountLimit) -> None:
        self.lim = lim
        self.n = 0

    def check(self, cy: CycleInput) -> None:
        n = self.n = self.n + 1 if cy.overran else 0
        if n >= self.lim.cycles:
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
    rules.append(ForeignMaster(cfg.foreign_master))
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

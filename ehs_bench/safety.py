"""The safety supervisor: between the controller and the valve, every cycle.

Each limit has a detection rule (a threshold, and for noisy signals a number of consecutive
cycles) and an action tier: `warn` (an event only), `hold` (the valve to HOLD at its null
current; the loop keeps reading until the run ends) or `stop` (the valve DISABLED, the run
ends). The first trip's action is applied in the very cycle it is detected: the setpoint the
runner sends after `Supervisor.step` already carries it. Everything here is a pure block with
explicit state and no clock; the runner passes t and what the drivers saw.

A limit never passes on a value it cannot trust: every sensor a configured limit reads is a
needed sensor (its stale, frozen and broken-wire rules apply), and while that input is invalid
the limit fires its own action, with a reason naming the input, unless the input's own rule
already took an action at least as strong.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Mapping
from dataclasses import dataclass, field
from math import isfinite
from typing import Any, Literal

from pydantic import Field, model_validator

from drivers.protocol import CW_ACTIVE, CW_DISABLED, CW_HOLD
from drivers.schema import Strict
from ehs_bench.estimators import TustinDifferentiator

Action = Literal["warn", "hold", "stop"]
# which transducers a controller's measurement needs rest on (the LVDT always: stroke limits)
FIELD_SENSORS = {
    "position_m": ("lvdt",),
    "pressure_a_pa": ("pressure_a",),
    "pressure_b_pa": ("pressure_b",),
    "load_pressure_pa": ("pressure_a", "pressure_b"),
    "supply_pressure_pa": ("pressure_supply",),
    "force_n": ("load_cell",),
}


# which transducers each limit reads: (SafetyConfig field, the rule's trip name, sensors)
RULE_SENSORS = (
    ("stroke", "stroke", ("lvdt",)),
    ("pressure_max_pa", "pressure", ("pressure_a", "pressure_b")),
    ("load_pressure_max_pa", "load_pressure", ("pressure_a", "pressure_b")),
    ("supply_min_pa", "supply", ("pressure_supply",)),
    ("force_max_n", "force", ("load_cell",)),
    ("velocity_max_mps", "velocity", ("lvdt",)),
    ("tracking_error_max_m", "tracking_error", ("lvdt",)),
    ("jump_max_mps", "jump", ("lvdt",)),
)


def rule_sensors(cfg: SafetyConfig) -> tuple[str, ...]:
    """The sensors the configured (non-None) limits of `cfg` read, in RULE_SENSORS order."""
    out: list[str] = []
    for key, _, sensors in RULE_SENSORS:
        if getattr(cfg, key) is not None:
            out += [n for n in sensors if n not in out]
    return tuple(out)


def needed_sensors(
    needs: tuple[str, ...], present: list[str], safety: SafetyConfig | None = None
) -> tuple[str, ...]:
    """The rig's sensors whose loss must trip the run: those the controller's `needs` rest on
    (the LVDT always) and, with `safety`, those its configured limits read."""
    names = {"lvdt"}
    for f in needs:
        names.update(FIELD_SENSORS.get(f, ()))
    if safety is not None:
        names.update(rule_sensors(safety))
    return tuple(n for n in present if n in names)


# chamber transducers: a chamber vented to tank really is at 0 Pa, so without a live zero
# (range_min >= 0 Pa) their low rail is a valid reading, not a broken wire
VENTED_ZERO = frozenset(("pressure_a", "pressure_b"))

_RANK = {"warn": 0, "hold": 1, "stop": 2}
_CW_ACTIVE, _CW_HOLD, _CW_DISABLED = int(CW_ACTIVE), int(CW_HOLD), int(CW_DISABLED)


class Limit(Strict):
    """A limit on a measured quantity, with its action."""

    max: float = Field(gt=0, description="the threshold (SI units of the quantity)")
    cycles: int = Field(default=1, ge=1, description="consecutive cycles beyond it to trip")
    action: Action = Field(default="stop", description="warn, hold or stop")


class StrokeLimit(Strict):
    """Soft stroke limits inside the end stops, with a braking zone before each."""

    min_m: float = Field(description="soft limit, retracted side [m]")
    max_m: float = Field(description="soft limit, extended side [m]")
    braking_zone_m: float = Field(
        default=0.002,
        ge=0,
        description="within this distance of a soft limit, current "
        "driving toward it is scaled down linearly to zero at the limit [m]",
    )
    action: Action = Field(default="stop", description="when a soft limit is passed")

    @model_validator(mode="after")
    def _ordered(self) -> StrokeLimit:
        if not self.max_m > self.min_m:
            raise ValueError(
                f"max_m: must be greater than min_m (got min_m {self.min_m:g} m, "
                f"max_m {self.max_m:g} m)"
            )
        half = (self.max_m - self.min_m) / 2
        if not self.braking_zone_m < half:
            raise ValueError(
                f"braking_zone_m: {self.braking_zone_m:g} m is not less than half the soft "
                f"range ({half:g} m): the two braking zones would overlap"
            )
        return self


class CountLimit(Strict):
    """A limit on a count of cycles (stale frames, frozen counter, overruns)."""

    cycles: int = Field(ge=1, description="consecutive cycles that trip it")
    action: Action = Field(default="stop", description="warn, hold or stop")


class SafetyConfig(Strict):
    """A rig's safety limits (`safety` in the rig file); each with its action tier."""

    slew_ma_per_s: float = Field(
        default=1.0e5, gt=0, description="current slew-rate limit after saturation [mA/s]"
    )
    stroke: StrokeLimit | None = Field(default=None, description="soft stroke limits")
    pressure_max_pa: Limit | None = Field(
        default=None, description="chamber pressure A or B above max [Pa]"
    )
    load_pressure_max_pa: Limit | None = Field(default=None, description="|PA - PB| [Pa]")
    force_max_n: Limit | None = Field(default=None, description="|load cell force| above max [N]")
    supply_min_pa: Limit | None = Field(
        default=None, description="supply pressure BELOW max (the field is the minimum) [Pa]"
    )
    velocity_max_mps: Limit | None = Field(
        default=None, description="|piston velocity| from the differentiated LVDT [m/s]"
    )
    velocity_cutoff_hz: float = Field(
        default=50.0, gt=0, description="the velocity estimate's filter cut-off [Hz]"
    )
    tracking_error_max_m: Limit | None = Field(default=None, description="|x1 - xd| [m]")
    jump_max_mps: Limit | None = Field(
        default=None,
        description="an LVDT step per cycle faster than this speed is implausible (a spike): "
        "the sample is kept out of the velocity estimate [m/s]",
    )
    stale: CountLimit = Field(
        default_factory=lambda: CountLimit(cycles=3),
        description="a needed sensor (one the controller or a configured limit reads) or the "
        "valve without a valid frame this many cycles; a limit whose input is stale fires its "
        "own action if that is stronger than this one",
    )
    frozen: CountLimit = Field(
        default_factory=lambda: CountLimit(cycles=10),
        description="a needed sensor's rolling counter unchanged this many cycles (a limit "
        "reading it then fires as for `stale`)",
    )
    broken_wire: CountLimit = Field(
        default_factory=lambda: CountLimit(cycles=1),
        description="a needed sensor at its ADC rail (0 or full count, flagged out of range; a "
        "limit reading it then fires as for `stale`); a chamber transducer's count 0 is one "
        "only with a live zero (range_min below 0 Pa)",
    )
    controller_output: CountLimit = Field(
        default_factory=lambda: CountLimit(cycles=1),
        description="NaN or infinity in the controller's request",
    )
    overruns: CountLimit = Field(
        default_factory=lambda: CountLimit(cycles=10),
        description="consecutive realtime cycles that missed their deadline",
    )
    valve_fault: CountLimit = Field(
        default_factory=lambda: CountLimit(cycles=1),
        description="the amplifier reports a fault (status word fault bit or EMCY)",
    )
    foreign_master: CountLimit = Field(
        default_factory=lambda: CountLimit(cycles=1),
        description="a frame on an id only the bench sends (valve setpoint, SYNC, NMT, its "
        "heartbeat) came in this many consecutive cycles: a second master on the bus; in "
        "pre-flight one such frame refuses the run",
    )
    heartbeat_timeout_s: float | None = Field(
        default=None, gt=0, description="a device's heartbeat older than this trips [s]"
    )
    heartbeat_action: Action = Field(
        default="stop", description="the action when a heartbeat is missing"
    )
    preflight_timeout_s: float = Field(
        default=2.0,
        gt=0,
        description="realtime: how long the devices get to answer and pass "
        "the pre-flight checks before the run is refused",
    )
    stop_ramp_s: float = Field(
        default=0.05, ge=0, description="operator stop: ramp the current to zero over this"
    )


def _over(
    name: str, lim: Limit, value: float, what: str, unit: str
) -> tuple[str, str, Action, dict[str, Any]]:
    """What an upper limit's rule fires: name, reason, action, values."""
    return (
        name,
        f"{what} {value:.4g} {unit} above {lim.max:.4g} {unit}",
        lim.action,
        {"value": value},
    )


@dataclass
class Trip:
    limit: str
    reason: str
    action: str
    cycle: int
    t: float
    values: dict[str, Any] = field(default_factory=dict)

    def as_dict(self) -> dict[str, Any]:
        return {
            "limit": self.limit,
            "reason": self.reason,
            "action": self.action,
            "cycle": self.cycle,
            "t": self.t,
            "values": self.values,
        }


_ACTION_TAKEN = {
    "warn": "a warning only; the run went on",
    "hold": "valve to HOLD (null current) for the rest of the run",
    "stop": "valve DISABLED at 0 mA; the run ended",
}


def trip_text(trip: Mapping[str, Any]) -> str:
    """A trip (Trip.as_dict) as an operator reads it: when, what fired with its value and
    limit (the rule's reason states both), and what the bench did."""
    action = str(trip.get("action", ""))
    t = trip.get("t")
    when = f"t = {t:g} s" if isinstance(t, (int, float)) else "t = ?"
    return (
        f"{action.upper() or 'TRIP'} at cycle {trip.get('cycle', '?')} ({when}): "
        f"{trip.get('reason', '?')} [{trip.get('limit', '?')}] -> "
        f"{_ACTION_TAKEN.get(action, action)}"
    )


@dataclass(slots=True)
class Verdict:
    """What to send this cycle and what happened."""

    current_ma: float
    control_word: int
    new: list[Trip]  # limits that fired this cycle (warnings included)
    end_run: bool  # a stop: the run ends after this cycle's write


class Supervisor:
    """Checks every cycle's measurements and request against the rig's limits.

    Called by the runner after the controller, before the valve write; returns the setpoint
    and control word to send. Once `hold` or `stop` has fired, the valve stays at HOLD or
    DISABLED for the rest of the run (latched).
    """

    def __init__(
        self, cfg: SafetyConfig, dt_s: float, current_limit_ma: float, needs: tuple[str, ...]
    ) -> None:
        self.cfg = cfg
        self.dt_s = dt_s
        self.limit = current_limit_ma
        self.du_max = cfg.slew_ma_per_s * dt_s
        # sensor names whose loss must trip the run: the controller's and the limits' inputs
        self.needs = needs + tuple(n for n in rule_sensors(cfg) if n not in needs)
        self._velocity = TustinDifferentiator(dt_s, cfg.velocity_cutoff_hz)
        self.reset()

    def reset(self) -> None:
        self.mode = "active"  # active | hold | stopped
        self.trips: list[Trip] = []
        self._fired: set[str] = set()
        self._counts: defaultdict[str, int] = defaultdict(int)  # rule -> persistence count
        cfg = self.cfg  # frozen: its persistence thresholds, read once
        self._cycles = (
            cfg.stale.cycles,
            cfg.frozen.cycles,
            cfg.broken_wire.cycles,
            cfg.valve_fault.cycles,
            cfg.controller_output.cycles,
            cfg.overruns.cycles,
        )
        # per needed sensor: its name, its stale trip's name, its mutable state [stale count,
        # rail count, last rolling counter (-1: none yet), cycles unchanged], whether a count
        # 0 may be a vented chamber; lists, so a cycle updates them without allocating
        self._need_state = tuple(
            (n, f"stale:{n}", [0, 0, -1, 0], n in VENTED_ZERO) for n in self.needs
        )
        # (trip name, action, sensors, what it checks) of each configured limit with inputs:
        # a limit whose input is invalid is checked by `_blind`, not on the held value
        self._rule_inputs = tuple(
            (name, getattr(cfg, key).action, sensors, key)
            for key, name, sensors in RULE_SENSORS
            if getattr(cfg, key) is not None
        )
        self._foreign_seen = 0  # the drivers' foreign_frames at the last cycle
        self._foreign_n = 0  # consecutive cycles in which foreign frames came
        self._u_last = 0.0
        self._x_last = math.nan
        self._velocity.reset()
        self.velocity = 0.0

    def preflight(self, drivers: Any) -> list[tuple[str, str]]:
        """What stops the valve from being armed, as (key, text): silent devices, sensors not
        fresh or out of range, the piston outside the soft limits, no supply pressure, a
        faulted amplifier. The key names the problem apart from its values, so a caller can
        tell a persistent problem from one that came and went."""
        problems = []
        silent = drivers.silent()
        if silent:
            problems.append(("silent", f"no answer to SYNC from {', '.join(silent)}"))
        for name, c in drivers.sensors.items():
            if name in silent:
                continue
            if not c.fresh:
                problems.append((f"stale:{name}", f"{name} not fresh"))
            elif c.status:
                problems.append(
                    (f"status:{name}", f"{name} status 0x{c.status:02X} (out of range or fault)")
                )
        lvdt = drivers.sensors.get("lvdt")
        s = self.cfg.stroke
        if s is not None and lvdt is not None and lvdt.fresh:
            if not s.min_m <= lvdt.value <= s.max_m:
                problems.append(
                    ("stroke", f"position {lvdt.value * 1e3:.3f} mm outside the soft limits")
                )
        supply = drivers.sensors.get("pressure_supply")
        if self.cfg.supply_min_pa is not None and supply is not None and supply.fresh:
            if supply.value < self.cfg.supply_min_pa.max:
                problems.append(
                    (
                        "supply",
                        f"supply pressure {supply.value:.4g} Pa below "
                        f"{self.cfg.supply_min_pa.max:.4g} Pa",
                    )
                )
        foreign = getattr(drivers, "foreign_frames", 0)
        if foreign:
            problems.append(
                (
                    "foreign_master",
                    f"a second master on the bus: {drivers.foreign_summary()} "
                    "the bench did not send",
                )
            )
        if drivers.valve.faulted:
            problems.append(
                (
                    "valve_fault",
                    f"valve amplifier faulted (status 0x{drivers.valve.status_word:04X})",
                )
            )
        return problems

    # -- rules ---------------------------------------------------------------------------
    # Every rule is evaluated every cycle, in the order below (which is the order in which
    # trips of one cycle are reported). A persistence count `n` is the number of consecutive
    # cycles its condition has held: counts[key] + 1 while it holds, else 0; the rule fires
    # once n reaches its `cycles`. A limit on a non-finite value neither counts nor resets.
    def step(
        self,
        k: int,
        t: float,
        meas: Any,
        ref_x: float,
        u_req: float,
        drivers: Any,
        overran: bool,
        bus_now: float,
    ) -> Verdict:
        """Check cycle k; `overran`: the previous cycle missed its deadline; `bus_now`: the
        bus clock (frame timestamps: simulated time in lockstep) for heartbeat ages."""
        cfg = self.cfg
        counts = self._counts
        fired: list[tuple[str, str, Action, dict[str, Any]]] = []
        fire = fired.append
        n_stale, n_frozen, n_wire, n_valve, n_output, n_overruns = self._cycles
        # sensors: freshness, frozen counters, broken wires
        sensors = drivers.sensors
        invalid = None  # sensor -> (what is wrong, the action that rule took), when any
        for name, stale_key, st, vented in self._need_state:
            c = sensors.get(name)
            if c is None:
                continue
            # st: this sensor's [stale count, rail count, last counter, cycles unchanged]
            counter = c.counter
            if not c.fresh:
                st[1] = st[3] = 0
                st[2] = counter
                n = st[0] = st[0] + 1
                if n >= n_stale:
                    invalid = invalid or {}
                    invalid[name] = (f"stale for {n} cycles", cfg.stale.action)
                    fire(
                        (
                            stale_key,
                            f"{name}: no valid frame for {c.stale_cycles} cycles "
                            f"(limit {cfg.stale.cycles})",
                            cfg.stale.action,
                            {"stale_cycles": c.stale_cycles, "faults": c.faults},
                        )
                    )
                continue
            st[0] = 0
            if counter == st[2]:
                same = st[3] = st[3] + 1
                if same >= n_frozen:
                    invalid = invalid or {}
                    invalid[name] = (f"frozen for {same} cycles", cfg.frozen.action)
                    fire(
                        (
                            f"frozen:{name}",
                            f"{name}: rolling counter frozen at {counter} for {same} cycles",
                            cfg.frozen.action,
                            {"counter": counter},
                        )
                    )
            else:
                st[2] = counter
                st[3] = 0
            raw = c.raw
            if c.status & 0x03 and (
                raw == c.scale.max_count or (raw == 0 and not (vented and c.scale.lo >= 0))
            ):
                n = st[1] = st[1] + 1
                if n >= n_wire:
                    invalid = invalid or {}
                    invalid.setdefault(
                        name, (f"at its ADC rail (raw {raw})", cfg.broken_wire.action)
                    )
                    fire(
                        (
                            f"broken_wire:{name}",
                            f"{name}: reads its ADC rail (raw {raw}, "
                            f"status 0x{c.status:02X}): broken wire or sensor out of range",
                            cfg.broken_wire.action,
                            {"raw": raw, "status": c.status},
                        )
                    )
            else:
                st[1] = 0
        if invalid is not None:
            self._blind(fire, invalid)
        valve = drivers.valve
        n = counts["stale:valve"] = 0 if valve.fresh else counts["stale:valve"] + 1
        if n >= n_stale:
            fire(
                (
                    "stale:valve",
                    f"valve amplifier: no status frame for {valve.stale_cycles} cycles",
                    cfg.stale.action,
                    {"stale_cycles": valve.stale_cycles},
                )
            )
        n = counts["valve_fault"] = counts["valve_fault"] + 1 if valve.faulted else 0
        if n >= n_valve:
            fire(
                (
                    "valve_fault",
                    f"valve amplifier fault (status word 0x{valve.status_word:04X}"
                    f"{', EMCY' if getattr(valve, 'emcy_count', 0) else ''})",
                    cfg.valve_fault.action,
                    {"status_word": valve.status_word},
                )
            )
        # a second master: frames on the ids only the bench sends (RigDrivers.foreign_frames)
        foreign = getattr(drivers, "foreign_frames", 0)
        if foreign != self._foreign_seen:
            self._foreign_seen = foreign
            self._foreign_n += 1
        elif self._foreign_n:
            self._foreign_n = 0
        if self._foreign_n >= cfg.foreign_master.cycles:
            fire(
                (
                    "foreign_master",
                    f"a second master on the bus: {drivers.foreign_summary()} the bench did "
                    "not send",
                    cfg.foreign_master.action,
                    {
                        "foreign_frames": foreign,
                        "by_id": {
                            f"0x{cob:03X}": n
                            for cob, n in getattr(drivers, "foreign_by_id", {}).items()
                        },
                    },
                )
            )
        timeout = cfg.heartbeat_timeout_s
        if timeout is not None and hasattr(drivers, "nodes_missing"):
            missing = drivers.nodes_missing(bus_now, timeout)
            if missing:
                fire(
                    (
                        "heartbeat",
                        f"no heartbeat within {timeout:g} s from {', '.join(missing)}",
                        cfg.heartbeat_action,
                        {"missing": missing},
                    )
                )
        # the controller's request
        bad = not isfinite(u_req)
        n = counts["controller_output"] = counts["controller_output"] + 1 if bad else 0
        if n >= n_output:
            fire(
                (
                    "controller_output",
                    f"controller requested {u_req} mA",
                    cfg.controller_output.action,
                    {"requested_ma": repr(u_req)},
                )
            )
        # the actuator's state
        x = meas.position_m
        x_ok = isfinite(x)
        jump = cfg.jump_max_mps
        dx = abs(x - self._x_last) if x_ok and isfinite(self._x_last) else 0.0
        spike = jump is not None and dx > jump.max * self.dt_s
        n = counts["jump"] = counts["jump"] + 1 if spike else 0
        if n >= (jump.cycles if jump else 1):
            fire(
                (
                    "jump",
                    f"LVDT jumped {dx * 1e3:.3f} mm in one cycle (faster than "
                    f"{jump.max:g} m/s): implausible",
                    jump.action,
                    {"jump_m": dx},
                )
            )
        if spike:
            self._x_last = x  # the next sample's jump is measured from here
        elif x_ok:
            self.velocity = self._velocity.step(x)
            self._x_last = x
        stroke = cfg.stroke
        if stroke is not None and (x < stroke.min_m or x > stroke.max_m):
            fire(
                (
                    "stroke",
                    f"position {x * 1e3:.3f} mm outside the soft limits "
                    f"[{stroke.min_m * 1e3:g}, {stroke.max_m * 1e3:g}] mm",
                    stroke.action,
                    {"position_m": x},
                )
            )
        upper = self._upper
        lim = cfg.pressure_max_pa
        if lim is not None:
            upper(
                fire,
                "pressure",
                lim,
                max(meas.pressure_a_pa, meas.pressure_b_pa),
                "chamber pressure",
                "Pa",
            )
        lim = cfg.load_pressure_max_pa
        if lim is not None:
            upper(fire, "load_pressure", lim, abs(meas.load_pressure_pa), "|load pressure|", "Pa")
        lim = cfg.supply_min_pa
        if lim is not None:
            low = meas.supply_pressure_pa < lim.max
            n = counts["supply"] = counts["supply"] + 1 if low else 0
            if n >= lim.cycles:
                fire(
                    (
                        "supply",
                        f"supply pressure {meas.supply_pressure_pa:.4g} Pa below {lim.max:.4g} Pa",
                        lim.action,
                        {"supply_pressure_pa": meas.supply_pressure_pa},
                    )
                )
        lim = cfg.force_max_n
        if lim is not None:
            upper(fire, "force", lim, abs(meas.force_n), "|rod force|", "N")
        lim = cfg.velocity_max_mps
        if lim is not None:
            upper(fire, "velocity", lim, abs(self.velocity), "|velocity|", "m/s")
        lim = cfg.tracking_error_max_m
        if lim is not None:
            upper(fire, "tracking_error", lim, abs(x - ref_x), "|tracking error|", "m")
        n = counts["overruns"] = counts["overruns"] + 1 if overran else 0
        if n >= n_overruns:
            fire(
                (
                    "overruns",
                    f"{cfg.overruns.cycles} consecutive overruns",
                    cfg.overruns.action,
                    {},
                )
            )

        new = []
        if fired:
            for name, reason, action, values in fired:
                if name in self._fired:
                    continue  # each limit reports once per run
                self._fired.add(name)
                trip = Trip(name, reason, action, k, t, values)
                new.append(trip)
                if action != "warn":
                    self.trips.append(trip)
                if _RANK[action] > _RANK.get(self.mode_action, -1):
                    self.mode = {"hold": "hold", "stop": "stopped"}.get(action, self.mode)
        return self._command(u_req, x, new)

    @property
    def mode_action(self) -> str:
        return {"active": "warn", "hold": "hold", "stopped": "stop"}[self.mode]

    def _blind(self, fire: Any, invalid: dict[str, tuple[str, Action]]) -> None:
        """The limits whose input sensor is invalid this cycle (stale, frozen or at its rail, as
        those rules count it) cannot be checked on the held value: each fires its own action,
        unless the invalid input's own rule already took one at least as strong (then nothing
        passes unchecked: the valve is already as safe as the limit would make it)."""
        for name, action, inputs, key in self._rule_inputs:
            for sensor in inputs:
                bad = invalid.get(sensor)
                if bad is not None and _RANK[action] > _RANK[bad[1]]:
                    fire(
                        (
                            name,
                            f"{key}: cannot be checked: its input {sensor} is {bad[0]}",
                            action,
                            {"input": sensor, "invalid": bad[0]},
                        )
                    )
                    break

    def _upper(self, fire: Any, name: str, lim: Limit, value: float, what: str, unit: str) -> None:
        """An upper limit's rule: fire once `value > lim.max` has held `lim.cycles` cycles; a
        non-finite value neither counts nor resets."""
        if isfinite(value):
            counts = self._counts
            n = counts[name] = counts[name] + 1 if value > lim.max else 0
            if n >= lim.cycles:
                fire(_over(name, lim, value, what, unit))

    def _command(self, u_req: float, x: float, new: list[Trip]) -> Verdict:
        mode = self.mode
        if mode == "stopped":
            self._u_last = 0.0
            return Verdict(0.0, _CW_DISABLED, new, True)
        if mode == "hold":
            self._u_last = 0.0
            return Verdict(0.0, _CW_HOLD, new, False)
        u = u_req if isfinite(u_req) else 0.0
        lim = self.limit
        u = lim if u > lim else -lim if u < -lim else u
        s = self.cfg.stroke
        if s is not None and s.braking_zone_m > 0 and isfinite(x):
            # inside a braking zone, current driving toward the limit fades to zero at it
            if u > 0 and x > s.max_m - s.braking_zone_m:
                u *= max(0.0, (s.max_m - x) / s.braking_zone_m)
            elif u < 0 and x < s.min_m + s.braking_zone_m:
                u *= max(0.0, (x - s.min_m) / s.braking_zone_m)
        u_last, du_max = self._u_last, self.du_max
        du = u - u_last
        if du > du_max:
            u = u_last + du_max
        elif du < -du_max:
            u = u_last - du_max
        self._u_last = u
        return Verdict(u, _CW_ACTIVE, new, False)

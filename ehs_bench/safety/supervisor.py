"""The safety supervisor: between the controller and the valve, every cycle.

The first trip's action is applied in the very cycle it is detected: the setpoint the runner
sends after `Supervisor.step` already carries it. Everything here is a pure block with explicit
state and no clock; the runner passes t and what the drivers saw. The rules themselves are in
ehs_bench.safety.rules, one class each, checked in a fixed order.

A limit never passes on a value it cannot trust: every sensor a configured limit reads is a
needed sensor (its stale, frozen and broken-wire rules apply), and while that input is invalid
the limit fires its own action, with a reason naming the input, unless the input's own rule
already took an action at least as strong.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from math import isfinite
from typing import Any

from drivers.protocol import CW_ACTIVE, CW_DISABLED, CW_HOLD
from ehs_bench.controllers import Measurement
from ehs_bench.safety.base import MODE_OF, CycleInput, Fired, Mode, Rule, SupervisedRig
from ehs_bench.safety.config import SafetyConfig, rule_sensors
from ehs_bench.safety.rules import build_rules

_CW_ACTIVE, _CW_HOLD, _CW_DISABLED = int(CW_ACTIVE), int(CW_HOLD), int(CW_DISABLED)
# the modes as module constants: an Enum member looked up on its class costs ~0.17 us
_ACTIVE, _STOPPED = Mode.ACTIVE, Mode.STOPPED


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
        self.stroke = cfg.stroke  # the braking zone's limits, read every cycle
        # sensor names whose loss must trip the run: the controller's and the limits' inputs
        self.needs = needs + tuple(n for n in rule_sensors(cfg) if n not in needs)
        self.reset()

    def reset(self) -> None:
        """A fresh run: every rule's state anew, the valve active, no trips."""
        self.mode = Mode.ACTIVE
        self.trips: list[Trip] = []
        self._reported: set[str] = set()  # each limit reports once per run
        self._fired: list[Fired] = []  # what the rules fired this cycle
        self._cy = CycleInput(self._fired.append)
        self._rules: list[Rule] = build_rules(self.cfg, self.needs, self.dt_s)
        self._rig: SupervisedRig | None = None  # the drivers the rules are bound to
        self._checks: tuple[Callable[[CycleInput], None], ...] = ()
        self._u_last = 0.0

    @property
    def velocity(self) -> float:
        """The piston velocity the supervisor estimates from the LVDT [m/s]."""
        return self._cy.velocity

    def _bind(self, rig: SupervisedRig) -> None:
        """Bind the rules to these drivers; those that do not apply to the rig drop out."""
        self._rig = rig
        self._checks = tuple(r.check for r in self._rules if r.bind(rig))

    def preflight(self, drivers: SupervisedRig) -> list[tuple[str, str]]:
        """What stops the valve from being armed, as (key, text): silent devices, sensors not
        fresh or out of range, the piston outside the soft limits, no supply pressure, a
        faulted amplifier. The key names the problem apart from its values, so a caller can
        tell a persistent problem from one that came and went."""
        problems = []
        link_problem = getattr(drivers, "link_problem", None)  # EtherCAT: a slave out of OP
        if link_problem is not None and link_problem():
            problems.append(("link", link_problem()))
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
        low = self.cfg.supply_min_pa
        if low is not None and supply is not None and supply.fresh and supply.value < low.min:
            problems.append(
                ("supply", f"supply pressure {supply.value:.4g} Pa below {low.min:.4g} Pa")
            )
        if drivers.foreign_frames:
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
        if drivers.valve.local:
            problems.append(
                (
                    "valve_local",
                    f"valve amplifier under local control (status 0x"
                    f"{drivers.valve.status_word:04X}, bit 4): the bus can neither arm nor "
                    "stop it; set it to bus control (0x604F = 0, its local switch)",
                )
            )
        return problems

    def step(
        self,
        k: int,
        t: float,
        meas: Measurement,
        ref_x: float,
        u_req: float,
        drivers: SupervisedRig,
        overran: bool,
        bus_now: float,
    ) -> Verdict:
        """Check cycle k: every rule, in order; `overran`: the previous cycle missed its
        deadline; `bus_now`: the bus clock (frame timestamps: simulated time in lockstep) for
        heartbeat ages."""
        if drivers is not self._rig:
            self._bind(drivers)
        cy = self._cy
        if cy.invalid:
            cy.invalid.clear()
        cy.meas = meas
        x = cy.x = meas.position_m
        cy.ref_x = ref_x
        cy.u_req = u_req
        cy.overran = overran
        cy.bus_now = bus_now
        for check in self._checks:
            check(cy)
        new: list[Trip] = []
        fired = self._fired
        if fired:
            self._latch(fired, k, t, new)
            fired.clear()
        return self._command(u_req, x, new)

    def _latch(self, fired: list[Fired], k: int, t: float, new: list[Trip]) -> None:
        """The first firing of each limit becomes a trip; the strongest action latches."""
        reported = self._reported
        for name, reason, action, values in fired:
            if name in reported:
                continue  # each limit reports once per run
            reported.add(name)
            trip = Trip(name, reason, action, k, t, values)
            new.append(trip)
            if action != "warn":
                self.trips.append(trip)
            mode = MODE_OF[action]
            if mode > self.mode:
                self.mode = mode

    def _command(self, u_req: float, x: float, new: list[Trip]) -> Verdict:
        """The setpoint: none once latched; else saturated, braked near a soft limit, slewed."""
        mode = self.mode
        if mode is not _ACTIVE:  # latched: HOLD or STOPPED
            self._u_last = 0.0
            if mode is _STOPPED:
                return Verdict(0.0, _CW_DISABLED, new, True)
            return Verdict(0.0, _CW_HOLD, new, False)
        u = u_req if isfinite(u_req) else 0.0
        lim = self.limit
        u = lim if u > lim else -lim if u < -lim else u
        s = self.stroke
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

"""The safety limits as a rig file states them (`safety`), and which sensors each one reads.

Each limit has a detection rule (a threshold, and for noisy signals a number of consecutive
cycles) and an action tier: `warn` (an event only), `hold` (the valve to HOLD at its null
current; the loop keeps reading until the run ends) or `stop` (the valve DISABLED, the run
ends). ehs_bench.safety.rules holds the rules that check them.
"""

from __future__ import annotations

from typing import Any, Literal

from pydantic import Field, model_validator

from drivers.schema import Strict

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


class Limit(Strict):
    """A limit on a measured quantity, with its action."""

    max: float = Field(gt=0, description="the threshold (SI units of the quantity)")
    cycles: int = Field(default=1, ge=1, description="consecutive cycles beyond it to trip")
    action: Action = Field(default="stop", description="warn, hold or stop")


class MinLimit(Strict):
    """A lower limit on a measured quantity, with its action."""

    min: float = Field(gt=0, description="the threshold (SI units of the quantity)")
    cycles: int = Field(default=1, ge=1, description="consecutive cycles below it to trip")
    action: Action = Field(default="stop", description="warn, hold or stop")

    @model_validator(mode="before")
    @classmethod
    def _renamed(cls, data: Any) -> Any:
        if isinstance(data, dict) and "max" in data:
            raise ValueError("max: the key is now `min` (the threshold is a minimum)")
        return data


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
    supply_min_pa: MinLimit | None = Field(
        default=None, description="supply pressure below min [Pa]"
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
    ethercat_state: CountLimit = Field(
        default_factory=lambda: CountLimit(cycles=1),
        description="EtherCAT: a slave found outside OP (read after a wrong working counter) "
        "this many consecutive cycles",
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

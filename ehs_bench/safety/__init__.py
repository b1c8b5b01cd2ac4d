"""Safety: the rig's limits (`config`), one rule object per limit (`rules`) and the supervisor
that checks them every cycle between the controller and the valve (`supervisor`)."""

from ehs_bench.safety.base import MODE_OF, CycleInput, Mode, Rule, SupervisedRig
from ehs_bench.safety.config import (
    FIELD_SENSORS,
    RULE_SENSORS,
    VENTED_ZERO,
    Action,
    CountLimit,
    Limit,
    MinLimit,
    SafetyConfig,
    StrokeLimit,
    needed_sensors,
    rule_sensors,
)
from ehs_bench.safety.rules import build_rules
from ehs_bench.safety.supervisor import Supervisor, Trip, Verdict, trip_text

__all__ = [
    "FIELD_SENSORS",
    "MODE_OF",
    "RULE_SENSORS",
    "VENTED_ZERO",
    "Action",
    "CountLimit",
    "CycleInput",
    "Limit",
    "MinLimit",
    "Mode",
    "Rule",
    "SafetyConfig",
    "StrokeLimit",
    "SupervisedRig",
    "Supervisor",
    "Trip",
    "Verdict",
    "build_rules",
    "needed_sensors",
    "rule_sensors",
    "trip_text",
]

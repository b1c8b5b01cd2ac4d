"""The /bench/cycle record: every field's group, name, kind and source, said in one list.

`CycleRecord` lists the fields of one cycle's message with, beside each, where its value
comes from: a Python expression over the cycle's step outputs (`CycleState`, named `c`) and
the drivers' clients (each sensor as `s_<name>`, the valve as `valve`). From that one list come
both the layout the log's schema and encoder are made from (`layout`) and the function that
gives a cycle's values in the same order (`compile`), so the two cannot drift apart.

`compile` generates that function's source once and compiles it (as dataclasses build their
__init__): a cycle then builds its tuple at the speed of code written out by hand, with no
lookup by name. The sources are the fixed expressions below, never config text.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from math import nan
from typing import Any

from ehs_bench.controllers import Command, Measurement
from ehs_bench.logformat import CycleLayout
from ehs_bench.references import RefSample

NUM, INT, BOOL = "number", "integer", "boolean"
# the message's groups after t and cycle, in order (each present even when empty), then
# "plant" on a simulated rig
GROUPS = ("reference", "measurement", "stale", "status", "current", "controller")
_NAN_MEAS = Measurement(nan, nan, nan, nan, nan, nan, nan)


@dataclass(slots=True)
class CycleState:
    """One cycle's step outputs (read -> update -> write), refilled every cycle; the record's
    sources read them as `c.<field>`."""

    t: float = 0.0  # control time [s]
    n: int = 0  # cycle number
    stamp: float = 0.0  # the bus clock this cycle's frames carry
    r: RefSample = field(default_factory=lambda: RefSample(nan, nan, nan, nan))
    m: Measurement = field(default_factory=lambda: _NAN_MEAS)
    cmd: Command = field(default_factory=lambda: Command(nan))
    u_req: float = nan  # the controller's request [mA]
    sat: bool = False  # the request beyond the current limit
    u_app: float = nan  # the setpoint the valve received, as encoded [mA]
    x_true: tuple[float, ...] = ()  # the simulated plant's state, when there is one


@dataclass(frozen=True, slots=True)
class RecordField:
    """One field of the cycle message: its group, name, JSON kind and value's source."""

    group: str
    name: str
    kind: str
    source: str


class CycleRecord:
    """The fields of a bench's /bench/cycle message, each with its source, in log order."""

    def __init__(
        self,
        sensor_names: list[str],
        internal_names: tuple[str, ...],
        truth_keys: tuple[str, ...] | None,
    ) -> None:
        for name in sensor_names:
            if not name.isidentifier():
                raise ValueError(f"sensor name {name!r} is not an identifier")
        devices = [*(f"s_{n}" for n in sensor_names), "valve"]
        names = [*sensor_names, "valve"]
        statuses = [*(f"s_{n}.status" for n in sensor_names), "valve.status_word"]
        fields = [
            *(RecordField("reference", n, NUM, f"c.r.{n}") for n in ("x", "v", "a", "j")),
            *(RecordField("measurement", n, NUM, f"c.m.{n}") for n in Measurement.FIELDS),
            *(
                RecordField("stale", n, BOOL, f"not {d}.fresh")
                for n, d in zip(names, devices, strict=True)
            ),
            *(RecordField("status", n, INT, s) for n, s in zip(names, statuses, strict=True)),
            RecordField("current", "requested_ma", NUM, "c.u_req"),
            RecordField("current", "applied_ma", NUM, "c.u_app"),
            RecordField("current", "saturated", BOOL, "c.sat"),
            *(
                RecordField("controller", n, NUM, f"float(internals[{i}])")
                for i, n in enumerate(internal_names)
            ),
        ]
        if truth_keys is not None:
            fields += [
                RecordField("plant", n, NUM, f"c.x_true[{i}]") for i, n in enumerate(truth_keys)
            ]
        self.sensor_names = tuple(sensor_names)
        self.fields = tuple(fields)  # after t and cycle, which every message starts with
        order = [*GROUPS, "plant"] if truth_keys is not None else GROUPS
        self.layout = CycleLayout(
            tuple((g, tuple((f.name, f.kind) for f in fields if f.group == g)) for g in order)
        )

    def source(self) -> str:
        """The record function's source: t, cycle, then every field's source in order."""
        values = ",\n        ".join(["c.t", "c.n", *(f.source for f in self.fields)])
        return (
            "def cycle_values(c):\n"
            "    internals = c.cmd.internals\n"
            f"    return (\n        {values},\n    )\n"
        )

    def compile(
        self, sensors: Mapping[str, Any], valve: Any
    ) -> Callable[[CycleState], tuple[Any, ...]]:
        """The function giving a cycle's values in the layout's order, bound to these clients
        (the drivers' sensor clients by name, and the valve's)."""
        env: dict[str, Any] = {f"s_{n}": sensors[n] for n in self.sensor_names}
        env["valve"] = valve
        env["float"] = float
        namespace: dict[str, Any] = {}
        exec(compile(self.source(), "<cycle record>", "exec"), env, namespace)  # noqa: S102
        fn: Callable[[CycleState], tuple[Any, ...]] = namespace["cycle_values"]
        return fn

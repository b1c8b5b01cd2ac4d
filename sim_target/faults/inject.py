"""The `--inject` form of a fault: KIND@T_S[:key=value,...], with the sensor kinds' shorthands.

The kinds and the shorthands come from the registry (a kind's `shorthand` class attribute);
the values are read as `--set` reads them (ehs_bench.core.values: YAML 1.2)."""

from __future__ import annotations

import math
from typing import Any

from pydantic import ValidationError

from ehs_bench.core.loading import ConfigError, describe
from ehs_bench.core.values import read_value
from sim_target.faults.base import REGISTRY, SENSOR_NAMES
from sim_target.faults.spec import FAULT_KINDS, SPEC, FaultSpec

_SHORTHAND = {c.shorthand: kind for kind, c in REGISTRY.items() if c.shorthand is not None}
_FORM = "KIND@T_S[:key=value,...], e.g. lvdt_dropout@2.0 or frame_loss@1.5:p=0.2,sensor=lvdt"


def _kinds_hint() -> str:
    return (
        f"kinds: {', '.join(FAULT_KINDS)}; or SENSOR_{{{'|'.join(_SHORTHAND)}}} with SENSOR "
        f"one of {', '.join(SENSOR_NAMES)}"
    )


def _kind(kind_text: str, where: str) -> dict[str, Any]:
    """{kind} for a kind's name, {kind, sensor} for a shorthand SENSOR_SHORTHAND."""
    if kind_text in REGISTRY:
        return {"kind": kind_text}
    for suffix, kind in _SHORTHAND.items():
        sensor = kind_text.removesuffix(f"_{suffix}")
        if sensor != kind_text and sensor in SENSOR_NAMES:
            return {"kind": kind, "sensor": sensor}
    raise ValueError(f"{where}: unknown fault kind {kind_text!r}; {_kinds_hint()}")


def _start(time_text: str, where: str) -> float:
    try:
        at_s = float(time_text)
    except ValueError:
        raise ValueError(
            f"{where}: start time {time_text.strip()!r} is not a number of seconds; "
            f"expected {_FORM}"
        ) from None
    if not math.isfinite(at_s):
        raise ValueError(f"{where}: start time {time_text.strip()!r} is not finite")
    return at_s


def _add_params(data: dict[str, Any], params: str, where: str) -> None:
    for item in params.split(","):
        key, eq, value = item.partition("=")
        key = key.strip()
        if not eq or not key:
            raise ValueError(f"{where}: parameter {item.strip()!r} is not key=value")
        if key in ("kind", "at_s"):
            raise ValueError(f"{where}: {key} is set by KIND@T_S, not as a parameter")
        if key in data:
            raise ValueError(f"{where}: {key} is given twice")
        try:
            data[key] = read_value(value, where, key)
        except ConfigError as exc:
            raise ValueError(str(exc)) from None


def parse_inject(text: str) -> FaultSpec:
    """A fault from the CLI form KIND@T_S[:key=value,...].

    KIND is a fault kind, or a shorthand SENSOR_dropout / SENSOR_frozen / SENSOR_spike /
    SENSOR_broken_wire / SENSOR_noise_burst that sets `sensor`; T_S is at_s in seconds. Values
    are read as `--set` reads them (ehs_bench.core.values: YAML 1.2). Errors are ValueError
    with one line that starts with `--inject TEXT:` and names the bad part.
    """
    where = f"--inject {text}"
    head, at, rest = text.strip().partition("@")
    kind_text = head.strip()
    if not at or not kind_text:
        raise ValueError(f"{where}: expected {_FORM}; {_kinds_hint()}")
    data = _kind(kind_text, where)
    time_text, colon, params = rest.partition(":")
    data["at_s"] = _start(time_text, where)
    if colon:
        _add_params(data, params, where)
    try:
        return SPEC.validate_python(data)
    except ValidationError as exc:
        model = REGISTRY[data["kind"]]
        raise ValueError(f"{where}: {describe(exc, model=model, data=data)}") from None

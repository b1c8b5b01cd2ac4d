"""The one grammar for values given on the command line: `--set KEY=VALUE`, `--grid
KEY=V1,V2,...` and the parameters of `--inject KIND@T_S:key=value,...`.

A value is read as a YAML 1.2 flow value, as the config files read it (`config.loading`):
2e3 and 1.5 are floats, 20 and 0x10 ints, true/false bools, null, [1, 2] a list, anything else
a string. `value_text` writes a value back in the same grammar, so a printed command line reads
back to the same values.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import yaml

from ehs_bench.core.loading import ConfigError, YAML12Loader, clip


def _read(raw: str, flag: str, key: str, what: str) -> Any:
    try:
        return yaml.load(raw, Loader=YAML12Loader)  # noqa: S506 - a SafeLoader
    except yaml.YAMLError as exc:
        problem = getattr(exc, "problem", None) or str(exc)
        raise ConfigError(
            f"{flag} {clip(key)}: cannot read {clip(repr(raw.strip()))} as {what}: {problem}"
        ) from None


def split_assignment(text: str, flag: str, form: str) -> tuple[str, str]:
    """`KEY=RAW` into (KEY, RAW); ConfigError naming the flag and the expected `form`."""
    key, sep, raw = text.partition("=")
    key = key.strip()
    if not sep or not key:
        raise ConfigError(f"{flag} {clip(text)}: expected {form}")
    return key, raw


def read_value(raw: str, flag: str = "--set", key: str = "") -> Any:
    """One value (a mapping is refused: a value on the command line is a scalar or a list)."""
    value = _read(raw.strip() or "null", flag, key, "a YAML value")
    if isinstance(value, dict):
        raise ConfigError(f"{flag} {key}: expected a number, bool, null or list, got a mapping")
    return value


def read_values(raw: str, flag: str = "--grid", key: str = "") -> list[Any]:
    """Comma-separated values (`1500,3000`, `[1,2],[3,4]`), at least one, no mapping."""
    values = _read(f"[{raw}]", flag, key, "comma-separated YAML values")
    if not isinstance(values, list) or not values:
        raise ConfigError(f"{flag} {key}: expected at least one value, e.g. {key}=1,2")
    if any(isinstance(v, dict) for v in values):
        raise ConfigError(f"{flag} {key}: expected numbers, bools, null or lists, got a mapping")
    return values


def read_assignments(texts: Sequence[str] | None, flag: str = "--set") -> dict[str, Any]:
    """Several `KEY=VALUE` flags into one mapping; a key given twice is an error."""
    out: dict[str, Any] = {}
    for text in texts or ():
        key, raw = split_assignment(text, flag, "key=value, e.g. --set kp=2000")
        if key in out:
            raise ConfigError(f"{flag} {key}: given twice")
        out[key] = read_value(raw, flag, key)
    return out


def value_text(value: Any) -> str:
    """A value as `read_value` reads it back: 1500.0, 1e-05, null, true, [1, 2], .inf."""
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, float):
        if math.isnan(value):
            return ".nan"
        if math.isinf(value):
            return ".inf" if value > 0 else "-.inf"
        return repr(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(value_text(v) for v in value) + "]"
    return str(value)


def number_text(value: float | None, fmt: str = ".4f", scale: float = 1.0, width: int = 0) -> str:
    """A number for a table or a summary line: `n/a` for a missing or non-finite one."""
    if value is None or not math.isfinite(value):
        return f"{'n/a':>{width}s}"
    return f"{value * scale:>{width}{fmt}}"

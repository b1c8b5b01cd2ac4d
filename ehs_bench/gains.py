"""The one gains merge: a controller's raw gains with overrides, validated against its `Gains`.

`run` and `check` (`--set`), `sweep` (`--grid`, each value and each point) and `rerun` (`--set`
over a log's gains) all merge the same way: the overrides replace the raw gains key by key, the
result is validated by the controller's `Gains` model, and an error names where the bad value
came from: the flag (`--set KEY: ...`, `--grid KEY: ...`) when the key is an override, else the
file (`FILE: controller.gains.KEY: ...`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from pydantic import ValidationError

from drivers.schema import Strict
from ehs_bench.controllers import Controller
from ehs_bench.core.loading import ConfigError, describe

__all__ = ["merge_gains"]


def merge_gains(
    cls: type[Controller],
    raw: Mapping[str, Any],
    overrides: Mapping[str, Any],
    *,
    flag: str = "--set",
    where: str | None = None,
) -> tuple[Strict, dict[str, Any]]:
    """(the validated `cls.Gains`, the merged raw mapping) of `raw` with `overrides` over it.

    ConfigError, phrased `{flag} KEY: problem (NAME gains)` when the first problem is in a key
    of `overrides`, or when `where` is None (the raw gains are known to be good: every problem
    is the flag's); else `{where}: controller.gains.KEY: problem` (the file the raw gains came
    from). `flag` may carry a point's label: `--grid kp=1500, ki=2:`.
    """
    merged = dict(raw) | dict(overrides)
    try:
        return cls.Gains.model_validate(merged), merged
    except ValidationError as exc:
        loc = exc.errors()[0]["loc"]
        if where is None or (loc and loc[0] in overrides):
            text = describe(exc, model=cls.Gains, data=merged)
            raise ConfigError(f"{flag} {text} ({cls.name} gains)") from None
        text = describe(exc, "controller.gains", model=cls.Gains, data=merged)
        raise ConfigError(f"{where}: {text}") from None

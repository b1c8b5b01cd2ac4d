"""The controller registry: every controller a run can name, listed by `ehs-bench controllers`."""

from __future__ import annotations

from typing import Any

from drivers.schema import Strict
from ehs_bench.controllers.base import Check, Command, ControlContext, Controller, Measurement
from ehs_bench.controllers.ch3 import BacksteppingHGO, PassivityHGO
from ehs_bench.controllers.ch4 import Flatness, FlatnessDOB, FlatnessFriedland
from ehs_bench.controllers.ch5 import BLF, BLFDOB, BLFHGDOB, CLF
from ehs_bench.controllers.pi_ff import PIFF

# Any: the registry holds laws with different Gains types (an existential, not a missing type)
REGISTRY: dict[str, type[Controller[Any]]] = {
    c.name: c
    for c in (
        PIFF,
        PassivityHGO,
        BacksteppingHGO,
        Flatness,
        FlatnessDOB,
        FlatnessFriedland,
        CLF,
        BLF,
        BLFHGDOB,
        BLFDOB,
    )
}

__all__ = [
    "Check",
    "Command",
    "ControlContext",
    "Controller",
    "Measurement",
    "REGISTRY",
    "lookup",
    "build",
]


def lookup(name: str) -> type[Controller[Any]]:
    """The controller class called `name`; KeyError lists the known names."""
    try:
        return REGISTRY[name]
    except KeyError:
        raise KeyError(
            f"unknown controller {name!r}; known: {', '.join(sorted(REGISTRY))}"
        ) from None


def build(name: str, gains: Strict, ctx: ControlContext) -> Controller[Any]:
    """A controller with validated gains (an instance of its Gains class)."""
    return lookup(name)(gains, ctx)

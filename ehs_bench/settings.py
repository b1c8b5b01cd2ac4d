"""Config keys on the command line: `--set plant_scale.h1=0.8`, `--grid load.force_N=...`,
`--vary reference.amplitude_m=...`. A dotted key names a value of the rig's `simulation` block
(its roots `plant`, `plant_scale`, `load`, `noise`) or of the experiment's `reference`; a key
without a dot is a controller gain. The values are applied to the loaded files and validated
as the files are, so a bad one is refused before anything runs, naming the flag and the key.

`plant.*` changes the simulated plant only: the controllers' nominal model stays the rig
file's (its `model`, else the file's `simulation.plant`), as a real actuator differs from its
datasheet without the controller knowing. `plant_scale.*` says the same as a factor."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ehs_bench.config import ExperimentConfig, Rig, checked_rig
from ehs_bench.core.loading import ConfigError, validate
from ehs_bench.core.values import value_text
from sim_target.config import SimulationConfig

RIG_ROOTS = ("plant", "plant_scale", "load", "noise")  # under the rig's `simulation`
EXPERIMENT_ROOTS = ("reference",)
OPEN_MAPPINGS = ("plant_scale",)  # mappings whose keys the schema checks, not the dump


def is_config_key(key: str) -> bool:
    """A dotted key (a file's value), as opposed to a gain."""
    return "." in key


def split_settings(values: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """(gains, config keys) of one mapping of `--set`-style assignments."""
    gains = {k: v for k, v in values.items() if not is_config_key(k)}
    return gains, {k: v for k, v in values.items() if is_config_key(k)}


def check_key(key: str, flag: str) -> str:
    """The root of a dotted key, or ConfigError naming the flag and the roots there are."""
    root, _, rest = key.partition(".")
    if root not in RIG_ROOTS + EXPERIMENT_ROOTS or not rest or "" in rest.split("."):
        raise ConfigError(
            f"{flag} {key}: not a key this flag sets; expected a controller gain (kp), or a "
            f"dotted key under {', '.join(RIG_ROOTS)} (the rig's simulation block) or "
            f"{', '.join(EXPERIMENT_ROOTS)} (the experiment), e.g. plant_scale.h1"
        )
    return root


def _put(data: dict[str, Any], parts: list[str], value: Any, flag: str, key: str) -> None:
    """data[parts[0]]...[parts[-1]] = value, every step but an open mapping's leaf existing."""
    node = data
    for i, part in enumerate(parts):
        last = i == len(parts) - 1
        open_mapping = last and i > 0 and parts[i - 1] in OPEN_MAPPINGS  # a new leaf only
        if not isinstance(node, dict) or (part not in node and not open_mapping):
            where = ".".join(parts[:i]) or parts[0]
            known = ", ".join(sorted(node)) if isinstance(node, dict) else "none (not a mapping)"
            raise ConfigError(f"{flag} {key}: {where} has no key {part!r}; its keys: {known}")
        if last:
            node[part] = value
        else:
            node = node[part]


def apply_settings(
    experiment: ExperimentConfig,
    experiment_path: Path,
    rig: Rig,
    values: Mapping[str, Any],
    flag: str = "--set",
) -> tuple[ExperimentConfig, Rig]:
    """The experiment and rig with the dotted `values` applied and validated (the gains among
    `values` are left for the plan); ConfigError naming `flag KEY=VALUE`."""
    _, config = split_settings(values)
    if not config:
        return experiment, rig
    rig_data: dict[str, Any] | None = None
    exp_data: dict[str, Any] | None = None
    for key, value in config.items():
        root = check_key(key, flag)
        parts = key.split(".")
        if root in RIG_ROOTS:
            if rig.simulation is None:
                raise ConfigError(
                    f"{flag} {key}: {rig.path} has no `simulation` block: a real rig's "
                    "plant is not set from the command line"
                )
            if rig_data is None:
                rig_data = rig.simulation.model_dump()
            _put(rig_data, parts, value, flag, key)
        else:
            if exp_data is None:
                exp_data = experiment.model_dump()
            _put(exp_data, parts, value, flag, key)
    where = f"{flag} " + ", ".join(f"{k}={value_text(v)}" for k, v in config.items())
    if rig_data is not None and rig.simulation is not None:
        # only the simulation block changed: validated alone (the devices, whose descriptions
        # are the costly part, stay as loaded), then the checks across the blocks
        sim = validate(SimulationConfig, rig_data, where, prefix="simulation")
        model = rig.config.model or rig.simulation.plant  # the controllers keep the nominal
        cfg = rig.config.model_copy(update={"simulation": sim, "model": model})
        rig = checked_rig(cfg, rig.path, where)
    if exp_data is not None:
        experiment = validate(ExperimentConfig, exp_data, where)
    return experiment, rig

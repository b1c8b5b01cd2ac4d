"""A logged run's pieces rebuilt from its metadata alone: the rig and the experiment (validated
as the files are), the controller and its gains (`gains.merge_gains`, as `run --controller` and
`--set` merge them)."""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from drivers.schema import Strict
from ehs_bench.config import ExperimentConfig, Rig, RigConfig, _check_simulation
from ehs_bench.controllers import Controller, lookup
from ehs_bench.core.loading import ConfigError, validate
from ehs_bench.gains import merge_gains
from ehs_bench.logread import LogError, RunLog
from ehs_bench.plan import Plan

REQUESTED = "current.requested_ma"


# -- the run's pieces, from the log's metadata ---------------------------------------------
def config_json(log: RunLog, name: str) -> dict[str, Any]:
    try:
        return json.loads(log.metadata["config"][name])
    except KeyError:
        raise LogError(f"{log.path}: no config.{name} in the log's metadata") from None
    except json.JSONDecodeError as exc:
        raise LogError(f"{log.path}: config.{name} is not JSON: {exc}") from None


def rig_from_log(log: RunLog) -> Rig:
    """The logged rig, validated as `config.load_rig` validates a rig file (RigConfig, then
    SimulationConfig and its load-time checks for a simulated rig), without any file: the
    logged JSON already has its `extends` chain resolved."""
    data = config_json(log, "rig")
    where = f"{log.path}: config.rig"
    cfg: RigConfig = validate(RigConfig, data, where)
    if cfg.simulation is not None:
        _check_simulation(cfg.simulation, Path(where), None)
    return Rig(cfg, Path(log.metadata["config"].get("rig_path") or where))


def experiment_from_log(
    log: RunLog, changes: Mapping[str, Any] | None = None
) -> tuple[ExperimentConfig, Path]:
    """The logged (resolved) experiment, with top-level `changes` applied, validated; and the
    path it was loaded from (for names and messages)."""
    data = config_json(log, "experiment") | dict(changes or {})
    exp: ExperimentConfig = validate(ExperimentConfig, data, f"{log.path}: config.experiment")
    path = Path(log.metadata["config"].get("experiment_path") or log.path)
    return exp, path


def resolve_gains(
    log: RunLog, controller: str | None, overrides: Mapping[str, Any] | None
) -> tuple[type[Controller], Strict, Strict | None, str]:
    """(class, gains, logged gains or None, logged name) for the rerun (`gains.merge_gains`)."""
    exp = config_json(log, "experiment")
    choice = exp.get("controller") or {}
    logged_name = choice.get("name", "pi_ff")
    logged_raw = choice.get("gains", {})
    name = controller or logged_name
    try:
        cls = lookup(name)
    except KeyError as exc:
        where = "--controller" if controller else f"{log.path}: config.experiment.controller"
        raise ConfigError(f"{where}: {exc.args[0]}") from None
    logged_cls = None
    try:
        logged_cls = lookup(logged_name)
    except KeyError:
        pass
    logged = None
    if logged_cls is not None:
        try:  # None if they no longer validate (a log from another version): not the same
            logged = logged_cls.Gains.model_validate(logged_raw)
        except ValidationError:
            pass
    # as `run --controller`: gains written for another controller do not carry over
    base = dict(logged_raw) if name == logged_name else {}
    gains, _ = merge_gains(cls, base, overrides or {}, where=f"{log.path}: config.experiment")
    return cls, gains, logged, logged_name


def controller_from_log(
    log: RunLog, controller: str | None = None, overrides: Mapping[str, Any] | None = None
) -> Controller:
    """The controller a run of this log would build (`bench.Plan.context()`: period 1/rate_hz,
    the valve's current limit, the rig's nominal model), with `controller`/`overrides`."""
    cls, gains, _, _ = resolve_gains(log, controller, overrides)
    return build_controller(log, cls, gains)[0]


def build_controller(log: RunLog, cls: type[Controller], gains: Strict) -> tuple[Controller, Rig]:
    rig = rig_from_log(log)
    exp, exp_path = experiment_from_log(log)
    if cls.needs_model and rig.model is None:
        raise ConfigError(
            f"{log.path}: config.rig: model: {cls.name} is model-based and the logged rig gives "
            "no nominal model (a `model` block, or a `simulation` block whose plant serves as one)"
        )
    # a Plan only for its context(): the very expression a run hands its controller
    plan = Plan(exp, exp_path, rig, cls, gains, exp.mode, log.path.parent, "rerun")
    try:
        return cls(gains, plan.context()), rig
    except ValueError as exc:
        raise ConfigError(f"{cls.name} on the logged rig {rig.config.name}: {exc}") from None

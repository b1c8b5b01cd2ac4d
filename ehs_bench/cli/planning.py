"""From the command line to a validated plan (shared by `run`, `check` and `sweep`): the files
loaded, the flags applied and checked, nothing opened yet."""

from __future__ import annotations

import argparse
import math
import os
import sys
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ehs_bench.cli.common import check_out_dir
from ehs_bench.config import ExperimentConfig, Rig, load_experiment, load_rig
from ehs_bench.core.errors import ConfigError
from ehs_bench.core.values import read_assignments
from ehs_bench.plan import Plan, check_length, plan_run
from ehs_bench.settings import apply_settings, split_settings
from ehs_bench.sweep import DaskPool, dask_engine, default_out_dir, run_flags, shared_bus


def load_inputs(args: argparse.Namespace) -> tuple[ExperimentConfig, Rig]:
    """The experiment (with --mode and --rate applied) and the rig, loaded and validated
    (shared by `run`, `check` and `sweep`)."""
    mode = getattr(args, "mode", None)
    exp, rig_path = load_experiment(args.experiment)
    if mode:
        exp = exp.model_copy(update={"mode": mode})
    if args.rate is not None:
        if not (args.rate > 0 and math.isfinite(args.rate)):
            raise ConfigError(f"--rate: expected a positive rate in Hz, got {args.rate:g}")
        exp = exp.model_copy(update={"rate_hz": args.rate})
    rig_file = args.rig or rig_path
    where = "--rig" if args.rig else f"{args.experiment}: rig"  # where the path came from
    if not rig_file.exists():
        raise ConfigError(f"{where}: {rig_file}: file not found")
    if not rig_file.is_file():
        raise ConfigError(f"{where}: {rig_file}: is not a file")
    return exp, load_rig(rig_file)


def load_plan(args: argparse.Namespace) -> Plan:
    """Experiment + rig + controller, validated (shared by `run` and `check`)."""
    overrides = read_assignments(args.set)
    exp, rig = load_inputs(args)
    exp, rig = apply_settings(exp, args.experiment, rig, overrides)
    gains, _ = split_settings(overrides)
    plan = plan_run(
        exp,
        args.experiment,
        rig,
        controller=args.controller,
        out_dir=getattr(args, "out", None),
        mode_flag=bool(getattr(args, "mode", None)),
        rate_flag=args.rate is not None,
        force_gains=getattr(args, "force_gains", True),  # `check` reports, it does not refuse
        inject=tuple(getattr(args, "inject", ())),
        gain_overrides=gains,
    )
    return plan


def run_length(args: argparse.Namespace, plan: Plan) -> float:
    """The run's length in s (--duration or the file's), checked with the rate and the faults
    (`bench.check_length`; shared by `run` and `check`)."""
    exp = plan.experiment
    flag = getattr(args, "duration", None)
    duration = exp.duration_s if flag is None else flag
    if not (duration > 0 and math.isfinite(duration)):
        raise ConfigError(f"--duration: expected a positive number of seconds, got {duration}")
    where = [f for f, v in (("--duration", flag), ("--rate", args.rate)) if v]
    if flag is None:  # the length comes from the file
        where.append(f"{args.experiment}: duration_s")
    check_length(duration, exp.rate_hz, " with ".join(where), plan.faults, plan.fault_labels)
    return duration


def plan_with_length(args: argparse.Namespace) -> tuple[Plan, float, int]:
    """The plan, the run's length [s] and its seed, every flag checked (`run`)."""

    plan = load_plan(args)
    exp = plan.experiment
    duration = run_length(args, plan)
    seed = exp.seed if args.seed is None else args.seed
    if seed < 0:
        raise ConfigError(f"--seed: expected a non-negative integer, got {seed}")
    check_out_dir(plan.out_dir, "--out" if args.out else f"{args.experiment}: log.dir")
    return plan, duration, seed


@dataclass(frozen=True)
class StudyInputs:
    """What `sweep` and `montecarlo` start from: the files with --rate and --set's dotted keys
    applied, the gains every point shares, the engine (None: the plain process pool), the
    study's folder (checked writable), and the `run` flags every point shares (`run_flags`)."""

    experiment: ExperimentConfig
    rig: Rig
    gains: dict[str, Any]
    engine: DaskPool | None
    out: Path
    base_args: tuple[str, ...]


def study_inputs(
    args: argparse.Namespace, varied: Iterable[str], flag: str, controller: str | None
) -> StudyInputs:
    """The shared start of a study (`sweep`, `montecarlo`: `args.command`); a key both `--set`
    and `varied` (by `flag`) is refused. `controller`: the one every point runs, if one."""
    gains, config = split_settings(read_assignments(args.set))
    for key in sorted(set(varied) & (gains.keys() | config.keys())):
        word = "swept" if flag == "--grid" else "varied"
        raise ConfigError(f"{flag} {key}: also given with --set; a key is fixed or {word}")
    exp, rig = load_inputs(args)
    exp, rig = apply_settings(exp, args.experiment, rig, config)
    command = args.command

    def on_start(line: str) -> None:
        print(f"{command}: {line}", file=sys.stderr)

    engine = dask_engine(
        jobs=args.jobs,
        workers=args.workers,
        scheduler=args.scheduler,
        shared_bus=shared_bus(rig),
        on_start=None if args.json else on_start,
        default_workers=os.cpu_count() or 1,
    )
    if args.out is not None:
        out, where = args.out, "--out"
    else:
        out = default_out_dir(exp, args.experiment, command)
        where = f"{args.experiment}: log.dir"
    if engine is not None:  # a worker elsewhere writes the logs where this path points
        out = out.absolute()
    check_out_dir(out, where)
    base = run_flags(
        args.experiment,
        rig_path=args.rig,
        controller=controller,
        sets=args.set,
        rate_hz=args.rate,
        duration_s=args.duration,
        seed=args.seed,
    )
    return StudyInputs(exp, rig, gains, engine, out, base)

"""A sweep's grid and its plan: `--grid` parsed, every point validated and planned as
`ehs-bench run` would plan it (`plan_sweep`), and the `run` command line that reruns a point on
its own (`run_flags`, `run_command`)."""

from __future__ import annotations

import dataclasses
import itertools
import math
import os
import shlex
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ehs_bench.config import ExperimentConfig, Rig
from ehs_bench.core.loading import ConfigError
from ehs_bench.core.values import read_values, split_assignment, value_text
from ehs_bench.gains import merge_gains
from ehs_bench.plan import Plan, check_length, plan_run
from ehs_bench.settings import apply_settings, is_config_key

MAX_POINTS = 500  # a bigger grid is almost surely a typo (and hours of runs)
SPECIAL = ("rate_hz", "seed")  # grid axes that are not controller gains
IN_PROCESS_BUSES = ("ehs_loopback", "virtual")  # one bus per process: parallel runs never meet


# -- the grid ------------------------------------------------------------------------------
def parse_grid(texts: Sequence[str] | None) -> dict[str, tuple[Any, ...]]:
    """`--grid KEY=V1,V2,...` flags into {key: values}, in the order given.

    The values are read as one YAML 1.2 flow sequence, so each is read like a `--set` value
    (2e3 a float, 20 an int, null, true) and a list value is written in brackets
    (`--grid alpha=[1,2],[3,4]`). Only the form is checked here; `plan_sweep` checks the keys
    and values against the controller.
    """
    out: dict[str, tuple[Any, ...]] = {}
    for text in texts or ():
        key, raw = split_assignment(text, "--grid", "KEY=V1,V2,..., e.g. --grid kp=1500,3000")
        if key in out:
            raise ConfigError(f"--grid {key}: given twice")
        values = read_values(raw, "--grid", key)
        seen: set[str] = set()
        for v in values:
            number = isinstance(v, (int, float)) and not isinstance(v, bool)
            tag = f"number:{float(v)!r}" if number else f"{type(v).__name__}:{v!r}"  # 1 == 1.0
            if tag in seen:
                raise ConfigError(f"--grid {key}: value {value_text(v)} given twice")
            seen.add(tag)
        out[key] = tuple(values)
    return out


def short_value(value: Any) -> str:
    """A value for the table: 1500 rather than 1500.0, unless that would hide a digit."""
    if isinstance(value, float) and math.isfinite(value):
        text = format(value, "g")
        return text if float(text) == value else repr(value)
    return value_text(value)


@dataclass(frozen=True)
class Point:
    """One validated point of the grid: its values, and the run that realises them."""

    index: int  # position in the grid's product, in the order the axes were given
    values: dict[str, Any]  # grid key -> this point's value, as given on the command line
    plan: Plan
    seed: int
    duration_s: float
    failed_checks: tuple[str, ...] = ()  # necessary gain conditions that fail (--force-gains)
    sample: int | None = None  # a Monte Carlo point's sample (its values), shared by controllers

    def label(self) -> str:
        """`kp=1500, ki=200`: the point as the table and messages name it."""
        return values_label(self.values)


@dataclass(frozen=True)
class Sweep:
    """A validated sweep, ready to run: nothing has been opened or written yet."""

    experiment_path: Path
    name: str
    controller: str
    rig: str
    grid: dict[str, tuple[Any, ...]]
    points: tuple[Point, ...]
    out_dir: Path
    base_args: tuple[str, ...] = ()  # `ehs-bench run` flags every point shares (see run_command)


def values_label(values: Mapping[str, Any]) -> str:
    return ", ".join(f"{k}={short_value(v)}" for k, v in values.items())


def check_special(key: str, values: tuple[Any, ...], rig: Rig, flag: str = "--grid") -> None:
    """The special axes' values: seeds non-negative ints, rates positive Hz the rig allows."""
    for v in values:
        if key == "seed" and (not isinstance(v, int) or isinstance(v, bool) or v < 0):
            raise ConfigError(f"{flag} seed: expected non-negative integers, got {value_text(v)}")
        if key == "rate_hz":
            number = isinstance(v, (int, float)) and not isinstance(v, bool)
            if not (number and math.isfinite(v) and v > 0):
                raise ConfigError(
                    f"{flag} rate_hz: expected positive rates in Hz, got {value_text(v)}"
                )
            if v > rig.config.max_rate_hz:
                raise ConfigError(
                    f"{flag} rate_hz={short_value(v)}: exceeds the rig's max_rate_hz "
                    f"{rig.config.max_rate_hz:g} ({rig.path})"
                )


def _check_request(
    experiment: ExperimentConfig,
    experiment_path: Path,
    rig: Rig,
    grid: Mapping[str, tuple[Any, ...]],
    sets: Mapping[str, Any],
    *,
    rate_flag: bool,
    duration_s: float | None,
    seed: int | None,
) -> float:
    """What a sweep refuses before planning any run: a real rig or realtime mode, no grid, a
    key both fixed and swept, too many points, a bad length or seed or special axis; the
    length of each run [s]."""
    check_lockstep_rig(
        experiment,
        experiment_path,
        rig,
        "a sweep",
        " (sweeping gains unattended on hydraulics is unsafe); run each point with "
        "`ehs-bench run` instead",
    )
    if not grid:
        raise ConfigError("--grid: expected at least one, e.g. --grid kp=1500,3000")
    for key, flag, given in (
        ("rate_hz", "--rate", rate_flag),
        ("seed", "--seed", seed is not None),
    ):
        if key in grid and given:
            raise ConfigError(f"--grid {key}: also given with {flag}; a key is fixed or swept")
    for key in grid:
        if key in sets:
            raise ConfigError(f"--grid {key}: also given with --set; a key is fixed or swept")
    n_points = math.prod(len(v) for v in grid.values())
    if n_points > MAX_POINTS:
        sizes = " x ".join(str(len(v)) for v in grid.values())
        raise ConfigError(f"--grid: {sizes} = {n_points} points; a sweep runs at most {MAX_POINTS}")
    duration = check_length_and_seed(experiment, duration_s, seed)
    for key in SPECIAL:
        if key in grid:
            check_special(key, tuple(grid[key]), rig)
    return duration


def check_lockstep_rig(
    experiment: ExperimentConfig, experiment_path: Path, rig: Rig, what: str, advice: str = ""
) -> None:
    """A study (`what`: "a sweep") runs on a simulated rig, in lockstep; ConfigError if not."""
    if not rig.simulated:
        raise ConfigError(
            f"{rig.path}: no `simulation` block: {what} runs only on a simulated rig, in "
            f"lockstep{advice}"
        )
    if experiment.mode == "realtime":
        raise ConfigError(
            f"{experiment_path}: mode: {what} runs in lockstep only; the file asks for realtime"
        )


def check_length_and_seed(
    experiment: ExperimentConfig, duration_s: float | None, seed: int | None
) -> float:
    """Each run's length [s] (--duration, else the file's), and --seed, checked."""
    duration = experiment.duration_s if duration_s is None else duration_s
    if not (duration > 0 and math.isfinite(duration)):
        raise ConfigError(f"--duration: expected a positive number of seconds, got {duration}")
    if seed is not None and seed < 0:
        raise ConfigError(f"--seed: expected a non-negative integer, got {seed}")
    return duration


def plan_shared(
    experiment: ExperimentConfig,
    experiment_path: Path,
    rig: Rig,
    *,
    controller: str | None,
    out_dir: Path,
    rate_flag: bool,
    sets: Mapping[str, Any],
    rate_where: str | None = None,
) -> tuple[Plan, dict[str, Any]]:
    """What a study's points share, planned once: the controller, the shared --set gains, the
    rig's model and max rate, the faults; and the experiment's own gains for that controller
    (none if --controller names another), the base each point's values are merged into."""
    base = plan_run(
        experiment,
        experiment_path,
        rig,
        controller=controller,
        out_dir=out_dir,
        rate_flag=rate_flag,
        force_gains=True,
        gain_overrides=dict(sets) or None,
        rate_where=rate_where,
    )
    choice = base.experiment.controller
    return base, dict(choice.gains) if choice.name == base.controller_cls.name else {}


def check_lengths(
    base: Plan,
    grid: Mapping[str, tuple[Any, ...]],
    duration: float,
    *,
    rate_flag: bool,
    duration_s: float | None,
    flag: str = "--grid",
) -> None:
    """Whole cycles, and every fault inside the run, at each rate the sweep runs
    (`bench.check_length`), the message naming the flags or the file that set the length."""
    path = base.experiment_path
    where_duration = "--duration" if duration_s is not None else f"{path}: duration_s"
    for rate in grid.get("rate_hz", (base.experiment.rate_hz,)):
        if "rate_hz" in grid:
            where = f"{flag} rate_hz={short_value(rate)} with {where_duration}"
        else:
            flags = [f for f, v in (("--duration", duration_s), ("--rate", rate_flag)) if v]
            where = " with ".join(flags) or where_duration
        check_length(duration, rate, where, base.faults, base.fault_labels)


def plan_point(
    base: Plan,
    experiment: ExperimentConfig,
    index: int,
    values: dict[str, Any],
    raw_gains: Mapping[str, Any],
    sets: Mapping[str, Any],
    *,
    controller: str | None,
    rate_flag: bool,
    force_gains: bool,
    seed: int | None,
    duration: float,
    flag: str = "--grid",
    tag: str | None = None,
    sample: int | None = None,
) -> Point:
    """One point planned as `ehs-bench run` with its values would plan it (`experiment` is the
    sweep's, lockstep), with its seed and the gain conditions it fails; ConfigError naming the
    point (`--grid kp=1500, ki=200: ...`)."""
    gains = {k: v for k, v in values.items() if k not in SPECIAL and not is_config_key(k)}
    label = values_label(values)
    exp, rig = apply_settings(
        experiment, base.experiment_path, base.rig, values, flag=f"{flag} {label}:"
    )
    if "rate_hz" in values:
        exp = exp.model_copy(update={"rate_hz": float(values["rate_hz"])})
    rate_where = f"{flag} rate_hz={short_value(values['rate_hz'])}" if "rate_hz" in values else None
    if gains:  # the combination, in case the Gains check keys against each other
        merge_gains(base.controller_cls, raw_gains, gains, flag=f"{flag} {label}:")
    try:
        plan = plan_run(
            exp,
            base.experiment_path,
            rig,
            controller=controller,
            out_dir=base.out_dir,
            rate_flag=rate_flag,
            force_gains=True,
            gain_overrides=(dict(sets) | gains) or None,
            rate_where=rate_where,
        )
    except ConfigError as exc:
        text = str(exc)  # a message about the swept rate names its point already
        raise ConfigError(
            text if text.startswith(f"{flag} ") else f"{flag} {label}: {text}"
        ) from None
    # one log name per point: parallel runs never race for the same file name
    tag = f"p{index:03d}" if tag is None else tag
    plan = dataclasses.replace(plan, name=f"{plan.name}-{tag}", force_gains=force_gains)
    point_seed = values.get("seed", experiment.seed if seed is None else seed)
    failed = tuple(c.name for c in plan.failed_checks())
    return Point(index, values, plan, int(point_seed), duration, failed, sample)


def plan_sweep(
    experiment: ExperimentConfig,
    experiment_path: Path,
    rig: Rig,
    grid: Mapping[str, Sequence[Any]],
    *,
    controller: str | None = None,
    sets: Mapping[str, Any] | None = None,
    rate_flag: bool = False,
    duration_s: float | None = None,
    seed: int | None = None,
    out_dir: Path,
    force_gains: bool = False,
    base_args: Sequence[str] = (),
) -> Sweep:
    """Every point of the grid planned as `ehs-bench run` would plan it; ConfigError (naming
    `--grid KEY`, or the point) for the first that cannot run, before anything starts.

    `experiment` has `--rate` applied already (`rate_flag` says it was given); `sets` are the
    `--set` gains every point shares; `base_args` the `run` flags that reproduce them
    (`run_flags`).
    """
    sets = dict(sets or {})
    axes = {k: tuple(v) for k, v in grid.items()}
    duration = _check_request(
        experiment,
        experiment_path,
        rig,
        axes,
        sets,
        rate_flag=rate_flag,
        duration_s=duration_s,
        seed=seed,
    )
    experiment = experiment.model_copy(update={"mode": "lockstep"})
    if "rate_hz" in axes:  # the file's rate is not run: plan the shared part at a swept one
        experiment = experiment.model_copy(update={"rate_hz": float(axes["rate_hz"][0])})

    base, raw_gains = plan_shared(
        experiment,
        experiment_path,
        rig,
        controller=controller,
        out_dir=out_dir,
        rate_flag=rate_flag,
        sets=sets,
        rate_where=f"--grid rate_hz={short_value(axes['rate_hz'][0])}"
        if "rate_hz" in axes
        else None,
    )
    cls = base.controller_cls
    for key, axis in axes.items():  # each value on its own: the message names the key
        for v in axis if key not in SPECIAL else ():  # (the special axes: checked above)
            if is_config_key(key):
                apply_settings(experiment, experiment_path, rig, {key: v}, flag="--grid")
            else:
                merge_gains(cls, raw_gains, {key: v}, flag="--grid")
    check_lengths(base, axes, duration, rate_flag=rate_flag, duration_s=duration_s)

    points = [
        plan_point(
            base,
            experiment,
            index,
            dict(zip(axes, combo, strict=True)),
            raw_gains,
            sets,
            controller=controller,
            rate_flag=rate_flag,
            force_gains=force_gains,
            seed=seed,
            duration=duration,
        )
        for index, combo in enumerate(itertools.product(*axes.values()))
    ]
    refuse_failing(points, force_gains)
    return Sweep(
        experiment_path,
        base.name,
        cls.name,
        rig.config.name,
        axes,
        tuple(points),
        out_dir,
        tuple(base_args),
    )


def refuse_failing(
    points: Sequence[Point], force_gains: bool, flag: str = "--grid", command: str = "sweep"
) -> None:
    """ConfigError naming the first point whose gains fail a necessary condition, unless
    --force-gains."""
    failing = [p for p in points if p.failed_checks]
    if failing and not force_gains:
        first = failing[0]
        check = next(c for c in first.plan.failed_checks())
        more = f" (and {len(failing) - 1} more points)" if len(failing) > 1 else ""
        raise ConfigError(
            f"{flag} {first.label()}: {check.name} fails: {check.detail}{more}; "
            f"see `ehs-bench check`, or {command} with --force-gains"
        )


def default_out_dir(
    experiment: ExperimentConfig, experiment_path: Path, kind: str = "sweep"
) -> Path:
    """`<log.dir>/<kind>/<name>-<time>/`, a folder no earlier study of the kind has used."""
    name = experiment.name or experiment_path.stem
    base = Path(experiment.log.dir) / kind / f"{name}-{time.strftime('%Y%m%d-%H%M%S')}"
    out, i = base, 1
    while out.exists():
        out = base.with_name(f"{base.name}-{i}")
        i += 1
    return out


def pool_jobs(jobs: int | None, n: int, shared_bus: str | None = None) -> int:
    """Worker processes for `n` runs: `--jobs`, else one per CPU; never more than the runs.

    Parallel runs are only safe on a bus each process has to itself (`ehs_loopback`,
    `virtual`); `shared_bus` names another one ("socketcan:vcan0 (rig.yaml)"), and then the
    runs go one at a time (and `--jobs` above 1 is refused).
    """
    if jobs is not None:
        if jobs < 1:
            raise ConfigError(f"--jobs: expected a positive number of processes, got {jobs}")
        if jobs > 1 and shared_bus is not None:
            raise ConfigError(
                f"--jobs: {jobs} parallel runs would share the bus {shared_bus}; "
                "use --jobs 1, or an in-process bus (ehs_loopback, virtual)"
            )
        return max(1, min(jobs, n))
    if shared_bus is not None:
        return 1
    return max(1, min(os.cpu_count() or 1, n))


def shared_bus(rig: Rig) -> str | None:
    """The rig's bus as `pool_jobs` names it when parallel runs would share it, else None."""
    bus = rig.config.bus
    if bus.interface in IN_PROCESS_BUSES:
        return None
    if bus.is_ethercat:  # a simulated segment holds its interface for one run at a time
        return f"ethercat:{bus.ifname} ({rig.path})"
    return f"{bus.interface}:{bus.channel} ({rig.path})"


def default_jobs(sweep: Sweep, jobs: int | None, rig: Rig) -> int:
    """A sweep's worker processes (`pool_jobs`): one per CPU unless --jobs says, never more
    than there are points; a simulated rig behind e.g. SocketCAN's vcan0 runs one at a time."""
    return pool_jobs(jobs, len(sweep.points), shared_bus(rig))


# -- the command line of a point ----------------------------------------------------------
def run_command(base_args: Sequence[str], point: Point) -> str:
    """The `ehs-bench run` command that reruns one point on its own: the study's shared
    `run` flags (`run_flags`), then the point's values."""
    argv = ["ehs-bench", "run", *base_args]
    for k, v in point.values.items():
        if k == "rate_hz":
            argv += ["--rate", value_text(float(v))]
        elif k == "seed":
            argv += ["--seed", str(v)]
        else:
            argv += ["--set", f"{k}={value_text(v)}"]
    if point.failed_checks:
        argv.append("--force-gains")
    return shlex.join(argv)


def run_flags(
    experiment_path: Path,
    *,
    rig_path: Path | None = None,
    controller: str | None = None,
    sets: Sequence[str] | None = (),
    rate_hz: float | None = None,
    duration_s: float | None = None,
    seed: int | None = None,
) -> tuple[str, ...]:
    """The `ehs-bench run` arguments every point shares (`Sweep.base_args`): the experiment
    and the sweep's own --rig, --controller, --set (as given), --rate, --duration, --seed."""
    argv = [str(experiment_path)]
    if rig_path:
        argv += ["--rig", str(rig_path)]
    if controller:
        argv += ["--controller", controller]
    argv += [a for text in sets or () for a in ("--set", text)]
    for flag, value in (("--rate", rate_hz), ("--duration", duration_s)):
        if value is not None:
            argv += [flag, value_text(value)]
    if seed is not None:
        argv += ["--seed", str(seed)]
    return tuple(argv)

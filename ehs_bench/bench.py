"""Assembling a run from config: bus, drivers, simulated target, controller, recorder."""

from __future__ import annotations

import json
import math
import os
import platform
import time
from collections.abc import Callable
from dataclasses import dataclass
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import can

from drivers.rig import RigDrivers
from drivers.schema import Strict
from ehs_bench import __version__, rt
from ehs_bench.config import ExperimentConfig, Rig, cycle_count
from ehs_bench.controllers import Check, ControlContext, Controller, lookup
from ehs_bench.core.loading import ConfigError
from ehs_bench.gains import merge_gains
from ehs_bench.loop import Runner, RunResult, cycle_layout
from ehs_bench.pacing import LockstepPacer, RealtimePacer
from ehs_bench.recorder import FLUSH_EVERY, FLUSH_EVERY_REALTIME, Recorder, RecorderError
from ehs_bench.references import build_reference, rate_problem
from ehs_bench.safety import Supervisor, needed_sensors
from ehs_bench.version import git_revision
from sim_target.faults import FaultSpec, check_faults, parse_inject
from sim_target.target import TRUTH_KEYS, SimTarget


@dataclass(frozen=True)
class Plan:
    """A validated run, ready to start: nothing has been opened yet."""

    experiment: ExperimentConfig
    experiment_path: Path
    rig: Rig
    controller_cls: type[Controller]
    gains: Any
    mode: str  # lockstep | realtime
    out_dir: Path
    name: str
    force_gains: bool = False  # run although a necessary gain condition fails (logged)
    faults: tuple[FaultSpec, ...] = ()  # the experiment's and --inject's
    fault_labels: tuple[str, ...] = ()  # where each fault came from: FILE: faults.I, --inject T
    warnings: tuple[str, ...] = ()  # what may spoil the run but does not stop it (e.g. the rate)

    @property
    def period_s(self) -> float:
        return 1.0 / self.experiment.rate_hz

    def checks(self) -> list[Check]:
        """The dissertation's gain conditions for this controller, gains and start."""
        sim = self.rig.simulation
        x1_0 = sim.initial_position_m if sim is not None else 0.0
        xd_0 = build_reference(self.experiment.reference).sample(0.0).x
        return self.controller_cls.checks(self.gains, self.context(), x1_0, xd_0)

    def failed_checks(self) -> list[Check]:
        return [c for c in self.checks() if c.necessary and not c.holds]

    def context(self) -> ControlContext:
        """What the controller is told: period, current limit, the rig's nominal model."""
        valve = self.rig.config.devices.valve
        return ControlContext(self.period_s, valve.current_limit_ma, self.rig.model)


def whole_cycles(duration_s: float, rate_hz: float, where: str) -> int:
    """The cycles in `duration_s` at `rate_hz` (`config.cycle_count`); ConfigError naming
    `where` unless a positive whole number (a run is whole periods)."""
    n = cycle_count(duration_s, rate_hz)
    if n is None:
        raise ConfigError(
            f"{where}: {duration_s:g} s is {duration_s * rate_hz:g} cycles at {rate_hz:g} Hz; "
            "expected a whole number of cycles, at least one"
        )
    return n


def check_length(
    duration_s: float,
    rate_hz: float,
    where: str,
    faults: tuple[FaultSpec, ...] = (),
    labels: tuple[str, ...] = (),
) -> int:
    """The run's cycles (`whole_cycles`), and every fault inside the run: a fault starts at
    the first SYNC at or after its at_s, so one whose at_s is after the last cycle's time
    (n - 1) / rate would never happen; ConfigError naming the fault (its label) and the run's
    length (from `where`). A fault whose duration_s outlasts the run simply lasts to its end."""
    n = whole_cycles(duration_s, rate_hz, where)
    last = (n - 1) / rate_hz
    for spec, label in zip(faults, labels, strict=True):
        if spec.at_s > last + 1e-9:  # sim_target.faults.EPS_S: SYNC times are k / rate
            raise ConfigError(
                f"{label}: at_s: {spec.at_s:g} s is not inside the run: {where} makes it "
                f"{duration_s:g} s ({n} cycles at {rate_hz:g} Hz, the last at t = {last:g} s), "
                "so the fault would never happen"
            )
    return n


def _controller(
    experiment: ExperimentConfig,
    experiment_path: Path,
    controller: str | None,
    gain_overrides: dict[str, Any] | None,
) -> tuple[type[Controller], Strict, ExperimentConfig]:
    """The controller class, its validated gains (`gains.merge_gains`), and the experiment as
    the run's record carries it: with overrides, the gains it ran with."""
    ctl_name = controller or experiment.controller.name
    try:
        cls = lookup(ctl_name)
    except KeyError as exc:
        where = "--controller" if controller else f"{experiment_path}: controller.name"
        raise ConfigError(f"{where}: {exc.args[0]}") from None
    # gains written for another controller do not carry over to a --controller override
    raw_gains = experiment.controller.gains if ctl_name == experiment.controller.name else {}
    gains, merged = merge_gains(cls, raw_gains, gain_overrides or {}, where=str(experiment_path))
    if gain_overrides:
        # the run's record (log metadata, summary) carries the gains it ran with
        choice = experiment.controller.model_copy(update={"name": ctl_name, "gains": merged})
        experiment = experiment.model_copy(update={"controller": choice})
    return cls, gains, experiment


def plan_run(
    experiment: ExperimentConfig,
    experiment_path: Path,
    rig: Rig,
    *,
    controller: str | None = None,
    out_dir: Path | None = None,
    mode_flag: bool = False,
    rate_flag: bool = False,
    force_gains: bool = False,
    inject: tuple[str, ...] = (),
    gain_overrides: dict[str, Any] | None = None,
    rate_where: str | None = None,
) -> Plan:
    """Check that the pieces fit together; ConfigError names the file and key if not.

    `gain_overrides` (the CLI's `--set`) replace the experiment's gains for this run; an
    override that does not validate is named as `--set KEY`. `rate_where` names where the rate
    came from in messages (default: --rate with `rate_flag`, else the file's rate_hz)."""
    cls, gains, experiment = _controller(experiment, experiment_path, controller, gain_overrides)
    if cls.needs_model and rig.model is None:
        raise ConfigError(
            f"{rig.path}: model: {cls.name} is model-based and the rig gives no nominal model "
            "(a `model` block, or a `simulation` block whose plant serves as one)"
        )
    mode = experiment.mode
    if mode == "auto":
        mode = "lockstep" if rig.simulated else "realtime"
    if mode == "lockstep" and not rig.simulated:
        where = "--mode" if mode_flag else f"{experiment_path}: mode"
        raise ConfigError(
            f"{where}: lockstep needs a simulated rig; {rig.path} has no `simulation` block"
        )
    where = rate_where or ("--rate" if rate_flag else f"{experiment_path}: rate_hz")
    warnings = _rate_warnings(experiment, rig, mode, where)
    faults, fault_labels = _faults(experiment, experiment_path, rig, inject)
    name = experiment.name or experiment_path.stem
    plan = Plan(
        experiment,
        experiment_path,
        rig,
        cls,
        gains,
        mode,
        out_dir or Path(experiment.log.dir),
        name,
        force_gains,
        faults,
        fault_labels,
        tuple(warnings),
    )
    failed = plan.failed_checks()
    if failed and not force_gains:
        first = failed[0]
        more = f" (and {len(failed) - 1} more)" if len(failed) > 1 else ""
        raise ConfigError(
            f"{experiment_path}: controller.gains: {first.name} fails: {first.detail}{more}; "
            "see `ehs-bench check`, or run with --force-gains"
        )
    return plan


def _rate_warnings(experiment: ExperimentConfig, rig: Rig, mode: str, where: str) -> list[str]:
    """The control rate against the rig (max_rate_hz; in realtime, the valve's heartbeat
    consumer time) and the reference (`references.rate_problem`): ConfigError naming `where`
    for a rate that cannot run, the warnings for one that may spoil the run."""
    if experiment.rate_hz > rig.config.max_rate_hz:
        raise ConfigError(
            f"{where}: {experiment.rate_hz:g} Hz exceeds the rig's max_rate_hz "
            f"{rig.config.max_rate_hz} ({rig.path})"
        )
    devices = rig.config.devices
    consumer_ms = devices.valve.heartbeat_consumer_ms
    gap_ms = devices.master.heartbeat_ms + 1e3 / experiment.rate_hz  # sent at cycle starts
    if mode == "realtime" and consumer_ms and gap_ms >= consumer_ms:
        raise ConfigError(
            f"{where}: at {experiment.rate_hz:g} Hz the bench's heartbeats (every "
            f"{devices.master.heartbeat_ms} ms, at cycle starts) can be {gap_ms:g} ms apart, "
            f"not less than the valve's consumer time ({rig.path}: "
            f"devices.valve.heartbeat_consumer_ms {consumer_ms}); expected a faster rate"
        )
    warnings = []
    problem = rate_problem(experiment.reference, experiment.rate_hz)
    if problem is not None:
        if problem[0] == "refuse":
            raise ConfigError(f"{where}: {problem[1]}")
        warnings.append(f"{where}: {problem[1]}")
    return warnings


def _faults(
    experiment: ExperimentConfig, path: Path, rig: Rig, inject: tuple[str, ...]
) -> tuple[tuple[FaultSpec, ...], tuple[str, ...]]:
    """The faults to inject, validated against the rig, and where each came from (for
    messages); only a simulated rig takes any."""
    if not experiment.faults and not inject:
        return (), ()
    sim = rig.simulation
    if sim is None:
        where = "--inject" if inject else f"{path}: faults"
        raise ConfigError(f"{where}: fault injection needs a simulated rig ({rig.path} has none)")
    specs = list(experiment.faults)
    labels = [f"{path}: faults.{i}" for i in range(len(specs))]
    for text in inject:
        try:
            specs.append(parse_inject(text))
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        labels.append(f"--inject {text}")
    try:
        check_faults(specs, rig.config.devices, sim.true_params(), labels)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    return tuple(specs), tuple(labels)


def open_bus(rig: Rig, mode: str) -> can.BusABC:
    bus_cfg = rig.config.bus
    kwargs: dict[str, Any] = dict(bus_cfg.options)
    if bus_cfg.bitrate is not None:
        kwargs["bitrate"] = bus_cfg.bitrate
    if bus_cfg.interface == "virtual":
        kwargs.setdefault("preserve_timestamps", True)
    try:
        return can.Bus(interface=bus_cfg.interface, channel=bus_cfg.channel, **kwargs)
    except (can.CanError, ImportError, OSError, ValueError, TypeError) as exc:
        raise ConfigError(
            f"{rig.path}: bus: cannot open {bus_cfg.interface}:{bus_cfg.channel}: {exc}"
        ) from None


def close_bus(bus: can.BusABC) -> str:
    """Shut `bus` down on any exit path; '' or why its own shutdown failed. A bus whose link
    is already gone (a remote server killed) fails in its shutdown; it is then marked shut
    down all the same, so its finaliser does not try again and print a traceback."""
    try:
        bus.shutdown()
        return ""
    except Exception as exc:  # noqa: BLE001 - a dead link must not hide the run's outcome
        can.BusABC.shutdown(bus)  # the base class's bookkeeping: flag set, periodic tasks off
        return f"{type(exc).__name__}: {exc}"


def _versions() -> dict[str, str]:
    out = {"ehs-bench": __version__, "python": platform.python_version()}
    for dist in ("python-can", "foxglove-sdk", "numpy", "mcap", "pydantic", "pyyaml", "scipy"):
        try:
            out[dist] = importlib_metadata.version(dist)
        except importlib_metadata.PackageNotFoundError:
            pass
    return out


def run_metadata(plan: Plan, seed: int, duration_s: float) -> dict[str, dict[str, str]]:
    """The MCAP metadata records: resolved config, versions, run parameters."""
    exp = plan.experiment.model_dump(mode="json")
    exp["faults"] = [f.model_dump(mode="json") for f in plan.faults]  # --inject's too
    exp["controller"] = {
        "name": plan.controller_cls.name,
        "gains": plan.gains.model_dump(mode="json"),
    }
    exp["seed"], exp["duration_s"], exp["mode"] = seed, duration_s, plan.mode
    rig = plan.rig.config.model_dump(mode="json")
    if plan.rig.simulation is not None:
        rig["simulation"] = plan.rig.simulation.model_dump(mode="json")
    return {
        "config": {
            "experiment": json.dumps(exp, sort_keys=True),
            "rig": json.dumps(rig, sort_keys=True),
            "experiment_path": str(plan.experiment_path),
            "rig_path": str(plan.rig.path),
        },
        "versions": _versions() | {"git_revision": git_revision() or "unknown"},
        "run": {
            "controller": plan.controller_cls.name,
            "rig": plan.rig.config.name,
            "mode": plan.mode,
            "rate_hz": repr(plan.experiment.rate_hz),
            "seed": str(seed),
            "duration_s": repr(duration_s),
        },
    }


def log_path(plan: Plan, seed: int) -> Path:
    """A new log file's name, `<name>-<controller>-<time>-s<seed>[-N].mcap`, created empty
    and exclusively (O_EXCL), so two runs started together never pick the same one.
    ConfigError naming the file if it cannot be created."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    base = f"{plan.name}-{plan.controller_cls.name}-{stamp}-s{seed}"
    for i in range(10**6):
        path = plan.out_dir / (f"{base}.mcap" if not i else f"{base}-{i}.mcap")
        try:
            os.close(os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644))
        except FileExistsError:
            continue
        except OSError as exc:
            raise ConfigError(f"{path}: cannot create the log: {exc.strerror or exc}") from None
        return path
    raise ConfigError(f"{plan.out_dir}: no free log name for {base}")


def execute(
    plan: Plan,
    *,
    seed: int,
    duration_s: float,
    progress: Callable[[int, int], None] | None = None,
    on_runner: Callable[[Runner], None] | None = None,
    stop_file: Path | None = None,
) -> tuple[RunResult, Path]:
    """Open the bus, build drivers (and the simulated target), run, finalise the log.

    Long (issue 10: to split once the cycle's layout moves next to its steps): one nesting of
    try/finally so that the buses, the recorder and the twin are closed on every exit path."""
    exp, rig = plan.experiment, plan.rig
    period = plan.period_s
    n_slots = round(duration_s * exp.rate_hz)
    limit = rig.config.devices.valve.current_limit_ma
    controller = plan.controller_cls(plan.gains, plan.context())
    reference = build_reference(exp.reference)
    realtime = plan.mode == "realtime"

    bus = open_bus(rig, plan.mode)
    target_bus = None
    target = None
    truth_keys = None
    try:
        if rig.simulation is not None:
            target_bus = open_bus(rig, plan.mode)
            target = SimTarget(
                target_bus,
                rig.config.devices,
                rig.simulation,
                period,
                seed,
                realtime=realtime,
                faults=plan.faults,
            )
            truth_keys = TRUTH_KEYS
        sensor_names = list(rig.config.devices.sensors.present())
        layout = cycle_layout(sensor_names, controller, truth_keys)
        try:
            plan.out_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(
                f"{plan.out_dir}: cannot create the log folder: {exc.strerror or exc}"
            ) from None
        path = log_path(plan, seed)
        try:
            recorder = Recorder(
                path,
                layout,
                run_metadata(plan, seed, duration_s),
                compression=exp.log.compression,
                chunk_size=exp.log.chunk_kib * 1024,
                record_frames=exp.log.frames,
                flush_every=FLUSH_EVERY_REALTIME if realtime else FLUSH_EVERY,
                wait_for_writer=not realtime,
            )
        except RecorderError as exc:  # e.g. a full disk: nothing has run, no log is kept
            path.unlink(missing_ok=True)  # (the file is this run's: created exclusively)
            raise ConfigError(f"log: {exc}") from None
        try:
            drivers = RigDrivers(
                bus,
                rig.config.devices,
                tap=recorder.frame,
                heartbeat_clock=time.monotonic if realtime else None,
            )
            pacer = RealtimePacer(period) if realtime else LockstepPacer()
            supervisor = Supervisor(
                rig.config.safety,
                period,
                limit,
                needed_sensors(plan.controller_cls.needs, sensor_names),
            )
            runner = Runner(
                drivers,
                controller,
                reference,
                period_s=period,
                n_slots=n_slots,
                current_limit_ma=limit,
                pacer=pacer,
                target=target,
                recorder=recorder,
                progress=progress,
                supervisor=supervisor,
                stop_file=stop_file,
            )
            for c in plan.checks():
                kind = "check" if c.holds or not c.necessary else "warning"
                note = "" if c.holds or not c.necessary else " (overridden by --force-gains)"
                recorder.event(
                    0 if not realtime else time.time_ns(),
                    0.0,
                    0,
                    kind,
                    f"{c.name}: {'holds' if c.holds else 'fails'}{note}",
                    {"detail": c.detail, "necessary": c.necessary},
                )
            for text in plan.warnings:  # the plan's own (the control rate), as one event each
                stamp = 0 if not realtime else time.time_ns()
                recorder.event(stamp, 0.0, 0, "warning", text, {"check": "rate"})
            if on_runner is not None:
                on_runner(runner)
            granted = None
            if realtime:  # before the twin's thread starts: it inherits priority and CPUs
                granted = rt.apply(rig.config.realtime)
                recorder.event(
                    time.time_ns(), 0.0, 0, "realtime", rt.describe(granted), granted.report
                )
                recorder.add_metadata("realtime", granted.report)
            if realtime and target is not None:
                target.start()
            try:
                result = runner.run()
                if granted is not None:
                    result.realtime = granted.report
            finally:
                rt.restore(granted)
                if realtime and target is not None:
                    time.sleep(0.01)  # let the twin take the final DISABLED setpoint
                    target.stop()
            recorder.add_metadata("summary", {"json": json.dumps(summary(plan, result, path))})
        finally:
            recorder.close()
        if recorder.failed:  # what was written stays readable; the summary says why not all
            result.log_error = recorder.failed
    finally:
        for b in (bus, target_bus):
            if b is not None:
                close_bus(b)
    return result, path


def finite(value: Any) -> Any:
    """`value` with NaN and infinities as None: strict JSON has no NaN (a run of 0 cycles)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(v) for v in value]
    return value


def summary(plan: Plan, result: RunResult, path: Path) -> dict[str, Any]:
    """The run's JSON summary, as `ehs-bench run --json` prints it (NaN as null)."""
    out: dict[str, Any] = {
        "status": result.status,
        "controller": plan.controller_cls.name,
        "rig": plan.rig.config.name,
        "mode": plan.mode,
        "rate_hz": plan.experiment.rate_hz,
        "n_cycles": result.n_cycles,
        "duration_s": result.duration_s,
        "wall_s": round(result.wall_s, 6),
        "metrics": result.metrics,
    }
    if result.metrics_true is not None:
        out["metrics_true"] = result.metrics_true
    out["timing"] = result.timing
    if result.realtime is not None:
        out["realtime"] = result.realtime
    out["trips"] = result.trips
    if plan.warnings:
        out["warnings"] = list(plan.warnings)
    if result.stop_reason:
        out["stop_reason"] = result.stop_reason
    out["counters"] = result.counters
    out["log"] = str(path)
    if result.log_error:
        out["log_error"] = result.log_error
    if result.silent:
        out["silent_at_end"] = result.silent
    return finite(out)

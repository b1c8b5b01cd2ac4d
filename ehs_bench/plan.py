"""Planning a run from config: every piece checked against the others (controller and gains,
mode, rate, faults, length) before anything is opened; ConfigError names the file and key."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from drivers.schema import Strict
from ehs_bench.config import ExperimentConfig, Rig, cycle_count
from ehs_bench.controllers import Check, ControlContext, Controller, lookup
from ehs_bench.core.loading import ConfigError
from ehs_bench.gains import merge_gains
from ehs_bench.references import build_reference, rate_problem
from sim_target.faults import FaultSpec, check_faults, parse_inject


@dataclass(frozen=True)
class Plan:
    """A validated run, ready to start: nothing has been opened yet."""

    experiment: ExperimentConfig
    experiment_path: Path
    rig: Rig
    controller_cls: type[Controller]
    gains: Strict  # an instance of controller_cls.Gains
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
    check_reference(experiment, experiment_path, rig)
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


def check_reference(experiment: ExperimentConfig, experiment_path: Path, rig: Rig) -> None:
    """Before arming: the reference's lowest and highest position over the run inside the
    rig's safety.stroke, and its peak speed within safety.velocity_max_mps
    (`references.Extremes`: analytic bounds, or a grid fine for the reference's frequencies);
    ConfigError naming the experiment's `reference` and the limit if not, or if the reference
    cannot be built (a file reference's bad file: its line)."""
    where = f"{experiment_path}: reference"
    try:
        ref = build_reference(experiment.reference)
    except ValueError as exc:
        raise ConfigError(f"{where}: {exc}") from None
    ext = ref.extremes(experiment.duration_s)
    kind = experiment.reference.kind
    safety = rig.config.safety
    stroke = safety.stroke
    if stroke is not None and (ext.x_min < stroke.min_m or ext.x_max > stroke.max_m):
        raise ConfigError(
            f"{where}: the {kind} reference goes from {ext.x_min:.6g} to {ext.x_max:.6g} m over "
            f"the run, outside the rig's safety.stroke [{stroke.min_m:g}, {stroke.max_m:g}] m "
            f"({rig.path}); the run would leave the stroke"
        )
    vmax = safety.velocity_max_mps
    if vmax is not None and ext.v_max > vmax.max:
        raise ConfigError(
            f"{where}: the {kind} reference's peak speed {ext.v_max:.4g} m/s exceeds the "
            f"rig's safety.velocity_max_mps {vmax.max:g} m/s ({rig.path})"
        )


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

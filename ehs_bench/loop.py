"""The bench's cycle: read -> update -> write, paced in lockstep or on the wall clock.

The runner owns time: it sends SYNC, gathers the devices' answers through the drivers, steps
the controller, saturates its request, sends the setpoint, and hands the cycle to the recorder.
"""

from __future__ import annotations

import gc
import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from drivers.protocol import CW_ACTIVE, CW_HOLD, NmtCommand
from drivers.rig import RigDrivers
from ehs_bench.controllers import Controller, Measurement
from ehs_bench.metrics import BLOCK, TimingStats, TrackingStats
from ehs_bench.pacing import LockstepPacer, RealtimePacer
from ehs_bench.recorder import CycleLayout, Recorder
from ehs_bench.references import Reference
from ehs_bench.safety import SafetyConfig, Supervisor

READ_BUDGET = 0.5  # realtime: share of the period to wait for the devices' answers
PREFLIGHT_LOCKSTEP_SYNCS = 3  # lockstep: the twins answer at once; a few SYNCs decide
# A failed pre-flight names the problems that held over its last this many SYNCs: over a
# network link a healthy sensor's answer can miss one cycle, and naming it would send the
# operator after the wrong device (the silent one stays silent throughout).
PREFLIGHT_PERSISTENT_SYNCS = 50


def _persistent(problems: list[tuple[str, str]], recent: deque[set[str]]) -> list[str]:
    """The texts of the last attempt's problems that every recent attempt had; all of the last
    attempt's when none held throughout."""
    always = set.intersection(*recent) if recent else set()
    return [text for key, text in problems if key in always] or [text for _, text in problems]


STOP_FILE_EVERY = 50  # cycles between looks for the stop file


class Target(Protocol):
    """The simulated rig as the runner sees it (sim_target.target.SimTarget)."""

    def poll(self) -> None: ...
    def truth(self) -> tuple[float, ...]: ...


@dataclass
class RunResult:
    status: str  # completed | aborted
    n_cycles: int
    n_slots: int
    duration_s: float  # control time covered: slots run x period
    wall_s: float
    stop_reason: str
    metrics: dict[str, float]
    metrics_true: dict[str, float] | None
    timing: dict[str, Any]
    counters: dict[str, Any]
    trips: list[dict[str, Any]] = field(default_factory=list)
    realtime: dict[str, str] | None = None  # realtime hygiene: what the OS granted (ehs_bench.rt)
    log_error: str = ""  # the log could not be written (the run was stopped for it)
    silent: dict[str, int] = field(default_factory=dict)  # devices quiet at the end: cycles


def silent_text(silent: dict[str, int]) -> str:
    """The devices that had gone quiet when the run ended, for an operator: every one, so a
    dead link or rig (all of them) is told from one failed device."""
    return ", ".join(f"{name} ({k} cycle{'s' if k != 1 else ''})" for name, k in silent.items())


def cycle_layout(
    sensor_names: list[str], controller: Controller, truth_keys: tuple[str, ...] | None
) -> CycleLayout:
    """What one /bench/cycle message holds for this bench."""
    num = "number"
    groups: list[tuple[str, tuple[tuple[str, str], ...]]] = [
        ("reference", tuple((n, num) for n in ("x", "v", "a", "j"))),
        ("measurement", tuple((n, num) for n in Measurement.FIELDS)),
        ("stale", tuple((n, "boolean") for n in [*sensor_names, "valve"])),
        ("status", tuple((n, "integer") for n in [*sensor_names, "valve"])),
        ("current", (("requested_ma", num), ("applied_ma", num), ("saturated", "boolean"))),
        ("controller", tuple((n, num) for n in controller.internal_names)),
    ]
    if truth_keys is not None:
        groups.append(("plant", tuple((n, num) for n in truth_keys)))
    return CycleLayout(tuple(groups))


class Runner:
    """Runs one experiment's cycles against a rig through its drivers."""

    def __init__(
        self,
        drivers: RigDrivers,
        controller: Controller,
        reference: Reference,
        *,
        period_s: float,
        n_slots: int,
        current_limit_ma: float,
        pacer: LockstepPacer | RealtimePacer,
        target: Target | None = None,
        recorder: Recorder | None = None,
        progress: Callable[[int, int], None] | None = None,
        supervisor: Supervisor | None = None,
        stop_file: Path | None = None,
    ) -> None:
        if not pacer.realtime and target is None:
            raise ValueError("lockstep pacing needs the simulated target to step")
        self.drivers = drivers
        self.controller = controller
        self.reference = reference
        self.period_s = period_s
        self.n_slots = n_slots
        self.limit = current_limit_ma
        self.pacer = pacer
        self.target = target
        self.recorder = recorder
        self.progress = progress
        self.supervisor = supervisor or Supervisor(
            SafetyConfig(), period_s, current_limit_ma, tuple(drivers.sensors)
        )
        ramp_s = self.supervisor.cfg.stop_ramp_s
        self.ramp_cycles = max(1, math.ceil(ramp_s / period_s)) if ramp_s > 0 else 0
        self.stop_reason = ""  # set (e.g. by a signal handler) to end the run early
        self.stop_file = stop_file  # an operator stop: this file appearing ends the run
        if recorder is not None:  # a log that cannot be written stops the run as an operator
            recorder.on_failure = self.request_stop  # stop does (seen at a batch hand-off)

    def request_stop(self, reason: str) -> None:
        self.stop_reason = reason

    def _preflight(self, poll: Callable[[], None] | None) -> str:
        """Boot and arm: NMT start to every node, then SYNC each period with the valve
        DISABLED until every device answers and the pre-flight checks pass; then HOLD, so
        the first control cycle can go ACTIVE (CiA 408: DISABLED -> HOLD -> ACTIVE).

        Returns '' when armed, else why the run cannot start. In lockstep the twins answer
        within the call, so a few SYNCs decide; in realtime they get safety.preflight_timeout_s.
        """
        drv = self.drivers
        lockstep = poll is not None
        period_ns = round(self.period_s * 1e9)
        timeout_s = self.supervisor.cfg.preflight_timeout_s
        deadline = time.perf_counter_ns() + round(timeout_s * 1e9)
        drv.nmt(int(NmtCommand.START), 0, stamp=0.0 if lockstep else time.time())
        recent: deque[set[str]] = deque(maxlen=PREFLIGHT_PERSISTENT_SYNCS)
        for attempt in range(10**9):
            start = time.perf_counter_ns()
            stamp = 0.0 if lockstep else time.time()
            drv.begin_cycle(stamp)
            if poll is not None:
                poll()
                drv.drain()
            else:
                drv.collect(start + period_ns)
            drv.end_cycle()
            problems = self.supervisor.preflight(drv)
            if not problems:
                drv.write(0.0, int(CW_HOLD), stamp)  # armed; cycle 0 sends ACTIVE
                return ""
            drv.disable(stamp)
            recent.append({key for key, _ in problems})
            late = time.perf_counter_ns() > deadline
            if (lockstep and attempt >= PREFLIGHT_LOCKSTEP_SYNCS) or late:
                waited = f"{attempt + 1} SYNCs" if lockstep else f"{timeout_s:g} s"
                return f"pre-flight (after {waited}): {'; '.join(_persistent(problems, recent))}"
            if self.stop_reason:
                return self.stop_reason
            rest = start + period_ns - time.perf_counter_ns()
            if rest > 0 and not lockstep:
                time.sleep(rest * 1e-9)
        return "pre-flight: unreachable"

    def _log_time_ns(self, t: float) -> int:
        return time.time_ns() if self.pacer.realtime else round(t * 1e9)

    def run(self) -> RunResult:
        drv, ctl, ref_of, rec, pacer = (
            self.drivers,
            self.controller,
            self.reference.sample,
            self.recorder,
            self.pacer,
        )
        lockstep = not pacer.realtime
        target = self.target
        truth = target.truth if target is not None else None
        poll = target.poll if lockstep and target is not None else None
        sensors = drv.sensors
        lvdt, pa, pb = sensors["lvdt"], sensors["pressure_a"], sensors["pressure_b"]
        ps, cell = sensors.get("pressure_supply"), sensors.get("load_cell")
        valve = drv.valve
        sensor_items = list(sensors.items())
        sensor_clients = [c for _, c in sensor_items]
        clients = [*sensor_clients, valve]
        nan = float("nan")
        limit, dt = self.limit, self.period_s
        cw_active = int(CW_ACTIVE)
        # per-cycle figures, buffered for at most BLOCK cycles, then folded into the statistics
        # (nothing of a cycle is kept beyond its block: an endurance run stays flat in memory)
        e_meas: list[float] = []
        e_true: list[float] = []
        u_applied: list[float] = []
        saturated: list[bool] = []
        compute_us: list[float] = []
        late_us: list[float] = []  # realtime only, as are the cycle starts
        starts_ns: list[int] = []  # slot x period + lateness, from the pacer's origin
        track, track_true, timing = TrackingStats(), TrackingStats(), TimingStats()

        def fold() -> None:
            track.add(e_meas, u_applied, saturated)
            if truth is not None:
                track_true.add(e_true, u_applied, saturated)
            timing.add(compute_us, late_us, starts_ns)
            for buf in (e_meas, e_true, u_applied, saturated, compute_us, late_us, starts_ns):
                buf.clear()

        overruns = 0
        skipped = 0  # realtime slots passed over after a stall
        n = 0
        slot = 0
        status = "completed"
        failure = ""
        sup = self.supervisor
        sup.reset()
        overran = False
        u_last = 0.0
        ramp_left: int | None = None
        ramp_from = 0.0
        target_events = getattr(target, "take_events", None) if target is not None else None
        realtime = pacer.realtime
        period_ns = getattr(pacer, "period_ns", 0)
        n_slots = self.n_slots
        progress = self.progress
        stop_file = self.stop_file
        step_ctl, step_sup, wait = ctl.step, sup.step, pacer.wait
        begin_cycle, drain, end_cycle, write = drv.begin_cycle, drv.drain, drv.end_cycle, drv.write
        perf_ns = time.perf_counter_ns
        ctl.reset()
        if rec is not None:
            rec.event(self._log_time_ns(0.0), 0.0, 0, "start", "run started")
        # A cycle allocates only acyclic objects that reference counting frees; the cyclic
        # collector would only add pauses (milliseconds for a full pass) to the cycle times.
        gc.collect()
        gc_was_enabled = gc.isenabled()
        gc.disable()
        wall0 = time.perf_counter()
        try:
            failed = self._preflight(poll)
            if failed:
                self.stop_reason = self.stop_reason or failed
            pacer.start()
            while slot < n_slots:
                if self.stop_reason and ramp_left is None:
                    if not n or not self.ramp_cycles:  # nothing to ramp down from
                        status = "aborted"
                        break
                    ramp_left, ramp_from = self.ramp_cycles, u_last  # ramp to hold, then stop
                woke, late_ns = wait(slot)
                skipped += min(woke, n_slots) - slot  # only slots of this run count
                slot = woke
                if slot >= n_slots:
                    break
                t0 = perf_ns()
                t = slot * dt
                stamp = t if lockstep else time.time()
                # read
                begin_cycle(stamp)
                if poll is not None:
                    poll()
                    drain()
                else:
                    drv.collect(t0 + round(READ_BUDGET * dt * 1e9))
                end_cycle()
                if target_events is not None:
                    for ev in target_events():  # injected faults, logged beside the reaction
                        if rec is not None:
                            rec.event(self._log_time_ns(t), t, n, "fault", ev.get("what", ""), ev)
                pa_v, pb_v = pa.value, pb.value
                stale_flags = [not c.fresh for c in clients]
                meas = Measurement(
                    lvdt.value,
                    pa_v,
                    pb_v,
                    pa_v - pb_v,
                    ps.value if ps is not None else nan,
                    cell.value if cell is not None else nan,
                    valve.actual_ma,
                    tuple(n for n, c in sensor_items if not c.fresh) if any(stale_flags) else (),
                )
                # update
                r = ref_of(t)
                cmd = step_ctl(t, meas, r)
                u_req = float(cmd.current_ma)
                sat = u_req > limit or u_req < -limit
                # safety: saturation, slew, limits; the action applies in this very cycle
                verdict = step_sup(n, t, meas, r.x, u_req, drv, overran, stamp)
                u, cw = verdict.current_ma, verdict.control_word
                if verdict.new and rec is not None:
                    for trip in verdict.new:
                        kind = "warning" if trip.action == "warn" else "trip"
                        rec.event(self._log_time_ns(t), t, n, kind, trip.reason, trip.as_dict())
                if ramp_left is not None:  # operator stop: ramp the current down, then HOLD
                    ramp_left -= 1
                    u = ramp_from * ramp_left / self.ramp_cycles if cw == cw_active else u
                    if ramp_left == 0:
                        u, cw = 0.0, int(CW_HOLD) if cw == cw_active else cw
                # write
                write(u, cw, stamp)
                u_last = u
                t1 = perf_ns()
                overran = realtime and t1 > pacer.deadline_ns(slot)
                if overran:
                    overruns += 1
                u_app = valve.last_setpoint_ma  # encoded once, by the write above
                x_true = truth() if truth is not None else ()
                e_meas.append(meas.position_m - r.x)
                if x_true:
                    e_true.append(x_true[0] - r.x)
                u_applied.append(u_app)
                saturated.append(sat)
                c_us = (t1 - t0) * 1e-3
                compute_us.append(c_us)
                l_us = late_ns * 1e-3
                if realtime:
                    late_us.append(l_us)
                    starts_ns.append(slot * period_ns + late_ns)
                if rec is not None:
                    log_ns = self._log_time_ns(t)
                    rec.cycle(
                        log_ns,
                        (
                            t,
                            n,
                            r.x,
                            r.v,
                            r.a,
                            r.j,
                            meas.position_m,
                            pa_v,
                            pb_v,
                            meas.load_pressure_pa,
                            meas.supply_pressure_pa,
                            meas.force_n,
                            meas.valve_current_ma,
                            *stale_flags,
                            *[c.status for c in sensor_clients],
                            valve.status_word,
                            u_req,
                            u_app,
                            sat,
                            *map(float, cmd.internals),
                            *x_true,
                        ),
                    )
                    rec.timing(log_ns, (t, n, c_us, l_us, overruns, skipped))
                n += 1
                slot += 1
                if len(compute_us) == BLOCK:
                    fold()
                if progress is not None and n % 250 == 0:
                    progress(slot, n_slots)
                if verdict.end_run:
                    status = "tripped"
                    break
                if stop_file is not None and n % STOP_FILE_EVERY == 0 and not self.stop_reason:
                    if stop_file.exists():
                        self.stop_reason = f"operator stop (stop file {stop_file})"
                if ramp_left == 0:
                    status = "aborted"
                    break
            if status == "completed" and sup.trips:  # a hold tier latched: the run went on
                status = "tripped"
        except BaseException as exc:
            failure = f"{type(exc).__name__}: {exc}"
            raise
        finally:
            if gc_was_enabled:
                gc.enable()
            t_end = min(slot, self.n_slots) * dt
            stamp = t_end if lockstep else time.time()
            try:  # whatever failed above, the valve is commanded off and the log is closed
                drv.disable(stamp)
                if poll is not None:
                    poll()
            except Exception as exc:  # noqa: BLE001 - a broken bus must not cost the log
                failure = failure or f"{type(exc).__name__}: {exc}"
            wall_s = time.perf_counter() - wall0
            # a run that did not complete: every device quiet at its end (as the last read left
            # them), so a dead link or rig, where all go quiet, is told from one failed device
            silent = drv.quiet() if n and (status != "completed" or failure) else {}
            if rec is not None:
                if failure:
                    message, data = "run ended: error", {"status": "error", "error": failure}
                else:
                    message, data = f"run ended: {self.stop_reason or status}", {"status": status}
                data["cycles"] = n
                if silent:
                    data["silent"] = silent
                rec.event(self._log_time_ns(t_end), t_end, n, "stop", message, data)
                rec.flush()
        fold()
        metrics = track.result()
        metrics_true = track_true.result() if truth is not None else None
        return RunResult(
            status=status,
            n_cycles=n,
            n_slots=self.n_slots,
            duration_s=t_end,
            wall_s=wall_s,
            stop_reason=self.stop_reason,
            metrics=metrics,
            metrics_true=metrics_true,
            timing=timing.result(overruns, skipped, realtime),
            counters=drv.counters(),
            trips=[t.as_dict() for t in sup.trips],
            silent=silent,
        )

"""The bench's cycle: read -> update -> write, paced in lockstep or on the wall clock.

The runner owns time: it sends SYNC, gathers the devices' answers through the drivers (read),
steps the controller and the safety supervisor (update), sends the setpoint (write), and hands
the cycle to the recorder, whose record's fields and values come from one list
(ehs_bench.cycle_record).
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

from drivers.bringup import Exchange
from drivers.ethercat import EthercatRigDrivers
from drivers.protocol import CW_ACTIVE, CW_HOLD, NmtCommand
from drivers.rig import RigDrivers
from ehs_bench.controllers import Controller, Measurement
from ehs_bench.cycle_record import CycleRecord, CycleState
from ehs_bench.metrics import CycleFigures
from ehs_bench.pacing import LockstepPacer, RealtimePacer
from ehs_bench.recorder import CycleLayout, Recorder
from ehs_bench.references import Reference
from ehs_bench.safety import SafetyConfig, Supervisor, Verdict

READ_BUDGET = 0.5  # realtime: share of the period to wait for the devices' answers
PREFLIGHT_LOCKSTEP_SYNCS = 3  # lockstep: the twins answer at once; a few SYNCs decide
# A failed pre-flight names the problems that held over its last this many SYNCs: over a
# network link a healthy sensor's answer can miss one cycle, and naming it would send the
# operator after the wrong device (the silent one stays silent throughout).
PREFLIGHT_PERSISTENT_SYNCS = 50
STOP_FILE_EVERY = 50  # cycles between looks for the stop file
_CW_ACTIVE, _CW_HOLD = int(CW_ACTIVE), int(CW_HOLD)


def _persistent(problems: list[tuple[str, str]], recent: deque[set[str]]) -> list[str]:
    """The texts of the last attempt's problems that every recent attempt had; all of the last
    attempt's when none held throughout."""
    always = set.intersection(*recent) if recent else set()
    return [text for key, text in problems if key in always] or [text for _, text in problems]


BringUp = Callable[[Callable[[Exchange], None]], str]  # drivers.bringup.bring_up, bound to
# the rig's devices and their SDO clients: '' when every device passed, else why not


class Target(Protocol):
    """The simulated rig as the runner sees it (sim_target.target.SimTarget)."""

    truth_keys: tuple[str, ...]  # the names of truth()'s values

    def poll(self) -> None: ...
    def truth(self) -> tuple[float, ...]: ...
    def take_events(self) -> list[dict[str, Any]]: ...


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
    """What one /bench/cycle message holds for this bench (CycleRecord's layout)."""
    return CycleRecord(sensor_names, controller.internal_names, truth_keys).layout


class Runner:
    """Runs one experiment's cycles against a rig through its drivers.

    Everything a cycle uses is bound here, once; `run` resets the run's state and calls the
    cycle's steps (`_read`, `_update`, `_write`, `_account`) for every slot.
    """

    def __init__(
        self,
        drivers: RigDrivers | EthercatRigDrivers,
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
        bring_up: BringUp | None = None,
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
        self.bring_up = bring_up  # the devices checked and configured by SDO in pre-flight
        truth_keys = target.truth_keys if target is not None else None
        self.record = CycleRecord(list(drivers.sensors), controller.internal_names, truth_keys)
        if recorder is not None:
            if recorder.layout != self.record.layout:
                raise ValueError("the recorder's cycle layout is not this bench's")
            recorder.on_failure = self.request_stop  # a log that cannot be written stops the
            # run as an operator stop does (seen at a batch hand-off)
        self.realtime = pacer.realtime
        # the run's state, reset by run()
        self._n = self._slot = self._overruns = self._skipped = 0
        self._u_last = self._ramp_from = 0.0
        self._ramp_left: int | None = None  # cycles left of an operator stop's ramp
        self._wall_s = 0.0
        self._bind()

    def _bind(self) -> None:
        """What the cycle's steps call, bound once."""
        drv = self.drivers
        sensors = drv.sensors
        self._lvdt, self._pa, self._pb = (
            sensors["lvdt"],
            sensors["pressure_a"],
            sensors["pressure_b"],
        )
        self._ps, self._cell = sensors.get("pressure_supply"), sensors.get("load_cell")
        self._valve = drv.valve
        self._sensor_items = list(sensors.items())
        self._clients = [*sensors.values(), drv.valve]
        self._begin_cycle, self._drain, self._end_cycle = drv.begin_cycle, drv.drain, drv.end_cycle
        self._collect, self._send = drv.collect, drv.write
        target = self.target
        self._truth = target.truth if target is not None else None
        self._poll = target.poll if target is not None and not self.realtime else None
        self._take_events = target.take_events if target is not None else None
        self._ref_of, self._step_ctl = self.reference.sample, self.controller.step
        self._step_sup = self.supervisor.step
        self._read_ns = round(READ_BUDGET * self.period_s * 1e9)
        self._cycle_values = self.record.compile(dict(drv.sensors), drv.valve)
        self._cy = CycleState()

    def request_stop(self, reason: str) -> None:
        self.stop_reason = reason

    def _bring_up(self, lockstep: bool) -> str:
        """Bring-up by SDO (drivers.bringup), with every node PRE-OPERATIONAL (an NMT command
        to all first: a node left OPERATIONAL by an earlier run stops its PDOs, so no
        setpoint is taken while its mapping is rewritten) and the valve DISABLED; every
        exchange an `sdo` event, the outcome a `bring-up` event. '' when it passed."""
        bring_up, rec = self.bring_up, self.recorder
        if bring_up is None:
            return ""
        stamp = 0.0 if lockstep else time.time()
        self.drivers.nmt(int(NmtCommand.ENTER_PRE_OPERATIONAL), 0, stamp=stamp)
        exchanges = 0

        def logged(ex: Exchange) -> None:
            nonlocal exchanges
            exchanges += 1
            if rec is not None:
                rec.event(self._log_time_ns(0.0), 0.0, 0, "sdo", ex.message(), ex.data())

        failed = bring_up(logged)
        if rec is not None:
            message = failed or f"bring-up: passed ({exchanges} SDO exchanges)"
            data = {"ok": not failed, "exchanges": exchanges}
            rec.event(self._log_time_ns(0.0), 0.0, 0, "bring-up", message, data)
        return failed

    def _preflight(self, poll: Callable[[], None] | None) -> str:
        """Boot and arm: bring-up by SDO (if the runner has one), NMT start to every node,
        then SYNC each period with the valve DISABLED until every device answers and the
        pre-flight checks pass; then HOLD, so the first control cycle can go ACTIVE (CiA 408:
        DISABLED -> HOLD -> ACTIVE).

        Returns '' when armed, else why the run cannot start. In lockstep the twins answer
        within the call, so a few SYNCs decide; in realtime they get safety.preflight_timeout_s.
        """
        drv = self.drivers
        lockstep = poll is not None
        failed = self._bring_up(lockstep)
        if failed:
            return failed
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
                drv.write(0.0, _CW_HOLD, stamp)  # armed; cycle 0 sends ACTIVE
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
        return time.time_ns() if self.realtime else round(t * 1e9)

    # -- one cycle's steps ---------------------------------------------------------------
    def _read(self, cy: CycleState, t0: int) -> None:
        """SYNC out, the devices' answers in and decoded; the measurement of this cycle."""
        self._begin_cycle(cy.stamp)
        poll = self._poll
        if poll is not None:
            poll()
            self._drain()
        else:
            self._collect(t0 + self._read_ns)
        self._end_cycle()
        take_events, rec = self._take_events, self.recorder
        if take_events is not None:
            for ev in take_events():  # injected faults, logged beside the reaction
                if rec is not None:
                    t = cy.t
                    rec.event(self._log_time_ns(t), t, cy.n, "fault", ev.get("what", ""), ev)
        pa_v, pb_v = self._pa.value, self._pb.value
        ps, cell = self._ps, self._cell
        stale: tuple[str, ...] = ()
        for c in self._clients:  # a loop, not any([...]): no list and no frame per cycle
            if not c.fresh:
                stale = tuple(name for name, s in self._sensor_items if not s.fresh)
                break
        cy.m = Measurement(
            self._lvdt.value,
            pa_v,
            pb_v,
            pa_v - pb_v,
            ps.value if ps is not None else math.nan,
            cell.value if cell is not None else math.nan,
            self._valve.actual_ma,
            stale,
        )

    def _update(self, cy: CycleState, overran: bool) -> Verdict:
        """The controller's request and the supervisor's verdict on it (saturation, slew,
        limits: its action applies in this very cycle)."""
        t = cy.t
        r = cy.r = self._ref_of(t)
        cmd = cy.cmd = self._step_ctl(t, cy.m, r)
        u_req = cy.u_req = float(cmd.current_ma)
        limit = self.limit
        cy.sat = u_req > limit or u_req < -limit
        verdict = self._step_sup(cy.n, t, cy.m, r.x, u_req, self.drivers, overran, cy.stamp)
        rec = self.recorder
        if verdict.new and rec is not None:
            for trip in verdict.new:
                kind = "warning" if trip.action == "warn" else "trip"
                rec.event(self._log_time_ns(t), t, cy.n, kind, trip.reason, trip.as_dict())
        return verdict

    def _write(self, cy: CycleState, verdict: Verdict) -> None:
        """The setpoint out; during an operator stop, ramped down to zero, then HOLD."""
        u, cw = verdict.current_ma, verdict.control_word
        ramp_left = self._ramp_left
        if ramp_left is not None:
            ramp_left = self._ramp_left = ramp_left - 1
            u = self._ramp_from * ramp_left / self.ramp_cycles if cw == _CW_ACTIVE else u
            if ramp_left == 0:
                u, cw = 0.0, _CW_HOLD if cw == _CW_ACTIVE else cw
        self._send(u, cw, cy.stamp)
        self._u_last = u

    def _account(self, cy: CycleState, compute_ns: int, late_ns: int, slot: int) -> None:
        """The cycle's figures into the statistics, its record and timing to the log."""
        u_app = cy.u_app = self._valve.last_setpoint_ma  # encoded once, by the write
        truth = self._truth
        x_true = cy.x_true = truth() if truth is not None else ()
        r_x = cy.r.x
        c_us = compute_ns * 1e-3
        self._figures.add(
            cy.m.position_m - r_x,
            x_true[0] - r_x if x_true else None,
            u_app,
            cy.sat,
            c_us,
            slot,
            late_ns,
        )
        rec = self.recorder
        if rec is not None:
            t = cy.t
            log_ns = self._log_time_ns(t)
            rec.cycle(log_ns, self._cycle_values(cy))
            rec.timing(log_ns, (t, cy.n, c_us, late_ns * 1e-3, self._overruns, self._skipped))

    # -- the run -------------------------------------------------------------------------
    def _cycles(self) -> str:
        """Run the slots; the status they end with: completed, aborted or tripped."""
        n_slots, dt, realtime = self.n_slots, self.period_s, self.realtime
        wait, deadline_ns, perf_ns = self.pacer.wait, self.pacer.deadline_ns, time.perf_counter_ns
        read, update, write, account = self._read, self._update, self._write, self._account
        progress, stop_file, cy = self.progress, self.stop_file, self._cy
        n = slot = 0
        overran = False
        try:
            while slot < n_slots:
                if self.stop_reason and self._ramp_left is None:
                    if not n or not self.ramp_cycles:  # nothing to ramp down from
                        return "aborted"
                    self._ramp_left, self._ramp_from = self.ramp_cycles, self._u_last
                woke, late_ns = wait(slot)
                if woke != slot:
                    self._skipped += min(woke, n_slots) - slot  # only slots of this run count
                    slot = woke
                    if slot >= n_slots:
                        break
                t0 = perf_ns()
                cy.n = n
                t = cy.t = slot * dt
                cy.stamp = time.time() if realtime else t
                read(cy, t0)
                verdict = update(cy, overran)
                write(cy, verdict)
                t1 = perf_ns()
                overran = realtime and t1 > deadline_ns(slot)
                if overran:
                    self._overruns += 1
                account(cy, t1 - t0, late_ns, slot)
                n += 1
                slot += 1
                if progress is not None and n % 250 == 0:
                    progress(slot, n_slots)
                if verdict.end_run:
                    return "tripped"
                if stop_file is not None and n % STOP_FILE_EVERY == 0 and not self.stop_reason:
                    if stop_file.exists():
                        self.stop_reason = f"operator stop (stop file {stop_file})"
                if self._ramp_left == 0:
                    return "aborted"
            return "completed"
        finally:
            self._n, self._slot = n, slot

    def run(self) -> RunResult:
        sup, ctl, rec = self.supervisor, self.controller, self.recorder
        self._n = self._slot = self._overruns = self._skipped = 0
        self._u_last, self._ramp_from = 0.0, 0.0
        self._ramp_left = None
        self._figures = CycleFigures(self._truth is not None, self.realtime, self.pacer.period_ns)
        status, failure = "completed", ""
        sup.reset()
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
            failed = self._preflight(self._poll)
            if failed:
                self.stop_reason = self.stop_reason or failed
            self.pacer.start()
            status = self._cycles()
            if status == "completed" and sup.trips:  # a hold tier latched: the run went on
                status = "tripped"
        except BaseException as exc:
            failure = f"{type(exc).__name__}: {exc}"
            raise
        finally:
            if gc_was_enabled:
                gc.enable()
            t_end, silent = self._finish(status, failure, wall0)
        return self._result(status, t_end, silent)

    def _finish(self, status: str, failure: str, wall0: float) -> tuple[float, dict[str, int]]:
        """Whatever ended the run: the valve commanded off and the log closed with a stop
        event; returns the control time covered and the devices quiet at the end."""
        drv, rec, n = self.drivers, self.recorder, self._n
        t_end = min(self._slot, self.n_slots) * self.period_s
        stamp = time.time() if self.realtime else t_end
        try:  # whatever failed above, the valve is commanded off and the log is closed
            drv.disable(stamp)
            if self._poll is not None:
                self._poll()
        except Exception as exc:  # noqa: BLE001 - a broken bus must not cost the log
            failure = failure or f"{type(exc).__name__}: {exc}"
        self._wall_s = time.perf_counter() - wall0
        # a run that did not complete: every device quiet at its end (as the last read left
        # them), so a dead link or rig, where all go quiet, is told from one failed device
        silent = drv.quiet() if n and (status != "completed" or failure) else {}
        if rec is not None:
            data: dict[str, Any]
            if failure:
                message, data = "run ended: error", {"status": "error", "error": failure}
            else:
                message, data = f"run ended: {self.stop_reason or status}", {"status": status}
            data["cycles"] = n
            if silent:
                data["silent"] = silent
            rec.event(self._log_time_ns(t_end), t_end, n, "stop", message, data)
            rec.flush()
        return t_end, silent

    def _result(self, status: str, t_end: float, silent: dict[str, int]) -> RunResult:
        figures = self._figures
        figures.fold()
        return RunResult(
            status=status,
            n_cycles=self._n,
            n_slots=self.n_slots,
            duration_s=t_end,
            wall_s=self._wall_s,
            stop_reason=self.stop_reason,
            metrics=figures.track.result(),
            metrics_true=figures.track_true.result() if self._truth is not None else None,
            timing=figures.timing.result(self._overruns, self._skipped, self.realtime),
            counters=self.drivers.counters(),
            trips=[t.as_dict() for t in self.supervisor.trips],
            silent=silent,
        )

"""Executing a planned run: the buses opened, the drivers, the simulated target, the controller
and the recorder assembled, the run run, its log finalised and its summary made."""

from __future__ import annotations

import contextlib
import json
import math
import os
import platform
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from functools import partial
from importlib import metadata as importlib_metadata
from pathlib import Path
from typing import Any

import can
from canopen.objectdictionary import ObjectDictionary

from drivers.bringup import bring_up
from drivers.config import DevicesConfig
from drivers.ethercat import CoeSdo, EthercatRigDrivers, map_slaves
from drivers.protocol import EMCY_BASE, HEARTBEAT_BASE
from drivers.rig import RigDrivers
from drivers.sdo import DEFAULT_TIMEOUT_S, SDO_REQUEST_BASE, SDO_RESPONSE_BASE, BusNetwork
from ehs_bench import __version__, rt
from ehs_bench.config import Rig
from ehs_bench.controllers import Controller
from ehs_bench.core.loading import ConfigError
from ehs_bench.logformat import CycleLayout
from ehs_bench.loop import BringUp, Runner, RunResult, cycle_layout
from ehs_bench.pacing import LockstepPacer, RealtimePacer, WallPacedLockstepPacer
from ehs_bench.plan import Plan
from ehs_bench.recorder import FLUSH_EVERY, FLUSH_EVERY_REALTIME, Recorder, RecorderError
from ehs_bench.references import build_reference
from ehs_bench.safety import Supervisor, needed_sensors
from ehs_bench.version import git_revision
from sim_target.ethercat.gateway import SegmentProxy, spawn_segment
from sim_target.faults import FaultSpec
from sim_target.target import SimTarget


def open_bus(rig: Rig, mode: str) -> can.BusABC:
    bus_cfg = rig.config.bus
    kwargs: dict[str, Any] = dict(bus_cfg.options)
    if bus_cfg.bitrate is not None:
        kwargs["bitrate"] = bus_cfg.bitrate
    if bus_cfg.interface == "virtual":
        kwargs.setdefault("preserve_timestamps", True)
    try:
        return can.Bus(interface=bus_cfg.interface, channel=bus_cfg.channel, **kwargs)
    except Exception as exc:  # noqa: BLE001 - a vendor library may fail in any way (Kvaser
        # without CANlib: a NameError from its wrapper); the run must not start either way
        why = (
            str(exc)
            if isinstance(exc, can.CanError | OSError | ValueError)
            else (f"{type(exc).__name__}: {exc} (is the interface's vendor library installed?)")
        )
        raise ConfigError(
            f"{rig.path}: bus: cannot open {bus_cfg.interface}:{bus_cfg.channel}: {why}"
        ) from None


def open_master(rig: Rig) -> Any:
    """A pysoem master opened on the EtherCAT rig's interface (bus.ifname); ConfigError naming
    the key when pysoem is missing or the interface cannot be opened (no such interface, or no
    CAP_NET_RAW: raw sockets need root or that capability)."""
    bus_cfg = rig.config.bus
    try:
        import pysoem  # noqa: PLC0415 - the ethercat extra; a CAN bench does not need it
    except ImportError:
        raise ConfigError(
            f"{rig.path}: bus: interface ethercat needs pysoem (pip install 'ehs-bench[ethercat]')"
        ) from None
    master = pysoem.Master()
    try:
        master.open(bus_cfg.ifname)
    except Exception as exc:  # noqa: BLE001 - pysoem raises ConnectionError, OSError, ...
        raise ConfigError(
            f"{rig.path}: bus.ifname: cannot open {bus_cfg.ifname} for EtherCAT ({exc}); the "
            "interface must exist and the bench needs CAP_NET_RAW (root, or "
            "setcap cap_net_raw+ep on the interpreter)"
        ) from None
    return master


def close_master(master: Any) -> str:
    """Back to INIT and the socket closed, on any exit path; '' or why it failed."""
    try:
        master.state = 0x01
        master.write_state()
    except Exception:  # noqa: BLE001,S110 - a dead segment: closing is all that is left
        pass
    try:
        master.close()
        return ""
    except Exception as exc:  # noqa: BLE001
        return f"{type(exc).__name__}: {exc}"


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


class _Without(can.BusABC):
    """A bus with one node cut off it: `inbound` ids are not delivered, `outbound` ids not
    sent. The simulated rig's valve twin on such a bus is off the bus entirely, so another
    amplifier (a test's independent CANopen peer) stands in on its node."""

    def __init__(self, bus: can.BusABC, inbound: frozenset[int], outbound: frozenset[int]):
        super().__init__(channel=bus.channel_info)
        self._bus, self._in, self._out = bus, inbound, outbound

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if msg.arbitration_id not in self._out:
            self._bus.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        end = None if timeout is None else time.monotonic() + timeout
        while True:
            left = None if end is None else max(0.0, end - time.monotonic())
            msg = self._bus.recv(left)
            if msg is None or msg.arbitration_id not in self._in:
                return msg, True

    def shutdown(self) -> None:
        self._bus.shutdown()
        super().shutdown()


def without_valve(bus: can.BusABC, devices: DevicesConfig) -> can.BusABC:
    """`bus` with the valve's node cut off (`_Without`): its setpoint RPDO and SDO requests
    not delivered, its TPDO, SDO answers, heartbeat and EMCY not sent."""
    v = devices.descriptions()["valve"]
    n = v.node_id
    rpdo = {v.rpdo.cob_id} if v.rpdo is not None else set()
    inbound = frozenset({*rpdo, SDO_REQUEST_BASE + n})
    outbound = frozenset({v.tpdo.cob_id, SDO_RESPONSE_BASE + n, HEARTBEAT_BASE + n, EMCY_BASE + n})
    return _Without(bus, inbound, outbound)


def _zero() -> float:
    return 0.0


def sdo_network(
    drivers: RigDrivers,
    target: SimTarget | None,
    realtime: bool,
    timeout_s: float = DEFAULT_TIMEOUT_S,
) -> BusNetwork:
    """The bench's SDO client network over the drivers' bus: in lockstep pumped by the
    simulated target's poll (its frames stamped 0.0, pre-flight's time), else waiting on the
    bus (stamped with the wall clock)."""
    lockstep = target is not None and not realtime
    return BusNetwork(
        drivers,
        poll=target.poll if lockstep and target is not None else None,
        timeout_s=timeout_s,
        stamp=_zero if lockstep else time.time,
    )


def rig_bring_up(rig: Rig, network: BusNetwork) -> BringUp:
    """Bring-up of every device of the rig (drivers.bringup) over `network`, for the runner."""
    descriptions = list(rig.config.devices.descriptions().values())
    clients = {d.name: network.client(d.node_id, d.od()) for d in descriptions}
    return partial(bring_up, descriptions, clients)


class CoeNetwork:
    """The SDO clients of an EtherCAT rig's devices by node id, over their slaves' CoE
    mailboxes (the `sdo` command's `network`)."""

    def __init__(self, drivers: EthercatRigDrivers) -> None:
        self.drivers = drivers
        self._by_node = {drivers.node_of(m.device): m.device for m in drivers.maps}

    def client(self, node_id: int, od: ObjectDictionary | None = None) -> CoeSdo:
        name = self._by_node.get(node_id)
        drv = self.drivers
        mp = next((m for m in drv.maps if m.device == name), None)
        if mp is None:
            raise ConfigError(
                f"node {node_id}: no slave of the segment carries it (bus.slaves: "
                + ", ".join(f"{m.device} (node {drv.node_of(m.device)})" for m in drv.maps)
                + ")"
            )
        if not mp.esi.coe:
            raise ConfigError(
                f"node {node_id}: {mp.label()} has no CoE mailbox ({mp.esi.source}): its "
                "objects are not reachable by SDO"
            )
        slave = drv.master.slaves[mp.position - 1]
        return CoeSdo(slave, od if od is not None else ObjectDictionary(), mp.label())


@dataclass
class RigLink:
    """The rig's bus opened for the service commands (`devices`, `sdo`): drivers that never
    start a node, the SDO network over them, and a simulated rig's target (lockstep)."""

    rig: Rig
    drivers: RigDrivers | EthercatRigDrivers
    network: BusNetwork | CoeNetwork  # CoeNetwork: an EtherCAT rig's (`sdo` only)
    target: SimTarget | None


@contextlib.contextmanager
def rig_link(rig: Rig, timeout_s: float = DEFAULT_TIMEOUT_S) -> Iterator[RigLink]:
    """Open the rig's bus (and, for a simulated rig, the target as `run` builds it, in
    lockstep: its devices power up into PRE-OPERATIONAL); the buses closed on leaving. No NMT
    command, no SYNC and no setpoint is sent by this: the caller's SDO alone."""
    if rig.config.bus.is_ethercat:
        with _ethercat_link(rig) as link:
            yield link
        return
    with contextlib.ExitStack() as buses:
        bus = open_bus(rig, "lockstep")
        buses.callback(close_bus, bus)
        target = None
        if rig.simulation is not None:
            target_bus = open_bus(rig, "lockstep")
            buses.callback(close_bus, target_bus)
            target = SimTarget(target_bus, rig.config.devices, rig.simulation, 1e-3, 0)
        drivers = RigDrivers(bus, rig.config.devices, auto_start=False)
        yield RigLink(rig, drivers, sdo_network(drivers, target, False, timeout_s), target)


@contextlib.contextmanager
def ethercat_segment(rig: Rig) -> Iterator[EthercatRigDrivers]:
    """An EtherCAT rig's drivers on its opened segment, nothing sent yet (a simulated rig's
    segment started first, in lockstep); closed on leaving."""
    with contextlib.ExitStack() as links:
        if rig.simulation is not None:
            links.enter_context(_simulated_segment(rig, 1e-3, 0, realtime=False))
        master = open_master(rig)
        links.callback(close_master, master)
        bus = rig.config.bus
        assert bus.slaves is not None and bus.ifname is not None
        yield EthercatRigDrivers(
            master, rig.config.devices, map_slaves(bus.slaves, rig.config.devices), bus.ifname
        )


@contextlib.contextmanager
def _ethercat_link(rig: Rig) -> Iterator[RigLink]:
    """An EtherCAT rig's segment scanned and checked (identities), its slaves in PRE-OP,
    for `sdo`; closed on leaving."""
    with ethercat_segment(rig) as drivers:
        failed = drivers.scan()
        if failed:
            raise ConfigError(f"{rig.path}: {failed}")
        yield RigLink(rig, drivers, CoeNetwork(drivers), None)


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


@contextlib.contextmanager
def _assembled(
    plan: Plan,
    seed: int,
    sim_valve: bool = True,
    refuse: Mapping[str, tuple[int, int]] | None = None,
) -> Iterator[tuple[Any, Controller[Any], SimTarget | SegmentProxy | None]]:
    """The bench's bus, the controller, and (simulated rig) the target on its own bus; the
    buses are closed on every exit path (see `execute` for `sim_valve`, `refuse`)."""
    rig = plan.rig
    controller = plan.controller_cls(plan.gains, plan.context())
    if rig.config.bus.is_ethercat:
        with contextlib.ExitStack() as links:
            proxy = None
            if rig.simulation is not None:
                realtime = plan.mode == "realtime"
                proxy = links.enter_context(
                    _simulated_segment(rig, plan.period_s, seed, realtime, plan.faults)
                )
            master = open_master(rig)
            links.callback(close_master, master)
            yield master, controller, proxy
        return
    with contextlib.ExitStack() as buses:
        bus = open_bus(rig, plan.mode)
        buses.callback(close_bus, bus)
        target = None
        if rig.simulation is not None:
            target_bus = open_bus(rig, plan.mode)
            if not sim_valve:
                target_bus = without_valve(target_bus, rig.config.devices)
            buses.callback(close_bus, target_bus)
            target = SimTarget(
                target_bus,
                rig.config.devices,
                rig.simulation,
                plan.period_s,
                seed,
                realtime=plan.mode == "realtime",
                faults=plan.faults,
                refuse=refuse,
            )
        yield bus, controller, target


@contextlib.contextmanager
def _simulated_segment(
    rig: Rig,
    period_s: float,
    seed: int,
    realtime: bool,
    faults: Sequence[FaultSpec] = (),
) -> Iterator[SegmentProxy | None]:
    """A simulated rig on EtherCAT: its segment served in a process of its own on
    simulation.segment_ifname (the other end of a veth pair from bus.ifname), stepping its
    plant per frame in lockstep; stopped on every exit path. Lockstep: the runner's target
    (the plant's state and the faults' events, asked once a cycle); realtime: None (the
    segment runs on its own clock, and the log has no plant group)."""
    sim, bus = rig.simulation, rig.config.bus
    assert sim is not None and bus.slaves is not None
    if not sim.segment_ifname:
        raise ConfigError(
            f"{rig.path}: simulation.segment_ifname: a simulated EtherCAT rig needs the "
            f"interface its segment answers on (the other end of a veth pair from {bus.ifname})"
        )
    try:
        proc, control = spawn_segment(
            sim.segment_ifname,
            rig.config.devices,
            map_slaves(bus.slaves, rig.config.devices),
            sim,
            period_s,
            seed,
            realtime=realtime,
            faults=faults,
        )
    except Exception as exc:  # noqa: BLE001 - the segment's process says why it did not start
        raise ConfigError(
            f"{rig.path}: simulation.segment_ifname: the simulated segment cannot serve "
            f"{sim.segment_ifname}: {exc}"
        ) from None
    try:
        if realtime:
            yield None
        else:
            control.send(("truth_keys",))
            yield SegmentProxy(control, tuple(control.recv()))
    finally:
        try:
            control.send(("stop",))
            control.poll(2.0)
        except (OSError, ValueError):
            pass
        proc.join(timeout=2.0)
        if proc.is_alive():
            proc.kill()


def execute(
    plan: Plan,
    *,
    seed: int,
    duration_s: float,
    progress: Callable[[int, int], None] | None = None,
    on_runner: Callable[[Runner], None] | None = None,
    stop_file: Path | None = None,
    sim_valve: bool = True,
    refuse: Mapping[str, tuple[int, int]] | None = None,
    live: tuple[str, int] | None = None,
    live_pace: bool = False,
    on_live: Callable[[int], None] | None = None,
) -> tuple[RunResult, Path]:
    """Open the bus, build drivers (and the simulated target), run, finalise the log; the
    recorder and the buses are closed on every exit path. `sim_valve` False: the simulated
    rig's valve twin is cut off the bus (`without_valve`), for another amplifier on its node.
    `refuse` (device -> (index, sub)): that twin aborts SDO writes of that object (a test's
    device that does not take a configured parameter). `live` (host, port): the log's channels
    are also served to Foxglove clients there (`on_live` is told the port bound); `live_pace`:
    a lockstep run is held back to the wall clock so a person can watch."""
    with _assembled(plan, seed, sim_valve, refuse) as (bus, controller, target):
        sensor_names = list(plan.rig.config.devices.sensors.present())
        layout = cycle_layout(sensor_names, controller, target.truth_keys if target else None)
        paced = live_pace and plan.mode != "realtime"
        recorder, path = _open_recorder(plan, seed, duration_s, layout, live, paced)
        if on_live is not None and recorder.live_port is not None:
            on_live(recorder.live_port)
        try:
            runner = _runner(
                plan, bus, controller, target, recorder, duration_s, progress, stop_file, paced
            )
            _log_plan(plan, recorder)
            if on_runner is not None:
                on_runner(runner)
            result = _run(plan, runner, target, recorder)
            recorder.add_metadata("summary", {"json": json.dumps(summary(plan, result, path))})
        finally:
            recorder.close()
        if recorder.failed:  # what was written stays readable; the summary says why not all
            result.log_error = recorder.failed
    return result, path


def execute_unlogged(
    plan: Plan,
    *,
    seed: int,
    duration_s: float,
    on_runner: Callable[[Runner], None] | None = None,
) -> RunResult:
    """`execute` without a log (a study's `--log summary`): the same run, cycle for cycle;
    its figures are the runner's own, which are the ones `replay` computes from a log."""
    with _assembled(plan, seed) as (bus, controller, target):
        runner = _runner(plan, bus, controller, target, None, duration_s, None, None)
        if on_runner is not None:
            on_runner(runner)
        return _run(plan, runner, target, None)


def _open_recorder(
    plan: Plan,
    seed: int,
    duration_s: float,
    layout: CycleLayout,
    live: tuple[str, int] | None = None,
    paced: bool = False,
) -> tuple[Recorder, Path]:
    """The log folder, the log's exclusive name, the recorder (its writer process started)."""
    exp, realtime = plan.experiment, plan.mode == "realtime"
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
            compression_level=exp.log.compression_level,
            chunk_size=exp.log.chunk_kib * 1024,
            frames=exp.log.frames,
            frames_window_s=exp.log.frames_window_s,
            cycle_every=exp.log.cycle_every,
            # small batches on the wall clock (realtime, or paced for a watcher)
            flush_every=FLUSH_EVERY_REALTIME if realtime or paced else FLUSH_EVERY,
            wait_for_writer=not realtime,
            live=live,
            link="ethercat" if plan.rig.config.bus.is_ethercat else "can",
        )
    except RecorderError as exc:  # e.g. a full disk: nothing has run, no log is kept
        path.unlink(missing_ok=True)  # (the file is this run's: created exclusively)
        raise ConfigError(f"log: {exc}") from None
    return recorder, path


def _runner(
    plan: Plan,
    bus: can.BusABC,
    controller: Controller[Any],
    target: SimTarget | SegmentProxy | None,
    recorder: Recorder | None,
    duration_s: float,
    progress: Callable[[int, int], None] | None,
    stop_file: Path | None,
    paced: bool = False,
) -> Runner:
    """Drivers, pacer and supervisor for the rig, and the runner that owns the cycle."""
    devices, realtime = plan.rig.config.devices, plan.mode == "realtime"
    limit = devices.valve.current_limit_ma
    supervisor = Supervisor(
        plan.rig.config.safety,
        plan.period_s,
        limit,
        needed_sensors(plan.controller_cls.needs, list(devices.sensors.present())),
    )
    make = partial(
        Runner,
        controller=controller,
        reference=build_reference(plan.experiment.reference),
        period_s=plan.period_s,
        n_slots=round(duration_s * plan.experiment.rate_hz),
        current_limit_ma=limit,
        pacer=(
            RealtimePacer(plan.period_s)
            if realtime
            else WallPacedLockstepPacer(plan.period_s)
            if paced
            else LockstepPacer()
        ),
        target=target,
        recorder=recorder,
        progress=progress,
        supervisor=supervisor,
        stop_file=stop_file,
    )
    if plan.rig.config.bus.is_ethercat:
        ecat = _ethercat_drivers(plan, bus, recorder)
        return make(ecat, bring_up=_ethercat_bring_up(ecat, recorder, realtime))
    drivers = RigDrivers(
        bus,
        devices,
        tap=recorder.frame if recorder is not None and recorder.frames != "none" else None,
        heartbeat_clock=time.monotonic if realtime else None,
    )
    assert not isinstance(target, SegmentProxy)  # a CAN rig's target is in-process
    network = sdo_network(drivers, target, realtime)
    return make(drivers, bring_up=rig_bring_up(plan.rig, network))


def _ethercat_drivers(plan: Plan, master: Any, recorder: Recorder | None) -> EthercatRigDrivers:
    """The rig's device clients on the EtherCAT segment, every exchange to the log."""
    rig = plan.rig.config
    assert rig.bus.slaves is not None and rig.bus.ifname is not None
    return EthercatRigDrivers(
        master,
        rig.devices,
        map_slaves(rig.bus.slaves, rig.devices),
        rig.bus.ifname,
        receive_timeout_us=rig.bus.receive_timeout_us,
        lockstep=plan.mode != "realtime",
        exchanged=recorder.exchange if recorder is not None and recorder.frames != "none" else None,
    )


def _ethercat_bring_up(
    drivers: EthercatRigDrivers, recorder: Recorder | None, realtime: bool
) -> BringUp:
    """The segment's scan and checks as the runner's bring-up, each step an `ethercat` event."""

    def log(message: str, data: dict[str, Any]) -> None:
        if recorder is not None:
            stamp = time.time_ns() if realtime else 0
            recorder.event(stamp, 0.0, 0, "ethercat", message, data)

    return lambda logged: drivers.bring_up(log, logged)


def _log_plan(plan: Plan, recorder: Recorder) -> None:
    """The gain conditions and the plan's warnings, as events before the first cycle."""
    realtime = plan.mode == "realtime"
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


def _run(
    plan: Plan, runner: Runner, target: SimTarget | SegmentProxy | None, recorder: Recorder | None
) -> RunResult:
    """The run itself; realtime: the PC's real-time hygiene applied (and restored after), the
    twin's thread started after it (it inherits priority and CPUs) and stopped at the end."""
    granted = None
    realtime = plan.mode == "realtime"
    if realtime:
        granted = rt.apply(plan.rig.config.realtime)
        if recorder is not None:
            recorder.event(time.time_ns(), 0.0, 0, "realtime", rt.describe(granted), granted.report)
            recorder.add_metadata("realtime", granted.report)
        if isinstance(target, SimTarget):
            target.start()
    try:
        result = runner.run()
        if granted is not None:
            result.realtime = granted.report
    finally:
        rt.restore(granted)
        if realtime and isinstance(target, SimTarget):
            time.sleep(0.01)  # let the twin take the final DISABLED setpoint
            target.stop()
    return result


def finite(value: Any) -> Any:
    """`value` with NaN and infinities as None: strict JSON has no NaN (a run of 0 cycles)."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: finite(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [finite(v) for v in value]
    return value


def summary(plan: Plan, result: RunResult, path: Path | None) -> dict[str, Any]:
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
    out["log"] = None if path is None else str(path)
    if result.log_error:
        out["log_error"] = result.log_error
    if result.silent:
        out["silent_at_end"] = result.silent
    return finite(out)

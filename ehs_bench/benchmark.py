"""What the bench's fidelity costs on this machine: the quickstart's lockstep loop (logging on,
off, and by part), the log writer alone, the log's size and its replay, each beside a bare loop
of the same plant and controller (no bus, no twins, no supervisor, no log) measured in the
same run. `ehs-bench benchmark` prints them; benchmarks/bench_run.py uses the same code."""

from __future__ import annotations

import math
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from drivers.rig import RigDrivers
from ehs_bench.bench import execute, open_bus
from ehs_bench.config import Rig, load_experiment, load_rig, presets_dir
from ehs_bench.controllers import ControlContext, Measurement
from ehs_bench.logformat import FRAME_ENTRY, CycleLayout
from ehs_bench.logwriter import writer_main
from ehs_bench.loop import Runner, cycle_layout
from ehs_bench.pacing import LockstepPacer
from ehs_bench.plan import Plan, plan_run
from ehs_bench.recorder import FLUSH_EVERY, Batcher
from ehs_bench.references import build_reference
from sim_target.config import build_load
from sim_target.plant import Plant
from sim_target.target import TRUTH_KEYS, SimTarget

QUICKSTART = "experiments/quickstart.yaml"  # under the presets (configs/)
BARE_COLUMNS = ("t", "x1", "x2", "x3", "x4", "x5", "u_ma", "xd")  # the bare loop's trajectory

# (key, what) of the no-log cycle's parts, as loop_parts times them
PARTS = (
    ("plant", "plant (Plant.advance)"),  # the table adds its integrator
    ("answer", "twins: sample, noise, build + send TPDOs"),
    ("target", "target: receive + handle SYNC, setpoint"),
    ("sync", "drivers: SYNC out (begin_cycle)"),
    ("drain", "drivers: receive + decode answers"),
    ("end", "drivers: end_cycle"),
    ("supervisor", "safety supervisor"),
    ("controller", "controller.step"),
    ("write", "drivers: setpoint out (write)"),
    ("rest", "runner, reference, measurement, bookkeeping"),
)


def quickstart_plan(out_dir: Path) -> Plan:
    """The shipped quickstart (rig A, PI+FF, 1 Hz sine, 1 kHz), its logs into `out_dir`."""
    path = presets_dir() / QUICKSTART
    exp, rig_path = load_experiment(path)
    return plan_run(exp, path, load_rig(rig_path), out_dir=out_dir)


class Capture(Batcher):
    """Stands in for the Recorder: packs what the loop hands it as the Recorder does, and keeps
    the batches to feed the writer alone."""

    def __init__(self, layout: CycleLayout) -> None:
        self.layout = layout  # the Runner checks it against its own
        self.link, self.frames, self.frames_window_s, self.cycle_every = "can", "all", 5.0, 1
        self.flush_every = FLUSH_EVERY
        self.on_failure: Callable[[str], None] | None = None
        self.batches: list[tuple[Any, ...]] = []
        self._init_batches()

    def _send(self, msg: tuple) -> None:
        self.batches.append(msg)


def layout_of(plan: Plan) -> CycleLayout:
    """The /bench/cycle layout of the plan's lockstep runs (the simulated rig's truth in it)."""
    ctl = plan.controller_cls(plan.gains, plan.context())
    return cycle_layout(list(plan.rig.config.devices.sensors.present()), ctl, TRUTH_KEYS)


def _with_interface(rig: Rig, interface: str) -> Rig:
    if interface == rig.config.bus.interface:
        return rig
    bus_cfg = rig.config.bus.model_copy(update={"interface": interface})
    return type(rig)(rig.config.model_copy(update={"bus": bus_cfg}), rig.path)


def runner(
    plan: Plan,
    rig: Rig,
    bus: can.BusABC,
    tbus: can.BusABC,
    capture: Capture | None = None,
    n_cycles: int | None = None,
) -> Runner:
    """The plan's lockstep loop on the given bus pair, built as the bench builds it, without a
    recorder (`capture` only: the frames tapped and the cycles kept) and without bring-up."""
    if rig.simulation is None:
        raise ValueError(f"{rig.path}: the lockstep loop needs a simulated rig")
    limit = rig.config.devices.valve.current_limit_ma
    return Runner(
        RigDrivers(bus, rig.config.devices, tap=capture.frame if capture else None),
        plan.controller_cls(plan.gains, ControlContext(plan.period_s, limit)),
        build_reference(plan.experiment.reference),
        period_s=plan.period_s,
        n_slots=n_cycles if n_cycles is not None else plan.experiment.n_cycles,
        current_limit_ma=limit,
        pacer=LockstepPacer(),
        target=SimTarget(tbus, rig.config.devices, rig.simulation, plan.period_s, 0),
        recorder=capture,  # type: ignore[arg-type]  # the recorder's duck: what the loop calls
    )


def loop_only(
    plan: Plan, interface: str, capture: Capture | None = None, n_cycles: int | None = None
) -> float:
    """Wall time [s] of one no-log lockstep run of the plan over `interface`."""
    rig = _with_interface(plan.rig, interface)
    bus, tbus = open_bus(rig, "lockstep"), open_bus(rig, "lockstep")
    try:
        run = runner(plan, rig, bus, tbus, capture, n_cycles)
        t = time.perf_counter()
        run.run()
        return time.perf_counter() - t
    finally:
        bus.shutdown()
        tbus.shutdown()


def _timed(acc: dict[str, int], key: str, fn: Callable[..., Any]) -> Callable[..., Any]:
    clock = time.perf_counter_ns

    def timed(*args: Any) -> Any:
        t = clock()
        out = fn(*args)
        acc[key] = acc.get(key, 0) + clock() - t
        return out

    return timed


def loop_parts(plan: Plan, n_cycles: int | None = None) -> tuple[float, dict[str, float]]:
    """One no-log run with timers around its parts: (wall s, {part: s}). Each timer adds about
    a quarter of a microsecond to its part, so the parts sum to a little more than the plain
    no-log figure."""
    rig = plan.rig
    bus, tbus = open_bus(rig, "lockstep"), open_bus(rig, "lockstep")
    acc: dict[str, int] = {}
    try:
        run = runner(plan, rig, bus, tbus, None, n_cycles)
        target, ctl, drv = run.target, run.controller, run.drivers
        assert isinstance(target, SimTarget)
        plant: Any = target.plant  # its stepper, wrapped
        plant._step = _timed(acc, "plant", plant._step)
        setattr(target, "_on_sync", _timed(acc, "on_sync", target._on_sync))  # noqa: B010
        setattr(target, "poll", _timed(acc, "poll", target.poll))  # noqa: B010
        for name, key in (
            ("begin_cycle", "sync"),
            ("drain", "drain"),
            ("end_cycle", "end"),
            ("write", "write"),
        ):
            setattr(drv, name, _timed(acc, key, getattr(drv, name)))
        setattr(ctl, "step", _timed(acc, "controller", ctl.step))  # noqa: B010
        setattr(run.supervisor, "step", _timed(acc, "supervisor", run.supervisor.step))  # noqa: B010
        run._bind()  # the runner binds its parts' methods once: again, to take the timers
        t = time.perf_counter()
        run.run()
        wall = time.perf_counter() - t
    finally:
        bus.shutdown()
        tbus.shutdown()
    out = {k: v * 1e-9 for k, v in acc.items()}
    out["answer"] = out.pop("on_sync") - out["plant"]
    out["target"] = out.pop("poll") - out["answer"] - out["plant"]
    out["rest"] = wall - sum(out.values())
    return wall, out


class _Feed:
    """The writer's pipe, played from memory: the batches, then EOF."""

    def __init__(self, batches: list[tuple[Any, ...]]) -> None:
        self._it = iter(batches)

    def recv(self) -> tuple[Any, ...]:
        try:
            return next(self._it)
        except StopIteration:
            raise EOFError from None

    def send(self, _: object) -> None:
        pass


def writer_only(plan: Plan, capture: Capture, path: Path) -> float:
    """Wall time [s] of the writer (slicing + MCAP) alone on a captured run's batches, as the
    recorder hands them over."""
    capture.flush()
    feed = _Feed(capture.batches)
    path.unlink(missing_ok=True)
    t = time.perf_counter()
    writer_main(str(path), layout_of(plan), {}, "zstd", 1 << 20, feed, feed)
    return time.perf_counter() - t


def bare_loop(plan: Plan, n_cycles: int) -> tuple[float, np.ndarray]:
    """The baseline: the plan's plant (the simulated rig's true parameters and load) and
    controller (its gains, the same reference and current limit) in a plain Python loop, the
    true state as the measurement, no bus, twins, supervisor or log; the trajectory kept in
    memory (BARE_COLUMNS). Returns (wall s, trajectory). The same hold as the bench: cycle n's
    current drives the plant from t_n to t_n+1."""
    sim = plan.rig.simulation
    if sim is None:
        raise ValueError(f"{plan.rig.path}: the bare loop needs a simulated rig")
    if sim.chambers is not None:
        raise ValueError(f"{plan.rig.path}: the bare loop runs (2.39) only, not `chambers`")
    dt = plan.period_s
    params = sim.true_params()
    load = build_load(sim.load)
    plant = Plant(params, load, sim.integrator)
    substeps = sim.substeps(dt)
    devices = plan.rig.config.devices
    limit = min(devices.valve.current_limit_ma, devices.valve.rated_current_ma)
    ctl = plan.controller_cls(plan.gains, plan.context())
    ctl.reset()
    sample = build_reference(plan.experiment.reference).sample
    step, advance, load_force = ctl.step, plant.advance, plant.load_force
    ps, k, b = params.Ps, params.k, params.b
    x = plant.initial_state(sim.initial_position_m)
    u = 0.0
    rows: list[tuple[float, ...]] = []
    keep = rows.append
    t0 = time.perf_counter()
    for n in range(n_cycles):
        t = n * dt
        x1, x2, x3 = x[0], x[1], x[2]
        meas = Measurement(
            x1,
            0.5 * (ps + x3),
            0.5 * (ps - x3),
            x3,
            ps,
            k * x1 + b * x2 + load_force(t, x1, x2),
            u,
        )
        r = sample(t)
        u = float(step(t, meas, r).current_ma)
        u = limit if u > limit else -limit if u < -limit else u
        keep((t, *x, u, r.x))
        x = advance(x, u, t, dt, substeps)
    wall = time.perf_counter() - t0
    return wall, np.array(rows, dtype=np.float64)


def bare_save(trajectory: np.ndarray, path: Path) -> float:
    """The bare loop's log: its trajectory as one .npy file; wall s."""
    t = time.perf_counter()
    with open(path, "wb") as f:
        np.save(f, trajectory)
    return time.perf_counter() - t


def bare_replay(path: Path) -> tuple[float, dict[str, float]]:
    """The bare loop's replay: its .npy read back and the tracking error's figures; wall s."""
    t = time.perf_counter()
    c = np.load(path)
    e = c[:, 1] - c[:, 7]
    out = {
        "rms_error_m": float(np.sqrt(np.mean(e * e))),
        "max_abs_error_m": float(np.max(np.abs(e))),
    }
    return time.perf_counter() - t, out


def _cycles_timed(out: list[float]) -> Callable[[Runner], None]:
    """An `execute` hook: the runner's cycles timed (wall s into `out`), without the bring-up,
    pre-flight and end that `RunResult.wall_s` also covers."""

    def hook(run: Runner) -> None:
        cycles = run._cycles

        def timed() -> str:
            t = time.perf_counter()
            try:
                return cycles()
            finally:
                out.append(time.perf_counter() - t)

        setattr(run, "_cycles", timed)  # noqa: B010

    return hook


@dataclass
class Figures:
    """One benchmark's figures: wall times [s], best of `repeat`; the log's size [bytes]."""

    n_cycles: int
    sim_s: float
    repeat: int
    wall: dict[str, float] = field(default_factory=dict)  # best wall s by measurement
    parts: dict[str, float] = field(default_factory=dict)  # no-log cycle by part [s]
    parts_wall: float = math.inf  # that run's wall s (with its timers)
    log_bytes: int = 0
    bare_bytes: int = 0
    cycle_message_bytes: int = 0  # a /bench/cycle payload, before compression

    def keep(self, name: str, wall: float) -> None:
        self.wall[name] = min(self.wall.get(name, math.inf), wall)


def measure(
    plan: Plan,
    *,
    duration_s: float,
    repeat: int,
    replay: Callable[[Path], object],
    progress: Callable[[str], None] | None = None,
) -> Figures:
    """Every measurement `repeat` times, interleaved (the machine's noise hits all alike), the
    best of each kept. `replay(path)` is `ehs-bench replay --json`'s work on a log (the command
    layer's). The log's size is the full run's file; the replay reads that log."""
    n = round(duration_s * plan.experiment.rate_hz)
    fig = Figures(n_cycles=n, sim_s=n * plan.period_s, repeat=repeat)
    say = progress or (lambda _: None)
    with tempfile.TemporaryDirectory(prefix="ehs-bench-benchmark-") as tmp:
        folder = Path(tmp)
        for i in range(repeat):
            say(f"round {i + 1} of {repeat}")
            wall, trajectory = bare_loop(plan, n)
            fig.keep("bare", wall)
            npy = folder / "bare.npy"
            fig.keep("bare-save", bare_save(trajectory, npy))
            fig.bare_bytes = npy.stat().st_size
            fig.keep("bare-replay", bare_replay(npy)[0])
            cycles: list[float] = []
            result, log = execute(
                plan, seed=0, duration_s=fig.sim_s, on_runner=_cycles_timed(cycles)
            )
            fig.keep("full", result.wall_s)
            fig.keep("full-cycles", cycles[0])
            fig.log_bytes = log.stat().st_size
            t = time.perf_counter()
            replay(log)
            fig.keep("replay", time.perf_counter() - t)
            log.unlink()
            fig.keep("no-log", loop_only(plan, "ehs_loopback", n_cycles=n))
            capture = Capture(layout_of(plan))
            fig.cycle_message_bytes = capture.layout.size
            loop_only(plan, "ehs_loopback", capture, n_cycles=n)
            fig.keep("writer", writer_only(plan, capture, folder / "writer.mcap"))
            wall, parts = loop_parts(plan, n)
            if wall < fig.parts_wall:
                fig.parts_wall, fig.parts = wall, parts
    return fig


def figures_dict(fig: Figures) -> dict[str, Any]:
    """The figures as one JSON object: simulated s per wall s, µs a cycle, MB per minute, and
    each one's ratio to the bare loop's (the bare figure over the bench's: how many times the
    bare loop's time the bench's fidelity costs)."""
    sim, n, w = fig.sim_s, fig.n_cycles, fig.wall
    per_min = 60.0 / sim

    def speed(key: str) -> float:
        return sim / w[key]

    bare_us = w["bare"] / n * 1e6
    return {
        "cycles": n,
        "simulated_s": sim,
        "repeat": fig.repeat,
        "bare_loop": {"sim_s_per_wall_s": speed("bare"), "us_per_cycle": bare_us},
        "lockstep_logging": {
            "sim_s_per_wall_s": speed("full"),
            "us_per_cycle": w["full"] / n * 1e6,
            "x_bare_time": w["full"] / w["bare"],
        },
        "lockstep_logging_cycles": {
            "sim_s_per_wall_s": speed("full-cycles"),
            "us_per_cycle": w["full-cycles"] / n * 1e6,
            "x_bare_time": w["full-cycles"] / w["bare"],
            "start_and_end_ms": (w["full"] - w["full-cycles"]) * 1e3,
        },
        "lockstep_no_log": {
            "sim_s_per_wall_s": speed("no-log"),
            "us_per_cycle": w["no-log"] / n * 1e6,
            "x_bare_time": w["no-log"] / w["bare"],
        },
        "parts_us_per_cycle": {
            "with_timers": fig.parts_wall / n * 1e6,
            **{key: fig.parts[key] / n * 1e6 for key, _ in PARTS},
        },
        "parts_x_bare_cycle": {key: fig.parts[key] / w["bare"] for key, _ in PARTS},
        "writer": {
            "sim_s_per_wall_s": speed("writer"),
            "bare_sim_s_per_wall_s": speed("bare-save"),
            "x_bare_time": w["writer"] / w["bare-save"],
        },
        "log": {
            "mb_per_minute": fig.log_bytes * per_min / 1e6,
            "bytes_per_cycle": fig.log_bytes / n,
            "cycle_message_bytes": fig.cycle_message_bytes,
            "frame_bytes": FRAME_ENTRY.size,
            "bare_mb_per_minute": fig.bare_bytes * per_min / 1e6,
            "x_bare_size": fig.log_bytes / fig.bare_bytes,
        },
        "replay": {
            "sim_s_per_wall_s": speed("replay"),
            "bare_sim_s_per_wall_s": speed("bare-replay"),
            "x_bare_time": w["replay"] / w["bare-replay"],
        },
    }

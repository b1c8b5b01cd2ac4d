"""The simulated rig on the bus: the plant behind device twins that only speak the wire protocol."""

from __future__ import annotations

import threading
import time

import can
import numpy as np

from drivers.config import DevicesConfig
from sim_target.config import SimulationConfig, build_load
from sim_target.plant import Plant, State
from sim_target.twins import NoiseSource, SensorTwin, ValveAmplifierTwin

TRUTH_KEYS = ("x1", "x2", "x3", "x4", "x5", "FL", "FF", "u_ma")
MAX_CATCH_UP_PERIODS = 50  # realtime: a longer gap between SYNCs is not simulated in full


class SimTarget:
    """Answers SYNC with sensor frames sampled from the plant; applies the received setpoint.

    Each SYNC after the first advances the plant by one control period (lockstep) or by the
    whole periods elapsed on the wall clock since the previous SYNC (realtime), with the valve
    current held from the last setpoint (zero-order hold), and then samples the sensors.
    """

    def __init__(
        self,
        bus: can.BusABC,
        devices: DevicesConfig,
        sim: SimulationConfig,
        period_s: float,
        seed: int,
        realtime: bool = False,
        reset_after_s: float | None = None,
    ) -> None:
        self.bus = bus
        self.period_s = period_s
        self.realtime = realtime
        self.substeps = sim.substeps(period_s)
        self.params = sim.true_params()
        self.plant = Plant(self.params, build_load(sim.load))
        self.x: State = self.plant.initial_state(sim.initial_position_m)
        self.t = 0.0
        self._k = 0  # periods simulated
        self.reset_after_s = reset_after_s  # realtime: a SYNC after this much silence = new run
        self._x0 = self.x
        self.sync_cob_id = devices.sync_cob_id
        present = devices.sensors.present()
        # one independent stream per sensor (and one for the valve current), all from `seed`
        streams = np.random.SeedSequence(seed).spawn(len(present) + 1)
        noise = sim.noise

        def source(level: float, ss: np.random.SeedSequence) -> NoiseSource:
            return NoiseSource(level, noise.distribution, np.random.default_rng(ss))

        self.sensors = {
            name: SensorTwin(name, cfg, source(getattr(noise, name), ss))
            for (name, cfg), ss in zip(present.items(), streams[:-1], strict=True)
        }
        self.valve = ValveAmplifierTwin(devices.valve, source(noise.valve_current, streams[-1]))
        self._synced = False
        self._last_sync_ns = 0
        self.syncs = 0
        self.ignored_frames = 0
        self.error = ""  # realtime: why the serving thread stopped, if it did
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    # -- what the sensors see -------------------------------------------------------------
    def sensor_values(self) -> dict[str, float]:
        """True physical values at the transducers for the current state.

        The three-state model carries only PL = PA - PB; the chambers are split symmetrically
        about half the supply pressure (PA = (Ps + PL)/2, PB = (Ps - PL)/2), as for a matched,
        critically centred valve on a symmetric cylinder. The load cell sits between rod and
        load and reads the force the rod transmits: k x1 + b x2 + FL.
        """
        x1, x2, x3 = self.x[0], self.x[1], self.x[2]
        ps = self.params.Ps
        return {
            "lvdt": x1,
            "pressure_a": 0.5 * (ps + x3),
            "pressure_b": 0.5 * (ps - x3),
            "pressure_supply": ps,
            "load_cell": self.params.k * x1
            + self.params.b * x2
            + self.plant.load_force(self.t, x1, x2),
        }

    def truth(self) -> tuple[float, ...]:
        """Plant state and forces for the log, in the order of TRUTH_KEYS."""
        x = self.x
        return (
            *x,
            self.plant.load_force(self.t, x[0], x[1]),
            self.plant.friction(x[1]),
            self.valve.current_ma,
        )

    # -- the wire -------------------------------------------------------------------------
    def handle(self, msg: can.Message) -> None:
        cob = msg.arbitration_id
        if cob == self.sync_cob_id and not msg.is_extended_id:
            self._on_sync()
        elif cob == self.valve.rpdo_cob_id and not msg.is_extended_id:
            self.valve.on_setpoint(msg.data)
        else:
            self.ignored_frames += 1

    def _on_sync(self) -> None:
        periods = 1
        if self.realtime:
            now = time.perf_counter_ns()
            gap_s = (now - self._last_sync_ns) * 1e-9
            if self._synced and self.reset_after_s is not None and gap_s > self.reset_after_s:
                self.reset()
            if self._synced:
                periods = min(max(round(gap_s / self.period_s), 1), MAX_CATCH_UP_PERIODS)
            self._last_sync_ns = now
        if self._synced:
            dt, u = self.period_s, self.valve.current_ma
            for _ in range(periods):
                self.x = self.plant.advance(self.x, u, self.t, dt, self.substeps)
                self._k += 1
                self.t = self._k * dt  # k x period: no drift from summing dt
        self._synced = True
        self.syncs += 1
        stamp = time.time() if self.realtime else self.t
        values = self.sensor_values()
        send = self.bus.send
        for name, twin in self.sensors.items():
            send(twin.frame(values[name], stamp))
        send(self.valve.status_frame(stamp))

    def reset(self) -> None:
        """Back to the initial state (plant at rest, valve output off), as a fresh rig."""
        self.x, self.t, self._k, self._synced = self._x0, 0.0, 0, False
        self.valve.control_word, self.valve.setpoint_raw, self.valve.current_ma = 0, 0, 0.0

    def poll(self) -> None:
        """Process every frame waiting on the bus (lockstep: called by the runner each cycle)."""
        recv = self.bus.recv
        msg = recv(0.0)
        while msg is not None:
            self.handle(msg)
            msg = recv(0.0)

    # -- realtime: serve from a thread ----------------------------------------------------
    def start(self) -> None:
        """Serve the bus from a daemon thread until stop()."""
        self._thread = threading.Thread(target=self._serve, name="sim-target", daemon=True)
        self._thread.start()

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(0.05)
            except can.CanError:
                continue
            if msg is not None:
                try:
                    self.handle(msg)
                except Exception as exc:  # noqa: BLE001 - a broken simulation goes silent
                    self.error = f"{type(exc).__name__}: {exc}"
                    return

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None

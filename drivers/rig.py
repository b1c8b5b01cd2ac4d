"""All device clients of one rig over one bus: SYNC out, process data in, setpoint out."""

from __future__ import annotations

import time
from collections.abc import Callable

import can

from drivers.config import DevicesConfig
from drivers.pdo import TpdoClient
from drivers.protocol import CW_DISABLED, encode_sync, next_sync
from drivers.sensor import SensorClient
from drivers.valve import ValveAmplifierClient

FrameTap = Callable[[can.Message, bool], None]  # (frame, sent_by_bench)


class RigDrivers:
    """Drives one rig's devices over a bus it is handed (it never opens or closes one).

    `tap` sees every frame sent and received, for the log. Bus errors on the hot path are
    counted, not raised.
    """

    def __init__(
        self, bus: can.BusABC, devices: DevicesConfig, tap: FrameTap | None = None
    ) -> None:
        self.bus = bus
        self.tap = tap
        self.sync_cob_id = devices.sync_cob_id
        self.sensors = {
            name: SensorClient(name, cfg) for name, cfg in devices.sensors.present().items()
        }
        self.valve = ValveAmplifierClient(devices.valve)
        self.clients: list[TpdoClient] = [*self.sensors.values(), self.valve]
        self._by_id: dict[int, TpdoClient] = {c.cob_id: c for c in self.clients}
        self._sync_counter = 0
        self.unexpected_frames = 0  # ids no client listens to, error frames
        self.late_frames = 0  # arrived after their cycle's read had ended
        self.tx_errors = 0
        self.rx_errors = 0

    def send(self, msg: can.Message) -> bool:
        try:
            self.bus.send(msg)
        except Exception:  # noqa: BLE001 - CanError, or OSError from a network-backed bus
            self.tx_errors += 1
            return False
        if self.tap is not None:
            self.tap(msg, True)
        return True

    def begin_cycle(self, stamp: float) -> None:
        """Start a cycle: take frames that arrived after the last cycle's read (late answers:
        their values are kept, but they do not make this cycle fresh), clear the fresh flags,
        send SYNC."""
        recv = self._recv
        msg = recv(0.0)
        while msg is not None:
            self.late_frames += 1
            self.dispatch(msg)
            msg = recv(0.0)
        for c in self.clients:
            c.begin_cycle()
        self._sync_counter = next_sync(self._sync_counter)
        self.send(
            can.Message(
                timestamp=stamp,
                arbitration_id=self.sync_cob_id,
                data=encode_sync(self._sync_counter),
                is_extended_id=False,
            )
        )

    def dispatch(self, msg: can.Message) -> None:
        if self.tap is not None:
            self.tap(msg, False)
        client = (
            None
            if msg.is_error_frame or msg.is_extended_id
            else self._by_id.get(msg.arbitration_id)
        )
        if client is None:
            self.unexpected_frames += 1
        else:
            client.handle(msg)

    def _recv(self, timeout: float) -> can.Message | None:
        try:
            return self.bus.recv(timeout)
        except Exception:  # noqa: BLE001 - CanError, or OSError from a network-backed bus
            self.rx_errors += 1
            if timeout:
                time.sleep(min(timeout, 1e-3))  # a dead link must not become a busy loop
            return None

    def drain(self) -> None:
        """Take every frame already waiting (lockstep: the twins have answered synchronously)."""
        recv = self._recv
        msg = recv(0.0)
        while msg is not None:
            self.dispatch(msg)
            msg = recv(0.0)

    def collect(self, deadline_ns: int) -> None:
        """Take frames until every device has answered this cycle or the deadline passes."""
        clients = self.clients
        while True:
            remaining = deadline_ns - time.perf_counter_ns()
            if remaining <= 0:
                break
            msg = self._recv(remaining * 1e-9)
            if msg is None:
                break
            self.dispatch(msg)
            if all(c.fresh for c in clients):
                break
        self.drain()

    def silent(self) -> list[str]:
        """Devices that have not sent one valid frame yet."""
        names = [*self.sensors, "valve"]
        return [n for n, c in zip(names, self.clients, strict=True) if c.frames == 0]

    def end_cycle(self) -> None:
        for c in self.clients:
            c.end_cycle()

    def write(self, current_ma: float, control_word: int, stamp: float) -> None:
        self.send(self.valve.setpoint_frame(current_ma, control_word, stamp))

    def disable(self, stamp: float) -> None:
        """Command the amplifier to DISABLED with zero setpoint."""
        self.write(0.0, int(CW_DISABLED), stamp)

    def counters(self) -> dict[str, dict[str, int] | int]:
        out: dict[str, dict[str, int] | int] = {
            name: c.counters() for name, c in self.sensors.items()
        }
        out["valve"] = self.valve.counters()
        out["unexpected_frames"] = self.unexpected_frames
        out["late_frames"] = self.late_frames
        out["tx_errors"] = self.tx_errors
        out["rx_errors"] = self.rx_errors
        return out

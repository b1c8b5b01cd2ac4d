"""The simulated rig as a separate process, reachable over python-can-remote on loopback.

A bench in another process then talks to it exactly as to hardware: its rig file names
`interface: remote, channel: ws://127.0.0.1:PORT/` and has no `simulation` block, so the bench
builds no twin of its own and paces on the wall clock.
"""

from __future__ import annotations

import logging
import threading

import can
from can_remote.server import RemoteServer

from drivers.config import DevicesConfig
from sim_target.config import SimulationConfig
from sim_target.target import SimTarget

DEFAULT_PORT = 54701


def serve(
    devices: DevicesConfig,
    simulation: SimulationConfig,
    *,
    host: str = "127.0.0.1",
    port: int = DEFAULT_PORT,
    rate_hz: float = 1000.0,
    seed: int = 0,
    reset_after_s: float = 0.5,
    stop: threading.Event | None = None,
    ready: threading.Event | None = None,
) -> None:
    """Serve the twins of `devices` in front of `simulation` until `stop` is set (or forever)."""
    logging.getLogger("can_remote").setLevel(logging.WARNING)
    channel = f"ehs-sim-serve-{port}"
    server = RemoteServer(host, port, interface="ehs_loopback", channel=channel)  # binds first
    bus = can.Bus(interface="ehs_loopback", channel=channel)
    target = SimTarget(
        bus,
        devices,
        simulation,
        1.0 / rate_hz,
        seed,
        realtime=True,
        reset_after_s=reset_after_s,
    )
    target.start()
    thread = threading.Thread(target=server.serve_forever, name="can-remote", daemon=True)
    thread.start()
    try:
        if ready is not None:
            ready.set()
        (stop or threading.Event()).wait()
    finally:
        server.shutdown()
        server.server_close()
        target.stop()
        bus.shutdown()

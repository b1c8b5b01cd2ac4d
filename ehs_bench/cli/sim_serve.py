"""`ehs-bench sim-serve`: the simulated rig in its own process, for benches in other processes:
over python-can-remote on loopback (a CAN rig), or as an EtherCAT segment on a network
interface (an ethercat rig: the other end of a veth pair from the bench's bus.ifname)."""

from __future__ import annotations

import argparse
import math
import signal
import threading
from typing import NoReturn

from drivers.ethercat import map_slaves
from ehs_bench import rt
from ehs_bench.cli.common import EXIT_OK
from ehs_bench.config import Rig, load_rig
from ehs_bench.core.errors import ConfigError
from sim_target.ethercat.gateway import SimSegment, serve_segment
from sim_target.serve import serve


def main(args: argparse.Namespace) -> int:
    rig = load_rig(args.rig)
    if rig.simulation is None:
        raise ConfigError(f"{args.rig}: simulation: a rig to serve needs a `simulation` block")
    if not 0 < args.port < 65536:
        raise ConfigError(f"--port: expected 1..65535, got {args.port}")
    if not (args.rate > 0 and math.isfinite(args.rate)):
        raise ConfigError(f"--rate: expected a positive rate in Hz, got {args.rate}")
    if not (args.reset_after > 0 and math.isfinite(args.reset_after)):
        raise ConfigError(f"--reset-after: expected a positive time in s, got {args.reset_after}")
    if rig.config.bus.is_ethercat:
        return _serve_segment(rig, args)
    if args.ifname is not None:
        raise ConfigError(
            f"--ifname: only for a rig whose bus is ethercat ({args.rig}'s is "
            f"{rig.config.bus.interface}, served over python-can-remote on --host/--port)"
        )

    # the served rig's `realtime` block, before the serving threads start (they inherit it):
    # over loopback the server is as much a part of the loop as the bench
    granted = rt.apply(rig.config.realtime)
    print(rt.describe(granted), flush=True)
    stop, ready = threading.Event(), threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    threading.Thread(
        target=lambda: (
            ready.wait()
            and print(
                f"serving {rig.config.name} on ws://{args.host}:{args.port}/ "
                f"(rate {args.rate:g} Hz); stop with Ctrl-C",
                flush=True,
            )
        ),
        daemon=True,
    ).start()
    try:
        serve(
            rig.config.devices,
            rig.simulation,
            host=args.host,
            port=args.port,
            rate_hz=args.rate,
            seed=args.seed,
            reset_after_s=args.reset_after,
            stop=stop,
            ready=ready,
        )
    except OSError as exc:
        raise ConfigError(
            f"--host/--port: cannot listen on {args.host}:{args.port}: {exc.strerror or exc}"
        ) from None
    return EXIT_OK


class _Stopped(Exception):
    """SIGINT/SIGTERM: leave the segment's socket loop."""


def _stop(*_: object) -> NoReturn:
    raise _Stopped


def _serve_segment(rig: Rig, args: argparse.Namespace) -> int:
    """The rig's devices as an EtherCAT segment on --ifname (or simulation.segment_ifname),
    on the wall clock, in this process (a single socket loop drives the twins)."""
    assert rig.simulation is not None
    ifname = args.ifname or rig.simulation.segment_ifname
    key = "--ifname" if args.ifname else "simulation.segment_ifname"
    if not ifname:
        raise ConfigError(
            f"--ifname: {args.rig} is an ethercat rig; name the interface the segment answers "
            "on (the other end of a veth pair from bus.ifname), here or as "
            "simulation.segment_ifname"
        )
    if ifname == rig.config.bus.ifname:
        raise ConfigError(
            f"{key}: {ifname} is bus.ifname, the bench's side; the segment answers on the "
            "other end of the veth pair"
        )
    assert rig.config.bus.slaves is not None  # an ethercat bus lists them (BusConfig)
    slaves = map_slaves(rig.config.bus.slaves, rig.config.devices)
    granted = rt.apply(rig.config.realtime)
    print(rt.describe(granted), flush=True)
    segment = SimSegment(
        rig.config.devices,
        slaves,
        rig.simulation,
        1.0 / args.rate,
        args.seed,
        realtime=True,
        reset_after_s=args.reset_after,
    )
    before = {sig: signal.signal(sig, _stop) for sig in (signal.SIGINT, signal.SIGTERM)}

    def ready() -> None:
        print(
            f"serving {rig.config.name} as an EtherCAT segment of {len(slaves)} slaves on "
            f"{ifname} (rate {args.rate:g} Hz); stop with Ctrl-C",
            flush=True,
        )

    try:
        serve_segment(ifname, segment, ready=ready)
    except _Stopped:
        pass
    except OSError as exc:
        raise ConfigError(
            f"{key}: cannot answer on {ifname}: {exc.strerror or exc} (a raw socket needs "
            "CAP_NET_RAW, and the interface must exist)"
        ) from None
    finally:
        for sig, handler in before.items():
            signal.signal(sig, handler)
    return EXIT_OK

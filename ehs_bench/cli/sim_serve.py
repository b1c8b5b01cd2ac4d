"""`ehs-bench sim-serve`: the simulated rig in its own process, for benches over
python-can-remote on loopback."""

from __future__ import annotations

import argparse
import math
import signal
import threading

from ehs_bench import rt
from ehs_bench.cli.common import EXIT_OK
from ehs_bench.config import load_rig
from ehs_bench.core.errors import ConfigError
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

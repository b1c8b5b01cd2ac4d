"""`ehs-bench replay`: a run's summary and figures from its log; `--rerun` a controller on the
logged measurements (or the closed loop on the logged rig); `--to-bus` the frames onto a bus."""

from __future__ import annotations

import argparse
import json

from ehs_bench import replay
from ehs_bench.cli.common import EXIT_CONFIG, EXIT_OK, check_out_dir, fail, figure_path, save
from ehs_bench.core.errors import ConfigError
from ehs_bench.core.values import read_assignments
from ehs_bench.export import PlaybackResult, parse_bus, to_bus
from ehs_bench.logread import LogError
from ehs_bench.rerun import ClosedLoopResult, RerunResult, rerun, rerun_closed_loop


def main(args: argparse.Namespace) -> int:

    if args.rerun or args.to_bus:
        return _replay_action(args)
    if args.controller or args.set or args.closed_loop:
        return fail(EXIT_CONFIG, "--controller, --set and --closed-loop need --rerun")

    if args.plot:
        figure_path(args.plot, "--plot")
    if args.report:
        check_out_dir(args.report, "--report")
    try:
        log = replay.load(args.log, figures=bool(args.plot or args.report), salvage=args.salvage)
        s = replay.summarize(log)
        figures: list[str] = []
        if args.plot:
            save(lambda: replay.plot(log, args.plot), "--plot")
            figures.append(str(args.plot))
        if args.report:
            args.report.mkdir(parents=True, exist_ok=True)
            figures += map(str, save(lambda: replay.report(log, args.report), "--report"))
    except LogError as exc:
        return fail(EXIT_CONFIG, str(exc))
    if figures:
        s["figures"] = figures
    if args.json:
        print(json.dumps(s, allow_nan=False))
    else:
        print(replay.human(s))
        for f in figures:
            print(f"  figure: {f}")
    return EXIT_OK


def _replay_action(args: argparse.Namespace) -> int:
    """`replay --rerun` (offline or closed loop) and `replay --to-bus`."""
    try:
        if args.to_bus:
            if not (args.speed > 0):
                raise ConfigError(f"--speed: expected a positive factor, got {args.speed}")
            interface, channel = parse_bus(args.to_bus)
            result: PlaybackResult | ClosedLoopResult | RerunResult = to_bus(
                args.log, interface, channel, speed=args.speed
            )
        else:
            overrides = read_assignments(args.set)
            if args.closed_loop:
                result = rerun_closed_loop(args.log, args.controller, overrides)
            else:
                result = rerun(args.log, args.controller, overrides)
    except LogError as exc:
        return fail(EXIT_CONFIG, str(exc))
    if args.json:
        print(json.dumps(result.as_dict(), allow_nan=False))
    else:
        report = result.report()
        print(report if isinstance(report, str) else "\n".join(report))
    return EXIT_OK

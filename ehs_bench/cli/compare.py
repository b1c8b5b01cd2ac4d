"""`ehs-bench compare`: several runs' metrics side by side, their errors overlaid."""

from __future__ import annotations

import argparse
import json

from ehs_bench import replay
from ehs_bench.cli.common import EXIT_CONFIG, EXIT_OK, fail, figure_path, save
from ehs_bench.core.errors import ConfigError
from ehs_bench.logread import LogError


def main(args: argparse.Namespace) -> int:

    if len(args.logs) < 2:
        raise ConfigError("compare: expected two or more logs")
    if args.plot:
        figure_path(args.plot, "--plot")
    try:
        logs = [replay.load(p, compared=True) for p in args.logs]
        report = replay.compare(logs)
        if args.plot:
            save(lambda: replay.compare_plot(logs, args.plot), "--plot")
            report["figures"] = [str(args.plot)]
    except LogError as exc:
        return fail(EXIT_CONFIG, str(exc))
    if args.json:
        print(json.dumps(report, allow_nan=False))
    else:
        print(replay.compare_text(report))
        for f in report.get("figures", []):
            print(f"  figure: {f}")
    return EXIT_OK

"""`ehs-bench check`: the dissertation's gain conditions for a run, without running it."""

from __future__ import annotations

import argparse
import json

from ehs_bench.cli.common import EXIT_CONFIG, EXIT_OK, warn
from ehs_bench.cli.planning import load_plan, run_length


def main(args: argparse.Namespace) -> int:
    plan = load_plan(args)
    run_length(args, plan)  # what `run` would refuse, `check` refuses too
    warn(plan.warnings)
    checks = plan.checks()
    ok = all(c.holds or not c.necessary for c in checks)
    if args.json:
        print(
            json.dumps(
                {
                    "controller": plan.controller_cls.name,
                    "rig": plan.rig.config.name,
                    "ok": ok,
                    "warnings": list(plan.warnings),
                    "checks": [
                        {
                            "name": c.name,
                            "holds": c.holds,
                            "necessary": c.necessary,
                            "detail": c.detail,
                        }
                        for c in checks
                    ],
                }
            )
        )
    else:
        print(f"{plan.controller_cls.name} on {plan.rig.config.name} ({args.experiment}):")
        if not checks:
            print("  no gain conditions stated for this controller")
        for c in checks:
            mark = "holds" if c.holds else "FAILS" if c.necessary else "fails (informational)"
            print(f"  {mark:21s} {c.name}: {c.detail}")
    return EXIT_OK if ok else EXIT_CONFIG

"""`ehs-bench controllers`: the controllers a run can name, their equations and gains."""

from __future__ import annotations

import argparse

from ehs_bench.cli.common import EXIT_OK
from ehs_bench.controllers import REGISTRY


def main(_: argparse.Namespace) -> int:

    for name, cls in sorted(REGISTRY.items()):
        gains = ", ".join(
            f"{k}={f.get_default(call_default_factory=True)}"
            for k, f in cls.Gains.model_fields.items()
        )
        print(f"{name:18s} {cls.summary}")
        print(f"{'':18s}   {cls.equations}; needs: {', '.join(cls.needs)}")
        print(f"{'':18s}   gains: {gains}")
    return EXIT_OK

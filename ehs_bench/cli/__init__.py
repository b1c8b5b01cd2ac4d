"""`ehs-bench`: the command line. One module per command (cli/run.py, cli/sweep.py, ...); the
grammar, with the argument groups the commands share, in cli/parser.py; what several commands
use in cli/common.py and cli/planning.py.

`main` imports only the chosen command's module (by name, from `parser.COMMANDS`): `--help`
answers at once, and the log writer process, which re-imports the program's main module under
multiprocessing's spawn, loads no more than this package's light modules.
"""

from __future__ import annotations

import importlib
import os
import traceback

from ehs_bench.cli.common import (
    EXIT_CONFIG,
    EXIT_INTERNAL,
    EXIT_OK,
    EXIT_TRIPPED,
    MAX_ERROR_CHARS,
    fail,
)
from ehs_bench.cli.parser import COMMANDS, build
from ehs_bench.core.errors import ConfigError

__all__ = ["EXIT_CONFIG", "EXIT_INTERNAL", "EXIT_OK", "EXIT_TRIPPED", "MAX_ERROR_CHARS", "main"]
_parser = build  # the tests read the grammar (every option documented in the README)
_fail = fail


def main(argv: list[str] | None = None) -> int:
    try:
        args = build().parse_args(argv)
    except SystemExit as exc:  # usage error (2, one line already printed) or --help (0)
        return exc.code if isinstance(exc.code, int) else EXIT_CONFIG
    try:
        command = importlib.import_module(f"ehs_bench.cli.{COMMANDS[args.command][0]}")
        code: int = command.main(args)
        return code
    except ConfigError as exc:
        return fail(EXIT_CONFIG, str(exc))
    except KeyboardInterrupt:
        return fail(EXIT_TRIPPED, "interrupted")
    except Exception as exc:  # noqa: BLE001 - the last line of defence: one line, exit 1
        if os.environ.get("EHS_BENCH_DEBUG"):
            traceback.print_exc()
        return fail(
            EXIT_INTERNAL,
            f"internal error: {type(exc).__name__}: {exc} "
            "(set EHS_BENCH_DEBUG=1 for the traceback)",
        )

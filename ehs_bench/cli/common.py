"""What several commands share: exit codes, one-line errors and warnings, output paths checked
before anything starts. Standard library only (the entry point imports it)."""

from __future__ import annotations

import contextlib
import os
import signal
import sys
import tempfile
from collections.abc import Callable, Iterable, Iterator
from pathlib import Path
from typing import Any, TypeVar

from ehs_bench.core.errors import ConfigError

EXIT_OK, EXIT_INTERNAL, EXIT_CONFIG, EXIT_TRIPPED = 0, 1, 2, 3
MAX_ERROR_CHARS = 1000  # an error line is cut here
T = TypeVar("T")


def warn(messages: Iterable[object]) -> None:
    """Each warning as one line on stderr (stdout stays the result's, e.g. the JSON)."""
    for message in dict.fromkeys(messages):  # once each, in order
        print(f"ehs-bench: warning: {' '.join(str(message).split())}", file=sys.stderr)


@contextlib.contextmanager
def stopped_by_signals(request_stop: Callable[[str], None]) -> Iterator[None]:
    """Inside: SIGINT and SIGTERM call `request_stop("operator stop (SIGINT)")` (a study's
    runs end `aborted`, what ran is kept) instead of killing the process; the previous
    handlers are restored after."""

    def on_signal(signum: int, _frame: Any) -> None:
        request_stop(f"operator stop ({signal.Signals(signum).name})")

    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)


def workers_text(n: int, dask: bool) -> str:
    """`2 Dask workers`, `1 process`: what a study ran on."""
    if dask:
        return f"{n} Dask worker{'s' if n != 1 else ''}"
    return f"{n} process{'es' if n != 1 else ''}"


def fail(code: int, message: str) -> int:
    one_line = " ".join(str(message).split())  # the contract: one line on stderr
    if len(one_line) > MAX_ERROR_CHARS:  # a value quoted whole would flood the terminal
        one_line = one_line[: MAX_ERROR_CHARS - 3] + "..."
    print(f"ehs-bench: error: {one_line}", file=sys.stderr)
    return code


def check_out_dir(out: Path, where: str) -> None:
    """Try making the output folder and a file in it, before anything starts (and leave
    nothing behind): a folder that cannot be made or written (under /proc, a read-only mount,
    no permission; root passes every os.access check) is one line naming the flag and path."""

    existing = out
    while not existing.exists() and existing.parent != existing:
        existing = existing.parent
    what = f"{where}: {out}" if existing == out else f"{where}: {out}: {existing}"
    if not existing.is_dir():
        raise ConfigError(f"{what} is not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ConfigError(f"{what} is not writable")
    made: list[Path] = []  # the folders this check makes, removed again: nothing is left
    try:
        for folder in reversed([out, *out.parents][: len(out.relative_to(existing).parts)]):
            try:
                folder.mkdir()
            except OSError as exc:
                raise ConfigError(
                    f"{where}: {out}: cannot make the folder: {exc.strerror or exc}"
                    + (f" (in {existing})" if existing != out else "")
                ) from None
            made.append(folder)
        try:
            with tempfile.TemporaryFile(dir=out):
                pass
        except OSError as exc:
            raise ConfigError(
                f"{where}: {out}: cannot write in it: {exc.strerror or exc}"
            ) from None
    finally:
        for folder in reversed(made):
            folder.rmdir()


def figure_path(out: Path, where: str) -> Path:
    """A figure's file: its folder made if need be; refused (one line) if it cannot be."""
    if out.is_dir():
        raise ConfigError(f"{where}: {out} is a folder; expected a file name such as run.png")
    check_out_dir(out.parent, f"{where} {out}")
    out.parent.mkdir(parents=True, exist_ok=True)
    return out


def save(write: Callable[[], T], where: str) -> T:
    try:
        return write()
    except (ValueError, OSError) as exc:  # an unknown image format, a full disk
        raise ConfigError(f"{where}: cannot write the figure: {exc}") from None

"""The bench's version, and the git revision when it runs from a checkout (light: no heavy
imports, so `ehs-bench --version` and the log metadata share it)."""

from __future__ import annotations

import subprocess
from pathlib import Path

from ehs_bench import __version__

_HERE = Path(__file__).resolve().parent


def _git(*args: str) -> subprocess.CompletedProcess[str] | None:
    try:
        return subprocess.run(
            ["git", "-C", str(_HERE), *args],
            capture_output=True,
            text=True,
            timeout=5,
            check=False,
        )
    except (OSError, subprocess.SubprocessError):
        return None


def git_revision() -> str | None:
    """HEAD of the checkout this package runs from (with `-dirty` for uncommitted changes to
    tracked files); None when it is not a checkout's tracked file (an installed wheel, even one
    inside a venv that sits in some repository)."""
    tracked = _git("ls-files", "--error-unmatch", "__init__.py")
    if tracked is None or tracked.returncode != 0:
        return None
    rev = _git("rev-parse", "HEAD")
    if rev is None or rev.returncode != 0:
        return None
    dirty = _git("status", "--porcelain", "--untracked-files=no")
    return rev.stdout.strip() + ("-dirty" if dirty is not None and dirty.stdout.strip() else "")


def version_text() -> str:
    """What `ehs-bench --version` prints."""
    rev = git_revision()
    return f"ehs-bench {__version__}" + (f" (git {rev})" if rev else "")

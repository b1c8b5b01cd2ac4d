"""Real-time hygiene for a realtime run: what the OS grants, tried one by one and reported.

Each option of the rig's `realtime` block is tried before the loop starts (after the log's
writer process is spawned, so it inherits none of them; before the in-process twin's thread
starts, so the simulated rig runs at the loop's priority and on its CPUs). What was granted
or refused (with the errno) goes into the log and the summary; `restore` undoes all of it
when the run ends, so a process that runs several benches (tests, sweeps) is left as it was.
"""

from __future__ import annotations

import ctypes
import errno
import gc
import os
from dataclasses import dataclass, field
from typing import Any

from pydantic import Field, field_validator

from drivers.schema import Strict

_MCL_CURRENT, _MCL_FUTURE = 1, 2


class RealtimeConfig(Strict):
    """Real-time hygiene of the bench PC for realtime runs; what the OS refuses is reported.

    In the rig file, because it belongs to the PC that drives the rig (which core is isolated,
    what the user may lock or raise), like `bus.channel`; the experiment stays portable.
    """

    priority: int | None = Field(
        default=None,
        ge=1,
        le=99,
        description="SCHED_FIFO priority of the loop (and of an in-process simulated rig); "
        "null: the default scheduler",
    )
    cpus: list[int] | None = Field(
        default=None,
        description="CPUs the loop may run on (sched_setaffinity), e.g. [1]: an isolated core; "
        "null: any",
    )
    lock_memory: bool = Field(
        default=False, description="mlockall(MCL_CURRENT | MCL_FUTURE): no page faults mid-run"
    )
    freeze_gc: bool = Field(
        default=True,
        description="gc.freeze() before the run: the objects alive at the start are never "
        "scanned (the cyclic collector is off during the run in any case)",
    )

    @field_validator("cpus")
    @classmethod
    def _cpus(cls, v: list[int] | None) -> list[int] | None:
        if v is not None and (not v or any(c < 0 for c in v)):
            raise ValueError("expected a non-empty list of CPU numbers (0, 1, ...)")
        return v


@dataclass
class Granted:
    """What apply() obtained, and what it needs to undo."""

    report: dict[str, str] = field(default_factory=dict)  # option -> 'granted ...'/'refused ...'
    _policy: tuple[int, int] | None = None
    _affinity: set[int] | None = None
    _locked: bool = False
    _frozen: bool = False

    @property
    def refused(self) -> list[str]:
        return [k for k, v in self.report.items() if v.startswith("refused")]


def _refusal(exc: OSError | int) -> str:
    code = exc if isinstance(exc, int) else (exc.errno or 0)
    return f"refused: {errno.errorcode.get(code, code)} ({os.strerror(code)})"


def apply(cfg: RealtimeConfig) -> Granted:
    """Try each configured option in turn; never raises for what the OS refuses."""
    g = Granted()
    if cfg.cpus is not None:
        try:
            affinity = os.sched_getaffinity(0)
            os.sched_setaffinity(0, set(cfg.cpus))
            g._affinity = affinity
            g.report["cpus"] = f"granted: {sorted(os.sched_getaffinity(0))}"
        except (OSError, AttributeError) as exc:
            g.report["cpus"] = (
                _refusal(exc) if isinstance(exc, OSError) else "refused: not on this OS"
            )
    if cfg.priority is not None:
        try:
            policy = (os.sched_getscheduler(0), os.sched_getparam(0).sched_priority)
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(cfg.priority))
            g._policy = policy
            g.report["priority"] = f"granted: SCHED_FIFO {cfg.priority}"
        except (OSError, AttributeError) as exc:
            g.report["priority"] = (
                _refusal(exc) if isinstance(exc, OSError) else "refused: not on this OS"
            )
    if cfg.lock_memory:
        try:
            libc = ctypes.CDLL(None, use_errno=True)
            if libc.mlockall(_MCL_CURRENT | _MCL_FUTURE) == 0:
                g._locked = True
                g.report["lock_memory"] = "granted: mlockall(MCL_CURRENT | MCL_FUTURE)"
            else:
                g.report["lock_memory"] = _refusal(ctypes.get_errno())
        except (OSError, AttributeError):
            g.report["lock_memory"] = "refused: no mlockall in this C library"
    if cfg.freeze_gc:
        gc.collect()
        gc.freeze()
        g._frozen = True
        g.report["freeze_gc"] = f"granted: {gc.get_freeze_count()} objects frozen"
    return g


def restore(g: Granted | None) -> None:
    """Undo what apply() obtained (best effort: a refusal here changes nothing of the run)."""
    if g is None:
        return
    if g._policy is not None:
        try:
            os.sched_setscheduler(0, g._policy[0], os.sched_param(g._policy[1]))
        except OSError:
            pass
    if g._affinity is not None:
        try:
            os.sched_setaffinity(0, g._affinity)
        except OSError:
            pass
    if g._locked:
        try:
            ctypes.CDLL(None, use_errno=True).munlockall()
        except (OSError, AttributeError):
            pass
    if g._frozen:
        gc.unfreeze()


def describe(g: Granted) -> str:
    """One line for the log's event and the human summary."""
    if not g.report:
        return "realtime hygiene: none configured"
    return "realtime hygiene: " + "; ".join(f"{k} {v}" for k, v in g.report.items())


def as_dict(g: Granted) -> dict[str, Any]:
    return dict(g.report)

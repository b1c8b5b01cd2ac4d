"""The run's progress bar: shown only when the run is expected to take a while.

How long a lockstep run takes depends on the machine, the controller and the log (about 0.07
to 0.3 s of wall time per simulated second here), so the bar is decided from measured progress:
after PROBE_S of wall time the rate so far is extrapolated to the whole run. A realtime run
takes its duration.
"""

from __future__ import annotations

import time
from typing import Any

SHOW_ABOVE_S = 2.0  # show the bar when the whole run is expected to take longer than this
PROBE_S = 0.5  # lockstep: wall time measured before deciding


def show_bar(
    realtime: bool, duration_s: float, elapsed_s: float, done: int, total: int
) -> bool | None:
    """Whether to show the bar: True, False, or None (not known yet: ask again later).

    realtime: from the duration alone. Lockstep: once PROBE_S of wall time has passed, the
    expected wall time of the whole run (elapsed x total / done) against SHOW_ABOVE_S.
    """
    if realtime:
        return duration_s > SHOW_ABOVE_S
    if done >= total:
        return False
    if elapsed_s < PROBE_S or done <= 0:
        return None
    return elapsed_s * total / done > SHOW_ABOVE_S


class ProgressBar:
    """The runner's progress callback: decides, then draws a rich bar on stderr if it should."""

    def __init__(self, label: str, realtime: bool, duration_s: float, total: int) -> None:
        self.label, self.realtime, self.duration_s, self.total = label, realtime, duration_s, total
        self.t0 = time.perf_counter()
        self.decided: bool | None = None
        self._bar: Any = None
        self._task: Any = None
        if realtime:
            self._decide(0)

    def _decide(self, done: int) -> None:
        elapsed = time.perf_counter() - self.t0
        self.decided = show_bar(self.realtime, self.duration_s, elapsed, done, self.total)
        if self.decided:
            from rich.progress import Progress

            self._bar = Progress(transient=True)
            self._task = self._bar.add_task(self.label, total=self.total, completed=done)
            self._bar.start()

    def __call__(self, done: int, total: int) -> None:
        if self.decided is None:
            self._decide(done)
        if self._bar is not None:
            self._bar.update(self._task, completed=done)

    def stop(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None

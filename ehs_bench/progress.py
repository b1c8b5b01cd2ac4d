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


def clock_text(seconds: float) -> str:
    """1:05:07, 2:53, 0:04: an ETA or an elapsed time."""
    s = max(0, round(seconds))
    h, rest = divmod(s, 3600)
    return f"{h}:{rest // 60:02d}:{rest % 60:02d}" if h else f"{rest // 60}:{rest % 60:02d}"


class StudyProgress:
    """A study's progress on stderr: points done of all (and how many failed or tripped), the
    rate of this session's runs and the ETA. On a terminal one line redrawn in place; else a
    line every `every_s` and at the end (a CI log stays short). `line` texts (a point's own
    report: every point of a sweep, a failed one of a Monte Carlo study) are printed as they
    come, with the progress after them."""

    def __init__(
        self,
        label: str,
        total: int,
        resumed: int = 0,
        stream: Any = None,
        every_s: float = 5.0,
        tty: bool | None = None,
    ) -> None:
        import sys

        self.label, self.total, self.resumed = label, total, resumed
        self.stream = sys.stderr if stream is None else stream
        self.tty = self.stream.isatty() if tty is None else tty
        self.every_s = every_s
        self.t0 = time.perf_counter()
        self._last = self.t0
        self.done = resumed
        self.counts: dict[str, int] = {}
        self._drawn = False

    def text(self) -> str:
        """`412/1000 points (3 failed, 12 tripped), 3.4 points/s, ETA 2:53`."""
        elapsed = time.perf_counter() - self.t0
        ran = self.done - self.resumed
        rate = ran / elapsed if elapsed > 0 and ran else 0.0
        bad = [
            f"{n} {word}"
            for key, word in (("error", "failed"), ("tripped", "tripped"), ("aborted", "aborted"))
            if (n := self.counts.get(key, 0))
        ]
        out = f"{self.done}/{self.total} points" + (f" ({', '.join(bad)})" if bad else "")
        if rate > 0:
            out += f", {rate:.2f} points/s, ETA {clock_text((self.total - self.done) / rate)}"
        return f"{self.label}: {out}, {clock_text(elapsed)} elapsed"

    def point(self, status: str, line: str | None = None) -> None:
        """One more point finished with `status`; `line`: its own report, printed."""
        self.done += 1
        self.counts[status] = self.counts.get(status, 0) + 1
        now = time.perf_counter()
        if line is not None:
            self._clear()
            print(line, file=self.stream)
        if self.tty:
            self.stream.write("\r" + self.text() + "\x1b[K")
            self.stream.flush()
            self._drawn = True
        elif line is not None or now - self._last >= self.every_s or self.done == self.total:
            print(self.text(), file=self.stream)
            self._last = now

    def _clear(self) -> None:
        if self._drawn:
            self.stream.write("\r\x1b[K")
            self._drawn = False

    def close(self) -> None:
        """The last line kept (on a terminal, ended)."""
        if self._drawn:
            self.stream.write("\n")
            self._drawn = False
        self.stream.flush()

"""The progress bar is shown when the run is expected to take more than ~2 s of wall time:
decided from measured progress in lockstep, from the duration in realtime."""

from __future__ import annotations

from ehs_bench import progress as pg
from ehs_bench.progress import PROBE_S, SHOW_ABOVE_S, ProgressBar, show_bar


def test_realtime_decides_from_the_duration_at_once():
    assert show_bar(True, 5.0, 0.0, 0, 5000) is True
    assert show_bar(True, 1.5, 0.0, 0, 1500) is False


def test_lockstep_waits_for_a_measurement_then_extrapolates():
    assert show_bar(False, 60.0, 0.1, 500, 60_000) is None  # too early to tell
    # the case: 0.2 s of wall per simulated second, a 60 s run takes ~12 s of wall
    # (the old rule, 0.05 s per simulated second, put it at 3 s and showed nothing)
    assert show_bar(False, 60.0, 0.5, 2_500, 60_000) is True
    # 5 s at the same speed: ~1 s of wall, no bar
    assert show_bar(False, 5.0, 0.5, 2_500, 5_000) is False
    # about SHOW_ABOVE_S either side
    assert show_bar(False, 10.0, PROBE_S, 2_000, 10_000) is True  # 2.5 s expected
    assert show_bar(False, 10.0, PROBE_S, 3_000, 10_000) is False  # 1.67 s expected
    assert show_bar(False, 1.0, 0.9, 1_000, 1_000) is False  # already done
    assert SHOW_ABOVE_S == 2.0


def test_bar_starts_only_once_the_run_proves_long(monkeypatch):
    now = [100.0]
    monkeypatch.setattr(pg.time, "perf_counter", lambda: now[0])
    started: list[int] = []

    class FakeProgress:
        def __init__(self, **_):
            pass

        def add_task(self, _label, total, completed):
            started.append(completed)
            return 0

        def start(self):
            pass

        def update(self, _task, completed):
            started.append(completed)

        def stop(self):
            started.append(-1)

    import rich.progress

    monkeypatch.setattr(rich.progress, "Progress", FakeProgress)
    bar = ProgressBar("q", False, 60.0, 60_000)
    now[0] += 0.2
    bar(250, 60_000)
    assert bar.decided is None and started == []
    now[0] += 0.4  # 0.6 s for 2500 cycles: 14.4 s expected
    bar(2_500, 60_000)
    assert bar.decided is True and started == [2_500, 2_500]
    bar.stop()
    assert started[-1] == -1
    quick = ProgressBar("q", False, 5.0, 5_000)
    now[0] += 0.6
    quick(4_000, 5_000)
    assert quick.decided is False
    quick(4_250, 5_000)
    assert started == [2_500, 2_500, -1]


class _Stream:
    def __init__(self, tty: bool) -> None:
        self.text, self.tty = "", tty

    def write(self, s: str) -> int:
        self.text += s
        return len(s)

    def flush(self) -> None:
        pass

    def isatty(self) -> bool:
        return self.tty


def test_a_study_shows_done_failed_rate_and_eta(monkeypatch):
    now = [50.0]
    monkeypatch.setattr(pg.time, "perf_counter", lambda: now[0])
    out = _Stream(tty=False)
    p = pg.StudyProgress("montecarlo", 100, resumed=20, stream=out, every_s=5.0)
    for status in ("completed", "error", "tripped", "completed"):
        now[0] += 1.0
        p.point(status)
    # 4 points run in 4 s: 1/s, 76 left: 1:16; the resumed 20 count as done, not as rate
    assert out.text == ""  # not yet 5 s: nothing printed off a terminal
    now[0] += 1.0
    p.point("completed")
    assert out.text == (
        "montecarlo: 25/100 points (1 failed, 1 tripped), 1.00 points/s, ETA 1:15, 0:05 elapsed\n"
    )
    p.point("error", "  #7: error: boom")  # a point's own line: printed with the progress
    assert out.text.endswith(
        "  #7: error: boom\nmontecarlo: 26/100 points (2 failed, 1 tripped)"
        ", 1.20 points/s, ETA 1:02, 0:05 elapsed\n"
    )


def test_on_a_terminal_the_line_is_redrawn_in_place(monkeypatch):
    now = [0.0]
    monkeypatch.setattr(pg.time, "perf_counter", lambda: now[0])
    out = _Stream(tty=True)
    p = pg.StudyProgress("sweep", 2, stream=out)
    now[0] = 1.0
    p.point("completed")
    p.point("completed", "  [2/2] #1 kp=2: completed")
    p.close()
    assert out.text == (
        "\rsweep: 1/2 points, 1.00 points/s, ETA 0:01, 0:01 elapsed\x1b[K"
        "\r\x1b[K  [2/2] #1 kp=2: completed\n"
        "\rsweep: 2/2 points, 2.00 points/s, ETA 0:00, 0:01 elapsed\x1b[K\n"
    )
    assert pg.clock_text(3725) == "1:02:05"

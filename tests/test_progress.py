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

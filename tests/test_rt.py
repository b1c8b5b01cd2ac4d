"""The rig's `realtime` hygiene: typed config, each option tried and reported (granted or
refused with its errno), and undone after the run."""

from __future__ import annotations

import errno
import gc
import os

import pytest

from ehs_bench import rt
from ehs_bench.config import load_rig
from ehs_bench.core.loading import ConfigError
from ehs_bench.rt import RealtimeConfig


def test_bad_realtime_keys_name_file_and_key(write_rig):
    with pytest.raises(ConfigError, match=r"rig\.yaml.*realtime\.priority"):
        load_rig(write_rig({"realtime": {"priority": 200}}))
    with pytest.raises(ConfigError, match=r"realtime\.cpus"):
        load_rig(write_rig({"realtime": {"cpus": []}}))
    with pytest.raises(ConfigError, match=r"realtime.*nice"):
        load_rig(write_rig({"realtime": {"nice": 1}}))


def test_refusals_are_reported_with_errno_and_nothing_is_left_changed(monkeypatch):
    def refuse(*_a):
        raise PermissionError(errno.EPERM, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    monkeypatch.setattr(os, "sched_setaffinity", refuse)
    affinity = os.sched_getaffinity(0)
    g = rt.apply(RealtimeConfig(priority=10, cpus=[0], freeze_gc=False))
    assert g.report["priority"].startswith("refused: EPERM")
    assert g.report["cpus"].startswith("refused: EPERM")
    assert g.refused == ["cpus", "priority"]
    rt.restore(g)
    assert os.sched_getaffinity(0) == affinity


def test_granted_options_are_undone(monkeypatch):
    calls: list[tuple] = []
    monkeypatch.setattr(os, "sched_setscheduler", lambda *a: calls.append(("sched", a[1])))
    cpus = sorted(os.sched_getaffinity(0))
    g = rt.apply(RealtimeConfig(priority=10, cpus=cpus[:1], freeze_gc=True))
    assert g.report["priority"] == "granted: SCHED_FIFO 10"
    assert g.report["cpus"] == f"granted: {cpus[:1]}"
    assert gc.get_freeze_count() > 0
    assert "freeze_gc" in rt.describe(g)
    rt.restore(g)
    assert os.sched_getaffinity(0) == set(cpus)
    assert gc.get_freeze_count() == 0
    assert calls[0] == ("sched", os.SCHED_FIFO) and calls[-1][1] == os.sched_getscheduler(0)

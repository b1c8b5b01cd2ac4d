"""Shared fixtures: the preset rigs, rig YAML variants written to a temp folder, a running
Dask cluster."""

from __future__ import annotations

import itertools
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import yaml

from ehs_bench.core.loading import read_yaml

from .daskutil import running_cluster

ROOT = Path(__file__).resolve().parent.parent
CONFIGS = ROOT / "configs"
RIG_A = CONFIGS / "rigs" / "sim_rig_a.yaml"
RIG_B = CONFIGS / "rigs" / "sim_rig_b.yaml"
QUICKSTART = CONFIGS / "experiments" / "quickstart.yaml"
_channels = itertools.count()
# realtime tests on a small, noisy machine: a starved twin thread may miss a few cycles'
# answers; these tests check the realtime path, not the stale-frame trip (tests/test_safety.py)
LENIENT_STALE = {
    "safety": {
        "stale": {"cycles": 1000, "action": "warn"},
        "overruns": {"cycles": 1000, "action": "warn"},
        "velocity_max_mps": None,  # a stall between two samples is not a speed
        "preflight_timeout_s": 20.0,  # a loaded machine may take a while to answer at first
    }
}


def deep_update(base: dict[str, Any], changes: dict[str, Any]) -> dict[str, Any]:
    out = dict(base)
    for k, v in changes.items():
        out[k] = (
            deep_update(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
        )
    return out


@pytest.fixture
def write_rig(tmp_path: Path):
    """Write a variant of a preset rig; each gets its own bus channel so tests never share one."""

    def write(changes: dict[str, Any] | None = None, base: Path = RIG_A, name: str = "rig") -> Path:
        data = read_yaml(base)
        data = deep_update(data, changes or {})
        data.setdefault("bus", {})["channel"] = f"test-{next(_channels)}"
        path = tmp_path / f"{name}.yaml"
        path.write_text(yaml.safe_dump(data))
        return path

    return write


@pytest.fixture
def write_experiment(tmp_path: Path):
    """Write a variant of the quickstart experiment pointing at `rig`."""

    def write(rig: Path = RIG_A, changes: dict[str, Any] | None = None, name: str = "exp") -> Path:
        data = read_yaml(QUICKSTART)
        data["rig"] = str(rig)
        data["log"] = {"dir": str(tmp_path / "logs")}
        data = deep_update(data, changes or {})
        path = tmp_path / f"{name}.yaml"
        path.write_text(yaml.safe_dump(data))
        return path

    return write


@pytest.fixture(scope="module")
def cluster(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A `dask scheduler` and two `dask worker` processes on 127.0.0.1: its address."""
    pytest.importorskip("distributed")
    with running_cluster(tmp_path_factory.mktemp("dask-logs")) as address:
        yield address


def pytest_collection_modifyitems(config: pytest.Config, items: list[pytest.Item]) -> None:
    """xdist groups (`--dist loadgroup`): the wall-clock tests share one worker, so they never
    run two at a time; a module that names its group (`pytestmark = xdist_group("dask")`: one
    cluster at a time) shares that group's worker; every other test runs with its module, whose
    module-scoped fixtures (a run's log, a reference solution) are then built once, not once
    per worker."""
    for item in items:
        realtime = item.get_closest_marker("realtime") is not None
        named = item.get_closest_marker("xdist_group")
        module = item.nodeid.split("::")[0]
        group = "realtime" if realtime else named.args[0] if named else module
        item.add_marker(pytest.mark.xdist_group(group))

"""The cycle record: its layout and its values come from one list of (field, source)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest

from ehs_bench.controllers import Command, Measurement
from ehs_bench.cycle_record import CycleRecord, CycleState
from ehs_bench.references import RefSample


def test_values_follow_the_layout_field_by_field():
    rec = CycleRecord(["lvdt", "pressure_a"], ("e1", "z"), ("x1", "x2"))
    sensors = {
        "lvdt": SimpleNamespace(fresh=True, status=0),
        "pressure_a": SimpleNamespace(fresh=False, status=0x02),
    }
    valve = SimpleNamespace(fresh=True, status_word=0x407)
    values = rec.compile(sensors, valve)
    cy = CycleState(
        t=0.5,
        n=500,
        r=RefSample(1.0, 2.0, 3.0, 4.0),
        m=Measurement(*range(10, 17)),
        cmd=Command(1.5, (7, 8)),
        u_req=1.5,
        sat=False,
        u_app=1.25,
        x_true=(0.1, 0.2),
    )
    got = dict(zip(rec.layout.names(), values(cy), strict=True))
    assert got == {
        "t": 0.5,
        "cycle": 500,
        "reference.x": 1.0,
        "reference.v": 2.0,
        "reference.a": 3.0,
        "reference.j": 4.0,
        **{f"measurement.{f}": v for f, v in zip(Measurement.FIELDS, range(10, 17), strict=True)},
        "stale.lvdt": False,
        "stale.pressure_a": True,
        "stale.valve": False,
        "status.lvdt": 0,
        "status.pressure_a": 2,
        "status.valve": 0x407,
        "current.requested_ma": 1.5,
        "current.applied_ma": 1.25,
        "current.saturated": False,
        "controller.e1": 7.0,
        "controller.z": 8.0,
        "plant.x1": 0.1,
        "plant.x2": 0.2,
    }
    assert isinstance(got["controller.e1"], float)


def test_every_group_is_in_the_layout_even_empty_and_plant_only_with_truth():
    groups = [g for g, _ in CycleRecord(["lvdt"], (), None).layout.groups]
    assert groups == ["reference", "measurement", "stale", "status", "current", "controller"]
    groups = [g for g, _ in CycleRecord(["lvdt"], (), ("x1",)).layout.groups]
    assert groups[-1] == "plant"


def test_a_sensor_name_must_be_an_identifier():
    with pytest.raises(ValueError, match="identifier"):
        CycleRecord(["lvdt; import os"], (), None)

"""The fault matrix: every fault kind on the simulated rig, in lockstep, against the supervisor.

For each: the fault is detected by the limit that should catch it, within that rule's own
bound (its threshold of consecutive cycles, plus the cycles the fault needs to show); the
applied current is at the safe value in the cycle the rule fires (the supervisor acts in the
detecting cycle; the bound allows one more); the valve ends DISABLED; the run exits 3 (tripped)
or completes for warn-tier faults; the log is finalised and holds both the injected fault and
the reaction.
"""

from __future__ import annotations

import json

import pytest

from ehs_bench import cli

from .logutil import decoded, summary_and_metadata

FAULT_AT = 0.5  # s: cycle 500 at 1 kHz

# kind: (--inject text, limit expected, action, exit, bound in cycles from fault to detection,
#        the detection rule in words)
MATRIX = {
    "sensor_dropout": (
        "lvdt_dropout@0.5",
        "stale:lvdt",
        "stop",
        3,
        3,
        "no LVDT frame for 3 cycles",
    ),
    "frozen_sensor": (
        "lvdt_frozen@0.5",
        "frozen:lvdt",
        "stop",
        3,
        11,
        "LVDT counter unchanged 10 cycles",
    ),
    "spike": ("lvdt_spike@0.5:amplitude=0.005", "jump", "warn", 0, 1, "LVDT step > 2 m/s x period"),
    "noise_burst": (
        "lvdt_noise_burst@0.5:std=0.003,duration_s=0.2",
        "velocity",
        "stop",
        3,
        20,
        "|velocity| > 0.6 m/s for 3 cycles",
    ),
    "broken_wire": (
        "lvdt_broken_wire@0.5",
        "broken_wire:lvdt",
        "stop",
        3,
        1,
        "LVDT at its ADC rail, flagged",
    ),
    "frame_loss": (
        "frame_loss@0.5:p=1.0,sensor=lvdt",
        "stale:lvdt",
        "stop",
        3,
        3,
        "no LVDT frame for 3 cycles",
    ),
    "frame_delay": (
        "frame_delay@0.5:cycles=5,sensor=lvdt",
        "stale:lvdt",
        "stop",
        3,
        3,
        "a delay >= 3 cycles: 3 cycles without a fresh frame",
    ),
    "corrupted_frame": (
        "corrupted_frame@0.5:sensor=lvdt,mode=length",
        "stale:lvdt",
        "stop",
        3,
        3,
        "malformed frames: no valid one for 3 cycles",
    ),
    "valve_fault": (
        "valve_fault@0.5",
        "valve_fault",
        "stop",
        3,
        2,
        "status word fault bit or EMCY",
    ),
    "stuck_spool": (
        "stuck_spool@0.35",
        "tracking_error",
        "warn",
        0,
        650,  # seen only through its effect: the piston drifts until the error passes 10 mm
        "|x1 - xd| > 10 mm for 5 cycles",
    ),
    "supply_loss": (
        "supply_loss@0.5:fraction=0.3,ramp_s=0.01",
        "supply",
        "stop",
        3,
        20,
        "supply pressure < 15 MPa for 5 cycles",
    ),
    "bus_silence": (
        "bus_silence@0.5",
        "stale:lvdt",
        "stop",
        3,
        3,
        "no frame from anyone for 3 cycles",
    ),
    "load_step": (
        "load_step@0.5:force_N=15000",
        "force",
        "stop",
        3,
        3,
        "|load cell| > 12 kN for 2 cycles",
    ),
    "end_stop_contact": (
        "end_stop_contact@0.5:position_m=-0.002",
        "tracking_error",
        "warn",
        0,
        300,
        "|x1 - xd| > 10 mm for 5 cycles",
    ),
}


def test_the_matrix_covers_every_fault_kind():
    from sim_target.faults import FAULT_KINDS

    assert set(MATRIX) == set(FAULT_KINDS)


@pytest.mark.parametrize("kind", sorted(MATRIX))
def test_fault_is_caught(kind, tmp_path, capsys, write_experiment):
    inject, limit, action, exit_code, bound, rule = MATRIX[kind]
    exp = write_experiment(changes={"duration_s": 1.0})
    code = cli.main(["run", str(exp), "--inject", inject, "--json", "--out", str(tmp_path)])
    out = capsys.readouterr()
    assert code == exit_code, out.err
    s = json.loads(out.out)
    fault_cycle = round(float(inject.split("@")[1].split(":")[0]) * 1000)
    events = decoded(s["log"], "/bench/events")
    faults = [e for e in events if e["kind"] == "fault"]
    assert faults and faults[0]["kind"] == "fault" and faults[0]["cycle"] == fault_cycle
    reactions = [e for e in events if e["kind"] in ("trip", "warning")]
    first = next(e for e in reactions if e["data"]["limit"] == limit)
    detected = first["data"]["cycle"]
    assert fault_cycle <= detected <= fault_cycle + bound, (detected, fault_cycle)
    assert first["data"]["action"] == action
    cycles = decoded(s["log"], "/bench/cycle")
    setpoints = [f for f in decoded(s["log"], "/can/frames") if f["id"] == 0x201]
    if action == "stop":
        assert s["status"] == "tripped" and s["trips"][0]["limit"] == limit
        # the detecting cycle's own setpoint is the safe one: DISABLED at 0 mA
        assert cycles[detected]["current"]["applied_ma"] == 0.0
        assert setpoints[detected + 1]["data"] == "01000000"  # [0] is the pre-flight HOLD
        assert len(cycles) == detected + 1  # the run ended with the detecting cycle
    else:
        assert s["status"] == "completed" and not s["trips"] and len(cycles) == 1000
    assert setpoints[-1]["data"] == "01000000"  # the valve ends DISABLED, however it ended
    mcap_summary, meta = summary_and_metadata(s["log"])  # finalised: summary and metadata
    assert mcap_summary is not None and json.loads(meta["summary"]["json"])["status"] == s["status"]

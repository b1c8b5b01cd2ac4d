"""Issue 15's acceptance: the bench over EtherCAT, end to end through the CLI, in a private
network namespace (tests/ethercat_bench_netns.py): pysoem on one end of a veth pair, the
simulated segment on the other.

The quickstart runs in realtime at 1 kHz for 2 s over EtherCAT: every exchange whose inputs
the devices took had the expected working counter, the lost frames are counted (and logged),
and the tracking figures are within 10 % of the same experiment over CAN in lockstep. A slave
that stops answering trips the run within 3 cycles with the valve DISABLED at 0 mA. Skips,
saying why, only where pysoem is missing or the OS refuses the namespace or raw sockets.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from drivers.protocol import ValveState
from tests.ethercat_helpers import in_netns

SCRIPT = Path(__file__).resolve().parent / "ethercat_bench_netns.py"
pytestmark = pytest.mark.realtime  # the wall-clock tests' worker: one at a time


@pytest.fixture(scope="module")
def figures(tmp_path_factory: pytest.TempPathFactory) -> dict:
    return in_netns(str(tmp_path_factory.mktemp("ecat")), script=SCRIPT, timeout=400)


def test_quickstart_over_ethercat_in_realtime_matches_can_in_lockstep(
    figures: dict, capsys: pytest.CaptureFixture
) -> None:
    rt, can = figures["ethercat_realtime"], figures["can_lockstep"]
    with capsys.disabled():
        t, c = rt["timing"]["compute_us"], figures["can_realtime"]["timing"]["compute_us"]
        print(
            f"\nethercat bench RAN: {rt['n_cycles']} cycles, {rt['ethercat']}; rms error "
            f"{rt['metrics']['rms_error_m'] * 1e3:.4f} mm (CAN lockstep "
            f"{can['metrics']['rms_error_m'] * 1e3:.4f} mm); cycle p50/p99 {t['p50']:.0f}/"
            f"{t['p99']:.0f} us (CAN realtime {c['p50']:.0f}/{c['p99']:.0f} us); "
            f"{figures['priority']}"
        )
    assert rt["status"] == "completed" and can["status"] == "completed"
    assert rt["n_cycles"] >= 1800  # 2000 slots; a stalled VM skips some (counted)
    # the scan found the ESI identities (a mismatch refuses the run) at the rig file's places
    assert [(s["position"], s["name"], s["device"]) for s in rt["slaves"]] == [
        (1, "EHS-SIM-SENSOR", "lvdt"),
        (2, "EHS-SIM-SENSOR", "pressure_a"),
        (3, "EHS-SIM-SENSOR", "pressure_b"),
        (4, "EHS-SIM-SENSOR", "pressure_supply"),
        (5, "EHS-SIM-SENSOR", "load_cell"),
        (6, "EHS-SIM-VALVE", "valve"),
    ]
    ec = rt["ethercat"]
    # every exchange is logged; the inputs taken came only with the expected working counter
    assert rt["logged"] == ec["exchanges"]
    assert rt["with_inputs_and_wrong_wkc"] == 0
    # the cycles' lost frames, and at most the two exchanges outside the cycles (arming, the
    # final DISABLED), which are logged but are no cycle's
    assert ec["lost_frames"] <= rt["lost_logged"] <= ec["lost_frames"] + 2
    assert rt["good"] + rt["lost_logged"] + ec["wkc_errors"] == rt["logged"]
    assert rt["fresh_cycles"] <= rt["good"]
    for key in ("rms_error_m", "max_abs_error_m", "mean_abs_error_m"):
        assert rt["metrics"][key] == pytest.approx(can["metrics"][key], rel=0.10), key


def test_quickstart_over_ethercat_in_lockstep_is_the_can_run_one_period_later(
    figures: dict,
) -> None:
    """Lockstep over EtherCAT steps the plant per frame: deterministic, and the figures are
    the CAN run's but for the set-point reaching the valve one period later."""
    lock, can = figures["ethercat_lockstep"], figures["can_lockstep"]
    assert lock["status"] == "completed"
    assert lock["metrics"] != can["metrics"]  # the period of delay shows
    for key in ("rms_error_m", "max_abs_error_m"):
        assert lock["metrics"][key] == pytest.approx(can["metrics"][key], rel=0.05), key


def test_a_slave_that_stops_answering_trips_within_3_cycles_valve_at_zero(
    figures: dict,
) -> None:
    m = figures["mute"]
    assert m["status"] == "tripped", m
    assert m["trip"] is not None and m["trip"]["data"]["action"] == "stop"
    assert "lvdt" in m["trip"]["message"]
    assert 0 <= m["trip_cycle"] - m["first_silent_cycle"] <= 2  # the 1st, 2nd or 3rd cycle
    assert m["trip_cycle"] == m["n_cycles"] - 1  # the run ended with it
    assert m["last_applied_ma"] == 0.0
    assert m["valve_state"] == ValveState.DISABLED and m["valve_current_ma"] == 0.0


def test_the_bring_up_and_sdo_reach_the_devices_over_coe(figures: dict) -> None:
    """The run's bring-up read every device's identity by SDO over its slave's mailbox, and
    `ehs-bench sdo` reads an object, a string, and an abort, as over CAN."""
    reads = figures["bring_up_sdo"]
    for device, node in (("lvdt", 2), ("valve", 1), ("load_cell", 6)):
        assert any(m.startswith(f"sdo read {device} (node {node}) 0x1018:1 =") for m in reads)
    (rc1, name, _), (rc2, product, _), (rc3, _, abort) = figures["sdo"]
    assert rc1 == 0 and name == "node 2 0x1008 Manufacturer device name (VISIBLE_STRING) = " + (
        "'ehs-bench ADC sensor'"
    )
    assert rc2 == 0 and product.startswith("node 1 0x1018:2 ")
    assert rc3 == 1 and abort == "node 2 0x5555: SDO abort 0x06020000 (Object does not exist)"


def test_devices_lists_the_slaves_with_their_sii_and_coe_identities(figures: dict) -> None:
    d = figures["devices"]
    assert d["rc"] == 0 and d["ok"] and d["missing"] == []
    assert [(e["position"], e["name"], e["device"], e["state"]) for e in d["slaves"]] == [
        (i + 1, "EHS-SIM-SENSOR", name, "PRE-OP")
        for i, name in enumerate(
            ["lvdt", "pressure_a", "pressure_b", "pressure_supply", "load_cell"]
        )
    ] + [(6, "EHS-SIM-VALVE", "valve", "PRE-OP")]
    # the SII as the ESI says (configs/devices/ehs_sim_valve.xml), the CoE 0x1018 as the EDS
    valve = d["slaves"][5]
    assert (valve["vendor_id"], valve["product_code"]) == (0x00EB5000, 0x408)
    assert valve["coe"]["vendor_id"] == 0x00EB5BEC

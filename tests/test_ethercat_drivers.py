"""The EtherCAT link's checks without a segment: the rig file's slaves against its devices
(map_slaves), the bring-up's refusals, the cycle's working-counter accounting and the
supervisor's `ethercat_state` rule, on a pysoem-shaped master (tests/ethercat_helpers.py)."""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import pytest

from drivers.config import BusConfig, SlaveConfig
from drivers.ethercat import EthercatRigDrivers, map_slaves
from drivers.mapping import DescriptionError
from drivers.protocol import CW_HOLD, NmtCommand
from ehs_bench.config import load_rig
from ehs_bench.safety import SafetyConfig
from ehs_bench.safety.rules import EthercatState

from .ethercat_helpers import FakeMaster

ROOT = Path(__file__).resolve().parents[1]
RIG = ROOT / "configs/rigs/ethercat_rig_a.yaml"


@pytest.fixture(scope="module")
def rig() -> Any:
    return load_rig(RIG)


def _drivers(rig: Any, wkcs: list[int]) -> tuple[EthercatRigDrivers, FakeMaster]:
    maps = map_slaves(rig.config.bus.slaves, rig.config.devices)
    master = FakeMaster(maps, wkcs, rig.config.devices)
    return EthercatRigDrivers(master, rig.config.devices, maps, "veth0"), master


def _slaves(rig: Any, **change: Any) -> list[SlaveConfig]:
    out = [s.model_copy() for s in rig.config.bus.slaves]
    for i, s in enumerate(out):
        if i in change.get("at", {}):
            out[i] = s.model_copy(update=change["at"][i])
    return out


def test_the_rig_file_s_slaves_carry_every_device_with_its_own_objects(rig: Any) -> None:
    maps = map_slaves(rig.config.bus.slaves, rig.config.devices)
    assert [m.device for m in maps] == [
        "lvdt",
        "pressure_a",
        "pressure_b",
        "pressure_supply",
        "load_cell",
        "valve",
    ]
    # the transducer: INT32 counts, status, counter (ehs_sensor.eds) = 6 input bytes; the
    # amplifier: control word + set-point out (4), status word + actual + counter in (5)
    assert [(m.input_size, m.output_size) for m in maps] == [(6, 0)] * 5 + [(5, 4)]
    assert maps[0].esi.identity() == (0x00EB5000, 0xB01, 0x00010000)


@pytest.mark.parametrize(
    "at, message",
    [
        (
            {5: {"esi": "ehs_sim_sensor.xml"}},
            "bus.slaves[5]: the TxPDOs (inputs) of EHS-SIM-SENSOR",
        ),
        ({0: {"esi": "ehs_sim_valve.xml"}}, "bus.slaves[0]: the TxPDOs (inputs) of EHS-SIM-VALVE"),
        ({1: {"device": "lvdt"}}, "bus.slaves[1].device: lvdt is carried by bus.slaves[0] too"),
        ({2: {"device": "servo"}}, "bus.slaves[2].device: 'servo' is not a device of this rig"),
        ({3: {"esi": "nowhere.xml"}}, "bus.slaves[3].esi: nowhere.xml: no such device description"),
    ],
)
def test_a_slave_list_that_does_not_fit_the_devices_is_refused(
    rig: Any, at: dict[int, dict[str, str]], message: str
) -> None:
    with pytest.raises(DescriptionError, match=re.escape(message)):
        map_slaves(_slaves(rig, at=at), rig.config.devices)


def test_a_device_no_slave_carries_is_refused(rig: Any) -> None:
    with pytest.raises(DescriptionError, match="no slave carries load_cell"):
        map_slaves(rig.config.bus.slaves[:4] + rig.config.bus.slaves[5:], rig.config.devices)


def test_the_bus_block_of_ethercat_and_of_can_are_told_apart() -> None:
    with pytest.raises(ValueError, match="ifname: an ethercat bus needs the network interface"):
        BusConfig(interface="ethercat", slaves=[{"device": "valve", "esi": "x.xml"}])
    with pytest.raises(ValueError, match="slaves: an ethercat bus lists its slaves"):
        BusConfig(interface="ethercat", ifname="eth1")
    with pytest.raises(ValueError, match="ifname: only for interface: ethercat"):
        BusConfig(interface="virtual", ifname="eth1")


def test_bring_up_refuses_an_empty_segment_and_a_count_that_differs(rig: Any) -> None:
    drv, master = _drivers(rig, [])
    master.config_init = lambda: -1  # type: ignore[method-assign]
    assert "no slave answered on veth0" in drv.bring_up()
    drv, master = _drivers(rig, [])
    master.slaves = master.slaves[:5]
    assert "5 slaves on veth0" in drv.bring_up() and "lists 6" in drv.bring_up()


def test_bring_up_refuses_a_slave_whose_identity_is_not_its_esi_s(rig: Any) -> None:
    drv, master = _drivers(rig, [])
    master.slaves[2].rev = 0x00020000
    why = drv.bring_up()
    assert why.startswith("ethercat: bus.slaves[2]: slave 3 is EHS-SIM-SENSOR")
    assert "revision 0x00020000" in why and "revision 0x00010000" in why
    assert not drv.configured


def test_bring_up_refuses_a_mapped_image_that_is_not_the_esi_s(rig: Any) -> None:
    drv, master = _drivers(rig, [])
    master.slaves[5].input = bytes(7)
    assert "slave 6 (EHS-SIM-VALVE, valve) maps 7 input" in drv.bring_up()


def test_the_working_counter_decides_freshness_and_a_slave_out_of_op_is_named(rig: Any) -> None:
    # arming (SAFE-OP: 6 of 8, not an error), good, lost, wrong (slave 2 in SAFE-OP), good
    drv, master = _drivers(rig, [6, 8, -1, 7, 8])
    assert drv.bring_up() == ""
    drv.nmt(int(NmtCommand.START))
    assert drv.wkc_errors == 0 and drv.link_problem() == ""
    seen = []
    for i in range(4):
        if i == 2:
            master.slaves[1].state = 0x4
        if i == 3:
            master.slaves[1].state = 0x8
        drv.begin_cycle(i * 1e-3)
        drv.collect(0)
        drv.end_cycle()
        drv.write(0.0, int(CW_HOLD), i * 1e-3)
        lvdt = drv.sensors["lvdt"]  # (the fake's inputs are no valid sample: malformed)
        seen.append((lvdt.frames + lvdt.malformed, drv.link_problem()))
    assert seen[0] == (1, "")  # taken
    assert seen[1] == (1, "")  # lost: nothing taken, nothing known of the states
    assert seen[2] == (1, "EtherCAT slave left OP: slave 2 (EHS-SIM-SENSOR, pressure_a) in SAFE-OP")
    assert seen[3] == (2, "")  # every slave counted again
    c = drv.counters()["ethercat"]
    assert c == {
        "exchanges": 5,
        "lost_frames": 1,
        "longest_loss": 1,
        "wkc_errors": 1,
        "expected_wkc": 8,
        "state_reads": 1,
    }


def test_the_ethercat_state_rule_applies_to_an_ethercat_rig_only(rig: Any) -> None:
    rule = EthercatState(SafetyConfig().ethercat_state)
    assert rule.bind(object()) is False  # type: ignore[arg-type]  # a CAN rig has no link_problem
    drv, _ = _drivers(rig, [])
    assert rule.bind(drv)
    fired: list[Any] = []

    class Cy:
        fire = fired.append

    rule.check(Cy())  # type: ignore[arg-type]
    assert not fired
    drv.not_operational = ["slave 1 (EHS-SIM-SENSOR, lvdt) not answering"]
    rule.check(Cy())  # type: ignore[arg-type]
    assert fired and fired[0][0] == "ethercat_state" and fired[0][2] == "stop"
    assert "lvdt) not answering" in fired[0][1]


def test_the_coe_bring_up_configures_as_over_can_without_the_can_pdo_objects(rig: Any) -> None:
    """Every device's identity read over its slave's mailbox, its rig-file settings written
    and read back (the LVDT's ADC range 0x2110..0x2112), and none of the CAN PDO
    communication or mapping objects (0x1400..0x1BFF): the slave's PDOs are its ESI's."""
    drv, master = _drivers(rig, [])
    exchanges: list[Any] = []
    assert drv.bring_up(on_exchange=exchanges.append) == ""
    lvdt = master.slaves[0].sdo_log
    assert ("read", 0x1018, 1) in lvdt and ("write", 0x2110, 0) in lvdt
    assert ("read", 0x2110, 0) in lvdt  # read back
    for s in master.slaves:
        assert not [e for e in s.sdo_log if 0x1400 <= e[1] < 0x1C00], s.name
    assert len(exchanges) == sum(len(s.sdo_log) for s in master.slaves)


def test_a_coe_device_with_another_identity_is_refused_before_anything_is_written(
    rig: Any,
) -> None:
    drv, master = _drivers(rig, [])
    master.slaves[3].sdo_write(0x1018, 2, (0x12345678).to_bytes(4, "little"))  # a stranger
    master.slaves[3].sdo_log.clear()
    why = drv.bring_up()
    assert why.startswith("ethercat: bring-up: pressure_supply (node 5)") and "0x12345678" in why
    assert not [e for s in master.slaves for e in s.sdo_log if e[0] == "write"]

"""Fault injection (sim_target.faults): the CLI form, the config models, and each hook's effect."""

from __future__ import annotations

import itertools
import math
from typing import Any

import can
import numpy as np
import pytest
from pydantic import Field, ValidationError

from drivers.protocol import SENSOR_PDO, VALVE_STATUS_PDO, SensorStatus
from drivers.schema import Strict
from ehs_bench.config import load_rig
from ehs_bench.core.loading import ConfigError, validate
from sim_target.chambers import ChamberParams, TwoChamberPlant
from sim_target.faults import (
    FAULT_KINDS,
    SENSOR_NAMES,
    BrokenWireFault,
    FaultInjector,
    FaultsConfig,
    FrameLossFault,
    SensorDropoutFault,
    SpikeFault,
    check_faults,
    parse_faults,
    parse_inject,
    validate_faults,
)
from sim_target.plant import ConstantLoad, Plant, rig_a_params
from tests.conftest import RIG_A

DT = 1e-3


@pytest.fixture(scope="module")
def devices():
    return load_rig(RIG_A).config.devices


def injector(devices, *specs: str | dict, seed: int = 0, params=None) -> FaultInjector:
    parsed = [parse_inject(s) if isinstance(s, str) else parse_faults([s])[0] for s in specs]
    return FaultInjector(parsed, seed, devices, params)


def sensor_frame(devices, name: str, raw: int, counter: int, t: float) -> can.Message:
    cob = devices.descriptions()[name].tpdo.cob_id
    return can.Message(
        timestamp=t, arbitration_id=cob, data=SENSOR_PDO.pack(raw, 0, counter), is_extended_id=False
    )


def answers(devices, k: int) -> list[can.Message]:
    """What the target would send at SYNC k: every sensor's TPDO (raw = k), the valve's."""
    t = k * DT
    descs = devices.descriptions()
    frames = [
        can.Message(
            timestamp=t,
            arbitration_id=descs[n].tpdo.cob_id,
            data=SENSOR_PDO.pack(k, 0, k & 0xFF),
            is_extended_id=False,
        )
        for n in devices.sensors.present()
    ]
    frames.append(
        can.Message(
            timestamp=t,
            arbitration_id=descs["valve"].tpdo.cob_id,
            data=VALVE_STATUS_PDO.pack(0x7, 0, k & 0xFF),
            is_extended_id=False,
        )
    )
    return frames


def cob(devices, name: str) -> int:
    if name == "valve":
        return devices.descriptions()["valve"].tpdo.cob_id
    return devices.descriptions()[name].tpdo.cob_id


def run_bus(inj: FaultInjector, devices, n: int) -> list[list[can.Message]]:
    """n SYNCs through begin() and outgoing(): what went out at each."""
    out = []
    for k in range(n):
        inj.begin(k * DT)
        out.append(inj.outgoing(k * DT, answers(devices, k), k * DT))
    return out


# -- parse_inject ----------------------------------------------------------------------------
def test_acceptance_form():
    spec = parse_inject("lvdt_dropout@2.0")
    assert isinstance(spec, SensorDropoutFault)
    assert (spec.kind, spec.sensor, spec.at_s, spec.duration_s) == (
        "sensor_dropout",
        "lvdt",
        2.0,
        None,
    )


@pytest.mark.parametrize("sensor", SENSOR_NAMES)
@pytest.mark.parametrize(
    ("suffix", "kind"),
    [
        ("dropout", "sensor_dropout"),
        ("frozen", "frozen_sensor"),
        ("spike", "spike"),
        ("broken_wire", "broken_wire"),
        ("noise_burst", "noise_burst"),
    ],
)
def test_shorthand(sensor, suffix, kind):
    spec = parse_inject(f"{sensor}_{suffix}@1.5")
    assert (spec.kind, spec.sensor, spec.at_s) == (kind, sensor, 1.5)


def test_generic_form_equals_shorthand():
    assert parse_inject("sensor_dropout@2.0:sensor=lvdt") == parse_inject("lvdt_dropout@2.0")
    assert parse_inject("pressure_b_frozen@3") == parse_inject("frozen_sensor@3:sensor=pressure_b")


def test_params_are_typed():
    spec = parse_inject("frame_loss@1.5:p=0.25,sensor=valve,duration_s=2")
    assert (spec.p, spec.sensor, spec.duration_s) == (0.25, "valve", 2.0)
    spec = parse_inject("frame_delay@0:cycles=3")
    assert spec.cycles == 3 and isinstance(spec.cycles, int)
    spec = parse_inject("valve_fault@1:code=0x5000,reason=16")
    assert (spec.code, spec.reason) == (0x5000, 16)
    spec = parse_inject("lvdt_frozen@1:freeze_counter=false")
    assert spec.freeze_counter is False
    spec = parse_inject("corrupted_frame@1:mode=counter,jump=5,sensor=null")
    assert (spec.mode, spec.jump, spec.sensor) == ("counter", 5, None)
    spec = parse_inject(" load_step@2.5:force_N=-300 ")
    assert (spec.at_s, spec.force_N) == (2.5, -300.0)


def test_every_kind_parses_with_its_defaults():
    needs = {"sensor_dropout", "frozen_sensor", "spike", "noise_burst", "broken_wire"}
    for kind in FAULT_KINDS:
        text = f"{kind}@1" + (":sensor=lvdt" if kind in needs else "")
        assert parse_inject(text).kind == kind


@pytest.mark.parametrize(
    ("text", "names"),
    [
        ("lvdt_dropout", ["KIND@T_S", "kinds: sensor_dropout"]),
        ("@2.0", ["KIND@T_S"]),
        ("fooo@2.0", ["'fooo'", "kinds: sensor_dropout", "end_stop_contact", "lvdt"]),
        ("lvdtx_dropout@2.0", ["'lvdtx_dropout'", "kinds:"]),
        ("lvdt_dropout@soon", ["'soon'", "seconds"]),
        ("lvdt_dropout@nan", ["'nan'"]),
        ("lvdt_dropout@-1", ["at_s", "greater than or equal to 0"]),
        ("lvdt_dropout@2:duration_s", ["'duration_s'", "key=value"]),
        ("lvdt_dropout@2:sensor=lvdt", ["sensor", "twice"]),
        ("lvdt_dropout@2:sensr=pressure_a", ["sensr", "did you mean 'sensor'"]),
        ("lvdt_dropout@2:at_s=3", ["at_s", "KIND@T_S"]),
        ("sensor_dropout@2", ["sensor", "missing"]),
        ("sensor_dropout@2:sensor=thermo", ["sensor", "thermo"]),
        ("frame_loss@1:p=1.5", ["p", "less than or equal to 1", "1.5"]),
        ("frame_delay@1:cycles=2.5", ["cycles", "integer"]),
        ("lvdt_spike@1:duration_s=1", ["duration_s", "unknown key"]),
        ("frame_loss@1:p=0.1,", ["''", "key=value"]),
    ],
)
def test_parse_errors_name_the_bad_part(text, names):
    with pytest.raises(ValueError) as err:
        parse_inject(text)
    msg = str(err.value)
    assert msg.startswith(f"--inject {text}: ")
    assert "\n" not in msg
    for name in names:
        assert name in msg, msg


# -- the config models -----------------------------------------------------------------------
class _Experiment(Strict):
    """Stands in for the experiment file's `faults:` key."""

    faults: FaultsConfig = Field(default_factory=list, description="faults")


def test_yaml_list_validates():
    specs = parse_faults(
        [
            {"kind": "sensor_dropout", "at_s": 2.0, "sensor": "lvdt"},
            {"kind": "supply_loss", "at_s": 1, "fraction": 0.3, "duration_s": 0.5},
            {"kind": "end_stop_contact", "at_s": 0.5, "position_m": 0.01},
        ]
    )
    assert [s.kind for s in specs] == ["sensor_dropout", "supply_loss", "end_stop_contact"]
    assert specs[1].ramp_s == 0.05  # a default
    assert _Experiment.model_validate({}).faults == []


@pytest.mark.parametrize(
    ("fault", "message"),
    [
        ({"kind": "spik", "at_s": 1}, "faults.0.kind: unknown kind 'spik'"),
        ({"at_s": 1}, "faults.0.kind: required key is missing"),
        ({"kind": "frame_loss", "at_s": 1, "p": -0.1}, "faults.0.p: Input should be greater"),
        ({"kind": "sensor_dropout", "sensor": "lvdt"}, "faults.0.at_s: required key is missing"),
        ({"kind": "stuck_spool", "at_s": 1, "duration_s": 0}, "faults.0.duration_s: Input should"),
        ({"kind": "supply_loss", "at_s": 1, "fraction": 0}, "faults.0.fraction: Input should"),
        ({"kind": "bus_silence", "at_s": 1, "p": 0.5}, "faults.0.p: unknown key"),
        ({"kind": "spike", "at_s": 1, "sensor": "lvdt", "amplitude": "big"}, "faults.0.amplitude"),
        ({"kind": "load_step", "at_s": float("inf")}, "faults.0.at_s"),
    ],
)
def test_bad_spec_is_a_config_error(fault, message):
    with pytest.raises(ConfigError) as err:
        validate(_Experiment, {"faults": [fault]}, "exp.yaml")
    assert str(err.value).startswith(f"exp.yaml: {message}"), str(err.value)
    with pytest.raises(ValidationError):
        parse_faults([fault])


@pytest.mark.parametrize(
    ("data", "message"),
    [
        (
            [{"kind": "stuck_spool", "at_s": 1, "duration": 2}],
            "faults.0.duration: unknown key; did you mean 'duration_s'?",
        ),
        (
            [
                {"kind": "spike", "at_s": 1, "sensor": "lvdt"},
                {"kind": "frame_loss", "at_s": 1, "p": 3},
            ],
            "faults.1.p: Input should be less than or equal to 1 (got 3)",
        ),
        ([{"kind": "nope", "at_s": 1}], "faults.0.kind: unknown kind 'nope'; expected one of"),
        ([3], "faults.0: expected a mapping of keys (got 3)"),
        ({"kind": "spike"}, "faults: Input should be a valid list"),
    ],
)
def test_validate_faults_phrases_like_the_config(data, message):
    with pytest.raises(ValueError) as err:
        validate_faults(data)
    assert str(err.value).startswith(message), str(err.value)
    assert "\n" not in str(err.value)
    assert validate_faults([{"kind": "bus_silence", "at_s": 0.5}])[0].kind == "bus_silence"


def test_rig_checks(devices):
    no_cell = devices.model_copy(
        update={"sensors": devices.sensors.model_copy(update={"load_cell": None})}
    )
    with pytest.raises(ValueError, match=r"^faults\.1\.sensor: 'load_cell' is not on this rig"):
        check_faults([parse_inject("lvdt_spike@1"), parse_inject("load_cell_dropout@1")], no_cell)
    with pytest.raises(ValueError, match=r"^--inject x: sensor: .load_cell. is not"):
        check_faults(
            [parse_inject("frame_loss@1:sensor=load_cell")], no_cell, labels=["--inject x"]
        )
    params = rig_a_params()
    with pytest.raises(ValueError, match=r"faults\.0\.position_m: 0\.03 m is not inside"):
        injector(devices, "end_stop_contact@1:position_m=0.03", params=params)
    with pytest.raises(ValueError, match=r"faults\.0\.dlc: 6 bytes is the correct length"):
        injector(devices, "corrupted_frame@1:sensor=lvdt,dlc=6")
    with pytest.raises(ValueError, match=r"dlc: 5 bytes is the correct length of valve"):
        injector(devices, "corrupted_frame@1:dlc=5")
    injector(devices, "corrupted_frame@1:sensor=lvdt,dlc=5")  # 5 is wrong for a sensor: fine


# -- begin(): events at the right SYNC -------------------------------------------------------
def test_events_start_and_end_at_their_syncs(devices):
    inj = injector(devices, "lvdt_dropout@0.3:duration_s=0.2", "lvdt_spike@0.25", "load_step@1")
    seen: list[tuple[int, str, str]] = []
    for k in range(700):
        for ev in inj.begin(k * DT):  # 300 * 1e-3 is 0.30000000000000004: still SYNC 300
            seen.append((k, ev["kind"], ev["what"]))
            assert ev["t"] == k * DT
    assert seen == [
        (250, "spike", "start"),
        (300, "sensor_dropout", "start"),
        (500, "sensor_dropout", "end"),
    ]
    ev = injector(devices, "lvdt_dropout@0:duration_s=1").begin(0.0)[0]
    assert set(ev) >= {"kind", "params", "t", "what", "message"}
    assert ev["params"] == {"at_s": 0.0, "duration_s": 1.0, "sensor": "lvdt"}
    assert "lvdt" in ev["message"]


def test_a_window_between_two_syncs_reports_both(devices):
    inj = injector(devices, "bus_silence@0.0105:duration_s=0.0002")
    assert inj.begin(0.010) == []
    assert [e["what"] for e in inj.begin(0.011)] == ["start", "end"]
    assert inj.begin(0.012) == []


# -- the transducers -------------------------------------------------------------------------
def sensor_run(inj, devices, name: str, n: int) -> list[can.Message | None]:
    out = []
    for k in range(n):
        t = k * DT
        inj.begin(t)
        out.append(inj.sensor_frame(name, t, sensor_frame(devices, name, 1000 + k, k & 0xFF, t)))
    return out


def test_dropout(devices):
    inj = injector(devices, "lvdt_dropout@0.01:duration_s=0.005")
    out = sensor_run(inj, devices, "lvdt", 20)
    assert [k for k, f in enumerate(out) if f is None] == [10, 11, 12, 13, 14]
    assert SENSOR_PDO.unpack(out[15].data) == (1015, 0, 15)  # the counter went on meanwhile
    other = sensor_frame(devices, "pressure_a", 5, 0, 0.011)
    assert inj.sensor_frame("pressure_a", 0.011, other) is other  # another sensor: untouched
    assert inj.affected == [5]


def test_dropout_until_the_end(devices):
    out = sensor_run(injector(devices, "lvdt_dropout@0.002"), devices, "lvdt", 50)
    assert out[1] is not None and all(f is None for f in out[2:])


def test_frozen_value_and_counter(devices):
    out = sensor_run(injector(devices, "lvdt_frozen@0.01:duration_s=0.005"), devices, "lvdt", 20)
    for k in range(10):
        assert SENSOR_PDO.unpack(out[k].data) == (1000 + k, 0, k)
    for k in range(10, 15):  # the last frame before the fault, again, stamped now
        assert SENSOR_PDO.unpack(out[k].data) == (1009, 0, 9)
        assert out[k].timestamp == k * DT
    assert SENSOR_PDO.unpack(out[15].data) == (1015, 0, 15)


def test_frozen_value_with_rolling_counter(devices):
    inj = injector(devices, "lvdt_frozen@0.01:freeze_counter=false")
    out = sensor_run(inj, devices, "lvdt", 20)
    for k in range(10, 20):
        assert SENSOR_PDO.unpack(out[k].data) == (1009, 0, k)


def test_broken_wire_reads_the_rail(devices):
    out = sensor_run(
        injector(devices, "lvdt_broken_wire@0.01:duration_s=0.002"), devices, "lvdt", 15
    )
    assert SENSOR_PDO.unpack(out[9].data) == (1009, 0, 9)
    assert SENSOR_PDO.unpack(out[10].data) == (0, SensorStatus.UNDER_RANGE, 10)
    assert SENSOR_PDO.unpack(out[11].data) == (0, SensorStatus.UNDER_RANGE, 11)
    assert SENSOR_PDO.unpack(out[12].data) == (1012, 0, 12)
    out = sensor_run(injector(devices, "lvdt_broken_wire@0:rail=high"), devices, "lvdt", 2)
    top = (1 << devices.sensors.lvdt.bits) - 1
    assert SENSOR_PDO.unpack(out[1].data) == (top, SensorStatus.OVER_RANGE, 1)


def test_spike_is_one_sample(devices):
    inj = injector(devices, "pressure_a_spike@0.0105:amplitude=-2.5e5")
    got = []
    for k in range(20):
        inj.begin(k * DT)
        got.append(inj.sensor_value("pressure_a", k * DT, 1.0e7))
        assert inj.sensor_value("pressure_b", k * DT, 1.0e7) == 1.0e7
    assert got[11] == 1.0e7 - 2.5e5  # the first sample at or after at_s
    assert got[:11] == [1.0e7] * 11 and got[12:] == [1.0e7] * 8


def test_spike_default_is_a_tenth_of_the_range(devices):
    inj = injector(devices, "lvdt_spike@0")
    lvdt = devices.sensors.lvdt
    assert inj.sensor_value("lvdt", 0.0, 0.0) == pytest.approx(
        0.1 * (lvdt.range_max - lvdt.range_min)
    )


def test_noise_burst(devices):
    inj = injector(devices, "load_cell_noise_burst@1:duration_s=2,std=50")
    values = np.array([inj.sensor_value("load_cell", k * DT, 100.0) for k in range(4000)])
    assert np.all(values[:1000] == 100.0) and np.all(values[3000:] == 100.0)
    burst = values[1000:3000] - 100.0
    assert abs(burst.mean()) < 5.0 and 45.0 < burst.std() < 55.0
    again = injector(devices, "load_cell_noise_burst@1:duration_s=2,std=50")
    assert [again.sensor_value("load_cell", k * DT, 100.0) for k in range(4000)] == values.tolist()


# -- the bus ---------------------------------------------------------------------------------
def lost_pattern(inj, devices, n) -> list[tuple[int, int]]:
    """(SYNC, COB-id) of every frame that did not go out."""
    lost = []
    for k, out in enumerate(run_bus(inj, devices, n)):
        sent = {f.arbitration_id for f in out}
        lost += [(k, f.arbitration_id) for f in answers(devices, k) if f.arbitration_id not in sent]
    return lost


def test_frame_loss_is_seeded(devices):
    spec = "frame_loss@0.1:p=0.3,duration_s=0.3"
    a = lost_pattern(injector(devices, spec, seed=7), devices, 500)
    b = lost_pattern(injector(devices, spec, seed=7), devices, 500)
    c = lost_pattern(injector(devices, spec, seed=8), devices, 500)
    assert a == b and a != c
    assert all(100 <= k < 400 for k, _ in a)  # only inside the window
    n_frames = 300 * 6
    assert 0.25 < len(a) / n_frames < 0.35
    inj = injector(devices, spec, seed=7)
    lost_pattern(inj, devices, 500)
    inj.reset()  # rewinds the streams: a new run from rest repeats the pattern
    assert lost_pattern(inj, devices, 500) == a


def test_frame_loss_other_faults_do_not_shift_the_pattern(devices):
    spec = "frame_loss@0.1:p=0.3"
    alone = lost_pattern(injector(devices, spec, seed=3), devices, 300)
    inj = FaultInjector([parse_inject(spec), parse_inject("lvdt_spike@0.2")], 3, devices)
    assert lost_pattern(inj, devices, 300) == alone


def test_frame_loss_filter_and_extremes(devices):
    lost = lost_pattern(injector(devices, "frame_loss@0:p=1,sensor=pressure_b"), devices, 10)
    assert lost == [(k, cob(devices, "pressure_b")) for k in range(10)]
    assert lost_pattern(injector(devices, "frame_loss@0:p=0"), devices, 10) == []
    lost = lost_pattern(injector(devices, "frame_loss@0:p=1,sensor=valve"), devices, 3)
    assert lost == [(k, cob(devices, "valve")) for k in range(3)]


def test_frame_delay(devices):
    inj = injector(devices, "frame_delay@0.01:cycles=3,duration_s=0.002,sensor=lvdt")
    out = run_bus(inj, devices, 20)
    lvdt = cob(devices, "lvdt")
    seen = {
        k: [SENSOR_PDO.unpack(f.data)[0] for f in o if f.arbitration_id == lvdt]
        for k, o in enumerate(out)
    }
    assert seen[9] == [9]
    assert seen[10] == [] and seen[11] == [] and seen[12] == [12]  # 12: after the window
    assert seen[13] == [10, 13]  # SYNC 10's frame, 3 SYNCs later, ahead of SYNC 13's own
    assert seen[14] == [11, 14]
    assert seen[15] == [15]
    released = next(f for f in out[13] if f.arbitration_id == lvdt)
    assert released.timestamp == 13 * DT  # sent at 13: the bus stamps it then
    assert all(len(o) == 6 for k, o in enumerate(out) if k not in (10, 11, 13, 14))


def test_frame_delay_every_frame(devices):
    out = run_bus(injector(devices, "frame_delay@0:cycles=2"), devices, 6)
    assert out[0] == [] and out[1] == []
    assert [SENSOR_PDO.unpack(f.data)[0] for f in out[5][:5]] == [3] * 5


def test_bus_silence(devices):
    inj = injector(devices, "bus_silence@0.005:duration_s=0.003")
    out = run_bus(inj, devices, 12)
    assert [len(o) for o in out] == [6] * 5 + [0] * 3 + [6] * 4
    inj = FaultInjector(
        [
            parse_inject("frame_delay@0:cycles=2,duration_s=0.003"),
            parse_inject("bus_silence@0.002:duration_s=0.002"),
        ],
        0,
        devices,
    )
    out = run_bus(inj, devices, 8)
    assert [len(o) for o in out] == [0, 0, 0, 0, 6, 6, 6, 6]  # 0 and 1 were due in the silence


def test_corrupted_length(devices):
    inj = injector(devices, "corrupted_frame@0.002:duration_s=0.002,sensor=lvdt")
    out = run_bus(inj, devices, 6)
    lvdt = cob(devices, "lvdt")
    sizes = [[len(f.data) for f in o if f.arbitration_id == lvdt][0] for o in out]
    assert sizes == [6, 6, 5, 5, 6, 6]
    assert all(f.dlc == len(f.data) for o in out for f in o)
    out = run_bus(injector(devices, "corrupted_frame@0:dlc=8"), devices, 2)
    assert all(len(f.data) == 8 and f.data[-2:] == b"\0\0" for f in out[1])


def test_corrupted_counter(devices):
    inj = injector(devices, "corrupted_frame@0.003:mode=counter,jump=5,sensor=valve")
    out = run_bus(inj, devices, 6)
    valve = cob(devices, "valve")
    counters = [[f.data[-1] for f in o if f.arbitration_id == valve][0] for o in out]
    assert counters == [0, 1, 2, 8, 9, 10]
    lvdt = cob(devices, "lvdt")
    assert [[f.data[-1] for f in o if f.arbitration_id == lvdt][0] for o in out] == list(range(6))


def test_frames_outside_the_answer(devices):
    """Heartbeats, boot-ups, EMCY: silenced, lost or delayed like the answers; never corrupted
    (they carry no counter)."""
    node = devices.sensors.lvdt.node_id
    heartbeat = can.Message(arbitration_id=0x700 + node, data=b"\x05", is_extended_id=False)
    inj = injector(devices, "corrupted_frame@0:mode=counter")
    assert inj.outgoing(0.0, [heartbeat])[0].data == b"\x05"
    assert inj.transmit(0.0, heartbeat).data == b"\x05"
    assert injector(devices, "frame_loss@0:p=1,sensor=lvdt").transmit(0.0, heartbeat) is None
    assert injector(devices, "frame_loss@0:p=1,sensor=valve").transmit(0.0, heartbeat) is heartbeat
    silent = injector(devices, "bus_silence@1:duration_s=1")
    assert silent.transmit(0.5, heartbeat) is heartbeat
    assert silent.transmit(1.5, heartbeat) is None
    assert silent.transmit(2.0, heartbeat) is heartbeat
    inj = injector(devices, "frame_delay@0:cycles=2,duration_s=0.0015,sensor=lvdt")
    inj.outgoing(0.0, [])
    assert inj.transmit(0.0, heartbeat) is None  # after SYNC 0's answer: held
    assert inj.outgoing(DT, []) == []
    out = inj.outgoing(2 * DT, [], 2 * DT)  # 2 SYNCs later, ahead of that answer
    assert [(f.arbitration_id, f.timestamp) for f in out] == [(0x700 + node, 2 * DT)]
    assert injector(devices, "lvdt_dropout@0").transmit(0.0, heartbeat) is heartbeat


# -- the valve and the plant -----------------------------------------------------------------
class _Amplifier:
    def __init__(self) -> None:
        self.calls: list[tuple[int, int]] = []

    def inject_fault(self, code: int, reason: int) -> Any:
        self.calls.append((code, reason))
        return can.Message(arbitration_id=0x081, data=bytes(8), is_extended_id=False)


def test_valve_fault_once(devices):
    inj = injector(devices, "valve_fault@0.005:code=0x5000,reason=0x10")
    twin = _Amplifier()
    sent = [inj.valve(k * DT, twin) for k in range(10)]
    assert twin.calls == [(0x5000, 0x10)]
    assert [len(s) for s in sent] == [0] * 5 + [1] + [0] * 4
    default = injector(devices, "valve_fault@0")
    default.valve(0.0, twin)
    assert twin.calls[-1] == (0x2310, 0x01)


def test_valve_fault_needs_the_twin_method(devices):
    inj = injector(devices, "valve_fault@0")
    assert inj.valve(-1.0, object()) == []  # not yet: nothing asked of the twin
    with pytest.raises(AttributeError, match="inject_fault"):
        inj.valve(0.0, object())


@pytest.mark.parametrize("two_chambers", [False, True], ids=["2.39", "two_chamber"])
def test_stuck_spool(devices, two_chambers):
    """Either plant: the spool (the state's last two, x4 and x5) is held, the rest kept."""
    p = rig_a_params()
    if two_chambers:  # rig A with a 1e-4 m^3 trapped volume (beta_e = h1 Vt/(4 Ap) = 1.6e9 Pa)
        plant = TwoChamberPlant(p, ChamberParams(Vt=1e-4, VA0=5e-5, VB0=5e-5))
    else:
        plant = Plant(p)
    inj = injector(devices, "stuck_spool@0.02:duration_s=0.03")
    x = plant.initial_state()
    n = len(x)
    x4_at_fault = None
    for k in range(80):
        t = k * DT
        u_cmd = 10.0 * math.sin(2 * math.pi * 20 * t)
        u, x = inj.plant_input(t, u_cmd, x, p)
        assert len(x) == n
        if k < 20 or k >= 50:
            assert u == u_cmd
        else:
            if x4_at_fault is None:
                x4_at_fault = x[-2]
            assert (x[-2], x[-1]) == (x4_at_fault, 0.0)
            assert u == pytest.approx(x4_at_fault / p.kv)
        before = x
        x = plant.advance(x, u, t, DT, 10)
        if 20 <= k < 50:
            assert x[-2] == pytest.approx(before[-2], rel=1e-9, abs=1e-15)  # the spool stays put
    assert x4_at_fault != 0.0
    assert x[-2] != pytest.approx(x4_at_fault)  # released: it follows the current again


def test_supply_loss(devices):
    p = rig_a_params()
    inj = injector(devices, "supply_loss@1:fraction=0.4,ramp_s=0.1,duration_s=1")
    x = (0.0,) * 5
    ps = {
        t: inj.plant_params(t, p, x).Ps / p.Ps
        for t in (0.5, 1.0, 1.05, 1.1, 1.5, 2.0, 2.05, 2.1, 3)
    }
    assert ps == pytest.approx(
        {0.5: 1, 1.0: 1, 1.05: 0.7, 1.1: 0.4, 1.5: 0.4, 2.0: 0.4, 2.05: 0.7, 2.1: 1, 3: 1}
    )
    assert inj.plant_params(0.5, p, x) is p  # nothing acts: the target keeps its plant
    held = inj.plant_params(1.5, p, x)
    assert inj.plant_params(1.6, p, x) is held  # no change: no rebuild
    assert (held.h1, held.stroke_max_m) == (p.h1, p.stroke_max_m)
    step = injector(devices, "supply_loss@1:fraction=0.5,ramp_s=0")
    assert step.plant_params(1.0, p, x).Ps == p.Ps / 2


def test_supply_loss_starves_the_flow(devices):
    """The rebuilt plant sees the lower Ps: with the valve open, PL builds slower."""
    p = rig_a_params(valve_dynamics=False)
    inj = injector(devices, "supply_loss@0:fraction=0.25,ramp_s=0")
    low = inj.plant_params(0.0, p, (0.0,) * 5)
    x_nominal = Plant(p).advance((0.0,) * 5, 5.0, 0.0, 1e-5, 1)
    x_low = Plant(low).advance((0.0,) * 5, 5.0, 0.0, 1e-5, 1)
    assert x_low[2] == pytest.approx(0.5 * x_nominal[2], rel=1e-3)  # sqrt(Ps) in the flow


def test_load_step(devices):
    inj = injector(devices, "load_step@0.5:force_N=750,duration_s=0.25")
    load = inj.load(ConstantLoad(100.0))
    assert [load.force(t, 0.0, 0.0) for t in (0.0, 0.4999, 0.5, 0.7, 0.75, 1.0)] == [
        100.0,
        100.0,
        850.0,
        850.0,
        100.0,
        100.0,
    ]
    assert injector(devices, "load_step@0.5").load(None).force(0.6, 0, 0) == 1000.0
    base = ConstantLoad(1.0)
    assert injector(devices, "lvdt_spike@1").load(base) is base


def test_load_step_moves_the_plant(devices):
    p = rig_a_params()
    inj = injector(devices, "load_step@0:force_N=2000")
    plant = Plant(p, inj.load(None))
    x = plant.initial_state()
    for k in range(200):
        x = plant.advance(x, 0.0, k * DT, DT, 10)
    assert x[0] < -1e-4  # pushed back against the spring (positive FL opposes extension)


@pytest.mark.parametrize(("x1", "side"), [(0.0, "extend"), (0.01, "retract")])
def test_end_stop_contact(devices, x1, side):
    p = rig_a_params()
    inj = injector(devices, "end_stop_contact@0.1:position_m=0.005,duration_s=0.1", params=p)
    x = (x1, 0.0, 0.0, 0.0, 0.0)
    assert inj.plant_params(0.05, p, x) is p
    q = inj.plant_params(0.1, p, x)
    if side == "extend":
        assert (q.stroke_min_m, q.stroke_max_m) == (p.stroke_min_m, 0.005)
    else:
        assert (q.stroke_min_m, q.stroke_max_m) == (0.005, p.stroke_max_m)
    assert inj.plant_params(0.15, p, (0.0,) * 5) is q  # the side was fixed when it appeared
    assert inj.plant_params(0.2, p, x) is p


def test_obstacle_stops_the_piston(devices):
    p = rig_a_params(k=0.0)
    inj = injector(devices, "end_stop_contact@0:position_m=0.004", params=p)
    x = (0.0,) * 5
    q = inj.plant_params(0.0, p, x)
    plant = Plant(q)
    for k in range(300):
        x = plant.advance(x, 2.0, k * DT, DT, 10)  # open the valve: the piston extends
    assert x[0] == 0.004 and x[1] == 0.0 and x[2] > 1e6  # pinned, pressure deadheads


# -- the SimTarget, once the hooks are wired --------------------------------------------------
_channels = itertools.count()


def test_target_wiring():
    from drivers.protocol import CW_ACTIVE, CW_HOLD
    from drivers.rig import RigDrivers
    from sim_target.loopback import LoopbackBus
    from sim_target.target import SimTarget

    rig = load_rig(RIG_A)
    channel = f"faults-{next(_channels)}"
    bench_bus, target_bus = LoopbackBus(channel=channel), LoopbackBus(channel=channel)
    try:
        devices = rig.config.devices
        drv = RigDrivers(bench_bus, devices)
        faults = [parse_inject("lvdt_dropout@0.2"), parse_inject("supply_loss@0.1:ramp_s=0")]
        target = SimTarget(target_bus, devices, rig.simulation, DT, 0, faults=faults)
        stale, supply = [], []
        # arm as the runner's pre-flight does (a SYNC answered, then HOLD): the plant's clock,
        # which the faults' at_s follow, starts at the first SYNC with the valve armed
        drv.begin_cycle(0.0)
        target.poll()
        drv.drain()
        drv.write(0.0, int(CW_HOLD), 0.0)
        for k in range(300):
            drv.begin_cycle(k * DT)
            target.poll()
            drv.drain()
            drv.end_cycle()
            stale.append(not drv.sensors["lvdt"].fresh)
            supply.append(drv.sensors["pressure_supply"].value)
            drv.write(0.0, int(CW_ACTIVE), k * DT)
        assert not any(stale[:200]) and all(stale[200:])
        assert supply[99] == pytest.approx(2.1e7, rel=0.01)
        assert supply[100] == pytest.approx(1.05e7, rel=0.01)
        assert [(e["kind"], e["what"], e["t"]) for e in target.fault_events] == [
            ("supply_loss", "start", pytest.approx(0.1)),
            ("sensor_dropout", "start", pytest.approx(0.2)),
        ]
    finally:
        bench_bus.shutdown()
        target_bus.shutdown()


def test_models_are_importable_by_name():
    assert isinstance(parse_inject("lvdt_broken_wire@1"), BrokenWireFault)
    assert isinstance(parse_inject("frame_loss@1"), FrameLossFault)
    assert isinstance(parse_inject("lvdt_spike@1"), SpikeFault)

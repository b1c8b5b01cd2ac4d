"""Each supervisor rule object on its own: its condition, its persistence count, its reason."""

from __future__ import annotations

import math
from types import SimpleNamespace

import pytest

from ehs_bench.controllers import Measurement
from ehs_bench.safety import MODE_OF, CycleInput, Mode, SafetyConfig, build_rules
from ehs_bench.safety import rules as R
from ehs_bench.safety.config import CountLimit, Limit, MinLimit, StrokeLimit


def sensor(**kw):
    base = dict(
        fresh=True,
        counter=0,
        raw=30000,
        status=0,
        faults=0,
        stale_cycles=0,
        value=0.0,
        scale=SimpleNamespace(min_count=0, max_count=65535, lo=0.0),
    )
    return SimpleNamespace(**{**base, **kw})


def rig(**kw):
    valve = SimpleNamespace(
        fresh=True, faulted=False, status_word=0x7, stale_cycles=0, emcy_count=0
    )
    base = dict(
        sensors={"lvdt": sensor()},
        valve=valve,
        foreign_frames=0,
        foreign_by_id={},
        foreign_summary=lambda: "1 frame on 0x080 (SYNC)",
        nodes_missing=lambda now, timeout: [],
        silent=lambda: [],
    )
    return SimpleNamespace(**{**base, **kw})


def inputs(**kw) -> tuple[CycleInput, list]:
    fired: list = []
    cy = CycleInput(fired.append)
    for k, v in kw.items():
        setattr(cy, k, v)
    return cy, fired


def meas(x=0.0, pa=1e7, pb=1e7, ps=2.1e7, f=0.0) -> Measurement:
    return Measurement(x, pa, pb, pa - pb, ps, f, 0.0)


def names(fired) -> list[str]:
    return [f[0] for f in fired]


def test_mode_is_ranked_by_action_in_one_table():
    assert MODE_OF["warn"] < MODE_OF["hold"] < MODE_OF["stop"]
    assert (MODE_OF["warn"], MODE_OF["hold"], MODE_OF["stop"]) == (
        Mode.ACTIVE,
        Mode.HOLD,
        Mode.STOPPED,
    )


def test_stale_sensor_fires_after_its_cycles_and_marks_the_input_invalid():
    c = sensor(fresh=False, stale_cycles=2)
    rule = R.StaleSensor("lvdt", CountLimit(cycles=2, action="hold"))
    assert rule.bind(rig(sensors={"lvdt": c}))
    cy, fired = inputs()
    rule.check(cy)
    assert not fired
    rule.check(cy)
    assert fired == [
        (
            "stale:lvdt",
            "lvdt: no valid frame for 2 cycles (limit 2)",
            "hold",
            {"stale_cycles": 2, "faults": 0},
        )
    ]
    assert cy.invalid == {"lvdt": ("stale for 2 cycles", "hold")}
    c.fresh = True
    rule.check(cy)
    assert rule.n == 0


def test_a_sensor_rule_does_not_apply_to_a_rig_without_the_sensor():
    assert not R.StaleSensor("load_cell", CountLimit(cycles=1)).bind(rig())


def test_frozen_counter_counts_fresh_cycles_with_the_same_counter():
    c = sensor(counter=7)
    rule = R.FrozenCounter("lvdt", CountLimit(cycles=2))
    rule.bind(rig(sensors={"lvdt": c}))
    cy, fired = inputs()
    for _ in range(3):  # first sight, then unchanged twice
        rule.check(cy)
    assert names(fired) == ["frozen:lvdt"] and "frozen at 7 for 2 cycles" in fired[0][1]
    c.fresh = False  # a stale cycle restarts the count
    rule.check(cy)
    assert rule.same == 0


@pytest.mark.parametrize(
    ("name", "raw", "lo", "fires"),
    [
        ("lvdt", 65535, -0.03, True),  # the top rail
        ("lvdt", 0, -0.03, True),
        ("pressure_a", 0, 0.0, False),  # a vented chamber really is at 0 Pa
        ("pressure_a", 0, -6.25e6, True),  # with a live zero it is a broken wire
    ],
)
def test_broken_wire_at_the_rail(name, raw, lo, fires):
    c = sensor(raw=raw, status=0x02, scale=SimpleNamespace(min_count=0, max_count=65535, lo=lo))
    rule = R.BrokenWire(name, CountLimit(cycles=1))
    rule.bind(rig(sensors={name: c}))
    cy, fired = inputs()
    rule.check(cy)
    assert names(fired) == ([f"broken_wire:{name}"] if fires else [])
    assert (name in cy.invalid) == fires


def test_blind_fires_a_stronger_limit_whose_input_is_invalid():
    cfg = SafetyConfig(
        supply_min_pa={"min": 1.5e7, "action": "stop"}, force_max_n={"max": 1e4, "action": "warn"}
    )
    rule = R.Blind(cfg)
    cy, fired = inputs(invalid={"pressure_supply": ("stale for 3 cycles", "hold")})
    rule.check(cy)
    assert names(fired) == ["supply"]
    assert (
        fired[0][1]
        == "supply_min_pa: cannot be checked: its input pressure_supply is stale for 3 cycles"
    )
    cy, fired = inputs(invalid={"load_cell": ("stale for 3 cycles", "hold")})
    rule.check(cy)  # the warning is weaker than the hold already taken
    assert not fired


def test_stale_valve_and_valve_fault():
    v = SimpleNamespace(fresh=False, faulted=True, status_word=0x88, stale_cycles=1, emcy_count=1)
    stale, fault = R.StaleValve(CountLimit(cycles=1)), R.ValveFault(CountLimit(cycles=1))
    for r in (stale, fault):
        r.bind(rig(valve=v))
    cy, fired = inputs()
    stale.check(cy)
    fault.check(cy)
    assert names(fired) == ["stale:valve", "valve_fault"]
    assert fired[1][1] == "valve amplifier fault (status word 0x0088, EMCY)"


def test_foreign_master_needs_consecutive_cycles_with_new_frames():
    d = rig()
    rule = R.ForeignMaster(CountLimit(cycles=2))
    rule.bind(d)
    cy, fired = inputs()
    for total in (1, 1, 2, 3):
        d.foreign_frames = total
        rule.check(cy)
    assert names(fired) == ["foreign_master"]


def test_heartbeat_names_the_missing_nodes_on_the_bus_clock():
    seen = []
    d = rig(nodes_missing=lambda now, timeout: seen.append((now, timeout)) or ["lvdt"])
    rule = R.Heartbeat(0.5, "hold")
    rule.bind(d)
    cy, fired = inputs(bus_now=2.0)
    rule.check(cy)
    assert seen == [(2.0, 0.5)] and fired[0][:3] == (
        "heartbeat",
        "no heartbeat within 0.5 s from lvdt",
        "hold",
    )


def test_controller_output_fires_on_a_non_finite_request():
    rule = R.ControllerOutput(CountLimit(cycles=1))
    cy, fired = inputs(u_req=1.0)
    rule.check(cy)
    cy.u_req = math.nan
    rule.check(cy)
    assert fired == [
        ("controller_output", "controller requested nan mA", "stop", {"requested_ma": "nan"})
    ]


def test_jump_keeps_the_spike_out_of_the_velocity_estimate():
    rule = R.Jump(Limit(max=2.0, action="warn"), 1e-3, 50.0)
    cy, fired = inputs(x=0.0)
    rule.check(cy)
    v0 = cy.velocity
    cy.x = 0.01  # 10 mm in 1 ms: 10 m/s
    rule.check(cy)
    assert names(fired) == ["jump"] and cy.velocity == v0
    assert rule.x_last == 0.01  # the next step is measured from the spike


def test_jump_without_a_limit_only_estimates_velocity():
    rule = R.Jump(None, 1e-3, 50.0)
    cy, fired = inputs(x=0.0)
    rule.check(cy)
    cy.x = 0.01
    rule.check(cy)
    assert not fired and cy.velocity > 0


def test_stroke_outside_the_soft_limits():
    rule = R.Stroke(StrokeLimit(min_m=-0.02, max_m=0.02))
    cy, fired = inputs(x=0.021)
    rule.check(cy)
    assert fired[0][1] == "position 21.000 mm outside the soft limits [-20, 20] mm"


@pytest.mark.parametrize(
    ("cls", "cy_kw", "name", "text"),
    [
        (
            R.Pressure,
            {"meas": meas(pa=3e7)},
            "pressure",
            "chamber pressure 3e+07 Pa above 2e+07 Pa",
        ),
        (
            R.LoadPressure,
            {"meas": meas(pb=4e7)},
            "load_pressure",
            "|load pressure| 3e+07 Pa above 2e+07 Pa",
        ),
        (R.Force, {"meas": meas(f=-3e7)}, "force", "|rod force| 3e+07 N above 2e+07 N"),
        (R.Velocity, {"velocity": -3e7}, "velocity", "|velocity| 3e+07 m/s above 2e+07 m/s"),
        (
            R.TrackingError,
            {"x": 3e7, "ref_x": 0.0},
            "tracking_error",
            "|tracking error| 3e+07 m above 2e+07 m",
        ),
    ],
)
def test_upper_limits(cls, cy_kw, name, text):
    rule = cls(Limit(max=2e7, cycles=2))
    cy, fired = inputs(**cy_kw)
    rule.check(cy)
    assert not fired
    rule.check(cy)
    assert names(fired) == [name] and fired[0][1] == text


def test_an_upper_limit_neither_counts_nor_resets_on_nan():
    rule = R.Pressure(Limit(max=2e7, cycles=2))
    cy, fired = inputs(meas=meas(pa=3e7))
    rule.check(cy)
    cy.meas = meas(pa=math.nan, pb=math.nan)
    rule.check(cy)
    assert rule.n == 1 and not fired


def test_supply_below_its_minimum():
    rule = R.Supply(MinLimit(min=1.5e7, cycles=2))
    cy, fired = inputs(meas=meas(ps=1e7))
    rule.check(cy)
    rule.check(cy)
    assert fired == [
        ("supply", "supply pressure 1e+07 Pa below 1.5e+07 Pa", "stop", {"supply_pressure_pa": 1e7})
    ]


def test_overruns_count_consecutive_missed_deadlines():
    rule = R.Overruns(CountLimit(cycles=2))
    cy, fired = inputs(overran=True)
    rule.check(cy)
    cy.overran = False
    rule.check(cy)
    cy.overran = True
    rule.check(cy)
    assert not fired
    rule.check(cy)
    assert names(fired) == ["overruns"]


def test_rules_are_built_in_their_fixed_order():
    cfg = SafetyConfig(
        stroke={"min_m": -0.02, "max_m": 0.02},
        supply_min_pa={"min": 1.5e7},
        pressure_max_pa={"max": 2e7},
        heartbeat_timeout_s=0.5,
    )
    kinds = [type(r).__name__ for r in build_rules(cfg, ("lvdt",), 1e-3)]
    assert kinds == [
        "StaleSensor",
        "FrozenCounter",
        "BrokenWire",
        "Blind",
        "StaleValve",
        "ValveFault",
        "ForeignMaster",
        "EthercatState",
        "Heartbeat",
        "ControllerOutput",
        "Jump",
        "Stroke",
        "Pressure",
        "Supply",
        "Overruns",
    ]


def test_the_old_max_key_of_the_supply_minimum_is_refused():
    with pytest.raises(ValueError, match="the key is now `min`"):
        MinLimit.model_validate({"max": 1.5e7})

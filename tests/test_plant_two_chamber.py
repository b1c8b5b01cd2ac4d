"""Tests of sim_target.chambers: the two-chamber plant (2.19)-(2.22), (2.26) with (2.28).

The reference right-hand side below is written again from the dissertation and from rig B's
*physical* table (beta_e, Vt, Cd, w, rho, Cil, Cel), independently of TwoChamberPlant, which
derives its constants from the lumped h1, h2, h3: the comparison against scipy's Radau checks
the stepper, the equations and that derivation at once. Rig B (chapter 5), valve dynamics off
(x4 = kv u, (5.1)); 4 RK4 steps a 1 kHz period are the _2ch rig files' max_step_s 2.5e-4 s.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ehs_bench.bench import execute_unlogged
from ehs_bench.config import ConfigError, load_experiment, load_rig
from ehs_bench.plan import plan_run
from sim_target.chambers import ChamberParams, TwoChamberPlant
from sim_target.plant import ConstantLoad, Plant, rig_a_params, rig_b_params
from sim_target.target import CHAMBER_TRUTH_KEYS, SimTarget

DT = 1e-3
ROOT = Path(__file__).resolve().parent.parent
RIGS = ROOT / "configs" / "rigs"
CASES = ROOT / "configs" / "cases" / "ch5"

# rig B's physical table (PAPER_NOTES section 2)
BETA, VT, CD, W, RHO, CIL, CEL = 1.8e9, 6.2e-5, 0.6, 5.2e-3, 840.0, 2.48815e-14, 1.666e-14
FLOOR, BAND = 1.0e4, 1.0e5


def chambers(
    *, VA0: float = VT / 2, VB0: float = VT / 2, ratio: float = 1.0, Pr: float = 0.0, Cel=CEL
) -> ChamberParams:
    return ChamberParams(
        Vt=VT,
        VA0=VA0,
        VB0=VB0,
        area_ratio=ratio,
        Pr=Pr,
        external_share=0.5 * Cel / (CIL + 0.5 * Cel),
        floor_pa=FLOOR,
        band_pa=BAND,
    )


def g_ref(content: float) -> float:
    """The pressure of a chamber of content state `content`: itself above floor + band, and an
    exponential approach to the floor below, with the same value and slope at the knee."""
    if content > FLOOR + BAND:
        return content
    return FLOOR + BAND * math.exp(content / BAND - FLOOR / BAND - 1.0)


def ssqrt(d: float) -> float:
    return math.copysign(math.sqrt(abs(d)), d)


def rhs_ref(y: np.ndarray, u: float, c: ChamberParams, FL: float, Fc: float, Cel: float):
    """(2.7) with unit steps for the edges, (2.19), (2.21) with Cel to return, (2.28); the
    return at max(Pr, floor)."""
    p = rig_b_params()
    x1, x2, qa, qb = y
    PA, PB = g_ref(qa), g_ref(qb)
    xv = p.kv * u
    kq = CD * W * math.sqrt(2.0 / RHO)
    up, down = float(xv > 0), float(xv < 0)
    Pt = max(c.Pr, FLOOR)  # the return line cavitates below the floor too
    QA = kq * xv * (up * ssqrt(p.Ps - PA) + down * ssqrt(PA - Pt))  # (2.7) into A
    QB = kq * xv * (up * ssqrt(PB - Pt) + down * ssqrt(p.Ps - PB))  # (2.7) out of B
    AA, AB = p.Ap, c.area_ratio * p.Ap
    VA, VB = c.VA0 + AA * x1, c.VB0 - AB * x1  # (2.19)
    dA = BETA / VA * (QA - AA * x2 - CIL * (PA - PB) - Cel * (PA - Pt))  # (2.21)
    dB = BETA / VB * (-QB + AB * x2 + CIL * (PA - PB) - Cel * (PB - Pt))  # (2.21)
    FF = Fc * math.tanh(x2 / 1e-3)
    a = (-p.k * x1 - p.b * x2 + AA * PA - AB * PB - FF - FL) / p.m  # (2.28)
    return np.array([x2, a, dA, dB])


def radau(us: list[float], c: ChamberParams, FL: float, Fc: float, Cel: float = CEL):
    """solve_ivp(Radau, rtol 1e-10) sample by sample with u held (ZOH); states x1, x2, pA, pB."""
    y = np.array([0.0, 0.0, 6.0e6, 6.0e6])
    out = [y.copy()]
    for i, u in enumerate(us):
        sol = solve_ivp(
            lambda t, y, u=u: rhs_ref(y, u, c, FL, Fc, Cel),
            (i * DT, (i + 1) * DT),
            y,
            method="Radau",
            rtol=1e-10,
            atol=[1e-13, 1e-11, 1e-4, 1e-4],
        )
        assert sol.success, sol.message
        y = sol.y[:, -1].copy()
        out.append(y)
    return np.array(out)


def run(plant: TwoChamberPlant, us: list[float], substeps: int) -> np.ndarray:
    x = plant.initial_state()
    out = [x]
    for i, u in enumerate(us):
        x = plant.advance(x, u, i * DT, DT, substeps)
        out.append(x)
    return np.array(out)[:, :4]


def sine(n: int, amplitude: float = 8.0) -> list[float]:
    """u = A sin(2 pi 2 t) mA at 1 kHz: both flow directions, 14 mm of stroke at 8 mA."""
    return [amplitude * math.sin(2.0 * math.pi * 2.0 * i * DT) for i in range(n)]


def plant_b(c: ChamberParams, Fc: float = 1.0, FL: float = -600.0) -> TwoChamberPlant:
    return TwoChamberPlant(dataclasses.replace(rig_b_params(), coulomb_N=Fc), c, ConstantLoad(FL))


# --------------------------------------------------------------------------- 1. accuracy


def check_against_radau(ref: np.ndarray, r4: np.ndarray, r8: np.ndarray) -> np.ndarray:
    """Errors of 4 RK4 steps a period; that they are RK4's own: 4 -> 8 steps shrinks them ~16x
    (asserted 8x..32x) and the Richardson estimate (16/15)|y4 - y8|, which needs no reference,
    is within 30 % of the measured error (asserted). Returns max |y4 - ref| per state."""
    e4 = np.abs(r4 - ref).max(axis=0)
    e8 = np.abs(r8 - ref).max(axis=0)
    richardson = 16.0 / 15.0 * np.abs(r4 - r8).max(axis=0)
    for i in (0, 2, 3):
        assert 8.0 < e4[i] / e8[i] < 32.0, (i, e4, e8)
        assert richardson[i] == pytest.approx(e4[i], rel=0.3), (i, richardson, e4)
    return e4


def test_sine_current_matches_radau() -> None:
    """Rig B, Fc = 1 N, FL = -600 N, u = 8 sin(2 pi 2 t) mA for 0.5 s, 4 RK4 steps a period vs
    Radau (rtol 1e-10). Bounds |x1 err| < 1e-7 m, |PA err|, |PB err| < 3e3 Pa: the measured
    errors (4.2e-8 m, 1.2e3 Pa each) with a 2.5x margin, which the 19x convergence and the
    Richardson agreement (to 1 %) say are RK4's truncation error, not a modelling difference
    (the oil column is the same 1640 rad/s at centre as (2.39)'s). In context: the 12-bit
    LVDT's LSB is 24 um, the pressure transducers' 3.9 kPa."""
    c = chambers()
    us = sine(500)
    ref = radau(us, c, -600.0, 1.0)
    assert np.abs(ref[:, 0]).max() > 0.01  # 1 cm of motion: the volumes change by 15 %
    e4 = check_against_radau(ref, run(plant_b(c), us, 4), run(plant_b(c), us, 8))
    assert e4[0] < 1e-7
    assert e4[2] < 3e3 and e4[3] < 3e3


ASYMMETRIC = chambers(VA0=2.4e-5, VB0=3.8e-5, ratio=0.6, Pr=3.0e5)


@pytest.mark.parametrize(
    ("c", "amplitude"), [(chambers(), 6.0), (ASYMMETRIC, 3.0)], ids=["symmetric", "asymmetric"]
)
def test_current_steps_match_radau(c: ChamberParams, amplitude: float) -> None:
    """Steps of +A, then -A mA after 60 ms, 120 ms in all (both edges, both flow directions,
    the pressure transients a step rings), symmetric (A = 6) and asymmetric (AB/AA = 0.6,
    unequal volumes, Pr = 3e5 Pa; A = 3, which keeps PA above Pr: see the next test): 4 RK4
    steps a period vs Radau, with the sine test's convergence and Richardson checks. Bounds
    |x1 err| < 4e-7 m, |PA err|, |PB err| < 1e4 Pa: measured (symmetric 7.5e-8 m, 2.1e3 Pa;
    asymmetric 1.5e-7 m, 4.4e3 Pa) with a 2-5x margin."""
    us = [amplitude] * 60 + [-amplitude] * 60
    ref = radau(us, c, -600.0, 1.0)
    e4 = check_against_radau(ref, run(plant_b(c), us, 4), run(plant_b(c), us, 8))
    assert e4[0] < 4e-7
    assert e4[2] < 1e4 and e4[3] < 1e4


def test_a_cavitating_reversal_matches_radau() -> None:
    """The asymmetric cylinder, +6 then -6 mA: at the reversal the piston's momentum keeps
    chamber A growing while the valve vents it to return, PA falls through Pr (the tank then
    feeds A back through the edge) and A cavitates. 4 RK4 steps a period stay within 1e-6 m
    and 1e4 Pa of Radau (measured 2.6e-7 m, 5.7e3 Pa). Neither integrator is fourth order
    through it (the edge's sqrt(PA - Pr) has an infinite slope where PA crosses Pr, and g is
    C1 at the knee), so no rate is asserted (PA's error falls 6.6x from 4 to 8 steps, not
    16x), only that 8 steps are closer than 4."""
    us = [6.0] * 60 + [-6.0] * 60
    ref = radau(us, ASYMMETRIC, -600.0, 1.0)
    assert ref[:, 2].min() < FLOOR + BAND  # A's content below the knee: it cavitated
    plant = plant_b(ASYMMETRIC)
    e4 = np.abs(run(plant, us, 4) - ref).max(axis=0)
    e8 = np.abs(run(plant, us, 8) - ref).max(axis=0)
    assert e4[0] < 1e-6 and e4[2] < 1e4 and e4[3] < 1e4
    assert np.all(e8[[0, 2, 3]] < e4[[0, 2, 3]])
    x = plant.initial_state()
    for i, u in enumerate(us):
        x = plant.advance(x, u, i * DT, DT, 4)
        assert min(plant.pressures(x)) >= FLOOR


def test_derivatives_match_the_reference() -> None:
    """The plant's own right-hand side is the reference's at states on both sides of the edge
    switch, in and out of the cavitation band, to rounding."""
    c = chambers(VA0=2.5e-5, VB0=3.5e-5, ratio=0.8, Pr=2e5)
    plant = plant_b(c)
    for y, u in (
        ([1e-3, 0.05, 7e6, 4e6], 3.0),
        ([-2e-3, -0.1, 2e6, 9e6], -4.0),
        ([5e-3, 0.2, -3e5, 1.3e7], 2.0),  # A cavitating (content below the floor)
        ([0.0, 0.0, 6e6, 6e6], 0.0),
    ):
        got = plant.derivatives(0.0, (*y, 0.0, 0.0), u)
        want = rhs_ref(np.array(y), u, c, -600.0, 1.0, CEL)
        assert np.allclose(got[:4], want, rtol=1e-12, atol=1e-12 * np.abs(want).max())
        assert got[4:] == (0.0, 0.0)


# --------------------------------------------------------------------------- 2. reduction


@pytest.mark.parametrize("Cel", [0.0, CEL], ids=["no_external_leakage", "rig_b"])
def test_reduces_to_2_39_near_centre(Cel: float) -> None:
    """VA0 = VB0 = Vt/2, AB = AA, Pr = 0, u = 0.4 sin(2 pi 2 t) mA (under 2 mm of motion):
    PL = PA - PB follows (2.39)'s x3 within
        eps^2 max|x3| + 2 eps max|d| + (max|d| / (Ps - max|x3|))^2 / 8 max|x3|,
    eps = Ap max|x1| / (Vt/2), d = Ps + Pt - (PA + PB), (2.39) with Ps - Pt for its Ps.

    Pt = max(Pr, floor) = 1e4 Pa is the return the edges see, and (2.39)'s Ps is Ppump - Pr
    (under (2.8)). Why the bound: (2.39) is this model with both volumes at Vt/2 and PA + PB
    = Ps + Pt ((2.10) with the return's pressure). Expanding 1/VA, 1/VB = (2/Vt)(1 -+ eps +
    eps^2 ...), PL' = PA' - PB' gains -eps (PA + PB)' at first order (which is 0 while
    PA + PB stays put: bounded by 2 eps max|d|) and terms of eps^2; the edge flows
    sqrt(Ps - PA) + sqrt(PB - Pt) differ from (2.39)'s 2 sqrt((Ps - Pt - PL)/2) at second
    order in d/(Ps - PL) only. Without external leakage PA + PB = Ps + Pt holds at centre (QA =
    QB then, (2.9)) and d stays small (1e4 Pa: the chambers start at Ps/2 each and PA + PB
    moves only at second order); rig B's leak to return pulls PA + PB down by 1.7 MPa at this
    small opening, which (2.39) cannot see, yet PL still agrees (measured 2.4 and 19 Pa
    against bounds of 530 Pa and 4.8e4 Pa; a leak charged
    wrongly, Cel instead of Cel/2 in Ctl, would be 100s of kPa off). Both plants at 16 RK4
    steps a period (32 gives the same difference to 1e-4 Pa)."""
    p = dataclasses.replace(rig_b_params(), h2=4.0 * BETA * (CIL + 0.5 * Cel) / VT)
    two = TwoChamberPlant(p, chambers(Cel=Cel), ConstantLoad(-600.0))
    pt = max(0.0, FLOOR)
    one = Plant(dataclasses.replace(p, Ps=p.Ps - pt), ConstantLoad(-600.0), "rk4")
    y, x = two.initial_state(), one.initial_state()
    dpl = x1max = plmax = dmax = 0.0
    for i, u in enumerate(sine(500, amplitude=0.4)):
        y = two.advance(y, u, i * DT, DT, 16)
        x = one.advance(x, u, i * DT, DT, 16)
        pa, pb = two.pressures(y)
        dpl = max(dpl, abs((pa - pb) - x[2]))
        x1max, plmax = max(x1max, abs(x[0])), max(plmax, abs(x[2]))
        dmax = max(dmax, abs(p.Ps + pt - pa - pb))
    eps = p.Ap * x1max / (VT / 2)
    assert 1e-4 < x1max < 2e-3  # near centre: eps ~ 1 %
    bound = eps**2 * plmax + 2.0 * eps * dmax + (dmax / (p.Ps - plmax)) ** 2 / 8.0 * plmax
    assert dpl < bound, (dpl, bound)
    if Cel == 0.0:
        assert dmax < 0.01 * plmax  # PA + PB = Ps + Pt, (2.10), to 1 % of the pressure swing


# --------------------------------------------------------------------------- 3. cavitation


def test_a_sealed_chamber_is_a_conservative_spring() -> None:
    """Valve closed, no leakage, friction or damping: the piston thrown at 1 m/s from centre
    pulls chamber A to its floor (the oil column alone, 6 MPa over about 0.2 mm, would go
    negative). The pressures stay above the floor, and the energy (1/2) m x2^2 + U(x1) is
    kept to 1e-4 over 10 cycles, U(x) = the work of AA PA - AB PB from 0 to x with each
    chamber's content a function of x alone (dp = -beta dV/V); measured 4.4e-7. A clamp of the
    content at the floor after each step forgets the vapour volume, makes the force depend on
    the path and fails this (tried by hand: the peak speed falls from 0.98 to 0.73 m/s)."""
    p = dataclasses.replace(rig_b_params(), b=0.0, k=0.0, h2=0.0)
    c = dataclasses.replace(chambers(), external_share=0.0)
    plant = TwoChamberPlant(p, c)
    x: Any = (0.0, 1.0, 6.0e6, 6.0e6, 0.0, 0.0)
    xs = np.linspace(-2e-3, 2e-3, 40001)
    VA, VB = c.VA0 + p.Ap * xs, c.VB0 - p.Ap * xs
    pa = np.array([g_ref(v) for v in 6.0e6 - BETA * np.log(VA / c.VA0)])
    pb = np.array([g_ref(v) for v in 6.0e6 - BETA * np.log(VB / c.VB0)])
    force = p.Ap * (pa - pb)
    U = -np.concatenate([[0.0], np.cumsum(0.5 * (force[1:] + force[:-1]) * np.diff(xs))])
    U -= np.interp(0.0, xs, U)
    E0 = 0.5 * p.m * 1.0**2
    lowest, worst = math.inf, 0.0
    for i in range(40):  # 40 ms: ~10 cycles of the (softened) oil column
        x = plant.advance(x, 0.0, i * DT, DT, 200)
        lowest = min(lowest, *plant.pressures(x))
        E = 0.5 * p.m * x[1] ** 2 + np.interp(x[0], xs, U)
        worst = max(worst, abs(E - E0) / E0)
        assert abs(x[0]) < 2e-3
    assert lowest >= FLOOR  # never below (the exponential reaches it in floating point)
    assert lowest < FLOOR + 0.1 * BAND  # it did cavitate
    assert worst < 1e-4, worst


def _temp_rig(tmp_path: Path, base: str, chambers_block: str, extra: str = "") -> Path:
    path = tmp_path / f"{base}_tmp.yaml"
    path.write_text(
        f"extends: {RIGS / (base + '.yaml')}\nname: {base}_tmp\nsimulation:\n"
        f"  integrator: rk4\n  max_step_s: 2.5e-4\n  chambers: {chambers_block}\n{extra}"
    )
    return path


CASE_RIGS = {
    "case1": "sim_rig_b_c5_uncertain",
    "case2": "sim_rig_b_c5_load",
    "case3": "sim_rig_b_c5_combined",
    "case4": "sim_rig_b_c5_combined",
    "case5": "sim_rig_b_c5_combined",
    "case6": "sim_rig_b_c5_noise",
}


@pytest.mark.parametrize("case", sorted(CASE_RIGS))
def test_chapter_5_cases_keep_pressures_in_floor_to_ps(
    case: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Each chapter 5 case on its rig with a chambers block added (a temp rig file; case 6's
    with the stock broken-wire rule), its own controller and reference, 3 s (the first
    transition of the 4 s near-rectangular reference and its settling): every cycle's PA and
    PB within [floor, Ps], the run completes (case 6: no broken-wire trip), and the truth's x3
    is PA - PB."""
    stock = "safety:\n  broken_wire: {cycles: 1, action: stop}\n" if case == "case6" else ""
    rig_path = _temp_rig(tmp_path, CASE_RIGS[case], "{cavitation_floor_pa: 1.0e4}", stock)
    experiment, exp_path = load_experiment(CASES / f"{case}.yaml")
    plan = plan_run(experiment, exp_path, load_rig(rig_path), out_dir=tmp_path)
    seen: list[tuple[float, ...]] = []
    truth = SimTarget.truth

    def recording(self: SimTarget) -> tuple[float, ...]:
        values = truth(self)
        seen.append(values)
        return values

    monkeypatch.setattr(SimTarget, "truth", recording)
    result = execute_unlogged(plan, seed=0, duration_s=3.0)
    assert result.status == "completed", result.stop_reason
    rows = np.array(seen)
    ia, ib, i3 = (CHAMBER_TRUTH_KEYS.index(k) for k in ("p_a", "p_b", "x3"))
    assert len(rows) >= 3000
    ps = rig_b_params().Ps
    for col in (ia, ib):
        assert rows[:, col].min() >= FLOOR
        assert rows[:, col].max() <= ps
    assert np.array_equal(rows[:, i3], rows[:, ia] - rows[:, ib])


# --------------------------------------------------------------------------- 4. configuration


def test_rig_files_select_the_plant(tmp_path: Path) -> None:
    """No chambers block: (2.39) as before; the _2ch rigs: the two-chamber plant with Vt/2
    volumes; case 6's keeps the stock broken-wire rule that sim_rig_b_c5_noise relaxes."""
    assert load_rig(RIGS / "sim_rig_b_c5_noise.yaml").simulation.chambers is None
    rig = load_rig(RIGS / "sim_rig_b_c5_noise_2ch.yaml")
    c = rig.simulation.chamber_params()
    assert c is not None and c.VA0 == c.VB0 == VT / 2 and c.area_ratio == 1.0
    assert rig.config.safety.broken_wire.action == "stop"
    for name in ("uncertain", "load", "combined"):
        assert load_rig(RIGS / f"sim_rig_b_c5_{name}_2ch.yaml").simulation.chambers is not None


@pytest.mark.parametrize(
    ("base", "integrator", "block", "needle"),
    [
        ("sim_rig_b_c5_load", "rk4", "{VA0: 1.0e-5}", "chambers.VA0"),  # empty at -43 mm
        ("sim_rig_b_c5_load", "etdrk4", "{}", "integrator: rk4"),
        ("sim_rig_b_c5_load", "rk4", "{area_ratio: 0}", "area_ratio"),
        ("sim_rig_a", "rk4", "{}", "plant.physical"),  # h1, h2, h3 alone: no Vt
    ],
)
def test_bad_chambers_blocks_are_refused(
    tmp_path: Path, base: str, integrator: str, block: str, needle: str
) -> None:
    path = tmp_path / "bad.yaml"
    path.write_text(
        f"extends: {RIGS / (base + '.yaml')}\nname: bad\nsimulation:\n"
        f"  integrator: {integrator}\n  max_step_s: 1.0e-5\n  chambers: {block}\n"
    )
    with pytest.raises(ConfigError, match="bad.yaml") as err:
        load_rig(path)
    assert needle in str(err.value)


def test_valve_dynamics_rig_a_matches_radau() -> None:
    """Rig A (valve dynamics on, wn = 950 rad/s) with chambers of a 1e-4 m^3 trapped volume,
    u = 8 sin(2 pi 2 t) mA for 0.2 s: 10 RK4 steps a period (sim_rig_a's 1e-4 s; the oil
    column's 5840 rad/s at centre x step = 0.58) vs Radau (rtol 1e-10) on the plant's own
    right-hand side (checked against the equations for rig B above; the spool rows are
    (2.39)'s). Bounds 5e-9 m, 100 Pa, 5e-12 m of spool: the measured errors (2.0e-9 m, 33 Pa,
    1.5e-12 m) with a 2.5-3x margin, and 10 -> 20 steps shrinks them 15-17x (asserted 8x..32x)
    as RK4's own error does."""
    p = dataclasses.replace(rig_a_params(), stroke_min_m=-0.026, stroke_max_m=0.026)
    plant = TwoChamberPlant(p, ChamberParams(Vt=1e-4, VA0=5e-5, VB0=5e-5))
    us = sine(200)
    y = np.array(plant.initial_state(), dtype=float)
    ref = [y.copy()]
    for i, u in enumerate(us):
        sol = solve_ivp(
            lambda t, y, u=u: np.array(plant.derivatives(t, y, u)),
            (i * DT, (i + 1) * DT),
            y,
            method="Radau",
            rtol=1e-10,
            atol=[1e-13, 1e-11, 1e-4, 1e-4, 1e-15, 1e-12],
        )
        assert sol.success, sol.message
        y = sol.y[:, -1].copy()
        ref.append(y)
    ref_a = np.array(ref)
    runs = {}
    for n in (10, 20):
        x = plant.initial_state()
        out = [x]
        for i, u in enumerate(us):
            x = plant.advance(x, u, i * DT, DT, n)
            out.append(x)
        runs[n] = np.abs(np.array(out) - ref_a).max(axis=0)
    e10, e20 = runs[10], runs[20]
    assert np.abs(ref_a[:, 0]).max() > 1e-3
    assert e10[0] < 5e-9 and e10[2] < 1e2 and e10[3] < 1e2 and e10[4] < 5e-12
    for i in (0, 2, 3, 4):
        assert 8.0 < e10[i] / e20[i] < 32.0, (i, e10, e20)


def test_a_supply_lost_below_the_cavitation_floor_trips_the_run(tmp_path: Path) -> None:
    """A pump that stops (Ps below the 1e4 Pa floor): the edges' flow reverses, the supply
    rule stops the run; never an internal error of the plant's own check."""
    import json

    from ehs_bench import cli

    exp = tmp_path / "loss.yaml"
    rig = Path(__file__).resolve().parents[1] / "configs" / "rigs" / "sim_rig_b_c5_noise_2ch.yaml"
    exp.write_text(
        "name: loss\n"
        f"rig: {rig}\n"
        "controller: {name: blf_hgdob}\n"
        "reference: {kind: sine, amplitude_m: 0.005, frequency_hz: 0.5}\n"
        "duration_s: 1.0\nrate_hz: 1000.0\n"
        "faults: [{kind: supply_loss, at_s: 0.3, fraction: 0.0005, ramp_s: 0}]\n"
    )
    code = cli.main(["run", str(exp), "--out", str(tmp_path), "--json"])
    assert code == cli.EXIT_TRIPPED
    (log,) = tmp_path.glob("*.mcap")
    from ehs_bench.logread import read_log

    summary = read_log(log).summary
    assert summary is not None and summary["status"] == "tripped"
    assert any("supply" in t["limit"] for t in summary["trips"]), json.dumps(summary["trips"])

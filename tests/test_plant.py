"""Tests of sim_target.plant: the EHS model (2.39) of Won (2015) and its two steppers, ETDRK4
(the default) and classical RK4.

The reference right-hand side below is written again from the dissertation, on purpose
independently of Plant.derivatives and of the inlined steppers, so that the comparison
against scipy's Radau checks the hand-written integrators against the equations themselves;
the end-stop reference locates each contact and release as a solve_ivp event instead of
clamping after a step.

Step counts are the rig files' (configs/rigs/*.yaml, max_step_s at 1 kHz): rig A 2 ETDRK4
steps a period (sim_rig_a) where RK4 took 10, rig A chapter 4 (no valve dynamics) 5 where RK4
took 40, with chapter 4's rotational load 20 where RK4 took 40, rig B 2 where RK4 took 4.
"As accurate" below means against Radau, in the same test, at those counts.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from ehs_bench.config import ConfigError, load_rig
from sim_target.plant import (
    ConstantLoad,
    Integrator,
    Plant,
    PlantParams,
    RotationalLoad,
    ScheduledLoad,
    State,
    rig_a_params,
    rig_b_params,
)

DT = 1e-3  # 1 kHz control period, both rigs
ATOL = [1e-12, 1e-10, 1e-2, 1e-12, 1e-9]  # per state: m, m/s, Pa, m, m/s


Load = float | RotationalLoad  # a constant FL [N], or chapter 4's joint


def load_4_4(FL: Load, x1: float, x2: float) -> float:
    """FL [N]: the constant, or d = mL sin(r x1) + a tanh(x2/v_s) of (4.4) (sgn smoothed)."""
    if isinstance(FL, RotationalLoad):
        return FL.amplitude_N * math.sin(FL.spatial_rad_per_m * x1) + FL.coulomb_N * math.tanh(
            x2 / FL.smoothing_mps
        )
    return FL


def rhs_2_39(p: PlantParams, FL: Load, t: float, y: np.ndarray, u: float) -> np.ndarray:
    """(2.39) with smoothed Coulomb friction, the load FL, real-valued orifice term."""
    x1, x2, x3, x4, x5 = y
    if not p.valve_dynamics:
        x4 = p.kv * u  # (4.1)/(5.1)
    FF = p.coulomb_N * np.tanh(x2 / p.friction_smoothing_mps)
    FL = load_4_4(FL, x1, x2)
    dp = p.Ps - np.sign(x4) * x3
    Q = np.sign(dp) * np.sqrt(abs(dp)) * x4
    out = np.zeros(5)
    out[0] = x2
    out[1] = (-p.k * x1 - p.b * x2 + p.Ap * x3 - FF - FL) / p.m
    out[2] = -p.h1 * x2 - p.h2 * x3 + p.h3 * Q
    if p.valve_dynamics:
        out[3] = x5
        out[4] = -(p.wn**2) * x4 - 2 * p.zeta * p.wn * x5 + p.wn**2 * p.kv * u
    return out


def jac_2_39(p: PlantParams, t: float, y: np.ndarray, u: float, FL: Load = 0.0) -> np.ndarray:
    """The Jacobian of `rhs_2_39` by hand (Radau's Newton iterations; a numerical one costs
    five more right-hand sides per evaluation). The orifice term's derivative is taken away
    from dp = 0 and x4 = 0, where its sign switches."""
    x1, x2, x3, x4, x5 = y
    if not p.valve_dynamics:
        x4 = p.kv * u
    J = np.zeros((5, 5))
    J[0, 1] = 1.0
    J[1, 0] = -p.k / p.m
    sech2 = 1.0 - np.tanh(x2 / p.friction_smoothing_mps) ** 2
    J[1, 1] = (-p.b - p.coulomb_N / p.friction_smoothing_mps * sech2) / p.m
    if isinstance(FL, RotationalLoad):  # d(4.4)/dx1, d(4.4)/dx2
        r, vs = FL.spatial_rad_per_m, FL.smoothing_mps
        J[1, 0] -= FL.amplitude_N * r * math.cos(r * x1) / p.m
        J[1, 1] -= FL.coulomb_N / vs * (1.0 - math.tanh(x2 / vs) ** 2) / p.m
    J[1, 2] = p.Ap / p.m
    dp = p.Ps - np.sign(x4) * x3
    root = np.sqrt(abs(dp))
    J[2, 1] = -p.h1
    J[2, 2] = -p.h2 - (p.h3 * abs(x4) / (2.0 * root) if root > 0 else 0.0)
    if p.valve_dynamics:
        J[2, 3] = p.h3 * np.sign(dp) * root
        J[3, 4] = 1.0
        J[4, 3] = -(p.wn**2)
        J[4, 4] = -2 * p.zeta * p.wn
    return J


CH4_LOAD = RotationalLoad(294.0, 62.83, 20.0, 1e-3)  # section 4.6.1, sim_rig_a_ch4_load.yaml


def test_the_hand_jacobian_is_the_rhs_derivative() -> None:
    """Against central differences, at states on both sides of the orifice switch."""
    for p, FL in ((rig_a_params(), 0.0), (rig_b_params(), 0.0), (rig_a_params(), CH4_LOAD)):
        for y, u in (
            (np.array([1e-3, 0.01, 2e6, 1e-4, 0.1]), 3.0),
            (np.array([-2e-3, -0.02, -3e6, -2e-4, -0.2]), -5.0),
        ):
            J = jac_2_39(p, 0.0, y, u, FL)
            for j in range(5):
                h = 1e-6 * max(abs(y[j]), 1e-6)
                e = np.zeros(5)
                e[j] = h
                num = (rhs_2_39(p, FL, 0.0, y + e, u) - rhs_2_39(p, FL, 0.0, y - e, u)) / (2 * h)
                assert np.allclose(J[:, j], num, rtol=1e-5, atol=1e-8 * np.abs(num).max()), j


def current_profile(n: int) -> list[float]:
    """u = 8 sin(2 pi 2 t) mA sampled at 1 kHz (zero-order hold): both flow directions."""
    return [8.0 * math.sin(2.0 * math.pi * 2.0 * i * DT) for i in range(n)]


def radau_reference(p: PlantParams, FL: Load, us: list[float]) -> np.ndarray:
    """solve_ivp(Radau) sample by sample with u constant in each sample (ZOH)."""
    x = np.zeros(5)
    out = [x.copy()]
    for i, u in enumerate(us):
        sol = solve_ivp(
            lambda t, y, u=u: rhs_2_39(p, FL, t, y, u),
            (i * DT, (i + 1) * DT),
            x,
            method="Radau",
            jac=lambda t, y, u=u: jac_2_39(p, t, y, u, FL),
            rtol=1e-9,
            atol=ATOL,
        )
        assert sol.success, sol.message
        x = sol.y[:, -1].copy()
        if not p.valve_dynamics:
            x[3], x[4] = p.kv * u, 0.0
        out.append(x)
    return np.array(out)


def push_2_39(p: PlantParams, FL: Load, y: np.ndarray) -> float:
    """m x2' without the stop's contact force: the push that pins the piston (outward > 0
    at the top stop)."""
    FF = p.coulomb_N * math.tanh(y[1] / p.friction_smoothing_mps)
    return -p.k * y[0] - p.b * y[1] + p.Ap * y[2] - FF - load_4_4(FL, y[0], y[1])


def radau_with_stops(p: PlantParams, FL: Load, us: list[float], x0: float) -> np.ndarray:
    """Radau with the end stops resolved exactly: free flight until x1 reaches a stop (a
    terminal event), then x1 at the stop, x2 = 0 (inelastic) and only x3 (and the spool)
    moving while the push is outward, until it turns inward (another event). Loose
    tolerances: in deadhead sqrt(Ps - x3) has an infinite slope, which costs Radau many steps
    at tighter ones; the comparisons below need far less."""
    atol = [1e-12, 1e-10, 1e-1, 1e-12, 1e-9]
    x, mode = np.array([x0, 0.0, 0.0, 0.0, 0.0]), 0  # 0 free, +1/-1 on the top/bottom stop
    out = [x.copy()]

    def top(t: float, y: np.ndarray) -> float:
        return y[0] - p.stroke_max_m

    def bottom(t: float, y: np.ndarray) -> float:
        return y[0] - p.stroke_min_m

    top.terminal, top.direction = True, 1  # type: ignore[attr-defined]
    bottom.terminal, bottom.direction = True, -1  # type: ignore[attr-defined]
    for i, u in enumerate(us):
        t0, t1 = i * DT, (i + 1) * DT
        while t0 < t1:
            s = mode

            def f(t: float, y: np.ndarray, u: float = u, s: int = s) -> np.ndarray:
                d = rhs_2_39(p, FL, t, y, u)
                if s:
                    d[0] = d[1] = 0.0
                return d

            def release(t: float, y: np.ndarray, s: int = s) -> float:
                return s * push_2_39(p, FL, y)

            def jac(t: float, y: np.ndarray, u: float = u, s: int = s) -> np.ndarray:
                J = jac_2_39(p, t, y, u, FL)
                if s:
                    J[0:2, :] = 0.0
                return J

            release.terminal, release.direction = True, -1  # type: ignore[attr-defined]
            sol = solve_ivp(
                f, (t0, t1), x, method="Radau", jac=jac, rtol=1e-8, atol=atol,
                events=[release] if mode else [top, bottom],
            )  # fmt: skip
            assert sol.success, sol.message
            x = sol.y[:, -1].copy()
            t0 = t1
            if sol.status == 1:  # an event ended the interval early
                t0 = sol.t[-1]
                if mode:
                    mode = 0
                else:
                    mode = 1 if len(sol.t_events[0]) else -1
                    x[0] = p.stroke_max_m if mode == 1 else p.stroke_min_m
                    x[1] = 0.0
                    if mode * push_2_39(p, FL, x) <= 0.0:
                        mode = 0  # arrived, but not pushed on: stays free
        if not p.valve_dynamics:
            x[3], x[4] = p.kv * u, 0.0
        out.append(x)
    return np.array(out)


def run(plant: Plant, us: list[float], substeps: int, x0: float = 0.0) -> np.ndarray:
    """The plant's trajectory, sample by sample, under the ZOH currents us."""
    x = plant.initial_state(x0)
    out = [x]
    for i, u in enumerate(us):
        x = plant.advance(x, u, i * DT, DT, substeps)
        out.append(x)
    return np.array(out)


def rk4_run(plant: Plant, us: list[float], substeps: int) -> np.ndarray:
    """`run` with classical RK4 (the plant rebuilt with integrator="rk4")."""
    return run(Plant(plant.params, plant.load, "rk4"), us, substeps)


def hydraulic_omega(p: PlantParams) -> float:
    """Undamped natural frequency of the piston/oil-column mode, sqrt((h1 Ap + k)/m)."""
    return math.sqrt((p.h1 * p.Ap + p.k) / p.m)


# --------------------------------------------------------------------------- 1. accuracy


def rough_profile(n: int) -> list[float]:
    """`current_profile` plus a uniform +-1 mA step every sample (seeded): the per-cycle
    current steps of a closed loop, which ring the oil column as a controller's do."""
    rng = np.random.default_rng(0)
    return [v + rng.uniform(-1.0, 1.0) for v in current_profile(n)]


def max_errors(runs: dict[str, np.ndarray], key: str) -> np.ndarray:
    """max |run - Radau| over the samples, per state."""
    return np.abs(runs[key] - runs["ref"]).max(axis=0)


@pytest.fixture(scope="module")
def rig_a_runs() -> dict[str, np.ndarray]:
    p = rig_a_params()
    us = current_profile(500)  # 0.5 s = one full period of the 2 Hz current
    runs = {"ref": radau_reference(p, 0.0, us), "u": np.array(us)}
    for n in (4, 8, 10, 16):
        runs[f"rk4/{n}"] = run(Plant(p, None, "rk4"), us, n)
    for n in (1, 2, 4):
        runs[f"etdrk4/{n}"] = run(Plant(p), us, n)
    return runs


def test_rig_a_rk4_matches_radau(rig_a_runs: dict[str, np.ndarray]) -> None:
    """Rig A, valve dynamics on, dt = 1 ms, 4 RK4 substeps vs Radau.

    Bounds: |x1 err| < 5e-8 m and |x3 err| < 2e3 Pa (measured 2.5e-8 m and 8.0e2 Pa).
    Why: RK4's global error is C h^4 in the asymptotic regime; doubling the substeps
    8 -> 16 shrinks the error about 16x (asserted below, measured 11.8x on x1 and 13.3x
    on x3), which fixes C and predicts e(4) ~ 256 e(16) ~ 1.5e-7 m / 4.5 kPa. At 4
    substeps the run is *not* yet asymptotic: the oil-column mode sqrt((h1 Ap + k)/m)
    = 5836 rad/s (929 Hz) sits at omega*h = 1.46, where RK4 (|R(i 1.46)| = 0.950 per
    step) adds ~207 1/s of numerical damping to the lightly damped ringing excited by
    each ZOH step, so its error saturates at the ringing amplitude and 4 -> 8 only
    gains ~3.5x (asserted > 2.5x). The measured e(4) lies below the asymptotic estimate;
    the bounds are the measured error with a 2x margin, and both are far below what
    matters on rig A: the 16-bit position LSB over +-26 mm is 0.8 um, and 2 kPa is
    1e-4 Ps. The Radau reference itself agrees with 256-substep RK4 to 6e-14 m, so it
    does not limit these comparisons.
    """
    ref = rig_a_runs["ref"]
    p = rig_a_params()
    # the case exercises both flow directions and stays inside the stroke and below Ps
    assert ref[:, 3].min() < -5e-5 and ref[:, 3].max() > 5e-5
    assert np.abs(ref[:, 0]).max() < 0.8 * p.stroke_max_m
    assert np.abs(ref[:, 2]).max() < 0.8 * p.Ps

    err = {n: max_errors(rig_a_runs, f"rk4/{n}") for n in (4, 8, 16)}
    assert err[4][0] < 5e-8
    assert err[4][2] < 2e3
    for i in (0, 2):  # x1, x3
        assert 10.0 < err[8][i] / err[16][i] < 22.0  # fourth order (16x)
        assert err[4][i] / err[8][i] > 2.5  # pre-asymptotic, see docstring
        assert err[4][i] < 256.0 * err[16][i]  # below the asymptotic estimate


def test_rig_a_etdrk4_matches_radau(rig_a_runs: dict[str, np.ndarray]) -> None:
    """Rig A, valve dynamics on, 2 ETDRK4 steps a period (sim_rig_a's max_step_s 5e-4 s) vs
    Radau: as accurate as RK4 at the 10 substeps (1e-4 s) that rig file used before.

    Bounds: |x1 err| < 1.1e-8 m, |x3 err| < 3e2 Pa (measured 5.3e-9 m, 131 Pa; RK4 at 10
    substeps 3.3e-9 m, 106 Pa), and each within 2x of RK4-10's (measured 1.6x, 1.2x; on the
    rough current of the next test ETDRK4 is the better of the two). Why 2 steps suffice:
    the linear part, the oil column at omega*h = 2.9 a step, is integrated exactly, so what
    is left is N (the orifice flow h3 sqrt(dp) x4, varying with the ringing), and RK4's
    numerical damping is gone. One step a period (omega*h = 5.8) does not resolve N's
    variation: its error is above the RK4-4 bounds of the test above (asserted). 2 -> 4
    steps gains ~4x (asserted > 3x), short of the asymptotic 16x: N has a kink where the
    spool crosses zero (sgn(x4) x3 under the root), which caps the order of the steps
    around each crossing.
    """
    e = {n: max_errors(rig_a_runs, f"etdrk4/{n}") for n in (1, 2, 4)}
    rk10 = max_errors(rig_a_runs, "rk4/10")
    assert e[2][0] < 1.1e-8
    assert e[2][2] < 3e2
    assert e[2][0] < 2.0 * rk10[0] and e[2][2] < 2.0 * rk10[2]
    assert e[1][0] > 5e-8 or e[1][2] > 2e3  # one step a period is not enough
    for i in (0, 2):
        assert e[2][i] / e[4][i] > 3.0
    # the spool's second-order dynamics are integrated exactly: only rounding is left
    assert e[2][3] < 1e-12 and e[2][3] < 1e-2 * rk10[3]


def test_etdrk4_is_exact_on_the_linear_part() -> None:
    """With the spool centred (x4 = x5 = 0, u = 0: no orifice flow), no friction and no load,
    (2.39) is linear, x' = L x, and ETDRK4 integrates it exactly at any step: a 1 MPa
    pressure step rings in the oil column at sqrt((h1 Ap + k)/m) = 5836 rad/s, damped only
    by the leakage (h2/2 ~ 1 1/s). Against the eigen-solution (numpy, in scaled coordinates:
    independent of the plant's matrix exponential) ETDRK4 at 1 and 2 steps a period agrees
    to 1e-9 of the amplitude over 0.2 s; RK4 at 4 substeps (omega*h = 1.46) damps the same
    ringing numerically by ~200 1/s, so by 0.2 s almost nothing of it is left (asserted:
    more than half the amplitude lost), and at 10 substeps (2.6 1/s) it loses ~40 %."""
    p = rig_a_params()
    x0 = np.array([0.0, 0.0, 1e6, 0.0, 0.0])
    n = 200
    w = hydraulic_omega(p)
    L = np.array([[0.0, 1.0, 0.0], [-p.k / p.m, -p.b / p.m, p.Ap / p.m], [0.0, -p.h1, -p.h2]])
    S = np.diag([1.0, w, w * w * p.m / p.Ap])  # states of comparable size
    lam, V = np.linalg.eig(np.linalg.solve(S, L @ S))
    c = np.linalg.solve(V, np.linalg.solve(S, x0[:3]))
    exact = np.array([(S @ V @ (np.exp(lam * k * DT) * c)).real for k in range(n + 1)])
    amp = np.abs(exact[:, 2]).max()
    assert np.abs(exact[-100:, 2]).max() > 0.5 * amp  # hardly damped by the model itself

    def traj(integrator: Integrator, substeps: int) -> np.ndarray:
        plant = Plant(p, None, integrator)
        x: State = (0.0, 0.0, 1e6, 0.0, 0.0)  # x0
        out = [x]
        for k in range(n):
            x = plant.advance(x, 0.0, k * DT, DT, substeps)
            out.append(x)
        return np.array(out)

    for substeps in (1, 2):
        got = traj("etdrk4", substeps)
        assert np.abs(got[:, 2] - exact[:, 2]).max() < 1e-9 * amp
        assert np.all(got[:, 3:] == 0.0)
    assert np.abs(traj("rk4", 4)[-100:, 2]).max() < 0.5 * np.abs(exact[-100:, 2]).max()
    assert np.abs(traj("rk4", 10)[-100:, 2]).max() < 0.8 * np.abs(exact[-100:, 2]).max()


@pytest.fixture(scope="module")
def rough_runs() -> dict[str, dict[str, np.ndarray]]:
    """Rig A with and without valve dynamics (chapters 3 and 4: k = 0, x4 = kv u) under the
    rough current, RK4 and ETDRK4 at the rig files' old and new steps and around them."""
    out = {}
    for name, p, counts in (
        ("valve", rig_a_params(), {"rk4": (10,), "etdrk4": (2, 3)}),
        ("ch4", rig_a_params(k=0.0, valve_dynamics=False), {"rk4": (40,), "etdrk4": (4, 5, 8)}),
    ):
        us = rough_profile(300)
        runs = {"ref": radau_reference(p, 0.0, us)}
        for integrator, ns in counts.items():
            for n in ns:
                runs[f"{integrator}/{n}"] = run(Plant(p, None, integrator), us, n)  # type: ignore[arg-type]
        out[name] = runs
    return out


def test_rough_current_rig_a_etdrk4_matches_rk4(
    rough_runs: dict[str, dict[str, np.ndarray]],
) -> None:
    """Closed-loop-like current (a +-1 mA step each sample on the sine): the ZOH steps ring
    the oil column every period, the hardest case for a long step.

    With valve dynamics (sim_rig_a): ETDRK4 at 2 steps vs RK4 at its old 10: |x1 err| within
    1.2x and |x3 err| below RK4's (measured 3.6e-8 vs 3.5e-8 m, 9.3e2 vs 1.1e3 Pa); 3 steps
    would beat it on all (measured 1.6e-8 m, 3.1e2 Pa). Without (sim_rig_a_ch4, where RK4
    took 40 steps, 2.5e-5 s, for its numerical damping): ETDRK4 at 5 steps (2e-4 s) matches
    RK4-40 (measured 3.5e-9 vs 3.5e-9 m, 116 vs 114 Pa: asserted within 1.3x), 4 steps do not
    (2.4x), 8 steps are 6x better. Bounds: the measured errors with a 2x margin."""
    v, c = rough_runs["valve"], rough_runs["ch4"]
    ev, rk10 = max_errors(v, "etdrk4/2"), max_errors(v, "rk4/10")
    assert ev[0] < 1.2 * rk10[0] and ev[2] < rk10[2]
    assert ev[0] < 7e-8 and ev[2] < 2e3
    assert np.all(max_errors(v, "etdrk4/3")[[0, 2]] < rk10[[0, 2]])
    ec, rk40 = max_errors(c, "etdrk4/5"), max_errors(c, "rk4/40")
    assert ec[0] < 1.3 * rk40[0] and ec[2] < 1.3 * rk40[2]
    assert ec[0] < 7e-9 and ec[2] < 2.5e2
    assert max_errors(c, "etdrk4/4")[0] > 1.5 * rk40[0]
    assert np.all(max_errors(c, "etdrk4/8")[[0, 2]] < 0.5 * rk40[[0, 2]])


@pytest.fixture(scope="module")
def rig_b_runs() -> dict[str, np.ndarray]:
    p = dataclasses.replace(rig_b_params(), coulomb_N=1.0)
    FL = -600.0  # C5-2 style constant load
    us = current_profile(500)
    runs = {"ref": radau_reference(p, FL, us)}
    for n in (2, 4):
        runs[f"rk4/{n}"] = run(Plant(p, ConstantLoad(FL), "rk4"), us, n)
    for n in (1, 2):
        runs[f"etdrk4/{n}"] = run(Plant(p, ConstantLoad(FL)), us, n)
    return runs


def test_rig_b_rk4_matches_radau(rig_b_runs: dict[str, np.ndarray]) -> None:
    """Rig B, valve dynamics off (x4 = kv u), Fc = 1 N tanh-smoothed, FL = -600 N,
    dt = 1 ms, 2 RK4 substeps vs Radau.

    Bounds: |x1 err| < 1.5e-6 m and |x3 err| < 1e5 Pa (measured 7.6e-7 m, 4.2e4 Pa).
    Why: here 2 substeps are already asymptotic (oil-column mode 1640 rad/s, omega*h =
    0.82): 2 -> 4 substeps shrinks the error ~16x (asserted 10x..25x, measured 18x),
    and the Richardson estimate (16/15)|y(2) - y(4)|, which uses no reference at all,
    predicts the measured error within 15 % (asserted). Bounds = measured with a 2x
    margin. In context: the 12-bit LSB over +-43 mm is 21 um; 42 kPa is just under
    the chapter 5 pressure noise |x3n| < 5e4 Pa -- use 4 substeps (error 2.4 kPa,
    ~2x the cost) if pressure fidelity matters. (Further halving is not asymptotic:
    the tanh friction with v_s = 1 mm/s resolves sub-0.1 ms reversals at start-up.)
    """
    ref = rig_b_runs["ref"]
    assert np.abs(ref[:, 0]).max() < 0.043 * 0.8
    e2 = max_errors(rig_b_runs, "rk4/2")
    e4 = max_errors(rig_b_runs, "rk4/4")
    richardson = 16.0 / 15.0 * np.abs(rig_b_runs["rk4/2"] - rig_b_runs["rk4/4"]).max(axis=0)
    assert e2[0] < 1.5e-6
    assert e2[2] < 1e5
    for i in (0, 2):
        assert 10.0 < e2[i] / e4[i] < 25.0
        assert richardson[i] == pytest.approx(e2[i], rel=0.15)
    # valve dynamics off: the returned spool is algebraic
    assert np.all(rig_b_runs["rk4/2"][1:, 4] == 0.0)


def test_rig_b_etdrk4_matches_radau(rig_b_runs: dict[str, np.ndarray]) -> None:
    """The same rig B case, 2 ETDRK4 steps a period (sim_rig_b's max_step_s 5e-4 s) vs Radau:
    more accurate than RK4 at the 4 substeps (2.5e-4 s) that rig file used before.

    Bounds: |x1 err| < 1.1e-8 m, |x3 err| < 6e2 Pa (measured 5.4e-9 m and 3.0e2 Pa, RK4-4
    4.2e-8 m and 2.4e3 Pa; asserted below RK4-4's). One step a period is about as accurate
    as RK4-4 here (measured 2.6e-8 m, 1.5e3 Pa) but not on the rough current (9.8e-8 vs
    7.6e-8 m), so the rig file takes two."""
    e1, e2 = max_errors(rig_b_runs, "etdrk4/1"), max_errors(rig_b_runs, "etdrk4/2")
    rk4 = max_errors(rig_b_runs, "rk4/4")
    assert e2[0] < 1.1e-8 and e2[2] < 6e2
    assert e2[0] < rk4[0] and e2[2] < rk4[2]
    assert e1[0] > e2[0] and e1[2] > e2[2]
    assert np.all(
        rig_b_runs["etdrk4/2"][1:, 3] == rig_b_params().kv * np.array(current_profile(500))
    )
    assert np.all(rig_b_runs["etdrk4/2"][1:, 4] == 0.0)


@pytest.fixture(scope="module")
def ch4_load_runs() -> dict[str, np.ndarray]:
    p = rig_a_params(k=0.0, valve_dynamics=False)
    us = current_profile(300)
    runs = {"ref": radau_reference(p, CH4_LOAD, us)}
    for integrator, n in (("rk4", 40), ("etdrk4", 20), ("etdrk4", 40)):
        runs[f"{integrator}/{n}"] = run(Plant(p, CH4_LOAD, integrator), us, n)  # type: ignore[arg-type]
    return runs


def test_ch4_rotational_load_matches_radau(ch4_load_runs: dict[str, np.ndarray]) -> None:
    """Rig A, chapter 4 plant with the rotational joint d = 294 sin(62.83 x1) + 20 tanh(x2/v_s)
    (4.4), v_s = 1 mm/s, vs Radau: ETDRK4 at sim_rig_a_ch4_load's 20 steps a period (5e-5 s)
    against RK4 at the 40 (2.5e-5 s) used before.

    Both integrators step the load explicitly, and its tanh is a viscous stiffness a/(v_s m)
    = 4e4 1/s at each velocity reversal, so the step must keep h * 4e4 <= 2 (20 steps) either
    way; the oil column that RK4 also had to resolve is exact in ETDRK4. Bounds: ETDRK4-20
    |x1 err| < 5e-11 m, |x3 err| < 1.5 Pa (measured 2.4e-11 m, 0.76 Pa; RK4-40 1.6e-10 m,
    5.2 Pa: asserted ETDRK4-20 below it), ETDRK4-40 a further 10x down (measured 18x)."""
    ref = ch4_load_runs["ref"]
    assert np.abs(ref[:, 1]).max() > 50.0 * CH4_LOAD.smoothing_mps  # well through the tanh
    e20, e40 = max_errors(ch4_load_runs, "etdrk4/20"), max_errors(ch4_load_runs, "etdrk4/40")
    rk40 = max_errors(ch4_load_runs, "rk4/40")
    assert e20[0] < 5e-11 and e20[2] < 1.5
    assert e20[0] < rk40[0] and e20[2] < rk40[2]
    assert e40[0] < 0.1 * e20[0] and e40[2] < 0.1 * e20[2]


def test_derivatives_match_reference_rhs() -> None:
    """Plant.derivatives is (2.39), including reverse flow when |x3| > Ps."""
    rng = np.random.default_rng(1)
    for p in (rig_a_params(), dataclasses.replace(rig_b_params(), coulomb_N=3.0)):
        plant = Plant(p, ConstantLoad(123.0))
        for _ in range(200):
            x = (
                rng.uniform(-0.02, 0.02),
                rng.uniform(-0.3, 0.3),
                rng.uniform(-1.5, 1.5) * p.Ps,
                rng.uniform(-3e-4, 3e-4),
                rng.uniform(-0.5, 0.5),
            )
            u = rng.uniform(-20, 20)
            got = plant.derivatives(0.0, x, u)
            assert all(isinstance(v, float) for v in got)
            np.testing.assert_allclose(
                got, rhs_2_39(p, 123.0, 0.0, np.array(x), u), rtol=1e-12, atol=1e-12
            )


def test_reverse_flow_when_load_pressure_exceeds_supply() -> None:
    """With x3 > Ps and the spool open (x4 > 0), oil flows back: the orifice term is
    -sqrt(x3 - Ps) * x4, real and negative (the dissertation's sqrt would be complex)."""
    p = rig_a_params(k=0.0)
    plant = Plant(p)
    x4 = 1e-4
    d = plant.derivatives(0.0, (0.0, 0.0, 1.5 * p.Ps, x4, 0.0), 0.0)
    expected = -p.h2 * 1.5 * p.Ps - p.h3 * math.sqrt(0.5 * p.Ps) * x4
    assert d[2] == pytest.approx(expected, rel=1e-12)
    # spool centred: no flow whatever the pressure (sgn(0) = 0)
    d0 = plant.derivatives(0.0, (0.0, 0.0, 0.3 * p.Ps, 0.0, 0.0), 0.0)
    assert d0[2] == pytest.approx(-p.h2 * 0.3 * p.Ps, rel=1e-12)


def test_rig_a_substeps_vs_rk4_stability_limit() -> None:
    """RK4 is stable on the imaginary axis for |omega h| < 2 sqrt(2) = 2.83. Rig A's
    oil-column mode (5836 rad/s) needs >= 3 substeps at 1 kHz: 4 gives omega h = 1.46,
    2 gives 2.92 and the simulation blows up. Rig B (1640 rad/s) is fine with 2."""
    limit = 2.0 * math.sqrt(2.0)
    pa, pb = rig_a_params(), rig_b_params()
    assert hydraulic_omega(pa) * DT / 4 < 0.6 * limit
    assert hydraulic_omega(pb) * DT / 2 < 0.3 * limit
    assert hydraulic_omega(pa) * DT / 2 > limit
    x = rk4_run(Plant(pa), current_profile(200), 2)
    assert not np.all(np.abs(x[:, 2]) < 10 * pa.Ps)  # diverged
    # ETDRK4 has no such limit: its linear part, the oil column, is exact at any step
    x = run(Plant(pa), current_profile(200), 1)
    assert np.all(np.abs(x[:, 2]) < pa.Ps)


# --------------------------------------------------------------------------- 2. end stops


@pytest.mark.parametrize(
    ("params", "integrator", "substeps"),
    [
        (rig_a_params(k=0.0), "rk4", 4),
        (rig_b_params(), "rk4", 2),
        (rig_a_params(k=0.0), "etdrk4", 2),
        (rig_a_params(k=0.0, valve_dynamics=False), "etdrk4", 5),
        (rig_b_params(), "etdrk4", 2),
        (rig_b_params(), "etdrk4", 1),
    ],
    ids=["rigA-k0-valve-rk4", "rigB-rk4", "rigA-k0-valve", "rigA-ch4", "rigB", "rigB-1step"],
)
def test_end_stops_pin_the_piston(
    params: PlantParams, integrator: Integrator, substeps: int
) -> None:
    """Full current into each stop: x1 never leaves the stroke; while pinned x2 == 0
    and PL deadheads towards +-Ps. (Rig A with the ch. 3 spring cannot reach its stop:
    Ap Ps / k = 19 mm < 26 mm, hence k = 0.)

    Deadhead bound 3 % Ps: the true equilibrium Ps - x3 = (h2 Ps/(h3 x4))^2 is < 1 kPa,
    but sqrt(Ps - x3) has infinite slope there and the RK4 map settles into a
    period-2 orbit of size ~0.1 (h h3 x4)^2 (0.02 MPa rig A, 0.2-0.35 MPa rig B at 20 mA).
    ETDRK4's pinned steps (x3' = -h2 x3 + h3 sqrt(Ps - x3) x4 with the orifice explicit)
    face the same slope, at h/8 (ETD_CONTACT_REFINE), inside the same bound.
    """
    plant = Plant(params, None, integrator)
    x = plant.initial_state()
    lo, hi = params.stroke_min_m, params.stroke_max_m
    for u_ma, stop, sign in ((20.0, hi, 1.0), (-20.0, lo, -1.0)):
        pinned_since = None
        for i in range(800):
            x = plant.advance(x, u_ma, i * DT, DT, substeps)
            assert lo <= x[0] <= hi
            if x[0] == stop and pinned_since is None:
                pinned_since = i
            elif pinned_since is not None and i > pinned_since + 5:
                assert x[0] == stop
                assert x[1] == 0.0
        assert pinned_since is not None and pinned_since < 700
        assert 0.0 < params.Ps - sign * x[2] < 0.03 * params.Ps


def test_pinned_derivative_rule() -> None:
    """At a stop pushed outward the acceleration is zero; pulled inward it is not."""
    p = rig_b_params()
    plant = Plant(p)
    push = plant.derivatives(0.0, (p.stroke_max_m, 0.0, 1e6, 1e-4, 0.0), 5.0)
    pull = plant.derivatives(0.0, (p.stroke_max_m, 0.0, -1e6, -1e-4, 0.0), -5.0)
    assert push[1] == 0.0 and push[2] > 0.0
    assert pull[1] < 0.0


A_STOP_PHASES = [(12.0, 120), (-20.0, 250)]  # up into the top stop, then down into the bottom
STOP_CASES = {  # (params, x0, [(current mA, samples)], RK4 and ETDRK4 steps of the rig files)
    "rigA-valve": (dataclasses.replace(rig_a_params(k=0.0), b=2000.0), 0.015, A_STOP_PHASES, 10, 2),
    "rigA-ch4": (
        dataclasses.replace(rig_a_params(k=0.0, valve_dynamics=False), b=2000.0),
        0.015,
        A_STOP_PHASES,
        40,
        5,
    ),
    "rigB": (rig_b_params(), 0.03, [(20.0, 120), (-20.0, 560)], 4, 2),
}


@pytest.fixture(scope="module", params=list(STOP_CASES))
def stop_runs(request: pytest.FixtureRequest) -> tuple[str, dict[str, np.ndarray]]:
    params, x0, phases, n_rk4, n_etd = STOP_CASES[request.param]
    us = [u for u, n in phases for _ in range(n)]
    runs = {"ref": radau_with_stops(params, 0.0, us, x0)}
    runs["rk4"] = run(Plant(params, None, "rk4"), us, n_rk4, x0)
    runs["etdrk4"] = run(Plant(params), us, n_etd, x0)
    return request.param, runs


STOP_BOUNDS = {  # ETDRK4's max |x1 err| [m] and |x3 err| away from contact [Pa]: measured x 2
    "rigA-valve": (1e-7, 1.2e4),  # measured 4.5e-8 m, 5.6e3 Pa (RK4-10: 7.9e-8 m, 8.2e4 Pa)
    "rigA-ch4": (2e-9, 1.1e3),  # measured 9.1e-10 m, 5.5e2 Pa (RK4-40: 1.3e-9 m, 1.6e4 Pa)
    "rigB": (1.5e-7, 9e3),  # measured 7.1e-8 m, 4.3e3 Pa (RK4-4: 7.0e-7 m, 5.0e4 Pa)
}


def test_end_stop_contact_matches_radau(stop_runs: tuple[str, dict[str, np.ndarray]]) -> None:
    """Into the top stop, pinned there, released by the reversed current, across the stroke
    into the bottom stop and pinned again, against Radau with every contact and release an
    event (`radau_with_stops`): ETDRK4 at the rig files' steps closer than RK4 at its old ones
    in x1, x2 and x3 (asserted), rigs A (with and without valve dynamics) and B.

    Both clamp the piston after a step, so a contact inside a step lets the piston overshoot
    and the oil column leak for the rest of it: the pressure just after contact is off by up
    to h1 v h_c (h_c: the step containing the contact, ETDRK4's h/64, RK4's h), tens of kPa for
    a few ms on top of a jump of MPa; so x3 is compared from 5 ms after each contact, x1 and x2
    everywhere. Release: on rig A the reversed valve drops the pinned pressure by ~1e10 Pa/s;
    ETDRK4 resolves it to h/64 (at h/8 its x1 error was 8.9e-7 m, 11x RK4's, from releasing
    late). Rig A has b = 2000 N s/m here: with k = b = 0 the piston arrives with x3 ~ 0, so the
    push at contact has no sign and the event-resolved reference chatters on the stop (Radau
    takes minutes); with b > 0 the push at contact is b v > 0.
    """
    name, runs = stop_runs
    params = STOP_CASES[name][0]
    ref = runs["ref"]
    top = np.flatnonzero(ref[:, 0] == params.stroke_max_m)
    bottom = np.flatnonzero(ref[:, 0] == params.stroke_min_m)
    assert len(top) > 20 and len(bottom) > 20  # the case pins the piston on both stops
    away = np.ones(len(ref), dtype=bool)
    for pinned in (top, bottom):
        away[pinned[0] : pinned[0] + 6] = False
    err = {k: np.abs(runs[k] - ref) for k in ("rk4", "etdrk4")}
    x1_bound, x3_bound = STOP_BOUNDS[name]
    assert err["etdrk4"][:, 0].max() < x1_bound
    assert err["etdrk4"][away, 2].max() < x3_bound
    for i, rows in ((0, slice(None)), (1, slice(None)), (2, away)):
        assert err["etdrk4"][rows, i].max() < err["rk4"][rows, i].max()
    for k in ("rk4", "etdrk4"):  # while the reference is pinned (after 5 samples), so are both
        for pinned in (top, bottom):
            assert np.all(runs[k][pinned[5:], 0] == ref[pinned[5:], 0])
            assert np.all(runs[k][pinned[5:], 1] == 0.0)


# --------------------------------------------------------------------------- 3. physics


def steady_velocity(p: PlantParams, u: float, FL: float) -> tuple[float, float]:
    """Steady (x2, x3) with k = 0 from the equations, by hand:

    x2' = 0  ->  Ap x3 = b x2 + Fc tanh(x2/v_s) + FL              (force balance)
    x3' = 0  ->  h1 x2 + h2 x3 = h3 kv u sqrt(Ps - x3)  (u > 0)     (flow = motion + leak)
    Substituting x3(x2) leaves one scalar equation in x2, solved by bisection.
    """

    def x3_of(v: float) -> float:
        return (p.b * v + p.coulomb_N * math.tanh(v / p.friction_smoothing_mps) + FL) / p.Ap

    def residual(v: float) -> float:
        x3 = x3_of(v)
        return p.h1 * v + p.h2 * x3 - p.h3 * p.kv * u * math.sqrt(p.Ps - x3)

    v = brentq(residual, 0.0, 1.0, xtol=1e-15, rtol=1e-14)
    return v, x3_of(v)


@pytest.mark.parametrize("integrator", ["etdrk4", "rk4"])
@pytest.mark.parametrize(
    ("params", "FL", "substeps"),
    [
        (rig_a_params(k=0.0, valve_dynamics=False), 2000.0, 4),
        (dataclasses.replace(rig_b_params(), k=0.0, coulomb_N=1.0), -600.0, 2),
    ],
    ids=["rigA-k0-b0", "rigB-k0-friction"],
)
def test_constant_current_reaches_analytic_steady_velocity(
    params: PlantParams, FL: float, substeps: int, integrator: Integrator
) -> None:
    """A constant 5 mA gives a steady velocity that differs from the no-load value
    (h3/h1) sqrt(Ps) kv u: a resisting load (FL > 0) raises x3, leaving less pressure
    drop across the orifice, and the leakage h2 x3 eats flow; an aiding load (FL < 0,
    x3 < 0) does the opposite on both counts. The simulation must converge to the
    hand-derived steady state; the leakage term alone is > 100x the tolerance, so the
    test sees it. The stroke is widened: this is about the equations, not the stops."""
    p = dataclasses.replace(params, stroke_min_m=-10.0, stroke_max_m=10.0)
    u = 5.0
    v_ss, x3_ss = steady_velocity(p, u, FL)
    v_no_load = p.h3 / p.h1 * math.sqrt(p.Ps) * p.kv * u
    v_no_leak, _ = steady_velocity(dataclasses.replace(p, h2=0.0), u, FL)
    s = math.copysign(1.0, x3_ss)  # resisting load: slower; aiding load: faster
    assert s * v_ss < s * v_no_leak < s * v_no_load

    plant = Plant(p, ConstantLoad(FL), integrator)
    x = plant.initial_state()
    for i in range(2000):
        x = plant.advance(x, u, i * DT, DT, substeps)
    tol = 1e-6 * v_ss
    assert abs(x[1] - v_ss) < tol
    assert abs(x[2] - x3_ss) < 1e-6 * abs(x3_ss)
    assert abs(v_no_leak - v_ss) > 100 * tol


# --------------------------------------------------------------------------- 4. parameters


def test_from_physical_rig_b_numbers() -> None:
    """PAPER_NOTES section 2: h1 ~ 5.588e10, h2 ~ 3.857, h3 kv ~ 1.663e5 per mA, and
    sqrt(h1 Ap/m) ~ 1640 rad/s. h2 uses Ctl = Cil + Cel/2 (Cil + Cel would give 4.824)."""
    p = rig_b_params()
    assert p.h1 == pytest.approx(5.588e10, rel=2e-4)
    assert p.h2 == pytest.approx(3.857, rel=2e-4)
    assert p.h3 * p.kv == pytest.approx(1.663e5, rel=2e-4)
    assert p.h3 == pytest.approx(4 * 1.8e9 * 0.6 * 5.2e-3 / (6.2e-5 * math.sqrt(840)), rel=1e-12)
    assert math.sqrt(p.h1 * p.Ap / p.m) == pytest.approx(1640, rel=1e-3)
    assert (p.m, p.k, p.b, p.Ps, p.kv) == (10.0, 50.0, 1000.0, 12.0e6, 1.33e-5)
    assert not p.valve_dynamics
    assert (p.stroke_min_m, p.stroke_max_m) == (-0.043, 0.043)


def test_rig_a_h3_is_per_metre_of_spool() -> None:
    """PAPER_NOTES section 5: at 20 mA the no-load velocity is ~0.27 m/s."""
    p = rig_a_params()
    assert p.h3 / p.h1 * math.sqrt(p.Ps) * p.kv * 20.0 == pytest.approx(0.269, rel=1e-2)


def test_params_validation() -> None:
    with pytest.raises(ValueError, match="stroke_max_m"):
        dataclasses.replace(rig_b_params(), stroke_min_m=0.1, stroke_max_m=0.0)
    with pytest.raises(ValueError, match="wn"):
        dataclasses.replace(rig_b_params(), valve_dynamics=True)
    with pytest.raises(ValueError, match="m must be"):
        dataclasses.replace(rig_b_params(), m=0.0)


def test_initial_state_and_algebraic_spool() -> None:
    plant = Plant(rig_b_params())
    assert plant.initial_state(0.01) == (0.01, 0.0, 0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="outside the stroke"):
        plant.initial_state(0.1)
    for integrator in ("etdrk4", "rk4"):
        plant = Plant(rig_b_params(), None, integrator)
        x = plant.advance(plant.initial_state(), 3.0, 0.0, DT, 2)
        assert x[3] == 1.33e-5 * 3.0 and x[4] == 0.0
        with pytest.raises(ValueError, match="substeps"):
            plant.advance(x, 3.0, 0.0, DT, 0)
    with pytest.raises(ValueError, match="integrator must be one of etdrk4, rk4"):
        Plant(rig_b_params(), None, "euler")  # type: ignore[arg-type]


# --------------------------------------------------------------------------- 5. loads


def test_scheduled_load_step() -> None:
    load = ScheduledLoad(times_s=(1.0, 2.0, 4.0), forces_N=(10.0, -5.0, 7.0))
    assert load.interpolation == "step"
    cases = {0.0: 10.0, 1.0: 10.0, 1.5: 10.0, 2.0: -5.0, 3.999: -5.0, 4.0: 7.0, 99.0: 7.0}
    for t, f in cases.items():
        assert load.force(t, 0.0, 0.0) == f


def test_scheduled_load_linear() -> None:
    load = ScheduledLoad(
        times_s=[1.0, 2.0, 4.0], forces_N=[10.0, -5.0, 7.0], interpolation="linear"
    )
    assert load.times_s == (1.0, 2.0, 4.0)  # lists are stored as tuples
    for t in (0.0, 1.0, 1.25, 2.0, 3.0, 4.0, 5.0):
        assert load.force(t, 0.0, 0.0) == pytest.approx(np.interp(t, load.times_s, load.forces_N))
    single = ScheduledLoad(times_s=(0.5,), forces_N=(3.0,), interpolation="linear")
    assert single.force(0.0, 0, 0) == single.force(9.0, 0, 0) == 3.0


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"times_s": (), "forces_N": ()}, "at least one"),
        ({"times_s": (0.0, 1.0), "forces_N": (1.0,)}, "differ in length"),
        ({"times_s": (0.0, 1.0, 1.0), "forces_N": (1.0, 2.0, 3.0)}, "strictly increasing"),
        ({"times_s": (2.0, 1.0), "forces_N": (1.0, 2.0)}, "strictly increasing"),
        ({"times_s": (0.0,), "forces_N": (1.0,), "interpolation": "cubic"}, "interpolation"),
        ({"times_s": (0.0, math.nan), "forces_N": (1.0, 2.0)}, "finite"),
    ],
)
def test_scheduled_load_validation(kwargs: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        ScheduledLoad(**kwargs)


@pytest.mark.parametrize("integrator", ["etdrk4", "rk4"])
def test_time_varying_load_path_matches_constant_load(integrator: Integrator) -> None:
    """A one-point ScheduledLoad goes through the generic (called) load path and must
    give exactly what the folded ConstantLoad path gives (ETDRK4: its general step and its
    constant-N step do the same arithmetic in the same order); a step in FL moves the
    piston."""
    p = rig_b_params()
    us = current_profile(100)

    def traj(load: ConstantLoad | ScheduledLoad) -> np.ndarray:
        return run(Plant(p, load, integrator), us, 2)

    a = traj(ConstantLoad(-600.0))
    b = traj(ScheduledLoad(times_s=(0.0,), forces_N=(-600.0,)))
    np.testing.assert_array_equal(a, b)
    stepped = traj(ScheduledLoad(times_s=(0.0, 0.05), forces_N=(-600.0, 600.0)))
    # samples ending before 0.05 s are untouched; the one ending at 0.05 s sees the
    # new force in its last stage (step semantics: t >= 0.05 -> +600 N)
    np.testing.assert_array_equal(stepped[:50], a[:50])
    assert stepped[50][1] != a[50][1]
    assert stepped[-1][0] < a[-1][0]
    assert Plant(p).load_force(0.0, 0.0, 0.0) == 0.0
    assert Plant(p, ConstantLoad(5.0)).load_force(0.0, 0.0, 0.0) == 5.0


def test_friction_is_smoothed_coulomb() -> None:
    p = dataclasses.replace(rig_b_params(), coulomb_N=20.0, friction_smoothing_mps=1e-3)
    plant = Plant(p)
    assert plant.friction(0.0) == 0.0
    assert plant.friction(1e-3) == pytest.approx(20.0 * math.tanh(1.0))
    assert plant.friction(-0.1) == pytest.approx(-20.0, rel=1e-12)


# --------------------------------------------------------------------------- 6. config


RIGS = Path(__file__).resolve().parents[1] / "configs" / "rigs"


@pytest.mark.parametrize(
    ("rig", "lines", "message"),
    [
        # RK4 at sim_rig_a's ETDRK4 step: the oil column (5836 rad/s) x 5e-4 s = 2.9 > 2.5
        ("sim_rig_a.yaml", ["  integrator: rk4"], "too long for simulation.integrator rk4"),
        # the chapter-4 load's tanh (4e4 1/s) at sim_rig_a_ch4's 2e-4 s: explicit in ETDRK4 too
        ("sim_rig_a_ch4_load.yaml", ["  max_step_s: 2.0e-4"], "integrator etdrk4 on this plant"),
        ("sim_rig_a.yaml", ["  integrator: euler"], "integrator"),
    ],
)
def test_the_step_is_checked_for_the_integrator(
    tmp_path: Path, rig: str, lines: list[str], message: str
) -> None:
    """simulation.max_step_s is checked against the modes the chosen integrator steps
    explicitly: all of them for rk4, the friction and load terms for etdrk4."""
    path = tmp_path / "rig.yaml"
    path.write_text("\n".join([f"extends: {RIGS / rig}", "simulation:", *lines, ""]))
    with pytest.raises(ConfigError, match=message):
        load_rig(path)
    rk4 = tmp_path / "rk4.yaml"  # RK4 at its old step is accepted
    rk4.write_text(
        f"extends: {RIGS / 'sim_rig_a.yaml'}\n"
        "simulation:\n  integrator: rk4\n  max_step_s: 1.0e-4\n"
    )
    assert load_rig(rk4).simulation.integrator == "rk4"  # type: ignore[union-attr]

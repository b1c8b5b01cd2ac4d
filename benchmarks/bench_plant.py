"""Micro-benchmark of Plant.advance (one control cycle): ETDRK4 against RK4, and RK4 against a
plain numpy RK4.

Run: .venv/bin/python benchmarks/bench_plant.py [--rounds N]
For each rig file's plant (sim_rig_a, sim_rig_a_ch4, sim_rig_a_ch4_load, sim_rig_b) prints
microseconds per advance() of RK4 at the step the rig file used before and of ETDRK4 at its
step now (configs/rigs/*.yaml; tests/test_plant.py shows both as close to Radau), alternated
in one process for N rounds, the best of each, and their ratio; then RK4 against the same
integration written with numpy arrays (rig A 4 substeps, rig B 2). Target: >= 20,000
advance() calls per wall second (<= 50 us).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from sim_target.plant import (  # noqa: E402
    Integrator,
    LoadForce,
    Plant,
    PlantParams,
    RotationalLoad,
    rig_a_params,
    rig_b_params,
)

DT = 1e-3


def numpy_advance(
    p: PlantParams, x: np.ndarray, u: float, t: float, dt: float, substeps: int
) -> np.ndarray:
    """Straightforward numpy RK4 of (2.39) with the same ZOH, end stops and outputs."""

    def f(tt: float, y: np.ndarray) -> np.ndarray:
        x1, x2, x3, x4, x5 = y
        if not p.valve_dynamics:
            x4 = p.kv * u
        ff = p.coulomb_N * np.tanh(x2 / p.friction_smoothing_mps)
        dp = p.Ps - np.sign(x4) * x3
        dx = np.empty(5)
        dx[0] = x2
        dx[1] = (-p.k * x1 - p.b * x2 + p.Ap * x3 - ff) / p.m
        dx[2] = -p.h1 * x2 - p.h2 * x3 + p.h3 * np.sign(dp) * np.sqrt(np.abs(dp)) * x4
        if p.valve_dynamics:
            dx[3] = x5
            dx[4] = -(p.wn**2) * x4 - 2.0 * p.zeta * p.wn * x5 + p.wn**2 * p.kv * u
        else:
            dx[3] = dx[4] = 0.0
        return dx

    h = dt / substeps
    for i in range(substeps):
        ti = t + i * h
        k1 = f(ti, x)
        k2 = f(ti + h / 2, x + h / 2 * k1)
        k3 = f(ti + h / 2, x + h / 2 * k2)
        k4 = f(ti + h, x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        if x[0] > p.stroke_max_m:
            x[0] = p.stroke_max_m
            x[1] = min(x[1], 0.0)
        elif x[0] < p.stroke_min_m:
            x[0] = p.stroke_min_m
            x[1] = max(x[1], 0.0)
    if not p.valve_dynamics:
        x[3], x[4] = p.kv * u, 0.0
    return x


def current(i: int) -> float:
    """8 mA, 2 Hz sine sampled at 1 kHz: both flow directions, inside the stroke."""
    return 8.0 * math.sin(2.0 * math.pi * 2.0 * i * DT)


def bench_fast(
    p: PlantParams,
    substeps: int,
    n: int,
    integrator: Integrator = "rk4",
    load: LoadForce | None = None,
) -> float:
    plant = Plant(p, load, integrator)
    x = plant.initial_state()
    advance = plant.advance
    t0 = time.perf_counter()
    for i in range(n):
        x = advance(x, current(i), i * DT, DT, substeps)
    return (time.perf_counter() - t0) / n * 1e6


def bench_numpy(p: PlantParams, substeps: int, n: int) -> float:
    x = np.zeros(5)
    t0 = time.perf_counter()
    for i in range(n):
        x = numpy_advance(p, x, current(i), i * DT, DT, substeps)
    return (time.perf_counter() - t0) / n * 1e6


def max_state_difference(p: PlantParams, substeps: int, n: int = 500) -> float:
    """Max |fast - numpy| over n cycles, relative per state: both integrate the same thing."""
    plant = Plant(p, None, "rk4")
    x = plant.initial_state()
    y = np.zeros(5)
    worst = 0.0
    for i in range(n):
        x = plant.advance(x, current(i), i * DT, DT, substeps)
        y = numpy_advance(p, y, current(i), i * DT, DT, substeps)
        scale = np.maximum(np.abs(y), 1e-12)
        worst = max(worst, float(np.max(np.abs(np.asarray(x) - y) / scale)))
    return worst


CH4_LOAD = RotationalLoad(294.0, 62.83, 20.0, 1e-3)  # sim_rig_a_ch4_load.yaml
SCHEMES = [  # (rig file, params, load, RK4 steps before, ETDRK4 steps now) a 1 kHz period
    ("sim_rig_a", rig_a_params(), None, 10, 2),
    ("sim_rig_a_ch4", rig_a_params(k=0.0, valve_dynamics=False), None, 40, 5),
    ("sim_rig_a_ch4_load", rig_a_params(k=0.0, valve_dynamics=False), CH4_LOAD, 40, 20),
    ("sim_rig_b", rig_b_params(), None, 4, 2),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5, help="alternated rounds; best of each")
    ap.add_argument("--cycles", type=int, default=4000, help="advance() calls a round")
    args = ap.parse_args()
    print(f"us per advance(), best of {args.rounds} alternated rounds of {args.cycles} cycles")
    for name, p, load, n_rk4, n_etd in SCHEMES:
        bench_fast(p, n_rk4, 500, "rk4", load)  # warm-up (and ETDRK4's coefficients)
        bench_fast(p, n_etd, 500, "etdrk4", load)
        rk4, etd = [], []
        for _ in range(args.rounds):
            rk4.append(bench_fast(p, n_rk4, args.cycles, "rk4", load))
            etd.append(bench_fast(p, n_etd, args.cycles, "etdrk4", load))
        print(
            f"{name:19s} RK4 x{n_rk4:<2d} {min(rk4):7.2f} us | "
            f"ETDRK4 x{n_etd:<2d} {min(etd):7.2f} us | RK4/ETDRK4 = {min(rk4) / min(etd):4.1f}x"
        )
    cases = [
        ("rig A (valve dynamics on, 4 RK4 substeps)", rig_a_params(), 4),
        ("rig B (valve dynamics off, 2 RK4 substeps)", rig_b_params(), 2),
    ]
    for name, p, substeps in cases:
        bench_fast(p, substeps, 2000)  # warm-up
        fast = min(bench_fast(p, substeps, 20000) for _ in range(3))
        slow = min(bench_numpy(p, substeps, 2000) for _ in range(2))
        diff = max_state_difference(p, substeps)
        print(
            f"{name}: advance() {fast:6.2f} us ({1e6 / fast:8.0f}/s) | "
            f"numpy RK4 {slow:7.2f} us | numpy/advance = {slow / fast:5.1f}x | "
            f"max rel. state difference {diff:.1e}"
        )


if __name__ == "__main__":
    main()

"""Frequency responses of the actuator and of the closed loop: measured by stepped sine, and the
linearised model's, sampled as the bench samples it.

Measured: one run per frequency f, the reference a sine at f; after a settling time the
window is an exact whole number P of periods (the run's f is snapped so that P periods are a
whole number of cycles: no leakage), cut into M equal segments whose single-bin DFTs Xm, Ym
at f give the H1 estimate sum Xm* Ym / sum |Xm|^2 and the coherence |sum Xm* Ym|^2 /
(sum |Xm|^2 sum |Ym|^2): 1 for a noise-free linear response, lower where noise or a
nonlinearity takes the output's power elsewhere.

The two responses: closed loop, reference xd -> position x1; and the valve-cylinder plant,
applied current u -> velocity x2 (the simulated plant's true x2 where the log has it, else
j 2 pi f times the measured position's response). The plant's response is Y/U at the
excitation frequency, the ratio of the reference-driven responses, so the loop's feedback of
sensor noise does not bias it.

Model: (2.39) linearised at rest at the operating point (x1_0, the load FL, the spool holding
the leakage), the current held over each period (ZOH) and the position sampled at its start:
x[k+1] = Ad x[k] + Bd u[k], G(z) = C (zI - Ad)^-1 Bd; closed loop with PI + velocity
feedforward (4.36) as the bench runs it (backward-rectangle integral, xd' = j w xd):
T = G (Cpi + kff j w) / (1 + G Cpi), Cpi = kp + ki T z/(z - 1).
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ehs_bench.core.model import PlantParams


# -- measured ---------------------------------------------------------------------------------
def snapped_frequency(
    f_hz: float, rate_hz: float, periods: int, segments: int = 1
) -> tuple[float, int]:
    """The frequency nearest f whose `periods` periods are a whole number of cycles that
    splits into `segments` equal parts of whole periods each, and that number of cycles (the
    analysis window)."""
    per_segment = periods // segments
    n = max(1, round(per_segment * rate_hz / f_hz))
    return per_segment * rate_hz / n, n * segments


def single_bin(
    x: np.ndarray, y: np.ndarray, f_hz: float, rate_hz: float, segments: int
) -> tuple[complex, float]:
    """The H1 estimate of y's response to x at f, sum Xm* Ym / sum |Xm|^2 over `segments`
    equal parts of the window (each a whole number of periods: Xm, Ym their single-bin DFTs
    at f), and the coherence |sum Xm* Ym|^2 / (sum |Xm|^2 sum |Ym|^2)."""
    n = len(x)
    basis = np.exp(-2j * math.pi * f_hz * np.arange(n) / rate_hz)
    parts = np.array_split(np.arange(n), segments)  # equal: n is a multiple (snapped_frequency)
    xm = np.array([(x[p] * basis[p]).sum() for p in parts])
    ym = np.array([(y[p] * basis[p]).sum() for p in parts])
    sxy = complex(np.sum(np.conj(xm) * ym))
    sxx, syy = float(np.sum(np.abs(xm) ** 2)), float(np.sum(np.abs(ym) ** 2))
    if sxx == 0.0:
        return 0j, 0.0
    return sxy / sxx, (abs(sxy) ** 2 / (sxx * syy) if syy > 0 else 0.0)


# -- the model --------------------------------------------------------------------------------
@dataclass(frozen=True)
class Linear:
    """(2.39) linearised: x' = A x + B u [u in mA], states x1, x2, x3 (and x4, x5 with the
    valve's dynamics); the operating point it was taken at."""

    A: np.ndarray
    B: np.ndarray
    x3_0: float  # PL at the operating point [Pa]
    x4_0: float  # spool at the operating point [m]


def linearise(p: PlantParams, x1_0: float = 0.0, load_n: float = 0.0) -> Linear:
    """(2.39) at rest at x1_0 under a constant load: x2 = 0, PL = (k x1_0 + FL)/Ap (2.39's
    x2' = 0), and the spool open just enough for the orifice flow to feed the leakage h2 PL
    (x3' = 0). Friction Fc tanh(x2/v_s) enters by its slope Fc/v_s at x2 = 0."""
    x3 = (p.k * x1_0 + load_n) / p.Ap
    s = (x3 > 0) - (x3 < 0)
    dp = p.Ps - s * x3
    if dp <= 0:
        raise ValueError(f"operating point PL {x3:g} Pa is beyond the supply {p.Ps:g} Pa")
    x4 = p.h2 * x3 / (p.h3 * math.sqrt(dp))  # h2 x3 = h3 sqrt(Ps - sgn x4 x3) x4
    d_x3 = -p.h2 - p.h3 * x4 * s / (2.0 * math.sqrt(dp))  # d(x3')/d(x3)
    d_x4 = p.h3 * math.sqrt(dp)  # d(x3')/d(x4)
    b = p.b + p.coulomb_N / p.friction_smoothing_mps
    rows = [
        [0.0, 1.0, 0.0],
        [-p.k / p.m, -b / p.m, p.Ap / p.m],
        [0.0, -p.h1, d_x3],
    ]
    if p.valve_dynamics:
        w = p.wn
        A = np.zeros((5, 5))
        A[:3, :3] = rows
        A[2, 3] = d_x4
        A[3, 4] = 1.0
        A[4, 3], A[4, 4] = -w * w, -2.0 * p.zeta * w
        B = np.zeros(5)
        B[4] = w * w * p.kv
    else:  # x4 = kv u
        A = np.array(rows)
        B = np.array([0.0, 0.0, d_x4 * p.kv])
    return Linear(A, B, x3, x4)


def zoh(lin: Linear, period_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Ad = e^(A T), Bd = integral_0^T e^(A s) ds B: the current held over one period."""
    from scipy.linalg import expm

    n = lin.A.shape[0]
    m = np.zeros((n + 1, n + 1))
    m[:n, :n] = lin.A * period_s
    m[:n, n] = lin.B * period_s
    e = expm(m)
    return e[:n, :n], e[:n, n]


def plant_response(lin: Linear, period_s: float, f_hz: Sequence[float], output: int) -> np.ndarray:
    """G(e^(j w T)) = C (zI - Ad)^-1 Bd from the applied current [mA] to state `output`
    (0: x1 [m], 1: x2 [m/s]) sampled at the start of each period."""
    ad, bd = zoh(lin, period_s)
    eye = np.eye(ad.shape[0])
    out = []
    for f in f_hz:
        z = cmath.exp(2j * math.pi * f * period_s)
        out.append(np.linalg.solve(z * eye - ad, bd.astype(complex))[output])
    return np.array(out)


def pi_ff_closed_loop(
    lin: Linear,
    period_s: float,
    f_hz: Sequence[float],
    kp: float,
    ki: float,
    kff: float,
) -> np.ndarray:
    """T(e^(j w T)) from xd to x1 with PI + velocity feedforward (4.36) as the bench runs it:
    u[k] = kp e[k] + ki T sum_{i<=k} e[i] + kff xd'[k], e = xd - x1 (no saturation)."""
    g = plant_response(lin, period_s, f_hz, 0)
    out = []
    for f, gk in zip(f_hz, g, strict=True):
        z = cmath.exp(2j * math.pi * f * period_s)
        c_pi = kp + ki * period_s * z / (z - 1.0)
        out.append(gk * (c_pi + kff * 2j * math.pi * f) / (1.0 + gk * c_pi))
    return np.array(out)


# -- the figures of a response ------------------------------------------------------------
def db(h: complex | np.ndarray) -> np.ndarray:
    return 20.0 * np.log10(np.abs(h))


def phase_deg(h: np.ndarray) -> np.ndarray:
    """Unwrapped along frequency, starting in (-180, 180]."""
    return np.degrees(np.unwrap(np.angle(h)))


def _crossing(f: np.ndarray, y: np.ndarray, level: float) -> float | None:
    """The first frequency where y falls through `level`, interpolated in log f."""
    for i in range(1, len(f)):
        if y[i - 1] >= level > y[i]:
            a = (y[i - 1] - level) / (y[i - 1] - y[i])
            return float(math.exp(math.log(f[i - 1]) + a * (math.log(f[i]) - math.log(f[i - 1]))))
    return None


def figures(f_hz: Sequence[float], h: np.ndarray) -> dict[str, float | None]:
    """-3 dB bandwidth (against the lowest frequency's gain), the frequency at -90 deg of
    phase, and the resonance: the peak gain above the lowest frequency's, and where."""
    f = np.asarray(f_hz, dtype=float)
    mag, ph = db(h), phase_deg(h)
    ref = float(mag[0])
    peak = int(np.argmax(mag))
    return {
        "gain_at_lowest_db": ref,
        "bandwidth_3db_hz": _crossing(f, mag, ref - 3.0),
        "phase_90_hz": _crossing(f, ph, -90.0),
        "peak_db": float(mag[peak] - ref),
        "peak_hz": float(f[peak]),
    }

"""Fitting the simulated plant to a logged run: simulation-error least squares.

The logged applied current drives the plant (2.39) (the valve's set-point quantised as the
amplifier's ±16384 counts quantise it, held over each period as the bench holds it); the
simulated position x1 and load pressure x3 = PL are compared with the measured ones (LVDT;
PA − PB), each channel divided by its measured spread. The log is cut into segments, each
simulated from its own initial state (x1, x2, x3), fitted with the parameters (multiple
shooting): a plant whose position integrates the flow (rig B: k ~ 0) would otherwise turn a
small error in the flow into a drift over the whole log, and one segment's disagreement stays
in that segment. scipy.optimize.least_squares (trust region) with the Jacobian's sparsity given,
so a segment's states cost one simulation of the log per group, not one each.

The parameters are fitted as ln(p / p0) from the rig's values p0: positive, and their
standard errors are relative errors. Their covariance is s^2 (J^T J)^-1 at the solution,
s^2 the residuals' variance; the correlations come from it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from ehs_bench.core.model import PlantParams
from sim_target.plant import LoadForce, Plant

FITTABLE = ("h1", "h2", "h3", "kv", "b", "k", "coulomb_N", "wn", "zeta", "m")


@dataclass(frozen=True)
class Record:
    """What a fit reads from a log: the cycles' measured position [m] and PL [Pa], and the
    current [mA] the plant held over the period that ends at each cycle."""

    t: np.ndarray
    current_ma: np.ndarray  # current_ma[k]: held over (t[k-1], t[k]] (0 for k = 0)
    x1: np.ndarray
    x3: np.ndarray
    period_s: float


def record(cycles: dict[str, np.ndarray], period_s: float, quantise: Any) -> Record:
    """A log's cycles as a Record; `quantise(mA) -> mA` is the amplifier's set-point step."""
    applied = np.asarray(cycles["current.applied_ma"], dtype=float)
    held = np.concatenate(([0.0], [quantise(float(u)) for u in applied[:-1]]))
    return Record(
        np.asarray(cycles["t"], dtype=float),
        held,
        np.asarray(cycles["measurement.position_m"], dtype=float),
        np.asarray(cycles["measurement.load_pressure_pa"], dtype=float),
        period_s,
    )


def _segments(n: int, length: int) -> list[tuple[int, int]]:
    """[start, end) cycle ranges of about `length` cycles covering 0..n."""
    count = max(1, round(n / length))
    edges = np.linspace(0, n, count + 1).round().astype(int)
    return [(int(a), int(b)) for a, b in zip(edges[:-1], edges[1:], strict=True) if b > a]


def _start_state(rec: Record, i: int) -> tuple[float, float, float]:
    """A segment's first guess: the measured x1 and PL at its start, and the velocity of a
    line through the next 20 cycles' positions (noise averaged)."""
    j = min(len(rec.t), i + 20)
    t, y = rec.t[i:j], rec.x1[i:j]
    v = float(np.polyfit(t - t[0], y, 1)[0]) if j - i > 2 else 0.0
    return float(rec.x1[i]), v, float(rec.x3[i])


@dataclass(frozen=True)
class Fit:
    """A fit's result: the fitted values and their errors, and how well each log is met."""

    names: tuple[str, ...]
    nominal: dict[str, float]
    fitted: dict[str, float]
    std_rel: dict[str, float]  # standard error / value
    correlation: np.ndarray  # between the fitted parameters
    params: PlantParams
    nrmse: dict[str, float]  # per channel: RMS error / the measured range
    simulated: dict[str, np.ndarray]  # x1, x3 as the fit simulates them
    iterations: int
    cost: float


class Problem:
    """One log and a plant to fit to it: residuals of a parameter vector."""

    def __init__(
        self,
        rec: Record,
        base: PlantParams,
        names: Sequence[str],
        load: LoadForce | None,
        substeps: int,
        segment_n: int,
        fixed: PlantParams | None = None,
    ) -> None:
        self.rec, self.base, self.names = rec, base, tuple(names)
        self.load, self.substeps = load, substeps
        self.segs = _segments(len(rec.t), segment_n)
        self.fixed = fixed  # fit only the segments' states, with these parameters
        self.s_x1 = float(np.std(rec.x1)) or 1.0
        self.s_x3 = float(np.std(rec.x3)) or 1.0
        self.s_v = self.s_x1 / max(rec.period_s * 100, 1e-9)  # scale of a velocity
        self.n_glob = 0 if fixed is not None else len(self.names)

    def params_of(self, theta: np.ndarray) -> PlantParams:
        if self.fixed is not None:
            return self.fixed
        values = {
            n: getattr(self.base, n) * math.exp(float(theta[i])) for i, n in enumerate(self.names)
        }
        return replace(self.base, **values)

    def x0(self) -> np.ndarray:
        states = []
        for a, _ in self.segs:
            x1, v, x3 = _start_state(self.rec, a)
            states += [x1 / self.s_x1, v / self.s_v, x3 / self.s_x3]
        return np.array([0.0] * self.n_glob + states)

    def simulate(self, theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """x1 and x3 at every cycle, each segment from its own fitted start."""
        p = self.params_of(theta)
        plant = Plant(p, self.load)
        rec, dt, sub = self.rec, self.rec.period_s, self.substeps
        x1 = np.empty(len(rec.t))
        x3 = np.empty(len(rec.t))
        u, t = rec.current_ma.tolist(), rec.t.tolist()  # floats: the plant's own arithmetic
        th = [float(v) for v in theta]
        for s, (a, b) in enumerate(self.segs):
            o = self.n_glob + 3 * s
            x4 = p.kv * u[a]  # the spool where the held current puts it
            x = (th[o] * self.s_x1, th[o + 1] * self.s_v, th[o + 2] * self.s_x3, x4, 0.0)
            x1[a], x3[a] = x[0], x[2]
            for k in range(a + 1, b):
                x = plant.advance(x, u[k], t[k - 1], dt, sub)
                x1[k], x3[k] = x[0], x[2]
        return x1, x3

    def residuals(self, theta: np.ndarray) -> np.ndarray:
        x1, x3 = self.simulate(theta)
        return np.concatenate(((x1 - self.rec.x1) / self.s_x1, (x3 - self.rec.x3) / self.s_x3))

    def sparsity(self) -> Any:
        """Which residuals each unknown touches: a parameter every one; a segment's states
        only its own cycles' (both channels)."""
        from scipy.sparse import lil_matrix

        n = len(self.rec.t)
        m = lil_matrix((2 * n, self.n_glob + 3 * len(self.segs)), dtype=int)
        m[:, : self.n_glob] = 1
        for s, (a, b) in enumerate(self.segs):
            for c in range(3):
                col = self.n_glob + 3 * s + c
                m[a:b, col] = 1
                m[n + a : n + b, col] = 1
        return m


def _nrmse(measured: np.ndarray, simulated: np.ndarray) -> float:
    span = float(np.max(measured) - np.min(measured)) or 1.0
    return float(np.sqrt(np.mean((simulated - measured) ** 2)) / span)


def solve(problem: Problem) -> tuple[np.ndarray, Any]:
    from scipy.optimize import least_squares

    theta0 = problem.x0()
    result = least_squares(
        problem.residuals,
        theta0,
        jac_sparsity=problem.sparsity(),
        method="trf",
        x_scale="jac",
        xtol=1e-10,
        ftol=1e-10,
        gtol=1e-10,
        max_nfev=200,
    )
    return result.x, result


def fit(
    rec: Record,
    base: PlantParams,
    names: Sequence[str],
    load: LoadForce | None,
    substeps: int,
    segment_n: int,
) -> Fit:
    """The parameters `names` of `base` that make the simulated plant follow the log."""
    problem = Problem(rec, base, names, load, substeps, segment_n)
    theta, result = solve(problem)
    n_glob = problem.n_glob
    jac = result.jac.toarray() if hasattr(result.jac, "toarray") else np.asarray(result.jac)
    dof = max(1, len(result.fun) - len(theta))
    s2 = float(result.fun @ result.fun) / dof
    cov = np.linalg.pinv(jac.T @ jac) * s2
    cg = cov[:n_glob, :n_glob]
    std = np.sqrt(np.clip(np.diag(cg), 0.0, None))
    corr = cg / np.outer(std, std) if n_glob else np.zeros((0, 0))
    params = problem.params_of(theta)
    x1, x3 = problem.simulate(theta)
    return Fit(
        tuple(names),
        {n: float(getattr(base, n)) for n in names},
        {n: float(getattr(params, n)) for n in names},
        {n: float(std[i]) for i, n in enumerate(names)},  # d ln p = dp / p
        corr,
        params,
        {"x1": _nrmse(rec.x1, x1), "x3": _nrmse(rec.x3, x3)},
        {"x1": x1, "x3": x3},
        int(result.nfev),
        float(result.cost),
    )


def validate(
    rec: Record, params: PlantParams, load: LoadForce | None, substeps: int, segment_n: int
) -> tuple[dict[str, float], dict[str, np.ndarray]]:
    """The fitted plant on another log: only the segments' starting states are fitted (the
    parameters fixed); NRMSE per channel, and the simulated channels."""
    problem = Problem(rec, params, (), load, substeps, segment_n, fixed=params)
    theta, _ = solve(problem)
    x1, x3 = problem.simulate(theta)
    return {"x1": _nrmse(rec.x1, x1), "x3": _nrmse(rec.x3, x3)}, {"x1": x1, "x3": x3}


WEAK_STD = 0.5  # a relative standard error above this: the log does not pin the parameter
WEAK_CORRELATION = 0.99  # nor when it moves with another this closely


def unidentified(fit: Fit) -> set[str]:
    """The fitted parameters the log does not tell apart: a relative standard error above
    WEAK_STD, or a correlation with another beyond WEAK_CORRELATION."""
    weak = {n for n in fit.names if not fit.std_rel[n] < WEAK_STD}
    c = fit.correlation
    for i, a in enumerate(fit.names):
        for j, b in enumerate(fit.names):
            if i < j and abs(c[i, j]) > WEAK_CORRELATION:
                weak |= {a, b}
    return weak

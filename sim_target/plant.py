"""Electro-hydraulic servo actuator plant, Won (2015) eq. (2.39), as a pure block.

No clock, no I/O: the caller owns the state tuple and the time. ``Plant.advance``
integrates one control period in fixed steps under a zero-order-held valve current, by
default with an exponential integrator (ETDRK4: the linear part exactly, see `Plant`), or
with classical RK4, and applies hard end stops. It is written for speed (plain floats,
``math``, closures over local constants) because it runs once per control cycle.

States (dissertation symbols): x1 piston position [m], x2 piston velocity [m/s],
x3 = PL = PA - PB load pressure [Pa], x4 spool position [m], x5 spool velocity [m/s];
input u = torque-motor current [mA].

Note on h3: here it is always *per metre of spool* (chapter 2/3 definition,
4*beta_e*Cd*w/(Vt*sqrt(rho))); kv converts mA to metres of spool. Chapter 4 folds kv
into h3 but prints the chapter-3 value (PAPER_NOTES section 5), so we never do that.
"""

from __future__ import annotations

import bisect
import functools
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

from ehs_bench.core.model import PlantParams
from ehs_bench.core.numerics import expm

__all__ = [
    "PlantParams",
    "INTEGRATORS",
    "Integrator",
    "Plant",
    "State",
    "LoadForce",
    "ConstantLoad",
    "ScheduledLoad",
    "RotationalLoad",
]

State = tuple[float, float, float, float, float]
"""(x1 [m], x2 [m/s], x3 = PL [Pa], x4 spool [m], x5 spool velocity [m/s])."""


# --------------------------------------------------------------------------- parameters


# --------------------------------------------------------------------------- load force


@runtime_checkable
class LoadForce(Protocol):
    """External load FL [N] in (2.36); positive FL opposes positive piston motion."""

    def force(self, t: float, x1: float, x2: float) -> float: ...


@dataclass(frozen=True)
class ConstantLoad:
    """FL = force_N at all times."""

    force_N: float

    def force(self, t: float, x1: float, x2: float) -> float:
        return self.force_N


@dataclass(frozen=True)
class ScheduledLoad:
    """FL as a function of time only, from breakpoints.

    ``step``: the force of the last breakpoint with time <= t (forces_N[0] before the
    first). ``linear``: piecewise-linear between breakpoints, held constant outside
    (like ``numpy.interp``).
    """

    times_s: tuple[float, ...]
    forces_N: tuple[float, ...]
    interpolation: Literal["step", "linear"] = "step"

    def __post_init__(self) -> None:
        times = tuple(float(v) for v in self.times_s)
        forces = tuple(float(v) for v in self.forces_N)
        object.__setattr__(self, "times_s", times)
        object.__setattr__(self, "forces_N", forces)
        if len(times) == 0:
            raise ValueError("ScheduledLoad needs at least one (time, force) point")
        if len(times) != len(forces):
            raise ValueError(
                f"ScheduledLoad times_s and forces_N differ in length: "
                f"{len(times)} != {len(forces)}"
            )
        if not all(math.isfinite(v) for v in times + forces):
            raise ValueError("ScheduledLoad times_s and forces_N must be finite")
        for i in range(1, len(times)):
            if not times[i] > times[i - 1]:
                raise ValueError(
                    f"ScheduledLoad times_s must be strictly increasing, but "
                    f"times_s[{i}]={times[i]} <= times_s[{i - 1}]={times[i - 1]}"
                )
        if self.interpolation not in ("step", "linear"):
            raise ValueError(
                f"ScheduledLoad interpolation must be 'step' or 'linear', "
                f"got {self.interpolation!r}"
            )

    def force(self, t: float, x1: float, x2: float) -> float:
        times = self.times_s
        forces = self.forces_N
        i = bisect.bisect_right(times, t)  # times[:i] <= t < times[i:]
        if i == 0:
            return forces[0]
        if i == len(times) or self.interpolation == "step":
            return forces[i - 1]
        t0 = times[i - 1]
        f0 = forces[i - 1]
        return f0 + (forces[i] - f0) * (t - t0) / (times[i] - t0)


@dataclass(frozen=True)
class RotationalLoad:
    """Chapter 4's load on the piston: d = mL sin(r x1) + a sgn(x2) (4.4), as FL.

    (4.3) writes m x1'' = -k x1 - b x2 + Ap x3 - d and (2.39) writes ... - FF - FL, so d
    enters exactly as FL: positive d opposes extension, the Coulomb part a sgn(x2) opposes
    the motion, and mL sin(r x1) is the pendulum's gravity torque seen at the rod (Figure
    4.1). sgn is smoothed as tanh(x2/v_s) (as Remark 3.1 / 4.6 do), so the integrator sees a
    smooth right-hand side; near x2 = 0 the term is a viscous stiffness a/(v_s m) [1/s], which
    the step must resolve with either integrator (both step the load explicitly:
    step * a/(v_s m) well below 2.8).
    """

    amplitude_N: float  # mL [N]: chapter 4 prints 294
    spatial_rad_per_m: float  # r [rad/m]: 62.83
    coulomb_N: float = 0.0  # a [N]: 20
    smoothing_mps: float = 1e-3  # v_s [m/s] of tanh(x2/v_s)

    def __post_init__(self) -> None:
        for name in ("amplitude_N", "spatial_rad_per_m", "coulomb_N", "smoothing_mps"):
            value = float(getattr(self, name))
            if not math.isfinite(value):
                raise ValueError(f"RotationalLoad {name} must be finite, got {value}")
            object.__setattr__(self, name, value)
        if self.coulomb_N < 0.0:
            raise ValueError(f"RotationalLoad coulomb_N must be >= 0, got {self.coulomb_N}")
        if not self.smoothing_mps > 0.0:
            raise ValueError(f"RotationalLoad smoothing_mps must be > 0, got {self.smoothing_mps}")

    def force(self, t: float, x1: float, x2: float) -> float:
        """FL = d = mL sin(r x1) + a tanh(x2/v_s) [N] (4.4)."""
        torque = self.amplitude_N * math.sin(self.spatial_rad_per_m * x1)  # (4.4) mL sin(r x1)
        return torque + self.coulomb_N * math.tanh(x2 / self.smoothing_mps)  # (4.4) + a sgn(x2)


# --------------------------------------------------------------------------- plant

_Stepper = Callable[[State, float, float, float, int], State]


Integrator = Literal["etdrk4", "rk4"]
INTEGRATORS: tuple[Integrator, ...] = ("etdrk4", "rk4")


def friction_force(p: PlantParams, x2: float) -> float:
    """FF = Fc*tanh(x2/v_s): Coulomb friction smoothed as in Remark 3.1."""
    return p.coulomb_N * math.tanh(x2 / p.friction_smoothing_mps)


def load_at(load: LoadForce | None, t: float, x1: float, x2: float) -> float:
    """FL [N] (0 without a load)."""
    return 0.0 if load is None else float(load.force(t, x1, x2))


class Plant:
    """The EHS plant (2.39) with smoothed Coulomb friction, a load and hard end stops.

    `integrator` picks how `advance` steps it: "etdrk4" (the default) integrates the linear
    part exactly and the rest with the fourth-order exponential Runge-Kutta of Cox & Matthews
    (2002); "rk4" is classical RK4 on the whole right-hand side. The linear part is the oil
    column and the piston (x1' = x2, x2' = (-k x1 - b x2 + Ap x3)/m, x3' = -h1 x2 - h2 x3) and
    the spool's second-order dynamics; the nonlinear part N is the orifice flow h3 sqrt(dp) x4,
    friction and the load. The oil column (5836 rad/s on rig A) is what limits RK4's step;
    ETDRK4 has no step limit from it and adds no numerical damping to it, so its step is set by
    how fast N varies along the trajectory (tests/test_plant.py compares both with Radau).
    """

    __slots__ = ("params", "load", "integrator", "_step")

    def __init__(
        self, params: PlantParams, load: LoadForce | None = None, integrator: Integrator = "etdrk4"
    ) -> None:
        if integrator not in INTEGRATORS:
            raise ValueError(
                f"integrator must be one of {', '.join(INTEGRATORS)}, got {integrator!r}"
            )
        self.params = params
        self.load = load
        self.integrator: Integrator = integrator
        make = _make_etd_stepper if integrator == "etdrk4" else _make_rk4_stepper
        self._step: _Stepper = make(params, load)

    def initial_state(self, x1: float = 0.0) -> State:
        """At rest at x1 with PL = 0 and the spool centred.

        PL = 0 (not the spring equilibrium k*x1/Ap): a rig starts with both chambers
        at the same pressure, so with k != 0 and x1 != 0 the piston is released.
        """
        p = self.params
        if not p.stroke_min_m <= x1 <= p.stroke_max_m:
            raise ValueError(f"x1={x1} outside the stroke [{p.stroke_min_m}, {p.stroke_max_m}]")
        return (float(x1), 0.0, 0.0, 0.0, 0.0)

    def friction(self, x2: float) -> float:
        """FF = Fc*tanh(x2/v_s): Coulomb friction smoothed as in Remark 3.1."""
        return friction_force(self.params, x2)

    def load_force(self, t: float, x1: float, x2: float) -> float:
        """FL [N] (0 without a load)."""
        return load_at(self.load, t, x1, x2)

    def derivatives(self, t: float, x: State, u_ma: float) -> State:
        """Right-hand side of (2.39) at (t, x, u), as integrated by `advance`.

        With valve dynamics off, the spool is algebraic, x4 = kv*u (4.1/5.1), and the
        returned x4', x5' are 0. End-stop contact: on or beyond a stroke limit, not
        moving away from it and pushed outward, x2' = 0, so the piston stays pinned
        and PL deadheads towards Ps instead of leaking away through a fictitious
        motion that the per-substep clamp would undo.
        """
        p = self.params
        x1, x2, x3, x4, x5 = (float(v) for v in x)  # accepts numpy arrays too
        u_ma = float(u_ma)
        if not p.valve_dynamics:
            x4 = p.kv * u_ma
        FF = self.friction(x2)
        FL = self.load_force(t, x1, x2)
        sgn_x4 = (x4 > 0.0) - (x4 < 0.0)
        dp = p.Ps - sgn_x4 * x3  # orifice pressure drop; < 0 means reverse flow
        x1d = x2  # (2.39)
        x2d = (-p.k * x1 - p.b * x2 + p.Ap * x3 - FF - FL) / p.m  # (2.39)
        if (x1 >= p.stroke_max_m and x2d > 0.0 and x2 >= 0.0) or (
            x1 <= p.stroke_min_m and x2d < 0.0 and x2 <= 0.0
        ):
            x2d = 0.0  # pinned against an end stop (contact force balances the push)
        x3d = -p.h1 * x2 - p.h2 * x3 + p.h3 * math.copysign(math.sqrt(abs(dp)), dp) * x4  # (2.39)
        if not p.valve_dynamics:
            return (x1d, x2d, x3d, 0.0, 0.0)
        wn = p.wn
        x4d = x5  # (2.39)
        x5d = -wn * wn * x4 - 2.0 * p.zeta * wn * x5 + wn * wn * p.kv * u_ma  # (2.39)
        return (x1d, x2d, x3d, x4d, x5d)

    def advance(self, x: State, u_ma: float, t: float, dt: float, substeps: int) -> State:
        """State after dt with u held constant (ZOH): `substeps` equal steps of the plant's
        integrator (ETDRK4 or classical RK4).

        After each step a piston beyond a stroke limit is clamped to it and an outward
        velocity is zeroed (inelastic stop); while it rests on a stop pushed outward its
        acceleration is zero (see `derivatives`). ETDRK4 decides that at the start of a step,
        integrating x3' = -h2 x3 + orifice flow alone while pinned, and does every step that
        starts on a stop or would end beyond one as ETD_CONTACT_REFINE shorter ones. With
        valve dynamics off the returned x4 is kv*u and x5 is 0.
        """
        return self._step(x, u_ma, t, dt, substeps)


def _no_load(t: float, x1: float, x2: float) -> float:
    """Never called: stands in for a constant load's function (`const_load` is true)."""
    return 0.0


def _make_rk4_stepper(p: PlantParams, load: LoadForce | None) -> _Stepper:
    """Build the RK4 stepper as a closure over local constants (the hot path).

    One long function on purpose: every parameter and helper the step uses is a local of this
    closure, so the per-step code reads fast locals instead of attributes (about a third of the
    plant's time); split into functions, the constants would be looked up again each call."""
    sqrt = math.sqrt
    tanh = math.tanh
    copysign = math.copysign
    m_inv = 1.0 / p.m
    k, b, Ap = p.k, p.b, p.Ap
    h1, h2, h3 = p.h1, p.h2, p.h3
    kv, Ps = p.kv, p.Ps
    Fc = p.coulomb_N
    inv_vs = 1.0 / p.friction_smoothing_mps
    has_friction = Fc != 0.0
    x_min, x_max = p.stroke_min_m, p.stroke_max_m
    if load is None:
        const_load, FL0, load_fn = True, 0.0, _no_load
    elif type(load) is ConstantLoad:  # exact type: a subclass may override force()
        const_load, FL0, load_fn = True, float(load.force_N), _no_load
    else:
        const_load, FL0, load_fn = False, 0.0, load.force

    def accel(t: float, x1: float, x2: float, x3: float) -> float:
        """x2' of (2.39), zero while pinned against an end stop."""
        FF = Fc * tanh(x2 * inv_vs) if has_friction else 0.0
        FL = FL0 if const_load else load_fn(t, x1, x2)
        a = (-k * x1 - b * x2 + Ap * x3 - FF - FL) * m_inv  # (2.39)
        if x1 >= x_max:
            if a > 0.0 and x2 >= 0.0:
                return 0.0  # pinned: the stop's contact force balances the push
        elif x1 <= x_min and a < 0.0 and x2 <= 0.0:
            return 0.0
        return a

    if not p.valve_dynamics:

        def step_algebraic_spool(
            x: State, u_ma: float, t: float, dt: float, substeps: int
        ) -> State:
            if substeps < 1:
                raise ValueError(f"substeps must be >= 1, got {substeps}")
            x1, x2, x3 = x[0], x[1], x[2]
            x4 = kv * u_ma  # (4.1)/(5.1): spool follows the current algebraically
            sgn_x4 = (x4 > 0.0) - (x4 < 0.0)
            g = h3 * x4
            h = dt / substeps
            hh = 0.5 * h
            for i in range(substeps):
                ti = t + i * h
                # stage 1
                a1 = accel(ti, x1, x2, x3)
                dp = Ps - sgn_x4 * x3
                p1 = -h1 * x2 - h2 * x3 + g * copysign(sqrt(abs(dp)), dp)  # (2.39)
                # stage 2
                y1 = x1 + hh * x2
                y2 = x2 + hh * a1
                y3 = x3 + hh * p1
                a2 = accel(ti + hh, y1, y2, y3)
                dp = Ps - sgn_x4 * y3
                p2 = -h1 * y2 - h2 * y3 + g * copysign(sqrt(abs(dp)), dp)
                v2 = y2
                # stage 3
                y1 = x1 + hh * v2
                y2 = x2 + hh * a2
                y3 = x3 + hh * p2
                a3 = accel(ti + hh, y1, y2, y3)
                dp = Ps - sgn_x4 * y3
                p3 = -h1 * y2 - h2 * y3 + g * copysign(sqrt(abs(dp)), dp)
                v3 = y2
                # stage 4
                y1 = x1 + h * v3
                y2 = x2 + h * a3
                y3 = x3 + h * p3
                a4 = accel(ti + h, y1, y2, y3)
                dp = Ps - sgn_x4 * y3
                p4 = -h1 * y2 - h2 * y3 + g * copysign(sqrt(abs(dp)), dp)
                v4 = y2
                h6 = h / 6.0
                x1 += h6 * (x2 + 2.0 * (v2 + v3) + v4)
                x2 += h6 * (a1 + 2.0 * (a2 + a3) + a4)
                x3 += h6 * (p1 + 2.0 * (p2 + p3) + p4)
                # hard end stops (inelastic)
                if x1 > x_max:
                    x1 = x_max
                    if x2 > 0.0:
                        x2 = 0.0
                elif x1 < x_min:
                    x1 = x_min
                    if x2 < 0.0:
                        x2 = 0.0
            return (x1, x2, x3, x4, 0.0)

        return step_algebraic_spool

    wn2 = p.wn * p.wn
    c5 = 2.0 * p.zeta * p.wn

    def step_valve_dynamics(x: State, u_ma: float, t: float, dt: float, substeps: int) -> State:
        if substeps < 1:
            raise ValueError(f"substeps must be >= 1, got {substeps}")
        x1, x2, x3, x4, x5 = x
        f5 = wn2 * kv * u_ma  # wn^2 kv u, constant over the ZOH period
        h = dt / substeps
        hh = 0.5 * h
        for i in range(substeps):
            ti = t + i * h
            # stage 1 (x1' = x2, x4' = x5 are read off the stage states)
            a1 = accel(ti, x1, x2, x3)
            s = (x4 > 0.0) - (x4 < 0.0)
            dp = Ps - s * x3
            p1 = -h1 * x2 - h2 * x3 + h3 * copysign(sqrt(abs(dp)), dp) * x4  # (2.39)
            q1 = f5 - wn2 * x4 - c5 * x5  # (2.39)
            # stage 2
            y1 = x1 + hh * x2
            v2 = x2 + hh * a1
            y3 = x3 + hh * p1
            y4 = x4 + hh * x5
            w2 = x5 + hh * q1
            a2 = accel(ti + hh, y1, v2, y3)
            s = (y4 > 0.0) - (y4 < 0.0)
            dp = Ps - s * y3
            p2 = -h1 * v2 - h2 * y3 + h3 * copysign(sqrt(abs(dp)), dp) * y4
            q2 = f5 - wn2 * y4 - c5 * w2
            # stage 3
            y1 = x1 + hh * v2
            v3 = x2 + hh * a2
            y3 = x3 + hh * p2
            y4 = x4 + hh * w2
            w3 = x5 + hh * q2
            a3 = accel(ti + hh, y1, v3, y3)
            s = (y4 > 0.0) - (y4 < 0.0)
            dp = Ps - s * y3
            p3 = -h1 * v3 - h2 * y3 + h3 * copysign(sqrt(abs(dp)), dp) * y4
            q3 = f5 - wn2 * y4 - c5 * w3
            # stage 4
            y1 = x1 + h * v3
            v4 = x2 + h * a3
            y3 = x3 + h * p3
            y4 = x4 + h * w3
            w4 = x5 + h * q3
            a4 = accel(ti + h, y1, v4, y3)
            s = (y4 > 0.0) - (y4 < 0.0)
            dp = Ps - s * y3
            p4 = -h1 * v4 - h2 * y3 + h3 * copysign(sqrt(abs(dp)), dp) * y4
            q4 = f5 - wn2 * y4 - c5 * w4
            h6 = h / 6.0
            x1 += h6 * (x2 + 2.0 * (v2 + v3) + v4)
            x2 += h6 * (a1 + 2.0 * (a2 + a3) + a4)
            x3 += h6 * (p1 + 2.0 * (p2 + p3) + p4)
            x4 += h6 * (x5 + 2.0 * (w2 + w3) + w4)
            x5 += h6 * (q1 + 2.0 * (q2 + q3) + q4)
            # hard end stops (inelastic)
            if x1 > x_max:
                x1 = x_max
                if x2 > 0.0:
                    x2 = 0.0
            elif x1 < x_min:
                x1 = x_min
                if x2 < 0.0:
                    x2 = 0.0
        return (x1, x2, x3, x4, x5)

    return step_valve_dynamics


# --------------------------------------------------------------------------- ETDRK4 stepper

ETD_CONTACT_REFINE = 8
ETD_CONTACT_LEVELS = 2
"""An ETDRK4 step that starts on a stroke limit or would end beyond one is done as 8 steps of
h/8, each pinned or free as the piston is at its start and clamped after, and one of those in
which the piston reaches a stop or is released from one as 8 steps of h/64: contact and
release are resolved to h/64 (the fictitious overshoot past a stop leaks pressure; a late
release lets it fall too far, and on rig A it falls by 1e10 Pa/s when the valve reverses),
and the deadhead that follows, where sqrt(Ps - x3) has an infinite slope at the equilibrium,
is stepped at h/8."""

_LinearKey = tuple[float, float, float, float, float, float, float, float, bool]


def _linear_key(p: PlantParams) -> _LinearKey:
    """The parameters of (2.39)'s linear part: plants that differ only in Ps, h3, friction or
    stroke (a supply loss, a moved stop) share their ETDRK4 coefficients."""
    return (p.m, p.k, p.b, p.Ap, p.h1, p.h2, p.wn, p.zeta, p.valve_dynamics)


def _phi_blocks(lin: list[list[float]], s: float) -> list[list[list[float]]]:
    """[e^{sL}, phi1(sL) B, phi2(sL) B, phi3(sL) B] for the 3x3 L, B = the x2 and x3 columns of
    I (where N enters): the top block row of one augmented exponential, exp of
    [[sL, B, 0, 0], [0, 0, I, 0], [0, 0, 0, I], [0, 0, 0, 0]] (Al-Mohy & Higham 2011, sec. 2)."""
    m = [[0.0] * 9 for _ in range(9)]
    for i in range(3):
        for j in range(3):
            m[i][j] = s * lin[i][j]
    m[1][3] = m[2][4] = m[3][5] = m[4][6] = m[5][7] = m[6][8] = 1.0
    e = expm(m).tolist()
    return [[row[c : c + w] for row in e[0:3]] for c, w in ((0, 3), (3, 2), (5, 2), (7, 2))]


@functools.lru_cache(maxsize=256)
def _etdrk4_coefficients(key: _LinearKey, h: float, pinned: bool) -> tuple[float, ...]:
    """The constant matrices of one ETDRK4 step of length h (Cox & Matthews 2002, (26)-(29)),
    flat, row-major: E = e^{hL}, E2 = e^{hL/2} (3x3 each); Q = h/2 phi1(hL/2) B, P = E2 Q,
    F1 = h (phi1 - 3 phi2 + 4 phi3) B, F2 = 2 h (phi2 - 2 phi3) B, F3 = h (4 phi3 - phi2) B
    (3x2 each, phi_j at hL); then the spool's exact transition e^{Lv h/2}, e^{Lv h} (2x2 each;
    zeros without valve dynamics).

    L is (2.39)'s linear part in x1..x3: x1' = x2, x2' = (-k x1 - b x2 + Ap x3)/m, x3' = -h1 x2
    - h2 x3; the orifice flow, friction and load are N. Pinned on a stop x1' = x2' = 0 and
    x3' = -h2 x3. The spool rows (x4' = x5, x5' = -wn^2 x4 - 2 zeta wn x5 + wn^2 kv u) are
    linear and do not see x1..x3, so they are integrated exactly on their own."""
    m, k, b, Ap, h1, h2, wn, zeta, valve = key
    if pinned:
        lin = [[0.0, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, -h2]]
    else:
        lin = [[0.0, 1.0, 0.0], [-k / m, -b / m, Ap / m], [0.0, -h1, -h2]]
    E, p1, p2, p3 = _phi_blocks(lin, h)
    E2, q1, _, _ = _phi_blocks(lin, 0.5 * h)
    Q = [[0.5 * h * v for v in row] for row in q1]
    P = [[sum(E2[i][r] * Q[r][j] for r in range(3)) for j in range(2)] for i in range(3)]
    F1 = [[h * (p1[i][j] - 3.0 * p2[i][j] + 4.0 * p3[i][j]) for j in range(2)] for i in range(3)]
    F2 = [[2.0 * h * (p2[i][j] - 2.0 * p3[i][j]) for j in range(2)] for i in range(3)]
    F3 = [[h * (4.0 * p3[i][j] - p2[i][j]) for j in range(2)] for i in range(3)]
    if valve:
        lv = [[0.0, 1.0], [-wn * wn, -2.0 * zeta * wn]]
        V2, V = expm([[0.5 * h * v for v in r] for r in lv]), expm([[h * v for v in r] for r in lv])
        spool = V2.ravel().tolist() + V.ravel().tolist()
    else:
        spool = [0.0] * 8
    flat = [v for mat in (E, E2, Q, P, F1, F2, F3) for row in mat for v in row]
    return tuple(flat + spool)


def _make_etd_stepper(p: PlantParams, load: LoadForce | None) -> _Stepper:
    """Build the ETDRK4 stepper (see `Plant`): per step length h, a closure over that step's
    coefficients (computed once per linear part and h, `_etdrk4_coefficients`)."""
    sqrt = math.sqrt
    tanh = math.tanh
    copysign = math.copysign
    m_inv = 1.0 / p.m
    k, b, Ap = p.k, p.b, p.Ap
    h3, kv, Ps = p.h3, p.kv, p.Ps
    Fc = p.coulomb_N
    inv_vs = 1.0 / p.friction_smoothing_mps
    x_min, x_max = p.stroke_min_m, p.stroke_max_m
    valve = p.valve_dynamics
    key = _linear_key(p)
    if load is None:
        FL0, load_fn = 0.0, None
    elif type(load) is ConstantLoad:  # exact type: a subclass may override force()
        FL0, load_fn = float(load.force_N), None
    else:
        FL0, load_fn = 0.0, load.force
    constant_n1 = Fc == 0.0 and load_fn is None
    n1_const = -FL0 * m_inv

    def n1_of(t: float, x1: float, x2: float) -> float:
        """N's x2 component: -(FF + FL)/m, friction and load of (2.39)."""
        FF = Fc * tanh(x2 * inv_vs)
        FL = FL0 if load_fn is None else load_fn(t, x1, x2)
        return -(FF + FL) * m_inv

    def pushed_out(t: float, x1: float, x2: float, x3: float) -> bool:
        """On or beyond a stop, not moving away and pushed outward: pinned for the step."""
        if x1 >= x_max:
            if x2 < 0.0:
                return False
        elif x1 <= x_min:
            if x2 > 0.0:
                return False
        else:
            return False
        FF = Fc * tanh(x2 * inv_vs)
        FL = FL0 if load_fn is None else load_fn(t, x1, x2)
        a = (-k * x1 - b * x2 + Ap * x3 - FF - FL) * m_inv  # (2.39)
        return a > 0.0 if x1 >= x_max else a < 0.0

    def const_n1_step(
        coefficients: tuple[float, ...], h: float, c: float
    ) -> Callable[..., tuple[float, float, float, float, float]]:
        """`make_step`'s step when N's x2 part is a constant c (no friction and a constant or no
        load, or pinned: c = 0): the same arithmetic in the same order with c's products folded
        into constants (so the same bits as the general step), and without the stage x1, x2
        that only the friction and load read: about half the work."""
        (
            e00, e01, e02, e10, e11, e12, e20, e21, e22,
            f00, f01, f02, f10, f11, f12, f20, f21, f22,
            q00, q01, q10, q11, q20, q21,
            p00, p01, p10, p11, p20, p21,
            a00, a01, a10, a11, a20, a21,
            b00, b01, b10, b11, b20, b21,
            c00, c01, c10, c11, c20, c21,
            v2a, v2b, v2c, v2d, va, vb, vc, vd,
        ) = coefficients  # fmt: skip
        kq, kp = q20 * c, p20 * c
        A0, A1, A2 = a00 * c, a10 * c, a20 * c
        B0, B1, B2 = b00 * (c + c), b10 * (c + c), b20 * (c + c)
        C0, C1, C2 = c00 * c, c10 * c, c20 * c

        def step(
            x1: float, x2: float, x3: float, z4: float, x5: float, t: float, xv: float
        ) -> tuple[float, float, float, float, float]:
            x4 = xv + z4
            w4 = xv + v2a * z4 + v2b * x5
            z4e = va * z4 + vb * x5
            x5e = vc * z4 + vd * x5
            y4 = xv + z4e
            X3 = f20 * x1 + f21 * x2 + f22 * x3 + kq
            Y1 = e00 * x1 + e01 * x2 + e02 * x3
            Y2 = e10 * x1 + e11 * x2 + e12 * x3
            Y3 = e20 * x1 + e21 * x2 + e22 * x3
            s = (x4 > 0.0) - (x4 < 0.0)
            dp = Ps - s * x3
            m2 = h3 * x4 * copysign(sqrt(abs(dp)), dp)
            s3 = X3 + q21 * m2
            s = (w4 > 0.0) - (w4 < 0.0)
            dp = Ps - s * s3
            na2 = h3 * w4 * copysign(sqrt(abs(dp)), dp)
            s3 = X3 + q21 * na2
            dp = Ps - s * s3
            nb2 = h3 * w4 * copysign(sqrt(abs(dp)), dp)
            d2 = 2.0 * nb2 - m2
            s3 = Y3 + kp + p21 * m2 + kq + q21 * d2
            s = (y4 > 0.0) - (y4 < 0.0)
            dp = Ps - s * s3
            nc2 = h3 * y4 * copysign(sqrt(abs(dp)), dp)
            g2 = na2 + nb2
            return (
                Y1 + A0 + a01 * m2 + B0 + b01 * g2 + C0 + c01 * nc2,
                Y2 + A1 + a11 * m2 + B1 + b11 * g2 + C1 + c11 * nc2,
                Y3 + A2 + a21 * m2 + B2 + b21 * g2 + C2 + c21 * nc2,
                z4e,
                x5e,
            )

        return step

    def make_step(
        h: float, pinned: bool
    ) -> Callable[..., tuple[float, float, float, float, float]]:
        """One ETDRK4 step of length h (free, or pinned on a stop: then x1, x2 stay and N has
        no x2 part). Arguments and result: x1, x2, x3, z4 = x4 - kv u, x5 (and t, kv u)."""
        (
            e00, e01, e02, e10, e11, e12, e20, e21, e22,
            f00, f01, f02, f10, f11, f12, f20, f21, f22,
            q00, q01, q10, q11, q20, q21,
            p00, p01, p10, p11, p20, p21,
            a00, a01, a10, a11, a20, a21,
            b00, b01, b10, b11, b20, b21,
            c00, c01, c10, c11, c20, c21,
            v2a, v2b, v2c, v2d, va, vb, vc, vd,
        ) = coefficients = _etdrk4_coefficients(key, h, pinned)  # fmt: skip
        hh = 0.5 * h
        if pinned or constant_n1:
            return const_n1_step(coefficients, h, 0.0 if pinned else n1_const)

        def step(
            x1: float, x2: float, x3: float, z4: float, x5: float, t: float, xv: float
        ) -> tuple[float, float, float, float, float]:
            # the spool, exactly: x4 at the start, half step and end (x4 = kv u + z4)
            x4 = xv + z4
            w4 = xv + v2a * z4 + v2b * x5
            z4e = va * z4 + vb * x5
            x5e = vc * z4 + vd * x5
            y4 = xv + z4e
            # e^{hL/2} x and e^{hL} x
            X1 = f00 * x1 + f01 * x2 + f02 * x3
            X2 = f10 * x1 + f11 * x2 + f12 * x3
            X3 = f20 * x1 + f21 * x2 + f22 * x3
            Y1 = e00 * x1 + e01 * x2 + e02 * x3
            Y2 = e10 * x1 + e11 * x2 + e12 * x3
            Y3 = e20 * x1 + e21 * x2 + e22 * x3
            # N at the start: n1 into x2 (friction, load), n2 into x3 (orifice flow, (2.39))
            s = (x4 > 0.0) - (x4 < 0.0)
            dp = Ps - s * x3
            m2 = h3 * x4 * copysign(sqrt(abs(dp)), dp)
            m1 = n1_of(t, x1, x2)
            # a = e^{hL/2} x + h/2 phi1(hL/2) N(x)
            s1 = X1 + q00 * m1 + q01 * m2
            s2 = X2 + q10 * m1 + q11 * m2
            s3 = X3 + q20 * m1 + q21 * m2
            s = (w4 > 0.0) - (w4 < 0.0)
            dp = Ps - s * s3
            na2 = h3 * w4 * copysign(sqrt(abs(dp)), dp)
            na1 = n1_of(t + hh, s1, s2)
            # b = e^{hL/2} x + h/2 phi1(hL/2) N(a)
            s1 = X1 + q00 * na1 + q01 * na2
            s2 = X2 + q10 * na1 + q11 * na2
            s3 = X3 + q20 * na1 + q21 * na2
            dp = Ps - s * s3
            nb2 = h3 * w4 * copysign(sqrt(abs(dp)), dp)
            nb1 = n1_of(t + hh, s1, s2)
            # c = e^{hL/2} a + h/2 phi1(hL/2) (2 N(b) - N(x))
            d1 = 2.0 * nb1 - m1
            d2 = 2.0 * nb2 - m2
            s1 = Y1 + p00 * m1 + p01 * m2 + q00 * d1 + q01 * d2
            s2 = Y2 + p10 * m1 + p11 * m2 + q10 * d1 + q11 * d2
            s3 = Y3 + p20 * m1 + p21 * m2 + q20 * d1 + q21 * d2
            s = (y4 > 0.0) - (y4 < 0.0)
            dp = Ps - s * s3
            nc2 = h3 * y4 * copysign(sqrt(abs(dp)), dp)
            nc1 = n1_of(t + h, s1, s2)
            # x(h) = e^{hL} x + h [f1 N(x) + 2 f2 (N(a) + N(b)) + f3 N(c)]
            g1 = na1 + nb1
            g2 = na2 + nb2
            return (
                Y1 + a00 * m1 + a01 * m2 + b00 * g1 + b01 * g2 + c00 * nc1 + c01 * nc2,
                Y2 + a10 * m1 + a11 * m2 + b10 * g1 + b11 * g2 + c10 * nc1 + c11 * nc2,
                Y3 + a20 * m1 + a21 * m2 + b20 * g1 + b21 * g2 + c20 * nc1 + c21 * nc2,
                z4e,
                x5e,
            )

        return step

    runs: dict[tuple[float, int], Callable[[State, float, float], State]] = {}

    def make_run(dt: float, substeps: int) -> Callable[[State, float, float], State]:
        """advance() for one (dt, substeps): `substeps` ETDRK4 steps of h = dt/substeps."""
        h = dt / substeps
        fine_h = [h / ETD_CONTACT_REFINE**level for level in range(ETD_CONTACT_LEVELS + 1)]
        free = make_step(h, False)
        steps: dict[tuple[float, bool], Callable[..., tuple[float, ...]]] = {}

        def slow(hs: float, pinned: bool) -> Callable[..., tuple[float, ...]]:
            """The pinned and refined steps, built on first use (most runs never touch a stop)."""
            fn = steps.get((hs, pinned))
            if fn is None:
                fn = steps[(hs, pinned)] = make_step(hs, pinned)
            return fn

        def fine(
            x1: float,
            x2: float,
            x3: float,
            z4: float,
            x5: float,
            t: float,
            xv: float,
            level: int,
        ) -> tuple[float, float, float, float, float]:
            """One step of h / R^(level-1) as R = ETD_CONTACT_REFINE steps of h / R^level,
            each pinned or free as the piston is at its start and clamped after; one of them
            in which a contact or a release happens is done again one level finer, down to
            h / R^ETD_CONTACT_LEVELS."""
            hl = fine_h[level]
            for j in range(ETD_CONTACT_REFINE):
                tj = t + j * hl
                if (x1 >= x_max or x1 <= x_min) and pushed_out(tj, x1, x2, x3):
                    y = slow(hl, True)(x1, 0.0, x3, z4, x5, tj, xv)
                    if level < ETD_CONTACT_LEVELS and not pushed_out(tj + hl, y[0], 0.0, y[2]):
                        y = fine(x1, x2, x3, z4, x5, tj, xv, level + 1)  # released inside
                    x1, x2, x3, z4, x5 = y  # pinned: x1 and x2 = 0 kept exactly
                    continue
                y = slow(hl, False)(x1, x2, x3, z4, x5, tj, xv)
                if level < ETD_CONTACT_LEVELS and not x_min <= y[0] <= x_max:
                    y = fine(x1, x2, x3, z4, x5, tj, xv, level + 1)  # contact inside
                x1, x2, x3, z4, x5 = y
                if x1 > x_max:  # hard end stops (inelastic)
                    x1 = x_max
                    if x2 > 0.0:
                        x2 = 0.0
                elif x1 < x_min:
                    x1 = x_min
                    if x2 < 0.0:
                        x2 = 0.0
            return (x1, x2, x3, z4, x5)

        def run(x: State, u_ma: float, t: float) -> State:
            xv = kv * u_ma  # the spool's equilibrium (4.1)/(5.1): x4 = kv u without dynamics
            x1, x2, x3 = x[0], x[1], x[2]
            if valve:
                z4, x5 = x[3] - xv, x[4]
            else:
                z4, x5 = 0.0, 0.0
            for i in range(substeps):
                ti = t + i * h
                if x_min < x1 < x_max:
                    y = free(x1, x2, x3, z4, x5, ti, xv)
                    if x_min <= y[0] <= x_max:
                        x1, x2, x3, z4, x5 = y
                        continue
                # on a stop, or contact inside the step: the step in finer steps
                x1, x2, x3, z4, x5 = fine(x1, x2, x3, z4, x5, ti, xv, 1)
            return (x1, x2, x3, xv + z4, x5)

        return run

    def step_etdrk4(x: State, u_ma: float, t: float, dt: float, substeps: int) -> State:
        run = runs.get((dt, substeps))
        if run is None:
            if substeps < 1:
                raise ValueError(f"substeps must be >= 1, got {substeps}")
            if len(runs) >= 64:  # a caller varying dt: bounded, each new one costs ~10 ms
                runs.clear()
            run = runs[(dt, substeps)] = make_run(dt, substeps)
        return run(x, u_ma, t)

    return step_etdrk4


# --------------------------------------------------------------------------- presets


def rig_a_params(*, k: float = 5.561e5, valve_dynamics: bool = True) -> PlantParams:
    """Rig A (chapters 3-4, PAPER_NOTES section 2). k = 5.561e5 in ch. 3, 0 in ch. 4.

    h3 = 7.1693e9 is per metre of spool (PAPER_NOTES section 5); Ps = 2.1e7 is printed
    in chapter 4 only.
    """
    return PlantParams(
        m=0.5,
        Ap=5.058e-4,
        k=k,
        b=0.0,
        h1=3.2569e10,
        h2=2.1456,
        h3=7.1693e9,
        kv=1.333e-5,
        Ps=2.1e7,
        wn=950.0,
        zeta=0.5,
        valve_dynamics=valve_dynamics,
        stroke_min_m=-0.026,
        stroke_max_m=0.026,
    )


def rig_b_params() -> PlantParams:
    """Rig B (chapter 5, PAPER_NOTES section 2) from its physical table, no valve dynamics.

    The dissertation gives no valve dynamics for rig B, so wn = zeta = 0 (unused).
    """
    return PlantParams.from_physical(
        m=10.0,
        Ap=4.812e-4,
        k=50.0,
        b=1000.0,
        beta_e=1.8e9,
        Vt=6.2e-5,
        Cd=0.6,
        w=5.2e-3,
        rho=840.0,
        Cil=2.48815e-14,
        Cel=1.666e-14,
        kv=1.33e-5,
        Ps=12.0e6,
        wn=0.0,
        zeta=0.0,
        valve_dynamics=False,
        stroke_min_m=-0.043,
        stroke_max_m=0.043,
    )

"""Electro-hydraulic servo actuator plant, Won (2015) eq. (2.39), as a pure block.

No clock, no I/O: the caller owns the state tuple and the time. ``Plant.advance``
integrates one control period with fixed-step classical RK4 under a zero-order-held
valve current, then applies hard end stops. It is written for speed (plain floats,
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
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal, Protocol, runtime_checkable

from ehs_bench.core.model import PlantParams

__all__ = [
    "PlantParams",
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
    4.1). sgn is smoothed as tanh(x2/v_s) (as Remark 3.1 / 4.6 do), so RK4 sees a smooth
    right-hand side; near x2 = 0 the term is a viscous stiffness a/(v_s m) [1/s], which the
    RK4 step must resolve (step * a/(v_s m) well below 2.8).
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


class Plant:
    """The EHS plant (2.39) with smoothed Coulomb friction, a load and hard end stops."""

    __slots__ = ("params", "load", "_step")

    def __init__(self, params: PlantParams, load: LoadForce | None = None) -> None:
        self.params = params
        self.load = load
        self._step: _Stepper = _make_stepper(params, load)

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
        p = self.params
        return p.coulomb_N * math.tanh(x2 / p.friction_smoothing_mps)

    def load_force(self, t: float, x1: float, x2: float) -> float:
        """FL [N] (0 without a load)."""
        return 0.0 if self.load is None else float(self.load.force(t, x1, x2))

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
        """State after dt with u held constant (ZOH): `substeps` classical RK4 steps.

        After each substep a piston beyond a stroke limit is clamped to it and an
        outward velocity is zeroed (inelastic stop); while it rests on a stop pushed
        outward its acceleration is zero (see `derivatives`). With valve dynamics off
        the returned x4 is kv*u and x5 is 0.
        """
        return self._step(x, u_ma, t, dt, substeps)


def _no_load(t: float, x1: float, x2: float) -> float:
    """Never called: stands in for a constant load's function (`const_load` is true)."""
    return 0.0


def _make_stepper(p: PlantParams, load: LoadForce | None) -> _Stepper:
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

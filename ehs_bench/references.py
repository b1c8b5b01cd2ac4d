"""Position setpoints for the controller, with their first three derivatives given analytically.

The dissertation's controllers need xd, xd', xd'' and xd''' (backstepping / flatness-based laws
differentiate the reference), so every reference returns all four in closed form rather than
leaving the controller to differentiate numerically. References are pure functions of time:
the runner calls ``sample(t)`` every control cycle, so ``sample`` uses plain floats and
``math`` only (no numpy, no allocation beyond the returned ``RefSample``).
"""

from __future__ import annotations

import bisect
import functools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Literal, NamedTuple, Protocol, TypeVar

import numpy as np
from pydantic import Field, model_validator

from drivers.schema import Strict

__all__ = [
    "Chirp",
    "ChirpConfig",
    "Extremes",
    "FileConfig",
    "FileReference",
    "Multisine",
    "MultisineConfig",
    "NearRectangular",
    "NearRectangularConfig",
    "Prbs",
    "PrbsConfig",
    "RandomPhaseConfig",
    "RefSample",
    "Reference",
    "ReferenceConfig",
    "Sine",
    "SineConfig",
    "Step",
    "StepConfig",
    "build_reference",
    "multisine_harmonics",
    "random_phases",
    "schroeder_phases",
    "smoothstep7",
]


class RefSample(NamedTuple):
    """Setpoint position and its first three time derivatives at one instant.

    Immutable, as a pure block's input must be; a NamedTuple rather than a frozen dataclass
    because one is built every cycle, and a frozen dataclass's __init__ (object.__setattr__
    per field) costs about twice as much."""

    x: float  # m
    v: float  # m/s
    a: float  # m/s^2
    j: float  # m/s^3


class Extremes(NamedTuple):
    """Where a reference goes over a run: its lowest and highest position and its peak speed;
    the pre-arming check holds them against the rig's stroke and speed limits."""

    x_min: float  # m
    x_max: float  # m
    v_max: float  # m/s, of |x'|


class Reference(Protocol):
    """A position setpoint as a pure function of time t [s] since the experiment started."""

    def sample(self, t: float) -> RefSample: ...


class BoundedReference(Reference, Protocol):
    """A reference that also says where it goes over a run of ``duration_s`` from t = 0."""

    def extremes(self, duration_s: float) -> Extremes: ...


def _num(name: str, value: object) -> float:
    """``value`` as a finite float, or ValueError naming the field (bools are rejected)."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ValueError(f"{name} must be a number, got {value!r}")
    out = float(value)
    if not math.isfinite(out):
        raise ValueError(f"{name} must be finite, got {value!r}")
    return out


def _set(obj: object, name: str, value: object) -> None:
    """Assign on a frozen dataclass from ``__post_init__``."""
    object.__setattr__(obj, name, value)


def _normalise(obj: object, *names: str) -> None:
    """Validate the named fields as finite numbers and store them as floats."""
    for name in names:
        _set(obj, name, _num(name, getattr(obj, name)))


# --------------------------------------------------------------------------------------------
# Sine


@dataclass(frozen=True, slots=True)
class Sine:
    """x = offset + A sin(2 pi f t + phase); derivatives are exact."""

    amplitude_m: float
    frequency_hz: float
    offset_m: float = 0.0
    phase_rad: float = 0.0
    # Precomputed A*w^n so sample() is a handful of multiplies; not part of identity.
    _w: float = field(init=False, repr=False, compare=False)
    _aw1: float = field(init=False, repr=False, compare=False)
    _aw2: float = field(init=False, repr=False, compare=False)
    _aw3: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _normalise(self, "amplitude_m", "frequency_hz", "offset_m", "phase_rad")
        if self.amplitude_m < 0.0:
            raise ValueError(f"amplitude_m must be >= 0 (use phase_rad), got {self.amplitude_m}")
        if not self.frequency_hz > 0.0:
            raise ValueError(f"frequency_hz must be > 0, got {self.frequency_hz}")
        w = 2.0 * math.pi * self.frequency_hz
        _set(self, "_w", w)
        _set(self, "_aw1", self.amplitude_m * w)
        _set(self, "_aw2", self.amplitude_m * w * w)
        _set(self, "_aw3", self.amplitude_m * w * w * w)

    def sample(self, t: float) -> RefSample:
        """Setpoint at time t [s]."""
        th = self._w * t + self.phase_rad
        s = math.sin(th)
        c = math.cos(th)
        return RefSample(
            self.offset_m + self.amplitude_m * s, self._aw1 * c, -self._aw2 * s, -self._aw3 * c
        )

    def extremes(self, duration_s: float) -> Extremes:
        """offset +- A and A w: the bound, reached within any run of a period or more."""
        a = self.amplitude_m
        return Extremes(self.offset_m - a, self.offset_m + a, self._aw1)


# --------------------------------------------------------------------------------------------
# Step


@dataclass(frozen=True, slots=True)
class Step:
    """Hold ``initial_m`` until ``t_step_s``, then ``final_m``; optionally rate-limited.

    Without a rate limit x jumps at t_step (right-continuous: x(t_step) = final) and v, a, j
    are reported as 0 everywhere; the jump's derivatives are impulses, which a sampled
    controller cannot use.

    With ``rate_limit_mps`` the move is a ramp at that speed, from t_step to
    t_end = t_step + |final - initial| / rate, and x(t) = final exactly for t >= t_end.
    v = +-rate on [t_step, t_end) and 0 elsewhere (right-continuous at both corners). a and j
    are 0 everywhere: at the two corners they are impulses (a) and impulse derivatives (j),
    which are reported as 0.
    """

    final_m: float
    t_step_s: float = 0.0
    initial_m: float = 0.0
    rate_limit_mps: float | None = None
    _t_end: float = field(init=False, repr=False, compare=False)
    _lo: float = field(init=False, repr=False, compare=False)  # min(initial, final)
    _hi: float = field(init=False, repr=False, compare=False)  # max(initial, final)
    _v: float = field(init=False, repr=False, compare=False)  # signed ramp speed

    def __post_init__(self) -> None:
        _normalise(self, "final_m", "t_step_s", "initial_m")
        if self.t_step_s < 0.0:
            raise ValueError(f"t_step_s must be >= 0, got {self.t_step_s}")
        delta = self.final_m - self.initial_m
        if self.rate_limit_mps is None:
            t_end, v = self.t_step_s, 0.0
        else:
            _normalise(self, "rate_limit_mps")
            rate = self.rate_limit_mps
            if not rate > 0.0:
                raise ValueError(f"rate_limit_mps must be > 0, got {rate}")
            t_end = self.t_step_s + abs(delta) / rate
            v = math.copysign(rate, delta) if delta != 0.0 else 0.0
        _set(self, "_t_end", t_end)
        _set(self, "_lo", min(self.initial_m, self.final_m))
        _set(self, "_hi", max(self.initial_m, self.final_m))
        _set(self, "_v", v)

    def sample(self, t: float) -> RefSample:
        """Setpoint at time t [s]."""
        if t < self.t_step_s:
            return RefSample(self.initial_m, 0.0, 0.0, 0.0)
        if t >= self._t_end:
            return RefSample(self.final_m, 0.0, 0.0, 0.0)
        # On the ramp; clamp so rounding can never carry x past final.
        x = self.initial_m + self._v * (t - self.t_step_s)
        if x > self._hi:
            x = self._hi
        elif x < self._lo:
            x = self._lo
        return RefSample(x, self._v, 0.0, 0.0)

    def extremes(self, duration_s: float) -> Extremes:
        """initial and final (whichever is lower / higher), and the ramp's speed; a jump's
        speed is reported as 0, as its v is (an impulse is not a speed to check)."""
        return Extremes(self._lo, self._hi, abs(self._v))


# --------------------------------------------------------------------------------------------
# Near-rectangular


Num = TypeVar("Num", float, np.ndarray)  # plain float arithmetic that numpy arrays share


def smoothstep7(tau: Num) -> tuple[Num, Num, Num, Num]:
    """Septic smoothstep s(tau) = 35 tau^4 - 84 tau^5 + 70 tau^6 - 20 tau^7 and s', s'', s'''.

    s(0) = 0, s(1) = 1 and s', s'', s''' vanish at both ends, so a transition built from it
    joins constant plateaus with continuous velocity, acceleration and jerk.
    With u = tau (1 - tau): s' = 140 u^3, s'' = 420 u^2 (1 - 2 tau), s''' = 840 u (1 - 5 u);
    max |s'| = 35/16 and max |s'''| = 52.5, both at tau = 1/2. Valid for tau in [0, 1]; plain
    arithmetic, so it also takes numpy arrays.
    """
    t2 = tau * tau
    s = t2 * t2 * (35.0 + tau * (-84.0 + tau * (70.0 - 20.0 * tau)))
    d1 = t2 * tau * (140.0 + tau * (-420.0 + tau * (420.0 - 140.0 * tau)))
    d2 = t2 * (420.0 + tau * (-1680.0 + tau * (2100.0 - 840.0 * tau)))
    d3 = tau * (840.0 + tau * (-5040.0 + tau * (8400.0 - 4200.0 * tau)))
    return s, d1, d2, d3


SMOOTHSTEP7_D1_MAX = 140.0 / 64.0  # s'(1/2) = 140 (1/4)^3, the septic smoothstep's peak slope


@dataclass(frozen=True, slots=True)
class NearRectangular:
    """Square wave of +-A about ``offset_m`` with septic-smoothstep transitions (bounded jerk).

    For the dissertation's chapter 5 case 4 ("about +-10 mm over 8 s; shape not printed").
    At t <= 0 it rests at offset with v = a = j = 0, so a piston at rest starts with zero
    tracking error. Transition 0 runs offset -> offset + A over [0, transition_s]; transition k
    (k = 1, 2, ...) starts at k * period_s / 2, lasts transition_s and goes +A -> -A for odd k,
    -A -> +A for even k. Every plateau therefore lasts period_s / 2 - transition_s.
    The sign of ``amplitude_m`` picks the direction of the first transition.

    Peak values (full 2A transitions): |v| <= 4.375 A/T, |a| <= 15.03 A/T^2 (2 * 16.8/sqrt 5),
    |j| <= 105 A/T^3 (2 * 52.5), T = transition_s.
    """

    amplitude_m: float
    period_s: float
    transition_s: float
    offset_m: float = 0.0
    _half: float = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _normalise(self, "amplitude_m", "period_s", "transition_s", "offset_m")
        if not self.period_s > 0.0:
            raise ValueError(f"period_s must be > 0, got {self.period_s}")
        if not self.transition_s > 0.0:
            raise ValueError(f"transition_s must be > 0, got {self.transition_s}")
        if self.transition_s > self.period_s / 2.0:
            raise ValueError(
                f"transition_s must be <= period_s / 2 = {self.period_s / 2.0}, "
                f"got {self.transition_s}"
            )
        _set(self, "_half", self.period_s / 2.0)

    def sample(self, t: float) -> RefSample:
        """Setpoint at time t [s]."""
        amp = self.amplitude_m
        if t <= 0.0:
            return RefSample(self.offset_m, 0.0, 0.0, 0.0)
        half = self._half
        r = math.fmod(t, half)  # exact, in [0, half)
        k = round((t - r) / half)  # index of the half period we are in
        if r >= self.transition_s:  # plateau after transition k
            return RefSample(self.offset_m + (amp if k % 2 == 0 else -amp), 0.0, 0.0, 0.0)
        if k == 0:
            start, delta = 0.0, amp
        elif k % 2 == 1:
            start, delta = amp, -2.0 * amp
        else:
            start, delta = -amp, 2.0 * amp
        tr = self.transition_s
        s, d1, d2, d3 = smoothstep7(r / tr)
        dv = delta / tr
        da = dv / tr
        return RefSample(self.offset_m + start + delta * s, dv * d1, da * d2, da / tr * d3)

    def extremes(self, duration_s: float) -> Extremes:
        """offset +- |A|, and a full 2A transition's peak speed 2|A| s'(1/2) / T = 4.375 |A| / T
        (bounds; the first transition moves only |A|)."""
        a = abs(self.amplitude_m)
        v = 2.0 * a * SMOOTHSTEP7_D1_MAX / self.transition_s
        return Extremes(self.offset_m - a, self.offset_m + a, v)


# --------------------------------------------------------------------------------------------
# Shared pieces of the identification references


def _leibniz(
    e0: Num, e1: Num, e2: Num, e3: Num, s0: Num, s1: Num, s2: Num, s3: Num
) -> tuple[Num, Num, Num, Num]:
    """(E S), (E S)', (E S)'', (E S)''' from E, S and their first three derivatives (the
    product rule, binomial weights 1 2 1 and 1 3 3 1)."""
    return (
        e0 * s0,
        e1 * s0 + e0 * s1,
        e2 * s0 + 2.0 * e1 * s1 + e0 * s2,
        e3 * s0 + 3.0 * (e2 * s1 + e1 * s2) + e0 * s3,
    )


def _grid_extremes(
    x: np.ndarray, v: np.ndarray, a: np.ndarray, j: np.ndarray, h: float
) -> Extremes:
    """Extremes of samples spaced h apart, widened by what the grid can miss: between two
    samples an extremum of x lies at most h/2 from one, where v = 0, so it exceeds that sample
    by at most (h/2)^2 / 2 max|x''| = h^2 / 8 max|x''| (Taylor); likewise |v| by h^2/8 max|x'''|
    (max|x''|, max|x'''| taken on the grid: 32 or more samples a period make that exact to a
    few per mille of the widening, itself about half a per cent of the amplitude)."""
    mx = h * h / 8.0 * float(np.max(np.abs(a)))
    mv = h * h / 8.0 * float(np.max(np.abs(j)))
    return Extremes(float(np.min(x)) - mx, float(np.max(x)) + mx, float(np.max(np.abs(v))) + mv)


GRID_PER_PERIOD = 32  # samples per period of the highest frequency for the extremes' grids


# --------------------------------------------------------------------------------------------
# Chirp


@dataclass(frozen=True, slots=True)
class Chirp:
    """Swept sine x = offset + A(t) w(t) sin(phi(t)) from f0 to f1 over sweep_s = T, then held.

    Instantaneous frequency f(t) = phi'(t) / 2 pi:
      linear       f = f0 + k t, k = (f1 - f0) / T;  phi = 2 pi (f0 t + k t^2 / 2)
      logarithmic  f = f0 e^(b t), b = ln(f1/f0) / T; phi = 2 pi f0 (e^(b t) - 1) / b
    so phi' = 2 pi f, phi'' = 2 pi f', phi''' = 2 pi f'' (f^(n) = b^n f for the exponential).

    w is the taper: the septic smoothstep s7(t / taper_s) over the first taper_s and
    s7((T - t) / taper_s) over the last, 1 between. s7's value and first three derivatives
    vanish at both ends, so x, x', x'' and x''' are continuous at t = 0 and at T, where the
    sweep joins the rest at offset (a cosine fade's w'' does not vanish: x'' would jump at T).

    A(t) is the amplitude: A, or with a velocity limit v_max the smooth law
    A(f) = A / sqrt(1 + u^2), u = 2 pi f A / v_max: close to A where 2 pi f A << v_max, close to
    v_max / (2 pi f) above, and the sine's own velocity amplitude 2 pi f A(f) = v_max u /
    sqrt(1 + u^2) stays below v_max (the kink of min(A, v_max / 2 pi f) would make x'' jump).
    Its derivatives through u(t) by Faa di Bruno with h(u) = (1 + u^2)^(-1/2):
    h' = -u g^(-3/2), h'' = (2u^2 - 1) g^(-5/2), h''' = 3u (3 - 2u^2) g^(-7/2), g = 1 + u^2.
    The taper's and amplitude's derivatives add to the total speed; `extremes` samples it.

    For t <= 0 and t >= T: x = offset, v = a = j = 0 (held, not repeated).
    """

    amplitude_m: float
    f0_hz: float
    f1_hz: float
    sweep_s: float
    taper_s: float
    sweep: Literal["linear", "log"] = "linear"
    velocity_limit_mps: float | None = None
    offset_m: float = 0.0
    _b: float = field(init=False, repr=False, compare=False)  # k (linear) or b (log)
    _log: bool = field(init=False, repr=False, compare=False)
    _kappa: float = field(init=False, repr=False, compare=False)  # 2 pi A / v_max, or 0
    _tail: float = field(init=False, repr=False, compare=False)  # T - taper_s

    def __post_init__(self) -> None:
        _normalise(self, "amplitude_m", "f0_hz", "f1_hz", "sweep_s", "taper_s", "offset_m")
        if self.amplitude_m < 0.0:
            raise ValueError(f"amplitude_m must be >= 0, got {self.amplitude_m}")
        for name in ("f0_hz", "f1_hz", "sweep_s", "taper_s"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if self.taper_s > self.sweep_s / 2.0:
            raise ValueError(
                f"taper_s must be <= sweep_s / 2 = {self.sweep_s / 2.0}, got {self.taper_s}"
            )
        if self.sweep not in ("linear", "log"):
            raise ValueError(f"sweep must be 'linear' or 'log', got {self.sweep!r}")
        kappa = 0.0
        if self.velocity_limit_mps is not None:
            _normalise(self, "velocity_limit_mps")
            if not self.velocity_limit_mps > 0.0:
                raise ValueError(f"velocity_limit_mps must be > 0, got {self.velocity_limit_mps}")
            kappa = 2.0 * math.pi * self.amplitude_m / self.velocity_limit_mps
        log = self.sweep == "log" and self.f1_hz != self.f0_hz  # equal ends: a plain sine
        if log:
            b = math.log(self.f1_hz / self.f0_hz) / self.sweep_s
        else:
            b = (self.f1_hz - self.f0_hz) / self.sweep_s
        _set(self, "_b", b)
        _set(self, "_log", log)
        _set(self, "_kappa", kappa)
        _set(self, "_tail", self.sweep_s - self.taper_s)

    def sample(self, t: float) -> RefSample:
        """Setpoint at time t [s]."""
        if t <= 0.0 or t >= self.sweep_s:
            return RefSample(self.offset_m, 0.0, 0.0, 0.0)
        b, f0 = self._b, self.f0_hz
        tp = 2.0 * math.pi
        # instantaneous frequency f and its derivatives; phase phi and its derivatives
        if self._log:
            e = math.exp(b * t)
            f = f0 * e
            f1, f2 = b * f, b * b * f
            phi = tp * f0 * (e - 1.0) / b
        else:
            f, f1, f2 = f0 + b * t, b, 0.0
            phi = tp * t * (f0 + 0.5 * b * t)
        p1, p2, p3 = tp * f, tp * f1, tp * f2
        sn, cs = math.sin(phi), math.cos(phi)
        s1 = p1 * cs
        s2 = p2 * cs - p1 * p1 * sn
        s3 = p3 * cs - 3.0 * p1 * p2 * sn - p1 * p1 * p1 * cs
        # amplitude A(f(t)) and its derivatives
        a0 = self.amplitude_m
        if self._kappa:
            k = self._kappa
            u, u1, u2, u3 = k * f, k * f1, k * f2, k * b * f2 if self._log else 0.0
            g = 1.0 + u * u
            h0 = 1.0 / math.sqrt(g)
            gi = 1.0 / g
            h1 = -u * h0 * gi
            h2 = (2.0 * u * u - 1.0) * h0 * gi * gi
            h3 = 3.0 * u * (3.0 - 2.0 * u * u) * h0 * gi * gi * gi
            amp = a0
            a0 = amp * h0
            a1 = amp * h1 * u1
            a2 = amp * (h2 * u1 * u1 + h1 * u2)
            a3 = amp * (h3 * u1 * u1 * u1 + 3.0 * h2 * u1 * u2 + h1 * u3)
        else:
            a1 = a2 = a3 = 0.0
        # taper w and its derivatives
        ts = self.taper_s
        if t < ts:
            w0, w1, w2, w3 = smoothstep7(t / ts)
            w1, w2, w3 = w1 / ts, w2 / (ts * ts), w3 / (ts * ts * ts)
        elif t > self._tail:
            w0, w1, w2, w3 = smoothstep7((self.sweep_s - t) / ts)
            w1, w2, w3 = -w1 / ts, w2 / (ts * ts), -w3 / (ts * ts * ts)
        else:
            w0, w1, w2, w3 = 1.0, 0.0, 0.0, 0.0
        e0, e1, e2, e3 = _leibniz(a0, a1, a2, a3, w0, w1, w2, w3)
        x, v, a, j = _leibniz(e0, e1, e2, e3, sn, s1, s2, s3)
        return RefSample(self.offset_m + x, v, a, j)

    def extremes(self, duration_s: float) -> Extremes:
        """Sampled over the sweep's part of the run, GRID_PER_PERIOD a period of the highest
        frequency (`_grid_extremes`); the hold at offset is included."""
        return _chirp_extremes(self, min(duration_s, self.sweep_s))


@functools.lru_cache(maxsize=32)
def _chirp_extremes(ref: Chirp, span_s: float) -> Extremes:
    """`Chirp.extremes`, cached: planning a study builds the same chirp for every point."""
    n = max(2, math.ceil(span_s * max(ref.f0_hz, ref.f1_hz) * GRID_PER_PERIOD) + 1)
    h = span_s / (n - 1)
    rows = np.array([ref.sample(i * h) for i in range(n)], dtype=float).T
    x, v, a, j = rows
    ext = _grid_extremes(x, v, a, j, h)
    return Extremes(min(ext.x_min, ref.offset_m), max(ext.x_max, ref.offset_m), ext.v_max)


# --------------------------------------------------------------------------------------------
# Multisine


def multisine_harmonics(
    period_s: float,
    f_min_hz: float,
    f_max_hz: float,
    grid: Literal["harmonics", "linear", "log"] = "harmonics",
    n: int | None = None,
) -> tuple[int, ...]:
    """The harmonic numbers k (frequencies k / period_s) of a multisine in [f_min, f_max].

    harmonics: every k in range. linear / log: n frequencies spaced so from f_min to f_max,
    each rounded to the nearest harmonic, so the signal repeats exactly every period_s and a
    DFT over whole periods has no leakage; ValueError if two round to the same harmonic (a
    longer period makes the grid finer)."""
    if not (period_s > 0.0 and 0.0 < f_min_hz <= f_max_hz):
        raise ValueError(
            f"expected period_s > 0 and 0 < f_min_hz <= f_max_hz, got {period_s}, {f_min_hz}, "
            f"{f_max_hz}"
        )
    lo, hi = math.ceil(f_min_hz * period_s - 1e-9), math.floor(f_max_hz * period_s + 1e-9)
    if grid == "harmonics":
        if hi < lo:
            raise ValueError(
                f"no harmonic of 1/period_s = {1.0 / period_s:g} Hz lies in "
                f"[{f_min_hz:g}, {f_max_hz:g}] Hz; use a longer period_s"
            )
        return tuple(range(max(lo, 1), hi + 1))
    if n is None or n < 1:
        raise ValueError(f"a {grid} grid needs n_freqs >= 1, got {n}")
    if n == 1:
        fs = [f_min_hz]
    elif grid == "linear":
        fs = [f_min_hz + (f_max_hz - f_min_hz) * i / (n - 1) for i in range(n)]
    elif grid == "log":
        r = f_max_hz / f_min_hz
        fs = [f_min_hz * r ** (i / (n - 1)) for i in range(n)]
    else:
        raise ValueError(f"grid must be harmonics, linear or log, got {grid!r}")
    ks = [max(1, round(f * period_s)) for f in fs]
    if len(set(ks)) < len(ks):
        raise ValueError(
            f"{n} {grid}-spaced frequencies from {f_min_hz:g} to {f_max_hz:g} Hz do not fall "
            f"on distinct harmonics of 1/period_s = {1.0 / period_s:g} Hz; use a longer "
            "period_s or fewer n_freqs"
        )
    return tuple(ks)


def _lines(n: int, bins: tuple[int, ...], values: np.ndarray) -> np.ndarray:
    """The one-sided spectrum of an n-point signal with `values` at `bins` (for irfft)."""
    out = np.zeros(n // 2 + 1, dtype=complex)
    out[list(bins)] = values
    return out


def schroeder_phases(n: int) -> tuple[float, ...]:
    """Schroeder's phases phi_k = -pi k (k - 1) / n, k = 1..n, for n equal-amplitude cosines:
    a crest factor about 1.7 (one sine's is sqrt 2) instead of zero phases' sqrt(2 n)
    (M. R. Schroeder, IEEE Trans. Inf. Theory 16 (1970) 85-89)."""
    return tuple(-math.pi * k * (k - 1) / n for k in range(1, n + 1))


def random_phases(n: int, seed: int) -> tuple[float, ...]:
    """n phases uniform on [0, 2 pi) from numpy's default_rng(seed): a random-phase
    multisine, the smooth counterpart of a PRBS for identification."""
    rng = np.random.default_rng(seed)
    return tuple(float(p) for p in rng.uniform(0.0, 2.0 * math.pi, n))


@dataclass(frozen=True, slots=True)
class Multisine:
    """x = offset + w(t) sum_k c cos(2 pi k t / P + phi_k) over the given harmonics k.

    Cosines, as Schroeder wrote his phases for (zero phases then all peak together at t = 0:
    crest factor sqrt(2 N)). Equal amplitudes c, scaled at construction so max |x - offset|
    over a period is amplitude_m: the period is sampled on a grid of GRID_PER_PERIOD points a
    period of the highest harmonic, the largest sample refined by Newton (`_multisine_unit`).
    w fades the sum in with the septic smoothstep s7(t / fade_in_s) (w = 1 after, no fade for
    0), so a piston at rest at offset starts with no tracking error; derivatives by the
    product rule.
    For t <= 0: with a fade x = offset, v = a = j = 0; without, the sum's value at t = 0.
    """

    amplitude_m: float
    period_s: float
    harmonics: tuple[int, ...]
    phases_rad: tuple[float, ...]
    fade_in_s: float = 0.0
    offset_m: float = 0.0
    _w: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _c: float = field(init=False, repr=False, compare=False)  # c, then c w^n, n = 1..3
    _cw1: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _cw2: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _cw3: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _ext: Extremes = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _normalise(self, "amplitude_m", "period_s", "fade_in_s", "offset_m")
        if not self.amplitude_m > 0.0:
            raise ValueError(f"amplitude_m must be > 0, got {self.amplitude_m}")
        if not self.period_s > 0.0:
            raise ValueError(f"period_s must be > 0, got {self.period_s}")
        if self.fade_in_s < 0.0:
            raise ValueError(f"fade_in_s must be >= 0, got {self.fade_in_s}")
        ks = tuple(int(k) for k in self.harmonics)
        if not ks or min(ks) < 1 or len(set(ks)) < len(ks):
            raise ValueError(f"harmonics must be distinct integers >= 1, got {self.harmonics}")
        phases = tuple(_num("phases_rad", p) for p in self.phases_rad)
        if len(phases) != len(ks):
            raise ValueError(f"{len(ks)} harmonics but {len(phases)} phases")
        _set(self, "harmonics", ks)
        _set(self, "phases_rad", phases)
        peak, unit = _multisine_unit(self.period_s, ks, phases, self.fade_in_s)
        c = self.amplitude_m / peak
        w = [2.0 * math.pi * k / self.period_s for k in ks]
        _set(self, "_w", tuple(w))
        _set(self, "_c", c)
        _set(self, "_cw1", tuple(c * x for x in w))
        _set(self, "_cw2", tuple(c * x * x for x in w))
        _set(self, "_cw3", tuple(c * x**3 for x in w))
        a, off = self.amplitude_m, self.offset_m
        _set(self, "_ext", Extremes(off + a * unit.x_min, off + a * unit.x_max, a * unit.v_max))

    def sample(self, t: float) -> RefSample:
        """Setpoint at time t [s]."""
        if t <= 0.0:
            if self.fade_in_s > 0.0:
                return RefSample(self.offset_m, 0.0, 0.0, 0.0)
            t = 0.0
        r = math.fmod(t, self.period_s)  # periodic: keeps the sines' arguments small
        x = v = a = j = 0.0
        for w, ph, c1, c2, c3 in zip(
            self._w, self.phases_rad, self._cw1, self._cw2, self._cw3, strict=True
        ):
            th = w * r + ph
            s = math.sin(th)
            co = math.cos(th)
            x += co
            v -= c1 * s
            a -= c2 * co
            j += c3 * s
        x *= self._c
        fade = self.fade_in_s
        if t < fade:
            w0, w1, w2, w3 = smoothstep7(t / fade)
            x, v, a, j = _leibniz(
                w0, w1 / fade, w2 / (fade * fade), w3 / (fade * fade * fade), x, v, a, j
            )
        return RefSample(self.offset_m + x, v, a, j)

    def extremes(self, duration_s: float) -> Extremes:
        """Over a period (and the fade-in), from the grid at construction (`_grid_extremes`)."""
        return self._ext


@functools.lru_cache(maxsize=32)
def _multisine_unit(
    period_s: float, ks: tuple[int, ...], phases: tuple[float, ...], fade_in_s: float
) -> tuple[float, Extremes]:
    """The peak of sum_k cos(w_k t + phi_k) over a period, and the extremes of the multisine
    scaled to amplitude 1 about 0 (steady and fade-in); cached, as planning a study builds the
    same multisine for every point.

    One period of the sum and its derivatives on a grid of GRID_PER_PERIOD points a period of
    the highest harmonic: the inverse real DFT of the lines (n/2) e^(i phi_k) (i w_k)^d at bins
    k gives sum_k w_k^d Re(i^d e^(i theta_k)) exactly, in O(n log n) (a sin/cos table would be
    n x N). The largest sample is refined by Newton steps on x' = 0."""
    w = np.array([2.0 * math.pi * k / period_s for k in ks])
    ph = np.array(phases)
    n = GRID_PER_PERIOD * max(ks)
    h = period_s / n
    x, v, a, j = (
        np.fft.irfft(_lines(n, ks, 0.5 * n * np.exp(1j * ph) * (1j * w) ** d), n) for d in range(4)
    )
    i = int(np.argmax(np.abs(x)))
    tk = i * h
    for _ in range(4):  # Newton on x' = 0 from the largest sample
        thk = w * tk + ph
        tk -= float(np.sin(thk) @ w) / float(np.cos(thk) @ w**2)
    refined = abs(float(np.cos(w * tk + ph).sum()))  # a value x takes, so <= the peak
    peak = max(float(np.abs(x[i])), refined if math.isfinite(refined) else 0.0)
    c = 1.0 / peak
    ext = _grid_extremes(c * x, c * v, c * a, c * j, h)
    if fade_in_s > 0.0:  # the fade-in on the same grid (periodic), w and its w' by Leibniz
        tf = np.arange(math.ceil(fade_in_s / h) + 1) * h
        m = np.arange(tf.size) % n
        w0, w1, w2, w3 = smoothstep7(np.minimum(tf / fade_in_s, 1.0))
        f = fade_in_s
        terms = (w0, w1 / f, w2 / f**2, w3 / f**3, c * x[m], c * v[m], c * a[m], c * j[m])
        faded = _grid_extremes(*_leibniz(*terms), h)
        ext = Extremes(
            min(ext.x_min, faded.x_min), max(ext.x_max, faded.x_max), max(ext.v_max, faded.v_max)
        )
    return peak, ext


# --------------------------------------------------------------------------------------------
# Smoothed PRBS


def mls_bits(order: int) -> tuple[int, ...]:
    """The maximum-length sequence of 2^order - 1 bits (scipy.signal.max_len_seq's LFSR)."""
    from scipy.signal import max_len_seq  # only when a PRBS is built

    seq, _ = max_len_seq(order)
    return tuple(int(b) for b in seq)


@dataclass(frozen=True, slots=True)
class Prbs:
    """A maximum-length binary sequence as a position: offset + A for a 1 bit, offset - A for a
    0, each bit lasting bit_s, repeated every (2^order - 1) bit_s.

    Where a bit differs from the one before, the move takes transition_s (<= bit_s) along the
    septic smoothstep, so x' to x''' exist and are continuous (as in NearRectangular). The
    first bit starts from offset (a half move), so a piston at rest at offset starts with no
    tracking error. For t <= 0: x = offset, v = a = j = 0.
    """

    amplitude_m: float
    order: int
    bit_s: float
    transition_s: float
    offset_m: float = 0.0
    _levels: tuple[float, ...] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _normalise(self, "amplitude_m", "bit_s", "transition_s", "offset_m")
        if not 2 <= int(self.order) <= 24:
            raise ValueError(f"order must be 2..24, got {self.order}")
        if not self.bit_s > 0.0:
            raise ValueError(f"bit_s must be > 0, got {self.bit_s}")
        if not 0.0 < self.transition_s <= self.bit_s:
            raise ValueError(f"transition_s must be in (0, bit_s], got {self.transition_s}")
        a = self.amplitude_m
        _set(self, "_levels", tuple(a if b else -a for b in mls_bits(int(self.order))))

    def sample(self, t: float) -> RefSample:
        """Setpoint at time t [s]."""
        if t <= 0.0:
            return RefSample(self.offset_m, 0.0, 0.0, 0.0)
        levels = self._levels
        r = math.fmod(t, self.bit_s)
        i = round((t - r) / self.bit_s)  # the bit we are in
        n = len(levels)
        now = levels[i % n]
        if r >= self.transition_s:
            return RefSample(self.offset_m + now, 0.0, 0.0, 0.0)
        before = levels[(i - 1) % n] if i > 0 else 0.0
        if before == now:
            return RefSample(self.offset_m + now, 0.0, 0.0, 0.0)
        tr = self.transition_s
        s, d1, d2, d3 = smoothstep7(r / tr)
        delta = now - before
        dv = delta / tr
        da = dv / tr
        return RefSample(self.offset_m + before + delta * s, dv * d1, da * d2, da / tr * d3)

    def extremes(self, duration_s: float) -> Extremes:
        """offset +- |A| and a full 2A move's peak speed 4.375 |A| / transition_s (bounds)."""
        a = abs(self.amplitude_m)
        v = 2.0 * a * SMOOTHSTEP7_D1_MAX / self.transition_s
        return Extremes(self.offset_m - a, self.offset_m + a, v)


# --------------------------------------------------------------------------------------------
# A reference read from a file


MIN_FILE_ROWS = 6  # a quintic spline needs k + 1 = 6 points


def read_reference_csv(path: Path) -> tuple[list[float], list[float]]:
    """Columns t [s], x [m] of a CSV file (comma, or whitespace, separated); one header row
    optional (a first row that is not two numbers), blank lines and lines starting with #
    skipped. ValueError naming the file and line for a row that is not two finite numbers, a
    t that does not increase, or fewer than MIN_FILE_ROWS rows."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the reference file: {exc.strerror or exc}") from None
    ts: list[float] = []
    xs: list[float] = []
    first = True
    for lineno, line in enumerate(text.splitlines(), start=1):
        stripped = line.strip()
        if not stripped or stripped.startswith("#"):
            continue
        fields = [f.strip() for f in stripped.replace(",", " ").split()]
        try:
            values = [float(f) for f in fields]
        except ValueError:
            values = None
        if values is None and first:
            first = False  # the header
            continue
        first = False
        if values is None or len(values) != 2 or not all(math.isfinite(v) for v in values):
            raise ValueError(
                f"{path}:{lineno}: expected two finite numbers t [s], x [m]; got {stripped!r}"
            )
        t, x = values
        if ts and not t > ts[-1]:
            raise ValueError(
                f"{path}:{lineno}: t = {t:g} s does not increase (the row before has "
                f"t = {ts[-1]:g} s)"
            )
        ts.append(t)
        xs.append(x)
    if len(ts) < MIN_FILE_ROWS:
        raise ValueError(
            f"{path}: {len(ts)} data rows; the quintic spline through them needs at least "
            f"{MIN_FILE_ROWS}"
        )
    return ts, xs


@dataclass(frozen=True, slots=True)
class FileReference:
    """A reference read from a CSV of (t, x) rows, through a quintic smoothing spline.

    Quintic (scipy.interpolate.make_splrep, k = 5) rather than scipy's cubic
    make_smoothing_spline: a cubic's x''' is piecewise constant and jumps at every knot, the
    quintic's is continuous (C^4), and the controllers use x'''. smoothing_m is the RMS
    deviation allowed from the rows (FITPACK's s = n smoothing_m^2): 0 interpolates every
    row; a measured or noisy trajectory wants about its noise level. Outside [t_first, t_last]
    the end values are held with v = a = j = 0 (x is continuous there, v in general is not:
    a file that starts and ends at rest joins smoothly).

    The spline is held as its piecewise polynomial (plain floats), so `sample` is a bisection
    and Horner's rule; the extremes are exact: the ends and the roots of x' (x'') per piece.
    """

    path: str
    smoothing_m: float = 0.0
    _breaks: tuple[float, ...] = field(init=False, repr=False, compare=False)
    _coefs: tuple[tuple[float, ...], ...] = field(init=False, repr=False, compare=False)
    _ext: Extremes = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _normalise(self, "smoothing_m")
        if self.smoothing_m < 0.0:
            raise ValueError(f"smoothing_m must be >= 0, got {self.smoothing_m}")
        from scipy.interpolate import PPoly, make_splrep  # only when a file reference is built

        ts, xs = read_reference_csv(Path(self.path))
        t = np.array(ts)
        spline = make_splrep(t, np.array(xs), k=5, s=len(ts) * self.smoothing_m**2)
        pp = PPoly.from_spline(spline)
        # keep the pieces inside the data span (FITPACK pads the knot vector at both ends)
        keep = [i for i in range(len(pp.x) - 1) if pp.x[i + 1] > pp.x[i]]
        lo = [float(pp.x[i]) for i in keep]
        _set(self, "_breaks", (*lo, float(t[-1])))
        # PPoly stores the highest power first, in the local variable t - x[i]
        _set(self, "_coefs", tuple(tuple(float(c) for c in pp.c[:, i]) for i in keep))
        d1 = pp.derivative(1)
        xt = [float(t[0]), float(t[-1]), *(float(r) for r in d1.roots(extrapolate=False))]
        vt = [
            float(t[0]),
            float(t[-1]),
            *(float(r) for r in pp.derivative(2).roots(extrapolate=False)),
        ]
        x_at = [self.sample(s).x for s in xt if t[0] <= s <= t[-1]]
        v_at = [abs(self._inside(s)[1]) for s in vt if t[0] <= s <= t[-1]]
        _set(self, "_ext", Extremes(min(x_at), max(x_at), max(v_at)))

    def _inside(self, t: float) -> tuple[float, float, float, float]:
        """x and its derivatives on the spline, t inside the span (Horner on the piece)."""
        b = self._breaks
        i = min(max(bisect.bisect_right(b, t) - 1, 0), len(self._coefs) - 1)
        u = t - b[i]
        c5, c4, c3, c2, c1, c0 = self._coefs[i]
        x = c0 + u * (c1 + u * (c2 + u * (c3 + u * (c4 + u * c5))))
        v = c1 + u * (2.0 * c2 + u * (3.0 * c3 + u * (4.0 * c4 + u * 5.0 * c5)))
        a = 2.0 * c2 + u * (6.0 * c3 + u * (12.0 * c4 + u * 20.0 * c5))
        j = 6.0 * c3 + u * (24.0 * c4 + u * 60.0 * c5)
        return x, v, a, j

    def sample(self, t: float) -> RefSample:
        """Setpoint at time t [s]; the end values held outside the file's span."""
        b = self._breaks
        if t <= b[0]:
            return RefSample(self._inside(b[0])[0], 0.0, 0.0, 0.0)
        if t >= b[-1]:
            return RefSample(self._inside(b[-1])[0], 0.0, 0.0, 0.0)
        x, v, a, j = self._inside(t)
        return RefSample(x, v, a, j)

    def extremes(self, duration_s: float) -> Extremes:
        """Over the file's span (exact, from the spline's pieces; the held ends add nothing)."""
        return self._ext


# --------------------------------------------------------------------------------------------
# Bandwidth: the highest frequency of interest, against which the control rate is checked

RISE_TIME_BANDWIDTH = 0.35  # f = 0.35 / t_r(10-90 %): the rise-time rule of a first-order lag
# smoothstep7's 10-90 % rise, as a fraction of the transition: s(0.278602) = 0.1, s = 0.9 at
# 1 - 0.278602 (symmetric); tests/test_references.py finds it by bisection
SMOOTHSTEP7_RISE = 0.4427959
LINEAR_RISE = 0.8  # a linear ramp's 10-90 % rise, as a fraction of its duration

# --------------------------------------------------------------------------------------------
# Config (the experiment YAML's ``reference:`` block)


class SineConfig(Strict):
    """Sinusoidal setpoint x = offset + A sin(2 pi f t + phase)."""

    kind: Literal["sine"] = Field(description="selects a sinusoidal reference")
    amplitude_m: float = Field(ge=0, allow_inf_nan=False, description="amplitude A [m], >= 0")
    frequency_hz: float = Field(gt=0, allow_inf_nan=False, description="frequency f [Hz]")
    offset_m: float = Field(default=0.0, allow_inf_nan=False, description="centre position [m]")
    phase_rad: float = Field(
        default=0.0, allow_inf_nan=False, description="phase at t = 0 [rad]; 0 starts at offset"
    )

    def bandwidth(self) -> tuple[float, str]:
        """The highest frequency of interest [Hz], and what it is."""
        return self.frequency_hz, "the sine's frequency"


class StepConfig(Strict):
    """Step from initial to final at t_step, optionally as a ramp at a limited speed."""

    kind: Literal["step"] = Field(description="selects a step reference")
    final_m: float = Field(allow_inf_nan=False, description="position after the step [m]")
    t_step_s: float = Field(
        default=0.0, ge=0, allow_inf_nan=False, description="time the step starts [s]"
    )
    initial_m: float = Field(
        default=0.0, allow_inf_nan=False, description="position before the step [m]"
    )
    rate_limit_mps: float | None = Field(
        default=None,
        gt=0,
        allow_inf_nan=False,
        description="if set, move as a ramp at this speed [m/s] instead of jumping",
    )

    def bandwidth(self) -> tuple[float, str] | None:
        """A ramp's corner 0.35 / t_r from its 10-90 % rise time t_r = 0.8 |final - initial| /
        rate_limit [Hz]; None for a jump (its spectrum has no highest frequency: a step tests
        the loop, it is not a signal to sample) or no move."""
        move = abs(self.final_m - self.initial_m)
        if self.rate_limit_mps is None or move == 0.0:
            return None
        t_r = LINEAR_RISE * move / self.rate_limit_mps
        return RISE_TIME_BANDWIDTH / t_r, f"the ramp's corner (10-90 % rise {t_r:.3g} s)"


class NearRectangularConfig(Strict):
    """Square wave about offset with smooth (septic smoothstep, bounded-jerk) transitions."""

    kind: Literal["near_rectangular"] = Field(description="selects a near-rectangular reference")
    amplitude_m: float = Field(
        allow_inf_nan=False,
        description="plateau height A [m] about offset; the sign sets the first move's direction",
    )
    period_s: float = Field(gt=0, allow_inf_nan=False, description="full period (+A and -A) [s]")
    transition_s: float = Field(
        gt=0, allow_inf_nan=False, description="duration of each transition [s], <= period_s / 2"
    )
    offset_m: float = Field(
        default=0.0, allow_inf_nan=False, description="centre and starting position [m]"
    )

    @model_validator(mode="after")
    def _transition_fits(self) -> NearRectangularConfig:
        if self.transition_s > self.period_s / 2.0:
            raise ValueError("transition_s must be <= period_s / 2")
        return self

    def bandwidth(self) -> tuple[float, str]:
        """The transitions' corner 0.35 / t_r [Hz], t_r their 10-90 % rise time (0.443
        transition_s for the septic smoothstep)."""
        t_r = SMOOTHSTEP7_RISE * self.transition_s
        return RISE_TIME_BANDWIDTH / t_r, f"the transitions' corner (10-90 % rise {t_r:.3g} s)"


class ChirpConfig(Strict):
    """Swept sine from f0 to f1 (linear or log), faded in and out, then held at offset.

    Optionally with an amplitude that falls with frequency to bound the speed (`Chirp`)."""

    kind: Literal["chirp"] = Field(description="selects a swept-sine (chirp) reference")
    amplitude_m: float = Field(ge=0, allow_inf_nan=False, description="amplitude A [m], >= 0")
    f0_hz: float = Field(gt=0, allow_inf_nan=False, description="start frequency [Hz]")
    f1_hz: float = Field(gt=0, allow_inf_nan=False, description="end frequency [Hz]")
    sweep_s: float = Field(
        gt=0, allow_inf_nan=False, description="sweep duration T [s]; after it x holds offset"
    )
    sweep: Literal["linear", "log"] = Field(
        default="linear",
        description="linear: f rises at a constant rate; log: exponentially (equal time per "
        "octave)",
    )
    taper_s: float = Field(
        gt=0,
        allow_inf_nan=False,
        description="fade in over the first and out over the last taper_s [s] (septic "
        "smoothstep: x'' and x''' stay continuous), <= sweep_s / 2",
    )
    velocity_limit_mps: float | None = Field(
        default=None,
        gt=0,
        allow_inf_nan=False,
        description="if set, the amplitude falls with frequency as A / sqrt(1 + (2 pi f A / "
        "v)^2), so the sine's velocity amplitude stays below v [m/s]",
    )
    offset_m: float = Field(
        default=0.0, allow_inf_nan=False, description="centre, start and end position [m]"
    )

    @model_validator(mode="after")
    def _taper_fits(self) -> ChirpConfig:
        if self.taper_s > self.sweep_s / 2.0:
            raise ValueError("taper_s must be <= sweep_s / 2")
        return self

    def bandwidth(self) -> tuple[float, str]:
        """The sweep's highest frequency [Hz]."""
        return max(self.f0_hz, self.f1_hz), "the chirp's highest frequency"


class MultisineConfig(Strict):
    """Equal-amplitude cosines on harmonics of 1/period_s, Schroeder phases, a given peak.

    Schroeder's phases give a low crest factor (about 1.7); see `Multisine`."""

    kind: Literal["multisine"] = Field(description="selects a Schroeder-phased multisine")
    amplitude_m: float = Field(
        gt=0, allow_inf_nan=False, description="peak |x - offset| over a period [m]"
    )
    period_s: float = Field(
        gt=0,
        allow_inf_nan=False,
        description="the signal's period P [s]: every frequency is a harmonic k / P",
    )
    f_min_hz: float = Field(gt=0, allow_inf_nan=False, description="lowest frequency [Hz]")
    f_max_hz: float = Field(gt=0, allow_inf_nan=False, description="highest frequency [Hz]")
    grid: Literal["harmonics", "linear", "log"] = Field(
        default="harmonics",
        description="harmonics: every harmonic of 1/P in [f_min, f_max]; linear / log: "
        "n_freqs frequencies so spaced, each rounded to the nearest harmonic",
    )
    n_freqs: int | None = Field(
        default=None, ge=1, description="number of frequencies of a linear or log grid"
    )
    fade_in_s: float | None = Field(
        default=None,
        ge=0,
        allow_inf_nan=False,
        description="fade the sum in over this time [s] (septic smoothstep; null: one "
        "period, 0: none, the sum starts at its value at t = 0)",
    )
    offset_m: float = Field(default=0.0, allow_inf_nan=False, description="centre position [m]")

    @model_validator(mode="after")
    def _grid_fits(self) -> MultisineConfig:
        if self.f_min_hz > self.f_max_hz:
            raise ValueError("f_min_hz must be <= f_max_hz")
        if self.grid == "harmonics" and self.n_freqs is not None:
            raise ValueError("n_freqs is for a linear or log grid; harmonics takes all in range")
        self.harmonics()  # ValueError if the grid is empty or two frequencies share a harmonic
        return self

    def harmonics(self) -> tuple[int, ...]:
        """The harmonic numbers k of the grid (`multisine_harmonics`)."""
        return multisine_harmonics(
            self.period_s, self.f_min_hz, self.f_max_hz, self.grid, self.n_freqs
        )

    def phases(self) -> tuple[float, ...]:
        """Schroeder's phases for the grid's components."""
        return schroeder_phases(len(self.harmonics()))

    def bandwidth(self) -> tuple[float, str]:
        """The highest harmonic's frequency [Hz]."""
        return max(self.harmonics()) / self.period_s, "the multisine's highest frequency"


class RandomPhaseConfig(MultisineConfig):
    """The multisine with phases uniform from a seed: a smooth PRBS-like excitation.

    For identification: each seed one realisation, the spectrum on the grid alone."""

    kind: Literal["random_phase"] = Field(  # type: ignore[assignment]
        description="selects a random-phase multisine"
    )
    seed: int = Field(default=0, ge=0, description="seeds the phases (numpy default_rng)")

    def phases(self) -> tuple[float, ...]:
        """Phases uniform on [0, 2 pi) from the seed (`random_phases`)."""
        return random_phases(len(self.harmonics()), self.seed)


class PrbsConfig(Strict):
    """Maximum-length binary sequence of +-A about offset, with smoothstep transitions.

    The septic smoothstep's transitions make x', x'' and x''' exist (`Prbs`)."""

    kind: Literal["prbs"] = Field(description="selects a smoothed PRBS reference")
    amplitude_m: float = Field(
        allow_inf_nan=False, description="level A [m]: a 1 bit is offset + A, a 0 offset - A"
    )
    order: int = Field(
        ge=2, le=24, description="LFSR order n: the sequence repeats after 2^n - 1 bits"
    )
    bit_s: float = Field(gt=0, allow_inf_nan=False, description="duration of one bit [s]")
    transition_s: float = Field(
        gt=0, allow_inf_nan=False, description="duration of each level change [s], <= bit_s"
    )
    offset_m: float = Field(
        default=0.0, allow_inf_nan=False, description="centre and starting position [m]"
    )

    @model_validator(mode="after")
    def _transition_fits(self) -> PrbsConfig:
        if self.transition_s > self.bit_s:
            raise ValueError("transition_s must be <= bit_s")
        return self

    def bandwidth(self) -> tuple[float, str]:
        """The transitions' corner 0.35 / t_r [Hz], as for near_rectangular."""
        t_r = SMOOTHSTEP7_RISE * self.transition_s
        return RISE_TIME_BANDWIDTH / t_r, f"the transitions' corner (10-90 % rise {t_r:.3g} s)"


class FileConfig(Strict):
    """A trajectory from a CSV file of (t, x) rows, through a quintic smoothing spline.

    The spline gives x', x'' and x''' (`FileReference`); outside the file's span the end
    values are held."""

    kind: Literal["file"] = Field(description="selects a reference read from a CSV file")
    path: str = Field(
        description="CSV file with columns t [s], x [m] (header row optional, # comments), "
        "relative to the experiment file"
    )
    smoothing_m: float = Field(
        default=0.0,
        ge=0,
        allow_inf_nan=False,
        description="RMS deviation the spline may keep from the rows [m] (FITPACK s = n "
        "smoothing^2); 0 interpolates every row",
    )

    def bandwidth(self) -> None:
        """None: the content is only known once the file is read; the pre-arming check holds
        its extremes against the stroke and speed limits."""
        return None


ReferenceConfig = Annotated[
    SineConfig
    | StepConfig
    | NearRectangularConfig
    | ChirpConfig
    | MultisineConfig
    | RandomPhaseConfig
    | PrbsConfig
    | FileConfig,
    Field(discriminator="kind"),
]


# the rate rule: at or below NYQUIST x bandwidth a run is refused, below WARN_SAMPLES x it is warned
NYQUIST = 2.0
WARN_SAMPLES = 20.0  # the ZOH's half-period delay lags f by 180 f / rate degrees: 9 deg at 20 f


def rate_problem(cfg: ReferenceConfig, rate_hz: float) -> tuple[str, str] | None:
    """('refuse' | 'warn', why) when `rate_hz` is too slow for the reference's bandwidth:
    refused at or below NYQUIST x bandwidth (the samples cannot represent it), warned below
    WARN_SAMPLES x (sampling alone costs a large part of the tracking; README, Safety)."""
    bw = cfg.bandwidth()
    if bw is None:
        return None
    f, what = bw
    if rate_hz <= NYQUIST * f:
        return "refuse", (
            f"{rate_hz:g} Hz is not above {NYQUIST:g} x the reference's bandwidth ({f:.3g} Hz, "
            f"{what}): its samples cannot represent it (Nyquist); use more than "
            f"{NYQUIST * f:.3g} Hz"
        )
    if rate_hz < WARN_SAMPLES * f:
        lag = 180.0 * f / rate_hz
        return "warn", (
            f"{rate_hz:g} Hz is below {WARN_SAMPLES:g} x the reference's bandwidth ({f:.3g} Hz, "
            f"{what}): the zero-order hold alone lags it by {lag:.3g} deg; "
            f"{WARN_SAMPLES * f:.3g} Hz or more is advised"
        )
    return None


def build_reference(cfg: ReferenceConfig) -> BoundedReference:
    """The reference described by a validated ``reference:`` config block (a file
    reference's path as given: `config.load_experiment` makes it relative to the experiment)."""
    if isinstance(cfg, SineConfig):
        return Sine(cfg.amplitude_m, cfg.frequency_hz, cfg.offset_m, cfg.phase_rad)
    if isinstance(cfg, StepConfig):
        return Step(cfg.final_m, cfg.t_step_s, cfg.initial_m, cfg.rate_limit_mps)
    if isinstance(cfg, NearRectangularConfig):
        return NearRectangular(cfg.amplitude_m, cfg.period_s, cfg.transition_s, cfg.offset_m)
    if isinstance(cfg, ChirpConfig):
        return Chirp(
            cfg.amplitude_m,
            cfg.f0_hz,
            cfg.f1_hz,
            cfg.sweep_s,
            cfg.taper_s,
            cfg.sweep,
            cfg.velocity_limit_mps,
            cfg.offset_m,
        )
    if isinstance(cfg, MultisineConfig):  # and RandomPhaseConfig: the phases differ
        fade = cfg.period_s if cfg.fade_in_s is None else cfg.fade_in_s
        return Multisine(
            cfg.amplitude_m, cfg.period_s, cfg.harmonics(), cfg.phases(), fade, cfg.offset_m
        )
    if isinstance(cfg, PrbsConfig):
        return Prbs(cfg.amplitude_m, cfg.order, cfg.bit_s, cfg.transition_s, cfg.offset_m)
    if isinstance(cfg, FileConfig):
        return FileReference(cfg.path, cfg.smoothing_m)
    raise TypeError(f"not a reference config: {cfg!r}")

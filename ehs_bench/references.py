"""Position setpoints for the controller, with their first three derivatives given analytically.

The dissertation's controllers need xd, xd', xd'' and xd''' (backstepping / flatness-based laws
differentiate the reference), so every reference returns all four in closed form rather than
leaving the controller to differentiate numerically. References are pure functions of time:
the runner calls ``sample(t)`` every control cycle, so ``sample`` uses plain floats and
``math`` only (no numpy, no allocation beyond the returned ``RefSample``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Annotated, Literal, NamedTuple, Protocol

from pydantic import Field, model_validator

from drivers.schema import Strict

__all__ = [
    "NearRectangular",
    "NearRectangularConfig",
    "RefSample",
    "Reference",
    "ReferenceConfig",
    "Sine",
    "SineConfig",
    "Step",
    "StepConfig",
    "build_reference",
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


class Reference(Protocol):
    """A position setpoint as a pure function of time t [s] since the experiment started."""

    def sample(self, t: float) -> RefSample: ...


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


# --------------------------------------------------------------------------------------------
# Near-rectangular


def smoothstep7(tau: float) -> tuple[float, float, float, float]:
    """Septic smoothstep s(tau) = 35 tau^4 - 84 tau^5 + 70 tau^6 - 20 tau^7 and s', s'', s'''.

    s(0) = 0, s(1) = 1 and s', s'', s''' vanish at both ends, so a transition built from it
    joins constant plateaus with continuous velocity, acceleration and jerk.
    With u = tau (1 - tau): s' = 140 u^3, s'' = 420 u^2 (1 - 2 tau), s''' = 840 u (1 - 5 u);
    max |s'''| = 52.5 at tau = 1/2. Valid for tau in [0, 1].
    """
    t2 = tau * tau
    s = t2 * t2 * (35.0 + tau * (-84.0 + tau * (70.0 - 20.0 * tau)))
    d1 = t2 * tau * (140.0 + tau * (-420.0 + tau * (420.0 - 140.0 * tau)))
    d2 = t2 * (420.0 + tau * (-1680.0 + tau * (2100.0 - 840.0 * tau)))
    d3 = tau * (840.0 + tau * (-5040.0 + tau * (8400.0 - 4200.0 * tau)))
    return s, d1, d2, d3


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


ReferenceConfig = Annotated[
    SineConfig | StepConfig | NearRectangularConfig, Field(discriminator="kind")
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


def build_reference(cfg: ReferenceConfig) -> Reference:
    """The reference described by a validated ``reference:`` config block."""
    if isinstance(cfg, SineConfig):
        return Sine(cfg.amplitude_m, cfg.frequency_hz, cfg.offset_m, cfg.phase_rad)
    if isinstance(cfg, StepConfig):
        return Step(cfg.final_m, cfg.t_step_s, cfg.initial_m, cfg.rate_limit_mps)
    if isinstance(cfg, NearRectangularConfig):
        return NearRectangular(cfg.amplitude_m, cfg.period_s, cfg.transition_s, cfg.offset_m)
    raise TypeError(f"not a reference config: {cfg!r}")

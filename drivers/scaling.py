"""Raw counts <-> SI units at the driver edge: one scale per device, shared by its driver and
its twin. `drivers.codec` turns these into the payloads that go on the wire."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import partial
from operator import mul

SETPOINT_FULL_SCALE = 16384  # CiA 408 style: +-16384 counts = +-100 % (rated current)
INT16_MIN, INT16_MAX = -32768, 32767


@dataclass(frozen=True, slots=True)
class LinearScale:
    """An ADC channel: counts 0..max_count (2**bits - 1) span [lo, hi] in SI units.

    The conversions are `drivers.codec.SensorCodec`'s (quantisation with the rails' status
    bits); the constants they use are computed here, once."""

    lo: float
    hi: float
    bits: int
    max_count: int = field(init=False, repr=False)
    counts_per_unit: float = field(init=False, repr=False)
    units_per_count: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.hi > self.lo:
            raise ValueError(f"scale range must have hi > lo, got [{self.lo}, {self.hi}]")
        if not 1 <= self.bits <= 32:
            raise ValueError(f"ADC bits must be in 1..32, got {self.bits}")
        top = (1 << self.bits) - 1
        object.__setattr__(self, "max_count", top)
        object.__setattr__(self, "counts_per_unit", top / (self.hi - self.lo))
        object.__setattr__(self, "units_per_count", (self.hi - self.lo) / top)

    @property
    def resolution(self) -> float:
        """SI value of one count (the quantisation step)."""
        return self.units_per_count


@dataclass(frozen=True, slots=True)
class CurrentScale:
    """Valve current as INT16 where +-16384 = +- rated current [mA].

    `to_ma` is a C-level callable (`ma_per_count` x counts: no Python frame on the hot path).
    It equals raw x rated / 16384 to the bit: dividing by a power of two is exact, so
    rated / 16384 carries no rounding of its own."""

    rated_ma: float
    ma_per_count: float = field(init=False, repr=False)
    to_ma: Callable[[int], float] = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not self.rated_ma > 0:
            raise ValueError(f"rated current must be > 0 mA, got {self.rated_ma}")
        object.__setattr__(self, "ma_per_count", self.rated_ma / SETPOINT_FULL_SCALE)
        object.__setattr__(self, "to_ma", partial(mul, self.ma_per_count))

    def to_raw(self, current_ma: float) -> int:
        """The nearest count (round half to even), clamped to INT16 (it never wraps)."""
        c = round(current_ma * SETPOINT_FULL_SCALE / self.rated_ma)
        return INT16_MIN if c < INT16_MIN else INT16_MAX if c > INT16_MAX else c

    @property
    def resolution_ma(self) -> float:
        return self.ma_per_count

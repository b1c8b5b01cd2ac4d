"""Raw counts <-> SI units at the driver edge: one scale shared by drivers and their twins."""

from __future__ import annotations

from dataclasses import dataclass, field

SETPOINT_FULL_SCALE = 16384  # CiA 408 style: +-16384 counts = +-100 % (rated current)
INT16_MIN, INT16_MAX = -32768, 32767


@dataclass(frozen=True, slots=True)
class LinearScale:
    """An ADC channel: counts 0..2**bits-1 span [lo, hi] in SI units."""

    lo: float
    hi: float
    bits: int
    max_count: int = field(init=False, repr=False)
    _counts_per_unit: float = field(init=False, repr=False)
    _units_per_count: float = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if not self.hi > self.lo:
            raise ValueError(f"scale range must have hi > lo, got [{self.lo}, {self.hi}]")
        if not 1 <= self.bits <= 32:
            raise ValueError(f"ADC bits must be in 1..32, got {self.bits}")
        top = (1 << self.bits) - 1
        object.__setattr__(self, "max_count", top)  # precomputed: used every frame
        object.__setattr__(self, "_counts_per_unit", top / (self.hi - self.lo))
        object.__setattr__(self, "_units_per_count", (self.hi - self.lo) / top)

    @property
    def resolution(self) -> float:
        """SI value of one count (the quantisation step)."""
        return self._units_per_count

    def to_si(self, raw: int) -> float:
        return self.lo + raw * self._units_per_count

    def to_raw(self, value: float) -> tuple[int, int]:
        """Quantise a value; returns (counts, clip) with clip -1 below range, +1 above, 0 inside."""
        c = round((value - self.lo) * self._counts_per_unit)
        if c < 0:
            return 0, -1
        if c > self.max_count:
            return self.max_count, 1
        return c, 0


@dataclass(frozen=True, slots=True)
class CurrentScale:
    """Valve current setpoint as INT16 where +-16384 = +- rated current [mA]."""

    rated_ma: float

    def __post_init__(self) -> None:
        if not self.rated_ma > 0:
            raise ValueError(f"rated current must be > 0 mA, got {self.rated_ma}")

    def to_raw(self, current_ma: float) -> int:
        c = round(current_ma * SETPOINT_FULL_SCALE / self.rated_ma)
        return INT16_MIN if c < INT16_MIN else INT16_MAX if c > INT16_MAX else c

    def to_ma(self, raw: int) -> float:
        return raw * self.rated_ma / SETPOINT_FULL_SCALE

    @property
    def resolution_ma(self) -> float:
        return self.rated_ma / SETPOINT_FULL_SCALE

"""Two series of commands compared cycle by cycle (bit for bit, and by how much they differ),
and how a rerun's report names what it ran."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ehs_bench.core.values import number_text


# -- comparing two command series ----------------------------------------------------------
def canonical(a: np.ndarray) -> np.ndarray:
    """As the log stores a number: non-finite values (null in the JSON) as NaN."""
    out = np.array(a, dtype=np.float64)
    out[~np.isfinite(out)] = np.nan
    return out


def bits_equal(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per element: the same float64 bits (NaN equal to NaN; -0.0 not equal to 0.0)."""
    a, b = canonical(a), canonical(b)
    return (a.view(np.uint64) == b.view(np.uint64)) | (np.isnan(a) & np.isnan(b))


@dataclass(frozen=True)
class Comparison:
    """Two series of commands [mA], cycle by cycle: `b` (the rerun) against `a` (the log)."""

    n: int  # cycles compared
    n_equal: int  # bit for bit (NaN == NaN)
    first_difference: int | None  # index of the first cycle that differs
    n_finite: int  # cycles where both are finite (the statistics below use only these)
    rms_diff_ma: float  # RMS of b - a
    max_abs_diff_ma: float  # max |b - a|
    correlation: float  # Pearson's r of a and b; NaN if either is constant
    rms_a_ma: float
    rms_b_ma: float

    @property
    def exact(self) -> bool:
        return self.n_equal == self.n

    def as_dict(self) -> dict[str, Any]:
        def num(v: float) -> float | None:
            return v if math.isfinite(v) else None

        return {
            "n": self.n,
            "n_equal": self.n_equal,
            "exact": self.exact,
            "first_difference": self.first_difference,
            "n_finite": self.n_finite,
            "rms_diff_ma": num(self.rms_diff_ma),
            "max_abs_diff_ma": num(self.max_abs_diff_ma),
            "correlation": num(self.correlation),
            "rms_logged_ma": num(self.rms_a_ma),
            "rms_rerun_ma": num(self.rms_b_ma),
        }


def compare(a: np.ndarray, b: np.ndarray) -> Comparison:
    """How series `b` differs from `a` (same length)."""
    a, b = canonical(a), canonical(b)
    if a.shape != b.shape:
        raise ValueError(f"cannot compare {a.shape[0]} cycles with {b.shape[0]}")
    eq = bits_equal(a, b)
    diff_idx = np.flatnonzero(~eq)
    fin = np.isfinite(a) & np.isfinite(b)
    nan = float("nan")
    if fin.any():
        af, bf = a[fin], b[fin]
        d = bf - af
        rms_d, max_d = float(np.sqrt(np.mean(d * d))), float(np.max(np.abs(d)))
        rms_a, rms_b = float(np.sqrt(np.mean(af * af))), float(np.sqrt(np.mean(bf * bf)))
        sa, sb = float(np.std(af)), float(np.std(bf))
        r = float(np.corrcoef(af, bf)[0, 1]) if sa > 0 and sb > 0 else nan
    else:
        rms_d = max_d = rms_a = rms_b = r = nan
    return Comparison(
        n=int(a.size),
        n_equal=int(np.count_nonzero(eq)),
        first_difference=int(diff_idx[0]) if diff_idx.size else None,
        n_finite=int(np.count_nonzero(fin)),
        rms_diff_ma=rms_d,
        max_abs_diff_ma=max_d,
        correlation=r,
        rms_a_ma=rms_a,
        rms_b_ma=rms_b,
    )


def label(name: str, gains: dict[str, Any], logged_name: str, logged: dict[str, Any]) -> str:
    """The controller, with the gains that differ from the logged ones."""
    changed = {k: v for k, v in gains.items() if logged.get(k) != v}
    if name != logged_name or not changed:
        return name
    return f"{name} ({', '.join(f'{k}={v}' for k, v in changed.items())})"


def six_digits(v: float) -> str:
    """Six significant digits; `n/a` for a non-finite one (`values.number_text`)."""
    return number_text(v, ".6g")

"""A run's figures of merit, computed incrementally: one implementation for the runner and replay.

The runner keeps no per-cycle history (an 8-24 h endurance run at 1 kHz must not grow): it
buffers at most `BLOCK` cycles and folds each full block into running statistics. `replay`
feeds the logged arrays through the same statistics in the same blocks, so both give the same
figures to the last bit.

- Sums (of e^2, |e|) are exact per block (`math.fsum`, correctly rounded) and added block by
  block in cycle order; maxima and counts are exact.
- Percentiles (compute time, lateness) come from a fixed histogram of `HIST_BINS` bins: each
  octave from 2^-4 us to 2^24 us split into 128 equal bins, so a reported percentile is the
  upper edge of its bin, at most 1/128 (0.8 %) above the true order statistic (nearest rank),
  and never above the exact maximum. 28 KiB, whatever the run's length.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

Values = Sequence[float] | np.ndarray  # a block of per-cycle figures: a list or an array

# cycles folded at a time: the runner's only per-cycle buffer; a fold (tens of us on an idle
# machine) then fits in the slack of a 1 kHz cycle
BLOCK = 256

_SUB = 128  # bins per octave
_EMIN, _EMAX = -3, 25  # frexp exponents covered: values in [2^-4, 2^24) us get their own bin
HIST_BINS = (_EMAX - _EMIN) * _SUB
# upper edge of each bin [us]: bin (e, j) covers [2^(e-1) (1 + j/128), 2^(e-1) (1 + (j+1)/128))
_EDGES = np.array(
    [math.ldexp(0.5 + (j + 1) / (2 * _SUB), e) for e in range(_EMIN, _EMAX) for j in range(_SUB)]
)

_TRACKING_KEYS = (
    "rms_error_m",
    "max_abs_error_m",
    "mean_abs_error_m",
    "max_abs_current_ma",
    "saturated_fraction",
)


class TrackingStats:
    """RMS, max and mean |error| (measured - reference), max |applied current|, saturated share,
    accumulated block by block."""

    __slots__ = ("n", "sum_sq", "sum_abs", "max_abs", "max_abs_u", "n_sat")

    def __init__(self) -> None:
        self.n = 0
        self.sum_sq = 0.0
        self.sum_abs = 0.0
        self.max_abs = 0.0
        self.max_abs_u = 0.0
        self.n_sat = 0

    def add(
        self, error_m: Values, applied_ma: Values, saturated: Sequence[bool] | np.ndarray
    ) -> None:
        """Fold one block of cycles (at most BLOCK of them, in cycle order)."""
        if not len(error_m):
            return
        e = np.asarray(error_m, dtype=float)
        abs_e = np.abs(e)
        self.n += len(e)
        self.sum_sq += math.fsum(np.square(e).tolist())
        self.sum_abs += math.fsum(abs_e.tolist())
        # a NaN error (a controller that failed) must show, as it did with np.max over all
        self.max_abs = max(self.max_abs, float(abs_e.max()), key=_nan_first)
        u = np.abs(np.asarray(applied_ma, dtype=float))
        self.max_abs_u = max(self.max_abs_u, float(u.max()), key=_nan_first)
        self.n_sat += int(np.count_nonzero(np.asarray(saturated, dtype=bool)))

    def result(self) -> dict[str, float]:
        n = self.n
        if n == 0:  # no cycle ran (a refused pre-flight): nothing to measure, not a zero
            return dict.fromkeys(_TRACKING_KEYS, float("nan"))
        return {
            "rms_error_m": math.sqrt(self.sum_sq / n),
            "max_abs_error_m": self.max_abs,
            "mean_abs_error_m": self.sum_abs / n,
            "max_abs_current_ma": self.max_abs_u,
            "saturated_fraction": self.n_sat / n,
        }


def _nan_first(v: float) -> float:
    return math.inf if math.isnan(v) else v


class Histogram:
    """Counts of non-negative values [us] in fixed log-linear bins, with the exact maximum."""

    __slots__ = ("counts", "n", "max")

    def __init__(self) -> None:
        self.counts = np.zeros(HIST_BINS, dtype=np.int64)
        self.n = 0
        self.max = -math.inf

    def add(self, values_us: Values) -> None:
        if not len(values_us):
            return
        v = np.asarray(values_us, dtype=float)
        self.n += len(v)
        self.max = max(self.max, float(v.max()))
        m, e = np.frexp(v)
        idx = (e.astype(np.int64) - _EMIN) * _SUB + ((m - 0.5) * (2 * _SUB)).astype(np.int64)
        idx[~(v >= math.ldexp(0.5, _EMIN))] = 0  # below 2^-4 us (or NaN): the first bin
        np.clip(idx, 0, HIST_BINS - 1, out=idx)
        self.counts += np.bincount(idx, minlength=HIST_BINS)

    def percentile(self, q: float) -> float:
        """The nearest-rank q-th percentile, as its bin's upper edge (at most the maximum)."""
        if self.n == 0:
            return float("nan")
        rank = max(1, math.ceil(q / 100.0 * self.n))
        i = int(np.searchsorted(np.cumsum(self.counts), rank))
        return min(float(_EDGES[i]), self.max)

    def summary(self) -> dict[str, float]:
        if self.n == 0:
            return {"p50": float("nan"), "p99": float("nan"), "max": float("nan")}
        return {"p50": self.percentile(50), "p99": self.percentile(99), "max": self.max}


class TimingStats:
    """Compute time and, in realtime, lateness and the longest gap between cycle starts."""

    __slots__ = ("compute", "lateness", "longest_gap_ns", "_last_start_ns")

    def __init__(self) -> None:
        self.compute = Histogram()
        self.lateness = Histogram()
        self.longest_gap_ns = 0
        self._last_start_ns: int | None = None

    def add(
        self,
        compute_us: Values,
        late_us: Values,
        starts_ns: Sequence[int] | np.ndarray,
    ) -> None:
        """One block: per cycle its compute time, lateness, and start (slot x period + late)
        in ns from the pacer's origin."""
        self.compute.add(compute_us)
        self.lateness.add(late_us)
        if len(starts_ns):
            s = np.asarray(starts_ns, dtype=np.int64)
            if self._last_start_ns is not None:
                s = np.concatenate(([self._last_start_ns], s))
            if len(s) > 1:
                self.longest_gap_ns = max(self.longest_gap_ns, int(np.diff(s).max()))
            self._last_start_ns = int(s[-1])

    def result(self, overruns: int, skipped: int, realtime: bool) -> dict[str, object]:
        """The summary's `timing`: overruns, compute-time percentiles [us], skipped slots; in
        realtime also the lateness percentiles [us] and the longest stall [us]: the largest gap
        between consecutive cycle starts (one period when nothing stalled)."""
        out: dict[str, object] = {
            "overruns": int(overruns),
            "compute_us": self.compute.summary(),
            "skipped_cycles": int(skipped),
        }
        if realtime:
            out["lateness_us"] = self.lateness.summary()
            out["longest_stall_us"] = (
                self.longest_gap_ns * 1e-3 if self._last_start_ns is not None else float("nan")
            )
        return out


class CycleFigures:
    """The runner's per-cycle figures, buffered for at most BLOCK cycles, then folded into the
    statistics (nothing of a cycle is kept beyond its block: an endurance run stays flat in
    memory). A cycle is one row (one append: the loop's cost); the fold splits the block into
    columns. Lateness and cycle starts are kept in realtime only."""

    __slots__ = ("with_truth", "realtime", "period_ns", "track", "track_true", "timing", "rows")

    def __init__(self, with_truth: bool, realtime: bool, period_ns: int) -> None:
        self.with_truth = with_truth
        self.realtime = realtime
        self.period_ns = period_ns
        self.track, self.track_true, self.timing = TrackingStats(), TrackingStats(), TimingStats()
        # (error_m, true_error_m, applied_ma, saturated, compute_us, slot, late_ns) per cycle
        self.rows: list[tuple[float, float | None, float, bool, float, int, int]] = []

    def add(
        self,
        error_m: float,
        true_error_m: float | None,
        applied_ma: float,
        saturated: bool,
        compute_us: float,
        slot: int,
        late_ns: int,
    ) -> None:
        """One cycle's figures (true_error_m: None without a simulated plant)."""
        rows = self.rows
        rows.append((error_m, true_error_m, applied_ma, saturated, compute_us, slot, late_ns))
        if len(rows) == BLOCK:
            self.fold()

    def fold(self) -> None:
        """The buffered cycles into the statistics; the buffer emptied."""
        rows = self.rows
        if not rows:
            return
        e_meas, e_true, u_applied, saturated, compute_us, slots, late_ns = zip(*rows, strict=True)
        rows.clear()
        self.track.add(e_meas, u_applied, saturated)
        if self.with_truth:
            self.track_true.add([e for e in e_true if e is not None], u_applied, saturated)
        if self.realtime:  # in numpy: a realtime fold runs inside a cycle
            late = np.asarray(late_ns, dtype=np.int64)
            starts_ns = np.asarray(slots, dtype=np.int64) * self.period_ns + late
            self.timing.add(compute_us, late * 1e-3, starts_ns)
        else:
            self.timing.add(compute_us, (), ())


def tracking_metrics(
    error_m: np.ndarray, applied_ma: np.ndarray, saturated: np.ndarray
) -> dict[str, float]:
    """TrackingStats over whole arrays, in the runner's blocks."""
    stats = TrackingStats()
    for i in range(0, len(error_m), BLOCK):
        stats.add(error_m[i : i + BLOCK], applied_ma[i : i + BLOCK], saturated[i : i + BLOCK])
    return stats.result()


def timing_stats(compute_us: np.ndarray, late_us: np.ndarray, starts_ns: np.ndarray) -> TimingStats:
    """TimingStats over whole arrays, in the runner's blocks."""
    stats = TimingStats()
    for i in range(0, len(compute_us), BLOCK):
        j = i + BLOCK
        stats.add(compute_us[i:j], late_us[i:j], starts_ns[i:j])
    return stats

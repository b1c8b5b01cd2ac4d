"""A run's figures of merit, from per-cycle arrays: one function for the runner and for replay."""

from __future__ import annotations

import numpy as np


def tracking_metrics(
    error_m: np.ndarray, applied_ma: np.ndarray, saturated: np.ndarray
) -> dict[str, float]:
    """RMS, max and mean |error| (measured - reference), max |applied current|, saturated share."""
    n = len(error_m)
    if n == 0:  # no cycle ran (a refused pre-flight): nothing to measure, not a zero
        return dict.fromkeys(
            (
                "rms_error_m",
                "max_abs_error_m",
                "mean_abs_error_m",
                "max_abs_current_ma",
                "saturated_fraction",
            ),
            float("nan"),
        )
    abs_e = np.abs(error_m)
    return {
        "rms_error_m": float(np.sqrt(np.mean(np.square(error_m)))),
        "max_abs_error_m": float(abs_e.max()),
        "mean_abs_error_m": float(abs_e.mean()),
        "max_abs_current_ma": float(np.abs(applied_ma).max()),
        "saturated_fraction": float(np.count_nonzero(saturated)) / n,
    }


def timing_summary(compute_us: np.ndarray, overruns: int) -> dict[str, object]:
    """Overrun count and compute-time percentiles [us]."""
    if len(compute_us) == 0:
        pct = {"p50": float("nan"), "p99": float("nan"), "max": float("nan")}
    else:
        p50, p99 = np.percentile(compute_us, [50, 99])
        pct = {"p50": float(p50), "p99": float(p99), "max": float(np.max(compute_us))}
    return {"overruns": int(overruns), "compute_us": pct}

"""The dissertation's cases and their runs: each case an experiment file under
configs/cases/chN/ (rig variant, reference, load, uncertainty, noise), each compared controller
run over the bus in lockstep at the requested rate (`run_case`), a `Row` of its figures."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ehs_bench.bench import execute, finite
from ehs_bench.config import cycle_count, load_experiment, load_rig, presets_dir
from ehs_bench.core.loading import ConfigError
from ehs_bench.logread import RunLog, read_log
from ehs_bench.plan import plan_run

CASES_DIR = presets_dir() / "cases"
RIPPLE_WINDOW_S = 0.025  # ripple = RMS of an estimate minus its centred 25 ms moving average
# "The DOB's ripple exceeds the HGDOB's" needs it larger by this factor: the dissertation
# contrasts "large" with "small" ripples, and a tie is not that. Over seeds 0-4 of case 6 the
# DOB/HGDOB ratio stays within +-1 % of its mean (0.86-0.88 at 1 kHz, 0.98-1.00 at 5 kHz).
RIPPLE_MARGIN = 1.05


@dataclass(frozen=True)
class Case:
    id: str
    chapter: str
    file: str  # experiment, relative to configs/cases
    controllers: tuple[str, ...]
    title: str


# Rows beyond the printed controllers, each labelled: a label -> (controller, gain overrides).
# The claims about the dissertation use the printed rows; these get claims of their own.
OURS_ALPHA = " (ours: filtered alpha dot)"
DOB_TUSTIN_1000 = "blf_dob (d/dt: Tustin 1000 Hz)"
DOB_TUSTIN_318 = "blf_dob (d/dt: Tustin 318 Hz)"
VARIANTS: dict[str, tuple[str, dict[str, Any]]] = {
    # Ours: Remark 5.3's one-period difference of alpha2 amplifies sensor noise by 1/T; a
    # filtered derivative with the velocity estimate's own cut-off keeps 5 kHz with noise
    # inside kb (identical to the printed law at 1 kHz).
    "blf_hgdob" + OURS_ALPHA: ("blf_hgdob", {"alpha_dot_cutoff_hz": 1000 / math.pi}),
    "blf_dob" + OURS_ALPHA: ("blf_dob", {"alpha_dot_cutoff_hz": 1000 / math.pi}),
    # Sensitivity: the DOB (5.8) with other differentiators than the text's forward-Euler one,
    # because that choice alone decides the ripple claims of cases 5-6 (CHAPTER_NOTES).
    DOB_TUSTIN_1000: ("blf_dob", {"dob_cutoff_hz": 1000.0}),
    DOB_TUSTIN_318: ("blf_dob", {"dob_cutoff_hz": 1000 / math.pi}),  # = the default at 1 kHz
}
_DOB_ROWS = (
    "blf_dob",
    "blf_hgdob",
    "blf_dob" + OURS_ALPHA,
    "blf_hgdob" + OURS_ALPHA,
    DOB_TUSTIN_1000,
    DOB_TUSTIN_318,
)
# What a reader of a chapter's claims needs to weigh them; printed after them, and in --json.
CHAPTER_NOTES = {
    "ch5": (
        "C5-5/C5-6: sampled with the text's forward-Euler derivative, the DOB (5.8) and the "
        "HGDOB (5.10)-(5.11) are one filter, d_hat_k = a d_hat_k-1 + (1 - a)((x_k - x_k-1)/T "
        "- phi), a = exp(-T/eps), up to the hold of phi (tests/test_ch5.py::"
        "test_dob_with_backward_differences_is_the_hgdob); in continuous time both are "
        "(s x - phi)/(eps s + 1). Their ripples can differ only through how (5.8)'s "
        "derivative is formed, which the text does not fix for its simulations; the "
        "'d/dt: Tustin' rows show the verdict following that choice."
    ),
}

CASES: dict[str, list[Case]] = {
    "ch3": [
        Case(
            "C3-1",
            "ch3",
            "ch3/case1.yaml",
            ("passivity_hgo", "backstepping_hgo", "pi_ff"),
            "0.015 sin(2 pi t), noise: observer estimates",
        ),
        Case(
            "C3-2",
            "ch3",
            "ch3/case2.yaml",
            ("passivity_hgo", "backstepping_hgo", "pi_ff"),
            "steps: transient",
        ),
        Case(
            "C3-3",
            "ch3",
            "ch3/case3.yaml",
            ("passivity_hgo", "backstepping_hgo", "pi_ff"),
            "1 Hz sine: error against PI+FF",
        ),
        Case(
            "C3-4",
            "ch3",
            "ch3/case4.yaml",
            ("passivity_hgo", "backstepping_hgo", "pi_ff"),
            "0.015 sin(6 pi t): flow-limited",
        ),
    ],
    "ch4": [
        Case("C4-1", "ch4", "ch4/case1.yaml", ("flatness",), "no disturbance, (4.35)"),
        Case("C4-2", "ch4", "ch4/case2.yaml", ("flatness",), "rotational load, no DOB"),
        Case(
            "C4-3",
            "ch4",
            "ch4/case3.yaml",
            ("flatness_friedland",),
            "rotational load, Friedland adaptation",
        ),
        Case("C4-4", "ch4", "ch4/case4.yaml", ("flatness_dob",), "rotational load, DOB + VSC"),
    ],
    "ch5": [
        Case(
            "C5-1",
            "ch5",
            "ch5/case1.yaml",
            ("clf", "blf", "blf_hgdob"),
            "parameter uncertainty -30 %",
        ),
        Case(
            "C5-2", "ch5", "ch5/case2.yaml", ("clf", "blf", "blf_hgdob"), "FL = -600 N, Coulomb 1 N"
        ),
        Case("C5-3", "ch5", "ch5/case3.yaml", ("clf", "blf", "blf_hgdob"), "cases 1 and 2"),
        Case(
            "C5-4",
            "ch5",
            "ch5/case4.yaml",
            ("clf", "blf", "blf_hgdob"),
            "case 3, near-rectangular reference",
        ),
        Case(
            "C5-5",
            "ch5",
            "ch5/case5.yaml",
            _DOB_ROWS,
            "case 4, no noise",
        ),
        Case(
            "C5-6",
            "ch5",
            "ch5/case6.yaml",
            _DOB_ROWS,
            "case 4 with noise",
        ),
    ],
}
CHAPTERS = tuple(CASES)


@dataclass
class Row:
    """One case run with one controller."""

    case: str
    controller: str
    rate_hz: float
    status: str
    metrics: dict[str, float]  # measured position
    metrics_true: dict[str, float]  # true position (the figures the claims use)
    kb_m: float | None  # the output constraint, where the controller has one (chapter 5)
    constraint_held: bool | None
    extra: dict[str, float] = field(default_factory=dict)
    failed_checks: list[str] = field(default_factory=list)
    log: str = ""
    error: str = ""  # status "error": why the run gave no figures (in --json only then)

    def as_dict(self) -> dict[str, Any]:
        out = self.__dict__.copy()
        if not out["error"]:
            del out["error"]
        return finite(out)

    @classmethod
    def failed(cls, case: Case, controller: str, rate_hz: float, error: str) -> Row:
        """A run that raised, or whose worker process died: no figures, its error."""
        return cls(case.id, controller, rate_hz, "error", {}, {}, None, None, error=error)


def _ripple(x: np.ndarray, dt: float) -> float:
    """RMS of the fast part of a signal: x minus its centred moving average."""
    w = max(3, int(round(RIPPLE_WINDOW_S / dt)) | 1)
    if len(x) <= w:
        return float("nan")
    smooth = np.convolve(x, np.ones(w) / w, mode="valid")
    half = w // 2
    return float(np.sqrt(np.mean(np.square(x[half:-half] - smooth))))


def _extra(log: RunLog, dt: float) -> dict[str, float]:
    """Figures beyond the summary: estimation errors, estimate ripple, steady offsets."""
    c = log.cycles
    out: dict[str, float] = {}
    if len(c.get("t", ())) == 0 or "plant.x1" not in c:
        return out  # the run ended before its first cycle
    e = c["plant.x1"] - c["reference.x"]
    tail = c["t"] >= c["t"][-1] - 1.0
    out["mean_error_last_1s_m"] = float(np.mean(e[tail]))
    out["max_abs_x1_m"] = float(np.max(np.abs(c["plant.x1"])))
    out["rms_current_ma"] = float(np.sqrt(np.mean(np.square(c["current.applied_ma"]))))
    out["max_abs_x1_m"] = float(np.max(np.abs(c["plant.x1"])))
    for i in range(1, 6):  # state estimates against the plant's truth
        hat = c.get(f"controller.x{i}_hat")
        if hat is not None:
            out[f"rms_x{i}_est_error"] = float(
                np.sqrt(np.nanmean(np.square(hat - c[f"plant.x{i}"])))
            )
            out[f"rms_x{i}"] = float(np.sqrt(np.mean(np.square(c[f"plant.x{i}"]))))
    for name in ("d2_hat", "d3_hat", "d_hat"):
        hat = c.get(f"controller.{name}")
        if hat is not None:
            out[f"ripple_{name}"] = _ripple(hat, dt)
    if "controller.d_hat" in c:
        # chapter 4: the DOB estimates the load d that the plant applies (plant.f_l)
        d = c["plant.f_l"]
        out["rms_d"] = float(np.sqrt(np.mean(np.square(d))))
        out["rms_d_est_error"] = float(np.sqrt(np.mean(np.square(c["controller.d_hat"] - d))))
    return out


def run_case(
    case: Case,
    controller: str,
    rate_hz: float,
    out_dir: Path,
    duration_s: float | None = None,
    on_runner: Callable[[Any], None] | None = None,
) -> Row:
    """One case with one controller, logged in `out_dir`; `on_runner` is handed the run's
    runner (a stop from a signal or the worker pool reaches it: the run ends `aborted`)."""
    path = CASES_DIR / case.file
    exp, rig_path = load_experiment(path)
    if duration_s is not None:  # a shorter run (tests)
        exp = exp.model_copy(update={"duration_s": duration_s})
    if cycle_count(exp.duration_s, rate_hz) is None:
        raise ConfigError(f"--rate: {rate_hz:g} Hz gives no whole number of cycles in {path}")
    exp = exp.model_copy(update={"rate_hz": float(rate_hz), "mode": "lockstep"})
    # a labelled variant: the printed gains with its overrides
    name, overrides = VARIANTS.get(controller, (controller, None))
    plan = plan_run(
        exp,
        path,
        load_rig(rig_path),
        controller=name,
        out_dir=out_dir,
        force_gains=True,
        gain_overrides=overrides,
        rate_where="--rate",  # the rate is reproduce's, not the case file's
    )
    failed = [f"{c.name}: {c.detail}" for c in plan.failed_checks()]
    result, log_path = execute(plan, seed=exp.seed, duration_s=exp.duration_s, on_runner=on_runner)
    log = read_log(log_path)
    kb = getattr(plan.gains, "kb", None)
    truth = result.metrics_true or {}  # a simulated rig's runs always have them
    held = None if kb is None else bool(truth["max_abs_error_m"] < kb)
    return Row(
        case.id,
        controller,
        rate_hz,
        result.status,
        result.metrics,
        truth,
        kb,
        held,
        _extra(log, 1.0 / rate_hz),
        failed,
        str(log_path),
    )

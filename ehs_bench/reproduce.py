"""`ehs-bench reproduce`: every case of the dissertation through the whole simulated bench.

Each case is an experiment file under configs/cases/chN/ (rig variant, reference, load,
uncertainty, noise); each compared controller runs it over the bus, logged to MCAP, in
lockstep at the requested control rate. The table gives the figures of merit per run; the
claims the dissertation makes about each case are then evaluated on those figures, with the
numbers that decide them. Nothing here retunes a gain: the printed gains are the defaults.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ehs_bench.bench import execute, finite, plan_run
from ehs_bench.config import cycle_count, load_experiment, load_rig
from ehs_bench.core.loading import ConfigError
from ehs_bench.logread import RunLog, read_log

CASES_DIR = Path(__file__).resolve().parent.parent / "configs" / "cases"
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

    def as_dict(self) -> dict[str, Any]:
        return finite(self.__dict__.copy())


@dataclass
class Claim:
    case: str
    text: str
    holds: bool | None  # None: could not be decided (a run failed)
    detail: str

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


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
        # chapter 4: the DOB estimates the load d that the plant applies (plant.FL)
        d = c["plant.FL"]
        out["rms_d"] = float(np.sqrt(np.mean(np.square(d))))
        out["rms_d_est_error"] = float(np.sqrt(np.mean(np.square(c["controller.d_hat"] - d))))
    return out


def run_case(
    case: Case, controller: str, rate_hz: float, out_dir: Path, duration_s: float | None = None
) -> Row:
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
    result, log_path = execute(plan, seed=exp.seed, duration_s=exp.duration_s)
    log = read_log(log_path)
    kb = getattr(plan.gains, "kb", None)
    held = None if kb is None else bool(result.metrics_true["max_abs_error_m"] < kb)
    return Row(
        case.id,
        controller,
        rate_hz,
        result.status,
        result.metrics,
        result.metrics_true or {},
        kb,
        held,
        _extra(log, 1.0 / rate_hz),
        failed,
        str(log_path),
    )


# -- claims --------------------------------------------------------------------------------
def _get(rows: list[Row], case: str, controller: str) -> Row | None:
    return next((r for r in rows if r.case == case and r.controller == controller), None)


def _rms(r: Row) -> float:
    return r.metrics_true["rms_error_m"]


def _mm(v: float) -> str:
    return f"{v * 1e3:.4f} mm"


def _claim(
    case: str,
    text: str,
    rows: list[Row],
    needed: list[tuple[str, str]],
    decide: Callable[..., tuple[bool, str]],
) -> Claim:
    got = [_get(rows, c, k) for c, k in needed]
    missing = [
        f"{k}: {'not run' if r is None else r.status}"
        for (_, k), r in zip(needed, got, strict=True)
        if r is None or r.status != "completed"
    ]
    if missing:
        return Claim(case, text, None, "a run it needs did not complete: " + ", ".join(missing))
    holds, detail = decide(*got)
    return Claim(case, text, bool(holds), detail)


def claims_ch3(rows: list[Row]) -> list[Claim]:
    out = []

    def track(r: Row) -> tuple[bool, str]:
        ratios = [
            r.extra[f"rms_x{i}_est_error"] / max(r.extra[f"rms_x{i}"], 1e-30)
            for i in range(1, 6)
            if f"rms_x{i}_est_error" in r.extra
        ]
        detail = ", ".join(f"x{i + 1}: {q:.1%}" for i, q in enumerate(ratios))
        return bool(ratios) and max(ratios) < 0.2, f"RMS estimation error / RMS state: {detail}"

    out.append(
        _claim(
            "C3-1",
            "HGO estimates track all five states (RMS error < 20 % of RMS state)",
            rows,
            [("C3-1", "passivity_hgo")],
            track,
        )
    )
    for case, text in (("C3-2", "passivity+HGO tracks the steps better than PI+FF"),):
        out.append(
            _claim(
                case,
                text,
                rows,
                [(case, "passivity_hgo"), (case, "pi_ff")],
                lambda p, q: (_rms(p) < _rms(q), f"RMS {_mm(_rms(p))} vs PI+FF {_mm(_rms(q))}"),
            )
        )
    out.append(
        _claim(
            "C3-3",
            "passivity+HGO error < 40 % of PI+FF's (max |e|), similar current (RMS within 30 %)",
            rows,
            [("C3-3", "passivity_hgo"), ("C3-3", "pi_ff")],
            lambda p, q: (
                p.metrics_true["max_abs_error_m"] < 0.4 * q.metrics_true["max_abs_error_m"]
                and abs(p.extra["rms_current_ma"] - q.extra["rms_current_ma"])
                <= 0.3 * q.extra["rms_current_ma"],
                f"max |e| {_mm(p.metrics_true['max_abs_error_m'])} vs PI+FF "
                f"{_mm(q.metrics_true['max_abs_error_m'])} "
                f"({p.metrics_true['max_abs_error_m'] / q.metrics_true['max_abs_error_m']:.0%}); "
                f"RMS current {p.extra['rms_current_ma']:.2f} vs "
                f"{q.extra['rms_current_ma']:.2f} mA",
            ),
        )
    )
    out.append(
        _claim(
            "C3-4",
            "passivity+HGO reaches more than 120 % of PI+FF's amplitude",
            rows,
            [("C3-4", "passivity_hgo"), ("C3-4", "pi_ff")],
            lambda p, q: (
                p.extra["max_abs_x1_m"] > 1.2 * q.extra["max_abs_x1_m"],
                f"max |x1| {_mm(p.extra['max_abs_x1_m'])} vs PI+FF {_mm(q.extra['max_abs_x1_m'])}",
            ),
        )
    )
    out.append(
        _claim(
            "C3-4",
            "flow-limited: both saturate the current",
            rows,
            [("C3-4", "passivity_hgo"), ("C3-4", "pi_ff")],
            lambda p, q: (
                p.metrics["saturated_fraction"] > 0 and q.metrics["saturated_fraction"] > 0,
                f"saturated {p.metrics['saturated_fraction']:.1%} and "
                f"{q.metrics['saturated_fraction']:.1%} of cycles",
            ),
        )
    )
    return out


def claims_ch4(rows: list[Row]) -> list[Claim]:
    k1, k2, k3, k4 = (
        ("C4-1", "flatness"),
        ("C4-2", "flatness"),
        ("C4-3", "flatness_friedland"),
        ("C4-4", "flatness_dob"),
    )
    out = [
        _claim(
            "C4-2",
            "without DOB the load makes tracking worse than case 1",
            rows,
            [k2, k1],
            lambda b, a: (_rms(b) > _rms(a), f"RMS {_mm(_rms(b))} vs case 1 {_mm(_rms(a))}"),
        ),
        _claim(
            "C4-4",
            "DOB + VSC: RMS error below cases 2 and 3",
            rows,
            [k4, k2, k3],
            lambda d, b, c: (
                _rms(d) < _rms(b) and _rms(d) < _rms(c),
                f"RMS {_mm(_rms(d))} vs {_mm(_rms(b))} (case 2), {_mm(_rms(c))} (case 3)",
            ),
        ),
        _claim(
            "C4-4",
            "d_hat tracks d (RMS estimation error < 30 % of RMS d)",
            rows,
            [k4],
            lambda d: (
                d.extra["rms_d_est_error"] < 0.3 * d.extra["rms_d"],
                f"RMS(d_hat - d) {d.extra['rms_d_est_error']:.2f} N, RMS d "
                f"{d.extra['rms_d']:.2f} N",
            ),
        ),
        _claim(
            "C4-4",
            "DOB + VSC recovers case 1's accuracy (RMS within 2x of case 1)",
            rows,
            [k4, k1],
            lambda d, a: (_rms(d) < 2 * _rms(a), f"RMS {_mm(_rms(d))} vs case 1 {_mm(_rms(a))}"),
        ),
    ]
    return out


def claims_ch5(rows: list[Row]) -> list[Claim]:
    out = []
    for case in ("C5-1", "C5-2", "C5-3", "C5-4"):
        out.append(
            _claim(
                case,
                "BLF w/ HGDOB keeps |z1| < kb",
                rows,
                [(case, "blf_hgdob")],
                lambda h: (
                    h.constraint_held,
                    f"max |z1| {_mm(h.metrics_true['max_abs_error_m'])}, kb {_mm(h.kb_m)}",
                ),
            )
        )
        out.append(
            _claim(
                case,
                "BLF w/ HGDOB has the lowest RMS error of CLF, BLF, BLF w/ HGDOB",
                rows,
                [(case, "blf_hgdob"), (case, "blf"), (case, "clf")],
                lambda h, b, c: (
                    _rms(h) < _rms(b) and _rms(h) < _rms(c),
                    f"RMS {_mm(_rms(h))} vs BLF {_mm(_rms(b))}, CLF {_mm(_rms(c))}",
                ),
            )
        )
    for case in ("C5-1", "C5-3", "C5-4"):
        out.append(
            _claim(
                case,
                "CLF violates |z1| < kb",
                rows,
                [(case, "clf"), (case, "blf_hgdob")],
                lambda c, h: (
                    c.metrics_true["max_abs_error_m"] >= h.kb_m,
                    f"CLF max |z1| {_mm(c.metrics_true['max_abs_error_m'])}, kb {_mm(h.kb_m)}",
                ),
            )
        )
    for case in ("C5-1", "C5-3"):
        out.append(
            _claim(
                case,
                "BLF without observer also holds the constraint",
                rows,
                [(case, "blf")],
                lambda b: (b.constraint_held, f"max |z1| {_mm(b.metrics_true['max_abs_error_m'])}"),
            )
        )
    out.append(
        _claim(
            "C5-2",
            "CLF and BLF show offsets; BLF w/ HGDOB almost none (|mean e| over the last "
            "second below 20 % of the others')",
            rows,
            [("C5-2", "blf_hgdob"), ("C5-2", "blf"), ("C5-2", "clf")],
            lambda h, b, c: (
                abs(h.extra["mean_error_last_1s_m"])
                < 0.2
                * min(abs(b.extra["mean_error_last_1s_m"]), abs(c.extra["mean_error_last_1s_m"])),
                f"mean e {_mm(h.extra['mean_error_last_1s_m'])} vs BLF "
                f"{_mm(b.extra['mean_error_last_1s_m'])}, "
                f"CLF {_mm(c.extra['mean_error_last_1s_m'])}",
            ),
        )
    )
    ours = OURS_ALPHA
    for case, what in (
        ("C5-5", "ripples at start and friction reversals"),
        ("C5-6", "amplifies the noise"),
    ):
        for dob, hgdob, tag in (
            ("blf_dob", "blf_hgdob", ""),  # the printed gains, the text's derivative
            ("blf_dob" + ours, "blf_hgdob" + ours, ours),  # our variant, labelled as ours
            (DOB_TUSTIN_1000, "blf_hgdob", " (sensitivity: DOB d/dt Tustin 1000 Hz)"),
            (DOB_TUSTIN_318, "blf_hgdob", " (sensitivity: DOB d/dt Tustin 318 Hz)"),
        ):
            out.append(
                _claim(
                    case,
                    f"the DOB (5.8) {what}: its d2_hat ripple exceeds the HGDOB's{tag}",
                    rows,
                    [(case, dob), (case, hgdob)],
                    lambda d, h: (
                        d.extra["ripple_d2_hat"] > RIPPLE_MARGIN * h.extra["ripple_d2_hat"],
                        f"ripple (RMS minus {RIPPLE_WINDOW_S * 1e3:g} ms mean) "
                        f"{d.extra['ripple_d2_hat']:.4g} vs {h.extra['ripple_d2_hat']:.4g}, "
                        f"x{d.extra['ripple_d2_hat'] / h.extra['ripple_d2_hat']:.2f} "
                        f"(needs > x{RIPPLE_MARGIN:g})",
                    ),
                )
            )
        out.append(
            _claim(
                case,
                f"BLF w/ HGDOB keeps |z1| < kb{ours}",
                rows,
                [(case, "blf_hgdob" + ours)],
                lambda h: (
                    h.constraint_held,
                    f"max |z1| {_mm(h.metrics_true['max_abs_error_m'])}, kb {_mm(h.kb_m)}",
                ),
            )
        )
    return out


CLAIMS = {"ch3": claims_ch3, "ch4": claims_ch4, "ch5": claims_ch5}


def reproduce(
    chapter: str,
    rate_hz: float,
    out_dir: Path,
    progress: Callable[[str], None] | None = None,
    only: set[str] | None = None,
    duration_s: float | None = None,
) -> tuple[list[Row], list[Claim]]:
    """Run the chapter's cases (or the case ids in `only`) and evaluate its claims."""
    rows: list[Row] = []
    for case in CASES[chapter]:
        if only is not None and case.id not in only:
            continue
        for controller in case.controllers:
            if progress is not None:
                progress(f"{case.id} {controller} at {rate_hz:g} Hz")
            rows.append(run_case(case, controller, rate_hz, out_dir / chapter, duration_s))
    return rows, CLAIMS[chapter](rows)


# -- presentation --------------------------------------------------------------------------
def table(rows: list[Row]) -> str:
    head = (
        f"{'case':6s} {'controller':37s} {'max|e| mm':>10s} {'rms e mm':>9s} "
        f"{'mean|e| mm':>10s} {'max|u| mA':>9s} {'sat %':>6s} {'|z1|<kb':>7s}"
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        m = r.metrics_true
        held = "" if r.constraint_held is None else ("yes" if r.constraint_held else "NO")
        lines.append(
            f"{r.case:6s} {r.controller:37s} {_fmt(m['max_abs_error_m'] * 1e3, 10)} "
            f"{_fmt(m['rms_error_m'] * 1e3, 9)} {_fmt(m['mean_abs_error_m'] * 1e3, 10)} "
            f"{_fmt(r.metrics['max_abs_current_ma'], 9, '.2f')} "
            f"{_fmt(r.metrics['saturated_fraction'] * 100, 6, '.1f')} {held:>7s}"
            + ("" if r.status == "completed" else f"  ({r.status})")
        )
    return "\n".join(lines)


def estimates_text(rows: list[Row]) -> str:
    """The observers' figures per run: RMS estimation errors, estimate ripple."""
    units = {1: "m", 2: "m/s", 3: "Pa", 4: "m", 5: "m/s"}
    lines = []
    for r in rows:
        parts = [
            f"x{i} {r.extra[f'rms_x{i}_est_error']:.3g} {units[i]}"
            for i in range(1, 6)
            if f"rms_x{i}_est_error" in r.extra
        ]
        if "rms_d_est_error" in r.extra:
            parts.append(f"d {r.extra['rms_d_est_error']:.3g} N (RMS d {r.extra['rms_d']:.3g} N)")
        parts += [
            f"{k.removeprefix('ripple_')} ripple {v:.3g}"
            for k, v in r.extra.items()
            if k.startswith("ripple_") and math.isfinite(v) and v > 0
        ]
        if parts:
            lines.append(f"  {r.case} {r.controller}: RMS estimation error " + ", ".join(parts))
    return "\n".join(lines)


def _fmt(v: float, width: int, spec: str = ".4f") -> str:
    return f"{'nan':>{width}s}" if not math.isfinite(v) else f"{v:{width}{spec}}"


def claims_text(claims: list[Claim]) -> str:
    mark = {True: "holds", False: "DOES NOT HOLD", None: "undecided"}
    return "\n".join(f"  {c.case}: {c.text}: {mark[c.holds]} ({c.detail})" for c in claims)


def figures(rows: list[Row], out_dir: Path) -> list[Path]:
    """One PNG per case: tracking, error (with +-kb where there is one), current, estimates."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    written = []
    by_case: dict[str, list[Row]] = {}
    for r in rows:
        by_case.setdefault(r.case, []).append(r)
    for case, case_rows in by_case.items():
        logs = [(r, read_log(r.log)) for r in case_rows if r.log]
        est = [
            n
            for n in ("d2_hat", "d_hat", "x3_hat", "x2_hat")
            if any(f"controller.{n}" in lg.cycles for _, lg in logs)
        ][:1]
        # one estimate panel per run that estimates (overlaid, six noisy traces hide each
        # other, as the dissertation's figs. 5.9-5.10 show DOB and HGDOB apart), shared y
        est_runs = [
            (r, lg)
            for r, lg in logs
            for name in est
            if np.any(lg.cycles.get(f"controller.{name}", 0.0))
        ]
        n_axes = 3 + len(est_runs)
        fig, axes = plt.subplots(
            n_axes, 1, figsize=(9, 2.4 * min(n_axes, 5) + 1.6 * max(0, n_axes - 5)), sharex=True
        )
        ref_drawn = False
        for r, lg in logs:
            c = lg.cycles
            t = c["t"]
            if not ref_drawn:
                axes[0].plot(t, c["reference.x"] * 1e3, "k--", lw=1, label="reference")
                ref_drawn = True
            axes[0].plot(t, c["plant.x1"] * 1e3, lw=1, label=r.controller)
            axes[1].plot(t, (c["plant.x1"] - c["reference.x"]) * 1e3, lw=1, label=r.controller)
            axes[2].plot(t, c["current.applied_ma"], lw=0.6, label=r.controller)
        kb = next((r.kb_m for r in case_rows if r.kb_m), None)
        if kb:
            for s in (1, -1):
                axes[1].axhline(s * kb * 1e3, color="r", ls=":", lw=1)
            axes[1].set_ylim(-3 * kb * 1e3, 3 * kb * 1e3)  # the band matters; larger is clipped
            axes[1].text(
                0.01,
                0.88,
                f"±kb = ±{kb * 1e3:g} mm (axis clipped at ±3 kb)",
                transform=axes[1].transAxes,
                color="r",
                fontsize=8,
            )
        for ax, (r, lg) in zip(axes[3:], est_runs, strict=True):
            name, c = est[0], lg.cycles
            truth = {"d_hat": "plant.FL", "x3_hat": "plant.x3", "x2_hat": "plant.x2"}.get(name)
            if truth in c:  # the plant's value the estimate is after (d2 is not logged)
                ax.plot(c["t"], c[truth], "k", lw=0.8, alpha=0.6, label=f"{truth} (truth)")
            ax.plot(c["t"], c[f"controller.{name}"], lw=0.8, label=f"{r.controller} {name}")
            ax.set_ylabel(name)
        if len(est_runs) > 1:
            lo = min(ax.get_ylim()[0] for ax in axes[3:])
            hi = max(ax.get_ylim()[1] for ax in axes[3:])
            for ax in axes[3:]:
                ax.set_ylim(lo, hi)
        axes[0].set_ylabel("position [mm]")
        axes[1].set_ylabel("error x1 - xd [mm]")
        axes[2].set_ylabel("current [mA]")
        axes[-1].set_xlabel("time [s]")
        for ax in axes:
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7, loc="upper right")
        axes[0].set_title(f"{case} at {case_rows[0].rate_hz:g} Hz")
        fig.tight_layout()
        path = out_dir / f"{case}-{case_rows[0].rate_hz:g}Hz.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written

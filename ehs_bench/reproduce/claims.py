"""The claims the dissertation makes about each case, evaluated on the runs' figures with
the numbers that decide them; and each claim's verdict at each control rate."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from ehs_bench.reproduce.cases import (
    DOB_TUSTIN_318,
    DOB_TUSTIN_1000,
    OURS_ALPHA,
    RIPPLE_MARGIN,
    RIPPLE_WINDOW_S,
    Row,
)


@dataclass
class Claim:
    case: str
    text: str
    holds: bool | None  # None: could not be decided (a run failed)
    detail: str

    def as_dict(self) -> dict[str, Any]:
        return dict(self.__dict__)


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
    """Chapter 5: the constraint, the errors and the offsets (cases 1-4), then the DOB's
    ripple against the HGDOB's (cases 5-6)."""
    return _claims_ch5_tracking(rows) + _claims_ch5_ripple(rows)


def _claims_ch5_tracking(rows: list[Row]) -> list[Claim]:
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
    return out


def _claims_ch5_ripple(rows: list[Row]) -> list[Claim]:
    out = []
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


@dataclass
class ClaimsByRate:
    """Each claim's verdict at each control rate `reproduce` ran it at (--rate 1000,5000):
    whether a verdict follows the rate."""

    verdicts: dict[tuple[str, str], dict[float, bool | None]] = field(default_factory=dict)

    def add(self, rate_hz: float, claims: list[Claim]) -> None:
        for c in claims:
            self.verdicts.setdefault((c.case, c.text), {})[rate_hz] = c.holds

    def as_list(self) -> list[dict[str, Any]]:
        """For --json: one entry per claim, its verdicts keyed by the rate (`1000`)."""
        return [
            {"case": case, "claim": text, "holds": {f"{r:g}": v for r, v in by_rate.items()}}
            for (case, text), by_rate in self.verdicts.items()
        ]

    def text(self, rates: list[float]) -> str:
        """A table: a column per rate, a row per claim."""
        mark = {True: "holds", False: "no", None: "?"}
        lines = ["claims by control rate:", "  " + " ".join(f"{r:>7g}" for r in rates) + "  Hz"]
        for (case, text), by_rate in self.verdicts.items():
            cells = " ".join(f"{mark[by_rate.get(r)]:>7s}" for r in rates)
            lines.append(f"  {cells}  {case}: {text}")
        return "\n".join(lines)

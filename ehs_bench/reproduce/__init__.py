"""`ehs-bench reproduce`: every case of the dissertation through the whole simulated bench.

Each case is an experiment file under configs/cases/chN/ (rig variant, reference, load,
uncertainty, noise); each compared controller runs it over the bus, logged to MCAP, in
lockstep at the requested control rate. The table gives the figures of merit per run; the
claims the dissertation makes about each case are then evaluated on those figures, with the
numbers that decide them. Nothing here retunes a gain: the printed gains are the defaults.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

from ehs_bench.reproduce.cases import (
    CASES,
    CASES_DIR,
    CHAPTER_NOTES,
    CHAPTERS,
    DOB_TUSTIN_318,
    DOB_TUSTIN_1000,
    OURS_ALPHA,
    RIPPLE_MARGIN,
    RIPPLE_WINDOW_S,
    VARIANTS,
    Case,
    Row,
    run_case,
)
from ehs_bench.reproduce.claims import (
    CLAIMS,
    Claim,
    ClaimsByRate,
    claims_ch3,
    claims_ch4,
    claims_ch5,
)
from ehs_bench.reproduce.figures import figures
from ehs_bench.reproduce.text import claims_text, estimates_text, table

__all__ = [
    "CASES",
    "CASES_DIR",
    "CHAPTERS",
    "CHAPTER_NOTES",
    "CLAIMS",
    "DOB_TUSTIN_1000",
    "DOB_TUSTIN_318",
    "OURS_ALPHA",
    "RIPPLE_MARGIN",
    "RIPPLE_WINDOW_S",
    "VARIANTS",
    "Case",
    "Claim",
    "ClaimsByRate",
    "Row",
    "claims_ch3",
    "claims_ch4",
    "claims_ch5",
    "claims_text",
    "estimates_text",
    "figures",
    "reproduce",
    "run_case",
    "table",
]


def reproduce(
    chapter: str,
    rate_hz: float,
    out_dir: Path,
    progress: Callable[[str], None] | None = None,
    only: set[str] | None = None,
    duration_s: float | None = None,
) -> tuple[list[Row], list[Claim]]:
    """Run the chapter's cases (or the case ids in `only`) and evaluate its claims (`run_case`
    is looked up here, in this module, so a test may stand in a shorter run)."""
    rows: list[Row] = []
    for case in CASES[chapter]:
        if only is not None and case.id not in only:
            continue
        for controller in case.controllers:
            if progress is not None:
                progress(f"{case.id} {controller} at {rate_hz:g} Hz")
            rows.append(run_case(case, controller, rate_hz, out_dir / chapter, duration_s))
    return rows, CLAIMS[chapter](rows)

"""`ehs-bench reproduce`: the dissertation's cases at one or more rates, its claims checked."""

from __future__ import annotations

import argparse
import json
import math
import sys
import textwrap
from pathlib import Path
from typing import Any

from ehs_bench.cli.common import EXIT_OK, check_out_dir
from ehs_bench.config import load_experiment
from ehs_bench.core.errors import ConfigError
from ehs_bench.references import rate_problem
from ehs_bench.reproduce import (
    CASES,
    CASES_DIR,
    CHAPTER_NOTES,
    CHAPTERS,
    Claim,
    ClaimsByRate,
    Row,
    claims_text,
    estimates_text,
    figures,
    reproduce,
    table,
)


def _check_reproduce_rates(rates: list[float], chapters: tuple[str, ...]) -> None:
    """Refuse, before any case runs, a rate too slow for a case's reference (the rule that
    `plan_run` applies to each run: `references.rate_problem`)."""
    for ch in chapters:
        for case in CASES[ch]:
            exp, _ = load_experiment(CASES_DIR / case.file)
            for rate in rates:
                problem = rate_problem(exp.reference, rate)
                if problem is not None and problem[0] == "refuse":
                    raise ConfigError(f"--rate: {problem[1]} ({case.id}, {case.file})")


def _print_chapter(ch: str, rate: float, out: Path, rows: list[Row], claims: list[Claim]) -> None:
    print(f"\n{ch} at {rate:g} Hz (true position; logs and figures in {out / ch})")
    print(table(rows))
    if estimates_text(rows):
        print("observers (against the plant's truth):")
        print(estimates_text(rows))
    for r in rows:
        for f in r.failed_checks:
            print(f"  note: {r.case} {r.controller}: gain condition fails: {f}")
    print("claims:")
    print(claims_text(claims))
    if ch in CHAPTER_NOTES:
        print(textwrap.fill(CHAPTER_NOTES[ch], 94, initial_indent="note: ", subsequent_indent="  "))


def main(args: argparse.Namespace) -> int:
    try:
        rates = [float(r) for r in args.rate.split(",")]
    except ValueError:
        raise ConfigError(
            f"--rate: expected Hz values separated by commas, got {args.rate!r}"
        ) from None
    if not all(r > 0 and math.isfinite(r) for r in rates):
        raise ConfigError(f"--rate: rates must be positive, got {args.rate!r}")
    check_out_dir(args.out, "--out")
    chapters = CHAPTERS if args.chapter == "all" else (args.chapter,)
    _check_reproduce_rates(rates, chapters)
    report: dict[str, Any] = {"rates_hz": rates, "results": []}
    by_rate = ClaimsByRate()
    for rate in rates:
        for ch in chapters:
            out = args.out / f"{rate:g}Hz"
            out.mkdir(parents=True, exist_ok=True)
            note = None if args.json else (lambda msg: print(f"  running {msg}", file=sys.stderr))
            rows, claims = reproduce(ch, rate, out, progress=note)
            pngs = [] if args.no_figures else figures(rows, out / ch)
            by_rate.add(rate, claims)
            report["results"].append(
                {
                    "chapter": ch,
                    "rate_hz": rate,
                    "rows": [r.as_dict() for r in rows],
                    "claims": [c.as_dict() for c in claims],
                    "notes": CHAPTER_NOTES.get(ch, ""),
                    "figures": [str(p) for p in pngs],
                }
            )
            if not args.json:
                _print_chapter(ch, rate, out, rows, claims)
    report["claims_by_rate"] = by_rate.as_list()
    if args.json:
        print(json.dumps(report, allow_nan=False))
    elif len(rates) > 1:
        print("\n" + by_rate.text(rates))
    return EXIT_OK

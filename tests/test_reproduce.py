"""`ehs-bench reproduce`: the claims' logic on known rows, and one short case end to end."""

from __future__ import annotations

import json

import pytest

from ehs_bench import cli
from ehs_bench.reproduce import CASES, CASES_DIR, Row, claims_ch5, reproduce


def row(
    case: str, controller: str, max_e: float, rms: float, kb: float | None = 1e-3, **extra: float
) -> Row:
    m = {
        "max_abs_error_m": max_e,
        "rms_error_m": rms,
        "mean_abs_error_m": rms,
        "max_abs_current_ma": 5.0,
        "saturated_fraction": 0.0,
    }
    held = None if kb is None else max_e < kb
    return Row(case, controller, 1000.0, "completed", m, m, kb, held, dict(extra))


def test_every_case_file_exists_and_names_its_compared_controllers():
    from ehs_bench.controllers import REGISTRY
    from ehs_bench.reproduce import VARIANTS

    for cases in CASES.values():
        for case in cases:
            assert (CASES_DIR / case.file).is_file(), case.file
            names = {VARIANTS[c][0] if c in VARIANTS else c for c in case.controllers}
            assert names <= set(REGISTRY), case.controllers


def test_chapter5_claims_decide_on_the_numbers():
    rows = [
        row("C5-1", "clf", 18e-3, 10e-3, kb=None),
        row("C5-1", "blf", 0.5e-3, 0.25e-3),
        row("C5-1", "blf_hgdob", 0.1e-3, 0.01e-3),
        # case 3: the HGDOB variant breaks the constraint and is not the best
        row("C5-3", "clf", 0.5e-3, 0.3e-3, kb=None),
        row("C5-3", "blf", 0.4e-3, 0.1e-3),
        row("C5-3", "blf_hgdob", 1.2e-3, 0.2e-3),
    ]
    verdict = {(c.case, c.text): c.holds for c in claims_ch5(rows)}
    assert verdict[("C5-1", "BLF w/ HGDOB keeps |z1| < kb")] is True
    assert verdict[("C5-1", "CLF violates |z1| < kb")] is True
    assert verdict[("C5-3", "BLF w/ HGDOB keeps |z1| < kb")] is False
    assert (
        verdict[("C5-3", "BLF w/ HGDOB has the lowest RMS error of CLF, BLF, BLF w/ HGDOB")]
        is False
    )
    assert verdict[("C5-3", "CLF violates |z1| < kb")] is False  # 0.5 mm < kb
    # cases with no runs are undecided, not passed
    assert verdict[("C5-2", "BLF w/ HGDOB keeps |z1| < kb")] is None


def test_dob_ripple_claims_keep_the_printed_and_the_sensitivity_rows_apart():
    from ehs_bench.reproduce import DOB_TUSTIN_318, DOB_TUSTIN_1000

    tripped = row("C5-6", DOB_TUSTIN_318, 2e-3, 1e-3)
    tripped.status = "tripped"
    rows = [
        row("C5-6", "blf_dob", 0.1e-3, 0.03e-3, ripple_d2_hat=47.7),
        row("C5-6", "blf_hgdob", 0.1e-3, 0.03e-3, ripple_d2_hat=55.3),
        row("C5-6", DOB_TUSTIN_1000, 0.5e-3, 0.07e-3, ripple_d2_hat=123.9),
        tripped,
    ]
    got = {c.text: c for c in claims_ch5(rows) if c.case == "C5-6"}
    base = "the DOB (5.8) amplifies the noise: its d2_hat ripple exceeds the HGDOB's"
    assert got[base].holds is False and "47.7 vs 55.3, x0.86" in got[base].detail
    assert got[base + " (sensitivity: DOB d/dt Tustin 1000 Hz)"].holds is True
    t318 = got[base + " (sensitivity: DOB d/dt Tustin 318 Hz)"]
    assert t318.holds is None and f"{DOB_TUSTIN_318}: tripped" in t318.detail
    assert got[base + " (ours: filtered alpha dot)"].holds is None  # not run


def test_a_ripple_tie_is_not_a_larger_ripple():
    verdict = {
        c.text: c.holds
        for c in claims_ch5(
            [
                row("C5-5", "blf_dob", 0.1e-3, 0.01e-3, ripple_d2_hat=10.4),
                row("C5-5", "blf_hgdob", 0.1e-3, 0.01e-3, ripple_d2_hat=10.0),
            ]
        )
    }
    text = "the DOB (5.8) ripples at start and friction reversals: its d2_hat ripple exceeds"
    assert verdict[text + " the HGDOB's"] is False  # 4 % is a tie (RIPPLE_MARGIN)


def test_one_case_through_the_whole_bench(tmp_path):
    rows, claims = reproduce("ch5", 1000.0, tmp_path, only={"C5-3"}, duration_s=1.0)
    assert [r.controller for r in rows] == ["clf", "blf", "blf_hgdob"]
    assert all(r.status == "completed" and r.log for r in rows)
    by = {r.controller: r for r in rows}
    # the barrier keeps the error inside kb where the plain CLF does not (-30 % uncertainty)
    assert by["blf_hgdob"].constraint_held and by["blf"].constraint_held
    assert by["clf"].metrics_true["max_abs_error_m"] > 1e-3
    c53 = {c.text: c.holds for c in claims if c.case == "C5-3"}
    assert c53["CLF violates |z1| < kb"] is True
    assert c53["BLF w/ HGDOB keeps |z1| < kb"] is True


def test_cli_json_and_bad_rate(tmp_path, capsys):
    assert cli.main(["reproduce", "ch5", "--rate", "fast", "--out", str(tmp_path)]) == 2
    assert "--rate" in capsys.readouterr().err
    assert cli.main(["reproduce", "ch9"]) == 2


def test_json_report_shape(tmp_path, monkeypatch, capsys):
    import ehs_bench.reproduce as rp

    monkeypatch.setitem(rp.CASES, "ch5", [c for c in rp.CASES["ch5"] if c.id == "C5-2"])
    real = rp.run_case
    monkeypatch.setattr(rp, "run_case", lambda *a, **k: real(*a[:4], duration_s=0.5))
    assert cli.main(["reproduce", "ch5", "--out", str(tmp_path), "--json", "--no-figures"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["rates_hz"] == [1000.0]
    (res,) = report["results"]
    assert res["chapter"] == "ch5" and len(res["rows"]) == 3 and res["claims"]
    assert all(set(c) == {"case", "text", "holds", "detail"} for c in res["claims"])
    assert report["claims_by_rate"][0]["holds"].keys() == {"1000"}


@pytest.mark.slow  # renders a chapter's figures; test_replay covers the plotting code
def test_figures_give_each_estimating_run_its_own_panel(tmp_path):
    import matplotlib.image

    from ehs_bench.reproduce import figures

    rows, _ = reproduce("ch5", 1000.0, tmp_path, only={"C5-2", "C5-5"}, duration_s=0.3)
    pngs = {p.name: matplotlib.image.imread(p) for p in figures(rows, tmp_path)}
    assert set(pngs) == {"C5-2-1000Hz.png", "C5-5-1000Hz.png"}
    # 110 dpi; 2.4 in per panel for the first five, 1.6 in for each further one.
    # C5-2: tracking, error, current + blf_hgdob's d2_hat (clf and blf estimate nothing)
    assert pngs["C5-2-1000Hz.png"].shape[0] == round(110 * 2.4 * 4)
    # C5-5: the three + one d2_hat panel for each of its six observer runs
    assert pngs["C5-5-1000Hz.png"].shape[0] == round(110 * (2.4 * 5 + 1.6 * 4))


def test_claims_by_rate_table_and_json():
    from ehs_bench.reproduce import Claim, ClaimsByRate

    by_rate = ClaimsByRate()
    by_rate.add(1000.0, [Claim("C5-1", "a", True, ""), Claim("C5-2", "b", None, "")])
    by_rate.add(5000.0, [Claim("C5-1", "a", False, "")])
    assert by_rate.as_list() == [
        {"case": "C5-1", "claim": "a", "holds": {"1000": True, "5000": False}},
        {"case": "C5-2", "claim": "b", "holds": {"1000": None}},
    ]
    assert by_rate.text([1000.0, 5000.0]).splitlines() == [
        "claims by control rate:",
        "     1000    5000  Hz",
        "    holds      no  C5-1: a",
        "        ?       ?  C5-2: b",
    ]

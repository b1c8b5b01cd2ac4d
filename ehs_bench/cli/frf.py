"""`ehs-bench frf`: the actuator's and the closed loop's frequency responses by stepped sine,
under the same safety supervisor as any run; on a simulated rig, beside the linearised
model's (`ehs_bench.frf`)."""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from ehs_bench import frf
from ehs_bench.bench import execute, summary
from ehs_bench.cli.common import (
    EXIT_OK,
    EXIT_TRIPPED,
    check_out_dir,
    stopped_by_signals,
    warn,
    workers_text,
)
from ehs_bench.cli.planning import load_inputs
from ehs_bench.config import ExperimentConfig, Rig
from ehs_bench.core.errors import ConfigError
from ehs_bench.core.values import number_text, read_assignments
from ehs_bench.logread import read_log
from ehs_bench.plan import Plan, plan_run
from ehs_bench.references import SineConfig
from ehs_bench.settings import apply_settings, split_settings
from ehs_bench.sweep import Outcome, Point, SweepRunner, dask_engine, pool_jobs, shared_bus
from sim_target.config import ConstantLoadConfig

SEGMENTS = 5  # coherence from this many parts of the window (periods: a multiple of it)


def _frequencies(args: argparse.Namespace, rate_hz: float) -> list[tuple[float, int]]:
    """The log-spaced frequencies, each snapped to whole cycles per `--periods` periods."""
    lo, hi, n = args.lo, args.hi, args.points
    if not (0 < lo < hi and math.isfinite(hi)):
        raise ConfigError(f"--from {lo:g} --to {hi:g}: expected 0 < FROM < TO [Hz]")
    if hi >= rate_hz / 4:
        raise ConfigError(
            f"--to {hi:g}: at {rate_hz:g} Hz a response is measured up to a quarter of the "
            f"rate ({rate_hz / 4:g} Hz)"
        )
    if n < 2:
        raise ConfigError(f"--points: expected at least 2, got {n}")
    if args.periods < SEGMENTS or args.periods % SEGMENTS:
        raise ConfigError(f"--periods: expected a multiple of {SEGMENTS}, got {args.periods}")
    out = [
        frf.snapped_frequency(float(f), rate_hz, args.periods, SEGMENTS)
        for f in np.geomspace(lo, hi, n)
    ]
    return list(dict(out).items())  # a frequency snapped twice is measured once


def _amplitude(args: argparse.Namespace, f_hz: float) -> float:
    """The sine's amplitude at f: --amplitude, lowered so its peak speed stays --max-speed."""
    return min(args.amplitude, args.max_speed / (2 * math.pi * f_hz))


@dataclass(frozen=True)
class Frequency:
    """One frequency's run: its plan, the (snapped) frequency, the analysed cycles at the
    end of the run, and the run's length."""

    plan: Plan
    f_hz: float
    window: int
    duration_s: float


def _plans(
    args: argparse.Namespace, exp: ExperimentConfig, rig: Rig, gains: dict[str, Any]
) -> list[Frequency]:
    """One run per frequency, each a sine after `--settle` (at least a period)."""
    if args.amplitude <= 0 or args.max_speed <= 0:
        raise ConfigError("--amplitude, --max-speed: expected positive values")
    rate = exp.rate_hz
    offset = getattr(exp.reference, "offset_m", 0.0)
    out = []
    for f, n in _frequencies(args, rate):
        settle = max(round(args.settle * rate), round(rate / f))  # at least one period
        duration = (settle + n) / rate
        ref = SineConfig(kind="sine", amplitude_m=_amplitude(args, f), frequency_hz=f)
        ref = ref.model_copy(update={"offset_m": offset})
        e = exp.model_copy(
            update={"reference": ref, "duration_s": duration, "name": f"frf-{f:.4g}Hz"}
        )
        plan = plan_run(
            e,
            args.experiment,
            rig,
            controller=args.controller,
            out_dir=args.out,
            rate_flag=args.rate is not None,
            gain_overrides=gains or None,
        )
        out.append(Frequency(plan, f, n, duration))
    return out


def _measure(path: Path, f: float, n: int, rate: float, truth: bool) -> dict[str, Any]:
    """The two responses at f from one run's log (its last n cycles)."""
    c = read_log(path).cycles
    w = slice(len(c["t"]) - n, len(c["t"]))
    if np.any(np.diff(c["cycle"][w]) != 1):  # a late realtime cycle leaves no row
        raise ConfigError(
            f"{path}: the run skipped cycles in its analysed periods (late realtime cycles); "
            "its samples are not evenly spaced: rerun on a quieter machine"
        )
    xd = c["reference.x"][w]
    x1 = c["plant.x1"][w] if truth else c["measurement.position_m"][w]
    u = c["current.applied_ma"][w]
    h_cl, coh_cl = frf.single_bin(xd, x1, f, rate, SEGMENTS)
    h_u, coh_u = frf.single_bin(xd, u, f, rate, SEGMENTS)
    if truth:
        h_v, coh_v = frf.single_bin(xd, c["plant.x2"][w], f, rate, SEGMENTS)
    else:  # velocity: the position's response times j w
        h_v, coh_v = h_cl * 2j * math.pi * f, coh_cl
    return {
        "closed_loop": h_cl,
        "closed_loop_coherence": coh_cl,
        "plant": h_v / h_u,
        "plant_coherence": min(coh_u, coh_v),
    }


def _run_all(
    args: argparse.Namespace, plans: list[Frequency], rig: Rig
) -> tuple[list[dict[str, Any] | None], str]:
    """Each frequency's run: its summary (None if it did not run) and how it ran."""
    if not rig.simulated:  # the rig itself: one run after another, each supervised
        out: list[dict[str, Any] | None] = []
        for q in plans:
            result, path = execute(q.plan, seed=q.plan.experiment.seed, duration_s=q.duration_s)
            out.append(summary(q.plan, result, path))
            if result.status != "completed":
                break
        return out + [None] * (len(plans) - len(out)), "the rig, one run at a time"
    engine = dask_engine(
        jobs=args.jobs,
        workers=args.workers,
        scheduler=args.scheduler,
        shared_bus=shared_bus(rig),
        default_workers=None,
    )
    jobs = pool_jobs(args.jobs, len(plans), shared_bus(rig))
    points = [
        Point(i, {"frequency_hz": q.f_hz}, q.plan, q.plan.experiment.seed, q.duration_s)
        for i, q in enumerate(plans)
    ]

    class _Study:
        def __init__(self) -> None:
            self.points, self.out_dir = points, args.out

    runner = SweepRunner(_Study(), jobs, engine=engine)
    with stopped_by_signals(runner.request_stop):
        outcomes: list[Outcome] = runner.run()
    how = workers_text(engine.n_workers if engine else jobs, engine is not None)
    return [o.summary for o in outcomes], how


def main(args: argparse.Namespace) -> int:
    """`frf`: the stepped-sine runs, the responses, the model beside them, a Bode plot."""
    gains, config = split_settings(read_assignments(args.set))
    exp, rig = load_inputs(args)
    exp, rig = apply_settings(exp, args.experiment, rig, config)
    check_out_dir(args.out, "--out")
    plans = _plans(args, exp, rig, gains)
    warn(w for q in plans for w in q.plan.warnings)
    rate = exp.rate_hz
    if not args.json:
        lo, hi = plans[0].f_hz, plans[-1].f_hz
        print(
            f"frf: {len(plans)} frequencies {lo:.3g}-{hi:.3g} Hz, {args.periods} periods each "
            f"after {args.settle:g} s, on {rig.config.name}; logs in {args.out}",
            file=sys.stderr,
        )
    summaries, how = _run_all(args, plans, rig)
    truth = rig.simulated
    model = _model(plans, rig, rate, [q.f_hz for q in plans])
    dense = list(np.geomspace(plans[0].f_hz, plans[-1].f_hz, 300))
    curve = list(zip(dense, _model(plans, rig, rate, dense), strict=True))
    rows: list[dict[str, Any]] = []
    for q, s, m in zip(plans, summaries, model, strict=True):
        f, n = q.f_hz, q.window
        row: dict[str, Any] = {"frequency_hz": f, "amplitude_m": _amplitude(args, f)}
        if s is None or s.get("log") is None or s["status"] != "completed":
            row["status"] = "not run" if s is None else s["status"]
            rows.append(row)
            continue
        got = _measure(Path(s["log"]), f, n, rate, truth)
        saturated = (s.get("metrics") or {}).get("saturated_fraction") or 0.0
        row.update(status="completed", saturated_fraction=saturated, log=s["log"])
        for key in ("closed_loop", "plant"):
            h = got[key]
            row[f"{key}_db"] = float(frf.db(h))
            row[f"{key}_deg"] = math.degrees(float(np.angle(h)))
            row[f"{key}_coherence"] = got[f"{key}_coherence"]
            hm = m.get(key)
            if hm is not None:
                row[f"{key}_model_db"] = float(frf.db(hm))
                row[f"{key}_model_deg"] = math.degrees(float(np.angle(hm)))
        rows.append(row)
    report = _report(rows, plans, rig, how, args)
    _write(args.out, report, rows)
    if not args.no_figures:
        _bode(args.out / "bode.png", rows, report, curve)
    if args.json:
        print(json.dumps(report, allow_nan=False))
    else:
        _print(report, rows)
    return EXIT_OK if all(r["status"] == "completed" for r in rows) else EXIT_TRIPPED


def _model(
    plans: list[Frequency], rig: Rig, rate: float, f: list[float]
) -> list[dict[str, complex | None]]:
    """The linearised model's responses at the frequencies `f` (simulated rig only; the
    closed loop for pi_ff, the one linear controller)."""
    none: list[dict[str, complex | None]] = [{} for _ in f]
    sim = rig.simulation
    if sim is None or not isinstance(sim.load, ConstantLoadConfig):
        return none
    plan = plans[0].plan
    lin = frf.linearise(
        sim.true_params(),
        getattr(plan.experiment.reference, "offset_m", 0.0),
        sim.load.force_N,
    )
    g = frf.plant_response(lin, 1.0 / rate, f, 1)
    t: list[complex | None] = [None] * len(f)
    if plan.controller_cls.name == "pi_ff":
        gains = plan.gains
        t = list(
            frf.pi_ff_closed_loop(lin, 1.0 / rate, f, gains.kp, gains.ki, gains.kff)  # type: ignore[attr-defined]
        )
    return [{"plant": complex(gk), "closed_loop": tk} for gk, tk in zip(g, t, strict=True)]


COHERENCE_MIN = 0.95  # the points a response's figures and the model comparison use


def _response_figures(rows: list[dict[str, Any]], key: str) -> dict[str, Any]:
    """One response's figures (measured, and the model's), over the completed points whose
    coherence is at least COHERENCE_MIN and whose current never saturated; the largest
    difference from the model there."""
    good = [
        r
        for r in rows
        if r["status"] == "completed"
        and r[f"{key}_coherence"] >= COHERENCE_MIN
        and not r["saturated_fraction"]
    ]
    out: dict[str, Any] = {"points_used": len(good)}
    if len(good) < 2:
        return out
    f = [r["frequency_hz"] for r in good]
    h = np.array(
        [10 ** (r[f"{key}_db"] / 20) * np.exp(1j * np.radians(r[f"{key}_deg"])) for r in good]
    )
    out["measured"] = frf.figures(f, h)
    if f"{key}_model_db" in good[0]:
        hm = np.array(
            [
                10 ** (r[f"{key}_model_db"] / 20) * np.exp(1j * np.radians(r[f"{key}_model_deg"]))
                for r in good
            ]
        )
        out["model"] = frf.figures(f, hm)
        out["max_model_error_db"] = float(np.max(np.abs(frf.db(h) - frf.db(hm))))
        dphi = np.degrees(np.angle(h / hm))  # wrapped: the difference, not the phases
        out["max_model_error_deg"] = float(np.max(np.abs(dphi)))
    return out


def _report(
    rows: list[dict[str, Any]],
    plans: list[Frequency],
    rig: Rig,
    how: str,
    args: argparse.Namespace,
) -> dict[str, Any]:
    plan = plans[0].plan
    return {
        "experiment": str(args.experiment),
        "rig": rig.config.name,
        "controller": plan.controller_cls.name,
        "rate_hz": plan.experiment.rate_hz,
        "method": "stepped sine",
        "periods": args.periods,
        "settle_s": args.settle,
        "ran_on": how,
        "coherence_min": COHERENCE_MIN,
        "closed_loop": _response_figures(rows, "closed_loop"),
        "plant": _response_figures(rows, "plant"),
        "points": rows,
    }


def _write(out: Path, report: dict[str, Any], rows: list[dict[str, Any]]) -> None:
    """frf.json (the report) and frf.csv (one row per frequency)."""
    (out / "frf.json").write_text(json.dumps(report, indent=2, allow_nan=False) + "\n")
    keys: list[str] = []
    for r in rows:
        keys += [k for k in r if k not in keys]
    with (out / "frf.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        w.writerows({k: repr(v) if isinstance(v, float) else v for k, v in r.items()} for r in rows)


def _bode(
    path: Path,
    rows: list[dict[str, Any]],
    report: dict[str, Any],
    curve: list[tuple[float, dict[str, complex | None]]],
) -> None:
    """Magnitude, phase and coherence of both responses: measured as points, the model as a
    line (simulated rig)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    done = [r for r in rows if r["status"] == "completed"]
    fig, axes = plt.subplots(3, 2, figsize=(11, 8), sharex=True, squeeze=False)
    for col, (key, title, unit) in enumerate(
        (("closed_loop", "closed loop xd -> x1", "m/m"), ("plant", "plant u -> x2", "(m/s)/mA"))
    ):
        f = [r["frequency_hz"] for r in done]
        ax_m, ax_p, ax_c = axes[0][col], axes[1][col], axes[2][col]
        ax_m.semilogx(f, [r[f"{key}_db"] for r in done], "o", ms=4, label="measured")
        ax_p.semilogx(
            f, np.degrees(np.unwrap(np.radians([r[f"{key}_deg"] for r in done]))), "o", ms=4
        )
        line = [(fm, h) for fm, m in curve if (h := m.get(key)) is not None]
        if line:
            fm, hm = zip(*line, strict=True)
            ax_m.semilogx(fm, frf.db(np.array(hm)), "-", label="linearised (2.39)")
            ax_p.semilogx(fm, frf.phase_deg(np.array(hm)), "-")
        ax_c.semilogx(f, [r[f"{key}_coherence"] for r in done], "o-", ms=3)
        ax_c.axhline(COHERENCE_MIN, color="r", ls=":", lw=1)
        low = min([COHERENCE_MIN, *(r[f"{key}_coherence"] for r in done)])
        ax_c.set_ylim(low - 0.01, 1.005)
        ax_m.set_title(title)
        ax_m.set_ylabel(f"|H| [dB {unit}]")
        ax_p.set_ylabel("phase [deg]")
        ax_c.set_ylabel("coherence")
        ax_c.set_xlabel("frequency [Hz]")
        for ax in (ax_m, ax_p, ax_c):
            ax.grid(alpha=0.3, which="both")
        ax_m.legend(fontsize=8)
    fig.suptitle(
        f"{report['rig']}, {report['controller']} at {report['rate_hz']:g} Hz: stepped sine"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _hz(v: float | None) -> str:
    return number_text(v, ".3g") + (" Hz" if v is not None else "")


def _print(report: dict[str, Any], rows: list[dict[str, Any]]) -> None:
    print(
        f"frf {report['rig']}, {report['controller']} at {report['rate_hz']:g} Hz "
        f"(stepped sine, {report['periods']} periods a frequency; {report['ran_on']})"
    )
    head = (
        f"{'f Hz':>8} {'CL dB':>8} {'CL deg':>8} {'coh':>6} {'plant dB':>9} {'plant deg':>9} "
        f"{'coh':>6}"
    )
    model = any("plant_model_db" in r for r in rows)
    if model:
        head += f" {'model CL dB':>11} {'deg':>7} {'plant dB':>9} {'deg':>7}"
    print(head)
    for r in rows:
        if r["status"] != "completed":
            print(f"{r['frequency_hz']:8.3f}  {r['status']}")
            continue
        line = (
            f"{r['frequency_hz']:8.3f} {r['closed_loop_db']:8.3f} {r['closed_loop_deg']:8.2f} "
            f"{r['closed_loop_coherence']:6.3f} {r['plant_db']:9.3f} {r['plant_deg']:9.2f} "
            f"{r['plant_coherence']:6.3f}"
        )
        if model:
            line += (
                f" {number_text(r.get('closed_loop_model_db'), '.3f', width=11)}"
                f" {number_text(r.get('closed_loop_model_deg'), '.2f', width=7)}"
                f" {r['plant_model_db']:9.3f} {r['plant_model_deg']:7.2f}"
            )
        if r["saturated_fraction"]:
            line += "  (current saturated: not used)"
        print(line)
    for key, what in (("closed_loop", "closed loop"), ("plant", "plant")):
        fig = report[key]
        for src in ("measured", "model"):
            if src in fig:
                m = fig[src]
                print(
                    f"{what} ({src}): -3 dB at {_hz(m['bandwidth_3db_hz'])}, -90 deg at "
                    f"{_hz(m['phase_90_hz'])}, peak {m['peak_db']:+.2f} dB at {m['peak_hz']:.3g} Hz"
                )
        if "max_model_error_db" in fig:
            print(
                f"{what}: measured against the model, at most {fig['max_model_error_db']:.3f} dB "
                f"and {fig['max_model_error_deg']:.2f} deg over {fig['points_used']} points "
                f"with coherence >= {COHERENCE_MIN}"
            )

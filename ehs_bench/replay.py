"""Replay and analysis: a run's summary, figures and comparisons, from its log alone.

`summarize` recomputes what `ehs-bench run --json` printed — metrics, metrics_true, timing,
trips — from /bench/cycle, /bench/timing and /bench/events, with the same functions the
runner used (ehs_bench.metrics), so the figures agree to the last bit. The rest of the run
(controller, rig, mode, rate, seed) comes from the log's `run` metadata, its status and
duration from the stop event. What the log cannot give back: the wall time and the drivers'
`counters` (those are only in the summary the run logged, `RunLog.summary`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ehs_bench.bench import finite
from ehs_bench.logread import LogError, RunLog, read_log
from ehs_bench.loop import silent_text
from ehs_bench.metrics import timing_stats, tracking_metrics
from ehs_bench.safety import trip_text

if TYPE_CHECKING:
    from matplotlib.axes import Axes
    from matplotlib.figure import Figure

# the /bench/cycle fields the summary needs (a replay without figures reads only these)
SUMMARY_SIGNALS = (
    "reference.x",
    "measurement.position_m",
    "plant.x1",
    "current.applied_ma",
    "current.saturated",
)
_COMPARED = ("metrics", "metrics_true", "timing", "trips")  # checked against the logged summary


def load(
    path: Path | str, *, figures: bool = False, salvage: bool = False, compared: bool = False
) -> RunLog:
    """The log, with every signal for figures or only what the summary needs (`compared`:
    and what `compare` differences)."""
    if figures:
        return read_log(path, salvage=salvage)
    more = ("cycle", *(d[0] for d in DIFFERENCES)) if compared else ()
    return read_log(path, signals=(*SUMMARY_SIGNALS, *more), salvage=salvage)


def _empty() -> np.ndarray:
    return np.zeros(0)


def outcome_lines(s: dict[str, Any]) -> list[str]:
    """How a run ended, for a summary (`run` and `replay` alike): its trips as sentences, the
    devices quiet at the end, the stop reason."""
    lines = [f"  {trip_text(trip)}" for trip in s["trips"]]
    if s.get("silent_at_end"):
        lines.append(f"  quiet at the end: {silent_text(s['silent_at_end'])}")
    if s.get("stop_reason"):
        lines.append(f"  stopped: {s['stop_reason']}")
    return lines


def _timing(log: RunLog, overruns: int, skipped: int) -> dict[str, Any]:
    """The summary's `timing`, from /bench/timing (realtime: the deadline figures too)."""
    tm, rate = log.timing, log.rate_hz
    realtime = log.run.get("mode") == "realtime"
    compute = tm.get("compute_us", _empty())
    late_us = tm.get("lateness_us", _empty()) if realtime else _empty()
    starts_ns = _empty().astype(np.int64)
    if realtime and len(late_us):  # the runner's cycle starts: slot x period + lateness [ns]
        slots = np.rint(tm["t"] * rate).astype(np.int64)
        starts_ns = slots * round(1.0 / rate * 1e9) + np.rint(late_us * 1e3).astype(np.int64)
    return timing_stats(compute, late_us, starts_ns).result(overruns, skipped, realtime)


def _integrity(log: RunLog, n: int) -> dict[str, Any]:
    """`log_complete` and, for a log that is not, what was `recovered` of it."""
    c = log.cycles
    integrity = log.integrity
    out: dict[str, Any] = {"log_complete": bool(integrity and integrity.complete)}
    if integrity is not None and not integrity.complete:
        out["recovered"] = {
            "cycles": n,
            "t_end_s": float(c["t"][-1]) if n else None,
            "chunks": integrity.chunks,
            "summary_section": integrity.summary_section,
            "skipped_bytes": integrity.skipped_bytes,
            "note": integrity.note,
        }
    return out


def _cycle_every(log: RunLog) -> int:
    """The run's log.cycle_every (1 for a log without its config, or from before the key)."""
    try:
        return int(log.experiment.get("log", {}).get("cycle_every", 1))
    except LogError:
        return 1


def summarize(log: RunLog) -> dict[str, Any]:
    """The run's summary recomputed from its log: the keys of `run --json` that the log holds
    (NaN as None), what the log says about the run, and how complete the log was."""
    run = log.run
    c, tm = log.cycles, log.timing
    rate = log.rate_hz
    n = len(c.get("t", ()))
    x = c.get("measurement.position_m", _empty())
    xd = c.get("reference.x", _empty())
    applied = c.get("current.applied_ma", _empty())
    saturated = c.get("current.saturated", np.zeros(0, bool))
    missing = [k for k in ("t", *SUMMARY_SIGNALS[:2], *SUMMARY_SIGNALS[3:]) if k not in c]
    if n and missing:
        raise LogError(
            f"{log.path}: /bench/cycle has no {', '.join(missing)} (not an ehs-bench log?)"
        )
    simulated = "plant.x1" in c or (not n and log.rig.get("simulation") is not None)
    stop = log.stop
    stop_data = (stop or {}).get("data", {})
    status = stop_data.get("status", "unfinished") if stop else "unfinished"
    overruns = int(tm["overruns"][-1]) if len(tm.get("overruns", ())) else 0
    if stop is not None:  # every slot up to the stop was run or skipped
        skipped = round(stop["t"] * rate) - int(stop_data.get("cycles", n))
    else:
        skipped = int(tm["skipped_cycles"][-1]) if len(tm.get("skipped_cycles", ())) else 0
    out: dict[str, Any] = {
        "status": status,
        "controller": run.get("controller"),
        "rig": run.get("rig"),
        "mode": run.get("mode"),
        "rate_hz": rate,
        "seed": log.run_number("seed", int) if "seed" in run else None,
        "n_cycles": n,
        "duration_s": stop["t"] if stop else (float(c["t"][-1]) + 1.0 / rate if n else 0.0),
        "metrics": tracking_metrics(x - xd, applied, saturated),
    }
    if simulated:
        truth = c.get("plant.x1", _empty())
        out["metrics_true"] = tracking_metrics(truth - xd, applied, saturated)
    out["timing"] = _timing(log, overruns, skipped)
    out["trips"] = log.trips
    message = (stop or {}).get("message", "")
    reason = message.removeprefix("run ended: ")
    if stop_data.get("error"):
        out["error"] = stop_data["error"]
    elif stop and reason != status:
        out["stop_reason"] = reason
    if stop_data.get("silent"):
        out["silent_at_end"] = stop_data["silent"]
    if log.faults:
        out["faults"] = log.faults
    if log.exchanges is not None:  # an EtherCAT run: its logged process-data exchanges
        out["ethercat"] = dict(log.exchanges)
    out["log"] = str(log.path)
    out |= _integrity(log, n)
    error = log.metadata.get("log_error", {}).get("error")
    if error:  # the writer ended the file early, e.g. on a full disk
        out["log_error"] = f"log: {error}"
    if stop is None:
        out["note"] = (
            "no stop event: the log ends before the run did (its writer failed)"
            if error
            else "no stop event: the bench process ended without closing the run"
        )
    every = _cycle_every(log)
    if every > 1:  # log.cycle_every: the figures are of the kept cycles, not of the run's
        out["cycle_every"], out["cycles_logged"] = every, n
        out["n_cycles"] = int(stop_data.get("cycles", n))
    out = finite(out)
    logged = log.summary
    out["logged_summary_agrees"] = (
        None
        if logged is None or every > 1
        else all(_same(out.get(k), logged.get(k)) for k in _COMPARED)
    )
    return out


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, float) and isinstance(b, float):
        return math.isclose(a, b, rel_tol=1e-12, abs_tol=0.0)
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, list) and isinstance(b, list):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b, strict=True))
    return a == b


# -- text --------------------------------------------------------------------------------
def _num(value: float | None, scale: float = 1.0, fmt: str = ".4f") -> str:
    return "n/a" if value is None else format(value * scale, fmt)


def human(s: dict[str, Any]) -> str:
    """The replayed summary as a short table."""
    m, tm = s["metrics"], s["timing"]
    mt = s.get("metrics_true")
    seed = f", seed {s['seed']}" if s.get("seed") is not None else ""
    lines = [
        f"{s['controller']} on {s['rig']} ({s['mode']}, {s['rate_hz']:g} Hz{seed}): "
        f"{s['status']}, {s['n_cycles']} cycles, {s['duration_s']:g} s",
    ]
    agrees = s.get("logged_summary_agrees")
    check = "; no logged summary"
    if agrees is not None:
        check = "; its logged summary agrees" if agrees else "; its logged summary DIFFERS"
    lines.append(f"log: {s['log']} ({'complete' if s['log_complete'] else 'INCOMPLETE'}{check})")
    if "recovered" in s:
        lines.append(f"  recovered: {s['recovered']['note']}")
    if "note" in s:
        lines.append(f"  note: {s['note']}")
    head = f"  {'':26s} {'measured':>10s}" + (f" {'true':>10s}" if mt else "")
    lines.append(head)
    for key, label in (
        ("rms_error_m", "rms error [mm]"),
        ("max_abs_error_m", "max |error| [mm]"),
        ("mean_abs_error_m", "mean |error| [mm]"),
    ):
        row = f"  {label:26s} {_num(m[key], 1e3):>10s}"
        if mt:
            row += f" {_num(mt[key], 1e3):>10s}"
        lines.append(row)
    lines.append(
        f"  {'max |applied current| [mA]':26s} {_num(m['max_abs_current_ma'], 1, '.3f'):>10s}"
    )
    lines.append(
        f"  {'saturated [% of cycles]':26s} {_num(m['saturated_fraction'], 100, '.2f'):>10s}"
    )
    cu = tm["compute_us"]
    lines.append(
        f"  {'compute p50/p99/max [us]':26s} {_num(cu['p50'], 1, '.1f')} / "
        f"{_num(cu['p99'], 1, '.1f')} / {_num(cu['max'], 1, '.1f')}"
    )
    lines.append(
        f"  {'overruns, skipped cycles':26s} {tm['overruns']}, {tm.get('skipped_cycles', 0)}"
    )
    ex = s.get("ethercat")
    if ex is not None:
        lines.append(
            f"  {'EtherCAT exchanges logged':26s} {ex['logged']}: {ex['lost']} lost, "
            f"{ex['wrong_wkc']} with a wrong working counter"
        )
    for f in s.get("faults", []):
        lines.append(f"  fault: t = {f.get('t', float('nan')):g} s: {f.get('message', f)}")
    lines += outcome_lines(s)
    if s.get("error"):
        lines.append(f"  error: {s['error']}")
    return "\n".join(lines)


# -- figures -----------------------------------------------------------------------------
MAX_POINTS = 4000  # per line: longer signals are drawn as their min/max envelope


def _envelope(t: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """At most 2*MAX_POINTS points that keep every peak: min and max per bin."""
    n = len(t)
    if n <= 2 * MAX_POINTS:
        return t, y
    k = math.ceil(n / MAX_POINTS)
    m = n // k
    tb = t[: m * k : k]
    yb = y[: m * k].reshape(m, k)
    lo, hi = yb.min(axis=1), yb.max(axis=1)
    return np.repeat(tb, 2), np.column_stack((lo, hi)).ravel()


def _line(ax: Axes, t: np.ndarray, y: np.ndarray, **kw: Any) -> None:
    ax.plot(*_envelope(t, np.asarray(y, dtype=float)), lw=kw.pop("lw", 0.9), **kw)


# the plant's states: label, unit, scale from SI
STATES = {
    "x1": ("position x1", "mm", 1e3),
    "x2": ("velocity x2", "m/s", 1.0),
    "x3": ("load pressure x3", "MPa", 1e-6),
    "x4": ("spool position x4", "µm", 1e6),
    "x5": ("spool velocity x5", "mm/s", 1e3),
}


def panels(log: RunLog) -> list[str]:
    """The figures this log gives, in order: position, error, current, pressure, and one per
    observer estimate that the log holds (x1_hat..x5_hat, d_hat)."""
    c = log.cycles
    out = ["position", "error", "current", "pressure"]
    out += [f"{s}_hat" for s in STATES if f"controller.{s}_hat" in c]
    if "controller.d_hat" in c:
        out.append("d_hat")
    return out


def _limit(log: RunLog, *keys: str) -> float | None:
    try:
        node: Any = log.rig
        for k in keys:
            node = node[k]
    except (KeyError, TypeError, LogError):
        return None
    return float(node) if isinstance(node, (int, float)) else None


def _draw(ax: Axes, log: RunLog, panel: str) -> None:
    c = log.cycles
    t = c["t"]
    if panel == "position":
        _line(ax, t, c["reference.x"] * 1e3, color="k", ls="--", label="reference xd")
        _line(ax, t, c["measurement.position_m"] * 1e3, label="measured x (LVDT)")
        if "plant.x1" in c:
            _line(ax, t, c["plant.x1"] * 1e3, alpha=0.8, label="true x1 (plant)")
        ax.set_ylabel("position [mm]")
    elif panel == "error":
        _line(ax, t, (c["measurement.position_m"] - c["reference.x"]) * 1e3, label="measured - xd")
        if "plant.x1" in c:
            _line(ax, t, (c["plant.x1"] - c["reference.x"]) * 1e3, alpha=0.8, label="true x1 - xd")
        lim = _limit(log, "safety", "tracking_error_max_m", "max")
        if lim:
            for sign in (1, -1):
                ax.axhline(
                    sign * lim * 1e3,
                    color="r",
                    ls=":",
                    lw=1,
                    label=f"±tracking_error_max_m ({lim * 1e3:g} mm)" if sign > 0 else None,
                )
        ax.set_ylabel("error [mm]")
    elif panel == "current":
        limit = _limit(log, "devices", "valve", "current_limit_ma")
        req = c["current.requested_ma"]
        _line(ax, t, req, color="0.6", label="requested (controller)")
        _line(ax, t, c["current.applied_ma"], label="applied (saturated, quantised)")
        if limit:
            for sign in (1, -1):
                ax.axhline(
                    sign * limit, color="k", ls=":", lw=0.8, label="± limit" if sign > 0 else None
                )
            finite_req = req[np.isfinite(req)]
            if len(finite_req) and np.abs(finite_req).max() > 3 * limit:
                ax.set_ylim(-3 * limit, 3 * limit)  # a runaway request would hide the rest
        ax.set_ylabel("current [mA]")
    elif panel == "pressure":
        _line(ax, t, c["measurement.load_pressure_pa"] * 1e-6, label="measured PA - PB")
        if "plant.x3" in c:
            _line(ax, t, c["plant.x3"] * 1e-6, alpha=0.8, label="true x3 (plant)")
        ax.set_ylabel("load pressure [MPa]")
    elif panel == "d_hat":
        if "plant.f_l" in c:
            _line(
                ax, t, c["plant.f_l"], color="k", lw=1.6, alpha=0.45, label="load force FL (plant)"
            )
        _line(ax, t, c["controller.d_hat"], label="d_hat (controller)")
        ax.set_ylabel("load force [N]")
    else:
        s = panel.removesuffix("_hat")
        label, unit, scale = STATES[s]
        if f"plant.{s}" in c:
            _line(
                ax, t, c[f"plant.{s}"] * scale, color="k", lw=1.6, alpha=0.45, label=f"{s} (plant)"
            )
        _line(ax, t, c[f"controller.{s}_hat"] * scale, label=f"{s}_hat (controller)")
        ax.set_ylabel(f"{label} [{unit}]")
    _marks(ax, log)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper right")


def _marks(ax: Axes, log: RunLog) -> None:
    """Trips (red) and injected faults (orange: start dashed, end dotted) on the time axis."""
    seen: set[str] = set()
    for f in log.faults:
        what = f.get("what", "start")
        label = f"fault {what}" if what not in seen else None
        seen.add(what)
        ax.axvline(
            f.get("t", np.nan),
            color="tab:orange",
            ls="--" if what == "start" else ":",
            lw=1.2,
            label=label,
        )
    for i, trip in enumerate(log.trips):
        ax.axvline(trip.get("t", np.nan), color="r", lw=1.2, label="trip" if i == 0 else None)


def _title(log: RunLog) -> str:
    run = log.metadata.get("run", {})
    stop = log.stop
    status = stop.get("data", {}).get("status", "?") if stop else "unfinished"
    trips = ", ".join(str(t.get("limit")) for t in log.trips)
    return (
        f"{log.path.name}: {run.get('controller')} on {run.get('rig')} "
        f"({run.get('mode')}, {log.rate_hz:g} Hz), {status}" + (f" ({trips})" if trips else "")
    )


def _figure(n_axes: int, height: float = 2.3) -> Figure:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(10, 0.8 + height * n_axes), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def plot(log: RunLog, out: Path) -> Figure:
    """One figure, a panel per quantity, sharing the time axis; saved to `out`."""
    if not len(log.cycles.get("t", ())):
        raise LogError(f"{log.path}: no cycles to plot")
    names = panels(log)
    fig = _figure(len(names))
    axes = fig.subplots(len(names), 1, sharex=True, squeeze=False)[:, 0]
    for ax, name in zip(axes, names, strict=True):
        _draw(ax, log, name)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(_title(log), fontsize=9)
    fig.savefig(out, dpi=100)
    return fig


def report(log: RunLog, out_dir: Path) -> list[Path]:
    """One PNG per panel in `out_dir`: position.png, error.png, ..., x2_hat.png."""
    if not len(log.cycles.get("t", ())):
        raise LogError(f"{log.path}: no cycles to plot")
    written = []
    for name in panels(log):
        fig = _figure(1, 3.2)
        ax = fig.subplots()
        _draw(ax, log, name)
        ax.set_xlabel("t [s]")
        ax.set_title(_title(log), fontsize=9)
        path = out_dir / f"{name}.png"
        fig.savefig(path, dpi=100)
        written.append(path)
    return written


# -- comparing runs ----------------------------------------------------------------------
DIFFERENCES = (  # what `compare` differences against the first run: signal, key, scale, unit
    ("measurement.position_m", "position_m", 1e3, "mm"),
    ("measurement.pressure_a_pa", "pressure_a_pa", 1e-6, "MPa"),
    ("measurement.pressure_b_pa", "pressure_b_pa", 1e-6, "MPa"),
    ("measurement.load_pressure_pa", "load_pressure_pa", 1e-6, "MPa"),
)


def differences(first: RunLog, other: RunLog) -> dict[str, float] | None:
    """RMS of `other` - `first`, cycle by cycle over the cycles both have (by cycle number),
    of the measured position and pressures (the twin against the rig); None when their rates
    differ (their cycles are not the same instants)."""
    if first.rate_hz != other.rate_hz:
        return None
    # the same cycles (by number: a late realtime cycle leaves no row) of both runs
    _, ia, ib = np.intersect1d(first.cycles["cycle"], other.cycles["cycle"], return_indices=True)
    out: dict[str, float] = {}
    for signal, key, _, _ in DIFFERENCES:
        a, b = first.cycles.get(signal), other.cycles.get(signal)
        if a is None or b is None or not len(ia):
            continue
        d = np.asarray(b, dtype=float)[ib] - np.asarray(a, dtype=float)[ia]
        out[key] = float(np.sqrt(np.mean(d * d)))
    return out


def compare(logs: Sequence[RunLog]) -> dict[str, Any]:
    """Each run's replayed summary, in the order given; each after the first with the RMS
    difference of its measured position and pressures from the first's (`differences`)."""
    runs = [summarize(lg) for lg in logs]
    for lg, s in zip(logs[1:], runs[1:], strict=True):
        s["rms_difference_to_first"] = differences(logs[0], lg)
    return {"runs": runs}


def _label(i: int, s: dict[str, Any]) -> str:
    return f"{i + 1}: {s['controller']}"


def compare_text(report_: dict[str, Any]) -> str:
    """The runs side by side: a column per run, a row per figure."""
    runs = report_["runs"]

    def metric(group: str, key: str, scale: float, fmt: str) -> list[str]:
        return [_num(s[group][key], scale, fmt) if s.get(group) else "-" for s in runs]

    rows: list[tuple[str, list[str]]] = [
        ("", [_label(i, s) for i, s in enumerate(runs)]),
        ("rig", [str(s["rig"]) for s in runs]),
        ("mode, rate [Hz]", [f"{s['mode']} {s['rate_hz']:g}" for s in runs]),
        ("status", [s["status"] for s in runs]),
        ("cycles", [str(s["n_cycles"]) for s in runs]),
        ("rms error [mm]", metric("metrics", "rms_error_m", 1e3, ".4f")),
        ("max |error| [mm]", metric("metrics", "max_abs_error_m", 1e3, ".4f")),
        ("mean |error| [mm]", metric("metrics", "mean_abs_error_m", 1e3, ".4f")),
        ("true rms error [mm]", metric("metrics_true", "rms_error_m", 1e3, ".4f")),
        ("true max |error| [mm]", metric("metrics_true", "max_abs_error_m", 1e3, ".4f")),
        ("max |applied current| [mA]", metric("metrics", "max_abs_current_ma", 1, ".3f")),
        ("saturated [%]", metric("metrics", "saturated_fraction", 100, ".2f")),
        ("compute p99 [us]", [_num(s["timing"]["compute_us"]["p99"], 1, ".1f") for s in runs]),
        ("overruns", [str(s["timing"]["overruns"]) for s in runs]),
        ("trips", [str(len(s["trips"])) for s in runs]),
    ]
    for _, key, scale, unit in DIFFERENCES:
        cells = ["-"] + [
            _num(d[key], scale, ".4f")
            if (d := s.get("rms_difference_to_first")) and key in d
            else "-"
            for s in runs[1:]
        ]
        if any(c != "-" for c in cells):
            rows.append(
                (f"rms diff to 1: {key.removesuffix('_m').removesuffix('_pa')} [{unit}]", cells)
            )
    w = 2 + max(len(cell) for _, cells in rows for cell in cells)
    lines = [f"  {label:28s}" + "".join(f"{c:>{w}s}" for c in cells) for label, cells in rows]
    for i, s in enumerate(runs):
        done = "" if s["log_complete"] else " (incomplete log)"
        lines.append(f"  {i + 1}: {s['log']}{done}")
    return "\n".join(lines)


def compare_plot(logs: Sequence[RunLog], out: Path) -> Figure:
    """The runs' tracking errors overlaid: measured, and true where the logs have it."""
    true = any("plant.x1" in lg.cycles for lg in logs)
    fig = _figure(2 if true else 1)
    axes = fig.subplots(2 if true else 1, 1, sharex=True, squeeze=False)[:, 0]
    for i, lg in enumerate(logs):
        c = lg.cycles
        if not len(c.get("t", ())):
            continue
        run = lg.metadata.get("run", {})
        label = f"{i + 1}: {run.get('controller')} ({lg.path.stem})"
        _line(axes[0], c["t"], (c["measurement.position_m"] - c["reference.x"]) * 1e3, label=label)
        if true and "plant.x1" in c:
            _line(axes[1], c["t"], (c["plant.x1"] - c["reference.x"]) * 1e3, label=label)
    axes[0].set_ylabel("error, measured - xd [mm]")
    if true:
        axes[1].set_ylabel("error, true x1 - xd [mm]")
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, loc="upper right")
    axes[-1].set_xlabel("t [s]")
    fig.suptitle(f"tracking error of {len(logs)} runs", fontsize=9)
    fig.savefig(out, dpi=100)
    return fig

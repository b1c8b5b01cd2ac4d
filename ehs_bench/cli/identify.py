"""`ehs-bench identify`: the simulated plant's parameters fitted to a logged run
(`ehs_bench.identify`), checked on another log, written as a rig file the twin runs."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from ehs_bench import identify as idf
from ehs_bench.cli.common import EXIT_OK, check_out_dir, figure_path
from ehs_bench.config import Rig, load_rig, read_rig_yaml
from ehs_bench.core.errors import ConfigError
from ehs_bench.core.model import PlantParams
from ehs_bench.logread import LogError, read_log
from sim_target.config import build_load

DEFAULT_PARAMS = "h1,h2,h3,b,coulomb_N"
PLANT_KEYS = (
    "m",
    "Ap",
    "k",
    "b",
    "h1",
    "h2",
    "h3",
    "kv",
    "Ps",
    "valve_dynamics",
    "wn",
    "zeta",
    "stroke_min_m",
    "stroke_max_m",
    "coulomb_N",
    "friction_smoothing_mps",
)


def _names(text: str, base: PlantParams, rig: Path) -> list[str]:
    """The parameters to fit, each one the log can tell apart: refused are a value of 0 in
    the rig (a fit scales the rig's value), the valve's wn and zeta on a plant without valve
    dynamics, and h3 with kv (they enter (2.39) only as their product)."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in idf.FITTABLE]
    if bad or not names or len(set(names)) != len(names):
        raise ConfigError(
            f"--params {text}: expected distinct names from {', '.join(idf.FITTABLE)}"
        )
    for n in names:
        if getattr(base, n) == 0:
            raise ConfigError(
                f"--params {n}: {rig} has simulation.plant.{n} = 0; a fit scales the rig's "
                "value, so give it a nonzero first guess there"
            )
        if n in ("wn", "zeta") and not base.valve_dynamics:
            raise ConfigError(
                f"--params {n}: {rig} simulates no valve dynamics (valve_dynamics: false): "
                f"{n} does not enter the plant"
            )
    if "h3" in names and "kv" in names:
        raise ConfigError(
            "--params h3,kv: they enter (2.39) only as their product h3 kv; fit one of them"
        )
    return names


def _record(path: Path, rig: Rig, flag: str) -> tuple[idf.Record, float]:
    """A log's record and its control rate; LogError and missing channels named."""
    try:
        log = read_log(path)
    except LogError as exc:
        raise ConfigError(f"{flag}: {exc}") from None
    need = ("current.applied_ma", "measurement.position_m", "measurement.load_pressure_pa")
    missing = [k for k in need if k not in log.cycles]
    if missing:
        raise ConfigError(
            f"{flag} {path}: the log has no {', '.join(missing)}: a fit needs the applied "
            "current, the position and both chamber pressures"
        )
    if len(log.cycles["t"]) < 200:
        raise ConfigError(f"{flag} {path}: {len(log.cycles['t'])} cycles; a fit needs 200 or more")
    gaps = int(np.count_nonzero(np.diff(log.cycles["cycle"]) != 1))
    if gaps:
        raise ConfigError(
            f"{flag} {path}: the log skips cycles in {gaps} places (late realtime cycles leave "
            "no row); a fit simulates every period, so it needs a log without skips"
        )
    scale = rig.config.devices.descriptions()["valve"].current
    assert scale is not None  # a valve's description has one

    def quantise(u: float) -> float:
        return float(scale.to_ma(scale.to_raw(u)))

    rate = float(log.rate_hz)
    return idf.record(log.cycles, 1.0 / rate, quantise), rate


def _block(p: PlantParams) -> dict[str, Any]:
    return {k: getattr(p, k) for k in PLANT_KEYS}


def _fitted_rig(rig: Rig, fit: idf.Fit, source: Path) -> dict[str, Any]:
    """The input rig file's mapping (its `extends` resolved) with the fitted plant as
    simulation.plant (no plant_scale: the values are the plant's own) and the controllers'
    nominal model kept as the input's (`model`)."""
    data = read_rig_yaml(rig.path)
    data.pop("extends", None)
    nominal = rig.model
    if data.get("model") is None and nominal is not None:
        data["model"] = _block(nominal)
    sim = dict(data["simulation"])
    sim["plant"] = _block(fit.params)
    sim["plant_scale"] = {}
    data["simulation"] = sim
    data["name"] = f"{rig.config.name}_fitted"
    data["description"] = (
        f"{rig.config.name} with {', '.join(fit.names)} fitted by `ehs-bench identify` to {source}"
    )
    return data


def _plot(path: Path, fit: idf.Fit, rec: idf.Record, validation: Any) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = [("estimation", rec, fit.simulated)]
    if validation is not None:
        runs.append(("validation", validation[0], validation[2]))
    fig, axes = plt.subplots(2, len(runs), figsize=(6 * len(runs), 6), squeeze=False)
    for col, (title, r, sim) in enumerate(runs):
        for row, (key, label, scale) in enumerate(
            (("x1", "position [mm]", 1e3), ("x3", "PL = PA - PB [MPa]", 1e-6))
        ):
            ax = axes[row][col]
            measured = r.x1 if key == "x1" else r.x3
            ax.plot(r.t, measured * scale, lw=0.6, label="measured")
            ax.plot(r.t, sim[key] * scale, lw=0.9, label="simulated (fitted)")
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
            if row == 0:
                ax.set_title(title)
                ax.legend(fontsize=8)
            else:
                ax.set_xlabel("t [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(args: argparse.Namespace) -> int:
    rig = load_rig(args.rig)
    sim = rig.simulation
    if sim is None:
        raise ConfigError(f"--rig {args.rig}: no `simulation` block: nothing to fit")
    if getattr(sim, "chambers", None) is not None:
        raise ConfigError(
            f"--rig {args.rig}: simulation.chambers: identify fits the load-pressure model "
            "(2.39); give the rig without its `chambers` block"
        )
    base = sim.true_params()
    names = _names(args.params, base, args.rig)
    if args.segment <= 0:
        raise ConfigError(f"--segment: expected a positive length [s], got {args.segment}")
    if args.out.suffix not in (".yaml", ".yml"):
        raise ConfigError(f"--out {args.out}: expected a .yaml file to write")
    if args.out.resolve() == Path(args.rig).resolve():
        raise ConfigError(f"--out {args.out}: is the input rig; write the fitted one elsewhere")
    if args.out.is_dir():
        raise ConfigError(f"--out {args.out}: is a folder; expected a .yaml file to write")
    check_out_dir(args.out.parent, f"--out {args.out}")
    if args.plot is not None:
        figure_path(args.plot, "--plot")
    rec, rate = _record(args.log, rig, "LOG")
    vrec = None if args.validate is None else _record(args.validate, rig, "--validate")[0]
    load = build_load(sim.load)
    substeps = sim.substeps(1.0 / rate)
    seg_n = max(50, round(args.segment * rate))
    if not args.json:
        print(
            f"identify: {', '.join(names)} of {rig.config.name} from {args.log} "
            f"({len(rec.t)} cycles, segments of {seg_n})",
            file=sys.stderr,
        )
    fit = idf.fit(rec, base, names, load, substeps, seg_n)
    validation = None
    if vrec is not None:
        nrmse, simulated = idf.validate(vrec, fit.params, load, substeps, seg_n)
        validation = (vrec, nrmse, simulated)
    data = _fitted_rig(rig, fit, args.log)
    args.out.write_text(yaml.safe_dump(data, sort_keys=False), encoding="utf-8")
    load_rig(args.out)  # what was written loads, or a ConfigError names it
    if args.plot is not None:
        _plot(args.plot, fit, rec, validation)
    weak = idf.unidentified(fit)
    report = {
        "log": str(args.log),
        "rig": str(args.rig),
        "out": str(args.out),
        "params": {
            n: {
                "nominal": fit.nominal[n],
                "fitted": fit.fitted[n],
                "std_rel": fit.std_rel[n],
                "identifiable": n not in weak,
            }
            for n in names
        },
        "correlation": [
            [round(float(v), 4) if np.isfinite(v) else None for v in row] for row in fit.correlation
        ],
        "nrmse": fit.nrmse,
        "validation_nrmse": None if validation is None else validation[1],
        "evaluations": fit.iterations,
    }
    if args.json:
        print(json.dumps(report, allow_nan=False))
        return EXIT_OK
    print(f"{'param':>10} {'nominal':>12} {'fitted':>12} {'change':>8} {'std err':>8}")
    for n in names:
        change = fit.fitted[n] / fit.nominal[n] - 1 if fit.nominal[n] else float("nan")
        print(
            f"{n:>10} {fit.nominal[n]:12.5g} {fit.fitted[n]:12.5g} {change:+8.2%} "
            f"{fit.std_rel[n]:8.2%}" + ("  not identifiable from this log" if n in weak else "")
        )
    if len(names) > 1:
        print(
            "correlations: "
            + "; ".join(
                f"{names[i]}-{names[j]} {fit.correlation[i, j]:+.2f}"
                for i in range(len(names))
                for j in range(i + 1, len(names))
            )
        )
    print(
        f"NRMSE (of the range) on {args.log.name}: position {fit.nrmse['x1']:.3%}, "
        f"PL {fit.nrmse['x3']:.3%}"
    )
    if validation is not None:
        v = validation[1]
        print(
            f"NRMSE on {args.validate.name} (validation): position {v['x1']:.3%}, PL {v['x3']:.3%}"
        )
    print(f"fitted rig: {args.out}" + (f"; plot: {args.plot}" if args.plot else ""))
    return EXIT_OK

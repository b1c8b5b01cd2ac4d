"""A Monte Carlo study's figures: histograms of each metric, and each metric against each
varied parameter, one colour per controller (a tripped run marked x)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ehs_bench.sweep.mcreport import FIGURES, RAN, _value
from ehs_bench.sweep.montecarlo import MonteCarlo, judged_kb
from ehs_bench.sweep.pool import Outcome


def _numeric(values: Sequence[object]) -> bool:
    return all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)


def _bins(values: Sequence[float], n: int = 40) -> tuple[np.ndarray, bool]:
    """Bin edges every controller's histogram shares; logarithmic when the values are
    positive and span more than two decades (a good and a poor controller side by side)."""
    if not values:
        return np.linspace(0.0, 1.0, n + 1), False
    lo, hi = min(values), max(values)
    if lo > 0 and hi / lo > 100:
        return np.geomspace(lo, hi, n + 1), True
    if hi == lo:
        hi = lo + 1.0
    return np.linspace(lo, hi, n + 1), False


def write_figures(study: MonteCarlo, outcomes: Sequence[Outcome]) -> list[Path]:
    """histograms.png and scatter.png in the study's folder; the files written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    kb = judged_kb(study)
    by_ctl = {
        c: [o for o in outcomes if o.point.plan.controller_cls.name == c and o.status in RAN]
        for c in study.controllers
    }
    written: list[Path] = []

    fig, axes = plt.subplots(1, len(FIGURES), figsize=(4.2 * len(FIGURES), 3.4), squeeze=False)
    for ax, (block, key, label, scale, unit) in zip(axes[0], FIGURES, strict=True):
        values = {
            c: [v * scale for o in runs if (v := _value(o, block, key)) is not None]
            for c, runs in by_ctl.items()
        }
        edges, log = _bins([v for vs in values.values() for v in vs])
        for c, vs in values.items():
            if vs:
                ax.hist(vs, bins=edges, histtype="step", lw=1.4, label=c)
        if log:
            ax.set_xscale("log")
        if key == "max_abs_error_m" and kb is not None:
            ax.axvline(kb * scale, color="r", ls=":", lw=1, label=f"kb {kb * 1e3:g} mm")
        ax.set_xlabel(f"{label} [{unit}]")
        ax.set_ylabel("runs")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.suptitle(
        f"{study.name}: {study.n_samples} samples ({study.sampler}, seed {study.study_seed})"
    )
    fig.tight_layout()
    path = study.out_dir / "histograms.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    written.append(path)

    keys = [k for k in study.vary if _numeric([o.point.values[k] for o in outcomes])]
    if keys:
        fig, axes = plt.subplots(
            len(FIGURES),
            len(keys),
            figsize=(3.6 * len(keys), 2.8 * len(FIGURES)),
            squeeze=False,
            sharex="col",
        )
        for row, (block, key, label, scale, unit) in enumerate(FIGURES):
            for col, vk in enumerate(keys):
                ax = axes[row][col]
                for n, (c, runs) in enumerate(by_ctl.items()):
                    for tripped, marker in ((False, "."), (True, "x")):
                        pts = [
                            (o.point.values[vk], v * scale)
                            for o in runs
                            if (o.status == "tripped") == tripped
                            and (v := _value(o, block, key)) is not None
                        ]
                        if pts:
                            xs, ys = zip(*pts, strict=True)
                            ax.scatter(
                                xs,
                                ys,
                                s=9,
                                marker=marker,
                                color=f"C{n}",
                                label=c if not tripped else f"{c} tripped",
                            )
                if key == "max_abs_error_m" and kb is not None:
                    ax.axhline(kb * scale, color="r", ls=":", lw=1)
                if row == len(FIGURES) - 1:
                    ax.set_xlabel(vk)
                if col == 0:
                    ax.set_ylabel(f"{label} [{unit}]")
                ax.grid(alpha=0.3)
        axes[0][0].legend(fontsize=7)
        fig.tight_layout()
        path = study.out_dir / "scatter.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written

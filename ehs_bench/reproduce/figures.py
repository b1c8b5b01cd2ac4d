"""One figure per case: tracking, error (with +-kb where there is one), current, estimates."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ehs_bench.logread import read_log
from ehs_bench.reproduce.cases import Row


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
            truth = {"d_hat": "plant.f_l", "x3_hat": "plant.x3", "x2_hat": "plant.x2"}.get(name)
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

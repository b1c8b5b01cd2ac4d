"""The offline rerun: the logged measurements and references fed, cycle by cycle, through a
controller rebuilt from the log (see the package's docstring)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ehs_bench.controllers import Measurement
from ehs_bench.logread import LogError, RunLog, read_log
from ehs_bench.references import RefSample
from ehs_bench.rerun.compare import Comparison, bits_equal, canonical, compare, label, six_digits
from ehs_bench.rerun.fromlog import REQUESTED, build_controller, resolve_gains


# -- offline rerun -------------------------------------------------------------------------
@dataclass
class RerunResult:
    """A controller run offline over a log's cycles, next to what the log recorded."""

    log_path: Path
    logged_controller: str
    logged_gains: dict[str, Any]  # as resolved in the log
    controller: str  # the rerun's
    gains: dict[str, Any]  # the rerun's, resolved (JSON-able)
    same_config: bool  # the logged controller with the logged gains
    t: np.ndarray  # the logged t of each cycle [s]
    cycle: np.ndarray  # the logged cycle numbers
    logged_ma: np.ndarray  # current.requested_ma from the log (null as NaN)
    rerun_ma: np.ndarray  # the rerun's requested current, as the log would store it
    internals: dict[str, np.ndarray]  # the rerun controller's internals, by name
    comparison: Comparison
    internals_differ: tuple[str, ...] | None = None  # same config only: internals != log
    notes: list[str] = field(default_factory=list)

    @property
    def exact(self) -> bool:
        """Every command equal to the logged one, bit for bit."""
        return self.comparison.exact

    def as_dict(self) -> dict[str, Any]:
        """JSON-able summary (no per-cycle arrays)."""
        return {
            "log": str(self.log_path),
            "logged": {"controller": self.logged_controller, "gains": self.logged_gains},
            "rerun": {"controller": self.controller, "gains": self.gains},
            "same_config": self.same_config,
            "n_cycles": int(self.t.size),
            "exact": self.exact,
            "comparison": self.comparison.as_dict(),
            "internals_differ": (
                list(self.internals_differ) if self.internals_differ is not None else None
            ),
            "notes": list(self.notes),
        }

    def report(self) -> str:
        """A few lines for a terminal."""
        c = self.comparison
        what = label(self.controller, self.gains, self.logged_controller, self.logged_gains)
        lines = [
            f"rerun of {self.log_path}: {what} over {c.n} logged cycles "
            f"(logged: {self.logged_controller})"
        ]
        if c.exact:
            lines.append(f"  commands: all {c.n} equal to the logged request, bit for bit")
        else:
            lines.append(
                f"  commands: {c.n - c.n_equal} of {c.n} differ from the log (first at index "
                f"{c.first_difference}); rms difference {six_digits(c.rms_diff_ma)} mA, max "
                f"{six_digits(c.max_abs_diff_ma)} mA, correlation {six_digits(c.correlation)}"
            )
            lines.append(
                f"  rms command: logged {six_digits(c.rms_a_ma)} mA, "
                f"rerun {six_digits(c.rms_b_ma)} mA"
            )
        if self.internals_differ:
            lines.append(f"  internals that differ: {', '.join(self.internals_differ)}")
        for note in self.notes:
            lines.append(f"  note: {note}")
        return "\n".join(lines)


def _column(log: RunLog, name: str, n: int) -> list[Any]:
    a = log.cycles.get(name)
    if a is None and n == 0:
        return []  # a run that ended before its first cycle logs no signals at all
    if a is None:
        raise LogError(f"{log.path}: no signal {name!r} in /bench/cycle")
    if len(a) != n:
        raise LogError(f"{log.path}: signal {name!r} has {len(a)} values for {n} cycles")
    return a.tolist()  # numpy float64 -> Python float, exactly


def rerun(
    log_path: Path | str | RunLog,
    controller: str | None = None,
    overrides: Mapping[str, Any] | None = None,
) -> RerunResult:
    """Feed the logged measurements and references through a controller, cycle by cycle.

    `controller` names another controller (its default gains, as `run --controller`);
    `overrides` replaces gains (e.g. {"kp": 2000}, from `parse_sets`). ConfigError (naming the
    key) for a bad name or gain; LogError for a log that lacks what a rerun needs.
    """
    log = log_path if isinstance(log_path, RunLog) else read_log(log_path)
    cls, gains, logged_gains, logged_name = resolve_gains(log, controller, overrides)
    ctl, rig = build_controller(log, cls, gains)
    same = cls.name == logged_name and logged_gains is not None and gains == logged_gains
    sensors = list(rig.config.devices.sensors.present())

    n = len(log.cycles.get("t", ()))
    t = _column(log, "t", n)
    cyc = log.cycles["cycle"].astype(np.int64) if n else np.zeros(0, np.int64)
    # Measurement.FIELDS, in its order
    x1, pa, pb, pl, ps, fl, iv = (_column(log, f"measurement.{f}", n) for f in Measurement.FIELDS)
    ref_cols = [_column(log, f"reference.{f}", n) for f in ("x", "v", "a", "j")]
    stale_cols = [(s, _column(log, f"stale.{s}", n)) for s in sensors]
    logged = np.asarray(_column(log, REQUESTED, n), dtype=np.float64)

    names = cls.internal_names
    u_out = np.empty(n)
    internals = np.full((len(names), n), np.nan)
    ctl.reset()  # as the runner does before its first cycle
    step = ctl.step
    for i in range(n):
        stale = tuple(s for s, col in stale_cols if col[i])
        meas = Measurement(x1[i], pa[i], pb[i], pl[i], ps[i], fl[i], iv[i], stale)
        ref = RefSample(*(col[i] for col in ref_cols))
        cmd = step(t[i], meas, ref)
        u_out[i] = float(cmd.current_ma)
        if names:
            internals[:, i] = [float(v) for v in cmd.internals]
    u_out = canonical(u_out)
    internals = canonical(internals)
    cmp = compare(logged, u_out)

    differ: tuple[str, ...] | None = None
    notes: list[str] = []
    if same:
        differ = tuple(
            name
            for j, name in enumerate(names)
            if f"controller.{name}" in log.cycles
            and not bool(np.all(bits_equal(log.cycles[f"controller.{name}"], internals[j])))
        )
    if same and not cmp.exact:
        notes.append(
            "the logged controller and gains did not reproduce the log: the log comes from "
            "another version of the controller, or it reads something the log does not hold"
        )
    if n > 1:
        slots = round((t[-1] - t[0]) / ctl.ctx.dt_s) + 1
        if slots > n:  # realtime: late cycles skip ahead, and t with them
            notes.append(
                f"the logged run skipped {slots - n} control slots (t jumps there); the "
                "controller is stepped at the logged cycles only, as it was in the run"
            )
    return RerunResult(
        log_path=log.path,
        logged_controller=logged_name,
        logged_gains=logged_gains.model_dump(mode="json") if logged_gains is not None else {},
        controller=cls.name,
        gains=gains.model_dump(mode="json"),
        same_config=same,
        t=np.asarray(t, dtype=np.float64),
        cycle=cyc,
        logged_ma=logged,
        rerun_ma=u_out,
        internals={name: internals[j] for j, name in enumerate(names)},
        comparison=cmp,
        internals_differ=differ,
        notes=notes,
    )

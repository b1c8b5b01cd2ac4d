"""Re-running a logged run's controller offline, or its whole closed loop on the simulated rig.

Offline (`rerun`): the logged measurements, stale flags, references and times are fed, cycle by
cycle, through a controller rebuilt from the log's metadata alone (controller name and resolved
gains from `config.experiment`; period, current limit and nominal model from `config.rig`,
validated through the same models and code paths a run uses). The log's floats are Python
reprs, so they come back bit for bit: with the logged controller and gains, every command
equals the logged `current.requested_ma` exactly. With another controller or other gains the
result holds both command series and how they differ. The controller only ever sees what the
runner gave it (the Measurement and the RefSample); the state it keeps from its own output
(e.g. the previous command clamped to the current limit, which the chapter 3 and chapter 5
observers are fed) it rebuilds itself. What the rerun cannot reproduce is the loop: the
logged measurements are the ones the logged commands produced.

Closed loop (`rerun_closed_loop`): a simulated-rig log's rig and experiment, rebuilt from the
log, with the controller or gains replaced, run again through `bench.plan_run` + `execute` in
lockstep (deterministic: the same config and seed give the same cycles), next to the logged
summary.
"""

from __future__ import annotations

from ehs_bench.rerun.closed_loop import ClosedLoopResult, rerun_closed_loop
from ehs_bench.rerun.compare import Comparison, compare
from ehs_bench.rerun.fromlog import controller_from_log, experiment_from_log, rig_from_log
from ehs_bench.rerun.offline import RerunResult, rerun

__all__ = [
    "ClosedLoopResult",
    "Comparison",
    "RerunResult",
    "compare",
    "controller_from_log",
    "experiment_from_log",
    "rerun",
    "rerun_closed_loop",
    "rig_from_log",
]

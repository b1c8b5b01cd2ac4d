"""`ehs-bench sweep`: a grid of gains (and rates, seeds) run in parallel on the simulated rig.

A sweep is the cartesian product of its `--grid KEY=V1,V2,...` axes. Every point is planned and
validated before anything starts (`plan_sweep`: the grid's values against the controller's
Gains, the rates against the rig and the run length, the dissertation's gain conditions), so a
bad point refuses the whole sweep: never a half-run grid. The points then run as ordinary bench
runs (`bench.execute`, one MCAP log each, exactly as `ehs-bench run` writes it) on a pool of
worker processes (`SweepRunner`); each worker's run starts its own log writer process, so the
pool uses the "spawn" start method like the recorder does. The same points run on
dask.distributed instead (`cluster.DaskPool`: a LocalCluster, or a running cluster by address),
through the same worker-side function. Lockstep runs are deterministic for a seed, so a point's
metrics equal those of `ehs-bench run` with the same `--set` flags, wherever it ran.

Sweeps run on a simulated rig only, in lockstep: sweeping gains unattended on hydraulics is
unsafe, and a realtime run is paced by the wall clock, which parallel runs would share.
"""

from ehs_bench.sweep.cluster import DaskPool, dask_engine, scheduler_address
from ehs_bench.sweep.grid import (
    IN_PROCESS_BUSES,
    MAX_POINTS,
    SPECIAL,
    Point,
    Sweep,
    default_jobs,
    default_out_dir,
    parse_grid,
    plan_sweep,
    pool_jobs,
    run_command,
    run_flags,
    shared_bus,
)
from ehs_bench.sweep.pool import Engine, Outcome, SweepRunner, Task, WorkerPool
from ehs_bench.sweep.results import (
    METRICS,
    best,
    report,
    resolve_metric,
    sort_outcomes,
    sweep_status,
    table,
    write_report,
)

__all__ = [
    "IN_PROCESS_BUSES",
    "MAX_POINTS",
    "METRICS",
    "SPECIAL",
    "DaskPool",
    "Engine",
    "Outcome",
    "Point",
    "Sweep",
    "SweepRunner",
    "Task",
    "WorkerPool",
    "best",
    "dask_engine",
    "default_jobs",
    "default_out_dir",
    "parse_grid",
    "plan_sweep",
    "pool_jobs",
    "report",
    "resolve_metric",
    "run_command",
    "run_flags",
    "scheduler_address",
    "shared_bus",
    "sort_outcomes",
    "sweep_status",
    "table",
    "write_report",
]

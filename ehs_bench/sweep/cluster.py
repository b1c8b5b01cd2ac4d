"""Runs the same tasks as `WorkerPool` on dask.distributed: a `LocalCluster` of `workers`
processes on this machine, or a running cluster by its scheduler's address (`--scheduler`, or
the `DASK_SCHEDULER_ADDRESS` convention). The task functions are the pool's (a sweep's
`_run_point`, reproduce's `_run_in_worker`); only how they reach a process differs.

Points are pure functions of their inputs (lockstep, seeded), so a point's result does not
depend on the worker that ran it; a worker that dies has its running task rerun elsewhere by
the scheduler (up to `distributed.scheduler.allowed-failures` times, then the point is an
error), so the study completes. A task that raises is that point's error, never retried.

Each run starts its own log writer process, and a daemonic process cannot have children:
Dask's nanny starts its worker processes daemonic unless `distributed.worker.daemon` is False.
The local cluster sets it; a worker started by hand needs `DASK_DISTRIBUTED__WORKER__DAEMON=False`
in its environment, and a task on a daemonic worker fails with that advice."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

from ehs_bench.core.loading import ConfigError
from ehs_bench.sweep.pool import OnDone, Task

SCHEDULER_ENV = "DASK_SCHEDULER_ADDRESS"  # Dask's own convention for a running cluster
DAEMON_ADVICE = (
    "this Dask worker is a daemonic process, which cannot start a run's log writer: start the "
    "worker with DASK_DISTRIBUTED__WORKER__DAEMON=False in its environment"
)


# -- the worker's side -----------------------------------------------------------------------
# One run at a time in a worker process, whatever its threads: the in-process buses
# (`ehs_loopback`, `virtual`) are one per process, so two runs in one process would meet on it.
_ONE_RUN = threading.Lock()


def _dask_call(fn: Callable[..., Any], args: tuple[Any, ...], stop: str) -> Any:
    """One task, in a Dask worker: fn's result, or None when the study stopped before it
    began. A stop (the Dask Event `stop`, its reason in the Variable of the same name) ends
    the run in progress as `aborted`. A worker with several threads runs its tasks one at a
    time (`_ONE_RUN`): start workers with `--nthreads 1` and one per core instead."""
    from distributed import Event

    if mp.current_process().daemon:
        raise RuntimeError(DAEMON_ADVICE)
    event = Event(stop)
    with _ONE_RUN:
        if event.is_set():
            return None
        return _watched(fn, args, stop, event)


def _watched(fn: Callable[..., Any], args: tuple[Any, ...], stop: str, event: Any) -> Any:
    """fn's run, a thread watching the study's Event to stop it (see `_dask_call`)."""
    from distributed import Variable

    runner: list[Any] = []
    finished = threading.Event()

    def watch() -> None:
        # polled, not `event.wait`: a wait pending on the scheduler when the cluster closes
        # is logged there as an error
        try:
            while not finished.wait(0.5):
                if event.is_set():
                    break
            else:
                return
        except Exception:  # noqa: BLE001 - the cluster closing after the run: no stop to hear
            return
        try:
            reason = str(Variable(stop).get(timeout=2))
        except Exception:  # noqa: BLE001 - the stop matters, not its words
            reason = "operator stop"
        if runner:
            runner[0].request_stop(reason)

    def on_runner(r: Any) -> None:
        runner.append(r)
        if event.is_set():
            r.request_stop("operator stop")

    watcher = threading.Thread(target=watch, name="ehs-bench-dask-stop", daemon=True)
    watcher.start()
    try:
        return fn(*args, on_runner=on_runner)
    finally:
        finished.set()


def _ignore_interrupt() -> None:
    """In a local cluster's worker (its main thread, where signal handlers are set): Ctrl-C
    reaches the whole process group, and should stop the study through its Event (the runs
    end `aborted`, their logs finalised), not kill the worker mid-run."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _interrupt_plugin() -> Any:
    """A worker plugin (rerun on a restarted worker too) that applies `_ignore_interrupt`."""
    from distributed.diagnostics.plugin import WorkerPlugin

    class IgnoreInterrupt(WorkerPlugin):
        def setup(self, worker: Any) -> None:
            _ignore_interrupt()

    return IgnoreInterrupt()


# -- the parent's side -----------------------------------------------------------------------
def scheduler_address(flag: str | None, env: dict[str, str] | None = None) -> str | None:
    """The running cluster to use: `--scheduler`, else $DASK_SCHEDULER_ADDRESS, else None."""
    if flag:
        return flag
    return (os.environ if env is None else env).get(SCHEDULER_ENV) or None


@dataclass
class DaskPool:
    """Runs tasks on dask.distributed, like `WorkerPool.run`: a `LocalCluster` of `workers`
    single-threaded processes bound to 127.0.0.1, or the cluster at `scheduler`.
    `request_stop` (e.g. from a signal handler) ends the running tasks as `aborted`, and the
    ones not begun return at once as not run. `on_start` hears one line: where the cluster is
    (its dashboard, for a local one)."""

    workers: int | None = None
    scheduler: str | None = None
    on_start: Callable[[str], None] | None = None
    stop_reason: str = ""
    wall_s: float = 0.0
    stop_grace_s: float = 30.0  # after a stop, how long the running points have to end
    n_workers: int = field(default=0, init=False)  # workers the cluster had when the run began
    cluster: str = field(default="", init=False)  # where it ran, as `on_start` heard it

    def __post_init__(self) -> None:
        if (self.workers is None) == (self.scheduler is None):
            raise ValueError("DaskPool: exactly one of workers, scheduler")

    def request_stop(self, reason: str) -> None:
        """Safe in a signal handler: it only sets a string the run loop polls."""
        self.stop_reason = self.stop_reason or reason

    def run(self, tasks: Sequence[Task], on_done: OnDone) -> list[int]:
        """Every task run (on_done called for each as it finishes, in completion order); the
        indices of the tasks never launched (all are submitted at once, and after a stop each
        returns None before it begins: none, unless the cluster has not answered within
        `stop_grace_s` of the stop, e.g. it has no worker left). A local cluster is closed
        when this returns."""
        import dask
        from distributed import Client, LocalCluster

        t0 = time.perf_counter()
        cluster: Any = None
        try:
            if self.scheduler is not None:
                try:
                    client = Client(self.scheduler, timeout=10)
                except OSError as exc:
                    raise ConfigError(
                        f"--scheduler {self.scheduler}: no Dask scheduler answers: {exc}"
                    ) from None
                where = f"Dask scheduler {self.scheduler}"
            else:
                self.workers = max(1, min(self.workers or 1, len(tasks)))
                with dask.config.set({"distributed.worker.daemon": False}):
                    cluster = LocalCluster(
                        n_workers=self.workers,
                        threads_per_worker=1,  # runs are CPU-bound: one per process
                        processes=True,
                        host="127.0.0.1",
                        dashboard_address="127.0.0.1:0",
                        scheduler_port=0,
                    )
                client = Client(cluster)
                client.register_plugin(_interrupt_plugin(), name="ehs-bench-ignore-sigint")
                where = f"Dask LocalCluster {cluster.scheduler_address}"
            with client:
                self.n_workers = len(client.nthreads())
                link = client.dashboard_link if cluster is not None else None
                self.cluster = (
                    f"{where}, {self.n_workers} worker{'s' if self.n_workers != 1 else ''}"
                    + (f", dashboard {link}" if link else "")
                )
                if self.on_start is not None:
                    self.on_start(self.cluster)
                not_run = self._submit_all(client, tasks, on_done)
        finally:
            if cluster is not None:
                cluster.close()
            self.wall_s = time.perf_counter() - t0
        return not_run

    def _submit_all(self, client: Any, tasks: Sequence[Task], on_done: OnDone) -> list[int]:
        """Every task submitted, then each result handed to on_done as it finishes; a stop
        sets the study's Event (its reason in the Variable of the same name). The tasks
        still pending `stop_grace_s` after a stop are cancelled: their indices, in order."""
        from distributed import Event, Variable

        tag = uuid.uuid4().hex[:12]
        stop = f"ehs-bench-stop-{tag}"
        event = Event(stop, client=client)
        reason = Variable(stop, client=client)
        running = {
            client.submit(_dask_call, fn, args, stop, key=f"ehs-bench-{tag}-{i:06d}"): i
            for i, (fn, args) in enumerate(tasks)
        }
        signalled = 0.0  # when the stop was passed on
        try:
            while running:
                if self.stop_reason and not signalled:
                    reason.set(self.stop_reason)
                    event.set()
                    signalled = time.monotonic()
                if signalled and time.monotonic() - signalled > self.stop_grace_s:
                    client.cancel(list(running))
                    return sorted(running.values())
                for f in [f for f in running if f.done()]:
                    i = running.pop(f)
                    try:
                        result = f.result()
                    except Exception as exc:  # noqa: BLE001 - one task's failure is its own
                        on_done(i, None, f"{type(exc).__name__}: {exc}")
                    else:
                        on_done(i, result, "")
                    f.release()
                if running:
                    time.sleep(0.05)
            return []
        finally:
            if running:  # an exception in this loop: the running tasks end, none begins
                event.set()
                client.cancel(list(running))
            reason.delete()


def dask_engine(
    *,
    jobs: int | None,
    workers: int | None,
    scheduler: str | None,
    shared_bus: str | None = None,
    on_start: Callable[[str], None] | None = None,
    env: dict[str, str] | None = None,
    default_workers: int | None = None,
) -> DaskPool | None:
    """The Dask engine the flags ask for, or None for the process pool (`--jobs`; the default
    when none of --jobs, --workers, --scheduler nor $DASK_SCHEDULER_ADDRESS is given, unless
    `default_workers` makes the default a LocalCluster of that many workers).

    `--workers N`: a LocalCluster of N processes (never more than the runs); `--scheduler`
    (or the environment's address, when no flag chooses): a running cluster. Parallel runs on a
    bus other processes share (`grid.shared_bus`) are refused, as `pool_jobs` refuses them."""
    if workers is not None and scheduler is not None:
        raise ConfigError("--workers, --scheduler: a local cluster or a running one, not both")
    for flag, value in (("--workers", workers), ("--scheduler", scheduler)):
        if value is not None and jobs is not None:
            raise ConfigError(
                f"--jobs, {flag}: --jobs sizes the process pool, {flag} chooses Dask; give one"
            )
    if workers is not None and workers < 1:
        raise ConfigError(f"--workers: expected a positive number of processes, got {workers}")
    if jobs is None and workers is None:
        scheduler = scheduler_address(scheduler, env)
    if jobs is None and scheduler is None and workers is None and shared_bus is None:
        workers = default_workers  # the command's default engine: a local cluster
    if workers is None and scheduler is None:
        return None
    if shared_bus is not None and (scheduler is not None or (workers or 1) > 1):
        raise ConfigError(
            f"--workers/--scheduler: parallel runs would share the bus {shared_bus}; "
            "use --jobs 1, or an in-process bus (ehs_loopback, virtual)"
        )
    if scheduler is not None:
        return DaskPool(scheduler=scheduler, on_start=on_start)
    return DaskPool(workers=workers, on_start=on_start)

"""`ehs-bench`: run experiments, list controllers."""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import sys
import tempfile
import textwrap
import traceback
from pathlib import Path
from typing import Any

EXIT_OK, EXIT_INTERNAL, EXIT_CONFIG, EXIT_TRIPPED = 0, 1, 2, 3
MAX_ERROR_CHARS = 1000  # an error line is cut here


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # usage errors exit 2 with one line, like config
        self.exit(EXIT_CONFIG, f"{self.prog}: error: {message}\n")


class _Version(argparse.Action):
    """--version: the version and, from a checkout, the git revision (git asked only then)."""

    def __init__(self, option_strings: list[str], dest: str, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, *_: Any) -> None:
        from ehs_bench.version import version_text

        print(version_text())
        parser.exit(EXIT_OK)


def _tuning_args(p: argparse.ArgumentParser) -> None:
    """--set and --rate, shared by `run` and `check`."""
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a controller gain for this run (repeatable), e.g. --set kp=2000",
    )
    p.add_argument("--rate", type=float, metavar="HZ", help="control rate [Hz] (overrides rate_hz)")


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="ehs-bench", description=__doc__)
    p.add_argument("--version", action=_Version, help="print the version (and git revision)")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    r = sub.add_parser("run", help="run an experiment on the rig (default: the simulated rig)")
    r.add_argument("experiment", type=Path, help="experiment YAML")
    r.add_argument("--rig", type=Path, help="rig YAML (overrides the experiment's `rig`)")
    r.add_argument("--controller", help="controller name (its default gains)")
    _tuning_args(r)
    r.add_argument("--duration", type=float, metavar="S", help="run length [s]")
    r.add_argument("--seed", type=int, metavar="N", help="sensor-noise seed")
    r.add_argument("--mode", choices=["auto", "lockstep", "realtime"], help="pacing")
    r.add_argument("--out", type=Path, metavar="DIR", help="log folder (default: logs/)")
    r.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    r.add_argument(
        "--inject",
        action="append",
        default=[],
        metavar="KIND@T_S[:key=value,...]",
        help="inject a fault into the simulated rig (repeatable), e.g. lvdt_dropout@2.0",
    )
    r.add_argument(
        "--stop-file",
        type=Path,
        metavar="PATH",
        help="an operator stop: the run ramps down and ends when this file appears",
    )
    r.add_argument(
        "--force-gains",
        action="store_true",
        help="run although a necessary gain condition fails (logged as a warning)",
    )
    k = sub.add_parser("check", help="evaluate the dissertation's gain conditions for a run")
    k.add_argument("experiment", type=Path, help="experiment YAML")
    k.add_argument("--rig", type=Path, help="rig YAML (overrides the experiment's `rig`)")
    k.add_argument("--controller", help="controller name (its default gains)")
    _tuning_args(k)
    k.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    sw = sub.add_parser(
        "sweep", help="run a grid of gains (rates, seeds) on the simulated rig, in parallel"
    )
    sw.add_argument("experiment", type=Path, help="experiment YAML")
    sw.add_argument(
        "--grid",
        action="append",
        required=True,
        metavar="KEY=V1,V2,...",
        help="a gain (or rate_hz, seed) and its values (repeatable: the sweep is the product), "
        "e.g. --grid kp=1500,3000",
    )
    sw.add_argument("--rig", type=Path, help="rig YAML (overrides the experiment's `rig`)")
    sw.add_argument("--controller", help="controller name (its default gains)")
    _tuning_args(sw)
    sw.add_argument("--duration", type=float, metavar="S", help="run length [s]")
    sw.add_argument("--seed", type=int, metavar="N", help="sensor-noise seed")
    sw.add_argument("--jobs", type=int, metavar="N", help="worker processes (default: one per CPU)")
    sw.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="the sweep's folder: logs and sweep.json (default: logs/sweep/<name>-<time>/)",
    )
    sw.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    sw.add_argument(
        "--sort",
        default="rms_error_m",
        metavar="METRIC",
        help="order the table by this metric, smallest first (default rms_error_m, of the "
        "true position; metrics.KEY: the measured one)",
    )
    sw.add_argument(
        "--force-gains",
        action="store_true",
        help="run the points whose necessary gain conditions fail (marked in the table)",
    )
    rp = sub.add_parser("reproduce", help="run the dissertation's cases and check its claims")
    rp.add_argument("chapter", choices=["ch3", "ch4", "ch5", "all"])
    rp.add_argument(
        "--rate",
        default="1000",
        metavar="HZ[,HZ...]",
        help="control rate(s) in Hz, e.g. 1000,2000,5000 (default 1000)",
    )
    rp.add_argument(
        "--out",
        type=Path,
        default=Path("logs/reproduce"),
        metavar="DIR",
        help="logs and figures (default logs/reproduce)",
    )
    rp.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    rp.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    sub.add_parser("controllers", help="list the controllers a run can name")
    rl = sub.add_parser("replay", help="recompute a run's summary and figures from its log")
    rl.add_argument("log", type=Path, help="the run's MCAP log")
    rl.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    rl.add_argument("--plot", type=Path, metavar="OUT.png", help="write one figure of the run")
    rl.add_argument("--report", type=Path, metavar="DIR", help="write one PNG per figure")
    rl.add_argument(
        "--salvage",
        action="store_true",
        help="read what precedes the damage in a truncated or corrupted log",
    )
    rl.add_argument(
        "--rerun",
        action="store_true",
        help="feed the logged measurements through a controller offline and compare commands",
    )
    rl.add_argument("--controller", help="with --rerun: another controller (its default gains)")
    rl.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="with --rerun: override a gain (repeatable), e.g. --set kp=2000",
    )
    rl.add_argument(
        "--closed-loop",
        action="store_true",
        help="with --rerun, on a simulated-rig log: re-run the closed loop on the logged rig",
    )
    rl.add_argument(
        "--to-bus",
        metavar="INTERFACE:CHANNEL",
        help="play the recorded frames onto a python-can bus with their original spacing",
    )
    rl.add_argument(
        "--speed", type=float, default=1.0, metavar="X", help="with --to-bus: playback speed"
    )
    ex = sub.add_parser("export", help="write a log's CAN frames for other CAN tools")
    ex.add_argument("log", type=Path, help="the run's MCAP log")
    ex.add_argument("--format", required=True, choices=["asc", "blf", "csv"], help="file format")
    ex.add_argument("out", type=Path, help="the file to write")
    ex.add_argument(
        "--force",
        action="store_true",
        help="replace OUT even if it is not a file of this format",
    )
    cp = sub.add_parser("compare", help="several runs' metrics side by side, errors overlaid")
    cp.add_argument("logs", type=Path, nargs="+", metavar="LOG", help="two or more MCAP logs")
    cp.add_argument("--json", action="store_true", help="print one JSON object on stdout")
    cp.add_argument("--plot", type=Path, metavar="OUT.png", help="write the runs' errors overlaid")
    s = sub.add_parser(
        "sim-serve", help="serve a simulated rig to benches in other processes (python-can-remote)"
    )
    s.add_argument("rig", type=Path, help="simulated rig YAML")
    s.add_argument("--host", default="127.0.0.1", help="address to listen on (default loopback)")
    s.add_argument("--port", type=int, default=54701, help="TCP port (default 54701)")
    s.add_argument(
        "--rate",
        type=float,
        default=1000.0,
        metavar="HZ",
        help="the benches' control rate: the plant advances in periods of 1/HZ",
    )
    s.add_argument("--seed", type=int, default=0, metavar="N", help="sensor-noise seed")
    s.add_argument(
        "--reset-after",
        type=float,
        default=0.5,
        metavar="S",
        help="a SYNC after S seconds of silence starts a new run from rest",
    )
    return p


def _warn(messages: Any) -> None:
    """Each warning as one line on stderr (stdout stays the result's, e.g. the JSON)."""
    for message in dict.fromkeys(messages):  # once each, in order
        print(f"ehs-bench: warning: {' '.join(str(message).split())}", file=sys.stderr)


def _fail(code: int, message: str) -> int:
    one_line = " ".join(str(message).split())  # the contract: one line on stderr
    if len(one_line) > MAX_ERROR_CHARS:  # a value quoted whole would flood the terminal
        one_line = one_line[: MAX_ERROR_CHARS - 3] + "..."
    print(f"ehs-bench: error: {one_line}", file=sys.stderr)
    return code


def _check_out_dir(out: Path, where: str) -> None:
    """Try making the output folder and a file in it, before anything starts (and leave
    nothing behind): a folder that cannot be made or written (under /proc, a read-only mount,
    no permission; root passes every os.access check) is one line naming the flag and path."""

    from ehs_bench.core.loading import ConfigError

    existing = out
    while not existing.exists() and existing.parent != existing:
        existing = existing.parent
    what = f"{where}: {out}" if existing == out else f"{where}: {out}: {existing}"
    if not existing.is_dir():
        raise ConfigError(f"{what} is not a folder")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise ConfigError(f"{what} is not writable")
    made: list[Path] = []  # the folders this check makes, removed again: nothing is left
    try:
        for folder in reversed([out, *out.parents][: len(out.relative_to(existing).parts)]):
            try:
                folder.mkdir()
            except OSError as exc:
                raise ConfigError(
                    f"{where}: {out}: cannot make the folder: {exc.strerror or exc}"
                    + (f" (in {existing})" if existing != out else "")
                ) from None
            made.append(folder)
        try:
            with tempfile.TemporaryFile(dir=out):
                pass
        except OSError as exc:
            raise ConfigError(
                f"{where}: {out}: cannot write in it: {exc.strerror or exc}"
            ) from None
    finally:
        for folder in reversed(made):
            folder.rmdir()


def cmd_controllers(_: argparse.Namespace) -> int:
    from ehs_bench.controllers import REGISTRY

    for name, cls in sorted(REGISTRY.items()):
        gains = ", ".join(
            f"{k}={f.get_default(call_default_factory=True)}"
            for k, f in cls.Gains.model_fields.items()
        )
        print(f"{name:18s} {cls.summary}")
        print(f"{'':18s}   {cls.equations}; needs: {', '.join(cls.needs)}")
        print(f"{'':18s}   gains: {gains}")
    return EXIT_OK


def _load_inputs(args: argparse.Namespace) -> tuple[Any, Any]:
    """The experiment (with --mode and --rate applied) and the rig, loaded and validated
    (shared by `run`, `check` and `sweep`)."""
    from ehs_bench.config import load_experiment, load_rig
    from ehs_bench.core.loading import ConfigError

    mode = getattr(args, "mode", None)
    exp, rig_path = load_experiment(args.experiment)
    if mode:
        exp = exp.model_copy(update={"mode": mode})
    if args.rate is not None:
        if not (args.rate > 0 and math.isfinite(args.rate)):
            raise ConfigError(f"--rate: expected a positive rate in Hz, got {args.rate:g}")
        exp = exp.model_copy(update={"rate_hz": args.rate})
    rig_file = args.rig or rig_path
    where = "--rig" if args.rig else f"{args.experiment}: rig"  # where the path came from
    if not rig_file.exists():
        raise ConfigError(f"{where}: {rig_file}: file not found")
    if not rig_file.is_file():
        raise ConfigError(f"{where}: {rig_file}: is not a file")
    return exp, load_rig(rig_file)


def _load_plan(args: argparse.Namespace) -> Any:
    """Experiment + rig + controller, validated (shared by `run` and `check`)."""
    from ehs_bench.bench import plan_run
    from ehs_bench.core.values import read_assignments as parse_sets

    overrides = parse_sets(args.set)
    exp, rig = _load_inputs(args)
    plan = plan_run(
        exp,
        args.experiment,
        rig,
        controller=args.controller,
        out_dir=getattr(args, "out", None),
        mode_flag=bool(getattr(args, "mode", None)),
        rate_flag=args.rate is not None,
        force_gains=getattr(args, "force_gains", True),  # `check` reports, it does not refuse
        inject=tuple(getattr(args, "inject", ())),
        gain_overrides=overrides,
    )
    return plan


def _run_length(args: argparse.Namespace, plan: Any) -> float:
    """The run's length in s (--duration or the file's), checked with the rate and the faults
    (`bench.check_length`; shared by `run` and `check`)."""
    from ehs_bench.bench import check_length
    from ehs_bench.core.loading import ConfigError

    exp = plan.experiment
    flag = getattr(args, "duration", None)
    duration = exp.duration_s if flag is None else flag
    if not (duration > 0 and math.isfinite(duration)):
        raise ConfigError(f"--duration: expected a positive number of seconds, got {duration}")
    where = [f for f, v in (("--duration", flag), ("--rate", args.rate)) if v]
    if flag is None:  # the length comes from the file
        where.append(f"{args.experiment}: duration_s")
    check_length(duration, exp.rate_hz, " with ".join(where), plan.faults, plan.fault_labels)
    return duration


def _plan(args: argparse.Namespace) -> tuple[Any, float, int]:
    from ehs_bench.core.loading import ConfigError

    plan = _load_plan(args)
    exp = plan.experiment
    duration = _run_length(args, plan)
    seed = exp.seed if args.seed is None else args.seed
    if seed < 0:
        raise ConfigError(f"--seed: expected a non-negative integer, got {seed}")
    _check_out_dir(plan.out_dir, "--out" if args.out else f"{args.experiment}: log.dir")
    return plan, duration, seed


def _num(value: float | None, scale: float = 1.0, fmt: str = ".4f") -> str:
    return "n/a" if value is None else format(value * scale, fmt)


def _human(s: dict[str, Any]) -> str:
    from ehs_bench.loop import silent_text
    from ehs_bench.safety import trip_text

    m, tm = s["metrics"], s["timing"]
    head = (
        f"{s['status']}: {s['controller']} on {s['rig']} ({s['mode']}, {s['rate_hz']:g} Hz), "
        f"{s['n_cycles']} cycles, {s['duration_s']:g} s in {s['wall_s']:.2f} s wall"
    )
    if not s["n_cycles"]:  # stopped before the first control cycle: nothing to measure
        lines = [head]
        why = s.get("stop_reason") or "no control cycle ran"
        lines.append(f"  not started: {why}")
        if why.startswith("pre-flight"):
            lines.append("  the valve was never armed (it stayed DISABLED at 0 mA); no metrics")
        else:
            lines.append("  stopped before the first control cycle: valve DISABLED at 0 mA")
        lines.append(f"  log: {s['log']}")
        return "\n".join(lines)
    lines = [
        head,
        f"  error (measured - reference): rms {_num(m['rms_error_m'], 1e3)} mm, "
        f"max {_num(m['max_abs_error_m'], 1e3)} mm, mean {_num(m['mean_abs_error_m'], 1e3)} mm",
    ]
    if "metrics_true" in s:
        mt = s["metrics_true"]
        lines.append(
            f"  error (true position):        rms {_num(mt['rms_error_m'], 1e3)} mm, "
            f"max {_num(mt['max_abs_error_m'], 1e3)} mm"
        )
    lines.append(
        f"  current: max |u| {_num(m['max_abs_current_ma'], fmt='.3f')} mA, saturated "
        f"{_num(m['saturated_fraction'], 100, '.2f')} % of cycles"
    )
    c = tm["compute_us"]
    lines.append(
        f"  timing: compute p50 {_num(c['p50'], fmt='.1f')} us, p99 {_num(c['p99'], fmt='.1f')} "
        f"us, max {_num(c['max'], fmt='.1f')} us, overruns {tm['overruns']}, skipped "
        f"{tm.get('skipped_cycles', 0)}"
    )
    if "lateness_us" in tm:  # realtime: how close the run came to its deadline
        lt = tm["lateness_us"]
        lines.append(
            f"  deadline: lateness p50 {_num(lt['p50'], fmt='.1f')} us, p99 "
            f"{_num(lt['p99'], fmt='.1f')} us, max {_num(lt['max'], fmt='.1f')} us, longest "
            f"stall {_num(tm['longest_stall_us'], 1e-3, '.2f')} ms (period "
            f"{1e3 / s['rate_hz']:g} ms)"
        )
    if s.get("realtime"):
        lines.append("  realtime: " + "; ".join(f"{k} {v}" for k, v in s["realtime"].items()))
    for trip in s["trips"]:
        lines.append(f"  {trip_text(trip)}")
    if s.get("silent_at_end"):
        lines.append(f"  quiet at the end: {silent_text(s['silent_at_end'])}")
    if s.get("stop_reason"):
        lines.append(f"  stopped: {s['stop_reason']}")
    lines.append(f"  log: {s['log']}")
    return "\n".join(lines)


def cmd_run(args: argparse.Namespace) -> int:
    from ehs_bench.bench import execute, summary

    plan, duration, seed = _plan(args)
    _warn(plan.warnings)
    stop: list[str] = []  # a stop asked for before the runner exists still counts

    def on_signal(signum: int, _frame: Any) -> None:
        stop.append(f"operator stop ({signal.Signals(signum).name})")
        if runner is not None:
            runner.request_stop(stop[0])

    runner = None

    def on_runner(r: Any) -> None:
        nonlocal runner
        runner = r
        if stop:
            r.request_stop(stop[0])

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    progress = None
    if not args.json and sys.stderr.isatty():  # a bar only if the run is expected to be long
        from ehs_bench.progress import ProgressBar

        progress = ProgressBar(
            f"{plan.name} ({plan.mode})",
            plan.mode == "realtime",
            duration,
            round(duration * plan.experiment.rate_hz),
        )
    try:
        result, path = execute(
            plan,
            seed=seed,
            duration_s=duration,
            progress=progress,
            on_runner=on_runner,
            stop_file=args.stop_file,
        )
    finally:
        if progress is not None:
            progress.stop()
        for s, h in old.items():
            signal.signal(s, h)
    s = summary(plan, result, path)
    if args.json:
        print(json.dumps(s, allow_nan=False))
    else:
        print(_human(s))
    if s.get("log_error"):  # the run was stopped for it, or its end could not be logged
        return _fail(EXIT_TRIPPED, f"{s['log_error']} (what was written is kept readable)")
    return EXIT_OK if s["status"] == "completed" else EXIT_TRIPPED


def cmd_check(args: argparse.Namespace) -> int:
    plan = _load_plan(args)
    _run_length(args, plan)  # what `run` would refuse, `check` refuses too
    _warn(plan.warnings)
    checks = plan.checks()
    ok = all(c.holds or not c.necessary for c in checks)
    if args.json:
        print(
            json.dumps(
                {
                    "controller": plan.controller_cls.name,
                    "rig": plan.rig.config.name,
                    "ok": ok,
                    "warnings": list(plan.warnings),
                    "checks": [
                        {
                            "name": c.name,
                            "holds": c.holds,
                            "necessary": c.necessary,
                            "detail": c.detail,
                        }
                        for c in checks
                    ],
                }
            )
        )
    else:
        print(f"{plan.controller_cls.name} on {plan.rig.config.name} ({args.experiment}):")
        if not checks:
            print("  no gain conditions stated for this controller")
        for c in checks:
            mark = "holds" if c.holds else "FAILS" if c.necessary else "fails (informational)"
            print(f"  {mark:21s} {c.name}: {c.detail}")
    return EXIT_OK if ok else EXIT_CONFIG


def cmd_sweep(args: argparse.Namespace) -> int:
    """`sweep`: every point validated first, then run in parallel; a table or one JSON."""
    from ehs_bench import sweep as sw
    from ehs_bench.core.values import read_assignments as parse_sets
    from ehs_bench.core.values import value_text

    sets = parse_sets(args.set)
    grid = sw.parse_grid(args.grid)
    sw.resolve_metric(args.sort)
    exp, rig = _load_inputs(args)
    if args.out is not None:
        out, where = args.out, "--out"
    else:
        out, where = sw.default_out_dir(exp, args.experiment), f"{args.experiment}: log.dir"
    _check_out_dir(out, where)
    base = [str(args.experiment)]  # the `run` flags every point shares
    if args.rig:
        base += ["--rig", str(args.rig)]
    if args.controller:
        base += ["--controller", args.controller]
    base += [a for text in args.set for a in ("--set", text)]
    for flag, value in (("--rate", args.rate), ("--duration", args.duration)):
        if value is not None:
            base += [flag, value_text(value)]
    if args.seed is not None:
        base += ["--seed", str(args.seed)]
    sweep = sw.plan_sweep(
        exp,
        args.experiment,
        rig,
        grid,
        controller=args.controller,
        sets=sets,
        rate_flag=args.rate is not None,
        duration_s=args.duration,
        seed=args.seed,
        out_dir=out,
        force_gains=args.force_gains,
        base_args=base,
    )
    jobs = sw.default_jobs(sweep, args.jobs, rig)
    n = len(sweep.points)
    _warn(w for p in sweep.points for w in p.plan.warnings)

    def on_done(o: Any, done: int, total: int) -> None:
        if args.json:
            return
        s = o.summary or {}
        rms = (s.get("metrics_true") or s.get("metrics") or {}).get("rms_error_m")
        what = o.status + (f", rms |e| {rms * 1e3:.4f} mm" if rms is not None else "")
        what += f": {o.error}" if o.error else ""
        print(f"  [{done}/{total}] #{o.point.index} {o.point.label()}: {what}", file=sys.stderr)

    if not args.json:
        print(
            f"sweep: {n} point{'s' if n > 1 else ''} of {sweep.controller} on {sweep.rig}, "
            f"{jobs} worker process{'es' if jobs > 1 else ''}; logs in {out}",
            file=sys.stderr,
        )
    runner = sw.SweepRunner(sweep, jobs, on_done=on_done)

    def on_signal(signum: int, _frame: Any) -> None:
        runner.request_stop(f"operator stop ({signal.Signals(signum).name})")

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        outcomes = runner.run()
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    report = sw.report(
        sweep,
        outcomes,
        sort=args.sort,
        jobs=jobs,
        wall_s=runner.wall_s,
        stop_reason=runner.stop_reason,
    )
    sw.write_report(sweep, report)
    if args.json:
        print(json.dumps(report, allow_nan=False))
    else:
        dims = " x ".join(sweep.grid)
        each = sweep.points[0].duration_s
        print(
            f"sweep {sweep.name}: {sweep.controller} on {sweep.rig}, {n} point"
            f"{'s' if n > 1 else ''} ({dims}), "
            f"{each:g} s each; sorted by {report['sort']}, best first"
        )
        print(sw.table(sweep, outcomes, args.sort))
        if report["best"] is not None:
            b = report["best"]
            label = next(o.point.label() for o in outcomes if o.point.index == b["index"])
            print(f"best: #{b['index']} {label}: {b['command']}")
        else:
            print("best: none (no point completed)")
        ran = sum(o.status != "not run" for o in outcomes)
        if runner.stop_reason:
            print(f"interrupted ({runner.stop_reason}): {ran} of {n} points ran")
        print(
            f"logs and sweep.json in {out} ({ran} runs in {runner.wall_s:.1f} s on {jobs} "
            f"process{'es' if jobs > 1 else ''})"
        )
    errors = [o for o in outcomes if o.status == "error"]
    if report["status"] == "completed":
        return EXIT_OK
    if errors and not runner.stop_reason:
        return _fail(
            EXIT_INTERNAL,
            f"{len(errors)} of {n} points failed: #{errors[0].point.index}: {errors[0].error}",
        )
    return EXIT_TRIPPED


def _check_reproduce_rates(rates: list[float], chapters: tuple[str, ...]) -> None:
    """Refuse, before any case runs, a rate too slow for a case's reference (the rule that
    `plan_run` applies to each run: `references.rate_problem`)."""
    from ehs_bench.config import load_experiment
    from ehs_bench.core.loading import ConfigError
    from ehs_bench.references import rate_problem
    from ehs_bench.reproduce import CASES, CASES_DIR

    for ch in chapters:
        for case in CASES[ch]:
            exp, _ = load_experiment(CASES_DIR / case.file)
            for rate in rates:
                problem = rate_problem(exp.reference, rate)
                if problem is not None and problem[0] == "refuse":
                    raise ConfigError(f"--rate: {problem[1]} ({case.id}, {case.file})")


def cmd_reproduce(args: argparse.Namespace) -> int:
    from ehs_bench.core.loading import ConfigError
    from ehs_bench.reproduce import (
        CHAPTER_NOTES,
        CHAPTERS,
        claims_text,
        estimates_text,
        figures,
        reproduce,
        table,
    )

    try:
        rates = [float(r) for r in args.rate.split(",")]
    except ValueError:
        raise ConfigError(
            f"--rate: expected Hz values separated by commas, got {args.rate!r}"
        ) from None
    if not all(r > 0 and math.isfinite(r) for r in rates):
        raise ConfigError(f"--rate: rates must be positive, got {args.rate!r}")
    _check_out_dir(args.out, "--out")
    chapters = CHAPTERS if args.chapter == "all" else (args.chapter,)
    _check_reproduce_rates(rates, chapters)
    report: dict[str, Any] = {"rates_hz": rates, "results": []}
    verdicts: dict[tuple[str, str], dict[float, bool | None]] = {}
    for rate in rates:
        for ch in chapters:
            out = args.out / f"{rate:g}Hz"
            out.mkdir(parents=True, exist_ok=True)
            note = None if args.json else (lambda msg: print(f"  running {msg}", file=sys.stderr))
            rows, claims = reproduce(ch, rate, out, progress=note)
            pngs = [] if args.no_figures else figures(rows, out / ch)
            for c in claims:
                verdicts.setdefault((c.case, c.text), {})[rate] = c.holds
            report["results"].append(
                {
                    "chapter": ch,
                    "rate_hz": rate,
                    "rows": [r.as_dict() for r in rows],
                    "claims": [c.as_dict() for c in claims],
                    "notes": CHAPTER_NOTES.get(ch, ""),
                    "figures": [str(p) for p in pngs],
                }
            )
            if not args.json:
                print(f"\n{ch} at {rate:g} Hz (true position; logs and figures in {out / ch})")
                print(table(rows))
                if estimates_text(rows):
                    print("observers (against the plant's truth):")
                    print(estimates_text(rows))
                for r in rows:
                    for f in r.failed_checks:
                        print(f"  note: {r.case} {r.controller}: gain condition fails: {f}")
                print("claims:")
                print(claims_text(claims))
                if ch in CHAPTER_NOTES:
                    print(
                        textwrap.fill(
                            CHAPTER_NOTES[ch], 94, initial_indent="note: ", subsequent_indent="  "
                        )
                    )
    mark = {True: "holds", False: "no", None: "?"}
    report["claims_by_rate"] = [
        {"case": case, "claim": text, "holds": {f"{r:g}": v for r, v in by_rate.items()}}
        for (case, text), by_rate in verdicts.items()
    ]
    if args.json:
        print(json.dumps(report, allow_nan=False))
    elif len(rates) > 1:
        print("\nclaims by control rate:")
        print("  " + " ".join(f"{r:>7g}" for r in rates) + "  Hz")
        for (case, text), by_rate in verdicts.items():
            print(
                "  " + " ".join(f"{mark[by_rate.get(r)]:>7s}" for r in rates) + f"  {case}: {text}"
            )
    return EXIT_OK


def cmd_sim_serve(args: argparse.Namespace) -> int:
    import threading

    from ehs_bench.config import load_rig
    from ehs_bench.core.loading import ConfigError

    rig = load_rig(args.rig)
    if not rig.simulated:
        raise ConfigError(f"{args.rig}: simulation: a rig to serve needs a `simulation` block")
    if not 0 < args.port < 65536:
        raise ConfigError(f"--port: expected 1..65535, got {args.port}")
    if not (args.rate > 0 and math.isfinite(args.rate)):
        raise ConfigError(f"--rate: expected a positive rate in Hz, got {args.rate}")
    if not (args.reset_after > 0 and math.isfinite(args.reset_after)):
        raise ConfigError(f"--reset-after: expected a positive time in s, got {args.reset_after}")
    from ehs_bench import rt
    from sim_target.serve import serve

    # the served rig's `realtime` block, before the serving threads start (they inherit it):
    # over loopback the server is as much a part of the loop as the bench
    granted = rt.apply(rig.config.realtime)
    print(rt.describe(granted), flush=True)
    stop, ready = threading.Event(), threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    threading.Thread(
        target=lambda: (
            ready.wait()
            and print(
                f"serving {rig.config.name} on ws://{args.host}:{args.port}/ "
                f"(rate {args.rate:g} Hz); stop with Ctrl-C",
                flush=True,
            )
        ),
        daemon=True,
    ).start()
    try:
        serve(
            rig.config.devices,
            rig.simulation,
            host=args.host,
            port=args.port,
            rate_hz=args.rate,
            seed=args.seed,
            reset_after_s=args.reset_after,
            stop=stop,
            ready=ready,
        )
    except OSError as exc:
        raise ConfigError(
            f"--host/--port: cannot listen on {args.host}:{args.port}: {exc.strerror or exc}"
        ) from None
    return EXIT_OK


def _figure_path(out: Path, where: str) -> Path:
    """A figure's file: its folder made if need be; refused (one line) if it cannot be."""
    from ehs_bench.core.loading import ConfigError

    if out.is_dir():
        raise ConfigError(f"{where}: {out} is a folder; expected a file name such as run.png")
    _check_out_dir(out.parent, f"{where} {out}")
    out.parent.mkdir(parents=True, exist_ok=True)
    return out


def _save(write: Any, where: str) -> Any:
    from ehs_bench.core.loading import ConfigError

    try:
        return write()
    except (ValueError, OSError) as exc:  # an unknown image format, a full disk
        raise ConfigError(f"{where}: cannot write the figure: {exc}") from None


def cmd_replay(args: argparse.Namespace) -> int:
    from ehs_bench import replay
    from ehs_bench.logread import LogError

    if args.rerun or args.to_bus:
        return _replay_action(args)
    if args.controller or args.set or args.closed_loop:
        return _fail(EXIT_CONFIG, "--controller, --set and --closed-loop need --rerun")

    if args.plot:
        _figure_path(args.plot, "--plot")
    if args.report:
        _check_out_dir(args.report, "--report")
    try:
        log = replay.load(args.log, figures=bool(args.plot or args.report), salvage=args.salvage)
        s = replay.summarize(log)
        figures: list[str] = []
        if args.plot:
            _save(lambda: replay.plot(log, args.plot), "--plot")
            figures.append(str(args.plot))
        if args.report:
            args.report.mkdir(parents=True, exist_ok=True)
            figures += map(str, _save(lambda: replay.report(log, args.report), "--report"))
    except LogError as exc:
        return _fail(EXIT_CONFIG, str(exc))
    if figures:
        s["figures"] = figures
    if args.json:
        print(json.dumps(s, allow_nan=False))
    else:
        print(replay.human(s))
        for f in figures:
            print(f"  figure: {f}")
    return EXIT_OK


def _replay_action(args: argparse.Namespace) -> int:
    """`replay --rerun` (offline or closed loop) and `replay --to-bus`."""
    from ehs_bench.core.loading import ConfigError
    from ehs_bench.logread import LogError

    try:
        if args.to_bus:
            from ehs_bench.export import parse_bus, to_bus

            if not (args.speed > 0):
                raise ConfigError(f"--speed: expected a positive factor, got {args.speed}")
            interface, channel = parse_bus(args.to_bus)
            result = to_bus(args.log, interface, channel, speed=args.speed)
        else:
            from ehs_bench.core.values import read_assignments as parse_sets
            from ehs_bench.rerun import rerun, rerun_closed_loop

            overrides = parse_sets(args.set)
            if args.closed_loop:
                result = rerun_closed_loop(args.log, args.controller, overrides)
            else:
                result = rerun(args.log, args.controller, overrides)
    except LogError as exc:
        return _fail(EXIT_CONFIG, str(exc))
    if args.json:
        print(json.dumps(result.as_dict(), allow_nan=False))
    else:
        report = result.report()
        print(report if isinstance(report, str) else "\n".join(report))
    return EXIT_OK


def cmd_export(args: argparse.Namespace) -> int:
    from ehs_bench.export import export
    from ehs_bench.logread import LogError

    try:
        result = export(args.log, args.format, args.out, force=args.force)
    except LogError as exc:
        return _fail(EXIT_CONFIG, str(exc))
    except OSError as exc:
        return _fail(EXIT_CONFIG, f"{args.out}: cannot write: {exc.strerror or exc}")
    print(f"wrote {result.frames} frames ({result.rx} rx, {result.tx} tx) to {args.out}")
    return EXIT_OK


def cmd_compare(args: argparse.Namespace) -> int:
    from ehs_bench import replay
    from ehs_bench.core.loading import ConfigError
    from ehs_bench.logread import LogError

    if len(args.logs) < 2:
        raise ConfigError("compare: expected two or more logs")
    if args.plot:
        _figure_path(args.plot, "--plot")
    try:
        logs = [replay.load(p) for p in args.logs]
        report = replay.compare(logs)
        if args.plot:
            _save(lambda: replay.compare_plot(logs, args.plot), "--plot")
            report["figures"] = [str(args.plot)]
    except LogError as exc:
        return _fail(EXIT_CONFIG, str(exc))
    if args.json:
        print(json.dumps(report, allow_nan=False))
    else:
        print(replay.compare_text(report))
        for f in report.get("figures", []):
            print(f"  figure: {f}")
    return EXIT_OK


def main(argv: list[str] | None = None) -> int:
    # heavy imports stay inside the commands: the log writer process re-imports this module
    from ehs_bench.core.loading import ConfigError

    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:  # usage error (2, one line already printed) or --help (0)
        return exc.code if isinstance(exc.code, int) else EXIT_CONFIG
    handlers = {
        "run": cmd_run,
        "check": cmd_check,
        "sweep": cmd_sweep,
        "reproduce": cmd_reproduce,
        "controllers": cmd_controllers,
        "sim-serve": cmd_sim_serve,
        "replay": cmd_replay,
        "compare": cmd_compare,
        "export": cmd_export,
    }
    try:
        return handlers[args.command](args)
    except ConfigError as exc:
        return _fail(EXIT_CONFIG, str(exc))
    except KeyboardInterrupt:
        return _fail(EXIT_TRIPPED, "interrupted")
    except Exception as exc:  # noqa: BLE001 - the last line of defence: one line, exit 1
        if os.environ.get("EHS_BENCH_DEBUG"):
            traceback.print_exc()
        return _fail(
            EXIT_INTERNAL,
            f"internal error: {type(exc).__name__}: {exc} "
            "(set EHS_BENCH_DEBUG=1 for the traceback)",
        )


if __name__ == "__main__":
    sys.exit(main())

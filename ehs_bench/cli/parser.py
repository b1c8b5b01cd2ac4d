"""The command line's grammar: every command's arguments, the groups several share declared
once. argparse only, so `ehs-bench --help` answers without loading the bench."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ehs_bench.cli.common import EXIT_CONFIG, EXIT_OK
from ehs_bench.version import version_text

DESCRIPTION = "ehs-bench: run experiments on a servo-hydraulic rig or its simulated twin"


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # type: ignore[override]  # one line, exit 2
        self.exit(EXIT_CONFIG, f"{self.prog}: error: {message}\n")


class _Version(argparse.Action):
    """--version: the version and, from a checkout, the git revision (git asked only then)."""

    def __init__(self, option_strings: list[str], dest: str, **kwargs: Any) -> None:
        super().__init__(option_strings, dest, nargs=0, default=argparse.SUPPRESS, **kwargs)

    def __call__(self, parser: argparse.ArgumentParser, *_: Any) -> None:
        print(version_text())
        parser.exit(EXIT_OK)


def live_address(text: str) -> tuple[str, int]:
    """--live [HOST:]PORT -> (host, port); the host defaults to 127.0.0.1 (this machine only:
    a view from elsewhere needs the host written out, e.g. 0.0.0.0:8765)."""
    host, sep, port = text.rpartition(":")
    host = host.strip("[]") if sep else "127.0.0.1"
    try:
        number = int(port)
    except ValueError:
        number = -1
    if not host or not 0 <= number <= 65535:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected [HOST:]PORT, e.g. 8765 or 127.0.0.1:8765 (port 0..65535)"
        )
    return host, number


# -- argument groups several commands share ------------------------------------------------
def _experiment(p: argparse.ArgumentParser) -> None:
    """EXPERIMENT.yaml, --rig, --controller: what is run (run, check, sweep)."""
    p.add_argument("experiment", type=Path, help="experiment YAML")
    p.add_argument("--rig", type=Path, help="rig YAML (overrides the experiment's `rig`)")
    p.add_argument("--controller", help="controller name (its default gains)")


def _sets(p: argparse.ArgumentParser, help_text: str) -> None:
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help=help_text)


def _tuning(p: argparse.ArgumentParser) -> None:
    """--set and --rate (run, check, sweep)."""
    _sets(
        p,
        "override a controller gain (--set kp=2000), or a value of the simulated rig or the "
        "reference by its dotted key (--set plant_scale.h1=0.8, load.force_N=-600, "
        "reference.amplitude_m=0.01), for this run (repeatable)",
    )
    p.add_argument("--rate", type=float, metavar="HZ", help="control rate [Hz] (overrides rate_hz)")


def _length(p: argparse.ArgumentParser) -> None:
    """--duration and --seed (run, sweep)."""
    p.add_argument("--duration", type=float, metavar="S", help="run length [s]")
    p.add_argument("--seed", type=int, metavar="N", help="sensor-noise seed")


def _json(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout")


def _force_gains(p: argparse.ArgumentParser, help_text: str) -> None:
    p.add_argument("--force-gains", action="store_true", help=help_text)


# -- the commands --------------------------------------------------------------------------
def _run(p: argparse.ArgumentParser) -> None:
    _experiment(p)
    _tuning(p)
    _length(p)
    p.add_argument("--mode", choices=["auto", "lockstep", "realtime"], help="pacing")
    p.add_argument("--out", type=Path, metavar="DIR", help="log folder (default: logs/)")
    _json(p)
    p.add_argument(
        "--inject",
        action="append",
        default=[],
        metavar="KIND@T_S[:key=value,...]",
        help="inject a fault into the simulated rig (repeatable), e.g. lvdt_dropout@2.0",
    )
    p.add_argument(
        "--stop-file",
        type=Path,
        metavar="PATH",
        help="an operator stop: the run ramps down and ends when this file appears",
    )
    p.add_argument(
        "--live",
        type=live_address,
        metavar="[HOST:]PORT",
        help="serve the run's channels to Foxglove (WebSocket) while it logs; host "
        "127.0.0.1 unless given; port 0: any free one",
    )
    p.add_argument(
        "--live-pace",
        action="store_true",
        help="lockstep: hold the run to the wall clock (1 simulated s per s), so a person can "
        "watch the live view (realtime runs are on the wall clock already)",
    )
    _force_gains(p, "run although a necessary gain condition fails (logged as a warning)")


def _check(p: argparse.ArgumentParser) -> None:
    _experiment(p)
    _tuning(p)
    _json(p)


def _jobs(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--jobs",
        type=int,
        metavar="N",
        help="run on a plain pool of N processes instead of Dask (default: a Dask "
        "LocalCluster of one worker per CPU)",
    )


def _dask(p: argparse.ArgumentParser) -> None:
    """--workers and --scheduler: the runs on dask.distributed instead of the process pool."""
    p.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="run on a Dask LocalCluster of N worker processes on this machine (127.0.0.1)",
    )
    p.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help="run on the running Dask cluster of this scheduler (default: "
        "$DASK_SCHEDULER_ADDRESS, when neither --jobs nor --workers is given)",
    )


def _study_log(p: argparse.ArgumentParser, default: str) -> None:
    p.add_argument(
        "--log",
        choices=["all", "summary"],
        default=default,
        help="all: one MCAP log per point; summary: the points' summaries only, no logs "
        f"(a big study; a point's `run` command makes its log) (default {default})",
    )


def _sweep(p: argparse.ArgumentParser) -> None:
    p.add_argument("experiment", type=Path, help="experiment YAML")
    p.add_argument(
        "--grid",
        action="append",
        required=True,
        metavar="KEY=V1,V2,...",
        help="a gain (or rate_hz, seed) and its values (repeatable: the sweep is the product), "
        "e.g. --grid kp=1500,3000",
    )
    p.add_argument("--rig", type=Path, help="rig YAML (overrides the experiment's `rig`)")
    p.add_argument("--controller", help="controller name (its default gains)")
    _tuning(p)
    _length(p)
    _jobs(p)
    _dask(p)
    _study_log(p, "all")
    p.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="the sweep's folder: logs, points.csv, results.jsonl, sweep.json (default: "
        "logs/sweep/<name>-<time>/); rerun into it to resume",
    )
    _json(p)
    p.add_argument(
        "--sort",
        default="rms_error_m",
        metavar="METRIC",
        help="order the table by this metric, smallest first (default rms_error_m, of the "
        "true position; metrics.KEY: the measured one)",
    )
    _force_gains(p, "run the points whose necessary gain conditions fail (marked in the table)")


def _montecarlo(p: argparse.ArgumentParser) -> None:
    p.add_argument("experiment", type=Path, help="experiment YAML")
    p.add_argument(
        "--vary",
        action="append",
        required=True,
        metavar="KEY=DIST",
        help="a key and its distribution (repeatable): uniform(a,b), normal(mu,sigma), "
        "choice(v1,v2,...), randint(a,b); KEY a dotted key of the simulated rig or the "
        "reference (plant_scale.h1, plant.coulomb_N, load.force_N, noise.lvdt, "
        "reference.amplitude_m), a gain, seed or rate_hz",
    )
    p.add_argument("--samples", type=int, required=True, metavar="N", help="samples in the plan")
    p.add_argument(
        "--sampler",
        choices=["lhs", "sobol", "random"],
        default="lhs",
        help="the sample plan: Latin hypercube (default), scrambled Sobol', or plain random "
        "(scipy.stats.qmc / numpy, from --study-seed)",
    )
    p.add_argument(
        "--study-seed",
        type=int,
        default=0,
        metavar="N",
        help="seeds the sample plan (default 0): the same seed, the same study",
    )
    p.add_argument("--rig", type=Path, help="rig YAML (overrides the experiment's `rig`)")
    p.add_argument(
        "--controller",
        metavar="NAME[,NAME...]",
        help="the controller(s), each run on every sample (default: the experiment's), "
        "e.g. clf,blf,blf_hgdob",
    )
    _tuning(p)
    _length(p)
    _jobs(p)
    _dask(p)
    _study_log(p, "summary")
    p.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="the study's folder: points.csv, results.jsonl, study.json, figures, logs "
        "(default: logs/montecarlo/<name>-<time>/); rerun into it to resume",
    )
    _json(p)
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    _force_gains(p, "run the points whose necessary gain conditions fail")


def _frf(p: argparse.ArgumentParser) -> None:
    _experiment(p)
    _tuning(p)
    p.add_argument(
        "--from",
        dest="lo",
        type=float,
        default=1.0,
        metavar="HZ",
        help="lowest frequency (default 1)",
    )
    p.add_argument(
        "--to",
        dest="hi",
        type=float,
        default=100.0,
        metavar="HZ",
        help="highest frequency (default 100)",
    )
    p.add_argument(
        "--points", type=int, default=20, metavar="N", help="frequencies, log-spaced (default 20)"
    )
    p.add_argument(
        "--amplitude",
        type=float,
        default=1e-4,
        metavar="M",
        help="sine amplitude [m] (default 1e-4: small-signal, where a linearisation holds)",
    )
    p.add_argument(
        "--max-speed",
        type=float,
        default=0.05,
        metavar="MPS",
        help="the amplitude falls with frequency to keep the peak speed at most this [m/s] "
        "(default 0.05)",
    )
    p.add_argument(
        "--periods",
        type=int,
        default=10,
        metavar="N",
        help="periods analysed a frequency (a multiple of 5; default 10)",
    )
    p.add_argument(
        "--settle",
        type=float,
        default=2.0,
        metavar="S",
        help="seconds before the analysed periods (default 2: a lightly damped mode's start "
        "dies out)",
    )
    _jobs(p)
    _dask(p)
    p.add_argument(
        "--out",
        type=Path,
        default=Path("logs/frf"),
        metavar="DIR",
        help="logs, frf.json, frf.csv, bode.png (default logs/frf)",
    )
    _json(p)
    p.add_argument("--no-figures", action="store_true", help="skip bode.png")


def _identify(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", type=Path, help="the run's MCAP log to fit to")
    p.add_argument("--rig", type=Path, required=True, help="the simulated rig to start from")
    p.add_argument(
        "--params",
        default="h1,h2,h3,b,coulomb_N",
        metavar="NAME[,NAME...]",
        help="what to fit (default h1,h2,h3,b,coulomb_N; also kv, k, wn, zeta, m)",
    )
    p.add_argument("--validate", type=Path, metavar="LOG2.mcap", help="a second log to check on")
    p.add_argument(
        "--out", type=Path, required=True, metavar="FITTED.yaml", help="the fitted rig file"
    )
    p.add_argument(
        "--segment",
        type=float,
        default=1.0,
        metavar="S",
        help="length of each simulated segment [s] (default 1)",
    )
    p.add_argument("--plot", type=Path, metavar="OUT.png", help="measured against simulated")
    _json(p)


def _reproduce(p: argparse.ArgumentParser) -> None:
    p.add_argument("chapter", choices=["ch3", "ch4", "ch5", "all"])
    p.add_argument(
        "--rate",
        default="1000",
        metavar="HZ[,HZ...]",
        help="control rate(s) in Hz, e.g. 1000,2000,5000 (default 1000)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=Path("logs/reproduce"),
        metavar="DIR",
        help="logs and figures (default logs/reproduce)",
    )
    p.add_argument(
        "--jobs",
        type=int,
        metavar="N",
        help="run on a plain pool of N processes instead of Dask (1: one at a time, in this "
        "process) (default: a Dask LocalCluster of one worker per CPU)",
    )
    _dask(p)
    _json(p)
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")


def _controllers(p: argparse.ArgumentParser) -> None:
    """No arguments."""


def _init(p: argparse.ArgumentParser) -> None:
    p.add_argument("dir", type=Path, metavar="DIR", help="the folder to write the presets into")
    p.add_argument("--force", action="store_true", help="overwrite files of the same name in DIR")


def _replay(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", type=Path, help="the run's MCAP log")
    _json(p)
    p.add_argument("--plot", type=Path, metavar="OUT.png", help="write one figure of the run")
    p.add_argument("--report", type=Path, metavar="DIR", help="write one PNG per figure")
    p.add_argument(
        "--salvage",
        action="store_true",
        help="read what precedes the damage in a truncated or corrupted log",
    )
    p.add_argument(
        "--rerun",
        action="store_true",
        help="feed the logged measurements through a controller offline and compare commands",
    )
    p.add_argument("--controller", help="with --rerun: another controller (its default gains)")
    _sets(p, "with --rerun: override a gain (repeatable), e.g. --set kp=2000")
    p.add_argument(
        "--closed-loop",
        action="store_true",
        help="with --rerun, on a simulated-rig log: re-run the closed loop on the logged rig",
    )
    p.add_argument(
        "--to-bus",
        metavar="INTERFACE:CHANNEL",
        help="play the recorded frames onto a python-can bus with their original spacing",
    )
    p.add_argument(
        "--speed", type=float, default=1.0, metavar="X", help="with --to-bus: playback speed"
    )


def _export(p: argparse.ArgumentParser) -> None:
    p.add_argument("log", type=Path, help="the run's MCAP log")
    p.add_argument(
        "--format",
        choices=["asc", "blf", "csv", "pcap"],
        help="file format (default: OUT's suffix); a CAN log: asc, blf, csv; an EtherCAT "
        "log: pcap (its frames, rebuilt from the logged process image), csv",
    )
    p.add_argument("out", type=Path, help="the file to write")
    p.add_argument(
        "--force",
        action="store_true",
        help="replace OUT even if it is not a file of this format",
    )
    p.add_argument(
        "--dbc",
        type=Path,
        metavar="FILE.dbc",
        help="with --format csv: decode each frame through this DBC (e.g. from export-dbc): "
        "one row per frame with its message and signals",
    )


def _export_dbc(p: argparse.ArgumentParser) -> None:
    p.add_argument("rig", type=Path, help="rig YAML")
    p.add_argument("out", type=Path, help="the DBC file to write")
    p.add_argument(
        "--rate",
        type=float,
        metavar="HZ",
        help="control rate [Hz]: the SYNC and PDO messages' cycle time (GenMsgCycleTime)",
    )


def _compare(p: argparse.ArgumentParser) -> None:
    p.add_argument("logs", type=Path, nargs="+", metavar="LOG", help="two or more MCAP logs")
    _json(p)
    p.add_argument("--plot", type=Path, metavar="OUT.png", help="write the runs' errors overlaid")


def _sim_serve(p: argparse.ArgumentParser) -> None:
    p.add_argument("rig", type=Path, help="simulated rig YAML")
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default loopback)")
    p.add_argument("--port", type=int, default=54701, help="TCP port (default 54701)")
    p.add_argument(
        "--rate",
        type=float,
        default=1000.0,
        metavar="HZ",
        help="the benches' control rate: the plant advances in periods of 1/HZ",
    )
    p.add_argument("--seed", type=int, default=0, metavar="N", help="sensor-noise seed")
    p.add_argument(
        "--reset-after",
        type=float,
        default=0.5,
        metavar="S",
        help="a SYNC after S seconds of silence starts a new run from rest",
    )
    p.add_argument(
        "--ifname",
        default=None,
        metavar="IFNAME",
        help="an ethercat rig: the network interface the simulated segment answers on "
        "(default its simulation.segment_ifname); --host and --port are for CAN rigs",
    )


def _sdo_timeout(p: argparse.ArgumentParser, default: float, what: str) -> None:
    p.add_argument("--timeout", type=float, default=default, metavar="S", help=what)


def _devices(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "rig", type=Path, help="rig YAML (a simulated rig: its twins, as `run` builds them)"
    )
    _json(p)
    _sdo_timeout(
        p,
        1.0,
        "how long to listen for SDO answers and heartbeats after the scan, and for each "
        "identity read (default 1 s)",
    )


def _sdo(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "rig", type=Path, help="rig YAML (a simulated rig: its twins, as `run` builds them)"
    )
    p.add_argument(
        "node", metavar="NODE", help="node id, or a device name of the rig (valve, lvdt, ...)"
    )
    p.add_argument(
        "object", metavar="INDEX[:SUB]", help="the object, e.g. 0x1018:2 (sub 0 if omitted)"
    )
    p.add_argument("value", nargs="?", metavar="VALUE", help="write this value (else: read)")
    p.add_argument(
        "--type",
        metavar="T",
        help="the data type for an object the device's EDS lacks, e.g. UNSIGNED16 (u8, u16, "
        "u32, i8, i16, i32, f32, f64, str)",
    )
    _sdo_timeout(p, 0.5, "how long the node gets to answer (default 0.5 s)")


def _benchmark(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--repeat", type=int, default=3, metavar="N", help="best of N rounds (default 3)"
    )
    p.add_argument(
        "--duration",
        type=float,
        metavar="S",
        help="simulated seconds a run (default: the quickstart's 5 s)",
    )
    _json(p)


# command -> (its module in ehs_bench.cli, one line of help, its arguments)
COMMANDS = {
    "run": ("run", "run an experiment on the rig (default: the simulated rig)", _run),
    "check": ("check", "evaluate the dissertation's gain conditions for a run", _check),
    "sweep": (
        "sweep",
        "run a grid of gains (rates, seeds) on the simulated rig, in parallel",
        _sweep,
    ),
    "montecarlo": (
        "montecarlo",
        "a Monte Carlo study: a sample plan over uncertain parameters, one or more controllers",
        _montecarlo,
    ),
    "frf": (
        "frf",
        "frequency responses of the closed loop and the valve-cylinder plant (stepped sine)",
        _frf,
    ),
    "identify": (
        "identify",
        "fit the simulated plant's parameters to a logged run, write the fitted rig",
        _identify,
    ),
    "reproduce": ("reproduce", "run the dissertation's cases and check its claims", _reproduce),
    "controllers": ("controllers", "list the controllers a run can name", _controllers),
    "init": ("init", "write the preset rigs, experiments and cases into a folder", _init),
    "replay": ("replay", "recompute a run's summary and figures from its log", _replay),
    "export": (
        "export",
        "write a log's CAN frames for other CAN tools, an EtherCAT log's as pcap",
        _export,
    ),
    "export-dbc": (
        "export_dbc",
        "write the rig's CAN frames as a DBC file (scaling, units, value tables)",
        _export_dbc,
    ),
    "compare": ("compare", "several runs' metrics side by side, errors overlaid", _compare),
    "devices": (
        "devices",
        "scan the rig's bus: the nodes found, their identity and NMT state, against the rig file",
        _devices,
    ),
    "sdo": ("sdo", "read or write one object of a node by SDO", _sdo),
    "sim-serve": (
        "sim_serve",
        "serve a simulated rig to benches in other processes (python-can-remote)",
        _sim_serve,
    ),
    "benchmark": (
        "benchmark",
        "how fast the bench runs on this machine, against a bare plant+controller loop",
        _benchmark,
    ),
}


def build() -> argparse.ArgumentParser:
    p = _Parser(prog="ehs-bench", description=DESCRIPTION)
    p.add_argument("--version", action=_Version, help="print the version (and git revision)")
    sub = p.add_subparsers(dest="command", required=True, parser_class=_Parser)
    for name, (_, help_text, arguments) in COMMANDS.items():
        arguments(sub.add_parser(name, help=help_text))
    return p

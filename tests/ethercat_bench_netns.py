"""Issue 15's acceptance, run inside a private network namespace (`unshare -n`, by
tests/test_ethercat_bench.py): the quickstart through the `ehs-bench` CLI over EtherCAT (pysoem
on veth0, the simulated segment on veth1) and over CAN, and a slave that stops answering.

Prints one JSON line of figures; exits 77 with a reason where this OS refuses the setup.
"""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.ethercat_netns import prepare  # noqa: E402

QUICKSTART = ROOT / "configs/experiments/quickstart.yaml"
SIM_RIG = ROOT / "configs/rigs/sim_rig_a_ethercat.yaml"  # the bench spawns the segment
HW_RIG = ROOT / "configs/rigs/ethercat_rig_a.yaml"  # a segment the bench does not own
ENV = dict(os.environ, PYTHONPATH=str(ROOT))


PRIORITY = 50  # SCHED_FIFO, see main()


def bench(out: Path, *args: str) -> dict[str, Any]:
    """`ehs-bench run` as a user runs it; its --json summary."""
    r = subprocess.run(
        [sys.executable, "-m", "ehs_bench.cli", "run", str(QUICKSTART), "--out", str(out)]
        + list(args)
        + ["--json"],
        capture_output=True,
        text=True,
        env=ENV,
        timeout=120,
    )
    if not r.stdout.strip():
        raise RuntimeError(f"ehs-bench run {args}: rc {r.returncode}: {r.stderr[-2000:]}")
    summary: dict[str, Any] = json.loads(r.stdout)
    summary["rc"] = r.returncode
    return summary


def exchanges(log: str, out: Path) -> list[dict[str, str]]:
    """The log's /ethercat/frames through `ehs-bench export` to CSV."""
    csv_path = out / (Path(log).stem + ".csv")
    subprocess.run(
        [sys.executable, "-m", "ehs_bench.cli", "export", log, str(csv_path)],
        check=True,
        capture_output=True,
        env=ENV,
        timeout=60,
    )
    with csv_path.open() as f:
        return list(csv.DictReader(f))


def cycles(log: str) -> dict[str, Any]:
    from ehs_bench.logread import read_log

    run = read_log(log)
    return {"cycles": run.cycles, "events": run.events}


def main() -> None:
    prepare()
    out = Path(sys.argv[1])
    res: dict[str, Any] = {}
    # the runs as a bench PC runs them (README, "Realtime on the bench PC"): at a real-time
    # priority, which the benches and segments started from here inherit, while the suite's
    # other tests share the machine's two cores
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(PRIORITY))
        res["priority"] = f"SCHED_FIFO {PRIORITY}"
    except (PermissionError, OSError) as exc:
        res["priority"] = f"not granted: {exc}"

    # 1. the quickstart over CAN in lockstep (the reference) and over EtherCAT in realtime
    can = bench(out / "can", "--duration", "2")
    rt = bench(out / "ecat", "--rig", str(SIM_RIG), "--mode", "realtime", "--duration", "2")
    can_rt = bench(out / "can_rt", "--mode", "realtime", "--duration", "2")
    lock = bench(out / "ecat_lock", "--rig", str(SIM_RIG), "--duration", "2")
    rows = exchanges(rt["log"], out)
    log = cycles(rt["log"])
    stale = [log["cycles"][k] for k in log["cycles"] if k.startswith("stale.")]
    fresh = int(sum(1 for i in range(len(stale[0])) if not any(s[i] for s in stale)))
    res["can_lockstep"] = {"status": can["status"], "metrics": can["metrics"]}
    res["can_realtime"] = {"status": can_rt["status"], "timing": can_rt["timing"]}
    res["ethercat_lockstep"] = {"status": lock["status"], "metrics": lock["metrics"]}
    res["ethercat_realtime"] = {
        "status": rt["status"],
        "n_cycles": rt["n_cycles"],
        "metrics": rt["metrics"],
        "timing": rt["timing"],
        "ethercat": rt["counters"]["ethercat"],
        "logged": len(rows),
        "good": sum(1 for r in rows if r["wkc"] == r["expected"]),
        "lost_logged": sum(1 for r in rows if int(r["wkc"]) < 0),
        "with_inputs_and_wrong_wkc": sum(
            1 for r in rows if r["received"] and r["wkc"] != r["expected"]
        ),
        "fresh_cycles": fresh,
        "slaves": next(
            e["data"]["slaves"]
            for e in log["events"]
            if e["kind"] == "ethercat"
            and "slaves" in e.get("data", {})
            and isinstance(e["data"]["slaves"], list)
        ),
    }

    res["bring_up_sdo"] = [e["message"] for e in log["events"] if e["kind"] == "sdo"]

    # 2. `ehs-bench sdo` over a slave's CoE mailbox (the bench starts the simulated segment)
    res["sdo"] = [
        subprocess.run(
            [sys.executable, "-m", "ehs_bench.cli", "sdo", str(SIM_RIG), *args],
            capture_output=True,
            text=True,
            env=ENV,
            timeout=60,
        )
        for args in (["lvdt", "0x1008"], ["valve", "0x1018:2"], ["2", "0x5555"])
    ]
    res["sdo"] = [[r.returncode, r.stdout.strip(), r.stderr.strip()] for r in res["sdo"]]
    dev = subprocess.run(
        [sys.executable, "-m", "ehs_bench.cli", "devices", str(SIM_RIG), "--json"],
        capture_output=True,
        text=True,
        env=ENV,
        timeout=60,
    )
    res["devices"] = {"rc": dev.returncode, **(json.loads(dev.stdout) if dev.stdout else {})}

    # 3. a slave that stops answering: the segment served apart from the bench (a "real" one)
    from drivers.ethercat import map_slaves
    from ehs_bench.config import load_rig
    from sim_target.ethercat.gateway import spawn_segment

    rig = load_rig(SIM_RIG)
    assert rig.simulation is not None and rig.config.bus.slaves is not None
    proc, control = spawn_segment(
        "veth1",
        rig.config.devices,
        map_slaves(rig.config.bus.slaves, rig.config.devices),
        rig.simulation,
        1e-3,
        0,
        realtime=True,
    )

    def ask(*msg: object) -> Any:
        control.send(msg)
        if not control.poll(5):
            raise RuntimeError(f"the segment did not answer {msg!r}")
        return control.recv()

    run = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "ehs_bench.cli",
            "run",
            str(QUICKSTART),
            "--rig",
            str(HW_RIG),
            "--duration",
            "5",
            "--out",
            str(out / "mute"),
            "--json",
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=ENV,
    )
    time.sleep(2.5)  # bring-up, pre-flight, then a second or so of cycles
    ask("mute_slave", 0, True)  # slave 1: the LVDT
    stdout, stderr = run.communicate(timeout=60)
    muted = json.loads(stdout)
    time.sleep(0.05)
    valve_state, valve_ma = ask("valve")
    ask("stop")
    proc.join(2)
    mlog = cycles(muted["log"])
    lvdt_stale = mlog["cycles"]["stale.lvdt"]
    # the silence that ended the run: from the last cycle the LVDT answered in (a lost frame
    # before the mute makes a stale cycle too, and the run goes on)
    answered = [i for i, s in enumerate(lvdt_stale) if not s]
    first_silent = answered[-1] + 1 if answered else 0
    trips = [e for e in mlog["events"] if e["kind"] == "trip"]
    res["mute"] = {
        "status": muted["status"],
        "n_cycles": muted["n_cycles"],
        "first_silent_cycle": first_silent,
        "trip": trips[0] if trips else None,
        "trip_cycle": trips[0]["cycle"] if trips else None,
        "last_applied_ma": float(mlog["cycles"]["current.applied_ma"][-1]),
        "valve_state": valve_state,
        "valve_current_ma": valve_ma,
        "stderr": stderr[-500:],
    }
    print(json.dumps(res, default=str))


if __name__ == "__main__":
    try:
        main()
    except SystemExit:
        raise
    except BaseException:
        import traceback

        traceback.print_exc()
        sys.exit(1)

"""Run inside a private network namespace (`unshare -n`, by tests/test_ethercat_segment.py):
a veth pair, the simulated segment's server process on veth1, pysoem on veth0. Prints one
JSON line with what the master saw; exits 77 with a reason when this OS refuses the setup."""

from __future__ import annotations

import json
import multiprocessing as mp
import struct
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from sim_target.ethercat.esc import Segment  # noqa: E402
from sim_target.ethercat.sii import load_esi  # noqa: E402
from sim_target.ethercat.wire import serve  # noqa: E402

SKIP = 77


def skip(reason: str) -> None:
    print(json.dumps({"skip": reason}))
    sys.exit(SKIP)


def main() -> None:
    try:
        import pysoem
    except ImportError:
        skip("pysoem is not installed (pip install -e '.[ethercat]')")
    for cmd in (
        ["ip", "link", "add", "veth0", "type", "veth", "peer", "name", "veth1"],
        ["ip", "link", "set", "veth0", "up"],
        ["ip", "link", "set", "veth1", "up"],
    ):
        r = subprocess.run(cmd, capture_output=True, text=True)
        if r.returncode:
            skip(f"{' '.join(cmd)} refused: {r.stderr.strip()}")
    try:
        import socket

        socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(0x88A4)).close()
    except PermissionError as e:
        skip(f"raw AF_PACKET sockets not permitted: {e}")

    esis = [ROOT / "configs/devices/ehs_sim_ai4.xml", ROOT / "configs/devices/ehs_sim_ao1.xml"]
    siis = [load_esi(p, serial=i + 1) for i, p in enumerate(esis)]
    ctx = mp.get_context("fork")
    ours, theirs = ctx.Pipe()
    proc = ctx.Process(target=serve, args=("veth1", Segment(siis), theirs), daemon=True)
    proc.start()

    def ask(*msg: object) -> object:
        ours.send(msg)
        if not ours.poll(5):
            raise RuntimeError(
                f"the segment server did not answer {msg[0]!r} (alive: {proc.is_alive()})"
            )
        return ours.recv()

    ask("frames")  # the server is up and listening
    out: dict[str, object] = {}
    m = pysoem.Master()
    m.open("veth0")
    try:
        out["n"] = m.config_init()
        out["slaves"] = [[s.name, s.man, s.id, s.rev] for s in m.slaves]
        out["iomap"] = m.config_map()
        out["expected_wkc"] = m.expected_wkc
        out["safeop"] = m.state_check(pysoem.SAFEOP_STATE, 50_000)
        out["states_safeop"] = [ask("state", i) for i in range(len(siis))]
        inputs = struct.pack("<iiii", 12345, -2_000_000, 3_000_000, 21_000_000)
        ask("inputs", 0, inputs)
        m.send_processdata()
        out["wkc_safeop"] = m.receive_processdata(2000)
        m.state = pysoem.OP_STATE
        m.write_state()
        out["op"] = m.state_check(pysoem.OP_STATE, 50_000)
        wkcs, seen, echoed = [], [], []
        for k in range(200):
            cmd = (k * 97 - 9000) & 0xFFFF
            m.slaves[1].output = struct.pack("<H", cmd)
            m.send_processdata()
            wkcs.append(m.receive_processdata(2000))
            if k % 50 == 0:
                echoed.append([cmd, struct.unpack("<H", ask("outputs", 1))[0]])
                ask("inputs", 0, struct.pack("<iiii", k, -k, 2 * k, 3 * k))
                m.send_processdata()
                wkcs.append(m.receive_processdata(2000))
                seen.append([k, list(struct.unpack("<iiii", m.slaves[0].input))])
        out["wkcs"] = sorted(set(wkcs))
        out["cycles"] = len(wkcs)
        out["outputs"] = echoed
        out["inputs"] = seen
        m.state = pysoem.INIT_STATE
        m.write_state()
    finally:
        m.close()
        ask("stop")
        proc.join(2)
    print(json.dumps(out))


if __name__ == "__main__":
    main()

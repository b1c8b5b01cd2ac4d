"""The simulated segment on a network interface: a raw AF_PACKET socket, one process.

Meant to run as its own process (pysoem holds the GIL while it waits for a frame, so an
emulator thread in the master's process starves). Frames of ethertype 0x88A4 are answered in
slave order; the socket's own replies (PACKET_OUTGOING) are skipped; short frames (SOEM sends
29-byte ones, unpadded) are accepted. Needs CAP_NET_RAW (root inside `unshare -n`).
"""

from __future__ import annotations

import select
import socket
import sys
from multiprocessing.connection import Connection

from sim_target.ethercat.esc import ETHERTYPE, Segment
from sim_target.ethercat.sii import load_esi


def open_socket(ifname: str) -> socket.socket:
    """A raw socket bound to `ifname` for EtherCAT frames only."""
    sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETHERTYPE))
    sock.bind((ifname, 0))
    return sock


def serve(ifname: str, segment: Segment, control: Connection | None = None) -> None:
    """Answer frames on `ifname` until `control` says ("stop",) or closes.

    `control` (a multiprocessing pipe end) carries the device side while it runs:
    ("inputs", slave, bytes), ("outputs", slave) -> bytes, ("state", slave) -> (AL state,
    AL status code), ("frames",) -> frames answered, ("mute", bool): stop/resume answering.
    Every request gets one reply (None when there is nothing to say), so a caller can wait.
    """
    sock = open_socket(ifname)
    mute = False
    waits: list[socket.socket | Connection] = [sock] if control is None else [sock, control]
    try:
        while True:
            ready, _, _ = select.select(waits, [], [])
            if control is not None and control in ready:
                try:
                    msg = control.recv()
                except EOFError:
                    return
                reply: object = None
                if msg[0] == "stop":
                    control.send(None)
                    return
                if msg[0] == "inputs":
                    segment.slaves[msg[1]].set_inputs(msg[2])
                elif msg[0] == "outputs":
                    reply = segment.slaves[msg[1]].outputs()
                elif msg[0] == "state":
                    s = segment.slaves[msg[1]]
                    reply = (s.al_state, s.al_code)
                elif msg[0] == "frames":
                    reply = segment.frames
                elif msg[0] == "mute":
                    mute = bool(msg[1])
                else:
                    reply = ValueError(f"unknown request {msg[0]!r}")
                control.send(reply)
            if sock in ready:
                frame, addr = sock.recvfrom(2048)
                if addr[2] == socket.PACKET_OUTGOING or mute:
                    continue
                out = segment.process(frame)
                if out is not None:
                    sock.send(out)
    finally:
        sock.close()


def main(argv: list[str] | None = None) -> None:
    """`python -m sim_target.ethercat.wire IFNAME ESI.xml [ESI.xml ...]`: serve until killed."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) < 2:
        raise SystemExit("usage: python -m sim_target.ethercat.wire IFNAME ESI.xml [ESI.xml ...]")
    siis = [load_esi(p, serial=i + 1) for i, p in enumerate(args[1:])]
    serve(args[0], Segment(siis))


if __name__ == "__main__":
    main()

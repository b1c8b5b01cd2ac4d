"""The simulated segment on a network interface: a raw AF_PACKET socket, one process.

Meant to run as its own process (pysoem holds the GIL while it waits for a frame, so an
emulator thread in the master's process starves). Frames of ethertype 0x88A4 are answered in
slave order; the socket's own replies (PACKET_OUTGOING) are skipped; short frames (SOEM sends
29-byte ones, unpadded) are accepted. Needs CAP_NET_RAW (root inside `unshare -n`). One loop
serves a bare `Segment` (the ESCs alone, inputs set through the control pipe) and the simulated
rig's segment (gateway.SimSegment: the twins behind the ESCs, their timers run between frames).
"""

from __future__ import annotations

import select
import socket
import sys
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any, Protocol

from sim_target.ethercat.esc import ETHERTYPE, Segment
from sim_target.ethercat.sii import load_esi


def open_socket(ifname: str) -> socket.socket:
    """A raw socket bound to `ifname` for EtherCAT frames only."""
    sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETHERTYPE))
    sock.bind((ifname, 0))
    return sock


class Served(Protocol):
    """What `serve` answers frames for: a bare `Segment` (as `SegmentServer`) or the simulated
    rig's segment (gateway.SimSegment)."""

    def process(self, frame: bytes) -> bytes | None:
        """One frame in, its answer out (None: none)."""
        ...

    def request(self, msg: tuple[Any, ...]) -> object:
        """A control request's reply; ValueError for one it does not know."""
        ...

    def service(self) -> float | None:
        """Run what is due between frames; the longest wait for the next frame before
        calling again [s] (None: wait for frames only)."""
        ...


def segment_request(segment: Segment, msg: tuple[Any, ...]) -> object:
    """The requests on a segment's slaves (index i from 0, in segment order): ("inputs", i,
    bytes), ("outputs", i) -> bytes, ("state", i) -> (AL state, AL status code), ("frames",) ->
    frames answered, ("mute", bool): stop/resume answering, ("mute_slave", i, bool): that
    slave passes frames on untouched."""
    kind = msg[0]
    if kind == "inputs":
        segment.slaves[msg[1]].set_inputs(msg[2])
    elif kind == "outputs":
        return segment.slaves[msg[1]].outputs()
    elif kind == "state":
        s = segment.slaves[msg[1]]
        return s.al_state, s.al_code
    elif kind == "frames":
        return segment.frames
    elif kind == "mute":
        segment.muted = bool(msg[1])
    elif kind == "mute_slave":
        segment.slaves[msg[1]].muted = bool(msg[2])
    else:
        raise ValueError(f"unknown request {kind!r}")
    return None


class SegmentServer:
    """A bare segment served: its frames, `segment_request`, nothing timed."""

    def __init__(self, segment: Segment) -> None:
        self.segment = segment

    def process(self, frame: bytes) -> bytes | None:
        return self.segment.process(frame)

    def request(self, msg: tuple[Any, ...]) -> object:
        return segment_request(self.segment, msg)

    def service(self) -> float | None:
        return None


def serve(
    ifname: str,
    served: Segment | Served,
    control: Connection | None = None,
    ready: Callable[[], None] | None = None,
) -> None:
    """Answer frames on `ifname` until `control` says ("stop",) or closes (without one: until
    interrupted); `ready()` once the socket listens.

    `control` (a multiprocessing pipe end) carries requests while it runs (`served.request`;
    for a bare segment `segment_request`). Every request gets one reply (None when there is
    nothing to say, the exception a request raised), so a caller can wait. Between frames
    `served.service()` runs what is due and says how long to wait at most.
    """
    server: Served = SegmentServer(served) if isinstance(served, Segment) else served
    sock = open_socket(ifname)
    waits: list[socket.socket | Connection] = [sock] if control is None else [sock, control]
    try:
        if ready is not None:
            ready()
        while True:
            ready_now, _, _ = select.select(waits, [], [], server.service())
            if control is not None and control in ready_now:
                try:
                    msg = control.recv()
                except EOFError:
                    return
                if msg[0] == "stop":
                    control.send(None)
                    return
                try:
                    reply = server.request(msg)
                except (ValueError, IndexError, KeyError, TypeError) as exc:
                    reply = exc
                control.send(reply)
            if sock in ready_now:
                frame, addr = sock.recvfrom(2048)
                if addr[2] == socket.PACKET_OUTGOING:
                    continue
                out = server.process(frame)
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

"""Per-device bookkeeping: a TPDO's freshness, counters and malformed frames (`TpdoClient`),
and a node's NMT supervision, heartbeats and EMCY (`NodeMonitor`)."""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable
from types import FunctionType
from typing import Any, NamedTuple

import can

from drivers.protocol import (
    NEXT_COUNTER,
    NmtState,
    decode_emcy,
    decode_heartbeat,
    emcy_cob_id,
    heartbeat_cob_id,
)

INF = float("inf")


def begin_cycle_of(clients: Iterable[TpdoClient]) -> None:
    """A SYNC went out: no client has this cycle's frame yet."""
    for c in clients:
        c.fresh = False


def end_cycle_of(clients: Iterable[TpdoClient]) -> None:
    """The cycle's read is over: a client without a valid frame in it has gone one more cycle
    without one."""
    for c in clients:
        c.stale_cycles = 0 if c.fresh else c.stale_cycles + 1


def quiet_of(names: Iterable[str], clients: Iterable[TpdoClient]) -> dict[str, int]:
    """The devices without a valid payload in the last cycle, with how many cycles each has
    gone without one (in the order given)."""
    return {n: c.stale_cycles for n, c in zip(names, clients, strict=True) if c.stale_cycles}


def silent_of(names: Iterable[str], clients: Iterable[TpdoClient]) -> list[str]:
    """The devices that have not sent one valid payload yet."""
    return [n for n, c in zip(names, clients, strict=True) if c.frames == 0]


class TpdoClient:
    """Receives one device's TPDO each cycle; subclasses decode the payload in `_accept`.

    Never raises on the hot path: a frame of the wrong length, a remote frame or a payload that
    `_accept` rejects is counted as malformed; the last rolling-counter byte is checked for gaps.
    """

    def __init__(self, cob_id: int, length: int, counter_at: int = -1) -> None:
        self.cob_id = cob_id
        self.length = length  # expected DLC
        # the rolling counter's byte (-1: the mapping has none; then every frame counts as
        # the next, and gaps and repeats cannot be seen)
        self.counter_at = counter_at
        self.counter = -1
        self.fresh = False  # a valid frame arrived this cycle
        self.stale_cycles = 0  # consecutive cycles without one
        self.frames = 0
        self.malformed = 0
        self.counter_gaps = 0
        self.duplicates = 0  # more than one frame in a cycle, or a repeated counter
        self.faults = 0  # frames whose status says the sample is not valid

    def __init_subclass__(cls, **kwargs: Any) -> None:
        """Each client class runs `handle` as a code object of its own (the same code): CPython
        (3.11+) specializes an attribute access per site for one class, so one `handle`
        shared by the sensors' clients and the valve's misses at every switch between them,
        i.e. every cycle (2 % of a lockstep cycle's wire instructions, callgrind)."""
        super().__init_subclass__(**kwargs)
        for name in ("handle", "take"):
            if name not in cls.__dict__:
                f = getattr(TpdoClient, name)
                own = FunctionType(f.__code__.replace(), f.__globals__, f.__name__)
                setattr(cls, name, functools.update_wrapper(own, f))

    def begin_cycle(self) -> None:
        """`begin_cycle_of` this client alone (RigDrivers does all of its clients at once)."""
        begin_cycle_of((self,))

    def end_cycle(self) -> None:
        """`end_cycle_of` this client alone."""
        end_cycle_of((self,))

    def handle(self, msg: can.Message) -> None:
        """A CAN frame of the device's TPDO: its payload taken as `take` does."""
        data = msg.data
        if msg.dlc != len(data) or msg.is_remote_frame:
            self.malformed += 1
            return
        self.take(data)

    def take(self, data: bytes | bytearray) -> None:
        """One process-data payload of the device (a frame's, or its slave's EtherCAT
        inputs): decoded, counted, the rolling counter checked."""
        if len(data) != self.length:
            self.malformed += 1
            return
        accepted = self._accept(data)
        if accepted is False:
            self.malformed += 1
            return
        at = self.counter_at
        last = self.counter
        counter = data[at] if at >= 0 else NEXT_COUNTER[last & 0xFF]
        if self.fresh or counter == last:  # a second frame this cycle, or a repeat
            self.duplicates += 1
        elif last >= 0 and counter != NEXT_COUNTER[last]:
            self.counter_gaps += 1
        self.counter = counter
        self.frames += 1
        if accepted is None:  # a well-formed frame that says its sample is not valid
            self.faults += 1
            return
        self.fresh = True

    def _accept(self, data: bytes | bytearray) -> bool | None:
        """Decode the payload: True a valid sample, None a frame flagging a device fault (no
        sample), False a malformed payload."""
        raise NotImplementedError

    def counters(self) -> dict[str, int]:
        return {
            "frames": self.frames,
            "malformed": self.malformed,
            "counter_gaps": self.counter_gaps,
            "duplicates": self.duplicates,
            "faults": self.faults,
        }


class Emcy(NamedTuple):
    """One EMCY frame as received: error code, error register, reason (manufacturer byte 0),
    and the frame's timestamp (simulated time in lockstep)."""

    code: int
    register: int
    reason: int
    time: float


class NodeMonitor:
    """What the bench knows of one node's NMT state: its heartbeats (0x700 + node) and EMCY
    frames (0x080 + node). Never raises; a malformed frame is counted.

    A boot-up (state 0x00) counts as a heartbeat for the age. `heartbeat_ms` is the period the
    rig file says the node produces (0 = none: the node is not supervised).
    `on_emcy`, if set, is called with each EMCY (the valve client listens to its node's).
    """

    def __init__(self, name: str, node_id: int, heartbeat_ms: int) -> None:
        self.name = name
        self.node_id = node_id
        self.heartbeat_ms = heartbeat_ms
        self.heartbeat_cob_id = heartbeat_cob_id(node_id)
        self.emcy_cob_id = emcy_cob_id(node_id)
        self.state: NmtState | None = None  # the last heartbeat's, None before the first
        self.last_heartbeat = -INF  # timestamp of the last heartbeat or boot-up
        self.heartbeats = 0  # heartbeats received, boot-ups included
        self.boot_ups = 0
        self.emcy_count = 0
        self.last_emcy: Emcy | None = None
        self.malformed = 0
        self.on_emcy: Callable[[Emcy], None] | None = None

    def handle_heartbeat(self, msg: can.Message) -> None:
        state = None if msg.is_remote_frame else decode_heartbeat(msg.data)
        if state is None:
            self.malformed += 1
            return
        self.state = state
        self.last_heartbeat = msg.timestamp
        self.heartbeats += 1
        if state is NmtState.BOOT_UP:
            self.boot_ups += 1

    def handle_emcy(self, msg: can.Message) -> None:
        decoded = None if msg.is_remote_frame else decode_emcy(msg.data)
        if decoded is None:
            self.malformed += 1
            return
        emcy = Emcy(*decoded, msg.timestamp)
        self.emcy_count += 1
        self.last_emcy = emcy
        if self.on_emcy is not None:
            self.on_emcy(emcy)

    def age(self, now: float) -> float:
        """Seconds since the last heartbeat (inf before the first)."""
        return now - self.last_heartbeat

    def counters(self) -> dict[str, int]:
        return {
            "heartbeats": self.heartbeats,
            "boot_ups": self.boot_ups,
            "emcy": self.emcy_count,
            "nmt_malformed": self.malformed,
        }

"""`ehs_loopback`: an in-process CAN bus for the simulated rig, a python-can interface.

Like python-can's `virtual` interface, every bus on a channel sees what the others send. Unlike
it, frames are handed over as they are (no deepcopy) through a lock-free SimpleQueue, which makes
a lockstep cycle several times cheaper (benchmarks/bench_run.py: "virtual" against "no-log").
Senders must not mutate a Message after sending it; the bench and the twins build a new one for
every frame.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from functools import partial
from queue import Empty, SimpleQueue
from typing import Any

import can

_channels: dict[Any, list[LoopbackBus]] = {}
_lock = threading.Lock()


def _connect(peers: list[LoopbackBus]) -> None:
    """After a bus joined or left a channel: each bus's receivers (every other bus on the
    channel, and itself with receive_own_messages), as one `put`: the receiver's queue's own
    when there is one (the simulated rig: bench and target), else one that puts to each."""
    for bus in peers:
        puts = tuple(p._queue.put for p in peers if p is not bus or bus._own)
        bus._put = puts[0] if len(puts) == 1 else partial(_put_each, puts)


def _put_each(puts: tuple[Callable[[can.Message], None], ...], msg: can.Message) -> None:
    for put in puts:
        put(msg)


_drop: Callable[[can.Message], None] = partial(_put_each, ())  # no receiver (yet)


class LoopbackBus(can.BusABC):
    """One node's view of an in-process bus; thread-safe, so a twin may serve it from a thread."""

    def __init__(self, channel: Any = "ehs-sim", receive_own_messages: bool = False, **kwargs: Any):
        super().__init__(channel=channel, **kwargs)
        self.channel_info = f"ehs loopback channel {channel}"
        self._own = receive_own_messages
        self._queue: SimpleQueue[can.Message] = SimpleQueue()
        self._open = True
        self._put: Callable[[can.Message], None] = _drop  # to the receivers' queues
        with _lock:
            self._peers = _channels.setdefault(channel, [])
            self._peers.append(self)
            _connect(self._peers)
        self._channel_id = channel

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        if not self._open:
            raise can.CanOperationError("Cannot send on a closed bus")
        self._put(msg)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        """As BusABC.recv; without filters it skips the base class's per-frame bookkeeping
        (filter matching, a logging call), which is a third of a lockstep cycle's bus cost."""
        if self._filters:
            return super().recv(timeout)
        q = self._queue
        if timeout == 0:
            return None if q.empty() else q.get_nowait()
        try:
            return q.get(timeout=timeout)
        except Empty:
            return None

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        q = self._queue
        if timeout == 0:
            return (None if q.empty() else q.get_nowait()), False
        try:
            return q.get(timeout=timeout), False
        except Empty:
            return None, False

    def shutdown(self) -> None:
        if self._open:
            self._open = False
            with _lock:
                self._peers.remove(self)
                _connect(self._peers)
                if not self._peers:
                    _channels.pop(self._channel_id, None)
        super().shutdown()

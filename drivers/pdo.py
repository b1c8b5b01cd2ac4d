"""Bookkeeping shared by every client of a device's TPDO: freshness, counters, malformed frames."""

from __future__ import annotations

import can

from drivers.protocol import next_counter


class TpdoClient:
    """Receives one device's TPDO each cycle; subclasses decode the payload in `_accept`.

    Never raises on the hot path: a frame of the wrong length, a remote frame or a payload that
    `_accept` rejects is counted as malformed; the last rolling-counter byte is checked for gaps.
    """

    length: int = 0  # expected DLC

    def __init__(self, cob_id: int) -> None:
        self.cob_id = cob_id
        self.counter = -1
        self.fresh = False  # a valid frame arrived this cycle
        self.stale_cycles = 0  # consecutive cycles without one
        self.frames = 0
        self.malformed = 0
        self.counter_gaps = 0
        self.duplicates = 0  # more than one frame in a cycle, or a repeated counter
        self.faults = 0  # frames whose status says the sample is not valid

    def begin_cycle(self) -> None:
        self.fresh = False

    def end_cycle(self) -> None:
        self.stale_cycles = 0 if self.fresh else self.stale_cycles + 1

    def handle(self, msg: can.Message) -> None:
        data = msg.data
        if msg.dlc != self.length or len(data) != self.length or msg.is_remote_frame:
            self.malformed += 1
            return
        accepted = self._accept(data)
        if accepted is False:
            self.malformed += 1
            return
        counter = data[-1]
        if self.fresh or counter == self.counter:  # a second frame this cycle, or a repeat
            self.duplicates += 1
        elif self.counter >= 0 and counter != next_counter(self.counter):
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

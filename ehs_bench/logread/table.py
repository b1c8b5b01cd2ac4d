"""Per-signal arrays filled a block (one chunk's messages) at a time.

A /bench/cycle or /bench/timing message is a JSON object of numbers and one level of groups
(`{"t": .., "measurement": {"position_m": ..}}`); its fields flatten to `group.field`. A block
of messages of one layout becomes one float array in one `np.array` call, then its columns go
into preallocated (or doubling) per-field arrays of the first message's kinds.
"""

from __future__ import annotations

from collections.abc import Collection
from typing import Any

import numpy as np


def _row(msg: dict[str, Any]) -> list[Any]:
    out: list[Any] = []
    for v in msg.values():
        if v.__class__ is dict:
            out.extend(v.values())
        else:
            out.append(v)
    return out


def _names(msg: dict[str, Any]) -> list[str]:
    out: list[str] = []
    for k, v in msg.items():
        if isinstance(v, dict):
            out.extend(f"{k}.{sub}" for sub in v)
        else:
            out.append(k)
    return out


def _kind(value: Any) -> type:
    if isinstance(value, bool):
        return bool
    return np.int64 if isinstance(value, int) else np.float64


class Table:
    """Columns filled a block (one chunk's messages) at a time."""

    def __init__(self, capacity: int | None, keep: Collection[str] | None) -> None:
        self.capacity = capacity  # exact, when the summary gives the count
        self.keep = keep
        self.names: list[str] | None = None  # every field of a message, flattened
        self.kept: list[str] = []  # the fields kept, in the order of a block's columns
        self.picks: list[tuple[str, str | None]] = []  # (key, sub-key) of each kept field
        self.cols: dict[str, np.ndarray] = {}
        self.n = 0

    def _start(self, first: dict[str, Any]) -> None:
        self.names = _names(first)
        kinds = dict(zip(self.names, map(_kind, _row(first)), strict=True))
        for name in self.names:
            group, _, sub = name.partition(".")
            if self.keep is None or name in self.keep or group in self.keep or name == "t":
                self.kept.append(name)
                self.picks.append((group, sub or None))
                self.cols[name] = np.empty(self.capacity or 1024, kinds[name])

    def _block(self, msgs: list[dict[str, Any]]) -> np.ndarray | None:
        """The kept fields of every message as a float array, or None if the messages are
        not all of the first one's layout."""
        if _names(msgs[0]) != self.names:
            return None
        try:
            if len(self.kept) == len(self.names):
                rows = [_row(m) for m in msgs]
            else:  # a few fields: pick them, do not flatten the rest
                picks = self.picks
                rows = [[m[g] if k is None else m[g][k] for g, k in picks] for m in msgs]
            block = np.array(rows, dtype=float)
        except (ValueError, TypeError, KeyError):  # ragged: a message with other fields
            return None
        return block if block.ndim == 2 and block.shape[1] == len(self.kept) else None

    def add(self, msgs: list[dict[str, Any]], t_range: tuple[float, float] | None) -> None:
        if not msgs:
            return
        if self.names is None:
            self._start(msgs[0])
        block = self._block(msgs)
        if block is None:  # not one layout: field by field, by name (slow, never for ours)
            block = np.array(
                [[_flat(m).get(name, np.nan) for name in self.kept] for m in msgs], dtype=float
            )
        if t_range is not None:
            t = block[:, self.kept.index("t")]
            block = block[(t >= t_range[0]) & (t <= t_range[1])]
        k = len(block)
        if not k:
            return
        rows = block.T.copy()  # one copy, then a contiguous row per column
        need = self.n + k
        for j, name in enumerate(self.kept):
            col = self.cols[name]
            if need > len(col):
                col = self.cols[name] = np.resize(col, max(need, 2 * len(col)))
            col[self.n : need] = rows[j]
        self.n = need

    def arrays(self) -> dict[str, np.ndarray]:
        out = {}
        for name, col in self.cols.items():
            out[name] = col if len(col) == self.n else col[: self.n].copy()
            self.cols[name] = out[name]  # drop the larger buffer before the next copy
        return out


def _flat(msg: dict[str, Any]) -> dict[str, Any]:
    return dict(zip(_names(msg), _row(msg), strict=True))

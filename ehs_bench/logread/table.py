"""Per-signal arrays filled a block (one chunk's messages) at a time.

A /bench/cycle or /bench/timing message is numbers and one level of groups; its fields flatten
to `group.field`. A block of CDR messages arrives as one numpy record array (`add_records`);
a block of JSON messages (logs written before CDR) becomes one float array in one `np.array`
call (`add`). Either way its columns go into preallocated (or doubling) per-field arrays of
the first block's kinds.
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


# signals renamed since (JSON logs): plant.FL, plant.FF became ros2msg-valid names
_LEGACY = {"plant.FL": "plant.f_l", "plant.FF": "plant.f_f"}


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

    def _start(self, names: list[str], kinds: list[Any]) -> None:
        self.names = names
        for name, kind in zip(names, kinds, strict=True):
            group, _, sub = name.partition(".")
            shown = _LEGACY.get(name, name)
            keep = self.keep
            if keep is None or shown in keep or group in keep or name == "t":
                self.kept.append(name)
                self.picks.append((group, sub or None))
                self.cols[shown] = np.empty(self.capacity or 1024, kind)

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
        """JSON messages (dicts)."""
        if not msgs:
            return
        if self.names is None:
            self._start(_names(msgs[0]), [_kind(v) for v in _row(msgs[0])])
        block = self._block(msgs)
        if block is None:  # not one layout: field by field, by name (slow, never for ours)
            block = np.array(
                [[_flat(m).get(name, np.nan) for name in self.kept] for m in msgs], dtype=float
            )
        if t_range is not None:
            t = block[:, self.kept.index("t")]
            block = block[(t >= t_range[0]) & (t <= t_range[1])]
        if len(block):
            rows = block.T.copy()  # one copy, then a contiguous row per column
            self._append([rows[j] for j in range(len(self.kept))], len(block))

    def add_records(self, block: np.ndarray, t_range: tuple[float, float] | None) -> None:
        """CDR messages of one fixed layout, as one record array."""
        names = list(block.dtype.names or ())
        if self.names is None:
            self._start(names, [block.dtype[n] for n in names])
        elif names != self.names:
            raise ValueError("a block of another layout")
        if t_range is not None:
            t = block["t"]
            block = block[(t >= t_range[0]) & (t <= t_range[1])]
        if len(block):
            self._append([block[name] for name in self.kept], len(block))

    def _append(self, columns: list[np.ndarray], k: int) -> None:
        need = self.n + k
        for name, values in zip(self.kept, columns, strict=True):
            shown = _LEGACY.get(name, name)
            col = self.cols[shown]
            if need > len(col):
                col = self.cols[shown] = np.resize(col, max(need, 2 * len(col)))
            col[self.n : need] = values
        self.n = need

    def arrays(self) -> dict[str, np.ndarray]:
        out = {}
        for name, col in self.cols.items():
            out[name] = col if len(col) == self.n else col[: self.n].copy()
            self.cols[name] = out[name]  # drop the larger buffer before the next copy
        return out


def _flat(msg: dict[str, Any]) -> dict[str, Any]:
    return dict(zip(_names(msg), _row(msg), strict=True))

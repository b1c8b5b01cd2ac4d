"""EtherCAT frames built and read by hand, for the tests of the simulated segment."""

from __future__ import annotations

import struct


def frame(*datagrams: tuple[int, int, int, bytes]) -> bytes:
    """An Ethernet frame with EtherCAT datagrams (cmd, adp, ado, data), WKC 0."""
    body = b""
    for i, (cmd, adp, ado, data) in enumerate(datagrams):
        more = 0x8000 if i < len(datagrams) - 1 else 0
        body += struct.pack("<BBHHHH", cmd, i, adp, ado, len(data) | more, 0) + data + b"\0\0"
    hdr = struct.pack("<H", len(body) | 0x1000)
    return b"\xff" * 6 + b"\x01" * 6 + b"\x88\xa4" + hdr + body


def datagrams(f: bytes) -> list[tuple[int, int, bytes, int]]:
    """(cmd, adp, data, wkc) of each datagram in a returned frame."""
    out, off = [], 16
    while True:
        cmd, _, adp, _, lf, _ = struct.unpack_from("<BBHHHH", f, off)
        n = lf & 0x7FF
        out.append(
            (cmd, adp, f[off + 10 : off + 10 + n], struct.unpack_from("<H", f, off + 10 + n)[0])
        )
        off += 12 + n
        if not lf & 0x8000:
            return out

"""For the tests of the simulated EtherCAT segment: frames built and read by hand, and
tests/ethercat_netns.py run in a private network namespace."""

from __future__ import annotations

import json
import shutil
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

NETNS_SCRIPT = Path(__file__).resolve().parent / "ethercat_netns.py"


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


def in_netns(*args: str, timeout: float = 60.0, script: Path = NETNS_SCRIPT) -> dict[str, Any]:
    """`script` (tests/ethercat_netns.py) ARGS under `unshare -n`: its JSON line. Skips
    (saying why) only where pysoem is missing or the OS refuses the namespace or raw sockets."""
    pytest.importorskip("pysoem", reason="pysoem missing: pip install -e '.[ethercat]'")
    unshare = shutil.which("unshare")
    if unshare is None:
        pytest.skip("ethercat e2e NOT RUN: no unshare(1) on this machine")
    r = subprocess.run(
        [unshare, "-n", sys.executable, str(script), *args],
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    if r.returncode != 0 and "unshare" in r.stderr and "Operation not permitted" in r.stderr:
        pytest.skip(f"ethercat e2e NOT RUN: unshare -n refused: {r.stderr.strip()}")
    if r.returncode == 77:
        pytest.skip(f"ethercat e2e NOT RUN: {json.loads(r.stdout)['skip']}")
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


# -- a pysoem-shaped master for the drivers' unit tests ------------------------------------
class FakeSdoAbort(Exception):
    """pysoem.SdoError's face: the abort code."""

    def __init__(self, code: int) -> None:
        super().__init__(f"SDO abort 0x{code:08X}")
        self.abort_code = code


class FakeSlave:
    """A pysoem slave as the drivers read it; its CoE objects are its device's EDS defaults
    (canopen's reading of the file), what is written is read back."""

    def __init__(self, m, desc=None) -> None:
        self.name = m.esi.name
        self.man, self.id, self.rev = m.esi.identity()
        self.input, self.output = bytes(m.input_size), bytes(m.output_size)
        self.state, self.al_status = 0x8, 0
        self._od = desc.od() if desc is not None else None
        self._written: dict[tuple[int, int], bytes] = {}
        self.sdo_log: list[tuple[str, int, int]] = []

    def sdo_read(self, index: int, sub: int) -> bytes:
        self.sdo_log.append(("read", index, sub))
        if (index, sub) in self._written:
            return self._written[(index, sub)]
        try:
            var = self._od.get_variable(index, sub) if self._od is not None else None
        except (KeyError, TypeError):
            var = None
        if var is None:
            raise FakeSdoAbort(0x06020000)
        return var.encode_raw(var.default if var.value is None else var.value)

    def sdo_write(self, index: int, sub: int, data: bytes) -> None:
        self.sdo_log.append(("write", index, sub))
        self._written[(index, sub)] = bytes(data)


class FakeMaster:
    """pysoem's Master as EthercatRigDrivers uses it: every receive answers with the next of
    `wkcs`; a full count brings fresh inputs (each input byte the exchange's number)."""

    def __init__(self, maps, wkcs: list[int], devices=None) -> None:
        descs = devices.descriptions() if devices is not None else {}
        self.slaves = [FakeSlave(m, descs.get(m.device)) for m in maps]
        outputs = sum(1 for m in maps if m.output_size)
        self.expected_wkc = 2 * outputs + sum(1 for m in maps if m.input_size)  # SOEM's rule
        self.wkcs, self.exchanges = iter(wkcs), 0
        self.state = 0
        self.sent: list[bytes] = []

    def config_init(self) -> int:
        return len(self.slaves)

    def config_map(self) -> int:
        return sum(len(s.input) + len(s.output) for s in self.slaves)

    def state_check(self, state: int, timeout_us: int) -> int:
        return state

    def read_state(self) -> None:
        pass

    def write_state(self) -> None:
        pass

    def send_processdata(self) -> None:
        self.sent.append(b"".join(s.output for s in self.slaves))

    def receive_processdata(self, timeout_us: int) -> int:
        self.exchanges += 1
        wkc = next(self.wkcs)
        if wkc == self.expected_wkc:
            for s in self.slaves:
                s.input = bytes([self.exchanges]) * len(s.input)
        return wkc

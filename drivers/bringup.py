"""Bring-up by SDO: each device's identity checked against the rig file, its configuration
written and read back, before the bench starts the nodes (CiA 301 pre-operational: SDO works,
PDOs do not; the valve is DISABLED).

Pure over canopen SDO clients (one per device): no bus, no clock, no log here. Every exchange
is handed to `on_exchange` (the runner logs it as an event); the outcome is '' or the one line
that refuses the run.

The order: first every device's device type (0x1000) and identity (0x1018:1..3), so that no
configuration is written into a device that is not the one the rig file names (a node-id
mix-up; devices that do not answer at all are named together, so a dead link, where none
answers, is told from one missing device); then device by device the `writes` in order,
then every object of `final_values()` read back and compared (the `expects`, read-only
objects the bench relies on, included).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import can
from canopen.objectdictionary import ObjectDictionary, ObjectDictionaryError, ODVariable
from canopen.sdo import SdoAbortedError, SdoCommunicationError
from canopen.sdo.exceptions import SdoError

from drivers.description import DEVICE_TYPE, IDENTITY, Description
from drivers.sdo import SdoLink, error_text, format_value, object_text, read

Value = int | float | str | bytes
IDENTITY_NAMES = {1: "vendor-ID", 2: "product code", 3: "revision number", 4: "serial number"}


@dataclass(frozen=True)
class Exchange:
    """One SDO exchange of bring-up, as the log records it."""

    device: str
    node: int
    index: int
    sub: int
    op: str  # "read" | "write"
    value: Value | None  # read: what was found (None if nothing); write: what was sent
    ok: bool  # the exchange itself succeeded (a read of a wrong value is ok, and refused)
    abort: int | None = None  # the SDO abort code, if the device aborted
    error: str = ""  # why it failed: an abort with its text, no response
    expected: Value | None = None  # a check: what the value must be
    shown: str = ""  # the value as the message shows it (hex for unsigned)
    obj: str = ""  # the object as the message names it: 0x1017, 0x1018:2

    def message(self) -> str:
        head = f"sdo {self.op} {self.device} (node {self.node}) {self.obj}"
        if not self.ok:
            sent = f" {self.shown}" if self.op == "write" else ""
            return f"{head}{sent}: {self.error}"
        return f"{head} {'=' if self.op == 'read' else ':='} {self.shown}"

    def data(self) -> dict[str, object]:
        """The event's data: compact, JSON-safe (bytes as hex)."""
        out: dict[str, object] = {
            "device": self.device,
            "node": self.node,
            "index": self.index,
            "sub": self.sub,
            "op": self.op,
            "value": _json(self.value),
            "ok": self.ok,
        }
        if self.expected is not None:
            out["expected"] = _json(self.expected)
        if self.abort is not None:
            out["abort"] = self.abort
        if self.error:
            out["error"] = self.error
        return out


def _json(value: Value | None) -> object:
    return value.hex() if isinstance(value, bytes) else value


class Refused(Exception):
    """Bring-up refuses the run: the message is the one line naming device, node and object."""


class Silent(Refused):
    """The device did not answer an SDO request at all (`label`: the object asked for,
    `why`: the error text)."""

    def __init__(self, line: str, label: str, why: str) -> None:
        super().__init__(line)
        self.label, self.why = label, why


class _Device:
    """One device's SDO exchanges, each reported, each failure a Refused naming the object."""

    def __init__(
        self,
        desc: Description,
        sdo: SdoLink,
        report: Callable[[Exchange], None],
    ) -> None:
        self.name, self.node, self.sdo, self.report = desc.name, desc.node_id, sdo, report
        self.od: ObjectDictionary = sdo.od if len(sdo.od) else desc.od()

    def label(self, index: int, sub: int, name: str) -> str:
        """An object as messages name it: '0x1017 producer heartbeat time'."""
        obj = object_text(index, sub, self.od)
        if not name:
            var = self.od.get_variable(index, sub)
            name = var.name if var is not None else ""
        return f"{obj} {name}" if name else obj

    def where(self, label: str) -> str:
        return f"bring-up: {self.name} (node {self.node}) {label}"

    def var(self, index: int, sub: int, label: str) -> ODVariable:
        var = self.od.get_variable(index, sub)
        if var is None or var.data_type not in ODVariable.STRUCT_TYPES:
            raise Refused(f"{self.where(label)}: not a numeric object of the device's EDS")
        return var

    def read(self, index: int, sub: int, label: str, expected: Value | None = None) -> Value:
        var = self.var(index, sub, label)
        try:
            value = read(self.sdo, index, sub, var)
        except (SdoError, can.CanError, ObjectDictionaryError) as exc:
            self._report("read", index, sub, None, exc, expected=expected)
            why = error_text(exc, self.sdo)
            line = f"{self.where(label)}: read: {why}"
            if isinstance(exc, SdoCommunicationError) and why.startswith("no SDO response"):
                raise Silent(line, label, why) from None
            raise Refused(line) from None
        assert isinstance(value, (int, float, str, bytes))
        shown = format_value(value, var.data_type)
        self._report("read", index, sub, value, expected=expected, shown=shown)
        return value

    def write(self, index: int, sub: int, value: int | float, label: str) -> None:
        var = self.var(index, sub, label)
        try:
            data = var.encode_raw(value)
        except (ValueError, TypeError, ObjectDictionaryError) as exc:
            raise Refused(f"{self.where(label)}: cannot encode {value!r}: {exc}") from None
        shown = format_value(value, var.data_type)
        try:
            self.sdo.download(index, sub, data)
        except (SdoError, can.CanError) as exc:
            self._report("write", index, sub, value, exc, shown=shown)
            raise Refused(
                f"{self.where(label)}: write {shown}: {error_text(exc, self.sdo)}"
            ) from None
        self._report("write", index, sub, value, shown=shown)

    def check(
        self, index: int, sub: int, label: str, expected: int | float, when: str = ""
    ) -> None:
        """Read the object and refuse a value other than `expected` (as the data type holds it:
        a REAL32 compares after rounding to single precision)."""
        var = self.var(index, sub, label)
        want = var.decode_raw(var.encode_raw(expected))
        assert isinstance(want, (int, float))  # var() took numeric types only
        found = self.read(index, sub, label, want)
        if found != want:
            t = var.data_type
            raise Refused(
                f"{self.where(label)}{when}: expected {format_value(want, t)}, "
                f"found {format_value(found, t)}"
            )

    def _report(
        self,
        op: str,
        index: int,
        sub: int,
        value: Value | None,
        exc: Exception | None = None,
        *,
        expected: Value | None = None,
        shown: str = "",
    ) -> None:
        abort = exc.code if isinstance(exc, SdoAbortedError) else None
        error = error_text(exc, self.sdo) if exc is not None else ""
        obj = object_text(index, sub, self.od)
        self.report(
            Exchange(
                self.name,
                self.node,
                index,
                sub,
                op,
                value,
                exc is None,
                abort,
                error,
                expected,
                shown,
                obj,
            )
        )


def identity_labels(od: ObjectDictionary | None = None) -> dict[tuple[int, int], str]:
    """The objects the identity check reads, as messages name them."""
    return {
        (DEVICE_TYPE, 0): f"{object_text(DEVICE_TYPE, 0, od)} device type",
        **{(IDENTITY, s): f"0x1018:{s} {IDENTITY_NAMES[s]}" for s in (1, 2, 3)},
    }


def check_identity(dev: _Device, desc: Description) -> None:
    """0x1000 and 0x1018:1..3, each that the description gives (None: not compared)."""
    labels = identity_labels(dev.od)
    ident = desc.identity
    for (index, sub), want in (
        ((DEVICE_TYPE, 0), desc.device_type),
        ((IDENTITY, 1), ident.vendor_id),
        ((IDENTITY, 2), ident.product_code),
        ((IDENTITY, 3), ident.revision),
    ):
        if want is not None:
            dev.check(index, sub, labels[index, sub], want)


def configure(dev: _Device, desc: Description) -> None:
    """The writes in order, then every final value read back."""
    for w in desc.writes:
        dev.write(w.index, w.sub, w.value, dev.label(w.index, w.sub, w.name))
    names = {(w.index, w.sub): w.name for w in (*desc.writes, *desc.expects)}
    for (index, sub), value in desc.final_values().items():
        dev.check(
            index, sub, dev.label(index, sub, names.get((index, sub), "")), value, " (read back)"
        )


def bring_up(
    devices: Sequence[Description],
    clients: Mapping[str, SdoLink],
    on_exchange: Callable[[Exchange], None] | None = None,
) -> str:
    """Check, configure and verify every device by SDO (module docstring); '' when all passed,
    else the line that refuses the run. `clients[name]` is the SDO client of device `name`
    (its object dictionary the device's EDS, or empty: then `Description.od()` types the
    values)."""
    report = on_exchange if on_exchange is not None else _ignore
    devs = [_Device(d, clients[d.name], report) for d in devices]
    silent: list[tuple[_Device, Silent]] = []
    try:
        for dev, desc in zip(devs, devices, strict=True):
            try:
                check_identity(dev, desc)
            except Silent as exc:  # look at the others: one dead device, or a dead link?
                silent.append((dev, exc))
        if len(silent) == 1:
            return str(silent[0][1])
        if silent:
            names = ", ".join(f"{d.name} (node {d.node})" for d, _ in silent)
            first = silent[0][1]
            return f"bring-up: {names}: read of {first.label}: {first.why}"
        for dev, desc in zip(devs, devices, strict=True):
            configure(dev, desc)
    except Refused as exc:
        return str(exc)
    return ""


def _ignore(_: Exchange) -> None:
    pass

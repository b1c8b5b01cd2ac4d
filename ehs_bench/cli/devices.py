"""`ehs-bench devices`: scan the rig's bus and list the nodes found, with their identity, NMT
state and whether each is the device the rig file names. No NMT command, no SYNC, no setpoint:
the nodes stay as they are (after power-up: PRE-OPERATIONAL, the valve DISABLED)."""

from __future__ import annotations

import argparse
import json
from typing import Any

import can
from canopen.objectdictionary import ObjectDictionary, ObjectDictionaryError
from canopen.sdo.exceptions import SdoError

from drivers.bringup import identity_labels
from drivers.description import Description
from drivers.ethercat import CoeSdo, state_name
from drivers.protocol import NmtState
from drivers.sdo import BusNetwork, NodeSeen, SdoLink, error_text, read, scan
from ehs_bench.bench import ethercat_segment, rig_link
from ehs_bench.cli.common import EXIT_OK
from ehs_bench.config import Rig, load_rig
from ehs_bench.core.errors import ConfigError

EXIT_DIFFERENT = 1  # a rig device missing or not the one the rig file names
IDENTITY_OBJECTS = ((0x1000, 0), (0x1018, 1), (0x1018, 2), (0x1018, 3), (0x1018, 4))
IDENTITY_SII = ("vendor", "product", "revision")  # SII words 0x08, 0x0A, 0x0C
KEYS = ("device_type", "vendor_id", "product_code", "revision", "serial")
NMT_NAMES = {
    NmtState.BOOT_UP: "PRE-OPERATIONAL (boot-up)",  # a node boots into PRE-OPERATIONAL
    NmtState.STOPPED: "STOPPED",
    NmtState.OPERATIONAL: "OPERATIONAL",
    NmtState.PRE_OPERATIONAL: "PRE-OPERATIONAL",
}


def nmt_text(state: int | None) -> str:
    if state is None:
        return "no heartbeat heard"
    try:
        return NMT_NAMES[NmtState(state)]
    except ValueError:
        return f"unknown NMT state 0x{state:02X}"


def _read_identity(sdo: SdoLink) -> tuple[dict[str, int | None], list[str]]:
    """0x1000 and 0x1018:1..4 by SDO; an object the node does not give is None (and why)."""
    values: dict[str, int | None] = {}
    errors = []
    labels = identity_labels()
    for key, (index, sub) in zip(KEYS, IDENTITY_OBJECTS, strict=True):
        try:
            value = read(sdo, index, sub)
        except (SdoError, can.CanError, ObjectDictionaryError) as exc:
            values[key] = None
            if sub != 4:  # the serial number is optional (CiA 301)
                errors.append(
                    f"{labels.get((index, sub), f'0x{index:04X}:{sub}')}: {error_text(exc, sdo)}"
                )
            continue
        values[key] = value if isinstance(value, int) else None
    return values, errors


def _mismatches(desc: Description, found: dict[str, int | None]) -> list[str]:
    labels = identity_labels()
    expected = {
        "device_type": desc.device_type,
        "vendor_id": desc.identity.vendor_id,
        "product_code": desc.identity.product_code,
        "revision": desc.identity.revision,
    }
    out = []
    for key, (index, sub) in zip(KEYS[:4], IDENTITY_OBJECTS[:4], strict=True):
        want, got = expected[key], found[key]
        if want is None or got is None or want == got:
            continue
        out.append(f"{labels[index, sub]} expected 0x{want:08X} found 0x{got:08X}")
    return out


def survey_ethercat(rig: Rig) -> dict[str, Any]:
    """Scan an EtherCAT rig's segment (the slaves to PRE-OP, nothing else): each slave found,
    with its SII identity against its ESI's at that position, and, for a CoE slave, its
    device's 0x1000 / 0x1018 by SDO against the rig file's; what `devices` prints."""
    descriptions = rig.config.devices.descriptions()
    with ethercat_segment(rig) as drv:
        found = drv.master.config_init() or 0
        if found > 0:
            drv.master.read_state()  # the AL states they are in now (config_init's PRE-OP)
        slaves: list[dict[str, Any]] = []
        for i, s in enumerate(drv.master.slaves[: max(found, 0)]):
            mp = drv.maps[i] if i < len(drv.maps) else None
            entry: dict[str, Any] = {
                "position": i + 1,
                "name": s.name,
                "vendor_id": s.man,
                "product_code": s.id,
                "revision": s.rev,
                "state": state_name(s.state),
                "device": mp.device if mp is not None else None,
            }
            mismatches: list[str] = []
            errors: list[str] = []
            if mp is not None:
                got, want = (s.man, s.id, s.rev), mp.esi.identity()
                mismatches += [
                    f"SII {label} expected 0x{w:08X} found 0x{g:08X} ({mp.esi.source})"
                    for label, g, w in zip(
                        ("vendor", "product", "revision"), got, want, strict=True
                    )
                    if g != w
                ]
                if mp.esi.coe and not mismatches:
                    desc = descriptions[mp.device]
                    coe = CoeSdo(s, desc.od(), mp.label())
                    identity, errors = _read_identity(coe)
                    entry["coe"] = identity
                    mismatches += _mismatches(desc, identity)
                entry["ok"] = not errors and not mismatches
            entry["errors"], entry["mismatches"] = errors, mismatches
            slaves.append(entry)
    missing = [{"position": m.position, "device": m.device} for m in drv.maps[len(slaves) :]]
    bus = rig.config.bus
    return {
        "rig": rig.config.name,
        "bus": f"ethercat:{bus.ifname}",
        "simulated": rig.simulated,
        "slaves": slaves,
        "missing": missing,
        "ok": not missing and all(e.get("ok", False) for e in slaves),
    }


def ethercat_lines(s: dict[str, Any]) -> list[str]:
    n = len(s["slaves"])
    sim = " (simulated rig)" if s["simulated"] else ""
    out = [
        f"{s['rig']}: {n} slave{'s' if n != 1 else ''} on {s['bus']}{sim}",
        f"{'pos':>3}  {'slave':16}  {'vendor':10}  {'product':10}  {'revision':10}  "
        f"{'AL state':8}  {'device':16}  rig file",
    ]
    for e in s["slaves"]:
        if e["device"] is None:
            verdict = "not in the rig file (bus.slaves)"
        else:
            problems = [*e["errors"], *e["mismatches"]]
            coe = " (SII and CoE 0x1018)" if "coe" in e else " (SII)"
            verdict = "ok" + coe if e["ok"] else "MISMATCH: " + "; ".join(problems)
        out.append(
            f"{e['position']:3d}  {e['name'][:16]:16}  {_hex(e['vendor_id'])}  "
            f"{_hex(e['product_code'])}  {_hex(e['revision'])}  {e['state']:8}  "
            f"{e['device'] or '-':16}  {verdict}"
        )
    for m in s["missing"]:
        out.append(
            f"{m['position']:3d}  {'-':16}  missing: the segment ends before it ({m['device']})"
        )
    out.append(
        "every slave of the rig found and matching"
        if s["ok"]
        else "the segment and the rig file differ"
    )
    return out


def _hex(value: int | None) -> str:
    return f"{'-':10}" if value is None else f"0x{value:08X}"


def survey(rig_path: str, timeout_s: float) -> dict[str, Any]:
    """Scan the rig's bus; what `devices` prints, as one JSON-ready mapping."""
    rig = load_rig(rig_path)
    if rig.config.bus.is_ethercat:
        return survey_ethercat(rig)
    descriptions = rig.config.devices.descriptions()
    by_node = {d.node_id: d for d in descriptions.values()}
    nodes: list[dict[str, Any]] = []
    with rig_link(rig, timeout_s) as link:
        network = link.network
        assert isinstance(network, BusNetwork)  # a CAN rig (refused above otherwise)
        seen: dict[int, NodeSeen] = scan(network, timeout_s)
        for n, s in seen.items():
            desc = by_node.get(n)
            entry: dict[str, Any] = {
                "node": n,
                "device": desc.name if desc is not None else None,
                "nmt": nmt_text(s.nmt_state),
                "answered_sdo": s.answered_sdo,
            }
            errors: list[str] = []
            if s.answered_sdo:
                od = desc.od() if desc is not None else ObjectDictionary()
                found, errors = _read_identity(network.client(n, od))
            else:
                found = dict.fromkeys(KEYS)
                errors = ["no answer to the SDO scan (heartbeat only)"]
            entry |= found
            entry["errors"] = errors
            if desc is not None:
                entry["mismatches"] = _mismatches(desc, found)
                entry["ok"] = not errors and not entry["mismatches"]
            nodes.append(entry)
    missing = [
        {"device": d.name, "node": d.node_id}
        for d in descriptions.values()
        if d.node_id not in seen
    ]
    ok = not missing and all(e["ok"] for e in nodes if e["device"] is not None)
    bus = rig.config.bus
    return {
        "rig": rig.config.name,
        "bus": f"{bus.interface}:{bus.channel}",
        "simulated": rig.simulated,
        "nodes": nodes,
        "missing": missing,
        "ok": ok,
    }


HEADER = (
    f"{'node':>4}  {'device':16}  {'device type':11}  {'vendor':10}  {'product':10}  "
    f"{'revision':10}  {'serial':10}  {'NMT state':25}  rig file"
)


def lines(s: dict[str, Any]) -> list[str]:
    found = len(s["nodes"])
    sim = " (simulated rig)" if s["simulated"] else ""
    out = [f"{s['rig']}: {found} node{'s' if found != 1 else ''} on {s['bus']}{sim}", HEADER]
    for e in s["nodes"]:
        if e["device"] is not None:
            problems = [*e["errors"], *e["mismatches"]]
            verdict = "ok" if e["ok"] else "MISMATCH: " + "; ".join(problems)
        else:
            verdict = "; ".join(["not in the rig file", *e["errors"]])
        out.append(
            f"{e['node']:4d}  {e['device'] or '-':16}  {_hex(e['device_type']):11}  "
            f"{_hex(e['vendor_id'])}  {_hex(e['product_code'])}  {_hex(e['revision'])}  "
            f"{_hex(e['serial'])}  {e['nmt']:25}  {verdict}"
        )
    for m in s["missing"]:
        out.append(
            f"{m['node']:4d}  {m['device']:16}  missing: no answer to the SDO scan, no heartbeat"
        )
    out.append(
        "every device of the rig found and matching"
        if s["ok"]
        else "the bus and the rig file differ"
    )
    return out


def main(args: argparse.Namespace) -> int:
    if not args.timeout > 0:
        raise ConfigError(f"--timeout: expected a positive time in seconds, got {args.timeout:g}")
    s = survey(args.rig, args.timeout)
    if args.json:
        print(json.dumps(s))
    else:
        print("\n".join(ethercat_lines(s) if "slaves" in s else lines(s)))
    return EXIT_OK if s["ok"] else EXIT_DIFFERENT

"""`ehs-bench export`: a log's CAN frames as ASC, BLF or CSV for other CAN tools; an EtherCAT
log's process-data exchanges as pcap (for Wireshark) or CSV."""

from __future__ import annotations

import argparse

from ehs_bench.cli.common import EXIT_CONFIG, EXIT_OK, fail
from ehs_bench.export import ETHERCAT_FORMATS, FORMATS, export, export_ethercat, link_of
from ehs_bench.logread import LogError

_KNOWN = sorted({*FORMATS, *ETHERCAT_FORMATS})


def main(args: argparse.Namespace) -> int:

    fmt = args.format or args.out.suffix.lower().lstrip(".")
    if fmt not in _KNOWN:
        return fail(
            EXIT_CONFIG,
            f"--format: {args.out} has no known suffix; give --format {'|'.join(_KNOWN)}",
        )
    try:
        if link_of(args.log) == "ethercat":
            ecat = export_ethercat(args.log, fmt, args.out, force=args.force, dbc=args.dbc)
            print(
                f"wrote {ecat.exchanges} exchanges ({ecat.lost} lost, {ecat.wrong_wkc} with a "
                f"wrong working counter) to {args.out}"
                + (f" as {ecat.packets} frames" if ecat.format == "pcap" else "")
            )
            return EXIT_OK
        result = export(args.log, fmt, args.out, force=args.force, dbc=args.dbc)
    except LogError as exc:
        return fail(EXIT_CONFIG, str(exc))
    except OSError as exc:
        return fail(EXIT_CONFIG, f"{args.out}: cannot write: {exc.strerror or exc}")
    through = "" if result.decoded is None else f", {result.decoded} decoded through {args.dbc}"
    print(f"wrote {result.frames} frames ({result.rx} rx, {result.tx} tx) to {args.out}{through}")
    return EXIT_OK

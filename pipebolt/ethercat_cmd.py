"""`pipebolt ethercat scan --ifname IF [--json]`: the slaves on a bus, real or virtual.

Lists position, name, vendor_id, product_code, revision and AL state of every slave that
answers (config_init only: no mapping, no state change beyond PRE-OP).
"""

from __future__ import annotations

import argparse
import json
import sys

from controller.errors import BackendError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("ethercat", help="EtherCAT bus tools (scan)")
    tools = p.add_subparsers(dest="tool", required=True, metavar="TOOL")
    scan = tools.add_parser("scan", help="list the slaves on a bus")
    scan.add_argument("--ifname", required=True, help="network interface of the bus")
    scan.add_argument("--json", action="store_true", help="one JSON document on stdout")
    scan.set_defaults(func=run_scan)


def scan(ifname: str) -> list[dict]:
    from backends.ethercat import bringup

    m = bringup.open_master(ifname)
    try:
        bringup.discover(m, ifname)
        return [s.as_dict() for s in bringup.slave_infos(m)]
    finally:
        m.close()


def run_scan(args: argparse.Namespace) -> int:
    try:
        slaves = scan(args.ifname)
    except BackendError as exc:
        print(f"pipebolt ethercat scan: {exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps({"interface": args.ifname, "slaves": slaves}, indent=2))
        return 0
    cols = ("position", "name", "vendor_id", "product_code", "revision", "state")
    rows = [[str(s[c]) for c in cols] for s in slaves]
    widths = [max(len(c), *(len(r[i]) for r in rows)) for i, c in enumerate(cols)]
    print("  ".join(c.ljust(w) for c, w in zip(cols, widths, strict=True)).rstrip())
    for r in rows:
        print("  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)).rstrip())
    print(f"{len(slaves)} slaves on {args.ifname}")
    return 0

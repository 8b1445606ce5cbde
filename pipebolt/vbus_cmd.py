"""`pipebolt vbus up|down|status|fault`: the virtual EtherCAT bus on a veth pair.

`up` creates the pair <name>-m (the master's end) / <name>-s (the emulator's end), starts
`python -m backends.vbus` detached on <name>-s, waits until it reports ready and a broadcast
read of register 0x0000 from <name>-m counts 7 slaves, and prints `interface: <name>-m` as its
last line. State (pid, control socket, log) lives in /run/pipebolt-vbus/<name>/; creating
interfaces needs root (CAP_NET_ADMIN) and the emulator's raw socket CAP_NET_RAW.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .vbus_emulator import down, fault, status, up
from .vbus_pair import DEFAULT_NAME, Pair, VbusError

__all__ = ["Pair", "VbusError", "down", "fault", "register", "status", "up"]

FAULT_KINDS = [
    "drop_frames",
    "wkc_short",
    "leave_op",
    "drive_fault",
    "sensor_status",
    "sensor_stall",
    "following_error",
    "gripper_stuck",
    "clear",
]


def register(sub) -> None:
    from .cell_options import add_cell_options

    p = sub.add_parser(
        "vbus", help="the virtual EtherCAT bus (emulated drives, F/T sensor, gripper I/O)"
    )
    vsub = p.add_subparsers(dest="vbus_command", required=True, metavar="ACTION")

    def named(parser):
        parser.add_argument(
            "--name", default=DEFAULT_NAME, help=f"pair prefix (default {DEFAULT_NAME})"
        )
        return parser

    u = named(vsub.add_parser("up", help="create the pair, start the emulator, print the iface"))
    add_cell_options(u)
    u.add_argument("--ethercat-config", type=Path, default=None, help="ethercat.toml")
    u.add_argument(
        "--sm-watchdog-ms",
        type=float,
        default=None,
        help="the slaves' power-on SM watchdog [ms], 0 = off (default 100, as a real ESC)",
    )
    u.set_defaults(func=_run_up)
    d = named(vsub.add_parser("down", help="stop the emulator and remove the pair"))
    d.set_defaults(func=_run_down)
    s = named(vsub.add_parser("status", help="pair, emulator, frames served, faults active"))
    s.add_argument("--json", action="store_true", help="machine-readable output")
    s.set_defaults(func=_run_status)
    from backends.vbus.control import SIGNATURES

    kinds = "\n".join(
        f"  {k} {' '.join(n if i < len(n_) - opt else f'[{n}]' for i, n in enumerate(n_))}"
        for k, (n_, opt) in SIGNATURES.items()
    )
    f = named(
        vsub.add_parser(
            "fault",
            help="inject a fault into the running emulator",
            formatter_class=argparse.RawDescriptionHelpFormatter,
            epilog=f"kinds (SLAVE = ring position 1..9, numbers decimal or 0x hex):\n{kinds}\n"
            "  clear",
        )
    )
    f.add_argument("kind", choices=FAULT_KINDS, metavar="KIND", help=", ".join(FAULT_KINDS))
    f.add_argument("args", nargs="*", help="SLAVE (ring position 1..9), CODE, BITS, N, ...")
    f.set_defaults(func=_run_fault)


def _emulator_args(args) -> list[str]:
    out: list[str] = []
    if args.seed is not None:
        out += ["--seed", str(args.seed)]
    if args.hole_offset is not None:
        out += ["--hole-offset", f"{args.hole_offset[0]},{args.hole_offset[1]}"]
    if args.tilt_deg is not None:
        out += ["--tilt-deg", str(args.tilt_deg)]
    if args.fault is not None:
        out += ["--fault", args.fault]
    if args.sm_watchdog_ms is not None:
        out += ["--sm-watchdog-ms", str(args.sm_watchdog_ms)]
    if args.ethercat_config is not None:
        out += ["--ethercat-config", str(args.ethercat_config.resolve())]
    return out


def _guard(fn):
    def run(args) -> int:
        try:
            return fn(args)
        except VbusError as exc:
            print(f"pipebolt vbus: {exc}", file=sys.stderr)
            return 1

    return run


@_guard
def _run_up(args) -> int:
    from backends.sim.injection import INJECTED

    if args.fault in INJECTED or args.fault_at is not None or args.fault_delay is not None:
        raise VbusError(
            f"--fault {args.fault} / --fault-at / --fault-delay: the simulator's injected sensor, "
            "drive and loop faults follow the controller's phase, which the emulator cannot see; "
            "on the bus inject them at run time with `pipebolt vbus fault KIND` "
            "(sensor_stall, sensor_status, following_error, drive_fault, leave_op, drop_frames)"
        )
    up(Pair(args.name), _emulator_args(args))
    return 0


@_guard
def _run_down(args) -> int:
    down(Pair(args.name))
    return 0


@_guard
def _run_status(args) -> int:
    st = status(Pair(args.name))
    if args.json:
        print(json.dumps(st, indent=2))
        return 0
    print(
        f"vbus {st['name']!r}: pair {st['interface']}/{st['emulator_interface']} "
        f"{'present' if st['pair_present'] else 'absent'}"
    )
    if st["emulator_alive"]:
        print(
            f"emulator: pid {st['emulator_pid']}, cycle {st.get('cycle')}, "
            f"frames {st.get('frames')}, LRW {st.get('lrw_frames')}"
        )
        print(f"faults active: {', '.join(st.get('faults_active') or []) or 'none'}")
    else:
        print("emulator: not running")
    return 0 if st["emulator_alive"] and st["pair_present"] else 3


@_guard
def _run_fault(args) -> int:
    reply = fault(Pair(args.name), args.kind, args.args)
    if not reply.get("ok"):
        print(f"pipebolt vbus fault: {reply.get('error')}", file=sys.stderr)
        return 1
    print(f"applied: {reply['applied']} (event {reply.get('event', '-')})")
    return 0

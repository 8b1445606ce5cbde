"""`python -m backends.vbus --ifname IF [--seed N] [--hole-offset X,Y] [--tilt-deg D]
[--fault K] [--control PATH]`: run the virtual EtherCAT bus on IF (one end of a veth pair)
until SIGTERM. `pipebolt vbus up` starts it detached; this is the foreground form."""

from __future__ import annotations

import argparse
import socket
import sys
from pathlib import Path

from controller.errors import PipeboltError


def build_parser() -> argparse.ArgumentParser:
    from pipebolt.cell_options import add_cell_options
    from pipebolt.settings import DEFAULT_CONFIG

    p = argparse.ArgumentParser(
        prog="python -m backends.vbus",
        description="Virtual EtherCAT bus: 6 CiA 402 drives, 1 ATI Axia80 and the gripper's "
        "EL2008 / EL1008 (as config/ethercat.toml lists them) on the simulator.",
    )
    p.add_argument("--ifname", required=True, help="interface to serve (the emulator's veth end)")
    add_cell_options(p)
    p.add_argument("--control", type=Path, default=None, help="control socket path (unix)")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="pipebolt.toml")
    p.add_argument(
        "--ethercat-config", type=Path, default=None, help="ethercat.toml (default: config/)"
    )
    p.add_argument(
        "--counts-per-force",
        type=int,
        default=1_000_000,
        help="Axia80 0x2021:37 [counts/N]",
    )
    p.add_argument(
        "--counts-per-torque",
        type=int,
        default=1_000_000,
        help="Axia80 0x2021:38 [counts/(N*m)]",
    )
    p.add_argument(
        "--sm-watchdog-ms",
        type=float,
        default=100.0,
        help="the slaves' power-on SM watchdog [ms], 0 = off (a real ESC: 100 ms)",
    )
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    from backends.ethercat.config import load_ethercat_config

    from .plant import SensorCalibration, app_config
    from .server import build_emulator

    if args.ifname not in {name for _, name in socket.if_nameindex()}:
        print(f"vbus: interface {args.ifname!r} does not exist", file=sys.stderr)
        return 2
    try:
        app = app_config(
            args.config,
            seed=args.seed,
            hole_offset_mm=args.hole_offset,
            tilt_deg=args.tilt_deg,
            fault=args.fault,
        )
        ecat = load_ethercat_config(args.ethercat_config)
        cal = SensorCalibration(args.counts_per_force, args.counts_per_torque)
        emu = build_emulator(args.ifname, app, ecat, cal, args.control, args.sm_watchdog_ms)
    except (PipeboltError, ValueError) as exc:
        print(f"vbus: {exc}", file=sys.stderr)
        return 2
    except PermissionError as exc:
        print(
            f"vbus: cannot open a raw socket on {args.ifname} ({exc}); it needs root or "
            "CAP_NET_RAW (e.g. sudo setcap cap_net_raw,cap_net_admin+ep on the python binary)",
            file=sys.stderr,
        )
        return 2
    emu.run()
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""`pipebolt vbus up|down|status|fault`: the virtual EtherCAT bus on a veth pair.

`up` creates the pair <name>-m (the master's end) / <name>-s (the emulator's end), starts
`python -m backends.vbus` detached on <name>-s, waits until it reports ready and a broadcast
read of register 0x0000 from <name>-m counts 7 slaves, and prints `interface: <name>-m` as its
last line. State (pid, control socket, log) lives in /run/pipebolt-vbus/<name>/; creating
interfaces needs root (CAP_NET_ADMIN) and the emulator's raw socket CAP_NET_RAW.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from . import REPO_ROOT

STATE_ROOT = Path("/run/pipebolt-vbus")
DEFAULT_NAME = "pbvbus"
NAME_RE = re.compile(r"^[a-z][a-z0-9_]{0,12}$")  # + "-m" fits IFNAMSIZ (15)
EXPECTED_SLAVES = 7
READY_TIMEOUT_S = 60.0
FAULT_KINDS = [
    "drop_frames",
    "wkc_short",
    "leave_op",
    "drive_fault",
    "sensor_status",
    "sensor_stall",
    "following_error",
    "clear",
]


class VbusError(RuntimeError):
    """A vbus command that cannot be done; the message says why and what to do."""


# ---- names and state -------------------------------------------------------------------------
class Pair:
    def __init__(self, name: str):
        if not NAME_RE.match(name):
            raise VbusError(
                f"--name {name!r}: use 1-13 characters a-z, 0-9, _ starting with a letter "
                f"(interface names are <name>-m and <name>-s, at most 15 characters)"
            )
        self.name = name
        self.master = f"{name}-m"
        self.slave = f"{name}-s"
        self.dir = STATE_ROOT / name
        self.pid_file = self.dir / "pid"
        self.control = self.dir / "control.sock"
        self.log = self.dir / "emulator.log"
        self.meta = self.dir / "meta.json"

    def exists(self) -> bool:
        return _iface_exists(self.master) or _iface_exists(self.slave)

    def pid(self) -> int | None:
        try:
            pid = int(self.pid_file.read_text())
        except (FileNotFoundError, ValueError):
            return None
        return pid if _alive(pid) else None


def _iface_exists(name: str) -> bool:
    return Path("/sys/class/net", name).exists()


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # a zombie child of ours (tests) counts as gone
    try:
        return Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"
    except (FileNotFoundError, IndexError):
        return False


def _need_root(what: str) -> None:
    if os.geteuid() != 0:
        raise VbusError(
            f"{what} needs root (CAP_NET_ADMIN to create the veth pair, CAP_NET_RAW for the "
            f"emulator's raw socket, and {STATE_ROOT} for its state); run it with sudo"
        )


def _ip(*args: str) -> None:
    r = subprocess.run(["ip", *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise VbusError(f"`ip {' '.join(args)}` failed: {r.stderr.strip()}")


def _no_ipv6(iface: str) -> None:
    """No router solicitations / MLD reports on the bus (quietly skipped if not possible)."""
    with contextlib.suppress(OSError):
        Path(f"/proc/sys/net/ipv6/conf/{iface}/disable_ipv6").write_text("1")


# ---- the bus probe ---------------------------------------------------------------------------
def count_slaves(iface: str, timeout_s: float = 0.2) -> int:
    """Broadcast-read register 0x0000 from `iface`; returns the working counter (slaves), or
    -1 if no reply came (as SOEM's config_init does)."""
    from backends.vbus import frame

    out = frame.build([(frame.Cmd.BRD, 0, 0x0000, 2)], idx=0x5A)
    with socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(frame.ETHERTYPE)) as s:
        s.bind((iface, frame.ETHERTYPE))
        s.settimeout(timeout_s)
        s.send(out)
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                reply = s.recv(2048)
            except TimeoutError:
                break
            try:
                dgs = frame.parse(reply)
            except frame.FrameError:
                continue
            wkc = frame.wkc_of(reply, dgs[0])
            if dgs[0].idx == 0x5A and dgs[0].cmd == frame.Cmd.BRD and wkc > 0:
                return wkc
    return -1


# ---- up / down / status / fault --------------------------------------------------------------
def up(pair: Pair, emulator_args: list[str], log=sys.stdout) -> str:
    _need_root("pipebolt vbus up")
    pid = pair.pid()
    if pid is not None:
        raise VbusError(
            f"vbus {pair.name!r} is already up (emulator pid {pid}, interface {pair.master}); "
            f"`pipebolt vbus down --name {pair.name}` first, or pick another --name"
        )
    if pair.exists():
        print(f"removing a stale pair {pair.master}/{pair.slave} (no emulator)", file=log)
        down(pair, log=None)
    pair.dir.mkdir(parents=True, exist_ok=True)
    _ip("link", "add", pair.master, "type", "veth", "peer", "name", pair.slave)
    try:
        for iface in (pair.master, pair.slave):
            _no_ipv6(iface)
            _ip("link", "set", iface, "up")
        _start_emulator(pair, emulator_args)
        _wait_ready(pair)
    except BaseException:
        down(pair, log=None)
        raise
    pair.meta.write_text(
        json.dumps({"master": pair.master, "slave": pair.slave, "args": emulator_args})
    )
    print(
        f"vbus {pair.name!r}: emulator pid {pair.pid()} on {pair.slave}, log {pair.log}", file=log
    )
    print(f"interface: {pair.master}", file=log)
    return pair.master


def _start_emulator(pair: Pair, emulator_args: list[str]) -> None:
    cmd = [
        sys.executable,
        "-m",
        "backends.vbus",
        "--ifname",
        pair.slave,
        "--control",
        str(pair.control),
        *emulator_args,
    ]
    with open(pair.log, "ab") as logf:
        proc = subprocess.Popen(
            cmd,
            cwd=REPO_ROOT,
            stdin=subprocess.DEVNULL,
            stdout=logf,
            stderr=subprocess.STDOUT,
            start_new_session=True,
        )
    pair.pid_file.write_text(str(proc.pid))
    pair._proc = proc  # type: ignore[attr-defined]  # reaped in _wait_ready if it dies


def _wait_ready(pair: Pair) -> None:
    from backends.vbus.control import request

    proc = pair._proc  # type: ignore[attr-defined]
    deadline = time.monotonic() + READY_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise VbusError(f"the emulator exited with code {proc.returncode}:\n{_tail(pair.log)}")
        try:
            if request(pair.control, "ping", timeout_s=1.0).get("ready"):
                break
        except (OSError, ValueError):
            pass
        time.sleep(0.1)
    else:
        raise VbusError(
            f"the emulator did not report ready in {READY_TIMEOUT_S:.0f} s:\n{_tail(pair.log)}"
        )
    n = -1
    for _ in range(20):
        n = count_slaves(pair.master)
        if n == EXPECTED_SLAVES:
            return
        time.sleep(0.1)
    raise VbusError(
        f"the bus on {pair.master} answered a broadcast read with {n} slaves, expected "
        f"{EXPECTED_SLAVES}:\n{_tail(pair.log)}"
    )


def _tail(path: Path, n: int = 15) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except FileNotFoundError:
        return "(no log)"


def down(pair: Pair, log=sys.stdout) -> bool:
    """Stop the emulator and remove the pair; returns whether anything was there."""
    _need_root("pipebolt vbus down")
    found = False
    pid = pair.pid()
    if pid is not None:
        found = True
        os.kill(pid, signal.SIGTERM)
        for _ in range(50):
            if not _alive(pid):
                break
            time.sleep(0.1)
        else:
            os.kill(pid, signal.SIGKILL)
    proc = getattr(pair, "_proc", None)
    if proc is not None:
        proc.wait(timeout=5)
    if pair.exists():
        found = True
        if _iface_exists(pair.master):
            _ip("link", "del", pair.master)  # takes the peer with it
        elif _iface_exists(pair.slave):
            _ip("link", "del", pair.slave)
    if pair.dir.exists():
        shutil.rmtree(pair.dir, ignore_errors=True)
    if log is not None:
        print(f"vbus {pair.name!r} " + ("stopped and removed" if found else "was not up"), file=log)
    return found


def status(pair: Pair) -> dict:
    from backends.vbus.control import request

    pid = pair.pid()
    out: dict = {
        "name": pair.name,
        "interface": pair.master,
        "emulator_interface": pair.slave,
        "pair_present": _iface_exists(pair.master) and _iface_exists(pair.slave),
        "emulator_pid": pid,
        "emulator_alive": pid is not None,
        "log": str(pair.log),
    }
    if pid is not None:
        try:
            st = request(pair.control, "stats", timeout_s=2.0)
            out.update(
                cycle=st["cycle"],
                frames=st["frames"],
                lrw_frames=st["lrw"],
                dropped=st["net"].get("dropped"),
                faults_active=st["active"],
                drives=st["drives"],
                events=st["events"],
            )
        except (OSError, ValueError, KeyError) as exc:
            out["control_error"] = str(exc)
    return out


def fault(pair: Pair, kind: str, args: list[str]) -> dict:
    from backends.vbus.control import request

    if pair.pid() is None:
        raise VbusError(f"vbus {pair.name!r} is not up; `pipebolt vbus up --name {pair.name}`")
    return request(pair.control, kind, *args)


# ---- argparse -------------------------------------------------------------------------------
def register(sub) -> None:
    from .cell_options import add_cell_options

    p = sub.add_parser("vbus", help="the virtual EtherCAT bus (emulated drives + F/T sensor)")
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
            epilog=f"kinds (SLAVE = ring position 1..7, numbers decimal or 0x hex):\n{kinds}\n"
            "  clear",
        )
    )
    f.add_argument("kind", choices=FAULT_KINDS, metavar="KIND", help=", ".join(FAULT_KINDS))
    f.add_argument("args", nargs="*", help="SLAVE (ring position 1..7), CODE, BITS, N, ...")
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

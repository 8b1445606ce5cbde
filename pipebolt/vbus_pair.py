"""The veth pair of a virtual EtherCAT bus: its names, its state folder, creating and removing it.

<name>-m is the master's end, <name>-s the emulator's; state (pid, control socket, log) lives in
/run/pipebolt-vbus/<name>/. Creating interfaces needs root (CAP_NET_ADMIN).
"""

from __future__ import annotations

import contextlib
import os
import re
import subprocess
from pathlib import Path

STATE_ROOT = Path("/run/pipebolt-vbus")
DEFAULT_NAME = "pbvbus"
NAME_RE = re.compile(r"^[a-z][a-z0-9_]{0,12}$")  # + "-m" fits IFNAMSIZ (15)


class VbusError(RuntimeError):
    """A vbus command that cannot be done; the message says why and what to do."""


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


def create_pair(pair: Pair) -> None:
    """Add the veth pair, IPv6 off, both ends up (raises VbusError with ip's message)."""
    _ip("link", "add", pair.master, "type", "veth", "peer", "name", pair.slave)
    for iface in (pair.master, pair.slave):
        _no_ipv6(iface)
        _ip("link", "set", iface, "up")


def remove_pair(pair: Pair) -> None:
    """Delete whichever end is left (deleting one end takes its peer with it)."""
    if _iface_exists(pair.master):
        _ip("link", "del", pair.master)
    elif _iface_exists(pair.slave):
        _ip("link", "del", pair.slave)

"""`pipebolt vbus up|down|status|fault` as functions: the emulator process on a veth pair.

`up` creates the pair, starts `python -m backends.vbus` detached on <name>-s, waits until it
reports ready and a broadcast read of register 0x0000 from <name>-m counts the slaves it
serves (9 with config/ethercat.toml: 6 drives, the Axia80, the gripper's 2 terminals). The
emulator's raw socket needs CAP_NET_RAW.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

from . import REPO_ROOT
from .vbus_pair import (
    Pair,
    VbusError,
    _alive,
    _iface_exists,
    _need_root,
    create_pair,
    remove_pair,
)

READY_TIMEOUT_S = 60.0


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
    try:
        create_pair(pair)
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
    expected = -1  # the slaves the emulator says it serves
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise VbusError(f"the emulator exited with code {proc.returncode}:\n{_tail(pair.log)}")
        try:
            ping = request(pair.control, "ping", timeout_s=1.0)
            if ping.get("ready"):
                expected = int(ping["slaves"])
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
        if n == expected:
            return
        time.sleep(0.1)
    raise VbusError(
        f"the bus on {pair.master} answered a broadcast read with {n} slaves, expected "
        f"{expected}:\n{_tail(pair.log)}"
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
        remove_pair(pair)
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

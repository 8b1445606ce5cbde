"""Fault injection into the running emulator, its bookkeeping, and the control socket.

Commands (one JSON object per line on a unix socket, answered with one JSON line)::

    {"cmd": "drop_frames", "args": [N]}              the next N replies are not sent
    {"cmd": "wkc_short", "args": [SLAVE, CYCLES]}    that slave skips its logical access
    {"cmd": "leave_op", "args": [SLAVE, AL_CODE?]}   SAFE-OP+ERROR, code default 0x001B
    {"cmd": "drive_fault", "args": [SLAVE, CODE]}    fault bit + 0x603F code + emergency
    {"cmd": "sensor_status", "args": [BITS]}         bits ORed into the Axia80 status (0 = off)
    {"cmd": "sensor_stall", "args": []}              the sample counter (and data) freeze
    {"cmd": "following_error", "args": [SLAVE, COUNTS]}   the motor lags the target
    {"cmd": "gripper_stuck", "args": []}             the gripper's jaws stop following the
                                                     valve (its closed sensor never changes)
    {"cmd": "clear"} | {"cmd": "stats"} | {"cmd": "ping"}
    {"cmd": "trace"}     the drives' controlwords and targets of the last 64 frames

SLAVE is the SOEM ring position (1..9 with the gripper's terminals); numbers may be strings
("0x2310"). Answers: {"ok": true, "applied": "<what was done>", "event": id} or
{"ok": false, "error": "..."}.

Bookkeeping (`stats`): per injected fault, the bus cycle (LRW frame number) whose reply first
shows it (`visible_cycle`), and the first later frame whose outputs show the master's reaction
(`reaction_cycle`: a drive controlword of quick stop or disable voltage, or all drive targets
frozen while they were moving). `cycles_to_reaction` = reaction - visible: 1 is the fastest a
master can react (it sees the fault in frame v and answers in frame v + 1).
"""

from __future__ import annotations

import collections
import contextlib
import json
import socketserver
import threading
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from .axia80 import Axia80
from .cia402_drive import Cia402Drive, State

ERROR_STATES = (State.FAULT_REACTION_ACTIVE, State.FAULT)


class ControlError(ValueError):
    """A control command that cannot be applied; the message says what is allowed."""


@dataclass
class FaultEvent:
    id: int
    kind: str
    args: list
    injected_cycle: int
    visible_cycle: int | None = None
    reaction_cycle: int | None = None
    reaction: str | None = None
    cycles_to_reaction: int | None = None
    _moving: bool = field(default=False, repr=False)  # drive targets changing when it showed

    def public(self) -> dict:
        d = asdict(self)
        d.pop("_moving")
        return d


def _int(v: Any, what: str) -> int:
    try:
        return v if isinstance(v, int) else int(str(v), 0)
    except ValueError:
        raise ControlError(f"{what} must be an integer (decimal or 0x hex), got {v!r}") from None


class FaultInjector:
    """Applies control commands to the devices, ESCs and responder; keeps the event list.
    `lock` must be held by whoever steps the plant (the server's on_cycle)."""

    def __init__(self, plant, escs: list, net, *, following_error_counts: list[int]):
        self.plant = plant
        self.escs = escs
        self.net = net
        self.fe_limit = following_error_counts  # the master's bound per drive [counts]
        self.lock = threading.Lock()
        self.events: list[FaultEvent] = []
        self._prev_targets: list[int | None] = []
        self._moving = False
        self.trace: collections.deque = collections.deque(maxlen=TRACE_FRAMES)

    # ---- commands ---------------------------------------------------------------------------
    def handle(self, request: dict) -> dict:
        """Apply one command between two frames: under the responder's frame lock (when there
        is a responder), then this injector's lock (the order the frame loop takes them)."""
        try:
            cmd = str(request.get("cmd"))
            args = list(request.get("args", []))
            frame_lock = getattr(self.net, "lock", None) or contextlib.nullcontext()
            with frame_lock, self.lock:
                return self._dispatch(cmd, args)
        except ControlError as exc:
            return {"ok": False, "error": str(exc)}

    def _dispatch(self, cmd: str, args: list) -> dict:
        if cmd == "ping":
            return {"ok": True, "ready": True, "slaves": len(self.escs), "cycle": self.cycle}
        if cmd == "stats":
            return {"ok": True, **self.stats()}
        if cmd == "clear":
            return {"ok": True, "applied": self._clear()}
        if cmd == "trace":
            return {"ok": True, "frames": list(self.trace)}
        handler = getattr(self, f"_do_{cmd}", None)
        if handler is None:
            raise ControlError(f"unknown command {cmd!r}; commands are {', '.join(COMMANDS)}")
        applied, visible_now = handler(*self._arity(cmd, args))
        return self._record(cmd, args, applied, visible_now)

    def _record(self, cmd: str, args: list, applied: str, visible_now: bool) -> dict:
        ev = FaultEvent(len(self.events) + 1, cmd, args, self.cycle)
        if visible_now:  # bus-level faults act on the very next frame
            ev.visible_cycle = self.cycle + 1
            ev._moving = self._moving
        self.events.append(ev)
        return {"ok": True, "applied": applied, "event": ev.id}

    def _arity(self, cmd: str, args: list) -> list:
        names, optional = SIGNATURES[cmd]
        if not len(names) - optional <= len(args) <= len(names):
            raise ControlError(f"{cmd} takes {' '.join(names) or 'no arguments'}, got {args!r}")
        return args

    @property
    def cycle(self) -> int:
        return self.plant.cycles

    def _slave(self, v: Any, kind: type | None = None):
        n = _int(v, "SLAVE")
        if not 1 <= n <= len(self.escs):
            raise ControlError(f"SLAVE must be a ring position 1..{len(self.escs)}, got {n}")
        dev = self.plant.devices[n - 1]
        if kind is not None and not isinstance(dev, kind):
            allowed = [k + 1 for k, d in enumerate(self.plant.devices) if isinstance(d, kind)]
            raise ControlError(f"slave {n} is not a drive; drives are at positions {allowed}")
        return n, dev

    def _do_drop_frames(self, n):
        n = _int(n, "N")
        if n < 1:
            raise ControlError(f"N must be >= 1, got {n}")
        if self.net is None:
            raise ControlError("drop_frames needs the responder (no network in this process)")
        self.net.drop_replies(n)  # Responder.lock is re-entrant
        return f"dropping the next {n} replies", True

    def _do_wkc_short(self, slave, cycles):
        n, _ = self._slave(slave)
        c = _int(cycles, "CYCLES")
        if c < 1:
            raise ControlError(f"CYCLES must be >= 1, got {c}")
        self.escs[n - 1].skip_logical(c)
        return f"slave {n} skips its logical access for {c} cycles (WKC short by 3)", True

    def _do_leave_op(self, slave, code=0x001B):
        n, _ = self._slave(slave)
        c = _int(code, "AL_CODE")
        self.escs[n - 1].force_al_error(code=c, state=4)
        return f"slave {n} in SAFE-OP+ERROR, AL status code 0x{c:04X}", True

    def _do_drive_fault(self, slave, code):
        n, drive = self._slave(slave, Cia402Drive)
        c = _int(code, "CODE")
        try:
            drive.inject_fault(c)
        except ValueError as exc:
            raise ControlError(str(exc)) from None
        return f"drive {n} ({drive.name}) fault, 0x603F = 0x{c:04X}", False

    def _do_sensor_status(self, bits):
        b = _int(bits, "BITS")
        try:
            self.plant.sensor.inject_status(b)
        except ValueError as exc:
            raise ControlError(str(exc)) from None
        return f"Axia80 status |= 0x{b:08X}", False

    def _do_sensor_stall(self):
        self.plant.sensor.stalled = True
        return "Axia80 sample counter and data frozen", False

    def _do_following_error(self, slave, counts):
        n, drive = self._slave(slave, Cia402Drive)
        drive.lag = _int(counts, "COUNTS")
        return f"drive {n} ({drive.name}) lags its target by {drive.lag} counts", False

    def _do_gripper_stuck(self):
        g = self.plant.gripper
        if g is None:
            raise ControlError("gripper_stuck: the emulated cell has no [gripper] (ethercat.toml)")
        g.stuck = True
        state = "closed" if g.commanded_closed else "open"
        return f"gripper stuck {state}: the jaws no longer follow the valve", False

    def _clear(self) -> str:
        for d in self.plant.drives:
            d.clear_injection()
        for esc in self.escs:
            esc.skip_logical(0)
        if self.net is not None:
            self.net.drop_replies(0)
        s: Axia80 = self.plant.sensor
        s.injected_status = 0
        s.stalled = False
        if self.plant.gripper is not None:
            self.plant.gripper.stuck = False
        return (
            "cleared dropped replies, skipped logical access, lags, sensor status bits, stall "
            "and a stuck gripper (latched drive faults need a fault reset, AL errors an ack, "
            "from the master)"
        )

    # ---- per cycle (lock held) --------------------------------------------------------------
    def after_step(self) -> None:
        """Bookkeeping after the plant stepped for frame `cycle` (its inputs go out with the
        reply of frame cycle + 1; its outputs are what the master sent in frame cycle)."""
        j = self.cycle
        drives = self.plant.drives
        targets = [d.rx_target for d in drives]
        self.trace.append((j, [d.rx_controlword for d in drives], targets))
        held = bool(self._prev_targets) and targets == self._prev_targets
        for ev in self.events:
            if ev.visible_cycle is None:
                if self._shows(ev):
                    ev.visible_cycle = j + 1
                    ev._moving = self._moving
            elif ev.reaction_cycle is None and j > ev.visible_cycle:
                how = self._reaction(drives, held and ev._moving)
                if how is not None:
                    ev.reaction_cycle, ev.reaction = j, how
                    ev.cycles_to_reaction = j - ev.visible_cycle
        self._moving = bool(self._prev_targets) and targets != self._prev_targets
        self._prev_targets = targets

    def _shows(self, ev: FaultEvent) -> bool:
        if ev.kind == "drive_fault" or ev.kind == "following_error":
            n = _int(ev.args[0], "SLAVE")
            d = self.plant.devices[n - 1]
            if d.state in ERROR_STATES:
                return True
            return (
                ev.kind == "following_error"
                and abs(int(d.od[0x60F4])) > self.fe_limit[self.plant.drives.index(d)]
            )
        s = self.plant.sensor
        if ev.kind == "sensor_status":
            return int(s.od[0x6010]) & _int(ev.args[0], "BITS") != 0
        if ev.kind == "sensor_stall":
            return s.stalled
        return False

    @staticmethod
    def _reaction(drives: list[Cia402Drive], targets_held: bool) -> str | None:
        for d in drives:
            cw = d.rx_controlword
            if cw is None:
                continue
            if cw & 0x0086 == 0x0002:
                return "quick_stop"
            if cw & 0x0082 == 0:
                return "disable_voltage"
        return "hold" if targets_held else None

    # ---- report -----------------------------------------------------------------------------
    def stats(self) -> dict:
        p = self.plant
        net = self.net.stats() if self.net is not None else {}
        return {
            "frames": net.get("frames"),
            "lrw": net.get("cycles"),  # frames with process data (one physics step each)
            "cycle": p.cycles,
            "sim_time_s": round(p.t, 6),
            "net": net,
            "drives": [
                {"name": d.name, "state": d.state.value, "error_code": int(d.od[0x603F])}
                for d in p.drives
            ],
            "gripper": p.gripper.report() if p.gripper is not None else None,
            "active": self.active(),
            "events": [e.public() for e in self.events],
        }

    def active(self) -> list[str]:
        out = [f"{d.name} lags {d.lag} counts" for d in self.plant.drives if d.lag]
        out += [
            f"{d.name} fault 0x{d.fault_pending:04X} pending (raised at the next cycle)"
            for d in self.plant.drives
            if d.fault_pending
        ]
        out += [
            f"{d.name} fault 0x{int(d.od[0x603F]):04X}"
            for d in self.plant.drives
            if d.state in ERROR_STATES
        ]
        s = self.plant.sensor
        if s.injected_status:
            out.append(f"sensor status 0x{s.injected_status:08X}")
        if s.stalled:
            out.append("sensor stalled")
        if self.plant.gripper is not None and self.plant.gripper.stuck:
            out.append("gripper stuck")
        return out


SIGNATURES: dict[str, tuple[list[str], int]] = {
    "drop_frames": (["N"], 0),
    "wkc_short": (["SLAVE", "CYCLES"], 0),
    "leave_op": (["SLAVE", "AL_CODE"], 1),
    "drive_fault": (["SLAVE", "CODE"], 0),
    "sensor_status": (["BITS"], 0),
    "sensor_stall": ([], 0),
    "following_error": (["SLAVE", "COUNTS"], 0),
    "gripper_stuck": ([], 0),
}
COMMANDS = [*SIGNATURES, "clear", "stats", "trace", "ping"]
TRACE_FRAMES = 64  # `trace`: the master's controlwords and targets of the last frames


# ---- the unix socket ----------------------------------------------------------------------
class _Handler(socketserver.StreamRequestHandler):
    def handle(self) -> None:
        injector: FaultInjector = self.server.injector  # type: ignore[attr-defined]
        for line in self.rfile:
            try:
                request = json.loads(line)
                if not isinstance(request, dict):
                    raise ValueError("a JSON object")
                reply = injector.handle(request)
            except ValueError as exc:
                reply = {"ok": False, "error": f"bad request: {exc}"}
            self.wfile.write(json.dumps(reply).encode() + b"\n")
            self.wfile.flush()


class ControlServer(socketserver.ThreadingMixIn, socketserver.UnixStreamServer):
    daemon_threads = True

    def __init__(self, path: str | Path, injector: FaultInjector):
        path = Path(path)
        path.unlink(missing_ok=True)
        super().__init__(str(path), _Handler)
        self.injector = injector
        self.path = path

    def start(self) -> threading.Thread:
        t = threading.Thread(target=self.serve_forever, name="vbus-control", daemon=True)
        t.start()
        return t

    def stop(self) -> None:
        self.shutdown()
        self.server_close()
        self.path.unlink(missing_ok=True)


def request(path: str | Path, cmd: str, *args, timeout_s: float = 5.0) -> dict:
    """Send one command to a running emulator's control socket; returns its answer."""
    import socket

    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as s:
        s.settimeout(timeout_s)
        s.connect(str(path))
        s.sendall(json.dumps({"cmd": cmd, "args": list(args)}).encode() + b"\n")
        buf = b""
        while not buf.endswith(b"\n"):
            chunk = s.recv(65536)
            if not chunk:
                break
            buf += chunk
    return json.loads(buf)

"""Fault injection and its bookkeeping (backends/vbus/control.py) on the real plant and ESCs,
without a network: a frame loop in the test plays the master's side of the one-cycle-latency
process-data exchange. The socket path and the bus-level faults run over veth in
test_vbus_cmd.py."""

from __future__ import annotations

import struct

import pytest

from backends.ethercat.config import load_ethercat_config
from backends.vbus.cia402_drive import Cia402Drive, State
from backends.vbus.control import ControlServer, FaultInjector, request
from backends.vbus.esc import Esc
from backends.vbus.od import OP
from backends.vbus.plant import Plant, app_config

DRIVE_OUT = struct.Struct("<HiihbB")
DRIVE_IN = struct.Struct("<HiihbBHi")
AXIA_IN = struct.Struct("<6iII")


class Loop:
    """The plant behind its devices, exchanged frame by frame like SOEM does: the outputs of
    frame j are computed from the inputs of reply j - 1."""

    def __init__(self):
        ecat = load_ethercat_config()
        self.plant = Plant(app_config(seed=0), ecat)
        escs = [Esc(d, name="x") for d in self.plant.devices]
        self.inj = FaultInjector(self.plant, escs, None, following_error_counts=[10**6] * 6)
        for d in self.plant.devices:
            d.set_al_state(OP)
        self.images = [self._pack(d) for d in self.plant.devices]
        self.reply = list(self.images)
        self.quick_stop = False
        self.fe_bound = 10**6  # [counts]
        self.frame = 0

    @staticmethod
    def _pack(d) -> bytes:
        buf = bytearray(d.od.tx_pdo_bytes())
        d.pack_inputs(buf, 0)
        return bytes(buf)

    def master_outputs(self, cw: int) -> list[bytes]:
        out = []
        for d, inp in zip(self.plant.devices, self.reply, strict=True):
            if isinstance(d, Cia402Drive):
                sw, pos, *_, fe = DRIVE_IN.unpack(inp)
                if sw & 0x08 or abs(fe) > self.fe_bound or self.fault_seen():
                    self.quick_stop = True
                out.append(DRIVE_OUT.pack(0x0002 if self.quick_stop else cw, pos, 0, 0, 8, 0))
            else:
                out.append(bytes(8))
        return out

    def fault_seen(self) -> bool:
        status = AXIA_IN.unpack(self.reply[6])[6]
        return bool(status & (1 << 31))

    def frame_exchange(self, cw: int = 0x000F) -> None:
        self.frame += 1
        outputs = self.master_outputs(cw)
        self.reply = list(self.images)  # the LRW reads SM3 as packed after the last cycle
        for d, o in zip(self.plant.devices, outputs, strict=True):
            d.apply_outputs(o, 0)
        with self.inj.lock:
            self.plant.step()
            self.inj.after_step()
        self.images = [self._pack(d) for d in self.plant.devices]

    def enable(self) -> None:
        for cw in (0x0000, 0x0006, 0x0007, 0x000F, 0x000F, 0x000F):
            self.frame_exchange(cw)
        assert all(d.state == State.OPERATION_ENABLED for d in self.plant.drives)


@pytest.fixture
def loop():
    lp = Loop()
    lp.enable()
    return lp


def event(loop, k=-1) -> dict:
    return loop.inj.stats()["events"][k]


def test_drive_fault_visible_then_quick_stop_one_cycle_later(loop):
    r = loop.inj.handle({"cmd": "drive_fault", "args": [3, "0x2310"]})
    assert r["ok"] and "0x2310" in r["applied"]
    for _ in range(6):
        loop.frame_exchange()
    ev = event(loop)
    assert ev["kind"] == "drive_fault" and ev["visible_cycle"] is not None
    assert ev["reaction"] == "quick_stop" and ev["cycles_to_reaction"] == 1
    d = loop.plant.drives[2]
    assert d.state == State.FAULT and int(d.od[0x603F]) == 0x2310
    assert loop.inj.stats()["drives"][2]["error_code"] == 0x2310


def test_sensor_status_and_stall_events(loop):
    loop.inj.handle({"cmd": "sensor_status", "args": [str(1 << 30)]})
    for _ in range(4):
        loop.frame_exchange()
    ev = event(loop)
    # injected between frames: the next cycle computes it, the reply after that carries it
    assert ev["visible_cycle"] == ev["injected_cycle"] + 2
    assert ev["cycles_to_reaction"] == 1
    assert "sensor status 0x40000000" in loop.inj.active()
    loop.inj.handle({"cmd": "sensor_stall"})
    counter = AXIA_IN.unpack(loop.images[6])[7]
    for _ in range(3):
        loop.frame_exchange()
    assert AXIA_IN.unpack(loop.images[6])[7] == counter
    assert event(loop)["visible_cycle"] is not None
    r = loop.inj.handle({"cmd": "clear"})
    assert r["ok"] and loop.inj.active() == []
    loop.frame_exchange()
    assert AXIA_IN.unpack(loop.images[6])[7] == counter + 1


def test_following_error_shows_past_the_masters_bound(loop):
    loop.inj.fe_limit = [20_000] * 6
    loop.fe_bound = 20_000
    loop.inj.handle({"cmd": "following_error", "args": [1, 500_000]})
    for _ in range(30):
        loop.frame_exchange()
    ev = event(loop)
    assert ev["reaction"] == "quick_stop" and ev["cycles_to_reaction"] == 1


@pytest.mark.parametrize(
    "req, msg",
    [
        ({"cmd": "drive_fault", "args": [7, 0x2310]}, "not a drive"),
        ({"cmd": "drive_fault", "args": [10, 0x2310]}, "1..9"),
        ({"cmd": "drive_fault", "args": [1]}, "SLAVE CODE"),
        ({"cmd": "drive_fault", "args": [1, "x"]}, "integer"),
        ({"cmd": "explode"}, "unknown command"),
    ],
)
def test_bad_commands_say_what_is_allowed(loop, req, msg):
    r = loop.inj.handle(req)
    assert not r["ok"] and msg in r["error"]


def test_control_socket_round_trip(tmp_path):
    lp = Loop()
    path = tmp_path / "c.sock"
    server = ControlServer(path, lp.inj)
    t = server.start()
    try:
        assert request(path, "ping")["ready"]
        assert request(path, "sensor_stall")["ok"]
        st = request(path, "stats")
        assert st["events"][0]["kind"] == "sensor_stall" and st["cycle"] == 0
        lp.enable()  # 6 frames: the trace has the controlwords the "master" sent
        frames = request(path, "trace")["frames"]
        assert [f[1][0] for f in frames] == [0x0000, 0x0006, 0x0007, 0x000F, 0x000F, 0x000F]
        assert "bad request" in _raw(path, b"[1]\n")["error"]
    finally:
        server.stop()
        t.join(timeout=5)
    assert not path.exists() and not t.is_alive()


def _raw(path, line: bytes) -> dict:
    import json
    import socket

    with socket.socket(socket.AF_UNIX) as s:
        s.connect(str(path))
        s.sendall(line)
        return json.loads(s.makefile().readline())

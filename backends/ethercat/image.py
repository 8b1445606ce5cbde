"""The process image as the backend sees it: the slaves' inputs decoded into SI units (and the
raw CiA 402 words), the outputs packed into one preallocated buffer per slave, and the frame
exchange with pysoem (one frame in flight at a time). I/O only through `send` and `receive`.
"""

from __future__ import annotations

import numpy as np

from .axia80 import Calibration, StaleDetector
from .config import DigitalOutSlave, EtherCATConfig, JointSlave, SensorSlave
from .pdo import AXIA_IN, AXIA_OUT, CSP, DRIVE_IN, DRIVE_OUT, ArmScale, JointScale


def out_size(c) -> int:
    """A slave's output bytes as the master maps them (bringup.py checks them after mapping)."""
    return _sizes(c)[0]


def in_size(c) -> int:
    return _sizes(c)[1]


def _sizes(c) -> tuple[int, int]:
    if isinstance(c, JointSlave):
        return DRIVE_OUT.size, DRIVE_IN.size
    if isinstance(c, SensorSlave):
        return AXIA_OUT.size, AXIA_IN.size
    nbytes = (c.channels + 7) // 8
    return (nbytes, 0) if isinstance(c, DigitalOutSlave) else (0, nbytes)


class ProcessImage:
    def __init__(self, cfg: EtherCATConfig, timeout_us: int):
        n = len(cfg.joints)
        self.timeout_us = timeout_us
        self.joint_pos = [i for i, c in enumerate(cfg.slaves) if isinstance(c, JointSlave)]
        self.sensor_pos = next(
            (i for i, c in enumerate(cfg.slaves) if isinstance(c, SensorSlave)), None
        )
        self.scale = ArmScale([JointScale.of(j) for j in cfg.joints])
        self.out = [bytearray(out_size(c)) for c in cfg.slaves]
        self.m = None
        self.slaves: list = []
        self.calibration: Calibration | None = None
        self.expected_wkc = 0
        self.in_flight = False
        self.cycles = 0  # frames received (or timed out)
        self.last_wkc = 0
        # inputs, per joint in joint order
        self.sw = [0] * n  # 0x6041
        self.mode = [0] * n  # 0x6061
        self.err = [0] * n  # 0x603F
        self.ferr = [0] * n  # 0x60F4 [counts]
        self.pos = np.zeros(n)  # 0x6064 [counts]
        self.vel = np.zeros(n)  # 0x606C [counts/s]
        self.q = np.zeros(n)  # [rad]
        self.dq = np.zeros(n)  # [rad/s]
        self.counts = np.zeros(6)  # F/T [counts]
        self.wrench_raw = np.zeros(6)  # [N, N*m]
        self.status = 0  # 0x6010
        self.counter = 0  # 0x6020
        self.fresh = False  # the sample counter moved in the last decode
        self.stale = StaleDetector(cfg.sensor_stale_cycles)
        self.valve_at: tuple[int, int, int] | None = None  # (slave index, byte, bit)
        self.sensor_at: tuple[int, int, int] | None = None
        # outputs
        self.target = [0] * n  # 0x607A [counts]
        # the gripper: its valve bit in one output byte, its closed sensor bit in one input byte
        g = cfg.gripper
        self.gripper_closed = True  # the closed sensor (True without a gripper)
        if g is not None:
            self.valve_at = (cfg.position(g.valve), *divmod(g.valve_channel - 1, 8))
            ch = g.closed_sensor_channel - 1
            self.sensor_at = (cfg.position(g.closed_sensor), *divmod(ch, 8))
            self.pack_valve(g.valve_bit(True))  # from the first frame: the bolt stays held

    def attach(self, m, calibration: Calibration | None) -> None:
        self.m, self.slaves = m, list(m.slaves)
        self.calibration = calibration
        self.expected_wkc = m.expected_wkc
        self.in_flight = False

    def detach(self) -> None:
        self.m, self.slaves, self.in_flight = None, [], False

    # ---- frames ----------------------------------------------------------------------------
    def send(self) -> None:
        for slave, buf in zip(self.slaves, self.out, strict=True):
            slave.output = bytes(buf)
        self.m.send_processdata()
        self.in_flight = True

    def receive(self) -> int:
        """The working counter of the frame in flight (one is sent first if none is)."""
        if not self.in_flight:
            self.send()
        self.in_flight = False
        wkc = self.m.receive_processdata(self.timeout_us)
        self.last_wkc = wkc
        self.cycles += 1
        return wkc

    # ---- inputs ----------------------------------------------------------------------------
    def decode(self) -> None:
        for k, i in enumerate(self.joint_pos):
            sw, pos, vel, _tq, mode, _pad, err, ferr = DRIVE_IN.unpack_from(self.slaves[i].input)
            self.sw[k], self.mode[k], self.err[k], self.ferr[k] = sw, mode, err, ferr
            self.pos[k], self.vel[k] = pos, vel
        self.scale.to_rad(self.pos, self.q)
        self.scale.vel_to_rad_s(self.vel, self.dq)
        if self.sensor_pos is not None and self.calibration is not None:
            v = AXIA_IN.unpack_from(self.slaves[self.sensor_pos].input)
            self.counts[:] = v[:6]
            self.status, counter = v[6], v[7]
            self.fresh = counter != self.counter
            self.counter = counter
            self.stale.update(counter)
            # a new array per sample: a Measurement may still hold the previous one
            self.wrench_raw = self.calibration.wrench(self.counts, np.empty(6))
        if self.sensor_at is not None:
            i, byte, bit = self.sensor_at
            self.gripper_closed = bool(self.slaves[i].input[byte] >> bit & 1)

    # ---- outputs ---------------------------------------------------------------------------
    def pack_drives(self, controlword: int, targets: list[int] | None = None) -> None:
        targets = self.target if targets is None else targets
        for k, i in enumerate(self.joint_pos):
            DRIVE_OUT.pack_into(self.out[i], 0, controlword, targets[k], 0, 0, CSP, 0)

    def pack_drive(self, k: int, controlword: int) -> None:
        DRIVE_OUT.pack_into(
            self.out[self.joint_pos[k]], 0, controlword, self.target[k], 0, 0, CSP, 0
        )

    def pack_sensor(self, control1: int) -> None:
        if self.sensor_pos is not None:
            AXIA_OUT.pack_into(self.out[self.sensor_pos], 0, control1, 0)

    def pack_valve(self, on: bool) -> None:
        """The gripper valve's output bit (the other channels of its terminal stay off)."""
        i, byte, bit = self.valve_at
        buf = self.out[i]
        buf[byte] = buf[byte] | 1 << bit if on else buf[byte] & ~(1 << bit)

    @property
    def valve_on(self) -> bool:
        i, byte, bit = self.valve_at
        return bool(self.out[i][byte] >> bit & 1)

    def hold_actual(self) -> None:
        """Targets = the actual positions (what a drive not in operation enabled must see)."""
        self.target = [round(p) for p in self.pos.tolist()]

    def exchange_holding(self, controlword: int) -> int:
        """One cycle outside normal operation: receive, decode, targets = actual, `controlword`
        to every drive, Control 1 = 0; sends. Returns the working counter."""
        wkc = self.receive()
        if wkc >= self.expected_wkc:
            self.decode()
        self.hold_actual()
        self.pack_drives(controlword)
        self.pack_sensor(0)
        self.send()
        return wkc

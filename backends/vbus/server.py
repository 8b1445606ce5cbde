"""The emulator process: the plant's devices (6 drives, the Axia80, the gripper's two I/O
terminals) behind one ESC each on one ring, served on a veth end, with the control socket for
fault injection.

Real-time: the serving thread asks for SCHED_FIFO (quietly falls back when not permitted),
locks its memory and freezes the garbage collector after start-up; with >= 2 CPUs it pins
itself to the last allowed CPU, so a master pinned to CPU 0 gets a core of its own.
"""

from __future__ import annotations

import ctypes
import gc
import os
import signal
import struct
import sys
import threading
from pathlib import Path

from backends.ethercat.config import EtherCATConfig
from backends.ethercat.pdo import JointScale

from .axia80 import DEVICE_NAME as AXIA_NAME
from .cia402_drive import DEVICE_NAME as DRIVE_NAME
from .cia402_drive import Cia402Drive
from .control import ControlServer, FaultInjector
from .digital_io import DigitalInputs, DigitalOutputs
from .plant import Plant, SensorCalibration

FIFO_PRIORITY = 70  # below a master's loop at 80 (ethercat.md section 5.3)


def realtime_setup() -> list[str]:
    """SCHED_FIFO, CPU pinning, mlockall for the calling thread; returns what took effect."""
    done = []
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) >= 2:
        os.sched_setaffinity(0, {cpus[-1]})
        done.append(f"pinned to CPU {cpus[-1]}")
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(FIFO_PRIORITY))
        done.append(f"SCHED_FIFO {FIFO_PRIORITY}")
    except (PermissionError, OSError):
        done.append("SCHED_OTHER (SCHED_FIFO not permitted)")
    try:
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        if libc.mlockall(3) == 0:  # MCL_CURRENT | MCL_FUTURE
            done.append("mlockall")
    except OSError:
        pass
    return done


WD_DIVIDER = 0x0400  # watchdog tick = (divider + 2) * 40 ns
WD_SM = 0x0420  # SM watchdog time [ticks]


def set_sm_watchdog(esc, ms: float) -> None:
    """The slaves' power-on SM watchdog [ms] (0 = off), as the ESI/EEPROM would preset it; a
    master may still change it (pysoem set_watchdog). Written like a master's register write."""
    div = bytearray(2)
    esc.read(WD_DIVIDER, memoryview(div))
    tick_ns = (struct.unpack("<H", div)[0] + 2) * 40
    ticks = round(ms * 1e6 / tick_ns) if ms > 0 else 0
    if not 0 <= ticks <= 0xFFFF:
        raise ValueError(f"SM watchdog {ms} ms is outside 0..{0xFFFF * tick_ns / 1e6:.0f} ms")
    esc.write(WD_SM, memoryview(struct.pack("<H", ticks)))


class Emulator:
    def __init__(
        self,
        ifname: str,
        plant: Plant,
        ecat: EtherCATConfig,
        control_path: str | Path | None = None,
        sm_watchdog_ms: float = 100.0,
    ):
        from .bus import Bus
        from .esc import Esc
        from .net import Responder

        self.plant = plant
        self.escs = [
            Esc(dev, name=dev.device_name, dc=False)
            if isinstance(dev, DigitalOutputs | DigitalInputs)
            else Esc(
                dev,
                name=DRIVE_NAME if isinstance(dev, Cia402Drive) else AXIA_NAME,
                dc=isinstance(dev, Cia402Drive),
            )
            for dev in plant.devices
        ]
        for esc in self.escs:
            set_sm_watchdog(esc, sm_watchdog_ms)
        self.bus = Bus(self.escs, on_cycle=self._on_cycle)
        self.net = Responder(ifname, self.bus)
        fe = [
            round(ecat.following_error_rad * JointScale.of(j).counts_per_rad) for j in ecat.joints
        ]
        self.injector = FaultInjector(plant, self.escs, self.net, following_error_counts=fe)
        self.control = ControlServer(control_path, self.injector) if control_path else None
        self.ifname = ifname
        self.stop_event = threading.Event()

    def _on_cycle(self) -> None:
        with self.injector.lock:
            self.plant.step()
            self.injector.after_step()

    def run(self, log=sys.stdout) -> None:
        """Serve until SIGTERM / SIGINT or stop_event."""
        for sig in (signal.SIGTERM, signal.SIGINT):
            signal.signal(sig, lambda *_: self.stop_event.set())
        rt = realtime_setup()
        if self.control is not None:
            self.control.start()
        gc.collect()
        gc.freeze()
        print(
            f"vbus ready: interface {self.ifname}, {len(self.escs)} slaves, "
            f"{', '.join(rt)}, control {self.control.path if self.control else '-'}",
            file=log,
            flush=True,
        )
        try:
            self.net.serve(self.stop_event)
        finally:
            if self.control is not None:
                self.control.stop()
            print(f"vbus stopped after {self.plant.cycles} cycles", file=log, flush=True)


def build_emulator(
    ifname: str,
    app,
    ecat: EtherCATConfig,
    calibration: SensorCalibration | None = None,
    control_path: str | Path | None = None,
    sm_watchdog_ms: float = 100.0,
) -> Emulator:
    plant = Plant(app, ecat, calibration or SensorCalibration())
    return Emulator(ifname, plant, ecat, control_path, sm_watchdog_ms)

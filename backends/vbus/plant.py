"""The emulated cell's physics: the simulator behind the 6 drives and the F/T sensor.

`Plant` owns a backends.sim SimBackend built exactly as pipebolt/rig.py build_rig builds it
(same config, seed, hole offset / tilt / fault options as `pipebolt demo --headless`, so the
hole drawn for a seed is the demo's), the drives and the sensor, in ring order. `step()` is the
bus's per-LRW callback: drive outputs -> CiA 402 -> q_cmd [rad] -> SimBackend.write -> read ->
drive inputs (counts) and sensor inputs. One simulator step per LRW (the bus is lockstep).
Counts <-> rad use the master's JointScale on the same config/ethercat.toml, so both sides of
the bus agree on the hardware the file describes.

The gripper (config `[gripper]`): its valve on a digital output terminal (EL2008) drives the
simulator's gripper (SimBackend.grip, with the simulator's close/open travel times,
`sim.gripper` in pipebolt.toml), and the simulator's gripper state is the closed sensor on a
digital input terminal (EL1008): `Gripper` below. Fault `gripper_stuck`: the jaws stop
following the valve, so the sensor never changes again.
"""

from __future__ import annotations

import collections
import math
from dataclasses import dataclass

import numpy as np

from backends.ethercat.config import (
    DigitalInSlave,
    DigitalOutSlave,
    EtherCATConfig,
    GripperConfig,
    JointSlave,
)
from backends.ethercat.pdo import JointScale
from backends.sim.backend import SimBackend
from pipebolt.backend_factory import make_backend
from pipebolt.rig import load_kinematics
from pipebolt.settings import AppConfig

from .axia80 import AXIA80_REVISION, Axia80
from .cia402_drive import RGM_REVISION, Cia402Drive
from .digital_io import EL1008_REVISION, EL2008_REVISION, DigitalInputs, DigitalOutputs


def build_sim(app: AppConfig) -> SimBackend:
    """The simulated cell a headless demo drives (pipebolt/backend_factory.py), configured
    and active."""
    backend = make_backend(app, "sim", kin=load_kinematics(app))
    assert isinstance(backend, SimBackend)
    return backend


@dataclass(frozen=True)
class SensorCalibration:
    """What the emulated Axia80 reports in 0x2021:37 / :38 [counts per N, counts per N*m]."""

    counts_per_force: int = 1_000_000
    counts_per_torque: int = 1_000_000


def make_drive(j: JointSlave, position: int, dt: float) -> Cia402Drive:
    scale = JointScale.of(j)
    return Cia402Drive(
        j.name,
        counts_per_rev=j.counts_per_rev,
        gear_ratio=j.gear_ratio,
        quick_stop_decel=round(j.quick_stop_deceleration_rad_s2 * scale.counts_per_rad),
        dt=dt,
        serial=position,
        vendor=j.vendor_id,
        product=j.product_code,
        revision=j.revision if j.revision is not None else RGM_REVISION,
    )


def make_io(s: DigitalOutSlave | DigitalInSlave, position: int) -> DigitalOutputs | DigitalInputs:
    if s.channels != 8:
        raise ValueError(
            f"slave {s.name!r}: the emulated terminals have 8 channels, not {s.channels}"
        )
    if isinstance(s, DigitalOutSlave):
        rev = s.revision if s.revision is not None else EL2008_REVISION
        return DigitalOutputs(
            vendor=s.vendor_id, product=s.product_code, revision=rev, serial=position
        )
    rev = s.revision if s.revision is not None else EL1008_REVISION
    return DigitalInputs(vendor=s.vendor_id, product=s.product_code, revision=rev, serial=position)


class Gripper:
    """The pneumatic gripper between the terminals and the simulator: each cycle the valve
    output (as the EL2008 drives it) commands the simulated gripper, and its state after the
    step is the closed sensor's input. `stuck`: the jaws no longer follow the valve."""

    def __init__(self, g: GripperConfig, valve: DigitalOutputs, sensor: DigitalInputs, sim):
        self.cfg, self.valve, self.sensor, self.sim = g, valve, sensor, sim
        self.stuck = False
        self.commanded_closed = True  # the simulator's gripper starts closed on the bolt
        self.valve_on = False
        self.sensor_closed = True
        # (bus cycle, "valve" | "sensor", new value): when each bit changed (`vbus stats`)
        self.changes: collections.deque = collections.deque(maxlen=32)

    def command(self, cycle: int = 0) -> None:
        """Before the simulator's step: the valve as the terminal drives it."""
        on = self.valve.output(self.cfg.valve_channel)
        if on != self.valve_on:
            self.valve_on = on
            self.changes.append((cycle, "valve", on))
        closed = self.cfg.valve_bit(True) == on
        if closed != self.commanded_closed and not self.stuck:
            self.commanded_closed = closed
            self.sim.grip(closed)

    def sense(self, gripper_closed: bool, cycle: int = 0) -> None:
        """After the step: the closed sensor sees the simulated jaws."""
        if gripper_closed != self.sensor_closed:
            self.sensor_closed = gripper_closed
            self.changes.append((cycle, "sensor", gripper_closed))
        self.sensor.set_input(self.cfg.closed_sensor_channel, gripper_closed)

    def report(self) -> dict:
        return {
            "valve_on": self.valve_on,
            "sensor_closed": self.sensor_closed,
            "stuck": self.stuck,
            "changes": [list(c) for c in self.changes],
        }


class Plant:
    def __init__(
        self,
        app: AppConfig,
        ecat: EtherCATConfig,
        calibration: SensorCalibration = SensorCalibration(),
    ):
        self.sim = build_sim(app)
        nq = self.sim.kin.nq
        if len(ecat.joints) != nq or ecat.sensor is None:
            raise ValueError(
                f"the EtherCAT config has {len(ecat.joints)} joint(s) and "
                f"{0 if ecat.sensor is None else 1} ft_sensor; the robot needs {nq} joints and "
                f"1 ft_sensor"
            )
        dt = self.sim.dt
        if not math.isclose(ecat.cycle_s, dt):
            raise ValueError(
                f"cycle_s = {ecat.cycle_s} s in the EtherCAT config must equal the simulator's "
                f"controller.dt = {dt} s (one simulator step per bus cycle)"
            )
        self.scales = [JointScale.of(j) for j in ecat.joints]
        self.drives = [make_drive(j, k + 1, dt) for k, j in enumerate(ecat.joints)]
        s = ecat.sensor
        self.sensor = Axia80(
            counts_per_force=calibration.counts_per_force,
            counts_per_torque=calibration.counts_per_torque,
            vendor=s.vendor_id,
            product=s.product_code,
            revision=s.revision if s.revision is not None else AXIA80_REVISION,
        )
        by_name = {d.name: d for d in self.drives}
        self.devices: list[Cia402Drive | Axia80 | DigitalOutputs | DigitalInputs] = []
        for k, sl in enumerate(ecat.slaves):
            if isinstance(sl, DigitalOutSlave | DigitalInSlave):
                self.devices.append(make_io(sl, k + 1))
            else:
                self.devices.append(self.sensor if sl.role == "ft_sensor" else by_name[sl.name])
        self.gripper: Gripper | None = None
        if ecat.gripper is not None:
            g = ecat.gripper
            valve = self.devices[ecat.position(g.valve)]
            closed_sensor = self.devices[ecat.position(g.closed_sensor)]
            assert isinstance(valve, DigitalOutputs) and isinstance(closed_sensor, DigitalInputs)
            self.gripper = Gripper(g, valve, closed_sensor, self.sim)
        self.cycles = 0
        self._q_cmd = np.empty(nq)
        m = self.sim.read()
        for d, sc, q in zip(self.drives, self.scales, m.q, strict=True):
            d.power_on(sc.to_counts(q))
        self.sensor.sample(m.wrench_raw, True)
        if self.gripper is not None:
            self.gripper.sense(m.gripper_closed)

    def step(self) -> None:
        """One bus cycle: the drives' commands move the simulated arm; new inputs."""
        for k, (d, sc) in enumerate(zip(self.drives, self.scales, strict=True)):
            self._q_cmd[k] = sc.to_rad(d.command())
        if self.gripper is not None:
            self.gripper.command(self.cycles)
        self.sim.write(self._q_cmd)
        m = self.sim.read()
        for d, sc, q, dq in zip(self.drives, self.scales, m.q, m.dq, strict=True):
            d.feedback(sc.to_counts(q), sc.vel_to_counts_s(dq))
        self.sensor.sample(m.wrench_raw, m.wrench_fresh)
        if self.gripper is not None:
            self.gripper.sense(m.gripper_closed, self.cycles)
        self.cycles += 1

    @property
    def t(self) -> float:
        return self.sim.t


def app_config(
    config_path=None,
    *,
    seed: int | None = None,
    hole_offset_mm: tuple[float, float] | None = None,
    tilt_deg: float | None = None,
    fault: str | None = None,
) -> AppConfig:
    """The AppConfig `pipebolt demo --headless --seed N --hole-offset X,Y --tilt-deg D
    --fault K` runs with (the same overrides, through the demo's own sim_overrides)."""
    from types import SimpleNamespace

    from pipebolt.demo_cmd import sim_overrides
    from pipebolt.settings import load_config, with_updates

    args = SimpleNamespace(
        seed=seed,
        hole_offset=list(hole_offset_mm) if hole_offset_mm is not None else None,
        tilt_deg=tilt_deg,
        fault=fault,
    )
    app = load_config(config_path)
    return app.model_copy(update={"sim": with_updates(app.sim, sim_overrides(args))})

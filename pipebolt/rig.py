"""Assemble a controller and a backend from the configuration, and run them in lockstep.

This is the I/O side of the controller: it owns the loop (read -> cycle -> write) and the
clock (robot time `backend.t`). `run_until` steps the simulator as fast as the CPU allows
(robot time advances by dt per cycle) and a real-time backend at its period, on the absolute
deadlines the controller process's loop uses too.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from backends.sim.backend import SimBackend
from backends.sim.config import SimConfig
from controller.backend import Backend, Measurement, SensorBias
from controller.cycle import ControlCycle, Mode
from controller.gravity import PayloadParams
from controller.kinematics import Kinematics
from controller.payload import nominal_payload
from controller.task import hole_frame

from .backend_factory import make_backend
from .pacing import Deadlines
from .settings import AppConfig, resolve
from .telemetry import CAL_CODE, Recorder, phase_code


@dataclass
class Rig:
    app: AppConfig
    kin: Kinematics
    backend: Backend
    cycle: ControlCycle
    oMhole_nominal: pin.SE3
    nominal_payload: PayloadParams
    recorder: Recorder | None = None
    # while track_peaks: the largest |force|^2 [N^2] and |torque|^2 [(N*m)^2] on the tool
    # (squared, so the per-cycle check needs no square root)
    peak_force_sq: float = 0.0
    peak_torque_sq: float = 0.0
    track_peaks: bool = False
    deadlines: Deadlines | None = None  # headless pacing of a real-time backend
    # the simulator's injected-fault trigger (SimBackend.note_phase), None when none is armed
    note_phase: Callable[[str], None] | None = None
    wall_prev: float = 0.0  # a real-time backend: perf_counter time of the previous step
    gripper_sent: bool = True  # the last gripper command given to the backend (True: closed)

    @property
    def peak_force(self) -> float:
        """The largest |force| on the tool while track_peaks [N]."""
        return math.sqrt(self.peak_force_sq)

    @property
    def peak_torque(self) -> float:
        """The largest |torque| on the tool while track_peaks [N*m]."""
        return math.sqrt(self.peak_torque_sq)


def load_kinematics(app: AppConfig) -> Kinematics:
    r = app.controller.robot
    return Kinematics.from_robot_dir(
        resolve(r.dir),
        base_frame=r.base_frame,
        flange_frame=r.flange_frame,
        sensor_frame=r.sensor_frame,
        tool_frame=r.tool_frame,
    )


def build_rig(
    app: AppConfig,
    *,
    record: bool = True,
    kin: Kinematics | None = None,
    backend: Backend | None = None,
) -> Rig:
    """A controller on `backend` (an active one; default: a fresh simulated cell from app.sim,
    sharing `kin` with the controller)."""
    c = app.controller
    kin = kin or load_kinematics(app)
    mass, com = nominal_payload(kin.urdf_path, c.robot.sensor_frame)
    nominal = PayloadParams(mass, com, np.zeros(3), np.zeros(3))
    oMhole = hole_frame(c.task.hole_position_base, c.task.hole_normal_base)
    if backend is None:
        backend = make_backend(app, "sim", kin=kin)
    poses = kin.calibration_poses if len(kin.calibration_poses) >= 3 else None
    cycle = ControlCycle(c, kin, nominal, oMhole, poses)
    recorder = Recorder(kin.nq, c.telemetry_decimation) if record else None
    rig = Rig(app, kin, backend, cycle, oMhole, nominal, recorder)
    if isinstance(backend, SimBackend) and backend.injection is not None:
        rig.note_phase = backend.note_phase
    return rig


def step(rig: Rig) -> Measurement:
    """One lockstep cycle: read, control, write, record. Returns this cycle's measurement."""
    if rig.backend.realtime:  # the wall clock is the plant's: a late cycle is a loop stall
        now = time.perf_counter()
        if rig.wall_prev:
            rig.cycle.loop_gap(now - rig.wall_prev, getattr(rig.backend, "loop_stall_s", None))
        rig.wall_prev = now
    m = rig.backend.read()
    q_cmd = rig.cycle.update(m)
    rig.backend.write(q_cmd)
    cyc = rig.cycle
    grip = cyc.sm.gripper_cmd
    if grip != rig.gripper_sent:  # fasten mode's re-grips (never sent in one-turn mode)
        rig.backend.grip(grip)
        rig.gripper_sent = grip
    if rig.note_phase is not None and cyc.mode == Mode.ASSEMBLE:
        rig.note_phase(cyc.sm.phase.value)
    if rig.track_peaks:
        w0, w1, w2, w3, w4, w5 = cyc.wrench_tool.tolist()
        f = w0 * w0 + w1 * w1 + w2 * w2
        t = w3 * w3 + w4 * w4 + w5 * w5
        if f > rig.peak_force_sq:
            rig.peak_force_sq = f
        if t > rig.peak_torque_sq:
            rig.peak_torque_sq = t
    if rig.recorder is not None:
        code = CAL_CODE if cyc.mode == Mode.CALIBRATE else phase_code(cyc.sm.phase)
        rig.recorder.record(cyc, code)
    return m


def run_until(
    rig: Rig,
    done: Callable[[], bool],
    max_time_s: float,
    on_tick: Callable[[Rig], None] | None = None,
    tick_every_s: float = 0.5,
) -> bool:
    """Step until done() or max_time_s of robot time elapsed; returns done()."""
    t_end = rig.backend.t + max_time_s
    next_tick = rig.backend.t
    while rig.backend.t < t_end:
        paced_step(rig)
        if done():
            return True
        if on_tick is not None and rig.backend.t >= next_tick:
            on_tick(rig)
            next_tick += tick_every_s
    return done()


def paced_step(rig: Rig) -> Measurement:
    """step(), then for a real-time backend wait for the next absolute deadline (the same
    pacing as the controller process's loop); the simulator runs on at once."""
    m = step(rig)
    if rig.backend.realtime:
        if rig.deadlines is None:
            rig.deadlines = Deadlines(rig.backend.dt)
        rig.deadlines.wait(time.perf_counter())
    return m


BIAS_SETTLE_CYCLES = 50  # holding still after a hardware sensor bias, before the motion


class CalibrationStart:
    """Starts the calibration motion on a rig. A backend that can zero its F/T sensor in
    hardware (SensorBias) is biased first, and the rig holds still for BIAS_SETTLE_CYCLES."""

    def __init__(self, rig: Rig):
        self.rig = rig
        self.holding = 0
        if isinstance(rig.backend, SensorBias):
            rig.backend.bias_sensor()
            self.holding = BIAS_SETTLE_CYCLES
        else:
            rig.cycle.start_calibration()

    def pending(self) -> bool:
        """Ask once per cycle: True while the motion has not begun. The last True starts it
        (the cycle begins it in its next step)."""
        if self.holding == 0:
            return False
        self.holding -= 1
        if self.holding == 0:
            self.rig.cycle.start_calibration()
        return True


def calibrate(rig: Rig, on_tick=None) -> None:
    """Zero the sensor in hardware if the backend can (holding still while it settles), then
    run the calibration motion."""
    start = CalibrationStart(rig)
    while start.pending():
        paced_step(rig)
    paced_step(rig)
    run_until(rig, lambda: rig.cycle.mode != Mode.CALIBRATE, 120.0, on_tick)


def assemble(rig: Rig, on_tick=None, max_time_s: float = 400.0) -> None:
    rig.cycle.start_assembly()
    # The first assembly cycle's filtered wrench still carries the calibration's last value,
    # compensated with the payload from before calibration (the cycle re-seeds its filter only
    # then): not a contact force, so peaks count from the next cycle on.
    paced_step(rig)
    rig.track_peaks = True
    run_until(rig, lambda: rig.cycle.sm.finished, max_time_s, on_tick)
    rig.track_peaks = False
    run_until(rig, lambda: False, 0.2)  # a little settled tail for the plots


def give_true_payload(rig: Rig, bias_error: np.ndarray | None = None) -> None:
    """Skip the calibration motion on the simulator: hand the controller the true payload and
    the sensor bias at this moment (plus bias_error (6,) [N, N*m] if given)."""
    sim = rig.backend
    if not isinstance(sim, SimBackend):
        raise TypeError(f"give_true_payload needs the simulator, not the {sim.name} backend")
    p, b = sim.payload_true, sim.sensor.bias(sim.t)
    if bias_error is not None:
        b = b + bias_error
    rig.cycle.set_payload(PayloadParams(p.mass_kg, p.com_m, b[:3], b[3:], p.gravity_dir_base))


def sim_config_for(app: AppConfig, **sim_updates) -> AppConfig:
    """A copy of `app` with fields of its SimConfig replaced (validated)."""
    data = app.sim.model_dump()
    for key, value in sim_updates.items():
        section, _, field = key.partition(".")
        if field:
            data[section][field] = value
        else:
            data[section] = value
    return app.model_copy(update={"sim": SimConfig.model_validate(data)})


def wall_clock() -> float:
    return time.perf_counter()

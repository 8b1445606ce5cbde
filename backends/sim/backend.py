"""The simulator behind the Backend interface. Lockstep: `write(q_cmd)` advances one period.

Deterministic for a given seed: every random draw (hole pose, bias, drift, noise) comes from
one numpy Generator seeded from SimConfig.seed.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from controller.backend import BackendState, Measurement
from controller.errors import BackendError
from controller.gravity import PayloadParams
from controller.kinematics import Kinematics

from .config import Gripper, SimConfig
from .hole import HoleContact
from .injection import FaultInjection, injected
from .joints import ServoJoints
from .plant import SLIP, THETA, WRENCH, plant_step
from .plant import initial_state as plant_initial_state
from .sensor import FTSensorModel


@dataclass(frozen=True)
class HoleTruth:
    oMhole: pin.SE3  # the real hole
    offset_m: tuple[float, float]  # real - nominal, in the nominal hole plane
    tilt_rad: float


def draw_hole(nominal: pin.SE3, cfg: SimConfig, rng: np.random.Generator) -> HoleTruth:
    u = cfg.uncertainty
    dz = 0.0
    if u.hole_offset_m is not None:
        dx, dy, dz = u.hole_offset_m
        rng.uniform(size=2)  # keep the stream identical whether or not an offset is given
    else:
        r = u.offset_radius_m * math.sqrt(rng.uniform())
        a = rng.uniform(0, 2 * math.pi)
        dx, dy = r * math.cos(a), r * math.sin(a)
    tilt = math.radians(u.tilt_deg if u.tilt_deg is not None else rng.uniform(0, u.max_tilt_deg))
    tilt_axis = rng.uniform(0, 2 * math.pi)
    tilt_rot = pin.exp3(np.array([math.cos(tilt_axis), math.sin(tilt_axis), 0.0]) * tilt)
    oMhole = nominal * pin.SE3(tilt_rot, np.array([dx, dy, dz]))
    return HoleTruth(oMhole, (dx, dy), tilt)


def thread_start_phase(cfg: SimConfig) -> float:
    """The thread start [rad]: the configured one, or uniform over a turn from the seed, drawn
    from a stream of its own so that the hole, bias and noise draws stay as they were."""
    phase = cfg.thread.start_phase
    if phase == "random":
        return float(np.random.default_rng([cfg.seed, 11]).uniform(0.0, 2 * math.pi))
    return float(phase)


class SimGripper:
    """A gripper with a travel time: commanded open or closed, it is there after open_time_s
    or close_time_s; its holding force while closed (0 otherwise)."""

    def __init__(self, cfg: Gripper):
        self.cfg = cfg
        self.closed = True
        self._cmd = True
        self._t_cmd = 0.0

    @property
    def force_N(self) -> float:
        return self.cfg.holding_force_N if self.closed else 0.0

    def command(self, closed: bool, t: float) -> None:
        if closed != self._cmd:
            self._cmd, self._t_cmd = closed, t

    def step(self, t: float) -> bool | None:
        """Advance to robot time t; the new state when it changed (True: closed), else None."""
        if self._cmd == self.closed:
            return None
        travel = self.cfg.close_time_s if self._cmd else self.cfg.open_time_s
        if t - self._t_cmd + 1e-9 < travel:
            return None
        self.closed = self._cmd
        return self.closed


class SimBackend:
    name = "sim"
    realtime = False  # lockstep: write() advances one period, at any pace

    def __init__(
        self,
        cfg: SimConfig,
        kinematics: Kinematics,
        q_start: np.ndarray,
        hole_nominal: pin.SE3,
        payload_nominal: tuple[float, np.ndarray],
        dt: float = 0.001,
    ):
        self.cfg = cfg
        self.kin = kinematics
        self.dt = dt
        self.q_start = np.asarray(q_start, dtype=float)
        self.hole_nominal = hole_nominal
        self.payload_nominal = payload_nominal
        self.state = BackendState.UNCONFIGURED
        self.t = 0.0

    # ---- lifecycle -------------------------------------------------------------------------
    def configure(self) -> None:
        if self.state not in (BackendState.UNCONFIGURED, BackendState.INACTIVE):
            raise BackendError(
                f"configure() needs state unconfigured or inactive, not {self.state.value}"
            )
        cfg = self.cfg
        rng = np.random.default_rng(cfg.seed)
        self.hole = draw_hole(self.hole_nominal, cfg, rng)
        self.hMo = self.hole.oMhole.inverse()
        m0, c0 = self.payload_nominal
        slope = math.radians(cfg.payload.floor_slope_deg)
        az = math.radians(cfg.payload.floor_slope_azimuth_deg)
        g_dir = np.array(
            [math.sin(slope) * math.cos(az), math.sin(slope) * math.sin(az), -math.cos(slope)]
        )
        self.payload_true = PayloadParams(
            mass_kg=m0 * (1 + cfg.payload.mass_error),
            com_m=np.asarray(c0) + np.asarray(cfg.payload.com_error_m),
            force_bias_N=np.zeros(3),
            torque_bias_Nm=np.zeros(3),
            gravity_dir_base=g_dir,
        )
        self.sensor = FTSensorModel(cfg.sensor, self.payload_true, rng)
        self.thread_start_phase = thread_start_phase(cfg)
        self.contact = HoleContact(
            cfg.hole, cfg.contact, cfg.faults, cfg.thread, self.thread_start_phase
        )
        k = self.kin
        self.joints = ServoJoints(
            self.q_start,
            k.lower,
            k.upper,
            k.velocity_limit * cfg.servo.velocity_scale,
            cfg.servo.time_constant_s,
            self.dt,
        )
        self.sMt = k.sensor_M_tool()
        f = cfg.faults  # injected sensor/drive/loop faults; None (no cost) when none is on
        self.injection = FaultInjection(f, cfg.sensor, self.dt) if injected(f) else None
        # the plant kernel's arrays (backends/sim/plant.py)
        self._hMo = np.ascontiguousarray(self.hMo.homogeneous)
        self._sMt = np.ascontiguousarray(self.sMt.homogeneous)
        self._plant = plant_initial_state()
        self._rot_prev = np.eye(3)
        self._sMb_free = self._sMt  # unused while open (nothing reaches the sensor)
        self._contact_params = self.contact.params
        self._contact_state = self.contact.vector
        self.gripper = SimGripper(cfg.gripper)
        self._tMb: pin.SE3 | None = (
            None  # bolt in the tool frame once re-gripped (None: at the tip)
        )
        self._oMbolt_free: pin.SE3 | None = None  # where the bolt stays while the gripper is open
        self._hold_torque = cfg.gripper.holding_torque_Nm
        self._tool_prev: pin.SE3 | None = None  # last step's tool pose (the slip's turn)
        self.slip_rad = 0.0  # how far the tool has turned past the bolt in the gripper [rad]
        self.t = 0.0
        self._update_world()
        self.state = BackendState.INACTIVE

    def activate(self) -> None:
        if self.state not in (BackendState.INACTIVE, BackendState.FAULT):
            raise BackendError(f"activate() needs state inactive or fault, not {self.state.value}")
        self.state = BackendState.ACTIVE

    def deactivate(self) -> None:
        if self.state == BackendState.ACTIVE:
            self.state = BackendState.INACTIVE

    def close(self) -> None:
        self.state = BackendState.CLOSED

    # ---- cycle -----------------------------------------------------------------------------
    def read(self) -> Measurement:
        if self.state != BackendState.ACTIVE:
            raise BackendError(
                f"read() needs state active, not {self.state.value}; call activate()"
            )
        m = Measurement(
            t=self.t,
            q=self.joints.q,
            dq=self.joints.dq,
            wrench_raw=self.sensor.reading,
            wrench_fresh=self.sensor.fresh,
            gripper_closed=self.gripper.closed,
            gripper_force_N=self.gripper.force_N,
        )
        return m if self.injection is None else self.injection.measure(m)

    def write(self, q_cmd: np.ndarray) -> None:
        if self.state != BackendState.ACTIVE:
            raise BackendError(
                f"write() needs state active, not {self.state.value}; call activate()"
            )
        extra = 0
        if self.injection is not None and q_cmd.shape == self.joints.q.shape:
            q_cmd, extra = self.injection.command(self.t, self.joints.q, q_cmd)
        if q_cmd.shape != self.joints.q.shape or not self.joints.step(q_cmd):
            self.state = BackendState.FAULT
            raise BackendError(
                f"q_cmd must be {self.joints.q.shape[0]} finite numbers, got {q_cmd!r}"
            )
        self.t += self.dt
        self._update_world()
        for _ in range(extra):  # a loop stall: the drives hold the last command meanwhile
            self.joints.step(q_cmd)
            self.t += self.dt
            self._update_world()

    def grip(self, closed: bool) -> None:
        """Close or open the gripper; it gets there after its close or open time."""
        self.gripper.command(bool(closed), self.t)

    def _gripper_step(self, oMtool: pin.SE3) -> None:
        """The gripper's travel; opened, the bolt stays where it is (held by the thread); closed
        again, it is held where the tool meets it."""
        change = self.gripper.step(self.t)
        if change is None:
            return
        if not change:  # opened: the bolt stays where it was
            self._oMbolt_free = self.oMbolt.copy()
        else:  # closed: held at its pose relative to the tool
            assert self._oMbolt_free is not None
            self._tMb = oMtool.actInv(self._oMbolt_free)
            self._sMb = np.ascontiguousarray((self.sMt * self._tMb).homogeneous)
            self._oMbolt_free = None

    def _slip(self, oMtool: pin.SE3, held: bool) -> None:
        """The bolt slips in the gripper (the plant kernel found the torque above the holding
        torque): while the tool goes on turning past it the bolt stands still (its pose in the
        tool frame turns back by the tool's turn); the tool stopped, turning back or the
        gripper open, it holds again."""
        prev = self._tool_prev if self._tool_prev is not None else oMtool
        turn = float(pin.log3(prev.rotation.T @ oMtool.rotation)[2])
        if not held or turn * self._plant[SLIP] <= 0.0:
            self._plant[SLIP] = 0.0
            return
        tMb = pin.SE3.Identity() if self._tMb is None else self._tMb
        self._tMb = tMb * pin.SE3(pin.exp3(np.array([0.0, 0.0, -turn])), np.zeros(3))
        self._sMb = np.ascontiguousarray((self.sMt * self._tMb).homogeneous)
        self.slip_rad += abs(turn)

    def note_phase(self, phase: str) -> None:
        """The controller's assembly phase this cycle: the injected faults' trigger (a test
        harness hook of the simulator, called by the rig only when a fault is armed)."""
        if self.injection is not None:
            self.injection.note_phase(phase, self.t)

    def _update_world(self) -> None:
        """The world after the joints moved: forward kinematics (Pinocchio, shared with the
        controller's next cycle), then the compiled plant kernel (contact, sensor)."""
        oMtool, oMsensor, _ = self.kin.tool_state(self.joints.q)
        self._gripper_step(oMtool)
        held = self._oMbolt_free is None
        if self._plant[SLIP] != 0.0:
            self._slip(oMtool, held)
        self._tool_prev = oMtool
        if not held:
            oMbolt, sMb = self._oMbolt_free, self._sMb_free
        elif self._tMb is None:
            oMbolt, sMb = oMtool, self._sMt
        else:
            oMbolt, sMb = oMtool * self._tMb, self._sMb
        sensor = self.sensor
        i = sensor.noise_row()
        reading = np.empty(6)  # a new array per sample: a Measurement may hold the previous one
        fresh = plant_step(
            self._hMo,
            sMb,
            self.dt,
            self._plant,
            self._rot_prev,
            self._contact_params,
            self._contact_state,
            sensor.consts,
            sensor.clock,
            oMbolt.rotation,
            oMbolt.translation,
            oMsensor.rotation,
            self.t,
            sensor.noise[i],
            reading,
            held,
            self._hold_torque,
        )
        sensor.took(fresh, reading)
        self.oMtool = oMtool
        self.oMbolt = oMbolt

    @property
    def theta(self) -> float:
        """Bolt rotation about its own axis since configure() [rad]."""
        return float(self._plant[THETA])

    # ---- ground truth for tests, plots and the 3D view (never used for control) -----------
    def truth(self) -> dict:
        s = self.contact.state
        return {
            "oMhole": self.hole.oMhole,
            "hole_offset_m": self.hole.offset_m,
            "hole_tilt_rad": self.hole.tilt_rad,
            "contact_regime": s.regime,
            "engaged": s.engaged,
            "cross_threaded": s.cross_threaded,
            "thread_depth_m": s.depth,
            "wrench_on_bolt_hole": self._plant[WRENCH : WRENCH + 6].copy(),
            "bolt_theta_rad": self.theta,
            "gripper_closed": self.gripper.closed,
            "gripper_slip_rad": self.slip_rad,
            "thread_start_phase_rad": self.thread_start_phase,
            "payload": self.payload_true,
            "bias": self.sensor.bias(self.t),
        }

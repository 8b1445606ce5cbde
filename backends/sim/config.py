"""Simulator configuration: plant, sensor, plate and hole, uncertainty, injected faults."""

from __future__ import annotations

import math
from typing import Literal

from pydantic import Field, field_validator

from controller.config import NonNegative, Positive, Strict, Vec3


class ServoConfig(Strict):
    time_constant_s: Positive = Field(0.002, description="first-order lag of each position loop")
    velocity_scale: Positive = Field(1.0, description="multiplies the URDF velocity limits")


class SensorConfig(Strict):
    """ATI Axia80-like defaults (SI-500-20 calibration ranges, EtherCAT at ~1 kHz)."""

    rate_hz: Positive = Field(1000.0, description="sample rate; sample-and-hold between samples")
    noise_force_N: NonNegative = Field(0.03, description="white noise std per force axis [N]")
    noise_torque_Nm: NonNegative = Field(0.001, description="white noise std per torque axis")
    quantum_force_N: NonNegative = Field(1 / 64, description="force resolution [N]")
    quantum_torque_Nm: NonNegative = Field(1 / 2000, description="torque resolution [N*m]")
    bias_force_N: NonNegative = Field(1.0, description="initial bias, uniform in +-this [N]")
    bias_torque_Nm: NonNegative = Field(0.05, description="initial bias, uniform in +-this")
    drift_force_N_per_s: NonNegative = Field(
        2e-3, description="bias drift rate (constant direction, from the seed) [N/s]"
    )
    drift_torque_Nm_per_s: NonNegative = Field(5e-5, description="bias drift rate [N*m/s]")
    range_force_N: Positive = Field(500.0, description="saturation of the force axes [N]")
    range_torque_Nm: Positive = Field(20.0, description="saturation of the torque axes [N*m]")


class PayloadTruth(Strict):
    mass_error: float = Field(
        0.0, ge=-0.5, le=0.5, description="true tool mass = URDF mass * (1 + this)"
    )
    com_error_m: Vec3 = Field([0.0, 0.0, 0.0], description="true CoM - URDF CoM, sensor frame")
    floor_slope_deg: float = Field(
        0.0, ge=0, le=15, description="roadway slope: gravity tilted in the base frame by [deg]"
    )
    floor_slope_azimuth_deg: float = Field(0.0, description="direction of the slope [deg]")


class HoleGeometry(Strict):
    """M12x1.75 tapped hole with a 90 degree countersink; dimensions in m."""

    thread_pitch_m: Positive = 1.75e-3
    minor_diameter_m: Positive = 10.106e-3
    countersink_diameter_m: Positive = 14.0e-3
    bolt_tip_diameter_m: Positive = 9.8e-3
    pitch_diameter_m: Positive = 10.863e-3
    depth_m: Positive = 0.02
    centre_blend_m: Positive = Field(5e-5, description="rounds the countersink bottom edge")
    engage_turn_rad: Positive = Field(
        0.05, description="the seated bolt must turn forward this far before the thread catches"
    )


class ContactModel(Strict):
    plate_stiffness_N_m: Positive = Field(2.0e4, description="effective contact stiffness")
    plate_damping_Ns_m: NonNegative = Field(20.0)
    friction: NonNegative = Field(0.15, description="Coulomb coefficient bolt/plate")
    friction_speed_mps: Positive = Field(1e-3, description="tanh smoothing speed of friction")
    tip_face_tilt_rad: Positive = Field(
        2e-4,
        description=(
            "tilt of the flat bolt tip against the plate over which its centre of pressure moves "
            "from the centre to the rim (face and gripper compliance; tanh-smoothed)"
        ),
    )
    thread_axial_stiffness_N_m: Positive = Field(2.0e4)
    thread_axial_play_m: NonNegative = Field(1e-4)
    thread_lateral_stiffness_N_m: Positive = Field(2.0e4, description="flanks centre the bolt")
    thread_radial_play_m: NonNegative = Field(2e-5)
    thread_tilt_stiffness_Nm_rad: Positive = Field(6.0, description="once a full turn is in")
    thread_friction: NonNegative = Field(0.15)
    binding: NonNegative = Field(
        0.6, description="resisting torque per unit (r*|lateral force| + |tilt moment|)"
    )
    rotation_speed_rad_s: Positive = Field(0.05, description="tanh smoothing of thread friction")


class ThreadStart(Strict):
    """Where the hole's thread starts relative to the bolt's when the bolt first sits on the
    crest of the first internal thread (anchors 3-4: it rides the crest until the starts meet,
    then drops into the groove: the click)."""

    start_phase: float | Literal["random"] = Field(
        0.0,
        description=(
            "forward turn from the first seat to the thread start [rad], in [0, 2 pi); 0: "
            "catches at once, after engage_turn_rad (the paper's demo); random: uniform over a "
            "turn from the seed (its own stream: the other draws do not move)"
        ),
    )
    click_depth_m: Positive = Field(
        3e-4, description="axial drop when the starts meet, forward or backward [m]"
    )
    click_ramp_rad: Positive = Field(
        0.3,
        description=(
            "turned back past the start, the bolt rides back up onto the crest over this angle "
            "[rad], then the thread lets go"
        ),
    )

    @field_validator("start_phase")
    @classmethod
    def _in_a_turn(cls, v: float | str) -> float | str:
        if isinstance(v, float) and not 0.0 <= v < 2 * math.pi:
            raise ValueError(f"start_phase = {v}: must be in [0, 2 pi) rad or 'random'")
        return v


class Gripper(Strict):
    """The gripper at the tool flange that holds the bolt (open, close, holding force)."""

    close_time_s: NonNegative = Field(0.3, description="from the close command to closed [s]")
    open_time_s: NonNegative = Field(0.2, description="from the open command to open [s]")
    holding_force_N: Positive = Field(200.0, description="grip force when closed [N]")
    friction: Positive = Field(0.5, description="jaw-on-bolt friction coefficient")
    torque_radius_m: NonNegative = Field(
        0.012,
        description=(
            "radius the jaws' friction acts at [m]: the holding torque is friction * "
            "holding_force_N * this (default 1.2 N*m); above it the bolt slips in the gripper "
            "(the tool turns, the bolt does not); 0: it never slips"
        ),
    )

    @property
    def holding_torque_Nm(self) -> float:
        """The most torque about the bolt axis the closed gripper carries (inf: no limit)."""
        t = self.friction * self.holding_force_N * self.torque_radius_m
        return t if t > 0.0 else math.inf


class Uncertainty(Strict):
    hole_offset_m: Vec3 | None = Field(
        None,
        description=(
            "true - nominal hole position in the nominal hole frame (x, y in the plate, "
            "z out of it) [m]; None: random in the plate"
        ),
    )
    offset_radius_m: NonNegative = Field(
        0.005, description="random offset uniform in a disc of this radius [m]"
    )
    tilt_deg: float | None = Field(None, ge=0, le=10, description="hole axis tilt; None: random")
    max_tilt_deg: NonNegative = Field(1.0, description="random tilt uniform in [0, this]")


# the assembly phases an injected fault can start from (controller.assembly.Phase values)
INJECTION_PHASES = ("approach", "contact", "search", "hole_found", "screw_in", "end_of_screwing",
                    "screw_out", "retract",
                    "backspin", "regrip", "release", "back_out")  # fmt: skip
FAULT_AT = ("start", *INJECTION_PHASES)


class Faults(Strict):
    cross_thread: bool = Field(False, description="the thread starts in the wrong groove")
    jam: bool = Field(False, description="the thread seizes after jam_after_rad of rotation")
    jam_after_rad: Positive = 1.0
    jam_stiffness_Nm_rad: Positive = Field(5.0, description="the seized thread as a stop")
    no_hole: bool = Field(False, description="blind plate: there is no hole to find")
    cross_thread_lead_ratio: float = Field(0.15, gt=0, lt=1)
    cross_thread_torque_Nm_rad: Positive = Field(0.1, description="resisting torque growth")
    cross_thread_after_rad: NonNegative = Field(
        0.0,
        description="the thread runs true for this much turning, then cross-threads (a damaged "
        "thread further in); 0: wrong groove from the start",
    )
    # sensor, drive and loop faults (backends/sim/injection.py), all off by default
    sensor_stale: bool = Field(False, description="the F/T sample stops updating")
    sensor_nan: bool = Field(False, description="the F/T reading of fault_axis is NaN")
    sensor_saturated: bool = Field(
        False, description="fault_axis reads its range and the status flags it (range exceeded)"
    )
    sensor_spike: bool = Field(False, description="spike_samples samples carry spike_N more")
    tracking_error: bool = Field(False, description="drive stuck_joint stops following")
    loop_stall: bool = Field(False, description="the control loop misses stall_s of cycles")
    fault_at: Literal[FAULT_AT] = Field(  # type: ignore[valid-type]
        "search",
        description="the injected faults start fault_delay_s after the assembly enters this "
        "phase (start: after the cell is made, calibration included)",
    )
    fault_delay_s: NonNegative = Field(0.5, description="after entering fault_at [s]")
    fault_axis: Literal["fx", "fy", "fz"] = Field("fz", description="the force axis affected")
    spike_N: float = Field(300.0, ge=-1e4, le=1e4, description="added by a spike [N]")
    spike_samples: int = Field(1, ge=1, le=1000, description="samples a spike lasts")
    stuck_joint: int = Field(0, ge=0, le=5, description="the drive that stops following")
    stall_s: float = Field(0.05, gt=0, le=5.0, description="length of the loop stall [s]")


class SimConfig(Strict):
    seed: int = 0
    servo: ServoConfig = ServoConfig()
    sensor: SensorConfig = SensorConfig()
    payload: PayloadTruth = PayloadTruth()
    hole: HoleGeometry = HoleGeometry()
    contact: ContactModel = ContactModel()
    uncertainty: Uncertainty = Uncertainty()
    faults: Faults = Faults()
    thread: ThreadStart = ThreadStart()
    gripper: Gripper = Gripper()
    start: Literal["home"] = "home"

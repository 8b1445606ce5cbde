"""Typed, validated controller configuration. Units in the field descriptions, bounds in the types.

The files in config/ are loaded into these models (see pipebolt.settings); tests and the README
use those same files. The checks that need more than one field (stability of the gains at dt,
the filter below Nyquist, the spiral pitch against the capture radius) are in
controller/config_checks.py.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, ConfigDict, Field, ValidationError

from controller.axes import Bound
from controller.errors import ConfigError


def _finite(values: list[float]) -> list[float]:
    for i, v in enumerate(values):
        if not math.isfinite(v):
            raise ValueError(f"element {i} is {v}; every element must be a finite number")
    return values


def _nonzero(values: list[float]) -> list[float]:
    if not any(values):
        raise ValueError("the zero vector has no direction (any other length is normalised)")
    return values


Vec3 = Annotated[list[float], Field(min_length=3, max_length=3), AfterValidator(_finite)]
Direction3 = Annotated[Vec3, AfterValidator(_nonzero)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]
NonNegative = Annotated[float, Field(ge=0, allow_inf_nan=False)]


class Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class GainsConfig(Strict):
    """Admittance gains in the control (tool) frame: x, y, z, then rx, ry, rz (AXES).

    Every bound is the ``Bound`` in a field's type: ``GainsConfig.bounds()`` lists them for the
    admittance rule, the REST API and the dashboard.
    """

    mass: Annotated[list[float], Bound(("kg", "kg*m^2"), gt=0.0)] = Field(
        [2.0, 2.0, 2.0, 0.01, 0.01, 0.002],
        description="virtual mass [kg] (x, y, z) and inertia [kg*m^2] (rx, ry, rz)",
    )
    damping: Annotated[list[float], Bound(("N*s/m", "N*m*s/rad"), gt=0.0)] = Field(
        [400.0, 400.0, 400.0, 0.5, 0.5, 0.1],
        description="virtual damping [N*s/m] (x, y, z), [N*m*s/rad] (rx, ry, rz)",
    )
    stiffness: Annotated[list[float], Bound(("N/m", "N*m/rad"), ge=0.0)] = Field(
        [5000.0, 5000.0, 5000.0, 20.0, 20.0, 20.0],
        description=(
            "virtual stiffness [N/m] (x, y, z), [N*m/rad] (rx, ry, rz), used on spring axes; "
            "force-controlled axes of a phase use 0"
        ),
    )
    desired_wrench: Annotated[list[float], Bound(("N", "N*m"))] = Field(
        [0.0, 0.0, 5.0, 0.0, 0.0, 0.1],
        description=(
            "wrench the tool applies while screwing in [N] (x, y, z), [N*m] (rx, ry, rz): fz is "
            "the contact force of contact, search and screwing; tz the screwing torque "
            "(screw_out uses -fz, -tz)"
        ),
    )
    filter_cutoff_hz: Annotated[float, Bound(("Hz",), gt=0.0)] = Field(
        50.0,
        description="cut-off of the first-order wrench low-pass [Hz]; the loop also needs it "
        "below the Nyquist frequency 1 / (2 dt)",
    )

    @classmethod
    def bounds(cls) -> dict[str, Bound]:
        """Field name -> its Bound, in field order."""
        return {
            name: next(m for m in f.metadata if isinstance(m, Bound))
            for name, f in cls.model_fields.items()
        }

    def with_changes(self, changes: dict) -> GainsConfig:
        """These gains with some fields replaced, validated. Raises ConfigError whose ``field``
        names the field (empty if `changes` is not a non-empty dict) and whose message gives the
        value and what is allowed; unknown names list the known ones."""
        names = ", ".join(type(self).model_fields)
        if not isinstance(changes, dict) or not changes:
            raise ConfigError(f"give any of {names}")
        for key in changes:
            if key not in type(self).model_fields:
                raise ConfigError(f"unknown gain {key!r}; gains are: {names}", str(key))
        try:
            return type(self).model_validate({**self.model_dump(), **changes})
        except ValidationError as exc:
            err = exc.errors()[0]
            raise ConfigError(explain_error(err, type(self)), _dotted(err["loc"])) from None


def _dotted(loc: tuple) -> str:
    return ".".join(str(p) for p in loc)


def explain_error(err: Any, model: type[BaseModel]) -> str:
    """One pydantic error of validating `model` as 'field = value: what is allowed', the field
    a dotted path.

    A Bound's own message already names the field, element and value; an unknown key lists the
    keys allowed at that place.
    """
    loc = tuple(err["loc"])
    where = _dotted(loc)
    cause = (err.get("ctx") or {}).get("error")
    if isinstance(cause, ConfigError) and loc and str(cause).startswith(str(loc[-1])):
        return _dotted((*loc[:-1], str(cause)))
    if err["type"] == "extra_forbidden":
        known = _section(model, loc[:-1])
        allowed = f"; allowed here: {', '.join(known)}" if known else ""
        return f"{where}: unknown key{allowed}"
    msg = str(cause) if cause is not None else err["msg"]
    if err["type"] == "missing":
        return f"{where}: {msg}"
    return f"{where} = {err['input']!r}: {msg}"


def _section(model: type[BaseModel], loc: tuple) -> list[str]:
    """The field names of the nested model at `loc` (empty if `loc` is not a model)."""
    for part in loc:
        f = model.model_fields.get(str(part))
        if f is None or not (
            isinstance(f.annotation, type) and issubclass(f.annotation, BaseModel)
        ):
            return []
        model = f.annotation
    return list(model.model_fields)


def read_toml(path: Path, what: str = "config file") -> dict[str, Any]:
    """The table in the TOML file `path`; ConfigError "<what> <path> not found" or "not valid
    TOML" (with the parser's line and column) otherwise."""
    try:
        return tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{what} {path} not found") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None


class RobotConfig(Strict):
    dir: str = Field(
        "config/robots/rgm6",
        description="folder with robot.urdf and home.toml, relative to the repo root",
    )
    base_frame: str = "base_link"
    flange_frame: str = "flange"
    sensor_frame: str = "ft_sensor"
    tool_frame: str = "bolt_tip"


class TaskConfig(Strict):
    hole_position_base: Vec3 = Field(
        [0.58, 0.0, 0.40], description="nominal hole centre on the plate surface, base frame [m]"
    )
    hole_normal_base: Direction3 = Field(
        [-1.0, 0.0, 0.0],
        description="nominal plate normal, pointing out of the plate towards the robot (unit)",
    )
    standoff_m: Positive = Field(0.01, description="approach ends this far above the plate [m]")
    approach_speed_mps: Positive = Field(0.05, description="approach path speed [m/s]")
    tare_s: float = Field(
        0.2,
        ge=0.0,
        le=2.0,
        description=(
            "the approach ends holding still at the standoff for this long, in free space: the "
            "sensor bias is re-estimated from those readings (tare; 0: no tare) [s]"
        ),
    )


class PhaseTimeouts(Strict):
    approach_s: Positive = 10.0
    contact_s: Positive = 5.0
    search_s: Positive = 90.0
    hole_found_s: Positive = 5.0
    screw_in_s: Positive = 60.0
    end_of_screwing_s: Positive = 2.0
    screw_out_s: Positive = 60.0
    retract_s: Positive = 10.0
    backspin_s: Positive = 60.0  # fasten mode: turning back to the click, re-grips excluded
    regrip_s: Positive = 15.0  # fasten mode: one re-grip (open, turn the wrist back, close)
    release_s: Positive = 5.0  # fasten mode: opening the gripper to leave the bolt
    back_out_s: Positive = 60.0  # fasten mode: turning a failed bolt out, re-grips excluded


class ContactConfig(Strict):
    detect_fraction: float = Field(
        0.9, gt=0, le=1, description="contact when fz >= this * contact force ..."
    )
    hold_s: Positive = Field(0.2, description="... held for this long [s]")
    max_travel_m: Positive = Field(0.03, description="no contact within this travel: timeout [m]")
    seek_speed_mps: Positive = Field(
        0.01,
        description=(
            "speed towards the plate while seeking contact: z mass and damping are raised until "
            "the contact force over the damping gives this speed (never lowered) [m/s]"
        ),
    )
    slow_zone_m: NonNegative = Field(
        0.5e-3,
        description=(
            "the seek slows to touch_speed_mps this far above the nominal plate surface "
            "(along the nominal plate normal; it must cover the plate's position uncertainty: "
            "a tilt of 2.5 deg at 7 mm offset is 0.3 mm; 0: no slow zone) [m]"
        ),
    )
    touch_speed_mps: Positive = Field(
        1.0e-3,
        description=(
            "speed towards the plate inside the slow zone: the touch-down's force overshoot "
            "grows with contact stiffness * this (1e6 N/m: ~3 N over 5 N at 1 mm/s, 5.5 N at "
            "1.5 mm/s, 20 N at 5 mm/s) [m/s]"
        ),
    )
    design_stiffness_N_m: Positive = Field(
        4.0e4,
        description=(
            "contact stiffness the base z gains are tuned for; a stiffer contact (estimated on "
            "touch-down from the unfiltered force and the travel) scales z mass and damping up "
            "by the ratio for the rest of the assembly"
        ),
    )
    max_stiffness_scale: float = Field(
        50.0, ge=1.0, description="cap of that scale (and of the seek scale)"
    )


class SearchConfig(Strict):
    spiral: Literal["constant_speed", "archimedean"] = "constant_speed"
    pitch_m: Positive = Field(1.0e-3, description="radial growth per turn [m]")
    path_speed_mps: Positive = Field(0.006, description="constant-speed spiral path speed [m/s]")
    angular_speed_rad_s: Positive = Field(
        3.0, description="archimedean spiral (paper eq. 23) angular speed w [rad/s]"
    )
    max_radius_m: Positive = Field(0.008, description="spiral end: hole_not_found beyond [m]")
    capture_radius_m: Positive = Field(
        1.6e-3, description="lateral offset within which the drop is detected [m]"
    )
    drop_m: Positive = Field(0.4e-3, description="hole found when z drops by this much ... [m]")
    hold_s: Positive = Field(0.15, description="... for this long [s]")
    lateral_force_cap_N: Positive = Field(15.0, description="abort (force_limit) above [N]")
    contact_guard_fraction: float = Field(
        0.7,
        ge=0.0,
        lt=1.0,
        description=(
            "on a contact stiffer than contact.design_stiffness_N_m the spiral waits while fz is "
            "below this * the contact force: the slowed z loop cannot follow a floor falling "
            "away (the countersink's edge) and the spiral waits until it touches again (0: off)"
        ),
    )
    lateral_scale_exponent: float = Field(
        1.0,
        ge=0.0,
        le=1.0,
        description=(
            "on a contact stiffer than contact.design_stiffness_N_m x and y mass and damping are "
            "scaled by (z mass and damping scale) ** this while searching: the countersink's "
            "edge pulls the bolt in more slowly than the slowed z loop follows the floor down"
        ),
    )
    stiffness_slowdown_exponent: float = Field(
        0.5,
        ge=0.0,
        le=1.0,
        description=(
            "on a contact stiffer than contact.design_stiffness_N_m the spiral's speed is divided "
            "by (z mass and damping scale) ** this: the slower z loop must follow the chamfer"
        ),
    )


class HoleFoundConfig(Strict):
    settle_speed_mps: Positive = Field(
        2e-4, description="seated when the axial speed stays below this ... [m/s]"
    )
    settle_s: Positive = Field(0.3, description="... for this long [s]")


class ScrewConfig(Strict):
    mode: Literal["one_turn", "fasten"] = Field(
        "one_turn",
        description=(
            "one_turn: the paper's: screw in to the wrist limit (or target_turns), then out; "
            "fasten: find the thread start by turning back to the click, then screw in to "
            "target_turns engaged, re-gripping whenever the wrist nears its limit, and leave "
            "the bolt in"
        ),
    )
    thread_pitch_m: Positive = Field(1.75e-3, description="thread lead per turn (M12x1.75) [m]")
    target_turns: Positive = Field(1.0, description="screw_in ends after this many turns")
    min_turns: Positive = Field(
        0.75, description="the wrist limit may end screwing only after this many turns"
    )
    wrist_margin_rad: Positive = Field(
        0.03, description="screwing ends this close to the wrist joint limit [rad]"
    )
    progress_check_rad: Positive = Field(
        0.5, description="axial progress is judged after each this much rotation [rad]"
    )
    min_progress_ratio: float = Field(
        0.5, gt=0, lt=1, description="cross_thread if advance < ratio * pitch * turns"
    )
    compliance_slowdown: float = Field(
        20.0,
        ge=1,
        le=1000,
        description=(
            "while threaded, mass and damping of x, y, rx, ry are multiplied by this, so the "
            "flanks draw the bolt onto the hole axis gently instead of snapping it sideways"
        ),
    )
    dwell_s: Positive = Field(0.5, description="end_of_screwing: torque off for this long [s]")
    stall_speed_rad_s: Positive = Field(0.05, description="rotation slower than this ... [rad/s]")
    stall_s: Positive = Field(1.5, description="... for this long while torquing: jam [s]")
    jam_torque_Nm: Positive = Field(
        1.0, description="thread torque above this while screwing: jam [N*m]"
    )
    reverse_turn_margin: float = Field(
        0.5, ge=0, description="screw_out may turn back this many turns past the turned angle"
    )
    # fasten mode
    seat_torque_Nm: Positive = Field(
        0.8, description="fasten: torque above this after seat_after_turns ends it: seated [N*m]"
    )
    seat_after_turns: NonNegative = Field(
        4.0, description="fasten: the seating torque ends it only past this many turns"
    )
    backspin_torque_Nm: Positive = Field(
        0.1, description="fasten: torque turning the bolt back to find the thread start [N*m]"
    )
    backspin_force_N: Positive = Field(
        3.0, description="fasten: the light push while turning back [N]"
    )
    click_drop_m: Positive = Field(
        1.5e-4, description="fasten: an axial drop this large while turning back is the click [m]"
    )
    click_hold_s: Positive = Field(0.05, description="fasten: ... held this long [s]")
    max_backspin_turns: Positive = Field(
        1.3, description="fasten: no click within this many turns back: no thread start"
    )
    regrip_speed_rad_s: Positive = Field(
        1.5, description="fasten: the wrist turns back at this speed with the gripper open"
    )
    regrip_room_rad: Positive = Field(
        0.15, description="fasten: a re-grip leaves the wrist this far from the other limit"
    )
    grip_settle_s: NonNegative = Field(
        0.1, description="fasten: wait after the gripper reports opened or closed [s]"
    )
    on_failure: Literal["back_out", "release"] = Field(
        "back_out",
        description=(
            "fasten: a bolt in the thread that failed with cross_thread, jam or a timeout "
            "(docs/safety.md, 'Failures with a gripper'): back_out turns it out by re-gripping, "
            "judged per turn against the way in, and retracts with it (if that fails too, it is "
            "released); release opens the gripper and leaves it in the hole. Force caps, a "
            "gripper slip and a lost link always release"
        ),
    )
    back_out_clear_rad: Positive = Field(
        0.5,
        description=(
            "fasten: the back-out ends only this far back past where the thread took the bolt "
            "[rad]: short of it the bolt can sit in the play of the thread's start ramp with no "
            "axial force and still be held (a retract there pulled 70 N on a stiff thread)"
        ),
    )
    grip_torque_per_N_m: NonNegative = Field(
        0.006,
        description=(
            "the gripper's holding torque per newton of grip force (jaw friction * radius) [m]: "
            "a turn with too little advance while |tz| is at slip_fraction of this * "
            "Measurement.gripper_force_N is gripper_slip, not cross_thread (0 or a gripper "
            "force that is not measured: never)"
        ),
    )
    slip_fraction: float = Field(
        0.8, gt=0.0, le=1.0, description="... at this fraction of the holding torque or above"
    )


class RetractConfig(Strict):
    distance_m: Positive = Field(0.03, description="retract along -tool z by [m]")
    speed_mps: Positive = Field(0.02, description="retract speed [m/s]")


class SafetyConfig(Strict):
    max_force_N: Positive = Field(40.0, description="|f| above this aborts: force_limit [N]")
    max_torque_Nm: Positive = Field(3.0, description="|t| above this aborts: force_limit [N*m]")
    max_correction_m: Positive = Field(0.02, description="clamp on spring deflection [m]")
    max_correction_rad: Positive = Field(0.2, description="clamp on spring deflection [rad]")
    max_speed_mps: Positive = Field(0.05, description="clamp on correction speed [m/s]")
    max_speed_rad_s: Positive = Field(2.0, description="clamp on correction speed [rad/s]")
    sensor_timeout_s: Positive = Field(0.02, description="no fresh F/T sample for this long [s]")
    joint_limit_margin_rad: Positive = Field(0.01, description="fault this close to a limit [rad]")
    max_tracking_error_rad: Positive = Field(
        0.1, description="measured joints this far from the command: fault [rad]"
    )
    max_tool_error_m: Positive = Field(
        0.002,
        description="the tool this far from the last commanded pose: a drive is not following: "
        "hold, tracking_error [m]",
    )
    max_tool_error_rad: float = Field(
        0.02,
        gt=0.0,
        lt=math.pi,
        description="the tool turned this far from the last commanded orientation: a drive is "
        "not following: hold, tracking_error [rad] (normal runs: below 0.002 rad)",
    )
    max_cycle_gap_s: Positive = Field(
        0.02,
        description="a cycle this long after the previous one: the loop stalled and the command "
        "may have jumped: hold, loop_stall [s]",
    )

    workspace_margin_m: Positive = Field(
        0.05,
        description=(
            "workspace box of an assembly: the axis-aligned box (base frame) around the tool's "
            "position at the start of the run and the nominal hole, grown by this on every "
            "side; a commanded tool position outside it aborts: workspace_limit [m]"
        ),
    )


class OperatorLinkConfig(Strict):
    """The operator-link watchdog (pipebolt/lease.py, docs/link-protocol.md): while a run moves
    the arm, the operator's clients must renew a lease; when nobody has for link_timeout_s the
    session takes on_link_loss. Only a session with an operator link (`pipebolt serve`) arms
    it; a headless demo has no operator link and no lease."""

    link_timeout_s: float = Field(
        1.0,
        ge=0.1,
        le=60.0,
        allow_inf_nan=False,
        description="no renewal for this long while a run moves the arm: link lost [s] "
        "(>= 0.1 s: shorter trips on ordinary network jitter; <= 60 s: longer is no watchdog)",
    )
    on_link_loss: Literal["hold", "retract", "continue"] = Field(
        "hold",
        description="hold: keep the compliant hold and pause the task until POST /resume "
        "(or stop); retract: end the run with link_lost through the safe retract; "
        "continue: only record the event",
    )


class CalibrationRoutineConfig(Strict):
    joint_speed_rad_s: Positive = Field(2.0, description="speed between calibration poses")
    settle_s: Positive = Field(0.25, description="wait after arriving [s]")
    average_s: Positive = Field(0.2, description="average the reading over [s]")
    estimate_gravity_dir: bool = Field(
        True, description="also estimate the gravity direction in the base frame (sloped floor)"
    )


class IKConfig(Strict):
    damping: Positive = Field(1e-4, description="DLS damping lambda^2 far from singularities")
    max_step_rad: Positive = Field(0.02, description="largest joint step per cycle [rad]")


class ControllerConfig(Strict):
    dt: float = Field(0.001, gt=0, le=0.02, description="control period [s]")
    robot: RobotConfig = RobotConfig()
    gains: GainsConfig = GainsConfig()
    task: TaskConfig = TaskConfig()
    timeouts: PhaseTimeouts = PhaseTimeouts()
    contact: ContactConfig = ContactConfig()
    search: SearchConfig = SearchConfig()
    hole_found: HoleFoundConfig = HoleFoundConfig()
    screw: ScrewConfig = ScrewConfig()
    retract: RetractConfig = RetractConfig()
    safety: SafetyConfig = SafetyConfig()
    operator_link: OperatorLinkConfig = OperatorLinkConfig()
    calibration: CalibrationRoutineConfig = CalibrationRoutineConfig()
    ik: IKConfig = IKConfig()
    telemetry_decimation: int = Field(10, ge=1, description="record every n-th cycle")

"""The EtherCAT cell, typed and validated: interface, cycle, distributed clocks, the slaves in
ring order with their identities, per-joint scaling, the fault bounds, and the optional
gripper on two digital I/O terminals (`[gripper]`: which output drives its valve, which input
is its closed sensor).

Loaded from config/ethercat.toml (`load_ethercat_config`). The virtual bus (backends/vbus)
reads the same file, because it plays the hardware the file describes. Unknown keys are
refused; every error names the file, the field, the value and what is allowed.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from controller.config import read_toml
from controller.errors import ConfigError

U32 = Annotated[int, Field(ge=0, le=0xFFFFFFFF)]
Positive = Annotated[float, Field(gt=0, allow_inf_nan=False)]

DEFAULT_PATH = Path(__file__).resolve().parents[2] / "config" / "ethercat.toml"

# the identities the contract of the bus names (docs/ethercat.md); the config may override them
KOLLMORGEN_VENDOR = 0x0000006A
RGM_PRODUCT = 0x00524D47  # "RGM": unverified, the real RGM product code is not public
ATI_VENDOR = 0x00000732
AXIA80_PRODUCT = 0x26483053
BECKHOFF_VENDOR = 0x00000002
EL2008_PRODUCT = 0x07D83052  # 8-channel digital output, 24 V
EL1008_PRODUCT = 0x03F03052  # 8-channel digital input, 24 V


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Identity(_Strict):
    vendor_id: U32 = Field(description="SII vendor id (0x1018:01)")
    product_code: U32 = Field(description="SII product code (0x1018:02)")
    revision: U32 | None = Field(
        None, description="SII revision (0x1018:03); omitted: any revision is accepted"
    )


class JointSlave(Identity):
    """A CiA 402 servo drive in cyclic synchronous position mode, one per arm joint."""

    role: Literal["joint"] = "joint"
    name: str = Field(min_length=1, description="joint label used in messages, e.g. 'a1'")
    vendor_id: U32 = KOLLMORGEN_VENDOR
    product_code: U32 = RGM_PRODUCT
    counts_per_rev: int = Field(
        2**20, gt=0, le=2**31, description="encoder increments per motor revolution (0x608F)"
    )
    gear_ratio: Positive = Field(
        101.0, description="motor revolutions per joint revolution (0x6091:01 / 0x6091:02)"
    )
    sign: Literal[1, -1] = Field(1, description="+1 or -1: joint direction against the counts")
    offset_rad: float = Field(
        0.0, ge=-2 * math.pi, le=2 * math.pi, description="joint angle at 0 counts [rad]"
    )
    quick_stop_deceleration_rad_s2: Positive = Field(
        20.0, description="quick stop ramp, written to 0x6085 in counts/s^2 [rad/s^2]"
    )


class SensorSlave(Identity):
    """The ATI Axia80 EtherCAT F/T sensor."""

    role: Literal["ft_sensor"] = "ft_sensor"
    name: str = Field("ft", min_length=1)
    vendor_id: U32 = ATI_VENDOR
    product_code: U32 = AXIA80_PRODUCT


class DigitalOutSlave(Identity):
    """A digital output terminal without a mailbox (Beckhoff EL2008): one bit per channel,
    fixed PDOs, process data sized from its SII (channel 1 = bit 0 of its output byte)."""

    role: Literal["digital_out"] = "digital_out"
    name: str = Field(min_length=1)
    vendor_id: U32 = BECKHOFF_VENDOR
    product_code: U32 = EL2008_PRODUCT
    channels: int = Field(8, ge=1, le=64, description="output channels (bits)")


class DigitalInSlave(Identity):
    """A digital input terminal without a mailbox (Beckhoff EL1008)."""

    role: Literal["digital_in"] = "digital_in"
    name: str = Field(min_length=1)
    vendor_id: U32 = BECKHOFF_VENDOR
    product_code: U32 = EL1008_PRODUCT
    channels: int = Field(8, ge=1, le=64, description="input channels (bits)")


Slave = Annotated[
    JointSlave | SensorSlave | DigitalOutSlave | DigitalInSlave, Field(discriminator="role")
]
ROLES = ("joint", "ft_sensor", "digital_out", "digital_in")


class GripperConfig(_Strict):
    """The pneumatic bolt gripper: a valve on a digital output, a closed sensor on a digital
    input. `valve_energized` says what the energized valve does: "open" (default) is a
    spring-closing gripper, which holds the bolt with the output off, i.e. at power-on, in
    SAFE-OP and after the terminal's SM watchdog (a bus fault never drops the bolt)."""

    valve: str = Field(min_length=1, description="name of the digital_out slave of the valve")
    valve_channel: int = Field(ge=1, le=64, description="its channel, 1 = the first")
    valve_energized: Literal["open", "close"] = Field(
        "open", description="what the valve does when its output is on: open or close the jaws"
    )
    closed_sensor: str = Field(
        min_length=1, description="name of the digital_in slave of the closed sensor"
    )
    closed_sensor_channel: int = Field(ge=1, le=64, description="its channel, 1 = the first")
    follow_timeout_s: Positive = Field(
        0.6,
        description="the closed sensor must follow the valve within this time (above the "
        "gripper's travel time), else a gripper fault [s]",
    )
    holding_force_N: Positive | None = Field(
        None,
        description="nominal holding force reported while closed [N]; omitted: not measured "
        "(Measurement.gripper_force_N is NaN)",
    )

    def valve_bit(self, closed: bool) -> bool:
        """The valve output for a gripper command (True: closed)."""
        return closed != (self.valve_energized == "open")


class EtherCATConfig(_Strict):
    interface: str = Field(
        "", description="network interface of the bus (e.g. 'enp3s0'); --ifname overrides it"
    )
    cycle_s: float = Field(
        0.001, ge=1.25e-4, le=0.01, description="process-data cycle [s], 125 us .. 10 ms"
    )
    dc: bool = Field(False, description="distributed clocks: SYNC0 on the DC-capable drives")
    dc_shift_s: float = Field(
        0.0, ge=0.0, description="SYNC0 shift after the cycle start [s], < cycle_s"
    )
    frame_timeout_s: float = Field(
        0.002, gt=0.0, le=0.02, description="receive_processdata timeout per cycle [s]"
    )
    wkc_error_cycles: int = Field(
        3,
        ge=1,
        le=1000,
        description="cycles in a row with the working counter low or no frame -> fault",
    )
    loop_stall_s: float = Field(
        0.02,
        gt=0.0,
        le=1.0,
        description="the master's loop may leave the bus without a frame this long; a later "
        "cycle is a loop stall: the controller holds (loop_stall) [s]",
    )
    sensor_stale_cycles: int = Field(
        10, ge=2, le=10000, description="F/T sample counter unchanged this many cycles -> fault"
    )
    following_error_rad: Positive = Field(
        0.05, description="|0x60F4 following error actual| above this -> fault [rad, joint side]"
    )
    fault_reaction: Literal["quick_stop", "hold"] = Field(
        "quick_stop",
        description=(
            "on a fault: 'quick_stop' sends controlword 0x0002 to every drive; 'hold' keeps the "
            "drives enabled with the target frozen at the actual position"
        ),
    )
    quick_stop_option_code: int = Field(
        2,
        ge=0,
        le=8,
        description=(
            "0x605A written at bring-up: 2 = ramp then switch on disabled, 6 = ramp and stay in "
            "quick stop active (CiA 402 0..8)"
        ),
    )
    enable_step_timeout_s: Positive = Field(
        0.5, description="time box of each CiA 402 enable step (shutdown, switch on, ...) [s]"
    )
    fault_reset_tries: int = Field(3, ge=1, le=10, description="fault reset edges before giving up")
    slaves: list[Slave] = Field(
        min_length=1, description="every slave in ring order (SOEM position 1 first)"
    )
    gripper: GripperConfig | None = Field(
        None, description="the bolt gripper on the I/O terminals; omitted: no gripper"
    )

    @model_validator(mode="after")
    def _check(self) -> EtherCATConfig:
        if self.dc_shift_s >= self.cycle_s:
            raise ValueError(
                f"dc_shift_s = {self.dc_shift_s} must be below cycle_s = {self.cycle_s}"
            )
        names = [s.name for s in self.slaves]
        dup = sorted({n for n in names if names.count(n) > 1})
        if dup:
            raise ValueError(f"slave names must be unique; repeated: {', '.join(dup)}")
        sensors = [s.name for s in self.slaves if s.role == "ft_sensor"]
        if len(sensors) > 1:
            raise ValueError(f"at most one ft_sensor slave is allowed, found {sensors}")
        if not self.joints:
            raise ValueError("no slave has role 'joint'; the arm needs at least one drive")
        if self.gripper is not None:
            self._check_gripper(self.gripper)
        return self

    def _check_gripper(self, g: GripperConfig) -> None:
        for what, name, ch, kind in (
            ("gripper.valve", g.valve, g.valve_channel, DigitalOutSlave),
            ("gripper.closed_sensor", g.closed_sensor, g.closed_sensor_channel, DigitalInSlave),
        ):
            s = next((s for s in self.slaves if s.name == name), None)
            if not isinstance(s, kind):
                role = kind.model_fields["role"].default
                have = [s.name for s in self.slaves if isinstance(s, kind)] or "none"
                raise ValueError(
                    f"{what} = {name!r} must name a slave with role {role!r}; those are: {have}"
                )
            if ch > s.channels:
                raise ValueError(f"{what}_channel = {ch}: slave {name!r} has {s.channels}")

    @property
    def joints(self) -> list[JointSlave]:
        return [s for s in self.slaves if isinstance(s, JointSlave)]

    @property
    def sensor(self) -> SensorSlave | None:
        return next((s for s in self.slaves if isinstance(s, SensorSlave)), None)

    def position(self, name: str) -> int:
        """The 0-based ring index of the slave called `name`."""
        return next(i for i, s in enumerate(self.slaves) if s.name == name)


def load_ethercat_config(path: str | Path | None = None) -> EtherCATConfig:
    """Read and validate the TOML file; errors name the file, field, value and what is allowed."""
    path = Path(path) if path is not None else DEFAULT_PATH
    data = read_toml(path, "EtherCAT config file")
    return parse_ethercat_config(data, str(path))


def parse_ethercat_config(data: dict, source: str = "<dict>") -> EtherCATConfig:
    try:
        return EtherCATConfig.model_validate(data)
    except ValidationError as exc:
        lines = [_describe(e) for e in exc.errors()]
        raise ConfigError(
            f"{source}: invalid EtherCAT configuration:\n  " + "\n  ".join(lines)
        ) from None


def _describe(err: dict) -> str:
    loc = ".".join(str(p) for p in err["loc"] if p not in ROLES)
    if err["type"] == "extra_forbidden":
        return f"{loc}: unknown key (value {err['input']!r}); check the spelling"
    allowed = ", ".join(repr(r) for r in ROLES)
    if err["type"] == "union_tag_invalid":
        return f"{loc}.role = {err['input'].get('role')!r}: allowed roles are {allowed}"
    if err["type"] == "union_tag_not_found":
        return f"{loc}: the key 'role' is missing; allowed roles are {allowed}"
    if not loc:
        return err["msg"].removeprefix("Value error, ")
    return f"{loc} = {err['input']!r}: {err['msg']}"

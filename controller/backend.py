"""What every backend (simulator, EtherCAT) implements. No I/O here: just the interface.

Lifecycle, as in ros2_control's hardware components::

    UNCONFIGURED --configure()--> INACTIVE --activate()--> ACTIVE --deactivate()--> INACTIVE
    any state --close()--> CLOSED;  an error while ACTIVE --> FAULT (activate() recovers)

`read()` and `write()` are only valid when ACTIVE. A backend never blocks longer than one period
in `read()`; pacing is the runner's job, except that a fieldbus backend may wait for its
distributed clock there. A `realtime` backend (hardware) must be stepped at its period dt; a
lockstep one (the simulator) advances one period per `write()` at whatever pace it is stepped.

The gripper that holds the bolt (`grip(closed)`, Measurement.gripper_closed and
gripper_force_N) is part of every backend: the simulator models it; the EtherCAT backend maps it
to a digital output (valve) and input (closed sensor) of an I/O terminal when configured.

Optional capabilities, checked with `isinstance(backend, ...)`: `GroundTruth` (the simulator's
true hole and payload, for tests, plots and summaries; never control input) and `SensorBias`
(a hardware tare of the F/T sensor).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np


class BackendState(enum.Enum):
    UNCONFIGURED = "unconfigured"
    INACTIVE = "inactive"
    ACTIVE = "active"
    FAULT = "fault"
    CLOSED = "closed"


class FaultKind(enum.StrEnum):
    """What failed when a Measurement is not ok; the controller's result code follows it."""

    SENSOR = "sensor"  # the F/T sensor (its status, stale or clipped data): sensor_fault
    DRIVE = "drive"  # a joint drive (fault, left operation enabled, following error): drive_fault
    BUS = "bus"  # the fieldbus (working counter, lost frames, a slave out of OP): bus_fault
    GRIPPER = "gripper"  # the gripper's closed sensor did not follow its valve: gripper_fault


@dataclass
class Measurement:
    """One cycle's input. Arrays are owned by the backend and may be reused next cycle."""

    t: float  # robot time [s]
    q: np.ndarray  # joint positions [rad]
    dq: np.ndarray  # joint velocities [rad/s]
    wrench_raw: np.ndarray  # raw F/T reading, ATI load convention (docs/conventions.md) [N, N*m]
    wrench_fresh: bool = True  # a new sensor sample arrived since the last read
    ok: bool = True  # drives enabled and sensor healthy
    fault: str = ""  # reason when not ok
    fault_kind: FaultKind = FaultKind.SENSOR  # what failed, when not ok
    gripper_closed: bool = True  # the gripper holds the bolt (a backend without one: always)
    gripper_force_N: float = math.nan  # its holding force; NaN: not measured


@runtime_checkable
class Backend(Protocol):
    name: str
    dt: float  # control period [s]
    t: float  # robot time [s]: cycles since configure() * dt
    realtime: bool  # must be stepped at its period (hardware); False: lockstep, any pace
    state: BackendState

    def configure(self) -> None: ...

    def activate(self) -> None: ...

    def read(self) -> Measurement: ...

    def write(self, q_cmd: np.ndarray) -> None: ...

    def grip(self, closed: bool) -> None:
        """Command the gripper at the tool flange: close (hold the bolt) or open (let go of it,
        it stays in the thread). Takes effect over the gripper's travel time; read() reports
        gripper_closed once it is closed. Raises BackendError when the backend has no gripper
        configured."""
        ...

    def deactivate(self) -> None: ...

    def close(self) -> None: ...


@runtime_checkable
class GroundTruth(Protocol):
    """A backend that knows the true state of its world (the simulator)."""

    def truth(self) -> dict: ...


@runtime_checkable
class SensorBias(Protocol):
    """A backend whose F/T sensor can be zeroed in hardware."""

    def bias_sensor(self) -> None:
        """Zero the F/T sensor's reading in hardware at the current pose. Takes effect within a
        few cycles, during which read() reports wrench_fresh=False."""
        ...

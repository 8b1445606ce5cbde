"""ATI Axia80 EtherCAT F/T sensor: the wrench from counts (counts per force and per torque are
read from the sensor by SDO at start, never hard-coded), the status code (0x6010) with readable
names, stale-sample detection, and the bias (tare) command on Control 1.

Pure: the backend feeds in the decoded inputs and sends the Control 1 word it gets back.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

CPF_INDEX, CPF_SUB = 0x2021, 0x37  # counts per force (DINT)
CPT_INDEX, CPT_SUB = 0x2021, 0x38  # counts per torque (DINT)

STATUS_BUSY = 1 << 3
STATUS_NAMES = {
    31: "any error",
    30: "sensing range exceeded",
    29: "calibration checksum error",
    28: "simulated error",
    27: "gage out of range",
    26: "gage out-of-range warning",
    5: "hardware/stack error",
    3: "busy",
    2: "broken gage",
    1: "supply voltage out of range",
    0: "internal temperature out of range",
}
# bit 31, or any of these: the wrench cannot be trusted (26 is only a warning, 3 only busy)
STATUS_ERRORS = (1 << 31) | sum(1 << b for b in (0, 1, 2, 5, 27, 29, 30))

CONTROL1_SET_BIAS = 1 << 0


def status_is_error(status: int) -> bool:
    return bool(status & STATUS_ERRORS)


def describe_status(status: int) -> str:
    """'0x80000004 (any error, broken gage)'."""
    names = [STATUS_NAMES.get(b, f"bit {b}") for b in range(31, -1, -1) if status >> b & 1]
    return f"0x{status:08X} ({', '.join(names) or 'ok'})"


@dataclass(frozen=True)
class Calibration:
    counts_per_force: int  # 0x2021:37 [counts/N]
    counts_per_torque: int  # 0x2021:38 [counts/(N*m)]

    def __post_init__(self) -> None:
        if self.counts_per_force <= 0 or self.counts_per_torque <= 0:
            raise ValueError(
                f"the sensor reports counts per force {self.counts_per_force} and counts per "
                f"torque {self.counts_per_torque} (0x2021:37/38); both must be > 0"
            )

    @property
    def scale(self) -> np.ndarray:
        """Per axis N (or N*m) per count, Fx Fy Fz Tx Ty Tz."""
        f, t = 1.0 / self.counts_per_force, 1.0 / self.counts_per_torque
        return np.array([f, f, f, t, t, t])

    def wrench(self, counts, out: np.ndarray) -> np.ndarray:
        """Raw wrench [N, N*m] (ATI load convention, sensor frame) into `out`."""
        np.multiply(counts, self.scale, out=out)
        return out


class StaleDetector:
    """The sample counter must change: `update` returns how many cycles in a row it did not."""

    def __init__(self, limit_cycles: int):
        self.limit_cycles = limit_cycles
        self.reset()

    def reset(self) -> None:
        self.last: int | None = None
        self.unchanged = 0

    def update(self, counter: int) -> int:
        self.unchanged = self.unchanged + 1 if counter == self.last else 0
        self.last = counter
        return self.unchanged

    @property
    def stale(self) -> bool:
        return self.unchanged >= self.limit_cycles


class BiasPhase(enum.Enum):
    IDLE = "idle"
    PULSE = "pulse"  # Control 1 bit 0 set
    SETTLE = "settle"  # cleared; waiting for status bit 3 (busy) to clear
    FAILED = "failed"


class BiasCommand:
    """Set bias (tare): Control 1 bit 0 held for `pulse_cycles` (>= 2), then cleared; done when
    the busy bit is clear again, after at least `min_settle_cycles` (busy may rise late).
    Gives up after `timeout_cycles` of busy."""

    def __init__(
        self, pulse_cycles: int = 2, min_settle_cycles: int = 3, timeout_cycles: int = 500
    ):
        if pulse_cycles < 2:
            raise ValueError(f"pulse_cycles = {pulse_cycles}: the bias bit needs >= 2 cycles")
        self.pulse_cycles = pulse_cycles
        self.min_settle_cycles = min_settle_cycles
        self.timeout_cycles = timeout_cycles
        self.phase = BiasPhase.IDLE
        self.done_count = 0  # biases completed, for callers that wait
        self._n = 0

    def request(self) -> None:
        self.phase, self._n = BiasPhase.PULSE, 0

    @property
    def busy(self) -> bool:
        return self.phase in (BiasPhase.PULSE, BiasPhase.SETTLE)

    def control1(self, status: int) -> int:
        """Control 1 for this cycle, given this cycle's status word."""
        self._n += 1
        if self.phase == BiasPhase.PULSE:
            if self._n <= self.pulse_cycles:
                return CONTROL1_SET_BIAS
            self.phase, self._n = BiasPhase.SETTLE, 1
        if self.phase == BiasPhase.SETTLE:
            if status & STATUS_BUSY:
                if self._n > self.timeout_cycles:
                    self.phase = BiasPhase.FAILED
            elif self._n >= self.min_settle_cycles:
                self.phase = BiasPhase.IDLE
                self.done_count += 1
        return 0

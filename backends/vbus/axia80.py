"""An emulated ATI Axia80-M20 EtherCAT F/T sensor (ethercat.md section 3).

Per cycle the plant calls `sample(wrench_raw, fresh)` with the simulator's reading [N, N*m]
(the sensor's own raw value, bias and drift included). The sensor reports counts =
round(value * counts per unit) minus its internal bias, a status word and a sample counter
that advances with every new sample.

Control 1 (0x7010:01): a rising edge of bit 0 sets the bias (tare): for BIAS_SAMPLES samples
status bit 3 (busy) is set while the sensor averages its raw counts; it then subtracts that
average from every later sample. Bit 2 clears the bias. Control 2 (0x7010:02) bit 31 is the
simulated error, mirrored in status bit 28 (and bit 31, "any error"). Injected status bits are
ORed in (error bits also set bit 31); a stalled sensor freezes its counter and its data.
"""

from __future__ import annotations

import math

import numpy as np

from .od import (
    OP,
    Access,
    DataType,
    Entry,
    ObjectDictionary,
    PdoDir,
    communication_objects,
    map_word,
    record,
    var,
)

ATI_VENDOR = 0x00000732
AXIA80_PRODUCT = 0x26483053
AXIA80_REVISION = 0x00000001
DEVICE_NAME = "Axia80-M20"

# status word 0x6010 bits (ATI manual p.38)
ST_TEMPERATURE = 1 << 0
ST_SUPPLY = 1 << 1
ST_BROKEN_GAGE = 1 << 2
ST_BUSY = 1 << 3
ST_HW_ERROR = 1 << 5
ST_GAGE_WARNING = 1 << 26
ST_GAGE_RANGE = 1 << 27
ST_SIMULATED = 1 << 28
ST_CAL_CHECKSUM = 1 << 29
ST_RANGE_EXCEEDED = 1 << 30
ST_ANY_ERROR = 1 << 31
ERROR_BITS = (
    ST_TEMPERATURE
    | ST_SUPPLY
    | ST_BROKEN_GAGE
    | ST_HW_ERROR
    | ST_GAGE_RANGE
    | ST_SIMULATED
    | ST_CAL_CHECKSUM
    | ST_RANGE_EXCEEDED
)

CTRL1_SET_BIAS = 1 << 0
CTRL1_CLEAR_BIAS = 1 << 2
CTRL2_SIMULATED_ERROR = 1 << 31
BIAS_SAMPLES = 4  # samples the tare takes (busy bit 3 set meanwhile)

# calibration 0 = SI-500-20: Fx, Fy, Fz [N], Tx, Ty, Tz [N*m]
RANGES = (500.0, 500.0, 900.0, 20.0, 20.0, 20.0)

RX_MAPPING = [map_word(0x7010, 1, 32), map_word(0x7010, 2, 32)]
TX_MAPPING = [map_word(0x6000, k, 32) for k in range(1, 7)] + [
    map_word(0x6010, 0, 32),
    map_word(0x6020, 0, 32),
]
I32_MAX = (1 << 31) - 1


def axia_od(cpf: int, cpt: int, serial: str, *, vendor, product, revision) -> ObjectDictionary:
    d, tx, rx = DataType, PdoDir.TX, PdoDir.RX
    comm = communication_objects(
        device_type=0x00000000,
        name=DEVICE_NAME,
        hw_version="1",
        sw_version="vbus 1.0",
        vendor=vendor,
        product=product,
        revision=revision,
        serial=int.from_bytes(serial.encode()[:4].ljust(4, b"\0"), "little"),
        rx_pdos={0x1601: RX_MAPPING},
        tx_pdos={0x1A00: TX_MAPPING},
    )
    per_unit = (cpf, cpf, cpf, cpt, cpt, cpt)
    max_counts = {
        0x31 + k: Entry(
            f"max counts {ax}", d.I32, value=min(I32_MAX, round(RANGES[k] * per_unit[k]))
        )
        for k, ax in enumerate(("Fx", "Fy", "Fz", "Tx", "Ty", "Tz"))
    }
    calibration = {
        0x01: Entry("serial number", d.STRING, value=serial, size=8),
        0x02: Entry("calibration part number", d.STRING, value="SI-500-20", size=30),
        0x03: Entry("calibration family", d.STRING, value="ECAT", size=4),
        0x2F: Entry("force units", d.U8, value=1),  # N
        0x30: Entry("torque units", d.U8, value=2),  # N-m
        **max_counts,
        0x37: Entry("counts per force", d.I32, value=cpf),
        0x38: Entry("counts per torque", d.I32, value=cpt),
    }
    readings = {
        k: Entry(f"{ax} counts", d.I32, pdo=tx)
        for k, ax in enumerate(("Fx", "Fy", "Fz", "Tx", "Ty", "Tz"), start=1)
    }
    controls = {
        1: Entry("control 1", d.U32, Access.RW, pdo=rx),
        2: Entry("control 2", d.U32, Access.RW, pdo=rx),
    }
    return ObjectDictionary(
        [
            *comm,
            record(0x2021, "calibration", calibration),
            record(0x6000, "reading data", readings),
            var(0x6010, "status code", d.U32, pdo=tx),
            var(0x6020, "sample counter", d.U32, pdo=tx),
            record(0x7010, "control codes", controls),
        ]
    )


class Axia80:
    """The sensor. cpf / cpt: counts per N and per N*m (0x2021:37 / :38)."""

    def __init__(
        self,
        *,
        counts_per_force: int = 1_000_000,
        counts_per_torque: int = 1_000_000,
        serial: str = "FT-VBUS1",
        vendor: int = ATI_VENDOR,
        product: int = AXIA80_PRODUCT,
        revision: int = AXIA80_REVISION,
    ):
        if counts_per_force <= 0 or counts_per_torque <= 0:
            raise ValueError(
                f"counts per force/torque must be > 0, got {counts_per_force}, {counts_per_torque}"
            )
        self.od = axia_od(
            counts_per_force,
            counts_per_torque,
            serial,
            vendor=vendor,
            product=product,
            revision=revision,
        )
        self.per_unit = np.array([counts_per_force] * 3 + [counts_per_torque] * 3, dtype=float)
        self.bias_counts = np.zeros(6, dtype=np.int64)
        self.raw_counts = np.zeros(6, dtype=np.int64)
        self._bias_acc = np.zeros(6, dtype=np.int64)
        self._bias_left = 0
        self._prev_ctrl1 = 0
        self.injected_status = 0
        self.stalled = False
        self.samples = 0  # new samples taken (the counter, unless stalled)

    # ---- bus side ---------------------------------------------------------------------------
    def set_al_state(self, state: int) -> None:
        self.od.al_state = state

    def apply_outputs(self, data, offset: int = 0) -> None:
        if self.od.al_state == OP:
            self.od.unpack_outputs(data, offset)

    def pack_inputs(self, buf, offset: int = 0) -> None:
        self.od.pack_inputs(buf, offset)

    # ---- fault injection --------------------------------------------------------------------
    def inject_status(self, bits: int) -> None:
        """OR `bits` into every status word from now on (0 clears the injection)."""
        if not 0 <= bits <= 0xFFFFFFFF:
            raise ValueError(f"status bits must fit in 32 bits, got {bits:#x}")
        self.injected_status = bits

    # ---- cycle ------------------------------------------------------------------------------
    def sample(self, wrench_raw: np.ndarray, fresh: bool = True) -> None:
        """One cycle: the simulator's raw reading (6,) [N, N*m]; `fresh` when it is a new one."""
        od = self.od
        ctrl1 = int(od[0x7010, 1])
        if ctrl1 & CTRL1_SET_BIAS and not self._prev_ctrl1 & CTRL1_SET_BIAS:
            self._bias_left = BIAS_SAMPLES
            self._bias_acc[:] = 0
        if ctrl1 & CTRL1_CLEAR_BIAS:
            self.bias_counts[:] = 0
            self._bias_left = 0
        self._prev_ctrl1 = ctrl1
        if fresh and not self.stalled:
            self.raw_counts = np.rint(np.asarray(wrench_raw) * self.per_unit).astype(np.int64)
            self._take_bias_sample()
            counts = np.clip(self.raw_counts - self.bias_counts, -I32_MAX - 1, I32_MAX)
            for k in range(6):
                od[0x6000, k + 1] = int(counts[k])
            self.samples += 1
            od[0x6020] = self.samples & 0xFFFFFFFF
        od[0x6010] = self.status(wrench_raw)

    def _take_bias_sample(self) -> None:
        if self._bias_left <= 0:
            return
        self._bias_acc += self.raw_counts
        self._bias_left -= 1
        if self._bias_left == 0:
            self.bias_counts = np.rint(self._bias_acc / BIAS_SAMPLES).astype(np.int64)

    @property
    def busy(self) -> bool:
        return self._bias_left > 0

    def status(self, wrench_raw: np.ndarray) -> int:
        st = self.injected_status
        if self.busy:
            st |= ST_BUSY
        if int(self.od[0x7010, 2]) & CTRL2_SIMULATED_ERROR:
            st |= ST_SIMULATED
        if range_exceeded(wrench_raw):
            st |= ST_RANGE_EXCEEDED
        if st & ERROR_BITS:
            st |= ST_ANY_ERROR
        return st

    def wrench(self) -> np.ndarray:
        """What a master decodes from the current inputs [N, N*m] (for tests)."""
        counts = np.array([int(self.od[0x6000, k]) for k in range(1, 7)], dtype=float)
        return counts / self.per_unit


def range_exceeded(w) -> bool:
    """ATI's combined-load check (manual p.39) for SI-500-20."""
    fx, fy, fz, tx, ty, tz = (float(v) for v in w)
    a = math.hypot(fx, fy) / RANGES[0] + abs(tz) / RANGES[5]
    b = abs(fz) / RANGES[2] + math.hypot(tx, ty) / RANGES[3]
    return a > 1.05 or b > 1.05

"""Telemetry recording: one row every `decimation` cycles into growing numpy blocks, CSV out.

Columns (SI units; wrenches compensated, tool frame, applied convention, docs/conventions.md):
t, phase, fx..tz (filtered), fx_des..tz_des, x, y, z (bolt tip in base), q1..qn,
spiral_x, spiral_y (task frame), axial (travel into the hole since contact), turns.
"""

from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from controller.assembly import PHASE_CODES, Phase

PHASE_NAMES = {code: p.value for p, code in PHASE_CODES.items()}
CAL_CODE = -1  # rows recorded during calibration
_BLOCK = 8192


class Recorder:
    def __init__(self, nq: int, decimation: int = 10):
        self.nq = nq
        self.decimation = decimation
        self.columns = (
            ["t", "phase", "fx", "fy", "fz", "tx", "ty", "tz"]
            + ["fx_des", "fy_des", "fz_des", "tx_des", "ty_des", "tz_des"]
            + ["x", "y", "z"]
            + [f"q{i + 1}" for i in range(nq)]
            + ["spiral_x", "spiral_y", "axial", "turns"]
        )
        self._blocks: list[np.ndarray] = []
        self._buf = np.empty((_BLOCK, len(self.columns)))
        self._n = 0
        self._count = 0
        self._swaps = 0  # blocks filled so far; lets another thread read a consistent snapshot

    def record(self, cycle, phase_code: int) -> None:
        """Sample the cycle's state every `decimation` calls."""
        self._count += 1
        if self._count < self.decimation:
            return
        self._count = 0
        row = self._buf[self._n]
        row[0] = cycle.t
        row[1] = phase_code
        row[2:8] = cycle.wrench_tool
        row[8:14] = cycle.wrench_desired
        row[14:17] = cycle.oMtool.translation
        k = 17 + self.nq
        row[17:k] = cycle.q_cmd
        sm = cycle.sm
        sx, sy = sm.task_xy(cycle.oMtool)
        row[k : k + 4] = (sx, sy, sm.axial(cycle.oMtool), sm.turned / (2 * np.pi))
        self._n += 1
        if self._n == _BLOCK:
            self._blocks.append(self._buf)
            self._buf = np.empty_like(self._buf)
            self._n = 0
            self._swaps += 1

    def array(self) -> np.ndarray:
        return np.vstack([*self._blocks, self._buf[: self._n]])

    def column(self, name: str) -> np.ndarray:
        return self.array()[:, self.columns.index(name)]

    def rows_from(self, start: int) -> tuple[np.ndarray, int]:
        """Rows [start, end) recorded so far and `end`; safe to call from another thread while
        `record` runs (filled blocks are never written again; the row being written is left
        out)."""
        while True:
            swaps = self._swaps
            n = self._n
            buf = self._buf
            blocks = self._blocks[:swaps]
            if swaps == self._swaps:
                break
        end = swaps * _BLOCK + max(n - 1, 0)
        if start >= end:
            return np.empty((0, len(self.columns))), start
        parts = [*blocks, buf[: max(n - 1, 0)]]
        return np.vstack(parts)[start:end], end

    def csv_rows(self, data: np.ndarray):
        """The CSV rows (lists of strings) of recorded rows, as write_csv writes them."""
        for row in data:
            code = int(row[1])
            name = "calibrate" if code == CAL_CODE else PHASE_NAMES.get(code, "")
            yield [f"{row[0]:.3f}", name, *(f"{v:.6g}" for v in row[2:])]

    def write_csv(self, path: str | Path) -> None:
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(self.columns)
            w.writerows(self.csv_rows(self.array()))


def phase_code(phase: Phase) -> int:
    return PHASE_CODES[phase]

"""A run's telemetry as the MCAP writer reads it: the Recorder's rows, or the stored CSV.

Both give the same thing: the Recorder's columns (pipebolt.telemetry), one float row per
sample, and the phase of each row by name ("calibrate" while calibrating)."""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from controller.errors import PipeboltError

from ..telemetry import CAL_CODE, PHASE_NAMES, Recorder

REQUIRED = ("t", "phase", "fx", "fz", "tz", "fx_des", "x", "y", "z", "spiral_x", "axial", "turns")


class TelemetryError(PipeboltError):
    """A telemetry CSV the MCAP writer cannot read."""


def phase_name(code: float) -> str:
    c = int(code)
    return "calibrate" if c == CAL_CODE else PHASE_NAMES.get(c, "")


@dataclass(frozen=True)
class Telemetry:
    columns: list[str]
    data: np.ndarray  # (rows, columns) floats, SI units; the phase column is not used
    phases: list[str]  # the phase of each row
    oMtask: pin.SE3 | None = None  # the task frame, when known (else fitted: recording.scene)

    @classmethod
    def from_recorder(cls, rec: Recorder, oMtask: pin.SE3 | None = None) -> Telemetry:
        """A finished run's rows; oMtask: its state machine's task frame (None before contact)."""
        data = rec.array()
        phases = [phase_name(c) for c in data[:, 1].tolist()]
        return cls(list(rec.columns), data, phases, None if oMtask is None else oMtask.copy())

    @classmethod
    def from_csv(cls, body: bytes) -> Telemetry:
        """The CSV Recorder.write_csv wrote (the run store's BLOB, a demo's telemetry.csv)."""
        rows = list(csv.reader(io.StringIO(body.decode())))
        if not rows:
            raise TelemetryError("the telemetry CSV is empty (no header)")
        columns = rows[0]
        missing = [c for c in REQUIRED if c not in columns]
        if missing:
            raise TelemetryError(
                f"the telemetry CSV has no column {', '.join(missing)}; its columns are: "
                f"{', '.join(columns)}"
            )
        ip = columns.index("phase")
        phases = [r[ip] for r in rows[1:]]
        try:
            data = np.array(
                [[0.0 if i == ip else float(v) for i, v in enumerate(r)] for r in rows[1:]],
                dtype=float,
            ).reshape(len(rows) - 1, len(columns))
        except ValueError as exc:
            raise TelemetryError(
                f"the telemetry CSV has a row that is not numbers: {exc}"
            ) from None
        return cls(columns, data, phases)

    def __len__(self) -> int:
        return len(self.data)

    @property
    def nq(self) -> int:
        return sum(1 for c in self.columns if c[:1] == "q" and c[1:].isdigit())

    def col(self, name: str) -> np.ndarray:
        return self.data[:, self.columns.index(name)]

    def block(self, first: str, n: int) -> np.ndarray:
        """n adjacent columns from `first` (e.g. the six of a wrench)."""
        i = self.columns.index(first)
        return self.data[:, i : i + n]

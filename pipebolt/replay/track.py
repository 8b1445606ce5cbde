"""A recorded run in memory, whatever it was read from (pipebolt/replay/load.py): one row per
telemetry sample (100 Hz, the Recorder's columns, pipebolt/telemetry.py) as numpy arrays.

Pure: building a track from columns, and what the replay derives from the rows (the task frame,
the located hole) without a controller. SI units, frames as docs/conventions.md.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from controller.errors import PipeboltError

WRENCH = ("fx", "fy", "fz", "tx", "ty", "tz")
WRENCH_DES = tuple(f"{c}_des" for c in WRENCH)
TIP = ("x", "y", "z")
TASK = ("spiral_x", "spiral_y", "axial", "turns")
# the phases after the search that have a located hole (the search sets it when it leaves)
AFTER_HOLE_FOUND = ("hole_found", "screw_in", "end_of_screwing", "screw_out")


class ReplayError(PipeboltError, ValueError):
    """A replay source that is not a recorded run (or has no telemetry); the message says why."""


@dataclasses.dataclass(frozen=True)
class RunInfo:
    """What is known of the run besides its rows (run store summary, MCAP metadata)."""

    source: str  # what was read: "run 12 of var/runs.sqlite", a file name
    run_id: int | None = None
    result: str | None = None  # result code at the end: ok, jam, ...
    reason: str = ""
    state: str | None = None  # finished | stopped | fault | interrupted


@dataclasses.dataclass(frozen=True)
class Track:
    """N rows in increasing robot time. Wrenches compensated, filtered, tool frame [N, N*m];
    tip: bolt tip in base [m]; q: commanded joints [rad] in URDF file order; spiral: tip in the
    task plane [m]; axial: travel into the hole since contact [m]; turns [1]."""

    t: np.ndarray  # (N,) robot time since the session started [s]
    phase: np.ndarray  # (N,) phase names (str): calibrate, approach, ..., done
    wrench: np.ndarray  # (N, 6)
    wrench_desired: np.ndarray  # (N, 6)
    tip: np.ndarray  # (N, 3)
    q: np.ndarray  # (N, nq)
    spiral: np.ndarray  # (N, 2)
    axial: np.ndarray  # (N,)
    turns: np.ndarray  # (N,)
    info: RunInfo

    def __len__(self) -> int:
        return len(self.t)

    @property
    def t0(self) -> float:
        return float(self.t[0])

    @property
    def t1(self) -> float:
        return float(self.t[-1])

    def index(self, t: float) -> int:
        """The last row at or before robot time t (clamped to the rows)."""
        i = int(np.searchsorted(self.t, t, side="right")) - 1
        return min(max(i, 0), len(self.t) - 1)


def from_columns(names: list[str], data: np.ndarray, phases: list[str], info: RunInfo) -> Track:
    """A track from the Recorder's columns: `data` (N, C) floats in the order of `names`
    (`phase` may be among them, it is then ignored), `phases` the N phase names."""
    col = {n: i for i, n in enumerate(names)}
    required = ("t", *WRENCH, *WRENCH_DES, *TIP, *TASK)
    missing = [n for n in required if n not in col]
    nq = 0
    while f"q{nq + 1}" in col:
        nq += 1
    if nq == 0:
        missing.append("q1..qn")
    if missing:
        raise ReplayError(
            f"{info.source}: not a pipebolt telemetry table, missing columns {', '.join(missing)}"
            f" (a run has t, phase, fx..tz, fx_des..tz_des, x, y, z, q1..qn, {', '.join(TASK)})"
        )

    def cols(keys) -> np.ndarray:
        return np.ascontiguousarray(data[:, [col[k] for k in keys]], dtype=float)

    return make_track(
        t=data[:, col["t"]],
        phase=phases,
        wrench=cols(WRENCH),
        wrench_desired=cols(WRENCH_DES),
        tip=cols(TIP),
        q=cols([f"q{i + 1}" for i in range(nq)]),
        spiral=cols(TASK[:2]),
        axial=data[:, col["axial"]],
        turns=data[:, col["turns"]],
        info=info,
    )


def make_track(*, t, phase, info: RunInfo, **arrays) -> Track:
    """Checks shapes and time order; rows are kept in time order (a stable sort if needed)."""
    t = np.asarray(t, dtype=float)
    if t.ndim != 1 or len(t) == 0:
        raise ReplayError(f"{info.source}: the run has no telemetry rows")
    if not np.all(np.isfinite(t)):
        raise ReplayError(f"{info.source}: telemetry time t has non-finite values")
    order = np.argsort(t, kind="stable")
    out = {"t": t[order], "phase": np.asarray(phase, dtype=str)[order]}
    for name, a in arrays.items():
        a = np.asarray(a, dtype=float)
        if len(a) != len(t):
            raise ReplayError(f"{info.source}: {name} has {len(a)} rows, t has {len(t)}")
        out[name] = a[order]
    return Track(info=info, **out)


def task_frame(
    track: Track, rot_at: Callable[[int], np.ndarray] | None = None
) -> tuple[int, np.ndarray, np.ndarray] | None:
    """(first row, origin (3,) in base [m], rotation (3, 3) base <- task) of the task frame,
    or None if the run never reached the search.

    The controller freezes the task frame at contact (controller/assembly/task_frame.py) and
    records the tip in it (spiral x, y, axial); the rows from the search on hold
    tip_base = origin + R @ (x, y, axial), so R and origin are the least-squares rigid fit
    (Kabsch) of those pairs. The search's spiral spans the task plane; a plane fixes R.
    A search too short to span a plane (the hole found at once): R is `rot_at(first row)`,
    the tool's orientation then (the task axes are the reference orientation at contact,
    which the tool holds within its tracking error), or None without `rot_at`."""
    rows = np.flatnonzero(track.phase == "search")
    if len(rows) == 0:
        return None
    first = int(rows[0])
    local = np.column_stack([track.spiral[first:], track.axial[first:]])
    base = track.tip[first:]
    lc, bc = local.mean(0), base.mean(0)
    if len(local) >= 3 and np.linalg.matrix_rank(local - lc, tol=1e-6) >= 2:
        u, _, vt = np.linalg.svd((local - lc).T @ (base - bc))
        d = np.sign(np.linalg.det(vt.T @ u.T))
        rot = vt.T @ np.diag([1.0, 1.0, d]) @ u.T
    elif rot_at is not None:
        rot = np.asarray(rot_at(first), dtype=float)
    else:
        return None
    return first, bc - rot @ lc, rot


def located_hole(track: Track) -> tuple[int, tuple[float, float]] | None:
    """(first row, hole x, y in the task plane [m]) where the search found the hole: the tip's
    spiral position on the first row after it (rows are 10 ms apart), or None."""
    rows = np.flatnonzero(np.isin(track.phase, AFTER_HOLE_FOUND))
    if len(rows) == 0:
        return None
    i = int(rows[0])
    return i, (float(track.spiral[i, 0]), float(track.spiral[i, 1]))


def phase_spans(track: Track) -> list[tuple[str, float, float]]:
    """(phase, t_start, t_end) of each run of equal phase names, in order."""
    change = np.flatnonzero(track.phase[1:] != track.phase[:-1]) + 1
    starts = np.concatenate([[0], change])
    ends = np.concatenate([change, [len(track)]])
    return [
        (str(track.phase[s]), float(track.t[s]), float(track.t[e - 1]))
        for s, e in zip(starts, ends, strict=True)
    ]

"""The replay's clock and its frames, apart from viser (pipebolt/replay/view.py draws them).

``Playhead``: robot time as a function of wall time, with play / pause, speed and seek; the
wall clock is passed in (``clock() -> s``), so it is tested with a fake one.
``Frames``: the telemetry message (the dict pipebolt/snapshot.py sends the live view) of a
track at any robot time, interpolated between the 100 Hz rows, so that a slow replay still
moves at the view's rate. The tool orientation is forward kinematics of the recorded q (the
CSV records the tip position only); task frame and located hole come from the rows
(replay.track.task_frame, located_hole).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import pinocchio as pin

from ..snapshot import wxyz
from .track import ReplayError, Track, located_hole, task_frame

MIN_SPEED, MAX_SPEED = 0.05, 16.0
SPEEDS = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)  # the panel's choices
STATE = "replay"  # the state the view shows (no controller behind it)


def check_speed(speed: float) -> float:
    if not (isinstance(speed, int | float) and MIN_SPEED <= speed <= MAX_SPEED):
        raise ReplayError(f"speed {speed!r}: must be within [{MIN_SPEED:g}, {MAX_SPEED:g}] x")
    return float(speed)


class Playhead:
    """Robot time in [t0, t1]. Playing: t = anchor + speed * (clock() - anchor_wall); at t1 it
    pauses there, or with ``loop`` starts again at t0. Thread-safe (GUI callbacks and the viz
    thread). ``version`` counts the jumps (seek, loop): the view rebuilds what it accumulates
    (travelled path, plots) when it changes."""

    def __init__(
        self,
        t0: float,
        t1: float,
        *,
        clock: Callable[[], float] = time.monotonic,
        speed: float = 1.0,
        start: float | None = None,
        loop: bool = False,
    ) -> None:
        if not t1 >= t0:
            raise ReplayError(f"time range [{t0}, {t1}]: the end is before the start")
        self.t0, self.t1 = float(t0), float(t1)
        self.clock = clock
        self.loop = loop
        self._lock = threading.Lock()
        self._speed = check_speed(speed)
        self._anchor = self._clamp(self.t0 if start is None else start)
        self._wall = clock()
        self._playing = False
        self.version = 0

    def _clamp(self, t: float) -> float:
        return min(max(float(t), self.t0), self.t1)

    def _now(self) -> float:
        """Robot time now (lock held); handles the end (pause or loop)."""
        if not self._playing:
            return self._anchor
        wall = self.clock()
        t = self._anchor + self._speed * (wall - self._wall)
        if t < self.t1:
            return t
        span = self.t1 - self.t0
        if self.loop and span > 0:
            t = self.t0 + (t - self.t0) % span
            self.version += 1
        else:
            t, self._playing = self.t1, False
        self._anchor, self._wall = t, wall
        return t

    def time(self) -> float:
        with self._lock:
            return self._now()

    def state(self) -> tuple[float, bool, int]:
        """(time, playing, version), read together."""
        with self._lock:
            t = self._now()
            return t, self._playing, self.version

    @property
    def playing(self) -> bool:
        with self._lock:
            self._now()
            return self._playing

    @property
    def speed(self) -> float:
        return self._speed

    def play(self) -> None:
        with self._lock:
            t = self._now()
            if t >= self.t1 and not self._playing:  # at the end: play again from the start
                t = self.t0
                self.version += 1
            self._anchor, self._wall, self._playing = t, self.clock(), True

    def pause(self) -> None:
        with self._lock:
            self._anchor, self._wall, self._playing = self._now(), self.clock(), False

    def toggle(self) -> bool:
        """Play if paused, pause if playing; returns whether it plays now."""
        if self.playing:
            self.pause()
        else:
            self.play()
        return self.playing

    def seek(self, t: float) -> None:
        with self._lock:
            self._now()
            self._anchor, self._wall = self._clamp(t), self.clock()
            self.version += 1

    def set_speed(self, speed: float) -> None:
        speed = check_speed(speed)
        with self._lock:
            self._anchor, self._wall = self._now(), self.clock()
            self._speed = speed


class Frames:
    """Telemetry messages of `track` at any robot time. tool_wxyz: (N, 4) tool orientation of
    every row, (w, x, y, z) in base (Frames.tool_orientations computes it from the q)."""

    def __init__(self, track: Track, tool_wxyz: np.ndarray) -> None:
        self.track = track
        self.tool_wxyz = np.asarray(tool_wxyz, dtype=float)
        task = task_frame(track, self._tool_rotation)
        self._task_row = len(track) if task is None else task[0]
        self._task: tuple[list[float], list[float]] | None = None
        if task is not None:
            self._task = (task[1].tolist(), wxyz(task[2]))
        hole = located_hole(track)
        self._hole_row, self._hole = (len(track), None) if hole is None else hole
        self._end_row = len(track) - 1
        self.seq = 0

    def _tool_rotation(self, row: int) -> np.ndarray:
        w, x, y, z = self.tool_wxyz[row].tolist()
        return pin.Quaternion(w, x, y, z).toRotationMatrix()

    @staticmethod
    def tool_orientations(track: Track, kin: Any) -> np.ndarray:
        """(N, 4) tool orientations (w, x, y, z) from the recorded q by forward kinematics
        (kin: controller.kinematics.Kinematics of the run's robot)."""
        if track.q.shape[1] != kin.nq:
            raise ReplayError(
                f"{track.info.source}: the rows have {track.q.shape[1]} joints, the robot "
                f"model has {kin.nq} (replay it with the --config of the robot it ran on)"
            )
        return np.array([wxyz(kin.frame_pose(q, kin.tool_frame).rotation) for q in track.q])

    def at(self, t: float) -> dict[str, Any]:
        """The message at robot time t: rows i and i + 1 around t interpolated (positions,
        wrenches, q linearly; the orientation normalised-linearly); phase of row i."""
        tr = self.track
        i = tr.index(t)
        j = min(i + 1, len(tr) - 1)
        span = tr.t[j] - tr.t[i]
        a = 0.0 if span <= 0 else min(max((t - tr.t[i]) / span, 0.0), 1.0)

        def mix(arr: np.ndarray) -> np.ndarray:
            return arr[i] + a * (arr[j] - arr[i])

        qa, qb = self.tool_wxyz[i], self.tool_wxyz[j]
        quat = qa + a * (np.copysign(1.0, qa @ qb) * qb - qa)
        quat /= np.linalg.norm(quat)
        sx, sy = mix(tr.spiral)
        self.seq += 1
        return {
            "type": "telemetry",
            "seq": self.seq,
            "t": float(t),
            "state": STATE,
            "phase": str(tr.phase[i]),
            "result": tr.info.result if i == self._end_row else None,
            "run_id": tr.info.run_id,
            "q": mix(tr.q).tolist(),
            "tool_position": mix(tr.tip).tolist(),
            "tool_wxyz": quat.tolist(),
            "wrench": mix(tr.wrench).tolist(),
            "wrench_desired": mix(tr.wrench_desired).tolist(),
            "spiral": {
                "x": float(sx),
                "y": float(sy),
                "radius": math.hypot(sx, sy),
                "planned_pitch": None,
            },
            "task_origin": self._task[0] if self._task and i >= self._task_row else None,
            "task_wxyz": self._task[1] if self._task and i >= self._task_row else None,
            "located_hole": list(self._hole) if self._hole and i >= self._hole_row else None,
            "turns": float(mix(tr.turns)),
            "axial": float(mix(tr.axial)),
        }

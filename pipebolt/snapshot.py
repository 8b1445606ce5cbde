"""The controller session's two views of its cycle: one telemetry message (docs/link-protocol.md),
built on the loop thread, sent by the link to the server and fanned out to the browsers; and
the status that `status` answers (GET /api/v1/status)."""

from __future__ import annotations

import math
import time

import numpy as np
import pinocchio as pin

from controller.cycle import ControlCycle, Mode

from .pacing import LoopStats


def telemetry_snapshot(
    cyc: ControlCycle,
    *,
    seq: int,
    state: str,
    run_id: int | None,
    q: np.ndarray,
    stats: LoopStats,
) -> dict:
    sm = cyc.sm
    oMtool = cyc.oMtool
    task = sm.oMtask
    sx, sy = sm.task_xy(oMtool)
    located = sm.located_hole_task
    return {
        "type": "telemetry",
        "seq": seq,
        "t": cyc.t,
        "mono": time.monotonic(),  # CLOCK_MONOTONIC when sampled: latency measurements
        "state": state,
        "phase": "calibrate" if cyc.mode == Mode.CALIBRATE else sm.phase.value,
        "result": sm.result.value or None,
        "run_id": run_id,
        "q": q.tolist(),
        "tool_position": oMtool.translation.tolist(),
        "tool_wxyz": wxyz(oMtool.rotation),
        "wrench": cyc.wrench_tool.tolist(),
        "wrench_desired": cyc.wrench_desired.tolist(),
        "spiral": {
            "x": sx,
            "y": sy,
            "radius": sm.metrics.get("spiral_radius_m", 0.0) if sm.metrics else 0.0,
            "planned_pitch": sm.spiral.pitch,
        },
        "task_origin": None if task is None else task.translation.tolist(),
        "task_wxyz": None if task is None else wxyz(task.rotation),
        "located_hole": None if located is None else [float(located[0]), float(located[1])],
        "turns": sm.turned / (2 * math.pi),
        "axial": sm.axial(oMtool),
        "loop": {
            "rate_hz": round(stats.rate_hz, 1),
            "overrun_fraction": stats.overruns / max(1, stats.cycles),
        },
    }


def status_view(
    cyc: ControlCycle,
    *,
    state: str,
    run_id: int | None,
    backend: str,
    priority: str,
    stats: LoopStats,
    fault: dict | None,
) -> dict:
    calibrating = cyc.mode == Mode.CALIBRATE
    sm = cyc.sm
    return {
        "state": state,
        "phase": "calibrate" if calibrating else sm.phase.value,
        "result": sm.result.value or None,
        "reason": sm.reason or cyc.fault or None,
        "backend": backend,
        "run_id": run_id,
        "calibration_progress": cyc.calibration.progress if calibrating else None,
        "priority": priority,
        "loop": stats.as_dict(),
        "fault": fault,
    }


def wxyz(rot: np.ndarray) -> list[float]:
    """Unit quaternion of a rotation matrix in (w, x, y, z) order (docs/conventions.md)."""
    x, y, z, w = pin.Quaternion(rot).coeffs().tolist()  # Pinocchio order is x, y, z, w
    return [w, x, y, z]

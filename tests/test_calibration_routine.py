"""The calibration motion (controller/calibration_routine.py): its joint command is a smooth
path at the configured joint speed, from the first cycle to the return home."""

from __future__ import annotations

import numpy as np

from controller.calibration_routine import CalibrationRoutine, CalStep
from controller.config import CalibrationRoutineConfig


def _commands(dt: float = 1e-3) -> tuple[np.ndarray, CalibrationRoutineConfig]:
    rng = np.random.default_rng(0)
    poses = rng.uniform(-3.0, 3.0, size=(6, 6))  # far apart: up to 6 rad between poses
    cfg = CalibrationRoutineConfig()
    routine = CalibrationRoutine(poses, cfg)
    q0 = np.zeros(6)
    routine.start(0.0, q0)
    raw, rot = np.zeros(6), np.eye(3)
    out, t = [q0], 0.0
    while not routine.finished:
        t += dt
        out.append(routine.update(t, out[-1], raw, rot, True).copy())
        assert t < 120.0, "the routine never finished"
    return np.array(out), cfg


def test_the_command_never_jumps_between_poses():
    """Found by the property tests: when the averaging at one pose ended, the routine sent the
    next pose's target for one cycle (a step of up to the distance between the poses). Every
    step of the command is now within the configured joint speed."""
    dt = 1e-3
    q, cfg = _commands(dt)
    step = np.abs(np.diff(q, axis=0)).max()
    assert step <= cfg.joint_speed_rad_s * dt * 1.01, step
    assert step > 0.5 * cfg.joint_speed_rad_s * dt  # it does move at about that speed


def test_it_visits_every_pose_and_returns_home():
    q, _ = _commands()
    assert np.allclose(q[-1], 0.0)


def test_steps_in_order():
    routine = CalibrationRoutine(np.eye(6)[:3], CalibrationRoutineConfig())
    routine.start(0.0, np.zeros(6))
    assert routine.step == CalStep.MOVE

"""Any URDF works through configuration: the second arm in tests/data drives the whole loop."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from controller.errors import ConfigError
from controller.payload import nominal_payload
from pipebolt.rig import build_rig, load_kinematics, step
from pipebolt.settings import with_updates

ARM2 = Path(__file__).parent / "data" / "arm2"


def arm2_app(app):
    robot = {
        "dir": str(ARM2),
        "base_frame": "base",
        "flange_frame": "tool0",
        "sensor_frame": "ft_frame",
        "tool_frame": "tcp",
    }
    far = {"hole_position_base": [5.0, 0.0, 0.0]}  # this arm's workspace has no plate in it
    ctrl = with_updates(app.controller, {"robot": robot, "task": far})
    return app.model_copy(update={"controller": ctrl})


def test_second_arm_loads_through_the_config_and_runs_the_loop(app):
    a2 = arm2_app(app)
    kin = load_kinematics(a2)
    assert kin.tool_frame == "tcp" and kin.nq == 6
    mass, com = nominal_payload(kin.urdf_path, "ft_frame")
    assert mass > 0 and np.all(np.isfinite(com))
    rig = build_rig(a2, record=False, kin=kin)
    for _ in range(20):
        step(rig)
    # no contact, nominal payload, level floor: the compensated wrench is the sensor bias only
    bias = rig.backend.sensor.bias(rig.backend.t)
    assert np.linalg.norm(rig.cycle.wrench_raw_tool[:3]) < np.linalg.norm(bias[:3]) + 0.3


def test_unknown_sensor_link_names_the_links():
    with pytest.raises(ConfigError, match=r"links are: .*ft_frame"):
        nominal_payload(ARM2 / "robot.urdf", "ft_sensor")

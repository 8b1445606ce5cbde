"""Every robot model in config/robots/ loads cleanly and is physically plausible."""

import logging
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest
import yourdfpy

from controller.kinematics import Kinematics

ROOT = Path(__file__).resolve().parents[1]
ROBOT_DIRS = sorted(p for p in (ROOT / "config" / "robots").iterdir() if p.is_dir())
FRAMES = ("base_link", "flange", "ft_sensor", "bolt_tip")


@pytest.fixture(params=ROBOT_DIRS, ids=[p.name for p in ROBOT_DIRS])
def robot_dir(request) -> Path:
    return request.param


def test_there_is_a_robot():
    assert "rgm6" in [p.name for p in ROBOT_DIRS]


def test_model_loads_without_warnings(robot_dir, capfd, caplog):
    with warnings.catch_warnings(), caplog.at_level(logging.WARNING):
        warnings.simplefilter("error")
        kin = Kinematics.from_robot_dir(robot_dir)
        urdf = yourdfpy.URDF.load(str(robot_dir / "robot.urdf"), build_scene_graph=True)
        assert urdf.validate()
    out, err = capfd.readouterr()
    assert out == "" and err == ""
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING]
    for name in FRAMES:
        assert name in kin.frames
    assert kin.q_home is not None and kin.within_limits(kin.q_home)


def test_package_files_exist(robot_dir):
    for name in ("robot.urdf", "home.toml", "README.md", "LICENSE", "CHANGELOG.md"):
        assert (robot_dir / name).is_file(), name
    home = tomllib.loads((robot_dir / "home.toml").read_text())
    assert "q_home" in home and "calibration_poses" in home


def test_inertias_are_physical(robot_dir):
    """Every link inertial: positive mass, positive definite, triangle inequality."""
    urdf = yourdfpy.URDF.load(str(robot_dir / "robot.urdf"))
    for link in urdf.robot.links:
        if link.inertial is None:
            continue
        assert link.inertial.mass > 0, link.name
        eig = np.linalg.eigvalsh(link.inertial.inertia)
        assert eig.min() > 0, link.name
        assert eig[0] + eig[1] >= eig[2] * (1 - 1e-9), link.name


def test_joint_limits_are_set(robot_dir):
    kin = Kinematics.from_robot_dir(robot_dir)
    assert np.all(kin.lower < kin.upper)
    assert np.all(kin.velocity_limit > 0) and np.all(kin.effort_limit > 0)


def test_flange_z_is_the_last_axis_pointing_away(robot_dir):
    kin = Kinematics.from_robot_dir(robot_dir)
    flange = kin.model.frames[kin.frame_id("flange")]
    last = kin.model.joints[flange.parentJoint].idx_v
    J = kin.jacobian(kin.q_home, "flange", pin.LOCAL)
    np.testing.assert_allclose(J[:, last], [0, 0, 0, 0, 0, 1], atol=1e-12)  # turns about z
    z_in_joint = flange.placement.rotation[:, 2]
    assert flange.placement.translation @ z_in_joint > 0  # and points away from the arm


def test_gravity_holds_within_the_effort_limits(robot_dir):
    kin = Kinematics.from_robot_dir(robot_dir)
    data = kin.model.createData()
    rng = np.random.default_rng(0)
    worst = np.zeros(kin.nq)
    for _ in range(500):
        q = rng.uniform(kin.lower, kin.upper)
        worst = np.maximum(worst, np.abs(pin.computeGeneralizedGravity(kin.model, data, q)))
    assert np.all(worst < 0.5 * kin.effort_limit)


def test_rgm6_tool_payload():
    """The bolt gripper: 0.8-1.0 kg, centre of mass a few mm off the axis and ~50 mm out."""
    urdf = yourdfpy.URDF.load(str(ROOT / "config" / "robots" / "rgm6" / "robot.urdf"))
    tool = urdf.link_map["bolt_gripper"].inertial
    assert 0.8 <= tool.mass <= 1.0
    com = tool.origin[:3, 3]
    assert 0.002 <= np.hypot(com[0], com[1]) <= 0.01
    assert 0.04 <= com[2] <= 0.06

"""Kinematics: Jacobians against finite differences, FK/IK round trips, limits, home pose."""

from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from controller.errors import ConfigError, FrameNotFoundError, IKError
from controller.kinematics import Kinematics

ROOT = Path(__file__).resolve().parents[1]
RGM6 = ROOT / "config" / "robots" / "rgm6"
ARM2 = ROOT / "tests" / "data" / "arm2" / "robot.urdf"
ARM2_FRAMES = dict(
    base_frame="base", flange_frame="tool0", sensor_frame="ft_frame", tool_frame="tcp"
)


def load_rgm6() -> Kinematics:
    return Kinematics.from_robot_dir(RGM6)


def load_arm2() -> Kinematics:
    return Kinematics(ARM2, **ARM2_FRAMES)


ARMS = {"rgm6": load_rgm6, "arm2": load_arm2}


@pytest.fixture(params=list(ARMS))
def kin(request) -> Kinematics:
    return ARMS[request.param]()


@pytest.fixture(scope="module")
def rgm6() -> Kinematics:
    return load_rgm6()


def random_q(kin: Kinematics, rng: np.random.Generator, shrink: float = 0.9) -> np.ndarray:
    mid, half = (kin.upper + kin.lower) / 2, (kin.upper - kin.lower) / 2
    return mid + shrink * half * rng.uniform(-1, 1, kin.nq)


def tool_at(kin: Kinematics, angle: float, dp=(0.0, 0.0, 0.0), rotvec=(0.0, 0.0, 0.0)) -> pin.SE3:
    """Home tool pose turned by `angle` [rad] about its own z, then moved in its own frame."""
    oMhome = kin.frame_pose(kin.q_home, kin.tool_frame)
    turn = pin.SE3(pin.exp3(np.array([0.0, 0.0, angle])), np.zeros(3))
    return oMhome * pin.SE3(pin.exp3(np.asarray(rotvec, float)), np.asarray(dp, float)) * turn


# ---- Jacobians -------------------------------------------------------------------------------
def fd_jacobian(kin, q, frame, reference, eps=1e-6):
    J = np.zeros((6, kin.nq))
    for i in range(kin.nq):
        dq = np.zeros(kin.nq)
        dq[i] = eps
        Mp, Mm = kin.frame_pose(q + dq, frame), kin.frame_pose(q - dq, frame)
        if reference == pin.LOCAL:
            M0 = kin.frame_pose(q, frame)
            J[:, i] = (pin.log6(M0.actInv(Mp)).vector - pin.log6(M0.actInv(Mm)).vector) / (2 * eps)
        else:  # LOCAL_WORLD_ALIGNED: origin velocity and angular velocity in base axes
            J[:3, i] = (Mp.translation - Mm.translation) / (2 * eps)
            J[3:, i] = pin.log3(Mp.rotation @ Mm.rotation.T) / (2 * eps)
    return J


@pytest.mark.parametrize("reference", [pin.LOCAL, pin.LOCAL_WORLD_ALIGNED], ids=["LOCAL", "LWA"])
def test_jacobian_matches_finite_differences(kin, reference):
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = random_q(kin, rng)
        for frame in (kin.flange_frame, kin.sensor_frame, kin.tool_frame):
            J = kin.jacobian(q, frame, reference)
            assert J.shape == (6, kin.nq)
            np.testing.assert_allclose(J, fd_jacobian(kin, q, frame, reference), atol=1e-6)


def test_default_jacobian_reference_is_local_world_aligned(kin):
    q = random_q(kin, np.random.default_rng(2))
    J_lwa = kin.jacobian(q, kin.tool_frame)
    R = kin.frame_pose(q, kin.tool_frame).rotation
    J_local = kin.jacobian(q, kin.tool_frame, pin.LOCAL)
    np.testing.assert_allclose(J_lwa[:3], R @ J_local[:3], atol=1e-12)
    np.testing.assert_allclose(J_lwa[3:], R @ J_local[3:], atol=1e-12)


# ---- forward kinematics ----------------------------------------------------------------------
def test_tool_state_matches_frame_pose_and_jacobian(kin):
    """tool_state's single pass must not reuse placements from an earlier call."""
    rng = np.random.default_rng(3)
    fresh = ARMS["rgm6" if kin.tool_frame == "bolt_tip" else "arm2"]()
    for _ in range(5):
        q_old, q = random_q(kin, rng), random_q(kin, rng)
        kin.frame_pose(q_old, kin.flange_frame)
        oMtool, oMsensor, J = kin.tool_state(q)
        assert oMtool.isApprox(fresh.frame_pose(q, kin.tool_frame), 1e-12)
        assert oMsensor.isApprox(fresh.frame_pose(q, kin.sensor_frame), 1e-12)
        np.testing.assert_allclose(J, fresh.jacobian(q, kin.tool_frame, pin.LOCAL), atol=1e-12)


def test_tool_state_returns_independent_poses(kin):
    rng = np.random.default_rng(4)
    q1, q2 = random_q(kin, rng), random_q(kin, rng)
    oMtool1 = kin.tool_state(q1)[0]
    kept = pin.SE3(oMtool1)
    kin.tool_state(q2)
    assert oMtool1.isApprox(kept)


def test_tool_state_cache_follows_q_in_place_changes(kin):
    """The cached result is keyed on q's values: changing q in place gives a fresh pass."""
    rng = np.random.default_rng(7)
    q = random_q(kin, rng)
    first = kin.tool_state(q)
    assert kin.tool_state(q.copy()) is first  # same values: no second forward pass
    kin.frame_pose(random_q(kin, rng), kin.flange_frame)  # other queries leave it valid
    assert kin.tool_state(q)[0].isApprox(first[0], 1e-12)
    q[:] = random_q(kin, rng)
    oMtool, _, J = kin.tool_state(q)
    assert oMtool.isApprox(kin.frame_pose(q, kin.tool_frame), 1e-12)
    np.testing.assert_allclose(J, kin.jacobian(q, kin.tool_frame, pin.LOCAL), atol=1e-12)


def test_tool_pose_is_sensor_pose_times_sensor_M_tool(kin):
    rng = np.random.default_rng(5)
    for _ in range(5):
        q = random_q(kin, rng)
        oMtool, oMsensor, _ = kin.tool_state(q)
        assert oMtool.isApprox(oMsensor * kin.sensor_M_tool(), 1e-12)


def test_rgm6_frames_follow_the_conventions(rgm6):
    """ft_sensor parallel to flange, bolt tip on the sensor axis, positive wrist = +tool z."""
    q = random_q(rgm6, np.random.default_rng(6))
    flange = rgm6.frame_pose(q, "flange")
    sensor = rgm6.frame_pose(q, "ft_sensor")
    np.testing.assert_allclose(sensor.rotation, flange.rotation, atol=1e-12)
    np.testing.assert_allclose(flange.actInv(sensor.translation), [0, 0, 0.025], atol=1e-12)
    sMt = rgm6.sensor_M_tool()
    np.testing.assert_allclose(sMt.rotation, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(sMt.translation, [0, 0, 0.1375], atol=1e-12)
    J = rgm6.jacobian(q, "bolt_tip", pin.LOCAL)
    np.testing.assert_allclose(J[:, -1], [0, 0, 0, 0, 0, 1], atol=1e-14)


def test_base_frame_off_the_world_origin():
    """arm2's base is mounted off the URDF root: poses are expressed in `base`, not `world`."""
    kin = load_arm2()
    q = np.zeros(kin.nq)
    world_kin = Kinematics(ARM2, **{**ARM2_FRAMES, "base_frame": "world"})
    oMbase = world_kin.frame_pose(q, "base")
    assert kin.frame_pose(q, "tcp").isApprox(oMbase.actInv(world_kin.frame_pose(q, "tcp")))
    assert kin.frame_pose(q, "base").isIdentity(1e-12)


# ---- inverse kinematics ----------------------------------------------------------------------
def test_ik_round_trip_from_random_reachable_poses(kin):
    rng = np.random.default_rng(7)
    for _ in range(20):
        q_target = random_q(kin, rng, shrink=0.8)
        if kin.min_singular_value(q_target) < 0.05:  # damped region: see the next test
            continue
        oMtarget = kin.frame_pose(q_target, kin.tool_frame)
        q0 = kin.clamp(q_target + rng.uniform(-0.3, 0.3, kin.nq))
        q = kin.solve_ik(oMtarget, q0)
        assert kin.within_limits(q)
        err = pin.log6(kin.frame_pose(q, kin.tool_frame).actInv(oMtarget)).vector
        assert np.linalg.norm(err) < 1e-6


def test_ik_near_singular_targets_gets_close(kin):
    """Near a singularity the growing damping slows convergence: 0.1 mm in 500 iterations."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        q_target = random_q(kin, rng, shrink=0.8)
        if kin.min_singular_value(q_target) >= 0.05:
            continue
        oMtarget = kin.frame_pose(q_target, kin.tool_frame)
        q0 = kin.clamp(q_target + rng.uniform(-0.3, 0.3, kin.nq))
        q = kin.solve_ik(oMtarget, q0, tol=1e-4, max_iter=500)
        err = pin.log6(kin.frame_pose(q, kin.tool_frame).actInv(oMtarget)).vector
        assert np.linalg.norm(err) < 1e-4


def test_ik_on_another_frame(kin):
    q_target = random_q(kin, np.random.default_rng(8), shrink=0.8)
    oMtarget = kin.frame_pose(q_target, kin.flange_frame)
    q = kin.solve_ik(oMtarget, q_target + 0.1, frame=kin.flange_frame)
    assert kin.frame_pose(q, kin.flange_frame).isApprox(oMtarget, 1e-6)


def test_ik_step_never_leaves_joint_limits(kin):
    rng = np.random.default_rng(9)
    for _ in range(20):
        q = random_q(kin, rng, shrink=1.0)
        j = rng.integers(kin.nq)  # start one joint on a limit
        q[j] = kin.upper[j] if rng.random() < 0.5 else kin.lower[j]
        oMtarget = kin.frame_pose(random_q(kin, rng, shrink=1.0), kin.tool_frame)
        for _ in range(30):
            q_next = kin.ik_step(q, oMtarget, max_step=0.2)
            assert kin.within_limits(q_next, tol=0.0)
            assert np.abs(q_next - q).max() <= 0.2 + 1e-12
            q = q_next


def test_ik_step_at_a_limit_pushes_the_other_joints(rgm6):
    """With wrist 3 at its upper limit, a target needing more wrist 3 keeps it there."""
    q = rgm6.q_home.copy()
    q[-1] = rgm6.upper[-1]
    oMtarget = rgm6.frame_pose(q, "bolt_tip") * pin.SE3(
        pin.exp3(np.array([0, 0, 0.05])), np.zeros(3)
    )
    q_next = rgm6.ik_step(q, oMtarget)
    assert q_next[-1] == rgm6.upper[-1]
    assert np.all(np.isfinite(q_next))


def test_ik_step_near_a_singularity_is_finite_and_bounded(rgm6):
    """Elbow straight and wrist 2 at 0 (wrist 1 and wrist 3 axes parallel): doubly singular."""
    q = np.array([0.0, -0.5, 0.0, 0.3, 0.0, 0.0])
    assert rgm6.min_singular_value(q) < 1e-9
    oMtarget = rgm6.frame_pose(q, "bolt_tip") * pin.SE3(np.eye(3), np.array([0.01, 0.01, 0.01]))
    for max_step in (0.05, 10.0):
        q_next = rgm6.ik_step(q, oMtarget, damping=0.0, max_step=max_step)
        assert np.all(np.isfinite(q_next))
        assert np.abs(q_next - q).max() <= min(max_step, 1.0)


def test_solve_ik_unreachable_raises_with_residual():
    kin = load_rgm6()
    far = pin.SE3(np.eye(3), np.array([3.0, 0.0, 0.5]))
    with pytest.raises(IKError) as info:
        kin.solve_ik(far, kin.q_home, max_iter=50)
    message = str(info.value)
    assert "'bolt_tip'" in message and "50 iterations" in message and "mm" in message


def test_solve_ik_names_the_joint_at_its_limit(rgm6):
    q = rgm6.q_home.copy()
    q[2] = rgm6.upper[2] + 0.25  # elbow beyond its limit: unreachable on this branch
    with pytest.raises(IKError, match=r"elbow_joint \(upper limit \+2\.700 rad\)"):
        rgm6.solve_ik(rgm6.frame_pose(q, "bolt_tip"), rgm6.q_home)


# ---- frames and configuration ----------------------------------------------------------------
def test_bad_frame_name_lists_the_frames(kin):
    with pytest.raises(FrameNotFoundError) as info:
        kin.frame_pose(np.zeros(kin.nq), "tol0")
    message = str(info.value)
    assert message.startswith("frame 'tol0' not found; frames are: ")
    for name in (kin.base_frame, kin.flange_frame, kin.sensor_frame, kin.tool_frame):
        assert name in message
    assert isinstance(info.value, KeyError)


def test_constructor_checks_the_named_frames():
    with pytest.raises(FrameNotFoundError, match="frame 'tcp' not found"):
        Kinematics(RGM6 / "robot.urdf", tool_frame="tcp")
    with pytest.raises(ConfigError, match="same moving body"):
        Kinematics(RGM6 / "robot.urdf", sensor_frame="forearm_link")


def test_joint_limits_margin(rgm6):
    q = rgm6.q_home.copy()
    margin = rgm6.joint_limits_margin(q)
    assert margin[-1] == pytest.approx(3.5 - np.pi)
    q[0] = rgm6.upper[0] + 0.1
    assert rgm6.joint_limits_margin(q)[0] == pytest.approx(-0.1)
    assert not rgm6.within_limits(q)
    assert rgm6.within_limits(rgm6.clamp(q))


# ---- the rgm6 home pose ----------------------------------------------------------------------
def test_q_home_satisfies_the_stated_pose(rgm6):
    q = rgm6.q_home
    oMtool = rgm6.frame_pose(q, "bolt_tip")
    np.testing.assert_allclose(oMtool.translation, [0.55, 0.0, 0.40], atol=1e-3)
    assert oMtool.rotation[:, 2] @ [1, 0, 0] > np.cos(np.radians(0.1))  # tool z along base +x
    assert q[-1] == pytest.approx(-np.pi, abs=1e-6)
    assert rgm6.manipulability(q) > 0.03
    assert rgm6.min_singular_value(q) > 0.15
    assert rgm6.joint_limits_margin(q)[:-1].min() > 0.5
    # wrist 3 at -pi leaves a little over one forward turn before its limit
    assert (rgm6.upper[-1] - q[-1]) / (2 * np.pi) == pytest.approx(1.057, abs=0.001)


def test_ik_converges_around_home(rgm6):
    rng = np.random.default_rng(10)
    for _ in range(40):
        axis = rng.normal(size=3)
        rotvec = axis / np.linalg.norm(axis) * np.radians(rng.uniform(-5, 5))
        oMtarget = tool_at(rgm6, 0.0, rng.uniform(-0.04, 0.04, 3), rotvec)
        q = rgm6.solve_ik(oMtarget, rgm6.q_home)
        assert np.abs(q - rgm6.q_home).max() < 0.5  # same branch, no flip


def test_turning_the_bolt_moves_wrist_3_only(rgm6):
    """Warm-started like the control loop: wrist 3 from -pi to +1.05 pi, the rest stays put."""
    q = rgm6.q_home.copy()
    for angle in np.linspace(0.0, 2.05 * np.pi, 370):
        q = rgm6.solve_ik(tool_at(rgm6, angle), q)
        assert q[-1] == pytest.approx(-np.pi + angle, abs=1e-5)
        np.testing.assert_allclose(q[:-1], rgm6.q_home[:-1], atol=1e-5)
    for angle in (-0.3, 0.5, 2.0, 3.0):  # cold start from home, both directions
        q = rgm6.solve_ik(tool_at(rgm6, angle), rgm6.q_home)
        assert q[-1] == pytest.approx(-np.pi + angle, abs=1e-5)


def test_calibration_poses_are_spread_and_reachable(rgm6):
    poses = rgm6.calibration_poses
    assert poses.shape == (12, 6)
    rot_base_sensor = []
    for q in poses:
        assert rgm6.within_limits(q)
        np.testing.assert_allclose(q[:3], rgm6.q_home[:3])  # only the wrist joints move
        assert np.abs(q[3:] - rgm6.q_home[3:]).max() <= np.radians(90) + 1e-6
        oMsensor = rgm6.frame_pose(q, "ft_sensor")
        q_ik = rgm6.solve_ik(rgm6.frame_pose(q, "bolt_tip"), rgm6.q_home)
        assert rgm6.frame_pose(q_ik, "ft_sensor").isApprox(oMsensor, 1e-6)
        rot_base_sensor.append(oMsensor.rotation)
    design = np.vstack([np.hstack([R.T, np.eye(3)]) for R in rot_base_sensor])
    assert np.linalg.cond(design) < 2.0
    gravity_sensor = np.array([R.T @ [0, 0, -1] for R in rot_base_sensor])
    octants = {tuple(np.sign(g)) for g in gravity_sensor if np.all(np.abs(g) > 0.01)}
    assert len(octants) == 8


def test_from_robot_dir_rejects_a_bad_home(tmp_path):
    (tmp_path / "robot.urdf").write_text((RGM6 / "robot.urdf").read_text())
    (tmp_path / "home.toml").write_text("q_home = [0, 0, 0, 0, 0, 4.0]\n")
    with pytest.raises(ConfigError, match="wrist_3_joint"):
        Kinematics.from_robot_dir(tmp_path)
    (tmp_path / "home.toml").write_text("q_home = [0, 0, 0]\n")
    with pytest.raises(ConfigError, match="expected 6 joint positions"):
        Kinematics.from_robot_dir(tmp_path)

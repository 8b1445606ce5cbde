"""Simulator sanity: the sensor reads the tool weight, contact has the documented sign, servo lag,
limits, determinism, and the backend lifecycle (the contract every backend must meet)."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from backends.sim.config import ContactModel, Faults, HoleGeometry
from backends.sim.hole import HoleContact
from controller.backend import Backend, BackendState
from controller.errors import BackendError
from controller.gravity import G, compensate


def quiet(make_rig, **sim):
    base = {
        "sensor": {
            "noise_force_N": 0.0,
            "noise_torque_Nm": 0.0,
            "quantum_force_N": 0.0,
            "quantum_torque_Nm": 0.0,
            "bias_force_N": 0.0,
            "bias_torque_Nm": 0.0,
            "drift_force_N_per_s": 0.0,
            "drift_torque_Nm_per_s": 0.0,
        }
    }
    base.update(sim)
    return make_rig(sim=base, record=False)


def test_backend_contract(make_rig):
    rig = make_rig(record=False)
    b = rig.backend
    assert isinstance(b, Backend)
    assert b.state == BackendState.ACTIVE
    m = b.read()
    assert m.q.shape == (6,) and m.wrench_raw.shape == (6,) and m.t == 0.0
    b.write(m.q.copy())
    assert b.read().t == pytest.approx(b.dt)
    with pytest.raises(BackendError, match="finite"):
        b.write(np.full(6, np.nan))
    assert b.state == BackendState.FAULT
    with pytest.raises(BackendError, match="active"):
        b.read()
    b.activate()
    b.deactivate()
    with pytest.raises(BackendError, match="activate"):
        b.write(m.q)
    b.close()
    assert b.state == BackendState.CLOSED


def test_sensor_reads_the_tool_weight_in_the_sensor_frame(make_rig, kin):
    rig = quiet(make_rig)
    b = rig.backend
    m = b.read()
    _, oMsensor, _ = kin.tool_state(m.q)
    mass = b.payload_true.mass_kg
    f_expected = oMsensor.rotation.T @ np.array([0.0, 0.0, -mass * G])
    np.testing.assert_allclose(m.wrench_raw[:3], f_expected, atol=1e-9)
    np.testing.assert_allclose(
        m.wrench_raw[3:], np.cross(b.payload_true.com_m, f_expected), atol=1e-9
    )
    assert 0.8 < mass < 1.0


def test_pushing_into_the_plate_reads_positive_fz_after_compensation(make_rig, kin):
    rig = quiet(make_rig, uncertainty={"hole_offset_m": [0.004, 0.0, 0.0], "tilt_deg": 0.0})
    b = rig.backend
    q = b.read().q.copy()
    # push the tip 1 mm into the plate (beside the hole) along tool z, by IK
    oMtool = kin.frame_pose(q, "bolt_tip")
    hMo = b.hole.oMhole.inverse()
    height = (hMo * oMtool).translation[2]  # tip above the plate
    target = pin.SE3(oMtool.rotation, oMtool.translation + oMtool.rotation[:, 2] * (height + 1e-3))
    q_goal = kin.solve_ik(target, q)
    for _ in range(2000):
        b.write(q_goal)
    m = b.read()
    _, oMsensor, _ = kin.tool_state(m.q)
    w_sensor = compensate(m.wrench_raw, oMsensor.rotation, b.payload_true)
    w_tool = kin.sensor_M_tool().actInv(pin.Force(w_sensor)).vector
    k = b.cfg.contact.plate_stiffness_N_m
    assert w_tool[2] == pytest.approx(k * 1e-3, rel=0.05)  # fz > 0: the tool pushes
    assert abs(w_tool[0]) < 0.2 and abs(w_tool[1]) < 0.2


def test_servo_lag_is_first_order_and_velocity_limited(make_rig, kin):
    rig = quiet(make_rig)
    b = rig.backend
    q0 = b.read().q.copy()
    target = q0.copy()
    target[0] += 1e-3
    b.write(target)
    tau = b.cfg.servo.time_constant_s
    assert b.read().q[0] - q0[0] == pytest.approx(1e-3 * (1 - np.exp(-b.dt / tau)), rel=1e-9)
    big = q0.copy()
    big[0] += 1.0
    before = b.read().q[0]
    b.write(big)
    assert b.read().q[0] - before == pytest.approx(kin.velocity_limit[0] * b.dt, rel=1e-9)


def test_deterministic_for_a_seed(make_rig):
    a = make_rig(sim={"seed": 3}, record=False).backend
    b = make_rig(sim={"seed": 3}, record=False).backend
    c = make_rig(sim={"seed": 4}, record=False).backend
    for be in (a, b, c):
        q = be.read().q.copy()
        for _ in range(50):
            be.write(q)
    np.testing.assert_array_equal(a.read().wrench_raw, b.read().wrench_raw)
    assert a.hole.offset_m == b.hole.offset_m != c.hole.offset_m


def test_bias_drifts_slowly(make_rig):
    b = make_rig(record=False).backend
    d = b.sensor.bias(100.0) - b.sensor.bias(0.0)
    assert 0.05 < np.linalg.norm(d[:3]) < 0.5  # 2 mN/s


def _contact():
    return HoleContact(HoleGeometry(), ContactModel(), Faults())


def test_chamfer_pushes_the_bolt_towards_the_hole_axis():
    h = _contact()
    x = 1.0e-3  # on the countersink, 1 mm off the axis
    floor = x - h.capture_radius
    w = h.step((x, 0.0, floor - 1e-4), (0.0, 0.0, 0.0), (0.0, 0.0, -1.0), 0.0, 0.0)
    assert w[2] > 0  # the plate pushes the bolt up (out of the plate)
    assert w[0] < 0 and w[0] == pytest.approx(-w[2], rel=1e-6)  # 45 degrees, towards the axis


def test_thread_engages_on_turning_and_advances_one_pitch_per_turn():
    h = _contact()
    z_seat = h.e_b - h.capture_radius
    h.step((0.0, 0.0, z_seat - 2.5e-4), (0, 0, 0), (0.0, 0.0, -1.0), 0.0, 0.0)
    assert not h.state.engaged  # resting, not turning
    h.step((0.0, 0.0, z_seat - 2.5e-4), (0, 0, 0), (0.0, 0.0, -1.0), 0.03, 0.5)
    assert not h.state.engaged  # a wobble does not engage it
    h.step((0.0, 0.0, z_seat - 2.5e-4), (0, 0, 0), (0.0, 0.0, -1.0), 0.06, 0.5)
    assert h.state.engaged
    z_e = h.state.z_engage
    # one turn later the seat is one pitch deeper: a bolt held at the old height is pulled in
    w = h.step((0.0, 0.0, z_e), (0, 0, 0), (0.0, 0.0, -1.0), 2 * np.pi, 0.0)
    assert w[2] < 0
    w = h.step((0.0, 0.0, z_e - 1.75e-3 + 5e-5), (0, 0, 0), (0.0, 0.0, -1.0), 2 * np.pi, 0.0)
    assert w[2] == pytest.approx(0.0, abs=1e-9)  # inside the flank play


def test_turning_back_past_the_start_releases_the_thread():
    h = _contact()
    z_seat = h.e_b - h.capture_radius
    h.step((0.0, 0.0, z_seat - 2.5e-4), (0, 0, 0), (0.0, 0.0, -1.0), 0.0, 0.5)
    h.step((0.0, 0.0, z_seat - 2.5e-4), (0, 0, 0), (0.0, 0.0, -1.0), 0.1, 0.5)
    assert h.state.engaged
    h.step((0.0, 0.0, z_seat), (0, 0, 0), (0.0, 0.0, -1.0), 0.0, -0.5)
    assert not h.state.engaged


def test_flat_tip_moment_is_continuous_in_the_tilt_and_bounded_by_the_rim():
    """On the plate the tip face's centre of pressure moves from its centre (no tilt, no
    moment) towards the rim (moment -> F_n * r_tip) as the tilt grows; no jump at zero tilt."""
    h = _contact()
    r_tip = HoleGeometry().bolt_tip_diameter_m / 2
    x = 3 * h.capture_radius  # on the flat plate, away from the countersink

    def moment(tilt):
        axis = (np.sin(tilt), 0.0, -np.cos(tilt))  # tilted about y
        w = h.step((x, 0.0, -1e-4), (0.0, 0.0, 0.0), axis, 0.0, 0.0)
        return w[2], w[4]

    fz0, my0 = moment(0.0)
    assert fz0 > 0 and my0 == 0.0
    small = [moment(t)[1] for t in (1e-6, -1e-6)]
    assert abs(small[0]) < 1e-2 * fz0 * r_tip and small[0] == pytest.approx(-small[1])
    fz, my = moment(0.02)  # well past tip_face_tilt_rad: the rim carries the load
    assert abs(my) == pytest.approx(fz * r_tip * np.cos(0.02), rel=1e-3)


@pytest.mark.slow
def test_search_on_a_level_plate_does_not_chatter_in_tilt(make_rig):
    """A hole with almost no tilt is where a rim-jumping contact moment made the wrist's rotational
    compliance chatter (+-25 mN*m at ~20 Hz): with a quiet sensor Tx, Ty must stay smooth."""
    from pipebolt.rig import give_true_payload, run_until, step

    rig = quiet(make_rig, uncertainty={"tilt_deg": 0.03, "hole_offset_m": [0.004, 0.0, 0.0]})
    give_true_payload(rig)
    c = rig.cycle
    c.start_assembly()
    run_until(rig, lambda: c.sm.phase.value == "search", 20.0)
    run_until(rig, lambda: False, 0.3)  # settled on the plate
    txy = []
    while c.sm.phase.value == "search" and len(txy) < 2000:
        step(rig)
        txy.append(c.wrench_tool[3:5].copy())
    txy = np.asarray(txy)
    assert len(txy) > 1000
    jitter = np.diff(txy, axis=0)  # cycle-to-cycle change: a limit cycle shows here
    assert np.sqrt((jitter**2).mean()) < 2e-4  # N*m per ms; the rim-jumping model gave 2e-3

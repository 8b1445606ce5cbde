"""The emulator's physics coupling (backends/vbus/plant.py) without a network: the simulator
behind the drives and the sensor, counts <-> rad with config/ethercat.toml's signs and offsets,
CSP tracking through the CiA 402 enable sequence, sensor counts back to the simulator's wrench,
and the same hole as `pipebolt demo --headless` for a seed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backends.ethercat.config import load_ethercat_config
from backends.vbus.cia402_drive import State
from backends.vbus.od import OP
from backends.vbus.plant import Plant, SensorCalibration, app_config
from pipebolt.rig import build_rig


@pytest.fixture(scope="module")
def ecat():
    return load_ethercat_config()


def op_plant(ecat, **kw) -> Plant:
    p = Plant(app_config(seed=kw.pop("seed", 0), **kw), ecat)
    for dev in p.devices:
        dev.set_al_state(OP)
    return p


def test_config_mixes_signs_and_offsets(ecat):
    """The file must exercise the scaling (else the round trip below proves little)."""
    assert {j.sign for j in ecat.joints} == {1, -1}
    assert any(j.offset_rad != 0 for j in ecat.joints)


def test_counts_rad_round_trip_against_the_formula(ecat):
    p = op_plant(ecat)
    q = p.sim.read().q
    for j, d, qk in zip(ecat.joints, p.drives, q, strict=True):
        counts = int(d.od[0x6064])
        expected = round(
            (qk - j.offset_rad) * j.sign * j.counts_per_rev * j.gear_ratio / (2 * math.pi)
        )
        assert counts == expected, j.name
        back = j.sign * 2 * math.pi * counts / (j.counts_per_rev * j.gear_ratio) + j.offset_rad
        assert abs(back - qk) <= math.pi / (j.counts_per_rev * j.gear_ratio)  # half a count


def enable_all(p: Plant) -> None:
    for cw in (0x0000, 0x0006, 0x0007, 0x000F):
        for d in p.drives:
            d.od[0x6060] = 8
            d.od[0x6040] = cw
            d.od[0x607A] = d.od[0x6064]  # target = actual until enabled
        p.step()
    assert all(d.state == State.OPERATION_ENABLED for d in p.drives)


def test_enabled_drive_follows_a_csp_target(ecat):
    p = op_plant(ecat)
    enable_all(p)
    k = 1  # joint 2 has sign -1
    sc, d = p.scales[k], p.drives[k]
    q0 = p.sim.read().q.copy()
    goal = q0[k] + 0.02
    for i in range(1, 401):  # a 0.2 s ramp, then hold
        q = q0[k] + 0.02 * min(i / 200, 1.0)
        d.od[0x607A] = sc.to_counts(q)
        p.step()
    q1 = p.sim.read().q
    assert abs(q1[k] - goal) < 1e-4
    assert abs(sc.to_rad(int(d.od[0x6064])) - q1[k]) < 1e-6
    others = [j for j in range(6) if j != k]
    np.testing.assert_allclose(q1[others], q0[others], atol=1e-6)
    assert abs(int(d.od[0x60F4])) < 0.001 * sc.counts_per_rad


def test_disabled_drives_hold(ecat):
    p = op_plant(ecat)
    q0 = p.sim.read().q.copy()
    for d in p.drives:
        d.od[0x607A] = 0  # a target far away, but the drives are not enabled
    for _ in range(50):
        p.step()
    np.testing.assert_allclose(p.sim.read().q, q0, atol=1e-6)


def test_sensor_counts_decode_to_the_simulator_wrench(ecat):
    cal = SensorCalibration(counts_per_force=200_000, counts_per_torque=5_000_000)
    p = Plant(app_config(seed=3), ecat, cal)
    for _ in range(5):
        p.step()
    w = p.sim.read().wrench_raw
    counts = np.array([int(p.sensor.od[0x6000, i]) for i in range(1, 7)], dtype=float)
    decoded = np.concatenate([counts[:3] / 200_000, counts[3:] / 5_000_000])
    np.testing.assert_allclose(decoded, w, atol=1 / 200_000)
    assert int(p.sensor.od[0x6020]) == 6  # one sample at power-on + one per cycle at 1 kHz


@pytest.mark.parametrize(
    "opts",
    [{"seed": 2}, {"seed": 0, "hole_offset_mm": (7.0, 0.0)}, {"seed": 1, "tilt_deg": 2.5}],
)
def test_same_hole_as_the_demo(ecat, opts):
    app = app_config(**opts)
    truth = Plant(app, ecat).sim.truth()
    demo = build_rig(app, record=False).backend.truth()
    assert truth["hole_offset_m"] == demo["hole_offset_m"]
    assert truth["hole_tilt_rad"] == demo["hole_tilt_rad"]
    if "hole_offset_mm" in opts:
        np.testing.assert_allclose(truth["hole_offset_m"], [0.007, 0.0])


def test_fault_option_reaches_the_simulator(ecat):
    assert Plant(app_config(fault="jam"), ecat).sim.cfg.faults.jam


def test_quick_stop_ramps_the_simulated_joint_to_rest(ecat):
    """Moving at 0.3 rad/s, quick stop: the joint stops after about v^2 / (2 a) with the
    configured 0x6085 deceleration, and the drive ends in switch on disabled (0x605A = 2)."""
    p = op_plant(ecat)
    enable_all(p)
    k, v = 0, 0.3
    sc, d = p.scales[k], p.drives[k]
    q = p.sim.read().q[k]
    for _ in range(300):  # 0.3 s at constant speed
        q += v * p.sim.dt
        d.od[0x607A] = sc.to_counts(q)
        p.step()
    q_stop = p.sim.read().q[k]
    for dd in p.drives:
        dd.od[0x6040] = 0x0002
    for _ in range(200):
        p.step()
    a = ecat.joints[k].quick_stop_deceleration_rad_s2
    travelled = p.sim.read().q[k] - q_stop
    assert d.state == State.SWITCH_ON_DISABLED
    assert abs(p.sim.read().dq[k]) < 1e-3
    lag = v * p.sim.cfg.servo.time_constant_s  # the servo trails its command by about v tau
    assert abs(travelled - v * v / (2 * a)) < lag + 2e-4  # measured: 2.51e-3 vs 2.25e-3 rad

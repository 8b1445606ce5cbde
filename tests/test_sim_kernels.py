"""The simulator's compiled kernels against Pinocchio and the controller's own gravity model:
the rotation rate, the wrench transport to the sensor, the sensor's weight reading, and the
warm-up compiling exactly what the simulator calls."""

from __future__ import annotations

import numba
import numpy as np
import pinocchio as pin
import pytest

from backends.sim import hole, joints, plant, sensor
from backends.sim.config import ContactModel, Faults, HoleGeometry, SensorConfig
from backends.sim.hole import HoleContact
from backends.sim.plant import initial_state, plant_step, rotation_z_rate
from backends.sim.sensor import FTSensorModel, sense
from backends.sim.warmup import compile_kernels
from controller.gravity import PayloadParams, gravity_load

RNG = np.random.default_rng(7)


@pytest.mark.parametrize("angle", [1e-7, 1e-5, 1e-3, 0.1, 1.0, 3.0])
def test_rotation_rate_is_the_z_of_pinocchio_log3(angle):
    for _ in range(20):
        R_prev = pin.SE3.Random().rotation
        axis = RNG.normal(size=3)
        R = R_prev @ pin.exp3(axis / np.linalg.norm(axis) * angle)
        dt = 1e-3
        want = pin.log3(R_prev.T @ R)[2] / dt
        assert rotation_z_rate(R_prev, R, 1 / dt) == pytest.approx(want, rel=1e-7, abs=1e-9)


def _quiet_sensor_consts(payload: PayloadParams) -> FTSensorModel:
    cfg = SensorConfig(
        noise_force_N=0.0,
        noise_torque_Nm=0.0,
        quantum_force_N=0.0,
        quantum_torque_Nm=0.0,
        bias_force_N=0.0,
        bias_torque_Nm=0.0,
        drift_force_N_per_s=0.0,
        drift_torque_Nm_per_s=0.0,
    )
    return FTSensorModel(cfg, payload, np.random.default_rng(0))


def test_sensor_kernel_reads_gravity_load_plus_reaction():
    payload = PayloadParams(1.7, np.array([0.01, -0.02, 0.05]), np.zeros(3), np.zeros(3))
    s = _quiet_sensor_consts(payload)
    for k in range(10):
        R = pin.SE3.Random().rotation
        reaction = RNG.normal(size=6)
        out = np.empty(6)
        assert sense(s.consts, s.clock, k * 1e-3, R, reaction, np.zeros(6), out)
        np.testing.assert_allclose(out, gravity_load(R, payload) + reaction, atol=1e-12)


def test_sensor_kernel_holds_between_samples_and_quantises_half_to_even():
    cfg = SensorConfig(rate_hz=500.0, quantum_force_N=0.5, quantum_torque_Nm=0.5)
    payload = PayloadParams(0.0, np.zeros(3), np.zeros(3), np.zeros(3))
    s = FTSensorModel(cfg, payload, np.random.default_rng(0))
    K = s.consts.copy()
    K[sensor.BIAS0 : sensor.BIAS0 + 6] = 0.0
    K[sensor.DRIFT : sensor.DRIFT + 6] = 0.0
    out = np.full(6, 99.0)
    reaction = np.array([0.25, 0.75, -0.25, 1.3, 0.0, 600.0])
    assert sense(K, s.clock, 0.0, np.eye(3), reaction, np.zeros(6), out)
    # 0.25 -> 0 and 0.75 -> 1.0 (halves to even in units of 0.5), 600 N*m clipped at the range
    np.testing.assert_array_equal(out, [0.0, 1.0, -0.0, 1.5, 0.0, cfg.range_torque_Nm])
    out2 = np.full(6, 99.0)
    assert not sense(K, s.clock, 1e-3, np.eye(3), reaction, np.zeros(6), out2)  # 2 ms period
    assert (out2 == 99.0).all()
    assert sense(K, s.clock, 2e-3, np.eye(3), reaction, np.zeros(6), out2)


def test_plant_carries_the_contact_wrench_to_the_sensor_like_pinocchio():
    """Bolt pressed into the plate, tilted: the sensor's reaction (weightless, noiseless sensor)
    equals sMt.act(tool-frame wrench) computed with Pinocchio from the contact wrench."""
    h = HoleContact(HoleGeometry(), ContactModel(), Faults())
    oMhole = pin.SE3(pin.exp3(np.array([0.01, -0.02, 0.3])), np.array([0.5, 0.1, 0.2]))
    tilt = pin.exp3(np.array([0.02, 0.01, 0.0]))
    hMt = pin.SE3(pin.exp3(np.array([np.pi, 0.0, 0.0])) @ tilt, np.array([0.01, 0.0, -2e-4]))
    oMtool = oMhole * hMt
    sMt = pin.SE3(pin.exp3(np.array([0.0, 0.0, 0.7])), np.array([0.0, 0.01, 0.12]))
    payload = PayloadParams(0.0, np.zeros(3), np.zeros(3), np.zeros(3))
    s = _quiet_sensor_consts(payload)
    S = initial_state()
    reading = np.empty(6)
    args = (oMhole.inverse().homogeneous, sMt.homogeneous, 1e-3, S, np.eye(3), h.params, h.vector)
    R_tool = np.asfortranarray(oMtool.rotation)
    assert plant_step(
        *args,
        s.consts,
        s.clock,
        R_tool,
        oMtool.translation.copy(),
        R_tool,
        0.0,
        np.zeros(6),
        reading,
    )
    w_hole = S[plant.WRENCH : plant.WRENCH + 6]
    assert w_hole[2] > 0.0  # pressed into the plate: pushed back out of it
    w_tool = pin.Force(hMt.rotation.T @ w_hole[:3], hMt.rotation.T @ w_hole[3:])
    np.testing.assert_allclose(reading, sMt.act(w_tool).vector, atol=1e-9)


def test_servo_rejects_non_finite_commands_without_moving():
    q = np.zeros(6)
    q_new = np.full(6, 5.0)
    ok = joints.servo_step(
        q, np.array([0.1, 0, 0, 0, np.inf, 0]), q - 1, q + 1, q + 1, 0.5, 1e-3, q_new, q_new
    )
    assert not ok and (q_new == 5.0).all()


@pytest.mark.skipif(numba.config.DISABLE_JIT, reason="NUMBA_DISABLE_JIT: nothing is compiled")
def test_warmup_compiles_every_specialisation_the_simulator_uses(make_rig):
    compile_kernels()
    kernels = (
        joints.servo_step,
        hole.contact_step,
        hole.floor,
        sensor.sense,
        plant.plant_step,
        plant.rotation_z_rate,
    )
    before = [list(k.signatures) for k in kernels]
    assert all(before)
    rig = make_rig(record=False)
    b = rig.backend
    for _ in range(5):
        b.write(b.read().q + 1e-4)
    assert [list(k.signatures) for k in kernels] == before


def test_kernel_cache_moves_when_any_simulator_source_changes(tmp_path, monkeypatch):
    """numba keys a cached kernel on its own file only; ours live in a directory named after all
    of the package's sources, so editing a callee (hole.py) cannot leave plant_step stale."""
    import backends.sim as sim

    for f in sim._HERE.glob("*.py"):
        (tmp_path / f.name).write_bytes(f.read_bytes())
    monkeypatch.setattr(sim, "_HERE", tmp_path)
    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    before = sim.kernel_cache_dir()
    assert before.parent == tmp_path / "__pycache__"
    assert sim.kernel_cache_dir() == before  # deterministic
    (tmp_path / "hole.py").write_text((tmp_path / "hole.py").read_text() + "\n# edited\n")
    assert sim.kernel_cache_dir() != before


def test_kernel_cache_falls_back_to_the_user_cache_when_the_package_is_read_only(
    tmp_path, monkeypatch
):
    import backends.sim as sim

    pkg = tmp_path / "pkg"
    pkg.mkdir()
    (pkg / "__pycache__").mkdir()
    monkeypatch.setattr(sim, "_HERE", pkg)
    monkeypatch.setattr(numba.config, "CACHE_DIR", "")
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    monkeypatch.setattr(sim.os, "access", lambda path, mode: False)
    assert sim.kernel_cache_dir().parent == tmp_path / "xdg" / "pipebolt" / "numba"
    monkeypatch.setattr(numba.config, "CACHE_DIR", str(tmp_path / "mine"))
    assert sim.kernel_cache_dir().parent == tmp_path / "mine"

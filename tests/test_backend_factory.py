"""The backend factory and the application layer on a backend that is not the simulator.

`CellLike` is the simulator seen as a hardware cell would be: it has no ground truth, zeroes
its sensor on a bias command (stale readings meanwhile) and, optionally, asks to be paced in
real time. It stands in for the EtherCAT backend, installed as `backends.ethercat`; the real
one has its own tests."""

from __future__ import annotations

import sys
import time
import types

import pytest

from controller.backend import Backend, BackendState, GroundTruth, SensorBias
from controller.errors import ConfigError
from pipebolt.backend_factory import backend_argv, backend_options, make_backend
from pipebolt.controller_process import parse_args
from pipebolt.demo import run_demo
from pipebolt.rig import BIAS_SETTLE_CYCLES, build_rig, calibrate, give_true_payload, run_until
from pipebolt.runstore import RunStore
from pipebolt.session import Rejected, Session, State
from pipebolt.telemetry import CAL_CODE


class CellLike:
    name = "ethercat"

    def __init__(self, sim, realtime: bool):
        self._sim = sim
        self.dt = sim.dt
        self.realtime = realtime
        self.biased_at: list[float] = []
        self.closed = False
        self._stale = 0

    @property
    def t(self) -> float:
        return self._sim.t

    @property
    def state(self) -> BackendState:
        return self._sim.state

    def configure(self) -> None:
        self._sim.configure()

    def activate(self) -> None:
        self._sim.activate()

    def read(self):
        m = self._sim.read()
        if self._stale:
            self._stale -= 1
            m.wrench_fresh = False
        return m

    def write(self, q_cmd) -> None:
        self._sim.write(q_cmd)

    def grip(self, closed: bool) -> None:
        self._sim.grip(closed)

    def deactivate(self) -> None:
        self._sim.deactivate()

    def close(self) -> None:
        self.closed = True
        self._sim.close()

    def bias_sensor(self) -> None:
        self.biased_at.append(self._sim.t)
        self._stale = 3


class Cells(list):
    realtime = False  # of the next cell built


@pytest.fixture
def cells(monkeypatch):
    """Installs a `backends.ethercat` that builds CellLike cells; returns the list of them."""
    made = Cells()

    def build_backend(app, kin, *, ifname, config_path):
        assert ifname == "fake0" and config_path.name == "ethercat.toml"
        made.append(CellLike(make_backend(app, "sim", kin=kin), made.realtime))
        return made[-1]

    module = types.ModuleType("backends.ethercat")
    module.build_backend = build_backend  # type: ignore[attr-defined]
    monkeypatch.setitem(sys.modules, "backends.ethercat", module)
    return made


def first_calibration_t(recorded) -> float:
    return float(recorded[recorded[:, 1] == CAL_CODE][0, 0])


def ethercat_opts():
    return backend_options(parse_args(["--backend", "ethercat", "--ifname", "fake0"]))


def test_sim_backend_is_active_lockstep_and_has_ground_truth(app, kin):
    b = make_backend(app, "sim", kin=kin)
    assert isinstance(b, Backend) and isinstance(b, GroundTruth)
    assert not isinstance(b, SensorBias)
    assert b.state == BackendState.ACTIVE and b.realtime is False and b.t == 0.0


def test_factory_errors_say_what_is_allowed(app, kin, monkeypatch):
    with pytest.raises(ConfigError, match="backends are: sim, ethercat"):
        make_backend(app, "canopen", kin=kin)
    with pytest.raises(ConfigError, match="needs --ifname"):
        make_backend(app, "ethercat", kin=kin)
    with pytest.raises(ConfigError, match="takes no options"):
        make_backend(app, "sim", kin=kin, ifname="eth0")
    monkeypatch.setitem(sys.modules, "backends.ethercat", None)  # as if not installed
    with pytest.raises(ConfigError, match="the ethercat backend could not be loaded"):
        make_backend(app, "ethercat", kin=kin, ifname="eth0")


def test_options_round_trip_to_the_controller_process():
    with pytest.raises(ConfigError, match="needs --ifname"):
        backend_options(parse_args(["--backend", "ethercat"]))
    with pytest.raises(ConfigError, match="--ifname is an option of --backend ethercat"):
        backend_options(parse_args(["--ifname", "eth0"]))
    assert backend_options(parse_args([])) == {}
    opts = ethercat_opts()
    assert backend_options(parse_args(backend_argv("ethercat", opts))) == opts
    assert backend_argv("sim", {}) == ["--backend", "sim"]


def test_calibrate_biases_the_sensor_first_and_holds_still(app, kin, cells):
    rig = build_rig(app, kin=kin, backend=make_backend(app, "ethercat", kin=kin, **ethercat_opts()))
    cell = cells[0]
    q0 = rig.backend.read().q.copy()
    calibrate(rig)
    assert cell.biased_at == [0.0]
    assert rig.cycle.calibration.result is not None
    data = rig.recorder.array()
    t_motion = first_calibration_t(data)
    assert t_motion >= (BIAS_SETTLE_CYCLES - 1) * app.controller.dt
    held = data[data[:, 0] < t_motion, rig.recorder.columns.index("q1")]
    assert len(held) >= 4 and abs(held - q0[0]).max() < 1e-9  # holding still meanwhile
    with pytest.raises(TypeError, match="needs the simulator"):
        give_true_payload(rig)


def test_a_real_time_backend_is_paced_headless(app, kin, cells):
    cells.realtime = True
    rig = build_rig(app, kin=kin, backend=make_backend(app, "ethercat", kin=kin, **ethercat_opts()))
    n = 100
    wall0 = time.perf_counter()
    run_until(rig, lambda: False, n * app.controller.dt)
    # absolute deadlines never release a cycle early: n cycles span at least n - 1 periods
    assert time.perf_counter() - wall0 >= (n - 1) * app.controller.dt


@pytest.mark.slow
def test_headless_demo_on_a_backend_without_ground_truth(app, cells, tmp_path):
    summary = run_demo(app, tmp_path, backend="ethercat", backend_opts=ethercat_opts())
    assert summary["success"] and summary["result"] == "ok" and summary["turns"] > 0.7
    assert summary["calibration"]["mass_kg"] > 0
    for sim_only in ("seed", "hole_offset_mm", "hole_tilt_deg", "cross_threaded_in_sim"):
        assert sim_only not in summary
    assert "true_mass_kg" not in summary["calibration"]
    assert (tmp_path / "wrench.png").exists() and (tmp_path / "telemetry.csv").exists()
    assert len(cells) == 1 and cells[0].biased_at and cells[0].closed


def test_session_on_a_hardware_backend(app, tmp_path, cells):
    cells.realtime = True
    with pytest.raises(ConfigError, match="speed must be 1"):
        Session(app, tmp_path, speed=None, backend="ethercat", backend_opts=ethercat_opts())
    assert cells[0].closed  # released again
    s = Session(app, tmp_path, priority=False, backend="ethercat", backend_opts=ethercat_opts())
    with s:
        cell = s.rig.backend
        with pytest.raises(Rejected) as exc:
            s.start(seed=3)
        assert exc.value.field == "seed" and "argument of the simulator" in str(exc.value)
        assert s.start()["state"] == "calibrating"
        assert s.rig.backend is cell and cell.biased_at  # the one cell, biased first
        end = time.monotonic() + 10
        while not (s.rig.recorder.array()[:, 1] == CAL_CODE).any() and time.monotonic() < end:
            time.sleep(0.01)
        # the motion began after the settling hold
        t_motion = first_calibration_t(s.rig.recorder.array())
        assert t_motion >= cell.biased_at[0] + (BIAS_SETTLE_CYCLES - 1) * cell.dt
        assert s.wait_stop_applied(s.stop(), 2.0)["applied"] and s.state == State.STOPPED
        s.reset()
        s.start()
        assert s.rig.backend is cell and len(cells) == 2  # reused, not rebuilt
        s.stop()
    assert cell.closed
    with RunStore(tmp_path / "runs.sqlite") as store:
        first = store.get_run(1)
    assert first["state"] == "stopped" and first["summary"]["seed"] is None
    assert "hole_offset_mm" not in first["summary"]

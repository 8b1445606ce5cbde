"""server.viser_view: scene nodes, live arm, update rate, GUI buttons -> commands, port freed.

No browser: the assertions read viser's server-side handle state (viser.md section 7, level 1).
"""

from __future__ import annotations

import math
import socket
import threading
import time

import helpers
import numpy as np
import pytest

from server.viser_view import ViewConfig, start_view

Q_HOME = np.array([-0.467136, -1.390096, 2.132897, -0.742801, -1.103660, -3.141593])


class FakeCommands:
    def __init__(self) -> None:
        self.calls: list[str] = []

    def _call(self, name: str) -> tuple[bool, str]:
        self.calls.append(name)
        return (name != "calibrate", f"{name} done" if name != "calibrate" else "busy")

    def start(self):
        return self._call("start")

    def stop(self):
        return self._call("stop")

    def calibrate(self):
        return self._call("calibrate")

    def reset(self):
        return self._call("reset")


class FakeSource:
    """subscribe(callback) + a thread that publishes synthetic telemetry at rate_hz."""

    def __init__(self, rate_hz: float = 50.0) -> None:
        self.callbacks: list = []
        self.rate_hz = rate_hz
        self.seq = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def subscribe(self, callback):
        self.callbacks.append(callback)
        return lambda: self.callbacks.remove(callback)

    def message(self, i: int, **over) -> dict:
        t = i / self.rate_hz
        q = Q_HOME.copy()
        q[5] += 0.5 * math.sin(t)
        r = 0.0005 * t
        msg = {
            "t": t,
            "state": "running",
            "phase": "search",
            "result": None,
            "q": q.tolist(),
            "tool_position": [0.57, r * math.sin(5 * t), 0.4 + r * math.cos(5 * t)],
            "tool_wxyz": [0.7071068, 0.0, 0.7071068, 0.0],
            "wrench": [0.5, -0.2, 5.0 + math.sin(t), 0.0, 0.01, 0.1],
            "wrench_desired": [0, 0, 5.0, 0, 0, 0.1],
            "spiral": {
                "x": r * math.sin(5 * t),
                "y": r * math.cos(5 * t),
                "radius": r,
                "planned_pitch": 0.001,
            },
            "task_origin": [0.57, 0.0, 0.4],
            "task_wxyz": [0.7071068, 0.0, 0.7071068, 0.0],
            "located_hole": None,
            "turns": 0.0,
            "axial": 0.0,
            "loop": {"rate_hz": 1000.0, "overrun_fraction": 0.0},
            "seq": i,
        }
        msg.update(over)
        return msg

    def publish(self, msg: dict) -> None:
        for cb in list(self.callbacks):
            cb(msg)

    def _run(self) -> None:
        period = 1.0 / self.rate_hz
        while not self._stop.wait(period):
            self.seq += 1
            self.publish(self.message(self.seq))

    def start(self) -> None:
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(2.0)


@pytest.fixture
def view():
    source, commands = FakeSource(), FakeCommands()
    handle = start_view(
        "127.0.0.1",
        0,
        source.subscribe,
        commands,
        view=ViewConfig(path_chunk=20, path_max_segments=60),
    )
    yield handle, source, commands
    source.stop()
    handle.stop()


def wait_for(pred, timeout=3.0):
    return helpers.wait_for(pred, timeout)


def test_scene_nodes_exist_and_bind_loopback(view):
    handle, _, _ = view
    assert handle.server.get_host() == "127.0.0.1"
    scene = handle.server.scene
    for name in (
        "/robot",
        "/hole/plate",
        "/hole/nominal",
        "/task/planned",
        "/task/located",
        "/tcp/force",
        "/tcp/torque",
    ):
        assert scene.get_handle_by_name(name) is not None, name
    assert handle.scene.planned.points.shape[1:] == (2, 3)
    assert len(handle.scene.urdf.get_actuated_joint_names()) == 6
    np.testing.assert_allclose(scene.get_handle_by_name("/hole").position, [0.58, 0.0, 0.40])


def test_telemetry_moves_tcp_arrows_and_status(view):
    handle, source, _ = view
    msg = source.message(10)
    source.publish(msg)
    assert wait_for(lambda: handle.update_count >= 1)
    np.testing.assert_allclose(handle.scene.tcp.position, msg["tool_position"])
    np.testing.assert_allclose(handle.scene.tcp.wxyz, msg["tool_wxyz"])
    np.testing.assert_allclose(
        handle.scene.force_arrow.points[0, 1], np.array(msg["wrench"][:3]) * 5e-3, atol=1e-9
    )
    np.testing.assert_allclose(
        handle.scene.torque_arrow.points[0, 1], np.array(msg["wrench"][3:]) * 0.2, atol=1e-9
    )
    assert "search" in handle.status_text and "running" in handle.status_text
    n = handle.update_count
    panel = handle.attach_panel(handle.server.gui)  # a standalone client's panel
    panel.force_scale.value = 10.0  # the GUI scale applies (to everyone's scene) on the next tick
    source.publish({**msg, "seq": 11})
    assert wait_for(lambda: handle.update_count > n)
    np.testing.assert_allclose(
        handle.scene.force_arrow.points[0, 1], np.array(msg["wrench"][:3]) * 10e-3, atol=1e-9
    )


def wrist_frame(handle):
    """The scene frame that wrist_3_joint moves (ViserUrdf internals; viser is pinned)."""
    urdf = handle.scene.urdf
    for joint, frame in zip(urdf._joint_map_values, urdf._joint_frames, strict=False):
        if joint.name == "wrist_3_joint":
            return frame
    raise AssertionError("no wrist_3_joint frame")


def test_arm_config_reaches_urdf(view, monkeypatch):
    handle, source, _ = view
    seen = []
    original = handle.scene.urdf.update_cfg
    monkeypatch.setattr(
        handle.scene.urdf, "update_cfg", lambda cfg: (original(cfg), seen.append(cfg))
    )
    q = Q_HOME + 0.1
    source.publish(source.message(1, q=q.tolist()))
    assert wait_for(lambda: seen)
    names = handle.scene.urdf.get_actuated_joint_names()
    assert names[0] == "shoulder_pan_joint" and names[5] == "wrist_3_joint"
    np.testing.assert_allclose(seen[-1], q)
    before = wrist_frame(handle).wxyz.copy()
    q[5] += 1.0
    source.publish(source.message(2, q=q.tolist()))

    def wrist_angle() -> float:
        after = wrist_frame(handle).wxyz
        return 2 * np.arccos(min(1.0, abs(float(np.dot(before, after)))))

    # wait for the frame itself: update_count may still be counting message 1's update
    wait_for(lambda: abs(wrist_angle() - 1.0) < 1e-6)
    assert wrist_angle() == pytest.approx(1.0, abs=1e-6)


def test_located_hole_and_task_frame(view):
    handle, source, _ = view
    source.publish(source.message(1, task_origin=None, task_wxyz=None))
    assert wait_for(lambda: handle.update_count >= 1)
    assert not handle.scene.located.visible
    n = handle.update_count
    source.publish(source.message(2, located_hole=[0.002, -0.001], phase="hole_found"))
    assert wait_for(lambda: handle.update_count > n)
    assert handle.scene.located.visible
    np.testing.assert_allclose(handle.scene.located.position[:2], [0.002, -0.001])
    np.testing.assert_allclose(handle.scene.task.position, [0.57, 0.0, 0.4])


def test_update_rate_at_least_20_hz_and_path_capped(view):
    handle, source, _ = view
    source.start()
    time.sleep(3.0)
    times = np.array(handle.update_times)
    times = times[times > times[-1] - 2.5]
    rate = (len(times) - 1) / (times[-1] - times[0])
    assert rate >= 20.0, rate
    assert rate <= 1.2 * handle.cfg.rate_hz, rate  # capped
    segments = sum(len(c.points) for c in handle.path.chunks)
    assert 0 < segments <= 60 + 20
    assert handle._plot_columns is not None and handle._plot_columns[0].size > 10  # plot samples


def test_buttons_call_commands(view):
    handle, _, commands = view
    panel = handle.attach_panel(handle.server.gui)
    for name in ("start", "calibrate", "reset", "stop"):
        panel.buttons[name].value = True  # fires on_click synchronously, client=None
    assert commands.calls == ["start", "calibrate", "reset", "stop"]
    assert "stop: ok" in panel.command_md.content
    panel.buttons["calibrate"].value = True
    assert "refused (busy)" in panel.command_md.content


def test_viewer_panel_can_only_stop(view):
    """A viewer's panel has Stop and no Start/Calibrate/Reset (the roles of issue 9)."""
    from server.auth import Role

    handle, _, commands = view
    panel = handle.attach_panel(handle.server.gui, Role.VIEWER)
    assert sorted(panel.buttons) == ["stop"]
    panel.buttons["stop"].value = True
    assert commands.calls == ["stop"]


def test_stop_frees_port():
    source = FakeSource()
    handle = start_view("127.0.0.1", 0, source.subscribe, FakeCommands())
    port = handle.port
    handle.stop()
    assert source.callbacks == []  # unsubscribed
    with socket.socket() as s:
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 0)
        s.bind(("127.0.0.1", port))


def test_taken_port_fails_loudly():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(RuntimeError, match="taken"):
            start_view("127.0.0.1", port, FakeSource().subscribe, FakeCommands())


def test_fasten_click_and_regrips_are_marked(view):
    handle, source, _ = view
    for i, phase in enumerate(("backspin", "regrip", "backspin", "screw_in", "regrip"), 10):
        n = handle.update_count
        source.publish(source.message(i, phase=phase))
        assert wait_for(lambda n=n: handle.update_count > n)
    scene = handle.server.scene
    for name in ("/marks/click", "/marks/regrip1", "/marks/regrip2"):
        assert scene.get_handle_by_name(name) is not None, name
    assert handle.marks.regrips == 2

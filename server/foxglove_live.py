"""A live Foxglove WebSocket sink (`pipebolt serve --foxglove-port N`, off by default): the
server process's telemetry stream (the hub's snapshots from the controller, ~50 Hz) republished
on the topics and schemas of the MCAP files (docs/mcap.md), so that Foxglove can watch a
running robot with the layout it uses for recorded runs.

foxglove-sdk's WebSocket server, on a Context of its own (nothing on the SDK's global one).
The hub's callback only keeps the newest snapshot (it runs on the server's event loop); a
thread of ours builds and logs the messages (a slow client drops data, never the loop).

Time: live messages carry the wall clock (the SDK's log time and the messages' timestamps),
not robot time: robot time starts again near 0 at every simulated run, and Foxglove's live
timeline and transform buffer need a clock that does not go back.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from pipebolt.recording import messages as m
from pipebolt.recording.scene import (
    ArmFrames,
    Pose,
    hole_pose,
    kinematics_for,
    planned_spiral,
    pose,
)
from pipebolt.recording.schemas import JSON, JSONSCHEMA, TOPICS, schema_bytes
from pipebolt.settings import AppConfig, load_config

TF_PERIOD_S = 1 / 30  # /tf at most 30 Hz
SPIRAL_PERIOD_S = 0.5
DESCRIPTION_PERIOD_S = 2.0  # /robot_description again for clients that joined since
PHASE_PERIOD_S = 2.0  # the current phase again on /phase, for the same reason
PATH_SPACING_M = 2e-4
MOVING = ("calibrating", "running")


class FoxgloveLive:
    """Serve on host:port (0: any free port; `port` says which). `offer(snapshot)` is the
    hub's telemetry callback. Stop with `stop()`."""

    def __init__(self, host: str, port: int, app: AppConfig | None = None):
        import foxglove

        app = app or load_config()
        self.kin = kinematics_for(app)
        self.arm = ArmFrames(self.kin)
        self.hole = pose(hole_pose(app))
        xy = planned_spiral(app.controller.search)
        self.planned = m.points(np.column_stack([xy, np.zeros(len(xy))]))
        self.urdf = self.kin.urdf_path.read_text()
        self.ctx = foxglove.Context()
        self.server = foxglove.start_server(name="pipebolt", host=host, port=port, context=self.ctx)
        self.channels = {
            topic: foxglove.Channel(
                topic,
                schema=foxglove.Schema(name=name, encoding=JSONSCHEMA, data=schema_bytes(schema)),
                message_encoding=JSON,
                context=self.ctx,
            )
            for topic, (name, schema) in TOPICS.items()
        }
        self._latest: dict | None = None
        self._wake = threading.Event()
        self._quit = False
        self._state = _Progress()
        self._thread = threading.Thread(target=self._run, name="pipebolt-foxglove", daemon=True)
        self._thread.start()

    @property
    def port(self) -> int:
        return int(self.server.port)

    def offer(self, snapshot: dict) -> None:
        """The hub's callback (the event loop): keep the newest, wake the thread."""
        self._latest = snapshot
        self._wake.set()

    def stop(self) -> None:
        self._quit = True
        self._wake.set()
        self._thread.join(2.0)
        self.server.stop()

    def _run(self) -> None:
        while not self._quit:
            self._wake.wait(0.5)
            self._wake.clear()
            snap, self._latest = self._latest, None
            if snap is not None and not self._quit:
                self.publish(snap, time.time_ns())

    def _log(self, topic: str, msg: dict, ns: int) -> None:
        self.channels[topic].log(msg, log_time=ns)

    def publish(self, snap: dict, ns: int) -> None:
        """One telemetry snapshot (pipebolt.snapshot.telemetry_snapshot) at wall time ns."""
        st, ts = self._state, m.stamp(ns)
        st.observe(snap)
        if ns >= st.next_description:
            self._log("/robot_description", {"data": self.urdf}, ns)
            st.next_description = ns + round(DESCRIPTION_PERIOD_S * 1e9)
        for topic, key in (("/wrench", "wrench"), ("/wrench_desired", "wrench_desired")):
            if snap.get(key) is not None:
                self._log(topic, m.wrench(ts, snap[key]), ns)
        q = snap.get("q")
        if q is not None:
            self._log("/joint_states", m.joint_state(ts, self.kin.joint_names, q), ns)
        spiral = snap.get("spiral") or {}
        tip = snap.get("tool_position") or [None] * 3
        xy = (spiral.get("x"), spiral.get("y"))
        phase = snap.get("phase") or ""
        task = m.task_state(ts, phase, xy, snap.get("axial"), snap.get("turns"), tip)
        self._log("/task", task, ns)
        if phase != st.phase or ns >= st.next_phase:
            self._log("/phase", m.log(ts, m.INFO, phase, "pipebolt.phase"), ns)
            st.phase = phase
            st.next_phase = ns + round(PHASE_PERIOD_S * 1e9)
        result = snap.get("result")
        if result != st.result and result:
            self._log("/result", m.log(ts, m.INFO if result == "ok" else m.ERROR, result,
                                       "pipebolt.result"), ns)  # fmt: skip
        st.result = result
        if q is not None and ns >= st.next_tf:
            tf = m.frame_transforms(ts, self.arm, np.asarray(q, dtype=float), self._fixed(snap))
            if tf is not None:
                self._log("/tf", tf, ns)
            st.next_tf = ns + round(TF_PERIOD_S * 1e9)
        if ns >= st.next_spiral:
            frame = "task" if snap.get("task_origin") is not None else "hole"
            scene = m.spiral_scene(ts, frame, self.planned, st.path if frame == "task" else [])
            self._log("/spiral", scene, ns)
            st.next_spiral = ns + round(SPIRAL_PERIOD_S * 1e9)

    def _fixed(self, snap: dict) -> dict[str, Pose]:
        fixed = {"hole": self.hole}
        origin, wxyz = snap.get("task_origin"), snap.get("task_wxyz")
        if origin is not None and wxyz is not None:
            w, x, y, z = wxyz  # the snapshot's order (docs/conventions.md); Foxglove's: x y z w
            fixed["task"] = Pose(list(origin), [x, y, z, w])
        return fixed


class _Progress:
    """What the sink remembers between snapshots: the phase, the result, the travelled path
    of the run (cleared when a run starts moving), and when each slow topic is due."""

    def __init__(self) -> None:
        self.phase: str | None = None
        self.result: str | None = None
        self.state: str | None = None
        self.path: list[dict[str, float]] = []
        self._last: np.ndarray | None = None
        self.next_description = self.next_tf = self.next_spiral = self.next_phase = 0

    def observe(self, snap: dict) -> None:
        state = snap.get("state")
        if state != self.state and state in MOVING and self.state not in MOVING:
            self.path, self._last = [], None  # a new run
        self.state = state
        spiral = snap.get("spiral") or {}
        if snap.get("task_origin") is None or spiral.get("x") is None:
            return
        p = np.array([spiral["x"], spiral["y"], snap.get("axial") or 0.0], dtype=float)
        if self._last is None or np.linalg.norm(p - self._last) >= PATH_SPACING_M:
            self.path += m.points(p[None, :])
            self._last = p


def start_live(host: str, port: int) -> Callable[[Callable[..., Any]], Any]:
    """The starter create_app's lifespan calls with the hub's `subscribe`: returns a handle
    whose stop() unsubscribes and stops the server."""

    def start(subscribe: Callable[..., Any]) -> Any:
        live = FoxgloveLive(host, port)
        unsubscribe = subscribe(live.offer)

        class Handle:
            port = live.port

            @staticmethod
            def stop() -> None:
                if callable(unsubscribe):
                    unsubscribe()
                live.stop()

        return Handle()

    return start

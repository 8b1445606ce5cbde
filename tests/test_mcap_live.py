"""The live Foxglove WebSocket sink (server/foxglove_live.py, `serve --foxglove-port`): a
Foxglove WebSocket client on loopback sees the MCAP topics and schemas (docs/mcap.md) and gets
the telemetry's values, from the sink directly and through the server's hub."""

from __future__ import annotations

import argparse
import asyncio
import json
import struct

import numpy as np
import pytest
import websockets
from fastapi.testclient import TestClient
from test_server_api import TOKEN, FakeLink, make_client

from pipebolt.pacing import LoopStats
from pipebolt.recording.schemas import TOPICS
from pipebolt.rig import step
from pipebolt.serve_cmd import register
from pipebolt.snapshot import telemetry_snapshot
from server.app import create_app
from server.foxglove_live import FoxgloveLive, start_live
from server.settings import ServerSettings

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]


@pytest.fixture(scope="module")
def snapshot(app, kin) -> dict:
    from pipebolt.rig import build_rig

    rig = build_rig(app, kin=kin)
    for _ in range(30):
        step(rig)
    q = rig.backend.read().q
    return telemetry_snapshot(
        rig.cycle, seq=1, state="running", run_id=4, q=q, stats=LoopStats(app.controller.dt)
    )


async def listen(port: int, topics: set[str], offer=None, timeout: float = 10.0) -> dict:
    """Connect, check the advertised channels, subscribe to `topics`, call offer() once
    subscribed, and return the first message of each topic (decoded)."""
    url = f"ws://127.0.0.1:{port}"
    async with websockets.connect(url, subprotocols=SUBPROTOCOLS) as ws:
        channels: dict[str, dict] = {}
        while len(channels) < len(TOPICS):
            msg = json.loads(await asyncio.wait_for(ws.recv(), timeout))
            if msg["op"] == "advertise":
                channels.update({c["topic"]: c for c in msg["channels"]})
        subs = [{"id": i, "channelId": channels[t]["id"]} for i, t in enumerate(sorted(topics))]
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
        by_sub = {s["id"]: t for s, t in zip(subs, sorted(topics), strict=True)}
        got: dict[str, dict] = {"_channels": channels}
        loop = asyncio.get_running_loop()
        end = loop.time() + timeout
        while set(got) - {"_channels"} != topics and loop.time() < end:
            if offer is not None:
                offer()
            try:
                data = await asyncio.wait_for(ws.recv(), 0.2)
            except TimeoutError:
                continue
            if isinstance(data, bytes) and data[0] == 1:  # MessageData
                _, sub, _ = struct.unpack_from("<BIQ", data)
                got.setdefault(by_sub[sub], json.loads(data[13:]))
        return got


def test_sink_serves_the_topics_with_the_telemetry(snapshot, kin):
    live = FoxgloveLive("127.0.0.1", 0)
    try:
        topics = {"/wrench", "/joint_states", "/tf", "/phase", "/task", "/robot_description"}
        got = asyncio.run(listen(live.port, topics, lambda: live.offer(snapshot)))
    finally:
        live.stop()
    channels = got["_channels"]
    assert {t: c["schemaName"] for t, c in channels.items()} == {
        t: name for t, (name, _) in TOPICS.items()
    }
    assert {(c["encoding"], c["schemaEncoding"]) for c in channels.values()} == {
        ("json", "jsonschema")
    }
    assert set(got) - {"_channels"} == topics
    w = got["/wrench"]
    assert [w["force"][a] for a in "xyz"] + [w["torque"][a] for a in "xyz"] == snapshot["wrench"]
    assert got["/joint_states"]["position"] == snapshot["q"]
    assert got["/phase"]["message"] == snapshot["phase"]
    assert got["/robot_description"]["data"] == kin.urdf_path.read_text()
    tf = {t["child_frame_id"]: t for t in got["/tf"]["transforms"]}
    p = tf["flange"]["translation"]
    want = kin.frame_pose(np.array(snapshot["q"]), "flange").translation
    assert np.allclose([p["x"], p["y"], p["z"]], want, atol=1e-12)
    assert {"hole", "tool"} <= set(tf)


class SnapshotLink(FakeLink):
    """A controller link whose telemetry is a real snapshot (20 Hz)."""

    def __init__(self, snap: dict):
        super().__init__(telemetry_hz=20.0)
        self.snap = snap

    async def next_message(self) -> dict:
        await super().next_message()
        return self.snap


def test_server_feeds_the_sink_from_its_hub(snapshot, tmp_path):
    with make_client(SnapshotLink(snapshot), data_dir=tmp_path) as c:
        assert c.app.state.foxglove is None  # off unless asked for
    settings = ServerSettings(token=TOKEN, data_dir=tmp_path, reconnect_s=0.05)
    starter = start_live("127.0.0.1", 0)
    with TestClient(create_app(settings, link=SnapshotLink(snapshot), start_foxglove=starter)) as c:
        got = asyncio.run(listen(c.app.state.foxglove.port, {"/wrench", "/task"}))
    assert got["/task"]["turns"] == snapshot["turns"]
    assert got["/wrench"]["force"]["z"] == snapshot["wrench"][2]


def test_serve_option_is_off_and_loopback_by_default():
    parser = argparse.ArgumentParser()
    sub = parser.add_subparsers()
    register(sub)
    args = parser.parse_args(["serve"])
    assert args.foxglove_port is None and args.foxglove_host == "127.0.0.1"
    args = parser.parse_args(["serve", "--foxglove-port", "8765"])
    assert args.foxglove_port == 8765

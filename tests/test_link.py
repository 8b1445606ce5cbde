"""The link: request/response with ids, error statuses, telemetry stream, stop at once,
reconnect after the controller side goes away and comes back."""

import asyncio

import pytest

from pipebolt.link import LinkClient, LinkServer
from pipebolt.session import Session


@pytest.fixture
def session(app, tmp_path):
    with Session(app, tmp_path, speed=1.0, priority=False) as s:
        yield s


def run(coro):
    return asyncio.run(asyncio.wait_for(coro, 30))


def test_requests_replies_and_telemetry(session):
    async def main():
        server = LinkServer(session, port=0, telemetry_hz=50)
        port = await server.start()
        got = []
        async with LinkClient(f"ws://127.0.0.1:{port}", on_message=got.append) as c:
            assert await c.wait_connected(5)
            r = await c.request("status")
            assert r["ok"] and r["status"] == 200 and r["data"]["state"] == "idle"
            bad = await c.request("set_gains", {"damping": [1e6, 400, 400, 0.5, 0.5, 0.1]})
            assert not bad["ok"] and bad["status"] == 422 and bad["field"] == "damping"
            assert "need damping <" in bad["error"]
            unknown = await c.request("dance")
            assert unknown["status"] == 422 and unknown["field"] == "cmd"
            rate = await c.request("telemetry_rate", {"hz": 5000})
            assert rate["status"] == 422 and rate["field"] == "hz"
            start = await c.request("start", {"seed": 3})
            assert start["ok"] and start["data"]["state"] == "calibrating"
            again = await c.request("start")
            assert again["status"] == 409 and "in progress" in again["error"]
            stop = await c.request("stop")
            assert stop["ok"] and stop["data"]["applied"] and stop["data"]["state"] == "stopped"
            assert stop["data"]["applied_monotonic"] >= stop["data"]["requested_monotonic"]
            await asyncio.sleep(0.3)
            n = len([m for m in got if m["type"] == "telemetry"])
            telemetry = c.latest_telemetry
        await server.close()
        return got, n, telemetry

    got, n, t = run(main())
    assert n >= 3  # 50 Hz of robot time; fewer when a loaded machine slows the loop
    for key in (
        "t",
        "state",
        "phase",
        "q",
        "tool_position",
        "tool_wxyz",
        "wrench",
        "wrench_desired",
        "spiral",
        "task_origin",
        "located_hole",
        "turns",
        "axial",
        "loop",
        "seq",
    ):
        assert key in t
    seqs = [m["seq"] for m in got if m["type"] == "telemetry"]
    assert seqs == sorted(set(seqs))
    kinds = [m["kind"] for m in got if m["type"] == "event"]
    assert kinds[:1] == ["run_started"]


def test_stop_is_not_queued_behind_a_slow_command(session):
    async def main():
        server = LinkServer(session, port=0)
        port = await server.start()
        async with LinkClient(f"ws://127.0.0.1:{port}") as c:
            assert await c.wait_connected(5)
            start = asyncio.create_task(c.request("start"))  # builds a rig: tens of ms
            await asyncio.sleep(0)
            stop = await c.request("stop", timeout=2.0)
            await start
        await server.close()
        return stop

    assert run(main())["data"]["applied"]


def test_client_reconnects(session):
    async def main():
        server = LinkServer(session, port=0)
        port = await server.start()
        c = LinkClient(f"ws://127.0.0.1:{port}", reconnect_s=0.05)
        await c.start()
        assert await c.wait_connected(5)
        await server.close()
        for _ in range(100):
            if not c.connected:
                break
            await asyncio.sleep(0.02)
        assert not c.connected and c.last_error
        with pytest.raises(ConnectionError):
            await c.request("status")
        server = LinkServer(session, port=port)
        await server.start()
        assert await c.wait_connected(5)
        r = await c.request("status")
        await c.close()
        await server.close()
        return r

    assert run(main())["ok"]


def test_request_timeout(session):
    async def main():
        server = LinkServer(session, port=0)
        port = await server.start()
        async with LinkClient(f"ws://127.0.0.1:{port}") as c:
            assert await c.wait_connected(5)
            with pytest.raises(TimeoutError, match="no reply"):
                await c.request("start", timeout=1e-4)
        await server.close()

    run(main())

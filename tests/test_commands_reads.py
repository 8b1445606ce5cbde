"""server.commands.Commands coalesces reads: concurrent GET /status cost the controller one
request, but a read never returns a state older than a command the caller has seen sent."""

from __future__ import annotations

import asyncio

import pytest

from server.commands import Commands, ControllerRefused, ControllerUnreachable


class SlowLink:
    """A fake link (the real one: tests/test_link.py): each request waits for `release`, then
    answers with the requests it has seen so far, in order."""

    connected = True
    last_error = None

    def __init__(self):
        self.sent: list[str] = []
        self.release = asyncio.Event()
        self.fail = False

    async def request(self, cmd, args=None, timeout=5.0):
        self.sent.append(cmd)
        seen = list(self.sent)
        await self.release.wait()
        if self.fail:
            raise ConnectionError("link dropped")
        return {"ok": True, "data": {"seen": seen}}


def run(coro):
    return asyncio.run(coro)


def test_concurrent_status_reads_cost_one_request():
    async def go():
        link = SlowLink()
        c = Commands(link)
        tasks = [asyncio.ensure_future(c.status()) for _ in range(20)]
        await asyncio.sleep(0)
        link.release.set()
        replies = await asyncio.gather(*tasks)
        return link, c, replies

    link, c, replies = run(go())
    assert link.sent == ["status"]
    assert all(r == {"seen": ["status"]} for r in replies)
    assert len({id(r) for r in replies}) == 20  # each caller its own dict
    assert (c.reads_sent, c.reads_joined) == (1, 19)


def test_a_read_after_a_command_is_sent_is_not_joined_to_an_older_read():
    async def go():
        link = SlowLink()
        c = Commands(link)
        before = asyncio.ensure_future(c.status())
        await asyncio.sleep(0)
        start = asyncio.ensure_future(c.start())
        await asyncio.sleep(0)
        after = asyncio.ensure_future(c.status())  # must see the start
        await asyncio.sleep(0)
        link.release.set()
        return link, await before, await start, await after

    link, before, _, after = run(go())
    assert link.sent == ["status", "start", "status"]
    assert before["seen"] == ["status"]
    assert after["seen"] == ["status", "start", "status"]


def test_gains_and_status_are_coalesced_apart():
    async def go():
        link = SlowLink()
        c = Commands(link)
        tasks = [asyncio.ensure_future(f()) for f in (c.status, c.get_gains, c.status)]
        await asyncio.sleep(0)
        link.release.set()
        return link, await asyncio.gather(*tasks)

    link, _ = run(go())
    assert link.sent == ["status", "get_gains"]


def test_a_failed_read_fails_every_joiner_and_the_next_read_asks_again():
    async def go():
        link = SlowLink()
        c = Commands(link)
        link.fail = True
        tasks = [asyncio.ensure_future(c.status()) for _ in range(3)]
        await asyncio.sleep(0)
        link.release.set()
        results = await asyncio.gather(*tasks, return_exceptions=True)
        link.fail = False
        again = await c.status()
        return link, results, again

    link, results, again = run(go())
    assert all(isinstance(r, ControllerUnreachable) for r in results)
    assert link.sent == ["status", "status"] and again["seen"] == ["status", "status"]


def test_a_cancelled_caller_does_not_cancel_the_others():
    async def go():
        link = SlowLink()
        c = Commands(link)
        first = asyncio.ensure_future(c.status())
        second = asyncio.ensure_future(c.status())
        await asyncio.sleep(0)
        first.cancel()
        await asyncio.sleep(0)
        link.release.set()
        with pytest.raises(asyncio.CancelledError):
            await first
        return await second

    assert run(go()) == {"seen": ["status"]}


class Clock:
    def __init__(self):
        self.t = 100.0

    def __call__(self):
        return self.t


def test_an_answered_read_answers_the_same_read_for_read_max_age_s():
    async def go():
        link, clock = SlowLink(), Clock()
        link.release.set()
        c = Commands(link, read_max_age_s=0.1, clock=clock)
        first = await c.status()
        clock.t += 0.099
        cached = await c.status()  # issued 99 ms after the first: its reply
        gains = await c.get_gains()  # another read: its own request
        clock.t += 0.002
        fresh = await c.status()  # 101 ms: asked again
        return link, c, first, cached, gains, fresh

    link, c, first, cached, _, fresh = run(go())
    assert link.sent == ["status", "get_gains", "status"]
    assert cached == first == {"seen": ["status"]} and cached is not first
    assert fresh == {"seen": ["status", "get_gains", "status"]}
    assert (c.reads_sent, c.reads_joined) == (3, 1)


def test_a_command_sent_after_an_answered_read_makes_the_next_read_ask_again():
    async def go():
        link, clock = SlowLink(), Clock()
        link.release.set()
        c = Commands(link, read_max_age_s=10.0, clock=clock)
        await c.status()
        await c.start()
        return link, await c.status()

    link, after = run(go())
    assert link.sent == ["status", "start", "status"]
    assert after["seen"] == ["status", "start", "status"]


def test_a_refused_read_is_not_reused():
    class Refusing(SlowLink):
        async def request(self, cmd, args=None, timeout=5.0):
            self.sent.append(cmd)
            return {"ok": False, "status": 500, "error": "broken"}

    async def go():
        link = Refusing()
        c = Commands(link, read_max_age_s=10.0, clock=Clock())
        for _ in range(2):
            with pytest.raises(ControllerRefused):
                await c.status()
        return link

    assert run(go()).sent == ["status", "status"]


def test_the_route_dependencies_run_on_the_event_loop():
    """A plain `def` dependency costs every request a hop to FastAPI's thread pool."""
    import inspect

    from server import deps

    for dep in (deps.get_settings, deps.get_commands, deps.get_hub, deps.get_runstore):
        assert inspect.iscoroutinefunction(dep), dep.__name__


def test_a_command_of_another_commands_in_the_process_makes_the_next_read_ask_again():
    """The OPC UA server has a Commands (and link) of its own: a REST read after its start
    must see the start."""

    async def go():
        rest_link, opcua_link = SlowLink(), SlowLink()
        rest_link.release.set()
        opcua_link.release.set()
        rest = Commands(rest_link, read_max_age_s=10.0, clock=Clock())
        opcua = Commands(opcua_link, read_max_age_s=10.0, clock=Clock())
        await rest.status()
        await opcua.start()
        await rest.status()
        return rest_link

    assert run(go()).sent == ["status", "status"]

"""linkem: the link model on its own (pure schedule), then the proxy on loopback in front of an
echo server: byte order kept under jitter and loss, delays never shorter than the model's,
outages on demand through the control socket."""

from __future__ import annotations

import asyncio
import itertools
import random
import time

import pytest

from pipebolt.linkem import Direction, Linkem, LinkModel, control, host_port


class Always:
    """A random source that loses the first `n` transmissions, then none."""

    def __init__(self, n: int):
        self.n = n

    def random(self) -> float:
        self.n -= 1
        return 0.0 if self.n >= 0 else 1.0

    def uniform(self, a, b) -> float:
        return 0.0


def test_latency_and_order():
    d = Direction(LinkModel(latency_s=0.2, jitter_s=0.1), random.Random(1))
    dues = [d.due(0.001 * k, 10) for k in range(2000)]
    assert all(b >= a for a, b in itertools.pairwise(dues))  # TCP keeps the order
    delays = [due - 0.001 * k for k, due in enumerate(dues)]
    assert min(delays) >= 0.1 - 1e-12 and max(delays) <= 0.3 + 1e-12
    assert d.stats.chunks == 2000 and d.stats.bytes == 20000


def test_a_lost_chunk_comes_one_rto_later_and_backs_off():
    model = LinkModel(latency_s=0.1, loss=0.5, rto_s=0.2)
    once = Direction(model, Always(1))  # type: ignore[arg-type]
    assert once.due(0.0, 1) == pytest.approx(0.2 + 0.1)
    thrice = Direction(model, Always(3))  # type: ignore[arg-type]
    assert thrice.due(0.0, 1) == pytest.approx(0.2 + 0.4 + 0.8 + 0.1)
    assert thrice.stats.losses == 3
    behind = thrice.due(0.01, 1)  # the next chunk waits behind it (head-of-line)
    assert behind == pytest.approx(1.5)


def test_the_loss_rate_matches():
    d = Direction(LinkModel(loss=0.05, rto_s=0.2), random.Random(7))
    for k in range(20000):
        d.due(float(k), 1)
    assert d.stats.losses / 20000 == pytest.approx(0.05 / 0.95, rel=0.1)  # geometric


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"loss": 1.0}, "loss"),
        ({"latency_s": -1}, "latency_s"),
        ({"rto_s": 0}, "rto_s"),
        ({"outage_every_s": 1, "outage_for_s": 2}, "shorter"),
    ],
)
def test_a_bad_model_says_what_is_allowed(kwargs, match):
    with pytest.raises(ValueError, match=match):
        LinkModel(**kwargs)


def test_host_port():
    assert host_port("127.0.0.1:80") == ("127.0.0.1", 80)
    assert host_port(":0") == ("127.0.0.1", 0)
    with pytest.raises(ValueError, match="HOST:PORT"):
        host_port("localhost")


async def echo_server() -> tuple[asyncio.Server, int]:
    async def echo(reader, writer):
        while data := await reader.read(65536):
            writer.write(data)
            await writer.drain()
        writer.close()

    server = await asyncio.start_server(echo, "127.0.0.1", 0)
    return server, server.sockets[0].getsockname()[1]


async def through(model: LinkModel, body):
    server, port = await echo_server()
    proxy = Linkem(("127.0.0.1", 0), ("127.0.0.1", port), model, seed=3, control=("127.0.0.1", 0))
    pport, cport = await proxy.start()
    reader, writer = await asyncio.open_connection("127.0.0.1", pport)
    try:
        return await body(reader, writer, ("127.0.0.1", cport), proxy)
    finally:
        writer.close()
        await proxy.close()
        server.close()


def test_the_proxy_keeps_the_byte_order_under_jitter_and_loss():
    async def body(reader, writer, ctl, proxy):
        sent = b""
        for k in range(300):
            chunk = f"{k:05d};".encode()
            sent += chunk
            writer.write(chunk)
            await writer.drain()
            await asyncio.sleep(0.001)
        got = b""
        while len(got) < len(sent):
            got += await asyncio.wait_for(reader.read(65536), 10.0)
        stats = await control(ctl, "stats")
        return sent, got, stats

    model = LinkModel(latency_s=0.01, jitter_s=0.01, loss=0.1, rto_s=0.02)
    sent, got, stats = asyncio.run(through(model, body))
    assert got == sent
    assert stats["ok"] and stats["connections"] == 1 and stats["losses"] > 0


def test_a_round_trip_takes_at_least_twice_the_latency():
    async def body(reader, writer, ctl, proxy):
        rtts = []
        for _ in range(5):
            t0 = time.monotonic()
            writer.write(b"x")
            await writer.drain()
            await asyncio.wait_for(reader.readexactly(1), 5.0)
            rtts.append(time.monotonic() - t0)
        return rtts

    rtts = asyncio.run(through(LinkModel(latency_s=0.05), body))
    assert min(rtts) >= 0.1


def test_an_outage_on_demand_holds_everything_until_it_ends():
    async def body(reader, writer, ctl, proxy):
        t0 = time.monotonic()  # before: the outage begins after this, and lasts 0.4 s
        answer = await control(ctl, "outage 0.4")
        writer.write(b"during")
        await writer.drain()
        got = await asyncio.wait_for(reader.readexactly(6), 5.0)
        waited = time.monotonic() - t0
        bad = await control(ctl, "outage -1")
        unknown = await control(ctl, "explode")
        return answer, got, waited, bad, unknown

    answer, got, waited, bad, unknown = asyncio.run(through(LinkModel(), body))
    assert answer["ok"] and answer["outage_s"] == 0.4
    assert got == b"during" and waited >= 0.4
    assert not bad["ok"] and "seconds must be > 0" in bad["error"]
    assert not unknown["ok"] and "commands:" in unknown["error"]

"""linkem: a TCP proxy that emulates the wireless link between the surface station and the
robot's computer (`pipebolt linkem`, docs/linkem.md).

The model, per direction of every proxied connection (a chunk is what one read() of the
sending side returned: a burst of bytes the sender wrote together, not an MSS segment):
- **latency and jitter**: a chunk read at time `now` is due at
  `max(previous chunk's delivery, send + latency + u)`, u uniform in [-jitter, +jitter]
  (the delay never below 0). The max keeps the byte order, as TCP does: a late chunk holds
  back the ones behind it (head-of-line blocking).
- **loss**: each transmission is lost with probability `loss`; a lost chunk is sent again one
  retransmission timeout later, and that retransmission can be lost too, with the timeout
  doubled each time (TCP's exponential backoff): `send = now + rto + 2 rto + ...`.
- **outages**: periodic (every `outage_every_s`, for `outage_for_s`) or on demand (the control
  socket, SIGUSR1): while one lasts nothing is delivered in either direction; what was due
  during it is delivered when it ends, in order.

What it does not model (honestly): the kernel's own TCP between the client and the proxy and
between the proxy and the server is loopback and lossless, so there are no real
retransmissions, window or congestion effects; the RTO is a fixed parameter, not estimated
from the RTT (Linux uses SRTT + 4 RTTVAR, at least 200 ms); connection setup (SYN) is not
delayed; a loss hits a whole chunk; nothing is ever dropped for good (TCP does not lose data
either: it gives up only after ~15 min, far beyond any test). Latency is one-way.

Control (`control_port`): one text line per command, one JSON line back:
`outage SECONDS` (start an outage now), `stats` (counters), `clear` (end any outage).
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import json
import logging
import math
import random
import socket
from dataclasses import dataclass, field

log = logging.getLogger("pipebolt.linkem")
CHUNK = 65536


@dataclass(frozen=True)
class LinkModel:
    """latency_s: one-way delay; jitter_s: half-width of its uniform spread; loss: probability
    that a transmission is lost [0, 1); rto_s: retransmission timeout of the first resend;
    outage_every_s / outage_for_s: periodic outages (every 0: none) [s]."""

    latency_s: float = 0.0
    jitter_s: float = 0.0
    loss: float = 0.0
    rto_s: float = 0.2
    outage_every_s: float = 0.0
    outage_for_s: float = 0.0

    def __post_init__(self) -> None:
        checks = {  # name: (value, within bounds, what is allowed)
            "latency_s": (self.latency_s, self.latency_s >= 0, ">= 0"),
            "jitter_s": (self.jitter_s, self.jitter_s >= 0, ">= 0"),
            "loss": (self.loss, 0 <= self.loss < 1, "within [0, 1)"),
            "rto_s": (self.rto_s, self.rto_s > 0, "> 0"),
            "outage_every_s": (self.outage_every_s, self.outage_every_s >= 0, ">= 0"),
            "outage_for_s": (self.outage_for_s, self.outage_for_s >= 0, ">= 0"),
        }
        for name, (value, ok, allowed) in checks.items():
            if not (math.isfinite(value) and ok):
                raise ValueError(f"{name} = {value!r}: must be finite and {allowed}")
        if self.outage_every_s and self.outage_for_s >= self.outage_every_s:
            raise ValueError(
                f"outage_for_s = {self.outage_for_s:g} s must be shorter than "
                f"outage_every_s = {self.outage_every_s:g} s"
            )


@dataclass
class DirectionStats:
    chunks: int = 0
    bytes: int = 0
    losses: int = 0  # transmissions lost (a chunk lost twice counts 2)
    max_delay_s: float = 0.0  # read -> due, the largest


class Direction:
    """The schedule of one direction of one connection (pure: times in, times out)."""

    def __init__(self, model: LinkModel, rng: random.Random):
        self.model, self.rng = model, rng
        self.last_due = -math.inf
        self.stats = DirectionStats()

    def due(self, now: float, size: int) -> float:
        """When a chunk of `size` bytes read at `now` is delivered (before outages)."""
        m, rng = self.model, self.rng
        send, rto = now, m.rto_s
        while m.loss and rng.random() < m.loss:
            send += rto
            rto *= 2
            self.stats.losses += 1
        delay = m.latency_s + (rng.uniform(-m.jitter_s, m.jitter_s) if m.jitter_s else 0.0)
        due = max(self.last_due, send + max(delay, 0.0))
        self.last_due = due
        s = self.stats
        s.chunks += 1
        s.bytes += size
        s.max_delay_s = max(s.max_delay_s, due - now)
        return due


class Outages:
    """The radio is down until `until` (loop time); periodic ones and on demand."""

    def __init__(self, clock):
        self.clock = clock
        self.until = -math.inf
        self.count = 0
        self._changed = asyncio.Event()

    def active(self) -> bool:
        return self.clock() < self.until

    def start(self, seconds: float) -> None:
        self.until = max(self.until, self.clock() + seconds)
        self.count += 1
        self._changed.set()
        self._changed = asyncio.Event()

    def clear(self) -> None:
        self.until = -math.inf
        self._changed.set()
        self._changed = asyncio.Event()

    async def wait_over(self) -> None:
        """Return once no outage is active."""
        while self.active():
            changed = self._changed
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(changed.wait(), self.until - self.clock())

    async def periodic(self, every_s: float, for_s: float) -> None:
        while True:
            await asyncio.sleep(every_s - for_s)
            self.start(for_s)
            await asyncio.sleep(for_s)


@dataclass
class Linkem:
    """Proxy listen -> target with `model`; seed makes the loss and jitter reproducible."""

    listen: tuple[str, int]
    target: tuple[str, int]
    model: LinkModel
    seed: int | None = None
    control: tuple[str, int] | None = None
    connections: int = 0
    stats: dict[str, DirectionStats] = field(default_factory=dict)

    async def start(self) -> tuple[int, int | None]:
        """Listen; returns the bound proxy port and control port."""
        loop = asyncio.get_running_loop()
        self.outages = Outages(loop.time)
        self._ids = itertools.count()
        self._server = await asyncio.start_server(self._proxy, *self.listen)
        port = self._server.sockets[0].getsockname()[1]
        self._tasks: set[asyncio.Task] = set()
        if self.model.outage_every_s:
            m = self.model
            self._spawn(self.outages.periodic(m.outage_every_s, m.outage_for_s))
        control_port = None
        if self.control is not None:
            self._control = await asyncio.start_server(self._command, *self.control)
            control_port = self._control.sockets[0].getsockname()[1]
        return port, control_port

    async def close(self) -> None:
        servers = [self._server] + ([self._control] if self.control is not None else [])
        for server in servers:
            server.close()
        for task in list(self._tasks):
            task.cancel()

    def _spawn(self, coro) -> asyncio.Task:
        task = asyncio.ensure_future(coro)
        self._tasks.add(task)
        task.add_done_callback(self._tasks.discard)
        return task

    def summary(self) -> dict:
        totals = DirectionStats()
        for s in self.stats.values():
            totals.chunks += s.chunks
            totals.bytes += s.bytes
            totals.losses += s.losses
            totals.max_delay_s = max(totals.max_delay_s, s.max_delay_s)
        return {
            "connections": self.connections,
            "chunks": totals.chunks,
            "bytes": totals.bytes,
            "losses": totals.losses,
            "max_delay_s": round(totals.max_delay_s, 4),
            "outages": self.outages.count,
            "outage_active": self.outages.active(),
        }

    async def _proxy(self, c_reader, c_writer) -> None:
        n = next(self._ids)
        try:
            s_reader, s_writer = await asyncio.open_connection(*self.target)
        except OSError as exc:
            log.warning("cannot reach %s:%s: %s", *self.target, exc)
            c_writer.close()
            return
        self.connections += 1
        base = None if self.seed is None else self.seed * 1_000_003 + 2 * n
        up = Direction(self.model, random.Random(base))
        down = Direction(self.model, random.Random(None if base is None else base + 1))
        self.stats[f"{n}:up"], self.stats[f"{n}:down"] = up.stats, down.stats
        pumps = [
            self._spawn(self._pump(c_reader, s_writer, up)),
            self._spawn(self._pump(s_reader, c_writer, down)),
        ]
        # closing cancels the pumps: end this handler normally (asyncio's stream callback
        # would report a cancelled handler as an error)
        with contextlib.suppress(Exception, asyncio.CancelledError):
            await asyncio.gather(*pumps)
        for w in (c_writer, s_writer):
            w.close()

    async def _pump(self, reader, writer, direction: Direction) -> None:
        loop = asyncio.get_running_loop()
        queue: asyncio.Queue[tuple[float, bytes]] = asyncio.Queue()

        async def receive() -> None:
            while True:
                try:
                    data = await reader.read(CHUNK)
                except (ConnectionError, OSError):
                    data = b""
                queue.put_nowait((direction.due(loop.time(), len(data)), data))
                if not data:
                    return

        receiver = self._spawn(receive())
        try:
            while True:
                due, data = await queue.get()
                wait = due - loop.time()
                if wait > 0:
                    await asyncio.sleep(wait)
                await self.outages.wait_over()
                if not data:
                    with contextlib.suppress(OSError, RuntimeError):
                        if writer.can_write_eof():
                            writer.write_eof()
                    return
                writer.write(data)
                await writer.drain()
        except (ConnectionError, OSError):
            pass
        finally:
            receiver.cancel()

    async def _command(self, reader, writer) -> None:
        with contextlib.suppress(ConnectionError, OSError):
            while line := await reader.readline():
                writer.write((json.dumps(self._answer(line.decode().split())) + "\n").encode())
                await writer.drain()
        writer.close()

    def _answer(self, words: list[str]) -> dict:
        if words[:1] == ["outage"] and len(words) == 2:
            try:
                seconds = float(words[1])
            except ValueError:
                seconds = -1.0
            if not (math.isfinite(seconds) and seconds > 0):
                return {"ok": False, "error": f"outage {words[1]!r}: seconds must be > 0"}
            self.outages.start(seconds)
            return {"ok": True, "outage_s": seconds, "t": asyncio.get_running_loop().time()}
        if words == ["clear"]:
            self.outages.clear()
            return {"ok": True}
        if words == ["stats"]:
            return {"ok": True, **self.summary()}
        return {"ok": False, "error": f"unknown command {' '.join(words)!r}; "
                "commands: outage SECONDS, clear, stats"}  # fmt: skip


def host_port(text: str) -> tuple[str, int]:
    """'HOST:PORT' (or ':PORT', host 127.0.0.1) -> (host, port); ValueError says what is wrong."""
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"{text!r}: expected HOST:PORT with a port in [0, 65535]")
    return host or "127.0.0.1", int(port)


async def control(addr: tuple[str, int], command: str, timeout: float = 2.0) -> dict:
    """Send one command to a running linkem's control socket; its JSON answer."""
    reader, writer = await asyncio.wait_for(asyncio.open_connection(*addr), timeout)
    try:
        writer.write((command + "\n").encode())
        await writer.drain()
        return json.loads(await asyncio.wait_for(reader.readline(), timeout))
    finally:
        writer.close()


def control_sync(addr: tuple[str, int], command: str, timeout: float = 2.0) -> dict:
    """control() for a caller without an event loop of its own (a plain socket)."""
    with socket.create_connection(addr, timeout) as sock:
        sock.sendall((command + "\n").encode())
        with sock.makefile("rb") as answers:
            return json.loads(answers.readline())

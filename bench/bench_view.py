"""The viser view under synthetic telemetry at 50 Hz: scene update rate and bytes per second to
one browser-like websocket client.

A raw websocket client with viser's subprotocol stands in for the browser (viser.md section 7,
level 2) and counts the bytes of every frame it receives. The synthetic run searches along the
planned spiral (the travelled path grows), with a live wrench, so paths, plots, arrows and the
arm all change. Also prints the size of one telemetry message as JSON and what the dashboard's
WS /api/v1/telemetry?rate_hz=30 costs at that size.

Then the cost of the API server's /view/ proxy (server/view_proxy.py): the same stream read
through ws://.../view and directly from viser's port, one after the other (bytes/s, median of
1 s windows, and the ratio), and the latency of a marker pose from the server's assignment
to its arrival at the client, through the proxy and direct (median over samples, and the
ratio), and of GET of the page.

Run: python bench/bench_view.py [seconds] [--quick]. Prints medians; asserts nothing.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import math
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import viser
import websockets

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from controller.spiral import ConstantSpeedSpiral
from server.viser_view import start_view

Q_HOME = np.array([-0.467136, -1.390096, 2.132897, -0.742801, -1.103660, -3.141593])
TELEMETRY_HZ = 50.0


class NoCommands:
    def start(self):
        return True, ""

    stop = calibrate = reset = start


def message(i: int, spiral: ConstantSpeedSpiral) -> dict:
    t = i / TELEMETRY_HZ
    x, y = spiral.position(t)
    q = Q_HOME + 0.02 * np.sin(0.5 * t + np.arange(6))
    return {
        "type": "telemetry",
        "t": t,
        "state": "running",
        "phase": "search",
        "result": None,
        "q": [round(v, 6) for v in q],
        "tool_position": [0.57, -x, 0.4 + y],
        "tool_wxyz": [0.7071068, 0.0, 0.7071068, 0.0],
        "wrench": [
            0.4 * math.sin(t),
            0.3 * math.cos(t),
            5.0 + 0.2 * math.sin(7 * t),
            0.01,
            0.02,
            0.1,
        ],
        "wrench_desired": [0.0, 0.0, 5.0, 0.0, 0.0, 0.1],
        "spiral": {"x": x, "y": y, "radius": spiral.radius(t), "planned_pitch": spiral.pitch},
        "task_origin": [0.57, 0.0, 0.4],
        "task_wxyz": [0.5, 0.5, 0.5, 0.5],
        "located_hole": None,
        "turns": 0.0,
        "axial": 0.0,
        "loop": {"rate_hz": 1000.0, "overrun_fraction": 0.0},
        "seq": i,
    }


def feed(callbacks: list, stop: threading.Event) -> None:
    spiral = ConstantSpeedSpiral(1e-3, 0.006, max_radius=0.008)
    i, next_t = 0, time.monotonic()
    while not stop.is_set():
        i += 1
        for cb in list(callbacks):
            cb(message(i, spiral))
        next_t += 1.0 / TELEMETRY_HZ
        stop.wait(max(0.0, next_t - time.monotonic()))


async def count_bytes(url: str, seconds: float) -> tuple[list[int], int]:
    """Bytes received per 1 s window, after the initial scene (first 2 s) is excluded."""
    windows: list[int] = []
    initial = 0
    async with websockets.connect(
        url, max_size=None, open_timeout=60, subprotocols=[f"viser-v{viser.__version__}"]
    ) as ws:
        t0 = time.monotonic()
        current, start = 0, t0 + 2.0
        while time.monotonic() < start + seconds:
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=0.5)
            except TimeoutError:
                continue
            now = time.monotonic()
            if now < start:
                initial += len(frame)
                continue
            k = int(now - start)
            while len(windows) < k:
                windows.append(current)
                current = 0
            current += len(frame)
    return windows, initial


def rate_windows(times: np.ndarray) -> list[int]:
    t0 = times[0]
    counts = np.bincount(((times - t0) // 1.0).astype(int))
    return counts[1:-1].tolist()  # drop the partial first and last windows


PROXY_TOKEN = "bench-view-token-0123456789"


def decode(frame: bytes) -> list[dict]:
    import msgspec
    import zstandard

    n, c = int.from_bytes(frame[:8], "little"), int.from_bytes(frame[8:16], "little")
    raw = zstandard.ZstdDecompressor().decompress(frame[16 : 16 + c], max_output_size=n)
    return msgspec.msgpack.decode(raw)["messages"]


async def marker_latency(url: str, handle, samples: int) -> list[float]:
    """Server assigns a marker frame's position (and flushes); seconds until the client has it."""
    marker = handle.server.scene.add_frame("/bench/marker", show_axes=False)
    out: list[float] = []
    async with websockets.connect(
        url, max_size=None, open_timeout=60, subprotocols=[f"viser-v{viser.__version__}"]
    ) as ws:
        await asyncio.sleep(1.0)
        with contextlib.suppress(TimeoutError):
            while True:  # the initial scene
                await asyncio.wait_for(ws.recv(), timeout=0.5)
        for i in range(samples):
            x = 10.0 + i
            t0 = time.perf_counter()
            marker.position = (x, 0.0, 0.0)
            handle.server.flush()
            while True:
                frame = await asyncio.wait_for(ws.recv(), timeout=60.0)
                if any(
                    m.get("type") == "SetPositionMessage"
                    and m.get("name") == "/bench/marker"
                    and abs(m["position"][0] - x) < 1e-9
                    for m in decode(frame)
                ):
                    out.append(time.perf_counter() - t0)
                    break
            await asyncio.sleep(0.05)
    marker.remove()
    return out


def proxy_cost(handle, seconds: float, samples: int) -> None:
    """The same view through an API server on a free port (uvicorn in a thread)."""
    import httpx
    import uvicorn

    from pipebolt.serve_cmd import free_port
    from server.app import create_app
    from server.settings import ServerSettings

    class QuietLink:
        connected, last_error = False, None

        async def connect(self):
            self.connected = True

        async def close(self):
            self.connected = False

        async def next_message(self):
            await asyncio.Event().wait()

    settings = ServerSettings(
        token=PROXY_TOKEN, viser_port=0, data_dir=tempfile.mkdtemp(prefix="bench-view-")
    )
    app = create_app(settings, link=QuietLink(), start_view=lambda *a: _Borrowed(handle))
    port = free_port()
    server = uvicorn.Server(uvicorn.Config(app, host="127.0.0.1", port=port, log_level="warning"))
    thread = threading.Thread(target=server.run, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.05)
    proxied = f"ws://127.0.0.1:{port}/view?token={PROXY_TOKEN}"
    direct = f"ws://127.0.0.1:{handle.port}"
    try:
        via, _ = asyncio.run(count_bytes(proxied, seconds))
        raw, _ = asyncio.run(count_bytes(direct, seconds))
        lat_raw = asyncio.run(marker_latency(direct, handle, samples))
        lat_via = asyncio.run(marker_latency(proxied, handle, samples))
        get_via, get_raw = [], []
        with httpx.Client() as c:
            for _ in range(samples):
                for url, out, hdr in (
                    (
                        f"http://127.0.0.1:{port}/view/",
                        get_via,
                        {"Authorization": f"Bearer {PROXY_TOKEN}"},
                    ),
                    (f"http://127.0.0.1:{handle.port}/", get_raw, {}),
                ):
                    t0 = time.perf_counter()
                    c.get(url, headers={**hdr, "Accept-Encoding": "gzip"}).raise_for_status()
                    out.append(time.perf_counter() - t0)
    finally:
        server.should_exit = True
        thread.join(10)
    bv, br = np.median(via), np.median(raw)
    lv, lr = np.median(lat_via) * 1e3, np.median(lat_raw) * 1e3
    gv, gr = np.median(get_via) * 1e3, np.median(get_raw) * 1e3
    print(
        f"proxy /view/ vs direct: bytes/s median {bv / 1e3:.1f} vs {br / 1e3:.1f} kB/s (ratio {bv / br:.2f})"
    )
    print(
        f"proxy /view/ vs direct: marker latency median {lv:.2f} vs {lr:.2f} ms (ratio {lv / lr:.2f}, "
        f"p90 {np.percentile(lat_via, 90) * 1e3:.2f} vs {np.percentile(lat_raw, 90) * 1e3:.2f} ms, {samples} samples)"
    )
    print(
        f"proxy /view/ vs direct: GET page (gzip) median {gv:.2f} vs {gr:.2f} ms (ratio {gv / gr:.2f})"
    )


class _Borrowed:
    """The bench's running view, lent to create_app's lifespan (which stops what it starts)."""

    def __init__(self, handle) -> None:
        self.handle = handle
        self.port, self.tickets = handle.port, handle.tickets

    def __getattr__(self, name):
        return getattr(self.handle, name)

    def stop(self) -> None:
        pass


def main() -> None:
    args = [a for a in sys.argv[1:] if a != "--quick"]
    quick = "--quick" in sys.argv
    seconds = float(args[0]) if args else (3.0 if quick else 10.0)
    callbacks: list = []
    stop = threading.Event()
    handle = start_view("127.0.0.1", 0, callbacks.append, NoCommands())
    feeder = threading.Thread(target=feed, args=(callbacks, stop), daemon=True)
    feeder.start()
    try:
        windows, initial = asyncio.run(count_bytes(f"ws://127.0.0.1:{handle.port}", seconds))
        times = np.array(handle.update_times)
        proxy_cost(handle, seconds, 10 if quick else 100)
    finally:
        stop.set()
        feeder.join()
        handle.stop()
    rates = rate_windows(times[times > times[-1] - seconds])
    msg = json.dumps(
        message(100, ConstantSpeedSpiral(1e-3, 0.006, max_radius=0.008)), separators=(",", ":")
    )
    print(f"telemetry in: {TELEMETRY_HZ:.0f} Hz for {seconds:.0f} s")
    print(
        f"view update rate: median {np.median(rates):.1f} Hz over 1 s windows "
        f"(min {min(rates)}, max {max(rates)}, cap {handle.cfg.rate_hz:g} Hz)"
    )
    print(
        f"viser -> one client: median {np.median(windows) / 1e3:.1f} kB/s "
        f"(max {max(windows) / 1e3:.1f} kB/s); initial scene {initial / 1e3:.0f} kB"
    )
    print(
        f"dashboard WS at 30 Hz: {len(msg)} B/message -> {30 * len(msg) / 1e3:.1f} kB/s "
        f"(budget 100 kB/s)"
    )


if __name__ == "__main__":
    main()

"""The viser view under synthetic telemetry at 50 Hz: scene update rate and bytes per second to
one browser-like websocket client.

A raw websocket client with viser's subprotocol stands in for the browser (viser.md section 7,
level 2) and counts the bytes of every frame it receives. The synthetic run searches along the
planned spiral (the travelled path grows), with a live wrench, so paths, plots, arrows and the
arm all change. Also prints the size of one telemetry message as JSON and what the dashboard's
WS /api/v1/telemetry?rate_hz=30 costs at that size.

Run: python bench/bench_view.py [seconds]. Prints medians over 1 s windows; asserts nothing.
"""

from __future__ import annotations

import asyncio
import json
import math
import sys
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


async def count_bytes(port: int, seconds: float) -> tuple[list[int], int]:
    """Bytes received per 1 s window, after the initial scene (first 2 s) is excluded."""
    windows: list[int] = []
    initial = 0
    async with websockets.connect(
        f"ws://127.0.0.1:{port}", max_size=None, subprotocols=[f"viser-v{viser.__version__}"]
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


def main() -> None:
    seconds = float(sys.argv[1]) if len(sys.argv) > 1 else 10.0
    callbacks: list = []
    stop = threading.Event()
    handle = start_view("127.0.0.1", 0, callbacks.append, NoCommands())
    feeder = threading.Thread(target=feed, args=(callbacks, stop), daemon=True)
    feeder.start()
    try:
        windows, initial = asyncio.run(count_bytes(handle.port, seconds))
    finally:
        stop.set()
        feeder.join()
        times = np.array(handle.update_times)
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

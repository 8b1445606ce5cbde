"""The replay's scene update rate: `pipebolt replay` of a recorded run at 1x (and 0.25x, 8x),
scene updates per second of wall time (ViewHandle.update_times, median over 1 s windows)
without a browser and with one headless Chromium attached to the view's page.

The recorded run is a short simulated assembly stored in a scratch run store
(tests/replay_fixtures.record_run), replayed from its run id as the CLI does (loader, frames,
playhead, ReplayView on a free loopback port), looping so that it never ends mid-window.
Target (issue 10): at 1x the 3D view updates at 30 Hz or more; the replay's cap is 60 Hz.

Run: python bench/bench_replay.py [seconds per case] [--no-browser]. Prints medians and ratios;
asserts nothing.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from helpers import CHROMIUM, launch_chromium  # noqa: E402
from replay_fixtures import record_run  # noqa: E402

from pipebolt.replay.load import load  # noqa: E402
from pipebolt.replay.player import Frames, Playhead  # noqa: E402
from pipebolt.replay.view import RATE_HZ, ReplayView  # noqa: E402
from pipebolt.rig import load_kinematics  # noqa: E402
from pipebolt.settings import load_config, resolve  # noqa: E402

TARGET_HZ = 30.0


def windows(times: list[float], since: float) -> list[int]:
    """Scene updates per whole 1 s window after `since` (the partial last one dropped)."""
    t = np.array([x for x in times if x >= since])
    if len(t) == 0:
        return [0]
    counts = np.bincount(((t - since) // 1.0).astype(int))
    return counts[:-1].tolist() or counts.tolist()


def measure(replay: ReplayView, playhead: Playhead, speed: float, seconds: float) -> list[int]:
    playhead.set_speed(speed)
    playhead.play()
    time.sleep(1.0)  # settle: the first tick after a change, a browser's first frames
    since = time.monotonic()
    time.sleep(seconds + 0.05)
    return windows(list(replay.view.update_times), since)


def report(label: str, counts: list[int]) -> float:
    med = statistics.median(counts)
    print(f"  {label:<34} median {med:5.1f} Hz  (min {min(counts)}, max {max(counts)}, "
          f"{len(counts)} windows)  ratio to {TARGET_HZ:g} Hz: {med / TARGET_HZ:.2f}")  # fmt: skip
    return med


def main() -> None:
    args = [a for a in sys.argv[1:] if not a.startswith("--")]
    seconds = float(args[0]) if args else 10.0
    browser = "--no-browser" not in sys.argv and Path(CHROMIUM).exists()
    app = load_config()
    kin = load_kinematics(app)
    data_dir = Path(tempfile.mkdtemp(prefix="bench-replay-"))
    t0 = time.perf_counter()
    run_id, _, summary = record_run(app, kin, data_dir)
    print(f"recorded run {run_id}: {summary['result']}, {summary['sim_time_s']:.1f} s of robot "
          f"time in {time.perf_counter() - t0:.1f} s")  # fmt: skip
    t0 = time.perf_counter()
    track = load(str(run_id), data_dir)
    frames = Frames(track, Frames.tool_orientations(track, kin))
    print(f"loaded {len(track)} rows ({track.t1 - track.t0:.1f} s) and their frames in "
          f"{(time.perf_counter() - t0) * 1e3:.0f} ms")  # fmt: skip
    playhead = Playhead(track.t0, track.t1, loop=True)
    urdf = resolve(app.controller.robot.dir) / "robot.urdf"
    replay = ReplayView(track, frames, playhead, config=app.controller, urdf_path=urdf, port=0)
    print(f"replay scene cap {RATE_HZ:g} Hz, {seconds:g} s per case, {replay.url}")
    results: dict[str, float] = {}
    try:
        print("no browser:")
        for speed in (1.0, 0.25, 8.0):
            results[f"{speed:g}x"] = report(f"{speed:g}x", measure(replay, playhead, speed,
                                                                  seconds))  # fmt: skip
        if browser:
            from playwright.sync_api import sync_playwright

            with sync_playwright() as p:
                b = launch_chromium(p)
                page = b.new_page(viewport={"width": 1280, "height": 720})
                page.goto(replay.url + "/")
                page.locator("canvas").first.wait_for(state="visible", timeout=60_000)
                print("one headless Chromium on the view's page:")
                for speed in (1.0, 8.0):
                    counts = measure(replay, playhead, speed, seconds)
                    clients = len(replay.view.client_list())
                    results[f"{speed:g}x browser"] = report(
                        f"{speed:g}x, {clients} client(s)", counts
                    )
                b.close()
                time.sleep(0.5)  # the view drops the client before the server stops
        else:
            print("(no browser case: --no-browser or no /usr/bin/chromium)")
    finally:
        replay.stop()
    worst = min(v for k, v in results.items() if k.startswith("1x"))
    print(
        f"1x worst median {worst:.1f} Hz: ratio to the {TARGET_HZ:g} Hz target {worst / TARGET_HZ:.2f}"
    )


if __name__ == "__main__":
    main()

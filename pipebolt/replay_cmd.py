"""`pipebolt replay RUN_ID|FILE`: a recorded run in the 3D view and the wrench plots, with play,
pause, speed and a time slider; no controller, no simulator (docs/replay.md)."""

from __future__ import annotations

import logging
import signal
import threading
from pathlib import Path

from controller.errors import PipeboltError

from .replay.player import MAX_SPEED, MIN_SPEED, Frames, Playhead, check_speed
from .replay.track import ReplayError, Track
from .settings import DEFAULT_CONFIG, load_config, resolve

log = logging.getLogger("pipebolt.replay")


def register(sub) -> None:
    p = sub.add_parser(
        "replay",
        help="replay a recorded run in the 3D view (run id, .mcap or telemetry .csv)",
        description="Replay a recorded run in the 3D view and the wrench plots: play, pause, "
        "speed, time slider. RUN_ID|FILE is a run id of DATA_DIR/runs.sqlite, a run's .mcap file "
        "or a telemetry .csv (demo --headless writes one).",
    )
    p.add_argument("source", metavar="RUN_ID|FILE", help="run id, or a .mcap / .csv file")
    p.add_argument(
        "--data-dir", type=Path, default=Path("var"), help="where runs.sqlite is (as serve)"
    )
    p.add_argument(
        "--config", type=Path, default=DEFAULT_CONFIG, help="configuration (robot, hole)"
    )
    p.add_argument(
        "--host", default="127.0.0.1", help="address the view binds to (default loopback only)"
    )
    p.add_argument("--port", type=int, default=8080, help="3D view port (0: a free one)")
    p.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help=f"playback speed, x real time [{MIN_SPEED:g}, {MAX_SPEED:g}] (default 1)",
    )
    p.add_argument(
        "--start-s", type=float, default=None, help="robot time to start at [s] (the t column)"
    )
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.add_argument("--paused", action="store_true", help="open paused")
    p.set_defaults(func=run)


def prepare(args) -> tuple[Track, Frames, Playhead, object, Path]:
    """Everything the replay needs, or ReplayError / ConfigError with one line of why."""
    from .replay.load import load
    from .rig import load_kinematics

    check_speed(args.speed)
    if not 0 <= args.port <= 65535:
        raise ReplayError(f"--port {args.port}: must be within [0, 65535]")
    app = load_config(args.config)
    track = load(args.source, args.data_dir)
    start = track.t0 if args.start_s is None else args.start_s
    if not track.t0 <= start <= track.t1:
        raise ReplayError(
            f"--start-s {args.start_s:g}: {track.info.source} spans robot time "
            f"[{track.t0:.3f}, {track.t1:.3f}] s"
        )
    kin = load_kinematics(app)
    frames = Frames(track, Frames.tool_orientations(track, kin))
    playhead = Playhead(track.t0, track.t1, speed=args.speed, start=start, loop=args.loop)
    urdf = resolve(app.controller.robot.dir) / "robot.urdf"
    return track, frames, playhead, app.controller, urdf


def run(args) -> int:
    from .replay.view import ReplayView

    done = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: done.set())  # before the port opens
    try:
        track, frames, playhead, controller_cfg, urdf = prepare(args)
    except PipeboltError as exc:  # ReplayError, ConfigError: one line of why
        print(f"pipebolt replay: {exc}", flush=True)
        return 2
    try:
        replay = ReplayView(
            track, frames, playhead, config=controller_cfg, urdf_path=urdf,
            host=args.host, port=args.port,
        )  # fmt: skip
    except (RuntimeError, OSError) as exc:
        print(f"pipebolt replay: {exc}", flush=True)
        return 2
    if replay.public:
        log.warning("the replay view on %s has no authentication: anyone who reaches it sees it",
                    args.host)  # fmt: skip
    info = track.info
    print(
        f"replay: {info.source} ({info.result or 'no result'}, {len(track)} rows, "
        f"{track.t1 - track.t0:.1f} s) at {replay.url}  (Ctrl-C to stop)",
        flush=True,
    )
    if not args.paused:
        playhead.play()
    try:
        while not done.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        replay.stop()
    return 0

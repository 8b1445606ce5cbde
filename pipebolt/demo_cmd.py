"""`pipebolt demo`: one assembly (on the simulator unless --backend says otherwise), headless
(files) or with the operator console."""

from __future__ import annotations

import json
import logging
import math
import time
from pathlib import Path

from controller.errors import ConfigError, PipeboltError

from .backend_factory import add_backend_options, backend_options
from .cell_options import SIM_OPTIONS, add_cell_options, add_stiffness_option, stiffness_overrides
from .serve_cmd import add_tls_options
from .settings import DEFAULT_CONFIG, load_config

log = logging.getLogger("pipebolt.demo")
# fasten mode only
FASTEN_KEYS = ("regrips", "thread_start_backspin_deg", "engaged_turns", "bolt_left_in_hole")


def register(sub) -> None:
    p = sub.add_parser(
        "demo", help="run one simulated assembly (calibrate, search, screw in and out)"
    )
    p.add_argument("--headless", action="store_true", help="no console: write files and exit")
    add_cell_options(p)
    add_stiffness_option(p)
    p.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder")
    p.add_argument(
        "--mcap",
        action="store_true",
        help="with --headless: also write OUT/run.mcap, the run for Foxglove (docs/mcap.md); "
        "the console records every run in DATA_DIR/mcap/ anyway",
    )
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG, help="configuration file")
    add_backend_options(p)
    add_fasten_options(p)
    console = p.add_argument_group("console (without --headless)")
    console.add_argument("--host", default="127.0.0.1", help="address the API and 3D view bind to")
    console.add_argument("--api-port", type=int, default=8000, help="REST API and dashboard port")
    console.add_argument("--viser-port", type=int, default=8080, help="3D view port")
    add_tls_options(console)
    console.add_argument(
        "--data-dir",
        type=Path,
        default=Path("var"),
        help="run history (SQLite) and persisted gains",
    )
    console.add_argument(
        "--token", default=None, help="API bearer token (default: $PIPEBOLT_TOKEN, else generated)"
    )
    p.set_defaults(func=run)


def add_fasten_options(p) -> None:
    """--screw-mode, --target-turns, --thread-start (issue 11: the whole bolt run down)."""
    g = p.add_argument_group("fastening")
    g.add_argument(
        "--screw-mode",
        choices=("one_turn", "fasten"),
        default=None,
        help="one_turn: the paper's (in to the wrist limit, then out); fasten: backspin to the "
        "click, screw in to --target-turns re-gripping at the wrist limit, leave the bolt in",
    )
    g.add_argument(
        "--target-turns", type=float, default=None, help="turns engaged to end screwing at"
    )
    g.add_argument(
        "--thread-start",
        default=None,
        metavar="RAD|random",
        help="simulated thread-start phase: radians in [0, 2 pi), or random (from the seed)",
    )


def parse_thread_start(text: str) -> float | str:
    if text == "random":
        return text
    try:
        return float(text)
    except ValueError:
        raise ValueError(
            f"--thread-start takes radians in [0, 2 pi) or 'random', got {text!r}"
        ) from None


def controller_overrides(args) -> dict:
    screw: dict = {}
    if getattr(args, "screw_mode", None) is not None:
        screw["mode"] = args.screw_mode
    if getattr(args, "target_turns", None) is not None:
        screw["target_turns"] = args.target_turns
    return {"screw": screw} if screw else {}


def sim_overrides(args) -> dict:
    upd: dict = {}
    if args.seed is not None:
        upd["seed"] = args.seed
    unc = {}
    if args.hole_offset is not None:
        unc["hole_offset_m"] = [args.hole_offset[0] / 1e3, args.hole_offset[1] / 1e3, 0.0]
    if getattr(args, "tilt_deg", None) is not None:
        unc["tilt_deg"] = args.tilt_deg
    if unc:
        upd["uncertainty"] = unc
    faults: dict = {}
    if getattr(args, "fault", None):
        faults[args.fault] = True
    if getattr(args, "fault_at", None) is not None:
        faults["fault_at"] = args.fault_at
    if getattr(args, "fault_delay", None) is not None:
        faults["fault_delay_s"] = args.fault_delay
    if faults:
        upd["faults"] = faults
    if getattr(args, "contact_stiffness", None) is not None:
        upd.update(stiffness_overrides(args.contact_stiffness))
    if getattr(args, "thread_start", None) is not None:
        upd["thread"] = {"start_phase": parse_thread_start(args.thread_start)}
    return upd


class StatusLine:
    """The headless demo's progress on stderr: robot time, phase, wrench, turns and speed.
    On a terminal a live rich line, redrawn each tick; otherwise one info log line per phase."""

    def __init__(self) -> None:
        from rich.console import Console
        from rich.progress import Progress, TextColumn

        console = Console(stderr=True)
        self.tty = console.is_terminal
        self.live = Progress(
            TextColumn("{task.description}"), console=console, disable=not self.tty
        )
        self.task = self.live.add_task("")
        self.wall0 = time.perf_counter()
        self._last = ""

    def __enter__(self) -> StatusLine:
        self.live.start()
        return self

    def __exit__(self, *exc) -> None:
        self.live.stop()

    def __call__(self, rig) -> None:
        cyc = rig.cycle
        phase = "calibrate" if cyc.mode.value == "calibrate" else cyc.sm.phase.value
        wall = time.perf_counter() - self.wall0
        t = rig.backend.t
        w = cyc.wrench_tool
        line = (
            f"t={t:6.1f} s  {phase:<16} fz={w[2]:+6.2f} N  tz={w[5]:+6.3f} N*m  "
            f"turns={cyc.sm.turned / math.tau:5.2f}  "
            f"x{t / wall if wall > 0 else 0:5.1f} real time"
        )
        if self.tty:
            self.live.update(self.task, description=line)
        elif phase != self._last:
            log.info("%s", line)
        self._last = phase


def run(args) -> int:
    from .settings import with_updates

    try:
        backend_opts = backend_options(args)
        given = [flag for key, flag in SIM_OPTIONS.items() if getattr(args, key, None) is not None]
        if args.backend != "sim" and given:
            raise ConfigError(
                f"{', '.join(given)}: options of the simulated cell; the {args.backend} backend "
                "drives a real one"
            )
        app = load_config(args.config)
        app = app.model_copy(update={"sim": with_updates(app.sim, sim_overrides(args))})
        ctl = controller_overrides(args)
        if ctl:
            app = app.model_copy(update={"controller": with_updates(app.controller, ctl)})
    except PipeboltError as exc:
        log.error("%s", exc)
        return 2
    except ValueError as exc:
        log.error("invalid option: %s", exc)
        return 2
    if not args.headless:
        from .console import run_console_demo

        return run_console_demo(app, args)
    from .demo import run_demo
    from .runstore import now_iso

    started_at = now_iso()
    try:
        with StatusLine() as status:
            summary = run_demo(
                app, args.out, status, backend=args.backend, backend_opts=backend_opts
            )
    except PipeboltError as exc:  # a backend that cannot be built or brought up
        log.error("%s", exc)
        return 2
    print(
        json.dumps(
            {
                k: summary[k]
                for k in (
                    "success",
                    "result",
                    "reason",
                    "search_time_s",
                    "peak_force_N",
                    "peak_torque_Nm",
                    "turns",
                    "sim_time_s",
                    "wall_time_s",
                    *FASTEN_KEYS,
                )
                if k in summary
            },
            indent=2,
        )
    )
    written = "summary.json, telemetry.csv, wrench.png"
    if args.mcap:
        write_demo_mcap(app, args.out, summary, started_at)
        written += ", run.mcap"
    print(f"wrote {args.out}/{written}")
    return 0 if summary["success"] else 1


def write_demo_mcap(app, out: Path, summary: dict, started_at: str) -> Path:
    """OUT/run.mcap from the demo's telemetry.csv and summary (the same path as a stored run's
    file built by GET /runs/{id}/run.mcap), after the other outputs, which it leaves as they
    are."""
    from .recording.record import run_metadata, write_run_mcap
    from .recording.recorded import Telemetry

    tel = Telemetry.from_csv((out / "telemetry.csv").read_bytes())
    meta = run_metadata(summary, run_id="demo", state="finished", started_at=started_at)
    stats = write_run_mcap(out / "run.mcap", tel, app, summary, meta)
    log.info("run.mcap: %d bytes, written in %.2f s", stats.size_bytes, stats.write_s)
    return stats.path

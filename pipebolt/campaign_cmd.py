"""`pipebolt campaign`: randomised trials over all cores, with a progress bar."""

from __future__ import annotations

import json
import logging
import sys
import time
from pathlib import Path

from controller.errors import PipeboltError

from .settings import DEFAULT_CONFIG, load_config

log = logging.getLogger("pipebolt.campaign")


def register(sub) -> None:
    p = sub.add_parser(
        "campaign", help="run N randomised simulated assemblies and report statistics"
    )
    p.add_argument("--trials", type=int, default=200, help="number of trials (>= 1)")
    p.add_argument("--seed", type=int, default=0, help="campaign seed")
    p.add_argument(
        "--offset-radius-mm",
        type=float,
        default=5.0,
        help="hole offset uniform in a disc of this radius [mm]",
    )
    p.add_argument("--max-tilt-deg", type=float, default=1.0, help="hole tilt uniform in [0, this]")
    p.add_argument(
        "--mass-error", type=float, default=0.10, help="tool mass error uniform in +-this fraction"
    )
    p.add_argument(
        "--cross-thread-fraction",
        type=float,
        default=0.0,
        help="fraction of trials with cross-threading injected (must be detected)",
    )
    p.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    p.add_argument("--json", type=Path, default=None, help="also write the report here")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    p.set_defaults(func=run)


class Bar:
    def __init__(self, stream=sys.stderr):
        self.stream, self.t0 = stream, time.perf_counter()

    def __call__(self, done: int, total: int, row: dict) -> None:
        width = 30
        filled = int(width * done / total)
        el = time.perf_counter() - self.t0
        eta = el / done * (total - done)
        mark = "ok" if row["success"] else row["result"]
        self.stream.write(
            f"\r[{'#' * filled}{'.' * (width - filled)}] {done}/{total}  {el:5.0f} s, "
            f"eta {eta:4.0f} s  last: {mark:<14}"
        )
        if done == total:
            self.stream.write("\n")
        self.stream.flush()


def run(args) -> int:
    from .campaign import CampaignSpec, run_campaign

    if args.trials < 1:
        log.error("--trials must be >= 1")
        return 2
    if not 0 <= args.cross_thread_fraction <= 1:
        log.error("--cross-thread-fraction must be in [0, 1]")
        return 2
    try:
        app = load_config(args.config)
    except PipeboltError as exc:
        log.error("%s", exc)
        return 2
    spec = CampaignSpec(
        trials=args.trials,
        seed=args.seed,
        offset_radius_m=args.offset_radius_mm / 1e3,
        max_tilt_deg=args.max_tilt_deg,
        mass_error=args.mass_error,
        cross_thread_fraction=args.cross_thread_fraction,
    )
    report = run_campaign(app, spec, args.workers, Bar())
    text = json.dumps(report, indent=2)
    print(text)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    return 0

"""`pipebolt campaign`: randomised trials over all cores or on a Dask cluster (--scheduler),
with a progress bar."""

from __future__ import annotations

import json
import logging
from pathlib import Path

from controller.errors import PipeboltError

from .cell_options import parse_stiffness, parse_stiffness_range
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
    p.add_argument(
        "--contact-stiffness",
        type=parse_stiffness,
        default=None,
        metavar="N_PER_M",
        help="every trial's contact stiffness (plate and thread axial) [N/m]",
    )
    p.add_argument(
        "--contact-stiffness-range",
        type=parse_stiffness_range,
        default=None,
        metavar="LO,HI",
        help="contact stiffness log-uniform in [LO, HI] per trial [N/m], e.g. 2e4,1e6",
    )
    p.add_argument("--csv", type=Path, default=None, help="write one line per trial here")
    p.add_argument("--workers", type=int, default=None, help="processes (default: all cores)")
    p.add_argument(
        "--scheduler",
        default=None,
        metavar="tcp://HOST:8786",
        help="run the trials on this dask.distributed scheduler's workers instead of local "
        "processes (docs/campaign.md); same report for the same seed",
    )
    p.add_argument("--json", type=Path, default=None, help="also write the report here")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG)
    from .demo_cmd import add_fasten_options

    add_fasten_options(p)
    p.set_defaults(func=run)


def trial_bar(trials: int):
    """A rich progress bar on stderr for the trials (nothing when stderr is not a terminal)
    and the callback run_campaign calls after each trial."""
    from rich.console import Console
    from rich.progress import (
        BarColumn,
        MofNCompleteColumn,
        Progress,
        TextColumn,
        TimeElapsedColumn,
        TimeRemainingColumn,
    )

    console = Console(stderr=True)
    bar = Progress(
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TextColumn("eta"),
        TimeRemainingColumn(),
        TextColumn("last: {task.fields[last]}"),
        console=console,
        disable=not console.is_terminal,
    )
    task = bar.add_task("trials", total=trials, last="")

    def on_trial(done: int, total: int, row: dict) -> None:
        mark = "ok" if row["success"] else row["result"]
        bar.update(task, completed=done, last=mark)

    return bar, on_trial


def with_fasten_options(app, args):
    """--screw-mode, --target-turns, --thread-start on every trial (a random thread start
    is drawn from each trial's own seed)."""
    from .demo_cmd import controller_overrides, parse_thread_start
    from .settings import with_updates

    ctl = controller_overrides(args)
    if ctl:
        app = app.model_copy(update={"controller": with_updates(app.controller, ctl)})
    if args.thread_start is not None:
        thread = {"thread": {"start_phase": parse_thread_start(args.thread_start)}}
        app = app.model_copy(update={"sim": with_updates(app.sim, thread)})
    return app


def run(args) -> int:
    from .campaign import CampaignSpec, run_campaign

    if args.scheduler is not None and args.workers is not None:
        log.error("--workers counts local processes; with --scheduler the cluster's workers run")
        return 2
    if args.contact_stiffness is not None and args.contact_stiffness_range is not None:
        log.error("give --contact-stiffness or --contact-stiffness-range, not both")
        return 2
    try:
        app = load_config(args.config)
        app = with_fasten_options(app, args)
    except PipeboltError as exc:
        log.error("%s", exc)
        return 2
    except ValueError as exc:
        log.error("invalid option: %s", exc)
        return 2
    try:
        spec = CampaignSpec(
            trials=args.trials,
            seed=args.seed,
            offset_radius_m=args.offset_radius_mm / 1e3,
            max_tilt_deg=args.max_tilt_deg,
            mass_error=args.mass_error,
            cross_thread_fraction=args.cross_thread_fraction,
            contact_stiffness_N_m=args.contact_stiffness,
            contact_stiffness_range=args.contact_stiffness_range,
        )
    except ValueError as exc:
        log.error("%s", exc)
        return 2
    from .campaign_dask import ClusterError

    bar, on_trial = trial_bar(spec.trials)
    try:
        with bar:
            report = run_campaign(app, spec, args.workers, on_trial, args.scheduler)
    except ClusterError as exc:
        log.error("%s", exc)
        return 2
    rows = report.pop("rows")
    if args.csv is not None:
        from .campaign import write_rows_csv

        args.csv.parent.mkdir(parents=True, exist_ok=True)
        write_rows_csv(args.csv, rows)
    text = json.dumps(report, indent=2)
    print(text)
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(text + "\n")
    return 0

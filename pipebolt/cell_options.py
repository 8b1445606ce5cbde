"""The command-line options that describe the simulated cell: seed, hole offset, tilt, fault
(and when an injected sensor/drive/loop fault starts: --fault-at, --fault-delay).

`pipebolt demo`, `pipebolt vbus up` and `python -m backends.vbus` take the same options; they
are declared here once.
"""

from __future__ import annotations

import argparse

from backends.sim.config import FAULT_AT
from backends.sim.injection import INJECTED

FAULTS = ("cross_thread", "jam", "no_hole", *INJECTED)

# argparse dest -> flag
SIM_OPTIONS = {
    "seed": "--seed",
    "hole_offset": "--hole-offset",
    "tilt_deg": "--tilt-deg",
    "fault": "--fault",
    "fault_at": "--fault-at",
    "fault_delay": "--fault-delay",
}


def parse_offset_mm(text: str) -> list[float]:
    try:
        x, y = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"--hole-offset takes two numbers in mm separated by a comma, like 3,-1.5; got {text!r}"
        ) from None
    return [x, y]


def add_cell_options(p: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """--seed, --hole-offset X,Y [mm], --tilt-deg, --fault (all default None: the config's)."""
    p.add_argument("--seed", type=int, default=None, help="simulator seed (hole pose, noise)")
    p.add_argument(
        "--hole-offset",
        type=parse_offset_mm,
        default=None,
        metavar="X,Y",
        help="true hole offset from nominal, in mm, in the hole plane",
    )
    p.add_argument("--tilt-deg", type=float, default=None, help="hole axis tilt [deg]")
    p.add_argument("--fault", choices=list(FAULTS), default=None, help="inject a simulator fault")
    p.add_argument(
        "--fault-at",
        choices=list(FAULT_AT),
        default=None,
        help="an injected sensor/drive/loop fault starts in this assembly phase (default search)",
    )
    p.add_argument(
        "--fault-delay",
        type=float,
        default=None,
        metavar="S",
        help="... this many seconds after the phase begins (default 0.5)",
    )

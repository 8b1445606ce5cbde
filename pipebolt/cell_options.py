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
    "contact_stiffness": "--contact-stiffness",
}


def parse_stiffness(text: str, flag: str = "--contact-stiffness") -> float:
    """A contact stiffness [N/m]: a finite number > 0."""
    try:
        k = float(text)
    except ValueError:
        k = float("nan")
    if not (k > 0.0 and k != float("inf")):
        raise argparse.ArgumentTypeError(
            f"{flag} takes a stiffness in N/m, a finite number > 0 like 1e6; got {text!r}"
        )
    return k


def parse_stiffness_range(text: str) -> tuple[float, float]:
    """LO,HI [N/m]: both > 0 and LO <= HI."""
    flag = "--contact-stiffness-range"
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(
            f"{flag} takes two stiffnesses in N/m separated by a comma, like 2e4,1e6; got {text!r}"
        )
    lo, hi = (parse_stiffness(v, flag) for v in parts)
    if lo > hi:
        raise argparse.ArgumentTypeError(f"{flag} {text}: LO must be <= HI, got {lo:g} > {hi:g}")
    return lo, hi


def stiffness_overrides(k: float) -> dict:
    """The simulator's contact stiffness set to k [N/m]: the plate's, and the thread's axial
    stiffness follows it (a stiff flange is stiff in its thread too; the default config has
    both at 2e4)."""
    return {"contact": {"plate_stiffness_N_m": k, "thread_axial_stiffness_N_m": k}}


def add_stiffness_option(p: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    p.add_argument(
        "--contact-stiffness",
        type=parse_stiffness,
        default=None,
        metavar="N_PER_M",
        help="simulator contact stiffness of the plate and the thread's axial stiffness [N/m] "
        "(default: the config's, 2e4)",
    )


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

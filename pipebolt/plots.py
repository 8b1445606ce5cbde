"""The wrench figure, like the paper's Fig. 11: one panel per axis (X, Y, Z), force on the left
scale and torque on the right, against robot time, with the assembly phases shaded."""

from __future__ import annotations

import itertools
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

PHASE_COLOURS = {
    "approach": "#f0f0f0",
    "contact": "#e0ecf8",
    "search": "#fdf2d0",
    "hole_found": "#e3f4e1",
    "screw_in": "#d6ecd2",
    "end_of_screwing": "#efe0f5",
    "screw_out": "#f8e0e0",
    "retract": "#ececec",
    "backspin": "#fbe3c8",  # fasten mode
    "regrip": "#fff3b0",
    "release": "#dde8f0",
    "back_out": "#f8e0e0",  # as screw_out: the bolt turned out
}


def phase_marks(phases: list[dict]) -> list[tuple[float, str, str]]:
    """Fasten mode's events on the time axis: the click (the backspin found the thread start)
    and each re-grip; (t [s], label, colour). None in one-turn mode."""
    marks = []
    for a, b in itertools.pairwise(phases):
        if a["name"] == "backspin" and b["name"] == "screw_in" and a["t_end"] is not None:
            marks.append((a["t_end"], "click", "tab:green"))
    regrips = [ph for ph in phases if ph["name"] == "regrip"]
    for n, ph in enumerate(regrips, 1):
        marks.append((ph["t_start"], f"regrip {n}", "tab:orange"))
    return marks


def wrench_figure(
    t: np.ndarray, wrench: np.ndarray, phases: list[dict], path: str | Path, title: str = ""
) -> None:
    """t: (n,) [s]; wrench: (n, 6), tool frame, applied convention;
    phases: [{name, t_start, t_end}]."""
    fig, axes = plt.subplots(3, 1, figsize=(10, 8), sharex=True)
    marks = phase_marks(phases)
    for i, (ax, name) in enumerate(zip(axes, "XYZ", strict=True)):
        for tm, label, colour in marks:
            ax.axvline(tm, color=colour, lw=0.9, ls="--")
            if i == 2:
                ax.text(tm, 0.02, f" {label}", transform=ax.get_xaxis_transform(),
                        color=colour, fontsize=7, rotation=90, va="bottom")  # fmt: skip
        for ph in phases:
            if ph["t_end"] is None or ph["name"] not in PHASE_COLOURS:
                continue
            ax.axvspan(ph["t_start"], ph["t_end"], color=PHASE_COLOURS[ph["name"]], lw=0)
            if i == 0 and ph["name"] != "regrip":  # the re-grips are labelled by their marks
                ax.text(
                    (ph["t_start"] + ph["t_end"]) / 2,
                    1.02,
                    ph["name"].replace("_", " "),
                    transform=ax.get_xaxis_transform(),
                    ha="center",
                    va="bottom",
                    fontsize=7,
                    rotation=30,
                )
        ax.plot(t, wrench[:, i], color="tab:blue", lw=0.8, label=f"F{name.lower()} [N]")
        ax.set_ylabel(f"F{name.lower()} [N]", color="tab:blue")
        ax2 = ax.twinx()
        ax2.plot(t, wrench[:, 3 + i], color="tab:red", lw=0.8, label=f"T{name.lower()} [N*m]")
        ax2.set_ylabel(f"T{name.lower()} [N*m]", color="tab:red")
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("robot time [s]")
    if title:
        fig.suptitle(title, y=0.995, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)

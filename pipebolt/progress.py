"""A one-line progress display on stderr (robot time, phase, wall-clock speed)."""

from __future__ import annotations

import sys
import time


class Progress:
    def __init__(self, stream=sys.stderr):
        self.stream = stream
        self.wall0 = time.perf_counter()
        self.tty = stream.isatty()
        self._last = ""

    def __call__(self, rig) -> None:
        cyc = rig.cycle
        phase = "calibrate" if cyc.mode.value == "calibrate" else cyc.sm.phase.value
        wall = time.perf_counter() - self.wall0
        t = rig.backend.t
        w = cyc.wrench_tool
        line = (
            f"t={t:6.1f} s  {phase:<16} fz={w[2]:+6.2f} N  tz={w[5]:+6.3f} N*m  "
            f"turns={cyc.sm.turned / 6.283185307179586:5.2f}  "
            f"x{t / wall if wall > 0 else 0:5.1f} real time"
        )
        if self.tty:
            self.stream.write("\r" + line)
        elif phase != self._last:
            self.stream.write(line + "\n")
        self._last = phase
        self.stream.flush()

    def close(self) -> None:
        if self.tty:
            self.stream.write("\n")

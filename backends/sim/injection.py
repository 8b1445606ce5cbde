"""Injected sensor, drive and loop faults of the simulated cell (`sim.faults`), and their clock.

A fault starts `fault_delay_s` after the controller first enters phase `fault_at` of the
assembly (the rig reports the phase to the simulator each cycle through `note_phase`: a test
harness hook, never control input) or, with `fault_at = "start"`, after configure(). Once on:

- sensor_stale: the sample stops updating (the last reading is repeated, never fresh);
- sensor_nan: the force axis `fault_axis` reads NaN (a broken decode), every sample;
- sensor_saturated: the axis reads its range (SensorConfig.range_*: SI-500-20) and the status
  flags it (Measurement.ok False: "sensing range exceeded"), as the Axia80's bit 30 does;
- sensor_spike: `spike_samples` samples carry `spike_N` more on that axis, then it is gone;
- tracking_error: drive `stuck_joint` stops following (it stays where it was);
- loop_stall: the controller misses `stall_s` of cycles once: the plant runs on with the
  drives holding the last command (as hardware drives do), and the next cycle comes late.

None of it costs anything when no injected fault is on (the backend keeps `injection` None).
"""

from __future__ import annotations

import math

import numpy as np

from controller.backend import Measurement

from .config import Faults, SensorConfig

INJECTED = (
    "sensor_stale",
    "sensor_nan",
    "sensor_saturated",
    "sensor_spike",
    "tracking_error",
    "loop_stall",
)
AXES = ("fx", "fy", "fz")


def injected(f: Faults) -> list[str]:
    """The injected faults that are on."""
    return [name for name in INJECTED if getattr(f, name)]


class FaultInjection:
    """The faults of `f` that are on, with their clock (robot time [s])."""

    def __init__(self, f: Faults, sensor: SensorConfig, dt: float):
        self.f = f
        self.on = injected(f)
        self.dt = dt
        self.axis = AXES.index(f.fault_axis)
        self.range_N = sensor.range_force_N
        self.t_on = f.fault_delay_s if f.fault_at == "start" else math.inf
        self.frozen: np.ndarray | None = None  # sensor_stale: the last sample
        self.spikes_left = f.spike_samples
        self.stuck_q: float | None = None
        self.stalled = False

    def note_phase(self, phase: str, t: float) -> None:
        """The controller's assembly phase at robot time t (the trigger's clock)."""
        if self.t_on == math.inf and phase == self.f.fault_at:
            self.t_on = t + self.f.fault_delay_s

    def active(self, t: float) -> bool:
        return t >= self.t_on - 1e-9

    # ---- what the sensor reports ------------------------------------------------------------
    def measure(self, m: Measurement) -> Measurement:
        """This cycle's measurement with the sensor faults that are on applied."""
        if not self.active(m.t):
            return m
        f, k = self.f, self.axis
        if f.sensor_stale:
            if self.frozen is None:
                self.frozen = m.wrench_raw.copy()
            m.wrench_raw, m.wrench_fresh = self.frozen, False
            return m
        w = m.wrench_raw.copy()
        if f.sensor_nan:
            w[k] = math.nan
        if f.sensor_spike and m.wrench_fresh and self.spikes_left > 0:
            self.spikes_left -= 1
            w[k] += f.spike_N
        if f.sensor_saturated:
            w[k] = self.range_N
            m.ok = False
            m.fault = (
                f"F/T sensor status: sensing range exceeded ({AXES[k]} at its range "
                f"{self.range_N:g} N; the reading is clipped)"
            )
        m.wrench_raw = w
        return m

    # ---- what the drives and the loop do ----------------------------------------------------
    def command(self, t: float, q: np.ndarray, q_cmd: np.ndarray) -> tuple[np.ndarray, int]:
        """The command the drives follow this period (q: where they are), and how many more
        periods the plant runs before the controller's next cycle (a loop stall)."""
        if not self.active(t + self.dt):
            return q_cmd, 0
        f, extra = self.f, 0
        if f.tracking_error:
            j = f.stuck_joint
            if self.stuck_q is None:
                self.stuck_q = float(q[j])
            q_cmd = q_cmd.copy()
            q_cmd[j] = self.stuck_q
        if f.loop_stall and not self.stalled:
            self.stalled = True
            extra = round(f.stall_s / self.dt)  # the cycles the loop misses
        return q_cmd, extra

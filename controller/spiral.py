"""Spiral hole search in the hole plane (paper eq. 23), and the pitch check.

Both spirals trace the Archimedean curve r = b theta, b = pitch / (2 pi), from the inside out,
with the paper's angle convention: (x, y) = (r sin theta, r cos theta) [m], i.e. starting along
+y and turning from +y towards +x. They differ in the timing: eq. 23 turns at a constant rate w
(path speed grows with the radius), ``ConstantSpeedSpiral`` keeps the path speed constant.
Times outside [0, duration] are clamped: the spiral holds its start and end points.
"""

from __future__ import annotations

import math
from typing import Protocol

import numpy as np

from controller.errors import ConfigError, SpiralPitchError


class Spiral(Protocol):
    pitch: float
    max_radius: float

    def position(self, t: float) -> tuple[float, float]: ...
    def radius(self, t: float) -> float: ...
    def path_speed(self, t: float) -> float: ...
    def time_to_radius(self, r: float) -> float: ...


def _positive(name: str, value: float, *, allow_inf: bool = False, zero: bool = False) -> float:
    value = float(value)
    ok = (value >= 0.0 if zero else value > 0.0) and (allow_inf or math.isfinite(value))
    if not ok or math.isnan(value):
        raise ConfigError(f"{name} = {value}: must be {'>= 0' if zero else '> 0'} and finite")
    return value


class ArchimedeanSpiral:
    """Paper eq. 23: X = v t sin(w t), Y = v t cos(w t); pitch = 2 pi v / w.

    v: radial speed [m/s]; w: turning rate [rad/s]; max_radius: end of the search [m].
    """

    def __init__(self, v: float, w: float, max_radius: float = math.inf) -> None:
        self.v = _positive("v", v)
        self.w = _positive("w", w)
        self.max_radius = _positive("max_radius", max_radius, allow_inf=True)
        self.pitch = 2.0 * math.pi * self.v / self.w
        self.duration = self.max_radius / self.v

    def _clamp(self, t: float) -> float:
        return min(max(t, 0.0), self.duration)

    def position(self, t: float) -> tuple[float, float]:
        t = self._clamp(t)
        r, theta = self.v * t, self.w * t
        return r * math.sin(theta), r * math.cos(theta)

    def radius(self, t: float) -> float:
        return self.v * self._clamp(t)

    def path_speed(self, t: float) -> float:
        """|d(x, y)/dt| = v sqrt(1 + (w t)^2) [m/s]; 0 outside the spiral's time span."""
        if not 0.0 <= t <= self.duration:
            return 0.0
        return self.v * math.hypot(1.0, self.w * t)

    def time_to_radius(self, r: float) -> float:
        _check_radius(r, 0.0, self.max_radius)
        return r / self.v


def _arc(theta: float) -> float:
    """Arc length of r = theta from 0 to theta, in units of b: s / b."""
    return 0.5 * (theta * math.sqrt(1.0 + theta * theta) + math.asinh(theta))


class ConstantSpeedSpiral:
    """r = b theta traversed at constant path speed, from radius r0 outwards.

    pitch: radius gained per turn [m]; speed: path speed [m/s]; r0: start radius [m] (a start
    at r0 > 0 avoids the spin at the centre, where the turning rate is speed / b).

    The arc length from the centre is s(theta) = b/2 (theta sqrt(1 + theta^2) + asinh theta),
    so theta(t) solves s(theta) = s(theta0) + speed t. s is increasing and convex in theta, so
    Newton's method converges from any start (one step lands right of the root, then it
    decreases monotonically). It starts from the previous solution (one or two steps at the
    control rate) or from min(u, sqrt(2 u)), u = s / b, which lies right of the root; it runs to
    machine precision, so the path speed is exact up to rounding.
    """

    def __init__(
        self, pitch: float, speed: float, r0: float = 0.0, max_radius: float = math.inf
    ) -> None:
        self.pitch = _positive("pitch", pitch)
        self.speed = _positive("speed", speed)
        self.r0 = _positive("r0", r0, zero=True)
        self.max_radius = _positive("max_radius", max_radius, allow_inf=True)
        if self.max_radius < self.r0:
            raise ConfigError(f"max_radius = {max_radius} m is below r0 = {r0} m")
        self.b = self.pitch / (2.0 * math.pi)
        self._u0 = _arc(self.r0 / self.b)
        self.duration = self.time_to_radius(self.max_radius)
        self._last = (self._u0, self.r0 / self.b)  # warm start: (u, theta)

    def theta(self, t: float) -> float:
        """Polar angle [rad] at time t (the curve's parameter, r = b theta)."""
        t = min(max(t, 0.0), self.duration)
        u = self._u0 + self.speed * t / self.b
        u_last, th = self._last
        if u == u_last:
            return th
        if abs(u - u_last) > 0.1 * (u_last + 1.0):  # far from the last call: cold start
            th = min(u, math.sqrt(2.0 * u))
        for _ in range(50):
            step = (_arc(th) - u) / math.sqrt(1.0 + th * th)
            th -= step
            if abs(step) <= 1e-14 * (1.0 + th):
                break
        self._last = (u, th)
        return th

    def position(self, t: float) -> tuple[float, float]:
        th = self.theta(t)
        r = self.b * th
        return r * math.sin(th), r * math.cos(th)

    def radius(self, t: float) -> float:
        return self.b * self.theta(t)

    def path_speed(self, t: float) -> float:
        """speed [m/s] inside the spiral's time span, 0 outside."""
        return self.speed if 0.0 <= t <= self.duration else 0.0

    def time_to_radius(self, r: float) -> float:
        _check_radius(r, self.r0, self.max_radius)
        if math.isinf(r):
            return math.inf
        return self.b * (_arc(r / self.b) - self._u0) / self.speed


def _check_radius(r: float, r_min: float, r_max: float) -> None:
    if not r_min <= r <= r_max:
        raise ConfigError(f"radius {r} m is outside the spiral's range [{r_min}, {r_max}] m")


def check_pitch(spiral: Spiral, capture_radius: float, safety_factor: float = 2.0) -> None:
    """Raise SpiralPitchError unless pitch <= 2 capture_radius / safety_factor.

    Every point inside the spiral lies within pitch / 2 of the track, so the hole (found when
    within capture_radius [m] of the track) cannot be stepped over if pitch <= 2 capture_radius.
    The default safety factor 2 asks pitch <= capture_radius, the paper's "pitch < clearance".
    """
    capture_radius = _positive("capture_radius", capture_radius)
    if not (math.isfinite(safety_factor) and safety_factor >= 1.0):
        raise ConfigError(f"safety_factor = {safety_factor}: must be >= 1")
    allowed = 2.0 * capture_radius / safety_factor
    if spiral.pitch > allowed * (1.0 + 1e-12):
        raise SpiralPitchError(
            f"spiral pitch {spiral.pitch * 1e3:.4g} mm can step over the hole: with capture radius "
            f"{capture_radius * 1e3:.4g} mm and safety factor {safety_factor:g} the pitch must be "
            f"<= {allowed * 1e3:.4g} mm (2 * capture_radius / safety_factor)"
        )


def planned_path(spiral: Spiral, r_max: float, n: int) -> np.ndarray:
    """(n, 2) points [m] of the spiral from its start to radius r_max, evenly spaced in time."""
    if n < 2:
        raise ConfigError(f"n = {n}: need at least 2 points")
    t_end = spiral.time_to_radius(r_max)
    return np.array([spiral.position(t) for t in np.linspace(0.0, t_end, n)])

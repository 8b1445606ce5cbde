"""Cartesian admittance rule (paper eqs. 13-15, 21), integrated in the control frame.

Per axis of the control frame (x, y, z, rx, ry, rz):

    M a + B v + K x = e,        e = w_desired - w_measured   (docs/conventions.md)

with ``x = [dp; dtheta]`` the correction of the commanded pose from the reference pose. The
command is ``oMcmd = oMref * offset * Exp(x)``, where ``offset`` collects the motion of the
zero-stiffness (force-controlled) axes, which have no rest position (see ``AdmittanceRule``).

Discrete stability (semi-implicit Euler, paper eq. 21: v += a dt; x += v dt). With
beta = dt B / M and kappa = dt^2 K / M, the state [x, dt v] evolves by

    A = [[1 - kappa, 1 - beta],
         [   -kappa, 1 - beta]],   trace = 2 - beta - kappa,   det = 1 - beta.

Jury's conditions for z^2 - trace z + det give |det| < 1, 1 - trace + det = kappa > 0 and
1 + trace + det = 4 - 2 beta - kappa > 0, i.e.

    0 < beta < 2   and   2 beta + kappa < 4,

and K = 0 leaves a pole at z = 1 (a pure integrator, the force-controlled axis: allowed). With
K >= 0 the second condition implies the first, so one linear inequality per axis is the region:

    dt (2 B + dt K) < 4 M.

``check_stability`` asks for ``dt (2 B + dt K) < 4 margin M``: the gains must stay a factor
``margin`` (default 0.9, a 10 % margin) inside the boundary. The margin does not cover the
environment's stiffness, which adds to K in contact; choose M so that dt^2 K_env / M stays small.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import pinocchio as pin

from controller.axes import AXES
from controller.config import GainsConfig
from controller.errors import ConfigError, UnstableGainsError

Vector6 = Sequence[float] | np.ndarray
DEFAULT_MARGIN = 0.9
_BOUNDS = GainsConfig.bounds()  # the one source of the gains' bounds and units


def _unit(field: str, axis: int) -> str:
    return _BOUNDS[field].units[axis >= 3]


def _vector6(
    name: str, value: Sequence[float] | np.ndarray, *, allow_inf: bool = False
) -> np.ndarray:
    """A read-only float (6,) copy of ``value``; NaN (and inf unless allowed) is a ConfigError."""
    arr = np.array(value, dtype=float).reshape(-1)
    if arr.shape != (6,):
        raise ConfigError(f"{name} must have 6 values ({', '.join(AXES)}), got {arr.size}")
    bad = np.isnan(arr) if allow_inf else ~np.isfinite(arr)
    if bad.any():
        i = int(np.argmax(bad))
        raise ConfigError(f"{name}[{i}] = {arr[i]} is not a finite number")
    arr.flags.writeable = False
    return arr


@dataclass(frozen=True, eq=False)
class AdmittanceGains:
    """Diagonal M, B, K in the control frame, axes AXES, within the bounds and in the units of
    GainsConfig's fields of the same names (``GainsConfig.bounds()``); a stiffness of 0 means
    pure force control on that axis. Out of bounds: ConfigError naming the field and axis.
    """

    mass: np.ndarray
    damping: np.ndarray
    stiffness: np.ndarray

    def __post_init__(self) -> None:
        for field in ("mass", "damping", "stiffness"):
            arr = _vector6(field, getattr(self, field))
            _BOUNDS[field].check(field, arr.tolist())
            object.__setattr__(self, field, arr)


def discrete_poles(m: float, b: float, k: float, dt: float) -> np.ndarray:
    """Eigenvalues (2,) of one axis' semi-implicit Euler update; stable iff all |z| < 1 (K > 0)."""
    beta, kappa = dt * b / m, dt * dt * k / m
    A = np.array([[1.0 - kappa, 1.0 - beta], [-kappa, 1.0 - beta]])
    return np.linalg.eigvals(A)


def check_stability(gains: AdmittanceGains, dt: float, margin: float = DEFAULT_MARGIN) -> None:
    """Raise UnstableGainsError unless dt (2 B + dt K) < 4 margin M on every axis.

    dt: control period in [s]. margin: fraction of the stability boundary allowed, in (0, 1].
    """
    if not (math.isfinite(dt) and dt > 0.0):
        raise ConfigError(f"dt = {dt} s: the control period must be finite and > 0")
    if not (0.0 < margin <= 1.0):
        raise ConfigError(f"margin = {margin}: must be in (0, 1]")
    M, B, K = gains.mass, gains.damping, gains.stiffness
    bad = dt * (2.0 * B + dt * K) >= 4.0 * margin * M
    if bad.any():
        i = int(np.argmax(bad))
        raise _unstable(float(M[i]), float(B[i]), float(K[i]), i, dt, margin)


def _unstable(M: float, B: float, K: float, i: int, dt: float, margin: float) -> UnstableGainsError:
    um, ub, uk = _unit("mass", i), _unit("damping", i), _unit("stiffness", i)
    lim = 4.0 * margin * M
    m_min = dt * (2.0 * B + dt * K) / (4.0 * margin)
    raise_mass = f"or raise mass[{i}] above {m_min:.4g} {um}"
    rule = f"stable region with margin {margin:g}: 2*dt*B + dt^2*K < 4*{margin:g}*M"
    if dt * dt * K < lim:  # some damping works: blame the damping
        b_max = (lim - dt * dt * K) / (2.0 * dt)
        with_k = f" and stiffness[{i}] = {K:g} {uk}" if K > 0.0 else ""
        msg = (
            f"damping[{i}] ({AXES[i]}) = {B:g} {ub} is unstable with mass[{i}] = {M:g} {um}"
            f"{with_k} at dt = {dt:g} s: need damping < {b_max:.4g} {ub} ({raise_mass}); {rule}"
        )
        return UnstableGainsError(msg, field="damping", axis=i)
    k_max = (lim - 2.0 * dt * B) / (dt * dt)
    need = (
        f"need stiffness < {k_max:.4g} {uk}"
        if k_max > 0.0
        else f"need stiffness < {lim / dt**2:.4g} {uk} and damping < {lim / (2 * dt):.4g} {ub}"
    )
    msg = (
        f"stiffness[{i}] ({AXES[i]}) = {K:g} {uk} is unstable with mass[{i}] = {M:g} {um} and "
        f"damping[{i}] = {B:g} {ub} at dt = {dt:g} s: {need} ({raise_mass}); {rule}"
    )
    return UnstableGainsError(msg, field="stiffness", axis=i)


class AdmittanceRule:
    """The spring-damper state and its integration, one call of ``step`` per control period.

    State, in the reference (= control) frame: ``x`` (6,) the spring deflection [m, rad]
    (translation; rotation vector) and ``v`` (6,) its rate [m/s, rad/s].

    Zero-stiffness axes fold into ``offset``: an axis with K = 0 has no rest position, so after
    each step its x component is moved into an SE(3) offset, ``offset = offset * Exp(component)``,
    and zeroed. x stays small (a bolt turned several turns about z never wraps the log map) and
    ``max_deflection`` bounds only spring deflections; ``travel`` says how far the force-controlled
    axes went. Springs act about ``oMref * offset``: an axis whose stiffness goes from 0 to K > 0
    takes the current offset as its rest position.

    Non-selected axes have x = v = 0 (deselecting a sprung axis drops its deflection at once).
    """

    def __init__(
        self,
        gains: AdmittanceGains,
        dt: float,
        max_deflection: Vector6,
        max_velocity: Vector6,
        margin: float = DEFAULT_MARGIN,
    ) -> None:
        """dt: control period [s]. max_deflection: |x| bound per axis [m, rad], > 0 (inf: none).
        max_velocity: |v| bound per axis [m/s, rad/s], > 0 (inf: none)."""
        check_stability(gains, dt, margin)
        self.dt = float(dt)
        self.margin = margin
        self._xmax = _positive6("max_deflection", max_deflection)
        self._vmax = _positive6("max_velocity", max_velocity)
        self._xmax_l, self._vmax_l = self._xmax.tolist(), self._vmax.tolist()
        # (start (3, 6), target - start (3, 6), target, elapsed [s], duration [s])
        self._ramp: tuple[np.ndarray, np.ndarray, AdmittanceGains, float, float] | None = None
        self._apply(gains.mass, gains.damping, gains.stiffness)
        self.reset()

    # --- gains --------------------------------------------------------------------------
    @property
    def gains(self) -> AdmittanceGains:
        """The gains in force now (blended while a ramp runs)."""
        return AdmittanceGains(self._M, self._B, self._K)

    @property
    def ramping(self) -> bool:
        return self._ramp is not None

    def set_gains(self, gains: AdmittanceGains) -> None:
        """Switch to ``gains`` now (cancels a ramp); on UnstableGainsError nothing changes."""
        check_stability(gains, self.dt, self.margin)
        self._ramp = None
        self._apply(gains.mass, gains.damping, gains.stiffness)

    def ramp_to(self, gains: AdmittanceGains, duration: float) -> None:
        """Blend from the current gains to ``gains`` linearly over ``duration`` [s] inside step().

        All three fields move with the same blend factor. Every intermediate set is stable:
        per axis the stable set {(M, B, K): M > 0, B > 0, K >= 0, dt (2B + dt K) < 4 margin M}
        is an intersection of half-spaces (a convex cone), so a blend of two stable sets stays in
        it; only the target needs checking (the current gains were checked when set). Frozen
        stability of each step does not by itself prove the time-varying loop stable, but a ramp
        much slower than the axis' time constants does not excite it.
        On UnstableGainsError nothing changes.
        """
        if not (math.isfinite(duration) and duration >= 0.0):
            raise ConfigError(f"ramp duration = {duration} s: must be finite and >= 0")
        check_stability(gains, self.dt, self.margin)
        if duration < self.dt:
            self.set_gains(gains)
            return
        start = np.stack((self._M, self._B, self._K))
        delta = np.stack((gains.mass, gains.damping, gains.stiffness)) - start
        self._ramp = (start, delta, gains, 0.0, float(duration))

    def _apply(self, M: np.ndarray, B: np.ndarray, K: np.ndarray) -> None:
        self._M, self._B, self._K = M, B, K
        # v' = c_v v + c_e e - c_x x  ==  v + dt/M (e - B v - K x); plain floats for step():
        # per axis (c_v, c_e, c_x, max |v|, max |x|, K == 0: fold, no rest position)
        c_e = self.dt / M
        self._axes = tuple(
            zip(
                (1.0 - B * c_e).tolist(),
                c_e.tolist(),
                (K * c_e).tolist(),
                self._vmax_l,
                self._xmax_l,
                (K == 0.0).tolist(),
                strict=True,
            )
        )

    def _advance_ramp(self) -> None:
        start, delta, g1, t, T = self._ramp  # type: ignore[misc]
        t += self.dt
        if t >= T - 1e-12 * T:
            self._ramp = None
            self._apply(g1.mass, g1.damping, g1.stiffness)
            return
        self._ramp = (start, delta, g1, t, T)
        self._apply(*(start + (t / T) * delta))  # rows M, B, K, one blend factor for all

    # --- state --------------------------------------------------------------------------
    def reset(self) -> None:
        """Zero x, v, the offset and the travel."""
        self._x = [0.0] * 6
        self._v = [0.0] * 6
        self._offset = pin.SE3.Identity()
        self._turned = [0.0] * 6

    @property
    def x(self) -> np.ndarray:
        """(6,) spring deflection [m, rad] in the reference frame (a copy)."""
        return np.array(self._x)

    @x.setter
    def x(self, value: Vector6) -> None:
        self._x = [float(c) for c in np.reshape(value, 6)]

    @property
    def v(self) -> np.ndarray:
        """(6,) rate of x [m/s, rad/s] (a copy)."""
        return np.array(self._v)

    @v.setter
    def v(self, value: Vector6) -> None:
        self._v = [float(c) for c in np.reshape(value, 6)]

    @property
    def offset(self) -> pin.SE3:
        """refMoffset: the folded motion of the zero-stiffness axes (a copy)."""
        return pin.SE3(self._offset)

    @property
    def travel(self) -> np.ndarray:
        """(6,) offset translation [m] (reference frame), then the rotation folded per axis [rad],
        summed without wrapping (3 turns about z read 6 pi)."""
        return np.concatenate((self._offset.translation, self._turned[3:]))

    def step(self, wrench_error: Vector6, selected: Sequence[bool] | np.ndarray) -> bool:
        """Integrate one period. wrench_error (6,) = desired - measured, control frame [N, N*m].
        selected (6,) bool: the axes that comply. Returns False, holding the state, if
        wrench_error is not finite (the real-time path does not raise)."""
        # Plain floats: six axes of scalar math cost ~1.5 us, numpy ufuncs on (6,) ~6 us.
        e = wrench_error.tolist() if isinstance(wrench_error, np.ndarray) else wrench_error
        sel = selected.tolist() if isinstance(selected, np.ndarray) else selected
        if not math.isfinite(sum(e)):  # NaN or inf anywhere
            return False
        if self._ramp is not None:
            self._advance_ramp()
        x, v, dt, turned = self._x, self._v, self.dt, self._turned
        nx, nv, fold = [0.0] * 6, [0.0] * 6, None
        for i, (c_v, c_e, c_x, vmax, xmax, free) in enumerate(self._axes):
            if not sel[i]:
                continue  # x = v = 0
            vi = c_v * v[i] + c_e * e[i] - c_x * x[i]
            if vi > vmax:
                vi = vmax
            elif vi < -vmax:
                vi = -vmax
            xi = x[i] + vi * dt
            if free:  # no rest position: fold into the offset, no deflection bound
                if fold is None:
                    fold = [0.0] * 6
                fold[i] = xi
                turned[i] += xi
            else:
                # anti-windup: a clamped component keeps no velocity pushing further out
                if xi > xmax:
                    xi, vi = xmax, min(vi, 0.0)
                elif xi < -xmax:
                    xi, vi = -xmax, max(vi, 0.0)
                nx[i] = xi
            nv[i] = vi
        if fold is not None:
            self._offset = self._offset * pin.exp6(np.array(fold))
        self._x, self._v = nx, nv
        return True

    def command(self, oMref: pin.SE3) -> pin.SE3:
        """oMcmd = oMref * offset * Exp(x): the commanded pose of the control frame."""
        oMcmd = oMref * self._offset
        if any(self._x):  # x = 0 (every axis force-controlled or off): Exp(x) is the identity
            oMcmd = oMcmd * pin.exp6(np.array(self._x))
        return oMcmd


def _positive6(name: str, value: Vector6) -> np.ndarray:
    arr = _vector6(name, value, allow_inf=True)
    if (arr <= 0.0).any():
        i = int(np.argmax(arr <= 0.0))
        raise ConfigError(f"{name}[{i}] ({AXES[i]}) = {arr[i]:g}: must be > 0 (inf for no limit)")
    return arr

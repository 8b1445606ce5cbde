"""Contact between the bolt and a plate with a countersunk threaded hole, in plain floats.

No physics engine does threads cheaply and robustly (see ../shared/notes/assembly-anchors.md
section 4: SDF nut-bolt models segfault under admittance control, convex hulls cannot thread),
so this is an analytic penalty model, written here because no maintained library offers one.

Everything is in the **hole frame** (origin at the hole centre on the plate surface, z out of
the plate) and returns the wrench the environment exerts **on the bolt**, about the bolt tip.

Regimes:
1. Free / plate / countersink: the tip rests on a floor of height h(e), e = lateral offset of the
   tip from the hole axis: h = 0 on the plate; h = e - r_c on the 45-degree countersink
   (r_c = countersink radius - tip radius, the capture radius) with a rounded bottom. Penalty
   normal force k*depth + c*rate along the floor normal (which centres the bolt on the chamfer),
   tanh-smoothed Coulomb friction against sliding, and on the flat plate the tilted tip disc
   touching at its lowest point (so tilt makes a moment).
2. Engaged: once the tip sits at the funnel bottom, pressed, the thread takes over. A helical
   constraint z = z_e - lead/(2 pi) (theta - theta_e) acts axially with flank play; the thread
   holds the bolt laterally (beyond a radial play) and, as it goes in, in tilt. Resisting torque
   about the axis = thread friction (screw mechanics, lead angle) + binding from the lateral
   force and the tilt moment (so Fx, Fy, Tx, Ty appear and decay as the compliance aligns the
   bolt, as in the paper's Fig. 11) + the cross-threading or jam terms when injected.
   Turning back past theta_e releases the thread.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from .config import ContactModel, Faults, HoleGeometry

SQRT_HALF = math.sqrt(0.5)


@dataclass
class HoleContactState:
    engaged: bool = False
    cross_threaded: bool = False
    theta_engage: float = 0.0  # bolt rotation angle when the thread caught [rad]
    z_engage: float = 0.0  # tip height when the thread caught [m]
    regime: str = "free"
    depth: float = 0.0  # thread engagement depth [m]
    theta_seated: float | None = None  # lowest bolt angle since it sat on the thread crest


class HoleContact:
    """Stateful contact model; call `step` once per simulation step."""

    def __init__(self, geometry: HoleGeometry, contact: ContactModel, faults: Faults):
        self.g = geometry
        self.c = contact
        self.faults = faults
        self.r_tip = geometry.bolt_tip_diameter_m / 2
        self.r_cs = geometry.countersink_diameter_m / 2
        self.r_c = self.r_cs - self.r_tip  # capture radius of the countersink
        # offset below which the tip's edge is inside the minor diameter: the tip then sits on
        # the crest of the first internal thread, free to rest off-centre by up to e_b
        self.e_b = max(0.0, geometry.minor_diameter_m / 2 - self.r_tip)
        d2 = geometry.pitch_diameter_m
        self.r_m = d2 / 2
        tan_lead = geometry.thread_pitch_m / (math.pi * d2)
        mu_eff = contact.thread_friction / math.cos(math.radians(30.0))  # 60 degree profile
        # torque per newton of axial load to turn the thread when the load drives the advance
        self.thread_torque_per_N = max(
            0.0, self.r_m * (mu_eff - tan_lead) / (1 + mu_eff * tan_lead)
        )
        self.state = HoleContactState()

    @property
    def capture_radius(self) -> float:
        return self.r_c

    # ---- floor of regime 1 -------------------------------------------------------------------
    def floor(self, x: float, y: float) -> tuple[float, float, float, float]:
        """Floor height under the tip and its unit normal (nx, ny, nz).

        Plate (h = 0) outside the capture radius r_c; the 45-degree countersink inside it, down
        to where the tip's edge passes the minor diameter (e_b); there the tip sits on the crest
        of the first internal thread: a flat bottom, blended C1 into the cone.
        """
        if self.faults.no_hole:
            return 0.0, 0.0, 0.0, 1.0
        e = math.hypot(x, y)
        r_c, e_b, eps = self.r_c, self.e_b, self.g.centre_blend_m
        if e >= r_c:
            return 0.0, 0.0, 0.0, 1.0
        if e >= e_b + eps:
            return e - r_c, -x / e * SQRT_HALF, -y / e * SQRT_HALF, SQRT_HALF
        if e <= e_b - eps:
            return e_b - r_c, 0.0, 0.0, 1.0
        # parabola from slope 0 at e_b - eps to slope 1 at e_b + eps
        u = e - (e_b - eps)
        h = e_b - r_c + u * u / (4 * eps)
        slope = u / (2 * eps)
        n = math.sqrt(1 + slope * slope)
        return h, -slope * x / (e * n), -slope * y / (e * n), 1 / n

    def step(
        self,
        p: tuple[float, float, float],
        v: tuple[float, float, float],
        axis: tuple[float, float, float],
        theta: float,
        omega: float,
    ) -> tuple[float, float, float, float, float, float]:
        """Wrench on the bolt [fx, fy, fz, mx, my, mz] in the hole frame, about the tip.

        p: tip position [m]; v: tip velocity [m/s]; axis: bolt axis (tool z, head to tip);
        theta: bolt rotation about its axis, accumulated [rad]; omega: its rate [rad/s].
        """
        s = self.state
        if s.engaged and theta < s.theta_engage - 0.05:
            s.engaged = False  # turned back past the start of the thread: released
        if s.engaged:
            return self._threaded(p, v, axis, theta, omega)
        return self._floor_contact(p, v, axis, theta, omega)

    def _floor_contact(self, p, v, axis, theta, omega):
        s = self.state
        x, y, z = p
        h, nx, ny, nz = self.floor(x, y)
        e = math.hypot(x, y)
        ax, ay, az = axis
        # lowest point of the tilted tip disc, faded in over the last 0.3 mm before the rim
        cx = cy = cz = 0.0
        sin_tilt = math.hypot(ax, ay)
        if sin_tilt > 1e-9 and e > self.r_c - 3e-4:
            fade = min(1.0, (e - (self.r_c - 3e-4)) / 3e-4) if not self.faults.no_hole else 1.0
            wx, wy, wz = az * ax, az * ay, -1.0 + az * az  # -e_z minus its component along axis
            wn = math.sqrt(wx * wx + wy * wy + wz * wz)
            k = self.r_tip * fade / wn
            cx, cy, cz = wx * k, wy * k, wz * k
        elif 1e-9 < e < self.r_c and not self.faults.no_hole:
            cx, cy = self.r_tip * x / e, self.r_tip * y / e  # far edge on the cone
        depth = h - (z + cz)
        if depth <= 0.0:
            s.regime = "free"
            return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        vn = v[0] * nx + v[1] * ny + v[2] * nz
        fn = self.c.plate_stiffness_N_m * depth * nz - self.c.plate_damping_Ns_m * vn
        if fn <= 0.0:
            return 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        # friction against the tangential sliding velocity
        tx, ty, tz = v[0] - vn * nx, v[1] - vn * ny, v[2] - vn * nz
        vt = math.sqrt(tx * tx + ty * ty + tz * tz)
        fx, fy, fz = fn * nx, fn * ny, fn * nz
        if vt > 1e-12:
            k = -self.c.friction * fn * math.tanh(vt / self.c.friction_speed_mps) / vt
            fx, fy, fz = fx + k * tx, fy + k * ty, fz + k * tz
        s.regime = "plate" if h == 0.0 else "countersink"
        mx, my, mz = cy * fz - cz * fy, cz * fx - cx * fz, cx * fy - cy * fx
        self._maybe_engage(x, y, z, h, theta, omega, fz)
        return fx, fy, fz, mx, my, mz

    def _maybe_engage(self, x, y, z, h, theta, omega, load) -> None:
        """The thread catches once the seated bolt has turned forward by engage_turn_rad (so a
        wobble of the wrist while searching does not engage it); the flank then takes over the
        axial load the crest was carrying (seat placed so the force is continuous). The phase of
        the thread start is not modelled: it catches within those first degrees."""
        s = self.state
        e = math.hypot(x, y)
        seated = (
            not self.faults.no_hole
            and e <= self.e_b + self.g.centre_blend_m
            and z <= self.e_b - self.r_c + 2e-4
        )
        if not seated:
            s.theta_seated = None
            return
        if s.theta_seated is None or theta < s.theta_seated:
            s.theta_seated = theta
        if theta - s.theta_seated < self.g.engage_turn_rad:
            return
        s.engaged = True
        s.cross_threaded = self.faults.cross_thread
        s.theta_engage = theta
        s.z_engage = z + load / self.c.thread_axial_stiffness_N_m
        s.depth = 0.0
        s.theta_seated = None

    def _threaded(self, p, v, axis, theta, omega):
        s, c, f = self.state, self.c, self.faults
        x, y, z = p
        turned = theta - s.theta_engage
        lead = self.g.thread_pitch_m * (f.cross_thread_lead_ratio if s.cross_threaded else 1.0)
        z_helix = s.z_engage - lead * turned / (2 * math.pi)
        d = z - z_helix
        play = c.thread_axial_play_m
        k_ax = c.thread_axial_stiffness_N_m
        if d < 0.0:
            fz = -k_ax * d - 20.0 * min(v[2], 0.0)
        elif d > play:
            fz = -k_ax * (d - play) - 20.0 * max(v[2], 0.0)
        else:
            fz = 0.0
        depth = max(0.0, s.z_engage - z - self.c.thread_axial_play_m)
        s.depth = depth
        if depth > self.g.depth_m:  # bottomed out in a blind hole
            fz += k_ax * (depth - self.g.depth_m)
        # lateral: the flanks pull the bolt onto the hole axis beyond the radial play
        e = math.hypot(x, y)
        fx = fy = 0.0
        if e > c.thread_radial_play_m:
            k = -c.thread_lateral_stiffness_N_m * (e - c.thread_radial_play_m) / e
            fx, fy = k * x - 20.0 * v[0], k * y - 20.0 * v[1]
        f_lat = math.hypot(fx, fy)
        # tilt: the engaged flanks align the bolt axis with the hole axis (-z)
        ax, ay, az = axis
        k_t = c.thread_tilt_stiffness_Nm_rad * min(1.0, depth / self.g.thread_pitch_m)
        mx, my = -ay * k_t, ax * k_t  # k_t * (axis x -e_z)
        m_tilt = math.hypot(mx, my)
        resist = abs(fz) * self.thread_torque_per_N + c.binding * (self.r_m * f_lat + m_tilt)
        if s.cross_threaded:
            resist += f.cross_thread_torque_Nm_rad * max(0.0, turned)
        t_axis = -resist * math.tanh(omega / c.rotation_speed_rad_s)
        if f.jam and turned > f.jam_after_rad:  # seized: a stiff rotational stop
            t_axis -= f.jam_stiffness_Nm_rad * (turned - f.jam_after_rad) + 0.05 * omega
        s.regime = "cross_threaded" if s.cross_threaded else "threaded"
        return fx, fy, fz, mx + t_axis * ax, my + t_axis * ay, t_axis * az

"""Contact between the bolt and a plate with a countersunk threaded hole: compiled scalar kernels.

No physics engine does threads cheaply and robustly: MuJoCo's SDF nut-bolt plugin crashes with
an admittance-controlled arm (https://github.com/google-deepmind/mujoco/issues/1633) and MuJoCo
collides meshes as convex hulls, so a bolt cannot enter a meshed hole
(https://github.com/google-deepmind/mujoco/issues/61). So this is an analytic penalty model,
written here because no maintained library offers one.

Everything is in the **hole frame** (origin at the hole centre on the plate surface, z out of
the plate) and returns the wrench the environment exerts **on the bolt**, about the bolt tip.

Regimes:
1. Free / plate / countersink: the tip rests on a floor of height h(e), e = lateral offset of the
   tip from the hole axis: h = 0 on the plate; h = e - r_c on the 45-degree countersink
   (r_c = countersink radius - tip radius, the capture radius) with a rounded bottom. Penalty
   normal force k*depth + c*rate along the floor normal (which centres the bolt on the chamfer),
   tanh-smoothed Coulomb friction against sliding, and on the flat plate the normal force
   acting at the tip face's centre of pressure, which moves from the face's centre to the lowest
   point of its rim as the tilt grows (so tilt makes a moment, at most F_n * r_tip, continuous
   in the tilt: an effective rotational stiffness F_n * r_tip / tip_face_tilt_rad, about
   120 N*m/rad at 5 N by default).
2. Engaged: once the tip sits at the funnel bottom, pressed, the thread takes over. A helical
   constraint z = z_e - lead/(2 pi) (theta - theta_e) acts axially with flank play; the thread
   holds the bolt laterally (beyond a radial play) and, as it goes in, in tilt. Resisting torque
   about the axis = thread friction (screw mechanics, lead angle) + binding from the lateral
   force and the tilt moment (so Fx, Fy, Tx, Ty appear and decay as the compliance aligns the
   bolt, as in the paper's Fig. 11) + the cross-threading or jam terms when injected.
   Turning back past theta_e releases the thread.
   The thread start (ThreadStart.start_phase): 0 catches after engage_turn_rad of forward
   turning from the seat. A phase puts the meeting of the bolt's start and the thread's at
   theta_seat + phase (mod 2 pi): until then the bolt rides the crest, forward turning makes no
   axial progress; where the starts meet, turning either way, the bolt drops by click_depth
   (the click fitters feel when they turn a bolt backwards) and the thread holds it.

The model runs once per simulated millisecond, so it is written as numba kernels over a
parameter vector and a state vector (layouts below; `contact_params` packs the former from the
validated configuration). `HoleContact` wraps them for Python callers (tests, tools). With
NUMBA_DISABLE_JIT=1 the same code runs as plain Python.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from .config import ContactModel, Faults, HoleGeometry, ThreadStart

SQRT_HALF = math.sqrt(0.5)

# ---- parameter vector layout (constants of one simulation) -----------------------------------
NO_HOLE = 0  # 1.0: blind plate
R_TIP = 1  # bolt tip radius [m]
R_C = 2  # capture radius of the countersink [m]
E_B = 3  # offset below which the tip sits on the first thread crest [m]
BLEND = 4  # rounding of the countersink bottom edge [m]
ENGAGE_TURN = 5  # forward turn of the seated bolt before the thread catches [rad]
PITCH = 6  # thread pitch [m]
DEPTH = 7  # depth of the threaded hole [m]
R_M = 8  # mean thread radius [m]
THREAD_T_PER_N = 9  # torque per newton of axial load to turn the thread [N*m/N]
PLATE_K = 10  # plate contact stiffness [N/m]
PLATE_C = 11  # plate contact damping [N*s/m]
MU = 12  # Coulomb coefficient bolt/plate
MU_SPEED = 13  # tanh smoothing speed of friction [m/s]
AX_K = 14  # thread axial stiffness [N/m]
AX_PLAY = 15  # thread axial (flank) play [m]
LAT_K = 16  # thread lateral stiffness [N/m]
RAD_PLAY = 17  # thread radial play [m]
TILT_K = 18  # thread tilt stiffness once a pitch is in [N*m/rad]
BINDING = 19  # resisting torque per unit (r*|lateral force| + |tilt moment|)
ROT_SPEED = 20  # tanh smoothing of the thread friction [rad/s]
CROSS = 21  # 1.0: the thread starts in the wrong groove
CROSS_LEAD = 22  # lead ratio when cross-threaded
CROSS_TORQUE = 23  # resisting torque growth when cross-threaded [N*m/rad]
JAM = 24  # 1.0: the thread seizes
JAM_AFTER = 25  # ... after this much turning [rad]
JAM_K = 26  # stiffness of the seized thread as a stop [N*m/rad]
FACE_TILT = 27  # tilt over which the tip's centre of pressure moves from centre to rim [rad]
PHASED = 28  # 1.0: the thread start has a phase (else it catches after ENGAGE_TURN, as before)
START_PHASE = 29  # forward turn from the first seat to the thread start [rad]
CLICK = 30  # axial drop when the bolt's start passes the thread's start [m]
CLICK_RAMP = 31  # turned back past the start, the bolt rides up onto the crest over [rad]
CROSS_AFTER = 32  # cross-threading begins after this much turning (0: from the start) [rad]
N_PARAMS = 33

# ---- state vector layout ----------------------------------------------------------------------
ENGAGED = 0  # 1.0 while the thread holds the bolt
CROSS_THREADED = 1  # 1.0 if it caught in the wrong groove
THETA_ENGAGE = 2  # bolt rotation angle when the thread caught [rad]
Z_ENGAGE = 3  # tip height when the thread caught [m]
REGIME = 4  # index into REGIMES
THREAD_DEPTH = 5  # thread engagement depth [m]
THETA_SEATED = 6  # lowest bolt angle since it sat on the thread crest; NaN: not seated
THETA_START = 7  # bolt angle at which its start meets the thread's (mod 2 pi); NaN: unseated
THETA_PREV = 8  # bolt angle of the last seated step on the crest [rad]
IN_GROOVE = 9  # 1.0 once the engaged bolt's thread is down in the groove (upper flank active)
N_STATE = 10

REGIMES = ("free", "plate", "countersink", "threaded", "cross_threaded")
_FREE, _PLATE, _COUNTERSINK, _THREADED, _CROSS_THREADED = range(5)


def contact_params(
    geometry: HoleGeometry,
    contact: ContactModel,
    faults: Faults,
    thread: ThreadStart | None = None,
    start_phase: float = 0.0,
) -> np.ndarray:
    """The parameter vector of the kernels, from the validated configuration. start_phase:
    the thread start [rad] (ThreadStart.start_phase resolved: "random" drawn by the caller);
    0 keeps the catch-at-once model."""
    P = np.zeros(N_PARAMS)
    r_tip = geometry.bolt_tip_diameter_m / 2
    d2 = geometry.pitch_diameter_m
    tan_lead = geometry.thread_pitch_m / (math.pi * d2)
    mu_eff = contact.thread_friction / math.cos(math.radians(30.0))  # 60 degree profile
    P[NO_HOLE] = float(faults.no_hole)
    P[R_TIP] = r_tip
    P[R_C] = geometry.countersink_diameter_m / 2 - r_tip
    # the tip's edge is inside the minor diameter below this offset: it then sits on the crest
    # of the first internal thread, free to rest off-centre by up to e_b
    P[E_B] = max(0.0, geometry.minor_diameter_m / 2 - r_tip)
    P[BLEND] = geometry.centre_blend_m
    P[ENGAGE_TURN] = geometry.engage_turn_rad
    P[PITCH] = geometry.thread_pitch_m
    P[DEPTH] = geometry.depth_m
    P[R_M] = d2 / 2
    # torque per newton of axial load to turn the thread when the load drives the advance
    P[THREAD_T_PER_N] = max(0.0, d2 / 2 * (mu_eff - tan_lead) / (1 + mu_eff * tan_lead))
    P[PLATE_K] = contact.plate_stiffness_N_m
    P[PLATE_C] = contact.plate_damping_Ns_m
    P[MU] = contact.friction
    P[MU_SPEED] = contact.friction_speed_mps
    P[AX_K] = contact.thread_axial_stiffness_N_m
    P[AX_PLAY] = contact.thread_axial_play_m
    P[LAT_K] = contact.thread_lateral_stiffness_N_m
    P[RAD_PLAY] = contact.thread_radial_play_m
    P[TILT_K] = contact.thread_tilt_stiffness_Nm_rad
    P[BINDING] = contact.binding
    P[ROT_SPEED] = contact.rotation_speed_rad_s
    P[CROSS] = float(faults.cross_thread)
    P[CROSS_LEAD] = faults.cross_thread_lead_ratio
    P[CROSS_TORQUE] = faults.cross_thread_torque_Nm_rad
    P[CROSS_AFTER] = faults.cross_thread_after_rad
    P[JAM] = float(faults.jam)
    P[JAM_AFTER] = faults.jam_after_rad
    P[JAM_K] = faults.jam_stiffness_Nm_rad
    P[FACE_TILT] = contact.tip_face_tilt_rad
    t = thread if thread is not None else ThreadStart()
    P[PHASED] = 1.0 if start_phase != 0.0 else 0.0
    P[START_PHASE] = start_phase
    P[CLICK] = t.click_depth_m
    P[CLICK_RAMP] = t.click_ramp_rad
    return P


def initial_state() -> np.ndarray:
    S = np.zeros(N_STATE)
    S[THETA_SEATED] = np.nan
    S[THETA_START] = np.nan
    return S


@njit(cache=True)
def floor(P, x, y):
    """Floor height under the tip and its unit normal (h, nx, ny, nz).

    Plate (h = 0) outside the capture radius r_c; the 45-degree countersink inside it, down
    to where the tip's edge passes the minor diameter (e_b); there the tip sits on the crest
    of the first internal thread: a flat bottom, blended C1 into the cone.
    """
    if P[NO_HOLE] != 0.0:
        return 0.0, 0.0, 0.0, 1.0
    e = math.hypot(x, y)
    r_c, e_b, eps = P[R_C], P[E_B], P[BLEND]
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


@njit(cache=True)
def contact_step(P, S, x, y, z, vx, vy, vz, ax, ay, az, theta, omega, w):
    """Write the wrench on the bolt [fx, fy, fz, mx, my, mz] (hole frame, about the tip) to w.

    (x, y, z): tip position [m]; (vx, vy, vz): tip velocity [m/s]; (ax, ay, az): bolt axis
    (tool z, head to tip); theta: bolt rotation about its axis, accumulated [rad]; omega: its
    rate [rad/s]. Updates the state vector S.
    """
    back = P[CLICK_RAMP] if P[PHASED] != 0.0 else 0.05
    if S[ENGAGED] != 0.0 and theta < S[THETA_ENGAGE] - back:
        S[ENGAGED] = 0.0  # turned back past the start of the thread: released
        S[THETA_PREV] = theta
    if S[ENGAGED] != 0.0:
        _threaded(P, S, x, y, z, vx, vy, vz, ax, ay, az, theta, omega, w)
    else:
        _floor_contact(P, S, x, y, z, vx, vy, vz, ax, ay, az, theta, omega, w)


@njit(cache=True)
def _floor_contact(P, S, x, y, z, vx, vy, vz, ax, ay, az, theta, omega, w):
    no_hole = P[NO_HOLE] != 0.0
    r_tip, r_c = P[R_TIP], P[R_C]
    h, nx, ny, nz = floor(P, x, y)
    e = math.hypot(x, y)
    # centre of pressure of the flat tip on the plate: moves from the tip's centre towards the
    # lowest point of its rim as the tilt grows (over FACE_TILT, tanh-smoothed; a jump to the
    # rim at zero tilt makes the wrist's rotational compliance chatter), faded in over the last
    # 0.3 mm before the countersink's rim
    cx = cy = cz = 0.0
    sin_tilt = math.hypot(ax, ay)
    if sin_tilt > 1e-9 and e > r_c - 3e-4:
        fade = min(1.0, (e - (r_c - 3e-4)) / 3e-4) if not no_hole else 1.0
        wx, wy, wz = az * ax, az * ay, -1.0 + az * az  # -e_z minus its component along axis
        wn = math.sqrt(wx * wx + wy * wy + wz * wz)  # = sin_tilt
        k = r_tip * fade * math.tanh(wn / P[FACE_TILT]) / wn
        cx, cy, cz = wx * k, wy * k, wz * k
    elif 1e-9 < e < r_c and not no_hole:
        cx, cy = r_tip * x / e, r_tip * y / e  # far edge on the cone
    w[:] = 0.0
    depth = h - (z + cz)
    if depth <= 0.0:
        S[REGIME] = _FREE
        return
    vn = vx * nx + vy * ny + vz * nz
    fn = P[PLATE_K] * depth * nz - P[PLATE_C] * vn
    if fn <= 0.0:
        return
    # friction against the tangential sliding velocity
    tx, ty, tz = vx - vn * nx, vy - vn * ny, vz - vn * nz
    vt = math.sqrt(tx * tx + ty * ty + tz * tz)
    fx, fy, fz = fn * nx, fn * ny, fn * nz
    if vt > 1e-12:
        k = -P[MU] * fn * math.tanh(vt / P[MU_SPEED]) / vt
        fx, fy, fz = fx + k * tx, fy + k * ty, fz + k * tz
    S[REGIME] = _PLATE if h == 0.0 else _COUNTERSINK
    w[0], w[1], w[2] = fx, fy, fz
    w[3], w[4], w[5] = cy * fz - cz * fy, cz * fx - cx * fz, cx * fy - cy * fx
    _maybe_engage(P, S, x, y, z, theta, fz)


@njit(cache=True)
def _maybe_engage(P, S, x, y, z, theta, load):
    """The thread catches once the seated bolt has turned forward by engage_turn_rad (so a
    wobble of the wrist while searching does not engage it); the flank then takes over the
    axial load the crest was carrying (seat placed so the force is continuous). The phase of
    the thread start is not modelled: it catches within those first degrees."""
    e = math.hypot(x, y)
    e_b = P[E_B]
    seated = P[NO_HOLE] == 0.0 and e <= e_b + P[BLEND] and z <= e_b - P[R_C] + 2e-4
    if not seated:
        S[THETA_SEATED] = np.nan
        S[THETA_PREV] = theta
        return
    if P[PHASED] != 0.0:
        _maybe_click(P, S, z, theta, load)
        return
    if math.isnan(S[THETA_SEATED]) or theta < S[THETA_SEATED]:
        S[THETA_SEATED] = theta
    if theta - S[THETA_SEATED] < P[ENGAGE_TURN]:
        return
    S[ENGAGED] = 1.0
    S[CROSS_THREADED] = P[CROSS]
    S[THETA_ENGAGE] = theta
    S[Z_ENGAGE] = z + load / P[AX_K]
    S[THREAD_DEPTH] = 0.0
    S[THETA_SEATED] = np.nan
    S[IN_GROOVE] = 1.0  # caught where it sits: both flanks at once


@njit(cache=True)
def _maybe_click(P, S, z, theta, load):
    """The phased thread start: the seated bolt rides the crest (no axial progress) until its
    start passes the thread's start, at THETA_START + 2 pi k, whichever way it turns; there it
    drops by CLICK into the groove and the thread holds it (turned back further it rides back
    up over CLICK_RAMP and lets go, see _threaded)."""
    if math.isnan(S[THETA_START]):  # the first seat fixes where the starts meet
        S[THETA_START] = theta + P[START_PHASE]
        S[THETA_PREV] = theta
    a = S[THETA_START]
    k_prev = math.floor((S[THETA_PREV] - a) / (2 * math.pi))
    k = math.floor((theta - a) / (2 * math.pi))
    S[THETA_PREV] = theta
    if k == k_prev:
        return
    S[ENGAGED] = 1.0
    S[CROSS_THREADED] = P[CROSS]
    S[THETA_ENGAGE] = a + 2 * math.pi * max(k, k_prev)  # where the starts met
    S[Z_ENGAGE] = z - P[CLICK] + load / P[AX_K]
    S[THREAD_DEPTH] = 0.0
    S[THETA_SEATED] = np.nan
    S[IN_GROOVE] = 0.0  # it has yet to fall the click depth onto the lower flank


@njit(cache=True)
def _threaded(P, S, x, y, z, vx, vy, vz, ax, ay, az, theta, omega, w):
    cross = S[CROSS_THREADED] != 0.0
    turned = theta - S[THETA_ENGAGE]
    lead = P[PITCH] * (P[CROSS_LEAD] if cross else 1.0)
    z_engage = S[Z_ENGAGE]
    z_helix = z_engage - lead * turned / (2 * math.pi)
    cross_turned = turned
    after = P[CROSS_AFTER]
    if cross and after > 0.0:  # runs true for `after`, then climbs out of the groove
        cross_turned = turned - after
        if cross_turned <= 0.0:
            cross = False
            z_helix = z_engage - P[PITCH] * turned / (2 * math.pi)
        else:
            z_helix = z_engage - P[PITCH] * (after + P[CROSS_LEAD] * cross_turned) / (2 * math.pi)
    if P[PHASED] != 0.0 and turned < 0.0:  # behind the start: back up the ramp to the crest
        z_helix = z_engage + P[CLICK] * min(1.0, -turned / P[CLICK_RAMP])
    d = z - z_helix
    play = P[AX_PLAY]
    k_ax = P[AX_K]
    # the flanks: the lower one carries the push; the upper one holds the bolt down once its
    # thread is in the groove. Just after the click the bolt is still CLICK above the lower
    # flank, with no thread above it (it came off the crest): it falls under the push, free,
    # and the upper flank acts only once it is down (at 1e6 N/m an upper flank acting at once
    # pulled it down with k * (CLICK - play) = 200 N in one step)
    if d <= play:
        S[IN_GROOVE] = 1.0
    if d < 0.0:
        fz = -k_ax * d - 20.0 * min(vz, 0.0)
    elif d > play and S[IN_GROOVE] != 0.0:
        fz = -k_ax * (d - play) - 20.0 * max(vz, 0.0)
    else:
        fz = 0.0
    depth = max(0.0, z_engage - z - play)
    S[THREAD_DEPTH] = depth
    if depth > P[DEPTH]:  # bottomed out in a blind hole
        fz += k_ax * (depth - P[DEPTH])
    # lateral: the flanks pull the bolt onto the hole axis beyond the radial play
    e = math.hypot(x, y)
    fx = fy = 0.0
    if e > P[RAD_PLAY]:
        k = -P[LAT_K] * (e - P[RAD_PLAY]) / e
        fx, fy = k * x - 20.0 * vx, k * y - 20.0 * vy
    f_lat = math.hypot(fx, fy)
    # tilt: the engaged flanks align the bolt axis with the hole axis (-z)
    k_t = P[TILT_K] * min(1.0, depth / P[PITCH])
    mx, my = -ay * k_t, ax * k_t  # k_t * (axis x -e_z)
    m_tilt = math.hypot(mx, my)
    resist = abs(fz) * P[THREAD_T_PER_N] + P[BINDING] * (P[R_M] * f_lat + m_tilt)
    if cross:
        resist += P[CROSS_TORQUE] * max(0.0, cross_turned)
    t_axis = -resist * math.tanh(omega / P[ROT_SPEED])
    if P[JAM] != 0.0 and turned > P[JAM_AFTER]:  # seized: a stiff rotational stop
        t_axis -= P[JAM_K] * (turned - P[JAM_AFTER]) + 0.05 * omega
    S[REGIME] = _CROSS_THREADED if cross else _THREADED
    w[0], w[1], w[2] = fx, fy, fz
    w[3], w[4], w[5] = mx + t_axis * ax, my + t_axis * ay, t_axis * az


# ---- Python view ------------------------------------------------------------------------------
@dataclass(frozen=True)
class HoleContactState:
    """A snapshot of the contact state vector."""

    engaged: bool
    cross_threaded: bool
    theta_engage: float  # bolt rotation angle when the thread caught [rad]
    z_engage: float  # tip height when the thread caught [m]
    regime: str
    depth: float  # thread engagement depth [m]
    theta_seated: float | None  # lowest bolt angle since it sat on the thread crest

    @classmethod
    def from_vector(cls, S: np.ndarray) -> HoleContactState:
        seated = float(S[THETA_SEATED])
        return cls(
            engaged=bool(S[ENGAGED]),
            cross_threaded=bool(S[CROSS_THREADED]),
            theta_engage=float(S[THETA_ENGAGE]),
            z_engage=float(S[Z_ENGAGE]),
            regime=REGIMES[int(S[REGIME])],
            depth=float(S[THREAD_DEPTH]),
            theta_seated=None if math.isnan(seated) else seated,
        )


class HoleContact:
    """The contact model with its own state, stepped from Python (the simulator's plant kernel
    calls `contact_step` directly on `params` and `vector`)."""

    def __init__(
        self,
        geometry: HoleGeometry,
        contact: ContactModel,
        faults: Faults,
        thread: ThreadStart | None = None,
        start_phase: float = 0.0,
    ):
        self.params = contact_params(geometry, contact, faults, thread, start_phase)
        self.vector = initial_state()
        self._w = np.zeros(6)

    @property
    def capture_radius(self) -> float:
        return float(self.params[R_C])

    @property
    def e_b(self) -> float:
        return float(self.params[E_B])

    @property
    def state(self) -> HoleContactState:
        return HoleContactState.from_vector(self.vector)

    def floor(self, x: float, y: float) -> tuple[float, float, float, float]:
        return floor(self.params, float(x), float(y))

    def step(self, p, v, axis, theta: float, omega: float) -> tuple[float, ...]:
        """Wrench on the bolt (fx, fy, fz, mx, my, mz) in the hole frame, about the tip."""
        x, y, z, vx, vy, vz, ax, ay, az = (float(c) for c in (*p, *v, *axis))
        contact_step(
            self.params,
            self.vector,
            x,
            y,
            z,
            vx,
            vy,
            vz,
            ax,
            ay,
            az,
            float(theta),
            float(omega),
            self._w,
        )
        return tuple(self._w.tolist())

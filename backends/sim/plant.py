"""One simulation step of the world around the arm, after its forward kinematics: the compiled
kernel the simulator backend calls once per period.

Given the tool (bolt tip) and sensor poses in the base frame it
1. expresses the tip in the hole frame (hMt = hMo * oMtool) and differentiates it: tip velocity
   and the bolt's rotation rate about its own axis (the z of the rotation vector of the
   period's relative rotation), accumulated into the bolt angle theta;
2. runs the contact model (hole.contact_step): the wrench on the bolt, hole frame, at the tip;
3. carries it to the sensor: hole frame -> tool frame -> sensor frame and origin (sMt);
4. samples the sensor (sensor.sense): weight + reaction + bias + drift + noise, quantised.

Pinocchio computes the kinematics outside; a numba kernel cannot call it, so the few rotation
products here and the rotation-vector formula in `rotation_z_rate` are written out (both tested
against Pinocchio in tests/test_sim_kernels.py).
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from .hole import contact_step
from .sensor import sense

# ---- plant state vector layout ----------------------------------------------------------------
THETA = 0  # bolt rotation about its axis, accumulated [rad]
FIRST = 1  # 1.0 until the first step has stored the previous pose
P_PREV = 2  # [3] previous tip position, hole frame [m]
WRENCH = 5  # [6] last wrench on the bolt, hole frame, about the tip [N, N*m]
SLIP = 11  # the bolt slips in the gripper: +1 / -1 the way the tool turns past it; 0: it holds
N_STATE = 12


def initial_state() -> np.ndarray:
    S = np.zeros(N_STATE)
    S[FIRST] = 1.0
    return S


@njit(cache=True)
def rotation_z_rate(R_prev, R, inv_dt):
    """z component of log3(R_prev^T R), divided by the period: the rotation rate about the
    frame's own z axis [rad/s]. Valid for relative rotations below pi (one period turns the
    wrist by milliradians)."""
    r00 = r11 = r22 = r10 = r01 = 0.0
    for k in range(3):
        r00 += R_prev[k, 0] * R[k, 0]
        r11 += R_prev[k, 1] * R[k, 1]
        r22 += R_prev[k, 2] * R[k, 2]
        r10 += R_prev[k, 1] * R[k, 0]
        r01 += R_prev[k, 0] * R[k, 1]
    c = min(1.0, max(-1.0, 0.5 * (r00 + r11 + r22 - 1.0)))
    phi = math.acos(c)
    k_phi = 0.5 + phi * phi / 12.0 if phi < 1e-4 else 0.5 * phi / math.sin(phi)
    return k_phi * (r10 - r01) * inv_dt


@njit(cache=True)
def _gripper_slip(S, w, ax, ay, az, hold_torque):
    """The gripper's friction limits the torque about the bolt axis (ax, ay, az) it passes on:
    above hold_torque the bolt slips (S[SLIP] the way the tool turns past it) and, while it
    slips, the gripper passes on hold_torque against the tool's turn."""
    tau = w[3] * ax + w[4] * ay + w[5] * az  # the environment's torque on the bolt, its axis
    if S[SLIP] != 0.0:
        target = -S[SLIP] * hold_torque
    elif abs(tau) > hold_torque:
        S[SLIP] = -1.0 if tau > 0.0 else 1.0
        target = -S[SLIP] * hold_torque
    else:
        return
    d = target - tau
    w[3] += d * ax
    w[4] += d * ay
    w[5] += d * az


@njit(cache=True)
def plant_step(
    hMo,
    sMt,
    dt,
    S,
    R_prev,
    P,
    Sc,
    K,
    Ks,
    R_tool,
    p_tool,
    R_sensor,
    t,
    noise,
    reading,
    held=True,
    hold_torque=math.inf,
):
    """Advance the world by one period at robot time t; return True if the sensor took a new
    sample (written to `reading`).

    hMo, sMt: (4, 4) homogeneous base-in-hole and tool-in-sensor transforms. S: plant state
    (layout above); R_prev: (3, 3) tool orientation of the previous step (updated). P, Sc: the
    contact model's parameters and state; K, Ks: the sensor's constants and state.
    R_tool, p_tool: the bolt's pose (oMtool while the gripper holds it); R_sensor: rotation of
    oMsensor. noise: (6,) this sample's noise. held: False while the gripper is open: the
    sensor no longer feels the contact (only the tool's weight). hold_torque: the most torque
    about the bolt axis the closed gripper carries [N*m]: above it the bolt slips (S[SLIP] is
    set, the caller stops turning the bolt with the tool) and the gripper passes on its
    holding torque, as long as S[SLIP] says it slips.
    """
    # 1. tip pose in the hole frame, R = hMo.R @ R_tool, p = hMo.R @ p_tool + hMo.p
    R = np.empty((3, 3))
    p = np.empty(3)
    for i in range(3):
        for j in range(3):
            R[i, j] = hMo[i, 0] * R_tool[0, j] + hMo[i, 1] * R_tool[1, j] + hMo[i, 2] * R_tool[2, j]
        p[i] = hMo[i, 0] * p_tool[0] + hMo[i, 1] * p_tool[1] + hMo[i, 2] * p_tool[2] + hMo[i, 3]
    if S[FIRST] != 0.0:
        S[FIRST] = 0.0
        S[P_PREV : P_PREV + 3] = p
        R_prev[:, :] = R_tool
    inv_dt = 1.0 / dt
    omega = rotation_z_rate(R_prev, R_tool, inv_dt)
    S[THETA] += omega * dt
    vx = (p[0] - S[P_PREV]) * inv_dt
    vy = (p[1] - S[P_PREV + 1]) * inv_dt
    vz = (p[2] - S[P_PREV + 2]) * inv_dt
    S[P_PREV : P_PREV + 3] = p
    R_prev[:, :] = R_tool
    # 2. contact, with the bolt axis = the tool's z in the hole frame
    w = S[WRENCH : WRENCH + 6]
    contact_step(P, Sc, p[0], p[1], p[2], vx, vy, vz, R[0, 2], R[1, 2], R[2, 2], S[THETA], omega, w)
    if held and hold_torque < math.inf:
        _gripper_slip(S, w, R[0, 2], R[1, 2], R[2, 2], hold_torque)
    # 3. env-on-bolt wrench at the tip: to the tool frame (R^T) and on to the sensor (sMt.act)
    reaction = np.zeros(6)
    if held and (
        w[0] != 0.0 or w[1] != 0.0 or w[2] != 0.0 or w[3] != 0.0 or w[4] != 0.0 or w[5] != 0.0
    ):
        ft = np.empty(3)
        mt = np.empty(3)
        for j in range(3):
            ft[j] = R[0, j] * w[0] + R[1, j] * w[1] + R[2, j] * w[2]
            mt[j] = R[0, j] * w[3] + R[1, j] * w[4] + R[2, j] * w[5]
        for i in range(3):
            reaction[i] = sMt[i, 0] * ft[0] + sMt[i, 1] * ft[1] + sMt[i, 2] * ft[2]
            reaction[3 + i] = sMt[i, 0] * mt[0] + sMt[i, 1] * mt[1] + sMt[i, 2] * mt[2]
        px, py, pz = sMt[0, 3], sMt[1, 3], sMt[2, 3]  # moment of the force about the sensor
        fx, fy, fz = reaction[0], reaction[1], reaction[2]
        reaction[3] += py * fz - pz * fy
        reaction[4] += pz * fx - px * fz
        reaction[5] += px * fy - py * fx
    # 4. the sensor
    return sense(K, Ks, t, R_sensor, reaction, noise, reading)

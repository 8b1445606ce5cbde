"""The phased thread start of the simulator's hole model (backends/sim/hole.py): the bolt rides
the crest without axial progress until its start meets the thread's, then drops (the click) and
the thread holds it, turning forward or backward."""

from __future__ import annotations

import math

import numpy as np
import pytest

from backends.sim.config import ContactModel, Faults, HoleGeometry, SimConfig, ThreadStart
from backends.sim.hole import HoleContact

DOWN = (0.0, 0.0, -1.0)
CLICK = ThreadStart().click_depth_m


def _contact(phase: float) -> HoleContact:
    return HoleContact(HoleGeometry(), ContactModel(), Faults(), ThreadStart(), phase)


def _turn_to(h: HoleContact, z: float, theta0: float, theta1: float, steps: int = 200):
    """Turn the seated bolt, held at height z, from theta0 to theta1; the wrenches."""
    out = []
    for th in np.linspace(theta0, theta1, steps):
        out.append(
            h.step((0.0, 0.0, z), (0, 0, 0), DOWN, float(th), 0.3 * np.sign(theta1 - theta0))
        )
    return out


def test_forward_turning_on_the_crest_makes_no_progress_until_the_starts_meet():
    h = _contact(2.0)
    z = h.e_b - h.capture_radius - 2.5e-4  # pressed onto the crest, 5 N at 2e4 N/m
    w = _turn_to(h, z, 0.0, 1.95)
    assert not h.state.engaged
    fz = [f[2] for f in w]
    assert max(fz) - min(fz) < 1e-9  # the crest carries the bolt the same at every angle
    _turn_to(h, z, 1.95, 2.05, steps=10)
    assert h.state.engaged
    assert h.state.theta_engage == pytest.approx(2.0)
    # the click: the floor under the bolt dropped by click_depth
    assert h.state.z_engage == pytest.approx(
        z - CLICK + fz[-1] / ContactModel().thread_axial_stiffness_N_m
    )


def test_after_the_click_the_thread_advances_one_pitch_per_turn():
    h = _contact(1.0)
    z = h.e_b - h.capture_radius - 2.5e-4
    _turn_to(h, z, 0.0, 1.01)
    z_e = h.state.z_engage
    theta = 1.0 + 2 * math.pi
    w = h.step((0.0, 0.0, z_e - 1.75e-3 + 5e-5), (0, 0, 0), DOWN, theta, 0.0)
    assert w[2] == pytest.approx(0.0, abs=1e-9)  # one pitch deeper, inside the flank play
    w = h.step((0.0, 0.0, z_e), (0, 0, 0), DOWN, theta, 0.0)
    assert w[2] < 0  # held at the old height: pulled in


def test_turning_backwards_finds_the_start_within_a_turn_and_clicks():
    phase = 2.0  # forward 2 rad, so backwards 2 pi - 2 rad
    h = _contact(phase)
    z = h.e_b - h.capture_radius - 2.5e-4
    _turn_to(h, z, 0.0, -(2 * math.pi - phase) + 0.02)
    assert not h.state.engaged
    _turn_to(h, z, -(2 * math.pi - phase) + 0.02, -(2 * math.pi - phase) - 0.02, steps=10)
    assert h.state.engaged  # the click
    assert h.state.theta_engage == pytest.approx(phase - 2 * math.pi)
    k = ContactModel().thread_axial_stiffness_N_m
    load = ContactModel().plate_stiffness_N_m * 2.5e-4  # the crest carried it
    assert h.state.z_engage == pytest.approx(z - CLICK + load / k)  # dropped by the click
    # forward again: it is in the thread at once
    theta_e = h.state.theta_engage
    w = _turn_to(h, h.state.z_engage, theta_e - 0.02, theta_e + 0.5, steps=50)
    assert h.state.engaged and w[-1][2] < 0.0  # the helix went on down: the flank pulls it in


def test_turned_back_past_the_click_it_rides_up_and_lets_go():
    h = _contact(1.0)
    z = h.e_b - h.capture_radius - 2.5e-4
    _turn_to(h, z, 0.0, 1.01)
    assert h.state.engaged
    ramp = ThreadStart().click_ramp_rad
    _turn_to(h, z, 1.01, 1.0 - ramp - 0.01, steps=50)
    assert not h.state.engaged
    assert h.state.regime == "countersink"  # back on the crest


def test_phase_zero_keeps_the_catch_at_once_model():
    h = _contact(0.0)
    z = h.e_b - h.capture_radius - 2.5e-4
    _turn_to(h, z, 0.0, 0.06, steps=5)
    assert h.state.engaged  # after engage_turn_rad, no click
    assert h.state.z_engage > z


def test_random_phase_is_uniform_per_seed_and_leaves_the_other_draws():
    from backends.sim.backend import thread_start_phase

    phases = [thread_start_phase(SimConfig(seed=s, thread=ThreadStart(start_phase="random")))
              for s in range(200)]  # fmt: skip
    assert all(0.0 <= p < 2 * math.pi for p in phases)
    assert 2.0 < float(np.mean(phases)) < 4.3
    assert thread_start_phase(SimConfig(seed=3)) == 0.0
    with pytest.raises(ValueError, match="start_phase"):
        ThreadStart(start_phase=7.0)


def test_at_1e6_the_click_lets_the_bolt_fall_onto_the_flank_without_a_force_step():
    """A steel thread (1e6 N/m): where the starts meet, the crest's support goes and the bolt
    falls the click depth under its push; the lower flank then takes the load back through
    the stiffness, and the upper flank holds it only once it is down. (The upper flank acting
    at once pulled it down with k * (click - play) = 196 N in one step.)"""
    k = 1e6
    contact = ContactModel(plate_stiffness_N_m=k, thread_axial_stiffness_N_m=k)
    h = HoleContact(HoleGeometry(), contact, Faults(), ThreadStart(), 1.0)
    load = 3.0  # the backspin's light push
    z = h.e_b - h.capture_radius - load / k
    on_crest = _turn_to(h, z, 0.0, -(2 * math.pi - 1.0) + 0.01)  # turning back, on the crest
    assert not h.state.engaged
    assert on_crest[-1][2] == pytest.approx(load, rel=1e-6)
    clicked = _turn_to(h, z, -(2 * math.pi - 1.0) + 0.01, -(2 * math.pi - 1.0) - 0.01, steps=5)
    assert h.state.engaged
    assert all(-1e-9 <= w[2] <= load + 1e-9 for w in clicked)  # no pull, no push above the load
    theta = -(2 * math.pi - 1.0) - 0.01  # held there while the bolt falls the click depth
    dz = np.linspace(0.0, CLICK + 2e-6, 301)
    fz = np.array([h.step((0.0, 0.0, z - d), (0, 0, -1e-3), DOWN, theta, 0.0)[2] for d in dz])
    # the flank is the click depth below the loaded crest: no force until the bolt gets there,
    # then the stiffness's k * penetration (+ the flank's damping at 1 mm/s), from zero
    # (turned 0.01 rad back past the start, the flank is that far up its ramp to the crest)
    ramp = CLICK * (h.state.theta_engage - theta) / ThreadStart().click_ramp_rad
    penetration = dz - (CLICK - ramp - load / k)
    expected = np.where(penetration > 0.0, k * penetration + 20.0 * 1e-3, 0.0)
    assert np.allclose(fz, expected, atol=1e-6)
    assert max(abs(fz[penetration < 0.0])) < 1e-9  # falling free, the thread start behind it
    # down in the groove: lifted above the flank play, the upper flank holds it
    w = h.step(
        (0.0, 0.0, z - CLICK + ramp + 1.5 * ContactModel().thread_axial_play_m),
        (0, 0, 0),
        DOWN,
        theta,
        0.0,
    )
    assert w[2] < 0.0

"""The assembly state machine alone: transitions driven by scripted poses and wrenches."""

from __future__ import annotations

import numpy as np
import pinocchio as pin
import pytest

from controller.assembly import (
    FORCE,
    PHASES,
    POSITION,
    THREADED,
    AssemblyStateMachine,
    Phase,
    Result,
)
from controller.config import ControllerConfig, PhaseTimeouts
from controller.errors import SpiralPitchError
from controller.task import hole_frame
from pipebolt.settings import with_updates

DT = 0.001
TWO_PI = 2 * np.pi


def make(cfg: ControllerConfig | None = None) -> AssemblyStateMachine:
    cfg = cfg or ControllerConfig()
    oMhole = hole_frame(cfg.task.hole_position_base, cfg.task.hole_normal_base)
    return AssemblyStateMachine(cfg, oMhole, (-3.5, 3.5))


class Driver:
    """Perfect tracking: the tool is wherever the state machine's reference says, plus `drop`
    along the task z; the wrench is whatever the test says."""

    def __init__(self, sm: AssemblyStateMachine):
        self.sm, self.t = sm, 0.0
        self.pose = pin.SE3(pin.rpy.rpyToMatrix(0, np.pi / 2, 0), np.array([0.55, 0.0, 0.4]))
        self.wrench = np.zeros(6)
        self.q = np.zeros(6)
        self.drop = 0.0
        self.spin = 0.0  # the measured tool turned about its z [rad]
        sm.start(self.t, self.pose)

    def run(self, seconds: float, until=None) -> None:
        for _ in range(round(seconds / DT)):
            self.t += DT
            out = self.sm.update(self.t, self.measured(), self.pose, self.wrench, self.q)
            self.pose = out.oMref.copy()
            if until is not None and until():
                return

    def measured(self) -> pin.SE3:
        m = self.pose.copy()
        if self.sm.oMtask is not None:
            m.translation = m.translation + self.sm.oMtask.rotation[:, 2] * self.drop
        if self.spin:
            m.rotation = m.rotation @ pin.exp3(np.array([0.0, 0.0, self.spin]))
        return m

    def to_search(self) -> None:
        self.run(20, until=lambda: self.sm.phase == Phase.CONTACT)
        self.wrench[2] = 5.0
        self.run(1.0, until=lambda: self.sm.phase == Phase.SEARCH)
        assert self.sm.phase == Phase.SEARCH

    def to_screw_in(self) -> None:
        """Search, a held drop (the hole), then seated: screw_in begins."""
        self.to_search()
        self.drop = 1e-3
        self.run(5.0, until=lambda: self.sm.phase == Phase.SCREW_IN)
        assert self.sm.phase == Phase.SCREW_IN


def test_approach_ends_at_the_standoff_facing_the_hole():
    sm = make()
    d = Driver(sm)
    d.run(20, until=lambda: sm.phase == Phase.CONTACT)
    n = sm.oMhole.rotation[:, 2]
    np.testing.assert_allclose(d.pose.rotation[:, 2], -n, atol=1e-9)  # tool z into the plate
    gap = (d.pose.translation - sm.oMhole.translation) @ n
    assert gap == pytest.approx(sm.cfg.task.standoff_m, abs=1e-9)
    assert sm.out.modes[2] == FORCE and sm.out.wrench_desired[2] == 5.0


def test_contact_needs_the_force_held():
    sm = make()
    d = Driver(sm)
    d.run(20, until=lambda: sm.phase == Phase.CONTACT)
    d.wrench[2] = 5.0
    d.run(0.1)
    d.wrench[2] = 0.0  # a bounce: not contact yet
    d.run(0.2)
    assert sm.phase == Phase.CONTACT
    d.wrench[2] = 5.0
    d.run(0.25)
    assert sm.phase == Phase.SEARCH


def test_a_short_drop_pauses_the_spiral_and_does_not_count_as_the_hole():
    sm = make()
    d = Driver(sm)
    d.to_search()
    d.run(1.0)
    r_before = sm.metrics["spiral_radius_m"]
    d.drop = 1e-3  # the bolt dips for less than the hold time
    d.run(0.1)
    assert sm.metrics["spiral_radius_m"] == pytest.approx(r_before, abs=1e-6)  # paused
    d.drop = 0.0
    d.run(0.5)
    assert sm.phase == Phase.SEARCH and sm.metrics["spiral_radius_m"] > r_before
    d.drop = 1e-3  # now it stays down: hole found
    d.run(0.3)
    assert sm.phase == Phase.HOLE_FOUND
    assert sm.out.modes[:2] == (FORCE, FORCE)  # X/Y freed so the chamfer centres the bolt


def test_spiral_reaching_its_end_is_hole_not_found_then_retract():
    sm = make()
    d = Driver(sm)
    d.to_search()
    d.run(200, until=lambda: sm.phase != Phase.SEARCH)
    assert sm.result == Result.HOLE_NOT_FOUND and sm.phase == Phase.RETRACT
    d.run(5, until=lambda: sm.finished)
    assert sm.finished and not sm.success
    assert sm.out.modes == (POSITION,) * 6


def test_abort_while_threaded_backs_out_first():
    sm = make()
    d = Driver(sm)
    d.to_screw_in()
    sm.thread.turned = 1.0
    sm.abort(d.t, Result.FORCE_LIMIT, "test", d.pose)
    assert sm.phase == Phase.SCREW_OUT and sm.result == Result.FORCE_LIMIT
    sm.abort(d.t, Result.JAM, "second", d.pose)  # the first cause is kept
    assert sm.phase == Phase.RETRACT and sm.result == Result.FORCE_LIMIT
    sm.abort(d.t, Result.JAM, "third", d.pose)
    assert sm.phase == Phase.DONE


def test_stop_ends_at_once_with_stopped():
    sm = make()
    d = Driver(sm)
    d.to_search()
    sm.stop(d.t, d.pose)
    assert sm.phase == Phase.DONE and sm.result == Result.STOPPED and sm.finished
    assert sm.phases()[-1]["name"] == "done"


def test_phase_timeout_aborts_with_timeout():
    cfg = with_updates(ControllerConfig(), {"timeouts": {"contact_s": 0.5}})
    sm = make(cfg)
    d = Driver(sm)
    d.run(20, until=lambda: sm.phase == Phase.CONTACT)
    d.run(0.6)
    assert sm.result == Result.TIMEOUT and "contact" in sm.reason
    assert sm.phase == Phase.RETRACT


def test_spiral_pitch_wider_than_the_capture_radius_is_rejected():
    cfg = with_updates(ControllerConfig(), {"search": {"pitch_m": 0.004}})
    with pytest.raises(SpiralPitchError, match="pitch"):
        make(cfg)


def _touch_down(sm: AssemblyStateMachine, d: Driver, k: float, speed: float = 0.005) -> None:
    """Move the tool along its z into a plate 1 mm ahead at `speed` while the force (filtered and
    unfiltered alike) follows F = k * penetration, up to 6 N; the tool then stays there."""
    d.run(20, until=lambda: sm.phase == Phase.CONTACT)
    z = d.pose.rotation[:, 2].copy()
    start = d.pose.copy()
    travel = 0.0
    while sm.phase == Phase.CONTACT and d.t < 30:
        d.t += DT
        travel = min(travel + speed * DT, 1e-3 + 6.0 / k)
        d.pose = start.copy()
        d.pose.translation = start.translation + z * travel
        d.wrench[2] = k * max(0.0, travel - 1e-3)
        sm.update(d.t, d.pose, d.pose, d.wrench, d.q, wrench_raw=d.wrench)


def test_contact_is_sought_at_the_capped_speed():
    sm = make()
    d = Driver(sm)
    d.run(20, until=lambda: sm.phase == Phase.CONTACT)
    c, g = sm.cfg.contact, sm.cfg.gains
    # free-space speed = 5 N / (scale * B_z) = seek_speed_mps
    scale = g.desired_wrench[2] / (c.seek_speed_mps * g.damping[2])
    assert scale > 1.0
    assert sm.out.inertia_scale == (1.0, 1.0, pytest.approx(scale), 1.0, 1.0, 1.0)


def test_contact_slows_to_the_touch_speed_near_the_nominal_plate():
    sm = make()
    d = Driver(sm)
    d.run(20, until=lambda: sm.phase == Phase.CONTACT)
    c, g = sm.cfg.contact, sm.cfg.gains
    fast = g.desired_wrench[2] / (c.seek_speed_mps * g.damping[2])
    slow = g.desired_wrench[2] / (c.touch_speed_mps * g.damping[2])
    n = sm.oMhole.rotation[:, 2]
    plate = sm.oMhole.translation
    # free space, 2 mm above the nominal plate: still the seek speed
    d.pose.translation = plate + n * (c.slow_zone_m + 2e-3)
    d.run(0.01)
    assert sm.out.inertia_scale[2] == pytest.approx(max(fast, 1.0))
    # inside the slow zone: the touch-down speed, until the stiffness estimate sets the gains;
    # x and y scaled alike (a touch-down on the countersink's cone pulls in no faster)
    d.pose.translation = plate + n * (0.5 * c.slow_zone_m)
    d.run(0.002)
    s = pytest.approx(slow)
    assert sm.out.inertia_scale == (s, s, s, 1.0, 1.0, 1.0)
    assert slow > fast  # slower: more damping


@pytest.mark.parametrize("k", [1.0e5, 4.0e5])
def test_stiff_touch_down_scales_z_mass_and_damping_and_slows_the_spiral(k):
    sm = make()
    d = Driver(sm)
    _touch_down(sm, d, k)
    assert sm.phase == Phase.SEARCH
    assert sm.metrics["contact_stiffness_N_m"] == pytest.approx(k, rel=1e-6)
    scale = k / sm.cfg.contact.design_stiffness_N_m
    assert sm.z_scale == pytest.approx(scale)
    # x, y scaled too (search.lateral_scale_exponent 1): the countersink's pull-in no faster
    # than the slowed z follows the floor down
    s = pytest.approx(scale)
    assert sm.out.inertia_scale == (s, s, s, 1.0, 1.0, 1.0)
    d.run(2.0)  # the spiral runs at 1 / sqrt(scale) of its speed
    want = sm.spiral.radius(2.0 * scale**-0.5)
    assert sm.metrics["spiral_radius_m"] == pytest.approx(want, rel=0.02)


def test_soft_touch_down_keeps_the_base_gains():
    sm = make()
    d = Driver(sm)
    _touch_down(sm, d, 1.0e4)
    assert sm.metrics["contact_stiffness_N_m"] == pytest.approx(1.0e4, rel=1e-6)
    assert sm.z_scale == 1.0 and sm.out.inertia_scale == (1.0,) * 6


# ---- the phase table -----------------------------------------------------------------------
SEAT = 1e-3  # the scripted drop into the hole [m]


def scripted(d: Driver, until, seconds: float = 30.0) -> None:
    """A nominal assembly, scripted per phase: the plate pushes back 5 N from the start, the
    hole is under the contact point, the bolt turns at one turn per second and the thread
    advances it by its pitch per turn; it turns back in screw_out and comes up past the seat."""
    sm = d.sm
    pitch = sm.cfg.screw.thread_pitch_m
    d.wrench[2] = 5.0
    for _ in range(round(seconds / DT)):
        if sm.phase in (Phase.SEARCH, Phase.HOLE_FOUND):
            d.drop = SEAT
        elif sm.phase in (Phase.SCREW_IN, Phase.SCREW_OUT):
            d.spin += (TWO_PI if sm.phase == Phase.SCREW_IN else -TWO_PI) * DT
            d.drop = SEAT + pitch * d.spin / TWO_PI
        d.run(DT)
        if until():
            return


def test_every_phase_has_a_table_entry():
    assert set(PHASES) == set(Phase)
    for phase, spec in PHASES.items():
        assert callable(spec.enter) and callable(spec.update), phase


def test_each_phase_takes_its_own_timeout_from_the_config():
    names = list(PhaseTimeouts.model_fields)
    timeouts = PhaseTimeouts(**{name: 1.0 + i for i, name in enumerate(names)})
    used = {}
    for phase, spec in PHASES.items():
        if phase in (Phase.IDLE, Phase.DONE):
            assert spec.timeout is None
            continue
        value = spec.timeout(timeouts)
        used[phase] = names[round(value - 1.0)]
    assert used == {phase: f"{phase.value}_s" for phase in used}
    assert sorted(used.values()) == sorted(names)  # every configured timeout is used


def test_a_scripted_assembly_goes_through_every_phase_in_order():
    sm = make()
    d = Driver(sm)
    scripted(d, until=lambda: sm.finished)
    assert sm.result == Result.OK, sm.reason
    fasten_only = (Phase.IDLE, Phase.BACKSPIN, Phase.REGRIP, Phase.RELEASE, Phase.BACK_OUT)
    assert [p["name"] for p in sm.phases()] == [p.value for p in Phase if p not in fasten_only]
    assert sm.end_reason == "target_turns"
    assert sm.metrics["turns"] == pytest.approx(1.0, abs=0.01)
    assert sm.metrics["advance_ratio"] == pytest.approx(1.0, abs=0.01)
    assert sm.located_hole_task == pytest.approx((0.0, 0.0), abs=1e-9)


def test_no_phase_adds_an_attribute_to_the_machine():
    sm = make()
    before = set(vars(sm))
    assert len(before) <= 17  # 15, the pause clock and the fasten progress
    assert sm.end_reason == "" and sm.turned == 0.0  # readable before any run
    d = Driver(sm)
    scripted(d, until=lambda: sm.finished)
    d.run(0.1)
    assert set(vars(sm)) == before


# (phase, its timeout [s] shorter than the script stays in it, where the abort leads)
TIMEOUTS = [
    (Phase.APPROACH, 0.1, Phase.RETRACT),
    (Phase.CONTACT, 0.1, Phase.RETRACT),
    (Phase.SEARCH, 0.05, Phase.RETRACT),
    (Phase.HOLE_FOUND, 0.05, Phase.RETRACT),
    (Phase.SCREW_IN, 0.2, Phase.SCREW_OUT),  # threaded: back out first
    (Phase.END_OF_SCREWING, 0.2, Phase.SCREW_OUT),
    (Phase.SCREW_OUT, 0.2, Phase.RETRACT),
    (Phase.RETRACT, 0.2, Phase.DONE),
]


@pytest.mark.parametrize(("phase", "limit", "then"), TIMEOUTS, ids=[p for p, _, _ in TIMEOUTS])
def test_a_phase_that_overruns_its_configured_timeout_aborts(phase, limit, then):
    sm = make(with_updates(ControllerConfig(), {"timeouts": {f"{phase.value}_s": limit}}))
    d = Driver(sm)
    scripted(d, until=lambda: sm.phase == phase)
    t0 = d.t
    scripted(d, until=lambda: sm.phase != phase)
    assert sm.result == Result.TIMEOUT
    assert sm.reason == f"{phase.value} took longer than {limit:g} s"
    assert d.t - t0 == pytest.approx(limit, abs=1.5 * DT)
    assert sm.phase == then


def _script_into(phase: Phase) -> tuple[AssemblyStateMachine, Driver]:
    """A machine scripted into `phase` (a threaded phase: once the bolt has turned)."""
    sm = make()
    d = Driver(sm)
    scripted(d, until=lambda: sm.phase == phase and (phase not in THREADED or sm.turned > 0.1))
    assert sm.phase == phase
    return sm, d


# where an abort leads from each phase: out of the thread first, a retract stops where it is
ABORTS = {
    Phase.APPROACH: Phase.RETRACT,
    Phase.CONTACT: Phase.RETRACT,
    Phase.SEARCH: Phase.RETRACT,
    Phase.HOLE_FOUND: Phase.RETRACT,
    Phase.SCREW_IN: Phase.SCREW_OUT,
    Phase.END_OF_SCREWING: Phase.SCREW_OUT,
    Phase.SCREW_OUT: Phase.RETRACT,
    Phase.RETRACT: Phase.DONE,
}


@pytest.mark.parametrize("phase", list(ABORTS))
def test_abort_leads_safely_out_of_every_phase(phase):
    sm, d = _script_into(phase)
    sm.abort(d.t, Result.FORCE_LIMIT, "first", d.pose)
    assert sm.phase == ABORTS[phase]
    assert sm.result == Result.FORCE_LIMIT and sm.reason == "first"


@pytest.mark.parametrize("phase", list(ABORTS))
def test_hold_ends_every_phase_at_once(phase):
    sm, d = _script_into(phase)
    sm.hold(d.t, Result.SENSOR_FAULT, "stale", d.pose)
    assert sm.phase == Phase.DONE and sm.result == Result.SENSOR_FAULT and sm.reason == "stale"
    assert sm.phases()[-1]["t_end"] == d.t

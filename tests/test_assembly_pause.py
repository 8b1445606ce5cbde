"""Pause and resume of the assembly state machine (the operator link was lost): the references
freeze, the phase clocks stand still, and the run goes on exactly as if it had never paused."""

from __future__ import annotations

import numpy as np
import pytest
from test_assembly import DT, Driver, make

from controller.assembly import FORCE, PHASES, SPRING, Phase, Result
from controller.config import PhaseTimeouts
from pipebolt.settings import with_updates

PAUSE_S = 1.0


def twins(to) -> tuple[Driver, Driver]:
    """Two identical machines driven to the same point: one will pause, one will not."""
    a, b = Driver(make()), Driver(make())
    to(a), to(b)
    return a, b


def paused_for(d: Driver, seconds: float) -> list[np.ndarray]:
    """Pause d, run it `seconds`, return the references it held."""
    assert d.sm.pause(d.t, d.wrench)
    held = []
    for _ in range(round(seconds / DT)):
        d.t += DT
        out = d.sm.update(d.t, d.measured(), d.pose, d.wrench, d.q)
        d.pose = out.oMref.copy()
        held.append(out.oMref.translation.copy())
    return held


def test_the_spiral_freezes_during_a_pause_and_goes_on_where_it_stopped():
    a, b = twins(Driver.to_search)
    a.run(0.3), b.run(0.3)
    frozen = a.pose.translation.copy()
    held = paused_for(a, PAUSE_S)
    assert np.ptp(np.array(held), axis=0) == pytest.approx(np.zeros(3), abs=1e-15)
    assert held[0] == pytest.approx(frozen, abs=1e-15)
    assert a.sm.phase == Phase.SEARCH and a.sm.paused
    assert a.sm.resume(a.t) and not a.sm.paused
    for _ in range(500):  # the twin never paused: the same spiral, PAUSE_S later
        a.run(DT), b.run(DT)
        assert a.pose.translation == pytest.approx(b.pose.translation, abs=1e-9)
    assert np.linalg.norm(a.pose.translation - frozen) > 1e-4  # it did move on
    assert a.sm.pauses == [
        {"phase": "search", "t_start": pytest.approx(b.t - 0.5), "t_end": pytest.approx(a.t - 0.5)}
    ]


def test_a_paused_phase_holds_compliant_and_keeps_its_contact_force():
    d = Driver(make())
    d.to_search()
    before = d.sm.out
    d.wrench[:] = [0.4, -0.2, 5.1, 0.0, 0.0, 0.02]
    assert d.sm.pause(d.t, d.wrench)
    out = d.sm.out
    assert FORCE not in out.modes  # a force axis would keep moving: a spring where it is
    assert out.modes[2] == SPRING and before.modes[2] == FORCE
    assert out.wrench_desired[2] == pytest.approx(5.1)  # the measured push, no more, no less
    assert out.inertia_scale == before.inertia_scale
    assert d.sm.resume(d.t) and d.sm.out is before


def test_screwing_pauses_without_turning_further_and_resumes_the_same_torque():
    a, b = twins(Driver.to_screw_in)
    a.spin = b.spin = 0.0
    a.run(0.05), b.run(0.05)
    torque = a.sm.out.wrench_desired[5]
    assert torque > 0
    a.wrench[5] = torque  # the thread's friction at the pause
    turned = a.sm.turned
    paused_for(a, PAUSE_S)
    assert a.sm.out.wrench_desired[5] == 0.0  # no torque about z: the bolt is not turned
    assert FORCE not in a.sm.out.modes
    assert a.sm.turned == turned and a.sm.phase == Phase.SCREW_IN
    a.wrench[5] = 0.0
    a.sm.resume(a.t)
    a.run(DT), b.run(DT)
    assert a.sm.out.wrench_desired[5] == torque
    assert a.sm.out.modes == b.sm.out.modes


@pytest.mark.parametrize("phase", [Phase.SEARCH, Phase.SCREW_IN])
def test_the_phase_timeout_does_not_run_during_a_pause(phase):
    limit = {Phase.SEARCH: "search_s", Phase.SCREW_IN: "screw_in_s"}[phase]
    cfg = with_updates(make().cfg, {"timeouts": {limit: 0.3}})
    assert isinstance(cfg.timeouts, PhaseTimeouts)
    d = Driver(make(cfg))
    d.to_search() if phase == Phase.SEARCH else d.to_screw_in()
    d.run(0.1)
    paused_for(d, PAUSE_S)  # far beyond the 0.3 s limit
    assert d.sm.phase == phase and d.sm.result == Result.NONE
    d.sm.resume(d.t)
    d.run(0.15)
    assert d.sm.phase == phase  # 0.25 s of phase clock
    d.run(0.1)
    assert d.sm.result == Result.TIMEOUT  # 0.35 s: now it expires


def test_stop_wins_over_a_pause():
    d = Driver(make())
    d.to_search()
    paused_for(d, 0.1)
    d.sm.stop(d.t, d.pose)
    assert d.sm.phase == Phase.DONE and d.sm.result == Result.STOPPED
    assert not d.sm.paused and d.sm.pauses[-1]["t_end"] == pytest.approx(d.t)


def test_an_abort_during_a_pause_ends_it_and_retracts():
    d = Driver(make())
    d.to_search()
    paused_for(d, 0.1)
    d.sm.abort(d.t, Result.LINK_LOST, "operator link lost", d.pose)
    assert d.sm.phase == Phase.RETRACT and not d.sm.paused
    d.run(5.0, until=lambda: d.sm.finished)
    assert d.sm.finished and d.sm.result == Result.LINK_LOST


def test_nothing_to_pause_before_a_run_or_after_it():
    sm = make()
    assert not sm.pause(0.0, np.zeros(6)) and not sm.resume(0.0)
    assert PHASES[Phase.IDLE].pause is None and PHASES[Phase.DONE].pause is None
    assert all(PHASES[p].pause is not None for p in Phase if p not in (Phase.IDLE, Phase.DONE))
    d = Driver(sm)
    d.to_search()
    assert sm.pause(d.t, d.wrench)
    assert not sm.pause(d.t, d.wrench)  # once
    sm.stop(d.t, d.pose)
    assert not sm.pause(d.t, d.wrench)  # done

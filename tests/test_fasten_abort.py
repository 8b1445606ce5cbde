"""The abort rule with a gripper (controller/assembly/failure.py), row by row: the pure table
on its own, and the state machine carrying it out in fasten mode, scripted (a perfect arm, a
thread that advances the bolt by its pitch per turn, a gripper that takes its travel time): the
phase each failure leads to, the gripper's state when the arm retracts, the result code."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from controller.assembly import AssemblyStateMachine, Phase, Result
from controller.assembly.back_out import way_in
from controller.assembly.failure import COLUMNS, ROWS, Action, Kind, Where, action, kind, where
from controller.config import ControllerConfig
from controller.task import hole_frame
from pipebolt.settings import with_updates

DT = 0.001
TWO_PI = 2 * np.pi
SEAT = 1e-3  # the scripted drop into the hole [m]
CLICK = 3e-4  # the scripted click [m]
PITCH = 1.75e-3
BACKSPIN = 2.0  # the scripted thread start: this far back from the seat [rad]
GRIP_S = 0.05  # the scripted gripper's travel [s]
DOCS = Path(__file__).resolve().parents[1] / "docs" / "fastening.md"

# a representative result of every kind of failure, and the phase it is read in
RESULTS = {
    Kind.CAP: Result.FORCE_LIMIT,
    Kind.NO_CATCH: Result.NO_THREAD_START,
    Kind.THREAD: Result.CROSS_THREAD,
    Kind.SLIP: Result.GRIPPER_SLIP,
    Kind.TASK: Result.WORKSPACE_LIMIT,
    Kind.LINK: Result.LINK_LOST,
    Kind.GRIPPER: Result.TIMEOUT,  # in regrip or release
    Kind.HOLD: Result.SENSOR_FAULT,
    Kind.STOP: Result.STOPPED,
}

# where the thread may hold the bolt: a retract from here would pull on it
IN_THE_THREAD = (Where.ENGAGED, Where.REGRIP, Where.BACK_OUT)


# ---- the table on its own ----------------------------------------------------------------------
def test_every_situation_has_a_row_and_every_kind_a_column():
    assert set(ROWS) == set(Where)
    assert set(COLUMNS) | {Kind.HOLD, Kind.STOP} == set(Kind)
    assert all(len(row) == len(COLUMNS) for row in ROWS.values())


@pytest.mark.parametrize("at", list(Where))
def test_the_stop_and_the_hold_faults_end_where_they_are(at):
    assert action(at, Kind.STOP) == Action.HOLD
    assert action(at, Kind.HOLD) == Action.HOLD


@pytest.mark.parametrize("at", IN_THE_THREAD)
def test_a_bolt_in_the_thread_is_never_pulled_out_gripped(at):
    for what in COLUMNS:
        for on_failure in ("back_out", "release"):
            assert action(at, what, on_failure) in (Action.RELEASE, Action.BACK_OUT), what


def test_on_the_crest_only_a_missing_click_takes_the_bolt_away():
    acts = {what: action(Where.ON_CREST, what) for what in COLUMNS}
    assert acts.pop(Kind.NO_CATCH) == Action.RETRACT
    assert set(acts.values()) == {Action.RELEASE}  # it may have caught: let go of it


def test_back_out_is_for_a_thread_that_failed_and_release_for_the_rest():
    backs = {what for what in COLUMNS if action(Where.ENGAGED, what) == Action.BACK_OUT}
    assert backs == {Kind.THREAD, Kind.TASK}
    assert all(action(Where.ENGAGED, w, "release") == Action.RELEASE for w in COLUMNS)


def test_a_failure_while_releasing_finishes_the_release_unless_the_gripper_is_stuck():
    for what in COLUMNS:
        expected = Action.HOLD if what == Kind.GRIPPER else Action.KEEP
        assert action(Where.RELEASE, what) == expected, what


def test_a_retract_with_the_bolt_that_meets_a_force_cap_lets_go_of_it():
    assert action(Where.RETRACT_GRIPPED, Kind.CAP) == Action.RELEASE
    assert action(Where.RETRACT_EMPTY, Kind.CAP) == Action.HOLD
    for at in (Where.RETRACT_GRIPPED, Where.RETRACT_EMPTY):  # the retract is what it asks for
        assert action(at, Kind.LINK) == Action.KEEP


def test_one_turn_rows_are_the_papers_back_out_within_the_wrist():
    assert set(ROWS[Where.FREE]) == {Action.RETRACT}
    assert set(ROWS[Where.THREADED]) == {Action.SCREW_OUT}
    assert set(ROWS[Where.SCREW_OUT]) == {Action.RETRACT}
    assert set(ROWS[Where.RETRACT]) == {Action.HOLD}


def test_a_timeout_is_read_by_its_phase():
    assert kind(Result.TIMEOUT, Phase.BACKSPIN) == Kind.NO_CATCH
    assert kind(Result.TIMEOUT, Phase.REGRIP) == Kind.GRIPPER
    assert kind(Result.TIMEOUT, Phase.RELEASE) == Kind.GRIPPER
    assert kind(Result.TIMEOUT, Phase.SCREW_IN) == Kind.TASK
    assert {kind(r, Phase.SCREW_IN) for r in Result if r != Result.TIMEOUT} >= set(Kind) - {
        Kind.NO_CATCH,
        Kind.GRIPPER,
    }


def test_where_reads_the_mode_the_phase_and_the_gripper():
    assert where(Phase.SCREW_IN, fasten=False, turned=0.01, gripped=True) == Where.FREE
    assert where(Phase.SCREW_IN, fasten=False, turned=1.0, gripped=True) == Where.THREADED
    assert where(Phase.SCREW_IN, fasten=True, turned=0.0, gripped=True) == Where.ENGAGED
    assert where(Phase.RETRACT, fasten=True, turned=0.0, gripped=False) == Where.RETRACT_EMPTY
    assert where(Phase.RETRACT, fasten=True, turned=0.0, gripped=True) == Where.RETRACT_GRIPPED
    assert where(Phase.RETRACT, fasten=False, turned=0.0, gripped=True) == Where.RETRACT


def test_the_table_in_the_fastening_doc_is_the_table_in_the_code():
    text = DOCS.read_text()
    rows = {}
    for line in text.splitlines():
        m = re.match(r"\| `(\w+)` \|(.*)\|\s*$", line)
        if m and m.group(1) in {w.value for w in Where}:
            rows[Where(m.group(1))] = [c.strip().strip("`") for c in m.group(2).split("|")]
    assert set(rows) == set(Where)
    for at, cells in rows.items():
        acts = [action(at, what).value for what in (*COLUMNS, Kind.HOLD, Kind.STOP)]
        assert cells[: len(acts)] == acts, at


# ---- the machine carrying it out, scripted -----------------------------------------------------
def fasten_cfg(**screw) -> ControllerConfig:
    return with_updates(
        ControllerConfig(),
        {"screw": {"mode": "fasten", "target_turns": 2.0, "grip_settle_s": 0.02, **screw}},
    )


class FastenDriver:
    """A perfect arm (the tool is where the machine's reference says, turned by `spin` and
    dropped along the task z), a gripper that gets where it is told after GRIP_S, and a scripted
    thread: the bolt rides the crest until it has turned BACKSPIN back, clicks, and from there
    goes in by the pitch per turn it turns (while gripped); the wrist joint is the tool's turn."""

    def __init__(self, sm: AssemblyStateMachine):
        self.sm, self.t = sm, 0.0
        self.pose = pin.SE3(pin.rpy.rpyToMatrix(0, np.pi / 2, 0), np.array([0.55, 0.0, 0.4]))
        self.wrench = np.zeros(6)
        self.q = np.zeros(6)
        self.spin = 0.0  # the bolt's turn (the tool turns it while gripped) [rad]
        self.wrist = 0.0  # the wrist's turn: the bolt's plus the re-grips' [rad]
        self.closed, self.t_cmd, self.cmd = True, 0.0, True
        self.stuck = False  # the gripper no longer moves
        self.retract_gripper: list[bool] = []  # the gripper reported at each retract's start
        self.peak_pull = 0.0  # the largest axial pull on a gripped bolt in the thread [m]
        self.prev = sm.phase
        self.clicked_at: float | None = None
        self.seat_spin = 0.0
        sm.start(self.t, self.pose)

    def step(self) -> None:
        sm = self.sm
        self.t += DT
        if sm.gripper_cmd != self.cmd:
            self.cmd, self.t_cmd = sm.gripper_cmd, self.t
        if self.closed != self.cmd and self.t - self.t_cmd >= GRIP_S and not self.stuck:
            self.closed = self.cmd
        ref_turn = 0.0
        phase = sm.phase
        if phase in (Phase.SCREW_IN, Phase.BACK_OUT, Phase.BACKSPIN) and self.closed:
            rate = -TWO_PI if phase in (Phase.BACK_OUT, Phase.BACKSPIN) else TWO_PI
            self.spin += rate * DT
            self.wrist += rate * DT
        self.q[-1] = self.wrist
        self.wrench[2] = 5.0 if self.closed else 0.0
        out = sm.update(
            self.t, self.measured(), self.pose, self.wrench, self.q, None, self.closed, 200.0
        )
        new = out.oMref.copy()
        if sm.phase == Phase.REGRIP and phase == Phase.REGRIP:
            ref_turn = float(pin.log3(self.pose.rotation.T @ new.rotation)[2])
            self.wrist += ref_turn
        self.pose = new
        if sm.phase != self.prev:
            if sm.phase == Phase.RETRACT:
                self.retract_gripper.append(self.closed)
            self.prev = sm.phase

    def axial(self) -> float:
        """Into the hole: the seat; the click once turned BACKSPIN back (turned back further,
        the same drop); from the lowest point turned forward, the thread, by its pitch."""
        sm = self.sm
        if sm.phase in (Phase.APPROACH, Phase.CONTACT):
            return 0.0
        if self.clicked_at is None and self.spin <= -BACKSPIN:
            self.clicked_at = self.spin
        if self.clicked_at is None:
            return SEAT
        if sm.phase == Phase.BACKSPIN:
            self.clicked_at = min(self.clicked_at, self.spin)
        into = self.spin - self.clicked_at
        if into < -0.6:  # turned back past the start: on the crest again
            return SEAT
        return SEAT + CLICK + PITCH * max(into, 0.0) / TWO_PI

    def measured(self) -> pin.SE3:
        m = self.pose.copy()
        rot = pin.exp3(np.array([0.0, 0.0, self.spin]))
        if self.sm.oMtask is not None:
            m.translation = m.translation + self.sm.oMtask.rotation[:, 2] * self.axial()
        m.rotation = m.rotation @ rot
        return m

    def run(self, seconds: float, until=None) -> None:
        for _ in range(round(seconds / DT)):
            self.step()
            if self.sm.phase == Phase.CONTACT:
                self.wrench[2] = 5.0
            if until is not None and until():
                return


def _drive(sm: AssemblyStateMachine, until, seconds: float = 60.0) -> FastenDriver:
    d = FastenDriver(sm)
    d.run(seconds, until)
    return d


def make(cfg: ControllerConfig) -> AssemblyStateMachine:
    oMhole = hole_frame(cfg.task.hole_position_base, cfg.task.hole_normal_base)
    return AssemblyStateMachine(cfg, oMhole, (-3.5, 3.5))


def test_the_scripted_fastening_succeeds_and_leaves_the_bolt():
    sm = make(fasten_cfg())
    d = _drive(sm, until=lambda: sm.finished)
    assert sm.result == Result.OK, sm.reason
    names = [p["name"] for p in sm.phases()]
    assert names[4:6] == ["backspin", "screw_in"] and "regrip" in names
    assert names[-3:] == ["release", "retract", "done"]
    assert d.retract_gripper == [False]  # let go of before the arm left
    assert sm.metrics["bolt_left_in_hole"] == 1.0
    assert sm.metrics["engaged_turns"] >= 2.0


# (where, how to get there: a predicate on the machine)
SITUATIONS = {
    Where.ON_CREST: lambda sm: sm.phase == Phase.BACKSPIN,
    Where.ENGAGED: lambda sm: sm.phase == Phase.SCREW_IN and sm.turned > 1.0,
    Where.REGRIP: lambda sm: sm.phase == Phase.REGRIP and not sm.gripper_cmd,
    Where.RELEASE: lambda sm: sm.phase == Phase.RELEASE,
    Where.RETRACT_EMPTY: lambda sm: sm.phase == Phase.RETRACT,
}


# reached through a first failure: (where it comes, the failure, then until)
THROUGH = {
    Where.BACK_OUT: (Where.ENGAGED, Result.JAM, lambda sm: sm.phase == Phase.BACK_OUT),
    Where.RETRACT_GRIPPED: (Where.ON_CREST, Result.NO_THREAD_START, lambda sm: True),
}
SITUATIONS.update({at: lambda sm: False for at in THROUGH})  # (the machine rows' keys)


def _into(at: Where, **screw) -> tuple[AssemblyStateMachine, FastenDriver]:
    sm = make(fasten_cfg(**screw))
    if at in THROUGH:
        first, result, then = THROUGH[at]
        d = _drive(sm, until=lambda: SITUATIONS[first](sm))
        sm.abort(d.t, result, "first", d.pose)
        d.run(1.0, until=lambda: then(sm) and sm.turned < 0.9)  # backing out, or retracting
    else:
        d = _drive(sm, until=lambda: SITUATIONS[at](sm))
    assert sm.where == at, (sm.phase, sm.where)
    return sm, d


CASES = [(at, what) for at in SITUATIONS for what in RESULTS]


@pytest.mark.parametrize(("at", "what"), CASES, ids=[f"{a.value}-{w.value}" for a, w in CASES])
def test_the_machine_does_what_the_row_says(at, what):
    sm, d = _into(at)
    result = RESULTS[what]
    first = sm.result
    phase = sm.phase
    gripper_before = sm.gripper_cmd
    if what == Kind.STOP:
        sm.stop(d.t, d.pose)
    elif what == Kind.HOLD:
        sm.hold(d.t, result, "test", d.pose)
    else:
        sm.abort(d.t, result, "test", d.pose)
    read = kind(result, phase)  # a timeout is read by its phase
    act = action(at, read)
    expected = {
        Action.RETRACT: Phase.RETRACT,
        Action.RELEASE: Phase.RELEASE,
        Action.BACK_OUT: Phase.BACK_OUT,
        Action.HOLD: Phase.DONE,
        Action.KEEP: phase,
    }[act]
    assert sm.phase == expected
    if what == Kind.STOP:
        assert sm.result == Result.STOPPED
    elif first != Result.NONE:
        assert sm.result == first  # the first failure's cause is kept
    else:
        assert sm.result == result
    if act == Action.HOLD:
        assert sm.gripper_cmd == gripper_before  # a stop or a hold gives the gripper no command
        return
    d.run(60.0, until=lambda: sm.finished)
    assert sm.finished
    if act == Action.RELEASE or (act == Action.KEEP and at == Where.RELEASE):
        assert d.retract_gripper[-1] is False  # open before the arm moved away
        assert sm.metrics["bolt_left_in_hole"] == 1.0
    if act == Action.RETRACT:  # no click: the bolt leaves with the arm
        assert d.retract_gripper[-1] is True and sm.metrics["bolt_left_in_hole"] == 0.0


def test_a_second_violation_while_releasing_does_not_skip_the_release():
    sm, d = _into(Where.ENGAGED)
    sm.abort(d.t, Result.FORCE_LIMIT, "first", d.pose)
    assert sm.phase == Phase.RELEASE
    for _ in range(20):  # a cap violated every cycle while the gripper opens
        d.run(DT)
        sm.abort(d.t, Result.FORCE_LIMIT, "again", d.pose)
        assert sm.phase == Phase.RELEASE
    d.run(5.0, until=lambda: sm.phase != Phase.RELEASE)
    assert sm.phase == Phase.RETRACT and d.retract_gripper == [False]
    assert sm.result == Result.FORCE_LIMIT and sm.reason == "first"


def test_a_gripper_that_does_not_open_holds_instead_of_pulling_on_the_thread():
    sm = make(with_updates(fasten_cfg(), {"timeouts": {"release_s": 0.3}}))
    d = _drive(sm, until=lambda: sm.phase == Phase.SCREW_IN and sm.turned > 1.0)
    sm.abort(d.t, Result.FORCE_LIMIT, "cap", d.pose)
    d.stuck = True  # the gripper no longer follows its command: it stays closed
    d.run(1.0, until=lambda: sm.finished)
    assert sm.finished and "retract" not in [p["name"] for p in sm.phases()]
    assert sm.result == Result.FORCE_LIMIT and sm.metrics["bolt_left_in_hole"] == 1.0


def test_back_out_turns_the_bolt_out_by_re_gripping_and_leaves_with_it():
    sm, d = _into(Where.ENGAGED)
    d.run(30.0, until=lambda: sm.phase == Phase.SCREW_IN and sm.turned > 1.8 * TWO_PI)
    engaged = sm.turned
    sm.abort(d.t, Result.CROSS_THREAD, "test", d.pose)
    assert sm.phase == Phase.BACK_OUT
    d.run(60.0, until=lambda: sm.finished)
    names = [p["name"] for p in sm.phases()]
    after = names[names.index("back_out") :]
    assert "regrip" in after and after[-2:] == ["retract", "done"]
    assert d.retract_gripper == [True]  # out of the thread, it leaves with the arm
    assert sm.result == Result.CROSS_THREAD and sm.metrics["bolt_left_in_hole"] == 0.0
    # out to the seat, and a little past it before the scripted thread lets go
    clear = sm.cfg.screw.back_out_clear_rad  # it ends this far back past the thread's start
    assert sm.metrics["backed_out_turns"] == pytest.approx((engaged + clear) / TWO_PI, abs=0.15)
    assert sm.fasten.back_out_failure == ""


def test_a_back_out_that_makes_no_progress_releases_the_bolt_and_says_so():
    sm, d = _into(Where.ENGAGED)
    sm.abort(d.t, Result.JAM, "jam", d.pose)
    assert sm.phase == Phase.BACK_OUT
    stuck = d.axial()
    d.axial = lambda: stuck  # the bolt turns but does not come up: the thread is stripped
    d.run(30.0, until=lambda: sm.finished)
    assert sm.result == Result.JAM and sm.reason == "jam"
    assert "came back" in sm.fasten.back_out_failure
    names = [p["name"] for p in sm.phases()]
    assert names[-4:] == ["back_out", "release", "retract", "done"]
    assert d.retract_gripper == [False] and sm.metrics["bolt_left_in_hole"] == 1.0


def test_on_failure_release_leaves_a_cross_threaded_bolt_in():
    sm, d = _into(Where.ENGAGED, on_failure="release")
    sm.abort(d.t, Result.CROSS_THREAD, "test", d.pose)
    assert sm.phase == Phase.RELEASE
    d.run(5.0, until=lambda: sm.finished)
    assert d.retract_gripper == [False] and sm.metrics["bolt_left_in_hole"] == 1.0


def test_the_way_in_is_interpolated_between_the_checks():
    path = [(0.0, 1.0), (1.0, 2.0), (3.0, 2.5)]
    assert way_in(path, -1.0) == 1.0
    assert way_in(path, 0.5) == pytest.approx(1.5)
    assert way_in(path, 2.0) == pytest.approx(2.25)
    assert way_in(path, 9.0) == 2.5

"""The safety supervisor: every watchdog and cap of SafetyMonitor directly, then properties of
the control cycle on the simulator (hypothesis): random wrench streams, gain changes and command
sequences never take the command out of the correction clamp, the speed limits or the workspace
box, and a cap violation always ends in an abort with the right code.

Hypothesis profiles: "ci" (default, derandomized: the same examples every run, < 60 s on a
shared 2-core machine) and "deep" (random, many more examples): PIPEBOLT_HYPOTHESIS=deep.
"""

from __future__ import annotations

import math
import os

import numpy as np
import pinocchio as pin
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from controller.admittance import check_stability
from controller.assembly import Phase, Result
from controller.config import GainsConfig, SafetyConfig
from controller.cycle import Mode
from controller.errors import ConfigError, UnstableGainsError
from controller.safety import SafetyMonitor
from pipebolt.rig import give_true_payload, run_until

settings.register_profile(
    "ci",
    max_examples=8,
    derandomize=True,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
settings.register_profile(
    "deep",
    max_examples=200,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture],
)
settings.load_profile(os.environ.get("PIPEBOLT_HYPOTHESIS", "ci"))

CFG = SafetyConfig()
NAMES = ["j1", "j2", "j3", "j4", "j5", "j6"]
LOWER, UPPER = -np.full(6, 3.0), np.full(6, 3.0)


def monitor(cfg: SafetyConfig = CFG, max_step=None) -> SafetyMonitor:
    return SafetyMonitor(cfg, LOWER, UPPER, NAMES, max_step)


# ---- force and torque caps ------------------------------------------------------------------
def test_force_at_the_cap_passes_and_just_above_aborts():
    m = monitor()
    assert m.check_wrench(np.array([CFG.max_force_N, 0, 0, 0, 0, 0])) is None
    assert m.check_wrench(np.array([0, 24.0, 32.0, 0, 0, 0])) is None  # |f| = 40 exactly
    above = np.array([0, 0, math.nextafter(CFG.max_force_N, math.inf), 0, 0, 0])
    result, reason = m.check_wrench(above)
    assert result == Result.FORCE_LIMIT
    assert reason == "|force| = 40.0 N above the cap 40 N"


def test_torque_at_the_cap_passes_and_just_above_aborts():
    m = monitor()
    assert m.check_wrench(np.array([0, 0, 0, 0, 0, CFG.max_torque_Nm])) is None
    assert m.check_wrench(np.array([0, 0, 0, 1.8, 2.4, 0])) is None  # |t| = 3 exactly
    result, reason = m.check_wrench(np.array([0, 0, 0, 0, -3.01, 0]))
    assert result == Result.FORCE_LIMIT
    assert reason == "|torque| = 3.01 N*m above the cap 3 N*m"


def test_force_is_reported_before_torque():
    result, reason = monitor().check_wrench(np.array([50.0, 0, 0, 5.0, 0, 0]))
    assert result == Result.FORCE_LIMIT and reason.startswith("|force| = 50.0 N")


@pytest.mark.parametrize("bad", [math.nan, math.inf, -math.inf])
@pytest.mark.parametrize("axis", range(6))
def test_a_non_finite_wrench_element_aborts(axis, bad):
    w = np.zeros(6)
    w[axis] = bad
    result, reason = monitor().check_wrench(w)
    assert result == Result.FORCE_LIMIT
    assert ("|force|" if axis < 3 else "|torque|") in reason
    assert ("nan" if math.isnan(bad) else "inf") in reason


def test_the_caps_follow_the_configuration_and_accept_lists():
    m = monitor(SafetyConfig(max_force_N=10.0, max_torque_Nm=0.5))
    assert m.check_wrench([10.0, 0, 0, 0, 0, 0.5]) is None
    assert m.check_wrench([10.5, 0, 0, 0, 0, 0])[1] == "|force| = 10.5 N above the cap 10 N"


# ---- sensor staleness -----------------------------------------------------------------------
def test_a_fresh_sample_resets_the_staleness_clock():
    m = monitor()
    m.reset(0.0)
    assert m.check_sensor(5.0, fresh=True) is None
    assert m.last_fresh_t == 5.0
    assert m.check_sensor(5.0 + CFG.sensor_timeout_s, fresh=False) is None


def test_staleness_exactly_at_the_timeout_passes_one_cycle_more_faults():
    """Robot time is cycles * dt in floats: 1.02 - 1.0 is 0.020000000000000018 > 0.02, which
    must still count as exactly the 20 ms timeout, not beyond it."""
    dt = 0.001
    m = monitor()
    m.reset(1000 * dt)
    for k in range(1001, 1021):  # 20 stale cycles: the timeout exactly
        assert m.check_sensor(k * dt, fresh=False) is None, k
    result, reason = m.check_sensor(1021 * dt, fresh=False)
    assert result == Result.SENSOR_FAULT
    assert reason == "no fresh F/T sample for 21 ms (limit 20 ms)"


def test_staleness_is_measured_from_reset():
    m = monitor(SafetyConfig(sensor_timeout_s=0.005))
    m.reset(2.0)
    assert m.check_sensor(2.005, fresh=False) is None
    assert m.check_sensor(2.0051, fresh=False)[0] == Result.SENSOR_FAULT


# ---- joint limits ---------------------------------------------------------------------------
def test_joint_limit_margin_boundaries():
    m = monitor()
    margin = CFG.joint_limit_margin_rad
    np.testing.assert_allclose(m.lower, LOWER + margin)
    np.testing.assert_allclose(m.upper, UPPER - margin)
    assert m.check_joints(m.lower.copy()) is None  # on the margin: still allowed
    assert m.check_joints(m.upper.copy()) is None
    for i in range(6):
        q = np.zeros(6)
        q[i] = np.nextafter(m.upper[i], np.inf)
        result, reason = m.check_joints(q)
        assert result == Result.JOINT_LIMIT
        assert reason == f"joint {NAMES[i]} at +2.990 rad is within 0.01 rad of its limit"
        q[i] = np.nextafter(m.lower[i], -np.inf)
        assert m.check_joints(q)[1].startswith(f"joint {NAMES[i]} at -2.990 rad")


def test_skip_last_leaves_the_wrist_to_the_state_machine():
    m = monitor()
    q = np.zeros(6)
    q[5] = 10.0  # far past the wrist's limit
    assert m.check_joints(q)[0] == Result.JOINT_LIMIT
    assert m.check_joints(q, skip_last=True) is None
    q[4] = -10.0  # the other joints are still checked
    assert "joint j5" in m.check_joints(q, skip_last=True)[1]


def test_a_nan_joint_is_a_joint_limit():
    q = np.zeros(6)
    q[2] = math.nan
    assert monitor().check_joints(q)[0] == Result.JOINT_LIMIT


# ---- tracking error -------------------------------------------------------------------------
def test_tracking_error_at_the_limit_passes_and_beyond_faults():
    m = monitor()
    q_cmd = np.zeros(6)
    limit = CFG.max_tracking_error_rad
    assert m.check_tracking(np.full(6, limit), q_cmd) is None
    assert m.check_tracking(np.full(6, -limit), q_cmd) is None
    q = np.zeros(6)
    q[3] = -0.15
    result, reason = m.check_tracking(q, q_cmd)
    assert result == Result.TRACKING_ERROR
    assert reason == "joint j4 is 0.150 rad from its command (limit 0.1 rad): drive not following"


def test_a_nan_joint_reading_is_a_tracking_error():
    q = np.zeros(6)
    q[0] = math.nan
    assert monitor().check_tracking(q, np.zeros(6))[0] == Result.TRACKING_ERROR


# ---- workspace box --------------------------------------------------------------------------
def _about_z(angle: float) -> np.ndarray:
    return pin.exp3(np.array([0.0, 0.0, angle]))


def test_tool_error_counts_distance_and_angle():
    m, p = monitor(), np.array([0.4, 0.1, 0.3])
    R = pin.exp3(np.array([0.3, -0.2, 0.1]))  # any commanded orientation
    limit_m, limit_rad = CFG.max_tool_error_m, CFG.max_tool_error_rad
    assert m.check_tool(p, p, R, R) is None
    assert m.check_tool(p + np.array([0.0, 0.0, 0.99 * limit_m]), p, R, R) is None
    code, why = m.check_tool(p + np.array([0.0, 1.01 * limit_m, 0.0]), p, R, R)
    assert code == Result.TRACKING_ERROR and "mm from its command" in why
    # a wrist roll that lags: the tool turns about its own axis, no point of it moves
    assert m.check_tool(p, p, R @ _about_z(0.99 * limit_rad), R) is None
    code, why = m.check_tool(p, p, R @ _about_z(-1.01 * limit_rad), R)
    assert code == Result.TRACKING_ERROR and "deg from its command" in why
    assert f"{np.degrees(1.01 * limit_rad):.2f} deg" in why
    # about any axis, and half a turn (the trace's far end) as well
    axis = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
    assert m.check_tool(p, p, R @ pin.exp3(1.01 * limit_rad * axis), R) is not None
    assert m.check_tool(p, p, R @ _about_z(np.pi), R) is not None


def test_the_tool_angle_limit_is_validated():
    with pytest.raises(ValueError, match="max_tool_error_rad"):
        SafetyConfig(max_tool_error_rad=0.0)
    with pytest.raises(ValueError, match="max_tool_error_rad"):
        SafetyConfig(max_tool_error_rad=4.0)


def test_no_workspace_box_before_a_run():
    assert monitor().check_workspace(np.array([100.0, 0, 0])) is None


def test_the_workspace_box_spans_start_and_hole_with_the_margin():
    m = monitor(SafetyConfig(workspace_margin_m=0.05))
    m.set_workspace(np.array([0.3, 0.1, 0.6]), np.array([0.58, 0.0, 0.4]))
    np.testing.assert_allclose(m.box_lo, [0.25, -0.05, 0.35])
    np.testing.assert_allclose(m.box_hi, [0.63, 0.15, 0.65])
    assert m.check_workspace(np.array(m.box_lo)) is None  # the faces are inside
    assert m.check_workspace(np.array(m.box_hi)) is None
    result, reason = m.check_workspace(np.array([0.45, 0.151, 0.5]))
    assert result == Result.WORKSPACE_LIMIT
    assert reason == (
        "commanded tool position (0.450, 0.151, 0.500) m is outside the workspace box "
        "(0.250..0.630, -0.050..0.150, 0.350..0.650) m: start and nominal hole grown by 0.05 m"
    )
    assert m.check_workspace(np.array([math.nan, 0.0, 0.5]))[0] == Result.WORKSPACE_LIMIT


# ---- joint speed limit ----------------------------------------------------------------------
def test_the_joint_step_is_scaled_back_along_its_direction():
    m = monitor(max_step=np.full(6, 0.002))
    prev = np.zeros(6)
    small = np.array([0.002, -0.001, 0, 0, 0, 0])
    assert m.limit_joint_step(small, prev) is small
    limited = m.limit_joint_step(np.array([0.01, -0.005, 0, 0, 0, 0.0]), prev)
    np.testing.assert_allclose(limited, [0.002, -0.001, 0, 0, 0, 0])


def test_no_or_non_positive_step_limits_mean_no_limit():
    big = np.full(6, 5.0)
    assert monitor().limit_joint_step(big, np.zeros(6)) is big
    m = monitor(max_step=np.array([0.0, math.inf, 1, 1, 1, 1]))
    np.testing.assert_allclose(m.limit_joint_step(big, np.zeros(6)), [1.0] * 6)


# ---- properties of the control cycle on the simulator ----------------------------------------
FORCE_CAP, TORQUE_CAP = CFG.max_force_N, CFG.max_torque_Nm
# one segment of the disturbance added to the raw F/T reading: (cycles, kind, force, torque)
segment = st.tuples(
    st.integers(1, 400),
    st.sampled_from(["none", "step", "spike", "noise", "nan"]),
    st.floats(-1.6 * FORCE_CAP, 1.6 * FORCE_CAP),
    st.floats(-1.6 * TORQUE_CAP, 1.6 * TORQUE_CAP),
)


class Watched:
    """A rig stepped one cycle at a time with a disturbance on the reading, checking after
    every cycle what must always hold."""

    def __init__(self, rig, seed: int = 0):
        self.rig, self.c = rig, rig.cycle
        s = self.c.cfg.safety
        self.xmax = np.array([s.max_correction_m] * 3 + [s.max_correction_rad] * 3)
        self.vmax = np.array([s.max_speed_mps] * 3 + [s.max_speed_rad_s] * 3)
        self.step_max = rig.kin.velocity_limit * self.c.dt
        self.rng = np.random.default_rng(seed)
        self.cap_trips = 0

    def step(self, extra: np.ndarray | None = None, fresh: bool = True) -> None:
        c, rig = self.c, self.rig
        m = rig.backend.read()
        if extra is not None:
            m.wrench_raw = m.wrench_raw + extra
        m.wrench_fresh = m.wrench_fresh and fresh
        before = (c.mode, c.sm.phase, c.sm.result, c.q_cmd.copy(), c._pending)
        q_cmd = c.update(m)
        rig.backend.write(q_cmd)
        self.check(*before, q_cmd)

    def check(self, mode, phase, result, q_prev, pending, q_cmd) -> None:
        c = self.c
        tol = 1e-12
        assert np.all(np.abs(c.rule.x) <= self.xmax + tol), c.rule.x  # the correction clamp
        assert np.all(np.abs(c.rule.v) <= self.vmax + tol), c.rule.v  # the speed clamp
        if mode == Mode.ASSEMBLE and pending is None:
            step_ = np.abs(q_cmd - q_prev)
            assert np.all(step_ <= self.step_max * (1 + 1e-9) + tol), step_ / self.step_max
            p = c.oMcmd.translation
            lo, hi = np.array(c.safety.box_lo), np.array(c.safety.box_hi)
            assert np.all(lo - tol <= p) and np.all(p <= hi + tol), (p, lo, hi)
            running = phase not in (Phase.DONE, Phase.IDLE) and result == Result.NONE
            if running and c.safety.check_wrench(c.wrench_raw_tool) is not None:
                self.cap_trips += 1
                assert c.sm.result == Result.FORCE_LIMIT, (phase, c.sm.result, c.sm.reason)
                assert c.sm.phase in (Phase.SCREW_OUT, Phase.RETRACT, Phase.DONE)
                assert c.mode == Mode.ASSEMBLE or c.sm.phase == Phase.DONE

    def disturb(self, segments) -> None:
        """Run the segments, then on until the run ends (or 3 s)."""
        for n, kind, f, t in segments:
            wrench = np.array([f, -0.5 * f, 0.3 * f, t, 0.4 * t, -0.7 * t])
            for i in range(n):
                if kind == "none":
                    extra = None
                elif kind == "step":
                    extra = wrench
                elif kind == "spike":
                    extra = wrench if i == 0 else None
                elif kind == "noise":
                    extra = wrench * self.rng.standard_normal(6)
                else:
                    extra = np.full(6, math.nan) if i == 0 else None
                self.step(extra)
        self.run(3.0)

    def run(self, seconds: float) -> None:
        """At least one cycle, then on for `seconds` of robot time or until the run ends."""
        t_end = self.rig.backend.t + seconds
        self.step()
        while self.rig.backend.t < t_end and not self.c.sm.finished:
            self.step()


def _assembly(make_rig, seed: int, lead_s: float) -> Watched:
    """A fresh cell of `seed` with the true payload, an assembly started and run lead_s."""
    rig = make_rig(sim={"seed": seed}, record=False)
    give_true_payload(rig)
    rig.cycle.start_assembly()
    w = Watched(rig, seed)
    w.run(lead_s)
    return w


@given(
    seed=st.integers(0, 4),
    lead_s=st.floats(0.0, 9.0),
    segments=st.lists(segment, min_size=1, max_size=6),
)
def test_random_wrench_streams_keep_the_command_safe(make_rig, seed, lead_s, segments):
    w = _assembly(make_rig, seed, lead_s)
    w.disturb(segments)
    event(f"cap trips: {'some' if w.cap_trips else 'none'}; result {w.c.sm.result or 'running'}")


def test_a_force_spike_in_every_phase_aborts_with_force_limit(make_rig):
    """Not left to chance: one cycle of 1.5 x the force cap in each phase of the run."""
    for phase in NOMINAL_MOVING:
        w = _assembly(make_rig, 2, 0.0)
        run_until(w.rig, lambda w=w, phase=phase: w.c.sm.phase == phase, 30.0)
        assert w.c.sm.phase == phase
        w.step(np.array([0.0, 0.0, 1.5 * FORCE_CAP, 0, 0, 0]))
        assert w.cap_trips == 1 and w.c.sm.result == Result.FORCE_LIMIT, phase
        w.run(30.0)
        assert w.c.sm.finished and w.c.sm.result == Result.FORCE_LIMIT


NOMINAL_MOVING = [
    Phase.APPROACH,
    Phase.CONTACT,
    Phase.SEARCH,
    Phase.HOLE_FOUND,
    Phase.SCREW_IN,
    Phase.END_OF_SCREWING,
    Phase.SCREW_OUT,
    Phase.RETRACT,
]

# a gain change: a field and a value in bounds, out of bounds, or not finite
gain_value = st.one_of(
    st.floats(1e-3, 1e4),
    st.floats(-1e3, 0.0),
    st.sampled_from([0.0, math.nan, math.inf, -math.inf]),
)
gain_change = st.tuples(
    st.sampled_from(list(GainsConfig.model_fields)),
    st.integers(0, 5),
    gain_value,
)


def _bounded(gains) -> bool:
    b = GainsConfig.bounds()
    return all(
        b[name].allows(float(v)) for name in ("mass", "damping") for v in getattr(gains, name)
    ) and all(math.isfinite(v) and v >= 0.0 for v in gains.stiffness)


@given(
    seed=st.integers(0, 4),
    plan=st.lists(st.tuples(st.integers(1, 1000), gain_change), min_size=1, max_size=6),
)
def test_gain_changes_apply_whole_or_not_at_all(make_rig, seed, plan):
    w = _assembly(make_rig, seed, 0.5)
    c = w.c
    for cycles, (name, i, value) in plan:
        for k in range(cycles):
            w.step()
            if k % 10 == 0:
                g = c.rule.gains
                assert _bounded(g)
                check_stability(g, c.dt, c.rule.margin)  # raises if ever unstable
        before = c.cfg.gains
        current = before.model_dump()[name]
        change = value if name == "filter_cutoff_hz" else [*current[:i], value, *current[i + 1 :]]
        try:
            candidate = before.with_changes({name: change})
            c.set_gains(candidate, ramp_s=0.2)
        except (ConfigError, UnstableGainsError):
            assert c.cfg.gains == before  # refused: nothing changed
        else:
            assert c.cfg.gains == candidate
            assert GainsConfig.model_validate(candidate.model_dump()) == candidate
    w.run(1.0)


command = st.sampled_from(["start", "stop", "gains", "spike", "stale"])


@given(
    seed=st.integers(0, 4),
    plan=st.lists(st.tuples(st.integers(0, 2500), command), min_size=1, max_size=10),
)
def test_command_sequences_keep_stop_and_the_limits(make_rig, seed, plan):
    w = _assembly(make_rig, seed, 0.0)
    c = w.c
    dampings = ([400.0, 400.0, 300.0, 2.0, 2.0, 0.1], [500.0, 500.0, 400.0, 1.0, 1.0, 0.1])
    for cycles, cmd in plan:
        for _ in range(cycles):
            w.step()
        if cmd == "start":
            c.start_assembly()
            w.step()
            assert c.mode == Mode.ASSEMBLE and c.sm.phase == Phase.APPROACH
        elif cmd == "stop":
            held = c.q_cmd.copy()
            was_running = c.mode == Mode.ASSEMBLE and not c.sm.finished
            c.stop()
            for _ in range(50):
                w.step(np.array([0.0, 0, 20.0, 0, 0, 0]))  # whatever the sensor says
                np.testing.assert_array_equal(c.q_cmd, held)
            assert c.mode == Mode.HOLD
            if was_running:
                assert c.sm.result == Result.STOPPED and c.sm.phase == Phase.DONE
        elif cmd == "gains":
            damping = dampings[c.cfg.gains.damping == dampings[0]]
            c.set_gains(c.cfg.gains.with_changes({"damping": damping}), ramp_s=0.3)
            assert c.cfg.gains.damping == damping
        elif cmd == "spike":
            w.step(np.array([0.0, 2.0 * FORCE_CAP, 0, 0, 0, 0]))
        else:  # the sensor goes stale for longer than its timeout
            running = c.mode == Mode.ASSEMBLE and c.sm.result == Result.NONE
            n = round(c.cfg.safety.sensor_timeout_s / c.dt) + 2
            for _ in range(n):
                w.step(fresh=False)
            if running and not c.sm.finished:
                pytest.fail(f"stale for {n} cycles in {c.sm.phase}: still running")
            if running and c.sm.result != Result.OK:
                assert c.sm.result == Result.SENSOR_FAULT, c.sm.result
                assert c.mode == Mode.HOLD
    w.run(1.0)


def test_a_nan_reading_in_the_tare_window_holds_and_leaves_the_bias(make_rig):
    """Found by the wrench-stream property: a NaN sample while the approach tared made the
    cycle raise when the cut-short window was applied. Now the cap aborts and the suspect
    window is dropped. A non-finite reading means the sensor cannot be trusted: a hold with
    sensor_fault (docs/safety.md), not a retract on a force nobody measured."""
    w = _assembly(make_rig, 1, 0.0)
    run_until(w.rig, lambda: w.c.sm.out.tare, 20.0)
    for _ in range(20):
        w.step()
    payload = w.c.payload
    w.step(np.full(6, math.nan))
    w.run(10.0)
    assert w.c.sm.result == Result.SENSOR_FAULT and w.c.sm.finished
    assert w.c.payload is payload

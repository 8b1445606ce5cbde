"""AdmittanceRule: statics, dynamics against the analytic response, stability, clamps, folding."""

import math

import numpy as np
import pinocchio as pin
import pytest

from controller.admittance import (
    AdmittanceGains,
    AdmittanceRule,
    check_stability,
    discrete_poles,
)
from controller.errors import ConfigError, UnstableGainsError

DT = 1e-3
ALL = np.ones(6, dtype=bool)
INF6 = np.full(6, np.inf)


def gains(m=2.0, b=50.0, k=400.0, **override):
    g = {"mass": np.full(6, m), "damping": np.full(6, b), "stiffness": np.full(6, k)}
    for name, (axis, value) in override.items():
        g[name][axis] = value
    return AdmittanceGains(**g)


def rule(g=None, dt=DT, max_deflection=INF6, max_velocity=INF6):
    return AdmittanceRule(g or gains(), dt, max_deflection, max_velocity)


def run(r, error, n, selected=ALL):
    for _ in range(n):
        r.step(error, selected)


# --- gains -------------------------------------------------------------------------------
def test_gains_validation_names_field_and_axis():
    with pytest.raises(ConfigError, match=r"mass\[3\].*> 0"):
        gains(mass=(3, 0.0))
    with pytest.raises(ConfigError, match=r"damping\[1\].*> 0"):
        gains(damping=(1, -1.0))
    with pytest.raises(ConfigError, match=r"stiffness\[5\].*>= 0"):
        gains(stiffness=(5, -1.0))
    with pytest.raises(ConfigError, match="finite"):
        gains(stiffness=(0, np.nan))
    with pytest.raises(ConfigError, match="6 values"):
        AdmittanceGains(np.ones(5), np.ones(6), np.ones(6))
    gains(stiffness=(2, 0.0))  # zero stiffness is force control: allowed


def test_gains_are_read_only_copies():
    m = np.full(6, 2.0)
    g = AdmittanceGains(m, np.ones(6), np.zeros(6))
    m[0] = 99.0
    assert g.mass[0] == 2.0
    with pytest.raises(ValueError):
        g.mass[0] = 1.0


# --- statics -----------------------------------------------------------------------------
@pytest.mark.parametrize("axis", range(6))
def test_static_deflection_is_force_over_stiffness(axis):
    g = gains(k=300.0)
    r = rule(g)
    push = np.zeros(6)
    push[axis] = 6.0 if axis < 3 else 0.9  # external push on the tool [N] / [N*m]
    measured = -push  # the tool applies -push to the environment
    run(r, np.zeros(6) - measured, 5000)
    expected = push / g.stiffness
    np.testing.assert_allclose(r.x, expected, atol=1e-12)
    np.testing.assert_allclose(r.v, 0.0, atol=1e-12)
    # the command is the reference displaced by x, expressed in the reference frame
    oMref = pin.SE3(pin.exp3(np.array([0.1, -0.2, 0.3])), np.array([0.4, 0.0, 0.5]))
    cmd = oMref.actInv(r.command(oMref))
    np.testing.assert_allclose(pin.log6(cmd).vector, expected, atol=1e-12)


def test_no_drift_over_100_s():
    g = gains(k=500.0)
    r = rule(g)
    error = np.array([5.0, -3.0, 2.0, 0.2, -0.1, 0.3])
    oMref = pin.SE3.Identity()
    run(r, error, 2000)
    first = r.command(oMref)
    run(r, error, 98_000)
    np.testing.assert_allclose(r.x, error / g.stiffness, rtol=0, atol=1e-13)
    assert np.allclose(r.command(oMref).homogeneous, first.homogeneous, atol=1e-13)
    np.testing.assert_allclose(r.travel, 0.0)


# --- dynamics ----------------------------------------------------------------------------
def analytic_step(m, b, k, f, t):
    """x(t) of m x'' + b x' + k x = f from rest."""
    wn, zeta = math.sqrt(k / m), b / (2 * math.sqrt(k * m))
    if math.isclose(zeta, 1.0):
        return f / k * (1 - np.exp(-wn * t) * (1 + wn * t))
    if zeta < 1:
        wd = wn * math.sqrt(1 - zeta**2)
        decay = np.exp(-zeta * wn * t)
        return (
            f / k * (1 - decay * (np.cos(wd * t) + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * t)))
        )
    p1 = -wn * (zeta - math.sqrt(zeta**2 - 1))
    p2 = -wn * (zeta + math.sqrt(zeta**2 - 1))
    return f / k * (1 + (p2 * np.exp(p1 * t) - p1 * np.exp(p2 * t)) / (p1 - p2))


def simulate_axis(m, b, k, f, dt, t_end, axis=2):
    g = gains(m=m, b=b, k=k)
    r = rule(g, dt)
    e = np.zeros(6)
    e[axis] = f
    xs = []
    for _ in range(round(t_end / dt)):
        r.step(e, ALL)
        xs.append(r.x[axis])
    return np.arange(1, len(xs) + 1) * dt, np.array(xs)


@pytest.mark.parametrize("b", [8.0, 40.0, 200.0], ids=["underdamped", "critical-ish", "overdamped"])
def test_step_response_converges_to_continuous_as_dt_shrinks(b):
    m, k, f = 1.0, 400.0, 4.0  # wn = 20 rad/s; zeta = 0.2, 1.0, 5.0
    errors = []
    for dt in (2e-3, 2e-4):
        t, x = simulate_axis(m, b, k, f, dt, 1.5)
        errors.append(np.max(np.abs(x - analytic_step(m, b, k, f, t))) / (f / k))
    # semi-implicit Euler is first order: error ~ c dt
    assert errors[0] < 0.05
    assert errors[1] < errors[0] / 5
    assert errors[1] < 0.005


def test_step_response_is_the_exact_discrete_recursion():
    m, b, k, f, dt = 1.5, 12.0, 600.0, 3.0, 1e-3
    _, x = simulate_axis(m, b, k, f, dt, 0.5, axis=4)
    xr, vr, expected = 0.0, 0.0, []
    for _ in range(len(x)):
        vr += dt * (f - b * vr - k * xr) / m
        xr += vr * dt
        expected.append(xr)
    np.testing.assert_allclose(x, expected, rtol=1e-12, atol=1e-15)


# --- stability ---------------------------------------------------------------------------
def test_discrete_poles_match_the_derived_region():
    m, dt = 1.0, 1e-3
    for b, k in [(100.0, 1e4), (1990.0, 1.0), (1400.0, 1e6), (10.0, 3.9e6)]:
        assert dt * (2 * b + dt * k) < 4 * m
        assert np.max(np.abs(discrete_poles(m, b, k, dt))) < 1
    for b, k in [(2010.0, 0.0), (1500.0, 1.1e6), (10.0, 4.1e6)]:
        assert np.max(np.abs(discrete_poles(m, b, k, dt))) > 1
    z = discrete_poles(m, 50.0, 0.0, dt)  # K = 0: the integrator pole at 1
    assert np.isclose(np.max(z.real), 1.0)


def test_check_stability_accepts_stable_gains():
    check_stability(gains(m=2.0, b=80.0, k=400.0), DT)
    check_stability(gains(m=1.0, b=1799.0, k=0.0), DT)  # just inside the 0.9 margin
    check_stability(gains(m=1.0, b=1990.0, k=0.0), DT, margin=1.0)


def test_check_stability_rejects_damping_with_range():
    g = gains(m=1.0, b=10.0, k=0.0, damping=(2, 5000.0))
    with pytest.raises(UnstableGainsError) as exc:
        check_stability(g, 0.001)
    err = exc.value
    assert err.field == "damping" and err.axis == 2
    msg = str(err)
    assert "damping[2]" in msg and "5000 N*s/m" in msg and "mass[2] = 1 kg" in msg
    assert "dt = 0.001 s" in msg and "need damping < 1800 N*s/m" in msg
    assert "raise mass[2] above 2.778 kg" in msg


def test_check_stability_rejects_stiffness_with_rotational_units():
    g = gains(m=1.0, b=10.0, k=100.0, stiffness=(4, 5e6))
    with pytest.raises(UnstableGainsError) as exc:
        check_stability(g, 0.001)
    assert exc.value.field == "stiffness" and exc.value.axis == 4
    msg = str(exc.value)
    assert "stiffness[4] (ry) = 5e+06 N*m/rad" in msg and "kg*m^2" in msg
    assert "need stiffness < 3.58e+06 N*m/rad" in msg


def test_check_stability_validates_dt_and_margin():
    with pytest.raises(ConfigError, match="dt"):
        check_stability(gains(), 0.0)
    with pytest.raises(ConfigError, match="margin"):
        check_stability(gains(), DT, margin=1.5)


def test_constructor_rejects_unstable_gains():
    with pytest.raises(UnstableGainsError):
        rule(gains(m=0.01, b=100.0))


def test_set_gains_failing_changes_nothing():
    r, twin = rule(), rule()
    e = np.array([1.0, 2.0, 3.0, 0.1, 0.2, 0.3])
    run(r, e, 100)
    run(twin, e, 100)
    before = r.gains
    with pytest.raises(UnstableGainsError):
        r.set_gains(gains(b=1e5))
    with pytest.raises(UnstableGainsError):
        r.ramp_to(gains(b=1e5), 1.0)
    assert not r.ramping
    for name in ("mass", "damping", "stiffness"):
        np.testing.assert_array_equal(getattr(r.gains, name), getattr(before, name))
    run(r, e, 100)
    run(twin, e, 100)
    np.testing.assert_array_equal(r.x, twin.x)
    np.testing.assert_array_equal(r.v, twin.v)


def test_set_gains_takes_effect():
    r = rule(gains(k=400.0))
    r.set_gains(gains(k=200.0))
    run(r, np.full(6, 2.0), 10_000)
    np.testing.assert_allclose(r.x, 0.01, atol=1e-12)


# --- clamps and selection ----------------------------------------------------------------
def test_deflection_clamp_with_anti_windup():
    xmax = np.array([0.01, 0.01, 0.002, 0.05, 0.05, 0.05])
    r = rule(gains(m=1.0, b=20.0, k=100.0), max_deflection=xmax)
    e = np.zeros(6)
    e[2] = 50.0  # would settle at 0.5 m
    run(r, e, 3000)
    assert r.x[2] == 0.002
    assert r.v[2] == 0.0  # no velocity winds up against the clamp
    e[2] = 0.0  # release: the spring pulls back at once
    r.step(e, ALL)
    assert r.x[2] < 0.002 and r.v[2] < 0.0
    e[2] = -50.0
    run(r, e, 3000)
    assert r.x[2] == -0.002 and r.v[2] == 0.0


def test_velocity_clamp():
    vmax = np.full(6, 0.02)
    r = rule(gains(m=1.0, b=10.0, k=0.0), max_velocity=vmax)
    e = np.zeros(6)
    e[0] = 100.0  # free axis: would reach 10 m/s
    run(r, e, 2000)
    assert r.v[0] == pytest.approx(0.02)
    assert r.travel[0] == pytest.approx(0.02 * 2000 * DT, rel=0.05)


def test_non_selected_axes_stay_zero():
    r = rule(gains(k=100.0, stiffness=(2, 0.0)))
    selected = np.array([True, False, False, False, False, True])
    e = np.full(6, 3.0)
    run(r, e, 500, selected)
    assert np.all(r.x[1:5] == 0.0) and np.all(r.v[1:5] == 0.0)
    assert r.x[0] > 0 and r.x[5] > 0
    np.testing.assert_array_equal(r.travel, 0.0)  # the free z axis was not selected
    run(r, e, 1, np.zeros(6, dtype=bool))  # deselect everything
    np.testing.assert_array_equal(r.x, 0.0)
    np.testing.assert_array_equal(r.v, 0.0)


def test_non_finite_error_holds_state():
    r = rule()
    run(r, np.ones(6), 10)
    x = r.x.copy()
    assert r.step(np.array([np.nan, 0, 0, 0, 0, 0]), ALL) is False
    np.testing.assert_array_equal(r.x, x)


# --- zero-stiffness folding --------------------------------------------------------------
def test_three_turns_about_z_fold_into_the_offset():
    b_rz = 0.05  # N*m*s/rad
    r = rule(gains(m=0.01, b=0.5, k=50.0, damping=(5, b_rz), stiffness=(5, 0.0)))
    e = np.zeros(6)
    e[5] = 0.1  # desired torque 0.1 N*m with no resistance: turns at 2 rad/s
    integral = 0.0
    while integral < 3 * 2 * math.pi:
        r.step(e, ALL)
        integral += r.v[5] * DT
        assert r.x[5] == 0.0
    assert r.v[5] == pytest.approx(e[5] / b_rz)
    assert r.travel[5] == pytest.approx(integral, rel=1e-12)
    np.testing.assert_allclose(r.x, 0.0, atol=1e-15)
    oMref = pin.SE3(pin.exp3(np.array([0.3, 0.0, 0.0])), np.array([0.5, 0.1, 0.2]))
    cmd = r.command(oMref)
    expected = oMref * pin.SE3(pin.exp3(np.array([0.0, 0.0, integral])), np.zeros(3))
    np.testing.assert_allclose(cmd.homogeneous, expected.homogeneous, atol=1e-12)


def test_spring_acts_about_the_folded_offset():
    # z force-controlled, rz force-controlled, x sprung: push on x while the bolt turns
    g = gains(m=1.0, b=40.0, k=400.0, stiffness=(2, 0.0))
    g = AdmittanceGains(g.mass, g.damping, np.array([400.0, 400.0, 0.0, 40.0, 40.0, 0.0]))
    r = rule(g)
    e = np.array([4.0, 0.0, 2.0, 0.0, 0.0, 4.0])
    run(r, e, 3000)
    assert r.x[0] == pytest.approx(0.01, abs=1e-9)  # deflection F/K, bounded
    assert r.x[2] == 0.0 and r.x[5] == 0.0
    t = r.travel
    # z translation and z rotation fold into a screw about the reference z axis
    np.testing.assert_allclose(r.offset.translation[:2], 0.0, atol=1e-12)
    assert t[2] == pytest.approx(r.offset.translation[2])
    np.testing.assert_allclose(r.offset.rotation, pin.exp3(np.array([0.0, 0.0, t[5]])), atol=1e-12)
    cmd = r.command(pin.SE3.Identity())
    np.testing.assert_allclose(cmd.homogeneous, (r.offset * pin.exp6(r.x)).homogeneous)


def test_reset_clears_everything():
    r = rule(gains(stiffness=(5, 0.0)))
    run(r, np.ones(6), 100)
    r.reset()
    np.testing.assert_array_equal(r.x, 0.0)
    np.testing.assert_array_equal(r.v, 0.0)
    np.testing.assert_array_equal(r.travel, 0.0)
    assert r.offset.isIdentity()


# --- command -----------------------------------------------------------------------------
def test_command_composition_order():
    r = rule(gains(k=100.0, stiffness=(2, 0.0)))
    run(r, np.array([1.0, 0.5, 2.0, 0.1, 0.2, 0.3]), 200)
    oMref = pin.SE3(pin.exp3(np.array([0.0, 0.0, math.pi / 2])), np.array([1.0, 2.0, 3.0]))
    expected = oMref * r.offset * pin.exp6(r.x)
    np.testing.assert_allclose(r.command(oMref).homogeneous, expected.homogeneous, atol=1e-15)
    other = pin.exp6(r.x) * r.offset * oMref
    assert not np.allclose(r.command(oMref).homogeneous, other.homogeneous)
    # x is expressed in the reference frame: +x of a reference turned 90 deg about z is base +y
    r2 = rule()
    r2.x = np.array([0.01, 0, 0, 0, 0, 0])
    p = r2.command(oMref).translation
    np.testing.assert_allclose(p, [1.0, 2.01, 3.0], atol=1e-15)


# --- ramp --------------------------------------------------------------------------------
def test_ramp_blends_all_fields_together():
    g0, g1 = gains(m=1.0, b=20.0, k=100.0), gains(m=3.0, b=60.0, k=0.0)
    r = rule(g0)
    r.ramp_to(g1, 0.1)
    assert r.ramping
    run(r, np.zeros(6), 50)
    g = r.gains
    for name in ("mass", "damping", "stiffness"):
        np.testing.assert_allclose(
            getattr(g, name), 0.5 * getattr(g0, name) + 0.5 * getattr(g1, name)
        )
    run(r, np.zeros(6), 50)
    assert not r.ramping
    for name in ("mass", "damping", "stiffness"):
        np.testing.assert_array_equal(getattr(r.gains, name), getattr(g1, name))


def test_ramp_intermediates_are_stable():
    # both ends near the boundary, the blend stays inside (the stable set is convex)
    g0 = gains(m=1.0, b=1700.0, k=1e5)
    g1 = gains(m=0.2, b=300.0, k=1e5)
    r = rule(g0)
    r.ramp_to(g1, 0.05)
    while r.ramping:
        r.step(np.zeros(6), ALL)
        check_stability(r.gains, DT)


def test_ramp_zero_duration_is_set_gains_and_set_gains_cancels_ramp():
    r = rule(gains(k=100.0))
    r.ramp_to(gains(k=200.0), 0.0)
    assert not r.ramping and r.gains.stiffness[0] == 200.0
    r.ramp_to(gains(k=300.0), 1.0)
    r.set_gains(gains(k=50.0))
    assert not r.ramping
    r.step(np.zeros(6), ALL)
    assert r.gains.stiffness[0] == 50.0
    with pytest.raises(ConfigError):
        r.ramp_to(gains(), -1.0)


def test_deflection_clamp_bounds_only_sprung_axes():
    r = rule(gains(m=1.0, b=10.0, k=100.0, stiffness=(2, 0.0)), max_deflection=np.full(6, 1e-3))
    run(r, [0.0, 0.0, 1.0, 0.0, 0.0, 0.0], 2000, selected=[True] * 6)  # plain lists work too
    assert r.travel[2] > 0.05  # the force-controlled axis travels past max_deflection
    assert np.all(np.abs(r.x) <= 1e-3)

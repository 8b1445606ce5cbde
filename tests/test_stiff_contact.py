"""Contact with stiff parts (issue 11): the touch-down's slow zone, the contact stiffness options
of `pipebolt demo` / `pipebolt campaign`, and contact + search on the simulator at 1e6 N/m."""

from __future__ import annotations

import argparse
import math

import numpy as np
import pinocchio as pin
import pytest

from controller.assembly import Phase, Result
from controller.assembly.contact import height_above_plate
from pipebolt.campaign import CampaignSpec, trial_overrides
from pipebolt.cell_options import parse_stiffness, parse_stiffness_range, stiffness_overrides
from pipebolt.rig import build_rig, give_true_payload, paced_step, sim_config_for
from pipebolt.settings import load_config

NOISE = (0.03, 0.001)


# ---- options --------------------------------------------------------------------------------
def test_stiffness_option_takes_a_positive_finite_number():
    assert parse_stiffness("1e6") == 1e6
    for bad in ("0", "-3", "inf", "nan", "stiff"):
        with pytest.raises(argparse.ArgumentTypeError, match="finite number > 0"):
            parse_stiffness(bad)


def test_stiffness_range_needs_lo_not_above_hi():
    assert parse_stiffness_range("2e4,1e6") == (2e4, 1e6)
    assert parse_stiffness_range("1e5,1e5") == (1e5, 1e5)
    with pytest.raises(argparse.ArgumentTypeError, match="LO must be <= HI"):
        parse_stiffness_range("1e6,2e4")
    with pytest.raises(argparse.ArgumentTypeError, match="two stiffnesses"):
        parse_stiffness_range("1e6")
    with pytest.raises(argparse.ArgumentTypeError, match="> 0"):
        parse_stiffness_range("0,1e6")


def test_cli_refuses_a_bad_stiffness_with_exit_2(capsys):
    from pipebolt.cli import main

    for argv in (
        ["demo", "--headless", "--contact-stiffness", "-1"],
        ["campaign", "--contact-stiffness-range", "1e6,2e4"],
    ):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
        err = capsys.readouterr().err.strip().splitlines()[-1]
        assert "contact-stiffness" in err


def test_campaign_refuses_conditions_no_trial_can_be_drawn_from(capsys):
    from pipebolt.cli import main

    for argv, named in (
        (["--offset-radius-mm", "-1"], "--offset-radius-mm"),
        (["--max-tilt-deg", "90"], "--max-tilt-deg"),
        (["--mass-error", "1.2"], "--mass-error"),
        (["--cross-thread-fraction", "1.5"], "--cross-thread-fraction"),
        (["--trials", "0"], "--trials"),
    ):
        assert main(["campaign", *argv]) == 2  # refused before any trial runs
        assert named in capsys.readouterr().err.strip().splitlines()[-1]
    with pytest.raises(ValueError, match="mass error"):
        CampaignSpec(mass_error=-0.1)
    assert CampaignSpec(offset_radius_m=0.0, max_tilt_deg=0.0, mass_error=0.0).trials == 200


def test_the_thread_axial_stiffness_follows_the_plate():
    app = load_config()
    sim = sim_config_for(app, **{"contact": stiffness_overrides(3e5)["contact"]}).sim
    assert sim.contact.plate_stiffness_N_m == sim.contact.thread_axial_stiffness_N_m == 3e5


def test_stiffness_range_is_log_uniform_from_its_own_stream():
    plain = CampaignSpec(trials=400, seed=3)
    swept = CampaignSpec(trials=400, seed=3, contact_stiffness_range=(2e4, 1e6))
    ks = []
    for i in range(swept.trials):
        a, b = trial_overrides(plain, i, NOISE), trial_overrides(swept, i, NOISE)
        k = b.pop("contact")["plate_stiffness_N_m"]
        assert a == b  # the other draws of the trial do not move
        ks.append(k)
    logk = np.log(ks)
    assert min(ks) >= 2e4 and max(ks) <= 1e6
    # log-uniform: the log's mean is the middle of the log range, its quartiles evenly spread
    lo, hi = math.log(2e4), math.log(1e6)
    assert abs(logk.mean() - (lo + hi) / 2) < 0.1 * (hi - lo)
    assert abs(np.median(logk) - (lo + hi) / 2) < 0.1 * (hi - lo)
    assert trial_overrides(swept, 7, NOISE) == trial_overrides(swept, 7, NOISE)  # reproducible
    fixed = trial_overrides(CampaignSpec(contact_stiffness_N_m=5e5), 0, NOISE)
    assert fixed["contact"]["thread_axial_stiffness_N_m"] == 5e5


# ---- the slow zone --------------------------------------------------------------------------
class _Hole:
    def __init__(self, oMhole: pin.SE3):
        self.oMhole = oMhole


def test_height_above_the_nominal_plate_is_along_its_normal():
    R = pin.utils.rpyToMatrix(0.0, math.pi / 2, 0.0)  # normal = base x after the rotation
    oMhole = pin.SE3(R, np.array([0.5, 0.1, 0.4]))
    n = R[:, 2]
    tip = pin.SE3(np.eye(3), oMhole.translation + 0.003 * n + np.array([0.0, 0.02, 0.0]))
    assert height_above_plate(_Hole(oMhole), tip) == pytest.approx(0.003)  # type: ignore[arg-type]


# ---- the simulator at 1e6 N/m ---------------------------------------------------------------
def _contact_and_search(k: float, seed: int) -> dict:
    """Contact and search on the simulator at stiffness k, the controller given the true
    payload; stops when the hole is found. The touch-down peak (filtered Fz in contact) and the
    search Fz RMS over the window the demo judges (pipebolt.demo.quality_metrics)."""
    from pipebolt.demo import quality_metrics

    app = load_config()
    app = sim_config_for(app, seed=seed, **{"contact": stiffness_overrides(k)["contact"]})
    rig = build_rig(app, record=True)
    give_true_payload(rig)
    cyc, sm = rig.cycle, rig.cycle.sm
    cyc.start_assembly()
    paced_step(rig)
    touch, t_end = 0.0, rig.backend.t + 60.0
    while sm.phase not in (Phase.HOLE_FOUND, Phase.DONE) and rig.backend.t < t_end:
        paced_step(rig)
        if sm.phase == Phase.CONTACT:
            touch = max(touch, float(cyc.wrench_tool[2]))
    return {
        "phase": sm.phase,
        "touch_N": touch,
        "rms_N": quality_metrics(rig)["search_fz_rms_error_N"],
        "z_scale": sm.z_scale,
    }


def test_stiff_plate_contact_and_search_hold_5_N():
    r = _contact_and_search(1e6, seed=1)
    assert r["phase"] == Phase.HOLE_FOUND
    assert r["z_scale"] > 10.0  # the touch-down estimate saw a stiff contact
    assert r["touch_N"] < 10.0  # below 2 x the 5 N set point
    assert r["rms_N"] is not None and r["rms_N"] <= 0.5


@pytest.mark.slow
def test_a_stiff_touch_down_on_the_countersink_cone_is_a_contact():
    """Seed 3 lands on the countersink's 45-degree cone: at 1e6 N/m the slowed x/y spring takes
    half the load and fz crept to 4.4 N, below 0.9 x 5 N, until contact timed out; on a stiff
    contact the touch is judged by |f|."""
    r = _contact_and_search(1e6, seed=3)
    assert r["phase"] == Phase.HOLE_FOUND
    assert r["touch_N"] < 10.0


@pytest.mark.slow
def test_the_countersink_rim_is_not_in_the_stiff_search_window():
    """Seed 2 at 1e6 N/m crosses the countersink's rim: the force goes there before the tip has
    moved 5 N / k; the RMS window ends at the rim (0.68 N with the rim in, 0.13 N without)."""
    r = _contact_and_search(1e6, seed=2)
    assert r["phase"] == Phase.HOLE_FOUND
    assert r["rms_N"] is not None and r["rms_N"] <= 0.5


@pytest.mark.slow
def test_fasten_at_1e6_clicks_without_a_force_step(make_rig):
    """Fasten mode at 1e6 N/m, seed 0: the click comes in the backspin after a re-grip. It
    used to end in force_limit (the thread's upper flank pulled the bolt down with 196 N in
    one step), and with that fixed the backspin turned on past the start before the slowed z
    had let the bolt fall the click depth (no click in 1.3 turns). Now it clicks and screws in
    with the contact force below 15 N."""
    contact = stiffness_overrides(1e6)["contact"]
    sim = {"seed": 0, "thread": {"start_phase": "random"}, "contact": contact}
    fasten = {"screw": {"mode": "fasten", "target_turns": 5.0}}
    rig = make_rig(sim=sim, controller=fasten, record=False)
    give_true_payload(rig)
    cyc, sm = rig.cycle, rig.cycle.sm
    cyc.start_assembly()
    paced_step(rig)
    rig.track_peaks = True
    t_end = rig.backend.t + 80.0
    while not sm.finished and rig.backend.t < t_end and sm.fasten.regrips < 3:
        paced_step(rig)
    assert sm.fasten.clicked, sm.reason
    names = [p["name"] for p in sm.phases()]
    assert "regrip" in names[: names.index("screw_in")]  # it clicked after a re-grip
    assert sm.result == Result.NONE and rig.peak_force < 15.0
    assert sm.thread.turned > 1.0  # screwing in

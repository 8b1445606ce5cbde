"""The headless demo: calibrate, approach, search, screw in and out (on the simulator or any
other backend), and write summary.json, telemetry.csv and wrench.png.

A summary is made of controller-side data (phases, result, forces, turns, calibration); the
simulator's ground truth (seed, true hole offset and tilt, true mass) is added when the backend
has it (`GroundTruth`)."""

from __future__ import annotations

import contextlib
import json
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from backends.sim.warmup import compile_kernels
from controller.assembly import PHASE_CODES, AssemblyStateMachine, Phase
from controller.backend import GroundTruth
from controller.calibration import CalibrationResult

from .backend_factory import make_backend, release
from .jsonsafe import json_safe
from .pacing import raise_priority
from .rig import Rig, assemble, build_rig, calibrate, load_kinematics
from .settings import AppConfig
from .telemetry import Recorder

log = logging.getLogger("pipebolt.demo")


@dataclass(frozen=True)
class RunOutcome:
    """What a run's summary is made of, captured on the control thread when the run ends."""

    app: AppConfig
    sm: AssemblyStateMachine
    t: float  # robot time at the end [s]
    peak_force: float  # the largest |force| on the tool during the assembly [N]
    peak_torque: float  # the largest |torque| [N*m]
    recorder: Recorder | None
    truth: dict | None  # the simulator's ground truth (GroundTruth.truth()); None on hardware


def capture(rig: Rig) -> RunOutcome:
    b = rig.backend
    truth = b.truth() if isinstance(b, GroundTruth) else None
    return RunOutcome(
        rig.app, rig.cycle.sm, b.t, rig.peak_force, rig.peak_torque, rig.recorder, truth
    )


def phase_rows(rec_array: np.ndarray, phase: Phase) -> np.ndarray:
    return rec_array[rec_array[:, 1] == PHASE_CODES[phase]]


def quality_metrics(rig: Rig | RunOutcome) -> dict:
    """The figures the targets are judged by, from the recorded telemetry."""
    rec = rig.recorder
    data = rec.array()
    cols = rec.columns
    fz = cols.index("fz")
    out: dict[str, float | None] = {}
    search = phase_rows(data, Phase.SEARCH)
    goal = rig.app.controller.gains.desired_wrench[2]
    search_cfg = rig.app.controller.search
    # judged while sliding on the plate: from 0.2 s after contact (transient) until the drop
    # into the hole starts: the last hold_s + 0.1 s of the phase (the drop being confirmed),
    # or earlier, from the last row at the plate level (within drop_m / 20) on: on a stiff
    # contact the slowed z slides down the countersink for longer than that, with less force
    # (B_z * its speed): the hole, not the tracking of the plate
    per_row = rig.app.controller.dt * rec.decimation
    skip = int(0.2 / per_row)
    tail = int((rig.app.controller.search.hold_s + 0.1) / per_row)
    end = len(search) - tail
    if len(search):
        axial = search[:, cols.index("axial")]
        level = np.flatnonzero(axial - np.minimum.accumulate(axial) <= 0.05 * search_cfg.drop_m)
        end = min(end, int(level[-1]) + 1)
        sm = rig.sm if isinstance(rig, RunOutcome) else rig.cycle.sm
        if sm.z_scale > 1.0:
            end = min(end, _last_on_plate(rig, search, cols))
    if end > skip + 2:
        e = search[skip:end, fz] - goal
        out["search_fz_rms_error_N"] = float(np.sqrt(np.mean(e * e)))
    else:
        out["search_fz_rms_error_N"] = None
    screw = phase_rows(data, Phase.SCREW_IN)
    if len(screw) >= 8:
        lat = np.hypot(screw[:, cols.index("fx")], screw[:, cols.index("fy")])
        q = len(lat) // 4
        first, last = float(np.mean(lat[:q])), float(np.mean(lat[-q:]))
        out["screw_in_lateral_first_quarter_N"] = first
        out["screw_in_lateral_last_quarter_N"] = last
        out["screw_in_lateral_ratio"] = last / first if first > 0 else None
    return out


def _last_on_plate(rig: Rig | RunOutcome, search: np.ndarray, cols: list[str]) -> int:
    """One past the last search row with the tip outside the countersink's rim (the simulated
    hole's truth; len(search) without it). On a stiff contact the force goes at the rim before
    the tip has moved 5 N / k (5 um at 1e6 N/m, below the plate tilt's axial wobble), so the
    axial rule keeps up to 0.1 s of the unloading in the window: the hole, not the tracking of
    the plate."""
    truth = rig.truth if isinstance(rig, RunOutcome) else _sim_truth(rig)
    if truth is None:
        return len(search)
    g = rig.app.sim.hole
    rim = g.countersink_diameter_m / 2 - g.bolt_tip_diameter_m / 2  # tip centre on the rim
    i = cols.index("x")
    oMhole = truth["oMhole"]
    p_hole = (search[:, i : i + 3] - oMhole.translation) @ oMhole.rotation  # tips, hole frame
    outside = np.flatnonzero(np.hypot(p_hole[:, 0], p_hole[:, 1]) >= rim)
    return int(outside[-1]) + 1 if len(outside) else 0


def _sim_truth(rig: Rig) -> dict | None:
    b = rig.backend
    return b.truth() if isinstance(b, GroundTruth) else None


def summarize(run: RunOutcome, wall_time_s: float, calibration: dict | None) -> dict:
    sm = run.sm
    phases = sm.phases()
    sim_time = run.t
    search_time = sm.metrics.get("search_time_s", float("nan"))
    summary = {
        "success": sm.success,
        "result": sm.result.value,
        "reason": sm.reason,
        "phases": phases,
        "search_time_s": None if math.isnan(search_time) else search_time,
        "peak_force_N": run.peak_force,
        "peak_torque_Nm": run.peak_torque,
        "turns": sm.metrics.get("turns", 0.0),
        "contact_stiffness_N_m": json_safe(sm.metrics.get("contact_stiffness_N_m")),
        "z_gain_scale": sm.z_scale,
        "tare_correction": {
            "force_N": sm.metrics.get("tare_force_N"),
            "torque_Nm": sm.metrics.get("tare_torque_Nm"),
        },
        "end_of_screwing": sm.end_reason,
        "sim_time_s": sim_time,
        "wall_time_s": wall_time_s,
        "realtime_factor": sim_time / wall_time_s if wall_time_s > 0 else None,
        "located_hole_mm": None
        if sm.located_hole_task is None
        else [1e3 * v for v in sm.located_hole_task],
        "calibration": calibration,
    }
    if run.truth is not None:
        summary.update(simulated_truth(run.app, run.truth))
    summary.update(quality_metrics(run))
    if sm.cfg.screw.mode == "fasten":
        summary.update(fasten_summary(sm, run.truth))
    return summary


def fasten_summary(sm: AssemblyStateMachine, truth: dict | None) -> dict:
    """Fasten mode (issue 11): the re-grips, how far it turned back to the click, the turns
    engaged; with a simulated cell, where the thread really started."""
    backspin = sm.metrics.get("thread_start_backspin_deg", float("nan"))
    out = {
        "screw_mode": "fasten",
        "regrips": int(sm.metrics.get("regrips", 0)),
        "thread_start_backspin_deg": None if math.isnan(backspin) else backspin,
        "engaged_turns": sm.metrics.get("engaged_turns", 0.0),
        # where the bolt is at the end (docs/fastening.md): let go of in the hole, or held
        "bolt_left_in_hole": sm.metrics.get("bolt_left_in_hole") == 1.0,
        "backed_out_turns": sm.metrics.get("backed_out_turns", 0.0),
        "back_out_failure": sm.fasten.back_out_failure,
    }
    if truth is not None and "thread_start_phase_rad" in truth:
        out["thread_start_phase_deg"] = math.degrees(truth["thread_start_phase_rad"])
    return out


def simulated_truth(app: AppConfig, truth: dict) -> dict:
    """The simulated cell behind a run: its seed, true hole offset and tilt, cross-threading."""
    return {
        "seed": app.sim.seed,
        "hole_offset_mm": [1e3 * v for v in truth["hole_offset_m"]],
        "hole_tilt_deg": math.degrees(truth["hole_tilt_rad"]),
        "cross_threaded_in_sim": truth["cross_threaded"],
    }


def run_demo(
    app: AppConfig,
    out_dir: Path | None,
    progress=None,
    *,
    backend: str = "sim",
    backend_opts: dict | None = None,
) -> dict:
    """Run one calibrated assembly on `backend` (make_backend's kind and opts); write the
    three files into out_dir if given.

    wall_time_s runs from building the rig to the end of the assembly: like the imports, the
    one-off loading of the simulator's compiled kernels (numba's on-disk cache, ~0.2 s) and a
    hardware backend's bring-up are done before it starts."""
    if backend == "sim":
        compile_kernels()
        return _run_demo(app, out_dir, progress)
    kin = load_kinematics(app)
    made = make_backend(app, backend, kin=kin, **(backend_opts or {}))
    # a real-time backend exchanges its frames in this thread: SCHED_FIFO where allowed, as
    # the controller's loop thread (pipebolt.session) asks for
    log.info("%s backend: loop at %s", made.name, raise_priority(made.realtime))
    try:
        return _run_demo(app, out_dir, progress, kin, made)
    finally:
        release(made)
        if made.realtime and hasattr(os, "sched_setscheduler"):
            with contextlib.suppress(OSError):
                os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def _run_demo(app, out_dir, progress, kin=None, backend=None) -> dict:
    wall0 = time.perf_counter()
    rig = build_rig(app, kin=kin, backend=backend)
    calibration = None
    if rig.cycle.calibration_poses is not None:
        calibrate(rig, progress)
        cal = rig.cycle.calibration
        if cal is not None and cal.result is not None:
            calibration = calibration_summary(cal.result)
            if isinstance(rig.backend, GroundTruth):
                calibration["true_mass_kg"] = rig.backend.truth()["payload"].mass_kg
        else:
            calibration = {"error": rig.cycle.fault}
    assemble(rig, progress)
    summary = summarize(capture(rig), time.perf_counter() - wall0, calibration)
    bus_stats = getattr(rig.backend, "bus_stats", None)  # a fieldbus backend's counters
    if bus_stats is not None:
        summary["bus"] = bus_stats()
    if out_dir is not None:
        write_outputs(rig, summary, Path(out_dir))
    return summary


def calibration_summary(r: CalibrationResult) -> dict:
    """The identified payload and the fit's residuals, as a run's summary keeps them."""
    return {
        **r.params.to_dict(),
        "residual_rms": {"force_N": r.residual_rms_force_N, "torque_Nm": r.residual_rms_torque_Nm},
    }


def write_outputs(rig: Rig, summary: dict, out: Path) -> None:
    from .calibrate_cmd import write_samples_csv
    from .plots import wrench_figure

    out.mkdir(parents=True, exist_ok=True)
    (out / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
    cal = rig.cycle.calibration
    if cal is not None and cal.means:
        # the averaged samples of the calibration motion: `pipebolt calibrate --from-csv` input
        write_samples_csv(out / "calibration.csv", np.array(cal.rots), np.array(cal.means))
    rig.recorder.write_csv(out / "telemetry.csv")
    data = rig.recorder.array()
    cols = rig.recorder.columns
    t0 = summary["phases"][0]["t_start"] if summary["phases"] else 0.0
    sel = data[:, 0] >= t0 - 0.5
    i = cols.index("fx")
    title = f"pipebolt demo: {summary['result']}"
    if "hole_offset_mm" in summary:  # a simulated cell
        x, y = summary["hole_offset_mm"]
        title = (
            f"pipebolt demo, seed {summary['seed']}: {summary['result']} "
            f"(hole offset {x:.1f}, {y:.1f} mm, tilt {summary['hole_tilt_deg']:.2f} deg)"
        )
    wrench_figure(data[sel, 0], data[sel, i : i + 6], summary["phases"], out / "wrench.png", title)

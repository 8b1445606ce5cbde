"""The headless demo end to end, through the real CLI entry point, and the calibrate-by-motion
path it uses."""

from __future__ import annotations

import csv
import json

import pytest
from helpers import NOMINAL_PHASES

from pipebolt.cli import main

pytestmark = pytest.mark.slow

SUMMARY_KEYS = {
    "success",
    "result",
    "phases",
    "search_time_s",
    "peak_force_N",
    "peak_torque_Nm",
    "turns",
    "sim_time_s",
    "wall_time_s",
}


def test_headless_demo_writes_summary_telemetry_and_plot(tmp_path, capsys):
    out = tmp_path / "demo"
    code = main(["demo", "--headless", "--seed", "3", "--hole-offset", "4,-2.5", "--out", str(out)])
    assert code == 0
    # stderr is no terminal here: the progress is one info line per phase, stdout only the JSON
    printed = capsys.readouterr()
    assert printed.out.startswith("{") and "INFO" not in printed.out
    logged = [line.split()[5] for line in printed.err.splitlines() if " t=" in line]
    assert all(line.startswith("INFO pipebolt.demo: t=") for line in printed.err.splitlines())
    assert logged[0] == "calibrate" and {"search", "screw_in", "retract"} <= set(logged)
    assert logged == [p for p in ["calibrate", *NOMINAL_PHASES] if p in logged]  # in order, once
    s = json.loads((out / "summary.json").read_text())
    assert set(s) >= SUMMARY_KEYS
    assert s["success"] is True and s["result"] == "ok"
    assert [p["name"] for p in s["phases"]] == NOMINAL_PHASES
    assert all(p["t_end"] >= p["t_start"] for p in s["phases"])
    assert s["hole_offset_mm"][:2] == pytest.approx([4.0, -2.5])
    assert s["turns"] == pytest.approx(1.0, abs=0.02)
    assert 0 < s["search_time_s"] < 60
    assert 4.5 < s["peak_force_N"] < 40
    assert s["sim_time_s"] > s["wall_time_s"]
    # calibration by motion identified the simulated tool within 1 %
    cal = s["calibration"]
    assert cal["mass_kg"] == pytest.approx(cal["true_mass_kg"], rel=0.01)
    # the targets of the issue
    assert s["search_fz_rms_error_N"] <= 0.5
    assert s["screw_in_lateral_ratio"] <= 0.4
    with open(out / "telemetry.csv") as fh:
        rows = list(csv.DictReader(fh))
    for col in ("t", "phase", "fx", "fy", "fz", "tx", "ty", "tz", "x", "y", "z"):
        assert col in rows[0]
    assert {r["phase"] for r in rows} >= set(NOMINAL_PHASES) - {"done"}
    search = [float(r["fz"]) for r in rows if r["phase"] == "search"]
    assert abs(sum(search) / len(search) - 5.0) < 0.5
    # the calibration samples it recorded identify the same payload through the calibrate command
    assert (
        main(
            [
                "calibrate",
                "--from-csv",
                str(out / "calibration.csv"),
                "--method",
                "lstsq",
                "--estimate-gravity-dir",
                "--json",
                str(out / "cal.json"),
            ]
        )
        == 0
    )
    again = json.loads((out / "cal.json").read_text())
    assert again["mass_kg"] == pytest.approx(cal["mass_kg"], rel=1e-6)
    png = (out / "wrench.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 20000


def test_demo_rejects_a_malformed_offset(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["demo", "--headless", "--hole-offset", "4"])
    assert exc.value.code == 2
    assert "two numbers in mm" in capsys.readouterr().err

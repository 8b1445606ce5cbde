"""`pipebolt calibrate` end to end: good CSV -> JSON, every bad file -> exit 2, nothing written."""

import argparse
import csv
import dataclasses
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pinocchio as pin
import pytest

from controller.calibration import six_point_orientations, spread_orientations, synthetic_samples
from controller.errors import CalibrationError
from controller.gravity import PayloadParams
from pipebolt import REPO_ROOT, calibrate_cmd
from pipebolt.calibrate_cmd import read_samples_csv, write_samples_csv
from pipebolt.logs import configure

PARAMS = PayloadParams(1.2, (0.002, -0.003, 0.045), (1.5, -2.0, 3.0), (0.05, -0.03, 0.02))
KEYS = {"mass_kg", "com_m", "force_bias_N", "torque_bias_Nm", "residual_rms", "method", "n_poses"}


def run_calibrate(argv: list[str]) -> int:
    """The calibrate subcommand alone, so other subcommands' state cannot break these tests;
    logging set up as cli.main does (its messages go to stderr)."""
    parser = argparse.ArgumentParser(prog="pipebolt")
    calibrate_cmd.register(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(["calibrate", *argv])
    configure()
    return args.func(args)


def samples(n: int = 12, seed: int = 0, params: PayloadParams = PARAMS, noise=(0.03, 0.001)):
    rng = np.random.default_rng(seed)
    rots = spread_orientations(n, rng, params.gravity_dir_base)
    return rots, synthetic_samples(rots, params, *noise, rng)


def write_rows(path: Path, header: list[str], rows: list[list[str]]) -> Path:
    with open(path, "w", newline="") as f:
        csv.writer(f).writerows([header, *rows])
    return path


def good_rows(n: int = 12) -> tuple[list[str], list[list[str]]]:
    rots, raw = samples(n)
    rows = []
    for R, wrench in zip(rots, raw, strict=True):
        x, y, z, w = pin.Quaternion(R).coeffs()
        rows.append([repr(float(v)) for v in (w, x, y, z, *wrench)])
    return list(calibrate_cmd.COLUMNS), rows


def test_round_trip_of_samples_csv(tmp_path):
    rots, raw = samples()
    write_samples_csv(tmp_path / "s.csv", rots, raw)
    rots2, raw2 = read_samples_csv(tmp_path / "s.csv")
    np.testing.assert_allclose(rots2, rots, atol=1e-12)
    np.testing.assert_array_equal(raw2, raw)


def test_good_csv_with_shuffled_and_extra_columns(tmp_path, capsys):
    header, rows = good_rows()
    order = [7, 0, 9, 3, 1, 8, 2, 5, 4, 6]
    path = write_rows(
        tmp_path / "s.csv",
        ["t", *[header[i] for i in order]],
        [[f"{k * 0.5}", *[row[i] for i in order]] for k, row in enumerate(rows)],
    )
    out = tmp_path / "result.json"
    assert run_calibrate(["--from-csv", str(path), "--json", str(out)]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed == json.loads(out.read_text())
    assert printed.keys() >= KEYS
    assert printed["method"] == "lstsq" and printed["n_poses"] == 12
    assert printed["mass_kg"] == pytest.approx(1.2, rel=0.01)
    np.testing.assert_allclose(printed["com_m"], PARAMS.com_m, atol=1e-3)
    np.testing.assert_allclose(printed["force_bias_N"], PARAMS.force_bias_N, atol=0.05)
    np.testing.assert_allclose(printed["torque_bias_Nm"], PARAMS.torque_bias_Nm, atol=0.005)
    assert set(printed["residual_rms"]) == {"force_N", "torque_Nm"}
    assert 0 < printed["residual_rms"]["force_N"] < 0.1


def test_six_point_csv(tmp_path, capsys):
    rots = six_point_orientations(np.random.default_rng(1))
    write_samples_csv(tmp_path / "six.csv", rots, synthetic_samples(rots, PARAMS, 0, 0, None))
    assert run_calibrate(["--from-csv", str(tmp_path / "six.csv"), "--method", "six-point"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["method"] == "six-point"
    assert printed["mass_kg"] == pytest.approx(1.2, rel=1e-9)


def test_estimate_gravity_dir(tmp_path, capsys):
    tilted = dataclasses.replace(PARAMS, gravity_dir_base=(0.0, np.sin(0.087), -np.cos(0.087)))
    write_samples_csv(tmp_path / "s.csv", *samples(params=tilted))
    assert run_calibrate(["--from-csv", str(tmp_path / "s.csv"), "--estimate-gravity-dir"]) == 0
    printed = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(printed["gravity_dir_base"], tilted.gravity_dir_base, atol=3e-3)


def test_installed_cli_end_to_end(tmp_path):
    write_samples_csv(tmp_path / "s.csv", *samples())
    out = tmp_path / "r.json"
    cmd = [sys.executable, "-m", "pipebolt.cli", "calibrate", "--from-csv", str(tmp_path / "s.csv")]
    proc = subprocess.run([*cmd, "--json", str(out)], capture_output=True, text=True, cwd=REPO_ROOT)
    assert proc.returncode == 0, proc.stderr
    assert json.loads(proc.stdout)["mass_kg"] == pytest.approx(1.2, rel=0.01)
    assert out.exists()
    bad = subprocess.run(
        [sys.executable, "-m", "pipebolt.cli", "calibrate", "--from-csv", str(tmp_path / "no.csv")],
        capture_output=True,
        text=True,
        cwd=REPO_ROOT,
    )
    assert bad.returncode == 2 and "cannot read" in bad.stderr and bad.stdout == ""


def _bad_files(tmp_path: Path) -> dict[str, tuple[Path, list[str], str]]:
    """name -> (csv path, extra argv, expected text in the message)."""
    header, rows = good_rows()
    cases: dict[str, tuple[Path, list[str], str]] = {}

    def case(name, h, r, argv=(), expect=""):
        cases[name] = (write_rows(tmp_path / f"{name}.csv", h, r), list(argv), expect)

    cases["missing-file"] = (tmp_path / "nope.csv", [], "cannot read")
    case(
        "missing-column",
        [c for c in header if c != "fy"],
        [r[:5] + r[6:] for r in rows],
        expect="lacks column(s) fy",
    )
    bad = [list(r) for r in rows]
    bad[2][4] = "abc"
    case("non-numeric", header, bad, expect="data row 3 (line 4), column 'fx': 'abc'")
    bad = [list(r) for r in rows]
    bad[5][9] = "nan"
    case("nan", header, bad, expect="data row 6 (line 7), column 'tz'")
    bad = [list(r) for r in rows]
    bad[1][0] = repr(float(bad[1][0]) + 0.01)
    case("quaternion-norm", header, bad, expect="data row 2 (line 3): quaternion")
    bad = [list(r) for r in rows]
    bad[3] = bad[3][:-1]
    case("ragged", header, bad, expect="data row 4 (line 5): has 9 fields")
    case("too-few", header, rows[:2], expect="at least 3")
    case("header-only", header, [], expect="no data rows")
    case("degenerate", header, [rows[0]] * 12, expect="condition number")
    case("six-point-count", header, rows[:7], ["--method", "six-point"], "exactly 6 poses")
    six = six_point_orientations()
    path = tmp_path / "six-order.csv"
    write_samples_csv(path, six[[0, 1, 2, 3, 5, 4]], synthetic_samples(six, PARAMS, 0, 0, None))
    cases["six-point-order"] = (path, ["--method", "six-point"], "row 5: expected pose 5")
    (tmp_path / "empty.csv").write_text("")
    cases["empty"] = (tmp_path / "empty.csv", [], "is empty")
    return cases


BAD_CASES = [
    "missing-file", "missing-column", "non-numeric", "nan", "quaternion-norm", "ragged", "too-few",
    "header-only", "degenerate", "six-point-count", "six-point-order", "empty",
]  # fmt: skip


@pytest.mark.parametrize("name", BAD_CASES)
def test_bad_file_exits_2_names_the_problem_and_writes_nothing(name, tmp_path, capsys):
    path, argv, expect = _bad_files(tmp_path)[name]
    out = tmp_path / "out.json"
    assert run_calibrate(["--from-csv", str(path), "--json", str(out), *argv]) == 2
    captured = capsys.readouterr()
    assert expect in captured.err
    assert captured.out == ""
    assert not out.exists()


FORMAT_CASES = ["missing-file", "missing-column", "non-numeric", "nan", "quaternion-norm", "ragged",
                "header-only", "empty"]  # fmt: skip


@pytest.mark.parametrize("name", FORMAT_CASES)
def test_read_samples_csv_rejects_malformed_files(name, tmp_path):
    path, _, expect = _bad_files(tmp_path)[name]
    with pytest.raises(CalibrationError) as info:
        read_samples_csv(path)
    assert expect in str(info.value)


def test_estimate_gravity_dir_needs_lstsq(tmp_path, capsys):
    write_samples_csv(tmp_path / "s.csv", *samples())
    argv = [
        "--from-csv",
        str(tmp_path / "s.csv"),
        "--method",
        "six-point",
        "--estimate-gravity-dir",
    ]
    assert run_calibrate(argv) == 2
    assert "needs --method lstsq" in capsys.readouterr().err

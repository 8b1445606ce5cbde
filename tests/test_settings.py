"""Loading config/*.toml: every bad value, unknown key or cross-field problem fails at load time
with the file, the field, the value and what is allowed, and the CLI exits 2 without a
traceback."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from controller.errors import ConfigError
from pipebolt.cli import main
from pipebolt.settings import load_config

REPO = Path(__file__).resolve().parent.parent

BAD = [
    (
        "[controller.gains]\ndamping = [-400.0, 400.0, 400.0, 0.5, 0.5, 0.1]\n",
        "controller.gains.damping[0] (x) = -400.0 N*s/m: must be finite and > 0",
    ),
    (
        "[controller.gains]\nstiffness = [5000.0, 5000.0, 5000.0, 20.0, -1, 20.0]\n",
        "controller.gains.stiffness[4] (ry) = -1.0 N*m/rad: must be finite and >= 0",
    ),
    (
        "[controller.gains]\ndamping = [4000.0, 400.0, 400.0, 0.5, 0.5, 0.1]\n",  # unstable at dt
        "controller.gains.damping[0] (x) = 4000 N*s/m is unstable with mass[0] = 2 kg",
    ),
    (
        "[controller.gains]\nfilter_cutoff_hz = 900.0\n",
        "controller.gains.filter_cutoff_hz: cutoff_hz = 900.0 Hz is out of range at dt = 0.001 s",
    ),
    (
        "[controller.search]\npitch_m = 0.01\n",  # too coarse for the 1.6 mm capture radius
        "controller.search.pitch_m = 0.01: spiral pitch 10 mm can step over the hole",
    ),
    (
        "[controller.search]\npitch_m = -0.001\n",
        "controller.search.pitch_m = -0.001: Input should be greater than 0",
    ),
    (
        "[controller.gainz]\nmass = 1\n",
        "controller.gainz: unknown key; allowed here: dt, robot, gains, task,",
    ),
    ("[sim]\nseeed = 3\n", "sim.seeed: unknown key; allowed here: seed, servo, sensor,"),
    ('[controller]\ndt = "fast"\n', "controller.dt = 'fast': Input should be a valid number"),
    (
        "[controller.task]\nhole_normal_base = [0.0, 0.0, 0.0]\n",
        "controller.task.hole_normal_base = [0.0, 0.0, 0.0]: the zero vector has no direction",
    ),
]


@pytest.mark.parametrize(("text", "line"), BAD)
def test_load_config_names_file_field_value_and_range(tmp_path, text, line):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    head, *lines = str(exc.value).split("\n  ")
    assert head == f"{path}: invalid configuration:"
    assert len(lines) == 1 and lines[0].startswith(line), lines


def test_every_problem_is_listed(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text("[controller.gains]\nmass = [2.0, 2.0]\n[controller.search]\nhold_s = 0\n")
    with pytest.raises(ConfigError) as exc:
        load_config(path)
    lines = str(exc.value).split("\n  ")[1:]
    assert [ln.split(" = ")[0] for ln in lines] == [
        "controller.gains.mass",
        "controller.search.hold_s",
    ]


def test_the_shipped_config_passes_every_check():
    assert load_config().controller.gains.mass[0] > 0


@pytest.mark.parametrize(("text", "line"), [BAD[0], BAD[2], BAD[4]])
def test_demo_exits_2_with_the_message(tmp_path, capsys, text, line):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    code = main(["demo", "--headless", "--config", str(path), "--out", str(tmp_path / "out")])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith(f"ERROR pipebolt.demo: {path}: invalid configuration:\n  {line}"), err
    assert not (tmp_path / "out").exists()


def test_cli_process_prints_no_traceback(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(BAD[4][0])
    for command in (["demo", "--headless"], ["campaign", "--trials", "1"]):
        out = subprocess.run(
            [sys.executable, "-m", "pipebolt.cli", *command, "--config", str(path)],
            capture_output=True,
            text=True,
            cwd=tmp_path,
            timeout=120,
        )
        assert out.returncode == 2, out
        assert "Traceback" not in out.stderr
        assert f"{path}: invalid configuration:\n  {BAD[4][1]}" in out.stderr

"""The controller's configuration schema: the gain bounds live in GainsConfig's types, and
partial gain changes are validated against them with messages that name the axis."""

from __future__ import annotations

import math

import pytest

from controller.admittance import AdmittanceGains
from controller.axes import AXES, Bound
from controller.config import ControllerConfig, GainsConfig
from controller.config_checks import problems
from controller.errors import ConfigError
from pipebolt.settings import with_updates

GOOD = GainsConfig()


def test_every_gain_field_has_a_bound_with_units():
    bounds = GainsConfig.bounds()
    assert list(bounds) == list(GainsConfig.model_fields)
    assert [(b.size, b.gt, b.ge) for b in bounds.values()] == [
        (6, 0.0, None),  # mass
        (6, 0.0, None),  # damping
        (6, None, 0.0),  # stiffness
        (6, None, None),  # desired_wrench: any finite value
        (1, 0.0, None),  # filter_cutoff_hz
    ]
    assert bounds["damping"].units == ("N*s/m", "N*m*s/rad")


@pytest.mark.parametrize(
    ("changes", "field", "message"),
    [
        (
            {"mass": [2, 2, -1, 0.01, 0.01, 0.002]},
            "mass",
            "mass[2] (z) = -1.0 kg: must be finite and > 0",
        ),
        (
            {"damping": [1, 1, 1, 1, 1, 0]},
            "damping",
            "damping[5] (rz) = 0.0 N*m*s/rad: must be finite and > 0",
        ),
        (
            {"stiffness": [0, 0, 0, -0.5, 0, 0]},
            "stiffness",
            "stiffness[3] (rx) = -0.5 N*m/rad: must be finite and >= 0",
        ),
        (
            {"desired_wrench": [0, math.inf, 0, 0, 0, 0]},
            "desired_wrench",
            "desired_wrench[1] (y) = inf N: must be finite",
        ),
        (
            {"filter_cutoff_hz": -3},
            "filter_cutoff_hz",
            "filter_cutoff_hz = -3.0 Hz: must be finite and > 0",
        ),
        (
            {"mass": [1.0] * 5},
            "mass",
            "mass = [1.0, 1.0, 1.0, 1.0, 1.0]: List should have at least 6 items",
        ),
        ({"mass": ["a"] + [1.0] * 5}, "mass.0", "mass.0 = 'a': Input should be a valid number"),
        (
            {"inertia": [1.0] * 6},
            "inertia",
            "unknown gain 'inertia'; gains are: mass, damping, stiffness",
        ),
        ({}, "", "give any of mass, damping"),
    ],
)
def test_with_changes_names_field_value_and_range(changes, field, message):
    with pytest.raises(ConfigError) as exc:
        GOOD.with_changes(changes)
    assert exc.value.field == field
    assert str(exc.value).startswith(message), str(exc.value)


def test_with_changes_merges_and_keeps_the_rest():
    damping = [300.0, 300.0, 300.0, 0.4, 0.4, 0.08]
    new = GOOD.with_changes({"damping": damping, "filter_cutoff_hz": 20})
    assert new.damping == damping and new.filter_cutoff_hz == 20.0
    assert new.mass == GOOD.mass and new.stiffness == GOOD.stiffness
    assert GOOD.damping != damping  # frozen: the original is unchanged


def test_a_config_file_value_out_of_bounds_fails_validation():
    with pytest.raises(ValueError, match=r"damping\[0\] \(x\) = -400.0 N\*s/m"):
        GainsConfig.model_validate({"damping": [-400.0, 400, 400, 0.5, 0.5, 0.1]})


def test_admittance_gains_use_the_same_bounds():
    ok = [1.0] * 6
    for field, bad in (("mass", 0.0), ("damping", -1.0), ("stiffness", -1.0)):
        values = dict(mass=ok, damping=ok, stiffness=ok)
        values[field] = [1.0, 1.0, 1.0, 1.0, bad, 1.0]
        with pytest.raises(ConfigError) as exc:
            AdmittanceGains(**values)
        assert str(exc.value).startswith(f"{field}[4] (ry) = {bad} ")
        assert str(exc.value).endswith(GainsConfig.bounds()[field].allowed)
    AdmittanceGains(ok, ok, [0.0] * 6)  # zero stiffness: force control


def test_bound_scalar_and_vector():
    b = Bound(("N", "N*m"), ge=0.0)
    b.check("w", [0.0] * 6)
    with pytest.raises(ConfigError, match=r"w\[5\] \(rz\) = nan N\*m"):
        b.check("w", [0.0] * 5 + [math.nan])
    assert AXES[5] == "rz"
    hz = Bound(("Hz",), gt=1.0)
    assert hz.as_dict() == {
        "size": 1,
        "units": ["Hz"],
        "gt": 1.0,
        "ge": None,
        "allowed": "finite and > 1",
    }
    with pytest.raises(ConfigError, match=r"f = 1\.0 Hz: must be finite and > 1"):
        hz.check("f", 1.0)


def test_cross_field_problems():
    assert problems(ControllerConfig()) == []
    bad = with_updates(
        ControllerConfig(),
        {
            "gains": {"damping": [5000.0] * 3 + [0.5] * 3, "filter_cutoff_hz": 600.0},
            "search": {"pitch_m": 0.004},
        },
    )
    found = problems(bad)
    assert len(found) == 3, found
    assert found[0].startswith("gains.damping[0] (x) = 5000 N*s/m is unstable")
    assert found[1].startswith("gains.filter_cutoff_hz: ") and "500 Hz" in found[1]
    assert found[2].startswith("search.pitch_m = 0.004: spiral pitch 4 mm can step over")

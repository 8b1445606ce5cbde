"""Start arguments: validated with errors that name the argument and what is allowed, turned
into the next simulated cell, and refused on a hardware backend."""

from __future__ import annotations

import pytest

from pipebolt.refusals import Rejected
from pipebolt.start_args import START_ARGS, parse_start_args, run_config


@pytest.mark.parametrize(
    ("args", "field", "text"),
    [
        ({"speed": 3}, "speed", "unknown start argument 'speed'; allowed: seed, hole_offset_mm"),
        ({"seed": -1}, "seed", "greater than or equal to 0"),
        ({"seed": 2.5}, "seed", "valid integer"),
        ({"fault": "melt"}, "fault", "'cross_thread', 'jam', 'no_hole', 'sensor_stale'"),
        ({"fault_at": "later"}, "fault_at", "'start', 'approach', 'contact', 'search'"),
        ({"fault_delay_s": -0.1}, "fault_delay_s", "greater than or equal to 0"),
        ({"hole_offset_mm": [1.0]}, "hole_offset_mm", "x, y [mm]"),
        ({"hole_offset_mm": [1.0, float("nan")]}, "hole_offset_mm", "finite"),
        ({"tilt_deg": 11}, "tilt_deg", "less than or equal to 10"),
        ({"tilt_deg": -1}, "tilt_deg", "greater than or equal to 0"),
    ],
)
def test_bad_arguments_are_rejected_by_name(args, field, text):
    with pytest.raises(Rejected) as exc:
        parse_start_args(args)
    assert exc.value.field == field and exc.value.status == 422
    assert text in str(exc.value)


def test_arguments_make_the_next_simulated_cell(app):
    start = parse_start_args({"hole_offset_mm": [7, "-1.5"], "tilt_deg": 2.5, "fault": "jam"})
    run_app, seed = run_config(app, start, backend="sim", next_seed=12)
    u = run_app.sim.uncertainty
    assert seed == 12 and run_app.sim.seed == 12
    assert u.hole_offset_m == pytest.approx([7e-3, -1.5e-3, 0.0]) and u.tilt_deg == 2.5
    assert run_app.sim.faults.jam and not run_app.sim.faults.cross_thread
    assert run_app.controller == app.controller
    _, seed = run_config(
        app, parse_start_args({"seed": 4, "fault": ""}), backend="sim", next_seed=1
    )
    assert seed == 4


@pytest.mark.parametrize("name", START_ARGS)
def test_simulator_arguments_are_refused_on_hardware(app, name):
    value = {"seed": 1, "hole_offset_mm": [1, 2], "tilt_deg": 1.0, "fault": "jam"}
    value |= {"fault_at": "contact", "fault_delay_s": 0.1}
    with pytest.raises(Rejected) as exc:
        run_config(app, parse_start_args({name: value[name]}), backend="ethercat", next_seed=1)
    assert exc.value.field == name and "argument of the simulator" in str(exc.value)
    run_app, seed = run_config(app, parse_start_args({}), backend="ethercat", next_seed=1)
    assert run_app is app and seed is None

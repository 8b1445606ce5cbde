"""The Fig. 11-style plot's fasten-mode marks (pipebolt/plots.py): the click and the re-grips."""

from __future__ import annotations

from pipebolt.plots import phase_marks


def _ph(name, a, b):
    return {"name": name, "t_start": a, "t_end": b}


def test_the_click_and_each_regrip_are_marked():
    phases = [_ph("hole_found", 0, 1), _ph("backspin", 1, 2), _ph("regrip", 2, 7),
              _ph("backspin", 7, 9), _ph("screw_in", 9, 15), _ph("regrip", 15, 20),
              _ph("screw_in", 20, 25), _ph("release", 25, 26)]  # fmt: skip
    marks = phase_marks(phases)
    assert (9, "click", "tab:green") in marks
    assert [m[:2] for m in marks if m[1].startswith("regrip")] == [
        (2, "regrip 1"),
        (15, "regrip 2"),
    ]


def test_one_turn_mode_has_no_marks():
    phases = [_ph("hole_found", 0, 1), _ph("screw_in", 1, 8), _ph("end_of_screwing", 8, 9)]
    assert phase_marks(phases) == []

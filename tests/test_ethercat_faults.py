"""The per-cycle fault checks: each names its cause with the numbers, or returns ""."""

from backends.ethercat.axia80 import StaleDetector
from backends.ethercat.faults import drive_cause, sensor_cause, wkc_cause

PER_RAD = 2**20 * 101 / (2 * 3.141592653589793)


def test_drive_in_operation_enabled_is_fine():
    assert drive_cause("a1", 0x1637, 0, 1000, PER_RAD, 0.05) == ""


def test_drive_fault_names_the_code():
    assert drive_cause("a3", 0x0218, 0x2310, 0, PER_RAD, 0.05) == (
        "drive a3 fault: 0x603F = 0x2310 continuous over-current (statusword 0x0218)"
    )
    assert "0x603F = 0x8611 following error" in drive_cause("a3", 0x020F, 0x8611, 0, PER_RAD, 1)


def test_drive_leaving_operation_enabled():
    assert drive_cause("a2", 0x0217, 0, 0, PER_RAD, 0.05) == (
        "drive a2 left operation enabled: quick stop active (statusword 0x0217)"
    )


def test_following_error_bound_on_the_joint_side():
    counts = round(0.051 * PER_RAD)
    assert drive_cause("a2", 0x1637, 0, -counts, PER_RAD, 0.05).startswith(
        f"joint a2 following error 0.0510000 rad > 0.05 rad (0x60F4 = {-counts} counts)"
    )
    assert drive_cause("a2", 0x1637, 0, round(0.049 * PER_RAD), PER_RAD, 0.05) == ""


def test_sensor_causes():
    s = StaleDetector(2)
    assert sensor_cause(0, s, 5) == ""
    assert (
        sensor_cause(0x40000000, s, 5) == "force sensor status 0x40000000 (sensing range exceeded)"
    )
    for _ in range(3):
        s.update(7)
    assert (
        sensor_cause(0, s, 7) == "force sensor data stale: sample counter 7 unchanged for 2 cycles"
    )


def test_wkc_tolerance_and_slave_out_of_op():
    assert wkc_cause(18, 21, 2, 3, []) == ""
    assert wkc_cause(18, 21, 3, 3, []) == (
        "working counter 18 < 21 for 3 cycles (a slave skips its process data)"
    )
    assert wkc_cause(-1, 21, 3, 3, []) == "no process-data frame came back for 3 cycles"
    report = ["position 5 ('RGM Joint Module'): SAFE-OP+ERROR, AL status 0x001B (...)"]
    assert wkc_cause(19, 21, 1, 3, report).startswith(
        "working counter 19 < 21: slave left OP: position 5"
    )

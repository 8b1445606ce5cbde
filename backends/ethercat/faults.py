"""The fault checks of one cycle (issue 8 item 3), as pure functions of the decoded inputs:
each returns the cause, with its numbers, or "" when all is well."""

from __future__ import annotations

from .axia80 import StaleDetector, describe_status, status_is_error
from .cia402 import State, decode_state, is_fault
from .error_codes import describe_error_code


def drive_cause(
    name: str, statusword: int, error_code: int, following_error: int, counts_per_rad: float,
    bound_rad: float,
) -> str:  # fmt: skip
    """A drive that faulted or left operation enabled, or a following error beyond the bound
    (0x60F4 in motor counts; the bound on the joint side [rad])."""
    state = decode_state(statusword)
    if state != State.OPERATION_ENABLED:
        if is_fault(statusword):
            return (
                f"drive {name} fault: 0x603F = {describe_error_code(error_code)} "
                f"(statusword 0x{statusword:04X})"
            )
        return f"drive {name} left operation enabled: {state.value} (statusword 0x{statusword:04X})"
    ferr = abs(following_error) / counts_per_rad
    if ferr > bound_rad:
        return (
            f"joint {name} following error {ferr:.7f} rad > {bound_rad:g} rad "
            f"(0x60F4 = {following_error} counts)"
        )
    return ""


def sensor_cause(status: int, stale: StaleDetector, counter: int) -> str:
    if status_is_error(status):
        return f"force sensor status {describe_status(status)}"
    if stale.stale:
        return (
            f"force sensor data stale: sample counter {counter} unchanged for "
            f"{stale.unchanged} cycles"
        )
    return ""


def wkc_cause(wkc: int, expected: int, bad_cycles: int, limit: int, report: list[str]) -> str:
    """A short or missing frame: a slave out of OP (`report`, from its AL status registers) is
    a fault at once; otherwise after `limit` bad cycles in a row."""
    if report:
        return f"working counter {wkc} < {expected}: slave left OP: " + "; ".join(report)
    if bad_cycles < limit:
        return ""
    if wkc < 0:
        return f"no process-data frame came back for {bad_cycles} cycles"
    return (
        f"working counter {wkc} < {expected} for {bad_cycles} cycles "
        "(a slave skips its process data)"
    )


def gripper_cause(
    commanded_closed: bool, sensor_closed: bool, since_s: float, timeout_s: float
) -> str:
    """The closed sensor still disagrees with the gripper command `since_s` after it was
    given: past `timeout_s` the gripper is stuck (or its sensor or air supply failed)."""
    if sensor_closed == commanded_closed or since_s < timeout_s:
        return ""
    want, got = ("closed", "open") if commanded_closed else ("open", "closed")
    return (
        f"gripper commanded {want} {since_s:.3f} s ago but its closed sensor still reads {got} "
        f"(limit follow_timeout_s = {timeout_s:g} s): stuck jaws, no air, or a broken sensor"
    )

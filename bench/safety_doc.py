"""docs/safety.md from the fault matrix's rows and their measured figures (bench_faults.py)."""

from __future__ import annotations

import platform
from datetime import UTC, datetime

HEADER = """# Safety: the fault matrix

Every fault of issue 9's matrix is injected, detected and brought to a safe state, with its
run record checked. This file is written by `{command}` (root for the virtual-bus rows);
the same rows are the tests of `tests/test_fault_matrix.py` (the row registry,
`tests/fault_matrix.py`, is what both run). Measured {when} on {host}.

## The safe states, and why

| safe state | when | what the arm does |
|---|---|---|
| **hold** | the sensor, a drive or the loop cannot be trusted: stale, non-finite or saturated F/T reading, a backend fault, a drive that does not follow, a loop stall | the last joint command is kept (position hold; on EtherCAT the drives also get the configured fault reaction, quick stop); the run ends with the result code (`sensor_fault`, `tracking_error`, `loop_stall`; a backend fault by what failed: `sensor_fault`, `drive_fault`, `bus_fault`, `gripper_fault`) and the session enters `fault` until an operator resets |
| **abort-retract** | a real force or torque above its cap, a timeout, a failed task (hole not found, cross-thread, jam) | the state machine backs the bolt out of the thread if it is in, then retracts along the hole axis, compliant laterally; the run is filed with its result code. Fasten mode (a gripper, several turns in): the bolt is turned out by re-gripping or let go of before the arm retracts, never pulled out gripped (docs/fastening.md, the abort table) |
| **stop** | the operator's stop, or the process that could stop the arm is gone (the server killed: the controller stops, records and exits) | hold, and the run is filed `stopped` |
| **refuse to start** | a configuration or data file that is not valid (gains.json, the credentials file) | nothing moves; the message names the file, the field and what is allowed |

A hold is chosen whenever the *measurement* is in doubt, because every other action needs it:
the retract is force-controlled on x, y, rx and ry (it complies laterally on the reading), so
a retract on a broken sensor would move the arm on numbers that mean nothing, and a retract
through a drive that does not follow does not go where it is commanded. Holding position is
the one action that needs neither the sensor nor the task-space motion to be right, and on a
position-controlled arm it cannot raise the contact force (the plate pushes back at the held
pose). An abort-retract is chosen when the measurement is trusted and says the task must end:
a force above the cap is real, and the right answer to a real excess force is to take the
bolt away from what pushes on it.

### Spikes: one sample above the cap aborts
The force and torque caps are judged on the compensated, *unfiltered* reading, and a single
sample above a cap aborts (the spike row). We considered debouncing (N samples above the cap
before the abort, the spike kept out of the filter) and did not do it:
- one sample cannot tell a glitch from the first sample of a real impact; a protection limit
  is never debounced past its process safety time, and a false trip costs a re-run while a
  missed one costs a bolt, a thread or the sensor;
- the action is safe either way: the retract moves away from the plate (measured below:
  `into plate` stays at hundredths of a millimetre);
- the spike does reach the wrench filter, but in the retract the axial axis is
  position-controlled, so an axial spike moves nothing, and a lateral one is bounded by the
  correction speed clamp.
A spike *below* the cap is only filtered (tested: the run goes on). A reading that is not
finite or is flagged saturated is not a force at all: that is a sensor fault (hold), not a
cap violation. Before this change a NaN ended in a force_limit abort whose retract ran on a
NaN-poisoned filter into a NaN joint command and a backend fault; now the non-finite sample
never reaches the filter and the arm holds in the cycle it arrives.

### Loop stall
The cycle compares its measurement time with the previous one: more than
`controller.safety.max_cycle_gap_s` (20 ms) means the loop did not run (in the simulator the
plant ran on meanwhile; the command now acts on a world 50 ms older, and the time-based
references, e.g. the spiral, jump). On a real-time backend robot time counts cycles, so the
rig measures the wall time between steps and the EtherCAT config's `loop_stall_s` (0.02 s on
a cell; 0.25 s in config/ethercat-vbus.toml for a shared non-real-time machine) is the limit.
A stall cannot be seen while it lasts (the loop is what is stalled): it is detected in the
first cycle after it; the drives hold the last target meanwhile and the slaves' SM watchdog
(100 ms) stops them if the loop never comes back.

### Tracking error
`max_tracking_error_rad` compares the measured joints with the last command, but the IK steps
from the *measured* joints by at most `ik.max_step_rad` (0.02 rad) per cycle, so a drive that
simply stops following never exceeds it: the tracking_error code could not be reached. The
tool check added here compares the measured tool with the pose commanded the cycle before
(`max_tool_error_m`, 2 mm; 0.08 mm is the largest seen in a normal run, in the approach), so a
stuck drive is caught once the task has moved the tool 2 mm off its path.

### Following error on the bus
The bus row injects a lag on drive 6 (the wrist roll) above the 0.05 rad bound on 0x60F4. The
backend's bound cannot see it in closed loop: the IK steps from the *measured* joints by at
most `ik.max_step_rad` a cycle, so the commanded target never gets more than that ahead of the
motor (the same reason as the tracking error above). A wrist roll turns the tool about its own
axis and moves no point of it, so the tool check compares the orientation too: the measured
tool against the orientation commanded the cycle before, `max_tool_error_rad` (0.02 rad, 1.1
deg; 0.09 deg is the largest seen in normal runs: seeds 0-2, a 7 mm offset, a 2.5 deg tilt and
a jam, in the screwing). The 0x60F4 bound stays as the drive-side backstop: once the hold
stops the re-basing it sees the lag too (0.051 rad a few cycles after the hold in this row),
and it is what catches a drive that cannot move while the loop is not commanding through the
IK (the calibration's joint moves, the homing).

### Process faults
- **Server killed**: `pipebolt serve` starts the controller as its child with
  `--exit-with-parent`; re-parented, the controller stops the arm, files the run `stopped` and
  exits (nobody could stop it any more). A controller whose link client merely goes away
  keeps going; the operator-link watchdog (lease) is the row that makes that a hold.
- **Controller killed** (kill -9): nothing in the process can act. On the simulator the cell
  dies with it; on EtherCAT the slaves' SM watchdog takes the drives out of OP. The record is
  left `running`; the next controller start (the store's owner) files it `interrupted` with
  the telemetry checkpointed every `CHECKPOINT_S` (1 s, on an absolute schedule).
- **Corrupt gains.json**: refused whole at start (exit 2, the file, the field and the remedy
  named). Never half applied (the whole set is validated and stability-checked before any of
  it is used) and never silently replaced by the configured gains: an engineer chose them.
- **Run store unwritable** (disk full): the loop does no I/O, so the run goes on. A failed
  telemetry checkpoint is cut back to its last whole row and retried from it; a finished run
  that cannot be stored stays in memory with its telemetry and is retried every second.
  `GET /status` `storage` (`ok`, `error`, `since`, `unstored_runs`), the `storage_error` /
  `storage_recovered` events and one log line per new error say so; when the disk is back the
  record is stored whole. A session closed before that names in its log the run and what is
  lost. A new run is refused (409) while its record cannot be created.
- **Corrupt credentials file** (tokens.json): `pipebolt serve` loads it before it starts the
  controller; anything not valid (not UTF-8, not JSON, cut short, a bad role, a missing hash,
  a wrong type, the wrong shape) is one line naming the file, what is wrong and what is
  allowed, and exit 2: nothing started, nothing moves. A file that turns corrupt while the
  server runs does not lock the operators out: the last good set stays in force, the error is
  logged once and shown in `GET /status` `credentials_problem` until the file is valid again.
- **Operator link lost**: the controller's lease watchdog, renewed by every authenticated
  request and telemetry socket (the server forwards at most one renewal per 50 ms). No
  renewal for `link_timeout_s` (1 s) while a run moves the arm: `on_link_loss`. hold (the
  default) pauses in the compliant hold (nothing turns) until an operator's explicit
  `POST /resume` once the link is back; retract aborts through the safe retract and files the
  run `link_lost`. Measured from the last renewal to the trip, against the issue's
  `link_timeout_s` + 100 ms; the run's record has its `link_events` (link_lost, resumed).

## The matrix

Detection: from the injection to the cycle that detects it. Motion after detection: over the
next 0.5 s (0.3 s on the bus); `unfaulted` is the same window of the same run without the fault
(the arm would have moved that much). Record: the run's row, its summary and its telemetry
CSV up to the event.

| row | where | detection [ms] | action | result | motion after [mm] (unfaulted) | into plate [mm] | joints [rad] | record |
|---|---|---|---|---|---|---|---|---|
"""


def fmt(v, spec: str = ".2f") -> str:
    return "-" if v is None else format(v, spec)


def render(rows: dict, results: dict, command: str, no_bus: str) -> str:
    import socket

    when = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    host = f"{socket.gethostname()} ({platform.machine()}, Python {platform.python_version()})"
    # no blank line between the table's head and its rows (a blank line ends a table)
    out = [HEADER.format(command=command, when=when, host=host).rstrip("\n")]
    for name, r in rows.items():
        f = results.get(name)
        if r.pending:
            out.append(f"| {name} | {r.kind} | *pending* | | | | | | *{r.pending}* |")
            continue
        if f is None:
            why = no_bus if r.kind == "vbus" else "not run (--quick)"
            out.append(f"| {name} | {r.kind} | *not run: {why}* | | | | | | |")
            continue
        if not f.detected:
            out.append(f"| {name} | {r.kind} | **missed** | | {f.result} | | | | {f.note} |")
            continue
        base = f.extra.get("unfaulted_motion_mm")
        motion = fmt(f.motion_mm, ".3f") + (f" ({base:.2f})" if base is not None else "")
        rec = f.record or "-"
        if f.record_intact is not None:
            rec = ("intact: " if f.record_intact else "**NOT intact**: ") + rec
        out.append(
            f"| {name} | {r.kind} | {fmt(f.detection_ms, '.1f')} | {f.action} | {f.result} | "
            f"{motion} | {fmt(f.into_plate_mm, '.3f')} | {fmt(f.joint_rad, '.4f')} | {rec} |"
        )
    out.append("\n## How each row is made and detected\n")
    for name, r in rows.items():
        f = results.get(name)
        reason = f" Reason given: `{f.reason}`." if f is not None and f.reason else ""
        note = f" ({f.note})" if f is not None and f.note and f.detected else ""
        out.append(
            f"- **{name}** ({r.kind}): injected: {r.injected}. Detected by: {r.detection}. "
            f"Safe state: {r.safe_state}.{reason}{note}"
        )
    pending = [n for n, r in rows.items() if r.pending]
    if pending:
        out.append(
            "\n## Rows still to fill\n\nRegistered in tests/fault_matrix.py with `pending`; the "
            "part that owns each replaces the row function (`@row(name, ...)` again):\n"
        )
        out += [f"- {n}: {rows[n].pending}" for n in pending]
    return "\n".join(out) + "\n"

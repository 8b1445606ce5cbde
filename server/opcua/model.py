"""The address space of the pipebolt OPC UA server, as data: the objects under Objects/PipeBolt,
their variables (type, unit, description) and where each value comes from.

Pure: `values(telemetry, status)` maps the controller's telemetry message and its status
(docs/link-protocol.md) to {browse path: value}; server/opcua/nodes.py builds the nodes from
VARIABLES and server/opcua/server.py writes the values. docs/opcua.md is the table of this file.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from asyncua import ua

from server.opcua import units

NAMESPACE_URI = "urn:pipebolt:UA:BoltFastening"
ROOT = "PipeBolt"
JOINTS = 6  # the arm's movable joints; more are written as they come (the array grows)

Value = Any
Source = Callable[[dict, dict], Value]


@dataclass(frozen=True)
class Variable:
    path: str  # "Status/State": object/variable under Objects/PipeBolt
    vtype: ua.VariantType
    initial: Value
    description: str
    unit: ua.EUInformation | None = None  # AnalogUnitType with EngineeringUnits when set
    source: Source | None = None  # (telemetry, status) -> value; None: set elsewhere

    @property
    def is_array(self) -> bool:
        return isinstance(self.initial, list)


def _get(msg: dict, *keys: str, default: Value = None) -> Value:
    for k in keys:
        if not isinstance(msg, dict) or msg.get(k) is None:
            return default
        msg = msg[k]
    return msg


def _floats(values: Any, n: int | None = None) -> list[float]:
    """Finite floats (non-finite -> NaN as OPC UA Double allows), `n` of them when given."""
    out = [float(v) if v is not None else math.nan for v in (values or [])]
    return out[:n] if n is not None else out


def _text(v: Value) -> str:
    return "" if v is None else str(v)


def _run_id(t: dict, s: dict) -> int:
    rid = _get(t, "run_id", default=_get(s, "run_id"))
    return -1 if rid is None else int(rid)


D, S, I64, U64, B = (
    ua.VariantType.Double,
    ua.VariantType.String,
    ua.VariantType.Int64,
    ua.VariantType.UInt64,
    ua.VariantType.Boolean,
)
NAN3 = [math.nan] * 3

VARIABLES: tuple[Variable, ...] = (
    # ---- Status --------------------------------------------------------------------------------
    Variable(
        "Status/State",
        S,
        "",
        "controller state: idle, calibrating, running, paused, stopping, stopped, fault",
        source=lambda t, s: _text(_get(t, "state", default=_get(s, "state"))),
    ),
    Variable(
        "Status/Phase",
        S,
        "",
        "assembly phase: idle, approach, contact, search, hole_found, "
        "screw_in, end_of_screwing, screw_out, retract, done; calibrate while calibrating",
        source=lambda t, s: _text(_get(t, "phase", default=_get(s, "phase"))),
    ),
    Variable(
        "Status/Result",
        S,
        "",
        "result of the current or last run: ok or the failure "
        "(force_limit, hole_not_found, cross_thread, jam, timeout, ...); empty before one",
        source=lambda t, s: _text(_get(t, "result", default=_get(s, "result"))),
    ),
    Variable(
        "Status/Reason",
        S,
        "",
        "why the run failed or the fault's reason, in words; empty "
        "when none (updated once a second)",
        source=lambda t, s: _text(_get(s, "reason")),
    ),
    Variable(
        "Status/RunId",
        I64,
        -1,
        "id of the current or last run in the run store (GET /api/v1/runs/{id}); -1 when none",
        source=_run_id,
    ),
    Variable(
        "Status/Backend",
        S,
        "",
        "the controller's backend: sim or ethercat",
        source=lambda t, s: _text(_get(s, "backend")),
    ),
    Variable(
        "Status/RobotTime",
        D,
        0.0,
        "robot time since the controller session started",
        units.SECOND,
        source=lambda t, s: float(_get(t, "t", default=0.0)),
    ),
    Variable(
        "Status/CalibrationProgress",
        D,
        0.0,
        "fraction of the calibration poses done (0..1) while calibrating, else 0",
        source=lambda t, s: float(_get(s, "calibration_progress", default=0.0)),
    ),
    Variable(
        "Status/ControllerConnected",
        B,
        False,
        "the web server's link to the controller "
        "process is up (when false, the other values are the last known ones)",
    ),
    Variable(
        "Status/LastCommand",
        S,
        "",
        "the last method called over OPC UA: who, which, and the outcome (the reason of a refusal)",
    ),
    # ---- Wrench (tool frame, at the bolt tip; docs/conventions.md) -----------------------------
    Variable(
        "Wrench/Force",
        D,
        NAN3,
        "measured contact force at the bolt tip, gravity-"
        "compensated and filtered, tool frame [fx, fy, fz]",
        units.NEWTON,
        source=lambda t, s: _floats(_get(t, "wrench"))[:3] or NAN3,
    ),
    Variable(
        "Wrench/Torque",
        D,
        NAN3,
        "measured contact torque about the bolt tip, gravity-"
        "compensated and filtered, tool frame [tx, ty, tz]",
        units.NEWTON_METRE,
        source=lambda t, s: _floats(_get(t, "wrench"))[3:6] or NAN3,
    ),
    Variable(
        "Wrench/DesiredForce",
        D,
        NAN3,
        "force the admittance controller asks for, tool frame [fx, fy, fz]",
        units.NEWTON,
        source=lambda t, s: _floats(_get(t, "wrench_desired"))[:3] or NAN3,
    ),
    Variable(
        "Wrench/DesiredTorque",
        D,
        NAN3,
        "torque the admittance controller asks for, tool frame [tx, ty, tz]",
        units.NEWTON_METRE,
        source=lambda t, s: _floats(_get(t, "wrench_desired"))[3:6] or NAN3,
    ),
    # ---- Joints --------------------------------------------------------------------------------
    Variable(
        "Joints/Positions",
        D,
        [math.nan] * JOINTS,
        "commanded joint positions, the URDF's movable joints in file order",
        units.RADIAN,
        source=lambda t, s: _floats(_get(t, "q")) or [math.nan] * JOINTS,
    ),
    # ---- Task: the bolt ------------------------------------------------------------------------
    Variable(
        "Task/Turns",
        D,
        0.0,
        "turns of the bolt since screw_in began (revolutions, dimensionless)",
        source=lambda t, s: float(_get(t, "turns", default=0.0)),
    ),
    Variable(
        "Task/AxialDepth",
        D,
        0.0,
        "bolt tip's position along the hole axis (task frame z)",
        units.METRE,
        source=lambda t, s: float(_get(t, "axial", default=0.0)),
    ),
    Variable(
        "Task/ToolPosition",
        D,
        NAN3,
        "bolt tip position in the base frame [x, y, z]",
        units.METRE,
        source=lambda t, s: _floats(_get(t, "tool_position"), 3) or NAN3,
    ),
    # ---- Loop: the real-time control loop -----------------------------------------------------
    Variable(
        "Loop/Rate",
        D,
        0.0,
        "measured control-loop rate",
        units.HERTZ,
        source=lambda t, s: float(
            _get(t, "loop", "rate_hz", default=_get(s, "loop", "rate_hz", default=0.0))
        ),
    ),
    Variable(
        "Loop/OverrunFraction",
        D,
        0.0,
        "fraction of cycles that missed their deadline since the session started (0..1)",
        source=lambda t, s: float(
            _get(
                t,
                "loop",
                "overrun_fraction",
                default=_get(s, "loop", "overrun_fraction", default=0.0),
            )
        ),
    ),
    Variable(
        "Loop/Cycles",
        U64,
        0,
        "control cycles run since the session started (updated once a second)",
        source=lambda t, s: int(_get(s, "loop", "cycles", default=0)),
    ),
    Variable(
        "Loop/Overruns",
        U64,
        0,
        "cycles that missed their deadline (updated once a second)",
        source=lambda t, s: int(_get(s, "loop", "overruns", default=0)),
    ),
    Variable(
        "Loop/Period",
        D,
        0.0,
        "the loop's nominal period",
        units.SECOND,
        source=lambda t, s: float(_get(s, "loop", "period_s", default=0.0)),
    ),
    Variable(
        "Loop/P99CycleTime",
        D,
        0.0,
        "99th percentile of the cycle's compute time over the recent window",
        units.SECOND,
        source=lambda t, s: 1e-6 * float(_get(s, "loop", "p99_cycle_us", default=0.0)),
    ),
    Variable(
        "Loop/MaxCycleTime",
        D,
        0.0,
        "longest cycle compute time over the recent window",
        units.SECOND,
        source=lambda t, s: 1e-6 * float(_get(s, "loop", "max_cycle_us", default=0.0)),
    ),
)
OBJECTS = {
    "Status": "state, phase, result and reason of the controller and its current run",
    "Wrench": "the contact wrench at the bolt tip (measured and desired), tool frame",
    "Joints": "the arm's joint positions",
    "Task": "the bolt: turns, depth, position",
    "Loop": "statistics of the real-time control loop",
}


def values(telemetry: dict | None, status: dict | None) -> dict[str, Value]:
    """{path: value} of every variable with a source, from the newest telemetry message and
    status reply (either may be empty: the initial values stand in for what is missing)."""
    t, s = telemetry or {}, status or {}
    out: dict[str, Value] = {}
    for v in VARIABLES:
        if v.source is None:
            continue
        try:
            out[v.path] = v.source(t, s)
        except (TypeError, ValueError):  # a malformed field: keep the variable's initial value
            out[v.path] = v.initial
    return out

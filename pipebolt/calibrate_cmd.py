"""`pipebolt calibrate`: identify the payload (mass, centre of mass, sensor bias) from a CSV.

CSV: a header naming at least qw,qx,qy,qz,fx,fy,fz,tx,ty,tz (any order, extra columns ignored),
then one contact-free pose per line: the sensor frame's orientation in the base frame as a unit
quaternion (w first) and the raw reading in N and N*m (docs/conventions.md).
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
import os
import sys
import tempfile
from pathlib import Path

import numpy as np
import pinocchio as pin

from controller.calibration import CalibrationResult, identify_lstsq, identify_six_point
from controller.errors import CalibrationError

log = logging.getLogger("pipebolt.calibrate")

COLUMNS = ("qw", "qx", "qy", "qz", "fx", "fy", "fz", "tx", "ty", "tz")
QUAT_NORM_TOL = 1e-3


def _parse_row(fields: list[str], index: dict[str, int], where: str) -> list[float]:
    values = []
    for name in COLUMNS:
        text = fields[index[name]].strip()
        try:
            value = float(text)
        except ValueError:
            raise CalibrationError(f"{where}, column '{name}': {text!r} is not a number") from None
        if not math.isfinite(value):
            raise CalibrationError(f"{where}, column '{name}': {text!r} is not finite")
        values.append(value)
    norm = math.sqrt(sum(v * v for v in values[:4]))
    if abs(norm - 1.0) > QUAT_NORM_TOL:
        raise CalibrationError(
            f"{where}: quaternion (qw,qx,qy,qz) has norm {norm:.6g}; it must be within "
            f"{QUAT_NORM_TOL:g} of 1"
        )
    return values


def read_samples_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read calibration samples; returns rot_base_sensor (N, 3, 3) and raw (N, 6) [N, N*m].

    Raises CalibrationError naming the file and the data row (1-based, with its line number)
    or column that is wrong.
    """
    try:
        with open(path, newline="") as f:
            lines = list(csv.reader(f))
    except OSError as exc:
        raise CalibrationError(f"cannot read {path}: {exc.strerror or exc}") from None
    except (csv.Error, UnicodeDecodeError) as exc:
        raise CalibrationError(f"{path} is not a readable CSV file: {exc}") from None
    if not lines:
        raise CalibrationError(f"{path} is empty; need a header line {','.join(COLUMNS)}")
    header = [name.strip() for name in lines[0]]
    missing = [name for name in COLUMNS if name not in header]
    if missing:
        raise CalibrationError(
            f"header (line 1) lacks column(s) {', '.join(missing)}; need "
            f"{','.join(COLUMNS)} in any order (extra columns allowed)"
        )
    duplicated = [name for name in COLUMNS if header.count(name) > 1]
    if duplicated:
        raise CalibrationError(f"header (line 1) repeats column(s) {', '.join(duplicated)}")
    index = {name: header.index(name) for name in COLUMNS}
    samples = []
    for line_no, fields in enumerate(lines[1:], start=2):
        if not any(field.strip() for field in fields):
            continue  # blank line
        where = f"data row {len(samples) + 1} (line {line_no})"
        if len(fields) != len(header):
            raise CalibrationError(
                f"{where}: has {len(fields)} fields, the header has {len(header)}"
            )
        samples.append(_parse_row(fields, index, where))
    if not samples:
        raise CalibrationError(f"{path} has a header but no data rows")
    data = np.array(samples)
    rots = np.array([pin.Quaternion(*q).normalized().toRotationMatrix() for q in data[:, :4]])
    return rots, data[:, 4:]


def write_samples_csv(path: str | Path, rot_base_sensor: np.ndarray, raw: np.ndarray) -> None:
    """Write samples in the format read_samples_csv reads (quaternion w first, full precision)."""
    with open(path, "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(COLUMNS)
        for R, wrench in zip(rot_base_sensor, raw, strict=True):
            x, y, z, w = pin.Quaternion(np.asarray(R, dtype=float)).coeffs()  # xyzw
            writer.writerow([repr(float(v)) for v in (w, x, y, z, *wrench)])


def result_to_json(result: CalibrationResult) -> dict:
    """The JSON document `pipebolt calibrate` prints."""
    p = result.params
    return {
        "mass_kg": p.mass_kg,
        "com_m": p.com_m.tolist(),
        "force_bias_N": p.force_bias_N.tolist(),
        "torque_bias_Nm": p.torque_bias_Nm.tolist(),
        "gravity_dir_base": p.gravity_dir_base.tolist(),
        "residual_rms": {
            "force_N": result.residual_rms_force_N,
            "torque_Nm": result.residual_rms_torque_Nm,
        },
        "method": result.method,
        "n_poses": result.n_poses,
        "condition_number": result.condition_number,
    }


def _write_atomically(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def run(args: argparse.Namespace) -> int:
    if args.estimate_gravity_dir and args.method != "lstsq":
        log.error("--estimate-gravity-dir needs --method lstsq")
        return 2
    try:
        rots, raw = read_samples_csv(args.from_csv)
        if args.method == "six-point":
            result = identify_six_point(rots, raw)
        else:
            result = identify_lstsq(rots, raw, estimate_gravity_dir=args.estimate_gravity_dir)
    except CalibrationError as exc:
        log.error("%s: %s", args.from_csv, exc)
        return 2
    text = json.dumps(result_to_json(result), indent=2) + "\n"
    if args.json is not None:
        try:
            _write_atomically(Path(args.json), text)
        except OSError as exc:
            log.error("cannot write %s: %s", args.json, exc)
            return 2
    sys.stdout.write(text)
    return 0


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "calibrate",
        help="identify payload mass, centre of mass and F/T sensor bias from a CSV of poses",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    parser.add_argument("--from-csv", required=True, metavar="FILE", help="samples CSV")
    parser.add_argument(
        "--method",
        choices=("lstsq", "six-point"),
        default="lstsq",
        help="least squares over N >= 3 poses (default), or the paper's six-point closed form "
        "(exactly 6 rows: z up, z down, x up, x down, y up, y down)",
    )
    parser.add_argument(
        "--estimate-gravity-dir",
        action="store_true",
        help="also estimate the gravity direction in the base frame (sloped roadway; lstsq only)",
    )
    parser.add_argument("--json", metavar="OUT", help="also write the JSON result to OUT")
    parser.set_defaults(func=run)

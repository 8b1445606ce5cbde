"""Writing a run's MCAP in a child process, so that the controller's loop thread does not share
the interpreter lock with the work.

Building the ~25 000 JSON messages of a 50 s run is a second or two of pure Python. On the
writer thread of the controller process it would hold the GIL in turns with the 1 kHz loop
thread, which then waits up to the switch interval at every GIL hand-over: ~200 missed
deadlines per run were measured that way (bench/bench_mcap.py), 0.4 percentage points of a
50 s run. In a child process (at a lower CPU priority) the loop only loses the core it never
needed. The writer thread hands over the run as files in a scratch folder (the rows as .npy,
the rest as JSON) and waits for the child, which writes the file (atomically, as always).

    python -m pipebolt.mcap_worker JOB.json     # prints the McapStats as JSON on stdout
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pinocchio as pin

from .jsonsafe import json_safe
from .mcap_record import McapStats, write_run_mcap
from .mcap_telemetry import Telemetry
from .settings import AppConfig

TIMEOUT_S = 300.0  # a child that has not finished by then is killed (the write fails)
NICE = 10  # the child's CPU priority below the controller's threads


def write_in_child(
    path: Path,
    tel: Telemetry,
    app: AppConfig,
    summary: dict,
    metadata: dict[str, str],
    tmp_dir: Path,
    timeout_s: float = TIMEOUT_S,
) -> McapStats:
    """write_run_mcap in a child process. Raises RuntimeError with the child's last error line
    when it fails (or OSError when it cannot be started)."""
    tmp_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=tmp_dir, prefix="mcap-job-") as d:
        job = Path(d) / "job.json"
        np.save(Path(d) / "rows.npy", tel.data)
        task = None if tel.oMtask is None else tel.oMtask.homogeneous.tolist()
        job.write_text(
            json.dumps(
                {
                    "path": str(path),
                    "columns": tel.columns,
                    "phases": tel.phases,
                    "oMtask": task,
                    "app": app.model_dump(mode="json"),
                    "summary": json_safe(summary),
                    "metadata": metadata,
                }
            )
        )
        proc = subprocess.run(
            [sys.executable, "-m", "pipebolt.mcap_worker", str(job)],
            capture_output=True,
            text=True,
            timeout=timeout_s,
            check=False,
        )
    if proc.returncode != 0:
        lines = [ln for ln in proc.stderr.strip().splitlines() if ln.strip()]
        raise RuntimeError(lines[-1] if lines else f"MCAP writer exited {proc.returncode}")
    out = json.loads(proc.stdout)
    return McapStats(Path(out["path"]), out["size_bytes"], out["write_s"], out["messages"])


def run_job(job_file: Path) -> McapStats:
    job = json.loads(job_file.read_text())
    rows = np.load(job_file.parent / "rows.npy")
    task = job["oMtask"]
    tel = Telemetry(
        job["columns"], rows, job["phases"], None if task is None else pin.SE3(np.array(task))
    )
    app = AppConfig.model_validate(job["app"])
    return write_run_mcap(Path(job["path"]), tel, app, job["summary"], job["metadata"])


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python -m pipebolt.mcap_worker JOB.json", file=sys.stderr)
        return 2
    if hasattr(os, "nice"):
        os.nice(NICE)
    stats = run_job(Path(argv[0]))
    print(
        json.dumps(
            {
                "path": str(stats.path),
                "size_bytes": stats.size_bytes,
                "write_s": stats.write_s,
                "messages": stats.messages,
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

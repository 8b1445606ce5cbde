"""Writing a run's MCAP in a child process, so that the controller's loop thread does not share
the interpreter lock with the work.

Building the ~25 000 JSON messages of a 50 s run is a second or two of pure Python. On the
writer thread of the controller process it would hold the GIL in turns with the 1 kHz loop
thread, which then waits up to the switch interval at every GIL hand-over: ~200 missed
deadlines per run were measured that way (bench/bench_mcap.py), 0.4 percentage points of a
50 s run. In a child process (at a lower CPU priority) the loop only loses the core it never
needed. The writer thread hands over the run as files in a scratch folder (the rows as .npy,
the rest as JSON) and goes on with its checkpoints while the child writes the file
(atomically, as always); it collects the child's outcome between its jobs.

    python -m pipebolt.recording.worker JOB.json     # prints the McapStats as JSON on stdout
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
import pinocchio as pin

from ..jsonsafe import json_safe
from ..settings import AppConfig
from .record import McapStats, write_run_mcap
from .recorded import Telemetry

TIMEOUT_S = 300.0  # a child that has not finished by then is killed (the write fails)
NICE = 10  # the child's CPU priority below the controller's threads


class ChildWrite:
    """write_run_mcap(path, ...) running in a child process, started at once; `poll()` says when
    it is done, `result()` gives its McapStats or raises RuntimeError with the child's last
    error line. The job's files go to a scratch folder of tmp_dir, which the child removes once
    it has read them: a child its parent stops waiting for still finishes the file."""

    def __init__(
        self,
        path: Path,
        tel: Telemetry,
        app: AppConfig,
        summary: dict,
        metadata: dict[str, str],
        tmp_dir: Path,
    ):
        self.path = path
        tmp_dir.mkdir(parents=True, exist_ok=True)
        d = Path(tempfile.mkdtemp(dir=tmp_dir, prefix="mcap-job-"))
        try:
            np.save(d / "rows.npy", tel.data)
            task = None if tel.oMtask is None else tel.oMtask.homogeneous.tolist()
            job = {
                "path": str(path),
                "columns": tel.columns,
                "phases": tel.phases,
                "oMtask": task,
                "app": app.model_dump(mode="json"),
                "summary": json_safe(summary),
                "metadata": metadata,
            }
            (d / "job.json").write_text(json.dumps(job))
            self._proc = subprocess.Popen(  # a line on stdout, a traceback at most on stderr
                [sys.executable, "-m", "pipebolt.recording.worker", str(d / "job.json")],
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                stdin=subprocess.DEVNULL,
                text=True,
            )
        except BaseException:
            shutil.rmtree(d, ignore_errors=True)
            raise

    def poll(self) -> bool:
        return self._proc.poll() is not None

    def wait(self, timeout_s: float = TIMEOUT_S) -> McapStats:
        """Block until the child is done (killed after timeout_s), then result()."""
        try:
            self._proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self._proc.kill()
        return self.result()

    def result(self) -> McapStats:
        out, err = self._proc.communicate()
        code = self._proc.returncode
        if code != 0:
            lines = [ln for ln in err.splitlines() if ln.strip()]
            reason = lines[-1] if lines else f"killed (signal {-code})" if code < 0 else ""
            raise RuntimeError(reason or f"the MCAP writer exited {code}")
        res = json.loads(out)
        return McapStats(Path(res["path"]), res["size_bytes"], res["write_s"], res["messages"])


def write_in_child(
    path: Path,
    tel: Telemetry,
    app: AppConfig,
    summary: dict,
    metadata: dict[str, str],
    tmp_dir: Path,
    timeout_s: float = TIMEOUT_S,
) -> McapStats:
    """ChildWrite, waited for."""
    return ChildWrite(path, tel, app, summary, metadata, tmp_dir).wait(timeout_s)


def run_job(job_file: Path) -> McapStats:
    job = json.loads(job_file.read_text())
    rows = np.load(job_file.parent / "rows.npy")
    shutil.rmtree(job_file.parent, ignore_errors=True)  # read: the job folder is ours to remove
    task = job["oMtask"]
    tel = Telemetry(
        job["columns"], rows, job["phases"], None if task is None else pin.SE3(np.array(task))
    )
    app = AppConfig.model_validate(job["app"])
    return write_run_mcap(Path(job["path"]), tel, app, job["summary"], job["metadata"])


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python -m pipebolt.recording.worker JOB.json", file=sys.stderr)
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

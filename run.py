#!/usr/bin/env python3
"""Set up and run pipebolt on a machine that has only Python 3.11+.

    python3 run.py demo [pipebolt demo options]   # the console against the simulator
    python3 run.py test [pytest options]          # the test suite
    python3 run.py <any pipebolt subcommand> ...  # e.g. campaign, calibrate, serve, bench

Creates .venv/ next to this file on first use and installs the project into it (again only when
pyproject.toml changes). `test` also needs Debian's chromium (browser tests) and iproute2 (the
virtual EtherCAT bus tests, which run as root): installed with apt-get when missing and running
as root; otherwise those tests skip and say why.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import signal
import subprocess
import sys
import venv
from pathlib import Path

ROOT = Path(__file__).resolve().parent
VENV = ROOT / ".venv"
BIN = VENV / ("Scripts" if os.name == "nt" else "bin")
PY = BIN / "python"
STAMP = VENV / ".pipebolt-installed"


def ensure_venv() -> None:
    if sys.version_info < (3, 11):
        sys.exit(f"pipebolt needs Python >= 3.11, this is {sys.version.split()[0]}")
    if not PY.exists():
        print(f"run.py: creating {VENV}", flush=True)
        venv.EnvBuilder(with_pip=True).create(VENV)
    want = hashlib.sha256((ROOT / "pyproject.toml").read_bytes()).hexdigest()
    if STAMP.exists() and STAMP.read_text().strip() == want:
        return
    print("run.py: installing pipebolt and its dependencies into .venv", flush=True)
    pip = [str(PY), "-m", "pip", "--disable-pip-version-check", "-q"]
    subprocess.run([*pip, "install", "--upgrade", "pip"], check=True)
    subprocess.run([*pip, "install", "-e", f"{ROOT}[dev]"], check=True)
    # compile the simulator's numba kernels now, not in the first demo (cached on disk)
    subprocess.run([str(PY), "-m", "backends.sim.warmup"], check=True, cwd=ROOT)
    STAMP.write_text(want)


def ensure_test_tools() -> None:
    """Debian's chromium (browser tests) and iproute2 (`ip`: the virtual EtherCAT bus tests make
    veth pairs). Installed with apt-get when missing and running as root; otherwise the tests
    that need them skip and say how to get them."""
    missing = []
    if not (shutil.which("chromium") or Path("/usr/bin/chromium").exists()):
        missing.append("chromium")
    if not (shutil.which("ip") or Path("/usr/sbin/ip").exists() or Path("/sbin/ip").exists()):
        missing.append("iproute2")
    if not missing:
        return
    if os.name == "posix" and os.geteuid() == 0 and shutil.which("apt-get"):
        print(f"run.py: installing Debian's {' and '.join(missing)} for the tests", flush=True)
        env = {**os.environ, "DEBIAN_FRONTEND": "noninteractive"}
        subprocess.run(["apt-get", "update", "-qq"], check=True, env=env)
        subprocess.run(["apt-get", "install", "-y", "-qq", *missing], check=True, env=env)
    else:
        print(f"run.py: {', '.join(missing)} not found; the tests that need them will skip")


def main(argv: list[str]) -> int:
    if not argv or argv[0] in ("-h", "--help"):
        print(__doc__)
        return 0
    ensure_venv()
    if argv[0] == "test":
        ensure_test_tools()
        cmd = [str(PY), "-m", "pytest", *argv[1:]]
    else:
        cmd = [str(BIN / "pipebolt"), *argv]
    return run_child(cmd)


def run_child(cmd: list[str]) -> int:
    """Run cmd and return its exit code. Ctrl-C reaches the child too (same process group) and
    the child shuts down cleanly (stopping the arm), so here it only means: keep waiting.
    SIGTERM is passed on."""
    proc = subprocess.Popen(cmd, cwd=ROOT)
    signal.signal(signal.SIGTERM, lambda *_: proc.terminate())
    while True:
        try:
            return proc.wait()
        except KeyboardInterrupt:
            continue


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))

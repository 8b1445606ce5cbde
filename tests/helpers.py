"""What the tests and the benchmarks share: the nominal phases, headless Chromium, and the two
processes (`pipebolt serve`, the controller process) started on free loopback ports.

The tests import it as `helpers` (pytest puts tests/ on sys.path, as it does for conftest);
bench/ scripts put tests/ on sys.path first. Harness code, so not in the pipebolt package.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
import shlex
import signal
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

from pipebolt.serve_cmd import free_port

REPO = Path(__file__).resolve().parent.parent

# the phases of a successful assembly, in order, as the issue names them (a contract)
NOMINAL_PHASES = [
    "approach",
    "contact",
    "search",
    "hole_found",
    "screw_in",
    "end_of_screwing",
    "screw_out",
    "retract",
    "done",
]

CHROMIUM = "/usr/bin/chromium"  # Debian's package; never `playwright install`
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


def launch_chromium(playwright):
    """A headless Chromium browser from a started `sync_playwright()`."""
    return playwright.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)


def http_status(url: str, token: str | None = None, timeout: float = 1.0) -> int | None:
    """The HTTP status of GET url, or None when nothing answers."""
    req = urllib.request.Request(url)
    if token is not None:
        req.add_header("Authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status
    except urllib.error.HTTPError as e:
        return e.code
    except OSError:
        return None


SERVE = (
    "{python} -m pipebolt.cli serve --api-port {api_port} --viser-port {viser_port}"
    " --data-dir {data_dir} --token {token}"
)


class Served:
    """`pipebolt serve` as a subprocess in its own process group, on two free ports, its output
    in data_dir/serve.log. `template` replaces the command (placeholders {python}, {api_port},
    {viser_port}, {data_dir}, {token}); the token and the data dir are also in the environment
    (PIPEBOLT_TOKEN, PIPEBOLT_DATA_DIR). Ready once every path in `ready_paths` answers 200."""

    def __init__(
        self,
        data_dir: Path,
        token: str,
        *,
        template: str = SERVE,
        ready_paths: tuple[str, ...] = ("/api/v1/status",),
        timeout: float = 60.0,
    ) -> None:
        self.api_port, self.viser_port = free_port(), free_port()
        self.url = f"http://127.0.0.1:{self.api_port}"
        self.api = self.url + "/api/v1"
        self.token = token
        fields = {"python": sys.executable, "api_port": self.api_port}
        fields |= {"viser_port": self.viser_port, "data_dir": data_dir, "token": token}
        cmd = shlex.split(template.format(**fields))
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        env |= {"PIPEBOLT_TOKEN": token, "PIPEBOLT_DATA_DIR": str(data_dir)}
        self.log = data_dir / "serve.log"
        self._out = self.log.open("w")
        self.proc = subprocess.Popen(
            cmd, cwd=REPO, env=env, stdout=self._out, stderr=subprocess.STDOUT,
            start_new_session=True,
        )  # fmt: skip
        try:
            self._wait_ready(ready_paths, timeout)
        except BaseException:
            Served.close(self)  # not a subclass's close: its own parts do not exist yet
            raise

    def _wait_ready(self, paths: tuple[str, ...], timeout: float) -> None:
        end = time.monotonic() + timeout
        waiting = list(paths)
        while waiting:
            if self.proc.poll() is not None:
                raise RuntimeError(f"serve exited with {self.proc.returncode}:\n{self.output()}")
            if time.monotonic() > end:
                raise TimeoutError(
                    f"serve did not answer {waiting} in {timeout} s:\n{self.output()}"
                )
            if http_status(self.url + waiting[0], self.token) == 200:
                waiting.pop(0)
            else:
                time.sleep(0.2)

    def output(self) -> str:
        return self.log.read_text()

    @property
    def controller_pid(self) -> int | None:
        """The controller process's pid, from its ready line (None before it or for a stand-in)."""
        found = re.search(r'"event": "ready".*"pid": (\d+)', self.output())
        return int(found.group(1)) if found else None

    def close(self) -> None:
        """SIGINT to serve (it stops the controller, then exits); SIGKILL whatever is left."""
        pid = self.controller_pid
        if self.proc.poll() is None:
            os.killpg(self.proc.pid, signal.SIGINT)
            try:
                self.proc.wait(20.0)
            except subprocess.TimeoutExpired:
                os.killpg(self.proc.pid, signal.SIGKILL)
                self.proc.wait()
        if pid is not None:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)
        self._out.close()


def start_controller(data_dir: Path | str, *args: str) -> tuple[subprocess.Popen, str]:
    """The controller process on a free link port: (process, link url) once it is ready."""
    cmd = [sys.executable, "-m", "pipebolt.controller_process", "--link-port", "0"]
    proc = subprocess.Popen(
        [*cmd, "--data-dir", str(data_dir), *args], stdout=subprocess.PIPE, text=True
    )
    line = proc.stdout.readline()
    if not line:
        raise RuntimeError(f"the controller process exited with {proc.wait()} before it was ready")
    ready = json.loads(line)
    assert ready["event"] == "ready", ready
    return proc, f"ws://127.0.0.1:{ready['link_port']}"

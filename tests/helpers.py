"""What the tests and the benchmarks share: the nominal phases, headless Chromium, the two
processes (`pipebolt serve`, the controller process) started on free loopback ports, and the
virtual EtherCAT bus (`pipebolt vbus`, root only) with its fault-injection socket.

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
import tempfile
import threading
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


def api_json(
    method: str, url: str, token: str, body: dict | None = None, timeout: float = 15.0
) -> tuple[int, dict | list]:
    """(status, JSON body) of an authorised API request; HTTP errors are answers, not raised."""
    data = None if body is None else json.dumps(body).encode()
    req = urllib.request.Request(url, data=data, method=method)
    req.add_header("Authorization", f"Bearer {token}")
    if data is not None:
        req.add_header("Content-Type", "application/json")
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, json.loads(r.read() or b"{}")
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read() or b"{}")


def http_status(
    url: str, token: str | None = None, timeout: float = 1.0, method: str = "GET"
) -> int | None:
    """The HTTP status of `method` url (GET), or None when nothing answers."""
    req = urllib.request.Request(url, method=method)
    if token is not None:
        req.add_header("Authorization", f"Bearer {token}")
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status
    except urllib.error.HTTPError as e:
        return e.code
    except OSError:
        return None


def wait_for(pred, timeout: float = 10.0, every: float = 0.02):
    """Poll pred() every `every` [s] until it is truthy (its value) or `timeout` [s] has passed
    (a last pred() then)."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = pred()
        if value:
            return value
        time.sleep(every)
    return pred()


def scratch() -> Path:
    """A fresh directory for a server's data (runs.sqlite, the audit log, tokens.json): never
    the checkout's ./data, ServerSettings' default."""
    return Path(tempfile.mkdtemp(prefix="pipebolt-test-"))


SERVE = (
    "{python} -m pipebolt.cli serve --api-port {api_port} --viser-port {viser_port}"
    " --data-dir {data_dir} --token {token}"
)


class Served:
    """`pipebolt serve` as a subprocess in its own process group, on two free ports, its output
    in data_dir/serve.log. `template` replaces the command (placeholders {python}, {api_port},
    {viser_port}, {data_dir}, {token}); the token and the data dir are also in the environment
    (PIPEBOLT_TOKEN, PIPEBOLT_DATA_DIR); `cwd`: the checkout it runs from. Ready once every
    path in `ready_paths` answers 200.
    heartbeat: renew the operator-link lease every 250 ms (POST /heartbeat from a thread), as
    an operator's open dashboard does, so that a test that polls slowly or not at all does not
    trip the link watchdog (docs/link-protocol.md); False for the tests of the watchdog.
    link_timeout_s: `serve --link-timeout`; by default 30 s with the heartbeat (a test that is
    not about the watchdog must not trip it when the loaded test machine starves its
    heartbeat thread for a second), the configuration's (1 s) without it."""

    def __init__(
        self,
        data_dir: Path,
        token: str,
        *,
        template: str = SERVE,
        ready_paths: tuple[str, ...] = ("/api/v1/status",),
        timeout: float = 60.0,
        heartbeat: bool = True,
        cwd: Path = REPO,
        link_timeout_s: float | None = None,
    ) -> None:
        self.api_port, self.viser_port = free_port(), free_port()
        self.url = f"http://127.0.0.1:{self.api_port}"
        self.api = self.url + "/api/v1"
        self.token = token
        fields = {"python": sys.executable, "api_port": self.api_port}
        fields |= {"viser_port": self.viser_port, "data_dir": data_dir, "token": token}
        cmd = shlex.split(template.format(**fields))
        if link_timeout_s is None and heartbeat:
            link_timeout_s = 30.0
        if link_timeout_s is not None and "serve" in cmd and cwd == REPO:  # (not an old checkout)
            cmd += ["--link-timeout", str(link_timeout_s)]
        env = {**os.environ, "PYTHONUNBUFFERED": "1"}
        env |= {"PIPEBOLT_TOKEN": token, "PIPEBOLT_DATA_DIR": str(data_dir)}
        self.log = data_dir / "serve.log"
        self._out = self.log.open("w")
        self.proc = subprocess.Popen(
            cmd, cwd=cwd, env=env, stdout=self._out, stderr=subprocess.STDOUT,
            start_new_session=True,
        )  # fmt: skip
        self._beating = threading.Event()
        self._beater: threading.Thread | None = None
        try:
            self._wait_ready(ready_paths, timeout)
        except BaseException:
            Served.close(self)  # not a subclass's close: its own parts do not exist yet
            raise
        if heartbeat:
            self._beater = threading.Thread(target=self._beat, name="heartbeat", daemon=True)
            self._beater.start()

    def _beat(self) -> None:
        while not self._beating.wait(0.25):
            with contextlib.suppress(OSError):
                http_status(self.api + "/heartbeat", self.token, method="POST")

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
        self._beating.set()
        if self._beater is not None:
            self._beater.join(2.0)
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


# ---- the virtual EtherCAT bus (root only) ------------------------------------------------------
PIPEBOLT = [sys.executable, "-m", "pipebolt.cli"]
VBUS_STATE = Path("/run/pipebolt-vbus")


def cli(*args: str, timeout: float = 120.0) -> subprocess.CompletedProcess:
    """`pipebolt ARGS...` from the repository root, output captured."""
    return subprocess.run(
        [*PIPEBOLT, *args], cwd=REPO, capture_output=True, text=True, timeout=timeout
    )


# The bus configuration the application-level runs use on this shared 2-core VM: the master's
# thread is sometimes off its CPU for 5-12 ms (other jobs' interrupts and network load, measured
# in the receive call), longer than config/ethercat.toml's 3 cycles without a frame allow. Only
# wkc_error_cycles differs (30); frames lost are still counted (GET /status `bus`, the demo's
# summary `bus`), and the 3-cycle detection itself is tested in test_ethercat_vbus.py.
SHARED_BOX_WKC_ERROR_CYCLES = 30


def shared_box_config(directory: Path | None = None) -> Path:
    """config/ethercat-vbus.toml: config/ethercat.toml with wkc_error_cycles =
    SHARED_BOX_WKC_ERROR_CYCLES, for the virtual bus on this shared, non-real-time machine
    (`directory` is not used any more; kept for the callers)."""
    return REPO / "config" / "ethercat-vbus.toml"


def why_no_bus() -> str:
    """Why the virtual bus cannot run here ('' when it can): Linux, root, the emulator."""
    if not sys.platform.startswith("linux"):
        return "veth pairs need Linux"
    if os.geteuid() != 0:
        return "needs root (CAP_NET_ADMIN for the veth pair, CAP_NET_RAW for the raw sockets)"
    try:
        import backends.vbus.server  # noqa: F401
    except ImportError as exc:
        return f"the virtual bus is not available: {exc}"
    return ""


class Bus:
    """One emulator on a fresh veth pair (`pipebolt vbus up`), named `prefix` + this process's
    pid so that parallel runs never share one; `seed` draws the simulated cell's hole as
    `pipebolt demo --seed` does (None: the configured seed). The emulator pins itself to the
    last CPU it may use; `cpu` chooses that CPU."""

    def __init__(self, prefix: str, seed: int | None = None, cpu: int | None = None):
        self.name = f"{prefix}{os.getpid() % 100000}"
        extra = [] if seed is None else ["--seed", str(seed)]
        pin = [] if cpu is None else ["taskset", "-c", str(cpu)]
        cmd = [*pin, *PIPEBOLT, "vbus", "up", "--name", self.name, *extra]
        r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=120)
        if r.returncode != 0:
            raise RuntimeError(f"pipebolt vbus up --name {self.name} failed:\n{r.stdout}{r.stderr}")
        self.ifname = r.stdout.strip().splitlines()[-1].removeprefix("interface: ")
        self.control = VBUS_STATE / self.name / "control.sock"
        self.pid = int((VBUS_STATE / self.name / "pid").read_text())
        self.cpus = os.sched_getaffinity(self.pid)  # the emulator pins itself to one CPU

    @property
    def taskset(self) -> list[str]:
        """`taskset -c CPUS`: a command prefix that keeps a master off the emulator's CPU. A
        SCHED_FIFO master sharing that CPU with it loses frames (ethercat.md, section 2);
        [] on a one-CPU machine."""
        free = os.sched_getaffinity(0) - self.cpus
        return ["taskset", "-c", ",".join(map(str, sorted(free)))] if free else []

    def fault(self, kind: str, *args) -> dict:
        """A request on the emulator's control socket (a fault kind, `clear` or `stats`)."""
        from backends.vbus.control import request

        answer = request(self.control, kind, *args)
        if not answer.get("ok", True):
            raise RuntimeError(f"vbus fault {kind} {args}: {answer}")
        return answer

    def down(self) -> None:
        cli("vbus", "down", "--name", self.name)

    def __enter__(self) -> Bus:
        return self

    def __exit__(self, *exc) -> None:
        self.down()


# ---- the same assembly on the simulator and over the bus ---------------------------------------
# |bus - sim| allowed per summary figure of the headless demo on the same seed. Measured over
# seeds 0-4 (docs/results.md, "EtherCAT over the virtual bus"); the bounds keep a wide margin.
DEMO_TOLERANCE = {"search_time_s": 0.02, "peak_force_N": 0.5, "turns": 2e-3}
DEMO_OUTPUTS = ("summary.json", "telemetry.csv", "wrench.png")


def headless_demo(
    out: Path, *args: str, prefix: list[str] | None = None, timeout: float = 300.0
) -> dict:
    """`[PREFIX] pipebolt demo --headless --out OUT ARGS...`; its summary.json (RuntimeError if
    the command failed without one)."""
    cmd = [*(prefix or []), *PIPEBOLT, "demo", "--headless", "--out", str(out), *args]
    r = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=timeout)
    path = out / "summary.json"
    if not path.exists():
        raise RuntimeError(f"demo {' '.join(args)} wrote no summary (exit {r.returncode}):\n"
                           f"{r.stdout[-2000:]}{r.stderr[-4000:]}")  # fmt: skip
    return json.loads(path.read_text())


def sim_and_bus_demo(seed: int, out: Path, prefix: str) -> tuple[dict, dict]:
    """The headless demo of `seed` on the simulator (out/sim) and over a fresh virtual bus of
    the same seed (out/bus, the arm at home as a fresh simulator run starts; the demo kept off
    the emulator's CPU, shared_box_config): both summaries."""
    sim = headless_demo(out / "sim", "--seed", str(seed))
    config = shared_box_config(out)
    with Bus(prefix, seed=seed) as bus:
        args = ["--backend", "ethercat", "--ifname", bus.ifname, "--ethercat-config", str(config)]
        over = headless_demo(out / "bus", *args, prefix=bus.taskset)
    return sim, over


def demo_differences(sim: dict, bus: dict) -> dict[str, float]:
    """|bus - sim| of each figure in DEMO_TOLERANCE (nan when either is missing)."""
    out = {}
    for k in DEMO_TOLERANCE:
        a, b = sim.get(k), bus.get(k)
        out[k] = abs(float(b) - float(a)) if a is not None and b is not None else float("nan")
    return out


@contextlib.contextmanager
def realtime(skip_if_denied: bool = False):
    """SCHED_FIFO 1 for the calling thread (the controller's loop asks for 50), pinned off the
    virtual bus emulator's CPU (it pins itself to the last one), as on a cell. Without the
    permission: PermissionError, or a pytest skip with skip_if_denied."""
    cpus = os.sched_getaffinity(0)
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(1))
    except PermissionError:
        if not skip_if_denied:
            raise
        import pytest

        pytest.skip("SCHED_FIFO not permitted")
    if len(cpus) > 1:
        os.sched_setaffinity(0, cpus - {max(cpus)})
    try:
        yield
    finally:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
        os.sched_setaffinity(0, cpus)


def children(pid: int, marker: bytes) -> list[int]:
    """The child processes of `pid` whose command line contains `marker` (Linux /proc)."""
    found = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat", "rb") as f:
                ppid = int(f.read().rpartition(b")")[2].split()[1])
            with open(f"/proc/{entry}/cmdline", "rb") as f:
                cmdline = f.read()
        except OSError:
            continue
        if ppid == pid and marker in cmdline:
            found.append(int(entry))
    return found

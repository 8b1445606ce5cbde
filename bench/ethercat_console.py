"""`bench_ethercat.py --console`: issue 8's target run. `pipebolt serve --backend ethercat` over
the virtual bus at 1 kHz with the console attached (a telemetry websocket client at 30 Hz and
one headless Chromium on the dashboard with the 3D view embedded, as bench_console.py attaches
them), a calibrated assembly started through the API, measured over `seconds` (60 s: the run,
~50 s, then holding).

Figures:
- WKC errors and frames lost: the backend's counters (GET /status `bus`) over the window;
- deadline misses: the controller's own count (GET /status `loop`: a cycle ending after its
  deadline), over the window;
- frame round trip: each process-data frame (LRW) from leaving the master's interface to its
  reply arriving there, from kernel timestamps (SO_TIMESTAMPNS) of a passive packet socket on
  that interface: the wire + emulator part, without the master's user-space wake-up;
- bring-up: open -> OP and the drives' enable, as the backend timed them (status `bus`);
- faults: each kind injected while the controller holds the arm, cycles from the fault showing
  in the inputs to the quick stop in the outputs (the emulator's `stats` events), then `clear`
  and POST /reset.
Baseline, in the same run: the same clients on `pipebolt serve` on the simulator backend
(`baseline_s`), for the ratios of the loop figures.

The bus uses tests/helpers.shared_box_config (30 cycles without a frame before a fault, not 3:
this shared VM stalls the master for up to ~12 ms at times), so stalls show as lost frames
instead of ending the run; serve runs off the emulator's CPU (Bus.taskset).
"""

from __future__ import annotations

import asyncio
import json
import shutil
import socket
import statistics
import struct
import tempfile
import threading
import time
from pathlib import Path

from helpers import (
    CHROMIUM,
    SERVE,
    SHARED_BOX_WKC_ERROR_CYCLES,
    Bus,
    Served,
    api_json,
    launch_chromium,
    shared_box_config,
)

TOKEN = "bench-ethercat-console-0123"
# kind, args; the WKC/frame kinds last longer than the shared box's 30-cycle debounce
FAULTS = [
    ("drive_fault", [3, "0x2310"]),
    ("sensor_status", ["0x80000004"]),
    ("sensor_stall", []),
    ("following_error", [2, 900000]),
    ("wkc_short", [4, SHARED_BOX_WKC_ERROR_CYCLES + 10]),
    ("leave_op", [5]),
    ("drop_frames", [SHARED_BOX_WKC_ERROR_CYCLES + 10]),
]
# detected after a debounce by design: the targets are held from the first short/lost cycle
# (the emulator records that hold), the fault after wkc_error_cycles; a stalled counter is
# stale data after sensor_stale_cycles
DEBOUNCED = {
    "wkc_short": f"targets held, fault after {SHARED_BOX_WKC_ERROR_CYCLES} cycles",
    "drop_frames": f"targets held, fault after {SHARED_BOX_WKC_ERROR_CYCLES} cycles",
    "sensor_stall": "sensor_stale_cycles = 10 unchanged counters",
}
ETH_P_ALL = 0x0003
ECAT_TYPE = (0x88A4).to_bytes(2, "big")
SO_TIMESTAMPNS = 35  # linux/asm-generic/socket.h (SCM_TIMESTAMPNS the same)
PACKET_OUTGOING = 4
LRW = 0x0C


def http(method: str, url: str, body: dict | None = None) -> tuple[int, dict | list]:
    return api_json(method, url, TOKEN, body)


def pct(xs: list[float], q: float) -> float:
    v = sorted(xs)
    return v[min(len(v) - 1, round(q / 100 * (len(v) - 1)))] if v else float("nan")


class FrameTimes(threading.Thread):
    """Round trips of the LRW frames on `ifname` [us], paired by datagram index."""

    def __init__(self, ifname: str):
        super().__init__(daemon=True, name="frame-times")
        # ETH_P_ALL: the kernel hands outgoing frames only to all-protocol taps
        self.sock = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
        self.sock.bind((ifname, ETH_P_ALL))
        self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self.sock.settimeout(0.2)
        self.rtt_us: list[float] = []
        self.unanswered = 0
        self.recording = False
        self._done = threading.Event()

    def run(self) -> None:
        sent: dict[int, float] = {}
        while not self._done.is_set():
            try:
                data, anc, _flags, addr = self.sock.recvmsg(2048, 64)
            except TimeoutError:
                continue
            if len(data) < 18 or data[12:14] != ECAT_TYPE or data[16] != LRW:
                continue
            ts = next(
                (
                    s + ns * 1e-9
                    for level, kind, raw in anc
                    if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS
                    for s, ns in [struct.unpack("qq", raw[:16])]
                ),
                None,
            )
            if ts is None:
                continue
            idx = data[17]
            if addr[2] == PACKET_OUTGOING:
                if idx in sent and self.recording:
                    self.unanswered += 1
                sent[idx] = ts
            elif idx in sent:
                t0 = sent.pop(idx)
                if self.recording:
                    self.rtt_us.append((ts - t0) * 1e6)

    def stop(self) -> None:
        self._done.set()
        self.join(2.0)
        self.sock.close()


class TelemetryClient(threading.Thread):
    """A websocket client on /api/v1/telemetry, as the dashboard's; counts messages."""

    def __init__(self, api_port: int, rate_hz: float = 30.0):
        super().__init__(daemon=True, name="telemetry-client")
        self.url = f"ws://127.0.0.1:{api_port}/api/v1/telemetry?rate_hz={rate_hz}&token={TOKEN}"
        self.messages = 0
        self.latency_ms: list[float] = []
        self._done = threading.Event()

    def run(self) -> None:
        asyncio.run(self._read())

    async def _read(self) -> None:
        import websockets

        async with websockets.connect(self.url) as ws:
            while not self._done.is_set():
                try:
                    msg = json.loads(await asyncio.wait_for(ws.recv(), 1.0))
                except TimeoutError:
                    continue
                if msg.get("type") == "telemetry":
                    self.messages += 1
                    if "mono" in msg:
                        self.latency_ms.append(1e3 * (time.monotonic() - msg["mono"]))

    def stop(self) -> None:
        self._done.set()
        self.join(5.0)


def window(served: Served, seconds: float, frames: FrameTimes | None) -> dict:
    """The console attached, a run started, `seconds` measured: loop and bus figures."""
    client = TelemetryClient(served.api_port)
    client.start()
    browser_note = "no browser"
    try:
        if Path(CHROMIUM).exists():
            from playwright.sync_api import sync_playwright

            with sync_playwright() as p:
                browser = launch_chromium(p)
                page = browser.new_page()
                # logged in as the dashboard is after its token was entered (reads need one)
                page.add_init_script(f"localStorage.setItem('pipebolt.token', '{TOKEN}')")
                page.goto(f"{served.url}/#view3d=on")  # drawn, also in software WebGL
                page.wait_for_timeout(3000)  # the dashboard connects, the 3D view loads
                browser_note = "one Chromium on the dashboard (3D view embedded)"
                out = _measure(served, seconds, frames)
                browser.close()
        else:
            browser_note = f"no browser ({CHROMIUM} not found)"
            out = _measure(served, seconds, frames)
    finally:
        client.stop()
    out["telemetry_messages"] = client.messages
    out["telemetry_p50_ms"] = pct(client.latency_ms, 50)
    out["clients"] = f"telemetry websocket at 30 Hz + {browser_note}"
    return out


def _measure(served: Served, seconds: float, frames: FrameTimes | None) -> dict:
    _, s0 = http("GET", f"{served.api}/status")
    code, body = http("POST", f"{served.api}/start")
    if code != 200:
        raise SystemExit(f"start refused: {code} {body}")
    if frames is not None:
        frames.recording = True
    states, t_end = [], time.monotonic() + seconds
    while time.monotonic() < t_end:
        time.sleep(0.5)
        _, st = http("GET", f"{served.api}/status")
        if not states or states[-1] != st["state"]:
            states.append(st["state"])
    if frames is not None:
        frames.recording = False
    _, s1 = http("GET", f"{served.api}/status")
    cycles = s1["loop"]["cycles"] - s0["loop"]["cycles"]
    overruns = s1["loop"]["overruns"] - s0["loop"]["overruns"]
    out = {
        "states": states,
        "result": s1.get("result"),
        "fault": s1.get("fault"),
        "cycles": cycles,
        "overruns": overruns,
        "miss_pct": 100 * overruns / max(cycles, 1),
        "p99_cycle_us": s1["loop"]["p99_cycle_us"],
        "max_cycle_us": s1["loop"]["max_cycle_us"],
        "priority": s1.get("priority"),
    }
    if "bus" in s1:
        out["wkc_errors"] = s1["bus"]["wkc_errors"] - s0["bus"]["wkc_errors"]
        out["frames_lost"] = s1["bus"]["frames_lost"] - s0["bus"]["frames_lost"]
        out["bus"] = s1["bus"]
    return out


def wait_state(served: Served, states: tuple[str, ...], timeout: float) -> dict:
    end = time.monotonic() + timeout
    while True:
        _, st = http("GET", f"{served.api}/status")
        if st.get("state") in states or time.monotonic() > end:
            return st
        time.sleep(0.05)


def fault_phase(served: Served, bus: Bus) -> list[dict]:
    out = []
    for kind, args in FAULTS:
        if wait_state(served, ("idle",), 2.0)["state"] != "idle":
            http("POST", f"{served.api}/reset")
        event = bus.fault(kind, *args)["event"]
        st = wait_state(served, ("fault",), 5.0)
        time.sleep(0.1)  # the quick stop goes out, the emulator records it
        ev = next(e for e in bus.fault("stats")["events"] if e["id"] == event)
        bus.fault("clear")
        time.sleep(0.1)
        t0, code, body = time.monotonic(), 0, {}
        while time.monotonic() - t0 < 5.0:
            code, body = http("POST", f"{served.api}/reset")
            if code == 200:
                break
            time.sleep(0.2)
        out.append(
            {
                "kind": kind,
                "state": st.get("state"),
                "cause": (st.get("fault") or {}).get("reason", ""),
                "reaction": ev.get("reaction"),
                "cycles": ev.get("cycles_to_reaction"),
                "reset": code,
                "reset_s": time.monotonic() - t0,
                "reset_detail": "" if code == 200 else body.get("detail", ""),
            }
        )
    return out


def run_console(seconds: float, baseline_s: float) -> None:
    data = Path(tempfile.mkdtemp(prefix="bench-ethercat-console-"))
    try:
        base_dir = data / "sim"
        base_dir.mkdir()
        served = Served(base_dir, TOKEN, timeout=90.0)
        try:
            base = window(served, baseline_s, None)
        finally:
            served.close()
        with Bus("e2ec") as bus:
            config = shared_box_config(data)
            backend = f"--backend ethercat --ifname {bus.ifname} --ethercat-config {config}"
            template = " ".join([*bus.taskset, SERVE, backend])
            bus_dir = data / "bus"
            bus_dir.mkdir()
            t0 = time.monotonic()
            served = Served(bus_dir, TOKEN, template=template, timeout=120.0)
            serve_ready_s = time.monotonic() - t0
            frames = FrameTimes(bus.ifname)
            frames.start()
            try:
                run = window(served, seconds, frames)
                faults = fault_phase(served, bus)
                net = bus.fault("stats").get("net", {})
            finally:
                frames.stop()
                served.close()
        report(seconds, baseline_s, base, run, faults, frames, net, serve_ready_s, bus)
    finally:
        shutil.rmtree(data, ignore_errors=True)


def report(seconds, baseline_s, base, run, faults, frames, net, serve_ready_s, bus) -> None:
    b = run["bus"]
    print(f"== console over the virtual bus ({run['clients']}), loop {run['priority']}")
    print(f"   serve off the emulator's CPU {sorted(bus.cpus)}: {' '.join(bus.taskset)}")
    print(
        f"  bring-up (backend): open -> OP {b['open_to_op_s'] * 1e3:.0f} ms, + enable "
        f"{b['enable_s'] * 1e3:.0f} ms = {(b['open_to_op_s'] + b['enable_s']) * 1e3:.0f} ms "
        f"(target < 5000 ms); serve ready after {serve_ready_s:.1f} s"
    )
    print(
        f"  {seconds:g} s window: states {' -> '.join(run['states'])}, result {run['result']}"
        f"{', fault ' + run['fault']['reason'] if run['fault'] else ''}"
    )
    print(
        f"  WKC errors {run['wkc_errors']}, frames lost {run['frames_lost']} in {run['cycles']}"
        f" cycles (target 0 WKC errors)"
    )
    print(
        f"  deadline misses {run['overruns']} / {run['cycles']} = {run['miss_pct']:.3f} % "
        f"(target <= 0.5 %); baseline (simulator, same clients, {baseline_s:g} s) "
        f"{base['miss_pct']:.3f} %"
    )
    print(
        f"  cycle p99 {run['p99_cycle_us']:.0f} us (x{run['p99_cycle_us'] / base['p99_cycle_us']:.2f}"
        f" the baseline {base['p99_cycle_us']:.0f} us), max {run['max_cycle_us']:.0f} us"
    )
    rtt = frames.rtt_us
    print(
        f"  frame round trip on the wire (kernel timestamps, {len(rtt)} LRW frames): p50 "
        f"{pct(rtt, 50):.0f} us, p99 {pct(rtt, 99):.0f} us, max {max(rtt, default=0):.0f} us; "
        f"emulator processing p50 {net.get('processing_median_us', float('nan')):.0f} us, p99 "
        f"{net.get('processing_p99_us', float('nan')):.0f} us"
    )
    print(
        f"  telemetry: {run['telemetry_messages']} messages, latency p50 "
        f"{run['telemetry_p50_ms']:.1f} ms (baseline {base['telemetry_p50_ms']:.1f} ms)"
    )
    print("== faults while holding: cycles from showing in the inputs to the quick stop (emulator)")
    for f in faults:
        extra = f" ({DEBOUNCED[f['kind']]})" if f["kind"] in DEBOUNCED else ""
        reset = "reset ok" if f["reset"] == 200 else f"reset {f['reset']}: {f['reset_detail']}"
        print(
            f"  {f['kind']:16s} {f['reaction'] or '-':10s} {f['cycles']} cycles{extra}; "
            f"{reset} in {f['reset_s']:.2f} s; cause: {f['cause']}"
        )
    direct = [f["cycles"] for f in faults if f["kind"] not in DEBOUNCED and f["cycles"]]
    if direct:
        print(
            f"  median {statistics.median(direct):g} cycles, max {max(direct)} over the directly "
            "detected kinds (target <= 2)"
        )

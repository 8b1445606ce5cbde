"""End to end through the emulated wireless link: `pipebolt serve` behind `pipebolt linkem`,
the dashboard in Chromium through the proxy as the only operator (it renews the lease by
itself). An outage on the link trips the hold; the API and the dashboard show it; Resume on
the dashboard continues the run to a successful end, recorded with its link events."""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import httpx
import pytest
from helpers import CHROMIUM, REPO, SERVE, Served, launch_chromium, wait_for

from pipebolt.linkem import control_sync

pytestmark = pytest.mark.slow

TOKEN = "link-e2e-token-0123456789"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
# 2 s, not the 1 s default: the test shares a small machine with other jobs, and a browser
# starved of CPU for a second is not what it tests (bench/bench_link.py soaks the default)
TIMEOUT_S = 2.0
OUTAGE_S = 3.5


class Linkem:
    """`pipebolt linkem` as a subprocess in front of `target_port`."""

    def __init__(self, target_port: int, *options: str):
        cmd = [sys.executable, "-m", "pipebolt.linkem_cmd", "--listen", "127.0.0.1:0"]
        cmd += ["--target", f"127.0.0.1:{target_port}", "--control", "127.0.0.1:0", *options]
        self.proc = subprocess.Popen(cmd, cwd=REPO, stdout=subprocess.PIPE, text=True)
        ready = json.loads(self.proc.stdout.readline())  # type: ignore[union-attr]
        assert ready["event"] == "ready", ready
        self.port, self.control = ready["port"], ("127.0.0.1", ready["control_port"])

    def command(self, text: str) -> dict:
        return control_sync(self.control, text)

    def close(self) -> None:
        self.proc.terminate()
        try:
            self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def wait(pred, timeout: float, every: float = 0.05, show=None):
    """pred()'s first true value within timeout [s]; show(): what to say when it never is."""
    value = wait_for(pred, timeout, every)
    if value:
        return value
    raise AssertionError(f"not within {timeout} s: {show() if show else ''}")


@pytest.fixture
def station(tmp_path):
    if not Path(CHROMIUM).exists():
        pytest.skip(f"no Chromium at {CHROMIUM}")
    config = tmp_path / "pipebolt.toml"
    config.write_text(
        (REPO / "config" / "pipebolt.toml").read_text()
        + f"\n[controller.operator_link]\nlink_timeout_s = {TIMEOUT_S}\n"
    )
    # --open-reads: the test's own status polls go without a token, so they renew nothing (any
    # authenticated request renews the lease): only the page keeps the run alive
    template = SERVE + f" --config {config} --open-reads"
    # heartbeat=False: the page is the only operator
    served = Served(tmp_path, TOKEN, template=template, heartbeat=False, timeout=240.0)
    link = Linkem(served.api_port, "--latency-ms", "30", "--jitter-ms", "10", "--seed", "9")
    try:
        yield served, link
    finally:
        link.close()
        served.close()


def test_an_outage_holds_the_run_and_resume_on_the_dashboard_finishes_it(station):
    from playwright.sync_api import sync_playwright

    served, link = station
    direct = httpx.Client(base_url=served.api, timeout=10.0)  # no token: renews nothing
    status = lambda: direct.get("/status").json()  # noqa: E731
    with sync_playwright() as p:
        browser = launch_chromium(p)
        page = browser.new_page(viewport={"width": 1400, "height": 1000})
        page.set_default_timeout(60_000)
        # no 3D view: it is same-origin (/view/embed/), so its software WebGL runs on the page's
        # main thread, whose timers send the renewals; on this shared 2-core box it froze them for
        # up to 16 s (measured). The view is tested in test_view_browser.py.
        page.route("**/view/**", lambda route: route.abort())
        errors: list[str] = []
        page.on("pageerror", lambda exc: errors.append(str(exc)))
        page.goto(f"http://127.0.0.1:{link.port}/")  # through the emulated link
        page.fill("#token", TOKEN)
        page.click("#token-form button[type=submit]")
        page.wait_for_function("document.getElementById('link').textContent.includes('live')")
        page.click("#start")
        wait(lambda: status()["state"] == "calibrating", 30, show=status)
        # only the page renews: the run goes on through calibration into the search
        wait(lambda: status()["phase"] in ("search", "hole_found", "screw_in"), 90, 0.2, status)
        assert status()["lease"]["armed"] and status()["state"] == "running"

        outage = link.command(f"outage {OUTAGE_S}")
        assert outage["ok"]
        st = wait(lambda: (s := status())["state"] == "paused" and s, TIMEOUT_S + 2.0, 0.01)
        loss = st["lease"]["last_loss"]
        assert loss["action"] == "hold" and st["lease"]["armed"] is False
        detection = loss["detected_monotonic"] - loss["last_renewal_monotonic"]
        assert TIMEOUT_S < detection <= TIMEOUT_S + 0.1, loss
        assert loss["detected_monotonic"] - outage["t"] <= TIMEOUT_S + 0.1
        phase = st["phase"]
        time.sleep(OUTAGE_S)  # the outage ends: the page hears of it and shows the hold
        assert status()["state"] == "paused" and status()["phase"] == phase
        page.wait_for_selector("#lease-banner:not([hidden]) #resume:not([hidden])")
        banner = page.locator("#lease-text").text_content() or ""
        assert "operator link lost" in banner and "Resume" in banner, banner
        assert page.locator("#state").text_content() == "paused"

        page.click("#resume")
        wait(lambda: status()["state"] == "running", 10)
        page.wait_for_selector("#lease-banner", state="hidden")
        final = wait(lambda: (s := status())["state"] == "idle" and s, 120, 0.2)
        assert final["result"] == "ok", final
        assert not errors, errors
        browser.close()
    run_id = final["run_id"]
    run = wait(lambda: (r := direct.get(f"/runs/{run_id}").json())["state"] != "running" and r, 10)
    assert run["state"] == "finished" and run["success"], run
    kinds = [e["kind"] for e in run["summary"]["link_events"]]
    assert kinds == ["link_lost", "resumed"], kinds
    stats = link.command("stats")
    assert stats["outages"] == 1 and stats["connections"] >= 2
    assert httpx.post(served.api + "/resume", headers=AUTH).status_code == 409  # not paused

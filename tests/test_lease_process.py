"""The watchdog lives in the controller process: when the process that renews the lease over the
link (the server's part: a LinkClient sending `renew`) is killed with SIGKILL mid-run, the
controller holds the run within link_timeout_s + 100 ms; `resume` over the link goes on.
Without --operator-link the same run is not watched at all."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest
from helpers import REPO, start_controller

from pipebolt.link import request_sync

pytestmark = pytest.mark.slow

RENEWER = textwrap.dedent(
    """
    import asyncio, sys
    from pipebolt.link import LinkClient

    async def main(url):
        link = LinkClient(url)
        await link.connect()
        await link.notify("renew", {"who": "server"})
        reply = await link.request("start", {"seed": 1})
        print("started" if reply["ok"] else reply, flush=True)
        while True:  # what the server forwards for its clients, every 50 ms
            await link.notify("renew", {"who": "server"})
            await asyncio.sleep(0.05)

    asyncio.run(main(sys.argv[1]))
    """
)


def status(url: str) -> dict:
    reply = request_sync(url, "status", timeout=5.0)
    assert reply["ok"], reply
    return reply["data"]


def wait(pred, timeout: float):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if value := pred():
            return value
        time.sleep(0.01)
    raise AssertionError(f"not within {timeout} s")


@pytest.mark.parametrize("watched", [True, False])
def test_a_killed_renewer_trips_the_hold(tmp_path, watched):
    args = ("--operator-link",) if watched else ()
    proc, url = start_controller(tmp_path, *args)
    renewer = subprocess.Popen(
        [sys.executable, "-c", RENEWER, url], cwd=REPO, stdout=subprocess.PIPE, text=True
    )
    try:
        assert renewer.stdout.readline().strip() == "started"  # type: ignore[union-attr]
        time.sleep(1.5)  # longer than link_timeout_s: the renewals keep it going
        assert status(url)["state"] == "calibrating"
        os.kill(renewer.pid, signal.SIGKILL)
        killed = time.monotonic()
        if not watched:
            time.sleep(1.5)
            st = status(url)
            assert st["state"] == "calibrating" and st["lease"] == {"enabled": False}
            return
        st = wait(lambda: (s := status(url))["state"] == "paused" and s, 3.0)
        loss = st["lease"]["last_loss"]
        assert loss["action"] == "hold" and loss["last_renewal_monotonic"] <= killed
        # expired means older than timeout_s; the reported age is rounded to 0.1 ms, so an
        # age of 1.00003 s reads 1.0
        assert 1.0 <= loss["age_s"] <= 1.1, loss
        assert loss["detected_monotonic"] - killed <= 1.1
        assert request_sync(url, "resume", timeout=5.0)["ok"]
        assert status(url)["state"] == "calibrating"  # nobody renews: it trips again
        wait(lambda: status(url)["state"] == "paused", 3.0)
        assert request_sync(url, "stop", timeout=5.0)["data"]["state"] == "stopped"
    finally:
        renewer.kill()
        renewer.wait()
        proc.send_signal(signal.SIGTERM)
        proc.wait(20)

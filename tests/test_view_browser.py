"""The 3D view in headless Chromium through `pipebolt serve`'s /view/: the dashboard's embedded
view has no panel (no viser buttons), the standalone /view/ has its panel, and the dashboard's
camera buttons move the embedded view's camera (three.js camera fov and target).

Needs Debian's chromium at /usr/bin/chromium (never `playwright install`); skipped without it
unless CI is set.
"""

from __future__ import annotations

import os
from pathlib import Path

import pytest
from helpers import CHROMIUM, Served, launch_chromium

from server.view_camera import CLOSE_UP_FOV_DEG, OVERVIEW_FOV_DEG

pytestmark = [pytest.mark.browser, pytest.mark.slow]

TOKEN = "view-browser-token-0123456789"
CONNECTED = (
    "() => window.__viserMutable && window.__viserMutable.nodeRefFromName"
    " && Object.keys(window.__viserMutable.nodeRefFromName).some(n => n.startsWith('/robot/'))"
)
FOV = "() => window.__viserMutable.camera && window.__viserMutable.camera.fov"


@pytest.fixture(scope="module")
def served(tmp_path_factory):
    if not Path(CHROMIUM).exists():
        msg = f"{CHROMIUM} missing: apt-get install -y chromium"
        if os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no"):
            pytest.fail(msg + " (CI is set, so this is a failure)")
        pytest.skip(msg)
    try:
        s = Served(
            tmp_path_factory.mktemp("view-browser"),
            TOKEN,
            ready_paths=("/api/v1/config",),
            timeout=180,
        )
    except (RuntimeError, TimeoutError) as exc:
        pytest.fail(str(exc))
    yield s
    s.close()


@pytest.fixture(scope="module")
def browser(served):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = launch_chromium(p)
        yield b
        b.close()


def viser_buttons(frame) -> list[str]:
    return [t.strip() for t in frame.locator("button").all_inner_texts() if t.strip()]


def test_embedded_view_has_no_panel_and_takes_camera_presets(served, browser):
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    page.set_default_timeout(120_000)  # software WebGL on a loaded 2-core box
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(served.url + "/#view3d=on")  # drawn even in software WebGL (else paused)
    page.fill("#token", TOKEN)
    page.click("#token-form button[type=submit]")
    page.wait_for_function(
        "() => (document.getElementById('viser').getAttribute('src') || '')"
        ".includes('/view/embed/')"
    )
    src = page.locator("#viser").get_attribute("src") or ""
    assert src.startswith("/view/embed/") and "token=" in src
    frame = page.frame_locator("#viser")
    frame.locator("canvas").first.wait_for(state="visible")
    embedded = next(f for f in page.frames if "/view/embed/" in f.url)
    assert "token=" not in embedded.url  # the token became a cookie, the address is clean
    embedded.wait_for_function(CONNECTED)
    embedded.wait_for_function(f"() => Math.abs(({FOV})() - {OVERVIEW_FOV_DEG}) < 0.5")
    labels = viser_buttons(embedded)
    for name in ("STOP", "Start", "Calibrate", "Reset", "Overview", "Close-up"):
        assert name not in labels, labels  # no panel: the dashboard has these

    # the dashboard's Close-up button moves this iframe's camera
    page.evaluate("document.querySelector('[data-camera=close_up]').click()")
    page.wait_for_function(
        "() => document.getElementById('view-camera-msg').textContent === 'camera: close-up'"
    )
    embedded.wait_for_function(f"() => Math.abs(({FOV})() - {CLOSE_UP_FOV_DEG}) < 0.5")
    page.evaluate("document.querySelector('[data-camera=overview]').click()")
    embedded.wait_for_function(f"() => Math.abs(({FOV})() - {OVERVIEW_FOV_DEG}) < 0.5")
    assert not errors, errors


def test_standalone_view_keeps_its_panel(served, browser):
    page = browser.new_page(viewport={"width": 1280, "height": 800})
    page.set_default_timeout(120_000)  # software WebGL on a loaded 2-core box
    page.goto(f"{served.url}/view/?token={TOKEN}")
    assert page.url == f"{served.url}/view/"
    page.wait_for_function(CONNECTED)
    page.get_by_role("button", name="STOP").wait_for()
    labels = viser_buttons(page)
    for name in ("STOP", "Start", "Calibrate", "Reset", "Overview", "Close-up"):
        assert name in labels, labels
    page.get_by_role("button", name="Close-up").dispatch_event("click")
    page.wait_for_function(f"() => Math.abs(({FOV})() - {CLOSE_UP_FOV_DEG}) < 0.5")


def test_view_without_credential_is_refused(served, browser):
    page = browser.new_page()
    response = page.goto(f"{served.url}/view/")
    assert response is not None and response.status == 401


def test_software_webgl_starts_the_embedded_view_paused(served, browser):
    """Headless Chromium with --disable-gpu draws WebGL with SwiftShader: the dashboard starts
    its 3D view paused (a same-origin iframe drawn on the CPU stalls the page's Stop button and
    its lease renewals), says why, and Resume 3D draws it; the choice is kept per browser."""
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    page.set_default_timeout(120_000)
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(served.url + "/")
    page.fill("#token", TOKEN)
    page.click("#token-form button[type=submit]")
    page.wait_for_function("() => (document.querySelector('input[name=mass]')?.value ?? '') !== ''")
    renderer = page.evaluate("view3d.renderer()")
    assert page.evaluate("name => view3d.software(name)", renderer), renderer
    assert page.evaluate("view3d.mode()") == "auto"
    assert page.locator("#viser").get_attribute("src") == "about:blank"
    note = page.locator("#view-note")
    assert note.is_visible() and renderer in (note.text_content() or ""), note.text_content()
    assert page.locator("#view-toggle").text_content() == "Resume 3D"

    page.click("#view-toggle")  # an explicit choice: drawn, and kept
    assert (page.locator("#viser").get_attribute("src") or "").startswith("/view/embed/")
    assert note.is_hidden() and page.locator("#view-toggle").text_content() == "Pause 3D"
    assert page.evaluate("view3d.mode()") == "on"
    page.reload()
    page.wait_for_function(
        "() => (document.getElementById('viser').getAttribute('src') || '')"
        ".includes('/view/embed/')"
    )
    page.click("#view-toggle")
    assert page.locator("#viser").get_attribute("src") == "about:blank"
    assert page.evaluate("view3d.mode()") == "off"
    assert "your choice" in (note.text_content() or "")
    page.evaluate("document.getElementById('whoami').textContent = ''")
    page.click("#token-form button[type=submit]")  # a new login reloads a drawn view only
    page.wait_for_function("() => document.getElementById('whoami').textContent !== ''")
    assert page.locator("#viser").get_attribute("src") == "about:blank"
    # the address's fragment sets the mode too, and leaves the address bar clean
    page.goto("about:blank")  # (a fragment alone would not load the page again)
    page.goto(served.url + "/#view3d=auto")
    page.wait_for_function("() => location.hash === ''")
    assert page.evaluate("view3d.mode()") == "auto"
    assert page.locator("#viser").get_attribute("src") == "about:blank"
    assert not errors, errors

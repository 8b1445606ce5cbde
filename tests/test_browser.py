"""The dashboard in headless Chromium against a real `pipebolt serve` on ephemeral ports.

Token -> Start -> the phase advances past approach -> the embedded 3D view renders (pixel
variance of the viser canvas) -> Stop -> state stopped. Needs Debian's chromium at
/usr/bin/chromium (never `playwright install`); skipped without it unless CI is set, where a
missing browser is a failure. PIPEBOLT_TEST_SERVE replaces the serve command (a template with
{python}, {api_port}, {viser_port}, {data_dir} and {token}; helpers.Served), e.g. to point the
test at a stand-in server.
"""

from __future__ import annotations

import io
import json
import os
import time
import urllib.request
from pathlib import Path

import numpy as np
import pytest
from helpers import CHROMIUM, NOMINAL_PHASES, Served, launch_chromium

from pipebolt.tokens_file import Role, TokensFile, make_entry

pytestmark = [pytest.mark.browser, pytest.mark.slow]

TOKEN = "browser-test-token-0123456789"  # PIPEBOLT_TOKEN: the engineer
VIEWER_TOKEN = "browser-viewer-token-0123456789abcdef"  # "vic" in tokens.json
PAST_APPROACH = set(NOMINAL_PHASES[NOMINAL_PHASES.index("search") :])


def _in_ci() -> bool:
    return os.environ.get("CI", "").strip().lower() not in ("", "0", "false", "no")


@pytest.fixture(scope="module")
def chromium_path() -> str:
    if not Path(CHROMIUM).exists():
        msg = f"{CHROMIUM} missing: apt-get install -y chromium"
        if _in_ci():
            pytest.fail(msg + " (CI is set, so this is a failure)")
        pytest.skip(msg)
    return CHROMIUM


@pytest.fixture(scope="module")
def serve(tmp_path_factory, chromium_path):
    kw = {}
    if "PIPEBOLT_TEST_SERVE" in os.environ:
        kw["template"] = os.environ["PIPEBOLT_TEST_SERVE"]
    data_dir = tmp_path_factory.mktemp("serve-data")
    with TokensFile.in_dir(data_dir).editing() as entries:
        entries.append(make_entry("vic", Role.VIEWER, VIEWER_TOKEN))
    try:
        served = Served(
            data_dir,
            TOKEN,
            ready_paths=("/api/v1/config", "/"),
            timeout=180.0,  # a shared 2-core box under load starts viser slowly
            **kw,
        )
    except (RuntimeError, TimeoutError) as exc:
        pytest.fail(str(exc))
    yield served.api_port, served.viser_port
    served.close()


@pytest.fixture(scope="module")
def browser(chromium_path):
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = launch_chromium(p)
        yield b
        b.close()


def _get_json(url: str, token: str = TOKEN):
    req = urllib.request.Request(url, headers={"Authorization": f"Bearer {token}"})
    with urllib.request.urlopen(req, timeout=5) as r:
        return json.load(r)


def _pixel_std(png: bytes) -> float:
    from PIL import Image

    img = np.asarray(Image.open(io.BytesIO(png)).convert("L"), dtype=float)
    return float(img.std())


def _texts(page) -> str:
    ids = ("state", "phase", "result", "link", "command-msg", "alarm-text")
    return ", ".join(f"{i}={page.locator('#' + i).text_content()!r}" for i in ids)


def _wait(page, expression: str, timeout_s: float, arg=None) -> None:
    """page.wait_for_function, failing with what the dashboard shows."""
    from playwright.sync_api import TimeoutError as PlaywrightTimeout

    try:
        page.wait_for_function(expression, arg=arg, timeout=timeout_s * 1000)
    except PlaywrightTimeout:
        pytest.fail(f"timed out after {timeout_s:g} s waiting for {expression}: {_texts(page)}")


def test_dashboard_start_view_stop(serve, browser):
    api_port, _ = serve
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    page.set_default_timeout(60_000)  # software WebGL on a busy 2-core box is slow to settle
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(f"http://127.0.0.1:{api_port}/#view3d=on")  # drawn even in software WebGL

    page.fill("#token", TOKEN)
    page.press("#token", "Enter")  # Enter applies it, as Save does
    _wait(page, "document.getElementById('link').textContent.includes('live')", 30)
    assert page.locator("#whoami").text_content() == "engineer (engineer)"
    stop_box = page.locator("#stop").bounding_box()
    assert stop_box and stop_box["width"] >= 120 and stop_box["height"] >= 80

    page.click("#start")
    _wait(page, "document.getElementById('command-msg').textContent !== 'start...'", 30)
    assert page.locator("#command-msg").text_content() == "start: accepted", page.locator(
        "#command-msg"
    ).text_content()
    phase_js = "names => names.includes(document.getElementById('phase').textContent)"
    _wait(page, phase_js, 120, arg=sorted(PAST_APPROACH))

    # the 3D view: the iframe shows /view/embed/<key>/ of the API server, its canvas not blank
    assert (page.locator("#viser").get_attribute("src") or "").startswith("/view/embed/")
    frame = page.frame_locator("#viser")
    canvas = frame.locator("canvas").first
    canvas.wait_for(state="visible", timeout=30_000)
    viser_frame = next(f for f in page.frames if "/view/embed/" in f.url)
    viser_frame.wait_for_function(
        "() => window.__viserMutable && window.__viserMutable.nodeRefFromName"
        " && Object.keys(window.__viserMutable.nodeRefFromName).some(n => n.startsWith('/robot/'))",
        timeout=30_000,
    )
    time.sleep(1.0)  # a few rendered frames
    std = _pixel_std(canvas.screenshot())
    assert std > 5.0, f"3D canvas looks blank (pixel std {std:.2f})"

    # the telemetry stream stays within the per-browser budget
    rate = page.locator("#rate").text_content() or ""
    assert rate.endswith("kB/s") and float(rate.split()[0]) < 100.0, rate

    page.click("#stop")
    _wait(page, "document.getElementById('state').textContent === 'stopped'", 30)
    assert not errors, errors


def test_gains_editor_is_built_from_config(serve, browser):
    """Axis names, fields and bounds come from GET /config: a value out of bounds is refused in
    the page with the bound's words, a good one is applied."""
    api_port, _ = serve
    base = f"http://127.0.0.1:{api_port}/api/v1"
    cfg = _get_json(f"{base}/config")
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    page.set_default_timeout(60_000)  # a busy 2-core box
    # no 3D view here: its software WebGL would only slow the page down
    page.route(f"http://127.0.0.1:{api_port}/view/**", lambda route: route.abort())
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(f"http://127.0.0.1:{api_port}/")
    page.fill("#token", TOKEN)
    page.click("#token-form button[type=submit]")
    # the editor is built after the login (POST /session) and GET /config: wait for a value
    _wait(page, "(document.querySelector('input[name=mass]')?.value ?? '') !== ''", 30)
    assert page.locator("#gains-head th").all_text_contents()[1:] == cfg["axes"]
    vectors = [n for n, b in cfg["gain_bounds"].items() if b["size"] == 6]
    assert page.locator("#gains-rows th").all_text_contents() == vectors
    assert page.locator("#gains-rows input").count() == 6 * len(vectors)
    gains = _get_json(f"{base}/gains")
    mass_z = page.locator('input[name=mass][data-index="2"]')
    assert float(mass_z.input_value()) == gains["mass"][2]

    mass_z.fill("-1")
    page.click("#gains-form button[type=submit]")
    text = page.locator('.field-error[data-field="mass"]').text_content()
    assert text == f"mass[2] (z) = -1: must be {cfg['gain_bounds']['mass']['allowed']}"
    page.click("#gains-reload")  # refills the form and clears the error in one step
    _wait(page, "document.querySelector('.field-error[data-field=mass]').textContent === ''", 20)
    assert float(mass_z.input_value()) == gains["mass"][2]
    cutoff = page.locator("#g-filter_cutoff_hz")
    cutoff.fill("40")
    page.click("#gains-form button[type=submit]")
    _wait(page, "document.getElementById('gains-msg').textContent !== ''", 20)
    assert page.locator("#gains-msg").text_content() == "applied: filter_cutoff_hz", (
        page.locator("#gains-msg").text_content(),
        page.locator(".field-error").all_text_contents(),
    )
    assert _get_json(f"{base}/gains")["filter_cutoff_hz"] == 40.0
    assert not errors, errors


def test_roles_grey_out_buttons_and_audit_panel(serve, browser):
    """A viewer token: the role is shown, Start/Calibrate/Reset/Apply are greyed out (STOP is
    not), the audit panel is hidden; the engineer token shows the panel with its entries."""
    api_port, viser_port = serve
    page = browser.new_page(viewport={"width": 1400, "height": 1000})
    page.set_default_timeout(60_000)
    page.route(f"http://127.0.0.1:{viser_port}/**", lambda route: route.abort())
    errors: list[str] = []
    page.on("pageerror", lambda exc: errors.append(str(exc)))
    page.goto(f"http://127.0.0.1:{api_port}/")
    assert page.locator("#whoami").text_content() == "not logged in"
    page.fill("#token", VIEWER_TOKEN)
    page.press("#token", "Enter")
    _wait(page, "document.getElementById('whoami').textContent === 'vic (viewer)'", 30)
    for button in ("#start", "#calibrate", "#reset", "#gains-apply"):
        assert page.locator(button).is_disabled(), button
    assert page.locator("#stop").is_enabled()
    assert page.locator("#audit-panel").is_hidden()
    _wait(page, "document.getElementById('link').textContent.includes('live')", 30)  # cookie

    page.fill("#token", TOKEN)
    page.click("#token-form button[type=submit]")
    _wait(page, "document.getElementById('whoami').textContent === 'engineer (engineer)'", 30)
    assert page.locator("#start").is_enabled() and page.locator("#gains-apply").is_enabled()
    _wait(page, "document.querySelectorAll('#audit-rows tr td').length > 1", 30)
    rows = page.locator("#audit-rows tr").all_text_contents()
    assert any("POST /api/v1/session" in row and "vic (viewer)" in row for row in rows), rows
    assert not errors, errors

"""The live dashboard in headless Chromium, fed only by Zenoh, and its survival of the stack restarting.

Needs Debian's chromium (installed here with apt-get if missing) and the Python package playwright
(`pip install 'tethersim[dashboard,test]'`; playwright's own browser download is not used).
"""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tempfile
import time
from pathlib import Path

import pytest
from telemetry_procs import FAKE_VEHICLE, ROOT, TETHERSIM, wait_for

# Alone, as the fleet page's test: beside the other worker's stacks on a slow host, Chromium was starved
# (a screenshot of the page timed out at 30 s; once its socket closed, see docs/telemetry.md).
pytestmark = [pytest.mark.integration, pytest.mark.serial]

CHROMIUM = Path("/usr/bin/chromium")
CHROMIUM_FLAGS = ["--headless", "--no-sandbox", "--disable-gpu", "--no-first-run",
                  "--disable-background-networking", "--disable-component-update", "--disable-sync"]
ARTIFACTS = ROOT / "test-artifacts"
VEHICLE = FAKE_VEHICLE
PAGE_ERRORS: list[str] = []  # uncaught JavaScript errors of the page under test


def find_chromium() -> Path:
    """Debian's chromium, installed with apt-get when missing; a clear failure when that cannot be done."""
    found = CHROMIUM if CHROMIUM.exists() else (Path(p) if (p := shutil.which("chromium")) else None)
    if found is not None:
        return found
    if os.geteuid() == 0 and shutil.which("apt-get"):
        subprocess.run(["apt-get", "update"], capture_output=True, timeout=300)
        subprocess.run(["apt-get", "install", "-y", "chromium"], capture_output=True, timeout=600,
                       env={**os.environ, "DEBIAN_FRONTEND": "noninteractive"})
        if CHROMIUM.exists():
            return CHROMIUM
    pytest.fail("the dashboard test needs Debian's chromium at /usr/bin/chromium: run "
                "`apt-get update && apt-get install -y chromium` as root")


@pytest.fixture(scope="module")
def browser_context():
    try:
        from playwright.sync_api import sync_playwright
    except ModuleNotFoundError:
        pytest.fail("the dashboard test needs the Python package playwright: "
                    "pip install 'playwright>=1.45,<2' (not its browser download: Debian's chromium is used)")
    executable = find_chromium()
    with tempfile.TemporaryDirectory(prefix="tethersim-chromium-") as profile, sync_playwright() as p:
        context = p.chromium.launch_persistent_context(
            profile, executable_path=str(executable), headless=True, args=CHROMIUM_FLAGS,
            viewport={"width": 1600, "height": 1000})
        try:
            yield context
        finally:
            context.close()


@pytest.fixture(scope="module")
def live(fake_stack):
    """A dashboard fed by the shared stand-in stack (truth publisher, fake vehicle, mirror)."""
    dashboard = fake_stack["start"]("dashboard", [*TETHERSIM, "dashboard", "--port", "0",
                                                  "--connect", fake_stack["endpoint"], "--vehicle", VEHICLE])
    address = re.compile(r"on (http://127\.0\.0\.1:\d+/)")
    url = wait_for(lambda: (m := address.search(dashboard.output())) and m[1], 30)
    assert url, f"the dashboard did not start:\n{dashboard.output()}"
    yield {"url": url, "truth": fake_stack["truth"], "dashboard": dashboard}
    dashboard.stop()


def shown(page) -> dict:
    """What a person reads on the page right now."""
    values = page.evaluate("""() => Object.fromEntries(
        ["sim-time", "mode", "armed", "altitude", "tension", "rtf", "connection"].map(
            id => [id, document.getElementById(id).textContent]))""")
    values["points"] = page.evaluate("document.getElementById('chart-altitude').data[0].x.length")
    values["newest"] = page.evaluate("""() => { const x = document.getElementById('chart-altitude').data[0].x;
        return x.length ? new Date(x[x.length - 1]).getTime() : null; }""")
    values["tether_nodes"] = page.evaluate("document.getElementById('view3d').data[0].x.length")
    return values


@pytest.fixture(scope="module")
def page(live, browser_context):
    """One page for the module, opened once: the restart test checks that it recovers without a reload."""
    page = browser_context.new_page()
    PAGE_ERRORS.clear()
    page.on("pageerror", lambda exc: PAGE_ERRORS.append(str(exc)))
    page.goto(live["url"])
    yield page
    page.close()


def test_dashboard_shows_live_changing_data(page, live):
    page.wait_for_function("""() => window.tethersimDashboard.frames > 5
        && document.getElementById('mode').textContent === 'AUTO.LOITER'
        && document.getElementById('view3d').data !== undefined""", timeout=45_000)
    first = shown(page)
    time.sleep(1.0)
    second = shown(page)
    ARTIFACTS.mkdir(exist_ok=True)
    page.screenshot(path=str(ARTIFACTS / "dashboard.png"))
    assert not PAGE_ERRORS, PAGE_ERRORS
    assert first["sim-time"] != second["sim-time"] and float(second["sim-time"]) > float(first["sim-time"])
    assert first["altitude"] != second["altitude"]  # the fake vehicle bobs between 1.5 and 2.5 m
    assert 1.4 < float(second["altitude"]) < 2.6
    assert second["connection"] == "live", live["dashboard"].output()[-3000:]  # why the page left, if it did
    assert second["armed"] in ("ARMED", "disarmed")
    assert float(second["rtf"]) == pytest.approx(1.0)
    # The time series moves on at the frame rate (once its 60 s window is full it holds a steady count).
    assert second["points"] >= first["points"] >= 5 and second["newest"] > first["newest"]
    assert second["tether_nodes"] == 21  # vehicle + 20 links' nodes of the default tether


def test_dashboard_survives_the_publisher_restarting(live, page):
    page.wait_for_function("window.tethersimDashboard.frames > 5 "
                           "&& window.tethersimDashboard.last.truth_age < 1", timeout=45_000)
    pid = live["dashboard"].pid
    live["truth"].kill()  # the process that owns the Zenoh endpoint goes away
    page.wait_for_function("window.tethersimDashboard.last.truth_age > 1.2", timeout=30_000)
    stalled = shown(page)["sim-time"]
    time.sleep(0.5)
    assert shown(page)["sim-time"] == stalled  # nothing new while it is down
    live["truth"].start()
    page.wait_for_function(f"""() => window.tethersimDashboard.last.truth_age < 0.5
        && document.getElementById('sim-time').textContent !== '{stalled}'""", timeout=45_000)
    before = shown(page)["sim-time"]
    time.sleep(0.6)
    after = shown(page)
    assert after["sim-time"] != before and after["connection"] == "live"
    assert live["dashboard"].alive() and live["dashboard"].pid == pid  # the same dashboard, never restarted
    assert not PAGE_ERRORS, PAGE_ERRORS
    page.screenshot(path=str(ARTIFACTS / "dashboard-after-restart.png"))

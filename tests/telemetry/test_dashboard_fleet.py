"""The dashboard with two real vehicles (`tethersim up --vehicles 2`) in headless Chromium: it lists
both, the user chooses the second and sees its data, and charts whose values stand still are not
redrawn every frame.

drone2 is flown to 3 m by a pymavlink ground station while drone1 stays landed and disarmed, so
what the page shows tells the two apart.
"""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "autopilot"))  # the fleet's port helper
from stack_procs import free_port_block
from telemetry_procs import ROOT, free_port, wait_for
from test_dashboard import ARTIFACTS, CHROMIUM_FLAGS, find_chromium

os.environ.setdefault("MAVLINK20", "1")  # the vehicles speak MAVLink 2; before mavutil loads
from pymavlink import mavutil

# Alone: a page of ten live charts in Chromium beside two stacks needs the machine. Beside the other
# worker's tests it took 95 - 148 s (38 s alone), and once the page did not answer a click in 30 s.
pytestmark = [pytest.mark.integration, pytest.mark.serial]
M = mavutil.mavlink


def fly_to(conn, system: int, altitude: float, timeout: float = 120.0) -> None:
    """Arm and take off one vehicle of the fleet by its system id (NAV_TAKEOFF p7 is AMSL, as PX4's)."""
    deadline = time.monotonic() + timeout
    last_beat = 0.0
    home = None
    prearm_ok = False
    stage = "wait"
    while time.monotonic() < deadline:
        if time.monotonic() - last_beat > 0.5:
            last_beat = time.monotonic()
            conn.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        msg = conn.recv_match(blocking=True, timeout=0.2)
        if msg is None or msg.get_srcSystem() != system or msg.get_srcComponent() != 1:
            continue
        kind = msg.get_type()
        if kind == "HOME_POSITION":
            home = msg.altitude * 1e-3
        elif kind == "SYS_STATUS":
            prearm_ok = bool(msg.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK)
        if stage == "wait" and home is not None and prearm_ok:
            conn.mav.command_long_send(system, 1, M.MAV_CMD_COMPONENT_ARM_DISARM, 0, 1, 0, 0, 0, 0, 0, 0)
            stage = "arming"
        elif stage == "arming" and kind == "COMMAND_ACK" and msg.command == M.MAV_CMD_COMPONENT_ARM_DISARM:
            assert msg.result == M.MAV_RESULT_ACCEPTED
            conn.mav.command_long_send(system, 1, M.MAV_CMD_NAV_TAKEOFF, 0, 0, 0, 0, math.nan, math.nan,
                                       math.nan, home + altitude)
            stage = "taking off"
        elif stage == "taking off" and kind == "COMMAND_ACK" and msg.command == M.MAV_CMD_NAV_TAKEOFF:
            assert msg.result == M.MAV_RESULT_ACCEPTED
            stage = "climbing"
        elif stage == "climbing" and kind == "GLOBAL_POSITION_INT":
            if msg.relative_alt * 1e-3 > altitude - 0.4:
                return
    raise AssertionError(f"system {system} did not reach {altitude} m (stage {stage})")


def header(page) -> dict:
    return page.evaluate("""() => ({
        vehicle: document.getElementById('vehicle').value,
        options: [...document.getElementById('vehicle').options].map(o => o.value),
        altitude: document.getElementById('altitude').textContent,
        mode: document.getElementById('mode').textContent,
        armed: document.getElementById('armed').textContent,
        frames: window.tethersimDashboard.frames,
        passes: window.tethersimDashboard.passes,
        draws: JSON.parse(JSON.stringify(window.tethersimDashboard.draws)),
        last: window.tethersimDashboard.last.vehicle,
        histories: window.tethersimDashboard.histories,
        t: window.tethersimDashboard.last.t})""")


def chart_data(page, chart: str, since: float) -> dict:
    """A chart's buffered values after wall time `since` (s), and how often they moved there as the page
    judges it (its own `moved`: appeared, disappeared, or changed beyond 1e-4; a buffer's first values
    appear)."""
    return page.evaluate("""([id, since]) => {
        const b = window.tethersimDashboard.buffers[id];
        const moved = window.tethersimDashboard.moved;
        let moves = b && b.x.length && b.x[0] > since * 1000 ? 1 : 0;
        const values = [];
        for (let k = 1; b && k < b.x.length; k++) {
            if (b.x[k] <= since * 1000) continue;
            if (b.ys.some(y => moved(y[k - 1], y[k]))) moves++;
            for (const y of b.ys) values.push(y[k]);
        }
        return {moves, values};
    }""", [chart, since])


def test_choose_the_second_vehicle_and_see_its_data_redrawing_only_what_changed():
    qgc = free_port(socket.SOCK_DGRAM)
    http = free_port(socket.SOCK_STREAM)
    # At real time: two unpaced stacks took both cores from Chromium, whose page then needed 36 s to
    # show its first frames (the test 100 s of wall and 175 s of CPU alone; 38 s and 48 s at --speed 1).
    proc = subprocess.Popen(
        [sys.executable, "-m", "scenarios.cli", "up", "--vehicles", "2", "--speed", "1",
         "--sim-port", str(free_port_block(2, socket.SOCK_STREAM)),
         "--gcs-port", str(free_port_block(2, socket.SOCK_DGRAM)), "--qgc-port", str(qgc),
         "--api-port", str(free_port_block(2, socket.SOCK_DGRAM)),
         "--mavsdk-port", str(free_port_block(2, socket.SOCK_DGRAM)),
         "--zenoh", f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}", "--dashboard-port", str(http),
         "--no-foxglove"],
        cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    conn = mavutil.mavlink_connection(f"udpin:127.0.0.1:{qgc}", source_system=255, source_component=190)
    errors: list[str] = []
    try:
        fly_to(conn, 2, 3.0)
        from playwright.sync_api import sync_playwright

        with tempfile.TemporaryDirectory(prefix="tethersim-chromium-") as profile, sync_playwright() as p:
            context = p.chromium.launch_persistent_context(
                profile, executable_path=str(find_chromium()), headless=True, args=CHROMIUM_FLAGS,
                viewport={"width": 1600, "height": 1000})
            try:
                page = context.new_page()
                page.on("pageerror", lambda exc: errors.append(str(exc)))
                url = f"http://127.0.0.1:{http}/"
                assert wait_for(lambda: _answers(url), 60), f"nothing serves {url}"
                page.goto(url)
                # Both vehicles listed; drone1 (landed, disarmed) shown first, as `up` asks.
                page.wait_for_function("""() => document.getElementById('vehicle').options.length === 2
                    && window.tethersimDashboard.frames > 3
                    && document.getElementById('armed').textContent === 'disarmed'""", timeout=60_000)
                first = header(page)
                assert first["options"] == ["drone1", "drone2"] and first["vehicle"] == "drone1"
                assert abs(float(first["altitude"])) < 0.5
                # Redraw only what changed: drone1's motors (all zero) and mode stand still, so those
                # charts are redrawn for a change only when their data moved (a frame built while the
                # truth was over a second old, under a loaded machine, leaves the motors out: a gap is
                # a change; so is a buffer built afresh, by a history after a reconnection or by the
                # motors' traces appearing after such a gap), otherwise only to slide their time axis
                # (once a second at most), while the frames come at 10 Hz and other charts move.
                time.sleep(4.0)
                steady = header(page)
                assert steady["passes"] > first["passes"] and steady["frames"] > first["frames"]
                for chart in ("motors", "mode"):
                    data = chart_data(page, chart, first["t"] - 1.0)  # a draw follows its change within 1 s
                    histories = steady["histories"] - first["histories"]
                    assert redraws(steady, first, chart, "changed") <= data["moves"] + histories, (
                        chart, steady["draws"], data, histories)
                    assert redraws(steady, first, chart, "slid") <= 5.0 + 1, (chart, steady["draws"])
                motors = chart_data(page, "motors", first["t"])["values"]
                assert any(v is not None for v in motors) and all(v in (0, None) for v in motors), motors
                # Choose the second vehicle, as a person does with the selector.
                page.select_option("#vehicle", "drone2")
                page.wait_for_function("""() => window.tethersimDashboard.last.vehicle === 'drone2'
                    && document.getElementById('armed').textContent === 'ARMED'
                    && Number(document.getElementById('altitude').textContent) > 2.5""", timeout=30_000)
                second = header(page)
                assert second["vehicle"] == "drone2" and second["mode"] == "AUTO.LOITER"
                assert float(second["altitude"]) == pytest.approx(3.0, abs=0.6)
                time.sleep(2.0)
                flying = header(page)
                assert flying["last"] == "drone2"  # no frame of drone1 slips in after the switch
                # Hovering motors move between any two passes: redrawn for a change every time.
                passes = flying["passes"] - second["passes"]
                assert passes > 0
                assert redraws(flying, second, "motors", "changed") == passes, flying["draws"]
                ARTIFACTS.mkdir(exist_ok=True)
                page.screenshot(path=str(ARTIFACTS / "dashboard-fleet-drone2.png"))
                assert not errors, errors
            finally:
                context.close()
    finally:
        conn.close()
        if proc.poll() is None:
            proc.send_signal(2)
            try:
                proc.wait(30)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()


def redraws(later: dict, earlier: dict, chart: str, reason: str) -> int:
    def of(snapshot: dict) -> int:
        return snapshot["draws"].get(chart, {}).get(reason, 0)

    return of(later) - of(earlier)


def _answers(url: str) -> bool:
    import urllib.request

    try:
        with urllib.request.urlopen(url, timeout=2.0) as response:
            return response.status == 200
    except OSError:
        return False

"""Every ground-station flow of the README, run as written by its real client against `tethersim up`
on its default ports: MAVProxy (in a pseudo-terminal, typed commands, as ArduPilot's autotest drives
it) and DroneKit against the ArduCopter personality on TCP 5760; the pymavlink and MAVSDK snippets
against the PX4 personality. A second pymavlink link watches the vehicle do each thing (mode,
altitude, position, disarm): what the client printed is not taken as proof.

The default ports are shared by every checkout on this machine, so the tests hold their lock
(tests/default_ports.py) while `tethersim up` runs."""

from __future__ import annotations

import math
import os
import re
import shlex
import signal
import subprocess
import sys
import time
from pathlib import Path

import pexpect
import pytest
from default_ports import DefaultPorts
from stack_procs import ROOT, TETHERSIM, Gcs, mavutil, stop_mavproxy, wait_tcp

from autopilot_bridge import geo

pytestmark = pytest.mark.integration
M = mavutil.mavlink
BIN = str(Path(sys.executable).parent)


def readme_block(name: str) -> str:
    """The fenced block after `<!-- readme-test: name -->` in README.md, unindented."""
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    marker = text.index(f"<!-- readme-test: {name} -->")
    match = re.compile(r"^( *)```[a-z]*\n(.*?)^\1```", re.S | re.M).search(text, marker)
    assert match is not None, f"no code block after the {name} marker"
    indent = len(match.group(1))
    return "\n".join(line[indent:] for line in match.group(2).splitlines()) + "\n"


class Up:
    """`tethersim up` as the README starts it, holding the default-ports lock; stop() is Ctrl-C."""

    def __init__(self, tmp: Path, *args: str) -> None:
        self.ports = DefaultPorts()
        self.ports.acquire()
        self.log = open(tmp / "up.log", "wb")
        self.proc = subprocess.Popen(
            [*TETHERSIM, "up", *args], cwd=ROOT, stdout=self.log, stderr=subprocess.STDOUT
        )

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(30)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)
        self.log.close()
        self.ports.release()


def client_env() -> dict[str, str]:
    env = dict(os.environ)
    env["PATH"] = BIN + os.pathsep + env.get("PATH", "")
    return env


def relative_alt(gcs: Gcs) -> float:
    return gcs.position(10.0).relative_alt * 1e-3


def north_east(msg, home) -> tuple[float, float]:
    lat0, lon0 = home.latitude * 1e-7, home.longitude * 1e-7
    n, e, _ = geo.to_local(msg.lat * 1e-7, msg.lon * 1e-7, 0.0, lat0, lon0, 0.0)
    return n, e


@pytest.fixture(scope="class")
def ardupilot_up(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("up_ardupilot")
    up = Up(tmp, "--personality", "ardupilot")
    try:
        wait_tcp(5760, 120.0)
        watch = Gcs(url="tcp:127.0.0.1:5760", personality="ardupilot")
        watch.wait(lambda m: m.flags & M.EKF_PRED_POS_HORIZ_ABS, ("EKF_STATUS_REPORT",), 120.0, "EKF ok")
        yield tmp, watch
        watch.close()
    finally:
        up.stop()


@pytest.fixture(scope="class")
def px4_up(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("up_px4")
    up = Up(tmp)
    try:
        watch = Gcs(url="udpout:127.0.0.1:18570")  # the autopilot's GCS link answers every peer
        watch.connect(120.0)
        yield tmp, watch
        watch.close()
    finally:
        up.stop()


class TestArduPilotClients:
    """`tethersim up --personality ardupilot`: MAVProxy, then DroneKit."""

    def test_mavproxy_readme_flow(self, ardupilot_up):
        tmp, watch = ardupilot_up
        lines = readme_block("mavproxy").strip().splitlines()
        command, typed = shlex.split(lines[0]), lines[1:]
        assert typed == ["mode GUIDED", "arm throttle", "takeoff 5", "mode RTL", "land"]
        child = pexpect.spawn(command[0], command[1:], cwd=str(tmp), env=client_env(), encoding="utf-8",
                              timeout=120, logfile=open(tmp / "mavproxy.log", "w"))
        try:
            child.expect(r"Saved \d+ parameters", timeout=180)  # connected, parameters downloaded

            def until(predicate, types, timeout, what):
                deadline = time.monotonic() + timeout
                while time.monotonic() < deadline:
                    msg = watch.recv(types, timeout=0.3)
                    try:
                        child.read_nonblocking(65536, timeout=0)  # keep MAVProxy's terminal drained
                    except (pexpect.TIMEOUT, pexpect.EOF):
                        pass
                    if msg is not None and predicate(msg):
                        return msg
                raise AssertionError(f"{what}: not seen in {timeout} s; texts {watch.texts[-6:]}")

            vehicle = ("HEARTBEAT",)
            home = until(lambda m: True, ("HOME_POSITION",), 30.0, "home")
            child.sendline(typed[0])
            until(lambda m: m.get_srcComponent() == 1 and m.custom_mode == 4, vehicle, 30.0, "GUIDED")
            child.sendline(typed[1])
            until(lambda m: m.get_srcComponent() == 1 and m.base_mode & 128, vehicle, 30.0, "armed")
            child.sendline(typed[2])
            up = until(lambda m: m.relative_alt > 4700, ("GLOBAL_POSITION_INT",), 60.0, "5 m up")
            n, e = north_east(up, home)
            assert math.hypot(n, e) < 0.7 and up.relative_alt < 5400  # straight up, not beyond 5 m
            child.sendline(typed[3])
            until(lambda m: m.get_srcComponent() == 1 and m.custom_mode == 6, vehicle, 30.0, "RTL")
            child.sendline(typed[4])
            until(lambda m: m.get_srcComponent() == 1 and m.custom_mode == 9, vehicle, 30.0, "LAND")
            until(lambda m: m.get_srcComponent() == 1 and not m.base_mode & 128, vehicle, 90.0, "disarmed")
            assert relative_alt(watch) < 0.4
        finally:
            stop_mavproxy(child)


    def test_dronekit_readme_flow(self, ardupilot_up):
        tmp, watch = ardupilot_up
        script = tmp / "dronekit_flow.py"
        script.write_text(readme_block("dronekit"), encoding="utf-8")
        proc = subprocess.Popen([sys.executable, str(script)], cwd=tmp, env=client_env(),
                                stdout=open(tmp / "dronekit.log", "wb"), stderr=subprocess.STDOUT)
        try:
            home = watch.wait(lambda m: True, ("HOME_POSITION",), 30.0, "home")
            highest, furthest_north, modes, armed_seen = 0.0, 0.0, set(), False
            deadline = time.monotonic() + 240.0
            while proc.poll() is None and time.monotonic() < deadline:
                msg = watch.recv(("GLOBAL_POSITION_INT", "HEARTBEAT"), timeout=0.5)
                if msg is None:
                    continue
                if msg.get_type() == "HEARTBEAT" and msg.get_srcComponent() == 1:
                    modes.add(msg.custom_mode)
                    armed_seen |= bool(msg.base_mode & 128)
                elif msg.get_type() == "GLOBAL_POSITION_INT":
                    highest = max(highest, msg.relative_alt * 1e-3)
                    furthest_north = max(furthest_north, north_east(msg, home)[0])
            assert proc.wait(10) == 0, (tmp / "dronekit.log").read_text()
        finally:
            if proc.poll() is None:
                proc.kill()
        assert armed_seen and {4, 6} <= modes  # GUIDED, then RTL
        assert 4.8 <= highest < 5.6
        # The script turns to RTL once within 5e-6 deg (0.56 m) of a point 3 m north of where it
        # reached 4.8 m, which may itself be a little off home: at least 3 - 0.56 - 0.3 m north.
        assert 2.14 < furthest_north < 3.6
        disarmed = lambda m: m.get_srcComponent() == 1 and not m.base_mode & 128  # noqa: E731
        watch.wait(disarmed, ("HEARTBEAT",), 10.0, "disarmed")
        final = watch.position()
        n, e = north_east(final, home)
        assert math.hypot(n, e) < 0.7 and final.relative_alt < 400  # back home, on the ground


class TestPx4Clients:
    """`tethersim up` (PX4): the pymavlink snippet, then MAVSDK's."""

    def test_pymavlink_readme_snippet(self, px4_up):
        tmp, watch = px4_up
        script = tmp / "pymavlink_snippet.py"
        script.write_text(readme_block("pymavlink"), encoding="utf-8")
        done = subprocess.run([sys.executable, str(script)], cwd=tmp, env=client_env(), timeout=120,
                              capture_output=True, text=True)
        assert done.returncode == 0, done.stderr
        watch.wait(lambda m: m.relative_alt > 4700, ("GLOBAL_POSITION_INT",), 60.0, "5 m above home")
        watch.wait(watch.mode_is(4, 3), ("HEARTBEAT",), 30.0, "holding after take-off")
        assert 4.6 < relative_alt(watch) < 5.4
        assert watch.command(M.MAV_CMD_NAV_LAND).result == M.MAV_RESULT_ACCEPTED
        watch.wait_disarmed(90.0)


    def test_mavsdk_readme_snippet(self, px4_up):
        tmp, watch = px4_up
        script = tmp / "mavsdk_snippet.py"
        script.write_text(readme_block("mavsdk"), encoding="utf-8")
        proc = subprocess.Popen([sys.executable, str(script)], cwd=tmp, env=client_env(),
                                stdout=open(tmp / "mavsdk.log", "wb"), stderr=subprocess.STDOUT)
        try:
            home = watch.wait(lambda m: True, ("HOME_POSITION",), 30.0, "home")
            highest, furthest_north = 0.0, 0.0
            deadline = time.monotonic() + 240.0
            while proc.poll() is None and time.monotonic() < deadline:
                msg = watch.recv(("GLOBAL_POSITION_INT",), timeout=0.5)
                if msg is not None:
                    highest = max(highest, msg.relative_alt * 1e-3)
                    furthest_north = max(furthest_north, north_east(msg, home)[0])
            assert proc.wait(10) == 0, (tmp / "mavsdk.log").read_text()
        finally:
            if proc.poll() is None:
                proc.kill()
        # It lands once within 5e-6 deg (0.56 m) of 3 m north of home: at least 2.44 m north.
        assert 2.2 < highest < 3.0 and 2.3 < furthest_north < 3.6
        watch.wait_disarmed(10.0)

"""`tethersim up`: starts the stack, shows a live status, stops everything on Ctrl-C, and stops the
rest when one child dies."""

import os
import re
import signal
import socket
import subprocess
import sys
import time
import urllib.request

import pytest
from stack_procs import ROOT, free_port

sys.path.insert(0, str(ROOT / "tests" / "telemetry"))
from foxglove_readers import FoxgloveClient, protobuf_class

pytestmark = pytest.mark.integration


def launch(*extra: str) -> subprocess.Popen:
    args = [
        "--speed",
        "0",
        "--sim-port",
        str(free_port(socket.SOCK_STREAM)),
        "--gcs-port",
        str(free_port()),
        "--qgc-port",
        str(free_port()),
        "--api-port",
        str(free_port()),
        "--mavsdk-port",
        str(free_port()),
        "--status-interval",
        "0.2",
        "--dashboard-port",
        str(free_port(socket.SOCK_STREAM)),
        "--foxglove-port",
        str(free_port(socket.SOCK_STREAM)),
        *extra,
    ]
    return subprocess.Popen(
        [sys.executable, "-m", "scenarios.cli", "up", *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )


def read_until(proc, pattern: str, timeout: float, lines: list[str]) -> re.Match:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        match = re.search(pattern, line)
        if match:
            return match
    raise AssertionError(f"no {pattern!r} in output:\n{''.join(lines[-30:])}")


def alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is gone for our purposes
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


def pids(lines: list[str]) -> dict[str, int]:
    return {
        m.group(1): int(m.group(2)) for line in lines if (m := re.match(r"started (.+) \(pid (\d+)\)", line))
    }


def dashboard_answers(address: str, timeout: float) -> bool:
    """True once the printed dashboard address serves its page (HTTP 200)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            with urllib.request.urlopen(address, timeout=2.0) as response:
                if response.status == 200:
                    return True
        except OSError:
            time.sleep(0.3)
    return False


def assert_foxglove_streams_the_tether(address: str) -> None:
    """The printed Foxglove address serves the physics server's tether as SceneUpdates, and MAVLink."""
    client = FoxgloveClient(address, timeout=30.0)
    try:
        scene = client.channel("/drone1/tether/scene", 30.0)
        topics = [c["topic"] for c in client.channels.values()]
        assert scene is not None, f"no tether channel; channels: {topics}"
        assert client.channel("/drone1/mavlink/HEARTBEAT", 30.0) is not None  # the mirror's MAVLink too
        decode = protobuf_class(scene["schemaName"], scene["schema"]).FromString
        received = client.messages(client.subscribe(scene["id"]), 1, 30.0)
        assert received, "no SceneUpdate in 30 s"
        tether = next(e for e in decode(received[0][1]).entities if e.id == "drone1/tether")
        assert len(tether.lines[0].points) == 21  # the default field tether: 20 links
    finally:
        client.close()


def test_up_shows_status_and_ctrl_c_stops_every_child():
    zenoh = f"tcp/127.0.0.1:{free_port(socket.SOCK_STREAM)}"
    proc = launch("--zenoh", zenoh)
    lines: list[str] = []
    try:
        read_until(proc, re.escape(f"Zenoh          : {zenoh}"), 30, lines)
        assert any(re.search(r"MAVSDK\s+: udpin://0\.0\.0\.0:\d+", line) for line in lines)
        read_until(
            proc, r"sim\s+\d+\.\d s\s+x\d+\.\d real time\s+AUTO_LOITER\s+disarmed\s+alt\s+-?\d", 90, lines
        )
        children = pids(lines)
        expected = {"physics server", "autopilot", "telemetry mirror", "dashboard", "foxglove server"}
        assert set(children) == expected
        address = next(m.group(1) for line in lines if (m := re.search(r"Dashboard\s+: (http://\S+)", line)))
        assert dashboard_answers(address, timeout=30.0), f"nothing serves the dashboard at {address}"
        foxglove = next(m.group(1) for line in lines if (m := re.search(r"Foxglove\s+: (ws://\S+)", line)))
        assert_foxglove_streams_the_tether(foxglove)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0, out
        assert "stopped" in out
        assert not any(alive(pid) for pid in children.values())
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_dying_child_is_reported_and_the_rest_stop():
    proc = launch("--no-zenoh")
    lines: list[str] = []
    try:
        read_until(proc, r"AUTO_LOITER", 90, lines)
        children = pids(lines)
        os.kill(children["autopilot"], signal.SIGKILL)
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode == 1
        assert "autopilot exited" in out
        assert not any(alive(pid) for pid in children.values())
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_killing_up_outright_takes_its_children_along():
    """SIGKILL gives `up` no chance to stop anything: the children must still not outlive it."""
    proc = launch("--no-zenoh")
    lines: list[str] = []
    try:
        read_until(proc, r"AUTO_LOITER", 90, lines)
        children = pids(lines)
        assert set(children) == {"physics server", "autopilot"}
        proc.kill()
        proc.wait(timeout=10)
        deadline = time.monotonic() + 15.0
        while time.monotonic() < deadline and any(alive(pid) for pid in children.values()):
            time.sleep(0.1)
        assert not any(alive(pid) for pid in children.values())
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        for pid in pids(lines).values():
            if alive(pid):
                os.kill(pid, signal.SIGKILL)


def test_up_airframe_iris_starts_the_iris_server_and_the_iris_autopilot():
    proc = launch("--no-zenoh", "--airframe", "iris")
    lines: list[str] = []
    try:
        read_until(proc, r"sim\s+\d+\.\d s\s+x\d+\.\d real time", 90, lines)
        children = pids(lines)
        argv = {}
        for name in ("physics server", "autopilot"):
            with open(f"/proc/{children[name]}/cmdline", "rb") as f:
                argv[name] = f.read().decode().split("\0")
        server, autopilot = argv["physics server"], argv["autopilot"]
        assert server[server.index("--preset") + 1] == "iris"
        assert autopilot[autopilot.index("--airframe") + 1] == "iris"
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=30)
        assert proc.returncode == 0, out
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()

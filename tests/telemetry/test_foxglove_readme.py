"""The README's Foxglove lines as written, on the default ports: `tethersim up` serves
ws://127.0.0.1:8765, a Foxglove WebSocket client there sees the 3D tether, and
`tethersim telemetry record run.mcap` (default Zenoh endpoint) leaves a file the `mcap` reader decodes.

Default ports are shared by every helper on the machine, so the test holds
/tmp/tethersim-default-ports.lock (the lock `flock` takes) while the stack runs.
"""

from __future__ import annotations

import fcntl
import os
import signal
import socket
import subprocess
import time
from collections.abc import Iterator
from contextlib import contextmanager

import pytest
from foxglove_readers import FoxgloveClient, protobuf_class, read_mcap
from telemetry_procs import ROOT, TETHERSIM

pytestmark = pytest.mark.integration

LOCK = "/tmp/tethersim-default-ports.lock"
# The TCP ports `tethersim up` listens on by default (here without the dashboard): the physics server,
# the Zenoh endpoint the server, mirror and Foxglove bridge meet on, and the Foxglove server.
DEFAULT_TCP_PORTS = (4560, 7447, 8765)


@contextmanager
def default_ports() -> Iterator[None]:
    with open(LOCK, "a") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            for port in DEFAULT_TCP_PORTS:
                _wait_until_nobody_serves(port, 30.0)
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _wait_until_nobody_serves(port: int, timeout: float) -> None:
    """The lock's previous holder may have stopped `tethersim up` while a child of it still served the
    port: a client would meet that stale server (channels advertised, no data) instead of ours, and a
    stale Zenoh endpoint or physics server would leave ours without truth (a run once saw the scene
    advertised and no message of it in 30 s)."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
        except OSError:
            return
        time.sleep(0.2)
    pytest.fail(f"127.0.0.1:{port} is still served by a process an earlier test left running")


def test_readme_foxglove_live_and_recorded(tmp_path):
    log = tmp_path / "up.log"  # its output, read when it fails and after it stops
    with default_ports(), open(log, "w") as output:
        up = subprocess.Popen([*TETHERSIM, "up", "--no-dashboard"], cwd=ROOT, stdout=output,
                              stderr=subprocess.STDOUT)
        try:
            client = FoxgloveClient("ws://127.0.0.1:8765", timeout=60.0)  # as the README says
            try:
                scene = client.channel("/drone1/tether/scene", 60.0)
                assert scene is not None, "the tether is not advertised"
                decode = protobuf_class(scene["schemaName"], scene["schema"]).FromString
                received = client.messages(client.subscribe(scene["id"]), 3, 30.0)
                assert len(received) >= 3, log.read_text(errors="replace")[-3000:]
                tether = next(e for e in decode(received[-1][1]).entities if e.id == "drone1/tether")
                assert tether.frame_id == "world" and len(tether.lines[0].points) == 21
            finally:
                client.close()
            record = subprocess.run(
                [*TETHERSIM, "telemetry", "record", "run.mcap", "--duration", "3"],
                cwd=tmp_path,
                capture_output=True,
                text=True,
                timeout=60,
                env={**os.environ, "PYTHONPATH": str(ROOT)},
            )
            assert record.returncode == 0, record.stderr
        finally:
            up.send_signal(signal.SIGINT)
            up.wait(timeout=30)
    out = log.read_text(errors="replace")
    assert "Foxglove       : ws://127.0.0.1:8765" in out
    mcap = read_mcap(tmp_path / "run.mcap")
    assert mcap.schemas["/drone1/tether/scene"] == ("foxglove.SceneUpdate", "protobuf")
    assert mcap.counts["/drone1/tether/scene"] > 10
    assert mcap.counts["/drone1/mavlink/HEARTBEAT"] >= 1

"""The README's Foxglove lines as written, on the default ports: `tethersim up` serves
ws://127.0.0.1:8765, a Foxglove WebSocket client there sees the 3D tether, and
`tethersim telemetry record run.mcap` (default Zenoh endpoint) leaves a file the `mcap` reader decodes.

Default ports are shared by every test and helper on the machine: the test holds their lock
(tests/default_ports.py) while the stack runs.
"""

from __future__ import annotations

import os
import signal
import subprocess

import pytest
from default_ports import DefaultPorts
from foxglove_readers import FoxgloveClient, protobuf_class, read_mcap
from telemetry_procs import ROOT, TETHERSIM

pytestmark = pytest.mark.integration


def test_readme_foxglove_live_and_recorded(tmp_path):
    log = tmp_path / "up.log"  # its output, read when it fails and after it stops
    with DefaultPorts(), open(log, "w") as output:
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

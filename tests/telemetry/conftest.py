"""Shared by the telemetry tests: the helpers on the import path, and one stand-in stack for the session.

The stand-in stack (real processes on free ports): a truth publisher that owns the Zenoh endpoint as
the physics server does, a pymavlink UDP vehicle with a mirror named FAKE_VEHICLE, and a second
vehicle (system 7) with a mirror left to name it by its system id. Tests that kill one of these
processes start it again before they finish; the others wait for data before they measure.
"""

import socket
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from telemetry_procs import FAKE_VEHICLE, FAKES, TETHERSIM, free_port, processes


@pytest.fixture(scope="session")
def fake_stack(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fake_stack")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    port1, port7 = free_port(socket.SOCK_DGRAM), free_port(socket.SOCK_DGRAM)
    mirror_cmd = [*TETHERSIM, "telemetry", "mirror", "--zenoh", endpoint, "--mavlink"]
    with processes(tmp) as start:
        stack = {
            "endpoint": endpoint,
            "truth": start("truth", [*FAKES, "truth", "--listen", endpoint, "--vehicle", FAKE_VEHICLE]),
            "vehicle": start("vehicle", [*FAKES, "vehicle", "--port", str(port1), "--system-id", "1"]),
            "vehicle7": start("vehicle7", [*FAKES, "vehicle", "--port", str(port7), "--system-id", "7"]),
            "mirror": start("mirror", [*mirror_cmd, f"udpout:127.0.0.1:{port1}", "--vehicle", FAKE_VEHICLE]),
            "mirror7": start("mirror7", [*mirror_cmd, f"udpout:127.0.0.1:{port7}"]),  # named "7"
            "start": start,
            "tmp": tmp,
        }
        yield stack

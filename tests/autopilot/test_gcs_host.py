"""--gcs-host: the GCS link sends to a ground station at another address; loopback stays the default."""

import socket
import subprocess

import pytest
from stack_procs import ROOT, TETHERSIM, free_port, mavutil

from autopilot_bridge.main import build_parser, gcs_endpoints
from scenarios.launcher import build_parser as up_parser
from scenarios.launcher import child_commands


def test_endpoints_default_to_loopback_and_a_remote_host_listens_on_all_interfaces():
    args = build_parser().parse_args([])
    assert gcs_endpoints(args) == ("127.0.0.1", ("127.0.0.1", 14550))
    args = build_parser().parse_args(["--gcs-host", "192.0.2.7"])  # TEST-NET-1: another machine
    assert gcs_endpoints(args) == ("0.0.0.0", ("192.0.2.7", 14550))
    args = build_parser().parse_args(["--gcs-host", "127.0.0.2", "--gcs-remote", "127.0.0.1:15000"])
    assert gcs_endpoints(args) == ("127.0.0.1", ("127.0.0.2", 15000))


def test_up_passes_gcs_host_and_the_key_file_to_the_autopilot_only_when_given():
    autopilot = dict(child_commands(up_parser().parse_args(["--no-zenoh"])))["autopilot"]
    assert "--gcs-host" not in autopilot and "--signing-key-file" not in autopilot
    args = up_parser().parse_args(["--no-zenoh", "--gcs-host", "192.0.2.7", "--signing-key-file", "k.hex"])
    autopilot = dict(child_commands(args))["autopilot"]
    assert autopilot[autopilot.index("--gcs-host") + 1] == "192.0.2.7"
    assert autopilot[autopilot.index("--signing-key-file") + 1] == "k.hex"


@pytest.mark.integration
def test_the_gcs_link_reaches_the_given_host(tmp_path):
    """A ground station on 127.0.0.2 (another address of this machine) hears the autopilot's
    keep-alive heartbeat, which it sends even without a simulator."""
    port = free_port()
    gcs = mavutil.mavlink_connection(f"udpin:127.0.0.2:{port}")
    proc = subprocess.Popen(
        [*TETHERSIM, "autopilot", "--sim", f"127.0.0.1:{free_port(socket.SOCK_STREAM)}",
         "--gcs-port", "0", "--api-port", "0", "--gcs-host", "127.0.0.2", "--gcs-remote", f"127.0.0.1:{port}",
         "--api-remote", f"127.0.0.1:{free_port()}", "--log-level", "WARNING"],
        cwd=ROOT,
    )  # fmt: skip
    try:
        beat = gcs.recv_match(type="HEARTBEAT", blocking=True, timeout=60)
        assert (
            beat is not None
            and beat.get_srcSystem() == 1
            and beat.autopilot == mavutil.mavlink.MAV_AUTOPILOT_PX4
        )
    finally:
        proc.terminate()
        proc.wait(10)
        gcs.close()

"""MAVProxy (the real one, lean install, in a pseudo-terminal as ArduPilot's autotest drives it)
against the PX4 personality: the parameters arrive without waiting for an FTP timeout, and with
signing it flies once `signing key` is typed, as docs/autopilot.md says.

MAVProxy first asks for `@PARAM/param.pck` over MAVLink FTP; the autopilot NAKs it at once and
MAVProxy falls back to PARAM_REQUEST_LIST. Without an FTP answer MAVProxy prints "FTP: request
timed out" before it falls back. The test asserts the message never appears before the parameters
are received; it does not assert how long that took.
"""

import hashlib
import re
import sys

import pexpect
import pytest
from stack_procs import Stack, stop_mavproxy

from autopilot_bridge.params import SPECS

pytestmark = pytest.mark.integration


def mavproxy(port: int, tmp_path):
    return pexpect.spawn(
        sys.executable,
        ["-m", "MAVProxy.mavproxy", f"--master=udpin:127.0.0.1:{port}", f"--state-basedir={tmp_path}"],
        cwd=str(tmp_path),
        encoding="utf-8",
        timeout=90,
    )


def test_mavproxy_gets_the_parameters_without_an_ftp_timeout(tmp_path):
    s = Stack(tmp_path)
    child = mavproxy(s.gcs_remote, tmp_path)
    try:
        # "Received N parameters" alone is the parameter protocol; over FTP it would end "(ftp)".
        index = child.expect([r"Received (\d+) parameters\r?\n", "FTP: request timed out"])
        assert index == 0, child.before
        assert int(child.match.group(1)) == len(SPECS)
    finally:
        stop_mavproxy(child)
        s.stop()


def test_mavproxy_signing_key_as_documented(tmp_path):
    key = hashlib.sha256(b"mypassphrase").hexdigest()  # the documented derivation
    (tmp_path / "tethersim.key").write_text(key + "\n")
    s = Stack(tmp_path, autopilot_args=("--signing-key-file", str(tmp_path / "tethersim.key")))
    child = mavproxy(s.gcs_remote, tmp_path)
    try:
        child.expect("online system 1")  # it sees the vehicle: an unkeyed MAVProxy reads signed packets
        # Unsigned, its requests and commands are ignored: no answer to the arm command.
        child.sendline("arm throttle")
        index = child.expect([re.escape("ARMED"), "Got COMMAND_ACK", pexpect.TIMEOUT], timeout=8)
        assert index == 2, child.before
        child.sendline("signing key mypassphrase")
        child.expect("Setup signing key")
        child.sendline("arm throttle")
        # Signed, the arm is carried out: its ACK, or (should MAVProxy print the state first) ARMED.
        child.expect(r"Got COMMAND_ACK: COMPONENT_ARM_DISARM: ACCEPTED|\bARMED\r?\n", timeout=30)
    finally:
        stop_mavproxy(child)
        s.stop()

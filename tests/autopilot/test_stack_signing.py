"""MAVLink 2 signing against the real stack, with real pymavlink clients.

The pymavlink recipe of docs/autopilot.md is executed as written (it listens on the default UDP
14550, so the test holds the default ports' lock, tests/default_ports.py). Then: signed commands fly; unsigned
ones, ones signed with another key and a replayed signed packet are ignored (no COMMAND_ACK) while
the vehicle keeps flying; SETUP_SIGNING over the signed link replaces the key. "Ignored" is
observed as no answer within a few seconds while the signed link keeps getting answers.
"""

import hashlib
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from default_ports import DefaultPorts
from stack_procs import ROOT, TETHERSIM, Stack, mavutil

pytestmark = [pytest.mark.integration, pytest.mark.serial]  # timing of replays and key changes
M = mavutil.mavlink
KEY = hashlib.sha256(b"mypassphrase").digest()
OTHER_KEY = hashlib.sha256(b"not the key").digest()


def documented_recipe() -> str:
    doc = (ROOT / "docs" / "autopilot.md").read_text()
    section = doc[doc.index("## MAVLink 2 signing") :]
    return re.search(r"```python\n(.*?)```", section, re.S).group(1)


def wait(conn, types, predicate, timeout, what):
    import time

    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = conn.recv_match(type=types, blocking=True, timeout=0.5)
        if msg is not None and predicate(msg):
            return msg
    raise AssertionError(f"timed out waiting for {what}")


def no_ack(conn, seconds: float) -> bool:
    return conn.recv_match(type="COMMAND_ACK", blocking=True, timeout=seconds) is None


def drain(conn) -> None:
    """Read what waited while another link was watched: the autopilot streams to this one at the
    lockstep's pace, and a full socket buffer would drop the COMMAND_ACK that comes next."""
    while conn.recv_match(blocking=False) is not None:
        pass


def mode_is(main, sub):
    return lambda m: m.get_srcComponent() == 1 and m.custom_mode == (main << 16) | (sub << 24)


@pytest.fixture
def signed_stack(tmp_path):
    ports = DefaultPorts()
    ports.acquire()
    (tmp_path / "tethersim.key").write_text(KEY.hex() + "\n")
    s = Stack(
        tmp_path,
        autopilot_args=("--signing-key-file", str(tmp_path / "tethersim.key"), "--log-level", "INFO"),
        gcs_remote=14550,
    )
    yield s
    s.stop()
    ports.release()


def test_signed_flies_unsigned_wrong_key_and_replays_are_ignored(signed_stack, tmp_path, monkeypatch):
    s = signed_stack
    monkeypatch.chdir(tmp_path)  # the recipe opens "tethersim.key"
    scope: dict = {}
    exec(documented_recipe(), scope)  # the documented pymavlink recipe, as written
    m = scope["m"]
    try:
        ack = wait(m, "COMMAND_ACK", lambda a: a.command == 400, 60.0, "ACK of the signed arm")
        if ack.result != M.MAV_RESULT_ACCEPTED:  # the estimate may still be converging: retry
            wait(
                m,
                "SYS_STATUS",
                lambda x: x.onboard_control_sensors_health & M.MAV_SYS_STATUS_PREARM_CHECK,
                60.0,
                "armable",
            )
            m.mav.command_long_send(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0)
            ack = wait(m, "COMMAND_ACK", lambda a: a.command == 400, 30.0, "ACK of the signed arm")
        assert ack.result == M.MAV_RESULT_ACCEPTED
        beat = wait(m, "HEARTBEAT", lambda b: b.get_srcComponent() == 1, 5.0, "heartbeat")
        assert beat.get_signed()  # the autopilot signs (and m, keyed, rejects anything unsigned)
        # 14550 is shared by every process on this machine that sends to QGC's default port, and a
        # udpin link answers whoever sent to it last: from here on a link to the autopilot's own
        # port, signed with the same key (a stream of its own: another link id).
        m = mavutil.mavlink_connection(f"udpout:127.0.0.1:{s.gcs_port}", source_system=255)
        m.setup_signing(KEY, sign_outgoing=True)
        m.mav.heartbeat_send(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0)
        m.mav.command_long_send(1, 1, 22, 0, 0, 0, 0, math.nan, math.nan, math.nan, math.nan)
        assert wait(m, "COMMAND_ACK", lambda a: a.command == 22, 30.0, "takeoff ACK").result == 0
        wait(m, "HEARTBEAT", mode_is(4, 3), 60.0, "AUTO.LOITER after the signed takeoff")

        # Unsigned and wrongly signed: LAND is ignored, no ACK, the vehicle keeps hovering.
        unsigned = mavutil.mavlink_connection(f"udpout:127.0.0.1:{s.gcs_port}", source_system=250)
        wrong = mavutil.mavlink_connection(f"udpout:127.0.0.1:{s.gcs_port}", source_system=251)
        wrong.setup_signing(OTHER_KEY, sign_outgoing=True, allow_unsigned_callback=lambda *_: True)
        for client in (unsigned, wrong):
            client.mav.command_long_send(1, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0)
            client.mav.command_long_send(1, 1, 176, 0, 1, 4, 6, 0, 0, 0, 0)  # DO_SET_MODE AUTO.LAND
            assert no_ack(client, 3.0)
        drain(m)
        m.mav.command_long_send(1, 1, 512, 0, M.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0, 0, 0)
        assert (
            wait(m, "COMMAND_ACK", lambda a: a.command == 512, 30.0, "signed link still answered").result == 0
        )
        wait(m, "HEARTBEAT", mode_is(4, 3), 5.0, "still AUTO.LOITER")
        state = wait(m, "EXTENDED_SYS_STATE", lambda x: True, 5.0, "landed state")
        assert state.landed_state == M.MAV_LANDED_STATE_IN_AIR

        # A replay: a signed DO_SET_MODE POSCTL is obeyed once, its copy later is not.
        packet = m.mav.command_long_encode(1, 1, 176, 0, 1, 3, 0, 0, 0, 0, 0).pack(m.mav)
        m.mav.seq = (m.mav.seq + 1) % 256
        m.write(packet)
        assert wait(m, "COMMAND_ACK", lambda a: a.command == 176, 30.0, "POSCTL ACK").result == 0
        wait(m, "HEARTBEAT", mode_is(3, 0), 5.0, "POSCTL")
        m.mav.command_long_send(1, 1, 176, 0, 1, 4, 3, 0, 0, 0, 0)  # back to AUTO.LOITER, signed
        assert wait(m, "COMMAND_ACK", lambda a: a.command == 176, 30.0, "LOITER ACK").result == 0
        m.write(packet)  # the same bytes again, from the same sender
        unsigned.write(packet)  # and from another address
        assert no_ack(m, 3.0)
        wait(m, "HEARTBEAT", mode_is(4, 3), 5.0, "still AUTO.LOITER after the replay")

        # SETUP_SIGNING over the signed link: the new key takes over, the old one is refused.
        new_key = hashlib.sha256(b"second key").digest()
        m.mav.setup_signing_send(1, 1, list(new_key), 0)
        old = mavutil.mavlink_connection(f"udpout:127.0.0.1:{s.gcs_port}", source_system=252)
        old.setup_signing(KEY, sign_outgoing=True, allow_unsigned_callback=lambda *_: True)
        m.setup_signing(new_key, sign_outgoing=True)
        wait(m, "HEARTBEAT", lambda b: b.get_srcComponent() == 1, 10.0, "heartbeat signed with the new key")
        old.mav.command_long_send(1, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0)
        assert no_ack(old, 3.0)
        drain(m)
        m.mav.command_long_send(1, 1, 21, 0, 0, 0, 0, 0, 0, 0, 0)  # land, with the new key
        assert wait(m, "COMMAND_ACK", lambda a: a.command == 21, 30.0, "LAND ACK").result == 0
        wait(
            m, "EXTENDED_SYS_STATE", lambda x: x.landed_state == M.MAV_LANDED_STATE_ON_GROUND, 60.0, "landed"
        )
        for client in (unsigned, wrong, old):
            client.close()
    finally:
        m.close()
        if m is not scope["m"]:
            scope["m"].close()


@pytest.mark.parametrize("content", ["0123", "zz" * 32, ""])
def test_a_bad_key_file_is_a_clear_start_up_error(tmp_path, content):
    key = tmp_path / "bad.key"
    key.write_text(content)
    for command in (["autopilot"], ["up", "--no-zenoh"]):
        result = subprocess.run(
            [*TETHERSIM, *command, "--signing-key-file", str(key)],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
            env={**os.environ, "PYTHONPATH": str(ROOT)},
        )
        assert result.returncode == 2, result.stderr
        assert str(key) in result.stderr and "64 hex digits" in result.stderr
    missing = subprocess.run(
        [*TETHERSIM, "autopilot", "--signing-key-file", str(tmp_path / "none.key")],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert missing.returncode == 2 and "cannot read" in missing.stderr
    assert Path(sys.executable).exists()

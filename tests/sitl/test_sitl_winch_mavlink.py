"""The winch as MAVLink component 169 of the physics server, seen by a real pymavlink ground station.

The server runs as a process with [winch] on; a fake autopilot drives it in lockstep (the vehicle
stays on its gear, motors off), and a pymavlink GCS listening like QGC (udpin on its port) receives
WINCH_STATUS and sends MAV_CMD_DO_WINCH to the component it heard.
"""

from __future__ import annotations

import itertools
import math
import textwrap
import time

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import common as mavlink
from sitl_helpers import FakeAutopilot, ServerProcess, free_port

pytestmark = pytest.mark.integration

G0 = 9.80665


class Bench:
    """Server + fake autopilot + GCS; `advance(seconds)` steps simulation time and collects the GCS side."""

    def __init__(self, tmp_path) -> None:
        self.gcs_port = free_port()
        config = textwrap.dedent(f"""
            [winch]
            enabled = true
            initial_length = 3.0
            status_hz = 4.0
            [ground_link]
            gcs_address = "127.0.0.1:{self.gcs_port}"
        """)
        self.gcs = mavutil.mavlink_connection(f"udpin:127.0.0.1:{self.gcs_port}", source_system=255,
                                              source_component=190)
        self.server = ServerProcess(tmp_path, "--lockstep", "--speed", "0", config_text=config)
        self.ap = FakeAutopilot(self.server.port)
        self.messages: list = []

    def drain(self) -> list:
        got = []
        while (msg := self.gcs.recv_match(blocking=False)) is not None:
            if msg.get_type() != "BAD_DATA":
                got.append(msg)
        self.messages += got
        return got

    def advance(self, seconds: float) -> list:
        """Answer frames for `seconds` of simulation time; the GCS messages that came meanwhile."""
        got = []
        msg = self.ap.next_sensor()
        assert msg is not None, "the server stopped sending frames"
        end = msg.time_usec + round(seconds * 1e6)
        while msg.time_usec < end:
            self.ap.send_actuators(msg.time_usec, [0.0] * 4, armed=False)
            msg = self.ap.next_sensor()
            assert msg is not None, "the server stopped sending frames\n" + self.server.log
            got += self.drain()
        time.sleep(0.05)
        self.ap.pending.insert(0, msg)
        return got + self.drain()

    def statuses(self, seconds: float) -> list:
        return [m for m in self.advance(seconds) if m.get_type() == "WINCH_STATUS"]

    def command(self, action: int, length: float = 0.0, rate: float = 0.0, instance: float = 1.0):
        """DO_WINCH to (1, 169); the COMMAND_ACK and any STATUSTEXT reason, stepping time meanwhile."""
        self.gcs.mav.command_long_send(1, mavlink.MAV_COMP_ID_WINCH, mavlink.MAV_CMD_DO_WINCH, 0,
                                       instance, action, length, rate, 0, 0, 0)
        deadline = time.monotonic() + 20.0
        ack, texts = None, []
        while ack is None and time.monotonic() < deadline:
            for m in self.advance(0.05):
                if m.get_type() == "COMMAND_ACK" and m.command == mavlink.MAV_CMD_DO_WINCH:
                    ack = m
        for m in self.advance(0.05) + self.messages:
            if m.get_type() == "STATUSTEXT" and m.get_srcComponent() == mavlink.MAV_COMP_ID_WINCH:
                texts.append(m)
        self.messages.clear()
        assert ack is not None, "no COMMAND_ACK for DO_WINCH\n" + self.server.log
        assert ack.get_srcComponent() == mavlink.MAV_COMP_ID_WINCH
        assert (ack.target_system, ack.target_component) == (255, 190)
        return ack, "".join(t.text for t in texts)

    def close(self) -> None:
        self.ap.close()
        self.server.stop()
        self.gcs.close()


@pytest.fixture
def bench(tmp_path):
    b = Bench(tmp_path)
    yield b
    b.close()


def test_winch_status_at_the_configured_rate_with_the_message_fields(bench):
    statuses = bench.statuses(3.0)
    heartbeats = [m for m in bench.messages if m.get_type() == "HEARTBEAT"
                  and m.get_srcComponent() == mavlink.MAV_COMP_ID_WINCH]
    assert heartbeats and heartbeats[0].type == 42  # MAV_TYPE_WINCH
    assert all((m.get_srcSystem(), m.get_srcComponent()) == (1, 169) for m in statuses)
    times = [m.time_usec for m in statuses][1:]  # the first may be the waiting server's wall-clock one
    assert len(times) >= 10  # 4 Hz over 3 s of simulation time
    gaps = [(b - a) * 1e-6 for a, b in itertools.pairwise(times)]
    assert max(gaps) <= 0.26 and min(gaps) >= 0.24  # 4 Hz on simulation time, not on the machine's pace
    last = statuses[-1]
    # Constant tension (the default) has reeled the slack in: the line runs straight to the vehicle,
    # 1 m from the drum; the load cell reads the set 3 N within what the vehicle's friction allows.
    assert 0.8 < last.line_length < 1.2
    assert -5.0 / G0 < last.tension < 15.0 / G0
    assert last.voltage == pytest.approx(48.0)
    assert last.temperature == 32767
    assert last.status & mavlink.MAV_WINCH_STATUS_HEALTHY


def test_each_accepted_action_changes_the_winch(bench):
    bench.statuses(1.0)
    ack, _ = bench.command(mavlink.WINCH_RATE_CONTROL, rate=0.5)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    s = bench.statuses(2.0)
    assert s[-1].speed == pytest.approx(0.5, abs=0.02)
    assert s[-1].status & mavlink.MAV_WINCH_STATUS_MOVING
    assert s[-1].line_length > s[0].line_length + 0.7

    assert bench.command(mavlink.WINCH_LOCK)[0].result == mavlink.MAV_RESULT_ACCEPTED
    s = bench.statuses(1.0)
    assert abs(s[-1].speed) < 0.01 and s[-1].status & mavlink.MAV_WINCH_STATUS_CLUTCH_ENGAGED
    assert s[-1].line_length == pytest.approx(s[1].line_length, abs=0.01)

    before = s[-1].line_length
    ack, _ = bench.command(mavlink.WINCH_RELATIVE_LENGTH_CONTROL, length=1.0, rate=math.nan)
    assert ack.result == mavlink.MAV_RESULT_ACCEPTED
    s = bench.statuses(5.0)
    assert s[-1].line_length == pytest.approx(before + 1.0, abs=0.05)
    assert not s[-1].status & mavlink.MAV_WINCH_STATUS_CLUTCH_ENGAGED

    assert bench.command(mavlink.WINCH_RETRACT, rate=0.4)[0].result == mavlink.MAV_RESULT_ACCEPTED
    s = bench.statuses(1.5)
    assert s[-1].speed == pytest.approx(-0.4, abs=0.02)

    assert bench.command(mavlink.WINCH_HOLD)[0].result == mavlink.MAV_RESULT_ACCEPTED
    s = bench.statuses(1.5)
    assert abs(s[-1].speed) < 0.02
    assert s[-1].line_length == pytest.approx(s[2].line_length, abs=0.02)

    assert bench.command(mavlink.WINCH_RELAXED)[0].result == mavlink.MAV_RESULT_ACCEPTED
    s = bench.statuses(0.5)
    assert not s[-1].status & mavlink.MAV_WINCH_STATUS_CLUTCH_ENGAGED and abs(s[-1].tension) < 0.1

    assert bench.command(mavlink.WINCH_ABANDON_LINE)[0].result == mavlink.MAV_RESULT_ACCEPTED
    s = bench.statuses(1.5)
    assert s[-1].speed == pytest.approx(2.0, abs=0.05)  # the whole line, at the motor's speed


REFUSALS = [  # action, length, rate, instance, result, words of the reason
    (mavlink.WINCH_RELATIVE_LENGTH_CONTROL, math.nan, 0.0, 1, mavlink.MAV_RESULT_DENIED, "finite length"),
    (mavlink.WINCH_RELATIVE_LENGTH_CONTROL, 200.0, 0.0, 1, mavlink.MAV_RESULT_DENIED, "outside the drum"),
    (mavlink.WINCH_RELATIVE_LENGTH_CONTROL, -5.0, 0.0, 1, mavlink.MAV_RESULT_DENIED, "outside the drum"),
    (mavlink.WINCH_RELATIVE_LENGTH_CONTROL, 1.0, 3.0, 1, mavlink.MAV_RESULT_DENIED, "beyond the motor"),
    (mavlink.WINCH_RATE_CONTROL, 0.0, 5.0, 1, mavlink.MAV_RESULT_DENIED, "beyond the motor"),
    (mavlink.WINCH_RATE_CONTROL, 0.0, math.nan, 1, mavlink.MAV_RESULT_DENIED, "finite rate"),
    (mavlink.WINCH_RETRACT, 0.0, 3.0, 1, mavlink.MAV_RESULT_DENIED, "retract rate"),
    (mavlink.WINCH_DELIVER, 0.0, 0.0, 1, mavlink.MAV_RESULT_UNSUPPORTED, "no payload"),
    (mavlink.WINCH_LOAD_LINE, 0.0, 0.0, 1, mavlink.MAV_RESULT_UNSUPPORTED, "empty drum"),
    (mavlink.WINCH_LOAD_PAYLOAD, 0.0, 0.0, 1, mavlink.MAV_RESULT_UNSUPPORTED, "no hook"),
    (mavlink.WINCH_RATE_CONTROL, 0.0, 0.5, 2, mavlink.MAV_RESULT_DENIED, "one winch"),
    (12, 0.0, 0.0, 1, mavlink.MAV_RESULT_UNSUPPORTED, "unknown winch action"),
]


def test_refusals_carry_a_reason_and_change_nothing(bench):
    before = bench.statuses(2.0)[-1]
    for action, length, rate, instance, result, reason in REFUSALS:
        ack, text = bench.command(action, length, rate, instance)
        assert ack.result == result, (action, length, rate, instance)
        assert reason in text, (action, text)
    after = bench.statuses(0.5)[-1]
    # Still the configured constant tension: the line holds its length, nothing was paid out.
    assert after.line_length == pytest.approx(before.line_length, abs=0.03)

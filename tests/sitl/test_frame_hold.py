"""The frame hold (sitl/frame_hold.py): a scenario runner stops the physics server before the frames it
acts on, and lets the rest run through. The wire format first, then the real server over loopback with
an autopilot written in the test (pymavlink) and the runner's own client (scenarios/hold_client.py)."""

from __future__ import annotations

import json

import pytest
from sitl_helpers import FakeAutopilot, ServerProcess, free_port

from scenarios.hold_client import HoldClient
from sitl.frame_hold import HELD, RELEASE, HoldReader, held_message, release_message

FRAME_US = 4000


def test_messages_survive_any_split_of_the_stream():
    truth = json.dumps({"time_usec": 8000, "position": [0.0, 1.0, -2.0]}).encode()
    stream = release_message(12_000) + held_message(8000, truth) + release_message(2**40)
    reader = HoldReader()
    out = []
    for i in range(len(stream)):  # one byte at a time: every boundary falls inside a message once
        out += reader.feed(stream[i : i + 1])
    assert out == [(RELEASE, 12_000, b""), (HELD, 8000, truth), (RELEASE, 2**40, b"")]


def test_an_unknown_message_is_an_error_that_names_it():
    with pytest.raises(ValueError, match="unknown message kind b'X'"):
        HoldReader().feed(b"X" + bytes(8))


def _answer(ap: FakeAutopilot, count: int) -> list[int]:
    """Read and answer `count` frames in lockstep; their times."""
    times = []
    for _ in range(count):
        msg = ap.next_sensor(timeout=10.0)
        assert msg is not None, f"no frame after {times[-1:]}: held where it should not be"
        times.append(msg.time_usec)
        ap.send_actuators(msg.time_usec, [0.0] * 4)
    return times


@pytest.mark.integration
def test_the_server_holds_the_first_frame_and_every_frame_at_the_horizon(tmp_path):
    port = free_port()
    config = f"[link]\nhold_port = {port}\n"
    server = ServerProcess(tmp_path, "--lockstep", "--speed", "0", config_text=config)
    hold = HoldClient(port)
    try:
        hold.connect()
        hold.sock.settimeout(10.0)  # a server that never holds fails the read, not the suite's clock
        ap = FakeAutopilot(server.port)
        (first,) = hold.read()
        t, truth = first
        assert t == FRAME_US and json.loads(truth)["time_usec"] == t  # the frame's own truth comes with it
        assert ap.next_sensor(timeout=0.5) is None, "a held frame reached the autopilot"

        hold.release(11 * FRAME_US)  # frames before 44 ms run through, answered in lockstep
        assert _answer(ap, 10) == [k * FRAME_US for k in range(1, 11)]
        held = hold.read()
        assert [t for t, _ in held] == [11 * FRAME_US]
        assert json.loads(held[0][1])["time_usec"] == 11 * FRAME_US
        assert ap.next_sensor(timeout=0.5) is None, "the frame at the horizon reached the autopilot"

        hold.release(11 * FRAME_US + 1)  # just past it: the next frame is held again
        assert _answer(ap, 1) == [11 * FRAME_US]
        assert [t for t, _ in hold.read()] == [12 * FRAME_US]
        hold.release(10**12)
        assert _answer(ap, 50)[-1] == 61 * FRAME_US
        ap.close()
    finally:
        hold.close()
        server.stop()

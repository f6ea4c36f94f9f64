"""The frame hold (sitl/frame_hold.py): a scenario runner stops the physics server before the frames it
acts on, and lets the rest run through. The wire format first, then the real server over loopback with
an autopilot written in the test (pymavlink) and the runner's own client (scenarios/hold_client.py)."""

from __future__ import annotations

import json
import time

import pytest
from sitl_helpers import FakeAutopilot, ServerProcess, free_port

from scenarios.hold_client import HoldClient
from sitl.frame_hold import HELD, RELEASE, TRUTH, HoldReader, held_message, release_message, truth_message

FRAME_US = 4000


def test_messages_survive_any_split_of_the_stream():
    truth = json.dumps({"time_usec": 8000, "position": [0.0, 1.0, -2.0]}).encode()
    stream = (release_message(12_000) + truth_message(4000, truth) + held_message(8000, truth)
              + release_message(2**40))
    reader = HoldReader()
    out = []
    for i in range(len(stream)):  # one byte at a time: every boundary falls inside a message once
        out += reader.feed(stream[i : i + 1])
    assert out == [(RELEASE, 12_000, b""), (TRUTH, 4000, truth), (HELD, 8000, truth), (RELEASE, 2**40, b"")]


def test_an_unknown_message_is_an_error_that_names_it():
    with pytest.raises(ValueError, match="unknown message kind b'X'"):
        HoldReader().feed(b"X" + bytes(8))


def _until_held(hold: HoldClient) -> tuple[list[int], int, dict]:
    """Read until a held frame: the times of the truth samples before it, its time and its truth."""
    samples = []
    while True:
        for kind, t_us, payload in hold.read():
            if kind == TRUTH:
                assert json.loads(payload)["time_usec"] == t_us
                samples.append(t_us)
            else:
                assert kind == HELD
                return samples, t_us, json.loads(payload)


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
        samples, t, truth = _until_held(hold)
        assert (samples, t, truth["time_usec"]) == ([], FRAME_US, FRAME_US)  # its own truth comes with it
        assert ap.next_sensor(timeout=0.5) is None, "a held frame reached the autopilot"

        hold.release(11 * FRAME_US)  # frames before 44 ms run through, answered in lockstep
        assert _answer(ap, 10) == [k * FRAME_US for k in range(1, 11)]
        samples, t, truth = _until_held(hold)
        # Every truth sample of the frames that ran through (125 Hz: every other frame), in order.
        assert samples == [8000, 16000, 24000, 32000, 40000]
        assert t == truth["time_usec"] == 11 * FRAME_US
        assert ap.next_sensor(timeout=0.5) is None, "the frame at the horizon reached the autopilot"

        hold.release(11 * FRAME_US + 1)  # just past it: the next frame is held again
        assert _answer(ap, 1) == [11 * FRAME_US]
        assert _until_held(hold)[:2] == ([], 12 * FRAME_US)
        hold.release(10**12)
        assert _answer(ap, 50)[-1] == 61 * FRAME_US
        ap.close()
    finally:
        hold.close()
        server.stop()


@pytest.mark.integration
def test_a_run_that_diverges_sends_every_sample_and_then_why(tmp_path):
    """The runner's recording comes over the hold: when the state diverges while frames run through,
    the samples up to the divergence and a status that says it are sent at once (no frame will be
    held again to carry them)."""
    from test_sitl_server import DIVERGING

    port = free_port()
    server = ServerProcess(tmp_path, "--lockstep", "--speed", "0",
                           config_text=DIVERGING + f"[link]\nhold_port = {port}\n")
    hold = HoldClient(port)
    try:
        hold.connect()
        hold.sock.settimeout(20.0)
        ap = FakeAutopilot(server.port)
        assert _until_held(hold)[1] == FRAME_US
        hold.release(10**12)
        hold.sock.settimeout(0.005)  # the test answers the frames too: read only what is there
        samples: list[dict] = []
        deadline = time.monotonic() + 60.0
        while not (samples and samples[-1]["status"] == "diverged"):
            assert time.monotonic() < deadline, f"no divergence said after {len(samples)} samples"
            msg = ap.next_sensor(timeout=0.05)  # full throttle: the line goes taut, RK4 explodes
            if msg is not None:
                ap.send_actuators(msg.time_usec, [1.0] * 4)
            try:
                messages = hold.read()
            except TimeoutError:
                continue
            assert messages is not None, "the server closed the hold before saying why it stopped"
            samples += [json.loads(payload) for kind, _, payload in messages if kind == TRUTH]
        times = [s["time_usec"] for s in samples[:-1]]
        assert times == list(range(8000, times[-1] + 1, 8000)), "a sample is missing or out of order"
        assert samples[-1]["status_detail"] and "not finite" in samples[-1]["status_detail"]
        ap.close()
    finally:
        hold.close()
        server.stop()

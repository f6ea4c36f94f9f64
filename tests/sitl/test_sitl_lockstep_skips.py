"""Lockstep with an autopilot that does not answer every frame, as PX4 may not (it answers a
HIL_SENSOR only when its outputs update): the server steps on after `link.lockstep_timeout_s`,
counts every such frame in the summary and the Zenoh status, and never deadlocks.

The autopilot here is written in the test: pymavlink over the real TCP socket.
"""

from __future__ import annotations

import itertools
import json
import time

import pytest
from sitl_helpers import FakeAutopilot, ServerProcess
from test_sitl_server import lockstep_answers
from test_sitl_zenoh import TruthLog, client_session

pytestmark = pytest.mark.integration

TIMEOUT_S = 0.25  # short, so the test stays lean; the default (1 s, as Gazebo) is checked below
FRAME_US = 4000


def _run(ap: FakeAutopilot, frames: int, skip) -> list[tuple[int, float, bool]]:
    """Read `frames` HIL_SENSOR frames; answer each unless skip(k). (time_usec, arrival, skipped)."""
    seen = []
    for k in range(frames):
        msg = ap.next_sensor(timeout=10.0 + TIMEOUT_S)
        assert msg is not None, f"the server stopped sending frames at frame {k} (a deadlock)"
        skipped = skip(k)
        seen.append((msg.time_usec, time.perf_counter(), skipped))
        if not skipped:
            ap.send_actuators(msg.time_usec, [0.2] * 4)
    return seen


def test_default_step_on_timeout_is_gazebos_one_second():
    from sitl.config import SimConfig

    assert SimConfig().link.lockstep_timeout_s == 1.0


def test_skipped_answers_one_in_250_and_a_burst_of_ten_never_stop_the_lockstep(tmp_path):
    config = f"[link]\nlockstep_timeout_s = {TIMEOUT_S}\n"
    server = ServerProcess(tmp_path, "--lockstep", "--speed", "0", config_text=config, zenoh=True)
    session = client_session(server.zenoh_endpoint)
    truth = TruthLog()
    subscriber = session.declare_subscriber("tethersim/drone1/truth/state", truth)
    try:
        ap = FakeAutopilot(server.port)
        # Answer every frame for a while: what was queued while freewheeling is consumed.
        lockstep_answers(ap, 100, [0.2] * 4)

        # One skip in 250 (three of them), then a burst of ten skips in a row, then answers again.
        sparse = _run(ap, 750, lambda k: k % 250 == 100)
        burst = _run(ap, 40, lambda k: 10 <= k < 20)
        seen = sparse + burst
        skips = sum(s for _, _, s in seen)
        assert skips == 13

        times = [t for t, _, _ in seen]
        assert all(b - a == FRAME_US for a, b in itertools.pairwise(times)), (
            "every frame follows the last by one frame period: nothing lost, nothing doubled"
        )
        # After a skipped answer, the next frame came after a good part of the timeout (it waited; a
        # server that did not wait sends it within milliseconds) and not much later (it stepped on): at
        # most the timeout lost per skip, plus scheduling slack. The gap is measured between arrivals
        # here, so a skipped frame read late (this process descheduled for 46 ms, on a loaded machine)
        # shortens it: the lower bound is half the timeout.
        for (_, arrived, skipped), (_, next_arrived, _) in itertools.pairwise(seen):
            if skipped:
                gap = next_arrived - arrived
                assert TIMEOUT_S * 0.5 <= gap < TIMEOUT_S + 5.0, gap

        status = truth.wait_for(lambda p: p["pacing"].get("unanswered_frames", 0) >= 13, 10.0)
        assert status["status"] == "running" and status["pacing"]["lockstep"]
        ap.close()
    finally:
        subscriber.undeclare()
        session.close()
        assert server.stop() == 0, server.log
    summary = json.loads(server.summary.read_text())
    # 13 skips; the last frame before the close may also have gone unanswered once more, and on a
    # loaded machine an answer can come later than the timeout (this process stalled 0.25 s): the
    # server steps on there too, and the late answer then counts as stale.
    assert 13 <= summary["unanswered_frames"] <= 14 + summary["stale_answers"], summary
    assert summary["unanswered_episodes"] >= 4
    assert "stepping on without it" in server.log and "the autopilot answers again" in server.log


def test_a_silent_autopilot_gets_one_frame_per_timeout_not_a_hang(tmp_path):
    config = f"[link]\nlockstep_timeout_s = {TIMEOUT_S}\n"
    server = ServerProcess(tmp_path, "--lockstep", "--speed", "0", config_text=config)
    try:
        ap = FakeAutopilot(server.port)
        msg = ap.next_sensor()
        ap.send_actuators(msg.time_usec, [0.0] * 4)  # enter lockstep, then never answer again
        got = []
        deadline = time.monotonic() + 60.0
        while len(got) < 8 and time.monotonic() < deadline:
            m = ap.next_sensor(timeout=TIMEOUT_S + 5.0)
            assert m is not None, "the server stopped sending frames to a silent autopilot"
            got.append(m.time_usec)
        assert len(got) == 8
        ap.close()
    finally:
        assert server.stop() == 0, server.log
    assert server.alive() is False

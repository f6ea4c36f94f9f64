"""The telemetry streams' schedule (mavlink_gcs.next_send_us), as PX4's MavlinkStream::update keeps it:
the asked rate on average on the sensor-frame grid, and no burst after a gap."""

from __future__ import annotations

import pytest

from autopilot_bridge.mavlink_gcs import next_send_us

FRAME_US = 4000  # 250 Hz sensor frames: the ticks a stream is sent on


def sends(hz: float, seconds: float, start_us: int = 0, frame_us: int = FRAME_US) -> list[int]:
    interval = round(1e6 / hz)
    due, sent = -1, []
    for now in range(start_us, start_us + round(seconds * 1e6), frame_us):
        following = next_send_us(due, interval, now)
        if following is not None:
            due = following
            sent.append(now)
    return sent


@pytest.mark.parametrize("hz", [100.0, 50.0, 30.0, 15.0, 10.0, 1.5, 1.0, 0.5])
def test_a_stream_averages_its_rate_on_the_frame_grid(hz):
    """100 Hz does not divide into 4 ms frames: the old schedule (next = now + interval) sent every
    12 ms, 83 Hz; 30 Hz came out at 27.8 Hz and 15 Hz at 14.7 Hz."""
    assert len(sends(hz, 20.0)) == pytest.approx(20.0 * hz, abs=1)


def test_a_stream_never_sends_twice_in_a_frame_and_restarts_after_a_gap():
    interval = 10_000  # 100 Hz
    due = next_send_us(-1, interval, 0)
    assert due == interval
    assert next_send_us(due, interval, 8_000) is None  # not due yet
    # A frame a second late (the simulator paused): one send, the next an interval after it, no burst.
    late = next_send_us(due, interval, 1_000_000)
    assert late == 1_010_000
    assert next_send_us(late, interval, 1_004_000) is None
    # A clock that went back (the simulator restarted) starts the stream again from its time.
    assert next_send_us(late, interval, 0) == interval

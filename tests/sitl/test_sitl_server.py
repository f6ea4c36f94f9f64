"""The physics server as a real process, driven by a fake autopilot over real TCP (pymavlink)."""

from __future__ import annotations

import itertools
import json
import math
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest
from sitl_helpers import REPO, FakeAutopilot, ServerProcess

from sitl.sensors import isa_pressure

pytestmark = pytest.mark.integration

G = 9.796
HOME = (47.397742, 8.545594, 488.0)
UTC_START = "2026-06-01T12:00:00Z"
REST_HEIGHT = 0.119  # m: the centre of mass above the ground, gear springs loaded


def lockstep_answers(ap: FakeAutopilot, frames: int, controls, armed: bool = True) -> list:
    """Answer `frames` frames in lockstep, each with `controls` (a list, or a function of time_usec)."""
    out = []
    msg = ap.next_sensor()
    for _ in range(frames):
        assert msg is not None, "the server stopped sending frames"
        out.append(msg)
        u = controls(msg.time_usec) if callable(controls) else controls
        ap.send_actuators(msg.time_usec, u, armed=armed)
        msg = ap.next_sensor()
    ap.pending.insert(0, msg)  # keep the unanswered last frame for the caller
    ap.received["HIL_SENSOR"].pop()
    return out


def test_at_rest_sensors_read_gravity_home_altitude_and_home(tmp_path):
    started = time.time()
    server = ServerProcess(tmp_path, "--lockstep", "--speed", "0", "--seed", "3")
    try:
        ap = FakeAutopilot(server.port)
        frames = lockstep_answers(ap, 250, [0.0] * 4)
        accel = np.array([[m.xacc, m.yacc, m.zacc] for m in frames])
        gyro = np.array([[m.xgyro, m.ygyro, m.zgyro] for m in frames])
        assert accel.mean(axis=0) == pytest.approx([0.0, 0.0, -G], abs=0.1)
        assert np.abs(gyro.mean(axis=0)).max() < 0.01
        altitude = np.mean([m.pressure_alt for m in frames])
        assert altitude == pytest.approx(HOME[2] + REST_HEIGHT, abs=0.5)
        assert np.mean([m.abs_pressure for m in frames]) == pytest.approx(
            isa_pressure(HOME[2]) / 100.0, abs=0.1
        )
        assert all(m.fields_updated == 7167 for m in frames)
        gps = ap.received["HIL_GPS"]
        assert len(gps) >= 9  # 10 Hz over one second
        fix = gps[-1]
        assert fix.fix_type == 3 and fix.satellites_visible > 0
        north = (fix.lat * 1e-7 - HOME[0]) * 111_200.0
        east = (fix.lon * 1e-7 - HOME[1]) * 111_200.0 * math.cos(math.radians(HOME[0]))
        assert math.hypot(north, east) < 2.0 and fix.alt * 1e-3 == pytest.approx(
            HOME[2] + REST_HEIGHT, abs=3.0
        )
        state = ap.received["HIL_STATE_QUATERNION"][-1]
        assert (state.lat, state.lon) == (round(HOME[0] * 1e7), round(HOME[1] * 1e7))
        assert state.attitude_quaternion[0] == pytest.approx(1.0, abs=1e-3) and state.zacc == pytest.approx(
            -999, abs=2
        )
        assert ap.received.get("HEARTBEAT"), "the simulator sends a heartbeat"
        ap.close()
    finally:
        assert server.stop() == 0, server.log
    # HIL_GPS.time_usec is UTC (PX4 copies it into its UTC time): near the wall clock at start, and
    # advancing with the simulation time; HIL_SENSOR keeps the simulation clock.
    assert started - 1.0 < gps[0].time_usec * 1e-6 < time.time() + 1.0
    steps = {b.time_usec - a.time_usec for a, b in itertools.pairwise(gps)}
    assert steps <= {96_000, 100_000, 104_000}, steps  # 10 Hz of simulation time, on the 4 ms frames
    assert frames[0].time_usec < 10_000_000  # simulation time, not UTC


def test_hil_gps_time_is_utc_from_the_given_epoch_plus_simulation_time(tmp_path):
    epoch = 1_780_315_200_000_000  # 2026-06-01T12:00:00Z in microseconds since 1970
    server = ServerProcess(tmp_path, "--lockstep", "--speed", "0", "--utc-start", "2026-06-01T12:00:00Z")
    try:
        ap = FakeAutopilot(server.port)
        frames = lockstep_answers(ap, 100, [0.0] * 4)
        sensor_times = {m.time_usec for m in frames}
        gps = ap.received["HIL_GPS"]
        assert len(gps) >= 5
        for fix in gps:
            assert fix.time_usec - epoch in sensor_times | {0}, fix.time_usec - epoch
        assert [g.time_usec for g in gps] == sorted(g.time_usec for g in gps)
        ap.close()
    finally:
        assert server.stop() == 0, server.log


def test_lockstep_one_frame_per_answer_and_a_hop(tmp_path):
    # The default step-on timeout (1 s) is longer than this test's 0.5 s silences, so every frame
    # here waits for its answer (tests/sitl/test_sitl_lockstep_skips.py covers the timeout).
    server = ServerProcess(tmp_path, "--lockstep", "--speed", "0", "--noise-free")
    try:
        ap = FakeAutopilot(server.port)
        frames = lockstep_answers(ap, 20, [0.0] * 4)
        times = [m.time_usec for m in frames]
        assert np.all(np.diff(times) == 4000)
        # Frames sent while freewheeling (before our first answer arrived) may still be queued: read them
        # all. Answers to those older frames release nothing, so the stream stops at the newest frame.
        last = ap.next_sensor()
        while (queued := ap.next_sensor(timeout=0.5)) is not None:
            assert queued.time_usec == last.time_usec + 4000
            last = queued
        for _ in range(3):
            ap.send_actuators(last.time_usec, [0.0] * 4)
            nxt = ap.next_sensor()
            assert nxt.time_usec == last.time_usec + 4000
            assert ap.next_sensor(timeout=0.3) is None, "exactly one frame per answer"
            last = nxt
        ap.pending.insert(0, last)
        rest = last.pressure_alt

        # HIL_STATE_QUATERNION at 100 Hz on request (SET_MESSAGE_INTERVAL), acknowledged.
        ap.send_raw(ap.mav.command_long_encode(1, 51, 511, 0, 115, 10000, 0, 0, 0, 0, 0).pack(ap.mav))
        before = len(ap.received.get("HIL_STATE_QUATERNION", []))
        lockstep_answers(ap, 250, [0.0] * 4)
        ack = ap.received["COMMAND_ACK"][-1]
        assert (ack.command, ack.result) == (511, 0)
        assert 95 <= len(ap.received["HIL_STATE_QUATERNION"]) - before <= 105

        hop = lockstep_answers(ap, 75, [1.0] * 4)  # 0.3 s at full throttle
        assert max(m.pressure_alt for m in hop) > rest + 0.3
        fall = lockstep_answers(ap, 1000, [0.0] * 4)  # 4 s with the motors at zero
        heights = np.array([m.pressure_alt for m in fall]) - rest
        assert heights.min() > -0.05, "the vehicle must not pass through the ground"
        assert abs(heights[-1]) < 0.01 and np.ptp(heights[-50:]) < 1e-3, "it settles back on its gear"
        assert fall[-1].zacc == pytest.approx(-G, abs=0.01)
        ap.close()
    finally:
        assert server.stop() == 0, server.log


def _drive(port: int, frames: int) -> list[bytes]:
    """A fixed flight: motors off, then uneven throttle; commands are a function of the frame time."""

    def controls(t_usec: int):
        t = t_usec * 1e-6
        if t < 0.4:
            return [0.0] * 4
        if t < 1.0:
            return [0.70, 0.72, 0.68, 0.71]
        return [0.62, 0.60, 0.61, 0.63]

    ap = FakeAutopilot(port)
    msgs = lockstep_answers(ap, frames, controls)
    ap.close()
    return [m.get_payload() for m in msgs] + [m.get_payload() for m in ap.received.get("HIL_GPS", [])[:10]]


def test_same_seed_same_inputs_bit_identical_streams(tmp_path):
    servers = [
        # The UTC epoch is given: HIL_GPS carries UTC, which would otherwise be the wall clock at start.
        ServerProcess(tmp_path, "--lockstep", "--speed", "0", "--seed", seed, "--utc-start", UTC_START)
        for seed in ("11", "11", "12")
    ]
    try:
        a, b, c = (_drive(s.port, 400) for s in servers)
        assert a == b
        assert a[0] != c[0] and sum(x != y for x, y in zip(a, c, strict=True)) > 390
    finally:
        for s in servers:
            assert s.stop() == 0, s.log


AUTOPILOT_SCRIPT = textwrap.dedent("""
    import sys
    sys.path.insert(0, {helpers!r})
    from sitl_helpers import FakeAutopilot
    ap = FakeAutopilot({port})
    msg = ap.next_sensor()
    while msg is not None:
        ap.send_actuators(msg.time_usec, [0.3] * 4)
        if msg.time_usec >= 400000:
            print(msg.time_usec, flush=True)
        msg = ap.next_sensor()
""")


def test_killed_peer_garbage_and_nan_leave_the_server_serving(tmp_path):
    server = ServerProcess(tmp_path, "--lockstep", "--speed", "0", "--noise-free")
    try:
        script = AUTOPILOT_SCRIPT.format(helpers=str(REPO / "tests" / "sitl"), port=server.port)
        peer = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
        reached = int(peer.stdout.readline())  # it has flown (in lockstep) past 0.4 s
        peer.send_signal(signal.SIGKILL)
        peer.wait(10)

        ap = FakeAutopilot(server.port)
        first = ap.next_sensor()
        assert first.time_usec > reached, "time_usec keeps increasing across reconnections"
        ap.pending.insert(0, first)
        lockstep_answers(ap, 20, [0.0] * 4)

        rng = np.random.default_rng(5)
        garbage = rng.integers(0, 256, 500, dtype=np.uint8).tobytes()
        bad_crc = bytearray(ap.actuators(0, [0.9] * 4))
        bad_crc[-1] ^= 0x55
        unknown = bytes([0xFD, 2, 0, 0, 7, 1, 1]) + (60000).to_bytes(3, "little") + b"\x01\x02\x00\x00"
        ap.send_raw(garbage + bytes(bad_crc) + unknown)
        after_garbage = lockstep_answers(ap, 20, [0.0] * 4)
        assert np.all(np.diff([m.time_usec for m in after_garbage]) == 4000)

        msg = ap.next_sensor()
        ap.send_actuators(msg.time_usec, [math.nan] * 4)
        after_nan = lockstep_answers(ap, 50, [math.nan, math.inf, -1.0, -7.0])
        assert after_nan[-1].zacc == pytest.approx(-G, abs=0.01), (
            "NaN, inf and negative commands stop the motors"
        )

        # One autopilot at a time: a second one is refused while the first talks...
        intruder = FakeAutopilot(server.port)
        lockstep_answers(ap, 5, [0.0] * 4)
        assert intruder.next_sensor(timeout=1.0) is None and intruder.closed
        # ...and replaces it once the first has been silent (hung) for more than 0.5 s.
        time.sleep(0.8)
        successor = FakeAutopilot(server.port)
        assert successor.next_sensor() is not None
        lockstep_answers(successor, 10, [0.0] * 4)
        successor.close()
        ap.close()
        assert server.alive()
    finally:
        assert server.stop() == 0, server.log
    summary = json.loads(server.summary.read_text())
    issues = summary["link_issues"]
    assert issues["malformed_bytes"] > 0 and issues["bad_crc"] >= 1 and issues["unknown_message"] >= 1
    assert issues["nan_actuator"] >= 4 + 2 * 50 and issues["out_of_range_actuator"] >= 2 * 50
    assert summary["connections"] == 3
    assert server.log.count("bad input from the autopilot (malformed_bytes") == 1, "each kind is logged once"


# The winch line goes taut after 10 m of climb, and its absurd stiffness makes RK4 explode.
DIVERGING = textwrap.dedent("""
    [tether]
    anchor_length = 0.3
    anchor_stiffness = 1.0e9
    anchor_damping = 0.0
""")


def _full_throttle_until_the_frames_stop(server: ServerProcess, limit: int) -> int:
    """Answer every frame with full throttle (the line goes taut and RK4 explodes) until no frame
    comes or `limit` frames were answered; returns how many were."""
    ap = FakeAutopilot(server.port)
    count = 0
    msg = ap.next_sensor()
    while msg is not None and count < limit:
        ap.send_actuators(msg.time_usec, [1.0] * 4)
        count += 1
        msg = ap.next_sensor(timeout=2.0)
    ap.close()
    return count


def test_divergence_stops_stepping_keeps_the_last_second_and_keeps_serving(tmp_path):
    log_path = tmp_path / "div.jsonl"
    server = ServerProcess(
        tmp_path, "--lockstep", "--speed", "0", "--divergence-log", str(log_path), config_text=DIVERGING
    )
    try:
        count = _full_throttle_until_the_frames_stop(server, 2000)
        assert 150 < count < 2000, "the frames stop when the state diverges"
        again = FakeAutopilot(server.port)  # still accepting connections
        assert again.next_sensor(timeout=0.5) is None
        again.close()
        assert server.alive()
    finally:
        assert server.stop() == 3, server.log
    assert "diverged" in server.log
    lines = [json.loads(line) for line in log_path.read_text().splitlines()]
    assert 100 <= len(lines) <= 125  # one second of truth at 125 Hz
    assert all(line["status"] == "diverged" for line in lines)
    times = [line["time"] for line in lines]
    assert times[-1] - times[0] == pytest.approx(1.0, abs=0.05) and times[-1] <= count * 0.004 + 1e-9


def test_a_winch_run_that_diverges_logs_each_sample_with_the_model_of_its_own_cut(tmp_path):
    """With the winch the divergence log's models are built when the log is written (one a sample,
    not one a frame): each line must still carry its own instant's cut, the node count and the
    length its winch status reports."""
    log_path = tmp_path / "div.jsonl"
    config = DIVERGING + textwrap.dedent("""
        [winch]
        enabled = true
        initial_length = 3.0
        mode = "tension"
        tension = 3.0
        max_length = 6.0
    """)
    server = ServerProcess(
        tmp_path, "--lockstep", "--speed", "0", "--divergence-log", str(log_path), config_text=config
    )
    try:
        assert _full_throttle_until_the_frames_stop(server, 3000) < 3000, "the frames stop when it diverges"
    finally:
        assert server.stop() == 3, server.log
    lines = [json.loads(line) for line in log_path.read_text().splitlines()]
    assert len(lines) >= 20 and all(line["status"] == "diverged" for line in lines)
    lengths = [line["tether"]["length_m"] for line in lines]
    for line in lines:
        tether = line["tether"]
        assert len(tether["nodes"]) == tether["links"] + 1
        assert tether["length_m"] == pytest.approx(tether["winch"]["deployed_length_m"], abs=1e-9)
    assert max(lengths) - min(lengths) > 0.1  # the drum moved over the logged second: many cuts

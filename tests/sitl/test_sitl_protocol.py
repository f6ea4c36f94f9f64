"""The simulator side of the PX4 protocol as bytes: encoding, robust decoding, and the pacing and
lockstep rules, without sockets."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl import faults
from sitl.hil_protocol import (
    BAD_CRC,
    FIELDS_ALL_SIMULATED,
    MALFORMED_BYTES,
    NAN_ACTUATOR,
    OUT_OF_RANGE_ACTUATOR,
    UNKNOWN_MESSAGE,
    ActuatorControls,
    HilDecoder,
    HilEncoder,
    MessageIntervalRequest,
)
from sitl.pacing import LockstepGate, Pacer

AUTOPILOT = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)


def actuator_bytes(controls, time_usec=4000, mode=129, flags=1) -> bytes:
    values = list(controls) + [0.0] * (16 - len(controls))
    return AUTOPILOT.hil_actuator_controls_encode(time_usec, values, mode, flags).pack(AUTOPILOT)


def decode_all(data: bytes) -> list:
    parser = mavlink.MAVLink(None)
    return parser.parse_buffer(data) or []


def test_hil_sensor_fields_and_groups():
    enc = HilEncoder(1, 51)
    data = enc.hil_sensor(
        8000,
        np.array([0.1, 0.2, -9.8]),
        np.array([0.01, 0.0, -0.02]),
        np.array([0.2, 0.01, 0.43]),
        955.97,
        488.12,
        11.8,
    )
    (msg,) = decode_all(data)
    assert msg.get_type() == "HIL_SENSOR" and msg.time_usec == 8000 and msg.id == 0
    assert (msg.xacc, msg.zacc, msg.zgyro, msg.zmag) == pytest.approx((0.1, -9.8, -0.02, 0.43), rel=1e-6)
    assert (msg.abs_pressure, msg.pressure_alt, msg.temperature) == pytest.approx(
        (955.97, 488.12, 11.8), rel=1e-6
    )
    # Whole groups only: accel 7, gyro 56, mag 448, baro 6656; no airspeed.
    assert msg.fields_updated == FIELDS_ALL_SIMULATED == 7 | 56 | 448 | 6656


def test_hil_gps_units_and_no_fix():
    enc = HilEncoder(1, 51)
    (fix,) = decode_all(enc.hil_gps(100000, 3, 47.397742, 8.545594, 488.12, (1.0, 1.0, -0.5), 0.5, 0.8, 12))
    assert (fix.lat, fix.lon, fix.alt) == (473977420, 85455940, 488120)
    assert (fix.eph, fix.epv, fix.vn, fix.ve, fix.vd, fix.vel) == (50, 80, 100, 100, -50, 141)
    assert fix.cog == 4500 and fix.fix_type == 3 and fix.satellites_visible == 12
    (slow,) = decode_all(enc.hil_gps(100000, 3, 47.0, 8.0, 488.0, (0.01, 0.0, 0.0), 0.5, 0.8, 12))
    assert slow.cog == 65535  # course unknown when (nearly) still
    (lost,) = decode_all(
        enc.hil_gps(200000, 1, math.nan, math.nan, math.nan, (math.nan,) * 3, math.nan, math.nan, 0)
    )
    assert (lost.fix_type, lost.satellites_visible, lost.eph, lost.epv, lost.lat) == (1, 0, 65535, 65535, 0)


def test_hil_state_quaternion_units():
    enc = HilEncoder(1, 51)
    (msg,) = decode_all(
        enc.hil_state_quaternion(
            20000,
            np.array([1.0, 0.0, 0.0, 0.0]),
            np.zeros(3),
            47.0,
            8.0,
            490.0,
            np.array([1.0, -2.0, 0.5]),
            3.0,
            np.array([0.0, 0.0, -9.80665]),
        )
    )
    assert (msg.vx, msg.vy, msg.vz, msg.true_airspeed, msg.zacc, msg.alt) == (
        100,
        -200,
        50,
        300,
        -1000,
        490000,
    )


def test_valid_actuators_in_any_chunking():
    data = actuator_bytes([0.1, 0.2, 0.3, 0.4], time_usec=12000)
    whole = HilDecoder(4, 1).feed(data)
    bytewise_decoder = HilDecoder(4, 1)
    bytewise = [e for i in range(len(data)) for e in bytewise_decoder.feed(data[i : i + 1])]
    for events in (whole, bytewise):
        (event,) = events
        assert isinstance(event, ActuatorControls)
        assert event.commands == pytest.approx([0.1, 0.2, 0.3, 0.4]) and event.time_usec == 12000
        assert event.armed and event.lockstep


def test_garbage_and_bad_crc_are_counted_and_the_stream_resynchronises():
    good = actuator_bytes([0.5] * 4)
    bad_crc = bytearray(actuator_bytes([0.7] * 4))
    bad_crc[-1] ^= 0xFF
    garbage = bytes(
        np.random.default_rng(0)
        .integers(0, 256, 200, dtype=np.uint8)
        .tobytes()
        .replace(b"\xfd", b"\x00")
        .replace(b"\xfe", b"\x00")
    )
    decoder = HilDecoder(4, 1)
    events = decoder.feed(good + garbage + bytes(bad_crc) + good)
    assert [e.commands.tolist() for e in events] == [[0.5] * 4, [0.5] * 4]
    assert decoder.issues[MALFORMED_BYTES] == len(garbage)
    assert decoder.issues[BAD_CRC] == 1
    assert {kind for kind, _ in decoder.take_new_issues()} == {MALFORMED_BYTES, BAD_CRC}
    decoder.feed(garbage)
    assert decoder.take_new_issues() == []  # each kind is reported once


def test_unknown_message_ids_are_counted():
    # A MAVLink 2 frame for message id 60000, which the common dialect does not define.
    frame = bytes([0xFD, 2, 0, 0, 7, 1, 1]) + (60000).to_bytes(3, "little") + b"\x01\x02" + b"\x00\x00"
    decoder = HilDecoder(4, 1)
    events = decoder.feed(frame + actuator_bytes([0.3] * 4))
    assert decoder.issues[UNKNOWN_MESSAGE] == 1 and len(events) == 1


def test_nan_and_out_of_range_commands_are_zeroed_or_clamped():
    decoder = HilDecoder(4, 1)
    (nan_event,) = decoder.feed(actuator_bytes([math.nan, math.inf, 0.5, -math.inf]))
    assert nan_event.commands.tolist() == [0.0, 0.0, 0.5, 0.0] and decoder.issues[NAN_ACTUATOR] == 3
    (range_event,) = decoder.feed(actuator_bytes([1.5, -0.2, 0.5, 1.0]))
    assert (
        range_event.commands.tolist() == [1.0, 0.0, 0.5, 1.0] and decoder.issues[OUT_OF_RANGE_ACTUATOR] == 2
    )
    (disarmed,) = decoder.feed(actuator_bytes([0.9] * 4, mode=1, flags=0))
    assert disarmed.commands.tolist() == [0.0] * 4 and not disarmed.armed and not disarmed.lockstep


def test_set_message_interval_is_decoded():
    data = AUTOPILOT.command_long_encode(1, 51, 511, 0, 115, 10000, 0, 0, 0, 0, 0).pack(AUTOPILOT)
    (event,) = HilDecoder(4, 1).feed(data)
    assert event == MessageIntervalRequest(115, 10000.0, 1, 1)


def test_pacer_deadlines_are_absolute():
    pacer = Pacer(period_s=0.004, speed=1.0, late_threshold_s=0.001)
    pacer.restart(100.0)
    assert pacer.deadline() == pytest.approx(100.004)
    pacer.record(100.004)
    pacer.record(100.0110)  # frame 2 due at 100.008, sent 3 ms late
    # Frame 3 is still due at base + 3 T: lateness does not shift the schedule.
    assert pacer.deadline() == pytest.approx(100.012)
    pacer.record(100.012)
    stats = pacer.stats
    assert (stats.frames, stats.late_frames) == (3, 1)
    assert stats.worst_lateness_s == pytest.approx(0.003)
    assert stats.lateness_percentile(0.5) == pytest.approx(1e-5, abs=1e-9)
    pacer.record(101.0)  # far behind (a suspended process): start a new base instead of bursting
    assert stats.rebases == 1 and pacer.deadline() == pytest.approx(101.004)


def test_the_reported_lateness_percentiles_follow_every_new_paced_frame():
    """as_dict computes them again only when a paced frame came (each truth sample reports them)."""
    pacer = Pacer(period_s=0.004, speed=1.0, late_threshold_s=0.001)
    pacer.restart(100.0)
    for k in range(1, 11):
        pacer.record(100.0 + 0.004 * k)  # on time
    before = pacer.stats.as_dict()
    assert before["lateness_p99_ms"] == pytest.approx(0.01) and pacer.stats.as_dict() == before
    pacer.record(100.044 + 0.002)  # frame 11, 2 ms late: now above the 99th percentile of 11 frames
    after = pacer.stats.as_dict()
    assert after["lateness_p99_ms"] == pytest.approx(2.0, abs=0.011)  # 10 us bins
    assert after["lateness_p50_ms"] == pytest.approx(0.01)
    assert pacer.stats.lateness_percentiles((0.5, 0.99)) == (
        pacer.stats.lateness_percentile(0.5), pacer.stats.lateness_percentile(0.99))


def test_pacer_at_speed_and_unpaced():
    fast = Pacer(0.004, 4.0, 0.001)
    fast.restart(0.0)
    assert fast.deadline() == pytest.approx(0.001)
    unpaced = Pacer(0.004, 0.0, 0.001)
    unpaced.restart(0.0)
    assert unpaced.deadline() is None and unpaced.record(5.0) == 0.0


def test_lockstep_gate_opens_only_for_the_last_frame():
    gate = LockstepGate()
    gate.on_actuator(4000, last_frame_usec=12000)  # answers frame 1 of 3 sent while freewheeling
    assert not gate.answered and gate.stale_answers == 1
    gate.on_actuator(12000, last_frame_usec=12000)
    assert gate.answered
    gate.frame_sent()
    assert not gate.answered
    gate.on_actuator(0, last_frame_usec=16000)  # an autopilot that does not stamp its messages
    assert gate.answered


@pytest.mark.parametrize(
    "command",
    [
        faults.MotorFailure(2, 0.5),
        faults.GpsLoss(10.0),
        faults.GpsLoss(None),
        faults.GpsRestore(),
        faults.WindChange((3.0, 0.0, 0.0)),
        faults.WindGust((4.0, 1.0, 0.0), 2.0),
        faults.TetherSnag(12),
        faults.TetherSnag(None),
        faults.TetherBreak(),
    ],
)
def test_fault_commands_round_trip(command):
    assert faults.parse(faults.to_json(command)) == command


@pytest.mark.parametrize(
    ("payload", "words"),
    [
        (b"not json", "not JSON"),
        (b"[1, 2]", "JSON object"),
        (b'{"fault": "meteor"}', "must be one of"),
        (b'{"fault": "motor", "motor": 0}', "'motor'"),
        (b'{"fault": "motor", "motor": 1, "factor": 2}', "'factor'"),
        (b'{"fault": "wind", "mean": [1, 2]}', "'mean'"),
        (b'{"fault": "gust", "amplitude": [1, 0, 0], "x": 1}', "unknown keys"),
        (b'{"fault": "tether_snag", "node": -1}', "'node'"),
    ],
)
def test_bad_fault_commands_say_why(payload, words):
    with pytest.raises(ValueError, match=words):
        faults.parse(payload)


def test_wind_key_defaults_the_kind():
    assert faults.parse(json.dumps({"mean": [1, 0, 0]}), default_kind="wind") == faults.WindChange(
        (1.0, 0.0, 0.0)
    )


def test_drift_ignores_a_single_late_frame_and_shows_accumulation():
    steady = Pacer(0.004, 1.0, 0.001)
    steady.restart(0.0)
    for k in range(1, 1001):
        steady.record(k * 0.004 + (0.010 if k == 500 else 0.0001))
    assert abs(steady.stats.drift_s) < 1e-9 and steady.stats.worst_offset_s == pytest.approx(0.010)
    falling_behind = Pacer(0.004, 1.0, 0.001)
    falling_behind.restart(0.0)
    for k in range(1, 1001):
        falling_behind.record(k * 0.004 + k * 1e-5)  # 10 us more late every frame
    # First second centred on frame 125, last on frame 875: 750 frames x 10 us = 7.5 ms behind.
    assert falling_behind.stats.drift_s == pytest.approx(-0.0075, abs=1e-6)

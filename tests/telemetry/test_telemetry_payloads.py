"""The pure parts of the telemetry: MAVLink payloads, rates, record format, status, dashboard frames."""

from __future__ import annotations

import json
import math
import os

import jsonschema
import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")
from pymavlink.dialects.v20 import common as mavlink
from telemetry_procs import load_schema

from sitl import config, truth, world
from sitl.rates import RateMeter, RateTable
from sitl.telemetry.dashboard_frame import FrameBuilder, rotation_from_quaternion, setpoint_position
from sitl.telemetry.mavlink_json import SCHEMA, flight_mode_name, is_armed, json_value, message_payload
from sitl.telemetry.record import RecordError, parse_line, record_line, rename_vehicle
from sitl.telemetry.status import LinkCounters, PhysicsView, status_payload

MAV = mavlink.MAVLink(None, srcSystem=3, srcComponent=1)


def decoded(msg):
    """A message as the mirror receives it: packed to bytes and parsed back by pymavlink."""
    parser = mavlink.MAVLink(None)
    return parser.parse_char(msg.pack(MAV))


def test_payload_has_the_mavlink_field_names_and_the_envelope():
    msg = decoded(MAV.attitude_encode(1234, 0.1, -0.2, 0.3, 0.01, 0.02, 0.03))
    payload = message_payload(msg.to_dict(), 1700000000.5, 3, 1)
    envelope = {"receive_time", "source_system", "source_component", "schema"}
    assert set(payload) == set(msg.fieldnames) | envelope
    assert payload["schema"] == SCHEMA and payload["receive_time"] == 1700000000.5
    assert payload["time_boot_ms"] == 1234 and payload["roll"] == pytest.approx(0.1)
    jsonschema.validate(payload, load_schema("mavlink_ATTITUDE.json"))
    jsonschema.validate(payload, load_schema("mavlink_message.json"))


def test_nan_becomes_null_and_text_fields_are_strings():
    msg = decoded(MAV.named_value_float_encode(5, b"TET_TENS", float("nan")))
    payload = message_payload(msg.to_dict(), 1.0, 3, 1)
    assert payload["value"] is None and payload["name"] == "TET_TENS"
    text = json.dumps(payload, allow_nan=False)  # strict JSON: would raise on NaN
    assert json.loads(text)["value"] is None
    assert json_value(b"abc\x00\x00") == "abc" and json_value([1.0, float("inf")]) == [1.0, None]
    jsonschema.validate(payload, load_schema("mavlink_message.json"))


def test_arrays_are_lists():
    msg = decoded(MAV.gps_rtcm_data_encode(0, 3, [1, 2, 3] + [0] * 177))
    payload = message_payload(msg.to_dict(), 1.0, 3, 1)
    assert payload["data"][:3] == [1, 2, 3] and len(payload["data"]) == 180
    jsonschema.validate(payload, load_schema("mavlink_message.json"))


def test_px4_modes_and_armed_from_heartbeat_fields():
    assert flight_mode_name(12, 1, (4 << 16) | (3 << 24)) == "AUTO.LOITER"
    assert flight_mode_name(12, 129, (4 << 16) | (6 << 24)) == "AUTO.LAND"
    assert flight_mode_name(12, 1, 6 << 16) == "OFFBOARD"
    assert flight_mode_name(12, 1, 3 << 16) == "POSCTL"
    assert flight_mode_name(3, 1, 5) == "custom 5"  # not PX4: raw number
    assert is_armed(129) and not is_armed(1)


def test_rate_meter_measures_and_decays_when_the_stream_stops():
    meter = RateMeter(window_s=5.0)
    for i in range(101):
        meter.add(10.0 + i * 0.01)  # 100 Hz for 1 s
    assert meter.rate(11.0) == pytest.approx(100.0, rel=1e-6)
    summary = meter.summary(11.0)
    assert summary.min_interval_s == pytest.approx(0.01) and summary.std_interval_s < 1e-9
    assert meter.rate(11.5) < meter.rate(11.2) < 100.0  # gone silent: the rate falls, not stays at 100 Hz
    assert meter.rate(20.0) == 0.0  # everything left the window
    table = RateTable(window_s=2.0)
    for i in range(11):
        table.add("a", i * 0.1)
    assert table.rates(1.0) == {"a": pytest.approx(10.0)}


def test_record_lines_round_trip_json_text_and_binary():
    line = record_line(12.5, "tethersim/v/truth/state", b'{"a": [1, null]}')
    assert json.loads(line) == {"t": 12.5, "key": "tethersim/v/truth/state", "payload": {"a": [1, None]}}
    sample = parse_line(line)
    assert sample.t == 12.5 and sample.key == "tethersim/v/truth/state"
    assert json.loads(sample.payload) == {"a": [1, None]}
    assert parse_line(record_line(1.0, "k", b"plain text")).payload == b"plain text"
    assert parse_line(record_line(1.0, "k", b"\xff\x00\x01")).payload == b"\xff\x00\x01"


@pytest.mark.parametrize("line, message", [
    ("not json", "not JSON"), ("[1, 2]", "object"), ('{"key": "k", "payload": {}}', "'t'"),
    ('{"t": 1, "payload": {}}', "'key'"), ('{"t": 1, "key": "k"}', "payload"),
])
def test_bad_record_lines_say_what_is_wrong(line, message):
    with pytest.raises(RecordError, match=message):
        parse_line(line)


def test_rename_vehicle_changes_only_the_vehicle_segment():
    assert rename_vehicle("tethersim/a/mavlink/HEARTBEAT", "b") == "tethersim/b/mavlink/HEARTBEAT"
    assert rename_vehicle("other/a/x", "b") == "other/a/x"
    assert rename_vehicle("tethersim/a/x", None) == "tethersim/a/x"


def test_status_payload_validates_and_judges_liveness_from_arrivals():
    counters = LinkCounters("udpout:127.0.0.1:1", started_at=100.0, messages=10, last_heard=105.0,
                            rates_hz={"HEARTBEAT": 1.0})
    heartbeat = {"type": 2, "autopilot": 12, "base_mode": 129, "custom_mode": 4 << 16 | 3 << 24,
                 "system_status": 4, "source_system": 1, "source_component": 1}
    truth_view = PhysicsView(last_heard=105.5,
                             latest={"truth_rate_hz": 125.0, "status": "running", "mode": "lockstep",
                                     "time": 5.0, "pacing": {"real_time_factor": 1.0}, "link": {},
                                     "faults": {}})
    status = status_payload("v", 106.0, 42, counters, heartbeat, truth_view)
    jsonschema.validate(status, load_schema("mavlink_mirror_status.json"))
    autopilot = status["processes"]["autopilot"]
    assert autopilot["up"] and autopilot["mode"] == "AUTO.LOITER" and autopilot["armed"] is True
    assert status["processes"]["physics"]["up"] and status["pacing"] == {"real_time_factor": 1.0}
    later = status_payload("v", 110.0, 42, counters, heartbeat, truth_view)
    assert not later["processes"]["autopilot"]["up"] and not later["processes"]["physics"]["up"]
    assert not later["link"]["healthy"] and later["link"]["last_heard_s"] == pytest.approx(5.0)
    nothing = status_payload("v", 1.0, 42, LinkCounters("x", 0.0), None, PhysicsView())
    jsonschema.validate(nothing, load_schema("mavlink_mirror_status.json"))
    assert nothing["link"]["last_heard_s"] is None and nothing["pacing"] == {}


def test_setpoint_respects_the_type_mask():
    target = {"x": 1.0, "y": 2.0, "z": -3.0, "type_mask": 0}
    assert setpoint_position(target) == [1.0, 2.0, -3.0]
    assert setpoint_position({**target, "type_mask": 1 | 2}) == [None, None, -3.0]
    assert setpoint_position({**target, "type_mask": 7}) is None


def test_rotation_from_quaternion_inverts_the_physics_servers_quaternion():
    roll, pitch, yaw = 0.1, -0.2, 0.3
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(yaw), math.sin(yaw))
    R = (np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]]) @ np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
         @ np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]]))
    q = truth.quaternion_from_rotation(R)
    assert np.allclose(rotation_from_quaternion(q), R, atol=1e-12)


@pytest.fixture(scope="module")
def truth_payload() -> dict:
    """A real truth/state payload, made by the physics server's own code from the default configuration."""
    cfg = config.load()
    model = world.build_model(cfg)
    s = world.initial_state(model, cfg)
    s.position = np.array([1.0, 2.0, -4.0])
    snap = truth.Snapshot(2_500_000, s, 10.0, np.zeros(3), np.array([0.5, 0.6, 0.7, 0.8]), np.full(4, 0.6),
                          np.full(4, 2.5), np.ones(4), np.zeros(3))
    run = truth.RunStatus("running", "", "lockstep", {"real_time_factor": 2.0}, {}, {})
    payload = truth.state_payload("v", model, snap, truth.TetherStatus(True, original_links=model.links), run,
                                  (47.0, 8.0, 400.0))
    return json.loads(json.dumps(payload))


def test_frame_from_truth_and_mavlink(truth_payload):
    builder = FrameBuilder("v")
    mav = {"HEARTBEAT": {"autopilot": 12, "base_mode": 129, "custom_mode": 4 << 16 | 3 << 24},
           "POSITION_TARGET_LOCAL_NED": {"x": 0.5, "y": 2.0, "z": -3.0, "type_mask": 0},
           "LOCAL_POSITION_NED": {"z": -3.9}, "ATTITUDE": {"roll": 0.0, "pitch": 0.0, "yaw": math.pi / 2}}
    frame = builder.build(100.0, truth_payload, 99.9, mav, dict.fromkeys(mav, 99.95))
    assert frame["altitude"] == pytest.approx(4.0) and frame["altitude_estimate"] == pytest.approx(3.9)
    assert frame["position_error"] == pytest.approx([0.5, 0.0, -1.0])
    assert frame["position_error_norm"] == pytest.approx(math.sqrt(1.25))
    assert frame["mode"] == "AUTO.LOITER" and frame["armed"] is True
    assert frame["motors"] == pytest.approx([0.5, 0.6, 0.7, 0.8])
    assert frame["rtf"] == 2.0  # the server's own figure wins
    assert frame["attitude_estimate"][2] == pytest.approx(90.0)
    assert len(frame["nodes"]) == truth_payload["tether"]["links"] + 1
    assert len(frame["link_angles"]) == truth_payload["tether"]["links"]
    expected = np.linalg.norm(truth_payload["tether"]["tension_at_vehicle"])
    assert frame["tension_vehicle"] == pytest.approx(expected)
    assert frame["truth_age"] == pytest.approx(0.1)
    json.dumps(frame, allow_nan=False)


def test_real_time_factor_from_the_sim_clock_when_not_published(truth_payload):
    builder = FrameBuilder("v")
    payload = {**truth_payload, "pacing": {}}
    for i in range(11):  # sim time runs at 3x wall time over 1 s
        frame = builder.build(100.0 + i * 0.1, {**payload, "time": 10.0 + 0.3 * i}, 100.0 + i * 0.1, {}, {})
    assert frame["rtf"] == pytest.approx(3.0)
    restarted = builder.build(101.1, {**payload, "time": 0.0}, 101.1, {}, {})  # the simulator restarted
    assert restarted["rtf"] is None


def test_frame_without_data_is_empty_but_valid():
    frame = FrameBuilder("v").build(5.0, None, None, {}, {})
    assert frame["vehicle"] == "v" and frame["truth_age"] is None and frame["mode"] is None


def test_stale_samples_leave_gaps_instead_of_flat_lines(truth_payload):
    builder = FrameBuilder("v")
    mav = {"HEARTBEAT": {"autopilot": 12, "base_mode": 129, "custom_mode": 4 << 16 | 3 << 24},
           "ATTITUDE": {"roll": 0.0, "pitch": 0.0, "yaw": 0.0}}
    received = {"HEARTBEAT": 96.5, "ATTITUDE": 99.9}
    frame = builder.build(100.0, truth_payload, 98.5, mav, received)  # truth 1.5 s old, heartbeat 3.5 s old
    assert frame["truth_age"] == pytest.approx(1.5) and "altitude" not in frame and "nodes" not in frame
    assert frame["mode"] is None and frame["armed"] is None  # the autopilot's heartbeat is too old
    assert frame["attitude_estimate"] == [0.0, 0.0, 0.0] and frame["mavlink_age"] == pytest.approx(0.1)


def test_the_telemetry_side_imports_nothing_of_the_physics():
    """A dashboard or mirror machine needs neither the dynamics nor numba (docs/architecture.md)."""
    import subprocess
    import sys

    code = (
        "import sys, sitl.telemetry.cli, sitl.telemetry.dashboard, sitl.telemetry.mirror, "
        "sitl.telemetry.record, sitl.telemetry.status; "
        "bad = [m for m in sys.modules if m.split('.')[0] in ('vehicle_model', 'numba', 'autopilot_bridge') "
        "or m in ('sitl.server', 'sitl.world', 'sitl.sensors')]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stdout + result.stderr

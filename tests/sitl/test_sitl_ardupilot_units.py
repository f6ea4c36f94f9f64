"""ArduPilot JSON protocol pieces, pure: the optional sensors' conventions and the motor mapping."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from sitl import ardupilot_json as aj
from vehicle_model import rotation_from_euler, rotors


def test_windvane_direction_is_where_the_wind_comes_from_clockwise_from_the_nose():
    level = np.eye(3)
    # Flying north at 5 m/s in still air: a head wind, direction 0.
    assert aj.apparent_wind(level, [5.0, 0.0, 0.0], [0.0, 0.0, 0.0]) == pytest.approx((0.0, 5.0))
    # Hovering, the air moving west (coming from the east): from the right, +90 deg.
    assert aj.apparent_wind(level, [0.0, 0.0, 0.0], [0.0, -4.0, 0.0]) == pytest.approx((math.pi / 2, 4.0))
    # The same air seen with the nose east: now a head wind.
    east = rotation_from_euler(0.0, 0.0, math.pi / 2)
    direction, speed = aj.apparent_wind(east, [0.0, 0.0, 0.0], [0.0, -4.0, 0.0])
    assert direction == pytest.approx(0.0, abs=1e-12) and speed == pytest.approx(4.0)


def test_downward_range_follows_the_tilt_and_stops_at_its_limits():
    assert aj.downward_range(np.eye(3), 3.0) == pytest.approx(3.0)
    tilted = rotation_from_euler(math.radians(30.0), 0.0, 0.0)
    assert aj.downward_range(tilted, 3.0) == pytest.approx(3.0 / math.cos(math.radians(30.0)))
    assert aj.downward_range(np.eye(3), 50.0) is None  # beyond 40 m
    assert aj.downward_range(rotation_from_euler(math.radians(85.0), 0.0, 0.0), 1.0) is None


def test_arducopter_quad_x_is_the_px4_order_and_pwm_maps_linearly():
    assert aj.motor_map(rotors.quad_x(0.25)) == [0, 1, 2, 3]
    packet = aj.ServoPacket(400, 1, (1000, 1500, 2000, 0) + (0,) * 12)
    assert aj.motor_commands(packet, [0, 1, 2, 3]).tolist() == [0.0, 0.5, 1.0, 0.0]
    # A permuted frame (motor i of ArduCopter at rotor p[i]) is followed, not assumed.
    assert aj.motor_commands(packet, [3, 2, 1, 0]).tolist() == [0.0, 1.0, 0.5, 0.0]
    with pytest.raises(ValueError, match="quad_x"):
        aj.motor_map(rotors.octo_x(0.3))


def test_encoded_state_is_compact_json_on_its_own_line():
    line = aj.encode_state(
        1.25, np.array([0.1, 0.2, 0.3]), np.array([0.0, 0.0, -9.8]), np.array([1.0, 2.0, -3.0]),
        np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), rangefinder_m=3.0, apparent_wind=(0.5, 2.0),
        rpm=np.array([1000.0, 1001.0, 1002.0, 1003.0]),
    )
    assert line.startswith(b"\n") and line.endswith(b"\n") and line.count(b"\n") == 2
    assert b": " not in line and b", " not in line  # SIM_JSON's sscanf reads right after '"key":'
    data = json.loads(line)
    assert data["imu"]["gyro"] == [0.1, 0.2, 0.3] and data["position"] == [1.0, 2.0, -3.0]
    assert data["rng_1"] == 3.0 and data["windvane"] == {"direction": 0.5, "speed": 2.0}
    assert data["motor"]["rpm"] == [1000.0, 1001.0, 1002.0, 1003.0]

"""What the flight log records: topics with PX4's names and fields, and how each is read off the stack.

Names, field names and C types follow PX4's `msg/*.msg` (PX4-Autopilot `msg/versioned/
VehicleLocalPosition.msg`, `VehicleAttitude.msg`, `VehicleAngularVelocity.msg`, `VehicleStatus.msg`,
`msg/ActuatorOutputs.msg`, `SensorCombined.msg`, `SensorGps.msg`, `VehicleLocalPositionSetpoint.msg`),
each a subset of PX4's fields (the ones this autopilot has a value for), `timestamp` first, so Flight
Review, PlotJuggler and pyulog scripts written for PX4 find them. `tether_estimate` is ours. Pure:
each sampler reads the flight stack and returns one record's values, or None when it has nothing.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from autopilot_bridge import geo
from autopilot_bridge.flight_stack import FlightStack
from autopilot_bridge.navigator import POSITION_RATE_HZ
from autopilot_bridge.rotation import to_euler, to_quaternion
from autopilot_bridge.topics import ImuSample, LandedState, NavState
from autopilot_bridge.ulog import Topic

T = ("uint64_t", "timestamp")
TS = ("uint64_t", "timestamp_sample")

VEHICLE_LOCAL_POSITION = Topic(
    "vehicle_local_position",
    (
        T,
        TS,
        ("bool", "xy_valid"),
        ("bool", "z_valid"),
        ("bool", "v_xy_valid"),
        ("bool", "v_z_valid"),
        ("float", "x"),
        ("float", "y"),
        ("float", "z"),
        ("float", "vx"),
        ("float", "vy"),
        ("float", "vz"),
        ("float", "z_deriv"),
        ("float", "ax"),
        ("float", "ay"),
        ("float", "az"),
        ("float", "heading"),
        ("bool", "xy_global"),
        ("bool", "z_global"),
        ("uint64_t", "ref_timestamp"),
        ("double", "ref_lat"),
        ("double", "ref_lon"),
        ("float", "ref_alt"),
    ),
)
VEHICLE_GLOBAL_POSITION = Topic(
    "vehicle_global_position",
    (T, TS, ("double", "lat"), ("double", "lon"), ("float", "alt")),
)
VEHICLE_ATTITUDE = Topic(
    "vehicle_attitude",
    (T, TS, ("float[4]", "q"), ("float[4]", "delta_q_reset"), ("uint8_t", "quat_reset_counter")),
)
VEHICLE_ANGULAR_VELOCITY = Topic(
    "vehicle_angular_velocity", (T, TS, ("float[3]", "xyz"), ("float[3]", "xyz_derivative"))
)
VEHICLE_STATUS = Topic(
    "vehicle_status",
    (
        T,
        ("uint64_t", "armed_time"),
        ("uint64_t", "takeoff_time"),
        ("uint8_t", "arming_state"),
        ("uint8_t", "nav_state"),
        ("bool", "failsafe"),
        ("bool", "gcs_connection_lost"),
        ("uint8_t", "hil_state"),
        ("uint8_t", "vehicle_type"),
        ("uint8_t", "system_type"),
        ("uint8_t", "system_id"),
        ("uint8_t", "component_id"),
        ("bool", "pre_flight_checks_pass"),
    ),
)
VEHICLE_LAND_DETECTED = Topic(
    "vehicle_land_detected", (T, ("bool", "ground_contact"), ("bool", "maybe_landed"), ("bool", "landed"))
)
ACTUATOR_OUTPUTS = Topic("actuator_outputs", (T, ("uint8_t", "noutputs"), ("float[16]", "output")))
SENSOR_COMBINED = Topic(
    "sensor_combined",
    (
        T,
        ("float[3]", "gyro_rad"),
        ("uint32_t", "gyro_integral_dt"),
        ("int32_t", "accelerometer_timestamp_relative"),
        ("float[3]", "accelerometer_m_s2"),
        ("uint32_t", "accelerometer_integral_dt"),
    ),
)
VEHICLE_GPS_POSITION = Topic(
    "vehicle_gps_position",
    (
        T,
        TS,
        ("double", "latitude_deg"),
        ("double", "longitude_deg"),
        ("double", "altitude_msl_m"),
        ("uint8_t", "fix_type"),
        ("float", "eph"),
        ("float", "epv"),
        ("float", "vel_m_s"),
        ("float", "vel_n_m_s"),
        ("float", "vel_e_m_s"),
        ("float", "vel_d_m_s"),
        ("float", "cog_rad"),
        ("bool", "vel_ned_valid"),
        ("uint8_t", "satellites_used"),
    ),
)
VEHICLE_LOCAL_POSITION_SETPOINT = Topic(
    "vehicle_local_position_setpoint",
    (
        T,
        ("float", "x"),
        ("float", "y"),
        ("float", "z"),
        ("float", "yaw"),
        ("float", "yawspeed"),
        ("float", "vx"),
        ("float", "vy"),
        ("float", "vz"),
        ("float[3]", "acceleration"),
        ("float[3]", "jerk"),
        ("float[3]", "thrust"),
    ),
)
# Ours: the tether observer's estimate of the tether's pull on the vehicle (no tether sensor).
TETHER_ESTIMATE = Topic(
    "tether_estimate",
    (
        T,
        ("float[3]", "force_ned"),  # N, NED
        ("float", "tension"),  # N, |force_ned|
        ("float", "angle_from_down"),  # rad, 0 = hanging straight down
        ("float", "azimuth"),  # rad, direction of the pull, 0 north, pi/2 east
        ("float", "weight_offset"),  # N, the slow estimate of the extra weight carried
        ("bool", "valid"),
    ),
)

# PX4's vehicle_status.nav_state numbers for the modes this autopilot has.
NAV_STATE = {
    NavState.POSCTL: 2,
    NavState.AUTO_MISSION: 3,
    NavState.AUTO_LOITER: 4,
    NavState.AUTO_RTL: 5,
    NavState.OFFBOARD: 14,
    NavState.AUTO_TAKEOFF: 17,
    NavState.AUTO_LAND: 18,
    NavState.AUTO_FOLLOW_TARGET: 19,
}
ARMING_STATE_DISARMED, ARMING_STATE_ARMED = 1, 2
MAV_TYPE_QUADROTOR = 2


@dataclass
class FlightContext:
    """What the samplers need besides the stack: the latest IMU sample and the armed period's times."""

    stack: FlightStack
    imu: ImuSample
    now_us: int  # log time: the stack's boot_usec
    armed_us: int = 0
    takeoff_us: int = 0


def _f3(v: np.ndarray) -> list[float]:
    if type(v) is np.ndarray:
        return v.tolist()  # the same Python floats as float(x) of each element, at a fraction of the cost
    return [float(x) for x in v]


def local_position(c: FlightContext):
    e = c.stack.estimator.estimate
    p, v, a = e.position, e.velocity, e.acceleration
    heading = to_euler(e.attitude)[2]
    ok = e.position_valid
    ref = (e.origin_lat_deg, e.origin_lon_deg, e.origin_alt_m) if e.origin_valid else (math.nan,) * 3
    return (
        c.now_us, c.now_us, ok, ok, ok, ok, *_f3(p), *_f3(v), float(v[2]), *_f3(a), heading,
        e.origin_valid, e.origin_valid, c.armed_us, *ref,
    )  # fmt: skip


def global_position(c: FlightContext):
    e = c.stack.estimator.estimate
    if not e.origin_valid:
        return None
    north, east, down = e.position.tolist()  # Python floats: numpy scalars cost 5x
    lat, lon, alt = geo.to_geodetic(north, east, down, e.origin_lat_deg, e.origin_lon_deg, e.origin_alt_m)
    return (c.now_us, c.now_us, lat, lon, alt)


def attitude(c: FlightContext):
    q = to_quaternion(c.stack.estimator.estimate.attitude)
    return (c.now_us, c.now_us, _f3(q), [0.0] * 4, 0)


def angular_velocity(c: FlightContext):
    return (c.now_us, c.now_us, _f3(c.stack.estimator.estimate.body_rates), [0.0] * 3)


def status(c: FlightContext):
    cmd = c.stack.commander
    return (
        c.now_us,
        c.armed_us if cmd.armed else 0,
        c.takeoff_us,
        ARMING_STATE_ARMED if cmd.armed else ARMING_STATE_DISARMED,
        NAV_STATE.get(cmd.mode, 4),
        any(f.active for f in cmd.failsafes.values()),
        cmd.failsafes["datalink"].active,
        1,  # HIL_STATE_ON
        1,  # VEHICLE_TYPE_ROTARY_WING
        MAV_TYPE_QUADROTOR,
        1,
        1,
        cmd.preflight_failure() is None,
    )


def land_detected(c: FlightContext):
    landed = c.stack.commander.landed_state == LandedState.ON_GROUND
    return (c.now_us, landed, landed, landed)


def actuators(c: FlightContext):
    out = c.stack.output.motor_commands
    return (c.now_us, len(out), [float(x) for x in out] + [0.0] * (16 - len(out)))


def sensors(c: FlightContext):
    imu = c.imu
    return (c.now_us, _f3(imu.gyro), 4000, 0, _f3(imu.accel), 4000)


def gps(c: FlightContext):
    g = c.stack.last_gps
    if g is None:
        return None
    v = g.velocity_ned
    course = math.radians(g.course_deg) if math.isfinite(g.course_deg) else math.nan
    course = (course + math.pi) % (2 * math.pi) - math.pi if math.isfinite(course) else course
    return (
        c.now_us, c.now_us, g.latitude_deg, g.longitude_deg, g.altitude_m, g.fix_type, g.eph_m, g.epv_m,
        g.ground_speed, *_f3(v), course, bool(np.all(np.isfinite(v))), g.satellites,
    )  # fmt: skip


def setpoint(c: FlightContext):
    s = c.stack
    sp = s.setpoint
    v = s.velocity_setpoint
    total = 4.0 * s.params["MOT_THRUST_MAX"]
    thrust = s.output.thrust_vector / total if total > 0 else np.zeros(3)
    yaw = float(sp.yaw) if math.isfinite(sp.yaw) else math.nan
    return (c.now_us, *_f3(sp.position), yaw, math.nan, *_f3(v), [math.nan] * 3, [math.nan] * 3, _f3(thrust))


def tether(c: FlightContext):
    t = c.stack.tether.out
    angle, azimuth = math.radians(t.angle_from_down_deg), math.radians(t.azimuth_deg)
    return (c.now_us, _f3(t.force_ned), t.tension, angle, azimuth, t.weight_offset, t.valid)


@dataclass(frozen=True)
class Logged:
    topic: Topic
    rate_hz: float
    sample: Callable[[FlightContext], tuple | None]


# The logged set and rates (Hz of simulated time): fast enough to see the attitude loop's response,
# slow enough that a minute's flight stays a few hundred kilobytes to download over MAVLink.
LOGGED: tuple[Logged, ...] = (
    Logged(SENSOR_COMBINED, 50.0, sensors),
    Logged(VEHICLE_ATTITUDE, 50.0, attitude),
    Logged(VEHICLE_ANGULAR_VELOCITY, 50.0, angular_velocity),
    Logged(ACTUATOR_OUTPUTS, 50.0, actuators),
    Logged(VEHICLE_LOCAL_POSITION, 25.0, local_position),
    Logged(VEHICLE_GLOBAL_POSITION, 10.0, global_position),
    Logged(VEHICLE_LOCAL_POSITION_SETPOINT, POSITION_RATE_HZ / 2, setpoint),
    Logged(TETHER_ESTIMATE, 25.0, tether),
    Logged(VEHICLE_STATUS, 5.0, status),
    Logged(VEHICLE_LAND_DETECTED, 5.0, land_detected),
)
# Logged once per new fix rather than at a rate.
GPS = Logged(VEHICLE_GPS_POSITION, 0.0, gps)

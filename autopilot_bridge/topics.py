"""The small data records ("topics") that the autopilot's modules exchange, PX4 uORB style.

Modules never call into each other's internals: the HAL publishes sensor samples, the estimator a
vehicle estimate, the commander a setpoint, the controllers an actuator command. Frames: NED for
positions, velocities and forces; FRD for body quantities; SI units; times in microseconds of
simulator time (the HIL_SENSOR clock).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np


@dataclass
class ImuSample:
    """One HIL_SENSOR: the IMU, magnetometer and barometer at one instant."""

    time_usec: int = 0
    accel: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s^2, specific force, body FRD
    gyro: np.ndarray = field(default_factory=lambda: np.zeros(3))  # rad/s, body FRD
    mag: np.ndarray = field(default_factory=lambda: np.zeros(3))  # gauss, body FRD
    pressure_hpa: float = math.nan  # absolute pressure
    fields_updated: int = 0  # HIL_SENSOR bit mask: which groups are fresh


@dataclass
class GpsSample:
    """One HIL_GPS fix, in SI units (the wire format's degE7, mm and cm/s are converted by the HAL)."""

    time_usec: int = 0  # the autopilot's clock when the fix arrived
    latitude_deg: float = math.nan
    longitude_deg: float = math.nan
    altitude_m: float = math.nan  # MSL
    velocity_ned: np.ndarray = field(default_factory=lambda: np.full(3, math.nan))  # m/s
    eph_m: float = math.nan
    epv_m: float = math.nan
    fix_type: int = 0
    satellites: int = 0
    course_deg: float = math.nan  # NaN when unknown (wire 65535)
    ground_speed: float = math.nan  # m/s
    time_utc_usec: int = 0  # UTC from the receiver (HIL_GPS.time_usec), 0 unknown


@dataclass
class TruthSample:
    """HIL_STATE_QUATERNION: the simulator's ground truth, used only when EST_USE_TRUTH is 1."""

    time_usec: int = 0
    quaternion: np.ndarray = field(default_factory=lambda: np.array([1.0, 0.0, 0.0, 0.0]))  # w x y z
    body_rates: np.ndarray = field(default_factory=lambda: np.zeros(3))  # rad/s FRD
    latitude_deg: float = math.nan
    longitude_deg: float = math.nan
    altitude_m: float = math.nan
    velocity_ned: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s
    accel_body: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s^2 (wire: mG)


@dataclass
class VehicleEstimate:
    """What the flight software believes about the vehicle: the estimator's output."""

    time_usec: int = 0
    attitude: np.ndarray = field(default_factory=lambda: np.eye(3))  # R, body FRD -> NED
    body_rates: np.ndarray = field(default_factory=lambda: np.zeros(3))  # rad/s, bias-corrected
    position: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m, NED from the local origin
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s NED
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s^2 NED, kinematic
    specific_force: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s^2 body FRD
    attitude_valid: bool = False
    position_valid: bool = False
    origin_valid: bool = False
    origin_lat_deg: float = math.nan
    origin_lon_deg: float = math.nan
    origin_alt_m: float = math.nan  # MSL of NED z = 0


class NavState(enum.Enum):
    """Flight modes with their PX4 (main, sub) custom-mode numbers."""

    POSCTL = (3, 0)
    AUTO_TAKEOFF = (4, 2)
    AUTO_LOITER = (4, 3)
    AUTO_MISSION = (4, 4)
    AUTO_RTL = (4, 5)
    AUTO_LAND = (4, 6)
    AUTO_FOLLOW_TARGET = (4, 8)
    OFFBOARD = (6, 0)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return (main << 16) | (sub << 24)

    @classmethod
    def from_main_sub(cls, main: int, sub: int) -> NavState | None:
        for state in cls:
            if state.value == (main, sub):
                return state
        # PX4 treats AUTO with sub 0 (and MAVSDK's "hold") as loiter.
        if (main, sub) == (4, 0):
            return cls.AUTO_LOITER
        return None


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE values."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


@dataclass
class Setpoint:
    """What the position controller is asked to do. NaN in a position axis means velocity control."""

    position: np.ndarray = field(default_factory=lambda: np.full(3, math.nan))  # m NED
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s NED, feed-forward or target
    yaw: float = math.nan  # rad; NaN keeps the current heading
    max_horizontal_speed: float = math.nan  # m/s, NaN: the MPC_XY_CRUISE default
    max_up_speed: float = math.nan  # m/s
    max_down_speed: float = math.nan  # m/s
    idle: bool = False  # armed on the ground: motors at idle, controllers reset
    level: bool = False  # no horizontal control (the position estimate is lost): thrust straight up


@dataclass
class ControlOutput:
    """The controllers' output at one attitude-loop step."""

    thrust_vector: np.ndarray = field(default_factory=lambda: np.zeros(3))  # N, NED, desired
    collective_thrust: float = 0.0  # N along -body z
    moment: np.ndarray = field(default_factory=lambda: np.zeros(3))  # N m, body FRD
    motor_commands: np.ndarray = field(default_factory=lambda: np.zeros(4))  # 0..1
    attitude_setpoint: np.ndarray = field(default_factory=lambda: np.eye(3))


@dataclass
class TetherEstimate:
    """The force the tether exerts on the vehicle, inferred from thrust and acceleration (no sensor)."""

    force_ned: np.ndarray = field(default_factory=lambda: np.zeros(3))  # N, filtered
    weight_offset: float = 0.0  # N, slow estimate of the extra downward force (hover thrust estimate)
    valid: bool = False

    @property
    def tension(self) -> float:
        return float(np.linalg.norm(self.force_ned))

    @property
    def angle_from_down_deg(self) -> float:
        """Angle between the tether pull and straight down (0 = hanging vertically)."""
        t = self.tension
        if t < 1e-6:
            return 0.0
        return math.degrees(math.acos(max(-1.0, min(1.0, self.force_ned[2] / t))))

    @property
    def azimuth_deg(self) -> float:
        """Compass direction the tether pulls toward (0 = north, 90 = east)."""
        return math.degrees(math.atan2(self.force_ned[1], self.force_ned[0])) % 360.0


@dataclass
class WinchStatus:
    """The last WINCH_STATUS of this vehicle's winch (component 169), in SI units; time in simulator s."""

    received_s: float = -math.inf  # when it arrived, on the flight stack's clock
    line_length: float = math.nan  # m of tether out
    speed: float = math.nan  # m/s, positive paying out
    tension: float = math.nan  # N at the drum (the message carries kg)
    flags: int = 0  # MAV_WINCH_STATUS_FLAG bits


@dataclass
class FollowTarget:
    """The last FOLLOW_TARGET accepted, in the local NED frame; time in simulator s."""

    received_s: float = -math.inf
    system_id: int = 0
    position: np.ndarray = field(default_factory=lambda: np.full(3, math.nan))  # m NED from the origin
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s NED (zero when not given)
    course: float = math.nan  # rad, direction of motion (kept while the target stands still)

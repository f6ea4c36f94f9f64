"""The follow-me target (FOLLOW_TARGET, msg 144) and where to fly relative to it.

Which sender is followed: PX4's MavlinkReceiver::handle_message_follow_target takes FOLLOW_TARGET from
any system (ours excepted, as every receiver skips its own); ArduPilot's AP_Follow::handle_msg skips
its own system id and follows FOLL_SYSID, or, when that is 0, the first system it hears (forgotten
after 10 s of silence, AP_FOLLOW_SYSID_TIMEOUT_MS). Both treat the target as lost 3 s after its last
message (PX4 TargetEstimator GNSS_MESSAGE_STALE_TIMEOUT_MS, ArduPilot AP_FOLLOW_TIMEOUT_MS) and
predict it forward by its velocity meanwhile (AP_Follow::get_target_location_and_velocity).

Where to fly: PX4's FlightTaskAutoFollowTarget puts the vehicle FLW_TGT_DST from the target at
FLW_TGT_FA from its course, FLW_TGT_HT above home (FLW_TGT_ALT_M 0, 1) or above the target (2);
ArduCopter's FOLLOW at FOLL_OFS_X/Y/Z from the target, north-east-down or turned with its course
(FOLL_OFS_TYPE). Pure: the MAVLink side converts the message to the local frame.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot_bridge.params import ParamTable
from autopilot_bridge.topics import FollowTarget

TARGET_TIMEOUT_S = 3.0
SYSID_FORGET_S = 10.0
COURSE_MIN_SPEED = 0.5  # m/s: slower than this the target's course is kept, not re-read


class FollowTracker:
    """The target being followed, as FOLLOW_TARGET messages report it."""

    def __init__(self, params: ParamTable) -> None:
        self.params = params
        self.target = FollowTarget()
        self.sysid_param = ""  # the ArduCopter face sets "FOLL_SYSID": only that system (0: the first)

    def accepts(self, system_id: int, now: float) -> bool:
        if system_id == self.params.get_int("MAV_SYS_ID"):
            return False
        if not self.sysid_param:
            return True
        wanted = self.params.get_int(self.sysid_param)
        if wanted:
            return system_id == wanted
        latched = self.target.system_id
        return not latched or latched == system_id or now - self.target.received_s > SYSID_FORGET_S

    def on_message(
        self, now: float, system_id: int, position: np.ndarray, velocity: np.ndarray | None
    ) -> bool:
        """A FOLLOW_TARGET in the local frame (velocity None when not given); False if not ours to follow."""
        if not (self.accepts(system_id, now) and np.all(np.isfinite(position))):
            return False
        given = velocity is not None and np.all(np.isfinite(velocity))
        v = np.asarray(velocity, float) if given else np.zeros(3)
        course = self.target.course
        if math.hypot(v[0], v[1]) >= COURSE_MIN_SPEED:
            course = math.atan2(v[1], v[0])
        self.target = FollowTarget(now, system_id, np.asarray(position, float).copy(), v, course)
        return True

    def fresh(self, now: float) -> bool:
        return now - self.target.received_s <= TARGET_TIMEOUT_S

    @property
    def heard(self) -> bool:
        return math.isfinite(self.target.received_s)

    def position_at(self, now: float) -> np.ndarray:
        """The target's position now: the last report moved on by its velocity (up to the timeout)."""
        t = self.target
        age = min(max(now - t.received_s, 0.0), TARGET_TIMEOUT_S)
        return t.position + t.velocity * age


def px4_offset(params: ParamTable, course: float) -> np.ndarray:
    """FLW_TGT_DST from the target at FLW_TGT_FA clockwise from its course (0: in front, 180: behind)."""
    heading = (course if math.isfinite(course) else 0.0) + math.radians(params["FLW_TGT_FA"])
    distance = params["FLW_TGT_DST"]
    return np.array([distance * math.cos(heading), distance * math.sin(heading), 0.0])


def ardupilot_offset(params: ParamTable, course: float) -> np.ndarray:
    """FOLL_OFS_X/Y/Z, north-east-down (FOLL_OFS_TYPE 0) or forward-right-down along the course (1)."""
    x, y, z = params["FOLL_OFS_X"], params["FOLL_OFS_Y"], params["FOLL_OFS_Z"]
    if params.get_int("FOLL_OFS_TYPE") == 1 and math.isfinite(course):
        c, s = math.cos(course), math.sin(course)
        x, y = c * x - s * y, s * x + c * y
    return np.array([x, y, z])


def clamp_to_sphere(point: np.ndarray, centre: np.ndarray, radius: float) -> np.ndarray:
    """`point`, or the nearest point of the ball around `centre` when it lies outside (the tether's reach)."""
    d = point - centre
    distance = float(np.linalg.norm(d))
    if distance <= radius or distance == 0.0:
        return point
    return centre + d * (radius / distance)

"""The moving base on the ground link: a follow-me target, as a truck's or ship's position source is.

The base is a MAVLink system of its own (config.base_system_id: never the vehicle's, since ArduPilot's
AP_Follow skips its own system id) with one component, MAV_COMP_ID_ONBOARD_COMPUTER: HEARTBEAT at 1 Hz
(MAV_TYPE_GROUND_ROVER for a truck, MAV_TYPE_SURFACE_BOAT for a ship) and FOLLOW_TARGET (144) at
`base.follow_target_hz` of simulation time, what PX4's follow-target mode and ArduPilot's AP_Follow
read (docs/sitl.md, "The moving base"). It reports the anchor point (the winch on the base): position,
velocity and acceleration in closed form from vehicle_model.base_motion, attitude and body rates.
Commands addressed to its system are refused as UNSUPPORTED: it is a position source only.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from sitl.config import BaseConfig
from sitl.ground_link import Cadence, GroundLink
from sitl.truth import quaternion_from_rotation
from vehicle_model import rotation_from_euler
from vehicle_model.base_motion import BaseMotion, BaseSample

COMPONENT_ID = mavlink.MAV_COMP_ID_ONBOARD_COMPUTER  # 191
MAV_TYPES = {"truck": mavlink.MAV_TYPE_GROUND_ROVER, "ship": mavlink.MAV_TYPE_SURFACE_BOAT}
# FOLLOW_TARGET.est_capabilities bits: position, velocity, acceleration, attitude and rates.
CAPABILITIES = 0b1111

# (north, east, down) m -> (latitude deg, longitude deg, altitude m above mean sea level)
Geodetic = Callable[[float, float, float], tuple[float, float, float]]


def body_rates(sample: BaseSample) -> np.ndarray:
    """Body rates (rad/s, FRD) from the Z-Y-X Euler angles and their rates."""
    roll, pitch, _ = (float(a) for a in sample.attitude)
    droll, dpitch, dheading = (float(a) for a in sample.attitude_rate)
    return np.array([
        droll - dheading * math.sin(pitch),
        dpitch * math.cos(roll) + dheading * math.sin(roll) * math.cos(pitch),
        -dpitch * math.sin(roll) + dheading * math.cos(roll) * math.cos(pitch),
    ])


def follow_target(mav: mavlink.MAVLink, time_us: int, sample: BaseSample, geodetic: Geodetic
                  ) -> mavlink.MAVLink_follow_target_message:
    """FOLLOW_TARGET of the anchor point: timestamp in ms of simulation time, altitude AMSL."""
    latitude, longitude, altitude = geodetic(*(float(x) for x in sample.position))
    quaternion = quaternion_from_rotation(rotation_from_euler(*(float(a) for a in sample.attitude)))
    return mav.follow_target_encode(
        time_us // 1000, CAPABILITIES, round(latitude * 1e7), round(longitude * 1e7), altitude,
        [float(v) for v in sample.velocity], [float(a) for a in sample.acceleration],
        [float(q) for q in quaternion], [float(r) for r in body_rates(sample)], [0.0, 0.0, 0.0], 0)


class BaseComponent:
    """The base behind the ground link: FOLLOW_TARGET and HEARTBEAT when due."""

    def __init__(self, config: BaseConfig, system_id: int, motion: BaseMotion, geodetic: Geodetic) -> None:
        self.config = config
        self.motion = motion
        self.geodetic = geodetic
        self.system_id = system_id
        self.mav = mavlink.MAVLink(None, srcSystem=system_id, srcComponent=COMPONENT_ID)
        self.mav_type = MAV_TYPES.get(config.kind, mavlink.MAV_TYPE_GENERIC)
        self.cadence = Cadence(round(1e6 / config.follow_target_hz))
        self.targets_sent = 0

    def due(self, time_us: int, idle: bool) -> list[bytes]:
        heartbeat, target = self.cadence.due(time_us, idle)
        return [self._heartbeat()] * heartbeat + ([self._target(time_us)] if target else [])

    def _heartbeat(self) -> bytes:
        return self.mav.heartbeat_encode(self.mav_type, mavlink.MAV_AUTOPILOT_INVALID, 0, 0,
                                         mavlink.MAV_STATE_ACTIVE).pack(self.mav)

    def _target(self, time_us: int) -> bytes:
        self.targets_sent += 1
        sample = self.motion.sample(time_us * 1e-6)
        return follow_target(self.mav, time_us, sample, self.geodetic).pack(self.mav)

    def handle(self, message: mavlink.MAVLink_message, sender: tuple[str, int], link: GroundLink) -> bool:
        if message.target_system != self.system_id:
            return False
        link.send(self.mav.command_ack_encode(message.command, mavlink.MAV_RESULT_UNSUPPORTED, 0, 0,
                                              message.get_srcSystem(), message.get_srcComponent()
                                              ).pack(self.mav), sender)
        return True

"""The PX4 face: PX4 SITL's MAVLink manners where they are PX4's own.

HEARTBEAT with MAV_AUTOPILOT_PX4 and the (main, sub) custom mode of `topics.NavState`; modes set
by SET_MODE and DO_SET_MODE in that numbering; AUTOPILOT_VERSION with PX4's capabilities and
version (px4_identity). The rest of PX4's behaviour is the shared default of `mavlink_gcs` (the
"normal" and "onboard" stream sets, bytewise parameter encoding, PX4 parameter names, commands),
which the ArduCopter face overrides where ArduPilot differs.
"""

from __future__ import annotations

import math

from pymavlink.dialects.v20 import common as mavlink

from autopilot_bridge import px4_identity
from autopilot_bridge.commander import CommandResult
from autopilot_bridge.face import Face
from autopilot_bridge.topics import NavState

CAPABILITIES = (
    mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
    | mavlink.MAV_PROTOCOL_CAPABILITY_FTP
)


class Px4Face(Face):
    name = "px4"

    def build_heartbeat(self):
        gcs = self.gcs
        cmd = gcs.stack.commander
        base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (
            mavlink.MAV_MODE_FLAG_SAFETY_ARMED if cmd.armed else 0
        )
        if not gcs._sim_alive() or not gcs.stack.estimator.estimate.attitude_valid:
            state = mavlink.MAV_STATE_BOOT if not gcs._sim_alive() else mavlink.MAV_STATE_STANDBY
        elif any(f.active for f in cmd.failsafes.values()):
            state = mavlink.MAV_STATE_CRITICAL
        else:
            state = mavlink.MAV_STATE_ACTIVE if cmd.armed else mavlink.MAV_STATE_STANDBY
        yield gcs._mav().heartbeat_encode(
            mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base, cmd.mode.custom_mode, state
        )

    def on_set_mode(self, ls, msg, address, sender) -> None:
        stack = self.gcs.stack
        if not msg.base_mode & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = stack.commander.deny("SET_MODE without custom mode not supported")
        else:
            main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
            result = stack.commander.set_mode(NavState.from_main_sub(main, sub), stack.link)
        self.gcs._ack(ls, address, sender, mavlink.MAV_CMD_DO_SET_MODE, result)

    def command(self, ls, address, sender, command: int, p: list[float], frame: int | None):
        if command != mavlink.MAV_CMD_DO_SET_MODE:
            return None
        cmd = self.gcs.stack.commander
        if not (math.isfinite(p[0]) and int(p[0]) & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
            return cmd.deny("DO_SET_MODE needs a custom mode")
        if not (math.isfinite(p[1]) and math.isfinite(p[2])):
            return cmd.deny("DO_SET_MODE: mode is not a number")
        mode = NavState.from_main_sub(int(p[1]), int(p[2]))
        result: CommandResult = cmd.set_mode(mode, self.gcs.stack.link)
        return result

    def build_autopilot_version(self):
        """PX4's version (px4_identity says which and why), ours in the custom version fields."""
        px4 = px4_identity.packed_version(*px4_identity.PX4_VERSION)
        ours = px4_identity.custom_version()
        yield self.gcs._mav().autopilot_version_encode(
            CAPABILITIES, px4, px4, 0, 0, ours, ours, [0] * 8, 0, 0, 0x7E75_5157
        )

"""The ArduCopter face: what MAVProxy, DroneKit and other ArduPilot-first clients rely on.

HEARTBEAT as ArduCopter sends it (MAV_AUTOPILOT_ARDUPILOTMEGA, custom_mode = the ArduCopter mode
number), ArduCopter's mode numbers mapped onto the flight stack's navigation states, ArduPilot's
command dialect (GUIDED take-off above home, MISSION_ITEM current = 2 as a guided goto, CONDITION_YAW,
DO_LAND_START), stream groups set by REQUEST_DATA_STREAM and the SRn_* parameters, ArduPilot
parameter names for the same controller values (one value, two names), C-cast parameter encoding,
EKF_STATUS_REPORT, and missions whose item 0 is home. Sources are cited in docs/autopilot.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as apm

from autopilot_bridge.commander import (
    ACCEPTED,
    DENIED,
    FAILED,
    UNSUPPORTED,
    WARNING,
    CommandResult,
)
from autopilot_bridge.face import Face
from autopilot_bridge.mission import SendCount, SendItem, SendRequest
from autopilot_bridge.params import INT32
from autopilot_bridge.rotation import to_euler, wrap_pi
from autopilot_bridge.topics import LandedState, NavState

# ArduCopter's mode numbers (ArduCopter/mode.h, enum class Mode::Number).
MODE_NAMES = {
    0: "STABILIZE",
    1: "ACRO",
    2: "ALT_HOLD",
    3: "AUTO",
    4: "GUIDED",
    5: "LOITER",
    6: "RTL",
    7: "CIRCLE",
    9: "LAND",
    11: "DRIFT",
    13: "SPORT",
    14: "FLIP",
    15: "AUTOTUNE",
    16: "POSHOLD",
    17: "BRAKE",
    18: "THROW",
    19: "AVOID_ADSB",
    20: "GUIDED_NOGPS",
    21: "SMART_RTL",
    22: "FLOWHOLD",
    23: "FOLLOW",
    24: "ZIGZAG",
    25: "SYSTEMID",
    26: "AUTOROTATE",
    27: "AUTO_RTL",
    28: "TURTLE",
}
AUTO, GUIDED, LOITER, RTL, LAND, POSHOLD, BRAKE, SMART_RTL, FOLLOW = 3, 4, 5, 6, 9, 16, 17, 21, 23
# The modes that make sense without RC, and the navigation state each one flies.
FLOWN = {
    AUTO: NavState.AUTO_MISSION,
    GUIDED: NavState.AUTO_LOITER,
    LOITER: NavState.AUTO_LOITER,
    RTL: NavState.AUTO_RTL,
    LAND: NavState.AUTO_LAND,
    POSHOLD: NavState.POSCTL,
    BRAKE: NavState.AUTO_LOITER,
    SMART_RTL: NavState.AUTO_RTL,
    FOLLOW: NavState.AUTO_FOLLOW_TARGET,
}
# The navigation states a mode may pass through and still be that mode (GUIDED takes off, follows
# setpoints and, when they stop, holds).
STAYS = {
    AUTO: {NavState.AUTO_MISSION},
    GUIDED: {NavState.AUTO_LOITER, NavState.AUTO_TAKEOFF, NavState.OFFBOARD, NavState.POSCTL},
    LOITER: {NavState.AUTO_LOITER},
    RTL: {NavState.AUTO_RTL},
    LAND: {NavState.AUTO_LAND},
    POSHOLD: {NavState.POSCTL},
    BRAKE: {NavState.AUTO_LOITER},
    SMART_RTL: {NavState.AUTO_RTL},
    FOLLOW: {NavState.AUTO_FOLLOW_TARGET},
}
# The mode reported when the flight stack changes state by itself (a failsafe, the end of a mission).
REPORTED = {
    NavState.AUTO_LOITER: LOITER,
    NavState.POSCTL: POSHOLD,
    NavState.AUTO_MISSION: AUTO,
    NavState.AUTO_RTL: RTL,
    NavState.AUTO_LAND: LAND,
    NavState.AUTO_TAKEOFF: GUIDED,
    NavState.OFFBOARD: GUIDED,
    NavState.AUTO_FOLLOW_TARGET: FOLLOW,
}
NEEDS_RC = (0, 1, 2)  # STABILIZE, ACRO, ALT_HOLD: a pilot's sticks fly them
NOT_ARMABLE = (RTL, LAND, SMART_RTL, AUTO, BRAKE)  # Mode::allows_arming() false (AUTO: AUTO_OPTIONS 0)
GUIDED_FLAG = (AUTO, RTL, LOITER, GUIDED, POSHOLD, BRAKE, SMART_RTL, FOLLOW)  # GCS_MAVLINK_Copter::base_mode
FORCE_ARM_MAGIC = (2989, 21196)  # ArduPilot's arm and disarm magic (MAVProxy `arm throttle force`)
CMD_DO_LAND_START = 189
MISSION_ERROR, MISSION_ACCEPTED = 1, 0
FLIGHT_SW_VERSION = (4 << 24) | (5 << 16) | (0 << 8) | apm.FIRMWARE_VERSION_TYPE_OFFICIAL
CAPABILITIES = (
    apm.MAV_PROTOCOL_CAPABILITY_PARAM_FLOAT
    | apm.MAV_PROTOCOL_CAPABILITY_MISSION_INT
    | apm.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
    | apm.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED
    | apm.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_GLOBAL_INT
    | apm.MAV_PROTOCOL_CAPABILITY_MAVLINK2
    | apm.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_C_CAST
    | apm.MAV_PROTOCOL_CAPABILITY_FTP  # the shared read-only subset (mavlink_ftp): a NAK at once for the rest
)

# ArduPilot's stream groups (GCS_MAVLINK_Parameters in ArduCopter/GCS_Mavlink.cpp: SRn_<group>) and
# the messages of each that tethersim has. EXTENDED_SYS_STATE, HOME_POSITION and the tether's
# NAMED_VALUE_FLOAT are tethersim's additions (EXT_STAT, EXTRA3).
GROUPS = (
    "RAW_SENS", "EXT_STAT", "RC_CHAN", "RAW_CTRL", "POSITION", "EXTRA1", "EXTRA2", "EXTRA3", "PARAMS", "ADSB"
)
GROUP_MESSAGES = {
    "EXT_STAT": ("SYS_STATUS", "MISSION_CURRENT", "GPS_RAW_INT", "EXTENDED_SYS_STATE"),
    "POSITION": ("GLOBAL_POSITION_INT", "LOCAL_POSITION_NED"),
    "EXTRA1": ("ATTITUDE",),
    "EXTRA2": ("VFR_HUD",),
    "EXTRA3": ("SYSTEM_TIME", "BATTERY_STATUS", "EKF_STATUS_REPORT", "HOME_POSITION", "NAMED_VALUE_FLOAT"),
}
DEFAULT_GROUP_HZ = {"EXT_STAT": 2.0, "POSITION": 3.0, "EXTRA1": 4.0, "EXTRA2": 4.0, "EXTRA3": 2.0}
# Only SET_MESSAGE_INTERVAL turns these on.
OFF_BY_DEFAULT = ("ATTITUDE_QUATERNION", "POSITION_TARGET_LOCAL_NED")
# MAV_DATA_STREAM ids of REQUEST_DATA_STREAM -> group (0: all).
DATA_STREAMS = {1: "RAW_SENS", 2: "EXT_STAT", 3: "RC_CHAN", 4: "RAW_CTRL", 6: "POSITION",
                10: "EXTRA1", 11: "EXTRA2", 12: "EXTRA3"}
SERIAL_OF_LINK = {"tcp": 0, "gcs": 1, "api": 2}  # SR0: SITL's SERIAL0 on TCP 5760
MAX_STREAM_HZ = 50.0

# Frames of SET_POSITION_TARGET_* ArduCopter accepts in GUIDED.
LOCAL_NED, LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED = 1, 7, 8, 9
TERRAIN_FRAMES = (10, 11)  # above terrain: flat ground at home here, so relative to home
GLOBAL_FRAMES = (0, 5)
RELATIVE_FRAMES = (3, 6)


@dataclass(frozen=True)
class Alias:
    """An ArduPilot parameter name for a flight-stack parameter: face value = stack value * scale,
    or, for an enumeration, face value <-> stack value through `choices` (face -> stack)."""

    name: str
    target: str
    scale: float = 1.0
    kind: str = ""
    choices: tuple[tuple[int, int], ...] = ()


# FS_GCS_ENABLE (ArduCopter/Parameters.cpp) onto NAV_DLL_ACT: 0 off, 1 RTL, 3/4 SmartRTL (RTL here),
# 5 land, 7 brake (hold).
ALIASES = (
    Alias("WPNAV_SPEED", "MPC_XY_CRUISE", 100.0),  # cm/s
    Alias("WPNAV_SPEED_UP", "MPC_Z_VEL_MAX_UP", 100.0),
    Alias("WPNAV_SPEED_DN", "MPC_Z_VEL_MAX_DN", 100.0),
    Alias("WPNAV_RADIUS", "NAV_ACC_RAD", 100.0),  # cm
    Alias("LAND_SPEED", "MPC_LAND_SPEED", 100.0),
    Alias("ANGLE_MAX", "MPC_TILTMAX_AIR", 100.0),  # centidegrees
    Alias("RTL_ALT", "RTL_RETURN_ALT", 100.0),  # cm above home, capped by the tether's reach
    Alias("PILOT_TKOFF_ALT", "MIS_TAKEOFF_ALT", 100.0),
    Alias("DISARM_DELAY", "COM_DISARM_LAND", 1.0, INT32),  # s
    Alias("FS_GCS_TIMEOUT", "COM_DL_LOSS_T"),
    Alias("GUID_TIMEOUT", "COM_OF_LOSS_T"),
    Alias(
        "FS_GCS_ENABLE", "NAV_DLL_ACT", kind=INT32, choices=((0, 0), (1, 2), (3, 2), (4, 2), (5, 3), (7, 1))
    ),
    Alias("PSC_POSXY_P", "MPC_XY_P"),
    Alias("PSC_POSZ_P", "MPC_Z_P"),
    Alias("ATC_ANG_RLL_P", "MC_ROLL_P"),
    Alias("ATC_ANG_PIT_P", "MC_PITCH_P"),
    Alias("ATC_ANG_YAW_P", "MC_YAW_P"),
)


# Read-only values clients look for: ARMING_CHECK 1 (all checks: MAVProxy's arm module warns
# "Arming checks disabled" otherwise; tethersim's checks cannot be turned off), SYSID_THISMAV.
CONSTANTS = (("ARMING_CHECK", 1.0), ("SYSID_THISMAV", 1.0))


@dataclass(frozen=True)
class Entry:
    """One parameter as this face lists it."""

    name: str
    kind: str
    alias: Alias | None = None
    target: str = ""  # the stack parameter (aliases and plain names)
    group: tuple[int, str] | None = None  # SRn_<group>: (serial, group)
    constant: float | None = None


class ArduPilotParams:
    """The parameter list in ArduPilot's names and C-cast encoding, over the same ParamTable.

    Aliased parameters appear under their ArduPilot name in their table position; the rest (the
    tether parameters among them) keep their one name; the SRn_* stream rates follow. The stack
    name of an aliased parameter is still accepted by name, so both names reach the one value.
    """

    def __init__(self, table, face: ArduPilotFace) -> None:
        self.table = table
        self.face = face
        by_target = {a.target: a for a in ALIASES}
        self.specs: list[Entry] = []
        for spec in table.specs:
            alias = by_target.get(spec.name)
            if alias is None:
                self.specs.append(Entry(spec.name, spec.kind, None, spec.name))
            else:
                self.specs.append(Entry(alias.name, alias.kind or spec.kind, alias, spec.name))
        for name, value in CONSTANTS:
            self.specs.append(Entry(name, INT32, constant=value))
        for serial in sorted(set(SERIAL_OF_LINK.values())):
            for group in GROUPS:
                self.specs.append(Entry(f"SR{serial}_{group}", INT32, group=(serial, group)))
        self._index = {e.name: i for i, e in enumerate(self.specs)}
        for i, e in enumerate(self.specs):
            if e.alias is not None:
                self._index.setdefault(e.target, i)

    def __len__(self) -> int:
        return len(self.specs)

    def index(self, name: str) -> int:
        return self._index.get(name, -1)

    def value(self, i: int) -> float:
        e = self.specs[i]
        if e.constant is not None:
            return e.constant
        if e.group is not None:
            return self.face.group_rate(*e.group)
        stack_value = self.table[e.target]
        a = e.alias
        if a is None:
            return stack_value
        if a.choices:
            for face_value, target_value in a.choices:
                if target_value == int(stack_value):
                    return float(face_value)
        return stack_value * a.scale

    def wire_value(self, i: int) -> float:
        """ArduPilot sends every parameter as a float carrying its value (C cast), integers too."""
        return float(self.value(i))

    def set(self, name: str, value: float) -> str | None:
        i = self.index(name)
        if i < 0:
            return f"unknown parameter {name!r}"
        e = self.specs[i]
        if not math.isfinite(value):
            return f"{name}: not a finite number"
        if e.constant is not None:
            return None if value == e.constant else f"{name} is fixed at {e.constant:g} in tethersim"
        if e.group is not None:
            if not 0 <= value <= MAX_STREAM_HZ:
                return f"{name} {value:g}: out of range [0, {MAX_STREAM_HZ:g}]"
            self.face.set_group_rate(e.group[0], e.group[1], round(value))
            return None
        a = e.alias
        if a is None or name == e.target:
            return self.table.set(e.target, value)
        if a.kind == INT32 and value != int(value):
            return f"{name} {value:g}: must be an integer"
        if a.choices:
            mapped = dict(a.choices).get(int(value))
            if mapped is None:
                return f"{name} {value:g}: must be one of {[c[0] for c in a.choices]}"
            target_value = float(mapped)
        else:
            target_value = value / a.scale
        reason = self.table.set(e.target, target_value)
        return f"{name} {value:g}: {reason}" if reason else None


class ArduPilotFace(Face):
    name = "ardupilot"
    dialect = apm
    extra_message_ids = {apm.MAVLINK_MSG_ID_EKF_STATUS_REPORT: "EKF_STATUS_REPORT"}  # noqa: RUF012

    def __init__(self) -> None:
        super().__init__()
        self.selected = LOITER  # boots holding (ArduCopter boots in STABILIZE, which needs RC)
        self.group_rates = {
            (serial, group): int(DEFAULT_GROUP_HZ.get(group, 0.0))
            for serial in set(SERIAL_OF_LINK.values())
            for group in GROUPS
        }
        self._params: ArduPilotParams | None = None

    def attach(self, gcs) -> None:
        """FOLLOW flies AP_Follow's offsets (FOLL_OFS_*) and follows FOLL_SYSID (0: the first heard)."""
        super().attach(gcs)
        stack = getattr(gcs, "stack", None)  # None: a face tested on its own, without a flight stack
        if stack is not None:
            stack.navigator.follow_style = "ardupilot"
            stack.follow.sysid_param = "FOLL_SYSID"

    # ---- modes --------------------------------------------------------------------------
    def mode(self) -> int:
        """The ArduCopter mode now: the one selected, unless the flight stack has moved on by itself."""
        nav = self.gcs.stack.commander.mode
        if nav not in STAYS[self.selected]:
            self.selected = REPORTED[nav]
        return self.selected

    def _refused(self, text: str, result: int = FAILED, since: int | None = None) -> CommandResult:
        """Refuse with the text ArduPilot would send; `since`: the flight stack's own wording of the
        refusal (its texts from that index on) is replaced."""
        cmd = self.gcs.stack.commander
        if since is not None:
            del cmd.texts[since:]
        cmd.say(WARNING, text)
        return CommandResult(result, text)

    def set_mode(self, number: int) -> CommandResult:
        """Copter::set_mode: refused modes say why in "Mode change to X failed: reason"."""
        name = MODE_NAMES.get(number)
        if name is None:
            return self._refused(f"No such mode {number}")
        if number in NEEDS_RC:
            return self._refused(f"Mode change to {name} failed: requires RC")
        if number not in FLOWN:
            return self._refused(f"Mode change to {name} failed: not available")
        stack = self.gcs.stack
        if number == FOLLOW and stack.params.get_int("FOLL_ENABLE") != 1:  # ModeFollow::init
            return self._refused("Mode change to FOLLOW failed: set FOLL_ENABLE = 1")
        cmd = stack.commander
        current = self.mode()
        if number == current:
            return CommandResult(ACCEPTED)
        if cmd.mode not in STAYS[number] or number == BRAKE:
            said = len(cmd.texts)
            result = cmd.set_mode(FLOWN[number], stack.link)
            if not result.accepted:
                return self._refused(f"Mode change to {name} failed: {_reason(result.reason)}", since=said)
        self.selected = number
        return CommandResult(ACCEPTED)

    def on_set_mode(self, ls, msg, address, sender) -> None:
        """SET_MODE (older pymavlink and DroneKit): acknowledged as DO_SET_MODE, as ArduPilot does."""
        if msg.base_mode & apm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED:
            result = self.set_mode(int(msg.custom_mode))
        else:
            result = CommandResult(UNSUPPORTED, "SET_MODE needs a custom mode")
        self.gcs._ack(ls, address, sender, apm.MAV_CMD_DO_SET_MODE, result)

    # ---- commands -----------------------------------------------------------------------
    def command(self, ls, address, sender, command: int, p: list[float], frame: int | None):
        cmd = self.gcs.stack.commander
        if command == apm.MAV_CMD_DO_SET_MODE:
            if not (math.isfinite(p[0]) and int(p[0]) & apm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED):
                return CommandResult(UNSUPPORTED, "DO_SET_MODE needs a custom mode")
            if not math.isfinite(p[1]):
                return self._refused("DO_SET_MODE: mode is not a number", DENIED)
            return self.set_mode(int(p[1]))
        if command == apm.MAV_CMD_COMPONENT_ARM_DISARM:
            force = any(abs(p[1] - magic) < 0.5 for magic in FORCE_ARM_MAGIC)
            if p[0] == 1.0:
                if cmd.armed:
                    return CommandResult(ACCEPTED)
                if self.mode() in NOT_ARMABLE and not force:
                    return self._refused(f"Arm: {MODE_NAMES[self.mode()]} mode not armable")
                result = cmd.arm(force)
            elif p[0] == 0.0:
                result = cmd.disarm(force)
            else:
                return CommandResult(DENIED, "param1 must be 0 or 1")
            return result if result.accepted else CommandResult(FAILED, result.reason)
        if command == apm.MAV_CMD_NAV_TAKEOFF:
            return self._takeoff(p[6])
        if command == CMD_DO_LAND_START:
            if not cmd.flying:
                return self._refused("DO_LAND_START: no landing sequence")
            return self.set_mode(LAND)
        if command == apm.MAV_CMD_CONDITION_YAW:
            return self._condition_yaw(p)
        if command in (apm.MAV_CMD_MISSION_START, apm.MAV_CMD_DO_SET_MISSION_CURRENT) and math.isfinite(p[0]):
            p[0] = p[0] - 1 if p[0] >= 1 else -1  # item 0 is home; MISSION_START 0: from the current item
        return None

    def _takeoff(self, relative: float) -> CommandResult:
        """GUIDED take-off (Mode::do_user_takeoff): armed, on the ground, p7 metres above home."""
        cmd = self.gcs.stack.commander
        if not cmd.armed:
            return self._refused("Takeoff: motors not armed")
        if self.mode() != GUIDED:
            return self._refused("Takeoff: requires GUIDED mode")
        if cmd.flying:  # ArduCopter takes off only from the ground (land_complete)
            return self._refused("Takeoff: already flying")
        if not math.isfinite(relative):
            return self._refused("Takeoff: altitude is not a number", DENIED)
        if not cmd.home.valid:
            return self._refused("Takeoff: no home position")
        est = self.gcs.stack.estimator.estimate
        if relative <= cmd.home.position[2] - est.position[2]:  # Mode::do_user_takeoff: must climb
            return self._refused(f"Takeoff: {relative:.1f} m is not above the vehicle")
        result = cmd.takeoff(cmd.home.altitude_m + relative)
        return result if result.accepted else CommandResult(FAILED, result.reason)

    def _condition_yaw(self, p: list[float]) -> CommandResult:
        """p1 angle (deg), p2 rate, p3 direction (-1 ccw, 1 cw), p4 1 relative / 0 absolute."""
        stack = self.gcs.stack
        cmd = stack.commander
        angle = p[0]
        if not (math.isfinite(angle) and 0.0 <= angle <= 360.0):
            return self._refused("CONDITION_YAW: angle must be 0-360", DENIED)
        if not cmd.flying or cmd.mode not in (NavState.AUTO_LOITER, NavState.POSCTL):
            return self._refused("CONDITION_YAW: not holding in flight")
        nav = stack.navigator
        if math.isfinite(p[3]) and p[3] != 0.0:
            sign = -1.0 if math.isfinite(p[2]) and p[2] < 0 else 1.0
            nav.hold_yaw = wrap_pi(nav.hold_yaw + sign * math.radians(angle))
        else:
            nav.hold_yaw = wrap_pi(math.radians(angle))
        return CommandResult(ACCEPTED)

    # ---- guided targets -----------------------------------------------------------------
    def _guided_goto(self, lat: float, lon: float, alt: float, frame: int) -> tuple[bool, str]:
        """MISSION_ITEM(_INT) current=2 (MAVProxy `guided`, DroneKit simple_goto): fly there in GUIDED."""
        cmd = self.gcs.stack.commander
        if self.mode() != GUIDED:
            return False, "Guided target ignored: not in GUIDED"
        if frame in GLOBAL_FRAMES:
            relative = False
        elif frame in RELATIVE_FRAMES + TERRAIN_FRAMES:
            relative = True
        else:
            return False, f"Guided target ignored: frame {frame} not supported"
        said = len(cmd.texts)
        result = cmd.reposition(lat, lon, alt, relative, math.nan, math.nan)
        if not result.accepted:
            del cmd.texts[said:]  # said again below, as a guided target
            return False, result.reason.replace("Reposition", "Guided target")
        self.selected = GUIDED
        return True, ""

    def _mission_item(self, ls, msg, lat: float, lon: float, address, sender, shared) -> None:
        if msg.current not in (2, 3):
            return self._upload_item(ls, msg, shared, address, sender)
        if msg.current == 3:  # change altitude only
            lat = lon = math.nan
        ok, reason = self._guided_goto(lat, lon, float(msg.z), int(msg.frame))
        if not ok:
            self.gcs.stack.commander.say(WARNING, reason)
        result = MISSION_ACCEPTED if ok else MISSION_ERROR
        ls.link.send(self.gcs._mav().mission_ack_encode(sender[0], sender[1], result, 0), address)
        return None

    def on_mission_item_int(self, ls, msg, address, sender) -> None:
        ok = msg.x != 0 or msg.y != 0
        lat, lon = (msg.x * 1e-7, msg.y * 1e-7) if ok else (math.nan, math.nan)
        self._mission_item(ls, msg, lat, lon, address, sender, self.gcs._on_mission_item_int)

    def on_mission_item(self, ls, msg, address, sender) -> None:
        ok = math.isfinite(msg.x) and math.isfinite(msg.y) and (msg.x != 0 or msg.y != 0)
        lat, lon = (float(msg.x), float(msg.y)) if ok else (math.nan, math.nan)
        self._mission_item(ls, msg, lat, lon, address, sender, self.gcs._on_mission_item)

    def _steer(
        self, accepted: bool, position: np.ndarray, velocity: np.ndarray, yaw: float, yaw_rate: float
    ) -> None:
        """A setpoint in GUIDED: positions alone are held as a target; velocities are followed as a stream."""
        stack = self.gcs.stack
        cmd = stack.commander
        if not accepted or not cmd.flying:
            return
        if np.any(np.isfinite(velocity)) or math.isfinite(yaw_rate):
            if cmd.mode != NavState.OFFBOARD:
                self.gcs._update_link_status(self.gcs.clock())
                cmd.set_mode(NavState.OFFBOARD, stack.link)
            return
        if cmd.mode == NavState.OFFBOARD:
            return
        here = stack.estimator.estimate.position
        target = np.where(np.isnan(position), here, position)
        if cmd.mode != NavState.AUTO_LOITER:
            cmd.set_mode(NavState.AUTO_LOITER, stack.link)
        stack.navigator.set_hold(target, yaw if math.isfinite(yaw) else None, math.nan)

    def _through_shared(self, handler, ls, msg, address, sender) -> None:
        if self.mode() != GUIDED:
            return  # ArduCopter ignores targets outside GUIDED
        o = self.gcs.offboard
        before = o.received_wall
        handler(ls, msg, address, sender)
        self._steer(o.received_wall != before, o.position, o.velocity, o.yaw, o.yaw_rate)

    def on_set_position_target_local_ned(self, ls, msg, address, sender) -> None:
        """LOCAL_NED; LOCAL_OFFSET_NED (from here); BODY_NED and BODY_OFFSET_NED (from here, turned by the
        heading), as ArduCopter's GCS_MAVLINK_Copter::handle_message_set_position_target_local_ned."""
        frame = msg.coordinate_frame
        if frame == LOCAL_NED:
            return self._through_shared(self.gcs._on_set_position_target_local_ned, ls, msg, address, sender)
        if frame not in (LOCAL_OFFSET_NED, BODY_NED, BODY_OFFSET_NED):
            return self.gcs._bad_setpoint(f"Guided: frame {frame} not supported")
        if self.mode() != GUIDED:
            return None
        gcs = self.gcs
        mask = msg.type_mask
        est = gcs.stack.estimator.estimate
        offset = gcs._masked(mask, (1, 2, 4), (msg.x, msg.y, msg.z))
        velocity = gcs._masked(mask, (8, 16, 32), (msg.vx, msg.vy, msg.vz))
        if frame != LOCAL_OFFSET_NED:
            heading = to_euler(est.attitude)[2]
            c, s = math.cos(heading), math.sin(heading)
            turn = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            offset = turn @ offset
            velocity = turn @ velocity
        position = est.position + offset
        yaw = math.nan if mask & 1024 else float(msg.yaw)
        yaw_rate = math.nan if mask & 2048 else float(msg.yaw_rate)
        o = gcs.offboard
        before = o.received_wall
        gcs._accept_setpoint(position, velocity, yaw, yaw_rate)
        self._steer(o.received_wall != before, o.position, o.velocity, o.yaw, o.yaw_rate)
        return None

    def on_set_position_target_global_int(self, ls, msg, address, sender) -> None:
        if msg.coordinate_frame in TERRAIN_FRAMES:
            msg.coordinate_frame = 6  # flat ground: above terrain is above home
        self._through_shared(self.gcs._on_set_position_target_global_int, ls, msg, address, sender)

    # ---- streams ------------------------------------------------------------------------
    def stream_rates(self, kind: str) -> dict[str, float]:
        serial = SERIAL_OF_LINK[kind]
        rates = {"HEARTBEAT": 1.0}
        for group, names in GROUP_MESSAGES.items():
            for name in names:
                rates[name] = float(self.group_rates[(serial, group)])
        for name in OFF_BY_DEFAULT:
            rates[name] = 0.0
        return rates

    def group_rate(self, serial: int, group: str) -> int:
        return self.group_rates[(serial, group)]

    def set_group_rate(self, serial: int, group: str, hz: int, only=None) -> None:
        """SRn_<group> = hz on every link of serial n (or only on link `only`, for REQUEST_DATA_STREAM)."""
        self.group_rates[(serial, group)] = hz
        for ls in self.gcs.links:
            if SERIAL_OF_LINK.get(ls.kind) != serial or (only is not None and ls is not only):
                continue
            for name in GROUP_MESSAGES.get(group, ()):
                stream = ls.streams[name]
                stream.interval_us = round(1e6 / hz) if hz > 0 else 0
                stream.next_us = -1
            ls.next_due_us = -1

    def on_request_data_stream(self, ls, msg, address, sender) -> None:
        """REQUEST_DATA_STREAM (how MAVProxy and DroneKit ask for telemetry): sets SRn_ on this link."""
        stream_id = int(msg.req_stream_id)
        groups = GROUPS if stream_id == 0 else (DATA_STREAMS.get(stream_id),)
        hz = min(int(msg.req_message_rate), int(MAX_STREAM_HZ)) if msg.start_stop else 0
        serial = SERIAL_OF_LINK[ls.kind]
        for group in groups:
            if group is not None and group != "PARAMS":
                self.set_group_rate(serial, group, hz, only=ls)

    # ---- messages -----------------------------------------------------------------------
    def build_heartbeat(self):
        gcs = self.gcs
        cmd = gcs.stack.commander
        mode = self.mode()
        base = (
            apm.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
            | apm.MAV_MODE_FLAG_STABILIZE_ENABLED
            | apm.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED
            | (apm.MAV_MODE_FLAG_GUIDED_ENABLED if mode in GUIDED_FLAG else 0)
            | (apm.MAV_MODE_FLAG_SAFETY_ARMED if cmd.armed else 0)
        )
        if not gcs._sim_alive() or not gcs.stack.estimator.estimate.attitude_valid:
            state = apm.MAV_STATE_BOOT if not gcs._sim_alive() else apm.MAV_STATE_STANDBY
        elif any(f.active for f in cmd.failsafes.values()):
            state = apm.MAV_STATE_CRITICAL
        elif cmd.landed_state == LandedState.ON_GROUND:
            state = apm.MAV_STATE_STANDBY
        else:
            state = apm.MAV_STATE_ACTIVE
        yield gcs._mav().heartbeat_encode(
            apm.MAV_TYPE_QUADROTOR, apm.MAV_AUTOPILOT_ARDUPILOTMEGA, base, mode, state
        )

    def build_sys_status(self):
        """As ArduPilot: the geofence reports healthy when not breached (MAVProxy says "fence breach"
        when that bit goes unhealthy); tethersim has no fence, so it is never breached."""
        for msg in self.gcs._build_sys_status():
            msg.onboard_control_sensors_health |= apm.MAV_SYS_STATUS_GEOFENCE
            yield msg

    def build_autopilot_version(self):
        from autopilot_bridge.mavlink_gcs import VERSION

        ours = (VERSION[0] << 24) | (VERSION[1] << 16) | (VERSION[2] << 8) | 255
        yield self.gcs._mav().autopilot_version_encode(
            CAPABILITIES, FLIGHT_SW_VERSION, ours, 0, 0, [0] * 8, [0] * 8, [0] * 8, 0, 0, 0x7E75_5157
        )

    def build_ekf_status_report(self):
        """The flags DroneKit's is_armable and ekf_ok read (EKF_PRED_POS_HORIZ_ABS, EKF_POS_HORIZ_ABS)."""
        health = self.gcs.stack.estimator.health() if self.gcs._sim_alive() else {}
        flags = 0
        if health.get("attitude"):
            flags |= apm.EKF_ATTITUDE
        if health.get("position"):
            flags |= (
                apm.EKF_VELOCITY_HORIZ
                | apm.EKF_VELOCITY_VERT
                | apm.EKF_POS_HORIZ_REL
                | apm.EKF_POS_HORIZ_ABS
                | apm.EKF_POS_VERT_ABS
                | apm.EKF_PRED_POS_HORIZ_REL
                | apm.EKF_PRED_POS_HORIZ_ABS
            )
        elif health.get("attitude"):
            flags |= apm.EKF_CONST_POS_MODE
        variance = 0.1 if health.get("position") else 1.0
        yield apm.MAVLink_ekf_status_report_message(flags, variance, variance, variance, 0.1, 0.0, 0.0)

    def build_mission_current(self):
        """Item 0 is home: the flight stack's item k is ArduPilot's item k + 1."""
        for msg in self.gcs._build_mission_current():
            if msg.total > 0:
                msg.seq += 1
                msg.total += 1
            yield msg

    # ---- texts --------------------------------------------------------------------------
    def text(self, text: str) -> str:
        """Arming refusals as ArduPilot's AP_Arming words them ("PreArm: ...")."""
        for prefix, theirs in (("Arming denied: ", "PreArm: "), ("Disarming denied: ", "Disarm: ")):
            if text.startswith(prefix):
                rest = text[len(prefix) :]
                return theirs + rest[:1].upper() + rest[1:]
        return text

    # ---- parameters ---------------------------------------------------------------------
    def params(self, table) -> ArduPilotParams:
        if self._params is None or self._params.table is not table:
            self._params = ArduPilotParams(table, self)
        return self._params

    def on_param_set(self, ls, msg, address, sender) -> None:
        """C-cast encoding: the float carries the value for every type (ArduPilot's AP_Param)."""
        gcs = self.gcs
        view = self.params(gcs.stack.params)
        name = msg.param_id if isinstance(msg.param_id, str) else msg.param_id.decode("ascii", "replace")
        name = name.rstrip("\x00")
        index = view.index(name)
        if index < 0:
            gcs.stack.commander.say(WARNING, f"Unknown parameter {name}")
            return
        reason = view.set(name, float(msg.param_value))
        if reason:
            gcs.stack.commander.say(WARNING, f"Param rejected: {reason}")
        gcs.broadcast(gcs._param_value(index))

    # ---- missions: item 0 is home -------------------------------------------------------
    def on_mission_count(self, ls, msg, address, sender) -> None:
        """ArduPilot counts home as item 0: the flight stack is told of the items after it."""
        if msg.mission_type != 0:
            return self.gcs._on_mission_count(ls, msg, address, sender)
        self._upload = {"count": int(msg.count), "home_seen": False}
        if msg.count <= 1:
            self.gcs._replies(ls, self.gcs.stack.mission.on_clear(0), address, sender)
            return None
        ls.link.send(self.gcs._mav().mission_request_int_encode(sender[0], sender[1], 0, 0), address)
        return None

    def _upload_item(self, ls, msg, shared, address, sender) -> None:
        gcs = self.gcs
        upload = getattr(self, "_upload", None)
        if msg.mission_type != 0 or upload is None:
            return shared(ls, msg, address, sender)
        if msg.seq == 0:
            if not upload["home_seen"]:
                upload["home_seen"] = True
                count = gcs.stack.mission.on_count(upload["count"] - 1, 0, gcs.clock())
                gcs._replies(ls, count, address, sender)
            return None
        msg.seq -= 1
        shared(ls, msg, address, sender)
        return None

    def mission_reply(self, reply):
        """Shift the flight stack's item numbers by one (home is item 0) on the way out."""
        if isinstance(reply, SendRequest):
            return SendRequest(reply.seq + 1, reply.mission_type)
        if isinstance(reply, SendCount) and reply.mission_type == 0:
            home = 1 if self.gcs.stack.commander.home.valid else 0
            return SendCount(reply.count + home, reply.mission_type)
        if isinstance(reply, SendItem) and reply.mission_type == 0:
            from dataclasses import replace

            return SendItem(replace(reply.item, seq=reply.item.seq + 1), reply.mission_type)
        return reply

    def on_mission_request_int(self, ls, msg, address, sender) -> None:
        gcs = self.gcs
        if msg.mission_type != 0:
            return gcs._on_mission_request_int(ls, msg, address, sender)
        if msg.seq == 0:
            return self._send_home_item(ls, msg, address, sender)
        msg.seq -= 1
        return gcs._on_mission_request_int(ls, msg, address, sender)

    on_mission_request = on_mission_request_int

    def _send_home_item(self, ls, msg, address, sender) -> None:
        """Item 0: home, absolute altitude (DroneKit reads home_location from it)."""
        home = self.gcs.stack.commander.home
        if not home.valid:
            ls.link.send(self.gcs._mav().mission_ack_encode(sender[0], sender[1], 13, 0), address)
            return
        ls.link.send(
            self.gcs._mav().mission_item_int_encode(
                sender[0], sender[1], 0, 0, apm.MAV_CMD_NAV_WAYPOINT, 0, 1, 0, 0, 0, 0,
                round(home.latitude_deg * 1e7), round(home.longitude_deg * 1e7), float(home.altitude_m), 0,
            ),
            address,
        )

    def mission_seq_out(self, seq: int) -> int:
        return seq + 1

    def on_mission_set_current(self, ls, msg, address, sender) -> None:
        msg.seq = max(int(msg.seq) - 1, 0)
        self.gcs._on_mission_set_current(ls, msg, address, sender)


def _reason(text: str) -> str:
    """The flight stack's refusal without its own prefix ("AUTO_RTL denied: not flying" -> "not flying")."""
    return text.split(": ", 1)[1] if ": " in text else text


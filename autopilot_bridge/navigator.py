"""The navigator: turns the current flight mode into a position-controller setpoint (50 Hz).

Each mode keeps its own small state: the hold point of LOITER and POSCTL, the target of TAKEOFF,
the phase of RTL (climb, return, land), the item and phase of MISSION, the last OFFBOARD setpoint.
Heading is held constant in auto modes (a tethered vehicle gains nothing from turning toward the
next waypoint). What the navigator cannot decide itself (a takeoff is complete, a mission item was
reached, a mission asks for RTL) it reports as events for the commander.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from autopilot_bridge import follow_target, geo
from autopilot_bridge.mission import (
    ACTION_COMMANDS,
    CMD_CONDITION_YAW,
    CMD_DO_CHANGE_SPEED,
    CMD_DO_JUMP,
    CMD_LAND,
    CMD_LOITER_UNLIM,
    CMD_RTL,
    CMD_TAKEOFF,
    GLOBAL_FRAMES,
    MissionItem,
    MissionStore,
)
from autopilot_bridge.params import ParamTable
from autopilot_bridge.rotation import to_euler, wrap_pi
from autopilot_bridge.topics import NavState, Setpoint, VehicleEstimate
from autopilot_bridge.winch_status import WinchMonitor

POSITION_RATE_HZ = 50.0  # the navigator and the position controller run together at this rate


@dataclass
class OffboardSetpoint:
    """The latest SET_POSITION_TARGET_*: NaN in an axis means that axis was not given."""

    position: np.ndarray = field(default_factory=lambda: np.full(3, math.nan))  # m NED
    velocity: np.ndarray = field(default_factory=lambda: np.full(3, math.nan))  # m/s NED
    yaw: float = math.nan  # rad
    yaw_rate: float = math.nan  # rad/s
    received_wall: float = -math.inf  # time.monotonic() of its arrival


@dataclass
class Home:
    """Where the vehicle armed: NED (from the local origin) and its geodetic position."""

    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    latitude_deg: float = math.nan
    longitude_deg: float = math.nan
    altitude_m: float = math.nan
    valid: bool = False


class Navigator:
    def __init__(
        self,
        params: ParamTable,
        mission: MissionStore,
        winch: WinchMonitor | None = None,
        follow: follow_target.FollowTracker | None = None,
    ) -> None:
        self.params = params
        self.mission = mission
        self.winch = winch if winch is not None else WinchMonitor(params)
        self.follow = follow if follow is not None else follow_target.FollowTracker(params)
        self.follow_style = "px4"  # or "ardupilot": FOLL_OFS_* instead of FLW_TGT_* (the face decides)
        self.follow_offset: np.ndarray | None = None  # ArduCopter: offsets taken at entry when all zero
        self.follow_z = 0.0  # NED z of the follow altitude when entered (PX4 keeps it if higher)
        self.follow_lost = False
        # The tether's reach around its anchor, as the commander knows it: (anchor NED, reach m).
        self.reach_ball = lambda: (np.zeros(3), math.inf)
        self.events: list[tuple] = []
        self.hold_target = np.zeros(3)
        self.hold_yaw = 0.0
        self.takeoff_target = np.zeros(3)
        self.land_xy: np.ndarray | None = None
        self.rtl_phase = "climb"
        self.rtl_z = 0.0
        self.mission_phase = "start"
        self.mission_version = -1
        self.mission_target = np.zeros(3)
        self.hold_until = math.inf
        self.speed_override = math.nan  # m/s from DO_CHANGE_SPEED
        self.offboard = OffboardSetpoint()
        self.hold_speed = math.nan  # m/s for a reposition, NaN: cruise
        self.jumps_done: dict[int, int] = {}  # DO_JUMP item -> jumps made in this run of the mission
        self.now_s = 0.0

    # ---- mode entry ---------------------------------------------------------------------
    def enter(self, mode: NavState, est: VehicleEstimate, home: Home) -> None:
        """Initialise the state of `mode` from where the vehicle is now."""
        yaw = to_euler(est.attitude)[2]
        here = est.position.copy()
        self.hold_speed = math.nan
        if mode in (NavState.AUTO_LOITER, NavState.POSCTL):
            self.hold_target, self.hold_yaw = here, yaw
        elif mode == NavState.AUTO_LAND:
            self.land_xy, self.hold_yaw = here[:2].copy(), yaw
        elif mode == NavState.AUTO_RTL:
            alt_now = home.position[2] - here[2]
            alt = max(alt_now, min(self.params["RTL_RETURN_ALT"], self.max_altitude()))
            self.rtl_z = home.position[2] - alt
            self.rtl_phase = "climb"
            self.hold_yaw = yaw
            self.land_xy = home.position[:2].copy()
        elif mode == NavState.AUTO_MISSION:
            self.mission_phase = "start"
            self.jumps_done = {}
            self.mission_version = self.mission.version
            self.hold_yaw = yaw
            self.hold_target = here
        elif mode == NavState.AUTO_TAKEOFF:
            self.hold_yaw = yaw
        elif mode == NavState.AUTO_FOLLOW_TARGET:
            self.hold_target, self.hold_yaw = here, yaw
            self.follow_z = here[2]
            self.follow_lost = False
            self.follow_offset = None
            p = self.params
            zero = all(p[n] == 0.0 for n in ("FOLL_OFS_X", "FOLL_OFS_Y", "FOLL_OFS_Z"))
            if self.follow_style == "ardupilot" and zero and self.follow.heard:
                # AP_Follow::init_offsets_if_required: no offsets set, keep where the vehicle is now
                self.follow_offset = here - self.follow.position_at(self.now_s)

    def set_takeoff(self, target_ned: np.ndarray) -> None:
        self.takeoff_target = np.array(target_ned, dtype=float)

    def set_hold(self, target_ned: np.ndarray, yaw: float | None, speed: float) -> None:
        """A reposition: hold at a new point, flown to at `speed` (NaN: cruise)."""
        self.hold_target = np.array(target_ned, dtype=float)
        if yaw is not None:
            self.hold_yaw = yaw
        self.hold_speed = speed

    def max_altitude(self) -> float:
        return self.reach_ball()[1]

    def vertical_limit(self, speed: float) -> float:
        """A climb or descent speed, no faster than the winch can pay out or reel in."""
        return min(speed, self.winch.speed_limit())

    # ---- per-step -----------------------------------------------------------------------
    def update(
        self, mode: NavState, est: VehicleEstimate, home: Home, now_s: float, landed: bool
    ) -> Setpoint:
        p = self.params
        self.now_s = now_s
        cruise = self.speed_override if math.isfinite(self.speed_override) else p["MPC_XY_CRUISE"]
        sp = Setpoint(
            yaw=self.hold_yaw,
            max_horizontal_speed=min(cruise, p["MPC_XY_VEL_MAX"]),
            max_up_speed=self.vertical_limit(p["MPC_Z_VEL_MAX_UP"]),
            max_down_speed=self.vertical_limit(p["MPC_Z_VEL_MAX_DN"]),
        )
        if mode in (NavState.AUTO_LOITER, NavState.POSCTL):
            sp.idle = landed
            sp.position = self.hold_target.copy()
            if math.isfinite(self.hold_speed):
                sp.max_horizontal_speed = min(self.hold_speed, p["MPC_XY_VEL_MAX"])
        elif mode == NavState.AUTO_TAKEOFF:
            self._takeoff(sp, est)
        elif mode == NavState.AUTO_LAND:
            self._land(sp, est, landed)
        elif mode == NavState.AUTO_RTL:
            self._rtl(sp, est, landed)
        elif mode == NavState.AUTO_MISSION:
            self._mission(sp, est, home, now_s, landed)
        elif mode == NavState.OFFBOARD:
            self._offboard(sp, est, home, landed)
        elif mode == NavState.AUTO_FOLLOW_TARGET:
            self._follow(sp, est, home, now_s, landed)
        return sp

    def _takeoff(self, sp: Setpoint, est: VehicleEstimate) -> None:
        sp.position = self.takeoff_target.copy()
        sp.max_up_speed = self.vertical_limit(self.params["MPC_TKO_SPEED"])
        if abs(est.position[2] - self.takeoff_target[2]) < self.params["NAV_MC_ALT_RAD"]:
            self.events.append(("takeoff_done",))

    def _land(self, sp: Setpoint, est: VehicleEstimate, landed: bool) -> None:
        """Descend at MPC_LAND_SPEED over the landing point; without a position estimate, level."""
        sp.idle = landed
        sp.position = np.array([math.nan, math.nan, math.nan])
        if self.land_xy is not None and est.position_valid:
            sp.position[:2] = self.land_xy
        speed = self.vertical_limit(self.params["MPC_LAND_SPEED"])
        sp.velocity = np.array([0.0, 0.0, speed])
        sp.max_down_speed = speed
        sp.level = not est.position_valid  # PX4's "descend": no horizontal control on a drifting estimate

    def _rtl(self, sp: Setpoint, est: VehicleEstimate, landed: bool) -> None:
        p = self.params
        if self.rtl_phase == "climb":
            sp.position = np.array([est.position[0], est.position[1], self.rtl_z])
            if est.position[2] - self.rtl_z < p["NAV_MC_ALT_RAD"]:
                self.rtl_phase = "return"
                self.hold_target = est.position.copy()
        if self.rtl_phase == "return":
            assert self.land_xy is not None
            sp.position = np.array([self.land_xy[0], self.land_xy[1], self.rtl_z])
            if math.dist(est.position[:2], self.land_xy) < p["NAV_ACC_RAD"]:
                self.rtl_phase = "land"
        if self.rtl_phase == "land":
            self._land(sp, est, landed)

    def item_target(self, item: MissionItem, est: VehicleEstimate, home: Home) -> np.ndarray:
        """NED target of a mission item; items without a place keep the current horizontal position."""
        target = est.position.copy()
        if item.command == CMD_LAND:
            target[2] = math.nan
        elif math.isfinite(item.z):
            alt_amsl = item.z if item.frame in GLOBAL_FRAMES else home.altitude_m + item.z
            target[2] = est.origin_alt_m - alt_amsl
        if item.has_position:
            n, e, _ = geo.to_local(
                item.latitude_deg, item.longitude_deg, 0.0, est.origin_lat_deg, est.origin_lon_deg, 0.0
            )
            target[0], target[1] = n, e
        return target

    def _action(self, item: MissionItem) -> None:
        """An item done at once: speed, heading, or a jump (p1 the item, p2 how many times; -1 for ever)."""
        self.events.append(("reached", item.seq))
        if item.command == CMD_DO_CHANGE_SPEED and item.param2 > 0.0:
            self.speed_override = item.param2
        elif item.command == CMD_CONDITION_YAW:
            # p1 heading (deg), p3 direction (-1 counter-clockwise, 1 clockwise), p4 1: relative.
            angle = math.radians(item.param1)
            if item.param4 == 1.0:
                angle = self.hold_yaw + (-angle if item.param3 == -1.0 else angle)
            self.hold_yaw = wrap_pi(angle)
        elif item.command == CMD_DO_JUMP:
            done = self.jumps_done.get(item.seq, 0)
            if item.param2 < 0 or done < item.param2:
                self.jumps_done[item.seq] = done + 1
                self._go_to(int(item.param1))
                return
        self._advance()

    def _go_to(self, seq: int) -> None:
        store = self.mission
        store.current = seq
        store.version += 1
        self.mission_version = store.version
        self.events.append(("current", store.current))
        self.mission_phase = "goto"

    def _advance(self) -> None:
        if self.mission.current + 1 < len(self.mission.items):
            self._go_to(self.mission.current + 1)
        else:
            self.mission_phase = "done"
            self.events.append(("mission_done",))

    def _mission(self, sp: Setpoint, est: VehicleEstimate, home: Home, now_s: float, landed: bool) -> None:
        p = self.params
        store = self.mission
        if self.mission_version != store.version:  # uploaded or current changed while flying
            self.mission_version = store.version
            self.mission_phase = "goto"
        if not store.items:
            sp.idle = landed
            sp.position = self.hold_target.copy()
            return
        if self.mission_phase == "start":
            self.mission_phase = "goto"
            self.events.append(("current", store.current))
            first = store.items[store.current]
            if landed and first.command != CMD_TAKEOFF:
                alt = p["MIS_TAKEOFF_ALT"]
                if first.command not in (CMD_LAND, CMD_RTL, *ACTION_COMMANDS) and math.isfinite(first.z):
                    alt = first.z if first.frame not in GLOBAL_FRAMES else first.z - home.altitude_m
                self.mission_target = np.array(
                    [est.position[0], est.position[1], home.position[2] - min(alt, self.max_altitude())]
                )
                self.mission_phase = "takeoff"
        if self.mission_phase == "takeoff":
            sp.position = self.mission_target.copy()
            sp.max_up_speed = self.vertical_limit(p["MPC_TKO_SPEED"])
            if abs(est.position[2] - self.mission_target[2]) < p["NAV_MC_ALT_RAD"]:
                self.mission_phase = "goto"
                self.events.append(("climb_done",))
            return
        if self.mission_phase == "done":
            sp.idle = landed
            sp.position = self.hold_target.copy()
            return
        item = store.items[store.current]
        if item.command in ACTION_COMMANDS:
            self._action(item)
            sp.position = self.hold_target.copy()
            return
        if item.command == CMD_RTL:
            self.events.append(("reached", item.seq))
            self.events.append(("mode", NavState.AUTO_RTL))
            sp.position = self.hold_target.copy()
            return
        if self.mission_phase == "goto":
            self.mission_target = self.item_target(item, est, home)
            self.mission_phase = "fly"
            if item.command != CMD_LAND and math.isfinite(item.param4):  # p4: heading (deg) at the item
                self.hold_yaw = wrap_pi(math.radians(item.param4))
        target = self.mission_target
        if item.command == CMD_LAND:
            if self.mission_phase == "fly":
                sp.position = np.array([target[0], target[1], self.hold_target[2]])
                if math.dist(est.position[:2], target[:2]) < p["NAV_ACC_RAD"]:
                    self.mission_phase = "descend"
                    self.land_xy = target[:2].copy()
                    self.events.append(("reached", item.seq))
                return
            self._land(sp, est, landed)
            return
        sp.position = target.copy()
        if item.command == CMD_TAKEOFF:
            sp.max_up_speed = self.vertical_limit(p["MPC_TKO_SPEED"])
        if self.mission_phase == "fly":
            radius = item.param2 if item.param2 > 0.0 and item.command != CMD_TAKEOFF else p["NAV_ACC_RAD"]
            reached_xy = math.dist(est.position[:2], target[:2]) < radius
            reached_z = abs(est.position[2] - target[2]) < p["NAV_MC_ALT_RAD"]
            if reached_xy and reached_z:
                self.events.append(("reached", item.seq))
                self.hold_target = target.copy()
                if item.command == CMD_LOITER_UNLIM:
                    self.mission_phase = "loiter"
                    return
                hold = 0.0 if item.command == CMD_TAKEOFF else item.param1  # p1: hold or loiter time
                self.hold_until = now_s + (hold if math.isfinite(hold) and hold > 0.0 else 0.0)
                self.mission_phase = "hold"
        if self.mission_phase == "hold" and now_s >= self.hold_until:
            self._advance()

    def _offboard(self, sp: Setpoint, est: VehicleEstimate, home: Home, landed: bool) -> None:
        o = self.offboard
        sp.max_horizontal_speed = self.params["MPC_XY_VEL_MAX"]
        pos = o.position.copy()
        vel = np.where(np.isnan(o.velocity), 0.0, o.velocity)
        # An axis with neither position nor velocity holds where the vehicle is.
        for axis in range(3):
            if math.isnan(pos[axis]) and math.isnan(o.velocity[axis]):
                pos[axis] = self.hold_target[axis]
        sp.position, sp.velocity = pos, vel
        if math.isfinite(o.yaw):
            self.hold_yaw = o.yaw
        elif math.isfinite(o.yaw_rate):  # turn the heading target at the commanded rate
            self.hold_yaw = wrap_pi(self.hold_yaw + o.yaw_rate / POSITION_RATE_HZ)
        sp.yaw = self.hold_yaw
        wants_climb = (
            math.isfinite(pos[2]) and home.position[2] - pos[2] > self.params["LNDMC_ALT_GND"]
        ) or (math.isfinite(o.velocity[2]) and o.velocity[2] < -0.1)
        sp.idle = landed and not wants_climb

    def _follow(self, sp: Setpoint, est: VehicleEstimate, home: Home, now_s: float, landed: bool) -> None:
        """Hold a place relative to the target, inside the tether's reach; hold still while it is lost."""
        p = self.params
        sp.idle = landed
        sp.max_horizontal_speed = p["MPC_XY_VEL_MAX"]
        tracker = self.follow
        if not tracker.fresh(now_s):
            if not self.follow_lost:
                self.follow_lost = True
                self.hold_target = est.position.copy()
                self.events.append(("follow_lost",))
            sp.position = self.hold_target.copy()
            return
        if self.follow_lost:
            self.follow_lost = False
            self.events.append(("follow_regained",))
        target = tracker.position_at(now_s)
        velocity = tracker.target.velocity.copy()
        course = tracker.target.course
        if self.follow_style == "ardupilot":
            offset = (
                self.follow_offset if self.follow_offset is not None
                else follow_target.ardupilot_offset(p, course)
            )
            point = target + offset  # the target's altitude is tracked (FOLL_OFS_Z: down from it)
        else:
            point = target + follow_target.px4_offset(p, course)
            if p.get_int("FLW_TGT_ALT_M") == 2:
                point[2] = target[2] - p["FLW_TGT_HT"]
            else:  # 2D: at least FLW_TGT_HT above home; the altitude it was entered at if higher
                point[2] = min(self.follow_z, home.position[2] - p["FLW_TGT_HT"])
                velocity[2] = 0.0
        anchor, reach = self.reach_ball()
        sp.position = follow_target.clamp_to_sphere(point, anchor, reach)
        sp.velocity = velocity if np.array_equal(sp.position, point) else np.zeros(3)
        self.hold_target = sp.position.copy()

    def note_offboard_entry(self, est: VehicleEstimate) -> None:
        """Axes the offboard stream leaves unset hold the position where offboard began."""
        self.hold_target = est.position.copy()

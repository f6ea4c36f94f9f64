"""The commander: arming, flight modes, landed detection and failsafes, as explicit state machines.

Every request from a ground station comes here as a method call that returns a CommandResult
(MAV_RESULT plus a reason); a refused request changes nothing. The periodic `update` runs the
landed-state machine, auto-disarm, and the four failsafes (GCS link, offboard stream, estimator,
tether over-tension), each of which fires once per occurrence, says so in a STATUSTEXT and
switches to its configured mode. Timers about the vehicle run on simulator time; timers about a
peer on the network (GCS heartbeats, offboard setpoints) run on the wall clock, which is the
clock that peer lives by.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from autopilot_bridge import geo
from autopilot_bridge.navigator import Home, Navigator
from autopilot_bridge.params import (
    ACTION_HOLD,
    ACTION_LAND,
    ACTION_NONE,
    ACTION_RTL,
    ANCHOR_ON_TARGET,
    OBL_HOLD,
    OBL_LAND,
    OBL_POSCTL,
    OBL_RTL,
    ParamTable,
)
from autopilot_bridge.topics import LandedState, NavState, TetherEstimate, VehicleEstimate

# MAV_RESULT
ACCEPTED, TEMPORARILY_REJECTED, DENIED, UNSUPPORTED, FAILED = 0, 1, 2, 3, 4
# MAV_SEVERITY
CRITICAL, WARNING, NOTICE, INFO = 2, 4, 5, 6
OFFBOARD_STREAM_MAX_AGE = 0.5  # s: the newest setpoint must be this fresh (a stream above 2 Hz)


@dataclass(frozen=True)
class CommandResult:
    result: int
    reason: str = ""

    @property
    def accepted(self) -> bool:
        return self.result == ACCEPTED


OK = CommandResult(ACCEPTED)


@dataclass
class LinkStatus:
    """Ages (wall-clock seconds) of what the GCS side last heard, filled in by the MAVLink module."""

    gcs_seen: bool = False
    gcs_heartbeat_age: float = math.inf
    offboard_age: float = math.inf


@dataclass
class Failsafe:
    """One monitored condition: fires after `delay` s of being true, clears when it goes away."""

    name: str
    condition_since: float = math.nan
    active: bool = False

    def evaluate(self, condition: bool, now: float, delay: float) -> str | None:
        """'trigger' on the step it fires, 'clear' on the step it recovers, else None."""
        if not condition:
            self.condition_since = math.nan
            if self.active:
                self.active = False
                return "clear"
            return None
        if math.isnan(self.condition_since):
            self.condition_since = now
        if not self.active and now - self.condition_since >= delay:
            self.active = True
            return "trigger"
        return None


class Commander:
    def __init__(self, params: ParamTable, navigator: Navigator) -> None:
        self.params = params
        self.navigator = navigator
        self.armed = False
        self.mode = NavState.AUTO_LOITER
        self.landed_state = LandedState.ON_GROUND
        self.home = Home()
        self.texts: list[tuple[int, str]] = []
        self.flew_since_arming = False
        self.ground_idle_since = math.nan
        self.landed_candidate_since = math.nan
        self.failsafes = {name: Failsafe(name) for name in ("datalink", "offboard", "estimator", "tether")}
        self.last_estimate: VehicleEstimate | None = None
        self.last_health: dict[str, bool] = {}
        self.idle_requested = True  # the navigator's last setpoint asked for idle (on the ground)
        self.now = 0.0
        self.events_out: list[tuple] = []  # navigator events for the MAVLink side (mission reached ...)
        self.first_home: np.ndarray | None = None  # NED: the default tether anchor; never moves
        self.prearm_prefix = "Preflight Fail"  # PX4's wording of a refused arming, shown by QGC
        self.winch = navigator.winch
        self.follow = navigator.follow
        navigator.reach_ball = lambda: (self.anchor(), self.reach())
        self._landed_before = LandedState.ON_GROUND

    def say(self, severity: int, text: str) -> None:
        self.texts.append((severity, text[:200]))  # sent in 50-character STATUSTEXT chunks

    def deny(self, reason: str, result: int = DENIED) -> CommandResult:
        self.say(WARNING, reason)
        return CommandResult(result, reason)

    @property
    def flying(self) -> bool:
        return self.armed and self.landed_state != LandedState.ON_GROUND

    # ---- mode changes -------------------------------------------------------------------
    def _switch(self, mode: NavState) -> None:
        if self.last_estimate is not None:
            self.navigator.enter(mode, self.last_estimate, self.home)
            if mode == NavState.OFFBOARD:
                self.navigator.note_offboard_entry(self.last_estimate)
            if mode == NavState.AUTO_RTL:
                self._cap_return_altitude(self.last_estimate)
        self.mode = mode

    def _cap_return_altitude(self, est: VehicleEstimate) -> None:
        """The return leg flies level from here to home: keep both ends inside the tether's reach."""
        nav = self.navigator
        here, home = est.position[:2], self.home.position[:2]
        ceiling = min(self.ceiling_above_home(here), self.ceiling_above_home(home))
        if math.isfinite(ceiling) and self.home.position[2] - nav.rtl_z > ceiling:
            nav.rtl_z = self.home.position[2] - max(ceiling, self.params["LNDMC_ALT_GND"])

    def set_mode(self, mode: NavState | None, link: LinkStatus) -> CommandResult:
        """A mode requested by DO_SET_MODE or SET_MODE."""
        if mode is None:
            return self.deny("Mode not available on this vehicle")
        if mode == self.mode and mode != NavState.AUTO_TAKEOFF:
            return OK
        # The requirements are PX4's (commander/ModeUtil/mode_requirements.cpp): RTL needs a home,
        # the hold modes a position, OFFBOARD a setpoint stream, MISSION a mission. LAND and RTL on
        # the ground are allowed there too; only arming in them is not (see preflight_failure).
        if mode == NavState.AUTO_RTL and not self.home.valid:
            return self.deny("RTL denied: no home position", TEMPORARILY_REJECTED)
        if mode == NavState.AUTO_RTL and self.ceiling_above_home(self.home.position[:2]) < 0.0:
            distance = float(np.linalg.norm(self.home.position - self.anchor()))
            return self.deny(f"RTL denied: home {distance:.1f} m from anchor", TEMPORARILY_REJECTED)
        if mode == NavState.OFFBOARD and link.offboard_age > OFFBOARD_STREAM_MAX_AGE:
            return self.deny("Offboard denied: no setpoint stream", TEMPORARILY_REJECTED)
        if mode == NavState.AUTO_MISSION and not self.navigator.mission.items:
            return self.deny("Mission denied: no mission", TEMPORARILY_REJECTED)
        if mode == NavState.AUTO_FOLLOW_TARGET:
            if not self._position_ok():
                return self.deny("Follow denied: no position estimate", TEMPORARILY_REJECTED)
            if not self.follow.fresh(self.now):
                return self.deny("Follow denied: no target", TEMPORARILY_REJECTED)
        if mode == NavState.AUTO_TAKEOFF:
            return self.takeoff(math.nan)
        if mode in (NavState.POSCTL, NavState.AUTO_LOITER) and not self._position_ok():
            return self.deny("Hold denied: no position estimate", TEMPORARILY_REJECTED)
        self._switch(mode)
        return OK

    def _position_ok(self) -> bool:
        return self.last_estimate is not None and self.last_estimate.position_valid

    # ---- arming -------------------------------------------------------------------------
    def preflight_failure(self) -> str | None:
        """Why arming would be refused now, or None: the prearm check of SYS_STATUS."""
        h = self.last_health
        if not h.get("attitude"):
            return "attitude estimate not converged"
        if not h.get("gps"):
            return "no GPS fix"
        if not h.get("position"):
            return "position estimate not converged"
        if self.landed_state != LandedState.ON_GROUND:
            return "vehicle not landed"
        if self.mode in (NavState.AUTO_LAND, NavState.AUTO_RTL):
            return f"cannot arm in {self.mode.name}"
        return None

    def arm(self, force: bool = False) -> CommandResult:
        if self.armed:
            return OK
        reason = self.preflight_failure()
        if reason and not force:
            return self.deny(f"{self.prearm_prefix}: {reason}")
        if self.last_estimate is None:
            return self.deny("Arming denied: no sensor data", TEMPORARILY_REJECTED)
        self.armed = True
        self.flew_since_arming = False
        self.ground_idle_since = math.nan
        self._set_home(self.last_estimate)
        self._switch(self.mode)
        self.say(INFO, "Armed" + (" (forced)" if force and reason else ""))
        return OK

    def disarm(self, force: bool = False, reason: str = "") -> CommandResult:
        if not self.armed:
            return OK
        if self.landed_state != LandedState.ON_GROUND and not force:
            return self.deny("Disarming denied: not landed")
        self.armed = False
        self.ground_idle_since = math.nan
        self.say(INFO, "Disarmed" + (f": {reason}" if reason else ""))
        if self.mode in (NavState.AUTO_LAND, NavState.AUTO_RTL, NavState.AUTO_TAKEOFF):
            self._switch(NavState.AUTO_LOITER)
        return OK

    def _set_home(self, est: VehicleEstimate) -> None:
        if not est.origin_valid:
            return
        h = self.home
        h.position = est.position.copy()
        h.latitude_deg, h.longitude_deg, h.altitude_m = geo.to_geodetic(
            est.position[0],
            est.position[1],
            est.position[2],
            est.origin_lat_deg,
            est.origin_lon_deg,
            est.origin_alt_m,
        )
        h.valid = True
        if self.first_home is None:
            self.first_home = h.position.copy()

    # ---- navigation commands ------------------------------------------------------------
    def anchor(self) -> np.ndarray:
        """NED position of the tether anchor: the first home of the boot moved by TET_ANCHOR_N/E/ALT.

        Re-arming elsewhere moves home, never the anchor. With TET_ANCHOR_MODE 1 the anchor rides the
        follow target (a truck, a ship): the target's position moved by TET_ANCHOR_N/E/ALT, once one
        has been heard."""
        p = self.params
        offset = np.array([p["TET_ANCHOR_N"], p["TET_ANCHOR_E"], -p["TET_ANCHOR_ALT"]])
        if p.get_int("TET_ANCHOR_MODE") == ANCHOR_ON_TARGET and self.follow.heard:
            return self.follow.position_at(self.now) + offset
        origin = self.first_home if self.first_home is not None else self.home.position
        return origin + offset

    def reach(self) -> float:
        """How far from the anchor the vehicle may go: the cable out while the winch's brake holds, the
        drum's (TET_LENGTH) otherwise, less TET_REACH_MARGIN."""
        return self.params.tether_reach(self.winch.available_length(self.now))

    def reach_problem(self, target: np.ndarray) -> str | None:
        """None if a NED target is above the ground at home and inside the tether's reach from the
        anchor, else the reason."""
        if not np.all(np.isfinite(target)):
            return "target is not a number"
        altitude = self.home.position[2] - target[2]
        reach = self.reach()
        if altitude < self.params["LNDMC_ALT_GND"]:
            return f"altitude {altitude:.1f} m too low"
        distance = float(np.linalg.norm(target - self.anchor()))
        if distance > reach:
            return f"{distance:.1f} m from the tether anchor, reach {reach:.1f} m"
        return None

    def ceiling_above_home(self, north_east: np.ndarray) -> float:
        """The highest altitude above home at a horizontal position still inside the tether's reach."""
        anchor = self.anchor()
        horizontal = float(np.hypot(*(np.asarray(north_east, dtype=float) - anchor[:2])))
        reach = self.reach()
        if horizontal >= reach:
            return -math.inf
        return (self.home.position[2] - anchor[2]) + math.sqrt(reach**2 - horizontal**2)

    def takeoff(self, altitude_amsl: float) -> CommandResult:
        """MAV_CMD_NAV_TAKEOFF: p7 AMSL altitude, NaN for MIS_TAKEOFF_ALT above home.

        As PX4's navigator (takeoff.cpp, Takeoff::set_takeoff_position): an altitude below home +
        MIS_TAKEOFF_ALT takes off to that minimum with "Using minimum takeoff altitude"; in the air,
        a target below the vehicle keeps its altitude ("Already higher than takeoff altitude")."""
        est = self.last_estimate
        if est is None or not est.position_valid:
            return self.deny("Takeoff denied: no position estimate", TEMPORARILY_REJECTED)
        if not self.armed:
            self._set_home(est)  # the point it will take off from
        home = self.home
        minimum = self.params["MIS_TAKEOFF_ALT"]
        if math.isnan(altitude_amsl):
            relative = minimum
            self.say(INFO, f"Using minimum takeoff altitude: {minimum:.2f} m")
        elif math.isfinite(altitude_amsl):
            relative = altitude_amsl - home.altitude_m
            if relative < minimum - 0.1:
                self.say(CRITICAL, f"Using minimum takeoff altitude: {minimum:.2f} m")
            relative = max(relative, minimum)
        else:
            return self.deny("Takeoff denied: altitude is not a number")
        if self.flying and home.position[2] - est.position[2] > relative:
            relative = home.position[2] - est.position[2]
            self.say(CRITICAL, "Already higher than takeoff altitude")
        target = np.array([est.position[0], est.position[1], home.position[2] - relative])
        reason = self.reach_problem(target)
        if reason:
            return self.deny(f"Takeoff denied: {reason}")
        self.navigator.set_takeoff(target)
        self._switch(NavState.AUTO_TAKEOFF)
        self.say(INFO, f"Takeoff to {relative:.1f} m")
        return OK

    def land(self) -> CommandResult:
        return self.set_mode(NavState.AUTO_LAND, LinkStatus())

    def return_to_launch(self) -> CommandResult:
        return self.set_mode(NavState.AUTO_RTL, LinkStatus())

    def reposition(
        self,
        latitude_deg: float,
        longitude_deg: float,
        altitude: float,
        relative_alt: bool,
        yaw_rad: float,
        speed: float,
    ) -> CommandResult:
        """DO_REPOSITION: fly to a point and hold there (LOITER). NaN lat/lon/alt keep the current one."""
        est = self.last_estimate
        if not self.flying or est is None:
            return self.deny("Reposition denied: not flying")
        if not est.position_valid or not self.home.valid:
            return self.deny("Reposition denied: no position estimate")
        # Every position field NaN (QGC's Pause, or a heading change with only the yaw): hold here,
        # as PX4's navigator does (navigator_main.cpp, DO_REPOSITION: "All three set to NaN").
        target = est.position.copy()
        lat_given, lon_given = not math.isnan(latitude_deg), not math.isnan(longitude_deg)
        if lat_given != lon_given or (lat_given and not geo.valid_coordinates(latitude_deg, longitude_deg)):
            return self.deny("Reposition denied: invalid coordinates")
        if lat_given:
            n, e, _ = geo.to_local(
                latitude_deg, longitude_deg, 0.0, est.origin_lat_deg, est.origin_lon_deg, 0.0
            )
            target[0], target[1] = n, e
        if math.isfinite(altitude):
            amsl = self.home.altitude_m + altitude if relative_alt else altitude
            target[2] = est.origin_alt_m - amsl
        elif not math.isnan(altitude):
            return self.deny("Reposition denied: invalid altitude")
        hold_here = math.isnan(latitude_deg) and math.isnan(longitude_deg) and math.isnan(altitude)
        reason = None if hold_here else self.reach_problem(target)
        if reason:
            return self.deny(f"Reposition denied: {reason}")
        if not (math.isnan(speed) or speed <= 0.0 or speed <= self.params["MPC_XY_VEL_MAX"]):
            return self.deny("Reposition denied: speed above MPC_XY_VEL_MAX")
        self._switch(NavState.AUTO_LOITER)
        self.navigator.set_hold(
            target,
            yaw_rad if math.isfinite(yaw_rad) else None,
            speed if math.isfinite(speed) and speed > 0.0 else math.nan,
        )
        return OK

    def change_speed(self, speed_type: int, speed: float) -> CommandResult:
        """DO_CHANGE_SPEED: ground speed for auto modes (types 0 and 1); -1 no change, -2 default."""
        if speed_type not in (0, 1):
            return self.deny("Change speed denied: only horizontal speed can be set")
        if speed == -1.0:
            return OK
        if speed == -2.0:
            self.navigator.speed_override = math.nan
            return OK
        if not (math.isfinite(speed) and 0.0 < speed <= self.params["MPC_XY_VEL_MAX"]):
            return self.deny("Change speed denied: speed out of range")
        self.navigator.speed_override = speed
        return OK

    def start_mission(self, first: int, link: LinkStatus) -> CommandResult:
        store = self.navigator.mission
        if not store.items:
            return self.deny("Mission denied: no mission")
        if first >= 0 and not store.set_current(first):
            return self.deny("Mission denied: no such item")
        if self.mode == NavState.AUTO_MISSION:
            self._switch(NavState.AUTO_MISSION)
            return OK
        return self.set_mode(NavState.AUTO_MISSION, link)

    # ---- periodic -----------------------------------------------------------------------
    def update(
        self,
        now: float,
        dt: float,
        est: VehicleEstimate,
        health: dict[str, bool],
        tether: TetherEstimate,
        link: LinkStatus,
        thrust_fraction_of_hover: float,
        idle_requested: bool,
    ) -> None:
        """Landed state, home, auto-disarm, navigator events and failsafes. Called at the position rate."""
        self.now = now
        self.last_estimate = est
        self.last_health = health
        self.idle_requested = idle_requested
        if not self.home.valid and est.position_valid and not self.armed:
            self._set_home(est)
        self._update_landed(dt, est, thrust_fraction_of_hover)
        self._drive_winch(est)
        self._handle_navigator_events()
        self._auto_disarm(now)
        self._failsafes(now, est, health, tether, link)

    def _update_landed(self, dt: float, est: VehicleEstimate, thrust_fraction: float) -> None:
        p = self.params
        height = self.home.position[2] - est.position[2] if self.home.valid else 0.0
        speed_xy = math.hypot(est.velocity[0], est.velocity[1])
        still = abs(est.velocity[2]) < p["LNDMC_Z_VEL_MAX"] and speed_xy < p["LNDMC_XY_VEL_MAX"]
        near_ground = height < p["LNDMC_ALT_GND"]
        state = self.landed_state
        if not self.armed:
            ground = still and (near_ground or not self.home.valid)
            if ground:
                if math.isnan(self.landed_candidate_since):
                    self.landed_candidate_since = self.now
                if self.now - self.landed_candidate_since >= p["LNDMC_TRIG_TIME"]:
                    self.landed_state = LandedState.ON_GROUND
            else:
                self.landed_candidate_since = math.nan
                if not still:
                    self.landed_state = LandedState.IN_AIR
            return
        if state == LandedState.ON_GROUND:
            self.landed_candidate_since = math.nan
            if not self.idle_requested:
                self.landed_state = LandedState.TAKEOFF
            return
        if state == LandedState.TAKEOFF:
            if self.idle_requested:
                self.landed_state = LandedState.ON_GROUND
            elif height > p["LNDMC_ALT_GND"]:
                self.landed_state = LandedState.IN_AIR
                self.flew_since_arming = True
            return
        descending = self._descent_commanded()
        self.landed_state = LandedState.LANDING if descending else LandedState.IN_AIR
        if still and near_ground and (descending or thrust_fraction < 0.3):
            if math.isnan(self.landed_candidate_since):
                self.landed_candidate_since = self.now
            if self.now - self.landed_candidate_since >= p["LNDMC_TRIG_TIME"]:
                self.landed_state = LandedState.ON_GROUND
                self.landed_candidate_since = math.nan
                self.say(INFO, "Landing detected")
        else:
            self.landed_candidate_since = math.nan

    def _drive_winch(self, est: VehicleEstimate) -> None:
        """Tell the winch monitor where the flight is: leaving the ground, descending to land, landed."""
        before, self._landed_before = self._landed_before, self.landed_state
        if self.armed and before == LandedState.ON_GROUND and self.landed_state == LandedState.TAKEOFF:
            self.winch.on_takeoff(self.now)
        elif before != LandedState.ON_GROUND and self.landed_state == LandedState.ON_GROUND:
            self.winch.on_touchdown()
        elif self.flying and self._descent_commanded():
            # a vertical descent frees cable at its speed times the sine of the tether's elevation
            chord = est.position - self.anchor()
            length = float(np.linalg.norm(chord))
            sine = max(-chord[2], 0.0) / length if length > 0.0 else 0.0
            speed = self.navigator.vertical_limit(self.params["MPC_LAND_SPEED"])
            self.winch.on_descent(self.now, speed * sine)

    def _descent_commanded(self) -> bool:
        nav = self.navigator
        return (
            self.mode == NavState.AUTO_LAND
            or (self.mode == NavState.AUTO_RTL and nav.rtl_phase == "land")
            or (self.mode == NavState.AUTO_MISSION and nav.mission_phase == "descend")
        )

    def _auto_disarm(self, now: float) -> None:
        if not (self.armed and self.landed_state == LandedState.ON_GROUND and self.idle_requested):
            self.ground_idle_since = math.nan
            return
        if math.isnan(self.ground_idle_since):
            self.ground_idle_since = now
        if self.flew_since_arming:
            delay = self.params["COM_DISARM_LAND"]
            if delay > 0.0 and now - self.ground_idle_since >= delay:
                self.disarm(reason="landed")
        else:
            delay = self.params["COM_DISARM_PRFLT"]
            if delay > 0.0 and now - self.ground_idle_since >= delay:
                self.disarm(reason="no takeoff")

    def _handle_navigator_events(self) -> None:
        nav = self.navigator
        events, nav.events = nav.events, []
        for event in events:
            if event[0] == "takeoff_done" and self.mode == NavState.AUTO_TAKEOFF:
                self._switch(NavState.AUTO_LOITER)
                self.navigator.hold_target = self.navigator.takeoff_target.copy()
                self.say(INFO, "Takeoff complete")
                self.winch.on_climb_done()
            elif event[0] == "climb_done":
                self.winch.on_climb_done()
            elif event[0] == "follow_lost":
                self.say(WARNING, "Follow target lost, holding position")
            elif event[0] == "follow_regained":
                self.say(INFO, "Follow target regained")
            elif event[0] == "mode":
                self._switch(event[1])
            elif event[0] == "mission_done":
                self.say(INFO, "Mission finished")
            self.events_out.append(event)

    def _failsafe_action(self, action: int, what: str) -> None:
        """Carry out a NAV_DLL_ACT-style action (hold, RTL, land) for failsafe `what`."""
        if action == ACTION_NONE or not self.flying:
            self.say(WARNING, f"Failsafe: {what}, no action")
            return
        mode = {
            ACTION_HOLD: NavState.AUTO_LOITER,
            ACTION_RTL: NavState.AUTO_RTL,
            ACTION_LAND: NavState.AUTO_LAND,
        }[action]
        mode = self._realisable(mode)
        self.say(CRITICAL, f"Failsafe: {what}, {mode.name}")
        self._switch(mode)

    def _realisable(self, mode: NavState) -> NavState:
        """A failsafe's mode as far as the estimate allows: without a position there is nothing to hold
        or return to, so only LAND (a level descent) is left; RTL without a home lands too."""
        if mode in (NavState.AUTO_LOITER, NavState.POSCTL, NavState.AUTO_RTL) and not self._position_ok():
            return NavState.AUTO_LAND
        if mode == NavState.AUTO_RTL and not self.home.valid:
            return NavState.AUTO_LAND
        return mode

    def _failsafes(
        self,
        now: float,
        est: VehicleEstimate,
        health: dict[str, bool],
        tether: TetherEstimate,
        link: LinkStatus,
    ) -> None:
        p = self.params
        fs = self.failsafes
        link_lost = link.gcs_seen and link.gcs_heartbeat_age > p["COM_DL_LOSS_T"]
        event = fs["datalink"].evaluate(self.flying and link_lost, now, 0.0)
        if event == "trigger":
            self._failsafe_action(p.get_int("NAV_DLL_ACT"), "GCS link lost")
        elif event == "clear" and not link_lost:
            self.say(INFO, "GCS link regained")
        event = fs["offboard"].evaluate(
            self.mode == NavState.OFFBOARD and link.offboard_age > p["COM_OF_LOSS_T"], now, 0.0
        )
        if event == "trigger":
            action = p.get_int("COM_OBL_RC_ACT")
            mode = {
                OBL_POSCTL: NavState.POSCTL,
                OBL_RTL: NavState.AUTO_RTL,
                OBL_LAND: NavState.AUTO_LAND,
                OBL_HOLD: NavState.AUTO_LOITER,
            }[action]
            mode = self._realisable(mode) if self.flying else NavState.AUTO_LOITER
            self.say(CRITICAL, f"Failsafe: offboard lost, {mode.name}")
            self._switch(mode)
        event = fs["estimator"].evaluate(
            self.flying and not (health.get("attitude") and health.get("position")), now, 0.0
        )
        if event == "trigger":
            self._failsafe_action(p.get_int("COM_EST_FAIL_ACT"), "estimator unhealthy")
        elif event == "clear":
            self.say(INFO, "Estimator healthy again")
        # The winch's load cell while its WINCH_STATUS is fresh, the thrust-based estimate otherwise.
        drum = self.winch.tension(now)
        tension = drum if drum is not None else (tether.tension if tether.valid else math.nan)
        over = self.flying and tension > p["TET_TENSION_MAX"]
        event = fs["tether"].evaluate(over, now, p["TET_TENSION_T"])
        if event == "trigger":
            where = " at the winch" if drum is not None else ""
            self._failsafe_action(p.get_int("TET_FAIL_ACT"), f"tether tension {tension:.0f} N{where}")
        elif event == "clear":
            self.say(INFO, "Tether tension normal")

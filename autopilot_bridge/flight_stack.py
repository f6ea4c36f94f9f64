"""The flight software wired together, without I/O: one call per sensor sample, motor commands out.

Per HIL_SENSOR sample (250 Hz): estimator -> (every 20 ms: commander, navigator, position
controller) -> attitude controller -> mixer -> tether observer. Everything is driven by the
sample's timestamp; the HAL and the GCS links live outside (main.py) and only call in here.
"""

from __future__ import annotations

import numpy as np

from autopilot_bridge import control
from autopilot_bridge.commander import INFO, WARNING, Commander, LinkStatus
from autopilot_bridge.estimator import Estimator
from autopilot_bridge.follow_target import FollowTracker
from autopilot_bridge.mission import (
    CMD_LOITER_TIME,
    CMD_LOITER_UNLIM,
    CMD_TAKEOFF,
    CMD_WAYPOINT,
    RESULT_ACCEPTED,
    RESULT_INVALID_PARAM7,
    MissionItem,
    MissionStore,
)
from autopilot_bridge.navigator import POSITION_RATE_HZ, Navigator
from autopilot_bridge.params import ParamTable
from autopilot_bridge.scheduler import RateDivider
from autopilot_bridge.tether_observer import TetherObserver
from autopilot_bridge.topics import (
    ControlOutput,
    GpsSample,
    ImuSample,
    LandedState,
    Setpoint,
    TruthSample,
)
from autopilot_bridge.winch_status import WinchMonitor


class FlightStack:
    def __init__(self, params: ParamTable | None = None) -> None:
        self.params = params if params is not None else ParamTable()
        self.estimator = Estimator(self.params)
        self.tether = TetherObserver(self.params)
        self.mission = MissionStore(self._validate_mission)
        self.winch = WinchMonitor(self.params)  # the ground winch, from its WINCH_STATUS
        self.follow = FollowTracker(self.params)  # the follow-me target, from FOLLOW_TARGET
        self.navigator = Navigator(self.params, self.mission, self.winch, self.follow)
        self.commander = Commander(self.params, self.navigator)
        self.position_task = RateDivider(POSITION_RATE_HZ)
        self.output = ControlOutput()
        self.setpoint = Setpoint(idle=True)
        self.integral = np.zeros(3)
        self.saturated = False
        self.link = LinkStatus()
        self._gains_version = -1
        self._gains: control.Gains | None = None
        self.last_time_usec = -1
        self.boot_usec = 0  # simulated time this process has seen, for time_boot_ms
        self.velocity_setpoint = np.zeros(3)
        self.last_gps: GpsSample | None = None

    @property
    def gains(self) -> control.Gains:
        if self._gains is None or self._gains_version != self.params.version:
            self._gains = control.Gains.from_params(self.params)
            self._gains_version = self.params.version
        return self._gains

    # ---- inputs from the HAL ------------------------------------------------------------
    def on_gps(self, gps: GpsSample) -> None:
        self.last_gps = gps
        self.estimator.update_gps(gps)

    def on_truth(self, truth: TruthSample) -> None:
        self.estimator.update_truth(truth)

    @property
    def now_s(self) -> float:
        """The flight software's clock (simulator time of the last sensor sample), in seconds."""
        return max(self.last_time_usec, 0) * 1e-6

    def on_imu(self, imu: ImuSample) -> np.ndarray:
        """Run one attitude-loop step for this sensor sample; returns the motor commands (0..1)."""
        if self.last_time_usec >= 0:
            step = imu.time_usec - self.last_time_usec
            if step <= 0:  # the simulator restarted: start the estimate over, and stop
                self.estimator.reset()
                self.tether.reset()
                self.position_task = RateDivider(POSITION_RATE_HZ)
                self.commander.disarm(force=True, reason="simulator restarted")
            else:
                self.boot_usec += min(step, 100_000)
        dt = (
            0.004
            if self.last_time_usec < 0 or imu.time_usec <= self.last_time_usec
            else min((imu.time_usec - self.last_time_usec) * 1e-6, 0.05)
        )
        self.last_time_usec = imu.time_usec
        self.estimator.update_imu(imu)
        if self.estimator.notices:
            for warning, text in self.estimator.notices:
                self.commander.say(WARNING if warning else INFO, text)
            self.estimator.notices.clear()
        est = self.estimator.estimate
        g = self.gains
        if self.position_task.due(imu.time_usec):
            self._position_step(imu.time_usec * 1e-6, 1.0 / POSITION_RATE_HZ, g)
        out = self.output
        if not self.commander.armed:
            out.motor_commands = np.zeros(4)
            out.collective_thrust = 0.0
        elif self.setpoint.idle:
            out.motor_commands = np.full(4, self.params["MOT_SPIN_MIN"])
            out.collective_thrust = 0.0
        else:
            out.motor_commands, out.collective_thrust, out.moment = control.attitude_commands(
                est.attitude, out.attitude_setpoint, est.body_rates, out.thrust_vector,
                self.params["MOT_SPIN_MIN"], g,
            )
        airborne = self.commander.armed and self.commander.landed_state in (
            LandedState.IN_AIR,
            LandedState.LANDING,
        )
        self.tether.update(dt, out.motor_commands, est.specific_force, est.attitude, airborne)
        return out.motor_commands

    def _position_step(self, now: float, dt: float, g: control.Gains) -> None:
        p = self.params
        est = self.estimator.estimate
        cmd = self.commander
        hover = g.mass * g.gravity + self.tether.out.weight_offset
        fraction = self.output.collective_thrust / hover if hover > 0 else 0.0
        cmd.update(
            now, dt, est, self.estimator.health(), self.tether.out, self.link, fraction, self.setpoint.idle
        )
        sp = self.navigator.update(cmd.mode, est, cmd.home, now, cmd.landed_state == LandedState.ON_GROUND)
        self.setpoint = sp
        out = self.output
        if not cmd.armed or sp.idle:
            self.integral[:] = 0.0
            out.thrust_vector = np.zeros(3)
            out.attitude_setpoint = est.attitude.copy()
            return
        ext = control.feedforward_force(
            self.tether.out, p.get_int("MPC_USE_HTE") == 1, p.get_int("TET_FF_EN") == 1
        )
        result = control.position_control(
            est.position, est.velocity, est.attitude, sp, self.integral, ext, dt, g
        )
        self.velocity_setpoint = result.velocity_setpoint
        self.integral = result.integral
        self.saturated = result.saturated
        out.thrust_vector = result.thrust_vector
        out.attitude_setpoint = result.attitude_setpoint

    # ---- mission checks that need the vehicle -------------------------------------------
    def _validate_mission(self, items: list[MissionItem]) -> tuple[int, str]:
        """Every place a mission names must be inside the tether's reach from its anchor."""
        est = self.estimator.estimate
        home = self.commander.home
        if not est.origin_valid or not home.valid:
            return RESULT_ACCEPTED, ""
        for item in items:
            target = self.navigator.item_target(item, est, home)
            if item.command in (CMD_WAYPOINT, CMD_LOITER_UNLIM, CMD_LOITER_TIME, CMD_TAKEOFF):
                if not item.has_position:
                    target[:2] = home.position[:2]
                reason = self.commander.reach_problem(target)
                if reason:
                    return RESULT_INVALID_PARAM7, f"item {item.seq}: {reason}"
        return RESULT_ACCEPTED, ""

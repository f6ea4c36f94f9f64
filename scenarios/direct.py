"""Direct mode: the physics and the autopilot's control law in one process, ideal state feedback.

No network, no sensors, no estimator: the controller reads the true state. The control law is the
autopilot's own (autopilot_bridge.control: position PD of Santos et al. in PX4's cascade, thrust
vector constraints, attitude PD on SO(3), quad-X mixer), composed at the autopilot's rates (position
50 Hz, attitude every sensor frame) with its parameters and its hover thrust (tether weight)
estimator. The mode logic (take-off, hold, go-to, land, landed detection, auto-disarm) is a small
scripted pilot with the autopilot's parameters; it has no failsafes and no missions: those are
flown in sitl mode. Deterministic: the same scenario gives the same numbers, bit for bit.

Pure computation: a scenario in, a Recording and the timeline out; the runner writes the files.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from autopilot_bridge import control
from autopilot_bridge.params import ParamTable
from autopilot_bridge.tether_observer import TetherObserver
from autopilot_bridge.topics import Setpoint
from scenarios.recording import Recording, Sample, on_ground
from scenarios.spec import Initial, Scenario
from scenarios.timeline import Timeline
from sitl import faults, ground_winch, world
from sitl.config import SimConfig
from sitl.truth import euler_from_rotation, quaternion_from_rotation
from vehicle_model import (
    SimulationDiverged,
    State,
    TetheredMulticopter,
    Wind,
    initial,
    rotation_from_euler,
)

POSITION_RATE_HZ = 50.0  # the autopilot's position loop (flight_stack.POSITION_RATE_HZ)
DEFAULT_SAMPLE_HZ = 125.0  # rows per second when [output] sample_hz is 0: the server's truth rate
# The scripted pilot's modes under the names PX4 (and the sitl autopilot) gives them; on the ground,
# armed or not, PX4 sits in HOLD.
PX4_MODE = {"disarmed": "HOLD", "idle": "HOLD", "takeoff": "TAKEOFF", "hold": "HOLD", "land": "LAND",
            "follow": "FOLLOW_TARGET"}
E3 = np.array([0.0, 0.0, 1.0])


# ------------------------------------------------------------------------------------------ the world
def initial_state(model: TetheredMulticopter, config: SimConfig, start: Initial) -> State:
    """The scenario's initial state: landed as the physics server lays it, or hovering with a tether shape."""
    if start.state == "landed":
        return world.initial_state(model, config)
    position = np.array(start.position, dtype=float)
    if start.tether == "hanging":
        s = initial.hanging(model, position)
    elif start.tether == "horizontal":
        s = initial.horizontal(model, position, math.radians(start.heading_deg))
    else:
        polar = np.radians(start.polar_deg)
        azimuth = np.radians(start.azimuth_deg) if start.azimuth_deg else np.zeros(len(polar))
        directions = np.column_stack(
            [np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)]
        )
        s = initial.with_links(position, directions)
    if start.yaw_deg:
        s.attitude = rotation_from_euler(0.0, 0.0, math.radians(start.yaw_deg))
    return s


@dataclass
class DirectWorld:
    """Model, rotors and state, with the physics server's fault semantics (sitl.faults commands)."""

    model: TetheredMulticopter
    rotors: object
    state: State
    wind: Wind
    attached: bool = True
    snagged: bool = False
    thrust: float = 0.0
    moment: np.ndarray = field(default_factory=lambda: np.zeros(3))
    applied: np.ndarray = field(default_factory=lambda: np.zeros(4))
    winch: ground_winch.GroundWinch | None = None  # [winch] on: it steps the tether (see current_model)

    @classmethod
    def build(cls, config: SimConfig, start: Initial) -> DirectWorld:
        model = world.build_model(config)
        if config.winch.enabled:  # the spec allows only a landed start with an anchored tether
            winch = ground_winch.GroundWinch(config, model)
            state = winch.initial_state(config, 1.0 / config.rates.physics_hz)
            return cls(winch.model_of(state), world.build_rotors(config), state, model.environment.wind,
                       winch=winch)
        return cls(
            model, world.build_rotors(config), initial_state(model, config, start), model.environment.wind
        )

    def frame(self, commands: np.ndarray, steps: int, dt: float) -> None:
        """`steps` physics steps with the motor commands held (raises SimulationDiverged)."""
        step = None if self.winch is None else self.winch.step
        try:
            state, self.thrust, self.moment = self.model.step_frame(
                self.state, dt, steps, self.rotors, commands, step
            )
        except ValueError as exc:  # the winch reeled the tether in to the drum
            if self.winch is None:
                raise
            raise SimulationDiverged(str(exc), self.state.time) from None
        self.state = state
        self.applied = np.array(commands, dtype=float)

    def current_model(self) -> TetheredMulticopter:
        """The model of the present state. With the winch it is the tether's present cut, built when
        asked (a sample, not every frame: the winch steps without it, and the base's anchor is the
        same in every cut)."""
        if self.winch is not None:
            self.model = self.winch.model_of(self.state)
        return self.model

    def apply(self, command: faults.Command) -> str | None:
        """Apply a fault or wind command now; None, or why it cannot be applied."""
        if isinstance(command, faults.MotorFailure):
            count = len(self.rotors.speeds)
            if command.motor > count:
                return f"motor must be 1..{count}, got {command.motor}"
            self.rotors.set_health(command.motor - 1, command.factor)
        elif isinstance(command, (faults.TetherSnag, faults.TetherBreak)) and self.winch is not None:
            return "tether snag and break are not simulated with the winch (winch.enabled)"
        elif isinstance(command, (faults.WindChange, faults.WindGust)):
            self.wind = world.wind_after(self.wind, command, self.state.time)
            self.model = world.with_wind(self.model, self.wind)
            if self.winch is not None:
                self.winch.with_wind(self.wind)
        elif isinstance(command, faults.TetherSnag):
            if not self.attached or self.model.links == 0:
                return "no attached tether to snag"
            try:
                self.model, self.state = world.snag(self.model, self.state, command.node)
            except ValueError as exc:
                return str(exc)
            self.snagged = True
        elif isinstance(command, faults.TetherBreak):
            if not self.attached or self.model.links == 0:
                return "no attached tether to break"
            self.model, self.state = world.detach(self.model, self.state)
            self.attached = False
        else:
            return f"{faults.NAMES[type(command)]} has no meaning in direct mode"
        return None


# ------------------------------------------------------------------------------------------ the pilot
@dataclass
class Truth:
    """The ideal estimate: what the autopilot's estimator would publish if it were perfect."""

    position: np.ndarray
    velocity: np.ndarray
    attitude: np.ndarray
    body_rates: np.ndarray
    specific_force: np.ndarray  # m/s^2, body FRD, mean over the last frame


class DirectPilot:
    """The autopilot's control law behind a scripted mode machine (the timeline's Pilot, with the world)."""

    def __init__(
        self, params: ParamTable, home: np.ndarray, yaw: float, hovering_at: np.ndarray | None
    ) -> None:
        self.params = params
        self.home = np.array(home, dtype=float)
        self.yaw = yaw
        self.observer = TetherObserver(params)
        self.setpoint = Setpoint(idle=True)
        self.integral = np.zeros(3)
        self.thrust_vector = np.zeros(3)
        self.attitude_setpoint = np.eye(3)
        self.motor_commands = np.zeros(4)
        self.collective = 0.0
        self._gains: control.Gains | None = None
        self._gains_version = -1
        self.landed_since = math.nan
        self.ground_idle_since = math.nan
        self.hold_target = np.full(3, math.nan)
        self.hold_speed = math.nan
        self.land_xy = np.zeros(2)
        self.last_position = np.array(home, dtype=float)
        self.follow_offset = np.zeros(3)
        # Where the base (its anchor) is and how it moves at a time: what a follow target reports.
        self.base_at: Callable[[float], tuple[np.ndarray, np.ndarray]] | None = None
        self.flew = hovering_at is not None  # since arming: which auto-disarm delay applies
        if hovering_at is None:
            self.armed, self.ground, self.mode = False, True, "disarmed"
        else:  # airborne start: armed, holding, the tether weight already learnt
            self.armed, self.ground, self.mode = True, False, "hold"
            self.hold_target = np.array(hovering_at, dtype=float)
            self.observer.out.weight_offset = params["TET_MASS"] * params["VEH_GRAVITY"]

    @property
    def gains(self) -> control.Gains:
        if self._gains is None or self._gains_version != self.params.version:
            self._gains = control.Gains.from_params(self.params)
            self._gains_version = self.params.version
        return self._gains

    @property
    def flying(self) -> bool:
        return self.armed and not self.ground

    # ---- commands (the Pilot protocol, less inject which the session routes to the world) ------
    def arm(self) -> str | None:
        if self.armed:
            return None
        if not self.ground:
            return "Arming denied: vehicle not landed"
        self.armed, self.mode, self.ground_idle_since, self.flew = True, "idle", math.nan, False
        return None

    def disarm(self, force: bool) -> str | None:
        if self.armed and not self.ground and not force:
            return "Disarming denied: not landed"
        self.armed, self.mode = False, "disarmed"
        return None

    def takeoff(self, target: np.ndarray) -> str | None:
        if not self.armed:
            return "Takeoff denied: not armed"
        if self.flying:
            return "Takeoff denied: already flying"
        self.mode, self.hold_target = "takeoff", np.array(target, dtype=float)
        return None

    def hold(self, target: np.ndarray) -> str | None:
        if not self.flying:
            return "Hold denied: not flying"
        if self.mode != "hold":
            self.mode, self.hold_target, self.hold_speed = "hold", np.array(target, dtype=float), math.nan
        return None

    def goto(self, target: np.ndarray, speed: float | None) -> str | None:
        if not self.flying:
            return "Reposition denied: not flying"
        if speed is not None and speed > self.params["MPC_XY_VEL_MAX"]:
            return "Reposition denied: speed above MPC_XY_VEL_MAX"
        self.mode, self.hold_target = "hold", np.array(target, dtype=float)
        self.hold_speed = math.nan if speed is None else float(speed)
        return None

    def follow(self, offset: np.ndarray) -> str | None:
        """Hold `offset` (NED, m) from the moving base, its velocity fed forward (PX4's follow-target)."""
        if not self.flying:
            return "Follow denied: not flying"
        if self.base_at is None:
            return "Follow denied: no follow target (the tether has no anchor)"
        self.mode, self.follow_offset = "follow", np.array(offset, dtype=float)
        return None

    def land(self) -> str | None:
        if not self.flying:
            return "AUTO_LAND denied: not flying"
        self.mode, self.land_xy = "land", self.last_position[:2].copy()
        return None

    def set_param(self, name: str, value: float) -> str | None:
        return self.params.set(name, value)

    # ---- the loops -----------------------------------------------------------------------
    def _landed_detector(self, now: float, dt: float, est: Truth) -> None:
        """The commander's landed detector (LNDMC_*), fed the true state; auto-disarm (COM_DISARM_LAND)."""
        p = self.params
        height = self.home[2] - est.position[2]
        still = (
            abs(est.velocity[2]) < p["LNDMC_Z_VEL_MAX"]
            and math.hypot(est.velocity[0], est.velocity[1]) < p["LNDMC_XY_VEL_MAX"]
        )
        near = height < p["LNDMC_ALT_GND"]
        if not self.armed:
            self.ground = still and near
            return
        if self.ground:
            if self.mode in ("takeoff", "hold") and height > p["LNDMC_ALT_GND"]:
                self.ground, self.flew = False, True
            if self.mode == "idle":
                if math.isnan(self.ground_idle_since):
                    self.ground_idle_since = now
                # After a landing COM_DISARM_LAND; armed but never flown, COM_DISARM_PRFLT (as the commander).
                delay = p["COM_DISARM_LAND"] if self.flew else p["COM_DISARM_PRFLT"]
                if delay > 0.0 and now - self.ground_idle_since >= delay:
                    self.armed, self.mode = False, "disarmed"
            return
        hover = self.gains.mass * self.gains.gravity + self.observer.out.weight_offset
        low_thrust = self.collective / hover < 0.3 if hover > 0 else True
        if still and near and (self.mode == "land" or low_thrust):
            if math.isnan(self.landed_since):
                self.landed_since = now
            if now - self.landed_since >= p["LNDMC_TRIG_TIME"]:
                self.ground, self.mode, self.landed_since, self.ground_idle_since = (
                    True,
                    "idle",
                    math.nan,
                    now,
                )
        else:
            self.landed_since = math.nan

    def _navigate(self, now: float, est: Truth) -> Setpoint:
        """The navigator's setpoint for the current mode."""
        p = self.params
        cruise = min(p["MPC_XY_CRUISE"], p["MPC_XY_VEL_MAX"])
        sp = Setpoint(
            yaw=self.yaw,
            max_horizontal_speed=cruise,
            max_up_speed=p["MPC_Z_VEL_MAX_UP"],
            max_down_speed=p["MPC_Z_VEL_MAX_DN"],
        )
        if self.mode in ("disarmed", "idle"):
            sp.idle = True
        elif self.mode == "takeoff":
            sp.position = self.hold_target.copy()
            sp.max_up_speed = p["MPC_TKO_SPEED"]
            if abs(est.position[2] - self.hold_target[2]) < p["NAV_MC_ALT_RAD"]:
                self.mode = "hold"
        elif self.mode == "hold":
            sp.position = self.hold_target.copy()
            if math.isfinite(self.hold_speed):
                sp.max_horizontal_speed = min(self.hold_speed, p["MPC_XY_VEL_MAX"])
        elif self.mode == "follow":
            position, velocity = self.base_at(now)
            sp.position = position + self.follow_offset
            sp.velocity = np.array(velocity, dtype=float)
            self.hold_target = sp.position.copy()
            sp.max_horizontal_speed = p["MPC_XY_VEL_MAX"]
        elif self.mode == "land":
            sp.position = np.array([math.nan, math.nan, math.nan])
            sp.position[:2] = self.land_xy
            sp.velocity = np.array([0.0, 0.0, p["MPC_LAND_SPEED"]])
            sp.max_down_speed = p["MPC_LAND_SPEED"]
        return sp

    def position_step(self, now: float, dt: float, est: Truth) -> None:
        """50 Hz: landed detection, navigation, then position PD to a thrust vector and attitude setpoint."""
        self.last_position = est.position.copy()
        self._landed_detector(now, dt, est)
        sp = self._navigate(now, est)
        self.setpoint = sp
        g = self.gains
        if not self.armed or sp.idle:
            self.integral[:] = 0.0
            self.thrust_vector = np.zeros(3)
            self.attitude_setpoint = est.attitude.copy()
            return
        ext = control.feedforward_force(self.observer.out, self.params.get_int("MPC_USE_HTE") == 1,
                                        self.params.get_int("TET_FF_EN") == 1)
        out = control.position_control(est.position, est.velocity, est.attitude, sp, self.integral, ext,
                                       dt, g)
        self.integral = out.integral
        self.thrust_vector = out.thrust_vector
        self.attitude_setpoint = out.attitude_setpoint

    def attitude_step(self, dt: float, est: Truth) -> np.ndarray:
        """Every sensor frame: attitude PD, mixer, then the tether (hover thrust) observer."""
        g = self.gains
        spin_min = self.params["MOT_SPIN_MIN"]
        if not self.armed:
            self.motor_commands, self.collective = np.zeros(4), 0.0
        elif self.setpoint.idle:
            self.motor_commands, self.collective = np.full(4, spin_min), 0.0
        else:
            self.motor_commands, self.collective, _ = control.attitude_commands(
                est.attitude, self.attitude_setpoint, est.body_rates, self.thrust_vector, spin_min, g
            )
        self.observer.update(dt, self.motor_commands, est.specific_force, est.attitude, self.flying)
        return self.motor_commands


# ------------------------------------------------------------------------------------------ the session
class DirectSession:
    """The Pilot the timeline drives in direct mode: commands to the pilot, faults to the world."""

    def __init__(self, pilot: DirectPilot, world_: DirectWorld) -> None:
        self.pilot, self.world = pilot, world_

    def arm(self) -> str | None:
        return self.pilot.arm()

    def disarm(self, force: bool) -> str | None:
        return self.pilot.disarm(force)

    def takeoff(self, target: np.ndarray) -> str | None:
        return self.pilot.takeoff(target)

    def hold(self, target: np.ndarray) -> str | None:
        return self.pilot.hold(target)

    def goto(self, target: np.ndarray, speed: float | None) -> str | None:
        return self.pilot.goto(target, speed)

    def follow(self, offset: np.ndarray) -> str | None:
        return self.pilot.follow(offset)

    def land(self) -> str | None:
        return self.pilot.land()

    def inject(self, command: faults.Command) -> str | None:
        return self.world.apply(command)

    def set_param(self, name: str, value: float) -> str | None:
        return self.pilot.set_param(name, value)


@dataclass
class DirectRun:
    """What a direct run produced (the runner evaluates and writes it)."""

    recording: Recording
    timeline: Timeline
    error: str = ""  # the physics diverged, or the time limit was reached
    sample_hz: float = 0.0
    events: list[tuple[float, str]] = field(default_factory=list)


def anchored(model: TetheredMulticopter) -> bool:
    """The tether is held at its far end (on the ground or on a moving base)."""
    return bool(model.links) and model.tether.anchor is not None


def anchor_or_nan(model: TetheredMulticopter, time: float) -> np.ndarray:
    """Where the tether is held at `time` (NED, m; it moves with a base), NaN for a free end."""
    return model.anchor_at(time)[0] if anchored(model) else np.full(3, math.nan)


def observation(
    now: float,
    state: State,
    model: TetheredMulticopter,
    tension: np.ndarray,
    pilot: DirectPilot,
    timeline: Timeline,
) -> dict[str, float | bool]:
    """The flags and quantities conditions are written in (scenarios.conditions)."""
    theta = np.degrees(model.link_angles(state)) if model.links else np.zeros(0)
    tilt = math.degrees(math.acos(max(-1.0, min(1.0, float(state.attitude[2, 2])))))
    landed = on_ground(state.position, state.velocity, model.vehicle.gear_height)
    base = anchor_or_nan(model, now)
    return {
        "time": now,
        "altitude": -float(state.position[2]),
        "north": float(state.position[0]),
        "east": float(state.position[1]),
        "down": float(state.position[2]),
        "speed": float(np.linalg.norm(state.velocity)),
        "climb_rate": -float(state.velocity[2]),
        "position_error": _error(state.position, timeline.target),
        "tension": float(np.linalg.norm(tension)),
        "tilt_deg": tilt,
        "theta_max_deg": float(np.max(theta)) if len(theta) else 0.0,
        "landed": landed,
        "in_air": not landed,
        "armed": pilot.armed,
        "disarmed": not pilot.armed,
        "reached": timeline.reached(state.position),
        "base_north": float(base[0]),
        "base_east": float(base[1]),
        "base_down": float(base[2]),
    }


def _error(position: np.ndarray, target: np.ndarray) -> float:
    given = ~np.isnan(target)
    return float(np.linalg.norm((position - target)[given])) if np.any(given) else math.nan


def run_direct(scenario: Scenario, progress: Callable[[float], None] | None = None) -> DirectRun:
    """Fly the scenario in direct mode and return the recording and the timeline."""
    config = scenario.sim_config()
    params = scenario.autopilot_params()
    start = scenario.initial
    world_ = DirectWorld.build(config, start)
    state = world_.state
    hovering = start.state == "hovering"
    # Home is the ground point under the start, at the height of the centre of mass of a landed vehicle.
    home = np.array([state.position[0], state.position[1], -world_.model.vehicle.gear_height])
    pilot = DirectPilot(
        params, home, math.radians(start.yaw_deg), state.position.copy() if hovering else None
    )
    if anchored(world_.model):
        pilot.base_at = lambda t: world_.model.anchor_at(t)
    session = DirectSession(pilot, world_)
    timeline = Timeline(
        scenario.steps, home=pilot.home.copy(), acceptance=(params["NAV_ACC_RAD"], params["NAV_MC_ALT_RAD"])
    )
    if hovering:
        timeline.target = state.position.copy()
    links = config.most_links if world_.winch is not None else world_.model.links
    recording = Recording(links=links, motors=len(world_.rotors.speeds))
    frame_s = 1.0 / config.rates.sensor_hz
    steps = config.steps_per_frame
    dt = frame_s / steps
    frames_per_position = max(1, round(config.rates.sensor_hz / POSITION_RATE_HZ))
    sample_hz = scenario.output.sample_hz or min(DEFAULT_SAMPLE_HZ, config.rates.sensor_hz)
    sample_every = max(1, round(config.rates.sensor_hz / sample_hz))
    end = scenario.duration
    limit = scenario.time_limit if end is None else min(end, scenario.time_limit)
    error = ""
    frame = 0
    est = Truth(
        state.position.copy(),
        state.velocity.copy(),
        state.attitude.copy(),
        state.body_rates.copy(),
        state.attitude.T @ (-config.environment.gravity * E3)
        if hovering
        else np.array([0.0, 0.0, -config.environment.gravity]),
    )
    run = DirectRun(recording, timeline, sample_hz=config.rates.sensor_hz / sample_every)
    while True:
        now = frame * frame_s
        state = world_.state
        if frame % sample_every == 0:  # the timeline acts, and a row is written, at every sample
            model = world_.current_model()
            tension = model.tether_force(state, world_.thrust, world_.moment) if model.links else np.zeros(3)
            timeline.update(
                now, observation(now, state, model, tension, pilot, timeline), state.position, session
            )
            state = world_.state  # a snag or break replaces the state
            model = world_.current_model()
            recording.add(_sample(now, state, model, world_, tension, timeline, pilot))
            if progress is not None and frame % (25 * sample_every) == 0:
                progress(now)
            if (end is None and timeline.done) or now >= limit - 1e-9:
                if end is None and not timeline.done:
                    error = f"time limit of {scenario.time_limit:g} s reached"
                break
        if frame % frames_per_position == 0:
            pilot.position_step(now, frames_per_position * frame_s, est)
        commands = pilot.attitude_step(frame_s, est)
        velocity_before = state.velocity.copy()
        try:
            world_.frame(commands, steps, dt)
        except SimulationDiverged as exc:
            error = str(exc)
            break
        frame += 1
        state = world_.state
        acceleration = (state.velocity - velocity_before) / frame_s - config.environment.gravity * E3
        est = Truth(
            state.position.copy(),
            state.velocity.copy(),
            state.attitude.copy(),
            state.body_rates.copy(),
            state.attitude.T @ acceleration,
        )
    run.error = error
    run.events = list(timeline.events)
    return run


def _sample(
    now: float,
    state: State,
    model: TetheredMulticopter,
    world_: DirectWorld,
    tension: np.ndarray,
    timeline: Timeline,
    pilot: DirectPilot,
) -> Sample:
    q = state.link_directions
    anchor = anchor_or_nan(model, state.time)
    reading = world_.winch.reading(state) if world_.winch is not None else None
    return Sample(
        time=now,
        position=state.position.copy(),
        velocity=state.velocity.copy(),
        euler=np.array(euler_from_rotation(state.attitude)),
        quaternion=quaternion_from_rotation(state.attitude),
        body_rates=state.body_rates.copy(),
        target=timeline.target.copy(),
        link_angles=model.link_angles(state) if model.links else np.zeros(0),
        link_azimuths=np.arctan2(q[:, 1], q[:, 0]) if model.links else np.zeros(0),
        tension=np.asarray(tension, dtype=float),
        motors=world_.applied.copy(),
        thrust=float(world_.thrust),
        wind=model.wind_at(state.time).copy(),
        armed=pilot.armed,
        landed=on_ground(state.position, state.velocity, model.vehicle.gear_height),
        mode=PX4_MODE[pilot.mode],
        nodes=model.node_positions(state),
        tether_length=model.tether.length if model.links else 0.0,
        winch_speed=reading.speed if reading else math.nan,
        winch_tension=reading.tension if reading else math.nan,
        anchor=np.array(anchor, dtype=float),
    )

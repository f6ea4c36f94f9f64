"""The winch as simulated ground hardware: the [winch] configuration turned into a drum, a reeling
tether and its commands, and the MAVLink winch actions mapped onto the drum's modes.

Pure: no sockets (sitl.winch_link carries it over MAVLink); the physics server and direct mode step
the world through `GroundWinch.step`, which is `vehicle_model.winch.step` with the command in force.
The physics is vehicle_model.reeling (the variable-length tether) and vehicle_model.winch (the drum,
its modes and controllers), docs/physics.md, sections 8-9.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from sitl.config import SimConfig, WinchConfig
from vehicle_model import State, TetheredMulticopter, Wind, rotation_from_euler, winch
from vehicle_model.reeling import ReelingTether, ReelParams
from vehicle_model.winch import DrumParams, WinchCommand, WinchOutput

# MAVLink common.xml, enum WINCH_ACTIONS (MAV_CMD_DO_WINCH param 2).
WINCH_RELAXED, WINCH_RELATIVE_LENGTH_CONTROL, WINCH_RATE_CONTROL, WINCH_LOCK = 0, 1, 2, 3
WINCH_DELIVER, WINCH_HOLD, WINCH_RETRACT, WINCH_LOAD_LINE, WINCH_ABANDON_LINE = 4, 5, 6, 7, 8
WINCH_LOAD_PAYLOAD = 9
# Actions a tether winch cannot carry out, and why (COMMAND_ACK UNSUPPORTED, the reason in STATUSTEXT).
UNSUPPORTED_ACTIONS = {
    WINCH_DELIVER: "DELIVER lowers and releases a payload: this winch holds the vehicle's tether at the "
    "ground, it carries no payload",
    WINCH_LOAD_LINE: "LOAD_LINE winds new line onto an empty drum: a ground task, not for a drum with "
    "the tether out",
    WINCH_LOAD_PAYLOAD: "LOAD_PAYLOAD presents a hook for a payload: this winch has no hook",
}
ACTION_NAMES = {
    WINCH_RELAXED: "RELAXED", WINCH_RELATIVE_LENGTH_CONTROL: "RELATIVE_LENGTH_CONTROL",
    WINCH_RATE_CONTROL: "RATE_CONTROL", WINCH_LOCK: "LOCK", WINCH_DELIVER: "DELIVER", WINCH_HOLD: "HOLD",
    WINCH_RETRACT: "RETRACT", WINCH_LOAD_LINE: "LOAD_LINE", WINCH_ABANDON_LINE: "ABANDON_LINE",
    WINCH_LOAD_PAYLOAD: "LOAD_PAYLOAD",
}
SETTLE_S = 2.0  # as sitl.world.settle: the landed start comes to rest, the drum on its brake


class WinchRefused(ValueError):
    """A winch command the drum will not carry out; `unsupported` when the action has no meaning here."""

    def __init__(self, reason: str, unsupported: bool = False) -> None:
        super().__init__(reason)
        self.unsupported = unsupported


def drum_params(w: WinchConfig) -> DrumParams:
    return DrumParams(radius=w.radius, inertia=w.inertia, max_torque=w.max_torque, max_speed=w.max_speed,
                      brake_torque=w.brake_torque, max_length=w.max_length, min_length=w.min_length,
                      viscous_drag=w.viscous_drag)


def reel_params(config: SimConfig) -> ReelParams:
    w = config.winch
    return ReelParams(linear_density=w.linear_density, link_length=config.tether.link_length,
                      fairlead_mass=w.fairlead_mass)


def configured_command(w: WinchConfig) -> WinchCommand:
    return WinchCommand(mode=w.mode, tension=w.tension, rate=w.rate, length=w.length,
                        retract_rate=w.retract_rate)


def config_problem(config: SimConfig) -> tuple[str, str] | None:
    """The first wrong [winch] value as (key, message), or None: the drum's own checks, named by key."""
    w = config.winch
    try:
        drum = drum_params(w)
    except ValueError as exc:
        return _key_of(str(exc), "DrumParams."), str(exc)
    try:
        reel_params(config)
    except ValueError as exc:
        return _key_of(str(exc), "ReelParams."), str(exc)
    try:
        winch.check_command(drum, configured_command(w))
    except ValueError as exc:
        text = str(exc)
        key = {"winch mode": "mode", "retract rate": "retract_rate"}.get(" ".join(text.split()[:2]),
                                                                         text.split()[0])
        return key, text
    shortest = max(drum.min_length, ReelParams().shortest * config.tether.link_length)
    if not shortest <= w.initial_length <= drum.max_length:
        return "initial_length", (f"expected {shortest:g} to {drum.max_length:g} m (min_length to "
                                  f"max_length), got {w.initial_length!r}")
    anchor, start = config.tether.anchor, config.start
    gap = math.hypot(anchor[0] - start.north_m, anchor[1] - start.east_m)
    if w.initial_length <= gap + 0.5:
        return "initial_length", (f"{w.initial_length:g} m cannot be laid from the start point to the "
                                  f"anchor ({gap:.2f} m away) with 0.5 m to spare")
    return None


def _key_of(message: str, prefix: str) -> str:
    if prefix in message:
        name = message.split(prefix, 1)[1].split()[0]
        return "".join(c for c in name if c.isalnum() or c == "_")
    return "enabled"


@dataclass(frozen=True)
class WinchReading:
    """The winch as its sensors see it after a step (what WINCH_STATUS and truth report)."""

    deployed: float  # m of cable out (drum to vehicle)
    speed: float  # m/s line speed, positive paying out
    tension: float  # N at the drum (its load cell)
    mode: str  # the mode in effect (retract ends in lock)
    braking: bool  # the brake holds the drum
    torque: float  # N m of the motor or brake, positive pays out
    at_min: bool  # reeled in to min_length
    at_max: bool  # all the cable is out

    def as_dict(self) -> dict:
        return {"deployed_length_m": self.deployed, "speed_m_s": self.speed, "tension_n": self.tension,
                "mode": self.mode, "braking": self.braking, "torque_nm": self.torque,
                "fully_retracted": self.at_min, "fully_deployed": self.at_max}


class GroundWinch:
    """The drum, the reeling tether and the command in force; steps the world with the winch in the loop."""

    def __init__(self, config: SimConfig, model: TetheredMulticopter) -> None:
        self.settings = config.winch
        self.drum = drum_params(config.winch)
        self.command = winch.check_command(self.drum, configured_command(config.winch))
        self.tether = ReelingTether(model.vehicle, model.tether, model.environment, reel_params(config))
        self.output = WinchOutput(0.0, self.command.mode, self.command.mode == "lock")
        self.measured = 0.0
        self._cut: tuple[tuple, TetheredMulticopter] | None = None

    # ---------------------------------------------------------------- the world
    def initial_state(self, config: SimConfig, dt: float) -> State:
        """Landed with `initial_length` out, laid on the ground to the drum, settled on the brake."""
        start = config.start
        s = self.tether.landed(self.settings.initial_length, (start.north_m, start.east_m))
        if start.yaw_deg != 0.0:
            s.attitude = rotation_from_euler(0.0, 0.0, math.radians(start.yaw_deg))
        held, self.command = self.command, dataclasses.replace(self.command, mode="lock")
        moving, tether = self.tether, self.tether.tether
        if tether.moving_base:  # settle with the base held at its t = 0 place (the clock restarts after)
            self.tether = ReelingTether(moving.vehicle, dataclasses.replace(tether, base=None),
                                        moving.environment, moving.reel)
        moment = np.zeros(3)
        for _ in range(round(SETTLE_S / dt)):
            s = self.step(s, dt, 0.0, moment)
        self.command, self.tether, self._cut = held, moving, None
        return State(s.position, s.velocity, s.attitude, s.body_rates, s.link_directions, s.link_rates, 0.0,
                     reel=(s.reel_length, s.reel_rate))

    def step(self, s: State, dt: float, thrust: float, moment: np.ndarray) -> State:
        """One physics step, the drum's torque decided from the load cell (vehicle_model.winch.step)."""
        s, self.output, self.measured = winch.step(self.tether, self.drum, self.command, s, dt, thrust,
                                                   moment)
        return s

    def warm_up(self, s: State, dt: float) -> None:
        """One step whose result is dropped: it compiles (or loads) the reeling kernels before the first
        frame, which would otherwise wait tens of seconds on a cold cache."""
        winch.step(self.tether, self.drum, self.command, s, dt, 0.0, np.zeros(3))

    def model_of(self, s: State) -> TetheredMulticopter:
        """The fixed-length model of the present cut (node positions, forces, shape for truth): a function
        of the cut alone, so it is built again only when the cut changed (a drum that holds still keeps
        one model; asked twice at one instant, by the truth sample and the divergence ring, it is built
        once)."""
        key = (s.links, s.reel_length)
        if self._cut is None or self._cut[0] != key:
            self._cut = (key, self.tether.model_of(s))
        return self._cut[1]

    def with_wind(self, wind: Wind) -> None:
        env = dataclasses.replace(self.tether.environment, wind=wind)
        self.tether = ReelingTether(self.tether.vehicle, self.tether.tether, env, self.tether.reel)
        self._cut = None

    def reading(self, s: State) -> WinchReading:
        deployed = self.tether.deployed_length(s)
        return WinchReading(deployed, s.reel_rate, self.measured, self.output.mode, self.output.braking,
                            self.output.torque, deployed <= self.drum.min_length + 1e-3,
                            deployed >= self.drum.max_length - 1e-3)

    # ---------------------------------------------------------------- commands
    def set_command(self, command: WinchCommand) -> None:
        """Put a command in force (WinchRefused with the drum's reason if it cannot)."""
        try:
            self.command = winch.check_command(self.drum, command)
        except ValueError as exc:
            raise WinchRefused(str(exc)) from None

    def do_winch(self, s: State, instance: float, action: float, length: float, rate: float) -> str:
        """MAV_CMD_DO_WINCH (p1 instance, p2 action, p3 length m, p4 rate m/s): what the drum now does.

        Raises WinchRefused with the reason. NaN means "unset" only where the action makes the value
        optional (the rate of RELATIVE_LENGTH_CONTROL and RETRACT).
        """
        if not (math.isfinite(instance) and instance in (0.0, 1.0)):
            raise WinchRefused(f"winch instance {instance!r}: this vehicle has one winch (instance 1)")
        if not (math.isfinite(action) and action == int(action) and int(action) in ACTION_NAMES):
            raise WinchRefused(f"unknown winch action {action!r}: expected 0..9 (WINCH_ACTIONS)", True)
        action = int(action)
        if action in UNSUPPORTED_ACTIONS:
            raise WinchRefused(UNSUPPORTED_ACTIONS[action], True)
        current, deployed = self.command, self.tether.deployed_length(s)
        if action == WINCH_RELAXED:
            command = dataclasses.replace(current, mode="relax")
        elif action == WINCH_LOCK:
            command = dataclasses.replace(current, mode="lock")
        elif action == WINCH_HOLD:
            command = dataclasses.replace(current, mode="length", length=_within(deployed, self.drum))
        elif action == WINCH_RELATIVE_LENGTH_CONTROL:
            if not math.isfinite(length):
                raise WinchRefused(f"RELATIVE_LENGTH_CONTROL needs a finite length (param 3), got {length!r}")
            if math.isfinite(rate) and rate != 0.0:
                self._check_rate(rate)
            command = dataclasses.replace(current, mode="length", length=deployed + length)
        elif action == WINCH_RATE_CONTROL:
            if not math.isfinite(rate):
                raise WinchRefused(f"RATE_CONTROL needs a finite rate (param 4), got {rate!r}")
            command = dataclasses.replace(current, mode="rate", rate=rate)
        elif action == WINCH_RETRACT:
            retract = current.retract_rate if not math.isfinite(rate) or rate == 0.0 else abs(rate)
            command = dataclasses.replace(current, mode="retract", retract_rate=retract)
        else:  # ABANDON_LINE: spool out the whole line at the motor's speed; the drum locks at its end
            command = dataclasses.replace(current, mode="rate", rate=self.drum.max_speed)
        self.set_command(command)
        return f"winch {ACTION_NAMES[action]}: {describe(self.command)}"

    def _check_rate(self, rate: float) -> None:
        if abs(rate) > self.drum.max_speed:
            raise WinchRefused(f"rate {rate:g} m/s is beyond the motor's {self.drum.max_speed:g} m/s")


def _within(length: float, drum: DrumParams) -> float:
    return min(max(length, drum.min_length), drum.max_length)


def describe(command: WinchCommand) -> str:
    """The command in a few words (events, STATUSTEXT)."""
    detail = {"tension": f" {command.tension:g} N", "rate": f" {command.rate:g} m/s",
              "length": f" to {command.length:.2f} m", "retract": f" at {command.retract_rate:g} m/s"}
    return f"{command.mode}{detail.get(command.mode, '')}"

"""The ground winch as pure physics and pure controllers: a drum turned by the tether and its motor.

The drum's line speed is the last link's l-dot (vehicle_model.reeling); the tension t_n of that link
pulls the cable off the drum. With I the drum's inertia (its own plus the cable still wound on it):

    I(l) l-ddot / r = r t_n + torque - drag l-dot / r          (torque > 0 pays out)

which the compiled step solves together with the tensions (one more term on the last diagonal: the
system stays tridiagonal). The controllers below turn a WinchCommand and the measured tension into
the motor torque, held over a step like the thrust. Modes, after OpenSourceAWE's WinchControllers.jl
(speed control between force limits) and the field practice of tethered drones (constant tension):

- tension (default): hold a set tension; the drum pays out as the vehicle climbs, reels in as it lands.
- rate: hold a line speed.       - length: go to a deployed length and hold it.
- lock: the brake holds the drum (it slips if the tension's torque exceeds it).
- relax: free spool, the motor off; only the drum's drag resists.
- retract: reel in at `retract_rate` down to `min_length`, then lock.

docs/physics.md, section 9, has the equations and the energy balance.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from vehicle_model.reeling import ReelingTether
from vehicle_model.state import State

MODES = ("tension", "rate", "length", "lock", "relax", "retract")

# Gains of the speed loop (1/s) and of the length loop (1/s); the lock's damping (1/s). The tension
# loop feeds back the measured tension's error (dimensionless): the drum and its wound cable then answer
# a change of pull as if (1 + gain) times lighter.
TENSION_GAIN = 2.0
SPEED_GAIN = 10.0
LENGTH_GAIN = 1.0
LOCK_GAIN = 20.0


def _finite(name: str, value: float, low: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if low is not None and value < low:
        raise ValueError(f"{name} must be >= {low:g}, got {value!r}")
    return float(value)


@dataclass(frozen=True)
class DrumParams:
    """The drum, its motor and brake. Defaults: a small tethered-drone winch."""

    radius: float = 0.1  # m
    inertia: float = 0.02  # kg m^2, drum and motor (the wound cable is added from the length)
    max_torque: float = 5.0  # N m, the motor's limit either way (50 N of line pull at r = 0.1 m)
    max_speed: float = 2.0  # m/s, the motor's line-speed limit
    brake_torque: float = 10.0  # N m, holding torque of the brake
    max_length: float = 100.0  # m, cable on the drum
    min_length: float = 0.5  # m, the shortest the winch reels in to
    viscous_drag: float = 0.002  # N m s/rad, bearings and free-spool drag

    def __post_init__(self) -> None:
        for name in ("radius", "inertia", "max_torque", "max_speed", "max_length", "min_length"):
            if _finite(f"DrumParams.{name}", getattr(self, name)) <= 0.0:
                raise ValueError(f"DrumParams.{name} must be > 0, got {getattr(self, name)!r}")
        _finite("DrumParams.brake_torque", self.brake_torque, 0.0)
        _finite("DrumParams.viscous_drag", self.viscous_drag, 0.0)
        if self.min_length >= self.max_length:
            raise ValueError(f"DrumParams.min_length ({self.min_length}) must be below max_length "
                             f"({self.max_length})")

    def inertia_at(self, density: float, deployed: float) -> float:
        """Drum inertia with the cable still on it (kg m^2): I + density r^2 (max_length - deployed)."""
        return self.inertia + density * self.radius**2 * max(self.max_length - deployed, 0.0)

    def kernel_terms(self, density: float, links: int, link_length: float, torque: float) -> np.ndarray:
        """The five numbers ReelingTether.step takes as `drum`: the inertia written as a + b l in the last
        link's length l, the radius, the motor torque (held over the step) and the drag."""
        fixed = (links - 1) * link_length
        wound = density * self.radius**2
        return np.array([self.inertia + wound * (self.max_length - fixed), wound, self.radius, float(torque),
                         self.viscous_drag])

    def energy(self, density: float, deployed: float, rate: float) -> float:
        """Kinetic energy of the drum and its wound cable (J)."""
        omega = rate / self.radius
        return 0.5 * self.inertia_at(density, deployed) * omega * omega


@dataclass(frozen=True)
class WinchCommand:
    """What the winch is told to do; `check_command` says whether a drum can."""

    mode: str = "tension"
    tension: float = 5.0  # N, tension mode
    rate: float = 0.0  # m/s, rate mode (positive pays out)
    length: float = 5.0  # m, length mode
    retract_rate: float = 0.5  # m/s, retract mode


def check_command(drum: DrumParams, command: WinchCommand) -> WinchCommand:
    """The command itself if this drum can carry it out; otherwise ValueError with the reason."""
    if command.mode not in MODES:
        raise ValueError(f"winch mode must be one of {MODES}, got {command.mode!r}")
    _finite("tension", command.tension, 0.0)
    if command.tension * drum.radius > drum.max_torque:
        raise ValueError(f"tension {command.tension:g} N needs {command.tension * drum.radius:g} N m, "
                         f"beyond the motor's {drum.max_torque:g} N m")
    if abs(_finite("rate", command.rate)) > drum.max_speed:
        raise ValueError(f"rate {command.rate:g} m/s is beyond the motor's {drum.max_speed:g} m/s")
    if not drum.min_length <= _finite("length", command.length) <= drum.max_length:
        raise ValueError(f"length {command.length:g} m is outside the drum's {drum.min_length:g} to "
                         f"{drum.max_length:g} m")
    if not 0.0 < _finite("retract_rate", command.retract_rate) <= drum.max_speed:
        raise ValueError(f"retract rate {command.retract_rate:g} m/s must be > 0 and within the motor's "
                         f"{drum.max_speed:g} m/s")
    return command


@dataclass(frozen=True)
class WinchOutput:
    """The controller's decision for one step."""

    torque: float  # N m on the drum, positive pays out
    mode: str  # the mode in effect (retract ends in lock; the cable's end locks)
    braking: bool  # the brake, not the motor, supplies the torque


def _speed_torque(drum: DrumParams, inertia: float, tension: float, rate: float, target: float) -> float:
    """Motor torque that holds the line speed at `target`: cancels the tension's and the drag's torque and
    closes the loop on speed; within the motor's limit."""
    target = min(max(target, -drum.max_speed), drum.max_speed)
    torque = -drum.radius * tension + drum.viscous_drag * rate / drum.radius \
        + inertia * SPEED_GAIN * (target - rate) / drum.radius
    return min(max(torque, -drum.max_torque), drum.max_torque)


def _lock_torque(drum: DrumParams, inertia: float, tension: float, rate: float) -> float:
    torque = -drum.radius * tension - inertia * LOCK_GAIN * rate / drum.radius
    return min(max(torque, -drum.brake_torque), drum.brake_torque)


def control(drum: DrumParams, command: WinchCommand, density: float, deployed: float, rate: float,
            tension: float) -> WinchOutput:
    """Motor (or brake) torque for the next step from the measured tension t_n (N), deployed length (m)
    and line speed (m/s). Pure: the same inputs give the same torque."""
    inertia = drum.inertia_at(density, deployed)
    mode = command.mode
    if mode == "retract" and deployed <= drum.min_length:
        mode = "lock"
    if mode in ("tension", "relax", "rate") and deployed >= drum.max_length and rate >= 0.0:
        mode = "lock"  # the end of the cable: nothing more to pay out
    if mode == "lock":
        return WinchOutput(_lock_torque(drum, inertia, tension, rate), mode, True)
    if mode == "relax":
        return WinchOutput(0.0, mode, False)
    if mode == "tension":
        if abs(rate) >= drum.max_speed:  # the motor's speed limit: hold the speed, let the tension go
            limit = math.copysign(drum.max_speed, rate)
            return WinchOutput(_speed_torque(drum, inertia, tension, rate, limit), mode, False)
        torque = -drum.radius * command.tension + drum.viscous_drag * rate / drum.radius \
            + TENSION_GAIN * drum.radius * (tension - command.tension)
        return WinchOutput(min(max(torque, -drum.max_torque), drum.max_torque), mode, False)
    if mode == "rate":
        target = command.rate
    elif mode == "length":
        target = LENGTH_GAIN * (command.length - deployed)
    else:  # retract
        target = -command.retract_rate
    return WinchOutput(_speed_torque(drum, inertia, tension, rate, target), mode, False)


def step(tether: ReelingTether, drum: DrumParams, command: WinchCommand, s: State, dt: float,
         thrust: float = 0.0, moment: np.ndarray | None = None) -> tuple[State, WinchOutput, float]:
    """One step of the tether with the winch in the loop: measure t_n, decide the torque, step with
    the drum turned by tension and torque. Returns the new state, the decision and the tension it used.
    """
    density, L = tether.reel.linear_density, tether.reel.link_length
    deployed = tether.deployed_length(s)
    track = tether.anchor_track(s, dt)  # a moving base's anchor, at s.time first: read once for both
    idle = drum.kernel_terms(density, s.links, L, 0.0)
    anchor = None if track is None else track[0]
    tension = tether.tension(s, thrust, moment, drum=idle, anchor=anchor)  # read before the motor acts
    decision = control(drum, command, density, deployed, s.reel_rate, tension)
    terms = drum.kernel_terms(density, s.links, L, decision.torque)
    return tether.step(s, dt, thrust, moment, drum=terms, track=track), decision, tension

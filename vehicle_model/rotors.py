"""Rotors: frame geometry (the one home of it), motor lag, saturation, and the body wrench.

A motor command u in [0, 1] is the normalised rotor speed the ESC is asked for (as in PX4's SITL
motor models); thrust grows with speed squared, T = max_thrust * speed^2, and the rotor's drag
torque is torque_coefficient * T, opposing its spin. Motor numbering follows PX4's airframe
reference: quad-X 1 front-right CCW, 2 rear-left CCW, 3 front-left CW, 4 rear-right CW.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numba import njit

CCW = 1.0  # spin direction seen from above; its reaction torque on the body is +z (FRD)
CW = -1.0


@dataclass(frozen=True)
class Frame:
    """Where the rotors are (body FRD, m) and which way each spins (CCW +1, CW -1)."""

    name: str
    positions: np.ndarray  # (k, 2): x forward, y right
    spin: np.ndarray  # (k,)

    @property
    def count(self) -> int:
        return len(self.spin)


def _ring(arm_length: float, angles_deg: list[float], spins: list[float], name: str) -> Frame:
    angles = np.radians(angles_deg)
    positions = arm_length * np.column_stack([np.cos(angles), np.sin(angles)])
    return Frame(name=name, positions=positions, spin=np.array(spins, dtype=float))


def quad_x(arm_length: float = 0.36) -> Frame:
    """PX4 Quadrotor X: angles from forward, positive toward the right."""
    return _ring(arm_length, [45.0, -135.0, -45.0, 135.0], [CCW, CCW, CW, CW], "quad_x")


def octo_x(arm_length: float = 0.36) -> Frame:
    """PX4 Octorotor X (octa_x): alternating spin around the ring, opposite rotors spin alike."""
    return _ring(arm_length, [22.5, -157.5, 67.5, 157.5, -22.5, -112.5, -67.5, 112.5],
                 [CW, CW, CCW, CCW, CCW, CCW, CW, CW], "octo_x")  # PX4 octa_x: motor 1 front-right CW


FRAMES = {"quad_x": quad_x, "octo_x": octo_x}


def frame_by_name(name: str, arm_length: float, positions: np.ndarray | None = None) -> Frame:
    """The named layout (its motor order and spins); `positions` (k, 2) in body FRD (m) places the
    rotors where an asymmetric airframe has them (PX4's iris), instead of on one ring of arm_length."""
    if name not in FRAMES:
        raise ValueError(f"frame must be one of {sorted(FRAMES)}, got {name!r}")
    frame = FRAMES[name](arm_length)
    if positions is None or len(positions) == 0:
        return frame
    positions = np.array(positions, dtype=float)
    if positions.shape != (frame.count, 2) or not np.all(np.isfinite(positions)):
        raise ValueError(f"rotor positions for {name} must be {frame.count} finite (x, y) pairs")
    ring = np.arctan2(frame.positions[:, 1], frame.positions[:, 0])
    given = np.arctan2(positions[:, 1], positions[:, 0])
    if np.any(np.abs((given - ring + np.pi) % (2 * np.pi) - np.pi) > np.radians(40.0)):
        raise ValueError(f"rotor positions must follow {name}'s motor order (PX4's: motor 1 front right)")
    return Frame(name=name, positions=positions, spin=frame.spin)


@dataclass(frozen=True)
class RotorParams:
    """Per-motor characteristics, the same for every motor of the frame."""

    max_thrust: float = 12.0  # N per motor at command 1 (thrust-to-weight about 2 on Table 1's quad)
    torque_coefficient: float = 0.016  # m: drag torque (N m) per newton of thrust
    time_constant: float = 0.03  # s, first-order lag of rotor speed behind the command (spinning up)
    health: np.ndarray | None = None  # (k,) thrust multipliers, 1 healthy, 0 failed; None all healthy
    time_constant_down: float | None = None  # s, lag slowing down (Gazebo's timeConstantDown); None: same

    def __post_init__(self) -> None:
        for name in ("max_thrust", "torque_coefficient", "time_constant"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ValueError(f"RotorParams.{name} must be > 0, got {value!r}")
        down = self.time_constant_down
        if down is not None and not (math.isfinite(down) and down > 0.0):
            raise ValueError(f"RotorParams.time_constant_down must be > 0, got {down!r}")


def allocation_matrix(frame: Frame, torque_coefficient: float) -> np.ndarray:
    """(4, k) map from per-motor thrusts (N) to [f, Mx, My, Mz] (N, N m, body FRD).

    A rotor at (x, y) pushing -T along body z gives the moment (x, y, 0) x (0, 0, -T) = (-y T, x T, 0).
    """
    x, y = frame.positions[:, 0], frame.positions[:, 1]
    return np.vstack([np.ones(frame.count), -y, x, torque_coefficient * frame.spin])


@dataclass
class Rotors:
    """The rotor set of one vehicle: commands in, body wrench out. Holds the rotor speeds (its state)."""

    frame: Frame
    params: RotorParams = field(default_factory=RotorParams)
    speeds: np.ndarray = field(init=False)  # normalised 0..1

    def __post_init__(self) -> None:
        self.speeds = np.zeros(self.frame.count)
        self._lag_dt = math.nan  # the dt that _lag_alpha was computed for
        self._lag_alpha = 0.0
        self._lag_alpha_down: float | None = None
        self._allocation = allocation_matrix(self.frame, self.params.torque_coefficient)
        self._health = np.ones(self.frame.count) if self.params.health is None \
            else np.array(self.params.health, dtype=float)

    def set_health(self, motor: int, factor: float) -> None:
        """Scale one motor's thrust (0 = failed). Motors are numbered from 0 here."""
        if not 0 <= motor < self.frame.count:
            raise ValueError(f"motor index must be 0..{self.frame.count - 1}, got {motor}")
        self._health[motor] = min(max(float(factor), 0.0), 1.0)

    @property
    def health(self) -> np.ndarray:
        return self._health.copy()

    def lag(self, dt: float) -> tuple[float, float]:
        """The lag's per-step gains (spinning up, slowing down; NaN: the same) for steps of dt."""
        if dt != self._lag_dt:
            self._lag_dt = dt
            self._lag_alpha = 1.0 - math.exp(-dt / self.params.time_constant)
            down = self.params.time_constant_down
            self._lag_alpha_down = None if down is None else 1.0 - math.exp(-dt / down)
        return self._lag_alpha, math.nan if self._lag_alpha_down is None else self._lag_alpha_down

    def step(self, commands: np.ndarray, dt: float) -> None:
        """Advance the rotor speeds by dt toward the commands (exact first-order lag).

        Commands outside 0..1 saturate; NaN is treated as 0 (a stopped motor).
        """
        alpha, alpha_down = self.lag(dt)
        self.speeds = lagged_speeds(np.asarray(commands, dtype=float), self.speeds, alpha, alpha_down)

    def thrusts(self) -> np.ndarray:
        """Per-motor thrust (N)."""
        return self.params.max_thrust * self._health * self.speeds**2

    def wrench(self) -> tuple[float, np.ndarray]:
        """Total thrust f (N) and body moment M (N m, FRD) from the current rotor speeds."""
        w = rotor_wrench(self.speeds, self.params.max_thrust, self._health, self._allocation)
        return float(w[0]), w[1:4].copy()

    def kernel_arguments(self) -> tuple[float, np.ndarray, np.ndarray]:
        """(max thrust, health, allocation matrix): what the compiled frame step needs besides speeds."""
        return self.params.max_thrust, self._health, self._allocation


# The rotor model as compiled functions: Rotors calls them, and so does the frame step that runs a
# sensor frame's RK4 steps in one call (vehicle_model.dynamics.rk4_frame), so the two cannot differ.
@njit(cache=True)
def lagged_speeds(commands, speeds, alpha, alpha_down):
    """New rotor speeds one step of the lag on: u = clip(command, 0, 1) (NaN: 0), s + a (u - s), with
    `alpha_down` (NaN: alpha) when slowing down."""
    out = np.empty(speeds.shape[0])
    for i in range(speeds.shape[0]):
        u = commands[i]
        u = u if u > 0.0 else 0.0  # NaN is not > 0: a stopped motor
        u = u if u < 1.0 else 1.0
        change = u - speeds[i]
        gain = alpha if (change > 0.0 or alpha_down != alpha_down) else alpha_down
        out[i] = speeds[i] + gain * change
    return out


@njit(cache=True)
def rotor_wrench(speeds, max_thrust, health, allocation):
    """[f, Mx, My, Mz] from the rotor speeds: allocation @ (max_thrust health speed^2).

    The product is a plain loop, not BLAS: a 4 x n gemv costs less than the call into BLAS, and a
    kernel that calls BLAS makes every process that loads it import scipy.linalg (0.2 s).
    """
    rotors = speeds.shape[0]
    thrusts = np.empty(rotors)
    for i in range(rotors):
        thrusts[i] = max_thrust * health[i] * (speeds[i] * speeds[i])
    out = np.empty(allocation.shape[0])
    for row in range(allocation.shape[0]):
        acc = 0.0
        for i in range(rotors):
            acc += allocation[row, i] * thrusts[i]
        out[row] = acc
    return out


def commands_for_thrusts(thrusts: np.ndarray, max_thrust: float) -> np.ndarray:
    """The steady-state commands that produce the given per-motor thrusts (inverse of T = Tmax u^2)."""
    return np.sqrt(np.clip(np.asarray(thrusts, dtype=float) / max_thrust, 0.0, 1.0))

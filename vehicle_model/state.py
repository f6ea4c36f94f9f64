"""The state of the tethered multicopter: explicit arrays, one field per physical quantity."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(eq=False, slots=True)
class State:
    """Vehicle and tether state. Frames: NED (inertial), FRD (body).

    position, velocity: vehicle centre of mass in NED (m, m/s).
    attitude: rotation matrix R, body FRD to NED.
    body_rates: angular velocity Omega in body axes (rad/s).
    link_directions: row i is q_{i+1}, the unit vector from node i to node i+1 (NED).
    link_rates: row i is w_{i+1}, the link's angular velocity in NED, perpendicular to q.
    time: simulation time (s); `TetheredMulticopter.step` advances it.
    """

    position: np.ndarray
    velocity: np.ndarray
    attitude: np.ndarray
    body_rates: np.ndarray
    link_directions: np.ndarray
    link_rates: np.ndarray
    time: float = 0.0

    def __post_init__(self) -> None:
        self.position = _as_array("position", self.position, (3,))
        self.velocity = _as_array("velocity", self.velocity, (3,))
        self.attitude = _as_array("attitude", self.attitude, (3, 3))
        self.body_rates = _as_array("body_rates", self.body_rates, (3,))
        q = np.array(self.link_directions, dtype=float).reshape(-1, 3) if np.size(self.link_directions) \
            else np.zeros((0, 3))
        self.link_directions = _as_array("link_directions", q, (q.shape[0], 3))
        self.link_rates = _as_array("link_rates", self.link_rates, (q.shape[0], 3))
        self.time = float(self.time)

    @property
    def links(self) -> int:
        return int(self.link_directions.shape[0])

    def copy(self) -> State:
        return State(self.position.copy(), self.velocity.copy(), self.attitude.copy(),
                     self.body_rates.copy(), self.link_directions.copy(), self.link_rates.copy(), self.time)

    @classmethod
    def _trusted(cls, position, velocity, attitude, body_rates, link_directions, link_rates,
                 time: float) -> State:
        """Build a State from arrays the integrator produced, skipping validation (hot path)."""
        s = object.__new__(cls)
        s.position = position
        s.velocity = velocity
        s.attitude = attitude
        s.body_rates = body_rates
        s.link_directions = link_directions
        s.link_rates = link_rates
        s.time = time
        return s


def _as_array(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"State.{name} must be numeric with shape {shape}: {exc}") from None
    if array.size == 0 and int(np.prod(shape)) == 0:
        return np.zeros(shape)
    if array.shape != shape:
        raise ValueError(f"State.{name} must have shape {shape}, got {array.shape}")
    return array

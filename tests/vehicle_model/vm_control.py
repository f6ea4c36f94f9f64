"""A plain PD hover hold with ideal state feedback, for the physics tests (not the autopilot's).

Position PD to a thrust vector, then attitude PD on SO(3) (the geometric error of Lee, Leok and
McClamroch) to a body moment. It knows the total mass, so in steady hover it carries the tether's
weight; that is all the paper's "PD controller" needs to be for Figures 3 and 4.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

E3 = np.array([0.0, 0.0, 1.0])


def vee(S: np.ndarray) -> np.ndarray:
    """Inverse of the hat map."""
    return np.array([S[2, 1], S[0, 2], S[1, 0]])


@dataclass
class HoverPD:
    """Holds `target` (NED, m) with heading north. Gains are per unit mass / per unit inertia."""

    total_mass: float
    inertia: np.ndarray
    gravity: float
    target: np.ndarray
    position_gain: float = 6.0  # 1/s^2
    velocity_gain: float = 4.0  # 1/s
    attitude_gain: float = 100.0  # 1/s^2
    rate_gain: float = 16.0  # 1/s

    def __call__(self, position: np.ndarray, velocity: np.ndarray, attitude: np.ndarray,
                 body_rates: np.ndarray) -> tuple[float, np.ndarray]:
        """Thrust (N) and body moment (N m) for the current vehicle state."""
        accel = -self.position_gain * (position - self.target) - self.velocity_gain * velocity
        # Thrust vector -f R e3 = m (a - g e3).
        thrust_vector = self.total_mass * (accel - self.gravity * E3)
        down = -thrust_vector / np.linalg.norm(thrust_vector)  # desired body z axis
        east = np.cross(down, np.array([1.0, 0.0, 0.0]))
        east /= np.linalg.norm(east)
        north = np.cross(east, down)
        desired = np.column_stack([north, east, down])
        thrust = float(-thrust_vector @ attitude[:, 2])
        error = 0.5 * vee(desired.T @ attitude - attitude.T @ desired)
        J = np.asarray(self.inertia)
        moment = J @ (-self.attitude_gain * error - self.rate_gain * body_rates) \
            + np.cross(body_rates, J @ body_rates)
        return thrust, moment

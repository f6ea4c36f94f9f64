"""The tether's pull on the vehicle, inferred without a tether sensor.

Newton for the vehicle: m a = thrust + m g e3 + F_ext, and the accelerometer measures the specific
force f = (thrust + F_ext) / m in body axes. With thrust = -T e3 in body axes, gravity cancels:

    F_ext (body) = m f + T e3,     F_ext (NED) = R (m f + T e3)

so the estimate needs no attitude accuracy for the gravity term. T is the thrust the motors deliver,
modelled from the commands through the motor lag (T = Tmax u^2 per motor). F_ext is the tether plus
air drag, dominated by the tether at hover. Two filtered outputs: the force itself (TET_FF_TAU),
published as telemetry and optionally fed forward, and a slow estimate of its downward part
(TET_HTE_TAU), the extra weight carried, which the position loop uses as its hover thrust.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot_bridge.control import clip
from autopilot_bridge.params import ParamTable
from autopilot_bridge.topics import TetherEstimate


class TetherObserver:
    def __init__(self, params: ParamTable) -> None:
        self.params = params
        self.motor_speeds = np.zeros(4)  # modelled normalised rotor speeds
        self.out = TetherEstimate()

    def reset(self) -> None:
        self.motor_speeds[:] = 0.0
        self.out = TetherEstimate()

    def delivered_thrust(self) -> float:
        """Modelled collective thrust (N) of the rotors now."""
        return float(self.params["MOT_THRUST_MAX"] * np.sum(self.motor_speeds**2))

    def update(
        self, dt: float, motor_commands: np.ndarray, specific_force: np.ndarray, R: np.ndarray, airborne: bool
    ) -> TetherEstimate:
        """Advance the motor model by dt with the commands just sent, then refresh the estimates."""
        p = self.params
        tau = p["MOT_TIME_CONST"]
        alpha = 1.0 if tau <= 0.0 else 1.0 - math.exp(-dt / tau)
        commands = np.array([clip(u, 0.0, 1.0) for u in motor_commands.tolist()])  # np.clip, cheaper at 4
        self.motor_speeds += alpha * (commands - self.motor_speeds)
        thrust = self.delivered_thrust()
        force_body = p["VEH_MASS"] * specific_force + np.array([0.0, 0.0, thrust])
        force_ned = R @ force_body
        out = self.out
        if not airborne:
            # On the ground the gear reaction dominates: publish nothing, keep the learnt weight.
            out.force_ned = np.zeros(3)
            out.valid = False
            return out
        a_ff = 1.0 - math.exp(-dt / p["TET_FF_TAU"])
        a_hte = 1.0 - math.exp(-dt / p["TET_HTE_TAU"])
        if not out.valid:
            out.force_ned = force_ned.copy()
            out.valid = True
        else:
            out.force_ned += a_ff * (force_ned - out.force_ned)
        out.weight_offset += a_hte * (force_ned[2] - out.weight_offset)
        return out

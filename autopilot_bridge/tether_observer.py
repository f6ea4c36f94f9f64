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
from numba import njit

from autopilot_bridge.params import ParamTable
from autopilot_bridge.topics import TetherEstimate
from mavlink_wire.numba_start import import_numba_arrays_without_scipy

import_numba_arrays_without_scipy()  # before this module's kernels load (mavlink_wire/numba_start.py)


class TetherObserver:
    def __init__(self, params: ParamTable) -> None:
        self.params = params
        self.motor_speeds = np.zeros(4)  # modelled normalised rotor speeds
        self.out = TetherEstimate()
        self._gains_key: tuple[float, int] | None = None
        self._gains_value = (0.0, 0.0, 0.0, 0.0, 0.0)

    def reset(self) -> None:
        self.motor_speeds[:] = 0.0
        self.out = TetherEstimate()

    def _gains(self, dt: float) -> tuple[float, float, float, float, float]:
        """(motor lag, force filter, weight filter gains for dt; max thrust, mass), kept while neither the
        sensor period nor the parameters change (three exponentials a sample otherwise)."""
        p = self.params
        key = (dt, p.version)
        if key != self._gains_key:
            tau = p["MOT_TIME_CONST"]
            self._gains_key = key
            self._gains_value = (
                1.0 if tau <= 0.0 else 1.0 - math.exp(-dt / tau),
                1.0 - math.exp(-dt / p["TET_FF_TAU"]),
                1.0 - math.exp(-dt / p["TET_HTE_TAU"]),
                p["MOT_THRUST_MAX"],
                p["VEH_MASS"],
            )
        return self._gains_value

    def delivered_thrust(self) -> float:
        """Modelled collective thrust (N) of the rotors now."""
        return float(self.params["MOT_THRUST_MAX"] * np.sum(self.motor_speeds**2))

    def update(
        self, dt: float, motor_commands: np.ndarray, specific_force: np.ndarray, R: np.ndarray, airborne: bool
    ) -> TetherEstimate:
        """Advance the motor model by dt with the commands just sent, then refresh the estimates."""
        alpha, a_ff, a_hte, thrust_max, mass = self._gains(dt)
        out = self.out
        if not airborne:
            # On the ground the gear reaction dominates: publish nothing, keep the learnt weight.
            _advance_motors(self.motor_speeds, motor_commands, alpha)
            out.force_ned = np.zeros(3)
            out.valid = False
            return out
        force_ned = out.force_ned.copy()  # a new array: a consumer may hold the last one
        out.weight_offset = _observe(
            self.motor_speeds, motor_commands, alpha, thrust_max, mass, specific_force,
            R, out.valid, a_ff, a_hte, force_ned, out.weight_offset,
        )
        out.force_ned, out.valid = force_ned, True
        return out


@njit(cache=True)
def _advance_motors(speeds, commands, alpha: float) -> None:
    """The first-order motor lag, commands clipped to [0, 1] (NaN passes, as np.clip)."""
    for i in range(speeds.shape[0]):
        u = commands[i]
        u = 0.0 if u < 0.0 else (1.0 if u > 1.0 else u)
        speeds[i] += alpha * (u - speeds[i])


@njit(cache=True)
def _observe(speeds, commands, alpha, thrust_max, mass, specific_force, R, valid, a_ff, a_hte, force_ned,
             weight_offset):
    """Motor lag, then F_ext = R (m f + T e3) filtered into force_ned (in place); returns the new weight
    offset (the slow filter of its downward part)."""
    _advance_motors(speeds, commands, alpha)
    total = 0.0
    for i in range(speeds.shape[0]):
        total += speeds[i] * speeds[i]
    b0, b1 = mass * specific_force[0], mass * specific_force[1]
    b2 = mass * specific_force[2] + thrust_max * total
    for i in range(3):
        f = R[i, 0] * b0 + R[i, 1] * b1 + R[i, 2] * b2
        force_ned[i] = f if not valid else force_ned[i] + a_ff * (f - force_ned[i])
        if i == 2:
            weight_offset += a_hte * (f - weight_offset)
    return weight_offset

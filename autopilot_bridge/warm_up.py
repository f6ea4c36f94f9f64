"""Compile (or load from numba's cache) the autopilot's sensor-rate kernels before they are needed.

`python -m autopilot_bridge.warm_up` does it alone.

The estimator's filter steps, the position loop, the attitude law, the mixer and the tether observer
are compiled on first use: about 6 s of one core on a fresh install, a few tenths of a second from
the cache. The
autopilot warms them up before it connects, so the first sensor sample is not answered late, and
`make test` runs this once before the parallel pass, so that the autopilots its tests start do not
all compile the same kernels at once. Each call below uses the argument types of the flight path.
"""

from __future__ import annotations

import time

import numpy as np

from autopilot_bridge import control, estimator
from autopilot_bridge.estimator import AttitudeFilter, PositionFilter
from autopilot_bridge.params import ParamTable
from autopilot_bridge.tether_observer import TetherObserver
from autopilot_bridge.topics import Setpoint


def warm_up(params: ParamTable | None = None) -> None:
    params = params if params is not None else ParamTable()
    gains = control.Gains.from_params(params)
    level, zero = np.eye(3), np.zeros(3)
    control.attitude_commands(level, level, zero, np.array([0.0, 0.0, -20.0]), 0.1, gains)
    hold = Setpoint(position=np.zeros(3), velocity=np.zeros(3), yaw=0.0, max_horizontal_speed=5.0,
                    max_up_speed=3.0, max_down_speed=1.0)
    control.position_control(zero, zero, level, hold, zero, zero, 0.02, gains)
    accel, mag = np.array([0.0, 0.0, -9.8]), np.array([0.2, 0.0, 0.4])
    attitude = AttitudeFilter()
    attitude.update(0.004, zero, accel, mag, 9.8, 0.2, 0.1, 0.0, 0.0, zero)
    position = PositionFilter()
    position.reset(zero, zero)
    position.predict(0.004, zero, 0.35, 0.001)
    position.correct(0, zero, np.ones(3))
    position.correct(0, np.array([0.0]), np.array([1.0]), slice(2, 3))
    F, Q = position.transition(0.004, 0.35, 0.001)
    estimator._sensor_step(  # Estimator.update_imu's call, with its argument types
        level.copy(), zero.copy(), attitude.status, zero, accel, mag, True, 9.8, 0.2, 0.1, 0.0, 0.0, zero,
        0.004, position.x, position.P, F, Q, True, 10.0, float("nan"), 1.0,
        np.empty((3, 3)), np.empty(3), np.empty(3), np.empty(3), np.empty(3),
    )
    observer = TetherObserver(params)
    for airborne in (False, True):  # on the ground, then in the air
        observer.update(0.004, np.full(4, 0.5), accel, level, airborne)


def main() -> None:
    start = time.perf_counter()
    warm_up()
    print(f"autopilot kernels ready in {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()

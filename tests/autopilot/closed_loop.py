"""An in-process closed loop for unit tests: vehicle_model physics, ideal-ish sensors, the FlightStack.

No sockets: this checks the flight software's control and logic against the real dynamics, fast.
Sensors are synthesised from the true state with seeded noise, in the HIL_SENSOR conventions
(specific force in body FRD, gauss, hPa); GPS at 10 Hz.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot_bridge import geo
from autopilot_bridge.flight_stack import FlightStack
from autopilot_bridge.topics import GpsSample, ImuSample
from vehicle_model import Environment, TetheredMulticopter, TetherParams, VehicleParams, initial, rotors

HOME = (47.397742, 8.545594, 488.0)
MAG_NED = np.array([0.21, 0.01, 0.42])  # gauss
SENSOR_DT = 0.004
PHYSICS_DT = 0.001


def default_tether(links: int = 20) -> TetherParams:
    """The default tethered vehicle: 10 m, 0.3 kg, anchored 1 m north of the landing spot."""
    return TetherParams(
        links=links, node_mass=0.3 / links, link_length=10.0 / links, anchor=np.array([1.0, 0.0, 0.0])
    )


class Physics:
    """vehicle_model's tethered quad with rotors, and its sensors (seeded), stepped one frame at a time."""

    def __init__(
        self,
        tether: TetherParams | None = None,
        noise: float = 1.0,
        seed: int = 1,
        start_altitude: float | None = None,
    ) -> None:
        self.model = TetheredMulticopter(
            VehicleParams(), tether if tether is not None else default_tether(), Environment()
        )
        if start_altitude is None:
            self.state = initial.landed(self.model, (0.0, 0.0))
        else:
            self.state = initial.hanging(self.model, [0.0, 0.0, -start_altitude])
        self.rotors = rotors.Rotors(rotors.quad_x(0.36), rotors.RotorParams())
        self.rng = np.random.default_rng(seed)
        self.noise = noise
        self.time_usec = 1_000_000
        self.commands = np.zeros(4)
        self.accel_ned = np.zeros(3)
        self.steps = 0

    def imu(self) -> ImuSample:
        s = self.state
        R = s.attitude
        g = self.model.environment.gravity
        specific = R.T @ (self.accel_ned - np.array([0.0, 0.0, g]))
        n = self.noise
        altitude = HOME[2] - s.position[2]
        pressure = 1013.25 * (1.0 - altitude / 44330.77) ** (1.0 / 0.190263)
        return ImuSample(
            time_usec=self.time_usec,
            accel=specific + n * self.rng.normal(0.0, 0.05, 3),
            gyro=s.body_rates + n * self.rng.normal(0.0, 0.003, 3),
            mag=R.T @ MAG_NED + n * self.rng.normal(0.0, 0.002, 3),
            pressure_hpa=pressure + n * self.rng.normal(0.0, 0.01),
            fields_updated=8191,
        )

    def gps(self) -> GpsSample:
        s = self.state
        n = self.noise
        pos = s.position + n * self.rng.normal(0.0, [0.1, 0.1, 0.15])
        lat, lon, alt = geo.to_geodetic(pos[0], pos[1], pos[2], *HOME)
        return GpsSample(
            time_usec=self.time_usec,
            latitude_deg=lat,
            longitude_deg=lon,
            altitude_m=alt,
            velocity_ned=s.velocity + n * self.rng.normal(0.0, 0.05, 3),
            eph_m=0.3,
            epv_m=0.4,
            fix_type=3,
            satellites=12,
        )

    def advance(self, commands: np.ndarray) -> None:
        """One sensor period of physics with these motor commands."""
        self.commands = commands
        v0 = self.state.velocity.copy()
        for _ in range(round(SENSOR_DT / PHYSICS_DT)):
            self.rotors.step(self.commands, PHYSICS_DT)
            f, M = self.rotors.wrench()
            self.state = self.model.step(self.state, PHYSICS_DT, thrust=f, moment=M)
        self.accel_ned = (self.state.velocity - v0) / SENSOR_DT
        self.time_usec += round(SENSOR_DT * 1e6)
        self.steps += 1

    @property
    def altitude(self) -> float:
        return -self.state.position[2]


class ClosedLoop(Physics):
    """Physics plus a FlightStack: sensors to the stack, its commands back into the physics."""

    def __init__(self, stack: FlightStack | None = None, **physics) -> None:
        super().__init__(**physics)
        self.stack = stack if stack is not None else FlightStack()

    def step(self) -> None:
        if self.steps % 25 == 0:
            self.stack.on_gps(self.gps())
        self.advance(self.stack.on_imu(self.imu()))

    def run(self, seconds: float, until=None) -> bool:
        """Step for up to `seconds` of simulated time, or until `until(self)` is true (returns True then)."""
        for _ in range(math.ceil(seconds / SENSOR_DT)):
            self.step()
            if until is not None and self.steps % 5 == 0 and until(self):
                return True
        return until is None

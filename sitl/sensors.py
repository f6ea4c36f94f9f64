"""Sensor models: IMU, magnetometer, barometer (ISA) and GNSS, deterministic from one seed.

Each sensor draws from its own numpy Generator, spawned from one `np.random.SeedSequence(seed)`, so
turning one sensor's noise up or down never changes another's stream, and two runs with the same seed
and the same inputs give bit-identical samples. The physics-to-measurement maps are pure functions; the
small classes only carry what a real sensor carries from one sample to the next (biases, drifts, the
wandering GNSS error, the delay line). Frames: NED inertial, FRD body; SI units unless the field says.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
from numba import njit

from mavlink_wire.numba_start import import_numba_arrays_without_scipy
from sitl.config import BaroConfig, GpsConfig, ImuConfig, MagConfig
from sitl.geodesy import LocalFrame

import_numba_arrays_without_scipy()  # before this module's kernels load (mavlink_wire/numba_start.py)

# International Standard Atmosphere, troposphere (ICAO Doc 7488).
ISA_SEA_LEVEL_PRESSURE = 101325.0  # Pa
ISA_SEA_LEVEL_TEMPERATURE = 288.15  # K
ISA_LAPSE_RATE = 0.0065  # K/m
ISA_GRAVITY = 9.80665  # m/s^2, standard gravity
ISA_MOLAR_MASS = 0.0289644  # kg/mol, dry air
ISA_GAS_CONSTANT = 8.31446  # J/(mol K)
ISA_EXPONENT = ISA_GRAVITY * ISA_MOLAR_MASS / (ISA_GAS_CONSTANT * ISA_LAPSE_RATE)  # about 5.2559
KELVIN = 273.15

NO_FIX = 1  # GPS_FIX_TYPE_NO_FIX: a receiver that is there but has no solution
FIX_3D = 3

SENSOR_STREAMS = ("imu", "mag", "baro", "gps", "wind")  # one spawned child seed each, in this order


# ------------------------------------------------------------------------------------------ pure maps
def isa_pressure(altitude_m: float) -> float:
    """Static pressure (Pa) of the ISA troposphere at a geopotential altitude (m above mean sea level)."""
    return (
        ISA_SEA_LEVEL_PRESSURE
        * (1.0 - ISA_LAPSE_RATE * altitude_m / ISA_SEA_LEVEL_TEMPERATURE) ** ISA_EXPONENT
    )


def isa_temperature(altitude_m: float) -> float:
    """Air temperature (K) of the ISA troposphere at an altitude (m above mean sea level)."""
    return ISA_SEA_LEVEL_TEMPERATURE - ISA_LAPSE_RATE * altitude_m


def pressure_altitude(pressure_pa: float) -> float:
    """The ISA altitude (m) at which the static pressure is `pressure_pa`: the inverse of isa_pressure."""
    return (
        ISA_SEA_LEVEL_TEMPERATURE
        / ISA_LAPSE_RATE
        * (1.0 - (pressure_pa / ISA_SEA_LEVEL_PRESSURE) ** (1.0 / ISA_EXPONENT))
    )


def specific_force_body(attitude: np.ndarray, acceleration_ned: np.ndarray, gravity: float) -> np.ndarray:
    """What an accelerometer measures (m/s^2, body FRD): R^T (a - g e3); (0, 0, -g) at rest."""
    return attitude.T @ (acceleration_ned - np.array([0.0, 0.0, gravity]))


def frame_specific_force(attitude: np.ndarray, velocity_before: np.ndarray, velocity_after: np.ndarray,
                         frame_s: float, gravity: float) -> np.ndarray:
    """What an integrating (delta-velocity) IMU measures over a frame (m/s^2, body FRD): the frame's
    mean acceleration minus gravity, R^T ((v1 - v0) / T - g e3). Compiled: it runs every frame on the
    lockstep's serial path, where numpy's calls on 3-vectors cost more than the arithmetic."""
    out = np.empty(3)
    _frame_specific_force(attitude, velocity_before, velocity_after, frame_s, gravity, out)
    return out


def earth_field_ned(inclination_deg: float, declination_deg: float, strength_gauss: float) -> np.ndarray:
    """The geomagnetic field vector (gauss, NED) from its inclination, declination and strength."""
    inc, dec = math.radians(inclination_deg), math.radians(declination_deg)
    return strength_gauss * np.array(
        [math.cos(inc) * math.cos(dec), math.cos(inc) * math.sin(dec), math.sin(inc)]
    )


def spawn_generators(seed: int, instance: int = 0) -> dict[str, np.random.Generator]:
    """One independent Generator per sensor stream, all derived from `seed` (and a fleet's `instance`)."""
    entropy = seed if instance == 0 else [seed, instance]  # instance 0 keeps the single vehicle's noise
    children = np.random.SeedSequence(entropy).spawn(len(SENSOR_STREAMS))
    return {
        name: np.random.Generator(np.random.PCG64(child))
        for name, child in zip(SENSOR_STREAMS, children, strict=True)
    }


def derived_seed(seed: int, stream: str) -> int:
    """A 32-bit integer seed for a stream (e.g. the wind's turbulence phases), derived from `seed`."""
    children = np.random.SeedSequence(seed).spawn(len(SENSOR_STREAMS))
    return int(children[SENSOR_STREAMS.index(stream)].generate_state(1)[0])


# ------------------------------------------------------------------------------------------ samples
@dataclass(frozen=True)
class ImuSample:
    accel: np.ndarray  # m/s^2, specific force, body FRD
    gyro: np.ndarray  # rad/s, body FRD


@dataclass(frozen=True)
class BaroSample:
    pressure_hpa: float
    altitude_m: float  # pressure altitude (m, ISA) of the measured pressure
    temperature_c: float


@dataclass(frozen=True)
class GpsFix:
    """One receiver output. Without a fix the position fields mean nothing (HIL_GPS sends 'unknown')."""

    latitude_deg: float
    longitude_deg: float
    altitude_m: float  # MSL
    velocity_ned: tuple[float, float, float]  # m/s
    fix_type: int  # NO_FIX (1) or FIX_3D (3), as GPS_FIX_TYPE
    satellites: int
    eph_m: float
    epv_m: float


# ------------------------------------------------------------------------------------------ models
class Imu:
    """Accelerometer and gyroscope sampled once per frame.

    Discrete white noise is the density times sqrt(sample rate); the bias walks by the random-walk
    density times sqrt(dt) per sample; vibration is white noise scaled by the rotors' mean speed^2,
    which is what an unbalanced propeller's force grows with.
    """

    def __init__(
        self, params: ImuConfig, rng: np.random.Generator, sample_rate_hz: float, noise_free: bool
    ) -> None:
        self.noise_free = noise_free
        self._rng = rng
        dt = 1.0 / sample_rate_hz
        root_rate = math.sqrt(sample_rate_hz)
        self._sigma = np.array(
            [params.accel_noise_density * root_rate] * 3 + [params.gyro_noise_density * root_rate] * 3
        )
        self._walk = np.array(
            [params.accel_bias_random_walk * math.sqrt(dt)] * 3
            + [params.gyro_bias_random_walk * math.sqrt(dt)] * 3
        )
        self._vibration = np.array([params.accel_vibration] * 3 + [params.gyro_vibration] * 3)
        initial = np.array([params.accel_initial_bias] * 3 + [params.gyro_initial_bias] * 3)
        self.bias = np.zeros(6) if noise_free else initial * rng.standard_normal(6)

    def sample(self, specific_force: np.ndarray, body_rates: np.ndarray, rotor_load: float) -> ImuSample:
        """One sample from the true specific force (body), body rates and mean rotor speed^2 (0..1)."""
        if self.noise_free:
            return ImuSample(specific_force.copy(), body_rates.copy())
        bias, accel, gyro = np.empty(6), np.empty(3), np.empty(3)
        _imu_sample(self.bias, self._walk, self._sigma, self._vibration, float(rotor_load),
                    self._rng.standard_normal(18), specific_force, body_rates, bias, accel, gyro)
        self.bias = bias
        return ImuSample(accel, gyro)


class Magnetometer:
    """The Earth's field at home seen in the body frame, plus white noise (no hard/soft iron)."""

    def __init__(self, params: MagConfig, rng: np.random.Generator, noise_free: bool) -> None:
        self.field_ned = earth_field_ned(
            params.inclination_deg, params.declination_deg, params.strength_gauss
        )
        self._sigma = 0.0 if noise_free else params.noise
        self._rng = rng

    def sample(self, attitude: np.ndarray) -> np.ndarray:
        """Field in body FRD (gauss)."""
        body = np.empty(3)
        draw = _NO_DRAW if self._sigma == 0.0 else self._rng.standard_normal(3)
        _field_in_body(attitude, self.field_ned, self._sigma, draw, body)
        return body


class Barometer:
    """ISA pressure at the vehicle's altitude, plus white noise and a random-walk offset (drift)."""

    def __init__(
        self, params: BaroConfig, rng: np.random.Generator, sample_rate_hz: float, noise_free: bool
    ) -> None:
        self._noise = 0.0 if noise_free else params.noise_pa
        self._walk = 0.0 if noise_free else params.drift_pa_per_sqrt_s / math.sqrt(sample_rate_hz)
        self._temperature_offset = params.temperature_offset_c
        self._rng = rng
        self.offset_pa = 0.0

    def sample(self, altitude_msl_m: float) -> BaroSample:
        pressure = isa_pressure(altitude_msl_m)
        if self._noise != 0.0 or self._walk != 0.0:
            draw = self._rng.standard_normal(2)
            self.offset_pa += self._walk * float(draw[1])
            pressure += self.offset_pa + self._noise * float(draw[0])
        temperature = isa_temperature(altitude_msl_m) - KELVIN + self._temperature_offset
        return BaroSample(pressure / 100.0, pressure_altitude(pressure), temperature)


class Gps:
    """A GNSS receiver: truth plus white noise plus a Gauss-Markov wander, delayed, with outages.

    The wandering error is first-order Gauss-Markov (steady-state RMS `*_wander_m`, correlation time
    `wander_time_s`), the usual model of slowly changing satellite geometry and atmosphere. The delay
    line keeps truth per frame and hands out the sample `delay_s` old. During an outage (scheduled in
    the configuration or commanded as a fault) the receiver reports no fix.
    """

    def __init__(
        self,
        params: GpsConfig,
        rng: np.random.Generator,
        frame: LocalFrame,
        sample_rate_hz: float,
        frame_rate_hz: float,
        noise_free: bool,
    ) -> None:
        self.params = params
        self._frame = frame
        self._rng = rng
        self.noise_free = noise_free
        dt = 1.0 / sample_rate_hz
        self._decay = math.exp(-dt / params.wander_time_s)
        keep = math.sqrt(1.0 - self._decay**2)
        self._wander_step = np.array(
            [params.horizontal_wander_m * keep] * 2 + [params.vertical_wander_m * keep]
        )
        self._white = np.array([params.horizontal_noise_m] * 2 + [params.vertical_noise_m])
        self._velocity_sigma = params.velocity_noise_m_s
        wander0 = np.array([params.horizontal_wander_m] * 2 + [params.vertical_wander_m])
        self.wander = np.zeros(3) if noise_free else wander0 * rng.standard_normal(3)
        self.delay_frames = round(params.delay_s * frame_rate_hz)
        self._history: deque[tuple[np.ndarray, np.ndarray]] = deque(maxlen=self.delay_frames + 1)
        self.forced_outage_until: float | None = None  # simulation time (s); math.inf: until restored

    def record(self, position_ned: np.ndarray, velocity_ned: np.ndarray) -> None:
        """Feed the delay line with this frame's truth (cheap; call every frame when delay_frames > 0)."""
        self._history.append((position_ned.copy(), velocity_ned.copy()))

    def in_outage(self, time_s: float) -> bool:
        p = self.params
        scheduled = (
            p.outage_duration_s > 0.0 and p.outage_start_s <= time_s < p.outage_start_s + p.outage_duration_s
        )
        forced = self.forced_outage_until is not None and time_s < self.forced_outage_until
        return scheduled or forced

    def sample(self, time_s: float, position_ned: np.ndarray, velocity_ned: np.ndarray) -> GpsFix:
        """The fix at time_s; `position_ned`/`velocity_ned` are now (used unless a delay is configured)."""
        if self.delay_frames > 0 and self._history:
            position_ned, velocity_ned = self._history[0]
        if not self.noise_free:
            draw = self._rng.standard_normal(9)
            self.wander = self._decay * self.wander + self._wander_step * draw[0:3]
            position_ned = position_ned + self.wander + self._white * draw[3:6]
            velocity_ned = velocity_ned + self._velocity_sigma * draw[6:9]
        if self.in_outage(time_s):
            return GpsFix(
                math.nan, math.nan, math.nan, (math.nan, math.nan, math.nan), NO_FIX, 0, math.nan, math.nan
            )
        g = self._frame.to_geodetic(float(position_ned[0]), float(position_ned[1]), float(position_ned[2]))
        return GpsFix(
            g.latitude_deg,
            g.longitude_deg,
            g.altitude_m,
            (float(velocity_ned[0]), float(velocity_ned[1]), float(velocity_ned[2])),
            FIX_3D,
            self.params.satellites,
            self.params.eph_m,
            self.params.epv_m,
        )


# ------------------------------------------------------------------------------------------ kernels
# The per-frame arithmetic of the models above, compiled (no fast-math: IEEE in the order written,
# the order numpy's element-wise expressions had); the random draws stay numpy's, stream by stream.
_NO_DRAW = np.zeros(3)


@njit(cache=True)
def _frame_specific_force(R, velocity_before, velocity_after, frame_s, gravity, out) -> None:
    a0 = (velocity_after[0] - velocity_before[0]) / frame_s
    a1 = (velocity_after[1] - velocity_before[1]) / frame_s
    a2 = (velocity_after[2] - velocity_before[2]) / frame_s - gravity
    for i in range(3):
        out[i] = R[0, i] * a0 + R[1, i] * a1 + R[2, i] * a2


@njit(cache=True)
def _imu_sample(bias, walk, sigma, vibration, rotor_load, draw, specific_force, body_rates, new_bias, accel,
                gyro) -> None:
    """draw: 18 standard normals, white noise (0:6), vibration (6:12), bias walk (12:18); accelerometer
    then gyro in each."""
    for i in range(6):
        b = bias[i] + walk[i] * draw[12 + i]
        new_bias[i] = b
        error = b + sigma[i] * draw[i] + (vibration[i] * rotor_load) * draw[6 + i]
        if i < 3:
            accel[i] = specific_force[i] + error
        else:
            gyro[i - 3] = body_rates[i - 3] + error


@njit(cache=True)
def _field_in_body(R, field_ned, sigma, draw, out) -> None:
    for i in range(3):
        out[i] = R[0, i] * field_ned[0] + R[1, i] * field_ned[1] + R[2, i] * field_ned[2]
        if sigma != 0.0:
            out[i] += sigma * draw[i]

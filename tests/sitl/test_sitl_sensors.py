"""Sensor models: the ISA barometer against its tables, exact noise-free maps, seeded determinism,
noise levels that match the configured densities, GNSS delay and outage."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from sitl import sensors
from sitl.config import BaroConfig, GpsConfig, ImuConfig, MagConfig
from sitl.geodesy import Geodetic, LocalFrame


def test_isa_matches_the_standard_table():
    assert sensors.isa_pressure(0.0) == pytest.approx(101325.0)
    assert sensors.isa_temperature(0.0) == pytest.approx(288.15)
    assert sensors.isa_pressure(1000.0) == pytest.approx(89874.6, abs=1.0)
    assert sensors.isa_temperature(1000.0) == pytest.approx(281.65)
    assert sensors.isa_pressure(11000.0) == pytest.approx(22632.0, abs=5.0)  # the tropopause
    for altitude in (-300.0, 0.0, 488.0, 3000.0, 10000.0):
        assert sensors.pressure_altitude(sensors.isa_pressure(altitude)) == pytest.approx(altitude, abs=1e-6)


def test_specific_force_and_field():
    level = np.eye(3)
    assert sensors.specific_force_body(level, np.zeros(3), 9.796) == pytest.approx([0.0, 0.0, -9.796])
    free_fall = sensors.specific_force_body(level, np.array([0.0, 0.0, 9.796]), 9.796)
    assert free_fall == pytest.approx([0.0, 0.0, 0.0])
    assert sensors.earth_field_ned(90.0, 0.0, 0.5) == pytest.approx([0.0, 0.0, 0.5], abs=1e-12)
    assert sensors.earth_field_ned(0.0, 90.0, 0.5) == pytest.approx([0.0, 0.5, 0.0], abs=1e-12)


def test_noise_free_sensors_are_exact():
    gens = sensors.spawn_generators(1)
    imu = sensors.Imu(ImuConfig(), gens["imu"], 250.0, noise_free=True)
    f, w = np.array([0.1, -0.2, -9.7]), np.array([0.01, 0.02, -0.03])
    sample = imu.sample(f, w, rotor_load=1.0)
    assert np.array_equal(sample.accel, f) and np.array_equal(sample.gyro, w)
    yaw90 = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # body x points east
    mag = sensors.Magnetometer(
        MagConfig(inclination_deg=60.0, declination_deg=0.0, strength_gauss=0.5), gens["mag"], noise_free=True
    )
    # Field to the north and down; seen from a body facing east, north is body -y.
    assert mag.sample(yaw90) == pytest.approx([0.0, -0.25, 0.5 * math.sin(math.radians(60.0))], abs=1e-12)
    baro = sensors.Barometer(BaroConfig(), gens["baro"], 250.0, noise_free=True)
    b = baro.sample(488.12)
    assert b.altitude_m == pytest.approx(488.12, abs=1e-9)
    assert b.pressure_hpa == pytest.approx(sensors.isa_pressure(488.12) / 100.0)
    assert b.temperature_c == pytest.approx(sensors.isa_temperature(488.12) - 273.15)


def _imu_stream(seed: int, gps: GpsConfig | None = None, n: int = 50) -> np.ndarray:
    gens = sensors.spawn_generators(seed)
    imu = sensors.Imu(ImuConfig(), gens["imu"], 250.0, noise_free=False)
    g = sensors.Gps(
        gps or GpsConfig(), gens["gps"], LocalFrame(Geodetic(47.0, 8.0, 400.0)), 10.0, 250.0, False
    )
    out = []
    for k in range(n):
        s = imu.sample(np.array([0.0, 0.0, -9.8]), np.zeros(3), rotor_load=0.5)
        if k % 25 == 0:
            g.sample(k * 0.004, np.zeros(3), np.zeros(3))
        out.append(np.concatenate([s.accel, s.gyro]))
    return np.array(out)


def test_same_seed_same_stream_and_streams_are_independent():
    a, b, c = _imu_stream(7), _imu_stream(7), _imu_stream(8)
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    # Another sensor's settings must not change the IMU's noise: each sensor has its own Generator.
    noisier_gps = _imu_stream(7, GpsConfig(horizontal_noise_m=5.0, vertical_noise_m=9.0))
    assert np.array_equal(a, noisier_gps)


def test_white_noise_matches_the_density_and_vibration_grows_with_rotor_speed():
    params = ImuConfig(
        accel_noise_density=0.004,
        accel_bias_random_walk=0.0,
        accel_initial_bias=0.0,
        gyro_noise_density=0.0003,
        gyro_bias_random_walk=0.0,
        gyro_initial_bias=0.0,
        accel_vibration=0.5,
        gyro_vibration=0.0,
    )
    imu = sensors.Imu(params, sensors.spawn_generators(2)["imu"], 250.0, noise_free=False)
    still = np.array([imu.sample(np.zeros(3), np.zeros(3), 0.0).accel for _ in range(20000)])
    expected = 0.004 * math.sqrt(250.0)
    assert np.std(still, axis=0) == pytest.approx([expected] * 3, rel=0.05)
    spinning = np.array([imu.sample(np.zeros(3), np.zeros(3), 1.0).accel for _ in range(20000)])
    assert np.std(spinning, axis=0) == pytest.approx([math.hypot(expected, 0.5)] * 3, rel=0.05)


def test_bias_random_walk_grows_like_the_square_root_of_time():
    params = ImuConfig(
        accel_noise_density=0.0,
        accel_bias_random_walk=0.01,
        accel_initial_bias=0.0,
        gyro_noise_density=0.0,
        gyro_bias_random_walk=0.0,
        gyro_initial_bias=0.0,
        accel_vibration=0.0,
        gyro_vibration=0.0,
    )
    finals = []
    for seed in range(200):
        imu = sensors.Imu(params, sensors.spawn_generators(seed)["imu"], 250.0, noise_free=False)
        for _ in range(250 * 4):  # 4 s
            sample = imu.sample(np.zeros(3), np.zeros(3), 0.0)
        finals.append(sample.accel[0])
    assert np.std(finals) == pytest.approx(0.01 * math.sqrt(4.0), rel=0.2)


def test_gps_outage_delay_and_fix():
    frame = LocalFrame(Geodetic(47.397742, 8.545594, 488.0))
    quiet = dataclasses.replace(GpsConfig(), delay_s=0.2, outage_start_s=5.0, outage_duration_s=1.0)
    gps = sensors.Gps(quiet, sensors.spawn_generators(0)["gps"], frame, 10.0, 250.0, noise_free=True)
    assert gps.delay_frames == 50
    for k in range(60):  # the vehicle moves north at 1 m per frame
        gps.record(np.array([float(k), 0.0, 0.0]), np.array([250.0, 0.0, 0.0]))
    fix = gps.sample(0.24, np.array([59.0, 0.0, 0.0]), np.zeros(3))
    assert fix.fix_type == sensors.FIX_3D and fix.satellites == quiet.satellites
    # The delay line hands out the position 50 frames (0.2 s) old: frame 9 of 0..59.
    assert frame.to_ned(fix.latitude_deg, fix.longitude_deg, fix.altitude_m)[0] == pytest.approx(
        9.0, abs=1e-6
    )
    assert gps.sample(5.5, np.zeros(3), np.zeros(3)).fix_type == sensors.NO_FIX
    assert gps.sample(6.0, np.zeros(3), np.zeros(3)).fix_type == sensors.FIX_3D
    gps.forced_outage_until = math.inf
    lost = gps.sample(7.0, np.zeros(3), np.zeros(3))
    assert lost.fix_type == sensors.NO_FIX and lost.satellites == 0


def test_the_compiled_sensor_arithmetic_is_the_numpy_formulation():
    """The IMU, magnetometer and frame specific force run compiled; from the same seeded draws they
    give what the numpy expressions give: the IMU bit for bit (element-wise), the two rotations to
    round-off (numpy's matrix product may sum in another order)."""
    rng = np.random.default_rng(4)
    seed = 21
    imu = sensors.Imu(ImuConfig(), np.random.default_rng(seed), 250.0, noise_free=False)
    twin = np.random.default_rng(seed)
    twin.standard_normal(6)  # the initial bias's draw, taken in the constructor
    bias = imu.bias.copy()
    mag = sensors.Magnetometer(MagConfig(), np.random.default_rng(seed + 1), noise_free=False)
    mag_twin = np.random.default_rng(seed + 1)
    for _ in range(200):
        force, rates, load = rng.normal(0.0, 5.0, 3), rng.normal(0.0, 1.0, 3), float(rng.uniform())
        sample = imu.sample(force, rates, load)
        draw = twin.standard_normal(18)
        bias = bias + imu._walk * draw[12:18]
        error = bias + imu._sigma * draw[0:6] + (imu._vibration * load) * draw[6:12]
        assert np.array_equal(sample.accel, force + error[0:3])
        assert np.array_equal(sample.gyro, rates + error[3:6])
        assert np.array_equal(imu.bias, bias)
        q = rng.normal(size=4)
        R = _rotation(q / np.linalg.norm(q))
        want = R.T @ mag.field_ned + mag._sigma * mag_twin.standard_normal(3)
        assert np.allclose(mag.sample(R), want, rtol=0.0, atol=1e-15)
        v0, v1 = rng.normal(0.0, 3.0, 3), rng.normal(0.0, 3.0, 3)
        acceleration = (v1 - v0) / 0.004
        expected = sensors.specific_force_body(R, acceleration, 9.796)
        got = sensors.frame_specific_force(R, v0, v1, 0.004, 9.796)
        assert np.allclose(got, expected, rtol=1e-15, atol=1e-12)


def _rotation(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])

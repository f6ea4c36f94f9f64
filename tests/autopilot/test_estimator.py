"""The estimator converges on synthetic sensor data; truth mode follows HIL_STATE_QUATERNION."""

import math

import numpy as np
import pytest

from autopilot_bridge import geo
from autopilot_bridge.estimator import Estimator
from autopilot_bridge.params import ParamTable
from autopilot_bridge.rotation import from_euler, to_euler, to_quaternion
from autopilot_bridge.topics import GpsSample, ImuSample, TruthSample

REF = (47.397742, 8.545594, 488.0)
G = 9.796
DECL = math.radians(3.0)
FIELD = 0.48 * np.array(
    [
        math.cos(math.radians(63.3)) * math.cos(DECL),
        math.cos(math.radians(63.3)) * math.sin(DECL),
        math.sin(math.radians(63.3)),
    ]
)


def pressure(alt):
    return 1013.25 * (1.0 - alt / 44330.77) ** (1.0 / 0.190263)


def feed_static(est, R, position, seconds, rng, gyro_bias=None, t0=1_000_000):
    """A vehicle at rest with attitude R at `position` (NED from REF): noisy IMU at 250 Hz, GPS at 10 Hz."""
    gyro_bias = np.zeros(3) if gyro_bias is None else gyro_bias
    t = t0
    for k in range(int(seconds * 250)):
        accel = R.T @ np.array([0.0, 0.0, -G]) + rng.normal(0, 0.05, 3)
        est.update_imu(
            ImuSample(
                t,
                accel,
                gyro_bias + rng.normal(0, 0.003, 3),
                R.T @ FIELD + rng.normal(0, 0.002, 3),
                pressure(REF[2] - position[2]) + rng.normal(0, 0.01),
                8191,
            )
        )
        if k % 25 == 0:
            noisy = position + rng.normal(0, 0.1, 3)
            lat, lon, alt = geo.to_geodetic(*noisy, *REF)
            est.update_gps(GpsSample(t, lat, lon, alt, rng.normal(0, 0.05, 3), 0.5, 0.8, 3, 12))
        t += 4000
    return t


def test_attitude_converges_from_rest_including_heading_and_gyro_bias():
    rng = np.random.default_rng(3)
    est = Estimator(ParamTable())
    R = from_euler(0.15, -0.1, 1.2)
    bias = np.array([0.01, -0.008, 0.005])
    feed_static(est, R, np.zeros(3), 60.0, rng, gyro_bias=bias)
    e = est.estimate
    assert e.attitude_valid
    roll, pitch, yaw = to_euler(e.attitude)
    assert roll == pytest.approx(0.15, abs=0.01)
    assert pitch == pytest.approx(-0.1, abs=0.01)
    assert yaw == pytest.approx(1.2, abs=0.02)
    np.testing.assert_allclose(est.attitude.gyro_bias, bias, atol=0.003)


def feed_imu(est, seconds, t, gyro, accel=None, rng=None):
    """IMU samples at 250 Hz (level, still unless `gyro` says otherwise); returns the next time."""
    rng = np.random.default_rng(t) if rng is None else rng
    for k in range(round(seconds * 250)):
        rate = gyro(k * 0.004) if callable(gyro) else gyro
        force = np.array([0.0, 0.0, -G]) if accel is None else accel
        est.update_imu(
            ImuSample(t, force + rng.normal(0, 0.05, 3), rate + rng.normal(0, 0.005, 3), FIELD, 1000.0, 8191)
        )
        t += 4000
    return t


def test_the_start_up_alignment_calibrates_the_gyro_on_a_second_at_rest():
    """The first attitude waits for two half-second means of the gyro that agree; then the bias is their
    mean (not the slow integral's ~20 s), and the tilt is the mean accelerometer's (not one sample's)."""
    est = Estimator(ParamTable())
    bias = np.array([0.006, -0.006, 0.004])  # 3 sigma of the simulator's gyro_initial_bias
    rng = np.random.default_rng(8)
    t = feed_imu(est, 0.9, 1_000_000, bias, rng=rng)
    assert not est.attitude.initialised
    t = feed_imu(est, 0.2, t, bias, rng=rng)
    assert est.attitude.initialised and est.attitude.alignment.gyro_calibrated
    np.testing.assert_allclose(est.attitude.gyro_bias, bias, atol=0.001)  # 3 sigma of a 1 s mean
    roll, pitch, _ = to_euler(est.estimate.attitude)
    assert math.hypot(roll, pitch) < math.radians(0.05)  # one sample's noise is 0.3 deg
    assert est.notices == [(False, "Gyro calibrated at start-up")]


def test_a_shock_restarts_the_alignment_and_a_moving_vehicle_is_aligned_without_calibration():
    est = Estimator(ParamTable())
    t = feed_imu(est, 0.8, 1_000_000, np.zeros(3))
    t = feed_imu(est, 0.02, t, np.zeros(3), accel=np.array([0.0, 0.0, -2.0 * G]))  # a bump: start again
    t = feed_imu(est, 0.9, t, np.zeros(3))
    assert not est.attitude.initialised
    t = feed_imu(est, 0.2, t, np.zeros(3))
    assert est.attitude.initialised and est.attitude.alignment.gyro_calibrated

    def deck(s: float) -> np.ndarray:  # rolling +-3 deg at 0.2 Hz: the mean rate keeps changing
        return np.array([math.radians(3.0) * 2 * math.pi * 0.2 * math.cos(2 * math.pi * 0.2 * s), 0.0, 0.0])

    rolling = Estimator(ParamTable())
    t = feed_imu(rolling, 1.9, 1_000_000, deck)
    assert not rolling.attitude.initialised
    feed_imu(rolling, 0.2, t, lambda s: deck(s + 1.9))
    assert rolling.attitude.initialised and not rolling.attitude.alignment.gyro_calibrated
    assert rolling.attitude.alignment.attempts == 3
    np.testing.assert_allclose(rolling.attitude.gyro_bias, np.zeros(3), atol=1e-4)  # the integral's start
    assert rolling.notices == [(True, "Gyro calibration skipped: vehicle moving, bias learned in flight")]


def test_position_converges_to_gps_and_reports_health():
    rng = np.random.default_rng(4)
    est = Estimator(ParamTable())
    assert not est.health()["position"]
    t = feed_static(est, np.eye(3), np.zeros(3), 3.0, rng)  # origin is the first good fix
    t = feed_static(est, np.eye(3), np.zeros(3), 10.0, rng, t0=t)
    e = est.estimate
    assert est.health() == {"attitude": True, "position": True, "gps": True, "origin": True}
    assert np.linalg.norm(e.position) < 0.3
    assert np.linalg.norm(e.velocity) < 0.1


def test_gps_silence_makes_the_position_unhealthy():
    rng = np.random.default_rng(5)
    est = Estimator(ParamTable())
    t = feed_static(est, np.eye(3), np.zeros(3), 5.0, rng)
    assert est.health()["position"]
    for _ in range(int(1.5 * 250)):  # IMU only
        est.update_imu(ImuSample(t, np.array([0, 0, -G]), np.zeros(3), FIELD, pressure(REF[2]), 8191))
        t += 4000
    assert not est.health()["gps"] and not est.health()["position"]


def test_truth_mode_uses_hil_state_quaternion():
    table = ParamTable()
    table.set("EST_USE_TRUTH", 1)
    est = Estimator(table)
    R = from_euler(0.05, 0.02, -0.4)
    lat, lon, alt = geo.to_geodetic(0.0, 0.0, 0.0, *REF)
    est.update_truth(
        TruthSample(1000, to_quaternion(R), np.zeros(3), lat, lon, alt, np.zeros(3), np.zeros(3))
    )
    lat2, lon2, alt2 = geo.to_geodetic(2.0, -1.0, -3.0, *REF)
    est.update_truth(
        TruthSample(5000, to_quaternion(R), np.zeros(3), lat2, lon2, alt2, np.array([0.5, 0, 0]), np.zeros(3))
    )
    est.update_imu(ImuSample(5000, R.T @ np.array([0, 0, -G]), np.zeros(3), R.T @ FIELD, 1000.0, 8191))
    e = est.estimate
    np.testing.assert_allclose(e.attitude, R, atol=1e-9)
    np.testing.assert_allclose(e.position, [2.0, -1.0, -3.0], atol=1e-6)
    assert e.position_valid and e.velocity[0] == pytest.approx(0.5)


def test_time_running_backwards_resets_the_estimate():
    rng = np.random.default_rng(6)
    est = Estimator(ParamTable())
    feed_static(est, np.eye(3), np.zeros(3), 3.0, rng)
    assert est.estimate.origin_valid
    est.update_imu(ImuSample(1000, np.array([0, 0, -G]), np.zeros(3), FIELD, pressure(REF[2]), 8191))
    assert not est.estimate.origin_valid and not est.estimate.attitude_valid


def test_geodesy_round_trip_and_agreement_with_the_simulator_frame():
    from sitl.geodesy import Geodetic, LocalFrame

    frame = LocalFrame(Geodetic(*REF))
    g = frame.to_geodetic(7.0, -4.0, -9.0)
    n, e, d = geo.to_local(g.latitude_deg, g.longitude_deg, g.altitude_m, *REF)
    assert (n, e, d) == pytest.approx((7.0, -4.0, -9.0), abs=1e-3)
    back = geo.to_local(*geo.to_geodetic(3.0, 5.0, -2.0, *REF), *REF)
    assert back == pytest.approx((3.0, 5.0, -2.0), abs=1e-9)


def test_the_compiled_sensor_step_matches_the_filters_called_one_by_one():
    """update_imu runs both filters in one compiled call (`_sensor_step`); the same sample stream
    through AttitudeFilter.update, the rotation in numpy and PositionFilter.predict / correct one by
    one (the pieces it fuses) gives the same attitude, rates, acceleration and filter state to round-off,
    from the position filter's first step (the baro offset not yet set) on, across a renormalisation."""
    import copy

    from closed_loop import ClosedLoop

    cl = ClosedLoop()
    est = cl.stack.estimator
    while not est.position.initialised:  # alignment, then the first fix starts the position filter
        if cl.steps % 25 == 0:
            cl.stack.on_gps(cl.gps())
            if est.position.initialised:
                break
        cl.advance(cl.stack.on_imu(cl.imu()))
    assert math.isnan(est.baro_offset)
    attitude, position = copy.deepcopy(est.attitude), copy.deepcopy(est.position)
    cfg = est._settings()
    declination = est.model_declination if cfg.model_declination else cfg.declination  # from the fix
    assert declination is not None
    baro_offset = math.nan
    renormalised = 0
    for _ in range(400):  # 1.6 s: no GPS sample in between, so only update_imu moves the filters
        imu = cl.imu()
        if est.renormalise_counter == 249:  # this sample's update renormalises first
            attitude.renormalise()
            renormalised += 1
        rates = attitude.update(0.004, imu.gyro, imu.accel, imu.mag, cfg.gravity, cfg.w_acc, cfg.w_mag,
                                cfg.w_bias, declination, est.motion_accel)
        accel_ned = attitude.R @ imu.accel + np.array([0.0, 0.0, cfg.gravity])
        position.predict(0.004, accel_ned, cfg.accel_noise, cfg.bias_noise)
        baro_alt = geo.pressure_altitude(imu.pressure_hpa)
        if math.isnan(baro_offset):
            baro_offset = baro_alt + position.x[2, 0]
        position.correct(0, np.array([baro_offset - baro_alt]), np.array([cfg.baro_variance]), slice(2, 3))
        cl.advance(cl.stack.on_imu(imu))
        e = est.estimate
        assert np.allclose(e.attitude, attitude.R, rtol=0, atol=1e-12)
        assert np.allclose(e.body_rates, rates, rtol=0, atol=1e-12)
        assert np.allclose(e.acceleration, accel_ned, rtol=0, atol=1e-12)
        assert np.allclose(est.position.x, position.x, rtol=0, atol=1e-12)
        assert np.allclose(est.position.P, position.P, rtol=0, atol=1e-12)
        assert est.baro_offset == baro_offset
        assert np.array_equal(e.position, est.position.x[:, 0])  # the published state is the filter's
        assert np.array_equal(e.velocity, est.position.x[:, 1])
    assert renormalised >= 1
    assert est.estimate.time_usec == cl.time_usec - 4000

"""State estimation: attitude from gyro/accel/mag, position and velocity from GPS/baro/accel.

Attitude: a Mahony complementary filter on SO(3). The gyro is integrated; the accelerometer pulls
roll and pitch toward its gravity direction (trusted only when the specific force is near 1 g, so
manoeuvres do not tilt the estimate); the magnetometer corrects heading only, through the yaw axis
alone, so a disturbed field never tilts the vehicle; a slow integral learns the gyro bias. It starts
from a start-up alignment (StartupAlignment): the first attitude from averaged samples and the gyro
bias from the mean rate at rest.

Position: per NED axis a 3-state Kalman filter [position, velocity, accelerometer bias] driven by
the accelerometer rotated to NED, corrected by GPS position and velocity and by baro altitude. The
local origin (NED zero) is the first good GPS fix.

With EST_USE_TRUTH = 1 the simulator's HIL_STATE_QUATERNION replaces both, for comparisons.
No I/O here: samples in, a VehicleEstimate out. The per-sample filter steps are compiled (numba, no
fast-math), since they run at the sensor rate on the lockstep's serial path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from autopilot_bridge import declination as magnetic_model
from autopilot_bridge import geo, rotation
from autopilot_bridge.params import ParamTable
from autopilot_bridge.rotation import norm
from autopilot_bridge.topics import GpsSample, ImuSample, TruthSample, VehicleEstimate
from mavlink_wire.numba_start import import_numba_arrays_without_scipy

import_numba_arrays_without_scipy()  # before this module's kernels load (mavlink_wire/numba_start.py)

BARO_FIELDS = 512 | 2048 | 4096
MAG_FIELDS = 448
ATTITUDE_SETTLE_S = 1.0  # s of samples before the attitude estimate may be called converged
CONVERGED_TILT_ERROR = 0.05  # rad, accelerometer disagreement below which the attitude counts as settled
DIVERGED_TILT_ERROR = 0.5  # rad, disagreement (at about 1 g) that, held DIVERGED_TIME_S, unlatches it
DIVERGED_TIME_S = 2.0
MOTION_ACCEL_TAU = 0.15  # s, low-pass of the GPS-velocity derivative
MAX_GPS_EPH_FOR_ORIGIN = 5.0  # m
POSITION_VARIANCE_OK = 4.0  # m^2, horizontal position variance below which the position is usable
ALIGN_HALF_S = 0.5  # s, each of the two halves of the start-up alignment's window
STILL_RATE = math.radians(0.2)  # rad/s: the two halves' mean rates differ by less when standing still
ALIGN_ACCEL_TOLERANCE = 0.2  # of gravity: a specific force further from 1 g restarts the window
ALIGN_ATTEMPTS = 3  # windows compared before aligning without a gyro calibration (the vehicle moves)
_NO_VECTOR = np.zeros(3)  # the magnetometer argument of a step that does not use it
_NO_MATRIX = np.zeros((3, 3))  # the Kalman matrices of a step before the position filter starts


@dataclass(frozen=True)
class _Settings:
    """The estimator's parameters, as the sensor-rate step uses them."""

    gravity: float
    model_declination: bool  # EKF2_DECL_TYPE 1: the World Magnetic Model's declination once known
    declination: float  # rad, EKF2_MAG_DECL
    use_truth: bool
    gps_timeout: float
    w_acc: float
    w_mag: float
    w_bias: float
    accel_noise: float
    bias_noise: float
    baro_variance: float  # m^2


class StartupAlignment:
    """The first attitude and the gyro bias from a second of samples at rest.

    Why: one noisy accelerometer sample puts the first tilt ~0.4 deg off, and an uncalibrated gyro bias
    b leaves a tilt error of b / ATT_W_ACC while the slow integral learns it (~20 s); a steep field
    (inclination I) turns either into a heading error tan(I) times larger (3.8x at Reykjavik), and the
    bias integral takes up part of that heading transient as a yaw-rate bias: 3 deg of true yaw error
    in a hover there. ArduPilot calibrates its gyros at boot while two successive mean rates agree
    (AP_InertialSensor::init_gyro); PX4's EKF2 aligns its tilt on a low-passed accelerometer
    (Ekf::initialiseTilt). Here: two halves of ALIGN_HALF_S each; when their mean rates agree within
    STILL_RATE the mean rate is the bias and the mean accelerometer and magnetometer give the attitude.
    A vehicle that keeps moving (a rolling deck) is aligned after ALIGN_ATTEMPTS windows on its last
    half's means, with the bias left to the filter's integral. A constant rotation (a truck turning
    steadily at start-up) cannot be told from a bias, as for ArduPilot's calibration.
    """

    def __init__(self) -> None:
        self.attempts = 0
        self.gyro_calibrated = False
        self._halves: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []  # (gyro, accel, mag) means
        self._restart_half()

    def _restart_half(self) -> None:
        self._time = 0.0
        self._count = 0
        self._gyro = np.zeros(3)
        self._accel = np.zeros(3)
        self._mag = np.zeros(3)
        self._mag_count = 0

    def add(
        self, dt: float, gyro: np.ndarray, accel: np.ndarray, mag: np.ndarray | None, gravity: float
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Take one sample; returns (accelerometer, magnetometer, gyro bias) once aligned, else None."""
        if abs(norm(accel) - gravity) > ALIGN_ACCEL_TOLERANCE * gravity:
            self._halves.clear()  # a shock or free fall: not standing
            self._restart_half()
            return None
        self._time += dt
        self._count += 1
        self._gyro += gyro
        self._accel += accel
        if mag is not None:
            self._mag += mag
            self._mag_count += 1
        if self._time < ALIGN_HALF_S:
            return None
        half = (
            self._gyro / self._count,
            self._accel / self._count,
            self._mag / self._mag_count if self._mag_count else np.zeros(3),
        )
        self._restart_half()
        self._halves.append(half)
        if len(self._halves) < 2:
            return None
        (gyro_a, accel_a, mag_a), (gyro_b, accel_b, mag_b) = self._halves
        if norm(gyro_b - gyro_a) < STILL_RATE:
            self.gyro_calibrated = True
            return 0.5 * (accel_a + accel_b), 0.5 * (mag_a + mag_b), 0.5 * (gyro_a + gyro_b)
        self.attempts += 1
        if self.attempts >= ALIGN_ATTEMPTS:
            return accel_b, mag_b, np.zeros(3)
        del self._halves[0]
        return None


class AttitudeFilter:
    """Mahony filter. State: R (body -> NED) and the gyro bias (rad/s, body)."""

    def __init__(self) -> None:
        self.R = np.eye(3)
        self.gyro_bias = np.zeros(3)
        self.initialised = False
        # [tilt error (rad, last accelerometer disagreement), settled time (s of consecutive agreement
        # with the accelerometer), gross-disagreement time (s, with |accel| near 1 g), converged (1/0:
        # latched once settled, cleared only by a lasting gross disagreement)], kept by the kernel
        self.status = np.array([math.inf, 0.0, 0.0, 0.0])
        self._rates = np.zeros(3)
        self.alignment = StartupAlignment()

    @property
    def tilt_error(self) -> float:
        return float(self.status[0])

    @property
    def converged(self) -> bool:
        return bool(self.status[3])

    def reset(self) -> None:
        self.__init__()

    def align(
        self, dt: float, gyro: np.ndarray, accel: np.ndarray, mag: np.ndarray | None, gravity: float,
        declination: float,
    ) -> bool:
        """Feed the start-up alignment; True once the filter has its first attitude and gyro bias."""
        aligned = self.alignment.add(dt, gyro, accel, mag, gravity)
        if aligned is None:
            return False
        accel_mean, mag_mean, bias = aligned
        if not self.initialise(accel_mean, mag_mean, declination):
            return False
        self.gyro_bias[:] = bias
        return True

    def initialise(self, accel: np.ndarray, mag: np.ndarray, declination: float) -> bool:
        """Roll and pitch from the accelerometer, yaw from the tilt-compensated magnetometer."""
        if norm(accel) < 1.0:
            return False
        roll = math.atan2(-accel[1], -accel[2])
        pitch = math.atan2(accel[0], math.hypot(accel[1], accel[2]))
        tilt = rotation.from_euler(roll, pitch, 0.0)
        yaw = 0.0
        if norm(mag) > 1e-3:
            h = tilt @ mag
            yaw = math.atan2(-h[1], h[0]) + declination
        self.R = rotation.from_euler(roll, pitch, yaw)
        self.initialised = True
        return True

    def update(
        self,
        dt: float,
        gyro: np.ndarray,
        accel: np.ndarray,
        mag: np.ndarray | None,
        gravity: float,
        w_acc: float,
        w_mag: float,
        w_bias: float,
        declination: float,
        motion_accel_ned: np.ndarray,
    ) -> np.ndarray:
        """Advance by dt; returns the bias-corrected body rates (rad/s).

        `motion_accel_ned` is the vehicle's kinematic acceleration as far as it is known (from GPS
        velocity): the accelerometer then points along g e3 - a rather than along gravity alone, and
        subtracting it keeps accelerations from tilting the estimate (PX4's ATT_ACC_COMP).
        """
        use_mag = mag is not None and w_mag > 0.0
        R = np.empty((3, 3))
        _mahony_step(
            self.R, self.gyro_bias, self.status, self._rates, gyro, accel, mag if use_mag else _NO_VECTOR,
            use_mag, gravity, w_acc, w_mag, w_bias, declination, motion_accel_ned, dt, R,
        )
        self.R = R
        return self._rates.copy()

    def renormalise(self) -> None:
        self.R = rotation.orthonormalize(self.R)

    def rotate_heading(self, delta: float) -> None:
        """Turn the estimate about NED down by delta (rad): a yaw reset when the declination changes."""
        self.R = rotation.from_euler(0.0, 0.0, delta) @ self.R


class PositionFilter:
    """Three independent [p, v, accel bias] Kalman filters, one per NED axis, run side by side."""

    def __init__(self) -> None:
        self.x = np.zeros((3, 3))  # axis x (position, velocity, bias)
        self.P = np.tile(np.diag([100.0, 10.0, 0.1]), (3, 1, 1))
        self.initialised = False
        self._cached_key: tuple | None = None
        self._cached: tuple = ()

    def reset(self, position: np.ndarray, velocity: np.ndarray) -> None:
        self.x[:, 0] = position
        self.x[:, 1] = velocity
        self.x[:, 2] = 0.0
        self.P = np.tile(np.diag([1.0, 0.5, 0.05]), (3, 1, 1))
        self.initialised = True

    def predict(self, dt: float, accel_ned: np.ndarray, accel_noise: float, bias_noise: float) -> None:
        F, Q = self.transition(dt, accel_noise, bias_noise)
        _kalman_predict(self.x, self.P, F, Q, accel_ned, dt)

    def transition(self, dt: float, accel_noise: float, bias_noise: float) -> tuple:
        """F and Q for one step; the sensor period hardly ever changes, so they are kept."""
        key = (dt, accel_noise, bias_noise)
        if self._cached_key != key:
            F = np.array([[1.0, dt, -0.5 * dt * dt], [0.0, 1.0, -dt], [0.0, 0.0, 1.0]])
            G = np.array([0.5 * dt * dt, dt, 0.0])
            Q = np.outer(G, G) * accel_noise**2
            Q[2, 2] += bias_noise**2 * dt
            self._cached_key, self._cached = key, (F, Q)
        return self._cached

    def correct(
        self, state: int, measured: np.ndarray, variance: np.ndarray, axes: slice = slice(0, 3)
    ) -> np.ndarray:
        """Scalar update of one state (0 position, 1 velocity) on the chosen axes; returns innovations."""
        first, stop, _ = axes.indices(3)
        innovation = np.empty(stop - first)
        _kalman_correct(self.x, self.P, state, first, measured, variance, innovation)
        return innovation


class Estimator:
    """Fuses the HAL's samples into a VehicleEstimate, preallocated and updated in place."""

    def __init__(self, params: ParamTable) -> None:
        self.params = params
        self.attitude = AttitudeFilter()
        self.position = PositionFilter()
        self.estimate = VehicleEstimate()
        self.last_imu_usec = -1
        self.last_gps_usec = -1
        self.last_truth: TruthSample | None = None
        self.baro_offset = math.nan  # baro altitude at NED z = 0
        self.motion_accel = np.zeros(3)  # m/s^2 NED, low-passed derivative of the GPS velocity
        self._gps_velocity: tuple[int, np.ndarray] | None = None
        self.renormalise_counter = 0
        self.model_declination: float | None = None  # rad, from the World Magnetic Model at the origin
        self._settings_version = -1
        self._settings_cache: _Settings | None = None
        self.notices: list[tuple[bool, str]] = []  # (a warning?, text) for the ground station's STATUSTEXT

    def reset(self) -> None:
        """Forget everything: the simulator restarted or time ran backwards."""
        self.__init__(self.params)

    # ---- inputs -----------------------------------------------------------------------
    def _settings(self) -> _Settings:
        """The parameters the sensor-rate step reads, looked up again only when the table changed."""
        p = self.params
        if self._settings_version != p.version:
            self._settings_version = p.version
            self._settings_cache = _Settings(
                gravity=p["VEH_GRAVITY"],
                model_declination=p.get_int("EKF2_DECL_TYPE") == 1,
                declination=math.radians(p["EKF2_MAG_DECL"]),
                use_truth=p.get_int("EST_USE_TRUTH") == 1,
                gps_timeout=p["EST_GPS_TIMEOUT"],
                w_acc=p["ATT_W_ACC"],
                w_mag=p["ATT_W_MAG"],
                w_bias=p["ATT_W_GYRO_BIAS"],
                accel_noise=p["EKF2_ACC_NOISE"],
                bias_noise=p["EKF2_ACC_B_NOISE"],
                baro_variance=p["EKF2_BARO_NOISE"] ** 2,
            )
        return self._settings_cache

    def update_imu(self, imu: ImuSample) -> None:
        if self.last_imu_usec >= 0 and imu.time_usec <= self.last_imu_usec:
            self.reset()
        cfg = self._settings()
        dt = 0.004 if self.last_imu_usec < 0 else (imu.time_usec - self.last_imu_usec) * 1e-6
        dt = min(dt, 0.05)
        self.last_imu_usec = imu.time_usec
        e = self.estimate
        e.time_usec = imu.time_usec
        e.specific_force = imu.accel.copy()
        g = cfg.gravity
        declination = (
            self.model_declination
            if self.model_declination is not None and cfg.model_declination
            else cfg.declination
        )
        if cfg.use_truth and self.last_truth is not None:
            self._apply_truth(self.last_truth)
            accel_ned = e.attitude @ imu.accel
            accel_ned[2] += g
            e.acceleration = accel_ned
            return
        att = self.attitude
        mag = imu.mag if imu.fields_updated & MAG_FIELDS else None
        if self.last_gps_usec < 0 or (imu.time_usec - self.last_gps_usec) * 1e-6 > cfg.gps_timeout:
            self.motion_accel[:] = 0.0  # GPS silent: no acceleration to compensate
        if not att.initialised:
            if not att.align(dt, imu.gyro, imu.accel, mag, g, declination):
                return
            self.notices.append(
                (False, "Gyro calibrated at start-up")
                if att.alignment.gyro_calibrated
                else (True, "Gyro calibration skipped: vehicle moving, bias learned in flight")
            )
        self.renormalise_counter += 1
        if self.renormalise_counter >= 250:
            att.renormalise()
            self.renormalise_counter = 0
        pos = self.position
        F = Q = _NO_MATRIX
        baro_alt = math.nan  # no baro correction this sample
        if pos.initialised:
            F, Q = pos.transition(dt, cfg.accel_noise, cfg.bias_noise)
            if (
                imu.fields_updated & BARO_FIELDS == BARO_FIELDS
                and math.isfinite(imu.pressure_hpa)
                and imu.pressure_hpa > 0.0
            ):
                baro_alt = geo.pressure_altitude(imu.pressure_hpa)
        use_mag = mag is not None and cfg.w_mag > 0.0
        # both filters in one compiled call (each call from Python costs a few us on the serial path),
        # writing into new arrays made here (an array numba makes costs more to hand back)
        R, rates, acceleration = np.empty((3, 3)), np.empty(3), np.empty(3)
        position, velocity = np.empty(3), np.empty(3)
        finite, self.baro_offset = _sensor_step(
            att.R, att.gyro_bias, att.status, imu.gyro, imu.accel, mag if use_mag else _NO_VECTOR, use_mag,
            g, cfg.w_acc, cfg.w_mag, cfg.w_bias, declination, self.motion_accel, dt,
            pos.x, pos.P, F, Q, pos.initialised, baro_alt, self.baro_offset, cfg.baro_variance,
            R, rates, acceleration, position, velocity,
        )
        att.R, e.body_rates, e.acceleration = R, rates, acceleration
        e.attitude = R
        e.attitude_valid = att.converged
        if pos.initialised:
            self._publish_position(position, velocity, finite)

    def update_gps(self, gps: GpsSample) -> None:
        p = self.params
        if (
            gps.fix_type < 3
            or not geo.valid_coordinates(gps.latitude_deg, gps.longitude_deg)
            or not math.isfinite(gps.altitude_m)
        ):
            self._track_motion(gps.time_usec, None)  # no fix: stop compensating a stale acceleration
            return
        e = self.estimate
        if not e.origin_valid:
            if not (gps.eph_m <= MAX_GPS_EPH_FOR_ORIGIN) or not e.attitude_valid:
                return
            e.origin_lat_deg, e.origin_lon_deg, e.origin_alt_m = (
                gps.latitude_deg,
                gps.longitude_deg,
                gps.altitude_m,
            )
            e.origin_valid = True
            self._declination_from_model(gps)
        self.last_gps_usec = gps.time_usec
        if p.get_int("EST_USE_TRUTH") == 1:
            return
        ned = np.array(
            geo.to_local(
                gps.latitude_deg,
                gps.longitude_deg,
                gps.altitude_m,
                e.origin_lat_deg,
                e.origin_lon_deg,
                e.origin_alt_m,
            )
        )
        velocity = gps.velocity_ned if np.all(np.isfinite(gps.velocity_ned)) else None
        self._track_motion(gps.time_usec, velocity)
        pos = self.position
        if not pos.initialised:
            pos.reset(ned, velocity if velocity is not None else np.zeros(3))
            return
        eph = max(gps.eph_m if math.isfinite(gps.eph_m) else 1.0, p["EKF2_GPS_P_NOISE"])
        epv = max(gps.epv_m if math.isfinite(gps.epv_m) else 1.5, p["EKF2_GPS_P_NOISE"])
        pos.correct(0, ned, np.array([eph**2, eph**2, epv**2]))
        if velocity is not None:
            pos.correct(1, velocity, np.full(3, p["EKF2_GPS_V_NOISE"] ** 2))
        self._publish_position(*_position_outputs(pos.x))

    def _declination_from_model(self, gps: GpsSample) -> None:
        """At the origin, take the declination from the World Magnetic Model (EKF2_DECL_TYPE 1) and turn
        the heading estimate by the change, as PX4's EKF2 resets yaw when it learns the declination."""
        p = self.params
        if p.get_int("EKF2_DECL_TYPE") != 1:
            return
        value = magnetic_model.declination_deg(
            gps.latitude_deg, gps.longitude_deg, gps.altitude_m, gps.time_utc_usec
        )
        if value is None:
            return
        old = math.radians(p["EKF2_MAG_DECL"]) if self.model_declination is None else self.model_declination
        self.model_declination = math.radians(value)
        if self.attitude.initialised:
            self.attitude.rotate_heading(rotation.wrap_pi(self.model_declination - old))

    def _track_motion(self, time_usec: int, velocity: np.ndarray | None) -> None:
        """Differentiate GPS velocity for the attitude filter's acceleration compensation."""
        if velocity is None:
            self._gps_velocity = None
            self.motion_accel[:] = 0.0
            return
        if self._gps_velocity is not None:
            previous_usec, previous = self._gps_velocity
            dt = (time_usec - previous_usec) * 1e-6
            if 0.0 < dt < 0.5:
                alpha = 1.0 - math.exp(-dt / MOTION_ACCEL_TAU)
                self.motion_accel += alpha * ((velocity - previous) / dt - self.motion_accel)
        self._gps_velocity = (time_usec, velocity.copy())

    def update_truth(self, truth: TruthSample) -> None:
        self.last_truth = truth
        e = self.estimate
        if (
            self.params.get_int("EST_USE_TRUTH") == 1
            and not e.origin_valid
            and geo.valid_coordinates(truth.latitude_deg, truth.longitude_deg)
        ):
            e.origin_lat_deg, e.origin_lon_deg, e.origin_alt_m = (
                truth.latitude_deg,
                truth.longitude_deg,
                truth.altitude_m,
            )
            e.origin_valid = True

    # ---- outputs ----------------------------------------------------------------------
    def _publish_position(self, position: np.ndarray, velocity: np.ndarray, finite: bool) -> None:
        """The position filter's state as the estimate (new arrays, the filter's own stay private)."""
        e = self.estimate
        e.position = position
        e.velocity = velocity
        fresh = (
            self.last_gps_usec >= 0
            and (e.time_usec - self.last_gps_usec) * 1e-6 <= self._settings().gps_timeout
        )
        pos = self.position
        variance_ok = pos.P[0, 0, 0] + pos.P[1, 0, 0] < POSITION_VARIANCE_OK
        e.position_valid = pos.initialised and fresh and variance_ok and finite and e.attitude_valid

    def _apply_truth(self, truth: TruthSample) -> None:
        e = self.estimate
        e.attitude = rotation.from_quaternion(truth.quaternion)
        e.body_rates = truth.body_rates.copy()
        e.attitude_valid = True
        if e.origin_valid:
            e.position = np.array(
                geo.to_local(
                    truth.latitude_deg,
                    truth.longitude_deg,
                    truth.altitude_m,
                    e.origin_lat_deg,
                    e.origin_lon_deg,
                    e.origin_alt_m,
                )
            )
            e.velocity = truth.velocity_ned.copy()
            e.position_valid = True

    def health(self) -> dict[str, bool]:
        """Which parts of the estimate can be trusted now (for arming checks and SYS_STATUS)."""
        e = self.estimate
        gps_fresh = (
            self.last_gps_usec >= 0
            and (e.time_usec - self.last_gps_usec) * 1e-6 <= self.params["EST_GPS_TIMEOUT"]
        )
        return {
            "attitude": e.attitude_valid,
            "position": e.position_valid,
            "gps": gps_fresh,
            "origin": e.origin_valid,
        }


# ------------------------------------------------------------------ compiled kernels (sensor rate)
@njit(cache=True)
def _wrap_pi(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


@njit(cache=True)
def _mahony_step(R, bias, status, rates, gyro, accel, mag, use_mag, gravity, w_acc, w_mag, w_bias,
                 declination, motion_accel, dt, R_new) -> None:
    """One Mahony step: the new R into `R_new`; updates bias, status and rates (see AttitudeFilter) in
    place."""
    c0 = c1 = c2 = 0.0  # correction, body axes
    norm_a = math.sqrt(accel[0] * accel[0] + accel[1] * accel[1] + accel[2] * accel[2])
    r0, r1, r2 = -motion_accel[0], -motion_accel[1], gravity - motion_accel[2]
    norm_ref = math.sqrt(r0 * r0 + r1 * r1 + r2 * r2)
    r0, r1, r2 = r0 / norm_ref, r1 / norm_ref, r2 / norm_ref
    d0 = R[0, 0] * r0 + R[1, 0] * r1 + R[2, 0] * r2  # expected specific-force direction, R^T ref
    d1 = R[0, 1] * r0 + R[1, 1] * r1 + R[2, 1] * r2
    d2 = R[0, 2] * r0 + R[1, 2] * r1 + R[2, 2] * r2
    if norm_a > 1e-3:
        m0, m1, m2 = -accel[0] / norm_a, -accel[1] / norm_a, -accel[2] / norm_a
        t0, t1, t2 = m1 * d2 - m2 * d1, m2 * d0 - m0 * d2, m0 * d1 - m1 * d0
        status[0] = math.sqrt(t0 * t0 + t1 * t1 + t2 * t2)
        if abs(norm_a - norm_ref) < 0.25 * gravity:
            c0, c1, c2 = w_acc * t0, w_acc * t1, w_acc * t2
            status[2] = status[2] + dt if status[0] > DIVERGED_TILT_ERROR else 0.0
    if use_mag and math.sqrt(mag[0] * mag[0] + mag[1] * mag[1] + mag[2] * mag[2]) > 1e-3:
        h0 = R[0, 0] * mag[0] + R[0, 1] * mag[1] + R[0, 2] * mag[2]
        h1 = R[1, 0] * mag[0] + R[1, 1] * mag[1] + R[1, 2] * mag[2]
        if math.hypot(h0, h1) > 1e-3:
            k = w_mag * _wrap_pi(declination - math.atan2(h1, h0))  # about NED down, in body axes
            c0, c1, c2 = c0 + k * R[2, 0], c1 + k * R[2, 1], c2 + k * R[2, 2]
    bias[0] -= w_bias * c0 * dt
    bias[1] -= w_bias * c1 * dt
    bias[2] -= w_bias * c2 * dt
    rates[0], rates[1], rates[2] = gyro[0] - bias[0], gyro[1] - bias[1], gyro[2] - bias[2]
    step = _exp_so3((rates[0] + c0) * dt, (rates[1] + c1) * dt, (rates[2] + c2) * dt)
    for i in range(3):
        for j in range(3):
            R_new[i, j] = R[i, 0] * step[0, j] + R[i, 1] * step[1, j] + R[i, 2] * step[2, j]
    status[1] = status[1] + dt if status[0] < CONVERGED_TILT_ERROR else 0.0
    if status[1] >= ATTITUDE_SETTLE_S:
        status[3] = 1.0
    if status[2] >= DIVERGED_TIME_S or not np.isfinite(R_new).all():
        status[3] = 0.0


@njit(cache=True)
def _exp_so3(w0: float, w1: float, w2: float) -> np.ndarray:
    """Rotation by the rotation vector w (Rodrigues). Here, not in rotation.py: numba's disk cache
    keys a kernel on its own file, so a kernel calls only kernels of the same file."""
    angle = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    out = np.eye(3)
    if angle < 1e-9:
        a, b = 1.0, 0.0
    else:
        a, b = math.sin(angle) / angle, (1.0 - math.cos(angle)) / (angle * angle)
    K = np.array([[0.0, -w2, w1], [w2, 0.0, -w0], [-w1, w0, 0.0]])
    for i in range(3):
        for j in range(3):
            kk = K[i, 0] * K[0, j] + K[i, 1] * K[1, j] + K[i, 2] * K[2, j]
            out[i, j] += a * K[i, j] + b * kk
    return out


@njit(cache=True)
def _kalman_predict(x, P, F, Q, accel_ned, dt: float) -> None:
    """Each axis: x <- F x + G a (bias-corrected), P <- F P F^T + Q, in place."""
    for axis in range(3):
        a = accel_ned[axis] - x[axis, 2]
        x[axis, 0] += x[axis, 1] * dt + 0.5 * a * dt * dt
        x[axis, 1] += a * dt
        FP = np.empty((3, 3))
        for i in range(3):
            for j in range(3):
                FP[i, j] = F[i, 0] * P[axis, 0, j] + F[i, 1] * P[axis, 1, j] + F[i, 2] * P[axis, 2, j]
        for i in range(3):
            for j in range(3):
                P[axis, i, j] = FP[i, 0] * F[j, 0] + FP[i, 1] * F[j, 1] + FP[i, 2] * F[j, 2] + Q[i, j]


@njit(cache=True)
def _kalman_correct(x, P, state: int, first: int, measured, variance, innovation) -> None:
    """Scalar measurement of `state` on axes first, first+1, ...: K = P h / (h P h + r), in place."""
    for k in range(innovation.shape[0]):
        innovation[k] = _kalman_correct_axis(x, P, state, first + k, measured[k], variance[k])


@njit(cache=True)
def _kalman_correct_axis(x, P, state: int, axis: int, measured: float, variance: float) -> float:
    """One axis of `_kalman_correct`; returns the innovation."""
    innovation = measured - x[axis, state]
    s = P[axis, state, state] + variance
    K = np.empty(3)
    for i in range(3):
        K[i] = P[axis, i, state] / s
    row = np.empty(3)
    for j in range(3):
        row[j] = P[axis, state, j]
    for i in range(3):
        x[axis, i] += K[i] * innovation
        for j in range(3):
            P[axis, i, j] -= K[i] * row[j]
    return innovation


def _position_outputs(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, bool]:
    """(position, velocity, all finite) of the position filter's state: new arrays for the estimate."""
    return x[:, 0].copy(), x[:, 1].copy(), bool(np.isfinite(x).all())  # the method: np.all adds a wrapper


@njit(cache=True)
def _sensor_step(R, bias, status, gyro, accel, mag, use_mag, gravity, w_acc, w_mag, w_bias, declination,
                 motion_accel, dt, x, P, F, Q, predict, baro_alt, baro_offset, baro_variance,
                 R_out, rates, acceleration, position, velocity):
    """One IMU sample through both filters, as Estimator.update_imu calls them: the Mahony step, the
    specific force rotated to NED (the kinematic acceleration), then, if `predict`, the Kalman predict
    and, unless `baro_alt` is NaN, the baro altitude's correction (the first one sets the offset).
    Writes the new R, the body rates, the acceleration NED and the position filter's position and
    velocity into the last five arrays; returns (state finite, baro offset)."""
    _mahony_step(R, bias, status, rates, gyro, accel, mag, use_mag, gravity, w_acc, w_mag, w_bias,
                 declination, motion_accel, dt, R_out)
    for i in range(3):
        acceleration[i] = R_out[i, 0] * accel[0] + R_out[i, 1] * accel[1] + R_out[i, 2] * accel[2]
    acceleration[2] += gravity
    if predict:
        _kalman_predict(x, P, F, Q, acceleration, dt)
        if not math.isnan(baro_alt):
            if math.isnan(baro_offset):
                baro_offset = baro_alt + x[2, 0]
            _kalman_correct_axis(x, P, 0, 2, -(baro_alt - baro_offset), baro_variance)
    for i in range(3):
        position[i] = x[i, 0]
        velocity[i] = x[i, 1]
    return bool(np.isfinite(x).all()), baro_offset

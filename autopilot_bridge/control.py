"""Position PD, attitude PD on SO(3) and the mixer: pure functions of the estimate and the gains.

Position (Santos et al. 2013): the desired thrust vector is

    F = m (-Kp e_p - Kd e_v) - m g e3 - F_ext          (NED, e = estimate - setpoint)

written here as PX4's cascade, velocity setpoint v_sp = Kpos (p_sp - p) + v_ff (clamped to the
speed limits), then a = Kvel (v_sp - v): in the unclamped region that is exactly the PD with
Kp = Kvel Kpos and Kd = Kvel, and the clamp bounds the approach speed. F_ext is the feed-forward of
the external force (the hover thrust estimate's extra weight, or the full tether force estimate).
An optional integral term acts on the velocity error. The thrust vector is then constrained:
upward thrust between the MPC_THR_MIN and MPC_THR_MAX fractions, tilt at most MPC_TILTMAX_AIR,
the vertical component kept first.

Attitude (Lee et al. geometric PD): e_R = 1/2 vee(Rd^T R - R^T Rd), rate setpoint -Katt e_R, then
M = J Krate (w_sp - w) + w x J w, body FRD.

Mixer: the inverse of the quad-X allocation [f, Mx, My, Mz] = A t, with thrust priority: collective
first, roll and pitch scaled down until every motor fits in [0, Tmax], yaw last with what is left.
Commands u = sqrt(t / Tmax) because the motors give T = Tmax u^2.

The attitude law and the mixer run every sensor sample (250 Hz), the position loop every fifth, all on
the lockstep's serial path, so they are compiled (numba, no fast-math: IEEE operations in the order
written, Python's min and max kept exactly).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from autopilot_bridge.params import ParamTable
from autopilot_bridge.topics import Setpoint, TetherEstimate
from mavlink_wire.numba_start import import_numba_arrays_without_scipy

import_numba_arrays_without_scipy()  # before this module's kernels load (mavlink_wire/numba_start.py)

# PX4 quad-X: angle of each rotor from forward (positive to the right) and its spin (CCW +1, CW -1).
QUAD_X_ANGLES_DEG = (45.0, -135.0, -45.0, 135.0)
QUAD_X_SPIN = (1.0, 1.0, -1.0, -1.0)


@dataclass(frozen=True)
class Gains:
    """Everything the controllers need, derived once from the parameter table when it changes."""

    mass: float
    gravity: float
    inertia: np.ndarray  # (3,) diagonal, kg m^2
    pos_p: np.ndarray  # (3,) 1/s
    vel_p: np.ndarray  # (3,) 1/s
    vel_i: np.ndarray  # (3,) 1/s^2
    integral_limit: np.ndarray  # (3,) m/s^2
    thrust_min: float  # N
    thrust_max: float  # N
    tilt_max: float  # rad
    xy_speed_max: float  # m/s
    att_p: np.ndarray  # (3,) 1/s
    rate_p: np.ndarray  # (3,) 1/s
    rate_max: np.ndarray  # (3,) rad/s
    motor_thrust_max: float  # N
    allocation: np.ndarray  # (4, 4)
    allocation_inverse: np.ndarray  # (4, 4)
    attitude_table: np.ndarray  # (4, 3) rows att_p, rate_p, rate_max, inertia: one array for the kernel
    position_table: np.ndarray  # (4, 3) rows pos_p, vel_p, vel_i, integral_limit, for the position kernel

    @classmethod
    def from_params(cls, p: ParamTable) -> Gains:
        total_max = 4.0 * p["MOT_THRUST_MAX"]
        A = allocation_matrix(p["VEH_ARM_LEN"], p["MOT_TORQUE_COEF"])
        vel_p = np.array([p["MPC_XY_VEL_P_ACC"]] * 2 + [p["MPC_Z_VEL_P_ACC"]])
        pos_p = np.array([p["MPC_XY_P"]] * 2 + [p["MPC_Z_P"]])
        att_p = np.array([p["MC_ROLL_P"], p["MC_PITCH_P"], p["MC_YAW_P"]])
        rate_p = np.array([p["MC_ROLLRATE_P"], p["MC_PITCHRATE_P"], p["MC_YAWRATE_P"]])
        rate_max = np.radians([p["MC_ROLLRATE_MAX"], p["MC_PITCHRATE_MAX"], p["MC_YAWRATE_MAX"]])
        inertia = np.array([p["VEH_IXX"], p["VEH_IYY"], p["VEH_IZZ"]])
        vel_i = np.array([p["MPC_XY_VEL_I_ACC"]] * 2 + [p["MPC_Z_VEL_I_ACC"]])
        integral_limit = vel_p * pos_p * p["MPC_XY_ERR_MAX"]
        return cls(
            mass=p["VEH_MASS"],
            gravity=p["VEH_GRAVITY"],
            inertia=inertia,
            pos_p=pos_p,
            vel_p=vel_p,
            vel_i=vel_i,
            integral_limit=integral_limit,
            thrust_min=p["MPC_THR_MIN"] * total_max,
            thrust_max=p["MPC_THR_MAX"] * total_max,
            tilt_max=math.radians(p["MPC_TILTMAX_AIR"]),
            xy_speed_max=p["MPC_XY_VEL_MAX"],
            att_p=att_p,
            rate_p=rate_p,
            rate_max=rate_max,
            motor_thrust_max=p["MOT_THRUST_MAX"],
            allocation=A,
            allocation_inverse=np.linalg.inv(A),
            attitude_table=np.ascontiguousarray(np.vstack([att_p, rate_p, rate_max, inertia])),
            position_table=np.ascontiguousarray(np.vstack([pos_p, vel_p, vel_i, integral_limit])),
        )


def allocation_matrix(arm_length: float, torque_coefficient: float) -> np.ndarray:
    """(4, 4) map from motor thrusts (N) to [f, Mx, My, Mz] (body FRD) for PX4's quad-X.

    A rotor at (x, y) pushing along -z makes the moment (-y T, x T, 0); its drag torque on the body
    is spin * c * T about body z (CCW rotors, spin +1, yaw the body toward +z in FRD).
    """
    angles = np.radians(QUAD_X_ANGLES_DEG)
    x, y = arm_length * np.cos(angles), arm_length * np.sin(angles)
    return np.vstack([np.ones(4), -y, x, torque_coefficient * np.array(QUAD_X_SPIN)])


def velocity_setpoint(
    position: np.ndarray,
    position_sp: np.ndarray,
    velocity_ff: np.ndarray,
    pos_p: np.ndarray,
    xy_max: float,
    up_max: float,
    down_max: float,
) -> np.ndarray:
    """v_sp = Kpos (p_sp - p) + v_ff, horizontal norm <= xy_max, -up_max <= v_z <= down_max.

    Axes whose position setpoint is NaN are velocity-controlled: only the feed-forward is used.
    """
    v = np.empty(3)
    _velocity_setpoint(position, position_sp, velocity_ff, pos_p, float(xy_max), float(up_max),
                       float(down_max), v)
    return v


def constrain_thrust(F: np.ndarray, thrust_min: float, thrust_max: float, tilt_max: float) -> np.ndarray:
    """Keep the thrust vector realisable: upward, between limits, tilt bounded, vertical first."""
    out = np.empty(3)
    _constrain_thrust(F, float(thrust_min), float(thrust_max), float(tilt_max), out)
    return out


def thrust_vector(
    velocity: np.ndarray, velocity_sp: np.ndarray, integral: np.ndarray, external_force: np.ndarray, g: Gains
) -> np.ndarray:
    """The unconstrained desired thrust (N, NED): m a_sp - m g e3 - F_ext, a_sp = Kvel e_v + I."""
    F = np.empty(3)
    _thrust_vector(velocity, velocity_sp, integral, external_force, g.vel_p, g.mass, g.gravity, F)
    return F


def update_integral(
    integral: np.ndarray, velocity: np.ndarray, velocity_sp: np.ndarray, dt: float, g: Gains, saturated: bool
) -> np.ndarray:
    """Integral of the velocity error (m/s^2), frozen while the thrust is saturated, clamped."""
    new = np.empty(3)
    _update_integral(integral, velocity, velocity_sp, float(dt), g.vel_i, g.integral_limit, saturated, new)
    return new


def attitude_from_thrust(F: np.ndarray, yaw: float) -> np.ndarray:
    """The attitude whose body -z axis points along F, with the given heading (Lee's construction)."""
    R = np.empty((3, 3))
    _attitude_from_thrust(F, float(yaw), R)
    return R


def attitude_moment(
    R: np.ndarray, R_sp: np.ndarray, rates: np.ndarray, yaw_rate_ff: float, g: Gains
) -> np.ndarray:
    """Body moment (N m, FRD) that drives R to R_sp: geometric attitude P, rate P, gyroscopic term."""
    moment = np.empty(3)
    _attitude_moment(R, R_sp, rates, yaw_rate_ff, g.attitude_table, moment)
    return moment


def mix(collective: float, moment: np.ndarray, g: Gains) -> tuple[np.ndarray, bool]:
    """Motor commands (0..1) for a collective thrust (N) and body moment; True if anything was cut."""
    commands = np.empty(4)
    saturated = _mix(collective, moment[0], moment[1], moment[2], g.allocation_inverse,
                     g.motor_thrust_max, commands)
    return commands, saturated


def attitude_commands(
    R: np.ndarray, R_sp: np.ndarray, rates: np.ndarray, thrust_vector: np.ndarray, spin_min: float, g: Gains
) -> tuple[np.ndarray, float, np.ndarray]:
    """One attitude-loop step in flight: (motor commands, collective thrust N, body moment N m).

    The collective is the thrust vector's part along the body's up axis; the commands never fall
    below `spin_min` (PX4's MOT_SPIN_MIN: armed motors keep turning).
    """
    commands, moment = np.empty(4), np.empty(3)
    collective = _attitude_commands(R, R_sp, rates, thrust_vector, spin_min, g.attitude_table,
                                    g.allocation_inverse, g.motor_thrust_max, commands, moment)
    return commands, collective, moment


# ------------------------------------------------------------------ compiled kernels (250 Hz)
@njit(cache=True)
def clip(x: float, lo: float, hi: float) -> float:
    """np.clip of one float, exactly (NaN stays NaN; a value equal to a bound, a signed zero too, is kept)."""
    if x < lo:  # NaN compares false both times and passes through, as in numpy
        return lo
    return hi if x > hi else x


@njit(cache=True)
def _attitude_moment(R, R_sp, rates, yaw_rate_ff, table, moment) -> None:
    """e_R = 1/2 vee(Rd^T R - R^T Rd); rate setpoint -Katt e_R (yaw feed-forward added, clipped to the
    rate limits); M = J Krate (w_sp - w) + w x J w. `table` rows: att_p, rate_p, rate_max, inertia."""
    E = np.empty((3, 3))  # Rd^T R
    for i in range(3):
        for j in range(3):
            E[i, j] = R_sp[0, i] * R[0, j] + R_sp[1, i] * R[1, j] + R_sp[2, i] * R[2, j]
    e0 = 0.5 * (E[2, 1] - E[1, 2])
    e1 = 0.5 * (E[0, 2] - E[2, 0])
    e2 = 0.5 * (E[1, 0] - E[0, 1])
    sp0 = clip(-table[0, 0] * e0, -table[2, 0], table[2, 0])
    sp1 = clip(-table[0, 1] * e1, -table[2, 1], table[2, 1])
    sp2 = clip(-table[0, 2] * e2 + yaw_rate_ff, -table[2, 2], table[2, 2])
    w0, w1, w2 = rates[0], rates[1], rates[2]
    j0, j1, j2 = table[3, 0], table[3, 1], table[3, 2]
    h0, h1, h2 = j0 * w0, j1 * w1, j2 * w2
    moment[0] = j0 * (table[1, 0] * (sp0 - w0)) + (w1 * h2 - w2 * h1)
    moment[1] = j1 * (table[1, 1] * (sp1 - w1)) + (w2 * h0 - w0 * h2)
    moment[2] = j2 * (table[1, 2] * (sp2 - w2)) + (w0 * h1 - w1 * h0)


@njit(cache=True)
def _fit_scale(base, delta, upper: float) -> float:
    """Largest s in [0, 1] with 0 <= base + s delta <= upper for every motor."""
    s = 1.0
    for i in range(base.shape[0]):
        d = delta[i]
        if d > 1e-12:
            s = min(s, (upper - base[i]) / d)
        elif d < -1e-12:
            s = min(s, -base[i] / d)
    return max(0.0, s)


@njit(cache=True)
def _mix(collective: float, m0: float, m1: float, m2: float, inverse, tmax: float, commands) -> bool:
    """Thrust priority: collective first, roll and pitch scaled to fit, yaw with what is left."""
    n = inverse.shape[0]
    base, roll_pitch, yaw = np.empty(n), np.empty(n), np.empty(n)
    for i in range(n):
        base[i] = clip(inverse[i, 0] * collective, 0.0, tmax)
        roll_pitch[i] = inverse[i, 1] * m0 + inverse[i, 2] * m1
        yaw[i] = inverse[i, 3] * m2
    s_rp = _fit_scale(base, roll_pitch, tmax)
    thrusts = np.empty(n)
    for i in range(n):
        thrusts[i] = base[i] + s_rp * roll_pitch[i]
    s_y = _fit_scale(thrusts, yaw, tmax)
    for i in range(n):
        commands[i] = math.sqrt(clip(thrusts[i] + s_y * yaw[i], 0.0, tmax) / tmax)
    return s_rp < 1.0 or s_y < 1.0 or collective > 4.0 * tmax or collective < 0.0


@njit(cache=True)
def _attitude_commands(R, R_sp, rates, thrust_vector, spin_min, table, inverse, tmax, commands, moment):
    up = -(thrust_vector[0] * R[0, 2] + thrust_vector[1] * R[1, 2] + thrust_vector[2] * R[2, 2])
    collective = max(up, 0.0)
    _attitude_moment(R, R_sp, rates, 0.0, table, moment)
    _mix(collective, moment[0], moment[1], moment[2], inverse, tmax, commands)
    for i in range(commands.shape[0]):
        commands[i] = max(commands[i], spin_min)
    return collective


@dataclass(frozen=True)
class PositionOutput:
    """One step of the position loop."""

    thrust_vector: np.ndarray  # N, NED, after the constraints
    attitude_setpoint: np.ndarray  # R, body FRD -> NED
    velocity_setpoint: np.ndarray  # m/s NED
    integral: np.ndarray  # m/s^2, the new integral state
    saturated: bool


def feedforward_force(tether: TetherEstimate, use_hover_estimate: bool, use_tether_force: bool) -> np.ndarray:
    """F_ext of the position law: the whole tether-force estimate, or its slow vertical part, or none."""
    if use_tether_force and tether.valid:
        return tether.force_ned.copy()
    if use_hover_estimate:
        return np.array([0.0, 0.0, tether.weight_offset])
    return np.zeros(3)


def position_control(
    position: np.ndarray,
    velocity: np.ndarray,
    attitude: np.ndarray,
    sp: Setpoint,
    integral: np.ndarray,
    external_force: np.ndarray,
    dt: float,
    g: Gains,
) -> PositionOutput:
    """The whole position loop: velocity setpoint, thrust vector, constraints, integral, attitude setpoint.

    A `level` setpoint drops the horizontal thrust (no horizontal control); a NaN yaw keeps the heading.
    One compiled call (`_position_loop`): the loop runs on the serial path of every fifth sensor frame.
    """
    F_c, R_sp, v_sp, new_integral = np.empty(3), np.empty((3, 3)), np.empty(3), np.empty(3)
    saturated = _position_loop(
        position, velocity, attitude, sp.position, sp.velocity, float(sp.max_horizontal_speed),
        float(sp.max_up_speed), float(sp.max_down_speed), bool(sp.level), float(sp.yaw), integral,
        external_force, float(dt), g.position_table, float(g.mass), float(g.gravity), float(g.thrust_min),
        float(g.thrust_max), float(g.tilt_max), F_c, R_sp, v_sp, new_integral,
    )
    return PositionOutput(F_c, R_sp, v_sp, new_integral, saturated)


# ------------------------------------------------------------------ compiled kernels (50 Hz)
@njit(cache=True)
def _larger(a: float, b: float) -> float:
    """Python's max(a, b) exactly (b only if it is greater: a NaN b gives a)."""
    return b if b > a else a


@njit(cache=True)
def _smaller(a: float, b: float) -> float:
    """Python's min(a, b) exactly."""
    return b if b < a else a


@njit(cache=True)
def _clamp_norm(x: float, y: float, limit: float) -> tuple[float, float]:
    """(x, y) scaled down to the norm `limit` if longer."""
    n = math.hypot(x, y)
    if n > limit:
        scale = limit / n
        return x * scale, y * scale
    return x, y


@njit(cache=True)
def _velocity_setpoint(position, position_sp, velocity_ff, pos_p, xy_max, up_max, down_max, v) -> None:
    for i in range(3):
        error = 0.0 if math.isnan(position_sp[i]) else position_sp[i] - position[i]
        v[i] = pos_p[i] * error + velocity_ff[i]
    v[0], v[1] = _clamp_norm(v[0], v[1], xy_max)
    v[2] = _smaller(_larger(v[2], -up_max), down_max)


@njit(cache=True)
def _norm3(a0: float, a1: float, a2: float) -> float:
    return math.sqrt(a0 * a0 + a1 * a1 + a2 * a2)


@njit(cache=True)
def _constrain_thrust(F, thrust_min, thrust_max, tilt_max, out) -> None:
    up = _smaller(-F[2], thrust_max)
    up = _larger(up, thrust_min * math.cos(tilt_max))
    h_limit = up * math.tan(tilt_max)
    room = math.sqrt(_larger(thrust_max * thrust_max - up * up, 0.0))
    out[0], out[1] = _clamp_norm(F[0], F[1], _smaller(h_limit, room))
    out[2] = -up
    n = _norm3(out[0], out[1], out[2])
    if n < thrust_min:
        scale = thrust_min / _larger(n, 1e-9)
        for i in range(3):
            out[i] *= scale


@njit(cache=True)
def _thrust_vector(velocity, velocity_sp, integral, external_force, vel_p, mass, gravity, F) -> None:
    for i in range(3):
        accel_sp = vel_p[i] * (velocity_sp[i] - velocity[i]) + integral[i]
        F[i] = mass * accel_sp - mass * gravity * (1.0 if i == 2 else 0.0) - external_force[i]


@njit(cache=True)
def _update_integral(integral, velocity, velocity_sp, dt, vel_i, limit, saturated, new) -> None:
    active = False
    for i in range(3):
        active = active or vel_i[i] != 0.0
    for i in range(3):
        if saturated or not active:
            new[i] = integral[i]
        else:
            new[i] = clip(integral[i] + vel_i[i] * (velocity_sp[i] - velocity[i]) * dt, -limit[i], limit[i])


@njit(cache=True)
def _attitude_from_thrust(F, yaw, R) -> None:
    n = _norm3(F[0], F[1], F[2])
    if n > 1e-9:
        b30, b31, b32 = -F[0] / n, -F[1] / n, -F[2] / n
    else:
        b30, b31, b32 = 0.0, 0.0, 1.0
    c0, c1 = math.cos(yaw), math.sin(yaw)  # the heading's direction (c2 = 0)
    b20, b21, b22 = b31 * 0.0 - b32 * c1, b32 * c0 - b30 * 0.0, b30 * c1 - b31 * c0  # b3 x c
    n2 = _norm3(b20, b21, b22)
    if n2 < 1e-6:  # thrust horizontal along the heading: pick any perpendicular
        d0, d1 = -math.sin(yaw), math.cos(yaw)
        b20, b21, b22 = b31 * 0.0 - b32 * d1, b32 * d0 - b30 * 0.0, b30 * d1 - b31 * d0
        n2 = _norm3(b20, b21, b22)
    b20, b21, b22 = b20 / n2, b21 / n2, b22 / n2
    R[0, 0], R[1, 0], R[2, 0] = b21 * b32 - b22 * b31, b22 * b30 - b20 * b32, b20 * b31 - b21 * b30  # b2 x b3
    R[0, 1], R[1, 1], R[2, 1] = b20, b21, b22
    R[0, 2], R[1, 2], R[2, 2] = b30, b31, b32


@njit(cache=True)
def _position_loop(position, velocity, attitude, position_sp, velocity_ff, xy_max, up_max, down_max, level,
                   yaw, integral, external_force, dt, table, mass, gravity, thrust_min, thrust_max, tilt_max,
                   F_c, R_sp, v_sp, new_integral) -> bool:
    """position_control's arithmetic; `table` rows: pos_p, vel_p, vel_i, integral limit. Returns whether
    the thrust was saturated (the constraints changed it)."""
    _velocity_setpoint(position, position_sp, velocity_ff, table[0], xy_max, up_max, down_max, v_sp)
    F = np.empty(3)
    _thrust_vector(velocity, v_sp, integral, external_force, table[1], mass, gravity, F)
    if level:
        F[0] = 0.0
        F[1] = 0.0
    _constrain_thrust(F, thrust_min, thrust_max, tilt_max, F_c)
    saturated = _norm3(F[0] - F_c[0], F[1] - F_c[1], F[2] - F_c[2]) > 1e-6
    _update_integral(integral, velocity, v_sp, dt, table[2], table[3], saturated, new_integral)
    heading = yaw if math.isfinite(yaw) else math.atan2(attitude[1, 0], attitude[0, 0])
    _attitude_from_thrust(F_c, heading, R_sp)
    return saturated

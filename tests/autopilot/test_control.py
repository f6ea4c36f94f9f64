"""Position constraints, SO(3) attitude PD and the mixer, checked against vehicle_model's geometry."""

import math

import numpy as np
import pytest

from autopilot_bridge import control
from autopilot_bridge.params import ParamTable
from autopilot_bridge.rotation import from_euler, to_euler
from vehicle_model import rotors


@pytest.fixture
def gains():
    return control.Gains.from_params(ParamTable())


def test_allocation_matches_the_simulated_rotor_geometry():
    ours = control.allocation_matrix(0.36, 0.016)
    theirs = rotors.allocation_matrix(rotors.quad_x(0.36), 0.016)
    np.testing.assert_allclose(ours, theirs, atol=1e-12)


def test_mixer_inverts_the_rotor_model(gains):
    collective, moment = 22.0, np.array([0.3, -0.2, 0.05])
    u, saturated = control.mix(collective, moment, gains)
    assert not saturated
    rot = rotors.Rotors(rotors.quad_x(0.36), rotors.RotorParams())
    rot.speeds = u.copy()  # steady state: speed = command
    f, M = rot.wrench()
    assert f == pytest.approx(collective, rel=1e-9)
    np.testing.assert_allclose(M, moment, atol=1e-9)


def test_mixer_keeps_thrust_and_gives_up_yaw_first(gains):
    collective = 24.0
    u, saturated = control.mix(collective, np.array([0.0, 0.0, 5.0]), gains)  # far more yaw than exists
    assert saturated
    thrusts = 12.0 * u**2
    assert thrusts.sum() == pytest.approx(collective, rel=1e-6)
    assert np.all(u <= 1.0) and np.all(u >= 0.0)


def test_mixer_scales_roll_pitch_inside_the_motor_range(gains):
    u, saturated = control.mix(40.0, np.array([6.0, 0.0, 0.0]), gains)
    assert saturated and np.all(u <= 1.0 + 1e-12) and np.all(u >= 0.0)
    A = control.allocation_matrix(0.36, 0.016)
    wrench = A @ (12.0 * u**2)
    assert wrench[0] == pytest.approx(40.0, rel=1e-6)  # collective kept
    assert 0.0 < wrench[1] < 6.0  # roll reduced, same sign


def test_thrust_constraint_limits_tilt_and_magnitude(gains):
    F = np.array([40.0, 0.0, -10.0])  # asks for a 76 deg tilt
    Fc = control.constrain_thrust(F, gains.thrust_min, gains.thrust_max, gains.tilt_max)
    tilt = math.atan2(math.hypot(Fc[0], Fc[1]), -Fc[2])
    assert tilt == pytest.approx(gains.tilt_max, abs=1e-9)
    assert Fc[2] == pytest.approx(-10.0)  # vertical kept
    big = control.constrain_thrust(
        np.array([0.0, 0.0, -200.0]), gains.thrust_min, gains.thrust_max, gains.tilt_max
    )
    assert np.linalg.norm(big) == pytest.approx(gains.thrust_max)
    down = control.constrain_thrust(
        np.array([0.0, 0.0, 30.0]), gains.thrust_min, gains.thrust_max, gains.tilt_max
    )
    assert down[2] < 0.0 and np.linalg.norm(down) >= gains.thrust_min - 1e-9


def test_velocity_setpoint_is_the_pd_and_clamps(gains):
    v = control.velocity_setpoint(np.zeros(3), np.array([1.0, 0.0, -0.5]), np.zeros(3), gains.pos_p, 5, 2, 1)
    np.testing.assert_allclose(v, gains.pos_p * np.array([1.0, 0.0, -0.5]))
    far = control.velocity_setpoint(
        np.zeros(3), np.array([100.0, 100.0, -100.0]), np.zeros(3), gains.pos_p, 2.0, 1.5, 1.0
    )
    assert np.linalg.norm(far[:2]) == pytest.approx(2.0) and far[2] == pytest.approx(-1.5)
    vel_only = control.velocity_setpoint(
        np.zeros(3),
        np.array([math.nan, math.nan, math.nan]),
        np.array([0.0, 0.0, 0.7]),
        gains.pos_p,
        2.0,
        1.5,
        1.0,
    )
    np.testing.assert_allclose(vel_only, [0.0, 0.0, 0.7])


def test_hover_thrust_vector_is_weight_plus_external_load(gains):
    F = control.thrust_vector(np.zeros(3), np.zeros(3), np.zeros(3), np.array([0.0, 0.0, 1.5]), gains)
    np.testing.assert_allclose(F, [0.0, 0.0, -(gains.mass * gains.gravity + 1.5)])


def test_attitude_from_thrust_points_body_down_against_thrust():
    F = np.array([3.0, -2.0, -20.0])
    R = control.attitude_from_thrust(F, 0.7)
    np.testing.assert_allclose(R @ np.array([0, 0, -1.0]), F / np.linalg.norm(F), atol=1e-12)
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    assert to_euler(control.attitude_from_thrust(np.array([0, 0, -20.0]), 0.7))[2] == pytest.approx(0.7)


def test_attitude_moment_is_zero_at_the_setpoint_and_restoring(gains):
    R = from_euler(0.1, -0.05, 0.3)
    assert np.allclose(control.attitude_moment(R, R, np.zeros(3), 0.0, gains), 0.0)
    tilted = from_euler(0.2, 0.0, 0.0)
    M = control.attitude_moment(tilted, np.eye(3), np.zeros(3), 0.0, gains)
    assert M[0] < 0.0  # rolled right: push back left
    damping = control.attitude_moment(np.eye(3), np.eye(3), np.array([0.0, 1.0, 0.0]), 0.0, gains)
    assert damping[1] < 0.0


def test_integral_is_frozen_while_saturated_and_clamped():
    table = ParamTable()
    table.set("MPC_Z_VEL_I_ACC", 2.0)
    g = control.Gains.from_params(table)
    i0 = np.zeros(3)
    assert np.all(control.update_integral(i0, np.zeros(3), np.array([0, 0, 1.0]), 0.02, g, True) == 0)
    i = i0
    for _ in range(10000):
        i = control.update_integral(i, np.zeros(3), np.array([0, 0, 1.0]), 0.02, g, False)
    assert i[2] == pytest.approx(g.integral_limit[2])


def test_position_control_level_descent_has_no_horizontal_thrust(gains):
    from autopilot_bridge.topics import Setpoint

    sp = Setpoint(
        position=np.array([5.0, 0.0, math.nan]),
        velocity=np.array([0.0, 0.0, 0.7]),
        yaw=0.0,
        max_horizontal_speed=2.0,
        max_up_speed=2.0,
        max_down_speed=1.0,
    )
    out = control.position_control(
        np.zeros(3), np.zeros(3), np.eye(3), sp, np.zeros(3), np.zeros(3), 0.02, gains
    )
    assert out.thrust_vector[0] > 0.0  # toward the setpoint 5 m north
    sp.level = True
    level = control.position_control(
        np.zeros(3), np.zeros(3), np.eye(3), sp, np.zeros(3), np.zeros(3), 0.02, gains
    )
    assert level.thrust_vector[0] == 0.0 and level.thrust_vector[1] == 0.0
    assert level.thrust_vector[2] < 0.0  # still holding itself up, descending gently


def test_feedforward_choice():
    from autopilot_bridge.topics import TetherEstimate

    t = TetherEstimate(force_ned=np.array([0.3, -0.1, 1.5]), weight_offset=1.4, valid=True)
    np.testing.assert_allclose(control.feedforward_force(t, True, True), [0.3, -0.1, 1.5])
    np.testing.assert_allclose(control.feedforward_force(t, True, False), [0.0, 0.0, 1.4])
    np.testing.assert_allclose(control.feedforward_force(t, False, False), [0.0, 0.0, 0.0])


EDGES = [math.nan, -math.inf, -2.0, -1.0, -0.0, 0.0, 1e-300, 0.5, 1.0, 2.0, math.inf]


@pytest.mark.parametrize("lo, hi", [(0.0, 1.0), (-1.0, 1.0), (-0.0, 0.5), (-1.0, -0.0), (-1.0, 0.0)])
def test_scalar_clip_is_numpys_clip_bit_for_bit(lo, hi):
    for x in EDGES:
        ours, theirs = control.clip(x, lo, hi), float(np.clip(np.array([x]), lo, hi)[0])
        assert np.array([ours]).tobytes() == np.array([theirs]).tobytes(), (x, lo, hi)


def _numpy_mix(collective, moment, g):
    """The mixer as it was written with numpy arrays, before it moved to Python floats."""
    tmax, inverse = g.motor_thrust_max, g.allocation_inverse

    def fit(base, delta):
        s = 1.0
        for b, d in zip(base, delta, strict=True):
            if d > 1e-12:
                s = min(s, (tmax - b) / d)
            elif d < -1e-12:
                s = min(s, -b / d)
        return max(0.0, s)

    base = np.clip(inverse[:, 0] * collective, 0.0, tmax)
    roll_pitch = inverse[:, 1] * moment[0] + inverse[:, 2] * moment[1]
    s_rp = fit(base, roll_pitch)
    thrusts = base + s_rp * roll_pitch
    yaw = inverse[:, 3] * moment[2]
    s_y = fit(thrusts, yaw)
    thrusts = np.clip(thrusts + s_y * yaw, 0.0, tmax)
    return np.sqrt(thrusts / tmax), s_rp < 1.0 or s_y < 1.0 or collective > 4.0 * tmax or collective < 0.0


def test_mixer_gives_the_numpy_formulas_results_bit_for_bit(gains):
    """Saturating and not, both signs: the same commands to the last bit as the numpy version."""
    rng = np.random.default_rng(5)
    for _ in range(2000):
        collective = float(rng.uniform(-5.0, 60.0))
        moment = rng.normal(0.0, 2.0, 3) * rng.choice([0.01, 1.0, 10.0])
        u, saturated = control.mix(collective, moment, gains)
        u_ref, saturated_ref = _numpy_mix(collective, moment, gains)
        assert u.tobytes() == u_ref.tobytes() and saturated == saturated_ref, (collective, moment)


def _numpy_position_law(position, velocity, attitude, sp, integral, external, dt, g):
    """The position loop as plain numpy on 3-vectors (how it was written before it was compiled): the
    reference the kernel must match bit for bit."""
    error = np.where(np.isnan(sp.position), 0.0, sp.position - position)
    v_sp = g.pos_p * error + sp.velocity
    n = math.hypot(*v_sp[:2])
    if n > sp.max_horizontal_speed:
        v_sp[:2] = v_sp[:2] * (sp.max_horizontal_speed / n)
    v_sp[2] = min(max(v_sp[2], -sp.max_up_speed), sp.max_down_speed)
    accel_sp = g.vel_p * (v_sp - velocity) + integral
    F = g.mass * accel_sp - g.mass * g.gravity * np.array([0, 0, 1.0]) - external
    if sp.level:
        F[:2] = 0.0
    up = max(min(-F[2], g.thrust_max), g.thrust_min * math.cos(g.tilt_max))
    limit = min(up * math.tan(g.tilt_max), math.sqrt(max(g.thrust_max**2 - up**2, 0.0)))
    h = F[:2].copy()
    n = math.hypot(*h)
    if n > limit:
        h = h * (limit / n)
    F_c = np.array([h[0], h[1], -up])
    n = float(np.sqrt(np.sum(F_c * F_c)))
    if n < g.thrust_min:
        F_c *= g.thrust_min / max(n, 1e-9)
    saturated = float(np.sqrt(np.sum((F - F_c) ** 2))) > 1e-6
    new_integral = integral
    if not saturated and np.any(g.vel_i):
        new_integral = integral + g.vel_i * (v_sp - velocity) * dt
        new_integral = np.clip(new_integral, -g.integral_limit, g.integral_limit)
    yaw = sp.yaw if math.isfinite(sp.yaw) else math.atan2(attitude[1, 0], attitude[0, 0])
    b3 = -F_c / np.sqrt(np.sum(F_c * F_c))
    b2 = np.cross(b3, [math.cos(yaw), math.sin(yaw), 0.0])
    if np.sqrt(np.sum(b2 * b2)) < 1e-6:
        b2 = np.cross(b3, [-math.sin(yaw), math.cos(yaw), 0.0])
    b2 = b2 / np.sqrt(np.sum(b2 * b2))
    return F_c, np.column_stack([np.cross(b2, b3), b2, b3]), v_sp, new_integral, saturated


def test_the_compiled_position_loop_is_the_numpy_law():
    """Random states and setpoints (NaN axes, level, saturating errors, NaN yaw, integral on): the
    compiled loop gives the numpy formulation's thrust, attitude, velocity setpoint and integral, bit for
    bit but where a norm is clamped: numba's hypot is the C library's, which differs from Python's
    math.hypot by an ulp in about 0.6 % of cases."""
    from autopilot_bridge.rotation import from_euler
    from autopilot_bridge.topics import Setpoint

    table = ParamTable()
    table.set("MPC_XY_VEL_I_ACC", 0.4)
    table.set("MPC_Z_VEL_I_ACC", 2.0)
    g = control.Gains.from_params(table)
    rng = np.random.default_rng(7)
    saturated_cases = identical = 0
    for case in range(400):
        position_sp = rng.normal(0.0, [3.0, 3.0, 10.0]) * (1.0 if case % 3 else 30.0)
        position_sp[rng.random(3) < 0.2] = math.nan
        sp = Setpoint(position=position_sp, velocity=rng.normal(0.0, 1.0, 3),
                      yaw=math.nan if case % 4 == 0 else rng.uniform(-3.0, 3.0),
                      max_horizontal_speed=rng.uniform(0.5, 12.0), max_up_speed=rng.uniform(0.5, 3.0),
                      max_down_speed=rng.uniform(0.5, 2.0), level=case % 7 == 0)
        args = (rng.normal(0.0, 5.0, 3), rng.normal(0.0, 2.0, 3), from_euler(*rng.uniform(-0.5, 0.5, 3)), sp,
                rng.normal(0.0, 0.5, 3), rng.normal(0.0, [1.0, 1.0, 3.0]), 0.02, g)
        want = _numpy_position_law(*args)
        got = control.position_control(*args)
        outputs = (got.thrust_vector, got.attitude_setpoint, got.velocity_setpoint, got.integral)
        for mine, theirs in zip(outputs, want[:4], strict=True):
            assert np.allclose(mine, theirs, rtol=1e-15, atol=1e-15), case
        assert got.saturated == want[4], case
        saturated_cases += want[4]
        identical += all(np.array_equal(m, t) for m, t in zip(outputs, want[:4], strict=True))
    assert 20 < saturated_cases < 380  # both branches of the integral were taken
    assert identical >= 390, identical  # the rest differ by the hypot's rounding

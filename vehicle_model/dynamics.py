"""Equations of motion in node coordinates, solved in O(n), and the RK4 step (compiled with numba).

Each link is a massless rigid rod. It pushes node i-1 with P_i = t_i q_i + s_i and node i with -P_i,
where s_i = (q_i x tau_i)/l_i is the shear its joint moments impose and t_i the unknown tension.
Newton on every node plus the rigid-link condition q_i . (a_i - a_{i-1}) = -l_i |w_i x q_i|^2 gives
one equation per link in t_{i-1}, t_i, t_{i+1}: a symmetric tridiagonal system (Thomas algorithm).
docs/physics.md derives it and shows it equals the paper's Lagrangian equations, corrected.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from vehicle_model import forces as F
from vehicle_model.joints import geometric_joint_moments, paper_joint_moments
from vehicle_model.rotors import lagged_speeds, rotor_wrench

OK = 0
NONFINITE_VEHICLE = 1
NONFINITE_ATTITUDE = 2
NONFINITE_TETHER = 3
BAD_INPUT = 4  # dt not finite and > 0, or a thrust, moment or reel acceleration not finite


@njit(cache=True, inline="always")
def node_kinematics(r, v, Q, W, links, pos, vel):
    """Node positions r_i = r_{i-1} + l_i q_i and velocities v_i = v_{i-1} + l_i w_i x q_i (NED)."""
    for a in range(3):  # explicit loops: numba slice assignment costs ~50 ns per tiny slice
        pos[0, a] = r[a]
        vel[0, a] = v[a]
    for i in range(Q.shape[0]):
        length = links[i, F.LINK_LENGTH]
        qx, qy, qz = Q[i, 0], Q[i, 1], Q[i, 2]
        wx, wy, wz = W[i, 0], W[i, 1], W[i, 2]
        pos[i + 1, 0] = pos[i, 0] + length * qx
        pos[i + 1, 1] = pos[i, 1] + length * qy
        pos[i + 1, 2] = pos[i, 2] + length * qz
        vel[i + 1, 0] = vel[i, 0] + length * (wy * qz - wz * qy)
        vel[i + 1, 1] = vel[i, 1] + length * (wz * qx - wx * qz)
        vel[i + 1, 2] = vel[i, 2] + length * (wx * qy - wy * qx)


@njit(cache=True, inline="always")
def solve_tensions(Q, W, links, inv_mass, force, shear, diag, upper, rhs, tension, reeling,
                   reel_accel, drum_compliance):
    """Tension t_i in every link from the tridiagonal system; Thomas algorithm, O(n).

    When `reeling`, the last link's length is l(t) and its condition reads
    q_n . (a_n - a_{n-1}) = l-ddot - l |w_n x q_n|^2 (docs/physics.md, section 8), with
    l-ddot = reel_accel + drum_compliance t_n: a drum turned by the tension (section 9).
    `inv_mass` holds 1 / m_k of every node: a division costs several multiplications, and each
    mass divides five terms of a row. The matrix is symmetric, so only its diagonal and the band
    above it are formed: row i's entry left of the diagonal is row i-1's right of it.
    """
    n = Q.shape[0]
    for i in range(n):
        inv_in = inv_mass[i]  # node i-1 in 1-based numbering: the inboard end of link i
        inv_out = inv_mass[i + 1]
        length = links[i, F.LINK_LENGTH]
        qx, qy, qz = Q[i, 0], Q[i, 1], Q[i, 2]
        wx, wy, wz = W[i, 0], W[i, 1], W[i, 2]
        cx = wy * qz - wz * qy
        cy = wz * qx - wx * qz
        cz = wx * qy - wy * qx
        centripetal = length * (cx * cx + cy * cy + cz * cz)
        d = -centripetal
        d -= (qx * force[i + 1, 0] + qy * force[i + 1, 1] + qz * force[i + 1, 2]) * inv_out
        d += (qx * force[i, 0] + qy * force[i, 1] + qz * force[i, 2]) * inv_in
        diag[i] = -(inv_out + inv_in)
        if i + 1 < n:
            upper[i] = (qx * Q[i + 1, 0] + qy * Q[i + 1, 1] + qz * Q[i + 1, 2]) * inv_out
            d -= (qx * shear[i + 1, 0] + qy * shear[i + 1, 1] + qz * shear[i + 1, 2]) * inv_out
        else:
            upper[i] = 0.0
        if i > 0:
            d -= (qx * shear[i - 1, 0] + qy * shear[i - 1, 1] + qz * shear[i - 1, 2]) * inv_in
        rhs[i] = d
    if reeling:
        rhs[n - 1] += reel_accel
        diag[n - 1] -= drum_compliance
    # Forward elimination, back substitution (the matrix is negative definite: no pivoting needed).
    # `diag` keeps each pivot's reciprocal: one division a row on the elimination's chain, none after.
    if n > 0:
        diag[0] = 1.0 / diag[0]
    for i in range(1, n):
        ratio = upper[i - 1] * diag[i - 1]
        rhs[i] -= ratio * rhs[i - 1]
        diag[i] = 1.0 / (diag[i] - ratio * upper[i - 1])
    for i in range(n - 1, -1, -1):
        following = upper[i] * tension[i + 1] if i + 1 < n else 0.0
        tension[i] = (rhs[i] - following) * diag[i]


# `rates` and `_rk4` are called, not inlined into their callers: numba's inlining copied (and re-typed)
# each into every RK4 entry point and the truth's call, and a clean install spent ~170 s of one core
# compiling them; as calls they compile once per flag combination (~55 s), with the same step time at
# n = 20 and 100 (benchmarks/tether_step.py, interleaved) and the same arithmetic, bit for bit.
#
# `rates` and `_step_into` allocate nothing, and are compiled without numba's reference counting
# (`_nrt=False`): every array a function takes or makes a view of is otherwise counted in and out with
# an atomic increment and decrement, ~17 % of a step at n = 20 (perf; docs/architecture.md). numba
# refuses to compile an allocation in such a function, so the rule cannot be broken silently.
@njit(cache=True, _nrt=False)
def rates(r, v, R, omega, Q, W, thrust, moment, wind, links, node_mass, scal, J, J_inv, gear, work,
          accel, d_omega, d_w, tension, reeling, reel_rate, reel_accel, density, drum_compliance):
    """Accelerations of the vehicle (accel row 0) and of every node, body angular acceleration, link
    angular accelerations and tensions, for the given state and inputs. Returns the smallest joint
    cosine and the anchor segment's tension.

    `work` is the tuple of scratch arrays `make_work` allocates. When `reeling`, the last link is paid
    out at `reel_rate` (m/s) with l-ddot = `reel_accel` + `drum_compliance` t_n (m/s^2); cable of
    `density` (kg/m) joins its inboard node at the drum's rim velocity (docs/physics.md, section 8).
    """
    pos, vel, force, tau, shear, diag, upper, rhs, polar, polar_rate, axis, body_moment, \
        root_moment, scratch, inv_mass, inv_length = work
    n = Q.shape[0]
    for k in range(n + 1):
        inv_mass[k] = 1.0 / node_mass[k]
    for i in range(n):
        inv_length[i] = 1.0 / links[i, F.LINK_LENGTH]
    node_kinematics(r, v, Q, W, links, pos, vel)
    if reeling:  # the drum end moves away from node n-1 along q_n at the payout rate
        for a in range(3):
            vel[n, a] += reel_rate * Q[n - 1, a]
    for k in range(n + 1):
        for a in range(3):
            force[k, a] = 0.0
    for a in range(3):
        body_moment[a] = 0.0
        root_moment[a] = 0.0
    F.thrust_and_gravity(R, thrust, node_mass, scal[F.GRAVITY], force)
    if scal[F.VEHICLE_DRAG] != 0.0 or n > 0:
        F.quadratic_drag(vel, wind, scal[F.VEHICLE_DRAG], links, force)
    if scal[F.GROUND] != 0.0:
        F.gear_contact(r, v, R, omega, gear, scal[F.GEAR_STIFFNESS], scal[F.GEAR_DAMPING],
                       scal[F.GEAR_FRICTION], scal[F.FRICTION_VELOCITY], force, body_moment)
        F.node_ground_contact(pos, vel, node_mass, scal[F.NODE_CONTACT_K], scal[F.NODE_CONTACT_C],
                              scal[F.NODE_FRICTION], scal[F.FRICTION_VELOCITY], force)
    anchor_tension = 0.0
    if scal[F.ANCHOR] != 0.0 and n > 0:
        anchor_tension = F.anchor_force(pos, vel, scal, force)
    if reeling and reel_rate > 0.0:
        # Paid-out cable joins node n-1 with the rim velocity u = v_anchor - l-dot q_n: m-dot (u - v).
        inflow = density * reel_rate
        for a in range(3):
            force[n - 1, a] += inflow * (scal[F.ANCHOR_VX + a] - reel_rate * Q[n - 1, a] - vel[n - 1, a])
    worst_cos = 1.0
    if scal[F.TETHER_MODEL] == 0.0:
        worst_cos = geometric_joint_moments(R, omega, Q, W, links, tau, root_moment, scratch)
    else:
        paper_joint_moments(Q, W, links, scal[F.PAPER_EPSILON], tau, polar, polar_rate, axis)
    for i in range(n):
        inv_l = inv_length[i]
        shear[i, 0] = (Q[i, 1] * tau[i, 2] - Q[i, 2] * tau[i, 1]) * inv_l
        shear[i, 1] = (Q[i, 2] * tau[i, 0] - Q[i, 0] * tau[i, 2]) * inv_l
        shear[i, 2] = (Q[i, 0] * tau[i, 1] - Q[i, 1] * tau[i, 0]) * inv_l
    solve_tensions(Q, W, links, inv_mass, force, shear, diag, upper, rhs, tension, reeling,
                   reel_accel, drum_compliance)
    # Newton on every node: m_k a_k = F_k - P_k + P_{k+1}, with P_i = t_i q_i + s_i.
    for k in range(n + 1):
        fx, fy, fz = force[k, 0], force[k, 1], force[k, 2]
        if k > 0:
            fx -= tension[k - 1] * Q[k - 1, 0] + shear[k - 1, 0]
            fy -= tension[k - 1] * Q[k - 1, 1] + shear[k - 1, 1]
            fz -= tension[k - 1] * Q[k - 1, 2] + shear[k - 1, 2]
        if k < n:
            fx += tension[k] * Q[k, 0] + shear[k, 0]
            fy += tension[k] * Q[k, 1] + shear[k, 1]
            fz += tension[k] * Q[k, 2] + shear[k, 2]
        inv_m = inv_mass[k]
        accel[k, 0] = fx * inv_m
        accel[k, 1] = fy * inv_m
        accel[k, 2] = fz * inv_m
    # Link angular accelerations: dw_i/dt = q_i x (a_i - a_{i-1}) / l_i.
    for i in range(n):
        inv_l = inv_length[i]
        ax = (accel[i + 1, 0] - accel[i, 0]) * inv_l
        ay = (accel[i + 1, 1] - accel[i, 1]) * inv_l
        az = (accel[i + 1, 2] - accel[i, 2]) * inv_l
        d_w[i, 0] = Q[i, 1] * az - Q[i, 2] * ay
        d_w[i, 1] = Q[i, 2] * ax - Q[i, 0] * az
        d_w[i, 2] = Q[i, 0] * ay - Q[i, 1] * ax
    if reeling:  # a lengthening link turns slower: l dw/dt = q x (a_n - a_{n-1}) - 2 l-dot w
        coriolis = 2.0 * reel_rate / links[n - 1, F.LINK_LENGTH]
        for a in range(3):
            d_w[n - 1, a] -= coriolis * W[n - 1, a]
    # Rigid body: J dOmega/dt = M + gear moment + R^T (root-joint moment) - Omega x J Omega.
    mx = moment[0] + body_moment[0] + R[0, 0] * root_moment[0] + R[1, 0] * root_moment[1] \
        + R[2, 0] * root_moment[2]
    my = moment[1] + body_moment[1] + R[0, 1] * root_moment[0] + R[1, 1] * root_moment[1] \
        + R[2, 1] * root_moment[2]
    mz = moment[2] + body_moment[2] + R[0, 2] * root_moment[0] + R[1, 2] * root_moment[1] \
        + R[2, 2] * root_moment[2]
    hx = J[0, 0] * omega[0] + J[0, 1] * omega[1] + J[0, 2] * omega[2]
    hy = J[1, 0] * omega[0] + J[1, 1] * omega[1] + J[1, 2] * omega[2]
    hz = J[2, 0] * omega[0] + J[2, 1] * omega[1] + J[2, 2] * omega[2]
    mx -= omega[1] * hz - omega[2] * hy
    my -= omega[2] * hx - omega[0] * hz
    mz -= omega[0] * hy - omega[1] * hx
    d_omega[0] = J_inv[0, 0] * mx + J_inv[0, 1] * my + J_inv[0, 2] * mz
    d_omega[1] = J_inv[1, 0] * mx + J_inv[1, 1] * my + J_inv[1, 2] * mz
    d_omega[2] = J_inv[2, 0] * mx + J_inv[2, 1] * my + J_inv[2, 2] * mz
    return worst_cos, anchor_tension


@njit(cache=True, inline="always")
def work_size(n):
    """Floats in the scratch of `rates` for n links (see `_carve_work`)."""
    return 25 * n + 19


@njit(cache=True, inline="always")
def _carve_work(buffer, n):
    """The scratch arrays of `rates`, in the order it unpacks them, as views into one buffer of
    work_size(n) floats: pos, vel, force (n+1, 3); tau, shear (n, 3); diag, upper, rhs, polar,
    polar_rate (n,); axis (n, 3); body_moment, root_moment, scratch (3,); inv_mass (n+1,), inv_length (n,)."""
    rows = 3 * (n + 1)
    pos = buffer[0:rows].reshape((n + 1, 3))
    vel = buffer[rows:2 * rows].reshape((n + 1, 3))
    force = buffer[2 * rows:3 * rows].reshape((n + 1, 3))
    at = 3 * rows
    tau = buffer[at:at + 3 * n].reshape((n, 3))
    shear = buffer[at + 3 * n:at + 6 * n].reshape((n, 3))
    at += 6 * n
    diag = buffer[at:at + n]
    upper = buffer[at + n:at + 2 * n]
    rhs = buffer[at + 2 * n:at + 3 * n]
    polar = buffer[at + 3 * n:at + 4 * n]
    polar_rate = buffer[at + 4 * n:at + 5 * n]
    at += 5 * n
    axis = buffer[at:at + 3 * n].reshape((n, 3))
    at += 3 * n
    inverses = at + 9
    return (pos, vel, force, tau, shear, diag, upper, rhs, polar, polar_rate, axis,
            buffer[at:at + 3], buffer[at + 3:at + 6], buffer[at + 6:at + 9],
            buffer[inverses:inverses + n + 1], buffer[inverses + n + 1:inverses + 2 * n + 1])


@njit(cache=True)
def make_work(n):
    """Scratch arrays for `rates` (n links), zeroed, in one allocation."""
    return _carve_work(np.zeros(work_size(n)), n)


@njit(cache=True, inline="always")
def _copy_into(source, out):
    for i in range(source.shape[0]):
        out[i] = source[i]


@njit(cache=True, inline="always")
def _attitude_rate(R, omega, out):
    """dR/dt = R hat(Omega)."""
    for row in range(3):
        a, b, c = R[row, 0], R[row, 1], R[row, 2]
        out[row, 0] = b * omega[2] - c * omega[1]
        out[row, 1] = c * omega[0] - a * omega[2]
        out[row, 2] = a * omega[1] - b * omega[0]


@njit(cache=True, inline="always")
def _link_rate(Q, W, out):
    """dq_i/dt = w_i x q_i."""
    for i in range(Q.shape[0]):
        out[i, 0] = W[i, 1] * Q[i, 2] - W[i, 2] * Q[i, 1]
        out[i, 1] = W[i, 2] * Q[i, 0] - W[i, 0] * Q[i, 2]
        out[i, 2] = W[i, 0] * Q[i, 1] - W[i, 1] * Q[i, 0]


@njit(cache=True, inline="always")
def project(R, Q, W, scratch):
    """Back onto the manifold: R to SO(3) (two Newton polar steps), |q_i| = 1, w_i . q_i = 0.
    `scratch` holds 18 floats."""
    RtR = scratch[0:9].reshape((3, 3))
    Rn = scratch[9:18].reshape((3, 3))
    for _ in range(2):
        # R <- R (3 I - R^T R) / 2 converges quadratically to the nearest rotation.
        for a in range(3):
            for b in range(3):
                RtR[a, b] = R[0, a] * R[0, b] + R[1, a] * R[1, b] + R[2, a] * R[2, b]
        for a in range(3):
            for b in range(3):
                acc = 1.5 * R[a, b]
                for c in range(3):
                    acc -= 0.5 * R[a, c] * RtR[c, b]
                Rn[a, b] = acc
        for a in range(3):
            for b in range(3):
                R[a, b] = Rn[a, b]
    for i in range(Q.shape[0]):
        norm = math.sqrt(Q[i, 0] ** 2 + Q[i, 1] ** 2 + Q[i, 2] ** 2)
        Q[i, 0] /= norm
        Q[i, 1] /= norm
        Q[i, 2] /= norm
        along = W[i, 0] * Q[i, 0] + W[i, 1] * Q[i, 1] + W[i, 2] * Q[i, 2]
        W[i, 0] -= along * Q[i, 0]
        W[i, 1] -= along * Q[i, 1]
        W[i, 2] -= along * Q[i, 2]


@njit(cache=True, inline="always")
def _views(y, n):
    """(r, v, R, omega, Q, W) as views into the flat state vector y of length 18 + 6n."""
    return (y[0:3], y[3:6], y[6:15].reshape((3, 3)), y[15:18], y[18:18 + 3 * n].reshape((n, 3)),
            y[18 + 3 * n:18 + 6 * n].reshape((n, 3)))


@njit(cache=True, inline="always")
def _state_rates(y, dy, views, rate_views, n, thrust, moment, wind, links, node_mass, scal, J, J_inv, gear,
                 work, accel, tension, reeling, reel_accel, density, drum_compliance):
    """dy/dt for the flat state: (v, a_0, R hat(Omega), dOmega/dt, w x q, dw/dt[, l-dot, l-ddot]);
    `views` and `rate_views` are `_views` of y and dy."""
    r, v, R, omega, Q, W = views
    _, _, dR, d_omega, dQ, d_w = rate_views
    reel_rate = y[18 + 6 * n + 1] if reeling else 0.0
    cos_t, _ = rates(r, v, R, omega, Q, W, thrust, moment, wind, links, node_mass, scal, J, J_inv, gear,
                     work, accel, d_omega, d_w, tension, reeling, reel_rate, reel_accel, density,
                     drum_compliance)
    for a in range(3):
        dy[a] = v[a]
        dy[3 + a] = accel[0, a]
    _attitude_rate(R, omega, dR)
    _link_rate(Q, W, dQ)
    if reeling:
        dy[18 + 6 * n] = reel_rate
        dy[18 + 6 * n + 1] = reel_accel + drum_compliance * tension[n - 1]
    return cos_t


@njit(cache=True, inline="always")
def step_buffer_size(size, n):
    """Floats of scratch one RK4 step of a flat state of `size` (n links) works in (see `_step_into`)."""
    return 2 * size + 4 * n + 3 + work_size(n) + 18


@njit(cache=True, _nrt=False)
def _step_into(y0, y1, buffer, dt, thrust, moment, wind, links, node_mass, scal, J, J_inv, gear, reeling,
               reel_accel, density, span_base, drag_per_length, drum, moving, track):
    """`_rk4` in the arrays it is given: the new state into y1 (not y0), every intermediate in `buffer`
    (step_buffer_size floats). Allocation-free (see the note above `rates`). Returns (status, index).
    """
    size = y0.shape[0]
    n = (size - 18) // 6
    _copy_into(y0, y1)
    if not (dt > 0.0 and math.isfinite(dt) and math.isfinite(thrust) and math.isfinite(reel_accel)
            and math.isfinite(moment[0]) and math.isfinite(moment[1]) and math.isfinite(moment[2])):
        return BAD_INPUT, -1
    stage_y = buffer[0:size]
    k = buffer[size:2 * size]
    _copy_into(y0, stage_y)
    stage_views = _views(stage_y, n)
    # A state that arrives broken is named as it is: one step later the NaN is everywhere (stage_y is
    # y0 here: its views serve the check too).
    r0, v0, R0, o0, Q0, W0 = stage_views
    status, index = check_finite(r0, v0, R0, o0, Q0, W0)
    if status == OK and reeling and not (math.isfinite(y0[size - 2]) and math.isfinite(y0[size - 1])):
        status, index = NONFINITE_TETHER, n - 1
    if status != OK:
        return status, index
    rate_views = _views(k, n)
    at = 2 * size
    accel = buffer[at:at + 3 * (n + 1)].reshape((n + 1, 3))
    tension = buffer[at + 3 * (n + 1):at + 4 * n + 3]
    at += 4 * n + 3
    work = _carve_work(buffer[at:at + work_size(n)], n)
    projection_scratch = buffer[at + work_size(n):at + work_size(n) + 18]
    known_accel = reel_accel
    compliance = 0.0
    for stage in range(4):
        if moving:
            row = 0 if stage == 0 else (1 if stage < 3 else 2)
            for a in range(3):
                scal[F.ANCHOR_X + a] = track[row, a]
                scal[F.ANCHOR_VX + a] = track[row, 3 + a]
        if reeling:
            length = stage_y[size - 2]
            links[n - 1, F.LINK_LENGTH] = length
            links[n - 1, F.LINK_DRAG] = drag_per_length * length
            node_mass[n - 1] = span_base + density * length
            if drum[0] > 0.0:
                inertia = drum[0] - drum[1] * length
                compliance = drum[2] * drum[2] / inertia
                known_accel = (drum[2] * drum[3] - drum[4] * stage_y[size - 1]) / inertia
        _state_rates(stage_y, k, stage_views, rate_views, n, thrust, moment, wind, links, node_mass, scal,
                     J, J_inv, gear, work, accel, tension, reeling, known_accel, density, compliance)
        weight = dt / 6.0 if stage == 0 or stage == 3 else dt / 3.0
        h = 0.5 * dt if stage < 2 else dt
        for i in range(size):
            y1[i] += weight * k[i]
            stage_y[i] = y0[i] + h * k[i]
    r_n, v_n, R_n, o_n, Q_n, W_n = _views(y1, n)
    status, index = check_finite(r_n, v_n, R_n, o_n, Q_n, W_n)
    if status == OK:
        project(R_n, Q_n, W_n, projection_scratch)
    return status, index


@njit(cache=True)
def _rk4(y0, y1, dt, thrust, moment, wind, links, node_mass, scal, J, J_inv, gear, reeling, reel_accel,
         density, span_base, drag_per_length, drum, moving, track):
    """Classical RK4 of the flat state, then projection; the reeling variant also carries (l, l-dot)
    in the last two entries and sets the last link's length, drag and inboard mass at every stage.

    drum = (inertia at l = 0, inertia lost per metre of l, radius, motor torque, viscous drag): when its
    first entry is > 0, l-ddot comes from the drum, I(l) l-ddot / r = r t_n + torque - drag l-dot / r,
    instead of `reel_accel` (docs/physics.md, section 9).

    When `moving`, the anchor rides a base: `track` rows 0, 1, 2 are its (position, velocity) at the
    stage times t, t + dt/2, t + dt (base_motion.anchor_track), set into a copy of the scalars at each
    stage (docs/physics.md, section 10).

    The new state goes into y1 (a buffer other than y0: y0 itself when a status other than OK says the
    step was not taken, the unprojected result when the step left the finite numbers); returns (status,
    index). This function makes the step's only allocations; `_step_into` does the arithmetic.
    """
    size = y0.shape[0]
    n = (size - 18) // 6
    if reeling:  # the last link's row and node n-1's mass follow l(t): work on copies
        links = links.copy()
        node_mass = node_mass.copy()
    if moving:
        scal = scal.copy()
    return _step_into(y0, y1, np.zeros(step_buffer_size(size, n)), dt, thrust, moment, wind, links,
                      node_mass, scal, J, J_inv, gear, reeling, reel_accel, density, span_base,
                      drag_per_length, drum, moving, track)


@njit(cache=True)
def tether_observables(y, thrust, moment, wind, links, node_mass, scal, J, J_inv, gear, reeling, reel_rate,
                       nodes, on_vehicle, on_last_node):
    """What the ground truth reports of the tether, in one call: node positions (n+1, 3), the tether's
    force on the vehicle (t_1 q_1 + s_1) and the anchor segment's force on the last node. Written into
    the output arrays.

    The same arithmetic, in the same order, as TetheredMulticopter.node_positions, tether_force and
    anchor_force (numpy's cumulative sums first, then the vehicle's position added),
    so every value is bit-identical to theirs; one call instead of some thirty numpy calls, which cost
    more than the arithmetic when caches are cold between samples.
    """
    n = links.shape[0]
    r, v, R, omega = y[0:3], y[3:6], y[6:15].reshape((3, 3)), y[15:18]
    Q, W = y[18:18 + 3 * n].reshape((n, 3)), y[18 + 3 * n:18 + 6 * n].reshape((n, 3))
    velocities = np.empty((n + 1, 3))
    for a in range(3):
        nodes[0, a] = r[a]
        velocities[0, a] = v[a]
        step_sum = rate_sum = 0.0
        for i in range(n):
            length = links[i, F.LINK_LENGTH]
            if a == 0:
                rel = W[i, 1] * Q[i, 2] - W[i, 2] * Q[i, 1]
            elif a == 1:
                rel = W[i, 2] * Q[i, 0] - W[i, 0] * Q[i, 2]
            else:
                rel = W[i, 0] * Q[i, 1] - W[i, 1] * Q[i, 0]
            rel *= length
            if reeling and i == n - 1:
                rel += reel_rate * Q[i, a]
            step = Q[i, a] * length
            step_sum = step if i == 0 else step_sum + step  # numpy's cumsum starts from the first term
            rate_sum = rel if i == 0 else rate_sum + rel
            nodes[i + 1, a] = r[a] + step_sum
            velocities[i + 1, a] = v[a] + rate_sum
    work = make_work(n)
    accel, d_omega, d_w, tension = np.empty((n + 1, 3)), np.empty(3), np.empty((n, 3)), np.empty(n)
    rates(r, v, R, omega, Q, W, thrust, moment, wind, links, node_mass, scal, J, J_inv, gear, work,
          accel, d_omega, d_w, tension, reeling, reel_rate, 0.0, 0.0, 0.0)
    shear = work[4]
    for a in range(3):
        on_vehicle[a] = tension[0] * Q[0, a] + shear[0, a]
    force = np.zeros((n + 1, 3))
    on_last_node[:] = 0.0
    if scal[F.ANCHOR] != 0.0:
        F.anchor_force(nodes, velocities, scal, force)
        for a in range(3):
            on_last_node[a] = force[n, a]


# The entry points write the new state into `out` (and return the status codes) rather than return a
# new array: numba boxing an array it allocated into a numpy object costs about 1 us a call, more than
# Python allocating it (np.empty, 0.2 us).
@njit(cache=True, _nrt=False)
def rk4_step(y0, dt, thrust, moment, wind, links, node_mass, scal, J, J_inv, gear, out, buffer):
    """One classical RK4 step of the flat state y (see state.py), then projection onto the manifold.

    Writes the new flat state into `out` (y0's shape, not y0 itself; see `_rk4` for what it holds when
    the status is not OK) and returns (status code, the index it concerns). `buffer` is the step's
    scratch, step_buffer_size(y0.shape[0], n) floats or more (BAD_INPUT if fewer): the caller gives
    it, so that this entry point, the one a Python loop calls, runs without numba's reference counting
    from its arguments on (a third of its call overhead; see the note above `rates`).
    """
    size = y0.shape[0]
    if buffer.shape[0] < step_buffer_size(size, (size - 18) // 6) or out.shape[0] != size:
        return BAD_INPUT, -1
    return _fixed_base_step(y0, out, buffer, dt, thrust, moment, wind, links, node_mass, scal, J, J_inv, gear)


@njit(cache=True, inline="always")
def _fixed_base_step(y0, y1, buffer, dt, thrust, moment, wind, links, node_mass, scal, J, J_inv, gear):
    """`_step_into` on a fixed base without reeling: drum and track are not read there, so views of the
    buffer stand in for them (no allocation)."""
    return _step_into(y0, y1, buffer, dt, thrust, moment, wind, links, node_mass, scal, J, J_inv, gear,
                      False, 0.0, 0.0, 0.0, 0.0, buffer[0:5], False, buffer[0:18].reshape((3, 6)))


@njit(cache=True)
def rk4_frame(y0, dt, commands, speeds, alpha, alpha_down, max_thrust, health, allocation, winds, links,
              node_mass, scal, J, J_inv, gear, out, speeds_out, wrench_out):
    """A sensor frame in one call: for each row of `winds` (one per step), the rotor lag one step on
    toward `commands`, their wrench, then rk4_step with it; the same arithmetic as the loop of
    Rotors.step, Rotors.wrench and rk4_step it replaces, without a Python round trip per step.

    Writes the state, the rotor speeds and the wrench (thrust, moment) of the last step taken into
    `out`, `speeds_out` and `wrench_out` (a status other than OK stops the frame there) and returns
    (status, index, steps taken).
    """
    size = y0.shape[0]
    buffer = np.zeros(step_buffer_size(size, (size - 18) // 6))  # one scratch for the frame's steps
    y = y0
    w = np.zeros(4)
    status, index, taken = OK, -1, winds.shape[0]
    for k in range(winds.shape[0]):
        speeds = lagged_speeds(commands, speeds, alpha, alpha_down)
        w = rotor_wrench(speeds, max_thrust, health, allocation)
        following = np.empty(size)
        status, index = _fixed_base_step(y, following, buffer, dt, w[0], w[1:4].copy(), winds[k], links,
                                         node_mass, scal, J, J_inv, gear)
        y = following
        if status != OK:
            taken = k + 1
            break
    _copy_into(y, out)
    _copy_into(speeds, speeds_out)
    _copy_into(w, wrench_out)
    return status, index, taken


@njit(cache=True)
def rk4_step_moving(y0, dt, thrust, moment, wind, links, node_mass, scal, J, J_inv, gear, track, out):
    """rk4_step with the anchor on a moving base: `track` (3, 6) is its position and velocity at the
    stage times t, t + dt/2, t + dt (vehicle_model.base_motion.anchor_track)."""
    return _rk4(y0, out, dt, thrust, moment, wind, links, node_mass, scal, J, J_inv, gear, False, 0.0, 0.0,
                0.0, 0.0, np.zeros(5), True, track)


@njit(cache=True)
def rk4_step_reeling(y0, dt, thrust, moment, wind, links, node_mass, scal, J, J_inv, gear, reel_accel,
                     density, span_base, drag_per_length, drum, out):
    """One RK4 step with the last link paid out or reeled in: y ends with (l, l-dot) and l-ddot =
    `reel_accel` is held over the step, or comes from the `drum` (see _rk4). Node n-1 has mass
    span_base + density l, the last link the drag drag_per_length l (docs/physics.md, section 8). Same
    output and returns as rk4_step.
    """
    return _rk4(y0, out, dt, thrust, moment, wind, links, node_mass, scal, J, J_inv, gear, True, reel_accel,
                density, span_base, drag_per_length, drum, False, np.zeros((3, 6)))


@njit(cache=True)
def rk4_step_reeling_moving(y0, dt, thrust, moment, wind, links, node_mass, scal, J, J_inv, gear,
                            reel_accel, density, span_base, drag_per_length, drum, track, out):
    """rk4_step_reeling with the drum on a moving base (`track` as in rk4_step_moving)."""
    return _rk4(y0, out, dt, thrust, moment, wind, links, node_mass, scal, J, J_inv, gear, True, reel_accel,
                density, span_base, drag_per_length, drum, True, track)


@njit(cache=True, inline="always")
def check_finite(r, v, R, omega, Q, W):
    for a in range(3):
        if not (math.isfinite(r[a]) and math.isfinite(v[a])):
            return NONFINITE_VEHICLE, a
        if not math.isfinite(omega[a]):
            return NONFINITE_ATTITUDE, a
        for b in range(3):
            if not math.isfinite(R[a, b]):
                return NONFINITE_ATTITUDE, a
    for i in range(Q.shape[0]):
        for a in range(3):
            if not (math.isfinite(Q[i, a]) and math.isfinite(W[i, a])):
                return NONFINITE_TETHER, i
    return OK, -1

"""External forces, one plainly named function per force family (compiled with numba).

Every function adds into preallocated arrays: `force` is (n+1, 3) in NED, row 0 the vehicle, and
`body_moment` is the moment on the vehicle in body FRD axes. Positions and velocities are the
nodes' (n+1, 3) NED arrays, row 0 the vehicle's centre of mass.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

# Layout of the scalar parameter vector shared by the compiled kernels (see model._pack_scalars).
GRAVITY = 0
VEHICLE_MASS = 1
VEHICLE_DRAG = 2  # 0.5 rho Cd A (kg/m)
GROUND = 3  # 1.0 when the ground is present
GEAR_STIFFNESS = 4
GEAR_DAMPING = 5
GEAR_FRICTION = 6
NODE_CONTACT_K = 7  # omega^2 (1/s^2), multiplied by the node mass
NODE_CONTACT_C = 8  # 2 zeta omega (1/s), multiplied by the node mass
NODE_FRICTION = 9
FRICTION_VELOCITY = 10
ANCHOR = 11  # 1.0 when the last node is anchored
ANCHOR_X = 12
ANCHOR_Y = 13
ANCHOR_Z = 14
ANCHOR_STIFFNESS = 15
ANCHOR_DAMPING = 16
ANCHOR_LENGTH = 17
TETHER_MODEL = 18  # 0 geometric, 1 paper
PAPER_EPSILON = 19
ANCHOR_VX = 20  # the anchor's velocity (m/s, NED): 0 on a fixed base, the base's on a moving one
ANCHOR_VY = 21
ANCHOR_VZ = 22
N_SCALARS = 23

# Columns of the per-link table: one row per link i (1..n), describing link i and node i.
LINK_MASS = 0  # kg, node i
LINK_LENGTH = 1  # m
LINK_STIFFNESS = 2  # N m/rad, joint i-1 (row 0: the root joint)
LINK_DAMPING = 3  # N m s/rad, joint i-1
LINK_DRAG = 4  # 0.5 rho Cd d l (kg/m), node i
N_LINK_COLUMNS = 5


@njit(cache=True, inline="always")
def thrust_and_gravity(R, thrust, node_mass, g, force):
    """Rotor thrust -f R e3 on the vehicle, gravity m g e3 on every node."""
    for axis in range(3):
        force[0, axis] -= thrust * R[axis, 2]
    for k in range(node_mass.shape[0]):
        force[k, 2] += node_mass[k] * g


@njit(cache=True, inline="always")
def quadratic_drag(vel, wind, vehicle_drag, links, force):
    """-0.5 rho Cd A |v - wind| (v - wind) on the vehicle and on every node."""
    for k in range(vel.shape[0]):
        coef = vehicle_drag if k == 0 else links[k - 1, LINK_DRAG]
        if coef == 0.0:
            continue
        ux = vel[k, 0] - wind[0]
        uy = vel[k, 1] - wind[1]
        uz = vel[k, 2] - wind[2]
        speed = math.sqrt(ux * ux + uy * uy + uz * uz)
        force[k, 0] -= coef * speed * ux
        force[k, 1] -= coef * speed * uy
        force[k, 2] -= coef * speed * uz


@njit(cache=True, inline="always")
def _friction(normal, mu, vx, vy, v_eps):
    """Coulomb friction smoothed below v_eps: magnitude mu N |v| / sqrt(|v|^2 + v_eps^2)."""
    scale = mu * normal / math.sqrt(vx * vx + vy * vy + v_eps * v_eps)
    return -scale * vx, -scale * vy


@njit(cache=True, inline="always")
def gear_contact(r, v, R, omega, gear, k, c, mu, v_eps, force, body_moment):
    """Landing-gear feet against the ground z = 0: spring-damper normal force, smoothed friction."""
    for f in range(gear.shape[0]):
        px, py, pz = gear[f, 0], gear[f, 1], gear[f, 2]
        # Foot position and velocity in NED: r + R p, v + R (omega x p).
        wx = omega[1] * pz - omega[2] * py
        wy = omega[2] * px - omega[0] * pz
        wz = omega[0] * py - omega[1] * px
        ax = R[0, 0] * px + R[0, 1] * py + R[0, 2] * pz
        ay = R[1, 0] * px + R[1, 1] * py + R[1, 2] * pz
        az = R[2, 0] * px + R[2, 1] * py + R[2, 2] * pz
        depth = r[2] + az
        if depth <= 0.0:
            continue
        ux = v[0] + R[0, 0] * wx + R[0, 1] * wy + R[0, 2] * wz
        uy = v[1] + R[1, 0] * wx + R[1, 1] * wy + R[1, 2] * wz
        uz = v[2] + R[2, 0] * wx + R[2, 1] * wy + R[2, 2] * wz
        normal = k * depth + c * uz
        if normal <= 0.0:
            continue
        fx, fy = _friction(normal, mu, ux, uy, v_eps)
        fz = -normal
        force[0, 0] += fx
        force[0, 1] += fy
        force[0, 2] += fz
        # Moment (R p) x F in NED, then into body axes with R^T.
        mx = ay * fz - az * fy
        my = az * fx - ax * fz
        mz = ax * fy - ay * fx
        body_moment[0] += R[0, 0] * mx + R[1, 0] * my + R[2, 0] * mz
        body_moment[1] += R[0, 1] * mx + R[1, 1] * my + R[2, 1] * mz
        body_moment[2] += R[0, 2] * mx + R[1, 2] * my + R[2, 2] * mz


@njit(cache=True, inline="always")
def node_ground_contact(pos, vel, node_mass, k_per_kg, c_per_kg, mu, v_eps, force):
    """Tether nodes lying on the ground: mass-scaled spring-damper normal force, smoothed friction."""
    for node in range(1, pos.shape[0]):
        depth = pos[node, 2]
        if depth <= 0.0:
            continue
        m = node_mass[node]
        normal = m * (k_per_kg * depth + c_per_kg * vel[node, 2])
        if normal <= 0.0:
            continue
        fx, fy = _friction(normal, mu, vel[node, 0], vel[node, 1], v_eps)
        force[node, 0] += fx
        force[node, 1] += fy
        force[node, 2] -= normal


@njit(cache=True, inline="always")
def anchor_force(pos, vel, scal, force):
    """The last node tied to the anchor point by an elastic segment that pulls only when stretched.

    The anchor may move (a truck, a ship): its damper acts on the rate of stretch, the last node's
    velocity relative to the anchor's (docs/physics.md, section 10). Returns the segment's tension (N),
    the magnitude of the force on the anchor.
    """
    last = pos.shape[0] - 1
    dx = pos[last, 0] - scal[ANCHOR_X]
    dy = pos[last, 1] - scal[ANCHOR_Y]
    dz = pos[last, 2] - scal[ANCHOR_Z]
    dist = math.sqrt(dx * dx + dy * dy + dz * dz)
    stretch = dist - scal[ANCHOR_LENGTH]
    if stretch <= 0.0 or dist == 0.0:
        return 0.0
    ux, uy, uz = dx / dist, dy / dist, dz / dist
    rate = ux * (vel[last, 0] - scal[ANCHOR_VX]) + uy * (vel[last, 1] - scal[ANCHOR_VY]) \
        + uz * (vel[last, 2] - scal[ANCHOR_VZ])
    tension = scal[ANCHOR_STIFFNESS] * stretch + scal[ANCHOR_DAMPING] * rate
    if tension <= 0.0:
        return 0.0
    force[last, 0] -= tension * ux
    force[last, 1] -= tension * uy
    force[last, 2] -= tension * uz
    return tension


def anchor_energy(node_positions: np.ndarray, anchor: np.ndarray | None, stiffness: float,
                  rest_length: float) -> float:
    """Elastic energy of the anchor segment (J): 0.5 k (d - L0)^2 when stretched, else 0."""
    if anchor is None:
        return 0.0
    stretch = float(np.linalg.norm(node_positions[-1] - anchor)) - rest_length
    return 0.5 * stiffness * stretch**2 if stretch > 0.0 else 0.0

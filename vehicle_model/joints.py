"""Joint springs and dampers of the tether, as moments on the links (compiled with numba).

Both variants of docs/physics.md produce `tau` (n, 3): the total joint moment on each link in NED,
and `root_moment` (3,): the moment the root joint exerts on the vehicle in NED. One solver then
serves both, because a moment tau on link i enters the dynamics only as the shear (q_i x tau)/l_i.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from vehicle_model.forces import LINK_DAMPING, LINK_STIFFNESS

# Below this sin(theta) = s, theta/sin(theta) is evaluated by its series 1 + s^2/6 (exact to round-off).
_SMALL_ANGLE = 1e-4

# The bending law is 0.5 k theta^2 up to FOLD_ONSET; beyond it the factor rho = theta / sin(theta) of
# the moment -k rho (a x b) continues as its tangent line in cos(theta), so that the moment stays finite
# and smooth through the fold at 180 deg (docs/physics.md, section 3). The law is C^1 in the moment.
FOLD_ONSET = 2.0 * math.pi / 3.0
_FOLD_COS = math.cos(FOLD_ONSET)
_FOLD_SIN = math.sin(FOLD_ONSET)
_FOLD_RHO = FOLD_ONSET / _FOLD_SIN
# d rho / d cos(theta) at the onset: -(sin - theta cos) / sin^3.
_FOLD_SLOPE = -(_FOLD_SIN - FOLD_ONSET * _FOLD_COS) / _FOLD_SIN**3


def bending_energy_per_stiffness(theta: np.ndarray | float) -> np.ndarray:
    """V(theta) / k of the bending law: theta^2 / 2, then the integral of the continued moment (J per N m)."""
    theta = np.asarray(theta, dtype=float)
    c = np.cos(theta)
    beyond = 0.5 * FOLD_ONSET**2 + _FOLD_RHO * (_FOLD_COS - c) - 0.5 * _FOLD_SLOPE * (c - _FOLD_COS) ** 2
    return np.where(theta <= FOLD_ONSET, 0.5 * theta**2, beyond)


@njit(cache=True, inline="always")
def _bend(ax, ay, az, bx, by, bz, k, c, dwx, dwy, dwz, out):
    """Moment on the outer member b of a joint: -k rho (a x b) - c dw, rho = theta / sin theta up to
    FOLD_ONSET (the moment -k theta e, e = (a x b)/|a x b|), its tangent line in cos theta beyond.

    theta / sin theta is smooth through the straight configuration, the continuation through the fold.
    Returns cos(theta).
    """
    cx = ay * bz - az * by
    cy = az * bx - ax * bz
    cz = ax * by - ay * bx
    s = math.sqrt(cx * cx + cy * cy + cz * cz)
    cos_t = ax * bx + ay * by + az * bz
    if cos_t < _FOLD_COS:
        ratio = _FOLD_RHO + _FOLD_SLOPE * (cos_t - _FOLD_COS)
    elif s < _SMALL_ANGLE:  # theta^2 = s^2 (1 + s^2 / 3 + ...): the series needs no arctangent
        ratio = 1.0 + s * s / 6.0
    else:
        ratio = math.atan2(s, cos_t) / s
    out[0] = -k * ratio * cx - c * dwx
    out[1] = -k * ratio * cy - c * dwy
    out[2] = -k * ratio * cz - c * dwz
    return cos_t


@njit(cache=True, inline="always")
def geometric_joint_moments(R, omega, Q, W, links, tau, root_moment, scratch):
    """Frame-invariant bending: energy 0.5 k theta^2 on the angle between neighbours.

    Joint 0 ties link 1 to the body down axis R e3; its damper acts on R Omega - w_1.
    Returns the smallest cos(theta) over the joints that have a spring.
    """
    n = Q.shape[0]
    worst = 1.0
    for i in range(n):
        tau[i, 0] = 0.0
        tau[i, 1] = 0.0
        tau[i, 2] = 0.0
    for a in range(3):
        root_moment[a] = 0.0
    if n == 0:
        return worst
    k0 = links[0, LINK_STIFFNESS]
    c0 = links[0, LINK_DAMPING]
    if k0 != 0.0 or c0 != 0.0:
        # Vehicle angular velocity in NED: R Omega.
        ox = R[0, 0] * omega[0] + R[0, 1] * omega[1] + R[0, 2] * omega[2]
        oy = R[1, 0] * omega[0] + R[1, 1] * omega[1] + R[1, 2] * omega[2]
        oz = R[2, 0] * omega[0] + R[2, 1] * omega[1] + R[2, 2] * omega[2]
        # Only the turn across link 1 is damped: a link has no spin of its own, so the vehicle turning
        # about q_1 (yaw over a hanging tether) moves nothing and would otherwise meet an unreacted moment.
        along = ox * Q[0, 0] + oy * Q[0, 1] + oz * Q[0, 2]
        ox -= along * Q[0, 0]
        oy -= along * Q[0, 1]
        oz -= along * Q[0, 2]
        cos_t = _bend(R[0, 2], R[1, 2], R[2, 2], Q[0, 0], Q[0, 1], Q[0, 2], k0, c0,
                      W[0, 0] - ox, W[0, 1] - oy, W[0, 2] - oz, scratch)
        if k0 != 0.0 and cos_t < worst:
            worst = cos_t
        for a in range(3):
            tau[0, a] += scratch[a]
            root_moment[a] -= scratch[a]
    for j in range(1, n):
        k = links[j, LINK_STIFFNESS]
        c = links[j, LINK_DAMPING]
        if k == 0.0 and c == 0.0:
            continue
        cos_t = _bend(Q[j - 1, 0], Q[j - 1, 1], Q[j - 1, 2], Q[j, 0], Q[j, 1], Q[j, 2], k, c,
                      W[j, 0] - W[j - 1, 0], W[j, 1] - W[j - 1, 1], W[j, 2] - W[j - 1, 2], scratch)
        if k != 0.0 and cos_t < worst:
            worst = cos_t
        for a in range(3):
            tau[j, a] += scratch[a]
            tau[j - 1, a] -= scratch[a]
    return worst


@njit(cache=True)
def regularised_polar_angle(sin_theta, cos_theta, epsilon):
    """phi(theta) with dphi/dtheta = sin^2/(sin^2 + eps^2): the polar angle, flattened near the vertical.

    Closed form: phi = theta - eps/sqrt(1 + eps^2) atan2(sqrt(1 + eps^2) sin, eps cos), continuous
    on [0, pi]. Far from the vertical phi = theta (1 - O(eps)); at the vertical its gradient vanishes,
    so the moment -dV/dphi dphi/dtheta / sin stays finite.
    """
    c = math.sqrt(1.0 + epsilon * epsilon)
    theta = math.atan2(sin_theta, cos_theta)
    return theta - epsilon / c * math.atan2(c * sin_theta, epsilon * cos_theta)


@njit(cache=True, inline="always")
def paper_joint_moments(Q, W, links, epsilon, tau, polar, polar_rate, axis):
    """The paper's Eqs. (8) and (15), read consistently: springs and dampers on polar-angle differences.

    Energy 0.5 sum_j k_j (phi_j - phi_{j+1})^2 with phi_0 = 0, dissipation likewise on the rates, where
    phi is the regularised polar angle (see `regularised_polar_angle`): a rotation xi_i of link i changes
    it by -u_i . xi_i with u_i = (q_i x e3) sin/(sin^2 + eps^2), which fades at the vertical instead of
    blowing up like (q_i x e3)/sin. Springs and dampers both use the same phi, so the springs are exactly
    conservative and the dampers exactly dissipative.
    """
    n = Q.shape[0]
    for i in range(n):
        cx = Q[i, 1]  # q x e3 = (q_y, -q_x, 0)
        cy = -Q[i, 0]
        s = math.sqrt(cx * cx + cy * cy)
        scale = s / (s * s + epsilon * epsilon)
        axis[i, 0] = cx * scale
        axis[i, 1] = cy * scale
        axis[i, 2] = 0.0
        polar[i] = regularised_polar_angle(s, Q[i, 2], epsilon)
        polar_rate[i] = -(axis[i, 0] * W[i, 0] + axis[i, 1] * W[i, 1])
    for i in range(n):
        # d/dtheta_i of the energy, and d/dtheta_i' of the dissipation (joint i-1 and joint i).
        prev = polar[i - 1] if i > 0 else 0.0
        prev_rate = polar_rate[i - 1] if i > 0 else 0.0
        g = links[i, LINK_STIFFNESS] * (polar[i] - prev)
        h = links[i, LINK_DAMPING] * (polar_rate[i] - prev_rate)
        if i + 1 < n:
            g -= links[i + 1, LINK_STIFFNESS] * (polar[i + 1] - polar[i])
            h -= links[i + 1, LINK_DAMPING] * (polar_rate[i + 1] - polar_rate[i])
        for a in range(3):
            tau[i, a] = (g + h) * axis[i, a]


def geometric_joint_energy(attitude: np.ndarray, Q: np.ndarray, stiffness: np.ndarray) -> float:
    """sum_j k_j V(theta_j) (0.5 k theta^2 below FOLD_ONSET), joint 0 against the body down axis (J)."""
    if len(Q) == 0:
        return 0.0
    inner = np.vstack([attitude[:, 2][None, :], Q[:-1]])
    cross = np.linalg.norm(np.cross(inner, Q), axis=1)
    theta = np.arctan2(cross, np.einsum("ij,ij->i", inner, Q))
    return float(np.sum(stiffness * bending_energy_per_stiffness(theta)))


def paper_joint_energy(Q: np.ndarray, stiffness: np.ndarray, epsilon: float) -> float:
    """0.5 sum_j k_j (phi_j - phi_{j+1})^2 on regularised polar angles, phi_0 = 0 (J)."""
    if len(Q) == 0:
        return 0.0
    polar = np.array([regularised_polar_angle(float(np.hypot(q[0], q[1])), float(q[2]), epsilon) for q in Q])
    diff = polar - np.concatenate([[0.0], polar[:-1]])
    return float(0.5 * np.sum(stiffness * diff**2))

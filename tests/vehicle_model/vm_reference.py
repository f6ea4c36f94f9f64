"""An independent formulation of the tethered multicopter, for cross-checking vehicle_model.

Maximal coordinates: every node is a free point mass, the vehicle a free rigid body; the links are
holonomic constraints |p_i - p_{i-1}|^2 = l_i^2 held by Lagrange multipliers (a dense KKT system solved
with numpy, with Baumgarte stabilisation). Bending forces are the negative gradient of the potential
0.5 k theta^2 written on the node positions (and on the body down axis for the root joint); damping
forces come from the Rayleigh function written on node velocities. Nothing here is shared with the
model's node/tension formulation: the two meet only in the physics they are meant to describe
(PHYSICS.md, "geometric" variant). Integrated by scipy's DOP853 at tight tolerances.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.integrate import solve_ivp

from vehicle_model.joints import FOLD_ONSET  # the law's one parameter; the law is written out below

# Beyond FOLD_ONSET the bending energy is a quadratic in c = cos(theta) continuing 0.5 theta^2 with its
# value, slope and curvature in c: f(c) = f0 + f1 (c - c0) + 0.5 f2 (c - c0)^2 (per unit stiffness).
_C0 = float(np.cos(FOLD_ONSET))
_S0 = float(np.sin(FOLD_ONSET))
_F0 = 0.5 * FOLD_ONSET**2
_F1 = -FOLD_ONSET / _S0  # d(theta^2/2)/dc = theta dtheta/dc = -theta / sin
_F2 = (_S0 - FOLD_ONSET * _C0) / _S0**3  # d/dc of -theta / sin(theta)


def skew(x: np.ndarray) -> np.ndarray:
    """hat(x) @ y == cross(x, y)."""
    return np.array([[0.0, -x[2], x[1]], [x[2], 0.0, -x[0]], [-x[1], x[0], 0.0]])


def angle(u: np.ndarray, v: np.ndarray) -> float:
    """Angle between two non-zero vectors, accurate at 0 and pi."""
    return float(np.arctan2(np.linalg.norm(np.cross(u, v)), u @ v))


def bend_energy(theta: float) -> float:
    """Bending energy per unit stiffness: 0.5 theta^2 up to FOLD_ONSET, then the quadratic in cos."""
    if theta <= FOLD_ONSET:
        return 0.5 * theta**2
    dc = float(np.cos(theta)) - _C0
    return _F0 + _F1 * dc + 0.5 * _F2 * dc * dc


def angle_energy_gradient(u: np.ndarray, v: np.ndarray, k: float) -> tuple[np.ndarray, np.ndarray]:
    """Gradient of k bend_energy(theta(u, v)) with respect to u and to v (u, v need not be unit vectors).

    With s = |u x v|, c = u.v: d theta = (c ds - s dc) / (|u|^2 |v|^2); multiplying by theta makes
    theta/s finite at s = 0, so the straight configuration is handled without a special case. Beyond
    the onset the energy is a function of the normalised cosine, differentiated as such.
    """
    nu, nv = float(np.linalg.norm(u)), float(np.linalg.norm(v))
    cos_n = float(u @ v) / (nu * nv)
    if cos_n < _C0:
        slope = k * (_F1 + _F2 * (cos_n - _C0))
        return slope * (v / (nu * nv) - cos_n * u / nu**2), slope * (u / (nu * nv) - cos_n * v / nv**2)
    cross = np.cross(u, v)
    s = float(np.linalg.norm(cross))
    c = float(u @ v)
    theta = float(np.arctan2(s, c))
    ratio = theta / s if s > 1e-300 else 1.0 / c  # theta / s; the limit is 1 / c at theta = 0
    scale = k / (float(u @ u) * float(v @ v))
    grad_v = scale * (ratio * c * np.cross(cross, u) - theta * s * u)
    grad_u = scale * (ratio * c * np.cross(v, cross) - theta * s * v)
    return grad_u, grad_v


@dataclass(frozen=True)
class Chain:
    """Parameters of the maximal-coordinate reference (SI units, NED)."""

    vehicle_mass: float
    inertia: np.ndarray  # (3, 3) body
    node_mass: np.ndarray  # (n,)
    link_length: np.ndarray  # (n,)
    stiffness: np.ndarray  # (n,): joint 0 (root, body down axis to link 1), then joints 1..n-1
    damping: np.ndarray  # (n,)
    gravity: float
    # Optional: the last node tied to `anchor` by a spring-damper that only pulls (NED point, N/m, N s/m).
    anchor: np.ndarray | None = None
    anchor_stiffness: float = 0.0
    anchor_damping: float = 0.0
    # Optional prescribed last-link length l(t) = l0 + rate t + accel t^2 / 2, cable of `density` (kg/m) on
    # node n-1, whose mass is span_base + density l(t); paid-out cable arrives with velocity -l-dot q_n.
    reel: tuple[float, float, float, float, float] | None = None  # (l0, rate, accel, density, span_base)

    @property
    def links(self) -> int:
        return len(self.link_length)

    @property
    def masses(self) -> np.ndarray:
        return np.concatenate([[self.vehicle_mass], self.node_mass])

    def reel_length(self, t: float) -> tuple[float, float, float]:
        """(l, l-dot, l-ddot) of the last link at time t."""
        l0, rate, accel, _, _ = self.reel
        return l0 + rate * t + 0.5 * accel * t * t, rate + accel * t, accel

    def masses_at(self, t: float) -> np.ndarray:
        masses = self.masses
        if self.reel is not None:
            masses[-2] = self.reel[4] + self.reel[3] * self.reel_length(t)[0]
        return masses


def bending_energy(chain: Chain, P: np.ndarray, R: np.ndarray) -> float:
    """0.5 sum_j k_j theta_j^2 from the node positions P (n+1, 3) and the attitude R."""
    d = np.diff(P, axis=0)
    energy = chain.stiffness[0] * bend_energy(angle(R[:, 2], d[0]))
    for j in range(1, chain.links):
        energy += chain.stiffness[j] * bend_energy(angle(d[j - 1], d[j]))
    return energy


def bending_forces(chain: Chain, P: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forces -dV/dP on the nodes (n+1, 3) and the body-axis torque -dV/d(eta) on the vehicle."""
    d = np.diff(P, axis=0)
    force = np.zeros_like(P)
    b = R[:, 2]
    grad_b, grad_d = angle_energy_gradient(b, d[0], chain.stiffness[0])
    force[1] -= grad_d
    force[0] += grad_d
    # A body rotation eta (body axes) moves b by (R eta) x b: dV = (R eta) . (b x dV/db).
    torque = -R.T @ np.cross(b, grad_b)
    for j in range(1, chain.links):
        grad_u, grad_v = angle_energy_gradient(d[j - 1], d[j], chain.stiffness[j])
        force[j + 1] -= grad_v
        force[j] += grad_v - grad_u
        force[j - 1] += grad_u
    return force, torque


def link_angular_velocities(P: np.ndarray, V: np.ndarray) -> np.ndarray:
    """w_i = d_i x (v_i - v_{i-1}) / |d_i|^2, the angular velocity of each rod (NED)."""
    d = np.diff(P, axis=0)
    dv = np.diff(V, axis=0)
    return np.cross(d, dv) / np.sum(d * d, axis=1)[:, None]


def damping_forces(chain: Chain, P: np.ndarray, V: np.ndarray, R: np.ndarray,
                   omega: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forces -dD/dV on the nodes and torque -dD/dOmega on the vehicle for the Rayleigh function
    D = 0.5 c_0 |P_1 R Omega - w_1|^2 + sum_j 0.5 c_j |w_{j+1} - w_j|^2.

    P_1 = I - q_1 q_1^T: the root damper resists the vehicle turning *across* link 1 only. A link has
    no spin of its own (point masses on a massless rod), so the vehicle turning about q_1 moves nothing
    in the tether and must not be damped: without P_1 a yawing vehicle over a straight hanging tether
    would lose yaw rate to a moment that nothing reacts, breaking conservation of angular momentum.
    """
    d = np.diff(P, axis=0)
    length2 = np.sum(d * d, axis=1)
    w = link_angular_velocities(P, V)
    force = np.zeros_like(P)

    def add(link: int, sign: float, x: np.ndarray, c: float) -> None:
        # The term 0.5 c |x|^2 with x containing sign * w_link, w_link = hat(d) (v_i - v_{i-1}) / |d|^2.
        push = sign * c * np.cross(d[link], x) / length2[link]
        force[link + 1] += push
        force[link] -= push

    q1 = d[0] / np.sqrt(length2[0])
    spin = R @ omega
    x = spin - (spin @ q1) * q1 - w[0]
    add(0, -1.0, x, chain.damping[0])
    torque = -chain.damping[0] * (R.T @ x)
    for j in range(1, chain.links):
        x = w[j] - w[j - 1]
        add(j, +1.0, x, chain.damping[j])
        add(j - 1, -1.0, x, chain.damping[j])
    return force, torque


class MaximalModel:
    """Right-hand side of the maximal-coordinate equations and their integration."""

    def __init__(self, chain: Chain, thrust: float, moment: np.ndarray, baumgarte: float = 20.0) -> None:
        self.chain = chain
        self.thrust = float(thrust)
        self.moment = np.asarray(moment, dtype=float)
        self.alpha = baumgarte
        n = chain.links
        self.n = n
        self.mass_vector = np.repeat(chain.masses, 3)
        self.J = np.asarray(chain.inertia, dtype=float)
        self.J_inv = np.linalg.inv(self.J)

    def unpack(self, y: np.ndarray):
        n = self.n
        k = 3 * (n + 1)
        P = y[:k].reshape(n + 1, 3)
        V = y[k:2 * k].reshape(n + 1, 3)
        R = y[2 * k:2 * k + 9].reshape(3, 3)
        omega = y[2 * k + 9:2 * k + 12]
        return P, V, R, omega

    def pack(self, P, V, R, omega) -> np.ndarray:
        return np.concatenate([np.ravel(P), np.ravel(V), np.ravel(R), np.ravel(omega)])

    def solve(self, y: np.ndarray, t: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Node accelerations (n+1, 3), body angular acceleration, Lagrange multipliers (n,)."""
        chain, n = self.chain, self.n
        P, V, R, omega = self.unpack(y)
        masses = chain.masses_at(t)
        force = np.zeros((n + 1, 3))
        force[:, 2] += masses * chain.gravity
        force[0] -= self.thrust * R[:, 2]
        bend, bend_torque = bending_forces(chain, P, R)
        damp, damp_torque = damping_forces(chain, P, V, R, omega)
        force += bend + damp
        if chain.anchor is not None:
            gap = P[-1] - chain.anchor
            dist = float(np.linalg.norm(gap))
            pull = chain.anchor_stiffness * dist + chain.anchor_damping * float(gap @ V[-1]) / dist \
                if dist > 0.0 else 0.0
            if pull > 0.0:
                force[-1] -= pull * gap / dist
        lengths = chain.link_length.astype(float).copy()
        rate = accel_l = 0.0
        if chain.reel is not None:
            lengths[-1], rate, accel_l = chain.reel_length(t)
            if rate > 0.0:  # cable joining node n-1 at the rim velocity
                u = -rate * (P[-1] - P[-2]) / np.linalg.norm(P[-1] - P[-2])
                force[-2] += chain.reel[3] * rate * (u - V[-2])
        # KKT: M a - G^T lambda = F,  G a = -|dv|^2 - 2 alpha g' - alpha^2 g.
        d = np.diff(P, axis=0)
        dv = np.diff(V, axis=0)
        size = 3 * (n + 1)
        G = np.zeros((n, size))
        for i in range(n):
            G[i, 3 * (i + 1):3 * (i + 2)] = d[i]
            G[i, 3 * i:3 * (i + 1)] = -d[i]
        g = 0.5 * (np.sum(d * d, axis=1) - lengths**2)
        g_dot = np.sum(d * dv, axis=1)
        gamma = -np.sum(dv * dv, axis=1) - 2.0 * self.alpha * g_dot - self.alpha**2 * g
        if chain.reel is not None:  # g = (|d|^2 - l^2)/2: g' = d.d' - l l', g'' = ... - l'^2 - l l''
            g_dot[-1] -= lengths[-1] * rate
            gamma[-1] = (-float(dv[-1] @ dv[-1]) + rate**2 + lengths[-1] * accel_l
                         - 2.0 * self.alpha * g_dot[-1] - self.alpha**2 * g[-1])
        kkt = np.zeros((size + n, size + n))
        kkt[:size, :size] = np.diag(np.repeat(masses, 3))
        kkt[:size, size:] = -G.T
        kkt[size:, :size] = G
        solution = np.linalg.solve(kkt, np.concatenate([force.ravel(), gamma]))
        accel = solution[:size].reshape(n + 1, 3)
        multipliers = solution[size:]
        body_torque = self.moment + bend_torque + damp_torque - np.cross(omega, self.J @ omega)
        return accel, self.J_inv @ body_torque, multipliers

    def rhs(self, t: float, y: np.ndarray) -> np.ndarray:
        _, V, R, omega = self.unpack(y)
        accel, d_omega, _ = self.solve(y, t)
        return self.pack(V, accel, R @ skew(omega), d_omega)

    def tether_force_on_vehicle(self, y: np.ndarray) -> np.ndarray:
        """m a_0 minus the vehicle's own external forces: what the tether does to the vehicle (NED)."""
        R = self.unpack(y)[2]
        accel, _, _ = self.solve(y)
        own = np.array([0.0, 0.0, self.chain.vehicle_mass * self.chain.gravity]) - self.thrust * R[:, 2]
        return self.chain.vehicle_mass * accel[0] - own

    def energy(self, y: np.ndarray) -> float:
        chain = self.chain
        P, V, R, omega = self.unpack(y)
        kinetic = 0.5 * float(np.sum(chain.masses * np.sum(V * V, axis=1)))
        kinetic += 0.5 * float(omega @ self.J @ omega)
        return kinetic - chain.gravity * float(np.sum(chain.masses * P[:, 2])) + bending_energy(chain, P, R)

    def integrate(self, y0: np.ndarray, times: np.ndarray, rtol: float = 1e-11, atol: float = 1e-12):
        """States at `times` (rows), by DOP853."""
        result = solve_ivp(self.rhs, (float(times[0]), float(times[-1])), y0, method="DOP853",
                           t_eval=times, rtol=rtol, atol=atol)
        if not result.success:
            raise RuntimeError(result.message)
        return result.y.T

"""The key test: vehicle_model against an independent maximal-coordinate formulation (vm_reference.py).

The model solves node tensions in O(n) with the links as its coordinates; the reference holds free point
masses together with Lagrange multipliers and takes the bending forces from the gradient of the
potential. Agreement of every node to 1e-6 m over 1.5 s of strongly 3-D motion means both describe the
same physics (or share a mistake in PHYSICS.md itself, which the invariant tests guard against).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation
from vm_reference import (
    Chain,
    MaximalModel,
    angle_energy_gradient,
    bending_energy,
    bending_forces,
    damping_forces,
)

from vehicle_model import Environment, State, TetheredMulticopter, TetherParams, VehicleParams

LENGTHS = np.array([0.4, 0.3, 0.5, 0.35, 0.45])
MASSES = np.array([0.1, 0.05, 0.08, 0.12, 0.06])
K, C, K0, C0 = 0.2, 0.1, 0.3, 0.05


def _case() -> tuple[TetheredMulticopter, State, float, np.ndarray, Chain]:
    """A non-planar 5-link chain, tilted spinning vehicle, springs and dampers, constant thrust and moment."""
    tether = TetherParams(links=5, node_mass=MASSES, link_length=LENGTHS, stiffness=K, damping=C,
                          root_stiffness=K0, root_damping=C0)
    env = Environment(air_density=0.0, ground_contact=False)
    model = TetheredMulticopter(VehicleParams(), tether, env)
    Q = np.array([[0.2, 0.1, 1.0], [0.5, -0.3, 0.8], [0.1, 0.6, 0.7], [-0.4, 0.2, 0.9], [0.3, 0.3, -0.2]])
    Q /= np.linalg.norm(Q, axis=1)[:, None]
    W = np.random.default_rng(3).normal(size=(5, 3))
    W -= np.sum(W * Q, axis=1)[:, None] * Q
    attitude = Rotation.from_euler("xyz", [0.2, -0.15, 0.4]).as_matrix()
    state = State(position=[0.3, -0.2, -10.0], velocity=[0.5, 0.2, -0.3], attitude=attitude,
                  body_rates=[0.4, -0.3, 0.8], link_directions=Q, link_rates=W)
    thrust = 0.8 * env.gravity * model.total_mass()
    moment = np.array([0.01, -0.02, 0.005])
    vehicle = model.vehicle
    chain = Chain(vehicle.mass, vehicle.inertia, MASSES, LENGTHS, np.array([K0, K, K, K, K]),
                  np.array([C0, C, C, C, C]), env.gravity)
    return model, state, thrust, moment, chain


def _maximal_state(ref: MaximalModel, state: State) -> np.ndarray:
    """Node positions and velocities from the link directions and rates, written out here."""
    P = np.vstack([state.position, state.position + np.cumsum(LENGTHS[:, None] * state.link_directions, 0)])
    rel = LENGTHS[:, None] * np.cross(state.link_rates, state.link_directions)
    V = np.vstack([state.velocity, state.velocity + np.cumsum(rel, 0)])
    return ref.pack(P, V, state.attitude, state.body_rates)


def test_reference_gradients_match_finite_differences() -> None:
    """The reference's analytic bending forces and torque are the gradient of its own potential."""
    _, state, _, _, chain = _case()
    ref = MaximalModel(chain, 0.0, np.zeros(3))
    P, _, R, _ = ref.unpack(_maximal_state(ref, state))
    force, torque = bending_forces(chain, P, R)
    h = 1e-6
    numeric = np.zeros_like(P)
    for node in range(P.shape[0]):
        for axis in range(3):
            plus, minus = P.copy(), P.copy()
            plus[node, axis] += h
            minus[node, axis] -= h
            difference = bending_energy(chain, plus, R) - bending_energy(chain, minus, R)
            numeric[node, axis] = -difference / (2 * h)
    assert np.max(np.abs(force - numeric)) < 1e-7
    numeric_torque = np.zeros(3)
    for axis in range(3):
        eta = np.zeros(3)
        eta[axis] = h
        plus = R @ Rotation.from_rotvec(eta).as_matrix()
        minus = R @ Rotation.from_rotvec(-eta).as_matrix()
        numeric_torque[axis] = -(bending_energy(chain, P, plus) - bending_energy(chain, P, minus)) / (2 * h)
    assert np.max(np.abs(torque - numeric_torque)) < 1e-7
    # The straight joint is not a special case: the gradient of 0.5 k theta^2 vanishes there.
    u = np.array([0.0, 0.0, 2.0])
    grad_u, grad_v = angle_energy_gradient(u, 0.5 * u, 1.0)
    assert np.allclose(grad_u, 0.0) and np.allclose(grad_v, 0.0)


def test_reference_damping_is_the_rayleigh_gradient() -> None:
    """Damping forces are -dD/dV of D = 0.5 c0 |P(R Omega) - w1|^2 + sum 0.5 c |w_{j+1} - w_j|^2 (checked by
    differentiating D numerically), and their power is -2D."""
    _, state, _, _, chain = _case()
    ref = MaximalModel(chain, 0.0, np.zeros(3))
    P, V, R, omega = ref.unpack(_maximal_state(ref, state))

    def dissipation(V_: np.ndarray, omega_: np.ndarray) -> float:
        d = np.diff(P, axis=0)
        w = np.cross(d, np.diff(V_, axis=0)) / np.sum(d * d, axis=1)[:, None]
        q1 = d[0] / np.linalg.norm(d[0])
        spin = R @ omega_
        across = spin - (spin @ q1) * q1
        value = 0.5 * chain.damping[0] * float(np.sum((across - w[0]) ** 2))
        for j in range(1, chain.links):
            value += 0.5 * chain.damping[j] * float(np.sum((w[j] - w[j - 1]) ** 2))
        return value

    force, torque = damping_forces(chain, P, V, R, omega)
    h = 1e-6
    for node in range(V.shape[0]):
        for axis in range(3):
            plus, minus = V.copy(), V.copy()
            plus[node, axis] += h
            minus[node, axis] -= h
            assert force[node, axis] == pytest.approx(
                -(dissipation(plus, omega) - dissipation(minus, omega)) / (2 * h), abs=1e-7)
    for axis in range(3):
        e = np.zeros(3)
        e[axis] = h
        assert torque[axis] == pytest.approx(
            -(dissipation(V, omega + e) - dissipation(V, omega - e)) / (2 * h), abs=1e-7)
    power = float(np.sum(force * V) + torque @ omega)
    assert power == pytest.approx(-2.0 * dissipation(V, omega), rel=1e-9)


def test_node_positions_agree_with_maximal_coordinates() -> None:
    """Non-planar 5 links, springs and dampers, spinning tilted vehicle, constant thrust and moment:
    every node within 1e-6 m of the independent solution over 1.5 s (RK4 at dt = 1 ms)."""
    model, state, thrust, moment, chain = _case()
    ref = MaximalModel(chain, thrust, moment)
    y0 = _maximal_state(ref, state)
    times = np.linspace(0.0, 1.5, 16)
    reference = ref.integrate(y0, times)
    # The reference is converged far below the tolerance (looser run, same answer).
    looser = ref.integrate(y0, times, rtol=1e-9, atol=1e-10)
    assert np.max(np.abs(reference - looser)) < 1e-7
    dt = 1e-3
    steps = round((times[1] - times[0]) / dt)
    s = state
    worst = 0.0
    shape_change = 0.0
    start_shape = model.node_positions(state) - state.position
    for row in range(1, len(times)):
        for _ in range(steps):
            s = model.step(s, dt, thrust, moment)
        P_ref, V_ref, R_ref, omega_ref = ref.unpack(reference[row])
        worst = max(worst, float(np.max(np.abs(model.node_positions(s) - P_ref))))
        assert np.max(np.abs(model.node_velocities(s) - V_ref)) < 1e-5
        assert np.max(np.abs(s.attitude - R_ref)) < 1e-6
        assert np.max(np.abs(s.body_rates - omega_ref)) < 1e-5
        shape_change = max(shape_change, float(np.max(np.abs(model.node_positions(s) - s.position
                                                               - start_shape))))
    print(f"max node position error vs maximal coordinates over 1.5 s: {worst:.2e} m "
          f"(tether shape changed by up to {shape_change:.2f} m)")
    assert worst < 1e-6
    assert shape_change > 0.3  # the comparison covers large motion, not a tether at rest


def test_tether_force_and_energy_agree_with_maximal_coordinates() -> None:
    """The force of the tether on the vehicle (model: t_1 q_1 + s_1) equals m a_0 minus the vehicle's own
    forces in the reference; the energies agree."""
    model, state, thrust, moment, chain = _case()
    ref = MaximalModel(chain, thrust, moment)
    y0 = _maximal_state(ref, state)
    assert np.allclose(model.tether_force(state, thrust, moment), ref.tether_force_on_vehicle(y0),
                       rtol=0, atol=1e-10)
    accel, _, _ = ref.solve(y0)
    assert np.allclose(model.accelerations(state, thrust, moment)["node_accelerations"], accel,
                       rtol=0, atol=1e-9)
    assert model.energy(state) == pytest.approx(ref.energy(y0), rel=1e-12)

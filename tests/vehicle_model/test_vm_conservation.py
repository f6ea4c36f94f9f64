"""Invariants: energy, angular momentum and the manifold constraints, over long runs.

Each test sets up the one situation in which the invariant must hold exactly in the continuous
equations (no drag, no ground, no thrust or no damping), so that what is left is integrator error.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vehicle_model import Environment, State, TetheredMulticopter, TetherParams, VehicleParams, initial

FREE_SPACE = Environment(air_density=0.0, ground_contact=False)


def _spinning_chain(model: TetheredMulticopter, body_rates=(0.8, -0.6, 2.5)) -> State:
    """Non-planar links with non-zero rates under a tilted vehicle spinning about a non-principal axis."""
    n = model.links
    rng = np.random.default_rng(7)
    Q = np.array([[0.1, 0.05, 1.0]] * n) + 0.45 * rng.normal(size=(n, 3))
    Q[:, 2] = np.abs(Q[:, 2]) + 0.3
    Q /= np.linalg.norm(Q, axis=1)[:, None]
    W = 0.8 * rng.normal(size=(n, 3))
    W -= np.sum(W * Q, axis=1)[:, None] * Q
    attitude = Rotation.from_euler("xyz", [0.15, -0.1, 0.3]).as_matrix()
    return State(position=[0.0, 0.0, -20.0], velocity=[0.0, 0.0, 0.0], attitude=attitude,
                 body_rates=list(body_rates), link_directions=Q, link_rates=W)


def _internal_kinetic_energy(model: TetheredMulticopter, s: State) -> float:
    """Kinetic energy relative to the centre of mass, plus the vehicle's spin (J)."""
    m = model.node_mass
    V = model.node_velocities(s)
    v_com = np.sum(m[:, None] * V, axis=0) / m.sum()
    return 0.5 * float(np.sum(m * np.sum((V - v_com) ** 2, axis=1))) \
        + 0.5 * float(s.body_rates @ model.vehicle.inertia @ s.body_rates)


def _angular_momentum_about_com(model: TetheredMulticopter, s: State) -> np.ndarray:
    """Total angular momentum about the system's centre of mass, NED (kg m^2/s)."""
    m = model.node_mass
    P, V = model.node_positions(s), model.node_velocities(s)
    com = np.sum(m[:, None] * P, axis=0) / m.sum()
    v_com = np.sum(m[:, None] * V, axis=0) / m.sum()
    orbital = np.sum(m[:, None] * np.cross(P - com, V - v_com), axis=0)
    return orbital + s.attitude @ model.vehicle.inertia @ s.body_rates


def _tether(links: int = 4, **kwargs) -> TetherParams:
    params = {"links": links, "node_mass": [0.1, 0.06, 0.08, 0.05][:links],
              "link_length": [0.4, 0.3, 0.35, 0.45][:links], "stiffness": 0.2, "damping": 0.0,
              "root_stiffness": 0.3, "root_damping": 0.0}
    params.update(kwargs)
    return TetherParams(**params)


def _centre_of_mass(model: TetheredMulticopter, s: State) -> tuple[np.ndarray, np.ndarray]:
    m = model.node_mass
    return (np.sum(m[:, None] * model.node_positions(s), axis=0) / m.sum(),
            np.sum(m[:, None] * model.node_velocities(s), axis=0) / m.sum())


def test_energy_conserved_without_gravity_or_damping() -> None:
    """Springs and the root joint on, damping off, no gravity (the free-falling frame), 10 s at dt = 1 ms:
    the total energy drifts by less than 1e-6 of the kinetic-energy scale."""
    env = Environment(gravity=0.0, air_density=0.0, ground_contact=False)
    model = TetheredMulticopter(VehicleParams(), _tether(), env)
    s = _spinning_chain(model)
    scale = _internal_kinetic_energy(model, s)
    e0 = model.energy(s)
    q0 = s.link_directions.copy()
    worst = angle_change = 0.0
    for step in range(10_000):
        s = model.step(s, 1e-3)
        if step % 100 == 99:
            worst = max(worst, abs(model.energy(s) - e0))
            angle_change = max(angle_change, float(np.max(np.arccos(np.clip(
                np.sum(s.link_directions * q0, axis=1), -1, 1)))))
    print(f"no gravity, 10 s: energy drift {worst / scale:.1e} of the kinetic scale {scale:.3f} J")
    assert angle_change > 1.0  # the tether really moved (more than a radian)
    assert worst < 1e-6 * scale


def test_energy_conserved_in_free_fall_without_damping() -> None:
    """The same chain falling freely for 10 s (490 m): the energy in the centre-of-mass frame is conserved
    to 1e-6 of the kinetic scale, and the centre of mass follows exact free fall.

    The total energy then differs from its start by v_com . dp only, dp the O(dt^4) momentum error of RK4
    in link coordinates (momentum is not a linear function of (v, q, w), so RK4 does not keep it exactly);
    at v_com = 98 m/s that is bounded here by the free-fall check on the centre of mass.
    """
    model = TetheredMulticopter(VehicleParams(), _tether(), FREE_SPACE)
    g, M = FREE_SPACE.gravity, model.total_mass()
    s = _spinning_chain(model)
    scale = _internal_kinetic_energy(model, s)

    def internal_energy(state: State) -> float:
        com, v_com = _centre_of_mass(model, state)
        return model.energy(state) - 0.5 * M * float(v_com @ v_com) + g * M * com[2]

    com0, v0 = _centre_of_mass(model, s)
    e0, i0 = model.energy(s), internal_energy(s)
    worst_internal = worst_com = worst_v = 0.0
    for step in range(10_000):
        s = model.step(s, 1e-3)
        if step % 100 == 99:
            t = s.time
            com, v_com = _centre_of_mass(model, s)
            worst_internal = max(worst_internal, abs(internal_energy(s) - i0))
            worst_com = max(worst_com, float(np.max(np.abs(com - com0 - v0 * t - [0, 0, 0.5 * g * t * t]))))
            worst_v = max(worst_v, float(np.max(np.abs(v_com - v0 - [0, 0, g * t]))))
    _, v_com = _centre_of_mass(model, s)
    total_drift = abs(model.energy(s) - e0)
    print(f"free fall, 10 s: internal energy drift {worst_internal / scale:.1e} of {scale:.3f} J; centre of "
          f"mass off free fall by {worst_com:.1e} m, {worst_v:.1e} m/s; total energy drift "
          f"{total_drift / scale:.1e} of the kinetic scale (= v_com . dp)")
    assert s.position[2] > 400.0  # it really fell: 0.5 g t^2 = 490 m
    assert worst_internal < 1e-6 * scale
    assert worst_com < 1e-6
    assert worst_v < 1e-7
    assert total_drift < 1e-6 * scale + M * float(np.linalg.norm(v_com)) * worst_v * 3.0


def test_energy_never_increases_with_damping() -> None:
    """Dampers on (joints and root): the energy decreases step after step, up to round-off."""
    model = TetheredMulticopter(VehicleParams(), _tether(damping=0.1, root_damping=0.1), FREE_SPACE)
    s = _spinning_chain(model)
    e_prev = model.energy(s)
    e0 = e_prev
    worst_rise = 0.0
    for _ in range(10_000):
        s = model.step(s, 1e-3)
        e = model.energy(s)
        # Round-off floor of the energy sum: its largest terms are the gravity and kinetic energies.
        floor = 1e-12 * (abs(model.total_mass() * 9.796 * s.position[2])
                         + 0.5 * model.total_mass() * float(s.velocity @ s.velocity) + 1.0)
        worst_rise = max(worst_rise, (e - e_prev) / floor)
        assert e <= e_prev + floor, f"energy rose by {e - e_prev:.3e} J at t = {s.time:.3f} s"
        e_prev = e
    print(f"damped: energy lost {e0 - e_prev:.3f} J over 10 s; largest rise {worst_rise:.2f} x round-off")
    assert e0 - e_prev > 0.1 * _internal_kinetic_energy(model, _spinning_chain(model))


def test_angular_momentum_conserved_in_free_fall() -> None:
    """Uniform gravity exerts no moment about the centre of mass, and the joints' moments are internal:
    the total angular momentum about the centre of mass is constant (springs and root damper on)."""
    model = TetheredMulticopter(VehicleParams(), _tether(root_damping=0.1), FREE_SPACE)
    s = _spinning_chain(model)
    L0 = _angular_momentum_about_com(model, s)
    worst = 0.0
    for _ in range(5000):
        s = model.step(s, 1e-3)
        worst = max(worst, float(np.linalg.norm(_angular_momentum_about_com(model, s) - L0)))
    print(f"angular momentum drift over 5 s: {worst:.2e} (|L| = {np.linalg.norm(L0):.3f})")
    assert worst < 1e-8 * max(1.0, float(np.linalg.norm(L0)))


def test_yaw_over_a_straight_hanging_tether_is_free() -> None:
    """A vehicle yawing above a tether hanging straight along its yaw axis meets no moment: the root damper
    resists only relative turning across the link, and a link has no spin about its own axis."""
    model = TetheredMulticopter(VehicleParams(), TetherParams(links=3, root_damping=0.1), FREE_SPACE)
    s = initial.hanging(model, [0.0, 0.0, -5.0])
    s.body_rates = [0.0, 0.0, 1.0]
    hover = FREE_SPACE.gravity * model.total_mass()
    for _ in range(2000):
        s = model.step(s, 1e-3, hover)
    assert s.body_rates[2] == pytest.approx(1.0, abs=1e-9)
    assert np.max(np.abs(s.link_rates)) < 1e-9


def test_torque_free_rigid_body_for_ten_minutes() -> None:
    """links = 0, no gravity or air: energy and R J Omega (NED) conserved and R in SO(3) to round-off
    over 600 000 steps at dt = 1 ms, spinning about a non-principal axis (it tumbles)."""
    env = Environment(gravity=0.0, air_density=0.0, ground_contact=False)
    model = TetheredMulticopter(VehicleParams(), TetherParams(links=0), env)
    s = State(position=[0, 0, -10], velocity=[0.1, 0, 0], attitude=np.eye(3), body_rates=[0.3, 1.2, 0.4],
              link_directions=np.zeros((0, 3)), link_rates=np.zeros((0, 3)))
    J = model.vehicle.inertia
    L0 = s.attitude @ J @ s.body_rates
    e0 = model.energy(s)
    worst_L = worst_e = worst_orth = 0.0
    rates_seen = []
    for step in range(600_000):
        s = model.step(s, 1e-3)
        if step % 1000 == 999:
            worst_L = max(worst_L, float(np.linalg.norm(s.attitude @ J @ s.body_rates - L0)))
            worst_e = max(worst_e, abs(model.energy(s) - e0))
            worst_orth = max(worst_orth, float(np.max(np.abs(s.attitude.T @ s.attitude - np.eye(3)))))
            rates_seen.append(s.body_rates.copy())
    rates_seen = np.array(rates_seen)
    print(f"10 min torque-free: |dL|/|L| {worst_L / np.linalg.norm(L0):.1e}, dE/E {worst_e / e0:.1e}, "
          f"|R^T R - I| {worst_orth:.1e}")
    # Spinning about the intermediate axis: the body rates swing through large values (a real test).
    assert np.ptp(rates_seen[:, 1]) > 1.0
    assert worst_L < 1e-6 * np.linalg.norm(L0)
    assert worst_e < 1e-6 * e0
    assert worst_orth < 1e-13
    assert np.linalg.det(s.attitude) == pytest.approx(1.0, abs=1e-13)
    assert s.position == pytest.approx([0.1 * 600.0, 0.0, -10.0], abs=1e-7)  # 6e5 sums of 1e-4 m


def test_manifold_constraints_hold_over_a_long_tethered_run() -> None:
    """|q_i| = 1, w_i . q_i = 0 and R in SO(3) to round-off after 10 minutes (600 000 steps) of a hovering,
    swinging, spinning tethered vehicle."""
    model = TetheredMulticopter(VehicleParams(), _tether(links=3, damping=0.02, root_damping=0.02),
                                FREE_SPACE)
    s = _spinning_chain(model, body_rates=(0.5, -0.4, 1.0))
    hover = FREE_SPACE.gravity * model.total_mass()
    for _ in range(600_000):
        s = model.step(s, 1e-3, hover)
    norms = np.linalg.norm(s.link_directions, axis=1)
    along = np.sum(s.link_directions * s.link_rates, axis=1)
    orth = np.max(np.abs(s.attitude.T @ s.attitude - np.eye(3)))
    print(f"10 min tethered: ||q|-1| {np.max(np.abs(norms - 1)):.1e}, |w.q| {np.max(np.abs(along)):.1e}, "
          f"|R^T R - I| {orth:.1e}")
    assert np.max(np.abs(norms - 1.0)) < 1e-14
    assert np.max(np.abs(along)) < 1e-14
    assert orth < 1e-14
    assert np.linalg.det(s.attitude) == pytest.approx(1.0, abs=1e-14)


@pytest.mark.xfail(strict=True, reason="known defect, reported: the joint damper acts on w_{j+1} - w_j, "
                   "whose components along q_j and q_{j+1} no link can react, so a bent chain's dampers "
                   "change the total angular momentum (and damp rigid rotations of a bent chain)")
def test_angular_momentum_conserved_with_joint_dampers_on_a_bent_chain() -> None:
    model = TetheredMulticopter(VehicleParams(), _tether(damping=0.1), FREE_SPACE)
    s = _spinning_chain(model)
    L0 = _angular_momentum_about_com(model, s)
    for _ in range(3000):
        s = model.step(s, 1e-3)
    drift = float(np.linalg.norm(_angular_momentum_about_com(model, s) - L0))
    print(f"joint dampers on a bent chain: angular momentum changed by {drift:.3f} "
          f"(|L| {np.linalg.norm(L0):.3f})")
    assert drift < 1e-6 * float(np.linalg.norm(L0))


def test_paper_variant_springs_conserve_energy_away_from_the_vertical() -> None:
    env = Environment(gravity=0.0, air_density=0.0, ground_contact=False)
    model = TetheredMulticopter(VehicleParams(), _tether(links=3, model="paper"), env)
    Q = np.array([[1.0, 0.0, 0.3], [0.2, 1.0, 0.6], [-0.5, 0.4, 0.2]])
    s = initial.with_links([0.0, 0.0, -5.0], Q)
    W = np.array([[0.0, 0.0, 1.0], [0.3, 0.0, 0.5], [0.0, 0.4, -0.6]])
    s.link_rates = W - np.sum(W * s.link_directions, axis=1)[:, None] * s.link_directions
    e0 = model.energy(s)
    scale = _internal_kinetic_energy(model, s)
    nearest = 90.0
    for _ in range(2000):
        s = model.step(s, 1e-3)
        polar = np.degrees(model.link_angles(s))
        nearest = min(nearest, float(np.min(np.minimum(polar, 180.0 - polar))))
    drift = abs(model.energy(s) - e0)
    print(f"paper variant, 2 s: energy drift {drift / scale:.1e} of the kinetic scale, no link nearer than "
          f"{nearest:.1f} deg to the vertical")
    assert nearest > 10.0  # far outside the 'few degrees' regularisation cone
    assert drift < 1e-6 * scale

"""The bending law through a fold: unchanged for small bends, finite and smooth at 180 degrees.

A tether folded back on itself (lying on the ground, piled under a landing drone) is physics; the chain
must pass through the fold with its energy conserved, and agree with the independent formulation there.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from vm_reference import Chain, MaximalModel

from vehicle_model import Environment, State, TetheredMulticopter, TetherParams, VehicleParams
from vehicle_model.joints import FOLD_ONSET, _bend, bending_energy_per_stiffness

FREE_SPACE = Environment(gravity=0.0, air_density=0.0, ground_contact=False)


def _moment_magnitude(theta: float, k: float = 1.0) -> float:
    """|moment| the compiled joint exerts at angle theta (no damping)."""
    a = np.array([0.0, 0.0, 1.0])
    b = np.array([math.sin(theta), 0.0, math.cos(theta)])
    out = np.zeros(3)
    _bend(a[0], a[1], a[2], b[0], b[1], b[2], k, 0.0, 0.0, 0.0, 0.0, out)
    return float(np.linalg.norm(out))


def test_small_bends_keep_their_law_and_the_fold_is_finite_and_smooth() -> None:
    below = np.linspace(0.0, FOLD_ONSET, 200)
    assert np.array_equal(bending_energy_per_stiffness(below), 0.5 * below**2)
    for theta in (1e-6, 0.3, 1.0, 2.0):
        assert _moment_magnitude(theta) == pytest.approx(theta, rel=1e-12)  # k theta, as before
    # The moment is the energy's slope everywhere, continuous with its slope at the onset, and goes
    # smoothly to zero at the fold, where the bending plane is undefined.
    h = 1e-6
    for theta in np.linspace(FOLD_ONSET - 0.5, math.pi - 1e-3, 40):
        slope = (bending_energy_per_stiffness(theta + h) - bending_energy_per_stiffness(theta - h)) / (2 * h)
        assert _moment_magnitude(theta) == pytest.approx(float(slope), rel=1e-6, abs=1e-8)
    left, right = _moment_magnitude(FOLD_ONSET - 1e-9), _moment_magnitude(FOLD_ONSET + 1e-9)
    assert right == pytest.approx(left, rel=1e-8)
    stiffness_left = (_moment_magnitude(FOLD_ONSET) - _moment_magnitude(FOLD_ONSET - 1e-5)) / 1e-5
    stiffness_right = (_moment_magnitude(FOLD_ONSET + 1e-5) - _moment_magnitude(FOLD_ONSET)) / 1e-5
    assert stiffness_right == pytest.approx(stiffness_left, abs=1e-3)
    assert _moment_magnitude(math.pi) < 1e-15  # sin(pi) is 1.2e-16 in floating point
    near = [_moment_magnitude(math.pi - d) for d in (1e-2, 1e-4, 1e-6)]
    assert near[0] > near[1] > near[2] > 0.0 and near[2] < 1e-5
    assert np.isfinite(bending_energy_per_stiffness(math.pi))


def _folding_chain() -> tuple[TetheredMulticopter, State, Chain]:
    """Three links in a vertical plane, the last two closing on each other fast enough to pass the fold."""
    lengths, masses = np.array([0.4, 0.4, 0.4]), np.array([0.1, 0.1, 0.1])
    tether = TetherParams(links=3, node_mass=masses, link_length=lengths, stiffness=0.2, damping=0.0,
                          root_stiffness=0.3, root_damping=0.0)
    model = TetheredMulticopter(VehicleParams(), tether, FREE_SPACE)
    angles = np.radians([10.0, 40.0, 190.0])  # polar angles in the x-z plane: joint 2 bent 150 deg
    Q = np.column_stack([np.sin(angles), np.zeros(3), np.cos(angles)])
    W = np.array([[0.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 6.0, 0.0]])  # about y: stays in the plane
    state = State(position=[0.0, 0.0, -10.0], velocity=[0.0, 0.0, 0.0], attitude=np.eye(3),
                  body_rates=[0.0, 0.0, 0.0], link_directions=Q, link_rates=W)
    chain = Chain(VehicleParams().mass, VehicleParams().inertia, masses, lengths, np.array([0.3, 0.2, 0.2]),
                  np.zeros(3), 0.0)
    return model, state, chain


def _joint_angles(s: State) -> np.ndarray:
    Q = s.link_directions
    return np.degrees(np.arccos(np.clip(np.sum(Q[:-1] * Q[1:], axis=1), -1.0, 1.0)))


def test_a_chain_driven_through_the_fold_conserves_energy_and_goes_on() -> None:
    """Undamped, no gravity: a joint swings through 180 degrees and back, the run does not stop, the
    energy is conserved to 1e-6 of the kinetic scale."""
    model, s, _ = _folding_chain()
    e0 = model.energy(s)
    scale = 0.5 * float(np.sum(model.node_mass * np.sum(model.node_velocities(s) ** 2, axis=1)))
    widest, drift = 0.0, 0.0
    for _ in range(3000):
        s = model.step(s, 5e-4)
        widest = max(widest, float(np.max(_joint_angles(s))))
        drift = max(drift, abs(model.energy(s) - e0))
    print(f"through the fold: widest joint {widest:.3f} deg, energy drift {drift / scale:.1e} of "
          f"{scale:.3f} J")
    assert widest > 179.5
    assert drift < 1e-6 * scale


def test_through_the_fold_agrees_with_maximal_coordinates() -> None:
    """The independent formulation writes the continued law as a function of the links' cosine and takes
    its gradient on node positions; both pass the fold on the same path, within 1e-6 m."""
    model, s, chain = _folding_chain()
    ref = MaximalModel(chain, 0.0, np.zeros(3))
    P = model.node_positions(s)
    y0 = ref.pack(P, model.node_velocities(s), s.attitude, s.body_rates)
    times = np.linspace(0.0, 1.0, 11)
    reference = ref.integrate(y0, times)
    worst, widest = 0.0, 0.0
    for row in range(1, len(times)):
        for _ in range(200):
            s = model.step(s, 5e-4)
            widest = max(widest, float(np.max(_joint_angles(s))))
        worst = max(worst, float(np.max(np.abs(model.node_positions(s) - ref.unpack(reference[row])[0]))))
    print(f"fold vs maximal coordinates: {worst:.1e} m (widest joint {widest:.2f} deg)")
    assert widest > 179.5
    assert worst < 1e-6


def test_a_tether_lying_folded_on_the_ground_is_lifted_without_a_stop() -> None:
    """The field tether (20 links of 0.5 m) lies on the ground folded back on itself at joint 10 (179.95
    degrees, which used to stop the simulation at once); the vehicle takes off to 3 m and lifts it. The
    run goes on, and the fold opens as the tether is lifted off the ground."""
    from vm_control import HoverPD

    from vehicle_model import initial

    tether = TetherParams(links=20, node_mass=0.015, link_length=0.5, stiffness=0.2, damping=0.1,
                          root_stiffness=0.2, root_damping=0.0)
    model = TetheredMulticopter(VehicleParams(), tether, Environment())
    height = model.vehicle.gear_height
    back = np.radians(179.95)
    directions = [[math.sqrt(0.5**2 - (0.9 * height) ** 2), 0.0, 0.9 * height]] + [[1.0, 0.0, 0.0]] * 9 \
        + [[math.cos(back), math.sin(back), 0.0]] * 10
    s = initial.with_links([0.0, 0.0, -height], directions)
    assert _joint_angles(s)[9] == pytest.approx(179.95, abs=1e-9)
    control = HoverPD(model.total_mass(), model.vehicle.inertia, model.environment.gravity,
                      np.array([0.0, 0.0, -3.0]))
    for _ in range(6000):
        thrust, moment = control(s.position, s.velocity, s.attitude, s.body_rates)
        s = model.step(s, 1e-3, max(thrust, 0.0), moment)
    print(f"lifted a folded tether: vehicle at {s.position.round(2)}, widest joint now "
          f"{np.max(_joint_angles(s)):.1f} deg")
    assert s.position[2] == pytest.approx(-3.0, abs=0.2)
    assert np.max(_joint_angles(s)) < 150.0

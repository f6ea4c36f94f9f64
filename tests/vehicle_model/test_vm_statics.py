"""Statics and free fall: the equilibria that Newton's laws give by hand."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vehicle_model import Environment, TetheredMulticopter, TetherParams, VehicleParams, initial

MASSES = np.array([0.1, 0.03, 0.07, 0.05, 0.12])
LENGTHS = np.array([0.5, 0.2, 0.4, 0.3, 0.6])
NO_GROUND = Environment(ground_contact=False)  # still air: drag is zero at rest


def _model(env: Environment = NO_GROUND, **kwargs) -> TetheredMulticopter:
    params = {"links": 5, "node_mass": MASSES, "link_length": LENGTHS}
    params.update(kwargs)
    return TetheredMulticopter(VehicleParams(), TetherParams(**params), env)


def test_hanging_equilibrium_under_hover_thrust_stays_still() -> None:
    """Thrust = total weight, links straight down: nothing moves over 10 s."""
    model = _model()
    s = initial.hanging(model, [1.0, -2.0, -8.0])
    start = model.node_positions(s)
    hover = NO_GROUND.gravity * model.total_mass()
    for _ in range(10_000):
        s = model.step(s, 1e-3, hover)
    assert np.max(np.abs(model.node_positions(s) - start)) < 1e-9
    assert np.max(np.abs(model.node_velocities(s))) < 1e-9
    assert np.allclose(s.attitude, np.eye(3), atol=1e-12)


def test_hanging_tensions_are_the_weight_below() -> None:
    """t_i = g sum_{a>=i} m_a, and the tether pulls the vehicle straight down with the tether's weight."""
    model = _model()
    g = NO_GROUND.gravity
    s = initial.hanging(model, [0.0, 0.0, -8.0])
    hover = g * model.total_mass()
    weight_below = g * np.cumsum(MASSES[::-1])[::-1]
    assert model.link_tensions(s, hover) == pytest.approx(weight_below, rel=1e-12)
    assert model.tether_force(s, hover) == pytest.approx([0.0, 0.0, g * MASSES.sum()], abs=1e-12)
    accel = model.accelerations(s, hover)["node_accelerations"]
    assert np.max(np.abs(accel)) < 1e-12


def test_tensions_in_an_accelerating_climb() -> None:
    """Extra thrust accelerates everything upward at a = f/M - g; each link then carries (g + a) times the
    mass below it, i.e. f S_i / M (Newton on the part of the chain below link i)."""
    model = _model()
    s = initial.hanging(model, [0.0, 0.0, -8.0])
    M = model.total_mass()
    thrust = 1.6 * NO_GROUND.gravity * M
    expected = thrust * np.cumsum(MASSES[::-1])[::-1] / M
    assert model.link_tensions(s, thrust) == pytest.approx(expected, rel=1e-12)
    accel = model.accelerations(s, thrust)["node_accelerations"]
    assert accel == pytest.approx(np.tile([0.0, 0.0, NO_GROUND.gravity - thrust / M], (6, 1)), abs=1e-12)


@pytest.mark.parametrize("springs", [False, True])
def test_free_fall_leaves_the_tether_shape_unchanged(springs: bool) -> None:
    """No thrust, no drag, no ground: every node falls with g, the tether keeps its shape, tensions vanish.

    Without springs the shape may be any; with springs it must be relaxed (straight along the tilted
    vehicle's body down axis) for the springs to stay silent.
    """
    env = Environment(air_density=0.0, ground_contact=False)
    attitude = Rotation.from_euler("xyz", [0.4, -0.3, 0.2]).as_matrix()
    if springs:
        model = _model(env)
        directions = np.tile(attitude[:, 2], (5, 1))
    else:
        model = _model(env, stiffness=0.0, root_stiffness=0.0)
        directions = np.array([[1, 0, 0.2], [0, 1, 0.5], [-1, 0.3, 0.1], [0.2, -1, -0.4], [0.5, 0.5, 1]])
    s = initial.with_links([0.0, 0.0, -50.0], directions, attitude=attitude)
    shape = model.node_positions(s) - s.position
    assert np.max(np.abs(model.link_tensions(s))) < 1e-12
    for _ in range(3000):
        s = model.step(s, 1e-3)
    assert np.max(np.abs(model.node_positions(s) - s.position - shape)) < 1e-10
    assert s.position == pytest.approx([0.0, 0.0, -50.0 + 0.5 * env.gravity * 3.0**2], abs=1e-9)
    assert np.allclose(s.attitude, attitude, atol=1e-12)

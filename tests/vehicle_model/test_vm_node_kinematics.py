"""Node velocities and the anchor force, written for speed, give what the plain numpy formulas give."""

from __future__ import annotations

import numpy as np

from vehicle_model import Environment, TetheredMulticopter, TetherParams, VehicleParams, initial


def _bent_moving_state(model: TetheredMulticopter, seed: int):
    rng = np.random.default_rng(seed)
    s = initial.hanging(model, np.array([0.0, 0.0, -8.0]))
    q = rng.normal(size=(model.links, 3))
    q /= np.linalg.norm(q, axis=1)[:, None]
    s.link_directions = q
    s.link_rates = np.cross(q, rng.normal(size=(model.links, 3)))  # perpendicular to each link
    s.velocity = rng.normal(size=3)
    return s


def test_node_velocities_equal_the_np_cross_formula_bit_for_bit() -> None:
    model = TetheredMulticopter(VehicleParams(), TetherParams(links=15, link_length=0.4), Environment())
    for seed in range(20):
        s = _bent_moving_state(model, seed)
        rel = np.cross(s.link_rates, s.link_directions) * model.tether.link_length[:, None]
        expected = np.vstack([s.velocity, s.velocity + np.cumsum(rel, axis=0)])
        assert model.node_velocities(s).tobytes() == expected.tobytes(), seed


def test_anchor_force_with_the_positions_given_is_the_same_force() -> None:
    tether = TetherParams(links=10, link_length=0.5, anchor=np.array([0.0, 0.0, 0.0]), anchor_length=1.0)
    model = TetheredMulticopter(VehicleParams(), tether, Environment())
    for seed in range(10):
        s = _bent_moving_state(model, seed)
        s.position = np.array([0.5, 0.2, -9.0])
        force = model.anchor_force(s, model.node_positions(s))
        assert force.tobytes() == model.anchor_force(s).tobytes()
    assert np.any(force != 0.0)  # the segment is stretched: the comparison is not of zeros

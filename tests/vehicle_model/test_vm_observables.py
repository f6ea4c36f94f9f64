"""`tether_observables`, the ground truth's one compiled call, gives the accessors' values bit for bit.

The truth payload (and through it every sitl time series, and the lockstep golden digest) reads node
positions, link angles, the tether's force on the vehicle and the anchor's force on the last node. The
fused call must not change one bit of them, for every shape of tether the server runs.
"""

from __future__ import annotations

import numpy as np
import pytest
from test_vm_reeling import REEL, _swinging, _winch

from vehicle_model import Environment, TetheredMulticopter, TetherParams, VehicleParams, initial
from vehicle_model.base_motion import Truck


def separately(model: TetheredMulticopter, s, thrust: float, moment: np.ndarray) -> tuple:
    nodes = model.node_positions(s)
    return nodes, model.link_angles(s), model.tether_force(s, thrust, moment), model.anchor_force(s, nodes)


def assert_bit_identical(model: TetheredMulticopter, s, thrust: float, moment: np.ndarray) -> None:
    fused = model.tether_observables(s, thrust, moment)
    names = ("nodes", "angles", "on vehicle", "on last node")
    for name, a, b in zip(names, separately(model, s, thrust, moment), fused, strict=True):
        assert a.shape == b.shape and a.tobytes() == b.tobytes(), (name, a, b)


def flight(model: TetheredMulticopter, s, seconds: float, seed: int = 2):
    """States of a wobbling hover-ish flight, with the thrust and moment each was stepped with."""
    rng = np.random.default_rng(seed)
    thrust = 1.05 * float(np.sum(model.node_mass)) * model.environment.gravity
    for _ in range(int(seconds / 0.004)):
        moment = 0.02 * rng.standard_normal(3)
        for _ in range(4):
            s = model.step(s, 0.001, thrust, moment)
        yield s, thrust, moment


@pytest.mark.parametrize("anchored", [True, False])
def test_a_flight_from_the_ground_gives_the_accessors_values(anchored: bool) -> None:
    """Landed with nodes on the ground (contact forces), then lifting: anchored and free."""
    tether = TetherParams(links=20, node_mass=0.015, link_length=0.5,
                          anchor=np.array([1.0, 0.0, 0.0]) if anchored else None)
    model = TetheredMulticopter(VehicleParams(), tether, Environment())
    for s, thrust, moment in flight(model, initial.landed(model, (0.0, 0.0)), 1.0):
        assert_bit_identical(model, s, thrust, moment)


def test_on_a_moving_base() -> None:
    tether = TetherParams(links=10, node_mass=0.03, link_length=0.5, base=Truck(speed=3.0))
    model = TetheredMulticopter(VehicleParams(), tether, Environment())
    for s, thrust, moment in flight(model, initial.hanging(model, np.array([0.0, 0.0, -4.0])), 0.5):
        assert_bit_identical(model, s, thrust, moment)


def test_a_reeling_tether_while_it_pays_out() -> None:
    winch = _winch(environment=Environment())
    s, thrust = _swinging(winch, 4, 0.7 * REEL.link_length, 0.5)
    for _ in range(100):
        s = winch.step(s, 0.001, thrust, np.zeros(3))
        assert s.reeling
        assert_bit_identical(winch.model_of(s), s, thrust, np.zeros(3))

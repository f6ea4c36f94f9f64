"""The paper variant's regularised polar angle: its slope, and energy conservation through the vertical."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vehicle_model import Environment, TetheredMulticopter, TetherParams, VehicleParams, initial
from vehicle_model.joints import regularised_polar_angle

EPS = 0.05


@pytest.mark.parametrize("theta", [1e-3, 0.02, 0.3, 1.0, math.pi / 2, 2.0, 3.0])
def test_regularised_angle_has_the_documented_slope(theta: float) -> None:
    h = 1e-6
    slope = (regularised_polar_angle(math.sin(theta + h), math.cos(theta + h), EPS)
             - regularised_polar_angle(math.sin(theta - h), math.cos(theta - h), EPS)) / (2 * h)
    expected = math.sin(theta) ** 2 / (math.sin(theta) ** 2 + EPS**2)
    assert slope == pytest.approx(expected, rel=1e-6, abs=1e-9)


def test_regularised_angle_is_zero_at_the_vertical_and_continuous_at_the_horizontal() -> None:
    assert regularised_polar_angle(0.0, 1.0, EPS) == 0.0
    below = regularised_polar_angle(math.sin(math.pi / 2 - 1e-9), math.cos(math.pi / 2 - 1e-9), EPS)
    above = regularised_polar_angle(math.sin(math.pi / 2 + 1e-9), math.cos(math.pi / 2 + 1e-9), EPS)
    assert abs(above - below) < 1e-8


def test_paper_variant_conserves_energy_while_swinging_through_the_vertical() -> None:
    env = Environment(air_density=0.0, ground_contact=False)
    tether = TetherParams(links=3, model="paper", damping=0.0, root_damping=0.0, stiffness=0.2,
                          root_stiffness=0.2, paper_epsilon=EPS)
    model = TetheredMulticopter(VehicleParams(), tether, env)
    s = initial.with_links([0.0, 0.0, -5.0], [[0.5, 0.2, 1.0], [-0.4, 0.1, 1.0], [0.3, -0.3, 1.0]])
    weight = model.total_mass() * env.gravity
    e0 = model.energy(s)
    nearest = 90.0
    for _ in range(3000):
        s = model.step(s, 1e-3, thrust=weight)  # hovering thrust, body level: the links swing below
        nearest = min(nearest, float(np.degrees(np.min(model.link_angles(s)))))
    # Thrust does work on a vehicle that moves: compare with the work it did, f (z0 - z) along -e3.
    work = weight * (-(s.position[2] - (-5.0)))
    scale = 0.5 * tether.mass * (9.8 * 0.4)  # a swing's worth of energy
    drift = abs(model.energy(s) - e0 - work)
    print(f"paper variant through the vertical: nearest {nearest:.2f} deg, "
          f"drift {drift / scale:.1e} of a swing")
    assert nearest < 3.0, "the swing must pass inside the regularisation cone"
    assert drift < 1e-6 * scale

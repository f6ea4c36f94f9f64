"""Ground contact, friction and the anchor, against one-dimensional references solved here."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.spatial.transform import Rotation

from vehicle_model import Environment, TetheredMulticopter, TetherParams, VehicleParams, initial

STILL_AIR = Environment(air_density=0.0)
DROP = 0.5  # m, feet above the ground at release


def _reference_impact_depth(vehicle: VehicleParams, g: float) -> float:
    """Deepest sink of four feet landing together: m x'' = m g - max(4 k x + 4 c x', 0), x'(0) = sqrt(2 g h).
    """
    k, c, m = 4 * vehicle.gear_stiffness, 4 * vehicle.gear_damping, vehicle.mass

    def rhs(t: float, y: np.ndarray) -> list[float]:
        normal = max(k * y[0] + c * y[1], 0.0) if y[0] > 0.0 else 0.0
        return [y[1], g - normal / m]

    def stops(t: float, y: np.ndarray) -> float:
        return y[1]

    stops.terminal, stops.direction = True, -1
    sol = solve_ivp(rhs, (0.0, 1.0), [0.0, np.sqrt(2 * g * DROP)], events=stops, rtol=1e-11, atol=1e-13)
    return float(sol.y[0, -1])


def _drop(vehicle: VehicleParams, dt: float, duration: float, attitude=None):
    model = TetheredMulticopter(vehicle, TetherParams(links=0), STILL_AIR)
    s = initial.with_links([0.0, 0.0, -vehicle.gear_height - DROP], np.zeros((0, 3)), attitude=attitude)
    deepest = 0.0
    for _ in range(round(duration / dt)):
        s = model.step(s, dt)
        deepest = max(deepest, float(np.max(s.position[2] + vehicle.gear_points @ s.attitude[2, :])))
    return s, deepest


def test_dropped_vehicle_lands_on_its_gear_and_settles() -> None:
    vehicle = VehicleParams()
    g = STILL_AIR.gravity
    static_sink = vehicle.mass * g / (4 * vehicle.gear_stiffness)
    reference = _reference_impact_depth(vehicle, g)
    s, deepest = _drop(vehicle, 1e-3, 4.0)
    _, deepest_fine = _drop(vehicle, 1e-4, 0.5)
    print(f"drop 0.5 m: deepest foot {deepest * 100:.2f} cm at dt = 1 ms, "
          f"{deepest_fine * 100:.3f} cm at 0.1 ms, reference {reference * 100:.3f} cm; "
          f"rest {static_sink * 1000:.3f} mm deep")
    assert deepest < 0.03  # never through the ground
    # RK4 is only first order across the instant of touch-down (the damper force jumps there): 10 % at
    # 1 ms, converging to the reference as the step shrinks.
    assert deepest == pytest.approx(reference, rel=0.1)
    assert deepest_fine == pytest.approx(reference, rel=0.01)
    assert s.position[2] == pytest.approx(-vehicle.gear_height + static_sink, abs=1e-9)
    assert np.max(np.abs(s.velocity)) < 1e-9


def test_tilted_drop_settles_level() -> None:
    vehicle = VehicleParams()
    attitude = Rotation.from_euler("xyz", [0.15, 0.05, 0.3]).as_matrix()
    s, deepest = _drop(vehicle, 1e-3, 4.0, attitude)
    assert deepest < 0.03
    assert s.attitude[2, 2] == pytest.approx(1.0, abs=1e-9)  # body down axis vertical again: all feet equal
    assert np.max(np.abs(s.body_rates)) < 1e-9
    assert s.position[2] == pytest.approx(-vehicle.gear_height + vehicle.mass * STILL_AIR.gravity
                                          / (4 * vehicle.gear_stiffness), abs=1e-9)


def test_ground_pushes_but_never_pulls() -> None:
    """Feet 1 mm deep but leaving the ground at 1 m/s: spring 5 N, damper -75 N per foot, clamped to zero."""
    vehicle = VehicleParams()
    model = TetheredMulticopter(vehicle, TetherParams(links=0), STILL_AIR)
    s = initial.with_links([0.0, 0.0, -vehicle.gear_height + 1e-3], np.zeros((0, 3)), velocity=[0, 0, -1.0])
    accel = model.accelerations(s)["node_accelerations"][0]
    assert accel == pytest.approx([0.0, 0.0, STILL_AIR.gravity], abs=1e-12)
    s.velocity = [0.0, 0.0, 0.0]
    pushed = model.accelerations(s)["node_accelerations"][0]
    assert pushed[2] == pytest.approx(STILL_AIR.gravity - 4 * vehicle.gear_stiffness * 1e-3 / vehicle.mass)


def test_tether_on_the_ground_stays_there_and_friction_stops_it() -> None:
    """A landed vehicle and its tether laid flat, all sliding sideways at 0.6 m/s with one friction
    coefficient: each stops after the distance of the smoothed Coulomb law, and the nodes stay on z = 0."""
    mu = 0.5
    env = STILL_AIR
    model = TetheredMulticopter(VehicleParams(gear_friction=mu),
                                TetherParams(links=6, node_mass=0.05, link_length=0.5, root_stiffness=0.0,
                                             ground_friction=mu), env)
    s = initial.landed(model)  # every node just touching the ground
    start = model.node_positions(s)
    v0 = 0.6
    s.velocity = [0.0, v0, 0.0]

    def sliding(t: float, y: np.ndarray) -> list[float]:
        return [y[1], -mu * env.gravity * y[1] / np.hypot(y[1], env.friction_velocity)]

    distance = solve_ivp(sliding, (0.0, 3.0), [0.0, v0], rtol=1e-10, atol=1e-12).y[0, -1]
    lowest = highest = 0.0
    for _ in range(3000):
        s = model.step(s, 1e-3)
        z = model.node_positions(s)[1:, 2]
        lowest, highest = min(lowest, float(z.min())), max(highest, float(z.max()))
    moved = model.node_positions(s) - start
    print(f"sliding: reference {distance * 100:.2f} cm, nodes {np.round(moved[:, 1] * 100, 2)} cm; "
          f"node z in [{lowest * 1000:.2f}, {highest * 1000:.2f}] mm")
    assert moved[:, 1] == pytest.approx(np.full(7, distance), rel=0.05)
    assert np.max(np.abs(model.node_velocities(s))) < 1e-3
    assert -0.003 < lowest and highest < 0.003


def _anchored(anchor_length: float = 0.0) -> TetheredMulticopter:
    tether = TetherParams(links=4, node_mass=0.05, link_length=0.5, anchor=np.array([0.0, 0.0, 0.0]),
                          anchor_length=anchor_length)
    return TetheredMulticopter(VehicleParams(), tether, Environment(ground_contact=False))


def test_anchor_holds_the_last_node_when_the_vehicle_pulls() -> None:
    """Vehicle 2 m above the anchor, tether straight down, 10 N more thrust than the weight: the segment
    stretches by 10 N / k and pulls the last node down with 10 N."""
    model = _anchored()
    pull = 10.0
    thrust = Environment().gravity * model.total_mass() + pull
    s = initial.hanging(model, [0.0, 0.0, -2.0])
    farthest = 0.0
    for _ in range(10_000):
        s = model.step(s, 1e-3, thrust)
        farthest = max(farthest, float(np.linalg.norm(model.node_positions(s)[-1])))
    stretch = pull / model.tether.anchor_stiffness
    assert farthest < 2.5 * stretch  # a step load overshoots at most to twice its static stretch
    assert np.linalg.norm(model.node_positions(s)[-1]) == pytest.approx(stretch, rel=1e-3)
    assert model.anchor_force(s) == pytest.approx([0.0, 0.0, pull], abs=1e-2)


def test_slack_anchor_never_pushes() -> None:
    model = _anchored(anchor_length=3.0)
    s = initial.hanging(model, [0.0, 0.0, -4.0])  # last node 2 m from the anchor, inside 3 m
    assert np.all(model.anchor_force(s) == 0.0)
    free = TetheredMulticopter(model.vehicle, TetherParams(links=4, node_mass=0.05, link_length=0.5),
                               model.environment)
    assert np.array_equal(model.accelerations(s, 30.0)["node_accelerations"],
                          free.accelerations(s, 30.0)["node_accelerations"])
    # Stretched by 1 mm but closing at 1 m/s: spring 1 N, damper -5 N; a rope cannot push.
    taut = _anchored()
    s = initial.hanging(taut, [0.0, 0.0, -2.001])
    s.velocity = [0.0, 0.0, 1.0]
    assert np.all(taut.anchor_force(s) == 0.0)
    s.velocity = [0.0, 0.0, 0.0]
    assert taut.anchor_force(s) == pytest.approx([0.0, 0.0, taut.tether.anchor_stiffness * 1e-3])

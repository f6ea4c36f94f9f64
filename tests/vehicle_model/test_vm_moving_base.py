"""The anchor on a moving base (TetherParams.base): the dynamics against invariants and exact references.

- A base at rest is the fixed anchor, bit for bit (fixed-length and reeling kernels).
- Galilean invariance: on a base at constant velocity, in still air moving with it, the tether does in
  the base frame exactly what it does on a fixed base.
- On a base accelerating at a, the straight tether trailing at atan(a/g) from the vertical stays there.
- Energy: with no dissipation, the change of mechanical energy is the base's work, the integral of the
  anchor force dotted with the base velocity, to the integrator's accuracy (and converging at order 4).
- RK4 is fourth order with the base moving: the anchor is set at every stage. Held over a step instead
  it is first order, which the last check shows the test would see.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from vehicle_model import (
    Environment,
    State,
    TetheredMulticopter,
    TetherParams,
    VehicleParams,
    dynamics,
    initial,
)
from vehicle_model.base_motion import FixedBase, SeaState, Ship, Truck, UniformBase, anchor_track
from vehicle_model.reeling import ReelingTether, ReelParams

FREE_SPACE = Environment(air_density=0.0, ground_contact=False)
G = 9.796


def _lively_state(anchor: np.ndarray, n: int = 4, length: float = 0.5) -> State:
    """The vehicle above the anchor, links bent and turning, the anchor segment stretched."""
    rng = np.random.default_rng(5)
    Q = np.tile([0.0, 0.0, 1.0], (n, 1)) + 0.25 * rng.normal(size=(n, 3))
    Q /= np.linalg.norm(Q, axis=1)[:, None]
    W = 0.6 * rng.normal(size=(n, 3))
    W -= np.sum(W * Q, axis=1)[:, None] * Q
    position = anchor - length * Q.sum(axis=0) - np.array([0.0, 0.0, 0.01])
    return State(position=position, velocity=[0.2, -0.1, -0.3],
                 attitude=Rotation.from_euler("xyz", [0.05, -0.08, 0.4]).as_matrix(),
                 body_rates=[0.3, -0.2, 0.5], link_directions=Q, link_rates=W)


def _run(model: TetheredMulticopter, s: State, dt: float, steps: int, thrust: float) -> State:
    for _ in range(steps):
        s = model.step(s, dt, thrust, np.array([0.01, -0.02, 0.005]))
    return s


# ------------------------------------------------------------------ a base at rest is today's anchor
def test_a_base_at_rest_is_the_fixed_anchor_bit_for_bit() -> None:
    anchor = np.array([1.0, -2.0, 0.0])
    tether = TetherParams(links=4, link_length=0.5, anchor=anchor)
    env = Environment(ground_contact=False)
    fixed = TetheredMulticopter(None, tether, env)
    resting = dataclasses.replace(tether, anchor=None, base=UniformBase(start=anchor))
    at_rest = TetheredMulticopter(None, resting, env)
    declared_fixed = TetheredMulticopter(None, dataclasses.replace(tether, base=FixedBase()), env)
    assert at_rest.tether.moving_base and not declared_fixed.tether.moving_base
    s0 = _lively_state(anchor)
    thrust = 1.2 * G * fixed.total_mass()
    a, b, c = (_run(m, s0.copy(), 0.001, 300, thrust) for m in (fixed, at_rest, declared_fixed))
    assert np.array_equal(a.flat, b.flat) and np.array_equal(a.flat, c.flat)
    assert fixed.anchor_force(a)[2] != 0.0  # the anchor did pull
    assert np.array_equal(fixed.anchor_force(a), at_rest.anchor_force(b))
    assert fixed.energy(a) == at_rest.energy(b)


def test_a_reeling_tether_on_a_base_at_rest_is_the_fixed_drum_bit_for_bit() -> None:
    anchor = np.array([0.0, 0.0, 0.0])
    tether = TetherParams(anchor=anchor, stiffness=0.2, damping=0.05)
    env = Environment(ground_contact=False)
    fixed = ReelingTether(None, tether, env, ReelParams())
    resting = dataclasses.replace(tether, anchor=None, base=UniformBase(start=anchor))
    at_rest = ReelingTether(None, resting, env, ReelParams())
    links, last = fixed.layout(3.0)
    s = fixed.start(initial.with_links(anchor - [0.1, 0.0, 3.0], np.tile([0.03, 0.0, 1.0], (links, 1))),
                    last, 0.2)
    a, b = s.copy(), s.copy()
    thrust = 1.3 * G * (fixed.vehicle.mass + 3.0 * 0.25)
    for _ in range(1000):  # pays out through a split
        a = fixed.step(a, 0.001, thrust, None, 0.5)
        b = at_rest.step(b, 0.001, thrust, None, 0.5)
    assert a.links > links
    assert np.array_equal(a.flat, b.flat)


# ------------------------------------------------------------------ Galilean invariance
def test_galilean_invariance_on_a_base_at_constant_velocity() -> None:
    """Same tether, same start relative to the base; the moving one in air that moves with its base."""
    base_velocity = np.array([4.0, -3.0, 0.5])
    anchor = np.array([0.0, 0.0, -5.0])
    tether = TetherParams(links=4, link_length=0.5, anchor=anchor, anchor_damping=8.0)
    fixed = TetheredMulticopter(None, tether, Environment(ground_contact=False))
    riding = dataclasses.replace(tether, anchor=None, base=UniformBase(start=anchor, velocity=base_velocity))
    moving = TetheredMulticopter(None, riding, Environment(ground_contact=False, wind=base_velocity))
    s_fixed = _lively_state(anchor)
    s_moving = s_fixed.copy()
    s_moving.velocity = s_fixed.velocity + base_velocity
    thrust = 1.2 * G * fixed.total_mass()
    duration, dt = 1.0, 0.001
    a = _run(fixed, s_fixed, dt, round(duration / dt), thrust)
    b = _run(moving, s_moving, dt, round(duration / dt), thrust)
    shift = base_velocity * b.time
    assert np.max(np.abs(moving.node_positions(b) - shift - fixed.node_positions(a))) < 1e-9
    assert np.max(np.abs(moving.node_velocities(b) - base_velocity - fixed.node_velocities(a))) < 1e-9
    assert np.max(np.abs(b.attitude - a.attitude)) < 1e-9
    assert np.linalg.norm(moving.anchor_force(b) - fixed.anchor_force(a)) < 1e-7 * np.linalg.norm(
        fixed.anchor_force(a))
    # The same run with air at rest is not the same: the check sees the relative wind.
    still = TetheredMulticopter(None, moving.tether, Environment(ground_contact=False))
    c = _run(still, s_moving, dt, round(duration / dt), thrust)
    assert np.max(np.abs(still.node_positions(c) - shift - fixed.node_positions(a))) > 1e-3


# ------------------------------------------------------------------ steady lean under acceleration
@pytest.mark.parametrize("accel", [1.0, 3.0])
def test_on_an_accelerating_base_the_tether_trails_at_atan_a_over_g(accel: float) -> None:
    """The vehicle hangs below the anchor on a straight tether; the whole chain accelerates at a."""
    n, length = 4, 0.5
    anchor = np.array([0.0, 0.0, -10.0])
    tether = TetherParams(links=n, link_length=length, root_stiffness=0.0, root_damping=0.0,
                          base=UniformBase(start=anchor, acceleration=[accel, 0.0, 0.0]))
    model = TetheredMulticopter(VehicleParams(), tether, FREE_SPACE)
    lean = math.atan2(accel, G)
    down = np.array([-math.sin(lean), 0.0, math.cos(lean)])  # effective gravity g e3 - a e1, normalised
    stretch = model.total_mass() * math.hypot(accel, G) / tether.anchor_stiffness
    vehicle = anchor + (stretch + n * length) * down
    s0 = initial.with_links(vehicle, np.tile(-down, (n, 1)))

    def angle(m: TetheredMulticopter, s: State) -> float:
        rope = m.anchor_at(s.time)[0] - s.position
        return math.atan2(rope[0], -rope[2])  # trailing behind the anchor, from the vertical

    s = s0
    angles = []
    for _ in range(3000):
        s = model.step(s, 0.001)
        angles.append(angle(model, s))
    assert np.max(np.abs(np.array(angles) - lean)) < 1e-6
    assert s.velocity[0] == pytest.approx(accel * s.time, rel=1e-6)  # it kept up with the base
    # The same leaning start under a base at rest swings: the check can tell.
    rest = TetheredMulticopter(VehicleParams(), dataclasses.replace(tether, base=UniformBase(start=anchor),
                                                                    anchor=None), FREE_SPACE)
    s = s0
    swing = []
    for _ in range(1000):
        s = rest.step(s, 0.001)
        swing.append(angle(rest, s))
    assert np.max(np.abs(np.array(swing) - lean)) > 0.1 * lean


# ------------------------------------------------------------------ energy balance
def _hanging_bob(base) -> tuple[TetheredMulticopter, State]:
    """Undamped: the vehicle hanging below the anchor of a moving base, no air, no ground."""
    n, length = 4, 0.5
    tether = TetherParams(links=n, link_length=length, stiffness=0.3, damping=0.0, root_stiffness=0.0,
                          root_damping=0.0, anchor_damping=0.0, base=base)
    model = TetheredMulticopter(VehicleParams(), tether, FREE_SPACE)
    anchor, velocity = model.anchor_at(0.0)
    Q = np.array([[0.2, 0.0, -1.0], [0.0, 0.3, -1.0], [-0.1, 0.1, -1.0], [0.1, -0.2, -1.0]])
    Q /= np.linalg.norm(Q, axis=1)[:, None]
    stretch = model.total_mass() * G / tether.anchor_stiffness  # the anchor segment holds the weight
    position = anchor - length * Q.sum(axis=0) + np.array([0.0, 0.0, stretch])
    s = State(position=position, velocity=velocity, attitude=np.eye(3), body_rates=[0.1, 0.0, -0.2],
              link_directions=Q, link_rates=np.zeros((n, 3)))
    return model, s


def _energy_residual(base, dt: float, duration: float) -> tuple[float, float, float]:
    model, s = _hanging_bob(base)
    e0 = model.energy(s)
    power = [model.base_power(s)]
    for _ in range(round(duration / dt)):
        s = model.step(s, dt)
        power.append(model.base_power(s))
    p = np.array(power)
    work = dt / 3.0 * (p[0] + p[-1] + 4.0 * p[1:-1:2].sum() + 2.0 * p[2:-1:2].sum())  # Simpson
    return model.energy(s) - e0, work, float(np.max(np.abs(p)))


BASES = {
    "truck on a circle, starting up": Truck(speed=6.0, max_acceleration=3.0, max_jerk=6.0, path="circle",
                                            radius=12.0, start=[0.0, 0.0, -20.0],
                                            anchor_offset=[-2.0, 1.0, -1.0]),
    "ship in a steep sea": Ship(sea=SeaState(significant_height=3.0, peak_period=3.0, direction=2.5, seed=2),
                                length=8.0, beam=3.0, speed=2.0, start=[0.0, 0.0, -20.0],
                                anchor_offset=[-3.0, 1.0, -1.5]),
}


@pytest.mark.parametrize("name", list(BASES))
def test_energy_changes_by_the_work_of_the_base(name: str) -> None:
    base = BASES[name]
    change, work, peak = _energy_residual(base, 0.001, 2.0)
    coarse_change, coarse_work, _ = _energy_residual(base, 0.002, 2.0)
    residual, coarse = abs(change - work), abs(coarse_change - coarse_work)
    print(f"{name}: work {work:.4f} J (peak power {peak:.1f} W), residual {residual:.2e} J at 1 ms, "
          f"{coarse:.2e} J at 2 ms: order {math.log2(coarse / residual):.2f}")
    assert abs(work) > 1.0  # the base does real work
    assert residual < 1e-6 * abs(work)
    assert coarse / residual > 8.0  # integrator error, fourth order: it shrinks ~16x per halving


# ------------------------------------------------------------------ RK4 order with a moving base
def _convergence_case() -> tuple[TetheredMulticopter, State]:
    # Mild enough that the anchor segment stays taut: its slack kink would cap the order anywhere.
    base = Ship(sea=SeaState(significant_height=0.5, peak_period=3.0, direction=2.0, seed=1), length=6.0,
                beam=2.0, speed=1.0, start=[0.0, 0.0, -20.0], anchor_offset=[-2.0, 1.0, -1.0])
    tether = TetherParams(links=4, link_length=0.5, stiffness=0.2, damping=0.05, root_stiffness=0.0,
                          root_damping=0.0, anchor_damping=10.0, base=base)
    _, s = _hanging_bob(base)
    return TetheredMulticopter(VehicleParams(), tether, FREE_SPACE), s


def _final(model: TetheredMulticopter, s: State, dt: float, held: bool = False) -> np.ndarray:
    slackest = math.inf
    for _ in range(round(0.5 / dt)):
        if held:  # the anchor held at its start-of-step place and velocity over the step
            track = np.tile(anchor_track(model.tether.base, s.time, dt)[0], (3, 1))
            y = np.empty_like(s.flat)
            status, _ = dynamics.rk4_step_moving(s.flat, dt, 0.0, np.zeros(3), model.wind_at(s.time),
                                                 model._links, model.node_mass, model._scalars, model._J,
                                                 model._J_inv, model._gear, track, y)
            assert status == dynamics.OK
            s = State.from_flat(y, model.links, s.time + dt)
        else:
            s = model.step(s, dt)
        slackest = min(slackest, float(np.linalg.norm(model.anchor_force(s))))
    assert slackest > 1.0  # the premise: the anchor segment never goes slack
    return model.node_positions(s).ravel()


def test_rk4_is_fourth_order_with_the_anchor_on_a_moving_base() -> None:
    model, s0 = _convergence_case()
    steps = (0.004, 0.002, 0.001, 0.0005)
    fine = _final(model, s0.copy(), steps[-1] / 8)
    errors = [float(np.max(np.abs(_final(model, s0.copy(), dt) - fine))) for dt in steps]
    orders = np.log2(np.array(errors[:-1]) / np.array(errors[1:]))
    held = [float(np.max(np.abs(_final(model, s0.copy(), dt, held=True) - fine))) for dt in steps[:2]]
    print(f"errors {[f'{e:.1e}' for e in errors]}, orders {np.round(orders, 2)}; held anchor "
          f"{[f'{e:.1e}' for e in held]}, order {math.log2(held[0] / held[1]):.2f}")
    assert np.all((orders > 3.5) & (orders < 4.5))
    assert math.log2(held[0] / held[1]) < 1.5  # what the per-stage anchor buys


# ------------------------------------------------------------------ a drum on a ship
def test_a_reeling_tether_on_a_ship_keeps_its_fairlead_on_the_moving_drum() -> None:
    ship = Ship(sea=SeaState(significant_height=2.0, peak_period=4.0, direction=2.5, seed=0), length=10.0,
                beam=4.0, speed=2.0)
    tether = TetherParams(stiffness=0.2, damping=0.05, base=ship, anchor_stiffness=2000.0)
    reel = ReelingTether(None, tether, Environment(ground_contact=False), ReelParams())
    links, last = reel.layout(5.0)
    anchor0 = ship.sample(0.0).position
    s = reel.start(initial.with_links(anchor0 - [0.0, 0.0, 5.0], np.tile([0.0, 0.0, 1.0], (links, 1)),
                                      velocity=ship.sample(0.0).velocity), last, 0.0)
    thrust = 1.1 * G * (reel.vehicle.mass + 5.0 * 0.25)
    gap, moved = [], []
    for _ in range(2000):
        s = reel.step(s, 0.001, thrust)
        model = reel.model_of(s)
        fairlead = model.node_positions(s)[-1]
        anchor = model.anchor_at(s.time)[0]
        gap.append(float(np.linalg.norm(fairlead - anchor)))
        moved.append(float(np.linalg.norm(anchor - anchor0)))
    assert max(moved) > 2.0  # the deck went somewhere
    assert max(gap) < 0.05  # and the drum end went with it


@pytest.mark.parametrize(("rate", "accel"), [(0.3, 0.4), (-0.25, -0.2)], ids=["paying-out", "reeling-in"])
def test_a_reeling_tether_on_a_ship_balances_energy_with_winch_and_base_work(rate: float,
                                                                            accel: float) -> None:
    """Undamped: the energy changes by the thrust's, the winch's and the base's work plus the energy the
    paid-out cable brings from the moving rim (u = v_anchor - l-dot q_n), less its joining the span."""
    ship = Ship(sea=SeaState(significant_height=1.0, peak_period=3.0, direction=2.5, seed=4), length=6.0,
                beam=3.0, speed=1.5, anchor_offset=[-2.0, 0.5, -1.0])
    tether = TetherParams(stiffness=0.3, damping=0.0, root_stiffness=0.2, root_damping=0.0,
                          anchor_damping=0.0, base=ship)
    reel = ReelingTether(VehicleParams(), tether, FREE_SPACE, ReelParams())
    links, last = 3, 0.35
    rng = np.random.default_rng(3)
    Q = np.tile([0.0, 0.0, 1.0], (links, 1)) + 0.3 * rng.normal(size=(links, 3))
    Q /= np.linalg.norm(Q, axis=1)[:, None]
    lengths = np.array([0.4, 0.4, last])
    anchor, anchor_velocity = reel.exact_model(links, last).anchor_at(0.0)
    start = reel.start(initial.with_links(anchor - lengths @ Q, Q, velocity=anchor_velocity), last, rate)
    thrust = G * (reel.vehicle.mass + 0.25 * 1.15)

    def power(s: State) -> tuple[float, float]:
        terms = reel.power(s, thrust, None, accel)
        base = reel.model_of(s).base_power(s)
        total = terms["winch"] + terms["inflow"] - terms["joining"] + base
        return total - thrust * float(s.attitude[:, 2] @ s.velocity), base

    residuals = []
    for dt in (1e-3, 5e-4):
        s = start.copy()
        e0 = reel.energy(s)
        p_prev, b_prev = power(s)
        supplied = base_work = 0.0
        for _ in range(round(0.4 / dt) // 2):
            mid = reel.step(s, dt, thrust, reel_acceleration=accel)
            end = reel.step(mid, dt, thrust, reel_acceleration=accel)
            assert end.links == links
            (p_mid, b_mid), (p_end, b_end) = power(mid), power(end)
            supplied += dt / 3.0 * (p_prev + 4.0 * p_mid + p_end)
            base_work += dt / 3.0 * (b_prev + 4.0 * b_mid + b_end)
            s, p_prev, b_prev = end, p_end, b_end
        residuals.append(abs(reel.energy(s) - e0 - supplied))
    print(f"reeling {rate:+.2f} m/s on a ship: base work {base_work:.4f} J; residual {residuals[0]:.1e} J at "
          f"1 ms, {residuals[1]:.1e} J at 0.5 ms")
    assert abs(base_work) > 0.05  # the deck did real work
    assert residuals[0] < 1e-6 * max(1.0, abs(base_work))
    assert residuals[1] < residuals[0] / 8.0  # integration error: fourth order

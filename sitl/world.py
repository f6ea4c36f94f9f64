"""The simulated world built from the configuration: model, rotors, initial state, and the changes
faults make to it (wind, tether snag, tether break). Pure: configuration and state in, objects out.

Models are cheap to construct (the compiled kernels are shared), so a fault that changes the physics
builds a new TetheredMulticopter and the simulation continues from the same State.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from sitl.config import SimConfig, TetherConfig, WindConfig
from sitl.sensors import derived_seed
from vehicle_model import (
    Environment,
    Gust,
    State,
    TetheredMulticopter,
    TetherParams,
    Turbulence,
    VehicleParams,
    Wind,
    initial,
    rotation_from_euler,
    rotors,
)


def vehicle_params(config: SimConfig) -> VehicleParams:
    v = config.vehicle
    return VehicleParams(
        mass=v.mass,
        inertia=np.diag(v.inertia),
        arm_length=v.arm_length,
        drag_area=v.drag_area,
        gear_points=np.array(v.gear_points, dtype=float),
        gear_stiffness=v.gear_stiffness,
        gear_damping=v.gear_damping,
        gear_friction=v.gear_friction,
    )


def tether_params(tether: TetherConfig) -> TetherParams:
    return TetherParams(
        links=tether.links,
        node_mass=tether.node_mass,
        link_length=tether.link_length,
        stiffness=tether.stiffness,
        damping=tether.damping,
        root_stiffness=tether.root_stiffness,
        root_damping=tether.root_damping,
        model=tether.model,
        paper_epsilon=tether.paper_epsilon,
        diameter=tether.diameter,
        drag_coefficient=tether.drag_coefficient,
        anchor=np.array(tether.anchor, dtype=float) if tether.anchored else None,
        anchor_stiffness=tether.anchor_stiffness,
        anchor_damping=tether.anchor_damping,
        anchor_length=tether.anchor_length,
        ground_friction=tether.ground_friction,
    )


def wind_model(wind: WindConfig, seed: int) -> Wind:
    """The configured wind; the turbulence phases derive from the run's seed."""
    gust = None
    if any(a != 0.0 for a in wind.gust_amplitude):
        gust = Gust(
            start=wind.gust_start, duration=wind.gust_duration, amplitude=np.array(wind.gust_amplitude)
        )
    turbulence = None
    if wind.turbulence_intensity > 0.0:
        turbulence = Turbulence(
            intensity=wind.turbulence_intensity,
            length_scale=wind.turbulence_length_scale,
            reference_speed=wind.turbulence_reference_speed,
            seed=derived_seed(seed, "wind"),
        )
    return Wind(mean=np.array(wind.mean, dtype=float), gust=gust, turbulence=turbulence)


def environment(config: SimConfig, wind: Wind) -> Environment:
    e = config.environment
    return Environment(
        gravity=e.gravity,
        air_density=e.air_density,
        wind=wind,
        ground_contact=e.ground_contact,
        node_contact_frequency=e.node_contact_frequency,
        node_contact_damping_ratio=e.node_contact_damping_ratio,
        friction_velocity=e.friction_velocity,
    )


def build_model(config: SimConfig) -> TetheredMulticopter:
    """The tethered multicopter of the configuration (raises ValueError from vehicle_model on bad values)."""
    return TetheredMulticopter(
        vehicle_params(config),
        tether_params(config.tether),
        environment(config, wind_model(config.wind, config.seed)),
    )


def build_rotors(config: SimConfig) -> rotors.Rotors:
    frame = rotors.frame_by_name(config.vehicle.frame, config.vehicle.arm_length)
    r = config.rotors
    return rotors.Rotors(
        frame,
        rotors.RotorParams(
            max_thrust=r.max_thrust, torque_coefficient=r.torque_coefficient, time_constant=r.time_constant
        ),
    )


# ------------------------------------------------------------------------------------------ initial state
def initial_state(model: TetheredMulticopter, config: SimConfig) -> State:
    """Landed on the gear at the start point (tether on the ground), or hanging in the air."""
    start = config.start
    yaw = math.radians(start.yaw_deg)
    if config.tether.layout == "hanging":
        s = initial.hanging(model, np.array([start.north_m, start.east_m, -start.altitude_m]))
    elif model.tether.anchor is not None:
        s = landed_to_anchor(model, (start.north_m, start.east_m))
    else:
        s = initial.landed(model, (start.north_m, start.east_m))
    if yaw != 0.0:
        s.attitude = rotation_from_euler(0.0, 0.0, yaw)
    if config.tether.layout == "hanging":
        return s
    return settle(model, s, 1.0 / config.rates.physics_hz)


def settle(model: TetheredMulticopter, state: State, dt: float, seconds: float = 2.0) -> State:
    """Let a landed vehicle and its tether come to rest (gear compressed, nodes in ground contact).

    The laid-out shapes touch the ground without pressing on it; two seconds with the motors off
    load the springs, so the first sensor frame already reads a vehicle at rest. The clock restarts.
    """
    s = state
    moment = np.zeros(3)
    for _ in range(round(seconds / dt)):
        s = model.step(s, dt, 0.0, moment)
    return State(s.position, s.velocity, s.attitude, s.body_rates, s.link_directions, s.link_rates, 0.0)


def _ring_radius(chords: np.ndarray, gap: float) -> float:
    """Radius of the circle on which `chords` and the closing chord `gap` make a closed polygon that
    goes the long way round (the tether loops out and comes back to the anchor)."""

    def excess(radius: float) -> float:
        angles = 2.0 * np.arcsin(np.minimum(chords / (2.0 * radius), 1.0))
        return float(np.sum(angles)) + 2.0 * math.asin(min(gap / (2.0 * radius), 1.0)) - 2.0 * math.pi

    low = max(float(np.max(chords)), gap) / 2.0
    high = float(np.sum(chords) + gap)  # excess(high) < 0: the polygon fits comfortably
    if excess(low) < 0.0:
        raise ValueError("tether too short to loop from the vehicle to the anchor on the ground")
    for _ in range(200):
        mid = 0.5 * (low + high)
        if excess(mid) > 0.0:
            low = mid
        else:
            high = mid
    return 0.5 * (low + high)


def landed_to_anchor(model: TetheredMulticopter, position_ne: tuple[float, float]) -> State:
    """Vehicle landed at `position_ne`; the tether laid flat in a loop whose far end is at the anchor.

    A field tether lies on the ground between the drone and its winch. The links are laid as a
    polygon inscribed in one circle through the vehicle and the anchor, so every joint bends by the
    same small angle (about 20 degrees for 20 links) and the last node sits exactly on the anchor:
    nothing is stretched or sprung at t = 0. The first link drops from the centre of mass to the ground.
    """
    tether = model.tether
    height = model.vehicle.gear_height
    lengths = np.asarray(tether.link_length, dtype=float)
    start = np.array(position_ne, dtype=float)
    anchor = np.asarray(tether.anchor[:2], dtype=float)
    drop = min(height, 0.9 * lengths[0])
    chords = lengths.copy()
    chords[0] = math.sqrt(lengths[0] ** 2 - drop**2)
    gap = float(np.linalg.norm(anchor - start))
    if gap < 1e-6:
        raise ValueError("the anchor is under the vehicle: move start or tether.anchor apart")
    radius = _ring_radius(chords, gap)
    along = (anchor - start) / gap
    left = np.array([-along[1], along[0]])
    centre = start + along * gap / 2.0 + left * math.sqrt(max(radius**2 - gap**2 / 4.0, 0.0))
    angle = math.atan2(start[1] - centre[1], start[0] - centre[0])
    to_anchor = math.atan2(anchor[1] - centre[1], anchor[0] - centre[0])
    short_way = (to_anchor - angle + math.pi) % (2.0 * math.pi) - math.pi
    turn = -math.copysign(1.0, short_way)  # walk the long way round
    vertices = [start]
    for chord in chords:
        angle += turn * 2.0 * math.asin(min(chord / (2.0 * radius), 1.0))
        vertices.append(centre + radius * np.array([math.cos(angle), math.sin(angle)]))
    directions = np.zeros((len(chords), 3))
    for i in range(len(chords)):
        directions[i, :2] = vertices[i + 1] - vertices[i]
    directions[0, 2] = drop
    # The last node goes exactly onto the anchor; round-off of the walk is below a micrometre.
    return initial.with_links(np.array([start[0], start[1], -height]), directions)


# ------------------------------------------------------------------------------------------ fault changes
def with_wind(model: TetheredMulticopter, wind: Wind) -> TetheredMulticopter:
    """The same vehicle and tether in a new wind."""
    env = dataclasses.replace(model.environment, wind=wind)
    return TetheredMulticopter(model.vehicle, model.tether, env)


def snag(
    model: TetheredMulticopter, state: State, node: int | None = None
) -> tuple[TetheredMulticopter, State]:
    """The tether catches at `node` (default: its far end): that node is now anchored where it is.

    Links beyond the snag no longer move the vehicle and are dropped from the model; the vehicle and
    the links up to the snag continue from the same state.
    """
    n = model.links
    if n == 0:
        raise ValueError("no tether to snag")
    node = n if node is None else int(node)
    if not 1 <= node <= n:
        raise ValueError(f"snag node must be 1..{n}, got {node}")
    point = model.node_positions(state)[node].copy()
    tether = model.tether
    params = dataclasses.replace(
        tether,
        links=node,
        node_mass=tether.node_mass[:node],
        link_length=tether.link_length[:node],
        anchor=point,
        anchor_length=0.0,
    )
    new_model = TetheredMulticopter(model.vehicle, params, model.environment)
    new_state = State(
        state.position,
        state.velocity,
        state.attitude,
        state.body_rates,
        state.link_directions[:node],
        state.link_rates[:node],
        state.time,
    )
    return new_model, new_state


def detach(model: TetheredMulticopter, state: State) -> tuple[TetheredMulticopter, State]:
    """The tether breaks at the vehicle: continue with the vehicle alone."""
    params = dataclasses.replace(model.tether, links=0, node_mass=0.1, link_length=0.4, anchor=None)
    new_model = TetheredMulticopter(model.vehicle, params, model.environment)
    new_state = State(
        state.position,
        state.velocity,
        state.attitude,
        state.body_rates,
        np.zeros((0, 3)),
        np.zeros((0, 3)),
        state.time,
    )
    return new_model, new_state

"""The simulated world built from the configuration: model, rotors, initial state, and the changes
faults make to it (wind, tether snag, tether break). Pure: configuration and state in, objects out.

Models are cheap to construct (the compiled kernels are shared), so a fault that changes the physics
builds a new TetheredMulticopter and the simulation continues from the same State.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from mavlink_wire.numba_start import import_numba_arrays_without_scipy
from sitl import faults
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
from vehicle_model.base_motion import BaseMotion, SeaState, Ship, Truck

# The physics server's first kernel loads from here: numba without SciPy's BLAS probe first (not in
# sitl's __init__: a telemetry machine imports sitl and never numba).
import_numba_arrays_without_scipy()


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


def base_motion(config: SimConfig) -> BaseMotion | None:
    """The configured moving base, placed so that its anchor is at tether.anchor at t = 0; None if fixed.

    Raises ValueError (base_motion's own message) on a bad value.
    """
    b = config.base
    if not b.moving:
        return None
    heading = math.radians(b.heading_deg)
    if b.kind == "truck":
        def build(start: np.ndarray) -> BaseMotion:
            return Truck(speed=b.speed, max_acceleration=b.max_acceleration, max_jerk=b.max_jerk, path=b.path,
                         heading=heading, radius=b.radius, length=b.length, width=b.width, start=start,
                         start_time=b.start_time, anchor_offset=np.array(b.anchor_offset, dtype=float))
    else:
        sea = SeaState(significant_height=b.significant_height, peak_period=b.peak_period, gamma=b.gamma,
                       direction=math.radians(b.wave_direction_deg), seed=b.sea_seed)

        def build(start: np.ndarray) -> BaseMotion:
            return Ship(sea=sea, length=b.ship_length, beam=b.beam, speed=b.speed, heading=heading,
                        start=start, anchor_offset=np.array(b.anchor_offset, dtype=float))
    at_origin = build(np.zeros(3)).sample(0.0).position  # both motions are linear in their start point
    return build(np.array(config.tether.anchor, dtype=float) - at_origin)


def tether_params(tether: TetherConfig, base: BaseMotion | None = None) -> TetherParams:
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
        # On a moving base the anchor is where the base has it at t = 0 (TetherParams fills it in).
        anchor=np.array(tether.anchor, dtype=float) if tether.anchored and base is None else None,
        anchor_stiffness=tether.anchor_stiffness,
        anchor_damping=tether.anchor_damping,
        anchor_length=tether.anchor_length,
        ground_friction=tether.ground_friction,
        base=base,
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
    return Wind(
        mean=np.array(wind.mean, dtype=float), gust=gust, turbulence=turbulence,
        origin=np.array(wind.field_origin, dtype=float),
    )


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
        tether_params(config.tether, base_motion(config) if config.tether.anchored else None),
        environment(config, wind_model(config.wind, config.seed)),
    )


def build_rotors(config: SimConfig) -> rotors.Rotors:
    v = config.vehicle
    positions = np.array(v.rotor_positions) if v.rotor_positions else None
    frame = rotors.frame_by_name(v.frame, v.arm_length, positions)
    r = config.rotors
    return rotors.Rotors(
        frame,
        rotors.RotorParams(
            max_thrust=r.max_thrust,
            torque_coefficient=r.torque_coefficient,
            time_constant=r.time_constant,
            time_constant_down=r.time_constant_down or None,
        ),
    )


# ------------------------------------------------------------------------------------------ initial state
def initial_state(model: TetheredMulticopter, config: SimConfig) -> State:
    """Landed on the gear at the start point (tether on the ground), or hanging in the air."""
    start = config.start
    yaw = math.radians(start.yaw_deg)
    if config.tether.layout == "hanging":
        s = initial.hanging(model, np.array([start.north_m, start.east_m, -start.altitude_m]))
    else:  # on the gear; an anchored tether is laid in a loop that ends on the winch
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
    resting = at_rest(model)
    for _ in range(round(seconds / dt)):
        s = resting.step(s, dt, 0.0, moment)
    return State(s.position, s.velocity, s.attitude, s.body_rates, s.link_directions, s.link_rates, 0.0)


def at_rest(model: TetheredMulticopter) -> TetheredMulticopter:
    """The model with its base held where it is at t = 0: what the landed start settles on, since the
    settling's two seconds are taken back (the clock restarts) and the base starts moving only then."""
    if not model.tether.moving_base:
        return model
    return TetheredMulticopter(model.vehicle, dataclasses.replace(model.tether, base=None), model.environment)


# ------------------------------------------------------------------------------------------ fault changes
def with_wind(model: TetheredMulticopter, wind: Wind) -> TetheredMulticopter:
    """The same vehicle and tether in a new wind."""
    env = dataclasses.replace(model.environment, wind=wind)
    return TetheredMulticopter(model.vehicle, model.tether, env)


def wind_after(wind: Wind, change: object, now: float) -> Wind:
    """The wind once a WindChange (new mean) or a WindGust (a gust starting `now`) has applied."""
    if isinstance(change, faults.WindChange):
        return dataclasses.replace(wind, mean=np.array(change.mean, dtype=float))
    if isinstance(change, faults.WindGust):
        gust = Gust(start=now, duration=change.duration_s, amplitude=np.array(change.amplitude, dtype=float))
        return dataclasses.replace(wind, gust=gust)
    raise TypeError(f"not a wind change: {change!r}")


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
        base=None,  # it caught on something fixed in the world, not on the base
    )
    new_model = TetheredMulticopter(model.vehicle, params, model.environment)
    return new_model, state.with_tether(state.link_directions[:node], state.link_rates[:node])


def detach(model: TetheredMulticopter, state: State) -> tuple[TetheredMulticopter, State]:
    """The tether breaks at the vehicle: continue with the vehicle alone."""
    params = dataclasses.replace(model.tether, links=0, node_mass=0.1, link_length=0.4, anchor=None,
                                 base=None)
    new_model = TetheredMulticopter(model.vehicle, params, model.environment)
    return new_model, state.with_tether(np.zeros((0, 3)), np.zeros((0, 3)))

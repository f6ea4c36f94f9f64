"""Initial states: hovering with a given tether shape, or landed with the tether on the ground."""

from __future__ import annotations

import numpy as np

from vehicle_model.model import TetheredMulticopter
from vehicle_model.state import State


def with_links(position: np.ndarray, directions: np.ndarray, attitude: np.ndarray | None = None,
               velocity: np.ndarray | None = None) -> State:
    """A state at rest (apart from `velocity`) with the given link directions (normalised here)."""
    q = np.array(directions, dtype=float).reshape(-1, 3)
    norms = np.linalg.norm(q, axis=1)
    if np.any(norms == 0.0):
        raise ValueError("link directions must be non-zero vectors")
    q = q / norms[:, None]
    return State(position=np.asarray(position, dtype=float),
                 velocity=np.zeros(3) if velocity is None else np.asarray(velocity, dtype=float),
                 attitude=np.eye(3) if attitude is None else np.asarray(attitude, dtype=float),
                 body_rates=np.zeros(3), link_directions=q, link_rates=np.zeros_like(q))


def hanging(model: TetheredMulticopter, position: np.ndarray) -> State:
    """Vehicle level at `position`, every link straight down (the static equilibrium in still air)."""
    return with_links(position, np.tile([0.0, 0.0, 1.0], (model.links, 1)))


def horizontal(model: TetheredMulticopter, position: np.ndarray, heading: float = 0.0) -> State:
    """Every link horizontal along `heading` (rad from north): the paper's initial condition."""
    direction = [np.cos(heading), np.sin(heading), 0.0]
    return with_links(position, np.tile(direction, (model.links, 1)))


def landed(model: TetheredMulticopter, position_ne: np.ndarray = (0.0, 0.0),
           toward: np.ndarray | None = None, clearance: float = 0.002) -> State:
    """Vehicle resting level on its gear at `position_ne`; the tether laid on the ground.

    The first link drops from the centre of mass to just above the ground; the rest lie flat in a
    zig-zag that heads toward `toward` (a NED point, the anchor by default) and folds back on itself
    in lanes 0.3 m apart until all of it is laid, so that its length always fits.
    """
    north, east = float(position_ne[0]), float(position_ne[1])
    height = model.vehicle.gear_height
    position = np.array([north, east, -height])
    n = model.links
    if n == 0:
        return with_links(position, np.zeros((0, 3)))
    target = model.tether.anchor if toward is None else np.asarray(toward, dtype=float)
    heading = np.array([1.0, 0.0]) if target is None else np.asarray(target[:2]) - position[:2]
    if np.linalg.norm(heading) < 1e-9:
        heading = np.array([1.0, 0.0])
    heading = heading / np.linalg.norm(heading)
    side = np.array([-heading[1], heading[0]])
    lengths = model.tether.link_length
    lane = max(0.1, float(np.linalg.norm(target[:2] - position[:2]))) if target is not None else 2.0
    directions = np.zeros((n, 3))
    drop = height - clearance
    first = lengths[0]
    horizontal_first = np.sqrt(max(first**2 - drop**2, 0.0))
    directions[0] = [*(heading * horizontal_first), min(drop, first)]
    along, sign = horizontal_first, 1.0
    for i in range(1, n):
        step = lengths[i]
        if (sign > 0 and along + step > lane) or (sign < 0 and along - step < 0.0):
            directions[i] = [*side, 0.0]  # turn into the next lane
            sign = -sign
            continue
        directions[i] = [*(heading * sign), 0.0]
        along += sign * step
    return with_links(position, directions)

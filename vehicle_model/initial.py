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
           toward: np.ndarray | None = None) -> State:
    """Vehicle resting level on its gear at `position_ne`; the tether laid flat on the ground.

    Seen from above, the tether is laid on one circular arc from the vehicle to the anchor (or the
    `toward` point), so the anchor segment starts relaxed and every joint bends by the same small
    angle; the first link drops from the centre of mass to just above the ground. Without an anchor
    it lies straight, heading north.
    """
    north, east = float(position_ne[0]), float(position_ne[1])
    height = model.vehicle.gear_height
    position = np.array([north, east, -height])
    n = model.links
    if n == 0:
        return with_links(position, np.zeros((0, 3)))
    lengths = model.tether.link_length
    target = model.tether.anchor if toward is None else np.asarray(toward, dtype=float)
    heading = np.array([1.0, 0.0]) if target is None else np.asarray(target[:2], dtype=float) - position[:2]
    if np.linalg.norm(heading) < 1e-9:
        heading = np.array([1.0, 0.0])
    heading = heading / np.linalg.norm(heading)
    drop = min(height, 0.9 * lengths[0])  # nodes touch the ground without pressing on it
    flat = lengths.astype(float).copy()
    flat[0] = np.sqrt(max(lengths[0] ** 2 - drop**2, 0.0))  # the first link's ground projection
    if target is None:
        plan = np.tile(heading, (n, 1))
    else:
        plan = _arc_directions(position[:2], np.asarray(target[:2], dtype=float), flat)
    directions = np.zeros((n, 3))
    directions[:, :2] = plan
    directions[0] = [*(plan[0] * flat[0]), drop]
    return with_links(position, directions)


def _arc_directions(start: np.ndarray, end: np.ndarray, lengths: np.ndarray) -> np.ndarray:
    """Unit 2-D directions of chords of the given lengths, inscribed in one circle, from start to end.

    The radius is found by bisection so that the chain closes on `end`; the arc is the long way round
    when the chain is much longer than the distance (a loop of tether lying beside the winch).
    """
    chord = end - start
    distance = float(np.linalg.norm(chord))
    total = float(np.sum(lengths))
    if distance < 1e-6:
        raise ValueError("the anchor is under the vehicle: the tether cannot be laid between them")
    if distance >= total:
        raise ValueError(f"the tether ({total:.2f} m on the ground) cannot reach the anchor "
                         f"{distance:.2f} m away")
    along = chord / distance if distance > 1e-9 else np.array([1.0, 0.0])

    def closing_distance(radius: float) -> float:
        sweep = float(np.sum(2.0 * np.arcsin(np.minimum(lengths / (2.0 * radius), 1.0))))
        return 2.0 * radius * abs(np.sin(0.5 * sweep))

    # Long-way arcs: sweep between pi and 2 pi; closing distance grows with the radius there.
    low = float(np.max(lengths)) / 2.0 + 1e-12
    high = total / np.pi
    if closing_distance(high) < distance:  # short chain relative to the distance: take the minor arc
        low, high = high, 1e6
    for _ in range(200):
        mid = 0.5 * (low + high)
        if closing_distance(mid) < distance:
            low = mid
        else:
            high = mid
    radius = 0.5 * (low + high)
    steps = 2.0 * np.arcsin(np.minimum(lengths / (2.0 * radius), 1.0))
    sweep = float(np.sum(steps))
    # Chord k turns by the cumulative angle; the first chord leaves at -(sweep/2 - steps[0]/2) from
    # the start-to-end line, so that the arc is symmetric about the chord's perpendicular bisector.
    angles = -0.5 * sweep + np.cumsum(steps) - 0.5 * steps
    cos_a, sin_a = np.cos(angles), np.sin(angles)
    side = np.array([-along[1], along[0]])
    return np.column_stack([cos_a * along[0] + sin_a * side[0], cos_a * along[1] + sin_a * side[1]])

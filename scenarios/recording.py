"""The time series of a run: one row per sample, fixed columns, kept as numpy arrays. Pure.

Columns (units in the name's documentation, docs/scenarios.md):
    time                          s of simulation time
    north, east, down             m, vehicle centre of mass, NED (the simulator's frame, origin at home)
    v_north, v_east, v_down       m/s
    roll_deg, pitch_deg, yaw_deg  deg, Z-Y-X Euler angles of body FRD to NED
    q_w, q_x, q_y, q_z            attitude quaternion (w >= 0)
    rate_roll, rate_pitch, rate_yaw   rad/s, body rates (FRD)
    altitude                      m above the ground (-down)
    target_north, ..._down        m, the position the runner commanded (NaN: none in that axis)
    position_error                m, distance to the target over the axes that have one
    theta_1 .. theta_n            deg, polar angle of each link from straight down (the paper's angle)
    azimuth_1 .. azimuth_n        deg, direction each link points to, from north toward east
    tension_north, ..._down       N, force of the tether on the vehicle, NED
    tension                       N, its magnitude
    motor_1 .. motor_k            motor commands 0..1 as the simulator applied them
    thrust                        N, total rotor thrust
    wind_north, ..._down          m/s, the air's velocity
    armed                         0 or 1, as the autopilot's motor outputs say
    landed                        0 or 1: the vehicle stands still on its gear (recording.on_ground)
    tether_length                 m of tether out (with [winch]: the deployed length, varying)
    tether_slack                  m, tether_length minus the straight distance from the anchor to the vehicle
    winch_speed                   m/s, the drum's line speed, positive paying out (NaN: no winch)
    winch_tension                 N, tension at the drum, its load cell (NaN: no winch)
    anchor_north, ..._down        m, NED, where the tether is held (the winch; NaN: a free end)
    mode                          the flight mode, PX4's name (TAKEOFF, HOLD, LAND, ...)
Links that no longer exist (a snag shortens the tether, a break removes it) read NaN.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def column_names(links: int, motors: int) -> list[str]:
    """Every numeric column, in CSV order (`mode` is appended last as text)."""
    names = [
        "time",
        "north",
        "east",
        "down",
        "v_north",
        "v_east",
        "v_down",
        "roll_deg",
        "pitch_deg",
        "yaw_deg",
        "q_w",
        "q_x",
        "q_y",
        "q_z",
        "rate_roll",
        "rate_pitch",
        "rate_yaw",
        "altitude",
        "target_north",
        "target_east",
        "target_down",
        "position_error",
    ]
    names += [f"theta_{i + 1}" for i in range(links)]
    names += [f"azimuth_{i + 1}" for i in range(links)]
    names += ["tension_north", "tension_east", "tension_down", "tension"]
    names += [f"motor_{i + 1}" for i in range(motors)]
    names += ["thrust", "wind_north", "wind_east", "wind_down", "armed", "landed"]
    names += ["tether_length", "tether_slack", "winch_speed", "winch_tension"]
    names += ["anchor_north", "anchor_east", "anchor_down"]
    return names


@dataclass
class Sample:
    """One instant, as both runners can observe it (NED, SI; angles in radians here)."""

    time: float
    position: np.ndarray
    velocity: np.ndarray
    euler: np.ndarray  # rad: roll, pitch, yaw
    quaternion: np.ndarray  # w, x, y, z
    body_rates: np.ndarray
    target: np.ndarray
    link_angles: np.ndarray  # rad, polar, one per existing link
    link_azimuths: np.ndarray  # rad
    tension: np.ndarray  # N, NED, on the vehicle
    motors: np.ndarray
    thrust: float
    wind: np.ndarray
    armed: bool
    landed: bool
    mode: str
    nodes: np.ndarray  # (links + 1, 3) NED positions, row 0 the vehicle
    tether_length: float = math.nan  # m out (the winch's deployed length when there is one)
    winch_speed: float = math.nan  # m/s, positive paying out
    winch_tension: float = math.nan  # N at the drum
    anchor: np.ndarray = field(default_factory=lambda: np.full(3, math.nan))  # NED, m


REST_MARGIN = 0.05  # m above its resting height that still counts as standing on the gear
REST_SPEED = 0.1  # m/s


def on_ground(position: np.ndarray, velocity: np.ndarray, gear_height: float) -> bool:
    """The vehicle stands on its gear: centre of mass at most REST_MARGIN above its resting height, and still.

    Both runners use this physical definition for the `landed` column and condition, whatever the
    autopilot's own landed detector says (it decides when to disarm).
    """
    return bool(-position[2] <= gear_height + REST_MARGIN and float(np.linalg.norm(velocity)) < REST_SPEED)


def slack(s: Sample) -> float:
    """Tether out beyond the straight line from the anchor to the vehicle (m); NaN without an anchor."""
    return float(s.tether_length - np.linalg.norm(s.position - s.anchor))


def position_error(position: np.ndarray, target: np.ndarray) -> float:
    """Distance to the target over the axes that have one (NaN when none has)."""
    given = ~np.isnan(target)
    if not np.any(given):
        return math.nan
    return float(np.linalg.norm((position - target)[given]))


@dataclass
class Recording:
    """The rows of one run, appended sample by sample, then read as arrays by column name."""

    links: int
    motors: int
    names: list[str] = field(init=False)
    _rows: list[np.ndarray] = field(default_factory=list, repr=False)
    _nodes: list[np.ndarray] = field(default_factory=list, repr=False)
    modes: list[str] = field(default_factory=list)
    _array: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        self.names = column_names(self.links, self.motors)
        self._index = {name: i for i, name in enumerate(self.names)}

    def __len__(self) -> int:
        return len(self._rows)

    def add(self, s: Sample) -> None:
        n = self.links
        theta = np.full(n, math.nan)
        azimuth = np.full(n, math.nan)
        count = min(n, len(s.link_angles))
        theta[:count] = np.degrees(s.link_angles[:count])
        azimuth[:count] = np.degrees(s.link_azimuths[:count])
        motors = np.full(self.motors, math.nan)
        motors[: min(self.motors, len(s.motors))] = s.motors[: self.motors]
        row = np.concatenate(
            [
                [s.time],
                s.position,
                s.velocity,
                np.degrees(s.euler),
                s.quaternion,
                s.body_rates,
                [-s.position[2]],
                s.target,
                [position_error(s.position, s.target)],
                theta,
                azimuth,
                s.tension,
                [float(np.linalg.norm(s.tension))],
                motors,
                [s.thrust],
                s.wind,
                [float(s.armed), float(s.landed)],
                [s.tether_length, slack(s), s.winch_speed, s.winch_tension],
                s.anchor,
            ]
        )
        self._rows.append(row)
        nodes = np.full((n + 1, 3), math.nan)
        nodes[: min(n + 1, len(s.nodes))] = s.nodes[: n + 1]
        self._nodes.append(nodes)
        self.modes.append(s.mode)
        self._array = None

    @property
    def array(self) -> np.ndarray:
        """(samples, columns) float array in `names` order."""
        if self._array is None:
            self._array = np.array(self._rows) if self._rows else np.zeros((0, len(self.names)))
        return self._array

    def __getitem__(self, name: str) -> np.ndarray:
        return self.array[:, self._index[name]]

    def has(self, name: str) -> bool:
        return name in self._index

    @property
    def time(self) -> np.ndarray:
        return self["time"]

    @property
    def theta(self) -> np.ndarray:
        """(samples, links) polar angles in degrees."""
        return self.array[:, [self._index[f"theta_{i + 1}"] for i in range(self.links)]]

    def anchor_points(self, inside: np.ndarray | None = None) -> np.ndarray:
        """Where the tether was held (NED, m), a row per sample (in the mask `inside`) that has one."""
        if not self.has("anchor_north"):
            return np.zeros((0, 3))
        anchor = np.column_stack([self["anchor_north"], self["anchor_east"], self["anchor_down"]])
        if inside is not None:
            anchor = anchor[inside]
        return anchor[np.all(np.isfinite(anchor), axis=1)]

    @property
    def nodes(self) -> np.ndarray:
        """(samples, links + 1, 3) node positions (NED, m)."""
        return np.array(self._nodes) if self._nodes else np.zeros((0, self.links + 1, 3))

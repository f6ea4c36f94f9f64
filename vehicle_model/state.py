"""The state of the tethered multicopter: one named field per physical quantity.

The fields are views into one flat vector (r, v, R, Omega, q_1..q_n, w_1..w_n), the layout the
compiled integrator works on, so a step passes one array in and gets one array out instead of
packing and unpacking six. Assigning a field copies the values into that vector (shape-checked).
"""

from __future__ import annotations

import numpy as np

_FIELDS = ("position", "velocity", "attitude", "body_rates", "link_directions", "link_rates")


def flat_size(links: int, reeling: bool = False) -> int:
    """Length of the flat state vector for n links (plus l, l-dot of the last link when reeling)."""
    return 18 + 6 * links + (2 if reeling else 0)


class State:
    """Vehicle and tether state. Frames: NED (inertial), FRD (body).

    position, velocity: vehicle centre of mass in NED (m, m/s), shape (3,).
    attitude: rotation matrix R, body FRD to NED, shape (3, 3).
    body_rates: angular velocity Omega in body axes (rad/s), shape (3,).
    link_directions: row i is q_{i+1}, the unit vector from node i to node i+1 (NED), shape (n, 3).
    link_rates: row i is w_{i+1}, the link's angular velocity in NED, perpendicular to q, shape (n, 3).
    time: simulation time (s); `TetheredMulticopter.step` advances it.
    reel: optional (l, l-dot): the last link's length (m) and payout rate (m/s) when the tether is paid
        out and reeled in at its anchor end (vehicle_model.reeling); None for a fixed-length tether.
    """

    __slots__ = ("_links", "_y", "time")

    def __init__(self, position: np.ndarray, velocity: np.ndarray, attitude: np.ndarray,
                 body_rates: np.ndarray, link_directions: np.ndarray, link_rates: np.ndarray,
                 time: float = 0.0, reel: tuple[float, float] | None = None) -> None:
        q = np.asarray(link_directions, dtype=float)
        links = 0 if q.size == 0 else (q.shape[0] if q.ndim == 2 else -1)
        if links < 0:
            raise ValueError(f"State.link_directions must have shape (n, 3), got {q.shape}")
        if reel is not None and links == 0:
            raise ValueError("State.reel needs at least one link")
        self._links = links
        self._y = np.zeros(flat_size(links, reel is not None))
        if reel is not None:
            self._y[-2:] = _as_array("reel", reel, (2,))
        self.position = position
        self.velocity = velocity
        self.attitude = attitude
        self.body_rates = body_rates
        self.link_directions = link_directions
        self.link_rates = link_rates
        self.time = float(time)

    @classmethod
    def from_flat(cls, y: np.ndarray, links: int, time: float) -> State:
        """Wrap a flat state vector the integrator produced (no copy, no validation: hot path)."""
        s = object.__new__(cls)
        s._links = links
        s._y = y
        s.time = time
        return s

    @property
    def flat(self) -> np.ndarray:
        """The flat vector (r, v, R row-major, Omega, Q row-major, W row-major) the fields view."""
        return self._y

    @property
    def links(self) -> int:
        return self._links

    @property
    def reeling(self) -> bool:
        """True when the last link's length and payout rate are part of the state."""
        return self._y.shape[0] == flat_size(self._links, True)

    @property
    def reel_length(self) -> float:
        """Length of the last (anchor-end) link, m; only for a reeling state."""
        return float(self._y[-2]) if self.reeling else float("nan")

    @property
    def reel_rate(self) -> float:
        """Payout rate of the last link, m/s (positive pays out); 0 for a fixed-length tether."""
        return float(self._y[-1]) if self.reeling else 0.0

    # Each property returns a view into the flat vector; each setter copies into it.
    @property
    def position(self) -> np.ndarray:
        return self._y[0:3]

    @position.setter
    def position(self, value: np.ndarray) -> None:
        self._y[0:3] = _as_array("position", value, (3,))

    @property
    def velocity(self) -> np.ndarray:
        return self._y[3:6]

    @velocity.setter
    def velocity(self, value: np.ndarray) -> None:
        self._y[3:6] = _as_array("velocity", value, (3,))

    @property
    def attitude(self) -> np.ndarray:
        return self._y[6:15].reshape(3, 3)

    @attitude.setter
    def attitude(self, value: np.ndarray) -> None:
        self._y[6:15] = _as_array("attitude", value, (3, 3)).ravel()

    @property
    def body_rates(self) -> np.ndarray:
        return self._y[15:18]

    @body_rates.setter
    def body_rates(self, value: np.ndarray) -> None:
        self._y[15:18] = _as_array("body_rates", value, (3,))

    @property
    def link_directions(self) -> np.ndarray:
        n = self._links
        return self._y[18:18 + 3 * n].reshape(n, 3)

    @link_directions.setter
    def link_directions(self, value: np.ndarray) -> None:
        n = self._links
        self._y[18:18 + 3 * n] = _as_array("link_directions", value, (n, 3)).ravel()

    @property
    def link_rates(self) -> np.ndarray:
        n = self._links
        return self._y[18 + 3 * n:18 + 6 * n].reshape(n, 3)

    @link_rates.setter
    def link_rates(self, value: np.ndarray) -> None:
        n = self._links
        self._y[18 + 3 * n:18 + 6 * n] = _as_array("link_rates", value, (n, 3)).ravel()

    def with_tether(self, link_directions: np.ndarray, link_rates: np.ndarray) -> State:
        """The same vehicle state with another tether (a snag shortens it, a break removes it)."""
        return State(self.position, self.velocity, self.attitude, self.body_rates, link_directions,
                     link_rates, self.time)

    def copy(self) -> State:
        return State.from_flat(self._y.copy(), self._links, self.time)

    def __repr__(self) -> str:
        fields = ", ".join(f"{name}={getattr(self, name).tolist()!r}" for name in _FIELDS)
        reel = f", reel={(self.reel_length, self.reel_rate)!r}" if self.reeling else ""
        return f"State({fields}, time={self.time!r}{reel})"


def _as_array(name: str, value: object, shape: tuple[int, ...]) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"State.{name} must be numeric with shape {shape}: {exc}") from None
    if array.size == 0 and int(np.prod(shape)) == 0:
        return np.zeros(shape)
    if array.shape != shape:
        raise ValueError(f"State.{name} must have shape {shape}, got {array.shape}")
    return array

"""Prescribed motions of the base the tether is anchored to: fixed ground, a truck, a ship at sea.

Each motion is a pure function of time (like vehicle_model.wind): its parameters and seed fix it, it has
no hidden state, and position, velocity and acceleration are the analytic derivatives of one another.
The winch (the anchor) sits at a lever arm on the base, so it moves with the base's translation plus
its rotation times that arm. docs/physics.md, section 10, describes the motions, the sea spectrum, how
the anchor force couples them to the tether and the energy balance.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field

import numpy as np

GRAVITY = 9.80665  # m/s^2, standard gravity for the deep-water dispersion relation


def _finite(name: str, value: float, low: float | None = None, strict: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    if low is not None and (value <= low if strict else value < low):
        raise ValueError(f"{name} must be {'>' if strict else '>='} {low:g}, got {value!r}")
    return float(value)


def _vec3(name: str, value: object) -> np.ndarray:
    try:
        array = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a finite 3-vector, got {value!r}") from None
    if array.shape != (3,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be a finite 3-vector, got {value!r}")
    return array


@dataclass(frozen=True)
class BaseSample:
    """The anchor point and the base's attitude at one instant.

    position, velocity, acceleration: the anchor (winch) point in NED (m, m/s, m/s^2).
    attitude: roll, pitch, heading of the base (rad, Z-Y-X Euler angles, FRD body to NED).
    attitude_rate: their time derivatives (rad/s).
    """

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    attitude: np.ndarray
    attitude_rate: np.ndarray


# ------------------------------------------------------------------ rigid-body lever arm
def _cross(a: tuple, b: tuple) -> tuple:
    return (a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0])


def _turning_arm(euler: tuple, rate: tuple, offset: np.ndarray) -> tuple:
    """rho = R offset and the base's angular velocity omega in NED, with R = Rz(heading) Ry(pitch)
    Rx(roll) and omega = roll' e1'' + pitch' e2' + heading' e3 (e2' = Rz e2, e1'' = Rz Ry e1); also the
    two axes and the heading's cosine and sine, which the acceleration reuses."""
    roll, pitch, heading = float(euler[0]), float(euler[1]), float(euler[2])
    droll, dpitch, dheading = float(rate[0]), float(rate[1]), float(rate[2])
    cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch),
                              math.cos(heading), math.sin(heading))
    x, y, z = float(offset[0]), float(offset[1]), float(offset[2])
    rho = ((cp * cy) * x + (sr * sp * cy - cr * sy) * y + (cr * sp * cy + sr * sy) * z,
           (cp * sy) * x + (sr * sp * sy + cr * cy) * y + (cr * sp * sy - sr * cy) * z,
           -sp * x + sr * cp * y + cr * cp * z)
    roll_axis = (cp * cy, cp * sy, -sp)  # Rz Ry e1
    pitch_axis = (-sy, cy, 0.0)  # Rz e2
    omega = (droll * roll_axis[0] + dpitch * pitch_axis[0],
             droll * roll_axis[1] + dpitch * pitch_axis[1],
             droll * roll_axis[2] + dheading)
    return rho, omega, roll_axis, pitch_axis, cy, sy


def _at_lever_arm(position: tuple, velocity: tuple, acceleration: tuple, euler: tuple, rate: tuple,
                  accel: tuple, offset: np.ndarray) -> BaseSample:
    """The point at `offset` (body FRD, m) on a base whose reference point and attitude move as given:
    v = p-dot + omega x rho and a = p-ddot + alpha x rho + omega x (omega x rho), alpha = d omega/dt
    (rho, omega: `_turning_arm`). Scalar arithmetic: numpy's per-call cost exceeds these few products.
    """
    rho, omega, roll_axis, pitch_axis, cy, sy = _turning_arm(euler, rate, offset)
    droll, dpitch, dheading = float(rate[0]), float(rate[1]), float(rate[2])
    turn = (dpitch * pitch_axis[0], dpitch * pitch_axis[1], dheading)  # what turns the roll axis
    roll_axis_rate = _cross(turn, roll_axis)
    pitch_axis_rate = (-dheading * cy, -dheading * sy, 0.0)  # heading' e3 x Rz e2
    ddroll, ddpitch = float(accel[0]), float(accel[1])
    alpha = [ddroll * roll_axis[i] + droll * roll_axis_rate[i] + ddpitch * pitch_axis[i]
             + dpitch * pitch_axis_rate[i] for i in range(3)]
    alpha[2] += float(accel[2])
    spin = _cross(omega, rho)
    centripetal = _cross(omega, spin)
    swing = _cross(alpha, rho)
    turning = np.add(swing, centripetal)
    return BaseSample(np.add(position, rho), np.add(velocity, spin), np.add(acceleration, turning),
                      np.array(euler, dtype=float), np.array(rate, dtype=float))


def _anchor_row(position: tuple, velocity: tuple, euler: tuple, rate: tuple, offset: np.ndarray,
                row: np.ndarray) -> None:
    """`_at_lever_arm`'s position and velocity only, written into row (north, east, down, v_n, v_e, v_d):
    what an RK4 stage reads, three times per step, without the acceleration and the sample object."""
    rho, omega, _, _, _, _ = _turning_arm(euler, rate, offset)
    spin = _cross(omega, rho)
    row[0], row[1], row[2] = position[0] + rho[0], position[1] + rho[1], position[2] + rho[2]
    row[3], row[4], row[5] = velocity[0] + spin[0], velocity[1] + spin[1], velocity[2] + spin[2]


class _OnLeverArm(ABC):
    """A base whose anchor sits at `anchor_offset` from a reference point that moves and turns."""

    anchor_offset: np.ndarray

    @abstractmethod
    def _reference(self, t: float) -> tuple:
        """The reference point's position, velocity, acceleration (NED) and the base's Euler angles, their
        rates and accelerations at time t, as `_at_lever_arm` takes them."""

    def sample(self, t: float) -> BaseSample:
        return _at_lever_arm(*self._reference(t), self.anchor_offset)

    def anchor_row(self, t: float, row: np.ndarray) -> None:
        position, velocity, _, euler, rate, _ = self._reference(t)
        _anchor_row(position, velocity, euler, rate, self.anchor_offset, row)


# ------------------------------------------------------------------ fixed and uniform
@dataclass(frozen=True)
class FixedBase:
    """The anchor stays where TetherParams.anchor puts it: today's behaviour, exactly."""

    def sample(self, t: float) -> BaseSample:
        raise ValueError("FixedBase has no motion: the anchor is TetherParams.anchor")


@dataclass(frozen=True)
class UniformBase:
    """A base in uniform (or uniformly accelerated) translation: p0 + v t + a t^2 / 2, no rotation.

    The reference case of the Galilean and constant-acceleration checks.
    """

    start: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m, NED, the anchor at t = 0
    velocity: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s, NED, at t = 0
    acceleration: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m/s^2, NED

    def __post_init__(self) -> None:
        for name in ("start", "velocity", "acceleration"):
            object.__setattr__(self, name, _vec3(f"UniformBase.{name}", getattr(self, name)))

    def sample(self, t: float) -> BaseSample:
        return BaseSample(self.start + self.velocity * t + 0.5 * self.acceleration * t * t,
                          self.velocity + self.acceleration * t, self.acceleration.copy(),
                          np.zeros(3), np.zeros(3))


# ------------------------------------------------------------------ truck
def _speed_phases(speed: float, accel: float, jerk: float) -> list[tuple[float, float]]:
    """(duration s, jerk m/s^3) of the constant-jerk phases that take a truck from rest to `speed`
    within `accel` and `jerk` (jerk = inf: constant acceleration, steps in it allowed)."""
    if math.isinf(jerk):
        return [(speed / accel, math.inf)]
    if speed >= accel * accel / jerk:  # the acceleration reaches its limit and holds it
        rise = accel / jerk
        return [(rise, jerk), (speed / accel - rise, 0.0), (rise, -jerk)]
    rise = math.sqrt(speed / jerk)  # a triangle: the limit is not reached
    return [(rise, jerk), (rise, -jerk)]


@dataclass(frozen=True)
class Truck(_OnLeverArm):
    """A truck starting from rest and driving a straight road or a closed circuit at `speed`.

    Its speed follows a jerk-limited S-curve (constant jerk, then constant acceleration, then constant
    jerk down to cruise), within `max_acceleration` and `max_jerk` (inf: a constant-acceleration ramp).
    The winch sits at `anchor_offset` (body FRD: forward, right, down of the road point). Circuits:
    "circle" of `radius`, or "rectangle": straights of `length` and `width` joined by quarter circles of
    `radius` (the lateral acceleration steps at the corners: no transition curves). They turn right
    (clockwise seen from above) when `radius` > 0, left when < 0.
    """

    speed: float = 5.0  # m/s, cruise
    max_acceleration: float = 1.0  # m/s^2
    max_jerk: float = 1.0  # m/s^3; math.inf for a constant-acceleration start
    path: str = "line"  # "line", "circle" or "rectangle"
    heading: float = 0.0  # rad from north, at the start
    radius: float = 50.0  # m, circle, or the rectangle's corners; sign: turn direction
    length: float = 100.0  # m, the rectangle's first (and third) straight
    width: float = 40.0  # m, its second (and fourth)
    start: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m, NED, the road point at t = 0
    start_time: float = 0.0  # s, the truck sets off
    anchor_offset: np.ndarray = field(default_factory=lambda: np.array([-2.0, 0.0, -1.5]))  # m, FRD
    _phases: tuple = field(init=False, repr=False, compare=False)
    _road: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _finite("Truck.speed", self.speed, 0.0)
        _finite("Truck.max_acceleration", self.max_acceleration, 0.0, strict=True)
        if not (isinstance(self.max_jerk, (int, float)) and self.max_jerk > 0.0
                and not math.isnan(self.max_jerk)):
            raise ValueError(f"Truck.max_jerk must be > 0 (inf allowed), got {self.max_jerk!r}")
        if self.path not in ("line", "circle", "rectangle"):
            raise ValueError(f"Truck.path must be 'line', 'circle' or 'rectangle', got {self.path!r}")
        _finite("Truck.heading", self.heading)
        _finite("Truck.start_time", self.start_time)
        if self.path != "line" and (_finite("Truck.radius", self.radius) == 0.0):
            raise ValueError(f"Truck.radius must be non-zero on a {self.path}")
        if self.path == "rectangle":
            _finite("Truck.length", self.length, 0.0)
            _finite("Truck.width", self.width, 0.0)
        object.__setattr__(self, "start", _vec3("Truck.start", self.start))
        object.__setattr__(self, "anchor_offset", _vec3("Truck.anchor_offset", self.anchor_offset))
        table, s, v, a = [], 0.0, 0.0, 0.0
        for duration, jerk in _speed_phases(self.speed, self.max_acceleration, float(self.max_jerk)):
            ramp = math.isinf(jerk)
            table.append((duration, s, v, self.max_acceleration if ramp else a, 0.0 if ramp else jerk))
            a0 = self.max_acceleration if ramp else a
            j = 0.0 if ramp else jerk
            s += v * duration + a0 * duration**2 / 2.0 + j * duration**3 / 6.0
            v += a0 * duration + j * duration**2 / 2.0
            a = 0.0 if ramp else a0 + j * duration
        object.__setattr__(self, "_phases", (tuple(table), s, v))
        object.__setattr__(self, "_road", self._segments())

    def _segments(self) -> tuple:
        """The road as (length m, curvature 1/m) pieces, each with its start (north, east) and heading,
        and the lap length (inf for a line)."""
        if self.path == "line":
            pieces = [(math.inf, 0.0)]
        elif self.path == "circle":
            pieces = [(2.0 * math.pi * abs(self.radius), 1.0 / self.radius)]
        else:
            corner = (0.5 * math.pi * abs(self.radius), 1.0 / self.radius)
            pieces = [(self.length, 0.0), corner, (self.width, 0.0), corner] * 2
        table, north, east, psi = [], float(self.start[0]), float(self.start[1]), float(self.heading)
        for length, kappa in pieces:
            table.append((length, kappa, north, east, psi))
            if math.isfinite(length):
                north, east, psi = self._along(length, kappa, north, east, psi)[:3]
        return tuple(table), sum(length for length, _ in pieces)

    @staticmethod
    def _along(sigma: float, kappa: float, north: float, east: float, psi: float) -> tuple:
        """Position and heading sigma metres into a piece of curvature kappa."""
        if kappa == 0.0:
            return north + sigma * math.cos(psi), east + sigma * math.sin(psi), psi
        end = psi + kappa * sigma
        return (north + (math.sin(end) - math.sin(psi)) / kappa,
                east - (math.cos(end) - math.cos(psi)) / kappa, end)

    def distance(self, t: float) -> tuple[float, float, float]:
        """Distance along the path (m), speed (m/s) and tangential acceleration (m/s^2) at time t."""
        tau = t - self.start_time
        if tau <= 0.0:
            return 0.0, 0.0, 0.0
        table, s_end, v_end = self._phases
        for duration, s, v, a, j in table:
            if tau < duration:
                return (s + v * tau + a * tau**2 / 2.0 + j * tau**3 / 6.0, v + a * tau + j * tau**2 / 2.0,
                        a + j * tau)
            tau -= duration
        return s_end + v_end * tau, v_end, 0.0

    def _reference(self, t: float) -> tuple:
        """The road point's position, velocity, acceleration (NED) and the truck's Euler angles, their
        rates and accelerations, at time t."""
        s, v, a = self.distance(t)
        pieces, lap = self._road
        laps, sigma = divmod(s, lap) if math.isfinite(lap) else (0.0, s)
        index = 0
        while index < len(pieces) - 1 and sigma >= pieces[index][0]:
            sigma -= pieces[index][0]
            index += 1
        length, kappa, north, east, psi = pieces[index]
        north, east, psi = self._along(min(sigma, length), kappa, north, east, psi)
        psi += laps * math.copysign(2.0 * math.pi, self.radius) if self.path != "line" else 0.0
        c, n = math.cos(psi), math.sin(psi)
        turn = v * v * kappa  # centripetal, along the normal (-sin psi, cos psi)
        return ((north, east, float(self.start[2])), (v * c, v * n, 0.0),
                (a * c - turn * n, a * n + turn * c, 0.0), (0.0, 0.0, psi), (0.0, 0.0, v * kappa),
                (0.0, 0.0, a * kappa))


# ------------------------------------------------------------------ sea state and ship
def jonswap(omega: np.ndarray, significant_height: float, peak_period: float, gamma: float = 1.0
            ) -> np.ndarray:
    """Wave elevation spectrum S(omega) (m^2 s/rad), one-sided, DNV-RP-C205 (2010) sections 3.5.5.1-3.5.5.2.

    Pierson-Moskowitz by Hs and Tp: S_PM = 5/16 Hs^2 wp^4 w^-5 exp(-5/4 (w/wp)^-4), wp = 2 pi / Tp;
    JONSWAP: A_gamma S_PM gamma^exp(-0.5 ((w - wp)/(sigma wp))^2), A_gamma = 1 - 0.287 ln(gamma),
    sigma = 0.07 below the peak, 0.09 above. gamma = 1 is Pierson-Moskowitz; the spectrum's variance
    is Hs^2 / 16 (exactly for gamma = 1, to about 1 % for 1 <= gamma <= 7 through A_gamma).
    """
    w = np.asarray(omega, dtype=float)
    wp = 2.0 * math.pi / peak_period
    with np.errstate(divide="ignore", over="ignore", invalid="ignore"):
        pm = np.where(w > 0.0, 5.0 / 16.0 * significant_height**2 * wp**4 * w**-5.0
                      * np.exp(-1.25 * (w / wp) ** -4.0), 0.0)
    if gamma == 1.0:
        return pm
    sigma = np.where(w <= wp, 0.07, 0.09)
    peak = gamma ** np.exp(-0.5 * ((w - wp) / (sigma * wp)) ** 2)
    return (1.0 - 0.287 * math.log(gamma)) * pm * peak


@dataclass(frozen=True)
class SeaState:
    """A long-crested irregular sea: JONSWAP spectrum by significant wave height and peak period.

    Realised as `components` sinusoids, one per equal-width frequency bin between 0.5 and 4 times the
    peak frequency, at a frequency drawn inside its bin and a random phase (both from `seed`), with
    amplitude sqrt(2 S(w) dw). Waves travel toward `direction` (rad from north).
    """

    significant_height: float = 2.0  # m, Hs
    peak_period: float = 8.0  # s, Tp
    gamma: float = 1.0  # JONSWAP peak enhancement; 1 = Pierson-Moskowitz, 3.3 = North Sea mean
    direction: float = 0.0  # rad from north, where the waves go
    seed: int = 0
    components: int = 64
    _table: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _finite("SeaState.significant_height", self.significant_height, 0.0)
        _finite("SeaState.peak_period", self.peak_period, 0.0, strict=True)
        _finite("SeaState.gamma", self.gamma, 1.0)
        _finite("SeaState.direction", self.direction)
        if isinstance(self.components, bool) or not isinstance(self.components, int) or self.components < 1:
            raise ValueError(f"SeaState.components must be an integer >= 1, got {self.components!r}")
        rng = np.random.default_rng(self.seed)
        wp = 2.0 * math.pi / self.peak_period
        edges = np.linspace(0.5 * wp, 4.0 * wp, self.components + 1)
        width = np.diff(edges)
        omega = edges[:-1] + width * rng.uniform(0.0, 1.0, self.components)
        spectrum = jonswap(omega, self.significant_height, self.peak_period, self.gamma)
        amplitude = np.sqrt(2.0 * spectrum * width)
        phase = rng.uniform(0.0, 2.0 * math.pi, self.components)
        object.__setattr__(self, "_table", (omega, amplitude, phase))

    @property
    def frequencies(self) -> np.ndarray:
        """rad/s of the components."""
        return self._table[0].copy()

    @property
    def amplitudes(self) -> np.ndarray:
        """m of the components."""
        return self._table[1].copy()

    def elevation(self, t: float | np.ndarray, north: float = 0.0, east: float = 0.0) -> np.ndarray:
        """Surface elevation (m, up) at a fixed point: sum a_k cos(k x - w t + phase), deep water."""
        omega, amplitude, phase = self._table
        k = omega**2 / GRAVITY
        along = north * math.cos(self.direction) + east * math.sin(self.direction)
        t = np.asarray(t, dtype=float)
        return np.cos(np.multiply.outer(t, -omega) + k * along + phase) @ amplitude


SEA_STATE_4 = SeaState(significant_height=2.0, peak_period=8.8, gamma=1.0, direction=math.radians(210.0))
"""WMO sea state 4 (moderate, Hs 1.25-2.5 m) near its upper end: Hs = 2 m, Pierson-Moskowitz with
Tp = 8.8 s = 6.2 sqrt(Hs), a fully developed sea (DNV-RP-C205's rule for the peak enhancement gives
gamma = 1, Pierson-Moskowitz, for Tp / sqrt(Hs) >= 5), the waves going to 210 deg (coming from 030 deg:
30 deg off the bow of a ship heading north)."""


def _hull_mean(u: np.ndarray) -> np.ndarray:
    """Mean of cos(k x + phase)'s amplitude over a hull of length L: sin(u)/u with u = k L / 2."""
    return np.sinc(u / math.pi)


def _hull_slope(u: np.ndarray) -> np.ndarray:
    """Least-squares slope over the hull of a wave of unit slope amplitude: 3 (sin u - u cos u) / u^3."""
    small = np.abs(u) < 1e-3
    safe = np.where(small, 1.0, u)
    return np.where(small, 1.0 - u * u / 10.0, 3.0 * (np.sin(safe) - safe * np.cos(safe)) / safe**3)


@dataclass(frozen=True)
class Ship(_OnLeverArm):
    """A ship steaming at `speed` on `heading` through `sea`, heaving, pitching, rolling and surging.

    The response amplitude operators are quasi-static and geometric: the hull follows the sea surface
    averaged over its length and beam (heave: the mean elevation; pitch and roll: the least-squares
    slope; surge: the mean horizontal orbital displacement), at the encounter frequency. No added mass,
    radiation damping or roll resonance: exact for waves much longer than the ship, too large near a
    real hull's resonance and too small for the roll of a lightly damped one (docs/physics.md, 10.3).
    """

    sea: SeaState = field(default_factory=lambda: SEA_STATE_4)
    length: float = 40.0  # m, waterline length
    beam: float = 8.0  # m
    speed: float = 0.0  # m/s, forward, constant
    heading: float = 0.0  # rad from north
    start: np.ndarray = field(default_factory=lambda: np.zeros(3))  # m, NED, the ship's reference at t = 0
    anchor_offset: np.ndarray = field(default_factory=lambda: np.array([-10.0, 0.0, -3.0]))  # m, FRD, deck
    _table: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.sea, SeaState):
            raise ValueError(f"Ship.sea must be a SeaState, got {self.sea!r}")
        _finite("Ship.length", self.length, 0.0, strict=True)
        _finite("Ship.beam", self.beam, 0.0, strict=True)
        _finite("Ship.speed", self.speed)
        _finite("Ship.heading", self.heading)
        object.__setattr__(self, "start", _vec3("Ship.start", self.start))
        object.__setattr__(self, "anchor_offset", _vec3("Ship.anchor_offset", self.anchor_offset))
        omega, amplitude, phase = self.sea._table
        k = omega**2 / GRAVITY
        relative = self.sea.direction - self.heading  # wave direction in the ship's frame
        kx, ky = k * math.cos(relative), k * math.sin(relative)
        encounter = omega - kx * self.speed
        along = _hull_mean(kx * self.length / 2.0)
        across = _hull_mean(ky * self.beam / 2.0)
        heave = amplitude * along * across  # m, elevation up
        pitch = amplitude * kx * _hull_slope(kx * self.length / 2.0) * across  # rad, nose up
        roll = -amplitude * ky * _hull_slope(ky * self.beam / 2.0) * along  # rad, starboard down
        surge = amplitude * math.cos(relative) * along * across  # m, forward
        # One matrix maps (cos(arg), sin(arg)) to every motion's value, rate and acceleration: rows
        # (heave, pitch, roll, surge) x (value, rate, acceleration). Heave is a cosine of arg; pitch and
        # roll follow the slope, d/dx cos(k x + phase) = -k sin(...), and surge the orbital displacement
        # -a sin(...): sines.
        w, w2, zero = encounter, encounter**2, np.zeros_like(encounter)
        rows = [np.concatenate([heave, zero]), np.concatenate([zero, heave * w]),
                np.concatenate([-heave * w2, zero])]
        for amp in (pitch, roll, surge):
            rows += [np.concatenate([zero, -amp]), np.concatenate([amp * w, zero]),
                     np.concatenate([zero, amp * w2])]
        object.__setattr__(self, "_table", (encounter, phase, np.array(rows)))

    def motions(self, t: float) -> dict[str, np.ndarray]:
        """Heave (m, up), pitch, roll (rad) and surge (m), each as (value, rate, acceleration): the wave at
        the moving ship's centre is cos(phase - w_e t), w_e the encounter frequency."""
        encounter, phase, matrix = self._table
        arg = phase - encounter * t
        values = matrix @ np.concatenate([np.cos(arg), np.sin(arg)])
        return {"heave": values[0:3], "pitch": values[3:6], "roll": values[6:9], "surge": values[9:12]}

    def _reference(self, t: float) -> tuple:
        """The ship's reference point (position, velocity, acceleration, NED) and its Euler angles, their
        rates and accelerations, at time t."""
        encounter, phase, matrix = self._table
        arg = phase - encounter * t
        heave, heave_rate, heave_accel, pitch, pitch_rate, pitch_accel, roll, roll_rate, roll_accel, \
            surge, surge_rate, surge_accel = (matrix @ np.concatenate([np.cos(arg), np.sin(arg)])).tolist()
        cy, sy = math.cos(self.heading), math.sin(self.heading)
        along, speed = self.speed * t + surge, self.speed + surge_rate
        start = self.start
        position = (float(start[0]) + cy * along, float(start[1]) + sy * along, float(start[2]) - heave)
        velocity = (cy * speed, sy * speed, -heave_rate)
        acceleration = (cy * surge_accel, sy * surge_accel, -heave_accel)
        return (position, velocity, acceleration, (roll, pitch, self.heading), (roll_rate, pitch_rate, 0.0),
                (roll_accel, pitch_accel, 0.0))


BaseMotion = FixedBase | UniformBase | Truck | Ship


def anchor_track(base: BaseMotion, t: float, dt: float) -> np.ndarray:
    """The anchor's position and velocity at the RK4 stage times t, t + dt/2, t + dt: a (3, 6) array
    of rows (north, east, down, v_north, v_east, v_down), what the compiled step reads at each stage."""
    track = np.empty((3, 6))
    for row, tau in enumerate((t, t + 0.5 * dt, t + dt)):
        anchor_point(base, tau, track[row])
    return track


def anchor_point(base: BaseMotion, t: float, row: np.ndarray | None = None) -> np.ndarray:
    """The anchor's (north, east, down, v_north, v_east, v_down) at time t, written into `row` (or a new
    array): sample's position and velocity, bit for bit, without the acceleration it also works out."""
    row = np.empty(6) if row is None else row
    if isinstance(base, _OnLeverArm):
        base.anchor_row(t, row)
    else:
        sample = base.sample(t)
        row[:3] = sample.position
        row[3:] = sample.velocity
    return row

"""Wind: a constant vector, an optional gust and optional turbulence, pure functions of time and place.

Turbulence is a sum of sinusoids whose amplitudes follow the Dryden longitudinal spectrum and whose
phases come from a seed. That keeps the wind a pure function of (parameters, t, position):
reproducible, cheap, and free of hidden state, so two runs with the same seed see the same air.
In space the turbulence is frozen and advected by the mean wind (Taylor's hypothesis): the air at
position p and time t is the air that was at the field's origin at t - (d . p) / V, with d the mean
wind's direction (north in calm air) and V the reference speed that already maps the spatial
spectrum to frequency. Several vehicles sharing one field therefore feel the same gusts, later
downwind; at the origin the field is exactly the time series of one vehicle.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np


def _vec3(name: str, value: object) -> np.ndarray:
    array = np.array(value, dtype=float)
    if array.shape != (3,) or not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be a finite 3-vector (m/s, NED), got {value!r}")
    return array


@dataclass(frozen=True)
class Gust:
    """A 1-cosine discrete gust: rises from 0 to `amplitude` and back over `duration` from `start`."""

    start: float = 0.0  # s
    duration: float = 2.0  # s
    amplitude: np.ndarray = field(default_factory=lambda: np.array([3.0, 0.0, 0.0]))  # m/s, NED

    def __post_init__(self) -> None:
        if not math.isfinite(self.start):
            raise ValueError(f"Gust.start must be finite, got {self.start!r}")
        if not (math.isfinite(self.duration) and self.duration > 0.0):
            raise ValueError(f"Gust.duration must be > 0, got {self.duration!r}")
        object.__setattr__(self, "amplitude", _vec3("Gust.amplitude", self.amplitude))

    def velocity(self, t: float) -> np.ndarray:
        phase = (t - self.start) / self.duration
        if phase <= 0.0 or phase >= 1.0:
            return np.zeros(3)
        return self.amplitude * 0.5 * (1.0 - math.cos(2.0 * math.pi * phase))


@dataclass(frozen=True)
class Turbulence:
    """Dryden-like turbulence, the same in the three axes, approximated by `components` sinusoids."""

    intensity: float = 1.0  # m/s, RMS per axis
    length_scale: float = 50.0  # m, Dryden low-altitude scale
    reference_speed: float = 5.0  # m/s, the speed that converts the spatial spectrum to frequency
    seed: int = 0
    components: int = 24
    _table: tuple = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        for name in ("intensity", "length_scale", "reference_speed"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ValueError(f"Turbulence.{name} must be >= 0, got {value!r}")
        if self.components < 1:
            raise ValueError(f"Turbulence.components must be >= 1, got {self.components!r}")
        rng = np.random.default_rng(self.seed)
        # Frequencies spread logarithmically over the band that carries the Dryden energy.
        corner = max(self.reference_speed, 1e-3) / max(self.length_scale, 1e-3)  # rad/s
        omega = corner * np.logspace(-1.5, 1.5, self.components)
        d_omega = np.gradient(omega)
        # Dryden longitudinal PSD: Phi(w) = sigma^2 (2L/(pi V)) / (1 + (L w / V)^2).
        tau = self.length_scale / max(self.reference_speed, 1e-3)
        psd = self.intensity**2 * (2.0 * tau / math.pi) / (1.0 + (tau * omega) ** 2)
        amplitude = np.sqrt(2.0 * psd * d_omega)
        # Rescale so the sum of the discrete components has exactly the requested RMS.
        rms = math.sqrt(0.5 * float(np.sum(amplitude**2)))
        if rms > 0.0:
            amplitude *= self.intensity / rms
        phases = rng.uniform(0.0, 2.0 * math.pi, size=(3, self.components))
        object.__setattr__(self, "_table", (omega, amplitude, phases))

    def velocity(self, t: float, delay: float = 0.0) -> np.ndarray:
        """The turbulence at time t of a point the frozen pattern reaches `delay` s after the origin."""
        omega, amplitude, phases = self._table
        return np.sin(omega[None, :] * (t - delay) + phases) @ amplitude


@dataclass(frozen=True)
class Wind:
    """The air's velocity in NED (m/s): where it blows *to*.

    The mean and the gust are uniform in space; the turbulence is a frozen field advected by the mean
    wind. `origin` is where this vehicle's NED origin (its home) lies in that shared field (m, NED):
    vehicles of one fleet share every other parameter and differ only in it. The model samples the
    field at its own origin (`velocity(t)`), so a vehicle sees the gusts of its home.
    """

    mean: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gust: Gust | None = None
    turbulence: Turbulence | None = None
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))

    def __post_init__(self) -> None:
        object.__setattr__(self, "mean", _vec3("Wind.mean", self.mean))
        object.__setattr__(self, "origin", _vec3("Wind.origin", self.origin))

    @property
    def is_steady(self) -> bool:
        return self.gust is None and self.turbulence is None

    def advection_delay(self, point: np.ndarray) -> float:
        """Seconds the frozen turbulence takes from the field's origin to `point` (field frame, m)."""
        if self.turbulence is None:
            return 0.0
        speed = max(self.turbulence.reference_speed, 1e-3)
        horizontal = self.mean[:2]
        norm = math.hypot(horizontal[0], horizontal[1])
        direction = horizontal / norm if norm > 0.0 else np.array([1.0, 0.0])
        return float(direction @ np.asarray(point, dtype=float)[:2]) / speed

    def velocity(self, t: float, position: np.ndarray | None = None) -> np.ndarray:
        """Wind velocity (NED, m/s) at time t (s) and `position` (NED m from home; default home)."""
        v = self.mean.copy()
        if self.gust is not None:
            v += self.gust.velocity(t)
        if self.turbulence is not None:
            point = self.origin if position is None else self.origin + np.asarray(position, dtype=float)
            delay = self.advection_delay(point) if np.any(point) else 0.0
            v += self.turbulence.velocity(t, delay)
        return v

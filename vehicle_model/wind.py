"""Wind: a constant vector, an optional discrete gust and optional turbulence, all pure functions of time.

Turbulence is a sum of sinusoids whose amplitudes follow the Dryden longitudinal spectrum and whose
phases come from a seed. That keeps the wind a pure function of (parameters, t): reproducible,
cheap, and free of hidden state, so two runs with the same seed see the same air.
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

    def velocity(self, t: float) -> np.ndarray:
        omega, amplitude, phases = self._table
        return np.sin(omega[None, :] * t + phases) @ amplitude


@dataclass(frozen=True)
class Wind:
    """The air's velocity in NED (m/s): where it blows *to*, uniform in space."""

    mean: np.ndarray = field(default_factory=lambda: np.zeros(3))
    gust: Gust | None = None
    turbulence: Turbulence | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "mean", _vec3("Wind.mean", self.mean))

    @property
    def is_steady(self) -> bool:
        return self.gust is None and self.turbulence is None

    def velocity(self, t: float) -> np.ndarray:
        """Wind velocity at time t (s), NED, m/s."""
        v = self.mean.copy()
        if self.gust is not None:
            v += self.gust.velocity(t)
        if self.turbulence is not None:
            v += self.turbulence.velocity(t)
        return v

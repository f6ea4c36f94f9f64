"""The Earth's magnetic field at home, from the World Magnetic Model (WMM2025).

Computed once at start-up from `[home]` and the run's UTC date (`sensors.gps.utc_start`, default
today), so moving home moves the field as it moves on Earth: declination, inclination and
intensity as a magnetometer there would see them. The model is the `pygeomag` package with NOAA's
WMM2025 coefficients (docs/sitl.md says why it and not another); the autopilot derives its
declination from the same package at its GPS origin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

NANOTESLA_PER_GAUSS = 1e5
COEFFICIENTS = "wmm/WMM_2025.COF"  # inside pygeomag: NOAA's WMM2025, valid 2025.0 to 2030.0


@dataclass(frozen=True)
class EarthField:
    """The geomagnetic field at one place and date (declination east positive, inclination down)."""

    declination_deg: float
    inclination_deg: float
    intensity_gauss: float
    decimal_year: float


def world_magnetic_model(
    latitude_deg: float, longitude_deg: float, altitude_m: float, decimal_year: float
) -> EarthField:
    """WMM2025 at a WGS84 point (altitude above the ellipsoid) and a date; ValueError outside the
    model's five-year life (2025.0 to 2030.0)."""
    from pygeomag import GeoMag  # imported here: only a run that asks for the model loads it

    result = GeoMag(coefficients_file=COEFFICIENTS).calculate(
        glat=latitude_deg, glon=longitude_deg, alt=altitude_m / 1000.0, time=decimal_year
    )
    declination, inclination = float(result.d), float(result.i)
    intensity = float(result.f) / NANOTESLA_PER_GAUSS
    if not all(math.isfinite(v) for v in (declination, inclination, intensity)):
        raise ValueError(f"the World Magnetic Model has no field at {latitude_deg}, {longitude_deg}")
    return EarthField(declination, inclination, intensity, decimal_year)

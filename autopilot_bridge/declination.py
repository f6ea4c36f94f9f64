"""Magnetic declination at the GPS origin from the World Magnetic Model, as PX4's EKF2 takes it from
its own table (`geo_lookup` in `src/lib/world_magnetic_model`, used when EKF2_DECL_TYPE says so).

The date is the GPS receiver's UTC when it has a plausible one (HIL_GPS.time_usec), else today.
The model is the `pygeomag` package (WMM2025), the one the physics server uses for its field.
"""

from __future__ import annotations

import datetime as dt
import logging
import math

log = logging.getLogger("autopilot.declination")

_EPOCH = dt.datetime(1970, 1, 1, tzinfo=dt.timezone.utc)

try:
    from pygeomag import GeoMag
except ImportError:  # pragma: no cover - a dependency of the project; EKF2_MAG_DECL is the fallback
    GeoMag = None

COEFFICIENTS = "wmm/WMM_2025.COF"


def _decimal_year(when: dt.datetime) -> float:
    start = dt.datetime(when.year, 1, 1, tzinfo=dt.timezone.utc)
    end = dt.datetime(when.year + 1, 1, 1, tzinfo=dt.timezone.utc)
    return when.year + (when - start) / (end - start)


def declination_deg(
    latitude_deg: float, longitude_deg: float, altitude_m: float, time_utc_usec: int = 0
) -> float | None:
    """East-positive declination (deg) from WMM2025 at a point; None when the model cannot give it
    (a date outside its validity, no package): the caller keeps its parameter then."""
    when = _EPOCH + dt.timedelta(microseconds=time_utc_usec) if time_utc_usec > 0 else None
    if when is None or when.year < 2020:  # no UTC from the receiver (or a simulator's 1970)
        when = dt.datetime.now(dt.timezone.utc)
    if GeoMag is None:
        log.warning("the World Magnetic Model package (pygeomag) is missing: using EKF2_MAG_DECL")
        return None
    try:
        result = GeoMag(coefficients_file=COEFFICIENTS).calculate(
            glat=latitude_deg, glon=longitude_deg, alt=altitude_m / 1000.0, time=_decimal_year(when)
        )
        value = float(result.d)
    except ValueError as exc:
        log.warning("no declination from the World Magnetic Model (%s): using EKF2_MAG_DECL", exc)
        return None
    return value if math.isfinite(value) else None

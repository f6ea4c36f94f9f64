"""Geodesy for a small flying area: geodetic <-> local NED about a reference point, and baro altitude.

A local tangent-plane approximation on the WGS84 ellipsoid: north and east scale by the meridian
and prime-vertical radii of curvature at the reference latitude. Over a tether's reach (tens of
metres) it agrees with an exact ECEF conversion to well under a millimetre.
"""

from __future__ import annotations

import math

WGS84_A = 6378137.0  # m, semi-major axis
WGS84_E2 = 6.69437999014e-3  # first eccentricity squared


def _radii(lat_deg: float, alt_m: float) -> tuple[float, float]:
    """Metres per radian of latitude and of longitude at a reference point."""
    lat = math.radians(lat_deg)
    w = 1.0 - WGS84_E2 * math.sin(lat) ** 2
    meridian = WGS84_A * (1.0 - WGS84_E2) / w**1.5
    prime_vertical = WGS84_A / math.sqrt(w)
    return meridian + alt_m, (prime_vertical + alt_m) * math.cos(lat)


def to_local(
    lat_deg: float, lon_deg: float, alt_m: float, ref_lat_deg: float, ref_lon_deg: float, ref_alt_m: float
) -> tuple[float, float, float]:
    """(north, east, down) in metres of a geodetic point relative to the reference."""
    per_lat, per_lon = _radii(ref_lat_deg, ref_alt_m)
    dlon = (lon_deg - ref_lon_deg + 180.0) % 360.0 - 180.0
    return math.radians(lat_deg - ref_lat_deg) * per_lat, math.radians(dlon) * per_lon, ref_alt_m - alt_m


def to_geodetic(
    north: float, east: float, down: float, ref_lat_deg: float, ref_lon_deg: float, ref_alt_m: float
) -> tuple[float, float, float]:
    """(lat deg, lon deg, alt m) of a local NED point; the inverse of `to_local`."""
    per_lat, per_lon = _radii(ref_lat_deg, ref_alt_m)
    return (
        ref_lat_deg + math.degrees(north / per_lat),
        ref_lon_deg + math.degrees(east / per_lon),
        ref_alt_m - down,
    )


def pressure_altitude(pressure_hpa: float) -> float:
    """Altitude (m) of a static pressure in the ICAO standard atmosphere (troposphere)."""
    return 44330.77 * (1.0 - (pressure_hpa / 1013.25) ** 0.190263)


def valid_coordinates(lat_deg: float, lon_deg: float) -> bool:
    return (
        math.isfinite(lat_deg)
        and math.isfinite(lon_deg)
        and -90.0 <= lat_deg <= 90.0
        and -180.0 <= lon_deg <= 180.0
    )

"""WGS84 geodetic coordinates and the local NED tangent plane at home, by exact ellipsoid math.

NED offsets go to geodetic coordinates through Earth-centred Earth-fixed (ECEF) coordinates, not a
flat-Earth approximation, so a GPS fix 1 km away is as right as one at home. Pure functions on floats:
they run at the GPS and ground-truth rates, where plain `math` beats numpy on scalars.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

WGS84_A = 6378137.0  # m, semi-major axis
WGS84_F = 1.0 / 298.257223563  # flattening
WGS84_B = WGS84_A * (1.0 - WGS84_F)  # m, semi-minor axis
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)  # first eccentricity squared
WGS84_EP2 = WGS84_E2 / (1.0 - WGS84_E2)  # second eccentricity squared


@dataclass(frozen=True)
class Geodetic:
    """A point on or above the WGS84 ellipsoid: degrees and metres of ellipsoidal height."""

    latitude_deg: float
    longitude_deg: float
    altitude_m: float


def geodetic_to_ecef(
    latitude_deg: float, longitude_deg: float, altitude_m: float
) -> tuple[float, float, float]:
    """ECEF coordinates (m) of a geodetic point."""
    lat = math.radians(latitude_deg)
    lon = math.radians(longitude_deg)
    sin_lat, cos_lat = math.sin(lat), math.cos(lat)
    n = WGS84_A / math.sqrt(1.0 - WGS84_E2 * sin_lat * sin_lat)  # prime vertical radius of curvature
    x = (n + altitude_m) * cos_lat * math.cos(lon)
    y = (n + altitude_m) * cos_lat * math.sin(lon)
    z = (n * (1.0 - WGS84_E2) + altitude_m) * sin_lat
    return x, y, z


def ecef_to_geodetic(x: float, y: float, z: float) -> Geodetic:
    """Geodetic point of ECEF coordinates: Bowring's closed form, refined by fixed-point iteration.

    The height uses h = p cos(lat) + z sin(lat) - a sqrt(1 - e^2 sin^2(lat)), which stays well
    conditioned at the poles; three refinements take the error below a micrometre anywhere near Earth.
    """
    p = math.hypot(x, y)
    lon = math.atan2(y, x)
    theta = math.atan2(z * WGS84_A, p * WGS84_B)
    lat = math.atan2(
        z + WGS84_EP2 * WGS84_B * math.sin(theta) ** 3, p - WGS84_E2 * WGS84_A * math.cos(theta) ** 3
    )
    for _ in range(3):
        sin_lat, cos_lat = math.sin(lat), math.cos(lat)
        root = math.sqrt(1.0 - WGS84_E2 * sin_lat * sin_lat)
        alt = p * cos_lat + z * sin_lat - WGS84_A * root
        n = WGS84_A / root
        lat = math.atan2(z, p * (1.0 - WGS84_E2 * n / (n + alt)))
    sin_lat, cos_lat = math.sin(lat), math.cos(lat)
    alt = p * cos_lat + z * sin_lat - WGS84_A * math.sqrt(1.0 - WGS84_E2 * sin_lat * sin_lat)
    return Geodetic(math.degrees(lat), math.degrees(lon), alt)


class LocalFrame:
    """The NED tangent plane whose origin is `home`: converts offsets both ways through ECEF."""

    def __init__(self, home: Geodetic) -> None:
        self.home = home
        self._origin = geodetic_to_ecef(home.latitude_deg, home.longitude_deg, home.altitude_m)
        lat = math.radians(home.latitude_deg)
        lon = math.radians(home.longitude_deg)
        sl, cl, so, co = math.sin(lat), math.cos(lat), math.sin(lon), math.cos(lon)
        # Rows: north, east, down unit vectors in ECEF.
        self._north = (-sl * co, -sl * so, cl)
        self._east = (-so, co, 0.0)
        self._down = (-cl * co, -cl * so, -sl)

    def to_geodetic(self, north: float, east: float, down: float) -> Geodetic:
        """Geodetic point of a NED offset (m) from home."""
        ox, oy, oz = self._origin
        nx, ny, nz = self._north
        ex, ey, _ = self._east
        dx, dy, dz = self._down
        x = ox + nx * north + ex * east + dx * down
        y = oy + ny * north + ey * east + dy * down
        z = oz + nz * north + dz * down
        return ecef_to_geodetic(x, y, z)

    def to_ned(
        self, latitude_deg: float, longitude_deg: float, altitude_m: float
    ) -> tuple[float, float, float]:
        """NED offset (m) from home of a geodetic point."""
        x, y, z = geodetic_to_ecef(latitude_deg, longitude_deg, altitude_m)
        ox, oy, oz = self._origin
        rx, ry, rz = x - ox, y - oy, z - oz
        n = self._north[0] * rx + self._north[1] * ry + self._north[2] * rz
        e = self._east[0] * rx + self._east[1] * ry
        d = self._down[0] * rx + self._down[1] * ry + self._down[2] * rz
        return n, e, d


def meridian_radius(latitude_deg: float) -> float:
    """Radius of curvature of the meridian (m): metres per radian of latitude."""
    s = math.sin(math.radians(latitude_deg))
    return WGS84_A * (1.0 - WGS84_E2) / (1.0 - WGS84_E2 * s * s) ** 1.5


def prime_vertical_radius(latitude_deg: float) -> float:
    """Radius of curvature in the prime vertical (m): times cos(latitude), metres per radian of longitude."""
    s = math.sin(math.radians(latitude_deg))
    return WGS84_A / math.sqrt(1.0 - WGS84_E2 * s * s)

"""WGS84 <-> ECEF <-> local NED: round trips, the ellipsoid's known radii and lengths of a degree."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sitl.geodesy import (
    WGS84_A,
    WGS84_B,
    Geodetic,
    LocalFrame,
    ecef_to_geodetic,
    geodetic_to_ecef,
    meridian_radius,
)


def test_ecef_of_reference_points():
    assert geodetic_to_ecef(0.0, 0.0, 0.0) == pytest.approx((WGS84_A, 0.0, 0.0), abs=1e-6)
    assert geodetic_to_ecef(0.0, 90.0, 0.0) == pytest.approx((0.0, WGS84_A, 0.0), abs=1e-6)
    assert geodetic_to_ecef(90.0, 0.0, 100.0) == pytest.approx((0.0, 0.0, WGS84_B + 100.0), abs=1e-6)
    # The semi-minor axis follows from a and 1/f = 298.257223563.
    assert WGS84_B == pytest.approx(6356752.314245, abs=1e-5)


def test_geodetic_round_trip_everywhere():
    rng = np.random.default_rng(3)
    for lat, lon, alt in zip(
        rng.uniform(-90, 90, 2000), rng.uniform(-180, 180, 2000), rng.uniform(-500, 20000, 2000), strict=True
    ):
        g = ecef_to_geodetic(*geodetic_to_ecef(lat, lon, alt))
        # Compare positions in metres, which is what matters (longitude is meaningless at the poles).
        back = geodetic_to_ecef(g.latitude_deg, g.longitude_deg, g.altitude_m)
        assert np.linalg.norm(np.subtract(back, geodetic_to_ecef(lat, lon, alt))) < 1e-6
        assert g.altitude_m == pytest.approx(alt, abs=1e-6)


@pytest.mark.parametrize(
    "home", [Geodetic(47.397742, 8.545594, 488.0), Geodetic(-33.9, 151.2, 10.0), Geodetic(78.2, 15.6, 0.0)]
)
def test_local_frame_round_trip(home):
    frame = LocalFrame(home)
    rng = np.random.default_rng(4)
    for ned in rng.uniform(-10000, 10000, size=(200, 3)):
        g = frame.to_geodetic(*ned)
        assert frame.to_ned(g.latitude_deg, g.longitude_deg, g.altitude_m) == pytest.approx(
            tuple(ned), abs=1e-6
        )


def test_up_is_altitude_and_home_is_home():
    frame = LocalFrame(Geodetic(47.397742, 8.545594, 488.0))
    g = frame.to_geodetic(0.0, 0.0, -10.0)
    assert (g.latitude_deg, g.longitude_deg) == pytest.approx((47.397742, 8.545594), abs=1e-12)
    assert g.altitude_m == pytest.approx(498.0, abs=1e-6)
    assert frame.to_ned(47.397742, 8.545594, 488.0) == pytest.approx((0.0, 0.0, 0.0), abs=1e-6)


def test_known_lengths_of_a_degree():
    # A degree of longitude at 60 deg N on WGS84 is 55 799.98 m; of latitude at the equator 110 574.3 m
    # (the arc, whose local rate is the meridian radius a (1 - e^2) = 6 335 439.3 m).
    frame = LocalFrame(Geodetic(60.0, 10.0, 0.0))
    east = frame.to_ned(60.0, 10.0 + 1e-4, 0.0)[1]
    assert east * 1e4 == pytest.approx(55799.98, abs=0.05)
    assert meridian_radius(0.0) == pytest.approx(6335439.3, abs=0.1)
    equator = LocalFrame(Geodetic(0.0, 0.0, 0.0))
    north = equator.to_ned(1e-4, 0.0, 0.0)[0]
    assert north * 1e4 == pytest.approx(math.radians(1.0) * 6335439.3, abs=0.05)
    # Over a whole degree the arc (110 574.3 m) is longer than the straight chord in the tangent plane.
    assert 110574.3 - 20.0 < equator.to_ned(1.0, 0.0, 0.0)[0] < 110574.3

"""Where one vehicle of a fleet stands: its home moved along the ground, and its place in the shared wind.

Each physics server keeps its own NED frame with the origin at its own home (as every PX4 SITL
instance has its own home), so its tether, anchor and start point need no change. What the vehicles
share is the air: every server builds the same seeded turbulence field and samples it where its home
lies in that field (`wind.field_origin`), so a gust reaches the downwind vehicles later.
"""

from __future__ import annotations

import dataclasses

from sitl.config import SimConfig, validate
from sitl.geodesy import Geodetic, LocalFrame


def place(config: SimConfig, north_m: float, east_m: float, instance: int = 0) -> SimConfig:
    """`config` for a vehicle whose home is (north_m, east_m) from the configured home, ground level kept.

    `instance` (PX4's instance number) gives the vehicle sensor noise of its own from the same seed.
    """
    home = config.home
    moved = LocalFrame(Geodetic(home.latitude_deg, home.longitude_deg, home.altitude_m)).to_geodetic(
        north_m, east_m, 0.0
    )
    origin = config.wind.field_origin
    placed = dataclasses.replace(
        config,
        # The ground stays at the fleet's altitude: the tangent plane dips below it only by d^2 / 2R.
        home=dataclasses.replace(home, latitude_deg=moved.latitude_deg, longitude_deg=moved.longitude_deg),
        wind=dataclasses.replace(
            config.wind, field_origin=(origin[0] + north_m, origin[1] + east_m, origin[2])
        ),
        sensors=dataclasses.replace(config.sensors, instance=instance),
    )
    validate(placed, "fleet placement")
    return placed

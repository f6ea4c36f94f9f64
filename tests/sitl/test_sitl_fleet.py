"""A vehicle of a fleet: `tethersim sim --home-offset` moves home along the ground and puts the
vehicle in its place of the shared turbulence; a gust reaches the downwind vehicle later."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from sitl import config as config_module
from sitl import fleet, world
from sitl.config import ConfigError
from sitl.geodesy import Geodetic, LocalFrame


def turbulent_config(mean: tuple[float, float, float]) -> config_module.SimConfig:
    base = config_module.load()
    wind = dataclasses.replace(base.wind, mean=mean, turbulence_intensity=1.5, turbulence_reference_speed=5.0)
    return dataclasses.replace(base, wind=wind, seed=3)


def test_place_moves_home_east_on_the_ground_and_sets_the_field_origin() -> None:
    base = config_module.load()
    placed = fleet.place(base, 0.0, 10.0)
    home = base.home
    north, east, down = LocalFrame(Geodetic(home.latitude_deg, home.longitude_deg, home.altitude_m)).to_ned(
        placed.home.latitude_deg, placed.home.longitude_deg, placed.home.altitude_m)
    assert (north, east) == pytest.approx((0.0, 10.0), abs=1e-6)
    assert abs(down) < 1e-4  # the same ground level: only the tangent plane's d^2 / 2R dip
    assert placed.home.altitude_m == home.altitude_m
    assert placed.wind.field_origin == (0.0, 10.0, 0.0)
    assert placed.tether.anchor == base.tether.anchor  # its own anchor, in its own frame
    assert fleet.place(placed, 2.0, 5.0).wind.field_origin == (2.0, 15.0, 0.0)


def test_a_bad_offset_is_a_configuration_error() -> None:
    with pytest.raises(ConfigError, match=r"home\.latitude_deg"):
        fleet.place(config_module.load(), float("nan"), 0.0)


def test_the_downwind_vehicle_feels_the_same_gusts_later() -> None:
    east_wind = turbulent_config((0.0, 4.0, 0.0))  # air moving east; the pattern moves at 5 m/s
    first = world.build_model(east_wind)
    second = world.build_model(fleet.place(east_wind, 0.0, 5.0))
    times = np.linspace(1.0, 60.0, 300)
    for t in times:
        assert second.wind_at(t + 1.0) == pytest.approx(first.wind_at(t), abs=1e-12)
    assert max(np.linalg.norm(second.wind_at(t) - first.wind_at(t)) for t in times) > 0.3
    north_wind = turbulent_config((4.0, 0.0, 0.0))  # the same two homes, now across the wind
    first = world.build_model(north_wind)
    second = world.build_model(fleet.place(north_wind, 0.0, 5.0))
    for t in times:
        assert second.wind_at(t) == pytest.approx(first.wind_at(t), abs=1e-12)


def test_each_instance_draws_its_own_sensor_noise_and_instance_0_the_single_vehicles() -> None:
    from sitl import sensors

    single = sensors.spawn_generators(5)
    again = sensors.spawn_generators(5, 0)
    second = sensors.spawn_generators(5, 1)
    third = sensors.spawn_generators(5, 2)
    a, b, c, d = (g["imu"].standard_normal(8) for g in (single, again, second, third))
    assert np.array_equal(a, b)
    assert not np.allclose(a, c) and not np.allclose(c, d)
    base = turbulent_config((0.0, 0.0, 0.0))
    placed = fleet.place(base, 0.0, 0.0, instance=1)
    assert placed.sensors.instance == 1
    first, other = world.build_model(base), world.build_model(placed)
    assert first.environment.wind.turbulence is not None
    for t in np.linspace(0.0, 30.0, 61):  # the same place in the field: the same air, whatever the noise
        assert np.array_equal(other.wind_at(t), first.wind_at(t))

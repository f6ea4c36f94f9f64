"""The wind as a field shared by several vehicles: frozen turbulence advected by the mean wind (Taylor).

Checked against the hypothesis itself (the air at p is the air at the origin d.p/V seconds earlier,
the same across the wind) and against the single-vehicle wind as it was defined before fleets
existed: the time series mean + gust + turbulence(t), which a vehicle at the field's origin must
still see bit for bit.
"""

from __future__ import annotations

import numpy as np
import pytest
from vm_control import HoverPD

from vehicle_model import (
    Environment,
    Gust,
    TetheredMulticopter,
    TetherParams,
    Turbulence,
    VehicleParams,
    Wind,
    initial,
)

TIMES = np.linspace(0.0, 120.0, 601)


def turbulent(mean, origin=(0.0, 0.0, 0.0)) -> Wind:
    return Wind(mean=mean, turbulence=Turbulence(intensity=1.5, reference_speed=5.0, seed=4), origin=origin)


def test_downwind_points_see_the_origins_air_later_and_crosswind_points_at_once() -> None:
    wind = turbulent([0.0, 3.0, 0.0])  # blowing toward east; the pattern moves east at V = 5 m/s
    for t in TIMES:
        here = wind.velocity(t)
        assert wind.velocity(t + 2.0, [0.0, 10.0, 0.0]) == pytest.approx(here, abs=1e-12)  # 10 m / 5 m/s
        assert wind.velocity(t - 1.0, [0.0, -5.0, 0.0]) == pytest.approx(here, abs=1e-12)  # upwind: earlier
        assert wind.velocity(t, [7.0, 0.0, -20.0]) == pytest.approx(here, abs=1e-12)  # across, and up
    # Not a uniform field: 10 m downwind at the same instant the air differs.
    diffs = [np.linalg.norm(wind.velocity(t, [0.0, 10.0, 0.0]) - wind.velocity(t)) for t in TIMES]
    assert max(diffs) > 0.5


def test_calm_air_carries_the_pattern_north_and_origin_is_a_shift_of_position() -> None:
    calm = turbulent([0.0, 0.0, 0.0])
    moved = turbulent([0.0, 0.0, 0.0], origin=[0.0, 5.0, 0.0])
    for t in TIMES:
        assert calm.velocity(t + 1.0, [5.0, 0.0, 0.0]) == pytest.approx(calm.velocity(t), abs=1e-12)
        assert moved.velocity(t) == pytest.approx(calm.velocity(t, [0.0, 5.0, 0.0]), abs=0.0)
        assert moved.velocity(t, [1.0, -5.0, 0.0]) == pytest.approx(calm.velocity(t, [1.0, 0.0, 0.0]),
                                                                    abs=1e-12)


class TimeSeriesWind(Wind):
    """The wind as it was defined before fleets: mean + gust(t) + turbulence(t), uniform in space."""

    def velocity(self, t, position=None):
        v = self.mean.copy()
        if self.gust is not None:
            v += self.gust.velocity(t)
        if self.turbulence is not None:
            v += self.turbulence.velocity(t)
        return v


def test_a_single_vehicle_seeded_run_is_unchanged() -> None:
    parts = dict(mean=np.array([2.0, -1.0, 0.0]), gust=Gust(start=0.5, duration=1.0),
                 turbulence=Turbulence(intensity=2.0, seed=9))
    runs = {}
    for name, wind in {"field": Wind(**parts), "time series": TimeSeriesWind(**parts),
                       "5 m east in the field": Wind(**parts, origin=[0.0, 5.0, 0.0])}.items():
        env = Environment(wind=wind, ground_contact=False)
        tether = TetherParams(links=3, node_mass=0.05, link_length=0.5)
        model = TetheredMulticopter(VehicleParams(), tether, env)
        target = np.array([0.0, 0.0, -5.0])
        control = HoverPD(model.total_mass(), model.vehicle.inertia, env.gravity, target)
        s = initial.hanging(model, target)
        for _ in range(2000):
            thrust, moment = control(s.position, s.velocity, s.attitude, s.body_rates)
            s = model.step(s, 1e-3, thrust, moment)
        runs[name] = s.flat.copy()
    assert np.array_equal(runs["field"], runs["time series"])  # bit for bit
    assert not np.allclose(runs["field"], runs["5 m east in the field"])  # the origin does matter

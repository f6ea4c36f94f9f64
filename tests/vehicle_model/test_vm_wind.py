"""Wind: the gust's shape, turbulence's statistics and reproducibility, and drag on a hanging tether."""

from __future__ import annotations

import math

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


def test_gust_is_zero_outside_its_window_and_peaks_at_its_amplitude() -> None:
    amplitude = np.array([3.0, -1.0, 0.5])
    gust = Gust(start=1.0, duration=2.0, amplitude=amplitude)
    for t in (-5.0, 0.0, 0.999, 1.0, 3.0, 3.001, 100.0):
        assert np.all(gust.velocity(t) == 0.0)
    times = np.linspace(1.0, 3.0, 2001)
    samples = np.array([gust.velocity(t) for t in times])
    assert gust.velocity(2.0) == pytest.approx(amplitude, rel=1e-12)
    assert np.max(np.linalg.norm(samples, axis=1)) == pytest.approx(np.linalg.norm(amplitude), rel=1e-12)
    assert gust.velocity(1.5) == pytest.approx(0.5 * amplitude)  # 1-cosine: half way up at a quarter
    wind = Wind(mean=[2.0, 0.0, 0.0], gust=gust)
    assert wind.velocity(2.0) == pytest.approx([5.0, -1.0, 0.5])
    assert wind.velocity(10.0) == pytest.approx([2.0, 0.0, 0.0])


def _series(turbulence: Turbulence, duration: float = 4 * 3600.0, dt: float = 0.5) -> np.ndarray:
    return np.array([turbulence.velocity(t) for t in np.arange(0.0, duration, dt)])


def test_turbulence_is_reproducible_and_has_the_requested_rms() -> None:
    a = _series(Turbulence(intensity=2.0, seed=11))
    b = _series(Turbulence(intensity=2.0, seed=11))
    c = _series(Turbulence(intensity=2.0, seed=12))
    assert np.array_equal(a, b)
    assert not np.allclose(a, c)
    rms = np.sqrt(np.mean((a - a.mean(axis=0)) ** 2, axis=0))
    print(f"turbulence RMS per axis over 4 h: {np.round(rms, 3)} m/s (requested 2.0)")
    assert rms == pytest.approx(np.full(3, 2.0), rel=0.2)
    assert np.abs(a.mean(axis=0)).max() < 0.3  # zero-mean fluctuations


def test_turbulence_follows_the_dryden_shape() -> None:
    """Dryden: Phi ~ 1 / (1 + (L w / V)^2). Over a band symmetric in log frequency about the corner V/L,
    half the variance lies below the corner; a flat or white spectrum would put almost all of it above."""
    turbulence = Turbulence(intensity=1.0, length_scale=50.0, reference_speed=5.0, seed=3)
    dt = 0.5
    x = _series(turbulence, dt=dt)[:, 0]
    power = np.abs(np.fft.rfft(x - x.mean())) ** 2
    omega = 2 * math.pi * np.fft.rfftfreq(len(x), dt)
    corner = 5.0 / 50.0
    below = power[(omega > 0) & (omega < corner)].sum() / power[omega > 0].sum()
    print(f"turbulence: fraction of variance below the corner frequency {below:.2f} (Dryden band: 0.50)")
    assert 0.4 < below < 0.6


def test_drag_pulls_a_hanging_tether_downwind_to_its_static_angle() -> None:
    """Vehicle held in a steady 6 m/s wind, tether free of springs (dampers only settle it): link i leans
    downwind at tan(theta_i) = (drag on the nodes below) / (their weight), with node drag
    0.5 rho C_d d l_i V^2 on each node at rest."""
    wind = np.array([6.0, 0.0, 0.0])
    env = Environment(wind=wind, ground_contact=False)
    tether = TetherParams(links=3, node_mass=[0.02, 0.03, 0.02], link_length=[0.5, 0.4, 0.6], stiffness=0.0,
                          root_stiffness=0.0, damping=0.05, root_damping=0.05)
    model = TetheredMulticopter(VehicleParams(), tether, env)
    target = np.array([0.0, 0.0, -5.0])
    control = HoverPD(model.total_mass(), model.vehicle.inertia, env.gravity, target)
    s = initial.hanging(model, target)
    for _ in range(15_000):
        thrust, moment = control(s.position, s.velocity, s.attitude, s.body_rates)
        s = model.step(s, 1e-3, thrust, moment)
    speed = float(np.linalg.norm(wind))
    per_metre = 0.5 * env.air_density * tether.drag_coefficient * tether.diameter
    node_drag = per_metre * tether.link_length * speed**2
    drag_below = np.cumsum(node_drag[::-1])[::-1]
    weight_below = env.gravity * np.cumsum(tether.node_mass[::-1])[::-1]
    expected = np.degrees(np.arctan(drag_below / weight_below))
    q = s.link_directions
    lean = np.degrees(np.arctan2(q[:, 0], q[:, 2]))
    print(f"tether lean downwind {np.round(lean, 2)} deg, static drag/weight {np.round(expected, 2)} deg")
    assert np.max(np.abs(model.node_velocities(s))) < 1e-3  # at rest: the static balance applies
    assert np.all(lean > 5.0)  # downwind (+north), not upwind
    assert lean == pytest.approx(expected, abs=0.1)
    assert np.max(np.abs(q[:, 1])) < 1e-9  # no sideways lean in a northerly wind

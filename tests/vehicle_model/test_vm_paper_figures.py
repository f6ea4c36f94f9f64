"""The paper's Figures 3 and 4 (Table 1, two links released horizontal, hover held at 1 m, 10 s, RK4 at 2 ms).

Claims: without springs and dampers the link angles keep varying strongly and reach no steady state
(Figure 3); with K = 0.2 N m/rad and C = 0.1 N m s/rad the oscillation is strongly attenuated and settles
(Figure 4). Checked for both tether variants, plus the decay and frequency of the slow mode against
the linearised double pendulum worked out in this file.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import find_peaks
from vm_control import HoverPD

from vehicle_model import Environment, TetheredMulticopter, TetherParams, VehicleParams, initial

DT = 0.002
DURATION = 10.0
HOLD = np.array([0.0, 0.0, -1.0])
ENV = Environment(air_density=0.0, ground_contact=False)  # the paper has no drag; the tether stays airborne


def _fly(variant: str, k: float, c: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Times, polar angles (deg), signed swing angles in the release plane (deg), vehicle positions."""
    tether = TetherParams(links=2, stiffness=k, damping=c, root_stiffness=k, root_damping=c, model=variant)
    model = TetheredMulticopter(VehicleParams(), tether, ENV)  # VehicleParams defaults are Table 1
    s = initial.horizontal(model, HOLD)
    control = HoverPD(model.total_mass(), model.vehicle.inertia, ENV.gravity, HOLD)
    count = round(DURATION / DT)
    times, position = np.empty(count), np.empty((count, 3))
    polar, swing = np.empty((count, 2)), np.empty((count, 2))
    for i in range(count):
        thrust, moment = control(s.position, s.velocity, s.attitude, s.body_rates)
        s = model.step(s, DT, thrust, moment)
        times[i] = s.time
        polar[i] = np.degrees(model.link_angles(s))
        swing[i] = np.degrees(np.arctan2(s.link_directions[:, 0], s.link_directions[:, 2]))
        position[i] = s.position
    return times, polar, swing, position


def _window_ranges(times: np.ndarray, angles: np.ndarray, start: float, stop: float) -> np.ndarray:
    inside = (times > start) & (times <= stop)
    return np.ptp(angles[inside], axis=0)


@pytest.fixture(scope="module", params=["paper", "geometric"])
def runs(request) -> dict:
    variant = request.param
    return {"variant": variant, "free": _fly(variant, 0.0, 0.0), "sprung": _fly(variant, 0.2, 0.1)}


def test_figure3_without_springs_the_angles_keep_varying(runs: dict) -> None:
    times, polar, _, position = runs["free"]
    last4 = _window_ranges(times, polar, 6.0, 10.0)
    every_second = [_window_ranges(times, polar, t, t + 1.0) for t in range(5, 10)]
    print(f"{runs['variant']} K=C=0: range of theta over the last 4 s {np.round(last4, 1)} deg; "
          f"per second after 5 s {np.round(np.min(every_second, axis=0), 1)} deg at least")
    assert np.all(last4 > 10.0)
    assert np.all(np.array(every_second) > 5.0)  # no steady state anywhere in the second half
    assert np.max(np.abs(position[times > 3.0] - HOLD)) < 0.2  # while the vehicle does hold its hover


def test_figure4_springs_and_dampers_settle_the_tether(runs: dict) -> None:
    times, polar, _, position = runs["sprung"]
    free_last = _window_ranges(times, runs["free"][1], 7.0, 10.0)
    first2 = _window_ranges(times, polar, 0.0, 2.0)
    per_second = np.array([_window_ranges(times, polar, t, t + 1.0) for t in range(1, 10)])
    last3 = _window_ranges(times, polar, 7.0, 10.0)
    settled = next(t for t in np.arange(0.0, 10.0, 0.1)
                   if np.all(_window_ranges(times, polar, t, 10.0) < 2.0))
    print(f"{runs['variant']} K=0.2 C=0.1: per-second ranges {np.round(per_second.max(axis=1), 2)} deg; "
          f"range over 7-10 s {np.round(last3, 2)} deg; within 2 deg from t = {settled:.1f} s")
    assert np.all(first2 > 40.0)  # strong transients first (released from horizontal)
    assert np.all(np.diff(per_second, axis=0) < 0.0)  # the oscillation shrinks every second
    assert np.all(last3 < 3.0)
    assert np.all(last3 < 0.2 * free_last)  # strongly attenuated compared with Figure 3
    assert np.max(np.abs(position[times > 3.0] - HOLD)) < 0.1


def _linear_slow_mode() -> tuple[float, float]:
    """Decay rate (1/s) and frequency (rad/s) of the slowest mode of the small-angle planar double
    pendulum under a fixed pivot: masses 0.1 kg at 0.4 m and 0.8 m, spring and damper 0.2 / 0.1 at the
    root (to the vertical, which is the body axis in level hover) and at the joint."""
    m, length, g, k, c = 0.1, 0.4, ENV.gravity, 0.2, 0.1
    mass = np.array([[2 * m * length**2, m * length**2], [m * length**2, m * length**2]])
    stiffness = np.diag([2 * m * g * length, m * g * length]) + np.array([[2 * k, -k], [-k, k]])
    damping = np.array([[2 * c, -c], [-c, c]])
    A = np.block([[np.zeros((2, 2)), np.eye(2)],
                  [-np.linalg.solve(mass, stiffness), -np.linalg.solve(mass, damping)]])
    slow = min(np.linalg.eigvals(A), key=lambda z: -z.real)
    return -slow.real, abs(slow.imag)


def test_geometric_slow_mode_matches_the_linearised_pendulum() -> None:
    """The late, small-amplitude swing of Figure 4 (geometric variant) decays and rings like the linear
    model's slow mode (0.54 1/s, 4.0 rad/s): the settling time is physics, not numerics. The hovering
    vehicle is not a fixed pivot, so the decay carries a tolerance; the frequency is tight."""
    times, _, swing, _ = _fly("geometric", 0.2, 0.1)
    decay, omega = _linear_slow_mode()
    late = times > 2.5
    signal = swing[late, 0] - np.mean(swing[times > 9.0, 0])
    peaks, _ = find_peaks(np.abs(signal))
    amplitude = np.abs(signal)[peaks]
    keep = amplitude > 0.5
    measured_decay = -np.polyfit(times[late][peaks][keep], np.log(amplitude[keep]), 1)[0]
    measured_omega = np.pi / np.mean(np.diff(times[late][peaks][keep]))
    print(f"slow mode: decay {measured_decay:.2f} 1/s (linear {decay:.2f}), "
          f"frequency {measured_omega:.2f} rad/s (linear {omega:.2f})")
    assert keep.sum() >= 4
    assert measured_omega == pytest.approx(omega, rel=0.05)
    assert measured_decay == pytest.approx(decay, rel=0.3)

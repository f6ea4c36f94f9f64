"""Prescribed base motions (vehicle_model.base_motion): consistency, limits, and the sea spectrum.

Velocity and acceleration are checked against 8th-order central differences of the position (and the
attitude rates against differences of the attitude); the spectrum against its defining integral
(Hs = 4 sqrt(m0)) by adaptive quadrature, and the realised sea's variance and peak against Hs^2/16 and Tp.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, signal

from vehicle_model.base_motion import SEA_STATE_4, SeaState, Ship, Truck, UniformBase, _at_lever_arm, jonswap
from vehicle_model.model import rotation_from_euler

# Central-difference weights of the first derivative at offsets 1..4 (order h^8).
_WEIGHTS = np.array([4.0 / 5.0, -1.0 / 5.0, 4.0 / 105.0, -1.0 / 280.0])
H = 1e-3


def _derivative(f, t: float) -> np.ndarray:
    return sum(w * (np.asarray(f(t + k * H)) - np.asarray(f(t - k * H))) for k, w in
               zip(range(1, 5), _WEIGHTS, strict=True)) / H


def _check_consistent(base, times, tol: float) -> None:
    for t in times:
        sample = base.sample(t)
        fd_velocity = _derivative(lambda tau: base.sample(tau).position, t)
        fd_acceleration = _derivative(lambda tau: base.sample(tau).velocity, t)
        fd_rate = _derivative(lambda tau: base.sample(tau).attitude, t)
        scale_v = 1.0 + float(np.max(np.abs(sample.velocity)))
        scale_a = 1.0 + float(np.max(np.abs(sample.acceleration)))
        assert np.max(np.abs(fd_velocity - sample.velocity)) < tol * scale_v, t
        assert np.max(np.abs(fd_acceleration - sample.acceleration)) < tol * scale_a, t
        assert np.max(np.abs(fd_rate - sample.attitude_rate)) < tol, t


def _away_from(times: np.ndarray, edges: list[float], margin: float = 10 * H) -> np.ndarray:
    """Times not within `margin` of a phase boundary (where a derivative has a kink by design)."""
    return np.array([t for t in times if min(abs(t - e) for e in edges) > margin])


def _phase_edges(truck: Truck) -> list[float]:
    edges, t = [truck.start_time], truck.start_time
    for duration, *_ in truck._phases[0]:
        t += duration
        edges.append(t)
    return edges


@pytest.mark.parametrize("truck", [
    Truck(speed=5.0, max_acceleration=1.0, max_jerk=0.8, heading=0.7, start_time=1.0,
          anchor_offset=[-2.0, 0.5, -1.5]),
    Truck(speed=2.0, max_acceleration=2.0, max_jerk=1.0, path="circle", radius=-30.0),  # triangle, left
    Truck(speed=6.0, max_acceleration=1.5, max_jerk=2.0, path="circle", radius=40.0, heading=-1.0,
          anchor_offset=[-3.0, 1.0, -2.0]),
])
def test_truck_velocity_and_acceleration_are_the_derivatives_of_its_position(truck: Truck) -> None:
    times = _away_from(np.linspace(0.0, 30.0, 61) + 0.123, _phase_edges(truck))
    _check_consistent(truck, times, 1e-7)


def test_truck_on_a_rounded_rectangle_is_consistent_between_corners_and_closes_its_lap() -> None:
    truck = Truck(speed=8.0, max_acceleration=2.0, max_jerk=2.0, path="rectangle", length=60.0, width=25.0,
                  radius=-10.0, heading=0.3, anchor_offset=[-2.0, 0.5, -1.5])
    pieces, lap = truck._road
    assert lap == pytest.approx(2 * 60.0 + 2 * 25.0 + 2 * math.pi * 10.0)
    junctions = np.cumsum([0.0] + [length for length, *_ in pieces])
    times = np.linspace(0.0, 60.0, 241) + 0.0123
    clear = [t for t in times if np.min(np.abs((truck.distance(t)[0] % lap) - junctions)) > 8.0 * 20 * H]
    _check_consistent(truck, _away_from(np.array(clear), _phase_edges(truck)), 1e-7)
    # On a straight no lateral acceleration, on a corner v^2 / r; after a lap, the same place, heading
    # turned by one full turn to the left.
    cruise = _phase_edges(truck)[-1] + 1.0
    s0 = truck.distance(cruise)[0]
    one_lap = lap / truck.speed  # s
    first, later = truck.sample(cruise), truck.sample(cruise + one_lap / 3.0)
    assert np.linalg.norm(later.position - first.position) > 10.0
    back = truck.sample(cruise + one_lap)
    assert back.position == pytest.approx(first.position, abs=1e-9)
    assert back.attitude[2] == pytest.approx(first.attitude[2] - 2 * math.pi, abs=1e-9)
    road = Truck(speed=8.0, max_acceleration=2.0, max_jerk=2.0, path="rectangle", length=60.0, width=25.0,
                 radius=-10.0, heading=0.3, anchor_offset=[0.0, 0.0, 0.0])
    lateral = []
    for t in cruise + np.linspace(0.0, one_lap, 400):
        sample = road.sample(t)
        tangent = sample.velocity / np.linalg.norm(sample.velocity)
        lateral.append(np.linalg.norm(sample.acceleration - (sample.acceleration @ tangent) * tangent))
    assert max(lateral) == pytest.approx(64.0 / 10.0, rel=1e-9) and min(lateral) < 1e-9
    points = np.array([road.sample(t).position for t in cruise + np.linspace(0.0, one_lap, 2000)])
    assert s0 > 0.0
    assert np.ptp(points[:, :2] @ [math.cos(0.3), math.sin(0.3)]) == pytest.approx(60.0 + 20.0, abs=0.01)
    assert np.ptp(points[:, :2] @ [-math.sin(0.3), math.cos(0.3)]) == pytest.approx(25.0 + 20.0, abs=0.01)


def test_truck_starts_from_rest_within_its_limits_and_cruises_at_its_speed() -> None:
    truck = Truck(speed=5.0, max_acceleration=1.0, max_jerk=0.5, start_time=2.0)
    times = np.arange(0.0, 25.0, 0.01)
    speed = np.array([truck.distance(t)[1] for t in times])
    accel = np.array([truck.distance(t)[2] for t in times])
    assert np.all(speed[times <= 2.0] == 0.0)
    assert np.max(accel) == pytest.approx(1.0, rel=1e-12)  # the limit is reached, and held
    assert np.all(accel >= 0.0) and np.all(accel <= 1.0 + 1e-12)
    jerk = np.diff(accel) / 0.01
    assert np.max(np.abs(jerk)) <= 0.5 + 1e-9
    ramp_end = _phase_edges(truck)[-1]  # 2 + a/j + v/a = 2 + 2 + 5 = 9 s
    assert ramp_end == pytest.approx(9.0)
    assert truck.distance(ramp_end + 1.0)[1] == pytest.approx(5.0, rel=1e-12)
    # Distance is the integral of speed: the S-curve's area equals v (t - start - v/a / 2 - ...) here
    # checked by quadrature of the analytic speed.
    area, _ = integrate.quad(lambda t: truck.distance(t)[1], 0.0, 20.0, points=_phase_edges(truck), limit=200)
    assert truck.distance(20.0)[0] == pytest.approx(area, rel=1e-10)


def test_truck_without_jerk_limit_ramps_at_constant_acceleration() -> None:
    truck = Truck(speed=4.0, max_acceleration=0.5, max_jerk=math.inf)
    for t in (0.5, 3.0, 7.9):
        s, v, a = truck.distance(t)
        assert (s, v, a) == pytest.approx((0.25 * t * t, 0.5 * t, 0.5))
    assert truck.distance(10.0) == pytest.approx((16.0 + 8.0, 4.0, 0.0))


def test_truck_on_a_circle_closes_the_loop_with_centripetal_acceleration() -> None:
    truck = Truck(speed=5.0, max_acceleration=1.0, max_jerk=1.0, path="circle", radius=25.0,
                  anchor_offset=[0.0, 0.0, 0.0])
    s_after_ramp = truck.distance(20.0)[0]
    lap = 2.0 * math.pi * 25.0 / 5.0
    first, second = truck.sample(20.0), truck.sample(20.0 + lap)
    assert second.position == pytest.approx(first.position, abs=1e-9)
    assert float(np.linalg.norm(first.acceleration)) == pytest.approx(25.0 / 25.0, rel=1e-12)  # v^2/R
    centre = np.array([0.0, 25.0, 0.0])
    assert float(np.linalg.norm(first.position - centre)) == pytest.approx(25.0, rel=1e-12)
    assert first.attitude[2] == pytest.approx(s_after_ramp / 25.0)  # heading turned by the arc


def _product_rule(euler, rate, accel, offset) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Second formulation: R = Rz Ry Rx differentiated factor by factor, A' = angle' A K,
    A'' = angle'' A K + angle'^2 A K^2 (K the generator), then R d, R' d, R'' d."""
    generators = [np.array([[0, 0, 0], [0, 0, -1], [0, 1, 0]]), np.array([[0, 0, 1], [0, 0, 0], [-1, 0, 0]]),
                  np.array([[0, -1, 0], [1, 0, 0], [0, 0, 0]])]
    factors = []
    for axis in (2, 1, 0):
        angles = np.zeros(3)
        angles[axis] = euler[axis]
        a = rotation_from_euler(*angles)
        k = generators[axis]
        factors.append((a, rate[axis] * a @ k, accel[axis] * a @ k + rate[axis] ** 2 * a @ k @ k))
    (z, z1, z2), (y, y1, y2), (x, x1, x2) = factors
    first = z1 @ y @ x + z @ y1 @ x + z @ y @ x1
    second = z2 @ y @ x + z @ y2 @ x + z @ y @ x2 + 2 * (z1 @ y1 @ x + z1 @ y @ x1 + z @ y1 @ x1)
    return z @ y @ x @ offset, first @ offset, second @ offset


def test_lever_arm_kinematics_agree_with_the_product_rule_on_the_rotation_matrix() -> None:
    rng = np.random.default_rng(11)
    zero = np.zeros(3)
    for _ in range(20):
        euler, rate, accel, offset = (rng.normal(size=3) for _ in range(4))
        sample = _at_lever_arm(zero, zero, zero, euler, rate, accel, offset)
        expected = _product_rule(euler, rate, accel, offset)
        assert np.allclose(sample.position, expected[0], atol=1e-13)
        assert np.allclose(sample.velocity, expected[1], atol=1e-13)
        assert np.allclose(sample.acceleration, expected[2], atol=1e-12)


def test_ship_motions_are_consistent_at_the_deck_offset() -> None:
    ship = Ship(speed=3.0, heading=0.4, anchor_offset=[-12.0, 2.0, -4.0])
    _check_consistent(ship, np.linspace(0.0, 120.0, 25) + 0.37, 1e-7)


def test_the_anchor_on_deck_moves_with_heave_plus_pitch_and_roll_times_its_lever_arm() -> None:
    arm = np.array([-12.0, 3.0, -4.0])
    ship = Ship(anchor_offset=arm)
    centre = Ship(anchor_offset=[0.0, 0.0, 0.0])
    for t in np.linspace(0.0, 60.0, 13):
        m = ship.motions(t)
        roll, pitch = m["roll"][0], m["pitch"][0]
        # The third row of Rz Ry Rx, written out: the heading does not change heights.
        lift = (-math.sin(pitch) * arm[0] + math.sin(roll) * math.cos(pitch) * arm[1]
                + math.cos(roll) * math.cos(pitch) * arm[2])
        assert ship.sample(t).position[2] == pytest.approx(centre.sample(t).position[2] + lift, abs=1e-12)
        # To first order: -heave - x pitch + y roll + z.
        small = centre.sample(t).position[2] + arm[2] - arm[0] * pitch + arm[1] * roll
        assert ship.sample(t).position[2] == pytest.approx(small, abs=abs(arm[2]) * (roll**2 + pitch**2))
    assert np.std([ship.motions(t)["pitch"][0] for t in np.arange(0, 600, 0.5)]) > 0.005  # it does pitch
    assert np.std([ship.motions(t)["roll"][0] for t in np.arange(0, 600, 0.5)]) > 0.005  # and roll


@pytest.mark.parametrize("gamma,tolerance", [(1.0, 1e-9), (3.3, 0.02), (7.0, 0.03)])
def test_spectrum_integrates_to_hs_squared_over_16(gamma: float, tolerance: float) -> None:
    hs, tp = 2.0, 8.8
    wp = 2 * math.pi / tp
    m0 = sum(integrate.quad(lambda w: float(jonswap(np.array([w]), hs, tp, gamma)[0]), a, b, limit=200)[0]
             for a, b in ((1e-6, wp), (wp, 10 * wp), (10 * wp, np.inf)))
    assert m0 == pytest.approx(hs**2 / 16.0, rel=tolerance)
    w = np.linspace(0.2 * wp, 3 * wp, 20001)
    assert w[np.argmax(jonswap(w, hs, tp, gamma))] == pytest.approx(wp, rel=1e-3)  # its peak is at 2 pi/Tp


def test_realised_sea_has_the_variance_and_peak_period_of_its_spectrum() -> None:
    dt = 0.25
    times = np.arange(0.0, 4 * 3600.0, dt)
    variances = []
    peaks = []
    for seed in range(6):
        sea = SeaState(significant_height=2.0, peak_period=8.8, seed=seed)
        eta = sea.elevation(times)
        variances.append(float(np.var(eta)))
        f, psd = signal.welch(eta, fs=1.0 / dt, nperseg=4096)
        peaks.append(1.0 / f[np.argmax(psd)])
    print(f"variance {np.mean(variances):.4f} (Hs^2/16 = {4 / 16:.4f}); peak periods {np.round(peaks, 2)}")
    # The band 0.5-4 wp holds 99.5 % of the Pierson-Moskowitz variance.
    assert np.mean(variances) == pytest.approx(0.25, rel=0.02)
    assert np.median(peaks) == pytest.approx(8.8, rel=0.1)
    assert 4.0 * math.sqrt(np.mean(variances)) == pytest.approx(2.0, rel=0.01)  # Hs = 4 sqrt(m0)


def test_sea_is_a_pure_function_of_its_seed() -> None:
    a, b, c = SeaState(seed=3), SeaState(seed=3), SeaState(seed=4)
    times = np.linspace(0.0, 100.0, 50)
    assert np.array_equal(a.elevation(times), b.elevation(times))
    assert not np.allclose(a.elevation(times), c.elevation(times))
    ship = Ship(sea=a)
    assert np.array_equal(ship.sample(12.5).position, Ship(sea=b).sample(12.5).position)


def test_a_short_ship_heaves_with_the_sea_and_a_long_one_averages_it() -> None:
    times = np.arange(0.0, 3600.0, 0.5)
    sea = SEA_STATE_4
    heave = {length: np.var([Ship(sea=sea, length=length, beam=1.0).motions(t)["heave"][0] for t in times])
             for length in (1.0, 200.0)}
    elevation = float(np.var(sea.elevation(times)))
    assert heave[1.0] == pytest.approx(elevation, rel=0.01)
    assert heave[200.0] < 0.5 * elevation


def test_uniform_base_is_exact() -> None:
    base = UniformBase(start=[1.0, 2.0, -3.0], velocity=[0.5, 0.0, -0.1], acceleration=[0.2, -0.1, 0.0])
    _check_consistent(base, [0.0, 1.5, 10.0], 1e-9)
    assert base.sample(2.0).position == pytest.approx([1.0 + 1.0 + 0.4, 2.0 - 0.2, -3.0 - 0.2])


@pytest.mark.parametrize("make,field", [
    (lambda: Truck(speed=-1.0), "Truck.speed"),
    (lambda: Truck(max_acceleration=0.0), "Truck.max_acceleration"),
    (lambda: Truck(max_jerk=float("nan")), "Truck.max_jerk"),
    (lambda: Truck(path="figure-eight"), "Truck.path"),
    (lambda: Truck(path="circle", radius=0.0), "Truck.radius"),
    (lambda: Truck(path="rectangle", width=-1.0), "Truck.width"),
    (lambda: Truck(anchor_offset=[0.0, 1.0]), "Truck.anchor_offset"),
    (lambda: SeaState(significant_height=float("inf")), "SeaState.significant_height"),
    (lambda: SeaState(peak_period=0.0), "SeaState.peak_period"),
    (lambda: SeaState(gamma=0.5), "SeaState.gamma"),
    (lambda: SeaState(components=0), "SeaState.components"),
    (lambda: Ship(length=-40.0), "Ship.length"),
    (lambda: Ship(sea="rough"), "Ship.sea"),
    (lambda: UniformBase(velocity=[1.0, float("nan"), 0.0]), "UniformBase.velocity"),
])
def test_bad_parameters_name_the_field(make, field: str) -> None:
    with pytest.raises(ValueError, match=field.replace(".", r"\.")):
        make()

"""Rotors: frame geometry against PX4's airframe definitions, the mixer against r x F by hand, motor lag."""

from __future__ import annotations

import math

import numpy as np
import pytest

from vehicle_model import rotors

S45 = math.sqrt(0.5)
C225, S225 = math.cos(math.radians(22.5)), math.sin(math.radians(22.5))

# PX4's geometries (src/lib/mixer/MultirotorMixer/geometries/*.toml, positions for a unit arm, body FRD
# x forward, y right) in motor order: (x, y, spin). Quad X as in quad_x / quad_wide, octo X as in octa_x.
PX4_QUAD_X = [(S45, S45, "CCW"), (-S45, -S45, "CCW"), (S45, -S45, "CW"), (-S45, S45, "CW")]
PX4_OCTA_X = [(C225, S225, "CW"), (-C225, -S225, "CW"), (S225, C225, "CCW"), (-C225, S225, "CCW"),
              (C225, -S225, "CCW"), (-S225, -C225, "CCW"), (S225, -C225, "CW"), (-S225, C225, "CW")]
SPIN = {"CCW": rotors.CCW, "CW": rotors.CW}


@pytest.mark.parametrize(("frame", "px4"), [(rotors.quad_x, PX4_QUAD_X), (rotors.octo_x, PX4_OCTA_X)])
def test_frames_match_px4_motor_order_positions_and_spins(frame, px4) -> None:
    arm = 0.36
    f = frame(arm)
    assert f.count == len(px4)
    assert f.positions == pytest.approx(arm * np.array([(x, y) for x, y, _ in px4]), abs=1e-7)
    assert list(f.spin) == [SPIN[spin] for _, _, spin in px4]


@pytest.mark.parametrize("frame", [rotors.quad_x, rotors.octo_x])
def test_allocation_moments_are_r_cross_f_plus_drag_torque(frame) -> None:
    """Each rotor at (x, y, 0) pushes -T along body z; the moment is r x F. Its drag torque kappa T turns
    the body against the rotor: a CCW rotor (seen from above, spin vector up = -z) pushes the body
    about +z (FRD, nose right)."""
    kappa = 0.016
    f = frame(0.36)
    A = rotors.allocation_matrix(f, kappa)
    thrusts = np.random.default_rng(1).uniform(0.5, 10.0, f.count)
    force, moment = 0.0, np.zeros(3)
    for (x, y), spin, T in zip(f.positions, f.spin, thrusts, strict=True):
        force += T
        moment += np.cross([x, y, 0.0], [0.0, 0.0, -T])
        rotor_spin = np.array([0.0, 0.0, -1.0]) if spin == rotors.CCW else np.array([0.0, 0.0, 1.0])
        moment += -kappa * T * rotor_spin  # reaction on the body opposes the rotor's spin
    assert A @ thrusts == pytest.approx(np.concatenate([[force], moment]), rel=1e-12, abs=1e-12)
    # Balanced: equal thrusts give no moment at all.
    assert A[1:] @ np.ones(f.count) == pytest.approx(np.zeros(3), abs=1e-12)


@pytest.mark.parametrize("frame", [rotors.quad_x, rotors.octo_x])
def test_hover_commands_carry_the_weight_without_moment(frame) -> None:
    weight = 2.132 * 9.796
    rot = rotors.Rotors(frame(0.36), rotors.RotorParams(max_thrust=12.0))
    commands = rotors.commands_for_thrusts(np.full(rot.frame.count, weight / rot.frame.count), 12.0)
    for _ in range(1000):  # 1 s, 33 time constants
        rot.step(commands, 0.001)
    thrust, moment = rot.wrench()
    assert thrust == pytest.approx(weight, rel=1e-9)
    assert moment == pytest.approx(np.zeros(3), abs=1e-9)


def test_first_order_lag_reaches_63_percent_after_one_time_constant() -> None:
    params = rotors.RotorParams(time_constant=0.03)
    rot = rotors.Rotors(rotors.quad_x(), params)
    for _ in range(300):
        rot.step(np.ones(4), 1e-4)
    assert rot.speeds == pytest.approx(np.full(4, 1.0 - math.exp(-1.0)), rel=1e-9)
    # The lag is exact, so the step size does not matter: one 30 ms step lands in the same place.
    one = rotors.Rotors(rotors.quad_x(), params)
    one.step(np.ones(4), 0.03)
    assert one.speeds == pytest.approx(rot.speeds, rel=1e-12)


def test_nan_commands_stop_the_motors_and_commands_saturate() -> None:
    rot = rotors.Rotors(rotors.quad_x(), rotors.RotorParams(max_thrust=12.0))
    for _ in range(500):
        rot.step(np.array([2.0, -1.0, 1.0, 0.5]), 0.001)
    assert rot.thrusts() == pytest.approx([12.0, 0.0, 12.0, 3.0], rel=1e-6, abs=1e-6)
    for _ in range(1000):
        rot.step(np.full(4, np.nan), 0.001)
    thrust, moment = rot.wrench()
    assert np.all(np.isfinite(rot.speeds)) and np.all(rot.speeds < 1e-12)
    assert thrust < 1e-12 and np.all(np.abs(moment) < 1e-12)


def test_failed_motor_gives_no_thrust() -> None:
    rot = rotors.Rotors(rotors.quad_x(), rotors.RotorParams(max_thrust=12.0))
    rot.set_health(2, 0.0)
    for _ in range(500):
        rot.step(np.full(4, 0.8), 0.001)
    thrusts = rot.thrusts()
    assert thrusts[2] == 0.0 and np.all(thrusts[[0, 1, 3]] > 7.0)
    with pytest.raises(ValueError, match="motor index"):
        rot.set_health(4, 1.0)

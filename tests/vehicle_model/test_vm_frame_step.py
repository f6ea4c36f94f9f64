"""TetheredMulticopter.step_frame (a sensor frame of RK4 steps in one compiled call) is bit-identical to
the loop it replaced: per step, the rotor lag, the rotor wrench, then model.step.

The reference loop below is written with numpy as Rotors was before the frame step (fmax/minimum
saturation, np.where for the slow-down lag), and the wrench as allocation times thrusts summed rotor by
rotor in Python floats (the kernel's order: numpy's @ goes through BLAS, whose sums may differ in the
last bit), so the compiled rotor model is checked against that arithmetic too, not against itself.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from vehicle_model import Environment, TetheredMulticopter, TetherParams, VehicleParams, initial, rotors
from vehicle_model.model import SimulationDiverged
from vehicle_model.wind import Turbulence, Wind


def allocation_times(allocation: np.ndarray, thrusts: np.ndarray) -> np.ndarray:
    """allocation @ thrusts, each row summed from 0.0 in rotor order."""
    out = []
    for row in allocation.tolist():
        acc = 0.0
        for a, t in zip(row, thrusts.tolist(), strict=True):
            acc += a * t
        out.append(acc)
    return np.array(out)


def reference_frame(model, s, dt, steps, r: rotors.Rotors, commands):
    """The pre-frame-step loop, in numpy; returns the state, speeds, thrust and moment."""
    p = r.params
    alpha = 1.0 - math.exp(-dt / p.time_constant)
    down = None if p.time_constant_down is None else 1.0 - math.exp(-dt / p.time_constant_down)
    speeds = r.speeds.copy()
    allocation, health = rotors.allocation_matrix(r.frame, p.torque_coefficient), r.health
    thrust, moment = 0.0, np.zeros(3)
    for _ in range(steps):
        u = np.minimum(np.fmax(np.asarray(commands, dtype=float), 0.0), 1.0)
        change = u - speeds
        speeds = speeds + (alpha * change if down is None else np.where(change > 0.0, alpha, down) * change)
        w = allocation_times(allocation, p.max_thrust * health * speeds**2)
        thrust, moment = float(w[0]), w[1:4].copy()
        s = model.step(s, dt, thrust, moment)
    return s, speeds, thrust, moment


@pytest.mark.parametrize(("frame", "down", "wind"), [
    (rotors.quad_x, None, Wind()),
    (rotors.octo_x, 0.05, Wind(mean=[3.0, 1.0, 0.0], turbulence=Turbulence(intensity=1.5, seed=4))),
])
def test_step_frame_is_bit_identical_to_the_per_step_loop(frame, down, wind) -> None:
    model = TetheredMulticopter(VehicleParams(), TetherParams(links=12, node_mass=0.015, link_length=0.5),
                                Environment(wind=wind))
    f = frame(0.36)
    params = rotors.RotorParams(time_constant_down=down)
    ours, theirs = rotors.Rotors(f, params), rotors.Rotors(f, params)
    ours.set_health(1, 0.7)
    theirs.set_health(1, 0.7)
    s_ours = s_theirs = initial.hanging(model, np.array([0.0, 0.0, -10.0]))
    rng = np.random.default_rng(2)
    for frame_index in range(40):
        commands = rng.uniform(-0.2, 1.2, f.count)  # saturating both ways
        if frame_index % 7 == 3:
            commands[0] = math.nan  # a stopped motor
        s_ours, thrust, moment = model.step_frame(s_ours, 1e-3, 4, ours, commands)
        s_theirs, speeds, thrust_ref, moment_ref = reference_frame(model, s_theirs, 1e-3, 4, theirs, commands)
        theirs.speeds = speeds
        assert s_ours.time == s_theirs.time
        assert s_ours.flat.tobytes() == s_theirs.flat.tobytes(), frame_index
        assert ours.speeds.tobytes() == speeds.tobytes()
        assert thrust == thrust_ref
        assert moment.tobytes() == moment_ref.tobytes()


def test_rotors_step_and_wrench_match_the_numpy_formulas_bit_for_bit() -> None:
    r = rotors.Rotors(rotors.quad_x(0.3), rotors.RotorParams(time_constant_down=0.06))
    commands = np.array([0.9, math.nan, 1.7, -0.3])
    alpha, down = 1.0 - math.exp(-0.004 / 0.03), 1.0 - math.exp(-0.004 / 0.06)
    speeds = np.array([0.5, 0.5, 0.5, 0.5])
    r.speeds = speeds.copy()
    r.step(commands, 0.004)
    u = np.minimum(np.fmax(commands, 0.0), 1.0)
    expected = speeds + np.where(u - speeds > 0.0, alpha, down) * (u - speeds)
    assert r.speeds.tobytes() == expected.tobytes()
    thrust, moment = r.wrench()
    w = allocation_times(rotors.allocation_matrix(r.frame, r.params.torque_coefficient),
                         r.params.max_thrust * expected**2)
    assert thrust == float(w[0]) and moment.tobytes() == w[1:4].tobytes()


def test_step_frame_diverges_as_the_loop_does() -> None:
    """A state that is not finite stops the frame at its first step with the loop's error and time."""
    model = TetheredMulticopter(VehicleParams(), TetherParams(links=4), Environment())
    s = initial.hanging(model, np.array([0.0, 0.0, -10.0]))
    s.flat[3] = math.nan  # the vehicle's velocity
    with pytest.raises(SimulationDiverged) as loop:
        model.step(s, 1e-3, 10.0, np.zeros(3))
    r = rotors.Rotors(rotors.quad_x())
    with pytest.raises(SimulationDiverged) as frame:
        model.step_frame(s, 1e-3, 4, r, np.full(4, 0.5))
    assert (str(frame.value), frame.value.time) == (str(loop.value), loop.value.time)
    one_step = rotors.Rotors(rotors.quad_x())
    one_step.step(np.full(4, 0.5), 1e-3)  # the loop lags the rotors once before the step that fails
    assert r.speeds.tobytes() == one_step.speeds.tobytes()

"""Divergence and bad input: clear errors that name what is wrong (and when)."""

from __future__ import annotations

import numpy as np
import pytest

from vehicle_model import (
    Environment,
    SimulationDiverged,
    State,
    TetheredMulticopter,
    TetherParams,
    VehicleParams,
    initial,
    rotors,
)


@pytest.fixture
def model() -> TetheredMulticopter:
    return TetheredMulticopter(VehicleParams(), TetherParams(links=3), Environment(ground_contact=False))


def _hanging(model: TetheredMulticopter) -> State:
    s = initial.hanging(model, [0.0, 0.0, -5.0])
    s.time = 2.5
    return s


@pytest.mark.parametrize(("field", "index", "words"), [
    ("position", (2,), "vehicle position or velocity"),
    ("velocity", (0,), "vehicle position or velocity"),
    ("attitude", (1, 1), "attitude or body rates"),
    ("body_rates", (2,), "attitude or body rates"),
    ("link_directions", (1, 0), "link 2"),
    ("link_rates", (2, 2), "link 3"),
])
def test_nan_in_the_state_names_the_quantity_and_the_time(model, field, index, words) -> None:
    s = _hanging(model)
    values = getattr(s, field).copy()
    values[index] = np.nan
    setattr(s, field, values)
    with pytest.raises(SimulationDiverged) as caught:
        model.step(s, 0.001, 10.0)
    assert words in caught.value.quantity
    assert words in str(caught.value)
    assert caught.value.time == pytest.approx(2.501)
    assert "t = 2.5010 s" in str(caught.value)


def test_divergence_during_a_run_is_reported() -> None:
    """An absurd thrust drives the state to infinity within a few steps: the run stops with an error
    instead of carrying NaN on."""
    model = TetheredMulticopter(VehicleParams(), TetherParams(links=2), Environment(ground_contact=False))
    s = initial.hanging(model, [0.0, 0.0, -5.0])
    with pytest.raises(SimulationDiverged) as caught:
        for _ in range(1000):
            s = model.step(s, 0.001, 1e300)
    assert caught.value.time > 0.0


@pytest.mark.parametrize(("dt", "thrust", "moment"), [
    (0.001, float("nan"), None),
    (0.001, 10.0, [0.0, float("inf"), 0.0]),
    (0.0, 10.0, None),
    (float("nan"), 10.0, None),
    (-0.001, 10.0, None),
])
def test_a_step_with_non_finite_inputs_is_refused_and_the_state_kept(model, dt, thrust, moment) -> None:
    """The compiled step checks its inputs (model.step leaves that to it): a clear ValueError, and the
    state passed in is untouched."""
    s = _hanging(model)
    before = s.flat.copy()
    with pytest.raises(ValueError, match="finite dt > 0, thrust and 3-vector moment"):
        model.step(s, dt, thrust, moment)
    assert np.array_equal(s.flat, before)
    assert np.isfinite(model.step(s, 0.001, 10.0).flat).all()  # and the model steps on


def test_a_frame_whose_rotors_left_the_finite_numbers_stops_with_a_divergence(model) -> None:
    """The fused frame's thrust comes from the rotor speeds: NaN speeds make it non-finite, and the
    frame stops with SimulationDiverged naming it (the kernel's input check), the state kept."""
    r = rotors.Rotors(rotors.quad_x(), rotors.RotorParams())
    r.speeds = np.full(4, np.nan)
    s = _hanging(model)
    before = s.flat.copy()
    with pytest.raises(SimulationDiverged, match="thrust, moment"):
        model.step_frame(s, 0.001, 4, r, np.full(4, 0.5))
    assert np.array_equal(s.flat, before)


def test_a_moment_that_is_not_a_3_vector_is_refused(model) -> None:
    with pytest.raises(ValueError, match="3-vector"):
        model.step(_hanging(model), 0.001, 10.0, np.zeros(4))


@pytest.mark.parametrize("links", [2, 5])
def test_state_with_another_number_of_links_is_refused(model, links) -> None:
    """The compiled kernels do not bounds-check, so a mismatch must be caught before them (it used to
    return NaN or crash the interpreter)."""
    other = TetheredMulticopter(VehicleParams(), TetherParams(links=links), model.environment)
    s = initial.hanging(other, [0.0, 0.0, -5.0])
    with pytest.raises(ValueError, match="links"):
        model.step(s, 0.001)
    for query in (model.accelerations, model.tether_force, model.link_tensions):
        with pytest.raises(ValueError, match="links"):
            query(s, 10.0)


@pytest.mark.parametrize(("make", "field"), [
    (lambda: VehicleParams(mass=-1.0), "VehicleParams.mass"),
    (lambda: VehicleParams(mass=float("nan")), "VehicleParams.mass"),
    (lambda: VehicleParams(inertia=np.eye(2)), "VehicleParams.inertia"),
    (lambda: VehicleParams(inertia=np.diag([1.0, -1.0, 1.0])), "VehicleParams.inertia"),
    (lambda: VehicleParams(gear_points=np.zeros((4, 2))), "VehicleParams.gear_points"),
    (lambda: TetherParams(links=3, link_length=0.0), "TetherParams.link_length"),
    (lambda: TetherParams(links=3, link_length=[0.4, 0.0, 0.4]), "TetherParams.link_length[1]"),
    (lambda: TetherParams(links=3, node_mass=[0.1, 0.1]), "TetherParams.node_mass"),
    (lambda: TetherParams(links=2, link_length=[0.4, 0.4, 0.4]), "TetherParams.link_length"),
    (lambda: TetherParams(model="catenary"), "TetherParams.model"),
    (lambda: TetherParams(links=-1), "TetherParams.links"),
    (lambda: TetherParams(links=2.5), "TetherParams.links"),
    (lambda: TetherParams(stiffness=-0.2), "TetherParams.stiffness"),
    (lambda: TetherParams(links=0, anchor=np.zeros(3)), "TetherParams.anchor"),
    (lambda: TetherParams(anchor=np.zeros(2)), "TetherParams.anchor"),
    (lambda: Environment(gravity=-9.8), "Environment.gravity"),
    (lambda: Environment(wind=[1.0, 2.0]), "Environment.wind"),
])
def test_bad_parameters_name_the_field(make, field) -> None:
    with pytest.raises(ValueError) as caught:
        make()
    assert field in str(caught.value)


@pytest.mark.parametrize(("field", "value"), [
    ("position", [0.0, 0.0]),
    ("attitude", np.eye(2)),
    ("link_rates", np.zeros((2, 3))),
])
def test_state_with_wrong_shapes_is_refused(field, value) -> None:
    kwargs = {"position": np.zeros(3), "velocity": np.zeros(3), "attitude": np.eye(3),
              "body_rates": np.zeros(3), "link_directions": np.tile([0.0, 0.0, 1.0], (3, 1)),
              "link_rates": np.zeros((3, 3))}
    kwargs[field] = value
    with pytest.raises(ValueError, match=field):
        State(**kwargs)

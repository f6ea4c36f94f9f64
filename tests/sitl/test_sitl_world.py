"""The world built from the configuration: the tether laid to its winch, a vehicle at rest, and the
changes faults make (snag, break, wind) continuing from the same state; the truth payload's schema."""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jsonschema
import numpy as np
import pytest

from sitl import config, truth, world
from vehicle_model import Wind, initial

SCHEMA = json.loads(
    (Path(__file__).resolve().parents[2] / "sitl" / "telemetry" / "schemas" / "truth_state.json").read_text()
)


@pytest.fixture(scope="module")
def field():
    c = config.load()
    model = world.build_model(c)
    return c, model, world.initial_state(model, c)


def joint_angles(q: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(np.clip(np.sum(q[1:] * q[:-1], axis=1), -1.0, 1.0)))


def test_tether_is_laid_on_the_ground_and_ends_at_the_winch():
    c = config.load()
    model = world.build_model(c)
    laid = initial.landed(model, (0.0, 0.0))
    nodes = model.node_positions(laid)
    assert np.linalg.norm(nodes[-1] - np.array(c.tether.anchor)) < 1e-6
    assert np.all(np.abs(nodes[1:, 2]) < 1e-9)  # every node on the ground
    angles = joint_angles(laid.link_directions[1:])
    assert np.ptp(angles) < 1e-6 and angles.max() < 30.0  # one gentle, even curve


def test_settled_world_is_at_rest(field):
    c, model, s = field
    assert s.time == 0.0
    assert np.abs(s.velocity).max() < 1e-3 and np.abs(model.node_velocities(s)).max() < 1e-2
    later = s
    for _ in range(1000):
        later = model.step(later, 0.001, 0.0, np.zeros(3))
    # The vehicle stays put; the tether only creeps (smoothed Coulomb friction against its bending springs).
    assert np.abs(later.position - s.position).max() < 1e-4
    assert np.abs(model.node_positions(later) - model.node_positions(s)).max() < 1e-2
    gear = c.vehicle.gear_points[0][2]
    assert -gear < s.position[2] < -gear + 0.01  # on its gear, springs slightly compressed


def test_snag_anchors_a_node_where_it_is(field):
    _, model, s = field
    snagged, s2 = world.snag(model, s, 12)
    assert snagged.links == 12
    assert np.allclose(snagged.tether.anchor, model.node_positions(s)[12])
    assert np.array_equal(s2.position, s.position) and np.array_equal(
        s2.link_directions, s.link_directions[:12]
    )
    for _ in range(200):
        s2 = snagged.step(s2, 0.001, 0.0, np.zeros(3))
    with pytest.raises(ValueError, match=r"1\.\.20"):
        world.snag(model, s, 21)


def test_break_leaves_the_vehicle_alone_and_wind_changes_keep_the_state(field):
    _, model, s = field
    alone, s2 = world.detach(model, s)
    assert alone.links == 0 and s2.links == 0 and np.array_equal(s2.position, s.position)
    s2 = alone.step(s2, 0.001, 0.0, np.zeros(3))
    windy = world.with_wind(model, Wind(mean=np.array([5.0, 0.0, 0.0])))
    assert windy.wind_at(0.0).tolist() == [5.0, 0.0, 0.0] and windy.tether is model.tether


def test_paper_preset_world():
    c = config.load(preset_name="paper")
    model = world.build_model(c)
    assert model.links == 2 and model.tether.anchor is None
    s = world.initial_state(model, c)
    assert np.abs(s.velocity).max() < 1e-3


def _payload(model, s, tether_status):
    snap = truth.Snapshot(
        4000, s, 0.0, np.zeros(3), np.zeros(4), np.zeros(4), np.zeros(4), np.ones(4), np.zeros(3)
    )
    run = truth.RunStatus(
        "running",
        "test",
        "lockstep",
        {"frames": 1},
        {"connected": True},
        {"gps_outage": False},
        [{"time": 0.0, "text": "hello"}],
    )
    return json.loads(
        json.dumps(truth.state_payload("drone1", model, snap, tether_status, run, (47.0, 8.0, 488.0)))
    )


def test_truth_payload_matches_its_schema_with_and_without_tether(field):
    _, model, s = field
    payload = _payload(model, s, truth.TetherStatus(original_links=20))
    jsonschema.validate(payload, SCHEMA)
    assert len(payload["tether"]["nodes"]) == 21 and payload["tether"]["anchored"]
    # At rest on the ground the tether pulls on the vehicle and the winch with a fraction of a newton.
    assert 0.0 < np.linalg.norm(payload["tether"]["tension_at_vehicle"]) < 1.0
    assert 0.0 < np.linalg.norm(payload["tether"]["tension_at_anchor"]) < 1.0
    alone, s2 = world.detach(model, s)
    detached = _payload(alone, s2, truth.TetherStatus(attached=False, original_links=20))
    jsonschema.validate(detached, SCHEMA)
    assert detached["tether"]["anchor"] is None and detached["tether"]["nodes"] == [s2.position.tolist()]
    broken = dict(detached, schema="tethersim.truth.state/0")
    with pytest.raises(jsonschema.ValidationError):
        jsonschema.validate(broken, SCHEMA)


def test_quaternion_of_a_yaw():
    c = dataclasses.replace(config.load(), start=dataclasses.replace(config.load().start, yaw_deg=90.0))
    model = world.build_model(c)
    s = world.initial_state(model, c)
    q = truth.quaternion_from_rotation(s.attitude)
    assert q == pytest.approx([np.sqrt(0.5), 0.0, 0.0, np.sqrt(0.5)], abs=1e-3)
    assert truth.euler_from_rotation(s.attitude)[2] == pytest.approx(np.pi / 2, abs=1e-3)


def test_octo_frame_has_eight_motors():
    c = config.load()
    octo = dataclasses.replace(c, vehicle=dataclasses.replace(c.vehicle, frame="octo_x"))
    rotors = world.build_rotors(octo)
    assert rotors.frame.count == 8
    rotors.step(np.full(8, 0.5), 1.0)
    thrust, moment = rotors.wrench()
    assert thrust == pytest.approx(8 * 12.0 * 0.25, rel=1e-3) and np.abs(moment).max() < 1e-9


def test_iris_preset_is_gazebos_iris_and_maps_onto_arducopter_motors():
    from sitl import ardupilot_json

    iris = config.preset("iris")
    rotors = world.build_rotors(iris)
    # Gazebo's iris (FLU in the sdf) in FRD: front right, rear left, front left, rear right.
    assert rotors.frame.positions.tolist() == [[0.13, 0.22], [-0.13, -0.2], [0.13, -0.22], [-0.13, 0.2]]
    assert rotors.frame.spin.tolist() == [1.0, 1.0, -1.0, -1.0]  # 1 and 2 CCW, as the sdf's turningDirection
    assert rotors.params.max_thrust == pytest.approx(5.84e-6 * 1100.0**2)
    for _ in range(2000):
        rotors.step(np.ones(4), 0.001)
    thrust, moment = rotors.wrench()
    assert thrust == pytest.approx(4 * 7.0664, rel=1e-6)
    assert np.abs(moment).max() < 1e-9  # balanced at equal commands despite the asymmetric arms
    # Spinning down is slower than up (timeConstantDown 0.025 s against timeConstantUp 0.0125 s).
    up = world.build_rotors(iris)
    up.step(np.ones(4), 0.0125)
    down = world.build_rotors(iris)
    down.speeds = np.ones(4)
    down.step(np.zeros(4), 0.0125)
    assert up.speeds[0] == pytest.approx(1 - np.exp(-1.0))
    assert 1 - down.speeds[0] == pytest.approx(1 - np.exp(-0.5))
    assert ardupilot_json.motor_map(rotors.frame) == [0, 1, 2, 3]

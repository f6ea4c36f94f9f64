"""The moving base in the physics server, without sockets: the [base] table, the placed motion, the truth's
base block, FOLLOW_TARGET's encoding and the ground link's frame filter."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from sitl import config as sim_config
from sitl import truth, world
from sitl.base_link import CAPABILITIES, body_rates, follow_target
from sitl.ground_link import command_frames
from vehicle_model import State, TetheredMulticopter, TetherParams, rotation_from_euler
from vehicle_model.base_motion import Ship, Truck


def base_config(**base) -> sim_config.SimConfig:
    return sim_config.from_dict({"base": base})


def test_a_fixed_base_is_todays_model_bit_for_bit():
    plain, fixed = sim_config.SimConfig(), base_config(kind="fixed")
    assert fixed.base == plain.base and world.base_motion(fixed) is None
    model = world.build_model(fixed)
    assert model.tether.base is None and np.array_equal(model.tether.anchor, plain.tether.anchor)
    # Today's model: the tether as it was built before there was a base (no `base` given).
    t = plain.tether
    params = TetherParams(links=t.links, node_mass=t.node_mass, link_length=t.link_length,
                          stiffness=t.stiffness, damping=t.damping, root_stiffness=t.root_stiffness,
                          root_damping=t.root_damping,
                          model=t.model, paper_epsilon=t.paper_epsilon, diameter=t.diameter,
                          drag_coefficient=t.drag_coefficient, anchor=np.array(t.anchor),
                          anchor_stiffness=t.anchor_stiffness, anchor_damping=t.anchor_damping,
                          anchor_length=t.anchor_length, ground_friction=t.ground_friction)
    reference = TetheredMulticopter(model.vehicle, params, model.environment)
    s, r = world.initial_state(model, fixed), world.initial_state(reference, plain)
    for _ in range(50):  # the same steps from the same state give the same numbers, to the bit
        assert np.array_equal(s.flat, r.flat)
        s, r = model.step(s, 1e-3, 25.0, np.zeros(3)), reference.step(r, 1e-3, 25.0, np.zeros(3))


@pytest.mark.parametrize("kind, cls", [("truck", Truck), ("ship", Ship)])
def test_a_moving_base_is_placed_with_its_anchor_on_tether_anchor(kind, cls):
    config = base_config(kind=kind, speed=3.0, heading_deg=90.0)
    model = world.build_model(config)
    assert isinstance(model.tether.base, cls) and model.tether.moving_base
    anchor, _ = model.anchor_at(0.0)
    assert np.allclose(anchor, config.tether.anchor, atol=1e-12)
    later, velocity = model.anchor_at(20.0)
    assert later[1] - anchor[1] > 20.0  # heading east at about 3 m/s
    assert abs(velocity[1] - 3.0) < 1.0


def test_the_landed_start_settles_on_a_base_at_rest_then_the_clock_restarts():
    config = base_config(kind="ship")  # a ship moves from t = 0: the settling must not move it
    model = world.build_model(config)
    s = world.initial_state(model, config)
    assert s.time == 0.0
    last = model.node_positions(s)[-1]
    # The tether's last node lies where the anchor is at t = 0, not where the sea had carried it by 2 s.
    assert np.linalg.norm(last - model.anchor_at(0.0)[0]) < 0.05
    assert np.linalg.norm(model.anchor_at(2.0)[0] - model.anchor_at(0.0)[0]) > 0.1


@pytest.mark.parametrize(
    "base, key, words",
    [
        ({"kind": "boat"}, "base.kind", "expected one of"),
        ({"kind": "truck", "speed": -1.0}, "base.speed", ">= 0"),
        ({"kind": "truck", "max_acceleration": 0.0}, "base.max_acceleration", "> 0"),
        ({"kind": "truck", "path": "zigzag"}, "base.path", "expected one of"),
        ({"kind": "truck", "path": "circle", "radius": 0.0}, "base.radius", "non-zero"),
        ({"kind": "ship", "significant_height": -2.0}, "base.significant_height", ">= 0"),
        ({"kind": "ship", "peak_period": 0.0}, "base.peak_period", "> 0"),
        ({"kind": "ship", "ship_length": 0.0}, "base.ship_length", "> 0"),
        ({"follow_target": "sometimes"}, "base.follow_target", "expected one of"),
        ({"follow_target_hz": 0.0}, "base.follow_target_hz", "> 0"),
        ({"system_id": 1}, "base.system_id", "not the vehicle's"),
        ({"anchor_offset": [1.0, 2.0]}, "base.anchor_offset", "3 values"),
    ],
)
def test_bad_base_values_name_the_key(base, key, words):
    with pytest.raises(sim_config.ConfigError) as info:
        base_config(**base)
    assert info.value.key == key and words in str(info.value), str(info.value)


def test_a_moving_base_needs_an_anchored_tether_and_the_ground_link_checks_its_addresses():
    with pytest.raises(sim_config.ConfigError) as info:
        sim_config.from_dict({"base": {"kind": "truck"}, "tether": {"anchored": False}})
    assert info.value.key == "base.kind"
    with pytest.raises(sim_config.ConfigError) as info:
        sim_config.from_dict({"ground_link": {"autopilot_address": "18570"}})
    assert info.value.key == "ground_link.autopilot_address" and "host:port" in str(info.value)
    with pytest.raises(sim_config.ConfigError) as info:
        sim_config.from_dict({"ground_link": {"port": 70000}})
    assert info.value.key == "ground_link.port"


def test_the_base_has_a_system_id_of_its_own_in_a_fleet():
    ids = [sim_config.base_system_id(sim_config.from_dict({"link": {"system_id": i}})) for i in range(1, 256)]
    assert ids[:3] == [101, 102, 103]
    assert all(1 <= b <= 255 and b != vehicle for vehicle, b in zip(range(1, 256), ids, strict=True))
    assert len(set(ids)) == 255  # no two vehicles' bases share one
    assert sim_config.base_system_id(base_config(system_id=42)) == 42


def test_truth_carries_the_base_and_the_anchor_where_the_base_has_it():
    config = base_config(kind="truck", start_time=0.0)
    model = world.build_model(config)
    s = world.initial_state(model, config)
    s = State(s.position, s.velocity, s.attitude, s.body_rates, s.link_directions, s.link_rates, 8.0)
    snap = truth.Snapshot(8_000_000, s, 0.0, np.zeros(3), np.zeros(4), np.zeros(4), np.zeros(4), np.ones(4),
                          np.zeros(3))
    payload = truth.state_payload("drone1", model, snap, truth.TetherStatus(), truth.RunStatus(), (0, 0, 0))
    anchor, velocity = model.anchor_at(8.0)
    assert payload["tether"]["anchor"] == pytest.approx(anchor.tolist())
    assert payload["base"]["kind"] == "truck"
    assert payload["base"]["anchor_position"] == pytest.approx(anchor.tolist())
    assert payload["base"]["anchor_velocity"] == pytest.approx(velocity.tolist())
    assert anchor[0] > config.tether.anchor[0] + 10.0  # it drove off north
    fixed = world.build_model(sim_config.SimConfig())
    payload = truth.state_payload("drone1", fixed, snap, truth.TetherStatus(), truth.RunStatus(), (0, 0, 0))
    assert payload["base"] is None and payload["tether"]["anchor"] == [1.0, 0.0, 0.0]


def test_body_rates_match_the_rotation_matrix_derivative():
    ship = world.base_motion(base_config(kind="ship", significant_height=4.0))
    for t in (3.0, 7.7, 12.1):
        h = 1e-5
        R = rotation_from_euler(*ship.sample(t).attitude)
        ahead, behind = ship.sample(t + h).attitude, ship.sample(t - h).attitude
        dR = rotation_from_euler(*ahead) - rotation_from_euler(*behind)
        skew = R.T @ dR / (2 * h)  # R^T R-dot = [omega_body]x
        numeric = np.array([skew[2, 1], skew[0, 2], skew[1, 0]])
        assert np.allclose(body_rates(ship.sample(t)), numeric, atol=1e-6)
        assert np.linalg.norm(numeric) > 1e-3  # the ship does roll and pitch


def test_follow_target_reports_the_anchor_as_pymavlink_decodes_it():
    truck = world.base_motion(base_config(kind="truck", heading_deg=30.0, start_time=0.0))
    sample = truck.sample(12.0)
    mav = mavlink.MAVLink(None, srcSystem=101, srcComponent=191)

    def geodetic(n, e, d):  # a flat test frame: 1e-5 deg per metre, 500 m at the ground
        return 47.0 + n * 1e-5, 8.0 + e * 1e-5, 500.0 - d

    data = follow_target(mav, 12_000_000, sample, geodetic).pack(mav)
    decoded = mavlink.MAVLink(None).decode(bytearray(data))
    assert decoded.get_type() == "FOLLOW_TARGET" and decoded.get_srcSystem() == 101
    assert decoded.timestamp == 12_000 and decoded.est_capabilities == CAPABILITIES
    assert decoded.lat == round((47.0 + sample.position[0] * 1e-5) * 1e7)
    assert decoded.lon == round((8.0 + sample.position[1] * 1e-5) * 1e7)
    assert decoded.alt == pytest.approx(500.0 - sample.position[2])
    assert decoded.vel == pytest.approx(sample.velocity.tolist(), abs=1e-5)
    assert decoded.acc == pytest.approx(sample.acceleration.tolist(), abs=1e-5)
    heading = math.degrees(truth.euler_from_rotation(
        rotation_from_euler(*sample.attitude))[2])
    q = decoded.attitude_q
    assert math.degrees(math.atan2(2 * (q[0] * q[3] + q[1] * q[2]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))) == \
        pytest.approx(heading, abs=1e-4)


def test_the_ground_link_decodes_only_command_frames():
    sender = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    v1 = mavlink.MAVLink(None, srcSystem=1, srcComponent=1)
    v1.WIRE_PROTOCOL_VERSION = "1.0"
    heartbeat = sender.heartbeat_encode(2, 12, 0, 0, 4).pack(sender)
    attitude = sender.attitude_encode(1, 0.1, 0.2, 0.3, 0, 0, 0).pack(sender)
    command = sender.command_long_encode(1, 169, 42600, 0, 1, 2, math.nan, 0.5, 0, 0, 0).pack(sender)
    command_int = sender.command_int_encode(1, 169, 0, 42600, 0, 0, 1, 6, 0, 0, 0, 0, 0).pack(sender)
    datagram = heartbeat + b"\x00\x13garbage" + command + attitude + command_int + heartbeat
    kept = command_frames(datagram)
    assert kept == command + command_int
    parser = mavlink.MAVLink(None)
    assert [m.get_type() for m in parser.parse_buffer(kept)] == ["COMMAND_LONG", "COMMAND_INT"]
    assert command_frames(heartbeat + attitude) == b""
    assert command_frames(b"") == b""
    assert command_frames(b"\xfd\x09") == b""  # a truncated header is not read past the end

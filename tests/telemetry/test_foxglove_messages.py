"""The Foxglove conversion (sitl/telemetry/foxglove_messages.py), unit by unit.

Frames are checked against scipy's rotations (an independent implementation): the body's forward,
left and up axes, taken from the NED truth and moved to ENU by definition, must be the columns of the
rotation Foxglove is given. Protobuf messages are read back through classes built from the schema
each message type publishes, not through the writer.
"""

from __future__ import annotations

import base64
import json
import math

import jsonschema
import numpy as np
import pytest
from foxglove_readers import protobuf_class
from scipy.spatial.transform import Rotation

from sitl.telemetry import foxglove_messages as fm


def decode(message):
    """A foxglove.messages object through its own published schema, as any reader would."""
    schema = type(message).get_schema()
    cls = protobuf_class(schema.name, base64.b64encode(schema.data).decode())
    return cls.FromString(message.encode())


def test_positions_go_from_ned_to_enu():
    assert fm.enu_from_ned((1.0, 2.0, -3.0)) == (2.0, 1.0, 3.0)  # 1 m north, 2 m east, 3 m up


@pytest.mark.parametrize("seed", range(5))
def test_the_attitude_in_enu_has_the_body_axes_the_ned_truth_has(seed):
    rng = np.random.default_rng(seed)
    q_wxyz = rng.normal(size=4)
    q_wxyz /= np.linalg.norm(q_wxyz)
    ned_from_frd = Rotation.from_quat([*q_wxyz[1:], q_wxyz[0]]).as_matrix()
    to_enu = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])
    forward, right, down = (to_enu @ ned_from_frd[:, i] for i in range(3))
    w, x, y, z = fm.flu_to_enu_quaternion(q_wxyz)
    assert w >= 0.0 and math.isclose(w * w + x * x + y * y + z * z, 1.0, rel_tol=1e-12)
    enu_from_flu = Rotation.from_quat([x, y, z, w]).as_matrix()
    np.testing.assert_allclose(enu_from_flu[:, 0], forward, atol=1e-12)  # x forward
    np.testing.assert_allclose(enu_from_flu[:, 1], -right, atol=1e-12)  # y left
    np.testing.assert_allclose(enu_from_flu[:, 2], -down, atol=1e-12)  # z up


def test_a_vehicle_facing_east_is_unrotated_in_enu():
    yaw_east = (math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4))  # NED: 90 deg about down
    np.testing.assert_allclose(fm.flu_to_enu_quaternion(yaw_east), (1.0, 0.0, 0.0, 0.0), atol=1e-12)


TRUTH = {
    "schema": "tethersim.truth.state/1",
    "vehicle": "d1",
    "time": 12.5,
    "position": [1.0, 2.0, -5.0],
    "attitude_quaternion": [1.0, 0.0, 0.0, 0.0],
    "geodetic": {"latitude_deg": 47.1, "longitude_deg": 8.2, "altitude_m": 405.0},
    "tether": {
        "attached": True,
        "links": 2,
        "length_m": 5.0,
        "anchored": True,
        "anchor": [0.0, 0.0, 0.0],
        "nodes": [[1.0, 2.0, -5.0], [0.5, 1.0, -2.5], [0.0, 0.0, 0.0]],
        "link_angles_rad": [math.radians(30.0), None],
        "tension_at_vehicle": [3.0, 0.0, 4.0],
        "tension_at_anchor": [0.0, 0.0, 0.0],
    },
}


def test_a_truth_sample_gives_every_channel_with_its_schema():
    out = {m.topic: m for m in fm.sample_messages("tethersim/d1/truth/state", TRUTH, 7_000_000_001)}
    assert sorted(out) == [
        "/d1/location/truth",
        "/d1/pose",
        "/d1/tether/scene",
        "/d1/tether/state",
        "/d1/tf",
        "/d1/truth/state",
    ]
    assert out["/d1/truth/state"].message == TRUTH  # verbatim, NED
    tf = decode(out["/d1/tf"].message)
    assert (tf.parent_frame_id, tf.child_frame_id) == ("world", "d1/base_link")
    assert (tf.translation.x, tf.translation.y, tf.translation.z) == (2.0, 1.0, 5.0)
    assert (tf.timestamp.seconds, tf.timestamp.nanos) == (7, 1)
    scene = decode(out["/d1/tether/scene"].message)
    tether = next(e for e in scene.entities if e.id == "d1/tether")
    assert tether.frame_id == "world" and len(tether.lines) == 1
    assert [(p.x, p.y, p.z) for p in tether.lines[0].points] == [
        (2.0, 1.0, 5.0),
        (1.0, 0.5, 2.5),
        (0.0, 0.0, 0.0),
    ]
    assert len(tether.spheres) == 3  # the two nodes below the vehicle, and the anchor
    fix = decode(out["/d1/location/truth"].message)
    assert (fix.latitude, fix.longitude, fix.altitude) == (47.1, 8.2, 405.0)


def test_the_plottable_tether_state_keeps_ned_and_obeys_its_schema():
    state = fm.tether_state(TRUTH)
    jsonschema.validate(state, json.loads(fm.TETHER_STATE_SCHEMA.data))
    assert state["tension_at_vehicle"] == {"north": 3.0, "east": 0.0, "down": 4.0}
    assert state["tension_at_vehicle_n"] == pytest.approx(5.0)
    assert state["link_angles_deg"][0] == pytest.approx(30.0) and state["link_angles_deg"][1] is None


def test_global_position_int_becomes_a_location_fix_in_degrees_and_metres():
    fields = {"lat": 473977420, "lon": 85455940, "alt": 488120, "hdg": 9000, "relative_alt": 5000}
    out = {m.topic: m for m in fm.sample_messages("tethersim/d1/mavlink/GLOBAL_POSITION_INT", fields, 0)}
    assert out["/d1/mavlink/GLOBAL_POSITION_INT"].message == fields
    fix = decode(out["/d1/location/estimate"].message)
    assert fix.latitude == pytest.approx(47.397742) and fix.longitude == pytest.approx(8.545594)
    assert fix.altitude == pytest.approx(488.12) and fix.heading == pytest.approx(90.0)
    unknown = decode(fm.location_from_global_position("d1", {**fields, "hdg": 65535}, 0))
    assert not unknown.HasField("heading")


def test_mavlink_channels_carry_the_message_schema_and_other_json_keeps_its_key():
    [heartbeat] = fm.sample_messages("tethersim/d1/mavlink/HEARTBEAT", {"type": 2}, 0)
    assert heartbeat.schema.name == "tethersim.mavlink.HEARTBEAT"
    assert json.loads(heartbeat.schema.data)["title"] == "tethersim/<vehicle>/mavlink/HEARTBEAT"
    [other] = fm.sample_messages("tethersim/d1/mavlink/TIMESYNC", {"tc1": 0}, 0)
    assert other.schema.name == "tethersim.mavlink"  # the schema every mirrored message obeys
    [free] = fm.sample_messages("tethersim/d1/status", {"up": True}, 0)
    assert free.topic == "/d1/status" and free.schema is fm.SCHEMALESS
    assert fm.sample_messages("tethersim/d1/truth/state", "not an object", 0) == []


def test_payloads_that_are_not_json_objects_are_skipped_and_nan_goes_out_as_null(tmp_path):
    from foxglove_readers import read_mcap

    from sitl.telemetry.foxglove_sink import open_mcap_file

    path = tmp_path / "odd.mcap"
    channels, writer = open_mcap_file(path, overwrite=False)
    assert channels.log_sample("tethersim/d1/mavlink/HEARTBEAT", b"\xff\x00binary", 1) == 0
    assert channels.log_sample("tethersim/d1/mavlink/HEARTBEAT", b"plain text", 2) == 0
    assert channels.log_sample("tethersim/d1/mavlink/HEARTBEAT", b"[1, 2]", 3) == 0
    assert channels.log_sample("tethersim/d1/status", b'{"value": NaN}', 4) == 1
    writer.close()
    assert channels.skipped == 3
    mcap = read_mcap(path)
    assert mcap.messages == {"/d1/status": [(4, {"value": None})]}

"""`tethersim telemetry record FILE.mcap` and `tethersim telemetry foxglove`, run as a user runs them
against the stand-in stack (real truth publisher, real MAVLink mirrors, real Zenoh), read back with the
`mcap` reader and with a Foxglove WebSocket client written from the protocol's specification."""

from __future__ import annotations

import math
import subprocess

import numpy as np
import pytest
from foxglove_readers import FoxgloveClient, protobuf_class, read_mcap
from scipy.spatial.transform import Rotation
from telemetry_procs import FAKE_VEHICLE, ROOT, TETHERSIM, Collector, free_port, peer_session, wait_for

from sitl.telemetry import cli as telemetry_cli

pytestmark = pytest.mark.integration

V = FAKE_VEHICLE
TRUTH = f"tethersim/{V}/truth/state"
FOXGLOVE_TYPES = {
    f"/{V}/tf": "foxglove.FrameTransform",
    f"/{V}/pose": "foxglove.PoseInFrame",
    f"/{V}/tether/scene": "foxglove.SceneUpdate",
    f"/{V}/location/truth": "foxglove.LocationFix",
}


@pytest.fixture(scope="module")
def endpoint(fake_stack):
    with peer_session(connect=fake_stack["endpoint"]) as session:
        collector = Collector(session, TRUTH)
        assert wait_for(lambda: collector.count(TRUTH) > 0, 30.0), "the truth publisher did not start"
        collector.close()
    return fake_stack["endpoint"]


def enu(ned) -> tuple[float, float, float]:
    return (ned[1], ned[0], -ned[2])


@pytest.fixture(scope="module")
def recording(endpoint, tmp_path_factory):
    path = tmp_path_factory.mktemp("mcap") / "run.mcap"
    result = subprocess.run(
        [*TETHERSIM, "telemetry", "record", str(path), "--duration", "4", "--connect", endpoint],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 0, result.stderr
    return path, read_mcap(path)


def test_record_to_mcap_writes_foxglove_schemas_and_every_channel(recording):
    _, mcap = recording
    for topic, schema in FOXGLOVE_TYPES.items():
        assert mcap.schemas[topic] == (schema, "protobuf") and mcap.encodings[topic] == "protobuf"
    assert mcap.schemas[f"/{V}/truth/state"] == ("tethersim.truth.state", "jsonschema")
    assert mcap.schemas[f"/{V}/tether/state"] == ("tethersim.tether.state", "jsonschema")
    assert mcap.schemas[f"/{V}/mavlink/HEARTBEAT"] == ("tethersim.mavlink.HEARTBEAT", "jsonschema")
    assert mcap.schemas[f"/{V}/mavlink/NAMED_VALUE_FLOAT"] == ("tethersim.mavlink", "jsonschema")
    assert "/7/mavlink/ATTITUDE" in mcap.schemas  # the second vehicle, named by its system id
    truths = mcap.counts[f"/{V}/truth/state"]
    assert truths > 100  # 125 Hz for 4 s, on a loaded machine
    for topic in [*FOXGLOVE_TYPES, f"/{V}/tether/state"]:
        assert mcap.counts[topic] == truths, topic  # one of each per truth sample
    assert mcap.counts[f"/{V}/mavlink/ATTITUDE"] > 10
    for topic, count in mcap.counts.items():
        assert len(mcap.messages.get(topic, [])) == count, topic  # every message decodes (and validates)


def test_the_3d_messages_are_the_truth_in_enu(recording):
    _, mcap = recording
    truth = dict(mcap.messages[f"/{V}/truth/state"])
    transforms = dict(mcap.messages[f"/{V}/tf"])
    scenes = dict(mcap.messages[f"/{V}/tether/scene"])
    assert truth.keys() == transforms.keys() == scenes.keys()  # stamped with the same receive time
    for stamp in list(truth)[:: max(1, len(truth) // 20)]:
        sample, tf, scene = truth[stamp], transforms[stamp], scenes[stamp]
        assert (tf.parent_frame_id, tf.child_frame_id) == ("world", f"{V}/base_link")
        t = tf.translation
        np.testing.assert_allclose((t.x, t.y, t.z), enu(sample["position"]), atol=1e-12)
        w, x, y, z = sample["attitude_quaternion"]
        forward_ned = Rotation.from_quat([x, y, z, w]).apply([1.0, 0.0, 0.0])
        r = tf.rotation
        forward = Rotation.from_quat([r.x, r.y, r.z, r.w]).apply([1.0, 0.0, 0.0])
        np.testing.assert_allclose(forward, enu(forward_ned), atol=1e-9)
        tether = next(e for e in scene.entities if e.id == f"{V}/tether")
        assert tether.frame_id == "world"
        [strip] = tether.lines
        assert strip.type == 0  # LINE_STRIP
        nodes = sample["tether"]["nodes"]
        assert len(strip.points) == len(nodes) == sample["tether"]["links"] + 1
        np.testing.assert_allclose(
            [(p.x, p.y, p.z) for p in strip.points], [enu(n) for n in nodes], atol=1e-12
        )
        assert len(tether.spheres) >= len(nodes) - 1  # a sphere on every node below the vehicle


def test_tension_and_link_angles_plot_from_the_tether_channel(recording):
    _, mcap = recording
    truth = dict(mcap.messages[f"/{V}/truth/state"])
    for stamp, state in mcap.messages[f"/{V}/tether/state"][:50]:
        sample = truth[stamp]["tether"]
        np.testing.assert_allclose(state["link_angles_deg"], np.degrees(sample["link_angles_rad"]), atol=1e-9)
        assert state["tension_at_vehicle_n"] == pytest.approx(
            math.dist(sample["tension_at_vehicle"], (0, 0, 0))
        )
        assert state["tension_at_vehicle"]["down"] == sample["tension_at_vehicle"][2]  # NED kept
    fixes = mcap.messages[f"/{V}/location/truth"]
    assert fixes[0][1].latitude == pytest.approx(47.0, abs=0.01)  # the fake's home


def test_mcap_recording_refuses_to_overwrite_or_append(tmp_path):
    path = tmp_path / "keep.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(SystemExit, match="exists"):
        telemetry_cli.main(["record", str(path), "--duration", "1"])
    with pytest.raises(SystemExit, match="cannot be appended"):
        telemetry_cli.main(["record", str(path), "--append", "--duration", "1"])
    assert path.read_bytes() == b"precious"
    with pytest.raises(SystemExit, match="does not exist"):
        telemetry_cli.main(["record", str(tmp_path / "no" / "run.mcap"), "--duration", "1"])


def test_the_live_server_streams_scene_updates_a_foxglove_client_decodes(endpoint, fake_stack):
    port = free_port()
    server = fake_stack["start"](
        "foxglove", [*TETHERSIM, "telemetry", "foxglove", "--port", str(port), "--connect", endpoint]
    )
    client = FoxgloveClient(f"ws://127.0.0.1:{port}", timeout=60.0)
    try:
        assert client.subprotocol in FoxgloveClient.SUBPROTOCOLS
        assert client.wait(lambda: client.server_info, 10.0), "no serverInfo"
        channel = client.channel(f"/{V}/tether/scene", 30.0)
        assert channel is not None, (
            f"not advertised; channels: {[c['topic'] for c in client.channels.values()]}"
        )
        assert (channel["encoding"], channel["schemaName"]) == ("protobuf", "foxglove.SceneUpdate")
        scene_class = protobuf_class(channel["schemaName"], channel["schema"])
        plot = client.channel(f"/{V}/tether/state", 10.0)
        assert plot is not None and plot["encoding"] == "json"
        scenes = client.subscribe(channel["id"])
        received = client.messages(scenes, 10, 30.0)
        assert len(received) >= 10, f"{len(received)} scene updates in 30 s"
        stamps = [stamp for stamp, _ in received]
        assert stamps == sorted(stamps) and stamps[0] > 1.7e18  # receive times, unix ns
        for _, data in received:
            scene = scene_class.FromString(data)
            tether = next(e for e in scene.entities if e.id == f"{V}/tether")
            [strip] = tether.lines
            assert len(strip.points) > 2
            assert 1.0 < strip.points[0].z < 3.0  # the fake flies 1.5 to 2.5 m up: z is up
    finally:
        client.close()
        server.stop()
    assert "Foxglove: ws://127.0.0.1:" in server.output()


def test_the_live_server_refuses_a_port_in_use_with_a_clear_error(endpoint):
    import socket

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        result = subprocess.run(
            [
                *TETHERSIM,
                "telemetry",
                "foxglove",
                "--port",
                str(port),
                "--connect",
                endpoint,
                "--duration",
                "5",
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert result.returncode != 0
    assert f"cannot serve Foxglove on 127.0.0.1:{port}" in result.stderr
    with pytest.raises(SystemExit, match=r"--port must be 0\.\.65535"):
        telemetry_cli.main(["foxglove", "--port", "70000", "--connect", endpoint])

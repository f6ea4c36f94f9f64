"""The Foxglove server converts a truth sample only when someone watches one of its channels.

In process, with the SDK's real WebSocket server and a Foxglove WebSocket client written from the
protocol's specification: a live server nobody subscribed to leaves samples unconverted (a few
hundred microseconds each, on the cores a fast run needs), yet still advertises its channels and
converts once a second; a subscription brings every sample back; a file converts every one."""

from __future__ import annotations

import json
import time

import numpy as np
import pytest
from foxglove_readers import FoxgloveClient, read_mcap
from telemetry_procs import free_port

from sitl import config, truth, world
from sitl.telemetry.foxglove_sink import UNWATCHED_REFRESH_NS, open_mcap_file, start_live_server
from vehicle_model import initial

pytestmark = pytest.mark.integration

KEY = "tethersim/solo/truth/state"
SCENE = "/solo/tether/scene"


@pytest.fixture(scope="module")
def sample() -> bytes:
    """One truth/state payload as the physics server writes it (a real model, the vehicle at 2 m)."""
    model = world.build_model(config.load())
    s = initial.hanging(model, np.array([0.0, 0.0, -2.0]))
    commands = np.full(4, 0.6)
    snap = truth.Snapshot(0, s, 8.0, np.zeros(3), commands, commands, 8.0 * commands**2, np.ones(4),
                          np.zeros(3))
    run = truth.RunStatus("running", "", "lockstep", {}, {}, {})
    payload = truth.state_payload("solo", model, snap, truth.TetherStatus(original_links=model.links), run,
                                  (47.0, 8.0, 400.0))
    return json.dumps(payload).encode()


def test_a_live_server_nobody_watches_converts_once_a_second(sample):
    port = free_port()
    channels, server = start_live_server("127.0.0.1", port)
    try:
        step = 4_000_000  # 4 ms of log time between samples
        assert channels.log_sample(KEY, sample, 0) > 0  # the first gives (and advertises) the channels
        converted = channels.messages
        for i in range(1, 51):
            assert channels.log_sample(KEY, sample, i * step) == 0
        assert channels.unwatched == 50 and channels.messages == converted
        assert channels.log_sample(KEY, sample, UNWATCHED_REFRESH_NS + step) > 0  # the refresh

        client = FoxgloveClient(f"ws://127.0.0.1:{port}", timeout=30.0)
        try:
            scene = client.channel(SCENE, 10.0)
            assert scene is not None, "the tether's scene was not advertised"
            subscription = client.subscribe(scene["id"])
            deadline = time.monotonic() + 10.0
            while not channels._channels[SCENE].has_sinks() and time.monotonic() < deadline:
                time.sleep(0.05)
            unwatched = channels.unwatched
            for i in range(10):
                assert channels.log_sample(KEY, sample, UNWATCHED_REFRESH_NS + (i + 2) * step) > 0
            assert channels.unwatched == unwatched
            assert len(client.messages(subscription, 10, 10.0)) >= 10
        finally:
            client.close()
    finally:
        server.stop()


def test_a_file_takes_every_sample(sample, tmp_path):
    path = tmp_path / "run.mcap"
    channels, writer = open_mcap_file(path, overwrite=False)
    try:
        for i in range(20):
            assert channels.log_sample(KEY, sample, i * 4_000_000) > 0
    finally:
        writer.close()
    assert channels.unwatched == 0
    assert read_mcap(path).counts[SCENE] == 20
